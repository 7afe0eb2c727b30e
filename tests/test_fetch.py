"""A first run for someone who only cloned the repository: ``facerecon fetch-model`` clones
ICT-FaceKit into the cache, and offline ``make demo`` runs on the procedural stand-in."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from pipeline.fetch import configured_model, fetch_ict_facekit
from recon import face_model as fm
from recon.config import ModelConfig

ROOT = Path(__file__).resolve().parent.parent


def _offline(cmd: str, env: dict, timeout: float = 900) -> subprocess.CompletedProcess:
    """``cmd`` in a network namespace with only loopback: no outside network at all."""
    return subprocess.run(
        ["unshare", "--net", "sh", "-c", f"ip link set lo up && {cmd}"],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _no_model_env(cache: Path) -> dict:
    env = dict(os.environ, FACERECON_CACHE_DIR=str(cache))
    env.pop(fm.ENV_ICT_DIR, None)
    return env


def test_offline_fetch_says_what_happened_in_one_line(tmp_path):
    cache = tmp_path / "cache"
    p = _offline(f"{sys.executable} -m pipeline.cli fetch-model", _no_model_env(cache), 120)
    assert p.returncode == 3, p.stdout + p.stderr
    lines = p.stdout.strip().splitlines()
    assert len(lines) == 1
    assert "could not fetch ICT-FaceKit" in lines[0] and "PROCEDURAL" in lines[0]
    assert "git clone https://github.com/ICT-VGL/ICT-FaceKit" in lines[0]
    assert fm.ENV_ICT_DIR in lines[0]
    assert not any(cache.glob("ICT-FaceKit*"))  # nothing half-cloned is left


def test_a_fetched_clone_is_found_without_configuring_anything(tmp_path, monkeypatch):
    """The clone lands in the cache and the loader finds it there (a local repository stands in
    for GitHub)."""
    repo = tmp_path / "upstream"
    (repo / "FaceXModel").mkdir(parents=True)
    (repo / "FaceXModel" / "vertex_indices.json").write_text("{}")
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-C", str(repo)]
    subprocess.run(["git", "init", "-q", str(repo)], check=True)
    subprocess.run([*git, "add", "."], check=True)
    subprocess.run([*git, "commit", "-q", "-m", "model"], check=True)
    monkeypatch.delenv(fm.ENV_ICT_DIR, raising=False)
    cfg = ModelConfig(cache_dir=str(tmp_path / "cache"))
    assert configured_model(cfg) == ""
    path, line = fetch_ict_facekit(cfg, url=str(repo))
    assert path == tmp_path / "cache" / fm.ICT_CLONE_DIR and "fetched ICT-FaceKit" in line
    assert (path / "FaceXModel" / "vertex_indices.json").is_file()
    assert fm.fetched_ict_dir(cfg.cache_dir) == path
    assert configured_model(cfg) == str(path)
    again, line = fetch_ict_facekit(cfg, url=str(tmp_path / "elsewhere"))
    assert again == path and "at" in line  # found, not fetched again
    # A repository without the model is refused and leaves nothing.
    other = ModelConfig(cache_dir=str(tmp_path / "cache2"))
    (tmp_path / "empty").mkdir()
    subprocess.run(["git", "init", "-q", str(tmp_path / "empty")], check=True)
    subprocess.run(
        [
            "git",
            "-c",
            "user.name=t",
            "-c",
            "user.email=t@t",
            "-C",
            str(tmp_path / "empty"),
            "commit",
            "-q",
            "--allow-empty",
            "-m",
            "x",
        ],
        check=True,
    )
    none, line = fetch_ict_facekit(other, url=str(tmp_path / "empty"))
    assert none is None and "holds no FaceXModel" in line
    assert not any((tmp_path / "cache2").glob("ICT-FaceKit*"))


def test_offline_make_demo_runs_on_the_procedural_stand_in(tmp_path):
    out = tmp_path / "demo"
    cmd = f"make demo OUT={out} FACERECON_ICT_DIR= FACERECON_CACHE_DIR={tmp_path / 'cache'}"
    p = _offline(cmd, _no_model_env(tmp_path / "cache"))
    log = p.stdout + p.stderr
    assert p.returncode == 0, log[-3000:]
    assert "could not fetch ICT-FaceKit" in log and "demo-procedural" in log
    track = json.loads((out / "run" / "track.json").read_text())
    assert track["model_procedural"] and track["run"]["tracked"] == track["run"]["frames"] == 30
    for name in ("rig.glb", "mesh/face.glb", "animation_livelink.csv", "report.html"):
        assert (out / "run" / name).stat().st_size > 0
