import numpy as np
import open3d as o3d
import pytest

from recon.geometry import vertex_normals
from recon.render import projected_roi, rasterize_mesh, render_mesh

RENDERERS = pytest.mark.parametrize("render", [render_mesh, rasterize_mesh])
"""The known answers hold for the ray caster and for the rasteriser alike."""


def _plane(z, half=5.0):
    """Two triangles at depth z, counter-clockwise seen from the camera (normal towards it)."""
    V = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    F = np.array([[0, 2, 1], [0, 3, 2]])
    return V, F


@RENDERERS
def test_plane_depth_and_linear_attribute(cam_asym, render):
    V, F = _plane(2.0)
    r = render(V, F, cam_asym)
    assert r.mask.all()
    np.testing.assert_allclose(r.depth_m, 2.0, rtol=1e-6)
    # x is linear on the plane, so barycentric interpolation gives it exactly per pixel.
    x_img = r.interpolate(V[:, 0])
    u = np.arange(cam_asym.width)
    np.testing.assert_allclose(x_img[7], (u - cam_asym.cx) / cam_asym.fx * 2.0, atol=1e-5)
    y_img = r.interpolate(V[:, 1])
    v = np.arange(cam_asym.height)
    np.testing.assert_allclose(y_img[:, 11], (v - cam_asym.cy) / cam_asym.fy * 2.0, atol=1e-5)
    # Barycentric weights are a partition of unity; normals agree with vertex_normals.
    np.testing.assert_allclose(r.bary.sum(-1), 1.0, atol=1e-6)
    np.testing.assert_allclose(r.normal_cam[5, 5], vertex_normals(V, F)[0], atol=1e-6)
    assert r.normal_cam[5, 5, 2] == pytest.approx(-1.0)


@RENDERERS
def test_sphere_depth_and_silhouette(cam_asym, render):
    mesh = o3d.geometry.TriangleMesh.create_sphere(radius=0.1, resolution=60)
    V = np.asarray(mesh.vertices) + [0.0, 0.0, 1.0]
    F = np.asarray(mesh.triangles)
    r = render(V, F, cam_asym)
    cu, cv = round(cam_asym.cx), round(cam_asym.cy)
    assert r.depth_m[cv, cu] == pytest.approx(0.9, abs=1e-3)
    # Silhouette half-width along the row through the centre: f r / sqrt(d^2 - r^2).
    row = np.flatnonzero(r.mask[cv])
    expect = cam_asym.fx * 0.1 / np.sqrt(1.0 - 0.01)
    assert (row.max() - row.min() + 1) / 2 == pytest.approx(expect, abs=1.5)
    col = np.flatnonzero(r.mask[:, cu])
    assert (col.max() - col.min() + 1) / 2 == pytest.approx(expect * 455 / 410, abs=1.5)
    # Interpolated z of the hit points equals the rendered depth.
    np.testing.assert_allclose(r.interpolate(V[:, 2])[r.mask], r.depth_m[r.mask], atol=1e-5)
    nv = r.nearest_vertex()
    assert (nv[r.mask] >= 0).all() and (nv[~r.mask] == -1).all()


@RENDERERS
def test_roi_and_misses(cam_asym, render):
    V, F = _plane(1.0, half=0.02)  # small square in the middle
    r = render(V, F, cam_asym)
    assert 0 < r.mask.sum() < 0.2 * r.mask.size
    assert (r.depth_m[~r.mask] == 0).all() and (r.tri_id[~r.mask] == -1).all()
    assert projected_roi(V - [0, 0, 2.0], cam_asym) is None  # behind the camera
    assert not render(V - [0, 0, 2.0], F, cam_asym).mask.any()
    assert not render(V + [5.0, 0, 0], F, cam_asym).mask.any()  # outside the image


def test_pixel_offsets_shift_the_rays(cam_asym):
    # A plane tilted along x: depth changes with u, so a +0.5 px offset samples half a pixel on.
    V = np.array([[-5, -5, 1.5], [5, -5, 3.5], [5, 5, 3.5], [-5, 5, 1.5]], float)
    F = np.array([[0, 2, 1], [0, 3, 2]])
    base = render_mesh(V, F, cam_asym)
    off = np.zeros((cam_asym.height, cam_asym.width, 2), np.float32)
    off[..., 0] = 1.0
    shifted = render_mesh(V, F, cam_asym, pixel_offsets=off)
    np.testing.assert_allclose(shifted.depth_m[20, 10:100], base.depth_m[20, 11:101], rtol=1e-5)
    with pytest.raises(ValueError, match="pixel_offsets"):
        render_mesh(V, F, cam_asym, pixel_offsets=off[:, :-1])


def test_the_rasteriser_sees_what_the_ray_caster_sees(ict_model):
    """The face prior's rasteriser against Open3D's ray casting on the real head, near and far,
    turned: the same pixels, the same triangles, the same depth and weights."""
    from recon import face_model as fm
    from recon.camera import PinholeCamera
    from recon.geometry import head_rotation

    cam = PinholeCamera(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)
    bs = ict_model.blendshapes()
    e = np.full(ict_model.n_exp, 0.2, np.float32)
    for dist, yaw in ((2.0, 0.3), (0.5, -0.5), (1.2, 0.8)):
        R, T = head_rotation(yaw, 0.1, 0.05), np.array([0.02, -0.01, dist])
        V = fm.transform(bs.blend(e), R, T)
        a = render_mesh(V, ict_model.render_triangles, cam)
        b = rasterize_mesh(V, ict_model.render_triangles, cam)
        assert a.mask.sum() > 1000
        assert (a.mask != b.mask).sum() <= 1e-3 * a.mask.sum()  # edge pixels at most
        both = a.mask & b.mask
        assert (a.tri_id[both] == b.tri_id[both]).mean() > 0.999
        same = both & (a.tri_id == b.tri_id)
        np.testing.assert_allclose(b.depth_m[same], a.depth_m[same], atol=1e-5)
        np.testing.assert_allclose(b.bary[same], a.bary[same], atol=2e-3)
        np.testing.assert_allclose(b.normal_cam[same], a.normal_cam[same], atol=1e-5)
