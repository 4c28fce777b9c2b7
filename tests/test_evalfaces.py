"""The evaluation faces: their ground truth must survive every remesh, crop, rescale and move."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from rigging.rig import FP_NAMES, JOINT_NAMES, fp_index
from tools import makehuman, remesh

pytestmark = pytest.mark.skipif(
    not makehuman.available(),
    reason="MakeHuman data wheel (anny==0.6.2) not cached; run `python -m tools.makehuman` once",
)

from tools import evalfaces  # noqa: E402  (imports rigging; fine without the wheel)

SEED = 11


@pytest.fixture(scope="module")
def reference():
    return evalfaces.default_reference()


@pytest.fixture(scope="module")
def face(reference):
    return evalfaces.make_face(SEED, reference, units=evalfaces.FIXTURE_UNITS)


VARIANTS = (
    "decimated_2k/m", "decimated_2k/mm_shifted", "retessellated/cm_moved", "face_crop/mm_moved",
    "face_mask/m", "base/cm_rotated", "subdivided_100k/m", "shoulders/mm_moved",
    "scan_holes/mm_moved", "split/cm_rotated", "mixed_winding/m",
)


@pytest.fixture(scope="module")
def variants(face):
    return {v.variant: v for v in evalfaces.make_variants(face, seed=SEED, variants=VARIANTS)}


def _displacements(f):
    """Per unit, the (n, 3) displacement mapped back to reference metres (rotation and scale undone)."""
    a = f.transform[:3, :3]
    return {u: np.linalg.solve(a, (e - f.vertices).T).T for u, e in f.expressions.items()}


# --- the base face ---------------------------------------------------------------------------


def test_base_face_shapes_and_name(face, reference):
    n = len(reference.vertices)
    assert face.name == f"seed{SEED}/base/m"
    assert face.vertices.shape == (n, 3) and face.vertices.dtype == np.float64
    np.testing.assert_array_equal(face.faces, reference.faces)
    assert face.fp_true.shape == (30, 3)
    assert face.weights_true.shape == (n, len(JOINT_NAMES))
    assert set(face.expressions) == set(evalfaces.FIXTURE_UNITS)
    assert all(e.shape == (n, 3) for e in face.expressions.values())
    assert all(o.shape == (30, 3) for o in face.fp_expression_offsets.values())
    np.testing.assert_array_equal(face.transform, np.eye(4))


def test_fp_true_is_the_anchor_on_the_morphed_mesh(face, reference):
    # Slow explicit evaluation, FP by FP.
    for i in range(len(FP_NAMES)):
        tri = reference.faces[reference.fp_triangles[i]]
        expected = sum(reference.fp_barycentric[i, k] * face.vertices[tri[k]] for k in range(3))
        np.testing.assert_allclose(face.fp_true[i], expected, atol=1e-12)
    iod = np.linalg.norm(face.fp_true[fp_index("eye_outer_l")] - face.fp_true[fp_index("eye_outer_r")])
    assert face.iod_true == pytest.approx(iod)
    # A human IOD (outer canthi), in metres.
    assert 0.06 < face.iod_true < 0.12


def test_zero_shape_strength_gives_the_reference(reference):
    f = evalfaces.make_face(SEED, reference, shape_strength=0.0, units=("mouth-open",))
    # The rig file stores float32: agreement to its precision.
    np.testing.assert_allclose(f.vertices, reference.vertices, atol=1e-6)
    np.testing.assert_allclose(f.fp_true, reference.fp_positions, atol=1e-6)
    np.testing.assert_allclose(f.weights_true, reference.dense_weights(), atol=1e-6)


def test_expression_offsets_are_anchor_displacements(face, reference):
    for unit, moved in face.expressions.items():
        fp_moved = np.einsum("fk,fkd->fd", reference.fp_barycentric, moved[reference.faces[reference.fp_triangles]])
        np.testing.assert_allclose(face.fp_expression_offsets[unit], fp_moved - face.fp_true, atol=1e-12)
    # The units really move the face: mouth-open drops the lower lip by centimetres.
    drop = -face.fp_expression_offsets["mouth-open"][fp_index("lip_lower_mid"), 1]
    assert 0.005 < drop < 0.05


def test_same_seed_same_face_and_variants(face, reference):
    again = evalfaces.make_face(SEED, reference, units=evalfaces.FIXTURE_UNITS)
    np.testing.assert_array_equal(again.vertices, face.vertices)
    np.testing.assert_array_equal(again.fp_true, face.fp_true)
    for u in face.expressions:
        np.testing.assert_array_equal(again.expressions[u], face.expressions[u])
    a = evalfaces.make_variants(face, seed=3, variants=["decimated_2k/mm_moved"])[0]
    b = evalfaces.make_variants(again, seed=3, variants=["decimated_2k/mm_moved"])[0]
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.transform, b.transform)


def test_different_seeds_different_faces(face, reference):
    other = evalfaces.make_face(SEED + 1, reference, units=())
    # Mean vertex distance of a few millimetres at least; the IODs differ too.
    assert np.linalg.norm(other.vertices - face.vertices, axis=1).mean() > 0.002
    assert abs(other.iod_true - face.iod_true) > 1e-4
    placed = [evalfaces.make_variants(face, seed=s, variants=["base/mm_moved"])[0].transform for s in (1, 2)]
    assert not np.allclose(placed[0], placed[1])


def test_age_sets_makehumans_age_macros(face, reference):
    """``age``: MakeHuman's age slider; the rest of the face (its sliders, ethnicity, gender) is the
    seed's. A 1-year-old's face is smaller, its eyes further apart for its size (IOD over the
    brow-to-chin height)."""
    macros = evalfaces.age_macros
    assert macros(0.0) == {"baby": 1.0, "child": 0.0} and macros(0.5) == {"young": 1.0, "old": 0.0}
    assert macros(0.34375) == pytest.approx({"child": 0.5, "young": 0.5})
    with pytest.raises(ValueError, match="age slider"):
        macros(1.5)
    adult = evalfaces.make_face(SEED, reference, units=(), age=0.5)
    baby = evalfaces.make_face(SEED, reference, units=(), age=0.0)
    assert set(k for k in baby.shape_weights if "-baby" not in k) == set(
        k for k in adult.shape_weights if "-young" not in k)
    def sliders(f):
        return {k: w for k, w in f.shape_weights.items() if "macrodetails" not in k}

    assert sliders(adult) == sliders(baby) == sliders(face)  # the seed's own random-age face's

    def height(f):
        return f.fp_true[fp_index("brow_mid_l"), 1] - f.fp_true[fp_index("chin"), 1]

    assert baby.iod_true < 0.85 * adult.iod_true
    assert baby.iod_true / height(baby) > 1.1 * adult.iod_true / height(adult)


# --- variants ----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", VARIANTS)
def test_fp_true_maps_back_to_the_base(variants, face, name):
    v = variants[name]
    assert v.name == f"seed{SEED}/{name}"
    np.testing.assert_allclose(v.to_reference_frame(v.fp_true), face.fp_true, atol=1e-9)


@pytest.mark.parametrize("name", VARIANTS)
def test_iod_scales_with_units(variants, face, name):
    v = variants[name]
    unit = v.frame_variant.split("_")[0]
    assert v.units_scale == pytest.approx(evalfaces.UNITS[unit])
    assert v.iod_true == pytest.approx(face.iod_true * evalfaces.UNITS[unit], rel=1e-12)


@pytest.mark.parametrize("name", VARIANTS)
def test_weights_are_convex(variants, name):
    w = variants[name].weights_true
    assert w.shape == (len(variants[name].vertices), 31)
    assert w.min() >= 0
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("name", VARIANTS)
def test_fp_offsets_follow_the_frame(variants, face, name):
    v = variants[name]
    a = v.transform[:3, :3]
    for u, off in face.fp_expression_offsets.items():
        np.testing.assert_allclose(v.fp_expression_offsets[u], off @ a.T, atol=1e-9 * v.units_scale)


@pytest.mark.parametrize("name", ["decimated_2k/mm_shifted", "retessellated/cm_moved"])
def test_remeshed_truth_is_the_interpolation_at_the_closest_point(variants, face, name):
    """Independent check with trimesh's closest point and barycentric coordinates."""
    v = variants[name]
    base = trimesh.Trimesh(face.vertices, face.faces, process=False)
    pts = v.to_reference_frame(v.vertices)
    closest, _, tri = trimesh.proximity.closest_point(base, pts)
    bary = trimesh.triangles.points_to_barycentric(base.triangles[tri], closest)
    corners = face.faces[tri]
    # Our source points are the exact closest points: never further than trimesh's (its search is
    # approximate), and the same points almost everywhere.
    ours = v.source @ face.vertices
    assert (np.linalg.norm(pts - ours, axis=1) <= np.linalg.norm(pts - closest, axis=1) + 1e-12).all()
    same = np.linalg.norm(ours - closest, axis=1) < 1e-7
    assert same.mean() > 0.85
    for u, d in _displacements(v).items():
        base_d = face.expressions[u] - face.vertices
        expected = np.einsum("ik,ikd->id", bary, base_d[corners])
        np.testing.assert_allclose(d[same], expected[same], atol=1e-9)
    expected_w = np.einsum("ik,ikj->ij", bary, face.weights_true[corners])
    np.testing.assert_allclose(v.weights_true[same], expected_w[same], atol=1e-9)


@pytest.mark.parametrize("name", ["base", "decimated_2k/mm_shifted", "face_mask/m"])
def test_lip_gap_is_the_distance_to_the_other_lip(variants, face, name):
    """lip_gap: on lip vertices only, the distance (over the IOD) to the base face's other lip,
    checked against a brute-force closest vertex of that lip (an upper bound of the distance)."""
    f = face if name == "base" else variants[name]
    upper, lower = evalfaces.lip_sets(f.weights_true)
    gap = f.lip_gap
    assert upper.sum() > 20 and lower.sum() > 20
    assert np.isinf(gap[~(upper | lower)]).all() and np.isfinite(gap[upper | lower]).all()
    b_up, b_lo = evalfaces.lip_sets(face.weights_true)
    v = f.to_reference_frame(f.vertices)
    for mine, other in ((upper, b_lo), (lower, b_up)):
        near_vertex = cKDTree(face.vertices[other]).query(v[mine])[0] / face.iod_true
        assert (gap[mine] <= near_vertex + 1e-9).all()
        assert np.median(near_vertex - gap[mine]) < 0.02  # and not much below it
    # The lips touch along the closed mouth: some vertices are within a millimetre of the other lip.
    assert (gap < 0.01).sum() >= 5


def test_decimated_has_about_2k_triangles(variants):
    assert 1800 <= len(variants["decimated_2k/m"].faces) <= 2100


def test_subdivided_is_exact_and_about_100k(variants, face):
    v = variants["subdivided_100k/m"]
    assert 90_000 <= len(v.faces) <= 140_000
    # Every vertex on the base surface: its source point is itself.
    np.testing.assert_allclose(v.source @ face.vertices, v.vertices, atol=1e-12)
    _, _, _, dist = remesh.closest_point_on_mesh(face.vertices, face.faces, v.vertices[::50])
    assert dist.max() < 1e-12
    mesh = trimesh.Trimesh(v.vertices, v.faces, process=False)
    assert mesh.is_winding_consistent
    assert mesh.area == pytest.approx(trimesh.Trimesh(face.vertices, face.faces, process=False).area, rel=0.01)


def test_retessellated_is_a_new_triangulation_on_the_surface(variants, face):
    v = variants["retessellated/cm_moved"]
    pts = v.to_reference_frame(v.vertices)
    _, _, _, dist = remesh.closest_point_on_mesh(face.vertices, face.faces, pts)
    assert dist.max() < 1e-9
    nearest, _ = cKDTree(face.vertices).query(pts)
    # Hardly any vertex is a base vertex; the triangle count stays about the base's.
    assert (nearest < 1e-6).mean() < 0.05
    assert abs(len(v.faces) - len(face.faces)) < 0.05 * len(face.faces)


@pytest.mark.parametrize("name,radius", [("face_mask/m", evalfaces.MASK_RADIUS_IOD),
                                         ("face_crop/mm_moved", evalfaces.CROP_RADIUS_IOD)])
def test_crops_keep_vertices_near_the_fps(variants, face, name, radius):
    v = variants[name]
    pts = v.to_reference_frame(v.vertices)
    d = np.linalg.norm(pts[:, None] - face.fp_true[None], axis=2).min(axis=1)
    assert d.max() < radius * face.iod_true
    assert len(v.vertices) < len(face.vertices)
    # Same vertices as the base: the weights are the base's at those vertices.
    kept = v.source.indices
    np.testing.assert_allclose(v.weights_true, face.weights_true[kept], atol=1e-12)
    np.testing.assert_allclose(pts, face.vertices[kept], atol=1e-9)


def test_shoulders_extend_the_head_with_root_weights(variants, face):
    v = variants["shoulders/mm_moved"]
    n = len(face.vertices)
    assert len(v.vertices) > n + 300
    pts = v.to_reference_frame(v.vertices)
    np.testing.assert_allclose(pts[:n], face.vertices, atol=1e-9)
    # Below the neck cut: all weight on the root joint, no source on the base face.
    np.testing.assert_array_equal(v.weights_true[n:, 0], 1.0)
    assert v.source[n:].nnz == 0
    np.testing.assert_array_equal(v.hm08_ids[:n], face.hm08_ids)
    # The extra vertices' expression displacement is hm08's own (mm here).
    unit = "mouth-open"
    path = next(p for p in makehuman.expression_units(face.ethnicity) if p.endswith(f"/{unit}.target.gz"))
    d_true = makehuman.target_displacement(path, len(makehuman.base_mesh().vertices))[v.hm08_ids[n:]] * 0.1
    np.testing.assert_allclose(_displacements(v)[unit][n:], d_true, atol=1e-9)
    # One piece, no cracks at the seam: no edge longer than the head's longest.
    mesh = trimesh.Trimesh(pts, v.faces, process=False)
    head = trimesh.Trimesh(face.vertices, face.faces, process=False)
    assert len(mesh.split(only_watertight=False)) == 1
    assert mesh.edges_unique_length.max() < 2 * head.edges_unique_length.max()


def test_rotations_stay_within_ten_degrees(variants):
    a = variants["retessellated/cm_moved"].transform[:3, :3] / 100.0
    np.testing.assert_allclose(a @ a.T, np.eye(3), atol=1e-12)
    angle = np.degrees(np.arccos((np.trace(a) - 1) / 2))
    assert 0 < angle <= np.hypot(evalfaces.MAX_ROTATION_DEG, evalfaces.MAX_ROTATION_DEG)


def test_bad_variant_names_raise():
    with pytest.raises(ValueError, match="mesh/frame"):
        evalfaces.parse_variant("decimated_2k")
    with pytest.raises(ValueError, match="mesh/frame"):
        evalfaces.parse_variant("decimated/km")


def test_make_variants_needs_a_base_face(variants):
    with pytest.raises(ValueError, match="base face"):
        evalfaces.make_variants(variants["face_mask/m"], seed=0, variants=["decimated_2k/m"])


def test_fixture_set_is_small_and_deterministic(reference):
    a = evalfaces.fixture_faces((0,), reference=reference)
    assert [f.name for f in a] == [f"seed0/{v}" for v in evalfaces.FIXTURE_VARIANTS]
    b = evalfaces.fixture_faces((0,), reference=reference)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.vertices, y.vertices)


# --- remesh helpers ----------------------------------------------------------------------------


def test_closest_point_matches_brute_force():
    rng = np.random.default_rng(0)
    mesh = trimesh.creation.icosphere(subdivisions=2)
    v = mesh.vertices * rng.uniform(0.5, 1.5, size=(len(mesh.vertices), 1))  # bumpy, uneven triangles
    f = np.asarray(mesh.faces)
    pts = rng.normal(size=(300, 3)) * 1.2
    cp, tri, bary, dist = remesh.closest_point_on_mesh(v, f, pts)
    # Slow explicit search: every point against every triangle.
    for i in range(len(pts)):
        p = np.repeat(pts[i:i + 1], len(f), axis=0)
        c, _ = remesh.closest_point_on_triangles(p, v[f[:, 0]], v[f[:, 1]], v[f[:, 2]])
        assert dist[i] == pytest.approx(np.linalg.norm(c - p, axis=1).min(), abs=1e-12)
    np.testing.assert_allclose(np.einsum("ik,ikd->id", bary, v[f[tri]]), cp, atol=1e-12)


def test_sqrt3_split_keeps_the_surface_points():
    mesh = trimesh.creation.icosphere(subdivisions=1)
    v, f, src = remesh.split_sqrt3(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    assert len(f) == 3 * len(mesh.faces)
    np.testing.assert_allclose(src @ mesh.vertices, v)
    out = trimesh.Trimesh(v, f, process=False)
    assert out.is_watertight and out.is_winding_consistent
    assert out.volume > 0


def test_standin_reference_drives_the_same_generator():
    ref = evalfaces.standin_reference()
    assert ref.vertex_ids.shape == (len(ref.vertices),)
    np.testing.assert_allclose(ref.weights.sum(axis=1), 1.0, atol=1e-12)
    f = evalfaces.make_face(SEED, ref, units=("mouth-open",))
    assert f.vertices.shape == ref.vertices.shape
    # The stand-in's rough FP locations still give a human IOD.
    assert 0.06 < f.iod_true < 0.12


def test_scan_holes_split_and_mixed_winding_keep_the_base_surface(variants, face):
    """The mended-input variants: the base's vertices and truth, its triangles thinned, split into a
    soup or turned, by the shares the module names."""
    n, m = len(face.vertices), len(face.faces)
    holes = variants["scan_holes/mm_moved"]
    np.testing.assert_allclose(holes.to_reference_frame(holes.vertices), face.vertices, atol=1e-9)
    np.testing.assert_allclose(holes.weights_true, face.weights_true, atol=1e-12)
    lost = 1 - len(holes.faces) / m
    assert abs(lost - evalfaces.SCAN_HOLES_SHARE) < 0.015
    base_tris = {tuple(t) for t in face.faces.tolist()}
    assert all(tuple(t) in base_tris for t in holes.faces.tolist())
    soup = variants["split/cm_rotated"]
    assert len(soup.vertices) == 3 * m and np.array_equal(soup.faces.ravel(), np.arange(3 * m))
    corners = face.faces.ravel()
    np.testing.assert_allclose(soup.to_reference_frame(soup.vertices), face.vertices[corners], atol=1e-9)
    np.testing.assert_allclose(soup.weights_true, face.weights_true[corners], atol=1e-12)
    mixed = variants["mixed_winding/m"]
    turned = ~(mixed.faces == face.faces).all(1)
    assert (mixed.faces[turned] == face.faces[turned][:, ::-1]).all()
    assert abs(turned.mean() - evalfaces.MIXED_WINDING_SHARE) < 0.03
    assert len(mixed.vertices) == n
