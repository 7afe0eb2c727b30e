import numpy as np
import pytest

from recon import metrics
from recon.geometry import rot_y, so3_exp


def test_landmark_rmse_hand_value():
    p = np.zeros((4, 2))
    t = np.array([[3.0, 4.0], [0, 0], [0, 0], [0, 0]])
    assert metrics.landmark_rmse(p, t) == pytest.approx(np.sqrt(25 / 4))
    assert metrics.landmark_rmse(p, t, visible=[True, False, False, False]) == 5.0
    assert np.isnan(metrics.landmark_rmse(p, t, visible=[False] * 4))
    with pytest.raises(ValueError):
        metrics.landmark_rmse(p, t[:3])


def test_offset_free_rmse_takes_off_each_landmarks_constant_offset():
    rng = np.random.default_rng(0)
    F, L = 40, 68
    true = rng.uniform(0, 640, (F, L, 2))
    offset = rng.normal(0, 3.0, (L, 2))  # a landmark defined elsewhere: the same every frame
    jitter = rng.normal(0, 0.5, (F, L, 2))
    jitter -= jitter.mean(axis=0)  # exactly zero mean per landmark: the known answer below
    vis = np.ones((F, L), bool)
    got = metrics.offset_free_rmse(true + offset + jitter, true, vis)
    want = np.sqrt(np.mean(np.sum(jitter**2, axis=2), axis=1))
    np.testing.assert_allclose(got, want, rtol=1e-12)
    raw = [metrics.landmark_rmse(p, t) for p, t in zip(true + offset + jitter, true, strict=True)]
    assert np.mean(raw) > 3 * np.mean(got)  # the raw RMSE is mostly the offsets
    # A landmark hidden in some frames: its mean comes from the frames that see it, and the
    # hidden frames neither count it nor shift its mean.
    vis[:10, 5] = False
    pred = true + offset + jitter
    pred[:10, 5] += 1000.0
    np.testing.assert_allclose(metrics.offset_free_rmse(pred, true, vis)[10:], want[10:], atol=0.1)
    only = np.zeros((F, L), bool)
    only[:, 7] = True
    only[3] = False
    res = metrics.offset_free_rmse(pred, true, only)
    assert np.isnan(res[3]) and np.isfinite(np.delete(res, 3)).all()
    with pytest.raises(ValueError, match="visible"):
        metrics.offset_free_rmse(pred, true, vis[:, :10])


def test_lost_rule():
    t = np.zeros((68, 2))
    assert metrics.is_lost(None, t)
    assert not metrics.is_lost(t + 9.9 / np.sqrt(2), t)
    assert metrics.is_lost(t + 10.1 / np.sqrt(2), t)
    assert metrics.lost_percent([1.0, np.nan, 11.0, 2.0]) == 50.0


def test_pose_errors():
    R = so3_exp([0.1, -0.2, 0.3])
    assert metrics.rotation_error_deg(R, R @ rot_y(np.radians(10))) == pytest.approx(10.0)
    assert metrics.translation_error_mm([0, 0, 2.0], [0.003, 0.004, 2.0]) == pytest.approx(5.0)


def test_depth_mae():
    t = np.full((4, 5), 2.0)
    d = t + 0.003
    d[0, 0] = 0.0  # no measurement: not counted
    d[1, 1] = np.nan
    assert metrics.depth_mae_mm(d, t) == pytest.approx(3.0)
    mask = np.zeros_like(t, bool)
    mask[2, 2] = True
    d[2, 2] = 2.01
    assert metrics.depth_mae_mm(d, t, mask) == pytest.approx(10.0)
    assert np.isnan(metrics.depth_mae_mm(np.zeros_like(t), t))


def _grid(z, n=21, size=0.1):
    x, y = np.meshgrid(np.linspace(-size, size, n), np.linspace(-size, size, n))
    V = np.c_[x.ravel(), y.ravel(), np.full(n * n, z)]
    F = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            F += [(a, a + 1, a + n + 1), (a, a + n + 1, a + n)]
    return V, np.array(F)


def test_surface_distance_of_parallel_planes():
    Vt, Ft = _grid(0.0)
    Vp, Fp = _grid(0.001)  # 1 mm above
    d = metrics.surface_distance(Vp, Fp, Vt, Ft)
    assert d.mean_mm == pytest.approx(1.0, abs=1e-4)
    assert d.median_mm == pytest.approx(1.0, abs=1e-4) and d.p95_mm == pytest.approx(1.0, abs=1e-4)
    assert d.complete_pct == 100.0 and d.n == len(Vp)
    assert metrics.surface_distance(Vp, Fp, Vt, Ft, complete_mm=0.5).complete_pct == 0.0
    # Completeness over a subset of the truth: half the true plane is missing in the prediction.
    Vh, Fh = _grid(0.001, n=11, size=0.05)
    part = metrics.surface_distance(Vh, Fh, Vt, Ft)
    assert 15 < part.complete_pct < 40


def test_face_surface_error_reports_the_moving_part_apart():
    """The right half of the prediction is 2 mm off, the left half exact: the mean over the
    part near the 'moving' true vertices (the right half) reads ~2 mm, the whole about half."""
    Vt, Ft = _grid(0.0)
    Vp = Vt.copy()
    right = Vt[:, 0] > 0.05 + 1e-9
    Vp[right, 2] += 0.002
    err = metrics.face_surface_error(
        Vp, Ft, Vt, Ft, np.arange(len(Vt)), align=False, moving_idx=np.flatnonzero(right)
    )
    # 5 columns off by 2 mm, plus the exact boundary column when its ties go to the right
    assert err.moving_mean_mm == pytest.approx(2.0 * 5 / 6, abs=1e-4) or err.moving_mean_mm == (
        pytest.approx(2.0, abs=1e-4)
    )
    assert err.distance.mean_mm == pytest.approx(2.0 * right.mean(), abs=1e-4)
    plain = metrics.face_surface_error(Vp, Ft, Vt, Ft, np.arange(len(Vt)), align=False)
    assert np.isnan(plain.moving_mean_mm)
