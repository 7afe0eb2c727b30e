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

The frown from its height, and with ``recon.config.TrackerConfig.read_frown_ends`` (off by
default) from two readings, the larger taken (:func:`frown_weights`,
:func:`recon.smoothing.reread_brows`). A frown draws the brows together as it lowers them (a unit
``browDown`` moves the brow landmarks 0.03 eye distances down, a quarter of a unit raise's move,
and their inner ends 0.025 each towards the midline). :func:`brow_separation` finds each brow's
inner end on the grey profile along the eye axis, coming from the bare skin at the midline
between the inner landmarks; one reading is the window's median separation less the frame's,
over the unit frown's narrowing of the rest landmarks' inner points, kept where the brow's
height also reads below its median (``recon.config.TrackerConfig.frown_height_gate``: a brow
raised while the brows draw together, as in fear, is no frown). The other is the height: the
window's median height less the frame's, over the unit frown's move, kept only where the
refinement sees a frown too (``browDown_X`` of at least ``brow_fit_gate``): read without that
gate it rose at rest (false activity 0.12-0.15 on the validation performances). The face mesh
hardly moves with a rendered frown, so on the ICT renders the inner ends read it; on the
Surrey Face Model's painted faces, whose brows' inner ends lie close together and barely part
in the image, the height does (``recon.config.TrackerConfig.frown_height_gate`` has the
figures).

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

N_READINGS = 8
"""Values :func:`brow_readings` gives: the right and left height, their unit raise's move,
their unit frown's move, then the brows' inner ends' separation (:func:`brow_separation`) and
the unit frown's narrowing of it."""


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


def _inner_end(
    gray: np.ndarray, inner: np.ndarray, out: np.ndarray, up: np.ndarray, scale: float, mid: float
) -> float:
    """How far outwards (eye distances along ``out``) of the brow's inner landmark ``inner``
    its dark band starts: on the darkest of 5 rows across the band (+-0.06 eye distances along
    ``up``) from the midline between the brows (``mid`` eye distances inwards) to 0.3 outwards,
    the first of 4 samples in a row darker than half-way from the bare skin at the midline (its
    first 4 samples, 0.01 eye distances apart) to the band (the last 15), to a fraction of a
    sample; nan without 3 grey levels of contrast, off the image or without a band."""
    ts = np.arange(-mid, 0.30 + 1e-9, 0.01)
    ys = np.linspace(-0.06, 0.06, 5)
    pts = inner + scale * (ts[None, :, None] * out + ys[:, None, None] * up)
    prof = _sample(gray, pts.reshape(-1, 2)).reshape(len(ys), len(ts))
    if not np.all(np.isfinite(prof)):
        return float("nan")
    p = prof.min(0)
    skin, band = float(np.median(p[:4])), float(np.median(p[-15:]))
    if skin - band < 3.0:
        return float("nan")
    thr = 0.5 * (skin + band)
    dark = p < thr
    for k in range(1, len(p) - 3):
        if dark[k : k + 4].all():
            f = (p[k - 1] - thr) / max(float(p[k - 1] - p[k]), 1e-6)
            return float(ts[k - 1] + min(max(f, 0.0), 1.0) * (ts[k] - ts[k - 1]))
    return float("nan")


def brow_separation(gray: np.ndarray, l68: np.ndarray) -> float:
    """How far apart the two brows' inner ends lie along the eye axis, in eye distances: the
    inner landmarks' (iBUG 22 and 23) separation plus how far outwards of each its band starts
    (:func:`_inner_end`, from the midline between them); nan where either end is not seen or
    the inner landmarks lie under 0.1 eye distances apart."""
    up, scale = _axes(l68)
    ux = np.array([-up[1], up[0]])
    right, left = l68[RIGHT_BROW[-1]], l68[LEFT_BROW[0]]
    apart = float((left - right) @ ux) / max(scale, 1e-9)
    if not apart >= 0.1:
        return float("nan")
    a = _inner_end(gray, right, -ux, up, scale, 0.5 * apart)
    b = _inner_end(gray, left, ux, up, scale, 0.5 * apart)
    return apart + a + b


def brow_readings(
    gray: np.ndarray,
    rest: np.ndarray,
    raised: np.ndarray,
    frowned: np.ndarray,
    fitted: np.ndarray | None = None,
    span: float = 0.25,
    with_separation: bool = True,
    min_scale_px: float = 12.0,
    min_contrast: float = 0.05,
) -> tuple[float, ...]:
    """A frame's brow readings (:data:`N_READINGS`): the right and left brow's height
    (:func:`brow_height`, eye distances, +: up), how far each brow's landmarks move up for a
    unit raise, and how far down for a unit frown, from the fitted face's 68 landmarks with the
    brow weights at 0 (``rest``), with both raises at 1 (``raised``) and with the frown at 1
    (``frowned``); then the inner ends' separation (:func:`brow_separation`, through the
    frame's fitted landmarks ``fitted``, its brows as fitted, which a raise moves towards the
    band where the rest landmarks stay below it; None: ``rest``) and how much a unit frown
    narrows the rest landmarks' inner points (eye distances). A height is nan where the eyes
    are under ``min_scale_px`` apart or the profile has no band ``min_contrast`` deep (no brow
    to see), the separation where the eyes are under ``min_scale_px`` apart or an inner end is
    not seen or ``with_separation`` is off (it is not read then)."""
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
    inner = (RIGHT_BROW[-1], LEFT_BROW[0])
    ux = np.array([-up[1], up[0]])
    through = rest if fitted is None else fitted
    seen = with_separation and scale >= min_scale_px
    out.append(brow_separation(gray, through) if seen else float("nan"))
    narrow = (rest[inner[1]] - rest[inner[0]]) - (frowned[inner[1]] - frowned[inner[0]])
    out.append(float(narrow @ ux) / max(scale, 1e-9))
    return tuple(out)


def brow_weights(now, around, min_frames: int, floor: float, rest_q: float = 0.25) -> tuple:
    """(right, left) raise weights from a frame's :func:`brow_readings` ``now`` against those
    of the frames around it (``around``): the height over the ``rest_q`` quantile of theirs
    (the brow at rest), over the unit raise's move, clipped to [0, 1] (a brow below its rest:
    0); under ``floor``: 0. None for a brow without a height now or with fewer than
    ``min_frames`` heights around."""
    return _weights(now, around, min_frames, floor, rest_q, down=False)


def frown_weights(
    now, around, min_frames: int, floor: float, rest_q: float = 0.5, height_gate: float = 0.05
) -> tuple:
    """Two readings of the (right, left) frown: from the heights and from the inner ends.

    From the heights, as :func:`brow_weights` downwards: the ``rest_q`` quantile of the
    heights around less the height now, over the unit frown's move, clipped to [0, 1] (a brow
    above its rest: 0); under ``floor``: 0; None for a brow without a height now or with fewer
    than ``min_frames`` heights around.

    From the inner ends, where the frame and at least ``min_frames`` frames around have the
    inner ends' separation and the unit frown narrows it: the ``rest_q`` quantile of the
    separations around less the frame's, over the unit frown's narrowing, clipped to [0, 1],
    for each brow whose height reading (before the floor) is at least ``height_gate`` (0
    elsewhere; ``height_gate`` < 0: no gate); under ``floor``: 0; None for a brow whose height
    reading is None, and both None without the separation.

    Returns ``((height_R, height_L), (ends_R, ends_L))``."""
    down = _weights(now, around, min_frames, 0.0, rest_q, down=True)
    heights = tuple(None if w is None else (w if w >= floor else 0.0) for w in down)
    s = _separation_frown(now, around, min_frames, rest_q)
    if s is None:
        return heights, (None, None)
    ends = []
    for w in down:
        v = None if w is None else (s if height_gate < 0 or w >= height_gate else 0.0)
        ends.append(None if v is None else (v if v >= floor else 0.0))
    return heights, (ends[0], ends[1])


def _separation_frown(now, around, min_frames: int, rest_q: float) -> float | None:
    """The frown read from the inner ends' separation (readings 6 and 7), or None."""
    if len(now) < N_READINGS or not np.isfinite(now[6]) or not now[7] > 1e-6:
        return None
    seps = [a[6] for a in around if len(a) > 6 and np.isfinite(a[6])]
    if len(seps) < min_frames:
        return None
    return float(np.clip((float(np.quantile(seps, rest_q)) - now[6]) / now[7], 0.0, 1.0))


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
