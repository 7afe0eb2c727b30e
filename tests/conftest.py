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
