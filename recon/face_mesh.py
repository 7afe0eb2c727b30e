"""Real-face evidence: MediaPipe's full-range face detector and its face-mesh network, run
directly.

Both networks ship inside the mediapipe wheel. The detector runs through mediapipe's own
solution graph (``FaceDetection(model_selection=1)``, the full-range model made for faces up to
5 m); its 192 x 192 input sees a 640 x 480 frame at a third of its size, so small faces are also
looked for on overlapping windows of the frame (:class:`FaceDetector`).

The face mesh (``face_landmark.tflite``) runs through LiteRT on a square, rotated region of
interest, as mediapipe's own tracking graph does, not behind mediapipe's detector: from a
detection (its box grown by ``roi_scale`` and turned so the eyes lie level) or from the last
frame's mesh. The network returns the 468 points and a face-presence logit; its sigmoid is the
frame's image evidence (:attr:`MeshResult.presence`), which the tracker uses to tell a face from
a head seen from behind, a hand, or noise. The attention model
(``face_landmark_with_attention.tflite``, :class:`AttentionMesh`) reads the same region again,
its lips and eyes re-read by sub-networks on finer crops; it needs mediapipe's own operations,
so it runs through mediapipe's ``FaceLandmarkCpu`` graph fed the ROI.

Convention: pixel coordinates with pixel centres at integers (mediapipe's normalised
coordinates put them at (i + 0.5) / size); ROI angles in radians, positive clockwise in the
image (y down).
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

INSTALL_HINT = (
    "install mediapipe without its dependencies and LiteRT: pip install --no-deps "
    'mediapipe==0.10.14 ai-edge-litert absl-py attrs flatbuffers "protobuf>=4.25,<5" '
    "matplotlib (make test / make demo do this)"
)

MESH_INPUT_PX = 192
"""Side of the face mesh network's square input, pixels."""

RIGHT_EYE_OUTER, LEFT_EYE_OUTER = 33, 263
"""Mesh points whose line sets the ROI's rotation (mediapipe's own choice)."""


def _mediapipe_dir() -> str:
    try:
        import mediapipe as mp
    except ImportError as exc:  # pragma: no cover - exercised where mediapipe is absent
        raise RuntimeError(f"mediapipe is not installed; {INSTALL_HINT}") from exc
    return os.path.dirname(mp.__file__)


@dataclass(frozen=True)
class Detection:
    """A face found by the detector.

    Attributes:
        box: (x0, y0, x1, y1) frame pixels.
        score: the detector's confidence, 0-1.
        eyes: (2, 2) the subject's right and left eye centres, frame pixels.
    """

    box: tuple[float, float, float, float]
    score: float
    eyes: np.ndarray

    @property
    def width(self) -> float:
        return self.box[2] - self.box[0]


@dataclass(frozen=True)
class Roi:
    """A square region of interest: centre (pixels), side (pixels), rotation (radians)."""

    cx: float
    cy: float
    size: float
    angle: float

    def to_crop(self, out_px: int) -> np.ndarray:
        """(2, 3) affine map from frame pixels to the ``out_px`` square crop."""
        s = out_px / self.size
        c, n = np.cos(self.angle), np.sin(self.angle)
        # Rotate by -angle about the centre, scale, move the centre to the crop centre.
        A = s * np.array([[c, n], [-n, c]])
        t = np.array([(out_px - 1) / 2, (out_px - 1) / 2]) - A @ np.array([self.cx, self.cy])
        return np.hstack([A, t[:, None]])


def roi_from_points(pts: np.ndarray, scale: float) -> Roi:
    """The ROI around mesh points (468, 2+): rotated so the outer eye corners lie level,
    square, grown by ``scale`` (mediapipe's face-landmarks-to-ROI rule)."""
    d = pts[LEFT_EYE_OUTER, :2] - pts[RIGHT_EYE_OUTER, :2]
    angle = float(np.arctan2(d[1], d[0]))
    c, n = np.cos(angle), np.sin(angle)
    R = np.array([[c, n], [-n, c]])  # into the level frame
    q = pts[:, :2] @ R.T
    lo, hi = q.min(0), q.max(0)
    centre = R.T @ ((lo + hi) / 2)
    return Roi(float(centre[0]), float(centre[1]), float(scale * max(hi - lo)), angle)


def roi_from_detection(det: Detection, scale: float) -> Roi:
    """The ROI around a detection: its box grown by ``scale``, turned to level eyes."""
    d = det.eyes[1] - det.eyes[0]
    # The subject's right eye is on the image's left in a frontal face.
    angle = float(np.arctan2(d[1], d[0]))
    x0, y0, x1, y1 = det.box
    return Roi((x0 + x1) / 2, (y0 + y1) / 2, scale * max(x1 - x0, y1 - y0), angle)


@dataclass(frozen=True)
class MeshResult:
    """The face mesh on one ROI.

    Attributes:
        points: (468, 3) mesh points: x, y frame pixels; z relative depth in crop pixels scaled
            to frame pixels (mediapipe's, not metric).
        presence: the network's face-presence probability, 0-1.
        roi: the ROI it ran on.
        attention: (468, 3) the attention model's points on the same ROI, where it was run
            (``TrackerConfig.mesh_attention``), else None.
    """

    points: np.ndarray
    presence: float
    roi: Roi
    attention: np.ndarray | None = None


class FaceMeshNet:
    """mediapipe's ``face_landmark.tflite`` on a rotated square ROI, through LiteRT."""

    def __init__(self, num_threads: int = 1):
        try:
            from ai_edge_litert.interpreter import Interpreter
        except ImportError as exc:  # pragma: no cover - exercised where LiteRT is absent
            raise RuntimeError(f"LiteRT is not installed; {INSTALL_HINT}") from exc
        path = os.path.join(_mediapipe_dir(), "modules", "face_landmark", "face_landmark.tflite")
        self._it = Interpreter(model_path=path, num_threads=num_threads)
        self._it.allocate_tensors()
        self._in = self._it.get_input_details()[0]["index"]
        outs = {int(np.prod(o["shape"])): o["index"] for o in self._it.get_output_details()}
        self._pts, self._flag = outs[468 * 3], outs[1]

    def run(self, rgb: np.ndarray, roi: Roi) -> MeshResult:
        n = MESH_INPUT_PX
        A = roi.to_crop(n)
        crop = cv2.warpAffine(
            rgb, A, (n, n), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
        )
        x = (crop.astype(np.float32) / 255.0)[None]
        self._it.set_tensor(self._in, x)
        self._it.invoke()
        p = self._it.get_tensor(self._pts).reshape(468, 3).astype(np.float64)
        logit = float(self._it.get_tensor(self._flag).reshape(()))
        # The network's coordinates put pixel centres at i + 0.5.
        uv = p[:, :2] - 0.5
        Ainv = cv2.invertAffineTransform(A)
        xy = uv @ Ainv[:, :2].T + Ainv[:, 2]
        z = p[:, 2] * roi.size / n
        presence = float(1.0 / (1.0 + np.exp(-np.clip(logit, -50, 50))))
        return MeshResult(np.column_stack([xy, z]), presence, roi)


def roi_neighbourhood(rgb: np.ndarray, roi: Roi) -> tuple[np.ndarray, int, int] | None:
    """The part of ``rgb`` round ``roi`` that holds its turned square, zero where it leaves the
    frame (as :class:`FaceMeshNet`'s crop is), and its top-left corner in frame pixels; None
    where it holds under 8 x 8 pixels of the frame or is not finite."""
    if not np.isfinite([roi.cx, roi.cy, roi.size, roi.angle]).all():
        return None
    H, W = rgb.shape[:2]
    half = 0.75 * roi.size  # > the rotated square's half-diagonal (0.707)
    x0, y0 = int(np.floor(roi.cx - half)), int(np.floor(roi.cy - half))
    x1, y1 = int(roi.cx + half) + 2, int(roi.cy + half) + 2
    ix0, iy0, ix1, iy1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    if ix1 - ix0 < 8 or iy1 - iy0 < 8:
        return None
    if (ix0, iy0, ix1, iy1) == (x0, y0, x1, y1):
        return np.ascontiguousarray(rgb[y0:y1, x0:x1]), x0, y0
    sub = np.zeros((y1 - y0, x1 - x0) + rgb.shape[2:], rgb.dtype)
    sub[iy0 - y0 : iy1 - y0, ix0 - x0 : ix1 - x0] = rgb[iy0:iy1, ix0:ix1]
    return sub, x0, y0


_ATTENTION_GRAPH = """
input_stream: "image"
input_stream: "roi"
output_stream: "landmarks"
input_side_packet: "with_attention"
node {
  calculator: "FaceLandmarkCpu"
  input_stream: "IMAGE:image"
  input_stream: "ROI:roi"
  input_side_packet: "WITH_ATTENTION:with_attention"
  output_stream: "LANDMARKS:landmarks"
}
"""


class AttentionMesh:
    """mediapipe's face mesh with attention (``face_landmark_with_attention.tflite``: the same
    468 points, with the lips' and eyes' contours re-read by sub-networks on crops of their own,
    and the irises) on a rotated square ROI.

    The model uses mediapipe's own custom operations, which LiteRT lacks, so it runs through
    mediapipe's ``FaceLandmarkCpu`` graph (the subgraph its face mesh solution runs), fed the
    ROI directly as :class:`FaceMeshNet` is. That graph drops a face whose presence is under
    0.5 and reports no presence; :class:`FaceMeshNet`'s pass on the same ROI gives it. Each
    graph holds ~23 MB and threads, ~13 MB of which closing it does not give back (measured:
    31 graphs made, 130 -> 832 MB; made and closed, 130 -> 525 MB), and it keeps nothing from
    one frame to the next: use one per process, :func:`shared_attention_mesh`.
    """

    def __init__(self):
        root = os.path.dirname(_mediapipe_dir())  # a clear error where mediapipe is absent
        import mediapipe as mp
        from google.protobuf import text_format
        from mediapipe.framework import calculator_pb2
        from mediapipe.framework.formats import rect_pb2
        from mediapipe.python import packet_creator, packet_getter
        from mediapipe.python._framework_bindings import calculator_graph, resource_util

        resource_util.set_resource_dir(root)
        config = text_format.Parse(_ATTENTION_GRAPH, calculator_pb2.CalculatorGraphConfig())
        self._graph = calculator_graph.CalculatorGraph(graph_config=config)
        self._out: list = []
        self._graph.observe_output_stream(
            "landmarks", lambda _, p: self._out.append(packet_getter.get_proto(p))
        )
        self._graph.start_run({"with_attention": packet_creator.create_bool(True)})
        self._make_image = lambda rgb: packet_creator.create_image_frame(
            image_format=mp.ImageFormat.SRGB, data=rgb
        )
        self._make_proto = packet_creator.create_proto
        self._rect = rect_pb2.NormalizedRect
        self._t = 0
        self._lock = threading.Lock()

    def run(self, rgb: np.ndarray, roi: Roi) -> np.ndarray | None:
        """(468, 3) points as :attr:`MeshResult.points` on ``roi``, or None where the graph
        saw no face (presence under 0.5) or the ROI is not a finite region of the image."""
        # Only the ROI's neighbourhood goes to the graph (it converts the whole image it gets).
        cut = roi_neighbourhood(rgb, roi)
        if cut is None:
            return None
        sub, x0, y0 = cut
        h, w = sub.shape[:2]
        rect = self._rect(
            x_center=(roi.cx - x0 + 0.5) / w,
            y_center=(roi.cy - y0 + 0.5) / h,
            width=roi.size / w,
            height=roi.size / h,
            rotation=roi.angle,
        )
        with self._lock:
            self._t += 1
            self._out.clear()
            self._graph.add_packet_to_input_stream("image", self._make_image(sub).at(self._t))
            self._graph.add_packet_to_input_stream("roi", self._make_proto(rect).at(self._t))
            self._graph.wait_until_idle()
            if not self._out:
                return None
            lm = self._out[-1].landmark
        p = np.array([(q.x, q.y, q.z) for q in lm[:468]], np.float64)
        return np.column_stack([p[:, 0] * w - 0.5 + x0, p[:, 1] * h - 0.5 + y0, p[:, 2] * w])


@lru_cache(maxsize=1)
def shared_attention_mesh() -> AttentionMesh:
    """The process's one :class:`AttentionMesh`."""
    return AttentionMesh()


@lru_cache(maxsize=2)
def _detector(min_score: float):
    _mediapipe_dir()
    import mediapipe as mp

    return mp.solutions.face_detection.FaceDetection(
        model_selection=1, min_detection_confidence=min_score
    )


class FaceDetector:
    """mediapipe's full-range face detector on the frame and on overlapping windows.

    Args:
        min_score: detections below this confidence are dropped.
        window_px: side of the square windows the frame is also searched in, pixels (0: the
            whole frame only). A 640 x 480 frame reaches the network at 192 px, a 40 px face at
            12 px; a 240 px window brings it to 32 px.
        fine_window_px: where neither the frame nor those windows hold a face, the frame is
            searched again in windows of this side (0: not): a 160 px window brings a 30 px
            face to 36 px.
    """

    def __init__(self, min_score: float = 0.5, window_px: int = 240, fine_window_px: int = 0):
        self.min_score = min_score
        self.window_px = window_px
        self.fine_window_px = fine_window_px

    def _run(self, img: np.ndarray, x0: float, y0: float, s: float) -> list[Detection]:
        res = _detector(self.min_score).process(np.ascontiguousarray(img))
        out = []
        h, w = img.shape[:2]
        for d in res.detections or []:
            bb = d.location_data.relative_bounding_box
            kp = d.location_data.relative_keypoints
            box = (
                x0 + bb.xmin * w / s,
                y0 + bb.ymin * h / s,
                x0 + (bb.xmin + bb.width) * w / s,
                y0 + (bb.ymin + bb.height) * h / s,
            )
            eyes = np.array([[x0 + k.x * w / s, y0 + k.y * h / s] for k in kp[:2]])
            out.append(Detection(box, float(d.score[0]), eyes))
        return out

    def detect(self, rgb: np.ndarray) -> list[Detection]:
        """Faces in the frame, best first (score, then size), overlapping ones merged."""
        found = self._run(rgb, 0.0, 0.0, 1.0) + self._windows(rgb, self.window_px)
        if not found:
            found = self._windows(rgb, self.fine_window_px)
        return _merge(found)

    def _windows(self, rgb: np.ndarray, n: int) -> list[Detection]:
        """Detections in square windows of side ``n`` overlapping by half (none where ``n``
        is 0 or the frame is no larger)."""
        H, W = rgb.shape[:2]
        found: list[Detection] = []
        if n <= 0 or max(H, W) <= n:
            return found
        step = n // 2
        for y in range(0, max(H - n, 0) + step, step):
            for x in range(0, max(W - n, 0) + step, step):
                y0, x0 = min(y, max(H - n, 0)), min(x, max(W - n, 0))
                win = rgb[y0 : y0 + n, x0 : x0 + n]
                found += self._run(win, float(x0), float(y0), 1.0)
        return found


def _iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    ua = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / ua if ua > 0 else 0.0


def _merge(dets: list[Detection], iou: float = 0.3) -> list[Detection]:
    """Non-maximum suppression, highest score first."""
    keep: list[Detection] = []
    for d in sorted(dets, key=lambda d: -d.score):
        if all(_iou(d.box, k.box) < iou for k in keep):
            keep.append(d)
    return keep
