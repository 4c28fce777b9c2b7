"""Shared pieces of the renderer tests: the GL context and synthetic rigs.

Import the fixture into a test module (``from tests.conftest_gl import gl_ctx``). The context is
made once per process by :func:`shaders.contexts.default_context` on the platform ``EASYRIG_GL``
names (EGL, then OSMesa, when unset); tests skip when no offscreen OpenGL exists at all, unless
``EASYRIG_GL`` is set, when they fail so CI notices a broken platform.
"""
from __future__ import annotations

import os

import numpy as np
import pytest

from rigging.rig import FP_NAMES, JOINT_NAMES, MAX_INFLUENCES, Rig


@pytest.fixture(scope="session")
def gl_ctx():
    """The process's shared offscreen moderngl context."""
    from shaders.contexts import GLUnavailableError, default_context

    try:
        return default_context()
    except GLUnavailableError as exc:
        if os.environ.get("EASYRIG_GL"):
            raise
        pytest.skip(f"no offscreen OpenGL: {exc}")


def icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) float64 vertices and (m, 3) int64 faces of a unit icosphere, 10 * 4**s + 2 vertices."""
    t = (1.0 + 5.0 ** 0.5) / 2.0
    vertices = np.array([
        [-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
        [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1],
    ], dtype=np.float64)
    faces = np.array([
        [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
        [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
        [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
    ], dtype=np.int64)
    for _ in range(subdivisions):
        edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        mids = len(vertices) + inverse.reshape(3, -1).T  # (m, 3): midpoints of edges 01, 12, 20
        vertices = np.vstack([vertices, (vertices[unique[:, 0]] + vertices[unique[:, 1]]) / 2.0])
        a, b, c = faces.T
        ab, bc, ca = mids.T
        faces = np.concatenate([
            np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1), np.stack([ca, bc, c], 1), np.stack([ab, bc, ca], 1)
        ])
    vertices /= np.linalg.norm(vertices, axis=1, keepdims=True)
    return vertices, faces


def random_rig(seed: int, *, subdivisions: int = 3, local: bool = True) -> Rig:
    """A seeded rig on an icosphere: FPs on random front-facing vertices, 8 normalised influences.

    With ``local`` each vertex's FP weights fall off with distance to the FP (like a face rig, so
    moving one FP moves only its neighbourhood); otherwise the influences are random joints.
    """
    rng = np.random.default_rng(seed)
    vertices, faces = icosphere(subdivisions)
    n = len(vertices)
    front = np.flatnonzero(vertices[:, 2] > 0.2)
    if len(front) < len(FP_NAMES):
        front = np.arange(n)
    fp_vertices = rng.choice(front, size=len(FP_NAMES), replace=False)
    fp_positions = vertices[fp_vertices]
    if local:
        distance = np.linalg.norm(vertices[:, None, :] - fp_positions[None], axis=2)  # (n, 30)
        nearest = np.argsort(distance, axis=1)[:, : MAX_INFLUENCES - 1]
        raw = np.clip(1.0 - np.take_along_axis(distance, nearest, 1) / 0.35, 0.0, None) ** 2
        joints = np.concatenate([np.zeros((n, 1), np.int64), nearest + 1], axis=1)
        weights = np.concatenate([np.full((n, 1), 0.05), raw], axis=1)
    else:
        joints = np.stack([rng.choice(len(JOINT_NAMES), MAX_INFLUENCES, replace=False) for _ in range(n)])
        weights = rng.random((n, MAX_INFLUENCES))
    weights = weights / weights.sum(axis=1, keepdims=True)
    return Rig(vertices=vertices, faces=faces, fp_positions=fp_positions, head_position=np.zeros(3),
               joints=joints, weights=weights)


def random_transforms(seed: int, count: int = len(JOINT_NAMES), *, scale: float = 0.3) -> np.ndarray:
    """(count, 4, 4) float64 random affine joint transforms near the identity."""
    rng = np.random.default_rng(seed)
    t = np.tile(np.eye(4), (count, 1, 1))
    t[:, :3, :3] += scale * rng.normal(size=(count, 3, 3))
    t[:, :3, 3] = scale * rng.normal(size=(count, 3))
    return t


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) float64 rotation by ``angle`` radians about ``axis``."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
