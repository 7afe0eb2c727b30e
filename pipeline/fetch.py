"""``facerecon fetch-model``: get ICT-FaceKit for someone who only cloned this repository.

A shallow ``git clone`` of ICT-FaceKit's public repository into the cache
(``~/.cache/facerecon/ICT-FaceKit``, or ``model.cache_dir``), which :func:`load_face_model`
then finds by itself. When the clone cannot be made (offline, no git), one line says what
happened, that the procedural stand-in face model is used, and how to get the real one; the
command still succeeds, so that ``make demo`` runs on the stand-in.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

from recon import face_model as fm

ICT_URL = "https://github.com/ICT-VGL/ICT-FaceKit.git"
"""ICT-FaceKit's public repository (MIT licence)."""


def configured_model(cfg) -> str:
    """Where the face model comes from without fetching: a path, or ""."""
    if cfg.ict_dir or os.environ.get(fm.ENV_ICT_DIR):
        return cfg.ict_dir or os.environ[fm.ENV_ICT_DIR]
    clone = fm.fetched_ict_dir(cfg.cache_dir)
    return str(clone) if clone is not None else ""


def fetch_ict_facekit(cfg, url: str = ICT_URL, timeout_s: float = 900.0) -> tuple[Path | None, str]:
    """Clone ICT-FaceKit (depth 1) into the cache unless a model is already configured or
    fetched. Returns (the model's path or None, one line saying what happened)."""
    have = configured_model(cfg)
    if have:
        return Path(have), f"face model: ICT-FaceKit at {have}"
    dest = fm.cache_root(cfg.cache_dir) / fm.ICT_CLONE_DIR
    tmp = dest.with_name(dest.name + ".partial")
    fallback = (
        "the demo uses the small PROCEDURAL stand-in face model instead (results are not "
        f"meaningful for real faces); to get the real one: `git clone {url.removesuffix('.git')}`"
        f" and set {fm.ENV_ICT_DIR} to that folder"
    )
    if shutil.which("git") is None:
        return (
            None,
            f"face model: git is not installed, so ICT-FaceKit cannot be fetched; {fallback}",
        )
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, GIT_TERMINAL_PROMPT="0")
    try:
        p = subprocess.run(
            ["git", "clone", "--depth", "1", "--quiet", url, str(tmp)],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            env=env,
        )
        ok, why = p.returncode == 0, (p.stderr.strip().splitlines() or ["git clone failed"])[-1]
    except subprocess.TimeoutExpired:
        ok, why = False, f"git clone took over {timeout_s:.0f} s"
    if ok and fm.fetched_ict_dir(cfg.cache_dir, candidate=tmp) is None:
        ok, why = False, f"{url} holds no FaceXModel folder"
    if not ok:
        shutil.rmtree(tmp, ignore_errors=True)
        return None, f"face model: could not fetch ICT-FaceKit ({why}); {fallback}"
    shutil.rmtree(dest, ignore_errors=True)
    tmp.rename(dest)
    return dest, f"face model: fetched ICT-FaceKit into {dest}"
