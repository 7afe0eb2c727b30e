"""OUT/viewer.html: written by ``facerecon run``, then loaded in real headless Chromium.

The page is driven by puppeteer-core (web/package.json) from a small node script
(:data:`DRIVER`): it records every console message, page error and request, screenshots the
first and (after pressing End on the scrubber) the last frame, and the sensor view when the
rig has a camera. The assertions are here, on what it recorded.
"""

from __future__ import annotations

import base64
import json
import logging
import os
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pygltflib
import pytest

from pipeline import viewer
from pipeline.cli import main
from pipeline.config import ConfigError, load_config
from pipeline.io import load_ground_truth
from pipeline.report import PERFORMANCE_PLOT
from pipeline.synthesize import write_synthetic_recording

WEB = Path(__file__).resolve().parent.parent / "web"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"

DRIVER = r"""
import { writeFile } from "node:fs/promises";
import { pathToFileURL } from "node:url";
import puppeteer from "puppeteer-core";

const out = process.env.VIEWER_OUT;
const result = { url: pathToFileURL(process.env.VIEWER_HTML).href, console: [], pageErrors: [],
  requests: [], failed: [], shots: [] };
const browser = await puppeteer.launch({
  executablePath: process.env.VIEWER_CHROMIUM,
  headless: true,
  args: ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"],
});
const frame2 = "new Promise((ok) => requestAnimationFrame(() => requestAnimationFrame(ok)))";
try {
  const page = await browser.newPage();
  await page.setViewport({ width: 1280, height: 900, deviceScaleFactor: 1 });
  page.on("console", (m) => result.console.push({ type: m.type(), text: m.text() }));
  page.on("pageerror", (e) => result.pageErrors.push(String(e)));
  page.on("request", (r) => result.requests.push(r.url().slice(0, 100)));
  page.on("requestfailed", (r) =>
    result.failed.push(`${r.url().slice(0, 100)}: ${r.failure()?.errorText}`));
  await page.goto(result.url, { waitUntil: "load", timeout: 60000 });
  await page.waitForFunction("window.viewerState && (viewerState.loaded || viewerState.error)",
    { timeout: 60000 });
  // Do `act`, then wait for a render after it with `pred` true, then two more frames.
  const settle = async (act, pred) => {
    const r0 = await page.evaluate("viewerState.renders");
    await act();
    await page.waitForFunction(`viewerState.renders > ${r0} && (${pred})`, { timeout: 20000 });
    await page.evaluate(frame2);
  };
  const shot = async (name) => {
    await page.screenshot({ path: `${out}/${name}.png` });
    result.shots.push({
      name,
      state: await page.evaluate("JSON.parse(JSON.stringify(viewerState))"),
      readout: await page.$eval("#readout", (el) => el.textContent),
      image: await page.$eval("#color", (el) => el.getBoundingClientRect().toJSON()),
    });
  };
  if (await page.evaluate("viewerState.loaded")) {
    await page.waitForFunction("viewerState.renders > 0", { timeout: 20000 });
    await page.evaluate(frame2);
    await shot("first");
    await page.focus("#scrub");
    await settle(() => page.keyboard.press("End"), "viewerState.frame === viewerState.frames - 1");
    await shot("last");
    if (await page.evaluate("viewerState.sensorCamera")) {
      await settle(() => page.click("#sensor"), "viewerState.sensorView");
      await shot("sensor");
    }
  }
} finally {
  await browser.close();
  await writeFile(`${out}/result.json`, JSON.stringify(result, null, 1));
}
"""
"""Node (ES module, run from web/ so that ``puppeteer-core`` resolves) driving Chromium."""

BACKGROUND_TOL = 12
"""A pixel is the 3D view's background when every channel is within this of it, 0-255."""


def _ensure_bundle() -> None:
    """Build web/dist/viewer.bundle.js when missing or older than web/viewer.js (as
    scripts/bootstrap.sh does), so that a plain ``pytest`` tests the current source."""
    src, bundle = WEB / "viewer.js", viewer.BUNDLE
    if not bundle.is_file() or src.stat().st_mtime > bundle.stat().st_mtime:
        p = subprocess.run(["npm", "run", "build"], cwd=WEB, capture_output=True, text=True)
        assert p.returncode == 0, f"cd web && npm run build failed:\n{p.stdout}\n{p.stderr}"


@pytest.fixture(scope="module")
def run_out(tmp_path_factory, proc_model, tiny_regressor_file) -> tuple[Path, Path]:
    """(recording, OUT) of ``facerecon run`` on 8 synthetic frames of the procedural head,
    with the default export (so OUT/viewer.html too)."""
    _ensure_bundle()
    root = tmp_path_factory.mktemp("viewer")
    rec = root / "rec"
    cfg = load_config(
        overrides=[
            "synth.frames=8",
            "synth.distance_m=1.2",
            "synth.seed=21",
            "synth.max_yaw_deg=25",
            "synth.max_pitch_deg=8",
        ]
    )
    write_synthetic_recording(rec, proc_model, cfg, progress=False)
    out = root / "out"
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("FACERECON_ICT_DIR", raising=False)  # the procedural head, as recorded
        rc = main(
            [
                "run",
                str(rec),
                "--out",
                str(out),
                "--regressor",
                str(tiny_regressor_file),
                "--no-rrd",
                "--set",
                "model.n_identity=5",
                "--set",
                "tracker.landmarks=regressor",
                # The procedural head is no face to the face mesh (see test_run.test_cli_run).
                "--set",
                "tracker.evidence=none",
                "--set",
                "mesh.enabled=false",
                "-q",
            ]
        )
    assert rc == 0
    return rec, out


@pytest.fixture(scope="module")
def browser_run(run_out, tmp_path_factory) -> tuple[dict, Path]:
    """What Chromium saw of OUT/viewer.html: (result.json, folder of its screenshots)."""
    shots = tmp_path_factory.mktemp("shots")
    env = {
        **os.environ,
        "VIEWER_HTML": str(run_out[1] / "viewer.html"),
        "VIEWER_OUT": str(shots),
        "VIEWER_CHROMIUM": CHROMIUM,
    }
    p = subprocess.run(
        ["node", "--input-type=module", "-"],
        input=DRIVER,
        text=True,
        cwd=WEB,
        env=env,
        capture_output=True,
        timeout=240,
    )
    assert p.returncode == 0, f"the Chromium driver failed:\n{p.stdout}\n{p.stderr}"
    return json.loads((shots / "result.json").read_text()), shots


def _shot(browser_run, name: str) -> tuple[dict, np.ndarray]:
    result, shots = browser_run
    entry = next(s for s in result["shots"] if s["name"] == name)
    img = cv2.imread(str(shots / f"{name}.png"))[:, :, ::-1]  # RGB
    return entry, img


def _crop(img: np.ndarray, rect: dict, inset: int = 0) -> np.ndarray:
    """The pixels of a page rectangle (CSS px; the screenshots are at 1 px per CSS px)."""
    r = [int(round(rect[k])) for k in ("left", "top", "right", "bottom")]
    return img[max(r[1] + inset, 0) : r[3] - inset, max(r[0] + inset, 0) : r[2] - inset]


def _foreground(img: np.ndarray, background: str) -> np.ndarray:
    bg = np.array([int(background[i : i + 2], 16) for i in (1, 3, 5)])
    return np.abs(img.astype(int) - bg).max(axis=2) > BACKGROUND_TOL


def test_run_writes_a_self_contained_viewer(run_out):
    rec, out = run_out
    page = (out / "viewer.html").read_text()
    assert "default-src 'none'" in page  # the CSP: no network at all
    assert "<script src" not in page and "<link rel='stylesheet'" not in page
    assert "@font-face" not in page
    data = json.loads(page.split("id='viewer-data'>", 1)[1].split("</script>", 1)[0])
    track = json.loads((out / "track.json").read_text())
    assert data["index"] == [f["index"] for f in track["frames"]]
    assert data["status"] == "".join(f["status"][0] for f in track["frames"])
    assert data["images"]["positions"] == list(range(8)) and len(data["images"]["jpeg"]) == 8
    jpeg = np.frombuffer(base64.b64decode(data["images"]["jpeg"][0]), np.uint8)
    assert cv2.imdecode(jpeg, cv2.IMREAD_COLOR).shape == (180, 240, 3)  # 640x480 to 240 wide
    names = [c["name"] for c in data["curves"]]
    assert names == [n for n in PERFORMANCE_PLOT if n in track["expressions"]] and names
    assert all(c["true"] is not None and len(c["true"]) == 8 for c in data["curves"])


def test_chromium_loads_the_rig_without_errors_or_requests(run_out, browser_run):
    result, _ = browser_run
    _, out = run_out
    assert not result["pageErrors"], result["pageErrors"]
    errors = [m for m in result["console"] if m["type"] in ("error", "assert")]
    assert not errors, errors
    assert not result["failed"], result["failed"]
    # Nothing but the file itself; the colour frames are data: URLs inside it.
    others = [u for u in result["requests"] if u != result["url"] and not u.startswith("data:")]
    assert result["requests"][0] == result["url"] and not others, others
    state = result["shots"][0]["state"]
    assert state["loaded"] and state["error"] is None
    g = pygltflib.GLTF2().load(str(out / "rig.glb"))
    assert state["morphTargets"] == len(g.meshes[0].primitives[0].targets) > 0
    times = json.loads((out / "track.json").read_text())["frames"]
    assert state["frames"] == len(times) == 8
    t_last = viewer._frame_times(times, 30.0)[-1]
    assert state["duration"] == pytest.approx(t_last, abs=1e-4) and state["duration"] > 0
    assert state["sensorCamera"] == bool(g.cameras)


def test_screenshot_shows_the_head_where_its_box_projects(browser_run):
    entry, img = _shot(browser_run, "first")
    state = entry["state"]
    view = _crop(img, state["canvasRect"])
    fg = _foreground(view, state["background"])
    box, canvas = state["bboxRect"], state["canvasRect"]
    # The orbit camera frames the head: its box is centred in the view and fits in it.
    cx, cy = (box["left"] + box["right"]) / 2, (box["top"] + box["bottom"]) / 2
    w, h = canvas["right"] - canvas["left"], canvas["bottom"] - canvas["top"]
    assert abs(cx - (canvas["left"] + w / 2)) < 0.05 * w
    assert abs(cy - (canvas["top"] + h / 2)) < 0.05 * h
    assert box["left"] > canvas["left"] and box["right"] < canvas["right"]
    bg = state["background"]
    # The head fills much of its box (its own colours, baked from the fused mesh, include dark
    # ones near the background's: 0.29 here; without the head, 0).
    assert _foreground(_crop(img, box), bg).mean() > 0.25
    centre = {"left": cx - 3, "top": cy - 3, "right": cx + 3, "bottom": cy + 3}
    assert _foreground(_crop(img, centre), bg).all()
    outside = fg.sum() - _foreground(_crop(img, box, -2), bg).sum()
    assert outside <= 0.002 * fg.size  # nothing drawn outside the head's box
    assert 0.02 < fg.mean() < 0.6  # a head, not an empty or a filled view
    # Lit: unlit, the head would be black on the dark background (its baked colours are those
    # of the synthetic subject's dark skin: about 50 lit).
    assert view[fg].mean() > 35
    assert abs(entry["image"]["width"] / entry["image"]["height"] - 640 / 480) < 0.01


def test_scrubbing_moves_the_head_and_the_colour_frame(run_out, browser_run):
    first, img0 = _shot(browser_run, "first")
    last, img1 = _shot(browser_run, "last")
    assert first["state"]["frame"] == 0 and last["state"]["frame"] == 7
    assert first["readout"].startswith("frame 0 (1 of 8), 0.000 s")
    assert last["readout"].startswith("frame 7 (8 of 8)") and last["readout"] != first["readout"]
    assert last["state"]["time"] > 0
    status = [f["status"] for f in json.loads((run_out[1] / "track.json").read_text())["frames"]]
    assert first["readout"].endswith(status[0].replace("_", " "))
    assert last["readout"].endswith(status[7].replace("_", " "))
    view, image = first["state"]["canvasRect"], first["image"]
    moved = np.abs(_crop(img0, view).astype(int) - _crop(img1, view).astype(int)).max(axis=2)
    assert (moved > 24).mean() > 0.005  # the head turned between frame 0 and 7
    colour = np.abs(_crop(img0, image).astype(int) - _crop(img1, image).astype(int))
    assert colour.mean() > 1.0  # another colour frame


def test_sensor_view_puts_the_head_where_the_recording_has_it(run_out, browser_run):
    rec, out = run_out
    assert pygltflib.GLTF2().load(str(out / "rig.glb")).cameras  # the colour camera, "sensor"
    entry, img = _shot(browser_run, "sensor")
    state = entry["state"]
    assert state["sensorView"] and state["frame"] == 7
    canvas = state["canvasRect"]
    fg = _foreground(_crop(img, canvas), state["background"])
    assert 0.002 < fg.mean() < 0.3  # a head as small as in the recording
    assert _foreground(_crop(img, state["bboxRect"]), state["background"]).mean() > 0.2
    # Seen through the sensor, the head covers the recording's true landmarks of that frame.
    l68 = load_ground_truth(rec).landmarks_2d[7]  # (68, 2) pixels of the 640x480 frame
    scale = (canvas["right"] - canvas["left"]) / 640
    rows, cols = np.nonzero(fg)
    centroid = np.array([cols.mean(), rows.mean()]) / scale
    assert np.linalg.norm(centroid - l68.mean(axis=0)) < 25  # pixels of the recording
    px = np.round(l68[[30, 33, 8]] * scale).astype(int)  # nose tip, under the nose, chin
    assert fg[px[:, 1], px[:, 0]].all()


def test_missing_rig_or_bundle_warns_and_writes_nothing(run_out, tmp_path, caplog, monkeypatch):
    rec, out = run_out
    cfg = load_config()
    (tmp_path / "track.json").write_bytes((out / "track.json").read_bytes())
    with caplog.at_level(logging.WARNING, logger="pipeline.viewer"):
        assert viewer.write_viewer(rec, tmp_path, cfg) is None
    assert "rig.glb is missing" in caplog.text and "export.rig=true" in caplog.text
    assert not (tmp_path / "viewer.html").exists()
    (tmp_path / "rig.glb").write_bytes((out / "rig.glb").read_bytes())
    monkeypatch.setattr(viewer, "BUNDLE", tmp_path / "dist" / "viewer.bundle.js")
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="pipeline.viewer"):
        assert viewer.write_viewer(rec, tmp_path, cfg) is None
    assert "has not been built" in caplog.text and "make setup" in caplog.text
    assert not (tmp_path / "viewer.html").exists() and not list(tmp_path.glob(".viewer*"))


def test_bad_input_is_a_clear_error(run_out, tmp_path):
    rec, out = run_out
    cfg = load_config()
    with pytest.raises(FileNotFoundError, match="track.json is missing"):
        viewer.write_viewer(rec, tmp_path, cfg)
    (tmp_path / "track.json").write_text("{")
    with pytest.raises(ValueError, match="not valid JSON"):
        viewer.write_viewer(rec, tmp_path, cfg)
    track = json.loads((out / "track.json").read_text())
    (tmp_path / "track.json").write_text(json.dumps(track))
    (tmp_path / "rig.glb").write_bytes(b"not a glb")
    with pytest.raises(ValueError, match="not a glTF binary"):
        viewer.write_viewer(rec, tmp_path, cfg)
    (tmp_path / "rig.glb").write_bytes((out / "rig.glb").read_bytes())
    track["frames"].append({**track["frames"][-1], "index": 99})
    (tmp_path / "track.json").write_text(json.dumps(track))
    with pytest.raises(ValueError, match="has frame 99 but .* has 8 frames"):
        viewer.write_viewer(rec, tmp_path, cfg)
    # The page's limits are refused when the settings load, before any work.
    with pytest.raises(ConfigError, match="export.viewer_max_images must be a number above 0"):
        load_config(overrides=["export.viewer_max_images=0"])
    assert not (tmp_path / "viewer.html").exists()


def test_long_recordings_keep_every_kth_image(run_out, tmp_path):
    rec, out = run_out
    for name in ("track.json", "rig.glb"):
        (tmp_path / name).write_bytes((out / name).read_bytes())
    cfg = load_config(overrides=["export.viewer_max_images=3"])
    page = viewer.write_viewer(rec, tmp_path, cfg).read_text()
    data = json.loads(page.split("id='viewer-data'>", 1)[1].split("</script>", 1)[0])
    assert data["images"]["every"] == 3 and data["images"]["positions"] == [0, 3, 6]
    assert viewer._image_positions(108_000, 600) == (180, list(range(0, 108_000, 180)))


def test_colour_frames_keep_their_colours():
    """The recording's RGB frames are embedded as they look: red stays red."""
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[..., 0] = 255  # red
    jpg = base64.b64decode(viewer._jpeg_b64(rgb, 32))
    bgr = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
    assert bgr.shape[:2] == (24, 32)
    assert bgr[..., 2].mean() > 240 and bgr[..., 0].mean() < 15
