import cv2
import numpy as np
import pytest

from recon.eyes import (
    LEFT_EYE,
    RIGHT_EYE,
    blink_weight,
    blink_weights,
    eye_contrast,
    eye_readings,
    eye_texture,
)


def _eye_landmarks(cx: float, cy: float, w: float) -> np.ndarray:
    """iBUG order: corner, two upper-lid points, corner, two lower-lid points."""
    h = 0.35 * w
    return np.array(
        [
            [cx - w / 2, cy],
            [cx - w / 6, cy - h / 2],
            [cx + w / 6, cy - h / 2],
            [cx + w / 2, cy],
            [cx + w / 6, cy + h / 2],
            [cx - w / 6, cy + h / 2],
        ]
    )


def _face(open_eye: bool, w: float = 12.0) -> tuple[np.ndarray, np.ndarray]:
    img = np.full((120, 160), 150, np.uint8)  # skin
    lm = np.zeros((68, 2))
    lm[RIGHT_EYE] = _eye_landmarks(60, 60, w)
    lm[LEFT_EYE] = _eye_landmarks(100, 60, w)
    if open_eye:
        for c in (60, 100):
            cv2.ellipse(img, (c, 60), (int(w / 2), int(0.2 * w)), 0, 0, 360, 235, -1)  # sclera
            cv2.circle(img, (c, 60), int(0.2 * w), 40, -1)  # iris
    return img, lm


def test_open_eye_has_contrast_a_closed_one_none():
    img, lm = _face(True)
    c_open = eye_contrast(img, lm[RIGHT_EYE])
    assert c_open > 0.3
    shut, _ = _face(False)
    assert eye_contrast(shut, lm[RIGHT_EYE]) == pytest.approx(0.0, abs=1e-6)
    assert np.isnan(eye_contrast(img, lm[RIGHT_EYE] * 0.1))  # under 3 px wide
    assert np.isnan(eye_contrast(img, lm[RIGHT_EYE] + 1000))  # outside the image
    r, left, tr, tl = eye_readings(img, lm)
    assert r == pytest.approx(left, rel=1e-6) and r == pytest.approx(c_open)
    assert tr == pytest.approx(tl, rel=1e-6) and tr == pytest.approx(
        eye_texture(img, lm[RIGHT_EYE])
    )


def test_eye_texture_is_the_openings_spread_over_the_skin():
    img, lm = _face(True)
    assert eye_texture(img, lm[RIGHT_EYE]) > 0.3  # sclera (235) and iris (40) over skin (150)
    shut, _ = _face(False)
    assert eye_texture(shut, lm[RIGHT_EYE]) == pytest.approx(0.0, abs=1e-6)
    # Uniform inside but unlike the skin: contrast without texture.
    flat = shut.copy()
    cv2.ellipse(flat, (60, 60), (6, 2), 0, 0, 360, 60, -1)
    assert eye_texture(flat, lm[RIGHT_EYE]) < 0.5 * eye_texture(img, lm[RIGHT_EYE])
    assert np.isnan(eye_texture(img, lm[RIGHT_EYE] * 0.1))


def test_blink_weight_against_the_tracks_open_eye():
    assert blink_weight(0.5, [0.5] * 7, 8, 0.25, 0.2) is None  # too few frames yet
    assert blink_weight(float("nan"), [0.5] * 8, 8, 0.25, 0.2) is None
    assert blink_weight(0.5, [0.5] * 8, 8, 0.25, 0.2) == 0.0  # as open as usual
    assert blink_weight(0.45, [0.5] * 8, 8, 0.25, 0.2) == 0.0  # wobble under the floor
    assert blink_weight(0.0, [0.5] * 8, 8, 0.25, 0.2) == 1.0
    assert blink_weight(0.05, [0.5] * 8, 8, 0.25, 0.2) == 1.0  # within the ceiling
    half = 1 - (0.25 + 0.5 * (1 - 0.25 - 0.2))  # contrast share that reads 0.5
    assert blink_weight(half * 0.5, [0.5] * 8, 8, 0.25, 0.2) == pytest.approx(0.5)


def test_reader_sees_a_blink_in_a_sequence():
    open_img, lm = _face(True)
    shut, _ = _face(False)
    seq = [open_img] * 10 + [shut, shut] + [open_img] * 3
    history, w = [], []  # the track's readings, as the tracker keeps them (window 20)
    for img in seq:
        now = eye_readings(img, lm)
        w.append(blink_weights(now, history, 5, 0.25, 0.2))
        history = (history + [now])[-20:]
    assert w[0] == (None, None)
    assert all(x == (0.0, 0.0) for x in w[5:10])
    assert w[10] == (1.0, 1.0) and w[11] == (1.0, 1.0)
    assert w[14] == (0.0, 0.0)  # the blink does not move the open eye's median


def test_blink_weights_average_the_two_cues_per_eye():
    hist = [(0.5, 0.4, 0.2, 0.3)] * 8
    # Right eye: contrast at the open level (0), texture gone (1): 0.5. Left: both gone: 1.
    assert blink_weights((0.5, 0.0, 0.0, 0.0), hist, 8, 0.25, 0.2) == (0.5, 1.0)
    assert blink_weights((0.5, 0.4, 0.2, 0.3), hist[:7], 8, 0.25, 0.2) == (None, None)
    # A cue with no reading (an eye outside the image) gives that eye none.
    nan = float("nan")
    assert blink_weights((nan, 0.4, nan, 0.3), hist, 8, 0.25, 0.2) == (None, 0.0)


def test_the_tracker_reads_a_rendered_blink(ict_model):
    """ICT render at 1.5 m with a performance (seed 4 blinks at frames 26-28): the tracked
    eyeBlink weights rise in the blink and stay at 0 with the eyes open."""
    import dataclasses

    from recon import synth
    from recon.config import Config, SynthConfig
    from recon.fitting import SubjectRig
    from recon.mediapipe_landmarks import landmark_tools
    from recon.smoothing import reread_blinks
    from recon.tracker import TRACKED, TrackState, track_frame

    sc = SynthConfig(
        frames=36,
        distance_m=1.5,
        seed=4,
        n_identity=ict_model.n_id,
        max_yaw_deg=15,
        expression_motion="performance",
    )
    scene, traj, it = synth.synthesize(ict_model, sc)
    frames, cam = list(it), scene.camera
    names = list(ict_model.expression_names)
    k = [names.index("eyeBlink_L"), names.index("eyeBlink_R")]
    true = traj.e[:, k].max(axis=1)
    shut = np.flatnonzero(true > 0.8)
    assert shut.tolist() == [26, 27, 28]  # the recording this test is about
    cfg = Config()
    source, evidence = landmark_tools(cfg.tracker)
    state, got, results = TrackState(SubjectRig(ict_model)), [], []
    for i, f in enumerate(frames):
        state, res = track_frame(state, f.color, f.depth_m, cam, None, cfg, i, source, evidence)
        assert res.status == TRACKED
        got.append(np.asarray(res.params.e)[k])
        results.append(res)
    got = np.array(got)
    open_ = [i for i in range(cfg.tracker.blink_min_frames, len(true)) if true[i] < 1e-3]
    # Seen in the blink, by the eye whose readings drop most (in these renders the other one,
    # shut, still shows its iris as a thin line between the lids and keeps ~75 % of its open
    # contrast, under the reading's floor), and not with the eyes open.
    peak = got[shut].max()
    # (The peak reads 0.42 with the attention model's eyes, 0.52 with the plain model's.)
    assert peak > 0.4, got[shut]
    assert got[open_].max() < 0.1
    # Read again once tracked (as `facerecon run` writes them), against the frames on both
    # sides: the blink is still seen, the open eyes still read open, and only the blinks move.
    again = reread_blinks(
        [TRACKED] * len(results), [False] * len(results),
        [r.params.e for r in results], [r.eyes for r in results], names, cfg.tracker,
    )  # fmt: skip
    re = np.array([a[k] for a in again])
    assert re[shut].max() > 0.4, re[shut]
    assert re[open_].max() < 0.1
    others = [j for j in range(len(names)) if j not in k]
    for a, r in zip(again, results, strict=True):
        np.testing.assert_array_equal(a[others], np.asarray(r.params.e)[others])
    # Off, the plain face mesh's landmarks alone do not see it (the attention model's eyelids
    # see some of it: read 0.54 here, but on the validation performances they follow the
    # blinks at 0.71 / 0.38 correlation where the reading does at 0.84-0.95).
    tc_off = dataclasses.replace(cfg.tracker, read_blinks=False, mesh_attention=False)
    off = dataclasses.replace(cfg, tracker=tc_off)
    source, evidence = landmark_tools(tc_off)
    state, plain = TrackState(SubjectRig(ict_model)), []
    for i, f in enumerate(frames[:29]):
        state, res = track_frame(state, f.color, f.depth_m, cam, None, off, i, source, evidence)
        plain.append(np.asarray(res.params.e)[k])
    assert np.array(plain)[shut].max() < 0.2  # (0.13; the reading's peak is over 0.4)


def test_sampling_a_box_gives_the_whole_images_values():
    """`_sample` converts only the points' box: its values are OpenCV's bilinear ones on the
    whole image, points on the last row and column included, nan outside the image."""
    import cv2

    from recon.eyes import _sample

    rng = np.random.default_rng(0)
    gray = rng.integers(0, 255, (48, 64), dtype=np.uint8)
    pts = np.concatenate(
        [rng.uniform([-3, -3], [66, 50], (400, 2)), [[63, 47], [0, 0], [63, 0], [64, 10]]]
    ).astype(np.float32)
    whole = cv2.remap(
        gray.astype(np.float32), pts[:, :1].copy(), pts[:, 1:].copy(), cv2.INTER_LINEAR
    ).reshape(-1)
    inside = (pts[:, 0] >= 0) & (pts[:, 0] <= 63) & (pts[:, 1] >= 0) & (pts[:, 1] <= 47)
    got = _sample(gray, pts)
    np.testing.assert_array_equal(got[inside], whole[inside])
    assert np.isnan(got[~inside]).all() and (~inside).sum() > 10
    assert np.isnan(_sample(gray, np.array([[-5.0, 3.0]]))).all()
