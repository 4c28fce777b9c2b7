"""GPU skinning (transform feedback) and GPU normals against numpy."""
from __future__ import annotations

import numpy as np
import pytest

from rigging.rig import FP_NAMES, JOINT_NAMES
from rigging.skinning import skin
from rigging.geometry import vertex_normals
from shaders.renderer import RigRenderer, vertex_face_csr
from tests.conftest_gl import gl_ctx, random_rig, random_transforms, rotation  # noqa: F401 - fixture

pytestmark = pytest.mark.gl


@pytest.fixture(scope="module")
def renderer(gl_ctx):  # noqa: F811
    r = RigRenderer(gl_ctx)
    yield r
    r.release()


def _slow_vertex_normals(vertices, faces):
    """The explicit loop the vectorised reference must equal."""
    normals = np.zeros_like(vertices)
    for a, b, c in faces:
        n = np.cross(vertices[b] - vertices[a], vertices[c] - vertices[a])
        normals[a] += n
        normals[b] += n
        normals[c] += n
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def test_cpu_normals_reference_equals_explicit_loop():
    rig = random_rig(3, subdivisions=1)
    moved = skin(rig.vertices, rig.joints, rig.weights, random_transforms(4))
    np.testing.assert_allclose(vertex_normals(moved, rig.faces), _slow_vertex_normals(moved, rig.faces), atol=1e-12)


def test_csr_lists_each_vertex_triangles():
    rig = random_rig(0, subdivisions=1)
    offsets, face_ids = vertex_face_csr(rig.faces, len(rig.vertices))
    for v in (0, 7, len(rig.vertices) - 1):
        expected = np.flatnonzero((rig.faces == v).any(axis=1))
        assert sorted(face_ids[offsets[v]:offsets[v + 1]]) == expected.tolist()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_transform_feedback_equals_cpu_skinning(renderer, seed):
    rig = random_rig(seed, local=False)
    transforms = random_transforms(100 + seed)
    renderer.upload(rig)
    renderer.set_transforms(transforms)
    gpu = renderer.skinned_positions()
    cpu = skin(rig.vertices, rig.joints, rig.weights, transforms)
    scale = np.abs(cpu).max()
    assert np.abs(gpu - cpu).max() <= 1e-5 * scale
    # The deformation is large, so the check is not passed by the rest pose.
    assert np.abs(cpu - rig.vertices).max() > 0.1 * scale


def test_gpu_normals_follow_the_deformation(renderer):
    rig = random_rig(5)
    transforms = random_transforms(6, scale=0.15)
    renderer.upload(rig)
    renderer.set_transforms(transforms)
    expected = vertex_normals(skin(rig.vertices, rig.joints, rig.weights, transforms), rig.faces)
    gpu = renderer.skinned_normals()
    assert np.abs(gpu - expected).max() < 1e-4
    rest = vertex_normals(rig.vertices, rig.faces)
    assert np.abs(rest - expected).max() > 0.1  # the rest normals would fail this test


def test_identity_gives_exactly_the_rest_pose(renderer):
    rig = random_rig(7)
    renderer.upload(rig)
    renderer.set_transforms(np.tile(np.eye(4), (len(JOINT_NAMES), 1, 1)))
    np.testing.assert_array_equal(renderer.skinned_positions(), rig.vertices.astype(np.float32))


def test_identical_rigid_transforms_move_mesh_and_normals_rigidly(renderer):
    rig = random_rig(8, local=False)
    r = rotation([0.3, -1.0, 0.5], 0.7)
    t = np.array([0.4, -0.2, 1.5])
    rigid = np.eye(4)
    rigid[:3, :3], rigid[:3, 3] = r, t
    renderer.upload(rig)
    rest_normals = renderer.skinned_normals()
    renderer.set_transforms(np.tile(rigid, (len(JOINT_NAMES), 1, 1)))
    np.testing.assert_allclose(renderer.skinned_positions(), rig.vertices @ r.T + t, atol=1e-5)
    np.testing.assert_allclose(renderer.skinned_normals(), rest_normals @ r.T, atol=1e-5)


def test_fp_positions_move_with_their_joint(renderer):
    rig = random_rig(9)
    renderer.upload(rig)
    offsets = {"nose_tip": [0.0, 0.1, 0.2], "chin": [-0.3, 0.0, 0.0]}
    renderer.set_transforms(rig.fp_offsets_to_transforms(offsets))
    moved = renderer.fp_positions
    k = FP_NAMES.index("nose_tip")
    np.testing.assert_allclose(moved[k], rig.fp_positions[k] + [0.0, 0.1, 0.2])
    untouched = [i for i, name in enumerate(FP_NAMES) if name not in offsets]
    np.testing.assert_array_equal(moved[untouched], rig.fp_positions[untouched])


def test_bad_transforms_are_refused(renderer):
    rig = random_rig(0)
    renderer.upload(rig)
    with pytest.raises(ValueError, match=r"\(J, 4, 4\)"):
        renderer.set_transforms(np.eye(4))
    with pytest.raises(ValueError, match="uses joint 30"):
        renderer.set_transforms(np.tile(np.eye(4), (5, 1, 1)))
    with pytest.raises(ValueError, match=r"positions must be"):
        renderer.set_skinned_positions(np.zeros((3, 3)))


def test_cpu_positions_bypass_gpu_skinning(renderer):
    rig = random_rig(10)
    transforms = random_transforms(11, scale=0.1)
    renderer.upload(rig)
    cpu = skin(rig.vertices, rig.joints, rig.weights, transforms)
    renderer.set_skinned_positions(cpu)
    np.testing.assert_allclose(renderer.skinned_positions(), cpu, atol=1e-6)
    np.testing.assert_allclose(renderer.skinned_normals(), vertex_normals(cpu, rig.faces), atol=1e-4)
