"""Zero-phase smoothing of the tracked expression weights over a finished track.

The tracker reads each frame's expression on its own (eq. 8 from that frame's landmarks and
depth), so the weights carry the landmarks' frame-to-frame jitter. The product is offline: once
every frame is tracked, each weight curve is averaged with a Gaussian in time of standard
deviation ``sigma_s`` seconds, centred on the frame (past and future frames alike, so a blink is
not delayed), within each run of consecutive tracked frames (a lost frame or a restart ends a
run: the weights on either side belong to different fits). The average of weights in [0, 1]
stays in [0, 1]. The pose is left as tracked.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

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


def smooth_expressions(
    times_s: np.ndarray, E: np.ndarray, runs: list[np.ndarray], sigma_s: float
) -> np.ndarray:
    """``E`` (frames, N_e) with each run's rows replaced by their Gaussian average in time
    (module docstring); rows outside the runs, and everything when ``sigma_s`` <= 0, are
    returned as they are. The Gaussian is cut at 4 sigma and renormalised at a run's ends.

    Raises:
        ValueError: ``times_s`` and ``E`` differ in length, or a run's times do not increase.
    """
    times_s = np.asarray(times_s, np.float64)
    E = np.asarray(E, np.float64)
    if len(times_s) != len(E):
        raise ValueError(f"{len(times_s)} frame times for {len(E)} expression rows")
    out = E.copy()
    if sigma_s <= 0:
        return out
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
    sigma_s: float,
) -> list[np.ndarray | None]:
    """Per frame the smoothed weights (None where the frame has none: not tracked)."""
    n = len(statuses)
    if not n:
        return []
    n_e = next((len(e) for e in expressions if e is not None), 0)
    E = np.zeros((n, n_e))
    ok = [e is not None and s == TRACKED for e, s in zip(expressions, statuses, strict=True)]
    for i, e in enumerate(expressions):
        if ok[i]:
            E[i] = e
    runs = tracked_runs([s if o else "" for s, o in zip(statuses, ok, strict=True)], restarted)
    S = smooth_expressions(np.asarray(times_s, np.float64), E, runs, sigma_s)
    return [S[i] if ok[i] else None for i in range(n)]
