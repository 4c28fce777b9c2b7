"""The rig: a skinned mesh driven by a root joint and 30 feature points (FPs).

Conventions (DESIGN.md): right-handed, +Y up, the face looks toward +Z, ``_l`` is the subject's own
left at +X. Geometry is float64; float32 only at the GL boundary and in rig files.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: The fixed set of 30 feature points, in the order used by every array indexed by FP.
FP_NAMES: tuple[str, ...] = (
    "brow_inner_l", "brow_inner_r", "brow_mid_l", "brow_mid_r", "brow_outer_l", "brow_outer_r",
    "eye_inner_l", "eye_inner_r", "eye_outer_l", "eye_outer_r",
    "eyelid_upper_l", "eyelid_upper_r", "eyelid_lower_l", "eyelid_lower_r",
    "nose_tip", "nostril_l", "nostril_r",
    "cheek_l", "cheek_r",
    "mouth_corner_l", "mouth_corner_r", "lip_upper_mid", "lip_lower_mid",
    "lip_upper_l", "lip_upper_r", "lip_lower_l", "lip_lower_r",
    "chin", "jaw_l", "jaw_r",
)

#: The root joint: everything not driven by an FP follows the head.
ROOT_JOINT = "head"

#: Joint order in every rig: the root first, then one joint per FP (joint index = FP index + 1).
JOINT_NAMES: tuple[str, ...] = (ROOT_JOINT, *FP_NAMES)

#: Influences per vertex: two glTF JOINTS_n/WEIGHTS_n sets of four.
MAX_INFLUENCES = 8

#: FPs of the upper and lower lip, used to detect and resolve lip conflicts (paper 6.2).
UPPER_LIP_FPS: tuple[str, ...] = ("lip_upper_mid", "lip_upper_l", "lip_upper_r")
LOWER_LIP_FPS: tuple[str, ...] = ("lip_lower_mid", "lip_lower_l", "lip_lower_r")


def fp_index(name: str) -> int:
    """Index of FP ``name`` in :data:`FP_NAMES`; ValueError listing the valid names otherwise."""
    try:
        return FP_NAMES.index(name)
    except ValueError:
        raise ValueError(
            f"unknown feature point {name!r}; valid names are: {', '.join(FP_NAMES)}"
        ) from None


def mirror_name(name: str) -> str:
    """The left/right mirror of an FP or joint name (``brow_inner_l`` <-> ``brow_inner_r``)."""
    if name.endswith("_l"):
        return name[:-2] + "_r"
    if name.endswith("_r"):
        return name[:-2] + "_l"
    return name


@dataclass
class Rig:
    """A face mesh skinned to the root joint and the 30 FPs.

    Attributes
    ----------
    vertices : (n, 3) float64
        Rest-pose vertex positions, in the mesh's own units and frame.
    faces : (m, 3) int64
        Triangles, indices into ``vertices``.
    fp_positions : (30, 3) float64
        Rest positions of the FPs in :data:`FP_NAMES` order, on the skin surface.
    head_position : (3,) float64
        Rest position of the root joint ``head`` (the head centre; pivot for head motion).
    joints : (n, 8) int64
        Joint indices into :data:`JOINT_NAMES` of each vertex's influences (0 = ``head``).
    weights : (n, 8) float64
        Influence weights, non-negative, summing to 1 per vertex; unused slots have weight 0.
    fp_triangles : (30,) int64 or None
        Triangle of ``faces`` each FP is anchored to.
    fp_barycentric : (30, 3) float64 or None
        Barycentric coordinates of each FP in its triangle.
    vertex_ids : (n,) int64 or None
        For the reference rig: the hm08 vertex index of each vertex.
    extras : dict
        Provenance and anything else stored in the rig file's extras (JSON-serialisable).
    """

    vertices: np.ndarray
    faces: np.ndarray
    fp_positions: np.ndarray
    head_position: np.ndarray
    joints: np.ndarray
    weights: np.ndarray
    fp_triangles: np.ndarray | None = None
    fp_barycentric: np.ndarray | None = None
    vertex_ids: np.ndarray | None = None
    extras: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, dtype=np.float64)
        self.faces = np.asarray(self.faces, dtype=np.int64)
        self.fp_positions = np.asarray(self.fp_positions, dtype=np.float64)
        self.head_position = np.asarray(self.head_position, dtype=np.float64).reshape(3)
        self.joints = np.asarray(self.joints, dtype=np.int64)
        self.weights = np.asarray(self.weights, dtype=np.float64)
        n = len(self.vertices)
        if self.vertices.shape != (n, 3) or self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise ValueError(
                f"Rig expects vertices (n, 3) and faces (m, 3); got {self.vertices.shape} and {self.faces.shape}"
            )
        if self.fp_positions.shape != (len(FP_NAMES), 3):
            raise ValueError(f"Rig expects fp_positions (30, 3); got {self.fp_positions.shape}")
        if self.joints.shape != (n, MAX_INFLUENCES) or self.weights.shape != (n, MAX_INFLUENCES):
            raise ValueError(
                f"Rig expects joints and weights ({n}, {MAX_INFLUENCES}); got {self.joints.shape} and {self.weights.shape}"
            )
        if self.fp_triangles is not None:
            self.fp_triangles = np.asarray(self.fp_triangles, dtype=np.int64)
        if self.fp_barycentric is not None:
            self.fp_barycentric = np.asarray(self.fp_barycentric, dtype=np.float64)
        if self.vertex_ids is not None:
            self.vertex_ids = np.asarray(self.vertex_ids, dtype=np.int64)

    @property
    def joint_positions(self) -> np.ndarray:
        """(31, 3) float64 rest positions of the joints in :data:`JOINT_NAMES` order."""
        return np.vstack([self.head_position[None], self.fp_positions])

    @property
    def iod(self) -> float:
        """Inter-ocular distance |eye_outer_l - eye_outer_r| in the rig's units."""
        return float(
            np.linalg.norm(self.fp_positions[fp_index("eye_outer_l")] - self.fp_positions[fp_index("eye_outer_r")])
        )

    def dense_weights(self) -> np.ndarray:
        """(n, 31) float64 weight matrix: column j is the influence of joint j on each vertex."""
        dense = np.zeros((len(self.vertices), len(JOINT_NAMES)))
        np.add.at(dense, (np.arange(len(self.vertices))[:, None], self.joints), self.weights)
        return dense

    def fp_offsets_to_transforms(self, offsets: dict[str, Any] | np.ndarray) -> np.ndarray:
        """(31, 4, 4) joint transforms that translate each FP by its offset; ``head`` stays.

        ``offsets`` is a mapping FP name -> [dx, dy, dz] (missing FPs stay still) or a (30, 3) array.
        """
        return fp_offsets_to_transforms(offsets)


def fp_offsets_to_transforms(offsets: dict[str, Any] | np.ndarray, head: np.ndarray | None = None) -> np.ndarray:
    """(31, 4, 4) float64 joint transforms from FP offsets.

    Parameters
    ----------
    offsets : mapping FP name -> (3,), or (30, 3) array
        Translation of each FP from its rest position. Unknown names raise ValueError listing the
        valid ones; FPs not named stay still.
    head : (4, 4) float64, optional
        Transform of the root joint (head motion), applied to every joint after the FP offset.
    """
    t = np.tile(np.eye(4), (len(JOINT_NAMES), 1, 1))
    if isinstance(offsets, dict):
        for name, d in offsets.items():
            i = fp_index(name)
            d = np.asarray(d, dtype=np.float64)
            if d.shape != (3,) or not np.all(np.isfinite(d)):
                raise ValueError(f"offset of {name!r} must be 3 finite numbers [dx, dy, dz]; got {d.tolist()}")
            t[i + 1, :3, 3] = d
    else:
        arr = np.asarray(offsets, dtype=np.float64)
        if arr.shape != (len(FP_NAMES), 3):
            raise ValueError(f"offsets array must be (30, 3); got {arr.shape}")
        t[1:, :3, 3] = arr
    if head is not None:
        t = np.asarray(head, dtype=np.float64) @ t
    return t
