"""Run inside Blender (blender -b --factory-startup --python import_glb.py -- FILE.glb FRAME...):
imports the .glb with Blender's own glTF importer and prints one line "RESULT {json}": the
armatures (bone names), the meshes (armature modifier, vertex groups), the other objects, the
actions' frame ranges, the fps and, at each FRAME, every pose bone's head in world coordinates."""

import json
import sys

import bpy

try:
    import numpy
except ImportError:                 # Blender's glTF importer needs it; say so instead of failing
    print("SKIP Blender's Python has no numpy (Debian: apt-get install python3-numpy)")
    sys.exit(0)
# Debian's Blender 3.4 importer still spells numpy.bool, which numpy 1.24 (Debian's) removed.
if not hasattr(numpy, "bool"):
    numpy.bool = bool

path, frames = sys.argv[sys.argv.index("--") + 1], [int(f) for f in sys.argv[sys.argv.index("--") + 2:]]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=path)
scene = bpy.context.scene
arm = [o for o in bpy.data.objects if o.type == "ARMATURE"]
out = {
    "armatures": {o.name: [b.name for b in o.data.bones] for o in arm},
    "meshes": {o.name: {"armature": next((m.object.name for m in o.modifiers if m.type == "ARMATURE" and m.object), None),
                        "groups": [g.name for g in o.vertex_groups], "vertices": len(o.data.vertices)}
               for o in bpy.data.objects if o.type == "MESH"},
    "objects": [o.name for o in bpy.data.objects],
    "actions": {a.name: list(a.frame_range) for a in bpy.data.actions},
    "fps": scene.render.fps / scene.render.fps_base,
    "heads": {},
}
for f in frames:
    scene.frame_set(f)
    out["heads"][str(f)] = {b.name: list(o.matrix_world @ b.head) for o in arm for b in o.pose.bones}
print("RESULT " + json.dumps(out))
