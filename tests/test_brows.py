import dataclasses

import cv2
import numpy as np
import pytest

from recon.brows import (
    LEFT_BROW,
    N_READINGS,
    RIGHT_BROW,
    brow_height,
    brow_readings,
    brow_weights,
    frown_weights,
)
from recon.config import TrackerConfig
from recon.smoothing import reread_brows


def _face(band_y: float, scale: float = 40.0):
    """Skin (150) with two dark brow bands (60) 5 px thick centred on row ``band_y``; the
    brows' rest landmarks on row 50, the outer eye corners 40 px apart on row 80."""
    img = np.full((140, 200), 150, np.uint8)
    for x0 in (50, 110):
        cv2.rectangle(img, (x0, int(round(band_y - 2))), (x0 + 40, int(round(band_y + 2))), 60, -1)
    lm = np.zeros((68, 2))
    lm[36], lm[45] = (80, 80), (80 + scale, 80)
    lm[RIGHT_BROW] = np.stack([np.linspace(55, 85, 5), np.full(5, 50.0)], 1)
    lm[LEFT_BROW] = np.stack([np.linspace(115, 145, 5), np.full(5, 50.0)], 1)
    return img, lm


def test_the_brow_band_is_found_where_it_lies():
    for band_y, want in ((50, 0.0), (46, 4 / 40), (53, -3 / 40)):
        img, lm = _face(band_y)
        up = np.array([0.0, -1.0])
        h, c = brow_height(img, lm[RIGHT_BROW], up, 40.0, 0.25)
        assert h == pytest.approx(want, abs=0.3 / 40), band_y
        assert c > 1.0  # 150 over 60
    # No band to see: no height.
    flat = np.full((140, 200), 150, np.uint8)
    r = brow_readings(flat, lm, lm, lm)
    assert len(r) == N_READINGS and np.isnan(r[0]) and np.isnan(r[1])
    # Off the image: no height either.
    assert np.isnan(brow_height(img, lm[RIGHT_BROW] + 1000, up, 40.0, 0.25)[0])
    # Something darker than the brow coming into the span from below (the eye) is no band:
    # the brow is still found; without the brow, nothing is.
    img, lm = _face(46)
    img[57:70] = 20
    assert brow_height(img, lm[RIGHT_BROW], up, 40.0, 0.25)[0] == pytest.approx(0.1, abs=0.01)
    img[40:57] = 150
    assert np.isnan(brow_readings(img, lm, lm, lm)[0])


def test_brow_readings_give_the_unit_moves():
    img, lm = _face(46)
    raised = lm.copy()
    raised[17:27, 1] -= 6.0  # a unit raise lifts the brow landmarks by 6 px
    frowned = lm.copy()
    frowned[17:22, 1] += 1.5  # a unit frown lowers them by 1.5 px (the right), 2 px (the left)
    frowned[22:27, 1] += 2.0
    hr, hl, ur, ul, dr, dl = brow_readings(img, lm, raised, frowned)
    assert hr == pytest.approx(0.1, abs=0.01) and hl == pytest.approx(0.1, abs=0.01)
    assert ur == pytest.approx(6 / 40) and ul == pytest.approx(6 / 40)
    assert dr == pytest.approx(1.5 / 40) and dl == pytest.approx(2 / 40)
    # Eyes too close together to read.
    small = lm.copy()
    small[45] = small[36] + (8, 0)
    assert np.isnan(brow_readings(img, small, raised, frowned)[0])


def test_brow_weights_against_the_tracks_rest():
    rest = [(0.0, 0.0, 0.15, 0.15)] * 40
    now = (0.075, -0.025, 0.15, 0.15)  # the right brow raised by half a unit, the left lowered
    assert brow_weights(now, rest, 30, 0.1) == (pytest.approx(0.5), 0.0)
    # Under the floor: 0; beyond a unit: 1.
    assert brow_weights((0.01, 0.2, 0.15, 0.15), rest, 30, 0.1) == (0.0, 1.0)
    # The rest is the median of the frames around, so a face's own offset cancels.
    shifted = [(0.03, 0.03, 0.15, 0.15)] * 30 + [(0.2, 0.2, 0.15, 0.15)] * 10
    assert brow_weights((0.105, 0.03, 0.15, 0.15), shifted, 30, 0.1) == (pytest.approx(0.5), 0.0)
    # The rest is the window's lower quartile: brows raised in 25 of 40 frames around are
    # still read against the 15 at rest.
    held = [(0.0, 0.0, 0.15, 0.15)] * 15 + [(0.075, 0.075, 0.15, 0.15)] * 25
    assert brow_weights(now, held, 30, 0.1) == (pytest.approx(0.5), 0.0)
    # Too few frames around, or no height now: no reading.
    assert brow_weights(now, rest[:29], 30, 0.1) == (None, None)
    nan = float("nan")
    assert brow_weights((nan, 0.0, 0.15, 0.15), rest, 30, 0.1) == (None, 0.0)


def test_frown_weights_against_the_tracks_rest():
    # Heights R, L; unit raise's moves; unit frown's moves (a quarter of the raise's).
    rest = [(0.0, 0.0, 0.16, 0.16, 0.04, 0.04)] * 40
    now = (-0.02, 0.03, 0.16, 0.16, 0.04, 0.04)  # the right brow half a unit frown down
    assert frown_weights(now, rest, 30, 0.1) == (pytest.approx(0.5), 0.0)  # the left is up
    # Under the floor: 0; beyond a unit: 1.
    assert frown_weights((-0.002, -0.06, 0.16, 0.16, 0.04, 0.04), rest, 30, 0.1) == (0.0, 1.0)
    # The rest is the window's median: a face's own offset cancels, and brows raised in 15 of
    # 40 frames around do not move it.
    held = [(0.03, 0.03, 0.16, 0.16, 0.04, 0.04)] * 25 + [(0.2, 0.2, 0.16, 0.16, 0.04, 0.04)] * 15
    assert frown_weights((0.01, 0.03, 0.16, 0.16, 0.04, 0.04), held, 30, 0.1) == (
        pytest.approx(0.5),
        0.0,
    )
    # Too few frames around, or no height now: no reading.
    assert frown_weights(now, rest[:29], 30, 0.1) == (None, None)
    nan = float("nan")
    assert frown_weights((nan, 0.0, 0.16, 0.16, 0.04, 0.04), rest, 30, 0.1) == (None, 0.0)


def test_reread_brows_sets_the_raises_and_the_frowns_the_fit_sees():
    names = [
        "jawOpen", "browInnerUp_R", "browOuterUp_R", "browDown_R",
        "browInnerUp_L", "browOuterUp_L", "browDown_L",
    ]  # fmt: skip
    n = 60
    e = [np.array([0.3, 0.2, 0.2, 0.1, 0.2, 0.2, 0.1]) for _ in range(n)]
    eyes4 = (0.5, 0.5, 0.3, 0.3)
    brows = [(0.0, 0.0, 0.15, 0.15, 0.04, 0.04)] * n
    brows[30] = (0.075, 0.15, 0.15, 0.15, 0.04, 0.04)
    brows[40] = (-0.02, -0.06, 0.15, 0.15, 0.04, 0.04)  # both frowning: half a unit, beyond one
    readings = [(*eyes4, *b) for b in brows]
    tc = TrackerConfig(read_brows=True)
    assert tc.read_frowns
    out = reread_brows(["tracked"] * n, [False] * n, e, readings, names, tc)
    np.testing.assert_allclose(out[30], [0.3, 0.5, 0.5, 0, 1.0, 1.0, 0])
    np.testing.assert_allclose(out[40], [0.3, 0, 0, 0.5, 0, 0, 1.0])
    np.testing.assert_allclose(out[10], [0.3, 0, 0, 0, 0, 0, 0])  # at rest: 0
    # A frown the fit does not see (under brow_fit_gate) stays as refined.
    unseen = [x.copy() for x in e]
    unseen[40][3] = 0.004
    got = reread_brows(["tracked"] * n, [False] * n, unseen, readings, names, tc)
    np.testing.assert_allclose(got[40], [0.3, 0, 0, 0.004, 0, 0, 1.0])
    # Frowns not read: as refined.
    no_frowns = dataclasses.replace(tc, read_frowns=False)
    got = reread_brows(["tracked"] * n, [False] * n, e, readings, names, no_frowns)
    np.testing.assert_allclose(got[30], [0.3, 0.5, 0.5, 0.1, 1.0, 1.0, 0.1])
    np.testing.assert_allclose(got[10], [0.3, 0, 0, 0.1, 0, 0, 0.1])
    # A raise the fit does not see (its mean under brow_fit_gate) is no raise.
    seen = [x.copy() for x in e]
    seen[30][[1, 2]] = (0.008, 0.0)  # the right brow's refined raise 0.004
    got = reread_brows(["tracked"] * n, [False] * n, seen, readings, names, tc)
    np.testing.assert_allclose(got[30], [0.3, 0, 0, 0, 1.0, 1.0, 0])
    seen[30][[1, 2]] = (0.01, 0.0)  # 0.005
    got = reread_brows(["tracked"] * n, [False] * n, seen, readings, names, tc)
    np.testing.assert_allclose(got[30], out[30])
    # Older tracks (eye readings only), readings off, or no brow weights: as tracked.
    same = reread_brows(["tracked"] * n, [False] * n, e, [eyes4] * n, names, tc)
    np.testing.assert_array_equal(np.array(same), np.array(e))
    off = dataclasses.replace(tc, read_brows=False)
    same = reread_brows(["tracked"] * n, [False] * n, e, readings, names, off)
    np.testing.assert_array_equal(np.array(same), np.array(e))
    same = reread_brows(["tracked"] * n, [False] * n, e, readings, ["a"] * 7, tc)
    np.testing.assert_array_equal(np.array(same), np.array(e))
    # A frame not tracked keeps None, and splits the runs: a run under brow_min_frames
    # frames is left as tracked.
    st = ["tracked"] * n
    st[20] = "lost"
    e20 = list(e)
    e20[20] = None
    got = reread_brows(st, [False] * n, e20, readings, names, tc)
    assert got[20] is None
    np.testing.assert_array_equal(got[5], e[5])  # 20 frames in its run
    np.testing.assert_allclose(got[30], out[30])  # 39 in its


def test_the_tracker_reads_a_rendered_brow_raise(ict_model):
    """ICT render at 1.5 m with a performance (seed 11 raises both brows in frames 47-78, to
    0.72, and frowns nowhere): once tracked, the brows' raise read from their height follows
    the true one, reads 0 at rest, and the frown read from it stays near 0."""
    from recon import synth
    from recon.config import Config, SynthConfig
    from recon.fitting import SubjectRig
    from recon.mediapipe_landmarks import landmark_tools
    from recon.smoothing import reread_brows
    from recon.tracker import TRACKED, TrackState, track_frame

    sc = SynthConfig(
        frames=90,
        distance_m=1.5,
        seed=11,
        n_identity=ict_model.n_id,
        max_yaw_deg=15,
        expression_motion="performance",
    )
    scene, traj, it = synth.synthesize(ict_model, sc)
    names = list(ict_model.expression_names)
    up = [names.index(n) for n in ("browInnerUp_L", "browOuterUp_L", "browInnerUp_R")]
    down = [names.index(n) for n in ("browDown_L", "browDown_R")]
    true = traj.e[:, up].mean(axis=1)
    raised, rest = np.flatnonzero(true > 0.5), np.flatnonzero(true == 0)
    assert raised.min() > 47 and raised.max() < 78 and len(rest) > 50  # the recording
    cfg = Config()
    cfg = dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, read_brows=True))
    source, evidence = landmark_tools(cfg.tracker)
    state, results = TrackState(SubjectRig(ict_model)), []
    for i, f in enumerate(it):
        state, res = track_frame(state, f.color, f.depth_m, scene.camera, None, cfg, i, source,
                                 evidence)  # fmt: skip
        assert res.status == TRACKED
        assert res.eyes is not None and len(res.eyes) == 4 + N_READINGS
        results.append(res)
    raw = [np.asarray(r.params.e, np.float64) for r in results]
    n = len(results)
    got = reread_brows(
        [TRACKED] * n, [False] * n, raw, [r.eyes for r in results], names, cfg.tracker
    )
    g = np.array(got)[:, up].mean(axis=1)
    r = np.array(raw)[:, up].mean(axis=1)  # the refinement's own reading
    # Reads 0.56 of 0.71 on average (one pass, the identity still adapting), the refinement
    # 0.31; 0 at rest; correlation 0.99.
    assert np.abs(g[raised] - true[raised]).mean() < 0.25, g[raised]
    assert np.abs(g[raised] - true[raised]).mean() < np.abs(r[raised] - true[raised]).mean() - 0.1
    assert g[rest].mean() < 0.03 and g[rest].max() < 0.3, g[rest]
    assert np.corrcoef(g, true)[0, 1] > 0.85
    assert (traj.e[:, down] == 0).all()  # no frown in this performance
    assert np.array(got)[:, down].mean() < 0.03 and np.array(got)[:, down].max() < 0.3
    for a, r in zip(got, raw, strict=True):
        others = [j for j in range(len(names)) if j not in up + down]
        others = [j for j in others if "browOuterUp" not in names[j]]
        others = [j for j in others if "browInnerUp" not in names[j]]
        np.testing.assert_array_equal(a[others], r[others])
