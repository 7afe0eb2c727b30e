"""``OUT/report.html``: a self-contained page to look at a run without installing a viewer.

Curves of the head pose (yaw, pitch, roll in degrees and the translation in millimetres), the
most active expression weights, the per-frame energies and the time per stage over the frames,
with lost / no-face frames shaded; and raw against filtered depth for a few frames. Plots are
inline SVG and images inline PNG, so the file opens anywhere on its own.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

import cv2
import numpy as np

from pipeline.io import open_recording, read_depth
from recon import atomic
from recon.geometry import FRONTAL_R

_COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf"]


def _ypr_deg(R: np.ndarray) -> tuple[float, float, float]:
    """Yaw, pitch, roll (degrees) of the head relative to frontal (model-frame Euler angles)."""
    M = FRONTAL_R.T @ np.asarray(R)  # the head's own rotation, model frame
    yaw = np.degrees(np.arctan2(M[0, 2], M[2, 2]))
    pitch = np.degrees(np.arcsin(np.clip(-M[1, 2], -1.0, 1.0)))
    roll = np.degrees(np.arctan2(M[1, 0], M[1, 1]))
    return float(yaw), float(pitch), float(roll)


def _tick(v: float, span: float) -> str:
    """A tick label with the decimals the axis's span needs (2070.5, not 2.07e+03)."""
    if not np.isfinite(v) or abs(v) >= 1e6 or span <= 0:
        return f"{v:.3g}"
    decimals = int(np.clip(1 - np.floor(np.log10(span)), 0, 6))
    return f"{v:.{decimals}f}"


def svg_plot(
    x: np.ndarray,
    series: dict[str, np.ndarray],
    title: str,
    unit: str,
    bad: np.ndarray | None = None,
    width: int = 900,
    height: int = 220,
) -> str:
    """A line chart as an SVG string; NaN breaks a line; ``bad`` frames are shaded."""
    pad_l, pad_r, pad_t, pad_b = 72, 150, 24, 30
    w, h = width - pad_l - pad_r, height - pad_t - pad_b
    vals = (
        np.concatenate([np.asarray(v, float) for v in series.values()]) if series else np.zeros(1)
    )
    vals = vals[np.isfinite(vals)]
    lo, hi = (float(vals.min()), float(vals.max())) if len(vals) else (0.0, 1.0)
    if hi - lo < 1e-9:
        lo, hi = lo - 1.0, hi + 1.0
    x0, x1 = float(x[0]), float(x[-1]) if len(x) > 1 else float(x[0]) + 1

    def px(xv):
        return pad_l + (xv - x0) / max(x1 - x0, 1e-9) * w

    def py(yv):
        return pad_t + (1 - (yv - lo) / (hi - lo)) * h

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}">']
    out.append(
        f'<text x="{pad_l}" y="16" font-size="13" font-weight="bold">{html.escape(title)}</text>'
    )
    if bad is not None:
        dx = w / max(len(x) - 1, 1)
        for xv in np.asarray(x)[np.asarray(bad, bool)]:
            out.append(
                f'<rect x="{px(xv) - dx / 2:.1f}" y="{pad_t}" width="{max(dx, 1):.1f}" '
                f'height="{h}" fill="#f4b6b6" opacity="0.6"/>'
            )
    out.append(
        f'<rect x="{pad_l}" y="{pad_t}" width="{w}" height="{h}" fill="none" stroke="#999"/>'
    )
    for frac in (0.0, 0.5, 1.0):
        yv = lo + frac * (hi - lo)
        out.append(
            f'<text x="{pad_l - 4}" y="{py(yv) + 4:.1f}" font-size="10" text-anchor="end">'
            f"{_tick(yv, hi - lo)}</text>"
        )
    if unit:  # the axis's unit, turned, left of the tick labels
        yc = pad_t + h / 2
        out.append(
            f'<text x="12" y="{yc:.0f}" font-size="11" text-anchor="middle" '
            f'transform="rotate(-90 12 {yc:.0f})">{html.escape(unit)}</text>'
        )
    out.append(
        f'<text x="{pad_l}" y="{pad_t + h + 13}" font-size="10">{x0:g}</text>'
        f'<text x="{pad_l + w}" y="{pad_t + h + 13}" font-size="10" text-anchor="end">{x1:g}</text>'
        f'<text x="{pad_l + w / 2:.0f}" y="{height - 4}" font-size="10" text-anchor="middle">'
        "frame</text>"
    )
    for k, (name, v) in enumerate(series.items()):
        col = _COLORS[k % len(_COLORS)]
        v = np.asarray(v, float)
        line = f'<polyline fill="none" stroke="{col}" stroke-width="1.4" points="{{}}"/>'
        seg: list[str] = []
        for xv, yv in zip(x, v, strict=True):
            if np.isfinite(yv):
                seg.append(f"{px(xv):.1f},{py(yv):.1f}")
            elif seg:
                out.append(line.format(" ".join(seg)))
                seg = []
        if seg:
            out.append(line.format(" ".join(seg)))
        out.append(
            f'<text x="{pad_l + w + 8}" y="{pad_t + 12 + 14 * k}" font-size="11" fill="{col}">'
            f"{html.escape(name)}</text>"
        )
    out.append("</svg>")
    return "".join(out)


def _png_b64(img: np.ndarray) -> str:
    ok, buf = cv2.imencode(".png", img)
    return base64.b64encode(buf.tobytes()).decode() if ok else ""


def _depth_vis(depth_m: np.ndarray, lo: float, hi: float) -> np.ndarray:
    d = np.clip((depth_m - lo) / max(hi - lo, 1e-6), 0, 1)
    img = cv2.applyColorMap((255 * (1 - d)).astype(np.uint8), cv2.COLORMAP_TURBO)
    img[depth_m <= 0] = 0
    return img


PERFORMANCE_PLOT = ("jawOpen", "mouthSmile_L", "eyeBlink_L", "browInnerUp_L", "browDown_L")
"""The performance channels the report plots (with the truth, for synthetic recordings)."""


def _performance_plot(recording, track: dict, idx, E: np.ndarray, bad) -> list[str]:
    """The performance channels' tracked curves, and for a synthetic recording (``gt/``)
    their true ones: one chart per channel."""
    from pipeline.io import load_ground_truth

    names = list(track["expressions"])
    gt = load_ground_truth(recording) if Path(recording).is_dir() else None
    true_names = list(gt.expression_names) if gt is not None else []
    out = []
    for name in PERFORMANCE_PLOT:
        if name not in names:
            continue
        series = {"tracked": E[:, names.index(name)]}
        if name in true_names and len(gt.e) >= int(np.max(idx, initial=-1)) + 1:
            series["true"] = np.asarray(gt.e[idx.astype(int), true_names.index(name)], float)
        title = f"{name}: tracked" + (" and true" if "true" in series else "")
        out.append(svg_plot(idx, series, title, "weight", bad, height=150))
    return out


STRIP_PX = 128
"""Height of each image of the expression strip, pixels."""


def _render_face(model, B, e: np.ndarray) -> np.ndarray:
    """The subject's face (blendshapes ``B`` of ``model``) with weights ``e``, frontal,
    grey-shaded: (STRIP_PX, STRIP_PX, 3)."""
    from recon.camera import PinholeCamera
    from recon.render import render_mesh

    V = B.blend(np.asarray(e, np.float32)).astype(np.float64)
    lm = V[model.landmark_idx]
    c = lm.mean(axis=0)
    half = 0.75 * float(np.ptp(lm[:, :2], axis=0).max())  # as the colour crop frames the face
    near = np.all(np.abs(V[:, :2] - c[:2]) < 1.2 * half, axis=1)
    tri = model.render_triangles[near[model.render_triangles].all(axis=1)]
    f = STRIP_PX * 0.5 * 0.6 / max(half, 1e-6)  # the crop's half-width at 0.6 m
    cam = PinholeCamera(f, f, STRIP_PX / 2, STRIP_PX / 2, STRIP_PX, STRIP_PX)
    # Model frame (x left of the subject, y up, z towards the viewer) to the camera frame.
    flip = np.diag([1.0, -1.0, -1.0])
    Vc = (V - c) @ flip.T + np.array([0.0, 0.0, 0.6])
    r = render_mesh(Vc, tri, cam)
    light = np.array([0.3, -0.4, -1.0]) / np.linalg.norm([0.3, -0.4, -1.0])
    shade = np.clip(r.normal_cam @ light, 0.0, 1.0)
    img = np.where(r.tri_id >= 0, 60 + 190 * shade, 255).astype(np.uint8)
    return np.repeat(img[:, :, None], 3, axis=2)


def _face_crop(color: np.ndarray, l68: np.ndarray) -> np.ndarray:
    """The colour frame around the face's landmarks, (STRIP_PX, STRIP_PX, 3)."""
    c = l68.mean(axis=0)
    half = max(0.75 * float(np.ptp(l68, axis=0).max()), 8.0)
    x0, y0 = int(round(c[0] - half)), int(round(c[1] - half))
    size = int(round(2 * half))
    pad = np.zeros((size, size, 3), np.uint8)
    H, W = color.shape[:2]
    xs, ys = max(x0, 0), max(y0, 0)
    xe, ye = min(x0 + size, W), min(y0 + size, H)
    if xe > xs and ye > ys:
        pad[ys - y0 : ye - y0, xs - x0 : xe - x0] = color[ys:ye, xs:xe]
    return cv2.resize(pad, (STRIP_PX, STRIP_PX), interpolation=cv2.INTER_LINEAR)


def expression_strip(recording, track: dict, model, n: int = 6) -> str:
    """HTML: for ``n`` tracked frames across the recording, the colour crop of the face, the
    subject's rig with the tracked weights and, for a synthetic recording, with the true
    ones; empty without tracked frames or when the track's model is not ``model``."""
    from pipeline.io import load_ground_truth

    frames = [f for f in track["frames"] if f["status"] == "tracked"]
    if not frames or list(track["expressions"]) != list(model.expression_names):
        return ""
    rec = open_recording(recording)
    gt = load_ground_truth(recording) if Path(recording).is_dir() else None
    true_ok = gt is not None and list(gt.expression_names) == list(model.expression_names)
    from recon.fitting import SubjectRig

    B = SubjectRig(model, np.asarray(track["identity"], np.float32)).B  # once for the strip
    picks = sorted({int(k) for k in np.linspace(0, len(frames) - 1, min(n, len(frames)))})
    cells = []
    for k in picks:
        f = frames[k]
        i = int(f["index"])
        crop = _face_crop(rec.color(i), np.asarray(f["landmarks_2d"], float))
        imgs = [cv2.cvtColor(crop, cv2.COLOR_RGB2BGR)]  # the recording's RGB, OpenCV's BGR
        imgs.append(_render_face(model, B, f["e"]))
        if true_ok:
            imgs.append(_render_face(model, B, gt.e[i]))
        cells.append(
            f'<figure><img src="data:image/png;base64,{_png_b64(np.vstack(imgs))}"/>'
            f"<figcaption>frame {i}</figcaption></figure>"
        )
    rows = "colour, the rig with the tracked weights" + (", with the true ones" if true_ok else "")
    return (
        f"<h2>Expressions</h2><p>Top to bottom: {rows}.</p>"
        f'<div style="display:flex;gap:6px;flex-wrap:wrap">{"".join(cells)}</div>'
    )


def _timing_plot(frames: list[dict], idx: np.ndarray, stages: list[str], bad) -> str:
    """Time per stage, without the first timed frame (the start-up: compiling the tracker's
    numba code, loading the networks), whose times are given in the title instead."""
    ms = {s: np.array([f.get("timing_ms", {}).get(s, np.nan) for f in frames]) for s in stages}
    timed = [i for i, f in enumerate(frames) if f.get("timing_ms")]
    title = "Time per stage"
    if timed:
        first = timed[0]
        total = sum(v[first] for v in ms.values() if np.isfinite(v[first]))
        title += f" (frame {frames[first]['index']}, the start-up, took {total:.0f} ms: not shown)"
        for v in ms.values():
            v[first] = np.nan
    return svg_plot(idx, ms, title, "ms", bad)


def write_report(
    recording: str | Path, out: str | Path, n_depth_frames: int = 3, model=None
) -> Path:
    """Write ``OUT/report.html`` from ``OUT/track.json`` (and the filtered depth, if any);
    with the face ``model``, also the expression strip (:func:`expression_strip`)."""
    out = Path(out)
    track = json.loads((out / "track.json").read_text())
    frames = track["frames"]
    idx = np.array([f["index"] for f in frames], float)
    ok = np.array([f["status"] == "tracked" for f in frames])

    def col(fn):
        return np.array([fn(f) if f["status"] == "tracked" else np.nan for f in frames], float)

    ypr = np.array(
        [_ypr_deg(f["R"]) if f["status"] == "tracked" else (np.nan,) * 3 for f in frames]
    )
    T = np.array([f["T"] if f["status"] == "tracked" else (np.nan,) * 3 for f in frames]) * 1000.0
    E = np.array(
        [
            f["e"] if f["status"] == "tracked" else [np.nan] * len(track["expressions"])
            for f in frames
        ]
    )
    active = np.argsort(-np.nan_to_num(np.nanmax(E, axis=0) if ok.any() else np.zeros(E.shape[1])))[
        :8
    ]
    stages = sorted({k for f in frames for k in f.get("timing_ms", {})})
    perf = _performance_plot(recording, track, idx, E, ~ok)
    parts = [
        svg_plot(
            idx,
            {"yaw": ypr[:, 0], "pitch": ypr[:, 1], "roll": ypr[:, 2]},
            "Head rotation",
            "deg",
            ~ok,
        ),
        *[
            svg_plot(
                idx,
                {axis: T[:, k]},
                f"Head translation {axis} (colour camera)",
                "mm",
                ~ok,
                height=140,
            )
            for k, axis in enumerate("xyz")
        ],
        svg_plot(
            idx,
            {track["expressions"][j]: E[:, j] for j in active},
            "Expression weights (the 8 most active)",
            "weight",
            ~ok,
        ),
        *perf,
        svg_plot(
            idx,
            {
                "E2D after (px^2)": col(lambda f: f["energies"]["after"]["e2d"]),
                "E3D after (mm^2)": col(lambda f: f["energies"]["after"]["e3d"]),
                "landmark fit RMSE (px)": col(lambda f: f.get("fit_rmse_px", np.nan)),
            },
            "Energies per frame",
            "",
            ~ok,
        ),
        _timing_plot(frames, idx, stages, ~ok),
    ]
    run = track["run"]
    lost = [f["index"] for f in frames if f["status"] != "tracked"]
    summary = (
        f"<p>{run['frames']} frames: {run['tracked']} tracked, {run['lost']} lost, "
        f"{run['no_face']} without a face. Shaded: frames not tracked"
        + (f" ({', '.join(map(str, lost[:20]))}{' ...' if len(lost) > 20 else ''})" if lost else "")
        + ".</p>"
    )
    depth_html = []
    fdir = out / "depth_filtered"
    tracked = [f["index"] for f in frames if f["status"] == "tracked"]
    if fdir.is_dir() and tracked:
        rec = open_recording(recording)
        picks = [
            tracked[int(k)]
            for k in np.linspace(0, len(tracked) - 1, min(n_depth_frames, len(tracked)))
        ]
        for i in sorted(set(picks)):
            p = fdir / f"{i:06d}.png"
            if not p.is_file():
                continue
            filt = read_depth(p, 1000.0)
            raw = rec[i].depth_m
            m = filt > 0
            rows, cols = np.nonzero(np.abs(filt - raw) > 1e-4)
            if len(rows) == 0:
                continue
            r0, r1 = max(rows.min() - 10, 0), min(rows.max() + 10, raw.shape[0])
            c0, c1 = max(cols.min() - 10, 0), min(cols.max() + 10, raw.shape[1])
            lo, hi = np.percentile(filt[r0:r1, c0:c1][m[r0:r1, c0:c1]], [2, 98])
            crop = (slice(r0, r1), slice(c0, c1))
            pair = np.hstack([_depth_vis(raw[crop], lo, hi), _depth_vis(filt[crop], lo, hi)])
            scale = max(1, int(240 / max(pair.shape[0], 1)))
            pair = cv2.resize(pair, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
            depth_html.append(
                f'<figure><img src="data:image/png;base64,{_png_b64(pair)}"/>'
                f"<figcaption>frame {i}: raw depth (left), face-prior filtered (right)"
                "</figcaption></figure>"
            )
    body = "\n".join(
        [
            f"<h1>facerecon run: {html.escape(str(run['recording']))}</h1>",
            summary,
            *[f"<div>{p}</div>" for p in parts],
            expression_strip(recording, track, model) if model is not None else "",
            "<h2>Depth before and after the face-prior filter</h2>" if depth_html else "",
            *depth_html,
        ]
    )
    page = (
        "<!doctype html><html><head><meta charset='utf-8'><title>facerecon report</title>"
        "<style>body{font-family:sans-serif;margin:20px;max-width:960px}figure{display:inline-block;"
        "margin:6px}figcaption{font-size:12px}</style></head><body>" + body + "</body></html>"
    )
    path = out / "report.html"
    atomic.write_text(path, page)
    return path
