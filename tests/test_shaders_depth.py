"""GPU orthographic depth images: the documented pixel mapping, against numpy."""
from __future__ import annotations

import numpy as np
import pytest

from shaders.depth import DepthRenderer, render_depth
from tests.conftest_gl import gl_ctx, icosphere  # noqa: F401 - fixture

pytestmark = pytest.mark.gl


@pytest.fixture(scope="module")
def depth_fn(gl_ctx):  # noqa: F811
    fn = DepthRenderer(gl_ctx)
    yield fn
    fn.release()


def pixel_centres(bounds, size):
    """(H, W) x and y of pixel centres, as the module docstring documents."""
    (xmin, xmax), (ymin, ymax) = bounds
    h, w = size
    j, i = np.meshgrid(np.arange(w), np.arange(h))
    return xmin + (j + 0.5) * (xmax - xmin) / w, ymax - (i + 0.5) * (ymax - ymin) / h


def slow_depth(vertices, faces, bounds, size):
    """Explicit per-triangle z-buffer over pixel centres (largest z wins)."""
    x, y = pixel_centres(bounds, size)
    depth = np.full(size, -np.inf)
    tri_id = np.full(size, -1)
    for f, (a, b, c) in enumerate(vertices[faces]):
        det = (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1])
        if abs(det) < 1e-15:
            continue
        l1 = ((x - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (y - a[1])) / det
        l2 = ((b[0] - a[0]) * (y - a[1]) - (x - a[0]) * (b[1] - a[1])) / det
        l0 = 1 - l1 - l2
        inside = (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
        z = l0 * a[2] + l1 * b[2] + l2 * c[2]
        win = inside & (z > depth)
        depth[win], tri_id[win] = z[win], f
    depth[tri_id < 0] = np.nan
    return depth, tri_id


def test_plane_depth_follows_the_pixel_mapping(depth_fn):
    # One big square (two triangles) on the plane z = 0.3 x - 0.2 y + 5, far from the origin.
    corners = np.array([[90.0, 40.0], [110.0, 40.0], [110.0, 60.0], [90.0, 60.0]])
    vertices = np.c_[corners, 0.3 * corners[:, 0] - 0.2 * corners[:, 1] + 5]
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    bounds = ((95.0, 105.0), (45.0, 52.0))
    size = (35, 50)
    depth, tri_id = depth_fn(vertices, faces, bounds, size)
    x, y = pixel_centres(bounds, size)
    assert depth.shape == size and tri_id.shape == size
    assert depth.dtype == np.float64 and tri_id.dtype == np.int64
    np.testing.assert_allclose(depth, 0.3 * x - 0.2 * y + 5, atol=1e-4)
    below_diagonal = (y - 40.0) < (x - 90.0)  # triangle 0 holds the part under the diagonal
    agree = (tri_id == np.where(below_diagonal, 0, 1)).mean()
    assert agree > 0.98


def test_sphere_matches_a_numpy_zbuffer(depth_fn):
    vertices, faces = icosphere(2)
    vertices = vertices * [1.0, 0.8, 1.2] + [0.1, -0.2, 0.3]
    bounds = ((-1.2, 1.4), (-1.1, 0.9))
    size = (40, 52)
    depth, tri_id = depth_fn(vertices, faces, bounds, size)
    want_depth, want_tri = slow_depth(vertices, faces, bounds, size)
    np.testing.assert_array_equal(np.isnan(depth), tri_id < 0)
    both = (tri_id >= 0) & (want_tri >= 0)
    assert (tri_id >= 0).sum() == pytest.approx((want_tri >= 0).sum(), rel=0.01)
    assert (tri_id[both] == want_tri[both]).mean() > 0.97
    np.testing.assert_allclose(depth[both], want_depth[both], atol=1e-4)
    # Row 0 is the top (+Y): the sphere's top rows are at larger y than its bottom rows.
    rows = np.flatnonzero((tri_id >= 0).any(axis=1))
    assert pixel_centres(bounds, size)[1][rows[0], 0] > 0.5


def test_agrees_with_the_rigging_cpu_rasteriser(depth_fn):
    cpu = pytest.importorskip("rigging.depth")
    vertices, faces = icosphere(3)
    bounds, size = ((-1.1, 1.1), (-1.1, 1.1)), (48, 48)
    depth, tri_id = depth_fn(vertices, faces, bounds=bounds, size=size)
    want_depth, want_tri = cpu.rasterize_depth(vertices, faces, bounds, size)
    both = (tri_id >= 0) & (want_tri >= 0)
    assert (tri_id >= 0).sum() == pytest.approx((want_tri >= 0).sum(), rel=0.01)
    np.testing.assert_allclose(depth[both], want_depth[both], atol=1e-4)


def test_empty_pixels_are_nan_and_minus_one(depth_fn):
    vertices, faces = icosphere(1)
    depth, tri_id = depth_fn(vertices, faces, ((5.0, 6.0), (5.0, 6.0)), (8, 8))
    assert np.isnan(depth).all() and (tri_id == -1).all()


def test_render_depth_defaults_and_square_size(gl_ctx):  # noqa: F811
    vertices, faces = icosphere(2)
    depth, tri_id = render_depth(vertices, faces, size=64, ctx=gl_ctx)
    assert depth.shape == (64, 64)
    assert np.nanmax(depth) == pytest.approx(1.0, abs=0.01)
    assert 0.7 < (tri_id >= 0).mean() <= 0.8  # a disc fills pi/4 of its bounding square


def test_bad_input_says_what_was_expected(depth_fn):
    vertices, faces = icosphere(0)
    with pytest.raises(ValueError, match=r"vertices must be \(n, 3\)"):
        depth_fn(vertices[:, :2], faces, ((0, 1), (0, 1)), (4, 4))
    with pytest.raises(ValueError, match="max > min"):
        depth_fn(vertices, faces, ((1, 0), (0, 1)), (4, 4))
    with pytest.raises(ValueError, match="face indices"):
        depth_fn(vertices, faces + 100, ((0, 1), (0, 1)), (4, 4))
