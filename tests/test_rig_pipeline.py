"""End-to-end tests of ``rigging.pipeline.rig`` and ``easyrig rig`` on generated faces.

Loose bounds: the benchmark (bench/rig_bench.py) holds the tight ones.
"""
from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from tools import makehuman

pytestmark = pytest.mark.skipif(not makehuman.available(), reason="MakeHuman wheel not cached")

#: Loose FP error bound (mean FP distance over the IOD) for the fixture faces (method full measured
#: about 3 % on dev faces with the dense non-rigid ICP; the bound leaves room).
FP_ERROR_BOUND = 0.06


@pytest.fixture(scope="module")
def reference():
    from rigging.pipeline import default_reference

    return default_reference()


@pytest.fixture(scope="module")
def faces(reference):
    from tools.evalfaces import fixture_faces

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fixture_faces((0,), reference=reference)


def _err(pred, true):
    iod = np.linalg.norm(true[8] - true[9])
    return float(np.linalg.norm(pred - true, axis=1).mean() / iod)


def _mesh(v, f):
    from rigging.mesh import Mesh

    return Mesh(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64))


def _opened(face, strength=1.0):
    """(vertices, true FPs) of ``face`` with MakeHuman's mouth-open unit at ``strength``."""
    v = face.vertices + strength * (face.expressions["mouth-open"] - face.vertices)
    return v, face.fp_true + strength * face.fp_expression_offsets["mouth-open"]


def _open_mouth_rig(reference, seed, variant, age=None):
    """() -> (report's ``mouth_open``, FP error): the rig of seed's ``variant`` (at ``age``) with
    its mouth-open unit at full strength, as rigging.pipeline's constants stand at the call."""
    import rigging.pipeline as P
    from tools.evalfaces import eval_set

    face = next(iter(eval_set([seed], [variant], reference=reference, units=("mouth-open",), age=age)))
    v, true = _opened(face)

    def run():
        r = P.rig(_mesh(v, face.faces), reference)
        return r.report["mouth_open"], _err(r.rig.fp_positions, true)

    return run


def test_fixture_faces_fp_error_and_valid_rig(faces, reference):
    from rigging.pipeline import rig

    errs = []
    for face in faces:
        r = rig(_mesh(face.vertices, face.faces), reference)
        errs.append(_err(r.rig.fp_positions, face.fp_true))
        assert r.rig.vertices.shape == face.vertices.shape
        np.testing.assert_array_equal(r.rig.vertices, face.vertices)  # vertex order and frame kept
        np.testing.assert_allclose(r.rig.weights.sum(1), 1.0, atol=1e-9)
        assert (r.rig.weights >= 0).all() and r.rig.joints.max() <= 30
        for key in ("feature_points", "timings_s", "landmarks", "vertices", "triangles", "warnings"):
            assert key in r.report
        assert "total" in r.report["timings_s"] and r.report["landmarks"] > 10
    assert np.median(errs) < FP_ERROR_BOUND, errs
    assert max(errs) < 2 * FP_ERROR_BOUND, errs


def test_paper_method_runs_and_is_reported(faces, reference):
    from rigging.pipeline import rig

    r = rig(_mesh(faces[0].vertices, faces[0].faces), reference, method="paper")
    assert r.report["method"] == "paper" and r.report["projection"] == "spherical"
    np.testing.assert_allclose(r.rig.weights.sum(1), 1.0, atol=1e-9)


def test_paper_method_keeps_its_first_landmarks_from_shearing_the_face(reference, monkeypatch):
    """seed1's re-tessellated face: the paper method's first steps matched three seeds along the
    midline, the thin-plate spline through them sheared the image, the next steps matched
    different features and the FPs went 1.4 IOD astray on average (7 landmarks); with a
    similarity until the landmarks spread (rigging.landmarks.PAPER_SPAN_SHARE), 54 landmarks and
    7.6 %."""
    import rigging.landmarks as LM
    from rigging.pipeline import rig
    from tools.evalfaces import FIXTURE_UNITS, eval_set

    face = next(iter(eval_set([1], ["retessellated/cm_moved"], reference=reference, units=FIXTURE_UNITS)))
    monkeypatch.setattr(LM, "PAPER_SKIP_SINGLE", False)  # the coarsest step's pair taken, as it was then
    r = rig(_mesh(face.vertices, face.faces), reference, method="paper")
    assert r.report["landmarks"] > 30 and _err(r.rig.fp_positions, face.fp_true) < 0.12
    monkeypatch.setattr(LM, "PAPER_SPAN_SHARE", 0.0)  # the spline from the first three pairs on
    r = rig(_mesh(face.vertices, face.faces), reference, method="paper")
    assert r.report["landmarks"] < 15 and _err(r.rig.fp_positions, face.fp_true) > 0.5


def test_paper_method_takes_no_landmark_from_a_single_region(faces, reference, monkeypatch):
    """seed1: the coarsest step segments each image into one region, and the mutual criterion
    pairs their broad maxima whatever the warp; on this face they are different features and the
    paper method's FPs went 0.7 IOD astray. Such a step adds no landmark
    (rigging.landmarks.PAPER_SKIP_SINGLE)."""
    import rigging.landmarks as LM
    from rigging.pipeline import rig
    from tools.evalfaces import FIXTURE_UNITS, make_face

    face = make_face(1, reference, units=FIXTURE_UNITS)
    r = rig(_mesh(face.vertices, face.faces), reference, method="paper")
    assert _err(r.rig.fp_positions, face.fp_true) < 0.12
    monkeypatch.setattr(LM, "PAPER_SKIP_SINGLE", False)
    r = rig(_mesh(face.vertices, face.faces), reference, method="paper")
    assert _err(r.rig.fp_positions, face.fp_true) > 0.4


@pytest.mark.parametrize("angle_deg", [20.0])
def test_turned_face_and_millimetres(faces, reference, angle_deg):
    from rigging.pipeline import rig

    face = faces[0]
    a = np.radians(angle_deg)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    v = 1000.0 * face.vertices @ rot.T + np.array([300.0, -50.0, 20.0])
    true = 1000.0 * face.fp_true @ rot.T + np.array([300.0, -50.0, 20.0])
    r = rig(_mesh(v, face.faces), reference)
    assert _err(r.rig.fp_positions, true) < 2 * FP_ERROR_BOUND
    assert 10 < r.report["frame"]["rotation_deg"] < 30


def test_holes_and_extra_parts(faces, reference):
    import trimesh

    from rigging.pipeline import rig
    from rigging.rig import JOINT_NAMES

    face = faces[0]
    rng = np.random.default_rng(0)
    keep = rng.random(len(face.faces)) > 0.03  # 3 % of the triangles missing, like a scan
    f = face.faces[keep]
    # An eyeball-like sphere behind the left eye: a separate part.
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.14 * face.iod_true)
    centre = face.fp_true[8] * 0.5 + face.fp_true[6] * 0.5 - np.array([0, 0, 0.14 * face.iod_true])
    v = np.vstack([face.vertices, ball.vertices + centre])
    f = np.vstack([f, ball.faces + len(face.vertices)])
    r = rig(_mesh(v, f), reference)
    assert _err(r.rig.fp_positions, face.fp_true) < 2 * FP_ERROR_BOUND
    part = np.arange(len(face.vertices), len(v))
    j = r.rig.joints[part, 0]
    assert (j == j[0]).all() and np.allclose(r.rig.weights[part, 0], 1.0)  # one joint, rigid
    assert JOINT_NAMES[j[0]] not in ("eyelid_upper_l", "eyelid_lower_l")
    assert r.report["rigid_parts"]


@pytest.mark.parametrize("turn", ["z_up", "looks_down_minus_z", "upside_down"])
def test_a_face_along_another_axis_is_turned_to_frontal(faces, reference, turn):
    """A face in a Z-up file (looking down -Y), one looking down -Z, and one upside down: the face
    search tries the 23 other axis-aligned orientations when nothing fits (the upside-down face had
    fit at 0.044 IOD, rigged upside down with no warning; the others at 77-183 % FP error), and the
    report warns that the face was turned; a frontal face never pays for that search."""
    from rigging.pipeline import rig

    face = faces[0]
    rot = {"z_up": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
           "looks_down_minus_z": np.diag([-1.0, 1.0, -1.0]),
           "upside_down": np.diag([-1.0, -1.0, 1.0])}[turn]
    r = rig(_mesh(face.vertices @ rot.T, face.faces), reference)
    assert _err(r.rig.fp_positions, face.fp_true @ rot.T) < FP_ERROR_BOUND
    assert r.report["frame"]["turns_searched"] >= 1
    assert abs(r.report["frame"]["rotation_deg"] - (90 if turn == "z_up" else 180)) < 10
    assert any("turned" in w for w in r.report["warnings"])
    frontal = rig(_mesh(face.vertices, face.faces), reference)
    assert frontal.report["frame"]["turns_searched"] == 0 and frontal.report["frame"]["wide_searches"] == 0


@pytest.mark.parametrize("strength", [0.0, 0.6])
def test_an_open_mouth_is_opened_on_the_reference(faces, reference, strength):
    """A face with its mouth open (MakeHuman's mouth-open unit at 0.6): the opening is read from the
    midline profile (report ``mouth_open``) and the refinement starts from the reference opened as
    much, so the lower lip and jaw FPs follow (measured on 8 fresh faces at full strength: FP error
    10.0 -> 1.64 % at the median, weight error 0.116 -> 0.044, lip bleed 132 -> 0); a closed mouth
    reads 0 and is rigged as before."""
    from bench.rig_bench import lip_bleed
    from rigging.pipeline import rig

    face = faces[0]
    v, true = _opened(face, strength)
    r = rig(_mesh(v, face.faces), reference)
    assert abs(r.report["mouth_open"] - strength) < 0.2
    assert (r.report["mouth_open"] == 0.0) == (strength == 0.0)
    assert _err(r.rig.fp_positions, true) < 0.035
    assert lip_bleed(r.rig.dense_weights(), face.weights_true) == 0


def test_a_coarse_open_mouth_is_read_open_from_its_midline(reference, monkeypatch):
    """A 2k-triangle decimation of a face with its mouth wide open (the unit at full strength)
    bridges the opening's sides with long triangles: beside the midline the profile sees no
    opening, the median of the three columns read it closed, and the rig was registered closed
    (11.9 %). A midline opening far taller than a notch is read alone (MOUTH_GAP_MID_ALONE_IOD)."""
    import rigging.pipeline as P

    run = _open_mouth_rig(reference, 20006, "decimated_2k/mm_moved")
    opening, err = run()
    assert opening > 0.8 and err < 0.04
    monkeypatch.setattr(P, "MOUTH_GAP_COLUMNS", 0)  # (which reads it open too)
    assert run()[0] > 0.8
    monkeypatch.setattr(P, "MOUTH_GAP_MID_ALONE_IOD", 0.0)
    opening, err = run()
    assert opening == 0.0 and err > 0.08


def test_a_coarse_open_mouth_bridged_at_the_midline_is_read_open_between(reference, monkeypatch):
    """seed20003 decimated to 2k with its mouth wide open: long triangles bridge the opening at the
    midline and at +-0.12 IOD, the three columns read closed, and the rig was registered closed
    (10.7 %). Between them the opening shows (MOUTH_GAP_COLUMNS)."""
    import rigging.pipeline as P

    run = _open_mouth_rig(reference, 20003, "decimated_2k/mm_shifted")
    opening, err = run()
    assert opening > 0.8 and err < 0.04
    monkeypatch.setattr(P, "MOUTH_GAP_COLUMNS", 0)
    opening, err = run()
    assert opening == 0.0 and err > 0.08


def test_a_wider_notch_in_a_coarse_closed_mouth_is_not_read_as_its_opening(reference, monkeypatch):
    """seed20262 decimated to 2k, its mouth closed: a notch three columns wide and 0.10-0.12 IOD
    tall, which the columns across the mouth took for an opening (0.35 of the unit: 2.45 -> 3.95 %).
    On a coarse mesh they count from 0.15 IOD (MOUTH_GAP_COARSE_MIN_IOD)."""
    import rigging.pipeline as P
    from tools.evalfaces import eval_set

    face = next(iter(eval_set([20262], ["decimated_2k/mm_shifted"], reference=reference, units=())))
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["mouth_open"] == 0.0
    monkeypatch.setattr(P, "MOUTH_GAP_COARSE_MIN_IOD", 0.0)
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["mouth_open"] > 0.2


def test_a_babys_small_open_mouth_between_the_three_columns_is_read_open(reference, monkeypatch):
    """seed20021 at 1 year with its mouth wide open (the unit at full strength): its small opening
    lies between the columns at +-0.12 IOD, and the midline's run is its receding chin's, open
    below: the three read it closed (14 %). The columns across the mouth read it open (MOUTH_GAP_COLUMNS)."""
    import rigging.pipeline as P

    run = _open_mouth_rig(reference, 20021, "base/mm_moved", age=0.0)
    opening, err = run()
    assert opening > 0.5 and err < 0.09
    monkeypatch.setattr(P, "MOUTH_GAP_COLUMNS", 0)
    opening, err = run()
    assert opening == 0.0 and err > 0.12


def test_a_babys_wide_open_mouth_decimated_reads_open_where_its_lower_lip_is_out_of_reach(reference, monkeypatch):
    """seed20015 at 1 year, its mouth wide open (the unit at full strength), decimated to 2k: the
    decimation bridged the three columns, and the columns across the mouth that see the opening
    run 0.8 IOD to the profile's end without meeting the lower lip, so none counted: read closed,
    22.9 %. Such a run counts now (MOUTH_GAP_OPEN_END_IOD)."""
    import rigging.pipeline as P

    run = _open_mouth_rig(reference, 20015, "decimated_2k/mm_shifted", age=0.0)
    opening, err = run()
    assert opening > 0.9 and err < 0.09
    monkeypatch.setattr(P, "MOUTH_GAP_OPEN_END_IOD", 0.0)
    opening, err = run()
    assert opening == 0.0 and err > 0.15


def test_a_babys_wide_open_mouth_whose_midline_runs_out_of_reach_is_read_across_it(reference, monkeypatch):
    """seed20027 at 1 year, its mouth wide open (the unit at full strength), unremeshed: the midline's
    opening runs 0.74 IOD to the profile's end, and the median of the three columns read the 0.12
    IOD of a side column (0.43 of the unit: 10.5 %). Where the midline's run reaches the end, the
    columns across the mouth are read on any mesh (MOUTH_GAP_OPEN_END_IOD)."""
    import rigging.pipeline as P

    run = _open_mouth_rig(reference, 20027, "base/mm_moved", age=0.0)
    opening, err = run()
    assert opening > 0.9 and err < 0.06
    monkeypatch.setattr(P, "MOUTH_GAP_OPEN_END_IOD", 0.0)
    opening, err = run()
    assert opening < 0.6 and err > 0.09


def test_a_notch_in_a_coarse_closed_mouth_is_not_read_as_its_opening(reference, monkeypatch):
    """seed20125 decimated to 2k, its mouth closed: the decimation opened a notch a column wide in
    its lower lip, 0.21 IOD tall at the midline, and the midline's reading alone took it for the
    mouth's opening (0.64 of the unit: 5.29 %). The columns 0.04 IOD beside the midline see no
    opening there (MOUTH_GAP_MID_ALONE_NEAR_IOD)."""
    import rigging.pipeline as P
    from tools.evalfaces import eval_set

    face = next(iter(eval_set([20125], ["decimated_2k/mm_shifted"], reference=reference, units=())))
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["mouth_open"] == 0.0 and _err(r.rig.fp_positions, face.fp_true) < 0.02
    monkeypatch.setattr(P, "MOUTH_GAP_MID_ALONE_NEAR_IOD", 0.0)
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["mouth_open"] > 0.4 and _err(r.rig.fp_positions, face.fp_true) > 0.04


def test_a_notch_three_columns_wide_in_a_coarse_closed_mouth_is_not_its_opening(reference, monkeypatch):
    """seed20407 at 90 years decimated to 2k, its mouth closed: the decimation opened a notch three
    columns wide (0.04 IOD) left of the midline, 0.16-0.18 IOD tall, and the rank read across the
    mouth took it for an opening (0.48 of the unit: 6.28 %, the lower lip 25 % IOD low). One run
    of three columns that short is a notch (MOUTH_GAP_NOTCH_COLUMNS)."""
    import rigging.pipeline as P
    from tools.evalfaces import eval_set

    face = next(iter(eval_set([20407], ["decimated_2k/mm_shifted"], reference=reference, units=(), age=1.0)))
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["mouth_open"] == 0.0 and _err(r.rig.fp_positions, face.fp_true) < 0.025
    monkeypatch.setattr(P, "MOUTH_GAP_NOTCH_COLUMNS", 0)
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["mouth_open"] > 0.3 and _err(r.rig.fp_positions, face.fp_true) > 0.05


def test_a_babys_face_is_registered_against_a_template_of_its_age(reference, monkeypatch):
    """A 1-year-old (MakeHuman's age slider at 0): its face fits the default human (25 years)
    poorly, and the frame search takes the same human at 1 year (rigging.frame._pick_template).
    Measured on 36 fresh targets (seeds 16150-16155 x 6 variants): FP error 6.04 -> 2.67 % at the
    median, 33.7 -> 4.0 % at most; 6-year-olds 3.41 -> 1.94 %; 120 adult targets unchanged."""
    import rigging.pipeline as P
    from tools.evalfaces import FIXTURE_UNITS, make_face

    face = make_face(16131, reference, units=FIXTURE_UNITS, age=0.0)
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["frame"]["template"] == "MakeHuman default human at 1 year"
    res = r.report["frame"]["template_residuals_iod"]
    assert len(res) >= 4 and res[3] < 0.75 * res[0]  # the chain reached the 1-year-old's template
    assert _err(r.rig.fp_positions, face.fp_true) < 0.035
    # Against the default human alone (as before): 5.6 % on this face.
    monkeypatch.setattr(P, "_alternatives", lambda reference, rc: ())  # no other template to compare
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["frame"]["template"] == "MakeHuman default human"
    assert _err(r.rig.fp_positions, face.fp_true) > 0.045


def test_a_lip_fp_by_the_other_lip_does_not_start_its_geodesics_there_without_a_lip_line(reference, monkeypatch):
    """seed12000 at 1 year: its upper lip overhangs the lower one (0.16 IOD in front of it), the
    front view shows no lip crease (no lip line), and the transferred lower-lip FP lies nearest a
    vertex of the upper lip's underside. Its geodesics started there put 21 upper-lip vertices on
    the lower lip; seeded on the nearest front-facing vertex (rigging.weights.LIP_SEED_WITHOUT_LINE)
    none bleed. (Its shallow lip line, which rigging.features.FOLD_CLEARANCE_PX now finds, is left
    unused here, as a face without one.)"""
    import rigging.features as F
    import rigging.pipeline as P
    import rigging.weights as W
    from bench.rig_bench import lip_bleed
    from tools.evalfaces import make_face

    face = make_face(12000, reference, units=(), age=0.0)
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert lip_bleed(r.rig.dense_weights(), face.weights_true) == 0
    monkeypatch.setattr(F, "FOLD_CLEARANCE_PX", 0)
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert lip_bleed(r.rig.dense_weights(), face.weights_true) == 0
    monkeypatch.setattr(W, "LIP_SEED_WITHOUT_LINE", False)
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert lip_bleed(r.rig.dense_weights(), face.weights_true) > 10


def test_the_nose_tip_goes_halfway_to_the_ridges_most_anterior_point(reference, monkeypatch):
    """seed19164: the registration leaves its nose tip 8.3 % IOD up the ridge; halfway to the most
    anterior point of the midline profile (rigging.features.NOSE_TIP_BLEND) it is 4.6 % off."""
    import rigging.features as F
    import rigging.pipeline as P
    from rigging.rig import fp_index
    from tools.evalfaces import make_face

    face = make_face(19164, reference, units=())
    k = fp_index("nose_tip")

    def tip_error() -> float:
        r = P.rig(_mesh(face.vertices, face.faces), reference)
        return float(np.linalg.norm(r.rig.fp_positions[k] - face.fp_true[k]) / face.iod_true)

    assert tip_error() < 0.055
    monkeypatch.setattr(F, "NOSE_TIP_BLEND", 0.0)
    assert tip_error() > 0.07


def test_a_face_of_one_ethnicity_is_registered_against_the_default_human_of_it(reference, monkeypatch):
    """A face of one ethnicity alone (MakeHuman's asian slider at 1): the default human averages the
    three, and the same human of its ethnicity fits it better (rigging.frame._pick_template's
    ``siblings``): 1.88 -> 0.67 % on this face; on 60 fresh asian targets 3.02 -> 1.95 % at the
    median."""
    import rigging.frame as F
    import rigging.pipeline as P
    from tools.evalfaces import FIXTURE_UNITS, make_face

    face = make_face(16333, reference, units=FIXTURE_UNITS, one_ethnicity="asian")
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["frame"]["template"] == "MakeHuman default human, asian"
    assert _err(r.rig.fp_positions, face.fp_true) < 0.012
    monkeypatch.setattr(F, "TEMPLATE_SIBLING_AXIS_MARGIN", 0.0)  # the one-ethnicity templates never taken
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["frame"]["template"] == "MakeHuman default human"
    assert _err(r.rig.fp_positions, face.fp_true) > 0.015


def test_mouth_corners_are_placed_as_the_template_places_its_own(reference, monkeypatch):
    """The corner rule finds the end of the lip line seen from the front; each template's own
    corner FP lies elsewhere, by an amount the rule measures on the template itself
    (rigging.features.reference_corner_offsets): 0.9 % of the IOD behind it on the default human,
    5.7 % behind and 2.1 % above on the african one, whose full lips hide the commissure. A face of
    that ethnicity alone (seed17349): its corners 10.9 and 7.2 % off without the offsets."""
    import rigging.features as FT
    import rigging.pipeline as P
    from rigging.reference import registration_template
    from rigging.rig import fp_index
    from tools.evalfaces import FIXTURE_UNITS, make_face

    t = registration_template("african")
    off = FT.reference_corner_offsets(t.vertices, t.faces, t.fp_positions, t.iod)
    assert off["l"][2] < -0.04 and off["r"][2] < -0.04 and off["l"][1] > 0.01
    t = registration_template("")
    off = FT.reference_corner_offsets(t.vertices, t.faces, t.fp_positions, t.iod)
    assert -0.02 < off["l"][2] < 0 and np.abs(off["l"]).max() < 0.02
    face = make_face(17349, reference, units=FIXTURE_UNITS, one_ethnicity="african")
    corners = [fp_index("mouth_corner_l"), fp_index("mouth_corner_r")]

    def corner_error() -> float:
        r = P.rig(_mesh(face.vertices, face.faces), reference)
        assert r.report["frame"]["template"] == "MakeHuman default human, african"
        return float(np.linalg.norm(r.rig.fp_positions[corners] - face.fp_true[corners], axis=1).mean() / face.iod_true)

    with_offsets = corner_error()
    monkeypatch.setattr(FT, "CORNER_OFFSET_SHARE", np.zeros(3))  # the corners where the rule finds them
    assert with_offsets < corner_error() - 0.03


def test_a_short_wide_face_is_fitted_its_proportions_from_more_than_one_start(reference, monkeypatch):
    """An old asian face, short and wide (seed16688): the per-axis fit from the similarity stops at
    1.02 along y (residual 0.0187 IOD), the whole mouth 0.16 IOD low; from the start at 1.3 it finds
    1.32 (0.0138 IOD) and the FPs land where they belong (rigging.frame.AXIS_STARTS): 8.9 -> 1.4 %."""
    import rigging.pipeline as P
    from tools.evalfaces import FIXTURE_UNITS, make_face

    face = make_face(16688, reference, units=FIXTURE_UNITS, one_ethnicity="asian")
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["frame"]["axis_scales"][1] > 1.2
    assert _err(r.rig.fp_positions, face.fp_true) < 0.025
    monkeypatch.setattr(P, "AXIS_STARTS", ())  # from the similarity alone
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["frame"]["axis_scales"][1] < 1.1
    assert _err(r.rig.fp_positions, face.fp_true) > 0.06


def test_the_refinement_keeps_a_stiffness_floor_on_coarse_and_fine_faces(faces, reference):
    """A face decimated to 2k triangles (edges at the face about 0.1 IOD) and one flatly
    subdivided to 100k (about 0.014) keep the refinement's stiffness at a floor
    (rigging.pipeline.stiffness_floor); a face of MakeHuman's resolution keeps the whole schedule."""
    import rigging.pipeline as P
    from tools.evalfaces import eval_set

    by = {f.variant: f for f in faces}
    coarse, fine = by["decimated_2k/mm_shifted"], by["base/m"]
    assert P.rig(_mesh(fine.vertices, fine.faces), reference).report["stiffness_floor"] == 0.0
    r = P.rig(_mesh(coarse.vertices, coarse.faces), reference)
    assert r.report["stiffness_floor"] == P.STIFFNESS_FLOOR_MAX
    assert _err(r.rig.fp_positions, coarse.fp_true) < 0.02
    assert P.stiffness_floor(0.05) == 0.0 and P.stiffness_floor(0.2) == P.STIFFNESS_FLOOR_MAX
    assert P.stiffness_floor(0.035) == 0.0 and P.stiffness_floor(0.005) == P.STIFFNESS_FLOOR_MAX
    assert 1.0 < P.stiffness_floor(0.0225) < P.STIFFNESS_FLOOR_MAX
    assert 1.0 < P.stiffness_floor(0.08) < P.STIFFNESS_FLOOR_MAX
    face = next(iter(eval_set([17435], ["subdivided_100k/m"], reference=reference, units=())))
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["stiffness_floor"] == P.STIFFNESS_FLOOR_MAX
    assert _err(r.rig.fp_positions, face.fp_true) < 0.0135


def test_a_long_chin_is_found_where_the_registration_missed_it(reference, monkeypatch):
    """seed17722: the registration puts the chin 24 % of the IOD too high (and the jaw points 26 %);
    the chin rule (rigging.features.lock_chin_turn) finds it within 6 % and the jaw follows."""
    import rigging.features as FT
    import rigging.pipeline as P
    from rigging.rig import fp_index
    from tools.evalfaces import make_face

    face = make_face(17722, reference, units=())
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    e = np.linalg.norm(r.rig.fp_positions - face.fp_true, axis=1) / face.iod_true
    monkeypatch.setattr(FT, "LOCK_CHIN_TURN", False)
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    e_off = np.linalg.norm(r.rig.fp_positions - face.fp_true, axis=1) / face.iod_true
    c = fp_index("chin")
    assert e[c] < 0.06 and e_off[c] > 0.15
    assert e.mean() < 0.025 and e.mean() < e_off.mean() - 0.01


@pytest.mark.parametrize("seed, variant, wide", [(12017, "shoulders/mm_moved", 3), (16281, "shoulders/mm_rotated", 0),
                                                 (16229, "body/cm_rotated", 3), (16277, "body/m_moved", 10)])
def test_a_babys_bust_or_body_is_searched_for_with_a_template_of_its_age(reference, seed, variant, wide):
    """A 1-year-old's bust or whole body: the default human's depth template finds no placement of
    its face that the ICP recovers, and the search took the back of its head or its chest (101, 35,
    131 and 350 % before); the younger templates' own depth templates find it (rigging.frame's
    ``younger_search``, after the default one's searches: ``wide_searches``, none where the default
    one's fit was under the wide search's bar, seed16281's), and where no template fits the face as
    well as the orientation bar asks (seed16277's body: 0.036 IOD at best) it is still taken at the
    end over the back of its head."""
    from rigging.pipeline import rig
    from tools.evalfaces import FIXTURE_UNITS, eval_set

    face = next(iter(eval_set([seed], [variant], reference=reference, units=FIXTURE_UNITS, age=0.0)))
    r = rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["frame"]["template"] == "MakeHuman default human at 1 year"
    assert r.report["frame"]["rotation_deg"] < 30  # upright, not the back of the head
    assert r.report["frame"]["wide_searches"] == wide
    assert _err(r.rig.fp_positions, face.fp_true) < 0.04


def test_a_babys_face_mask_found_by_its_own_template_is_not_taken_turned(reference, monkeypatch):
    """seed19320's face mask at 1 year: its own template's depth template finds it upright
    (younger_search, 0.038 IOD, just over the orientation bar), then the turns found it upside
    down for the 6-year-old's template (0.034) and chose that template there, so the upright fit
    was never compared (refused as no face; 68 % forced). rigging.frame.YOUNG_OVER_TURNED compares
    it as for a search that chose no template: upright wins unless the turn fits by TURNED_MARGIN."""
    from rigging.errors import EasyrigError
    from rigging.pipeline import rig
    import rigging.frame as FR
    from tools.evalfaces import eval_set

    face = next(iter(eval_set([19320], ["face_mask/cm_moved"], reference=reference, units=(), age=0.0)))
    r = rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["frame"]["template"] == "MakeHuman default human at 1 year"
    assert r.report["frame"]["rotation_deg"] < 25
    assert _err(r.rig.fp_positions, face.fp_true) < 0.05
    monkeypatch.setattr(FR, "YOUNG_OVER_TURNED", False)
    with pytest.raises(EasyrigError, match="does not look like a face"):
        rig(_mesh(face.vertices, face.faces), reference)


def test_a_near_tie_between_two_younger_templates_is_decided_by_their_per_axis_fits(reference, monkeypatch):
    """seed18739 at 1 year fit the 6-year-old's template (at a scale 13 % too small) a little
    better than its own, and was rigged at 18.6 %; the per-axis fits of the two tell them apart
    (rigging.frame.TEMPLATE_NEAR)."""
    from rigging.pipeline import rig
    import rigging.frame as FR
    from tools.evalfaces import eval_set

    face = next(iter(eval_set([18739], ["base/m"], reference=reference, units=(), age=0.0)))
    r = rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["frame"]["template"] == "MakeHuman default human at 1 year"
    assert _err(r.rig.fp_positions, face.fp_true) < 0.05
    monkeypatch.setattr(FR, "TEMPLATE_NEAR", 0.0)
    r = rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["frame"]["template"] == "MakeHuman default human at 6 years"
    assert _err(r.rig.fp_positions, face.fp_true) > 0.1


def test_the_fold_under_a_babys_lower_lip_is_not_taken_for_its_lip_line(reference, monkeypatch):
    """seed19934 at 1 year: its upper lip hides the slit in the front view, and the one crease as
    wide as a mouth is the fold under its lower lip, level with the warped chin; the mouth moved
    0.24 IOD down onto it (8.5 %, 100 lip-bleed vertices). A line that little above the chin is no
    lip line (rigging.features.CHIN_GAP_MIN_IOD)."""
    import rigging.features as F
    from bench.rig_bench import lip_bleed
    from rigging.pipeline import rig
    from tools.evalfaces import eval_set

    face = next(iter(eval_set([19934], ["shoulders/mm_moved"], reference=reference, units=(), age=0.0)))
    r = rig(_mesh(face.vertices, face.faces), reference)
    assert _err(r.rig.fp_positions, face.fp_true) < 0.04
    assert lip_bleed(r.rig.dense_weights(), face.weights_true) < 20
    monkeypatch.setattr(F, "CHIN_GAP_MIN_IOD", 0.0)
    r = rig(_mesh(face.vertices, face.faces), reference)
    assert _err(r.rig.fp_positions, face.fp_true) > 0.07


def test_a_shallow_lip_line_stands_in_for_a_refused_fold(reference, monkeypatch):
    """seed20347 at 1 year: its upper lip overhangs the lower, and the front view shows the slit only
    as a shallow kink. The fold under the lower lip was taken for the lip line and refused, and no
    line was used: the mouth's FPs 8-11 % IOD high, 112 lip-bleed vertices. The shallow line across
    the midline stands in for a refused one now (rigging.features.FOLD_CLEARANCE_PX)."""
    import rigging.features as F
    from bench.rig_bench import lip_bleed
    from rigging.pipeline import rig
    from rigging.rig import fp_index
    from tools.evalfaces import eval_set

    face = next(iter(eval_set([20347], ["base/m"], reference=reference, units=(), age=0.0)))
    mouth = [fp_index(n) for n in F.MOUTH_FPS]

    def mouth_err():
        r = rig(_mesh(face.vertices, face.faces), reference)
        e = np.linalg.norm(r.rig.fp_positions[mouth] - face.fp_true[mouth], axis=1) / face.iod_true
        return e.max(), lip_bleed(r.rig.dense_weights(), face.weights_true)

    err, bleed = mouth_err()
    assert err < 0.05
    assert bleed < 10
    monkeypatch.setattr(F, "FOLD_CLEARANCE_PX", 0)
    err, bleed = mouth_err()
    assert err > 0.08
    assert bleed > 50


def test_a_refused_nose_base_gives_way_to_the_slits_step_before_a_shallow_line(reference, monkeypatch):
    """seed20831 at 1 year: its upper lip overhangs the lower by 0.11 IOD, so the slit is a step in
    the front view, 0.5 IOD wide at the warped mouth. The nose's base, a crease, beat it, and was
    refused as too short; the shallow line tried next lay 0.18 IOD above the mouth, and the whole
    lower face followed it: 10.6 %, its chin 21 % IOD high. The lines at full depth that lost to the
    refused one are tried first now (rigging.features.FOLD_FULL_FIRST)."""
    import rigging.features as F
    from rigging.pipeline import rig
    from rigging.rig import fp_index
    from tools.evalfaces import eval_set

    face = next(iter(eval_set([20831], ["base/m"], reference=reference, units=(), age=0.0)))
    mouth = [fp_index(n) for n in F.MOUTH_FPS]

    def errors():
        r = rig(_mesh(face.vertices, face.faces), reference)
        e = np.linalg.norm(r.rig.fp_positions - face.fp_true, axis=1) / face.iod_true
        return e.mean(), e[mouth].max()

    mean, worst = errors()
    assert mean < 0.035
    assert worst < 0.2  # its lower lip's midline FP 14 % IOD deep, behind the overhang (as on its face crop)
    monkeypatch.setattr(F, "FOLD_FULL_FIRST", False)
    mean, worst = errors()
    assert mean > 0.07
    assert worst > 0.3


def test_a_refused_line_at_the_warped_mouth_gives_way_to_no_shallow_one(reference, monkeypatch):
    """seed20520 at 1 year: its lip line, right where the registration put the mouth, is refused as
    too short for the mouth (rigging.features.LINE_MIN_SHARE); the shallow line 0.13 IOD below it
    is the fold under its lower lip, and taking it moved the mouth down (4.6 %, lip bleed 73).
    Only a line refused far from the warped mouth gives way, to a line nearer it (FOLD_FAR_IOD,
    FOLD_NEARER_ONLY). (With the lines at full depth tried first, FOLD_FULL_FIRST, the line taken
    without those guards is its lip line: the shallow lines alone show what they guard against.)"""
    import rigging.features as F
    from bench.rig_bench import lip_bleed
    from rigging.pipeline import rig
    from tools.evalfaces import eval_set

    face = next(iter(eval_set([20520], ["base/m"], reference=reference, units=(), age=0.0)))
    r = rig(_mesh(face.vertices, face.faces), reference)
    assert _err(r.rig.fp_positions, face.fp_true) < 0.02
    assert lip_bleed(r.rig.dense_weights(), face.weights_true) == 0
    monkeypatch.setattr(F, "FOLD_FAR_IOD", 0.0)
    monkeypatch.setattr(F, "FOLD_NEARER_ONLY", False)
    monkeypatch.setattr(F, "FOLD_FULL_FIRST", False)
    r = rig(_mesh(face.vertices, face.faces), reference)
    assert _err(r.rig.fp_positions, face.fp_true) > 0.035
    assert lip_bleed(r.rig.dense_weights(), face.weights_true) > 30


def test_a_refused_nose_base_gives_way_to_the_slit_past_a_fold_that_fails_its_tests(reference, monkeypatch):
    """seed20524 at 1 year, its face cropped: the line found is its nose's base, refused; the first
    shallow line across the midline is the fold under its lower lip, a crease, refused too, and
    with no lip line its lower lip's geodesics took 51 upper-lip vertices. The shallow lines are
    tried in turn (rigging.features.FOLD_TRIES): the next one, its slit, a step, passes. (Now the
    lines at full depth are tried first, FOLD_FULL_FIRST, and its slit is the first of them.)"""
    import rigging.features as F
    from bench.rig_bench import lip_bleed
    from rigging.pipeline import rig
    from tools.evalfaces import eval_set

    face = next(iter(eval_set([20524], ["face_crop/mm_moved"], reference=reference, units=(), age=0.0)))
    r = rig(_mesh(face.vertices, face.faces), reference)
    assert lip_bleed(r.rig.dense_weights(), face.weights_true) == 0
    assert _err(r.rig.fp_positions, face.fp_true) < 0.05
    monkeypatch.setattr(F, "FOLD_FULL_FIRST", False)
    r = rig(_mesh(face.vertices, face.faces), reference)
    assert lip_bleed(r.rig.dense_weights(), face.weights_true) == 0
    assert _err(r.rig.fp_positions, face.fp_true) < 0.05
    monkeypatch.setattr(F, "FOLD_TRIES", 1)
    r = rig(_mesh(face.vertices, face.faces), reference)
    assert lip_bleed(r.rig.dense_weights(), face.weights_true) > 30


def test_a_lip_line_far_from_the_registrations_mouth_lowers_the_confidence(reference, faces):
    """seed20635 at 1 year, its bust: the frame search pitched it 13 degrees and the registration put
    its mouth 0.25-0.38 IOD low (17 %), beyond what the lip line may move it; its confidence read
    0.62, with no warning. The lip line's distance from the registration's mouth is a confidence
    term now (rigging.pipeline.MOUTH_LINE_TRUST_IOD), and the report warns; a fixture face's line
    lies near its registration's mouth."""
    from rigging.pipeline import rig
    from tools.evalfaces import eval_set

    face = next(iter(eval_set([20635], ["shoulders/m"], reference=reference, units=(), age=0.0)))
    r = rig(_mesh(face.vertices, face.faces), reference)
    assert abs(r.report["lip_line_shift_iod"]) > 0.25
    assert r.report["confidence_terms"]["mouth_line"] < 0.4
    assert any(w.startswith("low confidence") for w in r.report["warnings"])
    r = rig(_mesh(faces[0].vertices, faces[0].faces), reference)
    assert abs(r.report["lip_line_shift_iod"]) < 0.1
    assert r.report["confidence_terms"]["mouth_line"] == 1.0


def test_a_lip_line_on_the_upper_lips_border_warns(reference):
    """seed20870 at 1 year: no crease marks its closed slit, and the line found is the upper lip's
    border, 0.16 IOD above the registration's mouth, which was right: the mouth moved onto it, 5.4 %,
    with confidence 0.91 and no warning. The term falls from 0.1 IOD now (MOUTH_LINE_TRUST_IOD)."""
    from rigging.pipeline import rig
    from tools.evalfaces import eval_set

    face = next(iter(eval_set([20870], ["base/m"], reference=reference, units=(), age=0.0)))
    r = rig(_mesh(face.vertices, face.faces), reference)
    assert 0.14 < r.report["lip_line_shift_iod"] < 0.19
    assert r.report["confidence_terms"]["mouth_line"] < 0.5
    assert any(w.startswith("low confidence") for w in r.report["warnings"])


def test_a_lower_lip_moved_onto_its_lip_line_stays_on_the_front_of_the_lips(reference, monkeypatch):
    """seed20087: the registration put its mouth 0.08 IOD low and 0.05 behind; the lip line moved it
    up with its depth kept, and snapped from there its lower lip's FPs lay on the mouth's inner wall,
    0.08 IOD behind the lips. They follow the front surface's depth now (DEPTH_FOLLOWS)."""
    import rigging.features as F
    from rigging.pipeline import rig
    from rigging.rig import fp_index
    from tools.evalfaces import eval_set

    face = next(iter(eval_set([20087], ["base/m"], reference=reference, units=())))
    lower = [fp_index(n) for n in ("lip_lower_l", "lip_lower_r", "lip_lower_mid")]
    iod = np.linalg.norm(face.fp_true[8] - face.fp_true[9])

    def lower_err():
        r = rig(_mesh(face.vertices, face.faces), reference)
        return np.linalg.norm(r.rig.fp_positions[lower] - face.fp_true[lower], axis=1).max() / iod

    assert lower_err() < 0.04
    monkeypatch.setattr(F, "DEPTH_FOLLOWS", False)
    assert lower_err() > 0.06


def test_the_skin_between_nose_and_lips_follows_a_mouth_moved_onto_its_lip_line(reference, monkeypatch):
    """seed20087: the first rounds of the refinement put its mouth 0.1 IOD low; the lip line moved
    the mouth's FPs up, and anchored by them alone the refinement left its philtrum squeezed below
    the nose, its vertices with the nose's and nostrils' weights (weight error 0.084, deformation
    ratio 1.33). The refinement's mesh now moves with the mouth (MOUTH_SHIFT_CARRIES_PATCH)."""
    import rigging.pipeline as P
    from bench.rig_bench import weight_error
    from tools.evalfaces import eval_set

    face = next(iter(eval_set([20087], ["base/m"], reference=reference, units=())))

    def werr():
        r = P.rig(_mesh(face.vertices, face.faces), reference)
        return weight_error(r.rig.dense_weights(), face.weights_true)

    assert werr() < 0.05
    monkeypatch.setattr(P, "MOUTH_SHIFT_CARRIES_PATCH", False)
    assert werr() > 0.07


def test_a_babys_bust_that_the_default_template_matches_poorly_is_looked_at_again(reference, monkeypatch):
    """seed18714's bust at 1 year: the default face's depth template matched it at 0.37 (under
    NO_FACE_NCC: refused, though its own template fit it at 0.008 IOD and its FPs land at 1.1 %);
    its own template at the placement found matches it at 0.90 (NO_FACE_SECOND_LOOK)."""
    import rigging.pipeline as P
    from rigging.errors import EasyrigError
    from tools.evalfaces import eval_set

    face = next(iter(eval_set([18714], ["shoulders/mm_moved"], reference=reference, units=(), age=0.0)))
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    fr = r.report["frame"]
    assert fr["template"] == "MakeHuman default human at 1 year"
    assert fr["placement_ncc"] > 0.8 and fr["template_ncc"] == fr["placement_ncc"]
    assert _err(r.rig.fp_positions, face.fp_true) < 0.03
    monkeypatch.setattr(P, "NO_FACE_SECOND_LOOK", False)
    with pytest.raises(EasyrigError, match="template matches it at 0.3"):
        P.rig(_mesh(face.vertices, face.faces), reference)


@pytest.mark.parametrize("z_up", [False, True])
def test_a_whole_body_is_searched_for_its_face(reference, z_up):
    """A whole MakeHuman figure (its face about a twenty-seventh of its height, 3.6 pixels per IOD
    on the face search's image): no placement fits at first (the chest and belly match the
    template better), and the search runs again on a finer image (rigging.frame.WIDE_SEARCH_PIXELS).
    Measured on 48 bodies (seeds 16000-16015 in m, mm moved, cm rotated): FP error 1.73 % at the
    median, 3.81 % at most; all 48 over 100 % before. Lying along Z (a Z-up export of the figure),
    the turns that stand its longest extent up are searched on the finer image too (measured on 5
    bodies x Z up, looking down -Z, lying along X: 0.7-2.4 %, 3.4-3.9 s)."""
    from rigging.pipeline import rig
    from tools.evalfaces import FIXTURE_UNITS, eval_set

    face = next(iter(eval_set([16001], ["body/mm_moved"], reference=reference, units=FIXTURE_UNITS)))
    assert len(face.vertices) > 13000
    turn = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]) if z_up else np.eye(3)
    r = rig(_mesh(face.vertices @ turn.T, face.faces), reference)
    assert r.report["frame"]["wide_searches"] >= 1
    assert _err(r.rig.fp_positions, face.fp_true @ turn.T) < FP_ERROR_BOUND
    assert len(r.report["warnings"]) == int(z_up)  # "the face was turned 90 degrees ..."
    far = np.linalg.norm(face.vertices - face.fp_true.mean(0), axis=1) > 3 * face.iod_true
    assert (r.rig.joints[far, 0] == 0).all() and np.allclose(r.rig.weights[far, 0], 1.0)  # the body: head


def test_makehuman_helpers_follow_what_carries_them(reference):
    """MakeHuman's own helper parts (eyeballs, teeth, tongue, eyelashes), morphed with the face:
    each is rigid on one joint; the upper lashes blink with their lid, the lower teeth open with the
    jaw (chin), the eyeballs, upper teeth and tongue stay with the head, and the face's FPs land as
    without them. Against MakeHuman's own expression units (which move the helpers too) the upper
    lashes' and lower teeth's error is about half to two thirds of their motion (0.50-0.52 and 0.69
    measured on seeds 15980-15991; the whole motion, 0.99-1.00, when they followed the head or
    an eye corner)."""
    from rigging.pipeline import rig
    from rigging.rig import JOINT_NAMES
    from tools.evalfaces import FIXTURE_UNITS, make_face, with_helpers

    face = make_face(15986, reference, units=FIXTURE_UNITS)
    h = with_helpers(face)
    r = rig(_mesh(h.vertices, h.faces), reference)
    alone = rig(_mesh(face.vertices, face.faces), reference)
    assert abs(_err(r.rig.fp_positions, face.fp_true) - _err(alone.rig.fp_positions, face.fp_true)) < 0.002
    follows = {}
    for name, (a, b) in h.parts.items():
        j = r.rig.joints[a:b, 0]
        assert (j == j[0]).all() and np.allclose(r.rig.weights[a:b, 0], 1.0), name
        follows[name] = JOINT_NAMES[j[0]]
    assert follows == {
        "helper-l-eye": "head", "helper-r-eye": "head", "helper-upper-teeth": "head", "helper-tongue": "head",
        "helper-lower-teeth": "chin", "helper-l-eyelashes-1": "head", "helper-r-eyelashes-1": "head",
        "helper-l-eyelashes-2": "eyelid_upper_l", "helper-r-eyelashes-2": "eyelid_upper_r",
    }
    dense = r.rig.dense_weights()
    n = len(face.vertices)
    for unit, name in (("eye-right-closure", "helper-r-eyelashes-2"), ("mouth-open", "helper-lower-teeth")):
        a, b = h.parts[name]
        true = h.displacements[unit][a - n:b - n]
        pred = dense[a:b] @ np.vstack([np.zeros((1, 3)), face.fp_expression_offsets[unit]])
        share = np.linalg.norm(pred - true, axis=1).mean() / np.linalg.norm(true, axis=1).mean()
        assert share < 0.8, (unit, name, share)


def test_scan_holes_are_closed_for_the_analysis_only(faces, reference):
    """5 % of the triangles lost one by one, like a scan: each hole is closed for the analysis (a
    border to the refinement and a pit in the depth images otherwise), the rig keeps the mesh's
    triangles, and the FPs land as on the whole face, each on one of the mesh's own triangles."""
    from rigging.geometry import boundary_loops
    from rigging.pipeline import rig

    face = faces[0]
    whole = rig(_mesh(face.vertices, face.faces), reference)
    keep = np.random.default_rng(1).random(len(face.faces)) > 0.05
    f = face.faces[keep]
    small = sum(len(lp) <= 5 for lp in boundary_loops(f))
    assert small > 300
    r = rig(_mesh(face.vertices, f), reference)
    assert r.report["holes_filled"] >= small
    assert whole.report["holes_filled"] == 0
    assert np.array_equal(r.rig.faces, f)
    e_whole, e = _err(whole.rig.fp_positions, face.fp_true), _err(r.rig.fp_positions, face.fp_true)
    assert e < e_whole + 0.003, (e, e_whole)
    assert (r.rig.fp_triangles < len(f)).all()
    on_tri = np.einsum("fk,fkd->fd", r.rig.fp_barycentric, face.vertices[f[r.rig.fp_triangles]])
    assert np.abs(on_tri - r.rig.fp_positions).max() < 1e-9 * face.iod_true + 1e-12


def test_a_mesh_split_at_every_edge_rigs_as_the_whole_one(faces, reference):
    """A triangle soup (every triangle its own three vertices, as a flat-shaded glTF or an
    exporter's seams leave a mesh): welded for the analysis, it rigs as the whole mesh does, and
    every copy of a position carries the same weights."""
    from rigging.mesh import weld_map
    from rigging.pipeline import rig

    face = faces[0]
    whole = rig(_mesh(face.vertices, face.faces), reference)
    soup_v = face.vertices[face.faces].reshape(-1, 3)
    soup_f = np.arange(len(soup_v)).reshape(-1, 3)
    r = rig(_mesh(soup_v, soup_f), reference)
    assert len(r.rig.vertices) == len(soup_v) and np.array_equal(r.rig.faces, soup_f)
    assert r.report["vertices_welded"] == len(soup_v) - len(np.unique(face.faces))
    assert not r.report["rigid_parts"]
    e_whole, e = _err(whole.rig.fp_positions, face.fp_true), _err(r.rig.fp_positions, face.fp_true)
    assert abs(e - e_whole) < 0.002, (e, e_whole)
    # each soup vertex weighted as the whole mesh's vertex at its position
    on_tri = np.einsum("fk,fkd->fd", r.rig.fp_barycentric, soup_v[soup_f[r.rig.fp_triangles]])
    assert np.abs(on_tri - r.rig.fp_positions).max() < 1e-9 * face.iod_true + 1e-12
    d_soup, d_whole = r.rig.dense_weights(), whole.rig.dense_weights()[face.faces.ravel()]
    assert np.abs(d_soup - d_whole).sum(1).mean() < 0.02
    w = weld_map(soup_v)
    assert np.array_equal(d_soup, d_soup[w])
    assert weld_map(face.vertices) is None


def test_mixed_winding_rigs_as_the_consistent_mesh(faces, reference):
    """A fifth of the triangles wound the other way (their normals into the head): made consistent
    for the analysis, the face rigs exactly as when wound consistently, with a warning, and the
    rig keeps the triangles as given."""
    from rigging.pipeline import rig

    face = faces[0]
    whole = rig(_mesh(face.vertices, face.faces), reference)
    f = face.faces.copy()
    flip = np.random.default_rng(2).random(len(f)) < 0.2
    f[flip] = f[flip][:, ::-1]
    r = rig(_mesh(face.vertices, f), reference)
    assert r.report["triangles_turned"] in (flip.sum(), len(f) - flip.sum())
    assert any("wound against their neighbours" in w for w in r.report["warnings"])
    assert np.array_equal(r.rig.faces, f)
    assert np.abs(r.rig.fp_positions - whole.rig.fp_positions).max() < 1e-9 * face.iod_true
    assert np.abs(r.rig.dense_weights() - whole.rig.dense_weights()).max() < 1e-9
    assert whole.report["triangles_turned"] == 0
    # The FP anchors are the mesh's own triangles, in their own corner order.
    on_tri = np.einsum("fk,fkd->fd", r.rig.fp_barycentric, face.vertices[f[r.rig.fp_triangles]])
    assert np.abs(on_tri - r.rig.fp_positions).max() < 1e-9 * face.iod_true + 1e-12


def test_a_vertex_on_no_triangle_follows_the_nearest_skin(faces, reference):
    """The triangles around a cheek vertex lost: the vertex, on no triangle now, takes the weights of
    the nearest vertex still on the skin (not the head's alone)."""
    from rigging.kdtree import KDTree
    from rigging.pipeline import rig
    from rigging.rig import fp_index

    face = faces[0]
    c = face.fp_true[fp_index("cheek_l")]
    k = int(np.argmin(np.linalg.norm(face.vertices - c, axis=1)))
    f = face.faces[~(face.faces == k).any(1)]
    r = rig(_mesh(face.vertices, f), reference)
    assert r.report["stray_vertices"] == 1
    on = np.unique(f)
    nearest = on[KDTree(face.vertices[on]).query(face.vertices[k])[1]]
    d = r.rig.dense_weights()
    np.testing.assert_array_equal(d[k], d[nearest])
    assert d[k, 0] < 0.9  # the cheek's FP, not the head alone


def test_face_mask_needs_the_frame_retry(reference):
    """A face mask (seed 5038) whose brow and eyes match the template's nose and mouth at twice the
    size among the first placements: the poor ICP fit sends the frame search to the other scales."""
    from rigging.pipeline import rig
    from tools.evalfaces import eval_set

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        face = next(iter(eval_set([5038], ["face_mask/m"], reference=reference)))
    r = rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["frame"]["icp_residual_iod"] < 0.05
    assert _err(r.rig.fp_positions, face.fp_true) < FP_ERROR_BOUND  # 3.9 % measured; 68 % before


@pytest.mark.parametrize("variant", ["face_mask/mm_moved", "shoulders/mm_rotated"])
def test_long_narrow_face_gets_its_own_proportions(reference, variant, monkeypatch):
    """Seed 15249: a narrow face with a long lower face (its FPs 1.17 x the reference's across and
    0.88 x down after their best similarity). The similarity frame alone fits it at the wrong
    scale, the jaw 0.35 IOD high (FP error 6.5-7 % when this test was written; 4.9-5.3 % now that
    the refinement's stiff rounds pair farther, rigging.refine.COARSE_PAIR_SCALE); the frame's
    per-axis fit, from the candidate that fits best after it, finds its proportions (measured
    1.07-1.11 %)."""
    import rigging.pipeline as P
    from tools.evalfaces import FIXTURE_UNITS, eval_set

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        face = next(iter(eval_set([15249], [variant], reference=reference, units=FIXTURE_UNITS)))
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    sx, sy, _ = r.report["frame"]["axis_scales"]
    assert sx > 1.05 and sy < 0.93, (sx, sy)
    assert _err(r.rig.fp_positions, face.fp_true) < 0.03
    monkeypatch.setattr(P, "AXIS_SCALES", False)
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["frame"]["axis_scales"] == [1.0, 1.0, 1.0]
    assert _err(r.rig.fp_positions, face.fp_true) > 0.04


def test_bad_input_raises_easyrig_error(reference):
    from rigging.errors import EasyrigError
    from rigging.pipeline import rig

    with pytest.raises(EasyrigError, match="too few"):
        rig(_mesh(np.random.default_rng(0).random((10, 3)), [[0, 1, 2]]), reference)
    v = np.random.default_rng(0).random((200, 3))
    v[0, 0] = np.nan
    with pytest.raises(EasyrigError, match="NaN"):
        rig(_mesh(v, np.arange(198 * 3).reshape(-1, 3) % 200), reference)
    with pytest.raises(EasyrigError, match="method"):
        rig(_mesh(v, [[0, 1, 2]] * 30), reference, method="magic")


def test_cancel_and_progress(faces, reference):
    from rigging.pipeline import Cancelled, rig

    stages = []
    with pytest.raises(Cancelled):
        rig(_mesh(faces[0].vertices, faces[0].faces), reference,
            progress=lambda s, x: stages.append((s, x)), cancel=lambda: len(stages) >= 2)
    assert stages[0][0] == "frame" and all(0 <= x <= 1 for _, x in stages)


def test_cli_rig_writes_rig_report_and_debug(tmp_path, faces):
    from app.cli import main
    from rigging.mesh import save_mesh
    from rigging.rigfile import read_rig

    face = faces[1]
    src = tmp_path / "face.obj"
    save_mesh((face.vertices, face.faces), src)
    out, rep, dbg = tmp_path / "out.glb", tmp_path / "rep.json", tmp_path / "dbg"
    assert main(["rig", str(src), "-o", str(out), "--report", str(rep), "--debug-dir", str(dbg), "-q"]) == 0
    r = read_rig(out)
    assert len(r.vertices) == len(face.vertices)
    report = json.loads(rep.read_text())
    assert set(report["feature_points"]) >= {"nose_tip", "chin"} and report["timings_s"]["total"] > 0
    names = {p.name for p in dbg.iterdir()}
    assert {"depth.png", "landmarks.png", "warped.png", "weights_nose_tip.png"} <= names
    assert any(n.startswith("step_00_") for n in names)


def test_cli_bad_input_exit_2_and_nothing_written(tmp_path, capsys):
    from app.cli import main

    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    out = tmp_path / "out.glb"
    assert main(["rig", str(bad), "-o", str(out), "-q"]) == 2
    assert not out.exists()
    err = capsys.readouterr().err
    assert "bad.obj" in err and err.count("\n") == 1


def _unit_error(face, dense, unit):
    """METRICS.md's deformation error of one expression unit: skinned by ``dense`` against the truth."""
    disp = np.vstack([np.zeros((1, 3)), face.fp_expression_offsets[unit]])
    skinned = face.vertices + dense @ disp
    truth = face.expressions[unit]
    motion = np.linalg.norm(truth - face.vertices, axis=1)
    m = motion > 0.05 * motion.max()
    return float(np.linalg.norm(skinned[m] - truth[m], axis=1).mean() / motion[m].mean())


def test_eye_openings_hold_the_lids(faces, reference, monkeypatch):
    """Both eye openings are found on every fixture face, and their rims make the lids' weights
    better: the eye-closure deformation (as a ratio to the true weights') falls on the mean and on
    most faces (measured 1.24 -> 1.21, 2.45 -> 1.65, 1.18 -> 1.16, 1.18 -> 1.19: the last a face of
    MakeHuman's topology, whose refinement the reference's vertices pull right there too)."""
    from rigging import pipeline as P

    ratios = {}
    for w in (P.EYE_ANCHOR_WEIGHT, 0.0):
        monkeypatch.setattr(P, "EYE_ANCHOR_WEIGHT", w)
        for face in faces:
            r = P.rig(_mesh(face.vertices, face.faces), reference)
            assert r.report["eye_openings"] == (2 if w > 0 else 0), face.name
            unit = "eye-right-closure"
            ratios.setdefault(w > 0, []).append(_unit_error(face, r.rig.dense_weights(), unit)
                                                 / _unit_error(face, face.weights_true, unit))
    on, off = np.array(ratios[True]), np.array(ratios[False])
    assert (on < off).sum() >= 3 and on.mean() < off.mean() - 0.1, (on, off)
    assert on.mean() < 1.6, on


def test_inward_winding_is_turned_for_rigging(faces, reference):
    """A mesh whose triangles wind inward (normals into the head) rigs as the same mesh wound
    outward, with a warning; the rig keeps the triangles as given. Before, every normal test
    rejected the right pairs: 11 % FP error and weight error 0.27 on seed 10001."""
    from rigging.pipeline import _winds_inward, rig

    face = faces[0]
    flipped = face.faces[:, ::-1].copy()
    assert not _winds_inward(face.vertices, face.faces) and _winds_inward(face.vertices, flipped)
    a = rig(_mesh(face.vertices, face.faces), reference)
    b = rig(_mesh(face.vertices, flipped), reference)
    np.testing.assert_allclose(b.rig.fp_positions, a.rig.fp_positions, atol=1e-9)
    np.testing.assert_allclose(b.rig.dense_weights(), a.rig.dense_weights(), atol=1e-9)
    np.testing.assert_array_equal(b.rig.faces, flipped)
    # FP anchors in the given triangles' own corner order
    on_tri = np.einsum("fk,fkd->fd", b.rig.fp_barycentric, face.vertices[flipped[b.rig.fp_triangles]])
    assert np.abs(on_tri - b.rig.fp_positions).max() < 1e-9 * face.iod_true + 1e-12
    assert any("wind inward" in w for w in b.report["warnings"])
    assert not any("wind inward" in w for w in a.report["warnings"])


def test_a_remeshed_face_is_not_pulled_to_where_its_remesher_put_its_vertices(faces, reference, monkeypatch):
    """The refinement's reverse pairs pull the reference to the target's own vertices only where
    those are the reference's (rigging.pipeline.REVERSE_WEIGHT): a face of MakeHuman's topology
    keeps them (its vertices match), a re-tessellated one does not and lands closer than with them
    (seed17998: 1.92 against 2.28 % of the IOD)."""
    import rigging.pipeline as P
    from tools.evalfaces import eval_set

    base = {f.variant: f for f in faces}["base/m"]
    assert P.rig(_mesh(base.vertices, base.faces), reference).report["vertex_match_share"] >= P.VERTEX_MATCH_SHARE
    face = next(iter(eval_set([17998], ["retessellated/cm_moved"], reference=reference, units=())))
    r = P.rig(_mesh(face.vertices, face.faces), reference)
    assert r.report["vertex_match_share"] < P.VERTEX_MATCH_SHARE_LATE
    without = _err(r.rig.fp_positions, face.fp_true)
    monkeypatch.setattr(P, "VERTEX_MATCH_SHARE", 0.0)  # every target's vertices taken as matching
    with_pull = _err(P.rig(_mesh(face.vertices, face.faces), reference).rig.fp_positions, face.fp_true)
    assert without < with_pull - 0.002
    assert without < 0.021


def test_a_mesh_that_is_no_face_is_refused_unless_forced(reference, tmp_path):
    """A cylinder matches the face template nowhere: rig() refuses it with a clear
    message (the command line: status 2, no output), or rigs it with a warning when forced; a
    face passes the same test with room."""
    import subprocess
    import sys

    import trimesh

    import rigging.pipeline as P
    from rigging.errors import EasyrigError
    from rigging.mesh import save_mesh

    c = trimesh.creation.cylinder(radius=0.05, height=0.2, sections=64).subdivide().subdivide()
    mesh = _mesh(c.vertices, c.faces)
    with pytest.raises(EasyrigError, match="does not look like a face.*template matches it at"):
        P.rig(mesh, reference)
    r = P.rig(mesh, reference, force=True)
    assert any("may not be a face" in w for w in r.report["warnings"]) and len(r.report["no_face_reasons"]) == 1
    assert r.report["frame"]["template_ncc"] < P.NO_FACE_NCC
    # A sphere's numbers (template 0.77, 4 landmarks): too few landmarks.
    assert len(P._no_face_reasons(0.77, 4)) == 1 and P._no_face_reasons(0.8, 40) == []
    assert len(P._no_face_reasons(0.35, 3)) == 2
    sample = P.rig(_mesh(*_sample_arrays()), reference).report
    assert sample["frame"]["template_ncc"] > P.NO_FACE_NCC + 0.2
    assert sample["landmarks"] > 2 * P.NO_FACE_LANDMARKS
    path = tmp_path / "cylinder.obj"
    save_mesh(mesh, path)
    out = tmp_path / "out.glb"
    cmd = [sys.executable, "-m", "app.cli", "rig", str(path), "-o", str(out), "-q"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    assert p.returncode == 2 and "does not look like a face" in p.stderr and "--force" in p.stderr and not out.exists()
    p = subprocess.run(cmd + ["--force"], capture_output=True, text=True)
    assert p.returncode == 0 and "may not be a face" in p.stdout and out.exists()


def _sample_arrays():
    from rigging.mesh import load_mesh
    from rigging.reference import SAMPLE_PATH

    m = load_mesh(SAMPLE_PATH)
    return m.vertices, m.faces
