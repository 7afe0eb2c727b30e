import json

import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.run import run_recording
from pipeline.synthesize import write_synthetic_recording
from recon import face_model as fm
from recon import synth
from recon.config import SynthConfig, TrackerConfig
from recon.fitting import SubjectRig
from recon.mediapipe_landmarks import MP_TO_68, MediapipeLandmarker, MediapipeSource
from recon.metrics import landmark_rmse


@pytest.fixture(scope="module")
def ict100(ict_path):
    return fm.load_ict_facekit(ict_path, n_identity=100, progress=False)


@pytest.fixture(scope="module")
def frames(ict100):
    _, _, it = synth.synthesize(ict100, SynthConfig(frames=3, distance_m=1.5, seed=77))
    return list(it)


def test_map_is_68_distinct_mesh_points():
    assert MP_TO_68.shape == (68,) and len(set(MP_TO_68.tolist())) == 68
    assert MP_TO_68.min() >= 0 and MP_TO_68.max() < 468


def test_landmarks_on_a_small_face(frames):
    lmk = MediapipeLandmarker()
    for f in frames:
        lm = f.landmarks_2d
        got = lmk.landmarks_68(f.color, (*lm.min(0), *lm.max(0)))
        assert got is not None and got.shape == (68, 2)
        assert landmark_rmse(got, lm, f.landmark_visible) < 4.0
    assert lmk.landmarks_68(np.zeros((480, 640, 3), np.uint8), None) is None


def test_source_fits_the_model_to_the_landmarks(frames, ict_model):
    from recon.camera import PinholeCamera

    cam = PinholeCamera.from_fov(640, 480, 525.0)
    src = MediapipeSource(TrackerConfig())
    rig = SubjectRig(ict_model)
    f = frames[0]
    found = src(f.color, f.depth_m, rig, cam, None)
    assert found is not None and found.params.D.shape == (68, 2)
    assert found.presence > 0.9
    # l = Pi_p(S) + D reproduces the source's landmarks, which lie on the rendered face.
    assert landmark_rmse(rig.landmarks_2d(found.params, cam), found.landmarks_68) < 1e-6
    assert landmark_rmse(found.landmarks_68, f.landmarks_2d, f.landmark_visible) < 4.0
    # With depth, P* is moved to the measured distance.
    assert abs(found.params.T[2] - f.T[2]) < 0.05


def test_run_with_mediapipe_landmarks(ict100, ict_path, tmp_path, monkeypatch):
    monkeypatch.setenv(fm.ENV_ICT_DIR, ict_path)
    cfg = load_config(
        overrides=[
            "synth.frames=3",
            "synth.distance_m=1.5",
            "synth.seed=78",
            "tracker.landmarks=mediapipe",
        ]
    )
    write_synthetic_recording(tmp_path / "r", ict100, cfg, progress=False)
    s = run_recording(tmp_path / "r", tmp_path / "o", cfg, progress=False)
    frames = json.loads((tmp_path / "o" / "track.json").read_text())["frames"]
    assert len(frames) == 3 and s.tracked >= 2
    # Each tracked frame keeps its four eye readings, which the blinks' re-read works from,
    # then its eight brow readings (two heights, either sign; two unit raises' moves, up; two
    # unit frowns' moves, down, about a quarter of the raises'; the inner ends' separation, a
    # fraction of the eye distance, and a unit frown's narrowing of it, about 0.05).
    for f in frames:
        if f["status"] == "tracked":
            eyes, brows = f["eyes"][:4], f["eyes"][4:]
            assert len(f["eyes"]) == 12 and all(x is None or x >= 0 for x in eyes), f["eyes"]
            assert all(x is None or abs(x) < 0.3 for x in brows[:2]), brows
            assert all(x is not None and 0.05 < x < 0.3 for x in brows[2:4]), brows
            ratios = [x / y for x, y in zip(brows[4:6], brows[2:4], strict=True)]
            assert all(0.1 < r < 0.5 for r in ratios), brows
            assert brows[6] is None or 0.1 < brows[6] < 1.0, brows
            assert 0.02 < brows[7] < 0.1, brows


def test_the_bench_diagnostic_hands_the_true_landmarks_to_the_tracker(frames, ict_model):
    """``bench tracking``'s exact-landmarks diagnostic: the face mesh still finds the face, the
    68 points P* is fitted to and the refinement reads are the frame's given ones."""
    from pipeline.bench import _exact_landmark_source
    from recon.camera import PinholeCamera

    cam = PinholeCamera.from_fov(640, 480, 525.0)
    rig = SubjectRig(ict_model)
    # Shifted 2 px so that they cannot be the face mesh's own.
    truth = np.stack([f.landmarks_2d for f in frames]) + np.array([2.0, -1.0])
    src = _exact_landmark_source(TrackerConfig(), truth, None)
    for i in (2, 0):
        src.frame = i
        found = src(frames[i].color, frames[i].depth_m, rig, cam, None)
        assert found is not None and found.presence > 0.9
        np.testing.assert_array_equal(found.landmarks_68, truth[i])
    assert MediapipeSource.points_68 is not type(src).points_68
    with pytest.raises(ValueError, match="landmarks=regressor has none"):
        _exact_landmark_source(TrackerConfig(landmarks="regressor"), truth, None)
    found = src(np.zeros((480, 640, 3), np.uint8), None, rig, cam, None)
    assert found is None  # no face found: no landmarks, true or not


def test_a_track_carries_the_smile_into_p_star(frames, ict_model):
    """With a track, P* starts from the last frame's pose, neutral but for the last frame's
    smile times ``tracker.mesh_carry_smile`` (mesh_fit_iters_tracking 0: P* is that start)."""
    import dataclasses

    from recon.camera import PinholeCamera
    from recon.fitting import FaceParams

    cam = PinholeCamera.from_fov(640, 480, 525.0)
    rig = SubjectRig(ict_model)
    names = list(ict_model.expression_names)
    f = frames[0]
    e = np.zeros(len(names), np.float32)
    for n, v in (("mouthSmile_L", 0.6), ("mouthSmile_R", 0.4), ("jawOpen", 0.5), ("eyeBlink_L", 1)):
        e[names.index(n)] = v
    last = FaceParams(f.R, f.T, e)
    smile = [names.index("mouthSmile_L"), names.index("mouthSmile_R")]
    for carry, want in ((1.0, [0.6, 0.4]), (0.5, [0.3, 0.2]), (0.0, [0.0, 0.0])):
        tc = dataclasses.replace(TrackerConfig(), mesh_carry_smile=carry)
        found = MediapipeSource(tc)(f.color, f.depth_m, rig, cam, last)
        assert found is not None
        got = np.asarray(found.params.e)
        np.testing.assert_allclose(got[smile], want, atol=1e-6)
        assert np.abs(np.delete(got, smile)).max() == 0.0
        np.testing.assert_allclose(found.params.R, f.R)
    assert 0 < TrackerConfig().mesh_carry_smile <= 1
