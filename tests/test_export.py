import csv

import numpy as np
import open3d as o3d
import pygltflib
import pytest
from scipy.spatial.transform import Rotation

from pipeline.export import (
    ARKIT_52,
    BLENDSHAPE_SETS,
    arkit_name,
    bake_colors,
    blendshape_set,
    head_yaw_pitch_roll,
    rig_poses,
    srgb_to_linear,
    write_animation_csv,
    write_livelink_csv,
    write_mesh_files,
    write_mesh_glb,
    write_rig_glb,
)
from recon.camera import PinholeCamera
from recon.fusion import FusedMesh
from recon.geometry import head_rotation


def _frames(n, n_exp):
    out = []
    for i in range(n):
        if i == 2:
            out.append({"index": i, "status": "lost"})
            continue
        R = head_rotation(0.1 * i, 0.0, 0.0)
        e = np.linspace(0, 1, n_exp) * (i / n)
        out.append(
            {
                "index": i,
                "status": "tracked",
                "R": R.tolist(),
                "T": [0, 0, 1.5 + i],
                "e": e.tolist(),
            }
        )
    return out


def _accessor(g: pygltflib.GLTF2, k: int) -> np.ndarray:
    """Decode an accessor as the glTF spec says, sparse accessors included."""
    acc = g.accessors[k]
    blob = g.binary_blob()
    types = {pygltflib.FLOAT: np.float32, pygltflib.UNSIGNED_INT: np.uint32}
    dtype = types[acc.componentType]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc.type]

    def read(view_k, dt, n, offset=0):
        view = g.bufferViews[view_k]
        return np.frombuffer(blob, dt, n, view.byteOffset + offset)

    if acc.bufferView is None:
        a = np.zeros(acc.count * width, dtype)
    else:
        a = read(acc.bufferView, dtype, acc.count * width, acc.byteOffset or 0).copy()
    a = a.reshape(acc.count, width)
    if acc.sparse is not None:
        sp = acc.sparse
        idx = read(sp.indices.bufferView, types[sp.indices.componentType], sp.count)
        a[idx] = read(sp.values.bufferView, dtype, sp.count * width).reshape(sp.count, width)
    return a if width > 1 else a[:, 0]


def test_arkit_names():
    assert arkit_name("eyeBlink_L") == "eyeBlinkLeft"
    assert arkit_name("mouthSmile_R") == "mouthSmileRight"
    assert arkit_name("jawOpen") == "jawOpen"
    assert len(ARKIT_52) == len(set(ARKIT_52)) == 52 and ARKIT_52[-1] == "tongueOut"


def _with_unused_vertex(model):
    """The model's neutral and deltas with one vertex no triangle uses, appended."""
    bs = model.blendshapes()
    B0 = np.vstack([bs.B0, [[0.0, 0.0, 9.0]]])
    dB = np.concatenate([bs.dB, np.ones((len(bs.dB), 1, 3), bs.dB.dtype)], axis=1)
    return bs, B0, dB


def test_rig_glb_round_trip(proc_model, tmp_path, cam_asym):
    bs, B0, dB = _with_unused_vertex(proc_model)
    frames = _frames(5, proc_model.n_exp)
    times = np.arange(5) / 30.0
    path = tmp_path / "rig.glb"
    names = proc_model.expression_names
    tri = proc_model.render_triangles
    write_rig_glb(path, B0, tri, dB, names, frames, times, cam_asym, blendshapes="model")
    g = pygltflib.GLTF2().load(str(path))
    assert [n.name for n in g.nodes] == ["head", "face", "sensor"]
    assert g.nodes[0].children == [1] and g.nodes[1].mesh == 0 and g.nodes[2].camera == 0
    assert g.scenes[g.scene].nodes == [0, 2]
    prim = g.meshes[0].primitives[0]
    assert len(prim.targets) == proc_model.n_exp
    assert g.meshes[0].extras["targetNames"] == [arkit_name(n) for n in names]
    # The unused vertex is gone; the rest is the neutral face at the origin, model frame.
    np.testing.assert_allclose(_accessor(g, prim.attributes.POSITION), bs.B0, atol=1e-7)
    for j in range(proc_model.n_exp):
        np.testing.assert_allclose(_accessor(g, prim.targets[j]["POSITION"]), bs.dB[j], atol=1e-7)
    assert any(g.accessors[t["POSITION"]].sparse is not None for t in prim.targets)
    normals = _accessor(g, prim.attributes.NORMAL)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)
    # The face looks down +z: its front vertices' normals point that way.
    front = bs.B0[:, 2] > np.percentile(bs.B0[:, 2], 90)
    assert np.median(normals[front, 2]) > 0.7
    mat = g.materials[prim.material].pbrMetallicRoughness
    assert mat.metallicFactor == 0.0 and mat.baseColorFactor[0] > mat.baseColorFactor[2]
    dense = bs.dB.nbytes + bs.B0.nbytes + tri.astype(np.uint32).nbytes
    assert path.stat().st_size < dense  # the deltas that do not move are not stored
    np.testing.assert_array_equal(_accessor(g, prim.indices).reshape(-1, 3), tri)
    # A second reader (Open3D's glTF loader) sees the same mesh.
    assert len(o3d.io.read_triangle_mesh(str(path)).triangles) == len(tri)
    anim = g.animations[0]
    targets = {(c.target.node, c.target.path) for c in anim.channels}
    assert targets == {(0, "rotation"), (0, "translation"), (1, "weights")}
    sampler = {c.target.path: anim.samplers[c.sampler] for c in anim.channels}
    np.testing.assert_allclose(_accessor(g, sampler["rotation"].input), times, atol=1e-7)
    w = _accessor(g, sampler["weights"].output).reshape(5, -1)
    assert w.shape == (5, proc_model.n_exp)
    np.testing.assert_allclose(w[2], w[1])  # a lost frame holds the last tracked weights
    # Translations are relative to the mean tracked position, in glTF axes (z towards the
    # viewer): the tracked z are 1.5, 2.5, 4.5, 5.5 m ahead of the camera, mean 3.5.
    tr = _accessor(g, sampler["translation"].output)
    np.testing.assert_allclose(tr[:, 2], [2.0, 1.0, 1.0, -1.0, -2.0], atol=1e-6)
    np.testing.assert_allclose(g.nodes[2].translation, [0.0, 0.0, 3.5], atol=1e-6)
    q = _accessor(g, sampler["rotation"].output)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(q[0], [0, 0, 0, 1], atol=1e-6)  # frontal: no turn in the world
    cam = g.cameras[0].perspective
    assert cam.yfov == pytest.approx(2 * np.arctan(cam_asym.height / (2 * cam_asym.fy)))
    assert cam.aspectRatio == pytest.approx(cam_asym.width / cam_asym.height)
    with pytest.raises(ValueError, match="times"):
        write_rig_glb(path, B0, tri, dB, names, frames, times[:3])


def test_the_sensor_node_sees_the_head_where_the_camera_saw_it(proc_model, cam_asym, tmp_path):
    """The animated head, seen through the glTF camera node (looking down -z, y up), projects
    to the pixels where the track put it (OpenCV camera: S = R V + T)."""
    bs = proc_model.blendshapes()
    frames = []
    for i in range(4):
        R = head_rotation(0.3 * i - 0.4, 0.1 * i, -0.05 * i)
        T = [0.02 * i - 0.03, 0.01 - 0.02 * i, 0.6 + 0.1 * i]
        frames.append({"index": i, "status": "tracked", "R": R.tolist(), "T": T, "e": []})
    poses = rig_poses(frames)
    path = tmp_path / "r.glb"
    write_rig_glb(
        path,
        bs.B0,
        proc_model.render_triangles,
        bs.dB[:0],
        [],
        frames,
        np.arange(4.0),
        cam_asym,
        blendshapes="model",
    )
    sensor = np.asarray(pygltflib.GLTF2().load(str(path)).nodes[2].translation)
    V = bs.B0[::50].astype(np.float64)
    for i, f in enumerate(frames):
        S = V @ np.asarray(f["R"]).T + f["T"]
        want = np.c_[
            cam_asym.fx * S[:, 0] / S[:, 2] + cam_asym.cx,
            cam_asym.fy * S[:, 1] / S[:, 2] + cam_asym.cy,
        ]
        Rw = Rotation.from_quat(poses.rotation[i]).as_matrix()
        P = V @ Rw.T + poses.translation[i] - sensor  # world -> the sensor's frame
        got = np.c_[
            cam_asym.fx * P[:, 0] / -P[:, 2] + cam_asym.cx,
            -cam_asym.fy * P[:, 1] / -P[:, 2] + cam_asym.cy,
        ]
        np.testing.assert_allclose(got, want, atol=1e-3)


def test_arkit52_rig_combines_halves_and_adds_tongue_out(proc_model, tmp_path):
    bs = proc_model.blendshapes()
    names = list(proc_model.expression_names)
    frames = _frames(3, proc_model.n_exp)
    path = tmp_path / "rig.glb"
    tri = proc_model.render_triangles
    got = write_rig_glb(path, bs.B0, tri, bs.dB, names, frames, np.arange(3) / 30.0)
    assert got.names == ARKIT_52 and got.unused == ()
    g = pygltflib.GLTF2().load(str(path))
    assert g.meshes[0].extras["targetNames"] == list(ARKIT_52)
    assert [n.name for n in g.nodes] == ["head", "face"]  # no camera given: no sensor node
    targets = g.meshes[0].primitives[0].targets
    delta = {a: _accessor(g, targets[k]["POSITION"]) for k, a in enumerate(ARKIT_52)}
    L, R = names.index("browInnerUp_L"), names.index("browInnerUp_R")
    np.testing.assert_allclose(delta["browInnerUp"], bs.dB[L] + bs.dB[R], atol=1e-6)
    np.testing.assert_allclose(delta["eyeBlinkLeft"], bs.dB[names.index("eyeBlink_L")], atol=1e-7)
    assert not np.any(delta["tongueOut"]) and not np.any(delta["jawForward"])
    anim = g.animations[0]
    wk = next(anim.samplers[c.sampler] for c in anim.channels if c.target.path == "weights")
    w = _accessor(g, wk.output).reshape(3, 52)
    e = np.asarray(frames[1]["e"])
    k = ARKIT_52.index("browInnerUp")
    assert w[1, k] == pytest.approx((e[L] + e[R]) / 2, abs=1e-6)
    assert w[1, ARKIT_52.index("jawOpen")] == pytest.approx(e[names.index("jawOpen")], abs=1e-6)
    assert not np.any(w[:, ARKIT_52.index("tongueOut")])
    with pytest.raises(ValueError, match="arkit52"):
        blendshape_set(names, "arkit")


def test_rigs_of_the_real_model_pass_the_khronos_validator(ict_model, tmp_path, gltf_validator):
    bs = ict_model.blendshapes()
    frames = _frames(4, ict_model.n_exp)
    cam = PinholeCamera(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)
    paths = []
    colors = np.random.default_rng(3).uniform(0, 1, (len(bs.B0), 3))
    for kind in BLENDSHAPE_SETS:
        paths.append(tmp_path / f"{kind}.glb")
        write_rig_glb(
            paths[-1],
            bs.B0,
            ict_model.render_triangles,
            bs.dB,
            ict_model.expression_names,
            frames,
            np.arange(4) / 30.0,
            cam,
            kind,
            colors=colors if kind == "arkit52" else None,
        )
    reports = gltf_validator(*paths)
    assert len(reports) == 2
    for r in reports:
        assert (r["errors"], r["warnings"], r["infos"]) == (0, 0, 0), r["messages"][:5]
    g = pygltflib.GLTF2().load(str(paths[0]))
    assert len(g.meshes[0].primitives[0].targets) == 52
    # The baked colours, linear as glTF wants them, under a white material.
    used = np.unique(ict_model.render_triangles)
    col = _accessor(g, g.meshes[0].primitives[0].attributes.COLOR_0)
    np.testing.assert_allclose(col, srgb_to_linear(colors[used]), atol=1e-6)
    assert g.materials[0].pbrMetallicRoughness.baseColorFactor == [1.0, 1.0, 1.0, 1.0]
    # ICT-FaceKit's render mesh has vertices no triangle uses; the rig drops them.
    n_used = len(np.unique(ict_model.render_triangles))
    assert n_used < len(bs.B0) and g.accessors[0].count == n_used


def test_the_validator_fails_a_broken_file(tmp_path, gltf_validator):
    """The check above can fail: an accessor that points past its buffer is an error."""
    s = o3d.geometry.TriangleMesh.create_sphere(0.05, resolution=4)
    path = tmp_path / "m.glb"
    write_mesh_glb(path, FusedMesh(np.asarray(s.vertices), np.asarray(s.triangles), None))
    g = pygltflib.GLTF2().load(str(path))
    g.accessors[0].count += 10
    g.save_binary(str(tmp_path / "bad.glb"))
    good, bad = gltf_validator(path, tmp_path / "bad.glb")
    assert (good["errors"], good["warnings"]) == (0, 0)
    assert bad["errors"] > 0


def test_animation_csv(proc_model, tmp_path):
    frames = _frames(4, proc_model.n_exp)
    write_animation_csv(
        tmp_path / "a.csv", frames, np.arange(4) / 25.0, proc_model.expression_names
    )
    with open(tmp_path / "a.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 and rows[2]["status"] == "lost" and rows[2]["qw"] == ""
    assert float(rows[3]["time_s"]) == pytest.approx(0.12)
    assert float(rows[1]["tz"]) == pytest.approx(2.5)
    name = arkit_name(proc_model.expression_names[-1])
    assert float(rows[3][name]) == pytest.approx(frames[3]["e"][-1], abs=1e-5)


def test_livelink_csv(proc_model, tmp_path):
    names = list(proc_model.expression_names)
    frames = _frames(4, proc_model.n_exp)
    frames[3]["R"] = head_rotation(0.3, -0.2, 0.1).tolist()
    write_livelink_csv(tmp_path / "l.csv", frames, np.array([0.0, 1 / 30, 2 / 30, 3661.55]), names)
    with open(tmp_path / "l.csv") as fh:
        rows = list(csv.reader(fh))
    head = rows[0]
    assert head[:2] == ["Timecode", "BlendShapeCount"] and len(head) == 2 + 52 + 9
    assert (
        head[2] == "EyeBlinkLeft"
        and head[53] == "TongueOut"
        and head[54:57] == ["HeadYaw", "HeadPitch", "HeadRoll"]
    )
    assert [r[0] for r in rows[1:]] == [
        "00:00:00:00.000",
        "00:00:00:01.000",
        "00:00:00:02.000",
        "01:01:01:16.500",
    ]
    assert all(r[1] == "61" for r in rows[1:])
    col = {n: k for k, n in enumerate(head)}
    e3 = frames[3]["e"]
    assert float(rows[4][col["JawOpen"]]) == pytest.approx(e3[names.index("jawOpen")], abs=1e-5)
    assert rows[3][2:] == rows[2][2:]  # the lost frame holds the last tracked values
    # A head turned 0.3 rad to its left, looking 0.2 rad up, tilted 0.1 rad to its right.
    yaw, pitch, roll = (float(rows[4][col[k]]) for k in ("HeadYaw", "HeadPitch", "HeadRoll"))
    assert (yaw, pitch, roll) == pytest.approx((0.3, 0.2, 0.1), abs=1e-5)
    assert head_yaw_pitch_roll(head_rotation(0.0, 0.0, 0.0)) == pytest.approx((0, 0, 0), abs=1e-9)


def test_mesh_files(tmp_path):
    s = o3d.geometry.TriangleMesh.create_sphere(0.05, resolution=10)
    V, F = np.asarray(s.vertices), np.asarray(s.triangles)
    C = np.tile([1.0, 0.5, 0.0], (len(V), 1))
    paths = write_mesh_files(tmp_path / "mesh", FusedMesh(V, F, C))
    assert [p.suffix for p in paths] == [".ply", ".obj", ".glb"]
    back = o3d.io.read_triangle_mesh(str(paths[0]))
    assert len(back.triangles) == len(F)
    np.testing.assert_allclose(np.asarray(back.vertex_colors), C, atol=1 / 255)
    assert len(o3d.io.read_triangle_mesh(str(paths[1])).triangles) == len(F)
    g = pygltflib.GLTF2().load(str(paths[2]))
    assert g.meshes[0].primitives[0].attributes.COLOR_0 is not None


def test_blender_imports_the_rig_upright_facing_the_camera(ict_model, tmp_path):
    """Blender's own glTF importer (Debian's Blender, headless): the 52 ARKit shape keys, the
    head upright (Blender's z up), the face towards its default camera and the sensor."""
    import json
    import subprocess
    from pathlib import Path

    bs = ict_model.blendshapes()
    frames = [
        {
            "index": i,
            "status": "tracked",
            "R": np.diag([1.0, -1.0, -1.0]).tolist(),
            "T": [0.0, 0.0, 2.0],
            "e": [0.0] * ict_model.n_exp,
        }
        for i in range(3)
    ]
    cam = PinholeCamera(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)
    path = tmp_path / "rig.glb"
    write_rig_glb(
        path,
        bs.B0,
        ict_model.render_triangles,
        bs.dB,
        ict_model.expression_names,
        frames,
        np.arange(3) / 30.0,
        cam,
    )
    script = Path(__file__).parent / "scripts" / "blender_import.py"
    p = subprocess.run(
        ["blender", "-b", "--factory-startup", "--python", str(script), "--", str(path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("RESULT")), None)
    assert line is not None, p.stdout[-2000:] + p.stderr[-2000:]
    got = json.loads(line[len("RESULT") :])
    assert got["shape_keys"] == ["Basis", *ARKIT_52]
    V = np.asarray(got["vertices"])
    ext = np.ptp(V, axis=0)
    assert ext[2] > ext[1] and ext[2] > ext[0]  # taller (z) than deep (y) or wide (x): upright
    nose = V[np.argmin(V[:, 1])]  # the most forward point, Blender's front is -y
    assert abs(nose[0]) < 0.01 and nose[2] > np.median(V[:, 2])
    # Blender's default camera and the sensor both look at the face from the front.
    for name in ("Camera", "sensor"):
        assert np.asarray(got["cameras"][name])[1] < -1.0, got["cameras"]
    assert np.asarray(got["cameras"]["sensor"]) == pytest.approx([0.0, -2.0, 0.0], abs=1e-4)


def test_colours_are_baked_from_the_fused_mesh_where_it_lies_near():
    V = np.array([[0.0, 0.0, 0.1], [0.01, 0.0, 0.1], [0.0, 0.0, -0.1]])
    fused = FusedMesh(
        np.array([[0.0, 0.0, 0.102], [0.011, 0.0, 0.1]]),
        np.array([[0, 1, 1]]),
        np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    )
    got = bake_colors(V, fused, max_dist_m=0.005)
    np.testing.assert_allclose(got[:2], [[1, 0, 0], [0, 1, 0]])
    assert got[2, 0] > got[2, 2] > 0  # the back of the head, never seen: skin
    assert bake_colors(V, FusedMesh(fused.vertices, fused.triangles, None)) is None
    np.testing.assert_allclose(
        srgb_to_linear([0.0, 0.04045, 0.5, 1.0]), [0.0, 0.04045 / 12.92, 0.214041, 1.0], atol=1e-6
    )
