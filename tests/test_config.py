import pytest
import yaml

from pipeline.config import (
    PRESET_DIR,
    ConfigError,
    load_config,
    parse_override,
    save_config,
    to_dict,
)
from recon.config import Config


def test_defaults():
    cfg = load_config()
    assert cfg == Config()
    assert cfg.model.n_identity == 50 and cfg.synth.camera.focal_px == 525.0


def test_preset_then_extra_then_override(tmp_path):
    p = tmp_path / "p.yaml"
    p.write_text("synth:\n  frames: 7\n  distance_m: 2.5\n  noise:\n    enabled: false\n")
    cfg = load_config(str(p), ["synth.frames=9"], extra={"synth": {"distance_m": 1.75}})
    assert cfg.synth.frames == 9  # override beats preset
    assert cfg.synth.distance_m == 1.75  # CLI flag beats preset
    assert cfg.synth.noise.enabled is False  # preset beats default
    assert cfg.synth.seed == 0


def test_named_presets_load():
    assert load_config("demo").synth.frames == 30
    assert load_config("noiseless").synth.noise.enabled is False
    assert load_config("default") == Config()


def test_unknown_keys_and_bad_types_are_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown config key\(s\) \['frame'\] at synth"):
        load_config(overrides=["synth.frame=3"])
    with pytest.raises(ConfigError, match="synth.frames: expected an integer"):
        load_config(overrides=["synth.frames=many"])
    with pytest.raises(ConfigError, match="expected true or false"):
        load_config(overrides=["synth.noise.enabled=3"])
    with pytest.raises(ConfigError, match="key.path=value"):
        parse_override("synth.frames")
    with pytest.raises(ConfigError, match="not found"):
        load_config("no-such-preset")
    bad = tmp_path / "bad.yaml"
    bad.write_text("- a list\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_config(str(bad))


def test_integers_are_accepted_for_floats():
    assert load_config(overrides=["synth.distance_m=2"]).synth.distance_m == 2.0


def test_saved_config_reloads_identically(tmp_path):
    cfg = load_config(overrides=["synth.seed=42", "model.n_identity=30"])
    save_config(cfg, tmp_path / "c.yaml")
    assert yaml.safe_load((tmp_path / "c.yaml").read_text()) == to_dict(cfg)
    assert load_config(str(tmp_path / "c.yaml")) == cfg


def test_openmp_threads_sleep_when_idle_unless_the_user_says_otherwise():
    """Importing the project sets OMP_WAIT_POLICY before Open3D / numba load; a user's value
    wins."""
    import os
    import subprocess
    import sys

    code = "import pipeline, open3d, os; print(os.environ['OMP_WAIT_POLICY'])"
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "PASSIVE", out.stderr
    env["OMP_WAIT_POLICY"] = "ACTIVE"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "ACTIVE", out.stderr


def test_every_setting_is_checked_before_any_work():
    """Out-of-range settings are refused with the key, the value and what it must be; the
    choice lists are the ones the stages use."""
    from pipeline.config import CHOICES
    from recon.fusion import REGIONS
    from recon.identity import PAIRS
    from recon.synth import EXPRESSION_MOTIONS

    for override, message in (
        ("depth_filter.iterations=-5", "depth_filter.iterations must be a number of at least 0"),
        ("fusion.voxel_size_m=-0.002", "fusion.voxel_size_m must be a number above 0"),
        ("recording.depth_scale=0", "recording.depth_scale must be a number above 0"),
        ("synth.fps=.nan", "synth.fps must be a finite number"),
        ("tracker.min_presence=1.5", "tracker.min_presence must be a number from 0 to 1"),
        ("identity.max_turn_deg=200", "identity.max_turn_deg must be an angle from 0 to 180"),
        ("mesh.taubin_mu=0.5", "mesh.taubin_mu must be a number below 0"),
        ("regressor.radii_m=[0.01, -0.02]", "regressor.radii_m must be a number above 0"),
        ("tracker.landmarks=dlib", "tracker.landmarks must be one of"),
        ("identity.min_frames=200", r"identity.min_frames \(200\) must not exceed"),
        ("refine.projective_iters=9", r"refine.projective_iters \(9\) must not exceed"),
    ):
        with pytest.raises(ConfigError, match=message):
            load_config(overrides=[override])
    assert set(CHOICES["fusion.region"]) == set(REGIONS)
    assert set(CHOICES["identity.pairs"]) == set(PAIRS)
    assert set(CHOICES["synth.expression_motion"]) == set(EXPRESSION_MOTIONS)
    for preset in PRESET_DIR.glob("*.yaml"):  # every shipped preset is valid
        load_config(str(preset))
    assert load_config(overrides=["synth.seed=-3"]).synth.seed == -3


def test_speed_settings_leave_the_fingerprints_alone(tmp_path):
    """How much memory a run keeps frames in changes no output, so finished work is not
    redone for it; a setting that changes the output does change the fingerprint."""
    from pipeline.batch import settings_fingerprint
    from pipeline.run import _fingerprint

    base = load_config(None)
    more = load_config(None, ["recording.frame_cache_mb=0"])
    other = load_config(None, ["recording.depth_scale=5000"])
    rec = tmp_path / "rec"
    assert _fingerprint(rec, 10, base, "k") == _fingerprint(rec, 10, more, "k")
    assert _fingerprint(rec, 10, base, "k") != _fingerprint(rec, 10, other, "k")
    assert settings_fingerprint(base, []) == settings_fingerprint(more, [])
    assert settings_fingerprint(base, []) != settings_fingerprint(other, [])
