"""Small, vectorised geometry the registration shares: closest points on a triangle mesh, normals,
even surface samples, mesh graphs."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, connected_components

from rigging.kdtree import KDTree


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
    cols = [np.asarray(x, dtype=np.float64).T for x in (p, a, b, c)]
    b0, b1, b2 = _closest_barycentric(*cols)
    bary = np.column_stack([b0, b1, b2])
    closest = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    return closest, bary


def _closest_barycentric(p, a, b, c) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Barycentric coordinates of the closest point on each triangle; every argument is a (3, k)
    array of x, y, z rows (Ericson's Voronoi-region tests, first matching region wins)."""
    abx, aby, abz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    acx, acy, acz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    px, py, pz = p[0] - a[0], p[1] - a[1], p[2] - a[2]
    d1 = abx * px + aby * py + abz * pz
    d2 = acx * px + acy * py + acz * pz
    bx, by, bz = p[0] - b[0], p[1] - b[1], p[2] - b[2]
    d3 = abx * bx + aby * by + abz * bz
    d4 = acx * bx + acy * by + acz * bz
    cx, cy, cz = p[0] - c[0], p[1] - c[1], p[2] - c[2]
    d5 = abx * cx + aby * cy + abz * cz
    d6 = acx * cx + acy * cy + acz * cz
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        w1 = vb / den
        w2 = vc / den
        w0 = 1 - w1 - w2
        # Regions from the last to the first, so that the first one that holds wins.
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        w0 = np.where(m, 0.0, w0)
        w1 = np.where(m, 1 - t, w1)
        w2 = np.where(m, t, w2)
        t = d2 / (d2 - d6)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        w0 = np.where(m, 1 - t, w0)
        w1 = np.where(m, 0.0, w1)
        w2 = np.where(m, t, w2)
        t = d1 / (d1 - d3)
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        w0 = np.where(m, 1 - t, w0)
        w1 = np.where(m, t, w1)
        w2 = np.where(m, 0.0, w2)
    # Vertex regions (Ericson: b when d3 >= 0 and d4 <= d3, c when d6 >= 0 and d5 <= d6).
    for corner, m in ((2, (d6 >= 0) & (d5 <= d6)), (1, (d3 >= 0) & (d4 <= d3)), (0, (d1 <= 0) & (d2 <= 0))):
        w0 = np.where(m, 1.0 if corner == 0 else 0.0, w0)
        w1 = np.where(m, 1.0 if corner == 1 else 0.0, w1)
        w2 = np.where(m, 1.0 if corner == 2 else 0.0, w2)
    if not (np.isfinite(w0).all() and np.isfinite(w1).all() and np.isfinite(w2).all()):
        w0, w1, w2 = (np.nan_to_num(w, nan=1.0 / 3.0) for w in (w0, w1, w2))  # degenerate triangles
    return w0, w1, w2


#: Candidate rows per chunk of :meth:`SurfaceLocator.query` (about 40 temporaries of 8 bytes each per
#: row: a chunk's working set stays within a few MB of cache).
_QUERY_ROWS = 16384


class SurfaceLocator:
    """Closest points on a fixed triangle mesh, many queries at a time.

    Candidates: the triangles whose centroids are nearest (``k`` of them) plus those around the
    nearest vertex, which covers meshes with both large and small triangles.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, *, k: int = 6) -> None:
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.k = min(k, len(self.faces))
        # Corner coordinates per face, as (3 corners, 3 coordinates, m) rows for the closest-point math.
        self._corners = np.ascontiguousarray(self.vertices[self.faces].transpose(1, 2, 0))
        self.centroids = self._corners.mean(0).T
        self.ctree = KDTree(self.centroids)
        n = len(self.vertices)
        flat = self.faces.ravel()
        used = used_vertices(flat, n)
        self.vtree_ids = used
        self.vtree = KDTree(self.vertices[used])
        # vertex -> up to 8 incident faces
        vf = np.full((n, 8), -1, dtype=np.int64)
        # A stable argsort of the corners by vertex, as one sort of unique keys (vertex, position).
        nf = len(flat)
        key = flat * nf + np.arange(nf)
        key.sort()
        order = key % nf
        vs = key // nf
        fs = order // 3
        start = np.searchsorted(vs, np.arange(n))
        rank = np.arange(len(vs)) - start[vs]
        ok = rank < 8
        vf[vs[ok], rank[ok]] = fs[ok]
        self.vf = vf

    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(k, 3) points -> closest (k, 3), triangle (k,), barycentric (k, 3), distance (k,).

        Each point's candidates (the ``k`` nearest centroids' triangles, then those around the
        nearest vertex) are tested once each: a triangle listed again later in a point's list is
        dropped (it would give the same distance; the first closest candidate wins, as an argmin
        over the full list does, a NaN distance included)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = len(p)
        _, ci = self.ctree.query(p, k=self.k)
        ci = ci.reshape(n, -1)
        _, vi = self.vtree.query(p)
        cand = np.hstack([ci, self.vf[self.vtree_ids[vi]]])
        cand = np.where(cand < 0, ci[:, :1], cand)
        m = cand.shape[1]
        # Later repeats of a triangle in a row.
        keep = np.ones(cand.shape, dtype=bool)
        cols = [np.ascontiguousarray(cand[:, j]) for j in range(m)]
        for j in range(1, m):
            seen = cols[0] == cols[j]
            for i in range(1, j):
                seen |= cols[i] == cols[j]
            keep[:, j] = ~seen
        per_row = keep.sum(1)
        flat = cand[keep]  # row by row, in list order
        row_end = np.cumsum(per_row)
        row_start = row_end - per_row
        best = np.empty(n, dtype=np.int64)
        w = np.empty((3, n))
        rows_per_chunk = max(1, _QUERY_ROWS // max(1, int(np.ceil(per_row.mean())) if n else 1))
        for s in range(0, n, rows_per_chunk):
            e = min(n, s + rows_per_chunk)
            lo, hi = int(row_start[s]), int(row_end[e - 1])
            fl = flat[lo:hi]
            cnt = per_row[s:e]
            owner = np.repeat(np.arange(e - s), cnt)  # chunk row of each candidate
            corners = self._corners[:, :, fl]  # (3 corners, 3 coordinates, rows)
            pp = p[s:e].T[:, owner]
            wc = _closest_barycentric(pp, corners[0], corners[1], corners[2])
            d2 = np.zeros(len(fl))
            with np.errstate(over="ignore", invalid="ignore"):  # slivers: huge weights, never the best
                for axis in range(3):
                    x = wc[0] * corners[0, axis] + wc[1] * corners[1, axis] + wc[2] * corners[2, axis] - pp[axis]
                    d2 += x * x
            # First minimum per row (np.argmin's choice: a NaN counts as the minimum).
            key = np.where(np.isnan(d2), -1.0, d2)
            starts = row_start[s:e] - lo
            rmin = np.minimum.reduceat(key, starts)
            hit = np.flatnonzero(key == rmin[owner])
            ho = owner[hit]
            first = np.ones(len(hit), dtype=bool)
            first[1:] = ho[1:] != ho[:-1]
            r = hit[first]
            best[s:e] = lo + r
            w[:, s:e] = [wc[0][r], wc[1][r], wc[2][r]]
        rows = best
        bary = w.T.copy()
        tri = flat[rows]
        cr = self._corners[:, :, tri]
        closest = (bary.T[:, None, :] * cr).sum(0).T
        dist = np.linalg.norm(closest - p, axis=1)
        return closest, tri, bary, dist


def cross3(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``np.cross(u, v)`` of (m, 3) arrays, row by row: the same products and differences (so the
    same bits) in a third of the time (numpy's handles any shape)."""
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    out = np.empty(np.broadcast_shapes(u.shape, v.shape))
    u0, u1, u2 = u[..., 0], u[..., 1], u[..., 2]
    v0, v1, v2 = v[..., 0], v[..., 1], v[..., 2]
    np.multiply(u1, v2, out=out[..., 0])
    out[..., 0] -= u2 * v1
    np.multiply(u2, v0, out=out[..., 1])
    out[..., 1] -= u0 * v2
    np.multiply(u0, v1, out=out[..., 2])
    out[..., 2] -= u1 * v0
    return out


def face_cross(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m, 3) ``cross(v1 - v0, v2 - v0)`` per triangle (twice its area times its unit normal): the
    same bits as ``cross3(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])``, a third of the time
    (``np.take`` of contiguous corner columns is much faster than fancy indexing by a strided one)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    p0 = np.take(v, np.ascontiguousarray(f[:, 0]), axis=0)
    return cross3(np.take(v, np.ascontiguousarray(f[:, 1]), axis=0) - p0,
                  np.take(v, np.ascontiguousarray(f[:, 2]), axis=0) - p0)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) area-weighted unit vertex normals (zero for unused vertices)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = face_cross(v, f)
    idx = f.T.ravel()  # corner 0 of every face, then corner 1, then corner 2 (np.add.at's order)
    n = np.column_stack([np.bincount(idx, weights=np.tile(fn[:, k], 3), minlength=len(v)) for k in range(3)])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m, 3) unit normals of the triangles (right-handed winding; zero area gives zero)."""
    v = vertices
    fn = face_cross(v, faces)
    fn /= np.linalg.norm(fn, axis=1, keepdims=True) + 1e-30
    return fn


def median_edge_length(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Median edge length of the mesh ``(vertices, faces)`` (over at most ~2000 of its triangles)."""
    if len(faces) == 0:
        return 0.0
    sub = faces[:: max(1, len(faces) // 2000)]
    return float(np.median(np.linalg.norm(vertices[sub] - vertices[np.roll(sub, 1, axis=1)], axis=2)))


def used_vertices(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Sorted indices of the vertices ``faces`` (m, 3) uses: ``np.unique(faces)`` in linear time."""
    return np.flatnonzero(np.bincount(np.asarray(faces).ravel(), minlength=n_vertices))


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    v = vertices
    return 0.5 * np.linalg.norm(face_cross(v, faces), axis=1)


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


def unique_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The undirected edges of triangles ``faces`` (m, 3), as ``np.unique(e, axis=0, return_inverse=True,
    return_counts=True)`` of the sorted corner pairs ``e`` (3m, 2) (edges (0, 1) of every face, then
    (1, 2), then (2, 0)) gives them, but by a 1-D unique of one int64 key per edge (much faster).

    Returns
    -------
    edges : (k, 2) int64, sorted rows in lexicographic order
    inverse : (3m,) int64, the row of ``edges`` each face edge is
    counts : (k,) int64, faces per edge (1 on the boundary)
    """
    f = np.asarray(faces, dtype=np.int64)
    e = np.vstack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e.sort(axis=1)
    if len(e) == 0:
        return e, np.zeros(0, np.int64), np.zeros(0, np.int64)
    n = int(e.max()) + 1
    if n >= 2**31:
        u, inv, cnt = np.unique(e, axis=0, return_inverse=True, return_counts=True)
        return u, inv.ravel(), cnt
    key, inv, cnt = np.unique(e[:, 0] * n + e[:, 1], return_inverse=True, return_counts=True)
    return np.column_stack([key // n, key % n]), inv.ravel(), cnt


def edge_graph(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """Symmetric sparse graph of mesh edges weighted by their length (for geodesic distances)."""
    e, _, _ = unique_edges(faces)
    w = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1) + 1e-12
    n = len(vertices)
    g = sp.coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n))
    return g.tocsr()


def _directed_edge_keys(f: np.ndarray) -> tuple[np.ndarray, int]:
    """One int64 key per face edge, edges (0, 1) of every face, then (1, 2), then (2, 0): the
    undirected edge's (``min * n + max``), then the direction in the last bit (1: from the larger
    index); and ``n``, the vertex count the keys assume."""
    a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    n = int(f.max()) + 1
    return (np.minimum(a, b) * n + np.maximum(a, b)) * 2 + (a > b), n


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """The closed boundary loops of the triangles ``faces``: each an array of vertex indices in the
    order of the triangles' own edges (a triangle's boundary edge a -> b is followed by the boundary
    edge leaving b). Where a vertex lies on two loops (two holes touching at a corner, common where
    a scan lost single triangles) the walk cuts them apart; chains that do not close (non-manifold
    edges) are left out."""
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        return []
    # Sorted, an undirected edge that occurs once is a boundary edge, and the key says which way
    # its triangle runs along it (one sort, no search back into the triangles' order).
    key, n = _directed_edge_keys(f)
    sk = np.sort(key)
    und = sk >> 1
    single = np.ones(len(sk), bool)
    same = und[1:] == und[:-1]
    single[1:] &= ~same
    single[:-1] &= ~same
    if not single.any():
        return []
    u, rev = und[single], (sk[single] & 1).astype(bool)
    lo, hi = u // n, u % n
    ea, eb = np.where(rev, hi, lo), np.where(rev, lo, hi)
    order = np.argsort(ea, kind="stable")
    ea, eb = ea[order], eb[order]
    # The edges leaving each vertex: ea sorted, so they are one run per vertex.
    starts = np.flatnonzero(np.r_[True, ea[1:] != ea[:-1]])
    ends = np.r_[starts[1:], len(ea)]
    used = np.zeros(len(ea), bool)
    loops = []
    # Loops of 3 to 5 edges through vertices that only one boundary edge leaves (a scan's lost
    # triangles: nearly all of its loops), all at once; the walk below takes the rest.
    edge_of = np.full(n, -1, dtype=np.int64)
    single_out = starts[ends - starts == 1]
    edge_of[ea[single_out]] = single_out
    vs = ea[single_out]
    for k in (3, 4, 5):
        cyc = [vs]
        ok = np.ones(len(vs), bool)
        for _ in range(k - 1):
            e = edge_of[cyc[-1]]
            ok &= e >= 0
            cyc.append(np.where(e >= 0, eb[np.maximum(e, 0)], -1))
        e = edge_of[cyc[-1]]
        ok &= (e >= 0) & (np.where(e >= 0, eb[np.maximum(e, 0)], -1) == vs)
        c = np.stack(cyc, axis=1)[ok]
        c = c[(c[:, :1] < c[:, 1:]).all(1)]  # each loop once, from its least vertex (all distinct)
        c = c[~used[edge_of[c]].any(1)]
        if len(c):
            used[edge_of[c].ravel()] = True
            loops.extend(c)
    rest = np.flatnonzero(~used)
    if len(rest) == 0:
        return loops
    keep = np.zeros(len(starts), bool)
    keep[np.searchsorted(starts, rest, side="right") - 1] = True  # the runs with an edge left
    first = {int(ea[s]): [s, e] for s, e in zip(starts[keep].tolist(), ends[keep].tolist())}
    ebl = eb.tolist()
    for e0 in rest.tolist():
        if used[e0]:
            continue
        path = [int(ea[e0])]
        pos = {path[0]: 0}
        while True:
            run = first.get(path[-1])
            while run is not None and run[0] < run[1] and used[run[0]]:
                run[0] += 1
            if run is None or run[0] >= run[1]:
                break  # nothing leaves here: an open chain (or the walk is done)
            e = run[0]
            used[e] = True
            run[0] += 1
            w = ebl[e]
            i = pos.get(w)
            if i is None:
                pos[w] = len(path)
                path.append(w)
                continue
            loops.append(np.array(path[i:], dtype=np.int64))
            for u in path[i + 1:]:
                del pos[u]
            del path[i + 1:]
    return loops


def loop_perimeter(vertices: np.ndarray, loop: np.ndarray) -> float:
    """Length of the closed polygon ``vertices[loop]``."""
    p = np.asarray(vertices, dtype=np.float64)[loop]
    return float(np.linalg.norm(p - np.roll(p, -1, axis=0), axis=1).sum())


def close_loops(loops: list[np.ndarray]) -> np.ndarray:
    """Triangles closing each boundary loop (as :func:`boundary_loops` gives them), (k, 3) int64,
    wound as the triangles around them: a fan from the loop's first vertex (the small holes this
    is for are mostly single lost triangles, and quads and pentagons of two or three); no vertex
    is added."""
    by_len: dict[int, list[np.ndarray]] = {}
    for loop in loops:
        if len(loop) >= 3:
            by_len.setdefault(len(loop), []).append(loop)
    new = []
    for k, group in sorted(by_len.items()):  # all loops of one length at once (a scan's are 3-5)
        a = np.asarray(group, dtype=np.int64).reshape(-1, k)
        j = np.arange(1, k - 1)
        # The loop runs along its neighbours' edges; its own triangles run the other way.
        fan = np.stack([np.broadcast_to(a[:, :1], (len(a), k - 2)), a[:, j + 1], a[:, j]], axis=2)
        new.append(fan.reshape(-1, 3))
    return np.vstack(new) if new else np.zeros((0, 3), dtype=np.int64)


def orient_consistently(faces: np.ndarray) -> tuple[np.ndarray, int]:
    """The triangles wound consistently across each connected surface (a scan's or an exporter's
    mixed winding), as (m, 3) and the number turned: across every edge two triangles share, they
    run along it in opposite directions. In each surface the winding its first triangle (in a
    breadth-first order from it) has is kept; whether that is outward is for the caller. Edges of
    three or more triangles do not connect. Returns the input itself where nothing needs turning."""
    f = np.asarray(faces, dtype=np.int64)
    m = len(f)
    if m < 2:
        return f, 0
    key, _ = _directed_edge_keys(f)
    sk = np.sort(key)
    dup = np.flatnonzero(sk[1:] == sk[:-1])  # entries dup, dup + 1 run one edge the same way
    if len(dup):
        und = np.r_[-1, sk >> 1, -1]  # padded: und[j + 1] is entry j's
        dup = dup[(und[dup] != und[dup + 1]) & (und[dup + 3] != und[dup + 2])]  # of two triangles only
    if len(dup) == 0:
        return f, 0  # every edge two triangles share is run both ways
    order = np.argsort(key, kind="stable")
    sk = key[order]
    und = sk >> 1
    # Edges of exactly two triangles: entries i, i + 1 of the sorted keys with no third one.
    pair = und[1:] == und[:-1]
    pair[1:] &= ~(und[2:] == und[:-2])
    pair[:-1] &= ~(und[2:] == und[:-2])
    i = np.flatnonzero(pair)
    t1, t2 = order[i] % m, order[i + 1] % m
    same = (sk[i] & 1) == (sk[i + 1] & 1)  # both run the same way: one of them is turned
    ok = t1 != t2
    t1, t2, same = t1[ok], t2[ok], same[ok]
    g = sp.csr_matrix((np.r_[same, same].astype(np.float64) + 1.0, (np.r_[t1, t2], np.r_[t2, t1])), shape=(m, m))
    _, comp = connected_components(g, directed=False)
    _, roots, sizes = np.unique(comp, return_index=True, return_counts=True)
    pred = np.arange(m)
    for root in roots[sizes > 1]:  # a breadth-first tree per surface from its first triangle
        nodes, pr = breadth_first_order(g, int(root), directed=False, return_predecessors=True)
        pred[nodes[1:]] = pr[nodes[1:]]
    child = np.flatnonzero(pred != np.arange(m))
    x = np.zeros(m, dtype=np.int64)  # 1: the edge to the parent is run the same way by both
    x[child] = np.asarray(g[pred[child], child]).ravel().astype(np.int64) - 1
    p = pred.copy()
    for _ in range(int(np.ceil(np.log2(m))) + 1):  # parity of the path to the root, by doubling
        if (p == p[p]).all():
            break
        x = x ^ x[p]
        p = p[p]
    x = x ^ x[p]  # roots hold 0: a no-op once every path has reached its root
    turn = x.astype(bool)
    if not turn.any():
        return f, 0
    out = f.copy()
    out[turn] = out[turn][:, ::-1]
    return out, int(turn.sum())
