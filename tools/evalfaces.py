"""Evaluation faces with exact ground truth, for the registration's tests and benchmarks.

A face is MakeHuman's hm08 (CC0) morphed by random shape targets and gender/age/ethnicity macros,
cut to the reference rig's head (same vertices, same triangles). Its ground truth comes from the
reference: each FP's anchor (triangle + barycentric) evaluated on the morphed mesh, the reference's
skin weights at the same hm08 vertex, and MakeHuman's 34 expression units applied on top.

Variants then change what the rigger sees while the truth follows exactly (METRICS.md): remeshes
(decimated, subdivided, re-tessellated, face-only crop) interpolate weights and expression
displacements from each new vertex's source point on the original surface; rescales (m, cm, mm),
rotations and shifts transform everything by the same similarity. FP positions are points in
space: a remesh leaves them where they are.

Usage::

    face = make_face(17)                      # the whole head, in the reference's metres
    for v in make_variants(face, seed=17):    # "seed17/decimated_2k/mm_shifted", ...
        ...
    for v in eval_set(range(20)):             # every default variant of twenty faces
        ...
"""
from __future__ import annotations

import dataclasses
import functools
import zlib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse

from rigging.rig import FP_NAMES, JOINT_NAMES, LOWER_LIP_FPS, MAX_INFLUENCES, UPPER_LIP_FPS, Rig, fp_index
from tools import makehuman, remesh

# ---------------------------------------------------------------------------------------------
# Constants

#: Shape-target folders (under ``targets/``) that morph the face and head.
SHAPE_CATEGORIES: tuple[str, ...] = (
    "head", "nose", "mouth", "eyes", "chin", "cheek", "forehead", "eyebrows", "ears",
)
#: Suffix pairs of one slider (``nose-width1-decr`` / ``-incr``): the first side is a negative weight.
OPPOSITE_SIDES: dict[str, str] = {
    "decr": "incr", "down": "up", "in": "out", "backward": "forward",
    "concave": "convex", "compress": "uncompress",
}
#: Chance that a given slider is used on a face, and its largest |weight| at shape_strength 1.
#: MakeHuman's sliders reach 1 at their extremes; 0.3 of ~80 sliders at up to 0.8 gives faces
#: clearly different from each other yet human (IOD varies by about +-10 %).
SLIDER_PROBABILITY = 0.3
SLIDER_RANGE = 0.8
#: Spread of the right side's weight around the left's: faces are nearly symmetric.
ASYMMETRY = 0.15
#: Chance and largest weight of one pick from a group of alternatives (head-oval, head-square, ...).
CHOICE_PROBABILITY = 0.5
CHOICE_RANGE = 0.8
ETHNICITIES: tuple[str, ...] = ("african", "asian", "caucasian")
#: Largest share of the "old" macros (MakeHuman age 0.5 is 25 years, 1.0 is 90).
MAX_OLD = 0.6

#: Keep the vertices within this many IODs of the nearest FP in the face-only crop (the paper's
#: crop radius, section 6.1): the front half of the head, ears and some neck included.
CROP_RADIUS_IOD = 1.0
#: The tighter ``face_mask`` crop: about what a frontal face scan holds (no ears, no neck).
MASK_RADIUS_IOD = 0.5
#: The ``shoulders`` variant: hm08 body above this height and within this |x| (decimetres).
SHOULDERS_MIN_Y_DM = 4.6
SHOULDERS_MAX_X_DM = 2.5
#: Triangle count of the decimated variant.
DECIMATED_FACES = 2000
#: Tangential relaxation rounds of the re-tessellated variant.
RETESSELLATE_ITERATIONS = 3
#: Largest rotation about X and about Y of the ``_rotated``/``_moved`` frames, in degrees.
MAX_ROTATION_DEG = 10.0
#: Largest shift along each axis of the ``_shifted``/``_moved`` frames, in metres.
MAX_SHIFT_M = 1.0
#: Units: scale from the reference's metres.
UNITS: dict[str, float] = {"m": 1.0, "cm": 100.0, "mm": 1000.0}

#: Mesh operations of the variants: see :func:`make_variants`.
MESH_VARIANTS: tuple[str, ...] = (
    "base", "decimated_2k", "subdivided_100k", "retessellated", "face_crop", "face_mask", "shoulders",
    "scan_holes", "split", "mixed_winding", "body",
)
#: ``scan_holes``: this share of the triangles lost, one by one (seeded per face).
SCAN_HOLES_SHARE = 0.05
#: ``mixed_winding``: this share of the triangles wound the other way (seeded per face).
MIXED_WINDING_SHARE = 0.2
#: The default variants, "mesh/frame": every mesh operation in metres, then units and positions
#: combined onto them. ``subdivided_100k`` is the slow one (about 100k triangles).
QUICK_VARIANTS: tuple[str, ...] = (
    "base/m", "decimated_2k/m", "retessellated/m", "face_crop/m",
    "base/mm_moved", "decimated_2k/mm_shifted", "retessellated/cm_moved", "face_crop/mm_moved",
    "face_crop/cm_rotated", "face_mask/m", "face_mask/mm_moved", "shoulders/m", "shoulders/mm_moved",
)
HEAVY_VARIANTS: tuple[str, ...] = ("subdivided_100k/m", "subdivided_100k/mm_moved")
DEFAULT_VARIANTS: tuple[str, ...] = QUICK_VARIANTS + HEAVY_VARIANTS
#: Small and fast: what the tests use.
FIXTURE_VARIANTS: tuple[str, ...] = ("base/m", "decimated_2k/mm_shifted", "retessellated/cm_moved", "face_crop/m")
#: A few expression units (one per region) for fixtures.
FIXTURE_UNITS: tuple[str, ...] = ("mouth-open", "eyebrows-left-up", "eye-right-closure", "mouth-corner-puller")


# ---------------------------------------------------------------------------------------------
# The face


@dataclass
class EvalFace:
    """One evaluation mesh and its exact ground truth, all in the mesh's own frame and units.

    Attributes
    ----------
    name : str
        ``"seed{seed}/{mesh}/{frame}"``, e.g. ``"seed17/decimated_2k/mm_shifted"``.
    vertices : (n, 3) float64
        The mesh given to the rigger.
    faces : (m, 3) int64
    fp_true : (30, 3) float64
        True FP positions, :data:`FP_NAMES` order.
    iod_true : float
        |eye_outer_l - eye_outer_r| of ``fp_true``.
    weights_true : (n, 31) float64
        True dense weights, columns in :data:`JOINT_NAMES` order, rows summing to 1.
    expressions : dict str -> (n, 3) float64
        Per expression unit (e.g. ``"mouth-open"``): the truly displaced vertices.
    fp_expression_offsets : dict str -> (30, 3) float64
        Per unit: each FP's true displacement (its anchor moved by the unit).
    units_scale : float
        Length of one reference metre in this mesh's units (1, 100 or 1000).
    transform : (4, 4) float64
        Similarity from the reference-metres frame to this mesh's frame:
        ``x_here = transform[:3, :3] @ x_ref + transform[:3, 3]``.
    variant : str
        ``"{mesh}/{frame}"``.
    seed : int
    source : (n, n_base) sparse float64
        Each vertex's source point on the base face (the whole head, same seed) as a convex
        combination of the base face's vertices; for the base face, the identity. In the
        ``shoulders`` variant the rows of the vertices below the reference's neck cut are zero.
    ethnicity : str
        Which ethnicity's expression units were applied.
    shape_weights : dict str -> float
        The MakeHuman targets (paths in the wheel) and weights that made the face.
    hm08_ids : (n,) int64 or None
        The hm08 vertex of each vertex where the topology is hm08's (base, crops, shoulders).
    lip_gap : (n,) float64 or None
        For a vertex of one lip (true weight from that lip's FPs over 0.2 and none from the other's):
        its distance, over :attr:`iod_true`, to the base face's surface of the other lip (triangles
        whose three corners belong to the other lip); inf for the other vertices. Where a remesher
        welded the mouth slit, a vertex's true lip is decided by a fraction of a millimetre
        (:func:`lip_gaps`).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    fp_true: np.ndarray
    iod_true: float
    weights_true: np.ndarray
    expressions: dict[str, np.ndarray]
    fp_expression_offsets: dict[str, np.ndarray]
    units_scale: float
    transform: np.ndarray
    variant: str
    seed: int
    source: scipy.sparse.csr_matrix | None = None
    ethnicity: str = ""
    shape_weights: dict[str, float] = dataclasses.field(default_factory=dict)
    hm08_ids: np.ndarray | None = None
    lip_gap: np.ndarray | None = None

    @property
    def mesh_variant(self) -> str:
        """The mesh operation part of :attr:`variant` (``"decimated_2k"``)."""
        return self.variant.split("/")[0]

    @property
    def frame_variant(self) -> str:
        """The frame part of :attr:`variant` (``"mm_shifted"``)."""
        return self.variant.split("/")[1]

    def to_reference_frame(self, points: np.ndarray) -> np.ndarray:
        """Map (k, 3) points of this mesh's frame back to the reference's metres."""
        a = self.transform[:3, :3]
        return np.linalg.solve(a, (np.asarray(points, dtype=np.float64) - self.transform[:3, 3]).T).T


# ---------------------------------------------------------------------------------------------
# The reference rig


def default_reference() -> Rig:
    """The built-in reference rig (:func:`rigging.reference.load_reference`)."""
    from rigging.reference import load_reference

    return load_reference()


#: Stand-in head: hm08 ``body`` faces with every vertex above this height (decimetres; the neck
#: joint is at 5.89).
STANDIN_HEAD_MIN_Y_DM = 5.8
#: Stand-in FP locations, (x, y) in hm08 decimetres for the subject's left side and the midline;
#: the anchor is the front-most surface point there.
_STANDIN_FP_XY = {
    "brow_inner": (0.12, 7.52), "brow_mid": (0.30, 7.60), "brow_outer": (0.48, 7.52),
    "eye_inner": (0.17, 7.27), "eye_outer": (0.45, 7.29),
    "eyelid_upper": (0.31, 7.37), "eyelid_lower": (0.31, 7.19),
    "nose_tip": (0.0, 6.91), "nostril": (0.15, 6.82), "cheek": (0.36, 6.98),
    "mouth_corner": (0.22, 6.56), "lip_upper_mid": (0.0, 6.63), "lip_lower_mid": (0.0, 6.47),
    "lip_upper": (0.11, 6.61), "lip_lower": (0.11, 6.49), "chin": (0.0, 6.24), "jaw": (0.36, 6.38),
}


@functools.lru_cache(maxsize=1)
def standin_reference() -> Rig:
    """A rig shaped like the reference (hm08 head skin, metres, FP anchors, 8 weights a vertex).

    Built from hm08 alone, without the reference file: for checks that must not depend on how the
    reference's FPs and weights were chosen.

    FP anchors are the front-most surface points at rough hm08 locations; weights fall off with
    distance to each FP (a Gaussian of 1.5 cm) with the rest on ``head``. Deterministic.
    """
    base = makehuman.base_mesh()
    quads = np.array(base.group_faces("body"), dtype=np.int64)
    keep = (base.vertices[quads][:, :, 1] > STANDIN_HEAD_MIN_Y_DM).all(axis=1)
    quads = quads[keep]
    tris = np.vstack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    vertex_ids = np.unique(tris)
    remap = np.full(len(base.vertices), -1, dtype=np.int64)
    remap[vertex_ids] = np.arange(len(vertex_ids))
    faces = remap[tris]
    vertices = base.vertices[vertex_ids] * makehuman.HM08_TO_METRES

    fp_tri = np.empty(len(FP_NAMES), dtype=np.int64)
    fp_bary = np.empty((len(FP_NAMES), 3))
    for i, name in enumerate(FP_NAMES):
        key, sign = name, 1.0
        if name.endswith("_l"):
            key = name[:-2]
        elif name.endswith("_r"):
            key, sign = name[:-2], -1.0
        x, y = _STANDIN_FP_XY[key]
        fp_tri[i], fp_bary[i] = _front_hit(vertices, faces, sign * x * 0.1, y * 0.1)
    fp = np.einsum("fk,fkd->fd", fp_bary, vertices[faces[fp_tri]])

    d = np.linalg.norm(vertices[:, None] - fp[None], axis=2)
    infl = np.exp(-0.5 * (d / 0.015) ** 2)
    dense = np.hstack([np.full((len(vertices), 1), 0.2), infl])
    top = np.argsort(-dense, axis=1)[:, :MAX_INFLUENCES]
    w = np.take_along_axis(dense, top, axis=1)
    w /= w.sum(axis=1, keepdims=True)
    head = base.vertices[base.vertex_groups["joint-head"]].mean(axis=0) * makehuman.HM08_TO_METRES
    return Rig(vertices=vertices, faces=faces, fp_positions=fp, head_position=head, joints=top, weights=w,
               fp_triangles=fp_tri, fp_barycentric=fp_bary, vertex_ids=vertex_ids,
               extras={"standin": True})


def _front_hit(vertices, faces, x, y):
    """Triangle and barycentric of the front-most (largest z) surface point above (x, y)."""
    t = vertices[faces]
    a, b, c = t[:, 0, :2], t[:, 1, :2], t[:, 2, :2]
    p = np.array([x, y])
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        bb = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
        cc = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
        aa = 1 - bb - cc
    inside = (aa >= 0) & (bb >= 0) & (cc >= 0) & np.isfinite(bb) & np.isfinite(cc)
    idx = np.flatnonzero(inside)
    if len(idx) == 0:
        raise ValueError(f"no surface point of the head above x={x:.3f}, y={y:.3f}")
    z = aa[idx] * t[idx, 0, 2] + bb[idx] * t[idx, 1, 2] + cc[idx] * t[idx, 2, 2]
    k = idx[np.argmax(z)]
    return k, np.array([aa[k], bb[k], cc[k]])


# ---------------------------------------------------------------------------------------------
# Random shapes


@dataclass(frozen=True)
class _Slider:
    negative: str | None  # file for negative weights (None: weights are >= 0 only)
    positive: str
    mirror: _Slider | None = None  # the right side's slider of a left one


@functools.lru_cache(maxsize=1)
def _shape_sliders() -> tuple[tuple[_Slider, ...], tuple[tuple[tuple[str, ...], ...], ...]]:
    """The sliders (paired targets, left/right linked) and the groups of alternatives.

    An alternative is a tuple of targets applied together (a left target and its right twin).
    """
    sliders: list[_Slider] = []
    choices: list[tuple[tuple[str, ...], ...]] = []
    for cat in SHAPE_CATEGORIES:
        files = makehuman.list_files(f"targets/{cat}/")
        stems = {f.rsplit("/", 1)[1].removesuffix(".target.gz"): f for f in files if f.endswith(".target.gz")}
        used: set[str] = set()
        pairs: dict[str, tuple[str, str]] = {}
        for stem in sorted(stems):
            head, _, side = stem.rpartition("-")
            if side in OPPOSITE_SIDES and f"{head}-{OPPOSITE_SIDES[side]}" in stems:
                pairs[stem] = (stems[stem], stems[f"{head}-{OPPOSITE_SIDES[side]}"])
                used |= {stem, f"{head}-{OPPOSITE_SIDES[side]}"}
        groups: dict[str, list[str]] = {}
        for stem in sorted(set(stems) - used):
            groups.setdefault(stem.rpartition("-")[0], []).append(stems[stem])
        # Link left to right ("l-eye-..." with "r-eye-..."); right ones are drawn with their left.
        for stem, (neg, pos) in sorted(pairs.items()):
            if stem.startswith("r-") and "l-" + stem[2:] in pairs:
                continue
            mirror = None
            if stem.startswith("l-") and "r-" + stem[2:] in pairs:
                rn, rp = pairs["r-" + stem[2:]]
                mirror = _Slider(rn, rp)
            sliders.append(_Slider(neg, pos, mirror))
        for key, group in sorted(groups.items()):
            if key.startswith("r-") and "l-" + key[2:] in groups:
                continue
            twins = groups.get("r-" + key[2:]) if key.startswith("l-") else None
            if len(group) == 1:
                sliders.append(_Slider(None, group[0], _Slider(None, twins[0]) if twins else None))
            elif twins is not None and len(twins) == len(group):
                choices.append(tuple(zip(group, twins)))
            else:
                choices.append(tuple((g,) for g in group))
    return tuple(sliders), tuple(choices)


def age_macros(age: float) -> dict[str, float]:
    """MakeHuman's age slider value (0: 1 year, 0.1875: 11 years, 0.5: 25 years, 1: 90 years, linear
    between) -> the weights of its age macros (``baby``, ``child``, ``young``, ``old``)."""
    if not 0.0 <= age <= 1.0:
        raise ValueError(f"age must be MakeHuman's age slider value, 0 to 1; got {age}")
    if age < 0.1875:
        t = age / 0.1875
        return {"baby": 1 - t, "child": t}
    if age < 0.5:
        t = (age - 0.1875) / 0.3125
        return {"child": 1 - t, "young": t}
    t = (age - 0.5) / 0.5
    return {"young": 1 - t, "old": t}


def check_ethnicity(name: str, what: str = "ethnicity") -> None:
    """Raise ValueError (naming the argument ``what``) unless ``name`` is one of :data:`ETHNICITIES`."""
    if name not in ETHNICITIES:
        raise ValueError(f"{what} must be one of {', '.join(ETHNICITIES)}; got {name!r}")


def random_shape(rng: np.random.Generator, *, shape_strength: float = 1.0,
                 age: float | None = None, one_ethnicity: str | None = None) -> dict[str, float]:
    """Seeded random target weights: shape sliders, one pick per group of alternatives, macros.

    Macros follow MakeHuman's model: the ethnic-gender-age targets and the universal
    gender-age-muscle-weight targets each form a family whose weights sum to
    ``min(1, shape_strength)``. The age is random between 25 and 51 years (MakeHuman's age slider
    0.5 to 0.8), or ``age`` (the slider's value: :func:`age_macros`; the same seed gives the same
    face otherwise). The ethnicities are a random mix, or ``one_ethnicity`` alone (MakeHuman's
    ethnic sliders at 1, 0, 0; the same face otherwise).

    Returns a mapping target path -> weight (the caller sums ``weight * target``).
    """
    out: dict[str, float] = {}

    def add(path: str, w: float) -> None:
        if w != 0.0:
            out[path] = out.get(path, 0.0) + w

    def apply(slider: _Slider, w: float) -> None:
        if slider.negative is None:
            add(slider.positive, max(w, 0.0))
        elif w >= 0:
            add(slider.positive, w)
        else:
            add(slider.negative, -w)

    sliders, choices = _shape_sliders()
    for s in sliders:
        if rng.random() >= SLIDER_PROBABILITY:
            continue
        lo = 0.0 if s.negative is None else -1.0
        w = rng.uniform(lo, 1.0) * SLIDER_RANGE * shape_strength
        apply(s, w)
        if s.mirror is not None:
            apply(s.mirror, w + rng.normal(0.0, ASYMMETRY) * SLIDER_RANGE * shape_strength)
    for group in choices:
        if rng.random() < CHOICE_PROBABILITY:
            pick = group[rng.integers(len(group))]
            w = rng.uniform(0, CHOICE_RANGE) * shape_strength
            for path in pick:
                add(path, w)

    macro = min(1.0, shape_strength)
    if macro > 0:
        eth = rng.dirichlet(np.ones(len(ETHNICITIES)))
        if one_ethnicity is not None:
            check_ethnicity(one_ethnicity, "one_ethnicity")
            eth = np.array([float(e == one_ethnicity) for e in ETHNICITIES])
        male = rng.uniform(0, 1)
        old = rng.uniform(0, MAX_OLD)
        genders = {"female": 1 - male, "male": male}
        ages = {"young": 1 - old, "old": old} if age is None else age_macros(age)
        for e, we in zip(ETHNICITIES, eth):
            for g, wg in genders.items():
                for a, wa in ages.items():
                    add(f"targets/macrodetails/{e}-{g}-{a}.target.gz", macro * we * wg * wa)
        muscles = _two_part(rng.uniform(0.2, 0.8), ("minmuscle", "averagemuscle", "maxmuscle"))
        weights = _two_part(rng.uniform(0.2, 0.8), ("minweight", "averageweight", "maxweight"))
        for g, wg in genders.items():
            for a, wa in ages.items():
                for m, wm in muscles.items():
                    for w_name, ww in weights.items():
                        if m == "averagemuscle" and w_name == "averageweight":
                            continue  # MakeHuman's average: an empty target
                        add(f"targets/macrodetails/universal-{g}-{a}-{m}-{w_name}.target.gz",
                            macro * wg * wa * wm * ww)
    return out


def _two_part(value: float, names: tuple[str, str, str]) -> dict[str, float]:
    """MakeHuman's two-part macro slider: 0 -> low, 0.5 -> average, 1 -> high, linear between."""
    low, mid, high = names
    if value < 0.5:
        return {low: 1 - 2 * value, mid: 2 * value}
    return {mid: 2 - 2 * value, high: 2 * value - 1}


def dominant_ethnicity(weights: dict[str, float]) -> str:
    """The ethnicity with the largest total macro weight in ``weights``."""
    tot = {e: sum(w for p, w in weights.items() if p.startswith(f"targets/macrodetails/{e}-")) for e in ETHNICITIES}
    return max(tot, key=lambda e: (tot[e], e == "caucasian"))


# ---------------------------------------------------------------------------------------------
# make_face


def _unit_name(path: str) -> str:
    return path.rsplit("/", 1)[1].removesuffix(".target.gz")


def morphed_base(targets: dict[str, float]) -> np.ndarray:
    """hm08's base vertices (decimetres, every vertex) with the shape targets applied at their weights."""
    morphed = makehuman.base_mesh().vertices.copy()
    for path in sorted(targets):
        idx, off = makehuman.read_target(path)
        np.add.at(morphed, idx, targets[path] * off)
    return morphed


def make_face(seed: int, reference: Rig | None = None, *, shape_strength: float = 1.0,
              ethnicity: str | None = None, units: Sequence[str] | None = None,
              age: float | None = None, one_ethnicity: str | None = None) -> EvalFace:
    """A random face with the reference's topology and exact ground truth, in reference metres.

    Parameters
    ----------
    seed : int
        Seeds every random choice: the same seed gives the same face.
    reference : Rig, optional
        The reference rig (needs ``vertex_ids``, ``fp_triangles``, ``fp_barycentric``); default
        :func:`default_reference`.
    shape_strength : float
        Scales the random shape-target weights (0: the unmorphed hm08 head).
    ethnicity : str, optional
        Whose expression units to apply (``"african"``, ``"asian"``, ``"caucasian"``); default the
        face's dominant ethnicity.
    units : sequence of str, optional
        Expression units to include, by name (``"mouth-open"``); default all 34.
    age : float, optional
        MakeHuman's age slider value (0: 1 year, 0.1875: 11 years, 0.5: 25 years); default random
        between 25 and 51 years (:func:`random_shape`).
    one_ethnicity : str, optional
        The face of one ethnicity alone (``"african"``, ``"asian"``, ``"caucasian"``); default a
        random mix (:func:`random_shape`).

    Returns
    -------
    EvalFace with variant ``"base/m"`` and name ``"seed{seed}/base/m"``.
    """
    ref = default_reference() if reference is None else reference
    _check_reference(ref)
    if shape_strength < 0 or not np.isfinite(shape_strength):
        raise ValueError(f"shape_strength must be a finite number >= 0; got {shape_strength}")
    rng = np.random.default_rng([int(seed), 0xFACE])
    targets = random_shape(rng, shape_strength=shape_strength, age=age, one_ethnicity=one_ethnicity)
    base = makehuman.base_mesh()
    n = len(base.vertices)
    morphed = morphed_base(targets)
    ids = ref.vertex_ids
    verts = morphed[ids] * makehuman.HM08_TO_METRES
    faces = ref.faces.copy()
    anchors = _anchor_matrix(ref)

    if ethnicity is None:
        ethnicity = dominant_ethnicity(targets)
    if ethnicity not in ETHNICITIES:
        raise ValueError(f"ethnicity must be one of {', '.join(ETHNICITIES)}; got {ethnicity!r}")
    paths = makehuman.expression_units(ethnicity)
    available = {_unit_name(p): p for p in paths}
    if units is not None:
        unknown = [u for u in units if u not in available]
        if unknown:
            raise ValueError(f"unknown expression units {unknown}; valid: {', '.join(sorted(available))}")
        available = {u: available[u] for u in units}
    expressions, offsets = {}, {}
    for name, path in available.items():
        d = makehuman.target_displacement(path, n)[ids] * makehuman.HM08_TO_METRES
        expressions[name] = verts + d
        offsets[name] = anchors @ d

    fp = anchors @ verts
    weights = ref.dense_weights()
    weights /= weights.sum(axis=1, keepdims=True)  # rig files store float32: exact sums in float64
    face = EvalFace(
        name=f"seed{seed}/base/m", vertices=verts, faces=faces, fp_true=fp, iod_true=_iod(fp),
        weights_true=weights, expressions=expressions, fp_expression_offsets=offsets,
        units_scale=1.0, transform=np.eye(4), variant="base/m", seed=int(seed),
        source=scipy.sparse.identity(len(verts), format="csr"), ethnicity=ethnicity,
        shape_weights=targets, hm08_ids=ids.copy(),
    )
    face.lip_gap = lip_gaps(face, verts, weights)
    return face


def _check_reference(ref: Rig) -> None:
    missing = [a for a in ("vertex_ids", "fp_triangles", "fp_barycentric") if getattr(ref, a) is None]
    if missing:
        raise ValueError(f"the reference rig needs {', '.join(missing)} (the hm08 anchors); got None")
    if ref.vertex_ids.shape != (len(ref.vertices),) or ref.vertex_ids.max() >= len(makehuman.base_mesh().vertices):
        raise ValueError(
            f"reference vertex_ids must be ({len(ref.vertices)},) hm08 indices; got shape {ref.vertex_ids.shape}"
        )


def _anchor_matrix(ref: Rig) -> scipy.sparse.csr_matrix:
    """(30, n) sparse: row i evaluates FP i's anchor (triangle + barycentric) on per-vertex values."""
    return remesh.barycentric_matrix(ref.fp_triangles, ref.fp_barycentric, ref.faces, len(ref.vertices))


def _iod(fp: np.ndarray) -> float:
    return float(np.linalg.norm(fp[fp_index("eye_outer_l")] - fp[fp_index("eye_outer_r")]))


# ---------------------------------------------------------------------------------------------
# Variants


def parse_variant(variant: str) -> tuple[str, float, str]:
    """Split ``"mesh/frame"`` into (mesh operation, units scale, placement).

    ``frame`` is a unit (``m``, ``cm``, ``mm``) optionally followed by ``_shifted`` (translation),
    ``_rotated`` (rotation up to :data:`MAX_ROTATION_DEG` about X and Y) or ``_moved`` (both).
    """
    mesh, sep, frame = variant.partition("/")
    unit, _, place = frame.partition("_")
    if not sep or mesh not in MESH_VARIANTS or unit not in UNITS or place not in ("", "shifted", "rotated", "moved"):
        raise ValueError(
            f"variant {variant!r} should read 'mesh/frame' with mesh one of {', '.join(MESH_VARIANTS)} and "
            f"frame a unit ({', '.join(UNITS)}) optionally followed by _shifted, _rotated or _moved, "
            "e.g. 'decimated_2k/mm_shifted'"
        )
    return mesh, UNITS[unit], place


def make_variants(face: EvalFace, *, seed: int, variants: Iterable[str] = DEFAULT_VARIANTS) -> list[EvalFace]:
    """Remeshed, cropped, rescaled and moved versions of a base face, each with its ground truth.

    Parameters
    ----------
    face : EvalFace
        A base face from :func:`make_face` (variant ``"base/m"``).
    seed : int
        Seeds the random placements; each variant draws from its own generator (seed, variant
        name), so adding variants does not change the others.
    variants : iterable of str
        ``"mesh/frame"`` names (:func:`parse_variant`). Mesh operations:

        - ``base``: the whole head as it is;
        - ``decimated_2k``: quadric decimation to about 2000 triangles;
        - ``subdivided_100k``: a midpoint subdivision then a flat sqrt(3) split (~100k triangles);
        - ``retessellated``: a midpoint subdivision, decimation back to the base's triangle count,
          then tangential relaxation on the original surface: new vertices and connectivity;
        - ``face_crop``: the vertices within :data:`CROP_RADIUS_IOD` of the nearest FP;
        - ``face_mask``: the same within :data:`MASK_RADIUS_IOD` (a frontal face scan);
        - ``shoulders``: the head with neck and shoulders (hm08 beyond the reference's cut; the
          extra vertices' true weight is all ``head``);
        - ``scan_holes``: the whole head with :data:`SCAN_HOLES_SHARE` of its triangles lost at
          random, like a scan;
        - ``split``: the whole head as a triangle soup, every triangle with its own three vertices
          (a flat-shaded export; a mesh split at its seams is the same in part);
        - ``mixed_winding``: the whole head with :data:`MIXED_WINDING_SHARE` of its triangles wound
          the other way.

    Returns
    -------
    list of EvalFace, in the order of ``variants``.
    """
    if face.variant != "base/m" or face.source is None:
        raise ValueError(f"make_variants needs a base face from make_face (variant 'base/m'); got {face.variant!r}")
    parsed = [(v, *parse_variant(v)) for v in variants]
    meshes: dict[str, tuple[np.ndarray, np.ndarray, scipy.sparse.csr_matrix]] = {}
    out = []
    displacement = {u: e - face.vertices for u, e in face.expressions.items()}
    for variant, mesh, scale, place in parsed:
        if mesh not in meshes:
            meshes[mesh] = _MESH_OPS[mesh](face)
        rng = np.random.default_rng([int(seed), zlib.crc32(variant.encode())])
        transform = _frame_transform(rng, scale, place)
        out.append(_assemble(face, variant, meshes[mesh], displacement, transform))
    return out


def _assemble(face, variant, mesh, displacement, transform) -> EvalFace:
    """The variant's EvalFace from a mesh operation's result.

    ``mesh`` is (vertices, faces, source, hm08_ids, truth): ``truth`` is None (weights and
    displacements interpolated through ``source``) or a pair (weights (n, 31), {unit: (n, 3)})
    given directly.
    """
    verts, faces, source, hm08_ids, truth = mesh
    a, t = transform[:3, :3], transform[:3, 3]
    v = verts @ a.T + t
    if truth is None:
        weights = np.asarray(source @ face.weights_true)
        disp = {u: np.asarray(source @ d) for u, d in displacement.items()}
    else:
        weights, disp = truth
    weights = weights / weights.sum(axis=1, keepdims=True)
    expressions = {u: v + d @ a.T for u, d in disp.items()}
    fp = face.fp_true @ a.T + t
    return EvalFace(
        name=f"seed{face.seed}/{variant}", vertices=v, faces=faces.copy(), fp_true=fp, iod_true=_iod(fp),
        weights_true=weights, expressions=expressions,
        fp_expression_offsets={u: o @ a.T for u, o in face.fp_expression_offsets.items()},
        units_scale=float(np.cbrt(np.linalg.det(a))), transform=transform, variant=variant, seed=face.seed,
        source=source, ethnicity=face.ethnicity, shape_weights=dict(face.shape_weights),
        hm08_ids=None if hm08_ids is None else hm08_ids.copy(),
        lip_gap=lip_gaps(face, verts, weights),
    )


def lip_sets(weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(upper, lower) boolean masks of the vertices of each lip: true weight from that lip's FPs
    over 0.2 and none from the other's (the lip bleed metric's definition, METRICS.md)."""
    up = [fp_index(n) + 1 for n in UPPER_LIP_FPS]
    lo = [fp_index(n) + 1 for n in LOWER_LIP_FPS]
    tu, tl = weights[:, up].sum(1), weights[:, lo].sum(1)
    return (tu > 0.2) & (tl < 1e-6), (tl > 0.2) & (tu < 1e-6)


def lip_gaps(base: EvalFace, verts: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(n,) each lip vertex's distance (over the IOD) to the base face's other lip; inf elsewhere.

    ``verts`` are in the base face's frame (reference metres) and ``weights`` are their true weights.
    """
    gap = np.full(len(verts), np.inf)
    b_up, b_lo = lip_sets(base.weights_true)
    v_up, v_lo = lip_sets(weights)
    for mine, other in ((v_up, b_lo), (v_lo, b_up)):
        tris = base.faces[other[base.faces].all(1)]
        if mine.any() and len(tris):
            _, _, _, d = remesh.closest_point_on_mesh(base.vertices, tris, verts[mine])
            gap[mine] = d / base.iod_true
    return gap


def _frame_transform(rng: np.random.Generator, scale: float, place: str) -> np.ndarray:
    rot = np.eye(3)
    shift = np.zeros(3)
    if place in ("rotated", "moved"):
        ax, ay = np.radians(rng.uniform(-MAX_ROTATION_DEG, MAX_ROTATION_DEG, size=2))
        rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
        ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
        rot = ry @ rx
    if place in ("shifted", "moved"):
        shift = rng.uniform(-MAX_SHIFT_M, MAX_SHIFT_M, size=3) * scale
    t = np.eye(4)
    t[:3, :3] = scale * rot
    t[:3, 3] = shift
    return t


def _from_closest(face: EvalFace, points: np.ndarray):
    _, tri, bary, _ = remesh.closest_point_on_mesh(face.vertices, face.faces, points)
    return remesh.barycentric_matrix(tri, bary, face.faces, len(face.vertices))


def _op_base(face):
    return face.vertices, face.faces, scipy.sparse.identity(len(face.vertices), format="csr"), face.hm08_ids, None


def _op_decimated(face):
    v, f = remesh.decimate(face.vertices, face.faces, DECIMATED_FACES)
    return v, f, _from_closest(face, v), None, None


def _op_subdivided(face):
    v1, f1, s1 = remesh.subdivide_midpoint(face.vertices, face.faces)
    v2, f2, s2 = remesh.split_sqrt3(v1, f1)
    return v2, f2, (s2 @ s1).tocsr(), None, None


def _op_retessellated(face):
    v1, f1, _ = remesh.subdivide_midpoint(face.vertices, face.faces)
    v2, f2 = remesh.decimate(v1, f1, len(face.faces))
    v3, tri, bary = remesh.relax_on_surface(v2, f2, face.vertices, face.faces, iterations=RETESSELLATE_ITERATIONS)
    return v3, f2, remesh.barycentric_matrix(tri, bary, face.faces, len(face.vertices)), None, None


def _op_face_crop(face, radius_iod=CROP_RADIUS_IOD):
    d = np.linalg.norm(face.vertices[:, None] - face.fp_true[None], axis=2).min(axis=1)
    inside = d < radius_iod * face.iod_true
    f = face.faces[inside[face.faces].all(axis=1)]
    f = f[remesh.largest_component(f, len(face.vertices))]
    v, f, kept = remesh.compact(face.vertices, f)
    source = scipy.sparse.identity(len(face.vertices), format="csr")[kept]
    ids = None if face.hm08_ids is None else face.hm08_ids[kept]
    return v, f, source, ids, None


def _op_shoulders(face, whole: bool = False):
    """The head with neck and shoulders: hm08 ``body`` faces above :data:`SHOULDERS_MIN_Y_DM`
    (``whole``: every ``body`` face, the whole figure, its face about a twenty-seventh of its height).

    The vertices the reference lacks get the root joint ``head`` as true weight (the paper's rule
    for what lies outside the face, section 6.1) and their own expression-unit displacements.
    """
    if face.hm08_ids is None or not face.shape_weights:
        raise ValueError("the shoulders variant needs a base face from make_face (hm08_ids and shape_weights)")
    base = makehuman.base_mesh()
    quads = np.array(base.group_faces("body"), dtype=np.int64)
    bv = base.vertices[quads]
    keep = (bv[:, :, 1] > SHOULDERS_MIN_Y_DM).all(axis=1) & (np.abs(bv[:, :, 0]) < SHOULDERS_MAX_X_DM).all(axis=1)
    if whole:
        keep = np.ones(len(quads), dtype=bool)
    tris = np.vstack([quads[keep][:, [0, 1, 2]], quads[keep][:, [0, 2, 3]]])
    ids = np.unique(np.concatenate([face.hm08_ids, tris.ravel()]))
    extra = np.setdiff1d(ids, face.hm08_ids)
    ids = np.concatenate([face.hm08_ids, extra])  # the base face's vertices first, in its order
    remap = np.full(len(base.vertices), -1, dtype=np.int64)
    remap[ids] = np.arange(len(ids))
    # Reference triangles where they exist (same triangulation), hm08 quads split elsewhere.
    ref_set = np.zeros(len(base.vertices), dtype=bool)
    ref_set[face.hm08_ids] = True
    outside = ~ref_set[tris].all(axis=1)
    faces = np.vstack([face.faces, remap[tris[outside]]])
    morphed = base.vertices[extra].copy()
    local = np.full(len(base.vertices), -1, dtype=np.int64)
    local[extra] = np.arange(len(extra))
    for path in sorted(face.shape_weights):
        idx, off = makehuman.read_target(path)
        m = local[idx] >= 0
        np.add.at(morphed, local[idx[m]], face.shape_weights[path] * off[m])
    verts = np.vstack([face.vertices, morphed * makehuman.HM08_TO_METRES])
    weights = np.zeros((len(ids), len(JOINT_NAMES)))
    weights[: len(face.vertices)] = face.weights_true
    weights[len(face.vertices):, 0] = 1.0
    paths = {_unit_name(p): p for p in makehuman.expression_units(face.ethnicity)}
    disp = {}
    for u, e in face.expressions.items():
        d_extra = makehuman.target_displacement(paths[u], len(base.vertices))[extra] * makehuman.HM08_TO_METRES
        disp[u] = np.vstack([e - face.vertices, d_extra])
    n_base = len(face.vertices)
    source = scipy.sparse.identity(len(ids), format="csr")[:, :n_base]
    return verts, faces, source.tocsr(), ids, (weights, disp)


def _op_rng(face, name: str) -> np.random.Generator:
    return np.random.default_rng([int(face.seed), zlib.crc32(name.encode())])


def _op_scan_holes(face):
    keep = _op_rng(face, "scan_holes").random(len(face.faces)) >= SCAN_HOLES_SHARE
    return face.vertices, face.faces[keep], scipy.sparse.identity(len(face.vertices), format="csr"), face.hm08_ids, None


def _op_split(face):
    corners = face.faces.ravel()
    source = scipy.sparse.identity(len(face.vertices), format="csr")[corners]
    ids = None if face.hm08_ids is None else face.hm08_ids[corners]
    return face.vertices[corners], np.arange(len(corners), dtype=np.int64).reshape(-1, 3), source, ids, None


def _op_mixed_winding(face):
    f = face.faces.copy()
    turn = _op_rng(face, "mixed_winding").random(len(f)) < MIXED_WINDING_SHARE
    f[turn] = f[turn][:, ::-1]
    return face.vertices, f, scipy.sparse.identity(len(face.vertices), format="csr"), face.hm08_ids, None


_MESH_OPS = {
    "base": _op_base,
    "decimated_2k": _op_decimated,
    "subdivided_100k": _op_subdivided,
    "retessellated": _op_retessellated,
    "face_crop": _op_face_crop,
    "face_mask": functools.partial(_op_face_crop, radius_iod=MASK_RADIUS_IOD),
    "shoulders": _op_shoulders,
    "body": functools.partial(_op_shoulders, whole=True),
    "scan_holes": _op_scan_holes,
    "split": _op_split,
    "mixed_winding": _op_mixed_winding,
}


# ---------------------------------------------------------------------------------------------
# Sets


#: MakeHuman's face helper geometry (separate parts of hm08): eyeballs, teeth, tongue, eyelashes
#: (``-1`` the lower lashes, ``-2`` the upper).
FACE_HELPERS: tuple[str, ...] = (
    "helper-l-eye", "helper-r-eye", "helper-upper-teeth", "helper-lower-teeth", "helper-tongue",
    "helper-l-eyelashes-1", "helper-r-eyelashes-1", "helper-l-eyelashes-2", "helper-r-eyelashes-2",
)


@dataclass
class HelperParts:
    """A base face with MakeHuman's helper geometry added, morphed as the face is."""

    vertices: np.ndarray  # (n + k, 3): the face's vertices, then the helpers'
    faces: np.ndarray  # (m + t, 3)
    parts: dict  # helper name -> (first vertex, end vertex) in ``vertices``
    displacements: dict  # expression unit -> (k, 3) displacement of the helpers' vertices


def with_helpers(face: EvalFace, names: Sequence[str] = FACE_HELPERS) -> HelperParts:
    """``face`` (a base face, :func:`make_face`) with the helper parts ``names`` added as separate
    parts (their quads split in two), morphed by the face's shape, and each expression unit's
    displacement of them (MakeHuman's targets move the helpers too: the truth for their motion)."""
    if face.variant != "base/m":
        raise ValueError(f"with_helpers takes a base face (variant base/m); got {face.variant}")
    base = makehuman.base_mesh()
    n_all = len(base.vertices)
    morphed = morphed_base(face.shape_weights)
    verts, tris, parts, ids = [face.vertices], [face.faces], {}, []
    n = len(face.vertices)
    for name in names:
        polys = base.group_faces(name)
        if not polys:
            raise ValueError(f"hm08 has no helper group {name!r}")
        t = np.array([(p[0], p[k], p[k + 1]) for p in polys for k in range(1, len(p) - 1)], dtype=np.int64)
        used = np.unique(t)
        remap = np.full(n_all, -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        verts.append(morphed[used] * makehuman.HM08_TO_METRES)
        tris.append(remap[t] + n)
        parts[name] = (n, n + len(used))
        ids.append(used)
        n += len(used)
    ids_all = np.concatenate(ids) if ids else np.zeros(0, dtype=np.int64)
    paths = {_unit_name(p): p for p in makehuman.expression_units(face.ethnicity)}
    disp = {u: makehuman.target_displacement(paths[u], n_all)[ids_all] * makehuman.HM08_TO_METRES
            for u in face.expressions}
    return HelperParts(np.vstack(verts), np.vstack(tris), parts, disp)


def eval_set(seeds: Iterable[int], variants: Iterable[str] = DEFAULT_VARIANTS, *,
             reference: Rig | None = None, shape_strength: float = 1.0,
             units: Sequence[str] | None = None, age: float | None = None,
             one_ethnicity: str | None = None) -> Iterator[EvalFace]:
    """Every variant of one face per seed, lazily: face by face, variants in the given order.

    ``"base/m"`` among ``variants`` yields the base face itself; ``age`` and ``one_ethnicity`` as
    :func:`make_face`'s.
    """
    variants = tuple(variants)
    for v in variants:
        parse_variant(v)
    ref = default_reference() if reference is None else reference
    for seed in seeds:
        face = make_face(seed, ref, shape_strength=shape_strength, units=units, age=age, one_ethnicity=one_ethnicity)
        others = [v for v in variants if v != "base/m"]
        made = dict(zip(others, make_variants(face, seed=seed, variants=others)))
        for v in variants:
            yield face if v == "base/m" else made[v]


def fixture_faces(seeds: Sequence[int] = (0, 1), *, reference: Rig | None = None,
                  variants: Sequence[str] = FIXTURE_VARIANTS) -> list[EvalFace]:
    """A small deterministic set for tests: :data:`FIXTURE_VARIANTS` with :data:`FIXTURE_UNITS`."""
    return list(eval_set(seeds, variants, reference=reference, units=FIXTURE_UNITS))

