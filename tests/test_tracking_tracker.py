"""The tracker on synthetic videos with exact truth (tracking.synth, no GL)."""
import cv2
import numpy as np
import pytest

from rigging.rig import FP_NAMES, fp_index
from tracking.layout import DEFAULT_FP_LAYOUT, DEFAULT_TARGET_IOD, GenericTarget
from tracking.synth import DotFaceRenderer, SynthConfig, make_scene
from tracking.tracker import FaceTracker, TrackerConfig

SIZE = (480, 360)


def _run(config, *, tracker_config=TrackerConfig(smoothing=None), target=GenericTarget(), marked=None):
    render = DotFaceRenderer(DEFAULT_FP_LAYOUT, config.size, seed=config.seed, marked=marked)
    frames = list(make_scene(config, render_frame=render).frames())
    tracker = FaceTracker(target, config=tracker_config)
    return frames, [tracker.process(f.image, f.t) for f in frames]


def _fp_error(frames, results, scale=1.0):
    true = np.array([f.fp_offsets for f in frames])[:, :, :2] * scale
    got = np.array([r.fp_offsets for r in results])[:, :, :2]
    span = np.linalg.norm(true.max(0) - true.min(0), axis=1)
    moving = span > 1e-9
    return np.median(np.linalg.norm(got - true, axis=2)[:, moving] / span[moving])


@pytest.fixture(scope="module")
def clean_run():
    return _run(SynthConfig(size=SIZE, frames=60, seed=11, nuisances=frozenset()))


def _hide_dot(image, xy, skin, half):
    """Paint the (2 half + 1)-pixel square around ``xy`` with the skin colour: the dot hidden."""
    ix, iy = (int(round(v)) for v in xy)
    image[iy - half : iy + half + 1, ix - half : ix + half + 1] = skin


def test_known_motion_is_recovered(clean_run):
    frames, results = clean_run
    assert results[0].status == "neutral" and results[0].marked.all()
    err = np.linalg.norm(np.array([r.markers for r in results]) - np.array([f.markers for f in frames]), axis=2)
    assert np.isfinite(err).all()
    assert err.mean() < 0.15 and np.percentile(err, 95) < 0.4
    assert _fp_error(frames, results) < 0.05


def test_zero_motion_gives_exactly_zero_offsets():
    render = DotFaceRenderer(DEFAULT_FP_LAYOUT, SIZE, seed=2)
    image, _, _ = render(np.zeros((30, 3)), np.eye(3), np.zeros(3))
    tracker = FaceTracker(GenericTarget())  # default smoothing on: it must keep zero exactly too
    results = [tracker.process(image.copy(), i / 30) for i in range(8)]
    assert all(not np.any(r.fp_offsets) for r in results)
    assert all(np.array_equal(r.head_rotation, np.eye(3)) for r in results)
    assert all(r.found.all() for r in results)


def test_head_rotation_alone_gives_near_zero_offsets():
    frames, results = _run(SynthConfig(size=SIZE, frames=60, seed=5, nuisances=frozenset(), expression_gain=0.0))
    offsets = np.array([r.fp_offsets for r in results])
    assert not np.any([f.fp_offsets for f in frames])
    # the head turns by up to 12 degrees: a marker moves by up to ~0.2 IOD
    assert np.abs(offsets).max() < 0.01 * DEFAULT_TARGET_IOD
    angles = [np.degrees(np.arccos(np.clip((np.trace(f.head_rotation) - 1) / 2, -1, 1))) for f in frames]
    got = [np.degrees(np.arccos(np.clip((np.trace(r.head_rotation) - 1) / 2, -1, 1))) for r in results]
    assert max(angles) > 5 and np.abs(np.array(got) - angles).max() < 0.5


def test_occluded_markers_are_flagged_and_found_again():
    frames, results = _run(
        SynthConfig(size=SIZE, frames=75, seed=3, nuisances=frozenset({"occlusion", "noise"}), occlusions=4)
    )
    visible = np.array([f.visible for f in frames])
    found = np.array([r.found for r in results])
    err = np.linalg.norm(np.array([r.markers for r in results]) - np.array([f.markers for f in frames]), axis=2)
    events = 0
    for j in range(30):
        for i in np.flatnonzero(~visible[1:, j] & visible[:-1, j]) + 1:  # hidden from frame i
            end = i + np.argmax(visible[i:, j])  # visible again at frame end
            if end == i:
                continue
            events += 1
            assert not found[i + 1 : end, j].any() or np.nanmax(err[i + 1 : end, j]) < 3
            assert np.any(err[end : end + 6, j] <= 1.0), f"{FP_NAMES[j]} not found again after frame {end}"
    assert events >= 3
    assert (~found[visible]).mean() < 0.02


def test_fewer_markers_than_fps_and_a_bigger_target():
    marked = np.ones(30, bool)
    marked[[fp_index(n) for n in ("cheek_l", "cheek_r", "lip_upper_l", "lip_lower_r", "jaw_l")]] = False
    config = SynthConfig(size=SIZE, frames=45, seed=8, nuisances=frozenset())
    frames, results = _run(config, target=GenericTarget(scale=2.0), marked=marked)
    assert np.array_equal(results[0].marked, marked)
    assert np.isnan(results[-1].markers[~marked]).all()
    got = np.array([r.fp_offsets for r in results])
    true = np.array([f.fp_offsets for f in frames]) * 2.0
    err = np.linalg.norm(got[:, marked, :2] - true[:, marked, :2], axis=2)
    assert err.max() < 0.05 * 2.0 * DEFAULT_TARGET_IOD
    assert np.any(got[:, ~marked])  # unmarked FPs follow their neighbours


def test_a_marker_found_again_beside_a_dark_line_is_found_at_its_dot(clean_run):
    """A hidden dot that comes back touching a dark crease (a lip slit) is taken at the dot, not
    at the crease, and a crease alone is not taken for a dot."""
    frames = clean_run[0][:8]
    j = fp_index("mouth_corner_l")
    tracker = FaceTracker(GenericTarget(), config=TrackerConfig(smoothing=None))
    tracker.process(frames[0].image, frames[0].t)
    skin = np.median(frames[0].image.reshape(-1, 3), axis=0)
    x, y = np.round(frames[0].markers[j]).astype(int)
    for k, f in enumerate(frames[1:], start=1):
        image = f.image.copy()
        mx, my = np.round(f.markers[j]).astype(int)
        # a dark line from the dot's rim toward the mouth's middle, as dark as the dots
        image[my - 1 : my + 1, mx - 25 : mx - 4] = 60
        if k < 4:
            _hide_dot(image, (mx, my), skin, 8)
        result = tracker.process(image, f.t)
        if 1 < k < 4:
            assert not result.found[j]  # the line alone is no dot
        if k >= 5:
            assert result.found[j] and np.linalg.norm(result.markers[j] - f.markers[j]) < 1.0  # METRICS: found again


def test_a_marker_found_again_beside_a_dark_shadow_is_found_at_its_centre(clean_run):
    """A hidden dot that comes back beside a larger, darker region (the dark background past the
    face's silhouette at the jaw, a shadow) is found again at its own centre: the shadow, apart
    from the dot, pulls neither the found-again position nor the tracked ones after it."""
    frames = clean_run[0][:12]
    j = fp_index("cheek_l")
    tracker = FaceTracker(GenericTarget(), config=TrackerConfig(smoothing=None))
    skin = np.median(frames[0].image.reshape(-1, 3), axis=0)
    r = DotFaceRenderer(DEFAULT_FP_LAYOUT, SIZE, seed=11).dot_radius_px
    errors = []
    for k, f in enumerate(frames):
        image = f.image.copy()
        mx, my = f.markers[j]
        if 2 <= k < 5:
            _hide_dot(image, (mx, my), skin, 6)
        # a dark disc whose rim passes 2 px from the dot's, on its lower right
        d = np.array([1.0, 1.0]) / np.sqrt(2.0)
        centre = np.array([mx, my]) + d * (r + 2.0 + 12.0)
        cv2.circle(image, tuple(int(v) for v in np.round(centre * 16)), 12 * 16, (30, 30, 30), -1, cv2.LINE_AA, shift=4)
        result = tracker.process(image, f.t)
        if 2 <= k < 5:
            assert not result.found[j]  # the shadow alone is no dot
        elif k >= 5:
            assert result.found[j]
            errors.append(np.linalg.norm(result.markers[j] - f.markers[j]))
    assert errors[0] < 0.5 and max(errors) < 0.5, errors


def test_a_hidden_marker_does_not_take_a_notch_of_the_background_for_its_dot(clean_run):
    """While a dot is hidden, the dark tip of a notch of the background (the wedge between an
    occluder's rim and the jaw line, as dark as the background past the face's silhouette), which
    the top-hat shows as a dot, is not taken for it: the marker stays lost, and is found again at
    its own dot when the occluder has passed."""
    frames = clean_run[0][:14]
    j = fp_index("jaw_l")
    tracker = FaceTracker(GenericTarget(), config=TrackerConfig(smoothing=None))
    skin = np.median(frames[0].image.reshape(-1, 3), axis=0)
    m0 = frames[0].markers
    iod = np.linalg.norm(m0[fp_index("eye_outer_l")] - m0[fp_index("eye_outer_r")])
    out = m0[j] - np.nanmean(m0, axis=0)
    out /= np.linalg.norm(out)
    perp = np.array([-out[1], out[0]])
    for k, f in enumerate(frames):
        image = f.image.copy()
        mx, my = f.markers[j]
        if 2 <= k < 8:
            _hide_dot(image, (mx, my), skin, 6)
            # the background past the silhouette (a large dark disc 0.08 IOD from the dot) and an
            # occluder (a skin-coloured disc) over its rim: the dark wedge between them ends in a tip
            tip = np.array([mx, my]) + out * 0.08 * iod
            back = tip + out * 40
            cv2.circle(image, tuple(int(v) for v in np.round(back * 16)), 40 * 16, (30, 30, 30), -1, cv2.LINE_AA, shift=4)
            occluder = tip + perp * 11.5 + out * 6
            cv2.circle(image, tuple(int(v) for v in np.round(occluder * 16)), 10 * 16, tuple(float(v) for v in skin), -1, cv2.LINE_AA, shift=4)
        result = tracker.process(image, f.t)
        if 2 <= k < 8:
            assert not result.found[j], k  # the notch is no dot
        elif k >= 9:
            assert result.found[j] and np.linalg.norm(result.markers[j] - f.markers[j]) < 1.0, k  # METRICS: found again


def _shade_beside(image, xy, radius, share):
    """Paint a 15 x 10 px shade a pixel past the right rim of the dot at ``xy``, ``share`` as dark
    as the dot against the skin around it (darker than half of it: it joins the dot's core)."""
    ix, iy = (int(round(v)) for v in xy)
    g = image.astype(np.float64)
    skin = np.median(g[iy - 12 : iy + 13, ix - 12 : ix + 13].reshape(-1, 3), axis=0)
    x0 = int(np.ceil(xy[0] + radius + 1.0))
    image[iy - 7 : iy + 8, x0 : x0 + 10] = np.clip(skin - share * (skin - g[iy, ix]), 0, 255).astype(np.uint8)


def test_a_dot_merged_with_a_shade_darker_than_half_of_it_stays_centred(monkeypatch):
    """A shade 0.6 as dark as the dot appears beside it (a shaded lid beside an inner eye corner's
    dot as the head turns): the dot's core grows past its size, and the tracker centres it on its
    core cut higher, which the shade does not reach; without that it is pulled up to a pixel."""
    config = SynthConfig(size=SIZE, frames=16, seed=11, nuisances=frozenset())
    render = DotFaceRenderer(DEFAULT_FP_LAYOUT, config.size, seed=config.seed)
    frames = list(make_scene(config, render_frame=render).frames())
    j = fp_index("cheek_l")

    def worst():
        tracker = FaceTracker(GenericTarget(), config=TrackerConfig(smoothing=None))
        errors = []
        for k, f in enumerate(frames):
            image = f.image.copy()
            if k >= 4:
                _shade_beside(image, f.markers[j], render.dot_radius_px, 0.6)
            result = tracker.process(image, f.t)
            if k >= 5:
                errors.append(np.linalg.norm(result.markers[j] - f.markers[j]))
        return max(errors)

    assert worst() < 0.1
    monkeypatch.setattr("tracking.tracker.MERGED_AREA_RATIO", np.inf)
    assert worst() > 0.5
