"""Lock feature points that sit on sharp features of the face onto those features.

After the dense warp (:mod:`rigging.refine`) every FP is where the reference's FP lands; FPs
defined by a sharp feature (the lateral ends of the lip slit, the most anterior point of each lip)
are then found again on the target itself, the way ``tools/build_reference.py`` defined them on the
reference: in a small frontal depth image of the mouth region, in the reference frame (the face
looks down +Z, +Y up). A rule only moves an FP when its feature is clearly found near the warp's
estimate; otherwise the warp's estimate stays.

All lengths are fractions of the reference IOD, since the target is in the reference frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from rigging.depth import rasterize_depth
from rigging.rig import fp_index

#: Pixel size of the mouth depth image: 0.3 mm on an adult (IOD ~ 87 mm).
PIXEL_IOD = 0.0035
#: Half width and half height of the mouth depth image around the warped mouth centre.
HALF_WIDTH_IOD = 0.3
HALF_HEIGHT_IOD = 0.2
#: The lip line is a crease: its depth lies below the mean of the surface this far above and below
#: (about 1 mm) ...
CREASE_OFFSET_IOD = 0.0105
#: ... by at least this much (about 0.9 mm); the crease's lateral end, where it fades below this, is
#: the mouth corner (measured on the dev faces: the ends agree with the true corners to ~1 mm).
CREASE_DEPTH_IOD = 0.01
#: The crease is searched this far above and below the warped lip midline midpoint ...
CREASE_BAND_IOD = 0.06
#: ... and followed sideways, column by column, moving at most this many pixels up or down per column.
CREASE_STEP_PX = 2
#: A crease end is accepted as a mouth corner only within this distance of the warp's estimate.
CORNER_MAX_MOVE_IOD = 0.08
#: The most anterior lip point is searched this far above / below the slit.
LIP_SPAN_IOD = 0.12
#: Whether the lip halfway points are moved too.
LOCK_LIPS = True
#: A lip halfway point is accepted only within this distance of the warp's estimate.
LIP_MAX_MOVE_IOD = 0.06


@dataclass
class MouthImage:
    """A frontal depth image of the mouth region (reference frame)."""

    depth: np.ndarray  # (H, W), NaN where no surface
    x0: float  # x of column 0's centre
    y0: float  # y of row 0's centre
    pixel: float

    def xy(self, i: float, j: float) -> tuple[float, float]:
        """Pixel (row, column), fractional -> (x, y)."""
        return self.x0 + j * self.pixel, self.y0 - i * self.pixel

    def col(self, x: float) -> float:
        return (x - self.x0) / self.pixel


def render_mouth(vertices: np.ndarray, faces: np.ndarray, centre: np.ndarray, iod: float) -> MouthImage:
    """Depth image of the triangles near ``centre`` (x, y), :data:`PIXEL_IOD` per pixel.

    Parameters
    ----------
    vertices : (n, 3) float64
        Target vertices in the reference frame.
    faces : (m, 3) int64
    centre : (2,) or (3,) float
        Mouth centre; only its x and y are used.
    iod : float
        Reference IOD (the frame's length unit).

    Returns
    -------
    MouthImage
    """
    pix = PIXEL_IOD * iod
    hw, hh = HALF_WIDTH_IOD * iod, HALF_HEIGHT_IOD * iod
    cx, cy = float(centre[0]), float(centre[1])
    bounds = ((cx - hw, cx + hw), (cy - hh, cy + hh))
    w = int(round(2 * hw / pix))
    h = int(round(2 * hh / pix))
    # Only the triangles with a corner in (a margin around) the box: the rasteriser's cost follows them.
    v = vertices
    inb = (np.abs(v[:, 0] - cx) < hw * 1.3) & (np.abs(v[:, 1] - cy) < hh * 1.3)
    sel = faces[inb[faces].any(1)]
    depth, _ = rasterize_depth(v, sel, bounds, (h, w))
    return MouthImage(depth, cx - hw + 0.5 * pix, cy + hh - 0.5 * pix, pix)


def crease_strength(img: MouthImage, iod: float) -> np.ndarray:
    """(H, W) how far each pixel lies below the mean of the surface :data:`CREASE_OFFSET_IOD` above
    and below it (positive in a horizontal crease; holes count as very deep)."""
    d = img.depth
    floor = np.nanmin(d) - iod if np.isfinite(d).any() else 0.0
    d = np.where(np.isfinite(d), d, floor)
    k = max(1, int(round(CREASE_OFFSET_IOD / PIXEL_IOD)))
    s = np.zeros_like(d)
    s[k:-k] = 0.5 * (d[:-2 * k] + d[2 * k:]) - d[k:-k]
    return s


def trace_lip_line(img: MouthImage, iod: float, mid_xy: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Follow the lip crease from the midline sideways.

    Returns
    -------
    (cols, rows, ends) : the columns the crease covers (contiguous), its row in each, and its two
        sub-pixel end columns (left, right: where the strength falls below :data:`CREASE_DEPTH_IOD`);
        None when there is no crease at the midline.
    """
    s = crease_strength(img, iod)
    h, w = s.shape
    thr = CREASE_DEPTH_IOD * iod
    jm = int(round(img.col(mid_xy[0])))
    im = (img.y0 - mid_xy[1]) / img.pixel
    band = int(round(CREASE_BAND_IOD / PIXEL_IOD))
    if not 0 <= jm < w:
        return None
    lo, hi = max(int(im) - band, 0), min(int(im) + band + 1, h)
    if hi <= lo:
        return None
    i0 = lo + int(np.argmax(s[lo:hi, jm]))
    if s[i0, jm] < thr:
        return None
    rows = {jm: float(i0)}
    ends = {}
    for step in (1, -1):
        i, j = i0, jm
        while True:
            jn = j + step
            if not 0 <= jn < w:
                ends[step] = float(j)
                break
            a, b = max(i - CREASE_STEP_PX, 0), min(i + CREASE_STEP_PX + 1, h)
            inext = a + int(np.argmax(s[a:b, jn]))
            if s[inext, jn] < thr:
                # Sub-pixel end: where the strength crosses the threshold between j and jn.
                s0, s1 = s[i, j], s[inext, jn]
                ends[step] = j + step * float(np.clip((s0 - thr) / max(s0 - s1, 1e-30), 0.0, 1.0))
                break
            i, j = inext, jn
            rows[j] = float(i)
    cols = np.array(sorted(rows))
    return cols, np.array([rows[c] for c in cols]), np.array([ends[-1], ends[1]])


def corner_from_line(img: MouthImage, rows: np.ndarray, cols_end: float, side: float, n_last: int = 3
                     ) -> np.ndarray:
    """(x, y, z) of the crease's end on ``side``: its sub-pixel end column, the mean row of its last
    ``n_last`` columns, z from the depth image there."""
    r = float(np.mean(rows[-n_last:] if side > 0 else rows[:n_last]))
    x, y = img.xy(r, cols_end)
    h, w = img.depth.shape
    z = img.depth[int(np.clip(round(r), 0, h - 1)), int(np.clip(round(cols_end), 0, w - 1))]
    return np.array([x, y, z])


def lip_points(img: MouthImage, row: float, x: float) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Most anterior point of the upper and the lower lip in the column at ``x``, above and below the
    lip line's ``row`` (each (3,), or None)."""
    j = int(round(img.col(x)))
    h, w = img.depth.shape
    if not 0 <= j < w:
        return None, None
    r = int(round(row))
    span = int(round(LIP_SPAN_IOD / PIXEL_IOD))
    d = img.depth[:, j]
    out = []
    for lo, hi in ((max(r - span, 0), r), (r + 1, min(r + 1 + span, h))):
        seg = d[lo:hi]
        if len(seg) < 3 or not np.isfinite(seg).any():
            out.append(None)
            continue
        k = int(np.nanargmax(seg))
        if k == 0 or k == len(seg) - 1:  # no maximum inside the span: not a lip
            out.append(None)
            continue
        i = lo + k
        # Sub-pixel: vertex of the parabola through the peak and its neighbours.
        if np.isfinite(seg[k - 1]) and np.isfinite(seg[k + 1]):
            den = seg[k - 1] - 2 * seg[k] + seg[k + 1]
            if den < 0:
                i = i + 0.5 * (seg[k - 1] - seg[k + 1]) / den
        xx, yy = img.xy(i, j)
        out.append(np.array([xx, yy, seg[k]]))
    return out[0], out[1]


def lock_mouth_features(vertices: np.ndarray, faces: np.ndarray, fp: np.ndarray, iod: float
                        ) -> tuple[np.ndarray, dict[str, bool]]:
    """Move the mouth corners and the lip halfway points onto the target's lip slit and lips.

    Parameters
    ----------
    vertices, faces : target skin in the reference frame
    fp : (30, 3) FPs after the warp (reference frame)
    iod : float
        Reference IOD.

    Returns
    -------
    fp : (30, 3) a copy, the found FPs moved (their z from the depth image; snap them to the surface)
    found : dict FP name -> bool, whether the rule moved it
    """
    fp = np.array(fp, dtype=np.float64)
    names = ["mouth_corner_l", "mouth_corner_r", "lip_upper_l", "lip_upper_r", "lip_lower_l", "lip_lower_r"]
    found = {n: False for n in names}
    cl, cr = fp[fp_index("mouth_corner_l")], fp[fp_index("mouth_corner_r")]
    um, lm = fp[fp_index("lip_upper_mid")], fp[fp_index("lip_lower_mid")]
    mid = 0.5 * (um + lm)
    centre = 0.5 * (0.5 * (cl + cr) + mid)
    img = render_mouth(vertices, faces, centre, iod)
    line = trace_lip_line(img, iod, mid[:2])
    if line is None:
        return fp, found
    cols, rows, ends = line
    corner = {}
    for side, sgn, end, rr in (("l", 1.0, ends[1], rows), ("r", -1.0, ends[0], rows)):
        k = fp_index(f"mouth_corner_{side}")
        p = corner_from_line(img, rows, end, sgn)
        if np.isfinite(p).all() and np.linalg.norm(p - fp[k]) < CORNER_MAX_MOVE_IOD * iod:
            fp[k] = p
            found[f"mouth_corner_{side}"] = True
        corner[side] = fp[k]
    if not LOCK_LIPS:
        return fp, found
    x_mid = 0.5 * (corner["l"][0] + corner["r"][0])
    for side in ("l", "r"):
        xh = 0.5 * (x_mid + corner[side][0])
        jh = int(round(img.col(xh)))
        if not cols[0] <= jh <= cols[-1]:
            continue
        up, lo = lip_points(img, rows[jh - cols[0]], xh)
        for name, p in ((f"lip_upper_{side}", up), (f"lip_lower_{side}", lo)):
            k = fp_index(name)
            if p is not None and np.isfinite(p).all() and np.linalg.norm(p - fp[k]) < LIP_MAX_MOVE_IOD * iod:
                fp[k] = p
                found[name] = True
    return fp, found


__all__ = ["lock_mouth_features", "render_mouth", "crease_strength", "trace_lip_line", "corner_from_line",
           "lip_points", "MouthImage"]
