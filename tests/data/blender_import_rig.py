"""Run inside Blender: import a rig file with the glTF importer and print what came in as JSON.

    blender --background --factory-startup --python tests/data/blender_import_rig.py -- RIG.glb
"""
import json
import sys

import numpy

# Debian's Blender 3.4 glTF importer still uses numpy.bool, removed in numpy 1.24.
if "bool" not in vars(numpy):
    numpy.bool = bool

import bpy  # noqa: E402

path = sys.argv[sys.argv.index("--") + 1]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=path)
armatures = [o for o in bpy.data.objects if o.type == "ARMATURE"]
meshes = [o for o in bpy.data.objects if o.type == "MESH"]
result = {"armatures": len(armatures), "meshes": len(meshes), "bones": [], "groups": [], "vertices": 0}
if armatures:
    result["bones"] = [bone.name for bone in armatures[0].data.bones]
    result["bone_heads"] = {bone.name: list(bone.head_local) for bone in armatures[0].data.bones}
if meshes:
    mesh = meshes[0]
    result["groups"] = [group.name for group in mesh.vertex_groups]
    result["vertices"] = len(mesh.data.vertices)
    result["weight_sums"] = [sum(g.weight for g in v.groups) for v in mesh.data.vertices]
print("EASYRIG_RESULT " + json.dumps(result))
