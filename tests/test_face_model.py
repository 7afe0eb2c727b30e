import logging
import zipfile

import numpy as np
import pytest

from recon import face_model as fm
from recon.camera import PinholeCamera
from recon.config import ModelConfig
from recon.geometry import head_rotation, vertex_normals


def _signed_volume(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


# ---- the procedural model -------------------------------------------------------------------


def test_procedural_model_shape(proc_model):
    m = proc_model
    assert m.is_procedural and "PROCEDURAL" in m.describe()
    assert 2000 <= m.n_vertices <= 8000
    assert m.n_exp >= 10 and {"jawOpen", "eyeBlink_L", "mouthSmile_R"} <= set(m.expression_names)
    assert m.n_id == 5
    assert len(set(m.landmark_idx.tolist())) == 68
    assert len(m.contour_candidates) == 17
    assert _signed_volume(m.basis.neutral, m.triangles) > 0  # outward orientation
    # Head-sized, in metres: 12-20 cm wide.
    assert 0.12 < np.ptp(m.basis.neutral[:, 0]) < 0.20


def test_procedural_landmarks_follow_ibug_layout(proc_model):
    L = proc_model.basis.neutral[proc_model.landmark_idx]
    assert L[0, 0] < 0 < L[16, 0]  # point 0 on the subject's right (-x)
    assert L[8, 1] < L[57, 1] < L[51, 1] < L[33, 1] < L[27, 1] < L[19, 1]  # chin .. brow
    assert L[30, 2] == pytest.approx(L[:, 2].max(), abs=0.005)  # nose tip is foremost
    assert L[36, 0] < L[39, 0] < L[42, 0] < L[45, 0]  # eye corners left to right


def test_expressions_move_what_they_name(proc_model):
    m = proc_model
    B = m.blendshapes()
    L = m.landmark_idx
    e = np.zeros(m.n_exp, np.float32)
    e[m.expression_names.index("jawOpen")] = 1.0
    V = B.blend(e)
    assert V[L[57], 1] < B.B0[L[57], 1] - 0.005  # lower lip drops
    assert abs(V[L[27], 1] - B.B0[L[27], 1]) < 1e-4  # nose bridge stays


# ---- eq. 1-4 ---------------------------------------------------------------------------------


def test_blend_is_eq3_and_linear(proc_model, rng):
    B = proc_model.blendshapes(rng.standard_normal(proc_model.n_id))
    e0 = np.zeros(B.n_exp)
    np.testing.assert_array_equal(B.blend(e0), B.B0)
    e1, e2 = rng.uniform(0, 0.5, B.n_exp), rng.uniform(0, 0.5, B.n_exp)
    lhs = B.blend(e1 + e2) - B.B0
    rhs = (B.blend(e1) - B.B0) + (B.blend(e2) - B.B0)
    np.testing.assert_allclose(lhs, rhs, atol=1e-6)
    j = 3
    ej = np.zeros(B.n_exp)
    ej[j] = 1.0
    np.testing.assert_allclose(B.blend(ej), B.B0 + B.dB[j], atol=1e-7)
    with pytest.raises(ValueError, match="expression weights"):
        B.blend(np.zeros(B.n_exp + 1))


def test_subset_blend_equals_full_blend(proc_model, rng):
    B = proc_model.blendshapes()
    idx = proc_model.sets.fit[::3]
    e = rng.uniform(0, 1, B.n_exp)
    sub = B.subset(idx)
    np.testing.assert_allclose(sub.blend(e), B.blend(e)[idx], atol=1e-6)
    np.testing.assert_array_equal(sub.idx, idx)
    np.testing.assert_array_equal(sub.subset(np.array([0, 2])).idx, idx[[0, 2]])


def test_transform_is_eq4():
    V = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90 deg about z
    S = fm.transform(V, R, [0.0, 0.0, 2.0])
    np.testing.assert_allclose(S, [[0, 1, 2], [-2, 0, 2]], atol=1e-6)


def test_bilinear_tensor_reproduces_a_linear_model(proc_model, rng):
    """A core tensor built from a linear model gives the same blendshapes (eq. 1-2 vs eq. 3)."""
    lin = proc_model.basis
    nv, nid, ne = lin.n_vertices, lin.n_id, lin.n_exp
    core = np.zeros((nv, 3, nid + 1, ne + 1), np.float32)
    core[:, :, 0, 0] = lin.neutral
    core[:, :, 1:, 0] = lin.id_deltas.transpose(1, 2, 0)
    core[:, :, 0, 1:] = lin.exp_deltas.transpose(1, 2, 0)
    u = np.zeros((ne + 1, ne + 1), np.float32)
    u[:, 0] = 1.0
    u[np.arange(1, ne + 1), np.arange(1, ne + 1)] = 1.0
    bil = fm.BilinearBasis(core, u)
    w = rng.standard_normal(nid).astype(np.float32)
    Bl = lin.blendshapes(w)
    Bb = bil.blendshapes(np.r_[1.0, w].astype(np.float32))
    np.testing.assert_allclose(Bb.B0, Bl.B0, atol=1e-6)
    np.testing.assert_allclose(Bb.dB, Bl.dB, atol=1e-6)
    e = rng.uniform(0, 1, ne).astype(np.float32)
    np.testing.assert_allclose(bil.shape(np.r_[1.0, w], np.r_[1.0, e]), Bl.blend(e), atol=1e-5)


def test_bilinear_tensor_small_known_answer(rng):
    core = rng.standard_normal((4, 3, 2, 3)).astype(np.float32)
    u = np.array([[1, 0, 0], [0.5, 0.5, 0], [0.2, 0.3, 0.5]], np.float32)
    bil = fm.BilinearBasis(core, u)
    w = np.array([0.3, -1.2], np.float32)
    B = bil.blendshapes(w)
    for j in range(3):
        Bj = np.einsum("vcie,i,e->vc", core.astype(np.float64), w, u[j])
        ref = Bj - (0 if j == 0 else np.einsum("vcie,i,e->vc", core, w, u[0]))
        got = B.B0 if j == 0 else B.dB[j - 1]
        np.testing.assert_allclose(got, ref, atol=1e-5)
    # The model type wraps it with the same API.
    jac = bil.identity_jacobian(u[1])
    np.testing.assert_allclose(np.tensordot(w, jac, 1), bil.shape(w, u[1]), atol=1e-5)
    with pytest.raises(ValueError, match="u_exp"):
        fm.BilinearBasis(core, np.ones((3, 4), np.float32))


# ---- sliding jaw contour ---------------------------------------------------------------------


@pytest.mark.parametrize("model_name", ["proc_model", "ict_model"])
def test_contour_slides_to_silhouette(model_name, request):
    m = request.getfixturevalue(model_name)
    cam = PinholeCamera.from_fov(640, 480, 525.0)
    V = m.blendshapes().blend(np.zeros(m.n_exp))
    T = np.array([0.0, 0.0, 1.0])
    frontal = fm.contour_landmark_indices(m, V, head_rotation(0, 0, 0), T, cam.project)
    # Frontal: the jaw keeps (nearly all) its own vertices.
    assert np.sum(frontal[:17] != m.landmark_idx[:17]) <= 2
    np.testing.assert_array_equal(frontal[17:], m.landmark_idx[17:])

    R = head_rotation(np.radians(40), 0, 0)  # nose towards the subject's left: left side hides
    idx = fm.contour_landmark_indices(m, V, R, T, cam.project)
    S = fm.transform(V, R, T)
    n = vertex_normals(S, m.triangles)
    far_side = [k for k in range(9, 17) if V[m.landmark_idx[k], 0] > 0]
    moved = [k for k in far_side if idx[k] != m.landmark_idx[k]]
    assert len(moved) >= 4
    for k in moved:
        view = S[idx[k]] / np.linalg.norm(S[idx[k]])
        orig_view = S[m.landmark_idx[k]] / np.linalg.norm(S[m.landmark_idx[k]])
        # The chosen vertex grazes the view ray (silhouette); the original had reached or
        # passed the silhouette, so moving was warranted.
        assert abs(n[idx[k]] @ view) < 0.4
        assert n[m.landmark_idx[k]] @ orig_view > -0.15
    near_side = [k for k in range(0, 8) if V[m.landmark_idx[k], 0] < 0]
    kept = [k for k in near_side if idx[k] == m.landmark_idx[k]]
    # The visible side keeps its anatomical points (the coarse procedural chin may slide 1-2).
    assert len(kept) >= len(near_side) - 2


# ---- ICT-FaceKit -----------------------------------------------------------------------------


def test_ict_model_loads_from_zip(ict_model):
    m = ict_model
    assert not m.is_procedural
    assert (m.n_vertices, m.n_id, m.n_exp) == (26719, 50, 53)
    assert m.expression_names[0] == "browDown_L" and "jawOpen" in m.expression_names
    assert m.landmark_idx.shape == (68,)
    assert m.triangles.shape[1] == 3 and m.triangles.max() < 26719
    V = m.basis.neutral
    assert 0.12 < np.ptp(V[m.sets.face, 0]) < 0.25  # metres
    assert V[m.landmark_idx[0], 0] < 0 < V[m.landmark_idx[16], 0]
    # Rendered triangles skip eyelashes and the transparent eye cards.
    assert m.render_triangles.max() < fm.ICT_RANGES["eye_cards"][0]
    assert set(m.sets.fit.tolist()) <= set(m.sets.head.tolist())
    assert {fm.SKIN, fm.LIPS, fm.BROWS, fm.SCLERA, fm.IRIS, fm.TEETH} <= set(np.unique(m.labels))


def test_ict_parse_matches_obj_text(ict_path, ict_model):
    with zipfile.ZipFile(ict_path) as z:
        name = next(n for n in z.namelist() if n.endswith("FaceXModel/generic_neutral_mesh.obj"))
        txt = z.read(name)
        jaw = z.read(name.replace("generic_neutral_mesh", "jawOpen"))
    first = [ln for ln in txt.splitlines() if ln.startswith(b"v ")][0].split()[1:]
    np.testing.assert_allclose(ict_model.basis.neutral[0], np.array(first, float) * 0.01, rtol=1e-6)
    j = ict_model.expression_names.index("jawOpen")
    v_jaw = fm.parse_obj_vertices(jaw)
    np.testing.assert_allclose(
        ict_model.basis.exp_deltas[j], v_jaw * 0.01 - ict_model.basis.neutral, atol=1e-6
    )
    # Quads become two triangles: the first face line "f 874 12 871 873".
    np.testing.assert_array_equal(ict_model.triangles[:2], [[873, 11, 870], [873, 870, 872]])


def test_ict_cache_roundtrip_and_identity_count(ict_path, tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="recon.face_model")
    m1 = fm.load_ict_facekit(ict_path, n_identity=100, cache_dir=str(tmp_path), progress=False)
    assert "parsing" in caplog.text
    assert len(list(tmp_path.glob("ict_facekit_*.npz"))) == 1
    caplog.clear()
    m2 = fm.load_ict_facekit(ict_path, n_identity=10, cache_dir=str(tmp_path), progress=False)
    assert "from cache" in caplog.text
    assert m2.n_id == 10
    np.testing.assert_array_equal(m1.basis.id_deltas[:10], m2.basis.id_deltas)
    np.testing.assert_array_equal(m1.triangles, m2.triangles)
    with pytest.raises(fm.FaceModelError, match="1..100"):
        fm.load_ict_facekit(ict_path, n_identity=101, cache_dir=str(tmp_path), progress=False)
    # A damaged cache is parsed again, not fatal.
    next(tmp_path.glob("ict_facekit_*.npz")).write_bytes(b"garbage")
    m3 = fm.load_ict_facekit(ict_path, n_identity=10, cache_dir=str(tmp_path), progress=False)
    np.testing.assert_array_equal(m3.basis.neutral, m2.basis.neutral)


def test_ict_source_layouts(tmp_path):
    """A git clone folder, an extracted zip and the FaceXModel folder itself all resolve."""
    clone = tmp_path / "ICT-FaceKit"
    (clone / "FaceXModel").mkdir(parents=True)
    (clone / "FaceXModel" / "vertex_indices.json").write_text("{}")
    for p in (clone, clone / "FaceXModel", tmp_path):
        assert fm._resolve_ict(p).path == clone / "FaceXModel"
    with pytest.raises(fm.FaceModelError, match="FACERECON_ICT_DIR"):
        fm._resolve_ict(tmp_path / "nowhere")
    bad = tmp_path / "notazip.zip"
    bad.write_text("x")
    with pytest.raises(fm.FaceModelError, match="not a zip"):
        fm._resolve_ict(bad)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(fm.FaceModelError, match="vertex_indices.json"):
        fm._resolve_ict(empty)


def test_no_model_configured(monkeypatch, caplog):
    monkeypatch.delenv(fm.ENV_ICT_DIR, raising=False)
    with pytest.raises(fm.FaceModelError, match=fm.ENV_ICT_DIR):
        fm.load_face_model(ModelConfig(allow_procedural=False))
    m = fm.load_face_model(ModelConfig())
    assert m.is_procedural
    assert "PROCEDURAL" in caplog.text and fm.ENV_ICT_DIR in caplog.text


def test_load_face_model_reads_env(monkeypatch, ict_path):
    monkeypatch.setenv(fm.ENV_ICT_DIR, ict_path)
    m = fm.load_face_model(ModelConfig(n_identity=20), progress=False)
    assert m.name == "ict-facekit" and m.n_id == 20


@pytest.mark.slow
def test_ict_git_clone_folder_loads_like_the_zip(ict_path, ict_model, tmp_path):
    """The same model from a folder laid out as `git clone` gives it (extracted from the zip)."""
    with zipfile.ZipFile(ict_path) as z:
        members = [n for n in z.namelist() if "/FaceXModel/" in n and not n.endswith("/")]
        for n in members:
            target = tmp_path / "ICT-FaceKit" / "FaceXModel" / n.split("/FaceXModel/")[1]
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(z.read(n))
    m = fm.load_ict_facekit(
        tmp_path / "ICT-FaceKit", n_identity=50, cache_dir=str(tmp_path / "cache"), progress=False
    )
    np.testing.assert_array_equal(m.basis.neutral, ict_model.basis.neutral)
    np.testing.assert_array_equal(m.basis.id_deltas, ict_model.basis.id_deltas)
    np.testing.assert_array_equal(m.render_triangles, ict_model.render_triangles)
    assert m.expression_names == ict_model.expression_names


def test_with_identity_equals_a_fresh_rig(ict_model):
    """The fast identity update (neutral rows only, shared expression deltas) builds the same
    rig as building it from scratch, twice in a row."""
    from recon.fitting import SubjectRig

    rig = SubjectRig(ict_model)
    w = np.random.default_rng(5).standard_normal(ict_model.n_id).astype(np.float32)
    for w_k in (w, -0.5 * w):
        rig = rig.with_identity(w_k)
        ref = SubjectRig(ict_model, w_k)
        for a, b in ((rig.lm, ref.lm), (rig.fit, ref.fit)):
            np.testing.assert_allclose(a.B0, b.B0, atol=1e-7)
            np.testing.assert_array_equal(a.dB, b.dB)
            np.testing.assert_array_equal(a.idx, b.idx)
        np.testing.assert_allclose(rig.fit_normals, ref.fit_normals, atol=1e-5)
        np.testing.assert_allclose(rig.B.B0, ref.B.B0, atol=1e-7)
        np.testing.assert_array_equal(rig.w_id, w_k)


def test_ict_eyes_render_with_iris_and_pupil_in_the_opening(ict_model):
    """ICT-FaceKit's own iris lies inside the eyeball; the labels paint one on its front, so a
    frontal render of the open eye shows, between the eye's corners, a dark pupil inside an
    iris inside the sclera (label images from the renderer's nearest vertex)."""
    from recon.camera import PinholeCamera
    from recon.render import render_mesh

    m = ict_model
    V = m.basis.neutral
    R = np.diag([1.0, -1.0, -1.0])  # the face (+z) towards the camera, y up -> image down
    for corners in ((36, 39), (42, 45)):
        centre = V[m.landmark_idx[list(corners)]].mean(0)
        T = np.array([0.0, 0.0, 0.4]) - R @ centre
        cam = PinholeCamera(3000.0, 3000.0, 320.0, 240.0, 640, 480)
        S = fm.transform(V, R, T)
        clean = render_mesh(S, m.render_triangles, cam)
        lab = np.full(cam.shape, 255, np.int32)
        lab[clean.mask] = m.labels[clean.nearest_vertex()[clean.mask]]
        a, b = cam.project(S[m.landmark_idx[list(corners)]].astype(np.float64))
        counts = {k: int((lab == k).sum()) for k in (fm.SCLERA, fm.IRIS, fm.PUPIL)}
        assert min(counts.values()) > 500, counts  # all three are seen
        ys, xs = np.nonzero(lab == fm.PUPIL)
        assert min(a[0], b[0]) < xs.mean() < max(a[0], b[0])  # the pupil between the corners
        assert abs(ys.mean() - 0.5 * (a[1] + b[1])) < 0.25 * abs(b[0] - a[0])
        ys, xs = np.nonzero(lab == fm.IRIS)
        assert xs.min() > min(a[0], b[0]) and xs.max() < max(a[0], b[0])  # sclera either side
