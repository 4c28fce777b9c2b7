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

#: Candidate pixels handled per chunk by the CPU rasteriser: bounds its peak memory (about 15 MB).
#: A fresh process touches that memory for the first time in its first rig (each 4 kB page a
#: fault, 3-4 us here): 2M a chunk cost a 512 x 512 image of a 12k-triangle face 97-116 ms and 22k
#: faults in a fresh process (37-46 ms after), 250k 65-76 ms and 5.6k (the same image: the chunks
#: are drawn in triangle order, a later one winning ties as within one).
_CHUNK_PIXELS = 250_000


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
    tri = _Tris(u0[tris], u1[tris], u2[tris], q0[tris], q1[tris], q2[tris],
                z[f[tris, 0]], z[f[tris, 1]], z[f[tris, 2]], area[tris], c0[tris], r0[tris], nc[tris], nr[tris])
    # Process triangles in chunks whose candidate-pixel total (bounding boxes) stays bounded.
    csum = np.cumsum(counts)
    start = 0
    while start < len(tris):
        base = csum[start - 1] if start else 0
        stop = int(np.searchsorted(csum, base + _CHUNK_PIXELS, side="right"))
        stop = max(stop, start + 1)
        _raster_chunk(tri, start, stop, w, depth, tri_id)
        start = stop
    seen = tri_id >= 0
    tri_id[seen] = tris[tri_id[seen]]  # local -> mesh triangle index
    depth[~seen] = np.nan
    return depth.reshape(h, w), tri_id.reshape(h, w)


def faces_touching(mask: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The rows of ``faces`` (m, 3) with at least one corner where the vertex ``mask`` is true: the
    same as ``faces[mask[faces].any(1)]``, in 0.4 of its time at 200k triangles."""
    return faces[mask[faces[:, 0]] | mask[faces[:, 1]] | mask[faces[:, 2]]]


def depth_patch(vertices: np.ndarray, faces: np.ndarray, centre, half_width: float, half_height: float,
                pixel: float) -> np.ndarray:
    """Frontal depth image (H, W) of the box ``centre`` (x, y) +- (``half_width``, ``half_height``),
    ``pixel`` per pixel (:func:`rasterize_depth`; column 0's centre at x = cx - half_width + pixel/2,
    row 0's at y = cy + half_height - pixel/2). Only the triangles with a corner within 1.3 times the
    box's half sizes are drawn, so the cost follows the box, not the mesh (the mouth and eye
    images of :mod:`rigging.features` and :mod:`rigging.eyes`)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    cx, cy = float(centre[0]), float(centre[1])
    bounds = ((cx - half_width, cx + half_width), (cy - half_height, cy + half_height))
    w = int(round(2 * half_width / pixel))
    h = int(round(2 * half_height / pixel))
    inb = (np.abs(v[:, 0] - cx) < half_width * 1.3) & (np.abs(v[:, 1] - cy) < half_height * 1.3)
    depth, _ = rasterize_depth(v, faces_touching(inb, f), bounds, (h, w))
    return depth


#: Row spans of :func:`_raster_chunk` are widened by this many pixels on each side; a triangle uses
#: them only when its shape keeps every pixel the inside test accepts well within that margin.
_SPAN_MARGIN = 1e-2


@dataclass
class _Tris:
    """Per-triangle columns of the triangles that cover pixel centres (image coordinates u, q)."""

    u0: np.ndarray
    u1: np.ndarray
    u2: np.ndarray
    q0: np.ndarray
    q1: np.ndarray
    q2: np.ndarray
    z0: np.ndarray
    z1: np.ndarray
    z2: np.ndarray
    area: np.ndarray
    c0: np.ndarray
    r0: np.ndarray
    nc: np.ndarray
    nr: np.ndarray


def _row_spans(t: _Tris, s: int, e: int, rt: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and last candidate column of each (triangle ``rt``, row ``y``) pair.

    The triangle's bounding-box row, narrowed to the row's exact span widened by
    :data:`_SPAN_MARGIN`, where the triangle is well conditioned: longest edge at most 1e3
    pixels, every angle's sine at least 1e-2 and every edge either along the rows or at least 1e-3
    (slope) across them. The inside test of :func:`_raster_chunk` accepts pixels at most about
    1.5e-6 pixel outside the triangle (its 1e-9 tolerance times the height, and rounding) across
    an edge; along a row that is at most 1.5e-6 / 1e-3 pixel past the crossing (or, near a
    corner, 3e-4), well inside the margin. So the candidates are the pixels the test would accept
    over the whole box, in the same order; other triangles keep their whole box. The span itself
    needs no exact rounding (it only has to contain them)."""
    sl = slice(s, e)
    u = np.stack([t.u0[sl], t.u1[sl], t.u2[sl]], axis=1)
    q = np.stack([t.q0[sl], t.q1[sl], t.q2[sl]], axis=1)
    box_lo = t.c0[sl]
    box_hi = box_lo + t.nc[sl] - 1
    # Edge lengths and row extents: edge k joins corners k+1 and k+2.
    du = np.stack([u[:, 1] - u[:, 2], u[:, 2] - u[:, 0], u[:, 0] - u[:, 1]], axis=1)
    dq = np.stack([q[:, 1] - q[:, 2], q[:, 2] - q[:, 0], q[:, 0] - q[:, 1]], axis=1)
    ln = np.hypot(du, dq)
    l0, l1, l2 = ln[:, 0], ln[:, 1], ln[:, 2]
    # Per-corner columns: reductions over an axis of length 3 are slow in numpy (same values).
    lmin = np.minimum(np.minimum(l0, l1), l2)
    lmax = np.maximum(np.maximum(l0, l1), l2)
    # Sine of the smallest angle = |area| * l_min / (l0 l1 l2).
    good = (np.abs(t.area[sl]) * lmin >= 1e-2 * (l0 * l1 * l2)) & (lmax <= 1e3) & (lmin > 0)
    adq = np.abs(dq)
    ok_e = (adq == 0) | (adq >= 1e-3 * ln)
    good &= ok_e[:, 0] & ok_e[:, 1] & ok_e[:, 2]
    # Corners sorted by row: A (top), B, C (bottom); each edge as u = u_start + k (y - q_start).
    o = np.argsort(q, axis=1, kind="stable")
    qs = np.take_along_axis(q, o, axis=1)
    us = np.take_along_axis(u, o, axis=1)
    qa, qb, qc = qs[:, 0], qs[:, 1], qs[:, 2]
    ua, ub, uc = us[:, 0], us[:, 1], us[:, 2]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        kl = (uc - ua) / (qc - qa)
        flat_top = ~(qb > qa)  # then the rows above B are the row of A and B: span A..B
        k1 = np.where(flat_top, 0.0, (ub - ua) / (qb - qa))
        s1 = np.where(flat_top, ub, ua)
        k2 = (uc - ub) / (qc - qb)  # only used below B, where qc > qb
        good &= np.isfinite(kl) & np.isfinite(k1)
        yf = y.astype(np.float64)
        qa_r = qa[rt]
        ul = ua[rt] + kl[rt] * (yf - qa_r)
        upper = yf <= qb[rt]
        us_ = np.where(upper, s1[rt] + k1[rt] * (yf - qa_r), ub[rt] + k2[rt] * (yf - qb[rt]))
        cl = np.ceil(np.minimum(ul, us_) - _SPAN_MARGIN)
        ch = np.floor(np.maximum(ul, us_) + _SPAN_MARGIN)
    lo_b = box_lo[rt]
    hi_b = box_hi[rt]
    g = good[rt] & np.isfinite(cl) & np.isfinite(ch)
    cl = np.where(g, np.maximum(np.where(g, cl, 0.0), lo_b), lo_b).astype(np.int64)
    ch = np.where(g, np.minimum(np.where(g, ch, 0.0), hi_b), hi_b).astype(np.int64)
    return cl, ch


def _segment_ids(cnt: np.ndarray) -> np.ndarray:
    """``np.repeat(np.arange(len(cnt)), cnt)`` by a cumulative sum (np.repeat with counts is slow)."""
    total = int(cnt.sum())
    out = np.zeros(total, dtype=np.int64)
    if total == 0:
        return out
    nz = np.flatnonzero(cnt)
    starts = np.cumsum(cnt) - cnt
    out[0] = nz[0]
    out[starts[nz[1:]]] = np.diff(nz)
    return np.cumsum(out, out=out)


def _raster_chunk(t: _Tris, s: int, e: int, w: int, depth: np.ndarray, tri_id: np.ndarray) -> None:
    """Draw triangles ``s:e`` (local indices) into ``depth``/``tri_id`` (flat): every candidate pixel
    centre of each triangle (those of :func:`_row_spans`) through the inside test, then a Z-buffer."""
    nr = t.nr[s:e]
    # (triangle, row) pairs, triangle by triangle, rows top to bottom.
    rt = _segment_ids(nr)  # chunk-local triangle of each row
    n_rows = len(rt)
    y = t.r0[s:e][rt] + (np.arange(n_rows) - (np.cumsum(nr) - nr)[rt])
    cl, ch = _row_spans(t, s, e, rt, y)
    cnt = np.maximum(ch - cl + 1, 0)
    rid = _segment_ids(cnt)  # row of each candidate pixel
    total = len(rid)
    if total == 0:
        return
    pc = (cl - (np.cumsum(cnt) - cnt))[rid] + np.arange(total)
    pcf = pc.astype(np.float64)
    tg = rt + s  # local triangle index of each row
    # Row terms taken over the row's pixels (the same values the per-pixel expressions give).
    dq0 = (t.q0[tg] - y)[rid]
    dq1 = (t.q1[tg] - y)[rid]
    dq2 = (t.q2[tg] - y)[rid]
    tp = tg[rid]
    a = t.area[tp]
    d0 = t.u0[tp]
    d0 -= pcf
    d1 = t.u1[tp]
    d1 -= pcf
    d2 = t.u2[tp]
    d2 -= pcf
    # Barycentric coordinates of the pixel centre (edge functions over the signed area).
    b0 = d1 * dq2
    b0 -= d2 * dq1
    b0 /= a
    b1 = d2 * dq0
    b1 -= d0 * dq2
    b1 /= a
    b2 = 1.0 - b0
    b2 -= b1
    eps = -1e-9
    inside = b0 >= eps
    inside &= b1 >= eps
    inside &= b2 >= eps
    if not inside.any():
        return
    tt = tp[inside]
    zz = b0[inside] * t.z0[tt] + b1[inside] * t.z1[tt] + b2[inside] * t.z2[tt]
    pix = (y * w)[rid[inside]] + pc[inside]
    # Keep the largest z per pixel (ties: the last hit, i.e. the highest triangle index, wins), and
    # only where it is not behind what earlier chunks (of lower triangle indices) drew: the same
    # image whatever the chunks. Linear time: no sort.
    zmax = np.full(len(depth), -np.inf)
    np.maximum.at(zmax, pix, zz)
    front = zz == zmax[pix]
    pix, zz, tt = pix[front], zz[front], tt[front]
    better = zz >= depth[pix]
    depth[pix[better]] = zz[better]
    tri_id[pix[better]] = tt[better]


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
