"""Shared fixtures: small known-answer inputs and the real ICT-FaceKit through its path."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from recon import face_model as fm
from recon.camera import PinholeCamera

ROOT = Path(__file__).resolve().parent.parent
SHARED_ZIP = ROOT.parent / "shared" / "ict-facekit" / "ICT-FaceKit-master.zip"

RTOL32 = 1e-5
"""Relative tolerance for float32 results."""


@pytest.fixture(scope="session")
def ict_path() -> str:
    """ICT-FaceKit as a user points the project at it: $FACERECON_ICT_DIR, else the shared zip.

    CI has ../shared, so this never skips: a missing model is a failure.
    """
    p = os.environ.get(fm.ENV_ICT_DIR) or str(SHARED_ZIP)
    assert Path(p).exists(), f"ICT-FaceKit not found at {p}; set {fm.ENV_ICT_DIR}"
    return p


@pytest.fixture(scope="session")
def ict_model(ict_path: str) -> fm.FaceModel:
    return fm.load_ict_facekit(ict_path, n_identity=50, progress=False)


@pytest.fixture(scope="session")
def proc_model() -> fm.FaceModel:
    return fm.procedural_face_model()


@pytest.fixture
def cam_asym() -> PinholeCamera:
    """Asymmetric intrinsics: fx != fy, cx != cy, W != H, so any transposition fails."""
    return PinholeCamera(fx=410.0, fy=455.0, cx=83.3, cy=57.8, width=160, height=112)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture(scope="session")
def tiny_regressor(proc_model):
    """A small regressor trained on procedural renders: (cfg, rigs, samples, regressor)."""
    from recon.config import RegressorConfig, SynthConfig
    from recon.regressor import train_regressor
    from recon.training_data import render_training_set

    cfg = RegressorConfig(
        n_subjects=3,
        images_per_subject=8,
        augment=4,
        stages=2,
        n_features=60,
        n_trees=3,
        tree_depth=3,
        ridge=10.0,
        min_distance_m=1.0,
        max_distance_m=1.4,
    )
    rigs, samples = render_training_set(proc_model, proc_model, cfg, SynthConfig(), progress=False)
    cam = PinholeCamera.from_fov(640, 480, 525.0)
    return cfg, rigs, samples, train_regressor(proc_model, rigs, samples, cam, cfg, progress=False)


@pytest.fixture(scope="session")
def tiny_regressor_file(tiny_regressor, tmp_path_factory):
    from pipeline.train import save_regressor

    path = tmp_path_factory.mktemp("reg") / "tiny.npz"
    save_regressor(tiny_regressor[3], path)
    return path


@pytest.fixture(scope="session")
def gltf_validator():
    """The Khronos glTF-Validator (npm ``gltf-validator`` under Node, installed in web/ by
    scripts/bootstrap.sh): a function of paths returning each file's report (errors, warnings,
    infos, hints, messages)."""
    import json
    import shutil
    import subprocess

    script = ROOT / "web" / "validate.mjs"
    assert shutil.which("node"), "node is missing: run `make setup` (scripts/bootstrap.sh)"
    assert (ROOT / "web" / "node_modules" / "gltf-validator").is_dir(), (
        "web/node_modules/gltf-validator is missing: run `make setup` (scripts/bootstrap.sh)"
    )

    def validate(*paths) -> list[dict]:
        p = subprocess.run(
            ["node", str(script), *map(str, paths)], capture_output=True, text=True, timeout=300
        )
        assert p.returncode in (0, 1), p.stderr
        return [json.loads(line) for line in p.stdout.splitlines()]

    return validate
