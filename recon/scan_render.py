"""RGBD recordings of a :class:`recon.scans.Scan` with ground truth, under the synthetic
benchmark's protocol (:mod:`recon.synth`): its head motion, camera, light, background wall and
clutter, Lambertian shading, blur, colour noise and Kinect depth noise, deterministic by seed.

What differs from a face-model subject: the colour is the scan's own texture (or painted map)
at each pixel's interpolated texture coordinates; expressions are the scan's own shapes (none
for a rigid scan), their weights smooth signals like the synthetic ones, scaled to sum to at
most 1 because each is a whole-face expression; every pixel the face covers is ``MASK_FACE``;
landmarks the face does not define have NaN pixels and are never visible.

Convention: as :mod:`recon.synth` (``S = R V + T``, OpenCV camera frame, metres).
"""

from __future__ import annotations

import numpy as np

from recon import face_model as fm
from recon import synth
from recon.config import SynthConfig
from recon.render import render_mesh
from recon.scans import Scan, albedo_image


def scan_scene(cfg: SynthConfig) -> synth.Scene:
    """Camera, light, background and wall of a scan recording, from the seed (no subject)."""
    return synth.scene_around(None, np.random.default_rng([cfg.seed, 1]), cfg)


def scan_trajectory(scan: Scan, cfg: SynthConfig) -> synth.Trajectory:
    """Smooth head motion (:func:`recon.synth.head_motion`) over ``cfg.frames`` frames and, for
    a scan with expressions, smooth weights for ``cfg.expressions_active`` of them, from the
    seed."""
    rng = np.random.default_rng([cfg.seed, 2])
    t = np.arange(cfg.frames) / cfg.fps
    ypr, R, T = synth.head_motion(rng, t, cfg)
    K = len(scan.expression_names)
    e = np.zeros((cfg.frames, K), np.float32)
    if K:
        chosen = rng.choice(K, size=min(cfg.expressions_active, K), replace=False)
        for k in chosen:
            e[:, k] = np.clip(1.3 * synth.smooth_signal(rng, t, cfg.motion_period_s) - 0.2, 0, 1)
        e /= np.maximum(e.sum(1, keepdims=True), 1.0)
    return synth.Trajectory(t, R, T, e, ypr)


def render_scan_frame(
    scan: Scan, scene: synth.Scene, traj: synth.Trajectory, index: int, cfg: SynthConfig
) -> synth.SynthFrame:
    """Render frame ``index`` of a scan recording (deterministic by ``(cfg.seed, index)``).

    The frame's ``landmark_vertex`` holds each landmark's vertex where it is one (-1 for
    points inside a triangle and for undefined landmarks).
    """
    rng = np.random.default_rng([cfg.seed, 3, index])
    cam = scene.camera
    R, T, e = traj.R[index], traj.T[index], traj.e[index]
    V = scan.shape(e)
    S = fm.transform(V, R, T)
    tris = scan.triangles

    clean = render_mesh(S, tris, cam)
    color = synth.shade_frame(clean, albedo_image(scan, clean), S, tris, scene, cfg, rng)
    mask = np.where(clean.mask, synth.MASK_FACE, synth.MASK_BACKGROUND).astype(np.uint8)
    depth_true, depth = synth.sensor_depth(S, tris, clean, scene, cfg, rng)

    lm_model, vertex = scan.landmarks(V, R, T, cam.project)
    ok = scan.defined
    lm_cam = np.full((len(ok), 3), np.nan)
    lm_cam[ok] = lm_model[ok] @ np.asarray(R).T + np.asarray(T)
    uv = np.full((len(ok), 2), np.nan)
    uv[ok] = cam.project(lm_cam[ok])
    tol = np.full(len(ok), synth.LANDMARK_TOL_M)
    tol[fm.JAW] = synth.SILHOUETTE_TOL_M
    visible = np.zeros(len(ok), bool)
    visible[ok] = synth.landmark_visibility(lm_cam[ok], uv[ok], clean, tol[ok])
    return synth.SynthFrame(
        index=index,
        timestamp_s=float(traj.timestamps_s[index]),
        color=color,
        depth_m=depth,
        depth_true_m=depth_true,
        mask=mask,
        R=R,
        T=T,
        e=e,
        landmarks_2d=uv,
        landmark_visible=visible,
        landmark_vertex=vertex,
    )
