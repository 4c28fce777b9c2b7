"""Marker detection, sub-pixel refinement and automatic assignment to FPs."""
import cv2
import numpy as np
import pytest

from rigging.rig import FP_NAMES
from tracking.layout import DEFAULT_FP_LAYOUT
from tracking.markers import MarkerError, assign_markers, detect_markers, load_assignment, refine_markers
from tracking.synth import DotFaceRenderer
from tracking.tracker import DOT_CORE_LEVEL


@pytest.fixture(scope="module")
def neutral():
    render = DotFaceRenderer(DEFAULT_FP_LAYOUT, (480, 360), seed=3)
    image, markers, _ = render(np.zeros((30, 3)), np.eye(3), np.zeros(3))
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), markers, render.dot_radius_px


def _match(found, truth):
    d = np.linalg.norm(found[:, None] - truth[None], axis=2)
    return d.min(axis=1), d.argmin(axis=1)


def test_detects_every_dot_to_a_twentieth_of_a_pixel(neutral):
    gray, truth, _ = neutral
    det = detect_markers(gray)
    err, which = _match(det.centers, truth)
    dots = err < 1.0
    assert len(set(which[dots])) == 30 and dots.sum() == 30
    assert err[dots].max() < 0.05
    # a few faint elongated background blobs pass for foreshortened dots; the assignment drops them
    assert (~dots).sum() <= 3
    assignment = assign_markers(det.centers, DEFAULT_FP_LAYOUT)
    assert np.all(assignment.marker_fp[~dots] == -1)
    assert np.array_equal(assignment.marker_fp[dots], which[dots])


def test_detection_survives_uneven_light(neutral):
    gray, truth, _ = neutral
    h, w = gray.shape
    ramp = np.linspace(0.45, 1.25, w)[None, :] * np.linspace(1.1, 0.8, h)[:, None]
    dim = np.clip(gray * ramp, 0, 255).astype(np.uint8)
    det = detect_markers(dim)
    # every dot found (stray background blobs are the assignment's to drop)
    to_truth = np.linalg.norm(truth[:, None] - det.centers[None], axis=2).min(axis=1)
    assert to_truth.max() < 0.1


def test_refinement_recovers_subpixel_disc_centres():
    rng = np.random.default_rng(1)
    centres = rng.uniform(20, 80, (20, 2))
    yy, xx = np.mgrid[:100, :100]
    errs = []
    for cx, cy in centres:
        img = np.full((100, 100), 200.0)
        cover = np.clip(3.0 + 0.5 - np.hypot(xx - cx, yy - cy), 0, 1)
        img = (img * (1 - cover) + 40 * cover).astype(np.uint8)
        start = np.array([[cx, cy]]) + rng.uniform(-1.5, 1.5, 2)
        c, contrast, _ = refine_markers(img, start, radius_px=3.0)
        errs.append(np.linalg.norm(c[0] - (cx, cy)))
        assert contrast[0] > 100
    assert max(errs) < 0.03


def test_refinement_is_exactly_repeatable(neutral):
    gray, truth, r = neutral
    a, _, _ = refine_markers(gray, truth + 0.2, radius_px=r)
    b, _, _ = refine_markers(gray, truth - 0.1, radius_px=r)
    assert np.array_equal(a, b)


def test_assignment_is_automatic_and_allows_missing_markers(neutral):
    _, truth, _ = neutral
    rng = np.random.default_rng(2)
    keep = np.sort(rng.choice(30, 22, replace=False))
    order = rng.permutation(len(keep))
    pts = truth[keep][order] + rng.normal(0, 0.3, (len(keep), 2))
    a = assign_markers(pts, DEFAULT_FP_LAYOUT)
    assert np.array_equal(a.marker_fp, keep[order])


def test_too_few_markers_is_a_marker_error():
    with pytest.raises(MarkerError, match="at least 4"):
        assign_markers(np.zeros((3, 2)), DEFAULT_FP_LAYOUT)


def test_assignment_file_errors_name_the_file(tmp_path):
    p = tmp_path / "a.json"
    p.write_text('{"markers": {"nose_tip": [1, 2], "nosetip": [3, 4]}}')
    with pytest.raises(MarkerError, match=r"a\.json: unknown FP 'nosetip'"):
        load_assignment(p)
    p.write_text('{"markers": {"nose_tip": [1, 2]}}')
    assert load_assignment(p)["nose_tip"].tolist() == [1.0, 2.0]
    with pytest.raises(MarkerError, match="not found"):
        load_assignment(tmp_path / "missing.json")


def _supersampled(shapes, size=(240, 320), level=200.0, ink=40.0, k=4):
    """Image of filled shapes (callables (x, y) -> bool on pixel coordinates), anti-aliased."""
    h, w = size
    ys, xs = np.mgrid[0 : h * k, 0 : w * k]
    x, y = (xs + 0.5) / k - 0.5, (ys + 0.5) / k - 0.5
    cover = np.zeros((h * k, w * k))
    for shape in shapes:
        cover = np.maximum(cover, shape(x, y))
    cover = cover.reshape(h, k, w, k).mean(axis=(1, 3))
    return (level * (1 - cover) + ink * cover).astype(np.uint8)


def test_foreshortened_dots_are_found_and_creases_are_not():
    """A dot seen from the side (an ellipse a third as wide as long) is a marker; a crease is not."""
    def disc(cx, cy, r=3.0):
        return lambda x, y: (x - cx) ** 2 + (y - cy) ** 2 <= r * r

    def ellipse(cx, cy, a, b, angle):
        c, s = np.cos(angle), np.sin(angle)
        return lambda x, y: (((x - cx) * c + (y - cy) * s) / a) ** 2 + ((-(x - cx) * s + (y - cy) * c) / b) ** 2 <= 1

    round_dots = [(20.3, 20.6), (60.1, 22.2), (100.7, 19.4), (140.2, 21.1), (20.4, 100.8), (140.6, 99.3)]
    side = (80.35, 60.55)
    shapes = [disc(*c) for c in round_dots] + [ellipse(80.0, 100.0, 14.0, 1.2, 0.0)]  # and a crease: far longer
    # seen at 70 degrees, diagonal (it fills a third of its bounding box), and fainter than the others
    image = np.minimum(_supersampled(shapes), _supersampled([ellipse(*side, 3.3, 1.1, np.radians(45))], ink=80.0))
    det = detect_markers(image)
    want = np.array(round_dots + [side])
    d = np.linalg.norm(det.centers[:, None] - want[None], axis=2)
    assert len(det) == len(want)
    assert d.min(axis=0).max() < 0.1


def _dot_beside_a_shadow(cx, cy, gap, *, size=64, radius=3.0):
    """A dark dot of ``radius`` at (cx, cy) on skin, and a darker half-plane (the dark background
    past the face's silhouette, or a shadow) ``gap`` pixels beyond its rim to the right, edges
    anti-aliased and blurred a little as a camera sees them."""
    yy, xx = np.mgrid[:size, :size].astype(np.float64)
    img = np.full((size, size), 190.0)
    dot = np.clip(radius + 0.5 - np.hypot(xx - cx, yy - cy), 0, 1)
    img = img * (1 - dot) + 110.0 * dot
    edge = cx + radius + gap
    shadow = np.clip(xx - edge + 0.5, 0, 1)
    img = img * (1 - shadow) + 30.0 * shadow
    return cv2.GaussianBlur(img, (0, 0), 0.7).astype(np.uint8)


def test_refinement_ignores_a_darker_blob_beside_the_dot():
    """The centroid is the dot's own blob: a darker region apart from it in the window (the
    silhouette behind a jaw dot, a shadow) neither pulls the centre toward it nor counts in the
    dot's contrast and size."""
    rng = np.random.default_rng(4)
    for cx, cy in rng.uniform(28.0, 34.0, (8, 2)):
        alone, c_alone, a_alone = refine_markers(_dot_beside_a_shadow(cx, cy, gap=40.0), np.array([[cx, cy]]), radius_px=3.0)
        for gap in (1.5, 2.5):
            img = _dot_beside_a_shadow(cx, cy, gap)
            start = np.array([[cx, cy]]) + rng.uniform(-0.8, 0.8, 2)
            c, contrast, area = refine_markers(img, start, radius_px=3.0, iterations=3)
            assert np.linalg.norm(c[0] - (cx, cy)) < 0.1, (cx, cy, gap, c[0])
            assert abs(contrast[0] - c_alone[0]) < 0.1 * c_alone[0]
            assert abs(area[0] - a_alone[0]) <= 0.25 * a_alone[0]


def _dot_before_a_fainter_shade(cx, cy, *, share, gap=1.0, size=64, radius=4.0):
    """A dark dot of ``radius`` at (cx, cy), and ``gap`` pixels beyond its rim to the right a shaded
    region ``share`` as dark as the dot (the nose wing's shadow beside a nostril dot), blurred."""
    yy, xx = np.mgrid[:size, :size].astype(np.float64)
    img = np.full((size, size), 190.0) - share * 80.0 * np.clip(xx - (cx + radius + gap) + 0.5, 0, 1)
    dot = np.clip(radius + 0.5 - np.hypot(xx - cx, yy - cy), 0, 1)
    img = img * (1 - dot) + 110.0 * dot
    return cv2.GaussianBlur(img, (0, 0), 0.8).astype(np.uint8)


def test_refinement_on_the_dots_core_ignores_a_fainter_shade_it_touches():
    """A shade fainter than half the dot, a pixel past its rim, joins the dot's blob above the
    centroid threshold and pulls the whole blob's centroid toward it; the centroid of the dot's
    core (darker than DOT_CORE_LEVEL of the peak) and the pixel ring around it stays on the dot."""
    rng = np.random.default_rng(7)
    blob, core = [], []
    for cx, cy in rng.uniform(28.0, 34.0, (8, 2)):
        img = _dot_before_a_fainter_shade(cx, cy, share=0.45)
        start = np.array([[cx, cy]]) + rng.uniform(-0.8, 0.8, 2)
        blob.append(np.linalg.norm(refine_markers(img, start, radius_px=4.0, iterations=5)[0][0] - (cx, cy)))
        core.append(np.linalg.norm(refine_markers(img, start, radius_px=4.0, iterations=5, core=DOT_CORE_LEVEL)[0][0] - (cx, cy)))
    assert max(blob) > 0.3
    assert max(core) < 0.08


def test_refinement_on_the_dots_core_keeps_subpixel_centres_and_repeats_exactly(neutral):
    rng = np.random.default_rng(8)
    yy, xx = np.mgrid[:100, :100]
    for cx, cy in rng.uniform(20, 80, (20, 2)):
        cover = np.clip(3.0 + 0.5 - np.hypot(xx - cx, yy - cy), 0, 1)
        img = (200.0 * (1 - cover) + 40 * cover).astype(np.uint8)
        start = np.array([[cx, cy]]) + rng.uniform(-1.5, 1.5, 2)
        c, _, _ = refine_markers(img, start, radius_px=3.0, core=DOT_CORE_LEVEL)
        assert np.linalg.norm(c[0] - (cx, cy)) < 0.03
    gray, truth, r = neutral
    a, _, _ = refine_markers(gray, truth + 0.2, radius_px=r, core=DOT_CORE_LEVEL)
    b, _, _ = refine_markers(gray, truth - 0.1, radius_px=r, core=DOT_CORE_LEVEL)
    assert np.array_equal(a, b)
    assert np.abs(a - truth).max() < 0.05
