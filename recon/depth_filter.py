"""Depth recovery with a dense face prior (paper sec. 5, eq. 14-16).

    min_X  E_r(X) + lambda_d E_d(X, Z) + lambda_f E_f(X, V)                           (14)
    E_r    = 1/2 sum_i sum_{j in Omega_i} alpha_ij (X(i) - X(j))^2                     (15)
    E_d    = 1/2 ||X - Z||^2,   E_f = 1/2 ||X - V||^2
    X^{t+1}(i) = (lambda_d Z(i) + lambda_f V(i) + sum_j (alpha_ij + alpha_ji) X^t(j))
                 / (lambda_d + lambda_f + sum_j (alpha_ij + alpha_ji))                   (16)

Z is the raw depth, V the depth of the tracked blendshape rendered at the colour camera
(:func:`render_prior`), X the recovered depth. With ``lambda_f = 0`` the same filter is the
colour-guided baseline (standing in for the paper's [9]).

Choices where the paper is silent:
- alpha_ij: joint trilateral weights ``exp(-|i - j|^2 / 2 s_p^2 - |c_i - c_j|^2 / 2 s_c^2
  - (X0_i - X0_j)^2 / 2 s_d^2)`` over the (2r + 1)^2 - 1 neighbours, normalised to sum to 1 over
  j, computed once from the start depth X0 (Z where valid, else V) and the RGB colour;
- a term acts only where its input is valid: lambda_d where Z > 0, lambda_f where V > 0 and
  |Z - V| <= ``prior_max_gap_m`` (a hand or hair in front of the face is not pulled onto the
  model); a Z more than that gap *behind* the face surface (a mixed pixel at a depth edge: an
  occluder can only be in front) counts as missing, so the prior fills it; pixels with neither
  stay invalid and take no part;
- the filter runs on the box of the prior plus ``margin_px`` (the face region); depth outside
  it is returned unchanged; Jacobi iterations (eq. 16 as written), compiled with numba;
- an extension (``prior_correction_sigma_px``, 0 turns it off): V is corrected by the
  low-pass part of its disagreement with Z before eq. 16 (:func:`correct_prior`). The
  rendered blendshape carries the tracker's pose and identity errors, which are smooth over the
  face (measured: 4.4 mm MAE for V at 1.75 m, 1.1 mm after the correction with 3 px), while the
  relief it adds is what the raw depth lacks.

Convention: depth maps are (H, W) float32 z-depth in metres, colour camera; 0 means no depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from recon import face_model as fm
from recon.camera import PinholeCamera
from recon.config import DepthFilterConfig
from recon.render import RenderResult, projected_roi, rasterize_mesh

# numba tries TBB first; the TBB that ships beside Open3D is too old for it and warns on every
# run before numba falls back to OpenMP. Ask for OpenMP (then the workqueue) directly.
numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]


@dataclass(frozen=True)
class FacePrior:
    """The tracked face rendered at the colour camera (the V of eq. 14).

    Attributes:
        render: the render of the tracked mesh (``depth_m`` is V; triangle ids and
            barycentrics locate each pixel on the model).
        roi: (r0, r1, c0, c1) pixel box of the face area's projection (forehead to chin, ear to
            ear), end exclusive; None when the face is not in view.
    """

    render: RenderResult
    roi: tuple[int, int, int, int] | None

    @property
    def depth_m(self) -> np.ndarray:
        return self.render.depth_m


def color_guided_depth(
    raw_depth_m: np.ndarray,
    color: np.ndarray,
    roi: tuple[int, int, int, int],
    cfg: DepthFilterConfig,
) -> np.ndarray:
    """The colour-guided baseline: eq. 16 without the prior (lambda_f = 0), with its own
    ``baseline_lambda_d``."""
    return recover_depth(raw_depth_m, color, None, roi, cfg, 0.0, cfg.baseline_lambda_d)


def render_prior(
    model: fm.FaceModel,
    blendshapes: fm.Blendshapes,
    R: np.ndarray,
    T: np.ndarray,
    e: np.ndarray,
    cam: PinholeCamera,
) -> FacePrior:
    """Render the tracked blendshape (eq. 3 with the subject's blendshapes, pose R, T)."""
    V = fm.transform(blendshapes.blend(e), R, T)
    roi = projected_roi(V[model.sets.face], cam, margin_px=0)
    return FacePrior(rasterize_mesh(V, model.render_triangles, cam), roi)


def expand_roi(
    roi: tuple[int, int, int, int], margin_px: int, shape: tuple[int, int]
) -> tuple[int, int, int, int]:
    r0, r1, c0, c1 = roi
    H, W = shape
    return (
        max(r0 - margin_px, 0),
        min(r1 + margin_px, H),
        max(c0 - margin_px, 0),
        min(c1 + margin_px, W),
    )


def _check(depth_m: np.ndarray, color: np.ndarray, name: str) -> None:
    if depth_m.ndim != 2:
        raise ValueError(f"{name} must be an (H, W) depth map in metres, got shape {depth_m.shape}")
    if color.shape[:2] != depth_m.shape or color.ndim != 3 or color.shape[2] != 3:
        raise ValueError(
            f"colour image {color.shape} does not match the {name} {depth_m.shape}: the depth "
            "must be registered to the colour camera (H, W, 3)"
        )


def recover_depth(
    raw_depth_m: np.ndarray,
    color: np.ndarray,
    prior_depth_m: np.ndarray | None,
    roi: tuple[int, int, int, int],
    cfg: DepthFilterConfig,
    lambda_f: float | None = None,
    lambda_d: float | None = None,
) -> np.ndarray:
    """Eq. 16 on ``roi`` (the face box plus margin); returns the recovered depth, (H, W) float32.

    Args:
        raw_depth_m: Z, (H, W) metres, 0 where missing.
        color: (H, W, 3) uint8 RGB registered to the depth.
        prior_depth_m: V, (H, W) metres, 0 where the face model is not seen; None: no prior.
        roi: (r0, r1, c0, c1) pixel box to filter, end exclusive.
        cfg: lambda_d, lambda_f, iterations, neighbourhood and weight scales.
        lambda_f: overrides ``cfg.lambda_f`` (0 gives the colour-guided baseline).
        lambda_d: overrides ``cfg.lambda_d``.
    """
    _check(raw_depth_m, color, "raw depth")
    lf = cfg.lambda_f if lambda_f is None else float(lambda_f)
    out = np.array(raw_depth_m, dtype=np.float32, copy=True)
    r0, r1, c0, c1 = roi
    if r1 <= r0 or c1 <= c0:
        return out
    Z = np.ascontiguousarray(out[r0:r1, c0:c1])
    Z[~np.isfinite(Z)] = 0.0
    if prior_depth_m is None or lf <= 0:
        V = np.zeros_like(Z)
    else:
        if prior_depth_m.shape != raw_depth_m.shape:
            raise ValueError(
                f"prior depth {prior_depth_m.shape} and raw depth {raw_depth_m.shape} differ"
            )
        V = np.ascontiguousarray(prior_depth_m[r0:r1, c0:c1], dtype=np.float32)
        if cfg.prior_correction_sigma_px > 0:
            V = correct_prior(Z, V, cfg.prior_correction_sigma_px, cfg.prior_max_gap_m)
    C = np.ascontiguousarray(color[r0:r1, c0:c1], dtype=np.float32)
    X = _filter(
        Z,
        V,
        C,
        float(cfg.lambda_d if lambda_d is None else lambda_d),
        lf,
        int(cfg.iterations),
        int(cfg.radius_px),
        float(cfg.sigma_space_px),
        float(cfg.sigma_color),
        float(cfg.sigma_depth_m),
        float(cfg.prior_max_gap_m),
    )
    out[r0:r1, c0:c1] = X
    return out


def correct_prior(Z: np.ndarray, V: np.ndarray, sigma_px: float, max_gap_m: float) -> np.ndarray:
    """V plus the low-pass part of Z - V (Gaussian normalised convolution over the pixels
    where both are valid and within ``max_gap_m``): the tracked model's pose and identity
    errors are smooth across the face, its relief is what the prior adds."""
    import cv2

    m = ((Z > 0) & (V > 0) & (np.abs(Z - V) <= max_gap_m)).astype(np.float32)
    D = np.where(m > 0, Z - V, 0.0).astype(np.float32)
    k = 2 * int(np.ceil(3 * sigma_px)) + 1
    num = cv2.GaussianBlur(D, (k, k), sigma_px, borderType=cv2.BORDER_CONSTANT)
    den = cv2.GaussianBlur(m, (k, k), sigma_px, borderType=cv2.BORDER_CONSTANT)
    off = np.where(den > 1e-3, num / np.maximum(den, 1e-3), 0.0)
    return np.where(V > 0, V + off, 0.0).astype(np.float32)


@numba.njit(cache=True, parallel=True)
def _filter(Z, V, C, lam_d, lam_f, iters, r, s_p, s_c, s_d, max_gap):  # pragma: no cover
    h, w = Z.shape
    K = (2 * r + 1) ** 2 - 1
    dy = np.empty(K, np.int64)
    dx = np.empty(K, np.int64)
    k = 0
    for a in range(-r, r + 1):
        for b in range(-r, r + 1):
            if a != 0 or b != 0:
                dy[k] = a
                dx[k] = b
                k += 1
    # Per-pixel data weights and the start depth X0.
    ld = np.zeros((h, w), np.float32)
    lf = np.zeros((h, w), np.float32)
    X0 = np.zeros((h, w), np.float32)
    for i in numba.prange(h):
        for j in range(w):
            z, v = Z[i, j], V[i, j]
            if lam_f > 0 and v > 0 and z - v > max_gap:
                z = 0.0  # far behind the face surface: a mixed pixel at a depth edge
            if z > 0:
                ld[i, j] = lam_d
                X0[i, j] = z
                if v > 0 and abs(z - v) <= max_gap:
                    lf[i, j] = lam_f
            elif v > 0 and lam_f > 0:
                lf[i, j] = lam_f
                X0[i, j] = v
    # alpha_ij (eq. 15), normalised over j.
    A = np.zeros((h, w, K), np.float32)
    inv_p, inv_c, inv_d = 0.5 / s_p**2, 0.5 / s_c**2, 0.5 / s_d**2
    for i in numba.prange(h):
        for j in range(w):
            if X0[i, j] <= 0:
                continue
            tot = 0.0
            for k in range(K):
                y, x = i + dy[k], j + dx[k]
                if y < 0 or y >= h or x < 0 or x >= w or X0[y, x] <= 0:
                    continue
                dc = 0.0
                for c in range(3):
                    dc += (C[i, j, c] - C[y, x, c]) ** 2
                dd = X0[i, j] - X0[y, x]
                wk = np.exp(-(dy[k] ** 2 + dx[k] ** 2) * inv_p - dc * inv_c - dd * dd * inv_d)
                A[i, j, k] = wk
                tot += wk
            if tot > 0:
                for k in range(K):
                    A[i, j, k] /= tot
    # alpha_ij + alpha_ji: neighbour k of i is (y, x); i is neighbour K - 1 - k of (y, x).
    S = np.zeros((h, w, K), np.float32)
    for i in numba.prange(h):
        for j in range(w):
            for k in range(K):
                y, x = i + dy[k], j + dx[k]
                if 0 <= y < h and 0 <= x < w:
                    S[i, j, k] = A[i, j, k] + A[y, x, K - 1 - k]
    # Eq. 16, Jacobi iterations.
    X = X0.copy()
    Xn = X0.copy()
    for _ in range(iters):
        for i in numba.prange(h):
            for j in range(w):
                if X0[i, j] <= 0:
                    continue
                num = ld[i, j] * Z[i, j] + lf[i, j] * V[i, j]
                den = ld[i, j] + lf[i, j]
                for k in range(K):
                    s = S[i, j, k]
                    if s > 0:
                        num += s * X[i + dy[k], j + dx[k]]
                        den += s
                Xn[i, j] = num / den if den > 0 else X[i, j]
        X, Xn = Xn, X
    return X
