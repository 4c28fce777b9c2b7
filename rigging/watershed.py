"""Watershed segmentation of a filtered depth image and the mutual region-matching criterion
(paper section 5.1.1).

Two regions match when each one's seed, moved by the current warp (source to target) or its inverse,
falls inside the other region; the pair of seeds then becomes a landmark pair.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import ndimage
from skimage.feature import peak_local_max
from skimage.segmentation import watershed


@dataclass
class Segmentation:
    """Watershed regions of one image.

    Attributes
    ----------
    labels : (H, W) int32
        Region label per pixel (0 = outside the mask), 1..k.
    seeds : (k, 2) int64
        Pixel (row, column) of region ``l``'s seed at ``seeds[l - 1]``.
    usable : (k,) bool
        Seeds far enough from the silhouette to be trusted.
    """

    labels: np.ndarray
    seeds: np.ndarray
    usable: np.ndarray


def watershed_seeds(image: np.ndarray, mask: np.ndarray, *, seeds: str = "max", min_distance_px: int = 3,
                    border_px: int = 3, inner: np.ndarray | None = None) -> Segmentation:
    """Segment ``image`` into catchment basins grown from its local extrema inside ``mask``.

    ``seeds='max'`` grows basins from local maxima (the image is flooded upside down), ``'min'`` from
    local minima. Seeds within ``border_px`` of the mask's edge are marked unusable: there the filter
    sees the background and the seed is an artefact of the silhouette. ``inner``: that eroded mask,
    if the caller has it (:func:`inner_mask`).
    """
    f = image if seeds == "max" else -image
    if inner is None:
        inner = inner_mask(mask, border_px)
    # Both steps see only the mask's bounding box (peak_local_max crops to it itself; its threshold,
    # the image minimum, is passed from the whole image; the watershed floods inside the mask only,
    # in the same pixel order): the same seeds and regions, less work around the face.
    mask = np.asarray(mask, dtype=bool)
    rows = np.flatnonzero(mask.any(1))
    cols = np.flatnonzero(mask.any(0))
    markers = np.zeros(image.shape, dtype=np.int32)
    if len(rows):
        sl = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        fc, mc = f[sl], mask[sl]
        peaks = peak_local_max(fc, min_distance=max(1, int(min_distance_px)), labels=mc.astype(np.int32),
                               exclude_border=False, threshold_abs=f.min())
        peaks = peaks + np.array([rows[0], cols[0]], dtype=peaks.dtype)
    else:
        peaks = np.zeros((0, 2), dtype=np.int64)
    if len(peaks):
        markers[peaks[:, 0], peaks[:, 1]] = np.arange(1, len(peaks) + 1)
        labels = np.zeros(image.shape, dtype=np.int32)
        labels[sl] = watershed(-fc, markers[sl], mask=mc)
    else:
        labels = markers
    usable = inner[peaks[:, 0], peaks[:, 1]] if len(peaks) else np.zeros(0, bool)
    return Segmentation(labels=labels.astype(np.int32), seeds=peaks.astype(np.int64).reshape(-1, 2), usable=usable)


def inner_mask(mask: np.ndarray, border_px: int) -> np.ndarray:
    """The mask less a border of ``border_px`` pixels (where seeds are usable)."""
    return ndimage.binary_erosion(mask, iterations=max(1, int(border_px))) if border_px > 0 else mask


def _label_at(labels: np.ndarray, ij: np.ndarray) -> np.ndarray:
    h, w = labels.shape
    ii = np.rint(ij[:, 0]).astype(np.int64)
    jj = np.rint(ij[:, 1]).astype(np.int64)
    inside = (ii >= 0) & (ii < h) & (jj >= 0) & (jj < w)
    out = np.zeros(len(ij), dtype=np.int64)
    out[inside] = labels[ii[inside], jj[inside]]
    return out


def match_regions(src: Segmentation, tar: Segmentation, forward: Callable[[np.ndarray], np.ndarray],
                  inverse: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Mutual matches between source and target regions.

    Parameters
    ----------
    forward, inverse : callable (k, 2) pixel coords -> (k, 2) pixel coords
        The current warp source -> target and its inverse, in pixel coordinates.

    Returns
    -------
    (p, 2) int64 source seed indices and (p, 2) ... : arrays ``src_idx`` (p,), ``tar_idx`` (p,)
        Indices into ``src.seeds`` and ``tar.seeds`` of the matched pairs (usable seeds only).
    """
    if len(src.seeds) == 0 or len(tar.seeds) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    lab_in_tar = _label_at(tar.labels, forward(src.seeds.astype(np.float64)))  # region of tar hit by src seed
    lab_in_src = _label_at(src.labels, inverse(tar.seeds.astype(np.float64)))
    si = np.arange(len(src.seeds))
    tj = lab_in_tar - 1  # target region index each source seed falls in
    ok = tj >= 0
    si, tj = si[ok], tj[ok]
    mutual = lab_in_src[tj] - 1 == si
    si, tj = si[mutual], tj[mutual]
    keep = src.usable[si] & tar.usable[tj]
    return si[keep], tj[keep]
