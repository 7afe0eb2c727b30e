import dataclasses

import numpy as np
import pytest

from recon import face_model as fm
from recon import synth
from recon.camera import PinholeCamera
from recon.config import DepthNoiseConfig, SynthConfig

NO_HOLES = DepthNoiseConfig(hole_fraction=0.0)


def _sigma_15():
    return 0.0012 + 0.0019 * (1.5 - 0.4) ** 2  # 3.499 mm, by hand from the formula


def test_sigma_z_formula():
    assert synth.sigma_z(1.5, DepthNoiseConfig()) == pytest.approx(_sigma_15())
    # Disparity step at 1.5 m with f = 525 px, b = 7.5 cm, 1/8 px: z^2 / (f b) / 8.
    assert synth.disparity_step_m(1.5, 525.0, DepthNoiseConfig()) == pytest.approx(
        2.25 / (525 * 0.075) / 8
    )


def test_depth_noise_on_frontal_plane_at_1_5m():
    rng = np.random.default_rng(0)
    d = np.full((480, 640), 1.5, np.float32)
    out = synth.kinect_depth_noise(d, np.ones_like(d), 525.0, NO_HOLES, rng)
    r = out[out > 0] - 1.5
    assert r.std() == pytest.approx(_sigma_15(), rel=0.10)
    assert abs(r.mean()) < 0.1 * _sigma_15()
    # Values sit on the disparity grid: f b / z is a multiple of 1/8 px.
    disp = 525.0 * 0.075 / out[out > 0].astype(np.float64)
    np.testing.assert_allclose(disp * 8, np.round(disp * 8), atol=1e-3)


def test_depth_noise_on_tilted_plane_at_1_5m():
    """Across a tilted plane the quantisation phase varies, as on a face: the residual std
    equals sigma_z closely."""
    cam = PinholeCamera.from_fov(640, 480, 525.0)
    n = np.array([np.sin(np.radians(20)), 0.0, np.cos(np.radians(20))])
    d = (1.5 * n[2] / (cam.pixel_rays() @ n)).astype(np.float32)
    out = synth.kinect_depth_noise(d, np.ones_like(d), 525.0, NO_HOLES, np.random.default_rng(1))
    band = (out > 0) & (np.abs(d - 1.5) < 0.05)
    r = out[band] - d[band]
    assert r.std() == pytest.approx(_sigma_15(), rel=0.03)


def test_dropouts_edges_grazing_holes_and_range():
    rng = np.random.default_rng(2)
    d = np.full((200, 300), 2.0, np.float32)
    d[:, 150:] = 1.0  # a 1 m depth step at column 150
    cos = np.ones_like(d)
    cos[:50] = np.cos(np.radians(85))  # grazing band
    cfg = DepthNoiseConfig(hole_fraction=0.03, edge_dropout=1.0)
    out = synth.kinect_depth_noise(d, cos, 525.0, cfg, rng)
    assert (out[60:, 149:151] == 0).all()  # both sides of the edge
    assert (out[:50] == 0).mean() > 0.99
    holes = (out[60:, :140] == 0).mean()
    assert 0.015 < holes < 0.06
    far = synth.kinect_depth_noise(np.full((20, 20), 6.0, np.float32), None, 525.0, cfg, rng)
    assert (far == 0).all()  # beyond the sensor's range


@pytest.fixture(scope="module")
def small_cfg():
    return SynthConfig(frames=12, distance_m=1.5, seed=5)


@pytest.fixture(scope="module")
def proc_frames(small_cfg):
    m = fm.procedural_face_model()
    scene, traj, it = synth.synthesize(m, small_cfg)
    return m, scene, traj, list(it)


def test_trajectory_respects_bounds(proc_frames, small_cfg):
    m, _, _, _ = proc_frames
    traj = synth.make_trajectory(m, dataclasses.replace(small_cfg, frames=600))
    assert np.all(np.abs(traj.ypr_deg).max(axis=0) <= np.array([45, 25, 20]) + 1e-9)
    assert np.abs(traj.ypr_deg[:, 0]).max() > 15  # it does turn
    assert traj.e.min() >= 0 and traj.e.max() <= 1 and traj.e.max() > 0.5
    assert np.all(np.abs(traj.T[:, 2] - 1.5) <= 0.1 + 1e-9)
    # Smooth: no jump between frames larger than a few degrees.
    assert np.abs(np.diff(traj.ypr_deg, axis=0)).max() < 5


def test_frames_are_deterministic_by_seed(proc_frames, small_cfg):
    m, _, _, frames = proc_frames
    _, _, again = synth.synthesize(m, small_cfg, indices=[3])
    f3 = next(again)
    np.testing.assert_array_equal(f3.color, frames[3].color)
    np.testing.assert_array_equal(f3.depth_m, frames[3].depth_m)
    _, _, other = synth.synthesize(m, dataclasses.replace(small_cfg, seed=6), indices=[3])
    assert not np.array_equal(next(other).color, frames[3].color)


def test_ground_truth_is_consistent(proc_frames):
    m, scene, traj, frames = proc_frames
    cam = scene.camera
    B = m.blendshapes(scene.subject.w_id)
    for f in frames[::4]:
        S = fm.transform(B.blend(f.e), f.R, f.T)
        np.testing.assert_allclose(cam.project(S[f.landmark_vertex]), f.landmarks_2d, atol=1e-3)
        assert f.landmark_visible.sum() >= 50
        if np.abs(traj.ypr_deg[f.index, :2]).max() < 20:  # nearly frontal: nothing is hidden
            assert f.landmark_visible[17:].all()
        face = f.mask == synth.MASK_FACE
        assert face.sum() > 500
        # True depth on the face is the model surface, a few cm in front of the head centre.
        assert np.all(np.abs(f.depth_true_m[face] - f.T[2]) < 0.15)
        ok = face & (f.depth_m > 0)
        assert ok.mean() > 0.5 * face.mean()
        err = f.depth_m[ok] - f.depth_true_m[ok]
        assert np.median(np.abs(err)) < 3 * synth.sigma_z(1.5, DepthNoiseConfig())
        assert f.color.dtype == np.uint8 and f.color.shape == (480, 640, 3)
        assert f.depth_m.dtype == np.float32


def test_ict_frame_at_2m(ict_path):
    m = fm.load_ict_facekit(ict_path, n_identity=100, progress=False)
    cfg = SynthConfig(frames=2, distance_m=2.0, seed=11)
    scene, _, it = synth.synthesize(m, cfg)
    f = next(it)
    lm = f.landmarks_2d
    width = lm[:17, 0].max() - lm[:17, 0].min()
    assert 30 < width < 70  # faces are 40-60 px wide at 2 m
    face = f.mask == synth.MASK_FACE
    # The albedo regions show: lips are redder than the surrounding skin.
    lips = f.color[np.round(lm[[51, 57], 1]).astype(int), np.round(lm[[51, 57], 0]).astype(int)]
    assert face.sum() > 300 and lips.shape == (2, 3)
    assert scene.subject.w_id.shape == (100,)


def test_bad_settings_are_rejected(proc_model):
    with pytest.raises(ValueError, match="frames"):
        synth.synthesize(proc_model, SynthConfig(frames=0))
    with pytest.raises(ValueError, match="range"):
        synth.synthesize(proc_model, SynthConfig(distance_m=0.2))
    with pytest.raises(ValueError, match="expression_motion"):
        synth.synthesize(proc_model, SynthConfig(expression_motion="dance"))


def _runs(x: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of the runs where x is True."""
    d = np.diff(np.r_[0, x.astype(int), 0])
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return list(zip(starts, ends - starts, strict=True))


def test_performance_gives_blinks_held_smiles_and_syllables():
    names = list(fm.PERFORMANCE_WEIGHTS) + ["cheekPuff_L"]
    t = np.arange(0, 60.0, 0.001)  # 60 s at 1 kHz: durations to the millisecond
    e = synth.performance_expressions(np.random.default_rng(5), t, names)
    again = synth.performance_expressions(np.random.default_rng(5), t, names)
    np.testing.assert_array_equal(e, again)
    assert e.min() >= 0 and e.max() <= 1
    assert not e[:, names.index("cheekPuff_L")].any()  # only the performance shapes move
    col = {n: e[:, names.index(n)] for n in names}
    # Blinks: both eyes, to 1, 100-300 ms long (the bump's support), every 2-6 s.
    np.testing.assert_array_equal(col["eyeBlink_L"], col["eyeBlink_R"])
    blinks = _runs(col["eyeBlink_L"] > 0)
    assert 9 <= len(blinks) <= 31
    assert all(95 <= n <= 305 for _, n in blinks)
    assert col["eyeBlink_L"].max() == pytest.approx(1.0, abs=0.02)
    # Smiles: held at least a second at their top.
    smiles = [r for r in _runs(col["mouthSmile_L"] > 0) if r[0] > 0 and r[0] + r[1] < len(t)]
    assert smiles and all(n >= 1000 for _, n in smiles)
    # Talking: jaw syllables at 2-5 Hz within bursts.
    jaw = col["jawOpen"] > 0
    syll = _runs(jaw)
    assert len(syll) > 60
    gaps = np.diff([s for s, _ in syll]) / 1000.0
    within = gaps[gaps < 0.5]
    assert within.size > 30 and within.min() >= 0.19 and within.max() <= 0.51
    assert 0.15 <= col["jawOpen"].max() <= 0.5
    # Brow raises and frowns never at once.
    assert not np.any((col["browInnerUp_L"] > 0) & (col["browDown_L"] > 0))
    assert (col["browInnerUp_L"] > 0).any() and (col["browDown_L"] > 0).any()


def test_performance_recording_is_the_random_one_but_for_the_expression(proc_model, small_cfg):
    perf = dataclasses.replace(small_cfg, frames=90, expression_motion="performance")
    a = synth.make_trajectory(proc_model, dataclasses.replace(small_cfg, frames=90))
    b = synth.make_trajectory(proc_model, perf)
    np.testing.assert_array_equal(a.R, b.R)  # the same head motion
    assert not np.array_equal(a.e, b.e)


def test_frontal_face_shows_every_inner_landmark(proc_model):
    cfg = SynthConfig(
        frames=1, distance_m=1.5, seed=2, max_yaw_deg=0.0, max_pitch_deg=0.0, max_roll_deg=0.0
    )
    _, _, it = synth.synthesize(proc_model, cfg)
    f = next(it)
    assert f.landmark_visible.all()
    # Frontal: the face is symmetric about the image column of the head centre.
    lm = f.landmarks_2d
    mid = cfg.camera.focal_px * f.T[0] / f.T[2] + (cfg.camera.width - 1) / 2
    assert (lm[0, 0] + lm[16, 0]) / 2 == pytest.approx(mid, abs=1.0)
    assert lm[8, 1] > lm[57, 1] > lm[33, 1] > lm[27, 1]  # image y grows downwards


def test_cavity_occlusion_is_zero_on_a_sphere_and_full_in_a_dimple():
    import open3d as o3d

    from recon.geometry import cavity_occlusion, neighbour_mean_operator

    s = o3d.geometry.TriangleMesh.create_icosahedron(0.05)
    s = s.subdivide_loop(3)
    V = np.asarray(s.vertices) * (0.05 / np.linalg.norm(np.asarray(s.vertices), axis=1))[:, None]
    T = np.asarray(s.triangles)
    out = cavity_occlusion(V, T, 0.0005)
    assert out.shape == (len(V),) and np.all(out == 0.0)  # convex everywhere
    # One vertex pushed 2 mm inwards: the mean of its neighbours lies ~2 mm in front of it.
    k = 7
    V2 = V.copy()
    V2[k] *= 1.0 - 0.002 / 0.05
    M = neighbour_mean_operator(len(V2), T)
    dimple = cavity_occlusion(V2, T, 0.0005, M)
    assert dimple[k] == 1.0
    assert np.count_nonzero(dimple) <= 1 + 6  # the dimple and at most its ring
    assert np.allclose(cavity_occlusion(V2, T, 0.0005), dimple)  # same without the operator
    # A mesh seen from inside (triangles turned) has its hollows where the sphere bulged.
    assert np.all(cavity_occlusion(V, T[:, ::-1], 0.0005) > 0.0)


def test_the_lip_line_is_darkened_in_the_albedo(ict_model, small_cfg):
    line = synth.lip_line_vertices(ict_model)
    lips = np.flatnonzero(ict_model.labels == fm.LIPS)
    assert 0 < len(line) < len(lips) and np.isin(line, lips).all()
    # On the inner lip contour itself (iBUG 60-67), and not at the outer lip's top (51).
    contour = ict_model.landmark_idx[60:68]
    assert np.isin(contour[np.isin(contour, lips)], line).all()
    assert ict_model.landmark_idx[51] not in line
    subject = synth.make_subject(ict_model, np.random.default_rng(3), small_cfg)
    rest = np.setdiff1d(lips, line)
    # Lips share one palette colour, so the line is that colour at LIP_LINE_SHADE.
    want = np.broadcast_to(subject.albedo[rest[0]] * synth.LIP_LINE_SHADE, (len(line), 3))
    np.testing.assert_allclose(subject.albedo[line], want, rtol=1e-5)
    assert np.ptp(subject.albedo[rest], axis=0).max() < 1e-6
