"""Bad input and faults, one class of them per test group: each case gives the correct result or
one clear message (naming the file or setting, what was found, what to do) with a non-zero exit,
never a traceback and never a finished-looking wrong output."""

import dataclasses
import json
import shutil
import zipfile

import cv2
import numpy as np
import pytest

from pipeline.cli import main
from pipeline.config import load_config
from pipeline.io import RecordingError, RecordingWriter, open_recording
from pipeline.synthesize import write_synthetic_recording
from recon.camera import PinholeCamera

CAM = PinholeCamera.from_fov(160, 120, 140.0)


def _err(capsys) -> str:
    return capsys.readouterr().err


def _plain(tmp_path, n=4, names=None):
    """A small folder recording of noise over a flat wall at 1.5 m."""
    w = RecordingWriter(tmp_path / "plain", CAM)
    rng = np.random.default_rng(0)
    for i in range(n):
        w.write(i, rng.integers(0, 255, (120, 160, 3), np.uint8), np.full((120, 160), 1.5))
    if names is not None:
        for sub, ext in (("color", ".png"), ("depth", ".png")):
            for i, name in enumerate(names):
                (w.path / sub / f"{i:06d}{ext}").rename(w.path / sub / f"{name}{ext}")
    return w.path


@pytest.fixture(scope="module")
def face_rec(tmp_path_factory, ict_model):
    """Three ICT-FaceKit frames at 1.0 m, depth in millimetres."""
    out = tmp_path_factory.mktemp("face") / "rec"
    cfg = load_config(overrides=["synth.frames=3", "synth.distance_m=1.0", "synth.seed=5"])
    write_synthetic_recording(out, ict_model, cfg, progress=False)
    return out


def _rescaled(face_rec, tmp_path, factor: float | None, fill: int | None = None):
    rec = tmp_path / "scaled"
    shutil.copytree(face_rec, rec, ignore=shutil.ignore_patterns("gt"))
    for p in sorted((rec / "depth").glob("*.png")):
        d = cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(np.float64)
        d = np.full_like(d, fill) if fill is not None else d * factor
        cv2.imwrite(str(p), np.clip(d, 0, 65535).astype(np.uint16))
    return rec


# --------------------------------------------------------------------------------------------
# Depth in the wrong unit: named, with the setting that fixes it


@pytest.mark.parametrize("factor, how", [(10.0, "10x too large"), (0.1, "10x too small")])
def test_depth_in_another_unit_names_recording_depth_scale(face_rec, tmp_path, capsys, factor, how):
    rec = _rescaled(face_rec, tmp_path, factor)
    rc = main(["run", str(rec), "--out", str(tmp_path / "o"), "--no-rrd", "-q"])
    err = _err(capsys)
    assert rc == 2, err
    assert how in err and "recording.depth_scale" in err
    suggest = 10000 if factor > 1 else 100
    assert f"--set recording.depth_scale={suggest}" in err
    assert not (tmp_path / "o" / "track.json").exists()
    # The check command says the same and exits non-zero; the suggested scale then passes.
    assert main(["check", str(rec)]) == 1
    out = capsys.readouterr().out
    assert how in out and "PROBLEM" in out
    assert main(["check", str(rec), "--set", f"recording.depth_scale={suggest}"]) == 0
    assert "no problems found" in capsys.readouterr().out


def test_saturated_depth_and_zero_scale_are_refused(face_rec, tmp_path, capsys):
    rec = _rescaled(face_rec, tmp_path, None, fill=65535)
    assert main(["check", str(rec)]) == 2
    err = _err(capsys)
    assert "000000.png" in err and "65535" in err and "recording.depth_scale" in err
    rc = main(["run", str(face_rec), "--out", str(tmp_path / "o"), "--set",
               "recording.depth_scale=0"])  # fmt: skip
    assert rc == 2 and "recording.depth_scale must be a number above 0" in _err(capsys)
    assert not (tmp_path / "o").exists()  # nothing made before the settings pass


def test_a_principal_point_outside_the_image_is_refused(face_rec, tmp_path, capsys):
    rec = tmp_path / "pp"
    shutil.copytree(face_rec, rec)
    intr = json.loads((rec / "intrinsics.json").read_text())
    intr["intrinsic_matrix"][6] = 5000.0  # cx
    (rec / "intrinsics.json").write_text(json.dumps(intr))
    assert main(["check", str(rec)]) == 2
    err = _err(capsys)
    assert "intrinsics.json" in err and "principal point (5000" in err and "column-major" in err


def test_the_check_command_reports_a_recording(face_rec, capsys):
    assert main(["check", str(face_rec)]) == 0
    out = capsys.readouterr().out
    for text in (
        "frames: 3 (000000.png .. 000002.png)",
        "size: 640x480",
        "fx 525.00",
        "30.00 frames/s",
        "numbering gaps: none",
        "1000 units per metre (recording.depth_scale)",
        "face in frame 0: eyes",
        "no problems found",
    ):
        assert text in out, out


# --------------------------------------------------------------------------------------------
# Frame order, gaps, names


def test_frames_are_read_in_numeric_order_with_their_names(tmp_path, caplog):
    names = ["0", "1", "2", "5", "10", "11"]
    rec = open_recording(_plain(tmp_path, 6, names))
    assert [rec[i].name for i in range(6)] == [f"{n}.png" for n in names]
    assert rec.gaps == [3, 4, 6, 7, 8, 9]
    assert "skip values, 6 missing (3, 4, 6, 7, 8 and 1 more)" in caplog.text


def test_the_track_names_every_frames_file(tmp_path, tiny_regressor_file, monkeypatch):
    from pipeline.run import run_recording

    monkeypatch.delenv("FACERECON_ICT_DIR", raising=False)
    path = _plain(tmp_path, 3, ["7", "8", "10"])
    cfg = load_config(overrides=["model.n_identity=5", "tracker.landmarks=regressor"])
    run_recording(path, tmp_path / "o", cfg, str(tiny_regressor_file), progress=False)
    frames = json.loads((tmp_path / "o" / "track.json").read_text())["frames"]
    assert [f["file"] for f in frames] == ["7.png", "8.png", "10.png"]


@pytest.mark.parametrize(
    "times, message",
    [
        ("0\n0.1\n0.05\n0.2\n", r"frame 2 \(0.050000 s\) goes back from the one before it"),
        ("0\n0.1\n0.1\n0.2\n", r"frame 2 \(0.100000 s\) repeats the one before it"),
        ("0\nnan\n0.2\n0.3\n", "the time of frame 1 is nan"),
        ("0\n0.1\ninf\n0.3\n", "the time of frame 2 is inf"),
    ],
)
def test_bad_timestamps_are_refused(tmp_path, capsys, times, message):
    import re

    path = _plain(tmp_path)
    (path / "timestamps.txt").write_text(times)
    with pytest.raises(RecordingError, match=message):
        open_recording(path)
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "-q"]) == 2
    err = _err(capsys)
    assert "timestamps.txt" in err and re.search(message, err), err
    assert not (tmp_path / "o" / "track.json").exists()


def test_a_cut_jpeg_is_refused(tmp_path, capsys):
    path = _plain(tmp_path, 2)
    img = np.random.default_rng(1).integers(0, 255, (120, 160, 3), np.uint8)
    for i in range(2):
        (path / "color" / f"{i:06d}.png").unlink()
        cv2.imwrite(str(path / "color" / f"{i:06d}.jpg"), img)
    open_recording(path)[1]  # whole JPEGs read
    data = (path / "color" / "000001.jpg").read_bytes()
    (path / "color" / "000001.jpg").write_bytes(data[: int(0.4 * len(data))])
    with pytest.raises(RecordingError, match="000001.jpg: the JPEG is cut short"):
        open_recording(path)[1]
    assert main(["check", str(path)]) == 2
    assert "000001.jpg: the JPEG is cut short (no end-of-image marker)" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# Stale outputs: the content is in the fingerprint


def test_a_recording_whose_frames_changed_is_tracked_again(
    tmp_path, tiny_regressor_file, monkeypatch
):
    from pipeline.run import run_recording

    monkeypatch.delenv("FACERECON_ICT_DIR", raising=False)
    path = _plain(tmp_path, 3)
    cfg = load_config(overrides=["model.n_identity=5", "tracker.landmarks=regressor"])
    out = tmp_path / "o"
    assert run_recording(path, out, cfg, str(tiny_regressor_file), progress=False).processed == 3
    assert run_recording(path, out, cfg, str(tiny_regressor_file), progress=False).processed == 0
    other = np.full((120, 160, 3), 90, np.uint8)
    cv2.imwrite(str(path / "color" / "000001.png"), other)  # same name and count, new content
    assert run_recording(path, out, cfg, str(tiny_regressor_file), progress=False).processed == 3


# --------------------------------------------------------------------------------------------
# The file system: outputs that cannot be written, a second run on the same OUT


def test_outputs_that_cannot_be_written_are_messages(tmp_path, capsys):
    path = _plain(tmp_path)
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    assert main(["run", str(path), "--out", str(a_file)]) == 2
    assert f"--out {a_file} is a file" in _err(capsys)
    assert main(["run", str(path), "--out", str(a_file / "sub")]) == 2
    assert f"--out {a_file / 'sub'} cannot be made" in _err(capsys)
    assert main(["preview", str(path), "--out", str(tmp_path)]) == 2
    assert "is a folder; give a .png file name" in _err(capsys)
    assert main(["preview", str(path), "--out", str(tmp_path / "sheet.jpg")]) == 2
    assert "must be a .png file name" in _err(capsys)
    assert main(["synth", "--out", str(a_file), "--frames", "2"]) == 2
    assert f"--out {a_file} is a file" in _err(capsys)
    assert main(["train", "--out", str(tmp_path)]) == 2
    assert "is a folder; give a file name" in _err(capsys)
    assert main(["preview", str(path), "--out", str(tmp_path / "sheet.png")]) == 0
    assert (tmp_path / "sheet.png").is_file()
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary file left


def test_a_second_run_on_the_same_out_is_refused_while_the_first_holds_it(tmp_path, capsys):
    from pipeline.run import out_lock

    path = _plain(tmp_path)
    out = tmp_path / "o"
    with out_lock(out):
        assert main(["run", str(path), "--out", str(out), "-q"]) == 2
        err = _err(capsys)
        assert f"{out} is being written by another facerecon run; wait for it" in err
    with out_lock(out):  # released when the holder is done
        pass


def test_an_atomic_write_that_fails_leaves_neither_file_nor_temporary(tmp_path):
    from recon import atomic

    target = tmp_path / "x.json"
    atomic.write_json(target, {"a": 1})
    with pytest.raises(RuntimeError), atomic.atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("the disk filled up")
    assert json.loads(target.read_text()) == {"a": 1}  # the old file, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]
    atomic.write_json(target, {"t": float("nan"), "u": [float("inf"), 1.0]})
    assert json.loads(target.read_text(), parse_constant=pytest.fail) == {
        "t": None,
        "u": [None, 1.0],
    }


# --------------------------------------------------------------------------------------------
# Damaged caches and model files


def test_damaged_regressor_files_are_messages_and_a_damaged_cache_is_retrained(
    tmp_path, capsys, tiny_regressor, tiny_regressor_file, proc_model
):
    from pipeline.train import default_regressor_path, ensure_regressor, load_regressor

    path = _plain(tmp_path)
    data = tiny_regressor_file.read_bytes()
    bad = {
        "half.npz": data[: len(data) // 2],
        "random.npz": np.random.default_rng(0).bytes(5000),
    }
    np.savez(tmp_path / "other.npz", weights=np.zeros(3))
    for name, content in bad.items():
        (tmp_path / name).write_bytes(content)
    for name in (*bad, "other.npz"):
        args = ["run", str(path), "--out", str(tmp_path / "o"), "--regressor"]
        rc = main([*args, str(tmp_path / name), "--set", "tracker.landmarks=regressor", "-q"])
        err = _err(capsys)
        assert rc == 2 and f"{tmp_path / name} is not a readable regressor" in err, err
        assert "allow_pickle" not in err and "Traceback" not in err
    # The cached default regressor cut in half is trained again, not fatal.
    rcfg = tiny_regressor[0]
    cfg = load_config(overrides=["model.n_identity=5", f"model.cache_dir={tmp_path / 'cache'}"])
    cfg = dataclasses.replace(cfg, regressor=rcfg)
    cached = default_regressor_path(proc_model, cfg)
    cached.parent.mkdir(parents=True)
    cached.write_bytes(data[: len(data) // 3])
    reg = ensure_regressor(cfg, proc_model, progress=False)
    assert reg.meta["stages"] and load_regressor(cached).meta["stages"]


def test_damaged_face_model_files(tmp_path, ict_path):
    from recon import face_model as fm

    # A cache cut in half is parsed again and rewritten.
    cache = tmp_path / "cache"
    m = fm.load_ict_facekit(ict_path, 5, cache_dir=cache, progress=False)
    (npz,) = cache.glob("ict_facekit_*.npz")
    npz.write_bytes(npz.read_bytes()[: npz.stat().st_size // 2])
    again = fm.load_ict_facekit(ict_path, 5, cache_dir=cache, progress=False)
    np.testing.assert_array_equal(again.basis.neutral, m.basis.neutral)
    with np.load(npz) as z:  # whole again
        assert "id_deltas" in z.files
    # An archive with a damaged member is a FaceModelError naming it.
    bad = tmp_path / "ict.zip"
    with zipfile.ZipFile(bad, "w", zipfile.ZIP_STORED) as z:
        z.writestr("ICT-FaceKit-master/FaceXModel/vertex_indices.json", '{"expressions": []}' * 50)
        z.writestr("ICT-FaceKit-master/FaceXModel/generic_neutral_mesh.obj", "v 0 0 0\n")
    raw = bytearray(bad.read_bytes())
    at = raw.find(b'{"expressions"')
    raw[at + 20] ^= 0xFF
    bad.write_bytes(bytes(raw))
    with pytest.raises(fm.FaceModelError, match=r"ict.zip is damaged \(Bad CRC-32"):
        fm.load_ict_facekit(bad, 5, cache_dir=cache, progress=False)


# --------------------------------------------------------------------------------------------
# A real RealSense bag, end to end


BAG = "../shared/data/realsense-d435/single_depth_color_640x480.bag"


def test_a_real_realsense_bag_is_read_end_to_end(tmp_path, capsys):
    from pathlib import Path

    bag = Path(__file__).resolve().parents[1] / BAG
    rec = open_recording(bag)
    assert len(rec) == 1 and rec.camera.width == 640 and rec.camera.height == 480
    assert rec.camera.fx == pytest.approx(613.2, abs=0.1)
    # Times from the first frame: Open3D's timestamp is the playback position when its reader
    # thread took the frame, which runs ahead on a loaded machine (0.17 s measured).
    assert rec.timestamps.tolist() == [0.0]
    f = rec[0]
    assert f.color.shape == (480, 640, 3) and f.color.dtype == np.uint8
    z = f.depth_m[f.depth_m > 0]
    assert 0.3 < np.median(z) < 3.0  # metres: an office corner
    assert f.name == "single_depth_color_640x480.bag#0"
    assert main(["check", str(bag)]) == 0
    assert "frames: 1" in capsys.readouterr().out
    assert main(["preview", str(bag), "--out", str(tmp_path / "bag.png"), "-q"]) == 0
    # No person in it: nothing is tracked, said plainly, non-zero; no mesh, no rig.
    rc = main(["run", str(bag), "--out", str(tmp_path / "o"), "--no-rrd", "-q"])
    err = _err(capsys)
    assert rc == 1 and "no frame of 1 was tracked, so no mesh or rig was made" in err
    frames = json.loads((tmp_path / "o" / "track.json").read_text())["frames"]
    assert frames[0]["status"] == "no_face" and frames[0]["file"].endswith("#0")
    assert not (tmp_path / "o" / "rig.glb").exists()


def test_the_check_command_reads_a_tum_sequence(tmp_path, capsys):
    """TUM RGB-D: its own times and depth unit (5000 per metre) in the report."""
    src = _plain(tmp_path, 3)
    tum = tmp_path / "tum"
    (tum / "rgb").mkdir(parents=True)
    (tum / "depth").mkdir()
    rgb, dep = [], []
    for i in range(3):
        t = f"{1305031102.1 + i / 30:.6f}"
        shutil.copy(src / "color" / f"{i:06d}.png", tum / "rgb" / f"{t}.png")
        d = cv2.imread(str(src / "depth" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(tum / "depth" / f"{t}.png"), (d.astype(np.uint32) * 5).astype(np.uint16))
        rgb.append(f"{t} rgb/{t}.png\n")
        dep.append(f"{t} depth/{t}.png\n")
    (tum / "rgb.txt").write_text("".join(rgb))
    (tum / "depth.txt").write_text("".join(dep))
    shutil.copy(src / "intrinsics.json", tum)
    assert main(["check", str(tum)]) == 0
    out = capsys.readouterr().out
    assert "(tum)" in out and "5000 units per metre (recording.tum_depth_scale)" in out
    assert "1.500 .. 1.500 m" in out and "30.00 frames/s" in out
