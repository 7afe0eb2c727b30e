"""Eye closure read from the image: what a blink looks like, not where the eyelid landmarks are.

At Kinect distances the eyelids' landmarks move by 1-3 px in a blink and no landmark source we
have follows them (the face mesh's eye aperture correlates -0.26..+0.07 with the true blink on the
benchmark's performance renders at 2 m). What does change is the eye's look: open, its opening
shows the eyeball (sclera, iris, lashes) against the skin around it; closed, the eyelid's skin
covers it. So:

- :func:`eye_contrast`: for one eye, where its opening lies when open (the model's eye landmarks
  with the blink weights at 0), the mean absolute difference of the grey level inside the
  opening from the skin just above and below the eye, over the skin's level: ~0 closed;
- :func:`eye_texture`: the spread (standard deviation) of the grey level inside that opening
  over the skin's level: the iris and pupil against the sclera when open, one skin when
  closed, ~0 closed too;
- :func:`blink_weights`: per eye, each of the two cues against the track's own open-eye level
  of it (the median over its last frames: blinks are a small share of the time), mapped to a
  blink weight in [0, 1] (:func:`blink_weight`), and the two weights averaged; no reading (None)
  until the track has enough frames. Two cues, not one: replayed over the readings of the
  validation performances' tracks (9 a distance at 1.5 / 2.0 / 2.5 m, seeds 250-258, eyes
  smoothed as the bench does), the contrast alone correlates 0.73-0.82 with the true blink, the
  texture alone 0.71-0.85, their mean 0.76-0.87 (``tracker.blink_floor`` 0.4 for each).

The tracker keeps the readings (:func:`eye_readings`) of the track's last
``tracker.blink_window`` frames in its state and sets the refined ``eyeBlink_L/R`` to the
weights (``tracker.read_blinks``).
"""

from __future__ import annotations

import cv2
import numpy as np

RIGHT_EYE = np.arange(36, 42)
"""iBUG landmarks of the subject's right eye (image left): corners 36 (outer) and 39."""
LEFT_EYE = np.arange(42, 48)
"""The subject's left eye: corners 42 (inner) and 45 (outer)."""


def _sample(gray: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinear grey levels at (N, 2) pixel points (x, y); nan outside the image.

    Only the box round the points is converted and sampled (shifting the points by whole
    pixels leaves OpenCV's interpolation weights as they were: the same values as on the whole
    image, for a fraction of its conversion)."""
    pts = np.asarray(pts, np.float32).reshape(-1, 2)
    h, w = gray.shape
    x, y = pts[:, 0], pts[:, 1]
    inside = (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
    v = np.full(len(pts), np.nan, np.float32)
    if not inside.any():
        return v
    x0, y0 = int(np.floor(x[inside].min())), int(np.floor(y[inside].min()))
    x1 = min(int(np.floor(x[inside].max())) + 2, w)
    y1 = min(int(np.floor(y[inside].max())) + 2, h)
    patch = gray[y0:y1, x0:x1].astype(np.float32)
    mx = (x[inside] - np.float32(x0)).reshape(-1, 1)
    my = (y[inside] - np.float32(y0)).reshape(-1, 1)
    v[inside] = cv2.remap(patch, mx, my, cv2.INTER_LINEAR).reshape(-1)
    return v


def _opening(gray: np.ndarray, eye: np.ndarray):
    """Grey levels sampled inside the eye's opening (21 points over its middle, away from the
    corners and the lid lines) and the skin's level (the median of rows above the upper lid and
    below the lower one); None when the eye is too small (under 3 px wide) or outside the
    image. ``eye``: (6, 2) iBUG order (corner, two upper-lid points, corner, two lower-lid
    points), pixels."""
    eye = np.asarray(eye, np.float64)
    a, b = eye[0], eye[3]
    width = float(np.linalg.norm(b - a))
    if not np.isfinite(width) or width < 3.0:
        return None
    u = (b - a) / width
    n = np.array([-u[1], u[0]])  # towards the lower lid (y down in the image)
    centre = 0.5 * (a + b)
    upper = 0.5 * (eye[1] + eye[2])
    lower = 0.5 * (eye[4] + eye[5])
    h_up = max(float(np.dot(centre - upper, n)), 0.08 * width)
    h_lo = max(float(np.dot(lower - centre, n)), 0.08 * width)
    s = np.linspace(-0.3, 0.3, 7) * width
    t = np.linspace(-0.5, 0.5, 3)
    inside = [centre + si * u + (ti * (h_lo if ti > 0 else h_up)) * n for si in s for ti in t]
    sk = np.linspace(-0.35, 0.35, 7) * width
    skin = [centre + si * u - (h_up + 0.3 * width) * n for si in sk]
    skin += [centre + si * u + (h_lo + 0.3 * width) * n for si in sk]
    vi, vs = _sample(gray, np.array(inside)), _sample(gray, np.array(skin))
    if np.isnan(vi).any() or np.isnan(vs).all():
        return None
    level = float(np.nanmedian(vs))
    if level <= 1.0:
        return None
    return vi, level


def eye_contrast(gray: np.ndarray, eye: np.ndarray) -> float:
    """How much the eye's opening differs from the skin around it (see module docstring).

    Args:
        gray: (H, W) grey image.
        eye: (6, 2) the eye's iBUG landmarks when open, in iBUG order (corner, two upper-lid
            points, corner, two lower-lid points), pixels.

    Returns:
        mean |I_inside - skin| / skin, or nan when the eye is too small (under 3 px wide) or
        outside the image.
    """
    return _cues(_opening(gray, eye))[0]


def eye_texture(gray: np.ndarray, eye: np.ndarray) -> float:
    """How uneven the eye's opening is: std(I_inside) / skin (arguments as
    :func:`eye_contrast`); nan where it is."""
    return _cues(_opening(gray, eye))[1]


def _cues(opening) -> tuple[float, float]:
    """(contrast, texture) of an :func:`_opening`'s samples; nan for None."""
    if opening is None:
        return float("nan"), float("nan")
    inside, level = opening
    return float(np.mean(np.abs(inside - level)) / level), float(np.std(inside) / level)


def blink_weight(c: float, history, min_frames: int, floor: float, ceiling: float):
    """One eye's blink weight from its contrast ``c`` and the track's earlier contrasts of it
    (``history``): ``clip((1 - c / c_open - floor) / (1 - floor - ceiling), 0, 1)`` with
    ``c_open`` their median (blinks are a small share of the time); None (no reading) with
    fewer than ``min_frames`` earlier values or no contrast. ``floor`` keeps the
    frame-to-frame wobble of an open eye at 0, ``ceiling`` lets a closed eye (which keeps some
    contrast: lashes, the lid's crease) reach 1."""
    h = [x for x in history if np.isfinite(x)]
    if not np.isfinite(c) or len(h) < min_frames:
        return None
    c_open = float(np.median(h))
    if c_open <= 1e-6:
        return None
    x = 1.0 - c / c_open
    return float(np.clip((x - floor) / (1.0 - floor - ceiling), 0.0, 1.0))


def eye_readings(gray: np.ndarray, l68: np.ndarray) -> tuple[float, float, float, float]:
    """A frame's eye readings from its 68 landmarks (the eyes where they lie when open): the
    right eye's and the left eye's :func:`eye_contrast`, then their :func:`eye_texture`."""
    (cr, tr), (cl, tl) = (_cues(_opening(gray, l68[idx])) for idx in (RIGHT_EYE, LEFT_EYE))
    return cr, cl, tr, tl


def blink_weights(now, history, min_frames: int, floor: float, ceiling: float):
    """(right, left) blink weights of a frame from its :func:`eye_readings` ``now`` and the
    track's earlier ones (``history``, oldest first): per eye the mean of its contrast's and
    its texture's :func:`blink_weight`; None for an eye either cue cannot read yet."""
    out = []
    for eye in (0, 1):
        w = [
            blink_weight(now[k], [h[k] for h in history], min_frames, floor, ceiling)
            for k in (eye, eye + 2)
        ]
        out.append(None if any(x is None for x in w) else 0.5 * (w[0] + w[1]))
    return out[0], out[1]
