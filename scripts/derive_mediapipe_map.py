"""Derive the mediapipe face-mesh -> 68-point map used by recon/mediapipe_landmarks.py.

Renders noiseless ICT-FaceKit subjects at 0.9 m (faces ~120 px), runs mediapipe's face mesh on
face crops, and for every landmark of the 68-point scheme picks the mesh point nearest to the
ground truth on average. ICT-FaceKit's landmark vertices follow the iBUG definition, so the map
follows it too. Run: FACERECON_ICT_DIR=... .venv/bin/python scripts/derive_mediapipe_map.py
"""

import dataclasses
import os

import numpy as np

from recon import face_model as fm
from recon import synth
from recon.config import SynthConfig
from recon.mediapipe_landmarks import MediapipeLandmarker


def main() -> None:
    model = fm.load_ict_facekit(os.environ[fm.ENV_ICT_DIR], n_identity=100, progress=False)
    mp = MediapipeLandmarker()
    pts, gts = [], []
    for seed in range(5):
        cfg = SynthConfig(
            frames=10,
            distance_m=0.9,
            seed=2000 + seed,
            max_yaw_deg=20,
            max_pitch_deg=10,
            max_roll_deg=10,
            noise=dataclasses.replace(SynthConfig().noise, enabled=False),
        )
        _, _, frames = synth.synthesize(model, cfg)
        for f in frames:
            lm = f.landmarks_2d
            box = (*lm.min(0), *lm.max(0))
            mesh = mp.mesh_points(f.color, box)
            if mesh is not None:
                pts.append(mesh)
                gts.append(lm)
    P, G = np.array(pts), np.array(gts)
    dist = np.linalg.norm(P[:, None] - G[:, :, None], axis=-1).mean(0)  # (68, 468)
    print(f"{len(P)} faces; map = {dist.argmin(1).tolist()}")
    print("mean distance per landmark (px):", np.round(dist.min(1), 1).tolist())


if __name__ == "__main__":
    main()
