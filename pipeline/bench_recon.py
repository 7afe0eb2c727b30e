"""Benchmark suites ``depth`` (the paper's Table 4) and ``recon`` (fused-surface error).

Both run on the tracking suite's synthetic test recordings (``DIR/data``, the same seeds and
distances) and track each recording once with the full tracker through the product's own path
(:func:`pipeline.run.run_recording` into ``DIR/runs/NAME``, cached and resumable).

depth: per tracked frame, depth MAE (mm) against the true depth over face pixels where the raw
depth and the prior are both valid, for ``raw``; ``color_guided`` (eq. 16 with lambda_f = 0);
``bs_surface`` (V, the tracked blendshape's depth), ``drwfp`` (the face-prior filter with the
defaults) and ``drwfp_plain`` (the same with the paper's plain V: no prior correction,
lambda_f = 1).

recon: per recording, TSDF meshes fused from all tracked frames and cleaned like the product
does (``tsdf_raw``: raw depth, rigid; ``tsdf_drwfp``: filtered for the fusion
(``fusion.prior_correction_sigma_px``), rigid; ``tsdf_drwfp_neutralised``: the same, and
expression-neutralised, the product's default) and the
tracked subject's neutral blendshape (``bs_surface``), against the subject's true neutral
surface over the front of the face (the face area's vertices whose normal points forward,
n_z > 0 in the model frame: under the chin and behind the jaw line no camera in front sees),
after a rigid alignment (:func:`recon.metrics.face_surface_error`). Accuracy (mean, median,
p95) is measured from the reconstruction to the truth, so it only covers what was
reconstructed; completeness and the chamfer distance (the mean of both directions) count what
is missing too. ``moving_mean_mm`` is the mean accuracy near the true vertices the recording's
expressions move by more than ``MOVING_MM`` (where rigid and neutralised fusion differ).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.bench import md_table
from recon import face_model as fm
from recon import metrics
from recon.config import Config
from recon.geometry import vertex_normals

log = logging.getLogger(__name__)

DEPTH_METHODS = ("raw", "color_guided", "bs_surface", "drwfp", "drwfp_plain")
RECON_METHODS = ("tsdf_raw", "tsdf_drwfp", "tsdf_drwfp_neutralised", "bs_surface")


@dataclass(frozen=True)
class _DepthBox:
    """A depth map kept as the box that holds its non-zero pixels."""

    crop: np.ndarray
    corner: tuple[int, int]
    shape: tuple[int, int]

    @classmethod
    def of(cls, depth: np.ndarray) -> _DepthBox:
        from recon.fusion import depth_box

        box = depth_box(depth)
        if box is None:
            return cls(np.zeros((0, 0), np.float32), (0, 0), depth.shape)
        r0, r1, c0, c1 = box
        return cls(depth[r0:r1, c0:c1].astype(np.float32), (r0, c0), depth.shape)

    def full(self) -> np.ndarray:
        out = np.zeros(self.shape, np.float32)
        r0, c0 = self.corner
        out[r0 : r0 + self.crop.shape[0], c0 : c0 + self.crop.shape[1]] = self.crop
        return out


def _tracked_runs(
    cfg: Config,
    out: Path,
    quick: bool,
    progress: bool,
    regressor_path: str = "",
    split: str = "test",
):
    """Bench recordings with their tracks: [(path, track dict, gt)]."""
    from pipeline.bench import _bench_recordings
    from pipeline.io import load_ground_truth
    from pipeline.run import run_recording

    runs = []
    for p in _bench_recordings(cfg, out, quick, progress, split):
        run_dir = out / "runs" / p.name
        run_recording(p, run_dir, cfg, regressor_path=regressor_path, progress=False)
        runs.append((p, json.loads((run_dir / "track.json").read_text()), load_ground_truth(p)))
    return runs


MOVING_MM = 3.0
"""``moving_mean_mm`` measures the reconstruction near the true face vertices that the
recording's expressions move farther than this at some frame (mouth, jaw, brows): where rigid
fusion averages several shapes and neutralised fusion should not."""


def _expression_motion_mm(true_model: fm.FaceModel, gt) -> np.ndarray:
    """(N_v,) the largest expression displacement of each true vertex over the recording, mm."""
    dB = true_model.blendshapes(gt.identity).dB  # (N_e, N_v, 3)
    out = np.zeros(dB.shape[1], np.float32)
    for e in gt.e:
        out = np.maximum(out, np.linalg.norm(np.tensordot(e, dB, axes=1), axis=1))
    return 1000.0 * out


def _tracked_frames(model, bs, track: dict, rec, cfg: Config, step: int = 1, neutralise=False):
    """Each tracked frame with its depth stages through the product's own path
    (:func:`pipeline.reconstruct.frame_depth`): (frame record, frame, FrameDepth)."""
    from pipeline.reconstruct import frame_depth

    for f in track["frames"][::step]:
        if f["status"] != "tracked":
            continue
        fr = rec[f["index"]]
        fd = frame_depth(model, bs, f, fr.color, fr.depth_m, fr.camera, cfg, neutralise=neutralise)
        if fd.prior.roi is not None:
            yield f, fr, fd


def bench_depth(
    cfg: Config,
    quick: bool = False,
    progress: bool = True,
    out: Path | None = None,
    regressor_path: str = "",
    split: str = "test",
):
    """Depth MAE per distance and method (Table 4), and the filter's time per frame."""
    from tqdm import tqdm

    from pipeline.io import open_recording
    from recon.depth_filter import color_guided_depth, expand_roi, recover_depth

    out = Path(out or "out/bench")
    model = fm.load_face_model(cfg.model, progress=progress)
    runs = _tracked_runs(cfg, out, quick, progress, regressor_path, split)
    acc: dict = {}
    filter_ms = []
    step = 2 if quick else 1
    for path, track, gt in tqdm(runs, desc="bench depth", disable=not progress):
        rec = open_recording(path)
        bs = model.blendshapes(np.asarray(track["identity"], np.float32))
        d = f"{gt.meta['distance_m']:g}"
        a = acc.setdefault(d, {m: [] for m in DEPTH_METHODS})
        for f, fr, fd in _tracked_frames(model, bs, track, rec, cfg, step):
            i, prior = f["index"], fd.prior
            box = expand_roi(prior.roi, cfg.depth_filter.margin_px, fr.depth_m.shape)
            drwfp = fd.filtered_m
            filter_ms.append(fd.timing_ms["filter"])
            cg = color_guided_depth(fr.depth_m, fr.color, box, cfg.depth_filter)
            plain_cfg = dataclasses.replace(cfg.depth_filter, prior_correction_sigma_px=0.0)
            plain = recover_depth(fr.depth_m, fr.color, prior.depth_m, box, plain_cfg, 1.0)
            true = gt.depth_true(i)
            face = (gt.mask(i) == 1) & (fr.depth_m > 0) & (prior.depth_m > 0)
            outs = (fr.depth_m, cg, prior.depth_m, drwfp, plain)
            for m, dm in zip(DEPTH_METHODS, outs, strict=True):
                a[m].append(metrics.depth_mae_mm(dm, true, face))
    table = {
        d: {m: float(np.nanmean(v)) if v else float("nan") for m, v in a.items()}
        for d, a in acc.items()
    }
    return {
        "depth": table,
        "speed": {"filter_ms": float(np.median(filter_ms)) if filter_ms else float("nan")},
        "recordings": len(runs),
    }


def bench_recon(
    cfg: Config,
    quick: bool = False,
    progress: bool = True,
    out: Path | None = None,
    regressor_path: str = "",
    split: str = "test",
):
    """Fused-surface error per distance and method, and TSDF integration time per frame."""
    from tqdm import tqdm

    from pipeline.io import open_recording
    from recon.fusion import FaceFusion, head_mask
    from recon.mesh import clean_mesh

    out = Path(out or "out/bench")
    model = fm.load_face_model(cfg.model, progress=progress)
    true_model = fm.load_face_model(cfg.model, n_identity=cfg.synth.n_identity, progress=False)
    runs = _tracked_runs(cfg, out, quick, progress, regressor_path, split)
    acc: dict = {}
    fuse_ms, neut_ms = [], []
    for path, track, gt in tqdm(runs, desc="bench recon", disable=not progress):
        rec = open_recording(path)
        w_id = np.asarray(track["identity"], np.float32)
        bs = model.blendshapes(w_id)
        cam = rec[0].camera
        # The product's volume (neutralised) is integrated and timed alone, as `facerecon run`
        # does; the two rigid baselines keep their depth boxes and are fused afterwards.
        vols = {m: FaceFusion(cam, cfg.fusion) for m in RECON_METHODS[:3]}
        later: dict[str, list] = {m: [] for m in RECON_METHODS[:2]}
        for f, fr, fd in _tracked_frames(model, bs, track, rec, cfg, neutralise=True):
            R, T = np.asarray(f["R"]), np.asarray(f["T"])
            neut_ms.append(fd.timing_ms["neutralise"])
            t0 = time.perf_counter()
            vols["tsdf_drwfp_neutralised"].integrate(fd.fuse_m, fr.color, R, T)
            fuse_ms.append((time.perf_counter() - t0) * 1e3)
            for m, dm in (
                ("tsdf_raw", np.where(head_mask(fd.prior, fr.depth_m, cfg.fusion), fr.depth_m, 0)),
                (
                    "tsdf_drwfp",
                    np.where(
                        head_mask(fd.prior, fd.fusion_source_m, cfg.fusion), fd.fusion_source_m, 0
                    ),
                ),
            ):
                later[m].append((_DepthBox.of(dm), f["index"], R, T))
        for m, frames in later.items():
            for box, i, R, T in frames:
                vols[m].integrate(box.full(), rec[i].color, R, T)
        true_V = true_model.shape(gt.identity, np.zeros(true_model.n_exp, np.float32))
        face = true_model.sets.face
        n_true = vertex_normals(true_V, true_model.render_triangles)
        front = face[n_true[face, 2] > 0]
        moving = front[_expression_motion_mm(true_model, gt)[front] > MOVING_MM]
        d = f"{gt.meta['distance_m']:g}"
        a = acc.setdefault(d, {m: [] for m in RECON_METHODS})
        meshes = {m: clean_mesh(v.extract(), cfg.mesh) for m, v in vols.items()}
        for m in RECON_METHODS:
            if m == "bs_surface":
                V, F = bs.B0.astype(np.float64), model.render_triangles
            else:
                V, F = meshes[m].vertices, meshes[m].triangles
            err = metrics.face_surface_error(
                V, F, true_V, true_model.render_triangles, front, moving_idx=moving
            )
            a[m].append(err)
    table: dict = {}
    for d, a in acc.items():
        for m, errs in a.items():
            table.setdefault(d, {})[m] = {
                "mean_mm": float(np.nanmean([x.distance.mean_mm for x in errs])),
                "median_mm": float(np.nanmean([x.distance.median_mm for x in errs])),
                "p95_mm": float(np.nanmean([x.distance.p95_mm for x in errs])),
                "complete_pct": float(np.mean([x.distance.complete_pct for x in errs])),
                "chamfer_mm": float(np.nanmean([x.distance.chamfer_mm for x in errs])),
                "align_mm": float(np.nanmean([x.align_mm for x in errs])),
                "moving_mean_mm": float(np.nanmean([x.moving_mean_mm for x in errs])),
            }
    return {
        "recon": table,
        "speed": {
            "fuse_ms": float(np.median(fuse_ms)) if fuse_ms else float("nan"),
            "neutralise_ms": float(np.median(neut_ms)) if neut_ms else float("nan"),
        },
        "recordings": len(runs),
    }


def md_depth(r: dict) -> str:
    lines = [
        "## Depth recovery (synthetic, Table 4)",
        "",
        f"Depth MAE (mm) over face pixels with raw depth and prior, {r['recordings']} recordings.",
        "",
        *md_table(DEPTH_METHODS, r["depth"], lambda row, m: f"{row[m]:.2f}"),
    ]
    lines += ["", f"Face-prior filter: {r['speed']['filter_ms']:.2f} ms per frame.", ""]
    return "\n".join(lines)


def md_recon(r: dict) -> str:
    lines = [
        "## Fused face surface (synthetic)",
        "",
        "Against the true neutral face over the front of the face area, after a rigid "
        "alignment "
        f"(align = RMS move of that alignment); {r['recordings']} recordings.",
        "",
    ]
    for key, label, fmt in (
        ("mean_mm", "Mean distance (mm)", "{:.2f}"),
        ("median_mm", "Median distance (mm)", "{:.2f}"),
        ("p95_mm", "95th percentile (mm)", "{:.2f}"),
        ("complete_pct", "Completeness (% of the true face within 2 mm)", "{:.1f}"),
        ("chamfer_mm", "Chamfer distance (mm, mean of both directions)", "{:.2f}"),
        ("align_mm", "Alignment move (mm)", "{:.2f}"),
        (
            "moving_mean_mm",
            f"Mean distance where the expressions move the face more than {MOVING_MM:g} mm (mm)",
            "{:.2f}",
        ),
    ):
        lines += [f"### {label}", ""]
        lines += md_table(
            RECON_METHODS, r["recon"], lambda row, m, k=key, f=fmt: f.format(row[m][k])
        )
        lines.append("")
    s = r["speed"]
    lines += [
        f"TSDF integration {s['fuse_ms']:.2f} ms per frame; head mask and neutralisation "
        f"{s['neutralise_ms']:.2f} ms per frame.",
        "",
    ]
    return "\n".join(lines)


def bench_viz(
    cfg: Config,
    quick: bool = False,
    progress: bool = True,
    out: Path | None = None,
    split: str = "test",
):
    """What logging to rerun costs: one benchmark recording at 2 m tracked and reconstructed
    from scratch twice, without and with the observer (the same work ``facerecon run`` does)."""
    import shutil

    from pipeline.bench import _bench_recordings
    from pipeline.reconstruct import reconstruct
    from pipeline.run import run_recording
    from pipeline.viz import RerunObserver

    out = Path(out or "out/bench")
    model = fm.load_face_model(cfg.model, progress=progress)
    recs = _bench_recordings(cfg, out, quick, progress, split)
    path = next(p for p in recs if p.name.startswith("d2_"))
    res = {}
    for mode in ("plain", "logged"):
        d = out / "viz" / mode
        shutil.rmtree(d, ignore_errors=True)
        obs = (
            RerunObserver(d / "run.rrd", recording_name=path.name, export=cfg.export)
            if mode == "logged"
            else None
        )
        t0 = time.perf_counter()
        s = run_recording(path, d, cfg, progress=False, observer=obs)
        reconstruct(path, d, cfg, model, progress=False, observer=obs)
        if obs is not None:
            obs.close()
        res[mode] = {"seconds": time.perf_counter() - t0, "frames": s.frames}
        if obs is not None:
            res[mode]["logging_s"] = obs.seconds
            res[mode]["rrd_mb"] = (d / "run.rrd").stat().st_size / 1e6
    return {
        "recording": path.name,
        "frames": res["plain"]["frames"],
        "run_s": res["plain"]["seconds"],
        "run_logged_s": res["logged"]["seconds"],
        "logging_s": res["logged"]["logging_s"],
        "ratio": res["logged"]["seconds"] / res["plain"]["seconds"],
        "rrd_mb": res["logged"]["rrd_mb"],
    }


def md_viz(r: dict) -> str:
    return "\n".join(
        [
            "## Rerun logging overhead",
            "",
            f"{r['recording']} ({r['frames']} frames), tracked and reconstructed from scratch: "
            f"{r['run_s']:.1f} s without logging, {r['run_logged_s']:.1f} s with it "
            f"({r['ratio']:.2f}x; the observer's own time {r['logging_s']:.1f} s); "
            f"run.rrd {r['rrd_mb']:.0f} MB.",
            "",
        ]
    )
