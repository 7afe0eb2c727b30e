"""Files the run exports: the cleaned face mesh (PLY, OBJ, GLB), the personalised rig with its
animation (GLB with morph targets), and the per-frame animation as CSV (the model's own weights,
and a Live Link Face-style CSV of ARKit's 52).

Coordinates: meshes are in the head (model) frame, metres, y up with the face looking down +z,
the glTF convention. Colours are sRGB in PLY / OBJ and linear in glTF's ``COLOR_0``, as each
format wants. ``rig.glb``'s scene (see :func:`write_rig_glb`): a node ``head`` whose
child ``face`` holds the mesh at the origin (its neutral pose when the animation is not played),
and a node ``sensor``, the recording's colour camera as a glTF camera. The world is the colour
camera's frame turned to glTF's axes (x right, y up, z towards the viewer; a half turn about
x of OpenCV's) and moved so that the head's mean tracked position is the origin. The animation
moves ``head`` (rotation, translation) and the morph weights of ``face``: seen through
``sensor``, the head moves as it did in the recording.

Morph targets are named like ARKit's blendshapes. With ``export.blendshapes=arkit52`` (the
default) the rig carries exactly ARKit's 52 (:data:`ARKIT_52`, Apple's order): ICT-FaceKit's
``eyeBlink_L`` becomes ``eyeBlinkLeft``, its left and right halves of ``browInnerUp`` and
``cheekPuff`` are one target each (their deltas summed, their weights averaged), and
``tongueOut``, which the model lacks, is present and 0. With ``model`` it carries the model's
own expressions (ICT-FaceKit's 53) in ARKit spelling. Frames that were not tracked hold the last
tracked pose and weights in the GLB and the Live Link CSV; in ``animation.csv`` their values are
empty and ``status`` says why.
"""

from __future__ import annotations

import csv
import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pygltflib as gl
from scipy.spatial.transform import Rotation

from recon.atomic import atomic_path
from recon.camera import PinholeCamera
from recon.fusion import FusedMesh

log = logging.getLogger(__name__)

_CV_TO_GLTF = np.diag([1.0, -1.0, -1.0])
"""OpenCV camera axes (x right, y down, z forward) to glTF's (x right, y up, z backward)."""

ARKIT_52 = (
    "eyeBlinkLeft",
    "eyeLookDownLeft",
    "eyeLookInLeft",
    "eyeLookOutLeft",
    "eyeLookUpLeft",
    "eyeSquintLeft",
    "eyeWideLeft",
    "eyeBlinkRight",
    "eyeLookDownRight",
    "eyeLookInRight",
    "eyeLookOutRight",
    "eyeLookUpRight",
    "eyeSquintRight",
    "eyeWideRight",
    "jawForward",
    "jawLeft",
    "jawRight",
    "jawOpen",
    "mouthClose",
    "mouthFunnel",
    "mouthPucker",
    "mouthLeft",
    "mouthRight",
    "mouthSmileLeft",
    "mouthSmileRight",
    "mouthFrownLeft",
    "mouthFrownRight",
    "mouthDimpleLeft",
    "mouthDimpleRight",
    "mouthStretchLeft",
    "mouthStretchRight",
    "mouthRollLower",
    "mouthRollUpper",
    "mouthShrugLower",
    "mouthShrugUpper",
    "mouthPressLeft",
    "mouthPressRight",
    "mouthLowerDownLeft",
    "mouthLowerDownRight",
    "mouthUpperUpLeft",
    "mouthUpperUpRight",
    "browDownLeft",
    "browDownRight",
    "browInnerUp",
    "browOuterUpLeft",
    "browOuterUpRight",
    "cheekPuff",
    "cheekSquintLeft",
    "cheekSquintRight",
    "noseSneerLeft",
    "noseSneerRight",
    "tongueOut",
)
"""ARKit's 52 blendshape names in Apple's order (``ARFaceAnchor.BlendShapeLocation``, the order
of Live Link Face's CSV)."""

BLENDSHAPE_SETS = ("arkit52", "model")
"""The choices of ``export.blendshapes``."""

LIVELINK_EXTRA = (
    "HeadYaw",
    "HeadPitch",
    "HeadRoll",
    "LeftEyeYaw",
    "LeftEyePitch",
    "LeftEyeRoll",
    "RightEyeYaw",
    "RightEyePitch",
    "RightEyeRoll",
)
"""The columns after the 52 weights in a Live Link Face CSV (radians)."""

SKIN_RGBA = (0.80, 0.62, 0.53, 1.0)
"""The rig's material colour (linear RGB)."""


def arkit_name(name: str) -> str:
    """ICT-FaceKit's expression name in ARKit's spelling (``eyeBlink_L`` -> ``eyeBlinkLeft``)."""
    return re.sub(r"_L$", "Left", re.sub(r"_R$", "Right", name))


@dataclass(frozen=True)
class BlendshapeSet:
    """The rig's morph targets as linear maps of the model's expressions.

    Attributes:
        names: the K target names.
        weights: (K, N_e) a target's weight is ``weights @ e`` (an average of its sources).
        deltas: (K, N_e) a target's delta is ``deltas @ dB`` (the sum of its sources).
        unused: the model's expressions no target uses.
    """

    names: tuple[str, ...]
    weights: np.ndarray
    deltas: np.ndarray
    unused: tuple[str, ...]


def blendshape_set(expression_names, kind: str = "arkit52") -> BlendshapeSet:
    """The targets ``kind`` (one of :data:`BLENDSHAPE_SETS`) makes of the model's expressions.

    ``arkit52``: each of :data:`ARKIT_52` from the expression of that name (ARKit spelling), else
    from its ``Left`` and ``Right`` halves (ICT-FaceKit's ``browInnerUp_L/_R``), else none (a
    target that does not move, weight 0). ``model``: one target per expression.
    """
    spelled = [arkit_name(n) for n in expression_names]
    n = len(spelled)
    if kind == "model":
        eye = np.eye(n)
        return BlendshapeSet(tuple(spelled), eye, eye.copy(), ())
    if kind != "arkit52":
        raise ValueError(
            f"export.blendshapes must be one of {', '.join(BLENDSHAPE_SETS)}, not {kind!r}"
        )
    W = np.zeros((len(ARKIT_52), n))
    D = np.zeros((len(ARKIT_52), n))
    for k, name in enumerate(ARKIT_52):
        src = [j for j, s in enumerate(spelled) if s == name]
        if not src:
            src = [j for j, s in enumerate(spelled) if s in (name + "Left", name + "Right")]
        D[k, src] = 1.0
        if src:
            W[k, src] = 1.0 / len(src)
    unused = tuple(expression_names[j] for j in np.flatnonzero(~D.any(0)))
    return BlendshapeSet(ARKIT_52, W, D, unused)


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
        if len(rows) == 0:  # an accessor without a buffer view is all zeros
            acc = gl.Accessor(
                byteOffset=None,
                componentType=gl.FLOAT,
                count=len(a),
                type=gl.VEC3,
                min=[0.0] * 3,
                max=[0.0] * 3,
            )
            self.gltf.accessors.append(acc)
            return len(self.gltf.accessors) - 1
        if 16 * len(rows) >= 12 * len(a):  # dense is no larger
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
            byteOffset=None,  # no bufferView: the base is zeros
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


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] (a camera's) to linear ones (glTF's ``COLOR_0``)."""
    c = np.clip(np.asarray(c, np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def bake_colors(
    vertices: np.ndarray, mesh: FusedMesh, max_dist_m: float = 0.005
) -> np.ndarray | None:
    """Per-vertex sRGB colours for ``vertices`` (the rig's neutral, head frame) from the fused
    mesh's nearest vertex within ``max_dist_m``; farther vertices (the back of the head, what
    the camera never saw) get :data:`SKIN_RGBA`'s colour. None when the mesh has no colours."""
    from scipy.spatial import cKDTree

    if mesh.colors is None or len(mesh.vertices) == 0:
        return None
    dist, idx = cKDTree(mesh.vertices).query(vertices, distance_upper_bound=max_dist_m)
    skin = (np.asarray(SKIN_RGBA[:3]) ** (1 / 2.2)).clip(0, 1)  # the material's colour, sRGB
    out = np.tile(skin, (len(vertices), 1))
    near = np.isfinite(dist)
    out[near] = np.asarray(mesh.colors)[idx[near]]
    return out


def _mesh_primitive(b: _Builder, V: np.ndarray, F: np.ndarray, colors: np.ndarray | None):
    """Positions, indices and, given sRGB ``colors``, glTF's linear ``COLOR_0``."""
    attrs = gl.Attributes(POSITION=b.add(V.astype(np.float32), gl.VEC3, gl.ARRAY_BUFFER, True))
    if colors is not None:
        attrs.COLOR_0 = b.add(srgb_to_linear(colors).astype(np.float32), gl.VEC3, gl.ARRAY_BUFFER)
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
        if n_exp:
            w[i] = last["e"]
    return q, t, w


def _vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (+z where a vertex's triangles cancel out)."""
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    N = np.zeros_like(V, dtype=np.float64)
    for k in range(3):
        np.add.at(N, F[:, k], fn)
    length = np.linalg.norm(N, axis=1, keepdims=True)
    N = np.where(length > 1e-20, N / np.maximum(length, 1e-30), [0.0, 0.0, 1.0])
    return N.astype(np.float32)


@dataclass(frozen=True)
class RigPoses:
    """The head's motion in the rig's world (see the module docstring).

    Attributes:
        rotation: (N, 4) quaternions (x, y, z, w), consecutive ones in the same hemisphere.
        translation: (N, 3) metres, relative to ``origin``.
        origin: (3,) the head's mean tracked position in the glTF-axes camera frame; the camera
            sits at ``-origin`` in the world.
    """

    rotation: np.ndarray
    translation: np.ndarray
    origin: np.ndarray


def rig_poses(frames: list[dict]) -> RigPoses:
    """The track's poses (``S = R V + T``, OpenCV camera) as the rig's ``head`` node's motion;
    untracked frames hold the last tracked pose (the first one before the first)."""
    q, t, _ = _held(frames, 0)
    tracked = [f for f in frames if f.get("status") == "tracked"]
    R = Rotation.from_quat(q).as_matrix() if len(q) else np.zeros((0, 3, 3))
    Rw = _CV_TO_GLTF @ R if tracked else np.tile(np.eye(3), (len(frames), 1, 1))
    Tw = t.astype(np.float64) @ _CV_TO_GLTF.T
    origin = (
        np.mean([_CV_TO_GLTF @ np.asarray(f["T"], np.float64) for f in tracked], axis=0)
        if tracked
        else np.zeros(3)
    )
    quat = Rotation.from_matrix(Rw).as_quat() if len(Rw) else np.zeros((0, 4))
    for i in range(1, len(quat)):  # no half-way flips for a linear interpolation
        if np.dot(quat[i], quat[i - 1]) < 0:
            quat[i] = -quat[i]
    trans = Tw - origin if tracked else np.zeros_like(Tw)
    return RigPoses(quat.astype(np.float32), trans.astype(np.float32), origin)


def _sensor_camera(camera: PinholeCamera) -> gl.Camera:
    """The colour camera as a glTF perspective camera (its vertical field of view and aspect;
    glTF has no principal point, so the view is centred)."""
    return gl.Camera(
        name="sensor",
        type="perspective",
        perspective=gl.Perspective(
            yfov=float(2 * np.arctan(camera.height / (2 * camera.fy))),
            aspectRatio=float(camera.width / camera.height),
            znear=0.01,
            zfar=100.0,
        ),
    )


def write_rig_glb(
    path: Path,
    vertices: np.ndarray,
    triangles: np.ndarray,
    deltas: np.ndarray,
    expression_names: list[str] | tuple[str, ...],
    frames: list[dict],
    times_s: np.ndarray,
    camera: PinholeCamera | None = None,
    blendshapes: str = "arkit52",
    colors: np.ndarray | None = None,
) -> BlendshapeSet:
    """The personalised rig: neutral mesh with normals and a skin material (and the subject's
    own colours per vertex, when given), one morph target per blendshape of ``blendshapes``
    (:func:`blendshape_set`), and the recording's animation.

    The scene (see the module docstring): ``head`` (animated rotation and translation) with the
    mesh node ``face`` (animated weights) as its child, and ``sensor``, the colour camera, when
    ``camera`` is given. Vertices no triangle uses are left out.

    Args:
        vertices: (N, 3) the subject's neutral shape B_0, model frame, metres.
        triangles: (F, 3) the triangles to draw.
        deltas: (N_e, N, 3) ``B_j - B_0`` (stored as sparse accessors: the rows that move).
        expression_names: the N_e names.
        frames: the track's frame records (status, R, T, e).
        times_s: (len(frames),) time of each frame, seconds, increasing.
        camera: the recording's colour camera.
        blendshapes: ``arkit52`` or ``model``.
        colors: (N, 3) sRGB in [0, 1] per vertex (:func:`bake_colors`), stored as glTF's linear
            ``COLOR_0`` under a white material.

    Returns:
        The blendshape set written.
    """
    if len(frames) != len(times_s):
        raise ValueError(f"{len(frames)} frames but {len(times_s)} times")
    bset = blendshape_set(list(expression_names), blendshapes)
    if bset.unused:
        log.warning(
            "rig: the model's %s have no ARKit name and are left out of rig.glb "
            "(export.blendshapes=model keeps them)",
            ", ".join(bset.unused),
        )
    used = np.unique(np.asarray(triangles).reshape(-1))
    remap = np.full(len(vertices), -1, np.int64)
    remap[used] = np.arange(len(used))
    V = np.asarray(vertices, np.float64)[used]
    F = remap[np.asarray(triangles)]
    D = np.tensordot(bset.deltas, np.asarray(deltas, np.float64)[:, used], axes=1)

    b = _Builder()
    C = None if colors is None else np.asarray(colors, np.float64)[used]
    prim = _mesh_primitive(b, V, F, C)
    prim.attributes.NORMAL = b.add(_vertex_normals(V, F), gl.VEC3, gl.ARRAY_BUFFER)
    prim.material = 0
    prim.targets = [gl.Attributes(POSITION=b.add_sparse_vec3(d)) for d in D]
    b.gltf.materials = [
        gl.Material(
            name="skin",
            pbrMetallicRoughness=gl.PbrMetallicRoughness(
                baseColorFactor=list(SKIN_RGBA) if C is None else [1.0, 1.0, 1.0, 1.0],
                metallicFactor=0.0,
                roughnessFactor=0.6,
            ),
        )
    ]
    names = list(bset.names)
    b.gltf.meshes = [
        gl.Mesh(
            name="face_rig",
            primitives=[prim],
            weights=[0.0] * len(names),
            extras={"targetNames": names},
        )
    ]
    poses = rig_poses(frames)
    b.gltf.nodes = [gl.Node(name="head", children=[1]), gl.Node(name="face", mesh=0)]
    if camera is not None:
        b.gltf.cameras = [_sensor_camera(camera)]
        b.gltf.nodes.append(
            gl.Node(
                name="sensor",
                camera=0,
                translation=[float(x) for x in -poses.origin],
                extras={
                    "fx": camera.fx,
                    "fy": camera.fy,
                    "cx": camera.cx,
                    "cy": camera.cy,
                    "width": camera.width,
                    "height": camera.height,
                },
            )
        )
    b.gltf.scenes = [gl.Scene(name="recording", nodes=[0, 2] if camera is not None else [0])]
    b.gltf.scene = 0
    if len(frames):
        _, _, e = _held(frames, len(expression_names))
        w = np.clip(e.astype(np.float64) @ bset.weights.T, 0.0, 1.0).astype(np.float32)
        ti = b.add(np.asarray(times_s, np.float32), gl.SCALAR, None, True)
        samplers = [
            gl.AnimationSampler(
                input=ti, output=b.add(poses.rotation, gl.VEC4), interpolation="LINEAR"
            ),
            gl.AnimationSampler(
                input=ti, output=b.add(poses.translation, gl.VEC3), interpolation="LINEAR"
            ),
            gl.AnimationSampler(
                input=ti, output=b.add(w.reshape(-1), gl.SCALAR), interpolation="LINEAR"
            ),
        ]
        channels = [
            gl.AnimationChannel(sampler=k, target=gl.AnimationChannelTarget(node=node, path=p))
            for k, (node, p) in enumerate(((0, "rotation"), (0, "translation"), (1, "weights")))
        ]
        b.gltf.animations = [gl.Animation(name="track", samplers=samplers, channels=channels)]
    b.save(path)
    return bset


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


def _timecode(t: float, fps: float) -> str:
    """``HH:MM:SS:FF.fff`` (frames at ``fps``, with the fraction of a frame) as Live Link Face
    writes it."""
    whole = int(np.floor(t))
    frame = (t - whole) * fps
    h, rem = divmod(whole, 3600)
    m, sec = divmod(rem, 60)
    return f"{h:02d}:{m:02d}:{sec:02d}:{int(frame):02d}.{int(round((frame % 1) * 1000)) % 1000:03d}"


def head_yaw_pitch_roll(R: np.ndarray) -> tuple[float, float, float]:
    """Yaw, pitch, roll (radians) of a head pose ``S = R V + T`` (OpenCV camera), as angles of
    the head relative to facing the camera: yaw about its up axis (positive: the head turns to
    its own left), pitch about its left-right axis (positive: it looks up), roll about its
    forward axis (positive: it tilts towards its own right shoulder) — intrinsic y, x, z."""
    M = _CV_TO_GLTF @ np.asarray(R, np.float64)  # identity when facing the camera
    yaw, pitch, roll = Rotation.from_matrix(M).as_euler("YXZ")
    return float(yaw), float(-pitch), float(roll)


def write_livelink_csv(
    path: Path,
    frames: list[dict],
    times_s: np.ndarray,
    expression_names: list[str] | tuple[str, ...],
    fps: float = 30.0,
) -> None:
    """The track as Live Link Face writes a take: ``Timecode, BlendShapeCount``, ARKit's 52
    weights (Live Link's capitalised names, Apple's order), then :data:`LIVELINK_EXTRA` in radians
    (head yaw / pitch / roll from :func:`head_yaw_pitch_roll`; the eyes' angles 0: the tracker
    reads gaze only as the ``eyeLook*`` weights). Timecodes count from the recording's start at
    ``fps``. Untracked frames hold the last tracked values, as in the rig."""
    if len(frames) != len(times_s):
        raise ValueError(f"{len(frames)} frames but {len(times_s)} times")
    bset = blendshape_set(list(expression_names), "arkit52")
    q, _, e = _held(frames, len(expression_names))
    w = np.clip(e.astype(np.float64) @ bset.weights.T, 0.0, 1.0)
    names = [n[0].upper() + n[1:] for n in ARKIT_52]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["Timecode", "BlendShapeCount", *names, *LIVELINK_EXTRA])
        for k, ts in enumerate(times_s):
            ypr = head_yaw_pitch_roll(Rotation.from_quat(q[k]).as_matrix())
            row = [_timecode(float(ts), fps), len(names) + len(LIVELINK_EXTRA)]
            row += [f"{x:.6f}" for x in w[k]] + [f"{x:.6f}" for x in ypr] + ["0"] * 6
            wr.writerow(row)
