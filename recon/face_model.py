"""Blendshape face model (paper sec. 2.1, eq. 1-4).

Two backends give one model type, :class:`FaceModel`:

- :class:`LinearBasis`, ICT-FaceKit's linear model: ``B_0 = neutral + sum_i w_i Delta_id_i`` and
  identity-independent expression deltas ``B_j - B_0 = Delta_exp_j``. This is eq. 3 with
  eq. 2 in its linear special case.
- :class:`BilinearBasis`, the paper's FaceWarehouse-style reduced core tensor ``C_r`` of shape
  (N_v, 3, N_id, N_e) with pre-computed expression weight vectors ``u_exp_j`` (eq. 1-2).

Both produce :class:`Blendshapes` for an identity (eq. 2); blending with weights ``e`` in [0, 1]
is eq. 3 and the rigid transform ``S = R V + T`` is eq. 4 (:func:`transform`).

Convention: model frame x towards the subject's left, y up, z out of the face, metres. Landmarks
follow the 68-point iBUG / Multi-PIE order; the jaw-line points 0-16 slide along horizontal strips
of contour candidates and take the silhouette point for the current pose
(:func:`contour_landmark_indices`).

Loading ICT-FaceKit reads OBJ files (the one place in ``recon/`` that touches files, as DESIGN.md
assigns it); the parsed arrays are cached as ``.npz`` keyed by the source files.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import re
import zipfile
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from recon import atomic
from recon.geometry import polyline_distance, vertex_normals

log = logging.getLogger(__name__)

ENV_ICT_DIR = "FACERECON_ICT_DIR"
ENV_CACHE_DIR = "FACERECON_CACHE_DIR"
ICT_HELP = (
    "Download ICT-FaceKit once (MIT licence): `git clone https://github.com/ICT-VGL/ICT-FaceKit` "
    "or GitHub's 'Download ZIP' of that repository, then set the environment variable "
    f"{ENV_ICT_DIR} (or model.ict_dir in the config) to the folder or the .zip."
)
_CACHE_VERSION = 1
_CM_TO_M = 0.01

# Vertex ranges of ICT-FaceKit's full head (upstream README), end exclusive.
ICT_RANGES = {
    "face": (0, 9409),
    "head_neck": (9409, 11248),
    "mouth_socket": (11248, 13294),
    "eye_sockets": (13294, 14062),
    "gums_tongue": (14062, 17039),
    "teeth": (17039, 21451),
    "eyeballs": (21451, 24591),
    "iris_r": (22221, 23021),
    "iris_l": (23791, 24591),
    "eye_cards": (24591, 25351),
    "eyelashes": (25351, 26719),
}

# Per-vertex material labels used for albedo (recon.synth) and render masks.
SKIN, LIPS, BROWS, SCLERA, IRIS, TEETH, MOUTH, PUPIL = range(8)
LABEL_NAMES = ("skin", "lips", "brows", "sclera", "iris", "teeth", "mouth", "pupil")

IRIS_HALF_ANGLE_DEG = 27.0
"""The visible iris of an ICT-FaceKit eyeball: its outer surface within this angle of the gaze
axis, where the cornea's bulge ends (the eyeball's radius falls from 16.7 mm at the apex to the
sphere's 15.2 mm at 27-30 deg)."""
PUPIL_HALF_ANGLE_DEG = 10.0
"""The pupil: the outer surface within this angle of the gaze axis (about 3 mm radius)."""

JAW = np.arange(17)
"""Indices of the sliding jaw-line landmarks in the 68-point scheme."""

PERFORMANCE_WEIGHTS = (
    "jawOpen", "mouthSmile_L", "mouthSmile_R", "mouthFunnel", "mouthPucker", "eyeBlink_L",
    "eyeBlink_R", "browInnerUp_L", "browInnerUp_R", "browOuterUp_L", "browOuterUp_R",
    "browDown_L", "browDown_R", "mouthLeft", "mouthRight", "mouthClose",
)  # fmt: skip
"""The expression weights that carry a performance (talking, smiles, blinks, brows): what the
benchmark scores channel by channel, the synthetic performances move and
``refine.alpha_e_performance`` weighs."""
HELD_WEIGHTS = (
    "mouthSmile_L", "mouthSmile_R", "browInnerUp_L", "browInnerUp_R", "browOuterUp_L",
    "browOuterUp_R", "browDown_L", "browDown_R", "mouthLeft", "mouthRight",
)  # fmt: skip
"""The performance weights a face holds rather than flicks: smiles, brow raises and frowns,
the mouth drawn aside (held for tenths of a second to seconds, against a syllable's jaw or lip
of 0.1-0.5 s and a blink of 0.1-0.3 s); their curves are smoothed over a longer time
(``tracker.expression_smoothing_held_s``)."""
BROW_WEIGHTS = (
    "browInnerUp_L", "browInnerUp_R", "browOuterUp_L", "browOuterUp_R", "browDown_L", "browDown_R",
)  # fmt: skip
"""The brow weights: the faintest in the landmarks (1-2 px a unit at 2 m, which the face mesh
reports at a third to a half), whose sparse prior falls with distance
(``refine.e_l1_brow_ref_m``)."""
SMILE_WEIGHTS = ("mouthSmile_L", "mouthSmile_R")
"""The smile's weights (``refine.e_l1_smile_scale``)."""
MOUTH_REST_WEIGHTS = ("jawOpen", "mouthLeft", "mouthRight")
"""The jaw's opening and the mouth's sideways shift, which some faces read a little of at rest,
all through a recording (``tracker.rest_mouth``)."""
FROWN_WEIGHTS = ("browDown_L", "browDown_R")
"""The frown, among the brows: the face mesh hardly follows it, and little reads it falsely
(``refine.e_l1_brow_down_scale``)."""


@functools.lru_cache(maxsize=64)
def name_mask(names: tuple[str, ...], group: tuple[str, ...]) -> np.ndarray:
    """(N_e,) bool: which of the expression ``names`` are in ``group`` (read-only, cached)."""
    m = np.array([n in group for n in names])
    m.flags.writeable = False
    return m


MOUTH_SHAPE_WEIGHTS = ("mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight")
"""The mouth's shapes short of opening it: lips rounded and pushed out, the mouth drawn to a
side. Their landmark motion is small (the face mesh reports a pucker's at 0.42 of the true
motion, the others' at 0.53-0.74) beside the mesh's jitter of the mouth's points, which they
read as false activity; their sparse prior is stronger (``refine.e_l1_mouth_scale``)."""
CHIN = 8


class FaceModelError(RuntimeError):
    """A face model could not be found, read or built; the message says what to do."""


# --------------------------------------------------------------------------------------------
# Blendshapes and bases (eq. 1-3)


@dataclass(frozen=True)
class Blendshapes:
    """A subject's expression blendshapes (eq. 2), optionally restricted to a vertex subset.

    Attributes:
        B0: (n, 3) float32, metres, model frame: the neutral shape ``B_0``.
        dB: (N_e, n, 3) float32, metres: ``B_j - B_0`` for j = 1..N_e.
        idx: (n,) int64 vertex indices into the full model these rows are, or None for all.
    """

    B0: np.ndarray
    dB: np.ndarray
    idx: np.ndarray | None = None

    @property
    def n_exp(self) -> int:
        return int(self.dB.shape[0])

    @property
    def dB_flat(self) -> np.ndarray:
        """(N_e, 3 n) view of ``dB``: eq. 3 is ``B0.ravel() + e @ dB_flat``."""
        return self.dB.reshape(self.dB.shape[0], -1)

    def blend(self, e: np.ndarray) -> np.ndarray:
        """Eq. 3: ``V = B_0 + sum_j (B_j - B_0) e_j``; returns (n, 3) float32.

        Args:
            e: (N_e,) expression weights; the model is meant for e in [0, 1].
        """
        e = np.asarray(e, dtype=np.float32)
        if e.shape != (self.n_exp,):
            raise ValueError(f"expected {self.n_exp} expression weights, got shape {e.shape}")
        return (self.B0.reshape(-1) + e @ self.dB_flat).reshape(-1, 3)

    @cached_property
    def dB_rows(self) -> np.ndarray:
        """(n, 3, N_e) copy of ``dB`` with each vertex's deltas contiguous: picking a few
        rows is then a block copy instead of N_e strided gathers (made on first use)."""
        return np.ascontiguousarray(self.dB.transpose(1, 2, 0))

    def blend_rows(self, e: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Eq. 3 on some rows only: ``blend(e)[rows]`` without blending the rest, (k, 3)."""
        e = np.asarray(e, dtype=np.float32)
        return self.B0[rows] + self.dB_rows[rows] @ e

    def subset(self, idx: np.ndarray) -> Blendshapes:
        """The same blendshapes on a vertex subset (contiguous copies, for fast eq. 3)."""
        idx = np.asarray(idx, dtype=np.int64)
        full = idx if self.idx is None else self.idx[idx]
        dB = np.ascontiguousarray(self.dB_rows[idx].transpose(2, 0, 1))
        return Blendshapes(np.ascontiguousarray(self.B0[idx]), dB, full)


@dataclass(frozen=True)
class LinearBasis:
    """Linear identity and expression model (ICT-FaceKit).

    Attributes:
        neutral: (N_v, 3) float32, metres: the mean neutral face.
        id_deltas: (N_id, N_v, 3) float32, metres: identity modes at +1 standard deviation.
        exp_deltas: (N_e, N_v, 3) float32, metres: expression shapes minus the neutral.
    """

    neutral: np.ndarray
    id_deltas: np.ndarray
    exp_deltas: np.ndarray

    @property
    def n_vertices(self) -> int:
        return int(self.neutral.shape[0])

    @property
    def n_id(self) -> int:
        return int(self.id_deltas.shape[0])

    @property
    def n_exp(self) -> int:
        return int(self.exp_deltas.shape[0])

    def neutral_shape(self, w_id: np.ndarray) -> np.ndarray:
        """``B_0`` for identity weights ``w_id`` (N_id,): (N_v, 3) float32."""
        w = np.asarray(w_id, dtype=np.float32)
        flat = self.id_deltas.reshape(self.n_id, -1)
        return (self.neutral.reshape(-1) + w @ flat).reshape(-1, 3)

    def blendshapes(self, w_id: np.ndarray) -> Blendshapes:
        """Eq. 2 for the linear model: the subject's neutral plus the shared expression deltas."""
        return Blendshapes(self.neutral_shape(w_id), self.exp_deltas)

    def shape(self, w_id: np.ndarray, w_exp: np.ndarray) -> np.ndarray:
        """Eq. 1: the face for identity ``w_id`` and expression ``w_exp`` (here: weights e)."""
        return self.blendshapes(w_id).blend(w_exp)

    def identity_jacobian(self, w_exp: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        """d shape / d w_id at expression ``w_exp``: (N_id, n, 3); constant for this model."""
        return self.id_deltas if idx is None else self.id_deltas[:, idx]


@dataclass(frozen=True)
class BilinearBasis:
    """Bilinear reduced core tensor (paper eq. 1-2, FaceWarehouse style).

    Attributes:
        core: (N_v, 3, N_id, N_core_e) float32, metres: ``C_r``.
        u_exp: (N_e + 1, N_core_e) float32: pre-computed expression weight vectors ``u_exp_j``;
            row 0 gives the neutral expression ``B_0``, rows 1.. the blendshapes ``B_j``.
    """

    core: np.ndarray
    u_exp: np.ndarray

    def __post_init__(self) -> None:
        if self.core.ndim != 4 or self.core.shape[1] != 3:
            raise ValueError(f"core tensor must be (N_v, 3, N_id, N_e), got {self.core.shape}")
        if self.u_exp.ndim != 2 or self.u_exp.shape[1] != self.core.shape[3]:
            raise ValueError(
                f"u_exp must be (N_blend, {self.core.shape[3]}), got {self.u_exp.shape}"
            )

    @property
    def n_vertices(self) -> int:
        return int(self.core.shape[0])

    @property
    def n_id(self) -> int:
        return int(self.core.shape[2])

    @property
    def n_exp(self) -> int:
        return int(self.u_exp.shape[0] - 1)

    def shape(self, w_id: np.ndarray, w_exp: np.ndarray) -> np.ndarray:
        """Eq. 1: ``V = C_r x_2 w_id^T x_3 w_exp^T``; (N_v, 3) float32."""
        return np.einsum("vcie,i,e->vc", self.core, w_id, w_exp).astype(np.float32)

    def blendshapes(self, w_id: np.ndarray) -> Blendshapes:
        """Eq. 2: ``B_j = C_r x_2 w_id^T x_3 u_exp_j^T`` for all j; returned as B_0 and deltas."""
        core_id = np.einsum("vcie,i->vce", self.core, np.asarray(w_id, dtype=np.float32))
        B = np.einsum("vce,je->jvc", core_id, self.u_exp).astype(np.float32)  # (N_e+1, N_v, 3)
        return Blendshapes(np.ascontiguousarray(B[0]), np.ascontiguousarray(B[1:] - B[0]))

    def identity_jacobian(self, w_exp: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        """d shape / d w_id at expression ``w_exp``: ``C_r x_3 w_exp^T`` as (N_id, n, 3)."""
        core = self.core if idx is None else self.core[idx]
        return np.einsum("vcie,e->ivc", core, np.asarray(w_exp, dtype=np.float32))

    def expression_vector(self, e: np.ndarray) -> np.ndarray:
        """gamma of eq. 13: ``(1 - sum e) u_exp_0 + sum_j e_j u_exp_j``, (N_core_e,)."""
        e = np.asarray(e, dtype=np.float32)
        return (1.0 - e.sum()) * self.u_exp[0] + e @ self.u_exp[1:]


Basis = LinearBasis | BilinearBasis


# --------------------------------------------------------------------------------------------
# The model type


@dataclass(frozen=True)
class VertexSets:
    """Vertex index subsets of a model, each (n,) int64.

    Attributes:
        face: the face area (forehead to chin, ear to ear).
        head: face plus the rest of the head and the neck skin.
        fit: vertices used for fitting (ICP, identity); a subset of ``head``.
        eyes: eyeballs.
        teeth: teeth, gums, tongue and the mouth socket.
        render: every vertex that is drawn when the model is rendered.
    """

    face: np.ndarray
    head: np.ndarray
    fit: np.ndarray
    eyes: np.ndarray
    teeth: np.ndarray
    render: np.ndarray


@dataclass(frozen=True)
class FaceModel:
    """A blendshape face model: geometry basis, topology, landmarks and vertex sets.

    Attributes:
        name: short name ("ict-facekit", "procedural", ...).
        source: where it came from (a path, or "built-in procedural model").
        basis: the linear or bilinear shape basis.
        triangles: (F, 3) int32, all triangles, counter-clockwise seen from outside.
        render_triangles: (F_r, 3) int32, the triangles drawn by the renderer (no eyelashes or
            transparent eye cards).
        expression_names: the N_e expression names (ARKit names for ICT-FaceKit).
        landmark_idx: (68,) int64, landmark vertices in iBUG order (jaw as in the frontal pose).
        contour_candidates: 17 arrays of vertex indices, one per jaw-line landmark, ordered from
            the landmark's own vertex towards the front of the face; the silhouette rule picks one.
        sets: vertex subsets.
        labels: (N_v,) uint8 material label per vertex (SKIN, LIPS, ...).
        is_procedural: True for the small built-in model that stands in for ICT-FaceKit.
    """

    name: str
    source: str
    basis: Basis
    triangles: np.ndarray
    render_triangles: np.ndarray
    expression_names: tuple[str, ...]
    landmark_idx: np.ndarray
    contour_candidates: tuple[np.ndarray, ...]
    sets: VertexSets
    labels: np.ndarray
    is_procedural: bool = False

    @property
    def n_vertices(self) -> int:
        return self.basis.n_vertices

    @property
    def n_id(self) -> int:
        return self.basis.n_id

    @property
    def n_exp(self) -> int:
        return self.basis.n_exp

    def blendshapes(self, w_id: np.ndarray | None = None) -> Blendshapes:
        """Eq. 2: the expression blendshapes of identity ``w_id`` (zeros: the mean face)."""
        w = np.zeros(self.n_id, np.float32) if w_id is None else np.asarray(w_id, np.float32)
        if w.shape != (self.n_id,):
            raise ValueError(f"expected {self.n_id} identity weights, got shape {w.shape}")
        return self.basis.blendshapes(w)

    def shape(self, w_id: np.ndarray | None, e: np.ndarray) -> np.ndarray:
        """Eq. 3 on all vertices: (N_v, 3) float32, model frame, metres."""
        return self.blendshapes(w_id).blend(e)

    def describe(self) -> str:
        kind = "PROCEDURAL stand-in model" if self.is_procedural else "face model"
        return (
            f"{kind} '{self.name}' from {self.source}: {self.n_vertices} vertices, "
            f"{self.n_id} identity modes, {self.n_exp} expressions"
        )


def transform(V: np.ndarray, R: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Eq. 4: ``S = R V + T``; (n, 3) model-frame points to the camera frame."""
    return (np.asarray(V) @ np.asarray(R).T + np.asarray(T).reshape(1, 3)).astype(np.float32)


def contour_landmark_indices(
    model: FaceModel,
    V: np.ndarray,
    R: np.ndarray,
    T: np.ndarray,
    project: Callable[[np.ndarray], np.ndarray],
    rows: np.ndarray | None = None,
) -> np.ndarray:
    """The 68 landmark vertices of ``model`` for a pose, with jaw points 0-16 on the silhouette
    (:func:`silhouette_landmark_indices` with the model's landmarks and contour candidates)."""
    return silhouette_landmark_indices(
        model.landmark_idx, model.contour_candidates, V, R, T, project, rows
    )


def silhouette_landmark_indices(
    landmark_idx: np.ndarray,
    contour_candidates: Sequence[np.ndarray],
    V: np.ndarray,
    R: np.ndarray,
    T: np.ndarray,
    project: Callable[[np.ndarray], np.ndarray],
    rows: np.ndarray | None = None,
) -> np.ndarray:
    """The 68 landmark vertices for a pose, with jaw points 0-16 on the silhouette.

    For each jaw landmark the candidates run along a horizontal strip from the landmark's own
    vertex towards the front of the face. Seen from the camera, the candidate that lies farthest
    outwards (along the head's projected lateral axis) is the occluding contour when the side
    turns away, and the landmark's own vertex while it is still visible (on a convex strip the
    outward image coordinate rises up to the silhouette and falls behind it).

    Args:
        landmark_idx: (68,) landmark vertices in iBUG order (jaw as in the frontal pose).
        contour_candidates: 17 vertex arrays, one per jaw landmark
            (:func:`build_contour_candidates`).
        V: (N_v, 3) current shape in the model frame (eq. 3), metres; or, with ``rows``, the
            shape of a vertex subset that holds every landmark and contour candidate.
        R, T: head pose (eq. 4).
        project: maps (n, 3) camera-frame points to (n, 2) pixels.
        rows: optional (N_v,) int map from model vertex to row of ``V`` (-1 where absent).

    Returns:
        (68,) int64 vertex indices.
    """
    idx = np.array(landmark_idx, np.int64)
    at = (lambda i: V[i]) if rows is None else (lambda i: V[rows[i]])
    R = np.asarray(R, np.float64)
    T = np.asarray(T, np.float64).reshape(3)
    origin = project(T[None])[0]
    for k, cand in enumerate(contour_candidates):
        if len(cand) < 2:
            continue
        side = 1.0 if at(landmark_idx[k])[0] >= 0 else -1.0
        lateral = project((T + R @ np.array([side * 0.05, 0.0, 0.0]))[None])[0] - origin
        norm = np.linalg.norm(lateral)
        if norm < 1e-9:
            continue
        uv = project(transform(at(cand), R, T))
        idx[k] = cand[int(np.argmax(uv @ (lateral / norm)))]
    return idx


def build_contour_candidates(
    V: np.ndarray,
    landmark_idx: np.ndarray,
    face_idx: np.ndarray,
    band_m: float,
    n_candidates: int = 12,
) -> tuple[np.ndarray, ...]:
    """Horizontal strips of jaw-line contour candidates from a neutral shape.

    For jaw landmark k (not the chin), take face vertices within ``band_m`` of the landmark's
    height on the same side, measure their azimuth about the vertical axis through the face's
    centre, and keep one vertex per azimuth bin between the landmark (first) and the midline.
    """
    face = np.asarray(face_idx)
    P = V[face]
    centre_z = float(np.median(V[landmark_idx[JAW], 2])) - 0.5 * float(np.ptp(P[:, 0]))
    az_all = np.arctan2(np.abs(P[:, 0]), P[:, 2] - centre_z)
    out = []
    for k in JAW:
        lm = int(landmark_idx[k])
        p = V[lm]
        if k == CHIN or abs(p[0]) < 1e-6:
            out.append(np.array([lm], np.int64))
            continue
        side = np.sign(p[0])
        az_lm = float(np.arctan2(abs(p[0]), p[2] - centre_z))
        sel = (np.abs(P[:, 1] - p[1]) < band_m) & (np.sign(P[:, 0]) == side) & (az_all < az_lm)
        cand = [lm]
        if np.any(sel):
            verts, az, dy = face[sel], az_all[sel], np.abs(P[sel, 1] - p[1])
            edges = np.linspace(az_lm, 0.0, n_candidates + 1)
            for hi, lo in zip(edges[:-1], edges[1:], strict=True):
                b = (az <= hi) & (az > lo)
                if np.any(b):
                    cand.append(int(verts[b][np.argmin(dy[b])]))
        out.append(np.array(list(dict.fromkeys(cand)), np.int64))
    return tuple(out)


def label_regions(
    V: np.ndarray,
    landmark_idx: np.ndarray,
    face_idx: np.ndarray,
    base: np.ndarray,
    brow_halfwidth_m: float,
) -> np.ndarray:
    """Per-vertex material labels: lips inside the outer-lip polygon, brows near the brow lines.

    Works on the frontal (x, y) projection of the neutral shape, for front-facing face vertices
    only; ``base`` holds labels already known (eyes, teeth, ...), which are kept.
    """
    import cv2  # local: only label building needs it

    labels = base.copy()
    face = np.asarray(face_idx)
    lm = V[landmark_idx]
    front = V[face, 2] > np.min(lm[:, 2]) - 0.01
    cand = face[front & (labels[face] == SKIN)]
    xy = V[cand, :2].astype(np.float32)
    lips = lm[48:60, :2].astype(np.float32)
    inside = np.array([cv2.pointPolygonTest(lips, (float(x), float(y)), False) >= 0 for x, y in xy])
    labels[cand[inside]] = LIPS
    for a, b in ((17, 22), (22, 27)):
        d = polyline_distance(xy, lm[a:b, :2])
        labels[cand[(d < brow_halfwidth_m) & (labels[cand] == SKIN)]] = BROWS
    return labels


# --------------------------------------------------------------------------------------------
# ICT-FaceKit loading


@dataclass(frozen=True)
class _IctSource:
    """Where the FaceXModel files are: a folder, or a zip archive with a member prefix."""

    path: Path
    prefix: str  # inside a zip: "ICT-FaceKit-master/FaceXModel/"; in a folder: "" (path is it)
    is_zip: bool

    def names(self) -> list[str]:
        if self.is_zip:
            with zipfile.ZipFile(self.path) as z:
                return [n[len(self.prefix) :] for n in z.namelist() if n.startswith(self.prefix)]
        return sorted(p.name for p in self.path.iterdir())

    def fingerprint(self, names: Sequence[str]) -> str:
        h = hashlib.sha1(f"v{_CACHE_VERSION}".encode())
        if self.is_zip:
            with zipfile.ZipFile(self.path) as z:
                for n in names:
                    info = z.getinfo(self.prefix + n)
                    h.update(f"{n}:{info.file_size}:{info.CRC}".encode())
        else:
            for n in names:
                st = (self.path / n).stat()
                h.update(f"{n}:{st.st_size}:{st.st_mtime_ns}".encode())
        return h.hexdigest()[:20]

    def reader(self) -> Callable[[str], bytes]:
        if self.is_zip:
            z = zipfile.ZipFile(self.path)
            return lambda n: z.read(self.prefix + n)
        return lambda n: (self.path / n).read_bytes()


def _resolve_ict(path: str | os.PathLike) -> _IctSource:
    p = Path(path).expanduser()
    if not p.exists():
        raise FaceModelError(f"ICT-FaceKit path {p} does not exist. {ICT_HELP}")
    if p.is_file():
        if not zipfile.is_zipfile(p):
            raise FaceModelError(f"{p} is a file but not a zip archive. {ICT_HELP}")
        with zipfile.ZipFile(p) as z:
            hits = [n for n in z.namelist() if n.endswith("FaceXModel/vertex_indices.json")]
        if not hits:
            raise FaceModelError(f"{p} holds no FaceXModel/vertex_indices.json. {ICT_HELP}")
        return _IctSource(p, hits[0][: -len("vertex_indices.json")], True)
    for d in (p, p / "FaceXModel", *sorted(p.glob("*/FaceXModel"))):
        if (d / "vertex_indices.json").is_file():
            return _IctSource(d, "", False)
    raise FaceModelError(
        f"{p} holds no FaceXModel/vertex_indices.json (looked in {p}, {p / 'FaceXModel'} and "
        f"{p}/*/FaceXModel). {ICT_HELP}"
    )


_V_LINE = re.compile(rb"^v\s+(\S+)\s+(\S+)\s+(\S+)", re.MULTILINE)


def parse_obj_vertices(data: bytes) -> np.ndarray:
    """Vertex positions (N, 3) float64 of an OBJ file's text (``v x y z`` lines)."""
    lines = [ln[2:] for ln in data.split(b"\n") if ln[:2] == b"v "]
    if not lines:
        raise FaceModelError("OBJ file has no vertex lines")
    tokens = b" ".join(lines).split()
    if len(tokens) % len(lines) == 0 and len(tokens) // len(lines) >= 3:  # uniform rows: fast path
        return np.array(tokens, dtype=np.float64).reshape(len(lines), -1)[:, :3].copy()
    return np.array(_V_LINE.findall(data), dtype=np.float64)


def parse_obj_faces(data: bytes) -> np.ndarray:
    """Triangles (F, 3) int32 of an OBJ file's faces, polygons split as fans, 0-based."""
    tris: list[tuple[int, int, int]] = []
    for line in data.splitlines():
        if not line.startswith(b"f "):
            continue
        ids = [int(tok.split(b"/")[0]) for tok in line.split()[1:]]
        if any(i < 0 for i in ids):
            raise FaceModelError("OBJ faces with negative (relative) indices are not supported")
        tris.extend((ids[0] - 1, ids[k] - 1, ids[k + 1] - 1) for k in range(1, len(ids) - 1))
    return np.array(tris, dtype=np.int32)


def cache_root(cache_dir: str = "") -> Path:
    """The folder the parsed model cache lives in (see :class:`recon.config.ModelConfig`)."""
    if cache_dir:
        return Path(cache_dir).expanduser()
    if os.environ.get(ENV_CACHE_DIR):
        return Path(os.environ[ENV_CACHE_DIR]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "facerecon"


ICT_CLONE_DIR = "ICT-FaceKit"
"""The folder under :func:`cache_root` that ``facerecon fetch-model`` clones ICT-FaceKit into."""


def fetched_ict_dir(cache_dir: str = "", candidate: Path | None = None) -> Path | None:
    """The fetched ICT-FaceKit clone (``candidate``, default ``cache_root()/ICT-FaceKit``) when
    it holds the model's files, else None."""
    d = candidate if candidate is not None else cache_root(cache_dir) / ICT_CLONE_DIR
    try:
        _resolve_ict(d)
    except FaceModelError:
        return None
    return d


def _write_cache(cache: Path, arrays: dict[str, np.ndarray]) -> None:
    try:
        with atomic.atomic_path(cache) as tmp:
            np.savez(tmp, **arrays)
    except OSError as exc:
        log.warning("could not write the face model cache %s: %s", cache, exc)


def _parse_ict(src: _IctSource, progress: bool) -> dict[str, np.ndarray]:
    """The model's arrays from its files; a damaged archive is a :class:`FaceModelError`."""
    try:
        return _parse_ict_files(src, progress)
    except (zipfile.BadZipFile, EOFError, zlib.error, UnicodeDecodeError) as exc:
        raise FaceModelError(
            f"{src.path} is damaged ({exc}): download or clone ICT-FaceKit again. {ICT_HELP}"
        ) from exc


def _parse_ict_files(src: _IctSource, progress: bool) -> dict[str, np.ndarray]:
    from tqdm import tqdm

    names = set(src.names())
    read = src.reader()
    meta = json.loads(read("vertex_indices.json"))
    exp_names = list(meta["expressions"])
    id_names = sorted(n for n in names if re.fullmatch(r"identity\d{3}\.obj", n))
    missing = [n + ".obj" for n in exp_names if n + ".obj" not in names]
    if "generic_neutral_mesh.obj" not in names or missing or not id_names:
        raise FaceModelError(
            f"{src.path} is missing model files (generic_neutral_mesh.obj, identityNNN.obj, "
            f"expression OBJs; missing: {missing[:5]}). {ICT_HELP}"
        )
    neutral_txt = read("generic_neutral_mesh.obj")
    neutral = parse_obj_vertices(neutral_txt)
    triangles = parse_obj_faces(neutral_txt)
    n_v = neutral.shape[0]

    def deltas(files: list[str], what: str) -> np.ndarray:
        out = np.empty((len(files), n_v, 3), np.float32)
        for k, n in enumerate(tqdm(files, desc=f"ICT-FaceKit {what}", disable=not progress)):
            v = parse_obj_vertices(read(n))
            if v.shape != neutral.shape:
                raise FaceModelError(f"{n} has {v.shape[0]} vertices, the neutral has {n_v}")
            out[k] = (v - neutral) * _CM_TO_M
        return out

    return {
        "neutral": (neutral * _CM_TO_M).astype(np.float32),
        "triangles": triangles,
        "id_deltas": deltas(id_names, "identities"),
        "exp_deltas": deltas([n + ".obj" for n in exp_names], "expressions"),
        "expression_names": np.array(exp_names),
        "landmark_idx": np.array(meta["idx_to_landmark_verts"], np.int64),
        "fit_idx": np.array(meta.get("idx_to_fitting_verts", []), np.int64),
    }


def _ict_sets(n_v: int, fit_json: np.ndarray) -> VertexSets:
    def rng(*keys: str) -> np.ndarray:
        return np.concatenate([np.arange(*ICT_RANGES[k]) for k in keys]).astype(np.int64)

    face, head = rng("face"), rng("face", "head_neck")
    fit = np.intersect1d(fit_json, head) if fit_json.size else face
    render = rng("face", "head_neck", "mouth_socket", "gums_tongue", "teeth", "eyeballs")
    render = render[render < n_v]
    return VertexSets(
        face, head, fit, rng("eyeballs"), rng("mouth_socket", "gums_tongue", "teeth"), render
    )


def _label_irises(V: np.ndarray, labels: np.ndarray) -> None:
    """Paint each ICT-FaceKit eyeball's iris and pupil onto its outer surface (in place).

    ICT-FaceKit's iris vertices (``iris_r`` / ``iris_l``) form a sphere inside the eyeball, which
    the outer surface hides: labelled as they are, a rendered eye is all sclera. Per eyeball:
    the outer vertices' best sphere gives the centre, the cornea's apex (the outer vertex
    farthest from it) the gaze axis, and the outer vertices within :data:`IRIS_HALF_ANGLE_DEG`
    / :data:`PUPIL_HALF_ANGLE_DEG` of that axis become IRIS / PUPIL."""
    # Each eyeball is its outer surface followed by its iris sphere: right, then left.
    starts = {"iris_r": ICT_RANGES["eyeballs"][0], "iris_l": ICT_RANGES["iris_r"][1]}
    for iris, start in starts.items():
        outer = np.arange(start, ICT_RANGES[iris][0])
        labels[np.arange(*ICT_RANGES[iris])] = IRIS  # hidden, as before
        P = V[outer].astype(np.float64)
        A = np.c_[2.0 * P, np.ones(len(P))]
        x = np.linalg.lstsq(A, (P**2).sum(1), rcond=None)[0]
        d = P - x[:3]
        r = np.linalg.norm(d, axis=1)
        axis = d[np.argmax(r)] / r.max()
        angle = np.degrees(np.arccos(np.clip(d @ axis / np.maximum(r, 1e-12), -1.0, 1.0)))
        labels[outer[angle < IRIS_HALF_ANGLE_DEG]] = IRIS
        labels[outer[angle < PUPIL_HALF_ANGLE_DEG]] = PUPIL


def _triangles_within(triangles: np.ndarray, keep: np.ndarray, n_v: int) -> np.ndarray:
    mask = np.zeros(n_v, bool)
    mask[keep] = True
    return np.ascontiguousarray(triangles[mask[triangles].all(axis=1)])


def load_ict_facekit(
    path: str | os.PathLike,
    n_identity: int = 50,
    cache_dir: str = "",
    progress: bool = True,
) -> FaceModel:
    """Load ICT-FaceKit from a clone folder, a "Download ZIP" archive or a FaceXModel folder.

    The parse (quads split into triangles, centimetres to metres, deltas against the neutral) is
    cached under :func:`cache_root` keyed by the source files' names, sizes and checksums, so the
    second load reads one ``.npz``.

    Args:
        path: ICT-FaceKit location.
        n_identity: identity modes to keep, 1..(modes in the source; 100 for ICT-FaceKit).
        cache_dir: cache folder override.
        progress: show a progress bar while parsing.
    """
    src = _resolve_ict(path)
    names = sorted(n for n in src.names() if n.endswith((".obj", ".json")))
    key = src.fingerprint(names)
    cache = cache_root(cache_dir) / f"ict_facekit_{key}.npz"
    arrays: dict[str, np.ndarray]
    if cache.is_file():
        try:
            with np.load(cache, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            log.info("face model: ICT-FaceKit from cache %s", cache)
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
            # A damaged cache (cut short, overwritten) is rebuilt, not fatal.
            log.warning("face model cache %s is unreadable (%s); parsing again", cache, exc)
            cache.unlink(missing_ok=True)
            arrays = _parse_ict(src, progress)
            _write_cache(cache, arrays)
    else:
        log.info("face model: parsing ICT-FaceKit from %s (cached afterwards)", src.path)
        arrays = _parse_ict(src, progress)
        _write_cache(cache, arrays)

    n_avail = arrays["id_deltas"].shape[0]
    if not 1 <= n_identity <= n_avail:
        raise FaceModelError(f"n_identity must be in 1..{n_avail} for {src.path}, got {n_identity}")
    neutral = arrays["neutral"]
    n_v = neutral.shape[0]
    sets = _ict_sets(n_v, arrays["fit_idx"])
    basis = LinearBasis(
        neutral, np.ascontiguousarray(arrays["id_deltas"][:n_identity]), arrays["exp_deltas"]
    )
    landmarks = arrays["landmark_idx"]
    base = np.full(n_v, SKIN, np.uint8)
    base[sets.eyes] = SCLERA
    _label_irises(neutral, base)
    base[np.arange(*ICT_RANGES["mouth_socket"])] = MOUTH
    base[np.arange(*ICT_RANGES["gums_tongue"])] = MOUTH
    base[np.arange(*ICT_RANGES["teeth"])] = TEETH
    return FaceModel(
        name="ict-facekit",
        source=str(src.path),
        basis=basis,
        triangles=arrays["triangles"],
        render_triangles=_triangles_within(arrays["triangles"], sets.render, n_v),
        expression_names=tuple(str(s) for s in arrays["expression_names"]),
        landmark_idx=landmarks,
        contour_candidates=build_contour_candidates(neutral, landmarks, sets.face, band_m=0.004),
        sets=sets,
        labels=label_regions(neutral, landmarks, sets.face, base, brow_halfwidth_m=0.005),
    )


# --------------------------------------------------------------------------------------------
# Procedural model


PROCEDURAL_EXPRESSIONS = (
    "browInnerUp_L",
    "browInnerUp_R",
    "browOuterUp_L",
    "browOuterUp_R",
    "cheekPuff_L",
    "cheekPuff_R",
    "eyeBlink_L",
    "eyeBlink_R",
    "jawOpen",
    "mouthPucker",
    "mouthSmile_L",
    "mouthSmile_R",
)


def _ibug_template() -> np.ndarray:
    """Frontal 68-point layout (u right in the image = subject's left, v up), face half-widths."""
    pts = []
    for t in np.linspace(0.0, np.pi, 17):  # jaw 0-16, from the subject's right temple
        pts.append((-0.95 * np.cos(t), 0.22 - 1.25 * np.sin(t)))
    for u in np.linspace(-0.80, -0.18, 5):  # right brow 17-21
        pts.append((u, 0.56 + 0.08 * np.sin(np.pi * (u + 0.80) / 0.62)))
    for u in np.linspace(0.18, 0.80, 5):  # left brow 22-26
        pts.append((u, 0.56 + 0.08 * np.sin(np.pi * (u - 0.18) / 0.62)))
    pts += [(0.0, v) for v in (0.36, 0.22, 0.08, -0.06)]  # nose bridge 27-30
    pts += [(u, -0.20 - 0.03 * (1 - abs(u) / 0.24)) for u in np.linspace(-0.24, 0.24, 5)]  # 31-35

    def eye(cx: float) -> list[tuple[float, float]]:
        # Both eyes start at their image-left corner and run over the upper lid.
        a = np.array([np.pi, 2 * np.pi / 3, np.pi / 3, 0.0, -np.pi / 3, -2 * np.pi / 3])
        return [(cx + 0.17 * np.cos(x), 0.32 + 0.06 * np.sin(x)) for x in a]

    pts += eye(-0.45) + eye(0.45)  # 36-41, 42-47
    a = np.linspace(np.pi, -np.pi, 13)[:-1]  # outer lip 48-59 clockwise from the right corner
    pts += [(0.40 * np.cos(x), -0.56 + (0.11 if np.sin(x) > 0 else 0.13) * np.sin(x)) for x in a]
    a = np.array(
        [np.pi, 3 * np.pi / 4, np.pi / 2, np.pi / 4, 0.0, -np.pi / 4, -np.pi / 2, -3 * np.pi / 4]
    )  # inner lip 60-67
    pts += [(0.30 * np.cos(x), -0.56 + 0.035 * np.sin(x)) for x in a]
    return np.array(pts)


def procedural_face_model(n_identity: int = 5) -> FaceModel:
    """A small head-like blendshape model built by code, for tests and as the fallback.

    About 5,000 vertices on a latitude-longitude grid that is dense over the face: an ellipsoid
    head with nose, eye sockets, brow ridge, lips and chin; ``n_identity`` (<= 6) identity modes
    (width, length, depth, nose, jaw, brow); 12 ARKit-named expressions; 68 landmarks placed on
    the iBUG layout. Units and frame as ICT-FaceKit (metres, y up, face along +z).
    """
    if not 1 <= n_identity <= 6:
        raise FaceModelError(f"the procedural model has 1..6 identity modes, got {n_identity}")
    d2r = np.pi / 180.0
    az = (
        np.concatenate(
            [
                np.linspace(-180, -64, 14, endpoint=False),
                np.linspace(-64, 64, 65),
                np.linspace(64, 180, 14, endpoint=False)[1:],
            ]
        )
        * d2r
    )
    el = (
        np.concatenate(
            [
                np.linspace(-75, -50, 5, endpoint=False),
                np.linspace(-50, 50, 61),
                np.linspace(50, 88, 8)[1:],
            ]
        )
        * d2r
    )
    A, E = np.meshgrid(az, el)  # (n_el, n_az)
    a, e = A.ravel(), E.ravel()

    def bump(a0: float, e0: float, sa: float, se: float) -> np.ndarray:
        da = np.angle(np.exp(1j * (a - a0 * d2r)))
        return np.exp(-0.5 * ((da / (sa * d2r)) ** 2 + ((e - e0 * d2r) / (se * d2r)) ** 2))

    def surface(width: float, length: float, depth: float, nose: float, jaw: float, brow: float):
        r = np.ones_like(a)
        r += nose * (0.22 * bump(0, -4, 5, 8) + 0.08 * bump(0, 10, 4, 10))
        r += -0.07 * (bump(-24, 14, 8, 5) + bump(24, 14, 8, 5))  # eye sockets
        r += brow * 0.05 * (bump(-24, 24, 14, 4) + bump(24, 24, 14, 4))
        r += 0.05 * bump(0, -24, 12, 5) + 0.06 * bump(0, -42, 9, 6)  # lips, chin
        r += -0.04 * (bump(-40, -12, 10, 10) + bump(40, -12, 10, 10))  # cheek hollows
        jaw_w = 1.0 + (jaw - 1.0) * np.clip(-np.sin(e) * 2.0, 0.0, 1.0)
        x = 0.074 * width * jaw_w * r * np.cos(e) * np.sin(a)
        y = 0.105 * length * r * np.sin(e)
        z = 0.092 * depth * r * np.cos(e) * np.cos(a)
        return np.stack([x, y, z], axis=1)

    base_params = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    steps = np.array([0.06, 0.06, 0.06, 0.35, 0.10, 0.5])
    neutral = surface(*base_params)
    id_deltas = []
    for k in range(n_identity):
        p = base_params.copy()
        p[k] += steps[k]
        id_deltas.append(surface(*p) - neutral)

    n_el, n_az = A.shape
    tris = []
    for i in range(n_el - 1):
        for j in range(n_az):
            v00, v01 = i * n_az + j, i * n_az + (j + 1) % n_az
            v10, v11 = (i + 1) * n_az + j, (i + 1) * n_az + (j + 1) % n_az
            tris += [(v00, v01, v11), (v00, v11, v10)]
    triangles = np.array(tris, np.int32)
    # Orient outwards: the face centre's normal must point along +z.
    nrm = vertex_normals(neutral, triangles)
    if nrm[np.argmax(neutral[:, 2]), 2] < 0:
        triangles = triangles[:, ::-1].copy()

    # Landmarks: snap the iBUG layout (in grid angles) to the nearest grid vertex.
    tpl = _ibug_template()
    lm_a, lm_e = tpl[:, 0] * 50.0 * d2r, (tpl[:, 1] * 34.0 + 2.0) * d2r
    ia = np.abs(np.angle(np.exp(1j * (az[None, :] - lm_a[:, None])))).argmin(axis=1)
    ie = np.abs(el[None, :] - lm_e[:, None]).argmin(axis=1)
    landmark_idx = (ie * n_az + ia).astype(np.int64)
    if len(set(landmark_idx.tolist())) != 68:
        raise FaceModelError("procedural landmarks collide; the grid is too coarse")

    n = len(a)
    face_mask = (np.abs(a) < 80 * d2r) & (e > -60 * d2r) & (e < 55 * d2r)
    face = np.flatnonzero(face_mask).astype(np.int64)

    def field_(a0, e0, sa, se):
        return bump(a0, e0, sa, se)[:, None]

    # Expression deltas (metres), ARKit names; _L is the subject's left (+x).
    lm = neutral[landmark_idx]
    mouth_y = lm[62, 1]
    below = np.clip((mouth_y - neutral[:, 1]) / 0.02, 0.0, 1.0)[:, None]
    front = np.clip(neutral[:, 2] / 0.05, 0.0, 1.0)[:, None]
    jaw_pivot = np.array([0.0, mouth_y + 0.02, -0.02])
    ang = 0.25
    c, s = np.cos(ang), np.sin(ang)
    rel = neutral - jaw_pivot
    rot = np.stack([rel[:, 0], c * rel[:, 1] - s * rel[:, 2], s * rel[:, 1] + c * rel[:, 2]], 1)
    jaw_open = (rot - rel) * below * front
    ex = {
        "jawOpen": jaw_open,
        "mouthPucker": field_(0, -24, 10, 5) * np.array([0, 0, 0.012])
        - field_(0, -24, 10, 5) * np.c_[neutral[:, 0], 0 * neutral[:, :2]] * 0.3,
        "cheekPuff_L": field_(38, -14, 10, 9) * np.array([0.010, 0, 0.004]),
        "cheekPuff_R": field_(-38, -14, 10, 9) * np.array([-0.010, 0, 0.004]),
    }
    for side, sgn in (("L", 1.0), ("R", -1.0)):
        ex[f"mouthSmile_{side}"] = field_(sgn * 22, -23, 6, 5) * np.array([sgn * 0.006, 0.008, 0])
        ex[f"eyeBlink_{side}"] = field_(sgn * 26, 20, 9, 3) * np.array([0, -0.007, 0.001])
        ex[f"browInnerUp_{side}"] = field_(sgn * 10, 28, 7, 5) * np.array([0, 0.008, 0])
        ex[f"browOuterUp_{side}"] = field_(sgn * 34, 28, 8, 5) * np.array([0, 0.008, 0])
    exp_deltas = np.stack([ex[k] for k in PROCEDURAL_EXPRESSIONS]).astype(np.float32)

    labels = np.full(n, SKIN, np.uint8)
    for eye in (range(36, 42), range(42, 48)):
        c_eye = lm[list(eye)].mean(axis=0)
        half_w = 0.5 * np.ptp(lm[list(eye), 0])
        d = np.hypot((neutral[:, 0] - c_eye[0]) / half_w, (neutral[:, 1] - c_eye[1]) / (half_w / 2))
        in_front = neutral[:, 2] > c_eye[2] - 0.01
        labels[(d < 1.0) & in_front] = SCLERA
        labels[(d < 0.45) & in_front] = IRIS
    labels = label_regions(neutral, landmark_idx, face, labels, brow_halfwidth_m=0.004)
    sets = VertexSets(
        face=face,
        head=np.arange(n, dtype=np.int64),
        fit=face,
        eyes=np.zeros(0, np.int64),
        teeth=np.zeros(0, np.int64),
        render=np.arange(n, dtype=np.int64),
    )
    band = 1.2 * 0.105 * (el[1] - el[0]) if len(el) > 1 else 0.004
    return FaceModel(
        name="procedural",
        source="built-in procedural model",
        basis=LinearBasis(
            neutral.astype(np.float32), np.stack(id_deltas).astype(np.float32), exp_deltas
        ),
        triangles=triangles,
        render_triangles=triangles,
        expression_names=PROCEDURAL_EXPRESSIONS,
        landmark_idx=landmark_idx,
        contour_candidates=build_contour_candidates(neutral, landmark_idx, face, band_m=band),
        sets=sets,
        labels=labels,
        is_procedural=True,
    )


def load_face_model(cfg, n_identity: int | None = None, progress: bool = True) -> FaceModel:
    """The face model a config asks for.

    Order: ``cfg.ict_dir``, else the environment variable ``FACERECON_ICT_DIR``, else the clone
    ``facerecon fetch-model`` made in the cache (:func:`fetched_ict_dir`), else (when
    ``cfg.allow_procedural``) the procedural stand-in, with a warning; otherwise an error that
    says how to get ICT-FaceKit.

    Args:
        cfg: a :class:`recon.config.ModelConfig`.
        n_identity: identity modes, overriding ``cfg.n_identity`` (the synthesiser uses all).
        progress: progress bar while parsing.
    """
    n_id = cfg.n_identity if n_identity is None else n_identity
    path = cfg.ict_dir or os.environ.get(ENV_ICT_DIR, "") or fetched_ict_dir(cfg.cache_dir)
    if path:
        return load_ict_facekit(path, n_identity=n_id, cache_dir=cfg.cache_dir, progress=progress)
    if not cfg.allow_procedural:
        raise FaceModelError(f"no face model is configured. {ICT_HELP}")
    log.warning(
        "no ICT-FaceKit configured (%s unset): using the small PROCEDURAL stand-in face model. %s",
        ENV_ICT_DIR,
        ICT_HELP,
    )
    return procedural_face_model(min(n_id, 6))
