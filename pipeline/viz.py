"""The rerun observer: every stage of a run, logged to one ``.rrd`` recording.

The runner feeds it each frame's state after each stage; ``recon/`` knows nothing of rerun.
Entity paths follow the scene graph (the world is the colour camera's frame, OpenCV axes):

    world/camera                    pinhole (static, for the logged image size), RDF view
                                    coordinates
    world/camera/image/rgb          colour image (JPEG)                           image rate
    world/camera/image/depth        raw depth; .../prior (the face prior V); .../filtered
                                    (16-bit PNGs, millimetres)                    image rate
    world/camera/image/landmarks/{tracked,model}   68 points, iBUG connections (static
                                    context)                                      image rate
    world/head                      head pose (S = R V + T) with axes             every frame
    world/head/mesh                 the fitted blendshape in the model frame      3D rate
    world/cloud                     the cropped depth cloud with normals; world/icp: the
                                    pairs                                         3D rate
    reconstruction/{fused,mesh}     the fused TSDF mesh and the cleaned mesh, head frame (static,
                                    logged at the end)
    plots/energy/*, plots/expression/<name>, plots/identity_delta, plots/timing_ms/<stage>,
    events/track                    scalar series and lost / restart events       every frame

Rates and sizes come from :class:`recon.config.ExportConfig`: the images (and the landmarks drawn
on them) go in on frames ``i % rrd_image_every == 0`` at ``rrd_image_scale`` of the recording's
size, the per-frame 3D on frames ``i % rrd_3d_every == 0`` and on the first tracked frame after a
loss; everything else at every frame. The rule is the frame index alone, so a resumed run, which
re-logs the finished frames from their records, logs the same frames as one run from scratch.
Between two logged frames the viewer shows the last one (rerun's latest-at).

The file is written compacted: the stream's batcher keeps each entity's rows until they fill a
chunk of rerun's object-store profile (2 MiB or 65536 rows), so every scalar curve is one chunk
and an image stream one chunk per 2 MiB. With ``spawn`` the batcher flushes often, for the live
viewer, and ``close`` compacts the file with rerun's own optimiser (holding it in memory once).

Timelines: ``frame`` (sequence) and ``time`` (the recording's timestamps, seconds). Where the
track is lost the head, its mesh and the model landmarks are cleared (``rr.Clear``).
"""

from __future__ import annotations

import logging
import os
import time
from datetime import timedelta
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import rerun.chunk as rrc

from recon.camera import PinholeCamera
from recon.config import ExportConfig

log = logging.getLogger(__name__)

APPLICATION_ID = "facerecon"

# A file-only stream flushes an entity when its rows fill one chunk of the profile that
# `rerun rrd optimize` targets by default; the tick only bounds how long a thin curve waits.
_PROFILE = rrc.OptimizationProfile.OBJECT_STORE
_FILE_BATCHER = rr.ChunkBatcherConfig(
    flush_tick=timedelta(hours=1),
    flush_num_bytes=_PROFILE.max_bytes,
    flush_num_rows=_PROFILE.max_rows,
)

# zlib level of the depth PNGs: at 3 a noisy half-size depth map takes ~6 ms and 14 % less
# room than with OpenCV's default; 6 saves 14 % more for 2.5x the time, 9 5 % more for 25x.
_PNG_LEVEL = 3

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


def scaled_size(width: int, height: int, scale: float) -> tuple[int, int]:
    """The size of an image resized by ``scale`` (at least one pixel each way)."""
    return max(1, round(width * scale)), max(1, round(height * scale))


def pixel_map(size: tuple[int, int], scaled: tuple[int, int]) -> np.ndarray:
    """The 3x3 map from pixels of an image of ``size`` (w, h) to pixels of it resized to
    ``scaled``; ``pixel_map @ K`` is the resized image's intrinsics.

    Convention: OpenCV pixel centres at integer coordinates, as ``cv2.resize`` keeps them:
    u' = (u + 0.5) * sx - 0.5 with sx = w' / w (likewise v).
    """
    sx, sy = scaled[0] / size[0], scaled[1] / size[1]
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


def compact_rrd(path: Path, recording_id: str) -> None:
    """Rewrite the .rrd at ``path`` with rerun's compaction (the object-store profile, as
    ``rerun rrd optimize`` does) and this module's blueprint, in place."""
    store = rrc.RrdReader(str(path)).stream().collect(optimize=_PROFILE)
    tmp = path.with_name(path.name + ".tmp")
    out = rr.RecordingStream(
        APPLICATION_ID,
        recording_id=recording_id,
        send_properties=False,
        batcher_config=_FILE_BATCHER,
    )
    out.save(str(tmp), default_blueprint=blueprint())
    rr.send_chunks(store, recording=out)
    out.flush()
    out.disconnect()
    os.replace(tmp, path)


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
                rrb.Spatial3DView(
                    name="3D",
                    origin="world",
                    # The depth images have their own views; back-projected here they would
                    # be a wall of points in front of the head, and slow to draw.
                    contents=[
                        "+ world/**",
                        "- world/camera/image/depth",
                        "- world/camera/image/filtered",
                        "- world/camera/image/prior",
                    ],
                ),
                rrb.Tabs(
                    rrb.TimeSeriesView(name="energies", origin="plots/energy"),
                    rrb.TimeSeriesView(name="expressions", origin="plots/expression"),
                    rrb.TimeSeriesView(name="timing (ms)", origin="plots/timing_ms"),
                    rrb.TimeSeriesView(name="identity", origin="plots/identity_delta"),
                ),
            ),
            column_shares=[3, 2],
        ),
        # A finished run opens paused on the frame timeline, every curve whole: playing it back
        # at 1x is the user's choice (and, on a software renderer, costs a frame every seconds).
        rrb.TimePanel(state="collapsed", timeline="frame", play_state="paused"),
        collapse_panels=True,
    )


class RerunObserver:
    """Logs a run to ``path`` (an .rrd file) and/or a spawned viewer.

    Args:
        path: the .rrd to write (None: no file).
        spawn: also open a viewer (where one can start).
        recording_name: shown in the viewer.
        export: the rates and sizes of what goes in (``rrd_*``; defaults when None).
    """

    def __init__(
        self,
        path: Path | None,
        spawn: bool = False,
        recording_name: str = "facerecon",
        export: ExportConfig | None = None,
    ):
        self.cfg = export if export is not None else ExportConfig()
        self.path = Path(path) if path is not None else None
        # A live viewer wants the data as it comes (the default batcher, which flushes every
        # 200 ms, so close() compacts the file); a file alone gets compact chunks as written.
        self.live = spawn
        self.rec = rr.RecordingStream(
            APPLICATION_ID,
            recording_id=f"{recording_name}-{time.time_ns()}",
            batcher_config=None if spawn else _FILE_BATCHER,
        )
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
        self._size: tuple[int, int] | None = None  # the recording's (w, h)
        self._scaled: tuple[int, int] = (0, 0)  # the logged images' (w, h)
        self._S = np.eye(3)  # recording pixels -> logged pixels
        self._head_cleared = True  # no mesh yet: the next tracked frame logs one

    # -- what goes in where --------------------------------------------------------------------

    def logs_images(self, i: int) -> bool:
        """Whether frame ``i``'s images and 2D landmarks go in (``rrd_image_every``)."""
        return int(i) % self.cfg.rrd_image_every == 0

    def logs_3d(self, i: int) -> bool:
        """Whether frame ``i``'s mesh, cloud and ICP pairs go in (``rrd_3d_every``, and the
        first tracked frame after a loss, whose mesh was cleared)."""
        return int(i) % self.cfg.rrd_3d_every == 0 or self._head_cleared

    def _set_size(self, width: int, height: int) -> None:
        self._size = (int(width), int(height))
        self._scaled = scaled_size(width, height, self.cfg.rrd_image_scale)
        self._S = pixel_map(self._size, self._scaled)

    def _resize(self, img: np.ndarray, interpolation: int) -> np.ndarray:
        if self._size is None:
            self._set_size(img.shape[1], img.shape[0])
        if self._scaled == (img.shape[1], img.shape[0]):
            return img
        return cv2.resize(img, self._scaled, interpolation=interpolation)

    # -- static things, once -----------------------------------------------------------------

    def static(self, cam: PinholeCamera, expression_names: tuple[str, ...], triangles: np.ndarray):
        t0 = time.perf_counter()
        r = self.rec
        self._set_size(cam.width, cam.height)
        r.log("world", rr.ViewCoordinates.RDF, static=True)
        # The pinhole of the images as logged (resized): the same rays, fewer pixels.
        r.log(
            "world/camera",
            rr.Pinhole(image_from_camera=self._S @ np.asarray(cam.K), resolution=self._scaled),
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
        self._performance_columns("true", np.arange(len(e_true)), times_s, e_true, names)

    def expression_smoothed(self, frames: list[dict], names: tuple[str, ...]) -> None:
        """The finished track's smoothed weights of the performance channels (``track.json``'s
        ``e``; the per-frame ``plots/expression/<name>`` are each frame's own fit):
        ``plots/expression/<name>/smoothed``, one column per channel over the tracked frames."""
        tracked = [f for f in frames if f.get("status") == "tracked" and "e" in f]
        if tracked:
            self._performance_columns(
                "smoothed",
                np.array([f["index"] for f in tracked]),
                np.array([f.get("time_s", np.nan) for f in tracked], np.float64),
                np.array([f["e"] for f in tracked], np.float64),
                names,
            )

    def _performance_columns(
        self, kind: str, frames: np.ndarray, times_s: np.ndarray, E: np.ndarray, names
    ) -> None:
        """``plots/expression/<name>/<kind>`` for the performance channels among ``names``,
        one column each: ``E`` (n, N_e) at frame numbers ``frames`` (and ``times_s`` where
        all are finite)."""
        from recon.face_model import PERFORMANCE_WEIGHTS

        t0 = time.perf_counter()
        idx = [rr.TimeColumn("frame", sequence=np.asarray(frames))]
        if np.all(np.isfinite(times_s)):
            idx.append(rr.TimeColumn("time", duration=np.asarray(times_s, np.float64)))
        for k, name in enumerate(names):
            if name in PERFORMANCE_WEIGHTS:
                self.rec.send_columns(
                    f"plots/expression/{name}/{kind}",
                    indexes=idx,
                    columns=rr.Scalars.columns(scalars=np.asarray(E[:, k], np.float64)),
                )
        self.seconds += time.perf_counter() - t0

    def _time(self, i: int, t_s: float) -> None:
        self.rec.set_time("frame", sequence=int(i))
        if np.isfinite(t_s):
            self.rec.set_time("time", duration=float(t_s))

    # -- tracking ------------------------------------------------------------------------------

    def frame_inputs(self, i: int, t_s: float, color: np.ndarray, depth_m: np.ndarray) -> None:
        """The frame as recorded, on image frames: colour (JPEG) and raw depth (millimetres),
        both at ``rrd_image_scale``."""
        if not self.logs_images(i):
            return
        t0 = time.perf_counter()
        self._time(i, t_s)
        small = self._resize(np.asarray(color), cv2.INTER_AREA)
        bgr = cv2.cvtColor(small, cv2.COLOR_RGB2BGR)
        quality = [cv2.IMWRITE_JPEG_QUALITY, int(self.cfg.rrd_jpeg_quality)]
        ok, jpg = cv2.imencode(".jpg", bgr, quality)
        if ok:
            self.rec.log(
                "world/camera/image/rgb",
                rr.EncodedImage(contents=jpg.tobytes(), media_type="image/jpeg"),
            )
        self._depth("world/camera/image/depth", depth_m)
        self.seconds += time.perf_counter() - t0

    def _depth(self, entity: str, depth_m: np.ndarray) -> None:
        """A depth map as a 16-bit PNG in millimetres (a fifth of the raw size), resized by
        nearest neighbour so that no pixel mixes the face with what is behind it or a hole."""
        mm = np.clip(np.nan_to_num(depth_m) * 1000.0, 0, 65535).astype(np.uint16)
        small = self._resize(mm, cv2.INTER_NEAREST_EXACT)
        ok, png = cv2.imencode(".png", small, [cv2.IMWRITE_PNG_COMPRESSION, _PNG_LEVEL])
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
        (model points, cloud points), camera frame. Curves, pose and events go in at every
        frame; landmarks at the image rate, mesh, cloud and pairs at the 3D rate."""
        t0 = time.perf_counter()
        r = self.rec
        self._time(i, t_s)
        images, three_d = self.logs_images(i), self.logs_3d(i)
        status = rec["status"]
        for k, v in rec.get("timing_ms", {}).items():
            r.log(f"plots/timing_ms/{k}", rr.Scalars(float(v)))
        if rec.get("restarted"):
            r.log("events/track", rr.TextLog(f"frame {i}: track (re)started", level="INFO"))
        if status != "tracked":
            r.log("world/head", rr.Clear(recursive=True))
            r.log("world/camera/image/landmarks/model", rr.Clear(recursive=False))
            r.log("world/icp", rr.Clear(recursive=False))
            self._head_cleared = True
            r.log(
                "events/track",
                rr.TextLog(f"frame {i}: {status}: {rec.get('message', '')}", level="WARN"),
            )
            if images and rec.get("landmarks_2d") is not None:
                self._landmarks("tracked", rec["landmarks_2d"], [255, 80, 80])
            self.seconds += time.perf_counter() - t0
            return
        R, T = np.asarray(rec["R"]), np.asarray(rec["T"])
        r.log("world/head", rr.Transform3D(translation=T, mat3x3=R), rr.TransformAxes3D(0.08))
        if three_d and vertices_model is not None:
            r.log("world/head/mesh", rr.Mesh3D.from_fields(vertex_positions=vertices_model))
            self._head_cleared = False
        if images:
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
        if three_d and cloud is not None:
            pts, nrm = cloud
            r.log("world/cloud", rr.Points3D(pts, colors=[180, 180, 255], radii=0.0008))
            step = max(len(pts) // 400, 1)
            r.log(
                "world/cloud/normals",
                rr.Arrows3D(
                    origins=pts[::step], vectors=0.01 * nrm[::step], colors=[120, 120, 255]
                ),
            )
        if three_d and icp is not None and len(icp[0]):
            strips = np.stack([icp[0], icp[1]], axis=1)
            r.log("world/icp", rr.LineStrips3D(strips, colors=[255, 120, 0], radii=0.0004))
        self.seconds += time.perf_counter() - t0

    def _landmarks(self, name: str, pts, color) -> None:
        """68 points (recording pixels) as keypoints of the static annotation context (drawn
        with its outline), in the logged image's pixels."""
        uv = np.asarray(pts, np.float64) @ self._S[:2, :2].T + self._S[:2, 2]  # (68, 2)
        self.rec.log(
            f"world/camera/image/landmarks/{name}",
            rr.Points2D(uv, class_ids=0, keypoint_ids=np.arange(68), colors=color, radii=1.0),
        )

    # -- depth and fusion ----------------------------------------------------------------------

    def depth(self, i: int, t_s: float, prior_m: np.ndarray, filtered_m: np.ndarray) -> None:
        """A tracked frame's face prior and filtered depth, on image frames."""
        if not self.logs_images(i):
            return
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
        """Flush and finish the file (compacting it where the stream flushed for a viewer)."""
        t0 = time.perf_counter()
        self.rec.flush()
        self.rec.disconnect()
        if self.live and self.path is not None and self.path.is_file():
            compact_rrd(self.path, self.rec.get_recording_id())
        self.seconds += time.perf_counter() - t0
