"""Orthographic depth images on the GPU, in the framing rigging's registration uses.

The view is frontal and orthographic, looking down -Z from +Z (the face looks toward +Z), so each
pixel holds the z of the front-most surface (the largest z). For ``bounds = ((xmin, xmax), (ymin,
ymax))`` and ``size = (H, W)``, the centre of pixel (i, j) (row i from the top, column j from the
left) is the world point

    x = xmin + (j + 0.5) * (xmax - xmin) / W
    y = ymax - (i + 0.5) * (ymax - ymin) / H

and a pixel belongs to a triangle when its centre falls inside the triangle's xy projection
(OpenGL's rasterisation rules decide pixel centres on a shared edge). Empty pixels hold NaN depth
and triangle id -1.

:class:`DepthRenderer` instances are callables with the signature rigging injects
(``depth_fn(vertices, faces, bounds, size) -> (depth, tri_id)``); :func:`make_depth_fn` makes one
on the shared offscreen context.
"""
from __future__ import annotations

import moderngl
import numpy as np

from shaders.programs import load_program

#: Default image size of :func:`render_depth`: the registration's depth images are 512 pixels square.
DEFAULT_SIZE = 512

#: Fraction added to the z range on each side so that the front-most and back-most surfaces lie
#: strictly inside the clip volume.
Z_MARGIN = 0.05


class DepthRenderer:
    """Renders depth and triangle-id images on ``ctx`` (OpenGL 3.3 is enough).

    Call it as ``renderer(vertices, faces, bounds, size)``; see :meth:`__call__`.
    """

    def __init__(self, ctx: moderngl.Context) -> None:
        self.ctx = ctx
        self._program = load_program(ctx, "depth_image")
        self._targets: dict[tuple[int, int], moderngl.Framebuffer] = {}

    def _target(self, height: int, width: int) -> moderngl.Framebuffer:
        fbo = self._targets.get((height, width))
        if fbo is None:
            fbo = self.ctx.framebuffer(
                [self.ctx.renderbuffer((width, height), 1, dtype="f4"),
                 self.ctx.renderbuffer((width, height), 1, dtype="i4")],
                self.ctx.depth_renderbuffer((width, height)),
            )
            self._targets[(height, width)] = fbo
        return fbo

    def __call__(
        self, vertices: np.ndarray, faces: np.ndarray, bounds, size: int | tuple[int, int] = DEFAULT_SIZE,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Depth and triangle id of each pixel.

        Parameters
        ----------
        vertices : (n, 3) float64
        faces : (m, 3) int64
        bounds : ((xmin, xmax), (ymin, ymax))
            The world rectangle the image covers (module docstring gives the pixel mapping).
        size : int or (H, W)
            Image size in pixels; an int makes a square image.

        Returns
        -------
        depth : (H, W) float64
            z of the front-most surface at the pixel centre, NaN where no triangle covers it.
        tri_id : (H, W) int64
            Index into ``faces`` of that surface's triangle, -1 where empty.
        """
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise ValueError(f"vertices must be (n, 3); got {vertices.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"faces must be (m, 3); got {faces.shape}")
        if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
            raise ValueError(f"face indices must lie in [0, {len(vertices)}); got [{faces.min()}, {faces.max()}]")
        (xmin, xmax), (ymin, ymax) = (tuple(float(v) for v in pair) for pair in bounds)
        if not (xmax > xmin and ymax > ymin):
            raise ValueError(f"bounds must be ((xmin, xmax), (ymin, ymax)) with max > min; got {bounds}")
        height, width = (int(size), int(size)) if np.isscalar(size) else (int(size[0]), int(size[1]))
        if height <= 0 or width <= 0:
            raise ValueError(f"size must be positive (H, W); got {size}")
        depth = np.full((height, width), np.nan)
        tri_id = np.full((height, width), -1, dtype=np.int64)
        if len(faces) == 0:
            return depth, tri_id
        used = vertices[np.unique(faces)]
        zmin, zmax = float(used[:, 2].min()), float(used[:, 2].max())
        z_half = max((zmax - zmin) / 2.0, 1e-12 * max(1.0, abs(zmax))) * (1.0 + Z_MARGIN)
        centre = np.array([(xmin + xmax) / 2.0, (ymin + ymax) / 2.0, (zmin + zmax) / 2.0])
        # Centre in float64 before the float32 GL boundary keeps precision far from the origin.
        local = np.ascontiguousarray(vertices - centre, dtype=np.float32)
        ctx = self.ctx
        vbo = ctx.buffer(local)
        ibo = ctx.buffer(np.ascontiguousarray(faces, dtype=np.uint32))
        vao = ctx.vertex_array(self._program, [(vbo, "3f", "in_position")], index_buffer=ibo, index_element_size=4)
        try:
            fbo = self._target(height, width)
            fbo.use()
            fbo.viewport = (0, 0, width, height)
            fbo.clear(depth=1.0)
            self._program["half_extent"].value = ((xmax - xmin) / 2.0, (ymax - ymin) / 2.0, z_half)
            ctx.enable_only(moderngl.DEPTH_TEST)
            ctx.depth_func = "<"
            vao.render(moderngl.TRIANGLES)
            ctx.enable_only(moderngl.NOTHING)
            z = np.frombuffer(fbo.read(attachment=0, components=1, dtype="f4", alignment=1), dtype=np.float32)
            ids = np.frombuffer(fbo.read(attachment=1, components=1, dtype="i4", alignment=1), dtype=np.int32)
            window_depth = np.frombuffer(fbo.read(attachment=-1, components=1, dtype="f4", alignment=1), dtype=np.float32)
        finally:
            vao.release()
            vbo.release()
            ibo.release()
        hit = (window_depth < 1.0).reshape(height, width)[::-1]
        z = z.reshape(height, width)[::-1]
        ids = ids.reshape(height, width)[::-1]
        depth[hit] = z[hit].astype(np.float64) + centre[2]
        tri_id[hit] = ids[hit]
        return depth, tri_id

    def release(self) -> None:
        """Free the GL objects."""
        for fbo in self._targets.values():
            for attachment in (*fbo.color_attachments, fbo.depth_attachment):
                attachment.release()
            fbo.release()
        self._targets = {}
        self._program.release()


def make_depth_fn(ctx: moderngl.Context | None = None) -> DepthRenderer:
    """A ``depth_fn`` for rigging on ``ctx`` (default: :func:`shaders.contexts.default_context`)."""
    if ctx is None:
        from shaders.contexts import default_context

        ctx = default_context()
    return DepthRenderer(ctx)


_SHARED: dict[int, DepthRenderer] = {}


def render_depth(
    vertices: np.ndarray, faces: np.ndarray, *, bounds=None, size: int | tuple[int, int] = DEFAULT_SIZE,
    ctx: moderngl.Context | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Depth (H, W) float64 (NaN where empty) and triangle id (H, W) int64 (-1) of a frontal orthographic view.

    ``bounds`` defaults to the xy bounding box of the vertices. See the module docstring for the
    pixel-to-world mapping and :meth:`DepthRenderer.__call__` for the parameters.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if bounds is None:
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
            raise ValueError(f"vertices must be (n, 3) with n > 0; got {vertices.shape}")
        lo, hi = vertices[:, :2].min(axis=0), vertices[:, :2].max(axis=0)
        bounds = ((lo[0], hi[0]), (lo[1], hi[1]))
    if ctx is None:
        from shaders.contexts import default_context

        ctx = default_context()
    renderer = _SHARED.get(id(ctx))
    if renderer is None:
        renderer = _SHARED[id(ctx)] = DepthRenderer(ctx)
    return renderer(vertices, faces, bounds, size)
