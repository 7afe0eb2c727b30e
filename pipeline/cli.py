"""The ``facerecon`` command.

Subcommands:
    synth    render a synthetic Kinect-class recording with ground truth
    preview  write a contact sheet PNG of any recording (colour, depth, landmarks)
    train    train the 3D shape regressor on synthetic renders
    run      track a recording: OUT/track.json
    batch    many recordings on Ray, one task each: DIR/<name>/ as ``run`` writes them
    fetch-model  clone ICT-FaceKit into the cache when no face model is configured
    check    what a recording holds (frames, sizes, depth range and unit, times, intrinsics)
    bench    run a benchmark suite into DIR/bench.json and DIR/bench.md

Every subcommand takes ``--config PRESET`` (a YAML file or a name in ``configs/``) and any number
of ``--set key.path=value`` overrides; command line beats preset beats defaults.
"""

from __future__ import annotations

import argparse
import errno
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path

import cv2

from pipeline.config import ConfigError, load_config, save_config
from pipeline.io import RecordingError, frame_cache, load_ground_truth, open_recording
from recon.face_model import FaceModelError, load_face_model

log = logging.getLogger("facerecon")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="PRESET", help="YAML preset: a path or a name in configs/")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one config value, e.g. --set synth.noise.enabled=false",
    )
    p.add_argument(
        "--ict-dir", metavar="PATH", help="ICT-FaceKit folder or zip (else $FACERECON_ICT_DIR)"
    )
    p.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="facerecon", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)

    s = sub.add_parser("synth", help="render a synthetic RGBD recording with ground truth")
    s.add_argument("--out", required=True, type=Path, help="recording folder to write")
    s.add_argument("--frames", type=int, help="number of frames (synth.frames)")
    s.add_argument(
        "--distance",
        type=float,
        metavar="METRES",
        help="head distance from the camera (synth.distance_m)",
    )
    s.add_argument("--seed", type=int, help="random seed (synth.seed)")
    s.add_argument(
        "--overwrite",
        action="store_true",
        help="replace whatever --out holds if it is not this recording",
    )
    s.add_argument(
        "--preview", type=Path, metavar="PNG", help="also write a contact sheet of the result"
    )
    _common(s)

    p = sub.add_parser("preview", help="contact sheet PNG of a recording")
    p.add_argument("recording", type=Path, help="recording folder, TUM folder or .bag")
    p.add_argument("--out", required=True, type=Path, help="PNG file to write")
    p.add_argument("--frames", type=int, default=6, help="frames to show (default 6)")
    _common(p)

    t = sub.add_parser("train", help="train the 3D shape regressor on synthetic renders")
    t.add_argument("--out", required=True, type=Path, help="regressor file to write (.npz)")
    t.add_argument(
        "--workers",
        type=int,
        default=0,
        metavar="N",
        help="subjects rendered and forests fitted at a time (default 0: all cores); the "
        "regressor is the same for any number",
    )
    _common(t)

    r = sub.add_parser(
        "run",
        help="track a recording (OUT/track.json), recover its depth, fuse the face mesh and "
        "export the rig",
    )
    r.add_argument("recording", type=Path, help="recording folder, TUM folder or .bag")
    r.add_argument("--out", required=True, type=Path, help="output folder")
    r.add_argument(
        "--regressor",
        type=Path,
        metavar="NPZ",
        help="trained regressor (default: the cached one, trained on first use)",
    )
    r.add_argument("--no-rrd", action="store_true", help="do not write OUT/run.rrd")
    r.add_argument("--spawn", action="store_true", help="also open the rerun viewer")
    _common(r)

    bt = sub.add_parser(
        "batch",
        help="run many recordings on Ray, one task each, into DIR/<name>/ (as `run` writes them)",
    )
    bt.add_argument(
        "recordings",
        nargs="+",
        metavar="RECORDING",
        help="recording folders or .bag files, globs (quoted: 'recs/*'), or .txt files of paths",
    )
    bt.add_argument(
        "--out", required=True, type=Path, help="output folder (one folder a recording)"
    )
    bt.add_argument(
        "--workers", type=int, metavar="N", help="most recordings at a time (default: all cores)"
    )
    bt.add_argument(
        "--address",
        metavar="HOST:PORT",
        help="join this running Ray cluster (default: start a local Ray on 127.0.0.1)",
    )
    bt.add_argument(
        "--regressor", type=Path, metavar="NPZ", help="trained regressor shared by every task"
    )
    bt.add_argument("--no-rrd", action="store_true", help="do not write run.rrd files")
    _common(bt)

    f = sub.add_parser(
        "fetch-model",
        help="clone ICT-FaceKit into the cache when no face model is configured (else say which)",
    )
    _common(f)

    c = sub.add_parser(
        "check",
        help="check a recording without tracking it: frames, sizes, depth range and unit, "
        "timestamps, intrinsics",
    )
    c.add_argument("recording", type=Path, help="recording folder, TUM folder or .bag")
    _common(c)

    b = sub.add_parser("bench", help="run a benchmark suite (bench.json + bench.md)")
    b.add_argument(
        "suite",
        choices=["foundation", "tracking", "depth", "recon", "viz", "real", "batch", "speed"],
        help="which measurements",
    )
    b.add_argument("--out", required=True, type=Path, help="folder for bench.json and bench.md")
    b.add_argument("--quick", action="store_true", help="fewer repeats, for a smoke run")
    b.add_argument(
        "--split",
        choices=["test", "validation"],
        default="test",
        help="which synthetic recordings: test (the reported figures, default) or validation "
        "(other seeds, for choosing settings; write it to its own --out folder)",
    )
    _common(b)
    return ap


def _extra(args: argparse.Namespace) -> dict:
    extra: dict = {}
    if getattr(args, "ict_dir", None):
        extra.setdefault("model", {})["ict_dir"] = str(args.ict_dir)
    synth = {
        k: v
        for k, v in (
            ("frames", getattr(args, "frames", None)),
            ("distance_m", getattr(args, "distance", None)),
            ("seed", getattr(args, "seed", None)),
        )
        if v is not None
    }
    if synth and args.command == "synth":
        extra["synth"] = synth
    return extra


class OutputError(ValueError):
    """An output path that cannot be written; the message names it and what to do."""


def check_out_dir(out: Path, flag: str = "--out") -> Path:
    """An output folder that exists (made if needed) and can be written, else
    :class:`OutputError`."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"{flag} {out} is a file; give a folder (it is made if missing)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(
            f"{flag} {out} cannot be made ({exc.strerror}); choose a folder you can write"
        ) from exc
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"{flag} {out} is not writable; choose a folder you can write")
    return out


def check_png_out(out: Path, flag: str = "--out") -> Path:
    """A PNG file path whose folder can be written, else :class:`OutputError`."""
    if out.is_dir():
        raise OutputError(f"{flag} {out} is a folder; give a .png file name, e.g. {out}/sheet.png")
    if out.suffix.lower() != ".png":
        raise OutputError(f"{flag} {out} must be a .png file name (e.g. {out.with_suffix('.png')})")
    check_out_dir(out.parent if str(out.parent) else Path("."), f"the folder of {flag}")
    return out


def _write_preview(recording: Path, out: Path, n_frames: int, cfg) -> None:
    from pipeline.preview import contact_sheet
    from recon import atomic

    check_png_out(out)
    rec = open_recording(recording, cfg.recording)
    sheet = contact_sheet(rec, load_ground_truth(recording), n_frames)
    with atomic.atomic_path(out) as tmp:
        if not cv2.imwrite(str(tmp), sheet):
            raise OSError(f"could not write {out}")
    log.info("contact sheet: %s (%d frames of %d)", out, min(n_frames, len(rec)), len(rec))


def cmd_synth(args: argparse.Namespace) -> int:
    from pipeline.synthesize import write_synthetic_recording

    cfg = load_config(args.config, args.overrides, _extra(args))
    check_out_dir(args.out)
    if args.preview:
        check_png_out(args.preview, "--preview")
    model = load_face_model(cfg.model, n_identity=cfg.synth.n_identity, progress=not args.quiet)
    log.info("%s", model.describe())
    rep = write_synthetic_recording(
        args.out, model, cfg, overwrite=args.overwrite, progress=not args.quiet
    )
    log.info(
        "wrote %s: %d frames rendered in %.1f s (%.1f frames/s)",
        rep.path,
        rep.rendered,
        rep.seconds,
        rep.fps,
    )
    if model.is_procedural:
        log.warning(
            "rendered with the PROCEDURAL stand-in model (see %s/PROCEDURAL_MODEL.txt)", rep.path
        )
    if args.preview:
        _write_preview(args.out, args.preview, 6, cfg)
    return 0


def cmd_preview(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, args.overrides, _extra(args))
    if args.frames < 1:
        raise ConfigError(f"--frames must be at least 1, got {args.frames}")
    _write_preview(args.recording, args.out, args.frames, cfg)
    save_config(cfg, args.out.with_suffix(".config.yaml"))
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from pipeline.train import save_regressor, train

    cfg = load_config(args.config, args.overrides, _extra(args))
    if args.workers < 0:
        raise ConfigError(f"--workers must be 0 (all cores) or more, got {args.workers}")
    if args.out.is_dir():
        raise OutputError(
            f"--out {args.out} is a folder; give a file name, e.g. {args.out}/regressor.npz"
        )
    out = args.out if args.out.suffix == ".npz" else args.out.with_suffix(".npz")
    check_out_dir(out.parent, "the folder of --out")
    model = load_face_model(cfg.model, progress=not args.quiet)
    reg = train(cfg, model, progress=not args.quiet, workers=args.workers)
    save_regressor(reg, out)
    save_config(cfg, out.with_suffix(".config.yaml"))
    log.info(
        "regressor written: %s (stages: %s)",
        out,
        ", ".join(f"{s['train_rmse_px']:.2f} px" for s in reg.meta["stages"]),
    )
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from pipeline.checks import inspect_recording

    cfg = load_config(args.config, args.overrides, _extra(args))
    rep = inspect_recording(open_recording(args.recording, cfg.recording))
    print("\n".join(rep.lines()))
    return 1 if rep.problems else 0


FETCH_FALLBACK = 3
"""``facerecon fetch-model``'s exit status when no real face model could be had (the procedural
stand-in is what runs)."""


def cmd_fetch_model(args: argparse.Namespace) -> int:
    from pipeline.fetch import fetch_ict_facekit

    cfg = load_config(args.config, args.overrides, _extra(args))
    path, line = fetch_ict_facekit(cfg.model)
    print(line)
    return 0 if path is not None else FETCH_FALLBACK


def cmd_batch(args: argparse.Namespace) -> int:
    from pipeline.batch import FAILED, run_batch

    cfg = load_config(args.config, args.overrides, _extra(args))
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be 1 or more, got {args.workers}")
    check_out_dir(args.out)
    run_args = ["-q"]
    if args.config:
        run_args += ["--config", str(args.config)]
    for kv in args.overrides:
        run_args += ["--set", kv]
    if args.ict_dir:
        run_args += ["--ict-dir", str(Path(args.ict_dir).resolve())]
    if args.no_rrd:
        run_args.append("--no-rrd")
    items = run_batch(
        args.recordings,
        args.out,
        cfg,
        run_args,
        workers=args.workers,
        address=args.address,
        regressor_path=str(args.regressor) if args.regressor else "",
        progress=not args.quiet,
    )
    failed = [it.name for it in items if it.status == FAILED]
    log.info("batch: %s/batch.json: %d recordings, %d failed", args.out, len(items), len(failed))
    if failed:
        print(
            f"facerecon batch: {len(failed)} of {len(items)} recordings failed "
            f"({', '.join(failed)}); {args.out}/batch.json has each one's error; run the same "
            "command again to redo them",
            file=sys.stderr,
        )
        return 1
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from pipeline.run import out_lock

    cfg = load_config(args.config, args.overrides, _extra(args))
    if args.regressor and cfg.tracker.landmarks not in ("regressor", "hybrid"):
        raise ValueError(
            f"--regressor is used by tracker.landmarks=regressor or hybrid, but the "
            f"configuration uses {cfg.tracker.landmarks!r}; add --set tracker.landmarks=hybrid "
            "or leave --regressor out"
        )
    check_out_dir(args.out)
    with out_lock(args.out), frame_cache(cfg.recording.frame_cache_mb):
        return _run(args, cfg)


def _run(args: argparse.Namespace, cfg) -> int:
    from pipeline.run import run_recording

    observer = None
    if not args.no_rrd or args.spawn:
        from pipeline.viz import RerunObserver

        observer = RerunObserver(
            None if args.no_rrd else Path(args.out) / "run.rrd",
            spawn=args.spawn,
            recording_name=Path(args.recording).name,
            export=cfg.export,
        )
    t_run = time.perf_counter()
    s = run_recording(
        args.recording,
        args.out,
        cfg,
        regressor_path=str(args.regressor) if args.regressor else "",
        regressor=getattr(args, "shared_regressor", None),
        progress=not args.quiet,
        observer=observer,
    )
    if observer is not None:
        _log_truth(observer, args.recording)
    fps = s.processed / s.seconds if s.seconds > 0 else float("nan")
    log.info(
        "track: %s/track.json: %d frames, %d tracked, %d lost, %d without a face "
        "(%d processed now, %.1f frames/s)",
        s.out,
        s.frames,
        s.tracked,
        s.lost,
        s.no_face,
        s.processed,
        fps,
    )
    if s.tracked == 0:
        _close_observer(observer, time.perf_counter() - t_run)
        print(
            f"facerecon run: no frame of {s.frames} was tracked, so no mesh or rig was made; "
            f"{s.out}/track.json gives each frame's reason. Is there a face in the recording? "
            f"(`facerecon check {args.recording}` shows its frames, depth and unit)",
            file=sys.stderr,
        )
        return 1
    from pipeline.reconstruct import reconstruct
    from recon import face_model as fm

    spent = {"tracking": time.perf_counter() - t_run}
    t0 = time.perf_counter()
    model = fm.load_face_model(cfg.model, progress=False)
    r = reconstruct(
        args.recording, args.out, cfg, model, progress=not args.quiet, observer=observer
    )
    spent["reconstruction"] = time.perf_counter() - t0
    outs = [p for v in r.get("outputs", {}).values() for p in v]
    log.info(
        "reconstruction: %d frames fused; wrote %s",
        r["frames_used"],
        ", ".join(f"{args.out}/{p}" for p in outs) or "nothing (all stages off)",
    )
    if cfg.export.report:
        from pipeline.report import write_report

        t0 = time.perf_counter()
        log.info("report: %s", write_report(args.recording, args.out, model=model))
        spent["report"] = time.perf_counter() - t0
    if cfg.export.viewer:
        from pipeline.viewer import write_viewer

        t0 = time.perf_counter()
        viewer = write_viewer(args.recording, args.out, cfg)
        spent["viewer"] = time.perf_counter() - t0
        if viewer is not None:
            log.info("viewer: %s", viewer)
    t0 = time.perf_counter()
    _close_observer(observer, time.perf_counter() - t_run)
    spent["rerun_close"] = time.perf_counter() - t0
    log.info("time: %s", ", ".join(f"{k} {v:.2f} s" for k, v in spent.items()))
    return 0


def _log_truth(observer, recording) -> None:
    """A synthetic recording's true expression curves into the rerun recording."""
    import numpy as np

    from pipeline.io import load_ground_truth, open_recording

    if not Path(recording).is_dir():
        return
    gt = load_ground_truth(recording)
    if gt is None or not gt.expression_names:
        return
    t = np.asarray(getattr(open_recording(recording), "timestamps", []), np.float64)
    if len(t) != len(gt.e):
        t = np.full(len(gt.e), np.nan)
    observer.expression_truth(t, gt.e, gt.expression_names)


def _close_observer(observer, run_s: float) -> None:
    if observer is None:
        return
    observer.close()
    log.info(
        "rerun: %s (logging took %.1f s of the run's %.1f s)",
        observer.path or "viewer",
        observer.seconds,
        run_s,
    )


def cmd_bench(args: argparse.Namespace) -> int:
    from pipeline.bench import run_bench

    cfg = load_config(args.config, args.overrides, _extra(args))
    check_out_dir(args.out)
    run_bench(
        args.suite, args.out, cfg, quick=args.quick, progress=not args.quiet, split=args.split
    )
    save_config(cfg, args.out / f"config_{args.suite}.yaml")
    log.info("benchmark written: %s and %s", args.out / "bench.json", args.out / "bench.md")
    return 0


def os_error_text(exc: OSError, out: Path | None = None) -> str:
    """A machine fault in words: what failed, on which file (else in which output folder),
    and what to do."""
    where = exc.filename or (f"into {out}" if out is not None else "a file")
    if exc.errno == errno.ENOSPC:
        return (
            f"the disk is full (writing {where}): free some space and run the same command "
            "again; a run resumes where it stopped"
        )
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return f"permission denied on {where}: choose an output folder you can write"
    return f"{exc.strerror or exc} ({where})"


class _Terminated(BaseException):
    """SIGTERM, raised where the program is, so that it unwinds."""


def _terminated(signum, frame) -> None:
    raise _Terminated


def run_command(argv: list[str], regressor=None) -> int:
    """``facerecon run`` with these arguments (``main(["run", *argv])``), given a regressor
    already loaded (``facerecon batch``'s tasks share one through Ray's object store)."""
    args = build_parser().parse_args(["run", *argv])
    args.shared_regressor = regressor
    return _main(args)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if threading.current_thread() is not threading.main_thread():
        return _main(args)
    # A polite kill (SIGTERM) unwinds like Ctrl-C: temporary files are removed, the track so
    # far stays for a resume.
    before = signal.signal(signal.SIGTERM, _terminated)
    try:
        return _main(args)
    finally:
        signal.signal(signal.SIGTERM, before)


def _main(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=logging.WARNING if args.quiet else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        return {
            "synth": cmd_synth,
            "preview": cmd_preview,
            "train": cmd_train,
            "run": cmd_run,
            "batch": cmd_batch,
            "fetch-model": cmd_fetch_model,
            "check": cmd_check,
            "bench": cmd_bench,
        }[args.command](args)
    except (ConfigError, RecordingError, FaceModelError, ValueError, FileNotFoundError) as exc:
        log.debug("details", exc_info=True)
        print(f"facerecon {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        log.debug("details", exc_info=True)
        out = getattr(args, "out", None)
        print(f"facerecon {args.command}: error: {os_error_text(exc, out)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"facerecon {args.command}: interrupted; run the same command again to resume",
            file=sys.stderr,
        )
        return 130
    except _Terminated:
        print(
            f"facerecon {args.command}: terminated (SIGTERM); run the same command again to resume",
            file=sys.stderr,
        )
        return 143


if __name__ == "__main__":
    sys.exit(main())
