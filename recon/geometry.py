"""Small rigid-geometry helpers shared by the algorithms.

Convention: rotations are 3x3 matrices acting on column vectors, ``x' = R x``. Head pose maps
model coordinates to the colour camera frame, ``S = R V + T`` (paper eq. 4). The model frame is
ICT-FaceKit's: x towards the subject's left, y up, z out of the face; the camera frame is OpenCV's:
x right, y down, z forward. A frontal head therefore has ``R = diag(1, -1, -1)``.
"""

from __future__ import annotations

import numpy as np

FRONTAL_R = np.diag([1.0, -1.0, -1.0])
"""Rotation of a head that looks straight into the camera (model y up -> camera y down)."""


def rot_x(a: float) -> np.ndarray:
    """Rotation by ``a`` radians about x."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation by ``a`` radians about y."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation by ``a`` radians about z."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def head_rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Camera-from-model rotation of a head turned by yaw, pitch, roll (radians) from frontal.

    Convention: in the model frame, roll about z first (positive: the subject's left side goes
    up), then pitch about x (positive: the face looks down), then yaw about the vertical y axis
    (positive: the nose turns towards the subject's left); then the frontal flip ``FRONTAL_R``.
    """
    return FRONTAL_R @ rot_y(yaw) @ rot_x(pitch) @ rot_z(roll)


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation matrix of the rotation vector ``w`` (3,), radians."""
    w = np.asarray(w, dtype=np.float64)
    th = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + np.sin(th) / th * K + (1.0 - np.cos(th)) / th**2 * (K @ K)


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle of the relative rotation ``R_a^T R_b``, degrees, in [0, 180]."""
    c = (np.trace(np.asarray(R_a).T @ np.asarray(R_b)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (N, 3) of a triangle mesh; unused vertices get 0.

    Convention: triangles are counter-clockwise seen from outside, so normals point outwards.
    """
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    fn = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])  # (F, 3), |fn| = 2 area
    corners = t.reshape(-1)
    n = np.stack(
        [np.bincount(corners, np.repeat(fn[:, c], 3), minlength=len(v)) for c in range(3)], axis=1
    )
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def polyline_distance(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """(n,) distance of each of ``points`` (n, d) to the polyline through ``line`` (k, d), in
    the points' units (the segments' ends clamped; a closed line repeats its first point)."""
    d = np.full(len(points), np.inf)
    for p, q in zip(line[:-1], line[1:], strict=True):
        t = np.clip(((points - p) @ (q - p)) / max(float((q - p) @ (q - p)), 1e-12), 0, 1)
        d = np.minimum(d, np.linalg.norm(points - (p + t[:, None] * (q - p)), axis=1))
    return d


def neighbour_mean_operator(n_vertices: int, triangles: np.ndarray):
    """(N, N) sparse CSR matrix that takes each vertex to the mean of its edge neighbours (rows
    of unused vertices are 0)."""
    import scipy.sparse as sp

    t = np.asarray(triangles, np.int64)
    i = np.concatenate([t[:, 0], t[:, 1], t[:, 2], t[:, 1], t[:, 2], t[:, 0]])
    j = np.concatenate([t[:, 1], t[:, 2], t[:, 0], t[:, 0], t[:, 1], t[:, 2]])
    A = sp.csr_matrix((np.ones(len(i)), (i, j)), shape=(n_vertices, n_vertices))
    A.data[:] = 1.0  # an edge shared by two triangles counts once
    deg = np.asarray(A.sum(axis=1)).ravel()
    return sp.diags(np.divide(1.0, deg, out=np.zeros_like(deg), where=deg > 0)) @ A


def cavity_occlusion(
    vertices: np.ndarray,
    triangles: np.ndarray,
    depth_m: float,
    mean_operator=None,
    normals: np.ndarray | None = None,
) -> np.ndarray:
    """How deep each vertex lies in a hollow of the surface, (N,) in [0, 1]: the mean of its
    neighbours lies in front of it (along its outward normal) by this much over ``depth_m``,
    clipped; 0 on convex and flat parts. A cavity map: the share of the ambient light that
    creases, the nasolabial folds and the mouth's corners do not get.

    ``mean_operator``, ``normals``: :func:`neighbour_mean_operator` of the mesh and its
    :func:`vertex_normals`, where the caller has them.
    """
    v = np.asarray(vertices, np.float64)
    M = neighbour_mean_operator(len(v), triangles) if mean_operator is None else mean_operator
    n = vertex_normals(v, triangles) if normals is None else normals
    # Unused vertices have no neighbours and a zero normal, so they read 0.
    c = np.einsum("ij,ij->i", M @ v - v, n)
    return np.clip(c / depth_m, 0.0, 1.0)


def skew(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric cross-product matrices: (..., 3) -> (..., 3, 3), ``skew(a) @ b = a x b``."""
    v = np.asarray(v)
    out = np.zeros(v.shape[:-1] + (3, 3), dtype=v.dtype)
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a rotation matrix, radians; the inverse of :func:`so3_exp`."""
    R = np.asarray(R, dtype=np.float64)
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    th = float(np.arccos(c))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-7:
        return 0.5 * w
    if np.pi - th < 1e-5:  # near 180 degrees: axis from the symmetric part
        A = (R + np.eye(3)) / 2.0
        k = int(np.argmax(np.diag(A)))
        axis = A[:, k] / np.sqrt(max(A[k, k], 1e-12))
        return axis * th
    return th / (2.0 * np.sin(th)) * w


def so3_right_jacobian_inv(r: np.ndarray) -> np.ndarray:
    """``d log(exp(r) exp(d)) / d d`` at d = 0: the inverse right Jacobian of SO(3), (3, 3)."""
    r = np.asarray(r, dtype=np.float64)
    th = float(np.linalg.norm(r))
    K = skew(r)
    if th < 1e-6:
        return np.eye(3) + 0.5 * K + K @ K / 12.0
    coef = 1.0 / th**2 - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th))
    return np.eye(3) + 0.5 * K + coef * (K @ K)


def head_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector of the head relative to frontal: ``log(FRONTAL_R^T R)``, radians."""
    return so3_log(FRONTAL_R.T @ np.asarray(R))
