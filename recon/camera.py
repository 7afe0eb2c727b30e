"""Pinhole camera: intrinsics, projection Pi_p, back-projection, depth image to points.

Convention: OpenCV camera frame (x right, y down, z forward), metres; pixel centres at integer
coordinates, so pixel (u, v) = (column, row) covers [u - 0.5, u + 0.5). Depth is z-depth (distance
along the optical axis), 0 or non-finite where there is none. The JSON form is Open3D's
``PinholeCameraIntrinsic`` file: ``{"width", "height", "intrinsic_matrix"}`` with the 3x3 matrix
stored column-major.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole intrinsics.

    Attributes:
        fx, fy: focal lengths, pixels.
        cx, cy: principal point, pixels (pixel-centre convention above).
        width, height: image size, pixels.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(np.isfinite(v) for v in vals) or self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive and finite, got {vals}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")

    @classmethod
    def from_fov(cls, width: int, height: int, focal_px: float) -> PinholeCamera:
        """Square pixels, principal point at the image centre."""
        return cls(focal_px, focal_px, (width - 1) / 2.0, (height - 1) / 2.0, width, height)

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of images from this camera."""
        return (self.height, self.width)

    def project(self, pts_cam: np.ndarray) -> np.ndarray:
        """Pi_p: (N, 3) camera-frame points to (N, 2) pixels (u, v); z must be positive."""
        p = np.asarray(pts_cam, dtype=np.float64)
        z = p[:, 2]
        return np.stack([self.fx * p[:, 0] / z + self.cx, self.fy * p[:, 1] / z + self.cy], axis=1)

    def backproject(self, uv: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) with z-depths (N,) to (N, 3) camera-frame points."""
        uv = np.asarray(uv, dtype=np.float64)
        z = np.asarray(depth_m, dtype=np.float64)
        x = (uv[:, 0] - self.cx) / self.fx * z
        y = (uv[:, 1] - self.cy) / self.fy * z
        return np.stack([x, y, z], axis=1)

    def pixel_rays(self) -> np.ndarray:
        """(H, W, 3) float32 ray directions with z = 1, so a ray parameter is a z-depth."""
        u, v = np.meshgrid(np.arange(self.width), np.arange(self.height))
        return np.stack(
            [(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u, dtype=np.float64)],
            axis=-1,
        ).astype(np.float32)

    def depth_to_points(
        self, depth_m: np.ndarray, mask: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Back-project a depth image.

        Args:
            depth_m: (H, W) z-depth, metres; 0 or non-finite means no depth.
            mask: optional (H, W) bool, pixels to keep.

        Returns:
            pts_cam (N, 3) float32 camera-frame points and pix (N, 2) int64 (row, col) of each.
        """
        d = np.asarray(depth_m)
        if d.shape != self.shape:
            raise ValueError(
                f"depth image is {d.shape[::-1]} (WxH) but the camera is {self.width}x{self.height}"
            )
        valid = np.isfinite(d) & (d > 0)
        if mask is not None:
            valid &= mask
        rows, cols = np.nonzero(valid)
        z = d[rows, cols].astype(np.float64)
        pts = np.stack(
            [(cols - self.cx) / self.fx * z, (rows - self.cy) / self.fy * z, z], axis=1
        ).astype(np.float32)
        return pts, np.stack([rows, cols], axis=1)

    def scaled(self, s: float) -> PinholeCamera:
        """The same camera for an image resized by ``s`` (pixel-centre convention kept)."""
        return PinholeCamera(
            self.fx * s,
            self.fy * s,
            (self.cx + 0.5) * s - 0.5,
            (self.cy + 0.5) * s - 0.5,
            round(self.width * s),
            round(self.height * s),
        )

    def to_json_dict(self) -> dict:
        """Open3D ``PinholeCameraIntrinsic`` JSON content (column-major matrix)."""
        return {
            "width": int(self.width),
            "height": int(self.height),
            "intrinsic_matrix": [float(x) for x in self.K.T.reshape(-1)],
        }

    @classmethod
    def from_json_dict(cls, d: dict) -> PinholeCamera:
        """Parse Open3D ``PinholeCameraIntrinsic`` JSON content.

        Raises:
            ValueError: a key is missing or the matrix is not a pinhole matrix.
        """
        missing = [k for k in ("width", "height", "intrinsic_matrix") if k not in d]
        if missing:
            raise ValueError(
                f"intrinsics lack {missing}; expected Open3D PinholeCameraIntrinsic "
                "JSON with width, height and a column-major intrinsic_matrix"
            )
        m = np.asarray(d["intrinsic_matrix"], dtype=np.float64)
        if m.size != 9:
            raise ValueError(f"intrinsic_matrix must have 9 numbers, got {m.size}")
        K = m.reshape(3, 3).T  # column-major on disk
        off = [K[0, 1], K[1, 0], K[2, 0], K[2, 1], K[2, 2] - 1.0]
        if max(abs(x) for x in off) > 1e-9:
            raise ValueError(
                f"intrinsic_matrix is not a pinhole matrix (column-major): {K.tolist()}"
            )
        cam = cls(
            float(K[0, 0]),
            float(K[1, 1]),
            float(K[0, 2]),
            float(K[1, 2]),
            int(d["width"]),
            int(d["height"]),
        )
        # A sensor's principal point lies near the image centre; one outside the image is a
        # matrix written row-major, in another unit, or for another resolution.
        if not (
            -0.1 * cam.width <= cam.cx <= 1.1 * cam.width
            and -0.1 * cam.height <= cam.cy <= 1.1 * cam.height
        ):
            raise ValueError(
                f"the principal point ({cam.cx:g}, {cam.cy:g}) lies outside the "
                f"{cam.width}x{cam.height} image: check that intrinsic_matrix is column-major "
                "[fx, 0, 0, 0, fy, 0, cx, cy, 1] and that width and height are the colour "
                "image's"
            )
        return cam

    def to_open3d(self):
        """``open3d.camera.PinholeCameraIntrinsic`` of this camera."""
        import open3d as o3d

        return o3d.camera.PinholeCameraIntrinsic(
            self.width, self.height, self.fx, self.fy, self.cx, self.cy
        )
