"""Head motion from the stable markers, and expression as what head motion leaves unexplained.

Face units: x right, y up, in performer IODs, origin at the neutral face's centre. The camera
looks down -Z from ``distance`` IODs in front of that origin, its optical axis through the image
centre, which lies at ``-offset`` from the face's origin (perspective; ``math.inf`` gives an
orthographic camera, which cannot see motion in depth). The performer's face model is the neutral
frame's markers lifted to 3D with the target rig's FP depths (:func:`lift_neutral`).

Each frame a rotation R and translation T minimise ``sum_i w_i |pi(R X_i + T) - target_i|^2`` over
the stable markers (eye corners, nose tip: they move least with expression), by Gauss-Newton on a
rotation vector, started from the previous frame's pose. Targets are ``pi(X) + (observed -
neutral)``, so a frame identical to the neutral gives exactly the identity and zero expression.
Expression is the in-plane displacement, in the head's frame, that lands each marker on its
target once moved with the head (:func:`remove_head_motion`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

#: FPs whose markers define the head's motion: the eye corners and the nose tip move least with
#: expression on MakeHuman's expression units.
STABLE_FPS: tuple[str, ...] = ("eye_inner_l", "eye_inner_r", "eye_outer_l", "eye_outer_r", "nose_tip")

#: Default camera distance, in IODs from the face: a webcam at 60 cm from a face with a 9 cm IOD.
CAMERA_DISTANCE_IOD = 7.0

#: Levenberg damping of the pose's normal equations, relative to their diagonal: keeps the
#: orthographic case (depth unobservable) and a degenerate marker set solvable.
DAMPING = 1e-9


@dataclass(frozen=True)
class HeadPose:
    """Rigid head motion in face units: a face point X moves to ``rotation @ X + translation``."""

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))  # (3, 3)
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (3,)


_NO_OFFSET = np.zeros(2)


def project(points: np.ndarray, distance: float, offset: np.ndarray = _NO_OFFSET) -> np.ndarray:
    """(n, 2) image positions, face units, of face-frame points (n, 3); the neutral origin maps to 0.

    ``offset`` (2,) is the face origin's position relative to the image centre, face units.
    """
    p = np.asarray(points, dtype=np.float64)
    if math.isinf(distance):
        return p[:, :2].copy()
    return (p[:, :2] + offset) * (distance / (distance - p[:, 2]))[:, None] - offset


def _projection_jacobian(p: np.ndarray, distance: float, offset: np.ndarray) -> np.ndarray:
    """(n, 2, 3) derivative of :func:`project` at face-frame points p (n, 3)."""
    a = np.zeros((len(p), 2, 3))
    if math.isinf(distance):
        a[:, 0, 0] = a[:, 1, 1] = 1.0
        return a
    f = distance / (distance - p[:, 2])
    a[:, 0, 0] = a[:, 1, 1] = f
    a[:, :, 2] = (p[:, :2] + offset) * (f * f / distance)[:, None]
    return a


def lift_neutral(face: np.ndarray, depth: np.ndarray, distance: float, offset: np.ndarray = _NO_OFFSET) -> np.ndarray:
    """(n, 3) model points with depths ``depth`` (n,) that project onto ``face`` (n, 2)."""
    z = np.asarray(depth, dtype=np.float64)
    scale = 1.0 if math.isinf(distance) else (distance - z) / distance
    xy = (np.asarray(face, dtype=np.float64) + offset) * np.reshape(scale, (-1, 1)) - offset
    return np.column_stack([xy, z])


def pose_points(pose: HeadPose, model: np.ndarray) -> np.ndarray:
    """(n, 3) camera-frame positions of model points moved by ``pose``."""
    return np.asarray(model, dtype=np.float64) @ pose.rotation.T + pose.translation


def fit_head_pose(
    model: np.ndarray,
    targets: np.ndarray,
    *,
    distance: float = CAMERA_DISTANCE_IOD,
    offset: np.ndarray = _NO_OFFSET,
    weights: np.ndarray | None = None,
    initial: HeadPose | None = None,
    iterations: int = 10,
    tolerance: float = 1e-8,
) -> HeadPose:
    """The pose moving ``model`` (n, 3) so it projects onto ``targets`` (n, 2); n >= 3 seen.

    Rows of ``targets`` that are NaN, or have zero weight, are ignored.
    """
    X = np.asarray(model, dtype=np.float64)
    u = np.asarray(targets, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3 or u.shape != (len(X), 2):
        raise ValueError(f"fit_head_pose expects model (n, 3) and targets (n, 2); got {X.shape} and {u.shape}")
    w = np.ones(len(X)) if weights is None else np.asarray(weights, dtype=np.float64)
    ok = np.all(np.isfinite(u), axis=1) & (w > 0)
    if ok.sum() < 3:
        raise ValueError(f"fit_head_pose needs at least 3 seen points; got {int(ok.sum())}")
    X, u, w = X[ok], u[ok], w[ok]
    pose = initial or HeadPose()
    R, T = pose.rotation.copy(), pose.translation.copy()
    n = len(X)
    ux, uy = u[:, 0], u[:, 1]
    ox, oy = (0.0, 0.0) if math.isinf(distance) else (float(offset[0]), float(offset[1]))
    w2 = np.concatenate([w, w])
    # the (6, 2n) Jacobian, x rows then y rows: d(pi)/dP = [[f, 0, gx], [0, f, gy]] times
    # d(R X) = omega x Y = -[Y]x omega and d P / d T = I; filled in place, one row at a time
    J = np.zeros((6, 2 * n))
    jx, jy = J[:, :n], J[:, n:]
    r = np.empty(2 * n)
    diag = np.arange(6) * 7
    for _ in range(iterations):
        Y = X @ R.T
        P = Y + T
        y0, y1, y2 = Y[:, 0], Y[:, 1], Y[:, 2]
        if math.isinf(distance):
            f, gx, gy = 1.0, 0.0, 0.0
            r[:n], r[n:] = P[:, 0] - ux, P[:, 1] - uy
        else:
            f = distance / (distance - P[:, 2])
            qx, qy = (P[:, 0] + ox) * f, (P[:, 1] + oy) * f
            r[:n], r[n:] = qx - ox - ux, qy - oy - uy
            gx, gy = qx * (f / distance), qy * (f / distance)
        wr = w2 * r
        if not np.any(wr):
            break
        jx[0], jx[1], jx[2], jx[3], jx[5] = gx * y1, f * y2 - gx * y0, -f * y1, f, gx
        jy[0], jy[1], jy[2], jy[4], jy[5] = gy * y1 - f * y2, -gy * y0, f * y0, f, gy
        # einsum, not @: tiny products through a threaded BLAS are slow on a busy machine
        b = np.einsum("in,n->i", J, wr)
        a = np.einsum("in,jn->ij", J * w2, J)
        a.flat[diag] += DAMPING * (a.flat[diag] + 1.0)
        step = -cv2.solve(a, b[:, None], flags=cv2.DECOMP_CHOLESKY)[1].ravel()  # no numpy.linalg overhead
        R = cv2.Rodrigues(step[:3])[0] @ R
        T = T + step[3:]
        if np.abs(step).max() < tolerance:
            break
    return HeadPose(R, T)


def remove_head_motion(
    pose: HeadPose,
    model: np.ndarray,
    targets: np.ndarray,
    *,
    distance: float = CAMERA_DISTANCE_IOD,
    offset: np.ndarray = _NO_OFFSET,
    iterations: int = 2,
) -> np.ndarray:
    """(n, 2) expression displacement of each model point in the head's frame, face units.

    The in-plane displacement d (x right, y up; depth is not observable, taken as zero) such that
    ``project(R (X + d) + T)`` lands on the target; Gauss-Newton from d = 0 (the projection is
    nearly linear over a marker's motion: two steps leave under 1e-4 IOD), exactly zero when the
    head alone explains the target.
    """
    X = np.asarray(model, dtype=np.float64)
    u = np.asarray(targets, dtype=np.float64)
    R, T = pose.rotation, pose.translation
    d = np.zeros((len(X), 2))
    ox, oy = (0.0, 0.0) if math.isinf(distance) else (float(offset[0]), float(offset[1]))
    for _ in range(iterations):
        P = (X + np.column_stack([d, np.zeros(len(X))])) @ R.T + T
        if math.isinf(distance):
            f = np.ones(len(X))
            gx = gy = np.zeros(len(X))
            rx, ry = u[:, 0] - P[:, 0], u[:, 1] - P[:, 1]
        else:
            f = distance / (distance - P[:, 2])
            qx, qy = (P[:, 0] + ox) * f, (P[:, 1] + oy) * f
            rx, ry = u[:, 0] - (qx - ox), u[:, 1] - (qy - oy)
            gx, gy = qx * (f / distance), qy * (f / distance)
        if not (np.any(rx) or np.any(ry)):
            break
        # J = d(pi)/dP R[:, :2], (n, 2, 2)
        j00, j01 = f * R[0, 0] + gx * R[2, 0], f * R[0, 1] + gx * R[2, 1]
        j10, j11 = f * R[1, 0] + gy * R[2, 0], f * R[1, 1] + gy * R[2, 1]
        det = j00 * j11 - j01 * j10
        d[:, 0] += (j11 * rx - j01 * ry) / det
        d[:, 1] += (j00 * ry - j10 * rx) / det
    return d
