"""``rig(target)``: rig a face by transfer from the reference rig (paper sections 5-6, and beyond).

Stages (each reported to ``progress(stage, fraction)`` and timed in the report):

``frame``      similarity target -> reference frame without landmarks (:mod:`rigging.frame`)
``depth``      frontal depth images of both in that frame (:mod:`rigging.depth`)
``landmarks``  the watershed descriptor sequence (:mod:`rigging.landmarks`)
``refine``     (full method) dense non-rigid ICP of the reference face (:mod:`rigging.refine`), the
               mouth's and jaw's FPs locked onto the target's features (:mod:`rigging.features`)
``fps``        FP transfer by the final warp, snapped to the target surface (paper 5.2)
``dense``      crop, warp, project onto the source (paper 6.1, :mod:`rigging.dense`)
``weights``    IDW, lip conflicts, blend into ``head``, rigid parts (paper 6.2, :mod:`rigging.weights`)

``method='paper'`` runs the paper's steps alone (interpolating thin-plate RBFs, spherical
projection); ``'full'`` adds the robust warps, the rotation of the frame and the refinement.
"""
from __future__ import annotations

import functools
import logging
import time
import tracemalloc
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from rigging import dense as dense_mod
from rigging import refcache
from rigging import weights as wmod
from rigging.depth import DepthFn, faces_touching, render_depth
from rigging.descriptors import DEFAULT_SEQUENCE, DescriptorStep
from rigging.errors import EasyrigError
from rigging.eyes import find_eye_rims, rim_anchors
from rigging.features import (lock_features, reference_chin_share, reference_corner_offsets, reference_line_offset,
                              toward_nose_ridge)
from rigging.frame import (AXIS_STARTS, FaceTemplate, ScaledFrame, align_to_reference, fit_axis_scales,
                           frontal_view_bounds, make_template, placement_ncc, scale_templates)
from rigging.geometry import (SurfaceLocator, boundary_loops, close_loops, cross3, face_areas, face_normals,
                              loop_perimeter, median_edge_length, orient_consistently, surface_samples,
                              used_vertices, vertex_normals)
from rigging.kdtree import KDTree
from rigging.landmarks import find_landmarks, source_steps
from rigging.mesh import face_components, weld_map
from rigging.rbf import RBFWarp, Similarity, fit_robust_warp
from rigging.refine import MeshWarp, adopt_patch_caches, face_submesh, mesh_nicp, patch_caches, smooth_warp
from rigging.reference import (TEMPLATE_NAMES, is_ethnic_template, registration_rig, registration_template,
                               registration_templates)
from rigging.rig import FP_NAMES, JOINT_NAMES, Rig, fp_index

log = logging.getLogger(__name__)

#: Registration depth images of the full method: 192 x 192 pixels over the face and a margin (the
#: descriptors' radii and separations are fractions of the IOD, so they scale with it). The issue's
#: default is 512, measured no more accurate (the refinement works on the surfaces) and 4x slower
#: than 256; 256 -> 192 measured the same on 400 fresh targets (seeds 14000-14019 x the bench's 6
#: variants; 14040-14069 x decimated, re-tessellated in cm rotated, face mask in mm moved,
#: shoulders, base in cm rotated, face crop; 14020-14039 x decimated in cm rotated, re-tessellated
#: in mm moved, subdivided, face crop in mm moved, shoulders in cm rotated): FP median 2.06 ->
#: 2.08 %, 2.24 -> 2.18 % and 2.28 -> 2.24 %, p90 2.94 -> 2.96 %, 3.03 -> 3.04 % and 3.36 ->
#: 3.39 %, max 3.62 -> 3.42 %, 6.12 -> 6.07 % and 4.44 -> 4.27 %, weight error 0.0543 -> 0.0542,
#: 0.0498 -> 0.0500 and 0.0499 -> 0.0501, deformation ratio 1.296 -> 1.294, 1.289 -> 1.296 and
#: 1.276 -> 1.275, lip bleed 80, 123 and 92 -> 88, in about 0.9 of the time at 12k (the
#: watersheds and the depth image).
IMAGE_SIZE = (192, 192)
#: The paper method's (its FPs are the landmark warp's alone): 256 x 256.
PAPER_IMAGE_SIZE = (256, 256)

#: A part whose area is at least this share of the largest part's is skin; smaller ones (eyeballs,
#: teeth, hair cards, scan debris) move rigidly with one joint.
SKIN_AREA_SHARE = 0.05

#: Reference skin within this distance of an FP (fraction of the IOD) is "the face" for the frame
#: ICP and the refinement.
FACE_RADIUS_IOD = 0.75

#: Reference and target samples the refinement pairs up each round: enough to cover the face at
#: about a twentieth of the IOD; the cost of each round grows linearly with them.
REF_SAMPLES = 1500
TARGET_SAMPLES = 2500
#: The target's samples are its own vertices when it has at least this many (skin, in use), else
#: points spread evenly over its area. Meshes put more vertices where the face has more shape (the
#: lids, lips and nose), and the refinement pairs them better: from 4000 down to 1500, face crops
#: and masks (2700-3500 vertices) measured FP error 1.97 -> 1.34 % and 2.00 -> 1.40 % at the median
#: (paired -0.51, -0.50 %), weight error 0.058 -> 0.040 and 0.062 -> 0.044, four-unit deformation
#: ratio 1.29 -> 1.16 and 1.32 -> 1.16 (16 fresh faces each, seeds 15860-15875; on 15840-15859
#: -0.56 and -0.54 %). A 2k-triangle decimation (about 1000 vertices) keeps the area's: there its
#: vertices measured -0.09 % FP error but +0.004 weight error.
VERTEX_SAMPLES_FROM = 1500
#: Target samples lie within this distance (IOD) of the landmark-warped reference face (0.2
#: measured +0.005 % FP error, weight error +0.0018 on seeds 15920-15939 x 6 variants).
TARGET_SAMPLE_RADIUS_IOD = 0.1

#: The refinement's reverse pairs (each target sample pulls its nearest reference vertex to itself,
#: point to point: rigging.refine.mesh_nicp's ``reverse_weight``) carry the target's vertex layout
#: into the registration. Where the target's vertices are the reference's own (a MakeHuman mesh or a
#: crop of one) a sample's nearest vertex is its counterpart and the pull is the correspondence;
#: elsewhere it draws the reference tangentially toward wherever the remesher put its vertices (or
#: the area samples lie). So: this weight where the samples are the target's vertices
#: (VERTEX_SAMPLES_FROM) and they match the reference's, none otherwise (a decimated face's area
#: samples; a re-tessellated or subdivided face). They match where, after the first
#: LOCK_AFTER_ROUNDS rounds, at least VERTEX_MATCH_SHARE of the reference's face vertices lie within
#: VERTEX_MATCH_EDGE of the target's edge length of one of its vertices, or, failing that, at least
#: VERTEX_MATCH_SHARE_LATE after MATCH_RECHECK_ROUNDS more (with the weight until then: a face the
#: first rounds registered loosely). Measured at the first check: MakeHuman's topology 0.054-0.51
#: (babies' face masks the lowest), re-tessellated 0.03-0.08, subdivided 0.01-0.04; at the second,
#: re-tessellated under 0.08, MakeHuman's 0.09-0.11 on the babies that fail it (seeds 18082,
#: 18083). Fresh faces against the weight everywhere (seeds 17992-18021 x 6 variants, with the
#: stiffness floor of 3 below): 1.638 -> 1.568 % at the median, 80 better, 10 worse, mean
#: re-tessellated -0.103, decimated -0.130, subdivided -0.038 %, MakeHuman's topology unchanged
#: (base, face mask, scan holes); weight error 0.0385 -> 0.0374. Babies (age 0, 18075-18089 x
#: base, face mask, re-tessellated): mean -0.027 % (re-tessellated -0.145, base +0.043, face mask
#: +0.020 %). A pull only from the samples already within a share of an edge of their vertex
#: (point to plane beyond) lost most of the base's gain (0.25 edge: 1.353 -> 1.559 %); point to
#: plane everywhere measured as none (base 1.726 %, re-tessellated 1.953 %).
#: Once the vertices are found to match, the rest of the refinement pulls with
#: MATCHED_REVERSE_WEIGHT: seeds 18340-18354 x base, face mask, re-tessellated, 0.5 / 1 / 2:
#: mean -0.026 / -0.035 % against 0.5 (25 and 22 better, 5 and 8 worse; re-tessellated unchanged);
#: 18355-18369 x base, shoulders, face crop turned, scan holes: 1.506 -> 1.419 / 1.402 % median,
#: mean -0.055 / -0.067 % (49 better, 11 worse, both), p90 2.36 -> 2.32 / 2.41 %, weight error
#: 0.0371 -> 0.0360 / 0.0361, the cheeks 1.18 -> 0.72 / 0.47 %. The weight in every round (before
#: the check too): base -0.054 %, face mask -0.044 %, but re-tessellated +0.029 % (18340-18354).
REVERSE_WEIGHT = 0.5
MATCHED_REVERSE_WEIGHT = 1.0
VERTEX_MATCH_SHARE = 0.1
VERTEX_MATCH_EDGE = 0.1
MATCH_RECHECK_ROUNDS = 4
VERTEX_MATCH_SHARE_LATE = 0.15


def _vertex_match_share(x: np.ndarray, tloc: SurfaceLocator, edge: float) -> float:
    """The share of the points ``x`` within VERTEX_MATCH_EDGE times ``edge`` (a length) of one of
    the target's vertices."""
    d, _ = tloc.vtree.query(x)
    return float(np.mean(d < VERTEX_MATCH_EDGE * edge))


#: The mouth's and jaw's FPs are locked onto the target's features (rigging.features) after this
#: many rounds of the refinement (of REFINE_SCHEDULE's first eight, before the eye rims) ...
LOCK_AFTER_ROUNDS = 6
#: ... and where any FP was locked, the rest of the refinement has the locked FPs as anchors ...
#: (Before, only where one lay more than 0.04 IOD from where the refinement put it: 68 % of the
#: generated faces, the others ending on the schedule's last four rounds. Always, from stiffness 30
#: (the schedule below), with the jaw rule off (rigging.features.LOCK_JAW): on the bench's 240
#: targets (seeds 12000-12039 x 6 variants) FP median / p90 / max 1.64 / 2.80 / 4.84 -> 1.56 /
#: 2.73 / 4.73 %, the paper's error 0.253 -> 0.243, weight error 0.037 -> 0.036, deformation ratio
#: 1.05 (1.17) -> 1.04 (1.15), lip bleed 183 -> 183; fresh children (seeds 17210-17229 at 11
#: years x 4 variants) 1.75 / 2.89 / 3.91 -> 1.63 / 2.85 / 3.73 %, asian faces (17230-17249 x 4)
#: 1.71 / 3.02 / 4.09 -> 1.51 / 2.89 / 4.25 %, african decimated ones (17140-17169 x 2) 2.46 /
#: 3.24 / 4.36 -> 2.51 / 3.10 / 4.36 %, weight errors the same or 0.001 lower. The jaw rule off
#: alone: 1.61 / 2.79 / 4.84 % (fewer faces re-anchored, weight error up on the fresh sets); and
#: re-anchoring always from stiffness 100, 1.57 / 2.75 / 4.71 % in two more rounds.)
#: The schedule ((stiffness, anchor weight, rounds) as rigging.refine.NICP_SCHEDULE), from where
#: the refinement got to (the stiffness still measures the deformation from the rest shape).
#: Earlier, with the schedule from the stiffest (10 rounds): locking after 6 rounds instead of after
#: all 10 (and running this schedule then instead of after the other 4): 16 rounds instead of 20
#: where it re-anchors (most generated faces then; 14 now, on every face with a locked FP). Measured on 480
#: fresh targets (seeds 15500-15539 and the bench's 12000-12039, 6 variants each): FP median 2.21
#: -> 2.22 %, 1.71 -> 1.74 % and 1.86 -> 1.86 %, p90 3.07 -> 3.05 %, 2.44 -> 2.44 % and 2.93 ->
#: 2.94 %, paired mean +0.002 % on each set; weight error +0.0002, 0 and +0.0001; lip bleed 106 ->
#: 107, 94 -> 92, 186 -> 185; deformation ratio (four units) 1.245 -> 1.243, 1.232 -> 1.223. 12k,
#: interleaved, seeds 1001, 1002, 1005, 1007-1009: 0.92 of the time (0.91-0.98 per face). After 4
#: rounds: paired mean FP +0.020 and +0.013 %, max 3.69 -> 3.76 % (0.80 of the time where it
#: re-anchors). Before that (locking after the 10 rounds):
#: Measured against three rounds per stiffness from the rest shape (15 rounds, as before): on 120
#: fresh targets (seeds 11040-11059 x 6 variants) FP p90 3.68 -> 3.60 %, max 4.89 -> 4.83 %
#: (median 2.39 both), weight error 0.0562 -> 0.0550, deformation ratio (four units) 1.310 ->
#: 1.306; on 120 others (12100-12119) median 2.46 -> 2.48 %, p90 3.47 -> 3.35 %, max 4.94 ->
#: 4.82 %, weight error 0.0546 -> 0.0542, 1.303 -> 1.302; lip bleed the same on both. Most
#: generated faces take this path: a third of this second refinement's time saved on them.
ANCHORED_SCHEDULE = ((30.0, 0.01, 2), (10.0, 0.01, 2), (3.0, 0.01, 2), (1.0, 0.01, 2))

#: The refinement's schedule ((stiffness, anchor weight, rounds)): rigging.refine.NICP_SCHEDULE's
#: stiffnesses with two rounds each instead of three. Measured on 48 dev targets (12 seeds x 4
#: variants): the same FP error (median 2.48 -> 2.49 %, p90 3.61 -> 3.63 %) in two thirds of the time.
REFINE_SCHEDULE = ((100.0, 0.0, 2), (30.0, 0.0, 2), (10.0, 0.0, 2), (3.0, 0.0, 2), (1.0, 0.0, 2))
#: Where the refinement's samples are spread over the area (VERTEX_SAMPLES_FROM: its reverse pairs
#: do not pull, REVERSE_WEIGHT), the landmark pairs anchor its rounds from stiffness 10 up with this
#: weight: nothing else holds the smooth regions (cheeks, brows) from sliding but the stiffness.
#: Fresh faces, the weight in every refinement: seeds 18240-18254 x decimated to 2k,
#: re-tessellated, base (m): mean -0.018 % (30 better, 15 worse; decimated -0.030, re-tessellated
#: -0.023, base 0), weight error 0.0372 -> 0.0366; 0.01: -0.014 %; 0.1: +0.033 % (cheeks 1.42 ->
#: 1.09 %, the lip halfway points 1.67 -> 2.24 %: the landmarks at the mouth are the least precise);
#: 18260-18274 x decimated, re-tessellated, face mask, subdivided: -0.018 % (39 better, 21 worse);
#: but 18300-18329 x 5 variants: +0.002 % (re-tessellated and decimated -0.020, base +0.042: seed
#: 18305's base 0.76 -> 1.62 %, the landmarks pulling against its vertices' correspondence). So the
#: decimated faces alone, whose samples are spread over the area from the start.
AREA_LANDMARK_WEIGHT = 0.03

#: On a coarse target the refinement's last, supple rounds fold the reference's face onto the
#: target's flat triangles, and the smooth regions slide (brows, cheeks, chin, jaw): its stiffness
#: is kept at or above a floor that grows with the target's edge length at the face (IOD), from
#: none at STIFFNESS_FLOOR_EDGES[0] to STIFFNESS_FLOOR_MAX at [1] and beyond, log-linearly from 1
#: between them. Meshes of MakeHuman's resolution or finer (edges 0.04-0.05 IOD: base, face crop,
#: mask, shoulders, re-tessellated) are unchanged. Measured on 40 fresh faces (seeds 17100-17139)
#: decimated to N triangles (edges at the face), median FP error with a floor of 0 / 3 / 10:
#: 1k (0.14) 2.55 / 2.49 / 2.49 %; 2k (0.10) 2.28 / 2.19 / 2.13 %; 3k (0.08) 2.11 / 2.10 / 2.07 %;
#: 5k (0.063) 1.72 / 1.73 / 1.77 %; the undecimated faces (0.047) 1.39 / 1.51 / 1.63 %. Much of
#: that was the reverse pairs' pull to the decimated faces' area samples (REVERSE_WEIGHT), since
#: off there: then a floor of 10 measured worse than 3 (seeds 18110-18129 and 18130-18149 x 2
#: frames, 80 faces decimated to 2k: mean -0.033 % on each set with 3, 70 of 80 better) and 3 as
#: none (1.783 against 1.778 % at the median, p90 2.63 against 2.60, mean -0.004 %).
STIFFNESS_FLOOR_EDGES = (0.065, 0.10)
STIFFNESS_FLOOR_MAX = 3.0
#: A fine target slides too: a flat subdivision of MakeHuman's mesh (the same surface, edges 0.013-
#: 0.015 IOD) put its brows, cheeks and chin 1-2 % further off than the mesh it subdivides. The
#: floor also grows as the edges shorten, from none at STIFFNESS_FLOOR_FINE_EDGES[0] to
#: STIFFNESS_FLOOR_MAX at [1] and below (log-linearly between), so MakeHuman's resolution is
#: unchanged. Measured on fresh faces subdivided to 100k triangles, median FP error with a floor of
#: 0 / 3 / 10: seeds 17431-17440 2.10 / 2.02 / 2.00 % (brows 1.45 / 1.13 / 0.92, cheeks 1.70 /
#: 1.37 / 1.11); seeds 17470-17489 (in mm, moved) 1.95 / - / 1.90 %, 15 better and 5 worse,
#: weight error 0.0433 -> 0.0423. A floor at MakeHuman's resolution measured worse there (seeds
#: 17450-17469, base, face mask, re-tessellated: 1.66 / 1.67 / 1.76 %; the re-tessellated ones
#: alone 0.04 better). Measured again with the reverse pairs' rule (REVERSE_WEIGHT, which holds
#: most of that slide now): seeds 18150-18164 subdivided, a floor of 10 / 3: 1.651 / 1.616 %, 14 of
#: 15 better with 3; 18150-18169, 3 / none: 1.828 / 1.823 %, p90 2.37 / 2.38 %.
STIFFNESS_FLOOR_FINE_EDGES = (0.03, 0.015)
#: The chin rule (rigging.features.lock_chin_turn) reads the midline's slope: on a coarser mesh
#: (edges at the face, IOD) its facets make the slope (seeds 17740-17769 decimated to 2k
#: triangles: 30 faces +0.28 % at the mean, the chin up to 82 % off), so it is not used there.
CHIN_TURN_MAX_EDGE_IOD = 0.065


def stiffness_floor(edge_iod: float) -> float:
    """The refinement's least stiffness for a target whose edges at the face are ``edge_iod`` (IOD)
    long (:data:`STIFFNESS_FLOOR_EDGES`, :data:`STIFFNESS_FLOOR_FINE_EDGES`): 0 (no floor) between
    the fine side's first edge length and the coarse side's."""
    e0, e1 = STIFFNESS_FLOOR_EDGES
    f0, f1 = STIFFNESS_FLOOR_FINE_EDGES
    if edge_iod > e0:
        return float(STIFFNESS_FLOOR_MAX ** min(1.0, (edge_iod - e0) / (e1 - e0)))
    if edge_iod < f0:
        return float(STIFFNESS_FLOOR_MAX ** min(1.0, (f0 - edge_iod) / (f0 - f1)))
    return 0.0


def _face_edge_iod(v: np.ndarray, f: np.ndarray, face_points: np.ndarray, iod: float) -> float:
    """Median length (over ``iod``) of the edges of the triangles with a corner in the box of
    ``face_points`` (the target's face, wherever the mesh goes on: a neck, a body)."""
    lo, hi = face_points.min(0), face_points.max(0)
    inb = ((v >= lo) & (v <= hi)).all(1)
    return median_edge_length(v, f[inb[f[:, 0]]]) / iod


#: Weight of the eye openings' rim anchors in the refinement (rigging.eyes; 0: off), as the
#: schedule's landmark weight.
EYE_ANCHOR_WEIGHT = 0.1

#: Whether the full method turns and scales the target along each reference axis after the
#: similarity frame (:func:`rigging.frame.fit_axis_scales`, its candidates ranked by
#: ``align_to_reference(axis_rank=True)``): faces narrower or longer than the reference (a
#: receding chin on a long lower face) were fitted by a similarity that compromised, and the
#: refinement could not stretch the rest (seeds 14052, 14139, 15249: 4-7 % FP error, the jaw 0.35
#: IOD off; now 1.0-2.7 %). Measured on fresh targets, 6 variants each: seeds 15000-15019, FP
#: median 1.93 -> 1.91 %, p90 3.02 -> 2.71 %, max 5.65 -> 4.11 %, weight error 0.0476 -> 0.0435,
#: deformation ratio 1.240 -> 1.218; 15240-15259: 2.17 -> 2.06 %, 3.59 -> 2.98 %, 7.00 -> 4.01 %,
#: 0.0555 -> 0.0489, 1.247 -> 1.224; lip bleed the same (+-2). The fit without the ranking and
#: with 20 iterations, on 720 more (15020-15039, 15200-15279): p90 3.06 -> 2.57, 2.95 -> 2.72,
#: 3.37 -> 3.09 %, weight error -0.002 to -0.004 on each set.
AXIS_SCALES = True
#: With the per-axis fit, the similarity's last ICP on all REF_SAMPLES (15 iterations) is skipped:
#: the per-axis fit, on the same samples, fits a rotation and the shift too, so it starts from the
#: best candidate's ICP on the 600-point subsample instead. Measured on 240 fresh targets (seeds
#: 15500-15539 x 6 variants each): mean FP error +0.001 and -0.005 %, the same p90 and max (+0.05,
#: +0.01 %), weight error +0.0002 and 0, lip bleed the same (106 and 99 -> 94); about 28 ms saved at
#: 12k. The report's ICP residual is then the per-axis fit's (the frame used).
FRAME_POLISH_WITH_AXES = False

#: Confidence below this adds a warning to the report.
LOW_CONFIDENCE = 0.5

METHODS = ("full", "paper")


class Cancelled(EasyrigError):
    """The caller's ``cancel()`` returned True."""


@dataclass
class RigResult:
    """``rig`` is in the target's frame and units, vertex order as given; ``report`` as DESIGN.md."""

    rig: Rig
    report: dict[str, Any]
    debug: dict[str, Any] = field(default_factory=dict)


class _RefCache:
    """Everything about the reference that does not depend on the target (computed once)."""

    def __init__(self, ref: Rig, depth_fn: DepthFn | None, image_size: tuple[int, int]) -> None:
        self.ref = ref
        self.iod = ref.iod
        v, f = ref.vertices, ref.faces
        self.template: FaceTemplate = make_template(v, f, ref.fp_positions, self.iod, depth_fn=depth_fn)
        d = np.linalg.norm(v[:, None, :] - ref.fp_positions[None], axis=2).min(1) / self.iod
        used = np.zeros(len(v), bool)
        used[f.ravel()] = True
        self.face_vertices = np.flatnonzero((d < FACE_RADIUS_IOD) & used)
        rng = np.random.default_rng(0)
        self.icp_vertices = np.sort(rng.choice(self.face_vertices, min(REF_SAMPLES, len(self.face_vertices)),
                                               replace=False))
        self.normals = vertex_normals(v, f)
        self.face_normals = face_normals(v, f)
        self.bounds = frontal_view_bounds(ref.fp_positions, self.iod)
        self.image_size = image_size
        self.depth = render_depth(v, f, self.bounds, image_size, depth_fn=depth_fn)
        self.pixels_per_iod = self.iod / self.depth.pixel_size
        self.descriptor_cache: dict = {}
        self.dense = ref.dense_weights()
        self._sphere = None
        #: How the next rig() call gets these data: "built" (here), "disk" (:meth:`restore`) or
        #: "memory" (once a call has used them).
        self.source = "built"

    @functools.cached_property
    def mouth_open(self) -> np.ndarray | None:
        """(n_ref, 3) displacement of the reference's vertices under MakeHuman's mouth-open unit at
        full strength, through the reference's own skinning (its FPs moved, the weights carrying
        them); None for a reference other than the built-in one."""
        from rigging.reference import expression_units, is_builtin, is_registration_template, load_reference

        if not (is_builtin(self.ref) or is_registration_template(self.ref)):
            return None
        names, units = expression_units()
        if MOUTH_OPEN_UNIT not in names:
            return None
        off = units[names.index(MOUTH_OPEN_UNIT)] * (self.iod / load_reference().iod)  # the units' face's IOD
        return self.dense[:, 1:] @ off

    @functools.cached_property
    def mouth_gaps(self) -> np.ndarray | None:
        """:func:`mouth_gap` of the reference opened by each of MOUTH_OPEN_STRENGTHS (increasing)."""
        if self.mouth_open is None:
            return None
        g = [mouth_gap(self.ref.vertices + a * self.mouth_open, self.ref.faces, self.ref.fp_positions, self.iod)
             for a in MOUTH_OPEN_STRENGTHS]
        return np.maximum.accumulate(np.asarray(g))

    @functools.cached_property
    def alternative_samples(self) -> tuple:
        """For the built-in reference's first registration rig: each later template's (name, its
        vertices at ``icp_vertices`` and their unit normals, IOD, whether it is of one ethnicity
        alone), for the face search (:func:`_alternatives`); () for any other reference. Stored
        with these data: a fresh process would otherwise read the six templates and compute their
        normals in its first call (22 ms at 12k on this machine, measured)."""
        if self.ref is not registration_rig(_shared_default_reference()):
            return ()
        icp = self.icp_vertices
        return tuple((name, t.vertices[icp], vertex_normals(t.vertices, t.faces)[icp], t.iod, is_ethnic_template(t))
                     for name in TEMPLATE_NAMES[1:] for t in [registration_template(name)])

    @functools.cached_property
    def locator(self) -> SurfaceLocator:
        """Closest points on the reference, exact (the benchmark's; rig() uses :attr:`projector`)."""
        return SurfaceLocator(self.ref.vertices, self.ref.faces)

    @functools.cached_property
    def patch(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The reference's face patch the refinement deforms: (vertices, local triangles, their
        indices in the reference's) (:func:`rigging.refine.face_submesh`), with the refinement's
        caches of it built (:func:`rigging.refine.patch_caches`, stored with these data)."""
        fv, ff, f_ids = face_submesh(self.ref.vertices, self.ref.faces, self.face_vertices)
        self.patch_caches = patch_caches(fv, ff)
        return fv, ff, f_ids

    @functools.cached_property
    def projector(self) -> dense_mod.ClosestProjector:
        """Closest points on the reference (the dense registration's projection)."""
        return dense_mod.closest_projector(self.ref.vertices, self.ref.faces)

    def warm(self) -> None:
        """Compute now what ``rig()`` would compute lazily from the reference alone: the lip line and
        eye openings, the face template at every search scale, the source side of every step of
        the default descriptor sequence, the closest-point index (so that the whole of it can be
        stored, :mod:`rigging.refcache`)."""
        _ = (self.line_offset, self.corner_offsets, self.chin_share, self.eye_rims, self.projector, self.patch,
             self.mouth_gaps, self.alternative_samples)
        scale_templates(self.template)
        source_steps(self.depth, self.pixels_per_iod, DEFAULT_SEQUENCE, self.descriptor_cache)

    def state(self) -> dict:
        """What :meth:`restore` needs (everything but the reference itself)."""
        skip = ("ref", "_sphere", "source", "locator", "dense")  # the last two are quicker to make again
        return {"rc": {k: v for k, v in self.__dict__.items() if k not in skip}}

    @classmethod
    def restore(cls, ref: Rig, state: dict) -> "_RefCache":
        c = cls.__new__(cls)
        c.__dict__.update(state["rc"])
        c.ref = ref
        c._sphere = None
        c.dense = ref.dense_weights()
        c.source = "disk"
        if "patch_caches" in c.__dict__:
            adopt_patch_caches(c.patch_caches)
        return c

    @functools.cached_property
    def line_offset(self) -> float | None:
        """The reference's own lip line height above its lip midline midpoint (IOD), or None."""
        return reference_line_offset(self.ref.vertices, self.ref.faces, self.ref.fp_positions, self.iod)

    @functools.cached_property
    def corner_offsets(self) -> dict:
        """The reference's own mouth corners minus those the corner rule finds on it
        (:func:`rigging.features.reference_corner_offsets`)."""
        return reference_corner_offsets(self.ref.vertices, self.ref.faces, self.ref.fp_positions, self.iod)

    @functools.cached_property
    def chin_share(self) -> float | None:
        """The reference's own chin drop over where its chin turns under
        (:func:`rigging.features.reference_chin_share`)."""
        return reference_chin_share(self.ref.vertices, self.ref.faces, self.ref.fp_positions, self.iod)

    @functools.cached_property
    def eye_rims(self) -> dict:
        """The reference's own eye openings (:func:`rigging.eyes.find_eye_rims`)."""
        return find_eye_rims(self.ref.vertices, self.ref.faces, self.ref.fp_positions, self.iod)

    @property
    def sphere(self) -> dense_mod.SphericalProjector:
        if self._sphere is None:
            self._sphere = dense_mod.SphericalProjector(self.ref.vertices, self.ref.faces, self.ref.head_position)
        return self._sphere


_CACHE: dict[tuple, _RefCache] = {}


_ALTERNATIVES: dict[int, tuple] = {}


def _alternatives(reference: Rig, rc: "_RefCache") -> tuple:
    """The registration templates after the first (:func:`rigging.reference.registration_templates`):
    their positions, normals and IOD of the first one's frame-fit samples (``rc.icp_vertices``: the
    same mesh; :attr:`_RefCache.alternative_samples`), and a callable giving its face template for
    the face search (made once, when first needed), for :func:`rigging.frame.align_to_reference`."""
    if rc.ref is not registration_rig(reference):
        return ()
    key = id(rc)
    if key not in _ALTERNATIVES:
        _ALTERNATIVES.clear()
        # The younger ones form a chain with their own face templates; the one-ethnicity ones are
        # compared each from the lead placement (rigging.frame._pick_template's ``siblings``).
        _ALTERNATIVES[key] = (rc, tuple(
            (pos, nrm, iod, None if sibling else functools.cache(functools.partial(_template_face, name)), sibling)
            for name, pos, nrm, iod, sibling in rc.alternative_samples))
    return _ALTERNATIVES[key][1]


def _template_face(name: str) -> FaceTemplate:
    """The face template (:func:`rigging.frame.make_template`) of the registration template ``name``."""
    t = registration_template(name)
    return make_template(t.vertices, t.faces, t.fp_positions, t.iod)


def _ref_cache(ref: Rig, depth_fn, image_size) -> _RefCache:
    """The reference's :class:`_RefCache`: kept per process, and on disk between processes for the
    built-in CPU rasteriser (:mod:`rigging.refcache`; a GPU ``depth_fn`` builds it each process)."""
    key = (id(ref), id(depth_fn), tuple(image_size))
    c = _CACHE.get(key)
    if c is None or c.ref is not ref:
        if len(_CACHE) > 12:  # the templates of two methods and a few other references
            _CACHE.clear()
        c = _CACHE[key] = (_disk_ref_cache(ref, tuple(image_size)) if depth_fn is None
                           else _RefCache(ref, depth_fn, tuple(image_size)))
    return c


def _disk_ref_cache(ref: Rig, image_size: tuple[int, int]) -> _RefCache:
    """The :class:`_RefCache` read from disk, or built (everything computed now) and stored; with
    the disk cache off, built as it goes."""
    key = None
    if refcache.cache_dir() is not None:
        try:
            key = refcache.cache_key((ref.vertices, ref.faces, ref.fp_positions, ref.joints, ref.weights,
                                      np.asarray(ref.head_position, dtype=np.float64)), image_size)
            state = refcache.load(key)
        except Exception as exc:  # noqa: BLE001 - rigging's source unreadable: no disk cache
            log.info("reference cache unavailable (%s)", exc)
            key, state = None, None
        if state is not None:
            try:
                return _RefCache.restore(ref, state)
            except Exception as exc:  # noqa: BLE001 - a stale layout: build it again
                log.info("reference cache unusable (%s); building it again", exc)
    c = _RefCache(ref, None, image_size)
    if key is not None:
        c.warm()
        refcache.save(key, c.state())
    return c


def prepare_reference(reference: Rig | None = None) -> dict[str, str]:
    """Get the reference's data for both methods now (built and stored on disk, or read from it,
    :mod:`rigging.refcache`), so that the first ``rig()`` of a later process finds them: method ->
    how ("built", "disk" or "memory")."""
    templates = registration_templates(reference or _shared_default_reference())
    out = {}
    for method, size in (("full", IMAGE_SIZE), ("paper", PAPER_IMAGE_SIZE)):
        # The paper method registers against the first template only.
        for i, ref in enumerate(templates if method == "full" else templates[:1]):
            c = _ref_cache(ref, None, size)
            name = method if not i else f"{method} ({ref.extras.get('registration_template', i)})"
            out[name], c.source = c.source, "memory"
    return out


def default_reference() -> Rig:
    """The built-in reference rig (:mod:`rigging.reference`)."""
    from rigging.reference import load_reference

    return load_reference()


@functools.lru_cache(maxsize=1)
def _shared_default_reference() -> Rig:
    """One default reference per process, so that its :class:`_RefCache` is built once: ``rig()``
    only reads the reference (:func:`default_reference` hands out a fresh copy per call)."""
    return default_reference()


def _validate(target) -> tuple[np.ndarray, np.ndarray, str]:
    v = getattr(target, "vertices", None)
    f = getattr(target, "faces", None)
    src = getattr(target, "path", None) or "<mesh>"
    if v is None or f is None:
        raise EasyrigError(f"{src}: rig() expects a Mesh with vertices and faces; got {type(target).__name__}")
    v = np.asarray(v, dtype=np.float64)
    f = np.asarray(f, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise EasyrigError(f"{src}: expected vertices (n, 3) and triangles (m, 3); got {v.shape} and {f.shape}")
    if len(f) < 20 or len(v) < 30:
        raise EasyrigError(f"{src}: {len(f)} triangles is too few for a face; give a mesh of at least a few hundred")
    if not np.isfinite(v).all():
        raise EasyrigError(f"{src}: vertex coordinates contain NaN or infinity; clean the mesh")
    if f.min() < 0 or f.max() >= len(v):
        raise EasyrigError(f"{src}: face indices out of range [0, {len(v)}); the mesh is corrupt")
    ext = np.ptp(v[used_vertices(f, len(v))], axis=0)
    if np.sort(ext)[1] <= 0:
        raise EasyrigError(f"{src}: the mesh is flat (extent {ext.tolist()}); a face needs depth")
    return v, f, src


def _parts(target, v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(face part label (m,), skin flag per part)."""
    if hasattr(target, "parts") and f is getattr(target, "faces", None):
        labels = np.asarray(target.parts(), dtype=np.int64)
    else:
        labels = face_components(f, len(v))
    area = np.bincount(labels, weights=face_areas(v, f), minlength=labels.max() + 1)
    skin = area >= SKIN_AREA_SHARE * area.max()
    return labels, skin


#: Boundary loops of the target's skin shorter than this (IOD, in the reference frame) are holes
#: closed for the analysis (rigging.geometry.close_loops): a scan's lost triangles. Left open,
#: each is a border to the refinement (pairs on a border are dropped: with 5 % of the triangles
#: lost, a third of the vertices were on one) and a deep pit in the depth images (a crease to the
#: lip line's tracing). On 16 fresh faces with 5 % of their triangles lost (seeds 15800-15815) the
#: loops measured 0.16 IOD at the median, 0.45 at the 90th percentile, 0.7-0.95 at the 99th;
#: an eye's or the mouth's opening, where a mesh has them, is over 0.7 (the eye's width is about
#: half the IOD); the neck's cut and a mask's border are several IOD.
HOLE_FILL_PERIMETER_IOD = 0.5
#: ... and those of at most this many edges whatever their length (before the frame: a lost triangle,
#: or two or three side by side, the 3-, 4- and 5-edge loops of nearly all of them there; an eye's or
#: the mouth's opening has more edges on any mesh of a thousand triangles or more).
HOLE_FILL_EDGES = 5


#: The full method's dense projection: a vertex whose closest point on the reference faces away
#: from it (normals' cosine under :data:`DENSE_COMPAT_COS`: across closed lips, the other lip) takes
#: the normal-compatible match on the refined reference instead
#: (:func:`rigging.dense.compatible_match`). Where the lips touch, the lower lip's top was matched
#: to the upper lip's underside and took its weights (nostrils included). Measured on 120 fresh
#: targets (seeds 9200-9219 x 6, re-matching every vertex): weight error 0.0539 -> 0.0535,
#: deformation ratio 1.313 -> 1.300 (mouth open 1.18 -> 1.16); re-matching only the vertices facing
#: away is as good on the faces checked and costs 0.7 s instead of 2.4 s at 200k triangles.
DENSE_COMPAT = True
DENSE_COMPAT_COS = 0.3


def _winds_inward(v: np.ndarray, f: np.ndarray) -> bool:
    """Whether the surface ``(v, f)`` winds inward: the volume its triangles sweep from its
    area-weighted centroid is negative. A head, closed or open at the neck, and a face mask (which
    curves back at its sides) sweep a positive one with their normals outward."""
    if len(f) == 0:
        return False
    a, b, c = (np.take(v, np.ascontiguousarray(f[:, k]), axis=0) for k in range(3))
    area = 0.5 * np.linalg.norm(cross3(b - a, c - a), axis=1)
    if area.sum() <= 0:
        return False
    o = ((a + b + c) / 3 * area[:, None]).sum(0) / area.sum()
    return float(np.einsum("ij,ij->i", a - o, cross3(b - o, c - o)).sum()) < 0


#: A target whose mouth is open (a scan, a sculpt, a face caught mid-word): the refinement starts
#: from the reference with its mouth opened as much, by MakeHuman's mouth-open unit through the
#: reference's own skinning (:func:`_mouth_opening`); the FPs and weights are carried through the
#: reference's triangles as for a closed mouth. Fresh faces with the unit at full strength (seeds
#: 16050-16057, 16060-16067): FP error 9.66 -> 1.52 % and 10.02 -> 1.64 % at the median (lower lip
#: FPs 40 % IOD off before, jaw 30-44 %), weight error 0.116 -> 0.049 and 0.044, lip bleed 152 -> 0
#: and 132 -> 0; at half strength 5.4 -> 1.5 %.
MOUTH_OPEN_UNIT = "mouth-open"
#: The opening is read from the midline profile below the upper lip: the height of the run that
#: lies MOUTH_GAP_DEPTH_IOD behind the upper lip's front (the mouth's inside, or no surface at
#: all), starting within MOUTH_GAP_START_IOD of it, against the same height on the reference opened
#: by each of MOUTH_OPEN_STRENGTHS (0.004, 0.084, 0.161, 0.234, 0.312 IOD at 0, 0.25, ... 1); an
#: opening under MOUTH_GAP_MIN_IOD is a closed mouth (the reference's slit reads 0.004, closed
#: generated faces 0-0.007; a fifth of the unit 0.05-0.06).
MOUTH_GAP_DEPTH_IOD = 0.3
MOUTH_GAP_START_IOD = 0.25
MOUTH_GAP_SIDE_IOD = 0.12
MOUTH_GAP_MIN_IOD = 0.03
#: ... or under this many of the mesh's median edges, if more (a 2k decimation's slit, its edges
#: 0.11 IOD long, read up to 0.045 on 240 fresh closed mouths, and 0.057 on one of the bench's,
#: seed12016, which 0.5 edges took for a fifth of the unit: 1.8 -> 2.5 % FP error).
MOUTH_GAP_MIN_EDGES = 0.75
MOUTH_OPEN_STRENGTHS = tuple(np.round(np.linspace(0.0, 1.25, 11), 3))
#: A midline opening at least this tall (IOD; three times a coarse mesh's notch) is the mouth's
#: opening even where the columns beside it read less: a 2k decimation bridges an open mouth's
#: sides with long triangles (seed20006/decimated_2k with the unit at full strength: 0.38 IOD at
#: the midline, none at +-0.12; read closed, FP error 11.9 %). Only where the lower lip closes the
#: run below (the surface back within MOUTH_GAP_DEPTH_IOD of the upper lip's front): a
#: 1-year-old's chin recedes further than that behind its upper lip (seed19324, closed: the
#: midline alone read 1.1 of the unit, FP error 3.8-4.4 -> 13 %). On 60 fresh open mouths (seeds
#: 20000-20014 x base, face mask, decimated, bust; the unit at 0.3, 0.6 or 1): FP error 1.74 /
#: 4.51 / 11.9 -> 1.77 / 3.62 / 10.6 % (median / p90 / max), read closed 7 -> 4 (all decimated;
#: those fixed 8.2-11.9 -> 2.3-3.7 %; the unremeshed ones read a little more open, 0-0.25 %
#: worse); 60 open 1-year-olds (20015-20029): 4.57 / 14.2 / 19.7 -> 3.04 / 14.0 / 19.7 %. Closed
#: mouths the same to the bit (the bench's 240 adult and 120 1-year-old targets, 1-year-olds
#: 19300-19329 x 4 and 19800-19849 x 3).
MOUTH_GAP_MID_ALONE_IOD = 0.15
#: ... and only an opening wider than a notch: one of the columns this far (IOD) to either side of
#: the midline reads at least MOUTH_GAP_MID_ALONE_NEAR_SHARE of it. A closed mouth decimated to 2k
#: showed the mouth's inside through a notch in its lower lip a column wide (seed20125/decimated_2k:
#: 0.21 IOD at the midline, 0.01 and 0 at +-0.02 IOD; read 0.64 of the unit, FP error 1.30 ->
#: 5.29 %; seed20058's, 0.10, under the bar). The open mouths that the rule above reads alone
#: (adults' seeds 20002, 20006, 20012, 20020 decimated, a 1-year-old's bust 20024) read 0.68-1.1
#: of their midline's at both +-0.04 IOD; two 1-year-olds' decimated ones, their opening off the
#: nose tip's x, 0.35 and 0.45 on one side, 0.96 and 1.0 on the other (seeds 20017, 20029).
MOUTH_GAP_MID_ALONE_NEAR_IOD = 0.04
MOUTH_GAP_MID_ALONE_NEAR_SHARE = 0.5
#: A 2k decimation may bridge an open mouth at the midline and at +-MOUTH_GAP_SIDE_IOD alike
#: (seeds 20003 and 20009 with the unit at full strength: read closed, 10.7 %) and leave it open
#: between, and a 1-year-old's small mouth may open between them alone (seed20021 at 0.3: 14 %):
#: the opening is also read on this many columns evenly over the same width, as the
#: MOUTH_GAP_RANK-th tallest that the lower lip closes below (a closed mouth's notch opens one
#: column), where that reads more (0: off; where it is read: MOUTH_GAP_COARSE_EDGE_IOD). On the
#: open mouths of seeds 20000-20029 (x decimated, base, face mask, bust; the unit at 0.3, 0.6 or
#: 1): adults 1.72 / 3.67 / 10.71 -> 1.72 / 3.52 / 6.96 % (16 changed, all decimated; read closed
#: 8 -> 4), 1-year-olds (20015-20029) 3.05 / 13.99 / 19.79 -> 2.91 / 10.62 / 19.79 % (8 changed, 7
#: better, none worse; read closed 10 -> 4); with MOUTH_GAP_COARSE_MIN_IOD the decimated adults
#: 2.90 / 5.67 / 10.71 -> 2.56 / 4.25 / 6.96 % (read closed 8 -> 6), held out (20200-20219)
#: 2.93 / 5.91 / 10.83 -> 2.63 / 5.91 / 10.83 %. On closed mouths the rank read at most 0.028 IOD
#: where the bar was 0.036 (240 adult targets, seeds 20050-20109 x decimated, re-tessellated, base,
#: face mask) and 0.021 against 0.037 (80 1-year-olds, 20140-20159): the 120 decimated and
#: re-tessellated adults rigged the same to the bit.
MOUTH_GAP_COLUMNS = 13
MOUTH_GAP_RANK = 3
#: ... read on a mesh this coarse (median edge, IOD; 2k decimations 0.105-0.12, the speed bench's
#: 12k face 0.048), and on a finer one only where the three columns read it closed though one of
#: them opens (MOUTH_GAP_MIN_IOD): a closed mouth there costs nothing more, and one the three read
#: open reads as it did (read on all, the rank read the held-out unremeshed open mouths of seeds
#: 20200-20219 a little more open than the three, and a little worse: +0.03 % on average).
MOUTH_GAP_COARSE_EDGE_IOD = 0.08
#: ... and on such a mesh only an opening this tall (IOD; MOUTH_GAP_MID_ALONE_IOD's bar): a closed
#: mouth decimated to 2k showed its inside through a notch three columns wide and 0.10-0.12 IOD
#: tall (seed20262: read 0.35 of the unit, FP error 2.45 -> 3.95 %). The weakly open decimated
#: mouths (the unit at 0.3-0.6, their rank 0.09-0.14) are read by the three columns alone again.
MOUTH_GAP_COARSE_MIN_IOD = 0.15
#: ... nor where the columns open that tall (MOUTH_GAP_COARSE_MIN_IOD) are one run of at most this
#: many, side by side (0: off), unless the rank is MOUTH_GAP_NOTCH_TALL_IOD or more: a notch in a
#: decimated closed mouth. seed20407's 90-year-old face decimated to 2k showed its inside at three
#: columns left of the midline, 0.16-0.18 IOD tall, and rigged as 0.48 of the unit (FP error 6.28 %,
#: its lower lip 25 % IOD low). The bridged open mouths the rank is read for open at columns apart
#: (seed20003: 0.40 at two, 0.34 at a third 0.14 IOD away) or wider.
MOUTH_GAP_NOTCH_COLUMNS = 3
MOUTH_GAP_NOTCH_TALL_IOD = 0.25
#: ... and a column whose opening runs on to the profile's end (0.9 IOD) without the lower lip
#: closing it counts as well when it is this tall (IOD; 0: never); where the midline's does, the
#: rank is read on any mesh. A 1-year-old's mouth wide open (the unit at full strength) drops its
#: lower lip out of the profile's reach: decimated, its three columns bridged, seeds 20015, 20021
#: and 20024 read closed (22.9, 14.7, 19.5 %), and unremeshed, the three read 0.1-0.2 of a 0.7 IOD
#: opening (seeds 20018, 20027: 8.6-11 %). On the open mouths of seeds 20015-20029 at 1 year (the
#: unit at 0.3, 0.6 or 1): decimated 3.70 / 17.59 / 22.93 -> 3.17 / 6.55 / 9.87 %, unremeshed and
#: re-tessellated (45 + 15) 3.09 / 11.15 / 20.45 -> 2.90 / 4.85 / 8.37 % (seed20015's decimated
#: one 22.9 -> 6.6 %, 3.9 before the 1-year-old template's own opening curve was read so too); the
#: adults' open mouths (20200-20219 x decimated, base, face mask, re-tessellated) the same to 0.15 %.
MOUTH_GAP_OPEN_END_IOD = 0.5
#: Whether the mouth's and jaw's feature locks (rigging.features) run on an open mouth: they trace
#: a closed mouth's lip line (off: 8 fresh faces with the unit at full strength, FP error median
#: 1.86 -> 1.65 %, max 7.88 -> 3.10 %: the traced line put the corners 17-21 % IOD off).
MOUTH_OPEN_LOCKS = False


def mouth_gap(vertices: np.ndarray, faces: np.ndarray, fp: np.ndarray, iod: float,
              edge_iod: float | None = None) -> float:
    """How far the mouth is open (IOD), in the reference frame with the reference's FPs ``fp``: on
    the midline profile below the upper lip and on two beside it (MOUTH_GAP_SIDE_IOD to either
    side), the height of the run lying MOUTH_GAP_DEPTH_IOD behind the upper lip's front (or with no
    surface) that starts within MOUTH_GAP_START_IOD of it; the median of the three (a coarse
    mesh's notch in the slit opens one column, an open mouth all three), or the midline's alone
    (MOUTH_GAP_MID_ALONE_IOD, MOUTH_GAP_MID_ALONE_NEAR_IOD), or what MOUTH_GAP_COLUMNS read across
    the mouth where that is more (where the mesh's median edge, ``edge_iod``, is
    MOUTH_GAP_COARSE_EDGE_IOD or longer, or where the three read it closed though one opens, or
    where the midline's run reaches the profile's end: MOUTH_GAP_OPEN_END_IOD), a notch aside
    (MOUTH_GAP_NOTCH_COLUMNS)."""
    from rigging.features import PIXEL_IOD, vertical_profile

    top = fp[fp_index("lip_upper_mid"), 1] + 0.03 * iod
    head = max(1, int(0.06 / PIXEL_IOD))
    x0 = fp[fp_index("nose_tip"), 0]
    # the triangles near the three columns, once (vertical_profile selects again among them)
    v = vertices
    near = ((np.abs(v[:, 0] - x0) < (MOUTH_GAP_SIDE_IOD + 0.06) * iod) & (v[:, 1] < top + 0.06 * iod)
            & (v[:, 1] > top - 0.96 * iod))
    faces = faces_touching(near, faces)

    def column(dx: float) -> tuple[float, bool]:
        """(the opening's height at x0 + dx IOD, whether surface closes it below)"""
        return opening(vertical_profile(vertices, faces, x0 + dx * iod, top, top - 0.9 * iod, iod)
                       if len(faces) else None)

    def opening(z: np.ndarray | None) -> tuple[float, bool]:
        if z is None or not np.isfinite(z[:head]).any():
            return 0.0, False
        front = np.nanmax(z[:head])
        with np.errstate(invalid="ignore"):
            deep = ~(z > front - MOUTH_GAP_DEPTH_IOD * iod)  # NaN (no surface) counts as deep
        idx = np.flatnonzero(deep)
        if len(idx) == 0 or idx[0] * PIXEL_IOD > MOUTH_GAP_START_IOD:
            return 0.0, False
        ends = np.flatnonzero(~deep[idx[0]:])
        return (int(ends[0]) if len(ends) else len(z) - idx[0]) * PIXEL_IOD, bool(len(ends))

    cols = [column(dx) for dx in (-MOUTH_GAP_SIDE_IOD, 0.0, MOUTH_GAP_SIDE_IOD)]
    gaps = [g for g, _ in cols]
    mid, closed = cols[1]
    gap = float(np.median(gaps))
    if MOUTH_GAP_MID_ALONE_IOD and mid >= MOUTH_GAP_MID_ALONE_IOD and closed:
        # an opening at the midline far wider than a notch (MOUTH_GAP_MID_ALONE_IOD), and as wide as
        # a mouth's where the columns beside it read less: open next to the midline too
        # (MOUTH_GAP_MID_ALONE_NEAR_IOD)
        d = MOUTH_GAP_MID_ALONE_NEAR_IOD
        if (not d or mid <= gap
                or max(column(-d)[0], column(d)[0]) >= MOUTH_GAP_MID_ALONE_NEAR_SHARE * mid):
            gap = float(mid)
    coarse = edge_iod is not None and edge_iod >= MOUTH_GAP_COARSE_EDGE_IOD
    read_closed = gap < _closed_bar(edge_iod or 0.0) and max(gaps) >= MOUTH_GAP_MIN_IOD
    open_end = bool(MOUTH_GAP_OPEN_END_IOD) and not closed and mid >= MOUTH_GAP_OPEN_END_IOD
    if MOUTH_GAP_COLUMNS > 3 and (coarse or read_closed or open_end):
        # Across the mouth's middle (MOUTH_GAP_COLUMNS, the three among them): the
        # MOUTH_GAP_RANK-th tallest opening that the lower lip closes below (or that runs on out of
        # its reach, MOUTH_GAP_OPEN_END_IOD).
        n = MOUTH_GAP_COLUMNS
        read = {0: cols[0], (n - 1) // 2: cols[1], n - 1: cols[2]}  # the three, read already (n odd)
        across = [read[i] if i in read else column(-MOUTH_GAP_SIDE_IOD + 2 * MOUTH_GAP_SIDE_IOD * i / (n - 1))
                  for i in range(n)]
        reads = np.array([g if c or (MOUTH_GAP_OPEN_END_IOD and g >= MOUTH_GAP_OPEN_END_IOD) else 0.0
                          for g, c in across])
        rank = float(np.sort(reads)[-MOUTH_GAP_RANK])
        if coarse and MOUTH_GAP_NOTCH_COLUMNS and rank < MOUTH_GAP_NOTCH_TALL_IOD:
            # a notch: the columns open that tall are one run of at most MOUTH_GAP_NOTCH_COLUMNS
            at = np.flatnonzero(reads >= min(rank, MOUTH_GAP_COARSE_MIN_IOD))
            if len(at) and at[-1] - at[0] + 1 == len(at) <= MOUTH_GAP_NOTCH_COLUMNS:
                rank = 0.0
        if not coarse or rank >= MOUTH_GAP_COARSE_MIN_IOD:
            gap = max(gap, rank)
    return gap


def _closed_bar(edge_iod: float) -> float:
    """The opening (IOD) under which a mouth reads closed on a mesh of median edge ``edge_iod``
    (MOUTH_GAP_MIN_IOD, MOUTH_GAP_MIN_EDGES)."""
    return max(MOUTH_GAP_MIN_IOD, MOUTH_GAP_MIN_EDGES * edge_iod)


def _mouth_opening(rc: "_RefCache", v: np.ndarray, f: np.ndarray, iod: float) -> float:
    """The share of the mouth-open unit whose opening (:func:`mouth_gap`) matches the target's
    (in the reference frame), interpolated; 0 for a closed mouth or a reference without the unit."""
    if rc.mouth_open is None:
        return 0.0
    edge = median_edge_length(v, f) / iod
    g = mouth_gap(v, f, rc.ref.fp_positions, iod, edge_iod=edge)
    if g < _closed_bar(edge):
        return 0.0
    return float(np.interp(g, rc.mouth_gaps, MOUTH_OPEN_STRENGTHS))  # the curve built when first needed


def _anchor_shares(n_fp: int, n_eye: int, eye_ratio: float) -> np.ndarray:
    """Anchor weights for :func:`mesh_nicp` (which divides the schedule's weight by the anchor
    count) so that the FP anchors together weigh what they would alone and the eye anchors together
    ``eye_ratio`` times that."""
    n = n_fp + n_eye
    return np.r_[np.full(n_fp, n / max(n_fp, 1)), np.full(n_eye, eye_ratio * n / max(n_eye, 1))]


def _refined_warps(fv: np.ndarray, ff: np.ndarray, xdef: np.ndarray, iod: float) -> tuple[MeshWarp, "_InverseWarp"]:
    """(reference -> target, target -> reference) warps of the reference face mesh ``(fv, ff)``
    refined to ``xdef``; the inverse falls back to a smooth warp off the mesh."""
    return MeshWarp(fv, ff, xdef, cache=True), _InverseWarp(fv, ff, xdef, iod)


class _InverseWarp:
    """Target -> reference by the refined patch (a :class:`MeshWarp` with a smooth fallback), built
    when first called: a rig that re-anchors replaces its first refinement's before using it (a
    locator and a Gaussian RBF fit saved, about 10 ms at 12k)."""

    def __init__(self, fv: np.ndarray, ff: np.ndarray, xdef: np.ndarray, iod: float) -> None:
        self._args = (fv, ff, xdef, iod)
        self._warp: MeshWarp | None = None

    def __call__(self, p: np.ndarray) -> np.ndarray:
        if self._warp is None:
            fv, ff, xdef, iod = self._args
            self._warp = MeshWarp(xdef, ff, fv)
            self._warp.fallback = smooth_warp(xdef, fv, iod)
        return self._warp(p)


#: Where the whole mouth followed its lip line (rigging.features: the registration missed it by
#: more than a lip height), the refinement's mesh so far is moved with it before the anchored rounds
#: (:func:`_patch_with_mouth_shift`): anchored by the mouth's FPs alone, the skin between the nose
#: and the lips stayed where the first rounds had put it, squeezed (seed20087: its philtrum's
#: vertices took the nose's weights, weight error 0.084 -> 0.038, its deformation ratio 1.33 ->
#: 1.07). It runs on about one face in twenty. Against the code before: the bench's 240 adult
#: targets 12 changed (weight error 0.0339 -> 0.0336, deformation 1.0456 -> 1.0436, FP error
#: median the same); fresh adults (20050-20089 x 6) weight error 0.0365 -> 0.0350, the changed
#: FP errors 24 better, 2 worse (seed20081/base 1.55 -> 1.74 %); the bench's 1-year-olds weight
#: error 0.0595 -> 0.0584, deformation 1.100 -> 1.087, 8 of 12 changed a little worse in FP error
#: (seed12019's nostrils 0.4 -> 1.3 %, from the nostrils' height as the top of the fade, 3.7 % from
#: the nose tip's).
MOUTH_SHIFT_CARRIES_PATCH = True


def _patch_with_mouth_shift(x: np.ndarray, fp: np.ndarray, shift: float, iod: float) -> np.ndarray:
    """``x`` (the refinement's mesh on the target, reference frame) moved by ``shift`` in y over
    the mouth and what lies below it: fully from the upper lip's midpoint (``fp``: the FPs before
    the shift) down, fading to nothing at the nostrils' height, and sideways from 0.1 IOD beyond
    the mouth corners to 0.5 IOD beyond them."""
    ny = 0.5 * (fp[fp_index("nostril_l"), 1] + fp[fp_index("nostril_r"), 1])
    uy = fp[fp_index("lip_upper_mid"), 1]
    cl, cr = fp[fp_index("mouth_corner_l")], fp[fp_index("mouth_corner_r")]
    cx, half = 0.5 * (cl[0] + cr[0]), 0.5 * abs(cl[0] - cr[0])
    wy = np.clip((ny - x[:, 1]) / max(ny - uy, 1e-3 * iod), 0.0, 1.0)
    wx = np.clip(1.0 - (np.abs(x[:, 0] - cx) - half - 0.1 * iod) / (0.4 * iod), 0.0, 1.0)
    out = x.copy()
    out[:, 1] += wy * wx * shift
    return out


def rig(target, reference: Rig | None = None, *, method: str = "full",
        progress: Callable[[str, float], None] | None = None, cancel: Callable[[], bool] | None = None,
        depth_fn: DepthFn | None = None, debug_dir=None, image_size: tuple[int, int] | None = None,
        sequence: Sequence[DescriptorStep] = DEFAULT_SEQUENCE, projection: str | None = None,
        force: bool = False) -> RigResult:
    """Rig ``target`` by transfer from ``reference`` (default: the built-in rig).

    Parameters
    ----------
    target : rigging.mesh.Mesh
        Any human face mesh: any position, units, up to about 20 degrees off frontal, holes, several
        parts, face-only or whole head.
    reference : Rig, optional
    method : {'full', 'paper'}
    progress : callable(stage: str, fraction: float), optional
    cancel : callable() -> bool, optional
        Polled between stages; True raises :class:`Cancelled`.
    depth_fn : callable, optional
        A depth rasteriser with :func:`rigging.depth.rasterize_depth`'s signature (GPU).
    debug_dir : path, optional
        Writes the figures of :mod:`rigging.debugviz` there.
    image_size : (H, W), optional
        The registration depth images' size (default :data:`IMAGE_SIZE`, or
        :data:`PAPER_IMAGE_SIZE` for ``method='paper'``).
    sequence : list of DescriptorStep
        The descriptor sequence (paper 5.1.2); add a step to add a descriptor.
    projection : {'spherical', 'closest'}, optional
        Dense projection; default spherical for ``paper``, closest for ``full``.
    force : bool
        Rig a mesh that does not look like a face (:func:`_no_face_reasons`) with a warning instead
        of raising :class:`EasyrigError`.

    Returns
    -------
    RigResult
    """
    if method not in METHODS:
        raise EasyrigError(f"unknown method {method!r}; use one of {', '.join(METHODS)}")
    paper = method == "paper"
    projection = projection or ("spherical" if paper else "closest")
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    warnings: list[str] = []
    stage_t = [time.perf_counter()]
    weights_of_stage = {"frame": 0.15, "depth": 0.25, "landmarks": 0.45, "refine": 0.65, "fps": 0.7,
                        "dense": 0.85, "weights": 1.0}

    def done(stage: str) -> None:
        now = time.perf_counter()
        timings[stage] = round(now - stage_t[0], 4)
        stage_t[0] = now
        if progress is not None:
            progress(stage, weights_of_stage.get(stage, 1.0))
        if cancel is not None and cancel():
            raise Cancelled("rigging cancelled")

    v_in, f_in, src_name = _validate(target)
    # The built-in reference is registered as MakeHuman's default human (same FPs and weights), or
    # as the same human at a younger age where the target fits that better (the frame search picks).
    given = reference or _shared_default_reference()
    ref = registration_rig(given)
    if image_size is None:
        image_size = PAPER_IMAGE_SIZE if paper else IMAGE_SIZE
    rc = _ref_cache(ref, depth_fn, image_size)
    # How this call got the reference's data: "built" (and stored), "disk" or "memory" (an earlier call).
    cache_from, rc.source = rc.source, "memory"
    iod = rc.iod
    if progress is not None:
        progress("frame", 0.0)

    # --- frame -------------------------------------------------------------------------------
    # Beyond the paper: the analysis sees a mesh split at its seams (or a triangle soup) whole, its
    # copies of a position welded into one vertex (weld_map); the rig keeps every vertex, each copy
    # weighted as the vertex it was welded into.
    weld = weld_map(v_in)
    f_an = f_in if weld is None else weld[f_in]
    labels, skin_part = _parts(target, v_in, f_an)
    skin_faces_mask = skin_part[labels]
    if weld is not None:  # triangles that welding collapsed (no area) are no skin
        skin_faces_mask &= (f_an[:, 0] != f_an[:, 1]) & (f_an[:, 1] != f_an[:, 2]) & (f_an[:, 2] != f_an[:, 0])
    fs = f_an[skin_faces_mask]
    # Beyond the paper: a mixed winding (some triangles wound against their neighbours) made
    # consistent for the analysis, every normal test below assuming it; the rig keeps it as given.
    fs, n_turned = orient_consistently(fs) if not paper else (fs, 0)
    inward = _winds_inward(v_in, fs)
    if inward:
        # Normals into the head (an exporter's clockwise winding): every normal test below would
        # reject the right pairs, so the skin is registered turned outward; the rig keeps the
        # triangles as given.
        fs = fs[:, ::-1]
    if n_turned:
        n_against = len(fs) - n_turned if inward else n_turned
        warnings.append(f"{n_against} of the mesh's {len(fs)} skin triangles are wound against their neighbours "
                        "(their normals point into the head); they were turned for rigging and are written as given")
    elif inward:
        warnings.append("the mesh's triangles wind inward (their normals point into the head); they were "
                        "turned outward for rigging and are written as given")
    # Beyond the paper: a scan's small holes (lost triangles) closed for the analysis; the rig keeps
    # the triangles as given (HOLE_FILL_PERIMETER_IOD says why). Loops of up to HOLE_FILL_EDGES edges
    # before the frame (whose template match and fit they disturb too), the others shorter than
    # HOLE_FILL_PERIMETER_IOD once the frame gives lengths in IOD.
    n_skin = len(fs)
    loops = boundary_loops(fs) if not paper else []
    first = [lp for lp in loops if len(lp) <= HOLE_FILL_EDGES]
    if first:
        fs = np.vstack([fs, close_loops(first)])
    vn_in = vertex_normals(v_in, fs)
    axis_fit = not paper and AXIS_SCALES
    try:
        sim, finfo = align_to_reference(ref.vertices[rc.icp_vertices], rc.template, v_in, fs, depth_fn=depth_fn,
                                        with_rotation=not paper, ref_normals=rc.normals[rc.icp_vertices],
                                        axis_rank=axis_fit, normals=vn_in,
                                        polish_iterations=0 if axis_fit and not FRAME_POLISH_WITH_AXES else 15,
                                        alternatives=() if paper else functools.partial(_alternatives, given, rc))
    except ValueError as exc:
        raise EasyrigError(f"{src_name}: could not find a face in the mesh ({exc})") from None
    if finfo["template"]:
        ref = registration_template(TEMPLATE_NAMES[finfo["template"]])  # only the built-in has others
        rc = _ref_cache(ref, depth_fn, image_size)
        rc.source = "memory"
        iod = rc.iod
    if finfo["rotation_deg"] > 25:
        warnings.append(f"the face was turned {finfo['rotation_deg']:.0f} degrees from +Z; it was rotated to "
                        "frontal, check the result (easyrig expects the face to look toward +Z)")
    frame = sim
    axis_scales = np.ones(3)
    if axis_fit:
        # Beyond the paper: the face's own proportions (rigging.frame.fit_axis_scales).
        vs = sim(v_in)
        used_f = used_vertices(fs, len(v_in))
        # The normals turned with the similarity (its scale is uniform).
        turn, axis_scales, shift, axis_res = fit_axis_scales(ref.vertices[rc.icp_vertices], rc.normals[rc.icp_vertices],
                                                             vs[used_f], vn_in[used_f] @ sim.rotation.T,
                                                             starts=AXIS_STARTS)
        sim = Similarity(sim.scale, turn @ sim.rotation, turn @ sim.translation)
        frame = ScaledFrame(sim, axis_scales, shift)
        if np.isfinite(axis_res) and not FRAME_POLISH_WITH_AXES:
            finfo["residual_iod"] = axis_res / rc.template.iod  # the frame used, on all REF_SAMPLES
    v = frame(v_in)  # target in the reference frame
    later = [lp for lp in loops if len(lp) > HOLE_FILL_EDGES and loop_perimeter(v, lp) < HOLE_FILL_PERIMETER_IOD * iod]
    if later:
        fs = np.vstack([fs, close_loops(later)])
    n_holes = len(first) + len(later)
    done("frame")

    # --- depth images -----------------------------------------------------------------------
    tdepth = render_depth(v, fs, rc.bounds, image_size, depth_fn=depth_fn)
    if tdepth.mask.mean() < 0.2:
        warnings.append("the face covers little of the registration image; is this a face?")
    done("depth")

    # --- landmarks ---------------------------------------------------------------------------
    lm = find_landmarks(rc.depth, tdepth, pixels_per_iod=rc.pixels_per_iod, sequence=sequence,
                        src_cache=rc.descriptor_cache, robust=not paper, keep_records=debug_dir is not None,
                        cancel=cancel)
    n_land = len(lm.src)
    if finfo["ncc"] < NO_FACE_NCC and NO_FACE_SECOND_LOOK:
        # The search's NCC is the default template's, at a placement of the search's grid: a second
        # look at the placement found, with the template fitted (NO_FACE_SECOND_LOOK).
        finfo["placement_ncc"] = placement_ncc(rc.template, v, fs, depth_fn=depth_fn)
        finfo["ncc"] = max(finfo["ncc"], finfo["placement_ncc"])
    missing = _no_face_reasons(float(finfo["ncc"]), n_land)
    if missing and not force:
        raise EasyrigError(
            f"{src_name}: this does not look like a face ({'; '.join(missing)}); give the mesh of a human face "
            "(if it is one, the registration failed: --debug-dir shows where), or rig it anyway with --force "
            "(rig(..., force=True))")
    if missing:
        warnings.append(f"this may not be a face ({'; '.join(missing)}); rigged anyway (force)")
    done("landmarks")

    # --- warps -------------------------------------------------------------------------------
    tloc = SurfaceLocator(v, fs)
    used_s = used_vertices(fs, len(v))
    feature_info: dict = {}
    moved, locked_pos, reanchor = np.zeros(0, dtype=np.int64), np.zeros((0, 3)), False
    mouth_open = 0.0
    n_eyes = 0
    floor = 0.0
    match_share = float("nan")
    if paper:
        if n_land >= 4:
            fwd = RBFWarp(lm.src, lm.tar, kernel="tps", smoothing=1e-3)
            inv = RBFWarp(lm.tar, lm.src, kernel="tps", smoothing=1e-3)
        else:
            fwd = inv = (lambda x: np.asarray(x, dtype=np.float64))
        resid = float("nan")
        anchors_s, anchors_t = lm.src, lm.tar
    else:
        inl = lm.inliers
        anchors_s, anchors_t = lm.src[inl], lm.tar[inl]
        w3, inl3 = fit_robust_warp(anchors_s, anchors_t, smoothing=0.02) if len(anchors_s) else (None, None)
        if w3 is not None and inl3 is not None:
            anchors_s, anchors_t = anchors_s[inl3], anchors_t[inl3]
        # An open mouth: the refinement starts from the reference with its mouth opened as much.
        mouth_open = _mouth_opening(rc, v, fs, iod)
        # Target face samples for the refinement: skin near the landmark-warped reference face (and
        # near the reference opened as the target's mouth is).
        rp = ref.vertices[rc.icp_vertices]
        approx = w3(rp) if w3 is not None else rp
        near_to = approx if not mouth_open else np.vstack([approx, rp + mouth_open * rc.mouth_open[rc.icp_vertices]])
        tn_v = vertex_normals(v, fs)
        fnorm = face_normals(v, fs)  # tloc indexes fs: normals per triangle of fs
        first_rw = REVERSE_WEIGHT  # (see REVERSE_WEIGHT)
        if len(used_s) < VERTEX_SAMPLES_FROM:
            tp, tf = surface_samples(v, fs, 4 * TARGET_SAMPLES, seed=0)
            tn = fnorm[tf]
            first_rw = 0.0
        else:
            # Only vertices in the box of the warped face (grown by the pairing radius below) can be
            # near it: the same set as testing all of them, in the same order.
            lo = near_to.min(0) - 1.1 * TARGET_SAMPLE_RADIUS_IOD * iod
            hi = near_to.max(0) + 1.1 * TARGET_SAMPLE_RADIUS_IOD * iod
            vs = v[used_s]
            cand = used_s[((vs >= lo) & (vs <= hi)).all(1)]
            tp, tn = v[cand], tn_v[cand]
        dd, _ = KDTree(near_to).query(tp)
        near = dd < TARGET_SAMPLE_RADIUS_IOD * iod
        tp, tn = tp[near], tn[near]
        if len(tp) > TARGET_SAMPLES:
            pick = np.random.default_rng(0).choice(len(tp), TARGET_SAMPLES, replace=False)
            tp, tn = tp[pick], tn[pick]
        if len(anchors_s) < 4:
            anchors_s, anchors_t = rp[::50], approx[::50]
        # Dense non-rigid ICP of the reference face mesh from the similarity frame (a start at the
        # landmark warp measured worse: 4.2 % against 2.8 % median FP error on dev faces).
        fv, ff, f_ids = rc.patch
        x0 = fv if not mouth_open else fv + mouth_open * rc.mouth_open[np.unique(ref.faces[f_ids])]
        # The eye openings' rims, found on both, hold the lids' margins together (rigging.eyes) in
        # the refinement's last rounds: the first ones put the reference's rims near the target's.
        edge_iod = _face_edge_iod(v, fs, near_to, iod)
        floor = stiffness_floor(edge_iod)
        refine_schedule = tuple((max(a, floor), AREA_LANDMARK_WEIGHT if first_rw == 0 and a >= 10 else b, k)
                                for a, b, k in REFINE_SCHEDULE)
        anchored_schedule = tuple((max(a, floor), b, k) for a, b, k in ANCHORED_SCHEDULE)
        k_last = refine_schedule[-1][2]
        steps = [(a, b) for a, b, k in refine_schedule for _ in range(k)]
        head, tail = steps[:-k_last], steps[-k_last:]
        # The mouth's and jaw's FPs locked onto the target's own features (rigging.features: mouth
        # corners at the ends of the lip crease, the lip halfway points following, jaw points below
        # them) after the first LOCK_AFTER_ROUNDS rounds. Where they land far from where the
        # refinement put them, the dense registration missed that region too: the rest of the
        # refinement is the anchored one (ANCHORED_SCHEDULE, the locked FPs and the eye rims as
        # anchors), so that the weights follow the features as the FPs do.
        k_lock = min(LOCK_AFTER_ROUNDS, len(head))
        xdef, resid = mesh_nicp(fv, ff, x0.copy(), tloc, fnorm, tp, tn, anchors_s, anchors_t, iod,
                                tar_vertex_normals=tn_v, schedule=tuple((a, b, 1) for a, b in head[:k_lock]),
                                reverse_weight=first_rw,
                                exact_last=False)
        so_far = MeshWarp(fv, ff, xdef, cache=True)
        fp_est = tloc.query(so_far(ref.fp_positions))[0]
        if mouth_open and not MOUTH_OPEN_LOCKS:
            fp_lock, locked = fp_est, {}
        else:
            fp_lock, locked = lock_features(v, fs, fp_est, iod, info=feature_info, line_offset=rc.line_offset,
                                            corner_offsets=rc.corner_offsets,
                                            chin_share=rc.chin_share if edge_iod < CHIN_TURN_MAX_EDGE_IOD else None)
        # The rest of the refinement pulls the reference's vertices to the target's own (point to
        # point) only where those are the reference's vertices (REVERSE_WEIGHT): clearly so now, or
        # still so after the last stage's first MATCH_RECHECK_ROUNDS rounds.
        if first_rw > 0:
            match_share = _vertex_match_share(xdef, tloc, edge_iod * iod)
        recheck = first_rw > 0 and match_share < VERTEX_MATCH_SHARE
        moved = np.flatnonzero([locked.get(n, False) for n in FP_NAMES])
        locked_pos = tloc.query(fp_lock[moved])[0] if len(moved) else np.zeros((0, 3))
        reanchor = bool(len(moved))
        if MOUTH_SHIFT_CARRIES_PATCH and feature_info.get("mouth_shift") is not None:
            xdef = _patch_with_mouth_shift(xdef, fp_est, float(feature_info["mouth_shift"]), iod)
        if not reanchor and k_lock < len(head):
            xdef, resid = mesh_nicp(fv, ff, x0.copy(), tloc, fnorm, tp, tn, anchors_s, anchors_t, iod,
                                    tar_vertex_normals=tn_v, schedule=tuple((a, b, 1) for a, b in head[k_lock:]),
                                    exact_last=False, start=xdef, reverse_weight=first_rw)
            so_far = MeshWarp(fv, ff, xdef, cache=True)
        eye_s, eye_t = np.zeros((0, 3)), np.zeros((0, 3))
        if EYE_ANCHOR_WEIGHT > 0:
            tar_rims = find_eye_rims(v, fs, so_far(ref.fp_positions), iod)
            n_eyes = sum(r is not None for r in tar_rims.values())
            eye_s, eye_t = rim_anchors(rc.eye_rims, tar_rims, so_far)
        if reanchor:
            a_w = anchored_schedule[0][1]
            last_src, last_tar = np.vstack([ref.fp_positions[moved], eye_s]), np.vstack([locked_pos, eye_t])
            last_w = _anchor_shares(len(moved), len(eye_s), EYE_ANCHOR_WEIGHT / a_w)
            last = [(a, b) for a, b, k in anchored_schedule for _ in range(k)]
        else:
            last_src, last_tar, last_w = eye_s, eye_t, None
            last = [(a, EYE_ANCHOR_WEIGHT if len(eye_s) else b) for a, b in tail]
        k_check = min(MATCH_RECHECK_ROUNDS, len(last) - 1) if recheck else 0
        if k_check > 0:
            xdef, _ = mesh_nicp(fv, ff, x0.copy(), tloc, fnorm, tp, tn, last_src, last_tar, iod,
                                tar_vertex_normals=tn_v, schedule=tuple((a, b, 1) for a, b in last[:k_check]),
                                start=xdef, exact_last=False, reverse_weight=first_rw, anchor_weights=last_w)
            match_share = _vertex_match_share(xdef, tloc, edge_iod * iod)
        matched = first_rw > 0 and match_share >= (VERTEX_MATCH_SHARE_LATE if k_check else VERTEX_MATCH_SHARE)
        rest_rw = MATCHED_REVERSE_WEIGHT if matched else 0.0
        xdef, resid = mesh_nicp(fv, ff, x0.copy(), tloc, fnorm, tp, tn, last_src, last_tar, iod,
                                tar_vertex_normals=tn_v, schedule=tuple((a, b, 1) for a, b in last[k_check:]),
                                start=xdef, reverse_weight=rest_rw, anchor_weights=last_w)
        fwd, inv = _refined_warps(fv, ff, xdef, iod)
        done("refine")

    # --- FPs -----------------------------------------------------------------------------------
    fp_w = fwd(ref.fp_positions)
    fp_snap, _, _, snap_d = tloc.query(fp_w)
    if not paper and len(moved):
        fp_snap[moved] = locked_pos
    if not paper:
        kn = fp_index("nose_tip")
        fp_snap[kn] = tloc.query(toward_nose_ridge(v, fs, fp_snap[kn], iod)[None])[0][0]
    done("fps")

    # --- dense -------------------------------------------------------------------------------
    skin_v = np.zeros(len(v), bool)
    skin_v[fs.ravel()] = True
    crop_pts = np.vstack([anchors_t, fp_snap]) if len(anchors_t) else fp_snap
    inside, dist_iod = dense_mod.crop_to_face(v, crop_pts, iod)
    inside &= skin_v
    idx = np.flatnonzero(inside)
    warped = np.zeros_like(v)
    warped[idx] = dense_mod.warp_points(inv, v[idx])
    if projection == "spherical":
        tri, point, _ = rc.sphere.project(warped[idx])
    else:
        tri, point = dense_mod.project_closest(rc.projector, warped[idx])
        if not paper and DENSE_COMPAT:
            # On the refined reference, in the target's frame: the point that matches each vertex
            # and its normal (rigging.dense.compatible_match), not the closest one across a slit.
            redo = np.flatnonzero((rc.face_normals[tri] * tn_v[idx]).sum(1) < DENSE_COMPAT_COS)
            ctri, cbary, ok = dense_mod.compatible_match(v[idx[redo]], tn_v[idx[redo]], xdef, ff, iod)
            redo = redo[ok]
            tri[redo] = f_ids[ctri[ok]]
            point[redo] = (cbary[ok, :, None] * ref.vertices[ref.faces[tri[redo]]]).sum(1)
    done("dense")

    # --- weights -----------------------------------------------------------------------------
    joints, weights, n_lip = wmod.transfer_weights(ref.vertices, ref.faces, rc.dense, tri, point, idx, dist_iod,
                                                   v, fs, fp_snap, iod, lip_line=feature_info.get("lip_line"),
                                                   normals=None if paper else tn_v,
                                                   interpolation="idw" if paper else wmod.FULL_INTERPOLATION)
    rigid_parts = []
    for p in np.flatnonzero(~skin_part):
        pv = np.unique(f_an[labels == p])
        j = wmod.rigid_part_joint(v[pv].mean(0), fp_snap, iod, points=v[pv])
        joints[pv] = 0
        joints[pv, 0] = j
        weights[pv] = 0.0
        weights[pv, 0] = 1.0
        rigid_parts.append({"part": int(p), "vertices": int(len(pv)), "joint": JOINT_NAMES[j]})
    # A vertex on no triangle (a stray point, or one whose triangles a scan lost) follows the
    # nearest vertex of the skin instead of staying with the head alone.
    stray = np.flatnonzero(np.bincount(f_an.ravel(), minlength=len(v)) == 0)
    if len(stray) and len(used_s):
        _, nn = KDTree(v[used_s]).query(v[stray])
        joints[stray], weights[stray] = joints[used_s[nn]], weights[used_s[nn]]
    if weld is not None:
        joints, weights = joints[weld], weights[weld]
    done("weights")

    # --- back to the target's frame ----------------------------------------------------------
    # The FPs lie on the target's surface in the reference frame (tloc); the frame is affine, so their
    # triangles and barycentric coordinates there are theirs in the target's own frame.
    _, fp_tri, fp_bary, _ = tloc.query(fp_snap)
    on_fill = fp_tri >= n_skin
    if on_fill.any():
        # An FP on a closed hole goes to the nearest point of the mesh's own triangles.
        fp_snap = fp_snap.copy()
        fp_snap[on_fill], fp_tri[on_fill], fp_bary[on_fill], _ = SurfaceLocator(v, fs[:n_skin]).query(fp_snap[on_fill])
    # The analysis may have turned triangles (winding) and welded corners: the coordinates go with
    # the corners of the mesh's own triangle, in its order.
    own = np.flatnonzero(skin_faces_mask)[fp_tri]
    match = fs[fp_tri][:, :, None] == f_an[own][:, None, :]  # (30, corner here, corner there)
    fp_bary = np.einsum("ni,nik->nk", fp_bary, match.astype(np.float64))
    fp_tri = own
    back = frame.inverse()
    fp_out = back(fp_snap)
    head_out = back(ref.head_position[None])[0]
    out = Rig(vertices=v_in, faces=f_in, fp_positions=fp_out, head_position=head_out, joints=joints,
              weights=weights, fp_triangles=fp_tri, fp_barycentric=fp_bary,
              extras={"method": method, "generator": "easyrig rig"})

    conf, conf_parts = _confidence(fp_snap, n_land, resid, finfo, iod, paper,
                                   line_shift=feature_info.get("line_shift_iod"))
    if conf < LOW_CONFIDENCE:
        warnings.append(f"low confidence {conf:.2f} ({', '.join(f'{k} {v:.2f}' for k, v in conf_parts.items())}); "
                        "check the feature points")
    timings["total"] = round(time.perf_counter() - t_start, 4)
    report = {
        "method": method,
        "feature_points": {n: fp_out[i].tolist() for i, n in enumerate(FP_NAMES)},
        "timings_s": timings,
        "landmarks": int(n_land),
        "vertices": int(len(v_in)),
        "triangles": int(len(f_in)),
        "warnings": warnings,
        "confidence": round(conf, 3),
        "confidence_terms": {k: round(float(x), 4) for k, x in conf_parts.items()},
        "frame": {"scale": float(sim.scale), "rotation_deg": round(finfo["rotation_deg"], 2),
                  "template_ncc": round(finfo["ncc"], 3), "icp_residual_iod": round(finfo["residual_iod"], 4),
                  **({"placement_ncc": round(finfo["placement_ncc"], 3)} if "placement_ncc" in finfo else {}),
                  "axis_scales": [round(float(x), 4) for x in axis_scales],
                  "wide_searches": int(finfo.get("wide_searches", 0)),
                  "turns_searched": int(finfo.get("turns_searched", 0)),
                  "template": ref.extras.get("registration_template", "the reference"),
                  "template_residuals_iod": [round(float(x), 4) if np.isfinite(x) else None
                                             for x in finfo.get("template_residuals_iod", [])]},
        "iod": float(iod / (sim.scale * axis_scales[0])),
        "face_vertices": int(len(idx)),
        "lip_vertices_swapped": int(n_lip),
        "rigid_parts": rigid_parts,
        "projection": projection,
        "eye_openings": int(n_eyes),
        "reanchored": bool(reanchor),
        "stiffness_floor": round(float(floor), 3),
        "vertex_match_share": round(float(match_share), 3) if np.isfinite(match_share) else None,
        "no_face_reasons": missing,  # non-empty only where forced (rig() refuses such a mesh otherwise)
        "mouth_open": float(mouth_open),
        "lip_line_shift_iod": (None if feature_info.get("line_shift_iod") is None
                               else round(float(feature_info["line_shift_iod"]), 4)),
        "holes_filled": int(n_holes),
        "triangles_turned": int(n_turned),
        "stray_vertices": int(len(stray)),
        "vertices_welded": 0 if weld is None else int((weld != np.arange(len(weld))).sum()),
        "reference_cache": cache_from,
    }
    debug = {"sim": frame, "landmarks": lm, "tdepth": tdepth, "warped": warped, "inside": inside, "fwd": fwd,
             "ref_cache": rc, "fp_ref_frame": fp_snap, "target_ref_frame": v, "skin_faces": fs}
    if debug_dir is not None:
        from rigging.debugviz import write_debug_figures

        write_debug_figures(debug_dir, ref, debug, out)
    return RigResult(out, report, debug)


#: A mesh is no face (rig() refuses it unless forced) when the reference face's template matches
#: nothing in it (the frame search's best NCC under NO_FACE_NCC) or the descriptor sequence pairs
#: almost no regions (under NO_FACE_LANDMARKS landmarks). Measured on 450 fresh faces (seeds
#: 17910-17929 x 9 variants, every one of the evaluation set's kinds, turned up to 20 degrees;
#: 18060-18074 at shape strength 1.4, 18075-18089 babies (age 0), 18090-18109 with the paper
#: method, 18200-18214 asian and 18215-18229 african faces alone, 3 or 4 variants each): NCC 0.51
#: and more (a baby's face mask), 12 landmarks and more (an asian face mask). Not faces: a sphere
#: NCC 0.77, 4 landmarks (finer: 8, and not refused); a bumpy blob 0.35, 13; a box 0.42, 3; a
#: torus 0.41, 1; a waved plane 0.07, 3; a cylinder 0.04, 13; MakeHuman's body without its head
#: 0.39, 3; the back of its head 0.23, 9; its legs 0.24, 2. A third test, the nose standing out
#: from the cheeks where the FPs land (0.13 IOD on the spheres, 0.2 and more on most faces), is
#: not used: an old asian face's true nose stands 0.10 IOD out (seed16688).
NO_FACE_NCC = 0.4
NO_FACE_LANDMARKS = 6
#: Where the search's NCC is under NO_FACE_NCC, the template that was fitted (a child's, where the
#: frame chose one) is matched again at the placement found, on its own box and resolution
#: (:func:`rigging.frame.placement_ncc`), and the better of the two is the NCC tested: a
#: 1-year-old's bust matched the default face's depth template at 0.37 and 0.38 (seeds 18704 and
#: 18714, shoulders/mm_moved: refused, forced 2.4 and 1.1 %), its own template at its placement 0.84
#: and 0.90. At the placement, 60 other 1-year-olds (18700-18719 x bust, face mask, base) matched
#: their template at 0.69-0.95 and 24 adults (19250-19255 x 4 variants) the default one at
#: 0.73-0.92; the non-faces above 0.59 (the sphere), 0.44 (the box), 0.34 (the blob: a child's
#: template), 0.32 (the body without its head), 0.26, 0.03, -0.09 and none (no overlap: the back
#: of the head, the torus), so none passes that did not before.
NO_FACE_SECOND_LOOK = True


def _no_face_reasons(ncc: float, n_land: int) -> list[str]:
    """Why the mesh does not look like a face (see NO_FACE_NCC), or an empty list."""
    out = []
    if not ncc >= NO_FACE_NCC:
        out.append(f"the reference face's template matches it at {ncc:.2f}, a face at {NO_FACE_NCC} or more")
    if n_land < NO_FACE_LANDMARKS:
        out.append(f"{n_land} landmark pairs, a face gives {NO_FACE_LANDMARKS} or more")
    return out


#: The confidence's ``mouth_line`` term: 1 where the lip line found lies within
#: MOUTH_LINE_TRUST_IOD of the registration's mouth (the lip rules move the mouth onto it), falling
#: to 0 at MOUTH_LINE_ZERO_IOD and beyond: a registration that missed the mouth that far missed
#: more of the face. On 690 targets (seeds 12000-12039 and, at 90 years, 20400-20419 x the bench's 6
#: variants; 1-year-olds 20340-20359 and, in other frames, 20630-20644; 6-year-olds 20500-20519)
#: every line found lay within 0.18 IOD (683 found one; 0.1 or more on 3) but seed20635's at 1 year,
#: 0.27-0.32 IOD away on four variants (FP error 5.8-14.6 %, its registration pitched; confidence
#: 0.61-0.63 without the term, no warning). 0.15 and 0.3 -> 0.1 and 0.2 (under LOW_CONFIDENCE from
#: 0.15 IOD): on fresh 1-year-olds (seeds 20820-20859 x the bench's 6 variants, and seed20870) and
#: last session's (20520-20531), the lines found 0.1 IOD or more
#: from the registration's mouth were the fold under the lower lip (seed20842, 0.10, FP error
#: 3.5-3.7 %), a V-shaped upper lip's edges (seed20822, 0.10, 6.5 %), the upper lip's border
#: (seed20870, 0.16, 5.2-5.7 % on its six variants: confidence 0.91 and no warning before, 0.37-0.38
#: now) and two lip lines (seed20853's re-tessellated face, 0.13, 2.4 %, confidence 0.74 -> 0.70;
#: seed20527's subdivided and holed faces, 0.11-0.16, 4.0-4.9 %); the right ones below 0.1 reach
#: 0.09 (seed20342, its registration's mouth 0.10 IOD high). The bench's 240 adult targets lie
#: within 0.087 IOD: none reads lower.
MOUTH_LINE_TRUST_IOD = 0.1
MOUTH_LINE_ZERO_IOD = 0.2


def _confidence(fp: np.ndarray, n_land: int, resid: float, finfo: dict, iod: float, paper: bool,
                line_shift: float | None = None) -> tuple[float, dict[str, float]]:
    """A 0..1 confidence: enough landmarks, a tight surface fit, a left/right symmetric FP layout,
    and the lip line found near the registration's mouth (``line_shift``, IOD, where one was)."""
    from rigging.rig import mirror_name

    mirror = np.array([fp_index(mirror_name(n)) for n in FP_NAMES])
    # Symmetry: reflect about the best plane x = c (the frame is frontal), compare with the mirror FP.
    c = np.median(fp[:, 0])
    refl = fp.copy()
    refl[:, 0] = 2 * c - refl[:, 0]
    asym = float(np.mean(np.linalg.norm(refl - fp[mirror], axis=1)) / iod)
    terms = {
        "landmarks": min(1.0, n_land / 20.0),
        "symmetry": float(np.clip(1.0 - asym / 0.15, 0.0, 1.0)),
        "frame_fit": float(np.clip(1.0 - finfo["residual_iod"] / 0.1, 0.0, 1.0)),
    }
    if np.isfinite(resid):
        terms["surface_fit"] = float(np.clip(1.0 - resid / 0.05, 0.0, 1.0))
    if line_shift is not None:
        span = max(MOUTH_LINE_ZERO_IOD - MOUTH_LINE_TRUST_IOD, 1e-9)
        terms["mouth_line"] = float(np.clip((MOUTH_LINE_ZERO_IOD - abs(line_shift)) / span, 0.0, 1.0))
    return float(min(terms.values())), terms


def peak_memory(fn, *args, **kwargs):
    """(result, peak bytes allocated by Python/numpy while ``fn`` ran)."""
    tracemalloc.start()
    try:
        res = fn(*args, **kwargs)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return res, peak


__all__ = ["rig", "RigResult", "Cancelled", "METHODS", "default_reference", "Similarity"]
