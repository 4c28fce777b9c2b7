"""The foundation's command line: reference, pose, bad input (one line, exit status 2)."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from app.cli import main
from rigging.mesh import load_mesh
from rigging.reference import load_reference
from rigging.rigfile import read_rig


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, timeout=300)


def test_help_lists_working_subcommands():
    out = run_cli("--help").stdout
    for name in ("reference", "pose"):
        assert f"    {name}" in out


def test_a_subcommand_imports_only_its_own_modules():
    """``easyrig rig`` registers the rig's subcommand alone: OpenCV and SciPy's optimiser (``track``'s)
    stay out of its start; ``easyrig --help`` still lists every subcommand."""
    code = ("import sys; from app.cli import build_parser, _requested; p = build_parser(_requested(['-v', 'rig', 'x.obj'])); "
            "print(sorted(p._subparsers._group_actions[0].choices), 'cv2' in sys.modules, 'scipy.optimize' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120).stdout.strip()
    assert out == "['rig'] False False"
    assert "    track" in run_cli("--help").stdout


def test_reference_export_round_trips(tmp_path):
    path = tmp_path / "ref.glb"
    assert main(["reference", "-o", str(path)]) == 0
    ref, back = load_reference(), read_rig(path)
    np.testing.assert_array_equal(back.vertices, ref.vertices.astype(np.float32))
    np.testing.assert_array_equal(back.joints, ref.joints)
    assert oct(path.stat().st_mode & 0o777) != "0o600"  # a normal file, not mkstemp's private mode


def test_pose_moves_the_chin(tmp_path):
    ref_path = tmp_path / "ref.glb"
    main(["reference", "-o", str(ref_path)])
    offsets = tmp_path / "open.json"
    offsets.write_text(json.dumps({"chin": [0.0, -0.01, 0.0]}))
    out = tmp_path / "open.obj"
    assert main(["pose", str(ref_path), "--offsets", str(offsets), "-o", str(out)]) == 0
    rig = read_rig(ref_path)
    posed = load_mesh(out)
    moved = rig.vertices[:, 1] - posed.vertices[:, 1]
    chin_weight = rig.dense_weights()[:, 1 + 27]
    np.testing.assert_allclose(moved, 0.01 * chin_weight, atol=2e-6)  # OBJ text keeps ~1e-7 m
    assert moved.max() > 0.009


@pytest.mark.parametrize(
    "payload, message",
    [
        ('{"nose": [0, 0, 0]}', "unknown feature point 'nose'; valid names are: brow_inner_l"),
        ('{"chin": [0, 0]}', "offset of 'chin' must be 3 finite numbers"),
        ("[1, 2, 3]", "offsets must be a JSON object"),
        ("{not json", "not valid JSON"),
    ],
)
def test_pose_bad_offsets(tmp_path, payload, message):
    ref_path = tmp_path / "ref.glb"
    main(["reference", "-o", str(ref_path)])
    offsets = tmp_path / "bad.json"
    offsets.write_text(payload)
    out = tmp_path / "posed.obj"
    res = run_cli("pose", str(ref_path), "--offsets", str(offsets), "-o", str(out))
    assert res.returncode == 2
    assert message in res.stderr and str(offsets) in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json", "ref.glb"]  # nothing half-written


def test_pose_missing_rig_and_folder(tmp_path):
    offsets = tmp_path / "o.json"
    offsets.write_text("{}")
    res = run_cli("pose", str(tmp_path / "nope.glb"), "--offsets", str(offsets), "-o", str(tmp_path / "x.obj"))
    assert res.returncode == 2 and "nope.glb" in res.stderr
    res = run_cli("reference", "-o", str(tmp_path / "no" / "such" / "ref.glb"))
    assert res.returncode == 2 and "does not exist" in res.stderr


def test_allocator_setting_takes_on_glibc_and_can_be_left_off(monkeypatch):
    import platform

    from app.cliutil import tune_allocator

    monkeypatch.setenv("EASYRIG_MALLOC_TUNING", "0")
    assert tune_allocator() is False
    monkeypatch.delenv("EASYRIG_MALLOC_TUNING")
    if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":
        assert tune_allocator() is True
