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

from rigging.errors import EasyrigError
from rigging.rig import FP_NAMES, fp_index


class MarkerError(EasyrigError):
    """Markers that cannot be found or assigned, or a bad assignment file."""


#: Weights below this share of a dot's contrast are ignored by the centroid: it keeps sensor
#: noise around the dot from pulling the centre, and still uses the dot's anti-aliased rim.
CENTROID_THRESHOLD = 0.25


#: A border pixel darker than the border's median by more than this share of the window's depth
#: is a neighbouring dot, not background, and is left out of the background plane.
BORDER_OUTLIER = 0.25

#: A detected blob fainter than this share of the median dot's contrast is not a marker.
MIN_RELATIVE_CONTRAST = 0.65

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
    min_fill: float = 0.55,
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
        Least share of its bounding box a dot covers (a disc covers pi / 4); rejects lines.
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
    level = max(min_contrast, DETECT_LEVEL * float(np.percentile(tophat, 99.7)))
    binary = (tophat >= level).astype(np.uint8)
    if mask is not None:
        binary &= np.asarray(mask, dtype=bool).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    area = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
    bw = stats[1:, cv2.CC_STAT_WIDTH].astype(np.float64)
    bh = stats[1:, cv2.CC_STAT_HEIGHT].astype(np.float64)
    radius = np.sqrt(area / np.pi)
    peak = np.zeros(n)
    np.maximum.at(peak, labels.ravel(), tophat.ravel().astype(np.float64))
    peak = peak[1:]
    keep = (
        (radius >= min_radius_px)
        & (radius <= max_radius_px)
        & (area / (bw * bh) >= min_fill)
        & (np.maximum(bw, bh) <= 2.0 * np.minimum(bw, bh) + 1)
        & (peak >= min_contrast)
    )
    if keep.any():
        # markers share one ink: a blob far fainter than the typical dot is texture or shadow
        keep &= peak >= MIN_RELATIVE_CONTRAST * np.median(peak[keep])
    ids = np.flatnonzero(keep) + 1
    if len(ids) == 0:
        return Detections(np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    # weighted centroid on the top-hat as a start, then the tracker's own estimator
    ys, xs = np.nonzero(np.isin(labels, ids))
    lab = labels[ys, xs]
    wts = tophat[ys, xs].astype(np.float64)
    order = np.searchsorted(ids, lab)
    sw = np.bincount(order, wts, len(ids))
    start = np.column_stack([np.bincount(order, wts * xs, len(ids)), np.bincount(order, wts * ys, len(ids))]) / sw[:, None]
    centers, contrast, _ = refine_markers(channel, start, radius_px=radius[ids - 1])
    ok = np.all(np.isfinite(centers), axis=1)
    return Detections(centers[ok], radius[ids - 1][ok], contrast[ok])


def _window(radius_px: float) -> int:
    """Half-size of the refinement window for dots of ``radius_px``: the dot plus a rim of background."""
    return int(np.ceil(1.5 * radius_px)) + 2


@functools.lru_cache(maxsize=16)
def _window_geometry(half: int) -> tuple[np.ndarray, np.ndarray, int, np.ndarray, np.ndarray]:
    """The refinement window of half-size ``half``.

    Returns the (k,) pixel offsets dx, dy of the disc of radius ``half - 1`` followed by the square's
    border, the number of disc pixels, the border's (nb, 3) design matrix for the background
    plane (level, x slope, y slope), and its rows' outer products (nb, 9).
    """
    offs = np.arange(-half, half + 1)
    dy, dx = (a.ravel() for a in np.meshgrid(offs, offs, indexing="ij"))
    disc = dx**2 + dy**2 <= (half - 1) ** 2
    border = (np.abs(dx) == half) | (np.abs(dy) == half)
    ox = np.concatenate([dx[disc], dx[border]]).astype(np.float32)
    oy = np.concatenate([dy[disc], dy[border]]).astype(np.float32)
    nd = int(disc.sum())
    design = np.column_stack([np.ones(border.sum()), dx[border], dy[border]]).astype(np.float32)
    return ox, oy, nd, design, (design[:, :, None] * design[:, None, :]).reshape(-1, 9)


def refine_markers(
    channel: np.ndarray,
    points: np.ndarray,
    *,
    radius_px: float | np.ndarray,
    others: np.ndarray | None = None,
    iterations: int = 3,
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
    half = _window(float(np.max(radius_px)) if np.size(radius_px) else 1.0)
    ox, oy, nd, design, outer = _window_geometry(half)
    nb = len(design)
    h, w = channel.shape
    flat_img = channel.reshape(-1)
    lin = oy.astype(np.int64) * w + ox.astype(np.int64)
    dxd, dyd = ox[:nd], oy[:nd]
    centers = np.full((n, 2), np.nan)
    contrast = np.zeros(n)
    area = np.zeros(n)
    ci = np.round(np.where(np.isfinite(pts), pts, -1e9)).astype(np.int64)
    todo = np.flatnonzero((ci[:, 0] - half >= 0) & (ci[:, 1] - half >= 0) & (ci[:, 0] + half < w) & (ci[:, 1] + half < h))
    for _ in range(iterations):
        if len(todo) == 0:
            break
        vals = flat_img[(ci[todo, 1] * w + ci[todo, 0])[:, None] + lin[None]].astype(np.float32)
        bvals = vals[:, nd:]
        med = np.partition(bvals, nb // 2, axis=1)[:, nb // 2 : nb // 2 + 1]
        bw = (bvals >= med - BORDER_OUTLIER * (med - vals.min(axis=1, keepdims=True))).astype(np.float32)
        # weighted least squares by einsum, not @: tiny products through a multi-threaded BLAS
        # cost milliseconds on a busy machine
        normal = np.einsum("mb,bk->mk", bw, outer).reshape(-1, 3, 3)
        coef = np.linalg.solve(normal, np.einsum("mb,bi->mi", bw * bvals, design)[..., None])[..., 0]
        dark = coef[:, :1] + coef[:, 1:2] * dxd + coef[:, 2:3] * dyd - vals[:, :nd]
        if others is not None:
            rel = np.asarray(others, dtype=np.float32)[todo] - ci[todo, None, :].astype(np.float32)  # (m, k, 2)
            half_sq = 0.5 * (rel**2).sum(-1)
            for j in range(rel.shape[1]):
                # pixel p is nearer to other o than to the centre when p . o > |o|^2 / 2
                theirs = dxd * rel[:, j, :1] + dyd * rel[:, j, 1:] > half_sq[:, j : j + 1]
                dark[theirs] = 0.0
        peak = dark.max(axis=1)
        wts = np.maximum(dark - CENTROID_THRESHOLD * peak[:, None], 0.0)
        sw = wts.sum(axis=1)
        good = (peak > 0) & (sw > 0)
        sw[~good] = 1.0
        cx = ci[todo, 0] + np.einsum("mp,p->m", wts, dxd).astype(np.float64) / sw
        cy = ci[todo, 1] + np.einsum("mp,p->m", wts, dyd).astype(np.float64) / sw
        centers[todo, 0] = np.where(good, cx, np.nan)
        centers[todo, 1] = np.where(good, cy, np.nan)
        contrast[todo] = np.where(good, peak, 0.0)
        area[todo] = np.where(good, np.count_nonzero(wts, axis=1), 0.0)
        new_ci = np.round(np.where(good[:, None], np.column_stack([cx, cy]), ci[todo])).astype(np.int64)
        inside = (new_ci[:, 0] - half >= 0) & (new_ci[:, 1] - half >= 0) & (new_ci[:, 0] + half < w) & (new_ci[:, 1] + half < h)
        moved = good & inside & np.any(new_ci != ci[todo], axis=1)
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
    var = (a**2).sum() / len(a)
    cov = b.T @ a / len(a)
    u, s, vt = np.linalg.svd(cov)
    d = np.diag([1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
    rot = u @ d @ vt
    scale = float(np.trace(np.diag(s) @ d) / var) if var > 0 else 1.0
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
                cost = np.linalg.norm(pts[:, None] - placed[None], axis=2)
                rows, cols = linear_sum_assignment(cost)
                d = cost[rows, cols] / (sim.scale * iod_layout)
                inl = d <= max(np.median(d) * 3.0, max_residual_iod)
                if inl.sum() < 3:
                    break
                new = fit_similarity(layout[cols[inl]], pts[rows[inl]])
                if np.allclose(new.translation, sim.translation) and np.isclose(new.scale, sim.scale):
                    sim = new
                    break
                sim = new
            placed = sim.apply(layout)
            cost = np.linalg.norm(pts[:, None] - placed[None], axis=2)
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
