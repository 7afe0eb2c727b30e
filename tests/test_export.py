import csv

import numpy as np
import open3d as o3d
import pygltflib
import pytest

from pipeline.export import (
    arkit_name,
    write_animation_csv,
    write_mesh_files,
    write_rig_glb,
)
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


def test_rig_glb_round_trip(proc_model, tmp_path):
    bs = proc_model.blendshapes()
    frames = _frames(5, proc_model.n_exp)
    times = np.arange(5) / 30.0
    path = tmp_path / "rig.glb"
    write_rig_glb(
        path, bs.B0, proc_model.render_triangles, bs.dB, proc_model.expression_names, frames, times
    )
    g = pygltflib.GLTF2().load(str(path))
    prim = g.meshes[0].primitives[0]
    assert len(prim.targets) == proc_model.n_exp
    names = g.meshes[0].extras["targetNames"]
    assert names == [arkit_name(n) for n in proc_model.expression_names]
    np.testing.assert_allclose(_accessor(g, prim.attributes.POSITION), bs.B0, atol=1e-7)
    for j in range(proc_model.n_exp):
        np.testing.assert_allclose(_accessor(g, prim.targets[j]["POSITION"]), bs.dB[j], atol=1e-7)
    assert any(g.accessors[t["POSITION"]].sparse is not None for t in prim.targets)
    dense = bs.dB.nbytes + bs.B0.nbytes + proc_model.render_triangles.astype(np.uint32).nbytes
    assert path.stat().st_size < dense  # the deltas that do not move are not stored
    tri = _accessor(g, prim.indices).reshape(-1, 3)
    np.testing.assert_array_equal(tri, proc_model.render_triangles)
    # A second reader (Open3D's glTF loader) sees the same mesh.
    other = o3d.io.read_triangle_mesh(str(path))
    assert len(other.triangles) == len(proc_model.render_triangles)
    anim = g.animations[0]
    assert {c.target.path for c in anim.channels} == {"rotation", "translation", "weights"}
    t_in = _accessor(g, anim.samplers[0].input)
    np.testing.assert_allclose(t_in, times, atol=1e-7)
    w = _accessor(g, anim.samplers[2].output).reshape(5, -1)
    assert w.shape == (5, proc_model.n_exp)
    np.testing.assert_allclose(w[2], w[1])  # a lost frame holds the last tracked weights
    tr = _accessor(g, anim.samplers[1].output)
    np.testing.assert_allclose(tr[:, 2], [1.5, 2.5, 2.5, 4.5, 5.5])
    q = _accessor(g, anim.samplers[0].output)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    with pytest.raises(ValueError, match="times"):
        write_rig_glb(
            path,
            bs.B0,
            proc_model.render_triangles,
            bs.dB,
            proc_model.expression_names,
            frames,
            times[:3],
        )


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
