"""``facerecon bench batch``: ``facerecon batch``'s throughput on this machine's cores, and its
recovery from a worker killed halfway.

Four of the split's 100-frame recordings at 2 m (the tracking suite's, cached under
``out/data``), each batch into a fresh folder under ``out/batch/``: with 1 worker, with 2, and
with 2 while one worker process is killed (SIGKILL) once its recording is halfway tracked.
Throughput is frames per second of the batch's wall time, the start of the local Ray included.
The killed batch must end with every recording done and each track equal, frame for frame
(status, pose, weights), to the undisturbed 2-worker batch's.

Run it where Ray may only use loopback inside a network namespace of its own:
``unshare --net sh -c 'ip link set lo up && facerecon bench batch --out out/bench'``
(``make bench-batch``).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import threading
import time
from pathlib import Path

from recon.config import Config

N_RECORDINGS = 4


def _tracks_equal(a: Path, b: Path) -> bool:
    def key(p: Path):
        frames = json.loads((p / "track.json").read_text())["frames"]
        return [(f["status"], f.get("R"), f.get("T"), f.get("e")) for f in frames]

    return key(a) == key(b)


def _kill_halfway(out: Path, names: list[str], total: int, stop: threading.Event) -> list[str]:
    """Kill the worker of the first recording whose partial track passes half of ``total``
    frames; returns the names killed (one)."""
    killed: list[str] = []
    while not stop.is_set() and not killed:
        for name in names:
            part, pids = out / name / "track.partial.jsonl", out / name / ".batch_attempts"
            try:
                if part.is_file() and len(part.read_bytes().splitlines()) > total // 2:
                    os.kill(int(pids.read_text().split()[0]), signal.SIGKILL)
                    killed.append(name)
                    break
            except (OSError, ValueError, IndexError):
                continue
        time.sleep(0.05)
    return killed


def bench_batch(
    cfg: Config,
    quick: bool = False,
    progress: bool = True,
    out: Path | None = None,
    split: str = "test",
) -> dict:
    """Batch throughput with 1 and 2 workers, and a batch with a worker killed (see the module
    docstring)."""
    from pipeline.batch import run_batch
    from pipeline.bench import _bench_recordings
    from pipeline.io import open_recording

    out = Path(out or "out/bench")
    recs = [
        p for p in _bench_recordings(cfg, out, quick, progress, split) if p.name.startswith("d2_")
    ]
    recs = recs[:N_RECORDINGS]
    frames = sum(len(open_recording(p)) for p in recs)
    run_args = ["-q"]
    res: dict = {"recordings": [p.name for p in recs], "frames": frames, "workers": {}}
    for workers in (1, 2):
        d = out / "batch" / f"workers{workers}"
        shutil.rmtree(d, ignore_errors=True)
        t0 = time.perf_counter()
        items = run_batch(
            [str(p) for p in recs], d, cfg, run_args, workers=workers, progress=progress
        )
        seconds = time.perf_counter() - t0
        ray_s = json.loads((d / "batch.json").read_text())["ray_start_s"]
        res["workers"][str(workers)] = {
            "seconds": seconds,
            "frames_per_s": frames / seconds,
            "ray_start_s": ray_s,
            "tasks_frames_per_s": frames / (seconds - ray_s),
            "done": sum(it.status == "done" for it in items),
            "per_recording_s": [round(it.seconds, 2) for it in items],
        }
    w1, w2 = res["workers"]["1"], res["workers"]["2"]
    res["speedup"] = w2["frames_per_s"] / w1["frames_per_s"]
    res["speedup_after_ray_start"] = w2["tasks_frames_per_s"] / w1["tasks_frames_per_s"]
    d = out / "batch" / "killed"
    shutil.rmtree(d, ignore_errors=True)
    total = len(open_recording(recs[0]))
    stop = threading.Event()
    killed: list[str] = []
    watcher = threading.Thread(
        target=lambda: killed.extend(_kill_halfway(d, [p.name for p in recs], total, stop))
    )
    watcher.start()
    try:
        items = run_batch([str(p) for p in recs], d, cfg, run_args, workers=2, progress=progress)
    finally:
        stop.set()
        watcher.join()
    undisturbed = out / "batch" / "workers2"
    res["killed"] = {
        "killed": killed,
        "done": sum(it.status == "done" for it in items),
        "attempts": {it.name: it.attempts for it in items},
        "same_tracks": all(_tracks_equal(Path(it.out), undisturbed / it.name) for it in items),
    }
    return res


def md_batch(r: dict) -> str:
    w1, w2, k = r["workers"]["1"], r["workers"]["2"], r["killed"]
    return "\n".join(
        [
            "## Batch on Ray",
            "",
            f"{len(r['recordings'])} recordings at 2 m, {r['frames']} frames, each a "
            "single-threaded `facerecon run` task (tracking, depth, fusion, mesh, rig, report, "
            "viewer, rrd):",
            "",
            "| workers | seconds | of which Ray's start | frames/s | frames/s after the start "
            "| done |",
            "| --- | --- | --- | --- | --- | --- |",
            *[
                f"| {k} | {w['seconds']:.1f} | {w['ray_start_s']:.1f} | {w['frames_per_s']:.2f} "
                f"| {w['tasks_frames_per_s']:.2f} | {w['done']} |"
                for k, w in (("1", w1), ("2", w2))
            ],
            "",
            f"2 workers: {r['speedup']:.2f}x the throughput of 1 "
            f"({r['speedup_after_ray_start']:.2f}x after Ray's start). A worker killed halfway "
            f"({', '.join(k['killed']) or 'none'}): {k['done']} of {len(r['recordings'])} done, "
            f"tries {k['attempts']}, tracks equal to the undisturbed batch's: "
            f"{'yes' if k['same_tracks'] else 'NO'}.",
            "",
        ]
    )
