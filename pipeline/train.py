"""``facerecon train``: render training faces, train the shape regressor, save it.

The trained model is an artefact of the project's own code and synthetic data. ``facerecon run``
and ``make demo`` train it on first use and cache it under the user cache folder, keyed by the
face model, the training settings and the file format, so it is trained once per setting.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import time
import zipfile
from pathlib import Path

import numpy as np

from pipeline.config import to_dict
from recon import atomic
from recon import face_model as fm
from recon.camera import PinholeCamera
from recon.config import Config
from recon.regressor import FORMAT_VERSION, ShapeRegressor, train_regressor
from recon.synth import RENDER_VERSION
from recon.training_data import render_training_set

log = logging.getLogger(__name__)


class RegressorFileError(ValueError):
    """A regressor file that cannot be read; the message names it and what to do."""


def regressor_key(model: fm.FaceModel, cfg: Config) -> str:
    """Cache key of the regressor a config would train for a model."""
    s = cfg.synth
    parts = {
        "format": FORMAT_VERSION,
        "renderer": RENDER_VERSION,
        "model": [
            model.name,
            model.n_vertices,
            model.n_id,
            list(model.expression_names),
            model.source if model.is_procedural else Path(model.source).name,
        ],
        "regressor": to_dict(cfg.regressor),
        "camera": to_dict(s.camera),
        "bounds": [s.max_yaw_deg, s.max_pitch_deg, s.max_roll_deg, s.n_identity],
    }
    return hashlib.sha1(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:16]


def default_regressor_path(model: fm.FaceModel, cfg: Config) -> Path:
    return fm.cache_root(cfg.model.cache_dir) / f"regressor_{regressor_key(model, cfg)}.npz"


def save_regressor(reg: ShapeRegressor, path: Path) -> None:
    """Write atomically (a temporary file renamed into place)."""
    with atomic.atomic_path(path) as tmp:
        np.savez(tmp, **reg.save_arrays())


def load_regressor(path: str | Path) -> ShapeRegressor:
    """Read a regressor file written by :func:`save_regressor`."""
    path = Path(path)
    if path.is_dir():
        raise RegressorFileError(
            f"regressor {path} is a folder; give the .npz file `facerecon train --out` wrote"
        )
    if not path.is_file():
        raise FileNotFoundError(
            f"regressor {path} does not exist; make one with `facerecon train --out {path}`"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            return ShapeRegressor.from_arrays({k: z[k] for k in z.files})
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        if isinstance(exc, KeyError):
            what = f"an .npz archive without the regressor's array {exc}"
        elif isinstance(exc, zipfile.BadZipFile | EOFError):
            what = "a damaged or cut-short .npz archive"
        elif isinstance(exc, ValueError) and "pickle" in str(exc):
            what = "not an .npz archive at all"
        else:
            what = f"unreadable: {exc}"
        raise RegressorFileError(
            f"{path} is not a readable regressor ({what}): it is damaged or "
            f"not a file written by `facerecon train`; make one with `facerecon train --out "
            f"{path}`, or leave --regressor out to use the cached default"
        ) from exc


def resolve_workers(workers: int) -> int:
    """Worker count for training: ``workers`` itself, or every core this process may use if it
    is 0 or less."""
    if workers > 0:
        return workers
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def train(
    cfg: Config, track_model: fm.FaceModel, progress: bool = True, workers: int = 0
) -> ShapeRegressor:
    """Render the training set from all identity modes and train for ``track_model``.

    ``workers`` (0: every core) renders subjects and fits forests in parallel; the regressor is
    the same bit for bit for any number, so it is not part of :func:`regressor_key`.
    """
    workers = resolve_workers(workers)
    true_model = fm.load_face_model(cfg.model, n_identity=cfg.synth.n_identity, progress=progress)
    if track_model.is_procedural:
        true_model = track_model
    t0 = time.perf_counter()
    rigs, samples = render_training_set(
        true_model, track_model, cfg.regressor, cfg.synth, progress=progress, workers=workers
    )
    t_render = time.perf_counter() - t0
    cam = PinholeCamera.from_fov(
        cfg.synth.camera.width, cfg.synth.camera.height, cfg.synth.camera.focal_px
    )
    t0 = time.perf_counter()
    reg = train_regressor(
        track_model, rigs, samples, cam, cfg.regressor, progress=progress, workers=workers
    )
    t_train = time.perf_counter() - t0
    meta = dict(
        reg.meta,
        render_s=t_render,
        train_s=t_train,
        n_images=len(samples),
        procedural=track_model.is_procedural,
        workers=workers,
    )
    log.info(
        "regressor trained on %d images in %.0f s (render %.0f s, fit %.0f s; %d workers)",
        len(samples),
        t_render + t_train,
        t_render,
        t_train,
        workers,
    )
    return dataclasses.replace(reg, meta=meta)


def ensure_regressor(
    cfg: Config, track_model: fm.FaceModel, path: str = "", progress: bool = True
) -> ShapeRegressor:
    """The regressor at ``path``, or the cached default one, trained now if missing."""
    if path:
        return load_regressor(path)
    p = default_regressor_path(track_model, cfg)
    if p.is_file():
        try:
            reg = load_regressor(p)
            log.info("regressor: %s", p)
            return reg
        except RegressorFileError as exc:
            log.warning("cached regressor %s is unreadable (%s); training again", p, exc)
            p.unlink(missing_ok=True)
    log.warning(
        "no trained regressor for these settings yet: training one now (a few minutes, "
        "once; cached as %s)",
        p,
    )
    reg = train(cfg, track_model, progress)
    save_regressor(reg, p)
    return reg
