"""rigging.kdtree answers as scipy's cKDTree does, with pykdtree and without it."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

import rigging.kdtree as kd


@pytest.fixture(params=["pykdtree", "scipy"])
def backend(request, monkeypatch):
    if request.param == "pykdtree":
        if kd._PyKDTree is None:
            pytest.skip("pykdtree is not installed")
    else:
        monkeypatch.setattr(kd, "_PyKDTree", None)
    return request.param


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("k", [1, 4, 8])
def test_same_neighbours_as_scipy(backend, dim, k):
    rng = np.random.default_rng(5)
    pts = rng.random((500, dim))
    q = rng.random((300, dim))
    d, i = kd.KDTree(pts).query(q, k=k)
    d0, i0 = cKDTree(pts).query(q, k=k)
    assert d.shape == d0.shape and i.shape == i0.shape
    assert i.dtype == np.int64 and d.dtype == np.float64
    assert np.array_equal(i, i0)
    np.testing.assert_allclose(d, d0, rtol=0, atol=1e-14)


def test_missing_neighbours_are_inf_and_n(backend):
    pts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    d, i = kd.KDTree(pts).query(np.array([[0.1, 0, 0], [5, 5, 5]]), k=5, distance_upper_bound=2.0)
    assert np.isinf(d[1]).all() and (i[1] == 3).all()  # nothing within 2 of (5, 5, 5)
    assert np.isfinite(d[0, :3]).all() and np.isinf(d[0, 3:]).all() and (i[0, 3:] == 3).all()
    assert i[0, 0] == 0 and d[0, 0] == pytest.approx(0.1)


def test_shapes_of_single_and_empty_queries(backend):
    t = kd.KDTree(np.eye(3))
    d, i = t.query(np.array([0.9, 0.1, 0.0]))
    assert d.shape == () and int(i) == 0
    d, i = t.query(np.zeros((0, 3)), k=2)
    assert d.shape == (0, 2) and i.shape == (0, 2)
    with pytest.raises(ValueError, match="points must be"):
        kd.KDTree(np.zeros(3))


def test_not_finite_points_are_refused_as_scipy_refuses_them(backend):
    pts = np.random.default_rng(0).random((50, 3))
    with pytest.raises(ValueError, match="finite"):
        kd.KDTree(pts).query(np.array([[np.nan, 0.5, 0.5]]))
    with pytest.raises(ValueError, match="finite"):
        kd.KDTree(np.vstack([pts, [[np.inf, 0, 0]]]))


def test_pickles_as_its_points_and_answers_the_same(backend):
    import pickle

    rng = np.random.default_rng(8)
    pts = rng.random((400, 3))
    q = rng.random((50, 3))
    tree = kd.KDTree(pts, leafsize=8)
    back = pickle.loads(pickle.dumps(tree))
    assert back.n == 400 and back._leafsize == 8
    for k in (1, 3):
        d0, i0 = tree.query(q, k=k)
        d1, i1 = back.query(q, k=k)
        assert np.array_equal(i0, i1) and np.array_equal(d0, d1)
