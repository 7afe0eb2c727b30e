"""``facerecon bench speed``: ``facerecon run`` end to end on one 100-frame 640x480 recording at
2 m (the split's first ``d2_`` recording, cached under ``out/data``), per stage.

Three runs of the command itself, each into a fresh folder under ``out/speed/`` and each a new
process (``python -m pipeline.cli run``), as a user runs it: without ``run.rrd`` twice (the
first also warms the disk caches: the parsed face model, numba's compiled code), then with it.
Reported: the wall time of each (start-up included), frames per second over it, and per stage
the median milliseconds per frame (tracking: ``track.json``'s ``timing_ms``; depth recovery and
fusion: ``recon.json``'s), and the parts of the run (tracking with its start-up,
reconstruction with mesh extraction, clean-up and the exports, the report, the viewer page,
closing the rerun file) from the run's own ``time:`` log line, the mesh extraction and clean-up
from ``recon.json``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from recon.config import Config

_TIME_LINE = re.compile(r"facerecon: time: (.*)$", re.MULTILINE)
"""``facerecon run``'s last log line: the seconds of each part of the run."""


def _one_run(recording: Path, out: Path, rrd: bool) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "pipeline.cli", "run", str(recording), "--out", str(out)]
    cmd += [] if rrd else ["--no-rrd"]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"facerecon run failed ({p.returncode}): {p.stderr[-2000:]}")
    track = json.loads((out / "track.json").read_text())
    recon = json.loads((out / "recon.json").read_text())
    frames = track["frames"]
    per_frame: dict[str, float] = {}
    for k in sorted({k for f in frames for k in f.get("timing_ms", {})}):
        per_frame[f"track.{k}"] = float(
            np.median([f["timing_ms"][k] for f in frames[1:] if k in f.get("timing_ms", {})])
        )
    for k, v in recon["timing_ms"].items():
        if k != "extract_and_clean":
            per_frame[f"recon.{k}"] = float(v)
    parts = _TIME_LINE.findall(p.stderr)
    once = {}
    for item in parts[-1].split(", ") if parts else []:
        name, secs, _ = item.split(" ")
        once[f"{name}_ms"] = 1e3 * float(secs)
    once["extract_and_clean_ms"] = float(recon["timing_ms"].get("extract_and_clean", np.nan))
    return {
        "wall_s": wall,
        "frames": len(frames),
        "frames_per_s": len(frames) / wall,
        "per_frame_ms": per_frame,
        "per_frame_total_ms": float(sum(per_frame.values())),
        "once_ms": once,
        "rrd_mb": (out / "run.rrd").stat().st_size / 1e6 if rrd else 0.0,
    }


def bench_speed(
    cfg: Config,
    quick: bool = False,
    progress: bool = True,
    out: Path | None = None,
    split: str = "test",
) -> dict:
    """See the module docstring."""
    from pipeline.bench import _bench_recordings

    out = Path(out or "out/bench")
    recs = [
        p for p in _bench_recordings(cfg, out, quick, progress, split) if p.name.startswith("d2_")
    ]
    rec = recs[0]
    res = {"recording": rec.name}
    res["warm-up"] = _one_run(rec, out / "speed" / "plain0", rrd=False)
    res["plain"] = _one_run(rec, out / "speed" / "plain", rrd=False)
    res["logged"] = _one_run(rec, out / "speed" / "logged", rrd=True)
    res["rrd_ratio"] = res["logged"]["wall_s"] / res["plain"]["wall_s"]
    res["speed"] = {
        "run_end_to_end_fps": res["plain"]["frames_per_s"],
        "run_logged_end_to_end_fps": res["logged"]["frames_per_s"],
    }
    return res


def md_speed(r: dict) -> str:
    p, lg = r["plain"], r["logged"]
    lines = [
        "## End-to-end speed of `facerecon run`",
        "",
        f"{r['recording']} ({p['frames']} frames, 640x480, 2 m), one `facerecon run` process "
        "each, start-up included:",
        "",
        "| run | wall s | frames/s | run.rrd MB |",
        "| --- | --- | --- | --- |",
        f"| without run.rrd | {p['wall_s']:.1f} | {p['frames_per_s']:.1f} | - |",
        f"| with run.rrd | {lg['wall_s']:.1f} | {lg['frames_per_s']:.1f} | {lg['rrd_mb']:.1f} |",
        "",
        f"With run.rrd: {r['rrd_ratio']:.2f}x the time without. Per frame (median ms, without "
        f"run.rrd; sum {p['per_frame_total_ms']:.1f} ms):",
        "",
        "| stage | ms per frame |",
        "| --- | --- |",
    ]
    lines += [f"| {k} | {v:.2f} |" for k, v in p["per_frame_ms"].items()]
    lines += ["", "Once per run (ms):", "", "| stage | ms |", "| --- | --- |"]
    lines += [f"| {k} | {v:.0f} |" for k, v in p["once_ms"].items()]
    lines.append("")
    return "\n".join(lines)
