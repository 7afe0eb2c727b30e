"""Benchmark suite ``real``: faces that are not renders of the tracker's own face model.

Read from the shared data folder (``FACERECON_DATA_DIR``, else ``../shared/data`` from the
working directory; never copied into the project):

- ``faces-68``: the 43 faces with 68 iBUG points in dlib's example photographs. Each face
  becomes a 640 x 480 colour frame (f = 525 px, no depth) in which it is ``width`` pixels wide
  (the annotation box's width) and centred; the other annotated faces of its photo are blurred
  away so that each frame has one annotated subject. Every method tracks each frame from a
  fresh state (a restart). Reported per width (30, 40, 55, 80 px): ``found_pct`` (frames
  reported ``tracked``), ``nme_pct`` (mean over found frames of the inner-51-point error
  divided by the outer-eye-corner distance, in per cent), ``wrong_tracked`` (frames reported
  ``tracked`` whose NME exceeds 10 %), and the expressions read against the annotation's
  (:func:`expression_readout`: for the smile and ``jawOpen``, ``smile_corr`` / ``jaw_corr``,
  the correlation across the found faces of the tracked weight with that of the face model
  fitted to the face's 68 annotated points, and ``smile_ratio`` / ``jaw_ratio``, their means'
  ratio). ``training_with_face_landmarks.xml`` (18 faces) and
  ``testing_with_face_landmarks.xml`` (25) are also reported apart (``split``).
- ``james`` and ``sfm`` (pipeline.bench_scans): a real person's textured scan (menpo3d's
  james, rigid) and Surrey Face Model subjects (random shapes, its 6 expressions animated, a
  painted albedo), put into the face model's frame by a rigid Procrustes of their landmarks
  and rendered under the synthetic benchmark's motion and Kinect noise protocol at 1.5, 2.0
  and 2.5 m (james: 2 motion seeds, sfm: 9 subjects, 60 frames each; cached under
  ``OUT/data/real-james-*`` and ``real-sfm-*``). Each recording is tracked frame by frame from
  a fresh state with depth. Reported per distance: ``rmse_px`` (over visible defined
  landmarks, frames not lost), ``lost_pct``, ``nme_pct``, ``wrong_tracked``, ``rot_err_deg``
  and ``trans_err_mm`` (medians after the best constant rotation and head-frame offset per
  recording, as the faces have their own frames).
- ``close``: ICT-FaceKit test subjects rendered at 0.5 / 0.6 / 0.9 / 1.2 m (close range:
  phones, RealSense D4xx, desk Kinects) and at 3.0 m (the far end of the range the tracker
  covers, beyond the tracking suite's 2.5 m), :func:`bench_close`.
- ``sven-truedepth``: the real iPhone TrueDepth recording, run through ``facerecon run``'s own
  path (track, filter, fuse). Reported: ``tracked_pct``; ``posed_depth_mm``, the median over
  tracked frames of the median distance along the camera ray between the fused face, posed by
  the frame's track, and that frame's measured depth (over the mesh vertices facing the camera
  that have a measurement); ``expected_mm``, the median distance from the fused face to
  ``Expected.ply`` (the source project's own fusion) after a rigid alignment (the best of four
  turns about the optical axis, then point-to-plane ICP).

Methods: ``ours`` (the configuration as given: the product's default), ``regressor`` (the
paper's shape regressor as the landmark source), ``mediapipe`` (for ``faces-68``: the face
mesh network's own 68 points from the mediapipe source's run, also for ``james`` and ``sfm``;
for ``sven-truedepth``: the mediapipe source), ``hybrid`` (``tracker.landmarks=hybrid``). A
method whose configuration equals an earlier one's reuses its run.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from recon import face_model as fm
from recon.camera import PinholeCamera
from recon.config import Config

log = logging.getLogger(__name__)

ENV_DATA_DIR = "FACERECON_DATA_DIR"
FACE_WIDTHS_PX = (30, 40, 55, 80)
WRONG_NME_PCT = 10.0
"""A frame reported ``tracked`` whose NME exceeds this is counted as wrong (issue target: none)."""
REAL_METHODS = ("ours", "regressor", "mediapipe", "hybrid")


def data_dir() -> Path:
    """The shared data folder, checked to hold what this suite reads."""
    p = Path(os.environ.get(ENV_DATA_DIR, "../shared/data"))
    if not (p / "faces-68").is_dir():
        raise FileNotFoundError(
            f"the real-data folder {p.resolve()} has no faces-68/; set {ENV_DATA_DIR} to the "
            "folder that holds faces-68/, sven-truedepth/, james/ and sfm/"
        )
    return p


def run_methods(cfg: Config, reg, run_one, frames: int, progress: bool = True) -> dict:
    """``{method: run_one(config, source, evidence, bar)}`` for every method of
    ``REAL_METHODS``, each distinct tracker configuration run once (a method whose tracker
    configuration equals an earlier one's gets its result); ``run_one`` tracks ``frames``
    frames with ``recon.tracker.track_frame(..., reg, config, ..., source, evidence)`` and
    ticks ``bar`` once a frame."""
    from tqdm import tqdm

    from recon.mediapipe_landmarks import landmark_tools

    configs = {m: _method_cfg(m, cfg) for m in REAL_METHODS}
    keys = {
        m: json.dumps(dataclasses.asdict(c.tracker), sort_keys=True) for m, c in configs.items()
    }
    bar = tqdm(total=len(set(keys.values())) * frames, disable=not progress)
    runs: dict = {}
    for m, c in configs.items():
        if keys[m] not in runs:
            runs[keys[m]] = run_one(c, *landmark_tools(c.tracker, reg), bar)
    bar.close()
    return {m: runs[keys[m]] for m in REAL_METHODS}


def _method_cfg(method: str, cfg: Config) -> Config:
    if method == "ours":
        return cfg
    landmarks = {"regressor": "regressor", "mediapipe": "mediapipe", "hybrid": "hybrid"}[method]
    return dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, landmarks=landmarks))


# --------------------------------------------------------------------------------------------
# faces-68


@dataclass(frozen=True)
class AnnotatedFace:
    """One annotated face: its photo, box (x, y, w, h) and 68 points (pixels), the other
    faces' boxes in the same photo, and which XML file (split) it comes from."""

    image: Path
    box: tuple[int, int, int, int]
    points: np.ndarray
    others: tuple[tuple[int, int, int, int], ...]
    split: str


def load_faces68(folder: Path) -> list[AnnotatedFace]:
    """The faces of dlib's ``*_with_face_landmarks.xml`` files in ``folder``."""
    out = []
    for split in ("training", "testing"):
        xml = folder / f"{split}_with_face_landmarks.xml"
        for im in ET.parse(xml).getroot().iter("image"):
            boxes = []
            for b in im.iter("box"):
                parts = sorted(b.iter("part"), key=lambda p: int(p.get("name")))
                pts = np.array([[float(p.get("x")), float(p.get("y"))] for p in parts])
                if pts.shape != (68, 2):
                    raise ValueError(f"{xml}: a box of {im.get('file')} has {len(pts)} points")
                box = tuple(int(b.get(k)) for k in ("left", "top", "width", "height"))
                boxes.append((box, pts))
            for k, (box, pts) in enumerate(boxes):
                others = tuple(bb for j, (bb, _) in enumerate(boxes) if j != k)
                out.append(AnnotatedFace(folder / im.get("file"), box, pts, others, split))
    return out


def face_frame(
    face: AnnotatedFace, width_px: float, size=(640, 480)
) -> tuple[np.ndarray, np.ndarray]:
    """The face scaled to ``width_px`` and centred in a frame of ``size`` (W, H): (RGB frame,
    its 68 points in frame pixels). Other annotated faces are blurred away first."""
    bgr = cv2.imread(str(face.image), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FileNotFoundError(f"cannot read {face.image}")
    img = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    for x, y, w, h in face.others:
        m = 0.25
        x0, y0 = max(int(x - m * w), 0), max(int(y - m * h), 0)
        x1, y1 = int(x + w * (1 + m)), int(y + h * (1 + m))
        img[y0:y1, x0:x1] = cv2.GaussianBlur(img[y0:y1, x0:x1], (0, 0), max(w / 6, 2))
    s = width_px / face.box[2]
    c = face.points.mean(0)
    W, H = size
    A = np.array([[s, 0, W / 2 - s * c[0]], [0, s, H / 2 - s * c[1]]])
    frame = cv2.warpAffine(img, A, (W, H), flags=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    return frame, face.points * s + A[:, 2]


def nme_pct(pred: np.ndarray, true: np.ndarray) -> float:
    """Mean error over the inner 51 points (17-67) / outer-eye-corner distance, per cent."""
    from recon.mediapipe_landmarks import landmark_disagreement_pct

    return landmark_disagreement_pct(pred, true)


READOUT_CHANNELS = {"smile": fm.SMILE_WEIGHTS, "jaw": ("jawOpen",)}
"""The expressions that faces-68's annotated points pin down, read against the tracker's
(:func:`expression_readout`): on renders of the face model, fitted to its exact landmarks,
they follow the true weights at a correlation of 0.92 (``jawOpen``) and 0.93-0.95 (the smile
halves), 4 validation performance recordings at 2 m sampled every 5th frame."""


def annotation_expression(model, points: np.ndarray, cam: PinholeCamera) -> np.ndarray:
    """(N_e,) the expression of the face model fitted to a face's 68 annotated points, its
    identity free (eq. 5, :func:`recon.landmark_fit.fit_landmarks`, 20 iterations): what the
    annotation says the face does, the reference of :func:`expression_readout`."""
    from recon.fitting import SubjectRig
    from recon.landmark_fit import fit_landmarks

    res, _ = fit_landmarks(SubjectRig(model), points, cam, fit_identity=True, iters=20)
    return np.asarray(res.params.e, np.float64)


def expression_readout(tracked: list, reference: list, names: list[str]) -> dict:
    """Per :data:`READOUT_CHANNELS` channel (the mean of its weights), over the found faces:
    ``{channel}_corr``, the correlation across faces of the tracked weight with the
    annotation's (:func:`annotation_expression`), and ``{channel}_ratio``, the tracked mean
    over the annotation's mean (1: the size the annotation reads; nan with fewer than 3 faces
    or a reference that does not move)."""
    out = {}
    for ch, group in READOUT_CHANNELS.items():
        cols = [names.index(n) for n in group]
        x = np.array([t[cols].mean() for t in tracked]) if tracked else np.zeros(0)
        y = np.array([r[cols].mean() for r in reference]) if reference else np.zeros(0)
        nan = float("nan")
        if len(x) < 3 or y.std() <= 1e-6:
            out[f"{ch}_corr"], out[f"{ch}_ratio"] = nan, nan
            continue
        out[f"{ch}_corr"] = float(np.corrcoef(x, y)[0, 1]) if x.std() > 1e-9 else 0.0
        out[f"{ch}_ratio"] = float(x.mean() / y.mean()) if y.mean() > 0 else nan
    return out


def points_readout(model, points: list, reference: list, cams: list) -> dict:
    """:func:`expression_readout` of the face model fitted to ``points`` (per face, (68, 2))
    against it fitted to ``reference`` points, both by :func:`annotation_expression` with
    each face's camera: how much of what the reference points say a landmark source's points
    say (the face mesh's 68 points against the annotated or true ones)."""
    names = list(model.expression_names)
    fit = [annotation_expression(model, p, c) for p, c in zip(points, cams, strict=True)]
    ref = [annotation_expression(model, p, c) for p, c in zip(reference, cams, strict=True)]
    return expression_readout(fit, ref, names)


MESH_POINTS_ROW = "face mesh's 68 points, fitted"
"""faces-68's read-out row of the face mesh's own points (the ``mediapipe`` method's run) fitted
as the annotation is (:func:`points_readout`): what the landmarks say before the tracker's
priors, against what the annotated points say."""


def bench_faces68(cfg: Config, model, reg, progress: bool = True) -> dict:
    from recon.fitting import SubjectRig
    from recon.tracker import TRACKED, TrackState, track_frame

    faces = load_faces68(data_dir() / "faces-68")
    cam = PinholeCamera(525.0, 525.0, 319.5, 239.5, 640, 480)
    res: dict = {}
    frames = {(i, w): face_frame(f, w) for i, f in enumerate(faces) for w in FACE_WIDTHS_PX}
    names = list(model.expression_names)
    refs: dict = {}
    mesh_fits: dict = {}

    def reference(i: int, w: int) -> np.ndarray:
        """The expression of the face model fitted to face i's annotated points at width w."""
        if (i, w) not in refs:
            refs[(i, w)] = annotation_expression(model, frames[(i, w)][1], cam)
        return refs[(i, w)]

    def mesh_fit(i: int, w: int) -> np.ndarray:
        """The same fitted to the face mesh's 68 points (the ``mediapipe`` method's run)."""
        if (i, w) not in mesh_fits:
            mesh_fits[(i, w)] = annotation_expression(model, runs["mediapipe"][(i, w)][2], cam)
        return mesh_fits[(i, w)]

    def run_one(c, source, evidence, bar) -> dict:
        """Per (face, width): (status, model landmarks, source landmarks, expression)."""
        out = {}
        for (i, w), (rgb, _) in frames.items():
            _, fr = track_frame(
                TrackState(SubjectRig(model)), rgb, None, cam, reg, c, i, source, evidence
            )
            e = None if fr.params is None else np.asarray(fr.params.e, np.float64)
            out[(i, w)] = (fr.status, fr.landmarks_2d, fr.tracked_2d, e)
            bar.update()
        return out

    runs = run_methods(cfg, reg, run_one, len(frames), progress)
    for method, out in runs.items():
        own = method == "mediapipe"  # the network's own points, not the fitted model's
        for split in ("all", "training", "testing"):
            row = {}
            for w in FACE_WIDTHS_PX:
                nmes, n, wrong, kept = [], 0, 0, []
                for i, f in enumerate(faces):
                    if split != "all" and f.split != split:
                        continue
                    n += 1
                    status, lm_model, lm_src, _ = out[(i, w)]
                    if status != TRACKED:
                        continue
                    kept.append(i)
                    e = nme_pct(lm_src if own else lm_model, frames[(i, w)][1])
                    nmes.append(e)
                    wrong += e > WRONG_NME_PCT
                row[f"{w}"] = {
                    "faces": n,
                    "found_pct": 100.0 * len(nmes) / max(n, 1),
                    "nme_pct": float(np.mean(nmes)) if nmes else float("nan"),
                    "nme_median_pct": float(np.median(nmes)) if nmes else float("nan"),
                    "wrong_tracked": int(wrong),
                    **expression_readout(
                        [out[(i, w)][3] for i in kept], [reference(i, w) for i in kept], names
                    ),
                }
            res.setdefault(split, {})[method] = row
    for split in ("all", "training", "testing"):
        row = {}
        for w in FACE_WIDTHS_PX:
            found = [
                i
                for i, f in enumerate(faces)
                if (split == "all" or f.split == split)
                and runs["mediapipe"][(i, w)][0] == TRACKED
                and runs["mediapipe"][(i, w)][2] is not None
            ]
            row[f"{w}"] = expression_readout(
                [mesh_fit(i, w) for i in found], [reference(i, w) for i in found], names
            )
        res.setdefault(split, {})[MESH_POINTS_ROW] = row
    return res


# --------------------------------------------------------------------------------------------
# sven-truedepth


def _posed_depth_mm(mesh_v, mesh_n, frames, rec) -> float:
    """Median over tracked frames of the median |measured depth - posed fused face| (mm)."""
    per = []
    for f in frames:
        fr = rec[f["index"]]
        R, T = np.asarray(f["R"]), np.asarray(f["T"])
        S = mesh_v @ R.T + T
        n = mesh_n @ R.T
        facing = np.einsum("ij,ij->i", n, -S / np.linalg.norm(S, axis=1, keepdims=True)) > 0.3
        S = S[facing]
        uv = np.rint(fr.camera.project(S)).astype(np.int64)
        H, W = fr.depth_m.shape
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        z = np.zeros(len(S))
        z[ok] = fr.depth_m[uv[ok, 1], uv[ok, 0]]
        m = z > 0
        if m.sum() > 20:
            per.append(1000.0 * float(np.median(np.abs(z[m] - S[m, 2]))))
    return float(np.median(per)) if per else float("nan")


def _expected_mm(mesh_v: np.ndarray, expected: Path) -> float:
    """Median distance (mm) from the fused face (camera frame) to the reference cloud after
    a rigid alignment: the best of four turns about the optical axis, then ICP."""
    import open3d as o3d

    ref = o3d.io.read_point_cloud(str(expected))
    if not ref.has_normals():
        ref.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(24))
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(mesh_v.astype(np.float64)))
    ref_c = np.asarray(ref.points).mean(0)
    src_c = mesh_v.mean(0)
    best = None
    reg = o3d.pipelines.registration
    for k in range(4):
        a = k * np.pi / 2
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        init = np.eye(4)
        init[:3, :3] = Rz
        init[:3, 3] = ref_c - Rz @ src_c
        for dist in (0.03, 0.01, 0.005):
            r = reg.registration_icp(
                src, ref, dist, init, reg.TransformationEstimationPointToPlane()
            )
            init = r.transformation
        if best is None or r.inlier_rmse * (1 + 1 - r.fitness) < best[0]:
            best = (r.inlier_rmse * (1 + 1 - r.fitness), r.transformation)
    moved = src.transform(best[1])
    d = np.asarray(moved.compute_point_cloud_distance(ref))
    return 1000.0 * float(np.median(d))


def bench_sven(cfg: Config, model, out: Path, progress: bool = True) -> dict:
    import open3d as o3d

    from pipeline.reconstruct import reconstruct
    from pipeline.run import run_recording

    folder = data_dir() / "sven-truedepth"
    from pipeline.io import open_recording

    rec = open_recording(folder, cfg.recording)
    res, done = {}, {}
    for method in REAL_METHODS:
        c = _method_cfg(method, cfg)
        c = dataclasses.replace(c, export=dataclasses.replace(c.export, depth_png=False))
        key = json.dumps(dataclasses.asdict(c), sort_keys=True, default=str)
        if key in done:
            res[method] = done[key]
            continue
        run_dir = out / "real_runs" / f"sven-{method}"
        s = run_recording(folder, run_dir, c, progress=progress)
        reconstruct(folder, run_dir, c, model, progress=progress)
        track = json.loads((run_dir / "track.json").read_text())
        frames = [f for f in track["frames"] if f["status"] == "tracked"]
        row = {"frames": s.frames, "tracked_pct": 100.0 * s.tracked / max(s.frames, 1)}
        mesh_path = run_dir / "mesh" / "face.ply"
        if mesh_path.is_file() and frames:
            mesh = o3d.io.read_triangle_mesh(str(mesh_path))
            mesh.compute_vertex_normals()
            v, n = np.asarray(mesh.vertices), np.asarray(mesh.vertex_normals)
            row["posed_depth_mm"] = _posed_depth_mm(v, n, frames, rec)
            f0 = frames[0]
            v_cam = v @ np.asarray(f0["R"]).T + np.asarray(f0["T"])
            row["expected_mm"] = _expected_mm(v_cam, folder / "Expected.ply")
        else:
            row["posed_depth_mm"] = row["expected_mm"] = float("nan")
        res[method] = done[key] = row
    return res


# --------------------------------------------------------------------------------------------
# close range

CLOSE_DISTANCES_M = (0.5, 0.6, 0.9, 1.2, 3.0)
"""Head distances of the range renders: phones, RealSense D4xx and desk Kinects (0.5-1.2 m;
the Kinect protocol's depth starts at 0.4 m), and the far end of the tracker's range."""
CLOSE_METHODS = ("ours", "regressor", "hybrid")


def bench_close(cfg: Config, model, reg, out: Path, progress: bool = True) -> dict:
    """ICT-FaceKit test subjects (the synthetic benchmark's seeds 100-101, 60 frames each)
    rendered at :data:`CLOSE_DISTANCES_M` under its protocol, tracked from a fresh state: RMSE
    (frames not lost), lost %, median rotation and translation error, per distance and
    method."""
    from pipeline.bench import _track_method, add_frame_errors, frame_error_row
    from pipeline.io import load_ground_truth, open_recording
    from pipeline.synthesize import write_synthetic_recording

    true_model = fm.load_face_model(cfg.model, n_identity=cfg.synth.n_identity, progress=False)
    res: dict = {}
    for d in CLOSE_DISTANCES_M:
        acc: dict = {}
        for seed in (100, 101):
            scfg = dataclasses.replace(cfg.synth, frames=60, distance_m=d, seed=seed)
            path = out / "data" / f"close-d{d:g}_s{seed}"
            write_synthetic_recording(
                path,
                true_model,
                dataclasses.replace(cfg, synth=scfg),
                overwrite=True,
                progress=False,
            )
            rec, gt = open_recording(path), load_ground_truth(path)
            for method in CLOSE_METHODS:
                frames, _ = _track_method("ours", rec, gt, model, reg, _method_cfg(method, cfg))
                add_frame_errors(
                    acc.setdefault(method, {"rmse": [], "rot": [], "trans": []}), frames, gt
                )
        res[f"{d:g}"] = {method: frame_error_row(a) for method, a in acc.items()}
    return res


# --------------------------------------------------------------------------------------------


def bench_real(
    cfg: Config, quick: bool = False, progress: bool = True, out: Path | None = None, **_
) -> dict:
    """The ``real`` suite (see the module docstring); ``quick`` runs faces-68 only."""
    from pipeline.train import ensure_regressor

    out = Path(out or "out/bench")
    model = fm.load_face_model(cfg.model, progress=progress)
    reg = ensure_regressor(cfg, model, progress=progress)
    real: dict = {"faces-68": bench_faces68(cfg, model, reg, progress)}
    if not quick:
        from pipeline.bench_scans import bench_james, bench_sfm

        real["sven-truedepth"] = bench_sven(cfg, model, out, progress)
        real["james"] = bench_james(cfg, model, reg, out, progress=progress)
        real["sfm"] = bench_sfm(cfg, model, reg, out, progress=progress)
        real["close"] = bench_close(cfg, model, reg, out, progress)
    return {"real": real, "default_landmarks": cfg.tracker.landmarks}


def _width_table(title: str, rows: dict, cell) -> list[str]:
    """Markdown lines: a ``### title`` table, a row per method of ``rows`` ({method: {width:
    figures}}), ``cell(figures)`` per :data:`FACE_WIDTHS_PX` width."""
    lines = [
        f"### {title}",
        "",
        "| method | " + " | ".join(f"{w} px" for w in FACE_WIDTHS_PX) + " |",
        "| --- |" + " --- |" * len(FACE_WIDTHS_PX),
    ]
    for m, row in rows.items():
        lines.append(f"| {m} | " + " | ".join(cell(row[str(w)]) for w in FACE_WIDTHS_PX) + " |")
    return [*lines, ""]


def md_real(r: dict) -> str:
    lines = ["## Real faces (`bench real`)", ""]
    f68 = r["real"]["faces-68"]
    for split, rows in f68.items():
        lines += _width_table(
            f"faces-68 ({split}): found % / NME % / tracked with NME > 10 %",
            {m: row for m, row in rows.items() if m != MESH_POINTS_ROW},  # the read-out's alone
            lambda x: f"{x['found_pct']:.0f} / {x['nme_pct']:.2f} / {x['wrong_tracked']}",
        )
    for split, rows in f68.items():
        lines += _width_table(
            f"faces-68 ({split}) expressions against the annotation's: smile corr / ratio, "
            "jawOpen corr / ratio",
            rows,
            lambda x: (
                f"{x['smile_corr']:.2f} / {x['smile_ratio']:.2f}, "
                f"{x['jaw_corr']:.2f} / {x['jaw_ratio']:.2f}"
            ),
        )
    sv = r["real"].get("sven-truedepth")
    if sv:
        lines += [
            "### sven-truedepth (real iPhone TrueDepth, 0.3-0.5 m)",
            "",
            "| method | tracked % | posed fused face to depth (median mm) | "
            "to Expected.ply (median mm) |",
            "| --- | --- | --- | --- |",
        ]
        for m, row in sv.items():
            lines.append(
                f"| {m} | {row['tracked_pct']:.1f} | {row['posed_depth_mm']:.2f} | "
                f"{row['expected_mm']:.2f} |"
            )
        lines.append("")
    close = r["real"].get("close")
    if close:
        lines += [
            "### close and far range (ICT-FaceKit test subjects at 0.5-1.2 m and 3 m): RMSE px / "
            "lost % / rotation deg / translation mm",
            "",
            "| method | " + " | ".join(f"{d} m" for d in close) + " |",
            "| --- |" + " --- |" * len(close),
        ]
        for m in next(iter(close.values())):
            cells = [
                f"{row[m]['rmse_px']:.2f} / {row[m]['lost_pct']:.1f} / "
                f"{row[m]['rot_err_deg']:.2f} / {row[m]['trans_err_mm']:.1f}"
                for row in close.values()
            ]
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
        lines.append("")
    from pipeline.bench_scans import md_scans

    for name, label in (
        ("james", "james (a real person's textured scan, rigid)"),
        ("sfm", "sfm (Surrey Face Model subjects with expressions, painted albedo)"),
    ):
        if name in r["real"]:
            lines += md_scans(label, r["real"][name])
    return "\n".join(lines)
