"""The smile read from the image: how the face's own mouth at rest would look with the face
model's smile, compared with how the mouth looks in the frame.

The face mesh follows a rendered smile's mouth corners at 0.5-0.9 of their move, face by face
(on the benchmark's validation performances at 2.0 m: 0.54 / 0.60 of the true corners'
widening on two faces, 0.83-0.86 on the best three; ``DEVELOPERS.md``), and the refinement,
meeting those corners, reads the smile short there. The mouth itself is plain to see, and the
track has seen it at rest. So, after a track (:func:`smile_readings`):

- the fitting vertices round the mouth (:func:`mouth_rows`) carry the grey levels of the
  frames where the track reads the mouth most at rest (the ``rest_frames`` of the
  ``window`` frames round each frame, within its run of tracked frames, with the least smile
  plus ``jawOpen``), each sampled where the frame's own fit puts the vertex; their median is
  the mouth's rest appearance;
- each frame's reading is the smile weight (both sides together, every other weight as the
  frame's fit has it) whose vertices, projected with the frame's pose, sample the frame's grey
  levels most like that rest appearance (normalised cross-correlation, a grid of
  :data:`SMILE_GRID` refined by a parabola); a face that smiles at rest reads its rest's
  smile, which :func:`recon.smoothing.read_smiles` takes off as the fit's rest is.

This is the subject's own appearance, not a model of it: no albedo, no lighting is assumed,
only that the face model's smile moves the mouth's vertices as the face's smile moves its
mouth. On Surrey Face Model subjects, whose smile is not the face model's, it reads
``happiness`` at under half its size, which is why the tracker keeps it only where the fit sees
a smile too (:attr:`recon.config.TrackerConfig.read_smiles`).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence

import cv2
import numpy as np

from recon import face_model as fm
from recon.eyes import _sample

SMILE_GRID = np.linspace(0.0, 1.2, 25)
"""The smile weights each frame is compared at (both sides together)."""

MOUTH_RADIUS = 0.91
"""The mouth region: fitting vertices within this many mouth widths (outer corners, iBUG 49
and 55) of the mouth landmarks' centre on the subject's neutral face (lips, the mouth's
corners and the cheeks beside them)."""

MIN_VERTICES = 100
"""Fewer mouth vertices seen in a frame and at rest than this: no reading."""


def mouth_rows(rig) -> np.ndarray:
    """Rows into ``rig.fit`` of the mouth region (:data:`MOUTH_RADIUS`)."""
    lm = rig.lm.B0[rig._lm_rows]
    mouth = lm[48:68]
    width = float(np.linalg.norm(lm[54] - lm[48]))
    d = np.linalg.norm(rig.fit.B0 - mouth.mean(axis=0), axis=1)
    return np.flatnonzero(d < MOUTH_RADIUS * width)


def _mouth_pixels(rig, rows, normals, cam, R, T, e) -> tuple[np.ndarray, np.ndarray]:
    """The mouth vertices ``rows`` of the face at (R, T, e): their (k, 2) pixels and whether
    each faces the camera."""
    R = np.asarray(R, np.float64)
    X = rig.fit.blend_rows(np.asarray(e, np.float32), rows).astype(np.float64) @ R.T
    X += np.asarray(T, np.float64)
    n = normals @ R.T
    return cam.project(X), np.einsum("ij,ij->i", n, X) / np.linalg.norm(X, axis=1) < -0.3


def _grey_at(rig, rows, normals, gray, cam, R, T, e, origin=(0, 0)) -> np.ndarray:
    """(k,) float32 grey levels of ``gray`` (a patch of the frame whose top-left pixel is
    ``origin``, x and y) at the mouth vertices ``rows`` of the face at (R, T, e); nan where a
    vertex faces away from the camera or projects outside the patch."""
    uv, facing = _mouth_pixels(rig, rows, normals, cam, R, T, e)
    v = _sample(gray, uv - np.asarray(origin, np.float64))
    v[~facing] = np.nan
    return v


def _mouth_patch(gray, uv, margin: int = 3) -> tuple[np.ndarray, tuple[int, int]]:
    """The part of ``gray`` round the pixels ``uv`` (``margin`` more on each side, within the
    image) and its top-left pixel (x, y)."""
    h, w = gray.shape
    x0, y0 = np.floor(np.nanmin(uv, axis=0)).astype(int) - margin
    x1, y1 = np.ceil(np.nanmax(uv, axis=0)).astype(int) + margin + 1
    x0, y0 = max(int(x0), 0), max(int(y0), 0)
    return gray[y0 : max(int(y1), y0), x0 : max(int(x1), x0)], (x0, y0)


def _dissimilarity(v: np.ndarray, ref: np.ndarray) -> float:
    """1 - the normalised cross-correlation of the vertices seen in both (nan: too few)."""
    m = np.isfinite(v) & np.isfinite(ref)
    if m.sum() < MIN_VERTICES:
        return np.nan
    a = v[m] - v[m].mean()
    b = ref[m] - ref[m].mean()
    den = float(np.sqrt((a @ a) * (b @ b)))
    return 1.0 - float(a @ b) / den if den > 1e-9 else np.nan


def _best_weight(costs: np.ndarray) -> float:
    """The grid's minimum of ``costs``, refined by a parabola through it and its neighbours."""
    k = int(np.nanargmin(costs))
    s = float(SMILE_GRID[k])
    if 0 < k < len(SMILE_GRID) - 1 and np.isfinite(costs[k - 1 : k + 2]).all():
        a, b, c = costs[k - 1], costs[k], costs[k + 1]
        curv = a - 2 * b + c
        if curv > 1e-12:
            step = float(SMILE_GRID[1] - SMILE_GRID[0])
            s += float(np.clip(0.5 * (a - c) / curv, -0.5, 0.5)) * step
    return s


def smile_readings(
    frame_of: Callable[[int], tuple[np.ndarray, object]],
    rig,
    params: Sequence[tuple | None],
    statuses: Sequence[str],
    restarted: Sequence[bool],
    names: Sequence[str],
    window: int = 151,
    rest_frames: int = 20,
) -> np.ndarray:
    """(N,) each tracked frame's smile read from the image (module docstring); nan for the
    other frames, for those whose run holds fewer than ``rest_frames`` frames and where too
    few mouth vertices are seen.

    Args:
        frame_of: frame index -> (colour image (H, W, 3) uint8 RGB, its camera).
        rig: the track's :class:`recon.fitting.SubjectRig` (its identity).
        params: per frame (R, T, e) of the fit, or None.
        statuses, restarted: per frame, as the track reports them (runs of tracked frames
            are read apart: :func:`recon.smoothing.tracked_runs`).
        names: the expression names of ``e``.
        window: frames round each frame from which its rest frames are taken.
        rest_frames: how many of them make its rest appearance.
    """
    from recon.smoothing import tracked_runs

    names = list(names)
    smile = [names.index(n) for n in fm.SMILE_WEIGHTS if n in names]
    out = np.full(len(params), np.nan)
    if not smile:
        return out
    jaw = names.index("jawOpen") if "jawOpen" in names else None
    rows = mouth_rows(rig)
    normals = rig.fit_normals[rows].astype(np.float64)

    def grey(i):
        color, cam = frame_of(i)
        return cv2.cvtColor(color, cv2.COLOR_RGB2GRAY), cam

    ok = [s if p is not None else "" for s, p in zip(statuses, params, strict=True)]
    half = window // 2
    for run in tracked_runs(ok, restarted):
        if len(run) < rest_frames:
            continue
        own = {}  # each frame's grey levels at its own fit
        patch = {}  # and the part of the frame its trial smiles can reach (read once)
        for i in run:
            g, cam = grey(i)
            R, T, e = params[i]
            own[i] = _grey_at(rig, rows, normals, g, cam, R, T, e)
            reach = []
            for s in (SMILE_GRID[0], SMILE_GRID[-1]):  # the vertices move linearly in s
                trial = np.array(e, np.float32)
                trial[smile] = s
                reach.append(_mouth_pixels(rig, rows, normals, cam, R, T, trial)[0])
            patch[i] = (*_mouth_patch(g, np.concatenate(reach)), cam)
        score = np.array(
            [
                float(np.mean(np.asarray(params[i][2])[smile]))
                + (float(params[i][2][jaw]) if jaw is not None else 0.0)
                for i in run
            ]
        )
        last_pick, ref = None, None
        for j, i in enumerate(run):
            lo, hi = max(0, j - half), min(len(run), j + half + 1)
            pick = tuple(sorted(lo + np.argsort(score[lo:hi], kind="stable")[:rest_frames]))
            if pick != last_pick:  # the rest frames change only now and then
                with warnings.catch_warnings():  # a vertex seen in none of them: nan
                    warnings.simplefilter("ignore", RuntimeWarning)
                    ref = np.nanmedian(np.stack([own[run[k]] for k in pick]), axis=0)
                last_pick = pick
            g, origin, cam = patch.pop(i)
            R, T, e = params[i]
            trial = np.array(e, np.float32)
            costs = np.full(len(SMILE_GRID), np.nan)
            for k, s in enumerate(SMILE_GRID):
                trial[smile] = s
                v = _grey_at(rig, rows, normals, g, cam, R, T, trial, origin)
                costs[k] = _dissimilarity(v, ref)
            if np.isfinite(costs).any():
                out[i] = _best_weight(costs)
    return out


def track_smiles(rec, rig, params, statuses, restarted, names, tc) -> np.ndarray | None:
    """:func:`smile_readings` of a track of the recording ``rec`` (its frames ``rec[i]``, with
    their ``color`` and ``camera``) with :class:`recon.config.TrackerConfig` ``tc``'s window
    and rest frames, or None without ``tc.read_smiles``."""
    if not tc.read_smiles:
        return None
    return smile_readings(
        lambda i: (rec[i].color, rec[i].camera),
        rig,
        params,
        statuses,
        restarted,
        names,
        tc.smile_window,
        tc.smile_photo_rest_frames,
    )
