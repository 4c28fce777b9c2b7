"""CPU linear blend skinning: properties and a fast-versus-explicit check."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rigging.rig import JOINT_NAMES, fp_offsets_to_transforms
from rigging.skinning import skin, skin_dense, skin_rig
from tests.conftest import make_small_rig


def _random_transforms(rng, count):
    t = np.tile(np.eye(4), (count, 1, 1))
    t[:, :3, :3] = Rotation.random(count, random_state=rng.integers(1 << 31)).as_matrix()
    t[:, :3, 3] = rng.normal(size=(count, 3))
    return t


def _explicit(vertices, joints, weights, transforms):
    out = np.zeros_like(vertices)
    for v in range(len(vertices)):
        acc = np.zeros(4)
        h = np.append(vertices[v], 1.0)
        for j, w in zip(joints[v], weights[v]):
            acc += w * (transforms[j] @ h)
        out[v] = acc[:3]
    return out


def test_identity_transforms_keep_rest_pose(small_rig):
    posed = skin_rig(small_rig, np.tile(np.eye(4), (len(JOINT_NAMES), 1, 1)))
    np.testing.assert_allclose(posed, small_rig.vertices, atol=1e-12)


def test_same_rigid_transform_on_every_joint_moves_rigidly(small_rig):
    rng = np.random.default_rng(3)
    t = _random_transforms(rng, 1)[0]
    posed = skin_rig(small_rig, np.repeat(t[None], len(JOINT_NAMES), axis=0))
    expected = small_rig.vertices @ t[:3, :3].T + t[:3, 3]
    np.testing.assert_allclose(posed, expected, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fast_equals_explicit(seed):
    rig = make_small_rig(seed)
    rng = np.random.default_rng(seed + 10)
    t = _random_transforms(rng, len(JOINT_NAMES))
    np.testing.assert_allclose(skin_rig(rig, t), _explicit(rig.vertices, rig.joints, rig.weights, t), atol=1e-12)


def test_translation_only_matches_dense_path(small_rig):
    rng = np.random.default_rng(5)
    offsets = rng.normal(scale=0.01, size=(30, 3))
    via_transforms = skin_rig(small_rig, fp_offsets_to_transforms(offsets))
    via_dense = skin_dense(small_rig.vertices, small_rig.dense_weights(), np.vstack([np.zeros(3), offsets]))
    np.testing.assert_allclose(via_transforms, via_dense, atol=1e-12)


def test_one_fp_moves_only_its_vertices(small_rig):
    dense = small_rig.dense_weights()
    posed = skin_rig(small_rig, fp_offsets_to_transforms({"chin": [0.0, 0.0, 0.01]}))
    moved = np.linalg.norm(posed - small_rig.vertices, axis=1)
    np.testing.assert_allclose(moved, 0.01 * dense[:, 1 + 27], atol=1e-12)


def test_bad_shapes_raise():
    v = np.zeros((4, 3))
    with pytest.raises(ValueError, match="transforms must be"):
        skin(v, np.zeros((4, 2), int), np.ones((4, 2)) / 2, np.eye(4))
    with pytest.raises(ValueError, match="joint indices"):
        skin(v, np.full((4, 2), 5), np.ones((4, 2)) / 2, np.tile(np.eye(4), (3, 1, 1)))
    with pytest.raises(ValueError, match="unknown feature point 'nose'"):
        fp_offsets_to_transforms({"nose": [0, 0, 0]})
