"""The glTF rig file (rigging/rigfile.py): exact round trip, validator-clean, readable by Blender."""
from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from rigging.errors import RigFileError
from rigging.rig import FP_NAMES, JOINT_NAMES, Rig
from rigging.rigfile import (
    FORMAT_VERSION, WEIGHT_SUM_TOLERANCE, gltf_influences, read_rig, rig_from_glb_bytes, rig_to_glb_bytes, write_rig,
)
from tests.conftest import make_small_rig
from tools.gltf_validate import problems, validate_glb, validator_available

needs_validator = pytest.mark.skipif(not validator_available(), reason="node or the gltf-validator npm package is missing")

BLENDER_SCRIPT = Path(__file__).parent / "data" / "blender_import_rig.py"


def f32(a) -> np.ndarray:
    """The float32 values of ``a``, as float64."""
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def glb_json(data: bytes) -> dict:
    length = struct.unpack_from("<I", data, 12)[0]
    return json.loads(data[20:20 + length])


def assert_validator_clean(path) -> dict:
    report = validate_glb(path)
    issues = report["issues"]
    assert (issues["numErrors"], issues["numWarnings"]) == (0, 0), problems(report)
    return report


# --- round trip ----------------------------------------------------------------------------


def test_round_trip_exact_to_float32(tmp_path, small_rig):
    path = tmp_path / "rig.glb"
    write_rig(small_rig, path)
    back = read_rig(path)
    np.testing.assert_array_equal(back.vertices, f32(small_rig.vertices))
    np.testing.assert_array_equal(back.faces, small_rig.faces)
    np.testing.assert_array_equal(back.fp_positions, f32(small_rig.fp_positions))
    np.testing.assert_array_equal(back.head_position, f32(small_rig.head_position))
    np.testing.assert_array_equal(back.joints, small_rig.joints)
    # Normalised float64 weights survive as their plain float32 values.
    np.testing.assert_array_equal(back.weights, f32(small_rig.weights))
    np.testing.assert_array_equal(back.fp_triangles, small_rig.fp_triangles)
    np.testing.assert_array_equal(back.fp_barycentric, f32(small_rig.fp_barycentric))
    np.testing.assert_array_equal(back.vertex_ids, small_rig.vertex_ids)
    assert back.extras == {"credit": "test rig", "seed": 0}
    assert [p.name for p in tmp_path.iterdir()] == ["rig.glb"]  # no temporary left


def test_second_round_trip_is_identity(tmp_path):
    rig = make_small_rig(3)
    once = rig_from_glb_bytes(rig_to_glb_bytes(rig))
    twice = rig_from_glb_bytes(rig_to_glb_bytes(once))
    for name in ("vertices", "faces", "fp_positions", "head_position", "joints", "weights", "fp_barycentric"):
        np.testing.assert_array_equal(getattr(twice, name), getattr(once, name), err_msg=name)


def test_optional_fields_absent(tmp_path):
    rig = make_small_rig(1)
    rig.fp_triangles = rig.fp_barycentric = rig.vertex_ids = None
    rig.extras = {}
    back = rig_from_glb_bytes(rig_to_glb_bytes(rig))
    assert back.fp_triangles is None and back.fp_barycentric is None and back.vertex_ids is None
    assert back.extras == {}


def test_file_layout(small_rig):
    doc = glb_json(rig_to_glb_bytes(small_rig))
    nodes = doc["nodes"]
    assert [nodes[i]["name"] for i in doc["skins"][0]["joints"]] == list(JOINT_NAMES)
    assert doc["scenes"][0]["nodes"] == [0, 1]
    mesh_node = nodes[0]
    assert "translation" not in mesh_node and "matrix" not in mesh_node
    head = nodes[1]
    assert head["name"] == "head" and len(head["children"]) == 30
    # FP node world position = head translation + its own (float32) translation.
    world = np.array(head["translation"]) + np.array([nodes[c]["translation"] for c in head["children"]])
    np.testing.assert_allclose(world, small_rig.fp_positions, atol=1e-7)
    attributes = doc["meshes"][0]["primitives"][0]["attributes"]
    assert set(attributes) == {"POSITION", "NORMAL", "JOINTS_0", "WEIGHTS_0", "JOINTS_1", "WEIGHTS_1"}
    easyrig = mesh_node["extras"]["easyrig"]
    assert easyrig["version"] == FORMAT_VERSION
    assert easyrig["extras"]["credit"] == "test rig"
    # Inverse bind matrices undo each joint's world translation.
    ibm_accessor = doc["accessors"][doc["skins"][0]["inverseBindMatrices"]]
    assert (ibm_accessor["count"], ibm_accessor["type"]) == (31, "MAT4")


def test_influences_cleaned_for_gltf():
    joints = np.array([
        [3, 3, 5, 0, 0, 0, 0, 0],      # joint 3 twice: merged into the first slot
        [7, 2, 9, 1, 4, 6, 8, 10],     # a zero weight in slot 1: its joint becomes 0
        [4, 5, 6, 7, 8, 9, 10, 11],    # all weights zero: goes to the head
    ])
    weights = np.array([
        [0.25, 0.25, 0.5, 0, 0, 0, 0, 0],
        [0.5, 0.0, 0.5, 0, 0, 0, 0, 0],
        [0.0] * 8,
    ])
    j, w = gltf_influences(joints, weights)
    assert j.dtype == np.uint16 and w.dtype == np.float32
    np.testing.assert_array_equal(j, [[3, 0, 5, 0, 0, 0, 0, 0], [7, 0, 9, 0, 0, 0, 0, 0], [0] * 8])
    np.testing.assert_array_equal(w, np.array([[0.5, 0, 0.5, 0, 0, 0, 0, 0], [0.5, 0, 0.5, 0, 0, 0, 0, 0],
                                               [1, 0, 0, 0, 0, 0, 0, 0]], dtype=np.float32))


def test_unnormalised_weights_sum_to_one_in_float32():
    rng = np.random.default_rng(7)
    joints = np.argsort(rng.random((500, 31)), axis=1)[:, :8]
    weights = rng.random((500, 8)) * 3.0  # sums near 12, not 1
    _, w = gltf_influences(joints, weights)
    sums = w.astype(np.float64).sum(axis=1)
    assert np.abs(sums - 1).max() <= WEIGHT_SUM_TOLERANCE
    np.testing.assert_allclose(w, weights / weights.sum(axis=1, keepdims=True), atol=3e-7)


# --- the Khronos validator and Blender -----------------------------------------------------


@needs_validator
@pytest.mark.parametrize("seed", [0, 5])
def test_validator_clean(tmp_path, seed):
    path = tmp_path / "rig.glb"
    write_rig(make_small_rig(seed, subdivisions=3), path)
    report = assert_validator_clean(path)
    info = report["info"]
    assert (info["totalVertexCount"], info["totalTriangleCount"]) == (642, 1280)
    assert info["animationCount"] == 0 and info["hasSkins"] is True


@needs_validator
def test_validator_clean_with_head_only_and_duplicate_joints(tmp_path):
    rig = make_small_rig(2)
    joints = rig.joints.copy()
    weights = rig.weights.copy()
    joints[:, 0] = 0  # head in slot 0 ...
    weights[:, 5:] = 0.0  # ... and unused slots, whose joint must become 0 too
    joints[::2, 2] = joints[::2, 1]  # and a repeated joint on every other vertex
    weights /= weights.sum(axis=1, keepdims=True)
    rig.joints, rig.weights = joints, weights
    path = tmp_path / "rig.glb"
    write_rig(rig, path)
    assert_validator_clean(path)
    back = read_rig(path)
    np.testing.assert_allclose(back.dense_weights(), rig.dense_weights(), atol=3e-7)


def blender_env() -> dict[str, str]:
    """The environment without this interpreter's folders on PATH.

    Debian's Blender embeds the system Python and takes its home from the first python3 on PATH:
    under pyenv or a virtualenv it would pick that one and miss the system numpy it needs.
    """
    ours = {os.path.dirname(sys.executable), os.path.join(sys.prefix, "bin"), os.path.join(sys.base_prefix, "bin")}
    ours.discard("/usr/bin")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONHOME", "PYTHONPATH")}
    env["PATH"] = os.pathsep.join(
        d for d in env.get("PATH", "").split(os.pathsep) if d not in ours and "pyenv" not in d
    )
    return env


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("blender") is None, reason="blender is not on PATH")
def test_blender_imports_armature_and_vertex_groups(tmp_path, small_rig):
    path = tmp_path / "rig.glb"
    write_rig(small_rig, path)
    proc = subprocess.run(
        ["blender", "--background", "--factory-startup", "--python", str(BLENDER_SCRIPT), "--", str(path)],
        capture_output=True, text=True, timeout=300, check=False, env=blender_env(),
    )
    lines = [line for line in proc.stdout.splitlines() if line.startswith("EASYRIG_RESULT ")]
    assert lines, proc.stdout[-2000:] + proc.stderr[-2000:]
    result = json.loads(lines[0][len("EASYRIG_RESULT "):])
    assert result["armatures"] == 1 and result["meshes"] == 1
    assert result["bones"] == list(JOINT_NAMES)
    assert sorted(result["groups"]) == sorted(JOINT_NAMES)
    assert result["vertices"] == len(small_rig.vertices)
    np.testing.assert_allclose(result["weight_sums"], 1.0, atol=1e-5)
    # glTF +Y up becomes Blender +Z up: (x, y, z) -> (x, -z, y).
    x, y, z = small_rig.fp_positions[FP_NAMES.index("nose_tip")]
    np.testing.assert_allclose(result["bone_heads"]["nose_tip"], [x, -z, y], atol=1e-6)


# --- bad files -----------------------------------------------------------------------------


def test_missing_file(tmp_path):
    path = tmp_path / "none.glb"
    with pytest.raises(RigFileError, match="rig file not found") as exc:
        read_rig(path)
    assert str(path) in str(exc.value)


def test_folder(tmp_path):
    with pytest.raises(RigFileError, match="is a folder"):
        read_rig(tmp_path)


@pytest.mark.parametrize("data", [b"", b"hello, this is text", bytes(np.random.default_rng(0).integers(0, 256, 500, dtype=np.uint8))])
def test_junk(tmp_path, data):
    path = tmp_path / "junk.glb"
    path.write_bytes(data)
    with pytest.raises(RigFileError) as exc:
        read_rig(path)
    message = str(exc.value)
    assert str(path) in message and "\n" not in message and "easyrig" in message


def test_truncated(tmp_path, small_rig):
    data = rig_to_glb_bytes(small_rig)
    for cut in (len(data) // 2, 40, 24):
        with pytest.raises(RigFileError, match="truncated|damaged"):
            rig_from_glb_bytes(data[:cut], source="cut.glb")


def test_glb_that_is_not_a_rig(tmp_path):
    path = tmp_path / "plain.glb"
    trimesh.creation.icosphere(subdivisions=2).export(path)
    with pytest.raises(RigFileError, match="not an easyrig rig") as exc:
        read_rig(path)
    assert str(path) in str(exc.value)


def test_newer_format_version(small_rig):
    data = rig_to_glb_bytes(small_rig)
    doc = glb_json(data)
    doc["nodes"][0]["extras"]["easyrig"]["version"] = FORMAT_VERSION + 1
    text = json.dumps(doc).encode()
    text += b" " * ((-len(text)) % 4)
    old_len = struct.unpack_from("<I", data, 12)[0]
    binary = data[20 + old_len:]
    patched = struct.pack("<III", 0x46546C67, 2, 20 + len(text) + len(binary)) + struct.pack("<II", len(text), 0x4E4F534A) + text + binary
    with pytest.raises(RigFileError, match="newer than this easyrig"):
        rig_from_glb_bytes(patched, source="new.glb")


def test_write_errors(tmp_path, small_rig):
    with pytest.raises(RigFileError, match="does not exist"):
        write_rig(small_rig, tmp_path / "missing" / "rig.glb")
    bad = Rig(**{**small_rig.__dict__, "extras": {"thing": object()}})
    with pytest.raises(RigFileError, match="not plain JSON"):
        write_rig(bad, tmp_path / "rig.glb")
    assert list(tmp_path.iterdir()) == []
