"""``facerecon bench SUITE --out DIR``: the project's measurements, written to ``DIR/bench.json``
and ``DIR/bench.md``.

Suites:
    foundation  face model load (cold and cached), eq. 2 and eq. 3 evaluation, rendering,
                synthetic frames per second, and the depth-noise statistics against sigma_z(z).

Each suite adds its own top-level key to ``bench.json`` and leaves the others in place, so
suites can be run one at a time into the same folder. Timings are medians over repeats on
whatever machine runs the command; the JSON records the machine.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import platform
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from recon import face_model as fm
from recon import synth
from recon.camera import PinholeCamera
from recon.config import Config
from recon.geometry import head_rotation
from recon.render import render_mesh

log = logging.getLogger(__name__)

DISTANCES_M = (1.5, 1.75, 2.0, 2.5)


def _median_ms(fn: Callable[[], object], repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts) * 1000.0)


def _noise_stats(cfg: Config, rng: np.random.Generator) -> dict:
    """Residual std of the synthetic depth on a frontal and a 20-degree tilted plane."""
    cam = PinholeCamera.from_fov(
        cfg.synth.camera.width, cfg.synth.camera.height, cfg.synth.camera.focal_px
    )
    ncfg = dataclasses.replace(cfg.synth.noise, hole_fraction=0.0)
    rays = cam.pixel_rays()
    n = np.array([np.sin(np.radians(20)), 0.0, np.cos(np.radians(20))])
    out = {}
    for z in DISTANCES_M:
        sz = float(synth.sigma_z(z, ncfg))
        flat = np.full(cam.shape, z, np.float32)
        d = synth.kinect_depth_noise(flat, np.ones_like(flat), cam.fx, ncfg, rng)
        r_flat = d[d > 0] - z
        tilt = (z * n[2] / (rays @ n)).astype(np.float32)
        dt = synth.kinect_depth_noise(tilt, np.ones_like(tilt), cam.fx, ncfg, rng)
        band = (dt > 0) & (np.abs(tilt - z) < 0.05)
        r_tilt = dt[band] - tilt[band]
        out[f"{z:g}"] = {
            "sigma_z_mm": 1000 * sz,
            "disparity_step_mm": 1000 * float(synth.disparity_step_m(z, cam.fx, ncfg)),
            "frontal_std_mm": 1000 * float(r_flat.std()),
            "frontal_ratio": float(r_flat.std() / sz),
            "frontal_bias_mm": 1000 * float(r_flat.mean()),
            "tilted_std_mm": 1000 * float(r_tilt.std()),
            "tilted_ratio": float(r_tilt.std() / sz),
        }
    return out


def bench_foundation(cfg: Config, quick: bool = False, progress: bool = True) -> dict:
    """Measure the foundation: model load, eq. 2/3, render, synthesis, depth noise."""
    res: dict = {}
    path = cfg.model.ict_dir or os.environ.get(fm.ENV_ICT_DIR, "")
    if path:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            fm.load_ict_facekit(path, cfg.model.n_identity, cache_dir=tmp, progress=progress)
            res["model_load_cold_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            model = fm.load_ict_facekit(path, cfg.model.n_identity, cache_dir=tmp, progress=False)
            res["model_load_cached_s"] = time.perf_counter() - t0
        synth_model = fm.load_ict_facekit(path, 100, cache_dir=cfg.model.cache_dir, progress=False)
    else:
        log.warning("no ICT-FaceKit configured: measuring the PROCEDURAL stand-in model")
        t0 = time.perf_counter()
        model = synth_model = fm.procedural_face_model()
        res["model_load_cold_s"] = res["model_load_cached_s"] = time.perf_counter() - t0
    res["model"] = {
        "name": model.name,
        "vertices": model.n_vertices,
        "n_identity": model.n_id,
        "n_expressions": model.n_exp,
        "fit_vertices": int(len(model.sets.fit)),
        "render_triangles": int(len(model.render_triangles)),
    }

    rng = np.random.default_rng(0)
    reps = 50 if quick else 500
    w = rng.standard_normal(model.n_id).astype(np.float32)
    B = model.blendshapes(w)
    fit = B.subset(model.sets.fit)
    e = rng.uniform(0, 1, model.n_exp).astype(np.float32)
    res["eq3_fit_subset_ms"] = _median_ms(lambda: fit.blend(e), reps)
    res["eq3_all_vertices_ms"] = _median_ms(lambda: B.blend(e), max(reps // 10, 10))
    res["eq2_blendshapes_ms"] = _median_ms(lambda: model.blendshapes(w), max(reps // 50, 5))

    cam = PinholeCamera.from_fov(
        cfg.synth.camera.width, cfg.synth.camera.height, cfg.synth.camera.focal_px
    )
    R = head_rotation(np.radians(20), np.radians(-5), 0.0)
    for z in (1.5, 2.0):
        S = fm.transform(B.blend(e), R, np.array([0.0, 0.0, z]))
        res[f"render_{z:g}m_ms"] = _median_ms(
            lambda S=S: render_mesh(S, model.render_triangles, cam), 5 if quick else 20
        )

    n_frames = 5 if quick else 20
    scfg = dataclasses.replace(cfg.synth, frames=n_frames, distance_m=2.0, seed=1)
    _, _, frames = synth.synthesize(synth_model, scfg)
    next(frames)  # warm-up outside the timing
    t0 = time.perf_counter()
    count = sum(1 for _ in frames)
    res["synth_frames_per_s"] = count / (time.perf_counter() - t0)
    res["depth_noise"] = _noise_stats(cfg, rng)
    return res


def _md_foundation(r: dict) -> str:
    lines = [
        "## Foundation",
        "",
        f"Model: {r['model']['name']} ({r['model']['vertices']} vertices, "
        f"{r['model']['n_identity']} identity modes, {r['model']['n_expressions']} expressions, "
        f"{r['model']['fit_vertices']} fitting vertices)",
        "",
        "| measurement | value |",
        "| --- | --- |",
        f"| model load, cold (parse + cache write) | {r['model_load_cold_s']:.2f} s |",
        f"| model load, cached | {r['model_load_cached_s']:.3f} s |",
        f"| eq. 3 on the fitting subset | {r['eq3_fit_subset_ms']:.3f} ms |",
        f"| eq. 3 on all vertices | {r['eq3_all_vertices_ms']:.3f} ms |",
        f"| eq. 2 blendshapes for an identity | {r['eq2_blendshapes_ms']:.1f} ms |",
        f"| render 640x480, head at 1.5 m | {r['render_1.5m_ms']:.1f} ms |",
        f"| render 640x480, head at 2.0 m | {r['render_2m_ms']:.1f} ms |",
        f"| synthetic frames per second (2.0 m) | {r['synth_frames_per_s']:.1f} |",
        "",
        "Depth noise (residual std against the true depth; sigma_z = 1.2 mm + 1.9 mm (z - 0.4)^2):",
        "",
        "| z (m) | sigma_z (mm) | disparity step (mm) | frontal plane std (mm) | ratio "
        "| tilted plane std (mm) | ratio |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for z, s in r["depth_noise"].items():
        lines.append(
            f"| {z} | {s['sigma_z_mm']:.2f} | {s['disparity_step_mm']:.1f} | "
            f"{s['frontal_std_mm']:.2f} | {s['frontal_ratio']:.3f} | {s['tilted_std_mm']:.2f} | "
            f"{s['tilted_ratio']:.3f} |"
        )
    return "\n".join(lines) + "\n"


SUITES = {"foundation": (bench_foundation, _md_foundation)}


def run_bench(
    suite: str, out: str | Path, cfg: Config, quick: bool = False, progress: bool = True
) -> dict:
    """Run one suite and merge its results into ``out/bench.json`` and ``out/bench.md``."""
    if suite not in SUITES:
        raise ValueError(f"unknown bench suite {suite!r}; known: {sorted(SUITES)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fn, _ = SUITES[suite]
    result = fn(cfg, quick=quick, progress=progress)
    path = out / "bench.json"
    data = json.loads(path.read_text()) if path.is_file() else {}
    data[suite] = result
    data["machine"] = {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
    }
    tmp = path.with_name(".bench.json.tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)
    md = [
        "# facerecon benchmark",
        "",
        f"Machine: {data['machine']['platform']}, "
        f"{data['machine']['cpus']} CPUs, Python {data['machine']['python']}",
        "",
    ]
    md += [SUITES[k][1](data[k]) for k in SUITES if k in data]
    (out / "bench.md").write_text("\n".join(md))
    return result
