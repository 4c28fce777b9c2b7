"""The face tracker: markers in, FP offsets and head motion out, one frame at a time.

``FaceTracker.process(image, t)`` is the whole per-frame path the app calls live and
``easyrig track`` calls on a file (paper section 7, step 8 of DESIGN.md's pipeline):

1. the first frame (or the next one after :meth:`FaceTracker.capture_neutral`) is the neutral:
   markers are detected, assigned to FPs (or by an override), and define the performer's face;
2. later frames: pyramidal Lucas-Kanade with a forward-backward check moves each marker, and the
   dot's own sub-pixel centroid (:func:`tracking.markers.refine_markers`, of its core and rim:
   :data:`DOT_CORE_LEVEL`) corrects it, so the track does not drift; a marker whose dot is gone
   (occluded, out of frame) is flagged lost;
3. head pose from the stable markers (:mod:`tracking.headpose`), their 3D layout the target's
   marker sites (:mod:`tracking.sites`); a stable marker the pose fitted without it puts far
   from where it is tracked has drifted off its dot and is flagged lost;
4. lost markers are searched for near where the head pose and their last expression put them
   (a blob that opens into a dark region, as the tip of a notch of the background between an
   occluder and the face's silhouette does, only close to that prediction);
   a marker whose skin the head pose turns more than 70 degrees from the camera is lost until it
   turns back (a dot seen that edge-on slides onto the face's silhouette);
5. displacements, head removed, in IODs, become FP offsets on the target (:mod:`tracking.retarget`),
   smoothed by a One Euro filter (:mod:`tracking.filters`);
6. reported marker positions are the dots' centres, not their images' centroids: a dot on curved
   skin is seen off-centre, and so is one on skin the expression stretches unevenly (a lid
   closing) (:mod:`tracking.eccentricity`, predicted from the target's skin, its skinning, the
   head pose and the tracked expression, as far as the neutral dots' shapes bear the target's
   skin out).

Steps 4 (facing) and 6, and the expected foreshortening of each dot's size, use the target's mesh
(skin normals at the marker sites); a target without one (or a face whose neutral dots are round
where the target's skin would foreshorten them) is tracked without them.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from rigging.reference import load_reference
from rigging.rig import FP_NAMES, fp_index
from tracking.eccentricity import DotEccentricity, DotSkin, dot_covariances, dot_samples, fp_skin_weights, pack_dots
from tracking.filters import OneEuroFilter, OneEuroParams
from tracking.headpose import (
    CAMERA_DISTANCE_IOD,
    STABLE_FPS,
    HeadPose,
    fit_head_pose,
    lift_neutral,
    pose_points,
    project,
    remove_head_motion,
)
from tracking.layout import Target, validate_target
from tracking.lk import LKParams, PyramidalLK
from tracking.markers import (
    Assignment,
    Detections,
    assign_markers,
    assignment_from_positions,
    blob_shapes,
    detect_markers,
    dot_shaped,
    frontal_layout,
    marker_channel,
    refine_markers,
)
from tracking.retarget import Retargeter
from tracking.sites import site_normals, site_positions

#: Gauss-Newton steps of the head pose per frame, from the previous frame's pose: the error falls
#: quadratically, under 1e-6 IOD (1e-4 px) after two for a head turning 4 degrees in a frame.
POSE_ITERATIONS = 2

#: Shape of a blob the lost-marker search takes for a dot (:func:`tracking.markers.dot_shaped`):
#: at least this share of its moment ellipse filled (1 for a disc, foreshortened or not).

#: Binarisation levels of the lost-marker search, shares of the least contrast a tracked dot keeps
#: (``min_contrast_ratio`` of its neutral one), tried in turn: the lowest catches a faint, blurred
#: dot; the higher ones cut a dot apart from a fainter crease or lip slit it touches.
SEARCH_LEVELS = (0.5, 1.0, 1.5)
SEARCH_MIN_FILL = 0.6

#: Rays out of a found-again dot (:meth:`FaceTracker._ringed`), sampled from just past its rim
#: to twice its neutral radius: the largest share of them that may stay as dark as a dot all the
#: way out. A dot is ringed by skin, if only by a strip between it and a crease, a shadow or the
#: open mouth beside it; the tip of a dark notch of the background (between an occluder's rim and
#: the face's silhouette), which the top-hat shows as a dot, opens into the background on one side.
RING_RADII = np.array([1.25, 1.5, 1.75, 2.0])
MAX_OPEN_RAYS = 0.25
#: ... yet an open dot is taken within this distance (IODs) of the marker's prediction (a dot
#: beside the open mouth): the prediction carries a hidden marker to within about 0.05 IOD of its
#: dot on the benchmark videos, and the notch a marker took instead lay 0.06-0.12 IOD away.
OPEN_REACH_IOD = 0.05
_RAYS = np.column_stack([np.cos(np.linspace(0, 2 * np.pi, 32, endpoint=False)), np.sin(np.linspace(0, 2 * np.pi, 32, endpoint=False))])

#: Centroid passes on a found-again dot, from its blob's centre (within a pixel): the tracking
#: frames after it take one each and reach the same fixed point.
SEARCH_REFINE_ITERATIONS = 1

#: A marker whose skin turns farther than this from the view ray (head pose and the target's
#: skin normal at its site) is lost: seen at 70 degrees a dot is a third as wide as long, a 3 px
#: dot under 2 px across, no wider than the blur; at the jaw it then lies on the face's silhouette,
#: whose notches (the dark background in a concave corner) look as much like a dot as it does, and
#: tracking it on to 75 degrees (:data:`tracking.markers.MAX_DOT_ELONGATION`) slides it onto one.
MAX_VIEW_ANGLE_DEG = 70.0
MIN_FACING_COS = math.cos(math.radians(MAX_VIEW_ANGLE_DEG))

#: A tracked dot darker than this share of its neutral contrast (times the frame's light, the
#: median share of all dots) has merged with a shadow, a crease or the face's silhouette: lost.
MAX_CONTRAST_RATIO = 1.6

#: Agreement of the neutral dots' shapes with the target's skin (:meth:`DotEccentricity.agreement`)
#: below which the tracker ignores the target's skin (no eccentricity correction, no expected
#: foreshortening, no dots lost for facing away), and from which it trusts it in full.
SKIN_AGREEMENT = (0.25, 0.5)

#: Ridge of the solve for the FP offsets that skin the target's marker sites to the markers'
#: displacements (:meth:`FaceTracker._skin_expression`), toward the retargeted offsets: it fills
#: what the markers leave free, and damps the upper lids' sites, whose own FP weight is 0.11 on the
#: reference (their inversion amplifies the markers' noise ninefold, fed back through the next
#: frame's dot centres: a tenth of this ridge overshoots, p95 over 1 px on the benchmark videos).
SKIN_PRIOR = 0.01

#: Largest distance, in dot radii, between a neutral marker's detection and its refined centre.
NEUTRAL_MAX_DRIFT_RADII = 1.0

#: A stable marker this far (IODs) from where the head pose fitted without it puts it is lost.
MAX_POSE_RESIDUAL_IOD = 0.02

#: The found stable markers fix the head pose well enough to search a lost one within
#: :data:`MAX_POSE_RESIDUAL_IOD` only when their spread across their main line is at least this
#: share of their spread along it (the four eye corners alone are nearly on a line: about 0.1).
MIN_POSE_SPREAD = 0.25

#: Weight of an unstable marker in the head-pose fit when fewer than 4 stable ones are seen: enough
#: to fix the pose, small enough that expression bends it little.
UNSTABLE_POSE_WEIGHT = 0.25


#: A tracked dot's core (:func:`tracking.markers.refine_markers`, ``core``): the pixels darker than
#: this share of its peak darkness, half of it, the edge of a uniform dot however blurred. Its
#: centroid weighs the core and the pixel ring around it (the blurred rim), not the fainter crease
#: or shading that touches the dot beyond that: the lid crease at an inner eye corner, the nose
#: wing's shadow beside a nostril dot as the head turns, which pulled the centre 1-1.5 px.
DOT_CORE_LEVEL = 0.5
#: A tracked dot whose core has grown past this share of its neutral size (times its expected
#: foreshortening) has merged with a region darker than half of it: dots tracked within 0.5 px
#: stay within 0.89-1.18 of it (5th-95th percentiles, 20 GL benchmark videos), and the inner eye
#: corner pulled 2 px toward the shaded lid beside it (seed 5023) measured 1.5-1.8.
MERGED_AREA_RATIO = 1.3
#: ... and it is centred on its core cut at this share of its peak instead: the dot's inner part
#: (a core cut higher, at 0.8, loses faint dots to sensor noise).
MERGED_CORE_LEVEL = 0.7


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of :class:`FaceTracker` (all keyword, all with working defaults).

    Attributes
    ----------
    lk : LKParams
        Lucas-Kanade window, pyramid depth, forward-backward threshold.
    polarity, color
        Marker look: dark or bright dots, or dots of a BGR colour (see :func:`marker_channel`).
    max_marker_radius_px : float or None
        Largest dot radius to detect (None: image height / 40).
    min_contrast : float
        Least darkness of a dot below the skin, grey levels.
    assignment : mapping FP name -> (x, y) or None
        Override of automatic assignment: marker positions on the neutral frame, pixels.
    stable_fps : tuple of str
        FPs whose markers define head motion.
    smoothing : OneEuroParams or None
        One Euro filter on the expression displacements (IODs) and the head pose (radians, IODs);
        None for raw output. Markers are reported unsmoothed.
    unmarked : "rbf" or "still"
        How FPs without a marker move.
    min_contrast_ratio : float
        A tracked dot fainter than this share of its neutral contrast is lost (an occluder on it).
    area_ratio : (float, float)
        Allowed size of a tracked dot relative to its neutral size (times its foreshortening since
        the neutral, where the target has a mesh).
    max_snap_px : float
        Largest correction of the LK position by the dot's centroid; more means LK slid off the dot.
    dot_core : float or None
        Centre each dot on its core and rim only (:data:`DOT_CORE_LEVEL`); None: on its whole blob.
    search_radius_iod : float
        How far from its prediction a lost marker is looked for, in IODs.
    max_jump_iod : float
        Largest step of one marker between two frames beyond the median step of all, IODs: 0.08
        IOD (7 mm) in a thirtieth of a second is faster than lips move.
    camera_distance_iod : float
        Camera distance from the face in IODs, for perspective in head-pose removal (``math.inf``:
        orthographic).
    eccentricity : bool
        Report each marker at its dot's centre, not its image's centroid: the centroid of a dot on
        curved skin lies off the image of its centre (:mod:`tracking.eccentricity`, predicted from
        the target's skin and the head pose, as far as the neutral dots' shapes bear it out).
    """

    lk: LKParams = LKParams()
    polarity: str = "dark"
    color: tuple[int, int, int] | None = None
    max_marker_radius_px: float | None = None
    min_contrast: float = 20.0
    assignment: dict[str, np.ndarray] | None = None
    stable_fps: tuple[str, ...] = STABLE_FPS
    smoothing: OneEuroParams | None = OneEuroParams(min_cutoff=1.0, beta=50.0, d_cutoff=1.0)
    unmarked: str = "rbf"
    min_contrast_ratio: float = 0.45
    area_ratio: tuple[float, float] = (0.35, 2.0)
    max_snap_px: float = 2.0
    dot_core: float | None = DOT_CORE_LEVEL
    search_radius_iod: float = 0.15
    max_jump_iod: float = 0.08
    camera_distance_iod: float = CAMERA_DISTANCE_IOD
    eccentricity: bool = True


@dataclass
class FrameResult:
    """What :meth:`FaceTracker.process` gives for one frame.

    Attributes
    ----------
    t : float
        Timestamp, seconds.
    status : str
        "searching" (no neutral yet: too few markers), "neutral" (this frame set the neutral),
        or "tracking".
    markers : (30, 2) float64
        Marker position of each FP in pixels; NaN where the FP has no marker or it is lost.
    marked : (30,) bool
        FPs that have a marker.
    found : (30,) bool
        FPs whose marker was found in this frame.
    fp_offsets : (30, 3) float64
        FP offsets in the target's units, in the head's frame (apply before head motion).
    head_rotation : (3, 3) float64
        Head rotation since the neutral (root joint).
    head_translation : (3,) float64
        Root joint translation, target units: posed = head_rotation @ rest + head_translation.
    latency_s : float
        Time :meth:`FaceTracker.process` took.
    """

    t: float
    status: str
    markers: np.ndarray
    marked: np.ndarray
    found: np.ndarray
    fp_offsets: np.ndarray
    head_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    head_translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    latency_s: float = 0.0


@dataclass
class _Performer:
    """The neutral face: one row per tracked marker."""

    marker_fp: np.ndarray  # (m,) int64
    radius: np.ndarray  # (m,) px
    contrast: np.ndarray  # (m,) grey levels
    area: np.ndarray  # (m,) px
    origin_px: np.ndarray  # (2,)
    iod_px: float
    face0: np.ndarray  # (m, 2) neutral image positions, face units
    model: np.ndarray  # (m, 3) neutral 3D positions, face units
    offset: np.ndarray  # (2,) face origin relative to the image centre, face units
    proj0: np.ndarray  # (m, 2) projection of the model (face0 up to rounding)
    stable: np.ndarray  # (m,) bool
    pivot: np.ndarray  # (3,) target units: rig point under the face-units origin
    min_gap_px: float  # smallest distance between two neutral markers
    retargeter: Retargeter
    neighbours: np.ndarray  # (m, m) Gaussian weights between neutral markers, zero diagonal
    nearest: np.ndarray  # (m, k) indices of each marker's nearest other markers on the neutral
    normal: np.ndarray | None = None  # (m, 3) face-frame normal of the skin under each dot
    cos0: np.ndarray | None = None  # (m,) cosine between that normal and the view ray at the neutral


class FaceTracker:
    """Track a marked face and retarget it; one instance per video or camera stream.

    Parameters
    ----------
    target : object with ``.fp_positions`` (30, 3) and ``.iod``, optional
        The rig to drive (a :class:`rigging.rig.Rig`); default the built-in reference rig
        (:func:`rigging.reference.load_reference`: offsets in metres on it).
    config : TrackerConfig
    """

    def __init__(self, target: Target | None = None, *, config: TrackerConfig = TrackerConfig()) -> None:
        self.target = target if target is not None else load_reference()
        self.target_fps, self.target_iod = validate_target(self.target)
        self.target_sites, self.target_normals = _marker_sites(self.target, self.target_fps)
        self._dot_samples = None if self.target_normals is None else _target_dot_samples(self.target, self.target_sites, self.target_iod)
        self.config = config
        self._lk = PyramidalLK(config.lk)
        self._performer: _Performer | None = None
        self._want_neutral = True
        self.assignment: Assignment | None = None
        self.last_detections: Detections | None = None
        self._eccentricity: DotEccentricity | None = None
        self._ecc_shift: np.ndarray | None = None
        self._eccentricity_gain = 0.0
        self._skin_agreement = 0.0

    # -- public API --------------------------------------------------------------------------
    def capture_neutral(self) -> None:
        """Take the next frame as the neutral face (re-detects and re-assigns the markers)."""
        self._want_neutral = True

    @property
    def has_neutral(self) -> bool:
        return self._performer is not None

    def process(self, image: np.ndarray, t: float) -> FrameResult:
        """Track one frame: (h, w, 3) uint8 BGR (or (h, w) grey) at time ``t`` seconds."""
        start = time.perf_counter()
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim not in (2, 3):
            raise ValueError(f"process expects an (h, w, 3) or (h, w) uint8 image; got {image.dtype} {image.shape}")
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        cfg = self.config
        channel = gray if cfg.color is None and cfg.polarity == "dark" else marker_channel(image, polarity=cfg.polarity, color=cfg.color)
        if self._want_neutral or self._performer is None:
            result = self._start(channel, gray, t)
        else:
            result = self._track(channel, gray, t)
        result.latency_s = time.perf_counter() - start
        return result

    # -- neutral -------------------------------------------------------------------------------
    def _start(self, channel: np.ndarray, gray: np.ndarray, t: float) -> FrameResult:
        cfg = self.config
        det = detect_markers(channel, max_radius_px=cfg.max_marker_radius_px, min_contrast=cfg.min_contrast)
        self._image_centre = np.array([channel.shape[1] / 2.0, channel.shape[0] / 2.0])
        self.last_detections = det
        try:
            if cfg.assignment is not None:
                gap = _min_gap(det.centers) if len(det) > 1 else 10.0
                assignment = assignment_from_positions(det.centers, cfg.assignment, self.target_fps, max_distance_px=gap / 2)
            else:
                assignment = assign_markers(det.centers, self.target_fps)
        except ValueError:
            assignment = None
        if assignment is None or (assignment.marker_fp >= 0).sum() < 4:
            self._performer = None
            return self._empty(t, "searching")
        keep = assignment.marker_fp >= 0
        marker_fp = assignment.marker_fp[keep]
        radius = det.radii[keep]
        pts = det.centers[keep]
        # iterate the centroid to its fixed point, so a still marker stays exactly still
        detected = pts.copy()
        nearest = _nearest_others(pts)
        for _ in range(10):
            new, contrast, area = refine_markers(channel, pts, radius_px=radius, others=pts[nearest], core=cfg.dot_core)
            ok = np.all(np.isfinite(new), axis=1)
            done = np.array_equal(new[ok], pts[ok])
            pts = np.where(ok[:, None], new, pts)
            if done:
                break
        # a centre that wandered off its detection slid onto something darker next to the dot (the
        # face's silhouette behind a dot seen edge-on at the jaw): that marker cannot be tracked
        ok &= np.linalg.norm(pts - detected, axis=1) <= np.maximum(NEUTRAL_MAX_DRIFT_RADII * radius, 1.0)
        if not ok.all():
            marker_fp, radius, pts, contrast, area = marker_fp[ok], radius[ok], pts[ok], contrast[ok], area[ok]
            nearest = _nearest_others(pts)
        self.assignment = assignment
        self._performer = self._performer_from(marker_fp, pts, radius, contrast, area, assignment, nearest)
        self._want_neutral = False
        m = len(marker_fp)
        self._pos = pts.copy()
        self._found = np.ones(m, bool)
        self._disp = np.zeros((m, 2))
        self._pose = HeadPose()
        self._foreshortening = np.ones(m)
        if self._performer.normal is not None:
            self._performer.cos0 = np.maximum(self._view_cos(self._pose), MIN_FACING_COS)
        self._prev_lk = self._lk.prepare(gray)
        self._setup_eccentricity(channel)
        smooth = cfg.smoothing
        # one filter for the expression and the head pose: the filter works element by element,
        # so one call on both is two calls' result at half the overhead
        self._filter = OneEuroFilter(smooth) if smooth else None
        return self._result(t, "neutral", np.zeros((len(FP_NAMES), 3)), self._pose)

    def _setup_eccentricity(self, channel: np.ndarray) -> None:
        """How far the neutral dots' shapes bear out the target's skin (``_skin_agreement``, 0 to 1:
        their foreshortening as the target's skin predicts it), and with it the dots' predicted
        centroid offsets (:mod:`tracking.eccentricity`); nothing without a target mesh."""
        self._eccentricity, self._eccentricity_gain, self._skin_agreement = None, 0.0, 0.0
        self._ecc_shift = None
        self._skin_solve = None
        perf, samples = self._performer, self._dot_samples
        if perf.normal is None or samples is None:
            return
        radius_iod = float(np.median(perf.radius)) / perf.iod_px  # the performer's dots, as measured
        offsets, weights, normals = pack_dots([samples[i] for i in perf.marker_fp], min(radius_iod, SAMPLE_RADIUS_IOD) * self.target_iod)
        ecc = DotEccentricity(
            offsets, weights, normals, perf.model, unit=1.0 / self.target_iod, distance=self.config.camera_distance_iod,
            offset=perf.offset, iod_px=perf.iod_px,
        )
        # the measured shapes carry the blur and the pixels, which round every dot: a face like the
        # target's shows about 0.7 of the predicted elongation, a flat or unlike one none
        agreement = ecc.agreement(dot_covariances(channel, self._pos, perf.radius))
        lo, hi = SKIN_AGREEMENT
        self._skin_agreement = float(np.clip((agreement - lo) / (hi - lo), 0.0, 1.0))
        if self.config.eccentricity and self._skin_agreement > 0:
            self._eccentricity, self._eccentricity_gain = ecc, self._skin_agreement
            self._ecc0 = None
            skin = _target_skin(self.target)
            if skin is not None:
                ecc.skin = DotSkin([samples[i] for i in perf.marker_fp], min(radius_iod, SAMPLE_RADIUS_IOD) * self.target_iod,
                                   self.target.vertices, self.target.faces, skin)
            self._ecc0 = self._eccentricity_gain * ecc.offsets_px(HeadPose(), slice(None), np.zeros((len(FP_NAMES), 3)))
            if ecc.skin is not None:
                # the FP offsets that move the target's marker sites as the markers moved (least
                # squares, drawn a little toward the retargeted offsets, which fill unmarked FPs)
                ws = ecc.skin.site_weights()
                self._skin_solve = (np.linalg.inv(ws.T @ ws + SKIN_PRIOR * np.eye(ws.shape[1])), ws.T)

    def _performer_from(self, marker_fp, pts, radius, contrast, area, assignment: Assignment, nearest) -> _Performer:
        names = list(FP_NAMES)
        stable = np.isin(marker_fp, [names.index(n) for n in self.config.stable_fps])
        ref = stable if stable.sum() >= 2 else np.ones(len(marker_fp), bool)
        lo, ro = fp_index("eye_outer_l"), fp_index("eye_outer_r")
        if lo in marker_fp and ro in marker_fp:
            iod_px = float(np.linalg.norm(pts[list(marker_fp).index(lo)] - pts[list(marker_fp).index(ro)]))
        else:
            layout = frontal_layout(self.target_fps)
            iod_px = assignment.layout_to_image.scale * float(np.linalg.norm(layout[lo] - layout[ro]))
        origin = pts[ref].mean(0)
        sites = self.target_sites
        z_ref = sites[marker_fp[ref], 2].mean()
        face = _to_face(pts, origin, iod_px)
        distance = self.config.camera_distance_iod
        offset = -_to_face(self._image_centre, origin, iod_px)
        model = lift_neutral(face, (sites[marker_fp, 2] - z_ref) / self.target_iod, distance, offset)
        pivot = self.target_fps[marker_fp[ref]].mean(0)
        fp_face = _to_face(assignment.layout_to_image.apply(frontal_layout(self.target_fps)), origin, iod_px)
        fp_face[marker_fp] = face
        retargeter = Retargeter(marker_fp, face, fp_face, target_iod=self.target_iod, unmarked=self.config.unmarked)
        return _Performer(
            marker_fp, radius, contrast, np.maximum(area, 1.0), origin, iod_px, face, model, offset, project(model, distance, offset), stable, pivot,
            _min_gap(pts) if len(pts) > 1 else iod_px, retargeter, _neighbour_weights(face), nearest,
            None if self.target_normals is None else self.target_normals[marker_fp],
        )

    # -- tracking ------------------------------------------------------------------------------
    def _track(self, channel: np.ndarray, gray: np.ndarray, t: float) -> FrameResult:
        cfg, perf = self.config, self._performer
        assert perf is not None
        found = self._found
        idx = np.flatnonzero(found)
        pos = self._pos.copy()
        new_found = np.zeros_like(found)
        if len(idx):
            lk_frame = self._lk.prepare(gray)
            moved, ok, _ = self._lk.track(self._prev_lk, lk_frame, pos[idx])
            est = np.where(found[:, None], pos, FAR)
            est[idx] = moved
            # one centroid pass: LK lands within a pixel, and the window holds the dot from there
            refined, contrast, area = refine_markers(
                channel, moved, radius_px=perf.radius[idx], others=est[perf.nearest[idx]], iterations=1,
                core=cfg.dot_core,
            )
            if cfg.dot_core is not None:
                # a dot grown past its size has merged with a shadow or crease darker than half of
                # it: its centre from a core cut at a higher level, apart from that (its size and
                # darkness, for the checks below, stay those of the first pass, as on the neutral)
                merged = np.flatnonzero(area > MERGED_AREA_RATIO * perf.area[idx] * self._foreshortening[idx])
                if len(merged):
                    # (all the radii, as in the first pass: the largest sets the window)
                    again = refine_markers(
                        channel, moved[merged], radius_px=perf.radius[idx], others=est[perf.nearest[idx[merged]]],
                        iterations=1, core=MERGED_CORE_LEVEL,
                    )[0]
                    fine = np.all(np.isfinite(again), axis=1)
                    refined[merged[fine]] = again[fine]
            snap = np.linalg.norm(refined - moved, axis=1)
            # the light on the face: the dots' median darkness against their neutral one
            lit = ok & (contrast > 0)
            self._light = float(_median(contrast[lit] / perf.contrast[idx[lit]])) if lit.sum() >= 3 else 1.0
            good = ok & self._dot_ok(idx, contrast, area) & (snap <= cfg.max_snap_px)
            good &= self._coherent(refined - pos[idx], good)
            pos[idx[good]] = refined[good]
            new_found[idx[good]] = True
        pose = self._fit_pose(pos, new_found)
        pose = self._drop_off_pose(pos, new_found, pose)
        seen = self._facing(pose)
        if not seen.all():
            new_found &= seen
        disp = self._displacements(pose, pos, new_found)
        lost = np.flatnonzero(~new_found & seen)
        if len(lost):
            self._search(channel, pos, new_found, lost, pose, disp)
            if np.any(new_found[lost]):
                if np.any(perf.stable[lost] & new_found[lost]):
                    pose = self._fit_pose(pos, new_found)
                disp = self._displacements(pose, pos, new_found)
        self._pos, self._found, self._disp, self._pose = pos, new_found, disp, pose
        self._prev_lk = lk_frame if len(idx) else self._lk.prepare(gray)
        if self._filter is not None:
            disp, pose = _smooth(self._filter, disp, pose, t)
        return self._result(t, "tracking", perf.retargeter(disp), pose)

    def _facing(self, pose: HeadPose) -> np.ndarray:
        """(m,) bool: markers whose skin the head pose leaves within :data:`MAX_VIEW_ANGLE_DEG` of
        the view ray. A dot turned farther is too thin to centre on (the tracker would slide onto
        the face's silhouette behind it): it is lost, and not searched for, until it turns back.
        Only where the neutral dots' shapes bear out the target's skin (``_skin_agreement``); that
        also sets each dot's expected size (``_foreshortening``)."""
        perf = self._performer
        if perf.normal is None or self._skin_agreement <= 0:
            return np.ones(len(perf.marker_fp), bool)
        cos = self._view_cos(pose)
        # a dot's image shrinks across as it turns away: its expected size against the neutral
        g = self._skin_agreement
        expected = np.clip(cos / perf.cos0, 0.25, 1.5)
        # ... and grows as the expression stretches the skin under it (a lid closing)
        ecc = self._eccentricity
        if ecc is not None and ecc.skin is not None and np.any(self._disp):
            expected = expected * np.clip(ecc.skin.stretch(self._skin_expression()), 0.5, 2.0)
        self._foreshortening = 1.0 + g * (expected - 1.0)
        return (cos >= MIN_FACING_COS) | (g < 1.0)

    def _skin_expression(self) -> np.ndarray:
        """(30, 3) FP offsets, target units, that skin the target's marker sites to the markers'
        displacements (``_disp``), for the dots' deformation; the retargeted ones without skin."""
        perf = self._performer
        prior = perf.retargeter(self._disp)
        if self._skin_solve is None or not np.any(self._disp):
            return prior
        inv, wst = self._skin_solve
        moved = np.column_stack([self._disp * self.target_iod, np.zeros(len(self._disp))])
        return inv @ (wst @ moved + SKIN_PRIOR * prior)

    def _view_cos(self, pose: HeadPose) -> np.ndarray:
        """(m,) cosine between each marker's skin normal, turned by ``pose``, and its view ray."""
        perf = self._performer
        d = self.config.camera_distance_iod
        n = perf.normal @ pose.rotation.T
        if math.isinf(d):
            return n[:, 2]
        ray = np.array([-perf.offset[0], -perf.offset[1], d]) - pose_points(pose, perf.model)
        return np.einsum("ij,ij->i", n, ray) / np.linalg.norm(ray, axis=1)

    def _pose_residual(self, pos: np.ndarray, which: np.ndarray, pose: HeadPose) -> np.ndarray:
        """Pixel distance of the markers ``which`` from where ``pose`` puts them with their last
        expression displacement (none for stable markers)."""
        perf = self._performer
        model = perf.model[which] + np.column_stack([self._disp[which], np.zeros(len(which))]) * (~perf.stable[which])[:, None]
        pred = self._to_pixels(project(pose_points(pose, model), self.config.camera_distance_iod, perf.offset), which)
        return np.linalg.norm(pos[which] - pred, axis=1)

    def _drop_off_pose(self, pos: np.ndarray, found: np.ndarray, pose: HeadPose) -> HeadPose:
        """Drift check of the stable markers: one that the head pose fitted without it places
        farther than :data:`MAX_POSE_RESIDUAL_IOD` away has slid off its dot (onto an eye corner's
        shadow as the head turns it edge-on); it is flagged lost (``found`` in place) and the pose
        refitted. Checked only when the all-marker fit leaves a residual over half that; the
        marker whose leave-one-out residual is largest goes."""
        perf = self._performer
        stable = np.flatnonzero(perf.stable & found)
        if len(stable) < 5:
            return pose
        limit = MAX_POSE_RESIDUAL_IOD * perf.iod_px
        res = self._pose_residual(pos, stable, pose)
        if res.max() <= 0.5 * limit:
            return pose
        best = None
        nose = fp_index("nose_tip")
        for k in stable:
            if perf.marker_fp[k] == nose:
                continue  # the eye corners alone, nearly on a line, leave the pose's pitch free
            trial = found.copy()
            trial[k] = False
            alt = self._fit_pose(pos, trial)
            rest = stable[stable != k]
            rr = self._pose_residual(pos, rest, alt).max()
            if rr > 0.75 * limit:
                continue  # the others do not agree either: not one marker's drift
            r = self._pose_residual(pos, np.array([k]), alt)[0]
            if r > limit and (best is None or r > best[0]):
                best = (r, k, alt)
        if best is None:
            return pose
        found[best[1]] = False
        return best[2]

    def _displacements(self, pose: HeadPose, pos: np.ndarray, found: np.ndarray) -> np.ndarray:
        """(m, 2) expression displacements, face units: measured for found markers; for lost ones
        the last value moved as their neighbours moved since the last frame (a Gaussian-weighted
        mean of the found markers' changes), so a hidden marker is predicted with the expression."""
        perf = self._performer
        disp = self._disp.copy()
        if found.any():
            targets = self._targets(pos[found], found)
            disp[found] = remove_head_motion(
                pose, perf.model[found], targets, distance=self.config.camera_distance_iod, offset=perf.offset
            )
        lost = ~found
        both = found & self._found
        if lost.any() and both.any():
            g = perf.neighbours[np.ix_(lost, both)]
            sw = g.sum(axis=1, keepdims=True)
            change = disp[both] - self._disp[both]
            disp[lost] += np.where(sw > 0, g @ change / np.where(sw > 0, sw, 1.0), 0.0)
        return disp

    def _coherent(self, step: np.ndarray, good: np.ndarray) -> np.ndarray:
        """(k,) bool: a marker's step since the last frame is within :attr:`TrackerConfig.max_jump_iod`
        of the median step of the well-tracked markers (head motion moves them all alike; a
        marker that leaps alone has slid onto an occluder's edge or a neighbour's dot)."""
        if good.sum() < 3:
            return np.ones(len(step), bool)
        dev = step - _median(step[good])
        limit = self.config.max_jump_iod * self._performer.iod_px
        return np.einsum("ij,ij->i", dev, dev) <= limit * limit

    def _dot_ok(self, idx: np.ndarray, contrast: np.ndarray, area: np.ndarray) -> np.ndarray:
        perf, cfg = self._performer, self.config
        lo, hi = cfg.area_ratio
        rel = area / (perf.area[idx] * self._foreshortening[idx])
        # a dot much darker than the light makes it has run into a shadow or the face's silhouette
        light = getattr(self, "_light", 1.0)
        darkest = MAX_CONTRAST_RATIO * max(light, 1.0) * perf.contrast[idx]
        # ... and one fainter than its share of the neutral contrast in this light has an occluder on it
        faintest = cfg.min_contrast_ratio * min(light, 1.0) * perf.contrast[idx]
        return (contrast >= faintest) & (contrast <= darkest) & (rel >= lo) & (rel <= hi)

    def _fit_pose(self, pos: np.ndarray, found: np.ndarray) -> HeadPose:
        perf = self._performer
        if found.sum() < 4:
            return self._pose
        weights = np.where(perf.stable, 1.0, 0.0)
        if (perf.stable & found).sum() < 4:
            weights = np.where(perf.stable, 1.0, UNSTABLE_POSE_WEIGHT)
        weights = weights * found
        targets = np.full((len(pos), 2), np.nan)
        targets[found] = self._targets(pos[found], found)
        model = perf.model + np.column_stack([self._disp, np.zeros(len(self._disp))]) * (~perf.stable)[:, None]
        return fit_head_pose(
            model, targets, distance=self.config.camera_distance_iod, offset=perf.offset, weights=weights,
            initial=self._pose, iterations=POSE_ITERATIONS,
        )

    def _targets(self, px: np.ndarray, which: np.ndarray) -> np.ndarray:
        """Where the model's projection must go: its neutral projection plus the image motion since
        the neutral (so a still marker's target is exactly its neutral projection); the motion of
        the dots' centres where the eccentricity is predicted (``_ecc_shift``: how far each dot's
        centroid has moved off its centre since the neutral, as of the last frame)."""
        perf = self._performer
        if self._ecc_shift is not None:
            px = px - self._ecc_shift[which]
        return perf.proj0[which] + (_to_face(px, perf.origin_px, perf.iod_px) - perf.face0[which])

    def _to_pixels(self, targets: np.ndarray, which: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`_targets`."""
        perf = self._performer
        px = _from_face(targets - perf.proj0[which] + perf.face0[which], perf.origin_px, perf.iod_px)
        return px if self._ecc_shift is None else px + self._ecc_shift[which]

    def _search(
        self, channel: np.ndarray, pos: np.ndarray, found: np.ndarray, lost: np.ndarray, pose: HeadPose, disp: np.ndarray
    ) -> None:
        """Look for each lost marker near its prediction; update ``pos`` and ``found`` in place.

        A dot is taken only by the marker whose prediction (or, for a found marker, position) is
        nearest to it, so two hidden neighbours never swap or share a dot.
        """
        perf, cfg = self._performer, self.config
        # a stable marker is predicted where the head alone puts it: its last displacement may be
        # the drift that lost it
        model = perf.model[lost] + np.column_stack([disp[lost], np.zeros(len(lost))]) * (~perf.stable[lost])[:, None]
        pred = self._to_pixels(project(pose_points(pose, model), cfg.camera_distance_iod, perf.offset), lost)
        h, w = channel.shape
        reach = int(np.ceil(cfg.search_radius_iod * perf.iod_px))
        # a stable marker moves only with the head: it is where the pose puts it (the drift check's
        # bound) when at least 4 others fix the pose, and not all on one line (the eye corners alone
        # leave the pitch free, so the nose tip gets the full reach)
        fixers = perf.face0[perf.stable & found]
        spread = np.linalg.svd(fixers - fixers.mean(0), compute_uv=False) if len(fixers) >= 4 else np.zeros(2)
        well_posed = len(fixers) >= 4 and spread[1] >= MIN_POSE_SPREAD * spread[0]
        stable_reach = MAX_POSE_RESIDUAL_IOD * perf.iod_px if well_posed else reach
        others = pos[found]
        anchors = np.vstack([others, pred])
        owner = np.concatenate([np.full(len(others), -1), np.arange(len(lost))])
        for k, i in enumerate(lost):
            px, py = pred[k]
            r = float(perf.radius[i])
            pad = reach + int(np.ceil(2 * r)) + 3
            x0, y0 = max(int(px) - pad, 0), max(int(py) - pad, 0)
            x1, y1 = min(int(px) + pad + 1, w), min(int(py) + pad + 1, h)
            if x1 - x0 < 8 or y1 - y0 < 8:
                continue
            patch = channel[y0:y1, x0:x1]
            ksize = 2 * int(np.ceil(2 * r)) + 3
            tophat = cv2.morphologyEx(patch, cv2.MORPH_BLACKHAT, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (ksize, ksize)))
            levels = []
            for level in SEARCH_LEVELS:
                binary = (tophat >= level * cfg.min_contrast_ratio * perf.contrast[i]).astype(np.uint8)
                n, labels, stats, cents = cv2.connectedComponentsWithStats(binary, connectivity=8)
                if n <= 1:
                    break
                cand = cents[1:] + (x0, y0)
                areas = stats[1:, cv2.CC_STAT_AREA]
                d = np.linalg.norm(cand - pred[k], axis=1)
                plausible = (d <= (stable_reach if perf.stable[i] else reach)) & (areas >= 0.3 * perf.area[i]) & (areas <= 3.0 * np.pi * (2 * r) ** 2)
                if plausible.any():
                    nearest = owner[np.argmin(np.linalg.norm(cand[:, None] - anchors[None], axis=2), axis=1)]
                    plausible &= nearest == k
                if plausible.any() and len(others):
                    near_other = np.min(np.linalg.norm(cand[:, None] - others[None], axis=2), axis=1) < 0.5 * perf.min_gap_px
                    plausible &= ~near_other
                # a dot, not a piece of a crease or the lip slit: an ellipse no more elongated than a
                # dot seen from the side
                if plausible.any():
                    ids = np.flatnonzero(plausible) + 1
                    plausible[ids - 1] = dot_shaped(blob_shapes(tophat, labels, stats, ids), min_fill=SEARCH_MIN_FILL)
                levels.append((cand, plausible, d))
            if levels and self._take_candidate(channel, pos, found, i, levels, pred[k]):
                others = np.vstack([others, pos[i][None]])

    def _take_candidate(self, channel, pos, found, i, levels, pred) -> bool:
        """Refine the plausible candidates of every binarisation level (``levels``: (candidates,
        plausible, distance to the prediction) each), all at once, and take the one that looks like
        marker ``i``'s dot and whose refined centre lies nearest its prediction ``pred`` (2,): it sets
        ``pos[i]`` and ``found[i]`` (in place). True when one did. (Nearest over all levels, not the
        nearest of the first level with one: a dot merged with the shadow beside it at the lowest
        level is cut apart only at a higher one, where a farther, wrong blob must not beat it.)"""
        perf = self._performer
        picks = [idx[np.argsort(d[idx], kind="stable")] for cand, plausible, d in levels for idx in [np.flatnonzero(plausible)]]
        if not any(len(p) for p in picks):
            return False
        points = np.vstack([cand[p] for (cand, _, _), p in zip(levels, picks)])
        near = np.where(found[perf.nearest[i], None], pos[perf.nearest[i]], FAR)
        c, contrast, area = refine_markers(
            channel, points, radius_px=float(perf.radius[i]), others=np.repeat(near[None], len(points), axis=0),
            iterations=SEARCH_REFINE_ITERATIONS, core=self.config.dot_core,
        )
        ok = np.all(np.isfinite(c), axis=1) & self._dot_ok(np.full(len(points), i), contrast, area)
        # a dot that opens into a dark region (beside the open mouth, or a notch of the background
        # that only looks like one) is taken only near where the marker is predicted
        near_pred = np.linalg.norm(c - pred, axis=1) <= OPEN_REACH_IOD * perf.iod_px
        if np.any(ok & ~near_pred):
            k = np.flatnonzero(ok & ~near_pred)
            ok[k] = self._ringed(channel, c[k], i)
        if not ok.any():
            return False
        dist = np.where(ok, np.linalg.norm(c - pred, axis=1), np.inf)
        k = int(np.argmin(dist))  # the first of equals: the lowest level's
        pos[i] = c[k]
        found[i] = True
        return True

    def _ringed(self, channel: np.ndarray, centres: np.ndarray, i: int) -> np.ndarray:
        """(n,) bool: candidate dots of marker ``i`` at ``centres`` (n, 2) that skin rings: at most
        :data:`MAX_OPEN_RAYS` of the rays out of each stay as dark as a dot (darker than the skin
        around it by half the dot's contrast in this light) from just past its rim to
        :data:`RING_RADII` ``[-1]`` dot radii."""
        perf = self._performer
        h, w = channel.shape
        pts = centres[:, None, None] + (RING_RADII * float(perf.radius[i]))[None, :, None, None] * _RAYS[None, None]
        x = np.clip(np.rint(pts[..., 0]).astype(np.int64), 0, w - 1)
        y = np.clip(np.rint(pts[..., 1]).astype(np.int64), 0, h - 1)
        ring = channel[y, x].astype(np.float64)  # (n, radii, rays)
        skin = np.percentile(ring[:, -1], 75, axis=1)
        light = getattr(self, "_light", 1.0)
        dark = ring < (skin - 0.5 * min(light, 1.0) * perf.contrast[i])[:, None, None]
        return dark.all(axis=1).mean(axis=1) <= MAX_OPEN_RAYS

    # -- output --------------------------------------------------------------------------------
    def _empty(self, t: float, status: str) -> FrameResult:
        n = len(FP_NAMES)
        return FrameResult(t, status, np.full((n, 2), np.nan), np.zeros(n, bool), np.zeros(n, bool), np.zeros((n, 3)))

    def _result(self, t: float, status: str, offsets: np.ndarray, pose: HeadPose) -> FrameResult:
        perf = self._performer
        n = len(FP_NAMES)
        markers = np.full((n, 2), np.nan)
        marked = np.zeros(n, bool)
        found = np.zeros(n, bool)
        marked[perf.marker_fp] = True
        found[perf.marker_fp] = self._found
        pos = self._pos
        if self._eccentricity is not None and self._found.any():
            pos = pos.copy()
            k = np.flatnonzero(self._found)
            expression = self._skin_expression() if self._eccentricity.skin is not None else None
            ecc = self._eccentricity_gain * self._eccentricity.offsets_px(self._pose, slice(None), expression)
            pos[k] -= ecc[k]
            # the next frame's head pose and expression are measured from the dots' centres too:
            # each marker's centroid less the change of its offset since the neutral
            self._ecc_shift = ecc - self._ecc0
        markers[perf.marker_fp[self._found]] = pos[self._found]
        # root joint: rotate about the rig point under the face-units origin, then translate
        translation = perf.pivot - pose.rotation @ perf.pivot + pose.translation * self.target_iod
        return FrameResult(t, status, markers, marked, found, offsets, pose.rotation.copy(), translation)


def _marker_sites(target, fps: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """(30, 3) rest positions of the target's marker sites (:mod:`tracking.sites`: dots sit beside
    creases, at other depths than their FPs) and (30, 3) the skin's normals under them where the
    target has a mesh with FP anchors; else the FPs and None."""
    if all(getattr(target, a, None) is not None for a in ("vertices", "faces", "fp_triangles", "fp_barycentric")):
        # by content: load_reference() and a reloaded rig file give equal rigs, not the same object
        key = _mesh_key(target.vertices, target.faces) + tuple(
            hash(np.ascontiguousarray(a).tobytes()) for a in (fps, target.fp_triangles, target.fp_barycentric))
        hit = _SITE_CACHE.get(key)
        if hit is not None:
            return hit
        try:
            sites = site_positions(target)
            normals = site_normals(target, sites)
        except (ValueError, IndexError):
            return np.asarray(fps, dtype=np.float64), None
        if len(_SITE_CACHE) > 8:
            _SITE_CACHE.clear()
        _SITE_CACHE[key] = (sites, normals)  # the search takes about half a second
        return sites, normals
    return np.asarray(fps, dtype=np.float64), None


def _mesh_key(vertices, faces) -> tuple:
    """Cache key of a mesh by its content (shape and bytes of its vertices and triangles)."""
    v, f = np.ascontiguousarray(vertices), np.ascontiguousarray(faces)
    return (v.shape, f.shape, hash(v.tobytes()), hash(f.tobytes()))


_SITE_CACHE: dict[tuple, tuple[np.ndarray, np.ndarray | None]] = {}
_SAMPLE_CACHE: dict[tuple, list] = {}

#: Radius, IODs, to which the target's skin under each marker site is sampled for the eccentricity
#: correction: twice the synthetic dots' (a performer's dots of up to 4 mm).
SAMPLE_RADIUS_IOD = 0.05
#: ... on a grid this fine, IODs: a tenth of the synthetic dots' radius (the predicted offsets
#: change by under 0.01 px on halving it; twice as coarse moves them by 0.05 px at the rims).
SAMPLE_STEP_IOD = 0.0025


def _target_dot_samples(target, sites: np.ndarray, target_iod: float) -> list | None:
    """The target's skin under each marker site, sampled to :data:`SAMPLE_RADIUS_IOD` for the
    eccentricity correction (:func:`tracking.eccentricity.dot_samples`); cached per mesh."""
    if getattr(target, "vertices", None) is None or getattr(target, "faces", None) is None:
        return None
    verts, faces = np.ascontiguousarray(target.vertices), np.ascontiguousarray(target.faces)
    key = _mesh_key(verts, faces) + (hash(np.asarray(sites).tobytes()), target_iod)
    samples = _SAMPLE_CACHE.get(key)
    if samples is None:
        samples = dot_samples(verts, faces, sites, SAMPLE_RADIUS_IOD * target_iod, step=SAMPLE_STEP_IOD * target_iod)
        _SAMPLE_CACHE.clear()
        _SAMPLE_CACHE[key] = samples
    return samples


def _target_skin(target) -> np.ndarray | None:
    """(n, 30) each target vertex's weight of each FP joint (:func:`tracking.eccentricity.fp_skin_weights`),
    or None for a target without skinning; cached per mesh."""
    joints, weights = getattr(target, "joints", None), getattr(target, "weights", None)
    if joints is None or weights is None or getattr(target, "vertices", None) is None:
        return None
    joints, weights = np.ascontiguousarray(joints), np.ascontiguousarray(weights)
    if joints.shape != weights.shape or len(joints) != len(target.vertices) or joints.max(initial=0) > len(FP_NAMES):
        return None
    key = _mesh_key(target.vertices, target.faces) + (hash(joints.tobytes()), hash(weights.tobytes()))
    skin = _SKIN_CACHE.get(key)
    if skin is None:
        skin = fp_skin_weights(joints, weights, len(FP_NAMES))
        _SKIN_CACHE.clear()
        _SKIN_CACHE[key] = skin
    return skin


_SKIN_CACHE: dict[tuple, np.ndarray] = {}


def _to_face(px: np.ndarray, origin: np.ndarray, iod_px: float) -> np.ndarray:
    """Pixels (x right, y down) to face units (x right, y up, IODs from the neutral centre)."""
    f = (np.asarray(px, dtype=np.float64) - origin) / iod_px
    f[..., 1] *= -1.0
    return f


def _from_face(face: np.ndarray, origin: np.ndarray, iod_px: float) -> np.ndarray:
    p = np.array(face, dtype=np.float64)
    p[..., 1] *= -1.0
    return p * iod_px + origin


#: Width of the neighbourhood that carries a hidden marker along, IODs: its nearest few markers.
NEIGHBOUR_SIGMA_IOD = 0.15


def _neighbour_weights(face: np.ndarray) -> np.ndarray:
    d2 = ((face[:, None] - face[None]) ** 2).sum(-1)
    g = np.exp(-d2 / (2 * NEIGHBOUR_SIGMA_IOD**2))
    np.fill_diagonal(g, 0.0)
    return g


#: Neighbours whose side of a refinement window is masked: the two nearest cover a marker between
#: two others on a lip line; a position this far off masks nothing.
NEAREST_OTHERS = 2
FAR = 1e7


def _nearest_others(points: np.ndarray) -> np.ndarray:
    """(m, k) indices of each point's k nearest other points (itself repeated when m <= k)."""
    d = np.linalg.norm(points[:, None] - points[None], axis=2)
    np.fill_diagonal(d, np.inf)
    k = min(NEAREST_OTHERS, max(len(points) - 1, 0))
    near = np.argsort(d, axis=1)[:, :k]
    return near if k == NEAREST_OTHERS else np.hstack([near, np.repeat(np.arange(len(points))[:, None], NEAREST_OTHERS - k, 1)])


def _median(a: np.ndarray) -> np.ndarray:
    """``np.median(a, axis=0)`` of a small array, without its overhead (a tenth of the time)."""
    s = np.sort(a, axis=0)
    k = len(s) // 2
    return s[k] if len(s) % 2 else 0.5 * (s[k - 1] + s[k])


def _min_gap(points: np.ndarray) -> float:
    d = np.linalg.norm(points[:, None] - points[None], axis=2)
    d[np.diag_indices(len(points))] = np.inf
    return float(d.min())


def _smooth(filt: OneEuroFilter, disp: np.ndarray, pose: HeadPose, t: float) -> tuple[np.ndarray, HeadPose]:
    """The expression displacements (m, 2) and the pose through a One Euro filter on (displacements,
    rotation vector, translation)."""
    rvec = cv2.Rodrigues(pose.rotation)[0].ravel()
    v = filt(np.concatenate([disp.ravel(), rvec, pose.translation]), t)
    n = disp.size
    rot = pose.rotation if np.array_equal(v[n : n + 3], rvec) else cv2.Rodrigues(v[n : n + 3])[0]
    return v[:n].reshape(disp.shape), HeadPose(rot, v[n + 3 :])
