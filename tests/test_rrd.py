"""The rerun recording a run writes (``OUT/run.rrd``), read back with rerun's own reader and
opened in rerun's native viewer: what goes in at which frame and size, how it is chunked, that a
resumed run logs the same frames, and that the blueprint's views show something."""

import glob
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import rerun.chunk as rrc

from pipeline import run as run_mod
from pipeline.cli import main
from pipeline.config import load_config
from pipeline.reconstruct import reconstruct
from pipeline.synthesize import write_synthetic_recording
from pipeline.viz import RerunObserver, pixel_map, scaled_size
from recon import face_model as fm

N_FRAMES = 13
IMAGE_EVERY, EVERY_3D, SCALE = 3, 4, 0.5
# The procedural stand-in head is no face to the face mesh, so the regressor gives the
# landmarks and the evidence checks are off (as in tests/test_run.py).
TRACKING = ["model.n_identity=5", "tracker.landmarks=regressor", "tracker.evidence=none"]
RATES = [
    f"export.rrd_image_every={IMAGE_EVERY}",
    f"export.rrd_3d_every={EVERY_3D}",
    f"export.rrd_image_scale={SCALE}",
]
IMAGES = ("rgb", "depth", "prior", "filtered")
RERUN = Path(sys.executable).with_name("rerun")  # the viewer binary the SDK installs


@pytest.fixture(scope="module", autouse=True)
def _procedural():
    """The procedural stand-in face model (the tiny regressor's), whatever the shell sets."""
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("FACERECON_ICT_DIR", raising=False)
        yield


@pytest.fixture(scope="module")
def recording(tmp_path_factory, proc_model):
    out = tmp_path_factory.mktemp("rrd") / "rec"
    cfg = load_config(
        overrides=[
            f"synth.frames={N_FRAMES}",
            "synth.distance_m=1.2",
            "synth.seed=21",
            "synth.max_yaw_deg=15",
            "synth.max_pitch_deg=8",
        ]
    )
    write_synthetic_recording(out, proc_model, cfg, progress=False)
    return out


@pytest.fixture(scope="module")
def run_out(recording, tmp_path_factory, tiny_regressor_file):
    """``facerecon run`` with images every 3rd frame at half size and 3D every 4th."""
    out = tmp_path_factory.mktemp("rrd_run") / "out"
    sets = [a for s in [*TRACKING, *RATES, "export.report=false"] for a in ("--set", s)]
    args = ["run", str(recording), "--out", str(out), "--regressor", str(tiny_regressor_file)]
    assert main([*args, *sets, "-q"]) == 0
    return out


def _frames_of(path) -> dict:
    """Entity path -> sorted frames logged to it; "static" -> {entity: record batch}."""
    seen: dict = {}
    static: dict = {}
    for ch in rrc.RrdReader(str(path)).store().stream():
        rb = ch.to_record_batch()
        if ch.is_static:
            static[str(ch.entity_path)] = rb
        elif "frame" in rb.schema.names:
            vals = [int(v) for v in rb.column("frame").to_pylist() if v is not None]
            seen.setdefault(str(ch.entity_path), []).extend(vals)
    out = {k: sorted(v) for k, v in seen.items()}
    out["static"] = static
    return out


def _chunks_per_entity(path) -> dict:
    n: dict = {}
    for ch in rrc.RrdReader(str(path)).store().stream():
        n[str(ch.entity_path)] = n.get(str(ch.entity_path), 0) + 1
    return n


def _tracked(out) -> list[int]:
    frames = json.loads((out / "track.json").read_text())["frames"]
    assert len(frames) == N_FRAMES
    return [f["index"] for f in frames if f["status"] == "tracked"]


def test_every_curve_at_every_frame_and_images_at_the_configured_rate(run_out):
    got = _frames_of(run_out / "run.rrd")
    tracked = _tracked(run_out)
    assert len(tracked) >= N_FRAMES - 2  # enough frames for the rates to mean something
    track = json.loads((run_out / "track.json").read_text())
    curves = [k for k in got if k.startswith("/plots/")]
    # Every tracked frame's curves, each value once: expressions, energies, identity.
    for name in track["expressions"]:
        assert got[f"/plots/expression/{name}"] == tracked, name
    assert got["/plots/identity_delta"] == tracked
    energies = [k for k in curves if k.startswith("/plots/energy/")]
    assert len(energies) == 6 and all(got[k] == tracked for k in energies)
    timings = [k for k in curves if k.startswith("/plots/timing_ms/")]
    assert timings and all(got[k] == list(range(N_FRAMES)) for k in timings)
    assert got["/plots/expression/jawOpen/true"] == list(range(N_FRAMES))
    assert got["/plots/expression/jawOpen/smoothed"] == tracked  # track.json's e, once each
    assert "/plots/expression/cheekPuff_L/smoothed" not in got  # not a performance channel
    assert got["/world/head"] == tracked  # the pose too
    # Images and their landmarks every 3rd frame, prior and filtered where also tracked.
    every = list(range(0, N_FRAMES, IMAGE_EVERY))
    assert got["/world/camera/image/rgb"] == every
    assert got["/world/camera/image/depth"] == every
    for name in ("prior", "filtered", "landmarks/model"):
        assert got[f"/world/camera/image/{name}"] == [i for i in every if i in tracked], name
    # The mesh every 4th tracked frame, and on the first tracked frame after a loss.
    first_after_loss = [i for i in tracked if i == 0 or i - 1 not in tracked]
    want_3d = sorted({i for i in tracked if i % EVERY_3D == 0} | set(first_after_loss))
    assert got["/world/head/mesh"] == want_3d
    assert set(got["/world/cloud"]) <= set(want_3d) and len(got["/world/cloud"]) >= 3


def test_images_and_landmarks_at_the_configured_size_with_a_matching_pinhole(run_out, recording):
    from pipeline.io import open_recording

    cam = open_recording(recording)[0].camera
    assert cam.width != cam.height  # a transposition would show
    w, h = scaled_size(cam.width, cam.height, SCALE)
    static = _frames_of(run_out / "run.rrd")["static"]
    pin = static["/world/camera"]
    assert pin.column("Pinhole:resolution").to_pylist()[0] == [[float(w), float(h)]]
    K = np.asarray(pin.column("Pinhole:image_from_camera").to_pylist()[0][0]).reshape(3, 3).T
    np.testing.assert_allclose(K, pixel_map((cam.width, cam.height), (w, h)) @ cam.K, atol=1e-4)
    # Hand-computed: half size keeps the focal length's ratio and moves the centre by
    # (c + 0.5) / 2 - 0.5 (pixel centres at integers).
    np.testing.assert_allclose(K[0, 0], cam.K[0, 0] / 2, rtol=1e-6)
    np.testing.assert_allclose(K[:2, 2], (cam.K[:2, 2] + 0.5) / 2 - 0.5, atol=1e-4)
    for ch in rrc.RrdReader(str(run_out / "run.rrd")).store().stream():
        path = str(ch.entity_path)
        if path == "/world/camera/image/rgb":
            blob = ch.to_record_batch().column("EncodedImage:blob").to_pylist()[0][0]
            img = cv2.imdecode(np.asarray(blob, np.uint8), cv2.IMREAD_COLOR)
            assert img.shape == (h, w, 3)
        elif path == "/world/camera/image/depth":
            blob = ch.to_record_batch().column("EncodedDepthImage:blob").to_pylist()[0][0]
            d = cv2.imdecode(np.asarray(blob, np.uint8), cv2.IMREAD_UNCHANGED)
            assert d.shape == (h, w) and d.dtype == np.uint16
            assert 900 < np.median(d[d > 0]) < 5000  # millimetres
        elif path == "/world/camera/image/landmarks/model":
            uv = np.asarray(ch.to_record_batch().column("Points2D:positions").to_pylist()[0])
            assert uv.shape == (68, 2)
            assert (uv >= 0).all() and (uv[:, 0] < w).all() and (uv[:, 1] < h).all()


def test_the_mesh_comes_back_on_the_first_tracked_frame_after_a_loss(tmp_path, cam_asym):
    """Regression: with the 3D every 4th frame, a track lost at frame 6 cleared the head's
    mesh until frame 8; it comes back at frame 7, the first tracked one."""
    from recon.config import ExportConfig

    obs = RerunObserver(
        tmp_path / "run.rrd", export=ExportConfig(rrd_image_every=3, rrd_3d_every=4)
    )
    tri = np.array([[0, 1, 2]], np.uint32)
    obs.static(cam_asym, ("jawOpen",), tri)
    verts = np.eye(3, dtype=np.float32)  # (3, 3)
    lms = np.full((68, 2), 50.0)
    for i in range(10):
        if i == 6:
            rec = {"status": "lost", "message": "test", "landmarks_2d": lms.tolist()}
            obs.tracked(i, i / 30, rec)
            continue
        rec = {"status": "tracked", "R": np.eye(3).tolist(), "T": [0, 0, 1.0], "e": [0.1]}
        rec["landmarks_2d"] = lms.tolist()
        obs.tracked(i, i / 30, rec, verts if obs.logs_3d(i) else None)
    obs.close()
    got = _frames_of(tmp_path / "run.rrd")
    assert got["/world/head/mesh"] == [0, 4, 7, 8]
    assert got["/world/head"] == list(range(10))  # 6: the (recursive) Clear
    assert got["/plots/expression/jawOpen"] == [0, 1, 2, 3, 4, 5, 7, 8, 9]
    assert got["/world/camera/image/landmarks/tracked"] == [6]  # the lost image frame's
    assert got["/world/camera/image/landmarks/model"] == [0, 3, 6, 9]  # 6: its Clear


def _stats(path) -> tuple[int, int]:
    """``rerun rrd stats``' theoretical lower bound and effective chunk count."""
    text = subprocess.run(
        [str(RERUN), "rrd", "stats", str(path)],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "RERUN_ANALYTICS": "0"},
    ).stdout
    bound = re.search(r"theoretical lower bound:\s*([\d\s]+?) chunks", text)
    effective = re.search(r"effective:\s*([\d\s]+?) chunks", text)
    assert bound and effective, text[-2000:]
    return int(re.sub(r"\s", "", bound[1])), int(re.sub(r"\s", "", effective[1]))


def test_chunks_are_compacted(run_out):
    n = _chunks_per_entity(run_out / "run.rrd")
    # One chunk per scalar curve (the pose and the events besides), not one per flush tick.
    curves = {k: v for k, v in n.items() if k.startswith("/plots/")}
    assert len(curves) > 20 and set(curves.values()) == {1}
    bound, effective = _stats(run_out / "run.rrd")
    assert effective <= bound + 2, (bound, effective)


def test_a_resumed_run_logs_the_same_frames(recording, tmp_path, tiny_regressor_file, monkeypatch):
    """Stopped at frame 7 of the second pass (the one ``track.json`` and the recording hold)
    and started again: the finished frames are re-logged from their records at the same
    rates, so the file holds what a run from scratch writes."""
    cfg = load_config(overrides=[*TRACKING, *RATES])
    model = fm.load_face_model(cfg.model, progress=False)

    def logged(out: Path) -> dict:
        obs = RerunObserver(out / "run.rrd", export=cfg.export)
        run_mod.run_recording(recording, out, cfg, str(tiny_regressor_file), False, obs)
        reconstruct(recording, out, cfg, model, progress=False, observer=obs)
        obs.close()
        return _frames_of(out / "run.rrd")

    whole = logged(tmp_path / "whole")
    real = run_mod.track_frame

    assert cfg.tracker.second_pass
    seen = {"at_7": 0}

    def stop_at_7(state, color, depth, cam, reg, cfg, i, *a):
        if i == 7:
            seen["at_7"] += 1
            if seen["at_7"] == 2:  # the first pass's frame 7 has been tracked
                raise KeyboardInterrupt
        return real(state, color, depth, cam, reg, cfg, i, *a)

    monkeypatch.setattr(run_mod, "track_frame", stop_at_7)
    with pytest.raises(KeyboardInterrupt):
        run_mod.run_recording(recording, tmp_path / "cut", cfg, str(tiny_regressor_file), False)
    monkeypatch.setattr(run_mod, "track_frame", real)
    resumed = logged(tmp_path / "cut")
    assert json.loads((tmp_path / "cut" / "track.json").read_text())["run"]["frames"] == N_FRAMES
    # The cloud and the ICP pairs are not in a frame's record: only the frames tracked now.
    live_only = {"/world/cloud", "/world/cloud/normals", "/world/icp"}
    for k in set(whole) - {"static"} - live_only:
        assert resumed.get(k) == whole[k], k
    for k in live_only:
        assert resumed[k] == [i for i in whole[k] if i >= 7], k
    assert resumed["/world/camera/image/rgb"] == list(range(0, N_FRAMES, IMAGE_EVERY))
    assert set(resumed["static"]) == set(whole["static"])
    # A finished track run again is re-logged whole, the same way.
    again = logged(tmp_path / "whole")
    assert {k: v for k, v in again.items() if k not in live_only and k != "static"} == {
        k: v for k, v in resumed.items() if k not in live_only and k != "static"
    }


def test_compaction_merges_a_live_streams_chunks(tmp_path):
    """What ``close`` does to the file a stream for a live viewer wrote (one chunk per flush):
    rerun's compaction leaves one chunk per curve, the same values and the blueprint."""
    import rerun as rr

    from pipeline.viz import APPLICATION_ID, compact_rrd

    path = tmp_path / "live.rrd"
    rec = rr.RecordingStream(APPLICATION_ID, recording_id="live")
    rec.save(str(path))
    for i in range(40):
        rec.set_time("frame", sequence=i)
        rec.log("plots/a", rr.Scalars(float(i)))
        rec.log("plots/b", rr.Scalars(-float(i)))
        rec.flush()  # as the 200 ms tick does while a run goes on
    rec.disconnect()
    assert _chunks_per_entity(path)["/plots/a"] == 40
    compact_rrd(path, "live")
    n = _chunks_per_entity(path)
    assert n["/plots/a"] == n["/plots/b"] == 1
    assert _frames_of(path)["/plots/a"] == list(range(40))
    reader = rrc.RrdReader(str(path))
    assert [r.recording_id for r in reader.recordings()] == ["live"] and reader.blueprints()
    values = []
    for ch in reader.store().stream():
        if str(ch.entity_path) == "/plots/b":
            values += [v[0] for v in ch.to_record_batch().column("Scalars:scalars").to_pylist()]
    assert values == [-float(i) for i in range(40)]


def _lavapipe_icd() -> str:
    found = glob.glob("/usr/share/vulkan/icd.d/lvp_icd*.json")
    assert found, "Mesa's lavapipe is missing: apt-get install mesa-vulkan-drivers xvfb"
    return found[0]


# Where each of the blueprint's views lies on the screen (fractions of the width and height:
# x0, y0, x1, y1; the left column takes 3/5, the views of each column stack in halves, the
# three depth views share the bottom left), and the least fraction of its pixels that must be
# coloured (the viewer's own chrome is grey).
VIEWS = {
    "colour + landmarks": ((0.0, 0.06, 0.6, 0.5), 0.2),
    "raw depth": ((0.0, 0.54, 0.2, 0.96), 0.1),
    "filtered depth": ((0.2, 0.54, 0.4, 0.96), 0.1),
    "face prior": ((0.4, 0.54, 0.6, 0.96), 0.0005),
    "3D": ((0.6, 0.06, 1.0, 0.5), 0.003),  # the head and the camera, small in the scene
    "energies": ((0.6, 0.54, 1.0, 0.96), 0.001),
}


@pytest.mark.slow
def test_the_native_viewer_renders_the_blueprint(run_out, tmp_path):
    """rerun's native viewer, on Mesa's software Vulkan (lavapipe) under Xvfb, opens the file
    and takes a screenshot: each of the blueprint's views shows its content."""
    png = tmp_path / "viewer.png"
    # The X screen is larger than the window so that its pointer, at the screen's centre, lies
    # outside the window (over it, the viewer would draw a hover tooltip).
    cmd = [
        "xvfb-run",
        "-a",
        "-s",
        "-screen 0 3840x2400x24",
        str(RERUN),
        str(run_out / "run.rrd"),
        "--renderer",
        "vulkan",
        "--window-size",
        "1600x1000",
        "--screenshot-to",
        str(png),
    ]
    env = {**os.environ, "VK_ICD_FILENAMES": _lavapipe_icd(), "RERUN_ANALYTICS": "0"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0 and png.is_file(), proc.stderr[-3000:]
    img = cv2.imread(str(png))[:, :, ::-1].astype(np.int16)  # (H, W, 3) RGB
    H, W = img.shape[:2]
    assert W > 1000 and H > 600
    coloured = (img.max(axis=2) - img.min(axis=2)) > 40  # (H, W)
    for name, ((x0, y0, x1, y1), least) in VIEWS.items():
        box = (slice(int(y0 * H), int(y1 * H)), slice(int(x0 * W), int(x1 * W)))
        frac = coloured[box].mean()
        assert frac >= least, f"the {name!r} view looks empty ({frac:.4f} of it coloured)"
    # The colour image is an image, not a flat fill.
    colour = img[int(0.1 * H) : int(0.45 * H), int(0.1 * W) : int(0.5 * W)].mean(axis=2)
    assert colour.std() > 15
