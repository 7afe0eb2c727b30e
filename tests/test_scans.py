"""Out-of-model faces (recon.scans, recon.scan_render, pipeline.bench_scans): the SFM parser,
the james loader, canonicalisation, texture sampling and rendered ground truth."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from pipeline import bench_scans
from pipeline.bench_real import data_dir
from recon import face_model as fm
from recon import scans, synth
from recon.camera import PinholeCamera
from recon.config import SynthConfig
from recon.geometry import head_rotation, so3_exp
from recon.metrics import point_to_surface_m
from recon.render import render_mesh
from recon.scan_render import render_scan_frame, scan_scene, scan_trajectory

FRONTAL_T = np.array([0.0, 0.0, 1.5])


@pytest.fixture(scope="module")
def sfm_files() -> bench_scans.SfmFiles:
    return bench_scans.load_sfm(data_dir() / "sfm")


@pytest.fixture(scope="module")
def james(ict_model) -> scans.Scan:
    return bench_scans.load_james(data_dir() / "james", ict_model)


@pytest.fixture(scope="module")
def sfm_subject(sfm_files, ict_model) -> scans.Scan:
    return bench_scans.sfm_subject(sfm_files, ict_model, 310)


@pytest.fixture
def cam() -> PinholeCamera:
    return PinholeCamera.from_fov(640, 480, 525.0)


# --------------------------------------------------------------------------------------------
# Parsers


def test_sfm_shape_model_parses_with_known_sizes(sfm_files):
    m = sfm_files.shape_model
    assert m.mean.shape == (3448, 3)
    assert m.triangles.shape == (6736, 3)
    assert m.triangles.min() == 0 and m.triangles.max() == 3447
    assert m.basis.shape == (3 * 3448, 63) and m.eigenvalues.shape == (63,)
    # The stored basis is orthonormal (eos keeps the orthonormal one and rescales on load).
    np.testing.assert_allclose(m.basis.T @ m.basis, np.eye(63), atol=1e-4)
    assert np.all(np.diff(m.eigenvalues) <= 0) and m.eigenvalues[-1] > 0
    width_mm = np.ptp(m.mean[:, 0])
    assert 120 < width_mm < 180  # a face, in millimetres (148.6 mm)
    # A mode's rescaled column moves a vertex by millimetres, not metres or microns.
    rms_mm = np.sqrt(m.eigenvalues[0] / len(m.mean))
    assert 1.0 < rms_mm < 10.0


def test_sfm_blendshapes_parse(sfm_files):
    names = ("anger", "disgust", "fear", "happiness", "sadness", "surprise")
    assert sfm_files.expression_names == names
    d = sfm_files.expression_deltas_mm
    assert d.shape == (6, 3448, 3)
    assert 3.0 < np.abs(d).max() < 50.0  # millimetres


def test_sfm_brow_moves(sfm_files):
    """The SFM's expressions at weight 1: surprise raises the brows most, anger draws their
    inner ends together most (4.8 mm) without raising them."""
    rise = bench_scans.sfm_brow_rise_mm(sfm_files)
    narrow = bench_scans.sfm_brow_narrowing_mm(sfm_files)
    assert set(narrow) == set(rise) == set(sfm_files.expression_names)
    assert max(rise, key=rise.get) == "surprise" and max(narrow, key=narrow.get) == "anger"
    assert narrow["anger"] == pytest.approx(4.84, abs=0.01) and abs(rise["anger"]) < 0.1
    assert narrow["disgust"] == pytest.approx(3.82, abs=0.01) and rise["disgust"] < -1.0


def test_cereal_parse_rejects_a_truncated_file():
    data = (data_dir() / "sfm" / "sfm_shape_3448.bin").read_bytes()
    with pytest.raises(ValueError, match="more bytes"):
        scans.parse_eos_shape_model(data[:-8])
    with pytest.raises(ValueError, match="bytes left"):
        scans.parse_eos_shape_model(data + b"\0\0\0\0")


def test_ibug_to_sfm_map(sfm_files):
    v = sfm_files.ibug_vertex
    assert (v >= 0).sum() == 50
    undefined = set(np.flatnonzero(v < 0).tolist())
    assert undefined == (set(range(17)) - {8}) | {60, 64}
    assert v[8] == 33 and v[30] == 114  # chin, nose tip (ibug_to_sfm.txt lines 9, 31)


def test_ljson_groups_go_to_ibug_order():
    names = list(scans.LJSON_IBUG68_GROUPS)
    order = names[::-1]  # the file lists the groups in another order
    pts, labels, k = [], [], 0
    for name in order:
        dst = scans.LJSON_IBUG68_GROUPS[name]
        labels.append({"label": name, "mask": list(range(k, k + len(dst)))})
        pts += [[float(i), 0.0, 0.0] for i in dst]
        k += len(dst)
    text = json.dumps(
        {"groups": {"LJSON": {"labels": labels, "landmarks": {"points": pts}}}, "version": 3}
    )
    np.testing.assert_array_equal(scans.parse_ljson(text)[:, 0], np.arange(68))


def test_james_loader(james):
    V, F, uv = scans.parse_obj_textured((data_dir() / "james" / "james.obj").read_bytes())
    assert V.shape == (6393, 3) and F.shape == (12228, 3) and uv.shape == (12228, 3, 2)
    assert len(np.unique(uv.reshape(-1, 2), axis=0)) == 6680  # the OBJ's vt lines
    assert james.texture.shape == (1600, 2400, 3)
    lm = scans.parse_ljson((data_dir() / "james" / "james.ljson").read_text())
    d_mm = point_to_surface_m(lm, V, F)  # the OBJ's units: millimetres
    assert d_mm.max() < 0.2  # the annotation lies on the scan's surface


# --------------------------------------------------------------------------------------------
# Geometry


def test_rigid_procrustes_recovers_a_rigid_motion(rng):
    src = rng.normal(size=(20, 3))
    R = so3_exp(np.array([0.3, -1.2, 0.5]))
    t = np.array([0.1, -2.0, 3.0])
    dst = src @ R.T + t
    dst[3] = np.nan  # left out
    R_fit, t_fit = scans.rigid_procrustes(src, dst)
    np.testing.assert_allclose(R_fit, R, atol=1e-12)
    np.testing.assert_allclose(t_fit, t, atol=1e-12)


def test_hole_fan_closes_a_hole_with_the_mesh_orientation():
    # A 4 x 4 grid of vertices (3 x 3 cells, counter-clockwise seen from +z) without its
    # middle cell.
    g = np.array([[x, y, 0.0] for y in range(4) for x in range(4)])
    tris = []
    for y in range(3):
        for x in range(3):
            if (x, y) == (1, 1):
                continue
            a = 4 * y + x
            tris += [(a, a + 1, a + 5), (a, a + 5, a + 4)]
    loop, fan = scans.hole_fan(np.array(tris), g, np.array([1.5, 1.5, 0.0]))
    assert sorted(loop.tolist()) == [5, 6, 9, 10]
    V = np.vstack([g, [[1.5, 1.5, 0.0]]])
    n = np.cross(V[fan[:, 1]] - V[fan[:, 0]], V[fan[:, 2]] - V[fan[:, 0]])
    assert len(fan) == 4 and np.all(n[:, 2] > 0)  # faces +z like the grid


def _frontal(scan: scans.Scan, cam: PinholeCamera):
    R = head_rotation(0.0, 0.0, 0.0)
    V = scan.shape(np.zeros(len(scan.expression_names), np.float32))
    lm, _ = scan.landmarks(V, R, FRONTAL_T, cam.project)
    return cam.project(lm @ R.T + FRONTAL_T), fm.transform(V, R, FRONTAL_T)


@pytest.mark.parametrize("which", ["james", "sfm_subject"])
def test_canonical_frame_faces_the_camera(which, request, cam, ict_model):
    scan = request.getfixturevalue(which)
    uv, S = _frontal(scan, cam)
    assert abs(uv[30, 0] - cam.cx) < 4.0  # the nose tip on the centre column (1 px ~ 3 mm)
    assert uv[36, 0] < uv[39, 0] < uv[42, 0] < uv[45, 0]  # eye corners left to right
    assert uv[19, 1] < uv[30, 1] < uv[57, 1] < uv[8, 1]  # brow, nose, lip, chin downwards
    # The Procrustes residual on the model's landmarks is a face-shape difference (mm).
    target = ict_model.basis.neutral[ict_model.landmark_idx]
    P = np.einsum(
        "lk,lkc->lc", scan.landmark_bary, scan.vertices[scan.triangles[scan.landmark_tri]]
    )
    ok = scan.defined
    assert 1000 * np.sqrt(np.mean(np.sum((P[ok] - target[ok]) ** 2, 1))) < 10.0
    # Triangles face outwards: a frontal render with back faces culled covers the face.
    r = render_mesh(S, scan.triangles, cam)
    full = render_mesh(S, scan.triangles, cam, cull_backfaces=False)
    assert r.mask.sum() > 0.98 * full.mask.sum() > 3000


def test_sfm_subject_landmarks(sfm_subject, sfm_files):
    assert sfm_subject.defined.sum() == 66
    assert not sfm_subject.defined[[60, 64]].any()
    jaw = sfm_subject.landmark_vertex[fm.JAW]
    assert len(set(jaw.tolist())) == 17
    right, left = sfm_files.contours
    assert set(jaw[:8]) <= set(right.tolist()) and set(jaw[9:]) <= set(left.tolist())
    n = len(sfm_files.shape_model.mean) + 1  # the mouth's closing vertex
    assert sfm_subject.expression_deltas.shape == (6, n, 3)


# --------------------------------------------------------------------------------------------
# Colour and frames


def test_sample_texture_is_bilinear_with_v_up():
    tex = np.array([[[1.0], [2.0], [3.0]], [[4.0], [5.0], [6.0]]], np.float32)  # 2 x 3
    # Texel (row 0, col 0) is the top left: centre u = 0.5 / 3, v = 1 - 0.5 / 2.
    uv = np.array([[0.5 / 3, 0.75], [2.5 / 3, 0.25], [1.0 / 3, 0.5], [0.0, 1.0]])
    np.testing.assert_allclose(scans.sample_texture(tex, uv)[:, 0], [1.0, 6.0, 3.0, 1.0])


def test_rendered_pixel_has_the_texture_colour_at_its_uv(james, cam):
    _, S = _frontal(james, cam)
    r = render_mesh(S, james.triangles, cam)
    alb = scans.albedo_image(james, r)
    vs, us = np.nonzero(r.mask)
    for k in np.linspace(0, len(vs) - 1, 7).astype(int):
        v, u = vs[k], us[k]
        uv = r.bary[v, u] @ james.corner_uv[r.tri_id[v, u]]
        H, W = james.texture.shape[:2]
        col, row = uv[0] * W - 0.5, (1 - uv[1]) * H - 0.5
        c0, r0 = int(np.floor(col)), int(np.floor(row))
        fc, fr = col - c0, row - r0
        t = james.texture
        want = (
            t[r0, c0] * (1 - fc) * (1 - fr)
            + t[r0, c0 + 1] * fc * (1 - fr)
            + t[r0 + 1, c0] * (1 - fc) * fr
            + t[r0 + 1, c0 + 1] * fc * fr
        )
        np.testing.assert_allclose(alb[v, u], want, atol=1e-5)


@pytest.mark.parametrize("which", ["james", "sfm_subject"])
def test_truth_landmarks_lie_on_the_face(which, request):
    scan = request.getfixturevalue(which)
    cfg = SynthConfig(frames=6, distance_m=2.0, seed=300)
    scene, traj = scan_scene(cfg), scan_trajectory(scan, cfg)
    fr = render_scan_frame(scan, scene, traj, 5, cfg)
    vis = fr.landmark_visible
    assert vis.sum() >= 30 and not vis[~scan.defined].any()
    px = np.round(fr.landmarks_2d[vis]).astype(int)
    on_face = fr.mask[px[:, 1], px[:, 0]] == synth.MASK_FACE
    assert on_face[~np.isin(np.flatnonzero(vis), fm.JAW)].all()
    # Silhouette points lie on the face's edge: a face pixel within 1 px.
    near = [
        (fr.mask[max(y - 1, 0) : y + 2, max(x - 1, 0) : x + 2] == synth.MASK_FACE).any()
        for x, y in px
    ]
    assert all(near)
    assert np.isnan(fr.landmarks_2d[~scan.defined]).all()
    # The sensor measures most of the face (drop-outs at edges, grazing angles and holes).
    assert fr.color.dtype == np.uint8 and (fr.depth_m[fr.mask > 0] > 0).mean() > 0.6


def test_scan_trajectory_expressions_sum_to_at_most_one(sfm_subject):
    cfg = SynthConfig(frames=120, seed=311)
    traj = scan_trajectory(sfm_subject, cfg)
    assert traj.e.shape == (120, 6)
    assert traj.e.min() >= 0 and traj.e.sum(1).max() <= 1.0 + 1e-6 and traj.e.max() > 0.2
    # The head motion is the synthetic benchmark's for the same seed.
    ypr, _, _ = synth.head_motion(np.random.default_rng([311, 2]), traj.timestamps_s, cfg)
    np.testing.assert_array_equal(traj.ypr_deg, ypr)


def test_scan_recording_round_trips_through_the_folder_format(james, tmp_path):
    from pipeline.io import load_ground_truth, open_recording
    from recon.config import Config

    cfg = Config()
    cfg = dataclasses.replace(cfg, synth=dataclasses.replace(cfg.synth, frames=2, seed=300))
    p = bench_scans.write_scan_recording(tmp_path / "r", james, cfg, "james")
    rec, gt = open_recording(p), load_ground_truth(p)
    assert len(rec) == 2 and gt.landmarks_2d.shape == (2, 68, 2) and gt.e.shape == (2, 0)
    assert gt.meta["scan"] == "james"


# --------------------------------------------------------------------------------------------
# Metrics


def test_best_rotation_and_head_offsets_recover_a_constant_offset(rng):
    R_true = np.stack([so3_exp(rng.normal(size=3)) for _ in range(10)])
    Q = so3_exp(np.array([0.05, -0.1, 0.02]))
    R_track = R_true @ Q.T  # R_track Q = R_true
    np.testing.assert_allclose(bench_scans.best_rotation_offset(R_track, R_true), Q, atol=1e-12)
    d = np.array([0.01, -0.02, 0.03])
    T_true = rng.normal(size=(10, 3))
    T_track = T_true - R_true @ d
    np.testing.assert_allclose(bench_scans.best_head_offset(R_true, T_track, T_true), d)


def test_nme_visible_uses_the_visible_inner_points():
    true = np.zeros((68, 2))
    true[36], true[45] = (0.0, 0.0), (50.0, 0.0)
    pred = true.copy()
    pred[17:] += (5.0, 0.0)
    vis = np.ones(68, bool)
    assert bench_scans.nme_visible_pct(pred, true, vis) == pytest.approx(10.0)
    pred[60] += (100.0, 0.0)
    vis[60] = False
    assert bench_scans.nme_visible_pct(pred, true, vis) == pytest.approx(10.0)


def test_md_real_has_a_table_per_scan_data_set():
    from pipeline.bench_real import md_real

    row = {
        "rmse_px": 1.5,
        "rmse_inner_px": 1.25,
        "rmse_offset_free_px": 0.75,
        "nme_pct": 4.0,
        "lost_pct": 0.0,
        "rot_err_deg": 1.0,
        "trans_err_mm": 2.0,
        "wrong_tracked": 0,
    }
    part = {
        "recordings": 6,
        "frames_per_recording": 60,
        "distances": {"1.5": {"ours": row}, "2": {"ours": row}},
    }
    face = {"found_pct": 98.0, "nme_pct": 4.5, "wrong_tracked": 0, "smile_corr": 0.7}
    face |= {"smile_ratio": 0.9, "jaw_corr": 0.6, "jaw_ratio": 0.75}
    f68 = {"testing": {"ours": {str(w): face for w in (30, 40, 55, 80)}}}
    md = md_real({"real": {"faces-68": f68, "james": part, "sfm": part}})
    assert md.count("| ours | 1.5 m | 1.50 | 1.25 | 0.75 | 4.00 | 0.0 | 1.00 | 2.0 | 0 |") == 2
    assert "### james" in md and "### sfm" in md
    assert "| ours | " + " | ".join(["98 / 4.50 / 0"] * 4) + " |" in md
    assert "| ours | " + " | ".join(["0.70 / 0.90, 0.60 / 0.75"] * 4) + " |" in md


def test_expression_reads_correlate_the_driven_weights():
    from types import SimpleNamespace

    names = ["jawOpen", "mouthSmile_L", "mouthSmile_R", "browInnerUp_L", "browInnerUp_R"]
    names += ["browOuterUp_L", "browOuterUp_R"]
    t = np.linspace(0, 1, 20)
    happy, surprise = np.sin(6 * t) ** 2, t
    gt = SimpleNamespace(
        meta={"expression_names": ["happiness", "surprise"]},
        e=np.stack([happy, surprise], axis=1),
    )
    frames = []
    for i in range(len(t)):
        e = np.zeros(len(names))
        e[1], e[2] = 0.5 * happy[i], 0.3 * happy[i]  # smiles follow happiness
        e[0] = 1 - surprise[i]  # the jaw goes against surprise
        status = "lost" if i == 3 else "tracked"
        frames.append(bench_scans.TrackedFrame(status, None, None, None, None, e))
    r = bench_scans.expression_reads(names, [gt], [frames])
    assert r["happiness -> smile"] == pytest.approx(1.0)
    assert r["surprise -> jawOpen"] == pytest.approx(-1.0)
    assert np.isnan(r["surprise -> brows up"])  # the brows never move
    none = bench_scans.expression_reads(names, [SimpleNamespace(meta={}, e=gt.e)], [frames])
    assert all(np.isnan(v) for v in none.values())  # a scan without expressions
    # Against the brow landmarks' true rise: every expression's own share of it counts.
    rise = {"happiness": 1.0, "surprise": 5.0}
    for i, f in enumerate(frames):
        f.e[3:7] = 0.02 * (happy[i] + 5.0 * surprise[i])
    r = bench_scans.expression_reads(names, [gt], [frames], rise)
    assert r[bench_scans.BROW_RISE_READ] == pytest.approx(1.0)
    assert r["surprise -> brows up"] < 0.99  # happiness moves the brows too
    assert bench_scans.BROW_RISE_READ not in bench_scans.expression_reads(names, [gt], [frames])
    partial = bench_scans.expression_reads(names, [gt], [frames], {"surprise": 5.0})
    assert np.isnan(partial[bench_scans.BROW_RISE_READ])  # a rise for every true weight
    # Against the inner brows' true narrowing, the frown weights (happiness narrows them by
    # 1, surprise by 0): a frown that follows happiness reads 1, none reads nan.
    names2 = names + ["browDown_L", "browDown_R"]
    frames2 = [
        dataclasses.replace(f, e=np.r_[f.e, 0.1 * happy[i], 0.1 * happy[i]])
        for i, f in enumerate(frames)
    ]
    narrow = {"happiness": 1.0, "surprise": 0.0}
    r = bench_scans.expression_reads(names2, [gt], [frames2], rise, narrow)
    assert r[bench_scans.BROW_NARROW_READ] == pytest.approx(1.0)
    assert bench_scans.BROW_NARROW_READ not in bench_scans.expression_reads(names2, [gt], [frames2])
    assert np.isnan(
        bench_scans.expression_reads(names, [gt], [frames], rise, narrow)[
            bench_scans.BROW_NARROW_READ
        ]
    )  # no frown weights in the model


def test_faces68_expression_readout_against_the_annotation(ict_model, rng):
    """``annotation_expression`` reads a face model's own smile and open jaw back from its 68
    landmarks (identity free, random identity, frontal at 1 m); ``expression_readout`` gives
    the correlation and the ratio of means of tracked against reference weights, and nan with
    fewer than three faces."""
    from pipeline.bench_real import annotation_expression, expression_readout
    from recon.fitting import FaceParams, SubjectRig

    cam = PinholeCamera(525.0, 525.0, 319.5, 239.5, 640, 480)
    names = list(ict_model.expression_names)
    smile = [names.index(n) for n in fm.SMILE_WEIGHTS]
    jaw = names.index("jawOpen")
    rig = SubjectRig(ict_model, rng.normal(0, 0.5, ict_model.n_id).astype(np.float32))
    e = np.zeros(ict_model.n_exp, np.float32)
    e[smile], e[jaw] = 0.5, 0.3
    lm = rig.landmarks_2d(FaceParams(head_rotation(0, 10, 0), np.array([0, 0, 1.0]), e), cam)
    got = annotation_expression(ict_model, lm, cam)
    assert abs(got[smile].mean() - 0.5) < 0.1 and abs(got[jaw] - 0.3) < 0.1

    ref = [np.zeros(len(names)) for _ in range(5)]
    for k, r in enumerate(ref):
        r[smile], r[jaw] = 0.1 * (k + 1), 0.05 * (5 - k)
    half = [0.5 * r for r in ref]
    out = expression_readout(half, ref, names)
    assert out["smile_ratio"] == pytest.approx(0.5) and out["smile_corr"] == pytest.approx(1.0)
    assert out["jaw_ratio"] == pytest.approx(0.5) and out["jaw_corr"] == pytest.approx(1.0)
    flipped = expression_readout(ref[::-1], ref, names)
    assert flipped["smile_corr"] == pytest.approx(-1.0)
    assert np.isnan(expression_readout(half[:2], ref[:2], names)["smile_corr"])


def test_points_readout_fits_both_point_sets(ict_model):
    """``points_readout``: the face model fitted to the same points as the reference reads
    the reference's size (ratio 1, correlation 1); the mesh-points line of ``bench
    tracking``'s markdown shows it per distance."""
    from pipeline.bench import _md_tracking
    from pipeline.bench_real import points_readout
    from recon.fitting import FaceParams, SubjectRig

    cam = PinholeCamera(525.0, 525.0, 319.5, 239.5, 640, 480)
    names = list(ict_model.expression_names)
    smile = [names.index(n) for n in fm.SMILE_WEIGHTS]
    rig = SubjectRig(ict_model)
    pts = []
    for k in range(4):
        e = np.zeros(ict_model.n_exp, np.float32)
        e[smile], e[names.index("jawOpen")] = 0.2 * (k + 1), 0.1 * (4 - k)
        pts.append(rig.landmarks_2d(FaceParams(np.eye(3), np.array([0, 0, 1.5]), e), cam))
    r = points_readout(ict_model, pts, pts, [cam] * 4)
    for ch in ("smile", "jaw"):
        assert r[f"{ch}_ratio"] == pytest.approx(1.0) and r[f"{ch}_corr"] == pytest.approx(1.0)
    from pipeline.bench_expr import expression_table

    ch = list(fm.PERFORMANCE_WEIGHTS)
    y = np.random.default_rng(0).uniform(0, 1, (20, len(ch)))
    row = {"ours": {"rmse_px": 1.0}}
    md = _md_tracking(
        {
            "recordings": 1,
            "frames_per_recording": 20,
            "tracking": {"2": row},
            "expressions": {"2": expression_table(list(y), list(y), ch)},
            "expr_mesh_points": {"2": r},
            "speed": dict.fromkeys(("regress_ms", "refine_ms", "identity_ms", "track_fps"), 1.0),
        }
    )
    assert "fitted to the face mesh's 68 points" in md and "2 m 1.00 / 1.00, 1.00 / 1.00" in md
