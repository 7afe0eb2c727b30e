import numpy as np
import pytest

from pipeline.bench_expr import (
    channel_metrics,
    expression_table,
    md_expressions,
)
from recon.face_model import PERFORMANCE_WEIGHTS


def test_channel_metrics_known_answers():
    y = np.array([0.0, 0.0, 0.5, 1.0, 0.5, 0.0])
    m = channel_metrics(y, y)
    assert m["corr"] == pytest.approx(1.0)
    assert m["bias"] == 0 and m["mae"] == 0 and m["false_activity"] == 0
    m = channel_metrics(0.5 * y + 0.1, y)  # follows, too low in the peaks, active at rest
    assert m["corr"] == pytest.approx(1.0)
    assert m["bias"] == pytest.approx(0.1 - 0.5 * y.mean())
    assert m["false_activity"] == pytest.approx(0.1)
    assert m["mae"] == pytest.approx(np.mean(np.abs(-0.5 * y + 0.1)))
    m = channel_metrics(y[::-1].copy() * 0 + 0.2, y)  # a flat answer: no correlation
    assert m["corr"] == 0.0
    assert np.isnan(channel_metrics(y, np.zeros(6))["corr"])  # the truth does not move
    assert channel_metrics(-y, y)["corr"] == pytest.approx(-1.0)


def test_expression_table_scores_the_performance_channels_only():
    names = ["jawOpen", "cheekPuff_L", "eyeBlink_L"]
    rng = np.random.default_rng(0)
    true = rng.uniform(0, 1, (50, 3))
    true[:, 2] = 0.0
    tracked = true.copy()
    tracked[:, 2] = 0.3
    r = expression_table(list(tracked), list(true), names)
    assert set(r["channels"]) == {"jawOpen", "eyeBlink_L"}
    assert set(r["channels"]) <= set(PERFORMANCE_WEIGHTS)
    assert r["median_corr"] == pytest.approx(1.0)  # eyeBlink_L's truth does not move: no corr
    assert r["max_abs_bias"] == pytest.approx(0.3)
    assert r["max_false_activity"] == pytest.approx(0.3)
    assert r["frames"] == 50
    md = "\n".join(md_expressions("t", {"2": r}))
    assert "| jawOpen | 1.00 / +0.000 / nan |" in md
    assert "| eyeBlink_L | nan / +0.300 / 0.300 |" in md
