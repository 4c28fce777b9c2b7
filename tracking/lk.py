"""Pyramidal Lucas-Kanade point tracking with a forward-backward check (paper section 7, [27]).

Each point is tracked from the previous frame to the current one and back again; a point whose
round trip misses its start by more than ``fb_threshold_px`` is flagged lost (Kalal et al. 2010,
"Forward-backward error"). OpenCV's Python binding takes images, not prebuilt pyramids, so each
call builds its own.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class LKParams:
    """Tuning of :class:`PyramidalLK`.

    Attributes
    ----------
    win_size : int
        Side of the matching window, pixels: 15 holds a marker dot and its surround at 480 lines.
    max_level : int
        Pyramid levels above the full image: 3 follows motions of up to about 8 x win_size / 2 px.
    fb_threshold_px : float
        Forward-backward error above which a point counts as lost.
    iterations, epsilon : int, float
        Stop criteria of each level's Gauss-Newton search.
    """

    win_size: int = 15
    max_level: int = 3
    fb_threshold_px: float = 1.0
    iterations: int = 20
    epsilon: float = 0.03


class PyramidalLK:
    """Frame-to-frame tracker: ``track(prev_gray, next_gray, points)``."""

    def __init__(self, params: LKParams = LKParams()) -> None:
        self.params = params
        self._win = (params.win_size, params.win_size)
        self._criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, params.iterations, params.epsilon)

    def track(
        self, prev_gray: np.ndarray, next_gray: np.ndarray, points: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Track ``points`` (n, 2) float64 from ``prev_gray`` to ``next_gray`` ((h, w) uint8).

        Returns
        -------
        new_points : (n, 2) float64
        ok : (n,) bool
            Found both ways, inside the image, forward-backward error within the threshold.
        fb_error : (n,) float64
            Forward-backward distance in pixels (inf where a direction failed).
        """
        pts = np.asarray(points, dtype=np.float32).reshape(-1, 1, 2)
        n = len(pts)
        if n == 0:
            return np.zeros((0, 2)), np.zeros(0, bool), np.zeros(0)
        h, w = next_gray.shape[:2]
        # work on the points' bounding box plus the pyramid's reach: most of a frame is not face
        reach = (self.params.win_size // 2 + 1) * 2**self.params.max_level
        x0, y0 = np.maximum(np.floor(pts.reshape(n, 2).min(0)).astype(int) - reach, 0)
        x1, y1 = np.minimum(np.ceil(pts.reshape(n, 2).max(0)).astype(int) + reach + 1, (w, h))
        if x1 - x0 < w or y1 - y0 < h:
            prev_gray, next_gray = prev_gray[y0:y1, x0:x1], next_gray[y0:y1, x0:x1]
            pts = pts - np.array([x0, y0], dtype=np.float32)
        lvl = self.params.max_level
        fwd, st1, _ = cv2.calcOpticalFlowPyrLK(
            prev_gray, next_gray, pts, None, winSize=self._win, maxLevel=lvl, criteria=self._criteria
        )
        back, st2, _ = cv2.calcOpticalFlowPyrLK(
            next_gray, prev_gray, fwd, None, winSize=self._win, maxLevel=lvl, criteria=self._criteria
        )
        fb = np.linalg.norm(back.reshape(n, 2) - pts.reshape(n, 2), axis=1).astype(np.float64)
        ok = (st1.ravel() == 1) & (st2.ravel() == 1)
        fb[~ok] = np.inf
        new = fwd.reshape(n, 2).astype(np.float64) + (x0, y0)
        inside = (new[:, 0] >= 0) & (new[:, 1] >= 0) & (new[:, 0] <= w - 1) & (new[:, 1] <= h - 1)
        ok &= inside & (fb <= self.params.fb_threshold_px)
        return new, ok, fb
