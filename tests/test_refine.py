import dataclasses

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from recon import face_model as fm
from recon import synth
from recon.camera import PinholeCamera
from recon.config import RefineConfig, SynthConfig
from recon.fitting import FaceParams, SubjectRig, landmark_terms, plane_terms
from recon.geometry import head_rotation, rotation_angle_deg, so3_exp
from recon.refine import (
    CHEEK_CONTOUR_68,
    alpha_e_weights,
    box_qp,
    brow_coupling_matrix,
    depth_offset,
    icp_pairs,
    l1_scales,
    prepare_cloud,
    projective_pairs,
    refine,
)


def _fd_check(fun, J, n, h=1e-7):
    num = np.stack(
        [(fun(np.eye(n)[k] * h) - fun(-np.eye(n)[k] * h)) / (2 * h) for k in range(n)], axis=1
    )
    return np.abs(num - J).max() / np.abs(J).max()


def test_jacobians_match_finite_differences(rng):
    cam = PinholeCamera(500.0, 520.0, 300.0, 200.0, 640, 480)
    V = rng.normal(size=(10, 3)) * 0.05
    dB = rng.normal(size=(4, 10, 3)) * 0.01
    e = rng.uniform(0, 1, 4)
    p = FaceParams(head_rotation(0.2, 0.1, 0.05), np.array([0.01, 0.02, 1.5]), e)
    lm = rng.normal(size=(10, 2)) * 3 + 300
    d = V @ p.R.T + p.T + rng.normal(size=(10, 3)) * 0.01
    n = rng.normal(size=(10, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)

    def at(x):
        return FaceParams(p.R @ so3_exp(x[:3]), p.T + x[3:6], e + x[6:]), V + np.tensordot(
            x[6:], dB, 1
        )

    t = landmark_terms(V, dB, p, lm, cam)
    f = lambda x: landmark_terms(at(x)[1], dB, at(x)[0], lm, cam).r  # noqa: E731
    assert _fd_check(f, np.c_[t.J_pose, t.J_e], 10) < 1e-6
    t = plane_terms(V, dB, p, d, n)
    f = lambda x: plane_terms(at(x)[1], dB, at(x)[0], d, n).r  # noqa: E731
    assert _fd_check(f, np.c_[t.J_pose, t.J_e], 10) < 1e-6


def test_box_qp_is_exact(rng):
    for _ in range(50):
        n = int(rng.integers(2, 40))
        J = rng.normal(size=(n + 30, n))
        r = rng.normal(size=n + 30) * 3
        e = rng.uniform(0, 1, n) * (rng.random(n) < 0.5)
        ref = lsq_linear(J, -r, bounds=(-e, 1 - e), method="bvls").x
        x = box_qp(J.T @ J, J.T @ r, -e, 1 - e)
        assert np.all(x >= -e - 1e-12) and np.all(x <= 1 - e + 1e-12)

        def f(z, J=J, r=r):
            return np.sum((J @ z + r) ** 2)

        assert f(x) <= f(ref) * (1 + 1e-9) + 1e-12


@pytest.fixture(scope="module")
def clean_frame(proc_model):
    cfg = SynthConfig(
        frames=1,
        distance_m=1.0,
        seed=4,
        noise=dataclasses.replace(SynthConfig().noise, enabled=False),
        max_yaw_deg=20,
        max_pitch_deg=10,
        max_roll_deg=5,
    )
    scene, _, it = synth.synthesize(proc_model, cfg)
    return scene, next(it)


@pytest.mark.parametrize("projective_iters", [0, 1])
def test_refine_recovers_pose_from_landmarks_and_depth(proc_model, clean_frame, projective_iters):
    """Nearest-neighbour pairs throughout (the paper), or the default's last alternation on
    projective pairs."""
    scene, f = clean_frame
    rig = SubjectRig(proc_model, scene.subject.w_id)
    init = FaceParams(f.R @ so3_exp([0.03, -0.04, 0.02]), f.T + [0.01, -0.008, 0.02], f.e)
    cfg = RefineConfig(projective_iters=projective_iters)
    cloud = prepare_cloud(f.depth_m, scene.camera, rig, init, cfg)
    assert len(cloud.points) > 500
    res = refine(rig, scene.camera, cloud, init, f.landmarks_2d, cfg)
    p = res.params
    assert rotation_angle_deg(p.R, f.R) < 0.5
    assert np.linalg.norm(p.T - f.T) < 0.002
    assert res.after.e2d < res.before.e2d and res.after.e3d < res.before.e3d
    assert res.n_pairs_mean > 100
    assert np.all((p.e >= 0) & (p.e <= 1))


def test_projective_alternations_take_their_own_depth_weight(proc_model, clean_frame):
    """``projective_noise_ref_m`` weighs the projective alternations: with every alternation
    projective it acts exactly as ``noise_ref_m`` would, and the weight does change the fit."""
    scene, f = clean_frame
    rig = SubjectRig(proc_model, scene.subject.w_id)
    init = FaceParams(f.R @ so3_exp([0.03, -0.04, 0.02]), f.T + [0.01, -0.008, 0.02], f.e)
    base = RefineConfig(projective_iters=RefineConfig().outer_iters)
    cloud = prepare_cloud(f.depth_m, scene.camera, rig, init, base)

    def fit(**kw):
        cfg = dataclasses.replace(base, **kw)
        return refine(rig, scene.camera, cloud, init, f.landmarks_2d, cfg).params

    weak = fit(noise_ref_m=0.5, projective_noise_ref_m=0.0)  # at 1 m: (0.5 / 1)^4 of w3D
    own = fit(noise_ref_m=2.0, projective_noise_ref_m=0.5)
    full = fit(noise_ref_m=2.0, projective_noise_ref_m=0.0)
    np.testing.assert_array_equal(own.R, weak.R)
    np.testing.assert_array_equal(own.T, weak.T)
    assert np.abs(full.T - weak.T).max() > 1e-5


def test_depth_fixes_what_landmarks_cannot(proc_model, clean_frame):
    """Landmarks biased by one pixel: the 2D-only fit lands off in depth; E3D pulls it back."""
    scene, f = clean_frame
    rig = SubjectRig(proc_model, scene.subject.w_id)
    lm = f.landmarks_2d + (f.landmarks_2d - f.landmarks_2d.mean(0)) * 0.04  # a 4 % larger face
    cfg = RefineConfig(expr_iters=0)
    cloud = prepare_cloud(f.depth_m, scene.camera, rig, FaceParams(f.R, f.T, f.e), cfg)
    init = FaceParams(f.R, f.T, f.e)
    rgb = refine(rig, scene.camera, cloud, init, lm, cfg, use_3d=False).params
    both = refine(rig, scene.camera, cloud, init, lm, cfg).params
    assert abs(rgb.T[2] - f.T[2]) > 0.02  # the bigger face looks nearer
    assert abs(both.T[2] - f.T[2]) < 0.25 * abs(rgb.T[2] - f.T[2])


def test_expressions_stay_in_bounds(proc_model, clean_frame):
    scene, f = clean_frame
    rig = SubjectRig(proc_model, scene.subject.w_id)
    lm = f.landmarks_2d + np.random.default_rng(0).normal(size=(68, 2)) * 3.0
    init = FaceParams(f.R, f.T, np.full(proc_model.n_exp, 0.5, np.float32))
    res = refine(rig, scene.camera, None, init, lm, RefineConfig(outer_iters=4))
    assert np.all((res.params.e >= 0) & (res.params.e <= 1))
    assert res.after.e2d < res.before.e2d


def test_projective_pairs_see_the_whole_offset_where_nearest_neighbours_shrink_it(
    proc_model, clean_frame
):
    """The model sits 6 mm behind the true surface and the depth has 4 mm of noise. A nearest
    neighbour is picked for being close to the model, so it under-reads the offset; the window
    mean on the vertex's ray does not depend on the model and reads it whole."""
    scene, f = clean_frame
    rig = SubjectRig(proc_model, scene.subject.w_id)
    off = np.array([0.0, 0.0, 0.006])
    p = FaceParams(f.R, f.T + off, f.e)
    noisy = f.depth_m + np.random.default_rng(3).normal(0, 0.004, f.depth_m.shape)
    noisy[~np.isfinite(f.depth_m) | (f.depth_m <= 0)] = 0
    cfg = RefineConfig(max_cloud_points=100000)
    cloud = prepare_cloud(noisy.astype(np.float32), scene.camera, rig, p, cfg)

    def along_view(pairs):
        S = rig.fit.blend_rows(p.e, pairs.rows) @ np.asarray(p.R).T + p.T
        view = S / np.linalg.norm(S, axis=1, keepdims=True)
        return float(np.median(np.einsum("kc,kc->k", S - pairs.d, view)))

    rng = np.random.default_rng(0)
    proj = projective_pairs(rig, p, cloud, scene.camera, cfg, rng, 400, radius_px=2)
    nn = icp_pairs(rig, p, cloud, cfg, np.random.default_rng(0), n_samples=400)
    assert len(proj.rows) > 200 and len(nn.rows) > 200
    assert np.allclose(np.linalg.norm(proj.n, axis=1), 1, atol=1e-5)
    assert abs(along_view(proj) - 0.006) < 0.001
    assert along_view(nn) < 0.6 * along_view(proj)


def test_a_start_off_in_depth_is_moved_to_where_the_depth_says_the_face_is(proc_model, clean_frame):
    """A start 7 cm behind the face, on the same camera rays (it projects where the face is,
    but smaller): too few ICP pairs lie within max_pair_dist_m, and the landmarks drawn from that
    start do not move it. The depth's offset is read off the crop, and the tracker's refinement
    starts again there and finds the face."""
    from recon.config import Config
    from recon.tracker import _refine_from

    scene, f = clean_frame
    rig = SubjectRig(proc_model, scene.subject.w_id)
    cam = scene.camera
    z = float(f.T[2])
    start = FaceParams(f.R, f.T * ((z + 0.07) / z), f.e)
    cfg = Config()
    cloud = prepare_cloud(f.depth_m, cam, rig, start, cfg.refine)
    pairs = icp_pairs(rig, start, cloud, cfg.refine, np.random.default_rng(0))
    assert len(pairs.rows) < cfg.tracker.lost_min_pairs
    # Coarse (the start is smaller in the image, so its pixels see other points of the face),
    # well inside the pairs' reach.
    assert abs(depth_offset(rig, start, cloud, cam, np.random.default_rng(0)) + 0.07) < 0.01
    # No depth in the crop: nothing to read.
    empty = prepare_cloud(np.zeros_like(f.depth_m), cam, rig, start, cfg.refine)
    assert np.isnan(depth_offset(rig, start, empty, cam, np.random.default_rng(0)))

    timing = {"refine": 0.0}
    p_star, _, _, res = _refine_from(
        start, rig, f.depth_m, cam, cfg, None, True, np.random.default_rng(0), timing
    )
    assert res.n_pairs_mean >= cfg.tracker.lost_min_pairs
    assert abs(float(p_star.T[2]) - z) < 0.01  # P* moved to the depth ...
    assert np.linalg.norm(res.params.T - f.T) < 0.005  # ... and the fit found the face
    # A start already on the face is refined as before (no second start).
    on, _, _, res_on = _refine_from(
        FaceParams(f.R, f.T, f.e),
        rig,
        f.depth_m,
        cam,
        cfg,
        None,
        True,
        np.random.default_rng(0),
        timing,
    )
    assert np.array_equal(on.T, f.T) and res_on.n_pairs_mean >= cfg.tracker.lost_min_pairs


def test_restart_score_counts_vertices_without_a_pair():
    """A start that sees little of the cloud has a small mean E3D over its few pairs; the
    restart score charges every unpaired sample vertex the lost-frame residual instead."""
    from recon.config import Config
    from recon.refine import Energies, RefineResult
    from recon.tracker import _score

    cfg = Config()
    n_d = cfg.refine.n_icp

    def result(e3d, pairs):
        E = Energies(e2d=1.0, e3d=e3d, ereg=0.0)
        return RefineResult(None, E, E, None, pairs)

    full = result(25.0, n_d)
    few = result(20.0, n_d // 8)
    assert _score(full, cfg, True) == 1.0 + cfg.refine.w3d_pose * 25.0
    assert _score(few, cfg, True) > _score(full, cfg, True)
    assert _score(few, cfg, False) == _score(full, cfg, False) == 1.0


def test_depth_weight_falls_with_the_depth_noise_variance():
    """The weight falls as z^-4 (sigma ~ z^2) from the reference distance; capped at 1 (the
    refinement) nearer faces keep it; a reference of 0 keeps it constant."""
    from recon.refine import depth_noise_weight

    assert depth_noise_weight(1.5, 1.5, cap=1.0) == pytest.approx(1.0)
    assert depth_noise_weight(1.5, 3.0, cap=1.0) == pytest.approx(1 / 16)
    assert depth_noise_weight(1.5, 0.75, cap=1.0) == 1.0  # nearer faces keep the paper's w3D
    assert depth_noise_weight(2.5, 1.25) == pytest.approx(16.0)  # uncapped (the identity)
    assert depth_noise_weight(0.0, 3.0) == 1.0
    assert depth_noise_weight(1.5, 0.0, cap=1.0) == 1.0  # no distance known: unscaled


def test_cloud_normals_face_the_camera_and_come_from_the_nearest_estimated_point():
    """A tilted plane: every point's normal is the plane's, turned towards the camera, also
    where the estimate ran on a subset; and each point's normal is its nearest subset point's."""
    from recon.refine import DepthCloud, _cloud_normals

    cam = PinholeCamera.from_fov(160, 120, 140.0)
    v, u = np.mgrid[0:120, 0:160].astype(np.float64)
    x, y = (u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy
    n_true = np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0])
    z = n_true[2] / (n_true[0] * x + n_true[1] * y + n_true[2])  # the plane n . X = n_z
    assert (z > 0.5).all() and (z < 2.0).all()
    pts = np.stack([x * z, y * z, z], -1).reshape(-1, 3).astype(np.float32)
    j = np.random.default_rng(0).choice(len(pts), 500, replace=False)
    # Every 3rd point of the 160-wide rows is not a set of columns: the plane is seen whole.
    for max_points, step in ((0, 1), (6400, 3), (2000, 10)):
        normals, k, nns = _cloud_normals(pts, RefineConfig(normal_max_points=max_points))
        assert k == step
        cloud = DepthCloud(pts, object(), (0, 120, 0, 160), None, normals, k, nns)
        n = cloud.normals_of(j)
        assert (np.einsum("ij,ij->i", n, pts[j]) < 0).all()  # towards the camera
        assert np.allclose(cloud.normals[j], n)
        if step < 10:
            assert np.allclose(n, n_true, atol=1e-3)
        if step > 1:  # the nearest subset point's normal, turned to the camera
            sub = pts[::step]
            near = np.argmin(((pts[j, None] - sub[None]) ** 2).sum(-1), axis=1)
            own = normals[near] * np.where((normals[near] * pts[j]).sum(1) > 0, -1, 1)[:, None]
            assert np.allclose(n, own, atol=1e-6)


def test_the_chin_landmarks_do_not_open_the_jaw_where_there_is_depth(ict_model):
    """Landmarks of a shut mouth with the chin's five points read 3 px low (as the face mesh's
    are on renders): with ``e_chin_weight`` 1 the expression step opens the jaw to meet them,
    with the default 0 it does not where the frame has depth, while a jaw that really opens is
    still read from the lips and the depth. Without depth the chin always counts (weight 1):
    there it is the jaw's best evidence, and the 0 changes nothing."""
    assert RefineConfig().e_chin_weight == 0.0
    names = tuple(ict_model.expression_names)
    jaw = names.index("jawOpen")
    still_read = _still_face_reader(ict_model, seed=11)
    shut = np.zeros(len(names), np.float32)
    low = np.array([0.0, 3.0])

    def jaw_read(e, jitter, weight, depth=True):
        return float(
            still_read(RefineConfig(e_chin_weight=weight), e, slice(6, 11), jitter, depth)[jaw]
        )

    # 0.078 against 0.029 (0.086 / 0.036 with the jaw's sparse-prior scale at 2; over 0.1
    # against under 0.03 with the e step's depth weight at 1 and the performance weights' pull
    # at 0.3)
    assert jaw_read(shut, low, 1.0) > max(0.06, 2 * jaw_read(shut, low, 0.0))
    assert jaw_read(shut, low, 0.0) < 0.05
    opened = shut.copy()
    opened[jaw] = 0.5
    assert jaw_read(opened, 0.0, 0.0) > 0.35
    assert jaw_read(shut, low, 0.0, depth=False) == jaw_read(shut, low, 1.0, depth=False) > 0.1


def test_the_jaw_contour_does_not_hold_back_a_smile_where_there_is_depth(ict_model):
    """A smile of 0.8 whose jaw contour landmarks (iBUG 1-6, 12-17) stay where the neutral face
    has them (the face mesh's contour follows a smile's widening cheeks at about half their
    move): with ``e_contour_weight`` 1 the expression step, meeting the contour too, reads the
    smile shorter than with the default 0, which reads it from the mouth and the depth; without
    depth the contour always counts and the setting changes nothing."""
    assert RefineConfig().e_contour_weight == 0.0
    names = tuple(ict_model.expression_names)
    smile = [names.index(n) for n in ("mouthSmile_L", "mouthSmile_R")]
    still_read = _still_face_reader(ict_model, seed=11)
    e = np.zeros(len(names), np.float32)
    e[smile] = 0.8

    def smile_read(weight, depth=True):
        c = RefineConfig(e_contour_weight=weight)
        return float(np.mean(still_read(c, e, CHEEK_CONTOUR_68, 0.0, depth, held=True)[smile]))

    held_back, free = smile_read(1.0), smile_read(0.0)
    assert free > held_back + 0.015 and free > 0.7  # 0.766 against 0.738
    assert smile_read(1.0, depth=False) == smile_read(0.0, depth=False)


def test_the_brows_sparse_prior_falls_with_distance(proc_model, clean_frame):
    """Beyond ``e_l1_brow_ref_m`` the brows' L1 is scaled by (ref / z)^2 (their pull on E2D in
    pixels falls so); other weights keep it. A brow raise of 0.6 seen at 2.5 m is read nearer
    its size with the scaling than with a constant L1, and the jaw is read alike either way
    (this model's brows move its landmarks by under 0.5 px there, so the L1 is 0.01 here: at
    the default 0.2 neither reads them)."""
    names = tuple(proc_model.expression_names)
    brows = [i for i, n in enumerate(names) if n.startswith("brow")]
    cfg = RefineConfig(
        e_l1_mouth_scale=1.0,
        e_l1_jaw_scale=1.0,
        e_l1_brow_down_scale=1.0,
        e_l1_smile_scale=1.0,
        e_brow_coupling=0.0,  # the inner brows are raised alone here
    )
    assert cfg.e_l1_brow_ref_m == RefineConfig().e_l1_brow_ref_m == 1.5
    s = l1_scales(names, cfg, 2.5)
    np.testing.assert_allclose(s[brows], (1.5 / 2.5) ** 2)
    np.testing.assert_allclose(np.delete(s, brows), 1.0)
    np.testing.assert_allclose(l1_scales(names, cfg, 1.2), 1.0)  # nearer than the reference
    off = dataclasses.replace(cfg, e_l1_brow_ref_m=0.0)
    np.testing.assert_allclose(l1_scales(names, off, 2.5), 1.0)

    scene, f = clean_frame
    rig = SubjectRig(proc_model, scene.subject.w_id)
    T = np.asarray(f.T) * (2.5 / float(f.T[2]))  # the same head at 2.5 m
    e = np.zeros(len(names), np.float32)
    e[brows[:2]] = 0.6  # browInnerUp_L / _R
    jaw = names.index("jawOpen")
    e[jaw] = 0.4
    lm = rig.landmarks_2d(FaceParams(f.R, T, e), scene.camera, with_d=False)
    start = FaceParams(f.R, T, np.zeros(len(names), np.float32))

    def read(c):
        return refine(rig, scene.camera, None, start, lm, c).params.e

    scaled = read(dataclasses.replace(cfg, e_l1=0.01))
    const = read(dataclasses.replace(off, e_l1=0.01))
    assert scaled[brows[:2]].mean() > const[brows[:2]].mean() + 0.1
    assert abs(scaled[brows[:2]].mean() - 0.6) < abs(const[brows[:2]].mean() - 0.6)
    assert abs(scaled[jaw] - const[jaw]) < 0.02


def test_the_brows_own_pull_towards_p_star(proc_model, clean_frame):
    """``alpha_e_brow`` is the brows' ``alpha_e`` (the other performance weights have
    ``alpha_e_performance``, the rest ``alpha_e``); a brow raise of 0.6 seen at 1.5 m reads
    smaller under a stronger pull, and the jaw reads alike."""
    names = tuple(proc_model.expression_names)
    brows = [i for i, n in enumerate(names) if n in fm.BROW_WEIGHTS]
    perf = [i for i, n in enumerate(names) if n in fm.PERFORMANCE_WEIGHTS and i not in brows]
    rest = [i for i, n in enumerate(names) if n not in fm.PERFORMANCE_WEIGHTS]
    assert brows and perf
    cfg = RefineConfig(alpha_e=10.0, alpha_e_performance=0.1, alpha_e_brow=0.3)
    a = alpha_e_weights(names, cfg)
    np.testing.assert_allclose(a[brows], 0.3)
    np.testing.assert_allclose(a[perf], 0.1)
    np.testing.assert_allclose(a[rest], 10.0)

    scene, f = clean_frame
    rig = SubjectRig(proc_model, scene.subject.w_id)
    T = np.asarray(f.T) * (1.5 / float(f.T[2]))
    e = np.zeros(len(names), np.float32)
    inner = [i for i in brows if names[i].startswith("browInnerUp")]
    e[inner] = 0.6
    jaw = names.index("jawOpen")
    e[jaw] = 0.4
    lm = rig.landmarks_2d(FaceParams(f.R, T, e), scene.camera, with_d=False)
    start = FaceParams(f.R, T, np.zeros(len(names), np.float32))
    base = RefineConfig(e_l1=0.0, e_brow_coupling=0.0)

    def read(brow_alpha):
        c = dataclasses.replace(base, alpha_e_brow=brow_alpha)
        return refine(rig, scene.camera, None, start, lm, c, star=start).params.e

    free, pulled = read(0.0), read(1000.0)
    assert free[inner].mean() > 0.4
    assert pulled[inner].mean() < 0.5 * free[inner].mean()
    assert abs(free[jaw] - pulled[jaw]) < 0.05


def _still_face_reader(model, seed: int):
    """A still frontal ICT face at 2 m (no sensor noise): ``read(cfg, e_true, rows, jitter,
    depth, held)`` renders it with expression ``e_true``, adds ``jitter`` to the true landmarks'
    ``rows`` (``held``: puts them where the neutral face has them) and returns the refinement's
    expression from a neutral start (with the frame's depth, or without)."""
    quiet = dataclasses.replace(SynthConfig().noise, enabled=False)
    sc = SynthConfig(frames=1, distance_m=2.0, seed=seed, noise=quiet)
    scene = synth.make_scene(model, sc)
    rig = SubjectRig(model, scene.subject.w_id)
    R, T = head_rotation(0.0, 0.0, 0.0), np.array([0.0, 0.0, 2.0])

    def render(e):
        E = np.asarray(e, np.float32)[None]
        tr = synth.Trajectory(np.zeros(1), R[None], T[None], E, np.zeros((1, 3)))
        return synth.render_frame(model, scene, tr, 0, sc)

    def read(c, e_true, rows, jitter, depth=True, held=False):
        f = render(e_true)
        start = FaceParams(R, T, np.zeros(len(e_true), np.float32))
        cloud = prepare_cloud(f.depth_m, scene.camera, rig, start, c) if depth else None
        lm = f.landmarks_2d.copy()
        if held:
            lm[rows] = render(np.zeros_like(e_true)).landmarks_2d[rows]
        lm[rows] += jitter
        return refine(rig, scene.camera, cloud, start, lm, c).params.e

    return read


def test_the_mouths_shapes_need_more_evidence(ict_model):
    """``e_l1_mouth_scale`` multiplies ``e_l1`` on the mouth's shapes (funnel, pucker, drawn
    aside) only, and only where there is depth. On a
    still ICT face rendered at 2 m (no sensor noise) with the mouth's landmarks jittered (the
    face mesh's noise there: the mouth as a whole 0.7 px, each point 0.3 px) the four read
    at least a fifth less with the scale than without, and a mouth drawn aside by 0.4 is still
    read, by more than half of what the plain L1 reads; without depth the scale changes nothing."""
    names = tuple(ict_model.expression_names)
    mouth = [names.index(n) for n in ("mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight")]
    # theirs: the next tests
    cfg = RefineConfig(e_l1_jaw_scale=1.0, e_l1_brow_down_scale=1.0, e_l1_smile_scale=1.0)
    k = cfg.e_l1_mouth_scale
    assert k > 1
    s = l1_scales(names, cfg, 1.5)  # at the brows' reference distance: the brows keep 1
    np.testing.assert_allclose(s[mouth], k)
    np.testing.assert_allclose(np.delete(s, mouth), 1.0)
    np.testing.assert_allclose(l1_scales(names, cfg, 0.5)[mouth], k)
    np.testing.assert_allclose(l1_scales(names, cfg, 1.5, with_depth=False), 1.0)
    plain = dataclasses.replace(cfg, e_l1_mouth_scale=1.0)
    np.testing.assert_allclose(l1_scales(names, plain, 1.5), 1.0)

    still_read = _still_face_reader(ict_model, seed=7)
    rng = np.random.default_rng(5)

    def read(c, e_true, jitter, depth=True):
        return still_read(c, e_true, slice(48, 68), jitter, depth)[mouth]

    still = np.zeros(len(names), np.float32)
    noisy = [rng.normal(0.0, 0.7, 2) + rng.normal(0.0, 0.3, (20, 2)) for _ in range(6)]
    with_scale = np.mean([read(cfg, still, j).sum() for j in noisy])
    without = np.mean([read(plain, still, j).sum() for j in noisy])
    assert with_scale < 0.8 * without
    np.testing.assert_allclose(
        read(cfg, still, noisy[0], depth=False), read(plain, still, noisy[0], depth=False)
    )
    aside = still.copy()
    aside[mouth[2]] = 0.4  # mouthLeft
    scaled, unscaled = read(cfg, aside, 0.0)[2], read(plain, aside, 0.0)[2]
    assert scaled > 0.5 * unscaled > 0.05


def test_the_jaw_needs_more_evidence_where_there_is_depth(ict_model):
    """``e_l1_jaw_scale`` multiplies ``e_l1`` on ``jawOpen`` only, and only where there is
    depth. On a still ICT face rendered at 2 m (no sensor noise) with the chin's and the lower
    lip's landmarks jittered (the face mesh's noise there) the jaw reads less with the scale
    than without, a jaw opened by 0.3 is still read (over 0.7 of the plain read), and without
    depth the scale changes nothing."""
    names = tuple(ict_model.expression_names)
    jaw = names.index("jawOpen")
    cfg = RefineConfig()
    k = cfg.e_l1_jaw_scale
    assert k > 1
    s = l1_scales(names, cfg, 1.5)
    assert s[jaw] == k
    assert l1_scales(names, cfg, 1.5, with_depth=False)[jaw] == 1.0
    plain = dataclasses.replace(cfg, e_l1_jaw_scale=1.0)
    np.testing.assert_allclose(np.delete(s, jaw), np.delete(l1_scales(names, plain, 1.5), jaw))

    still_read = _still_face_reader(ict_model, seed=8)
    rng = np.random.default_rng(6)
    lower = [5, 6, 7, 8, 9, 10, 11, 55, 56, 57, 58, 59, 65, 66, 67]

    def read(c, jaw_true, jitter, depth=True):
        e = np.zeros(len(names), np.float32)
        e[jaw] = jaw_true
        return float(still_read(c, e, lower, jitter, depth)[jaw])

    noisy = [
        np.array([0.0, 1.0]) * rng.normal(0.4, 0.2) + rng.normal(0.0, 0.2, (15, 2))
        for _ in range(6)
    ]
    with_scale = np.mean([read(cfg, 0.0, j) for j in noisy])
    without = np.mean([read(plain, 0.0, j) for j in noisy])
    # 0.010 against 0.018 at the scale of 4 (0.016 / 0.018 at 2; 0.015 / 0.020 at w3d_expr 1)
    assert with_scale < 0.9 * without
    assert read(cfg, 0.0, noisy[0], depth=False) == read(plain, 0.0, noisy[0], depth=False)
    scaled, unscaled = read(cfg, 0.3, 0.0), read(plain, 0.3, 0.0)
    assert scaled > 0.7 * unscaled > 0.1


def test_a_frown_keeps_no_sparse_prior_where_there_is_depth(ict_model):
    """``e_l1_brow_down_scale`` multiplies the brows' ``e_l1`` on ``browDown_L/R`` only, and
    only where there is depth. On a still ICT face rendered at 2 m (no sensor noise) a frown of
    0.6 reads at least 0.4 with the default (0; measured 0.64) and under the other brows' prior
    less than 0.6 of that (0.29); the cost: the still face with its brows' landmarks jittered
    by the face mesh's noise reads a frown (0.05 on average, none under the prior), which stays
    under a sixth of the true frown's read. Without depth the scale changes nothing."""
    names = tuple(ict_model.expression_names)
    frown = [names.index(n) for n in ("browDown_L", "browDown_R")]
    cfg = RefineConfig()
    assert cfg.e_l1_brow_down_scale == 0.0
    plain = dataclasses.replace(cfg, e_l1_brow_down_scale=1.0)
    s, s_plain = l1_scales(names, cfg, 2.0), l1_scales(names, plain, 2.0)
    np.testing.assert_allclose(s[frown], 0.0)
    np.testing.assert_allclose(np.delete(s, frown), np.delete(s_plain, frown))
    np.testing.assert_allclose(s_plain[frown], (1.5 / 2.0) ** 2)  # the brows' own factor
    np.testing.assert_allclose(
        l1_scales(names, cfg, 2.0, with_depth=False), l1_scales(names, plain, 2.0, with_depth=False)
    )

    still_read = _still_face_reader(ict_model, seed=9)
    e = np.zeros(len(names), np.float32)
    e[frown] = 0.6
    read, read_plain = (still_read(c, e, slice(0, 0), 0.0)[frown].mean() for c in (cfg, plain))
    assert read > 0.4
    assert read_plain < 0.6 * read
    rng = np.random.default_rng(7)
    still = np.zeros(len(names), np.float32)
    jitters = [rng.normal(0.0, 0.3, (10, 2)) for _ in range(4)]
    false = [still_read(cfg, still, slice(17, 27), j)[frown].mean() for j in jitters]
    assert np.mean(false) < 0.15 * read
    np.testing.assert_allclose(
        still_read(cfg, e, slice(0, 0), 0.0, depth=False),
        still_read(plain, e, slice(0, 0), 0.0, depth=False),
    )


def test_the_smile_keeps_no_sparse_prior(ict_model):
    """``e_l1_smile_scale`` (default 0) multiplies ``e_l1`` on ``mouthSmile_L/R`` only, with
    depth or without. On a still ICT face rendered at 2 m (no sensor noise) a smile of 0.5
    reads within 0.06 of its size with the default and at least 0.05 smaller under the common
    L1 (measured: 0.46 against 0.28 from the landmarks alone, 0.50 against 0.43 with depth)."""
    names = tuple(ict_model.expression_names)
    smile = [names.index(n) for n in fm.SMILE_WEIGHTS]
    cfg = RefineConfig()
    assert cfg.e_l1_smile_scale == 0.0
    plain = dataclasses.replace(cfg, e_l1_smile_scale=1.0)
    for depth in (True, False):
        s, s_plain = l1_scales(names, cfg, 2.0, depth), l1_scales(names, plain, 2.0, depth)
        np.testing.assert_allclose(s[smile], 0.0)
        np.testing.assert_allclose(np.delete(s, smile), np.delete(s_plain, smile))
    still_read = _still_face_reader(ict_model, seed=10)
    e = np.zeros(len(names), np.float32)
    e[smile] = 0.5
    for depth in (True, False):
        read, read_plain = (
            still_read(c, e, slice(0, 0), 0.0, depth)[smile].mean() for c in (cfg, plain)
        )
        assert abs(read - 0.5) < 0.06
        assert read_plain < read - 0.05


def test_the_inner_and_outer_brows_are_read_together(ict_model):
    """``e_brow_coupling`` (default 3) weighs ``(browInnerUp_X - browOuterUp_X)^2`` per side.
    On a still ICT face rendered at 2 m with depth (no sensor noise), a brow raise of 0.6
    (inner and outer) reads the inner brows within 0.05 of the outer ones and nearer 0.6 than
    without the coupling (measured: 0.40 / 0.40 against 0.23 / 0.52). What it costs: the inner
    brows raised alone by 0.6 read under 0.1 (0.03; 0.17 without it)."""
    names = tuple(ict_model.expression_names)
    inner = [names.index(f"browInnerUp_{s}") for s in "LR"]
    outer = [names.index(f"browOuterUp_{s}") for s in "LR"]
    C = brow_coupling_matrix(names)
    assert C.shape == (2, len(names))
    for row, (i, o) in zip(C, zip(inner, outer, strict=True), strict=True):
        assert row[i] == 1.0 and row[o] == -1.0 and np.count_nonzero(row) == 2
    cfg = RefineConfig()
    assert cfg.e_brow_coupling == 3.0
    free = dataclasses.replace(cfg, e_brow_coupling=0.0)
    still_read = _still_face_reader(ict_model, seed=10)
    raise_ = np.zeros(len(names), np.float32)
    raise_[inner + outer] = 0.6
    r, r_free = (still_read(c, raise_, slice(0, 0), 0.0) for c in (cfg, free))
    assert np.abs(r[inner] - r[outer]).max() < 0.05
    assert np.abs(r[inner] - 0.6).max() < np.abs(r_free[inner] - 0.6).min()
    alone = np.zeros(len(names), np.float32)
    alone[inner] = 0.6
    r, r_free = (still_read(c, alone, slice(0, 0), 0.0) for c in (cfg, free))
    assert r[inner].max() < 0.1 < r_free[inner].min()
