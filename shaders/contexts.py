"""Offscreen OpenGL contexts: EGL (moderngl standalone) and OSMesa (glfw's null platform).

The platform comes from the ``platform`` argument (the CLI's ``--gl``), else the ``EASYRIG_GL``
environment variable (``egl`` or ``osmesa``), else EGL with OSMesa as the fallback (DESIGN.md).
Both give OpenGL 4.5 core on Mesa llvmpipe, which the renderer needs (compute shaders: 4.3).

A missing system library raises :class:`GLUnavailableError` naming the library and the Debian
package that provides it.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os

import moderngl

from rigging.errors import EasyrigError

log = logging.getLogger(__name__)

#: The offscreen platforms, in the order tried when none is asked for.
GL_PLATFORMS: tuple[str, ...] = ("egl", "osmesa")

#: Environment variable that picks the platform.
GL_ENV = "EASYRIG_GL"

#: OpenGL version the renderer needs: compute shaders (normals) and std430 storage buffers are 4.3.
REQUIRED_GL = 430

#: Sonames glfw's OSMesa backend tries, newest first (Debian libosmesa6 ships libOSMesa.so.8).
OSMESA_SONAMES: tuple[str, ...] = ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so")


class GLUnavailableError(EasyrigError):
    """No offscreen OpenGL context could be made; the message names the library and its package."""


def requested_platform(platform: str | None = None) -> str | None:
    """The platform asked for by ``platform`` or ``EASYRIG_GL``; None when neither says.

    Raises GLUnavailableError for a name that is not in :data:`GL_PLATFORMS`.
    """
    name = platform if platform else os.environ.get(GL_ENV, "").strip()
    if not name:
        return None
    name = name.lower()
    if name not in GL_PLATFORMS:
        source = "--gl" if platform else GL_ENV
        raise GLUnavailableError(
            f"{source}={name!r} is not an OpenGL platform; use one of: {', '.join(GL_PLATFORMS)}"
        )
    return name


def create_context(platform: str | None = None, *, require: int = REQUIRED_GL) -> moderngl.Context:
    """A new offscreen moderngl context on ``platform`` (see module docstring for the choice).

    Parameters
    ----------
    platform : {'egl', 'osmesa'}, optional
        Overrides ``EASYRIG_GL``. Without either, EGL is tried first and OSMesa second.
    require : int
        Minimum OpenGL version as moderngl writes it (430 = 4.3).

    Returns
    -------
    moderngl.Context
        ``ctx.extra['platform']`` names the platform used. The context is current.
    """
    name = requested_platform(platform)
    if name is not None:
        return _CREATORS[name](require)
    errors = []
    for candidate in GL_PLATFORMS:
        try:
            return _CREATORS[candidate](require)
        except GLUnavailableError as exc:
            log.debug("OpenGL platform %s unavailable: %s", candidate, exc)
            errors.append(str(exc))
    raise GLUnavailableError("no offscreen OpenGL platform works: " + "; ".join(errors))


_DEFAULT_CONTEXTS: dict[str | None, moderngl.Context] = {}


def default_context(platform: str | None = None) -> moderngl.Context:
    """One shared offscreen context per process and platform, made on first use.

    The CLI, :func:`shaders.renderer.render_rig_image`, :func:`shaders.depth.render_depth` and the
    test suite share it, so a process holds one context unless it asks for more.
    """
    key = requested_platform(platform)
    ctx = _DEFAULT_CONTEXTS.get(key)
    if ctx is None:
        ctx = create_context(key)
        _DEFAULT_CONTEXTS[key] = ctx
    return ctx


def _check_version(ctx: moderngl.Context, platform: str, require: int) -> moderngl.Context:
    if ctx.version_code < require:
        version = ctx.info.get("GL_VERSION", ctx.version_code)
        ctx.release()
        raise GLUnavailableError(
            f"{platform}: OpenGL {version} is older than the {require // 100}.{require % 100 // 10} "
            "the renderer needs; install Mesa's drivers (Debian libgl1-mesa-dri)"
        )
    ctx.extra = {"platform": platform}
    return ctx


def _create_egl(require: int) -> moderngl.Context:
    if ctypes.util.find_library("EGL") is None:
        raise GLUnavailableError(
            "egl: the system library libEGL.so.1 is missing; install the Debian packages libegl1 and libegl-mesa0"
        )
    try:
        ctx = moderngl.create_context(standalone=True, backend="egl", require=330)
    except Exception as exc:  # glcontext raises bare Exceptions
        raise GLUnavailableError(
            f"egl: no EGL context could be made ({exc}); install Mesa's EGL driver, Debian package libegl-mesa0"
        ) from None
    return _check_version(ctx, "egl", require)


class _OSMesaLoader:
    """The loader object moderngl.init_context wants: GL entry points from OSMesaGetProcAddress."""

    def __init__(self, library: ctypes.CDLL, window) -> None:
        self._get_proc = library.OSMesaGetProcAddress
        self._get_proc.restype = ctypes.c_void_p
        self._get_proc.argtypes = [ctypes.c_char_p]
        self.window = window

    def load_opengl_function(self, name: str) -> int:
        return self._get_proc(name.encode("ascii")) or 0

    def __enter__(self) -> None:
        import glfw

        glfw.make_context_current(self.window)

    def __exit__(self, *args) -> None:
        pass

    def release(self) -> None:
        import glfw

        if self.window is not None:
            glfw.destroy_window(self.window)
            self.window = None


def _load_osmesa() -> ctypes.CDLL:
    names = [*OSMESA_SONAMES]
    found = ctypes.util.find_library("OSMesa")
    if found:
        names.append(found)
    for soname in names:
        try:
            return ctypes.CDLL(soname)
        except OSError:
            continue
    raise GLUnavailableError(
        "osmesa: the system library libOSMesa.so.8 is missing; install the Debian package libosmesa6"
    )


def _create_osmesa(require: int) -> moderngl.Context:
    library = _load_osmesa()
    try:
        import glfw
    except ImportError as exc:
        raise GLUnavailableError(f"osmesa: the Python package glfw is missing ({exc}); pip install glfw") from None
    reporting = glfw.ERROR_REPORTING
    glfw.ERROR_REPORTING = "raise"
    try:
        glfw.init_hint(glfw.PLATFORM, glfw.PLATFORM_NULL)
        if not glfw.init():
            raise GLUnavailableError("osmesa: glfw could not start its null platform (glfw >= 3.4 needed)")
        glfw.default_window_hints()
        glfw.window_hint(glfw.CONTEXT_CREATION_API, glfw.OSMESA_CONTEXT_API)
        glfw.window_hint(glfw.VISIBLE, glfw.FALSE)
        glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, require // 100)
        glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, require % 100 // 10)
        glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
        window = glfw.create_window(16, 16, "easyrig offscreen", None, None)
        if not window:
            raise GLUnavailableError("osmesa: glfw made no OSMesa window; install the Debian package libosmesa6")
        glfw.make_context_current(window)
    except glfw.GLFWError as exc:
        raise GLUnavailableError(
            f"osmesa: glfw could not make an OSMesa context ({exc}); install the Debian package libosmesa6"
        ) from None
    finally:
        glfw.ERROR_REPORTING = reporting
    loader = _OSMesaLoader(library, window)
    moderngl.init_context(loader)
    ctx = moderngl.get_context()
    ctx.extra = {"platform": "osmesa"}
    ctx._easyrig_loader = loader  # keeps the glfw window alive as long as the context
    return _check_version(ctx, "osmesa", require)


_CREATORS = {"egl": _create_egl, "osmesa": _create_osmesa}
