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

import copy
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from recon import face_model as fm
from recon.camera import PinholeCamera
from recon.geometry import vertex_normals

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
    """A subject's blendshapes on the vertices the fits use; rebuilt when w_id changes.

    ``B`` (every vertex) is made on first use: the fits only touch ``lm`` and ``fit``, and
    :meth:`with_identity` rebuilds only those (for a linear model only their neutral rows; the
    expression deltas do not depend on the identity).
    """

    def __init__(self, model: fm.FaceModel, w_id: np.ndarray | None = None):
        self.model = model
        self.w_id = (
            np.zeros(model.n_id, np.float32)
            if w_id is None
            else np.asarray(w_id, np.float32).copy()
        )
        pool = np.unique(np.concatenate([model.landmark_idx, *model.contour_candidates]))
        self.pool_idx = pool
        self.rows = np.full(model.n_vertices, -1, np.int64)
        self.rows[pool] = np.arange(len(pool))
        self.fit_idx = model.sets.fit
        self._lm_rows = self.rows[model.landmark_idx]
        cc = model.contour_candidates
        width = max(len(c) for c in cc)
        self._jaw_cand = np.stack(
            [np.pad(self.rows[c], (0, width - len(c)), mode="edge") for c in cc]
        )  # (17, C), padded with the last candidate
        # The triangles around the fitting vertices (their normals need no others), with
        # their vertices renumbered.
        tri = model.triangles[np.isin(model.triangles, self.fit_idx).any(axis=1)]
        self._nrm_verts, inv = np.unique(tri, return_inverse=True)
        self._nrm_tri = inv.reshape(-1, 3)
        self._nrm_rows = np.searchsorted(self._nrm_verts, self.fit_idx)
        B = model.blendshapes(self.w_id)
        self.__dict__["B"] = B
        self._set_shapes(B.subset(pool), B.subset(self.fit_idx), B.B0[self._nrm_verts])

    def _set_shapes(self, lm: fm.Blendshapes, fit: fm.Blendshapes, nrm_B0: np.ndarray) -> None:
        self.lm, self.fit = lm, fit
        lm_jaw = self.rows[self.model.landmark_idx[:17]]
        self._jaw_side = np.where(lm.B0[lm_jaw, 0] >= 0, 1.0, -1.0)
        # Neutral normals at the fitting vertices (model frame): used for visibility and the
        # ICP normal test; expressions tilt them little.
        self.fit_normals = vertex_normals(nrm_B0, self._nrm_tri)[self._nrm_rows].astype(np.float32)

    @cached_property
    def B(self) -> fm.Blendshapes:
        """The subject's blendshapes on every vertex."""
        return self.model.blendshapes(self.w_id)

    def with_identity(self, w_id: np.ndarray) -> SubjectRig:
        """The same subject with identity weights ``w_id``."""
        basis = self.model.basis
        if not isinstance(basis, fm.LinearBasis):
            return SubjectRig(self.model, w_id)
        if "_id_basis" not in self.__dict__:  # once per subject, shared by its copies
            idx = np.concatenate([self.pool_idx, self._nrm_verts])
            self._id_basis = (
                basis.neutral[idx].reshape(-1),
                np.ascontiguousarray(basis.id_deltas[:, idx].reshape(basis.n_id, -1)),
            )
        new = copy.copy(self)
        new.__dict__.pop("B", None)
        new.w_id = np.asarray(w_id, np.float32).copy()
        mean, deltas = self._id_basis
        V = (mean + new.w_id @ deltas).reshape(-1, 3)
        n_pool = len(self.pool_idx)
        V_nrm = V[n_pool:]
        lm = fm.Blendshapes(V[:n_pool], self.lm.dB, self.lm.idx)
        fit = fm.Blendshapes(V_nrm[self._nrm_rows], self.fit.dB, self.fit.idx)
        for b, old in ((lm, self.lm), (fit, self.fit)):
            if "dB_rows" in old.__dict__:  # share the per-vertex layout too
                b.__dict__["dB_rows"] = old.__dict__["dB_rows"]
        new._set_shapes(lm, fit, V_nrm)
        return new

    def frontal_iod_px(self, T: np.ndarray, cam: PinholeCamera) -> float:
        """The outer-eye-corner distance (landmarks 36-45) in pixels of this neutral face seen
        from the front at the depth of ``T``: the scale of the face in the image whatever the
        head's turn."""
        a, b = self.lm.B0[self._lm_rows[[36, 45]]]
        return cam.fx * float(np.linalg.norm(a - b)) / max(float(T[2]), 1e-3)

    def landmark_rows(
        self, e: np.ndarray, R: np.ndarray, T: np.ndarray, cam: PinholeCamera
    ) -> np.ndarray:
        """Rows of ``self.lm`` for the 68 landmarks at this pose (jaw on the silhouette)."""
        rows, _ = self._rows_uv(np.asarray(R)[None], np.asarray(T)[None], np.asarray(e)[None], cam)
        return rows[0]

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
        rows, uv = self._rows_uv(R, T, e, cam)
        out = uv[np.arange(len(R))[:, None], rows]
        return out + D if D is not None else out

    def _rows_uv(self, R, T, e, cam) -> tuple[np.ndarray, np.ndarray]:
        """(K, 68) landmark rows with the jaw on the silhouette, and (K, n_pool, 2) pixels.

        The rule of :func:`recon.face_model.contour_landmark_indices`, vectorised: each jaw
        point takes the candidate farthest out along the head's projected lateral axis.
        """
        R = np.asarray(R, np.float64)
        T = np.asarray(T, np.float64)
        K = len(R)
        V = self.lm.B0.reshape(-1)[None] + np.asarray(e, np.float32) @ self.lm.dB_flat
        S = np.einsum("kij,knj->kni", R, V.reshape(K, -1, 3)) + T[:, None, :]  # (K, n, 3)
        uv = np.stack(
            [cam.fx * S[..., 0] / S[..., 2] + cam.cx, cam.fy * S[..., 1] / S[..., 2] + cam.cy],
            axis=-1,
        )  # (K, n, 2)

        def proj(P):
            return np.stack([cam.fx * P[:, 0] / P[:, 2], cam.fy * P[:, 1] / P[:, 2]], axis=1)

        o = proj(T)
        lat_pos = proj(T + 0.05 * R[:, :, 0]) - o
        lat_neg = proj(T - 0.05 * R[:, :, 0]) - o
        lat = np.where(self._jaw_side[None, :, None] > 0, lat_pos[:, None], lat_neg[:, None])
        c_uv = uv[:, self._jaw_cand]  # (K, 17, C, 2)
        best = np.argmax(np.einsum("kjcd,kjd->kjc", c_uv, lat), axis=2)  # (K, 17)
        rows = np.tile(self._lm_rows, (K, 1))
        rows[:, :17] = self._jaw_cand[np.arange(17)[None], best]
        return rows, uv


@dataclass(frozen=True)
class Terms:
    """A block of residuals with its Jacobians (columns: pose 6, expression N_e)."""

    r: np.ndarray
    J_pose: np.ndarray
    J_e: np.ndarray

    def energy(self) -> float:
        return float(self.r @ self.r)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two (n, 3) arrays (a few times cheaper than ``np.cross``)."""
    out = np.empty(a.shape)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def landmark_terms(
    V: np.ndarray,
    dB: np.ndarray,
    p: FaceParams,
    l_px: np.ndarray,
    cam: PinholeCamera,
    weight: float | np.ndarray = 1.0,
    need: str = "pe",
) -> Terms:
    """Eq. 9: ``sqrt(weight / N_l) (Pi_p(R V_i + T) - l_i)``.

    Args:
        V: (L, 3) landmark points of the current shape, model frame.
        dB: (N_e, L, 3) blendshape deltas at those points.
        p: current parameters.
        l_px: (L, 2) target landmarks.
        cam: camera.
        weight: term weight, or (L,) one per landmark.
        need: which Jacobians to build: "p" pose, "e" expression (others come back empty).
    """
    R = np.asarray(p.R, np.float64)
    S = V @ R.T + np.asarray(p.T, np.float64)
    iz = 1.0 / S[:, 2]
    s = np.sqrt(np.asarray(weight, np.float64) / len(V))
    if s.ndim:  # one weight per landmark: one per residual row (x, y)
        s = np.repeat(s, 2)[:, None]
    r = np.empty((len(V), 2))
    r[:, 0] = cam.fx * S[:, 0] * iz + cam.cx - l_px[:, 0]
    r[:, 1] = cam.fy * S[:, 1] * iz + cam.cy - l_px[:, 1]
    # Rows of d(u, v)/dS: a = (fx/z, 0, -fx x/z^2), b = (0, fy/z, -fy y/z^2).
    a = np.zeros((len(V), 3))
    b = np.zeros((len(V), 3))
    a[:, 0] = cam.fx * iz
    a[:, 2] = -cam.fx * S[:, 0] * iz**2
    b[:, 1] = cam.fy * iz
    b[:, 2] = -cam.fy * S[:, 1] * iz**2
    Ra, Rb = a @ R, b @ R  # R^T a, R^T b
    J_pose = np.zeros((2 * len(V), 0))
    J_e = np.zeros((2 * len(V), 0))
    if "p" in need:
        # w^T R (-[V]x) = (V x R^T w)^T for the right perturbation R exp([delta]x).
        J_pose = np.empty((len(V), 2, 6))
        J_pose[:, 0, :3] = _cross(V, Ra)
        J_pose[:, 1, :3] = _cross(V, Rb)
        J_pose[:, 0, 3:] = a
        J_pose[:, 1, 3:] = b
        J_pose = J_pose.reshape(-1, 6) * s
    if "e" in need:
        J_e = np.stack([np.einsum("lc,elc->le", Ra, dB), np.einsum("lc,elc->le", Rb, dB)], axis=1)
        J_e = J_e.reshape(-1, dB.shape[0]) * s
    return Terms(r.reshape(-1) * (s[:, 0] if s.ndim else s), J_pose, J_e)


def plane_terms(
    V: np.ndarray,
    dB: np.ndarray,
    p: FaceParams,
    d: np.ndarray,
    n: np.ndarray,
    weight: float = 1.0,
    need: str = "pe",
) -> Terms:
    """Eq. 10: ``sqrt(weight / N_d) ((R V_k + T - d_k) . n_k)`` in millimetres."""
    R = np.asarray(p.R, np.float64)
    S = V @ R.T + np.asarray(p.T, np.float64)
    s = np.sqrt(weight / max(len(V), 1)) * MM
    r = np.einsum("kc,kc->k", S - d, n) * s
    Rn = n @ R  # (K, 3) = R^T n
    J_pose = np.zeros((len(V), 0))
    J_e = np.zeros((len(V), 0))
    if "p" in need:
        # n^T R (-[V]x) = (V x R^T n)^T for the right perturbation R exp([delta]x).
        J_pose = np.concatenate([_cross(V, Rn), n], axis=1) * s
    if "e" in need:
        J_e = np.einsum("kc,ekc->ke", Rn, dB) * s
    return Terms(r, J_pose, J_e)


def point_terms(V: np.ndarray, p: FaceParams, d: np.ndarray, weight: float = 1.0) -> np.ndarray:
    """Eq. 13 residuals ``sqrt(weight / N_d) (R V_k + T - d_k)`` in millimetres, flattened."""
    S = V @ np.asarray(p.R).T + p.T
    return ((S - d) * (np.sqrt(weight / max(len(V), 1)) * MM)).reshape(-1)
