"""Training images for the shape regressor (paper sec. 3.1, on renders we can make).

The paper recovers (R, T, w_id, e, D) from 2D-annotated face databases with eq. 5-7. Our
training faces are renders of ICT-FaceKit subjects (:mod:`recon.synth`), so the truth is known:
for the tracker's model (fewer identity modes) the subject's identity is its projection onto the
tracker's modes (the first N_id weights: the modes are PCA components), (R, T, e) are the render's,
and ``D = l - Pi_p(S)`` holds what the tracker's model cannot reproduce of the true landmarks.

Subjects, poses, distances, expressions, lights and backgrounds are drawn from
``RegressorConfig.seed`` onwards; benchmark recordings use other seeds.
"""

from __future__ import annotations

import dataclasses
import functools

import cv2
import numpy as np

from recon import face_model as fm
from recon.config import RegressorConfig, SynthConfig
from recon.fitting import FaceParams, SubjectRig
from recon.geometry import head_rotation
from recon.regressor import TrainingSample, face_scale_px, ordered_map
from recon.synth import BLINKS, EXPRESSION_POOL, Trajectory, make_scene, render_frame


def _random_poses(
    rng: np.random.Generator, n: int, scfg: SynthConfig, cfg: RegressorConfig, names: list[str]
) -> Trajectory:
    ypr = np.stack(
        [
            rng.uniform(-1, 1, n) * scfg.max_yaw_deg,
            rng.uniform(-1, 1, n) * scfg.max_pitch_deg,
            rng.uniform(-1, 1, n) * scfg.max_roll_deg,
        ],
        axis=1,
    )
    R = np.stack([head_rotation(*np.radians(a)) for a in ypr])
    z = rng.uniform(cfg.min_distance_m, cfg.max_distance_m, n)
    T = np.stack([rng.uniform(-0.22, 0.22, n) * z, rng.uniform(-0.15, 0.15, n) * z, z], axis=1)
    e = np.zeros((n, len(names)), np.float32)
    pool = [names.index(x) for x in EXPRESSION_POOL if x in names]
    blinks = [names.index(b) for b in BLINKS if b in names]
    for k in range(n):
        for j in rng.choice(pool, size=rng.integers(0, 5), replace=False):
            e[k, j] = rng.uniform(0.1, 1.0)
        if blinks and rng.random() < 0.2:
            e[k, blinks] = rng.uniform(0.3, 1.0)
    return Trajectory(np.arange(n) / 30.0, R, T, e, ypr)


def render_training_set(
    model_true: fm.FaceModel,
    model_track: fm.FaceModel,
    cfg: RegressorConfig,
    scfg: SynthConfig,
    progress: bool = True,
    workers: int = 1,
) -> tuple[list[SubjectRig], list[TrainingSample]]:
    """Render ``cfg.n_subjects x cfg.images_per_subject`` training faces.

    Each subject is drawn from its own seed ``(cfg.seed, s)``, so the subjects render
    independently: ``workers`` of them at a time, and the result is the same for any number.

    Args:
        model_true: the model subjects are drawn from (all identity modes).
        model_track: the tracker's model; the truth is expressed in it.
        cfg: regressor training settings.
        scfg: synthesis settings (camera, pose bounds, colour); depth noise is not rendered.
        progress: progress bar.
        workers: subjects rendered at a time (1: one after the other, in this process).

    Returns:
        one rig per subject and the samples, subject by subject, as a sequential render.
    """
    from tqdm import tqdm

    if tuple(model_true.expression_names) != tuple(model_track.expression_names):
        raise ValueError("the render and tracker models must share their expressions")
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    bar = tqdm(
        total=cfg.n_subjects * cfg.images_per_subject,
        desc="training renders",
        unit="img",
        disable=not progress,
    )
    render = functools.partial(_render_subject, model_true, model_track, cfg, scfg)
    rigs, samples = [], []
    n = max(1, min(workers, cfg.n_subjects))
    with ordered_map(render, range(cfg.n_subjects), workers=n) as results:
        for rig, subject_samples in results:
            rigs.append(rig)
            samples.extend(subject_samples)
            bar.update(len(subject_samples))
    bar.close()
    return rigs, samples


def _render_subject(
    model_true: fm.FaceModel,
    model_track: fm.FaceModel,
    cfg: RegressorConfig,
    scfg: SynthConfig,
    s: int,
) -> tuple[SubjectRig, list[TrainingSample]]:
    """Subject ``s`` of the training set: its rig and its ``cfg.images_per_subject`` samples."""
    rng = np.random.default_rng([cfg.seed, s])
    sc = dataclasses.replace(
        scfg,
        seed=cfg.seed + s,
        frames=cfg.images_per_subject,
        distance_m=float(rng.uniform(cfg.min_distance_m, cfg.max_distance_m)),
        noise=dataclasses.replace(scfg.noise, enabled=False),
    )
    scene = make_scene(model_true, sc)
    traj = _random_poses(rng, cfg.images_per_subject, sc, cfg, list(model_track.expression_names))
    B = model_true.blendshapes(scene.subject.w_id)
    rig = SubjectRig(model_track, scene.subject.w_id[: model_track.n_id])
    cam = scene.camera
    samples = []
    for i in range(cfg.images_per_subject):
        fr = render_frame(model_true, scene, traj, i, sc, B)
        p = FaceParams(traj.R[i], traj.T[i], traj.e[i])
        D = fr.landmarks_2d - rig.landmarks_2d(p, cam, with_d=False)
        lm = fr.landmarks_2d
        half = 0.5 * np.ptp(lm, axis=0).max() + 0.12 * face_scale_px(traj.T[i], cam)
        c = lm.mean(axis=0)
        c0, r0 = int(max(c[0] - half, 0)), int(max(c[1] - half, 0))
        c1, r1 = int(min(c[0] + half, cam.width)), int(min(c[1] + half, cam.height))
        gray = cv2.cvtColor(fr.color[r0:r1, c0:c1], cv2.COLOR_RGB2GRAY)
        samples.append(
            TrainingSample(gray, np.array([c0, r0], np.float64), FaceParams(p.R, p.T, p.e, D), s)
        )
    return rig, samples
