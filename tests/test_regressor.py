import dataclasses
import os

import numpy as np
import pytest

from recon.camera import PinholeCamera
from recon.fitting import FaceParams
from recon.geometry import head_rotation
from recon.regressor import (
    ShapeRegressor,
    face_roll_2d,
    params_apply,
    params_delta,
    perturb,
    sample_pixels,
)

CAM = PinholeCamera.from_fov(640, 480, 525.0)


def test_normalised_update_round_trip(rng):
    a = FaceParams(
        head_rotation(0.3, -0.1, 0.05),
        np.array([0.05, -0.02, 1.8]),
        rng.uniform(0, 1, 12),
        rng.normal(size=(68, 2)),
    )
    b = FaceParams(
        head_rotation(0.25, -0.05, 0.0),
        np.array([0.07, -0.01, 1.9]),
        rng.uniform(0, 1, 12),
        rng.normal(size=(68, 2)),
    )
    c = params_apply(a, params_delta(a, b, CAM), CAM)
    np.testing.assert_allclose(c.R, b.R, atol=1e-9)
    np.testing.assert_allclose(c.T, b.T, atol=1e-12)
    np.testing.assert_allclose(c.e, b.e, atol=1e-12)
    np.testing.assert_allclose(c.D, b.D, atol=1e-9)


def test_sample_pixels_scale_roll_and_crop_origin():
    img = np.tile(np.arange(100, dtype=np.uint8), (80, 1))  # intensity = column
    stack = img[None]
    centers = np.array([[[60.0, 40.0]]])  # frame pixels; the crop starts at column 10
    origins = np.array([[10.0, 0.0]])
    off = np.array([[[[0.01, 0.0], [0.0, 0.01]]]])  # 1 cm right, 1 cm down (face frame)
    roll = np.eye(2)[None]
    v = sample_pixels(stack, np.array([0]), origins, centers, np.array([500.0]), roll, off)
    assert v[0, 0, 0] == 55  # 60 + 5 px - 10 origin
    assert v[0, 0, 1] == 50
    roll90 = face_roll_2d(np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 0, 1]]))  # head x -> image y
    v = sample_pixels(stack, np.array([0]), origins, centers, np.array([500.0]), roll90[None], off)
    assert v[0, 0, 0] == 50 and v[0, 0, 1] == 45  # right became down, down became left


@pytest.fixture(scope="module")
def tiny(tiny_regressor):
    return tiny_regressor


def test_training_lowers_the_landmark_error(tiny):
    cfg, rigs, samples, reg = tiny
    rmse = [s["train_rmse_px"] for s in reg.meta["stages"]]
    assert len(reg.stages) == 2 and rmse[1] < rmse[0]
    # The cascade, run from guesses on the training images, lands nearer the truth on average.
    rng = np.random.default_rng(0)
    before, after = [], []
    for s in samples[::3]:
        rig = rigs[s.rig_index]
        frame = np.zeros((480, 640), np.uint8)
        c0, r0 = s.origin.astype(int)
        frame[r0 : r0 + s.gray.shape[0], c0 : c0 + s.gray.shape[1]] = s.gray
        g = perturb(s.truth, rng, cfg, large=False)
        tl = rig.landmarks_2d(s.truth, CAM)
        before.append(np.sqrt(np.mean(np.sum((rig.landmarks_2d(g, CAM) - tl) ** 2, 1))))
        p = reg.predict(rig, frame, CAM, g)
        after.append(np.sqrt(np.mean(np.sum((rig.landmarks_2d(p, CAM) - tl) ** 2, 1))))
        assert np.all((p.e >= 0) & (p.e <= 1))
    assert np.mean(after) < np.mean(before)


def test_save_load_round_trip(tiny, proc_model, tmp_path):
    from pipeline.train import load_regressor, save_regressor

    _, rigs, samples, reg = tiny
    save_regressor(reg, tmp_path / "r.npz")
    back = load_regressor(tmp_path / "r.npz")
    s = samples[0]
    frame = np.zeros((480, 640), np.uint8)
    c0, r0 = s.origin.astype(int)
    frame[r0 : r0 + s.gray.shape[0], c0 : c0 + s.gray.shape[1]] = s.gray
    a = reg.predict(rigs[0], frame, CAM, s.truth)
    b = back.predict(rigs[0], frame, CAM, s.truth)
    np.testing.assert_allclose(a.T, b.T)
    np.testing.assert_allclose(a.D, b.D, atol=1e-5)
    assert back.expression_names == proc_model.expression_names
    other = dataclasses.replace(back, expression_names=("x",))
    with pytest.raises(ValueError, match="another face model"):
        other.predict(rigs[0], frame, CAM, s.truth)
    assert isinstance(back, ShapeRegressor)


def test_compiled_walk_matches_the_vectorised_walk(tiny):
    """predict()'s compiled tree walk picks the same leaves as the batch walk training uses,
    including samples that fall off the image (clamped to the edge)."""
    from recon.regressor import _stage_leaves, _walk_one

    _, _, samples, reg = tiny
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (120, 160), dtype=np.uint8)
    for st in reg.stages:
        for _ in range(4):
            lm = rng.uniform(-20, 180, (1, 68, 2))
            scale = np.array([rng.uniform(100, 900)])
            roll = face_roll_2d(head_rotation(0.0, 0.0, np.radians(rng.uniform(-40, 40))))[None]
            a = _stage_leaves(
                st, img[None], np.zeros(1, np.int64), np.zeros((1, 2)), lm, scale, roll
            )
            b = _walk_one(
                img,
                lm[0],
                roll[0] * scale[0],
                st.offsets,
                st.feature,
                st.threshold,
                st.left,
                st.right,
                st.leaf,
                st.depth,
            )
            np.testing.assert_array_equal(a[0], b)
            assert len(np.unique(b)) > 1


def _assert_same_renders(a, b):
    (rigs_a, samples_a), (rigs_b, samples_b) = a, b
    assert len(rigs_a) == len(rigs_b) and len(samples_a) == len(samples_b)
    for ra, rb in zip(rigs_a, rigs_b, strict=True):
        np.testing.assert_array_equal(ra.w_id, rb.w_id)
    for sa, sb in zip(samples_a, samples_b, strict=True):
        assert sa.rig_index == sb.rig_index
        np.testing.assert_array_equal(sa.gray, sb.gray)
        np.testing.assert_array_equal(sa.origin, sb.origin)
        for f in ("R", "T", "e", "D"):
            np.testing.assert_array_equal(getattr(sa.truth, f), getattr(sb.truth, f))


def test_renders_do_not_depend_on_the_number_of_workers(tiny, proc_model):
    """Subjects rendered in parallel come back in subject order, the same as one by one (the
    fixture renders with one worker)."""
    from recon.config import SynthConfig
    from recon.training_data import render_training_set

    cfg, rigs, samples, _ = tiny
    assert len({s.rig_index for s in samples}) == cfg.n_subjects > 2  # more subjects than workers
    par = render_training_set(proc_model, proc_model, cfg, SynthConfig(), False, workers=2)
    _assert_same_renders((rigs, samples), par)


def test_regressor_does_not_depend_on_the_number_of_workers(tiny, proc_model):
    """Every array of the regressor (and its training statistics) is the same bit for bit with
    forests fitted in parallel as with one worker (the fixture): the forests' seeds are drawn in
    landmark order before any is fitted."""
    from recon.regressor import train_regressor

    cfg, rigs, samples, reg = tiny
    par = train_regressor(proc_model, rigs, samples, CAM, cfg, progress=False, workers=2)
    a, b = reg.save_arrays(), par.save_arrays()
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    with pytest.raises(ValueError, match="workers must be at least 1"):
        train_regressor(proc_model, rigs, samples, CAM, cfg, progress=False, workers=0)


def test_workers_zero_means_every_core():
    from pipeline.train import resolve_workers

    assert resolve_workers(3) == 3
    assert 1 <= resolve_workers(0) <= (os.cpu_count() or 1)


def test_ordered_map_keeps_the_order_and_stops_on_an_error():
    """Results come in input order however the calls finish; an error ends the map and the
    calls not yet started are cancelled (else Ctrl-C would wait for every render)."""
    import time

    from recon.regressor import ordered_map

    def late_first(i):
        time.sleep(0.002 * (10 - i))
        return i * i

    with ordered_map(late_first, range(10), workers=3) as it:
        assert list(it) == [i * i for i in range(10)]
    started = []

    def slow(i):
        started.append(i)
        if i == 2:
            raise RuntimeError("render failed")
        time.sleep(0.01)

    with (
        pytest.raises(RuntimeError, match="render failed"),
        ordered_map(slow, range(200), workers=2) as it,
    ):
        list(it)
    assert len(started) < 200
    started.clear()
    with pytest.raises(KeyError), ordered_map(slow, range(3, 203), workers=2) as it:
        for _ in it:
            raise KeyError("the caller fails (as Ctrl-C would) while calls are queued")
    assert len(started) < 200
