"""Weight transfer (paper section 6.2): inverse distance weighting from the source triangle each
target vertex lands on, lip conflicts resolved by geodesic distance, a smooth blend into ``head`` at
the crop border, and rigid parts (eyeballs, teeth, hair cards) bound to one joint each.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import dijkstra

from rigging.geometry import edge_graph
from rigging.rig import FP_NAMES, LOWER_LIP_FPS, MAX_INFLUENCES, UPPER_LIP_FPS, fp_index

#: Weights fade into ``head`` between these distances to the nearest landmark (fraction of the
#: IOD), so the crop border leaves no seam when the face moves.
BLEND_START_IOD = 0.75
BLEND_END_IOD = 1.0

#: Joint index of each lip FP and of its counterpart on the other lip (mid <-> mid, l <-> l, r <-> r).
_UPPER = np.array([fp_index(n) + 1 for n in UPPER_LIP_FPS])
_LOWER = np.array([fp_index(n) + 1 for n in LOWER_LIP_FPS])

#: FPs a rigid part never follows: the lids slide over the eyeballs, they do not carry them.
_NOT_CARRIERS = {"eyelid_upper_l", "eyelid_upper_r", "eyelid_lower_l", "eyelid_lower_r"}

#: A rigid part follows an FP only if its centre lies within this distance of it (fraction of the
#: IOD); otherwise it follows ``head``.
RIGID_FP_RADIUS_IOD = 0.35


def idw_weights(src_vertices: np.ndarray, src_faces: np.ndarray, src_dense: np.ndarray, tri: np.ndarray,
                point: np.ndarray) -> np.ndarray:
    """Dense (k, J) weights of points on source triangles by inverse distance weighting of the
    triangle's three vertices (paper 6.2: w_i proportional to 1 / |V_i - P|)."""
    f = src_faces[tri]
    d = np.linalg.norm(src_vertices[f] - point[:, None, :], axis=2)
    exact = d < 1e-12
    inv = 1.0 / np.maximum(d, 1e-12)
    inv = np.where(exact.any(1, keepdims=True), exact.astype(np.float64), inv)
    c = inv / inv.sum(1, keepdims=True)
    return np.einsum("kt,ktj->kj", c, src_dense[f])


def keep_largest(dense: np.ndarray, k: int = MAX_INFLUENCES) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest influences per row, renormalised: (joints (n, k) int64, weights (n, k))."""
    order = np.argsort(-dense, axis=1, kind="stable")[:, :k]
    w = np.take_along_axis(dense, order, 1)
    w = np.clip(w, 0.0, None)
    s = w.sum(1, keepdims=True)
    empty = s[:, 0] <= 0
    w = np.divide(w, s, out=np.zeros_like(w), where=s > 0)
    order = np.where(empty[:, None], 0, order)
    w[empty, 0] = 1.0
    return order.astype(np.int64), w


def resolve_lip_conflicts(dense: np.ndarray, vertices: np.ndarray, faces: np.ndarray, fp_positions: np.ndarray,
                          subset: np.ndarray, iod: float) -> tuple[np.ndarray, int]:
    """Swap lip influences by geodesic distance on the target (paper 6.2).

    For each vertex of ``subset`` influenced by a lip FP, the geodesic distance to that FP and to
    its counterpart on the other lip are compared; the influence moves to the nearer one. A vertex
    nearer (geodesically) to one lip's FPs than to the other's keeps no influence from the other lip.

    Returns the corrected dense weights and the number of vertices changed.
    """
    lip_joints = np.r_[_UPPER, _LOWER]
    touched = subset[(dense[subset][:, lip_joints] > 0).any(1)]
    if len(touched) == 0:
        return dense, 0
    g = edge_graph(vertices, faces)
    # Sources: the target vertex nearest each lip FP.
    from scipy.spatial import cKDTree

    used = np.unique(faces)
    tree = cKDTree(vertices[used])
    _, nn = tree.query(fp_positions[lip_joints - 1])
    src = used[nn]
    geo = dijkstra(g, directed=False, indices=src, limit=3.0 * iod)  # (6, n)
    geo = geo[:, touched]
    out = dense.copy()
    w = out[touched]
    gu, gl = geo[: len(_UPPER)], geo[len(_UPPER):]
    for a in range(len(_UPPER)):
        u, lo = _UPPER[a], _LOWER[a]
        to_lower = gl[a] < gu[a]
        w[to_lower, lo] += w[to_lower, u]
        w[to_lower, u] = 0.0
        to_upper = gu[a] < gl[a]
        w[to_upper, u] += w[to_upper, lo]
        w[to_upper, lo] = 0.0
    # A vertex of one lip keeps no influence from the other lip's FPs.
    upper_side = gu.min(0) < gl.min(0)
    for a in range(len(_UPPER)):
        u, lo = _UPPER[a], _LOWER[a]
        w[upper_side, u] += w[upper_side, lo]
        w[upper_side, lo] = 0.0
        w[~upper_side, lo] += w[~upper_side, u]
        w[~upper_side, u] = 0.0
    changed = int((np.abs(w - out[touched]).sum(1) > 1e-9).sum())
    out[touched] = w
    return out, changed


def blend_to_head(dense: np.ndarray, distance_iod: np.ndarray, *, start: float = BLEND_START_IOD,
                  end: float = BLEND_END_IOD) -> np.ndarray:
    """Fade FP influences into ``head`` (column 0) between ``start`` and ``end`` (smoothstep)."""
    t = np.clip((distance_iod - start) / max(end - start, 1e-9), 0.0, 1.0)
    keep = 1.0 - t * t * (3 - 2 * t)
    out = dense * keep[:, None]
    out[:, 0] += 1.0 - out.sum(1)
    return out


def rigid_part_joint(center: np.ndarray, fp_positions: np.ndarray, iod: float) -> int:
    """Joint index a rigid part follows: the nearest FP within :data:`RIGID_FP_RADIUS_IOD` of its
    centre (eyelid FPs excluded), else ``head`` (0)."""
    d = np.linalg.norm(fp_positions - center, axis=1)
    for name in _NOT_CARRIERS:
        d[fp_index(name)] = np.inf
    k = int(np.argmin(d))
    return k + 1 if d[k] < RIGID_FP_RADIUS_IOD * iod else 0


__all__ = ["idw_weights", "keep_largest", "resolve_lip_conflicts", "blend_to_head", "rigid_part_joint", "FP_NAMES"]
