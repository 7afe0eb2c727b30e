"""``facerecon batch`` on a real Ray: a head started on 127.0.0.1 and joined with ``--address``,
a local Ray, a worker killed halfway. Every Ray here runs inside a network namespace of its own
with only loopback (``unshare --net``), where Ray binds 127.0.0.1 (see DEVELOPERS.md)."""

from __future__ import annotations

import json
import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.batch import BatchError, expand_recordings, output_names
from pipeline.config import load_config
from pipeline.synthesize import write_synthetic_recording

# The procedural stand-in head tracked by the tiny regressor: the batch's plumbing is under
# test here, not the tracker (tests/test_run.py has the same settings).
RUN_SETTINGS = [
    "--set",
    "model.n_identity=5",
    "--set",
    "tracker.landmarks=regressor",
    "--set",
    "tracker.evidence=none",
    "--no-rrd",
    "-q",
]


@pytest.fixture(autouse=True)
def _procedural(monkeypatch):
    """The tiny regressor is the procedural model's: no ICT-FaceKit in this process either."""
    monkeypatch.delenv("FACERECON_ICT_DIR", raising=False)


def _env() -> dict:
    env = dict(os.environ)
    env.pop("FACERECON_ICT_DIR", None)
    return env


def _in_netns(script: str, env: dict | None = None, **kw) -> subprocess.Popen:
    """``script`` (sh) in a new network namespace holding only ``lo`` (``env`` added to its
    environment)."""
    return subprocess.Popen(
        ["unshare", "--net", "sh", "-c", f"ip link set lo up && {script}"],
        env={**_env(), **(env or {})},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        **kw,
    )


def _batch_cmd(*args: str) -> str:
    return " ".join([sys.executable, "-m", "pipeline.cli", "batch", *map(str, args)])


def _track(out: Path) -> list[tuple]:
    """What a run decided per frame (not its timings)."""
    frames = json.loads((out / "track.json").read_text())["frames"]
    return [(f["status"], f.get("R"), f.get("T"), f.get("e")) for f in frames]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory, proc_model):
    root = tmp_path_factory.mktemp("batch_recs")
    paths = []
    for k, n in enumerate((6, 14)):
        cfg = load_config(
            overrides=[f"synth.frames={n}", "synth.distance_m=1.2", f"synth.seed={30 + k}"]
        )
        paths.append(root / f"rec{k}")
        write_synthetic_recording(paths[-1], proc_model, cfg, progress=False)
    (root / "empty").mkdir()
    return root, paths


def test_recordings_from_paths_globs_and_lists(tmp_path):
    for name in ("a", "b", "c.bag"):
        (tmp_path / name).mkdir() if "." not in name else (tmp_path / name).write_bytes(b"")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "a").mkdir()
    (tmp_path / "list.txt").write_text("# the takes\nb\n\nsub/a   # a second 'a'\n")
    got = expand_recordings([str(tmp_path / "a"), str(tmp_path / "list.txt"), str(tmp_path / "*")])
    names = [p.relative_to(tmp_path).as_posix() for p in got]
    # Each recording once, in the order given; the glob adds what is new.
    assert names == ["a", "b", "sub/a", "c.bag", "list.txt", "sub"]
    assert output_names(got[:4]) == ["a", "b", "a-2", "c"]
    with pytest.raises(BatchError, match="does not exist"):
        expand_recordings([str(tmp_path / "nope")])
    with pytest.raises(BatchError, match="matches no recording"):
        expand_recordings([str(tmp_path / "x*")])
    (tmp_path / "none.txt").write_text("# nothing\n")
    with pytest.raises(BatchError, match="lists no recording"):
        expand_recordings([str(tmp_path / "none.txt")])


@pytest.fixture(scope="module")
def cluster_batch(recordings, tiny_regressor_file, tmp_path_factory):
    """A batch run with --address on a Ray head started on 127.0.0.1, then stopped. Ray's
    `ray start` refuses to start a head without an authentication token (token authentication
    is its default; `ray.init` makes ~/.ray/auth_token itself, `ray start` does not): the
    cluster gets one of its own through RAY_AUTH_TOKEN_PATH, as a user's cluster shares one
    between its nodes and the driver, and this machine's ~/.ray is neither needed nor touched."""
    root, paths = recordings
    out = tmp_path_factory.mktemp("batch_out") / "b"
    token = out.parent / "auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    port = 6390 + os.getpid() % 500
    ray = Path(sys.executable).parent / "ray"
    script = (
        f"{ray} start --head --node-ip-address=127.0.0.1 --port={port} --num-cpus=2 "
        "--include-dashboard=false --disable-usage-stats >/dev/null && "
        + _batch_cmd(
            *paths,
            root / "empty",
            "--out",
            out,
            "--address",
            f"127.0.0.1:{port}",
            "--regressor",
            tiny_regressor_file,
            "--workers",
            "2",
            *RUN_SETTINGS,
        )
        + f"; rc=$?; {ray} stop --force >/dev/null 2>&1; exit $rc"
    )
    p = _in_netns(script, env={"RAY_AUTH_TOKEN_PATH": str(token)})
    log, _ = p.communicate(timeout=600)
    return out, p.returncode, log


def test_batch_on_a_ray_cluster(cluster_batch, recordings, tiny_regressor_file, tmp_path):
    out, rc, log = cluster_batch
    root, paths = recordings
    # One recording cannot be read: reported, exit 1, the others done.
    assert rc == 1 and (out / "batch.json").is_file(), log
    report = json.loads((out / "batch.json").read_text())
    rows = {r["name"]: r for r in report["recordings"]}
    assert [r["name"] for r in report["recordings"]] == ["rec0", "rec1", "empty"]
    assert rows["empty"]["status"] == "failed" and "empty folder" in rows["empty"]["error"]
    for k, p in enumerate(paths):
        r = rows[p.name]
        assert r["status"] == "done" and r["attempts"] == 1, r
        assert r["frames"] == (6, 14)[k] and r["tracked"] == r["frames"]
    assert "recording" in log and "failed" in log  # the printed table
    # Each recording's folder is what `facerecon run` writes.
    from pipeline.cli import main

    single = tmp_path / "single"
    args = ["run", str(paths[0]), "--out", str(single), "--regressor", str(tiny_regressor_file)]
    assert main([*args, *RUN_SETTINGS]) == 0
    assert _track(out / "rec0") == _track(single)
    names = {p.name for p in (out / "rec0").iterdir()} - {".batch_attempts"}
    assert names == {p.name for p in single.iterdir()}


def test_batch_again_skips_what_is_done_and_redoes_what_failed(
    cluster_batch, recordings, tiny_regressor_file
):
    out, _, _ = cluster_batch
    root, paths = recordings
    before = {p: (out / p.name / "track.json").stat().st_mtime_ns for p in paths}
    (root / "empty").rmdir()  # the failed one becomes a recording
    import shutil

    shutil.copytree(paths[0], root / "empty")
    p = _in_netns(
        _batch_cmd(
            *paths,
            root / "empty",
            "--out",
            out,
            "--regressor",
            tiny_regressor_file,
            "--workers",
            "1",
            *RUN_SETTINGS,
        )
    )
    log, _ = p.communicate(timeout=600)
    assert p.returncode == 0, log
    rows = {r["name"]: r for r in json.loads((out / "batch.json").read_text())["recordings"]}
    assert rows["empty"]["status"] == "done" and not rows["empty"]["skipped"]
    for q in paths:
        assert rows[q.name]["skipped"] and rows[q.name]["status"] == "done"
        assert (out / q.name / "track.json").stat().st_mtime_ns == before[q]


def test_a_worker_killed_halfway_is_retried_and_its_result_unchanged(
    cluster_batch, recordings, tiny_regressor_file, tmp_path
):
    undisturbed, _, _ = cluster_batch
    root, paths = recordings
    out = tmp_path / "k"
    p = _in_netns(
        _batch_cmd(
            paths[1],
            "--out",
            out,
            "--regressor",
            tiny_regressor_file,
            "--workers",
            "1",
            *RUN_SETTINGS,
        )
    )
    part, attempts = out / "rec1" / "track.partial.jsonl", out / "rec1" / ".batch_attempts"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and p.poll() is None:
        if part.is_file() and len(part.read_text().splitlines()) >= 5:  # a few frames in
            break
        time.sleep(0.05)
    assert p.poll() is None, "the batch ended before its worker could be killed"
    os.kill(int(attempts.read_text().split()[0]), signal.SIGKILL)
    log, _ = p.communicate(timeout=600)
    assert p.returncode == 0, log
    row = json.loads((out / "batch.json").read_text())["recordings"][0]
    assert row["status"] == "done" and row["attempts"] == 2, row
    assert _track(out / "rec1") == _track(undisturbed / "rec1")


def test_the_progress_count_reads_only_what_was_appended(tmp_path):
    from pipeline.batch import _FrameCounter

    part, count = tmp_path / "track.partial.jsonl", _FrameCounter()
    assert count(tmp_path) == 0  # no track yet
    part.write_text('{"fingerprint": "a"}\n{"index": 0}\n')
    assert count(tmp_path) == 1  # the header is not a frame
    with part.open("a") as fh:
        fh.write('{"index": 1}\n{"index": 2}\n')
    assert count(tmp_path) == 3
    part.write_text('{"fingerprint": "b"}\n')  # the run started its track again
    assert count(tmp_path) == 0
