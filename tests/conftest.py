"""Shared test fixtures. Keep each one small and seeded."""
from __future__ import annotations

import atexit
import os
import shutil
import tempfile

import numpy as np
import pytest
import trimesh

from rigging.rig import FP_NAMES, JOINT_NAMES, MAX_INFLUENCES, Rig

# The reference's data on disk (rigging.refcache) go to a folder of this run, not the user's cache
# (the command-line tests' processes inherit it); tests of the cache itself set their own.
if "EASYRIG_REFERENCE_CACHE" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="easyrig-test-cache-")
    os.environ["EASYRIG_REFERENCE_CACHE"] = _cache
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)


def make_small_rig(seed: int = 0, *, subdivisions: int = 2) -> Rig:
    """A random but valid Rig on an icosphere of radius 0.1 (162 vertices at 2 subdivisions).

    Every vertex has 8 distinct joints with random weights summing to 1; the FPs lie on random
    triangles at random barycentric coordinates.
    """
    rng = np.random.default_rng(seed)
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.1)
    vertices = np.asarray(sphere.vertices) + rng.normal(scale=1e-3, size=sphere.vertices.shape)
    faces = np.asarray(sphere.faces, dtype=np.int64)
    n = len(vertices)
    joints = np.argsort(rng.random((n, len(JOINT_NAMES))), axis=1)[:, :MAX_INFLUENCES]
    weights = rng.random((n, MAX_INFLUENCES))
    weights /= weights.sum(axis=1, keepdims=True)
    fp_triangles = rng.integers(0, len(faces), len(FP_NAMES))
    fp_barycentric = rng.dirichlet(np.ones(3), len(FP_NAMES))
    fp_positions = np.einsum("fk,fkd->fd", fp_barycentric, vertices[faces[fp_triangles]])
    return Rig(
        vertices=vertices, faces=faces, fp_positions=fp_positions, head_position=[0.002, -0.03, -0.05],
        joints=joints, weights=weights, fp_triangles=fp_triangles, fp_barycentric=fp_barycentric,
        vertex_ids=rng.permutation(n), extras={"credit": "test rig", "seed": seed},
    )


@pytest.fixture
def small_rig() -> Rig:
    """A seeded random :class:`Rig` with 162 vertices (see :func:`make_small_rig`)."""
    return make_small_rig(0)


def pytest_collection_modifyitems(config, items):
    """Every test in a renderer test file is an OpenGL test (run again under OSMesa by CI)."""
    for item in items:
        if item.path.name.startswith(("test_shaders", "test_render")):
            item.add_marker(pytest.mark.gl)
