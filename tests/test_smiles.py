"""The smile read from the image (recon.smiles) on renders of the face model."""

import dataclasses

import numpy as np

from recon import synth
from recon.config import SynthConfig
from recon.fitting import SubjectRig
from recon.geometry import head_rotation
from recon.smiles import mouth_rows, smile_readings


def _smiling_recording(model, seed: int, smile: float, n_rest: int, n_smile: int):
    """A still ICT face at 1.5 m (Kinect noise, the benchmark's renderer) with its mouth at
    rest for ``n_rest`` frames, then smiling ``smile`` (both sides) for ``n_smile``: the
    frames, the true (R, T, e) per frame and the subject's rig."""
    sc = SynthConfig(frames=1, distance_m=1.5, seed=seed)
    scene = synth.make_scene(model, sc)
    names = list(model.expression_names)
    R, T = head_rotation(0.1, 0.0, 0.0), np.array([0.02, -0.01, 1.5])
    frames, params = [], []
    for i in range(n_rest + n_smile):
        e = np.zeros(len(names), np.float32)
        if i >= n_rest:
            e[[names.index("mouthSmile_L"), names.index("mouthSmile_R")]] = smile
        tr = synth.Trajectory(np.zeros(1), R[None], T[None], e[None], np.zeros((1, 3)))
        rng_sc = dataclasses.replace(sc, seed=seed * 1000 + i)  # fresh sensor noise a frame
        frames.append(synth.render_frame(model, scene, tr, 0, rng_sc))
        params.append((R, T, e))
    return frames, params, SubjectRig(model, scene.subject.w_id), scene.camera


def test_a_smile_is_read_from_the_mouth_against_its_own_rest(ict_model):
    """From the true pose and the other weights (every weight 0 but the smile, which the
    reader replaces), a still ICT face smiling 0.6 after 24 frames at rest reads 0.6 +- 0.15
    on each smiling frame and under 0.12 at rest, whatever the smile weight the fit gave; the
    mouth region lies round the mouth (every vertex within a mouth width of its centre)."""
    names = list(ict_model.expression_names)
    frames, params, rig, cam = _smiling_recording(ict_model, 7, 0.6, 24, 12)
    n = len(frames)
    statuses, restarted = ["tracked"] * n, [True] + [False] * (n - 1)

    def frame_of(i):
        return frames[i].color, cam

    got = smile_readings(frame_of, rig, params, statuses, restarted, names)
    assert np.isfinite(got).all()
    assert np.all(got[:24] < 0.12), got[:24]
    np.testing.assert_allclose(got[24:], 0.6, atol=0.15)
    # The reading does not depend on the smile the fit gave (the rest frames are chosen by
    # it, so the fit's smile keeps its order: rest below the smiling frames).
    under = [(R, T, 0.3 * e) for R, T, e in params]
    np.testing.assert_allclose(
        smile_readings(frame_of, rig, under, statuses, restarted, names), got, atol=1e-9
    )
    rows = mouth_rows(rig)
    lm = rig.lm.B0[rig._lm_rows]
    width = np.linalg.norm(lm[54] - lm[48])
    assert len(rows) > 200 and np.all(
        np.linalg.norm(rig.fit.B0[rows] - lm[48:68].mean(0), axis=1) < width
    )


def test_frames_without_a_track_or_a_rest_read_nothing(ict_model):
    """Untracked frames read nan; so does a run of tracked frames shorter than the rest it
    needs (``rest_frames``), while a run long enough reads."""
    names = list(ict_model.expression_names)
    frames, params, rig, cam = _smiling_recording(ict_model, 8, 0.5, 8, 4)
    n = len(frames)
    statuses = ["tracked"] * n
    statuses[3] = "lost"
    params = [None if s != "tracked" else p for s, p in zip(statuses, params, strict=True)]
    restarted = [True] + [False] * (n - 1)
    restarted[4] = True  # runs: frames 0-2 and 4-11

    def frame_of(i):
        return frames[i].color, cam

    got = smile_readings(frame_of, rig, params, statuses, restarted, names, rest_frames=5)
    assert np.isnan(got[:4]).all()  # the short run and the lost frame
    assert np.isfinite(got[4:]).all()
    assert got[8:].mean() > got[4:8].mean() + 0.25
