"""``facerecon synth``: write a synthetic recording with its ground truth, resumably.

Frames are written one by one (each file atomically, its ground-truth line last), so a run that
is stopped and started again with the same settings renders only the frames still missing.
:func:`prepare_truth_folder` and :func:`write_truth_frames` write any rendered recording with
ground truth this way (also the scan renders of ``bench real``, pipeline.bench_scans).
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline.config import save_config, to_dict
from pipeline.io import (
    GT_DEPTH_SCALE,
    RecordingError,
    RecordingWriter,
    depth_to_png,
    read_gt_lines,
    write_png_atomic,
)
from recon import atomic
from recon import face_model as fm
from recon.camera import PinholeCamera
from recon.config import Config
from recon.synth import (
    RENDER_VERSION,
    SynthFrame,
    check_synth_config,
    make_scene,
    make_trajectory,
    render_frame,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SynthReport:
    """What a synth run did.

    Attributes:
        path: the recording folder.
        rendered: frames rendered in this run (the rest already existed).
        seconds: wall time of the rendering loop, seconds.
    """

    path: Path
    rendered: int
    seconds: float

    @property
    def fps(self) -> float:
        return self.rendered / self.seconds if self.seconds > 0 else float("nan")


def _meta(model: fm.FaceModel, cfg: Config, scene_identity) -> dict:
    return {
        "generator": "facerecon synth",
        "renderer": RENDER_VERSION,
        "frames": cfg.synth.frames,
        "seed": cfg.synth.seed,
        "distance_m": cfg.synth.distance_m,
        "model": {
            "name": model.name,
            "source": model.source,
            "n_identity": model.n_id,
            "procedural": model.is_procedural,
        },
        "expression_names": list(model.expression_names),
        "identity": [float(x) for x in scene_identity],
        "gt_depth_units_per_m": GT_DEPTH_SCALE,
        "synth": to_dict(cfg.synth),
    }


def write_synthetic_recording(
    out: str | Path,
    model: fm.FaceModel,
    cfg: Config,
    overwrite: bool = False,
    progress: bool = True,
) -> SynthReport:
    """Render ``cfg.synth`` with ``model`` into the folder ``out`` (project format + ``gt/``).

    Raises:
        RecordingError: ``out`` holds a different recording and ``overwrite`` is False.
    """
    out = Path(out)
    check_synth_config(cfg.synth)
    scene = make_scene(model, cfg.synth)
    traj = make_trajectory(model, cfg.synth)
    prepare_truth_folder(out, _meta(model, cfg, scene.subject.w_id), overwrite)
    save_config(cfg, out / "config.yaml")
    if model.is_procedural:
        (out / "PROCEDURAL_MODEL.txt").write_text(
            "This recording was rendered with the small procedural stand-in face model, not "
            f"ICT-FaceKit. {fm.ICT_HELP}\n"
        )
    B = model.blendshapes(scene.subject.w_id)
    return write_truth_frames(
        out,
        scene.camera,
        traj.timestamps_s,
        lambda todo: (render_frame(model, scene, traj, i, cfg.synth, B) for i in todo),
        cfg.recording.depth_scale,
        progress,
    )


def prepare_truth_folder(out: Path, meta: dict, overwrite: bool) -> None:
    """Make ``out`` ready for a recording with ground truth described by ``meta``: keep it when
    its ``gt/meta.json`` holds the same (so the frames already there are reused), else replace
    it (``overwrite``) or refuse; then write ``gt/meta.json``.

    Raises:
        RecordingError: ``out`` holds other data and ``overwrite`` is False.
    """
    gt = out / "gt"
    if out.exists() and any(out.iterdir()):
        old = None
        if (gt / "meta.json").is_file():
            try:
                old = json.loads((gt / "meta.json").read_text())
            except json.JSONDecodeError:
                old = None
        same = old is not None and {k: old.get(k) for k in meta} == meta
        if not same:
            if not overwrite:
                raise RecordingError(
                    f"{out} already holds other data (not this synthetic recording with these "
                    "settings); pass --overwrite to replace it, or choose another --out"
                )
            shutil.rmtree(out)
    (gt / "depth").mkdir(parents=True, exist_ok=True)
    (gt / "mask").mkdir(parents=True, exist_ok=True)
    atomic.write_json(gt / "meta.json", meta, indent=1)


def write_truth_frames(
    out: Path,
    camera: PinholeCamera,
    timestamps_s: np.ndarray,
    render: Callable[[list[int]], Iterable[SynthFrame]],
    depth_scale: float,
    progress: bool,
) -> SynthReport:
    """Write the frames of a recording with ground truth that are not in ``out`` yet (the
    project's folder format, ``gt/frames.jsonl``, ``gt/depth``, ``gt/mask``).

    Args:
        out: a folder made ready by :func:`prepare_truth_folder`.
        camera: the colour (and registered depth) camera.
        timestamps_s: (N,) frame times, seconds; N is the number of frames.
        render: renders the given frame indices, in that order.
        depth_scale: depth PNG units per metre.
        progress: progress bar.
    """
    gt = out / "gt"
    n_frames = len(timestamps_s)
    writer = RecordingWriter(out, camera, depth_scale=depth_scale)
    lines = gt / "frames.jsonl"
    done = {
        i: r
        for i, r in read_gt_lines(lines).items()
        if i < n_frames and writer.frame_exists(i) and (gt / "depth" / f"{i:06d}.png").is_file()
    }
    atomic.write_text(
        lines, "".join(json.dumps(done[i]) + "\n" for i in sorted(done))
    )  # drop torn or stale lines before appending
    todo = [i for i in range(n_frames) if i not in done]
    if done:
        log.info("%s: %d frames already there, rendering the other %d", out, len(done), len(todo))

    t0 = time.perf_counter()
    with lines.open("a") as f:
        for fr in tqdm(
            render(todo), total=len(todo), desc="synth", unit="frame", disable=not progress
        ):
            writer.write(fr.index, fr.color, fr.depth_m)
            write_png_atomic(
                gt / "depth" / f"{fr.index:06d}.png", depth_to_png(fr.depth_true_m, GT_DEPTH_SCALE)
            )
            write_png_atomic(gt / "mask" / f"{fr.index:06d}.png", fr.mask)
            rec = {
                "index": fr.index,
                "t": fr.timestamp_s,
                "R": fr.R.tolist(),
                "T": fr.T.tolist(),
                "e": [round(float(x), 6) for x in fr.e],
                "landmarks_2d": fr.landmarks_2d.round(4).tolist(),
                "visible": fr.landmark_visible.tolist(),
                "vertex": fr.landmark_vertex.tolist(),
            }
            f.write(json.dumps(rec) + "\n")
            f.flush()
    seconds = time.perf_counter() - t0
    writer.write_timestamps(timestamps_s)
    return SynthReport(out, len(todo), seconds)
