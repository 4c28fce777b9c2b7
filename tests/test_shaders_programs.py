"""Every GLSL program compiles; the loader names a missing file."""
from __future__ import annotations

import pytest

from shaders.programs import (
    GLSL_DIR, MAX_JOINTS, NON_FILE_KEYS, PROGRAMS, ShaderNotFoundError, load_program, load_source,
)
from tests.conftest_gl import gl_ctx  # noqa: F401 - fixture

pytestmark = pytest.mark.gl


@pytest.mark.parametrize("name", sorted(PROGRAMS))
def test_every_program_compiles(gl_ctx, name):  # noqa: F811
    program = load_program(gl_ctx, name, defines={"MAX_JOINTS": MAX_JOINTS})
    assert program.glo > 0
    program.release()


def test_skinning_block_holds_at_least_64_joints(gl_ctx):  # noqa: F811
    program = load_program(gl_ctx, "skin", defines={"MAX_JOINTS": MAX_JOINTS})
    assert MAX_JOINTS >= 64
    assert program["Joints"].size == MAX_JOINTS * 64
    program.release()


def test_missing_file_is_named():
    with pytest.raises(ShaderNotFoundError, match=r"glsl/nothing\.vert"):
        load_source("nothing.vert")


def test_defines_go_after_version_line():
    source = load_source("skin.vert", defines={"MAX_JOINTS": 77})
    lines = source.splitlines()
    assert lines[0].startswith("#version")
    assert lines[1] == "#define MAX_JOINTS 77"


def test_every_listed_file_exists():
    files = {f for spec in PROGRAMS.values() for key, f in spec.items() if key not in NON_FILE_KEYS}
    assert all((GLSL_DIR / f).is_file() for f in files)
    assert {p.name for p in GLSL_DIR.glob("*.*")} == files


def test_unknown_program_lists_known(gl_ctx):  # noqa: F811
    with pytest.raises(KeyError, match="skin"):
        load_program(gl_ctx, "nope")
