"""Synthetic marker videos: the render_frame injection point, truth, nuisances, determinism."""
import json

import numpy as np
import pytest

from app.cli import main
from rigging.rig import FP_NAMES
from tracking.synth import SynthConfig, make_expression_units, make_scene, synthesize


class StubRenderer:
    """A render_frame that records its calls and draws nothing."""

    size = (96, 64)

    def __init__(self):
        self.calls = []

    def __call__(self, fp_offsets, head_rotation, head_translation):
        self.calls.append((fp_offsets.copy(), head_rotation.copy(), head_translation.copy()))
        markers = np.tile([48.0, 32.0], (30, 1)) + fp_offsets[:, :2] * 100
        return np.full((64, 96, 3), 128, np.uint8), markers, np.ones(30, bool)


def test_render_frame_is_injected_and_driven_by_the_animation(tmp_path):
    stub = StubRenderer()
    units = make_expression_units(seed=1)
    config = SynthConfig(size=(96, 64), frames=20, seed=1, nuisances=frozenset())
    truth = synthesize(tmp_path / "v.avi", config, render_frame=stub, units=units)
    assert len(truth["frames"]) == 20 and len(stub.calls) == 21  # + the rest pose for occluders
    f = truth["frames"][15]
    assert set(f["markers"]) == set(FP_NAMES) and set(f["fp_offsets"]) == set(FP_NAMES)
    weights = np.array(f["weights"])
    expected = np.tensordot(weights, units, axes=1)
    assert np.allclose([f["fp_offsets"][n] for n in FP_NAMES], expected)
    assert not np.any([truth["frames"][0]["fp_offsets"][n] for n in FP_NAMES])


def test_nuisances_and_seed(tmp_path):
    config = SynthConfig(size=(320, 240), frames=40, seed=4, occlusions=3)
    a = [f for f in make_scene(config).frames()]
    b = [f for f in make_scene(config).frames()]
    assert all(np.array_equal(x.image, y.image) for x, y in zip(a, b))
    visible = np.array([f.visible for f in a])
    assert visible[0].all() and not visible.all()
    with pytest.raises(ValueError, match="unknown nuisance"):
        SynthConfig(nuisances=frozenset({"rain"}))


def test_synth_and_track_commands(tmp_path):
    video, truth, track = tmp_path / "m.mp4", tmp_path / "t.json", tmp_path / "track.json"
    assert main(["synth", "-o", str(video), "--truth", str(truth), "--size", "320x240", "--frames", "30",
                 "--seed", "2", "--nuisances", "noise,occlusion", "--renderer", "dots", "--quiet"]) == 0
    data = json.loads(truth.read_text())
    assert data["size"] == [320, 240] and len(data["frames"]) == 30
    assert main(["track", str(video), "-o", str(track), "--quiet"]) == 0
    out = json.loads(track.read_text())
    assert out["fps"] == 30 and out["size"] == [320, 240] and len(out["frames"]) == 30
    frame = out["frames"][10]
    assert set(frame["fp_offsets"]) == set(FP_NAMES)
    assert np.array(frame["head"]["rotation"]).shape == (3, 3) and len(frame["head"]["translation"]) == 3
    assert frame["markers"]["nose_tip"] is not None


def test_track_command_errors(tmp_path, capsys):
    out = tmp_path / "t.json"
    assert main(["track", str(tmp_path / "missing.mp4"), "-o", str(out)]) == 2
    assert "missing.mp4: video file not found" in capsys.readouterr().err
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 4000)
    assert main(["track", str(bad), "-o", str(out)]) == 2
    assert "bad.mp4" in capsys.readouterr().err
    assert not out.exists()
