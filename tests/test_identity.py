import dataclasses

import numpy as np

from recon import synth
from recon.config import IdentityConfig, RefineConfig, SynthConfig
from recon.fitting import FaceParams, SubjectRig
from recon.identity import update_identity
from recon.refine import prepare_cloud


def test_identity_sweeps_move_towards_the_subject(proc_model):
    cfg = SynthConfig(
        frames=1,
        distance_m=1.0,
        seed=8,
        identity_sigma=1.5,
        noise=dataclasses.replace(SynthConfig().noise, enabled=False),
    )
    scene, _, it = synth.synthesize(proc_model, cfg)
    f = next(it)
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
