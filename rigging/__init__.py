"""easyrig's rigging layer: meshes, the reference rig, registration, weight transfer, skinning.

Pure numpy / scipy / trimesh. Never imports Qt or OpenGL (see DESIGN.md, "Layers").
"""
from rigging.errors import EasyrigError, MeshError, RigFileError
from rigging.rig import FP_NAMES, JOINT_NAMES, ROOT_JOINT, MAX_INFLUENCES, Rig

__all__ = [
    "EasyrigError",
    "MeshError",
    "RigFileError",
    "FP_NAMES",
    "JOINT_NAMES",
    "ROOT_JOINT",
    "MAX_INFLUENCES",
    "Rig",
]
