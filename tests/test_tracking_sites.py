"""Marker sites (tracking.sites): the dot layout the synthetic renderer paints and the tracker lifts."""
import numpy as np
import pytest

from rigging.reference import load_reference
from rigging.rig import FP_NAMES
from tracking.sites import CREASE_FPS, DOT_RADIUS_IOD, SITE_REACH_IOD, site_positions
from tracking.tracker import FaceTracker


def test_sites_leave_creases_and_stay_near_their_fps():
    rig = load_reference()
    sites = site_positions(rig)
    assert sites.shape == (len(FP_NAMES), 3) and np.all(np.isfinite(sites))
    d = np.linalg.norm(sites - rig.fp_positions, axis=1) / rig.iod
    crease = np.isin(FP_NAMES, CREASE_FPS)
    assert np.all(d[~crease] < 1e-6)  # non-crease FPs keep their own anchor (up to barycentric rounding)
    assert np.all(d[crease] <= SITE_REACH_IOD + 1e-9) and np.all(d[crease] > 0.2 * DOT_RADIUS_IOD)


def test_tracker_takes_marker_depths_from_the_sites():
    rig = load_reference()
    tracker = FaceTracker(rig)
    np.testing.assert_allclose(tracker.target_sites, site_positions(rig))
    assert FaceTracker(rig).target_sites is tracker.target_sites  # cached: the search takes a second


def test_renderer_uses_the_tracking_site_search():
    pytest.importorskip("moderngl")
    import shaders.synth_render as sr
    import tracking.sites as ts

    assert sr.marker_sites is ts.marker_sites and sr.DOT_RADIUS_IOD == ts.DOT_RADIUS_IOD
