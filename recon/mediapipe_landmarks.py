"""A second landmark source that knows real faces: mediapipe's face mesh mapped to 68 points.

mediapipe 0.10.14 ships its face detector and mesh models inside the wheel and runs offline.
Its detector misses small faces on full frames, so the mesh runs on a square crop around the
face (from the previous frame, or a detection), upscaled to ``crop_px``; the 468 mesh points are
mapped back to the frame and to the 68-point iBUG scheme with :data:`MP_TO_68`.

:data:`MP_TO_68` was derived by ``scripts/derive_mediapipe_map.py``: on noiseless ICT-FaceKit
renders at 0.9 m, each of the 68 landmarks takes the mesh point nearest to it on average.

Install mediapipe without its dependencies (they would replace the headless OpenCV with
opencv-contrib-python and pull jax): ``pip install --no-deps mediapipe==0.10.14`` plus
``absl-py attrs flatbuffers "protobuf>=4.25,<5" matplotlib``; ``make`` does this.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from recon import face_model as fm
from recon.face_mesh import LEFT_EYE_OUTER, RIGHT_EYE_OUTER, Roi

MP_TO_68 = np.array([
    34, 227, 137, 213, 138, 150, 149, 171, 152, 396, 378, 379, 397, 435, 366, 447, 356,  # jaw
    71, 63, 105, 66, 107, 336, 296, 282, 283, 300,  # brows
    6, 197, 195, 4, 98, 97, 2, 326, 460,  # nose
    33, 161, 159, 26, 145, 163, 341, 384, 387, 249, 373, 252,  # eyes
    61, 40, 37, 0, 267, 269, 291, 321, 314, 17, 181, 91,  # outer lips
    76, 81, 13, 311, 308, 402, 14, 178,  # inner lips
])  # fmt: skip
"""mediapipe face-mesh index of each of the 68 landmarks (iBUG order)."""

MP_68_OFFSET = np.array([
    [-0.0407, +0.0443], [-0.0325, +0.0738], [-0.0134, +0.1211], [-0.0398, +0.0584],
    [-0.0290, +0.0408], [-0.1041, -0.0856], [-0.0395, +0.0168], [-0.0514, +0.0795],
    [-0.0058, +0.0355], [+0.0611, +0.0953], [+0.0098, +0.0207], [+0.0924, -0.0374],
    [+0.0153, +0.0277], [+0.0569, +0.0643], [+0.0654, +0.1817], [+0.0925, +0.1145],
    [+0.0812, +0.0429], [+0.0090, +0.0770], [+0.0056, -0.0002], [+0.0287, +0.0163],
    [+0.0309, +0.0157], [+0.0175, +0.0465], [-0.0109, +0.0450], [-0.0214, +0.0119],
    [+0.0051, -0.0539], [+0.0344, -0.0295], [+0.0092, +0.0525], [+0.0119, -0.0590],
    [+0.0073, -0.0099], [+0.0049, +0.0447], [+0.0205, -0.0012], [+0.0244, -0.0133],
    [-0.0012, -0.0000], [+0.0061, +0.0212], [+0.0055, -0.0080], [-0.0042, +0.0140],
    [+0.0232, +0.0297], [+0.0609, +0.0001], [+0.0614, +0.0279], [+0.0185, -0.0224],
    [+0.0459, +0.0013], [+0.0492, +0.0150], [+0.0307, -0.0045], [+0.0468, +0.0040],
    [-0.0261, +0.0159], [+0.0077, +0.0145], [-0.0044, +0.0099], [+0.0284, -0.0350],
    [-0.0103, +0.0082], [+0.0274, -0.0013], [+0.0020, +0.0257], [+0.0040, +0.0272],
    [-0.0000, +0.0176], [+0.0453, +0.0295], [+0.0173, +0.0212], [-0.0235, +0.0568],
    [-0.0096, +0.0204], [-0.0061, +0.0159], [+0.0586, +0.0502], [+0.0078, +0.0540],
    [+0.0166, +0.0212], [+0.0211, +0.0104], [+0.0067, +0.0069], [-0.0802, -0.0013],
    [+0.0065, +0.0182], [-0.0732, +0.0411], [-0.0008, +0.0283], [+0.0256, +0.0400],
])  # fmt: skip
"""Per landmark, where people annotate it relative to its mapped mesh point, in the face's own
frame (:func:`face_frame_axes`: x along the outer eye corners, y down the face, in units of
their distance); from scripts/derive_mediapipe_offsets.py on faces-68's training split."""

MP_68_OFFSET_ATTENTION = np.array([
    [-0.0225, +0.0482], [-0.0117, +0.0887], [+0.0037, +0.1175], [-0.0199, +0.0581],
    [-0.0092, +0.0426], [-0.0734, -0.0824], [-0.0130, +0.0062], [-0.0356, +0.0842],
    [+0.0133, +0.0470], [+0.0836, +0.1025], [+0.0321, +0.0299], [+0.1121, -0.0515],
    [+0.0351, +0.0314], [+0.0768, +0.0663], [+0.0786, +0.1883], [+0.0889, +0.1212],
    [+0.0715, +0.0492], [+0.0364, +0.0997], [+0.0312, +0.0221], [+0.0579, +0.0229],
    [+0.0549, +0.0266], [+0.0376, +0.0678], [+0.0095, +0.0534], [-0.0073, +0.0312],
    [+0.0195, -0.0390], [+0.0507, -0.0224], [+0.0196, +0.0687], [+0.0256, -0.0504],
    [+0.0224, +0.0085], [+0.0233, +0.0589], [+0.0329, +0.0166], [+0.0486, +0.0047],
    [+0.0204, +0.0134], [+0.0254, +0.0328], [+0.0186, +0.0102], [+0.0103, +0.0232],
    [+0.0422, +0.0412], [+0.0861, +0.0167], [+0.0954, +0.0356], [+0.0439, -0.0094],
    [+0.0786, +0.0154], [+0.0712, +0.0283], [+0.0371, +0.0131], [+0.0578, +0.0223],
    [-0.0106, +0.0257], [+0.0258, +0.0291], [+0.0130, +0.0327], [+0.0341, -0.0109],
    [+0.0036, +0.0175], [+0.0452, +0.0083], [+0.0277, +0.0423], [+0.0272, +0.0340],
    [+0.0187, +0.0245], [+0.0568, +0.0396], [+0.0160, +0.0217], [-0.0187, +0.0570],
    [+0.0099, +0.0309], [+0.0231, +0.0300], [+0.0848, +0.0687], [+0.0345, +0.0575],
    [+0.0391, +0.0209], [+0.0685, +0.0120], [+0.0200, +0.0217], [-0.0679, +0.0115],
    [-0.0025, +0.0186], [-0.0632, +0.0309], [+0.0216, +0.0244], [+0.0481, +0.0302],
])  # fmt: skip
"""As :data:`MP_68_OFFSET` for the attention model's points (``tracker.mesh_attention``; its
lips, eyes and the rest of its mesh sit a little aside of the plain model's); from
``scripts/derive_mediapipe_offsets.py --attention`` on the same photographs."""


def face_frame_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The face's own 2D frame from its mesh points (468, 2+): origin (the outer eye corners'
    midpoint), unit x along them (the subject's right to left eye), unit y perpendicular (down
    the face), and their distance (pixels)."""
    a, b = points[RIGHT_EYE_OUTER, :2], points[LEFT_EYE_OUTER, :2]
    d = b - a
    scale = float(np.linalg.norm(d))
    ux = d / max(scale, 1e-9)
    return (a + b) / 2, ux, np.array([-ux[1], ux[0]]), scale


ATTENTION_PARTS = {
    "all": np.arange(68),
    "lips_eyes": np.r_[36:68],
    "lips": np.r_[48:68],
    "none": np.r_[0:0],
}
"""The 68 landmarks ``TrackerConfig.mesh_attention_parts`` takes from the attention model."""


def mesh_to_68(points: np.ndarray, offsets: bool = True, attention: bool = False) -> np.ndarray:
    """(68, 2) iBUG landmarks from the face mesh's points: :data:`MP_TO_68`, moved by
    :data:`MP_68_OFFSET` (:data:`MP_68_OFFSET_ATTENTION` for the attention model's points) in
    the face's own frame when ``offsets``."""
    l68 = points[MP_TO_68, :2].astype(np.float64)
    if not offsets:
        return l68
    off = MP_68_OFFSET_ATTENTION if attention else MP_68_OFFSET
    _, ux, uy, scale = face_frame_axes(points)
    return l68 + scale * (off[:, :1] * ux + off[:, 1:] * uy)


INSTALL_HINT = (
    "install mediapipe without its dependencies: pip install --no-deps mediapipe==0.10.14 "
    'absl-py attrs flatbuffers "protobuf>=4.25,<5" matplotlib (make test / make demo do this)'
)


class MediapipeLandmarker:
    """mediapipe face mesh on face crops.

    Args:
        crop_px: side of the square crop the mesh runs on, pixels.
        crop_scale: crop side as a multiple of the face box's larger side.
    """

    def __init__(self, crop_px: int = 256, crop_scale: float = 1.7):
        try:
            import mediapipe as mp
        except ImportError as exc:  # pragma: no cover - exercised where mediapipe is absent
            raise RuntimeError(f"mediapipe is not installed; {INSTALL_HINT}") from exc
        self._mesh = mp.solutions.face_mesh.FaceMesh(
            static_image_mode=True,
            max_num_faces=1,
            refine_landmarks=False,
            min_detection_confidence=0.5,
        )
        self.crop_px = crop_px
        self.crop_scale = crop_scale

    def mesh_points(
        self, rgb: np.ndarray, box: tuple[float, float, float, float] | None
    ) -> np.ndarray | None:
        """The 468 mesh points (frame pixels) of the face in ``box`` (x0, y0, x1, y1), or of the
        face mediapipe finds on the full frame when ``box`` is None; None when none is found."""
        H, W = rgb.shape[:2]
        if box is None:
            pts = self._run(rgb)
            if pts is None:
                return None
            box = (*pts.min(0), *pts.max(0))
        x0, y0, x1, y1 = box
        side = self.crop_scale * max(x1 - x0, y1 - y0, 8.0)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        c0, r0 = int(round(cx - side / 2)), int(round(cy - side / 2))
        n = int(round(side))
        crop = np.zeros((n, n, 3), np.uint8)  # zero padding where the crop leaves the frame
        a0, b0 = max(c0, 0), max(r0, 0)
        a1, b1 = min(c0 + n, W), min(r0 + n, H)
        if a1 <= a0 or b1 <= b0:
            return None
        crop[b0 - r0 : b1 - r0, a0 - c0 : a1 - c0] = rgb[b0:b1, a0:a1]
        s = self.crop_px / n
        pts = self._run(
            cv2.resize(
                crop,
                (self.crop_px, self.crop_px),
                interpolation=cv2.INTER_CUBIC if s > 1 else cv2.INTER_AREA,
            )
        )
        if pts is None:
            return None
        return pts / s + np.array([c0, r0], np.float64)

    def landmarks_68(
        self, rgb: np.ndarray, box: tuple[float, float, float, float] | None
    ) -> np.ndarray | None:
        """(68, 2) landmarks in frame pixels, or None."""
        pts = self.mesh_points(rgb, box)
        return None if pts is None else pts[MP_TO_68]

    def _run(self, img: np.ndarray) -> np.ndarray | None:
        res = self._mesh.process(np.ascontiguousarray(img))
        if not res.multi_face_landmarks:
            return None
        h, w = img.shape[:2]
        lm = res.multi_face_landmarks[0].landmark
        # mediapipe's normalised coordinates put pixel centres at (i + 0.5) / size.
        return np.array([(p.x * w - 0.5, p.y * h - 0.5) for p in lm], np.float64)


def roi_from_68(l68: np.ndarray, scale: float) -> Roi:
    """A face-mesh ROI from 68 landmarks (a last frame's track): the mesh's own extent runs
    from above the brows to the chin, so the 68 points' box is grown by ``scale`` and moved up
    by a tenth of its height; turned so the outer eye corners (36, 45) lie level."""
    d = l68[45] - l68[36]
    angle = float(np.arctan2(d[1], d[0]))
    c, n = np.cos(angle), np.sin(angle)
    R = np.array([[c, n], [-n, c]])
    q = l68 @ R.T
    lo, hi = q.min(0), q.max(0)
    centre = (lo + hi) / 2 - np.array([0.0, 0.1 * (hi[1] - lo[1])])
    centre = R.T @ centre
    return Roi(float(centre[0]), float(centre[1]), float(scale * max(hi - lo)), angle)


class MediapipeSource:
    """Tracker landmark source: mediapipe's face mesh, then the model fitted to it (eq. 7).

    Where there is no track, faces are looked for with the full-range detector
    (:class:`recon.face_mesh.FaceDetector`); the mesh runs on each of the best
    ``max_candidates`` detections and the one with the highest face presence is kept. With a
    track, the mesh runs on the ROI of the last frame's landmarks (its own, as mediapipe tracks:
    the refined model may sit a few pixels aside of them) and once more on the ROI of its own
    points. Where the presence is still low, it runs again on that region grown
    (``TrackerConfig.mesh_roi_retry_scales``), keeping the highest presence. With
    ``TrackerConfig.mesh_attention`` (on by default) the final region is read again by the
    attention model (:class:`recon.face_mesh.AttentionMesh`; faces no wider than
    ``TrackerConfig.mesh_attention_max_roi_px``), whose landmarks replace the plain model's for
    ``TrackerConfig.mesh_attention_parts`` where the two agree and are mixed with them
    elsewhere (:meth:`points_68`); the plain pass keeps the presence. P*: without a
    track, the model fitted to the 68 points (eq. 7) and moved along the ray to the measured
    depth (:func:`snap_to_depth`), with a neutral expression where there is depth (a colour
    photograph keeps the fit's); with a track, the last frame's refined pose with a neutral
    expression (``TrackerConfig.mesh_fit_iters_tracking``) but for the share of the last
    frame's smile that ``TrackerConfig.mesh_carry_smile`` keeps (:func:`carried_expression`),
    its D carrying the mesh's landmarks. Returns a :class:`Sourced` (P* with D, the 68 mesh
    landmarks, and the face presence) or None when no face is found.
    """

    def __init__(self, tc, fit_iters: int = 5, regressor=None):
        from recon.face_mesh import FaceDetector, FaceMeshNet

        self.tc = tc
        self.net = FaceMeshNet()
        self.attention = None
        if tc.mesh_attention:
            from recon.face_mesh import shared_attention_mesh

            self.attention = shared_attention_mesh()
        self.detector = FaceDetector(
            tc.detect_min_score, tc.detect_window_px, tc.detect_fine_window_px
        )
        self.fit_iters = fit_iters
        self.regressor = regressor
        self._pool = None
        self._ahead = None  # (colour, l68, future) of the frame read ahead, if any
        self.reads_ahead = {"used": 0, "dropped": 0}

    def prefetch(self, color: np.ndarray, last_l68: np.ndarray) -> None:
        """Start reading the next frame's face mesh (:meth:`mesh` on ``color`` from the region
        of ``last_l68``) on a worker thread, while this frame's refinement runs on the other
        core. The next call with this very image and these landmarks takes the result (the
        same as reading it then: the models are deterministic); any other call drops it."""
        from concurrent.futures import ThreadPoolExecutor

        self._collect()
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="face-mesh")
        l68 = np.array(last_l68, np.float64)
        self._ahead = (color, l68, self._pool.submit(self.mesh, color, l68))

    def _collect(self):
        """The read-ahead (colour, l68, future) once finished, or None; the face mesh networks
        are free again after it (a worker must never share them with the caller)."""
        ahead, self._ahead = self._ahead, None
        if ahead is not None:
            ahead[2].exception()  # waits; a read that fails raises where it is used
        return ahead

    def close(self) -> None:
        """Wait for any read-ahead and stop the worker thread."""
        self._collect()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _mesh_of(self, color: np.ndarray, last_l68: np.ndarray | None):
        """:meth:`mesh`, from the read-ahead where it was of this image and region (a read
        ahead of another is dropped, and so is any error it met: that read was never asked
        for)."""
        ahead = self._collect()
        if ahead is not None:
            if (
                last_l68 is not None
                and ahead[0] is color
                and np.array_equal(ahead[1], np.asarray(last_l68, np.float64))
            ):
                self.reads_ahead["used"] += 1
                return ahead[2].result()
            self.reads_ahead["dropped"] += 1
        return self.mesh(color, last_l68)

    def mesh(self, color: np.ndarray, last_l68: np.ndarray | None):
        """The best face mesh of a frame (:class:`recon.face_mesh.MeshResult`), or None."""
        from recon.face_mesh import MeshResult, Roi, roi_from_detection, roi_from_points

        s = self.tc.mesh_roi_scale
        if last_l68 is not None:
            rois = [roi_from_68(last_l68, s)]
        else:
            dets = self.detector.detect(color)[: self.tc.detect_max_candidates]
            rois = [roi_from_detection(d, s) for d in dets]
        best = None
        for roi in rois:
            r = self.net.run(color, roi)
            r = self.net.run(color, roi_from_points(r.points, s))
            if best is None or r.presence > best.presence:
                best = r
        if best is not None and best.presence < self.tc.restart_min_presence:
            # A low presence can be the region's fault: the network's points shrink with its
            # confidence, and the region drawn round them shrinks the next read (a fixed point
            # that loses the face). Try the region grown before calling the face absent.
            roi = best.roi
            for grow in self.tc.mesh_roi_retry_scales:
                r = self.net.run(color, Roi(roi.cx, roi.cy, roi.size * grow, roi.angle))
                r = self.net.run(color, roi_from_points(r.points, s))
                if r.presence > best.presence:
                    best = r
        if (
            best is not None
            and self.attention is not None
            and (
                self.tc.mesh_attention_max_roi_px <= 0
                or best.roi.size <= self.tc.mesh_attention_max_roi_px
            )
        ):
            # The same region read again by the attention model (its lips and eyes re-read at
            # a finer scale); the plain pass gives the presence, which that graph does not.
            pts = self.attention.run(color, best.roi)
            if pts is not None:
                best = MeshResult(best.points, best.presence, best.roi, pts)
        return best

    def points_68(self, m) -> np.ndarray:
        """(68, 2) float64: the 68 landmarks of a face mesh (:func:`mesh_to_68`) that the
        source fits and hands the refinement: where the attention model was run, its points
        for ``TrackerConfig.mesh_attention_parts`` and the two models' mixed
        (``TrackerConfig.mesh_attention_blend``, the attention model's share) for the others,
        or mixed everywhere where its 68 lie further than
        ``TrackerConfig.mesh_attention_max_nme_pct`` from the plain model's; else the plain
        model's."""
        l68 = mesh_to_68(m.points, self.tc.mesh_offsets)
        if m.attention is None:
            return l68
        a68 = mesh_to_68(m.attention, self.tc.mesh_offsets, attention=True)
        b = self.tc.mesh_attention_blend
        mixed = (1.0 - b) * l68 + b * a68
        if landmark_disagreement_pct(a68, l68) > self.tc.mesh_attention_max_nme_pct:
            return mixed
        parts = ATTENTION_PARTS[self.tc.mesh_attention_parts]
        mixed[parts] = a68[parts]
        return mixed

    def __call__(self, color, depth_m, rig, cam, last_p, last_l=None):
        from recon.fitting import FaceParams
        from recon.landmark_fit import fit_landmarks

        if last_l is None and last_p is not None:
            last_l = rig.landmarks_2d(last_p, cam)
        m = self._mesh_of(color, last_l)
        if m is None:
            return None
        l68 = self.points_68(m)
        if last_p is not None:  # a track: P* stays near the last pose (see mesh_fit_iters_tracking)
            if self.regressor is not None:
                p = self.regressor.predict(
                    rig, cv2.cvtColor(color, cv2.COLOR_RGB2GRAY), cam, last_p
                )
                l_reg = rig.landmarks_2d(p, cam)
                if landmark_disagreement_pct(l_reg, l68) <= self.tc.hybrid_max_nme_pct:
                    return Sourced(p, l68, m.presence, "regressor")
            # The expression starts (and is pulled back, alpha_e) from neutral each frame, but
            # for the smile's share that tc.mesh_carry_smile carries over.
            init = FaceParams(last_p.R, last_p.T, carried_expression(rig, last_p.e, self.tc))
            res, _ = fit_landmarks(rig, l68, cam, init=init, iters=self.tc.mesh_fit_iters_tracking)
            return Sourced(res.params, l68, m.presence)
        res, _ = fit_landmarks(rig, l68, cam, iters=self.fit_iters)
        p = res.params
        if depth_m is None:
            return Sourced(p, l68, m.presence)
        p = snap_to_depth(rig, p, l68, depth_m, cam)
        # With depth, P* keeps the fit's pose but a neutral expression, as with a track: the
        # 68-point fit's expression (all 53 weights free) is no evidence there, and the
        # refinement's prior pulls towards P*'s (on a restart at 0.5 m it had summed to 17.6).
        # A colour photograph keeps the fit's: its refinement has nothing else to go on (a
        # neutral P* took faces-68's NME from 4.83 to 5.99 % at 40 px).
        neutral = FaceParams(p.R, p.T, np.zeros_like(np.asarray(p.e)))
        return Sourced(carrying(rig, neutral, l68, cam), l68, m.presence)


def carried_expression(rig, e_last, tc) -> np.ndarray:
    """The expression a tracked frame's P* starts from: neutral, but for the last frame's smile
    weights times ``tc.mesh_carry_smile`` (``e_last``'s dtype and shape)."""
    e_last = np.asarray(e_last)
    e = np.zeros_like(e_last)
    if tc.mesh_carry_smile > 0:
        smile = fm.name_mask(tuple(rig.model.expression_names), fm.SMILE_WEIGHTS)
        e[smile] = tc.mesh_carry_smile * e_last[smile]
    return e


INNER_68 = np.r_[27:36, 36:48, 48:60]
"""Nose, eyes and outer lips: landmarks on the face surface itself (not its silhouette)."""


def snap_to_depth(rig, p, l68: np.ndarray, depth_m: np.ndarray, cam) -> object:
    """P* moved along the camera ray so that its inner landmarks lie at the measured depth.

    Landmarks pin a face's distance only through its size, and a face bigger or smaller than
    the model's mean (or a fit with the wrong identity) lands centimetres off, beyond the ICP
    pairs' reach. T is scaled (the landmarks' centroid keeps its ray) and D recomputed so that
    ``Pi_p(S) + D`` are still the source's landmarks. Kept as it is when fewer than 8 landmarks
    have depth or the ratio is implausible (outside 0.5-2).
    """
    from recon.fitting import FaceParams

    uv = np.rint(l68[INNER_68]).astype(np.int64)
    H, W = depth_m.shape
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    z_meas = np.zeros(len(uv))
    z_meas[ok] = depth_m[uv[ok, 1], uv[ok, 0]]
    rows = rig.landmark_rows(p.e, p.R, p.T, cam)[INNER_68]
    z_model = (rig.lm.blend_rows(p.e, rows) @ np.asarray(p.R).T + p.T)[:, 2]
    use = z_meas > 0
    if use.sum() < 8:
        return p
    ratio = float(np.median(z_meas[use]) / np.median(z_model[use]))
    if not 0.5 < ratio < 2.0:
        return p
    return carrying(rig, FaceParams(p.R, np.asarray(p.T) * ratio, p.e), l68, cam)


def carrying(rig, p, l68: np.ndarray, cam) -> object:
    """``p`` with the D that makes ``Pi_p(S(p)) + D`` the landmarks ``l68``."""
    from recon.fitting import FaceParams

    return FaceParams(p.R, p.T, p.e, l68 - rig.landmarks_2d(p, cam, with_d=False))


@dataclass(frozen=True)
class Sourced:
    """What a landmark source found in a frame.

    Attributes:
        params: P* = (R, T, e) with D; ``Pi_p(S(P*)) + D`` are the landmarks l that drive E2D.
        landmarks_68: (68, 2) the face mesh's 68 landmarks, frame pixels (the image evidence).
        presence: the image's evidence of a face there, 0-1 (the face mesh's presence).
        by: what l is: "mesh" (the face mesh's landmarks) or "regressor" (the shape
            regressor's, run from the last frame's pose and kept because it agrees with the mesh).
    """

    params: object
    landmarks_68: np.ndarray
    presence: float
    by: str = "mesh"


@dataclass(frozen=True)
class MeshCheck:
    """The face mesh's view of a fitted face's region.

    Attributes:
        presence: the face presence there, 0-1.
        landmarks_68: (68, 2) the mesh's own 68 landmarks there, frame pixels.
    """

    presence: float
    landmarks_68: np.ndarray


class MeshEvidence:
    """The tracker's image check for sources without their own (the regressor): the face
    mesh run once on the region of the fitted face's 68 landmarks (a few milliseconds), giving
    the face presence there and the mesh's own 68 landmarks to compare the fit with."""

    def __init__(self, tc):
        from recon.face_mesh import FaceMeshNet

        self.tc = tc
        self.net = FaceMeshNet()

    def __call__(self, color: np.ndarray, l68: np.ndarray) -> MeshCheck:
        r = self.net.run(color, roi_from_68(l68, self.tc.mesh_roi_scale))
        return MeshCheck(r.presence, mesh_to_68(r.points, self.tc.mesh_offsets))


def landmark_disagreement_pct(a: np.ndarray, b: np.ndarray, foreshortening: float = 1.0) -> float:
    """How far two sets of 68 landmarks lie apart: the mean distance over the inner 51
    (17-67) over ``b``'s outer-eye-corner distance (36-45), per cent (the NME of ``a`` if ``b``
    were the truth).

    On a head turned towards a profile the eye corners close up in the image and the same
    pixel distance counts for more. ``foreshortening`` is how much the turn shortens them on the
    fitted face (its frontal eye-corner distance over its seen one,
    :meth:`recon.fitting.SubjectRig.frontal_iod_px`); ``b``'s distance is lengthened by it, kept
    within 1-3x, so that a turned head is judged at the scale of its face. It is a ratio of two
    lengths of the same fit, so a fit of the wrong size gains nothing by it, and a frontal face
    (ratio 1) is judged exactly as without it."""
    iod = max(float(np.linalg.norm(b[45] - b[36])), 1e-6)
    if np.isfinite(foreshortening):
        iod *= float(np.clip(foreshortening, 1.0, 3.0))
    return 100.0 * float(np.linalg.norm(a[17:] - b[17:], axis=1).mean()) / iod


def landmark_tools(tc, regressor=None):
    """The tracker's landmark source and image evidence for a :class:`TrackerConfig`:
    (source or None for the regressor alone, evidence or None). ``tc.landmarks`` "hybrid"
    needs the ``regressor``."""
    if tc.landmarks == "hybrid" and regressor is None:
        raise ValueError("tracker.landmarks=hybrid needs the shape regressor; none was given")
    source = None
    if tc.landmarks in ("mediapipe", "hybrid"):
        source = MediapipeSource(tc, regressor=regressor if tc.landmarks == "hybrid" else None)
    evidence = MeshEvidence(tc) if source is None and tc.evidence == "mesh" else None
    return source, evidence
