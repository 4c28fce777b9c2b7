"""Retargeting: marker displacements on the performer become FP offsets on the target rig.

A marker's displacement from neutral, with head motion removed (:mod:`tracking.headpose`) and
divided by the performer's IOD in pixels, is a displacement in face units (IODs). Times the
target's IOD it is an FP offset in the target's units. FPs with a marker take its displacement;
the others (and every FP when the markers are not placed on FPs) take a Gaussian RBF interpolation
of the markers' displacements over the performer's neutral face (Pighin and Lewis 2006, the
paper's reference [28]): exact at the markers, fading to zero one or two kernel widths away, so
an FP far from every marker stays still.
"""
from __future__ import annotations

import numpy as np

from rigging.rig import FP_NAMES

#: Width of the RBF kernel, in IODs: a third of an IOD is about the spacing of the markers around
#: the mouth and the eyes, so an unmarked FP follows its nearest few markers.
RBF_SIGMA_IOD = 0.35

#: Ridge added to the RBF system, relative to its diagonal: keeps near-coincident markers solvable.
RBF_RIDGE = 1e-9


def gaussian_rbf_matrix(centres: np.ndarray, queries: np.ndarray, *, sigma: float, ridge: float = RBF_RIDGE) -> np.ndarray:
    """(q, m) matrix W with ``values_at_queries = W @ values_at_centres`` (Gaussian RBF interpolation).

    Parameters
    ----------
    centres : (m, 2) float64
        Where the values are known.
    queries : (q, 2) float64
        Where they are wanted.
    """
    c = np.asarray(centres, dtype=np.float64)
    q = np.asarray(queries, dtype=np.float64)
    if len(c) == 0:
        return np.zeros((len(q), 0))
    k_cc = np.exp(-((c[:, None] - c[None]) ** 2).sum(-1) / (2 * sigma**2))
    k_qc = np.exp(-((q[:, None] - c[None]) ** 2).sum(-1) / (2 * sigma**2))
    return np.linalg.solve(k_cc + ridge * np.eye(len(c)), k_qc.T).T


class Retargeter:
    """Map marker displacements (face units) to the target's 30 FP offsets (target units).

    Parameters
    ----------
    marker_fp : (m,) int64
        FP index of each marker, -1 for a marker that is on no FP (a control point only).
    marker_neutral : (m, 2) float64
        Neutral marker positions in face units (x right, y up, IODs).
    fp_neutral : (30, 2) float64
        Neutral FP positions in the same frame (for marked FPs their marker's position).
    target_iod : float
        IOD of the target rig, its units: scales face units to target units.
    unmarked : "rbf" or "still"
        How FPs without a marker move: by the RBF of the markers, or not at all.
    """

    def __init__(
        self,
        marker_fp: np.ndarray,
        marker_neutral: np.ndarray,
        fp_neutral: np.ndarray,
        *,
        target_iod: float,
        unmarked: str = "rbf",
        sigma_iod: float = RBF_SIGMA_IOD,
    ) -> None:
        if unmarked not in ("rbf", "still"):
            raise ValueError(f"unmarked must be 'rbf' or 'still'; got {unmarked!r}")
        self.marker_fp = np.asarray(marker_fp, dtype=np.int64)
        m = len(self.marker_fp)
        marker_neutral = np.asarray(marker_neutral, dtype=np.float64)
        fp_neutral = np.asarray(fp_neutral, dtype=np.float64)
        if marker_neutral.shape != (m, 2) or fp_neutral.shape != (len(FP_NAMES), 2):
            raise ValueError(
                f"Retargeter expects marker_neutral ({m}, 2) and fp_neutral (30, 2); got {marker_neutral.shape}, {fp_neutral.shape}"
            )
        self.target_iod = float(target_iod)
        self._direct = self.marker_fp >= 0
        self._direct_fps = self.marker_fp[self._direct]
        marked = np.zeros(len(FP_NAMES), bool)
        marked[self._direct_fps] = True
        self._interp_fps = np.flatnonzero(~marked) if unmarked == "rbf" else np.zeros(0, np.int64)
        self._w = gaussian_rbf_matrix(marker_neutral, fp_neutral[self._interp_fps], sigma=sigma_iod)

    def __call__(self, marker_disp: np.ndarray) -> np.ndarray:
        """(30, 3) float64 FP offsets in target units from marker displacements (m, 2) face units."""
        d = np.asarray(marker_disp, dtype=np.float64)
        out = np.zeros((len(FP_NAMES), 3))
        out[self._direct_fps, :2] = d[self._direct]
        if len(self._interp_fps):
            out[self._interp_fps, :2] = self._w @ d
        out *= self.target_iod
        return out
