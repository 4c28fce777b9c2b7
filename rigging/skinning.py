"""Linear blend skinning on the CPU: the reference the GPU path is checked against.

v' = sum_i w_i T_i v, with T_i the 4x4 world transform of joint i relative to its rest pose
(inverse bind matrix already applied).
"""
from __future__ import annotations

import numpy as np


def skin(vertices: np.ndarray, joints: np.ndarray, weights: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """Skin rest-pose vertices.

    Parameters
    ----------
    vertices : (n, 3) float64
        Rest positions.
    joints : (n, k) int
        Joint index of each influence.
    weights : (n, k) float
        Influence weights (summing to 1 per vertex for an affine result).
    transforms : (J, 4, 4) float
        Per-joint transforms relative to the rest pose.

    Returns
    -------
    (n, 3) float64
        Skinned positions.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    joints = np.asarray(joints)
    weights = np.asarray(weights, dtype=np.float64)
    transforms = np.asarray(transforms, dtype=np.float64)
    n = len(vertices)
    if vertices.shape != (n, 3):
        raise ValueError(f"vertices must be (n, 3); got {vertices.shape}")
    if joints.shape != weights.shape or joints.ndim != 2 or len(joints) != n:
        raise ValueError(f"joints and weights must both be ({n}, k); got {joints.shape} and {weights.shape}")
    if transforms.ndim != 3 or transforms.shape[1:] != (4, 4):
        raise ValueError(f"transforms must be (J, 4, 4); got {transforms.shape}")
    if joints.size and (joints.min() < 0 or joints.max() >= len(transforms)):
        raise ValueError(f"joint indices must lie in [0, {len(transforms)}); got [{joints.min()}, {joints.max()}]")
    # Blend the 3x4 affine parts per vertex: (n, 3, 4) = sum_k w_k T[j_k].
    affine = transforms[:, :3, :]
    blended = np.einsum("nk,nkij->nij", weights, affine[joints])
    return np.einsum("nij,nj->ni", blended[:, :, :3], vertices) + blended[:, :, 3]


def skin_rig(rig, transforms: np.ndarray) -> np.ndarray:
    """Skin a :class:`rigging.rig.Rig` with (31, 4, 4) joint transforms; returns (n, 3) float64."""
    return skin(rig.vertices, rig.joints, rig.weights, transforms)


def skin_dense(vertices: np.ndarray, dense_weights: np.ndarray, displacements: np.ndarray) -> np.ndarray:
    """Translation-only skinning with a dense (n, J) weight matrix: v + W @ d, d (J, 3).

    The fast path for FP offsets (every joint a pure translation), used by fitting and benchmarks.
    """
    return np.asarray(vertices, dtype=np.float64) + np.asarray(dense_weights) @ np.asarray(displacements)
