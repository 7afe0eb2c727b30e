"""Zero-phase smoothing of the tracked expression weights over a finished track.

The tracker reads each frame's expression on its own (eq. 8 from that frame's landmarks and
depth), so the weights carry the landmarks' frame-to-frame jitter. The product is offline: once
every frame is tracked, each weight curve is averaged with a Gaussian in time of standard
deviation ``sigma_s`` seconds (one per weight: :func:`expression_sigmas`), centred on the frame
(past and future frames alike, so a blink is not delayed), within each run of consecutive
tracked frames (a lost frame or a restart ends a run: the weights on either side belong to
different fits). The average of weights in [0, 1] stays in [0, 1]. The pose is left as
tracked.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from recon import face_model as fm
from recon.config import TrackerConfig
from recon.tracker import TRACKED


def tracked_runs(statuses: Sequence[str], restarted: Sequence[bool]) -> list[np.ndarray]:
    """Index arrays of the runs of consecutive tracked frames; a restarted frame starts a new
    run."""
    runs: list[np.ndarray] = []
    cur: list[int] = []
    for i, (status, restart) in enumerate(zip(statuses, restarted, strict=True)):
        if status != TRACKED or restart:
            if cur:
                runs.append(np.array(cur, np.int64))
            cur = []
        if status == TRACKED:
            cur.append(i)
    if cur:
        runs.append(np.array(cur, np.int64))
    return runs


def expression_sigmas(names: Sequence[str], tc: TrackerConfig) -> np.ndarray:
    """(N_e,) the smoothing width (seconds) of each expression weight in ``names``:
    ``tc.expression_smoothing_held_s`` for the weights a face holds
    (:data:`recon.face_model.HELD_WEIGHTS`), ``tc.expression_smoothing_s`` for the others."""
    return np.array(
        [
            tc.expression_smoothing_held_s if n in fm.HELD_WEIGHTS else tc.expression_smoothing_s
            for n in names
        ],
        np.float64,
    )


def smooth_expressions(
    times_s: np.ndarray, E: np.ndarray, runs: list[np.ndarray], sigma_s: float | np.ndarray
) -> np.ndarray:
    """``E`` (frames, N_e) with each run's rows replaced by their Gaussian average in time
    (module docstring); rows outside the runs, and the columns whose ``sigma_s`` is <= 0, are
    returned as they are. ``sigma_s``: one width for every column, or (N_e,) one per column.
    The Gaussian is cut at 4 sigma and renormalised at a run's ends.

    Raises:
        ValueError: ``times_s`` and ``E`` differ in length, ``sigma_s`` has not one width per
            column, or a run's times do not increase.
    """
    times_s = np.asarray(times_s, np.float64)
    E = np.asarray(E, np.float64)
    if len(times_s) != len(E):
        raise ValueError(f"{len(times_s)} frame times for {len(E)} expression rows")
    sig = np.asarray(sigma_s, np.float64)
    if sig.ndim == 0:
        sig = np.full(E.shape[1] if E.ndim == 2 else 0, float(sig))
    if E.ndim != 2 or sig.shape != (E.shape[1],):
        raise ValueError(
            f"{sig.size} smoothing widths for expression rows of shape {E.shape}: give one "
            "width, or one per weight"
        )
    out = E.copy()
    for s in np.unique(sig[sig > 0]):
        cols = np.flatnonzero(sig == s)
        out[:, cols] = _smooth_columns(times_s, E[:, cols], runs, float(s))
    return out


def _smooth_columns(
    times_s: np.ndarray, E: np.ndarray, runs: list[np.ndarray], sigma_s: float
) -> np.ndarray:
    """:func:`smooth_expressions` with one width ``sigma_s`` > 0 for all of ``E``'s columns."""
    out = E.copy()
    for idx in runs:
        t = times_s[idx]
        if np.any(np.diff(t) <= 0):
            raise ValueError(
                "frame times must increase within a run of tracked frames; got "
                f"{t[:5].tolist()}... (check the recording's timestamps)"
            )
        reach = 4 * sigma_s * (1 + 1e-6)  # both sides alike despite rounding in the times
        lo = np.searchsorted(t, t - reach, "left")
        hi = np.searchsorted(t, t + reach, "right")
        X = E[idx]
        Y = np.empty_like(X)
        for k in range(len(t)):
            w = np.exp(-0.5 * ((t[lo[k] : hi[k]] - t[k]) / sigma_s) ** 2)
            Y[k] = w @ X[lo[k] : hi[k]] / w.sum()
        out[idx] = Y
    return out


def smooth_track(
    times_s: Sequence[float],
    statuses: Sequence[str],
    restarted: Sequence[bool],
    expressions: Sequence[np.ndarray | None],
    sigma_s: float | np.ndarray,
) -> list[np.ndarray | None]:
    """Per frame the smoothed weights (None where the frame has none: not tracked);
    ``sigma_s`` as :func:`smooth_expressions`'s."""
    n = len(statuses)
    if not n:
        return []
    ok = [e is not None and s == TRACKED for e, s in zip(expressions, statuses, strict=True)]
    if not any(ok):
        return [None] * n
    n_e = next(len(e) for e, o in zip(expressions, ok, strict=True) if o)
    E = np.zeros((n, n_e))
    for i, e in enumerate(expressions):
        if ok[i]:
            E[i] = e
    runs = tracked_runs([s if o else "" for s, o in zip(statuses, ok, strict=True)], restarted)
    S = smooth_expressions(np.asarray(times_s, np.float64), E, runs, sigma_s)
    return [S[i] if ok[i] else None for i in range(n)]


def _windows(
    statuses: Sequence[str],
    restarted: Sequence[bool],
    expressions: Sequence[np.ndarray | None],
    rows: Sequence[Sequence[float]],
    window: int,
):
    """For each frame with weights in a run of tracked frames (:func:`tracked_runs`): its index,
    its readings ``rows[i]`` and those of the ``window`` frames centred on it within the run
    (the frame itself left out), as float arrays."""
    half = window // 2
    ok = [s if e is not None else "" for s, e in zip(statuses, expressions, strict=True)]
    for run in tracked_runs(ok, restarted):
        b = np.array([rows[i] for i in run], float)
        for j, i in enumerate(run):
            lo, hi = max(0, j - half), min(len(run), j + half + 1)
            yield i, b[j], np.delete(b[lo:hi], j - lo, axis=0)


def reread_blinks(
    statuses: Sequence[str],
    restarted: Sequence[bool],
    expressions: Sequence[np.ndarray | None],
    eyes: Sequence[Sequence[float] | None],
    names: Sequence[str],
    tc: TrackerConfig,
) -> list[np.ndarray | None]:
    """``expressions`` with ``eyeBlink_R`` / ``eyeBlink_L`` read again, once the track is
    finished, from each frame's eye readings (``eyes``: per frame the four
    :func:`recon.eyes.eye_readings`, or None) against the median of the readings of the
    ``tc.blink_window`` frames centred on it (the frame itself left out) within its run of
    tracked frames (:func:`tracked_runs`), with ``tc.blink_reread_floor``
    (:attr:`recon.config.TrackerConfig.blink_reread`). A weight stays as tracked where the
    frame has no reading or its window fewer than ``tc.blink_min_frames`` readings; everything
    stays as it is with ``tc.blink_reread`` off or without the blink weights in ``names``."""
    from recon.eyes import blink_weights

    out = [None if e is None else np.array(e, np.float64) for e in expressions]
    names = list(names)
    if not tc.blink_reread or not {"eyeBlink_R", "eyeBlink_L"} <= set(names):
        return out
    if not (len(statuses) == len(restarted) == len(expressions) == len(eyes)):
        raise ValueError(
            f"{len(statuses)} statuses, {len(restarted)} restart flags, {len(expressions)} "
            f"expressions and {len(eyes)} eye readings: one of each per frame"
        )
    cols = (names.index("eyeBlink_R"), names.index("eyeBlink_L"))
    nan4 = (np.nan,) * 4  # a frame without readings: none of its own, none for the others
    rows = [[np.nan if x is None else x for x in (r or nan4)[:4]] for r in eyes]
    for i, now, around in _windows(statuses, restarted, out, rows, tc.blink_window):
        ws = blink_weights(
            now, around, tc.blink_min_frames, tc.blink_reread_floor, tc.blink_ceiling
        )
        for c, w in zip(cols, ws, strict=True):
            if w is not None:
                out[i][c] = w
    return out


def reread_brows(
    statuses: Sequence[str],
    restarted: Sequence[bool],
    expressions: Sequence[np.ndarray | None],
    readings: Sequence[Sequence[float] | None],
    names: Sequence[str],
    tc: TrackerConfig,
) -> list[np.ndarray | None]:
    """``expressions`` with each brow's raise (``browInnerUp_X`` and ``browOuterUp_X``, both)
    read, once the track is finished, from each frame's brow readings (``readings``: per frame
    the four eye readings followed by :func:`recon.brows.brow_readings`, or None) against the
    ``tc.brow_rest_quantile`` quantile of the heights of the ``tc.brow_window`` frames centred
    on it (the frame itself left out) within its run of tracked frames
    (:func:`recon.brows.brow_weights`), where the refined raise (the mean of the brow's two
    weights in ``expressions``) is at least ``tc.brow_fit_gate``, and 0 where it is not. With
    ``tc.read_frowns``, each brow's frown (``browDown_X``) from its height against the same
    window's ``tc.frown_rest_quantile`` quantile, where the refined frown is at least
    ``tc.brow_fit_gate``, and with ``tc.read_frown_ends`` the larger of that and the brows'
    inner ends' separation's reading, where the brow's height reads at least
    ``tc.frown_height_gate`` of a unit frown low (:func:`recon.brows.frown_weights`); where
    neither reads, it stays as refined. A brow stays as
    tracked where the frame has no height or its window fewer than ``tc.brow_min_frames``;
    everything stays as it is with ``tc.read_brows`` off or without the brow weights in
    ``names``."""
    from recon.brows import N_READINGS, brow_weights, frown_weights

    out = [None if e is None else np.array(e, np.float64) for e in expressions]
    names = list(names)
    sides = [(f"browInnerUp_{x}", f"browOuterUp_{x}") for x in "RL"]
    if not tc.read_brows or not {n for s in sides for n in s} <= set(names):
        return out
    cols = [[names.index(n) for n in s] for s in sides]
    read_frowns = tc.read_frowns and {f"browDown_{x}" for x in "RL"} <= set(names)
    downs = [names.index(f"browDown_{x}") for x in "RL"] if read_frowns else []
    rows = [  # readings without the separation (a track of an earlier version): nan there
        [np.nan if x is None else x for x in r[4 : 4 + N_READINGS]]
        + [np.nan] * (4 + N_READINGS - len(r))
        if r is not None and len(r) >= 4 + N_READINGS - 2
        else [np.nan] * N_READINGS
        for r in readings
    ]
    for i, now, around in _windows(statuses, restarted, out, rows, tc.brow_window):
        ws = brow_weights(now, around, tc.brow_min_frames, tc.brow_floor, tc.brow_rest_quantile)
        for c, w in zip(cols, ws, strict=True):
            if w is not None:  # a raise only where the fit sees one too
                out[i][c] = w if float(np.mean(expressions[i][c])) >= tc.brow_fit_gate else 0.0
        if not read_frowns:
            continue
        heights, ends = frown_weights(
            now,
            around,
            tc.brow_min_frames,
            tc.brow_floor,
            tc.frown_rest_quantile,
            tc.frown_height_gate,
        )
        if not tc.read_frown_ends:
            ends = (None, None)
        for d, h, w in zip(downs, heights, ends, strict=True):
            if h is not None and float(expressions[i][d]) < tc.brow_fit_gate:
                h = None  # the height: a frown only where the fit sees one too
            if h is not None or w is not None:
                out[i][d] = max(x for x in (h, w) if x is not None)
    return out


def rest_weights(
    statuses: Sequence[str],
    restarted: Sequence[bool],
    expressions: Sequence[np.ndarray | None],
    names: Sequence[str],
    tc: TrackerConfig,
) -> list[np.ndarray | None]:
    """``expressions`` with the weights that some faces read a little of at rest, the same all
    through a recording, taken from their rest: each side's smile (``mouthSmile_L`` /
    ``mouthSmile_R``, with ``tc.rest_smiles``: a mouth whose corners sit where the face model's
    smile would put them) and ``jawOpen``, ``mouthLeft`` and ``mouthRight``
    (``recon.face_model.MOUTH_REST_WEIGHTS``, with ``tc.rest_mouth``: a shut mouth read a
    little open or drawn to one side). Each is the frame's weight less the
    ``tc.smile_rest_quantile`` quantile of that weight over the ``tc.smile_window`` frames
    centred on it (the frame itself left out) within its run of tracked frames, clipped to
    [0, 1], so such a face reads 0 there. A frame whose window holds fewer than
    ``tc.smile_min_frames`` frames keeps its weights (a photograph, a short run), and so does
    a weight whose option is off or that ``names`` lacks. Copies either way."""
    out = [None if e is None else np.array(e, np.float64) for e in expressions]
    names = list(names)
    weights = (fm.SMILE_WEIGHTS if tc.rest_smiles else ()) + (
        fm.MOUTH_REST_WEIGHTS if tc.rest_mouth else ()
    )
    cols = [names.index(n) for n in weights if n in names]
    if not cols:
        return out
    rows = [[np.nan] * len(cols) if e is None else list(e[cols]) for e in out]
    for i, now, around in _windows(statuses, restarted, out, rows, tc.smile_window):
        if len(around) < tc.smile_min_frames:
            continue
        rest = np.quantile(around, tc.smile_rest_quantile, axis=0)
        out[i][cols] = np.clip(now - rest, 0.0, 1.0)
    return out


def read_smiles(
    statuses: Sequence[str],
    restarted: Sequence[bool],
    expressions: Sequence[np.ndarray | None],
    smiles: Sequence[float],
    names: Sequence[str],
    tc: TrackerConfig,
) -> list[np.ndarray | None]:
    """``expressions`` with each side's smile (``mouthSmile_L`` / ``mouthSmile_R``) raised to
    the image's reading ``smiles`` (per frame, :func:`recon.smiles.smile_readings`; nan: none)
    less its rest (its ``tc.smile_rest_quantile`` quantile over the ``tc.smile_window`` frames
    centred on the frame within its run, the frame left out; clipped to [0, 1]) where that side
    reads at least ``tc.smile_photo_gate``; the larger of the two is kept. A frame whose window
    holds fewer than ``tc.smile_min_frames`` readings keeps its smile. Copies."""
    out = [None if e is None else np.array(e, np.float64) for e in expressions]
    names = list(names)
    cols = [names.index(n) for n in fm.SMILE_WEIGHTS if n in names]
    if not cols:
        return out
    rows = [[float(s)] for s in smiles]
    for i, now, around in _windows(statuses, restarted, out, rows, tc.smile_window):
        around = around[np.isfinite(around[:, 0]), 0]
        if not np.isfinite(now[0]) or len(around) < tc.smile_min_frames:
            continue
        read = float(np.clip(now[0] - np.quantile(around, tc.smile_rest_quantile), 0.0, 1.0))
        e = out[i]
        for c in cols:
            if e[c] >= tc.smile_photo_gate:
                e[c] = max(e[c], read)
    return out


def finish_expressions(
    times_s: Sequence[float],
    statuses: Sequence[str],
    restarted: Sequence[bool],
    expressions: Sequence[np.ndarray | None],
    eyes: Sequence[Sequence[float] | None],
    names: Sequence[str],
    tc: TrackerConfig,
    smiles: Sequence[float] | None = None,
) -> list[np.ndarray | None]:
    """The expression weights of a finished track as ``facerecon run`` writes them: the blinks
    and brows read again (:func:`reread_blinks`, :func:`reread_brows`), every weight smoothed
    over time (:func:`smooth_track` with :func:`expression_sigmas`), then the smile, the jaw
    and the mouth's sideways shift taken from their rest (:func:`rest_weights`), and with
    ``tc.read_smiles`` and the image's smile readings ``smiles`` (per frame,
    :func:`recon.smiles.smile_readings`) the smile raised to them (:func:`read_smiles`).
    Arguments as theirs."""
    E = reread_blinks(statuses, restarted, expressions, eyes, names, tc)
    E = reread_brows(statuses, restarted, E, eyes, names, tc)
    E = smooth_track(times_s, statuses, restarted, E, expression_sigmas(names, tc))
    E = rest_weights(statuses, restarted, E, names, tc)
    if tc.read_smiles and smiles is not None:
        E = read_smiles(statuses, restarted, E, smiles, names, tc)
    return E
