"""The tracker on the GL-rendered reference rig (the benchmark's renderer): dots on skin that an
expression stretches unevenly."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from rigging.rig import fp_index
from tests.conftest_gl import gl_ctx  # noqa: F401 - fixture
from tracking.tracker import FaceTracker, TrackerConfig


@pytest.fixture(scope="module")
def closing_lids(gl_ctx):  # noqa: F811
    """Frames of the reference rig whose upper lids close by 0.07 IOD (the lid skin, and the dot on
    it, stretched into a teardrop) with the head turning a little, and the truth."""
    from shaders.synth_render import GLMarkerRenderer

    render = GLMarkerRenderer(size=(640, 480), ctx=gl_ctx)
    iod = render.rig.iod
    frames = []
    for k in range(16):
        offsets = np.zeros((30, 3))
        lid = -0.07 * iod * min(max(k - 3, 0) / 10.0, 1.0)
        offsets[[fp_index("eyelid_upper_l"), fp_index("eyelid_upper_r")], 1] = lid
        angle = np.radians(4.0) * k / 15.0
        rot = cv2.Rodrigues(np.array([0.0, angle, 0.0]))[0]
        image, markers, visible = render(offsets, rot, render.pivot - rot @ render.pivot)
        frames.append((cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), markers, visible))
    render.release()
    return frames


def test_dots_on_a_closing_lid_are_reported_at_their_centres(closing_lids):
    """The upper lid's dot stretched by the lid's closing is reported near its centre, not at the
    centroid of its teardrop image (2.1-2.4 px off when the lid has closed): the tracker predicts the
    stretch from the target's skinning, driven by the FP offsets that move the lid's marker site as
    it moved (most of it: the solve is damped, see SKIN_PRIOR)."""
    tracker = FaceTracker(config=TrackerConfig(smoothing=None))
    lids = [fp_index("eyelid_upper_l"), fp_index("eyelid_upper_r")]
    errors = []
    for k, (gray, markers, visible) in enumerate(closing_lids):
        result = tracker.process(gray, k / 30.0)
        assert visible[lids].all() and result.found[lids].all()
        errors.append(np.linalg.norm(result.markers[lids] - markers[lids], axis=1))
    assert tracker._eccentricity is not None and tracker._eccentricity.skin is not None
    errors = np.array(errors)
    assert errors[:3].max() < 0.3  # still
    assert errors[-4:].max() < 1.2, errors[-4:]  # closed
