import numpy as np
import pytest

from pipeline.report import _ypr_deg, svg_plot
from pipeline.viz import LANDMARK_CONNECTIONS
from recon.geometry import head_rotation


@pytest.mark.parametrize("ypr", [(0, 0, 0), (30, -10, 5), (-45, 20, -15)])
def test_yaw_pitch_roll_round_trip(ypr):
    R = head_rotation(*np.radians(ypr))
    np.testing.assert_allclose(_ypr_deg(R), ypr, atol=1e-9)


def test_svg_plot_breaks_lines_at_gaps_and_shades_bad_frames():
    x = np.arange(10.0)
    y = np.sin(x)
    y[4] = np.nan
    bad = np.zeros(10, bool)
    bad[[4, 7]] = True
    svg = svg_plot(x, {"a": y, "b": 2 * y}, "t", "u", bad)
    assert svg.startswith("<svg") and svg.endswith("</svg>")
    assert svg.count("<polyline") == 4  # two series, each split by the gap
    assert svg.count('fill="#f4b6b6"') == 2


def test_landmark_connections_outline_the_68_points():
    pts = {p for c in LANDMARK_CONNECTIONS for p in c}
    assert pts == set(range(68))
    assert (36, 41) not in LANDMARK_CONNECTIONS and (41, 36) in LANDMARK_CONNECTIONS  # eyes closed
    assert len(LANDMARK_CONNECTIONS) == 16 + 4 + 4 + 3 + 4 + 6 + 6 + 12 + 8
