"""The fast geometry and face-search kernels against slow explicit versions kept here."""
from __future__ import annotations

import numpy as np
import trimesh

from rigging.frame import _MaskedNCC, template_fft
from rigging.geometry import (SurfaceLocator, closest_point_on_triangles, unique_edges, used_vertices,
                              vertex_normals)


def test_closest_point_on_triangles_matches_trimesh():
    rng = np.random.default_rng(3)
    tri = rng.normal(size=(3000, 3, 3))
    p = rng.normal(size=(3000, 3)) * 2.0
    cl, bary = closest_point_on_triangles(p, tri[:, 0], tri[:, 1], tri[:, 2])
    expected = trimesh.triangles.closest_point(tri, p)
    assert np.abs(cl - expected).max() < 1e-9
    assert np.abs(bary.sum(1) - 1.0).max() < 1e-9
    assert bary.min() > -1e-9


def test_closest_point_degenerate_triangle_is_finite():
    a = np.zeros((1, 3))
    cl, bary = closest_point_on_triangles(np.ones((1, 3)), a, a, a)
    assert np.allclose(cl, 0.0) and np.all(np.isfinite(bary))


def test_surface_locator_matches_trimesh_on_a_sphere():
    mesh = trimesh.creation.icosphere(subdivisions=4)
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(2000, 3))
    pts *= rng.uniform(0.5, 1.5, (2000, 1)) / np.linalg.norm(pts, axis=1, keepdims=True)
    cl, tri, bary, dist = SurfaceLocator(mesh.vertices, mesh.faces).query(pts)
    expected, d_expected, _ = trimesh.proximity.closest_point(mesh, pts)
    assert np.abs(dist - d_expected).max() < 1e-7  # trimesh's own tolerance
    assert np.linalg.norm(cl - expected, axis=1).max() < 0.1  # the same point, or an equally near one
    assert bary.min() >= 0.0
    corners = mesh.vertices[mesh.faces[tri]]
    assert np.abs((bary[:, :, None] * corners).sum(1) - cl).max() < 1e-12


def test_vertex_normals_match_explicit_sum():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    v, f = mesh.vertices, mesh.faces
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    slow = np.zeros_like(v)
    for k in range(3):
        np.add.at(slow, f[:, k], fn)
    slow /= np.linalg.norm(slow, axis=1, keepdims=True)
    assert np.abs(vertex_normals(v, f) - slow).max() < 1e-12


def test_unique_edges_and_used_vertices_match_numpy_unique():
    rng = np.random.default_rng(1)
    f = rng.integers(0, 50, size=(400, 3))
    e = np.vstack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e.sort(1)
    u, inv, cnt = np.unique(e, axis=0, return_inverse=True, return_counts=True)
    u2, inv2, cnt2 = unique_edges(f)
    assert np.array_equal(u, u2) and np.array_equal(inv.ravel(), inv2) and np.array_equal(cnt, cnt2)
    assert np.array_equal(used_vertices(f, 60), np.unique(f))


def _slow_masked_ncc(img, imask, tmpl, tmask, i, j):
    """NCC over the pixels both masks keep, template centre (h // 2, w // 2 after the flip) at (i, j)."""
    th, tw = tmask.shape
    oi, oj = th - 1 - th // 2, tw - 1 - tw // 2
    a, b = [], []
    for p in range(th):
        for q in range(tw):
            y, x = i + p - oi, j + q - oj
            if 0 <= y < img.shape[0] and 0 <= x < img.shape[1] and imask[y, x] and tmask[p, q]:
                a.append(img[y, x])
                b.append(tmpl[p, q])
    a, b = np.array(a), np.array(b)
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum())), len(a)


def test_masked_ncc_matches_explicit_sums():
    rng = np.random.default_rng(2)
    img = rng.normal(size=(20, 23))
    imask = rng.random((20, 23)) > 0.2
    for shape in ((7, 5), (8, 6), (30, 9)):
        tmpl = rng.normal(size=shape)
        tmask = rng.random(shape) > 0.1
        engine = _MaskedNCC([img], imask)
        ncc, n = engine.scores(template_fft([tmpl], tmask, engine.fft_shape(shape)))
        for i, j in ((0, 0), (10, 11), (19, 22), (5, 17)):
            expected, count = _slow_masked_ncc(img, imask, tmpl, tmask, i, j)
            assert round(n[i, j]) == count
            assert abs(ncc[i, j] - expected) < 1e-6


def test_masked_ncc_of_a_flat_channel_is_zero_not_round_off():
    """A channel with no variance under the template (here a gently waved plane's gradient along
    its crest, turned 60 degrees) scores 0, and no score leaves [-1, 1]: the face search scored this
    plane 1.2e11 before (float32 round-off over round-off), and took it for a face."""
    from scipy.spatial import Delaunay

    from rigging.frame import locate_face
    from rigging.pipeline import IMAGE_SIZE, _ref_cache, default_reference, registration_rig

    g = np.stack(np.meshgrid(np.linspace(-1, 1, 80), np.linspace(-1, 1, 80)), -1).reshape(-1, 2)
    v = np.c_[g, 0.05 * np.sin(3 * g[:, 0])]
    c, s = np.cos(np.radians(60)), np.sin(np.radians(60))
    v = v @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]]).T
    template = _ref_cache(registration_rig(default_reference()), None, IMAGE_SIZE).template
    loc = locate_face(template, v, Delaunay(g).simplices)
    scores = [sc for sc, _ in loc.candidates]
    assert max(scores) <= 1.0 and loc.score < 0.8


def test_frame_quantile_is_numpys():
    from rigging.frame import _quantile

    rng = np.random.default_rng(5)
    for it in range(3000):
        n = int(rng.integers(1, 700))
        x = rng.exponential(size=n) ** rng.uniform(0.5, 3.0)
        if it % 3 == 0:
            x = np.round(x, 2)  # ties
        q = (0.8, 0.5, 0.0, 1.0, float(rng.uniform()))[it % 5]
        assert _quantile(x, q) == float(np.quantile(x, q))


def test_axis_scales_recover_a_face_of_other_proportions():
    """The reference face narrowed, lengthened and pitched 4 degrees: the frame's per-axis fit
    finds the scales back (within 2 %) and the pitch; on the reference as it is, scales of 1."""
    from rigging.frame import fit_axis_scales, rotation_angle_deg
    from rigging.geometry import used_vertices, vertex_normals
    from rigging.pipeline import IMAGE_SIZE, _ref_cache, registration_rig
    from tools.evalfaces import default_reference

    ref = registration_rig(default_reference())
    rc = _ref_cache(ref, None, IMAGE_SIZE)
    rp, rn = ref.vertices[rc.icp_vertices], rc.normals[rc.icp_vertices]
    c = rp.mean(0)
    a = np.radians(4.0)
    pitch = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    for true, turn in (([0.87, 1.12, 1.0], pitch), ([1.1, 0.92, 0.97], np.eye(3)), ([1.0, 1.0, 1.0], np.eye(3))):
        v = ((ref.vertices - c) / np.array(true)) @ turn.T + c
        used = used_vertices(ref.faces, len(v))
        rot, d, t, _ = fit_axis_scales(rp, rn, v[used], vertex_normals(v, ref.faces)[used])
        np.testing.assert_allclose(d, true, atol=0.02)
        assert rotation_angle_deg(rot @ turn) < 1.0  # the pitch undone
        # The fitted map carries the target's face back onto the reference's.
        back = (v[rc.icp_vertices] @ rot.T) * d + t
        assert np.median(np.linalg.norm(back - rp, axis=1)) < 0.01 * rc.iod


def _grid(n: int = 6):
    """An n x n grid of vertices in z = 0, two counter-clockwise triangles per cell (normals +z)."""
    ii, jj = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (ii * n + jj).ravel()
    f = np.vstack([np.column_stack([a, a + 1, a + n + 1]), np.column_stack([a, a + n + 1, a + n])])
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float), indexing="ij")
    return np.column_stack([y.ravel(), x.ravel(), np.zeros(n * n)]), f


def _directed_edges(f):
    return {(int(a), int(b)) for t in f for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))}


def test_boundary_loops_cut_touching_holes_apart_and_close_loops_restores_the_surface():
    from rigging.geometry import boundary_loops, close_loops, loop_perimeter

    v, f = _grid(6)
    n = 6
    # Lose one triangle alone, and two triangles that touch at a single vertex only (vertex 2n+2,
    # interior): three holes, two of them sharing a corner.
    tri_of = {tuple(sorted(t)): k for k, t in enumerate(f.tolist())}
    lost = [tri_of[tuple(sorted((0 * n + 3, 0 * n + 4, 1 * n + 4)))],      # alone, at the border
            tri_of[tuple(sorted((1 * n + 1, 1 * n + 2, 2 * n + 2)))],      # touching ...
            tri_of[tuple(sorted((2 * n + 2, 2 * n + 3, 3 * n + 3)))]]      # ... at 2n+2
    keep = np.ones(len(f), bool)
    keep[lost] = False
    g = f[keep]
    loops = boundary_loops(g)
    # The outer border (with the border triangle's notch: 20 + 1 edges) and two interior triangles.
    assert sorted(len(lp) for lp in loops) == [3, 3, 21]
    inner = [lp for lp in loops if len(lp) == 3]
    assert sorted(sorted(lp.tolist()) for lp in inner) == sorted(sorted(f[k].tolist()) for k in lost[1:])
    assert abs(loop_perimeter(v, inner[0]) - (2 + np.sqrt(2))) < 1e-12
    # Each loop follows the surrounding triangles' own edges ...
    de = _directed_edges(g)
    for lp in loops:
        assert all((int(a), int(b)) in de for a, b in zip(lp, np.roll(lp, -1)))
    # ... and its closing triangles run the other way: the surface is whole again, wound as before.
    h = np.vstack([g, close_loops(inner)])
    assert [len(lp) for lp in boundary_loops(h)] == [21]
    assert len(_directed_edges(h)) == 3 * len(h)  # no directed edge twice: consistent winding
    nz = np.cross(v[h[:, 1]] - v[h[:, 0]], v[h[:, 2]] - v[h[:, 0]])[:, 2]
    assert (nz > 0).all()
    # A pentagon closes as a fan of three.
    assert close_loops([np.arange(5)]).tolist() == [[0, 2, 1], [0, 3, 2], [0, 4, 3]]
    assert boundary_loops(np.zeros((0, 3), dtype=np.int64)) == []


def test_orient_consistently_turns_the_minority_back_in_each_surface():
    from rigging.geometry import orient_consistently

    v, f = _grid(7)
    g = f + len(v)  # a second surface, apart from the first
    both = np.vstack([f, g])
    assert orient_consistently(both)[0] is both  # consistent: untouched
    rng = np.random.default_rng(3)
    flip = rng.random(len(both)) < 0.3
    flip[0] = flip[len(f)] = False  # each surface's first triangle keeps its winding
    mixed = both.copy()
    mixed[flip] = mixed[flip][:, ::-1]
    out, n = orient_consistently(mixed)
    assert n == flip.sum()
    assert np.array_equal(out, both)
    assert len(_directed_edges(out)) == 3 * len(out)
    # A fin (an edge of three triangles) connects nothing; the rest still comes out consistent.
    fin = np.array([[8, 16, 2 * 7 * 7]])  # on the inner edge 8-16 of two triangles; vertex 98 off both grids
    out, n = orient_consistently(np.vstack([mixed, fin]))
    assert np.array_equal(out[:-1], both) and n == flip.sum()
