"""``facerecon run RECORDING --out OUT``: track every frame and write ``OUT/track.json``.

The track is written as the run goes, one JSON line per frame, to ``OUT/track.partial.jsonl``;
a run stopped and started again with the same recording and settings resumes after the last
written frame, with the tracker state (identity, last poses) restored from those lines. When all
frames are done, ``OUT/track.json`` is written in one atomic step and the partial file removed,
so a finished track is never half-written. The resolved config goes to ``OUT/config.yaml``.

``track.json``::

    {"model": name, "expressions": [names], "identity": [w_id],
     "frames": [{"index", "status": "tracked" | "lost" | "no_face", "R": 3x3, "T": [x, y, z]
                 (metres, colour camera, S = R V + T), "e": [...] (smoothed over time,
                 ``tracker.expression_smoothing_s`` / ``_held_s``), "e_raw": [...] (the
                 frame's own fit, which ``landmarks_2d`` were drawn with), "landmarks_2d": 68x2,
                 "timing_ms": {...}, "time_s", "has_depth", "message", ...}],
     "run": {"fingerprint", "recording", "frames", "tracked", "lost", "no_face", ...}}
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline.config import fingerprint_dict, save_config, validate
from pipeline.io import content_signature, open_recording, read_ahead, with_next
from pipeline.train import ensure_regressor, regressor_key
from recon import atomic
from recon import face_model as fm
from recon.config import Config
from recon.fitting import FaceParams, SubjectRig
from recon.identity import IdentityEnergy
from recon.smiles import track_smiles
from recon.smoothing import finish_expressions
from recon.tracker import NO_FACE, TRACKED, TrackState, track_frame, tracking_threads

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunSummary:
    """What a run did: counts per status, frames processed now, and seconds spent."""

    out: Path
    frames: int
    tracked: int
    lost: int
    no_face: int
    processed: int
    seconds: float


LOCK_NAME = ".facerecon.lock"
"""The lock file in OUT held while a ``facerecon run`` writes there."""


class OutputBusyError(ValueError):
    """OUT is being written by another run."""


@contextlib.contextmanager
def out_lock(out: str | Path):
    """Hold OUT's lock (``fcntl.flock`` on ``OUT/.facerecon.lock``) for the block; a second run
    on the same OUT meanwhile gets :class:`OutputBusyError` at once. The kernel releases the lock
    when the holder ends, however it ends, so a killed run leaves nothing to clean up."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fh = open(out / LOCK_NAME, "a")  # noqa: SIM115 - held for the block
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise OutputBusyError(
                f"{out} is being written by another facerecon run; wait for it to finish, or "
                "give this run another --out"
            ) from None
        yield out
    finally:
        fh.close()


TRACK_SECTIONS = ("model", "recording", "refine", "identity", "regressor", "tracker")
"""The config sections the track depends on (the later stages have their own fingerprint)."""


def _fingerprint(
    recording: Path,
    n_frames: int,
    cfg: Config,
    reg_key: str,
    identity: list | None = None,
    content: str = "",
) -> str:
    c = fingerprint_dict(cfg)
    blob = json.dumps(
        {
            "recording": str(recording.resolve()),
            "content": content,
            "frames": n_frames,
            "config": {k: c[k] for k in TRACK_SECTIONS},
            "regressor": reg_key,
            "identity": identity,
        },
        sort_keys=True,
    )
    return hashlib.sha1(blob.encode()).hexdigest()[:16]


def _frame_record(
    i: int, t: float, res, has_depth: bool, rig: SubjectRig, state: TrackState, name: str = ""
) -> dict:
    rec: dict = {
        "index": i,
        "file": name,
        "time_s": round(t, 6),
        "status": res.status,
        "has_depth": has_depth,
        "restarted": res.restarted,
        "timing_ms": {k: round(v, 3) for k, v in res.timing_ms.items()},
        "confidence": round(res.confidence, 4),
        "presence": None if np.isnan(res.presence) else round(res.presence, 4),
        "depth_agreement": None if np.isnan(res.depth_agreement) else round(res.depth_agreement, 4),
        "evidence_nme_pct": (
            None if np.isnan(res.evidence_nme_pct) else round(res.evidence_nme_pct, 3)
        ),
        "landmarks_by": res.landmarks_by,
    }
    if res.message:
        rec["message"] = res.message
    if res.eyes is not None:
        rec["eyes"] = [None if not np.isfinite(x) else round(float(x), 6) for x in res.eyes]
    if res.status == TRACKED:
        p = res.params
        rec.update(
            {
                "R": np.asarray(p.R).tolist(),
                "T": np.asarray(p.T).tolist(),
                "e": [float(x) for x in p.e],  # exact: the next frame starts from it
                "landmarks_2d": np.round(res.landmarks_2d, 3).tolist(),
                "tracked_2d": np.asarray(res.tracked_2d).tolist(),
                "D": np.asarray(p.D).tolist() if p.D is not None else None,
                "fit_rmse_px": round(res.fit_rmse_px, 4),
                "icp_pairs": round(res.n_pairs, 1),
                "energies": {"before": vars(res.before), "after": vars(res.after)},
                "identity_delta": round(res.identity_delta, 6),
            }
        )
    elif res.tracked_2d is not None:
        rec["landmarks_2d"] = np.round(res.tracked_2d, 3).tolist()
    rec["state"] = {
        "identity": [float(x) for x in rig.w_id],
        "identity_frames": state.identity_frames,
        "identity_done": state.identity_done,
    }
    if res.status == TRACKED and state.eye_history:  # the blink reading's history, exact
        rec["state"]["eye_readings"] = [
            None if not np.isfinite(c) else float(c) for c in state.eye_history[-1]
        ]
    en = state.identity_energy
    if en is not None:  # only while the identity adapts; exact floats, for a faithful resume
        rec["state"]["identity_energy"] = {
            "H": en.H.tolist(),
            "b": en.b.tolist(),
            "frames": en.frames,
        }
    return rec


def _tracked_2d(res) -> list | None:
    return None if res.tracked_2d is None else np.asarray(res.tracked_2d).tolist()


def tracks_twice(cfg: Config) -> bool:
    """Whether ``cfg`` tracks a recording twice (``tracker.second_pass`` with the identity
    adapting): a first pass, then again from the first frame with its final identity fixed."""
    return cfg.tracker.second_pass and cfg.identity.enabled


def with_identity_fixed(cfg: Config) -> Config:
    """``cfg`` for the second pass: the identity no longer adapts."""
    return dataclasses.replace(cfg, identity=dataclasses.replace(cfg.identity, enabled=False))


def subject_rig(model: fm.FaceModel, w_id) -> SubjectRig:
    """The tracker's rig for identity weights ``w_id`` (None: the mean face), built the way the
    identity step builds it (:meth:`SubjectRig.with_identity`), so that a resumed track's rig
    is the very same floats as the uninterrupted track's."""
    rig = SubjectRig(model)
    return rig if w_id is None else rig.with_identity(np.asarray(w_id, np.float32))


def _restore_state(model: fm.FaceModel, recs: list[dict], eye_window: int = 45) -> TrackState:
    last = recs[-1]
    eyes = []  # the track's last frames' eye readings (tracker.blink_window of them)
    for r in reversed(recs):
        c = r.get("state", {}).get("eye_readings")  # older tracks' "eye_contrast": not these
        if r["status"] != TRACKED or c is None or len(eyes) >= eye_window:
            break
        eyes.append(tuple(float("nan") if x is None else float(x) for x in c))
    rig = subject_rig(model, last["state"]["identity"])
    hist = []
    for r in reversed(recs[-2:]):
        if r["status"] != TRACKED:
            break
        hist.append(
            FaceParams(np.asarray(r["R"]), np.asarray(r["T"]), np.asarray(r["e"], np.float32))
        )
    last_p = last_l = None
    if last["status"] == TRACKED:
        last_l = np.asarray(last["tracked_2d"]) if last.get("tracked_2d") else None
        D = np.asarray(last["D"]) if last.get("D") is not None else None
        last_p = FaceParams(
            np.asarray(last["R"]), np.asarray(last["T"]), np.asarray(last["e"], np.float32), D
        )
    run_length = 0
    for r in reversed(recs):
        if r["status"] != TRACKED:
            break
        run_length += 1
    en = last["state"].get("identity_energy")
    energy = (
        IdentityEnergy(np.asarray(en["H"]), np.asarray(en["b"]), int(en["frames"])) if en else None
    )
    return TrackState(
        rig,
        tuple(hist),
        last_p,
        last["state"]["identity_frames"],
        last["state"]["identity_done"],
        energy,
        run_length,
        last_l,
        tuple(reversed(eyes)),
    )


def _read_partial(path: Path, fingerprint: str) -> list[dict]:
    if not path.is_file():
        return []
    lines = path.read_text().splitlines()
    try:
        head = json.loads(lines[0])
    except (json.JSONDecodeError, IndexError):
        return []
    if head.get("fingerprint") != fingerprint:
        log.warning("%s belongs to another run (other settings or recording); starting over", path)
        return []
    recs = []
    for ln in lines[1:]:
        try:
            recs.append(json.loads(ln))
        except json.JSONDecodeError:
            break  # a torn last line from an interruption
    # Keep the contiguous prefix 0..k.
    out = []
    for k, r in enumerate(recs):
        if r.get("index") != k:
            break
        out.append(r)
    return out


def _observe(observer, fr, r: dict, res, B: fm.Blendshapes, fit: fm.Blendshapes | None) -> None:
    """Feed the observer a frame: its inputs, then the tracking result (with the fitted mesh
    from the subject's blendshapes ``B``, and the cloud and ICP pairs when the result is at
    hand, not when re-logged from a record). ``fr`` is None where the observer logs no images
    for the frame; the mesh and the pairs are made only for frames it logs 3D for."""
    if fr is not None:
        observer.frame_inputs(r["index"], r["time_s"], fr.color, fr.depth_m)
    verts = cloud = icp = None
    if r["status"] == TRACKED and observer.logs_3d(r["index"]):
        e = np.asarray(r["e"], np.float32)
        verts = B.blend(e)
        if res is not None and res.cloud is not None and not res.cloud.empty:
            cloud = (res.cloud.points, res.cloud.normals)
            if fit is not None and res.pairs is not None and len(res.pairs.rows):
                R, T = np.asarray(r["R"]), np.asarray(r["T"])
                model_pts = fit.blend_rows(e, res.pairs.rows) @ R.T + T
                icp = (model_pts, res.pairs.d)
    observer.tracked(r["index"], r["time_s"], r, verts, cloud, icp)


def _relog(observer, rec, model: fm.FaceModel, records: list[dict], identity=None) -> None:
    """Feed the observer frames finished by an earlier run, from their records (the identity
    of each record's state, or ``identity`` for a finished track's records)."""
    observer.static(rec[0].camera, model.expression_names, model.render_triangles)
    key, B = None, None
    for r in records:
        w = identity if identity is not None else r["state"]["identity"]
        if w != key:  # the identity changes only while it adapts
            key, B = w, model.blendshapes(np.asarray(w, np.float32))
        i = r["index"]
        _observe(observer, rec[i] if observer.logs_images(i) else None, r, None, B, None)


def run_recording(
    recording: str | Path,
    out: str | Path,
    cfg: Config,
    regressor_path: str = "",
    progress: bool = True,
    observer=None,
    regressor=None,
) -> RunSummary:
    """Track a recording into ``out`` (see the module docstring), resuming when possible.

    The regressor (for ``tracker.landmarks`` regressor or hybrid) is ``regressor`` when given,
    else the one at ``regressor_path``, else the cached default (trained once if missing).

    ``observer`` (a :class:`pipeline.viz.RerunObserver`) is fed every frame; frames finished
    by an earlier run are fed again from their records, so its recording covers them all.
    """
    recording, out = Path(recording), Path(out)
    rec = open_recording(recording, cfg.recording)
    n = len(rec)
    model = fm.load_face_model(cfg.model, progress=progress)
    if model.is_procedural:
        log.warning(
            "tracking with the PROCEDURAL stand-in face model; results are not "
            "meaningful for real faces. %s",
            fm.ICT_HELP,
        )
    validate(cfg)  # every setting is checked before a long track, not when its stage comes
    reg = None
    if cfg.tracker.landmarks in ("regressor", "hybrid"):
        reg = (
            regressor
            if regressor is not None
            else ensure_regressor(cfg, model, regressor_path, progress)
        )
    from recon.mediapipe_landmarks import landmark_tools

    source, evidence = landmark_tools(cfg.tracker, reg)
    user_cfg, identity = cfg, None
    if tracks_twice(cfg):
        # First pass into OUT/pass1 (the identity adapts, resumable on its own), then this
        # track with its final identity, fixed, from the first frame.
        first = dataclasses.replace(
            cfg, tracker=dataclasses.replace(cfg.tracker, second_pass=False)
        )
        log.info("first pass (the identity adapts) into %s", out / "pass1")
        run_recording(recording, out / "pass1", first, regressor_path, progress, None, reg)
        identity = json.loads((out / "pass1" / "track.json").read_text())["identity"]
        cfg = with_identity_fixed(cfg)
        log.info("second pass with the first pass's identity, fixed")
    fp = _fingerprint(
        recording, n, cfg, regressor_key(model, cfg), identity, content_signature(rec)
    )
    out.mkdir(parents=True, exist_ok=True)
    final = out / "track.json"
    if final.is_file():
        try:
            done = json.loads(final.read_text())
            if done.get("run", {}).get("fingerprint") == fp:
                log.info("%s is already complete for these settings", final)
                if observer is not None:
                    _relog(observer, rec, model, done["frames"], done["identity"])
                    observer.expression_smoothed(done["frames"], model.expression_names)
                r = done["run"]
                return RunSummary(out, n, r["tracked"], r["lost"], r["no_face"], 0, 0.0)
        except json.JSONDecodeError:
            pass
    partial = out / "track.partial.jsonl"
    recs = _read_partial(partial, fp)
    if not recs:  # a resumed track passed it when it began
        from pipeline.checks import check_depth_scale

        check_depth_scale(rec, cfg.recording.check_depth_scale)
    save_config(user_cfg, out / "config.yaml")
    if recs:
        state = _restore_state(model, recs, cfg.tracker.blink_window)
    else:
        state = TrackState(subject_rig(model, identity))
    if recs:
        log.info("resuming %s after frame %d of %d", out, len(recs) - 1, n)
    if observer is not None:
        _relog(observer, rec, model, recs)
    atomic.write_text(
        partial,
        "".join(
            atomic.dumps(r) + "\n"
            for r in [{"fingerprint": fp, "recording": str(recording)}, *recs]
        ),
    )

    t0 = time.perf_counter()
    processed = 0
    with contextlib.ExitStack() as stack:
        f = stack.enter_context(partial.open("a"))
        stack.enter_context(tracking_threads(cfg.tracker))
        if hasattr(source, "close"):
            stack.callback(source.close)  # its read-ahead thread, also when a run is stopped
        for fr, nxt in tqdm(
            with_next(read_ahead(rec, range(len(recs), n))),
            desc="track",
            unit="frame",
            disable=not progress,
            initial=len(recs),
            total=n,
        ):
            i = fr.index
            has_depth = bool(np.count_nonzero(fr.depth_m) > 0)
            state, res = track_frame(
                state,
                fr.color,
                fr.depth_m if has_depth else None,
                fr.camera,
                reg,
                cfg,
                i,
                source,
                evidence,
                None if nxt is None else nxt.color,
            )
            if not has_depth and res.status == TRACKED:
                res = type(res)(
                    **{**vars(res), "message": "no depth in this frame: tracked from colour only"}
                )
            r = _frame_record(i, fr.timestamp_s, res, has_depth, state.rig, state, fr.name)
            recs.append(r)
            f.write(atomic.dumps(r) + "\n")
            f.flush()
            processed += 1
            if observer is not None:
                r_obs = {**r, "tracked_2d": _tracked_2d(res)}
                _observe(observer, fr, r_obs, res, state.rig.B, state.rig.fit)
    seconds = time.perf_counter() - t0

    counts = {s: sum(1 for r in recs if r["status"] == s) for s in (TRACKED, "lost", NO_FACE)}
    frames_out = []
    smiles = None
    if cfg.tracker.read_smiles:
        log.info("reading the smile from the image (tracker.read_smiles)")
        smiles = track_smiles(
            rec,
            state.rig,
            [
                (np.asarray(r["R"]), np.asarray(r["T"]), np.asarray(r["e"])) if "e" in r else None
                for r in recs
            ],
            [r["status"] for r in recs],
            [r["restarted"] for r in recs],
            model.expression_names,
            cfg.tracker,
        )
    smoothed = finish_expressions(
        [r["time_s"] for r in recs],
        [r["status"] for r in recs],
        [r["restarted"] for r in recs],
        [np.asarray(r["e"]) if "e" in r else None for r in recs],
        [r.get("eyes") for r in recs],
        model.expression_names,
        cfg.tracker,
        smiles,
    )
    for r, e in zip(recs, smoothed, strict=True):
        keep = {k: v for k, v in r.items() if k != "state"}
        if e is not None:
            keep["e_raw"], keep["e"] = r["e"], [float(x) for x in e]
        frames_out.append(keep)
    track = {
        "model": model.name,
        "model_procedural": model.is_procedural,
        "expressions": list(model.expression_names),
        "identity": recs[-1]["state"]["identity"] if recs else [0.0] * model.n_id,
        "frames": frames_out,
        "run": {
            "fingerprint": fp,
            "recording": str(recording),
            "frames": n,
            "tracked": counts[TRACKED],
            "lost": counts["lost"],
            "no_face": counts[NO_FACE],
        },
    }
    atomic.write_json(final, track)
    partial.unlink(missing_ok=True)
    if observer is not None:
        observer.expression_smoothed(frames_out, model.expression_names)
    missing = [r["index"] for r in recs if not r["has_depth"]]
    if missing:
        log.warning(
            "%d frames had no depth and were tracked from colour only: %s",
            len(missing),
            missing[:10],
        )
    not_tracked = [r["index"] for r in recs if r["status"] != TRACKED]
    if not_tracked:
        log.warning(
            "%d of %d frames not tracked (lost or no face): %s%s",
            len(not_tracked),
            n,
            not_tracked[:10],
            "..." if len(not_tracked) > 10 else "",
        )
    return RunSummary(out, n, counts[TRACKED], counts["lost"], counts[NO_FACE], processed, seconds)
