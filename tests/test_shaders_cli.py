"""``easyrig render``: a track to MP4 and PNGs, offscreen."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from app.cli import main
from tests.conftest_gl import gl_ctx, random_rig  # noqa: F401 - fixture

pytestmark = pytest.mark.gl


@pytest.fixture
def rig_and_track(tmp_path):
    rigfile = pytest.importorskip("rigging.rigfile")
    rig = random_rig(31, subdivisions=2)
    rig_path = tmp_path / "rig.glb"
    rigfile.write_rig(rig, rig_path)
    frames = []
    for k in range(4):
        angle = 0.1 * k
        rotation = [[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]]
        frames.append({"t": k / 10, "markers": {}, "fp_offsets": {"nose_tip": [0, 0, 0.1 * k], "chin": [0, -0.05 * k, 0]},
                       "head": {"rotation": rotation, "translation": [0.0, 0.0, 0.0]}})
    track_path = tmp_path / "track.json"
    track_path.write_text(json.dumps({"fps": 10, "size": [64, 48], "frames": frames}))
    return rig_path, track_path


def test_render_writes_video_and_pngs(gl_ctx, rig_and_track, tmp_path):  # noqa: F811
    rig_path, track_path = rig_and_track
    out = tmp_path / "out.mp4"
    frames = tmp_path / "frames"
    status = main(["render", str(rig_path), "--track", str(track_path), "-o", str(out), "--frames", str(frames),
                   "--msaa", "0", "-q", "--overlay", "points"])
    assert status == 0
    video = cv2.VideoCapture(str(out))
    count, first = 0, None
    while True:
        ok, image = video.read()
        if not ok:
            break
        first = image if first is None else first
        count += 1
    assert count == 4 and first.shape == (48, 64, 3)
    assert video.get(cv2.CAP_PROP_FPS) == pytest.approx(10)
    pngs = sorted(p.name for p in frames.iterdir())
    assert pngs == [f"frame_{k:05d}.png" for k in range(4)]
    a, b = (cv2.imread(str(frames / pngs[k])).astype(int) for k in (0, 3))
    assert np.abs(a - b).max() > 50  # the head turned and the nose moved
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries left


def test_bad_track_exits_2_and_writes_nothing(rig_and_track, tmp_path, capsys):
    rig_path, track_path = rig_and_track
    track_path.write_text(json.dumps({"fps": 30, "frames": [{"fp_offsets": {"nose": [0, 0, 1]}}]}))
    out = tmp_path / "out.mp4"
    assert main(["render", str(rig_path), "--track", str(track_path), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert "frame 0" in err and "'nose'" in err
    assert not out.exists()


def test_missing_output_is_refused(rig_and_track, capsys):
    rig_path, track_path = rig_and_track
    assert main(["render", str(rig_path), "--track", str(track_path)]) == 2
    assert "nothing to write" in capsys.readouterr().err
