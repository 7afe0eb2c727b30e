import json

import numpy as np
import pytest

import pipeline.run as run_mod
from pipeline import report
from pipeline.cli import main
from pipeline.config import load_config
from pipeline.io import RecordingWriter, load_ground_truth
from pipeline.synthesize import write_synthetic_recording
from recon.camera import PinholeCamera
from recon.smoothing import expression_sigmas, reread_blinks, reread_brows, smooth_track


@pytest.fixture(autouse=True)
def _procedural(monkeypatch):
    monkeypatch.delenv("FACERECON_ICT_DIR", raising=False)


@pytest.fixture(scope="module")
def recording(tmp_path_factory, proc_model):
    out = tmp_path_factory.mktemp("rec") / "r"
    cfg = load_config(
        overrides=[
            "synth.frames=8",
            "synth.distance_m=1.2",
            "synth.seed=21",
            "synth.max_yaw_deg=15",
            "synth.max_pitch_deg=8",
        ]
    )
    write_synthetic_recording(out, proc_model, cfg, progress=False)
    return out


def _cfg():
    return load_config(overrides=["model.n_identity=5"])


def test_run_writes_a_complete_track(recording, tmp_path, tiny_regressor_file):
    s = run_mod.run_recording(
        recording, tmp_path / "o", _cfg(), str(tiny_regressor_file), progress=False
    )
    assert s.frames == 8 and s.processed == 8
    track = json.loads((tmp_path / "o" / "track.json").read_text())
    assert track["model"] == "procedural" and track["model_procedural"]
    assert len(track["expressions"]) == 12 and len(track["identity"]) == 5
    gt = load_ground_truth(recording)
    assert [f["index"] for f in track["frames"]] == list(range(8))
    for f in track["frames"]:
        assert f["status"] in ("tracked", "lost", "no_face")
        assert set(f["timing_ms"]) >= {"regress"}
        if f["status"] == "tracked":
            R = np.asarray(f["R"])
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
            assert np.linalg.norm(np.asarray(f["T"]) - gt.T[f["index"]]) < 0.15
            assert np.asarray(f["landmarks_2d"]).shape == (68, 2)
            assert all(0 <= x <= 1 for x in f["e"])
    assert sum(f["status"] == "tracked" for f in track["frames"]) >= 4
    # e: the frames' own fits (e_raw), their blinks and brows' raises read again from the image
    # readings (none on this model), smoothed over time within the runs of tracked frames.
    fr = track["frames"]
    st, rs = [f["status"] for f in fr], [f["restarted"] for f in fr]
    raw = [np.asarray(f["e_raw"]) if "e_raw" in f else None for f in fr]
    tc = _cfg().tracker
    want = smooth_track(
        [f["time_s"] for f in fr], st, rs,
        reread_brows(
            st, rs,
            reread_blinks(st, rs, raw, [f.get("eyes") for f in fr], track["expressions"], tc),
            [f.get("eyes") for f in fr], track["expressions"], tc,
        ),
        expression_sigmas(track["expressions"], tc),
    )  # fmt: skip
    for f, w in zip(fr, want, strict=True):
        assert ("e" in f) == (w is not None) == ("e_raw" in f)
        if w is not None:
            np.testing.assert_allclose(f["e"], w, atol=1e-12)
    moved = [f for f in fr if "e" in f and not np.allclose(f["e"], f["e_raw"], atol=1e-6)]
    assert moved  # the smoothing did something on this track
    assert not (tmp_path / "o" / "track.partial.jsonl").exists()
    assert (tmp_path / "o" / "config.yaml").is_file()
    # A finished run is not redone.
    again = run_mod.run_recording(
        recording, tmp_path / "o", _cfg(), str(tiny_regressor_file), progress=False
    )
    assert again.processed == 0


def test_interrupted_run_resumes(recording, tmp_path, tiny_regressor_file, monkeypatch):
    """Cut in either pass (the default tracks twice), a run resumes where it stopped and
    ends bit-identical to the uninterrupted run."""
    full = run_mod.run_recording(
        recording, tmp_path / "full", _cfg(), str(tiny_regressor_file), progress=False
    )
    ref = json.loads((tmp_path / "full" / "track.json").read_text())["frames"]
    real = run_mod.track_frame
    for stop_pass, partial, resumed in ((1, "cut1/pass1", 8), (2, "cut2", 3)):
        calls = {"at_5": 0}

        def stop_at_5(state, color, depth, cam, reg, cfg, i, *a, _stop=stop_pass, _c=calls):
            if i == 5:
                _c["at_5"] += 1
                if _c["at_5"] == _stop:
                    raise KeyboardInterrupt
            return real(state, color, depth, cam, reg, cfg, i, *a)

        out = tmp_path / f"cut{stop_pass}"
        monkeypatch.setattr(run_mod, "track_frame", stop_at_5)
        with pytest.raises(KeyboardInterrupt):
            run_mod.run_recording(recording, out, _cfg(), str(tiny_regressor_file), progress=False)
        assert not (out / "track.json").exists()
        assert (out / "pass1" / "track.json").exists() == (stop_pass == 2)
        lines = (tmp_path / partial / "track.partial.jsonl").read_text().splitlines()
        assert len(lines) == 1 + 5  # header + frames 0-4
        monkeypatch.setattr(run_mod, "track_frame", real)
        rest = run_mod.run_recording(
            recording, out, _cfg(), str(tiny_regressor_file), progress=False
        )
        assert rest.processed == resumed and full.processed == 8
        got = json.loads((out / "track.json").read_text())["frames"]
        # Bit-identical to the uninterrupted run, all but the timings.
        assert [{**f, "timing_ms": None} for f in got] == [{**f, "timing_ms": None} for f in ref]


def test_no_face_and_missing_depth(tmp_path, tiny_regressor_file):
    cam = PinholeCamera.from_fov(640, 480, 525.0)
    w = RecordingWriter(tmp_path / "wall", cam)
    rng = np.random.default_rng(0)
    for i in range(3):
        color = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
        depth = np.full((480, 640), 3.0, np.float32) if i != 1 else np.zeros((480, 640))
        w.write(i, color, depth)
    s = run_mod.run_recording(
        tmp_path / "wall", tmp_path / "o", _cfg(), str(tiny_regressor_file), progress=False
    )
    # Colour noise holds no face: the detector finds none, or the face mesh run on a chance
    # candidate (the finer windows search noise frames too) reads no face there.
    assert s.tracked == 0 and s.no_face + s.lost == 3 and s.no_face >= 1
    frames = json.loads((tmp_path / "o" / "track.json").read_text())["frames"]
    assert [f["has_depth"] for f in frames] == [True, False, True]
    assert all(f["message"] for f in frames)
    for f in frames:
        assert f["status"] == "no_face" or "face presence" in f["message"], f["message"]


def _rrd_frames(path) -> dict:
    """Entity path -> set of ``frame`` values logged to it; "static" -> static entity paths."""
    import rerun.chunk as rrc

    out: dict = {"static": set(), "timelines": set()}
    for ch in rrc.RrdReader(str(path)).store().stream():
        if ch.is_static:
            out["static"].add(str(ch.entity_path))
            continue
        out["timelines"].update(ch.timeline_names)
        rb = ch.to_record_batch()
        if "frame" in rb.schema.names:
            vals = rb.column("frame").to_pylist()
            out.setdefault(str(ch.entity_path), set()).update(int(v) for v in vals if v is not None)
    return out


def test_cli_run(recording, tmp_path, tiny_regressor_file, gltf_validator):
    rc = main(
        [
            "run",
            str(recording),
            "--out",
            str(tmp_path / "c"),
            "--regressor",
            str(tiny_regressor_file),
            "--set",
            "model.n_identity=5",
            "--set",
            "tracker.landmarks=regressor",
            # The procedural stand-in head is no face to the face mesh (presence 0.1-0.9 from
            # frame to frame); the evidence checks have their own tests on ICT renders.
            "--set",
            "tracker.evidence=none",
            # Every frame's images in run.rrd (tests/test_rrd.py checks the default rates).
            "--set",
            "export.rrd_image_every=1",
            "-q",
        ]
    )
    assert rc == 0 and (tmp_path / "c" / "track.json").is_file()
    # The stages after tracking: filtered depth, the fused and cleaned mesh, the rig.
    out = tmp_path / "c"
    track = json.loads((out / "track.json").read_text())
    tracked = [f["index"] for f in track["frames"] if f["status"] == "tracked"]
    pngs = sorted(p.name for p in (out / "depth_filtered").glob("*.png"))
    assert pngs == [f"{i:06d}.png" for i in tracked]
    for name in ("face.ply", "face.obj", "face.glb", "fused.ply"):
        assert (out / "mesh" / name).stat().st_size > 0
    assert (out / "rig.glb").is_file()
    assert len((out / "animation.csv").read_text().splitlines()) == 1 + len(track["frames"])
    live = (out / "animation_livelink.csv").read_text().splitlines()
    assert len(live) == 1 + len(track["frames"]) and live[0].startswith("Timecode,")
    # What the pipeline exports passes the Khronos validator with no error and no warning.
    for checked in gltf_validator(out / "rig.glb", out / "mesh" / "face.glb"):
        assert (checked["errors"], checked["warnings"]) == (0, 0), checked["messages"][:5]
    recon = json.loads((out / "recon.json").read_text())
    assert recon["frames_used"] == len(tracked) and recon["mesh"]["triangles"] > 100
    import cv2

    d = cv2.imread(str(out / "depth_filtered" / pngs[0]), cv2.IMREAD_UNCHANGED)
    # The rerun recording, read back with rerun's own reader.
    frames_of = _rrd_frames(out / "run.rrd")
    all_frames = set(range(len(track["frames"])))
    assert {"frame", "time"} <= frames_of["timelines"]
    assert frames_of["/world/camera/image/rgb"] == all_frames
    assert frames_of["/world/camera/image/depth"] == all_frames
    assert frames_of["/world/head"] >= set(tracked)
    assert frames_of["/world/camera/image/landmarks/model"] >= set(tracked)
    assert frames_of["/world/camera/image/filtered"] == set(tracked)
    assert frames_of["/world/cloud"] and frames_of["/world/icp"]
    name = track["expressions"][0]
    assert frames_of[f"/plots/expression/{name}"] == set(tracked)
    assert frames_of["/plots/energy/e3d_after"] == set(tracked)
    # The synthetic recording's true performance curves beside the tracked ones.
    assert frames_of["/plots/expression/jawOpen/true"] == all_frames
    assert "/plots/expression/cheekPuff_L/true" not in frames_of  # not a performance channel
    assert {"/world/camera", "/world/camera/image/landmarks", "/reconstruction/mesh"} <= set(
        frames_of["static"]
    )
    # Run again: the finished track is not redone, but the new recording still holds every
    # frame (re-logged from the track's records).
    args = ["run", str(recording), "--out", str(out), "--regressor", str(tiny_regressor_file)]
    reg_src = ["--set", "tracker.landmarks=regressor", "--set", "tracker.evidence=none"]
    reg_src += ["--set", "export.rrd_image_every=1"]
    assert main([*args, "--set", "model.n_identity=5", *reg_src, "-q"]) == 0
    again = _rrd_frames(out / "run.rrd")
    assert again["/world/camera/image/rgb"] == all_frames
    assert again["/world/head"] >= set(tracked)
    assert again["/world/camera/image/filtered"] == set(tracked)
    page = (out / "report.html").read_text()
    # 7 charts (rotation, translation x / y / z, weights, energies, timing), and one per
    # performance channel the model has, each with the truth.
    perf = [n for n in report.PERFORMANCE_PLOT if n in track["expressions"]]
    assert perf and page.count("<svg") == 7 + len(perf) and "data:image/png;base64," in page
    assert all(f"{n}: tracked and true" in page for n in perf)
    # The expression strip: colour crop, rig with the tracked and with the true weights.
    assert "colour, the rig with the tracked weights, with the true ones" in page
    strip = page[page.index("<h2>Expressions</h2>") :]
    assert strip.count("<figure>") - strip.count("raw depth (left)") == min(6, len(tracked))
    T_mm = 1000 * track["frames"][tracked[0]]["T"][2]
    assert d.dtype == np.uint16 and abs(int(d[d > 0].min()) - T_mm) < 150  # the face, in mm
    assert (
        main(
            [
                "run",
                str(recording),
                "--out",
                str(tmp_path / "d"),
                "--regressor",
                str(tmp_path / "missing.npz"),
                *reg_src,
                "-q",
            ]
        )
        == 2
    )
    # --regressor with the mediapipe source is a conflict, said before any work.
    assert main(["run", str(recording), "--out", str(tmp_path / "e"), *args[4:], "-q"]) == 2
    assert not (tmp_path / "e").exists()


@pytest.mark.parametrize(
    "override, message",
    [
        ("tracker.landmarks=dlib", "tracker.landmarks must be"),
        ("identity.pairs=icp", "identity.pairs must be"),
        ("fusion.region=body", "fusion.region must be"),
        ("refine.projective_iters=4", r"refine.projective_iters \(4\) must not exceed"),
        ("refine.projective_radius_px=-1", "refine.projective_radius_px must be"),
    ],
)
def test_unknown_choices_are_refused_with_the_valid_ones(
    recording, tmp_path, tiny_regressor_file, override, message
):
    """Refused when the settings are read, and by ``run_recording`` itself for a config built
    in code."""
    import dataclasses

    with pytest.raises(ValueError, match=message):
        load_config(overrides=["model.n_identity=5", override])
    import yaml

    key, value = override.split("=")
    section, name = key.split(".")
    cfg = _cfg()
    sub = dataclasses.replace(getattr(cfg, section), **{name: yaml.safe_load(value)})
    bad = dataclasses.replace(cfg, **{section: sub})
    with pytest.raises(ValueError, match=message):
        run_mod.run_recording(
            recording, tmp_path / "o", bad, str(tiny_regressor_file), progress=False
        )
    assert not (tmp_path / "o" / "track.json").exists()


def test_second_pass_tracks_again_with_the_first_pass_identity(
    recording, tmp_path, tiny_regressor_file
):
    """``tracker.second_pass``: OUT/pass1 holds the track with the identity adapting; the
    track in OUT is made again from the first frame with that track's final identity, fixed."""
    over = [
        "model.n_identity=5",
        "tracker.landmarks=regressor",
        "tracker.evidence=none",  # the procedural head is no face to the face mesh
    ]
    cfg = load_config(overrides=[*over, "tracker.second_pass=true"])
    out = tmp_path / "o"
    s = run_mod.run_recording(recording, out, cfg, str(tiny_regressor_file), progress=False)
    first = json.loads((out / "pass1" / "track.json").read_text())
    second = json.loads((out / "track.json").read_text())
    assert s.frames == 8 and s.processed == 8 and len(second["frames"]) == 8
    assert second["identity"] == first["identity"] and any(first["identity"])
    # The first pass is the plain run's track; the identity moved there and not in the second.
    plain = run_mod.run_recording(
        recording, tmp_path / "p", load_config(overrides=over), str(tiny_regressor_file), False
    )
    assert plain.tracked == first["run"]["tracked"]
    assert json.loads((tmp_path / "p" / "track.json").read_text())["identity"] == first["identity"]
    assert all(f.get("identity_delta", 0.0) == 0.0 for f in second["frames"])
    assert any(f.get("identity_delta", 0.0) > 0.0 for f in first["frames"])
    assert load_config(overrides=[]).tracker.second_pass is True
    # Done is done: a second call redoes neither pass.
    again = run_mod.run_recording(recording, out, cfg, str(tiny_regressor_file), progress=False)
    assert again.processed == 0 and again.tracked == s.tracked


def test_resume_restores_the_blink_readings_history(proc_model):
    def rec(status, eye):
        r = {
            "status": status,
            "state": {"identity": [0.0] * proc_model.n_id, "identity_frames": 3},
        }
        r["state"]["identity_done"] = False
        if status == "tracked":
            r.update(R=np.eye(3).tolist(), T=[0, 0, 1.5], e=[0.0] * proc_model.n_exp, D=None)
            r["state"]["eye_readings"] = eye
        return r

    recs = [rec("tracked", [9.0, 9.0, 9.0, 9.0]), rec("lost", None)]
    recs += [rec("tracked", [0.1 * k, None, 0.2 * k, None]) for k in range(5)]
    state = run_mod._restore_state(proc_model, recs, eye_window=3)
    assert len(state.eye_history) == 3  # the window, oldest first, not past the lost frame
    assert [c[0] for c in state.eye_history] == pytest.approx([0.2, 0.3, 0.4])
    assert [c[2] for c in state.eye_history] == pytest.approx([0.4, 0.6, 0.8])
    assert all(np.isnan(c[1]) for c in state.eye_history)  # JSON's null is a missing reading
    long = run_mod._restore_state(proc_model, recs, eye_window=45)
    assert len(long.eye_history) == 5


def test_run_reads_the_smile_from_the_image_when_asked(recording, tmp_path, tiny_regressor_file):
    """With ``tracker.read_smiles`` the track's ``e`` is finished with the image's smile
    readings (:func:`recon.smiles.smile_readings` of the recording's frames at the track's
    poses; rest from 3 frames here, any smile raised): the same weights as finishing the
    track's own ``e_raw`` with those readings, computed apart from the run, and not those
    finished without them."""
    from pipeline.io import open_recording
    from pipeline.run import subject_rig
    from recon import face_model as fm
    from recon.smiles import smile_readings
    from recon.smoothing import finish_expressions

    cfg = load_config(
        overrides=[
            "model.n_identity=5",
            "tracker.read_smiles=true",
            "tracker.smile_photo_rest_frames=3",
            "tracker.smile_min_frames=3",
            "tracker.smile_photo_gate=0.0",
        ]
    )
    run_mod.run_recording(recording, tmp_path / "o", cfg, str(tiny_regressor_file), progress=False)
    track = json.loads((tmp_path / "o" / "track.json").read_text())
    fr = track["frames"]
    st, rs = [f["status"] for f in fr], [f["restarted"] for f in fr]
    assert st.count("tracked") >= 4
    rec = open_recording(recording)
    rig = subject_rig(fm.procedural_face_model(5), track["identity"])
    params = [
        (np.asarray(f["R"]), np.asarray(f["T"]), np.asarray(f["e_raw"])) if "e_raw" in f else None
        for f in fr
    ]
    names = track["expressions"]
    smiles = smile_readings(
        lambda i: (rec[i].color, rec[i].camera), rig, params, st, rs, names, 151, 3
    )
    assert np.isfinite(smiles[[i for i, s in enumerate(st) if s == "tracked"]]).any()
    raw = [None if p is None else p[2] for p in params]
    times, eyes = [f["time_s"] for f in fr], [f.get("eyes") for f in fr]
    want = finish_expressions(times, st, rs, raw, eyes, names, cfg.tracker, smiles)
    for f, w in zip(fr, want, strict=True):
        if w is not None:
            np.testing.assert_allclose(f["e"], w, atol=1e-9)
    plain = finish_expressions(times, st, rs, raw, eyes, names, cfg.tracker)
    assert any(w is not None and not np.allclose(w, q) for w, q in zip(want, plain, strict=True))
