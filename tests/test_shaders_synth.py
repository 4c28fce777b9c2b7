"""The GL marker renderer of ``easyrig synth``: dots where the truth says, hidden FPs invisible."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from rigging.rig import FP_NAMES, fp_index
from tests.conftest_gl import gl_ctx  # noqa: F401 - fixture
from tracking.markers import detect_markers


@pytest.fixture(scope="module")
def renderer(gl_ctx):  # noqa: F811
    from shaders.synth_render import GLMarkerRenderer

    r = GLMarkerRenderer(size=(640, 480), ctx=gl_ctx)
    yield r
    r.release()


def _yaw(renderer, degrees):
    rot = cv2.Rodrigues(np.array([0.0, np.radians(degrees), 0.0]))[0]
    return rot, renderer.pivot - rot @ renderer.pivot


def test_neutral_dots_are_detected_at_the_truth(renderer):
    image, markers, visible = renderer(np.zeros((30, 3)), np.eye(3), np.zeros(3))
    assert image.shape == (480, 640, 3) and image.dtype == np.uint8
    det = detect_markers(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    dist = np.linalg.norm(det.centers[:, None] - markers[None], axis=2)  # (detections, 30)
    nearest = dist.min(axis=0)
    # dots on smooth skin (brows, cheeks, lips, chin): found within 0.3 px of the projected centre,
    # but for the curvature bias of the lower lip's dots (0.34 px: the half of a dot on skin that
    # curves away is foreshortened more, pulling the centroid to the other half)
    smooth = [fp_index(n) for n in FP_NAMES if n.startswith(("brow", "cheek", "lip", "chin"))]
    assert visible[smooth].all()
    assert np.median(nearest[smooth]) < 0.3 and nearest[smooth].max() < 0.35
    # the crease FPs' dots sit on smooth skin beside the crease (marker sites): seen and found
    # within a pixel at rest, lids within 0.1 px
    creases = [fp_index(n) for n in ("eye_inner_l", "eye_outer_r", "mouth_corner_l", "mouth_corner_r")]
    assert visible[creases].all() and nearest[creases].max() < 1.0
    lids = [fp_index(n) for n in FP_NAMES if n.startswith("eyelid")]
    assert nearest[lids].max() < 0.1
    # most visible dots are found within a pixel; the detector misses a jaw dot (seen at 67
    # degrees, too thin for its roundness test)
    assert (nearest[visible] < 1.0).sum() >= 26


def test_marker_sites_leave_the_creases_and_stay_near_their_fp(renderer):
    from shaders.synth_render import CREASE_FPS, SITE_REACH_IOD, marker_sites

    rig = renderer.rig
    moved = np.linalg.norm(renderer.sites - rig.fp_positions, axis=1) / rig.iod
    crease = np.isin(FP_NAMES, CREASE_FPS)
    # smooth-skin FPs keep their anchor (which lies on the FP to float32 rounding)
    assert np.array_equal(renderer.site_triangles[~crease], rig.fp_triangles[~crease])
    assert np.all(moved[~crease] < 1e-5)
    assert np.all(moved[crease] > 0.01) and np.all(moved[crease] <= SITE_REACH_IOD + 1e-9)
    # lids: above the upper margin, below the lower; mouth corners and nostrils: lateral
    p, s = rig.fp_positions, renderer.sites
    assert s[fp_index("eyelid_upper_l"), 1] > p[fp_index("eyelid_upper_l"), 1]
    assert s[fp_index("eyelid_lower_r"), 1] < p[fp_index("eyelid_lower_r"), 1]
    assert s[fp_index("mouth_corner_l"), 0] > p[fp_index("mouth_corner_l"), 0]
    assert s[fp_index("nostril_r"), 0] < p[fp_index("nostril_r"), 0]
    # deterministic
    tris, bary = marker_sites(rig, 0.025 * rig.iod)
    assert np.array_equal(tris, renderer.site_triangles) and np.array_equal(bary, renderer.site_barycentric)


def test_head_turned_60_degrees_hides_the_far_side(renderer):
    rot, trans = _yaw(renderer, 60.0)
    image, markers, visible = renderer(np.zeros((30, 3)), rot, trans)
    # turning toward +X shows the right side of the face and hides the left one
    far = [fp_index(n) for n in FP_NAMES if n.endswith("_l")]
    assert not visible[far].any()
    assert visible[[fp_index("cheek_r"), fp_index("brow_mid_r"), fp_index("chin")]].all()
    # the truth follows the pose: the nose tip is projected where the rotated rig puts it
    rest = renderer(np.zeros((30, 3)), np.eye(3), np.zeros(3))[1]
    assert markers[fp_index("nose_tip"), 0] > rest[fp_index("nose_tip"), 0] + 20


def test_an_expression_unit_moves_the_dots(renderer):
    from rigging.reference import expression_units

    names, units = expression_units()
    offsets = 0.6 * units[names.index("mouth-open")]
    image, markers, visible = renderer(offsets, np.eye(3), np.zeros(3))
    rest = renderer(np.zeros((30, 3)), np.eye(3), np.zeros(3))[1]
    j = fp_index("lip_lower_mid")
    assert markers[j, 1] - rest[j, 1] > 10  # down in the image
    det = detect_markers(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
    lips = [fp_index(n) for n in ("lip_lower_mid", "lip_upper_mid", "chin")]
    # a stretched dot's centroid strays a little from its centre's skin point
    assert np.linalg.norm(det.centers[:, None] - markers[None, lips], axis=2).min(axis=0).max() < 0.75


def test_synth_command_renders_with_gl(tmp_path):
    from app.cli import main

    video, truth = tmp_path / "gl.avi", tmp_path / "t.json"
    assert main(["synth", "-o", str(video), "--truth", str(truth), "--size", "320x240", "--frames", "6",
                 "--seed", "3", "--nuisances", "noise", "--quiet"]) == 0
    data = json.loads(truth.read_text())
    assert len(data["frames"]) == 6 and data["size"] == [320, 240]
    assert abs(data["iod"] - 0.087) < 1e-3  # the reference rig's FPs, metres
    assert data["frames"][0]["visible"]["mouth_corner_l"] and data["frames"][0]["visible"]["chin"]
