"""Configuration loading: defaults < YAML preset < command line.

The dataclasses and their defaults are in :mod:`recon.config`. A preset is a YAML mapping that
mirrors them (``synth: {distance_m: 2.0, noise: {enabled: false}}``); an unknown key or a value of
the wrong type is an error naming the key. Command-line overrides are ``key.path=value`` strings
with YAML values (``synth.frames=10``). The resolved config is written as plain YAML.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any

import yaml

from recon.config import Config

PRESET_DIR = Path(__file__).resolve().parent.parent / "configs"


class ConfigError(ValueError):
    """A preset or override that does not fit the config dataclasses."""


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
    return _build(Config, data)


def save_config(cfg: Config, path: str | Path) -> None:
    """Write the resolved config as plain YAML."""
    Path(path).write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
