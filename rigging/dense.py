"""Dense registration (paper section 6.1): crop the target to the face, warp its vertices into the
source, and project them onto the source surface.

Projection: the paper's spherical projection about the head centre (each warped vertex is pushed
along the ray from the centre through it onto the source skin), with the closest point where the ray
misses; or the closest point on the source surface alone.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rigging.kdtree import KDTree
from rigging.depth import rasterize_depth
from rigging.geometry import SurfaceLocator, cross3

#: Crop radius: target vertices farther than this from every landmark (fraction of the IOD) leave
#: the face and follow ``head`` (the paper: "the distance between the two eyes is a good value").
CROP_IOD = 1.0

#: Above this many face vertices, the warp is evaluated at this many of them and its displacement
#: interpolated at the rest (:func:`warp_points`): the warp is smooth on the scale of the landmark
#: spacing, far coarser than a dense mesh's vertices.
WARP_SAMPLES = 10000

#: Angular resolution of the spherical projection map (pixels over 180 degrees).
SPHERE_PIXELS = 512


@dataclass
class DenseMatch:
    """Per target vertex (cropped ones included, flagged): the source triangle and point.

    Attributes
    ----------
    inside : (n,) bool        vertices inside the face crop
    distance_iod : (n,) float distance to the nearest landmark, fraction of the IOD
    tri : (n,) int64          source triangle (-1 outside the crop)
    point : (n, 3) float64    point on the source triangle
    warped : (n, 3) float64   warped target vertices (source frame)
    """

    inside: np.ndarray
    distance_iod: np.ndarray
    tri: np.ndarray
    point: np.ndarray
    warped: np.ndarray


def crop_to_face(vertices: np.ndarray, landmarks: np.ndarray, iod: float, *, radius_iod: float = CROP_IOD
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(inside (n,) bool, distance to the nearest landmark over the IOD (n,)).

    Distances are exact up to ``radius_iod``; beyond it they read inf (outside the crop, where only
    "outside" matters).
    """
    d, _ = KDTree(landmarks).query(vertices, distance_upper_bound=radius_iod * iod)
    d = d / iod
    return d < radius_iod, d


def warp_points(warp, points: np.ndarray, *, max_points: int = WARP_SAMPLES, seed: int = 0) -> np.ndarray:
    """``warp(points)`` (k, 3), exactly up to ``max_points`` points; beyond, the displacement
    ``warp(x) - x`` is evaluated at ``max_points`` of them (seeded choice) and interpolated at the
    others by inverse-distance weighting of their 4 nearest evaluated points."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) <= max_points:
        return np.asarray(warp(p), dtype=np.float64)
    pick = np.sort(np.random.default_rng(seed).choice(len(p), max_points, replace=False))
    disp = np.asarray(warp(p[pick]), dtype=np.float64) - p[pick]
    d, nn = KDTree(p[pick]).query(p, k=4)
    w = 1.0 / np.maximum(d, 1e-12)
    exact = d[:, 0] < 1e-12
    w[exact] = 0.0
    w[exact, 0] = 1.0
    w /= w.sum(1, keepdims=True)
    return p + np.einsum("kn,knd->kd", w, disp[nn])


class SphericalProjector:
    """Spherical projection onto a source mesh about ``center`` (paper 6.1).

    The source is rasterised once in (longitude, latitude) with the radius as depth, which gives the
    triangle each ray from the centre meets first; the exact hit is then found on that triangle.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, center: np.ndarray, *,
                 pixels: int = SPHERE_PIXELS) -> None:
        self.v = np.asarray(vertices, dtype=np.float64)
        self.f = np.asarray(faces, dtype=np.int64)
        self.c = np.asarray(center, dtype=np.float64)
        q = self.v - self.c
        lon = np.arctan2(q[:, 0], q[:, 2])
        lat = np.arctan2(q[:, 1], np.hypot(q[:, 0], q[:, 2]))
        r = np.linalg.norm(q, axis=1)
        # Front half-space only: triangles across the seam at the back would span the map.
        span = np.ptp(lon[self.f], axis=1)
        keep = span < np.pi / 2
        self.bounds = ((-np.pi, np.pi), (-np.pi / 2, np.pi / 2))
        self.size = (pixels, 2 * pixels)
        _, self.tri = rasterize_depth(np.column_stack([lon, lat, -r]), self.f[keep], self.bounds, self.size)
        kept = np.flatnonzero(keep)
        self.tri = np.where(self.tri >= 0, kept[np.clip(self.tri, 0, None)], -1)
        self.locator = SurfaceLocator(self.v, self.f)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(k, 3) -> (triangle (k,), point (k, 3), hit by the ray (k,) bool)."""
        p = np.asarray(points, dtype=np.float64)
        q = p - self.c
        lon = np.arctan2(q[:, 0], q[:, 2])
        lat = np.arctan2(q[:, 1], np.hypot(q[:, 0], q[:, 2]))
        h, w = self.size
        j = np.clip(((lon + np.pi) / (2 * np.pi) * w - 0.5).round().astype(np.int64), 0, w - 1)
        i = np.clip(((np.pi / 2 - lat) / np.pi * h - 0.5).round().astype(np.int64), 0, h - 1)
        tri = self.tri[i, j]
        hit = tri >= 0
        point = np.zeros_like(p)
        if hit.any():
            t = tri[hit]
            a, b, c = self.v[self.f[t, 0]], self.v[self.f[t, 1]], self.v[self.f[t, 2]]
            d = q[hit]
            n = cross3(b - a, c - a)
            den = (n * d).sum(1)
            s = np.divide(((a - self.c) * n).sum(1), den, out=np.full(len(d), np.nan), where=np.abs(den) > 1e-30)
            x = self.c + s[:, None] * d
            good = np.isfinite(s) & (s > 0)
            # Clip into the triangle (the map's pixel may see a neighbour of the exact triangle).
            from rigging.geometry import closest_point_on_triangles

            xx = np.where(good[:, None], x, p[hit])
            cl, _ = closest_point_on_triangles(xx, a, b, c)
            point[hit] = cl
            hit_idx = np.flatnonzero(hit)
            hit[hit_idx[~good]] = False
        miss = ~hit
        if miss.any():
            cl, t, _, _ = self.locator.query(p[miss])
            point[miss] = cl
            tri = tri.copy()
            tri[miss] = t
        return tri, point, hit


def project_closest(locator, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest point on the source: (triangle (k,), point (k, 3)).

    ``locator``: a :class:`ClosestProjector` (fast) or a :class:`rigging.geometry.SurfaceLocator`.
    """
    if isinstance(locator, ClosestProjector):
        return locator.project(points)
    cl, tri, _, _ = locator.query(points)
    return tri, cl


_PROJECTORS: dict[int, tuple] = {}


def closest_projector(vertices: np.ndarray, faces: np.ndarray) -> "ClosestProjector":
    """A :class:`ClosestProjector` of the source mesh, built once per (vertices, faces) pair."""
    key = (id(vertices), id(faces))
    hit = _PROJECTORS.get(key)
    if hit is not None and hit[0] is vertices and hit[1] is faces:
        return hit[2]
    if len(_PROJECTORS) > 4:
        _PROJECTORS.clear()
    proj = ClosestProjector(vertices, faces)
    _PROJECTORS[key] = (vertices, faces, proj)
    return proj


#: Barycentric sample points inside every source triangle of :class:`ClosestProjector` (the
#: centroid and one point towards each corner): each sample belongs to one triangle.
_SAMPLE_BARY = np.array([[1 / 3, 1 / 3, 1 / 3], [2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3]])


def _triangle_samples(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m * 4, 3) the :data:`_SAMPLE_BARY` points of every triangle, triangle by triangle: the same
    sums as ``np.einsum("sk,mkd->msd", _SAMPLE_BARY, vertices[faces])``, a quarter of the time."""
    v0, v1, v2 = (np.take(vertices, np.ascontiguousarray(faces[:, c]), axis=0) for c in range(3))
    out = np.empty((len(faces), len(_SAMPLE_BARY), 3))
    for s, (a, b, c) in enumerate(_SAMPLE_BARY):
        out[:, s] = a * v0 + b * v1 + c * v2
    return out.reshape(-1, 3)


#: :class:`ClosestProjector` answers exactly (the slower full search) for points farther from the
#: surface than this share of the longest edge of the triangle found.
FAR_SHARE = 0.5


class ClosestProjector:
    """(Nearly) closest point on a fixed source mesh, fast for many queries.

    A query takes the triangle of its nearest sample (points inside every triangle) and that
    triangle's edge neighbours (4 candidates) and returns the closest point among them. Where the
    exact closest triangle is another one around a vertex, the point returned lies on an edge next
    to it (off by a fraction of a triangle): harmless for weight transfer, whose correspondences are
    only as good as the registration. Points far from the surface (:data:`FAR_SHARE`) take the exact
    search of :class:`rigging.geometry.SurfaceLocator`.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        self.v = np.asarray(vertices, dtype=np.float64)
        self.f = np.asarray(faces, dtype=np.int64)
        pts = _triangle_samples(self.v, self.f)
        self.sample_tri = np.repeat(np.arange(len(self.f)), len(_SAMPLE_BARY))
        self.tree = KDTree(pts)
        self.cand = _edge_neighbours(self.f)  # (m, 4)
        t = self.v[self.f]
        self.size = np.linalg.norm(t - np.roll(t, 1, axis=1), axis=2).max(1)  # longest edge (m,)
        self._exact = None

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(k, 3) -> (triangle (k,), closest point (k, 3))."""
        from rigging.geometry import closest_point_on_triangles

        p = np.asarray(points, dtype=np.float64)
        if len(p) == 0:
            return np.zeros(0, np.int64), np.zeros((0, 3))
        _, si = self.tree.query(p)
        cand = self.cand[self.sample_tri[si]]  # (k, 4)
        m = cand.shape[1]
        f = self.f[cand.ravel()]
        pp = np.repeat(p, m, axis=0)
        cl, _ = closest_point_on_triangles(pp, self.v[f[:, 0]], self.v[f[:, 1]], self.v[f[:, 2]])
        d = ((cl - pp) ** 2).sum(1).reshape(len(p), m)
        best = np.argmin(d, axis=1)
        rows = np.arange(len(p)) * m + best
        tri, point = cand[np.arange(len(p)), best], cl[rows]
        # Far from the surface (over half a triangle), the nearest sample can belong to another
        # sheet: those few points take the exact search.
        far = d[np.arange(len(p)), best] > (FAR_SHARE * self.size[tri]) ** 2
        if far.any():
            if self._exact is None:
                self._exact = SurfaceLocator(self.v, self.f)
            c2, t2, _, _ = self._exact.query(p[far])
            tri[far], point[far] = t2, c2
        return tri, point


def _edge_neighbours(faces: np.ndarray) -> np.ndarray:
    """(m, 4): each triangle, then the triangles across its three edges (itself where none)."""
    f = np.asarray(faces, dtype=np.int64)
    m = len(f)
    n = int(f.max()) + 1 if m else 0
    e = np.sort(np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1), axis=2)  # (m, 3, 2)
    key = (e[..., 0] * n + e[..., 1]).ravel()
    owner = np.repeat(np.arange(m), 3)
    order = np.argsort(key, kind="stable")
    ks, os_ = key[order], owner[order]
    out = np.repeat(np.arange(m)[:, None], 4, axis=1)
    same = ks[1:] == ks[:-1]
    a, b = os_[:-1][same], os_[1:][same]  # pairs sharing an edge
    # Each triangle has at most 3 neighbours (non-manifold edges: the first ones).
    src = np.r_[a, b]
    dst = np.r_[b, a]
    o = np.argsort(src, kind="stable")
    src, dst = src[o], dst[o]
    start = np.searchsorted(src, np.arange(m))
    rank = np.arange(len(src)) - start[src]
    ok = rank < 3
    out[src[ok], 1 + rank[ok]] = dst[ok]
    return out


#: Normal-compatible correspondences (:func:`compatible_match`, beyond the paper): a normal
#: mismatch of ``1 - cos`` costs as much as ``COMPAT_MU_IOD * (1 - cos)`` of distance.
COMPAT_MU_IOD = 0.05
#: Candidate triangles per query: those of its nearest surface samples on the mesh.
COMPAT_K = 16
#: Queries farther than this (IOD) from the mesh keep the plain projection.
COMPAT_MAX_IOD = 0.05


def compatible_match(points: np.ndarray, normals: np.ndarray, mesh_v: np.ndarray, mesh_f: np.ndarray,
                     iod: float, *, mu_iod: float | None = None, k: int = COMPAT_K,
                     max_iod: float = COMPAT_MAX_IOD) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The point of the mesh ``(mesh_v, mesh_f)`` that best matches each point and its normal.

    Among the triangles near each point (those of its ``k`` nearest surface samples), the one
    minimising ``d^2 + (mu (1 - n . n_tri))^2`` wins, ``d`` the distance to its closest point and
    ``mu`` :data:`COMPAT_MU_IOD` IODs. Where two sheets touch (closed lips), the closest point can
    be on the other sheet, facing the other way; this one is not.

    Returns (triangle (k,), barycentric (k, 3), ok (k,) bool: within ``max_iod`` of the mesh).
    """
    from rigging.geometry import closest_point_on_triangles, face_normals

    mu = (COMPAT_MU_IOD if mu_iod is None else mu_iod) * iod
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if len(p) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0, bool)
    fn = face_normals(mesh_v, mesh_f)
    samples = _triangle_samples(mesh_v, mesh_f)
    owner = np.repeat(np.arange(len(mesh_f)), len(_SAMPLE_BARY))
    k = min(k, len(samples))
    _, si = KDTree(samples).query(p, k=k)
    cand = owner[si.reshape(len(p), k)]  # repeats are harmless
    f = mesh_f[cand.ravel()]
    pp = np.repeat(p, k, axis=0)
    cl, bary = closest_point_on_triangles(pp, mesh_v[f[:, 0]], mesh_v[f[:, 1]], mesh_v[f[:, 2]])
    d2 = ((cl - pp) ** 2).sum(1).reshape(len(p), k)
    cos = (fn[cand] * n[:, None, :]).sum(2)
    best = np.argmin(d2 + (mu * (1.0 - cos)) ** 2, axis=1)
    rows = np.arange(len(p)) * k + best
    ok = d2.min(1) < (max_iod * iod) ** 2
    return cand[np.arange(len(p)), best], bary[rows], ok
