"""Derive the 68-point corrections of recon/mediapipe_landmarks.py (``MP_68_OFFSET``).

The face mesh's points nearest to the iBUG landmarks (``MP_TO_68``, chosen on renders) are not
where a person annotates them on real photographs (brows sit higher, eye corners further out).
This measures, on the *training* split of dlib's annotated photographs only
(``faces-68/training_with_face_landmarks.xml``: 18 faces, each at 30 / 40 / 55 / 80 px wide as
``facerecon bench real`` frames them), each landmark's median offset from the mapped mesh point
in the face's own frame (x along the mesh's outer eye corners, y perpendicular, in units of their
distance), and prints the array. The benchmark reports the testing split apart.
With ``--attention`` the points are the attention model's (``tracker.mesh_attention``), which
re-reads the lips and eyes, and the array printed is ``MP_68_OFFSET_ATTENTION``.
Run: .venv/bin/python scripts/derive_mediapipe_offsets.py [--attention] [DATA_DIR]
"""

import dataclasses
import sys
from pathlib import Path

import numpy as np

from pipeline.bench_real import FACE_WIDTHS_PX, face_frame, load_faces68
from recon.config import TrackerConfig
from recon.mediapipe_landmarks import MP_TO_68, MediapipeSource, face_frame_axes


def main() -> None:
    args = [a for a in sys.argv[1:] if a != "--attention"]
    attention = len(args) < len(sys.argv) - 1
    folder = Path(args[0] if args else "../shared/data") / "faces-68"
    tc = dataclasses.replace(
        TrackerConfig(), mesh_offsets=False, mesh_attention=attention, mesh_attention_max_roi_px=0
    )
    src = MediapipeSource(tc)
    offs = []
    for face in load_faces68(folder):
        if face.split != "training":
            continue
        for w in FACE_WIDTHS_PX:
            rgb, gt = face_frame(face, w)
            m = src.mesh(rgb, None)
            if m is None or m.presence < 0.5:
                continue
            pts = m.attention if attention else m.points
            if pts is None:
                continue
            l68 = pts[MP_TO_68, :2]
            origin, ux, uy, scale = face_frame_axes(pts)
            d = gt - l68
            offs.append(np.stack([d @ ux, d @ uy], axis=1) / scale)
    med = np.median(np.asarray(offs), axis=0)
    print(f"# {len(offs)} frames")
    print(("MP_68_OFFSET_ATTENTION" if attention else "MP_68_OFFSET") + " = np.array([")
    for k in range(0, 68, 4):
        print("    " + " ".join(f"[{x:+.4f}, {y:+.4f}]," for x, y in med[k : k + 4]))
    print("])")


if __name__ == "__main__":
    main()
