import json

import cv2
import numpy as np
import pytest

from pipeline import io
from pipeline.config import load_config
from pipeline.synthesize import write_synthetic_recording
from recon.camera import PinholeCamera


@pytest.fixture
def small_cam():
    return PinholeCamera(100.0, 110.0, 31.5, 22.5, 64, 48)


def _write(path, cam, n=3, rng=None):
    rng = rng or np.random.default_rng(0)
    w = io.RecordingWriter(path, cam)
    frames = []
    for i in range(n):
        c = rng.integers(0, 255, (cam.height, cam.width, 3), dtype=np.uint8)
        d = rng.uniform(0.5, 3.0, cam.shape).astype(np.float32)
        d[0, :5] = 0
        w.write(i, c, d)
        frames.append((c, d))
    w.write_timestamps(np.arange(n) * 0.1)
    return frames


def test_folder_round_trip(tmp_path, small_cam):
    frames = _write(tmp_path / "rec", small_cam)
    rec = io.open_recording(tmp_path / "rec")
    assert rec.kind == "folder" and len(rec) == 3 and rec.camera == small_cam
    for (c, d), f in zip(frames, rec, strict=True):
        np.testing.assert_array_equal(f.color, c)  # RGB in, RGB out
        np.testing.assert_allclose(f.depth_m, d, atol=0.0005 + 1e-6)  # millimetre PNGs
        assert f.depth_m[0, 0] == 0
    assert rec[2].timestamp_s == pytest.approx(0.2)
    assert rec[-1].index == 2
    with pytest.raises(IndexError):
        rec[3]


def test_folder_errors_name_the_problem(tmp_path, small_cam):
    with pytest.raises(io.RecordingError, match="does not exist"):
        io.open_recording(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(io.RecordingError, match="empty folder"):
        io.open_recording(tmp_path / "empty")
    (tmp_path / "half" / "color").mkdir(parents=True)
    with pytest.raises(io.RecordingError, match="depth is missing"):
        io.open_recording(tmp_path / "half")

    _write(tmp_path / "r", small_cam)
    r = tmp_path / "r"
    (r / "intrinsics.json").unlink()
    with pytest.raises(io.RecordingError, match="intrinsics.json is missing"):
        io.open_recording(r)
    io.write_intrinsics(r / "intrinsics.json", small_cam)

    (r / "timestamps.txt").write_text("0.0\n0.1\n")
    with pytest.raises(io.RecordingError, match="2 times but the recording has 3"):
        io.open_recording(r)
    (r / "timestamps.txt").unlink()

    (r / "depth" / "000002.png").rename(r / "depth" / "000009.png")
    with pytest.raises(io.RecordingError, match="do not pair up"):
        io.open_recording(r)
    (r / "depth" / "000009.png").rename(r / "depth" / "000002.png")

    d8 = np.full(small_cam.shape, 100, np.uint8)
    cv2.imwrite(str(r / "depth" / "000000.png"), d8)
    with pytest.raises(io.RecordingError, match="uint16"):
        io.open_recording(r)
    cv2.imwrite(str(r / "depth" / "000000.png"), np.full(small_cam.shape, 2, np.uint16))
    with pytest.raises(io.RecordingError, match="looks like metres"):
        io.open_recording(r)
    cv2.imwrite(str(r / "depth" / "000000.png"), np.full((10, 10), 1500, np.uint16))
    with pytest.raises(io.RecordingError, match="registered to colour"):
        io.open_recording(r)
    cv2.imwrite(str(r / "depth" / "000000.png"), np.full(small_cam.shape, 1500, np.uint16))
    rec = io.open_recording(r)

    (r / "color" / "000001.png").write_bytes(b"not a png")
    with pytest.raises(io.RecordingError, match="000001.png: cannot be read"):
        rec[1]
    big = PinholeCamera(100.0, 110.0, 31.5, 22.5, 640, 480)
    io.write_intrinsics(r / "intrinsics.json", big)
    with pytest.raises(io.RecordingError, match="intrinsics say 640x480"):
        io.open_recording(r)
    with pytest.raises(io.RecordingError, match="is a file"):
        io.open_recording(r / "intrinsics.json")


def test_associate_hand_example():
    a = np.array([0.00, 0.033, 0.066, 0.100])
    b = np.array([0.005, 0.031, 0.090, 0.5])
    assert io.associate(a, b, 0.02) == [(0, 0), (1, 1), (3, 2)]
    assert io.associate(a, b, 0.001) == []


def _tum(path, offset=0.004, n=4):
    (path / "rgb").mkdir(parents=True)
    (path / "depth").mkdir()
    rgb_lines, dep_lines = ["# color images", "# timestamp filename"], ["# depth"]
    for i in range(n):
        t = 1305031102.0 + i / 30
        cv2.imwrite(str(path / "rgb" / f"{t:.6f}.png"), np.full((480, 640, 3), 40 * i, np.uint8))
        cv2.imwrite(
            str(path / "depth" / f"{t + offset:.6f}.png"),
            np.full((480, 640), 5000 * (i + 1), np.uint16),
        )
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        dep_lines.append(f"{t + offset:.6f} depth/{t + offset:.6f}.png")
    (path / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (path / "depth.txt").write_text("\n".join(dep_lines) + "\n")


def test_tum_sequence(tmp_path, caplog):
    _tum(tmp_path / "tum")
    rec = io.open_recording(tmp_path / "tum")
    assert rec.kind == "tum" and len(rec) == 4
    assert rec.camera == io.TUM_DEFAULT_CAMERA and "TUM's default" in caplog.text
    f = rec[2]
    assert f.depth_m[0, 0] == pytest.approx(3.0)  # 15000 / 5000
    assert f.timestamp_s == pytest.approx(1305031102.0 + 2 / 30)


def test_tum_without_association(tmp_path):
    _tum(tmp_path / "tum", offset=0.5)
    with pytest.raises(io.RecordingError, match="tum_max_dt_s"):
        io.open_recording(tmp_path / "tum")
    cfg = load_config(overrides=["recording.tum_max_dt_s=0.6"]).recording
    assert len(io.open_recording(tmp_path / "tum", cfg)) >= 1


def test_bag_that_is_not_a_bag(tmp_path):
    p = tmp_path / "broken.bag"
    p.write_bytes(b"#ROSBAG V2.0\n garbage")
    with pytest.raises(io.RecordingError, match="broken.bag"):
        io.open_recording(p)


def test_synthetic_recording_resumes_and_matches(tmp_path, monkeypatch):
    monkeypatch.delenv("FACERECON_ICT_DIR", raising=False)
    from recon.face_model import procedural_face_model

    m = procedural_face_model()
    cfg = load_config(overrides=["synth.frames=4", "synth.distance_m=1.5", "synth.seed=3"])
    out = tmp_path / "syn"
    rep = write_synthetic_recording(out, m, cfg, progress=False)
    assert rep.rendered == 4 and (out / "PROCEDURAL_MODEL.txt").is_file()
    gt = io.load_ground_truth(out)
    rec = io.open_recording(out)
    assert len(rec) == len(gt) == 4
    assert gt.landmarks_2d.shape == (4, 68, 2) and gt.e.shape == (4, m.n_exp)
    first = rec[2].color.copy()
    depth_true = gt.depth_true(2)
    assert depth_true.dtype == np.float32 and (gt.mask(2) == 1).sum() > 100

    # Interrupt: frame 2 lost its files and the ground-truth file has a torn last line.
    (out / "color" / "000002.png").unlink()
    lines = (out / "gt" / "frames.jsonl").read_text().splitlines()
    kept = [ln for ln in lines if json.loads(ln)["index"] != 2]
    (out / "gt" / "frames.jsonl").write_text("\n".join(kept) + '\n{"index": 2, "R": [[1')
    rep2 = write_synthetic_recording(out, m, cfg, progress=False)
    assert rep2.rendered == 1
    gt2 = io.load_ground_truth(out)
    np.testing.assert_array_equal(io.open_recording(out)[2].color, first)
    np.testing.assert_allclose(gt2.landmarks_2d, gt.landmarks_2d, atol=1e-4)

    # Other settings into the same folder: refused unless asked to overwrite.
    cfg_b = load_config(overrides=["synth.frames=4", "synth.seed=4"])
    with pytest.raises(io.RecordingError, match="--overwrite"):
        write_synthetic_recording(out, m, cfg_b, progress=False)
    assert write_synthetic_recording(out, m, cfg_b, overwrite=True, progress=False).rendered == 4

    # A recording an older renderer drew is not this one: its frames are not reused.
    from recon.synth import RENDER_VERSION

    meta = json.loads((out / "gt" / "meta.json").read_text())
    assert meta["renderer"] == RENDER_VERSION
    del meta["renderer"]  # as written before the renderer had a version
    (out / "gt" / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(io.RecordingError, match="--overwrite"):
        write_synthetic_recording(out, m, cfg_b, progress=False)
    assert write_synthetic_recording(out, m, cfg_b, overwrite=True, progress=False).rendered == 4


def test_frame_cache_decodes_each_frame_once_and_sees_rewrites(tmp_path, small_cam):
    frames = _write(tmp_path / "rec", small_cam, n=4)
    per_frame = small_cam.width * small_cam.height * (3 + 4)  # uint8 RGB + float32 depth
    with io.frame_cache(2.5 * per_frame / 2**20) as cache:  # room for two frames
        first = io.open_recording(tmp_path / "rec")
        a = [first[i] for i in range(4)]
        second = io.open_recording(tmp_path / "rec")  # another stage's reader
        b = [second[i] for i in range(4)]
        assert b[0] is a[0] and b[1] is a[1]  # the first two kept: decoded once
        assert b[2] is not a[2] and b[3] is not a[3]  # beyond the budget: read again
        assert cache.used <= cache.max_bytes
        for (c, d), f in zip(frames, b, strict=True):
            np.testing.assert_array_equal(f.color, c)
            np.testing.assert_allclose(f.depth_m, d, atol=0.0005 + 1e-6)
        with pytest.raises(ValueError, match="read-only"):
            b[0].depth_m[0, 0] = 1.0  # shared arrays cannot be changed under another stage
        np.testing.assert_array_equal(second.color(0), frames[0][0])
        np.testing.assert_array_equal(second.color(3), frames[3][0])  # not kept: read alone
        # A frame written again is read again, not served from memory.
        c_new = np.full((small_cam.height, small_cam.width, 3), 7, np.uint8)
        io.RecordingWriter(tmp_path / "rec", small_cam).write(0, c_new, frames[0][1])
        np.testing.assert_array_equal(io.open_recording(tmp_path / "rec")[0].color, c_new)
    after = io.open_recording(tmp_path / "rec")  # outside the block nothing is kept
    assert after[1] is not after[1]


def test_depth_to_png_units_and_non_finite():
    d = np.array([[0.0, 1.2344, 1.2346, np.nan], [np.inf, -np.inf, -0.5, 70.0]], np.float32)
    np.testing.assert_array_equal(
        io.depth_to_png(d, 1000.0), np.array([[0, 1234, 1235, 0], [0, 0, 0, 65535]], np.uint16)
    )


def test_read_ahead_yields_in_order_and_raises_at_the_bad_frame(tmp_path, small_cam):
    frames = _write(tmp_path / "rec", small_cam, n=5)
    rec = io.open_recording(tmp_path / "rec")
    got = list(io.read_ahead(rec, [4, 0, 2]))
    assert [f.index for f in got] == [4, 0, 2]
    np.testing.assert_array_equal(got[0].color, frames[4][0])
    (tmp_path / "rec" / "depth" / "000003.png").write_bytes(b"not a png")
    seen = []
    with pytest.raises(io.RecordingError, match="000003.png"):
        for f in io.read_ahead(rec, range(5)):
            seen.append(f.index)
    assert seen == [0, 1, 2]  # the frames before the bad one arrive first
    it = io.read_ahead(rec, range(5))
    assert next(it).index == 0
    it.close()  # a consumer that stops early leaves no reader behind
