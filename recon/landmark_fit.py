"""Fitting the face model to 2D landmarks (paper sec. 3.1, eq. 5-7).

- :func:`fit_landmarks`: eq. 5 / eq. 7 for one image: (R, T, e) and optionally w_id minimising
  the landmark reprojection error, started from OpenCV's PnP on the subject's landmarks;
- :func:`fit_identity_multi`: eq. 6: one w_id for several images of a subject with their
  (R, T, e) held fixed; :func:`fit_subject` alternates it with per-image fits (the paper: three
  rounds);
- the 2D displacements ``D = l - Pi_p(S)`` of eq. 7 come out as a by-product. (The paper writes
  ``D_i = Pi_p(S_i) - l_i``; the opposite sign here makes ``l = Pi_p(S) + D``.)

Where the paper is silent: 2D landmarks do not pin identity and depth together, so w_id carries
a ridge prior (its modes are N(0, 1)); expression weights are bounded to [0, 1] and carry a small
ridge; each Gauss-Newton step is a bounded linear least-squares problem, solved on its normal
equations by the refinement's box-constrained solver (:func:`recon.refine.box_qp`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from recon.camera import PinholeCamera
from recon.fitting import FaceParams, SubjectRig, landmark_terms
from recon.geometry import FRONTAL_R, so3_exp
from recon.refine import box_qp


@dataclass(frozen=True)
class LandmarkFitResult:
    """Result of a landmark fit.

    Attributes:
        params: fitted (R, T, e) with D = l - Pi_p(S).
        w_id: identity weights used (fitted or given).
        rmse_px: landmark RMSE after the fit, pixels.
    """

    params: FaceParams
    w_id: np.ndarray
    rmse_px: float


def pnp_init(
    rig: SubjectRig, l_px: np.ndarray, cam: PinholeCamera, visible: np.ndarray | None = None
) -> FaceParams:
    """Initial (R, T) from OpenCV's iterative PnP on the neutral landmarks (jaw excluded)."""
    e0 = np.zeros(rig.model.n_exp, np.float32)
    V = rig.lm.blend(e0)[rig.rows[rig.model.landmark_idx]].astype(np.float64)
    use = np.ones(68, bool)
    use[:17] = False  # the jaw slides with pose; inner points are rigid enough
    if visible is not None:
        use &= np.asarray(visible, bool)
    obj, img = V[use], np.asarray(l_px, np.float64)[use]
    # Start frontal at the distance that matches the landmark spread.
    spread_m = np.linalg.norm(V[use] - V[use].mean(0), axis=1).mean()
    spread_px = np.linalg.norm(img - img.mean(0), axis=1).mean()
    z0 = cam.fx * spread_m / max(spread_px, 1e-6)
    c = img.mean(0)
    T0 = np.array([(c[0] - cam.cx) / cam.fx * z0, (c[1] - cam.cy) / cam.fy * z0, z0])
    rvec0, _ = cv2.Rodrigues(FRONTAL_R)
    ok, rvec, tvec = cv2.solvePnP(
        obj,
        img,
        cam.K,
        None,
        rvec0.copy(),
        T0.copy(),
        useExtrinsicGuess=True,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    tvec = np.asarray(tvec, np.float64).reshape(3)
    R, T = (cv2.Rodrigues(rvec)[0], tvec) if ok and tvec[2] > 0 else (FRONTAL_R, T0)
    return FaceParams(R, T, e0)


def _step(p: FaceParams, x: np.ndarray, n_e: int) -> FaceParams:
    R = p.R @ so3_exp(x[:3])
    return FaceParams(R, p.T + x[3:6], np.clip(p.e + x[6 : 6 + n_e], 0.0, 1.0))


def _bounded_lstsq(A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``argmin ||A x - b||^2`` subject to ``lo <= x <= hi`` (bounds may be infinite): the
    normal equations' box-constrained QP, exact at its active set (as scipy's BVLS, which this
    replaced: the same steps to ~1e-9, without importing scipy.optimize, 0.6 s at start-up)."""
    return box_qp(A.T @ A, -(A.T @ b), lo, hi)


def fit_landmarks(
    rig: SubjectRig,
    l_px: np.ndarray,
    cam: PinholeCamera,
    init: FaceParams | None = None,
    fit_identity: bool = False,
    visible: np.ndarray | None = None,
    iters: int = 10,
    id_prior: float = 1.0,
    e_prior: float = 0.01,
) -> tuple[LandmarkFitResult, SubjectRig]:
    """Eq. 5 (``fit_identity``) or eq. 7: fit the model to one image's 68 landmarks.

    Args:
        rig: the subject (its w_id is the start when ``fit_identity``).
        l_px: (68, 2) landmarks, pixels.
        cam: camera.
        init: start parameters; None: :func:`pnp_init`.
        fit_identity: also fit w_id (eq. 5); the rig is rebuilt for the result.
        visible: optional (68,) bool, landmarks that count.
        iters: Gauss-Newton iterations.
        id_prior: ridge weight on w_id (per unit weight, against the mean E2D in px^2).
        e_prior: ridge weight on e.

    Returns:
        The fit and the (possibly new) rig.
    """
    l_px = np.asarray(l_px, np.float64)
    vis = np.ones(68, bool) if visible is None else np.asarray(visible, bool)
    p = init if init is not None else pnp_init(rig, l_px, cam, vis)
    n_e, n_id = rig.model.n_exp, rig.model.n_id
    w = rig.w_id.astype(np.float64).copy()
    id_jac = rig.model.basis.identity_jacobian(p.e, rig.pool_idx) if fit_identity else None
    for _ in range(iters):
        rows = rig.landmark_rows(p.e, p.R, p.T, cam)[vis]
        Vl = rig.lm.blend(p.e)[rows].astype(np.float64)
        dB = rig.lm.dB[:, rows]
        if fit_identity:
            Vl = Vl + np.tensordot(w - rig.w_id, id_jac[:, rows], 1)
        t = landmark_terms(Vl, dB, p, l_px[vis], cam)
        blocks = [t.J_pose, t.J_e]
        if fit_identity:
            # Identity deltas enter the shape like expression deltas (eq. 3), so the same chain
            # rule gives their Jacobian.
            blocks.append(landmark_terms(Vl, id_jac[:, rows], p, l_px[vis], cam).J_e)
        J = np.concatenate(blocks, axis=1)
        r = t.r
        reg_rows = [
            np.sqrt(e_prior)
            * np.c_[np.zeros((n_e, 6)), np.eye(n_e), np.zeros((n_e, n_id if fit_identity else 0))]
        ]
        reg_r = [np.sqrt(e_prior) * p.e]
        if fit_identity:
            reg_rows.append(np.sqrt(id_prior) * np.c_[np.zeros((n_id, 6 + n_e)), np.eye(n_id)])
            reg_r.append(np.sqrt(id_prior) * w)
        A = np.concatenate([J, *reg_rows])
        b = -np.concatenate([r, *reg_r])
        lo = np.r_[np.full(6, -np.inf), -p.e, np.full(n_id if fit_identity else 0, -np.inf)]
        hi = np.r_[np.full(6, np.inf), 1.0 - p.e, np.full(n_id if fit_identity else 0, np.inf)]
        x = _bounded_lstsq(A, b, lo, hi)
        p = _step(p, x, n_e)
        if fit_identity:
            w = w + x[6 + n_e :]
        if np.abs(x).max() < 1e-7:
            break
    if fit_identity:
        rig = rig.with_identity(w.astype(np.float32))
    uv = rig.landmarks_2d(p, cam, with_d=False)
    D = l_px - uv
    rmse = float(np.sqrt(np.mean(np.sum(D[vis] ** 2, axis=1))))
    return LandmarkFitResult(FaceParams(p.R, p.T, p.e, D), rig.w_id.copy(), rmse), rig


def fit_identity_multi(
    rig: SubjectRig,
    samples: list[tuple[np.ndarray, FaceParams]],
    cam: PinholeCamera,
    iters: int = 3,
    id_prior: float = 1.0,
) -> SubjectRig:
    """Eq. 6: one w_id for all ``(landmarks, params)`` samples of a subject, their (R, T, e)
    held fixed. Returns the rig rebuilt with the new identity."""
    w = rig.w_id.astype(np.float64).copy()
    n_id = rig.model.n_id
    for _ in range(iters):
        As, bs = [], []
        for l_px, p in samples:
            rows = rig.landmark_rows(p.e, p.R, p.T, cam)
            D = rig.model.basis.identity_jacobian(p.e, rig.pool_idx)[:, rows]
            Vl = rig.lm.blend(p.e)[rows].astype(np.float64) + np.tensordot(w - rig.w_id, D, 1)
            t = landmark_terms(
                Vl, D, p, np.asarray(l_px, np.float64), cam, weight=1.0 / len(samples)
            )
            As.append(t.J_e)
            bs.append(-t.r)
        As.append(np.sqrt(id_prior) * np.eye(n_id))
        bs.append(-np.sqrt(id_prior) * w)
        dx = np.linalg.lstsq(np.concatenate(As), np.concatenate(bs), rcond=None)[0]
        w += dx
        if np.abs(dx).max() < 1e-6:
            break
    return rig.with_identity(w.astype(np.float32))


def fit_subject(
    rig: SubjectRig,
    landmarks: list[np.ndarray],
    cam: PinholeCamera,
    inits: list[FaceParams] | None = None,
    rounds: int = 3,
    id_prior: float = 1.0,
) -> tuple[SubjectRig, list[LandmarkFitResult]]:
    """Sec. 3.1: alternate eq. 6 (w_id over all images) and eq. 7 (per image), ``rounds`` times.

    Returns the subject's rig and each image's final eq. 7 fit (with its D).
    """
    fits = [
        fit_landmarks(rig, lm, cam, None if inits is None else inits[k])[0]
        for k, lm in enumerate(landmarks)
    ]
    for _ in range(rounds):
        rig = fit_identity_multi(
            rig,
            [(lm, f.params) for lm, f in zip(landmarks, fits, strict=True)],
            cam,
            id_prior=id_prior,
        )
        fits = [
            fit_landmarks(rig, lm, cam, f.params, iters=5)[0]
            for lm, f in zip(landmarks, fits, strict=True)
        ]
    return rig, fits
