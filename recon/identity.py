"""On-the-fly identity adaptation (paper sec. 4.2, eq. 12-13).

    w_id = argmin E'2D + w3D E'3D                                              (12)
    E'2D = 1/N_l sum_i || Pi_p(R (C_r x_2 w_id x_3 gamma)_i + T) - l_i ||^2
    E'3D = 1/N_d sum_k || R (C_r x_2 w_id x_3 gamma)_k + T - d_k ||^2            (13)
    gamma = (1 - sum_j e_j) u_exp_0 + sum_j e_j u_exp_j

with (R, T, e) from the refinement. As the paper does, one sweep of coordinate descent per
frame, for the first frames until w_id converges or ``max_frames`` frames have passed; the
blendshapes are rebuilt after each update (eq. 2). For ICT-FaceKit's linear model the identity
Jacobian does not depend on gamma.

Choices where the paper is silent: the sweep is Gauss-Seidel on the energy linearised at the
current w_id (each coordinate's 1D problem is then a quadratic with a closed-form minimum); a
ridge ``prior ||w_id||^2`` keeps w_id near the model's N(0, 1) prior, since 2D landmarks and a
noisy cloud do not pin every mode; point-to-point pairs are nearest neighbours of sampled,
camera-facing fitting vertices, rejected beyond the refinement's pair distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recon import face_model as fm
from recon.camera import PinholeCamera
from recon.config import IdentityConfig, RefineConfig
from recon.fitting import MM, FaceParams, SubjectRig, landmark_terms, point_terms
from recon.refine import DepthCloud, icp_pairs


@dataclass(frozen=True)
class IdentityUpdate:
    """Result of one identity sweep.

    Attributes:
        rig: the subject rebuilt with the new w_id.
        delta: L2 norm of the change of w_id.
        e2d_before, e2d_after: E'2D (px^2); e3d_before, e3d_after: E'3D (mm^2), linearised.
    """

    rig: SubjectRig
    delta: float
    e2d_before: float
    e2d_after: float
    e3d_before: float
    e3d_after: float


def _gamma(model: fm.FaceModel, e: np.ndarray) -> np.ndarray:
    basis = model.basis
    if isinstance(basis, fm.BilinearBasis):
        return basis.expression_vector(e)
    return np.asarray(e)


def update_identity(
    rig: SubjectRig,
    p: FaceParams,
    l_px: np.ndarray,
    cloud: DepthCloud | None,
    cam: PinholeCamera,
    cfg: IdentityConfig,
    refine_cfg: RefineConfig,
    rng: np.random.Generator | None = None,
) -> IdentityUpdate:
    """One coordinate-descent sweep over w_id (eq. 12) at the refined (R, T, e)."""
    rng = rng or np.random.default_rng(0)
    model = rig.model
    gamma = _gamma(model, p.e)
    w = rig.w_id.astype(np.float64).copy()
    blocks_J, blocks_r = [], []

    rows = rig.landmark_rows(p.e, p.R, p.T, cam)
    Vl = rig.lm.blend_rows(p.e, rows).astype(np.float64)
    D_lm = model.basis.identity_jacobian(gamma, rig.pool_idx[rows])  # (N_id, L, 3)
    t2 = landmark_terms(Vl, D_lm, p, np.asarray(l_px, np.float64), cam)
    blocks_J.append(t2.J_e)
    blocks_r.append(t2.r)
    n2 = len(t2.r)

    if cloud is not None and not cloud.empty and cfg.w3d > 0:
        pairs = icp_pairs(rig, p, cloud, refine_cfg, rng, n_samples=cfg.n_points)
        if len(pairs.rows):
            Vf = rig.fit.blend_rows(p.e, pairs.rows).astype(np.float64)
            r3 = point_terms(Vf, p, pairs.d, cfg.w3d)
            D_f = model.basis.identity_jacobian(gamma, rig.fit_idx[pairs.rows])  # (N_id, K, 3)
            s = np.sqrt(cfg.w3d / len(pairs.rows)) * MM
            J3 = np.einsum("ij,nkj->kin", np.asarray(p.R, np.float64), D_f).reshape(-1, len(w))
            blocks_J.append(J3 * s)
            blocks_r.append(r3)
    J = np.concatenate(blocks_J)
    r = np.concatenate(blocks_r).copy()
    e2_0, e3_0 = float(r[:n2] @ r[:n2]), float(r[n2:] @ r[n2:])
    lam = cfg.prior
    w0 = w.copy()
    col_sq = np.einsum("ij,ij->j", J, J)
    for i in range(len(w)):
        a = J[:, i]
        step = -(a @ r + lam * w[i]) / (col_sq[i] + lam)
        w[i] += step
        r += a * step
    new = rig.with_identity(w.astype(np.float32))
    return IdentityUpdate(
        new,
        float(np.linalg.norm(w - w0)),
        e2_0,
        float(r[:n2] @ r[:n2]),
        e3_0,
        float(r[n2:] @ r[n2:]),
    )
