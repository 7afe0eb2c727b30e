"""The stages after tracking: face-prior depth recovery, TSDF fusion, mesh clean-up, rig export.

``reconstruct(recording, out, cfg, model)`` reads ``OUT/track.json`` (the tracking stage's
output) and, for every tracked frame:

1. renders the tracked blendshape at the colour camera (V, the face prior);
2. recovers the depth with the face prior (eq. 14-16) and writes it as a uint16 millimetre PNG
   ``OUT/depth_filtered/NNNNNN.png`` (``depth_filter.enabled: false`` fuses the raw depth);
3. integrates the head pixels of the depth recovered again with the fusion's narrower prior
   correction (``fusion.prior_correction_sigma_px``; negative: the depth of step 2),
   expression-neutralised by default, into a TSDF volume in the head frame;

then extracts the mesh once, cleans it with pymeshlab and writes ``OUT/mesh/face.{ply,obj,glb}``
(and the uncleaned ``OUT/mesh/fused.ply``), the rig ``OUT/rig.glb``, ``OUT/animation.csv`` and
``OUT/animation_livelink.csv``.
``OUT/recon.json`` records what was made, with timings; it is written last, atomically, and a
run whose ``recon.json`` matches the track and settings skips this stage. The per-frame work is
cheap next to tracking (tens of ms), so an interrupted reconstruction is redone from its first
frame rather than resumed.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import json
import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline.config import to_dict
from pipeline.export import (
    bake_colors,
    write_animation_csv,
    write_livelink_csv,
    write_mesh_files,
    write_rig_glb,
)
from pipeline.io import depth_to_png, open_recording, read_ahead, write_png_atomic
from recon import atomic
from recon import face_model as fm
from recon.camera import PinholeCamera
from recon.config import Config
from recon.depth_filter import FacePrior, expand_roi, recover_depth, render_prior
from recon.fusion import FaceFusion, head_mask, neutralise_depth
from recon.mesh import clean_mesh

log = logging.getLogger(__name__)

RECON_STAGES = ("depth_filter", "fusion", "mesh", "export")


@dataclass(frozen=True)
class FrameDepth:
    """One frame after the depth stages.

    Attributes:
        prior: the tracked face rendered at the colour camera (V).
        filtered_m: (H, W) float32 recovered depth, metres (the raw depth when the filter is off);
            None when not asked for and the fusion does not draw on it.
        fuse_m: (H, W) float32 the depth that goes into the TSDF: head pixels only, neutralised
            when ``fusion.neutralise``; metres, 0 elsewhere. None when not asked for.
        timing_ms: prior, filter, fusion_filter, neutralise (0 for a pass not run).
        fusion_filtered_m: the recovered depth the fusion takes ``fuse_m`` from (the filter
            with ``fusion.prior_correction_sigma_px``); None: ``filtered_m`` itself.
    """

    prior: FacePrior
    filtered_m: np.ndarray | None
    fuse_m: np.ndarray | None
    timing_ms: dict
    fusion_filtered_m: np.ndarray | None = None

    @property
    def fusion_source_m(self) -> np.ndarray | None:
        """(H, W) the whole recovered depth the fusion draws on, before the head mask."""
        return self.filtered_m if self.fusion_filtered_m is None else self.fusion_filtered_m


def frame_depth(
    model: fm.FaceModel,
    bs: fm.Blendshapes,
    frame_rec: dict,
    color: np.ndarray,
    depth_m: np.ndarray,
    cam: PinholeCamera,
    cfg: Config,
    lambda_f: float | None = None,
    use_filter: bool | None = None,
    neutralise: bool | None = None,
    need_filtered: bool = True,
    need_fuse: bool = True,
) -> FrameDepth:
    """Prior, recovered depth and the depth to fuse for one tracked frame record.

    ``need_filtered`` / ``need_fuse`` False skip the passes only that output needs (the filter's
    own, when the fusion has its own prior correction; the fusion's and the neutralisation)."""
    R, T = np.asarray(frame_rec["R"]), np.asarray(frame_rec["T"])
    e = np.asarray(frame_rec["e"], np.float32)
    t0 = time.perf_counter()
    prior = render_prior(model, bs, R, T, e, cam)
    t1 = time.perf_counter()
    use_filter = cfg.depth_filter.enabled if use_filter is None else use_filter
    roi = prior.roi
    filtered = fusion_filtered = fuse = None
    sigma_fuse = cfg.fusion.prior_correction_sigma_px
    if use_filter and roi is not None:
        box = expand_roi(roi, cfg.depth_filter.margin_px, depth_m.shape)
        own = sigma_fuse < 0 or sigma_fuse == cfg.depth_filter.prior_correction_sigma_px
        if need_filtered or (need_fuse and own):
            filtered = recover_depth(depth_m, color, prior.depth_m, box, cfg.depth_filter, lambda_f)
        t2 = time.perf_counter()
        if need_fuse and not own:
            fcfg = dataclasses.replace(cfg.depth_filter, prior_correction_sigma_px=sigma_fuse)
            fusion_filtered = recover_depth(depth_m, color, prior.depth_m, box, fcfg, lambda_f)
    else:
        filtered = np.asarray(depth_m, np.float32)
        t2 = time.perf_counter()
    t3 = time.perf_counter()
    if need_fuse:
        source = filtered if fusion_filtered is None else fusion_filtered
        mask = head_mask(prior, source, cfg.fusion)
        if cfg.fusion.neutralise if neutralise is None else neutralise:
            max_mm = cfg.fusion.neutralise_max_mm
            max_m = max_mm / 1000 if max_mm > 0 else np.inf
            fuse = neutralise_depth(source, mask, prior, bs, R, e, cam, max_m)
        else:
            fuse = np.where(mask, source, 0.0).astype(np.float32)
    t4 = time.perf_counter()
    ms = {
        "prior": (t1 - t0) * 1e3,
        "filter": (t2 - t1) * 1e3,
        "fusion_filter": (t3 - t2) * 1e3,
        "neutralise": (t4 - t3) * 1e3,
    }
    return FrameDepth(prior, filtered, fuse, ms, fusion_filtered)


def _fingerprint(track: dict, cfg: Config) -> str:
    c = to_dict(cfg)
    blob = {"track": track["run"]["fingerprint"], **{k: c[k] for k in RECON_STAGES}}
    return hashlib.sha1(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:16]


def reconstruct(
    recording: str | Path,
    out: str | Path,
    cfg: Config,
    model: fm.FaceModel,
    progress: bool = True,
    observer=None,
) -> dict:
    """Run the stages after tracking (see the module docstring); returns ``recon.json``'s dict.

    ``observer`` (a :class:`pipeline.viz.RerunObserver`) gets each frame's prior and filtered
    depth and the meshes; with one, a finished reconstruction is redone so that it is logged.
    """
    recording, out = Path(recording), Path(out)
    track_path = out / "track.json"
    if not track_path.is_file():
        raise FileNotFoundError(f"{track_path} is missing: the tracking stage has not finished")
    track = json.loads(track_path.read_text())
    if list(track["expressions"]) != list(model.expression_names):
        raise ValueError(f"{track_path} was made with another face model; track again")
    fp = _fingerprint(track, cfg)
    summary_path = out / "recon.json"
    if summary_path.is_file() and observer is None:
        try:
            done = json.loads(summary_path.read_text())
            if done.get("fingerprint") == fp:
                log.info("%s is already complete for these settings", summary_path)
                return done
        except json.JSONDecodeError:
            pass
    rec = open_recording(recording, cfg.recording)
    frames = track["frames"]
    identity = np.asarray(track["identity"], np.float32)
    bs = model.blendshapes(identity)
    tracked = [f for f in frames if f["status"] == "tracked"]
    fusion = FaceFusion(rec.camera, cfg.fusion) if cfg.fusion.enabled and tracked else None
    times: dict[str, list[float]] = {
        k: [] for k in ("prior", "filter", "fusion_filter", "neutralise", "fuse")
    }
    depth_dir = out / "depth_filtered"
    write_png = cfg.export.depth_png and cfg.depth_filter.enabled
    if write_png:
        depth_dir.mkdir(parents=True, exist_ok=True)
    need_filtered = write_png or observer is not None
    frames_in = read_ahead(rec, [f["index"] for f in tracked])
    writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="depth-png")
    writes: collections.deque = collections.deque()  # PNGs encoded on the other core
    try:
        for f, fr in tqdm(
            zip(tracked, frames_in, strict=True),
            total=len(tracked),
            desc="depth + fusion",
            unit="frame",
            disable=not progress,
        ):
            if not np.any(fr.depth_m > 0):
                continue
            fd = frame_depth(
                model,
                bs,
                f,
                fr.color,
                fr.depth_m,
                fr.camera,
                cfg,
                need_filtered=need_filtered,
                need_fuse=fusion is not None,
            )
            for k, v in fd.timing_ms.items():
                times[k].append(v)
            if observer is not None:
                observer.depth(f["index"], f.get("time_s", np.nan), fd.prior.depth_m, fd.filtered_m)
            if fusion is not None:
                t0 = time.perf_counter()
                fusion.integrate(fd.fuse_m, fr.color, np.asarray(f["R"]), np.asarray(f["T"]))
                times["fuse"].append((time.perf_counter() - t0) * 1e3)
            if write_png:  # after the fusion, whose own threads want both cores
                png = depth_to_png(fd.filtered_m, 1000.0)
                path = depth_dir / f"{f['index']:06d}.png"
                writes.append(writer.submit(write_png_atomic, path, png))
                while len(writes) > 4:  # a few in flight; an error surfaces at its frame
                    writes.popleft().result()
        for w in writes:
            w.result()
    finally:
        for w in writes:
            w.cancel()
        writer.shutdown(wait=True)
    summary: dict = {
        "fingerprint": fp,
        "frames_used": len(times["prior"]),
        "timing_ms": {k: float(np.median(v)) if v else 0.0 for k, v in times.items()},
        "outputs": {},
    }
    clean = None  # the cleaned face mesh, when one was made (its colours go to the rig)
    if fusion is not None:
        t0 = time.perf_counter()
        raw = fusion.extract()
        mesh_dir = out / "mesh"
        mesh_dir.mkdir(parents=True, exist_ok=True)
        if len(raw.triangles):
            write_mesh_files(mesh_dir, raw, stem="fused", formats=("ply",))
            clean = clean_mesh(raw, cfg.mesh)
            if observer is not None:
                observer.meshes(raw, clean)
            paths = write_mesh_files(mesh_dir, clean, stem="face")
            summary["outputs"]["mesh"] = [str(p.relative_to(out)) for p in paths]
            summary["mesh"] = {
                "fused_vertices": len(raw.vertices),
                "fused_triangles": len(raw.triangles),
                "vertices": len(clean.vertices),
                "triangles": len(clean.triangles),
            }
        else:
            log.warning(
                "no face mesh: the fused volume holds no surface seen in %g frames or more "
                "(fusion.min_weight); %d tracked frames with depth were fused. Record more "
                "frames of the face, or check the track (track.json) for lost frames",
                cfg.fusion.min_weight,
                fusion.frames,
            )
        summary["timing_ms"]["extract_and_clean"] = (time.perf_counter() - t0) * 1e3
    if cfg.export.rig:
        times_s = _frame_times(frames, cfg.export.fps)
        write_rig_glb(
            out / "rig.glb",
            bs.B0,
            model.render_triangles,
            bs.dB,
            model.expression_names,
            frames,
            times_s,
            camera=rec.camera,
            blendshapes=cfg.export.blendshapes,
            colors=bake_colors(bs.B0, clean) if clean is not None else None,
        )
        write_animation_csv(out / "animation.csv", frames, times_s, model.expression_names)
        write_livelink_csv(
            out / "animation_livelink.csv", frames, times_s, model.expression_names, cfg.export.fps
        )
        summary["outputs"]["rig"] = ["rig.glb", "animation.csv", "animation_livelink.csv"]
    atomic.write_json(summary_path, summary, indent=1)
    return summary


def _frame_times(frames: list[dict], fps: float) -> np.ndarray:
    """Recording timestamps from 0 when they increase, else frame index / fps."""
    t = np.asarray([f.get("time_s", np.nan) for f in frames], np.float64)
    if len(t) and np.all(np.isfinite(t)) and np.all(np.diff(t) > 0):
        return t - t[0]
    return np.arange(len(frames)) / fps
