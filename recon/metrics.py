"""Evaluation metrics (paper sec. 6): landmark RMSE, lost frames, pose error, depth MAE and
point-to-surface distances.

Convention: landmarks in pixels (pixel-centre convention of :mod:`recon.camera`), depth in
metres in, millimetres out where the name says ``_mm``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recon.geometry import rotation_angle_deg

LOST_RMSE_PX = 10.0
"""A frame is lost when the tracker gives no landmarks or their RMSE exceeds this (Table 3)."""


def landmark_rmse(
    pred_px: np.ndarray, true_px: np.ndarray, visible: np.ndarray | None = None
) -> float:
    """Root-mean-square landmark distance, pixels (Table 1).

    Args:
        pred_px, true_px: (L, 2) landmark pixels.
        visible: optional (L,) bool; only these landmarks count.
    """
    p = np.asarray(pred_px, np.float64)
    t = np.asarray(true_px, np.float64)
    if p.shape != t.shape or p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"landmarks must both be (L, 2), got {p.shape} and {t.shape}")
    d2 = np.sum((p - t) ** 2, axis=1)
    if visible is not None:
        d2 = d2[np.asarray(visible, bool)]
    if d2.size == 0:
        return float("nan")
    return float(np.sqrt(d2.mean()))


def offset_free_rmse(pred_px: np.ndarray, true_px: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Per frame, the landmark RMSE (pixels) after each landmark's mean error over the frames
    where it is visible is taken off: what a constant per-landmark offset (a landmark defined
    a little elsewhere on the face, or a subject's shape the model holds a little off) does not
    explain. A diagnostic beside :func:`landmark_rmse`, not a replacement: the offsets come from
    the truth.

    Args:
        pred_px, true_px: (F, L, 2) landmark pixels of F frames.
        visible: (F, L) bool; only these landmarks count, in the means and in the RMSE.

    Returns:
        (F,) float64, nan for a frame with no visible landmark.
    """
    p = np.asarray(pred_px, np.float64)
    t = np.asarray(true_px, np.float64)
    vis = np.asarray(visible, bool)
    if p.shape != t.shape or p.ndim != 3 or p.shape[2] != 2 or vis.shape != p.shape[:2]:
        raise ValueError(
            f"landmarks must both be (F, L, 2) and visible (F, L), got {p.shape}, {t.shape} "
            f"and {vis.shape}"
        )
    err = np.where(vis[..., None], p - t, 0.0)
    n = vis.sum(axis=0)
    mean = err.sum(axis=0) / np.maximum(n, 1)[:, None]
    d2 = np.where(vis, np.sum((err - mean) ** 2, axis=2), 0.0)
    k = vis.sum(axis=1)
    out = np.full(len(p), np.nan)
    out[k > 0] = np.sqrt(d2.sum(axis=1)[k > 0] / k[k > 0])
    return out


def is_lost(
    pred_px: np.ndarray | None,
    true_px: np.ndarray,
    visible: np.ndarray | None = None,
    threshold_px: float = LOST_RMSE_PX,
) -> bool:
    """The lost-frame rule: no output, or landmark RMSE above ``threshold_px``."""
    if pred_px is None:
        return True
    r = landmark_rmse(pred_px, true_px, visible)
    return not np.isfinite(r) or r > threshold_px


def lost_percent(rmse_per_frame: np.ndarray, threshold_px: float = LOST_RMSE_PX) -> float:
    """Percentage of frames lost; a NaN RMSE stands for a frame with no output."""
    r = np.asarray(rmse_per_frame, np.float64)
    if r.size == 0:
        return float("nan")
    return float(100.0 * np.mean(~np.isfinite(r) | (r > threshold_px)))


def rotation_error_deg(R_pred: np.ndarray, R_true: np.ndarray) -> float:
    """Geodesic angle between two rotations, degrees."""
    return rotation_angle_deg(R_pred, R_true)


def translation_error_mm(T_pred: np.ndarray, T_true: np.ndarray) -> float:
    """Euclidean distance between two translations given in metres, millimetres."""
    return float(1000.0 * np.linalg.norm(np.asarray(T_pred) - np.asarray(T_true)))


def depth_mae_mm(depth_m: np.ndarray, true_m: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean absolute depth error, millimetres, over pixels where both are valid (Table 4).

    Args:
        depth_m: (H, W) estimated depth, metres; 0 or non-finite = none.
        true_m: (H, W) true depth, metres.
        mask: optional (H, W) bool region (e.g. the face pixels).
    """
    d = np.asarray(depth_m, np.float64)
    t = np.asarray(true_m, np.float64)
    if d.shape != t.shape:
        raise ValueError(f"depth maps differ in size: {d.shape} vs {t.shape}")
    ok = np.isfinite(d) & (d > 0) & np.isfinite(t) & (t > 0)
    if mask is not None:
        ok &= np.asarray(mask, bool)
    if not np.any(ok):
        return float("nan")
    return float(1000.0 * np.mean(np.abs(d[ok] - t[ok])))


@dataclass(frozen=True)
class SurfaceDistance:
    """Distances from sample points to a reference surface, millimetres.

    Attributes:
        mean_mm, median_mm, p95_mm: statistics of the distances.
        complete_pct: percentage of reference points within ``complete_mm`` of the other
            surface (only when the reverse distances were computed; else NaN).
        n: number of points measured.
        chamfer_mm: mean of the two directions' mean distances (sample points to the reference,
            reference points to the samples' surface): counts holes as well as errors.
    """

    mean_mm: float
    median_mm: float
    p95_mm: float
    complete_pct: float
    n: int
    chamfer_mm: float = float("nan")


def point_to_surface_m(
    points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray
) -> np.ndarray:
    """Unsigned distance from each point (N, 3) to a triangle mesh, metres (Open3D ray scene)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
        o3d.core.Tensor(np.ascontiguousarray(triangles, np.uint32)),
    )
    q = o3d.core.Tensor(np.ascontiguousarray(points, np.float32))
    return scene.compute_distance(q).numpy().astype(np.float64)


def surface_distance(
    pred_vertices: np.ndarray,
    pred_triangles: np.ndarray,
    true_vertices: np.ndarray,
    true_triangles: np.ndarray,
    true_sample_idx: np.ndarray | None = None,
    complete_mm: float = 2.0,
) -> SurfaceDistance:
    """Accuracy of a reconstructed mesh against a ground-truth mesh.

    Accuracy: distances from the predicted vertices to the true surface. Completeness: the
    share of true vertices (or ``true_sample_idx`` of them, e.g. the face area) that lie within
    ``complete_mm`` of the predicted surface. Predicted vertices far outside the true region
    count too, so crop the prediction to the region of interest first.
    """
    pv = np.asarray(pred_vertices)
    if len(pv) == 0 or len(pred_triangles) == 0:
        return SurfaceDistance(float("nan"), float("nan"), float("nan"), 0.0, 0)
    d = point_to_surface_m(pv, true_vertices, true_triangles) * 1000.0
    tv = np.asarray(true_vertices)
    if true_sample_idx is not None:
        tv = tv[np.asarray(true_sample_idx)]
    back = point_to_surface_m(tv, pv, pred_triangles) * 1000.0
    return SurfaceDistance(
        mean_mm=float(d.mean()),
        median_mm=float(np.median(d)),
        p95_mm=float(np.percentile(d, 95)),
        complete_pct=float(100.0 * np.mean(back <= complete_mm)),
        n=int(d.size),
        chamfer_mm=float(0.5 * (d.mean() + back.mean())),
    )


def _closest_triangles(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
        o3d.core.Tensor(np.ascontiguousarray(triangles, np.uint32)),
    )
    q = scene.compute_closest_points(o3d.core.Tensor(np.ascontiguousarray(points, np.float32)))
    return q["primitive_ids"].numpy().astype(np.int64), q["points"].numpy().astype(np.float64)


def rigid_align(
    src: np.ndarray, dst: np.ndarray, dst_normals: np.ndarray, max_dist_m: float, iters: int = 30
) -> np.ndarray:
    """4x4 rigid transform taking ``src`` points onto the surface sampled by ``dst`` (Open3D
    point-to-plane ICP from the identity)."""
    import open3d as o3d

    s = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(src, np.float64)))
    d = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(dst, np.float64)))
    d.normals = o3d.utility.Vector3dVector(np.asarray(dst_normals, np.float64))
    reg = o3d.pipelines.registration.registration_icp(
        s,
        d,
        max_dist_m,
        np.eye(4),
        o3d.pipelines.registration.TransformationEstimationPointToPlane(),
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=iters),
    )
    return np.asarray(reg.transformation)


@dataclass(frozen=True)
class FaceSurfaceError:
    """Reconstruction error over the face area, after a rigid alignment.

    Attributes:
        distance: accuracy (reconstructed face-area vertices to the true surface) and
            completeness (true face-area vertices within 2 mm of the reconstruction).
        align_mm: RMS displacement of the reconstruction's face vertices by the alignment.
        moving_mean_mm: mean distance over the part near ``moving_idx`` (NaN without it).
    """

    distance: SurfaceDistance
    align_mm: float
    moving_mean_mm: float = float("nan")


def face_surface_error(
    pred_vertices: np.ndarray,
    pred_triangles: np.ndarray,
    true_vertices: np.ndarray,
    true_triangles: np.ndarray,
    true_face_idx: np.ndarray,
    align: bool = True,
    max_dist_m: float = 0.01,
    complete_mm: float = 2.0,
    moving_idx: np.ndarray | None = None,
) -> FaceSurfaceError:
    """Error of a reconstructed face against the true neutral surface, over the face area.

    The reconstruction lives in the tracked head frame, the truth in the true model frame; a
    consistent pose offset between the two is not a shape error, so the reconstruction is first
    aligned rigidly to the truth (point-to-plane ICP, pairs within ``max_dist_m``), as face
    reconstruction benchmarks do. Then the reconstruction is cut to the vertices whose closest
    true point lies on a face-area triangle, and measured with :func:`surface_distance`.
    With ``moving_idx`` (true vertices, e.g. those the recording's expressions move), the mean
    distance of the reconstruction's vertices whose closest true triangle touches them is
    reported too (``moving_mean_mm``).
    """
    from recon.geometry import vertex_normals

    pv = np.asarray(pred_vertices, np.float64)
    tv = np.asarray(true_vertices, np.float64)
    tf = np.asarray(true_triangles)
    in_face = np.zeros(len(tv), bool)
    in_face[np.asarray(true_face_idx)] = True
    face_tri = in_face[tf].all(axis=1)
    nan = SurfaceDistance(float("nan"), float("nan"), float("nan"), 0.0, 0)
    if len(pv) == 0 or len(pred_triangles) == 0:
        return FaceSurfaceError(
            nan,
            float("nan"),
        )
    align_mm = 0.0
    if align:
        tri, _ = _closest_triangles(pv, tv, tf)
        sel = face_tri[tri]
        if sel.sum() >= 10:
            tn = vertex_normals(tv.astype(np.float32), tf)
            M = rigid_align(pv[sel], tv[in_face], tn[in_face], max_dist_m)
            moved = pv @ M[:3, :3].T + M[:3, 3]
            align_mm = float(1000.0 * np.sqrt(np.mean(np.sum((moved[sel] - pv[sel]) ** 2, 1))))
            pv = moved
    tri, _ = _closest_triangles(pv, tv, tf)
    keep = face_tri[tri]
    pf = np.asarray(pred_triangles)
    keep_tri = keep[pf].all(axis=1)
    if keep_tri.sum() == 0:
        return FaceSurfaceError(nan, align_mm)
    used = np.unique(pf[keep_tri])
    remap = np.full(len(pv), -1, np.int64)
    remap[used] = np.arange(len(used))
    dist = surface_distance(
        pv[used], remap[pf[keep_tri]], tv, tf, np.flatnonzero(in_face), complete_mm
    )
    moving_mm = float("nan")
    if moving_idx is not None:
        moves = np.zeros(len(tv), bool)
        moves[np.asarray(moving_idx, np.int64)] = True
        sel = moves[tf[tri[used]]].any(axis=1)
        if sel.any():
            moving_mm = float(1000.0 * point_to_surface_m(pv[used][sel], tv, tf).mean())
    return FaceSurfaceError(dist, align_mm, moving_mm)
