"""The GPU renderer of a rig: linear blend skinning, normals of the deformed mesh, shading, overlays.

Works on any moderngl context and framebuffer (an offscreen one from :mod:`shaders.contexts`, or a
Qt widget's ``ctx.detect_framebuffer(widget.defaultFramebufferObject())``); it never makes a window.
The context must be current when a method is called, and must offer OpenGL 4.3.

Per frame, on the GPU:

1. skinning (``skin.vert``): v' = sum_k w_k T_{j_k} v for up to 8 influences (weights summing to
   1), captured by transform feedback into a buffer of skinned positions (DESIGN.md pipeline step 7);
2. normals (``face_normals.comp`` then ``vertex_normals.comp``): area-weighted triangle normals of the
   skinned mesh, summed per vertex over a CSR vertex -> triangle list and normalised;
3. drawing (``shade`` / ``heatmap`` / ``depth_view``, then the overlays ``wireframe``, ``points``,
   ``labels``) from those two buffers.

Both per-vertex buffers hold one vec4 per vertex (xyz and a pad): the compute passes read and write
whole vec4s, which llvmpipe does faster than three scattered floats. The skin shading is one of four
program variants (plain, textured, marked, both; see ``programs.PROGRAMS``), so a draw carries only
the varyings it uses.

Typical use::

    renderer = RigRenderer(ctx)
    renderer.upload(rig)                      # once per rig
    target = OffscreenTarget(ctx, (1280, 720))
    camera = OrbitCamera.framing(rig.vertices, aspect=1280 / 720)
    renderer.set_transforms(rig.fp_offsets_to_transforms({"nose_tip": [0, 0, 0.1]}))
    renderer.draw(target.framebuffer, camera)
    image = target.read_color()               # (720, 1280, 3) uint8, row 0 = top
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import moderngl
import numpy as np

from rigging.rig import FP_NAMES, JOINT_NAMES, Rig, fp_index
from shaders.camera import OrbitCamera
from shaders.programs import MAX_JOINTS, load_program

#: Threads per work group of the two normals compute shaders (``local_size_x`` in their sources).
NORMALS_GROUP_SIZE = 128

#: Skin tone of the default material (linear RGB): a light, warm skin.
SKIN_COLOR = (0.66, 0.40, 0.30)

#: Background of rendered images (linear RGB, written as is): a dark blue-grey that the skin reads on.
BACKGROUND = (0.11, 0.12, 0.14)

#: Pixel height of the FP name glyphs.
LABEL_PIXELS = 13

#: Most labels the label program's anchor array holds (``MAX_LABELS`` in ``labels.vert``).
MAX_LABELS = 64

#: Most painted marker dots the skin program holds (``MAX_MARKERS`` in ``shade.frag``): one per FP.
MAX_MARKERS = 32

#: Ink of painted marker dots (linear RGB): a near-black face paint.
MARKER_COLOR = (0.02, 0.02, 0.025)


@dataclass
class DrawOptions:
    """What :meth:`RigRenderer.draw` draws.

    Attributes
    ----------
    surface : {'skin', 'heatmap', 'depth', None}
        The surface program: shaded skin, the weight heatmap of ``heatmap_fp``, the depth view, or none.
    heatmap_fp : str
        FP whose weights the heatmap shows.
    wireframe : bool
        Draw the mesh edges over the surface.
    fp_points, fp_labels : bool
        Draw the skinned FP positions as discs, and their names.
    background : (3,) or (4,) float, or None
        Clear colour; None keeps what the framebuffer holds (for compositing).
    rim_strength : float
        Strength of the rim light of the skin shading.
    marker_radius : float
        Radius, rig units on the rest surface, of the ink dots painted on the skin at the FPs'
        rest positions (``surface="skin"`` only); 0 paints none. They deform, foreshorten and
        hide with the skin: a marked face for tracking tests.
    marker_fps : tuple of str, optional
        FPs that carry a dot (default all).
    marker_positions : tuple of (x, y, z), optional
        Rest positions of the dots, one per name of ``marker_fps`` (default: the FPs' rest
        positions); a marker painted on smooth skin next to its FP rather than on it.
    marker_color : (3,) float
        Ink colour, linear RGB.
    """

    surface: str | None = "skin"
    heatmap_fp: str = "nose_tip"
    wireframe: bool = False
    fp_points: bool = False
    fp_labels: bool = False
    background: tuple[float, ...] | None = BACKGROUND
    rim_strength: float = 0.35
    wire_color: tuple[float, float, float, float] = (0.05, 0.05, 0.06, 1.0)
    point_color: tuple[float, float, float, float] = (1.0, 0.85, 0.1, 1.0)
    point_size: float = 9.0
    marker_radius: float = 0.0
    marker_fps: tuple[str, ...] | None = None
    marker_positions: tuple[tuple[float, float, float], ...] | None = None
    marker_color: tuple[float, float, float] = MARKER_COLOR


class OffscreenTarget:
    """An offscreen framebuffer (RGBA8 colour + 24-bit depth) and its read-back.

    Parameters
    ----------
    ctx : moderngl.Context
    size : (width, height) int
    samples : int
        Multisampling (0 = none). A multisampled target resolves into a plain one on read-back.
    """

    def __init__(self, ctx: moderngl.Context, size: tuple[int, int], *, samples: int = 0) -> None:
        width, height = (int(s) for s in size)
        if width <= 0 or height <= 0:
            raise ValueError(f"OffscreenTarget size must be positive (width, height); got {size}")
        self.ctx = ctx
        self.size = (width, height)
        self.samples = int(samples)
        self.framebuffer = ctx.framebuffer(
            ctx.renderbuffer(self.size, 4, samples=self.samples),
            ctx.depth_renderbuffer(self.size, samples=self.samples),
        )
        if self.samples:
            self._resolved = ctx.framebuffer(ctx.renderbuffer(self.size, 4), ctx.depth_renderbuffer(self.size))
        else:
            self._resolved = self.framebuffer

    def _resolve(self) -> moderngl.Framebuffer:
        if self.samples:
            self.ctx.copy_framebuffer(self._resolved, self.framebuffer)
        return self._resolved

    def read_color(self, *, alpha: bool = False) -> np.ndarray:
        """(height, width, 3) uint8 RGB (or 4 channels with ``alpha``), row 0 = top of the image."""
        components = 4 if alpha else 3
        data = self._resolve().read(components=components, alignment=1)
        image = np.frombuffer(data, dtype=np.uint8).reshape(self.size[1], self.size[0], components)
        return image[::-1].copy()

    def read_depth(self) -> np.ndarray:
        """(height, width) float32 window depth in [0, 1] (1 = nothing drawn), row 0 = top."""
        data = self._resolve().read(attachment=-1, components=1, dtype="f4", alignment=1)
        return np.frombuffer(data, dtype=np.float32).reshape(self.size[1], self.size[0])[::-1].copy()

    def release(self) -> None:
        """Free the GL objects."""
        for fbo in {self.framebuffer, self._resolved}:
            for attachment in (*fbo.color_attachments, fbo.depth_attachment):
                attachment.release()
            fbo.release()


def vertex_face_csr(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """The triangles of each vertex as a CSR list.

    Returns
    -------
    offsets : (n + 1,) uint32
        Triangles of vertex v are ``face_ids[offsets[v]:offsets[v + 1]]``.
    face_ids : (3 m,) uint32
    """
    corners = np.asarray(faces, dtype=np.int64).ravel()
    order = np.argsort(corners, kind="stable")
    face_ids = (order // 3).astype(np.uint32)
    counts = np.bincount(corners, minlength=n_vertices)
    offsets = np.zeros(n_vertices + 1, dtype=np.uint32)
    np.cumsum(counts, out=offsets[1:])
    return offsets, face_ids


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """(e, 2) int64 edges of the triangles, each once, smaller index first."""
    faces = np.asarray(faces, dtype=np.int64)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.unique(edges, axis=0)


def _mat_bytes(matrix: np.ndarray) -> bytes:
    """A numpy (…, 4, 4) row-major matrix as the column-major float32 bytes GLSL wants."""
    return np.ascontiguousarray(np.swapaxes(np.asarray(matrix, dtype=np.float64), -1, -2), dtype=np.float32).tobytes()


@lru_cache(maxsize=1)
def _glyph_atlas() -> tuple[np.ndarray, tuple[int, int], dict[str, float]]:
    """An atlas of printable ASCII: (rows, cols, 2) uint8 (glyph, halo), cell (w, h), advance per char."""
    from PIL import Image, ImageDraw, ImageFilter, ImageFont

    try:
        font = ImageFont.load_default(size=LABEL_PIXELS)
    except TypeError:  # Pillow < 10.1 has only the fixed bitmap font
        font = ImageFont.load_default()
    chars = [chr(c) for c in range(32, 127)]
    cell_w = int(math.ceil(max(font.getlength(c) for c in chars))) + 2
    # Tall enough for the lowest descender (``_``, ``j``): glyphs must not bleed into the next row.
    cell_h = int(max(font.getbbox(c)[3] for c in chars)) + 3
    cols = 16
    rows = int(math.ceil(len(chars) / cols))
    glyphs = Image.new("L", (cols * cell_w, rows * cell_h), 0)
    draw = ImageDraw.Draw(glyphs)
    for k, c in enumerate(chars):
        draw.text(((k % cols) * cell_w + 1, (k // cols) * cell_h + 1), c, fill=255, font=font)
    halo = glyphs.filter(ImageFilter.MaxFilter(3))
    atlas = np.stack([np.asarray(glyphs), np.asarray(halo)], axis=-1)
    advance = {c: float(font.getlength(c)) for c in chars}
    return atlas, (cell_w, cell_h), advance


class RigRenderer:
    """Skins, shades and draws one rig on a moderngl context. See the module docstring.

    Parameters
    ----------
    ctx : moderngl.Context
        OpenGL 4.3 or newer, current while the renderer is used.
    """

    def __init__(self, ctx: moderngl.Context) -> None:
        self.ctx = ctx
        defines = {"MAX_JOINTS": MAX_JOINTS, "MAX_LABELS": MAX_LABELS, "MAX_MARKERS": MAX_MARKERS}
        self._defines = defines
        self._programs = {
            name: load_program(ctx, name, defines=defines)
            for name in ("skin", "face_normals", "vertex_normals", "shade", "heatmap", "depth_view",
                         "wireframe", "points", "labels")
        }
        self._programs["skin"]["Joints"].binding = 0
        self._joint_ubo = ctx.buffer(reserve=MAX_JOINTS * 64)
        self._joint_ubo.write(bytes(MAX_JOINTS * 64))
        # Transform feedback is a draw call: it needs a complete framebuffer bound even though the
        # rasterizer is off, and a standalone context has no default one.
        self._scratch = ctx.framebuffer(ctx.renderbuffer((1, 1), 4))
        self.rig: Rig | None = None
        self._transforms = np.tile(np.eye(4), (len(JOINT_NAMES), 1, 1))
        self._dirty = True
        self._gpu_skinning = True
        self._buffers: dict[str, moderngl.Buffer] = {}
        self._vaos: dict[str, moderngl.VertexArray] = {}
        self._heat_fp: str | None = None
        self._atlas_texture: moderngl.Texture | None = None
        self._labels: tuple[moderngl.VertexArray, int] | None = None
        self._texture: moderngl.Texture | None = None

    # ------------------------------------------------------------------ rig data
    def upload(self, rig: Rig, *, uv: np.ndarray | None = None, texture: np.ndarray | None = None) -> None:
        """Send a rig to the GPU (once per rig; replaces the previous one).

        Parameters
        ----------
        rig : Rig
        uv : (n, 2) float, optional
            Texture coordinates per vertex; with ``texture`` the skin colour comes from the image.
        texture : (h, w, 3) or (h, w, 4) uint8, optional
            The skin image, row 0 = top (as images are stored); needs ``uv``.
        """
        n, m = len(rig.vertices), len(rig.faces)
        if n == 0 or m == 0:
            raise ValueError(f"the rig has no geometry ({n} vertices, {m} triangles)")
        if rig.joints.min() < 0 or rig.joints.max() >= MAX_JOINTS:
            raise ValueError(
                f"joint indices must lie in [0, {MAX_JOINTS}); got [{rig.joints.min()}, {rig.joints.max()}]"
            )
        if rig.faces.min() < 0 or rig.faces.max() >= n:
            raise ValueError(f"face indices must lie in [0, {n}); got [{rig.faces.min()}, {rig.faces.max()}]")
        if (uv is None) != (texture is None):
            raise ValueError("uv and texture come together: pass both (a textured mesh) or neither")
        self.release_rig()
        ctx = self.ctx
        offsets, face_ids = vertex_face_csr(rig.faces, n)
        b = self._buffers
        b["rest"] = ctx.buffer(np.ascontiguousarray(rig.vertices, dtype=np.float32))
        b["joints"] = ctx.buffer(np.ascontiguousarray(rig.joints, dtype=np.int32))
        b["weights"] = ctx.buffer(np.ascontiguousarray(rig.weights, dtype=np.float32))
        b["faces"] = ctx.buffer(np.ascontiguousarray(rig.faces, dtype=np.uint32))
        b["edges"] = ctx.buffer(np.ascontiguousarray(unique_edges(rig.faces), dtype=np.uint32))
        b["offsets"] = ctx.buffer(offsets)
        b["face_ids"] = ctx.buffer(face_ids)
        b["skinned"] = ctx.buffer(reserve=n * 16)  # vec4 per vertex (w = 1), see the module docstring
        b["normals"] = ctx.buffer(reserve=n * 16)  # vec4 per vertex (w = 0)
        b["face_normals"] = ctx.buffer(reserve=m * 16)
        b["heat"] = ctx.buffer(reserve=n * 4)
        b["fp"] = ctx.buffer(reserve=len(FP_NAMES) * 12)
        if texture is not None:
            uv = np.asarray(uv, dtype=np.float32)
            if uv.shape != (n, 2):
                raise ValueError(f"uv must be ({n}, 2); got {uv.shape}")
            image = np.asarray(texture)
            if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] not in (3, 4):
                raise ValueError(f"texture must be (h, w, 3 or 4) uint8; got {image.shape} {image.dtype}")
            b["uv"] = ctx.buffer(uv)
            self._texture = ctx.texture(
                (image.shape[1], image.shape[0]), image.shape[2], np.ascontiguousarray(image[::-1]).tobytes()
            )
            self._texture.build_mipmaps()
        else:
            b["uv"] = ctx.buffer(reserve=n * 8)
        p = self._programs
        self._vaos["skin"] = ctx.vertex_array(p["skin"], [
            (b["rest"], "3f", "in_position"),
            (b["joints"], "4i 4i", "in_joints0", "in_joints1"),
            (b["weights"], "4f 4f", "in_weights0", "in_weights1"),
        ])
        self._vaos["wireframe"] = ctx.vertex_array(
            p["wireframe"], [(b["skinned"], "3f 4x", "in_position")], index_buffer=b["edges"], index_element_size=4
        )
        self._vaos["points"] = ctx.vertex_array(p["points"], [(b["fp"], "3f", "in_position")])
        self.rig = rig
        self._max_joint = int(rig.joints.max())  # checked against every set_transforms, so kept
        self._heat_fp = None
        self._dirty = True
        self._gpu_skinning = True
        self.set_transforms(np.tile(np.eye(4), (len(JOINT_NAMES), 1, 1)))

    def _program(self, name: str) -> moderngl.Program:
        """Program ``name`` of :data:`shaders.programs.PROGRAMS`, compiled on first use."""
        if name not in self._programs:
            self._programs[name] = load_program(self.ctx, name, defines=self._defines)
        return self._programs[name]

    def _surface_vao(self, name: str) -> moderngl.VertexArray:
        """The vertex array of surface program ``name`` over the rig's buffers, made on first use.

        Inputs a variant does not declare are skipped, so each draw fetches only what it uses.
        """
        if name not in self._vaos:
            b = self._buffers
            self._vaos[name] = self.ctx.vertex_array(self._program(name), [
                (b["skinned"], "3f 4x", "in_position"),
                (b["normals"], "3f 4x", "in_normal"),
                (b["uv"], "2f", "in_uv"),
                (b["heat"], "f", "in_heat"),
                (b["rest"], "3f", "in_rest"),
            ], index_buffer=b["faces"], index_element_size=4, skip_errors=True)
        return self._vaos[name]

    def release_rig(self) -> None:
        """Free the GL objects of the uploaded rig."""
        for vao in self._vaos.values():
            vao.release()
        for buffer in self._buffers.values():
            buffer.release()
        if self._texture is not None:
            self._texture.release()
        self._vaos, self._buffers, self._texture, self.rig = {}, {}, None, None

    def _require_rig(self) -> Rig:
        if self.rig is None:
            raise RuntimeError("no rig uploaded; call RigRenderer.upload(rig) first")
        return self.rig

    # ------------------------------------------------------------------ per frame
    def set_transforms(self, transforms: np.ndarray) -> None:
        """Set the joint transforms, (J, 4, 4) float, relative to the rest pose, J <= MAX_JOINTS.

        Joint j is :data:`rigging.rig.JOINT_NAMES` [j] (0 = ``head``, FP k is joint k + 1), as
        :meth:`rigging.rig.Rig.fp_offsets_to_transforms` makes them. The GPU skins on the next draw.
        """
        rig = self._require_rig()
        transforms = np.asarray(transforms, dtype=np.float64)
        if transforms.ndim != 3 or transforms.shape[1:] != (4, 4) or not 0 < len(transforms) <= MAX_JOINTS:
            raise ValueError(f"transforms must be (J, 4, 4) with 0 < J <= {MAX_JOINTS}; got {transforms.shape}")
        if self._max_joint >= len(transforms):
            raise ValueError(f"the rig uses joint {self._max_joint} but only {len(transforms)} transforms came")
        if not np.all(np.isfinite(transforms)):
            raise ValueError("transforms must be finite")
        self._transforms = transforms
        self._joint_ubo.write(_mat_bytes(transforms - np.eye(4)))  # skin.vert blends T - I
        if len(transforms) > len(FP_NAMES):
            fp = np.einsum("kij,kj->ki", transforms[1:len(FP_NAMES) + 1, :3, :3], rig.fp_positions)
            fp += transforms[1:len(FP_NAMES) + 1, :3, 3]
        else:
            fp = rig.fp_positions
        self._fp_skinned = fp
        self._buffers["fp"].write(np.ascontiguousarray(fp, dtype=np.float32))
        self._gpu_skinning = True
        self._dirty = True

    def set_skinned_positions(self, positions: np.ndarray) -> None:
        """Bypass GPU skinning: upload (n, 3) positions skinned elsewhere (the CPU path of the benchmark).

        Normals are still recomputed on the GPU. The next :meth:`set_transforms` returns to GPU skinning.
        """
        rig = self._require_rig()
        positions = np.asarray(positions)
        if positions.shape != rig.vertices.shape:
            raise ValueError(f"positions must be {rig.vertices.shape}; got {positions.shape}")
        padded = np.ones((len(positions), 4), dtype=np.float32)
        padded[:, :3] = positions
        self._buffers["skinned"].write(padded)
        self._gpu_skinning = False
        self._dirty = True

    def update(self) -> None:
        """Run skinning (unless positions were set directly) and the normals passes, if anything changed."""
        rig = self._require_rig()
        if not self._dirty:
            return
        ctx, b = self.ctx, self._buffers
        n, m = len(rig.vertices), len(rig.faces)
        if self._gpu_skinning:
            self._joint_ubo.bind_to_uniform_block(0)
            self._scratch.use()
            self._vaos["skin"].transform(b["skinned"], mode=moderngl.POINTS, vertices=n)
            ctx.memory_barrier()
        b["skinned"].bind_to_storage_buffer(0)
        b["faces"].bind_to_storage_buffer(1)
        b["face_normals"].bind_to_storage_buffer(2)
        b["offsets"].bind_to_storage_buffer(3)
        b["face_ids"].bind_to_storage_buffer(4)
        b["normals"].bind_to_storage_buffer(5)
        face_pass, vertex_pass = self._programs["face_normals"], self._programs["vertex_normals"]
        face_pass["n_faces"].value = m
        face_pass.run(group_x=-(-m // NORMALS_GROUP_SIZE))
        ctx.memory_barrier()
        vertex_pass["n_vertices"].value = n
        vertex_pass.run(group_x=-(-n // NORMALS_GROUP_SIZE))
        ctx.memory_barrier()
        self._dirty = False

    def skinned_positions(self) -> np.ndarray:
        """(n, 3) float64 skinned positions read back from the GPU (transform feedback output)."""
        rig = self._require_rig()
        self.update()
        return np.frombuffer(self._buffers["skinned"].read(), dtype=np.float32).reshape(-1, 4)[:, :3].astype(np.float64)

    def skinned_normals(self) -> np.ndarray:
        """(n, 3) float64 unit normals of the skinned mesh read back from the GPU (0 where undefined)."""
        self._require_rig()
        self.update()
        return np.frombuffer(self._buffers["normals"].read(), dtype=np.float32).reshape(-1, 4)[:, :3].astype(np.float64)

    @property
    def fp_positions(self) -> np.ndarray:
        """(30, 3) float64 FP positions under the current transforms (each FP moves with its joint)."""
        self._require_rig()
        return self._fp_skinned.copy()

    # ------------------------------------------------------------------ drawing
    def draw(
        self, framebuffer: moderngl.Framebuffer, camera: OrbitCamera, *,
        options: DrawOptions | None = None, viewport: tuple[int, int, int, int] | None = None,
    ) -> None:
        """Skin if needed and draw the rig into ``framebuffer`` as ``camera`` sees it.

        ``viewport`` (x, y, width, height) defaults to the whole framebuffer.
        """
        rig = self._require_rig()
        options = options or DrawOptions()
        self.update()
        ctx = self.ctx
        framebuffer.use()
        if viewport is None:
            viewport = (0, 0, *framebuffer.size)
        framebuffer.viewport = viewport
        width, height = viewport[2], viewport[3]
        if options.background is not None:
            framebuffer.clear(*options.background[:3], options.background[3] if len(options.background) > 3 else 1.0,
                              depth=1.0, viewport=viewport)
        view = camera.view_matrix()
        projection = camera.projection_matrix(width / height)
        ctx.enable_only(moderngl.DEPTH_TEST)
        ctx.depth_func = "<"
        if options.surface is not None:
            self._draw_surface(options, view, projection, rig)
        if options.wireframe:
            program = self._programs["wireframe"]
            self._set_camera(program, view, projection)
            program["depth_bias"].value = 2e-4
            program["color"].value = options.wire_color
            ctx.depth_func = "<="
            self._vaos["wireframe"].render(moderngl.LINES)
        if options.fp_points or options.fp_labels:
            ctx.enable_only(moderngl.PROGRAM_POINT_SIZE | moderngl.BLEND)
            if options.fp_points:
                program = self._programs["points"]
                self._set_camera(program, view, projection)
                program["point_size"].value = options.point_size
                program["color"].value = options.point_color
                self._vaos["points"].render(moderngl.POINTS)
            if options.fp_labels:
                self._draw_labels(view, projection, (width, height), options.point_size)
        ctx.enable_only(moderngl.NOTHING)

    def _set_camera(self, program: moderngl.Program, view: np.ndarray, projection: np.ndarray) -> None:
        program["view"].write(_mat_bytes(view))
        program["projection"].write(_mat_bytes(projection))

    def _draw_surface(self, options: DrawOptions, view: np.ndarray, projection: np.ndarray, rig: Rig) -> None:
        name = {"skin": "shade", "heatmap": "heatmap", "depth": "depth_view"}.get(options.surface)
        if name is None:
            raise ValueError(f"DrawOptions.surface must be 'skin', 'heatmap', 'depth' or None; got {options.surface!r}")
        markers = self._markers(options, rig) if name == "shade" else None
        if name == "shade":
            name += ("_textured" if self._texture is not None else "") + ("_marked" if markers is not None else "")
        program = self._program(name)
        self._set_camera(program, view, projection)
        if name.startswith("shade"):
            program["rim_strength"].value = options.rim_strength
            if self._texture is not None:
                self._texture.use(0)
                program["albedo"].value = 0
            else:
                program["base_color"].value = SKIN_COLOR
            if markers is not None:
                program["n_markers"].value = markers[0]
                program["marker_rest"].write(markers[1].tobytes())
                program["marker_radius"].value = float(options.marker_radius)
                program["marker_color"].value = tuple(float(c) for c in options.marker_color)
        elif name == "heatmap":
            self._upload_heat(options.heatmap_fp, rig)
        else:
            distance = np.linalg.norm(np.asarray(camera_eye(view)) - rig.vertices.mean(axis=0))
            radius = float(np.linalg.norm(rig.vertices - rig.vertices.mean(axis=0), axis=1).max())
            program["depth_range"].value = (max(float(distance - radius), 0.0), float(distance))
        self._surface_vao(name).render(moderngl.TRIANGLES)

    @staticmethod
    def _markers(options: DrawOptions, rig: Rig) -> tuple[int, np.ndarray] | None:
        """The marker dots to paint: their count k and (MAX_MARKERS, 3) float32 rest positions
        (the first k rows); None when ``options`` paints none."""
        names = FP_NAMES if options.marker_fps is None else tuple(options.marker_fps)
        if options.marker_radius <= 0 or not names:
            return None
        if len(names) > MAX_MARKERS:
            raise ValueError(f"at most {MAX_MARKERS} marker dots; got {len(names)}")
        rest = np.zeros((MAX_MARKERS, 3), dtype=np.float32)
        if options.marker_positions is None:
            rest[: len(names)] = rig.fp_positions[[fp_index(n) for n in names]]
        else:
            given = np.asarray(options.marker_positions, dtype=np.float64)
            if given.shape != (len(names), 3):
                raise ValueError(f"marker_positions must be ({len(names)}, 3), one per marked FP; got shape {given.shape}")
            rest[: len(names)] = given
        return len(names), rest

    def _upload_heat(self, fp_name: str, rig: Rig) -> None:
        if fp_name == self._heat_fp:
            return
        joint = fp_index(fp_name) + 1
        heat = np.where(rig.joints == joint, rig.weights, 0.0).sum(axis=1)
        self._buffers["heat"].write(heat.astype(np.float32))
        self._heat_fp = fp_name

    def _draw_labels(self, view: np.ndarray, projection: np.ndarray, viewport: tuple[int, int], point_size: float) -> None:
        atlas, (cell_w, cell_h), _ = _glyph_atlas()
        program = self._programs["labels"]
        if self._atlas_texture is None:
            self._atlas_texture = self.ctx.texture((atlas.shape[1], atlas.shape[0]), 2, atlas.tobytes())
            self._atlas_texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
        if self._labels is None:
            self._labels = self._label_vao(program, cell_w, cell_h, point_size)
        vao, count = self._labels
        self._set_camera(program, view, projection)
        anchors = np.zeros((MAX_LABELS, 3), dtype=np.float32)
        anchors[: len(FP_NAMES)] = self._fp_skinned
        program["anchors"].write(anchors.tobytes())
        program["viewport_size"].value = tuple(float(v) for v in viewport)
        program["glyph_size"].value = (float(cell_w), float(cell_h))
        program["atlas_cell"].value = (cell_w / atlas.shape[1], cell_h / atlas.shape[0])
        self._atlas_texture.use(0)
        program["atlas"].value = 0
        self.ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        vao.render(moderngl.TRIANGLE_STRIP, vertices=4, instances=count)

    def _label_vao(self, program, cell_w: int, cell_h: int, point_size: float) -> tuple[moderngl.VertexArray, int]:
        _, _, advance = _glyph_atlas()
        rows = []
        for label, name in enumerate(FP_NAMES):
            x = point_size / 2.0 + 2.0
            for ch in name:
                code = ord(ch) - 32
                rows.append((label, x, -cell_h / 2.0, code % 16, code // 16))
                x += advance[ch]
        data = np.array(rows, dtype=np.float32)
        labels = data[:, 0].astype(np.int32)
        packed = np.zeros(len(rows), dtype=[("label", "i4"), ("offset", "f4", 2), ("cell", "f4", 2)])
        packed["label"], packed["offset"], packed["cell"] = labels, data[:, 1:3], data[:, 3:5]
        buffer = self.ctx.buffer(packed.tobytes())
        self._buffers["labels"] = buffer
        vao = self.ctx.vertex_array(program, [(buffer, "1i 2f 2f/i", "in_label", "in_offset", "in_cell")])
        return vao, len(rows)

    def release(self) -> None:
        """Free every GL object of the renderer."""
        self.release_rig()
        if self._labels is not None:
            self._labels[0].release()
        self._scratch.color_attachments[0].release()
        for obj in (self._scratch, self._joint_ubo, self._atlas_texture, *self._programs.values()):
            if obj is not None:
                obj.release()


def camera_eye(view: np.ndarray) -> np.ndarray:
    """(3,) float64 eye position of a (4, 4) view matrix."""
    view = np.asarray(view, dtype=np.float64)
    return -view[:3, :3].T @ view[:3, 3]


def render_rig_image(
    rig: Rig, transforms: np.ndarray | None = None, size: tuple[int, int] = (800, 800), *,
    camera: OrbitCamera | None = None, options: DrawOptions | None = None, samples: int = 4,
    ctx: moderngl.Context | None = None,
) -> np.ndarray:
    """One picture of ``rig`` posed by ``transforms`` ((31, 4, 4), default rest): (h, w, 3) uint8.

    ``size`` is (width, height); the default camera frames the rest mesh from the front. Uses
    :func:`shaders.contexts.default_context` unless ``ctx`` is given.
    """
    if ctx is None:
        from shaders.contexts import default_context

        ctx = default_context()
    width, height = size
    renderer = RigRenderer(ctx)
    target = OffscreenTarget(ctx, (width, height), samples=samples)
    try:
        renderer.upload(rig)
        if transforms is not None:
            renderer.set_transforms(transforms)
        camera = camera or OrbitCamera.framing(rig.vertices, aspect=width / height)
        renderer.draw(target.framebuffer, camera, options=options)
        return target.read_color()
    finally:
        target.release()
        renderer.release()
