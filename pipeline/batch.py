"""``facerecon batch RECORDING... --out DIR``: many recordings, one Ray task each.

Orchestration only: each task is exactly ``facerecon run RECORDING --out DIR/<name>`` (the same
:func:`pipeline.cli.run_command`, so the same files, resumable the same way), its libraries held
to one thread so that N tasks use N cores (its own second thread only decodes the next frame
and writes PNGs while the first computes). The driver

1. expands the recordings (paths, globs, or ``.txt`` files listing one path a line) and names
   each one's output folder after it (``DIR/<name>/``; a repeated name gets ``-2``, ``-3``, ...);
2. skips those that ``DIR/batch.json`` says are done with the same settings, whose content has
   not changed and whose outputs are still there; a recording that cannot be opened is reported
   failed and the others go on;
3. loads (or trains, once) the regressor when the settings use it and puts it in Ray's object
   store, so that no task trains its own;
4. runs the rest on Ray, at most ``--workers`` at a time (a local Ray on this machine by
   default, bound to 127.0.0.1; ``--address`` joins a running cluster), each retried once when it
   fails or its worker dies (a retried run resumes from the frames already written);
5. writes ``DIR/batch.json`` after every finished recording and prints a table.

``batch.json``::

    {"settings": fingerprint, "recordings": [{"name", "recording", "out", "status": "done" |
     "no_face" (no frame tracked) | "failed", "skipped" (done by an earlier batch), "signature"
     (the recording's content), "frames", "tracked", "tracked_pct", "seconds", "attempts",
     "error"}], "workers", "seconds", "ray_start_s" (of those seconds, starting or joining Ray)}
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import io
import json
import logging
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from tqdm import tqdm

from pipeline.config import fingerprint_dict
from recon import atomic
from recon.config import Config

log = logging.getLogger(__name__)

BATCH_FILE = "batch.json"
ATTEMPTS_FILE = ".batch_attempts"
"""In each recording's output folder: one line per time a task started on it."""

SINGLE_THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
}
"""Each task's environment: one core per task, whatever the libraries would take."""

DONE, NO_FACE, FAILED = "done", "no_face", "failed"


class BatchError(ValueError):
    """Bad batch input: a recording that does not exist, a glob that matches nothing."""


@dataclass
class BatchItem:
    """One recording of the batch and what became of it."""

    name: str
    recording: str
    out: str
    status: str = "pending"
    skipped: bool = False
    signature: str = ""
    frames: int = 0
    tracked: int = 0
    tracked_pct: float = 0.0
    seconds: float = 0.0
    attempts: int = 0
    error: str = ""


def expand_recordings(specs: Sequence[str]) -> list[Path]:
    """The recordings ``specs`` name: paths (folders or .bag files), globs (``rec/*``), and
    ``.txt`` files of paths (one a line, ``#`` comments, relative to the text file's folder).
    Each recording once, in the order given."""
    out: list[Path] = []
    for spec in specs:
        p = Path(spec)
        if p.is_file() and p.suffix.lower() == ".txt":
            lines = [ln.split("#", 1)[0].strip() for ln in p.read_text().splitlines()]
            listed = [
                str(p.parent / ln) if not Path(ln).is_absolute() else ln for ln in lines if ln
            ]
            if not listed:
                raise BatchError(f"{p} lists no recording (one path a line)")
            out += expand_recordings(listed)
        elif p.exists():
            out.append(p)
        elif glob.has_magic(spec):
            hits = sorted(glob.glob(spec))
            if not hits:
                raise BatchError(f"{spec} matches no recording")
            out += [Path(h) for h in hits]
        else:
            raise BatchError(
                f"recording {spec} does not exist (give recording folders, .bag files, globs "
                "or .txt files listing them)"
            )
    seen, unique = set(), []
    for p in out:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(p)
    return unique


def output_names(recordings: Sequence[Path]) -> list[str]:
    """Each recording's output folder name: its own name (a .bag's stem), ``-2``, ``-3``, ...
    for a repeat."""
    names, count = [], {}
    for p in recordings:
        base = p.stem if p.suffix.lower() == ".bag" else p.resolve().name
        count[base] = count.get(base, 0) + 1
        names.append(base if count[base] == 1 else f"{base}-{count[base]}")
    return names


def settings_fingerprint(cfg: Config, run_args: Sequence[str]) -> str:
    """What a finished recording's outputs depend on besides the recording: the resolved
    settings and the ``run`` flags."""
    blob = json.dumps({"config": fingerprint_dict(cfg), "args": list(run_args)}, sort_keys=True)
    return hashlib.sha1(blob.encode()).hexdigest()[:16]


class _FrameCounter:
    """Frames finished so far in each output folder, from its partial track's lines (the first
    is the header), reading only what was appended since the last look: a long recording's
    partial track is not read again every second."""

    def __init__(self) -> None:
        self._seen: dict[Path, tuple[int, int]] = {}  # path: (bytes read, newlines in them)

    def __call__(self, out: Path) -> int:
        part = out / "track.partial.jsonl"
        offset, lines = self._seen.get(part, (0, 0))
        try:
            size = part.stat().st_size
            if size < offset:  # rewritten (the run started the track again)
                offset, lines = 0, 0
            with open(part, "rb") as fh:
                fh.seek(offset)
                chunk = fh.read(size - offset)
        except OSError:
            return 0
        self._seen[part] = (offset + len(chunk), lines + chunk.count(b"\n"))
        return max(lines + chunk.count(b"\n") - 1, 0)


def _run_task(recording: str, out: str, run_args: list[str], regressor) -> dict:
    """A Ray task: ``facerecon run RECORDING --out OUT *run_args`` in this worker, with the
    shared regressor; raises when the run fails (so that Ray retries it once)."""
    import cv2

    from pipeline.cli import run_command

    cv2.setNumThreads(1)
    Path(out).mkdir(parents=True, exist_ok=True)
    with open(Path(out) / ATTEMPTS_FILE, "a") as fh:
        fh.write(f"{os.getpid()}\n")  # the driver counts the tries (Ray retries on its own)
    err = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stderr(err):
        rc = run_command([recording, "--out", out, *run_args], regressor=regressor)
    seconds = time.perf_counter() - t0
    message = err.getvalue().strip().splitlines()
    if rc not in (0, 1):
        raise RuntimeError(message[-1] if message else f"facerecon run exited with {rc}")
    track = json.loads((Path(out) / "track.json").read_text())["run"]
    return {
        "status": DONE if rc == 0 else NO_FACE,
        "frames": int(track["frames"]),
        "tracked": int(track["tracked"]),
        "seconds": seconds,
        "error": "" if rc == 0 else (message[-1] if message else "no frame was tracked"),
    }


def _start_ray(address: str | None, workers: int) -> bool:
    """Start (or join) Ray unless this process already has it; True when it started here."""
    import ray

    if ray.is_initialized():
        return False
    # The tasks import the project from the driver's environment (same machine or the same
    # install on the cluster's nodes), so no working directory is shipped.
    if address:
        ray.init(address=address, log_to_driver=False, include_dashboard=False)
    else:
        ray.init(
            num_cpus=workers,
            include_dashboard=False,
            log_to_driver=False,
            _node_ip_address="127.0.0.1",
        )
    return True


def _shared_regressor(cfg: Config, regressor_path: str, progress: bool):
    """The regressor the settings use (loaded, or trained once here), else None."""
    if cfg.tracker.landmarks not in ("regressor", "hybrid"):
        return None
    from pipeline.train import ensure_regressor
    from recon import face_model as fm

    model = fm.load_face_model(cfg.model, progress=progress)
    return ensure_regressor(cfg, model, regressor_path, progress)


def _table(items: Sequence[BatchItem]) -> str:
    rows = [("recording", "status", "frames", "tracked %", "seconds", "error")]
    for it in items:
        rows.append(
            (
                it.name,
                it.status + (" (before)" if it.skipped else ""),
                str(it.frames),
                f"{it.tracked_pct:.1f}",
                f"{it.seconds:.1f}",
                it.error[:80],
            )
        )
    widths = [max(len(r[k]) for r in rows) for k in range(len(rows[0]))]
    return "\n".join(
        "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows
    )


def run_batch(
    specs: Sequence[str],
    out: str | Path,
    cfg: Config,
    run_args: Sequence[str] = (),
    workers: int | None = None,
    address: str | None = None,
    regressor_path: str = "",
    progress: bool = True,
) -> list[BatchItem]:
    """Run every recording of ``specs`` into ``out/<name>/`` on Ray (see the module docstring).

    Args:
        specs: recordings, globs, or .txt files of paths.
        out: the batch's output folder.
        cfg: the resolved settings (each task reads them from ``run_args``'s flags too).
        run_args: ``facerecon run`` flags given to every task (``--config``, ``--set``, ...).
        workers: most tasks at a time (default: the machine's cores for a local Ray, the
            cluster's CPUs with ``address``).
        address: a running Ray cluster to join (``host:port``); None starts a local one.
        regressor_path: a trained regressor (default: the cached one, trained once if missing).
        progress: progress bars over recordings and frames.

    Returns:
        Every recording's :class:`BatchItem`, as written to ``out/batch.json``.
    """
    out = Path(out)
    recordings = expand_recordings(specs)
    if not recordings:
        raise BatchError("no recording given")
    out.mkdir(parents=True, exist_ok=True)
    fp = settings_fingerprint(cfg, run_args)
    before = {}
    try:
        prev = json.loads((out / BATCH_FILE).read_text())
        if prev.get("settings") == fp:
            before = {r["out"]: r for r in prev.get("recordings", [])}
    except (OSError, json.JSONDecodeError):
        pass
    from pipeline.io import content_signature, open_recording

    items, totals = [], {}
    for rec, name in zip(recordings, output_names(recordings), strict=True):
        item = BatchItem(name=name, recording=str(rec.resolve()), out=str((out / name).resolve()))
        try:
            opened = open_recording(item.recording, cfg.recording)
            totals[item.out] = len(opened)
            item.signature = content_signature(opened)
        except (ValueError, OSError) as exc:  # unreadable: reported, the others go on
            item.status, item.error = FAILED, str(exc)
        old = before.get(item.out)
        if (
            item.status == "pending"
            and old is not None
            and old.get("status") in (DONE, NO_FACE)
            and old.get("recording") == item.recording
            and old.get("signature") == item.signature
            and (Path(item.out) / "track.json").is_file()
        ):
            item = BatchItem(**{**old, "skipped": True})
        items.append(item)
    todo = [it for it in items if it.status == "pending"]
    t_batch = time.perf_counter()
    n_workers = workers or os.cpu_count() or 1
    ray_start_s = 0.0
    if todo:
        ray_start_s = _dispatch(
            todo,
            out,
            fp,
            items,
            totals,
            cfg,
            list(run_args),
            n_workers,
            address,
            regressor_path,
            progress,
        )
    _write(out, fp, items, n_workers, time.perf_counter() - t_batch, ray_start_s)
    print(_table(items))
    return items


def _write(
    out: Path,
    fp: str,
    items: Sequence[BatchItem],
    workers: int,
    seconds: float,
    ray_start_s: float = 0.0,
) -> None:
    atomic.write_json(
        out / BATCH_FILE,
        {
            "settings": fp,
            "recordings": [asdict(it) for it in items],
            "workers": workers,
            "seconds": round(seconds, 3),
            "ray_start_s": round(ray_start_s, 3),
        },
        indent=1,
    )


def _dispatch(
    todo, out, fp, items, totals, cfg, run_args, n_workers, address, regressor_path, progress
):
    """Run ``todo`` on Ray, at most ``n_workers`` at a time, writing ``batch.json`` as each
    one ends; returns the seconds Ray took to start (or to join)."""
    import ray

    t0 = time.perf_counter()
    started = _start_ray(address, n_workers)
    ray_start_s = time.perf_counter() - t0
    try:
        _dispatch_on(
            ray, todo, out, fp, items, totals, cfg, run_args, n_workers, regressor_path, progress
        )
    finally:
        if started:
            ray.shutdown()
    return ray_start_s


def _dispatch_on(
    ray, todo, out, fp, items, totals, cfg, run_args, n_workers, regressor_path, progress
):
    reg = _shared_regressor(cfg, regressor_path, progress)
    reg_ref = ray.put(reg)
    task = ray.remote(_run_task).options(
        num_cpus=1,
        max_retries=1,
        retry_exceptions=True,
        runtime_env={"env_vars": SINGLE_THREAD_ENV},
    )
    queue = list(todo)
    running: dict = {}
    t_start = time.perf_counter()
    bars = (
        tqdm(total=len(todo), desc="recordings", unit="rec", disable=not progress, position=0),
        tqdm(
            total=sum(totals[it.out] for it in todo),
            desc="frames",
            unit="frame",
            disable=not progress,
            position=1,
        ),
    )
    done_frames = 0
    frames_done = _FrameCounter()
    while queue or running:
        while queue and len(running) < n_workers:
            it = queue.pop(0)
            _attempts_file(it).unlink(missing_ok=True)
            running[task.remote(it.recording, it.out, run_args, reg_ref)] = (
                it,
                time.perf_counter(),
            )
        ready, _ = ray.wait(list(running), num_returns=1, timeout=1.0)
        for ref in ready:
            it, t0 = running.pop(ref)
            try:
                res = ray.get(ref)
                it.status, it.frames, it.tracked = res["status"], res["frames"], res["tracked"]
                it.error = res["error"]
            except Exception as exc:  # noqa: BLE001 - the task's failure, reported
                it.status, it.error = FAILED, _cause(exc)
            it.attempts = _attempts(it)
            it.seconds = time.perf_counter() - t0
            it.frames = it.frames or totals.get(it.out, 0)
            it.tracked_pct = 100.0 * it.tracked / it.frames if it.frames else 0.0
            bars[0].update(1)
            _write(out, fp, items, n_workers, time.perf_counter() - t_start)
        now = sum(
            totals[it.out] if it.status in (DONE, NO_FACE) else frames_done(Path(it.out))
            for it in todo
            if it.out in totals and it.status != FAILED
        )
        bars[1].update(max(now - done_frames, 0))
        done_frames = max(now, done_frames)
    for b in bars:
        b.close()


def _attempts_file(it: BatchItem) -> Path:
    return Path(it.out) / ATTEMPTS_FILE


def _attempts(it: BatchItem) -> int:
    """How many times a task started for ``it`` (1, or 2 when Ray retried it)."""
    try:
        return max(len(_attempts_file(it).read_text().split()), 1)
    except OSError:
        return 1


def _cause(exc: BaseException) -> str:
    """The task's own error message out of Ray's wrapping."""
    cause = getattr(exc, "cause", None)
    if cause is not None:
        return str(cause)
    text = str(exc).strip().splitlines()
    return text[-1] if text else type(exc).__name__
