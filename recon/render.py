"""Ray-cast rendering of a triangle mesh at a pinhole camera (Open3D ``RaycastingScene``).

Gives per pixel: z-depth, the hit triangle, its barycentric weights, the triangle normal, and
any per-vertex attribute interpolated with those weights (colour, model coordinates, labels).
Used by the synthetic recordings and by the face-prior depth (paper sec. 5, the ``V`` of eq. 15).

Convention: vertices in the OpenCV camera frame, metres; one ray per pixel centre with direction
``((u - cx) / fx, (v - cy) / fy, 1)``, so the ray parameter at the hit is the z-depth. Rays are cast
only inside the bounding box of the projected mesh (plus a margin); everything outside is a miss.
Barycentric weights ``(w0, w1, w2)`` give the hit point ``w0 p0 + w1 p1 + w2 p2`` of the triangle
``(p0, p1, p2)``. Triangles facing away from the camera are culled before the ray scene is built
(as a rasteriser does): on a consistently oriented mesh they are never the first hit, and
leaving them out nearly halves the cost of building the ray scene.

:func:`rasterize_mesh` gives the same result by z-buffer rasterisation (numba), with the same
pixel centres, depth and perspective-correct barycentric weights, for a mesh that changes every
frame (the face prior): it needs no acceleration structure, which ray casting rebuilds per mesh.
The two differ only on pixels whose centre lies on a triangle edge (a different, equally valid
triangle of the two that share it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import open3d as o3d

from recon.camera import PinholeCamera

_MISS = np.uint32(0xFFFFFFFF)


@dataclass(frozen=True)
class RenderResult:
    """What a camera sees of a mesh.

    Attributes:
        depth_m: (H, W) float32 z-depth, metres; 0 where no triangle is hit.
        tri_id: (H, W) int32 index into ``triangles``; -1 where no triangle is hit.
        bary: (H, W, 3) float32 barycentric weights of the hit triangle's vertices.
        normal_cam: (H, W, 3) float32 unit triangle normals, camera frame (outwards for
            counter-clockwise triangles); 0 where nothing is hit.
        triangles: (F, 3) the triangles that were rendered (for :meth:`interpolate`).
    """

    depth_m: np.ndarray
    tri_id: np.ndarray
    bary: np.ndarray
    normal_cam: np.ndarray
    triangles: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool, pixels where the mesh is hit."""
        return self.tri_id >= 0

    def interpolate(self, attr: np.ndarray, fill: float = 0.0) -> np.ndarray:
        """Per-vertex attribute (N,) or (N, C) to an image (H, W) or (H, W, C), float32.

        Pixels with no hit get ``fill``.
        """
        a = np.asarray(attr, dtype=np.float32)
        squeeze = a.ndim == 1
        if squeeze:
            a = a[:, None]
        H, W = self.tri_id.shape
        out = np.full((H, W, a.shape[1]), fill, np.float32)
        m = self.mask
        tri = self.triangles[self.tri_id[m]]  # (n, 3)
        b = self.bary[m]  # (n, 3)
        out[m] = np.einsum("nk,nkc->nc", b, a[tri])
        return out[..., 0] if squeeze else out

    def nearest_vertex(self) -> np.ndarray:
        """(H, W) int64 index of the hit triangle's vertex with the largest weight, -1 on a miss."""
        out = np.full(self.tri_id.shape, -1, np.int64)
        m = self.mask
        tri = self.triangles[self.tri_id[m]]
        out[m] = tri[np.arange(len(tri)), np.argmax(self.bary[m], axis=1)]
        return out


def projected_roi(
    vertices_cam: np.ndarray, camera: PinholeCamera, margin_px: int = 2
) -> tuple[int, int, int, int] | None:
    """Pixel box (r0, r1, c0, c1), end exclusive, that holds the mesh's projection.

    None when the mesh is entirely behind the camera or outside the image; the whole image when
    part of it is behind the camera (its projection is unbounded).
    """
    v = np.asarray(vertices_cam)
    if not np.all(v[:, 2] > 1e-6):
        if not np.any(v[:, 2] > 1e-6):
            return None
        return (0, camera.height, 0, camera.width)
    uv = camera.project(v)
    c0 = int(np.floor(uv[:, 0].min())) - margin_px
    c1 = int(np.ceil(uv[:, 0].max())) + margin_px + 1
    r0 = int(np.floor(uv[:, 1].min())) - margin_px
    r1 = int(np.ceil(uv[:, 1].max())) + margin_px + 1
    c0, c1 = max(c0, 0), min(c1, camera.width)
    r0, r1 = max(r0, 0), min(r1, camera.height)
    if c0 >= c1 or r0 >= r1:
        return None
    return (r0, r1, c0, c1)


def _blank(vertices_cam, triangles, camera: PinholeCamera):
    """An all-miss :class:`RenderResult` at the camera's resolution, and the box of pixels to
    render (None: nothing of the mesh can be seen)."""
    H, W = camera.height, camera.width
    result = RenderResult(
        np.zeros((H, W), np.float32),
        np.full((H, W), -1, np.int32),
        np.zeros((H, W, 3), np.float32),
        np.zeros((H, W, 3), np.float32),
        np.asarray(triangles),
    )
    roi = projected_roi(vertices_cam, camera, margin_px=3)
    return result, (roi if len(triangles) else None)


def render_mesh(
    vertices_cam: np.ndarray,
    triangles: np.ndarray,
    camera: PinholeCamera,
    pixel_offsets: np.ndarray | None = None,
    cull_backfaces: bool = True,
) -> RenderResult:
    """Ray-cast a mesh.

    Args:
        vertices_cam: (N, 3) vertices in the camera frame, metres.
        triangles: (F, 3) vertex indices.
        camera: pinhole camera.
        pixel_offsets: optional (H, W, 2) sub-pixel offsets (du, dv) added to each pixel's ray,
            pixels; used to model lateral jitter of a depth sensor.
        cull_backfaces: leave out triangles that face away from the camera (counter-clockwise
            triangles seen from outside are front-facing).

    Returns:
        The :class:`RenderResult` at the camera's full resolution.
    """
    result, roi = _blank(vertices_cam, triangles, camera)
    if roi is None:
        return result
    depth, tri_id, bary, normal = result.depth_m, result.tri_id, result.bary, result.normal_cam
    V = np.ascontiguousarray(vertices_cam, dtype=np.float32)
    tri_idx = np.arange(len(triangles))
    if cull_backfaces:
        t = np.asarray(triangles)
        a = V[t[:, 0]]
        n = np.cross(V[t[:, 1]] - a, V[t[:, 2]] - a)
        tri_idx = np.flatnonzero(np.einsum("ij,ij->i", n, a) < 0)  # normal towards the camera
        if len(tri_idx) == 0:
            return result
    tris = np.ascontiguousarray(np.asarray(triangles)[tri_idx], dtype=np.uint32)
    r0, r1, c0, c1 = roi
    u, v = np.meshgrid(np.arange(c0, c1, dtype=np.float32), np.arange(r0, r1, dtype=np.float32))
    if pixel_offsets is not None:
        want = (camera.height, camera.width, 2)
        if pixel_offsets.shape != want:
            raise ValueError(f"pixel_offsets must be {want}, got {pixel_offsets.shape}")
        u = u + pixel_offsets[r0:r1, c0:c1, 0]
        v = v + pixel_offsets[r0:r1, c0:c1, 1]
    rays = np.zeros((r1 - r0, c1 - c0, 6), np.float32)
    rays[..., 3] = (u - camera.cx) / camera.fx
    rays[..., 4] = (v - camera.cy) / camera.fy
    rays[..., 5] = 1.0

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V), o3d.core.Tensor(tris))
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    ids = hit["primitive_ids"].numpy()
    ok = ids != _MISS
    t = hit["t_hit"].numpy()
    uv = hit["primitive_uvs"].numpy()
    depth[r0:r1, c0:c1] = np.where(ok, t, 0.0)
    tri_id[r0:r1, c0:c1] = np.where(ok, tri_idx[np.where(ok, ids, 0).astype(np.int64)], -1)
    b = np.stack([1.0 - uv[..., 0] - uv[..., 1], uv[..., 0], uv[..., 1]], axis=-1)
    bary[r0:r1, c0:c1] = np.where(ok[..., None], b, 0.0)
    normal[r0:r1, c0:c1] = hit["primitive_normals"].numpy()
    return result


@numba.njit(cache=True)
def _raster(V, tris, fx, fy, cx, cy, r0, r1, c0, c1, depth, tri_id, bary):  # pragma: no cover
    """Z-buffer the front-facing triangles ``tris`` (M, 3) of the camera-frame vertices ``V``
    (N, 3) onto the pixel centres of rows r0..r1-1 and columns c0..c1-1; ``depth``, ``tri_id``
    (the row of ``tris``) and ``bary`` (perspective-correct weights) are the ROI's own arrays."""
    n = V.shape[0]
    P = np.empty((n, 2))
    for i in range(n):
        z = V[i, 2]
        if z > 0.0:
            P[i, 0] = fx * V[i, 0] / z + cx
            P[i, 1] = fy * V[i, 1] / z + cy
    for k in range(tris.shape[0]):
        a, b, c = tris[k, 0], tris[k, 1], tris[k, 2]
        za, zb, zc = V[a, 2], V[b, 2], V[c, 2]
        if za <= 0.0 or zb <= 0.0 or zc <= 0.0:
            continue
        # Back faces culled: the normal (b - a) x (c - a) must point towards the camera.
        ux, uy, uz = V[b, 0] - V[a, 0], V[b, 1] - V[a, 1], zb - za
        vx, vy, vz = V[c, 0] - V[a, 0], V[c, 1] - V[a, 1], zc - za
        nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        if nx * V[a, 0] + ny * V[a, 1] + nz * za >= 0.0:
            continue
        xa, ya = P[a, 0], P[a, 1]
        xb, yb = P[b, 0], P[b, 1]
        xc, yc = P[c, 0], P[c, 1]
        area = (xb - xa) * (yc - ya) - (xc - xa) * (yb - ya)
        if abs(area) < 1e-12:
            continue
        x0 = max(int(np.ceil(min(xa, xb, xc))), c0)
        x1 = min(int(np.floor(max(xa, xb, xc))), c1 - 1)
        y0 = max(int(np.ceil(min(ya, yb, yc))), r0)
        y1 = min(int(np.floor(max(ya, yb, yc))), r1 - 1)
        inv = 1.0 / area
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                la = ((xb - x) * (yc - y) - (xc - x) * (yb - y)) * inv
                lb = ((xc - x) * (ya - y) - (xa - x) * (yc - y)) * inv
                lc = 1.0 - la - lb
                if la < 0.0 or lb < 0.0 or lc < 0.0:
                    continue
                wa, wb, wc = la / za, lb / zb, lc / zc
                z = 1.0 / (wa + wb + wc)
                d = depth[y - r0, x - c0]
                if d == 0.0 or z < d:
                    depth[y - r0, x - c0] = z
                    tri_id[y - r0, x - c0] = k
                    bary[y - r0, x - c0, 0] = wa * z
                    bary[y - r0, x - c0, 1] = wb * z
                    bary[y - r0, x - c0, 2] = wc * z


def rasterize_mesh(
    vertices_cam: np.ndarray, triangles: np.ndarray, camera: PinholeCamera
) -> RenderResult:
    """:func:`render_mesh` (back faces culled, no pixel offsets) by z-buffer rasterisation; see
    the module docstring."""
    result, roi = _blank(vertices_cam, triangles, camera)
    if roi is None:
        return result
    depth, tri_id, bary, normal = result.depth_m, result.tri_id, result.bary, result.normal_cam
    V = np.ascontiguousarray(vertices_cam, np.float64)
    t = np.ascontiguousarray(triangles, np.int64)
    r0, r1, c0, c1 = roi
    d = np.zeros((r1 - r0, c1 - c0))
    ids = np.full((r1 - r0, c1 - c0), -1, np.int64)
    b = np.zeros((r1 - r0, c1 - c0, 3), np.float32)
    _raster(V, t, camera.fx, camera.fy, camera.cx, camera.cy, r0, r1, c0, c1, d, ids, b)
    hit = ids >= 0
    k = ids[hit]
    depth[r0:r1, c0:c1][hit] = d[hit]
    tri_id[r0:r1, c0:c1][hit] = k
    bary[r0:r1, c0:c1][hit] = b[hit]
    p0 = V[t[k, 0]]
    n = np.cross(V[t[k, 1]] - p0, V[t[k, 2]] - p0)
    normal[r0:r1, c0:c1][hit] = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    return result
