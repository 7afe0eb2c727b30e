import numpy as np

from recon.camera import PinholeCamera
from recon.detect import detect_depth, params_from_box
from recon.fitting import SubjectRig
from recon.geometry import FRONTAL_R
from recon.render import render_mesh


def test_a_depth_detection_puts_the_start_face_where_the_face_is(ict_model):
    """A head at 2.5 m in front of a wall, found in the depth alone: the start's landmarks
    must land on the face (the crown is what the depth sees; the face is well below it)."""
    cam = PinholeCamera(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)
    V = ict_model.shape(np.zeros(ict_model.n_id, np.float32), np.zeros(ict_model.n_exp))
    T = np.array([0.02, 0.01, 2.5])
    S = V @ FRONTAL_R.T + T
    depth = render_mesh(S, ict_model.render_triangles, cam).depth_m
    depth = np.where(depth > 0, depth, 3.6).astype(np.float32)  # the wall behind
    box = detect_depth(depth, cam)
    assert box is not None and box.source == "depth" and box.crown_v >= 0
    rig = SubjectRig(ict_model)
    p = params_from_box(rig, box, cam)
    lm = ict_model.landmark_idx
    true_c = cam.project(S[lm]).mean(axis=0)
    start_c = cam.project(V[lm] @ np.asarray(p.R).T + p.T).mean(axis=0)
    face_px = np.ptp(cam.project(S[lm])[:, 0])
    assert np.abs(start_c - true_c).max() < 0.1 * face_px
    assert abs(p.T[2] - T[2]) < 0.05
