"""Where a dot's image centre lies off the image of its centre: the eccentricity of dots on curved skin.

A marker dot is a disc of ink on the skin. Its image is not centred on the image of the disc's centre:
the skin curves away, and the half of the dot that faces the camera less is foreshortened more, so
the image's centroid (what :func:`tracking.markers.refine_markers` measures) lies toward the half
that faces the camera (for a dot of radius r on skin of curvature radius R seen at angle theta, by
about r^2 sin(theta) / 2R; perspective adds a little). At the side of the nose, the chin or the jaw
that is a few tenths of a pixel at 640 x 480, the largest part of the error of a well-tracked dot.
(In photogrammetry, the "eccentricity error" of circular targets.)

:class:`DotEccentricity` predicts that offset from the target's skin: it samples each marker's
dot on the target's rest surface (ink within the dot radius of the marker site, as the synthetic
renderer paints it), turns the samples with the head pose, projects them with the tracker's
camera, and takes the centroid of their image (each sample weighted by its projected area) minus
the image of the site. The tracker subtracts it from the measured centroid.

:class:`DotSkin` does the same for the skin as the expression moves it: a dot on skin stretched
unevenly (the upper lid as it closes, a lip pulled) is no longer a disc but a teardrop, whose
centroid lies off its centre by a pixel or two. The dot's ink is the pieces of the rest triangles
its disc covers, skinned by the target's FP joints (translations by the tracked FP offsets); the
tracker predicts the centroid offset of that deformed dot.

The prediction holds only as far as the performer's skin under each dot is shaped like the
target's. :meth:`DotEccentricity.agreement` checks that on the neutral frame: the dots'
measured elongation (second moments) against the predicted one; the tracker scales the
correction by it, so dots that are round where the model expects them foreshortened (a flat dot
face, or a face unlike the target's) get no correction.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from tracking.headpose import HeadPose, project

#: Sample spacing on the dot, in dot radii.
SAMPLE_STEP_RADII = 0.2


def dot_samples(
    vertices: np.ndarray, faces: np.ndarray, sites: np.ndarray, radius: float, *, step: float | None = None
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Points of each dot's ink on the rest surface: those of the triangles near each site (the
    centroids of a regular split of each triangle, no coarser than ``step``; default
    :data:`SAMPLE_STEP_RADII` of ``radius``) within ``radius`` of it.

    Returns, per site, (offsets (s, 3) from the site, rig units; areas (s,); unit normals (s, 3);
    distances (s,) from the site; triangles (s,); barycentric (u, w) (s, 2) in them), nearest first.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(p1 - p0, p2 - p0)
    double_area = np.linalg.norm(cross, axis=1)
    unit = cross / np.maximum(double_area, 1e-300)[:, None]
    centroids = (p0 + p1 + p2) / 3.0
    longest = np.max(np.linalg.norm(np.stack([p1 - p0, p2 - p1, p0 - p2]), axis=2), axis=0)
    out = []
    for site in np.asarray(sites, dtype=np.float64):
        near = np.flatnonzero(np.linalg.norm(centroids - site, axis=1) <= radius + longest)
        if len(near) == 0:
            out.append((np.zeros((1, 3)), np.zeros(1), np.array([[0.0, 0.0, 1.0]]), np.zeros(1), np.full(1, -1), np.zeros((1, 2))))
            continue
        pts, wts, nrm, tris, uws = [], [], [], [], []
        per = np.maximum(np.ceil(longest[near] / (step or SAMPLE_STEP_RADII * radius)).astype(int), 1)
        for steps in np.unique(per):  # triangles split alike, together
            tri = near[per == steps]
            u, w = _split(int(steps))
            q = p0[tri, None] + u[None, :, None] * (p1 - p0)[tri, None] + w[None, :, None] * (p2 - p0)[tri, None]
            inside = ((q - site) ** 2).sum(axis=2) <= radius**2  # (t, g)
            t_idx, g_idx = np.nonzero(inside)
            pts.append(q[inside] - site)
            wts.append(0.5 * double_area[tri][t_idx] / len(u))
            nrm.append(unit[tri][t_idx])
            tris.append(tri[t_idx])
            uws.append(np.column_stack([u[g_idx], w[g_idx]]))
        o = np.vstack(pts)
        dist = np.sqrt((o * o).sum(axis=1))
        order = np.argsort(dist, kind="stable")  # nearest first: a smaller dot is a prefix
        out.append((o[order], np.concatenate(wts)[order], np.vstack(nrm)[order], dist[order],
                    np.concatenate(tris)[order], np.vstack(uws)[order]))
    return out


def _split(steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric (u, w) of the centroids of the upward sub-triangles of a triangle split in
    ``steps`` along each edge (equal areas)."""
    a, b = np.meshgrid(np.arange(steps), np.arange(steps), indexing="ij")
    keep = a + b <= steps - 1
    return (a[keep] + 1.0 / 3.0) / steps, (b[keep] + 1.0 / 3.0) / steps


def pack_dots(samples: list[tuple[np.ndarray, ...]], radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each dot's samples (:func:`dot_samples`, possibly of a larger radius) within ``radius`` of its
    site, merged into cells (:func:`_clusters`) and padded into (k, s, 3) offsets, (k, s) weights
    (zero in the padding) and (k, s, 3) normals."""
    k = len(samples)
    if k == 0:
        return np.zeros((0, 1, 3)), np.zeros((0, 1)), np.zeros((0, 1, 3))
    # the samples are nearest first: each dot's within the radius are a prefix
    ends = [int(np.searchsorted(smp[3], radius, side="right")) for smp in samples]
    o = np.concatenate([a[:e] for (a, *_), e in zip(samples, ends)])
    w = np.concatenate([b[:e] for (_, b, *_), e in zip(samples, ends)])
    n = np.concatenate([c[:e] for (_, _, c, *_), e in zip(samples, ends)])
    dot = np.repeat(np.arange(k), ends)
    cell = _cells(o, w, n, dot, k, radius)
    n_cells = CLUSTER_RINGS * CLUSTER_SECTORS
    key = dot * n_cells + cell
    size = k * n_cells
    cw = np.bincount(key, w, size)
    used = (cw > 0).reshape(k, n_cells)
    mean = np.stack([np.bincount(key, w * o[:, i], size) for i in range(3)], axis=1)
    nrm = np.stack([np.bincount(key, w * n[:, i], size) for i in range(3)], axis=1)
    mean = mean / np.where(cw > 0, cw, 1.0)[:, None]
    nrm = nrm / np.maximum(np.sqrt((nrm * nrm).sum(axis=1)), 1e-300)[:, None]
    # each dot's used cells, in cell order, at the front of its row; a dot with none gets one
    # empty sample facing the camera
    s = max(int(used.sum(axis=1).max()), 1)
    order = np.argsort(~used, axis=1, kind="stable")[:, :s]
    take = order + (np.arange(k) * n_cells)[:, None]
    keep = np.take_along_axis(used, order, axis=1)
    offsets = np.where(keep[..., None], mean[take], 0.0)
    weights = np.where(keep, cw[take], 0.0)
    normals = np.where(keep[..., None], nrm[take], np.array([0.0, 0.0, 1.0]))
    return offsets, weights, normals


def _cells(o: np.ndarray, w: np.ndarray, n: np.ndarray, dot: np.ndarray, k: int, radius: float) -> np.ndarray:
    """(N,) ring-and-sector cell of each sample in its dot's tangent plane (:data:`CLUSTER_RINGS`
    rings of equal area, :data:`CLUSTER_SECTORS` sectors), the plane normal to the dot's
    area-weighted mean normal; all dots (``dot`` (N,) of ``k``) at once."""
    mean_n = np.stack([np.bincount(dot, w * n[:, i], k) for i in range(3)], axis=1)
    mean_n /= np.maximum(np.sqrt(np.einsum("ij,ij->i", mean_n, mean_n)), 1e-300)[:, None]
    nx, ny, nz = mean_n.T
    # n x (0, 1, 0), or n x (1, 0, 0) for a normal near the y axis
    side = np.abs(ny) < 0.9
    e1 = np.where(side[:, None], np.column_stack([-nz, np.zeros(k), nx]), np.column_stack([np.zeros(k), nz, -ny]))
    e1 /= np.maximum(np.sqrt(np.einsum("ij,ij->i", e1, e1)), 1e-300)[:, None]
    e2 = np.cross(mean_n, e1)
    counts = np.bincount(dot, minlength=k)
    u = np.einsum("ij,ij->i", o, np.repeat(e1, counts, axis=0))
    v = np.einsum("ij,ij->i", o, np.repeat(e2, counts, axis=0))
    ring = np.minimum((CLUSTER_RINGS * (u**2 + v**2) / radius**2).astype(int), CLUSTER_RINGS - 1)
    sector = ((np.arctan2(v, u) + np.pi) / (2 * np.pi) * CLUSTER_SECTORS).astype(int) % CLUSTER_SECTORS
    return ring * CLUSTER_SECTORS + sector


#: Each dot's samples are merged into this many rings of equal area and sectors (their area-weighted
#: means): the prediction is a smooth average, and 24 points per dot keep it well under a 0.01 px
#: change while making it 20 times cheaper per frame.
CLUSTER_RINGS = 3
CLUSTER_SECTORS = 8


def _clusters(offsets: np.ndarray, weights: np.ndarray, normals: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge one dot's samples into ring-and-sector cells of its tangent plane (area-weighted means)."""
    if weights.sum() <= 0:
        return offsets, weights, normals
    mean_n = weights @ normals
    mean_n /= max(float(np.sqrt(mean_n @ mean_n)), 1e-300)
    nx, ny, nz = mean_n
    e1 = np.array([-nz, 0.0, nx]) if abs(ny) < 0.9 else np.array([0.0, nz, -ny])  # n x (0,1,0) or n x (1,0,0)
    e1 /= np.sqrt(e1 @ e1)
    e2 = np.array([ny * e1[2] - nz * e1[1], nz * e1[0] - nx * e1[2], nx * e1[1] - ny * e1[0]])
    u, v = offsets @ e1, offsets @ e2
    ring = np.minimum((CLUSTER_RINGS * (u**2 + v**2) / radius**2).astype(int), CLUSTER_RINGS - 1)
    sector = ((np.arctan2(v, u) + np.pi) / (2 * np.pi) * CLUSTER_SECTORS).astype(int) % CLUSTER_SECTORS
    cell = ring * CLUSTER_SECTORS + sector
    n_cells = CLUSTER_RINGS * CLUSTER_SECTORS
    w = np.bincount(cell, weights, n_cells)
    used = w > 0
    mean = np.stack([np.bincount(cell, weights * offsets[:, i], n_cells) for i in range(3)], axis=1)[used] / w[used, None]
    nrm = np.stack([np.bincount(cell, weights * normals[:, i], n_cells) for i in range(3)], axis=1)[used]
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    return mean, w[used], nrm


class DotSkin:
    """The marker dots' ink on the target's skin as its expression moves it: each dot as the pieces
    of the rest triangles its disc covers (area, centroid), skinned as the GPU skins the mesh with
    the FP joints translated by their offsets (``v' = v + sum_j w_j offset_j``; linear, so each
    piece's centroid moves as its triangle's corners do).

    Parameters
    ----------
    samples
        :func:`dot_samples` of the markers' sites (with their triangles).
    radius : float
        The dots' radius, rig units.
    vertices, faces
        The target's rest mesh.
    skin : (n, j) float64
        Each vertex's weight of each FP joint (:func:`fp_skin_weights`).
    """

    def __init__(self, samples, radius: float, vertices: np.ndarray, faces: np.ndarray, skin: np.ndarray) -> None:
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        k = len(samples)
        pieces = []
        for offsets, areas, _, dist, tris, uw in samples:
            e = max(int(np.searchsorted(dist, radius, side="right")), 1)
            t, a, b = tris[:e], areas[:e], uw[:e]
            if t[0] < 0:  # a dot with no skin under it
                pieces.append((np.zeros(1, np.int64), np.zeros(1), np.array([[1.0, 0.0, 0.0]]), 0, np.array([1.0, 0.0, 0.0])))
                continue
            tri, inv = np.unique(t, return_inverse=True)
            area = np.bincount(inv, a, len(tri))
            cnt = np.bincount(inv, minlength=len(tri)).astype(np.float64)
            bu, bw = np.bincount(inv, b[:, 0], len(tri)) / cnt, np.bincount(inv, b[:, 1], len(tri)) / cnt
            bary = np.column_stack([1.0 - bu - bw, bu, bw])
            # the site: in the triangle of the sample nearest it, by its barycentric coordinates
            t0 = int(t[0])
            p0, p1, p2 = v[f[t0]]
            site = p0 + uw[0, 0] * (p1 - p0) + uw[0, 1] * (p2 - p0) - offsets[0]
            uv = np.linalg.lstsq(np.column_stack([p1 - p0, p2 - p0]), site - p0, rcond=None)[0]
            pieces.append((tri, area, bary, t0, np.array([1.0 - uv.sum(), uv[0], uv[1]])))
        s = max(len(p[0]) for p in pieces)
        tri = np.zeros((k, s), np.int64)
        self.area = np.zeros((k, s))
        self.bary = np.zeros((k, s, 3))
        self.bary[..., 0] = 1.0
        for i, (t, a, b, _, _) in enumerate(pieces):
            tri[i, : len(t)], self.area[i, : len(t)], self.bary[i, : len(t)] = t, a, b
        site_tri = np.array([p[3] for p in pieces])
        self.site_bary = np.array([p[4] for p in pieces])
        used, index = np.unique(np.concatenate([f[tri].ravel(), f[site_tri].ravel()]), return_inverse=True)
        self.corners = index[: tri.size * 3].reshape(k, s, 3)
        self.site_corners = index[tri.size * 3 :].reshape(k, 3)
        self.rest = v[used]
        self.weights = np.asarray(skin, dtype=np.float64)[used]
        c = self.rest[self.corners]
        self._rest_norm = _cross_norm(c[:, :, 1] - c[:, :, 0], c[:, :, 2] - c[:, :, 0])[1]
        self._rest = self._last = None
        self._rest = self.pieces(None)

    def pieces(self, fp_offsets: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(k, s, 3) each piece's centroid from its dot's centre, rig units; (k, s) its area; (k, s, 3)
        its unit normal; at rest (``fp_offsets`` None) or with the FPs moved by ``fp_offsets`` (j, 3).
        The last answer is kept: asked again for the same offsets, it is given again."""
        if fp_offsets is None and self._rest is not None:
            return self._rest
        if fp_offsets is not None:
            fp_offsets = np.asarray(fp_offsets, dtype=np.float64)
            if self._last is not None and np.array_equal(self._last[0], fp_offsets):
                return self._last[1]
        verts = self.rest if fp_offsets is None else self.rest + np.einsum("vj,jd->vd", self.weights, fp_offsets)
        c0, c1, c2 = verts[self.corners[..., 0]], verts[self.corners[..., 1]], verts[self.corners[..., 2]]
        b = self.bary
        pos = b[..., :1] * c0 + b[..., 1:2] * c1 + b[..., 2:] * c2
        centre = (self.site_bary[..., None] * verts[self.site_corners]).sum(axis=1)
        cr, norm = _cross_norm(c1 - c0, c2 - c0)
        rest_norm = self._rest_norm
        area = self.area * np.where(rest_norm > 0, norm / np.where(rest_norm > 0, rest_norm, 1.0), 0.0)
        out = (pos - centre[:, None, :], area, cr / np.maximum(norm, 1e-300)[..., None])
        if fp_offsets is not None:
            self._last = (fp_offsets.copy(), out)
        return out

    def site_weights(self) -> np.ndarray:
        """(k, j) each dot's centre's weight of each FP joint: its site moves by ``site_weights @
        fp_offsets`` (a site beside its FP, off the lid margin, moves by a fraction of it)."""
        return np.einsum("kc,kcj->kj", self.site_bary, self.weights[self.site_corners])

    def stretch(self, fp_offsets: np.ndarray) -> np.ndarray:
        """(k,) each dot's ink area with the FPs moved by ``fp_offsets`` over its rest area."""
        moved = self.pieces(fp_offsets)[1].sum(axis=1)
        total = self.area.sum(axis=1)
        return np.where(total > 0, moved / np.where(total > 0, total, 1.0), 1.0)


def _cross_norm(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cross products of (..., 3) vectors and their lengths (without np.cross's overhead)."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    cr = np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)
    return cr, np.sqrt((cr * cr).sum(axis=-1))


def fp_skin_weights(joints: np.ndarray, weights: np.ndarray, n_fps: int) -> np.ndarray:
    """(n, n_fps) each vertex's weight of each FP joint, from a rig's (n, 8) influences (joint 0, the
    root ``head``, dropped: it carries head motion, not expression)."""
    joints = np.asarray(joints, dtype=np.int64)
    out = np.zeros((len(joints), n_fps + 1))
    np.add.at(out, (np.repeat(np.arange(len(joints)), joints.shape[1]), joints.ravel()), np.asarray(weights, dtype=np.float64).ravel())
    return out[:, 1:]


class DotEccentricity:
    """Predicted centroid offsets of a performer's marker dots (see the module docstring).

    Parameters
    ----------
    offsets, weights, normals
        :func:`dot_samples` of the markers' sites, rig units.
    model : (m, 3)
        The markers' neutral 3D positions, face units (:class:`tracking.tracker.FaceTracker`).
    unit : float
        Face units per rig unit (1 / the target's IOD).
    distance, offset
        The tracker's camera (:mod:`tracking.headpose`).
    iod_px : float
        Pixels per face unit.
    skin : DotSkin, optional
        How the skin under the dots moves with the FPs (the target's skinning): the centroid of a
        dot on skin that an expression stretches unevenly (a lid closing, a lip pulled) lies off the
        image of its centre too.
    """

    def __init__(self, offsets, weights, normals, model, *, unit: float, distance: float, offset: np.ndarray, iod_px: float,
                 skin: "DotSkin | None" = None) -> None:
        self.model = np.asarray(model, dtype=np.float64)
        self.unit = float(unit)
        self.skin = skin
        self.local = np.asarray(offsets, dtype=np.float64) * unit  # (m, s, 3) face units
        self.weights = np.asarray(weights, dtype=np.float64)
        self.normals = np.asarray(normals, dtype=np.float64)
        self.distance = float(distance)
        self.offset = np.asarray(offset, dtype=np.float64)
        self.iod_px = float(iod_px)
        self.camera = np.array([-self.offset[0], -self.offset[1], self.distance])
        self._stacked = np.concatenate([self.local.reshape(-1, 3), self.normals.reshape(-1, 3)])

    def _image(self, pose: HeadPose, local=None, weights=None, normals=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Projected samples (m, s, 2) face units, their projected-area weights (m, s), and the
        projected centres (m, 2); of the dots' rest samples, or of ``local`` (m, s, 3) face units,
        ``weights`` and ``normals`` given."""
        R, T = pose.rotation, pose.translation
        centre = self.model @ R.T + T  # (m, 3)
        if local is None:
            weights = self.weights
            m, s = weights.shape
            turned = self._stacked @ R.T  # samples' offsets and normals, (2 m s, 3)
            pts = turned[: m * s].reshape(m, s, 3) + centre[:, None, :]
            n = turned[m * s :].reshape(m, s, 3)
        else:
            pts = local @ R.T + centre[:, None, :]
            n = normals @ R.T
        if math.isinf(self.distance):
            return pts[..., :2], weights * np.maximum(n[..., 2], 0.0), centre[:, :2]
        ray = self.camera - pts
        depth = ray[..., 2]  # distance - z
        cos = (n * ray).sum(axis=2) / np.sqrt((ray * ray).sum(axis=2))
        w = weights * np.maximum(cos, 0.0) / (depth * depth)
        img = (pts[..., :2] + self.offset) * (self.distance / depth)[..., None] - self.offset
        return img, w, project(centre, self.distance, self.offset)

    def _centroid_px(self, pose: HeadPose, *samples) -> np.ndarray:
        img, w, c0 = self._image(pose, *samples)
        sw = w.sum(axis=1)
        c = (w[..., None] * img).sum(axis=1) / np.where(sw > 0, sw, 1.0)[:, None]
        d = np.where((sw > 0)[:, None], c - c0, 0.0) * self.iod_px
        d[:, 1] *= -1.0
        return d

    def offsets_px(self, pose: HeadPose, which: np.ndarray | slice = slice(None), fp_offsets: np.ndarray | None = None) -> np.ndarray:
        """(k, 2) pixels (x right, y down): image centroid of each dot minus the image of its centre;
        with the skin (``skin``) and ``fp_offsets`` (30, 3) rig units (the FPs' expression, in the
        head's frame), of the dot as the expression stretches the skin under it."""
        if self.skin is None or fp_offsets is None:
            return self._centroid_px(pose)[which]
        local, area, normal = self.skin.pieces(fp_offsets if np.any(fp_offsets) else None)
        return self._centroid_px(pose, local * self.unit, area, normal)[which]

    def covariances_px(self, pose: HeadPose) -> np.ndarray:
        """(m, 2, 2) second moments of each dot's predicted image, pixels (x right, y down)."""
        img, w, _ = self._image(pose)
        sw = np.maximum(w.sum(axis=1), 1e-300)
        mean = np.einsum("ks,ksi->ki", w, img) / sw[:, None]
        d = (img - mean[:, None]) * self.iod_px
        d[..., 1] *= -1.0
        return np.einsum("ks,ksi,ksj->kij", w, d, d) / sw[:, None, None]

    def agreement(self, measured: np.ndarray, pose: HeadPose = HeadPose()) -> float:
        """How far the dots' measured shapes (m, 2, 2) show the predicted foreshortening, 0 to 1: the
        least-squares scale of the predicted anisotropies (cxx - cyy, 2 cxy, over the trace) that fits
        the measured ones, over the dots predicted clearly elongated."""
        pred = _anisotropy(self.covariances_px(pose))
        meas = _anisotropy(np.asarray(measured, dtype=np.float64))
        use = (np.linalg.norm(pred, axis=1) >= MIN_PREDICTED_ANISOTROPY) & np.all(np.isfinite(meas), axis=1)
        if use.sum() < 3:
            return 0.0
        g = float(np.sum(pred[use] * meas[use]) / np.sum(pred[use] ** 2))
        return float(np.clip(g, 0.0, 1.0))


#: Dots whose predicted anisotropy (|(cxx - cyy, 2 cxy)| / trace) is at least this (a disc seen at
#: 35 degrees or more) decide :meth:`DotEccentricity.agreement`.
MIN_PREDICTED_ANISOTROPY = 0.2


def _anisotropy(cov: np.ndarray, normalise: bool = True) -> np.ndarray:
    """(cxx - cyy, 2 cxy): the part of the second moments that an isotropic blur leaves alone;
    over the trace with ``normalise``."""
    a = np.column_stack([cov[:, 0, 0] - cov[:, 1, 1], 2.0 * cov[:, 0, 1]])
    if not normalise:
        return a
    tr = cov[:, 0, 0] + cov[:, 1, 1]
    return a / np.where(tr > 0, tr, np.nan)[:, None]


def dot_covariances(channel: np.ndarray, centers: np.ndarray, radius_px: np.ndarray, threshold: float = 0.25) -> np.ndarray:
    """(n, 2, 2) darkness-weighted second moments of the dots at ``centers`` (pixels; x right, y down),
    less the pixel's own (1/12), in a window of twice each radius; NaN where the window leaves the image.
    Background: the window border's median; weights: darkness below it less ``threshold`` of the peak.
    Dots of one window size are measured together (their windows tiled into one image for one
    ``cv2.connectedComponents``)."""
    h, w = channel.shape
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
    radius = np.broadcast_to(np.atleast_1d(np.asarray(radius_px, dtype=np.float64)), (len(centers),))
    out = np.full((len(centers), 2, 2), np.nan)
    if len(centers) == 0:
        return out
    halves = np.ceil(2.0 * radius).astype(int) + 2
    xy = np.round(centers).astype(int)
    inside = (xy[:, 0] - halves >= 0) & (xy[:, 1] - halves >= 0) & (xy[:, 0] + halves < w) & (xy[:, 1] + halves < h)
    for half in np.unique(halves[inside]):
        which = np.flatnonzero(inside & (halves == half))
        side = 2 * half + 1
        windows = np.lib.stride_tricks.sliding_window_view(channel, (side, side))[xy[which, 1] - half, xy[which, 0] - half]
        win = windows.astype(np.float64)  # (k, side, side)
        border = np.concatenate([win[:, 0], win[:, -1], win[:, 1:-1, 0], win[:, 1:-1, -1]], axis=1)
        dark = np.median(border, axis=1)[:, None, None] - win
        peak = dark.reshape(len(which), -1).max(axis=1)
        wts = np.maximum(dark - threshold * peak[:, None, None], 0.0)
        # only the blob under the centre: a neighbouring crease or dot in the window is not this dot
        tiles = np.zeros((len(which), side + 1, side), np.uint8)
        tiles[:, :side] = wts > 0
        _, labels = cv2.connectedComponents(tiles.reshape(-1, side), connectivity=8, ltype=cv2.CV_32S)
        labels = labels.reshape(len(which), side + 1, side)[:, :side]
        lab = labels[:, half, half]
        wts = np.where((labels == lab[:, None, None]) & (lab > 0)[:, None, None], wts, 0.0)
        ok = (peak > 0) & (lab > 0)
        ys, xs = np.mgrid[-half : half + 1, -half : half + 1].astype(np.float64)
        sw = np.where(ok, wts.sum(axis=(1, 2)), 1.0)
        mx = np.einsum("kij,ij->k", wts, xs) / sw
        my = np.einsum("kij,ij->k", wts, ys) / sw
        dx, dy = xs[None] - mx[:, None, None], ys[None] - my[:, None, None]
        cxx = np.einsum("kij,kij->k", wts, dx * dx) / sw
        cyy = np.einsum("kij,kij->k", wts, dy * dy) / sw
        cxy = np.einsum("kij,kij->k", wts, dx * dy) / sw
        cov = np.stack([np.stack([cxx, cxy], -1), np.stack([cxy, cyy], -1)], -2)
        out[which[ok]] = cov[ok]
    return out
