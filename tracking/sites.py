"""Marker sites: where on the skin each FP's marker dot sits (a function of the rest mesh alone).

A performer's marker sits on skin next to a crease, not in it. :func:`marker_sites` picks each
crease FP's site; the synthetic renderer (:mod:`shaders.synth_render`) paints dots there, and the
tracker can take the sites' rest positions (:func:`site_positions`) as the markers' 3D layout.
"""
from __future__ import annotations

import numpy as np

from rigging.rig import Rig, fp_index

#: Marker dot radius on the rest skin, IODs (the synthetic renderer's default).
DOT_RADIUS_IOD = 0.025

#: FPs that lie in a crease of the reference face (lid margins, canthi, nostril wings, lip-slit
#: ends): a dot painted on them folds into the crease, its centroid off by pixels.
CREASE_FPS = (
    "eye_inner_l", "eye_inner_r", "eye_outer_l", "eye_outer_r",
    "eyelid_upper_l", "eyelid_upper_r", "eyelid_lower_l", "eyelid_lower_r",
    "nostril_l", "nostril_r", "mouth_corner_l", "mouth_corner_r",
)

#: How far a marker site may lie from its FP, IODs: 0.05 IOD (4 mm) keeps its motion close to
#: the FP's while leaving the crease.
SITE_REACH_IOD = 0.05

#: Weights of the marker-site score: 1 - flatness (|sum of area normals| / sum of their lengths
#: over the dot's patch) + FACING_WEIGHT (1 - the patch normal's z) + DISTANCE_WEIGHT distance /
#: reach: flat skin first, then skin facing the camera (+Z), then nearness to the FP.
SITE_FACING_WEIGHT = 1.0
SITE_DISTANCE_WEIGHT = 0.3

#: Crease FPs whose marker site must lie lateral of the FP (farther from the midline): a nostril
#: wing's and a lip-slit end's medial side is the crease itself.
LATERAL_SITE_FPS = ("nostril_l", "nostril_r", "mouth_corner_l", "mouth_corner_r")

#: Candidate points per triangle edge when searching a marker site (a barycentric grid).
SITE_GRID_STEPS = 4


def marker_sites(rig: Rig, dot_radius: float, *, reach_iod: float = SITE_REACH_IOD) -> tuple[np.ndarray, np.ndarray]:
    """Where each FP's marker dot is painted: (30,) triangle and (30, 3) barycentric coordinates.

    FPs outside :data:`CREASE_FPS` keep their anchor (``rig.fp_triangles``, ``rig.fp_barycentric``).
    For a crease FP, candidate points (a barycentric grid on every rest triangle within reach) are
    scored by the flatness and camera-facing of the skin under a dot there and by their distance to
    the FP (:data:`SITE_FACING_WEIGHT`, :data:`SITE_DISTANCE_WEIGHT`); the best wins. Deterministic:
    a function of the rest mesh alone.
    """
    v, f = rig.vertices, rig.faces
    tris = np.array(rig.fp_triangles, dtype=np.int64).copy()
    bary = np.array(rig.fp_barycentric, dtype=np.float64).copy()
    reach = reach_iod * rig.iod
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area_normals = np.cross(p1 - p0, p2 - p0)
    lengths = np.linalg.norm(area_normals, axis=1)
    centroids = (p0 + p1 + p2) / 3.0
    edge = float(np.linalg.norm(p1 - p0, axis=1).max())
    n = SITE_GRID_STEPS
    a, b = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = a + b <= n
    grid = np.column_stack([a[keep], b[keep], n - a[keep] - b[keep]]) / n  # (g, 3)
    patch = 1.5 * dot_radius
    midline = float(rig.fp_positions[[fp_index("nose_tip"), fp_index("chin")], 0].mean())
    for name in CREASE_FPS:
        k = fp_index(name)
        fp = rig.fp_positions[k]
        near = np.flatnonzero(np.linalg.norm(centroids - fp, axis=1) <= reach + edge)
        pts = np.einsum("gc,tcd->tgd", grid, v[f[near]]).reshape(-1, 3)
        owner = np.repeat(near, len(grid))
        which = np.tile(np.arange(len(grid)), len(near))
        dist = np.linalg.norm(pts - fp, axis=1)
        inside = dist <= reach
        if name in LATERAL_SITE_FPS:
            inside &= np.abs(pts[:, 0] - midline) >= abs(fp[0] - midline) + 0.5 * dot_radius
        pts, owner, which, dist = pts[inside], owner[inside], which[inside], dist[inside]
        # the dot's patch: faces whose centroid lies within 1.5 dot radii of the candidate
        local = np.flatnonzero(np.linalg.norm(centroids - fp, axis=1) <= reach + patch + edge)
        cl = centroids[local]
        # (c, l) squared distances by |p|^2 + |c|^2 - 2 p.c: one matrix product, not a (c, l, 3) array
        d2 = (pts * pts).sum(1)[:, None] + (cl * cl).sum(1)[None] - 2.0 * (pts @ cl.T)
        w = (d2 <= patch**2).astype(np.float64)
        summed = w @ area_normals[local]
        total = w @ lengths[local]
        norm = np.linalg.norm(summed, axis=1)
        flat = np.where(total > 0, norm / np.maximum(total, 1e-300), 0.0)
        facing = np.where(norm > 0, summed[:, 2] / np.maximum(norm, 1e-300), -1.0)
        score = (1.0 - flat) + SITE_FACING_WEIGHT * (1.0 - facing) + SITE_DISTANCE_WEIGHT * dist / reach
        best = int(np.argmin(score))
        tris[k], bary[k] = owner[best], grid[which[best]]
    return tris, bary



def site_positions(rig: Rig, dot_radius_iod: float = DOT_RADIUS_IOD) -> np.ndarray:
    """(30, 3) rest positions of the marker sites (rig units)."""
    tris, bary = marker_sites(rig, dot_radius_iod * rig.iod)
    return np.einsum("fc,fcd->fd", bary, rig.vertices[rig.faces[tris]])


def site_normals(rig: Rig, sites: np.ndarray, dot_radius_iod: float = DOT_RADIUS_IOD) -> np.ndarray:
    """(30, 3) unit mean normal of the rest skin under each marker's dot (faces whose centroid lies
    within twice the dot radius of its site ``sites`` (30, 3)): the way the dot as a whole faces."""
    v, f = rig.vertices, rig.faces
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area_normals = np.cross(p1 - p0, p2 - p0)
    centroids = (p0 + p1 + p2) / 3.0
    reach = 2.0 * dot_radius_iod * rig.iod
    normals = np.zeros((len(sites), 3))
    for k, site in enumerate(np.asarray(sites, dtype=np.float64)):
        d2 = np.sum((centroids - site) ** 2, axis=1)
        near = d2 <= reach**2
        if not near.any():
            near = d2 <= d2.min()
        normals[k] = area_normals[near].sum(axis=0)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.where(length > 0, normals / np.maximum(length, 1e-300), np.array([0.0, 0.0, 1.0]))
