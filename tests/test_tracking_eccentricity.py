"""Eccentricity of dots on curved skin: the centroid of a dot's image against the image of its centre."""
import math

import numpy as np

from tracking.eccentricity import DotEccentricity, dot_samples, pack_dots
from tracking.headpose import HeadPose


def _sphere(n_lat=120, n_lon=240):
    """A unit UV sphere: (v, 3) vertices and (f, 3) faces, outward winding."""
    lat = np.linspace(0, np.pi, n_lat + 1)
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    v = np.column_stack([(np.sin(la) * np.cos(lo)).ravel(), (np.sin(la) * np.sin(lo)).ravel(), np.cos(la).ravel()])
    idx = np.arange((n_lat + 1) * n_lon).reshape(n_lat + 1, n_lon)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = idx[1:], np.roll(idx[1:], -1, axis=1)
    faces = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    return v, faces


def _cap_centroid_x(theta, r, n=400):
    """Orthographic, projected-area-weighted image centroid x of the spherical cap of chord radius r
    about (sin theta, 0, cos theta) on the unit sphere: direct integration."""
    alpha = 2 * math.asin(r / 2)
    t = np.linspace(0, alpha, n)[:, None]  # angle from the cap's axis
    phi = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)[None, :]
    # points in the cap's frame (axis z'), then turned by theta about y
    x1, z1 = np.sin(t) * np.cos(phi), np.cos(t) * np.ones_like(phi)
    x = x1 * math.cos(theta) + z1 * math.sin(theta)
    z = -x1 * math.sin(theta) + z1 * math.cos(theta)
    w = np.sin(t) * np.maximum(z, 0.0)  # area element times facing (normal = position)
    return float((w * x).sum() / w.sum())


def test_dot_on_a_sphere_is_seen_off_centre_as_integration_says():
    v, f = _sphere()
    for theta in (0.0, math.radians(40), math.radians(65)):
        site = np.array([[math.sin(theta), 0.0, math.cos(theta)]])
        r = 0.12
        samples = dot_samples(v, f, site, 1.5 * r, step=0.2 * r)
        ecc = DotEccentricity(*pack_dots(samples, r), site, unit=1.0, distance=math.inf, offset=np.zeros(2), iod_px=100.0)
        got = ecc.offsets_px(HeadPose())[0] / 100.0
        want = _cap_centroid_x(theta, r) - math.sin(theta)
        assert abs(got[1]) < 1e-3
        assert abs(got[0] - want) <= 0.1 * abs(want) + 2e-4, (theta, got, want)
        if theta > 0:
            assert got[0] < 0  # toward the half of the dot that faces the camera


def test_round_dots_where_the_model_expects_elongated_ones_get_no_correction():
    v, f = _sphere()
    sites = np.array([[math.sin(t), 0.0, math.cos(t)] for t in np.radians([50, 55, 60, 65])])
    ecc = DotEccentricity(*pack_dots(dot_samples(v, f, sites, 0.15), 0.1), sites, unit=1.0, distance=math.inf, offset=np.zeros(2), iod_px=100.0)
    round_ = np.repeat(np.eye(2)[None] * 4.0, len(sites), axis=0)
    assert ecc.agreement(round_) == 0.0
    assert ecc.agreement(ecc.covariances_px(HeadPose())) > 0.99


def test_flat_dot_face_on_the_reference_rig_gets_no_correction():
    """The 2D dot face's dots are drawn round where the reference's skin would foreshorten them:
    the tracker sees that on the neutral frame and reports the centroids as measured."""
    from app.commands.synth import reference_dot_face
    from tracking.synth import SynthConfig, make_scene
    from tracking.tracker import FaceTracker

    config = SynthConfig(size=(640, 480), frames=12, seed=5, nuisances=frozenset())
    frames = list(make_scene(config, render_frame=reference_dot_face(config.size, seed=5)).frames())
    tracker = FaceTracker()
    results = [tracker.process(f.image, f.t) for f in frames]
    assert tracker._eccentricity is None and tracker._eccentricity_gain == 0.0
    err = np.linalg.norm(np.array([r.markers for r in results]) - np.array([f.markers for f in frames]), axis=2)
    assert np.nanmean(err) < 0.1


def _flat_grid(half_width, step):
    """A flat square mesh in the z = 0 plane, facing +Z: (v, 3) vertices and (f, 3) faces."""
    xs = np.arange(-half_width, half_width + step / 2, step)
    n = len(xs)
    gx, gy = np.meshgrid(xs, xs, indexing="xy")
    v = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    faces = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return v, faces


def _stretched_disc_shift(r, lift, weight, n=801):
    """y shift of the centroid of a disc of radius r about the origin, its skin moved up by
    ``lift * weight(x, y)``, weighted by the area the stretch gives it, from its centre's image."""
    t = np.linspace(-r, r, n)
    x, y = np.meshgrid(t, t)
    inside = x**2 + y**2 <= r**2
    h = 1e-6
    jac = 1.0 + lift * (weight(x, y + h) - weight(x, y - h)) / (2 * h)  # d(y + u) / dy
    moved = y + lift * weight(x, y)
    return float((moved * jac)[inside].sum() / jac[inside].sum() - lift * weight(0.0, 0.0))


def test_a_dot_on_unevenly_stretched_skin_is_seen_off_centre_as_integration_says():
    """An expression that stretches the skin under a dot unevenly (a lid closing) moves its image's
    centroid off the image of its centre (:class:`DotSkin`); a shift or an even stretch does not."""
    from tracking.eccentricity import DotSkin

    r, lift = 0.1, 0.05
    v, f = _flat_grid(3 * r, r / 20)
    site = np.array([[0.0, 0.0, 0.0]])
    samples = dot_samples(v, f, site, 1.5 * r, step=r / 40)
    for weight, uneven in ((lambda x, y: (y / r) ** 2, True), (lambda x, y: 0.5 + 0.0 * x, False), (lambda x, y: 0.5 + y / (4 * r), False)):
        skin = weight(v[:, 0], v[:, 1])[:, None]
        ecc = DotEccentricity(*pack_dots(samples, r), site, unit=1.0, distance=math.inf, offset=np.zeros(2), iod_px=100.0,
                              skin=DotSkin(samples, r, v, f, skin))
        got = ecc.offsets_px(HeadPose(), fp_offsets=np.array([[0.0, lift, 0.0]]))[0] / 100.0
        want = _stretched_disc_shift(r, lift, weight)
        assert abs(got[0]) < 1e-4
        assert abs(-got[1] - want) <= 0.05 * abs(want) + 2e-4, (got, want)  # image y is down
        if uneven:
            assert want > 0.1 * lift  # a clear shift, which a rigid dot model would not see
        else:
            assert abs(want) < 1e-3 * r
        assert np.allclose(ecc.offsets_px(HeadPose(), fp_offsets=np.zeros((1, 3))), 0.0, atol=1e-6)
        assert np.allclose(ecc.skin.site_weights(), weight(0.0, 0.0), atol=1e-9)  # the site moves as its skin
