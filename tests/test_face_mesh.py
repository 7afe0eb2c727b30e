"""The face-mesh network and detector run directly, and the tracker's evidence checks: a
frame is `tracked` only when the image (and the depth) agree with the fit."""

import cv2
import numpy as np
import pytest

from pipeline.bench_real import data_dir, face_frame, load_faces68, nme_pct
from recon import face_model as fm
from recon import synth
from recon.camera import PinholeCamera
from recon.config import Config, SynthConfig, TrackerConfig
from recon.face_mesh import (
    FaceDetector,
    FaceMeshNet,
    Roi,
    roi_from_points,
    roi_neighbourhood,
    shared_attention_mesh,
)
from recon.fitting import SubjectRig
from recon.mediapipe_landmarks import (
    MP_68_OFFSET,
    MP_68_OFFSET_ATTENTION,
    MP_TO_68,
    MediapipeSource,
    landmark_disagreement_pct,
    landmark_tools,
    mesh_to_68,
    roi_from_68,
)
from recon.metrics import landmark_rmse
from recon.tracker import TRACKED, TrackState, track_frame


@pytest.fixture(scope="module")
def render(ict_path):
    model = fm.load_ict_facekit(ict_path, n_identity=100, progress=False)
    _, _, it = synth.synthesize(model, SynthConfig(frames=2, distance_m=1.5, seed=91))
    return list(it)


@pytest.fixture(scope="module")
def net():
    return FaceMeshNet()


def test_roi_maps_its_centre_to_the_crop_centre_and_turns_with_the_angle():
    roi = Roi(100.0, 50.0, 40.0, np.radians(30))
    A = roi.to_crop(192)
    c = A @ np.array([100.0, 50.0, 1.0])
    assert np.allclose(c, [95.5, 95.5])
    # A point half a side along the ROI's own x axis lands on the crop's right edge.
    p = np.array([100 + 20 * np.cos(roi.angle), 50 + 20 * np.sin(roi.angle), 1.0])
    assert np.allclose(A @ p, [95.5 + 96, 95.5], atol=1e-9)


def test_roi_from_points_is_level_and_scaled():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 50, (468, 2))
    pts[33], pts[263] = (10.0, 20.0), (40.0, 20.0)  # level eyes
    roi = roi_from_points(pts, 1.5)
    assert roi.angle == pytest.approx(0.0)
    assert roi.size == pytest.approx(1.5 * max(np.ptp(pts, axis=0)))


def test_mesh_on_a_rendered_face_and_on_noise(render, net):
    f = render[0]
    det = FaceDetector().detect(f.color)
    assert det, "the full-range detector finds a rendered face at 1.5 m"
    lm = f.landmarks_2d
    r = net.run(f.color, roi_from_68(lm, 1.5))
    r = net.run(f.color, roi_from_points(r.points, 1.5))
    assert r.presence > 0.9
    assert landmark_rmse(r.points[MP_TO_68, :2], lm, f.landmark_visible) < 4.0
    noise = np.random.default_rng(1).integers(0, 255, f.color.shape, dtype=np.uint8)
    assert net.run(noise, r.roi).presence < 0.5


def test_the_detector_searches_finer_windows_only_where_it_found_nothing():
    """Real photographs' faces scaled to 22 px wide: the ones the frame and its 240 px windows
    miss are found in the 160 px windows; where a face was found, the finer search adds
    nothing; a frame of noise holds no face either way."""
    coarse, fine = FaceDetector(0.5, 240), FaceDetector(0.5, 240, 160)

    def hit(dets, pts):
        c = pts.mean(axis=0)
        return any(d.box[0] <= c[0] <= d.box[2] and d.box[1] <= c[1] <= d.box[3] for d in dets)

    missed = found = 0
    for face in load_faces68(data_dir() / "faces-68"):
        img, pts = face_frame(face, 22)
        a = coarse.detect(img)
        if hit(a, pts):
            found += 1
            if found <= 3:
                assert [d.box for d in fine.detect(img)] == [d.box for d in a]
        else:
            missed += 1
            assert hit(fine.detect(img), pts)
    assert missed >= 1 and found >= 3
    noise = np.random.default_rng(2).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    assert not fine.detect(noise)


def test_the_attention_mesh_reads_the_same_region_as_the_plain_one(render, net):
    """The attention model, run through mediapipe's own graph on the same ROI as the plain
    network (level and turned by 0.3 rad, so both the crop's offset and its rotation are
    checked), lands its points where the plain network's lie (the two models differ by ~1 px,
    a wrong mapping by the ROI's size), its lips on the rendered ones, and finds no face in
    noise."""
    f = render[0]
    lm = f.landmarks_2d
    att = shared_attention_mesh()
    r = net.run(f.color, roi_from_68(lm, 1.5))
    roi = roi_from_points(r.points, 1.5)
    lips = []
    for turn in (0.0, 0.3):
        ro = Roi(roi.cx, roi.cy, roi.size, roi.angle + turn)
        plain = net.run(f.color, ro).points
        pts = att.run(f.color, ro)
        assert pts.shape == (468, 3)
        gap = np.linalg.norm(pts[:, :2] - plain[:, :2], axis=1)
        assert np.median(gap) < 1.5, np.median(gap)
        assert np.linalg.norm(np.mean(pts[:, :2] - plain[:, :2], axis=0)) < 1.0
        lips.append(landmark_rmse(mesh_to_68(pts, attention=True)[48:], lm[48:]))
    assert max(lips) < 4.0
    noise = np.random.default_rng(1).integers(0, 255, f.color.shape, dtype=np.uint8)
    assert att.run(noise, roi) is None


def test_the_source_reads_its_final_region_again_with_the_attention_model(render):
    """With ``tracker.mesh_attention`` the source also runs the attention model on the plain
    passes' final region (the plain pass's points and presence kept), and its 68 landmarks take
    that model's points with their own offsets for the configured parts, the plain model's
    elsewhere, and the plain model's alone where the two disagree by more than the bound (with
    ``mesh_attention_blend``, the two models' points mixed in that share there and outside the
    parts); off, the plain model's points alone are used."""
    import dataclasses

    f = render[0]
    lm = f.landmarks_2d
    tc_on = dataclasses.replace(
        TrackerConfig(),
        mesh_attention=True,
        mesh_attention_parts="all",
        mesh_attention_max_nme_pct=100.0,
        mesh_attention_blend=0.0,
    )
    on = MediapipeSource(tc_on)
    off = MediapipeSource(dataclasses.replace(TrackerConfig(), mesh_attention=False))
    assert off.attention is None
    a, b = on.mesh(f.color, lm), off.mesh(f.color, lm)
    assert a.roi == b.roi and a.presence == b.presence and b.attention is None
    np.testing.assert_allclose(a.points, b.points)
    np.testing.assert_allclose(a.attention, shared_attention_mesh().run(f.color, a.roi), atol=1e-6)
    assert np.median(np.linalg.norm(a.attention[:, :2] - b.points[:, :2], axis=1)) > 0.05
    plain, att = mesh_to_68(a.points), mesh_to_68(a.attention, attention=True)
    np.testing.assert_allclose(off.points_68(b), plain)
    np.testing.assert_allclose(on.points_68(a), att)
    lips = MediapipeSource(dataclasses.replace(tc_on, mesh_attention_parts="lips"))
    mixed = lips.points_68(a)
    np.testing.assert_allclose(mixed[48:], att[48:])
    np.testing.assert_allclose(mixed[:48], plain[:48])
    apart = landmark_disagreement_pct(att, plain)
    assert apart > 0
    bound = dataclasses.replace(tc_on, mesh_attention_max_nme_pct=0.9 * apart)
    np.testing.assert_allclose(MediapipeSource(bound).points_68(a), plain)
    bound = dataclasses.replace(tc_on, mesh_attention_max_nme_pct=1.1 * apart)
    np.testing.assert_allclose(MediapipeSource(bound).points_68(a), att)
    # A blend: the attention model's share outside the parts, and everywhere past the bound.
    lips_b = dataclasses.replace(tc_on, mesh_attention_parts="lips", mesh_attention_blend=0.25)
    mixed = MediapipeSource(lips_b).points_68(a)
    np.testing.assert_allclose(mixed[48:], att[48:])
    np.testing.assert_allclose(mixed[:48], 0.75 * plain[:48] + 0.25 * att[:48])
    past = dataclasses.replace(lips_b, mesh_attention_max_nme_pct=0.9 * apart)
    np.testing.assert_allclose(MediapipeSource(past).points_68(a), 0.75 * plain + 0.25 * att)
    mean = dataclasses.replace(tc_on, mesh_attention_parts="none", mesh_attention_blend=0.5)
    np.testing.assert_allclose(MediapipeSource(mean).points_68(a), 0.5 * (plain + att))
    # A face whose region is wider than mesh_attention_max_roi_px is not read again.
    wide = dataclasses.replace(tc_on, mesh_attention_max_roi_px=0.99 * a.roi.size)
    big = MediapipeSource(wide).mesh(f.color, lm)
    assert big.attention is None and big.roi == a.roi
    np.testing.assert_allclose(MediapipeSource(wide).points_68(big), plain)
    near = dataclasses.replace(tc_on, mesh_attention_max_roi_px=1.01 * a.roi.size)
    assert MediapipeSource(near).mesh(f.color, lm).attention is not None
    assert not np.allclose(MP_68_OFFSET_ATTENTION, MP_68_OFFSET)
    assert landmark_rmse(on.points_68(a), lm, f.landmark_visible) < 3.0


def test_the_attention_models_region_is_zero_outside_the_frame():
    """The attention graph gets the ROI's neighbourhood: the frame's pixels where it lies in
    the frame, zeros where it leaves it (as the plain model's crop), with its corner."""
    rgb = np.random.default_rng(4).integers(1, 255, (120, 160, 3), dtype=np.uint8)
    sub, x0, y0 = roi_neighbourhood(rgb, Roi(80.0, 60.0, 40.0, 0.3))
    assert (x0, y0) == (50, 30) and sub.shape == (62, 62, 3)
    np.testing.assert_array_equal(sub, rgb[30:92, 50:112])
    sub, x0, y0 = roi_neighbourhood(rgb, Roi(10.0, 100.0, 40.0, 0.0))
    assert (x0, y0) == (-20, 70) and sub.shape == (62, 62, 3)
    np.testing.assert_array_equal(sub[:50, 20:], rgb[70:120, 0:42])
    assert not sub[50:].any() and not sub[:, :20].any()
    assert roi_neighbourhood(rgb, Roi(-100.0, 60.0, 40.0, 0.0)) is None
    assert roi_neighbourhood(rgb, Roi(80.0, float("nan"), 40.0, 0.0)) is None
    assert shared_attention_mesh().run(rgb, Roi(float("nan"), 60.0, 40.0, 0.0)) is None


def test_offsets_turn_with_the_face():
    rng = np.random.default_rng(2)
    pts = rng.uniform(0, 100, (468, 2))
    pts[33], pts[263] = (20.0, 50.0), (60.0, 50.0)
    base = mesh_to_68(pts)
    assert np.allclose(base - pts[MP_TO_68], 40.0 * MP_68_OFFSET)
    a = np.radians(90)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    turned = mesh_to_68(pts @ R.T)
    assert np.allclose(turned, base @ R.T, atol=1e-9)
    assert np.allclose(mesh_to_68(pts, offsets=False), pts[MP_TO_68])


def test_noise_over_a_head_is_never_tracked(render, ict_model):
    """Regression: colour noise over a head's depth was reported `tracked` (the depth head
    detector started a track and the fit agreed with itself)."""
    cfg = Config()
    source, evidence = landmark_tools(cfg.tracker)
    f = render[1]
    cam = PinholeCamera.from_fov(640, 480, 525.0)
    noise = np.random.default_rng(3).integers(0, 255, f.color.shape, dtype=np.uint8)
    state = TrackState(SubjectRig(ict_model))
    for i in range(3):
        state, res = track_frame(state, noise, f.depth_m, cam, None, cfg, i, source, evidence)
        assert res.status != TRACKED, res.message
    # The real frame is tracked, with a high confidence.
    state, res = track_frame(
        TrackState(SubjectRig(ict_model)), f.color, f.depth_m, cam, None, cfg, 9, source, evidence
    )
    assert res.status == TRACKED and res.confidence > 0.5
    assert res.presence > 0.9 and res.depth_agreement > 0.5


def test_the_regressor_is_checked_against_the_image(proc_model, tiny_regressor):
    """The paper's regressor agrees with itself on anything; the face mesh's presence on the
    region it fits decides. A frame of noise over a head's depth is never `tracked`."""
    import dataclasses

    cfg = Config()
    cfg = dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, landmarks="regressor"))
    source, evidence = landmark_tools(cfg.tracker)
    assert source is None and evidence is not None
    _, _, it = synth.synthesize(proc_model, SynthConfig(frames=1, distance_m=1.2, seed=5))
    f = next(it)
    cam = PinholeCamera.from_fov(640, 480, 525.0)
    noise = np.random.default_rng(4).integers(0, 255, f.color.shape, dtype=np.uint8)
    reg = tiny_regressor[3]
    state = TrackState(SubjectRig(proc_model))
    for i in range(3):
        state, res = track_frame(state, noise, f.depth_m, cam, reg, cfg, i, source, evidence)
        assert res.status != TRACKED, res.message
    # Without the image check the same frames can pass: the check is what rejects them.
    off = dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, evidence="none"))
    _, res = track_frame(TrackState(SubjectRig(proc_model)), noise, f.depth_m, cam, reg, off, 0)
    assert np.isnan(res.presence)


def test_a_room_without_a_person_has_no_tracked_frame(ict_model):
    from pipeline.io import open_recording

    rec = open_recording(data_dir() / "realsense-d435" / "single_depth_color_640x480.bag")
    cfg = Config()
    source, evidence = landmark_tools(cfg.tracker)
    state = TrackState(SubjectRig(ict_model))
    n = 0
    for i, fr in enumerate(rec):
        if i >= 5:
            break
        state, res = track_frame(
            state, fr.color, fr.depth_m, fr.camera, None, cfg, i, source, evidence
        )
        assert res.status != TRACKED
        n += 1
    assert n >= 1


def test_a_real_photograph_is_tracked_within_ten_percent(ict_model):
    faces = [f for f in load_faces68(data_dir() / "faces-68") if f.split == "testing"]
    assert len(faces) == 25
    cfg = Config()
    source, evidence = landmark_tools(cfg.tracker)
    cam = PinholeCamera(525.0, 525.0, 319.5, 239.5, 640, 480)
    for face in faces[:3]:
        rgb, gt = face_frame(face, 40)
        assert np.linalg.norm(gt[:, 0].max() - gt[:, 0].min()) == pytest.approx(
            40 * np.ptp(face.points[:, 0]) / face.box[2]
        )
        _, res = track_frame(
            TrackState(SubjectRig(ict_model)), rgb, None, cam, None, cfg, 0, source, evidence
        )
        assert res.status == TRACKED
        assert nme_pct(res.landmarks_2d, gt) < 10.0


def _photo():
    """A real photograph's face at 55 px, the camera, the default config and its tools."""
    face = [f for f in load_faces68(data_dir() / "faces-68") if f.split == "testing"][0]
    rgb, _ = face_frame(face, 55)
    cam = PinholeCamera(525.0, 525.0, 319.5, 239.5, 640, 480)
    cfg = Config()
    return (rgb, cam, cfg, *landmark_tools(cfg.tracker))


def _first_frame(model, rgb, cam, cfg, source, evidence):
    """The photograph tracked from a fresh state (a start), colour only."""
    return track_frame(
        TrackState(SubjectRig(model)), rgb, None, cam, None, cfg, 0, source, evidence
    )


def test_a_fit_away_from_the_mesh_landmarks_is_lost(ict_model):
    """The fitted face's landmarks are compared with the face mesh's own on the same region:
    on a real photograph they agree (a few per cent); a bound below that loses the frame and
    says why."""
    import dataclasses

    rgb, cam, cfg, source, evidence = _photo()
    _, res = _first_frame(ict_model, rgb, cam, cfg, source, evidence)
    assert res.status == TRACKED
    assert 0.0 < res.evidence_nme_pct < cfg.tracker.max_evidence_nme_pct
    fit = res.landmarks_2d
    shortened = SubjectRig(ict_model).frontal_iod_px(res.params.T, cam) / np.linalg.norm(
        fit[45] - fit[36]
    )
    assert res.evidence_nme_pct == pytest.approx(
        landmark_disagreement_pct(fit, res.tracked_2d, shortened), rel=1e-9
    )
    strict = dataclasses.replace(
        cfg,
        tracker=dataclasses.replace(cfg.tracker, max_evidence_nme_pct=res.evidence_nme_pct / 2),
    )
    _, res2 = _first_frame(ict_model, rgb, cam, strict, source, evidence)
    assert res2.status != TRACKED and "NME" in res2.message


def test_a_track_starts_only_on_surer_evidence_than_it_continues_on(ict_model):
    """Hysteresis: a (re)start needs ``tracker.restart_min_presence``, a running track only
    ``min_presence``. With the start bound above any presence the photograph's face cannot
    start a track, but a running track goes on through it."""
    import dataclasses

    rgb, cam, cfg, source, evidence = _photo()
    state, res = _first_frame(ict_model, rgb, cam, cfg, source, evidence)
    assert res.status == TRACKED and res.restarted
    assert cfg.tracker.restart_min_presence <= res.presence
    strict = dataclasses.replace(
        cfg, tracker=dataclasses.replace(cfg.tracker, restart_min_presence=1.01)
    )
    _, res2 = _first_frame(ict_model, rgb, cam, strict, source, evidence)
    assert res2.status != TRACKED and "too little to start a track" in res2.message
    _, res3 = track_frame(state, rgb, None, cam, None, strict, 1, source, evidence)
    assert res3.status == TRACKED and not res3.restarted


def test_the_disagreement_judges_a_turned_face_at_its_frontal_scale():
    """The normaliser is the seen eye-corner distance lengthened by the fit's foreshortening,
    1-3x: the same pixel error counts the same on a frontal face (ratio 1, or below it), less on
    a turned one, and never less than a third."""
    b = np.zeros((68, 2))
    b[36], b[45] = (100.0, 100.0), (140.0, 100.0)  # seen corners 40 px apart
    a = b.copy()
    a[17:] += (4.0, 0.0)  # 4 px off: 10 % of 40 px
    assert landmark_disagreement_pct(a, b) == pytest.approx(10.0)
    assert landmark_disagreement_pct(a, b, 1.0) == pytest.approx(10.0)
    assert landmark_disagreement_pct(a, b, 0.7) == pytest.approx(10.0)  # never stricter
    assert landmark_disagreement_pct(a, b, 2.0) == pytest.approx(5.0)  # turned: 80 px frontal
    assert landmark_disagreement_pct(a, b, 10.0) == pytest.approx(10.0 / 3)  # at most 3x
    assert landmark_disagreement_pct(a, b, float("nan")) == pytest.approx(10.0)


def test_a_region_that_cuts_the_face_is_grown_before_the_face_is_called_absent(render):
    """A track's region drawn round landmarks that lie inside the face (here the true ones
    shrunk to 0.6 about their centre) cuts it; the network then reads almost no face, and a
    region round its own (shrunken) points does not recover. With the grown retries
    (``tracker.mesh_roi_retry_scales``, the default) the same frame reads as a face; on noise
    they find none."""
    import dataclasses

    f = render[0]
    lm = f.landmarks_2d
    cut = lm.mean(0) + 0.6 * (lm - lm.mean(0))
    plain = MediapipeSource(dataclasses.replace(TrackerConfig(), mesh_roi_retry_scales=()))
    grown = MediapipeSource(TrackerConfig())
    assert plain.mesh(f.color, cut).presence < 0.1
    m = grown.mesh(f.color, cut)
    assert m.presence > 0.9
    assert landmark_rmse(mesh_to_68(m.points), lm, f.landmark_visible) < 4.0
    noise = np.random.default_rng(2).integers(0, 255, f.color.shape, dtype=np.uint8)
    assert grown.mesh(noise, cut).presence < 0.5


def test_a_track_keeps_the_last_pose_as_p_star(render, ict_model):
    """With a track, the mediapipe source's P* is the last frame's pose and expression (no
    per-frame landmark fit), its D carrying the mesh's landmarks."""
    from recon.fitting import FaceParams

    f = render[0]
    cam = PinholeCamera.from_fov(640, 480, 525.0)
    source, _ = landmark_tools(TrackerConfig())
    rig = SubjectRig(ict_model)
    first = source(f.color, f.depth_m, rig, cam, None)
    last = FaceParams(first.params.R, first.params.T, first.params.e)
    nxt = source(render[1].color, render[1].depth_m, rig, cam, last, first.landmarks_68)
    np.testing.assert_array_equal(nxt.params.R, last.R)
    np.testing.assert_array_equal(nxt.params.T, last.T)
    assert landmark_rmse(rig.landmarks_2d(nxt.params, cam), nxt.landmarks_68) < 1e-6
    assert landmark_rmse(nxt.landmarks_68, render[1].landmarks_2d, render[1].landmark_visible) < 4


def test_a_fresh_track_starts_from_a_neutral_expression(render, ict_model):
    """Without a track and with depth, the mediapipe source's P* is the 68-point fit's pose
    with a neutral expression (the fit's own, all weights free, had summed to 17.6 on a restart
    at 0.5 m and the refinement's prior pulled towards it), its D carrying the mesh's landmarks;
    the pose is the fit's, near the truth. Without depth (a photograph) it keeps the fit's."""
    f = render[0]
    cam = PinholeCamera.from_fov(640, 480, 525.0)
    source, _ = landmark_tools(TrackerConfig())
    rig = SubjectRig(ict_model)
    first = source(f.color, f.depth_m, rig, cam, None)
    assert not np.any(first.params.e)
    assert landmark_rmse(rig.landmarks_2d(first.params, cam), first.landmarks_68) < 1e-6
    assert abs(float(first.params.T[2]) - float(f.T[2])) < 0.05
    photo = source(f.color, None, rig, cam, None)
    assert np.any(photo.params.e)


def test_nme_is_the_inner_error_over_the_eye_corner_distance():
    true = np.zeros((68, 2))
    true[36], true[45] = (0.0, 0.0), (50.0, 0.0)
    pred = true.copy()
    pred[17:] += (3.0, 4.0)  # 5 px on every inner point
    assert nme_pct(pred, true) == pytest.approx(10.0)
    pred[:17] += 100.0  # the jaw is not counted
    assert nme_pct(pred, true) == pytest.approx(10.0)


def test_tracker_config_names_its_evidence_defaults():
    tc = TrackerConfig()
    assert tc.landmarks == "mediapipe" and tc.evidence == "mesh" and 0 < tc.min_presence < 1


def test_hybrid_uses_the_regressor_only_where_it_agrees_with_the_mesh(proc_model, tiny_regressor):
    """``landmarks=hybrid``: a restart is always the mesh's; with a track the regressor's
    landmarks (one pass from the last pose) drive E2D where they lie within
    ``hybrid_max_nme_pct`` of the mesh's, else the mesh's do. It needs the regressor."""
    import dataclasses

    from recon.fitting import FaceParams

    _, _, it = synth.synthesize(proc_model, SynthConfig(frames=1, distance_m=1.2, seed=5))
    f = next(it)
    cam = PinholeCamera.from_fov(640, 480, 525.0)
    reg = tiny_regressor[3]
    tc = dataclasses.replace(TrackerConfig(), landmarks="hybrid")
    with pytest.raises(ValueError, match="regressor"):
        landmark_tools(tc)
    rig = SubjectRig(proc_model)
    last = FaceParams(f.R, f.T, np.zeros_like(f.e))
    for bound, by in ((1e9, "regressor"), (0.0, "mesh")):
        source, _ = landmark_tools(dataclasses.replace(tc, hybrid_max_nme_pct=bound), reg)
        assert source(f.color, f.depth_m, rig, cam, None).by == "mesh"  # a restart
        found = source(f.color, f.depth_m, rig, cam, last, rig.landmarks_2d(last, cam))
        assert found.by == by
        if by == "regressor":  # P* is the regressor's pass from the last pose
            want = reg.predict(rig, cv2.cvtColor(f.color, cv2.COLOR_RGB2GRAY), cam, last)
            np.testing.assert_allclose(found.params.R, want.R)
        else:  # the last pose, D carrying the mesh's landmarks
            np.testing.assert_array_equal(found.params.R, last.R)
            assert landmark_rmse(rig.landmarks_2d(found.params, cam), found.landmarks_68) < 1e-6


def test_reading_the_next_frame_ahead_changes_nothing_in_the_track(ict_model):
    """`tracker.mesh_read_ahead`: the next frame's face mesh, read on a worker thread while a
    frame is refined, is used where the frame was tracked and dropped where it was not (a
    frame of colour noise in the middle); the track is the one read frame by frame."""
    sc = SynthConfig(frames=8, distance_m=1.5, seed=5, n_identity=ict_model.n_id)
    scene, _, it = synth.synthesize(ict_model, sc)
    frames, cam = list(it), scene.camera
    noise = np.random.default_rng(1).integers(0, 255, frames[0].color.shape, dtype=np.uint8)
    colors = [f.color for f in frames]
    colors[4] = noise
    cfg = Config()

    def track(read_ahead: bool):
        source, evidence = landmark_tools(cfg.tracker)
        state, out = TrackState(SubjectRig(ict_model)), []
        for i, f in enumerate(frames):
            nxt = colors[i + 1] if read_ahead and i + 1 < len(colors) else None
            state, res = track_frame(
                state, colors[i], f.depth_m, cam, None, cfg, i, source, evidence, nxt
            )
            out.append(res)
        source.close()
        return out, source.reads_ahead

    plain, none = track(False)
    ahead, reads = track(True)
    assert none == {"used": 0, "dropped": 0}
    statuses = [r.status for r in plain]
    assert statuses[4] != TRACKED and statuses.count(TRACKED) == 7, statuses
    assert [r.status for r in ahead] == statuses
    # Frames 1-4 and 6-7 take the frame before's read; the read of frame 5 (made from frame
    # 4's landmarks, a frame that was not tracked) is dropped for a search of its own.
    assert reads == {"used": 6, "dropped": 1}, reads
    for a, b in zip(ahead, plain, strict=True):
        assert a.presence == b.presence or (np.isnan(a.presence) and np.isnan(b.presence))
        if b.status == TRACKED:
            np.testing.assert_array_equal(a.landmarks_2d, b.landmarks_2d)
            np.testing.assert_array_equal(a.params.R, b.params.R)
            np.testing.assert_array_equal(a.params.e, b.params.e)


def test_tracking_threads_limit_numpys_blas_and_give_it_back():
    """`tracker.blas_threads`: numpy's BLAS runs on that many threads while a recording is
    tracked and on its own count again after; 0 leaves it alone."""
    from threadpoolctl import threadpool_info

    from recon.tracker import tracking_threads

    def counts():
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

    before = counts()
    assert before, "numpy's BLAS is not visible to threadpoolctl"
    with tracking_threads(TrackerConfig(blas_threads=1)):
        assert counts() == [1] * len(before)
    assert counts() == before
    with tracking_threads(TrackerConfig(blas_threads=0)):
        assert counts() == before


def test_a_dropped_read_ahead_drops_its_error_and_a_used_one_raises_it():
    """A read made ahead for an image the next frame does not bring was never asked for: its
    error goes with it; a read that is used raises its error where it is used."""
    source = MediapipeSource(TrackerConfig())
    calls = []

    def mesh(color, l68):
        calls.append(color)
        if len(calls) == 1:
            raise RuntimeError("the read ahead failed")
        return None

    source.mesh = mesh
    a, b, l68 = np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64, 3), np.uint8), np.ones((68, 2))
    source.prefetch(a, l68)
    assert source._mesh_of(b, l68) is None  # read again, for b
    assert source.reads_ahead == {"used": 0, "dropped": 1} and calls[1] is b
    calls.clear()
    source.prefetch(a, l68)
    with pytest.raises(RuntimeError, match="read ahead failed"):
        source._mesh_of(a, l68)
    assert source.reads_ahead == {"used": 1, "dropped": 1}
    source.close()
