"""rigging.features: FPs locked onto the lip line, on a synthetic mouth and on the reference itself."""
import numpy as np
import pytest

from rigging import features as F
from rigging.geometry import SurfaceLocator
from rigging.rig import FP_NAMES, fp_index

IOD = 1.0
HALF_MOUTH = 0.2  # the synthetic crease runs over |x| < HALF_MOUTH (its corners)


def _slit_mesh(open_slit: bool = False, weak: tuple[float, float] | None = None,
               flat: tuple[float, float] | None = None, step_y: float | None = None,
               short: tuple[float, float, float] | None = None):
    """A height field: a lip bump crossed at y = 0 by a crease over |x| < HALF_MOUTH, which ends
    sharply there. Rows are dense near the crease (it is ~1 % IOD wide). ``weak`` (x0, x1): there the
    crease is only 0.75 of the lip line's depth threshold deep (a coarse mesh's lip line between its
    vertices). ``flat`` (x0, x1): there no crease at all (lips pressed flat together).
    ``step_y`` (y): the surface above it 0.08 IOD nearer (a short chin's edge: a step, no crease).
    ``short`` (y, x0, x1): a second crease at height y over x0 < |x| < x1 (the nose's base)."""
    xs = np.arange(-0.4, 0.4001, 0.004)
    rows = [np.linspace(-0.3, 0.3, 41), np.linspace(-0.03, 0.03, 41)]
    if short is not None:
        rows.append(np.linspace(short[0] - 0.03, short[0] + 0.03, 41))
    ys = np.unique(np.concatenate(rows))
    x, y = np.meshgrid(xs, ys)
    z = 0.1 * np.exp(-(x ** 2 + y ** 2) / 0.3 ** 2)
    fade = np.clip((HALF_MOUTH - np.abs(x)) / 0.004 + 0.5, 0.0, 1.0)
    depth = 0.2 if open_slit else 0.03
    if weak is not None:
        depth = np.where((x > weak[0]) & (x < weak[1]), 0.75 * F.CREASE_DEPTH_IOD * IOD, depth)
    if flat is not None:
        depth = np.where((x > flat[0]) & (x < flat[1]), 0.0, depth)
    z = z - depth * fade * np.exp(-(y / 0.005) ** 2)
    if short is not None:
        sy, x0, x1 = short
        z = z - 0.03 * ((np.abs(x) > x0) & (np.abs(x) < x1)) * np.exp(-((y - sy) / 0.005) ** 2)
    if step_y is not None:
        z = z + 0.08 / (1.0 + np.exp(-(y - step_y) / 0.003))
    v = np.c_[x.ravel(), y.ravel(), z.ravel()]
    n, m = len(ys), len(xs)
    idx = np.arange(n * m).reshape(n, m)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    f = np.vstack([np.c_[a, b, d], np.c_[a, d, c]])
    return v, f


def _fps_near(v, f, rng):
    """30 FPs: the mouth ones near their synthetic truth (perturbed by up to 3 % IOD), the rest far."""
    fp = np.zeros((len(FP_NAMES), 3))
    fp[:, 1] = 0.8  # elsewhere
    true = {"mouth_corner_l": (HALF_MOUTH, 0.0), "mouth_corner_r": (-HALF_MOUTH, 0.0),
            "lip_upper_mid": (0.0, 0.02), "lip_lower_mid": (0.0, -0.02),
            "lip_upper_l": (0.1, 0.02), "lip_upper_r": (-0.1, 0.02),
            "lip_lower_l": (0.1, -0.02), "lip_lower_r": (-0.1, -0.02)}
    for n, (x, y) in true.items():
        fp[fp_index(n), :2] = np.array([x, y]) + rng.uniform(-0.03, 0.03, 2) * IOD
    fp[:, 2] = 0.2
    return SurfaceLocator(v, f).query(fp)[0]


@pytest.mark.parametrize("open_slit", [False, True])
def test_synthetic_crease_gives_its_corners(open_slit):
    v, f = _slit_mesh(open_slit)
    rng = np.random.default_rng(3)
    fp = _fps_near(v, f, rng)
    new, found = F.lock_features(v, f, fp, IOD)
    assert found["mouth_corner_l"] and found["mouth_corner_r"]
    for name, sgn in (("mouth_corner_l", 1.0), ("mouth_corner_r", -1.0)):
        p = new[fp_index(name)]
        assert abs(p[0] - sgn * HALF_MOUTH) < 0.01 * IOD, (name, p)
        assert abs(p[1]) < 0.01 * IOD, (name, p)
    # FPs away from the mouth are untouched.
    np.testing.assert_array_equal(new[fp_index("nose_tip")], fp[fp_index("nose_tip")])


def test_mouth_missed_by_a_lip_height_follows_the_lip_line():
    """The warp put the whole mouth 0.1 IOD too high (a long upper lip), next to a short crease (the
    nose base): the widest crease is the lip line, and every mouth FP moves down with it."""
    v, f = _slit_mesh()
    # A nose-base crease above: 0.1 IOD wide, at y = 0.14.
    nose = np.clip((0.05 - np.abs(v[:, 0])) / 0.004 + 0.5, 0.0, 1.0) * np.exp(-((v[:, 1] - 0.14) / 0.005) ** 2)
    v[:, 2] -= 0.03 * nose
    fp0 = _fps_near(v, f, np.random.default_rng(6))
    fp = fp0.copy()
    mouth = [fp_index(n) for n in F.MOUTH_FPS]
    fp[mouth, 1] += 0.1 * IOD
    fp = SurfaceLocator(v, f).query(fp)[0]
    new, found = F.lock_features(v, f, fp, IOD)
    assert all(found[n] for n in F.MOUTH_FPS), found
    for name, sgn in (("mouth_corner_l", 1.0), ("mouth_corner_r", -1.0)):
        p = new[fp_index(name)]
        assert abs(p[0] - sgn * HALF_MOUTH) < 0.01 * IOD and abs(p[1]) < 0.01 * IOD, (name, p)
    # The lip midpoints keep their place relative to the line (the synthetic truth +-0.02, warp
    # error up to 0.03, and the reference's line offset).
    for name, y in (("lip_upper_mid", 0.02), ("lip_lower_mid", -0.02)):
        assert abs(new[fp_index(name), 1] - y) < 0.05 * IOD, (name, new[fp_index(name)])


def test_front_depth_is_the_front_most_surface():
    """rigging.features.front_depth: the nearer of two layers, NaN beside the mesh."""
    v, f = _slit_mesh()
    back = v.copy()
    back[:, 2] -= 0.3
    vv, ff = np.vstack([v, back]), np.vstack([f, f[:, ::-1] + len(v)])
    xy = np.array([[0.05, 0.1], [-0.3, -0.2], [2.0, 0.0]])
    z = F.front_depth(vv, ff, xy, 0.1)
    want = 0.1 * np.exp(-(xy[:2] ** 2).sum(1) / 0.3 ** 2)
    assert np.allclose(z[:2], want, atol=2e-4), (z, want)
    assert np.isnan(z[2])


def test_mouth_fps_moved_across_the_face_follow_its_front_surface(monkeypatch):
    """The whole mouth goes down 0.1 IOD onto its lip line, its depth kept: on a surface that leans
    back by 0.03 IOD per 0.1 downwards, each mouth FP's depth changes as the front surface's
    does (rigging.features.DEPTH_FOLLOWS), so that it is snapped to the front, not to what lies
    nearest behind it; the chin, which followed the mouth, keeps its depth."""
    v, f = _slit_mesh()
    v[:, 2] += 0.3 * v[:, 1]  # the face leans back
    fp0 = _fps_near(v, f, np.random.default_rng(6))
    fp = fp0.copy()
    mouth = [fp_index(n) for n in F.MOUTH_FPS]
    fp[mouth, 1] += 0.1 * IOD
    fp = SurfaceLocator(v, f).query(fp)[0]
    chin = fp_index("chin")
    fp[chin] = [0.0, -0.3, -0.09]
    new, found = F.lock_features(v, f, fp, IOD)
    assert all(found[n] for n in F.MOUTH_FPS), found
    # (the corners take their depth from the mouth's depth image: in the crease)
    moved = [fp_index(n) for n in F.MOUTH_FPS if not n.startswith("mouth_corner")]
    assert min(np.linalg.norm(new[moved, :2] - fp[moved, :2], axis=1)) > 0.05
    front = F.front_depth(v, f, new[moved, :2], 0.1)
    assert np.abs(new[moved, 2] - front).max() < 0.004 * IOD, new[moved, 2] - front
    assert (fp[moved, 2] - new[moved, 2]).min() > 0.01 * IOD  # they did move back with the surface
    assert new[chin, 2] == fp[chin, 2]
    monkeypatch.setattr(F, "DEPTH_FOLLOWS", False)
    kept, _ = F.lock_features(v, f, fp, IOD)
    assert np.abs(kept[moved, 2] - fp[moved, 2]).max() < 1e-12


def test_step_just_below_the_nose_tip_is_not_the_lip_line():
    """The only wide crease lies 0.15 IOD above the warped mouth, just below the nose tip. A step
    (the surface below it behind, as at a nose's base) there is the nose's base, so the mouth is not
    moved onto it (it is further from the nose); a crease with skin in front of it on both sides is
    the lip line even there (a registration that missed the whole lower face puts the nose tip as
    low as the mouth)."""
    mouth = [fp_index(n) for n in F.MOUTH_FPS]
    for step, nose_y, moved in ((True, 0.03, False), (True, 0.2, True), (False, 0.03, True)):
        v, f = _slit_mesh()
        if step:  # no groove: the surface steps back 0.1 IOD below y = 0
            v[:, 2] = 0.1 * np.exp(-(v[:, 0] ** 2 + v[:, 1] ** 2) / 0.3 ** 2) - 0.1 / (1.0 + np.exp(v[:, 1] / 0.002))
        fp = _fps_near(v, f, np.random.default_rng(6))
        fp[mouth, 1] -= 0.15 * IOD
        fp[fp_index("nose_tip"), :2] = (0.0, nose_y * IOD)
        fp = SurfaceLocator(v, f).query(fp)[0]
        new, found = F.lock_features(v, f, fp, IOD)
        mid = new[fp_index("lip_upper_mid"), 1]
        if moved:
            assert found["lip_upper_mid"] and abs(mid - 0.02) < 0.05 * IOD, (step, nose_y, mid)
        else:
            assert not found["lip_upper_mid"] and mid == fp[fp_index("lip_upper_mid"), 1], (step, nose_y, mid)


@pytest.mark.parametrize("hole", [False, True])
def test_step_below_the_mouth_is_not_the_lip_line(hole):
    """A short chin: below the mouth the surface steps back to the neck over the mesh's whole width,
    and the warp put the mouth nearer that step than the lip line. The step lies below the mean of
    its sides, like a crease, and is wider than the lip line, but not below both of its sides: the
    mouth moves up onto the lip line (seed 11002 moved it down onto its chin's edge). With
    ``hole``, the lips are apart (no triangles between them): the slit is still the crease
    (seed 11150, decimated)."""
    v, f = _slit_mesh()
    if hole:
        c = v[f].mean(1)
        f = f[~((np.abs(c[:, 1]) < 0.015) & (np.abs(c[:, 0]) < HALF_MOUTH - 0.01))]  # taller than 2 offsets
    v[:, 2] -= 0.15 / (1.0 + np.exp((v[:, 1] + 0.12) / 0.002))  # the chin's edge at y = -0.12
    fp0 = _fps_near(v, f, np.random.default_rng(6))
    mouth = [fp_index(n) for n in F.MOUTH_FPS]
    for share, on_line in ((F.STEP_SIDE_SHARE, True), (-np.inf, False)):
        fp = fp0.copy()
        fp[mouth, 1] -= 0.08 * IOD
        fp = SurfaceLocator(v, f).query(fp)[0]
        old = F.STEP_SIDE_SHARE
        F.STEP_SIDE_SHARE = share  # -inf: every crease passes (the rule off), so the step wins
        try:
            new, found = F.lock_features(v, f, fp, IOD)
        finally:
            F.STEP_SIDE_SHARE = old
        mid = new[fp_index("lip_upper_mid"), 1]
        if on_line:
            assert found["lip_upper_mid"] and abs(mid - 0.02) < 0.05 * IOD, mid
        else:
            assert mid < -0.08 * IOD, mid


@pytest.mark.parametrize("weak_share, drop_sides, on_line", [(F.WEAK_LINE_SHARE, F.STEP_MIN_SIDES, True),
                                                               (1.0, -np.inf, False)])
def test_a_shallow_lip_line_wins_over_a_drop_to_the_neck(monkeypatch, weak_share, drop_sides, on_line):
    """Thin lips pressed together: the lip line is only 0.75 of the crease depth deep all along, and
    below the mouth the surface drops 0.15 IOD and recedes to the neck (a short chin), where the
    warp put the mouth nearer. A drop that deep is no lip line (:data:`STEP_MIN_SIDES`) and the shallow crease
    is (:data:`WEAK_LINE_SHARE`): the mouth moves up onto it. Both rules off (the code before
    them), the mouth moves down onto the chin's edge (seed16688/base: FP error 13.9 %)."""
    monkeypatch.setattr(F, "WEAK_LINE_SHARE", weak_share)
    monkeypatch.setattr(F, "STEP_MIN_SIDES", drop_sides)
    v, f = _slit_mesh(weak=(-1.0, 1.0))
    # The chin's edge at y = -0.12, the neck's underside below it receding steeply.
    v[:, 2] -= 0.15 / (1.0 + np.exp((v[:, 1] + 0.12) / 0.002)) + 2.0 * np.maximum(-0.12 - v[:, 1], 0.0)
    fp = _fps_near(v, f, np.random.default_rng(6))
    mouth = [fp_index(n) for n in F.MOUTH_FPS]
    fp[mouth, 1] -= 0.08 * IOD
    fp = SurfaceLocator(v, f).query(fp)[0]
    new, found = F.lock_features(v, f, fp, IOD)
    mid = new[fp_index("lip_upper_mid"), 1]
    if on_line:
        assert found["lip_upper_mid"] and abs(mid - 0.02) < 0.05 * IOD, mid
        for name, sgn in (("mouth_corner_l", 1.0), ("mouth_corner_r", -1.0)):
            p = new[fp_index(name)]
            assert abs(p[0] - sgn * HALF_MOUTH) < 0.02 * IOD and abs(p[1]) < 0.01 * IOD, (name, p)
    else:
        assert mid < -0.08 * IOD, mid


@pytest.mark.parametrize("weak", [(0.05, 0.11), (0.03, 0.18)])
def test_lip_line_goes_on_through_a_weak_stretch(weak):
    """The crease is too shallow for 0.06 or 0.15 IOD on the left (a coarse mesh's lip line between
    its vertices: seed16731/decimated_2k's for 0.14): it is followed through, and the left corner is
    still the crease's true end."""
    v, f = _slit_mesh(weak=weak)
    fp = _fps_near(v, f, np.random.default_rng(3))
    new, found = F.lock_features(v, f, fp, IOD)
    assert found["mouth_corner_l"] and found["mouth_corner_r"]
    for name, sgn in (("mouth_corner_l", 1.0), ("mouth_corner_r", -1.0)):
        p = new[fp_index(name)]
        assert abs(p[0] - sgn * HALF_MOUTH) < 0.01 * IOD and abs(p[1]) < 0.01 * IOD, (name, p)


@pytest.mark.parametrize("step_y", [None, -0.12])
def test_lip_line_with_a_flat_middle_is_joined_from_its_halves(monkeypatch, step_y):
    """No crease at the midline (the lips pressed flat for 0.1 IOD there, as a smoothing
    subdivision leaves a closed slit): the halves on either side are traced and joined, so both
    corners are found, also where a step (a short chin's edge) does cross the midline; without the
    search beside the midline there is no lip line at all, or the step is taken for it."""
    v, f = _slit_mesh(flat=(-0.05, 0.05), step_y=step_y)
    fp = _fps_near(v, f, np.random.default_rng(3))
    info = {}
    new, found = F.lock_features(v, f, fp, IOD, info=info)
    assert found["mouth_corner_l"] and found["mouth_corner_r"]
    for name, sgn in (("mouth_corner_l", 1.0), ("mouth_corner_r", -1.0)):
        p = new[fp_index(name)]
        assert abs(p[0] - sgn * HALF_MOUTH) < 0.01 * IOD and abs(p[1]) < 0.01 * IOD, (name, p)
    line = info["lip_line"]
    assert line[0, 0] < -0.19 and line[-1, 0] > 0.19 and np.abs(line[:, 1]).max() < 0.01
    monkeypatch.setattr(F, "MIDLINE_GAP_IOD", 0.0)
    info = {}
    F.lock_features(v, f, fp, IOD, info=info)
    if step_y is None:
        assert "lip_line" not in info
    else:
        assert np.abs(info["lip_line"][:, 1] - step_y).max() < 0.02  # the step


def test_lip_line_beside_the_midline_is_the_widest_crease_there():
    """No crease at the midline, and nearer it than the lip crease's halves (0.04 IOD each side)
    a short crease (the nose's base, 0.1 IOD above the lips, 0.02 to 0.1 IOD each side): the
    lip line is still the wide crease, so both corners are found (seed14023/decimated_2k: the nose's
    base was taken, the whole mouth moved 0.2 IOD up, FP error 7.1 %). Taking the first crease met
    beside the midline joins the short crease's halves instead, which :data:`LINE_MIN_SHARE` then
    refuses as much shorter than the mouth."""
    v, f = _slit_mesh(flat=(-0.04, 0.04), short=(0.1, 0.02, 0.1))
    fp = _fps_near(v, f, np.random.default_rng(3))
    info = {}
    new, found = F.lock_features(v, f, fp, IOD, info=info)
    line = info["lip_line"]
    assert line[0, 0] < -0.19 and line[-1, 0] > 0.19 and np.abs(line[:, 1]).max() < 0.01
    assert found["mouth_corner_l"] and found["mouth_corner_r"]
    for name, sgn in (("mouth_corner_l", 1.0), ("mouth_corner_r", -1.0)):
        p = new[fp_index(name)]
        assert abs(p[0] - sgn * HALF_MOUTH) < 0.01 * IOD and abs(p[1]) < 0.01 * IOD, (name, p)
    # The rule this replaced: the first column beside the midline with a crease, its widest.
    orig = F._column_creases

    def first_only(img, s, iod, mid_xy, j, *, creases_only=False, traced=(), floor=None):
        return [] if traced else orig(img, s, iod, mid_xy, j, creases_only=creases_only, floor=floor)

    import unittest.mock

    with unittest.mock.patch.object(F, "_column_creases", first_only):
        info = {}
        with unittest.mock.patch.object(F, "LINE_MIN_SHARE", 0.0):
            F.lock_features(v, f, fp, IOD, info=info)
        assert np.abs(info["lip_line"][:, 1] - 0.1).max() < 0.02  # the nose's base
        # ... which is much shorter than the mouth the FPs span: no lip line, the FPs stay.
        info = {}
        new, found = F.lock_features(v, f, fp, IOD, info=info)
        assert "lip_line" not in info and not any(found[n] for n in F.MOUTH_FPS)
        np.testing.assert_array_equal(new[[fp_index(n) for n in F.MOUTH_FPS]], fp[[fp_index(n) for n in F.MOUTH_FPS]])


def test_nose_base_joined_from_its_halves_does_not_move_the_mouth(monkeypatch):
    """The lip crease too shallow over the middle 0.3 IOD to follow (none within reach of the
    midline), and 0.25 IOD above it the nose's base, as wide as the mouth, in two halves beside
    the midline: joined, they would move the whole mouth 0.27 IOD up onto the nose
    (seeds 15032/base, 15070/decimated_2k: FP error 8.6 %). :data:`JOINED_MAX_SHIFT_IOD` refuses
    such a line: no lip line, the mouth FPs stay where the registration put them."""
    v, f = _slit_mesh(flat=(-0.15, 0.15), short=(0.25, 0.02, 0.22))
    fp = _fps_near(v, f, np.random.default_rng(3))
    mouth = [fp_index(n) for n in F.MOUTH_FPS]
    monkeypatch.setattr(F, "JOINED_MAX_SHIFT_IOD", np.inf)
    info = {}
    new, found = F.lock_features(v, f, fp, IOD, info=info)
    assert np.abs(info["lip_line"][:, 1] - 0.25).max() < 0.02  # the nose's base, joined
    assert info["mouth_shift"] > 0.2 and (new[mouth, 1] - fp[mouth, 1]).min() > 0.2
    monkeypatch.undo()
    info = {}
    new, found = F.lock_features(v, f, fp, IOD, info=info)
    assert "lip_line" not in info and "mouth_shift" not in info and not any(found[n] for n in F.MOUTH_FPS)
    np.testing.assert_array_equal(new[mouth], fp[mouth])


def test_mouth_missed_by_two_lip_heights_next_to_the_mesh_border(monkeypatch):
    """A long lower face: the warp put the mouth 0.2 IOD too high, so the search band reaches the
    mesh's top border (holes count as deep there, a crease as wide as the mesh). The border is not
    a crease; the mouth, and the chin and jaw below it, move down onto the lip line. (With the
    warped chin 0.2 IOD too high as well, the line lies under it, and CHIN_GAP_MIN_IOD takes such a
    line for the fold under the lower lip: on about 2000 fresh targets the true line lay 0.136 IOD
    or more above the warped chin, a baby's fold under it. That test is off here.)"""
    v, f = _slit_mesh()
    fp0 = _fps_near(v, f, np.random.default_rng(8))
    fp = fp0.copy()
    lower = [fp_index(n) for n in F.MOUTH_FPS + F.FOLLOW_MOUTH]
    fp[[fp_index(n) for n in F.FOLLOW_MOUTH], :2] = [[0.0, -0.15], [0.2, -0.2], [-0.2, -0.2]]
    fp[lower, 1] += 0.2 * IOD
    fp = SurfaceLocator(v, f).query(fp)[0]
    refused, found = F.lock_features(v, f, fp, IOD)
    assert not any(found[n] for n in F.MOUTH_FPS)
    monkeypatch.setattr(F, "CHIN_GAP_MIN_IOD", 0.0)
    new, found = F.lock_features(v, f, fp, IOD)
    assert all(found[n] for n in F.MOUTH_FPS + ("chin",)), found
    for name, sgn in (("mouth_corner_l", 1.0), ("mouth_corner_r", -1.0)):
        p = new[fp_index(name)]
        assert abs(p[0] - sgn * HALF_MOUTH) < 0.01 * IOD and abs(p[1]) < 0.01 * IOD, (name, p)
    # The chin moved down with the mouth (by the same shift: 0.2 less the warp's error and the
    # reference's line offset).
    drop = fp[fp_index("chin"), 1] - new[fp_index("chin"), 1]
    assert 0.15 * IOD < drop < 0.25 * IOD, drop


def test_no_crease_keeps_the_warp():
    v, f = _slit_mesh()
    v[:, 2] = 0.1 * np.exp(-(v[:, 0] ** 2 + v[:, 1] ** 2) / 0.3 ** 2)  # smooth: no lip line
    fp = _fps_near(v, f, np.random.default_rng(4))
    new, found = F.lock_features(v, f, fp, IOD)
    assert not any(found.values())
    np.testing.assert_array_equal(new, fp)


def test_reference_keeps_its_own_fps():
    from rigging.reference import load_reference

    ref = load_reference()
    iod = ref.iod
    loc = SurfaceLocator(ref.vertices, ref.faces)
    rng = np.random.default_rng(0)
    fp = ref.fp_positions.copy()
    moved = [fp_index(n) for n in ("mouth_corner_l", "mouth_corner_r")]
    fp[moved, :2] += rng.uniform(-0.02, 0.02, (2, 2)) * iod  # a warp 2 % IOD off
    fp = loc.query(fp)[0]
    new, found = F.lock_features(ref.vertices, ref.faces, fp, iod)
    new = loc.query(new)[0]
    assert found["mouth_corner_l"] and found["mouth_corner_r"]
    err = np.linalg.norm(new - ref.fp_positions, axis=1) / iod
    # x and y of the corners: within 1 % IOD (their depth is not seen from the front: the reference's
    # corners lie inside its open slit).
    err_xy = np.linalg.norm((new - ref.fp_positions)[:, :2], axis=1) / iod
    assert err_xy[moved].max() < 0.01, err_xy[moved]
    # The jaw points (found below the corners) stay within 2.5 % IOD (1.8 % measured: their x is the
    # found corner's); the lip halfway points follow their corner by half; the rest stays put.
    jaws = [fp_index("jaw_l"), fp_index("jaw_r")]
    assert err[jaws].max() < 0.025, err[jaws]
    others = [k for k, n in enumerate(FP_NAMES) if k not in moved + jaws and n not in F.FOLLOW_CORNER_FPS]
    assert err[others].max() < 1e-5  # the reference is stored in float32


def test_chin_goes_where_the_midline_turns_under_where_the_warp_missed_it():
    """rigging.features.lock_chin_turn on a generated face (seed17722, its truth FPs): the chin
    estimate moved 0.15 IOD up goes back to within 5 % IOD of the truth (at the template's share,
    0.77, of the way down to where the skin turns under), the jaw points by as much; an estimate
    that agrees with the rule (within CHIN_TURN_MIN_MOVE_IOD), lies far from it or below it stays."""
    from tools.evalfaces import default_reference, make_face

    ref = default_reference()
    share = F.reference_chin_share(ref.vertices, ref.faces, ref.fp_positions, ref.iod)
    assert 0.7 < share < 0.85
    face = make_face(17722, ref, units=())
    iod = face.iod_true
    c, jaw = fp_index("chin"), fp_index("jaw_l")
    off = face.fp_true.copy()
    off[[c, jaw], 1] += 0.15 * iod
    new, found = F.lock_features(face.vertices, face.faces, off, iod, chin_share=share)
    assert found["chin"] and found["jaw_l"]
    assert np.linalg.norm(new[c] - face.fp_true[c]) / iod < 0.05
    assert abs(new[jaw, 1] - face.fp_true[jaw, 1]) / iod < 0.05
    same, found = F.lock_features(face.vertices, face.faces, face.fp_true, iod, chin_share=share)
    assert not found.get("chin") and np.array_equal(same[c], face.fp_true[c])
    for dy in (0.5, -0.15):  # far above; below (the rule only moves a chin down)
        far = face.fp_true.copy()
        far[c, 1] += dy * iod
        same, found = F.lock_features(face.vertices, face.faces, far, iod, chin_share=share)
        assert not found.get("chin") and np.array_equal(same[c], far[c])
    _, found = F.lock_features(face.vertices, face.faces, off, iod)  # no share: no rule
    assert not found.get("chin")


def test_chin_is_not_put_where_the_skin_has_turned_under(monkeypatch):
    """A template's share that lands at the turn itself (a 1-year-old's: its chin lies at the
    bottom of its chin's bump, just above the turn, while on a baby's target the turn is found
    lower) would put the chin under the chin, 10 % IOD low on seed17722; the rule leaves such an
    estimate where the warp put it (CHIN_TURN_FACING_FORWARD), and moves it without the check."""
    from tools.evalfaces import default_reference, make_face

    face = make_face(17722, default_reference(), units=())
    iod = face.iod_true
    c = fp_index("chin")
    off = face.fp_true.copy()
    off[c, 1] += 0.15 * iod
    same, found = F.lock_features(face.vertices, face.faces, off, iod, chin_share=1.0)
    assert not found.get("chin") and np.array_equal(same[c], off[c])
    monkeypatch.setattr(F, "CHIN_TURN_FACING_FORWARD", False)
    new, found = F.lock_features(face.vertices, face.faces, off, iod, chin_share=1.0)
    assert found["chin"] and (face.fp_true[c, 1] - new[c, 1]) / iod > 0.08


def test_mouth_stage_is_fast_at_12k_triangles():
    import time

    v, f = _slit_mesh()
    fp = _fps_near(v, f, np.random.default_rng(5))
    F.lock_features(v, f, fp, IOD)
    t = time.perf_counter()
    F.lock_features(v, f, fp, IOD)
    assert time.perf_counter() - t < 0.5  # budget 0.05 s; generous for shared CI machines
