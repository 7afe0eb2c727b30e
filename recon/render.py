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
"""

from __future__ import annotations

from dataclasses import dataclass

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
    H, W = camera.height, camera.width
    depth = np.zeros((H, W), np.float32)
    tri_id = np.full((H, W), -1, np.int32)
    bary = np.zeros((H, W, 3), np.float32)
    normal = np.zeros((H, W, 3), np.float32)
    result = RenderResult(depth, tri_id, bary, normal, np.asarray(triangles))
    roi = projected_roi(vertices_cam, camera, margin_px=3)
    if roi is None or len(triangles) == 0:
        return result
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
        if pixel_offsets.shape != (H, W, 2):
            raise ValueError(f"pixel_offsets must be {(H, W, 2)}, got {pixel_offsets.shape}")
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
