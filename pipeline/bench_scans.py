"""The ``james`` and ``sfm`` parts of ``bench real``: faces that are not the tracker's face
model, rendered under the synthetic benchmark's protocol (:mod:`recon.scan_render`).

- ``james``: menpo3d's textured scan of a real person (``james/``), rigid, its own texture;
  2 motion seeds x 60 frames per distance (``quick``: 1 x 30).
- ``sfm``: Surrey Face Model subjects (``sfm/``): random shapes, the 6 expression blendshapes
  animated, a painted albedo; 9 subjects x 60 frames per distance (``quick``: 1 x 30). iBUG
  points 61 and 65 (the inner mouth corners, 0-based 60 and 64) are not defined on the SFM and
  are left out of every metric; its jaw points are placed on the outline contour
  (:func:`recon.scans.sfm_jaw_vertices`) and slide onto the silhouette.

Recordings are written (once, then reused) under ``OUT/data/real-james-d<distance>_s<seed>``
and ``OUT/data/real-sfm-d<distance>_s<seed>`` in the project's folder format with ground truth
(``facerecon run`` reads them). Each method tracks each recording frame by frame from a fresh
state, depth given, as ``facerecon run`` does (by default twice: ``tracker.second_pass``).
Reported per distance (1.5, 2.0, 2.5 m) and method:

- ``rmse_px``: mean over frames that are not lost of the landmark RMSE over the visible defined
  landmarks; a frame is lost when it is not reported ``tracked`` or its RMSE exceeds
  ``recon.metrics.LOST_RMSE_PX``; ``rmse_inner_px``, the same over the inner 51 (no jaw: the
  scan's annotated jaw points against the model's silhouette points); ``lost_pct``;
- ``rmse_offset_free_px``: the same mean after each landmark's mean error over its
  recording's frames that are not lost is taken off (:func:`recon.metrics.offset_free_rmse`):
  a diagnostic of how much of ``rmse_px`` is a constant per-landmark offset (where the scan's
  or the SFM's landmark definitions place a point, and the subject's shape as the model holds
  it) rather than error that changes from frame to frame;
- ``nme_pct``: mean over tracked frames of the mean error of the visible defined inner points
  (17-67) over the true outer-eye-corner distance, per cent; ``wrong_tracked``: tracked frames
  whose NME exceeds ``bench_real.WRONG_NME_PCT``;
- ``rot_err_deg``: median over tracked frames of the rotation error after the best constant
  rotation offset per recording (the face's own frame is not the model's: Q maximises
  ``sum trace(Q^T R_track^T R_true)``, from the SVD of ``sum R_track^T R_true``);
- ``trans_err_mm``: median over tracked frames of the translation error after the best constant
  offset in the head frame per recording (``T_true ~ T_track + R_true d``, least squares).

Methods as the rest of ``bench real`` (``bench_real.REAL_METHODS``; ``mediapipe`` scores the
mediapipe source's own points, ``FrameResult.tracked_2d``); a method whose tracker configuration
equals an earlier one's reuses its run.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import cv2
import numpy as np

from pipeline.bench_real import WRONG_NME_PCT, data_dir, run_methods
from pipeline.config import to_dict
from pipeline.io import GT_DEPTH_SCALE, load_ground_truth, open_recording
from pipeline.synthesize import prepare_truth_folder, write_truth_frames
from recon import face_model as fm
from recon import metrics, scans
from recon.config import Config
from recon.scan_render import render_scan_frame, scan_scene, scan_trajectory

log = logging.getLogger(__name__)

SCAN_DISTANCES_M = (1.5, 2.0, 2.5)
JAMES_SEEDS = (300, 301)
"""Motion (and scene) seeds of the james recordings: apart from the synthetic splits (100-104,
200-204) and the regressor's training seeds (1000 on)."""
SFM_SEEDS = tuple(range(310, 319))
"""Seeds of the SFM subjects (shape, colours, motion, scene): 9 subjects, apart from the SFM
validation subjects (320 on). Until 2026-12-24 the first 3 only: on 3 subjects the expression
reads were no measurement (``surprise`` -> brows up read 0.14-0.77 at 1.5 m across small
changes of the tracker, and triples of validation subjects tracked with one setting spread
0.44-0.90)."""
SCAN_FRAMES = 60
QUICK_FRAMES = 30


# --------------------------------------------------------------------------------------------
# Loading


def read_texture(path: Path) -> np.ndarray:
    """An 8-bit texture image as (H, W, 3) float32 RGB in [0, 1]."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FileNotFoundError(f"cannot read the texture image {path}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / np.float32(255.0)


def load_james(folder: Path, model: fm.FaceModel) -> scans.Scan:
    """menpo3d's james scan (``james.obj``, ``james.jpg``, ``james.ljson``) in the model frame."""
    V, tris, uv = scans.parse_obj_textured((folder / "james.obj").read_bytes())
    lm = scans.parse_ljson((folder / "james.ljson").read_text())
    if lm.shape != (scans.N_LANDMARKS, 3):
        raise ValueError(f"{folder / 'james.ljson'}: expected 68 3D points, got {lm.shape}")
    return scans.make_james(V, tris, uv, read_texture(folder / "james.jpg"), lm, model)


@dataclasses.dataclass(frozen=True)
class SfmFiles:
    """The Surrey Face Model's parts as eos ships them (``sfm/``).

    Attributes:
        shape_model: the shape PCA model, millimetres.
        expression_names: the 6 blendshapes' names.
        expression_deltas_mm: (6, N, 3) their vertex offsets at weight 1, millimetres.
        ibug_vertex: (68,) vertex per iBUG landmark, -1 undefined.
        contours: (right, left) outline contour vertices.
    """

    shape_model: scans.PcaShapeModel
    expression_names: tuple[str, ...]
    expression_deltas_mm: np.ndarray
    ibug_vertex: np.ndarray
    contours: tuple[np.ndarray, np.ndarray]


def load_sfm(folder: Path) -> SfmFiles:
    """Parse ``sfm_shape_3448.bin``, ``expression_blendshapes_3448.bin``, ``ibug_to_sfm.txt``
    and ``sfm_model_contours.json``, checking that they fit together."""
    shape = scans.parse_eos_shape_model((folder / "sfm_shape_3448.bin").read_bytes())
    names, deltas = scans.parse_eos_blendshapes(
        (folder / "expression_blendshapes_3448.bin").read_bytes()
    )
    n = len(shape.mean)
    if deltas.shape[1] != n:
        raise ValueError(f"{folder}: blendshapes of {deltas.shape[1]} vertices, model of {n}")
    ibug = scans.parse_ibug_to_sfm((folder / "ibug_to_sfm.txt").read_text())
    contours = scans.parse_sfm_contours((folder / "sfm_model_contours.json").read_text())
    if ibug.max() >= n or max(c.max() for c in contours) >= n:
        raise ValueError(f"{folder}: landmark or contour vertices beyond the model's {n}")
    return SfmFiles(shape, names, deltas, ibug, contours)


def sfm_subject(sfm: SfmFiles, model: fm.FaceModel, seed: int) -> scans.Scan:
    """The SFM subject of ``seed`` in the model frame."""
    return scans.make_sfm_subject(
        sfm.shape_model,
        sfm.expression_names,
        sfm.expression_deltas_mm,
        sfm.ibug_vertex,
        sfm.contours,
        model,
        np.random.default_rng([seed, 4]),
        f"sfm-{seed}",
    )


# --------------------------------------------------------------------------------------------
# Recordings


def write_scan_recording(
    out: Path, scan: scans.Scan, cfg: Config, source: str, progress: bool = False
) -> Path:
    """Render ``scan`` under ``cfg.synth`` into ``out`` (project format with ``gt/``), reusing
    the frames already there for the same settings."""
    sc = cfg.synth
    meta = {
        "generator": "facerecon bench real",
        "scan": scan.name,
        "source": source,
        "frames": sc.frames,
        "seed": sc.seed,
        "distance_m": sc.distance_m,
        "expression_names": list(scan.expression_names),
        "identity": [float(x) for x in scan.coefficients],
        "defined": scan.defined.tolist(),
        "gt_depth_units_per_m": GT_DEPTH_SCALE,
        "synth": to_dict(sc),
    }
    scene, traj = scan_scene(sc), scan_trajectory(scan, sc)
    prepare_truth_folder(out, meta, overwrite=True)
    write_truth_frames(
        out,
        scene.camera,
        traj.timestamps_s,
        lambda todo: (render_scan_frame(scan, scene, traj, i, sc) for i in todo),
        cfg.recording.depth_scale,
        progress,
    )
    return out


def scan_recordings(
    kind: str, cfg: Config, model: fm.FaceModel, out: Path, quick: bool, progress: bool
) -> list[Path]:
    """The recordings of ``kind`` ("james" or "sfm"), written under ``out/data`` when missing."""
    folder = data_dir() / kind
    seeds = {"james": JAMES_SEEDS, "sfm": SFM_SEEDS}[kind]
    seeds, n_frames = (seeds[:1], QUICK_FRAMES) if quick else (seeds, SCAN_FRAMES)
    sfm = load_sfm(folder) if kind == "sfm" else None
    james = load_james(folder, model) if kind == "james" else None
    paths = []
    for seed in seeds:
        scan = james if sfm is None else sfm_subject(sfm, model, seed)
        for d in SCAN_DISTANCES_M:
            sc = dataclasses.replace(cfg.synth, frames=n_frames, distance_m=d, seed=seed)
            p = out / "data" / f"real-{kind}-d{d:g}_s{seed}"
            paths.append(
                write_scan_recording(
                    p, scan, dataclasses.replace(cfg, synth=sc), str(folder), progress
                )
            )
    return paths


# --------------------------------------------------------------------------------------------
# Metrics


def nme_visible_pct(pred: np.ndarray, true: np.ndarray, visible: np.ndarray) -> float:
    """Mean error of the visible inner points (17-67) / true outer-eye-corner distance, per
    cent (``bench_real.nme_pct`` restricted to the landmarks a render can score)."""
    iod = float(np.linalg.norm(true[36] - true[45]))
    inner = np.zeros(len(true), bool)
    inner[17:] = True
    sel = inner & np.asarray(visible, bool)
    if not sel.any() or not np.isfinite(iod) or iod <= 0:
        return float("nan")
    return 100.0 * float(np.linalg.norm(pred[sel] - true[sel], axis=1).mean()) / iod


def best_rotation_offset(R_track: np.ndarray, R_true: np.ndarray) -> np.ndarray:
    """The constant rotation Q minimising ``sum ||R_track Q - R_true||_F^2`` over frames
    (N, 3, 3): the chordal mean of ``R_track^T R_true`` (SVD projection onto SO(3))."""
    M = np.einsum("nji,njk->ik", R_track, R_true)
    U, _, Vt = np.linalg.svd(M)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def best_head_offset(R_true: np.ndarray, T_track: np.ndarray, T_true: np.ndarray) -> np.ndarray:
    """The constant head-frame offset d (3,) minimising ``sum ||T_track + R_true d - T_true||^2``
    over frames, metres."""
    return np.einsum("nji,nj->i", R_true, T_true - T_track) / len(T_true)


@dataclasses.dataclass(frozen=True)
class TrackedFrame:
    """What a method gave for one frame.

    Attributes:
        status: the tracker's status ("tracked", "lost", "no_face").
        landmarks_2d: (68, 2) the fitted model's landmarks, pixels, or None.
        source_2d: (68, 2) the landmark source's own points (``FrameResult.tracked_2d``), or None.
        R, T: (3, 3) and (3,) metres, the tracked head pose, or None.
        e: (N_e,) the tracked expression weights, or None.
        eyes: the frame's eye readings (``FrameResult.eyes``), or None.
    """

    status: str
    landmarks_2d: np.ndarray | None
    source_2d: np.ndarray | None
    R: np.ndarray | None
    T: np.ndarray | None
    e: np.ndarray | None = None
    eyes: tuple | None = None


def _track_recordings(
    paths: list[Path], cfg: Config, model: fm.FaceModel, reg, progress: bool
) -> dict[str, list[list[TrackedFrame]]]:
    """Per method, per recording, per frame: the track from a fresh state, depth given, made
    as ``facerecon run`` makes it (with ``tracker.second_pass``, the second of two passes:
    from the first frame again with the first pass's final identity fixed; runs with equal
    tracker configurations are shared)."""
    from pipeline.run import subject_rig, tracks_twice, with_identity_fixed
    from recon.fitting import SubjectRig
    from recon.smiles import track_smiles
    from recon.smoothing import finish_expressions
    from recon.tracker import TrackState, track_frame

    recs = [open_recording(p) for p in paths]

    def one_pass(rec, rig, c, source, evidence, bar):
        state, frames, stamps, restarted = TrackState(rig), [], [], []
        for fr in rec:
            args = (fr.color, fr.depth_m, fr.camera, reg, c, fr.index, source)
            state, res = track_frame(state, *args, evidence)
            stamps.append(fr.timestamp_s)
            restarted.append(res.restarted)
            p = res.params
            frames.append(
                TrackedFrame(
                    res.status,
                    res.landmarks_2d,
                    res.tracked_2d,
                    None if p is None else np.asarray(p.R),
                    None if p is None else np.asarray(p.T),
                    None if p is None else np.asarray(p.e, np.float64),
                    res.eyes,
                )
            )
            bar.update()
        return frames, stamps, restarted, state

    def run_one(c, source, evidence, bar) -> list[list[TrackedFrame]]:
        per_rec = []
        for rec in recs:
            rig, ci = SubjectRig(model), c
            if tracks_twice(c):
                end = one_pass(rec, rig, c, source, evidence, bar)[3]
                rig = subject_rig(model, end.rig.w_id)
                ci = with_identity_fixed(c)
            frames, stamps, restarted, end = one_pass(rec, rig, ci, source, evidence, bar)
            smiles = track_smiles(
                rec,
                end.rig,
                [None if f.e is None else (f.R, f.T, f.e) for f in frames],
                [f.status for f in frames],
                restarted,
                model.expression_names,
                ci.tracker,
            )
            E = finish_expressions(  # as ``facerecon run`` writes them
                stamps,
                [f.status for f in frames],
                restarted,
                [f.e for f in frames],
                [f.eyes for f in frames],
                model.expression_names,
                ci.tracker,
                smiles,
            )
            per_rec.append([dataclasses.replace(f, e=e) for f, e in zip(frames, E, strict=True)])
        return per_rec

    frames = sum(len(r) for r in recs) * (2 if tracks_twice(cfg) else 1)
    return run_methods(cfg, reg, run_one, frames, progress)


BROWS_UP = ("browInnerUp_L", "browInnerUp_R", "browOuterUp_L", "browOuterUp_R")
"""The tracked weights of a brow raise."""
SFM_EXPRESSION_READS = {
    "happiness -> smile": ("happiness", ("mouthSmile_L", "mouthSmile_R")),
    "surprise -> jawOpen": ("surprise", ("jawOpen",)),
    "surprise -> brows up": ("surprise", BROWS_UP),
}
"""What an SFM expression should drive: (its name, the tracked weights whose mean it should
move), scored as the correlation over the tracked frames of a distance."""


BROW_RISE_READ = "brow rise -> brows up"
"""The label of the read against how far the subject's brow landmarks truly rise: every SFM
expression moves the brows (``fear`` raises them by a third of ``surprise``'s rise, ``disgust``
lowers them), which ``surprise -> brows up`` counts as errors."""


BROW_NARROW_READ = "brows drawn together -> frown"
"""The label of the read against how far the subject's inner brow landmarks truly draw
together (iBUG 22 and 23): ``anger`` by 4.8 mm at weight 1, ``disgust`` 3.8 (and 1.3 mm down),
``fear`` and ``sadness`` 2.6 (raising the brows), against the frown weights (a unit
``browDown`` of the ICT face draws them together by ~4.5 mm and lowers them by ~2.5)."""


def expression_reads(
    names: list[str],
    gts: list,
    per_rec: list[list[TrackedFrame]],
    brow_rise_mm: dict[str, float] | None = None,
    brow_narrowing_mm: dict[str, float] | None = None,
) -> dict[str, float]:
    """Correlation of each :data:`SFM_EXPRESSION_READS` pair over the tracked frames of the
    recordings ``gts`` (their ``meta["expression_names"]`` say which true weight is which);
    with ``brow_rise_mm`` (each true expression's rise of the brow landmarks at weight 1, mm),
    also :data:`BROW_RISE_READ`: the true weights' rise against the mean tracked raise; with
    ``brow_narrowing_mm`` (how far each draws the inner brow landmarks together, mm), also
    :data:`BROW_NARROW_READ`: that narrowing against the mean tracked frown."""
    from recon.tracker import TRACKED

    reads = dict(SFM_EXPRESSION_READS)
    if brow_rise_mm is not None:
        reads[BROW_RISE_READ] = (brow_rise_mm, BROWS_UP)
    if brow_narrowing_mm is not None:
        reads[BROW_NARROW_READ] = (brow_narrowing_mm, fm.FROWN_WEIGHTS)
    out = {}
    for label, (truth, tracked_names) in reads.items():
        xs, ys = [], []
        for gt, frames in zip(gts, per_rec, strict=True):
            tn = list(gt.meta.get("expression_names", []))
            if isinstance(truth, dict):  # a share for every true weight, or no read
                w = [truth[n] for n in tn] if tn and set(tn) <= set(truth) else None
            else:  # one true weight
                w = [float(n == truth) for n in tn] if truth in tn else None
            if w is None or not all(n in names for n in tracked_names):
                continue
            k = [names.index(n) for n in tracked_names]
            for i, f in enumerate(frames):
                if f.e is not None and f.status == TRACKED:
                    xs.append(float(np.mean(f.e[k])))
                    ys.append(float(np.dot(gt.e[i], w)))
        x, y = np.asarray(xs), np.asarray(ys)
        ok = len(x) > 2 and x.std() > 1e-9 and y.std() > 1e-9
        out[label] = float(np.corrcoef(x, y)[0, 1]) if ok else float("nan")
    return out


def scan_metrics(
    paths: list[Path],
    tracks: dict[str, list[list[TrackedFrame]]],
    expression_names: list[str] | None = None,
    brow_rise_mm: dict[str, float] | None = None,
    brow_narrowing_mm: dict[str, float] | None = None,
) -> dict:
    """``{"<distance>": {"<method>": metrics}}`` (module docstring) from the tracks of
    :func:`_track_recordings` on ``paths`` (``brow_rise_mm``, ``brow_narrowing_mm``:
    :func:`expression_reads`')."""
    from recon.tracker import TRACKED

    gts = [load_ground_truth(p) for p in paths]
    table: dict = {}
    for method, per_rec in tracks.items():
        own = method == "mediapipe"  # the network's own points, not the fitted model's
        acc: dict = {}
        for gt, frames in zip(gts, per_rec, strict=True):
            a = acc.setdefault(
                f"{gt.meta['distance_m']:g}",
                {
                    **{k: [] for k in ("rmse", "inner", "nme", "rot", "trans", "free")},
                    "wrong": 0,
                    "frames": 0,
                },
            )
            a["frames"] += len(frames)
            ok = [i for i, f in enumerate(frames) if f.status == TRACKED]
            scored = []  # (frame, landmarks) of this recording's frames that are not lost
            for i, f in enumerate(frames):
                if f.status != TRACKED:
                    a["rmse"].append(np.nan)
                    a["inner"].append(np.nan)
                    continue
                lm = f.source_2d if own else f.landmarks_2d
                vis = gt.landmark_visible[i]
                a["rmse"].append(metrics.landmark_rmse(lm, gt.landmarks_2d[i], vis))
                if a["rmse"][-1] <= metrics.LOST_RMSE_PX:
                    scored.append((i, lm))
                inner = vis.copy()
                inner[:17] = False  # the jaw: an annotation's points against a silhouette
                a["inner"].append(metrics.landmark_rmse(lm, gt.landmarks_2d[i], inner))
                e = nme_visible_pct(lm, gt.landmarks_2d[i], vis)
                a["nme"].append(e)
                a["wrong"] += int(e > WRONG_NME_PCT)
            if scored:
                idx = [i for i, _ in scored]
                a["free"] += list(
                    metrics.offset_free_rmse(
                        np.stack([lm for _, lm in scored]),
                        gt.landmarks_2d[idx],
                        gt.landmark_visible[idx],
                    )
                )
            if len(ok) >= 2:
                R_tr = np.stack([frames[i].R for i in ok])
                T_tr = np.stack([frames[i].T for i in ok])
                R_gt, T_gt = gt.R[ok], gt.T[ok]
                Q = best_rotation_offset(R_tr, R_gt)
                a["rot"] += [
                    metrics.rotation_error_deg(R @ Q, G) for R, G in zip(R_tr, R_gt, strict=True)
                ]
                d = best_head_offset(R_gt, T_tr, T_gt)
                a["trans"] += list(1000.0 * np.linalg.norm(T_tr + R_gt @ d - T_gt, axis=1))
        reads: dict = {}
        if expression_names is not None:
            for dist in acc:
                sel = [k for k, gt in enumerate(gts) if f"{gt.meta['distance_m']:g}" == dist]
                reads[dist] = expression_reads(
                    expression_names,
                    [gts[k] for k in sel],
                    [per_rec[k] for k in sel],
                    brow_rise_mm,
                    brow_narrowing_mm,
                )
        for dist, a in acc.items():
            r = np.asarray(a["rmse"], np.float64)
            kept = np.isfinite(r) & (r <= metrics.LOST_RMSE_PX)
            lost = 100.0 * (1.0 - kept.sum() / max(a["frames"], 1))
            table.setdefault(dist, {})[method] = {
                "frames": a["frames"],
                "rmse_px": float(np.mean(r[kept])) if kept.any() else float("nan"),
                "rmse_inner_px": (
                    float(np.mean(np.asarray(a["inner"])[kept])) if kept.any() else float("nan")
                ),
                "rmse_offset_free_px": (
                    float(np.nanmean(a["free"])) if a["free"] else float("nan")
                ),
                "lost_pct": float(lost),
                "tracked_pct": 100.0 * float(np.isfinite(r).sum()) / max(a["frames"], 1),
                "nme_pct": float(np.nanmean(a["nme"])) if a["nme"] else float("nan"),
                "wrong_tracked": int(a["wrong"]),
                "rot_err_deg": float(np.median(a["rot"])) if a["rot"] else float("nan"),
                "trans_err_mm": float(np.median(a["trans"])) if a["trans"] else float("nan"),
            }
            if any(np.isfinite(v) for v in reads.get(dist, {}).values()):
                table[dist][method]["expression_corr"] = reads[dist]
    return table


def _bench_scans(kind: str, cfg, model, reg, out: Path, quick: bool, progress: bool) -> dict:
    paths = scan_recordings(kind, cfg, model, out, quick, progress)
    tracks = _track_recordings(paths, cfg, model, reg, progress)
    sfm = load_sfm(data_dir() / kind) if kind == "sfm" else None
    rise = None if sfm is None else sfm_brow_rise_mm(sfm)
    narrowing = None if sfm is None else sfm_brow_narrowing_mm(sfm)
    return {
        "recordings": len(paths),
        "frames_per_recording": len(open_recording(paths[0])),
        "distances": scan_metrics(paths, tracks, list(model.expression_names), rise, narrowing),
    }


def sfm_brow_rise_mm(sfm: SfmFiles) -> dict[str, float]:
    """Each SFM expression's rise of the 10 iBUG brow landmarks at weight 1 (their mean move
    along the model's up axis, mm)."""
    brows = sfm.ibug_vertex[17:27]
    return {
        n: float(d[brows, 1].mean())
        for n, d in zip(sfm.expression_names, sfm.expression_deltas_mm, strict=True)
    }


def sfm_brow_narrowing_mm(sfm: SfmFiles) -> dict[str, float]:
    """How far each SFM expression at weight 1 draws the inner brow landmarks (iBUG 22 and 23)
    together along the model's left-right axis, mm (+: nearer)."""
    right, left = sfm.ibug_vertex[21], sfm.ibug_vertex[22]
    return {
        n: float(d[right, 0] - d[left, 0])
        for n, d in zip(sfm.expression_names, sfm.expression_deltas_mm, strict=True)
    }


def bench_james(
    cfg: Config, model: fm.FaceModel, reg, out: Path, quick: bool = False, progress: bool = True
) -> dict:
    """The james part of ``bench real`` (module docstring)."""
    return _bench_scans("james", cfg, model, reg, out, quick, progress)


def bench_sfm(
    cfg: Config, model: fm.FaceModel, reg, out: Path, quick: bool = False, progress: bool = True
) -> dict:
    """The sfm part of ``bench real`` (module docstring)."""
    return _bench_scans("sfm", cfg, model, reg, out, quick, progress)


def md_scans(name: str, r: dict) -> list[str]:
    """Markdown lines for one scan data set's result: rows method x distance."""
    lines = [
        f"### {name}: {r['recordings']} recordings x {r['frames_per_recording']} frames "
        "(rendered, Kinect noise)",
        "",
        "| method | distance | RMSE (px) | RMSE inner 51 (px) | RMSE offset-free (px) | NME % "
        "| lost % | rot err (deg) | trans err (mm) | tracked with NME > 10 % |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    methods = list(next(iter(r["distances"].values())))
    for m in methods:
        for d, row in r["distances"].items():
            x = row[m]
            lines.append(
                f"| {m} | {d} m | {x['rmse_px']:.2f} | {x['rmse_inner_px']:.2f} "
                f"| {x['rmse_offset_free_px']:.2f} "
                f"| {x['nme_pct']:.2f} | {x['lost_pct']:.1f} "
                f"| {x['rot_err_deg']:.2f} | {x['trans_err_mm']:.1f} | {x['wrong_tracked']} |"
            )
    lines.append("")
    reads = [
        (m, d, row[m]["expression_corr"])
        for m in methods
        for d, row in r["distances"].items()
        if "expression_corr" in row[m]
    ]
    if reads:
        labels = list(reads[0][2])
        lines += [
            "Expressions: correlation of the true expression with the tracked weights it "
            "should drive (mean of them), over the tracked frames:",
            "",
            "| method | distance | " + " | ".join(labels) + " |",
            "| --- | --- |" + " --- |" * len(labels),
        ]
        for m, d, x in reads:
            lines.append(f"| {m} | {d} m | " + " | ".join(f"{x[k]:.2f}" for k in labels) + " |")
        lines.append("")
    return lines
