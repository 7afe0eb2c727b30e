"""``OUT/viewer.html``: one self-contained page that plays the rig with its animation beside the
recording's colour frames, on one timeline.

The page holds everything it shows and fetches nothing (its Content-Security-Policy allows no
network): the three.js viewer bundled from ``web/viewer.js`` (``web/dist/viewer.bundle.js``,
built by ``make setup``), ``OUT/rig.glb`` as base64, a strip of the colour frames downscaled to
JPEG (at most ``export.viewer_max_images``: every k-th frame of a long recording) and the
performance channels' weight curves (:data:`pipeline.report.PERFORMANCE_PLOT`, tracked, and
for a synthetic recording also true) as JSON. The timeline's times are the animation's
(:func:`pipeline.reconstruct._frame_times`), so a frame, its colour image and its pose line up.

Size: the rig's base64 is 4/3 of rig.glb (9.5 MB for ICT-FaceKit, which grows by 240 bytes a
frame of animation with 52 targets), the bundle 0.65 MB, each image 7-15 KB of base64, the times
and curves about 80 bytes a frame (with the truth). The 30-frame demo's page is 13.6 MB; a
one-hour recording at 30 frames/s (108,000 frames, 600 images: one every 6 s) gives about 62 MB,
47 MB of it the rig.
"""

from __future__ import annotations

import base64
import html
import json
import logging
import math
import re
from pathlib import Path

import cv2
import numpy as np

from pipeline.io import load_ground_truth, open_recording
from pipeline.reconstruct import _frame_times
from pipeline.report import PERFORMANCE_PLOT
from recon.atomic import atomic_path

log = logging.getLogger(__name__)

WEB_DIR = Path(__file__).resolve().parent.parent / "web"
BUNDLE = WEB_DIR / "dist" / "viewer.bundle.js"
"""The viewer's script, bundled with three.js (``cd web && npm run build``)."""
SOURCE = WEB_DIR / "viewer.js"

JPEG_QUALITY = 80
"""Quality of the embedded colour frames (OpenCV's 0-100 scale): 5-15 KB at 240 px wide."""

_STATUS_CODE = {"tracked": "t", "lost": "l", "no_face": "n"}

# No network at all: inline script and style, images only from data: and blob: URLs (glTF
# textures are decoded through blob: URLs, fetched as such).
_CSP = (
    "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; "
    "img-src data: blob:; connect-src data: blob:"
)

_STYLE = """
body{font-family:sans-serif;margin:16px;max-width:1280px;color:#222}
h1{font-size:18px;margin:0 0 8px}
#views{display:flex;gap:12px}
#views figure{flex:1;margin:0;min-width:0}
#color,#gl{width:100%;aspect-ratio:ASPECT;display:block;background:#1e2227}
figcaption{font-size:12px;margin-top:4px}
#timeline{display:flex;gap:10px;align-items:center;margin:10px 0}
#scrub{flex:1}
#readout{font-variant-numeric:tabular-nums;min-width:22em}
.status-lost,.status-no_face{color:#b00;font-weight:bold}
#curves{width:100%;height:180px;display:block}
#legend{font-size:12px;display:flex;gap:14px;flex-wrap:wrap}
#message{color:#b00;font-weight:bold}
"""


def _json_script(data) -> str:
    """``data`` as JSON that can sit inside ``<script>``: every ``<`` escaped, so no
    ``</script`` or ``<!--`` ends or derails the element."""
    return json.dumps(data, allow_nan=False, separators=(",", ":")).replace("<", "\\u003c")


def _js_script(code: str) -> str:
    """JavaScript that can sit inside ``<script>``: ``</script`` and ``<!--`` escaped (``\\/``
    and ``\\!`` read as ``/`` and ``!`` in a JavaScript string, template or regular
    expression, the only places a minified bundle has them)."""
    return re.sub(r"</(script)", r"<\\/\1", code, flags=re.IGNORECASE).replace("<!--", "<\\!--")


def _read_track(out: Path) -> dict:
    path = out / "track.json"
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} is missing: viewer.html shows a finished run; run "
            f"`facerecon run RECORDING --out {out}` first"
        )
    try:
        track = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON ({exc}); run the same command again") from exc
    if not isinstance(track, dict) or not {"expressions", "frames"} <= set(track):
        raise ValueError(f"{path} has no 'expressions' and 'frames': is it a facerecon track?")
    if not track["frames"]:
        raise ValueError(f"{path} has no frames")
    bad = {f.get("status") for f in track["frames"]} - set(_STATUS_CODE)
    if bad:
        raise ValueError(f"{path}: frame status must be one of {list(_STATUS_CODE)}, got {bad}")
    return track


def _image_positions(n: int, max_images: int) -> tuple[int, list[int]]:
    """Every k-th of ``n`` timeline positions, k the smallest that keeps at most
    ``max_images``: (k, positions)."""
    every = max(1, math.ceil(n / max_images))
    return every, list(range(0, n, every))


def _jpeg_b64(rgb: np.ndarray, width_px: int) -> str:
    """A recording's colour frame (RGB, as :mod:`pipeline.io` gives it), ``width_px`` wide, as
    base64 JPEG."""
    h, w = rgb.shape[:2]
    size = (width_px, max(1, round(h * width_px / w)))
    small = cv2.cvtColor(cv2.resize(rgb, size, interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError(f"a {w}x{h} colour frame could not be encoded as JPEG")
    return base64.b64encode(buf.tobytes()).decode("ascii")


def _curves(recording: Path, track: dict, index: list[int]) -> list[dict]:
    """The performance channels the track has: tracked weights (None where a frame was not
    tracked) and, for a synthetic recording, the true ones."""
    names = list(track["expressions"])
    frames = track["frames"]
    gt = load_ground_truth(recording) if recording.is_dir() else None
    true_names = list(gt.expression_names) if gt is not None else []
    has_truth = gt is not None and len(gt.e) > max(index)
    out = []
    for name in PERFORMANCE_PLOT:
        if name not in names:
            continue
        j = names.index(name)
        tracked = [round(float(f["e"][j]), 4) if f["status"] == "tracked" else None for f in frames]
        true = None
        if has_truth and name in true_names:
            true = np.round(gt.e[index, true_names.index(name)].astype(float), 4).tolist()
        out.append({"name": name, "tracked": tracked, "true": true})
    return out


def write_viewer(recording: str | Path, out: str | Path, cfg) -> Path | None:
    """Write ``OUT/viewer.html`` from ``OUT/track.json``, ``OUT/rig.glb`` and the recording's
    colour frames; return its path.

    Without ``OUT/rig.glb`` (``export.rig`` off) or without the built bundle, log a warning
    saying why and what to do, write nothing and return None. Bad input (no or a broken
    track, a recording that is not the track's, a file that is no GLB, settings out of range)
    raises an error that says what was expected.
    """
    recording, out = Path(recording), Path(out)
    ex = cfg.export
    if ex.viewer_max_images < 1:
        raise ValueError(f"export.viewer_max_images must be at least 1, got {ex.viewer_max_images}")
    if ex.viewer_image_px < 16:
        raise ValueError(f"export.viewer_image_px must be at least 16, got {ex.viewer_image_px}")
    track = _read_track(out)
    rig = out / "rig.glb"
    if not rig.is_file():
        log.warning(
            "no viewer.html: %s is missing (export.rig=false, or no frame was tracked); "
            "run with export.rig=true to get the rig and its viewer",
            rig,
        )
        return None
    if not BUNDLE.is_file():
        log.warning(
            "no viewer.html: its script %s has not been built; run `make setup` (or "
            "`cd web && npm ci && npm run build`), then the same command again",
            BUNDLE,
        )
        return None
    if SOURCE.is_file() and SOURCE.stat().st_mtime > BUNDLE.stat().st_mtime:
        log.warning(
            "%s is older than %s: viewer.html gets the old build; `make setup` rebuilds it",
            BUNDLE,
            SOURCE,
        )
    glb = rig.read_bytes()
    if glb[:4] != b"glTF":
        raise ValueError(f"{rig} is not a glTF binary (no 'glTF' header); run again to rewrite it")

    frames = track["frames"]
    index = [int(f["index"]) for f in frames]
    rec = open_recording(recording, cfg.recording)
    if max(index) >= len(rec):
        raise ValueError(
            f"{out}/track.json has frame {max(index)} but {recording} has {len(rec)} frames: "
            "is this the recording the run was made from?"
        )
    times = _frame_times(frames, ex.fps)
    every, positions = _image_positions(len(frames), ex.viewer_max_images)
    jpeg = [_jpeg_b64(rec.color(index[k]), ex.viewer_image_px) for k in positions]
    data = {
        "aspect": rec.camera.width / rec.camera.height,
        "times": [round(float(t), 6) for t in times],
        "index": index,
        "status": "".join(_STATUS_CODE[f["status"]] for f in frames),
        "curves": _curves(recording, track, index),
        "images": {"every": every, "positions": positions, "jpeg": jpeg},
    }
    title = html.escape(f"facerecon viewer: {recording.name}")
    aspect = f"{rec.camera.width}/{rec.camera.height}"
    head = (
        "<!doctype html><html><head><meta charset='utf-8'>"
        f'<meta http-equiv="Content-Security-Policy" content="{_CSP}">'
        "<link rel='icon' href='data:,'>"
        f"<title>{title}</title><style>{_STYLE.replace('ASPECT', aspect)}</style></head><body>"
        f"<h1>{title}</h1><p id='message' hidden></p>"
        "<div id='views'>"
        "<figure><img id='color' alt='colour frame'><figcaption id='color-caption'></figcaption>"
        "</figure>"
        "<figure><canvas id='gl'></canvas><figcaption><label id='sensor-label'>"
        "<input type='checkbox' id='sensor' disabled> sensor view</label> "
        "(drag to orbit, wheel to zoom)</figcaption></figure>"
        "</div>"
        "<div id='timeline'><button id='play' type='button'>Play</button>"
        "<input id='scrub' type='range' min='0' max='0' step='1' value='0'"
        " aria-label='frame'><span id='readout'></span></div>"
        "<canvas id='curves'></canvas><div id='legend'></div>"
    )
    with atomic_path(out / "viewer.html") as tmp, tmp.open("w", encoding="utf-8") as fh:
        fh.write(head)
        fh.write("<script type='application/json' id='viewer-data'>")
        fh.write(_json_script(data))
        fh.write("</script><script type='application/octet-stream' id='rig-glb'>")
        fh.write(base64.b64encode(glb).decode("ascii"))
        fh.write("</script><script>")
        fh.write(_js_script(BUNDLE.read_text(encoding="utf-8")))
        fh.write("</script></body></html>\n")
    return out / "viewer.html"
