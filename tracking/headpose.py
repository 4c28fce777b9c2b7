"""Head motion from the stable markers: a weak-perspective (scaled orthographic) pose fit.

The performer's face model is the neutral frame's markers, in face units (x right, y up, IODs,
origin at the neutral face centre) with depths from the target rig. Each frame, a rotation R,
a scale s and an image translation t minimise sum_i w_i |s (R X_i)_xy + t - u_i|^2 over the
stable markers (eye corners, nose: they move little with expression). Gauss-Newton on a rotation
vector, started from the previous frame's pose; a frame that matches the neutral exactly gives
exactly the identity. Expression is what the pose leaves: the residual, taken back into the
head's frame (:func:`remove_head_motion`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

#: FPs whose markers define the head's motion: the eye corners and the nose tip move least with
#: expression on MakeHuman's expression units; the nostrils join where fewer than 4 of those are seen.
STABLE_FPS: tuple[str, ...] = ("eye_inner_l", "eye_inner_r", "eye_outer_l", "eye_outer_r", "nose_tip")


@dataclass(frozen=True)
class HeadPose:
    """Weak-perspective pose in face units: u = scale * (rotation @ X)[:2] + translation."""

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))  # (3, 3)
    scale: float = 1.0
    translation: np.ndarray = field(default_factory=lambda: np.zeros(2))  # (2,)

    def project(self, model: np.ndarray) -> np.ndarray:
        """(n, 2) image positions in face units of model points (n, 3)."""
        return self.scale * (np.asarray(model) @ self.rotation.T)[:, :2] + self.translation


def fit_head_pose(
    model: np.ndarray,
    observed: np.ndarray,
    *,
    weights: np.ndarray | None = None,
    initial: HeadPose | None = None,
    iterations: int = 10,
    tolerance: float = 1e-9,
) -> HeadPose:
    """Weak-perspective pose mapping ``model`` (n, 3) onto ``observed`` (n, 2); n >= 4.

    Rows of ``observed`` that are NaN are ignored. ``weights`` (n,) default to 1.
    """
    X = np.asarray(model, dtype=np.float64)
    u = np.asarray(observed, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3 or u.shape != (len(X), 2):
        raise ValueError(f"fit_head_pose expects model (n, 3) and observed (n, 2); got {X.shape} and {u.shape}")
    w = np.ones(len(X)) if weights is None else np.asarray(weights, dtype=np.float64).copy()
    ok = np.all(np.isfinite(u), axis=1) & (w > 0)
    if ok.sum() < 4:
        raise ValueError(f"fit_head_pose needs at least 4 observed points; got {int(ok.sum())}")
    X, u, w = X[ok], u[ok], w[ok]
    pose = initial or HeadPose()
    R, log_s, t = pose.rotation.copy(), np.log(pose.scale), pose.translation.copy()
    J = np.zeros((len(X), 2, 6))
    J[:, 0, 4] = 1.0
    J[:, 1, 5] = 1.0
    for _ in range(iterations):
        s = np.exp(log_s)
        Y = X @ R.T
        r = s * Y[:, :2] + t - u  # (n, 2)
        # d(R X) = omega x (R X): x row (0, Yz, -Yy), y row (-Yz, 0, Yx); then d/dlog s, d/dt
        J[:, 0, 1], J[:, 0, 2], J[:, 0, 3] = s * Y[:, 2], -s * Y[:, 1], s * Y[:, 0]
        J[:, 1, 0], J[:, 1, 2], J[:, 1, 3] = -s * Y[:, 2], s * Y[:, 0], s * Y[:, 1]
        # normal equations by einsum: tiny products through a threaded BLAS are slow when busy
        a = np.einsum("n,nki,nkj->ij", w, J, J)
        b = np.einsum("n,nki,nk->i", w, J, r)
        if not np.any(b):
            break
        step = -np.linalg.solve(a, b)
        R = cv2.Rodrigues(step[:3])[0] @ R
        log_s += step[3]
        t = t + step[4:]
        if np.abs(step).max() < tolerance:
            break
    return HeadPose(R, float(np.exp(log_s)), t)


def remove_head_motion(pose: HeadPose, model: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """(n, 2) expression displacement of each point in the head's frame, face units (x right, y up).

    The residual ``observed - pose.project(model)`` is taken back through the pose's in-image
    part, ``(s R[:2, :2])^-1``: the in-plane displacement that, moved with the head, lands the
    point where it was seen (depth motion is not observable and taken as zero).
    """
    residual = np.asarray(observed, dtype=np.float64) - pose.project(model)
    a = pose.scale * pose.rotation[:2, :2]
    return np.linalg.solve(a, residual.T).T
