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
    brow_separation,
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
    frowned[21, 0] -= 0.5  # and draws the inner points 0.5 and 1 px together
    frowned[22, 0] -= 1.5
    hr, hl, ur, ul, dr, dl, sep, narrow = brow_readings(img, lm, raised, frowned)
    assert hr == pytest.approx(0.1, abs=0.01) and hl == pytest.approx(0.1, abs=0.01)
    assert ur == pytest.approx(6 / 40) and ul == pytest.approx(6 / 40)
    assert dr == pytest.approx(1.5 / 40) and dl == pytest.approx(2 / 40)
    assert narrow == pytest.approx(1 / 40)
    # The bands run on past the inner landmarks (x 85 and 115) to pixels 90 and 110: their
    # ends (half-way to the skin) at x 90.5 and 109.5, 19 px apart, read from the midline.
    assert sep == pytest.approx(19 / 40, abs=0.2 / 40)
    # Eyes too close together to read.
    small = lm.copy()
    small[45] = small[36] + (8, 0)
    assert np.isnan(brow_readings(img, small, raised, frowned)[0])


def _inner_ends(right_end: int, left_end: int, glabella: int = 150):
    """Skin (150, the skin between the brows ``glabella``) with the right brow's band (60) from
    x 50 to ``right_end`` and the left's from ``left_end`` to 150, rows 44-48; the inner brow
    landmarks at x 85 and 115 on row 46, the outer eye corners 40 px apart."""
    img = np.full((140, 200), 150, np.uint8)
    img[30:62, 86:115] = glabella
    cv2.rectangle(img, (50, 44), (right_end, 48), 60, -1)
    cv2.rectangle(img, (left_end, 44), (150, 48), 60, -1)
    lm = np.zeros((68, 2))
    lm[36], lm[45] = (80, 80), (120, 80)
    lm[RIGHT_BROW] = np.stack([np.linspace(55, 85, 5), np.full(5, 46.0)], 1)
    lm[LEFT_BROW] = np.stack([np.linspace(115, 145, 5), np.full(5, 46.0)], 1)
    return img, lm


def test_the_brows_inner_ends_are_found_where_they_lie():
    # Each band starts where the grey crosses half-way between its pixel and the skin's next
    # to it (x 84.5 and 115.5 for bands ending on pixels 84 and 116): 31 px apart.
    img, lm = _inner_ends(84, 116)
    assert brow_separation(img, lm) == pytest.approx(31 / 40, abs=0.2 / 40)
    # Drawn together by 2 px each (a frown): 4 px nearer; apart by 3 px (with 1 px less on the
    # right, 2 more on the left): wider by 3.
    assert brow_separation(*_inner_ends(86, 114)) == pytest.approx(27 / 40, abs=0.2 / 40)
    assert brow_separation(*_inner_ends(83, 118)) == pytest.approx(34 / 40, abs=0.2 / 40)
    # Turned in the image (the eye axis at 30 deg): the same separation.
    c, s_ = np.cos(np.pi / 6), np.sin(np.pi / 6)
    M = np.array([[c, -s_, 100 * (1 - c) + 60 * s_], [s_, c, 60 * (1 - c) - 100 * s_]])
    turned = cv2.warpAffine(img, M, (200, 140), flags=cv2.INTER_LINEAR, borderValue=150)
    lm_t = lm @ M[:, :2].T + M[:, 2]
    assert brow_separation(turned, lm_t) == pytest.approx(31 / 40, abs=0.4 / 40)
    # Read through the frame's fitted landmarks: rest landmarks 8 px under the band (a raised
    # brow) see no band there, the fitted ones on it do.
    low = lm.copy()
    low[17:27, 1] += 8.0
    assert np.isnan(brow_readings(img, low, low, low)[6])
    assert brow_readings(img, low, low, low, lm)[6] == pytest.approx(31 / 40, abs=0.2 / 40)
    # Not asked for (tracker.read_frown_ends off): not read, the rest as it was.
    off = brow_readings(img, low, low, low, lm, with_separation=False)
    assert np.isnan(off[6]) and off[7] == brow_readings(img, low, low, low, lm)[7]
    # No contrast between the brows and the skin between them (a dark glabella, or no brows),
    # or a profile off the image: no separation.
    assert np.isnan(brow_separation(*_inner_ends(84, 116, glabella=62)))
    flat = np.full((140, 200), 150, np.uint8)
    assert np.isnan(brow_separation(flat, lm))
    assert np.isnan(brow_separation(img, lm + (0, -1000)))
    # Inner landmarks under 0.1 eye distances apart (3 px here): no midline to start from.
    close = lm.copy()
    close[21, 0], close[22, 0] = 98.5, 101.5
    assert np.isnan(brow_separation(img, close))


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


def test_frown_weights_from_the_heights():
    # Heights R, L; unit raise's moves; unit frown's moves (a quarter of the raise's); no
    # separation (nan), or readings without it: no reading from the inner ends.
    nan = float("nan")
    rest = [(0.0, 0.0, 0.16, 0.16, 0.04, 0.04, nan, 0.04)] * 40
    now = (-0.02, 0.03, 0.16, 0.16, 0.04, 0.04, nan, 0.04)  # the right brow half a unit down
    none = (None, None)
    assert frown_weights(now, rest, 30, 0.1) == ((pytest.approx(0.5), 0.0), none)  # left up
    got = frown_weights(now[:6], [r[:6] for r in rest], 30, 0.1)
    assert got == ((pytest.approx(0.5), 0.0), none)
    # Under the floor: 0; beyond a unit: 1.
    low = (-0.002, -0.06, 0.16, 0.16, 0.04, 0.04, nan, 0.04)
    assert frown_weights(low, rest, 30, 0.1) == ((0.0, 1.0), none)
    # The rest is the window's median: a face's own offset cancels, and brows raised in 15 of
    # 40 frames around do not move it.
    held = [(0.03, 0.03, 0.16, 0.16, 0.04, 0.04, nan, 0.04)] * 25 + [
        (0.2, 0.2, 0.16, 0.16, 0.04, 0.04, nan, 0.04)
    ] * 15
    got = frown_weights((0.01, 0.03, 0.16, 0.16, 0.04, 0.04, nan, 0.04), held, 30, 0.1)
    assert got == ((pytest.approx(0.5), 0.0), none)
    # Too few frames around, or no height now: no reading.
    assert frown_weights(now, rest[:29], 30, 0.1) == (none, none)
    assert frown_weights((nan, *now[1:]), rest, 30, 0.1) == ((None, 0.0), none)


def test_frown_weights_from_the_inner_ends_where_the_heights_agree():
    # Separation 0.8 eye distances at rest, a unit frown narrows it by 0.04.
    rest = [(0.0, 0.0, 0.16, 0.16, 0.04, 0.04, 0.80, 0.04)] * 20 + [
        (0.01, 0.01, 0.16, 0.16, 0.04, 0.04, 0.82, 0.04)
    ] * 21  # the median separation 0.82, height 0.01
    # Narrowed by half a unit, both brows 0.5 of a unit frown low: 0.5 from either.
    now = (-0.01, -0.01, 0.16, 0.16, 0.04, 0.04, 0.80, 0.04)
    half = (pytest.approx(0.5), pytest.approx(0.5))
    assert frown_weights(now, rest, 30, 0.1, 0.5, 0.05) == (half, half)
    # The left brow's height at its rest (under the height gate of 0.05 of a unit): 0 from
    # the inner ends there, whatever the separation says; with no gate, the separation's.
    at_rest = (-0.01, 0.009, 0.16, 0.16, 0.04, 0.04, 0.80, 0.04)
    assert frown_weights(at_rest, rest, 30, 0.1, 0.5, 0.05)[1] == (pytest.approx(0.5), 0.0)
    assert frown_weights(at_rest, rest, 30, 0.1, 0.5, -1.0)[1] == half
    # Wider than at rest: 0; narrowed by two units: 1; under the floor: 0.
    assert frown_weights((*now[:6], 0.85, 0.04), rest, 30, 0.1)[1] == (0.0, 0.0)
    assert frown_weights((*now[:6], 0.70, 0.04), rest, 30, 0.1)[1] == (1.0, 1.0)
    assert frown_weights((*now[:6], 0.818, 0.04), rest, 30, 0.1)[1] == (0.0, 0.0)
    # A brow without a height: None on that side from both.
    nan = float("nan")
    got = frown_weights((nan, *now[1:]), rest, 30, 0.1)
    assert got == ((None, pytest.approx(0.5)), (None, pytest.approx(0.5)))
    # Too few separations around, or a unit frown that does not narrow it: none from the ends.
    few = rest[:25] + [(0.01, 0.01, 0.16, 0.16, 0.04, 0.04, nan, 0.04)] * 16
    assert frown_weights(now, few, 30, 0.1)[1] == (None, None)
    assert frown_weights((*now[:7], 0.0), rest, 30, 0.1)[1] == (None, None)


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
    # With the inner ends' separation, the frown is read where the height agrees, whatever
    # the fit's: both brows half a unit low, the separation narrowed by a unit.
    sep = [(*b, 0.8, 0.04) for b in brows]
    sep[40] = (-0.02, -0.02, 0.15, 0.15, 0.04, 0.04, 0.76, 0.04)
    sep[41] = (-0.02, 0.0, 0.15, 0.15, 0.04, 0.04, 0.78, 0.04)  # the left at its rest height
    unseen[41][[3, 6]] = 0.0
    readings_sep = [(*eyes4, *b) for b in sep]
    ends = dataclasses.replace(tc, read_frown_ends=True)
    got = reread_brows(["tracked"] * n, [False] * n, unseen, readings_sep, names, ends)
    np.testing.assert_allclose(got[40], [0.3, 0, 0, 1.0, 0, 0, 1.0])
    np.testing.assert_allclose(got[41], [0.3, 0, 0, 0.5, 0, 0, 0])
    np.testing.assert_allclose(got[10], [0.3, 0, 0, 0, 0, 0, 0])
    # Off (the default): the heights alone, the fit's gate as before.
    assert not tc.read_frown_ends
    got = reread_brows(["tracked"] * n, [False] * n, unseen, readings_sep, names, tc)
    np.testing.assert_allclose(got[40], [0.3, 0, 0, 0.004, 0, 0, 0.5])
    np.testing.assert_allclose(got[41], [0.3, 0, 0, 0, 0, 0, 0])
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


def _track_performance(ict_model, seed: int, tracker_changes: dict):
    """An ICT performance render at 1.5 m (90 frames, seed ``seed``, yaw within 15 deg)
    tracked once, every frame ``tracked``: (its trajectory, the frame results, the config)."""
    from recon import synth
    from recon.config import Config, SynthConfig
    from recon.fitting import SubjectRig
    from recon.mediapipe_landmarks import landmark_tools
    from recon.tracker import TRACKED, TrackState, track_frame

    sc = SynthConfig(
        frames=90,
        distance_m=1.5,
        seed=seed,
        n_identity=ict_model.n_id,
        max_yaw_deg=15,
        expression_motion="performance",
    )
    scene, traj, it = synth.synthesize(ict_model, sc)
    cfg = Config()
    cfg = dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, **tracker_changes))
    source, evidence = landmark_tools(cfg.tracker)
    state, results = TrackState(SubjectRig(ict_model)), []
    for i, f in enumerate(it):
        state, res = track_frame(state, f.color, f.depth_m, scene.camera, None, cfg, i, source,
                                 evidence)  # fmt: skip
        assert res.status == TRACKED
        results.append(res)
    return traj, results, cfg


def test_the_tracker_reads_a_rendered_brow_raise(ict_model):
    """ICT render at 1.5 m with a performance (seed 11 raises both brows in frames 47-78, to
    0.72, and frowns nowhere): once tracked, the brows' raise read from their height follows
    the true one, reads 0 at rest, and the frown read from it stays near 0."""
    from recon.smoothing import reread_brows
    from recon.tracker import TRACKED

    traj, results, cfg = _track_performance(ict_model, 11, {"read_brows": True})
    names = list(ict_model.expression_names)
    up = [names.index(n) for n in ("browInnerUp_L", "browOuterUp_L", "browInnerUp_R")]
    down = [names.index(n) for n in ("browDown_L", "browDown_R")]
    true = traj.e[:, up].mean(axis=1)
    raised, rest = np.flatnonzero(true > 0.5), np.flatnonzero(true == 0)
    assert raised.min() > 47 and raised.max() < 78 and len(rest) > 50  # the recording
    assert all(r.eyes is not None and len(r.eyes) == 4 + N_READINGS for r in results)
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


def test_the_tracker_reads_a_rendered_frown(ict_model):
    """ICT render at 1.5 m with a performance (seed 0 frowns in frames 14-50, to 0.64, and
    raises the brows nowhere): once tracked, the frown read from the brows' inner ends follows
    the true one and reads ~0 at rest, where the refinement, which the face mesh hardly moves,
    reads almost nothing and the height alone gated by it reads little more."""
    from recon.tracker import TRACKED

    traj, results, cfg = _track_performance(ict_model, 0, {"read_frown_ends": True})
    names = list(ict_model.expression_names)
    down = [names.index(n) for n in ("browDown_L", "browDown_R")]
    true = traj.e[:, down].mean(axis=1)
    frown, rest = np.flatnonzero(true > 0.3), np.flatnonzero(true == 0)
    assert frown.min() >= 14 and frown.max() <= 50 and len(rest) > 40  # the recording
    raw = [np.asarray(r.params.e, np.float64) for r in results]
    eyes = [r.eyes for r in results]
    n = len(results)
    read = [reread_brows([TRACKED] * n, [False] * n, raw, e, names, cfg.tracker) for e in
            (eyes, [None if x is None else x[:10] for x in eyes])]  # fmt: skip
    g, h = (np.array(x)[:, down].mean(axis=1) for x in read)  # inner ends; the height alone
    # Reads 0.18 of 0.62 on average (one pass, the identity still adapting; the height alone
    # 0.14), 0.000 at rest, correlation 0.70 (the height alone 0.27).
    assert np.corrcoef(g, true)[0, 1] > 0.55
    assert np.corrcoef(g, true)[0, 1] > np.corrcoef(h, true)[0, 1] + 0.25
    assert g[frown].mean() > h[frown].mean() and g[frown].mean() > 0.12
    assert g[rest].mean() < 0.03 and g[rest].max() < 0.3, g[rest]
