import dataclasses

import numpy as np

from recon import synth
from recon.config import SynthConfig
from recon.fitting import SubjectRig
from recon.geometry import rotation_angle_deg
from recon.landmark_fit import fit_landmarks, fit_subject


def _frames(model, n=3):
    cfg = SynthConfig(
        frames=30,
        distance_m=1.2,
        seed=12,
        noise=dataclasses.replace(SynthConfig().noise, enabled=False),
    )
    scene, _, it = synth.synthesize(model, cfg, indices=list(range(0, 30, 30 // n)))
    return scene, list(it)


def test_fit_from_pnp_recovers_pose(proc_model):
    scene, frames = _frames(proc_model)
    rig = SubjectRig(proc_model, scene.subject.w_id)
    for f in frames:
        res, _ = fit_landmarks(rig, f.landmarks_2d, scene.camera)
        assert res.rmse_px < 0.5
        assert rotation_angle_deg(res.params.R, f.R) < 3.0
        # D closes the remaining gap exactly: l = Pi_p(S) + D.
        uv = rig.landmarks_2d(res.params, scene.camera)
        np.testing.assert_allclose(uv, f.landmarks_2d, atol=1e-6)


def test_subject_fit_lowers_the_error_of_the_mean_face(proc_model):
    scene, frames = _frames(proc_model)
    lms = [f.landmarks_2d for f in frames]
    mean_rig = SubjectRig(proc_model)
    before = np.mean([fit_landmarks(mean_rig, lm, scene.camera)[0].rmse_px for lm in lms])
    rig, fits = fit_subject(mean_rig, lms, scene.camera, rounds=3, id_prior=0.01)
    after = np.mean([f.rmse_px for f in fits])
    assert after < before
    assert np.linalg.norm(rig.w_id) > 0


def test_bounded_lstsq_matches_scipys_bvls():
    """The Gauss-Newton step's box-bounded least squares (pose free, expressions in their box)
    gives BVLS's solution, the reference it replaced."""
    from scipy.optimize import lsq_linear

    from recon.landmark_fit import _bounded_lstsq

    rng = np.random.default_rng(3)
    n_e = 20
    for _ in range(50):
        A = rng.standard_normal((80, 6 + n_e))
        A = np.vstack([A, 0.1 * np.c_[np.zeros((n_e, 6)), np.eye(n_e)]])
        b = 3 * rng.standard_normal(len(A))
        e = rng.uniform(0, 1, n_e) * (rng.random(n_e) < 0.4)
        lo, hi = np.r_[np.full(6, -np.inf), -e], np.r_[np.full(6, np.inf), 1 - e]
        want = lsq_linear(A, b, bounds=(lo, hi), method="bvls").x
        got = _bounded_lstsq(A, b, lo, hi)
        np.testing.assert_allclose(got, want, atol=1e-9)
        assert np.all(got[6:] >= lo[6:] - 1e-12) and np.all(got[6:] <= hi[6:] + 1e-12)
