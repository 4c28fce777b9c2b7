"""Frontal orthographic depth images of a mesh, with a map from every pixel back to the surface.

The paper registers faces on depth images (section 5): a frontal orthographic Z-buffer makes the
registration independent of mesh resolution. This module holds a CPU rasteriser of its own; a GPU
one (``shaders/``) with the same signature may be injected as ``depth_fn``.

Pixel convention (shared with the GPU renderer): pixel ``(i, j)`` of an ``(H, W)`` image over
``bounds = ((xmin, xmax), (ymin, ymax))`` has its centre at
``x = xmin + (j + 0.5) * (xmax - xmin) / W`` and ``y = ymax - (i + 0.5) * (ymax - ymin) / H``
(row 0 at the top, +Y up, the face looking toward +Z, so the front-most surface has the largest z).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

#: Signature of an injectable depth rasteriser (CPU here, GPU in ``shaders/``).
DepthFn = Callable[..., tuple[np.ndarray, np.ndarray]]

#: Candidate pixels handled per chunk by the CPU rasteriser: bounds peak memory (~100 MB).
_CHUNK_PIXELS = 2_000_000


def rasterize_depth(
    vertices: np.ndarray,
    faces: np.ndarray,
    bounds: tuple[tuple[float, float], tuple[float, float]],
    size: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray]:
    """Orthographic Z-buffer of a triangle mesh seen from +Z, on the CPU.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    bounds : ((xmin, xmax), (ymin, ymax))
        The rectangle of the XY plane the image covers.
    size : (H, W)
        Image size in pixels.

    Returns
    -------
    depth : (H, W) float64
        Front-most (largest) z of the surface at each pixel centre, NaN where no triangle covers it.
    tri_id : (H, W) int64
        Index of the triangle seen at each pixel, -1 where none.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    (xmin, xmax), (ymin, ymax) = bounds
    h, w = int(size[0]), int(size[1])
    depth = np.full(h * w, -np.inf)
    tri_id = np.full(h * w, -1, dtype=np.int64)
    if len(f) == 0:
        return np.full((h, w), np.nan), tri_id.reshape(h, w)
    # Continuous pixel coordinates: column u = (x - xmin)/dx - 0.5, row r = (ymax - y)/dy - 0.5, so
    # pixel centres sit on integers.
    dx = (xmax - xmin) / w
    dy = (ymax - ymin) / h
    u = (v[:, 0] - xmin) / dx - 0.5
    r = (ymax - v[:, 1]) / dy - 0.5
    z = v[:, 2]
    # Per-corner columns (reductions over an axis of length 3 are slow in numpy).
    u0, u1, u2 = u[f[:, 0]], u[f[:, 1]], u[f[:, 2]]
    q0, q1, q2 = r[f[:, 0]], r[f[:, 1]], r[f[:, 2]]
    c0 = np.ceil(np.minimum(np.minimum(u0, u1), u2)).astype(np.int64)
    c1 = np.floor(np.maximum(np.maximum(u0, u1), u2)).astype(np.int64)
    r0 = np.ceil(np.minimum(np.minimum(q0, q1), q2)).astype(np.int64)
    r1 = np.floor(np.maximum(np.maximum(q0, q1), q2)).astype(np.int64)
    np.maximum(c0, 0, out=c0)
    np.minimum(c1, w - 1, out=c1)
    np.maximum(r0, 0, out=r0)
    np.minimum(r1, h - 1, out=r1)
    nc = c1 - c0 + 1
    nr = r1 - r0 + 1
    # Signed double area in (u, r); skip triangles seen edge-on or covering no pixel centre.
    area = (u1 - u0) * (q2 - q0) - (u2 - u0) * (q1 - q0)
    ok = (nc > 0) & (nr > 0) & (np.abs(area) > 1e-12) & np.isfinite(area)
    tris = np.flatnonzero(ok)
    counts = (nc * nr)[tris]
    tu = np.column_stack([u0[tris], u1[tris], u2[tris]])  # only the triangles that cover pixels
    tr = np.column_stack([q0[tris], q1[tris], q2[tris]])
    tz = z[f[tris]]
    c0, r0, nc, area = c0[tris], r0[tris], nc[tris], area[tris]
    tris_local = np.arange(len(tris))
    # Process triangles in chunks whose candidate-pixel total stays bounded.
    csum = np.cumsum(counts)
    start = 0
    while start < len(tris):
        base = csum[start - 1] if start else 0
        stop = int(np.searchsorted(csum, base + _CHUNK_PIXELS, side="right"))
        stop = max(stop, start + 1)
        _raster_chunk(tris_local[start:stop], counts[start:stop], c0, r0, nc, tu, tr, tz, area, w, depth, tri_id)
        start = stop
    seen = tri_id >= 0
    tri_id[seen] = tris[tri_id[seen]]  # local -> mesh triangle index
    depth[~seen] = np.nan
    return depth.reshape(h, w), tri_id.reshape(h, w)


def _raster_chunk(tris, counts, c0, r0, nc, tu, tr, tz, area, w, depth, tri_id) -> None:
    total = int(counts.sum())
    t = np.repeat(tris, counts)
    # Local index of each candidate pixel inside its triangle's bounding box.
    offs = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    ncol = nc[t]
    pc = c0[t] + offs % ncol
    pr = r0[t] + offs // ncol
    a = area[t]
    u0, u1, u2 = tu[t, 0], tu[t, 1], tu[t, 2]
    q0, q1, q2 = tr[t, 0], tr[t, 1], tr[t, 2]
    # Barycentric coordinates of the pixel centre (edge functions over the signed area).
    b0 = ((u1 - pc) * (q2 - pr) - (u2 - pc) * (q1 - pr)) / a
    b1 = ((u2 - pc) * (q0 - pr) - (u0 - pc) * (q2 - pr)) / a
    b2 = 1.0 - b0 - b1
    eps = -1e-9
    inside = (b0 >= eps) & (b1 >= eps) & (b2 >= eps)
    if not inside.any():
        return
    t = t[inside]
    zz = b0[inside] * tz[t, 0] + b1[inside] * tz[t, 1] + b2[inside] * tz[t, 2]
    pix = pr[inside] * w + pc[inside]
    # Keep the largest z per pixel (ties: the last hit, i.e. the highest triangle index, wins), and
    # only where it is in front of what earlier chunks drew. Linear time: no sort.
    zmax = np.full(len(depth), -np.inf)
    np.maximum.at(zmax, pix, zz)
    front = zz == zmax[pix]
    pix, zz, t = pix[front], zz[front], t[front]
    better = zz > depth[pix]
    depth[pix[better]] = zz[better]
    tri_id[pix[better]] = t[better]


@dataclass
class DepthImage:
    """A depth image in a known frame, and the way back from pixels to 3D points.

    Attributes
    ----------
    depth : (H, W) float64
        Front-most z per pixel, NaN on the background.
    tri_id : (H, W) int64
        Triangle seen at each pixel, -1 on the background.
    bounds : ((xmin, xmax), (ymin, ymax))
        The XY rectangle covered (in the frame the mesh was rendered in).
    """

    depth: np.ndarray
    tri_id: np.ndarray
    bounds: tuple[tuple[float, float], tuple[float, float]]

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool: pixels that see the surface."""
        return self.tri_id >= 0

    @property
    def pixel_size(self) -> float:
        (xmin, xmax), _ = self.bounds
        return (xmax - xmin) / self.depth.shape[1]

    def pixels_to_xy(self, ij: np.ndarray) -> np.ndarray:
        """(k, 2) float pixel coordinates (row i, column j; may be fractional) -> (k, 2) XY."""
        ij = np.asarray(ij, dtype=np.float64).reshape(-1, 2)
        (xmin, xmax), (ymin, ymax) = self.bounds
        h, w = self.depth.shape
        x = xmin + (ij[:, 1] + 0.5) * (xmax - xmin) / w
        y = ymax - (ij[:, 0] + 0.5) * (ymax - ymin) / h
        return np.column_stack([x, y])

    def xy_to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """(k, 2) XY -> (k, 2) fractional pixel coordinates (row, column)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        (xmin, xmax), (ymin, ymax) = self.bounds
        h, w = self.depth.shape
        j = (xy[:, 0] - xmin) * w / (xmax - xmin) - 0.5
        i = (ymax - xy[:, 1]) * h / (ymax - ymin) - 0.5
        return np.column_stack([i, j])

    def lift(self, ij: np.ndarray) -> np.ndarray:
        """(k, 2) pixel coordinates -> (k, 3) surface points (the nearest covered pixel's depth).

        The pixel's own depth where it sees the surface; the nearest covered pixel's otherwise.
        """
        ij = np.asarray(ij, dtype=np.float64).reshape(-1, 2)
        h, w = self.depth.shape
        ii = np.clip(np.rint(ij[:, 0]).astype(np.int64), 0, h - 1)
        jj = np.clip(np.rint(ij[:, 1]).astype(np.int64), 0, w - 1)
        z = self.filled_depth()[ii, jj]
        xy = self.pixels_to_xy(ij)
        return np.column_stack([xy, z])

    def filled_depth(self) -> np.ndarray:
        """(H, W) depth with every background pixel given its nearest covered pixel's depth."""
        cached = getattr(self, "_filled", None)
        if cached is None:
            from scipy import ndimage

            m = self.mask
            if m.all() or not m.any():
                cached = np.nan_to_num(self.depth)
            else:
                idx = ndimage.distance_transform_edt(~m, return_distances=False, return_indices=True)
                cached = self.depth[idx[0], idx[1]]
            self._filled = cached
        return cached


def render_depth(
    vertices: np.ndarray,
    faces: np.ndarray,
    bounds: tuple[tuple[float, float], tuple[float, float]],
    size: tuple[int, int] = (256, 256),
    *,
    depth_fn: DepthFn | None = None,
) -> DepthImage:
    """Render a :class:`DepthImage` with ``depth_fn`` (GPU, injected) or the CPU rasteriser."""
    fn = depth_fn or rasterize_depth
    depth, tri = fn(
        np.ascontiguousarray(vertices, dtype=np.float64),
        np.ascontiguousarray(faces, dtype=np.int64),
        bounds=bounds,
        size=tuple(size),
    )
    depth = np.asarray(depth, dtype=np.float64)
    tri = np.asarray(tri, dtype=np.int64)
    if depth.shape != tuple(size) or tri.shape != tuple(size):
        raise ValueError(f"depth_fn returned shapes {depth.shape} and {tri.shape}; expected {tuple(size)}")
    return DepthImage(depth=depth, tri_id=tri, bounds=tuple(map(tuple, bounds)))
