"""Expression weights measured as an animator would (``bench tracking``'s ``expressions``).

A performance is read channel by channel: does the tracked curve of ``jawOpen`` rise and fall
with the true one (correlation over time), does it sit too high or too low (bias), how far is it
(MAE), and does it move when the face does not (false activity)? Per distance, over the
tracked frames of the benchmark's performance recordings (``synth.expression_motion``
"performance", :func:`recon.synth.performance_expressions`), concatenated in time:

- ``corr``: Pearson correlation of tracked and true weight (nan where the truth does not move:
  standard deviation under ``MIN_TRUE_STD``);
- ``bias``: mean tracked - mean true;
- ``mae``: mean absolute difference;
- ``false_activity``: mean tracked weight over the frames whose true weight is 0 (under
  ``ZERO_WEIGHT``; nan when there are none);
- per distance, ``median_corr`` over the channels with a correlation, and ``max_abs_bias`` /
  ``max_false_activity`` over the channels.
"""

from __future__ import annotations

import numpy as np

from recon import face_model as fm

MIN_TRUE_STD = 0.01
ZERO_WEIGHT = 1e-3


def channel_metrics(tracked: np.ndarray, true: np.ndarray) -> dict:
    """One channel's figures (module docstring) from tracked and true weights (frames,)."""
    x = np.asarray(tracked, np.float64)
    y = np.asarray(true, np.float64)
    if len(x) == 0:
        nan = float("nan")
        return {"corr": nan, "bias": nan, "mae": nan, "false_activity": nan, "frames": 0}
    corr = float("nan")
    if y.std() >= MIN_TRUE_STD:
        corr = 0.0 if x.std() < 1e-9 else float(np.corrcoef(x, y)[0, 1])
    zero = y < ZERO_WEIGHT
    return {
        "corr": corr,
        "bias": float(x.mean() - y.mean()),
        "mae": float(np.abs(x - y).mean()),
        "false_activity": float(x[zero].mean()) if zero.any() else float("nan"),
        "frames": int(len(x)),
    }


def expression_table(tracked: list[np.ndarray], true: list[np.ndarray], names: list[str]) -> dict:
    """``{"channels": {name: channel_metrics}, "median_corr", "max_abs_bias",
    "max_false_activity"}`` for the performance channels in ``names``, from per-frame tracked
    and true weight vectors (N_e,) of the tracked frames (in time order, recordings one after
    the other)."""
    X = np.asarray(tracked, np.float64).reshape(-1, len(names))
    Y = np.asarray(true, np.float64).reshape(-1, len(names))
    channels = {
        c: channel_metrics(X[:, names.index(c)], Y[:, names.index(c)])
        for c in fm.PERFORMANCE_WEIGHTS
        if c in names
    }
    corr = [m["corr"] for m in channels.values() if np.isfinite(m["corr"])]
    bias = [abs(m["bias"]) for m in channels.values() if np.isfinite(m["bias"])]
    fa = [m["false_activity"] for m in channels.values() if np.isfinite(m["false_activity"])]
    return {
        "channels": channels,
        "median_corr": float(np.median(corr)) if corr else float("nan"),
        "max_abs_bias": float(max(bias)) if bias else float("nan"),
        "max_false_activity": float(max(fa)) if fa else float("nan"),
        "frames": int(len(X)),
    }


def md_expressions(title: str, by_distance: dict) -> list[str]:
    """Markdown: a summary row per distance, then correlation / bias / false activity per
    channel and distance."""
    if not by_distance:
        return []
    dists = list(by_distance)
    lines = [
        f"### {title}",
        "",
        "| distance | frames | median corr | max abs bias | max false activity |",
        "| --- | --- | --- | --- | --- |",
    ]
    for d in dists:
        r = by_distance[d]
        lines.append(
            f"| {d} m | {r['frames']} | {r['median_corr']:.2f} | {r['max_abs_bias']:.3f} "
            f"| {r['max_false_activity']:.3f} |"
        )
    lines += [
        "",
        "Per channel, correlation / bias / false activity:",
        "",
        "| channel | " + " | ".join(f"{d} m" for d in dists) + " |",
        "| --- |" + " --- |" * len(dists),
    ]
    for c in by_distance[dists[0]]["channels"]:
        cells = []
        for d in dists:
            m = by_distance[d]["channels"][c]
            cells.append(f"{m['corr']:.2f} / {m['bias']:+.3f} / {m['false_activity']:.3f}")
        lines.append(f"| {c} | " + " | ".join(cells) + " |")
    lines.append("")
    return lines
