import json

import numpy as np
import pytest

from pipeline.bench import TRACK_METHODS, _track_method, run_bench
from pipeline.config import load_config
from pipeline.io import load_ground_truth, open_recording
from pipeline.synthesize import write_synthetic_recording


@pytest.fixture(autouse=True)
def _procedural(monkeypatch):
    monkeypatch.delenv("FACERECON_ICT_DIR", raising=False)


def test_every_tracking_method_runs(proc_model, tiny_regressor, tmp_path):
    cfg = load_config(
        overrides=[
            "synth.frames=5",
            "synth.distance_m=1.2",
            "synth.seed=33",
            "synth.max_yaw_deg=10",
            "model.n_identity=5",
            # The tiny regressor's fits on the procedural head lie 16-21 % (NME) from the face
            # mesh's landmarks, at the evidence threshold; the check's own tests are on ICT faces.
            "tracker.evidence=none",
        ]
    )
    write_synthetic_recording(tmp_path / "r", proc_model, cfg, progress=False)
    rec, gt = open_recording(tmp_path / "r"), load_ground_truth(tmp_path / "r")
    reg = tiny_regressor[3]
    for m in TRACK_METHODS:
        res, times = _track_method(m, rec, gt, proc_model, reg, cfg)
        assert len(res) == 5
        got = [r for r in res if r is not None]
        # mediapipe does not see the procedural head as a face; its real test is on ICT faces.
        assert got or m == "mediapipe", f"{m} tracked no frame"
        for lm, R, T, e in got:
            assert lm.shape == (68, 2) and R.shape == (3, 3) and np.all(np.isfinite(T))
            assert np.all((np.asarray(e) >= 0) & (np.asarray(e) <= 1))
    with pytest.raises(ValueError, match="unknown"):
        _track_method("nope", rec, gt, proc_model, reg, cfg)
    with pytest.raises(ValueError, match="tracker's methods"):
        _track_method("regressor", rec, gt, proc_model, reg, cfg, exact=True)


def test_the_bench_tracks_twice_as_facerecon_run_does(
    tiny_regressor, tiny_regressor_file, tmp_path
):
    """With ``tracker.second_pass`` (the default) the bench's tracker methods are what
    ``facerecon run`` writes: the second pass, from the first frame, with the first pass's
    final identity fixed; a single pass differs (the identity still adapting)."""
    import recon.face_model as fm
    from pipeline.run import run_recording

    over = [
        "synth.frames=6",
        "synth.distance_m=1.2",
        "synth.seed=34",
        "synth.max_yaw_deg=10",
        "model.n_identity=5",
        "tracker.landmarks=regressor",
        "tracker.evidence=none",  # the procedural head is no face to the face mesh
    ]
    cfg = load_config(overrides=over)
    assert cfg.tracker.second_pass and cfg.identity.enabled
    write_synthetic_recording(tmp_path / "r", fm.procedural_face_model(), cfg, progress=False)
    rec, gt = open_recording(tmp_path / "r"), load_ground_truth(tmp_path / "r")
    model = fm.load_face_model(cfg.model, progress=False)
    two, _ = _track_method("ours", rec, gt, model, tiny_regressor[3], cfg)
    run_recording(tmp_path / "r", tmp_path / "o", cfg, str(tiny_regressor_file), progress=False)
    frames = json.loads((tmp_path / "o" / "track.json").read_text())["frames"]
    assert sum(f["status"] == "tracked" for f in frames) >= 4
    for got, f in zip(two, frames, strict=True):
        assert (got is None) == (f["status"] != "tracked")
        if got is not None:
            np.testing.assert_allclose(got[1], f["R"], atol=1e-9)
            np.testing.assert_allclose(got[2], f["T"], atol=1e-9)
            np.testing.assert_allclose(got[3], f["e"], atol=1e-6)
    one_cfg = load_config(overrides=[*over, "tracker.second_pass=false"])
    one, _ = _track_method("ours", rec, gt, model, tiny_regressor[3], one_cfg)
    moved = [
        np.abs(np.asarray(a[2]) - np.asarray(b[2])).max()
        for a, b in zip(one, two, strict=True)
        if a is not None and b is not None
    ]
    assert max(moved) > 1e-6


def test_foundation_bench_writes_json_and_markdown(tmp_path):
    cfg = load_config()
    run_bench("foundation", tmp_path, cfg, quick=True, progress=False)
    data = json.loads((tmp_path / "bench.json").read_text())
    f = data["foundation"]
    assert f["model"]["name"] == "procedural"
    for z in ("1.5", "2", "2.5"):
        assert abs(f["depth_noise"][z]["tilted_ratio"] - 1.0) < 0.05
    md = (tmp_path / "bench.md").read_text()
    assert "## Foundation" in md and "eq. 3" in md


def test_bench_json_has_the_tables_and_one_speed_object_at_the_top():
    """The layout the issues give: {"tracking": {"<distance>": ...}, "depth": ..., "recon":
    ..., "speed": {every suite's timings}}, however many suites ran, old files included."""
    from pipeline.bench import _merge_result

    track = {"tracking": {"1.5": {"ours": {"rmse_px": 1.0}}}, "speed": {"track_fps": 31.0}}
    depth = {"depth": {"1.5": {"raw": 4.0}}, "speed": {"filter_ms": 3.0}, "recordings": 2}
    data = _merge_result(_merge_result({}, "tracking", track), "depth", depth)
    assert data["tracking"]["1.5"]["ours"]["rmse_px"] == 1.0 and data["depth"]["1.5"]["raw"] == 4.0
    assert data["speed"] == {"track_fps": 31.0, "filter_ms": 3.0}
    assert data["suites"]["depth"]["recordings"] == 2
    again = _merge_result(data, "tracking", {"tracking": {}, "speed": {"track_fps": 33.0}})
    assert again["speed"] == {"track_fps": 33.0, "filter_ms": 3.0} and again["depth"]["1.5"]
    old_file = {"tracking": track, "depth": depth, "machine": {}}
    migrated = _merge_result(old_file, "recon", {"recon": {"2": {}}, "speed": {"fuse_ms": 4.0}})
    assert migrated["tracking"] == track["tracking"] and migrated["recon"] == {"2": {}}
    assert migrated["speed"] == {"track_fps": 31.0, "filter_ms": 3.0, "fuse_ms": 4.0}


def test_depth_and_recon_suites(proc_model, tiny_regressor_file, tmp_path, monkeypatch):
    """Both suites on one small recording (the suites' recordings are chosen by
    ``_bench_recordings``; here it hands over this one)."""
    import pipeline.bench as bench_mod
    from pipeline.bench_recon import DEPTH_METHODS, RECON_METHODS, bench_depth, bench_recon

    cfg = load_config(
        overrides=[
            "synth.frames=6",
            "synth.distance_m=1.2",
            "synth.seed=34",
            "synth.max_yaw_deg=20",
            "synth.n_identity=5",
            "model.n_identity=5",
        ]
    )
    rec = tmp_path / "data" / "d1.2_s34"
    write_synthetic_recording(rec, proc_model, cfg, progress=False)
    monkeypatch.setattr(bench_mod, "_bench_recordings", lambda *a, **k: [rec])
    d = bench_depth(cfg, progress=False, out=tmp_path, regressor_path=str(tiny_regressor_file))
    row = d["depth"]["1.2"]
    assert set(row) == set(DEPTH_METHODS) and all(np.isfinite(v) for v in row.values())
    assert row["drwfp"] < row["raw"] and d["speed"]["filter_ms"] > 0
    r = bench_recon(cfg, progress=False, out=tmp_path, regressor_path=str(tiny_regressor_file))
    rows = r["recon"]["1.2"]
    assert set(rows) == set(RECON_METHODS)
    assert 0 < rows["tsdf_drwfp_neutralised"]["mean_mm"] < 5
    assert rows["tsdf_drwfp_neutralised"]["complete_pct"] > 20
    assert r["speed"]["fuse_ms"] > 0


def test_expression_errors_and_the_neutral_reference():
    """The error over all weights and over those the recording moves; answering neutral
    scores the mean true weight."""
    from pipeline.bench import expression_errors, moved_weights

    truth = np.array([[0.0, 0.5, 0.0, 0.02], [0.0, 0.3, 0.2, 0.01]])
    active = moved_weights(truth)
    assert active.tolist() == [False, True, True, False]
    mae, mae_active = expression_errors(np.zeros(4), truth[0], active)
    assert mae == pytest.approx(0.52 / 4) and mae_active == pytest.approx(0.25)
    mae, mae_active = expression_errors(np.array([0.1, 0.3, 0.2, 0.01]), truth[1], active)
    assert mae == pytest.approx(0.1 / 4) and mae_active == 0.0
    assert np.isnan(expression_errors(np.zeros(4), truth[0], np.zeros(4, bool))[1])


def test_the_moved_weight_mae_parted_by_weight():
    """Each moved weight's share is its error over the number of moved weights; the shares sum
    to the frame's moved-weight MAE; unmoved weights and error-free ones have no share."""
    from pipeline.bench import expression_errors, mae_shares, moved_error_shares

    truth = np.array([0.0, 0.5, 0.2, 0.0])
    active = np.array([False, True, True, True])
    e = np.array([0.4, 0.2, 0.2, 0.1])  # weight 0 unmoved: its error counts nowhere
    s = moved_error_shares(e, truth, active)
    assert s == pytest.approx([0.0, 0.1, 0.0, 0.1 / 3])
    assert s.sum() == pytest.approx(expression_errors(e, truth, active)[1])
    assert moved_error_shares(e, truth, np.zeros(4, bool)).tolist() == [0.0] * 4
    names = ["a", "b", "c", "d"]
    m = mae_shares([s, moved_error_shares(truth, truth, active)], names)
    assert list(m) == ["b", "d"]  # largest first, "a" and "c" without a share
    assert m["b"] == pytest.approx(0.05) and m["d"] == pytest.approx(0.1 / 6)
    assert mae_shares([], names) == {}


def test_a_folder_holds_one_split(tmp_path):
    """Validation figures never land in a folder of test figures (nor the other way round),
    and an unknown split is refused before anything runs."""
    cfg = load_config(None, [])
    (tmp_path / "bench.json").write_text(json.dumps({"split": "test", "tracking": {}}))
    with pytest.raises(ValueError, match="another folder"):
        run_bench("tracking", tmp_path, cfg, split="validation")
    with pytest.raises(ValueError, match="unknown bench split"):
        run_bench("tracking", tmp_path / "new", cfg, split="train")
