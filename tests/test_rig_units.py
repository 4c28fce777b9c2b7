"""Unit tests of the registration pieces: rasteriser, RBF warps, watershed matching, weights."""
from __future__ import annotations

import numpy as np
import pytest

from rigging.depth import rasterize_depth
from rigging.rbf import RBFWarp, Similarity, fit_robust_warp, fit_similarity
from rigging.weights import blend_to_head, keep_largest


def _slow_zbuffer(v, f, bounds, size):
    (x0, x1), (y0, y1) = bounds
    h, w = size
    depth = np.full(size, np.nan)
    tri = np.full(size, -1)
    for i in range(h):
        for j in range(w):
            x = x0 + (j + 0.5) * (x1 - x0) / w
            y = y1 - (i + 0.5) * (y1 - y0) / h
            for k, (a, b, c) in enumerate(f):
                pa, pb, pc = v[a], v[b], v[c]
                m = np.array([[pb[0] - pa[0], pc[0] - pa[0]], [pb[1] - pa[1], pc[1] - pa[1]]])
                if abs(np.linalg.det(m)) < 1e-12:
                    continue
                l1, l2 = np.linalg.solve(m, [x - pa[0], y - pa[1]])
                if l1 >= -1e-9 and l2 >= -1e-9 and l1 + l2 <= 1 + 1e-9:
                    z = pa[2] + l1 * (pb[2] - pa[2]) + l2 * (pc[2] - pa[2])
                    if not np.isfinite(depth[i, j]) or z > depth[i, j]:
                        depth[i, j], tri[i, j] = z, k
    return depth, tri


def test_rasterizer_matches_slow_explicit_zbuffer():
    rng = np.random.default_rng(3)
    v = rng.uniform(-1, 1, (12, 3))
    f = rng.integers(0, 12, (10, 3))
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    bounds = ((-1.0, 1.0), (-1.0, 1.0))
    d, t = rasterize_depth(v, f, bounds=bounds, size=(17, 23))
    d2, t2 = _slow_zbuffer(v, f, bounds, (17, 23))
    both = np.isfinite(d) & np.isfinite(d2)
    # Pixel centres exactly on an edge may go either way; everything else agrees.
    assert (np.isfinite(d) == np.isfinite(d2)).mean() > 0.98
    np.testing.assert_allclose(d[both], d2[both], atol=1e-9)
    assert d.shape == (17, 23) and t.dtype == np.int64 and (t[~np.isfinite(d)] == -1).all()


def test_rasterizer_pixel_convention():
    # One big triangle covering the left half: pixel centres follow x = xmin + (j + .5) dx.
    v = np.array([[0.0, -10, 1.0], [0.0, 10, 1.0], [-10, 0, 1.0]])
    d, t = rasterize_depth(v, np.array([[0, 1, 2]]), bounds=((-1.0, 1.0), (-1.0, 1.0)), size=(4, 4))
    assert np.isfinite(d[:, :2]).all() and np.isnan(d[:, 2:]).all()
    assert (t[:, :2] == 0).all()


def test_similarity_recovered_exactly():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(20, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    s = Similarity(2.5, q, np.array([1.0, -2.0, 3.0]))
    est = fit_similarity(x, s(x))
    np.testing.assert_allclose(est(x), s(x), atol=1e-9)
    np.testing.assert_allclose(est.inverse()(s(x)), x, atol=1e-9)


def test_rbf_interpolates_and_identity_is_exact():
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, (30, 2))
    y = x + 0.05 * np.sin(3 * x[:, ::-1])
    w = RBFWarp(x, y, kernel="tps")
    np.testing.assert_allclose(w(x), y, atol=1e-8)
    ident = RBFWarp(x, x, kernel="tps")
    assert np.abs(ident(rng.uniform(-1, 1, (50, 2))) - 0).max() < 10  # finite
    z = rng.uniform(-1, 1, (50, 2))
    np.testing.assert_allclose(ident(z), z, atol=1e-9)


def test_rbf_recovers_smooth_warp_between_landmarks():
    rng = np.random.default_rng(2)
    x = rng.uniform(-1, 1, (80, 3))
    f = lambda p: p + 0.03 * np.column_stack([np.sin(p[:, 1]), np.cos(p[:, 0]), p[:, 2] ** 2])  # noqa: E731
    w = RBFWarp(x, f(x), kernel="tps", smoothing=1e-6)
    z = rng.uniform(-0.7, 0.7, (100, 3))
    assert np.abs(w(z) - f(z)).max() < 2e-3


def test_rbf_bad_shape_raises():
    with pytest.raises(ValueError, match="same shape"):
        RBFWarp(np.zeros((5, 2)), np.zeros((5, 3)))


def test_robust_warp_rejects_outlier_pairs():
    rng = np.random.default_rng(4)
    x = rng.uniform(-1, 1, (40, 2))
    y = 1.1 * x + 0.2
    y[:3] += 2.0  # three wrong pairs
    warp, inl = fit_robust_warp(x, y)
    assert not inl[:3].any() and inl[3:].mean() > 0.9
    z = rng.uniform(-0.8, 0.8, (20, 2))
    assert np.abs(warp(z) - (1.1 * z + 0.2)).max() < 0.02


def test_keep_largest_renormalises_and_blend_fades_to_head():
    rng = np.random.default_rng(5)
    d = rng.random((10, 31))
    d /= d.sum(1, keepdims=True)
    j, w = keep_largest(d)
    assert j.shape == (10, 8) and np.allclose(w.sum(1), 1)
    b = blend_to_head(d, np.array([0.0] * 5 + [2.0] * 5))
    np.testing.assert_allclose(b[:5], d[:5])
    np.testing.assert_allclose(b[5:, 0], 1.0)
    np.testing.assert_allclose(b.sum(1), 1.0)
