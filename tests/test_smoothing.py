import dataclasses

import numpy as np
import pytest

from recon import face_model as fm
from recon.config import TrackerConfig
from recon.smoothing import (
    expression_sigmas,
    finish_expressions,
    read_smiles,
    reread_blinks,
    rest_weights,
    smooth_expressions,
    smooth_track,
    tracked_runs,
)


def test_runs_end_at_a_lost_frame_and_at_a_restart():
    statuses = ["tracked", "tracked", "lost", "tracked", "tracked", "tracked", "no_face"]
    restarted = [True, False, False, True, False, True, False]
    runs = tracked_runs(statuses, restarted)
    assert [r.tolist() for r in runs] == [[0, 1], [3, 4], [5]]


def test_a_one_frame_pulse_spreads_as_the_gaussian_without_delay():
    t = np.arange(21) / 30.0
    E = np.zeros((21, 2))
    E[10, 0] = 1.0
    E[:, 1] = 0.4
    out = smooth_expressions(t, E, [np.arange(21)], 1 / 30.0)
    w = np.exp(-0.5 * np.arange(-4, 5) ** 2)  # sigma = one frame, cut at 4 sigma
    np.testing.assert_allclose(out[6:15, 0], w / w.sum(), atol=1e-9)
    assert int(np.argmax(out[:, 0])) == 10  # centred: the peak stays on its frame
    assert np.all(out[:6, 0] == 0) and np.all(out[15:, 0] == 0)
    np.testing.assert_allclose(out[:, 1], 0.4)  # a constant is kept, ends included
    assert out.min() >= 0 and out.max() <= 1


def test_frames_outside_the_runs_and_other_runs_are_not_mixed():
    t = np.arange(6) / 30.0
    E = np.array([[0.0], [0.0], [0.9], [1.0], [1.0], [1.0]])
    out = smooth_expressions(t, E, [np.arange(2), np.arange(3, 6)], 1 / 30.0)
    np.testing.assert_allclose(out[:2], 0.0)  # run 1 never sees the 1s of run 2
    np.testing.assert_allclose(out[3:], 1.0)
    assert out[2, 0] == 0.9  # in no run: as it was
    np.testing.assert_array_equal(smooth_expressions(t, E, [np.arange(6)], 0.0), E)


def test_the_gaussian_is_in_seconds_not_frames():
    E = np.zeros((11, 1))
    E[5] = 1.0
    at30 = smooth_expressions(np.arange(11) / 30.0, E, [np.arange(11)], 1 / 30.0)
    at15 = smooth_expressions(np.arange(11) / 15.0, E, [np.arange(11)], 2 / 30.0)
    np.testing.assert_allclose(at30, at15)  # the same sigma in frames either way


def test_untracked_frames_get_none_and_bad_times_are_refused():
    out = smooth_track(
        [0.0, 0.1, 0.2], ["tracked", "lost", "tracked"], [True, False, True],
        [np.array([0.5]), None, np.array([0.2])], 0.05,
    )  # fmt: skip
    assert out[1] is None
    np.testing.assert_allclose(out[0], [0.5])
    np.testing.assert_allclose(out[2], [0.2])
    with pytest.raises(ValueError, match="increase"):
        smooth_expressions(np.array([0.0, 0.0]), np.zeros((2, 1)), [np.arange(2)], 0.1)
    with pytest.raises(ValueError, match="frame times"):
        smooth_expressions(np.zeros(3), np.zeros((2, 1)), [], 0.1)


def test_each_weight_is_smoothed_with_its_own_width():
    t = np.arange(21) / 30.0
    E = np.zeros((21, 3))
    E[10] = 1.0
    out = smooth_expressions(t, E, [np.arange(21)], np.array([1 / 30.0, 0.0, 4 / 30.0]))
    np.testing.assert_allclose(
        out[:, [0]], smooth_expressions(t, E[:, [0]], [np.arange(21)], 1 / 30)
    )
    np.testing.assert_array_equal(out[:, 1], E[:, 1])  # width 0: as it was
    wide = smooth_expressions(t, E[:, [2]], [np.arange(21)], 4 / 30.0)
    np.testing.assert_allclose(out[:, [2]], wide)
    assert out[10, 2] < out[10, 0] / 2  # the wider Gaussian spreads the pulse further
    with pytest.raises(ValueError, match="one per weight"):
        smooth_expressions(t, E, [np.arange(21)], np.array([0.1, 0.1]))
    # No tracked frame: nothing to smooth, whatever the widths.
    assert smooth_track([0.0, 0.1], ["lost", "no_face"], [False, False], [None, None],
                        np.array([0.1, 0.2])) == [None, None]  # fmt: skip


def test_held_weights_get_the_held_width():
    tc = TrackerConfig(expression_smoothing_s=0.03, expression_smoothing_held_s=0.2)
    names = ("jawOpen", "mouthSmile_L", "eyeBlink_R", "browDown_L", "cheekPuff_L", "mouthLeft")
    np.testing.assert_allclose(expression_sigmas(names, tc), [0.03, 0.2, 0.03, 0.2, 0.03, 0.2])
    assert set(fm.HELD_WEIGHTS) < set(fm.PERFORMANCE_WEIGHTS)


def test_blinks_are_read_again_against_the_eyes_look_around_them():
    """An open eye whose readings climb from 0.3 to 0.5 as the head turns, closed (a fifth of
    its look) on frames 60-63: against the frames around it the closed frames read about
    (1 - 0.2 - floor) / (1 - floor - ceiling) = 1 (the window's median holds the four closed
    frames too, a hair under the open look) and the open ones 0."""
    names = ["jawOpen", "eyeBlink_L", "eyeBlink_R"]
    tc = TrackerConfig()  # window 45, 8 frames at least, floor 0.3, ceiling 0.2
    n = 90
    look = np.linspace(0.3, 0.5, n)
    look[60:64] *= 0.2
    eyes = [(x, x, x, x) for x in look]
    E = [np.array([0.5, 0.0, 0.0]) for _ in range(n)]
    statuses, restarted = ["tracked"] * n, [True] + [False] * (n - 1)
    out = np.array(reread_blinks(statuses, restarted, E, eyes, names, tc))
    np.testing.assert_allclose(out[60:64, 1:], 1.0, atol=0.01)
    assert np.all(np.delete(out[:, 1:], np.s_[60:64], axis=0) == 0.0)
    np.testing.assert_allclose(out[:, 0], 0.5)  # the other weights as they were
    # A frame without a reading, or with a window of too few, keeps its tracked weights; a
    # restart cuts the window; nothing changes with the re-read off.
    eyes[30] = None
    E[30] = np.array([0.5, 0.7, 0.6])
    statuses[70:74] = ["lost"] * 4
    restarted[74] = True
    E[80] = np.array([0.5, 0.9, 0.9])
    out = reread_blinks(statuses, restarted, E, eyes, names, tc)
    np.testing.assert_allclose(out[30], [0.5, 0.7, 0.6])
    assert out[80][1] == 0.0  # 16 frames after the restart: 15 others, enough
    short = list(restarted)
    short[84] = True  # frames 84-89: 5 others each, fewer than 8
    out = reread_blinks(statuses, short, E, eyes, names, tc)
    assert all(out[i][1] == E[i][1] for i in range(84, 90))
    off = reread_blinks(statuses, restarted, E, eyes, names, TrackerConfig(blink_reread=False))
    assert all(np.array_equal(a, b) for a, b in zip(off, E, strict=True))
    with pytest.raises(ValueError, match="one of each per frame"):
        reread_blinks(statuses, restarted, E, eyes[:-1], names, tc)


def test_the_smile_is_read_from_the_mouth_at_rest():
    """A face whose mouth at rest reads a smile of 0.10 / 0.05 (left / right) all through the
    recording, smiling 0.6 more on frames 100-139: against the low quantile of the frames
    around it the rest reads 0 and the smile 0.6; the other weights stay as they were, a frame
    without weights stays None, a run too short for a rest keeps its smile, and nothing changes
    with ``rest_smiles`` off. The documented cost: a smile held through the whole window is
    taken for the rest."""
    names = ["jawOpen", "mouthSmile_L", "mouthSmile_R"]
    tc = TrackerConfig(rest_mouth=False)  # the jaw's rest: the next test
    assert tc.rest_smiles and tc.smile_window == 151 and tc.smile_min_frames == 30
    n = 200
    E = [np.array([0.3, 0.10, 0.05]) for _ in range(n)]
    for i in range(100, 140):
        E[i] = E[i] + [0.0, 0.6, 0.6]
    statuses, restarted = ["tracked"] * n, [True] + [False] * (n - 1)
    statuses[50], E[50] = "lost", None
    out = rest_weights(statuses, restarted, E, names, tc)
    assert out[50] is None
    ok = [i for i in range(n) if i != 50]
    got = np.array([out[i] for i in ok])
    np.testing.assert_allclose(got[:, 0], 0.3)
    smiling = np.isin(ok, np.arange(100, 140))
    np.testing.assert_allclose(got[smiling, 1:], 0.6, atol=1e-9)
    np.testing.assert_allclose(got[~smiling, 1:], 0.0, atol=1e-9)
    short = list(restarted)
    short[180] = True  # frames 180-199: 19 others each, fewer than 30
    out = rest_weights(statuses, short, E, names, tc)
    assert all(np.array_equal(out[i], E[i]) for i in range(180, 200))
    off = rest_weights(statuses, restarted, E, names, dataclasses.replace(tc, rest_smiles=False))
    same = [(a is None and b is None) or np.array_equal(a, b) for a, b in zip(off, E, strict=True)]
    assert all(same)
    held = [np.array([0.3, 0.7, 0.7]) for _ in range(n)]
    out = rest_weights(["tracked"] * n, [True] + [False] * (n - 1), held, names, tc)
    np.testing.assert_allclose(np.array(out)[:, 1:], 0.0)


def test_the_jaw_and_the_mouths_side_are_read_from_their_rest():
    """A face whose shut mouth reads ``jawOpen`` 0.06 and ``mouthLeft`` 0.04 all through the
    recording, the jaw opened 0.5 more on frames 60-89: from their rest the jaw reads 0.5 there
    and 0 elsewhere, the side 0; the smile and the pucker are left alone here, and nothing
    changes with ``rest_mouth`` off. ``facerecon run``'s finishing takes both rests."""
    names = ["jawOpen", "mouthLeft", "mouthRight", "mouthPucker", "mouthSmile_L"]
    assert TrackerConfig().rest_mouth
    assert set(fm.MOUTH_REST_WEIGHTS) == {"jawOpen", "mouthLeft", "mouthRight"}
    tc = TrackerConfig(rest_smiles=False)  # the smile's rest: the test above
    n = 200
    E = [np.array([0.06, 0.04, 0.0, 0.2, 0.1]) for _ in range(n)]
    for i in range(60, 90):
        E[i] = E[i] + [0.5, 0.0, 0.0, 0.0, 0.0]
    statuses, restarted = ["tracked"] * n, [True] + [False] * (n - 1)
    got = np.array(rest_weights(statuses, restarted, E, names, tc))
    opened = np.isin(np.arange(n), np.arange(60, 90))
    np.testing.assert_allclose(got[opened, 0], 0.5, atol=1e-9)
    np.testing.assert_allclose(got[~opened, 0], 0.0, atol=1e-9)
    np.testing.assert_allclose(got[:, 1:3], 0.0, atol=1e-9)
    np.testing.assert_allclose(got[:, 3:], [[0.2, 0.1]] * n)
    off = rest_weights(statuses, restarted, E, names, dataclasses.replace(tc, rest_mouth=False))
    assert all(np.array_equal(a, b) for a, b in zip(off, E, strict=True))
    # Without those weights in the model: as given.
    few = rest_weights(statuses, restarted, [e[3:] for e in E], names[3:], tc)
    assert all(np.array_equal(a, b[3:]) for a, b in zip(few, E, strict=True))
    # The run's finishing: both rests (no eye readings, so blinks and brows stay as given).
    fin = finish_expressions(
        [i / 30 for i in range(n)], statuses, restarted, E, [None] * n, names, TrackerConfig()
    )
    fin = np.array(fin)
    far = (np.arange(n) < 50) | (np.arange(n) >= 100)  # clear of the smoothed opening's edges
    assert np.all(fin[far, 0] < 0.02) and np.all(fin[:, 4] < 0.02)
    assert np.all(fin[70:80, 0] > 0.4)


def test_the_image_raises_the_smile_only_where_the_fit_sees_one():
    """The image's smile readings (0.1 at rest all through, 0.7 on frames 100-139 and 60-79)
    less their rest raise the smile to 0.6 where the fit reads one (0.3 on frames 100-139),
    not where it reads less than ``smile_photo_gate`` (0.05 on frames 60-79) nor at rest; a
    fit above the image keeps its own (0.8 on frame 120); a frame without a reading keeps
    its smile; the other weights are untouched; ``finish_expressions`` raises it only with
    ``read_smiles`` and readings."""
    names = ["jawOpen", "mouthSmile_L", "mouthSmile_R"]
    tc = TrackerConfig(read_smiles=True)
    assert tc.smile_photo_gate == 0.1
    n = 200
    E = [np.array([0.2, 0.0, 0.0]) for _ in range(n)]
    for i in range(100, 140):
        E[i] = np.array([0.2, 0.3, 0.3])
    for i in range(60, 80):
        E[i] = np.array([0.2, 0.05, 0.05])
    E[120] = np.array([0.2, 0.8, 0.8])
    smiles = np.full(n, 0.1)
    smiles[100:140] = smiles[60:80] = 0.7
    smiles[130] = np.nan
    statuses, restarted = ["tracked"] * n, [True] + [False] * (n - 1)
    out = np.array(read_smiles(statuses, restarted, E, smiles, names, tc))
    np.testing.assert_allclose(out[:, 0], 0.2)
    raised = [i for i in range(100, 140) if i not in (120, 130)]
    np.testing.assert_allclose(out[raised, 1:], 0.6, atol=1e-9)
    np.testing.assert_allclose(out[120, 1:], 0.8)
    np.testing.assert_allclose(out[130, 1:], 0.3)
    np.testing.assert_allclose(out[60:80, 1:], 0.05)
    np.testing.assert_allclose(out[:60, 1:], 0.0)
    off = TrackerConfig(rest_smiles=False, rest_mouth=False)
    args = ([i / 30 for i in range(n)], statuses, restarted, E, [None] * n, names)
    plain = finish_expressions(*args, off)
    same = finish_expressions(*args, off, smiles)
    assert all(np.array_equal(a, b) for a, b in zip(plain, same, strict=True))
    on = dataclasses.replace(off, read_smiles=True)
    assert all(
        np.array_equal(a, b) for a, b in zip(plain, finish_expressions(*args, on), strict=True)
    )
    with_read = np.array(finish_expressions(*args, on, smiles))
    assert with_read[110, 1] > 0.55 > np.array(plain)[110, 1]
