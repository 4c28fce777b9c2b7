"""Small, vectorised geometry the registration shares: closest points on a triangle mesh, normals,
even surface samples, mesh graphs."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree


def closest_point_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
                               ) -> tuple[np.ndarray, np.ndarray]:
    """Closest point to ``p`` on triangle ``(a, b, c)``, row by row (Ericson, RTCD 5.1.5).

    Parameters
    ----------
    p, a, b, c : (k, 3) float64

    Returns
    -------
    closest : (k, 3) float64
    bary : (k, 3) float64
        Barycentric coordinates of ``closest`` in its triangle.
    """
    ab = b - a
    ac = c - a
    ap = p - a
    d1 = (ab * ap).sum(1)
    d2 = (ac * ap).sum(1)
    bp = p - b
    d3 = (ab * bp).sum(1)
    d4 = (ac * bp).sum(1)
    cp = p - c
    d5 = (ab * cp).sum(1)
    d6 = (ac * cp).sum(1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    k = len(p)
    bary = np.zeros((k, 3))
    done = np.zeros(k, dtype=bool)

    def put(mask, u, v, w):
        nonlocal done
        m = mask & ~done
        bary[m, 0] = u[m] if np.ndim(u) else u
        bary[m, 1] = v[m] if np.ndim(v) else v
        bary[m, 2] = w[m] if np.ndim(w) else w
        done |= m

    with np.errstate(divide="ignore", invalid="ignore"):
        put((d1 <= 0) & (d2 <= 0), 1.0, 0.0, 0.0)
        put((d3 >= 0) & (d5 <= d3), 0.0, 1.0, 0.0)
        put((d6 >= 0) & (d4 <= d6), 0.0, 0.0, 1.0)
        t = d1 / (d1 - d3)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), 1 - t, t, 0.0)
        t = d2 / (d2 - d6)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), 1 - t, 0.0, t)
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), 0.0, 1 - t, t)
        den = va + vb + vc
        v = vb / den
        w = vc / den
        put(np.ones(k, dtype=bool), 1 - v - w, v, w)
    bary = np.nan_to_num(bary, nan=1.0 / 3.0)
    closest = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    return closest, bary


class SurfaceLocator:
    """Closest points on a fixed triangle mesh, many queries at a time.

    Candidates: the triangles whose centroids are nearest (``k`` of them) plus those around the
    nearest vertex, which covers meshes with both large and small triangles.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, *, k: int = 6) -> None:
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.k = min(k, len(self.faces))
        self.centroids = self.vertices[self.faces].mean(1)
        self.ctree = cKDTree(self.centroids)
        used = np.unique(self.faces)
        self.vtree_ids = used
        self.vtree = cKDTree(self.vertices[used])
        # vertex -> up to 8 incident faces
        n = len(self.vertices)
        vf = np.full((n, 8), -1, dtype=np.int64)
        order = np.argsort(self.faces.ravel(), kind="stable")
        vs = self.faces.ravel()[order]
        fs = order // 3
        start = np.searchsorted(vs, np.arange(n))
        rank = np.arange(len(vs)) - start[vs]
        ok = rank < 8
        vf[vs[ok], rank[ok]] = fs[ok]
        self.vf = vf

    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(k, 3) points -> closest (k, 3), triangle (k,), barycentric (k, 3), distance (k,)."""
        p = np.asarray(points, dtype=np.float64)
        _, ci = self.ctree.query(p, k=self.k)
        ci = ci.reshape(len(p), -1)
        _, vi = self.vtree.query(p)
        cand = np.hstack([ci, self.vf[self.vtree_ids[vi]]])
        cand = np.where(cand < 0, ci[:, :1], cand)
        m = cand.shape[1]
        f = self.faces[cand.ravel()]
        pp = np.repeat(p, m, axis=0)
        cl, bary = closest_point_on_triangles(pp, self.vertices[f[:, 0]], self.vertices[f[:, 1]], self.vertices[f[:, 2]])
        d = np.linalg.norm(cl - pp, axis=1).reshape(len(p), m)
        best = np.argmin(d, axis=1)
        rows = np.arange(len(p)) * m + best
        return cl[rows], cand[np.arange(len(p)), best], bary[rows], d[np.arange(len(p)), best]


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) area-weighted unit vertex normals (zero for unused vertices)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    v = vertices
    return 0.5 * np.linalg.norm(np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]]), axis=1)


def surface_samples(vertices: np.ndarray, faces: np.ndarray, count: int, *, seed: int = 0
                    ) -> tuple[np.ndarray, np.ndarray]:
    """About ``count`` area-uniform points on the surface (seeded); returns (points, face index)."""
    rng = np.random.default_rng(seed)
    area = face_areas(vertices, faces)
    total = area.sum()
    if total <= 0 or len(faces) == 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    fi = rng.choice(len(faces), size=count, p=area / total)
    r1 = np.sqrt(rng.random(count))
    r2 = rng.random(count)
    b = np.column_stack([1 - r1, r1 * (1 - r2), r1 * r2])
    tri = vertices[faces[fi]]
    return (b[:, :, None] * tri).sum(1), fi


def edge_graph(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """Symmetric sparse graph of mesh edges weighted by their length (for geodesic distances)."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.vstack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.sort(e, axis=1)
    e = np.unique(e, axis=0)
    w = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1) + 1e-12
    n = len(vertices)
    g = sp.coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n))
    return g.tocsr()
