"""A provisional reference rig built straight from MakeHuman's hm08 data, for development.

Used only while :mod:`rigging.reference` is missing: the hm08 body skin above the neck in metres,
30 FPs placed by hand-measured frontal XY positions snapped to the front-most surface, and
Gaussian-falloff weights (the lips kept apart). The shipped reference rig replaces it.
"""
from __future__ import annotations

import functools

import numpy as np

from rigging.rig import FP_NAMES, JOINT_NAMES, LOWER_LIP_FPS, MAX_INFLUENCES, UPPER_LIP_FPS, Rig, fp_index

#: Neck cut height in hm08 decimetres.
NECK_Y_DM = 5.9

#: Frontal (x, y) of each FP on hm08 in decimetres, measured on a 512 px depth image (left side;
#: the right is mirrored).
_FP_XY_DM = {
    "brow_inner_l": (0.17, 7.55), "brow_mid_l": (0.34, 7.62), "brow_outer_l": (0.52, 7.55),
    "eye_inner_l": (0.215, 7.285), "eye_outer_l": (0.43, 7.29),
    "eyelid_upper_l": (0.326, 7.33), "eyelid_lower_l": (0.326, 7.25),
    "nose_tip": (0.0, 6.94), "nostril_l": (0.15, 6.88), "cheek_l": (0.38, 7.0),
    "mouth_corner_l": (0.235, 6.612), "lip_upper_mid": (0.0, 6.67), "lip_lower_mid": (0.0, 6.55),
    "lip_upper_l": (0.12, 6.655), "lip_lower_l": (0.12, 6.565),
    "chin": (0.0, 6.32), "jaw_l": (0.36, 6.32),
}


def _fp_xy() -> np.ndarray:
    xy = np.zeros((len(FP_NAMES), 2))
    for name in FP_NAMES:
        if name in _FP_XY_DM:
            xy[fp_index(name)] = _FP_XY_DM[name]
        else:
            x, y = _FP_XY_DM[name[:-2] + "_l"]
            xy[fp_index(name)] = (-x, y)
    return xy


def head_mesh_dm() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (k, 3) dm, faces (m, 3), hm08 ids (k,)) of the body skin above the neck."""
    from tools import makehuman as mh

    b = mh.base_mesh()
    v = b.vertices
    tris = np.array([(f[0], f[k], f[k + 1]) for f in b.group_faces("body") for k in range(1, len(f) - 1)])
    tris = tris[(v[tris][:, :, 1] > NECK_Y_DM).all(1)]
    ids, inv = np.unique(tris, return_inverse=True)
    return v[ids], inv.reshape(-1, 3).astype(np.int64), ids.astype(np.int64)


@functools.lru_cache(maxsize=1)
def provisional_reference() -> Rig:
    from rigging.depth import render_depth

    vdm, faces, ids = head_mesh_dm()
    v = vdm * 0.1
    xy = _fp_xy() * 0.1
    bounds = ((-0.12, 0.12), (0.59, 0.86))
    img = render_depth(v, faces, bounds, (1024, 1024))
    ij = np.rint(img.xy_to_pixels(xy)).astype(int)
    tri = img.tri_id[ij[:, 0], ij[:, 1]]
    assert (tri >= 0).all()
    p = np.column_stack([xy, img.depth[ij[:, 0], ij[:, 1]]])
    # Barycentric of p in its triangle (projected on XY).
    a, b_, c = v[faces[tri, 0]], v[faces[tri, 1]], v[faces[tri, 2]]
    bary = _bary_xy(p[:, :2], a[:, :2], b_[:, :2], c[:, :2])
    fp = bary[:, :1] * a + bary[:, 1:2] * b_ + bary[:, 2:] * c
    iod = np.linalg.norm(fp[fp_index("eye_outer_l")] - fp[fp_index("eye_outer_r")])
    # Gaussian falloff weights; the lips kept apart by the height of the mouth line.
    d = np.linalg.norm(v[:, None, :] - fp[None], axis=2)
    w_fp = np.exp(-((d / (0.22 * iod)) ** 2))
    mouth_y = fp[fp_index("mouth_corner_l"), 1]
    upper = v[:, 1] >= mouth_y
    lips = np.array([fp_index(n) for n in UPPER_LIP_FPS]), np.array([fp_index(n) for n in LOWER_LIP_FPS])
    near_mouth = np.abs(v[:, 0]) < np.abs(fp[fp_index("mouth_corner_l"), 0]) * 1.3
    w_fp[np.ix_(upper & near_mouth, lips[1])] = 0
    w_fp[np.ix_(~upper & near_mouth, lips[0])] = 0
    total = w_fp.sum(1)
    head = np.clip(1.0 - total, 0.0, None)
    dense = np.column_stack([head, w_fp])
    order = np.argsort(-dense, axis=1)[:, :MAX_INFLUENCES]
    w = np.take_along_axis(dense, order, 1)
    w /= w.sum(1, keepdims=True)
    return Rig(
        vertices=v, faces=faces, fp_positions=fp, head_position=np.array([0.0, 0.70, 0.01]),
        joints=order, weights=w, fp_triangles=tri, fp_barycentric=bary, vertex_ids=ids,
        extras={"name": "provisional hm08 head"},
    )


def _bary_xy(p, a, b, c):
    v0, v1, v2 = b - a, c - a, p - a
    d00 = (v0 * v0).sum(1)
    d01 = (v0 * v1).sum(1)
    d11 = (v1 * v1).sum(1)
    d20 = (v2 * v0).sum(1)
    d21 = (v2 * v1).sum(1)
    den = d00 * d11 - d01 * d01
    l1 = (d11 * d20 - d01 * d21) / den
    l2 = (d00 * d21 - d01 * d20) / den
    return np.column_stack([1 - l1 - l2, l1, l2])


__all__ = ["provisional_reference", "JOINT_NAMES"]
