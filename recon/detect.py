"""Face detection to start the tracker and restart it after a loss.

Two sources, best first:

- OpenCV's bundled Haar cascades (frontal, and profile in both directions) on the colour image,
  down to 20 px faces; with depth, a box is kept only when it puts the face at a plausible
  physical width (8-30 cm) and the face stands in front of its surroundings (the far part of a
  ring around the box lies at least 8 cm behind it), which rejects faces seen in the clutter;
- the depth image alone: the nearest large blob is taken as the person, its top as the head,
  and the face box is placed below the crown at a head's physical size.

Convention: boxes in pixels (x0, y0, x1, y1), end exclusive.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from recon.camera import PinholeCamera
from recon.fitting import FaceParams, SubjectRig
from recon.geometry import FRONTAL_R


@dataclass(frozen=True)
class FaceBox:
    """A detected face.

    Attributes:
        box: (x0, y0, x1, y1) pixels.
        depth_m: median depth of the face surface, metres (0 when unknown).
        source: "haar-frontal", "haar-profile" or "depth".
        crown_v: image row of the top of the head for a depth detection (-1: not known).
    """

    box: tuple[int, int, int, int]
    depth_m: float
    source: str
    crown_v: float = -1.0

    @property
    def center(self) -> tuple[float, float]:
        return ((self.box[0] + self.box[2]) / 2.0, (self.box[1] + self.box[3]) / 2.0)

    @property
    def width(self) -> int:
        return self.box[2] - self.box[0]


@lru_cache(maxsize=4)
def _cascade(name: str) -> cv2.CascadeClassifier:
    path = os.path.join(cv2.data.haarcascades, name)
    c = cv2.CascadeClassifier(path)
    if c.empty():
        raise RuntimeError(f"OpenCV cascade {path} could not be loaded")
    return c


def _box_depth(depth_m: np.ndarray, box: tuple[int, int, int, int]) -> float:
    x0, y0, x1, y1 = box
    w, h = x1 - x0, y1 - y0
    core = depth_m[y0 + h // 4 : y1 - h // 4, x0 + w // 4 : x1 - w // 4]
    v = core[core > 0]
    return float(np.median(v)) if v.size > 5 else 0.0


def _stands_out(depth_m: np.ndarray, box: tuple[int, int, int, int], z: float) -> bool:
    """The face is nearer than the far part of a ring around its box."""
    x0, y0, x1, y1 = box
    w, h = x1 - x0, y1 - y0
    H, W = depth_m.shape
    X0, Y0 = max(x0 - w // 2, 0), max(y0 - h // 2, 0)
    X1, Y1 = min(x1 + w // 2, W), min(y1 + h // 2, H)
    ring = depth_m[Y0:Y1, X0:X1].copy()
    ring[y0 - Y0 : y1 - Y0, x0 - X0 : x1 - X0] = 0
    v = ring[ring > 0]
    return v.size > 10 and float(np.percentile(v, 75)) > z + 0.08


def detect_haar(
    gray: np.ndarray, depth_m: np.ndarray | None, cam: PinholeCamera, min_px: int = 20
) -> list[FaceBox]:
    """Haar-cascade faces whose depth gives a plausible width, largest first."""
    out = []
    found = [
        (b, "haar-frontal")
        for b in _cascade("haarcascade_frontalface_default.xml").detectMultiScale(
            gray, 1.1, 4, minSize=(min_px, min_px)
        )
    ]
    if not found:
        prof = _cascade("haarcascade_profileface.xml")
        found += [
            (b, "haar-profile")
            for b in prof.detectMultiScale(gray, 1.1, 4, minSize=(min_px, min_px))
        ]
        flipped = prof.detectMultiScale(gray[:, ::-1].copy(), 1.1, 4, minSize=(min_px, min_px))
        found += [((gray.shape[1] - x - w, y, w, h), "haar-profile") for x, y, w, h in flipped]
    for (x, y, w, h), src in found:
        box = (int(x), int(y), int(x + w), int(y + h))
        z = _box_depth(depth_m, box) if depth_m is not None else 0.0
        if z > 0:
            width_m = w * z / cam.fx
            if not 0.08 <= width_m <= 0.30 or not _stands_out(depth_m, box, z):
                continue
        out.append(FaceBox(box, z, src))
    return sorted(out, key=lambda b: -b.width)


def detect_depth(
    depth_m: np.ndarray, cam: PinholeCamera, max_range_m: float = 4.0
) -> FaceBox | None:
    """The head of the nearest person-sized blob in the depth image, or None."""
    valid = (depth_m > 0.3) & (depth_m < max_range_m)
    if valid.sum() < 50:
        return None
    # From near to far: the first depth slab whose largest blob is at least head-sized.
    for pct in (0.1, 0.5, 1.0, 2.0, 5.0, 10.0):
        z_near = float(np.percentile(depth_m[valid], pct))
        mask = (valid & (depth_m < z_near + 0.35)).astype(np.uint8)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if n < 2:
            continue
        k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        rows, cols = np.nonzero(lab == k)
        z = float(np.median(depth_m[rows, cols]))
        head_px = 0.16 * cam.fx / z
        if stats[k, cv2.CC_STAT_AREA] >= 0.3 * head_px**2:
            break
    else:
        return None
    top = rows.min()
    band = rows < top + 0.5 * head_px
    if top == 0 or np.ptp(cols[band]) > 2.0 * head_px:
        return None  # no crown in view, or a blob far wider than a head (a wall, a table)
    cx = float(np.median(cols[band]))
    cy = top + 0.55 * head_px
    half = 0.5 * 0.15 * cam.fx / z
    box = (int(cx - half), int(cy - half), int(cx + half), int(cy + half))
    zf = _box_depth(depth_m, box) or z
    if not _stands_out(depth_m, box, zf):
        return None
    return FaceBox(box, zf, "depth", float(top))


def detect_face(gray: np.ndarray, depth_m: np.ndarray | None, cam: PinholeCamera) -> FaceBox | None:
    """The best face of a frame: a Haar box with plausible depth, else the depth head."""
    faces = detect_haar(gray, depth_m, cam)
    if faces:
        return faces[0]
    return detect_depth(depth_m, cam) if depth_m is not None else None


def params_from_box(
    rig: SubjectRig, box: FaceBox, cam: PinholeCamera, face_width_m: float = 0.15
) -> FaceParams:
    """A frontal start for the regressor: the landmark centroid at the box centre and depth.

    A depth detection knows where the crown is, not where the face is: its landmark centroid is
    put below the crown by the subject's own crown-to-centroid height (frontal, from the model),
    not at the box centre (a fixed fraction of a head, which at 2.5 m put one benchmark start
    5 cm too high, out of reach of the cascade).
    """
    e = np.zeros(rig.model.n_exp, np.float32)
    c_model = rig.lm.B0[rig.rows[rig.model.landmark_idx]].mean(axis=0).astype(np.float64)
    z_surface = box.depth_m if box.depth_m > 0 else cam.fx * face_width_m / max(box.width, 1)
    u, v = box.center
    if box.source == "depth" and box.crown_v >= 0 and z_surface > 0:
        head = rig.B.B0[rig.model.sets.head].astype(np.float64)
        y_cam = head @ FRONTAL_R[1]  # camera y (down) of the frontal head's vertices
        drop_m = float(FRONTAL_R[1] @ c_model - y_cam.min())
        v = box.crown_v + cam.fy * drop_m / z_surface
    target = cam.backproject(np.array([[u, v]]), np.array([z_surface]))[0]
    T = target - FRONTAL_R @ c_model
    return FaceParams(FRONTAL_R.copy(), T, e, np.zeros((68, 2)))
