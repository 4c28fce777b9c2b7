"""The built-in reference rig: invariants, and how well it reproduces MakeHuman's expression units."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from rigging.rig import FP_NAMES, JOINT_NAMES, MAX_INFLUENCES, fp_index
from rigging.reference import load_reference
from tools import makehuman as mh


@pytest.fixture(scope="module")
def ref():
    return load_reference()


def test_shape_and_units(ref):
    assert len(ref.vertices) == 4244 and len(ref.faces) == 8440
    assert ref.fp_positions.shape == (30, 3)
    # metres: an adult IOD (outer canthi) is 8-10 cm
    assert 0.08 < ref.iod < 0.10
    assert ref.extras["credit"].startswith("Reference face: MakeHuman")


def test_fps_on_the_surface(ref):
    mesh = trimesh.Trimesh(ref.vertices, ref.faces, process=False)
    _, dist, _ = trimesh.proximity.closest_point(mesh, ref.fp_positions)
    assert dist.max() < 1e-6
    anchored = np.einsum("fk,fkd->fd", ref.fp_barycentric, ref.vertices[ref.faces[ref.fp_triangles]])
    np.testing.assert_allclose(anchored, ref.fp_positions, atol=1e-7)


def test_fp_layout_is_a_face(ref):
    p = {n: ref.fp_positions[fp_index(n)] for n in FP_NAMES}
    # left is +X, up is +Y, the face looks toward +Z
    assert p["eye_outer_l"][0] > p["eye_inner_l"][0] > 0 > p["eye_inner_r"][0] > p["eye_outer_r"][0]
    assert p["brow_mid_l"][1] > p["eyelid_upper_l"][1] > p["eyelid_lower_l"][1] > p["nose_tip"][1]
    assert p["nose_tip"][1] > p["lip_upper_mid"][1] > p["lip_lower_mid"][1] > p["chin"][1]
    assert p["nose_tip"][2] == max(q[2] for q in p.values())
    assert p["mouth_corner_l"][0] > p["lip_upper_l"][0] > 0
    # hm08 is symmetric: every _l FP mirrors its _r twin
    for n in FP_NAMES:
        if n.endswith("_l"):
            np.testing.assert_allclose(p[n] * [-1, 1, 1], p[n[:-2] + "_r"], atol=2e-4)


def test_weights_valid(ref):
    assert ref.joints.shape == (len(ref.vertices), MAX_INFLUENCES)
    assert ref.weights.min() >= 0
    np.testing.assert_allclose(ref.weights.sum(1), 1.0, atol=1e-9)
    assert ref.joints.min() >= 0 and ref.joints.max() < len(JOINT_NAMES)
    dense = ref.dense_weights()
    # every vertex has influences summing to 1 (above); every skin vertex of the face (within a
    # seventh of an IOD of an FP, facing forward) is influenced by some FP
    mesh = trimesh.Trimesh(ref.vertices, ref.faces, process=False)
    d = np.linalg.norm(ref.vertices[:, None] - ref.fp_positions[None], axis=2).min(1)
    near = (d < 0.15 * ref.iod) & (mesh.vertex_normals[:, 2] > 0.3)
    assert near.sum() > 400
    assert (dense[near, 1:].sum(1) > 0.01).all()
    # the back of the head follows the head joint only
    back = ref.vertices[:, 2] < ref.head_position[2] - 0.03
    assert back.sum() > 200
    np.testing.assert_allclose(dense[back, 0], 1.0, atol=1e-6)
    # every FP drives something
    assert (dense[:, 1:].max(0) > 0.2).all()


@pytest.mark.skipif(not mh.available(), reason="MakeHuman wheel not cached (python -m tools.makehuman)")
def test_reproduces_expression_units(ref):
    """Share of motion wrong (METRICS.md) over MakeHuman's caucasian expression units."""
    from tools.build_reference import expression_units, fp_displacements, unit_table

    names, disp = expression_units(ref.vertex_ids, len(mh.base_mesh().vertices), ethnicities=("caucasian",))
    fp_disp = fp_displacements(disp, ref.faces, ref.fp_triangles, ref.fp_barycentric)
    table = unit_table(ref.dense_weights(), disp, fp_disp, ref.iod)
    # measured 0.326 median when built; no rig at all scores 1.0
    assert np.median(table[:, 0]) < 0.36
    assert np.median(table[:, 1]) < 0.035
    mouth_open = names.index("caucasian/mouth-open")
    assert table[mouth_open, 0] < 0.35


# --------------------------------------------------------------------------- registration template

def test_registration_template_is_the_reference_on_the_default_human(ref):
    """Same triangles, FP anchors and weights; the vertices are MakeHuman's default human, and the
    FPs sit on the template at their anchors."""
    from rigging.reference import registration_rig

    t = registration_rig(ref)
    assert t is not ref and registration_rig(load_reference()) is t  # one shared object
    np.testing.assert_array_equal(t.faces, ref.faces)
    np.testing.assert_array_equal(t.fp_triangles, ref.fp_triangles)
    np.testing.assert_array_equal(t.joints, ref.joints)
    np.testing.assert_array_equal(t.weights, ref.weights)
    anchored = np.einsum("fk,fkd->fd", t.fp_barycentric, t.vertices[t.faces[t.fp_triangles]])
    np.testing.assert_allclose(t.fp_positions, anchored, atol=1e-12)
    moved = np.linalg.norm(t.vertices - ref.vertices, axis=1) / ref.iod
    assert 0.05 < np.median(moved) < 0.2 and moved.max() < 0.4  # a real morph, not a new face
    # Any other reference is registered as it is.
    other = load_reference()
    other.vertices = other.vertices * 1.1
    assert registration_rig(other) is other


def test_reference_read_back_from_a_rig_file_still_gets_the_template(ref, tmp_path):
    from rigging.reference import registration_rig
    from rigging.rigfile import read_rig, write_rig

    path = tmp_path / "ref.glb"
    write_rig(ref, path)
    assert registration_rig(read_rig(path)) is registration_rig(ref)


def test_shipped_template_is_what_the_builder_makes():
    from tools import makehuman

    if not makehuman.available():
        pytest.skip("MakeHuman wheel not cached")
    from rigging.reference import registration_rig
    from tools.build_template import build

    t = build()
    np.testing.assert_allclose(registration_rig(load_reference()).vertices, t["vertices"], atol=1e-7)
