"""Shared pieces of the model fits: a subject's rig and the residual / Jacobian builders.

:class:`SubjectRig` holds a subject's blendshapes (eq. 2) restricted to the vertices the fits
touch: the landmark pool (68 landmarks and every jaw contour candidate) and the fitting subset.
The residual builders return ``(r, J)`` pairs for Gauss-Newton:

- the 2D landmark term of eq. 5, 7 and 9, ``(Pi_p(S_i) - l_i) / sqrt(N_l)``, in pixels;
- the point-to-plane ICP term of eq. 10, ``((S_k - d_k) . n_k)``, in millimetres;
- the point-to-point term of eq. 13, ``S_k - d_k``, in millimetres.

Pose parameters are a right-perturbation of the rotation, ``R <- R exp([delta]_x)`` (model
frame, radians), and a translation step (metres): ``J_pose`` has 6 columns ``(delta, dT)``.

Convention: ``S = R V + T`` (eq. 4), OpenCV camera frame, metres in, pixels / millimetres in the
residuals as stated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recon import face_model as fm
from recon.camera import PinholeCamera
from recon.geometry import projection_jacobian, skew, vertex_normals

MM = 1000.0
"""Metres to millimetres: the unit of the 3D residuals."""


@dataclass(frozen=True)
class FaceParams:
    """Per-frame shape parameters theta = (R, T, e), plus the regressor's 2D displacements D.

    Attributes:
        R: (3, 3) rotation, camera from model.
        T: (3,) translation, metres, camera frame.
        e: (N_e,) expression weights in [0, 1].
        D: (68, 2) pixel displacements of the landmarks from the model projection, or None.
    """

    R: np.ndarray
    T: np.ndarray
    e: np.ndarray
    D: np.ndarray | None = None


class SubjectRig:
    """A subject's blendshapes on the vertices the fits use; rebuilt when w_id changes."""

    def __init__(self, model: fm.FaceModel, w_id: np.ndarray | None = None):
        self.model = model
        self.w_id = (
            np.zeros(model.n_id, np.float32)
            if w_id is None
            else np.asarray(w_id, np.float32).copy()
        )
        self.B = model.blendshapes(self.w_id)
        pool = np.unique(np.concatenate([model.landmark_idx, *model.contour_candidates]))
        self.pool_idx = pool
        self.rows = np.full(model.n_vertices, -1, np.int64)
        self.rows[pool] = np.arange(len(pool))
        self.lm = self.B.subset(pool)
        self.fit_idx = model.sets.fit
        self.fit = self.B.subset(self.fit_idx)
        # Neutral normals at the fitting vertices (model frame): used for visibility and the
        # ICP normal test; expressions tilt them little.
        self.fit_normals = vertex_normals(self.B.B0, model.triangles)[self.fit_idx].astype(
            np.float32
        )

    def with_identity(self, w_id: np.ndarray) -> SubjectRig:
        return SubjectRig(self.model, w_id)

    def landmark_rows(
        self, e: np.ndarray, R: np.ndarray, T: np.ndarray, cam: PinholeCamera
    ) -> np.ndarray:
        """Rows of ``self.lm`` for the 68 landmarks at this pose (jaw on the silhouette)."""
        V = self.lm.blend(e)
        idx = fm.contour_landmark_indices(self.model, V, R, T, cam.project, rows=self.rows)
        return self.rows[idx]

    def landmarks_2d(self, p: FaceParams, cam: PinholeCamera, with_d: bool = True) -> np.ndarray:
        """Pixel positions (68, 2) of the landmarks for ``p`` (plus D when present)."""
        D = p.D[None] if (with_d and p.D is not None) else None
        return self.landmarks_2d_batch(
            np.asarray(p.R)[None], np.asarray(p.T)[None], np.asarray(p.e)[None], D, cam
        )[0]

    def landmarks_2d_batch(
        self, R: np.ndarray, T: np.ndarray, e: np.ndarray, D: np.ndarray | None, cam: PinholeCamera
    ) -> np.ndarray:
        """Vectorised :meth:`landmarks_2d` for K parameter sets: R (K, 3, 3), T (K, 3),
        e (K, N_e), D (K, 68, 2) or None; returns (K, 68, 2) pixels."""
        K = len(R)
        V = self.lm.B0.reshape(-1)[None] + np.asarray(e, np.float32) @ self.lm.dB_flat
        S = np.einsum("kij,knj->kni", R, V.reshape(K, -1, 3)) + T[:, None, :]  # (K, n, 3)
        uv = np.stack(
            [cam.fx * S[..., 0] / S[..., 2] + cam.cx, cam.fy * S[..., 1] / S[..., 2] + cam.cy],
            axis=-1,
        )  # (K, n, 2)
        rows = self.rows[self.model.landmark_idx]
        out = uv[:, rows].copy()
        # Jaw points on the silhouette: the candidate farthest out along the head's projected
        # lateral axis (see face_model.contour_landmark_indices).
        for k, cand in enumerate(self.model.contour_candidates):
            if len(cand) < 2:
                continue
            side = 1.0 if self.lm.B0[self.rows[self.model.landmark_idx[k]], 0] >= 0 else -1.0
            tip = T + 0.05 * side * R[:, :, 0]
            lat = np.stack(
                [
                    cam.fx * tip[:, 0] / tip[:, 2] - cam.fx * T[:, 0] / T[:, 2],
                    cam.fy * tip[:, 1] / tip[:, 2] - cam.fy * T[:, 1] / T[:, 2],
                ],
                1,
            )
            c_uv = uv[:, self.rows[cand]]  # (K, n_cand, 2)
            best = np.argmax(np.einsum("kcd,kd->kc", c_uv, lat), axis=1)
            out[:, k] = c_uv[np.arange(K), best]
        if D is not None:
            out = out + D
        return out


@dataclass(frozen=True)
class Terms:
    """A block of residuals with its Jacobians (columns: pose 6, expression N_e)."""

    r: np.ndarray
    J_pose: np.ndarray
    J_e: np.ndarray

    def energy(self) -> float:
        return float(self.r @ self.r)


def landmark_terms(
    V: np.ndarray,
    dB: np.ndarray,
    p: FaceParams,
    l_px: np.ndarray,
    cam: PinholeCamera,
    weight: float = 1.0,
) -> Terms:
    """Eq. 9: ``sqrt(weight / N_l) (Pi_p(R V_i + T) - l_i)``.

    Args:
        V: (L, 3) landmark points of the current shape, model frame.
        dB: (N_e, L, 3) blendshape deltas at those points.
        p: current parameters.
        l_px: (L, 2) target landmarks.
        cam: camera.
        weight: term weight.
    """
    R = np.asarray(p.R, np.float64)
    S = V @ R.T + p.T
    Jp = projection_jacobian(S, cam.fx, cam.fy)  # (L, 2, 3)
    s = np.sqrt(weight / len(V))
    r = (cam.project(S) - l_px).reshape(-1) * s
    dS_drot = -R @ skew(V.astype(np.float64))  # (L, 3, 3)
    J_pose = np.concatenate([Jp @ dS_drot, Jp], axis=2).reshape(-1, 6) * s
    RdB = np.einsum("ij,elj->lie", R, dB)  # (L, 3, N_e)
    J_e = np.einsum("lai,lie->lae", Jp, RdB).reshape(-1, dB.shape[0]) * s
    return Terms(r, J_pose, J_e)


def plane_terms(
    V: np.ndarray, dB: np.ndarray, p: FaceParams, d: np.ndarray, n: np.ndarray, weight: float = 1.0
) -> Terms:
    """Eq. 10: ``sqrt(weight / N_d) ((R V_k + T - d_k) . n_k)`` in millimetres."""
    R = np.asarray(p.R, np.float64)
    S = V @ R.T + p.T
    s = np.sqrt(weight / max(len(V), 1)) * MM
    r = np.einsum("kc,kc->k", S - d, n) * s
    # d/d delta of n . (R exp(delta) V) = n^T R (-[V]x) = (R^T n) x V ... written as below.
    Rn = n @ R  # (K, 3) = R^T n
    J_rot = np.cross(V, Rn)  # n^T R (-[V]x) = (V x R^T n)^T
    J_pose = np.concatenate([J_rot, n], axis=1) * s
    J_e = np.einsum("kc,ekc->ke", Rn, dB) * s
    return Terms(r, J_pose, J_e)


def point_terms(V: np.ndarray, p: FaceParams, d: np.ndarray, weight: float = 1.0) -> np.ndarray:
    """Eq. 13 residuals ``sqrt(weight / N_d) (R V_k + T - d_k)`` in millimetres, flattened."""
    S = V @ np.asarray(p.R).T + p.T
    return ((S - d) * (np.sqrt(weight / max(len(V), 1)) * MM)).reshape(-1)
