"""Head pose, expression removal, retargeting and One Euro smoothing on exact synthetic data."""
import cv2
import numpy as np

from tracking.filters import OneEuroFilter, OneEuroParams
from tracking.headpose import HeadPose, fit_head_pose, lift_neutral, pose_points, project, remove_head_motion
from tracking.retarget import Retargeter

RNG = np.random.default_rng(7)
MODEL = np.column_stack([RNG.uniform(-0.6, 0.6, (12, 2)), RNG.uniform(-0.3, 0.3, 12)])
OFFSET = np.array([0.1, -0.3])


def test_pose_fit_recovers_a_known_rotation_and_translation():
    rot = cv2.Rodrigues(np.array([0.15, -0.2, 0.05]))[0]
    pose = HeadPose(rot, np.array([0.1, -0.05, 0.3]))
    targets = project(pose_points(pose, MODEL), 7.0, OFFSET)
    fit = fit_head_pose(MODEL, targets, distance=7.0, offset=OFFSET)
    assert np.abs(fit.rotation - rot).max() < 1e-8
    assert np.abs(fit.translation - pose.translation).max() < 1e-8


def test_neutral_gives_exactly_identity_and_zero_expression():
    targets = project(MODEL, 7.0, OFFSET)
    fit = fit_head_pose(MODEL, targets, distance=7.0, offset=OFFSET)
    assert np.array_equal(fit.rotation, np.eye(3)) and not np.any(fit.translation)
    assert not np.any(remove_head_motion(fit, MODEL, targets, distance=7.0, offset=OFFSET))


def test_expression_is_recovered_in_the_head_frame():
    rot = cv2.Rodrigues(np.array([0.1, 0.25, -0.1]))[0]
    pose = HeadPose(rot, np.array([0.05, 0.0, 0.2]))
    d = RNG.normal(0, 0.03, (12, 2))
    targets = project(pose_points(pose, MODEL + np.column_stack([d, np.zeros(12)])), 7.0, OFFSET)
    got = remove_head_motion(pose, MODEL, targets, distance=7.0, offset=OFFSET)
    assert np.abs(got - d).max() < 1e-6


def test_lift_neutral_projects_back():
    face = RNG.uniform(-0.5, 0.5, (5, 2))
    model = lift_neutral(face, RNG.uniform(-0.2, 0.2, 5), 7.0, OFFSET)
    assert np.abs(project(model, 7.0, OFFSET) - face).max() < 1e-12


def test_retarget_scales_by_target_iod_and_interpolates_unmarked():
    fp_neutral = RNG.uniform(-1, 1, (30, 2))
    marker_fp = np.arange(0, 30, 2)
    r = Retargeter(marker_fp, fp_neutral[marker_fp], fp_neutral, target_iod=0.09)
    disp = np.full((15, 2), 0.1)
    out = r(disp)
    assert np.allclose(out[marker_fp, :2], 0.009) and not np.any(out[:, 2])
    assert np.all((out[1::2, :2] > 0) & (out[1::2, :2] < 1.2 * 0.009))
    assert not np.any(r(np.zeros((15, 2))))
    still = Retargeter(marker_fp, fp_neutral[marker_fp], fp_neutral, target_iod=0.09, unmarked="still")
    assert not np.any(still(disp)[1::2])


def test_one_euro_keeps_a_constant_exactly_and_follows_a_step():
    f = OneEuroFilter(OneEuroParams(min_cutoff=1.0, beta=0.5))
    x = np.array([0.3, -1.7])
    assert all(np.array_equal(f(x, t / 30), x) for t in range(10))
    ys = [f(x + 1.0, t / 30) for t in range(10, 70)]
    assert np.abs(ys[-1] - (x + 1.0)).max() < 1e-3
    assert np.abs(ys[0] - x).max() < 1.0
