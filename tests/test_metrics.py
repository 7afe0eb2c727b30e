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
