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

import cv2
import numpy as np

MP_TO_68 = np.array([
    34, 227, 137, 213, 138, 150, 149, 171, 152, 396, 378, 379, 397, 435, 366, 447, 356,  # jaw
    71, 63, 105, 66, 107, 336, 296, 282, 283, 300,  # brows
    6, 197, 195, 4, 98, 97, 2, 326, 460,  # nose
    33, 161, 159, 26, 145, 163, 341, 384, 387, 249, 373, 252,  # eyes
    61, 40, 37, 0, 267, 269, 291, 321, 314, 17, 181, 91,  # outer lips
    76, 81, 13, 311, 308, 402, 14, 178,  # inner lips
])  # fmt: skip
"""mediapipe face-mesh index of each of the 68 landmarks (iBUG order)."""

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


class MediapipeSource:
    """Tracker landmark source: mediapipe landmarks, then the model fitted to them (eq. 7).

    The crop comes from the last frame's landmarks, else from :func:`recon.detect.detect_face`,
    else mediapipe's own full-frame detector. Returns P* = (R, T, e, D) with D = l - Pi_p(S).
    """

    def __init__(self, landmarker: MediapipeLandmarker | None = None, fit_iters: int = 5):
        self.landmarker = landmarker or MediapipeLandmarker()
        self.fit_iters = fit_iters

    def __call__(self, color, depth_m, rig, cam, last_p):
        from recon.detect import detect_face
        from recon.fitting import FaceParams
        from recon.landmark_fit import fit_landmarks

        box = None
        if last_p is not None:
            lm = rig.landmarks_2d(last_p, cam)
            box = (*lm.min(0), *lm.max(0))
        else:
            det = detect_face(cv2.cvtColor(color, cv2.COLOR_RGB2GRAY), depth_m, cam)
            if det is not None:
                box = det.box
        l68 = self.landmarker.landmarks_68(color, box)
        if l68 is None:
            return None
        init = None if last_p is None else FaceParams(last_p.R, last_p.T, last_p.e)
        res, _ = fit_landmarks(rig, l68, cam, init=init, iters=self.fit_iters)
        return res.params
