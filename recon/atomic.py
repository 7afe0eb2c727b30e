"""Files written whole or not at all.

Every output goes through :func:`atomic_path`: a temporary file in the destination's own folder
(so the rename stays on one file system), renamed over the destination only once it is
complete, and removed when the writing fails (a full disk, an interruption, an exception), so
neither a torn file nor a stray temporary one is left behind.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same suffix, so writers that go by the suffix
    pick the right format) with a new file's usual permissions; on leaving the block without an
    error it replaces ``path``, on an error it is deleted and the error goes on."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(
        prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent
    )
    os.close(fd)
    tmp = Path(name)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        yield tmp
        if not tmp.is_file() or tmp.stat().st_size == 0 and not _may_be_empty(path):
            raise OSError(f"writing {path} produced no file")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _may_be_empty(path: Path) -> bool:
    return path.suffix in (".txt", ".jsonl", ".csv", ".lock")


def write_text(path: str | Path, text: str) -> None:
    """``path.write_text(text)``, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def finite_json(data):
    """``data`` with every NaN or infinite float replaced by None (JSON has no such numbers)."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {k: finite_json(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [finite_json(v) for v in data]
    return data


def dumps(data, **kwargs) -> str:
    """Strict JSON of ``data``: non-finite floats written as null (:func:`finite_json`)."""
    return json.dumps(finite_json(data), allow_nan=False, **kwargs)


def write_json(path: str | Path, data, **kwargs) -> None:
    """``data`` as strict JSON (:func:`dumps`), atomically."""
    write_text(path, dumps(data, **kwargs))
