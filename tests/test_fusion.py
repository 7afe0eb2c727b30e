import numpy as np
import open3d as o3d
import pytest

from recon.config import FusionConfig, MeshConfig
from recon.depth_filter import render_prior
from recon.fusion import (
    FaceFusion,
    FusedMesh,
    head_mask,
    neutralise_depth,
)
from recon.geometry import head_rotation
from recon.mesh import clean_mesh, largest_component_faces
from recon.metrics import point_to_surface_m
from recon.render import render_mesh

RADIUS = 0.08


def _sphere(radius=RADIUS, res=40, center=(0.0, 0.0, 0.0)):
    s = o3d.geometry.TriangleMesh.create_sphere(radius, resolution=res)
    s.translate(center)
    return np.asarray(s.vertices), np.asarray(s.triangles).astype(np.int32)


def test_a_sphere_seen_from_several_head_poses_fuses_in_the_head_frame(cam_asym):
    """The head moves, the camera does not: the volume must hold one sphere around the head
    origin (an extrinsic taken the wrong way round smears it over several places)."""
    V, F = _sphere(center=(0.02, 0.0, 0.0))  # off the head origin, so rotations matter
    fusion = FaceFusion(cam_asym, FusionConfig(voxel_size_m=0.002, use_color=False))
    for yaw in np.radians([-40, -20, 0, 20, 40]):
        R = head_rotation(yaw, 0.1, 0.0)
        T = np.array([0.01, -0.02, 0.9])
        depth = render_mesh(V @ R.T + T, F, cam_asym).depth_m
        fusion.integrate(depth, None, R, T)
    mesh = fusion.extract()
    assert len(mesh.triangles) > 500 and mesh.colors is None
    r = np.linalg.norm(mesh.vertices - [0.02, 0.0, 0.0], axis=1)
    assert np.median(np.abs(r - RADIUS)) < 0.001
    assert np.percentile(np.abs(r - RADIUS), 95) < 0.0025


def test_fewer_frames_than_the_mesh_weight_give_no_mesh_and_no_error(cam_asym):
    """Regression: a volume fused from two frames raised an Open3D error at extraction (two
    real Kinect frames); it is an empty mesh, which the run reports in words."""
    V, F = _sphere()
    cfg = FusionConfig(voxel_size_m=0.002, use_color=False, min_weight=3.0)
    fusion = FaceFusion(cam_asym, cfg)
    for yaw in np.radians([-10, 10]):
        R = head_rotation(yaw, 0.0, 0.0)
        T = np.array([0.0, 0.0, 0.9])
        fusion.integrate(render_mesh(V @ R.T + T, F, cam_asym).depth_m, None, R, T)
    mesh = fusion.extract()
    assert len(mesh.vertices) == 0 and len(mesh.triangles) == 0


@pytest.mark.parametrize("color_frames", [16, 0])
def test_mesh_colours_follow_the_head_not_the_camera(cam_asym, color_frames):
    """The sphere is red where x > 0.02 in the head frame and blue elsewhere, seen from five
    head poses: the mesh's vertex colours (projected from the frames, or fused in the TSDF)
    must be red on that side and blue on the other."""
    centre = np.array([0.02, 0.0, 0.0])
    V, F = _sphere(center=centre)
    fusion = FaceFusion(
        cam_asym, FusionConfig(voxel_size_m=0.002, use_color=True, color_frames=color_frames)
    )
    for yaw in np.radians([-40, -20, 0, 20, 40]):
        R = head_rotation(yaw, 0.1, 0.0)
        T = np.array([0.01, -0.02, 0.9])
        depth = render_mesh(V @ R.T + T, F, cam_asym).depth_m
        rows, cols = np.nonzero(depth > 0)
        pts = cam_asym.backproject(np.stack([cols, rows], 1), depth[rows, cols])
        x_head = ((pts - T) @ R)[:, 0]
        color = np.zeros((cam_asym.height, cam_asym.width, 3), np.uint8)
        color[rows, cols] = np.where((x_head > centre[0])[:, None], [255, 0, 0], [0, 0, 255])
        fusion.integrate(depth, color, R, T)
    mesh = fusion.extract()
    assert mesh.colors is not None and mesh.colors.shape == mesh.vertices.shape
    x = mesh.vertices[:, 0]
    red = mesh.colors[:, 0] > mesh.colors[:, 2]
    assert red[x > centre[0] + 0.01].mean() > 0.95
    assert (~red[x < centre[0] - 0.01]).mean() > 0.95


def test_integrate_checks_the_depth_size(cam_asym):
    fusion = FaceFusion(cam_asym, FusionConfig())
    with pytest.raises(ValueError, match="does not match the camera"):
        fusion.integrate(np.ones((10, 10), np.float32), None, np.eye(3), np.zeros(3))
    assert len(fusion.extract().triangles) == 0  # nothing fused


def _jaw_open_view(model):
    """The procedural face with its jaw open, rendered: (cam, bs, e, R, T, prior)."""
    from recon.camera import PinholeCamera

    cam = PinholeCamera.from_fov(320, 240, 300.0)
    bs = model.blendshapes()
    e = np.zeros(model.n_exp, np.float32)
    e[list(model.expression_names).index("jawOpen")] = 1.0
    R, T = head_rotation(0.15, 0.05, 0.0), np.array([0.0, 0.0, 0.7])
    return cam, bs, e, R, T, render_prior(model, bs, R, T, e, cam)


def test_neutralising_moves_the_observed_face_back_to_its_neutral_shape(proc_model):
    cam, bs, e, R, T, prior = _jaw_open_view(proc_model)
    depth = prior.depth_m.copy()  # the camera sees exactly the expressed face
    mask = head_mask(prior, depth, FusionConfig())
    assert mask.sum() > 500
    neut = neutralise_depth(depth, mask, prior, bs, R, e, cam)

    def to_head(d):
        rows, cols = np.nonzero(d > 0)
        z = d[rows, cols]
        pts = np.stack([(cols - cam.cx) / cam.fx * z, (rows - cam.cy) / cam.fy * z, z], 1)
        return (pts - T) @ R  # R^T (x - T)

    tris = proc_model.render_triangles
    before = point_to_surface_m(to_head(np.where(mask, depth, 0)), bs.B0, tris)
    after = point_to_surface_m(to_head(neut), bs.B0, tris)
    assert before.max() > 0.006  # the open jaw is off the neutral face
    assert np.median(after) < 0.0005 and np.percentile(after, 95) < 0.002
    assert after.mean() < 0.3 * before.mean()


def test_neutralising_leaves_out_the_points_the_expression_moves_far(proc_model):
    from recon.fusion import expression_offset_cam

    cam, bs, e, R, T, prior = _jaw_open_view(proc_model)
    depth = prior.depth_m.copy()
    mask = head_mask(prior, depth, FusionConfig())
    rows, cols = np.nonzero(mask)
    moved = np.linalg.norm(expression_offset_cam(prior, bs, R, e, rows, cols), axis=1)
    limit = 0.002
    assert (moved > limit).sum() > 100 and (moved <= limit).sum() > 100
    full = neutralise_depth(depth, mask, prior, bs, R, e, cam)
    part = neutralise_depth(depth, mask, prior, bs, R, e, cam, max_offset_m=limit)
    # What is left out is what moved far: the pixels of the points left in match the full
    # neutralisation, and fewer pixels are filled.
    assert 0 < (part > 0).sum() < (full > 0).sum()
    near = mask.copy()
    near[rows[moved > limit], cols[moved > limit]] = False
    alone = neutralise_depth(depth, near, prior, bs, R, e, cam)
    np.testing.assert_array_equal(part, alone)
    np.testing.assert_array_equal(
        neutralise_depth(depth, mask, prior, bs, R, e, cam, max_offset_m=np.inf), full
    )


def test_head_mask_keeps_the_background_out(proc_model, cam_asym):
    bs = proc_model.blendshapes()
    R, T = head_rotation(0.0, 0.0, 0.0), np.array([0.0, 0.0, 1.0])
    prior = render_prior(proc_model, bs, R, T, np.zeros(proc_model.n_exp), cam_asym)
    depth = np.where(prior.render.mask, prior.depth_m, 2.5).astype(np.float32)
    m = head_mask(prior, depth, FusionConfig(region="head", head_margin_px=2, max_gap_m=0.02))
    assert m[prior.render.mask].all() and not m[depth > 2.0].any()
    # region "face": the same, inside the face area's box (plus the margin) only.
    face = head_mask(prior, depth, FusionConfig(region="face", head_margin_px=2, max_gap_m=0.02))
    r0, r1, c0, c1 = prior.roi
    box = np.zeros_like(face)
    box[max(r0 - 2, 0) : r1 + 2, max(c0 - 2, 0) : c1 + 2] = True
    assert face.any() and not face[~box].any() and not face[depth > 2.0].any()
    assert face[prior.render.mask & box].all()
    assert face.sum() < m.sum()  # the procedural head reaches beyond its face area


def test_clean_mesh_keeps_the_main_component_and_its_shape():
    V1, F1 = _sphere(res=30)
    V2, F2 = _sphere(radius=0.01, res=6, center=(0.3, 0, 0))
    V = np.r_[V1, V2]
    F = np.r_[F1, F2 + len(V1)]
    C = np.tile([0.2, 0.5, 0.8], (len(V), 1))
    assert largest_component_faces(F) == len(F1)
    out = clean_mesh(FusedMesh(V, F, C), MeshConfig(taubin_steps=10))
    assert len(out.triangles) == len(F1)
    r = np.linalg.norm(out.vertices, axis=1)
    assert np.abs(r - RADIUS).max() < 0.002  # Taubin does not shrink it
    np.testing.assert_allclose(out.colors, np.tile([0.2, 0.5, 0.8], (len(r), 1)), atol=0.01)
    small = clean_mesh(FusedMesh(V, F, C), MeshConfig(target_faces=400))
    assert 380 <= len(small.triangles) <= 400


def test_clean_mesh_closes_a_small_hole():
    V, F = _sphere(res=30)
    holed = FusedMesh(V, F[1:], None)  # one triangle missing
    out = clean_mesh(holed, MeshConfig(taubin_steps=0, max_hole_edges=10))
    assert len(out.triangles) == len(F)
    open_ = clean_mesh(holed, MeshConfig(taubin_steps=0, max_hole_edges=0))
    assert len(open_.triangles) == len(F) - 1


def test_the_fusion_filters_with_its_own_prior_correction(proc_model):
    """``frame_depth`` fuses the face-prior filter's output with
    ``fusion.prior_correction_sigma_px`` and writes the filter's own; negative fuses the latter."""
    import dataclasses

    from pipeline.reconstruct import frame_depth
    from recon.camera import PinholeCamera
    from recon.config import Config
    from recon.depth_filter import expand_roi, recover_depth

    cam = PinholeCamera.from_fov(320, 240, 300.0)
    bs = proc_model.blendshapes()
    R, T = head_rotation(0.1, 0.05, 0.0), np.array([0.0, 0.0, 0.8])
    e = np.zeros(proc_model.n_exp, np.float32)
    prior = render_prior(proc_model, bs, R, T, e, cam)
    rng = np.random.default_rng(3)
    noisy = np.where(prior.depth_m > 0, prior.depth_m + 0.004 * rng.standard_normal(), 0)
    depth = (noisy + 0.002 * rng.standard_normal(noisy.shape) * (noisy > 0)).astype(np.float32)
    color = np.full(depth.shape + (3,), 128, np.uint8)
    rec = {"R": R.tolist(), "T": T.tolist(), "e": e.tolist()}
    cfg = Config()
    fd = frame_depth(proc_model, bs, rec, color, depth, cam, cfg, neutralise=False)
    box = expand_roi(prior.roi, cfg.depth_filter.margin_px, depth.shape)
    own = recover_depth(depth, color, prior.depth_m, box, cfg.depth_filter)
    narrow_cfg = dataclasses.replace(
        cfg.depth_filter, prior_correction_sigma_px=cfg.fusion.prior_correction_sigma_px
    )
    narrow = recover_depth(depth, color, prior.depth_m, box, narrow_cfg)
    np.testing.assert_array_equal(fd.filtered_m, own)
    np.testing.assert_array_equal(fd.fusion_source_m, narrow)
    assert np.abs(narrow - own).max() > 1e-4
    fused = fd.fuse_m > 0
    assert fused.sum() > 500 and np.array_equal(fd.fuse_m[fused], narrow[fused])
    same = dataclasses.replace(
        cfg, fusion=dataclasses.replace(cfg.fusion, prior_correction_sigma_px=-1.0)
    )
    fd2 = frame_depth(proc_model, bs, rec, color, depth, cam, same, neutralise=False)
    assert fd2.fusion_filtered_m is None
    np.testing.assert_array_equal(fd2.fuse_m[fd2.fuse_m > 0], own[fd2.fuse_m > 0])
    # A pass nothing asks for is not run; what is asked for is unchanged.
    args = (proc_model, bs, rec, color, depth, cam)
    fuse_only = frame_depth(*args, cfg, neutralise=False, need_filtered=False)
    assert fuse_only.filtered_m is None
    np.testing.assert_array_equal(fuse_only.fuse_m, fd.fuse_m)
    np.testing.assert_array_equal(fuse_only.fusion_source_m, narrow)
    own_only = frame_depth(*args, cfg, neutralise=False, need_fuse=False)
    assert own_only.fuse_m is None and own_only.fusion_filtered_m is None
    np.testing.assert_array_equal(own_only.filtered_m, own)
    shared = frame_depth(*args, same, neutralise=False, need_filtered=False)
    np.testing.assert_array_equal(shared.filtered_m, own)  # the fusion draws on it
    np.testing.assert_array_equal(shared.fuse_m, fd2.fuse_m)


@pytest.mark.parametrize("max_mm", [0.0, 2.0])
def test_the_fusion_neutralises_with_the_configured_limit(proc_model, max_mm):
    import dataclasses

    from pipeline.reconstruct import frame_depth
    from recon.config import Config

    cam, bs, e, R, T, prior = _jaw_open_view(proc_model)
    depth = prior.depth_m.astype(np.float32)
    color = np.full(depth.shape + (3,), 128, np.uint8)
    rec = {"R": R.tolist(), "T": T.tolist(), "e": e.tolist()}
    base = Config()
    cfg = dataclasses.replace(
        base, fusion=dataclasses.replace(base.fusion, neutralise_max_mm=max_mm)
    )
    fd = frame_depth(proc_model, bs, rec, color, depth, cam, cfg)
    mask = head_mask(fd.prior, fd.fusion_source_m, cfg.fusion)
    limit = max_mm / 1000 if max_mm > 0 else np.inf
    want = neutralise_depth(fd.fusion_source_m, mask, fd.prior, bs, R, e, cam, limit)
    np.testing.assert_array_equal(fd.fuse_m, want)
    full = neutralise_depth(fd.fusion_source_m, mask, fd.prior, bs, R, e, cam)
    assert ((fd.fuse_m > 0).sum() < (full > 0).sum()) == (max_mm > 0)
