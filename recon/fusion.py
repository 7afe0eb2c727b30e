"""TSDF fusion of a face's depth maps in the head frame (Open3D ``t.geometry.VoxelBlockGrid``).

The camera is static and the head moves, which is the same as a camera moving around a static
head: the world of the volume is the head (model) frame, and each frame's camera pose in it is
the inverse of the tracked head pose. Open3D's ``extrinsic`` is the world-to-camera transform,
so it is the head pose itself, ``[R | T]`` (``S = R V + T``).

Faces deform, so by default the depth is *neutralised* before it is fused: each pixel of the
depth is located on the tracked mesh through the prior's render (triangle id and barycentrics),
the tracked expression displacement there, ``R sum_j e_j (B_j - B_0)``, is taken off the
back-projected point, and the moved points are splatted back into a depth image of the same
camera (nearest pixel, nearest point wins; single-pixel gaps the move opens are filled from
their neighbours). A point the tracked expression moves by more than ``neutralise_max_mm`` is
left out of that frame: the move is only as good as the tracked weights, a wrong weight moves
such a point far, and the same surface is fused from the frames where it is nearer rest. With
``neutralise`` off, the depth is fused as measured (rigid fusion).

Only pixels on the rendered head (dilated by ``head_margin_px``; by default only inside the
face area's image box, ``region``) whose depth lies within ``max_gap_m`` of it are fused: the
background, static in the camera, would smear across the head frame. The mesh is extracted
once, at the end (repeated extraction leaks memory in Open3D 0.20).

Colour: by default the volume holds geometry only and the mesh is coloured at the end from up to
``color_frames`` frames spread over the recording (each vertex projected into them, kept where
the frame's depth agrees and the surface faces the camera, view-weighted mean). Fusing colour
in the TSDF (``color_frames`` 0) made each integration ~1.2 ms (25-35 %) slower on the
benchmark and gave the same geometry.

Convention: depth in metres, colour camera (depth registered to colour), OpenCV camera frame;
the volume and its mesh are in the head (model) frame, metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numba
import numpy as np
import open3d as o3d

from recon import face_model as fm
from recon.camera import PinholeCamera
from recon.config import FusionConfig
from recon.depth_filter import FacePrior


def canonical_order(
    V: np.ndarray, F: np.ndarray, C: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The same mesh with its vertices sorted by position (x, then y, then z) and its triangles
    by their (renumbered) vertices, each triangle's first vertex its smallest. Open3D's voxel
    block hash map hands the blocks out in an order that changes from run to run; in this order
    the mesh, and everything made from it, is the same bytes every time."""
    if len(V) == 0:
        return V, F, C
    order = np.lexsort((V[:, 2], V[:, 1], V[:, 0]))
    rank = np.empty(len(V), np.int64)
    rank[order] = np.arange(len(V))
    F = rank[F]
    shift = np.argmin(F, axis=1)  # rotate (keeps the winding) so the smallest index leads
    rows = np.arange(len(F))[:, None]
    F = F[rows, (shift[:, None] + np.arange(3)) % 3]
    F = F[np.lexsort((F[:, 2], F[:, 1], F[:, 0]))].astype(np.int32)
    return V[order], F, None if C is None else C[order]


@dataclass(frozen=True)
class FusedMesh:
    """A triangle mesh in the head frame.

    Attributes:
        vertices: (N, 3) float64, metres, head (model) frame.
        triangles: (F, 3) int32.
        colors: (N, 3) float64 RGB in [0, 1], or None.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    colors: np.ndarray | None = None


REGIONS = ("face", "head")
"""The choices of ``fusion.region``."""


def depth_box(depth_m: np.ndarray) -> tuple[int, int, int, int] | None:
    """(r0, r1, c0, c1), end exclusive, of the pixels with depth (> 0); None when there are
    none. One OpenCV pass (~0.1 ms at 640 x 480)."""
    c0, r0, w, h = cv2.boundingRect((np.asarray(depth_m) > 0).view(np.uint8))
    return None if w == 0 else (r0, r0 + h, c0, c0 + w)


def head_mask(prior: FacePrior, depth_m: np.ndarray, cfg: FusionConfig) -> np.ndarray:
    """(H, W) bool: pixels to fuse (on the dilated rendered head, depth near it)."""
    out = np.zeros(depth_m.shape, bool)
    hit = prior.render.mask
    rows = np.flatnonzero(hit.any(axis=1))
    cols = np.flatnonzero(hit.any(axis=0))
    if len(rows) == 0:
        return out
    g = cfg.head_margin_px
    H, W = depth_m.shape
    r0, r1 = max(rows[0] - g, 0), min(rows[-1] + g + 1, H)
    c0, c1 = max(cols[0] - g, 0), min(cols[-1] + g + 1, W)
    if cfg.region == "face":
        if prior.roi is None:
            return out
        f0, f1, g0, g1 = prior.roi
        r0, r1 = max(r0, f0 - g), min(r1, f1 + g)
        c0, c1 = max(c0, g0 - g), min(c1, g1 + g)
        if r1 <= r0 or c1 <= c0:
            return out
    elif cfg.region not in REGIONS:
        raise ValueError(f"fusion.region must be one of {REGIONS}, got {cfg.region!r}")
    V = prior.depth_m[r0:r1, c0:c1]
    m = hit[r0:r1, c0:c1]
    if g > 0:
        k = np.ones((2 * g + 1, 2 * g + 1), np.uint8)
        m = cv2.dilate(m.astype(np.uint8), k) > 0
        # Dilated pixels have no rendered depth: compare them to the nearest rendered depth.
        V = np.where(V > 0, V, cv2.dilate(V, k))
    d = depth_m[r0:r1, c0:c1]
    out[r0:r1, c0:c1] = m & (d > 0) & (np.abs(d - V) <= cfg.max_gap_m)
    return out


def expression_offset_cam(
    prior: FacePrior,
    blendshapes: fm.Blendshapes,
    R: np.ndarray,
    e: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
) -> np.ndarray:
    """(n, 3) camera-frame expression displacement ``R sum_j e_j dB_j`` of the rendered mesh at
    pixels (rows, cols), interpolated with the render's barycentrics; 0 off the mesh."""
    out = np.zeros((len(rows), 3), np.float32)
    tri_id = prior.render.tri_id[rows, cols]
    on = tri_id >= 0
    if not on.any():
        return out
    tri = prior.render.triangles[tri_id[on]]  # (m, 3)
    verts, inv = np.unique(tri, return_inverse=True)
    disp = blendshapes.dB_rows[verts] @ np.asarray(e, np.float32)  # (k, 3), only these
    bary = prior.render.bary[rows[on], cols[on]]  # (m, 3)
    d = np.einsum("mk,mkc->mc", bary, disp[inv.reshape(tri.shape)])
    out[on] = d @ np.asarray(R, np.float32).T
    return out


def neutralise_depth(
    depth_m: np.ndarray,
    mask: np.ndarray,
    prior: FacePrior,
    blendshapes: fm.Blendshapes,
    R: np.ndarray,
    e: np.ndarray,
    cam: PinholeCamera,
    max_offset_m: float = np.inf,
) -> np.ndarray:
    """Move the masked depth points by minus the tracked expression displacement and splat
    them back into a depth map of the same camera; points displaced by more than
    ``max_offset_m`` are left out (0 in the result unless another point lands there)."""
    rows, cols = np.nonzero(mask)
    z = depth_m[rows, cols].astype(np.float64)
    pts = np.stack([(cols - cam.cx) / cam.fx * z, (rows - cam.cy) / cam.fy * z, z], 1)
    off = expression_offset_cam(prior, blendshapes, R, e, rows, cols)
    if np.isfinite(max_offset_m):
        keep = np.einsum("ij,ij->i", off, off) <= np.float32(max_offset_m) ** 2
        pts, off = pts[keep], off[keep]
    pts -= off
    return _splat(pts, cam.fx, cam.fy, cam.cx, cam.cy, cam.height, cam.width)


@numba.njit(cache=True)
def _splat(pts, fx, fy, cx, cy, H, W):  # pragma: no cover
    out = np.zeros((H, W), np.float32)
    hit = np.zeros((H, W), np.bool_)
    r_lo, r_hi, c_lo, c_hi = H, -1, W, -1
    for k in range(len(pts)):
        z = pts[k, 2]
        if z <= 0:
            continue
        c = int(np.rint(fx * pts[k, 0] / z + cx))
        r = int(np.rint(fy * pts[k, 1] / z + cy))
        if 0 <= r < H and 0 <= c < W and (out[r, c] == 0 or z < out[r, c]):
            out[r, c] = z
            hit[r, c] = True
            r_lo, r_hi = min(r_lo, r), max(r_hi, r)
            c_lo, c_hi = min(c_lo, c), max(c_hi, c)
    # Fill single-pixel gaps: an empty pixel with at least 5 of 8 filled neighbours takes their
    # mean (the points moved apart there; wider gaps are left empty).
    filled = out.copy()
    for r in range(max(r_lo, 1), min(r_hi + 1, H - 1)):
        for c in range(max(c_lo, 1), min(c_hi + 1, W - 1)):
            if hit[r, c]:
                continue
            s, n = 0.0, 0
            for a in range(-1, 2):
                for b in range(-1, 2):
                    if hit[r + a, c + b]:
                        s += out[r + a, c + b]
                        n += 1
            if n >= 5:
                filled[r, c] = s / n
    return filled


class FaceFusion:
    """A TSDF volume in the head frame that frames are integrated into one by one.

    The volume is mutable state by nature (Open3D's hash map); :meth:`integrate` adds a frame,
    :meth:`extract` makes the mesh once at the end.
    """

    def __init__(self, cam: PinholeCamera, cfg: FusionConfig):
        self.cam, self.cfg = cam, cfg
        names, dtypes, chans = ["tsdf", "weight"], [o3d.core.float32] * 2, [[1], [1]]
        self._fuse_color = cfg.use_color and cfg.color_frames <= 0
        self._keyframes: list[tuple] = []  # (frame number, depth crop, corner, colour crop, R, T)
        self._key_step = 1  # keep every _key_step-th frame for colouring
        if self._fuse_color:
            names.append("color")
            dtypes.append(o3d.core.float32)
            chans.append([3])
        self.vbg = o3d.t.geometry.VoxelBlockGrid(
            attr_names=names,
            attr_dtypes=dtypes,
            attr_channels=chans,
            voxel_size=cfg.voxel_size_m,
            block_resolution=cfg.block_resolution,
            block_count=cfg.block_count,
        )
        self.frames = 0

    def integrate(
        self, depth_m: np.ndarray, color: np.ndarray | None, R: np.ndarray, T: np.ndarray
    ) -> None:
        """Fuse one frame's depth (metres, 0 = skip; already masked and neutralised as wanted)
        seen with the head at pose (R, T)."""
        if depth_m.shape != (self.cam.height, self.cam.width):
            raise ValueError(
                f"depth {depth_m.shape} does not match the camera "
                f"{(self.cam.height, self.cam.width)}"
            )
        # Integrate only the box that holds depth: the same rays, with the principal point
        # moved into the crop (Open3D walks every pixel of the image it is given).
        box = depth_box(depth_m)
        if box is None:
            return
        r0, r1, c0, c1 = box
        ext = np.eye(4)
        ext[:3, :3], ext[:3, 3] = R, np.asarray(T).reshape(3)
        ext_t = o3d.core.Tensor(ext, o3d.core.float64)
        K = self.cam.K.astype(np.float64).copy()
        K[0, 2] -= c0
        K[1, 2] -= r0
        K_t = o3d.core.Tensor(K, o3d.core.float64)
        depth = o3d.t.geometry.Image(np.ascontiguousarray(depth_m[r0:r1, c0:c1], np.float32))
        cfg = self.cfg
        blocks = self.vbg.compute_unique_block_coordinates(
            depth, K_t, ext_t, 1.0, cfg.depth_max_m, cfg.trunc_voxels
        )
        if cfg.use_color and not self._fuse_color and color is not None:
            self._keep_keyframe(depth_m[r0:r1, c0:c1], (r0, c0), color[r0:r1, c0:c1], R, T)
        if self._fuse_color and color is not None:
            col = np.ascontiguousarray(color[r0:r1, c0:c1], np.float32) / 255.0
            self.vbg.integrate(
                blocks,
                depth,
                o3d.t.geometry.Image(col),
                K_t,
                K_t,
                ext_t,
                1.0,
                cfg.depth_max_m,
                cfg.trunc_voxels,
            )
        else:
            self.vbg.integrate(blocks, depth, K_t, ext_t, 1.0, cfg.depth_max_m, cfg.trunc_voxels)
        self.frames += 1

    def _keep_keyframe(self, depth, corner, color, R, T) -> None:
        """Keep every k-th frame for colouring, k doubling whenever ``color_frames`` are held
        (so the kept frames stay spread over however long the recording is)."""
        n = self.frames  # this frame's number (counted after integration)
        if n % self._key_step:
            return
        self._keyframes.append(
            (n, depth.copy(), corner, color.copy(), np.asarray(R, np.float64), np.asarray(T))
        )
        if len(self._keyframes) >= 2 * self.cfg.color_frames:
            self._key_step *= 2
            self._keyframes = [k for k in self._keyframes if k[0] % self._key_step == 0]

    def _vertex_colors(self, V: np.ndarray, F: np.ndarray) -> np.ndarray | None:
        """(N, 3) in [0, 1]: each vertex's mean colour over the kept frames that see it (its
        depth within ``max_gap_m`` / 4 of the frame's, facing the camera), weighted by the
        cosine of the view angle; vertices no frame sees get the mean colour."""
        from recon.geometry import vertex_normals

        if not self._keyframes or len(V) == 0:
            return None
        frames = self._keyframes
        if len(frames) > self.cfg.color_frames:  # spread the cut over the recording
            pick = np.linspace(0, len(frames) - 1, self.cfg.color_frames).round().astype(int)
            frames = [frames[i] for i in pick]
        N = vertex_normals(V, F)
        acc, wsum = np.zeros((len(V), 3)), np.zeros(len(V))
        cam, tol = self.cam, self.cfg.max_gap_m / 4
        for _, depth, (r0, c0), color, R, T in frames:
            S = V @ R.T + T
            cos = -np.einsum("ij,ij->i", N @ R.T, S) / np.linalg.norm(S, axis=1)
            uv = np.rint(cam.project(S)).astype(np.int64)
            u, v = uv[:, 0] - c0, uv[:, 1] - r0
            ok = (cos > 0.2) & (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
            idx = np.flatnonzero(ok)
            z = depth[v[idx], u[idx]]
            idx = idx[(z > 0) & (np.abs(z - S[idx, 2]) < tol)]
            w = cos[idx]
            acc[idx] += w[:, None] * color[v[idx], u[idx]].astype(np.float64) / 255.0
            wsum[idx] += w
        seen = wsum > 0
        out = np.empty((len(V), 3))
        out[seen] = acc[seen] / wsum[seen, None]
        out[~seen] = out[seen].mean(axis=0) if seen.any() else 0.5
        return out

    def extract(self) -> FusedMesh:
        """The zero level set as a mesh (head frame); call once, after the last frame."""
        empty = FusedMesh(np.zeros((0, 3)), np.zeros((0, 3), np.int32), None)
        if self.frames < self.cfg.min_weight:
            return empty  # no surface can reach the weight the mesh asks for
        try:
            mesh = self.vbg.extract_triangle_mesh(weight_threshold=self.cfg.min_weight)
        except RuntimeError:  # Open3D raises on a volume whose blocks hold no surface
            return empty
        V = mesh.vertex.positions.numpy().astype(np.float64)
        F = mesh.triangle.indices.numpy().astype(np.int32)
        C = None
        if "colors" in mesh.vertex:
            C = np.clip(mesh.vertex.colors.numpy().astype(np.float64), 0.0, 1.0)
        V, F, C = canonical_order(V, F, C)
        if C is None and self.cfg.use_color:
            C = self._vertex_colors(V, F)
        return FusedMesh(V, F, C)
