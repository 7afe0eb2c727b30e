"""Faces that are not the tracker's face model, for the benchmark: a textured scan and Surrey
Face Model subjects, put into the face model's frame and coloured for rendering.

- ``james``: a real person's textured scan (menpo3d's ``james.obj``, about millimetres, with
  68 iBUG landmarks as 3D points on its surface, ``james.ljson``), rendered with its own
  texture; rigid (no expressions).
- ``sfm``: subjects of the Surrey Face Model (Huber et al., "A Multiresolution 3D Morphable Face
  Model and Fitting Framework", VISAPP 2016), shape-only: random shape coefficients N(0, 1) times
  each mode's standard deviation, plus its 6 expression blendshapes. The model has no colour, so
  each subject gets a procedural albedo map (skin tone, lips, brows, eyes, low-frequency skin
  variation) painted from its landmarks in a frontal planar projection; the mesh's mouth
  opening is closed by a fan to a vertex behind the lips, coloured as the inside of a mouth.

Each face is put into the face model's frame by a rigid Procrustes fit (rotation and
translation, no scale) of its defined landmarks onto the face model's neutral landmarks, so that
:func:`recon.geometry.head_rotation` turns it like a face-model head. Jaw points 0-16 follow the
face model's rule (:func:`recon.face_model.silhouette_landmark_indices`): each has a frontal
vertex (james: the vertex nearest to its annotation; sfm: the contour vertex nearest to the face
model's jaw point, as the SFM defines no jaw points) and slides along a horizontal strip of
candidates onto the silhouette as the head turns.

The parsers take the files' bytes or text (``pipeline.bench_scans`` reads them). eos writes the
SFM with cereal's binary archive (little-endian, no header): ``MorphableModel`` version 1 is a
uint32 class version, then the shape ``PcaModel`` (mean, orthonormal basis and eigenvalues as
Eigen matrices: int32 rows, int32 cols, float32 data column-major; the triangle list as a uint64
count and int32 triples), the colour ``PcaModel`` (empty for the shape-only model) and the
texture coordinates (uint64 count, float64 pairs). The blendshape file is a uint64 count of
(name: uint64 length and bytes; deformation: an Eigen matrix) pairs.

Convention: model frame as :mod:`recon.geometry` (x towards the subject's left, y up, z out of the
face), metres. Texture coordinates as OBJ: (u, v) in [0, 1] with v up, so texel row
``(1 - v) H - 0.5`` and column ``u W - 0.5`` (pixel centres at integers).
"""

from __future__ import annotations

import json
import struct
import tomllib
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from recon import face_model as fm
from recon.synth import draw_palette, skin_variation

MM_TO_M = 0.001
N_LANDMARKS = 68


# --------------------------------------------------------------------------------------------
# Parsers


class _CerealReader:
    """Reads cereal binary archive values (little-endian) from bytes, checking the length."""

    def __init__(self, data: bytes, what: str):
        self.data, self.pos, self.what = data, 0, what

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise ValueError(
                f"{self.what}: needs {n} more bytes at offset {self.pos} but the file has "
                f"{len(self.data)}; it is not an eos cereal binary file of the expected layout"
            )
        out = self.data[self.pos : self.pos + n]
        self.pos += n
        return out

    def scalar(self, fmt: str) -> int:
        return struct.unpack("<" + fmt, self.take(struct.calcsize(fmt)))[0]

    def array(self, dtype: str, count: int) -> np.ndarray:
        itemsize = np.dtype(dtype).itemsize
        return np.frombuffer(self.take(count * itemsize), dtype="<" + dtype).copy()

    def eigen_matrix(self) -> np.ndarray:
        """An Eigen float matrix: int32 rows, int32 cols, data column-major; (rows, cols)."""
        rows, cols = self.scalar("i"), self.scalar("i")
        if rows < 0 or cols < 0:
            raise ValueError(f"{self.what}: matrix of {rows} x {cols} at offset {self.pos - 8}")
        return self.array("f4", rows * cols).reshape(cols, rows).T

    def string(self) -> str:
        return self.take(self.scalar("Q")).decode("utf-8")

    def done(self) -> None:
        if self.pos != len(self.data):
            raise ValueError(
                f"{self.what}: {len(self.data) - self.pos} bytes left after the parse at offset "
                f"{self.pos}; the layout is not the one this reader knows"
            )


@dataclass(frozen=True)
class PcaShapeModel:
    """An eos shape ``PcaModel``.

    Attributes:
        mean: (N, 3) float32 mean shape, the model's units (SFM: millimetres).
        basis: (3 N, K) float32 orthonormal eigenvectors (columns), rows x y z per vertex.
        eigenvalues: (K,) float32 variances of the modes, squared units.
        triangles: (F, 3) int32 vertex indices.
    """

    mean: np.ndarray
    basis: np.ndarray
    eigenvalues: np.ndarray
    triangles: np.ndarray

    @property
    def n_modes(self) -> int:
        return int(self.basis.shape[1])

    def sample(self, alpha: np.ndarray) -> np.ndarray:
        """The shape ``mean + basis diag(sqrt(eigenvalues)) alpha`` for standard-normal
        coefficients ``alpha`` (K,); (N, 3) float32."""
        a = np.asarray(alpha, np.float64)
        if a.shape != (self.n_modes,):
            raise ValueError(f"expected {self.n_modes} shape coefficients, got shape {a.shape}")
        d = self.basis.astype(np.float64) @ (np.sqrt(self.eigenvalues) * a)
        return (self.mean + d.reshape(-1, 3)).astype(np.float32)


def _read_pca(r: _CerealReader) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    mean, basis, eigenvalues = r.eigen_matrix(), r.eigen_matrix(), r.eigen_matrix()
    n = r.scalar("Q")
    triangles = r.array("i4", 3 * n).reshape(n, 3)
    return mean, basis, eigenvalues, triangles


def parse_eos_shape_model(data: bytes) -> PcaShapeModel:
    """The shape model of an eos ``MorphableModel`` file (cereal binary, class version 1; see
    the module docstring), checked: mean and basis sizes agree, triangles index the vertices,
    the colour model is empty and the texture coordinates are one per vertex or none.

    Raises:
        ValueError: the bytes do not hold that layout (the message says where it broke).
    """
    r = _CerealReader(data, "eos MorphableModel")
    version = r.scalar("I")
    if version != 1:
        raise ValueError(
            f"eos MorphableModel: class version {version}; this reader knows version 1 (shape "
            "model, colour model, texture coordinates), as in eos' sfm_shape_3448.bin"
        )
    mean, basis, eigenvalues, triangles = _read_pca(r)
    color_mean = _read_pca(r)[0]
    n_uv = r.scalar("Q")
    r.take(16 * n_uv)  # texture coordinates (float64 pairs): the renderer paints its own
    r.done()
    n3 = mean.shape[0]
    if mean.shape != (n3, 1) or n3 % 3 or basis.shape[0] != n3:
        raise ValueError(f"eos shape model: mean {mean.shape} and basis {basis.shape} disagree")
    if eigenvalues.shape != (basis.shape[1], 1) or np.any(eigenvalues <= 0):
        raise ValueError(f"eos shape model: {eigenvalues.shape} eigenvalues, not all positive")
    if len(triangles) == 0 or triangles.min() < 0 or triangles.max() >= n3 // 3:
        raise ValueError(f"eos shape model: triangle indices outside 0..{n3 // 3 - 1}")
    if color_mean.size or n_uv not in (0, n3 // 3):
        raise ValueError("eos shape model: expected a shape-only model")
    return PcaShapeModel(
        mean.reshape(-1, 3),
        np.ascontiguousarray(basis),
        eigenvalues[:, 0],
        triangles.astype(np.int32),
    )


def parse_eos_blendshapes(data: bytes) -> tuple[tuple[str, ...], np.ndarray]:
    """eos blendshapes (cereal binary ``std::vector<Blendshape>``): (names, deltas (K, N, 3)
    float32 vertex offsets at weight 1, the model's units)."""
    r = _CerealReader(data, "eos blendshapes")
    names, deltas = [], []
    for _ in range(r.scalar("Q")):
        names.append(r.string())
        d = r.eigen_matrix()
        if d.shape[1] != 1 or d.shape[0] % 3 or (deltas and d.shape != deltas[0].shape):
            raise ValueError(f"eos blendshapes: {names[-1]!r} has a {d.shape} deformation")
        deltas.append(d)
    r.done()
    if not deltas:
        raise ValueError("eos blendshapes: the file holds none")
    return tuple(names), np.stack([d.reshape(-1, 3) for d in deltas])


def parse_ibug_to_sfm(text: str) -> np.ndarray:
    """eos' ``ibug_to_sfm.txt`` (TOML ``[landmark_mappings]``, iBUG numbers 1-68 to vertex ids):
    (68,) int64 vertex per 0-based iBUG landmark, -1 where it is not defined."""
    table = tomllib.loads(text).get("landmark_mappings")
    if not table:
        raise ValueError("ibug_to_sfm: no [landmark_mappings] table")
    out = np.full(N_LANDMARKS, -1, np.int64)
    for k, v in table.items():
        if not 1 <= int(k) <= N_LANDMARKS:
            raise ValueError(f"ibug_to_sfm: landmark number {k} outside 1..68")
        out[int(k) - 1] = int(v)
    return out


def parse_sfm_contours(text: str) -> tuple[np.ndarray, np.ndarray]:
    """eos' ``sfm_model_contours.json``: (right, left) contour vertex ids of the face's outline,
    int64, each from the top of the face down to the chin."""
    c = json.loads(text)["model_contour"]
    return np.asarray(c["right_contour"], np.int64), np.asarray(c["left_contour"], np.int64)


LJSON_IBUG68_GROUPS = {
    "chin": range(0, 17),
    "leyebrow": range(17, 22),
    "reyebrow": range(22, 27),
    "nose": range(27, 36),
    "leye": range(36, 42),
    "reye": range(42, 48),
    "mouth": range(48, 68),
}
"""Where menpo's iBUG-68 label groups go in the iBUG order ("l": the image's left, the
subject's right; each group's points in iBUG order)."""


def parse_ljson(text: str) -> np.ndarray:
    """menpo LJSON (version 3, one group labelled with :data:`LJSON_IBUG68_GROUPS`): (68, D)
    float64 points in iBUG order (the file may list the groups in another order), NaN where
    null."""
    d = json.loads(text)
    groups = d.get("groups")
    if not groups or len(groups) != 1:
        raise ValueError("LJSON: expected exactly one landmark group")
    g = next(iter(groups.values()))
    pts = g["landmarks"]["points"]
    dim = max(len(p) for p in pts if p is not None)
    P = np.array([p if p is not None else [np.nan] * dim for p in pts], np.float64)
    out = np.full((N_LANDMARKS, dim), np.nan)
    seen = set()
    for lab in g["labels"]:
        dst = LJSON_IBUG68_GROUPS.get(lab["label"])
        if dst is None or len(lab["mask"]) != len(dst):
            raise ValueError(
                f"LJSON: label {lab['label']!r} with {len(lab['mask'])} points is not one of "
                f"the iBUG-68 groups {list(LJSON_IBUG68_GROUPS)}"
            )
        out[list(dst)] = P[lab["mask"]]
        seen.add(lab["label"])
    if seen != set(LJSON_IBUG68_GROUPS):
        raise ValueError(f"LJSON: groups {sorted(set(LJSON_IBUG68_GROUPS) - seen)} are missing")
    return out


def parse_obj_textured(data: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A textured OBJ's geometry: vertices (N, 3) float64, triangles (F, 3) int32 (polygons as
    fans, 0-based) and texture coordinates per triangle corner (F, 3, 2) float32.

    Raises:
        ValueError: a face corner has no texture coordinate, or an index is out of range.
    """
    V = fm.parse_obj_vertices(data)
    vt = np.array(
        [ln.split()[1:3] for ln in data.splitlines() if ln.startswith(b"vt ")], np.float64
    )
    tris, uvs = [], []
    for ln in data.splitlines():
        if not ln.startswith(b"f "):
            continue
        corners = [tok.split(b"/") for tok in ln.split()[1:]]
        if any(len(c) < 2 or not c[1] for c in corners):
            raise ValueError(f"OBJ face without texture coordinates: {ln.decode()!r}")
        v = [int(c[0]) - 1 for c in corners]
        t = [int(c[1]) - 1 for c in corners]
        for k in range(1, len(v) - 1):
            tris.append((v[0], v[k], v[k + 1]))
            uvs.append((t[0], t[k], t[k + 1]))
    F, T = np.array(tris, np.int64), np.array(uvs, np.int64)
    if F.min() < 0 or F.max() >= len(V) or T.min() < 0 or T.max() >= len(vt):
        raise ValueError("OBJ face indices out of range (negative indices are not supported)")
    return V, F.astype(np.int32), vt[T].astype(np.float32)


# --------------------------------------------------------------------------------------------
# Geometry


def rigid_procrustes(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation and translation (no scale) that best map ``src`` onto ``dst`` (Kabsch):
    ``dst ~ src R^T + t``; rows where either is NaN are left out. Returns (R (3, 3), t (3,))."""
    ok = np.isfinite(src).all(1) & np.isfinite(dst).all(1)
    if ok.sum() < 3:
        raise ValueError(f"rigid Procrustes needs 3 or more point pairs, got {ok.sum()}")
    s, d = np.asarray(src, np.float64)[ok], np.asarray(dst, np.float64)[ok]
    cs, cd = s.mean(0), d.mean(0)
    U, _, Wt = np.linalg.svd((s - cs).T @ (d - cd))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Wt.T @ U.T))])
    R = Wt.T @ D @ U.T
    return R, cd - R @ cs


def faces_inwards(V: np.ndarray, triangles: np.ndarray, inside: np.ndarray) -> bool:
    """Whether most of a mesh's area faces towards the point ``inside`` (3,) (a point inside
    the head): its triangles are then clockwise seen from outside and need flipping for the
    renderer, which culls back faces."""
    t = np.asarray(triangles)
    n = np.cross(V[t[:, 1]] - V[t[:, 0]], V[t[:, 2]] - V[t[:, 0]])  # (F, 3), |n| = 2 area
    return float(np.einsum("ij,ij->i", n, V[t].mean(1) - inside).sum()) < 0


def surface_points(
    points: np.ndarray, V: np.ndarray, triangles: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The points (L, 3) as (triangle (L,) int64, barycentric weights (L, 3)) of their closest
    points on the mesh; NaN rows give triangle -1."""
    import open3d as o3d

    ok = np.isfinite(points).all(1)
    tri = np.full(len(points), -1, np.int64)
    bary = np.zeros((len(points), 3))
    if not ok.any():
        return tri, bary
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.ascontiguousarray(V, np.float32)),
        o3d.core.Tensor(np.ascontiguousarray(triangles, np.uint32)),
    )
    q = scene.compute_closest_points(o3d.core.Tensor(points[ok].astype(np.float32)))
    tri[ok] = q["primitive_ids"].numpy().astype(np.int64)
    uv = q["primitive_uvs"].numpy().astype(np.float64)
    bary[ok] = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
    return tri, bary


@dataclass(frozen=True)
class Scan:
    """A face in the face model's frame, ready to render.

    Attributes:
        name: what it is ("james", "sfm-320", ...).
        vertices: (N, 3) float32 rest shape, model frame, metres.
        triangles: (F, 3) int32, counter-clockwise seen from outside.
        expression_names: the K expression shapes' names (none for a rigid scan).
        expression_deltas: (K, N, 3) float32 vertex offsets at weight 1, metres.
        landmark_tri, landmark_bary: (68,) int64 triangle and (68, 3) barycentric weights of
            each iBUG landmark on the surface; triangle -1 where the face defines none.
        landmark_vertex: (68,) int64 vertex of each landmark (-1: none); the jaw points' are
            their frontal vertices.
        contour_candidates: 17 vertex arrays, one per jaw point, for the silhouette rule.
        corner_uv: (F, 3, 2) float32 texture coordinates of the triangle corners.
        texture: (H_t, W_t, 3) float32 albedo map in [0, 1], RGB.
        coefficients: (K_s,) float32 shape coefficients that made the face (none for a scan).
    """

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    expression_names: tuple[str, ...]
    expression_deltas: np.ndarray
    landmark_tri: np.ndarray
    landmark_bary: np.ndarray
    landmark_vertex: np.ndarray
    contour_candidates: tuple[np.ndarray, ...]
    corner_uv: np.ndarray
    texture: np.ndarray
    coefficients: np.ndarray

    @property
    def defined(self) -> np.ndarray:
        """(68,) bool: the landmarks this face defines."""
        return self.landmark_tri >= 0

    def shape(self, e: np.ndarray) -> np.ndarray:
        """Rest shape plus expressions ``e`` (K,): (N, 3) float32, model frame, metres."""
        e = np.asarray(e, np.float32)
        if e.shape != (len(self.expression_names),):
            raise ValueError(
                f"expected {len(self.expression_names)} expression weights, got shape {e.shape}"
            )
        return self.vertices + np.tensordot(e, self.expression_deltas, axes=1)

    def landmarks(
        self,
        V: np.ndarray,
        R: np.ndarray,
        T: np.ndarray,
        project: Callable[[np.ndarray], np.ndarray],
    ) -> tuple[np.ndarray, np.ndarray]:
        """The 68 landmarks of shape ``V`` (N, 3) at pose (R, T), jaw points on the silhouette
        seen through ``project``: (points (68, 3) float64 model frame, NaN where undefined;
        vertex (68,) int64 where the point is a vertex, else -1)."""
        V = np.asarray(V, np.float64)
        tri = self.triangles[np.maximum(self.landmark_tri, 0)]
        P = np.einsum("lk,lkc->lc", self.landmark_bary, V[tri])
        vertex = np.where(self.landmark_bary.max(1) == 1.0, self.landmark_vertex, -1)
        idx = fm.silhouette_landmark_indices(
            self.landmark_vertex, self.contour_candidates, V, R, T, project
        )
        P[fm.JAW], vertex[fm.JAW] = V[idx[fm.JAW]], idx[fm.JAW]
        P[~self.defined], vertex[~self.defined] = np.nan, -1
        return P, vertex


def hole_fan(
    triangles: np.ndarray, V: np.ndarray, near: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The boundary loop of a mesh (vertices ``V`` (N, 3)) nearest to the point ``near`` (3,)
    and triangles that close it with a fan to a new vertex (index N), oriented as the mesh.

    Returns:
        (loop (n,) int64 the loop's vertices, fan (n, 3) int32 triangles).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    t = np.asarray(triangles, np.int64)
    directed = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])  # (3F, 2)
    key = np.sort(directed, 1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = directed[counts[inv.ravel()] == 1]  # each as its triangle runs it
    if len(boundary) == 0:
        raise ValueError("the mesh has no boundary to close")
    n = len(V)
    graph = coo_matrix((np.ones(len(boundary)), boundary.T), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    ends = np.unique(boundary)
    nearest = ends[np.argmin(np.linalg.norm(V[ends] - near, axis=1))]
    edges = boundary[comp[boundary[:, 0]] == comp[nearest]]
    fan = np.column_stack([edges[:, 1], edges[:, 0], np.full(len(edges), n)])
    return np.unique(edges), fan.astype(np.int32)


MOUTH_DEPTH_M = 0.01
"""How far behind its lips' centroid the surface that closes the SFM's mouth opening lies,
metres (it shows when the mouth opens and hides behind the lips when it closes)."""


def _vertex_points(vertex: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Landmarks that are vertices (-1: none) as (triangle, barycentric weights)."""
    tri = np.full(len(vertex), -1, np.int64)
    bary = np.zeros((len(vertex), 3))
    for k, v in enumerate(vertex):
        if v >= 0:
            f, c = np.argwhere(triangles == v)[0]
            tri[k], bary[k, c] = f, 1.0
    return tri, bary


def _front_vertices(V: np.ndarray, lm: np.ndarray, margin_m: float = 0.01) -> np.ndarray:
    """Vertices in front of the jaw line's deepest point (minus a margin): the face area that
    the jaw's contour strips are taken from."""
    return np.flatnonzero(V[:, 2] > np.nanmin(lm[fm.JAW, 2]) - margin_m)


def _inside_head(landmarks: np.ndarray) -> np.ndarray:
    """A point inside the head: 8 cm behind the landmarks' centre (model frame, metres)."""
    return landmarks.mean(0) - np.array([0.0, 0.0, 0.08])


CONTOUR_BAND_M = 0.006
"""Half-height of the horizontal strip of a jaw point's silhouette candidates, metres (coarser
than the face model's 4 mm: the scans' vertices are 3-4 mm apart)."""


def make_james(
    V_mm: np.ndarray,
    triangles: np.ndarray,
    corner_uv: np.ndarray,
    texture: np.ndarray,
    landmarks_mm: np.ndarray,
    model: fm.FaceModel,
) -> Scan:
    """The james scan in the model frame (rigid Procrustes of its 68 landmarks onto the model's
    neutral landmarks), with its own texture.

    Args:
        V_mm, triangles, corner_uv: the scan's OBJ geometry (:func:`parse_obj_textured`),
            millimetres.
        texture: (H_t, W_t, 3) float32 RGB in [0, 1], the OBJ's texture image.
        landmarks_mm: (68, 3) landmark points on the scan, millimetres (:func:`parse_ljson`).
        model: the face model whose frame to use.
    """
    target = model.basis.neutral[model.landmark_idx].astype(np.float64)
    R, t = rigid_procrustes(landmarks_mm * MM_TO_M, target)
    V = (V_mm * MM_TO_M) @ R.T + t
    lm = (landmarks_mm * MM_TO_M) @ R.T + t
    tris, corner_uv = np.asarray(triangles), np.asarray(corner_uv)
    if faces_inwards(V, tris, _inside_head(target)):
        tris, corner_uv = tris[:, ::-1], corner_uv[:, ::-1]
    tri, bary = surface_points(lm, V, tris)
    vertex = np.full(N_LANDMARKS, -1, np.int64)
    jaw_v = np.argmin(np.linalg.norm(V[None] - lm[fm.JAW, None], axis=2), axis=1)
    vertex[fm.JAW] = jaw_v
    cands = fm.build_contour_candidates(V, vertex, _front_vertices(V, lm), CONTOUR_BAND_M)
    return Scan(
        name="james",
        vertices=V.astype(np.float32),
        triangles=np.ascontiguousarray(tris, np.int32),
        expression_names=(),
        expression_deltas=np.zeros((0, len(V), 3), np.float32),
        landmark_tri=tri,
        landmark_bary=bary,
        landmark_vertex=vertex,
        contour_candidates=cands,
        corner_uv=np.ascontiguousarray(corner_uv, np.float32),
        texture=texture,
        coefficients=np.zeros(0, np.float32),
    )


def sfm_jaw_vertices(
    V: np.ndarray,
    ibug_vertex: np.ndarray,
    contours: tuple[np.ndarray, np.ndarray],
    model: fm.FaceModel,
) -> np.ndarray:
    """The landmark vertices of an SFM shape in the model frame with its undefined jaw points
    filled: each is the vertex of its side's outline contour (iBUG 0-7: the subject's right,
    model -x; 9-16: left) nearest in the frontal (x, y) view to the face model's jaw point.

    Args:
        V: (N, 3) the shape, model frame, metres.
        ibug_vertex: (68,) vertex per landmark, -1 undefined; the chin (8) must be defined.
        contours: (right, left) outline contour vertices (:func:`parse_sfm_contours`).
        model: the face model.

    Returns:
        (68,) int64 vertices (-1 where still undefined: outside the jaw).
    """
    if ibug_vertex[fm.CHIN] < 0:
        raise ValueError("the SFM landmark map must define the chin (iBUG 9)")
    jaw = model.basis.neutral[model.landmark_idx[fm.JAW]].astype(np.float64)
    right, left = contours
    out = np.array(ibug_vertex, np.int64)
    for k in fm.JAW:
        if out[k] < 0:
            c = right if jaw[k, 0] < 0 else left
            out[k] = c[np.argmin(np.linalg.norm(V[c, :2] - jaw[k, :2], axis=1))]
    return out


def make_sfm_subject(
    shape_model: PcaShapeModel,
    expression_names: tuple[str, ...],
    expression_deltas_mm: np.ndarray,
    ibug_vertex: np.ndarray,
    contours: tuple[np.ndarray, np.ndarray],
    model: fm.FaceModel,
    rng: np.random.Generator,
    name: str,
) -> Scan:
    """An SFM subject in the model frame with a painted albedo map.

    Args:
        shape_model: the SFM shape model (millimetres).
        expression_names, expression_deltas_mm: its blendshapes (K, N, 3), millimetres.
        ibug_vertex: (68,) vertex per iBUG landmark, -1 undefined (:func:`parse_ibug_to_sfm`).
        contours: the outline contours (:func:`parse_sfm_contours`).
        model: the face model whose frame to use.
        rng: draws the shape coefficients (N(0, 1) per mode) and the colours.
        name: the subject's name.
    """
    alpha = rng.standard_normal(shape_model.n_modes).astype(np.float32)
    V0 = shape_model.sample(alpha).astype(np.float64) * MM_TO_M
    defined = ibug_vertex >= 0
    target = model.basis.neutral[model.landmark_idx].astype(np.float64)
    src = np.full((N_LANDMARKS, 3), np.nan)
    src[defined] = V0[ibug_vertex[defined]]
    R, t = rigid_procrustes(src, target)
    V = V0 @ R.T + t
    tris = shape_model.triangles
    if faces_inwards(V, tris, _inside_head(target)):
        tris = tris[:, ::-1]
    deltas = np.asarray(expression_deltas_mm, np.float64) * MM_TO_M @ R.T  # (K, N, 3)
    vertex = sfm_jaw_vertices(V, ibug_vertex, contours, model)
    lm = np.where((vertex >= 0)[:, None], V[np.maximum(vertex, 0)], np.nan)
    cands = fm.build_contour_candidates(V, vertex, _front_vertices(V, lm), CONTOUR_BAND_M)
    texture, uv_of = paint_albedo_map(V, lm, rng)
    corner_uv = uv_of(V[tris].reshape(-1, 3)).reshape(-1, 3, 2)
    # The SFM's mouth is an opening: close it with a fan to a vertex behind the lips, coloured
    # like the inside of the mouth and moved by the expressions as the lips' mean.
    mouth = np.nanmean(lm[[62, 66]], axis=0)
    loop, fan = hole_fan(tris, V, mouth)
    V = np.vstack([V, V[loop].mean(0) - [0.0, 0.0, MOUTH_DEPTH_M]])
    deltas = np.concatenate([deltas, deltas[:, loop].mean(1, keepdims=True)], axis=1)
    tris = np.vstack([tris, fan])
    corner_uv = np.concatenate([corner_uv, np.broadcast_to(uv_of(mouth[None]), (len(fan), 3, 2))])
    tri, bary = _vertex_points(vertex, tris)
    return Scan(
        name=name,
        vertices=V.astype(np.float32),
        triangles=np.ascontiguousarray(tris, np.int32),
        expression_names=tuple(expression_names),
        expression_deltas=deltas.astype(np.float32),
        landmark_tri=tri,
        landmark_bary=bary,
        landmark_vertex=vertex,
        contour_candidates=cands,
        corner_uv=np.ascontiguousarray(corner_uv, np.float32),
        texture=texture,
        coefficients=alpha,
    )


# --------------------------------------------------------------------------------------------
# Colour


def sample_texture(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear texture look-up (edge texels repeat outside): (n, 2) OBJ coordinates to
    (n, C) float32 (module docstring for the convention)."""
    H, W = texture.shape[:2]
    x = np.clip(uv[:, 0].astype(np.float64) * W - 0.5, 0.0, W - 1.0)
    y = np.clip((1.0 - uv[:, 1].astype(np.float64)) * H - 0.5, 0.0, H - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), W - 2)
    y0 = np.minimum(np.floor(y).astype(np.int64), H - 2)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    t = texture.astype(np.float32, copy=False)
    top = t[y0, x0] * (1 - fx) + t[y0, x0 + 1] * fx
    bottom = t[y0 + 1, x0] * (1 - fx) + t[y0 + 1, x0 + 1] * fx
    return (top * (1 - fy) + bottom * fy).astype(np.float32)


def albedo_image(scan: Scan, clean) -> np.ndarray:
    """(H, W, 3) float32 albedo of the pixels a :class:`recon.render.RenderResult` of the scan
    hits (its texture at the barycentric mix of the hit triangle's corner coordinates); 0
    elsewhere."""
    m = clean.mask
    uv = np.einsum("nk,nkc->nc", clean.bary[m], scan.corner_uv[clean.tri_id[m]])
    out = np.zeros((*m.shape, 3), np.float32)
    out[m] = sample_texture(scan.texture, uv)
    return out


MAP_MM_PER_TEXEL = 0.4
"""Resolution of a painted albedo map, millimetres per texel (a camera pixel covers 2.9 mm of a
face at 1.5 m)."""
_MAP_EXTENT_M = ((-0.11, 0.11), (-0.14, 0.15))
"""(x, y) range of a painted albedo map in the model frame, metres (a whole face)."""
BROW_WIDTH_M = 0.006
"""Width of a painted brow, metres."""
IRIS_RADIUS_M, PUPIL_RADIUS_M = 0.0055, 0.002
"""Radii of a painted iris and pupil, metres (a human iris is about 11-12 mm across)."""
LID_WIDTH_M = 0.0012
"""Width of the dark line around a painted eye opening and between the lips, metres."""
PUPIL_ALBEDO = 0.04
"""Albedo of a painted pupil."""


def _rgb(colour: np.ndarray) -> tuple[float, float, float]:
    return tuple(float(c) for c in colour)


def paint_albedo_map(V: np.ndarray, lm: np.ndarray, rng: np.random.Generator):
    """A procedural albedo map for a face without colour, painted in the frontal (x, y)
    projection of the model frame from its 68 landmarks.

    Skin tone, brow hair and iris colour come from :func:`recon.synth.draw_palette` (as the
    synthetic subjects'), with its low-frequency skin variation; lips fill the outer-lip
    polygon (48-59) and the mouth colour the inner-lip polygon (a thin parting line while the
    mouth is closed, the mouth's inside as it opens); brows are thick lines
    along 17-21 and 22-26; each eye (36-41, 42-47) is sclera with an iris and a pupil
    (clipped to the eye opening) and dark lid lines.

    Args:
        V: (N, 3) the face's vertices, model frame, metres (their extent sets the skin area).
        lm: (68, 3) its landmarks, model frame; NaN rows (undefined) are bridged by their
            neighbours where a line needs them.
        rng: draws the colours and the skin variation.

    Returns:
        (texture (H_t, W_t, 3) float32 RGB in [0, 1], uv_of): ``uv_of(points (n, 3))`` gives
        the map's texture coordinates (n, 2) of model-frame points.
    """
    (x0, x1), (y0, y1) = _MAP_EXTENT_M
    s = MAP_MM_PER_TEXEL * MM_TO_M
    W, H = round((x1 - x0) / s), round((y1 - y0) / s)

    def texel(p: np.ndarray) -> np.ndarray:  # model (x, y) -> texel (column, row), float
        return np.stack([(p[:, 0] - x0) / s - 0.5, (y1 - p[:, 1]) / s - 0.5], axis=1)

    def uv_of(p: np.ndarray) -> np.ndarray:
        return np.stack([(p[:, 0] - x0) / (x1 - x0), (p[:, 1] - y0) / (y1 - y0)], axis=1)

    pal = draw_palette(rng)
    skin, lips, brows, sclera, iris = (
        pal[k] for k in (fm.SKIN, fm.LIPS, fm.BROWS, fm.SCLERA, fm.IRIS)
    )
    cols, rows = np.meshgrid(np.arange(W), np.arange(H))
    grid = np.stack([x0 + (cols.ravel() + 0.5) * s, y1 - (rows.ravel() + 0.5) * s], axis=1)
    lo, hi = V[:, :2].min(0), V[:, :2].max(0)
    on_face = np.flatnonzero(((grid >= lo) & (grid <= hi)).all(1))
    var = skin_variation(grid, on_face, rng).reshape(H, W)
    img = (skin[None, None] * (1.0 + 0.08 * np.clip(var, -1.5, 1.5))[..., None]).astype(np.float32)

    def poly(idx) -> np.ndarray:
        p = lm[list(idx)]
        p = p[np.isfinite(p).all(1)]
        return np.round(texel(p) * 16).astype(np.int32)  # 4 fractional bits for cv2

    def line(idx, colour, width_m: float, closed: bool = False) -> None:
        width = max(round(width_m / s), 1)
        cv2.polylines(img, [poly(idx)], closed, _rgb(colour), width, cv2.LINE_AA, shift=4)

    def disc(centre: np.ndarray, radius_m: float) -> np.ndarray:  # (H, W, 1) coverage 0-1
        out = np.zeros((H, W), np.float32)
        c = tuple(int(v) for v in np.round(centre * 16))
        cv2.circle(out, c, round(16 * radius_m / s), 1.0, -1, cv2.LINE_AA, shift=4)
        return out[..., None]

    cv2.fillPoly(img, [poly(range(48, 60))], _rgb(lips), cv2.LINE_AA, shift=4)
    inner = [48, *range(61, 64), 54, *range(65, 68)]  # 60 and 64 may be undefined
    cv2.fillPoly(img, [poly(inner)], _rgb(pal[fm.MOUTH]), cv2.LINE_AA, shift=4)
    line(inner, pal[fm.MOUTH], LID_WIDTH_M, closed=True)
    for a, b in ((17, 22), (22, 27)):
        line(range(a, b), brows, BROW_WIDTH_M)
    lid = 0.5 * brows + 0.15 * skin
    for a in (36, 42):
        eye = np.zeros((H, W), np.uint8)
        cv2.fillPoly(eye, [poly(range(a, a + 6))], 1, cv2.LINE_8, shift=4)
        centre = texel(np.nanmean(lm[a : a + 6], axis=0, keepdims=True))[0]
        iris_cover, pupil_cover = disc(centre, IRIS_RADIUS_M), disc(centre, PUPIL_RADIUS_M)
        colour = sclera * (1 - iris_cover) + iris * iris_cover
        colour = colour * (1 - pupil_cover) + PUPIL_ALBEDO * pupil_cover
        img = np.where(eye[..., None] > 0, colour, img).astype(np.float32)
        line(range(a, a + 6), lid, LID_WIDTH_M, closed=True)
    return np.clip(img, 0.0, 1.0), uv_of
