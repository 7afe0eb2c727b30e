"""Contact sheet of a recording: colour, depth and (when present) ground-truth landmarks.

One row per sampled frame: the colour image with landmarks, the colour-mapped depth, and an
enlarged crop around the face (from the ground-truth landmarks, or the nearest depth blob).
"""

from __future__ import annotations

import cv2
import numpy as np

from pipeline.io import GroundTruth, Recording

_TILE_W = 320
# 68-point connections: jaw, brows, nose, eyes, lips.
_RUNS = [
    (0, 17, False),
    (17, 22, False),
    (22, 27, False),
    (27, 31, False),
    (31, 36, False),
    (36, 42, True),
    (42, 48, True),
    (48, 60, True),
    (60, 68, True),
]


def colorize_depth(depth_m: np.ndarray, near_m: float, far_m: float) -> np.ndarray:
    """(H, W) metres to (H, W, 3) uint8 BGR (turbo colour map), black where there is none."""
    d = np.asarray(depth_m, np.float32)
    t = np.clip((d - near_m) / max(far_m - near_m, 1e-6), 0, 1)
    img = cv2.applyColorMap((255 * (1 - t)).astype(np.uint8), cv2.COLORMAP_TURBO)
    img[~(d > 0)] = 0
    return img


def _draw_landmarks(
    img: np.ndarray, pts: np.ndarray, vis: np.ndarray | None, scale: float, offset=(0.0, 0.0)
) -> None:
    p = (pts - np.asarray(offset)) * scale
    for a, b, closed in _RUNS:
        poly = np.round(p[a:b]).astype(np.int32)
        cv2.polylines(img, [poly], closed, (0, 200, 0), 1, cv2.LINE_AA)
    for k, (u, v) in enumerate(p):
        ok = True if vis is None else bool(vis[k])
        cv2.circle(
            img,
            (round(u), round(v)),
            2 if scale > 2 else 1,
            (0, 255, 0) if ok else (0, 0, 255),
            -1,
            cv2.LINE_AA,
        )


def _face_box(frame_depth: np.ndarray, lm: np.ndarray | None, shape) -> tuple[int, int, int, int]:
    H, W = shape
    if lm is not None:
        c0, r0 = lm.min(axis=0)
        c1, r1 = lm.max(axis=0)
    else:  # the nearest connected blob of depth
        d = np.where(frame_depth > 0, frame_depth, np.inf)
        if not np.isfinite(d).any():
            return 0, H, 0, W
        near = d < d[np.isfinite(d)].min() + 0.25
        rows, cols = np.nonzero(near)
        r0, r1, c0, c1 = rows.min(), rows.max(), cols.min(), cols.max()
    size = max(r1 - r0, c1 - c0) * 1.5 + 8
    cr, cc = (r0 + r1) / 2, (c0 + c1) / 2
    r0, r1 = int(max(cr - size / 2, 0)), int(min(cr + size / 2, H))
    c0, c1 = int(max(cc - size / 2, 0)), int(min(cc + size / 2, W))
    return r0, r1, c0, c1


def contact_sheet(rec: Recording, gt: GroundTruth | None = None, n_frames: int = 6) -> np.ndarray:
    """A BGR image: ``n_frames`` evenly spaced frames of ``rec``, three tiles each."""
    n = len(rec)
    idx = np.unique(np.linspace(0, n - 1, min(n_frames, n)).round().astype(int))
    rows = []
    for i in idx:
        fr = rec[int(i)]
        H, W = fr.depth_m.shape
        s = _TILE_W / W
        th = round(H * s)
        bgr = cv2.cvtColor(fr.color, cv2.COLOR_RGB2BGR)
        lm = gt.landmarks_2d[i] if gt is not None else None
        vis = gt.landmark_visible[i] if gt is not None else None
        color_t = cv2.resize(bgr, (_TILE_W, th), interpolation=cv2.INTER_AREA)
        if lm is not None:
            _draw_landmarks(color_t, lm, vis, s)
        valid = fr.depth_m[fr.depth_m > 0]
        near = float(np.percentile(valid, 1)) if valid.size else 0.5
        far = min(float(np.percentile(valid, 99)), near + 1.0) if valid.size else 4.0
        depth_t = cv2.resize(
            colorize_depth(fr.depth_m, near, far), (_TILE_W, th), interpolation=cv2.INTER_NEAREST
        )
        r0, r1, c0, c1 = _face_box(fr.depth_m, lm, (H, W))
        crop = bgr[r0:r1, c0:c1]
        cs = th / max(crop.shape[0], 1)
        crop_t = cv2.resize(
            crop, (max(round(crop.shape[1] * cs), 1), th), interpolation=cv2.INTER_CUBIC
        )
        if lm is not None:
            _draw_landmarks(crop_t, lm, vis, cs, offset=(c0, r0))
        crop_t = cv2.copyMakeBorder(
            crop_t, 0, 0, 0, max(th - crop_t.shape[1], 0), cv2.BORDER_CONSTANT
        )[:, :th]
        row = np.concatenate([color_t, depth_t, crop_t], axis=1)
        label = f"frame {fr.index}  t={fr.timestamp_s:.2f}s"
        if gt is not None:
            label += f"  z={gt.T[i][2]:.2f} m"
        cv2.putText(
            row, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA
        )
        rows.append(row)
    width = max(r.shape[1] for r in rows)
    rows = [cv2.copyMakeBorder(r, 0, 2, 0, width - r.shape[1], cv2.BORDER_CONSTANT) for r in rows]
    return np.concatenate(rows, axis=0)
