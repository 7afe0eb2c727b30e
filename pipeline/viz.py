"""The rerun observer: every stage of a run, logged to one ``.rrd`` recording.

The runner feeds it each frame's state after each stage; ``recon/`` knows nothing of rerun.
Entity paths follow the scene graph (the world is the colour camera's frame, OpenCV axes):

    world/camera                    pinhole (static), RDF view coordinates
    world/camera/image/rgb          colour image (JPEG-encoded)
    world/camera/image/depth        raw depth; .../prior (the face prior V); .../filtered
    world/camera/image/landmarks/{tracked,model}   68 points, iBUG connections (static context)
    world/head                      head pose (S = R V + T) with axes; world/head/mesh: the
                                    fitted blendshape in the model frame
    world/cloud                     the cropped depth cloud with normals; world/icp: the pairs
    reconstruction/{fused,mesh}     the fused TSDF mesh and the cleaned mesh, head frame (static,
                                    logged at the end)
    plots/energy/*, plots/expression/<name>, plots/identity_delta, plots/timing_ms/<stage>,
    events/track                    scalar series and lost / restart events

Timelines: ``frame`` (sequence) and ``time`` (the recording's timestamps, seconds). Where the
track is lost the head, its mesh and the model landmarks are cleared (``rr.Clear``).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from recon.camera import PinholeCamera

log = logging.getLogger(__name__)

# The 68-point iBUG scheme's outline: jaw, brows, nose bridge and base, eyes (closed), lips.
_RUNS = [
    (0, 16, False),
    (17, 21, False),
    (22, 26, False),
    (27, 30, False),
    (31, 35, False),
    (36, 41, True),
    (42, 47, True),
    (48, 59, True),
    (60, 67, True),
]
LANDMARK_CONNECTIONS = [(i, i + 1) for a, b, _ in _RUNS for i in range(a, b)] + [
    (b, a) for a, b, closed in _RUNS if closed
]


def blueprint() -> rrb.Blueprint:
    """Colour + landmarks, raw vs filtered depth, the 3D scene, and the plots."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(
                    name="colour + landmarks",
                    origin="world/camera/image",
                    contents=["world/camera/image/rgb", "world/camera/image/landmarks/**"],
                ),
                rrb.Horizontal(
                    rrb.Spatial2DView(
                        name="raw depth",
                        origin="world/camera/image",
                        contents=["world/camera/image/depth"],
                    ),
                    rrb.Spatial2DView(
                        name="filtered depth",
                        origin="world/camera/image",
                        contents=["world/camera/image/filtered"],
                    ),
                    rrb.Spatial2DView(
                        name="face prior",
                        origin="world/camera/image",
                        contents=["world/camera/image/prior"],
                    ),
                ),
            ),
            rrb.Vertical(
                rrb.Spatial3DView(name="3D", origin="world"),
                rrb.Tabs(
                    rrb.TimeSeriesView(name="energies", origin="plots/energy"),
                    rrb.TimeSeriesView(name="expressions", origin="plots/expression"),
                    rrb.TimeSeriesView(name="timing (ms)", origin="plots/timing_ms"),
                    rrb.TimeSeriesView(name="identity", origin="plots/identity_delta"),
                ),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class RerunObserver:
    """Logs a run to ``path`` (an .rrd file) and/or a spawned viewer.

    Args:
        path: the .rrd to write (None: no file).
        spawn: also open a viewer (where one can start).
        recording_name: shown in the viewer.
    """

    def __init__(self, path: Path | None, spawn: bool = False, recording_name: str = "facerecon"):
        self.rec = rr.RecordingStream(
            "facerecon", recording_id=f"{recording_name}-{time.time_ns()}"
        )
        self.path = Path(path) if path is not None else None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(str(self.path), default_blueprint=blueprint())
        if spawn:
            try:
                self.rec.spawn(connect=True, default_blueprint=blueprint())
            except Exception as exc:  # no display / viewer binary: the file still gets written
                log.warning("could not start the rerun viewer (%s); logging to the file only", exc)
        self.seconds = 0.0
        self._static_done = False
        self._expr_names: tuple[str, ...] = ()

    # -- static things, once -----------------------------------------------------------------

    def static(self, cam: PinholeCamera, expression_names: tuple[str, ...], triangles: np.ndarray):
        t0 = time.perf_counter()
        r = self.rec
        r.log("world", rr.ViewCoordinates.RDF, static=True)
        r.log(
            "world/camera",
            rr.Pinhole(image_from_camera=cam.K, resolution=[cam.width, cam.height]),
            static=True,
        )
        info = rr.ClassDescription(
            info=rr.AnnotationInfo(id=0, label="face"),
            keypoint_connections=LANDMARK_CONNECTIONS,
        )
        r.log("world/camera/image/landmarks", rr.AnnotationContext([info]), static=True)
        # The fitted mesh's topology once; each frame then logs only its vertex positions.
        r.log(
            "world/head/mesh",
            rr.Mesh3D.from_fields(
                triangle_indices=np.asarray(triangles, np.uint32),
                albedo_factor=[200, 170, 150, 255],
            ),
            static=True,
        )
        self._expr_names = tuple(expression_names)
        self._static_done = True
        self.seconds += time.perf_counter() - t0

    def expression_truth(
        self, times_s: np.ndarray, e_true: np.ndarray, names: tuple[str, ...]
    ) -> None:
        """A synthetic recording's true weights of the performance channels, beside the
        tracked ones: ``plots/expression/<name>/true`` (one column per channel)."""
        from recon.face_model import PERFORMANCE_WEIGHTS

        t0 = time.perf_counter()
        frames = np.arange(len(e_true))
        idx = [rr.TimeColumn("frame", sequence=frames)]
        if np.all(np.isfinite(times_s)):
            idx.append(rr.TimeColumn("time", duration=np.asarray(times_s, np.float64)))
        for k, name in enumerate(names):
            if name in PERFORMANCE_WEIGHTS:
                self.rec.send_columns(
                    f"plots/expression/{name}/true",
                    indexes=idx,
                    columns=rr.Scalars.columns(scalars=np.asarray(e_true[:, k], np.float64)),
                )
        self.seconds += time.perf_counter() - t0

    def _time(self, i: int, t_s: float) -> None:
        self.rec.set_time("frame", sequence=int(i))
        if np.isfinite(t_s):
            self.rec.set_time("time", duration=float(t_s))

    # -- tracking ------------------------------------------------------------------------------

    def frame_inputs(self, i: int, t_s: float, color: np.ndarray, depth_m: np.ndarray) -> None:
        """The frame as recorded: colour (JPEG, quality 90) and raw depth (millimetres)."""
        t0 = time.perf_counter()
        self._time(i, t_s)
        bgr = cv2.cvtColor(color, cv2.COLOR_RGB2BGR)
        ok, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])
        if ok:
            self.rec.log(
                "world/camera/image/rgb",
                rr.EncodedImage(contents=jpg.tobytes(), media_type="image/jpeg"),
            )
        self._depth("world/camera/image/depth", depth_m)
        self.seconds += time.perf_counter() - t0

    def _depth(self, entity: str, depth_m: np.ndarray) -> None:
        """A depth map as a 16-bit PNG in millimetres (a fifth of the raw size)."""
        mm = np.clip(np.nan_to_num(depth_m) * 1000.0, 0, 65535).astype(np.uint16)
        ok, png = cv2.imencode(".png", mm)
        if ok:
            self.rec.log(
                entity, rr.EncodedDepthImage(png.tobytes(), media_type="image/png", meter=1000.0)
            )

    def tracked(
        self,
        i: int,
        t_s: float,
        rec: dict,
        vertices_model: np.ndarray | None = None,
        cloud: tuple[np.ndarray, np.ndarray] | None = None,
        icp: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """One frame's tracking result (a track.json frame record) with, when at hand, the
        fitted mesh (model frame), the cropped cloud (points, normals) and the ICP pairs
        (model points, cloud points), camera frame."""
        t0 = time.perf_counter()
        r = self.rec
        self._time(i, t_s)
        status = rec["status"]
        for k, v in rec.get("timing_ms", {}).items():
            r.log(f"plots/timing_ms/{k}", rr.Scalars(float(v)))
        if rec.get("restarted"):
            r.log("events/track", rr.TextLog(f"frame {i}: track (re)started", level="INFO"))
        if status != "tracked":
            r.log("world/head", rr.Clear(recursive=True))
            r.log("world/camera/image/landmarks/model", rr.Clear(recursive=False))
            r.log("world/icp", rr.Clear(recursive=False))
            r.log(
                "events/track",
                rr.TextLog(f"frame {i}: {status}: {rec.get('message', '')}", level="WARN"),
            )
            if rec.get("landmarks_2d") is not None:
                self._landmarks("tracked", rec["landmarks_2d"], [255, 80, 80])
            self.seconds += time.perf_counter() - t0
            return
        R, T = np.asarray(rec["R"]), np.asarray(rec["T"])
        r.log("world/head", rr.Transform3D(translation=T, mat3x3=R), rr.TransformAxes3D(0.08))
        if vertices_model is not None:
            r.log("world/head/mesh", rr.Mesh3D.from_fields(vertex_positions=vertices_model))
        self._landmarks("model", rec["landmarks_2d"], [80, 220, 80])
        if rec.get("tracked_2d") is not None:
            self._landmarks("tracked", rec["tracked_2d"], [255, 200, 0])
        en = rec.get("energies") or {}
        for when in ("before", "after"):
            for k, v in (en.get(when) or {}).items():
                if v is not None:  # null in a record: not measured (no depth)
                    r.log(f"plots/energy/{k}_{when}", rr.Scalars(float(v)))
        for name, v in zip(self._expr_names, rec["e"], strict=False):
            r.log(f"plots/expression/{name}", rr.Scalars(float(v)))
        r.log("plots/identity_delta", rr.Scalars(float(rec.get("identity_delta", 0.0))))
        if cloud is not None:
            pts, nrm = cloud
            r.log("world/cloud", rr.Points3D(pts, colors=[180, 180, 255], radii=0.0008))
            step = max(len(pts) // 400, 1)
            r.log(
                "world/cloud/normals",
                rr.Arrows3D(
                    origins=pts[::step], vectors=0.01 * nrm[::step], colors=[120, 120, 255]
                ),
            )
        if icp is not None and len(icp[0]):
            strips = np.stack([icp[0], icp[1]], axis=1)
            r.log("world/icp", rr.LineStrips3D(strips, colors=[255, 120, 0], radii=0.0004))
        self.seconds += time.perf_counter() - t0

    def _landmarks(self, name: str, pts, color) -> None:
        """68 points as keypoints of the static annotation context (drawn with its outline)."""
        self.rec.log(
            f"world/camera/image/landmarks/{name}",
            rr.Points2D(
                np.asarray(pts), class_ids=0, keypoint_ids=np.arange(68), colors=color, radii=1.0
            ),
        )

    # -- depth and fusion ----------------------------------------------------------------------

    def depth(self, i: int, t_s: float, prior_m: np.ndarray, filtered_m: np.ndarray) -> None:
        t0 = time.perf_counter()
        self._time(i, t_s)
        for name, d in (("prior", prior_m), ("filtered", filtered_m)):
            self._depth(f"world/camera/image/{name}", d)
        self.seconds += time.perf_counter() - t0

    def meshes(self, fused, cleaned) -> None:
        """The fused TSDF mesh and the cleaned mesh (head frame), logged once, static."""
        t0 = time.perf_counter()
        for name, m in (("fused", fused), ("mesh", cleaned)):
            if m is None or len(m.triangles) == 0:
                continue
            colors = None if m.colors is None else (np.clip(m.colors, 0, 1) * 255).astype(np.uint8)
            self.rec.log(
                f"reconstruction/{name}",
                rr.Mesh3D(
                    vertex_positions=m.vertices, triangle_indices=m.triangles, vertex_colors=colors
                ),
                static=True,
            )
        self.seconds += time.perf_counter() - t0

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
