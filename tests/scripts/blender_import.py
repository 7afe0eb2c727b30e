"""Run by Blender (``blender -b --factory-startup --python THIS -- FILE.glb``): import a glTF
with Blender's own importer and print what it made as one ``RESULT{json}`` line."""

import json
import sys

import numpy

numpy.bool = bool  # Blender 3.4's glTF importer still uses the alias NumPy removed
import bpy  # noqa: E402

path = sys.argv[sys.argv.index("--") + 1]
bpy.ops.import_scene.gltf(filepath=path)
out = {"objects": [[o.name, o.type] for o in bpy.data.objects]}
face = bpy.data.objects["face"]
keys = face.data.shape_keys.key_blocks if face.data.shape_keys else []
out["shape_keys"] = [k.name for k in keys]
bpy.context.scene.frame_set(0)
ev = face.evaluated_get(bpy.context.evaluated_depsgraph_get())
V = [list(ev.matrix_world @ v.co) for v in ev.data.vertices]
out["vertices"] = V
out["cameras"] = {
    o.name: list(o.matrix_world.translation) for o in bpy.data.objects if o.type == "CAMERA"
}
print("RESULT" + json.dumps(out))
