"""Refinement after the paper's registration.

:func:`mesh_nicp` (used by the ``full`` pipeline): a dense non-rigid ICP of the reference face mesh
itself (Amberg et al. 2007 in spirit, with per-vertex displacements under an edge-stiffness term,
point-to-point pairs both ways, coarse-to-fine stiffness), started at the similarity frame. A start
at the landmark warp measured worse (dev seeds 100-103, 5 variants: median FP error 4.2 % against
2.8 %): the watershed landmarks pull the fit into the wrong basin, so they only steer the crop now.
:class:`MeshWarp` carries points by the deformed reference triangles (and back).

:func:`nonrigid_icp` (kept for experiments): the earlier RBF refinement. The first trial (DESIGN.md) found FPs on smooth skin placed only by the global warp. Here the warp
is refined by rounds of: warp the reference face samples, pair them with the closest target surface
points (and each target face sample with its closest warped reference sample, so that both surfaces
pull), drop pairs that are far or whose normals disagree, and refit a smooth RBF (Gaussian kernel on
a few hundred centres, regularised least squares) whose width shrinks from round to round.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rigging.kdtree import KDTree
from rigging.geometry import SurfaceLocator, face_cross, median_edge_length, unique_edges, vertex_normals
from rigging.rbf import RBFWarp

#: Kernel widths (fraction of the IOD) of the successive rounds: coarse shape first, then detail.
ROUND_SIGMAS = (0.6, 0.45, 0.35)

#: Pairs farther apart than this (fraction of the IOD) are not the same surface.
MAX_PAIR_DISTANCE = 0.15

#: Pairs whose normals differ by more than this angle (cosine) are dropped (lip slit, nostrils).
MIN_NORMAL_COS = 0.5


@dataclass
class Refinement:
    forward: RBFWarp  # reference frame -> target (common frame), on reference points
    inverse: RBFWarp  # target -> reference
    residual_iod: float
    pairs_src: np.ndarray
    pairs_tar: np.ndarray


def farthest_point_subset(points: np.ndarray, count: int, *, seed: int = 0) -> np.ndarray:
    """Indices of about ``count`` well-spread points (greedy farthest-point sampling)."""
    n = len(points)
    if n <= count:
        return np.arange(n)
    rng = np.random.default_rng(seed)
    idx = np.empty(count, dtype=np.int64)
    idx[0] = rng.integers(n)
    p = np.asarray(points, dtype=np.float64)
    cols = [np.ascontiguousarray(p[:, a]) for a in range(p.shape[1])]
    tmp = np.empty(n)

    def dist(c: np.ndarray) -> np.ndarray:
        # np.linalg.norm(p - c, axis=1): the square root of ((x^2 + y^2) + z^2), summed in the
        # order numpy's row sum uses for rows of fewer than 8, on contiguous columns
        if len(cols) > 7:
            return np.linalg.norm(p - c, axis=1)
        out = np.subtract(cols[0], c[0])
        np.multiply(out, out, out=out)
        for a in range(1, len(cols)):
            np.subtract(cols[a], c[a], out=tmp)
            np.multiply(tmp, tmp, out=tmp)
            out += tmp
        return np.sqrt(out, out=out)

    d = dist(p[idx[0]])
    for k in range(1, count):
        idx[k] = int(np.argmax(d))
        np.minimum(d, dist(p[idx[k]]), out=d)
    return idx


def nonrigid_icp(ref_pts: np.ndarray, ref_normals: np.ndarray, tar_pts: np.ndarray, tar_normals: np.ndarray,
                 tar_locator: SurfaceLocator, tar_face_normals: np.ndarray, anchors_src: np.ndarray,
                 anchors_tar: np.ndarray, iod: float, *, sigmas=ROUND_SIGMAS, centers: int = 120,
                 smoothing: float = 1e-2, anchor_weight: float = 1.0) -> Refinement:
    """Refine the warp reference -> target.

    Parameters
    ----------
    ref_pts, ref_normals : (k, 3) float64
        Reference face samples and their unit normals (common frame).
    tar_pts, tar_normals : (n, 3) float64
        Target face samples and normals (common frame).
    tar_locator : SurfaceLocator
        Closest points on the target surface.
    anchors_src, anchors_tar : (a, 3) float64
        Landmark pairs from the watershed sequence: they keep pulling, with ``anchor_weight``.
    """
    cidx = farthest_point_subset(ref_pts, centers)
    c = ref_pts[cidx]
    # Initial warp: the landmarks alone.
    src = anchors_src
    dst = anchors_tar
    wts = np.ones(len(src))
    fwd = RBFWarp(src, dst, kernel="gaussian", sigma=sigmas[0] * iod, centers=c, smoothing=smoothing * 30,
                  weights=wts) if len(src) >= 4 else None
    res = np.inf
    ps = pt = np.zeros((0, 3))
    for r, sig in enumerate(sigmas):
        w = fwd(ref_pts) if fwd is not None else ref_pts.copy()
        cl, tri, _, d = tar_locator.query(w)
        cos = (tar_face_normals[tri] * ref_normals).sum(1)
        lim = MAX_PAIR_DISTANCE * iod * (1.0 if r else 2.0)
        ok = (d < lim) & (cos > MIN_NORMAL_COS)
        # Reverse pairs: target samples to the nearest warped reference sample.
        tree = KDTree(w)
        d2, j = tree.query(tar_pts)
        cos2 = (tar_normals * ref_normals[j]).sum(1)
        ok2 = (d2 < lim) & (cos2 > MIN_NORMAL_COS)
        ps = np.vstack([ref_pts[ok], ref_pts[j[ok2]], anchors_src])
        pt = np.vstack([cl[ok], tar_pts[ok2], anchors_tar])
        wts = np.r_[np.ones(ok.sum()), np.ones(ok2.sum()), np.full(len(anchors_src), anchor_weight)]
        res = float(np.mean(d[ok]) / iod) if ok.any() else np.inf
        fwd = RBFWarp(ps, pt, kernel="gaussian", sigma=sig * iod, centers=c, smoothing=smoothing, weights=wts)
    w = fwd(ref_pts)
    _, _, _, d = tar_locator.query(w)
    res = float(np.median(d) / iod)
    # The inverse warp: the same pairs the other way, centres on the target side.
    ci = fwd(c)
    inv = RBFWarp(pt, ps, kernel="gaussian", sigma=sigmas[-1] * iod, centers=ci, smoothing=smoothing, weights=wts)
    return Refinement(fwd, inv, res, ps, pt)


# ------------------------------------------------------------------------------------------------
# Dense non-rigid ICP on the reference face mesh (Amberg et al. 2007 in spirit, displacement form)

#: Stiffness schedule of :func:`mesh_nicp`: (stiffness, landmark weight, iterations), coarse to fine.
#: Stiffness multiplies the edge term relative to the data term (both per vertex).
NICP_SCHEDULE = ((100.0, 0.0, 3), (30.0, 0.0, 3), (10.0, 0.0, 3), (3.0, 0.0, 3), (1.0, 0.0, 3))

#: The last iteration of :func:`mesh_nicp` pairs with exact closest points on the target's triangles
#: where the target is coarse (median edge longer than this share of the IOD: a 2k-triangle face's
#: are about 0.1, a 12k one's 0.05), else with the nearest vertex's tangent plane like the others:
#: that plane is the surface to within a small share of an edge, and the exact round cost ~15 ms
#: of a 12k rig (twice where the rig re-anchors). Measured planes everywhere against exact
#: everywhere on 220 fresh targets (seeds 14000-14019 x the bench's 6 variants; 14020-14039 x
#: decimated in cm rotated, re-tessellated in mm moved, subdivided, face crop in mm moved,
#: shoulders in cm rotated): FP median 2.07 -> 2.08 % and 2.28 -> 2.29 %, p90 2.92 -> 2.94 % and
#: 3.61 -> 3.51 %, weight error 0.0541 -> 0.0544 and 0.0501 -> 0.0503, deformation ratio the same
#: (1.296, 1.278), lip bleed 80 -> 78 and 129 -> 126; but on the coarse decimated faces the eye
#: closure's ratio varied more (mean 1.90 -> 1.96 on 20; one fixture face 1.59 -> 2.23), so they
#: keep the exact round. 12k rigs of seeds 1000-1003: 0.518 -> 0.473 s (median, interleaved).
NICP_EXACT_EDGE_IOD = 0.08

#: The fast pairing takes, among the target's 8 vertices nearest a reference vertex, the one whose
#: normal agrees best: a normal mismatch ``1 - cos`` costs as much as this (IOD) times it of
#: distance (0: the nearest vertex). Without it, a fold (a lid's margin) pairs with the skin beside
#: it and slides. Measured on 120 fresh targets (seeds 9000-9019 x 6 variants, 0 -> 0.1): FP median
#: 2.07 -> 2.06 %, p90 3.22 -> 3.18 %, weight error 0.051 -> 0.050, deformation ratio 1.30 -> 1.28,
#: lip bleed 161 -> 156; 0.3 measured the same as 0.1 on dev faces.
NICP_COMPAT_MU_IOD = 0.1

#: Rounds of :func:`mesh_nicp` at this stiffness or more (the stiff, smooth ones) pair up to
#: COARSE_PAIR_SCALE times MAX_PAIR_DISTANCE apart: a long lower face's chin and jaw lie farther than
#: MAX_PAIR_DISTANCE from the reference's after the frame, their pairs were dropped and the
#: refinement never stretched the face down to them. Measured 1 -> 2 on fresh targets (seeds
#: 15920-15939 x base mm moved, decimated mm shifted, re-tessellated cm moved, face crop cm rotated,
#: face mask, bust mm moved): FP mean -0.022 %, p90 3.19 -> 3.09 %, weight error 0.0458 ->
#: 0.0455 (seed 15926's jaw 19.5 -> 0.9 %); 15940-15959 (the other frames) and 15960-15979:
#: the same to +-0.005 %.
COARSE_PAIR_STIFFNESS = 30.0
COARSE_PAIR_SCALE = 2.0

#: Relative residual at which a refinement round's conjugate gradients stop (warm-started from the
#: round before, so a round's small error is corrected by the next).
PCG_TOL = 1e-5


def _edges(faces: np.ndarray) -> np.ndarray:
    return unique_edges(faces)[0]


_BOUNDARY: dict = {}


def _boundary(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """((m,) bool triangles with an edge used by no other triangle, (n,) bool vertices on such an
    edge); cached per triangle array (the reference patch is asked several times per call)."""
    key = (id(faces), len(faces), n_vertices)
    hit = _BOUNDARY.get(key)
    if hit is not None and hit[0] is faces:
        return hit[1], hit[2]
    f = np.asarray(faces, dtype=np.int64)
    bv = np.zeros(n_vertices, bool)
    if len(f) == 0:
        bt = np.zeros(0, bool)
    else:
        # One int64 key per undirected face edge; a key that occurs once is a boundary edge. A plain
        # sort and a search in the (few) boundary keys, rather than a unique with its inverse.
        a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
        b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
        n = max(int(f.max()) + 1, n_vertices)
        k = np.minimum(a, b) * n + np.maximum(a, b)
        sk = np.sort(k)
        single = np.ones(len(sk), bool)
        same = sk[1:] == sk[:-1]
        single[1:] &= ~same
        single[:-1] &= ~same
        bk = sk[single]
        if len(bk):
            pos = np.minimum(np.searchsorted(bk, k), len(bk) - 1)
            bt = (bk[pos] == k).reshape(3, -1).any(0)
            bv[bk // n] = True
            bv[bk % n] = True
        else:
            bt = np.zeros(len(f), bool)
    if len(_BOUNDARY) > 8:
        _BOUNDARY.clear()
    _BOUNDARY[key] = (faces, bt, bv)
    return bt, bv


def _boundary_triangles(faces: np.ndarray) -> np.ndarray:
    """(m,) bool: triangles with an edge used by no other triangle."""
    n = int(faces.max()) + 1 if len(faces) else 0
    return _boundary(faces, n)[0]


def _normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    fn = face_cross(v, f)
    # Corner 0 of every face, then corner 1, then corner 2: the sums np.add.at per corner gives.
    idx = np.asarray(f).T.ravel()
    n = np.column_stack([np.bincount(idx, weights=np.tile(fn[:, k], 3), minlength=len(v)) for k in range(3)])
    return n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-30)


_WARP_SRC: dict = {}


def _cached_source(v: np.ndarray, f: np.ndarray) -> tuple[SurfaceLocator, np.ndarray]:
    """(:class:`SurfaceLocator`, vertex normals) of a fixed mesh (the reference patch), kept per
    process."""
    key = (id(v), id(f))
    hit = _WARP_SRC.get(key)
    if hit is not None and hit[0] is v and hit[1] is f:
        return hit[2], hit[3]
    if len(_WARP_SRC) > 4:
        _WARP_SRC.clear()
    _WARP_SRC[key] = (v, f, SurfaceLocator(v, f), _normals(v, f))
    return _WARP_SRC[key][2], _WARP_SRC[key][3]


class MeshWarp:
    """Reference frame -> target: a point near the reference face is carried by its closest
    reference triangle (barycentric on the deformed triangle, plus the normal offset)."""

    def __init__(self, ref_v: np.ndarray, ref_f: np.ndarray, deformed: np.ndarray, *, cache: bool = False) -> None:
        # cache=True: (ref_v, ref_f) is a fixed mesh (the reference patch): keep its locator per process.
        if cache:
            self.loc, self.n0 = _cached_source(ref_v, ref_f)
        else:
            self.loc, self.n0 = SurfaceLocator(ref_v, ref_f), _normals(ref_v, ref_f)
        self.f = ref_f
        self.x = deformed
        self.n1 = _normals(deformed, ref_f)

        self.boundary = _boundary_triangles(ref_f)
        self.fallback = None  # a smooth warp for points beyond the patch's boundary

    def __call__(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        cl, tri, bary, _ = self.loc.query(p)
        f = self.f[tri]
        b0, b1, b2 = bary[:, :1], bary[:, 1:2], bary[:, 2:]
        f0, f1, f2 = f[:, 0], f[:, 1], f[:, 2]

        def interp(a: np.ndarray) -> np.ndarray:  # (bary[:, :, None] * a[f]).sum(1), the same sums
            return b0 * a[f0] + b1 * a[f1] + b2 * a[f2]

        n0 = interp(self.n0)
        n1 = interp(self.n1)
        off = ((p - cl) * n0).sum(1, keepdims=True)
        out = interp(self.x) + off * n1
        if self.fallback is not None:
            out_b = self.boundary[tri]
            if out_b.any():
                out[out_b] = self.fallback(p[out_b])
        return out


def smooth_warp(src: np.ndarray, dst: np.ndarray, iod: float, *, centers: int = 100, sigma: float = 0.35,
                smoothing: float = 1e-2, pairs: int = 1200) -> RBFWarp:
    """A smooth Gaussian RBF through dense pairs (for extrapolation beyond the deformed patch)."""
    cidx = farthest_point_subset(src, centers)
    sub = np.random.default_rng(0).choice(len(src), min(len(src), pairs), replace=False)
    return RBFWarp(src[sub], dst[sub], kernel="gaussian", sigma=sigma * iod, centers=src[cidx], smoothing=smoothing)


_OPS: dict = {}


def _mesh_operators(faces: np.ndarray, n: int, bending: bool):
    """(edge regulariser (n, n) csr scaled to unit mean diagonal, vertex-from-face sum (n, m) csr),
    cached per triangle array."""
    import scipy.sparse as sp

    key = (id(faces), n, bending)
    hit = _OPS.get(key)
    if hit is not None and hit[0] is faces:
        return hit[1], hit[2]
    e = _edges(faces)
    m = len(e)
    g = sp.csr_matrix((np.r_[np.ones(m), -np.ones(m)], (np.r_[np.arange(m), np.arange(m)], np.r_[e[:, 0], e[:, 1]])),
                      shape=(m, n))
    lap = (g.T @ g).tocsr()
    reg = (lap.T @ lap).tocsr() if bending else lap
    reg = (reg / (reg.diagonal().mean() + 1e-30)).tocsr()
    k = len(faces)
    vf = sp.csr_matrix((np.ones(3 * k), (faces.T.ravel(), np.tile(np.arange(k), 3))), shape=(n, k))
    if len(_OPS) > 8:
        _OPS.clear()
    _OPS[key] = (faces, reg, vf)
    return reg, vf


def _pcg(a, b: np.ndarray, x: np.ndarray, *, tol: float = 1e-7, maxiter: int = 300) -> np.ndarray:
    """Jacobi-preconditioned conjugate gradients on the columns of ``b`` (n, k) at once, from ``x``
    (updates in place in preallocated buffers).

    The columns are held as rows ((k, n), contiguous): a column's dot product is one ``einsum``
    along a row (8 us for three rows of 2963 at 12k, against 50 us for the running sum that
    reproduced the (n, k) layout's order of addition; the answers differ in the last bits only),
    and the product by ``a`` is one sparse product per row."""
    dinv = 1.0 / a.diagonal()
    k = b.shape[1]
    bt = np.ascontiguousarray(b.T, dtype=np.float64)
    xt = np.array(np.asarray(x, dtype=np.float64).T, order="C")
    tmp = np.empty_like(bt)

    def matvec(u: np.ndarray, out: np.ndarray) -> np.ndarray:
        for c in range(k):
            out[c] = a @ u[c]
        return out

    def rowdot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.einsum("ij,ij->i", u, v)

    r = bt - matvec(xt, np.empty_like(bt))
    z = r * dinv
    p = z.copy()
    ap = np.empty_like(bt)
    rz = rowdot(r, z)
    stop = tol * tol * max(float((b * b).sum()), 1e-300)
    for _ in range(maxiter):
        if float(np.vdot(r, r)) <= stop:
            break
        matvec(p, ap)
        alpha = (rz / np.maximum(rowdot(p, ap), 1e-300))[:, None]
        np.multiply(p, alpha, out=tmp)
        xt += tmp
        np.multiply(ap, alpha, out=tmp)
        r -= tmp
        np.multiply(r, dinv, out=z)
        rz_new = rowdot(r, z)
        p *= (rz_new / np.maximum(rz, 1e-300))[:, None]
        p += z
        rz = rz_new
    return np.ascontiguousarray(xt.T)


class _VertexPlanes:
    """Approximate closest points on a mesh: the nearest vertex's tangent plane (fast, for the
    iterations; exact closest points are taken in the last one)."""

    def __init__(self, loc: SurfaceLocator, vertex_normals_: np.ndarray | None = None) -> None:
        v, f = loc.vertices, loc.faces
        self.ids = loc.vtree_ids
        self.tree = loc.vtree
        self.p = v[self.ids]
        vn = vertex_normals(v, f) if vertex_normals_ is None else vertex_normals_
        self.n = vn[self.ids]
        self.boundary = _boundary(f, len(v))[1][self.ids]

    def query(self, x: np.ndarray, nx: np.ndarray | None = None, mu: float = 0.0, k: int = 8):
        """Pairs for the points ``x`` (n, 3): (closest points, their normals, distances, on the
        target's boundary, distance to the vertex used). With ``nx`` (the points' normals) and
        ``mu`` > 0: the vertex among the ``k`` nearest minimising ``d^2 + (mu (1 - cos))^2``."""
        if mu > 0 and nx is not None:
            # The nearest vertex wins unless the second nearest is nearer than the nearest's cost
            # (every other cost is at least its squared distance): only those points (10-25 % of
            # the patch per round) need all k neighbours. The same choice as the argmin over the
            # k nearest, in half the time.
            k = max(1, min(k, self.tree.n))
            d2, j2 = self.tree.query(x, k=2) if k >= 2 else (None, None)
            if d2 is None:
                d, j = self.tree.query(x)
            else:
                d, j = d2[:, 0].copy(), j2[:, 0].copy()
                cost1 = d ** 2 + (mu * (1.0 - (self.n[j] * nx).sum(1))) ** 2
                hard = np.flatnonzero(d2[:, 1] ** 2 < cost1)
                if len(hard):
                    dk, jk = self.tree.query(x[hard], k=k)
                    cost = dk ** 2 + (mu * (1.0 - (self.n[jk] * nx[hard][:, None, :]).sum(2))) ** 2
                    b = np.argmin(cost, axis=1)
                    r = np.arange(len(hard))
                    d[hard], j[hard] = dk[r, b], jk[r, b]
        else:
            d, j = self.tree.query(x)
        n = self.n[j]
        cl = x - ((x - self.p[j]) * n).sum(1, keepdims=True) * n
        return cl, n, np.linalg.norm(cl - x, axis=1), self.boundary[j], d


def mesh_nicp(ref_v: np.ndarray, ref_f: np.ndarray, x0: np.ndarray, tar_locator: SurfaceLocator,
              tar_face_normals: np.ndarray, tar_pts: np.ndarray, tar_normals: np.ndarray,
              anchors_src: np.ndarray, anchors_tar: np.ndarray, iod: float, *,
              schedule=NICP_SCHEDULE, reverse_weight: float = 0.5, bending: bool = False, fast: bool = True,
              tar_vertex_normals: np.ndarray | None = None, anchor_weights: np.ndarray | None = None,
              start: np.ndarray | None = None, exact_last: bool = True) -> tuple[np.ndarray, float]:
    """Deform the reference face mesh ``(ref_v, ref_f)``, starting at ``x0``, onto the target.

    Minimises  sum_i w_i |x_i - c_i|^2 + reverse pairs + beta sum_l |B_l x - t_l|^2
               + alpha sum_(i,j) in edges |(x_i - x0_i) - (x_j - x0_j)|^2
    with c_i the closest target point (pairs dropped when far, on the target's boundary or with
    normals that disagree), for a decreasing stiffness alpha (coarse to fine). Point-to-point, so the
    three coordinates share one sparse system per iteration (conjugate gradients, warm-started).

    ``tar_vertex_normals`` (optional): the target's unit vertex normals
    (:func:`rigging.geometry.vertex_normals` of the locator's mesh), if the caller has them.
    ``anchor_weights`` (optional, (len(anchors_src),)): each anchor's weight relative to the
    others (default all 1); the schedule's landmark weight scales them all.
    ``start`` (optional, (n, 3)): where the vertices start (default ``x0``); the stiffness still
    measures the deformation from ``x0``, so a schedule can be split over two calls, the second
    starting where the first ended (with new anchors; the first with ``exact_last=False``, as the
    exact pairing of :data:`NICP_EXACT_EDGE_IOD` is for the last round).

    Returns (deformed vertices (n, 3), median closest distance / iod).
    """
    import scipy.sparse as sp

    n = len(ref_v)
    reg, vf = _mesh_operators(ref_f, n, bending)
    reg_x0 = reg @ x0
    bnd_t = _boundary(tar_locator.faces, len(tar_locator.vertices))[0]
    exact_last = exact_last and median_edge_length(tar_locator.vertices, tar_locator.faces) > NICP_EXACT_EDGE_IOD * iod
    planes = _VertexPlanes(tar_locator, tar_vertex_normals) if fast else None
    # landmarks as barycentric rows on the reference mesh
    if len(anchors_src) and any(s[1] > 0 for s in schedule):
        _, atri, abary, ad = _cached_source(ref_v, ref_f)[0].query(anchors_src)
        keep = ad < 0.05 * iod
        rows = np.repeat(np.arange(keep.sum()), 3)
        bm = sp.csr_matrix((abary[keep].ravel(), (rows, ref_f[atri[keep]].ravel())), shape=(keep.sum(), n))
        at = anchors_tar[keep]
        aw = np.ones(int(keep.sum())) if anchor_weights is None else np.asarray(anchor_weights, dtype=np.float64)[keep]
    else:
        bm, at, aw = sp.csr_matrix((0, n)), np.zeros((0, 3)), np.zeros(0)
    btb = (bm.T @ sp.diags(aw) @ bm).tocsr()
    bta = bm.T @ (aw[:, None] * at)
    x = (x0 if start is None else start).copy()
    lim = MAX_PAIR_DISTANCE * iod
    steps = [(a, b) for a, b, k in schedule for _ in range(k)]
    # The system matrix diag(w) + alpha reg (+ lw btb), assembled on one fixed pattern (reg's, with
    # btb's; every patch vertex has edges, so the diagonal is stored) instead of sparse sums per
    # iteration: the same entries, added in the same order.
    reg.sum_duplicates()  # canonical: sorted, one entry per position
    rrow = np.repeat(np.arange(n), np.diff(reg.indptr))
    on_diag = reg.indices == rrow
    fast_a = int(on_diag.sum()) == n and (reg.diagonal() != 0).all()
    if fast_a:
        btb.sum_duplicates()
        if btb.nnz:
            pat = (abs(reg) + abs(btb)).tocsr()
            pat.sum_duplicates()
        else:
            pat = reg
        pkey = np.repeat(np.arange(n), np.diff(pat.indptr)) * n + pat.indices
        reg_pos = np.searchsorted(pkey, rrow * n + reg.indices)
        btb_pos = np.searchsorted(pkey, np.repeat(np.arange(n), np.diff(btb.indptr)) * n + btb.indices)
        diag_pos = reg_pos[on_diag]
    lim0 = lim
    for it, (alpha, beta) in enumerate(steps):
        lim = lim0 * (COARSE_PAIR_SCALE if alpha >= COARSE_PAIR_STIFFNESS else 1.0)
        fn = face_cross(x, ref_f)
        nx = vf @ fn
        nx /= np.linalg.norm(nx, axis=1, keepdims=True) + 1e-30
        if planes is not None and (it < len(steps) - 1 or not exact_last):
            cl, tn, d, on_b, dv = planes.query(x, nx, NICP_COMPAT_MU_IOD * iod)
            cos = (tn * nx).sum(1)
            w = ((dv < lim) & (cos > MIN_NORMAL_COS) & ~on_b).astype(np.float64)
        else:
            cl, tri, _, d = tar_locator.query(x)
            cos = (tar_face_normals[tri] * nx).sum(1)
            w = ((d < lim) & (cos > MIN_NORMAL_COS) & ~bnd_t[tri]).astype(np.float64)
        rhs = w[:, None] * cl
        diag = w.copy()
        if reverse_weight > 0 and len(tar_pts):
            d2, j = KDTree(x).query(tar_pts)
            ok2 = (d2 < lim) & ((tar_normals * nx[j]).sum(1) > MIN_NORMAL_COS)
            jj = j[ok2]
            cnt = np.bincount(jj, minlength=n).astype(np.float64)
            acc = np.stack([np.bincount(jj, tar_pts[ok2, k], minlength=n) for k in range(3)], axis=1)
            sc = reverse_weight * n / max(ok2.sum(), 1)
            diag += sc * cnt
            rhs += sc * acc
        lw = beta * n / max(len(at), 1)
        anchored = lw > 0 and len(at)
        b = rhs + alpha * reg_x0 + 1e-6 * x
        if anchored:
            b = b + lw * bta
        if fast_a:
            data = np.zeros(pat.nnz)
            data[reg_pos] = alpha * reg.data
            data[diag_pos] += diag + 1e-6
            if anchored:
                data[btb_pos] += lw * btb.data
            a = sp.csr_matrix((data, pat.indices, pat.indptr), shape=reg.shape)
        else:
            a = sp.diags(diag + 1e-6) + alpha * reg
            if anchored:
                a = a + lw * btb
            a = a.tocsr()
        x = _pcg(a, b, x, tol=PCG_TOL)
    # residual: the last round's pair distances (before its small final step; to the target's
    # vertices' tangent planes where its last round was not exact)
    return x, float(np.median(d[w > 0]) / iod) if (w > 0).any() else float("inf")


def patch_caches(v: np.ndarray, f: np.ndarray) -> dict:
    """What this module keeps per process about the fixed mesh ``(v, f)`` (the reference patch): its
    stiffness operators, closest-point locator and normals, boundary, built now, as a dict that
    :func:`adopt_patch_caches` registers again in another process (rigging.refcache stores it)."""
    f = np.asarray(f)
    return {"v": v, "f": f, "ops": _mesh_operators(f, len(v), False), "source": _cached_source(v, f),
            "boundary": _boundary(f, int(f.max()) + 1 if len(f) else 0)}


def adopt_patch_caches(c: dict) -> None:
    """Register :func:`patch_caches`' result (read back from disk) as this process's caches of its
    mesh, so that the refinement finds them as if it had built them."""
    v, f = c["v"], c["f"]
    _OPS[(id(f), len(v), False)] = (f, *c["ops"])
    _WARP_SRC[(id(v), id(f))] = (v, f, *c["source"])
    _BOUNDARY[(id(f), len(f), int(f.max()) + 1 if len(f) else 0)] = (f, *c["boundary"])


_SUBMESH: dict = {}


def face_submesh(vertices: np.ndarray, faces: np.ndarray, keep_vertices: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (k, 3), triangles (t, 3) local, their indices in ``faces`` (t,)) of the
    triangles whose corners all lie in ``keep_vertices``; cached per input arrays."""
    key = (id(vertices), id(faces), len(keep_vertices), int(np.sum(keep_vertices)))
    hit = _SUBMESH.get(key)
    if hit is not None and hit[0] is vertices:
        return hit[1], hit[2], hit[3]
    mask = np.zeros(len(vertices), bool)
    mask[keep_vertices] = True
    kept = np.flatnonzero(mask[faces].all(1))
    tris = faces[kept]
    used = np.unique(tris)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    out = (vertices[used].copy(), remap[tris], kept)
    if len(_SUBMESH) > 4:
        _SUBMESH.clear()
    _SUBMESH[key] = (vertices, *out)
    return out
