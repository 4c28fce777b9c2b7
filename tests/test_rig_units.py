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




def test_rasterizer_gives_the_same_image_whatever_its_chunks(monkeypatch):
    """Drawn in chunks of candidate pixels, the image is the one drawn at once: where two
    triangles meet a pixel centre at the same depth (coplanar copies, shared edges), the higher
    triangle index wins in every chunking, as within one chunk."""
    import rigging.depth as D

    rng = np.random.default_rng(5)
    v = rng.uniform(-1, 1, (40, 3))
    f = rng.integers(0, 40, (60, 3))
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    f = np.vstack([f, f[:10]])  # exact copies: ties at every pixel they cover
    size = (41, 37)
    d1, t1 = rasterize_depth(v, f, ((-1.0, 1.0), (-1.0, 1.0)), size)
    copies = np.isin(t1, np.arange(len(f) - 10, len(f)))
    assert copies.sum() > 20  # the copies (the higher indices) won where they are in front
    for chunk in (1, 50, 500):
        monkeypatch.setattr(D, "_CHUNK_PIXELS", chunk)
        d2, t2 = rasterize_depth(v, f, ((-1.0, 1.0), (-1.0, 1.0)), size)
        np.testing.assert_array_equal(t2, t1)
        np.testing.assert_array_equal(d2, d1)


def test_paper_warp_is_a_similarity_until_the_landmarks_spread():
    """The paper method's pixel warp (rigging.landmarks, robust=False): three landmarks along a
    line (the coarse steps' midline seeds) leave a thin-plate spline's affine part undetermined
    across the line; fitted anyway it sends a point 40 pixels off the line 119 pixels astray. Until
    the landmarks spread (PAPER_SPAN_SHARE) the warp is their similarity, and its inverse undoes it."""
    import rigging.landmarks as LM

    src = np.array([[10.0, 50.0], [30.0, 50.0], [60.0, 50.5]])
    tar = np.array([[12.0, 51.0], [32.0, 51.4], [62.0, 51.0]])
    assert not LM.spans(src, LM.PAPER_SPAN_SHARE)
    off = np.array([[30.0, 90.0]])
    f, g, inl = LM._fit_pixel_warps(src, tar, smoothing=0.02, robust=False)
    np.testing.assert_allclose(f(off), [[32.46, 91.0]], atol=0.05)
    np.testing.assert_allclose(g(f(off)), off, atol=1e-9)
    assert inl.all()
    spread = np.array([[10.0, 10.0], [60.0, 12.0], [30.0, 60.0], [55.0, 58.0]])
    assert LM.spans(spread, LM.PAPER_SPAN_SHARE)
    f, _, _ = LM._fit_pixel_warps(spread, spread + [[1.0, 0.0], [0.0, 1.0], [0.5, 0.5], [0.0, 0.0]],
                                  smoothing=0.0, robust=False)
    np.testing.assert_allclose(f(spread), spread + [[1.0, 0.0], [0.0, 1.0], [0.5, 0.5], [0.0, 0.0]], atol=1e-6)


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


# ----------------------------------------------------------------------------- weight transfer


def test_keep_largest_matches_a_full_stable_sort():
    from rigging.weights import keep_largest

    rng = np.random.default_rng(6)
    d = rng.random((200, 31)) * (rng.random((200, 31)) < 0.4)
    d[:5] = 0.0
    d[5:10, 3:6] = 0.25  # ties: lower joint index first
    j, w = keep_largest(d)
    order = np.argsort(-d, axis=1, kind="stable")[:, :8]
    ww = np.take_along_axis(d, order, 1)
    s = ww.sum(1, keepdims=True)
    ok = s[:, 0] > 0
    pos = ww[ok] > 0  # zero-weight slots may name any joint
    np.testing.assert_array_equal(j[ok][pos], order[ok][pos])
    np.testing.assert_allclose(w[ok], ww[ok] / s[ok])
    np.testing.assert_array_equal(j[~ok, 0], 0)
    np.testing.assert_allclose(w.sum(1), 1.0)


def _mouth_grid(n=41, slit_half_width=0.8):
    """A flat grid (x, y in [-1, 1]) cut along y = 0 for |x| < slit_half_width: two lips joined at
    the corners, and the 30 FPs with the six lip FPs on it (IOD 1)."""
    from rigging.rig import FP_NAMES, fp_index

    xs = np.linspace(-1, 1, n)
    ys = np.concatenate([np.linspace(-1, -0.025, n // 2), np.linspace(0.025, 1, n // 2)])
    gx, gy = np.meshgrid(xs, ys)
    v = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    m = len(ys)
    faces = []
    for i in range(m - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1
            if ys[i] < 0 < ys[i + 1] and abs(xs[j]) < slit_half_width and abs(xs[j + 1]) < slit_half_width:
                continue  # the mouth slit
            faces += [[a, b, d], [a, d, c]]
    fp = np.full((len(FP_NAMES), 3), 50.0)
    for name, (x, y) in {"lip_upper_mid": (0, 0.1), "lip_upper_l": (0.4, 0.1), "lip_upper_r": (-0.4, 0.1),
                         "lip_lower_mid": (0, -0.1), "lip_lower_l": (0.4, -0.1), "lip_lower_r": (-0.4, -0.1)}.items():
        fp[fp_index(name)] = (x, y, 0.0)
    return v, np.array(faces, dtype=np.int64), fp


def _random_lip_weights(n: int, seed: int):
    """(upper-lip joints, lower-lip joints, (n, 31) dense weights: head 0.2 and random lip shares)."""
    from rigging.rig import LOWER_LIP_FPS, UPPER_LIP_FPS, fp_index

    up = np.array([fp_index(k) + 1 for k in UPPER_LIP_FPS])
    lo = np.array([fp_index(k) + 1 for k in LOWER_LIP_FPS])
    rng = np.random.default_rng(seed)
    d = np.zeros((n, 31))
    d[:, 0] = 0.2
    d[:, up] = rng.random((n, 3)) * 0.3
    d[:, lo] = rng.random((n, 3)) * 0.3
    d /= d.sum(1, keepdims=True)
    return up, lo, d


def test_lip_conflicts_leave_each_lip_only_its_own_fps():
    from rigging.weights import resolve_lip_conflicts

    v, f, fp = _mouth_grid()
    up, lo, d = _random_lip_weights(len(v), seed=7)
    lip_total = d[:, np.r_[up, lo]].sum(1)
    out, changed = resolve_lip_conflicts(d, v, f, fp, np.arange(len(v)), 1.0)
    assert changed > 0
    near = np.linalg.norm(v[:, None] - fp[np.r_[up, lo] - 1][None], axis=2).min(1) < 0.5  # the mouth region
    upper = (v[:, 1] > 0) & (np.abs(v[:, 0]) < 0.7) & near
    lower = (v[:, 1] < 0) & (np.abs(v[:, 0]) < 0.7) & near
    assert upper.sum() > 100 and lower.sum() > 100
    assert np.abs(out[upper][:, lo]).max() == 0.0
    assert np.abs(out[lower][:, up]).max() == 0.0
    # Swapped, not dropped: the lip total and the row sums stay.
    np.testing.assert_allclose(out[:, np.r_[up, lo]].sum(1), lip_total)
    np.testing.assert_allclose(out.sum(1), 1.0)
    # Straight-line distance alone would not separate the lips: across the slit, the other lip's
    # FP is as near; the geodesic goes round the corner.
    assert np.allclose(out[:, 1:3], d[:, 1:3])


def test_lip_line_decides_where_the_geodesics_cannot():
    """Welded lips (no slit): near the lip line the geodesics to the two lips are about equal, so
    the side holding more (here random) weight decided; the lip line found on the target decides."""
    from rigging.weights import LIP_LOWER_MARGIN_IOD, LIP_UPPER_MARGIN_IOD, lip_sides, resolve_lip_conflicts

    v, f, fp = _mouth_grid(slit_half_width=0.0)
    up, lo, d = _random_lip_weights(len(v), seed=9)
    line = np.array([[-0.8, 0.0], [0.0, 0.0], [0.8, 0.0]])
    near, gu, gl = lip_sides(v, f, fp, 1.0)
    diff = gu - gl
    undecided = near[(diff > LIP_UPPER_MARGIN_IOD) & (diff < LIP_LOWER_MARGIN_IOD) & (np.abs(v[near, 0]) < 0.8)]
    assert len(undecided) > 30
    wrong = {}
    for name, kw in (("geodesics", {}), ("line", {"lip_line": line})):
        out, _ = resolve_lip_conflicts(d, v, f, fp, np.arange(len(v)), 1.0, **kw)
        o = out[undecided]
        above = v[undecided, 1] > 0
        wrong[name] = int(((o[:, lo].sum(1) > 0) & above).sum() + ((o[:, up].sum(1) > 0) & ~above).sum())
    assert wrong["geodesics"] > 5, wrong  # the test can fail: without the line, sides are a coin toss
    assert wrong["line"] == 0, wrong
    # Surfaces facing up are the lower lip's top, inside the slit: the normals overrule the line.
    normals = np.tile([0.0, 0.9, 0.436], (len(v), 1))
    out, _ = resolve_lip_conflicts(d, v, f, fp, np.arange(len(v)), 1.0, lip_line=line, normals=normals)
    assert out[undecided][:, up].sum() == 0.0 and out[undecided][:, lo].sum() > 0.0


def test_surface_facing_decides_at_the_lip_line_over_the_geodesics():
    """Welded lips again, the row just above the lip line facing up (the lower lip's top surface a
    remesher joined to the upper lip): the geodesics put it on the upper lip, its facing on the
    lower; at the line the facing wins. Away from the line the geodesics still decide."""
    from rigging.weights import LIP_SLIT_DY_IOD, resolve_lip_conflicts

    v, f, fp = _mouth_grid(slit_half_width=0.0)
    up, lo, d = _random_lip_weights(len(v), seed=11)
    line = np.array([[-0.8, 0.012], [0.0, 0.012], [0.8, 0.012]])
    row = np.flatnonzero(np.isclose(v[:, 1], 0.025) & (np.abs(v[:, 0]) < 0.6))
    assert len(row) > 10 and np.abs(v[row, 1] - 0.012).max() < LIP_SLIT_DY_IOD
    higher = np.flatnonzero(np.isclose(v[:, 1], v[v[:, 1] > 0.03, 1].min()) & (np.abs(v[:, 0]) < 0.6))
    normals = np.tile([0.0, -0.3, 0.954], (len(v), 1))
    normals[np.r_[row, higher]] = [0.0, 0.9, 0.436]
    geo, _ = resolve_lip_conflicts(d, v, f, fp, np.arange(len(v)), 1.0)
    assert geo[row][:, lo].sum() == 0.0  # the geodesics: upper lip
    out, _ = resolve_lip_conflicts(d, v, f, fp, np.arange(len(v)), 1.0, lip_line=line, normals=normals)
    assert out[row][:, up].sum() == 0.0 and out[row][:, lo].sum() > 0.0
    # The next row up faces up too, but lies beyond LIP_SLIT_DY_IOD: the geodesics keep it.
    assert out[higher][:, lo].sum() == 0.0 and out[higher][:, up].sum() > 0.0


def test_open_slit_keeps_its_geodesics_where_a_row_faces_the_other_way(monkeypatch):
    """An open slit (the lips are separate sheets: the geodesics go round the corners and decide
    clearly), its upper lip's last row facing up (as a smoothing subdivision bends it): the facing
    rule at the line does not overrule geodesics that clear (:data:`LIP_SLIT_GEO_IOD`); with the
    limit off it does, and the row bleeds."""
    import rigging.weights as wmod
    from rigging.weights import LIP_SLIT_DY_IOD, lip_sides, resolve_lip_conflicts

    v, f, fp = _mouth_grid()
    up, lo, d = _random_lip_weights(len(v), seed=13)
    line = np.array([[-0.8, 0.012], [0.0, 0.012], [0.8, 0.012]])  # a little high, in the slit
    row = np.flatnonzero(np.isclose(v[:, 1], 0.025) & (np.abs(v[:, 0]) < 0.5))
    assert len(row) > 10 and np.abs(v[row, 1] - 0.012).max() < LIP_SLIT_DY_IOD
    near, gu, gl = lip_sides(v, f, fp, 1.0)
    pos = {int(k): i for i, k in enumerate(near)}
    diff = np.array([gu[pos[r]] - gl[pos[r]] for r in row])
    assert (diff < -wmod.LIP_SLIT_GEO_IOD).all()  # the geodesics say upper, clearly
    normals = np.tile([0.0, -0.3, 0.954], (len(v), 1))
    normals[row] = [0.0, 0.6, 0.8]
    out, _ = resolve_lip_conflicts(d, v, f, fp, np.arange(len(v)), 1.0, lip_line=line, normals=normals)
    assert out[row][:, lo].sum() == 0.0 and out[row][:, up].sum() > 0.0
    monkeypatch.setattr(wmod, "LIP_SLIT_GEO_IOD", np.inf)
    out, _ = resolve_lip_conflicts(d, v, f, fp, np.arange(len(v)), 1.0, lip_line=line, normals=normals)
    assert out[row][:, up].sum() == 0.0 and out[row][:, lo].sum() > 0.0


def test_lip_geodesics_start_on_their_own_side_of_the_lip_line(monkeypatch):
    """The lower-lip FPs sit just above the slit, on the upper lip (a registration a little off):
    their geodesics would start on the upper lip and claim it. With the lip line, each FP's paths
    start on its own lip's side of it."""
    from rigging import weights as W
    from rigging.rig import LOWER_LIP_FPS, UPPER_LIP_FPS, fp_index

    v, f, fp = _mouth_grid()
    for name in LOWER_LIP_FPS:
        fp[fp_index(name), 1] = 0.03
    for name in UPPER_LIP_FPS:  # a tall upper lip: its FPs well above the slit
        fp[fp_index(name), 1] = 0.25
    up, lo, d = _random_lip_weights(len(v), seed=13)
    line = np.array([[-0.8, 0.0], [0.0, 0.0], [0.8, 0.0]])
    upper = (v[:, 1] > 0) & (np.abs(v[:, 0]) < 0.6) & (v[:, 1] < 0.3)
    wrong = {}
    for seed_dy in (0.0, W.LIP_SEED_DY_IOD):
        monkeypatch.setattr(W, "LIP_SEED_DY_IOD", seed_dy)
        out, _ = W.resolve_lip_conflicts(d, v, f, fp, np.arange(len(v)), 1.0, lip_line=line)
        wrong[seed_dy] = int((out[upper][:, lo].sum(1) > 0).sum())
    assert wrong[0.0] > 20, wrong  # the test can fail: seeded at the FPs, the upper lip goes wrong
    assert wrong[W.LIP_SEED_DY_IOD] == 0, wrong


def test_lip_line_decides_past_the_corners_where_the_lips_are_equally_far(monkeypatch):
    """Just past the mouth corners both lips' FPs are about equally far along the skin; there the
    side of the lip line decides (LIP_SPAN_UPPER_MARGIN_IOD), not the upper lip's margin."""
    from rigging import weights as W

    v, f, fp = _mouth_grid(n=161)
    up, lo, d = _random_lip_weights(len(v), seed=17)
    line = np.array([[-0.8, 0.0], [0.0, 0.0], [0.8, 0.0]])
    near, gu, gl = W.lip_sides(v, f, fp, 1.0, lip_line=line)
    diff = np.full(len(v), np.nan)
    diff[near] = gu - gl
    corner = (np.abs(v[:, 0]) > 0.8) & (np.abs(v[:, 0]) < 0.8 + W.LIP_LINE_PAD_IOD) & (v[:, 1] < -0.02) \
        & (diff > W.LIP_SPAN_UPPER_MARGIN_IOD) & (diff < W.LIP_UPPER_MARGIN_IOD)
    assert corner.sum() >= 4, corner.sum()
    wrong = {}
    for margin in (W.LIP_UPPER_MARGIN_IOD, W.LIP_SPAN_UPPER_MARGIN_IOD):
        monkeypatch.setattr(W, "LIP_SPAN_UPPER_MARGIN_IOD", margin)
        out, _ = W.resolve_lip_conflicts(d, v, f, fp, np.arange(len(v)), 1.0, lip_line=line)
        wrong[margin] = int((out[corner][:, up].sum(1) > 0).sum())
    assert wrong[W.LIP_UPPER_MARGIN_IOD] == corner.sum(), wrong  # the margin alone: all upper
    assert wrong[W.LIP_SPAN_UPPER_MARGIN_IOD] == 0, wrong


def test_compatible_match_keeps_to_the_sheet_that_faces_the_same_way():
    """Two touching sheets (closed lips): a point on the lower one, a hair above it, is closest
    to the upper one, which faces the other way; the normal-compatible match stays on its own."""
    from rigging.dense import compatible_match

    xs = np.linspace(-1, 1, 21)
    gx, gy = np.meshgrid(xs, xs)
    grid = np.c_[gx.ravel(), gy.ravel()]
    n = len(grid)
    lower = np.c_[grid, np.zeros(n)]
    upper = np.c_[grid, np.full(n, 0.004)]
    idx = np.arange(n).reshape(21, 21)
    a, b, c, dd = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    tri = np.r_[np.c_[a, b, dd], np.c_[a, dd, c]]
    v = np.vstack([lower, upper])
    faces = np.vstack([tri, tri[:, ::-1] + n])  # the lower sheet faces +Z, the upper one -Z
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-0.8, 0.8, (50, 2)), np.full(50, 0.003)]  # nearer the upper sheet
    t, bary, ok = compatible_match(pts, np.tile([0.0, 0.0, 1.0], (50, 1)), v, faces, 1.0)
    assert ok.all() and (t < len(tri)).all()  # all on the lower sheet
    hit = (bary[:, :, None] * v[faces[t]]).sum(1)
    np.testing.assert_allclose(hit[:, :2], pts[:, :2], atol=1e-9)
    t2, _, _ = compatible_match(pts, np.tile([0.0, 0.0, 1.0], (50, 1)), v, faces, 1.0, mu_iod=0.0)
    assert (t2 >= len(tri)).all()  # the plain closest point: the other sheet


def test_transfer_weights_keeps_outside_on_head_and_subset_rows_only():
    from rigging.weights import transfer_weights

    v, f, fp = _mouth_grid(n=21)
    src_v, src_f = v.copy(), f.copy()
    rng = np.random.default_rng(8)
    src_dense = rng.random((len(v), 31))
    src_dense /= src_dense.sum(1, keepdims=True)
    subset = np.flatnonzero(np.abs(v[:, 0]) < 0.5)
    from rigging.dense import ClosestProjector

    tri, point = ClosestProjector(src_v, src_f).project(v[subset])
    dist = np.where(np.abs(v[:, 0]) < 0.5, 0.1, np.inf)
    j, w, _ = transfer_weights(src_v, src_f, src_dense, tri, point, subset, dist, v, f, fp, 1.0)
    assert j.shape == (len(v), 8) and np.allclose(w.sum(1), 1.0)
    out = np.setdiff1d(np.arange(len(v)), subset)
    assert (j[out, 0] == 0).all() and np.allclose(w[out, 0], 1.0)
    assert (w[subset, 1] > 0).all()  # the face takes up to 8 influences


def test_closest_projector_agrees_with_the_exact_search():
    from rigging.dense import ClosestProjector
    from rigging.geometry import SurfaceLocator

    # A closed, bumpy sphere: every query a little off the surface.
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=3)
    sv = np.asarray(s.vertices) * (1 + 0.05 * np.sin(5 * np.asarray(s.vertices)[:, :1]))
    sf = np.asarray(s.faces, dtype=np.int64)
    rng = np.random.default_rng(9)
    p = sv[rng.integers(0, len(sv), 500)] * rng.uniform(0.97, 1.03, (500, 1)) + rng.normal(0, 0.01, (500, 3))
    tri, cl = ClosestProjector(sv, sf).project(p)
    c2, _, _, d2 = SurfaceLocator(sv, sf).query(p)
    d1 = np.linalg.norm(cl - p, axis=1)
    edge = np.linalg.norm(sv[sf[:, 0]] - sv[sf[:, 1]], axis=1).mean()
    # Mostly the exact closest point; otherwise a point on a neighbouring triangle, a hair farther.
    assert np.median(d1 - d2) < 1e-9 and np.quantile(d1 - d2, 0.99) < 0.05 * edge and (d1 - d2).max() < 0.1 * edge
    # The point lies on the triangle returned.
    a, b, c = (sv[sf[tri, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    assert np.abs(((cl - a) * n).sum(1) / np.linalg.norm(n, axis=1)).max() < 1e-9


def test_warp_points_interpolates_a_smooth_warp_beyond_the_sample_budget():
    from rigging.dense import warp_points

    rng = np.random.default_rng(10)
    p = rng.uniform(-1, 1, (5000, 3))

    def warp(x):
        return x + 0.05 * np.sin(2 * x[:, [1, 2, 0]])

    exact = warp(p)
    np.testing.assert_allclose(warp_points(warp, p, max_points=10000), exact)
    approx = warp_points(warp, p, max_points=2000)
    err = np.linalg.norm(approx - exact, axis=1)  # samples ~0.1 apart, displacement gradient 0.1
    assert err.max() < 0.02 and err.mean() < 3e-3


def test_barycentric_weights_reproduce_the_source_field():
    """Barycentric interpolation gives back a linear weight field exactly (anywhere in the
    triangle); the paper's IDW, a tenth of an edge from a vertex, still mixes in the others."""
    from rigging.weights import barycentric_weights, idw_weights

    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    f = np.array([[0, 1, 2]])
    dense = np.array([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]])  # column 1 = x + y / 2: linear
    rng = np.random.default_rng(2)
    uv = rng.random((50, 2))
    uv = np.where(uv.sum(1, keepdims=True) > 1, 1 - uv, uv)
    pts = np.c_[uv, np.zeros(50)]
    w = barycentric_weights(v, f, dense, np.zeros(50, np.int64), pts)
    np.testing.assert_allclose(w[:, 1], pts[:, 0] + 0.5 * pts[:, 1], atol=1e-12)
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-12)
    near = np.array([[0.1, 0.0, 0.0]])
    assert abs(barycentric_weights(v, f, dense, np.zeros(1, np.int64), near)[0, 1] - 0.1) < 1e-12
    assert idw_weights(v, f, dense, np.zeros(1, np.int64), near)[0, 1] > 0.125  # IDW: 0.133, pulled toward the others
