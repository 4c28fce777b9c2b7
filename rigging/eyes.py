"""The eye openings: lid margins found on the target's own surface (beyond the paper).

The lids are where the weights change fastest: on the reference, a lid-margin vertex holds about
0.7 of its eyelid FP and the vertex one edge above it 0.2. The dense refinement (non-rigid ICP)
matches surfaces, which lets the lids slide along themselves by a millimetre or two, enough to blur
those weights. But the opening between the lids is sharp: seen from the front, the lids end at a
drop into the socket (or a hole, or an eyeball that is a separate part). This module finds that
opening in a small frontal depth image of each eye, on the reference and on the target, and pairs
samples of the reference's upper and lower rims with the target's rims straight across from where
the refinement so far carried them: anchors for the refinement's last rounds, which then hold the
reference's lids onto the target's across the rim (not along it: the opening's corners, where the
rims meet, are too ill-defined to place the samples along it; pairing them by fractions of the
opening's width was 1-4 % IOD off on dev faces).

Measured with oracle anchors first (the true lid vertices, 6 dev faces): the eye-closure
deformation ratio fell from 1.42 to 1.11, so the lids' registration, not their weights, was what
limited it. With these anchors, on 120 fresh targets: 1.87 -> 1.59.

All lengths are fractions of the reference IOD, since the target is in the reference frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rigging.depth import depth_patch
from rigging.rig import fp_index

#: Pixel size of the eye depth image (0.35 mm on an adult).
EYE_PIXEL_IOD = 0.004
#: Half width and half height of the image, about the middle of the eye corners.
EYE_HALF_WIDTH_IOD = 0.32
EYE_HALF_HEIGHT_IOD = 0.22
#: A pixel that a grey closing over this size (IOD) raises by more than :data:`OPENING_DEPTH_IOD`
#: lies in a basin: the opening. The reference's socket is 0.35 IOD behind its lids and 0.1 IOD
#: high; a fused-in eyeball on a scan may be much less deep, and then no opening is found and
#: nothing changes.
CLOSING_IOD = 0.2
OPENING_DEPTH_IOD = 0.15
#: The opening must be this wide (relative to the warped corners' distance) ...
MIN_WIDTH_SHARE, MAX_WIDTH_SHARE = 0.6, 1.5
#: ... and its middle within this distance of the warped eye centre.
MAX_CENTRE_MOVE_IOD = 0.08
#: Rim samples per lid, at these fractions of the opening's width (the corners themselves are
#: left out: there the two rims meet and a pixel decides which is which).
RIM_FRACTIONS = np.linspace(0.15, 0.85, 9)
#: The anchors lie on the lids this many pixels outside the opening: at the rim itself the lid
#: turns away from the view and its depth is ill-conditioned (with true correspondences on 8 dev
#: faces, anchors 1 pixel out were up to 4-6 % IOD off, 3-5 pixels out mostly within 1 %).
RIM_OFFSET_PX = 4


@dataclass
class EyeRim:
    """The rims of one eye opening, column by column from left to right: ``x`` (k,), and the
    upper and lower rims' heights ``y_up``, ``y_lo`` (k,) and depths ``z_up``, ``z_lo`` (k,)."""

    x: np.ndarray
    y_up: np.ndarray
    z_up: np.ndarray
    y_lo: np.ndarray
    z_lo: np.ndarray

    def samples(self, fractions: np.ndarray | None = None) -> np.ndarray:
        """(2k, 3): the upper rim at ``fractions`` (default :data:`RIM_FRACTIONS`) of the
        opening's width, then the lower rim."""
        fractions = RIM_FRACTIONS if fractions is None else fractions
        x = self.x[0] + np.asarray(fractions) * (self.x[-1] - self.x[0])
        up = np.stack([x, np.interp(x, self.x, self.y_up), np.interp(x, self.x, self.z_up)], axis=1)
        lo = np.stack([x, np.interp(x, self.x, self.y_lo), np.interp(x, self.x, self.z_lo)], axis=1)
        return np.vstack([up, lo])

    def at(self, x: np.ndarray, upper: np.ndarray, margin: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The rim points straight above or below ``x`` (k,): of the upper rim where ``upper`` (k,)
        is True, else of the lower one. Returns ((k, 3) points, (k,) bool: inside the opening's
        width less ``margin`` of it at each end, default the first of :data:`RIM_FRACTIONS`)."""
        margin = RIM_FRACTIONS[0] if margin is None else margin
        x = np.asarray(x, dtype=np.float64)
        y = np.where(upper, np.interp(x, self.x, self.y_up), np.interp(x, self.x, self.y_lo))
        z = np.where(upper, np.interp(x, self.x, self.z_up), np.interp(x, self.x, self.z_lo))
        w = self.x[-1] - self.x[0]
        ok = (x >= self.x[0] + margin * w) & (x <= self.x[-1] - margin * w)
        return np.stack([x, y, z], axis=1), ok


def find_eye_rim(vertices: np.ndarray, faces: np.ndarray, inner: np.ndarray, outer: np.ndarray, iod: float
                 ) -> EyeRim | None:
    """The opening of the eye whose corners are about ``inner`` and ``outer`` (3,), or None.

    The opening is a basin: pixels that a grey closing (:data:`CLOSING_IOD`) raises by more than
    :data:`OPENING_DEPTH_IOD` (and holes), the region nearest the image's middle. None when no
    opening is clearly there: nothing deep enough, an opening that reaches the image's edge (not an
    eye), one too narrow or too wide for the corners, or off their middle.
    """
    from scipy import ndimage

    pix = EYE_PIXEL_IOD * iod
    hw, hh = EYE_HALF_WIDTH_IOD * iod, EYE_HALF_HEIGHT_IOD * iod
    c = 0.5 * (np.asarray(inner, dtype=np.float64) + np.asarray(outer, dtype=np.float64))
    bounds = ((c[0] - hw, c[0] + hw), (c[1] - hh, c[1] + hh))
    depth = depth_patch(vertices, faces, c, hw, hh, pix)
    h, w = depth.shape
    finite = np.isfinite(depth)
    if finite.mean() < 0.5:  # also where no triangle is near
        return None
    filled = np.where(finite, depth, np.nanmin(depth) - iod)
    k = max(3, int(round(CLOSING_IOD / EYE_PIXEL_IOD)) | 1)
    basin = ndimage.grey_closing(filled, size=(k, k)) - filled
    deep = ~finite | (basin > OPENING_DEPTH_IOD * iod)
    lab, n = ndimage.label(deep)
    if n == 0:
        return None
    # The component nearest the image's middle that does not reach its edge.
    edge = set(np.unique(np.r_[lab[0], lab[-1], lab[:, 0], lab[:, -1]]).tolist())
    rows, cols = np.mgrid[0:h, 0:w]
    mid_r, mid_c = (h - 1) / 2, (w - 1) / 2
    sizes = np.bincount(lab.ravel(), minlength=n + 1)
    best, best_d = 0, np.inf
    for j in np.flatnonzero(sizes >= 20):  # specks (a noisy scan) are not an opening
        if j == 0 or j in edge:
            continue
        m = lab == j
        d = np.hypot(rows[m] - mid_r, cols[m] - mid_c).min()
        if d < best_d:
            best, best_d = j, d
    if best == 0:
        return None
    m = lab == best
    cs = np.flatnonzero(m.any(0))
    width = (cs[-1] - cs[0] + 1) * pix
    span = abs(float(outer[0] - inner[0]))
    if not (MIN_WIDTH_SHARE * span <= width <= MAX_WIDTH_SHARE * span):
        return None
    x_of = bounds[0][0] + (np.arange(w) + 0.5) * pix
    y_of = bounds[1][1] - (np.arange(h) + 0.5) * pix
    mc = m[:, cs]
    top = np.argmax(mc, axis=0)
    bot = h - 1 - np.argmax(mc[::-1], axis=0)
    # Points on the lids this far outside the opening: at the rim itself the lid turns away from
    # the view, so its depth there is ill-conditioned.
    i_up, i_lo = top - RIM_OFFSET_PX, bot + RIM_OFFSET_PX
    if (i_up < 0).any() or (i_lo >= h).any():
        return None
    z_up, z_lo = depth[i_up, cs], depth[i_lo, cs]
    if not (np.isfinite(z_up).all() and np.isfinite(z_lo).all()):
        return None
    # The lids' margins lie at about one depth (within 0.09 IOD on 72 generated eyes, 0.03 on the
    # reference's); one in a basin as deep as the opening is no lid: a scan's hole beside the eye
    # showing the inside of the head (seeds 15860-15865 with the cheek lost within 0.25 IOD: the
    # lower lid's FP anchored 0.35 IOD deep, 26-36 % IOD off).
    if (np.abs(z_up - z_lo) > OPENING_DEPTH_IOD * iod).any():
        return None
    centre = np.array([x_of[cs].mean(), 0.5 * (y_of[top].max() + y_of[bot].min())])
    if np.hypot(*(centre - c[:2])) > MAX_CENTRE_MOVE_IOD * iod:
        return None
    return EyeRim(x_of[cs], y_of[i_up], z_up, y_of[i_lo], z_lo)


def find_eye_rims(vertices: np.ndarray, faces: np.ndarray, fp: np.ndarray, iod: float
                  ) -> dict[str, EyeRim | None]:
    """:func:`find_eye_rim` of each eye (``"l"``, ``"r"``) about its corner FPs in ``fp`` (30, 3)."""
    return {s: find_eye_rim(vertices, faces, fp[fp_index(f"eye_inner_{s}")], fp[fp_index(f"eye_outer_{s}")], iod)
            for s in ("l", "r")}


def rim_anchors(ref_rims: dict[str, EyeRim | None], tar_rims: dict[str, EyeRim | None], warp
                ) -> tuple[np.ndarray, np.ndarray]:
    """(reference points (k, 3), target points (k, 3)) on the rims found on both.

    The reference's rim samples (:meth:`EyeRim.samples`) are carried to the target by ``warp`` (the
    refinement so far); each pairs with the target's rim straight above or below where it lands,
    so only the height and depth across the rim are corrected, not the position along it (which
    the opening's ill-defined corners do not fix well).
    """
    src, tar = [], []
    for s in ("l", "r"):
        a, b = ref_rims.get(s), tar_rims.get(s)
        if a is None or b is None:
            continue
        p = a.samples()
        q = np.asarray(warp(p), dtype=np.float64)
        upper = np.arange(len(p)) < len(p) // 2
        t, ok = b.at(q[:, 0], upper)
        src.append(p[ok])
        tar.append(t[ok])
    if not src:
        return np.zeros((0, 3)), np.zeros((0, 3))
    return np.vstack(src), np.vstack(tar)


__all__ = ["EyeRim", "find_eye_rim", "find_eye_rims", "rim_anchors"]
