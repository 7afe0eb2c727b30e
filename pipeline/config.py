"""Configuration loading: defaults < YAML preset < command line.

The dataclasses and their defaults are in :mod:`recon.config`. A preset is a YAML mapping that
mirrors them (``synth: {distance_m: 2.0, noise: {enabled: false}}``); an unknown key or a value of
the wrong type is an error naming the key. Command-line overrides are ``key.path=value`` strings
with YAML values (``synth.frames=10``). The resolved config is written as plain YAML.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any

import yaml

from recon import atomic
from recon.config import Config

PRESET_DIR = Path(__file__).resolve().parent.parent / "configs"


class ConfigError(ValueError):
    """A preset or override that does not fit the config dataclasses."""


# --------------------------------------------------------------------------------------------
# What each setting may hold. Every number must be finite and, unless listed here, >= 0.

POSITIVE = frozenset(
    [
        "synth.frames",
        "synth.fps",
        "synth.distance_m",
        "synth.motion_period_s",
        "synth.camera.width",
        "synth.camera.height",
        "synth.camera.focal_px",
        "synth.noise.baseline_m",
        "synth.noise.disparity_step_px",
        "synth.noise.max_depth_m",
        "recording.tum_max_dt_s",
        "recording.tum_depth_scale",
        "recording.depth_scale",
        "refine.noise_ref_m",
        "refine.e2d_ref_m",
        "refine.projective_noise_ref_m",
        "refine.n_icp",
        "refine.outer_iters",
        "refine.pose_iters",
        "refine.max_pair_dist_m",
        "refine.max_cloud_points",
        "refine.normal_max_nn",
        "refine.normal_max_points",
        "refine.max_normal_angle_deg",
        "identity.n_points",
        "identity.noise_ref_m",
        "identity.max_frames",
        "regressor.stages",
        "regressor.radii_m",
        "regressor.n_features",
        "regressor.n_trees",
        "regressor.tree_depth",
        "regressor.max_features",
        "regressor.n_subjects",
        "regressor.images_per_subject",
        "regressor.min_distance_m",
        "regressor.max_distance_m",
        "regressor.large_factor",
        "tracker.evidence_depth_tol_m",
        "tracker.evidence_points",
        "tracker.blink_window",
        "tracker.mesh_roi_scale",
        "tracker.detect_window_px",
        "tracker.detect_max_candidates",
        "tracker.restart_passes",
        "tracker.lost_rmse_px",
        "tracker.min_face_px",
        "tracker.brow_span",
        "tracker.brow_window",
        "tracker.smile_window",
        "depth_filter.sigma_space_px",
        "depth_filter.sigma_color",
        "depth_filter.sigma_depth_m",
        "fusion.voxel_size_m",
        "fusion.trunc_voxels",
        "fusion.depth_max_m",
        "fusion.block_resolution",
        "fusion.block_count",
        "fusion.max_gap_m",
        "fusion.color_frames",
        "export.fps",
        "export.viewer_max_images",
        "export.viewer_image_px",
        "export.rrd_image_every",
        "export.rrd_image_scale",
        "export.rrd_jpeg_quality",
        "export.rrd_3d_every",
    ]
)
"""Settings that must be > 0."""
UNIT_INTERVAL = frozenset(
    [
        "synth.ambient",
        "synth.noise.edge_dropout",
        "synth.noise.hole_fraction",
        "regressor.max_features",
        "regressor.large_fraction",
        "tracker.min_presence",
        "tracker.restart_min_presence",
        "tracker.min_depth_agreement",
        "tracker.blink_floor",
        "tracker.blink_ceiling",
        "tracker.blink_reread_floor",
        "tracker.mesh_carry_smile",
        "tracker.brow_floor",
        "tracker.brow_fit_gate",
        "tracker.brow_rest_quantile",
        "tracker.smile_rest_quantile",
        "tracker.frown_rest_quantile",
        "export.rrd_image_scale",
        "tracker.mesh_attention_blend",
    ]
)
"""Fractions: 0..1."""
DEGREES = frozenset(
    [
        "synth.max_yaw_deg",
        "synth.max_pitch_deg",
        "synth.max_roll_deg",
        "synth.noise.grazing_deg",
        "refine.max_normal_angle_deg",
        "identity.max_turn_deg",
        "tracker.restart_search_deg",
    ]
)
"""Angles: 0..180 degrees."""
NEGATIVE = frozenset({"mesh.taubin_mu"})
"""Settings that must be < 0 (Taubin's shrink-undoing step)."""
SIGNED = frozenset({"synth.seed", "regressor.seed"})
"""Any integer."""
CHOICES: dict[str, tuple[str, ...]] = {
    "tracker.landmarks": ("mediapipe", "regressor", "hybrid"),
    "tracker.evidence": ("mesh", "none"),
    "tracker.mesh_attention_parts": ("all", "lips_eyes", "lips", "none"),
    "identity.pairs": ("projective", "nearest"),
    "fusion.region": ("face", "head"),
    "synth.expression_motion": ("random", "performance"),
    "export.blendshapes": ("arkit52", "model"),
}
"""Settings with a fixed set of values."""


def _check_value(key: str, v: Any) -> str | None:
    """What is wrong with one setting's value, or None."""
    if key in CHOICES:
        return None if v in CHOICES[key] else f"one of {list(CHOICES[key])}"
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    if not math.isfinite(v):
        return "a finite number"
    if key in SIGNED:
        return None
    if key in NEGATIVE:
        return None if v < 0 else "a number below 0"
    if key in POSITIVE and v <= 0:
        return "a number above 0"
    if key in UNIT_INTERVAL and not 0 <= v <= 1:
        return "a number from 0 to 1"
    if key in DEGREES and not 0 <= v <= 180:
        return "an angle from 0 to 180 degrees"
    if v < 0:
        return "a number of at least 0"
    return None


def validate(cfg: Config) -> Config:
    """Check every setting's range and the settings that must agree with each other; raise
    :class:`ConfigError` naming the first wrong one, what it holds and what it must be."""

    def walk(d: dict, prefix: str) -> None:
        for k, v in d.items():
            key = f"{prefix}{k}"
            if isinstance(v, dict):
                walk(v, key + ".")
                continue
            for x in v if isinstance(v, list) else [v]:
                need = _check_value(key, x)
                if need is not None:
                    raise ConfigError(f"{key} must be {need}, got {v!r}")

    walk(to_dict(cfg), "")
    pairs = (
        (
            "synth.noise.min_depth_m",
            "synth.noise.max_depth_m",
            cfg.synth.noise.min_depth_m,
            cfg.synth.noise.max_depth_m,
        ),
        (
            "regressor.min_distance_m",
            "regressor.max_distance_m",
            cfg.regressor.min_distance_m,
            cfg.regressor.max_distance_m,
        ),
        (
            "identity.min_frames",
            "identity.max_frames",
            cfg.identity.min_frames,
            cfg.identity.max_frames,
        ),
    )
    for lo_key, hi_key, lo, hi in pairs:
        if lo > hi:
            raise ConfigError(f"{lo_key} ({lo!r}) must not exceed {hi_key} ({hi!r})")
    r = cfg.refine
    if r.projective_iters > r.outer_iters:
        raise ConfigError(
            f"refine.projective_iters ({r.projective_iters}) must not exceed "
            f"refine.outer_iters ({r.outer_iters})"
        )
    if r.projective_radius_px > 7:
        raise ConfigError(
            f"refine.projective_radius_px must be an integer in 0..7, got {r.projective_radius_px}"
        )
    q = cfg.export.rrd_jpeg_quality
    if q > 100:
        raise ConfigError(f"export.rrd_jpeg_quality must be an integer in 1..100, got {q}")
    return cfg


def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _coerce(value: Any, tp: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a mapping of {tp.__name__} fields, got {value!r}")
        return _build(tp, value, key)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, key)
            except ConfigError:
                pass
        raise ConfigError(f"{key}: {value!r} does not fit {tp}")
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        (inner, *_) = typing.get_args(tp) or (Any,)
        return tuple(_coerce(v, inner, f"{key}[{i}]") for i, v in enumerate(value))
    return value


def _build(cls: type, data: dict, prefix: str = "") -> Any:
    types_ = _field_types(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        where = prefix or "top level"
        raise ConfigError(f"unknown config key(s) {unknown} at {where}; known: {sorted(names)}")
    kwargs = {
        k: _coerce(v, types_[k], f"{prefix}{'.' if prefix else ''}{k}") for k, v in data.items()
    }
    return cls(**kwargs)


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def to_dict(cfg: Any) -> dict:
    """A config dataclass as plain nested dicts (tuples become lists)."""

    def conv(x: Any) -> Any:
        if dataclasses.is_dataclass(x):
            return {f.name: conv(getattr(x, f.name)) for f in dataclasses.fields(x)}
        if isinstance(x, tuple | list):
            return [conv(v) for v in x]
        return x

    return conv(cfg)


RUNTIME_ONLY = (("recording", "frame_cache_mb"),)
"""Settings that change how fast a run goes, never what it writes: left out of the
fingerprints that decide whether finished work is redone."""


def fingerprint_dict(cfg: Any) -> dict:
    """:func:`to_dict` without the :data:`RUNTIME_ONLY` settings."""
    d = to_dict(cfg)
    for section, name in RUNTIME_ONLY:
        d.get(section, {}).pop(name, None)
    return d


def parse_override(text: str) -> dict:
    """``"a.b.c=value"`` to ``{"a": {"b": {"c": value}}}``, the value read as YAML."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like key.path=value (e.g. synth.frames=10)")
    key, raw = text.split("=", 1)
    parts = [p for p in key.strip().split(".") if p]
    if not parts:
        raise ConfigError(f"override {text!r} has an empty key")
    value = yaml.safe_load(raw) if raw.strip() else ""
    out: dict = {}
    cur = out
    for p in parts[:-1]:
        cur = cur.setdefault(p, {})
    cur[parts[-1]] = value
    return out


def resolve_preset(name_or_path: str) -> Path:
    """A preset file: a path, or the name of a file in ``configs/`` (with or without .yaml)."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    for cand in (PRESET_DIR / name_or_path, PRESET_DIR / f"{name_or_path}.yaml"):
        if cand.is_file():
            return cand
    known = sorted(x.stem for x in PRESET_DIR.glob("*.yaml"))
    raise ConfigError(f"config preset {name_or_path!r} not found (a path, or one of {known})")


def load_config(
    preset: str | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    extra: dict | None = None,
) -> Config:
    """Defaults, then the preset (if any), then ``extra`` (from CLI flags), then overrides."""
    data: dict = {}
    if preset:
        path = resolve_preset(preset)
        try:
            loaded = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
        if not isinstance(loaded, dict):
            raise ConfigError(
                f"{path}: a preset must be a YAML mapping, got {type(loaded).__name__}"
            )
        data = _merge(data, loaded)
    if extra:
        data = _merge(data, extra)
    for o in overrides:
        data = _merge(data, parse_override(o))
    return validate(_build(Config, data))


def save_config(cfg: Config, path: str | Path) -> None:
    """Write the resolved config as plain YAML."""
    atomic.write_text(path, yaml.safe_dump(to_dict(cfg), sort_keys=False))
