"""Files the run exports: the cleaned face mesh (PLY, OBJ, GLB), the personalised rig with its
animation (GLB with morph targets), and the per-frame animation as CSV.

Coordinates: meshes are in the head (model) frame, metres, which is y up with the face looking
down +z, the glTF convention. The rig's animation moves a ``head`` node under a ``camera`` node
that turns the OpenCV camera frame (y down, z forward) into glTF's (a half turn about x), so the
animated head sits in front of the camera as it did in the recording.

Morph targets are named like ARKit's blendshapes: ICT-FaceKit's ``eyeBlink_L`` becomes
``eyeBlinkLeft``. Frames that were not tracked hold the last tracked pose and weights in the
GLB; in the CSV their values are empty and ``status`` says why.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pygltflib as gl
from scipy.spatial.transform import Rotation

from recon.atomic import atomic_path
from recon.fusion import FusedMesh

_CV_TO_GLTF = [1.0, 0.0, 0.0, 0.0]  # quaternion (x, y, z, w): half turn about x


def arkit_name(name: str) -> str:
    """ICT-FaceKit's expression name in ARKit's spelling (``eyeBlink_L`` -> ``eyeBlinkLeft``)."""
    return re.sub(r"_L$", "Left", re.sub(r"_R$", "Right", name))


class _Builder:
    """Packs arrays into one GLB binary buffer with their views and accessors."""

    def __init__(self) -> None:
        self.blob = bytearray()
        self.gltf = gl.GLTF2(asset=gl.Asset(generator="facerecon"))
        self.gltf.buffers = [gl.Buffer(byteLength=0)]

    def add(
        self, arr: np.ndarray, kind: str, target: int | None = None, minmax: bool = False
    ) -> int:
        a = np.ascontiguousarray(arr)
        ctype = {np.dtype(np.float32): gl.FLOAT, np.dtype(np.uint32): gl.UNSIGNED_INT}[a.dtype]
        while len(self.blob) % 4:
            self.blob.append(0)
        view = gl.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=a.nbytes)
        if target is not None:
            view.target = target
        self.blob += a.tobytes()
        self.gltf.bufferViews.append(view)
        count = len(a) if a.ndim > 1 else a.size
        acc = gl.Accessor(
            bufferView=len(self.gltf.bufferViews) - 1, componentType=ctype, count=count, type=kind
        )
        if minmax:
            flat = a.reshape(count, -1)
            acc.min = [float(x) for x in flat.min(0)]
            acc.max = [float(x) for x in flat.max(0)]
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1

    def add_sparse_vec3(self, arr: np.ndarray) -> int:
        """A float32 VEC3 accessor of ``arr`` (n, 3) stored sparsely: only its non-zero rows
        (morph-target deltas move a third of the face on average)."""
        a = np.ascontiguousarray(arr, np.float32)
        rows = np.flatnonzero(np.any(a != 0, axis=1)).astype(np.uint32)
        if len(rows) == 0 or 16 * len(rows) >= 12 * len(a):  # dense is no larger
            return self.add(a, gl.VEC3, gl.ARRAY_BUFFER, True)
        views = []
        for block in (rows, a[rows]):
            while len(self.blob) % 4:
                self.blob.append(0)
            self.gltf.bufferViews.append(
                gl.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=block.nbytes)
            )
            self.blob += np.ascontiguousarray(block).tobytes()
            views.append(len(self.gltf.bufferViews) - 1)
        acc = gl.Accessor(
            componentType=gl.FLOAT,
            count=len(a),
            type=gl.VEC3,
            min=[float(x) for x in a.min(0)],
            max=[float(x) for x in a.max(0)],
            sparse=gl.Sparse(
                count=len(rows),
                indices=gl.AccessorSparseIndices(
                    bufferView=views[0], componentType=gl.UNSIGNED_INT
                ),
                values=gl.AccessorSparseValues(bufferView=views[1]),
            ),
        )
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1

    def save(self, path: Path) -> None:
        self.gltf.buffers[0].byteLength = len(self.blob)
        self.gltf.set_binary_blob(bytes(self.blob))
        with atomic_path(path) as tmp:
            self.gltf.save_binary(str(tmp))


def _mesh_primitive(b: _Builder, V: np.ndarray, F: np.ndarray, colors: np.ndarray | None):
    attrs = gl.Attributes(POSITION=b.add(V.astype(np.float32), gl.VEC3, gl.ARRAY_BUFFER, True))
    if colors is not None:
        attrs.COLOR_0 = b.add(colors.astype(np.float32), gl.VEC3, gl.ARRAY_BUFFER)
    idx = b.add(F.astype(np.uint32).reshape(-1), gl.SCALAR, gl.ELEMENT_ARRAY_BUFFER)
    return gl.Primitive(attributes=attrs, indices=idx, mode=gl.TRIANGLES)


def write_mesh_glb(path: Path, mesh: FusedMesh) -> None:
    """A single mesh with vertex colours as GLB."""
    b = _Builder()
    b.gltf.meshes = [
        gl.Mesh(
            name="face", primitives=[_mesh_primitive(b, mesh.vertices, mesh.triangles, mesh.colors)]
        )
    ]
    b.gltf.nodes = [gl.Node(name="face", mesh=0)]
    b.gltf.scenes = [gl.Scene(nodes=[0])]
    b.gltf.scene = 0
    b.save(path)


def write_mesh_files(
    out_dir: Path,
    mesh: FusedMesh,
    stem: str = "face",
    formats: tuple[str, ...] = ("ply", "obj", "glb"),
) -> list[Path]:
    """``mesh`` as ``out_dir/stem.{ply,obj}`` (pymeshlab, with vertex colours) and ``.glb``."""
    import pymeshlab

    out_dir.mkdir(parents=True, exist_ok=True)
    ms = pymeshlab.MeshSet()
    if mesh.colors is not None:
        rgba = np.c_[mesh.colors, np.ones(len(mesh.colors))]
        ms.add_mesh(pymeshlab.Mesh(mesh.vertices, mesh.triangles, v_color_matrix=rgba))
    else:
        ms.add_mesh(pymeshlab.Mesh(mesh.vertices, mesh.triangles))
    paths = []
    for ext in [f for f in formats if f in ("ply", "obj")]:
        final = out_dir / f"{stem}.{ext}"
        with atomic_path(final) as tmp:
            ms.save_current_mesh(str(tmp), save_vertex_color=mesh.colors is not None)
            if ext == "obj":  # the writer names the object after the (temporary) file
                text = tmp.read_text()
                head, sep, rest = text.partition("\n# Vertices")
                tmp.write_text(head.replace(tmp.name, final.name) + sep + rest)
        paths.append(final)
    if "glb" in formats:
        write_mesh_glb(out_dir / f"{stem}.glb", mesh)
        paths.append(out_dir / f"{stem}.glb")
    return paths


def _held(frames: list[dict], n_exp: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame quaternions (N, 4), translations (N, 3), weights (N, n_exp); untracked frames
    hold the last tracked values (the first tracked values before the first)."""
    first = next((f for f in frames if f.get("status") == "tracked"), None)
    q = np.zeros((len(frames), 4), np.float32)
    t = np.zeros((len(frames), 3), np.float32)
    w = np.zeros((len(frames), n_exp), np.float32)
    last = first
    for i, f in enumerate(frames):
        if f.get("status") == "tracked":
            last = f
        if last is None:
            q[i] = [0, 0, 0, 1]
            continue
        q[i] = Rotation.from_matrix(np.asarray(last["R"])).as_quat()
        t[i] = last["T"]
        w[i] = last["e"]
    return q, t, w


def write_rig_glb(
    path: Path,
    vertices: np.ndarray,
    triangles: np.ndarray,
    deltas: np.ndarray,
    expression_names: list[str] | tuple[str, ...],
    frames: list[dict],
    times_s: np.ndarray,
) -> None:
    """The personalised rig: neutral mesh, one morph target per expression, and an animation.

    Args:
        vertices: (N, 3) the subject's neutral shape B_0, model frame, metres.
        triangles: (F, 3) the triangles to draw.
        deltas: (N_e, N, 3) ``B_j - B_0`` (stored as sparse accessors: the rows that move).
        expression_names: the N_e names (written in ARKit spelling).
        frames: the track's frame records (status, R, T, e).
        times_s: (len(frames),) time of each frame, seconds, increasing.
    """
    if len(frames) != len(times_s):
        raise ValueError(f"{len(frames)} frames but {len(times_s)} times")
    b = _Builder()
    prim = _mesh_primitive(b, vertices, triangles, None)
    prim.targets = [gl.Attributes(POSITION=b.add_sparse_vec3(d)) for d in deltas]
    names = [arkit_name(n) for n in expression_names]
    b.gltf.meshes = [
        gl.Mesh(
            name="face_rig",
            primitives=[prim],
            weights=[0.0] * len(names),
            extras={"targetNames": names},
        )
    ]
    b.gltf.nodes = [
        gl.Node(name="camera", rotation=_CV_TO_GLTF, children=[1]),
        gl.Node(name="head", mesh=0),
    ]
    b.gltf.scenes = [gl.Scene(nodes=[0])]
    b.gltf.scene = 0
    if len(frames):
        q, t, w = _held(frames, len(names))
        ti = b.add(np.asarray(times_s, np.float32), gl.SCALAR, None, True)
        samplers = [
            gl.AnimationSampler(input=ti, output=b.add(q, gl.VEC4), interpolation="LINEAR"),
            gl.AnimationSampler(input=ti, output=b.add(t, gl.VEC3), interpolation="LINEAR"),
            gl.AnimationSampler(
                input=ti, output=b.add(w.reshape(-1), gl.SCALAR), interpolation="LINEAR"
            ),
        ]
        channels = [
            gl.AnimationChannel(sampler=k, target=gl.AnimationChannelTarget(node=1, path=p))
            for k, p in enumerate(("rotation", "translation", "weights"))
        ]
        b.gltf.animations = [gl.Animation(name="track", samplers=samplers, channels=channels)]
    b.save(path)


def write_animation_csv(
    path: Path,
    frames: list[dict],
    times_s: np.ndarray,
    expression_names: list[str] | tuple[str, ...],
) -> None:
    """frame, time_s, status, qx, qy, qz, qw, tx, ty, tz (metres, S = R V + T in the colour
    camera frame), then one column per expression (ARKit spelling)."""
    names = [arkit_name(n) for n in expression_names]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["frame", "time_s", "status", "qx", "qy", "qz", "qw", "tx", "ty", "tz", *names])
        for f, ts in zip(frames, times_s, strict=True):
            row = [f["index"], f"{ts:.6f}", f["status"]]
            if f["status"] == "tracked":
                q = Rotation.from_matrix(np.asarray(f["R"])).as_quat()
                row += [f"{x:.7f}" for x in q] + [f"{x:.6f}" for x in f["T"]]
                row += [f"{x:.5f}" for x in f["e"]]
            else:
                row += [""] * (7 + len(names))
            wr.writerow(row)
