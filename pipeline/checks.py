"""Recording checks: what a recording holds, and whether its depth is in the unit it claims.

``facerecon check RECORDING`` prints :func:`inspect_recording`'s report; ``facerecon run`` runs
the depth-scale check (:func:`depth_scale_problem`) before it tracks, so depth in the wrong unit
is a message naming the setting, not a track that finds no face.

The depth scale is checked against the face: a detected face's eye centres lie a known distance
apart (adults: 54-74 mm, :data:`EYE_DISTANCE_M`), so the detection's eye distance in pixels and
the depth at the face give the eye distance in metres, ``px * z / fx``. Depth ten times too large
makes the eyes 0.6 m apart; ten times too small, 6 mm. A head turned away shortens the seen
distance, so the verdict takes the median over several frames and allows a factor of
:data:`SCALE_TOLERANCE` either way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pipeline.io import Frame, Recording, RecordingError, gap_text

EYE_DISTANCE_M = 0.063
"""Distance between the eye centres of an adult face, metres (the mean; 54-74 mm)."""
SCALE_TOLERANCE = 2.5
"""The face-implied eye distance may be this factor off :data:`EYE_DISTANCE_M` either way."""
SAMPLE_FRAMES = 5
"""Frames the checks look at, spread over the recording."""


@dataclass
class FaceScale:
    """One frame's face-based depth check."""

    frame: int
    eye_px: float
    depth_m: float
    eye_distance_m: float


@dataclass
class RecordingReport:
    """What :func:`inspect_recording` found."""

    path: str
    kind: str
    frames: int
    width: int
    height: int
    camera: dict
    times_s: tuple[float, float]
    fps: float
    first_file: str
    last_file: str
    gaps: list[int]
    depth_valid_pct: float
    depth_range_m: tuple[float, float]
    depth_unit: str
    faces: list[FaceScale] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        """The report as printed by ``facerecon check``."""
        c = self.camera
        out = [
            f"recording: {self.path} ({self.kind})",
            f"frames: {self.frames} ({self.first_file} .. {self.last_file})",
            f"size: {self.width}x{self.height}",
            f"intrinsics: fx {c['fx']:.2f}, fy {c['fy']:.2f}, cx {c['cx']:.2f}, cy {c['cy']:.2f}",
            f"timestamps: {self.times_s[0]:.6f} .. {self.times_s[1]:.6f} s "
            f"({self.fps:.2f} frames/s), increasing",
            f"numbering gaps: {gap_text(self.gaps) if self.gaps else 'none'}",
            f"depth ({self.depth_unit}): {self.depth_valid_pct:.0f} % of the pixels measured "
            f"in the sampled frames, {self.depth_range_m[0]:.3f} .. {self.depth_range_m[1]:.3f} m "
            "(1st-99th percentile)",
        ]
        if self.faces:
            for f in self.faces:
                out.append(
                    f"face in frame {f.frame}: eyes {f.eye_px:.1f} px apart at {f.depth_m:.3f} m "
                    f"-> {1000 * f.eye_distance_m:.0f} mm (a person's: 54-74 mm)"
                )
        else:
            out.append("face: none found in the sampled frames (the depth unit is not checked)")
        out += [f"PROBLEM: {p}" for p in self.problems] or ["no problems found"]
        return out


def _samples(n: int, k: int = SAMPLE_FRAMES) -> list[int]:
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, min(k, n))})


def _depth_setting(rec: Recording) -> tuple[str | None, float, str]:
    """(the setting that gives this recording's depth unit, None for a bag's own; its value in
    units per metre; that in words)."""
    if rec.kind == "realsense-bag":
        return None, rec.depth_scale, f"{rec.depth_scale:g} units per metre (from the bag)"
    key = "recording.tum_depth_scale" if rec.kind == "tum" else "recording.depth_scale"
    value = rec.cfg.tum_depth_scale if rec.kind == "tum" else rec.cfg.depth_scale
    return key, value, f"{value:g} units per metre ({key})"


def face_scales(frames: list[Frame], detector=None) -> list[FaceScale]:
    """The face-based depth check on ``frames``: one entry per frame with a detected face and
    depth on it."""
    from recon.face_mesh import FaceDetector

    det = detector or FaceDetector()
    out = []
    for fr in frames:
        found = det.detect(fr.color)
        if not found:
            continue
        d = found[0]
        x0, y0, x1, y1 = d.box
        w, h = x1 - x0, y1 - y0
        ys = slice(max(int(y0 + 0.25 * h), 0), max(int(y1 - 0.25 * h), 1))
        xs = slice(max(int(x0 + 0.25 * w), 0), max(int(x1 - 0.25 * w), 1))
        z = fr.depth_m[ys, xs]
        z = z[z > 0]
        if z.size < 10:
            continue
        zm = float(np.median(z))
        eye_px = float(np.linalg.norm(d.eyes[1] - d.eyes[0]))
        out.append(FaceScale(fr.index, eye_px, zm, eye_px * zm / fr.camera.fx))
    return out


def depth_scale_problem(rec: Recording, faces: list[FaceScale]) -> str | None:
    """A message naming the depth-unit setting when the faces say the depth is in another
    unit, or None (no face, or the depth agrees)."""
    if not faces:
        return None
    ratio = float(np.median([f.eye_distance_m for f in faces])) / EYE_DISTANCE_M
    if 1 / SCALE_TOLERANCE <= ratio <= SCALE_TOLERANCE:
        return None
    f = faces[len(faces) // 2]
    key, value, now = _depth_setting(rec)
    # Units differ by powers of ten (m, cm, mm, 0.1 mm); a face's own spread is well within 2x.
    p10 = 10.0 ** round(math.log10(ratio))
    factor = p10 if abs(math.log10(ratio / p10)) < 0.3 else ratio
    how = "large" if ratio > 1 else "small"
    times = factor if ratio > 1 else 1 / factor
    msg = (
        f"{rec.path}: the depth looks {times:.0f}x too {how}: the face in frame {f.frame} has "
        f"its eyes {f.eye_px:.0f} px apart at a depth of {f.depth_m:.3f} m, which puts them "
        f"{1000 * f.eye_distance_m:.0f} mm apart (a person's are 54-74 mm). The depth is read "
        f"as {now}"
    )
    if key is not None:
        msg += f"; if the files hold another unit, set --set {key}={value * factor:g}"
    else:
        msg += "; the bag's depth does not fit its own scale"
    return msg + " (or --set recording.check_depth_scale=false to track anyway)"


def inspect_recording(rec: Recording, detector=None) -> RecordingReport:
    """Everything ``facerecon check`` prints: frames, size, intrinsics, timestamps, numbering
    gaps, depth coverage and range in the sampled frames, the face-based depth-unit check."""
    n = len(rec)
    idx = _samples(n)
    frames = [rec[i] for i in idx]  # each sampled frame read once; the first and last among them
    vals, valid = [], []
    for fr in frames:
        d = fr.depth_m
        valid.append(float(np.mean(d > 0)))
        if np.any(d > 0):
            vals.append(d[d > 0])
    z = np.concatenate(vals) if vals else np.zeros(1)
    times = np.asarray(rec.timestamps, np.float64)
    span = times[-1] - times[0]
    cam = rec.camera
    faces = face_scales(frames, detector)
    rep = RecordingReport(
        path=str(rec.path),
        kind=rec.kind,
        frames=n,
        width=cam.width,
        height=cam.height,
        camera={"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy},
        times_s=(float(times[0]), float(times[-1])),
        fps=(n - 1) / span if n > 1 and span > 0 else float("nan"),
        first_file=frames[0].name,
        last_file=frames[-1].name,
        gaps=list(getattr(rec, "gaps", [])),
        depth_valid_pct=100.0 * float(np.mean(valid)),
        depth_range_m=(float(np.percentile(z, 1)), float(np.percentile(z, 99))),
        depth_unit=_depth_setting(rec)[2],
        faces=faces,
    )
    if not vals:
        rep.problems.append(
            f"{rec.path}: the sampled frames {idx} hold no depth at all (every pixel 0)"
        )
    problem = depth_scale_problem(rec, faces)
    if problem:
        rep.problems.append(problem)
    return rep


def check_depth_scale(rec: Recording, enabled: bool = True) -> None:
    """Raise :class:`RecordingError` when the faces say the depth is in another unit."""
    if not enabled:
        return
    problem = depth_scale_problem(rec, face_scales([rec[i] for i in _samples(len(rec))]))
    if problem:
        raise RecordingError(problem)
