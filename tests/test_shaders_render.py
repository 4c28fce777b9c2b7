"""Rendered images against a numpy projection of the same mesh, and the overlays."""
from __future__ import annotations

import numpy as np
import pytest

from rigging.rig import FP_NAMES
from rigging.skinning import skin
from shaders.camera import OrbitCamera
from shaders.renderer import SKIN_COLOR, DrawOptions, OffscreenTarget, RigRenderer, render_rig_image
from tests.conftest_gl import gl_ctx, random_rig  # noqa: F401 - fixture

pytestmark = pytest.mark.gl

SIZE = (160, 120)  # (width, height): small images keep llvmpipe fast


@pytest.fixture(scope="module")
def renderer(gl_ctx):  # noqa: F811
    r = RigRenderer(gl_ctx)
    yield r
    r.release()


@pytest.fixture(scope="module")
def target(gl_ctx):  # noqa: F811
    t = OffscreenTarget(gl_ctx, SIZE)
    yield t
    t.release()


def project(vertices, camera, size):
    """(n, 2) float64 pixel coordinates (x right, y down; pixel centres at +0.5) of world points."""
    width, height = size
    clip = np.c_[vertices, np.ones(len(vertices))] @ (camera.projection_matrix(width / height) @ camera.view_matrix()).T
    ndc = clip[:, :2] / clip[:, 3:]
    return np.c_[(ndc[:, 0] + 1) / 2 * width, (1 - ndc[:, 1]) / 2 * height]


def coverage(points, faces, size):
    """(h, w) bool: pixel centres inside any projected triangle (the slow, explicit way)."""
    width, height = size
    mask = np.zeros((height, width), bool)
    for tri in points[faces]:
        lo = np.floor(tri.min(axis=0)).astype(int)
        hi = np.ceil(tri.max(axis=0)).astype(int)
        xs = np.arange(max(lo[0], 0), min(hi[0], width))
        ys = np.arange(max(lo[1], 0), min(hi[1], height))
        if not len(xs) or not len(ys):
            continue
        px, py = np.meshgrid(xs + 0.5, ys + 0.5)
        (ax, ay), (bx, by), (cx, cy) = tri
        d1 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
        d2 = (cx - bx) * (py - by) - (cy - by) * (px - bx)
        d3 = (ax - cx) * (py - cy) - (ay - cy) * (px - cx)
        inside = ((d1 >= 0) & (d2 >= 0) & (d3 >= 0)) | ((d1 <= 0) & (d2 <= 0) & (d3 <= 0))
        mask[np.ix_(ys, xs)] |= inside
    return mask


def test_silhouette_matches_numpy_projection(renderer, target):
    rig = random_rig(21)
    offsets = {name: 0.15 * np.sin([i, 2 * i, 3 * i]) for i, name in enumerate(FP_NAMES)}
    transforms = rig.fp_offsets_to_transforms(offsets)
    renderer.upload(rig)
    renderer.set_transforms(transforms)
    camera = OrbitCamera.framing(rig.vertices, aspect=SIZE[0] / SIZE[1], yaw=35.0, pitch=20.0)
    camera.target = camera.target + [0.3, -0.2, 0.0]  # off centre, so a flipped image would fail
    renderer.draw(target.framebuffer, camera)
    gpu = target.read_depth() < 1.0
    posed = skin(rig.vertices, rig.joints, rig.weights, transforms)
    cpu = coverage(project(posed, camera, SIZE), rig.faces, SIZE)
    assert abs(gpu.sum() - cpu.sum()) <= 0.01 * cpu.sum()
    rows, cols = np.indices(gpu.shape)
    for image_axis, extent in ((rows, SIZE[1]), (cols, SIZE[0])):
        assert abs(image_axis[gpu].mean() - image_axis[cpu].mean()) <= 0.01 * extent
    assert 0.1 < cpu.mean() < 0.9


def test_moving_one_fp_changes_only_pixels_near_its_influence(renderer, target):
    rig = random_rig(22)
    name = "nose_tip"
    joint = FP_NAMES.index(name) + 1
    renderer.upload(rig)
    camera = OrbitCamera.framing(rig.vertices, aspect=SIZE[0] / SIZE[1])
    renderer.draw(target.framebuffer, camera)
    rest = target.read_color().astype(int)
    offset = np.array([0.05, 0.04, 0.08])
    transforms = rig.fp_offsets_to_transforms({name: offset})
    renderer.set_transforms(transforms)
    renderer.draw(target.framebuffer, camera)
    moved = target.read_color().astype(int)
    changed = np.abs(moved - rest).max(axis=2) > 2
    # Influenced vertices, grown by one ring: their normals change too.
    influenced = ((rig.joints == joint) & (rig.weights > 0)).any(axis=1)
    ring = np.zeros(len(rig.vertices), bool)
    ring[rig.faces[influenced[rig.faces].any(axis=1)].ravel()] = True
    near = rig.faces[ring[rig.faces].any(axis=1)]
    posed = skin(rig.vertices, rig.joints, rig.weights, transforms)
    allowed = coverage(project(rig.vertices, camera, SIZE), near, SIZE)
    allowed |= coverage(project(posed, camera, SIZE), near, SIZE)
    allowed = np.pad(allowed, 1)
    allowed = np.logical_or.reduce([np.roll(np.roll(allowed, dy, 0), dx, 1) for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
    allowed = allowed[1:-1, 1:-1]
    assert changed.sum() > 20
    assert not (changed & ~allowed).any()
    assert allowed.mean() < 0.5 * (target.read_depth() < 1).mean()  # the test is local, not vacuous


def test_overlays_draw_where_expected(renderer, target):
    rig = random_rig(23)
    renderer.upload(rig)
    camera = OrbitCamera.framing(rig.vertices, aspect=SIZE[0] / SIZE[1])
    renderer.draw(target.framebuffer, camera)
    plain = target.read_color().astype(int)
    for options in (DrawOptions(wireframe=True), DrawOptions(fp_points=True), DrawOptions(fp_labels=True),
                    DrawOptions(surface="heatmap", heatmap_fp="chin"), DrawOptions(surface="depth")):
        renderer.draw(target.framebuffer, camera, options=options)
        image = target.read_color().astype(int)
        assert (np.abs(image - plain).max(axis=2) > 10).mean() > 0.002, options
    renderer.draw(target.framebuffer, camera, options=DrawOptions(surface=None, fp_points=True))
    image = target.read_color()
    x, y = project(rig.fp_positions, camera, SIZE)[FP_NAMES.index("chin")].astype(int)
    assert image[y, x].tolist() != image[0, 0].tolist()  # a disc sits on each projected FP


def test_heatmap_is_hot_only_where_the_fp_weighs(renderer, target):
    rig = random_rig(24)
    renderer.upload(rig)
    camera = OrbitCamera.framing(rig.vertices, aspect=SIZE[0] / SIZE[1])
    renderer.draw(target.framebuffer, camera, options=DrawOptions(surface="heatmap", heatmap_fp="chin"))
    image = target.read_color().astype(int)
    x, y = project(rig.fp_positions, camera, SIZE)[FP_NAMES.index("chin")].astype(int)
    assert image[y, x, 0] > image[y, x, 2]  # red at the FP
    chin = rig.fp_positions[FP_NAMES.index("chin")]
    front = np.flatnonzero(rig.vertices[:, 2] > 0.6)
    cold = front[np.argmax(np.linalg.norm(rig.vertices[front] - chin, axis=1))]
    assert rig.dense_weights()[cold, FP_NAMES.index("chin") + 1] == 0
    x, y = project(rig.vertices[cold:cold + 1], camera, SIZE)[0].astype(int)
    assert image[y, x, 2] > image[y, x, 0]  # blue where the FP has no weight


def test_framing_camera_keeps_every_vertex_in_view():
    rig = random_rig(25)
    for aspect in (0.5, 1.0, 16 / 9):
        camera = OrbitCamera.framing(rig.vertices, aspect=aspect, yaw=70.0, pitch=-30.0)
        size = (int(100 * aspect), 100)
        px = project(rig.vertices, camera, size)
        assert (px >= 0).all() and (px[:, 0] <= size[0]).all() and (px[:, 1] <= size[1]).all()


def test_render_rig_image_is_an_rgb_picture(gl_ctx):  # noqa: F811
    rig = random_rig(26)
    image = render_rig_image(rig, size=(96, 64), ctx=gl_ctx)
    assert image.shape == (64, 96, 3) and image.dtype == np.uint8
    centre, corner = image[32, 48].astype(int), image[0, 0].astype(int)
    assert centre[0] > centre[2] and np.abs(centre - corner).sum() > 100  # warm skin on a dark ground


def test_renderer_draws_into_a_detected_framebuffer(gl_ctx, renderer):  # noqa: F811
    rig = random_rig(27)
    renderer.upload(rig)
    fbo = gl_ctx.simple_framebuffer((64, 48))
    detected = gl_ctx.detect_framebuffer(fbo.glo)
    renderer.draw(detected, OrbitCamera.framing(rig.vertices, aspect=64 / 48))
    image = np.frombuffer(fbo.read(components=3), np.uint8).reshape(48, 64, 3)
    assert image[24, 32].astype(int).sum() > image[0, 0].astype(int).sum() + 100
    fbo.release()


def _uv(rig):
    xy = rig.vertices[:, :2]
    return (xy - xy.min(axis=0)) / np.ptp(xy, axis=0)


def _plain_render(renderer, target, seed):
    """(random rig, a camera framing it, its plain render as int colours)."""
    rig = random_rig(seed)
    camera = OrbitCamera.framing(rig.vertices, aspect=SIZE[0] / SIZE[1])
    renderer.upload(rig)
    renderer.draw(target.framebuffer, camera)
    return rig, camera, target.read_color().astype(int)


def test_texture_variant_takes_the_skin_colour_from_the_image(renderer, target):
    rig, camera, plain = _plain_render(renderer, target, 28)
    skin = np.round(np.array(SKIN_COLOR) * 255).astype(np.uint8)
    renderer.upload(rig, uv=_uv(rig), texture=np.tile(skin, (8, 8, 1)))
    renderer.draw(target.framebuffer, camera)
    assert np.abs(target.read_color().astype(int) - plain).max() <= 2  # the same look from the image
    renderer.upload(rig, uv=_uv(rig), texture=np.tile(np.array([40, 200, 60], np.uint8), (8, 8, 1)))
    renderer.draw(target.framebuffer, camera)
    green = target.read_color().astype(int)
    inside = target.read_depth() < 1
    assert (green[inside, 1] > plain[inside, 1]).mean() > 0.9 and (green[inside, 0] < plain[inside, 0]).mean() > 0.9


def test_marker_dots_paint_only_near_their_fps(renderer, target):
    rig, camera, plain = _plain_render(renderer, target, 29)
    renderer.draw(target.framebuffer, camera, options=DrawOptions(marker_radius=0.0))
    np.testing.assert_array_equal(target.read_color(), plain)  # radius 0 paints nothing
    chin = rig.fp_positions[FP_NAMES.index("chin")]
    radius = 0.08 * float(np.ptp(rig.vertices, axis=0).max())
    for uv in (None, _uv(rig)):  # the marked variant, plain and textured
        if uv is None:
            renderer.upload(rig)
        else:
            white = np.full((4, 4, 3), 255, np.uint8)
            renderer.upload(rig, uv=uv, texture=white)
        renderer.draw(target.framebuffer, camera)
        base = target.read_color().astype(int)
        renderer.draw(target.framebuffer, camera, options=DrawOptions(marker_radius=radius, marker_fps=("chin",)))
        marked = target.read_color().astype(int)
        darker = (base - marked).sum(axis=2) > 30
        assert darker.sum() > 3
        ys, xs = np.nonzero(darker)
        x, y = project(chin[None], camera, SIZE)[0]
        # ink about the chin; a few silhouette pixels seen edge-on (where one pixel spans more than
        # the dot) may take a half-tone of ink, so the test asks for nearly all, not all
        assert (np.hypot(xs + 0.5 - x, ys + 0.5 - y) < 0.25 * SIZE[0]).mean() > 0.9
