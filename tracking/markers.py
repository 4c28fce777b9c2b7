"""Marker dots: detection with sub-pixel centres, refinement, and automatic assignment to FPs.

Markers are dots darker than the skin around them (``polarity="dark"``, the default), brighter
(``"bright"``), or of a given colour (``color=(b, g, r)``). :func:`marker_channel` turns any of
them into one grey image where markers are dark, so detection and refinement have one path.

Detection works on a black top-hat (closing minus image), which keeps dark features smaller than
the structuring element and drops slow changes of light, so uneven light does not matter.
Centres come from a background-plane-subtracted, intensity-weighted centroid (:func:`refine_markers`),
the same estimator the tracker uses every frame, so a still marker keeps exactly its position.
"""
from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from rigging.errors import EasyrigError
from rigging.rig import FP_NAMES, fp_index


class MarkerError(EasyrigError):
    """Markers that cannot be found or assigned, or a bad assignment file."""


#: Weights below this share of a dot's contrast are ignored by the centroid: it keeps sensor
#: noise around the dot from pulling the centre, and still uses the dot's anti-aliased rim.
CENTROID_THRESHOLD = 0.25


#: Dark pixels apart from the dot's blob that hold less than this share of the window's darkness
#: (above the centroid threshold) are left in the centroid: a few faint pixels of a crease's edge.
APART_MASS = 0.02

#: A border pixel darker than the border's median by more than this share of the window's depth
#: is a neighbouring dot, not background, and is left out of the background plane.
BORDER_OUTLIER = 0.25

#: A detected blob fainter than this share of the median dot's contrast is not a marker.
MIN_RELATIVE_CONTRAST = 0.65

#: Longest a dot's image may be over its width: a disc seen 75 degrees from its normal (cos 75 =
#: 1 / 3.9), as a jaw dot is at the side of a face turned from the camera; a crease, a lid line or
#: the lip slit is longer.
MAX_DOT_ELONGATION = 4.0

#: A dot longer than this over its width counts as foreshortened (seen beyond about 50 degrees).
ELONGATED = 1.5

#: A detected dot's long axis at most this share over the median dot's: dots are drawn one size,
#: and foreshortening shortens only the short axis.
MAX_LONG_AXIS_RATIO = 1.5

#: Detection binarises the top-hat at this share of its 99.7th percentile (the dots' darkness when
#: dots cover at least 0.3 % of the image, as 20 dots of radius 3 px do at 640 x 480).
DETECT_LEVEL = 0.5


def marker_channel(image: np.ndarray, *, polarity: str = "dark", color: tuple[int, int, int] | None = None) -> np.ndarray:
    """(h, w) uint8 image in which markers are dark on a brighter surround.

    Parameters
    ----------
    image : (h, w, 3) uint8 BGR or (h, w) uint8
    polarity : "dark" or "bright"
        Dots darker or brighter than the skin. Ignored when ``color`` is given.
    color : (b, g, r), optional
        Colour of coloured dots; the channel is then the distance to that colour.
    """
    if color is not None:
        if image.ndim != 3:
            raise ValueError(f"coloured markers need a BGR image (h, w, 3); got shape {image.shape}")
        diff = image.astype(np.int16) - np.asarray(color, dtype=np.int16)
        dist = np.sqrt((diff.astype(np.float32) ** 2).sum(axis=2)) / np.sqrt(3.0)
        return np.clip(dist, 0, 255).astype(np.uint8)
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if polarity == "dark":
        return gray
    if polarity == "bright":
        return 255 - gray
    raise ValueError(f"polarity must be 'dark' or 'bright'; got {polarity!r}")


@dataclass(frozen=True)
class Detections:
    """Dots found in one image.

    Attributes
    ----------
    centers : (n, 2) float64
        Sub-pixel centres (x, y) in pixels.
    radii : (n,) float64
        Equivalent radius sqrt(area / pi) of each dot, pixels.
    contrast : (n,) float64
        Peak darkness below the local background, grey levels.
    """

    centers: np.ndarray
    radii: np.ndarray
    contrast: np.ndarray

    def __len__(self) -> int:
        return len(self.centers)


def detect_markers(
    channel: np.ndarray,
    *,
    min_radius_px: float = 1.2,
    max_radius_px: float | None = None,
    min_contrast: float = 20.0,
    min_fill: float = 0.7,
    mask: np.ndarray | None = None,
) -> Detections:
    """Find round dark dots in a marker channel (see :func:`marker_channel`).

    Parameters
    ----------
    channel : (h, w) uint8
    min_radius_px, max_radius_px : float
        Accepted dot radii; ``max_radius_px`` defaults to min(h, w) / 40 (12 px at 480 lines),
        which fits dots of a few millimetres on a face that fills the frame.
    min_contrast : float
        Least darkness below the surround, grey levels; fainter blobs are texture, not markers.
    min_fill : float
        Least share a blob covers of the ellipse with its second moments (1 for an ellipse: a disc,
        or a disc foreshortened); rejects crescents, branching creases and joined dots.
    mask : (h, w) bool, optional
        Where to look.
    """
    if channel.ndim != 2 or channel.dtype != np.uint8:
        raise ValueError(f"detect_markers expects an (h, w) uint8 image; got {channel.dtype} {channel.shape}")
    h, w = channel.shape
    if max_radius_px is None:
        max_radius_px = min(h, w) / 40.0
    k = 2 * int(np.ceil(max_radius_px)) + 3
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    tophat = cv2.morphologyEx(channel, cv2.MORPH_BLACKHAT, kernel)
    # half the level of the darkest dots: cuts dots apart from fainter lines (brows, lids) they touch
    level = max(min_contrast, DETECT_LEVEL * _percentile_u8(tophat, 99.7))
    binary = (tophat >= level).astype(np.uint8)
    if mask is not None:
        binary &= np.asarray(mask, dtype=bool).astype(np.uint8)
    try:  # 16-bit labels: three times faster with the stats; a frame of that many blobs needs 32
        n, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8, ltype=cv2.CV_16U)
    except cv2.error:
        n, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    area = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
    radius = np.sqrt(area / np.pi)
    # a dot seen from the side is an ellipse: its area, not its bounding box, says how big it is
    cand = np.flatnonzero((radius >= min_radius_px) & (radius <= max_radius_px)) + 1
    shape = blob_shapes(tophat, labels, stats, cand)
    peak, a, b = shape[:, 0], shape[:, 1], shape[:, 2]
    # a foreshortened dot's narrow side blurs into the skin around it, which lowers its peak: by
    # about the square root of its aspect once it is clearly elongated (seen beyond 50 degrees)
    aspect = b / np.maximum(a, 1e-9)
    expected = np.where(aspect < 1.0 / ELONGATED, np.sqrt(aspect), 1.0)
    keep = dot_shaped(shape, min_fill=min_fill) & (peak >= min_contrast)
    # markers share one ink and one size: a blob far fainter than the typical dot (the median of
    # those seen face-on) is texture or shadow, and a foreshortened dot keeps its long axis (a
    # crease or a lip slit is longer)
    typical = keep & (expected == 1.0)
    if not typical.any():
        typical = keep
    if typical.any():
        keep &= (peak >= MIN_RELATIVE_CONTRAST * expected * np.median(peak[typical])) & (a <= MAX_LONG_AXIS_RATIO * np.median(a[typical]))
    ids = cand[keep]
    if len(ids) == 0:
        return Detections(np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    # weighted centroid on the top-hat as a start, then the tracker's own estimator
    start = shape[keep, 3:5]
    centers, contrast, _ = refine_markers(channel, start, radius_px=radius[ids - 1])
    ok = np.all(np.isfinite(centers), axis=1)
    return Detections(centers[ok], radius[ids - 1][ok], contrast[ok])


def _percentile_u8(image: np.ndarray, q: float) -> float:
    """``np.percentile(image, q)`` (linear interpolation, numpy's formula) of a uint8 image, from its
    histogram: no sort of the frame's pixels."""
    if image.size >= 1 << 24:  # beyond float32 counts' exact range
        return float(np.percentile(image, q))
    hist = cv2.calcHist([np.ascontiguousarray(image)], [0], None, [256], [0, 256]).ravel()
    cum = np.cumsum(hist.astype(np.int64))
    n = image.size
    rank = q / 100.0 * (n - 1)
    lo = int(np.floor(rank))
    a = float(np.searchsorted(cum, lo, side="right"))
    b = float(np.searchsorted(cum, min(lo + 1, n - 1), side="right"))
    t = rank - lo
    return b - (b - a) * (1.0 - t) if t >= 0.5 else a + (b - a) * t


def blob_shapes(tophat: np.ndarray, labels: np.ndarray, stats: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """(k, 6) per connected component ``ids`` (of ``cv2.connectedComponentsWithStats``): peak of
    ``tophat``, semi-axes a >= b of its moment ellipse (each pixel a unit square, so a one-pixel
    blob has a = b = 0.58), ``tophat``-weighted centre x, y (pixels of ``labels``), and ellipse
    fill (area over pi a b: 1 for a disc, foreshortened or not). All components at once, by
    per-label sums over the labelled pixels."""
    ids = np.asarray(ids, dtype=np.int64)
    if len(ids) == 0:
        return np.zeros((0, 6))
    # the pixels of the blobs asked for only (a frame's labels hold many more), within the box
    # that bounds them
    wanted = np.zeros(int(stats.shape[0]), bool)
    wanted[ids] = True
    bx0, by0 = int(stats[ids, 0].min()), int(stats[ids, 1].min())
    bx1, by1 = int((stats[ids, 0] + stats[ids, 2]).max()), int((stats[ids, 1] + stats[ids, 3]).max())
    ys, xs = np.nonzero(wanted[labels[by0:by1, bx0:bx1]])
    ys, xs = ys + by0, xs + bx0
    lab = labels[ys, xs]
    n = int(stats.shape[0])
    vals = tophat[ys, xs].astype(np.float64)
    # moments about each blob's bounding-box corner, for precision
    ox = (xs - stats[lab, 0]).astype(np.float64)
    oy = (ys - stats[lab, 1]).astype(np.float64)
    cnt = np.bincount(lab, minlength=n)[ids].astype(np.float64)
    sx, sy = np.bincount(lab, ox, n)[ids], np.bincount(lab, oy, n)[ids]
    sxx, syy, sxy = np.bincount(lab, ox * ox, n)[ids], np.bincount(lab, oy * oy, n)[ids], np.bincount(lab, ox * oy, n)[ids]
    mx, my = sx / cnt, sy / cnt
    cxx = sxx / cnt - mx * mx + 1.0 / 12.0
    cyy = syy / cnt - my * my + 1.0 / 12.0
    cxy = sxy / cnt - mx * my
    mid, dev = 0.5 * (cxx + cyy), np.sqrt(0.25 * (cxx - cyy) ** 2 + cxy**2)
    a, b = 2.0 * np.sqrt(mid + dev), 2.0 * np.sqrt(np.maximum(mid - dev, 1e-12))
    peak = np.zeros(n)
    np.maximum.at(peak, lab, vals)
    sw = np.maximum(np.bincount(lab, vals, n)[ids], 1e-12)
    wx, wy = np.bincount(lab, vals * ox, n)[ids] / sw, np.bincount(lab, vals * oy, n)[ids] / sw
    return np.column_stack([peak[ids], a, b, stats[ids, 0] + wx, stats[ids, 1] + wy, cnt / (np.pi * a * b)])


def dot_shaped(shape: np.ndarray, *, min_fill: float = 0.7) -> np.ndarray:
    """(k,) bool: rows of :func:`blob_shapes` that look like a marker dot, seen face-on or foreshortened."""
    return (shape[:, 5] >= min_fill) & (shape[:, 1] <= MAX_DOT_ELONGATION * shape[:, 2])


def _window(radius_px: float) -> int:
    """Half-size of the refinement window for dots of ``radius_px``: the dot plus a rim of background."""
    return int(np.ceil(1.5 * radius_px)) + 2


@functools.lru_cache(maxsize=16)
def _window_geometry(half: int) -> tuple[np.ndarray, np.ndarray, int, np.ndarray, np.ndarray]:
    """The refinement window of half-size ``half``.

    Returns the (k,) pixel offsets dx, dy of the disc of radius ``half - 1`` (in order of distance
    from the centre) followed by the square's border, the number of disc pixels, the border's
    (nb, 3) design matrix for the background plane (level, x slope, y slope), and its rows' outer
    products (nb, 9).
    """
    offs = np.arange(-half, half + 1)
    dy, dx = (a.ravel() for a in np.meshgrid(offs, offs, indexing="ij"))
    disc = np.flatnonzero(dx**2 + dy**2 <= (half - 1) ** 2)
    disc = disc[np.argsort(dx[disc] ** 2 + dy[disc] ** 2, kind="stable")]
    border = (np.abs(dx) == half) | (np.abs(dy) == half)
    ox = np.concatenate([dx[disc], dx[border]]).astype(np.float32)
    oy = np.concatenate([dy[disc], dy[border]]).astype(np.float32)
    nd = len(disc)
    design = np.column_stack([np.ones(border.sum()), dx[border], dy[border]]).astype(np.float32)
    return ox, oy, nd, design, (design[:, :, None] * design[:, None, :]).reshape(-1, 9)


@functools.lru_cache(maxsize=16)
def _window_offsets(half: int, width: int) -> np.ndarray:
    """Flat-index offsets of the refinement window's pixels (disc, then border) in an image ``width`` wide."""
    ox, oy = _window_geometry(half)[:2]
    return oy.astype(np.int64) * width + ox.astype(np.int64)


@functools.lru_cache(maxsize=16)
def _disc_basis(half: int) -> tuple[np.ndarray, np.ndarray]:
    """(nd, 2) offsets of the window's disc pixels and the (3, nd) plane basis (1, dx, dy) over them."""
    ox, oy, nd = _window_geometry(half)[:3]
    offs = np.column_stack([ox[:nd], oy[:nd]]).astype(np.float32)
    return offs, np.vstack([np.ones(nd, np.float32), offs.T])


@functools.lru_cache(maxsize=16)
def _blob_geometry(half: int) -> tuple[np.ndarray, np.ndarray, int]:
    """For the refinement window of half-size ``half``: each disc pixel's flat index in a tile of
    ``(2 half + 2) x (2 half + 1)`` pixels (the window plus one empty row, so tiles stacked in one
    image do not touch), the disc pixels in order of distance from the centre (None: they are),
    and the tile size."""
    ox, oy, nd = _window_geometry(half)[:3]
    side = 2 * half + 1
    flat = ((oy[:nd] + half) * side + ox[:nd] + half).astype(np.int64)
    d2 = ox[:nd] ** 2 + oy[:nd] ** 2
    order = None if np.all(np.diff(d2) >= 0) else np.argsort(d2, kind="stable")  # None: in order already
    return flat, order, (side + 1) * side


def _centre_blobs(mask: np.ndarray, half: int, forbid: np.ndarray | None = None) -> np.ndarray:
    """(m, nd) bool: of each window's disc pixels ``mask`` (m, nd), the 8-connected blob that holds
    the masked pixel nearest the window's centre, leaving out the pixels of ``forbid`` (m, nd) and
    their neighbours (every window's at once: the windows are tiled into one image for one
    ``cv2.connectedComponents``)."""
    m = len(mask)
    if m == 0:
        return mask
    flat, order, tile = _blob_geometry(half)
    side = 2 * half + 1
    image = np.zeros((m, tile), np.uint8)
    image[:, flat] = mask
    if forbid is not None:
        banned = np.zeros((m, tile), np.uint8)
        banned[:, flat] = forbid
        banned = cv2.dilate(banned.reshape(-1, side), np.ones((3, 3), np.uint8)).reshape(m, tile)
        image &= 1 - banned
        mask = mask & (image[:, flat] > 0)
    _, labels = cv2.connectedComponents(image.reshape(-1, side), connectivity=8, ltype=cv2.CV_32S)
    labels = labels.reshape(m, tile)[:, flat]
    seed = order[np.argmax(mask[:, order], axis=1)] if order is not None else np.argmax(mask, axis=1)
    return (labels == labels[np.arange(m), seed][:, None]) & mask


def _near_core(wts: np.ndarray, level: np.ndarray, half: int) -> np.ndarray:
    """``wts`` (m, nd) of each window's disc pixels, kept only within one pixel (8-neighbours) of
    a pixel whose weight is above ``level`` (m,): the dot's core and its rim."""
    flat, side = _padded_disc(half)
    core = np.zeros((len(wts), side * side), bool)
    core[:, flat] = wts > level[:, None]
    core = core.reshape(-1, side, side)
    rows = core[:, :, :-2] | core[:, :, 1:-1] | core[:, :, 2:]  # a 3 x 3 dilation, separably
    grown = (rows[:, :-2] | rows[:, 1:-1] | rows[:, 2:]).reshape(len(wts), -1)
    return wts * grown[:, _padded_disc(half, inner=True)[0]]


@functools.lru_cache(maxsize=32)
def _padded_disc(half: int, inner: bool = False) -> tuple[np.ndarray, int]:
    """Flat indices of the refinement window's disc pixels in its square with a one-pixel margin
    (side ``2 half + 3``), or with ``inner`` in the square without it (side ``2 half + 1``), and that side."""
    ox, oy, nd = _window_geometry(half)[:3]
    side = 2 * half + (1 if inner else 3)
    shift = half if inner else half + 1
    return ((oy[:nd] + shift) * side + ox[:nd] + shift).astype(np.int64), side


@functools.lru_cache(maxsize=16)
def _border_pinv(half: int) -> np.ndarray:
    """(3, nb) float32 pseudo-inverse of the refinement window's border design matrix: the
    background plane (level, x slope, y slope) of a window from all its border pixels."""
    design = _window_geometry(half)[3].astype(np.float64)
    return np.linalg.solve(design.T @ design, design.T).astype(np.float32)


def _solve_sym3(normal: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """(m, 3) solutions of m symmetric 3 x 3 systems (normal (m, 9) row-major, rhs (m, 3)) by cofactors."""
    a, b, c, d, e, f = (normal[:, i].astype(np.float64) for i in (0, 1, 2, 4, 5, 8))
    A, B, C = d * f - e * e, c * e - b * f, b * e - c * d
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * A + b * B + c * C
    r = rhs.astype(np.float64)
    inv = 1.0 / np.where(det != 0, det, np.inf)
    return np.column_stack([
        (A * r[:, 0] + B * r[:, 1] + C * r[:, 2]) * inv,
        (B * r[:, 0] + D * r[:, 1] + E * r[:, 2]) * inv,
        (C * r[:, 0] + E * r[:, 1] + F * r[:, 2]) * inv,
    ]).astype(np.float32)


def refine_markers(
    channel: np.ndarray,
    points: np.ndarray,
    *,
    radius_px: float | np.ndarray,
    others: np.ndarray | None = None,
    iterations: int = 3,
    core: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sub-pixel dot centres near ``points``, for all points at once.

    In a square window centred on the pixel nearest each point, the background is the plane fitted
    to the window's border pixels (leaving out border pixels much darker than the border's median:
    a neighbouring dot); darkness below it, less :data:`CENTROID_THRESHOLD` of the peak, weights a
    centroid over the disc inside the border, without the pixels nearer to another marker than to
    this one. The window moves to the new centre's pixel and the centroid is taken again, up to
    ``iterations`` times, until the pixel stays (a mean shift): the result depends only on that
    pixel (and ``others``), so a still dot gives exactly the same centre.

    Parameters
    ----------
    channel : (h, w) uint8
        Marker channel (markers dark).
    points : (n, 2) float64
        Start positions (x, y), pixels, within about one dot radius of the dot.
    radius_px : float or (n,) float64
        Expected dot radius; sets the window (one size for all: the largest).
    others : (n, k, 2) float64, optional
        Positions of each point's k nearest other markers, whose half of the window is ignored.
    iterations : int
        Most centroid passes (the window moving to each new centre's pixel).
    core : float, optional
        Weigh only the pixels within one pixel (8-neighbours) of the dot's core, those darker than
        this share of the peak: the dot and its blurred rim, without the fainter crease or shading
        it touches beyond that (its pixels above :data:`CENTROID_THRESHOLD` would pull the centre
        toward it). None: all of the dot's blob.

    Returns
    -------
    centers : (n, 2) float64
        Refined centres; NaN where the window left the image or held no dark dot.
    contrast : (n,) float64
        Peak darkness below the background plane, grey levels.
    area : (n,) float64
        Pixels above the centroid threshold (a dot's size, to tell it from an edge or a shadow).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    n = len(pts)
    half_r = float(np.max(radius_px)) if np.size(radius_px) else 1.0
    half = _window(half_r)
    ox, oy, nd, design, outer = _window_geometry(half)
    nb = len(design)
    h, w = channel.shape
    flat_img = channel.reshape(-1)
    lin = _window_offsets(half, w)
    offs, basis = _disc_basis(half)
    pinv = _border_pinv(half)
    dxd, dyd = basis[1], basis[2]
    # the disc's pixels within the dot's radius and 2 px of the centre (they come first)
    inner = int(np.searchsorted((offs**2).sum(axis=1), (half_r + 2.0) ** 2, side="right"))
    centers = np.full((n, 2), np.nan)
    contrast = np.zeros(n)
    area = np.zeros(n)
    ci = np.round(np.where(np.isfinite(pts), pts, -1e9)).astype(np.int64)
    todo = np.flatnonzero((ci[:, 0] - half >= 0) & (ci[:, 1] - half >= 0) & (ci[:, 0] + half < w) & (ci[:, 1] + half < h))
    near = None if others is None else np.asarray(others, dtype=np.float64)
    for it in range(iterations):
        if len(todo) == 0:
            break
        c = ci[todo]
        vals = np.take(flat_img, (c[:, 1] * w + c[:, 0])[:, None] + lin).astype(np.float32)
        bvals = vals[:, nd:]
        med = np.partition(bvals, nb // 2, axis=1)[:, nb // 2 : nb // 2 + 1]
        inlier = bvals >= med - BORDER_OUTLIER * (med - vals.min(axis=1, keepdims=True))
        # weighted least squares by einsum, not @: tiny products through a multi-threaded BLAS
        # cost milliseconds on a busy machine. A window whose whole border is background (most)
        # takes the plane from the border's fixed pseudo-inverse; the others solve their 3 x 3
        # normal equations in closed form
        whole = inlier.all(axis=1)
        coef = np.einsum("mb,kb->mk", bvals, pinv)
        if not whole.all():
            part = np.flatnonzero(~whole)
            bw = inlier[part].astype(np.float32)
            normal = np.einsum("mb,bk->mk", bw, outer).reshape(-1, 3, 3).astype(np.float64)
            rhs = np.einsum("mb,bi->mi", bw * bvals[part], design).astype(np.float64)
            coef[part] = np.linalg.solve(normal, rhs[:, :, None])[:, :, 0]
        dark = coef[:, :1] + coef[:, 1:2] * dxd + coef[:, 2:3] * dyd - vals[:, :nd]
        if near is not None:
            rel = (near[todo] - c[:, None, :]).astype(np.float32)  # (m, k, 2)
            half_sq = 0.5 * (rel**2).sum(-1)
            # pixel p is nearer to other o than to the centre when p . o > |o|^2 / 2
            nearer = rel[:, 0, :1] * dxd + rel[:, 0, 1:] * dyd > half_sq[:, :1]
            for j in range(1, rel.shape[1]):
                nearer |= rel[:, j, :1] * dxd + rel[:, j, 1:] * dyd > half_sq[:, j : j + 1]
            dark = np.where(nearer, np.float32(0.0), dark)
        peak = dark.max(axis=1)
        wts = np.maximum(dark - CENTROID_THRESHOLD * peak[:, None], 0.0)
        # only the dark blob under the window's centre: a crease, a shadow or the face's silhouette
        # beside the dot, apart from it, would pull the centroid toward itself
        above = wts > 0
        # (dark pixels within the (largest) dot radius and 2 px of the centre are the dot's, or
        # touch it: only windows dark farther out need the blob test)
        far = np.flatnonzero(above[:, inner:].any(axis=1))
        blob = above.copy()
        if len(far):
            blob[far] = _centre_blobs(above[far], half)
            # a few faint pixels apart (the edge of a faint crease line) barely move the centroid:
            # they count, as they always did
            mass = np.where(above[far], wts[far], 0.0)
            apart_mass = np.where(blob[far], 0.0, mass).sum(axis=1)
            slight = apart_mass < APART_MASS * mass.sum(axis=1)
            blob[far[slight]] = above[far[slight]]
        apart = above & ~blob
        if len(far) and apart.any():
            own = np.where(blob, dark, 0.0).max(axis=1)
            # the blob apart from the dot was darker: the dot's rim lies below that level, and the
            # dot is the blob at the centre at its own level, kept a pixel away from the other
            fainter = np.flatnonzero(own < peak)
            if len(fainter):
                d = dark[fainter]
                mask = d > CENTROID_THRESHOLD * own[fainter, None]
                blob[fainter] = _centre_blobs(mask, half, forbid=apart[fainter])
                peak[fainter] = own[fainter]
            wts = np.maximum(np.where(blob, dark, 0.0) - CENTROID_THRESHOLD * peak[:, None], 0.0)
        if core is not None:
            wts = _near_core(wts, (core - CENTROID_THRESHOLD) * peak, half)
        sw = wts.sum(axis=1)
        good = (peak > 0) & (sw > 0)
        # row by row (einsum), not a matrix product, whose sums depend on the batch: a dot's
        # centre must depend on its window alone
        sw = np.where(good, sw, 1.0)
        cxy = c + np.einsum("mp,cp->mc", wts, basis[1:]).astype(np.float64) / sw[:, None]
        centers[todo] = np.where(good[:, None], cxy, np.nan)
        contrast[todo] = np.where(good, peak, 0.0)
        area[todo] = np.where(good, (wts > 0).sum(axis=1), 0.0)
        if it == iterations - 1:
            break
        new_ci = np.round(np.where(good[:, None], cxy, c)).astype(np.int64)
        inside = (new_ci[:, 0] - half >= 0) & (new_ci[:, 1] - half >= 0) & (new_ci[:, 0] + half < w) & (new_ci[:, 1] + half < h)
        moved = good & inside & np.any(new_ci != c, axis=1)
        ci[todo] = new_ci
        todo = todo[moved]
    return centers, contrast, area


@dataclass(frozen=True)
class Similarity2D:
    """x' = scale * R x + t in 2D; R a rotation."""

    scale: float
    rotation: np.ndarray  # (2, 2)
    translation: np.ndarray  # (2,)

    def apply(self, points: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation


def fit_similarity(src: np.ndarray, dst: np.ndarray) -> Similarity2D:
    """Least-squares similarity mapping ``src`` (n, 2) onto ``dst`` (n, 2), n >= 2 (Umeyama 1991)."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 2 or len(src) < 2:
        raise ValueError(f"fit_similarity expects two (n, 2) arrays with n >= 2; got {src.shape} and {dst.shape}")
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    # in 2D Umeyama's rotation is the angle of sum(conj(a) b) in complex numbers, its scale the
    # modulus over sum |a|^2 (closed form: no SVD)
    dot = float((a * b).sum())
    cross = float((a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum())
    var = float((a**2).sum())
    theta = np.arctan2(cross, dot)
    c, s_ = np.cos(theta), np.sin(theta)
    rot = np.array([[c, -s_], [s_, c]])
    scale = float(np.hypot(dot, cross) / var) if var > 0 else 1.0
    return Similarity2D(scale, rot, md - scale * rot @ ms)


def frontal_layout(fp_positions: np.ndarray) -> np.ndarray:
    """(30, 2) float64: the FPs seen from the front in image orientation (x right, y down)."""
    fps = np.asarray(fp_positions, dtype=np.float64)
    return np.column_stack([fps[:, 0], -fps[:, 1]])


@dataclass(frozen=True)
class Assignment:
    """Which detected marker is which FP.

    Attributes
    ----------
    marker_fp : (n,) int64
        FP index of each marker, or -1 for a marker assigned to no FP (kept as an RBF control point).
    layout_to_image : Similarity2D
        Fit of the target's frontal layout onto the markers (pixels); places the unmarked FPs.
    residual_iod : (n,) float64
        Distance of each marker from its FP's fitted position, in IODs (NaN when unassigned).
    """

    marker_fp: np.ndarray
    layout_to_image: Similarity2D
    residual_iod: np.ndarray

    def fp_to_marker(self) -> dict[int, int]:
        return {int(f): i for i, f in enumerate(self.marker_fp) if f >= 0}


#: A marker farther than this from its FP's fitted position (in IODs) is not that FP: half the
#: smallest gap between neighbouring FPs on the generic face is about 0.06 IOD; 0.15 leaves room
#: for a performer's face differing from the target's, and catches stray blobs.
MAX_ASSIGN_RESIDUAL_IOD = 0.15


def _layout_iod(layout2d: np.ndarray) -> float:
    return float(np.linalg.norm(layout2d[fp_index("eye_outer_l")] - layout2d[fp_index("eye_outer_r")]))


def _sorted_median(a: np.ndarray) -> float:
    """``np.median`` of a small 1-D array, without its overhead."""
    s = np.sort(a)
    k = len(s) // 2
    return float(s[k] if len(s) % 2 else 0.5 * (s[k - 1] + s[k]))


def assign_markers(
    points: np.ndarray,
    fp_positions: np.ndarray,
    *,
    max_residual_iod: float = MAX_ASSIGN_RESIDUAL_IOD,
    iterations: int = 10,
) -> Assignment:
    """Assign markers to FPs with no clicks: similarity fit of the layout, then optimal assignment.

    The target's frontal FP layout is placed on the markers by moments (centre and spread), at
    several rotations and scales; each start alternates an optimal one-to-one assignment
    (``scipy.optimize.linear_sum_assignment``) with a similarity refit on the assigned pairs,
    and the start with the lowest robust cost wins. Fewer markers than FPs is normal.

    Parameters
    ----------
    points : (n, 2) float64
        Marker centres in pixels on a neutral, roughly upright face; 4 <= n.
    fp_positions : (30, 3) float64
        The target's FPs (only x and y are used).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"assign_markers expects marker points (n, 2); got {pts.shape}")
    if len(pts) < 4:
        raise MarkerError(f"found {len(pts)} marker(s); at least 4 (eye corners and nose tip best) are needed")
    layout = frontal_layout(fp_positions)
    iod_layout = _layout_iod(layout)
    lc = layout - layout.mean(0)
    pc = pts - pts.mean(0)
    spread_ratio = np.sqrt((pc**2).sum(1).mean() / (lc**2).sum(1).mean())
    best: tuple[float, np.ndarray, Similarity2D] | None = None
    for angle in np.deg2rad([-20.0, -10.0, 0.0, 10.0, 20.0]):
        for scale_factor in (0.8, 1.0, 1.25):
            c, s = np.cos(angle), np.sin(angle)
            sim = Similarity2D(spread_ratio * scale_factor, np.array([[c, -s], [s, c]]), np.zeros(2))
            sim = Similarity2D(sim.scale, sim.rotation, pts.mean(0) - sim.apply(layout.mean(0)[None])[0])
            for _ in range(iterations):
                placed = sim.apply(layout)
                cost = cdist(pts, placed)
                rows, cols = linear_sum_assignment(cost)
                d = cost[rows, cols] / (sim.scale * iod_layout)
                inl = d <= max(_sorted_median(d) * 3.0, max_residual_iod)
                if inl.sum() < 3:
                    break
                new = fit_similarity(layout[cols[inl]], pts[rows[inl]])
                if np.all(np.abs(new.translation - sim.translation) <= 1e-8 + 1e-5 * np.abs(sim.translation)) and abs(new.scale - sim.scale) <= 1e-8 + 1e-5 * abs(sim.scale):
                    sim = new
                    break
                sim = new
            placed = sim.apply(layout)
            cost = cdist(pts, placed)
            rows, cols = linear_sum_assignment(cost)
            d = cost[rows, cols] / (sim.scale * iod_layout)
            score = float(np.minimum(d, max_residual_iod).sum())
            if best is None or score < best[0]:
                marker_fp = np.full(len(pts), -1, dtype=np.int64)
                marker_fp[rows] = np.where(d <= max_residual_iod, cols, -1)
                best = (score, marker_fp, sim)
    assert best is not None
    _, marker_fp, sim = best
    placed = sim.apply(layout)
    residual = np.full(len(pts), np.nan)
    ok = marker_fp >= 0
    residual[ok] = np.linalg.norm(pts[ok] - placed[marker_fp[ok]], axis=1) / (sim.scale * iod_layout)
    return Assignment(marker_fp, sim, residual)


def assignment_from_positions(points: np.ndarray, named: dict[str, np.ndarray], fp_positions: np.ndarray, *, max_distance_px: float) -> Assignment:
    """An assignment from an override: each named FP takes the detected marker nearest its given position.

    Parameters
    ----------
    points : (n, 2) float64
        Detected marker centres.
    named : mapping FP name -> (2,) pixel position on the neutral frame.
    max_distance_px : float
        A named position with no marker this close raises :class:`MarkerError`.
    """
    pts = np.asarray(points, dtype=np.float64)
    marker_fp = np.full(len(pts), -1, dtype=np.int64)
    for name, pos in named.items():
        i = fp_index(name)
        if len(pts) == 0:
            raise MarkerError(f"assignment names {name!r} but no marker was detected")
        d = np.linalg.norm(pts - np.asarray(pos, dtype=np.float64), axis=1)
        j = int(np.argmin(d))
        if d[j] > max_distance_px:
            raise MarkerError(
                f"assignment puts {name!r} at {list(pos)} but the nearest marker is {d[j]:.1f} px away; "
                "fix the position in the assignment file"
            )
        if marker_fp[j] >= 0:
            raise MarkerError(f"assignment gives one marker to both {FP_NAMES[marker_fp[j]]!r} and {name!r}")
        marker_fp[j] = i
    ok = marker_fp >= 0
    if ok.sum() < 2:
        raise MarkerError("an assignment must name at least 2 markers (eye corners best)")
    layout = frontal_layout(fp_positions)
    sim = fit_similarity(layout[marker_fp[ok]], pts[ok])
    residual = np.full(len(pts), np.nan)
    residual[ok] = np.linalg.norm(pts[ok] - sim.apply(layout[marker_fp[ok]]), axis=1) / (sim.scale * _layout_iod(layout))
    return Assignment(marker_fp, sim, residual)


def load_assignment(path: str | Path) -> dict[str, np.ndarray]:
    """Read an assignment override: ``{"markers": {FP name: [x, y] on the neutral frame, ...}}``.

    FPs not named stay unmarked. Raises :class:`MarkerError` naming the file and the problem.
    """
    p = Path(path)
    if not p.is_file():
        raise MarkerError(f"{p}: assignment file not found; check the path")
    try:
        data = json.loads(p.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MarkerError(f"{p}: assignment file is not valid JSON ({exc}); fix it") from None
    markers = data.get("markers") if isinstance(data, dict) else None
    if not isinstance(markers, dict) or not markers:
        raise MarkerError(f'{p}: expected {{"markers": {{FP name: [x, y], ...}}}}; fix the file')
    out = {}
    for name, pos in markers.items():
        if name not in FP_NAMES:
            raise MarkerError(f"{p}: unknown FP {name!r}; valid names are: {', '.join(FP_NAMES)}")
        arr = np.asarray(pos, dtype=np.float64) if isinstance(pos, list) else np.array([])
        if arr.shape != (2,) or not np.all(np.isfinite(arr)):
            raise MarkerError(f"{p}: position of {name!r} must be [x, y] in pixels; got {pos!r}")
        out[name] = arr
    return out
