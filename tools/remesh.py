"""Remeshing helpers for the evaluation faces: closest points, decimation, subdivision, relaxation.

Operations return plain ``(vertices, faces)`` arrays, and where the new vertices are exact
combinations of the old ones (subdivisions) a sparse ``source`` matrix saying which;
:func:`closest_point_on_mesh` maps any other point back to a triangle and barycentric coordinates
on the original surface. That is how :mod:`tools.evalfaces` carries ground truth through a remesh.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
from scipy.spatial import cKDTree

from rigging.geometry import closest_point_on_triangles, vertex_normals

#: Nearest centroids per size class that :func:`closest_point_on_mesh` tests first; enough that
#: the exact fallback (a ball query) is needed for few points near the surface.
CLOSEST_CANDIDATES = 8
#: Size classes of triangles in :func:`closest_point_on_mesh` (reach halves from one to the next;
#: the last holds all smaller ones).
REACH_CLASSES = 10


def closest_point_on_mesh(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, *,
                          candidates: int = CLOSEST_CANDIDATES, chunk: int = 20000):
    """Closest point on a triangle mesh to each of ``points`` (exact, not an approximation).

    Triangles are binned by their reach ``r`` (largest centroid-to-corner distance) into classes a
    factor of 2 apart, each with a KD-tree of centroids. A triangle is no closer to a point than
    ``|p - centroid| - r``, so once the ``candidates`` nearest centroids of every class are tested,
    the classes whose next centroid is beyond ``best + r_class`` cannot hold a closer triangle; the
    few points where one might get a ball query of that class.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    points : (k, 3) float64
    candidates : int
        Nearest centroids per class tested first (see :data:`CLOSEST_CANDIDATES`).

    Returns
    -------
    closest : (k, 3) float64, the closest surface points
    triangles : (k,) int64, the triangle each lies in
    barycentric : (k, 3) float64, its barycentric coordinates in that triangle
    distance : (k,) float64
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(faces) == 0:
        raise ValueError("closest_point_on_mesh needs at least one triangle; got an empty faces array")
    tri = vertices[faces]
    centroids = tri.mean(axis=1)
    reach = np.linalg.norm(tri - centroids[:, None], axis=2).max(axis=1)
    classes = []  # (triangle indices, KD-tree of their centroids, largest reach, k)
    upper = reach.max()
    for level in range(REACH_CLASSES):
        lower = 0.0 if level == REACH_CLASSES - 1 else upper / 2
        sel = np.flatnonzero((reach <= upper) & (reach > lower))
        if len(sel):
            classes.append((sel, cKDTree(centroids[sel]), float(reach[sel].max()), min(candidates, len(sel))))
        upper = lower
    out_p = np.empty_like(points)
    out_t = np.empty(len(points), dtype=np.int64)
    out_b = np.empty((len(points), 3))
    out_d = np.empty(len(points))
    for s in range(0, len(points), chunk):
        p = points[s:s + chunk]
        found = [tree.query(p, k=k) for _, tree, _, k in classes]
        cand = np.hstack([sel[idx.reshape(len(p), -1)] for (sel, _, _, _), (_, idx) in zip(classes, found)])
        best_p, best_t, best_b, best_d = _best_of(tri, p, cand)
        for (sel, tree, r, k), (dist, _) in zip(classes, found):
            if k == len(sel):
                continue
            unsure = np.flatnonzero(dist.reshape(len(p), -1)[:, -1] - r < best_d)
            if len(unsure) == 0:
                continue
            lists = tree.query_ball_point(p[unsure], best_d[unsure] + r)
            lengths = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
            if lengths.sum() == 0:
                continue
            flat = sel[np.concatenate([np.asarray(x, dtype=np.int64) for x in lists])]
            who = np.repeat(unsure, lengths)
            q, bc = closest_point_on_triangles(p[who], tri[flat, 0], tri[flat, 1], tri[flat, 2])
            d = np.linalg.norm(q - p[who], axis=1)
            order = np.lexsort((d, who))  # by point, nearest first
            first = order[np.r_[True, who[order][1:] != who[order][:-1]]]
            better = d[first] < best_d[who[first]]
            first = first[better]
            i = who[first]
            best_p[i], best_t[i], best_b[i], best_d[i] = q[first], flat[first], bc[first], d[first]
        out_p[s:s + chunk], out_t[s:s + chunk], out_b[s:s + chunk], out_d[s:s + chunk] = best_p, best_t, best_b, best_d
    return out_p, out_t, out_b, out_d


def _best_of(tri, p, cand):
    """Closest of the candidate triangles ``cand`` (k, c) for each point of ``p`` (k, 3)."""
    k, c = cand.shape
    flat = cand.ravel()
    pr = np.repeat(p, c, axis=0)
    cp, bc = closest_point_on_triangles(pr, tri[flat, 0], tri[flat, 1], tri[flat, 2])
    d = np.linalg.norm(cp - pr, axis=1).reshape(k, c)
    best = np.argmin(d, axis=1)
    rows = np.arange(k) * c + best
    return cp[rows], flat[rows], bc[rows], d[np.arange(k), best]


def compact(vertices: np.ndarray, faces: np.ndarray):
    """Drop unreferenced vertices. Returns (vertices, faces, kept) with ``kept`` the old indices."""
    kept = np.unique(faces)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    return vertices[kept], remap[faces], kept


def largest_component(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Boolean mask of the faces in the largest vertex-connected component."""
    if len(faces) == 0:
        return np.zeros(0, dtype=bool)
    rows = np.repeat(np.arange(len(faces)), 3)
    inc = scipy.sparse.csr_matrix((np.ones(rows.size), (rows, faces.ravel())), shape=(len(faces), n_vertices))
    adj = inc.T @ inc
    _, labels = scipy.sparse.csgraph.connected_components(adj, directed=False)
    face_label = labels[faces[:, 0]]
    counts = np.bincount(face_label)
    return face_label == np.argmax(counts)


def decimate(vertices: np.ndarray, faces: np.ndarray, target_faces: int):
    """Reduce a mesh to about ``target_faces`` triangles.

    Quadric edge collapse (``fast_simplification``, the library behind trimesh's
    ``simplify_quadric_decimation``) where installed; otherwise vertex clustering on a grid sized
    to reach the target, which is cruder but needs nothing beyond numpy.
    """
    try:
        import fast_simplification
    except ImportError:
        return decimate_clustering(vertices, faces, target_faces)
    reduction = 1.0 - target_faces / len(faces)
    if reduction <= 0:
        return vertices.copy(), faces.copy()
    v, f = fast_simplification.simplify(vertices.astype(np.float64), faces.astype(np.int64), target_reduction=reduction)
    v, f = np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    v, f, _ = compact(v, f)
    return v, f


def decimate_clustering(vertices: np.ndarray, faces: np.ndarray, target_faces: int):
    """Vertex clustering: merge the vertices in each grid cell into their mean; drop collapsed faces.

    The cell size is found by bisection so the result has about ``target_faces`` triangles.
    """
    lo, hi = 1e-6 * np.ptp(vertices, axis=0).max(), np.ptp(vertices, axis=0).max()
    best = None
    for _ in range(30):
        cell = np.sqrt(lo * hi)
        v, f = _cluster(vertices, faces, cell)
        best = (v, f)
        if len(f) > target_faces * 1.05:
            lo = cell
        elif len(f) < target_faces * 0.95:
            hi = cell
        else:
            break
    return best


def _cluster(vertices, faces, cell):
    keys = np.floor((vertices - vertices.min(axis=0)) / cell).astype(np.int64)
    _, label = np.unique(keys, axis=0, return_inverse=True)
    label = label.ravel()
    counts = np.bincount(label)
    v = np.stack([np.bincount(label, weights=vertices[:, i]) for i in range(3)], axis=1) / counts[:, None]
    f = label[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    f = np.unique(f, axis=0)
    v, f, _ = compact(v, f)
    return v, f


def barycentric_matrix(triangles: np.ndarray, barycentric: np.ndarray, faces: np.ndarray,
                       n_vertices: int) -> scipy.sparse.csr_matrix:
    """(k, n) sparse matrix whose row i interpolates per-vertex values at a surface point.

    Row i holds ``barycentric[i]`` at the three vertices of ``faces[triangles[i]]``, so
    ``matrix @ values`` evaluates any per-vertex field (positions, weights, displacements) there.
    """
    rows = np.repeat(np.arange(len(triangles)), 3)
    cols = faces[triangles].ravel()
    return scipy.sparse.csr_matrix((barycentric.ravel(), (rows, cols)), shape=(len(triangles), n_vertices))


def subdivide_midpoint(vertices: np.ndarray, faces: np.ndarray):
    """One 1-to-4 midpoint subdivision (new vertices on the edges: the surface does not move).

    Returns
    -------
    vertices : (n + e, 3) float64, the old vertices first, then one per unique edge
    faces : (4m, 3) int64
    source : (n + e, n) sparse, each new vertex as a combination of the old ones
    """
    n = len(vertices)
    e = np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges, inv = np.unique(np.sort(e, axis=1), axis=0, return_inverse=True)
    inv = inv.ravel()
    m = len(faces)
    mid = n + inv.reshape(3, m).T  # midpoints of edges (0,1), (1,2), (2,0) of each face
    a, b, c = faces[:, 0], faces[:, 1], faces[:, 2]
    ab, bc, ca = mid[:, 0], mid[:, 1], mid[:, 2]
    new_faces = np.vstack([
        np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1), np.stack([ca, bc, c], 1), np.stack([ab, bc, ca], 1),
    ])
    rows = np.concatenate([np.arange(n), np.repeat(n + np.arange(len(edges)), 2)])
    cols = np.concatenate([np.arange(n), edges.ravel()])
    vals = np.concatenate([np.ones(n), np.full(2 * len(edges), 0.5)])
    source = scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(n + len(edges), n))
    return source @ vertices, new_faces, source


def split_sqrt3(vertices: np.ndarray, faces: np.ndarray):
    """A flat sqrt(3) split: a vertex at each triangle's centroid, then flip every interior old edge.

    Triples the triangle count with well-shaped triangles and a connectivity unlike the input's;
    all new vertices lie on the original surface (Kobbelt 2000, without the smoothing step).

    Returns (vertices (n + m, 3), faces (3m, 3), source (n + m, n) sparse) as
    :func:`subdivide_midpoint`.
    """
    m = len(faces)
    n = len(vertices)
    c = n + np.arange(m)
    # Per original triangle t=(a,b,d): three faces over its edges (a,b,c),(b,d,c),(d,a,c).
    fan = np.stack([
        np.stack([faces[:, 0], faces[:, 1], c], 1),
        np.stack([faces[:, 1], faces[:, 2], c], 1),
        np.stack([faces[:, 2], faces[:, 0], c], 1),
    ], axis=1).reshape(-1, 3)  # face 3*t+e lies over edge e of triangle t
    key = np.sort(fan[:, :2], axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    order = np.argsort(inv, kind="stable")
    interior = counts[inv[order]] == 2
    pairs = order[interior].reshape(-1, 2)  # fan faces sharing an interior edge
    # Only flip consistently oriented pairs (edge a->b in one, b->a in the other).
    f1, f2 = fan[pairs[:, 0]], fan[pairs[:, 1]]
    ok = (f1[:, 0] == f2[:, 1]) & (f1[:, 1] == f2[:, 0])
    pairs, f1, f2 = pairs[ok], f1[ok], f2[ok]
    new = fan.copy()
    a, b, c1, c2 = f1[:, 0], f1[:, 1], f1[:, 2], f2[:, 2]
    new[pairs[:, 0]] = np.stack([a, c2, c1], 1)
    new[pairs[:, 1]] = np.stack([c2, b, c1], 1)
    rows = np.concatenate([np.arange(n), np.repeat(c, 3)])
    cols = np.concatenate([np.arange(n), faces.ravel()])
    vals = np.concatenate([np.ones(n), np.full(3 * m, 1.0 / 3.0)])
    source = scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(n + m, n))
    return source @ vertices, new, source


def vertex_adjacency(faces: np.ndarray, n_vertices: int) -> scipy.sparse.csr_matrix:
    """(n, n) symmetric 0/1 adjacency of the mesh's edges."""
    e = np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.vstack([e, e[:, ::-1]])
    adj = scipy.sparse.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    adj.data[:] = 1.0
    return adj


def boundary_vertices(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Boolean mask of the vertices on an open boundary (edges used by one face only)."""
    e = np.sort(np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    mask = np.zeros(n_vertices, dtype=bool)
    mask[uniq[counts == 1].ravel()] = True
    return mask


def relax_on_surface(vertices: np.ndarray, faces: np.ndarray, surface_vertices: np.ndarray,
                     surface_faces: np.ndarray, *, iterations: int = 3, step: float = 0.5):
    """Tangential Laplacian relaxation, each step projected back onto a reference surface.

    Boundary vertices stay. Evens out triangle sizes after a decimation (the smoothing half of
    isotropic remeshing, Botsch & Kobbelt 2004) while keeping every vertex on ``surface``.

    Returns (vertices (n, 3) float64 on the surface, triangles (n,), barycentric (n, 3)).
    """
    v = np.asarray(vertices, dtype=np.float64).copy()
    adj = vertex_adjacency(faces, len(v))
    deg = np.asarray(adj.sum(axis=1)).ravel()
    free = ~boundary_vertices(faces, len(v)) & (deg > 0)
    v, tri, bary, _ = closest_point_on_mesh(surface_vertices, surface_faces, v)
    for _ in range(iterations):
        mean = (adj @ v) / np.maximum(deg, 1)[:, None]
        normals = vertex_normals(v, faces)
        d = mean - v
        d -= np.einsum("ij,ij->i", d, normals)[:, None] * normals
        moved = v + step * d * free[:, None]
        v, tri, bary, _ = closest_point_on_mesh(surface_vertices, surface_faces, moved)
    return v, tri, bary
