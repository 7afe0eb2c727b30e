import dataclasses

import numpy as np
import pytest

from recon import synth
from recon.config import IdentityConfig, RefineConfig, SynthConfig
from recon.fitting import FaceParams, SubjectRig
from recon.identity import update_identity
from recon.refine import prepare_cloud


def _noiseless_frame(model, identity_sigma: float):
    """One noiseless synthetic frame at 1 m of a subject drawn with ``identity_sigma``."""
    cfg = SynthConfig(
        frames=1,
        distance_m=1.0,
        seed=8,
        identity_sigma=identity_sigma,
        noise=dataclasses.replace(SynthConfig().noise, enabled=False),
    )
    scene, _, it = synth.synthesize(model, cfg)
    return scene, next(it)


def test_identity_sweeps_move_towards_the_subject(proc_model):
    scene, f = _noiseless_frame(proc_model, identity_sigma=1.5)
    w_true = scene.subject.w_id
    rig = SubjectRig(proc_model)
    p = FaceParams(f.R, f.T, f.e)
    rcfg, icfg = RefineConfig(), IdentityConfig(prior=0.01)
    cloud = prepare_cloud(f.depth_m, scene.camera, rig, p, rcfg)
    err0 = np.linalg.norm(rig.w_id - w_true)
    deltas = []
    for k in range(10):
        upd = update_identity(
            rig, p, f.landmarks_2d, cloud, scene.camera, icfg, rcfg, np.random.default_rng(k)
        )
        assert upd.e2d_after + upd.e3d_after <= upd.e2d_before + upd.e3d_before + 1e-9
        rig = upd.rig
        deltas.append(upd.delta)
    assert np.linalg.norm(rig.w_id - w_true) < 0.5 * err0
    assert deltas[-1] < deltas[0]  # converging


def test_marginalising_the_pose_keeps_a_pose_error_out_of_the_identity(proc_model):
    """The subject has the mean face and the pose is off by a small rigid motion: the depth
    then says "move the head", not "change the face". With the pose directions projected out
    the identity stays nearer the mean; without, it takes up more of the pose error (the
    nearest-neighbour pairs of a displaced model are not a purely rigid residual, so neither
    stays exactly at the mean)."""
    from recon.geometry import head_rotation

    scene, f = _noiseless_frame(proc_model, identity_sigma=0.0)
    assert np.allclose(scene.subject.w_id, 0)
    R_off = f.R @ head_rotation(0.03, 0.0, 0.0)
    p_off = FaceParams(R_off, f.T + np.array([0.004, 0.0, 0.004]), f.e)
    rcfg = RefineConfig()
    rig = SubjectRig(proc_model)
    l_off = rig.landmarks_2d(p_off, scene.camera)  # 2D agrees with the offset pose
    cloud = prepare_cloud(f.depth_m, scene.camera, rig, p_off, rcfg)
    moved = {}
    for marg in (True, False):
        icfg = IdentityConfig(sweeps=20, marginalise_pose=marg)
        rig_k, energy = SubjectRig(proc_model), None
        for k in range(3):
            upd = update_identity(
                rig_k,
                p_off,
                l_off,
                cloud,
                scene.camera,
                icfg,
                rcfg,
                np.random.default_rng(k),
                energy,
            )
            rig_k, energy = upd.rig, upd.energy
        assert energy.frames == 3
        moved[marg] = np.linalg.norm(rig_k.w_id)
    assert moved[True] < 0.75 * moved[False]  # measured 1.09 against 1.75


def test_the_depth_weight_floor_scales_the_depth_term_only_where_it_is_weaker(proc_model):
    scene, f = _noiseless_frame(proc_model, identity_sigma=1.0)
    rig = SubjectRig(proc_model)
    p = FaceParams(f.R, f.T, f.e)
    rcfg = RefineConfig()
    cloud = prepare_cloud(f.depth_m, scene.camera, rig, p, rcfg)

    def H(**kw):
        icfg = IdentityConfig(marginalise_pose=False, noise_ref_m=0.0, **kw)  # weight = w3d
        upd = update_identity(rig, p, f.landmarks_2d, cloud, scene.camera, icfg, rcfg)
        return upd.energy.H

    h2d = H(w3d=0.0, w3d_min=0.0)  # landmarks only
    plain = H(w3d=0.5, w3d_min=0.0)
    assert np.abs(plain - h2d).max() > 1e-3 * np.abs(h2d).max()  # the depth term counts
    np.testing.assert_allclose(H(w3d=0.5, w3d_min=0.3), plain)  # floor below the weight
    np.testing.assert_allclose(
        H(w3d=0.5, w3d_min=2.0) - h2d, 4 * (plain - h2d), rtol=1e-6, atol=1e-9
    )


def test_the_identity_learns_only_from_faces_turned_little_enough():
    """``turn_deg`` is the angle between the face's forward axis and its way to the camera:
    the yaw (or pitch) of a head in front of the camera, 0 for a head off-centre turned to look
    at it; identity updates skip frames turned past ``identity.max_turn_deg``."""
    from recon.geometry import head_rotation
    from recon.tracker import identity_due, turn_deg

    T = np.array([0.0, 0.0, 2.0])
    for yaw, pitch in ((0.0, 0.0), (20.0, 0.0), (-60.0, 0.0), (0.0, 35.0)):
        R = head_rotation(np.radians(yaw), np.radians(pitch), 0.3)
        assert turn_deg(R, T) == pytest.approx(abs(yaw) + abs(pitch), abs=1e-6)
    off = np.array([0.6, 0.0, 1.5])  # off-centre: frontal-to-the-sensor is 21.8 deg of yaw
    R_look = head_rotation(-np.arctan2(off[0], off[2]), 0.0, 0.0)
    assert turn_deg(R_look, off) == pytest.approx(0.0, abs=1e-6)
    assert turn_deg(head_rotation(0.0, 0.0, 0.0), off) == pytest.approx(21.801, abs=1e-3)

    e = np.zeros(3)
    ic = IdentityConfig(max_turn_deg=45.0)
    front = FaceParams(head_rotation(np.radians(10.0), 0.0, 0.0), T, e)
    turned = FaceParams(head_rotation(np.radians(60.0), 0.0, 0.0), T, e)
    assert identity_due(ic, front, False, 1)
    assert not identity_due(ic, turned, False, 1)
    assert identity_due(dataclasses.replace(ic, max_turn_deg=90.0), turned, False, 1)
    assert not identity_due(ic, front, True, 1)  # finished
    assert not identity_due(dataclasses.replace(ic, enabled=False), front, False, 1)
    assert not identity_due(dataclasses.replace(ic, settle_frames=3), front, False, 3)
