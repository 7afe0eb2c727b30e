"""Joint 2D + 3D shape refinement (paper sec. 4.1, eq. 8-11).

    (R, T, e) = argmin  E2D + w3D E3D + Ereg                                    (8)
    E2D  = 1/N_l sum_i || Pi_p(S_i(R, T, e)) - l_i ||^2                         (9)
    E3D  = 1/N_d sum_k ((S_k(R, T, e) - d_k) . n_k)^2                           (10)
    Ereg = alpha || theta - theta* ||^2 + beta || theta - 2 theta_(t-1) + theta_(t-2) ||^2   (11)

(R, T) and e are optimised alternately, as the paper does: an (R, T) step with w3D = 2 and an
e step with w3D = 2 (the paper: 0.5; :attr:`recon.config.RefineConfig.w3d_expr` says why) and
e bounded to [0, 1]. Each alternation takes fresh ICP pairs. The
paper's alpha / beta are 100 / 10000 on R, 0.1 / 10 on T and 0 on e; the defaults in
:class:`recon.config.RefineConfig` keep the pose step's w3D (up to 1.5 m; beyond, both w3D fall
with the depth noise variance, ``noise_ref_m``) and alpha_R, and differ where the synthetic
benchmark showed the paper's numbers (in our units) lagging or over-fitting; each field says
why.

Choices where the paper is silent:
- units: E2D in pixels^2, E3D in millimetres^2, T in millimetres and R as the head's rotation
  vector relative to frontal (``log(FRONTAL_R^T R)``, radians) inside Ereg;
- solver: Gauss-Newton with analytic Jacobians (a right-perturbation of R) for (R, T), and for e
  a bounded Gauss-Newton step solved as a box-constrained linear least-squares problem
  (a small primal active-set solver on the normal equations), which keeps e in [0, 1] exactly
  (the paper uses ALGLIB BLEIC);
- ICP pairs: N_d fitting vertices that face the camera, sampled at random, paired with their
  nearest neighbour in the depth point cloud (Open3D nearest-neighbour search) cropped to the
  predicted head's image box and depth range; Open3D estimates the cloud normals (oriented to the
  camera); pairs farther apart than ``max_pair_dist_m`` or with normals more than
  ``max_normal_angle_deg`` apart are rejected. The last ``projective_iters`` alternations (1 by
  default) pair each vertex with the depth on its own camera ray and use the model's normal
  instead: in noisy depth the nearest neighbour and the cloud's normals bias the pose (see the
  field);
- the jaw contour landmarks are re-chosen on the silhouette at the start of each alternation.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field

import cv2
import numba
import numpy as np
import open3d as o3d

from recon import face_model as fm
from recon.camera import PinholeCamera
from recon.config import RefineConfig
from recon.fitting import MM, FaceParams, SubjectRig, Terms, landmark_terms, plane_terms
from recon.geometry import head_rotvec, so3_exp, so3_right_jacobian_inv


@dataclass(frozen=True)
class DepthCloud:
    """The frame's depth as a point cloud around the head, with normals and a NN index.

    Attributes:
        points: (M, 3) float32 camera-frame points, metres.
        nns: Open3D ``NearestNeighborSearch`` over ``points`` (KNN index built), or None if empty.
        box: (r0, r1, c0, c1) image box the cloud was cut from.
        depth: (r1 - r0, c1 - c0) float32 depth of the box, metres, 0 where missing or outside
            the head's depth range (every pixel, not only the cloud's grid).
        coarse_normals: (ceil(M / normal_step), 3) float32 Open3D unit normals of
            ``points[::normal_step]`` (:func:`_cloud_normals`); every point's normal is its
            nearest such point's (:meth:`normals_of`), looked up only for the points asked.
        normal_step: the step of that subset (1: a normal per point).
        coarse_nns: Open3D ``NearestNeighborSearch`` over the subset (None when the step is 1).
    """

    points: np.ndarray
    nns: object | None
    box: tuple[int, int, int, int]
    depth: np.ndarray | None = None
    coarse_normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    normal_step: int = 1
    coarse_nns: object | None = None

    @property
    def empty(self) -> bool:
        return self.nns is None

    def nearest(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest cloud point of each query (n, 3): (indices (n,), distances (n,) metres)."""
        idx, d2 = self.nns.knn_search(o3d.core.Tensor(np.ascontiguousarray(q, np.float32)), 1)
        return idx.numpy()[:, 0].astype(np.int64), np.sqrt(d2.numpy()[:, 0])

    def normals_of(self, j: np.ndarray) -> np.ndarray:
        """(n, 3) float32 unit normals of the cloud points ``j`` (n,), oriented towards the
        camera."""
        j = np.asarray(j, np.int64)
        if self.normal_step == 1 or len(j) == 0:
            n = self.coarse_normals[j].copy()
        else:
            q = o3d.core.Tensor(np.ascontiguousarray(self.points[j]))
            idx, _ = self.coarse_nns.knn_search(q, 1)
            n = self.coarse_normals[idx.numpy()[:, 0]]
        n[np.einsum("ij,ij->i", n, self.points[j]) > 0] *= -1
        return n

    @property
    def normals(self) -> np.ndarray:
        """(M, 3) float32 unit normals of every point (:meth:`normals_of` all of them)."""
        return self.normals_of(np.arange(len(self.points)))


def head_box(
    rig: SubjectRig, p: FaceParams, cam: PinholeCamera, margin_px: int
) -> tuple[tuple[int, int, int, int], float, float]:
    """Image box (r0, r1, c0, c1) and depth range of the fitting vertices at ``p``."""
    S = fm.transform(rig.fit.blend(p.e), p.R, p.T)
    uv = cam.project(S)
    c0 = int(max(np.floor(uv[:, 0].min()) - margin_px, 0))
    c1 = int(min(np.ceil(uv[:, 0].max()) + margin_px + 1, cam.width))
    r0 = int(max(np.floor(uv[:, 1].min()) - margin_px, 0))
    r1 = int(min(np.ceil(uv[:, 1].max()) + margin_px + 1, cam.height))
    return (r0, max(r1, r0), c0, max(c1, c0)), float(S[:, 2].min()), float(S[:, 2].max())


def prepare_cloud(
    depth_m: np.ndarray, cam: PinholeCamera, rig: SubjectRig, p: FaceParams, cfg: RefineConfig
) -> DepthCloud:
    """Crop the depth map around the predicted head, back-project, estimate normals, index."""
    box, z0, z1 = head_box(rig, p, cam, cfg.crop_margin_px)
    r0, r1, c0, c1 = box
    sub = depth_m[r0:r1, c0:c1]
    keep = (sub > z0 - cfg.crop_depth_margin_m) & (sub < z1 + cfg.crop_depth_margin_m)
    stride = int(np.ceil(np.sqrt(max(int(keep.sum()), 1) / max(cfg.max_cloud_points, 1))))
    crop = np.where(keep, sub, 0).astype(np.float32)
    if stride > 1:  # near faces: a regular pixel grid keeps the cloud (and normals) cheap
        grid = np.zeros_like(keep)
        grid[::stride, ::stride] = True
        keep &= grid
    rows, cols = np.nonzero(keep)
    if len(rows) < 10:
        return DepthCloud(np.zeros((0, 3), np.float32), None, box, crop)
    z = sub[rows, cols].astype(np.float64)
    u, v = cols + c0, rows + r0
    pts = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], 1).astype(np.float32)
    normals, step, coarse_nns = _cloud_normals(pts, cfg)
    nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(pts))
    nns.knn_index()
    return DepthCloud(pts, nns, box, crop, normals, step, coarse_nns)


def _cloud_normals(pts: np.ndarray, cfg: RefineConfig) -> tuple[np.ndarray, int, object | None]:
    """Open3D normals of the cloud: (normals of ``pts[::step]``, step, NN index over that
    subset or None when the step is 1), for :class:`DepthCloud`.

    Open3D's estimate costs ~3.7 us a point here; a cloud larger than ``normal_max_points``
    gets its normals on every k-th point and each point takes its nearest such point's normal.
    """
    k = int(np.ceil(len(pts) / cfg.normal_max_points)) if cfg.normal_max_points > 0 else 1
    coarse = np.ascontiguousarray(pts[::k]) if k > 1 else pts
    pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(coarse))
    if cfg.normal_radius_m > 0:
        pcd.estimate_normals(max_nn=cfg.normal_max_nn, radius=cfg.normal_radius_m)
    else:  # k nearest neighbours only: no radius search, several times faster
        pcd.estimate_normals(max_nn=cfg.normal_max_nn)
    n = pcd.point.normals.numpy().astype(np.float32)
    if k == 1:
        return n, 1, None
    nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(coarse))
    nns.knn_index()
    return n, k, nns


@dataclass(frozen=True)
class IcpPairs:
    """ICP correspondences of one alternation.

    Attributes:
        rows: (K,) rows into the rig's fitting subset (model vertices).
        d: (K, 3) paired cloud points, metres; n: (K, 3) their normals.
    """

    rows: np.ndarray
    d: np.ndarray
    n: np.ndarray


def icp_pairs(
    rig: SubjectRig,
    p: FaceParams,
    cloud: DepthCloud,
    cfg: RefineConfig,
    rng: np.random.Generator,
    n_samples: int | None = None,
) -> IcpPairs:
    """Sample camera-facing fitting vertices and pair them with their nearest cloud points."""
    empty = IcpPairs(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)))
    if cloud.empty:
        return empty
    k = n_samples or cfg.n_icp
    n_fit = len(rig.fit_idx)
    # Draw candidates first and blend only those (eq. 3 on a few hundred rows, not thousands).
    cand = rng.choice(n_fit, size=min(3 * k, n_fit), replace=False)
    S = rig.fit.blend_rows(p.e, cand) @ np.asarray(p.R, np.float32).T + np.asarray(p.T, np.float32)
    n_model = rig.fit_normals[cand] @ np.asarray(p.R, np.float32).T
    facing = np.flatnonzero(np.einsum("ij,ij->i", n_model, S) < 0)[:k]
    if len(facing) == 0:
        return empty
    rows = cand[facing]
    S, n_model = S[facing], n_model[facing]
    j, dist = cloud.nearest(S)
    normals = cloud.normals_of(j)
    cos_max = np.cos(np.radians(cfg.max_normal_angle_deg))
    ok = (dist < cfg.max_pair_dist_m) & (np.einsum("ij,ij->i", n_model, normals) > cos_max)
    return IcpPairs(
        rows[ok], cloud.points[j[ok]].astype(np.float64), normals[ok].astype(np.float64)
    )


def _clearly_facing(
    rig: SubjectRig, p: FaceParams, rng: np.random.Generator, n_samples: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Up to ``n_samples`` fitting vertices clearly facing the camera (the view ray and the
    normal over 107 degrees apart), from 3 ``n_samples`` drawn at random: their rows, (k, 3)
    camera-frame positions at ``p`` and (k, 3) normals, float64."""
    n_fit = len(rig.fit_idx)
    cand = rng.choice(n_fit, size=min(3 * n_samples, n_fit), replace=False)
    R = np.asarray(p.R, np.float64)
    S = rig.fit.blend_rows(p.e, cand).astype(np.float64) @ R.T + np.asarray(p.T, np.float64)
    n_model = rig.fit_normals[cand].astype(np.float64) @ R.T
    cos_view = np.einsum("ij,ij->i", n_model, S) / np.linalg.norm(S, axis=1)
    facing = np.flatnonzero(cos_view < -0.3)[:n_samples]
    return cand[facing], S[facing], n_model[facing]


def _crop_pixels(
    S: np.ndarray, cloud: DepthCloud, cam: PinholeCamera
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pixels of camera-frame points ``S`` in the cloud's crop: (column, row, inside)."""
    r0, r1, c0, c1 = cloud.box
    uv = np.rint(cam.project(S)).astype(np.int64)
    u, v = uv[:, 0] - c0, uv[:, 1] - r0
    return u, v, (u >= 0) & (u < c1 - c0) & (v >= 0) & (v < r1 - r0)


def projective_pairs(
    rig: SubjectRig,
    p: FaceParams,
    cloud: DepthCloud,
    cam: PinholeCamera,
    cfg: RefineConfig,
    rng: np.random.Generator,
    n_samples: int,
    radius_px: int = 0,
) -> IcpPairs:
    """Pairs by projection: each sampled camera-facing fitting vertex with the point on its
    camera ray at the mean depth of the (2 r + 1)^2 pixels around its projection, and the
    model's normal.

    Unlike a nearest neighbour in a noisy cloud, which is picked for being close to the model
    and so pulls the residual towards zero, the window mean does not depend on the model: a fit
    summed over many frames converges to the surface, not to its starting guess.
    """
    empty = IcpPairs(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)))
    if cloud.depth is None or cloud.depth.size == 0:
        return empty
    z = cloud.depth
    k = 2 * radius_px + 1
    valid = (z > 0).astype(np.float32)
    zsum = cv2.boxFilter(z, -1, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)
    cnt = cv2.boxFilter(valid, -1, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)
    # Clearly camera-facing only: near the silhouette the window mixes surfaces.
    rows, S, n_model = _clearly_facing(rig, p, rng, n_samples)
    u, v, ok = _crop_pixels(S, cloud, cam)
    zm = np.zeros(len(S))
    c = np.zeros(len(S))
    zm[ok] = zsum[v[ok], u[ok]]
    c[ok] = cnt[v[ok], u[ok]]
    ok &= c >= 0.6 * k * k
    zm = zm / np.maximum(c, 1)
    ok &= np.abs(zm - S[:, 2]) < cfg.max_pair_dist_m
    d = S[ok] * (zm[ok] / S[ok, 2])[:, None]
    return IcpPairs(rows[ok], d, n_model[ok])


def depth_offset(
    rig: SubjectRig,
    p: FaceParams,
    cloud: DepthCloud,
    cam: PinholeCamera,
    rng: np.random.Generator,
    n_samples: int = 200,
    min_samples: int = 30,
) -> float:
    """How far the measured depth lies behind the face at ``p``, metres: the median over
    clearly camera-facing fitting vertices of (the crop's depth at the vertex's pixel - the
    vertex's depth); nan where fewer than ``min_samples`` vertices see a depth.

    A start whose depth is off by more than ``max_pair_dist_m`` finds no ICP pairs at all, and
    the landmarks alone (drawn from that start) do not move it: this is the offset to move it
    by (:func:`recon.tracker._refine_from`)."""
    if cloud.depth is None or cloud.depth.size == 0:
        return float("nan")
    _, S, _ = _clearly_facing(rig, p, rng, n_samples)
    u, v, ok = _crop_pixels(S, cloud, cam)
    z = np.zeros(len(S))
    z[ok] = cloud.depth[v[ok], u[ok]]
    ok &= z > 0
    if ok.sum() < min_samples:
        return float("nan")
    return float(np.median(z[ok] - S[ok, 2]))


@dataclass(frozen=True)
class Energies:
    """Values of the energy terms (eq. 9-11) at a parameter set."""

    e2d: float
    e3d: float
    ereg: float


@dataclass(frozen=True)
class RefineResult:
    """Output of :func:`refine`.

    Attributes:
        params: refined (R, T, e); D is carried over from the input.
        before, after: energies at the start and at the end (with the final pairs).
        pairs: the last ICP pairs; n_pairs_mean: average pairs per alternation.
        timing_ms: time spent per part.
    """

    params: FaceParams
    before: Energies
    after: Energies
    pairs: IcpPairs
    n_pairs_mean: float
    timing_ms: dict = field(default_factory=dict)


@dataclass(frozen=True)
class _PoseTargets:
    """The rotation vectors and translations (mm) of theta* and theta_(t-1), theta_(t-2) that
    eq. 11 compares the pose with, computed once per :func:`refine` call."""

    star: tuple[np.ndarray, np.ndarray] | None
    prev: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None

    @staticmethod
    def of(star: FaceParams | None, prev: tuple[FaceParams, FaceParams] | None) -> _PoseTargets:
        s = None if star is None else (head_rotvec(star.R), np.asarray(star.T, np.float64) * MM)
        q = None
        if prev is not None:
            p1, p2 = prev
            q = (
                head_rotvec(p1.R),
                head_rotvec(p2.R),
                np.asarray(p1.T, np.float64) * MM,
                np.asarray(p2.T, np.float64) * MM,
            )
        return _PoseTargets(s, q)


def _pose_reg(p: FaceParams, tgt: _PoseTargets, cfg: RefineConfig) -> Terms:
    """Eq. 11 for (R, T) as residuals with their Jacobian in the pose step's parameters."""
    r_now = head_rotvec(p.R)
    Jr = so3_right_jacobian_inv(r_now)
    T_mm = np.asarray(p.T) * MM
    blocks = []  # (weight, residual (3,), rotation block?)
    if tgt.star is not None:
        blocks += [
            (cfg.alpha_R, r_now - tgt.star[0], True),
            (cfg.alpha_T, T_mm - tgt.star[1], False),
        ]
    if tgt.prev is not None:
        r1, r2, t1, t2 = tgt.prev
        blocks += [(cfg.beta_R, r_now - 2 * r1 + r2, True), (cfg.beta_T, T_mm - 2 * t1 + t2, False)]
    J = np.zeros((3 * len(blocks), 6))
    for k, (w, _, is_rot) in enumerate(blocks):
        if is_rot:
            J[3 * k : 3 * k + 3, :3] = np.sqrt(w) * Jr
        else:
            J[3 * k : 3 * k + 3, 3:] = np.sqrt(w) * MM * np.eye(3)
    r = np.concatenate([np.sqrt(w) * res for w, res, _ in blocks]) if blocks else np.zeros(0)
    return Terms(r, J, np.zeros((len(r), 0)))


@functools.lru_cache(maxsize=16)
def alpha_e_weights(names: tuple[str, ...], cfg: RefineConfig) -> np.ndarray:
    """(N_e,) the data-fidelity weight on each expression weight (read-only, cached)."""
    a = np.full(len(names), cfg.alpha_e, np.float64)
    if cfg.alpha_e_performance >= 0:
        a[fm.name_mask(names, fm.PERFORMANCE_WEIGHTS)] = cfg.alpha_e_performance
    a[fm.name_mask(names, fm.BROW_WEIGHTS)] = cfg.alpha_e_brow
    a.flags.writeable = False
    return a


def l1_scales(
    names: tuple[str, ...], cfg: RefineConfig, z_m: float, with_depth: bool = True
) -> np.ndarray:
    """(N_e,) the factor on ``e_l1`` of each expression weight for a head at ``z_m`` metres:
    1, except the brows' ``(e_l1_brow_ref_m / z_m)^2`` beyond ``e_l1_brow_ref_m``, and
    ``e_l1_mouth_scale`` on the mouth's shapes (``recon.face_model.MOUTH_SHAPE_WEIGHTS``) and
    ``e_l1_jaw_scale`` on ``jawOpen`` where there is depth (which sees a rounded mouth and an
    open jaw that the landmarks alone, under the stronger prior, would not read), and the
    brows' factor times ``e_l1_brow_down_scale`` on the frown (``recon.face_model.
    FROWN_WEIGHTS``) where there is depth."""
    s = np.ones(len(names))
    ref = cfg.e_l1_brow_ref_m
    if ref > 0 and z_m > ref:
        s[fm.name_mask(names, fm.BROW_WEIGHTS)] = (ref / z_m) ** 2
    if with_depth:
        s[fm.name_mask(names, fm.MOUTH_SHAPE_WEIGHTS)] = cfg.e_l1_mouth_scale
        s[fm.name_mask(names, ("jawOpen",))] = cfg.e_l1_jaw_scale
        s[fm.name_mask(names, fm.FROWN_WEIGHTS)] *= cfg.e_l1_brow_down_scale
    s[fm.name_mask(names, fm.SMILE_WEIGHTS)] *= cfg.e_l1_smile_scale
    return s


def _difference_rows(names: tuple[str, ...], pairs: list[tuple[str, str]]) -> np.ndarray:
    """(P, N_e) rows ``e_a - e_b`` for the ``(a, b)`` pairs of ``pairs`` (both among ``names``),
    read-only."""
    D = np.zeros((len(pairs), len(names)))
    for row, (a, b) in enumerate(pairs):
        D[row, names.index(a)], D[row, names.index(b)] = 1.0, -1.0
    D.flags.writeable = False
    return D


@functools.lru_cache(maxsize=16)
def symmetry_matrix(names: tuple[str, ...]) -> np.ndarray:
    """(P, N_e) rows ``e_L - e_R`` for the ``*_L`` / ``*_R`` pairs among expression ``names``
    (read-only, cached)."""
    pairs = [(n, n[:-2] + "_R") for n in names if n.endswith("_L") and n[:-2] + "_R" in names]
    return _difference_rows(names, pairs)


@functools.lru_cache(maxsize=16)
def brow_coupling_matrix(names: tuple[str, ...]) -> np.ndarray:
    """(P, N_e) rows ``browInnerUp_X - browOuterUp_X`` for each side X among expression
    ``names`` (read-only, cached)."""
    pairs = [(f"browInnerUp_{x}", f"browOuterUp_{x}") for x in "LR"]
    return _difference_rows(names, [(a, b) for a, b in pairs if a in names and b in names])


def _expr_reg(
    p: FaceParams,
    star: FaceParams | None,
    prev: tuple[FaceParams, FaceParams] | None,
    cfg: RefineConfig,
    sym: np.ndarray | None = None,
    alpha: np.ndarray | None = None,
    couple: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    n = len(p.e)
    rs, Js = [], []
    a = np.sqrt(np.full(n, cfg.alpha_e) if alpha is None else alpha)
    for D, weight in ((sym, cfg.e_symmetry), (couple, cfg.e_brow_coupling)):
        if D is not None and len(D) and weight > 0:  # pairs that move together
            rs.append(np.sqrt(weight) * (D @ p.e))
            Js.append(np.sqrt(weight) * D)
    if star is not None and a.any():
        rs.append(a * (p.e - star.e))
        Js.append(np.diag(a))
    if prev is not None and cfg.beta_e > 0:
        rs.append(np.sqrt(cfg.beta_e) * (p.e - 2 * prev[0].e + prev[1].e))
        Js.append(np.sqrt(cfg.beta_e) * np.eye(n))
    if cfg.e_ridge > 0:
        rs.append(np.sqrt(cfg.e_ridge) * p.e)
        Js.append(np.sqrt(cfg.e_ridge) * np.eye(n))
    if not rs:
        return np.zeros(0), np.zeros((0, n))
    return np.concatenate(rs), np.concatenate(Js)


def _data_terms(
    lm: fm.Blendshapes,
    fit: fm.Blendshapes,
    p: FaceParams,
    l_px: np.ndarray | None,
    pairs: IcpPairs,
    cam: PinholeCamera,
    w2d: float | np.ndarray,
    w3d: float,
    need: str,
) -> list[Terms]:
    """E2D and E3D terms; ``lm`` / ``fit`` are the landmark rows and the paired fitting rows
    of the rig's blendshapes, gathered once per alternation (:meth:`Blendshapes.subset`);
    ``w2d`` is E2D's weight, or (68,) one per landmark."""
    out = []
    if l_px is not None and np.any(np.asarray(w2d) > 0):
        Vl = lm.blend(p.e).astype(np.float64)
        out.append(landmark_terms(Vl, lm.dB, p, l_px, cam, w2d, need))
    if w3d > 0 and len(pairs.rows):
        Vf = fit.blend(p.e).astype(np.float64)
        out.append(plane_terms(Vf, fit.dB, p, pairs.d, pairs.n, w3d, need))
    return out


def energies(
    rig: SubjectRig,
    p: FaceParams,
    lm_rows: np.ndarray,
    l_px: np.ndarray | None,
    pairs: IcpPairs,
    cam: PinholeCamera,
    star: FaceParams | None,
    prev: tuple[FaceParams, FaceParams] | None,
    cfg: RefineConfig,
) -> Energies:
    """E2D (px^2), E3D (mm^2) and the pose part of Ereg at ``p``."""
    lm, fit = rig.lm.subset(lm_rows), rig.fit.subset(pairs.rows)
    return _energies(lm, fit, p, l_px, pairs, cam, star, prev, cfg)


def _energies(lm, fit, p, l_px, pairs, cam, star, prev, cfg) -> Energies:
    e2d = sum(t.energy() for t in _data_terms(lm, fit, p, l_px, pairs, cam, 1.0, 0.0, ""))
    e3d = sum(t.energy() for t in _data_terms(lm, fit, p, l_px, pairs, cam, 0.0, 1.0, ""))
    return Energies(e2d, e3d, _pose_reg(p, _PoseTargets.of(star, prev), cfg).energy())


def box_qp(
    H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, iters: int | None = None
) -> np.ndarray:
    """Minimise ``x^T H x / 2 + g^T x`` subject to ``lo <= x <= hi`` (H positive definite).

    A primal active-set method: variables at a bound whose gradient pushes outwards start fixed;
    solve on the free variables, and if that leaves the box, step to the first bound crossed and
    fix that variable; once inside, release the fixed variable whose gradient points most into
    the box. Exact at termination; the e step's few tens of variables take a handful of solves
    (compiled with numba: ~0.1 ms for 53 variables, against ~2 ms in numpy).
    """
    n = len(g)
    return _box_qp(
        np.ascontiguousarray(H, np.float64),
        np.ascontiguousarray(g, np.float64),
        np.ascontiguousarray(lo, np.float64),
        np.ascontiguousarray(hi, np.float64),
        4 * n + 10 if iters is None else int(iters),
    )


@numba.njit(cache=True)
def _box_qp(H, g, lo, hi, iters):  # pragma: no cover - compiled
    n = len(g)
    x = np.minimum(np.maximum(np.zeros(n), lo), hi)
    grad = H @ x + g
    fixed = ((x <= lo) & (grad > 0)) | ((x >= hi) & (grad < 0))
    for _ in range(iters):
        free = np.flatnonzero(~fixed)
        fix = np.flatnonzero(fixed)
        x_new = x.copy()
        if len(free):
            rhs = -g[free]
            for a in range(len(free)):
                for b in fix:
                    rhs[a] -= H[free[a], b] * x[b]
            Hf = np.empty((len(free), len(free)))
            for a in range(len(free)):
                for b in range(len(free)):
                    Hf[a, b] = H[free[a], free[b]]
            x_new[free] = np.linalg.solve(Hf, rhs)
        k = -1
        t_min = np.inf
        for i in free:
            d = x_new[i] - x[i]
            if x_new[i] < lo[i] - 1e-12 and d < 0:
                t = (lo[i] - x[i]) / d
            elif x_new[i] > hi[i] + 1e-12 and d > 0:
                t = (hi[i] - x[i]) / d
            else:
                continue
            if t < t_min:
                t_min, k = t, i
        if k >= 0:
            step = min(max(t_min, 0.0), 1.0)
            dk = x_new[k] - x[k]
            x = np.minimum(np.maximum(x + step * (x_new - x), lo), hi)
            x[k] = lo[k] if dk < 0 else hi[k]
            fixed[k] = True
            continue
        x = np.minimum(np.maximum(x_new, lo), hi)
        grad = H @ x + g
        best, best_g = -1, 0.0
        for i in fix:
            inward = ((x[i] <= lo[i]) and (grad[i] < 0)) or ((x[i] >= hi[i]) and (grad[i] > 0))
            if inward and (best < 0 or abs(grad[i]) > best_g):
                best, best_g = i, abs(grad[i])
        if best < 0:
            return x
        fixed[best] = False
    return np.minimum(np.maximum(x, lo), hi)


CHIN_68 = np.arange(6, 11)
"""The chin's five contour landmarks (iBUG 7-11, 0-based 6-10)."""

CHEEK_CONTOUR_68 = np.r_[0:6, 11:17]
"""The jaw contour's landmarks beside the chin (iBUG 1-6 and 12-17, 0-based 0-5 and 11-16)."""


@functools.lru_cache(maxsize=4)
def _expression_landmark_weights(chin: float, contour: float = 1.0) -> np.ndarray:
    """(68,) each landmark's weight in the expression step's E2D: ``chin`` on the chin's,
    ``contour`` on the rest of the jaw contour, 1 elsewhere (read-only)."""
    w = np.ones(68)
    w[CHIN_68] = chin
    w[CHEEK_CONTOUR_68] = contour
    w.flags.writeable = False
    return w


def _damped_normal_matrix(J: np.ndarray, damping: float) -> np.ndarray:
    """``J^T J`` with Levenberg-Marquardt damping on its diagonal (relative to its mean)."""
    H = J.T @ J
    H.flat[:: len(H) + 1] += damping * max(float(np.trace(H)) / len(H), 1e-12)
    return H


def _gn_solve(J: np.ndarray, r: np.ndarray, damping: float) -> np.ndarray:
    return -np.linalg.solve(_damped_normal_matrix(J, damping), J.T @ r)


def depth_noise_weight(ref_m: float, z_m: float, cap: float = np.inf) -> float:
    """A depth term's weight factor at distance ``z_m``: ``(ref_m / z_m)^4``, 1 / sigma^2 for
    depth noise growing as z^2, relative to ``ref_m``, at most ``cap``; 1 when ``ref_m`` <= 0
    (constant weight) or the distance is unknown. The refinement caps it at 1 (nearer faces
    keep the paper's w3D: their depth noise depends on the sensor more than on z^2, and the 2D
    term must keep a say); the identity does not."""
    if ref_m <= 0 or not z_m > 0:
        return 1.0
    return float(min(cap, (ref_m / z_m) ** 4))


def refine(
    rig: SubjectRig,
    cam: PinholeCamera,
    cloud: DepthCloud | None,
    init: FaceParams,
    l_px: np.ndarray | None,
    cfg: RefineConfig,
    star: FaceParams | None = None,
    prev: tuple[FaceParams, FaceParams] | None = None,
    w2d: float = 1.0,
    use_3d: bool = True,
    rng: np.random.Generator | None = None,
) -> RefineResult:
    """Minimise eq. 8 from ``init``.

    Args:
        rig: the subject.
        cam: colour camera (depth registered to it).
        cloud: the frame's prepared depth cloud (None: no E3D).
        init: start parameters (usually the regressor's output, which is also ``star``).
        l_px: (68, 2) tracked landmarks l_i (None: no E2D).
        cfg: weights and iteration counts.
        star: theta* of eq. 11 (the regressor's raw output); None drops the alpha terms.
        prev: (theta_(t-1), theta_(t-2)); None drops the beta terms.
        w2d: weight of E2D (1; 0 gives the depth-only baseline), scaled by
            ``(T_z / cfg.e2d_ref_m)^2`` for heads nearer than ``e2d_ref_m``.
        use_3d: False drops E3D (the RGB-only baseline).
        rng: random generator for the ICP samples.
    """
    rng = rng or np.random.default_rng(0)
    p = FaceParams(
        np.asarray(init.R, np.float64),
        np.asarray(init.T, np.float64),
        np.clip(np.asarray(init.e, np.float64), 0, 1),
        init.D,
    )
    timing = {"pairs": 0.0, "pose": 0.0, "expr": 0.0}
    use_3d = use_3d and cloud is not None and not cloud.empty
    no_pairs = IcpPairs(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)))
    pairs = no_pairs
    lm_rows = rig.landmark_rows(p.e, p.R, p.T, cam)
    targets = _PoseTargets.of(star, prev)
    names = tuple(rig.model.expression_names)
    sym = symmetry_matrix(names) if cfg.e_symmetry > 0 else None
    couple = brow_coupling_matrix(names) if cfg.e_brow_coupling > 0 else None
    alpha_e = alpha_e_weights(names, cfg)
    l1 = cfg.e_l1 * l1_scales(names, cfg, float(p.T[2]), use_3d) if cfg.e_l1 > 0 else None
    e_lm_w = None
    if use_3d and (cfg.e_chin_weight != 1.0 or cfg.e_contour_weight != 1.0):
        e_lm_w = _expression_landmark_weights(cfg.e_chin_weight, cfg.e_contour_weight)
    if cfg.e2d_ref_m > 0 and 0 < float(p.T[2]) < cfg.e2d_ref_m:
        w2d = w2d * (float(p.T[2]) / cfg.e2d_ref_m) ** 2  # E2D in pixels at e2d_ref_m
    w2d_e = w2d if e_lm_w is None else w2d * e_lm_w  # the expression step's E2D weight(s)
    k3d_nearest = depth_noise_weight(cfg.noise_ref_m, float(p.T[2]), cap=1.0)
    k3d_proj = k3d_nearest
    if cfg.projective_noise_ref_m > 0:
        k3d_proj = depth_noise_weight(cfg.projective_noise_ref_m, float(p.T[2]), cap=1.0)
    before = None
    n_pairs = []
    for it in range(cfg.outer_iters):
        t0 = time.perf_counter()
        lm_rows = rig.landmark_rows(p.e, p.R, p.T, cam)
        k3d = k3d_nearest
        if not use_3d:
            pairs = no_pairs
        elif it >= cfg.outer_iters - cfg.projective_iters:
            k3d = k3d_proj
            pairs = projective_pairs(
                rig, p, cloud, cam, cfg, rng, cfg.n_icp, cfg.projective_radius_px
            )
        else:
            pairs = icp_pairs(rig, p, cloud, cfg, rng)
        n_pairs.append(len(pairs.rows))
        lm, fit = rig.lm.subset(lm_rows), rig.fit.subset(pairs.rows)
        timing["pairs"] += time.perf_counter() - t0
        if before is None:
            before = _energies(lm, fit, p, l_px, pairs, cam, star, prev, cfg)

        t0 = time.perf_counter()
        for _ in range(cfg.pose_iters):
            terms = _data_terms(lm, fit, p, l_px, pairs, cam, w2d, k3d * cfg.w3d_pose, "p")
            terms.append(_pose_reg(p, targets, cfg))
            J = np.concatenate([t.J_pose for t in terms])
            r = np.concatenate([t.r for t in terms])
            if len(r) < 6:
                break
            x = _gn_solve(J, r, cfg.damping)
            p = FaceParams(p.R @ so3_exp(x[:3]), p.T + x[3:], p.e, p.D)
        timing["pose"] += time.perf_counter() - t0

        t0 = time.perf_counter()
        for _ in range(cfg.expr_iters):
            terms = _data_terms(lm, fit, p, l_px, pairs, cam, w2d_e, k3d * cfg.w3d_expr, "e")
            if not terms:
                break
            r_reg, J_reg = _expr_reg(p, star, prev, cfg, sym, alpha_e, couple)
            J = np.concatenate([t.J_e for t in terms] + [J_reg])
            r = np.concatenate([t.r for t in terms] + [r_reg])
            H = _damped_normal_matrix(J, cfg.damping)
            g = J.T @ r
            if l1 is not None:
                g = g + 0.5 * l1  # d/dx of sum_j l1_j (e_j + x_j), halved as H and g are
            x = box_qp(H, g, -p.e, 1.0 - p.e)
            p = FaceParams(p.R, p.T, np.clip(p.e + x, 0.0, 1.0), p.D)
        timing["expr"] += time.perf_counter() - t0

    if before is None:  # no alternation ran
        lm, fit = rig.lm.subset(lm_rows), rig.fit.subset(pairs.rows)
    after = _energies(lm, fit, p, l_px, pairs, cam, star, prev, cfg)
    return RefineResult(
        FaceParams(p.R, p.T, p.e.astype(np.float32), p.D),
        before if before is not None else after,
        after,
        pairs,
        float(np.mean(n_pairs)) if n_pairs else 0.0,
        {k: v * 1000.0 for k, v in timing.items()},
    )
