"""Refinement after the paper's registration: a non-rigid ICP seeded by the landmark warp.

The first trial (DESIGN.md) found FPs on smooth skin placed only by the global warp. Here the warp
is refined by rounds of: warp the reference face samples, pair them with the closest target surface
points (and each target face sample with its closest warped reference sample, so that both surfaces
pull), drop pairs that are far or whose normals disagree, and refit a smooth RBF (Gaussian kernel on
a few hundred centres, regularised least squares) whose width shrinks from round to round.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from rigging.geometry import SurfaceLocator
from rigging.rbf import RBFWarp

#: Kernel widths (fraction of the IOD) of the successive rounds: coarse shape first, then detail.
ROUND_SIGMAS = (0.6, 0.45, 0.35)

#: Pairs farther apart than this (fraction of the IOD) are not the same surface.
MAX_PAIR_DISTANCE = 0.15

#: Pairs whose normals differ by more than this angle (cosine) are dropped (lip slit, nostrils).
MIN_NORMAL_COS = 0.5


@dataclass
class Refinement:
    forward: RBFWarp  # reference frame -> target (common frame), on reference points
    inverse: RBFWarp  # target -> reference
    residual_iod: float
    pairs_src: np.ndarray
    pairs_tar: np.ndarray


def farthest_point_subset(points: np.ndarray, count: int, *, seed: int = 0) -> np.ndarray:
    """Indices of about ``count`` well-spread points (greedy farthest-point sampling)."""
    n = len(points)
    if n <= count:
        return np.arange(n)
    rng = np.random.default_rng(seed)
    idx = np.empty(count, dtype=np.int64)
    idx[0] = rng.integers(n)
    d = np.linalg.norm(points - points[idx[0]], axis=1)
    for k in range(1, count):
        idx[k] = int(np.argmax(d))
        d = np.minimum(d, np.linalg.norm(points - points[idx[k]], axis=1))
    return idx


def nonrigid_icp(ref_pts: np.ndarray, ref_normals: np.ndarray, tar_pts: np.ndarray, tar_normals: np.ndarray,
                 tar_locator: SurfaceLocator, tar_face_normals: np.ndarray, anchors_src: np.ndarray,
                 anchors_tar: np.ndarray, iod: float, *, sigmas=ROUND_SIGMAS, centers: int = 120,
                 smoothing: float = 1e-2, anchor_weight: float = 1.0) -> Refinement:
    """Refine the warp reference -> target.

    Parameters
    ----------
    ref_pts, ref_normals : (k, 3) float64
        Reference face samples and their unit normals (common frame).
    tar_pts, tar_normals : (n, 3) float64
        Target face samples and normals (common frame).
    tar_locator : SurfaceLocator
        Closest points on the target surface.
    anchors_src, anchors_tar : (a, 3) float64
        Landmark pairs from the watershed sequence: they keep pulling, with ``anchor_weight``.
    """
    cidx = farthest_point_subset(ref_pts, centers)
    c = ref_pts[cidx]
    # Initial warp: the landmarks alone.
    src = anchors_src
    dst = anchors_tar
    wts = np.ones(len(src))
    fwd = RBFWarp(src, dst, kernel="gaussian", sigma=sigmas[0] * iod, centers=c, smoothing=smoothing * 30,
                  weights=wts) if len(src) >= 4 else None
    res = np.inf
    ps = pt = np.zeros((0, 3))
    for r, sig in enumerate(sigmas):
        w = fwd(ref_pts) if fwd is not None else ref_pts.copy()
        cl, tri, _, d = tar_locator.query(w)
        cos = (tar_face_normals[tri] * ref_normals).sum(1)
        lim = MAX_PAIR_DISTANCE * iod * (1.0 if r else 2.0)
        ok = (d < lim) & (cos > MIN_NORMAL_COS)
        # Reverse pairs: target samples to the nearest warped reference sample.
        tree = cKDTree(w)
        d2, j = tree.query(tar_pts)
        cos2 = (tar_normals * ref_normals[j]).sum(1)
        ok2 = (d2 < lim) & (cos2 > MIN_NORMAL_COS)
        ps = np.vstack([ref_pts[ok], ref_pts[j[ok2]], anchors_src])
        pt = np.vstack([cl[ok], tar_pts[ok2], anchors_tar])
        wts = np.r_[np.ones(ok.sum()), np.ones(ok2.sum()), np.full(len(anchors_src), anchor_weight)]
        res = float(np.mean(d[ok]) / iod) if ok.any() else np.inf
        fwd = RBFWarp(ps, pt, kernel="gaussian", sigma=sig * iod, centers=c, smoothing=smoothing, weights=wts)
    w = fwd(ref_pts)
    _, _, _, d = tar_locator.query(w)
    res = float(np.median(d) / iod)
    # The inverse warp: the same pairs the other way, centres on the target side.
    ci = fwd(c)
    inv = RBFWarp(pt, ps, kernel="gaussian", sigma=sigmas[-1] * iod, centers=ci, smoothing=smoothing, weights=wts)
    return Refinement(fwd, inv, res, ps, pt)
