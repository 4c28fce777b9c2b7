"""Nearest neighbours among fixed points (2D or 3D): the one k-d tree the rigging uses.

pykdtree where it is installed (a dependency of easyrig), else scipy's ``cKDTree``: both return the
exact nearest neighbours, so the answers are the same (up to the order of neighbours at exactly
equal distances). Measured at 12k triangles on this machine, one thread (the refinement's pairing,
2919 reference vertices against the 6023 target vertices): k = 8 queries 5.6 -> 4.0 ms, k = 1
1.95 -> 1.39 ms, a tree of 2919 points built in 0.76 -> 0.14 ms. pykdtree uses OpenMP threads
(``OMP_NUM_THREADS``); the speed benchmark runs on one.
"""
from __future__ import annotations

import numpy as np

try:  # pragma: no cover - which one is installed
    from pykdtree.kdtree import KDTree as _PyKDTree
except ImportError:  # pragma: no cover
    _PyKDTree = None


class KDTree:
    """``KDTree(points).query(x, k=1, distance_upper_bound=inf)`` -> (distances, indices), as
    scipy's ``cKDTree.query``: shapes (m,) for k = 1 and (m, k) otherwise, float64 distances,
    int64 indices; a missing neighbour (fewer than k points, or none within the bound) has
    distance inf and index ``n``; data or query points that are not finite raise ValueError, as
    scipy's do."""

    def __init__(self, points: np.ndarray, *, leafsize: int = 16) -> None:
        self.data = np.ascontiguousarray(points, dtype=np.float64)
        if self.data.ndim != 2:
            raise ValueError(f"KDTree: points must be (n, d), got shape {self.data.shape}")
        if not np.isfinite(self.data).all():
            raise ValueError("KDTree: data must be finite, check for nan or inf values")
        self.n = len(self.data)
        self._leafsize = int(leafsize)
        if _PyKDTree is not None and self.n:
            self._tree = _PyKDTree(self.data, leafsize=leafsize)
            self._py = True
        else:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.data, leafsize=leafsize)
            self._py = False

    def __getstate__(self) -> dict:
        # The compiled trees do not pickle; the points do, and a tree is rebuilt from them in a
        # fraction of a millisecond per thousand points (a cached SurfaceLocator, rigging.refcache).
        return {"data": self.data, "leafsize": self._leafsize}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["data"], leafsize=state["leafsize"])

    def query(self, x: np.ndarray, k: int = 1, *, distance_upper_bound: float = np.inf
              ) -> tuple[np.ndarray, np.ndarray]:
        q = np.ascontiguousarray(x, dtype=np.float64)
        shape = q.shape[:-1]
        q = q.reshape(-1, self.data.shape[1])
        if not np.isfinite(q).all():  # scipy refuses them; pykdtree would answer index 2**32 - 1
            raise ValueError("KDTree: query points must be finite, check for nan or inf values")
        if not self._py:
            d, i = self._tree.query(q, k=k, distance_upper_bound=distance_upper_bound)
            i = np.asarray(i, dtype=np.int64)
        elif len(q) == 0:
            d = np.zeros((0,) if k == 1 else (0, k))
            i = np.zeros(d.shape, dtype=np.int64)
        else:
            ub = None if not np.isfinite(distance_upper_bound) else float(distance_upper_bound)
            d, i = self._tree.query(q, k=k, distance_upper_bound=ub)
            i = i.astype(np.int64)
            d = np.asarray(d, dtype=np.float64)
        if k == 1:
            return d.reshape(shape), i.reshape(shape)
        return d.reshape(shape + (k,)), i.reshape(shape + (k,))


__all__ = ["KDTree"]
