"""A marked, rigged face rendered offscreen: the GL ``render_frame`` of ``easyrig synth``.

:class:`GLMarkerRenderer` plugs into :mod:`tracking.synth` (see its module docstring): called with
FP offsets (30, 3) and a head pose (R, T), it skins the rig on the GPU with the FPs moved by the
offsets and the root joint ``head`` by ``posed = R rest + T`` (every vertex: ``v' = R (LBS of the
offsets) + T``, :func:`rigging.rig.fp_offsets_to_transforms` with ``head``), shades it, paints a
dark ink dot on the skin at each marked FP (``shade.frag``: a disc on the rest surface, so it
stretches, foreshortens and hides with the skin), and returns

- the BGR image, row 0 at the top;
- ``marker_2d`` (30, 2): the projection of each dot's centre, the skin point under the FP's rest
  position (its triangle and barycentric coordinates, skinned on the CPU exactly as the GPU skins
  the three corners), in pixel coordinates whose integer values are pixel centres (OpenCV's);
- ``visibility`` (30,): a marked FP whose dot faces the camera (cosine above ``min_facing``) and
  is not behind the rendered surface anywhere on its rim (depth buffer).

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
from shaders.renderer import DrawOptions, OffscreenTarget, RigRenderer

#: Dot radius in IODs: 0.025 IOD is about 2.2 mm on a face with an IOD of 87 mm, a marker pen dot.
DOT_RADIUS_IOD = 0.025

#: A dot seen at a steeper angle than this (cosine between its normal and the view ray) is not
#: reported visible: at 60 degrees it is half as wide as seen from the front, at the limit of what
#: a tracker can tell from a streak.
MIN_FACING = 0.5

#: Points on a dot's rim checked against the depth buffer for occlusion.
RIM_SAMPLES = 8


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
        )
        # the anchors: the three corners of each FP's triangle, their dense weights, barycentrics
        corners = rig.faces[rig.fp_triangles]  # (30, 3)
        self._corner_rest = np.concatenate([rig.vertices[corners], np.ones((len(FP_NAMES), 3, 1))], axis=2)
        dense = np.zeros((len(FP_NAMES), 3, len(JOINT_NAMES)))
        np.add.at(dense, (np.arange(len(FP_NAMES))[:, None, None], np.arange(3)[None, :, None], rig.joints[corners]),
                  rig.weights[corners])
        self._corner_weights = dense
        self._bary = rig.fp_barycentric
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
        image = cv2.cvtColor(self._target.read_color(), cv2.COLOR_RGB2BGR)
        anchors, normals = self.skinned_anchors(transforms)
        markers, _ = self.project(anchors)
        visible = self.marked & self._facing(anchors, normals) & self._unoccluded(anchors, normals)
        return image, markers, visible

    def skinned_anchors(self, transforms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(30, 3) skinned dot centres and (30, 3) unit normals of their skinned triangles.

        Each corner of an FP's triangle is skinned as the vertex shader skins it (``sum_k w_k
        T_k v``), then the barycentric coordinates place the dot's centre on the skinned triangle.
        """
        blend = np.einsum("fcj,jab->fcab", self._corner_weights, transforms)  # (30, 3, 4, 4)
        corners = np.einsum("fcab,fcb->fca", blend, self._corner_rest)[..., :3]  # (30, 3, 3)
        anchors = np.einsum("fc,fcd->fd", self._bary, corners)
        normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        return anchors, normals / np.linalg.norm(normals, axis=1, keepdims=True)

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

    def _unoccluded(self, anchors: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Whether the dot's centre and rim points are in front of the depth buffer (up to a tolerance)."""
        depth = self._target.read_depth()
        h, w = depth.shape
        r = self._options.marker_radius
        # rim points in each dot's tangent plane
        a = np.cross(normals, [0.0, 0.0, 1.0])
        a_len = np.linalg.norm(a, axis=1, keepdims=True)
        a = np.where(a_len > 1e-9, a / np.maximum(a_len, 1e-12), [1.0, 0.0, 0.0])
        b = np.cross(normals, a)
        angles = np.linspace(0.0, 2.0 * np.pi, RIM_SAMPLES, endpoint=False)
        rim = anchors[:, None] + r * (np.cos(angles)[None, :, None] * a[:, None] + np.sin(angles)[None, :, None] * b[:, None])
        pts = np.concatenate([anchors[:, None], rim], axis=1).reshape(-1, 3)
        px, z = self.project(pts)
        ix, iy = np.round(px[:, 0]).astype(int), np.round(px[:, 1]).astype(int)
        inside = (ix >= 0) & (iy >= 0) & (ix < w) & (iy < h)
        buffer = np.ones(len(pts))
        buffer[inside] = depth[iy[inside], ix[inside]]
        tolerance = self._eye_depth(z) - self._eye_depth(buffer)  # > 0: behind the surface
        ok = inside & (tolerance <= 2.0 * r)
        return ok.reshape(len(anchors), -1).all(axis=1)

    def _eye_depth(self, window_z: np.ndarray) -> np.ndarray:
        near, far = self.camera.clip_planes()
        ndc = 2.0 * np.asarray(window_z, dtype=np.float64) - 1.0
        return 2.0 * near * far / (far + near - ndc * (far - near))

    def release(self) -> None:
        """Free the GL objects."""
        self._target.release()
        self._renderer.release()
