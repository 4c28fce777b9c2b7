"""Platform choice and the messages that name a missing library."""
from __future__ import annotations

import os

import pytest

import shaders.contexts as contexts
from rigging.errors import EasyrigError
from shaders.contexts import GLUnavailableError, requested_platform
from tests.conftest_gl import gl_ctx  # noqa: F401 - fixture


def test_platform_comes_from_argument_then_environment(monkeypatch):
    monkeypatch.setenv("EASYRIG_GL", "osmesa")
    assert requested_platform(None) == "osmesa"
    assert requested_platform("EGL") == "egl"
    monkeypatch.delenv("EASYRIG_GL")
    assert requested_platform(None) is None


def test_unknown_platform_lists_the_valid_ones(monkeypatch):
    monkeypatch.setenv("EASYRIG_GL", "vulkan")
    with pytest.raises(GLUnavailableError, match="EASYRIG_GL='vulkan'.*egl, osmesa"):
        requested_platform()
    assert issubclass(GLUnavailableError, EasyrigError)


@pytest.mark.gl
def test_shared_context_is_on_the_requested_platform(gl_ctx):  # noqa: F811
    wanted = os.environ.get("EASYRIG_GL")
    assert gl_ctx.extra["platform"] == (wanted or gl_ctx.extra["platform"])
    assert gl_ctx.version_code >= contexts.REQUIRED_GL


def test_missing_egl_names_the_debian_package(monkeypatch):
    monkeypatch.setattr(contexts.ctypes.util, "find_library", lambda name: None)
    with pytest.raises(GLUnavailableError, match="libEGL.*libegl1"):
        contexts.create_context("egl")


def test_missing_osmesa_names_the_debian_package(monkeypatch):
    monkeypatch.setattr(contexts.ctypes.util, "find_library", lambda name: None)
    monkeypatch.setattr(contexts, "OSMESA_SONAMES", ("libOSMesa-not-here.so.99",))
    with pytest.raises(GLUnavailableError, match="libOSMesa.*libosmesa6"):
        contexts.create_context("osmesa")


def test_no_platform_at_all_lists_both(monkeypatch):
    monkeypatch.delenv("EASYRIG_GL", raising=False)
    monkeypatch.setattr(contexts.ctypes.util, "find_library", lambda name: None)
    monkeypatch.setattr(contexts, "OSMESA_SONAMES", ("libOSMesa-not-here.so.99",))
    with pytest.raises(GLUnavailableError, match="libegl1.*libosmesa6"):
        contexts.create_context()
