"""A small exact z-buffer used by the reference-rig build (tools only).

Pixel (i, j) centre: x = xmin + (j + 0.5) * dx, y = ymax - (i + 0.5) * dy, looking down -Z.
"""
from __future__ import annotations

import numpy as np


def zbuffer(vertices: np.ndarray, faces: np.ndarray, bounds, size) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Front-most z, triangle id and barycentric coordinates per pixel.

    Returns depth (H, W) float64 (-inf where empty), tri (H, W) int64 (-1 where empty) and
    bary (H, W, 3) float64.
    """
    (x0, x1), (y0, y1) = bounds
    h, w = size
    dx, dy = (x1 - x0) / w, (y1 - y0) / h
    depth = np.full((h, w), -np.inf)
    tri = np.full((h, w), -1, dtype=np.int64)
    bary = np.zeros((h, w, 3))
    px = np.c_[(vertices[:, 0] - x0) / dx - 0.5, (y1 - vertices[:, 1]) / dy - 0.5]
    for t, f in enumerate(faces):
        p = px[f]
        z = vertices[f, 2]
        j0, j1 = max(int(np.floor(p[:, 0].min())), 0), min(int(np.ceil(p[:, 0].max())), w - 1)
        i0, i1 = max(int(np.floor(p[:, 1].min())), 0), min(int(np.ceil(p[:, 1].max())), h - 1)
        if j1 < j0 or i1 < i0:
            continue
        jj, ii = np.meshgrid(np.arange(j0, j1 + 1), np.arange(i0, i1 + 1))
        a, b, c = p
        den = (b[1] - c[1]) * (a[0] - c[0]) + (c[0] - b[0]) * (a[1] - c[1])
        if abs(den) < 1e-12:
            continue
        l1 = ((b[1] - c[1]) * (jj - c[0]) + (c[0] - b[0]) * (ii - c[1])) / den
        l2 = ((c[1] - a[1]) * (jj - c[0]) + (a[0] - c[0]) * (ii - c[1])) / den
        l3 = 1.0 - l1 - l2
        inside = (l1 >= -1e-9) & (l2 >= -1e-9) & (l3 >= -1e-9)
        zz = l1 * z[0] + l2 * z[1] + l3 * z[2]
        upd = inside & (zz > depth[ii, jj])
        ui, uj = ii[upd], jj[upd]
        depth[ui, uj] = zz[upd]
        tri[ui, uj] = t
        bary[ui, uj] = np.c_[l1[upd], l2[upd], l3[upd]]
    return depth, tri, bary
