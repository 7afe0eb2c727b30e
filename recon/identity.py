"""On-the-fly identity adaptation (paper sec. 4.2, eq. 12-13).

    w_id = argmin E'2D + w3D E'3D                                              (12)
    E'2D = 1/N_l sum_i || Pi_p(R (C_r x_2 w_id x_3 gamma)_i + T) - l_i ||^2
    E'3D = 1/N_d sum_k || R (C_r x_2 w_id x_3 gamma)_k + T - d_k ||^2            (13)
    gamma = (1 - sum_j e_j) u_exp_0 + sum_j e_j u_exp_j

with (R, T, e) from the refinement. As the paper does, coordinate descent on w_id each frame,
for the first frames until w_id converges or ``max_frames`` frames have passed; the blendshapes
are rebuilt after each update (eq. 2). For ICT-FaceKit's linear model the identity Jacobian does
not depend on gamma.

Choices where the paper is silent:
- the energy is accumulated over the frames seen so far (the sum of eq. 12 over frames, each
  linearised at the w_id of its frame, kept as normal equations ``H w = b``). Minimising one
  frame's energy alone, against the prior, left the identity shrunk towards the mean face
  every frame: with it the tracker's median translation error at 2 m was 7.3 mm, with the true
  identity 3.6 mm;
- with ``marginalise_pose`` the frame's pose is left free: the directions a rigid motion of
  the head explains are projected out of the frame's identity Jacobian and residual (the Schur
  complement of the pose in the joint identity + pose problem), so the identity does not absorb
  the frame's pose error (nor the mean face's bias in the pose);
- a ridge ``prior ||w_id||^2`` (once, not per frame) keeps w_id near the model's N(0, 1) prior,
  since 2D landmarks and a noisy cloud do not pin every mode; the accumulated system is small
  (N_id x N_id) and is solved exactly each frame (``sweeps`` > 0: Gauss-Seidel sweeps instead);
- the depth term is point-to-plane along the model's normal (``plane``), with *projective*
  pairs (``pairs``): each sampled, clearly camera-facing fitting vertex is paired with the
  point on its camera ray at the depth of its pixel (``window_radius_px`` 0, the default: a
  window mean is biased where the face is curved and flattens the learned face). The
  paper's nearest neighbours in a noisy cloud are chosen for being close to the model, so they
  under-read how far it is off, and an energy summed over frames then stays near the mean face.
  With the true pose and expression given, over 30 frames, the identity's shape error on the
  face (RMS after removing the mean offset) went from 4.1-7.3 mm (mean face) to 4.1-4.8 mm
  with nearest-neighbour point-to-point pairs and to 2.2-2.4 mm with projective point-to-plane
  pairs (prior 0.1, a 5 x 5 window; see ``IdentityConfig`` for the tracked benchmark figures);
- the depth term's weight follows the depth noise, ``w3d (noise_ref_m / z)^4`` (sigma ~ z^2):
  near heads are trusted more, far ones less, but never less than ``w3d_min``: summed over
  ~100 frames the far depth still pins the face better than the prior does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recon import face_model as fm
from recon.camera import PinholeCamera
from recon.config import IdentityConfig, RefineConfig
from recon.fitting import MM, FaceParams, SubjectRig, landmark_terms, plane_terms, point_terms
from recon.geometry import skew
from recon.refine import DepthCloud, depth_noise_weight, icp_pairs, projective_pairs

PAIRS = ("projective", "nearest")
"""The choices of ``identity.pairs``."""


@dataclass(frozen=True)
class IdentityEnergy:
    """Eq. 12 summed over the frames so far, as normal equations: the sum is
    ``w^T H w - 2 b^T w + const`` (each frame linearised at its own w_id).

    Attributes:
        H: (N_id, N_id) float64; b: (N_id,) float64; frames: frames summed.
    """

    H: np.ndarray
    b: np.ndarray
    frames: int = 0

    @classmethod
    def empty(cls, n_id: int) -> IdentityEnergy:
        return cls(np.zeros((n_id, n_id)), np.zeros(n_id), 0)


@dataclass(frozen=True)
class IdentityUpdate:
    """Result of one frame's identity update.

    Attributes:
        rig: the subject rebuilt with the new w_id.
        delta: L2 norm of the change of w_id.
        energy: the accumulated energy including this frame.
        e2d_before, e2d_after: this frame's E'2D (px^2); e3d_before, e3d_after: E'3D (mm^2),
            linearised.
    """

    rig: SubjectRig
    delta: float
    energy: IdentityEnergy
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
    energy: IdentityEnergy | None = None,
) -> IdentityUpdate:
    """Add this frame's eq. 12 at the refined (R, T, e) to ``energy`` and run coordinate
    descent on the sum (``energy`` None: this frame only)."""
    rng = rng or np.random.default_rng(0)
    model = rig.model
    gamma = _gamma(model, p.e)
    w = rig.w_id.astype(np.float64).copy()
    blocks_J, blocks_r, blocks_P = [], [], []

    rows = rig.landmark_rows(p.e, p.R, p.T, cam)
    Vl = rig.lm.blend_rows(p.e, rows).astype(np.float64)
    D_lm = model.basis.identity_jacobian(gamma, rig.pool_idx[rows])  # (N_id, L, 3)
    t2 = landmark_terms(Vl, D_lm, p, np.asarray(l_px, np.float64), cam)
    blocks_J.append(t2.J_e)
    blocks_r.append(t2.r)
    blocks_P.append(t2.J_pose)
    n2 = len(t2.r)

    if cloud is not None and not cloud.empty and cfg.w3d > 0:
        if cfg.pairs == "projective":
            pairs = projective_pairs(
                rig, p, cloud, cam, refine_cfg, rng, cfg.n_points, cfg.window_radius_px
            )
        else:
            pairs = icp_pairs(rig, p, cloud, refine_cfg, rng, n_samples=cfg.n_points)
        if len(pairs.rows):
            Vf = rig.fit.blend_rows(p.e, pairs.rows).astype(np.float64)
            D_f = model.basis.identity_jacobian(gamma, rig.fit_idx[pairs.rows])  # (N_id, K, 3)
            z = float(np.median(pairs.d[:, 2]))
            w3d = max(cfg.w3d * depth_noise_weight(cfg.noise_ref_m, z), cfg.w3d_min)
            if cfg.plane:
                t3 = plane_terms(Vf, D_f, p, pairs.d, pairs.n, w3d)
                blocks_J.append(t3.J_e)
                blocks_r.append(t3.r)
                blocks_P.append(t3.J_pose)
            else:
                r3 = point_terms(Vf, p, pairs.d, w3d)
                s = np.sqrt(w3d / len(pairs.rows)) * MM
                R = np.asarray(p.R, np.float64)
                J3 = np.einsum("ij,nkj->kin", R, D_f).reshape(-1, len(w))
                blocks_J.append(J3 * s)
                blocks_r.append(r3)
                # d r / d(delta, T) for the right perturbation R exp([delta]x): -R [V]x and I.
                Jp = np.concatenate(
                    [
                        -np.einsum("ij,kjl->kil", R, skew(Vf)),
                        np.broadcast_to(np.eye(3), (len(Vf), 3, 3)),
                    ],
                    axis=2,
                ).reshape(-1, 6)
                blocks_P.append(Jp * s)
    J = np.concatenate(blocks_J)
    r = np.concatenate(blocks_r)
    if cfg.marginalise_pose:
        # Leave to the pose what a rigid motion of this frame explains: project the pose
        # directions out of the identity columns and the residual (a Schur complement).
        Jp = np.concatenate(blocks_P)
        Hp = Jp.T @ Jp
        Hp[np.diag_indices(6)] += 1e-9 * max(float(np.trace(Hp)), 1e-12)
        K = np.linalg.solve(Hp, Jp.T)  # (6, n)
        J = J - Jp @ (K @ J)
        r = r - Jp @ (K @ r)
    e2_0, e3_0 = float(r[:n2] @ r[:n2]), float(r[n2:] @ r[n2:])
    # r(w') ~ r + J (w' - w): the frame adds J^T J to H and J^T (J w - r) to b.
    acc = energy or IdentityEnergy.empty(len(w))
    acc = IdentityEnergy(acc.H + J.T @ J, acc.b + J.T @ (J @ w - r), acc.frames + 1)
    A = acc.H + cfg.prior * np.eye(len(w))
    w0 = w.copy()
    if cfg.sweeps == 0:
        w = np.linalg.solve(A, acc.b)
    else:
        g = A @ w - acc.b  # gradient / 2, kept current through the sweeps
        diag = np.diag(A)
        for _ in range(cfg.sweeps):
            for i in range(len(w)):
                step = -g[i] / diag[i]
                w[i] += step
                g += A[:, i] * step
    r_new = r + J @ (w - w0)
    new = rig.with_identity(w.astype(np.float32))
    return IdentityUpdate(
        new,
        float(np.linalg.norm(w - w0)),
        acc,
        e2_0,
        float(r_new[:n2] @ r_new[:n2]),
        e3_0,
        float(r_new[n2:] @ r_new[n2:]),
    )
