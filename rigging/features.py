"""Lock feature points that sit on sharp features of the face onto those features.

After the dense warp (:mod:`rigging.refine`) every FP is where the reference's FP lands; FPs
defined by a sharp feature are then found again on the target itself, as ``tools/build_reference.py``
defined them on the reference, in a small frontal depth image of the mouth region in the reference
frame (the face looks down +Z, +Y up):

* the whole mouth: when the warp missed the lip line by more than :data:`SHIFT_MIN_IOD` (a long
  upper lip: a whole lip height; a long lower face: two), every mouth FP moves with it, and the
  chin and jaw points below it (:data:`FOLLOW_MOUTH`); the lip line is the widest crease crossing
  the midline within :data:`CREASE_BAND_IOD` (the nose base is a narrower one; a mesh border is no
  crease, :data:`CREASE_REACH_IOD`);
* mouth corners: the lateral ends of the lip line, a crease (or an open slit) followed sideways
  from the midline until it fades (:func:`trace_lip_line`; through a weak stretch on a coarse
  mesh, :data:`WEAK_SHARE`), moved as the template's own corner FP lies from the end this rule
  finds on the template (:func:`reference_corner_offsets`, :data:`CORNER_OFFSET_SHARE`);
* jaw points: straight below the (locked) mouth corner, the first skin facing down by more than
  45 degrees (:func:`lock_jaw`; off by default, :data:`LOCK_JAW`);
* chin: where the midline below the lower lip turns under the chin, at the template's own share
  of that drop (:func:`lock_chin_turn`, :func:`reference_chin_share`), only where the warp left
  the chin clearly higher (:data:`CHIN_TURN_MIN_MOVE_IOD`); the jaw points move with it
  (:data:`JAW_FOLLOWS_CHIN`);
* lip halfway points: moved by half their corner's correction (:data:`FOLLOW_CORNER`); the
  reference's own rule (most anterior point of the lip, :func:`lip_points`) and a chin rule
  (:func:`lock_chin`) are here but off, measured worse (:data:`LOCK_LIPS`, :data:`LOCK_CHIN`).

The lips' FPs that these rules move across the face, their depth unchanged, then take the change
of the front-most surface's depth between where they were and where they went
(:func:`follow_front_depth`, :data:`DEPTH_FOLLOWS`), so that they are snapped to the front of the
lips rather than to whatever lies nearest behind them.

A rule only moves an FP when its feature is clearly found near the warp's estimate (the chin's:
within :data:`CHIN_TURN_MAX_MOVE_IOD`); otherwise the warp's estimate stays.

All lengths are fractions of the reference IOD, since the target is in the reference frame.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from rigging.depth import depth_patch, faces_touching, rasterize_depth
from rigging.rig import fp_index

#: Pixel size of the mouth depth image: 0.3 mm on an adult (IOD ~ 87 mm).
PIXEL_IOD = 0.0035
#: Half width and half height of the mouth depth image around the warped mouth centre.
HALF_WIDTH_IOD = 0.3
HALF_HEIGHT_IOD = 0.35
#: The lip line is a crease: its depth lies below the mean of the surface this far above and below
#: (about 1 mm) ...
CREASE_OFFSET_IOD = 0.0105
#: ... by at least this much (about 0.9 mm); the crease's lateral end, where it fades below this, is
#: the mouth corner (measured on the dev faces: the ends agree with the true corners to ~1 mm).
CREASE_DEPTH_IOD = 0.01
#: The crease is searched this far above and below the warped lip midline midpoint: the warp can
#: miss a long upper lip by a whole lip height (0.1 IOD), a long lower face by twice that ...
CREASE_BAND_IOD = 0.3
#: ... where other creases lie too (the nose base, the mentolabial fold): each one in the band is
#: followed sideways and the lip line is the widest (the nose base spans ~0.1-0.15 IOD, the lip line
#: ~0.5); creases within this share of the widest width count as tied, and the nearest one wins.
CREASE_TIE = 0.8
#: A crease at the midline whose deepest row lies less than this share of :data:`CREASE_DEPTH_IOD`
#: below the nearer of the surface :data:`CREASE_OFFSET_IOD` above its rows and below them (past
#: any hole they touch: an open slit) is a step, not a crease, and loses to any crease that is
#: not: a short chin's lower edge over the neck is as wide as the lip line, and lies below the mean
#: of its sides too (seed 11002: the mouth moved onto it, FP error 16 %). Measured on 120 dev
#: targets (seeds 11010-11039 x base, decimated, re-tessellated, face mask): every true lip line is
#: at least 0.25 deep this way; 67 of the 86 other creases (nose bases, chin edges) are not above 0.
STEP_SIDE_SHARE = 0.0
#: A step whose deepest row lies more than this share of :data:`CREASE_DEPTH_IOD` behind the
#: nearer of its sides (a drop, not a lip over the other) is no lip line at all: a chin's lower
#: edge over the neck (seed16688/base, an old asian face with a short, weak-chinned lower face: its
#: lip crease too shallow to follow, the mouth moved 0.23 IOD down onto the chin's edge, FP error
#: 13.9 %). Measured on 285 fresh targets (seeds 16500-16600, 11 kinds of mesh, one ethnicity
#: alone for 125): the 287 candidates at the true lip line lay at -0.74 or above, 7 of the 214
#: others (chin edges, nose bases) below -1.5.
STEP_MIN_SIDES = -1.5
#: A crease needs skin within this distance above it and below it (an open slit's lips); else it is a
#: border of the mesh (:func:`crease_strength`).
CREASE_REACH_IOD = 0.1
#: A lip line at least this wide (IOD) is clearly the mouth: the mouth FPs may then move with it by up
#: to :data:`LINE_MAX_MOVE_IOD` (the warp's whole-mouth error), not just :data:`CORNER_MAX_MOVE_IOD`.
CONFIDENT_WIDTH_IOD = 0.3
LINE_MAX_MOVE_IOD = 0.3
#: A lip line shorter than this share of the distance between the mouth corners the registration
#: found is another crease (the nose's base above a lip line too shallow to follow: seeds
#: 14023/decimated_2k/cm_rotated, 14053/decimated_2k/m, 14083/decimated_2k/cm_moved, 0.58-0.61,
#: their whole mouth moved 0.15-0.2 IOD up, FP error 6.9-8.1 %), and no lip line is used. On 144
#: fresh targets (14000-14011 x the bench's 6 variants, 14070-14081 x 6 others) the lip lines found
#: measured 0.83 to 1.2 (the narrowest mouth: seed14079, 0.39 IOD).
LINE_MIN_SHARE = 0.72
#: A lip line joined from creases beside the midline (:func:`_beside_midline`) that would move the
#: whole mouth more than this (IOD) is the nose's base, whose halves lie ~0.25 IOD above a lip
#: line too shallow at the middle to follow (seeds 15032/base and 15070/decimated_2k: the mouth
#: moved 0.23-0.27 IOD up onto it, FP error 8.6 %); no lip line is used. Of the 240 fresh targets
#: (15040-15159) measured, 4 had a joined line: the other 3 the true lip line, none moving the
#: mouth; seed13060/subdivided_100k's (the reason for joining) moves it 0.065.
JOINED_MAX_SHIFT_IOD = 0.15
#: ... and followed sideways, column by column, moving at most this many pixels up or down per column.
CREASE_STEP_PX = 2
#: The crease may fade for up to this many columns (about 1 mm) and go on (a coarse mesh's facets).
CREASE_GAP_PX = 3
#: A coarse mesh's lip line fades between its vertices for longer than that: the crease goes on where
#: a weak valley (at least this share of :data:`CREASE_DEPTH_IOD`) leads, within this length (IOD),
#: to where it is strong again; its ends are still where it fades below the full depth. 0.1 IOD
#: measured too short on decimated faces (seed16731/decimated_2k, seed16327/decimated_2k: their lip
#: lines weak for 0.14 IOD on one side, only 0.18 IOD of them was followed, and the nose's base, 0.4
#: IOD wide, was taken for the lip line: FP error 11.1 and 9.8 %, with 0.2 IOD 1.9 and 3.2 %; 600
#: other fresh targets unchanged but one, by 0.2 %).
WEAK_SHARE = 0.5
WEAK_BRIDGE_IOD = 0.2
#: Where no crease or step crosses the midline at :data:`CREASE_DEPTH_IOD`, the lip line is one at
#: this share of that depth (a crease before a step, as at full depth), if it is
#: :data:`CONFIDENT_WIDTH_IOD` wide (thin lips pressed together: seed16688/base's lip line, the
#: upper lip a little in front of the lower, was 0.6-0.77 deep over its middle).
WEAK_LINE_SHARE = 0.5
#: A line found and refused as another crease (the nose's base: :data:`LINE_MIN_SHARE`,
#: :data:`JOINED_MAX_SHIFT_IOD`; the fold below the lower lip: :data:`CHIN_GAP_MIN_IOD`) gives way
#: to a shallow one (:data:`WEAK_LINE_SHARE`) across the midline at least this many pixels from it,
#: if there is one that passes the same tests: a 1-year-old's upper lip overhanging the lower hides
#: the slit's crease in the front view, all but a shallow kink (seed20347 at 1 year: 0.67 of
#: :data:`CREASE_DEPTH_IOD` at the midline; the fold 0.16 IOD below it, or on the face mask the
#: nose's base, taken and refused, no line used: the mouth 8-10 % IOD high). Measured on fresh
#: 1-year-olds (seeds 20340-20359 x the bench's 6 variants): 10 changed, all better, FP p90 4.11 ->
#: 3.95 %, lip bleed 559 -> 113, weight error 0.0653 -> 0.0626; the bench's 1-year-olds (12000-12019
#: x 6): 9 changed (4 better, 5 worse by 0.1 %), median the same, lip bleed 148 -> 147; the bench's
#: 240 adult targets and 132 adult ones of 11 mesh kinds (20260-20271) the same FPs. Held out,
#: with FOLD_FAR_IOD and FOLD_TRIES: 1-year-olds 20540-20559 x 6, 13 changed (5 better by up to
#: 0.51 %, 8 worse by up to 0.14 %), median 2.60 -> 2.57 %, deformation ratio 1.108 -> 1.098, lip
#: bleed 141 -> 142; 6-year-olds 20560-20579 x 6 the same.
FOLD_CLEARANCE_PX = 4
#: ... where the line refused lies farther than this (IOD) above or below the warped mouth's lip
#: line (a refused line at the warped mouth may be the lip line itself, as seed20520's at 1 year,
#: 0.004 IOD from it, refused as too short for its mouth: the shallow line 0.13 IOD below it is the
#: fold, 1.0 -> 4.6 % and lip bleed 0 -> 73 with it; seed20504's 6-year-old face decimated, 4.2 ->
#: 11.1 %), and only a shallow one nearer the warped mouth than the line refused (FOLD_NEARER_ONLY).
FOLD_FAR_IOD = 0.15
FOLD_NEARER_ONLY = True
#: ... trying at most this many shallow lines in turn (a crease before a step, as
#: :func:`trace_lip_line` prefers; 1: the first alone): seed20524 at 1 year, its nose's base
#: refused, the fold under its lower lip a crease and its slit a step 0.6 IOD wide: lip bleed 51,
#: 81 and 82 -> 0 on its face crop, mixed winding and scan holes, weight error 0.077-0.091 ->
#: 0.057-0.073, deformation ratio 1.24 -> 1.19, but FP error 3.2-3.5 -> 3.6-4.0 % (its lips'
#: midline FPs 5 % IOD high -> 3 % low, its corners, at the step's ends, 1 -> 10 % low). No other
#: change on 432 targets of 1- and 6-year-olds (seeds 12000-12019, 20340-20359, 20500-20531).
FOLD_TRIES = 3
#: ... the lines at full depth that lost to the one refused tried first, then the shallow ones: a
#: crease beats a step crossing the midline, and the crease may be the nose's base (seed20831 at 1
#: year: its upper lip overhangs the lower by 0.11 IOD, the slit a step 0.5 IOD wide at the warped
#: mouth; the nose's base refused, the shallow line 0.18 IOD above the mouth was taken and the
#: lower face followed it: 10.55 -> 2.17 % on its base and bust, lip bleed 189 -> 12 and 190 -> 4).
#: Fresh 1-year-olds (20820-20839 x the bench's 6 variants): 7 changed, all better, max 10.55 ->
#: 6.59 %, lip bleed 1432 -> 1069; the bench's 1-year-olds (12000-12019 x 6) 9 changed, 6 better
#: by more than 0.02 %, none worse; 20340-20359 x 6, 5 changed, 4 better, none worse; 20540-20559
#: x 6, 9 changed, 4 better, 1 worse (seed20556's decimated face, 3.88 -> 3.96 %); 6-year-olds
#: (20500-20519 x 6) and the bench's 240 adult targets the same FPs.
FOLD_FULL_FIRST = True
#: The corner's depth: the deepest surface within this many pixels (about 1 mm) of the crease's
#: end (the true corner lies in the commissure, behind the surface seen from the front) ...
CORNER_WINDOW_PX = 3
#: ... but no deeper than this behind the front-most one there (not the mouth's inside through a hole).
CORNER_MAX_DEPTH_IOD = 0.05
#: The lip line's height at the midline above the midpoint of the two lip midline FPs: measured on
#: each reference by :func:`reference_line_offset`; this value only where that finds no line (the
#: built-in reference measures -0.014, its registration template -0.010).
LINE_OFFSET_IOD = -0.016
#: The mouth follows its lip line only when the warp missed it by more than this (IOD).
SHIFT_MIN_IOD = 0.03
#: ... unless that would put the upper lip's midpoint less than this far (IOD) below the nose tip:
#: then the crease found is the nose's base (on 100 generated faces the least drop from the nose
#: tip to the upper lip was 0.098 IOD, the median 0.26; seed 9016 decimated shifted its mouth
#: 0.23 IOD up onto the nose base, FP error 9.0 %). Only for a step (:data:`STEP_SIDE_SHARE`),
#: as a nose's base is; a crease is the lip line however near the warped nose tip.
NOSE_GAP_MIN_IOD = 0.06
#: A lip line this little (IOD) above the warped chin, or below it, is the fold under the lower lip
#: (where the warped chin lies below the lip midline FPs' midpoint, as on a face):
#: a 1-year-old's upper lip may hide the slit in the front view (seed19934's bust and
#: re-tessellated variant: the mouth moved 0.23-0.24 IOD down onto the fold, level with the warped
#: chin, FP error 8.4 %); no lip line is used. On 517 fresh targets (seeds 19800-19949 at 1 year,
#: 19950-19989 at 6 years, 19850-19899 adults, 2-3 variants each) the true lip line lay 0.136 IOD
#: or more above the warped chin (the median 0.29), the wrong lines found -0.01 (seed19934),
#: 0.11 (seed19359, not caught), 0.14 and 0.22. Against no such test: seed19934's two targets
#: 8.46 -> 2.91 % and 8.38 -> 4.16 % (lip bleed 100 -> 0 on the bust); no other change to the bit
#: on the bench's 240 adult and 120 1-year-old targets, 165 adult ones of 11 mesh kinds (seeds
#: 19250-19264), 1-year-olds 19300-19329 x 4, 19750-19779 x 4, 19800-19849 x 3, 19900-19949 x 2
#: and 6-year-olds 19400-19429 x 4, 19780-19799 x 4.
CHIN_GAP_MIN_IOD = 0.1
#: The FPs that move with the lip line.
MOUTH_FPS = ("mouth_corner_l", "mouth_corner_r", "lip_upper_mid", "lip_lower_mid", "lip_upper_l", "lip_upper_r",
             "lip_lower_l", "lip_lower_r")
#: The corner found (the lip line's end seen from the front) is moved by this share (x, y, z) of
#: the template's own corner offset (:func:`reference_corner_offsets`: its corner FP minus the one
#: this rule finds on it, in IOD; 0.9 % behind on the default human, 5.7 % behind and 2.1 % above
#: on the african one, whose full lips hide the commissure, 2.5 % behind and 3.3 % inward on the
#: 1-year-old). Measured on the bench's 240 targets (seeds 12000-12039 x 6 variants): FP median /
#: p90 / max 1.56 / 2.73 / 4.73 -> 1.52 / 2.66 / 4.67 %, the corners 1.92 and 1.73 -> 1.04 and
#: 1.05 %, the paper's error 0.243 -> 0.231, lip bleed 183 -> 189; z alone 1.53 / 2.68 / 4.70 %,
#: bleed 185. Fresh african faces (seeds 17330-17344, base and decimated): corners 6.43 -> 2.20 %,
#: FP median 2.27 -> 1.94 %; 60 fresh ones of the usual mix 1.32 -> 1.01 % and 1.66 -> 1.64 %.
CORNER_OFFSET_SHARE = np.array([1.0, 1.0, 1.0])
#: A crease end is accepted as a mouth corner only within this distance of the warp's estimate.
CORNER_MAX_MOVE_IOD = 0.08
#: The most anterior lip point is searched this far above / below the lip line.
LIP_SPAN_IOD = 0.12
#: Which lip halfway points are moved onto the most anterior point of their lip in the column
#: halfway to the corner (the reference's definition). Measured on the dev faces, neither gains
#: over following the corner (:data:`FOLLOW_CORNER`): the true upper points sit ~3 % IOD below
#: the upper lip's most anterior point, so the rule is off.
LOCK_LIPS: tuple[str, ...] = ()
#: Lip halfway points that follow their corner's correction by half (in x and y), as a point halfway
#: between the midline and the corner does (dev faces: upper 3.5 -> 3.1 %, lower 2.1 -> 1.8 % IOD).
FOLLOW_CORNER: tuple[str, ...] = ("upper", "lower")
#: The FP names :data:`FOLLOW_CORNER` may move.
FOLLOW_CORNER_FPS = tuple(f"lip_{lip}_{side}" for lip in FOLLOW_CORNER for side in ("l", "r"))
#: A lip halfway point is accepted only within this distance of the warp's estimate.
LIP_MAX_MOVE_IOD = 0.06


@dataclass
class MouthImage:
    """A frontal depth image of the mouth region (reference frame)."""

    depth: np.ndarray  # (H, W), NaN where no surface
    x0: float  # x of column 0's centre
    y0: float  # y of row 0's centre
    pixel: float

    def xy(self, i: float, j: float) -> tuple[float, float]:
        """Pixel (row, column), fractional -> (x, y)."""
        return self.x0 + j * self.pixel, self.y0 - i * self.pixel

    def col(self, x: float) -> float:
        """x -> fractional column."""
        return (x - self.x0) / self.pixel


def render_mouth(vertices: np.ndarray, faces: np.ndarray, centre: np.ndarray, iod: float) -> MouthImage:
    """Depth image of the triangles near ``centre`` (x, y), :data:`PIXEL_IOD` per pixel.

    Parameters
    ----------
    vertices : (n, 3) float64
        Target vertices in the reference frame.
    faces : (m, 3) int64
    centre : (2,) or (3,) float
        Mouth centre; only its x and y are used.
    iod : float
        Reference IOD (the frame's length unit).

    Returns
    -------
    MouthImage
    """
    pix = PIXEL_IOD * iod
    hw, hh = HALF_WIDTH_IOD * iod, HALF_HEIGHT_IOD * iod
    cx, cy = float(centre[0]), float(centre[1])
    depth = depth_patch(vertices, faces, (cx, cy), hw, hh, pix)
    return MouthImage(depth, cx - hw + 0.5 * pix, cy + hh - 0.5 * pix, pix)


def crease_strength(img: MouthImage, iod: float) -> np.ndarray:
    """(H, W) how far each pixel lies below the mean of the surface :data:`CREASE_OFFSET_IOD` above
    and below it (positive in a horizontal crease; holes count as very deep)."""
    d = img.depth
    floor = np.nanmin(d) - iod if np.isfinite(d).any() else 0.0
    d = np.where(np.isfinite(d), d, floor)
    k = max(1, int(round(CREASE_OFFSET_IOD / PIXEL_IOD)))
    s = np.zeros_like(d)
    s[k:-k] = 0.5 * (d[:-2 * k] + d[2 * k:]) - d[k:-k]
    # A crease has skin on both sides: not within CREASE_REACH_IOD above, or not below, it is the
    # mesh's border (a cropped face, a mask's edge), which the hole-as-deep rule would make a crease
    # as wide as the mesh. An open slit has its lips above and below.
    fin = np.isfinite(img.depth)
    r = max(1, int(round(CREASE_REACH_IOD / PIXEL_IOD)))
    c = np.vstack([np.zeros((1, fin.shape[1]), dtype=np.int64), np.cumsum(fin, axis=0)])  # c[i] = rows < i
    h = fin.shape[0]
    i = np.arange(h)
    above = c[i] - c[np.maximum(i - r, 0)]  # finite in rows i - r .. i - 1
    below = c[np.minimum(i + 1 + r, h)] - c[i + 1]  # finite in rows i + 1 .. i + r
    s[(above == 0) | (below == 0)] = 0.0
    return s


def trace_lip_line(img: MouthImage, iod: float, mid_xy: np.ndarray, *, info: dict | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Find the lip line: every crease crossing the midline within :data:`CREASE_BAND_IOD` of
    ``mid_xy`` is followed sideways (:func:`follow_crease`), and so is the widest crease on each
    side of it within :data:`MIDLINE_GAP_IOD` (lips pressed flat together at the midline, or a
    crease too shallow there: :func:`_beside_midline` joins such halves); the widest of these wins
    (:data:`CREASE_TIE`), and any crease beats a step crossing the midline.

    Returns
    -------
    (cols, rows, ends) : the columns the crease covers (contiguous), its row in each, and its two
        sub-pixel end columns (left, right: where the strength falls below :data:`CREASE_DEPTH_IOD`);
        None when there is no crease at the midline.

    ``info`` (optional) receives ``candidates`` (each crease's (y, width, depth below its sides
    over :data:`CREASE_DEPTH_IOD`)), ``step``: whether the line found is only a step in depth
    (no candidate passed :data:`STEP_SIDE_SHARE`), and ``joined`` when the line is two halves.
    """
    s = crease_strength(img, iod)
    h, w = s.shape
    jm = int(round(img.col(mid_xy[0])))
    if not 0 <= jm < w:
        return None
    lines = _column_creases(img, s, iod, mid_xy, jm)
    if info is not None:
        info["candidates"] = [(img.xy(c[4], jm)[1], c[0] * PIXEL_IOD, c[5]) for c in lines]
    lines = [c for c in lines if _not_a_drop(c)]
    creases = [c for c in lines if c[3]]
    beside = _beside_midline(img, s, iod, mid_xy, jm, creases)
    if beside is not None:
        cols, rows, ends = beside
        row = rows[jm - cols[0]]
        creases.append((ends[1] - ends[0], abs(row - _band_rows(img, mid_xy)[0]), beside, True, row, np.nan))
    if creases:
        line = _pick_crease(creases, info)
        if info is not None and line is beside:
            info["joined"] = True
        return line
    if lines:
        return _pick_crease(lines, info)
    # No crease or step at full depth crosses the midline: a shallow one as wide as a mouth is the
    # lip line (WEAK_LINE_SHARE).
    return weak_lip_line(img, iod, mid_xy, info=info, strength=s)


def weak_lip_line(img: MouthImage, iod: float, mid_xy: np.ndarray, *, info: dict | None = None,
                  strength: np.ndarray | None = None, not_rows: list | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The shallow lip line (:data:`WEAK_LINE_SHARE`) crossing the midline, at least
    :data:`CONFIDENT_WIDTH_IOD` wide, as :func:`trace_lip_line` returns it; with ``not_rows``, none
    crossing the midline column within :data:`FOLD_CLEARANCE_PX` of those rows."""
    s = crease_strength(img, iod) if strength is None else strength
    weak = [c for c in _midline_lines(img, s / WEAK_LINE_SHARE, iod, mid_xy, not_rows or ())
            if c[0] * PIXEL_IOD >= CONFIDENT_WIDTH_IOD]
    if not weak:
        return None
    if info is not None:
        info["weak"] = True
    return _pick_crease(weak, info)


def other_lip_line(img: MouthImage, iod: float, mid_xy: np.ndarray, *, strength: np.ndarray,
                   not_rows: list, info: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The line at full depth (:data:`CREASE_DEPTH_IOD`) crossing the midline, as
    :func:`trace_lip_line` picks among them (a crease before a step), none within
    :data:`FOLD_CLEARANCE_PX` of ``not_rows`` at the midline column (:data:`FOLD_FULL_FIRST`)."""
    lines = _midline_lines(img, strength, iod, mid_xy, not_rows)
    return _pick_crease(lines, info) if lines else None


def _midline_lines(img: MouthImage, s: np.ndarray, iod: float, mid_xy: np.ndarray, not_rows) -> list:
    """The candidates of :func:`_column_creases` at the midline column of strength ``s``, drops
    left out (:func:`_not_a_drop`), and any crossing the midline within :data:`FOLD_CLEARANCE_PX`
    of ``not_rows``; empty where the midline is outside the image."""
    jm = int(round(img.col(mid_xy[0])))
    if not 0 <= jm < s.shape[1]:
        return []
    return [c for c in _column_creases(img, s, iod, mid_xy, jm)
            if _not_a_drop(c) and not any(abs(c[4] - r) <= FOLD_CLEARANCE_PX for r in not_rows)]


def _not_a_drop(c: tuple) -> bool:
    """Whether a candidate of :func:`_column_creases` is a crease, or a step no deeper behind its
    sides than :data:`STEP_MIN_SIDES` (not a chin's edge over the neck)."""
    return bool(c[3] or c[5] >= STEP_MIN_SIDES)


def _beside_midline(img: MouthImage, s: np.ndarray, iod: float, mid_xy: np.ndarray, jm: int, traced: list
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The lip line from the creases beside the midline column ``jm`` (within
    :data:`MIDLINE_GAP_IOD`, other than the ``traced`` ones that cross it): on each side the widest
    (a crease nearer the midline may be the nose's base: seed14023/decimated_2k/cm_rotated, whose
    lip crease was just too shallow for 4 columns each side of the midline); one that goes on past
    the midline (bridged) is the whole line, else the two are joined (:func:`_join_halves`);
    None when there is neither."""
    h, w = s.shape
    reach = int(round(MIDLINE_GAP_IOD / PIXEL_IOD))
    # Columns with nothing over the threshold within the band have no crease (skipped), and the
    # image's floor for holes is the same for every column.
    _, lo, hi = _band_rows(img, mid_xy)
    if hi <= lo:
        return None
    any_crease = (s[lo:hi] >= CREASE_DEPTH_IOD * iod).any(0)
    floor = float(np.nanmin(img.depth)) - iod if np.isfinite(img.depth).any() else None
    halves = []
    for step in (-1, 1):
        found: list = []
        for o in range(1, reach + 1):
            j = jm + step * o
            if not 0 <= j < w:
                break
            if any_crease[j]:
                found += _column_creases(img, s, iod, mid_xy, j, creases_only=True, traced=traced + found,
                                         floor=floor)
        if found:
            halves.append(_pick_crease(found, None))
    for half in halves:
        if half[0][0] <= jm <= half[0][-1]:
            return half
    return _join_halves(halves[0], halves[1], jm) if len(halves) == 2 else None


#: Where no crease crosses the midline, a crease within this distance (IOD) of it on each side is
#: looked for, and the two are joined into one lip line if they meet at about the same height
#: (:data:`JOIN_ROWS_IOD`). seed13060/subdivided_100k: a smoothing subdivision closed the slit's
#: middle 0.1 IOD flat, no lip line was found, and 1525 upper-lip vertices took lower-lip weight.
MIDLINE_GAP_IOD = 0.1
#: ... the most the two halves' inner ends may differ in height (IOD).
JOIN_ROWS_IOD = 0.03


def _band_rows(img: MouthImage, mid_xy: np.ndarray) -> tuple[float, int, int]:
    """(row of ``mid_xy``'s height, first row, end row) of the band :data:`CREASE_BAND_IOD` around
    it in which creases are looked for."""
    im = (img.y0 - mid_xy[1]) / img.pixel
    band = int(round(CREASE_BAND_IOD / PIXEL_IOD))
    return im, max(int(im) - band, 0), min(int(im) + band + 1, img.depth.shape[0])


def _column_creases(img: MouthImage, s: np.ndarray, iod: float, mid_xy: np.ndarray, jm: int, *,
                    creases_only: bool = False, traced: list = (), floor: float | None = None) -> list:
    """The creases crossing column ``jm`` within :data:`CREASE_BAND_IOD` of ``mid_xy``'s height,
    each followed sideways: (width, rows from the mid height, line, is a crease (not a step), row,
    depth below its sides over the threshold). ``creases_only``: steps are left out (and not
    followed). ``traced``: creases found before (as this returns them); one passing within a
    pixel of a candidate's row at ``jm`` is that candidate, which is left out. ``floor``: the
    image's ``np.nanmin(img.depth) - iod``, if the caller has it."""
    h, w = s.shape
    thr = CREASE_DEPTH_IOD * iod
    im, lo, hi = _band_rows(img, mid_xy)
    if hi <= lo:
        return []
    col = s[lo:hi, jm]
    # One candidate per crease: the strongest row of each run of rows above the threshold.
    above = np.r_[False, col >= thr, False]
    starts, stops = np.flatnonzero(~above[:-1] & above[1:]), np.flatnonzero(above[:-1] & ~above[1:])
    # Each candidate's deepest point lies below the nearer of the surface just above and just
    # below its rows (the crease's own test uses the mean of its sides): a step down in depth (the
    # chin's lower edge over the neck, the nose's base over the lip) is no crease, though below the
    # mean of its sides. Holes (an open slit) count as deep, as in the strength.
    hole = ~np.isfinite(img.depth[:, jm])
    if (~hole).any():
        fill = np.nanmin(img.depth) - iod if floor is None else floor
    else:
        fill = 0.0
    d = np.where(hole, fill, img.depth[:, jm])  # as the strength's
    k = max(1, int(round(CREASE_OFFSET_IOD / PIXEL_IOD)))
    lines = []
    for a, b in zip(starts, stops):
        i0 = lo + a + int(np.argmax(col[a:b]))
        ra, rb = lo + a, lo + b - 1  # the crease's rows, and any hole they touch (an open slit)
        while ra > 0 and hole[ra - 1]:
            ra -= 1
        while rb < h - 1 and hole[rb + 1]:
            rb += 1
        sides = min(d[max(ra - k, 0)], d[min(rb + k, h - 1)]) - d[ra:rb + 1].min()
        crease = sides > STEP_SIDE_SHARE * thr
        if creases_only and not crease:
            continue
        if any(c[2][0][0] <= jm <= c[2][0][-1] and abs(c[2][1][jm - c[2][0][0]] - i0) <= 1 for c in traced):
            continue
        line = follow_crease(s, i0, jm, thr)
        lines.append((line[2][1] - line[2][0], abs(i0 - im), line, crease, i0, sides / thr))
    return lines


def _pick_crease(lines: list, info: dict | None):
    """The lip line among a column's creases: creases before steps, then the widest (within
    :data:`CREASE_TIE`), then the nearest the mid height."""
    if any(c[3] for c in lines):
        lines = [c for c in lines if c[3]]
    if info is not None:
        info["step"] = not lines[0][3]
    widest = max(c[0] for c in lines)
    tied = [c for c in lines if c[0] >= CREASE_TIE * widest]
    return min(tied, key=lambda c: c[1])[2]


def _join_halves(left: tuple, right: tuple, jm: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """One lip line from a crease left of column ``jm`` and one right of it (as
    :func:`follow_crease` gives them), the rows across the gap between them interpolated; None when
    either reaches the midline (the caller takes such a half whole) or they meet at different
    heights."""
    (lc, lr, le), (rc, rr, re_) = left, right
    if lc[-1] >= jm or rc[0] <= jm:
        return None
    if abs(lr[-1] - rr[0]) * PIXEL_IOD > JOIN_ROWS_IOD:
        return None
    gap = np.arange(lc[-1] + 1, rc[0])
    t = (gap - lc[-1]) / float(rc[0] - lc[-1])
    cols = np.r_[lc, gap, rc]
    rows = np.r_[lr, lr[-1] + t * (rr[0] - lr[-1]), rr]
    return cols, rows, np.array([le[0], re_[1]])


def follow_crease(s: np.ndarray, i0: int, jm: int, thr: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Follow the crease through pixel (``i0``, ``jm``) of the strength image ``s`` both ways,
    column by column (:data:`CREASE_STEP_PX`, :data:`CREASE_GAP_PX`); returns (cols, rows, ends)."""
    h, w = s.shape
    rows = {jm: float(i0)}
    ends = {}
    for step in (1, -1):
        i, j = i0, jm  # last column with a crease, and its row
        gap = 0
        end = float(j)
        while True:
            jn = j + step * (gap + 1)
            if not 0 <= jn < w:
                ends[step] = float(j)
                break
            a, b = max(i - CREASE_STEP_PX, 0), min(i + CREASE_STEP_PX + 1, h)
            inext = a + int(np.argmax(s[a:b, jn]))
            if s[inext, jn] >= thr:
                for jg in range(j + step, jn + step, step):  # bridge the gap at the last row
                    rows[jg] = float(i if jg != jn else inext)
                i, j, gap = inext, jn, 0
                continue
            if gap == 0:
                # Sub-pixel end, should the crease stop here: where its strength crosses the threshold.
                s0, s1 = s[i, j], s[inext, jn]
                end = j + step * float(np.clip((s0 - thr) / max(s0 - s1, 1e-30), 0.0, 1.0))
            gap += 1
            if gap > CREASE_GAP_PX:
                resume = _weak_bridge(s, i, j, step, thr)
                if resume is None:
                    ends[step] = end
                    break
                for jg, ig in resume:
                    rows[jg] = float(ig)
                j, i = resume[-1]
                gap = 0
    cols = np.array(sorted(rows))
    return cols, np.array([rows[c] for c in cols]), np.array([ends[-1], ends[1]])


def _weak_bridge(s: np.ndarray, i: int, j: int, step: int, thr: float) -> list[tuple[int, int]] | None:
    """From the crease's last column ``j`` (row ``i``), follow a weak valley (strength at least
    :data:`WEAK_SHARE` of ``thr``) sideways for up to :data:`WEAK_BRIDGE_IOD`; the (column, row)
    path up to where the crease is strong again, or None if it does not come back (its end stays)."""
    h, w = s.shape
    path = []
    for _ in range(int(round(WEAK_BRIDGE_IOD / PIXEL_IOD))):
        jn = j + step
        if not 0 <= jn < w:
            return None
        a, b = max(i - CREASE_STEP_PX, 0), min(i + CREASE_STEP_PX + 1, h)
        i = a + int(np.argmax(s[a:b, jn]))
        j = jn
        if s[i, j] < WEAK_SHARE * thr:
            return None
        path.append((j, i))
        if s[i, j] >= thr:
            return path
    return None


def corner_from_line(img: MouthImage, rows: np.ndarray, cols_end: float, side: float, iod: float,
                     n_last: int = 3) -> np.ndarray:
    """(x, y, z) of the crease's end on ``side``: its sub-pixel end column, the mean row of its last
    ``n_last`` columns, and the depth of the crease's bottom in its last column (the corner lies in
    the commissure, behind the surface seen from the front beyond the crease's end)."""
    last = rows[-n_last:] if side > 0 else rows[:n_last]
    r = float(np.mean(last))
    x, y = img.xy(r, cols_end)
    h, w = img.depth.shape
    i0, j0 = int(np.clip(round(r), 0, h - 1)), int(np.clip(round(cols_end), 0, w - 1))
    k = CORNER_WINDOW_PX
    win = img.depth[max(i0 - k, 0):i0 + k + 1, max(j0 - k, 0):j0 + k + 1]
    win = win[np.isfinite(win)]
    if len(win) == 0:
        return np.array([x, y, np.nan])
    front = win.max()
    win = win[win > front - CORNER_MAX_DEPTH_IOD * iod]
    z = float(win.min())
    return np.array([x, y, z])


def lip_points(img: MouthImage, row: float, x: float) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Most anterior point of the upper and the lower lip in the column at ``x``, above and below the
    lip line's ``row`` (each (3,), or None)."""
    j = int(round(img.col(x)))
    h, w = img.depth.shape
    if not 0 <= j < w:
        return None, None
    r = int(round(row))
    span = int(round(LIP_SPAN_IOD / PIXEL_IOD))
    d = img.depth[:, j]
    out = []
    for lo, hi in ((max(r - span, 0), r), (r + 1, min(r + 1 + span, h))):
        seg = d[lo:hi]
        if len(seg) < 3 or not np.isfinite(seg).any():
            out.append(None)
            continue
        k = int(np.nanargmax(seg))
        if k == 0 or k == len(seg) - 1:  # no maximum inside the span: not a lip
            out.append(None)
            continue
        i = lo + k
        # Sub-pixel: vertex of the parabola through the peak and its neighbours.
        if np.isfinite(seg[k - 1]) and np.isfinite(seg[k + 1]):
            den = seg[k - 1] - 2 * seg[k] + seg[k + 1]
            if den < 0:
                i = i + 0.5 * (seg[k - 1] - seg[k + 1]) / den
        xx, yy = img.xy(i, j)
        out.append(np.array([xx, yy, seg[k]]))
    return out[0], out[1]


def _mouth_view(vertices: np.ndarray, faces: np.ndarray, fp: np.ndarray, iod: float, *,
                info: dict | None = None) -> tuple[MouthImage, np.ndarray, tuple | None]:
    """The mouth depth image around the lip FPs, their midline midpoint and the lip line found
    (``info``: as :func:`trace_lip_line`'s)."""
    cl, cr = fp[fp_index("mouth_corner_l")], fp[fp_index("mouth_corner_r")]
    um, lm = fp[fp_index("lip_upper_mid")], fp[fp_index("lip_lower_mid")]
    mid = 0.5 * (um + lm)
    centre = 0.5 * (0.5 * (cl + cr) + mid)
    img = render_mouth(vertices, faces, centre, iod)
    return img, mid, trace_lip_line(img, iod, mid[:2], info=info)


def reference_line_offset(vertices: np.ndarray, faces: np.ndarray, fp: np.ndarray, iod: float) -> float | None:
    """The reference's own lip line height at the midline above the midpoint of its lip midline FPs
    (IOD), or None when no clear line crosses the midline there."""
    img, mid, line = _mouth_view(np.asarray(vertices, np.float64), np.asarray(faces, np.int64),
                                 np.asarray(fp, np.float64), iod)
    if line is None:
        return None
    cols, rows, ends = line
    jm = int(round(img.col(mid[0])))
    if (ends[1] - ends[0]) * PIXEL_IOD < CONFIDENT_WIDTH_IOD or not cols[0] <= jm <= cols[-1]:
        return None
    return float((img.xy(rows[jm - cols[0]], jm)[1] - mid[1]) / iod)


def reference_corner_offsets(vertices: np.ndarray, faces: np.ndarray, fp: np.ndarray, iod: float
                             ) -> dict[str, np.ndarray | None]:
    """Side ("l", "r") -> the reference's own mouth corner FP minus the corner this module finds on
    it (:func:`corner_from_line`, from its own FPs), (3,) in IOD; None where it finds none."""
    v, f, fp = np.asarray(vertices, np.float64), np.asarray(faces, np.int64), np.asarray(fp, np.float64)
    img, _, line = _mouth_view(v, f, fp, iod)
    if line is None:
        return {"l": None, "r": None}
    _, rows, ends = line
    return {side: None if p is None else (fp[fp_index(f"mouth_corner_{side}")] - p) / iod
            for side, p in _line_corners(img, rows, ends, fp, iod).items()}


def _line_corners(img: MouthImage, rows: np.ndarray, ends: np.ndarray, fp: np.ndarray, iod: float
                  ) -> dict[str, np.ndarray | None]:
    """Side ("l", "r") -> the corner at the lip line's end on that side (:func:`corner_from_line`),
    where it lies within :data:`CORNER_MAX_MOVE_IOD` of ``fp``'s corner; None elsewhere."""
    out: dict[str, np.ndarray | None] = {}
    for side, sgn, end in (("l", 1.0, ends[1]), ("r", -1.0, ends[0])):
        k = fp_index(f"mouth_corner_{side}")
        p = corner_from_line(img, rows, end, sgn, iod)
        ok = np.isfinite(p).all() and np.linalg.norm(p[:2] - fp[k, :2]) < CORNER_MAX_MOVE_IOD * iod
        out[side] = p if ok else None
    return out


def lock_mouth_features(vertices: np.ndarray, faces: np.ndarray, fp: np.ndarray, iod: float, *,
                        info: dict | None = None, line_offset: float | None = None,
                        corner_offsets: dict | None = None) -> tuple[np.ndarray, dict[str, bool]]:
    """Move the mouth corners onto the lateral ends of the target's lip line, the lip halfway points
    with them (:data:`FOLLOW_CORNER`, :data:`LOCK_LIPS`).

    Parameters
    ----------
    vertices, faces : target skin in the reference frame
    fp : (30, 3) FPs after the warp (reference frame)
    iod : float
        Reference IOD.

    Returns
    -------
    fp : (30, 3) a copy, the found FPs moved (their z from the depth image; snap them to the surface)
    found : dict FP name -> bool, whether the rule moved it

    ``line_offset`` (IOD): the reference's lip line height above its lip midline midpoint
    (:func:`reference_line_offset`; default :data:`LINE_OFFSET_IOD`). ``corner_offsets``: the
    reference's :func:`reference_corner_offsets` (default none: the corners where the rule finds
    them).

    ``info`` (optional) receives ``lip_line``, the lip line found ((k, 2) x, y from left to right;
    its ends are the corners' x), for the lip rule of :func:`rigging.weights.resolve_lip_conflicts`.
    """
    fp = np.array(fp, dtype=np.float64)
    fp0 = fp.copy()
    found = {n: False for n in MOUTH_FPS}
    trace: dict = {}
    img, mid, line = _mouth_view(vertices, faces, fp, iod, info=trace)
    if line is None:
        return fp, found
    span = abs(fp[fp_index("mouth_corner_l"), 0] - fp[fp_index("mouth_corner_r"), 0])
    jm = int(round(img.col(mid[0])))
    offset = LINE_OFFSET_IOD if line_offset is None else line_offset
    chin_y = fp[fp_index("chin"), 1]

    def judged(line: tuple, joined: bool) -> tuple[bool, float | None]:
        """(whether ``line`` may be the lip line, the whole mouth's shift onto it or None)."""
        cols, rows, ends = line
        if (ends[1] - ends[0]) * img.pixel < LINE_MIN_SHARE * span:
            return False, None  # a shorter crease (the nose's base), not the lip line
        if (ends[1] - ends[0]) * PIXEL_IOD < CONFIDENT_WIDTH_IOD or not cols[0] <= jm <= cols[-1]:
            return True, None
        line_y = img.xy(rows[jm - cols[0]], jm)[1]
        shift = line_y - (mid[1] + offset * iod)
        if joined and abs(shift) > JOINED_MAX_SHIFT_IOD * iod:
            return False, None  # halves of another crease (the nose's base), not the lip line
        if CHIN_GAP_MIN_IOD and chin_y < mid[1] and line_y - chin_y < CHIN_GAP_MIN_IOD * iod:
            return False, None  # the fold below the lower lip, over the chin (CHIN_GAP_MIN_IOD)
        return True, shift

    ok, shift = judged(line, bool(trace.get("joined")))
    if not ok:
        # The line found is another crease: where it lies far from the warped mouth, a shallow one
        # across the midline nearer it may be the lip line (FOLD_CLEARANCE_PX, FOLD_FAR_IOD).
        cols, rows, _ = line
        if not FOLD_CLEARANCE_PX or not cols[0] <= jm <= cols[-1]:
            return fp, found
        row = rows[jm - cols[0]]
        refused = img.xy(row, jm)[1] - (mid[1] + offset * iod)
        if abs(refused) <= FOLD_FAR_IOD * iod:
            return fp, found
        strength = crease_strength(img, iod)
        tried = [row]
        full = FOLD_FULL_FIRST
        for _ in range(max(FOLD_TRIES, 1)):  # each line in turn (the fold may be a crease, the slit a step)
            line = None
            if full:  # the other lines at full depth first, then the shallow ones
                line = other_lip_line(img, iod, mid[:2], strength=strength, not_rows=tried, info=trace)
                full = line is not None
            if line is None:
                line = weak_lip_line(img, iod, mid[:2], info=trace, strength=strength, not_rows=tried)
            if line is None:
                return fp, found
            ok, shift = judged(line, False)
            if ok and shift is not None and not (FOLD_NEARER_ONLY and abs(shift) >= abs(refused)):
                break
            tried.append(line[1][jm - line[0][0]])  # the line crosses the midline column
        else:
            return fp, found
    cols, rows, ends = line
    if info is not None and shift is not None:
        # how far the lip line lies from the warped mouth's (IOD), whether the mouth moves onto it or not
        info["line_shift_iod"] = float(shift / iod)
    if info is not None:
        xy = np.array([img.xy(r, c) for r, c in zip(rows, cols)])
        # the ends at their sub-pixel columns, on the end rows
        info["lip_line"] = np.vstack([[img.xy(rows[0], ends[0])[0], xy[0, 1]], xy,
                                      [img.xy(rows[-1], ends[1])[0], xy[-1, 1]]])
    if shift is not None:
        # A clear lip line: the whole mouth follows it vertically when the warp missed it.
        # A step this close below the nose tip is the nose's base, not the lips'. A crease (skin in
        # front of it on both sides) is not: where the registration missed the whole lower face,
        # the warped nose tip is as low as the mouth (seed9206/decimated: the lip line found lay
        # above it; FP error 11.4 -> 6.8 %; no other change on 180 fresh targets).
        below_nose = fp[fp_index("nose_tip"), 1] - (fp[fp_index("lip_upper_mid"), 1] + shift)
        near_nose = trace.get("step", True) and below_nose <= NOSE_GAP_MIN_IOD * iod
        if SHIFT_MIN_IOD * iod < abs(shift) < LINE_MAX_MOVE_IOD * iod and not near_nose:
            for n in MOUTH_FPS:
                fp[fp_index(n), 1] += shift
                found[n] = True
            fp0 = fp.copy()
            if info is not None:
                info["mouth_shift"] = float(shift)
    corner = {}
    for side, p in _line_corners(img, rows, ends, fp, iod).items():
        k = fp_index(f"mouth_corner_{side}")
        if p is not None:
            if corner_offsets is not None and corner_offsets.get(side) is not None:
                p = p + CORNER_OFFSET_SHARE * np.asarray(corner_offsets[side]) * iod
            fp[k] = p
            found[f"mouth_corner_{side}"] = True
        corner[side] = fp[k]
    # The lip halfway points follow their corner's correction by half (x, y): they lie halfway to it.
    for side in ("l", "r"):
        c = fp_index(f"mouth_corner_{side}")
        for lip in FOLLOW_CORNER:
            k = fp_index(f"lip_{lip}_{side}")
            if found[f"mouth_corner_{side}"]:
                fp[k, :2] += 0.5 * (fp[c, :2] - fp0[c, :2])
                found[f"lip_{lip}_{side}"] = True
    x_mid = 0.5 * (corner["l"][0] + corner["r"][0])
    for side in ("l", "r"):
        xh = 0.5 * (x_mid + corner[side][0])
        jh = int(round(img.col(xh)))
        if not cols[0] <= jh <= cols[-1]:
            continue
        up, lo = lip_points(img, rows[jh - cols[0]], xh)
        for lip, p in (("upper", up), ("lower", lo)):
            name = f"lip_{lip}_{side}"
            k = fp_index(name)
            if lip not in LOCK_LIPS:
                continue
            if p is not None and np.isfinite(p).all() and np.linalg.norm(p - fp[k]) < LIP_MAX_MOVE_IOD * iod:
                fp[k] = p
                found[name] = True
    return fp, found


def vertical_profile(vertices: np.ndarray, faces: np.ndarray, x: float, top: float, bottom: float, iod: float
                     ) -> np.ndarray | None:
    """(h,) front-most depth down the vertical at ``x`` from ``top`` to ``bottom``, one value per
    :data:`PIXEL_IOD` row (the mean over a 5-pixel-wide strip; NaN where no surface), or None when
    no triangle comes near the strip."""
    pix = PIXEL_IOD * iod
    hw = 2.5 * pix
    h = int(round((top - bottom) / pix))
    v = vertices
    inb = (np.abs(v[:, 0] - x) < 0.05 * iod) & (v[:, 1] < top + 0.05 * iod) & (v[:, 1] > bottom - 0.05 * iod)
    sel = faces_touching(inb, faces)
    if len(sel) == 0:
        return None
    depth, _ = rasterize_depth(v, sel, ((x - hw, x + hw), (bottom, top)), (h, 5))
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(depth, axis=1)


#: Chin search, below the lower lip's midpoint: the mentolabial fold is the deepest midline point
#: between these two drops (0.5 and 2 cm on the reference) ...
FOLD_RANGE_IOD = (0.057, 0.23)
#: ... and the chin the most anterior midline point between the fold and this drop (3.5 cm).
CHIN_DROP_IOD = 0.4
#: A chin point is accepted only within this distance of the warp's estimate.
CHIN_MAX_MOVE_IOD = 0.08


def lock_chin(vertices: np.ndarray, faces: np.ndarray, fp: np.ndarray, iod: float) -> tuple[np.ndarray, bool]:
    """Move the chin FP to the most anterior midline point below the mentolabial fold.

    The midline is the vertical through the warped lower lip midpoint; returns (fp copy, moved).
    """
    fp = np.array(fp, dtype=np.float64)
    lm = fp[fp_index("lip_lower_mid")]
    k = fp_index("chin")
    pix = PIXEL_IOD * iod
    top, bottom = lm[1] - FOLD_RANGE_IOD[0] * iod, lm[1] - (CHIN_DROP_IOD + 0.02) * iod
    z = vertical_profile(vertices, faces, lm[0], top, bottom, iod)
    if z is None:
        return fp, False
    h = len(z)
    y = top - (np.arange(h) + 0.5) * pix
    drop = (lm[1] - y) / iod
    infold = (drop <= FOLD_RANGE_IOD[1]) & np.isfinite(z)
    if not infold.any():
        return fp, False
    i_fold = int(np.flatnonzero(infold)[np.argmin(z[infold])])
    below = (np.arange(h) > i_fold) & (drop <= CHIN_DROP_IOD) & np.isfinite(z)
    if below.sum() < 3:
        return fp, False
    cand = np.flatnonzero(below)
    i = int(cand[np.argmax(z[cand])])
    if i == cand[0] or i == cand[-1]:  # no maximum inside: no clear chin
        return fp, False
    p = np.array([lm[0], y[i], z[i]])
    if np.linalg.norm(p - fp[k]) >= CHIN_MAX_MOVE_IOD * iod:
        return fp, False
    fp[k] = p
    return fp, True


#: The chin by where the midline turns under: below the lower lip's midpoint, past the mentolabial
#: fold (the deepest point within FOLD_RANGE_IOD below the lip) and the chin's most anterior point
#: below it, the first row of the midline profile whose skin faces down by more than this angle
#: (degrees; the slope over CHIN_SLOPE_IOD above and below; or where the skin ends: a neck far
#: behind, a mask's border), searched down to CHIN_TURN_END_IOD below the lip, ...
CHIN_TURN_DEG = 30.0
CHIN_SLOPE_IOD = 0.02
CHIN_TURN_END_IOD = 1.2
#: ... gives the chin at the share of that drop that the template's own chin lies at (each
#: template calibrates it on itself, :func:`reference_chin_share`), where that lies within this
#: distance (IOD) of the registration's chin and farther than CHIN_TURN_MIN_MOVE_IOD from it (where
#: they agree, the registration's is the more precise), and below it (CHIN_TURN_DOWN_ONLY): the
#: registration's misses are chins too high (a stiff refinement does not stretch to a long chin),
#: while a chin the rule puts higher is its own miss (a full lower lip's fold read as the turn: 60
#: fresh african faces, seeds 17830-17844 x 4 variants, 5 better and 11 worse in either direction,
#: 5 better and none worse moving down only).
CHIN_TURN_MAX_MOVE_IOD = 0.3
CHIN_TURN_MIN_MOVE_IOD = 0.06
CHIN_TURN_DOWN_ONLY = True
#: ... and where the skin at that point still faces forward (its slope, as CHIN_TURN_DEG measures
#: it, under that angle): no chin lies under the chin. A 1-year-old's template has its chin at
#: the bottom of its chin's bump, just above the turn (share 0.83); on a baby's face the rule finds
#: the turn at the end of its fold search instead (a baby's lower face is short for its IOD: 0.19
#: against the adult's 0.26), and the share put chins under the chin, 10-20 % IOD behind it.
#: Measured (seeds' FP error, against the rule without the check): babies 18660-18689 x base,
#: re-tessellated, -0.090 % at the mean (10 better, none worse; chin median 5.9 -> 3.4 %);
#: 18720-18739 x 4 variants -0.006 % (3 better, 1 worse); 6 years, 18800-18819 x 4: -0.054 % (6
#: better, 1 worse, p90 3.84 -> 3.54 %); adults (18760-18789 x the bench's 6 variants), 11 years
#: (18820-18834 x 3) and african faces (18840-18859 x 3): the same bit for bit.
CHIN_TURN_FACING_FORWARD = True


def chin_turn(vertices: np.ndarray, faces: np.ndarray, lip_lower: np.ndarray, iod: float
              ) -> tuple[float, np.ndarray, np.ndarray] | None:
    """Where the skin below ``lip_lower`` (the lower lip's midpoint, reference frame) turns under
    the chin: (its drop below the lip in IODs, the profile's heights, its depths), or None where
    the profile shows no fold, no chin or no turn (:data:`CHIN_TURN_DEG`)."""
    top, bottom = lip_lower[1], lip_lower[1] - CHIN_TURN_END_IOD * iod
    z = vertical_profile(vertices, faces, lip_lower[0], top, bottom, iod)
    if z is None:
        return None
    h = len(z)
    y = top - (np.arange(h) + 0.5) * PIXEL_IOD * iod
    drop = (lip_lower[1] - y) / iod
    seen = np.isfinite(z)
    fold = np.flatnonzero(seen & (drop >= FOLD_RANGE_IOD[0]) & (drop <= FOLD_RANGE_IOD[1]))
    if len(fold) < 3:
        return None
    i_fold = int(fold[np.argmin(z[fold])])
    # the chin's front: the most anterior point below the fold, before the skin first ends
    ends = np.flatnonzero(~seen[i_fold:])
    stop = i_fold + (int(ends[0]) if len(ends) else h - i_fold)
    if stop - i_fold < 3:
        return None
    i_front = i_fold + int(np.argmax(z[i_fold:stop]))
    k = max(1, int(round(CHIN_SLOPE_IOD / PIXEL_IOD)))
    i = np.arange(h)
    lo, hi = np.maximum(i - k, 0), np.minimum(i + k, h - 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = (z[lo] - z[hi]) / (y[lo] - y[hi])  # dz/dy: the skin faces down where z grows upward
    turned = (~seen | ~np.isfinite(slope) | (slope > np.tan(np.radians(CHIN_TURN_DEG)))) & (i > i_front)
    if not turned.any():
        return None
    return float(drop[np.flatnonzero(turned)[0]]), y, z


def reference_chin_share(vertices: np.ndarray, faces: np.ndarray, fp: np.ndarray, iod: float) -> float | None:
    """The template's own chin drop below its lower lip's midpoint over :func:`chin_turn`'s drop
    there, or None where the rule finds no turn on it."""
    fp = np.asarray(fp, np.float64)
    lm, ch = fp[fp_index("lip_lower_mid")], fp[fp_index("chin")]
    t = chin_turn(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), lm, iod)
    if t is None or t[0] <= 0:
        return None
    return float((lm[1] - ch[1]) / iod / t[0])


def lock_chin_turn(vertices: np.ndarray, faces: np.ndarray, fp: np.ndarray, iod: float, share: float
                   ) -> tuple[np.ndarray, bool]:
    """Move the chin FP to ``share`` (:func:`reference_chin_share`) of the way down to where the
    skin below the lower lip turns under the chin (:func:`chin_turn`), on the midline profile;
    returns (fp copy, moved)."""
    fp = np.array(fp, dtype=np.float64)
    lm = fp[fp_index("lip_lower_mid")]
    t = chin_turn(vertices, faces, lm, iod)
    if t is None:
        return fp, False
    drop, y, z = t
    yc = lm[1] - share * drop * iod
    ok = np.isfinite(z)
    p = np.array([lm[0], yc, float(np.interp(-yc, -y[ok], z[ok]))])
    if not CHIN_TURN_MIN_MOVE_IOD * iod < np.linalg.norm(p - fp[fp_index("chin")]) < CHIN_TURN_MAX_MOVE_IOD * iod:
        return fp, False
    if CHIN_TURN_DOWN_ONLY and not p[1] < fp[fp_index("chin"), 1]:
        return fp, False
    if CHIN_TURN_FACING_FORWARD:
        # no chin where the skin has turned under it (the slope of chin_turn's rule, at the point)
        k = CHIN_SLOPE_IOD * iod
        za, zb = np.interp([-(yc + k), -(yc - k)], -y[ok], z[ok])
        if (za - zb) / (2 * k) > np.tan(np.radians(CHIN_TURN_DEG)):
            return fp, False
    fp[fp_index("chin")] = p
    return fp, True


#: The nose tip FP goes this share of the way to the most anterior point of the target's midline
#: profile within NOSE_TIP_SPAN_IOD above and below it (rigging.pipeline then puts it onto the
#: surface). The registration lets the tip slide along the nose's ridge (on 60 fresh faces of
#: MakeHuman's topology it lay a median 2.5 %, p90 6.5 % IOD off, mostly too high); the most
#: anterior point is itself 2.4 % (median) from the true tip, which MakeHuman's nose targets carry
#: off it, and the errors of the two are much apart, so halfway measured best. Measured against no move (mean FP error,
#: faces better / worse): seeds 19140-19169 x the bench's 6 variants -0.010 % (93 / 87; the nose
#: tip 1.50 / 6.01 / 12.4 -> 1.35 / 3.86 / 6.92 % median / p90 / max; the whole way 2.03 / 2.80 /
#: 5.07, three quarters 1.74 / 3.17 / 4.80); held out, 19170-19199 x split, mixed winding, scan
#: holes, body, re-tessellated turned, decimated moved: -0.0095 % (105 / 75, nose tip 2.36 ->
#: 1.66 % median), 1.542 / 2.37 -> 1.526 / 2.31 % (median / p90); babies (18720-18739 x 4)
#: -0.024 % (56 / 24), asian faces (19200-19214 x 4) -0.011 % (31 / 29), african (19215-19229 x
#: 4) -0.023 % (44 / 16), shape strength 1.4 (19230-19244 x 4) -0.025 % (33 / 27). About 2 ms.
NOSE_TIP_BLEND = 0.5
NOSE_TIP_SPAN_IOD = 0.15


def toward_nose_ridge(vertices: np.ndarray, faces: np.ndarray, tip: np.ndarray, iod: float) -> np.ndarray:
    """The nose tip estimate ``tip`` (3,) moved :data:`NOSE_TIP_BLEND` of the way to the most
    anterior point of the vertical profile through it (:data:`NOSE_TIP_SPAN_IOD` above and below);
    ``tip`` itself where there is no surface there or the blend is 0. Not snapped to the surface."""
    tip = np.asarray(tip, dtype=np.float64)
    if NOSE_TIP_BLEND <= 0:
        return tip
    top, bottom = tip[1] + NOSE_TIP_SPAN_IOD * iod, tip[1] - NOSE_TIP_SPAN_IOD * iod
    z = vertical_profile(vertices, faces, tip[0], top, bottom, iod)
    if z is None or not np.isfinite(z).any():
        return tip
    k = int(np.nanargmax(z))
    ant = np.array([tip[0], top - (k + 0.5) * PIXEL_IOD * iod, z[k]])
    return tip + NOSE_TIP_BLEND * (ant - tip)


#: Jaw search: straight below the mouth corner, from this drop below it (past the mentolabial fold) ...
JAW_START_IOD = 0.15
#: ... down to this drop, the first point where the skin faces down by more than 45 degrees.
JAW_END_IOD = 0.7
#: A jaw point is accepted only within this distance of the warp's estimate.
JAW_MAX_MOVE_IOD = 0.1


def lock_jaw(vertices: np.ndarray, faces: np.ndarray, fp: np.ndarray, iod: float, side: str
             ) -> tuple[np.ndarray, bool]:
    """Move ``jaw_<side>`` to the first point straight below the mouth corner where the skin faces
    down by more than 45 degrees (the reference's definition); returns (fp copy, moved)."""
    fp = np.array(fp, dtype=np.float64)
    c = fp[fp_index(f"mouth_corner_{side}")]
    k = fp_index(f"jaw_{side}")
    pix = PIXEL_IOD * iod
    top, bottom = c[1] - JAW_START_IOD * iod, c[1] - JAW_END_IOD * iod
    z = vertical_profile(vertices, faces, c[0], top, bottom, iod)
    if z is None:
        return fp, False
    h = len(z)
    slope = np.full(h, np.nan)
    slope[1:-1] = (z[:-2] - z[2:]) / (2 * pix)
    steep = np.flatnonzero(np.nan_to_num(slope, nan=0.0) > 1.0)
    if len(steep) == 0 or not np.isfinite(z[: steep[0] + 1]).all():
        return fp, False  # no steep skin, or a gap above it (cropped face)
    i = int(steep[0])
    p = np.array([c[0], top - (i + 0.5) * pix, z[i]])
    if np.linalg.norm(p - fp[k]) >= JAW_MAX_MOVE_IOD * iod:
        return fp, False
    fp[k] = p
    return fp, True


def lock_features(vertices: np.ndarray, faces: np.ndarray, fp: np.ndarray, iod: float, *,
                  info: dict | None = None, line_offset: float | None = None,
                  corner_offsets: dict | None = None, chin_share: float | None = None
                  ) -> tuple[np.ndarray, dict[str, bool]]:
    """All the rules of this module in turn (see :func:`lock_mouth_features`, :func:`lock_chin`,
    :func:`lock_chin_turn`: with the template's ``chin_share``).

    Returns (fp (30, 3) copy with the found FPs moved, not yet snapped; dict FP name -> moved).
    """
    info = {} if info is None else info
    fp_in = np.array(fp, dtype=np.float64)
    fp, found = lock_mouth_features(vertices, faces, fp, iod, info=info, line_offset=line_offset,
                                    corner_offsets=corner_offsets)
    shift = info.get("mouth_shift")
    if shift is not None and FOLLOW_MOUTH:
        # The warp missed the whole mouth (a long lower face): what lies below it missed as much.
        for n in FOLLOW_MOUTH:
            fp[fp_index(n), 1] += shift
            found[n] = True
    if LOCK_CHIN:
        fp, found["chin"] = lock_chin(vertices, faces, fp, iod)
    elif LOCK_CHIN_TURN and chin_share is not None:
        before = fp[fp_index("chin"), 1]
        fp, moved = lock_chin_turn(vertices, faces, fp, iod, chin_share)
        if moved:
            found["chin"] = True
            for n in JAW_FOLLOWS_CHIN:
                fp[fp_index(n), 1] += fp[fp_index("chin"), 1] - before
                found[n] = True
    if LOCK_JAW:
        for side in ("l", "r"):
            # a jaw point that followed the mouth stays locked where the jaw rule finds nothing
            fp, jaw_found = lock_jaw(vertices, faces, fp, iod, side)
            found[f"jaw_{side}"] = jaw_found or found.get(f"jaw_{side}", False)
    if DEPTH_FOLLOWS:
        fp = follow_front_depth(vertices, faces, fp_in, fp, iod)
    return fp, found


#: Whether an FP the rules moved across the face (x, y) with its depth unchanged takes the change
#: of the surface's front-most depth between where it was and where it went (:func:`follow_front_depth`).
#: Measured against the code before: the bench's 240 adult targets (seeds 12000-12039 x 6 variants)
#: 163 changed, 31 better and 9 worse by more than 0.02 %, median 1.389 -> 1.382 %, lip bleed 181 ->
#: 183 (seed12018/decimated, not touching); fresh adults (20050-20089 x 6) 102 + 48 changed, mean
#: -0.003 and -0.030 %; the bench's 1-year-olds (12000-12019 x 6) 21 better, 26 worse, median 2.006 ->
#: 1.971 %. Weight errors the same to 0.0001.
DEPTH_FOLLOWS = True
#: ... where it moved at least this far in x, y.
DEPTH_FOLLOW_MIN_MOVE_IOD = 0.005
#: ... among these (the lips' and corners', on the front of the face; not the chin and the jaw
#: points, which lie where the front-most surface drops to the neck: with them, seed20083's face
#: crop put its jaw points 0.87 IOD behind, 0.63 -> 6.0 %)
DEPTH_FOLLOW_FPS = MOUTH_FPS
#: ... and by no more than this.
DEPTH_FOLLOW_MAX_IOD = 0.1
#: :func:`front_depth` looks at the triangles with a corner this near the FPs' box (a 2k-triangle
#: face's edges are about 0.05 IOD long).
DEPTH_FOLLOW_REACH_IOD = 0.15


def front_depth(vertices: np.ndarray, faces: np.ndarray, xy: np.ndarray, reach: float) -> np.ndarray:
    """(k,) the front-most surface depth (z) at each of the points ``xy`` (k, 2) seen from the front
    (reference frame), NaN where no triangle covers it. Only the triangles with a corner within
    ``reach`` (x or y) of the points' box are looked at (so the cost follows that box, not the mesh)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    out = np.full(len(xy), np.nan)
    if not len(xy) or not len(f):
        return out
    lo, hi = xy.min(0) - reach, xy.max(0) + reach
    x, y = v[:, 0], v[:, 1]
    inb = (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1])
    tri = v[faces_touching(inb, f)]  # (m, 3, 3)
    tx, ty = tri[:, :, 0], tri[:, :, 1]
    x0, x1, y0, y1 = tx.min(1), tx.max(1), ty.min(1), ty.max(1)
    for i, p in enumerate(xy):
        t = tri[(x0 <= p[0]) & (p[0] <= x1) & (y0 <= p[1]) & (p[1] <= y1)]
        if not len(t):
            continue
        a, b, c = t[:, 0, :2], t[:, 1, :2], t[:, 2, :2]
        den = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            w0 = ((b[:, 1] - c[:, 1]) * (p[0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (p[1] - c[:, 1])) / den
            w1 = ((c[:, 1] - a[:, 1]) * (p[0] - c[:, 0]) + (a[:, 0] - c[:, 0]) * (p[1] - c[:, 1])) / den
        w2 = 1.0 - w0 - w1
        inside = (np.abs(den) > 0) & (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        if inside.any():
            z = w0 * t[:, 0, 2] + w1 * t[:, 1, 2] + w2 * t[:, 2, 2]
            out[i] = float(z[inside].max())
    return out


def follow_front_depth(vertices: np.ndarray, faces: np.ndarray, before: np.ndarray, after: np.ndarray,
                       iod: float) -> np.ndarray:
    """``after`` (30, 3) with the depth of each FP that moved in x, y (by
    :data:`DEPTH_FOLLOW_MIN_MOVE_IOD` or more) but kept its depth changed by as much as the front-most
    surface's depth changes between ``before`` and ``after``.

    The rules above move FPs in the frontal plane: a whole mouth 0.1 IOD lower than its lip line says
    goes up, its z kept. Snapped to the closest surface point from there, a lower lip ended on the
    mouth's inner wall (seed20087: the lower lip's FPs 7-8 % of the IOD off, behind the lips on
    back-facing triangles; now 1.3-2.4 %, the face's mean 2.29 -> 1.86 %)."""
    after = np.array(after, dtype=np.float64)
    moved = (np.linalg.norm(after[:, :2] - before[:, :2], axis=1) >= DEPTH_FOLLOW_MIN_MOVE_IOD * iod) \
        & (after[:, 2] == before[:, 2]) & np.isin(np.arange(len(after)), [fp_index(n) for n in DEPTH_FOLLOW_FPS])
    k = np.flatnonzero(moved)
    if not len(k):
        return after
    z = front_depth(vertices, faces, np.vstack([after[k, :2], before[k, :2]]), DEPTH_FOLLOW_REACH_IOD * iod)
    dz = z[:len(k)] - z[len(k):]
    ok = np.isfinite(dz) & (np.abs(dz) <= DEPTH_FOLLOW_MAX_IOD * iod)
    after[k[ok], 2] += dz[ok]
    return after


#: FPs below the mouth that move with it when the whole mouth follows its lip line (before the jaw
#: rule runs from the moved corners).
FOLLOW_MOUTH: tuple[str, ...] = ("chin", "jaw_l", "jaw_r")
#: Whether the chin rule runs: off, measured worse on the dev faces (median 2.6 -> 3.3 % IOD: the
#: most anterior point of a flat chin moves with small pitch errors of the frame).
LOCK_CHIN = False
#: Whether the chin goes where the midline turns under it (:func:`lock_chin_turn`) ... The
#: registration follows a long or receding chin poorly (on fresh faces, seeds 17700-17739, a
#: quarter of the chins 6-24 % of the IOD too high); the rule alone put them 1.1 % off in height at
#: the median (the registration 1.8 %), but on faces the registration got right it was the less
#: precise (seeds 17780-17809: chin 0.41 -> 0.90 % at the median), hence CHIN_TURN_MIN_MOVE_IOD.
#: Measured on 180 fresh targets (seeds 17740-17769 x the bench's 6 variants): 1.72 / 2.63 / 3.26
#: -> 1.69 / 2.49 / 3.26 % (median / p90 / max), 28 better, none worse (mean -0.087 %); on 180
#: others (17780-17809) none changed; 80 children of 11 years (17810-17829 x 4 variants) 1.78 /
#: 2.66 / 4.02 -> 1.71 / 2.59 / 4.02 %, 8 better, 2 worse; 60 african faces 1.40 -> 1.38 %, 5
#: better, none worse. Before the rule moved chins down only: 120 faces of stronger shapes (shape
#: strength 1.4, seeds 17650-17679 x 4 variants) 2.24 / 4.05 / 6.55 -> 2.15 / 3.49 / 6.65 %.
LOCK_CHIN_TURN = True
#: ... and which FPs move up or down with it (measured with an early form of the rule, applied
#: on every face, on the first 180 targets above: 1.66 % at the median with them, 1.72 % without).
JAW_FOLLOWS_CHIN: tuple[str, ...] = ("jaw_l", "jaw_r")
#: Whether the jaw rule runs: off. It was measured better on early dev faces (median 3.9 -> 3.5 %
#: IOD left, 4.2 -> 4.1 % right), when the registration put the jaw worse than now; on fresh faces
#: the registration's jaw points are the nearer (seeds 17100-17139, base: jaw 2.91 -> 0.98 and 1.33
#: % median without the rule, the face's mean FP error 1.39 -> 1.20 %; the bench's 240 targets 3.90
#: and 3.66 -> 3.12 %; rigging.pipeline's ANCHORED_SCHEDULE says how the refinement changed with
#: it). A jaw point still follows a mouth moved onto its lip line (FOLLOW_MOUTH).
LOCK_JAW = False

__all__ = ["lock_features", "lock_mouth_features", "lock_chin", "lock_jaw", "vertical_profile", "render_mouth", "crease_strength", "trace_lip_line", "reference_line_offset", "reference_corner_offsets", "reference_chin_share", "lock_chin_turn", "chin_turn", "corner_from_line",
           "lip_points", "MouthImage", "toward_nose_ridge"]
