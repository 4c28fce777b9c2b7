"""rigging.eyes: the eye opening's rims, on a synthetic opening and on the reference itself."""
import numpy as np
import pytest

from rigging import eyes as E

IOD = 1.0
CENTRE, A, B = np.array([0.35, 0.0]), 0.13, 0.05  # the synthetic opening: an ellipse, semi-axes A x B
STEP = 0.002


def _opening_mesh(a: float = A, b: float = B, depth: float = 0.35):
    """A gently sloping height field with an elliptical socket ``depth`` deep (``depth`` 0: none)."""
    xs = np.arange(-0.1, 0.8001, STEP)
    ys = np.arange(-0.35, 0.3501, STEP)
    x, y = np.meshgrid(xs, ys)
    z = 0.05 * y - 0.1 * (x - 0.35) ** 2  # the brow above, the temple receding
    inside = ((x - CENTRE[0]) / a) ** 2 + ((y - CENTRE[1]) / b) ** 2 < 1
    z = np.where(inside, z - depth, z)
    v = np.c_[x.ravel(), y.ravel(), z.ravel()]
    n, m = len(ys), len(xs)
    idx = np.arange(n * m).reshape(n, m)
    p, q, r, s = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return v, np.r_[np.c_[p, q, s], np.c_[p, s, r]]


def _corners(a: float = A):
    return np.array([CENTRE[0] - a, 0.0, 0.0]), np.array([CENTRE[0] + a, 0.0, 0.0])


def test_synthetic_opening_gives_its_rims():
    v, f = _opening_mesh()
    rim = E.find_eye_rim(v, f, *_corners(), IOD)
    assert rim is not None
    pix = E.EYE_PIXEL_IOD * IOD
    assert abs((rim.x[-1] - rim.x[0]) - 2 * A) < 3 * pix
    # The rims are the ellipse, RIM_OFFSET_PX pixels outside it, on the skin (not in the socket).
    x = rim.x[(np.abs(rim.x - CENTRE[0]) < 0.7 * A)]
    half = B * np.sqrt(1 - ((x - CENTRE[0]) / A) ** 2)
    up, _ = rim.at(x, np.ones(len(x), bool), margin=0.0)
    lo, _ = rim.at(x, np.zeros(len(x), bool), margin=0.0)
    off = E.RIM_OFFSET_PX * pix
    np.testing.assert_allclose(up[:, 1], half + off, atol=2 * pix)
    np.testing.assert_allclose(lo[:, 1], -half - off, atol=2 * pix)
    np.testing.assert_allclose(up[:, 2], 0.05 * up[:, 1] - 0.1 * (x - 0.35) ** 2, atol=0.01)
    s = rim.samples()
    assert s.shape == (2 * len(E.RIM_FRACTIONS), 3)
    assert (s[: len(E.RIM_FRACTIONS), 1] > s[len(E.RIM_FRACTIONS):, 1]).all()


@pytest.mark.parametrize("case", ["no socket", "shallow", "too wide", "too narrow"])
def test_no_clear_opening_gives_none(case):
    if case == "no socket":
        v, f = _opening_mesh(depth=0.0)
    elif case == "shallow":  # a fused-in eyeball a few millimetres behind the lids
        v, f = _opening_mesh(depth=0.5 * E.OPENING_DEPTH_IOD)
    elif case == "too wide":  # reaches the image's edge: no eye
        v, f = _opening_mesh(a=0.4)
    else:
        v, f = _opening_mesh(a=0.05)
    assert E.find_eye_rim(v, f, *_corners(), IOD) is None


def test_reference_eyes_and_their_lid_fps():
    from rigging.reference import load_reference
    from rigging.rig import fp_index

    ref = load_reference()
    rims = E.find_eye_rims(ref.vertices, ref.faces, ref.fp_positions, ref.iod)
    for s in ("l", "r"):
        rim = rims[s]
        assert rim is not None, s
        inner, outer = ref.fp_positions[fp_index(f"eye_inner_{s}")], ref.fp_positions[fp_index(f"eye_outer_{s}")]
        # The opening spans the eye corners ...
        assert abs((rim.x[-1] - rim.x[0]) - abs(outer[0] - inner[0])) < 0.01 * ref.iod
        # ... and the lid FPs (on the lid margins) are within 2 % IOD of its rims.
        for lid, upper in (("upper", True), ("lower", False)):
            p = ref.fp_positions[fp_index(f"eyelid_{lid}_{s}")]
            q, ok = rim.at(np.array([p[0]]), np.array([upper]))
            assert ok[0] and np.linalg.norm(q[0] - p) < 0.02 * ref.iod, (s, lid, q[0] - p)


def test_rim_anchors_pair_each_sample_with_the_rim_across_it():
    v, f = _opening_mesh()
    rims = {"l": E.find_eye_rim(v, f, *_corners(), IOD), "r": None}
    src, tar = E.rim_anchors(rims, rims, lambda p: p)
    assert len(src) == 2 * len(E.RIM_FRACTIONS)
    np.testing.assert_allclose(src, tar, atol=1e-12)
    # A warp that moved the lids up by 1 % IOD (and along by 0.5 %) is pulled back across the
    # rim only: the anchors keep the warped position along it.
    src, tar = E.rim_anchors(rims, rims, lambda p: p + [0.005, 0.01, 0.0])
    np.testing.assert_allclose(tar[:, 0], src[:, 0] + 0.005, atol=1e-12)
    assert np.abs(tar[:, 1] - src[:, 1]).max() < 0.004  # the rims are flat near the middle
    assert E.rim_anchors({"l": None, "r": None}, rims, lambda p: p)[0].shape == (0, 3)


def test_a_scan_hole_beside_the_eye_is_not_its_opening():
    """The cheek lost within 0.25 IOD of its FP (the lower lid's true place among it): the hole
    shows the inside of the head below the eye; no rim is taken there (a lid anchored 0.35 IOD deep
    before), and the lower lid's FP stays at the hole's border, about 0.1 IOD off."""
    import warnings

    import rigging.pipeline as P
    from rigging.mesh import Mesh
    from rigging.rig import fp_index
    from tools.evalfaces import fixture_faces

    ref = P.default_reference()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        face = fixture_faces((0,), reference=ref)[0]
    c = face.fp_true[fp_index("cheek_l")]
    keep = np.linalg.norm(face.vertices[face.faces].mean(1) - c, axis=1) > 0.25 * face.iod_true
    f = face.faces[keep]
    rims = E.find_eye_rims(face.vertices, f, face.fp_true, face.iod_true)
    assert rims["l"] is None and rims["r"] is not None
    whole = E.find_eye_rims(face.vertices, face.faces, face.fp_true, face.iod_true)
    assert whole["l"] is not None  # the same eye with its cheek has one
    r = P.rig(Mesh(face.vertices, f), ref)
    i = fp_index("eyelid_lower_l")
    assert np.linalg.norm(r.rig.fp_positions[i] - face.fp_true[i]) < 0.15 * face.iod_true
