import json
import re

import numpy as np
import pytest

from pipeline.report import _ypr_deg, svg_plot, write_report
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


def _ticks_and_unit(svg: str):
    ticks = [  # the y axis's: right-aligned left of the plot
        (float(x), label)
        for x, label in re.findall(
            r'<text x="([\d.]+)" y="[\d.]+" font-size="10" '
            r'text-anchor="end">([^<]+)</text>',
            svg,
        )
    ]
    ticks = [(x, label) for x, label in ticks if x < 72]
    unit = re.findall(r'<text x="([\d.]+)" [^>]*transform="rotate\(-90[^>]*>([^<]+)</text>', svg)
    return ticks, unit


def test_the_unit_label_sits_beside_the_tick_labels_not_over_them():
    x = np.arange(5.0)
    svg = svg_plot(x, {"z": 1040.0 + x}, "t", "mm")
    ticks, unit = _ticks_and_unit(svg)
    assert [u for _, u in unit] == ["mm"]
    # 10 px text is at most ~6.5 px a character; the turned unit label is ~11 px wide.
    assert len(ticks) == 3
    assert min(x - 6.5 * len(label) for x, label in ticks) > float(unit[0][0]) + 6


def _track(n: int) -> dict:
    frames = []
    for i in range(n):
        f = {"index": i, "status": "lost" if i == 3 else "tracked", "time_s": i / 30.0}
        if f["status"] == "tracked":
            f |= {
                "R": head_rotation(0.05 * i, 0.0, 0.0).tolist(),
                "T": [0.01 * i, -0.02, 2.0 + 0.001 * i],
                "e": [0.1 * i, 0.0],
                "energies": {"after": {"e2d": 1.0, "e3d": 2.0}},
                "timing_ms": {"regress": 4000.0 if i == 0 else 10.0 + i, "refine": 7.0},
            }
        frames.append(f)
    run = {"recording": "r", "frames": n, "tracked": n - 1, "lost": 1, "no_face": 0}
    return {"expressions": ["jawOpen", "eyeBlink_L"], "identity": [], "frames": frames, "run": run}


def test_report_plots_each_translation_axis_and_the_times_without_the_start_up(tmp_path):
    (tmp_path / "track.json").write_text(json.dumps(_track(8)))
    page = write_report(tmp_path / "no-recording", tmp_path).read_text()
    charts = {
        re.search(r'font-weight="bold">([^<]+)<', c).group(1): c for c in page.split("<svg")[1:]
    }
    for axis in "xyz":
        assert f"Head translation {axis} (colour camera)" in charts
    z_ticks, _ = _ticks_and_unit(charts["Head translation z (colour camera)"])
    assert [float(t) for _, t in z_ticks] == pytest.approx([2000, 2003.5, 2007], abs=0.01)
    timing = next(c for t, c in charts.items() if t.startswith("Time per stage"))
    assert "frame 0, the start-up, took 4007 ms" in timing
    ticks, _ = _ticks_and_unit(timing)
    assert max(float(t) for _, t in ticks) == pytest.approx(17.0)  # 10 + 7: frame 0 left out


def test_the_expression_strip_keeps_the_colours(tmp_path, proc_model):
    """The colour crop of the strip is the frame as it looks (RGB in, a PNG that decodes to the
    same colours)."""
    import base64

    import cv2

    from pipeline.io import RecordingWriter
    from pipeline.report import expression_strip
    from recon.camera import PinholeCamera

    cam = PinholeCamera(100.0, 100.0, 31.5, 23.5, 64, 48)
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[..., 0] = 255  # red
    RecordingWriter(tmp_path / "rec", cam).write(0, rgb, np.full((48, 64), 1.0, np.float32))
    l68 = np.c_[np.linspace(22, 42, 68), np.linspace(14, 34, 68)]
    track = {
        "expressions": list(proc_model.expression_names),
        "identity": [0.0] * proc_model.n_id,
        "frames": [
            {
                "index": 0,
                "status": "tracked",
                "landmarks_2d": l68.tolist(),
                "e": [0.0] * proc_model.n_exp,
            }
        ],
    }
    html_ = expression_strip(tmp_path / "rec", track, proc_model, n=1)
    png = base64.b64decode(html_.split("base64,", 1)[1].split('"', 1)[0])
    bgr = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    top = bgr[: bgr.shape[1]]  # the first cell of the column: the colour crop
    assert top[..., 2].mean() > 200 and top[..., 0].mean() < 30
