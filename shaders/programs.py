"""Load the GLSL files under ``shaders/glsl/`` and build moderngl programs from them.

Every program the renderer uses is listed in :data:`PROGRAMS` (name -> stage files), so one test
can compile them all. A missing file raises :class:`ShaderNotFoundError` naming the path.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Mapping

import moderngl

#: Folder of the GLSL sources.
GLSL_DIR = Path(__file__).resolve().parent / "glsl"

#: Joint matrices the skinning uniform block holds: 31 are used by a face rig; 128 mat4 are 8 KiB,
#: half the 16 KiB every GL 4.3 implementation guarantees for a uniform block.
MAX_JOINTS = 128

#: Program name -> {stage: file}. Stages: vertex, fragment, geometry, compute; ``varyings`` lists the
#: transform-feedback outputs of a vertex-only program; ``defines`` are ``#define`` lines of this
#: program (after the caller's), which pick a variant of shared sources.
#: The skin shading comes in variants rather than runtime branches (see ``shade.frag``): with a
#: texture (``USE_TEXTURE``) and with marker dots (``USE_MARKERS``).
PROGRAMS: dict[str, dict[str, object]] = {
    "skin": {"vertex": "skin.vert", "varyings": ("out_position",)},
    "face_normals": {"compute": "face_normals.comp"},
    "vertex_normals": {"compute": "vertex_normals.comp"},
    "shade": {"vertex": "shade.vert", "fragment": "shade.frag"},
    "shade_textured": {"vertex": "shade.vert", "fragment": "shade.frag", "defines": {"USE_TEXTURE": 1}},
    "shade_marked": {"vertex": "shade.vert", "fragment": "shade.frag", "defines": {"USE_MARKERS": 1}},
    "shade_textured_marked": {
        "vertex": "shade.vert", "fragment": "shade.frag", "defines": {"USE_TEXTURE": 1, "USE_MARKERS": 1},
    },
    "heatmap": {"vertex": "shade.vert", "fragment": "heatmap.frag", "defines": {"USE_HEAT": 1}},
    "depth_view": {"vertex": "shade.vert", "fragment": "depth_view.frag"},
    "wireframe": {"vertex": "wire.vert", "fragment": "flat.frag"},
    "points": {"vertex": "points.vert", "fragment": "points.frag"},
    "labels": {"vertex": "labels.vert", "fragment": "labels.frag"},
    "depth_image": {"vertex": "depth_image.vert", "fragment": "depth_image.frag"},
}

_STAGE_ARGS = {"vertex": "vertex_shader", "fragment": "fragment_shader", "geometry": "geometry_shader"}

#: Keys of a :data:`PROGRAMS` entry that are not stage files.
NON_FILE_KEYS = ("varyings", "defines")
_VERSION_LINE = re.compile(r"^\s*#version[^\n]*\n", re.MULTILINE)


class ShaderNotFoundError(FileNotFoundError):
    """A GLSL file the program list names is not on disk."""


def load_source(name: str, *, defines: Mapping[str, object] | None = None) -> str:
    """The text of ``shaders/glsl/<name>``, with ``#define KEY VALUE`` lines after ``#version``.

    Raises ShaderNotFoundError naming the full path when the file is missing.
    """
    path = GLSL_DIR / name
    if not path.is_file():
        raise ShaderNotFoundError(f"{path}: shader source not found; the easyrig installation is incomplete")
    source = path.read_text()
    if defines:
        lines = "".join(f"#define {key} {value}\n" for key, value in defines.items())
        match = _VERSION_LINE.search(source)
        if match is None:
            source = lines + source
        else:
            source = source[: match.end()] + lines + source[match.end():]
    return source


def load_program(
    ctx: moderngl.Context, name: str, *, defines: Mapping[str, object] | None = None
) -> moderngl.Program | moderngl.ComputeShader:
    """Compile program ``name`` of :data:`PROGRAMS` on ``ctx``.

    Returns a moderngl.Program, or a moderngl.ComputeShader for a compute program. Compile errors
    come from moderngl with the GL info log.
    """
    try:
        spec = PROGRAMS[name]
    except KeyError:
        raise KeyError(f"unknown shader program {name!r}; known programs: {', '.join(PROGRAMS)}") from None
    defines = {**(defines or {}), **dict(spec.get("defines", {}))}  # type: ignore[arg-type]
    if "compute" in spec:
        return ctx.compute_shader(load_source(str(spec["compute"]), defines=defines))
    kwargs = {
        arg: load_source(str(spec[stage]), defines=defines) for stage, arg in _STAGE_ARGS.items() if stage in spec
    }
    if "varyings" in spec:
        kwargs["varyings"] = list(spec["varyings"])
    return ctx.program(**kwargs)
