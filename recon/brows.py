"""The brows' height read from the image: where the dark band of each brow lies, not where the
face mesh puts its brow points.

The face mesh follows a rendered brow raise at a fraction of its size and a frown hardly at all,
and its brow points sit a little above or below the brows by an amount that differs from face to
face (on the benchmark's validation performances the brows read 0.01-0.10 at rest, recording by
recording). The brow itself is plain to see: a band darker than the skin above the eye, which
moves with the brow. So, per brow:

- :func:`brow_readings`: along the face's up axis (perpendicular to the line of the outer eye
  corners), through the fitted face's five brow landmarks where they lie at rest (the brow
  weights at 0), the mean grey profile over ``+-span`` eye distances; the centre of its band
  (:func:`brow_height`: the samples deepest below the skin on both sides of them) is the
  brow's height, against the rest landmarks, in eye distances (+: up). With it, from the same
  fit, how far one unit of the raise (``browInnerUp`` and ``browOuterUp`` together) moves
  those landmarks;
- :func:`brow_weights`: a frame's height against the track's own at rest (the lower quartile
  of the heights of the frames around it: brows are at rest much of the time, and it takes the
  face's own offset of the band from the landmarks out), over the unit raise's move, is the
  raise; raises under ``floor`` (in weight units) read as 0;
- :func:`recon.smoothing.reread_brows` keeps such a raise only where the refinement sees a
  raise too (``recon.config.TrackerConfig.brow_fit_gate``): the image errs where the band is
  not the brow, or where the height reads low for much of the window (on Surrey Face Model
  subjects holding ``disgust``, 0.12-0.2 eye distances under the fitted rest landmarks, which
  the fit of an expression outside its model's space shifts): the rest is then a low one, and
  a brow at rest reads raised. The fit errs where the face mesh's brow points sit off the brow.

The frown the same way, downwards (:func:`frown_weights`): a frame's height under the track's
own median (``recon.config.TrackerConfig.frown_rest_quantile``) over the unit frown's move (a
unit ``browDown`` moves the brow landmarks down by about a quarter of a unit raise's move, 0.03
against 0.10-0.12 eye distances, so the height's wobble weighs four times as much), kept only
where the refinement sees a frown too (``browDown_X`` of at least ``brow_fit_gate``): read
without that gate it rose at rest (false activity 0.12-0.15 on the validation performances).

Tracked (the validation performances, 9 recordings a distance, seeds 250-258), ``browInnerUp_L``
correlation with the truth 0.81 / 0.84 -> 0.96 / 0.94 at 1.5 / 2.0 m, its false activity 0.048 /
0.028 -> 0.013 / 0.015; the moved-weight MAE of all performance weights 0.0796 / 0.0873 ->
0.0659 / 0.0735 (``recon.config.TrackerConfig.read_brows`` and ``brow_fit_gate``), and 0.0636 /
0.0707 with the frown read too (``read_frowns``), which then reads at about its size but
noisily beyond 1.75 m (a unit frown moves the mean face's brow 0.9 px at 1.5 m, 0.5 px at 2.5 m).
"""

from __future__ import annotations

import numpy as np

from recon.eyes import _sample

RIGHT_BROW = np.arange(17, 22)
"""iBUG landmarks of the subject's right brow (image left)."""
LEFT_BROW = np.arange(22, 27)
"""The subject's left brow."""

N_READINGS = 6
"""Values :func:`brow_readings` gives: the right and left height, their unit raise's move,
then their unit frown's move."""


def _axes(l68: np.ndarray) -> tuple[np.ndarray, float]:
    """The face's up axis in the image (unit, perpendicular to the outer eye corners' line)
    and the eye corners' distance (pixels)."""
    d = l68[45] - l68[36]
    scale = float(np.linalg.norm(d))
    ux = d / max(scale, 1e-9)
    return np.array([ux[1], -ux[0]]), scale


def brow_height(gray: np.ndarray, rest: np.ndarray, up: np.ndarray, scale: float, span: float):
    """Where the brow's dark band lies along ``up`` (eye distances) on the mean grey profile
    through the brow's rest landmarks ``rest`` (5, 2), and its contrast; (nan, nan) when the
    profile leaves the image.

    A band is darker than the skin on both sides of it: of the profile's inner samples, the
    one deepest below the lower of the brightest samples above and below it (its depth over
    its own grey is the contrast; a profile that only darkens towards one end, the eye below
    or hair above coming into the span, has none). The height is the centre, weighted by
    darkness, of the run of samples around it that lie below half its depth."""
    ts = np.linspace(-span, span, 41)
    pts = rest[:, None, :] + scale * ts[None, :, None] * up[None, None, :]
    prof = _sample(gray, pts.reshape(-1, 2)).reshape(len(rest), len(ts))
    if not np.all(np.isfinite(prof)):
        return float("nan"), float("nan")
    p = prof.mean(0)
    below = np.maximum.accumulate(p)[:-2]  # the brightest sample below each inner one
    above = np.maximum.accumulate(p[::-1])[::-1][2:]  # and above it
    depth = np.minimum(below, above) - p[1:-1]
    k = int(np.argmax(depth)) + 1
    d = float(depth[k - 1])
    if d <= 0:
        return float("nan"), 0.0
    thr = p[k] + 0.5 * d
    lo, hi = k, k  # the run around the deepest sample below half its depth
    while p[lo - 1] < thr:
        lo -= 1
    while p[hi + 1] < thr:
        hi += 1
    w = thr - p[lo : hi + 1]
    return float(ts[lo : hi + 1] @ w / w.sum()), d / max(float(p[k]), 1.0)


def brow_readings(
    gray: np.ndarray,
    rest: np.ndarray,
    raised: np.ndarray,
    frowned: np.ndarray,
    span: float = 0.25,
    min_scale_px: float = 12.0,
    min_contrast: float = 0.05,
) -> tuple[float, ...]:
    """A frame's brow readings (:data:`N_READINGS`): the right and left brow's height
    (:func:`brow_height`, eye distances, +: up), how far each brow's landmarks move up for a
    unit raise, and how far down for a unit frown, from the fitted face's 68 landmarks with the
    brow weights at 0 (``rest``), with both raises at 1 (``raised``) and with the frown at 1
    (``frowned``). A height is nan where the eyes are under ``min_scale_px`` apart or the
    profile has no band ``min_contrast`` deep (no brow to see)."""
    up, scale = _axes(rest)
    out = []
    for idx in (RIGHT_BROW, LEFT_BROW):
        if scale < min_scale_px:
            out.append(float("nan"))
            continue
        h, c = brow_height(gray, rest[idx], up, scale, span)
        out.append(h if np.isfinite(c) and c >= min_contrast else float("nan"))
    for idx in (RIGHT_BROW, LEFT_BROW):
        out.append(float(np.mean((raised[idx] - rest[idx]) @ up)) / max(scale, 1e-9))
    for idx in (RIGHT_BROW, LEFT_BROW):
        out.append(float(np.mean((rest[idx] - frowned[idx]) @ up)) / max(scale, 1e-9))
    return tuple(out)


def brow_weights(now, around, min_frames: int, floor: float, rest_q: float = 0.25) -> tuple:
    """(right, left) raise weights from a frame's :func:`brow_readings` ``now`` against those
    of the frames around it (``around``): the height over the ``rest_q`` quantile of theirs
    (the brow at rest), over the unit raise's move, clipped to [0, 1] (a brow below its rest:
    0); under ``floor``: 0. None for a brow without a height now or with fewer than
    ``min_frames`` heights around."""
    return _weights(now, around, min_frames, floor, rest_q, down=False)


def frown_weights(now, around, min_frames: int, floor: float, rest_q: float = 0.5) -> tuple:
    """(right, left) frown weights, as :func:`brow_weights` downwards: the ``rest_q`` quantile
    of the heights around less the height now, over the unit frown's move, clipped to [0, 1]
    (a brow above its rest: 0); under ``floor``: 0; None where :func:`brow_weights` gives
    None."""
    return _weights(now, around, min_frames, floor, rest_q, down=True)


def _weights(now, around, min_frames: int, floor: float, rest_q: float, down: bool) -> tuple:
    out = []
    for side in (0, 1):
        h = now[side]
        hs = [a[side] for a in around if len(a) > side and np.isfinite(a[side])]
        if not np.isfinite(h) or len(hs) < min_frames:
            out.append(None)
            continue
        d = h - float(np.quantile(hs, rest_q))
        g = now[(4 if down else 2) + side]
        w = float(np.clip((-d if down else d) / g, 0.0, 1.0)) if g > 1e-6 else 0.0
        out.append(w if w >= floor else 0.0)
    return out[0], out[1]
