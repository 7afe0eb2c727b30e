"""``facerecon bench SUITE --out DIR``: the project's measurements, written to ``DIR/bench.json``
and ``DIR/bench.md``.

Suites:
    foundation  face model load (cold and cached), eq. 2 and eq. 3 evaluation, rendering,
                synthetic frames per second, and the depth-noise statistics against sigma_z(z).
    tracking    the paper's Tables 1 and 3 on synthetic recordings (seeds below the regressor's
                training seeds): ours, rgb_only, depth_only, regressor (and mediapipe when
                installed) per distance; landmark RMSE, lost frames, pose and expression error;
                time per stage and tracking frames per second.
    depth       the paper's Table 4: depth MAE of raw, colour-guided, blendshape and face-prior
                depth on the same recordings (pipeline.bench_recon).
    recon       fused-surface error of TSDF meshes (raw, filtered rigid, filtered neutralised)
                and of the blendshape against the true neutral face (pipeline.bench_recon).
    viz         the cost of the rerun recording: one recording run with and without it.
    real        faces that are not renders of the tracker's model: real photographs with 68
                points and a real TrueDepth recording (pipeline.bench_real).

``bench.json``: each suite's table at the top level under the suite's name (``tracking``,
``depth``, ``recon``: ``{"<distance>": {"<method>": ...}}``; ``foundation`` and ``viz``: their
results), one ``speed`` object that every suite adds its timings to (``regress_ms``,
``refine_ms``, ``identity_ms``, ``track_fps``, ``filter_ms``, ``fuse_ms``, ...), each suite's
whole result under ``suites`` (what ``bench.md`` is made from), and the machine. A suite
replaces its own parts and leaves the others in place, so suites can be run one at a time into
the same folder. Timings are medians over repeats on whatever machine runs the command.

Splits: the recordings of the ``test`` split (the default, seeds 100-104) are what the issues'
targets are measured on; the ``validation`` split (seeds 200-204, the same distances) is for
choosing settings, so that a setting is not tuned on the recordings it is reported on. Neither
overlaps the regressor's training seeds (1000 on). Write each split to its own folder.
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

from recon import atomic, synth
from recon import face_model as fm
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


# --------------------------------------------------------------------------------------------
# Tracking


TRACK_METHODS = (
    "ours",
    "rgb_only",
    "depth_only",
    "paper",
    "mesh",
    "hybrid",
    "regressor",
    "mediapipe",
)
"""``ours``: the tracker as configured (the product's default); ``rgb_only``: ours without E3D;
``depth_only``: rigid + expression ICP from the previous frame, no E2D; ``paper``, ``mesh``,
``hybrid``: the tracker with ``tracker.landmarks`` regressor (the paper's shape regressor),
mediapipe (the face mesh) or hybrid (the regressor where it agrees with the mesh); a method
whose configuration is ours is not run twice; ``regressor``: the shape regressor alone (no
refinement); ``mediapipe``: the face mesh's own 68 points alone, with the pose of the model
fitted to them (eq. 7)."""

LANDMARK_METHODS = {"paper": "regressor", "mesh": "mediapipe", "hybrid": "hybrid"}


def _methods() -> tuple[str, ...]:
    """The tracking methods that can run here (mediapipe only where it is installed)."""
    try:
        import mediapipe  # noqa: F401
    except ImportError:
        log.warning("mediapipe is not installed: the 'mediapipe' column is left out")
        return TRACK_METHODS[:-1]
    return TRACK_METHODS


SPLIT_SEEDS = {"test": 100, "validation": 200}
"""First recording seed of each split (subject s has seed first + s); the regressor trains on
seeds from ``RegressorConfig.seed`` (1000) on."""


def _check_split(split: str) -> None:
    if split not in SPLIT_SEEDS:
        raise ValueError(f"unknown bench split {split!r}; known: {list(SPLIT_SEEDS)}")


def _split_recordings(
    cfg: Config,
    out: Path,
    split: str,
    n_subj: int,
    n_frames: int,
    kind: str = "s",
    seed_offset: int = 0,
    **synth_changes,
) -> list[Path]:
    """Synthetic recordings of a split, cached as ``out/data/d<distance>_<kind><seed>``:
    subjects x distances, subject s with seed ``SPLIT_SEEDS[split] + seed_offset + s`` and
    ``synth_changes`` applied."""
    from pipeline.synthesize import write_synthetic_recording

    _check_split(split)
    true_model = fm.load_face_model(cfg.model, n_identity=cfg.synth.n_identity, progress=False)
    paths = []
    for d in DISTANCES_M:
        for s in range(n_subj):
            seed = SPLIT_SEEDS[split] + seed_offset + s
            scfg = dataclasses.replace(
                cfg.synth, frames=n_frames, distance_m=d, seed=seed, **synth_changes
            )
            p = out / "data" / f"d{d:g}_{kind}{seed}"
            write_synthetic_recording(
                p, true_model, dataclasses.replace(cfg, synth=scfg), overwrite=True, progress=False
            )
            paths.append(p)
    return paths


def _bench_recordings(
    cfg: Config, out: Path, quick: bool, progress: bool, split: str = "test"
) -> list[Path]:
    """Synthetic recordings of a split (cached under ``out/data``): subjects x distances."""
    n_subj, n_frames = (2, 40) if quick else (5, 100)
    return _split_recordings(cfg, out, split, n_subj, n_frames)


PERFORMANCE_SEED_OFFSET = 50
"""Performance recording s of a split has seed ``SPLIT_SEEDS[split] + 50 + s``."""


def _performance_recordings(cfg: Config, out: Path, quick: bool, split: str = "test") -> list[Path]:
    """Recordings of a split with performances (``synth.expression_motion`` "performance"),
    cached under ``out/data``: 9 subjects x 150 frames (5 s) per distance (``quick``: 1 x 60).
    Nine, not three: on the validation split the median channel correlation of 3 recordings a
    distance read 0.62 / 0.62 / 0.41 at 1.5 / 2.0 / 2.5 m and of 9 (the same 3 among them) 0.54
    / 0.43 / 0.32, and per recording the blink correlation ranged from -0.1 to 1.0."""
    n_subj, n_frames = (1, 60) if quick else (9, 150)
    return _split_recordings(
        cfg,
        out,
        split,
        n_subj,
        n_frames,
        "p",
        PERFORMANCE_SEED_OFFSET,
        expression_motion="performance",
    )


def bench_expressions(
    cfg: Config, model, reg, paths: list[Path], progress: bool = True
) -> tuple[dict, dict, dict, dict]:
    """``ours`` on the performance recordings ``paths``: (per distance
    :func:`pipeline.bench_expr.expression_table`, per distance the moved-weight MAE of ours and
    of always answering neutral and ours parted by weight (``ours_shares``, :func:`mae_shares`),
    per distance :func:`pipeline.bench_real.points_readout` of the
    face mesh's 68 points on every ``MESH_POINTS_EVERY``-th frame against the true landmarks:
    how much of the renders' smile and jaw the face mesh sees, beside faces-68's real
    photographs; per distance the expression table and MAE of ``ours`` tracked from the
    render's true 68 landmarks in place of the face mesh's, which parts an expression error
    into the landmarks' share and the refinement's).

    The last is a diagnostic, not a method: no recording of a user's has true landmarks."""
    from tqdm import tqdm

    from pipeline.bench_expr import expression_table
    from pipeline.bench_real import points_readout
    from pipeline.io import load_ground_truth, open_recording
    from recon.mediapipe_landmarks import MediapipeSource

    names = list(model.expression_names)
    acc: dict = {}
    mesh_source = MediapipeSource(cfg.tracker) if cfg.tracker.landmarks != "regressor" else None
    for path in tqdm(paths, desc="bench expressions", disable=not progress):
        rec, gt = open_recording(path), load_ground_truth(path)
        a = acc.setdefault(
            f"{gt.meta['distance_m']:g}",
            {k: [] for k in ("tracked", "true", "mae", "shares", "neutral", "mesh", "cams")},
        )
        x = a.setdefault("exact", {k: [] for k in ("tracked", "true", "mae", "shares")})
        for i in range(0, len(rec), MESH_POINTS_EVERY) if mesh_source else ():
            m = mesh_source.mesh(rec[i].color, gt.landmarks_2d[i])
            if m is not None:
                a["mesh"].append((mesh_source.points_68(m), gt.landmarks_2d[i]))
                a["cams"].append(rec[i].camera)
        active = moved_weights(gt.e)
        a["neutral"] += [expression_errors(np.zeros_like(g), g, active)[1] for g in gt.e]
        _add_expressions(a, _track_method("ours", rec, gt, model, reg, cfg)[0], gt.e, active)
        if mesh_source:
            res, _ = _track_method("ours", rec, gt, model, reg, cfg, exact=True)
            _add_expressions(x, res, gt.e, active)
    table = {d: expression_table(a["tracked"], a["true"], names) for d, a in acc.items()}
    mae = {
        d: {
            "ours": float(np.mean(a["mae"])) if a["mae"] else float("nan"),
            "neutral": float(np.mean(a["neutral"])),
            "ours_shares": mae_shares(a["shares"], names),
        }
        for d, a in acc.items()
    }
    mesh = {
        d: points_readout(model, [p for p, _ in a["mesh"]], [t for _, t in a["mesh"]], a["cams"])
        for d, a in acc.items()
        if a["mesh"]
    }
    exact = {
        d: {
            **expression_table(x["tracked"], x["true"], names),
            "mae": float(np.mean(x["mae"])) if x["mae"] else float("nan"),
        }
        for d, x in ((d, a["exact"]) for d, a in acc.items())
        if x["true"]
    }
    return table, mae, mesh, exact


MAE_SHARES_SHOWN = 4
"""How many of the largest shares of the moved-weight MAE ``bench.md`` lists per distance."""


def mae_shares(shares: list[np.ndarray], names) -> dict[str, float]:
    """``{weight: mean share}`` of the moved-weight MAE over frames (``shares``: per frame
    :func:`moved_error_shares`), largest first, weights with no share left out; the values sum
    to the frames' mean moved-weight MAE."""
    if not shares:
        return {}
    m = np.mean(np.asarray(shares, np.float64), axis=0)
    order = np.argsort(-m, kind="stable")
    return {str(names[k]): float(m[k]) for k in order if m[k] > 0}


def _add_expressions(acc: dict, res: list, e_true: np.ndarray, active: np.ndarray) -> None:
    """Append a recording's tracked weights (``res``: per-frame (landmarks, R, T, e) or None),
    their true ones, their moved-weight errors and each weight's share of those errors
    (:func:`moved_error_shares`) to ``acc``'s "tracked", "true", "mae" and "shares"."""
    for i, r in enumerate(res):
        if r is None:
            continue
        acc["tracked"].append(np.asarray(r[3], np.float64))
        acc["true"].append(np.asarray(e_true[i], np.float64))
        acc["mae"].append(expression_errors(r[3], e_true[i], active)[1])
        acc["shares"].append(moved_error_shares(r[3], e_true[i], active))


def _with_tracker(cfg: Config, **changes) -> Config:
    return dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, **changes))


def method_config(method: str, cfg: Config) -> Config:
    """The configuration a tracker method runs with (``cfg`` for the others)."""
    if method == "rgb_only":
        return _with_tracker(cfg, use_3d=False)
    if method in LANDMARK_METHODS:
        return _with_tracker(cfg, landmarks=LANDMARK_METHODS[method])
    return cfg


def _smoothed(out: list, stamps: list, restarted: list, names, tc, smiles=None) -> list:
    """``out``'s (landmarks, R, T, e, eye readings) as (landmarks, R, T, e) with e (weights
    ``names``) as ``facerecon run`` writes it with :class:`TrackerConfig` ``tc``
    (:func:`recon.smoothing.finish_expressions`; ``smiles``: the image's smile readings,
    :func:`_smile_readings`)."""
    from recon.smoothing import finish_expressions
    from recon.tracker import TRACKED

    statuses = [TRACKED if o is not None else "" for o in out]
    E = finish_expressions(
        stamps,
        statuses,
        restarted,
        [o and o[3] for o in out],
        [o and o[4] for o in out],
        names,
        tc,
        smiles,
    )
    return [o if o is None else (o[0], o[1], o[2], e) for o, e in zip(out, E, strict=True)]


def _smile_readings(rec, rig, out: list, restarted: list, names, tc):
    """The image's smile readings of a pass's ``out`` (:func:`recon.smiles.track_smiles`), or
    None without ``tc.read_smiles``."""
    from recon.smiles import track_smiles
    from recon.tracker import TRACKED

    params = [None if o is None else (o[1], o[2], o[3]) for o in out]
    statuses = [TRACKED if o is not None else "" for o in out]
    return track_smiles(rec, rig, params, statuses, restarted, names, tc)


def _exact_landmark_source(tc, truth: np.ndarray, reg):
    """The tracker's face-mesh landmark source with ``truth`` (frames, 68, 2), a render's true
    landmarks, in place of the 68 points the face mesh gives (the mesh still finds the face and
    reports its presence); ``frame`` is set to the frame's index before each frame."""
    from recon.mediapipe_landmarks import MediapipeSource

    class ExactLandmarkSource(MediapipeSource):
        frame = 0

        def points_68(self, m) -> np.ndarray:
            return np.array(truth[self.frame], np.float64)

    if tc.landmarks not in ("mediapipe", "hybrid"):
        raise ValueError(
            f"exact landmarks replace the face mesh's, and tracker.landmarks={tc.landmarks} "
            "has none: use mediapipe or hybrid"
        )
    return ExactLandmarkSource(tc, regressor=reg if tc.landmarks == "hybrid" else None)


def _track_pass(
    rec, rig, c: Config, reg, truth: np.ndarray | None = None
) -> tuple[list, list, list, dict, object]:
    """One tracker pass over ``rec`` from ``rig`` with configuration ``c`` (fresh landmark
    tools, as ``facerecon run`` makes per pass): per-frame (landmarks, R, T, e, eye readings)
    or None, the frame times, the restart flags, the timings and the final
    :class:`TrackState`. ``truth`` (frames, 68, 2): the render's true landmarks in place of the
    face mesh's (:func:`_exact_landmark_source`)."""
    from pipeline.io import with_next
    from recon.mediapipe_landmarks import landmark_tools
    from recon.tracker import TRACKED, TrackState, track_frame, tracking_threads

    if truth is None:
        source, evidence = landmark_tools(c.tracker, reg)
    else:
        source, evidence = _exact_landmark_source(c.tracker, truth, reg), None
    state = TrackState(rig)
    out, stamps, restarted = [], [], []
    times = {"regress": [], "refine": [], "identity": [], "track": []}
    with tracking_threads(c.tracker):
        # The next frame is read before the clock, as run's reader thread reads it.
        for i, (fr, nxt) in enumerate(with_next(rec[j] for j in range(len(rec)))):
            if truth is not None:
                source.frame = i
            t0 = time.perf_counter()
            state, res = track_frame(
                state,
                fr.color,
                fr.depth_m,
                fr.camera,
                reg,
                c,
                i,
                source,
                evidence,
                None if nxt is None else nxt.color,
            )
            stamps.append(fr.timestamp_s)
            restarted.append(res.restarted)
            dt = (time.perf_counter() - t0) * 1000
            for k in ("regress", "refine", "identity"):
                times[k].append(res.timing_ms.get(k, 0.0))
            # Tracking with the identity fixed: every frame, less its identity step (which is
            # 0 once the identity is done; counting only those frames left ~1 a recording).
            times["track"].append(dt - res.timing_ms.get("identity", 0.0))
            if res.status == TRACKED:
                p = res.params
                out.append((res.landmarks_2d, p.R, p.T, p.e, res.eyes))
            else:
                out.append(None)
    if hasattr(source, "close"):
        source.close()
    return out, stamps, restarted, times, state


def _track_method(
    method: str, rec, gt, model, reg, cfg: Config, exact: bool = False
) -> tuple[list, dict]:
    """Run one method over a recording: per-frame (landmarks, R, T, e) or None; timings.

    The tracker's methods run as ``facerecon run`` does: with ``tracker.second_pass`` (and the
    identity adapting), a first pass whose final identity, fixed, tracks the recording again
    from its first frame; the second pass is returned, with the first pass's identity-step
    timings (the second has none) and the second's others. ``exact`` (the tracker's methods
    only): the render's true 68 landmarks (``gt.landmarks_2d``) in place of the face mesh's."""
    from recon.fitting import SubjectRig
    from recon.mediapipe_landmarks import landmark_tools
    from recon.refine import prepare_cloud, refine
    from recon.tracker import TRACKED, TrackState, track_frame

    out, times = [], {"regress": [], "refine": [], "identity": [], "track": []}
    if method in ("ours", "rgb_only", *LANDMARK_METHODS):
        from pipeline.run import subject_rig, tracks_twice, with_identity_fixed

        c = method_config(method, cfg)
        truth = np.asarray(gt.landmarks_2d, np.float64) if exact else None
        rig = SubjectRig(model)
        first = None
        if tracks_twice(c):
            _, _, _, first, end = _track_pass(rec, rig, c, reg, truth)
            rig = subject_rig(model, end.rig.w_id)
            c = with_identity_fixed(c)
        out, stamps, restarted, times, end = _track_pass(rec, rig, c, reg, truth)
        if first is not None:
            times["identity"] = first["identity"]
        names = model.expression_names
        smiles = _smile_readings(rec, end.rig, out, restarted, names, c.tracker)
        return _smoothed(out, stamps, restarted, names, c.tracker, smiles), times
    if exact:
        raise ValueError(f"exact landmarks are for the tracker's methods, not {method!r}")
    if method == "regressor":
        from recon.tracker import _gray, regress

        rig = SubjectRig(model)
        last = None
        for i in range(len(rec)):
            fr = rec[i]
            p = regress(rig, _gray(fr.color), fr.depth_m, fr.camera, reg, last, cfg.tracker)
            lm = None if p is None else rig.landmarks_2d(p, fr.camera)
            ok = lm is not None and np.all(np.isfinite(lm)) and p.T[2] > 0.2
            out.append((lm, p.R, p.T, p.e) if ok else None)
            last = p if ok else None
        return out, times
    if method == "depth_only":
        # Rigid + expression point-to-plane ICP from the previous frame, no E2D; started (and
        # restarted) as ours is, from its landmark source.
        source, evidence = landmark_tools(cfg.tracker, reg)
        rig = SubjectRig(model)
        prev = None
        for i in range(len(rec)):
            fr = rec[i]
            if prev is None:
                _, res = track_frame(
                    TrackState(rig), fr.color, fr.depth_m, fr.camera, reg, cfg, i, source, evidence
                )
                prev = res.params if res.status == TRACKED else None
                out.append(
                    None
                    if prev is None
                    else (_model_landmarks(rig, prev, fr.camera), prev.R, prev.T, prev.e)
                )
                continue
            cloud = prepare_cloud(fr.depth_m, fr.camera, rig, prev, cfg.refine)
            res = refine(
                rig, fr.camera, cloud, prev, None, cfg.refine, w2d=0.0, rng=np.random.default_rng(i)
            )
            p = res.params
            if res.n_pairs_mean < cfg.tracker.lost_min_pairs or not np.all(np.isfinite(p.T)):
                prev = None
                out.append(None)
                continue
            prev = p
            out.append((_model_landmarks(rig, p, fr.camera), p.R, p.T, p.e))
        return out, times
    if method == "mediapipe":
        # The face mesh's own 68 points (tracked from its last frame's points, or a detection)
        # and the pose of the model fitted to them; no refinement, no depth.
        from recon.mediapipe_landmarks import MediapipeSource

        source = MediapipeSource(cfg.tracker)
        rig = SubjectRig(model)
        last_l = None
        for i in range(len(rec)):
            fr = rec[i]
            t0 = time.perf_counter()
            found = source(fr.color, None, rig, fr.camera, None, last_l)
            times["regress"].append((time.perf_counter() - t0) * 1000)
            if found is None or found.presence < cfg.tracker.min_presence:
                out.append(None)
                last_l = None
                continue
            p = found.params
            last_l = found.landmarks_68
            out.append((found.landmarks_68, p.R, p.T, p.e))
        return out, times
    raise ValueError(f"unknown tracking method {method!r}")


def add_frame_errors(acc: dict, res: list, gt) -> None:
    """Append to ``acc``'s lists each frame's landmark RMSE (``"rmse"``, nan where the method
    gave nothing), rotation (``"rot"``, deg) and translation (``"trans"``, mm) error against the
    ground truth ``gt``; ``res`` holds per frame (landmarks, R, T, e) or None."""
    from recon import metrics

    for i, r in enumerate(res):
        if r is None:
            acc["rmse"].append(np.nan)
            continue
        lm, R, T, _ = r
        acc["rmse"].append(metrics.landmark_rmse(lm, gt.landmarks_2d[i], gt.landmark_visible[i]))
        acc["rot"].append(metrics.rotation_error_deg(R, gt.R[i]))
        acc["trans"].append(metrics.translation_error_mm(T, gt.T[i]))


def frame_error_row(acc: dict) -> dict:
    """The table row of :func:`add_frame_errors`' lists: mean RMSE over frames not lost,
    lost %, median rotation and translation error."""
    from recon import metrics

    r = np.asarray(acc["rmse"])
    ok = np.isfinite(r) & (r <= metrics.LOST_RMSE_PX)
    return {
        "rmse_px": float(np.mean(r[ok])) if ok.any() else float("nan"),
        "lost_pct": metrics.lost_percent(r),
        "rot_err_deg": float(np.median(acc["rot"])) if acc["rot"] else float("nan"),
        "trans_err_mm": float(np.median(acc["trans"])) if acc["trans"] else float("nan"),
    }


def _model_landmarks(rig, p, cam) -> np.ndarray:
    from recon.fitting import FaceParams

    return rig.landmarks_2d(FaceParams(p.R, p.T, p.e), cam, with_d=False)


def bench_tracking(
    cfg: Config,
    quick: bool = False,
    progress: bool = True,
    out: Path | None = None,
    split: str = "test",
) -> dict:
    """Tables 1 and 3 of the paper, plus pose and expression errors and speed."""
    from tqdm import tqdm

    from pipeline.io import load_ground_truth, open_recording
    from pipeline.train import ensure_regressor

    out = Path(out or "out/bench")
    model = fm.load_face_model(cfg.model, progress=progress)
    reg = ensure_regressor(cfg, model, progress=progress)
    paths = _bench_recordings(cfg, out, quick, progress, split)
    acc: dict = {}
    times: dict = {"regress": [], "refine": [], "identity": [], "track": []}
    methods = _methods()
    bar = tqdm(total=len(paths) * len(methods), desc="bench tracking", disable=not progress)
    per_subject: dict = {}
    neutral: dict = {}  # the expression error of always answering neutral (all weights 0)
    for path in paths:
        rec, gt = open_recording(path), load_ground_truth(path)
        d = f"{gt.meta['distance_m']:g}"
        active = moved_weights(gt.e)
        nz = neutral.setdefault(d, {"expr": [], "expr_active": []})
        for g in gt.e:
            for k, v in zip(nz, expression_errors(np.zeros_like(g), g, active), strict=True):
                nz[k].append(v)
        ours_res: list = []  # "ours" runs first; a method with its configuration reuses it
        for m in methods:
            if m in LANDMARK_METHODS and method_config(m, cfg) == cfg:
                res, t = ours_res, {}
            else:
                res, t = _track_method(m, rec, gt, model, reg, cfg)
            if m == "ours":
                ours_res = res
                for k in times:
                    times[k] += t[k]
            a = acc.setdefault(d, {}).setdefault(
                m, {"rmse": [], "rot": [], "trans": [], "expr": [], "expr_active": []}
            )
            n_rot, n_trans = len(a["rot"]), len(a["trans"])
            add_frame_errors(a, res, gt)
            for i, r in enumerate(res):
                if r is None:
                    continue
                mae, mae_active = expression_errors(r[3], gt.e[i], active)
                a["expr"].append(mae)
                a["expr_active"].append(mae_active)
            if m == "ours" and len(a["rot"]) > n_rot:
                per_subject.setdefault(d, {})[f"seed {gt.meta['seed']}"] = {
                    "rot_err_deg": float(np.median(a["rot"][n_rot:])),
                    "trans_err_mm": float(np.median(a["trans"][n_trans:])),
                }
            bar.update()
    bar.close()
    expressions, perf_mae, mesh_points, exact = bench_expressions(
        cfg, model, reg, _performance_recordings(cfg, out, quick, split), progress
    )
    table: dict = {}
    for d, methods in acc.items():
        for m, a in methods.items():
            r = np.asarray(a["rmse"])
            table.setdefault(d, {})[m] = {
                **frame_error_row(a),
                "expr_mae": float(np.mean(a["expr"])) if a["expr"] else float("nan"),
                "expr_mae_active": (
                    float(np.mean(a["expr_active"])) if a["expr_active"] else float("nan")
                ),
                "detect_pct": float(100.0 * np.mean(np.isfinite(r))),
            }
    track_ms = float(np.median(times["track"])) if times["track"] else float("nan")
    id_ms = [t for t in times["identity"] if t > 0.05]  # frames that ran an identity sweep
    speed = {
        "regress_ms": float(np.median(times["regress"])),
        "refine_ms": float(np.median(times["refine"])),
        "identity_ms": float(np.median(id_ms)) if id_ms else 0.0,
        "track_fps": 1000.0 / track_ms if track_ms > 0 else float("nan"),
    }
    all_lost = [v["ours"]["lost_pct"] for v in table.values()]
    return {
        "tracking": table,
        "speed": speed,
        "lost_pct_all": float(np.mean(all_lost)),
        "expr_mae_neutral": {
            d: {k: float(np.mean(v)) for k, v in nz.items()} for d, nz in neutral.items()
        },
        "per_subject_ours": per_subject,
        "expressions": expressions,
        "expr_mae_active_performance": perf_mae,
        "expr_mesh_points": mesh_points,
        "expr_exact_landmarks": exact,
        "recordings": len(paths),
        "split": split,
        "frames_per_recording": len(open_recording(paths[0])),
        "regressor": reg.meta.get("stages", []),
    }


MESH_POINTS_EVERY = 10
"""Every how many frames of a performance recording the face mesh's points are fitted for
``expr_mesh_points``."""

ACTIVE_WEIGHT = 0.05
"""An expression weight counts as moved by a recording (``expr_mae_active``) when its true
value exceeds this in some frame."""


def moved_weights(e_true: np.ndarray) -> np.ndarray:
    """(N_e,) bool: the expression weights a recording's truth (frames, N_e) moves."""
    return np.asarray(e_true).max(axis=0) > ACTIVE_WEIGHT


def moved_error_shares(e: np.ndarray, e_true: np.ndarray, active: np.ndarray) -> np.ndarray:
    """(N_e,) each weight's share of one frame's moved-weight MAE (:func:`expression_errors`'
    second value): its absolute error over the number of ``active`` weights where it is active,
    0 elsewhere; the shares sum to that MAE (all 0 when none is active)."""
    err = np.abs(np.asarray(e, np.float64) - np.asarray(e_true, np.float64))
    active = np.asarray(active, bool)
    return np.where(active, err, 0.0) / max(int(active.sum()), 1)


def expression_errors(e: np.ndarray, e_true: np.ndarray, active: np.ndarray) -> tuple[float, float]:
    """Mean absolute weight error of one frame over all weights and over the ``active`` ones
    (nan when none is active)."""
    err = np.abs(np.asarray(e, np.float64) - np.asarray(e_true, np.float64))
    return float(np.mean(err)), float(np.mean(err[active])) if active.any() else float("nan")


def md_table(columns, by_distance: dict, cell) -> list[str]:
    """Markdown table lines: one row per distance, ``cell(row, column)`` formats a cell."""
    lines = ["| distance | " + " | ".join(columns) + " |", "| --- |" + " --- |" * len(columns)]
    for d, row in by_distance.items():
        lines.append(f"| {d} m | " + " | ".join(cell(row, c) for c in columns) + " |")
    return lines


def _md_tracking(r: dict) -> str:
    lines = [
        "## Tracking (synthetic, Tables 1 and 3)",
        "",
        f"{r['recordings']} recordings x {r['frames_per_recording']} frames; RMSE over "
        "frames that are not lost (RMSE <= 10 px).",
        "",
    ]
    for metric, label, fmt in (
        ("rmse_px", "Landmark RMSE (px)", "{:.2f}"),
        ("lost_pct", "Lost frames (%)", "{:.1f}"),
        ("rot_err_deg", "Median rotation error (deg)", "{:.2f}"),
        ("trans_err_mm", "Median translation error (mm)", "{:.1f}"),
        ("expr_mae", "Expression weight MAE", "{:.3f}"),
        ("expr_mae_active", "Expression weight MAE over the weights the recording moves", "{:.3f}"),
        ("detect_pct", "Frames with output (%)", "{:.1f}"),
    ):
        methods = list(next(iter(r["tracking"].values())).keys())
        lines += [f"### {label}", ""]
        lines += md_table(
            methods,
            r["tracking"],
            lambda row, m, k=metric, f=fmt: f.format(row[m].get(k, float("nan"))),
        )
        ref = r.get("expr_mae_neutral", {})
        if metric.startswith("expr_mae") and ref:
            key = metric.replace("_mae", "")
            vals = ", ".join(f"{d} m {v[key]:.3f}" for d, v in ref.items())
            lines += ["", f"Always neutral (every weight 0), for reference: {vals}."]
        lines.append("")
    perf = r.get("expressions")
    if perf:
        from pipeline.bench_expr import md_expressions

        lines += md_expressions(
            "Expressions (ours) on the performance recordings (talking, smiles, blinks, brows)",
            perf,
        )
        mae = r.get("expr_mae_active_performance", {})
        if mae:
            vals = ", ".join(
                f"{d} m {v['ours']:.3f} (neutral {v['neutral']:.3f})" for d, v in mae.items()
            )
            lines += [f"Moved-weight MAE on them: {vals}.", ""]
            parts = [
                f"{d} m "
                + ", ".join(
                    f"`{n}` {x:.4f}"
                    for n, x in list(v.get("ours_shares", {}).items())[:MAE_SHARES_SHOWN]
                )
                for d, v in mae.items()
                if v.get("ours_shares")
            ]
            if parts:
                lines += [
                    "Its largest shares by weight (each weight's error over the number of moved "
                    f"weights; they sum to the MAE): {'; '.join(parts)}.",
                    "",
                ]
        mesh = r.get("expr_mesh_points", {})
        if mesh:
            vals = "; ".join(
                f"{d} m {v['smile_corr']:.2f} / {v['smile_ratio']:.2f}, "
                f"{v['jaw_corr']:.2f} / {v['jaw_ratio']:.2f}"
                for d, v in mesh.items()
            )
            lines += [
                "The face model fitted to the face mesh's 68 points against fitted to the true "
                f"ones (every {MESH_POINTS_EVERY}th frame), smile corr / ratio, jawOpen corr / "
                f"ratio (faces-68 in `bench real`: the same on real photographs): {vals}.",
                "",
            ]
        lines += _md_exact(r.get("expr_exact_landmarks", {}), mae)
    per = r.get("per_subject_ours")
    if per:
        lines += ["### Per recording (ours): median rotation (deg) / translation (mm) error", ""]
        lines += md_table(
            sorted(next(iter(per.values()))),
            per,
            lambda row, k: f"{row[k]['rot_err_deg']:.2f} / {row[k]['trans_err_mm']:.1f}",
        )
        lines.append("")
    s = r["speed"]
    lines += [
        "### Speed (ours, this machine)",
        "",
        f"regress {s['regress_ms']:.1f} ms, refine {s['refine_ms']:.1f} ms, identity "
        f"{s['identity_ms']:.1f} ms per frame; tracking (identity fixed) "
        f"{s['track_fps']:.1f} frames/s",
        "",
    ]
    return "\n".join(lines)


EXACT_CHANNELS = ("jawOpen", "mouthSmile_L", "browInnerUp_L", "eyeBlink_L")
"""The channels whose correlation / bias :func:`_md_exact` lists."""


def _md_exact(exact: dict, mae: dict) -> list[str]:
    """Markdown: the performance recordings tracked from the true landmarks beside ours."""
    if not exact:
        return []
    lines = [
        "The same recordings tracked from the render's true 68 landmarks in place of the face "
        "mesh's (a diagnostic: what the refinement reads from exact landmarks; the gap to the "
        "rows above is the landmarks' share of the error):",
        "",
        "| distance | median corr | max abs bias | max false activity | moved-weight MAE | "
        + " | ".join(f"{c} corr / bias" for c in EXACT_CHANNELS)
        + " |",
        "| --- |" + " --- |" * (4 + len(EXACT_CHANNELS)),
    ]
    for d, r in exact.items():
        ch = r["channels"]
        ours = mae.get(d, {}).get("ours", float("nan"))
        lines.append(
            f"| {d} m | {r['median_corr']:.2f} | {r['max_abs_bias']:.3f} | "
            f"{r['max_false_activity']:.3f} | {r['mae']:.3f} (ours {ours:.3f}) | "
            + " | ".join(
                f"{ch[c]['corr']:.2f} / {ch[c]['bias']:+.3f}" if c in ch else "-"
                for c in EXACT_CHANNELS
            )
            + " |"
        )
    return lines + [""]


def _suites() -> dict:
    from pipeline.bench_batch import bench_batch, md_batch
    from pipeline.bench_real import bench_real, md_real
    from pipeline.bench_recon import bench_depth, bench_recon, bench_viz, md_depth, md_recon, md_viz
    from pipeline.bench_speed import bench_speed, md_speed

    return {
        "foundation": (bench_foundation, _md_foundation),
        "tracking": (bench_tracking, _md_tracking),
        "depth": (bench_depth, md_depth),
        "recon": (bench_recon, md_recon),
        "viz": (bench_viz, md_viz),
        "real": (bench_real, md_real),
        "batch": (bench_batch, md_batch),
        "speed": (bench_speed, md_speed),
    }


SUITE_NAMES = ("foundation", "tracking", "depth", "recon", "viz", "real", "batch", "speed")


def run_bench(
    suite: str,
    out: str | Path,
    cfg: Config,
    quick: bool = False,
    progress: bool = True,
    split: str = "test",
) -> dict:
    """Run one suite on a split's recordings and merge its results into ``out/bench.json`` and
    ``out/bench.md``."""
    if suite not in SUITE_NAMES:
        raise ValueError(f"unknown bench suite {suite!r}; known: {list(SUITE_NAMES)}")
    _check_split(split)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    suites = _suites()
    fn, _ = suites[suite]
    kw = {} if suite == "foundation" else {"out": out, "split": split}
    path = out / "bench.json"
    # bench.json is strict JSON (NaN written as null); read back, null is NaN again.
    old = _nulls_as_nan(json.loads(path.read_text())) if path.is_file() else {}
    if suite != "foundation" and old and old.get("split", "test") != split:
        raise ValueError(
            f"{path} holds the {old.get('split', 'test')!r} split; write the {split!r} split "
            "to another folder"
        )
    result = fn(cfg, quick=quick, progress=progress, **kw)
    data = _merge_result(old, suite, result)
    if suite != "foundation":
        data["split"] = split
    data["machine"] = {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
    }
    atomic.write_json(path, data, indent=2)
    md = [
        "# facerecon benchmark",
        "",
        f"Machine: {data['machine']['platform']}, "
        f"{data['machine']['cpus']} CPUs, Python {data['machine']['python']}; "
        f"recordings of the {data.get('split', 'test')} split",
        "",
    ]
    md += [suites[k][1](data["suites"][k]) for k in SUITE_NAMES if k in data["suites"]]
    atomic.write_text(out / "bench.md", "\n".join(md))
    return result


def _nulls_as_nan(x):
    """JSON read back with every null as NaN (the benchmark writes a NaN as null)."""
    if x is None:
        return float("nan")
    if isinstance(x, dict):
        return {k: _nulls_as_nan(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_nulls_as_nan(v) for v in x]
    return x


def _merge_result(data: dict, suite: str, result: dict) -> dict:
    """``bench.json``'s content with one suite's result merged in (see the module docstring);
    a file written before ``suites`` existed (each key a suite's whole result) is read too."""
    if "suites" not in data:
        data = {"suites": {k: v for k, v in data.items() if k in SUITE_NAMES}}
        for res in data["suites"].values():
            data.setdefault("speed", {}).update(res.get("speed", {}))
        for k, res in data["suites"].items():
            data[k] = res.get(k, res)
    data["suites"][suite] = result
    data[suite] = result.get(suite, result)
    data.setdefault("speed", {}).update(result.get("speed", {}))
    return data
