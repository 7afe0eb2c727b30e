import json

import numpy as np
import open3d as o3d
import pytest

from recon.camera import PinholeCamera


def test_project_hand_computed(cam_asym):
    p = np.array([[0.1, -0.05, 2.0]])
    uv = cam_asym.project(p)
    assert uv[0] == pytest.approx([410.0 * 0.05 + 83.3, 455.0 * -0.025 + 57.8])


def test_project_backproject_round_trip(cam_asym, rng):
    pts = np.c_[rng.uniform(-0.3, 0.3, (50, 2)), rng.uniform(0.5, 3.0, 50)]
    back = cam_asym.backproject(cam_asym.project(pts), pts[:, 2])
    np.testing.assert_allclose(back, pts, rtol=1e-12, atol=1e-12)


def test_depth_to_points_pins_row_column_convention(cam_asym):
    depth = np.zeros(cam_asym.shape, np.float32)
    depth[3, 100] = 1.5  # row 3, column 100
    pts, pix = cam_asym.depth_to_points(depth)
    assert pix.tolist() == [[3, 100]]
    np.testing.assert_allclose(
        pts[0], [(100 - 83.3) / 410.0 * 1.5, (3 - 57.8) / 455.0 * 1.5, 1.5], rtol=1e-6
    )
    # Each returned point projects back onto its own pixel.
    np.testing.assert_allclose(cam_asym.project(pts)[0], [100, 3], atol=1e-4)


def test_depth_to_points_skips_invalid_and_checks_size(cam_asym):
    d = np.full(cam_asym.shape, np.nan, np.float32)
    d[0, 0] = 0.0
    d[1, 1] = 2.0
    pts, _ = cam_asym.depth_to_points(d)
    assert len(pts) == 1
    with pytest.raises(ValueError, match="160x112"):
        cam_asym.depth_to_points(np.zeros((160, 112)))


def test_pixel_rays_have_unit_z_and_hit_pixels(cam_asym):
    rays = cam_asym.pixel_rays()
    assert rays.shape == (112, 160, 3)
    assert np.all(rays[..., 2] == 1)
    np.testing.assert_allclose(cam_asym.project(rays[20, 70][None] * 2.0)[0], [70, 20], atol=1e-4)


def test_json_matches_open3d_both_ways(cam_asym, tmp_path):
    ours = tmp_path / "ours.json"
    ours.write_text(json.dumps(cam_asym.to_json_dict()))
    o3d_intr = o3d.io.read_pinhole_camera_intrinsic(str(ours))
    np.testing.assert_allclose(np.asarray(o3d_intr.intrinsic_matrix), cam_asym.K)
    assert (o3d_intr.width, o3d_intr.height) == (160, 112)

    theirs = tmp_path / "theirs.json"
    o3d.io.write_pinhole_camera_intrinsic(str(theirs), cam_asym.to_open3d())
    assert PinholeCamera.from_json_dict(json.loads(theirs.read_text())) == cam_asym


def test_json_errors_say_what_is_wrong():
    with pytest.raises(ValueError, match="intrinsic_matrix"):
        PinholeCamera.from_json_dict({"width": 10, "height": 10})
    with pytest.raises(ValueError, match="9 numbers"):
        PinholeCamera.from_json_dict({"width": 10, "height": 10, "intrinsic_matrix": [1, 2]})
    row_major = [500, 0, 320, 0, 500, 240, 0, 0, 1]  # a common mistake
    with pytest.raises(ValueError, match="column-major"):
        PinholeCamera.from_json_dict({"width": 640, "height": 480, "intrinsic_matrix": row_major})
    with pytest.raises(ValueError, match="positive"):
        PinholeCamera(-1, 1, 0, 0, 10, 10)


def test_scaled_keeps_pixel_centre_convention(cam_asym):
    half = cam_asym.scaled(0.5)
    p = np.array([[0.02, 0.03, 1.0]])
    # A point's pixel in the half-size image is (uv + 0.5) * 0.5 - 0.5.
    np.testing.assert_allclose(half.project(p), (cam_asym.project(p) + 0.5) * 0.5 - 0.5)
    assert (half.width, half.height) == (80, 56)
