"""Pyramidal Lucas-Kanade point tracking with a forward-backward check (paper section 7, [27]).

Each point is tracked from the previous frame to the current one and back again; a point whose
round trip misses its start by more than ``fb_threshold_px`` is flagged lost (Kalal, Mikolajczyk
and Matas 2010, "Forward-backward error").

Speed: frames taller than ``max_track_height`` are halved (``cv2.pyrDown``) before tracking, that
is the pyramid starts one level up. Lucas-Kanade here only has to bring each marker within a
pixel or so of its dot; the dot's own centroid (:func:`tracking.markers.refine_markers`) gives the
sub-pixel position on the full frame. OpenCV's Python binding takes images, not prebuilt pyramids,
so each call builds its own, on the crop around the points only.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


#: Pyramid levels of the backward pass, started from the forward pass's start point.
BACK_LEVELS = 1


@dataclass(frozen=True)
class LKParams:
    """Tuning of :class:`PyramidalLK`.

    Attributes
    ----------
    win_size : int
        Side of the matching window, pixels of the tracked image: 9 (18 pixels of a 480-line frame)
        holds a marker dot of a few pixels and its surround; Lucas-Kanade only has to land within
        a pixel of the dot, and a third fewer pixels per window make it a fifth faster (11 tracked
        no better on the benchmark's and fresh videos).
    max_level : int
        Pyramid levels above the tracked image: 3 follows motions of up to about 40 tracked-image
        pixels per frame.
    fb_threshold_px : float
        Forward-backward error (full-frame pixels) above which a point counts as lost.
    max_track_height : int
        Frames are halved until no taller than this before tracking (400: 480 and 720 lines are
        tracked at half size, 1080 at a quarter).
    iterations, epsilon : int, float
        Stop criteria of each level's Gauss-Newton search; loose, since the centroid refines.
    """

    win_size: int = 9
    max_level: int = 3
    fb_threshold_px: float = 1.0
    max_track_height: int = 400
    iterations: int = 10
    epsilon: float = 0.05


class PyramidalLK:
    """Frame-to-frame tracker: ``prepare(gray)`` once per frame, then ``track(prev, next, points)``."""

    def __init__(self, params: LKParams = LKParams()) -> None:
        self.params = params
        self._win = (params.win_size, params.win_size)
        self._criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, params.iterations, params.epsilon)

    def prepare(self, gray: np.ndarray) -> tuple[np.ndarray, int]:
        """(tracked image, its scale divisor) for an (h, w) uint8 frame."""
        scale = 1
        while gray.shape[0] > self.params.max_track_height:
            gray = cv2.pyrDown(gray)
            scale *= 2
        return gray, scale

    def track(
        self, prev: tuple[np.ndarray, int], next_: tuple[np.ndarray, int], points: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Track ``points`` (n, 2) float64, full-frame pixels, between two prepared frames.

        Returns
        -------
        new_points : (n, 2) float64
            Full-frame pixels.
        ok : (n,) bool
            Found both ways, inside the image, forward-backward error within the threshold.
        fb_error : (n,) float64
            Forward-backward distance in full-frame pixels (inf where a direction failed).
        """
        (prev_img, scale), (next_img, _) = prev, next_
        pts = (np.asarray(points, dtype=np.float64).reshape(-1, 2) / scale).astype(np.float32)
        n = len(pts)
        if n == 0:
            return np.zeros((0, 2)), np.zeros(0, bool), np.zeros(0)
        h, w = next_img.shape[:2]
        # work on the points' bounding box plus the top level's window: most of a frame is not face
        reach = (self.params.win_size // 2 + 1) * 2**self.params.max_level
        x0, y0 = np.maximum(np.floor(pts.min(0)).astype(int) - reach, 0)
        x1, y1 = np.minimum(np.ceil(pts.max(0)).astype(int) + reach + 1, (w, h))
        prev_img, next_img = prev_img[y0:y1, x0:x1], next_img[y0:y1, x0:x1]
        pts = (pts - np.array([x0, y0], dtype=np.float32)).reshape(-1, 1, 2)
        lvl = self.params.max_level
        fwd, st1, _ = cv2.calcOpticalFlowPyrLK(
            prev_img, next_img, pts, None, winSize=self._win, maxLevel=lvl, criteria=self._criteria
        )
        # the way back starts at the start point: a good track has converged there already, so one
        # level above the image is enough (a third of the cost of the full pyramid)
        # ... and needs only that level's reach around the points: a smaller crop, fewer pixels to
        # build the pyramid of
        bl = min(lvl, BACK_LEVELS)
        both = np.concatenate([pts.reshape(n, 2), fwd.reshape(n, 2)])
        ok_pts = np.all(np.isfinite(both), axis=1)
        br = (self.params.win_size // 2 + 1) * 2**bl
        bx0, by0 = np.maximum(np.floor(both[ok_pts].min(0)).astype(int) - br, 0) if ok_pts.any() else (0, 0)
        bx1, by1 = np.minimum(np.ceil(both[ok_pts].max(0)).astype(int) + br + 1, next_img.shape[::-1]) if ok_pts.any() else next_img.shape[::-1]
        shift = np.array([bx0, by0], dtype=np.float32)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(
            next_img[by0:by1, bx0:bx1], prev_img[by0:by1, bx0:bx1], fwd - shift, pts - shift, winSize=self._win,
            maxLevel=bl, criteria=self._criteria, flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
        )
        back = back + shift
        fb = np.linalg.norm(back.reshape(n, 2) - pts.reshape(n, 2), axis=1).astype(np.float64) * scale
        ok = (st1.ravel() == 1) & (st2.ravel() == 1)
        fb[~ok] = np.inf
        new = (fwd.reshape(n, 2).astype(np.float64) + (x0, y0)) * scale
        H, W = h * scale, w * scale
        inside = (new[:, 0] >= 0) & (new[:, 1] >= 0) & (new[:, 0] <= W - 1) & (new[:, 1] <= H - 1)
        ok &= inside & (fb <= self.params.fb_threshold_px)
        return new, ok, fb
