"""The coarse-to-fine sequence of watershed segmentations/registrations (paper section 5.1).

Both depth images are in the same frame (:mod:`rigging.frame`), so the sequence starts from the
identity, an alignment that needs no landmarks. Each step filters both images by its descriptor,
segments them by watershed, matches regions by the mutual criterion, adds the matched seeds as
landmark pairs and refits the warp (robustly, :func:`rigging.rbf.fit_robust_warp`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from rigging import descriptors
from rigging.kdtree import KDTree
from rigging.depth import DepthImage
from rigging.descriptors import DEFAULT_SEQUENCE, DescriptorStep, apply_descriptor
from rigging.rbf import Warp, fit_robust_warp
from rigging.watershed import Segmentation, inner_mask, match_regions, watershed_seeds


#: Robust mode: a matched pair is kept only if the target seed lies within this distance (fraction
#: of the IOD) of where the current warp sends the source seed. Large regions of the coarse steps
#: match by the mutual criterion even when their seeds sit on different features (a broad maximum
#: on the forehead against one on the nose).
MAX_SHIFT_IOD = 0.12


@dataclass
class StepRecord:
    """What one step saw and did (for the debug figures)."""

    step: DescriptorStep
    src_image: np.ndarray
    tar_image: np.ndarray
    src_seg: Segmentation
    tar_seg: Segmentation
    src_idx: np.ndarray
    tar_idx: np.ndarray
    added: int


@dataclass
class Landmarks:
    """Landmark pairs found by the sequence.

    Attributes
    ----------
    src_px, tar_px : (k, 2) float64
        Pixel (row, column) of each pair on the source / target depth image.
    src, tar : (k, 3) float64
        The pairs lifted to the surfaces (the common frame).
    inliers : (k,) bool
        Pairs kept by the robust warp fit.
    steps : list of StepRecord
    """

    src_px: np.ndarray
    tar_px: np.ndarray
    src: np.ndarray
    tar: np.ndarray
    inliers: np.ndarray
    steps: list[StepRecord] = field(default_factory=list)


#: The paper fits an RBF after every step and says nothing of the coarse steps' few landmarks. A
#: thin-plate spline's affine part is undetermined by landmarks that lie along a line, and the coarse
#: steps' seeds do: the maxima of a broadly smoothed face are on its midline (the nose tip, its
#: bridge, the chin). Fitted to them, the spline sheared the image sideways, the next steps matched
#: regions of different features under it (pairs 0.9-1.0 IOD apart) and the FPs went up to 2.5
#: IOD astray. Our choice where the paper is silent: until the landmarks spread across the image
#: (the smaller singular value of their spread at least this share of the larger, on both
#: images), the warp is the least-squares similarity of the pairs.
PAPER_SPAN_SHARE = 0.2
#: A step whose segmentation is a single region on either image (the coarsest one, a Gaussian of
#: 0.35 IOD, on most faces) matches by the mutual criterion whatever the warp: its pair is the two
#: images' broad maxima, which on some faces are not the same feature (0.5-0.6 IOD apart on seeds
#: 17101 and 17121), and the paper method never recovered from it. Our choice: in the paper method
#: such a step adds no landmark (the frame has already aligned the images; the robust method gates
#: its pairs by distance instead, MAX_SHIFT_IOD). Measured on the bench's 240 targets: 8.23 / 73.5 /
#: 114 % -> 5.50 / 10.3 / 17.4 %, the paper's error 1.24 -> 0.83; 120 fresh unturned targets
#: (seeds 17100-17139) 5.34 / 62.3 / 116 % -> 4.84 / 8.29 / 18.9 %.
PAPER_SKIP_SINGLE = True


def spans(points: np.ndarray, share: float) -> bool:
    """Whether ``points`` (n, d) spread in every direction: the smallest singular value of their
    centred coordinates is at least ``share`` times the largest."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) <= p.shape[1]:
        return False
    sv = np.linalg.svd(p - p.mean(0), compute_uv=False)
    return bool(sv[0] > 0 and sv[-1] >= share * sv[0])


def _fit_pixel_warps(src_px: np.ndarray, tar_px: np.ndarray, *, smoothing: float, robust: bool,
                     ) -> tuple[Callable, Callable, np.ndarray]:
    if len(src_px) == 0:
        ident = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731 - tiny identity
        return ident, ident, np.zeros(0, bool)
    if robust:
        fwd, inl = fit_robust_warp(src_px, tar_px, smoothing=smoothing)
        inv, inl2 = fit_robust_warp(tar_px, src_px, smoothing=smoothing)
        return fwd, inv, inl & inl2
    # The paper taken literally: an interpolating thin-plate spline after every step (a
    # translation while fewer than three pairs exist; a similarity while they do not span the
    # image, PAPER_SPAN_SHARE).
    from rigging.rbf import RBFWarp, fit_similarity

    if len(src_px) < 3:
        sh = (tar_px - src_px).mean(0)
        return (lambda x: x + sh), (lambda x: x - sh), np.ones(len(src_px), bool)
    if not spans(src_px, PAPER_SPAN_SHARE) or not spans(tar_px, PAPER_SPAN_SHARE):
        sim = fit_similarity(src_px, tar_px)
        return sim, sim.inverse(), np.ones(len(src_px), bool)
    f = RBFWarp(src_px, tar_px, kernel="tps", smoothing=smoothing)
    g = RBFWarp(tar_px, src_px, kernel="tps", smoothing=smoothing)
    return f, g, np.ones(len(src_px), bool)


def _source_step(step, src: DepthImage, pixels_per_iod: float, cache: dict | None, images: dict):
    """(filtered source image, its segmentation) of ``step``, from ``cache`` (by step and image
    size) or computed (and put there); ``images``: filtered images by filter, shared by steps
    that differ in their seeds only."""
    key = (step.name, step.radius, step.seeds, step.min_separation, repr(step.params), src.shape)
    if cache is not None and key in cache:
        return cache[key]
    ikey = (step.name, step.radius, repr(step.params))
    simg = images.get(ikey)
    if simg is None:
        simg = images[ikey] = apply_descriptor(step, src.filled_depth(), pixels_per_iod)
    sseg = watershed_seeds(simg, src.mask, seeds=step.seeds, min_distance_px=int(step.min_separation * pixels_per_iod),
                           border_px=int(0.08 * pixels_per_iod))
    if cache is not None:
        cache[key] = (simg, sseg)
    return simg, sseg


def source_steps(src: DepthImage, pixels_per_iod: float, sequence: Sequence[DescriptorStep], cache: dict) -> None:
    """Fill ``cache`` with the source side of every step of ``sequence`` (as :func:`find_landmarks`
    does as it goes)."""
    images: dict = {}
    for step in sequence:
        _source_step(step, src, pixels_per_iod, cache, images)


def find_landmarks(src: DepthImage, tar: DepthImage, *, pixels_per_iod: float,
                   sequence: Sequence[DescriptorStep] = DEFAULT_SEQUENCE,
                   src_cache: dict | None = None, robust: bool = True, smoothing: float = 0.02,
                   keep_records: bool = False, max_shift: float = MAX_SHIFT_IOD, cancel: Callable[[], bool] | None = None,
                   on_step: Callable[[int, int], None] | None = None) -> Landmarks:
    """Run the descriptor sequence on two depth images in the same frame.

    Parameters
    ----------
    src, tar : DepthImage
        Reference (source) and target depth images, same bounds and size.
    pixels_per_iod : float
        The reference IOD in pixels (descriptor radii are fractions of it).
    src_cache : dict, optional
        Filtered source images and segmentations by step, reused across targets.
    robust : bool
        Robust warp fits (similarity while few pairs, smoothed TPS, outlier rejection) or the
        paper's interpolating TPS.
    """
    tfill = tar.filled_depth()
    src_px = np.zeros((0, 2))
    tar_px = np.zeros((0, 2))
    fwd, inv, inl = _fit_pixel_warps(src_px, tar_px, smoothing=smoothing, robust=robust)
    records: list[StepRecord] = []
    dedupe = 0.04 * pixels_per_iod
    border_px = int(0.08 * pixels_per_iod)
    tar_inner = inner_mask(tar.mask, border_px)
    tar_images: dict = {}  # steps that differ only in their seeds filter the same image
    src_images: dict = {}
    for k, step in enumerate(sequence):
        if cancel is not None and cancel():
            from rigging.pipeline import Cancelled

            raise Cancelled("rigging cancelled")
        ikey = (step.name, step.radius, repr(step.params))
        simg, sseg = _source_step(step, src, pixels_per_iod, src_cache, src_images)
        timg = tar_images.get(ikey)
        if timg is None:
            timg = tar_images[ikey] = apply_descriptor(step, tfill, pixels_per_iod,
                                                       matrix_filter=descriptors.MATRIX_FILTER_TARGET)
        tseg = watershed_seeds(timg, tar.mask, seeds=step.seeds,
                               min_distance_px=int(step.min_separation * pixels_per_iod),
                               border_px=border_px, inner=tar_inner)
        if not robust and PAPER_SKIP_SINGLE and (len(sseg.seeds) < 2 or len(tseg.seeds) < 2):
            si = tj = np.zeros(0, np.int64)  # a single region matches whatever the warp
        else:
            si, tj = match_regions(sseg, tseg, fwd, inv)
        ps = sseg.seeds[si].astype(np.float64)
        pt = tseg.seeds[tj].astype(np.float64)
        if robust and len(ps):
            # The frame is already good to a few percent of the IOD: a pair whose target seed lies
            # far from where the current warp sends its source seed matched two different features.
            gate = np.linalg.norm(fwd(ps) - pt, axis=1) <= max_shift * pixels_per_iod
            ps, pt = ps[gate], pt[gate]
        added = 0
        if len(ps):
            if len(src_px):
                d, _ = KDTree(src_px).query(ps)
                new = d > dedupe
                ps, pt = ps[new], pt[new]
            added = len(ps)
            src_px = np.vstack([src_px, ps])
            tar_px = np.vstack([tar_px, pt])
            fwd, inv, inl = _fit_pixel_warps(src_px, tar_px, smoothing=smoothing, robust=robust)
        if keep_records:
            records.append(StepRecord(step, simg, timg, sseg, tseg, si, tj, added))
        if on_step is not None:
            on_step(k + 1, len(sequence))
    return Landmarks(src_px=src_px, tar_px=tar_px, src=src.lift(src_px), tar=tar.lift(tar_px),
                     inliers=inl if len(inl) == len(src_px) else np.ones(len(src_px), bool), steps=records)


__all__ = ["Landmarks", "StepRecord", "find_landmarks", "Warp"]
