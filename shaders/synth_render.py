"""A marked, rigged face rendered offscreen: the GL ``render_frame`` of ``easyrig synth``.

:class:`GLMarkerRenderer` plugs into :mod:`tracking.synth` (see its module docstring): called with
FP offsets (30, 3) and a head pose (R, T), it skins the rig on the GPU with the FPs moved by the
offsets and the root joint ``head`` by ``posed = R rest + T`` (every vertex: ``v' = R (LBS of the
offsets) + T``, :func:`rigging.rig.fp_offsets_to_transforms` with ``head``), shades it, paints a
dark ink dot on the skin at each marked FP (``shade.frag``: a disc on the rest surface, so it
stretches, foreshortens and hides with the skin), and returns

- the BGR image, row 0 at the top;
- ``marker_2d`` (30, 2): the projection of each dot's centre, its *marker site* (its triangle and
  barycentric coordinates, skinned on the CPU exactly as the GPU skins the three corners), in pixel
  coordinates whose integer values are pixel centres (OpenCV's);
- ``visibility`` (30,): a marked FP whose dot faces the camera (cosine above ``min_facing``) and
  is not behind the rendered surface anywhere on its rim (depth buffer).

Marker sites (:func:`marker_sites`): a performer's marker sits on skin next to a crease, not in it,
so the dots of the FPs in creases (:data:`CREASE_FPS`: eye corners, lid margins, nostril wings,
mouth corners) are painted at a nearby point of smooth, camera-facing rest skin, at most
:data:`SITE_REACH_IOD` from the FP; the others on the FP's own anchor. The FP offsets stay the FPs'
own: a tracker takes each site's motion for its FP's.

The camera looks at the rest face from +Z (DESIGN.md: the face looks toward +Z), a pinhole at
``camera_distance_iod`` IODs, its field of view set so the FPs' height takes ``face_height`` of the
image.
"""
from __future__ import annotations

import math

import cv2
import moderngl
import numpy as np

from rigging.rig import FP_NAMES, JOINT_NAMES, Rig, fp_offsets_to_transforms
from shaders.camera import OrbitCamera
from tracking.sites import (  # noqa: F401  (re-exported: the site search lives with the tracker)
    CREASE_FPS,
    LATERAL_SITE_FPS,
    SITE_DISTANCE_WEIGHT,
    SITE_FACING_WEIGHT,
    SITE_GRID_STEPS,
    SITE_REACH_IOD,
    marker_sites,
)
from tracking.sites import DOT_RADIUS_IOD as _SITE_DOT_RADIUS_IOD
from shaders.renderer import DrawOptions, OffscreenTarget, RigRenderer

#: Dot radius in IODs: 0.025 IOD is about 2.2 mm on a face with an IOD of 87 mm, a marker pen dot
#: (the centroid of a dot on curved skin strays from its centre as the radius squared).
DOT_RADIUS_IOD = _SITE_DOT_RADIUS_IOD

#: A dot seen at a steeper angle than this (cosine between its mean normal and the view ray) is not
#: reported visible: 70 degrees, where a dot is a third as wide as seen from the front (the
#: reference's jaw dots face the camera at 67 degrees at rest, and a tracker still holds them).
MIN_FACING = 0.35

#: A dot is visible when at least this share of the sample points on its outer half (on the skin,
#: between half its radius and its rim) is in front of the depth buffer: a dot half hidden in a
#: crease or behind a lid (its visible part's centroid off its centre by a pixel) is not.
MIN_VISIBLE_SHARE = 0.9

#: Sample points per dot for the occlusion test.
RIM_SAMPLES = 32

class GLMarkerRenderer:
    """Render a marked rig for :mod:`tracking.synth`.

    Parameters
    ----------
    rig : Rig, optional
        The face (default: the built-in reference rig, metres).
    size : (w, h)
    ctx : moderngl.Context, optional
        Default :func:`shaders.contexts.default_context` (raises GLUnavailableError without GL).
    samples : int
        Multisampling of the silhouette edges (the dots are anti-aliased in the shader).
    dot_radius_iod : float
        Marker dot radius on the rest skin, IODs.
    face_height : float
        Share of the image height between the highest and the lowest FP at rest.
    camera_distance_iod : float
        Camera distance from the rest FPs' centre, IODs.
    marked : (30,) bool, optional
        Which FPs carry a dot (default all).
    min_facing : float
        See :data:`MIN_FACING`.
    """

    def __init__(
        self,
        rig: Rig | None = None,
        size: tuple[int, int] = (640, 480),
        *,
        ctx: moderngl.Context | None = None,
        samples: int = 4,
        dot_radius_iod: float = DOT_RADIUS_IOD,
        face_height: float = 0.5,
        camera_distance_iod: float = 7.0,
        marked: np.ndarray | None = None,
        min_facing: float = MIN_FACING,
    ) -> None:
        if rig is None:
            from rigging.reference import load_reference

            rig = load_reference()
        if ctx is None:
            from shaders.contexts import default_context

            ctx = default_context()
        self.rig = rig
        self.size = (int(size[0]), int(size[1]))
        self.layout = rig.fp_positions.copy()
        self.pivot = rig.head_position.copy()
        self.iod = rig.iod
        self.marked = np.ones(len(FP_NAMES), bool) if marked is None else np.asarray(marked, dtype=bool)
        if self.marked.shape != (len(FP_NAMES),):
            raise ValueError(f"marked must be (30,) bool; got shape {self.marked.shape}")
        if rig.fp_triangles is None or rig.fp_barycentric is None:
            raise ValueError("the rig has no FP anchors (fp_triangles, fp_barycentric); GL marker videos need them")
        self.min_facing = float(min_facing)
        radius_rest = dot_radius_iod * self.iod
        self.site_triangles, self.site_barycentric = marker_sites(rig, radius_rest)
        self.sites = np.einsum("fc,fcd->fd", self.site_barycentric, rig.vertices[rig.faces[self.site_triangles]])
        w, h = self.size
        fps = rig.fp_positions
        centre = 0.5 * (fps.min(0) + fps.max(0))
        distance = camera_distance_iod * self.iod
        fov_y = math.degrees(2.0 * math.atan(0.5 * (fps[:, 1].max() - fps[:, 1].min()) / face_height / distance))
        radius = float(np.linalg.norm(rig.vertices - centre, axis=1).max())
        self.camera = OrbitCamera(target=centre, distance=distance, fov_y=fov_y, radius=radius)
        self._view = self.camera.view_matrix()
        self._clip = self.camera.projection_matrix(w / h) @ self._view
        self.pixels_per_unit = 0.5 * h / (math.tan(math.radians(fov_y) / 2.0) * distance)
        self.dot_radius_px = dot_radius_iod * self.iod * self.pixels_per_unit
        self._options = DrawOptions(
            marker_radius=dot_radius_iod * self.iod,
            marker_fps=tuple(n for n, m in zip(FP_NAMES, self.marked) if m),
            marker_positions=tuple(tuple(float(c) for c in p) for p in self.sites[self.marked]),
        )
        # the anchors: the three corners of each FP's triangle, their dense weights, barycentrics
        corners = rig.faces[self.site_triangles]  # (30, 3)
        self._corner_rest = np.concatenate([rig.vertices[corners], np.ones((len(FP_NAMES), 3, 1))], axis=2)
        dense = np.zeros((len(FP_NAMES), 3, len(JOINT_NAMES)))
        np.add.at(dense, (np.arange(len(FP_NAMES))[:, None, None], np.arange(3)[None, :, None], rig.joints[corners]),
                  rig.weights[corners])
        self._corner_weights = dense
        self._bary = self.site_barycentric
        self._rest_normals = _patch_normals(rig, self.sites, self.site_triangles, radius_rest)
        self._rim_fp, rim_tri, self._rim_bary = _dot_samples(rig, self.sites, radius_rest)
        rim_corners = rig.faces[rim_tri]
        self._rim_rest = np.concatenate([rig.vertices[rim_corners], np.ones(rim_corners.shape + (1,))], axis=2)
        self._rim_weights = np.zeros(rim_corners.shape + (len(JOINT_NAMES),))
        np.add.at(self._rim_weights, (np.arange(len(rim_tri))[:, None, None], np.arange(3)[None, :, None],
                                      rig.joints[rim_corners]), rig.weights[rim_corners])
        self.ctx = ctx
        self._renderer = RigRenderer(ctx)
        self._renderer.upload(rig)
        self._target = OffscreenTarget(ctx, self.size, samples=samples)

    def __call__(
        self, fp_offsets: np.ndarray, head_rotation: np.ndarray, head_translation: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        offsets = np.asarray(fp_offsets, dtype=np.float64)
        head = np.eye(4)
        head[:3, :3] = np.asarray(head_rotation, dtype=np.float64)
        head[:3, 3] = np.asarray(head_translation, dtype=np.float64)
        transforms = fp_offsets_to_transforms(offsets, head=head)
        self._renderer.set_transforms(transforms)
        self._renderer.draw(self._target.framebuffer, self.camera, options=self._options)
        image, depth = self._read()
        anchors = self.skinned_anchors(transforms)
        # every joint turns by the head's rotation alone (the FP joints translate), so a dot's
        # skinned normal is its rest normal turned by R (up to the skin's stretch)
        normals = self._rest_normals @ head[:3, :3].T
        markers, _ = self.project(anchors)
        visible = self.marked & self._facing(anchors, normals) & self._unoccluded(transforms, depth)
        return image, markers, visible

    def _read(self) -> tuple[np.ndarray, np.ndarray]:
        """(h, w, 3) uint8 BGR and (h, w) float32 window depth, row 0 at the top; one resolve."""
        fbo = self._target._resolve()
        w, h = self.size
        rgb = np.frombuffer(fbo.read(components=3, alignment=1), dtype=np.uint8).reshape(h, w, 3)
        depth = np.frombuffer(fbo.read(attachment=-1, components=1, dtype="f4", alignment=1), dtype=np.float32)
        return cv2.cvtColor(rgb[::-1], cv2.COLOR_RGB2BGR), depth.reshape(h, w)[::-1]

    def skinned_anchors(self, transforms: np.ndarray) -> np.ndarray:
        """(30, 3) skinned dot centres.

        Each corner of an FP's triangle is skinned as the vertex shader skins it (``sum_k w_k
        T_k v``), then the barycentric coordinates place the dot's centre on the skinned triangle.
        """
        blend = np.einsum("fcj,jab->fcab", self._corner_weights, transforms)  # (30, 3, 4, 4)
        corners = np.einsum("fcab,fcb->fca", blend, self._corner_rest)[..., :3]  # (30, 3, 3)
        return np.einsum("fc,fcd->fd", self._bary, corners)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, 2) pixel positions (integer = pixel centre) and (n,) window depths in [0, 1]."""
        p = np.asarray(points, dtype=np.float64)
        clip = np.concatenate([p, np.ones((len(p), 1))], axis=1) @ self._clip.T
        ndc = clip[:, :3] / clip[:, 3:]
        w, h = self.size
        px = np.column_stack([(ndc[:, 0] + 1.0) * 0.5 * w - 0.5, (1.0 - ndc[:, 1]) * 0.5 * h - 0.5])
        return px, 0.5 * (ndc[:, 2] + 1.0)

    def _facing(self, anchors: np.ndarray, normals: np.ndarray) -> np.ndarray:
        ray = self.camera.eye - anchors
        cos = np.einsum("fd,fd->f", normals, ray) / np.linalg.norm(ray, axis=1)
        return cos >= self.min_facing

    def _unoccluded(self, transforms: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """(30,) bool: at least :data:`MIN_VISIBLE_SHARE` of each dot's sample points (skinned as
        the GPU skins them) lie on the rendered surface, not behind it, on a triangle that faces
        the camera (not folding into a crease)."""
        blend = np.einsum("scj,jab->scab", self._rim_weights, transforms)
        corners = np.einsum("scab,scb->sca", blend, self._rim_rest)[..., :3]
        points = np.einsum("sc,scd->sd", self._rim_bary, corners)
        normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        ray = self.camera.eye - points
        facing = np.einsum("sd,sd->s", normals, ray) > 0.1 * np.linalg.norm(normals, axis=1) * np.linalg.norm(ray, axis=1)
        px, z = self.project(points)
        h, w = depth.shape
        ix, iy = np.round(px[:, 0]).astype(int), np.round(px[:, 1]).astype(int)
        inside = (ix >= 0) & (iy >= 0) & (ix < w) & (iy < h)
        buffer = np.ones(len(points))
        buffer[inside] = depth[iy[inside], ix[inside]]
        behind = self._eye_depth(z) - self._eye_depth(buffer)
        ok = inside & facing & (behind <= 0.5 * self._options.marker_radius)
        seen = np.bincount(self._rim_fp, ok, minlength=len(FP_NAMES))
        total = np.bincount(self._rim_fp, minlength=len(FP_NAMES))
        return seen >= MIN_VISIBLE_SHARE * np.maximum(total, 1)

    def _eye_depth(self, window_z: np.ndarray) -> np.ndarray:
        near, far = self.camera.clip_planes()
        ndc = 2.0 * np.asarray(window_z, dtype=np.float64) - 1.0
        return 2.0 * near * far / (far + near - ndc * (far - near))

    def release(self) -> None:
        """Free the GL objects."""
        self._target.release()
        self._renderer.release()


def _patch_normals(rig: Rig, sites: np.ndarray, triangles: np.ndarray, radius: float) -> np.ndarray:
    """(30, 3) unit mean normal of the rest surface under each marker's dot (faces whose centroid lies
    within twice the dot radius): the direction the dot as a whole faces, steadier than the normal
    at its centre, which in a crease (eye and mouth corners) points into the crease."""
    v, f = rig.vertices, rig.faces
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area_normals = np.cross(p1 - p0, p2 - p0)
    centroids = (p0 + p1 + p2) / 3.0
    normals = np.zeros((len(FP_NAMES), 3))
    for k, fp in enumerate(sites):
        near = np.sum((centroids - fp) ** 2, axis=1) <= (2.0 * radius) ** 2
        near[triangles[k]] = True
        normals[k] = area_normals[near].sum(axis=0)
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def _dot_samples(rig: Rig, sites: np.ndarray, radius: float, *, per_dot: int = RIM_SAMPLES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points on the rest skin in the outer half of each marker's dot (about ``sites`` (30, 3)),
    spread around it.

    Returns (s,) FP index, (s,) triangle and (s, 3) barycentric coordinates of each point.
    """
    v, f = rig.vertices, rig.faces
    steps = 16
    a, b = np.meshgrid(np.arange(steps + 1), np.arange(steps + 1), indexing="ij")
    keep = a + b <= steps
    grid = np.column_stack([a[keep], b[keep], steps - a[keep] - b[keep]]) / steps  # (g, 3)
    centroids = v[f].mean(axis=1)
    edge = float(np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1).max())
    out_fp, out_tri, out_bary = [], [], []
    for k, fp in enumerate(sites):
        near = np.flatnonzero(np.linalg.norm(centroids - fp, axis=1) <= radius + edge)
        pts = np.einsum("gc,tcd->tgd", grid, v[f[near]])  # (t, g, 3)
        d = np.linalg.norm(pts - fp, axis=2)
        t_idx, g_idx = np.nonzero((d >= 0.5 * radius) & (d <= 0.95 * radius))
        if len(t_idx) == 0:
            continue
        # spread around the dot: the points nearest to evenly spaced directions in its plane
        normal = _patch_normals_one(v, f[near])
        u = np.cross(normal, [0.0, 1.0, 0.0] if abs(normal[1]) < 0.9 else [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        w = np.cross(normal, u)
        rel = pts[t_idx, g_idx] - fp
        angle = np.arctan2(rel @ w, rel @ u)
        bins = np.floor((angle + np.pi) / (2 * np.pi) * per_dot).astype(int) % per_dot
        _, first = np.unique(bins, return_index=True)
        out_fp.append(np.full(len(first), k))
        out_tri.append(near[t_idx[first]])
        out_bary.append(grid[g_idx[first]])
    return np.concatenate(out_fp), np.concatenate(out_tri), np.concatenate(out_bary)


def _patch_normals_one(v: np.ndarray, faces: np.ndarray) -> np.ndarray:
    n = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]]).sum(axis=0)
    return n / np.linalg.norm(n)
