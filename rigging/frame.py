"""The common frame: a similarity that maps the target into the reference's frame, found without
landmarks.

The first trial (DESIGN.md) showed the pipeline lives or dies on the frame: bounding boxes frame a
head with a neck differently from a face-only mesh. Here the frame comes from the face itself:

1. :func:`locate_face` - masked normalised cross-correlation of the reference's frontal face depth
   (a template) against a depth image of the whole target, over scales: finds where the face is and
   how large it is, whatever else the mesh holds (neck, shoulders, the back of the head) and in any
   units.
2. :func:`refine_similarity` - trimmed similarity ICP of the reference face onto the target surface:
   fixes scale and position and recovers a rotation up to about 20 degrees off frontal.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import fft, ndimage

from rigging.kdtree import KDTree
from rigging.depth import DepthFn, DepthImage, render_depth
from rigging.rbf import Similarity, fit_similarity

#: Pixels across the target's largest XY extent in the face search image: enough to resolve a face
#: that fills a sixth of the image (a bust with shoulders) at 25 px per IOD.
SEARCH_PIXELS = 96

#: Where no placement fits well (WIDE_SEARCH_RESIDUAL_IOD), the search runs again on an image this
#: many pixels across (0: off): a face that is a small part of the mesh (a whole body: its IOD about
#: a twenty-seventh of its height, 3.6 of SEARCH_PIXELS' pixels) at SEARCH_IOD_PX's sizes.
WIDE_SEARCH_PIXELS = 384
#: ... where the best placement fits worse than this (ICP residual over the IOD; or than
#: :data:`ORIENT_EDGE_SHARE` of the mesh's median edge, if more: a 1k-triangle face's right frame
#: fits at 0.051, its edges 0.16 IOD), and fits this many of its best placements per yaw (a
#: body's chest and belly match the template better than its face, at other scales: the face
#: ranked 4th and 5th on seed 15992's).
WIDE_SEARCH_RESIDUAL_IOD = 0.045
WIDE_CANDIDATES = 8

#: Where the best placement fits worse than this (ICP residual over the IOD; right frames fit to
#: 0.01-0.03, a 2k decimation's up to 0.046), the target is searched again turned to each of the
#: other 23 axis-aligned orientations (:data:`_AXIS_TURNS`; 0: off): a face turned beyond the
#: yaws' reach, upside down (it fit at 0.044 and was rigged upside down with no warning) or in a
#: Z-up file.
ORIENT_SEARCH_RESIDUAL_IOD = 0.035
#: ... or than this share of the target's median edge (in IODs), if more: a coarse mesh's right
#: frame fits less closely (2k decimations: edges 0.11 IOD, residuals up to 0.046; measured
#: residual over edge at most 0.55 on 240 fresh targets of 6 variants, seeds 15920-15959).
ORIENT_EDGE_SHARE = 0.6
#: Placements fitted per turn and yaw (3 found 10 of 20 faces turned from -Z or Z-up by a further
#: 20 degrees about a random axis, 8 all 20; 54 random turns within 20, 30, 40, 50 degrees of an
#: axis-aligned one, seeds 16030-16032: 18, 15, 12, 13 of 18).
TURN_CANDIDATES = 8
#: The first this many turns (:data:`_AXIS_TURNS`, as given) are tried before the wide search: a
#: 12k head in a Z-up file or upside down rigged in 0.61-0.69 s instead of 1.36-1.57 s; a whole
#: body pays 0.73-0.87 -> 0.82-0.98 s (seeds 16001-16003).
QUICK_TURNS = 4
#: A placement turned more than UPRIGHT_DEG from the mesh as given is taken over the best upright
#: one only where it fits better than this share of its residual: a face turned in its file fits
#: its right turn several times better than any upright placement (0.01-0.035 against 0.06-0.25
#: IOD), while a flat face (a 1-year-old's, seed12010's bust) that fits the search's bar poorly
#: upright may fit the back of its head about as well (0.031 against 0.038 IOD).
TURNED_MARGIN = 0.7
UPRIGHT_DEG = 60.0
#: ... and so is the best of the younger templates' upright placements (``younger_search``) that
#: cleared no bar, where the turns then chose a template on a turned placement (before, it was
#: compared only where no template had been chosen): seed19320's face mask at 1 year fit its own
#: template upright at 0.038 IOD, the 6-year-old's upside down at 0.034, and was refused as no face
#: (forced: 68 %; now 2.7 %). The same FPs to the bit on 119 other fresh 1-year-olds (seeds
#: 19300-19329 x base, decimated, re-tessellated, face mask), 80 more (18700-18739 x face mask,
#: bust) and 165 adults (19250-19264 x 11 variants).
YOUNG_OVER_TURNED = True


def _orient_bar(iod: float, edge: float, sim: Similarity) -> float:
    """The residual (reference units) over which :func:`align_to_reference` tries the other axis
    turns, for a target of median edge length ``edge`` placed by ``sim``."""
    return max(ORIENT_SEARCH_RESIDUAL_IOD * iod, ORIENT_EDGE_SHARE * edge * sim.scale)


def _axis_turns() -> list[np.ndarray]:
    """The 23 rotations other than the identity that map the axes onto axes (signed permutations of
    determinant 1), the likeliest first: half turns about Y (a face looking down -Z) and Z (upside
    down), quarter turns about X (Z up), about Y, about Z, then the rest."""
    import itertools

    def rot(axis: int, quarter: int) -> np.ndarray:
        a = np.pi / 2 * quarter
        c, s_ = round(np.cos(a)), round(np.sin(a))
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        m = np.eye(3)
        m[i, i], m[i, j], m[j, i], m[j, j] = c, -s_, s_, c
        return m

    first = [rot(1, 2), rot(2, 2), rot(0, 1), rot(0, 3), rot(1, 1), rot(1, 3), rot(2, 1), rot(2, 3), rot(0, 2)]
    out = list(first)
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            m = np.zeros((3, 3))
            m[range(3), perm] = signs
            if np.linalg.det(m) > 0 and not np.allclose(m, np.eye(3)) and not any(np.allclose(m, o) for o in out):
                out.append(m)
    return out


_AXIS_TURNS = _axis_turns()

#: Candidate IOD sizes in search-image pixels (log-spaced), from a bust to a tightly cropped face.
SEARCH_IOD_PX = np.geomspace(8.0, 68.0, 13)

#: Extra yaw angles (degrees) the face search tries the target at.
TRY_YAW_DEG = 20.0

#: Frame ICP pairs need normals within about 45 degrees of each other.
MIN_NORMAL_COS = 0.7

#: Minimum share of the template's pixels that must see the target for a match to count.
MIN_OVERLAP = 0.6


@dataclass
class FaceTemplate:
    """The reference face as a template for :func:`locate_face` (cached per reference)."""

    depth: np.ndarray      # (h, w) float64, NaN outside the face
    mask: np.ndarray       # (h, w) bool
    center_xy: np.ndarray  # (2,) reference XY of the template centre
    iod_px: float          # IOD in template pixels
    iod: float             # reference IOD
    px: float              # template pixel size (reference units)
    scaled: dict = field(default_factory=dict, repr=False, compare=False)  # (k, h, w) -> _ScaledTemplate


def face_box(fp: np.ndarray, iod: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """XY bounds of the face around FPs (30, 3): brows to chin, cheek to cheek, plus a margin."""
    lo = fp[:, :2].min(0)
    hi = fp[:, :2].max(0)
    return ((lo[0] - 0.25 * iod, hi[0] + 0.25 * iod), (lo[1] - 0.15 * iod, hi[1] + 0.45 * iod))


def make_template(vertices: np.ndarray, faces: np.ndarray, fp: np.ndarray, iod: float, *,
                  iod_px: float = 48.0, depth_fn: DepthFn | None = None) -> FaceTemplate:
    (x0, x1), (y0, y1) = face_box(fp, iod)
    px = iod / iod_px
    w = int(round((x1 - x0) / px))
    h = int(round((y1 - y0) / px))
    img = render_depth(vertices, faces, ((x0, x0 + w * px), (y1 - h * px, y1)), (h, w), depth_fn=depth_fn)
    return FaceTemplate(depth=img.depth, mask=img.mask, center_xy=np.array([x0 + w * px / 2, y1 - h * px / 2]),
                        iod_px=iod_px, iod=iod, px=px)


#: Precision of the face search's transforms.
NCC_DTYPE = np.float32
#: A channel's variance under the template below this share of its raw second moment is the
#: transforms' round-off (float32: a relative 1e-7 per sum, grown by the cancellation), not shape.
NCC_FLAT_SHARE = 1e-4


class _MaskedNCC:
    """Masked normalised cross-correlation (Padfield 2012) of one image against many templates.

    The image's transforms are computed once per transform size; each template costs a few inverse
    FFTs (its own transforms come from ``template_fft``, which a caller may cache). ``scores`` gives,
    for every placement of the template's centre on the image, the NCC over the pixels both masks
    keep, and how many those are.
    """

    def __init__(self, channels: list[np.ndarray], mask: np.ndarray) -> None:
        self.mask = mask.astype(np.float64)
        self.channels = [np.where(mask, c, 0.0) for c in channels]
        self.h, self.w = mask.shape
        self._image_fft: dict[tuple[int, int], tuple] = {}

    def fft_shape(self, template_shape: tuple[int, int]) -> tuple[int, int]:
        """The smallest fast transform size that keeps every placement of a template's centre on the
        image free of wrap-around: image size plus half the template (the full linear correlation,
        image plus template, is not needed since only centres on the image are scored)."""
        return tuple(fft.next_fast_len(max(t, n + (t + 1) // 2 + 1))
                     for n, t in zip((self.h, self.w), template_shape))

    def _image(self, shape: tuple[int, int]) -> tuple:
        cached = self._image_fft.get(shape)
        if cached is None:
            stack = np.stack([self.mask] + self.channels + [c * c for c in self.channels])
            f = fft.rfft2(stack.astype(NCC_DTYPE), shape)  # one call for all: (1 + 2 channels, ...)
            k = len(self.channels)
            cached = (f[0], list(f[1:1 + k]), list(f[1 + k:]))
            self._image_fft[shape] = cached
        return cached

    def scores(self, tfft: "_TemplateFFT") -> tuple[np.ndarray, np.ndarray]:
        shape = tfft.shape
        f_m, f_is, f_iis = self._image(shape)
        r0, c0 = tfft.template_shape[0] // 2, tfft.template_shape[1] // 2
        h, w = self.h, self.w

        def back(f):
            return fft.irfft2(f, shape)[r0:r0 + h, c0:c0 + w].astype(np.float64)

        f_tm = tfft.f_tm
        n = back(f_m * f_tm)
        n_safe = np.maximum(n, 1.0)
        total = np.zeros_like(n)
        for f_t, f_tt, f_i, f_ii in zip(tfft.f_t, tfft.f_tt, f_is, f_iis):
            si = back(f_i * f_tm)
            sii = back(f_ii * f_tm)
            st = back(f_m * f_t)
            stt = back(f_m * f_tt)
            sit = back(f_i * f_t)
            num = sit - si * st / n_safe
            var_i = sii - si * si / n_safe
            var_t = stt - st * st / n_safe
            # A channel with no variance under the template (a flat or evenly sloped stretch: a
            # plane's vertical gradient) has no shape to match: its score is 0, not the float32
            # transforms' round-off over round-off (a plane scored 2e11 before). A variance under
            # NCC_FLAT_SHARE of the channel's raw second moment is that round-off.
            flat = (var_i <= NCC_FLAT_SHARE * np.abs(sii)) | (var_t <= NCC_FLAT_SHARE * np.abs(stt))
            c = num / np.sqrt(np.where(flat, 1.0, var_i * var_t))
            total += np.where(flat, 0.0, np.clip(c, -1.0, 1.0))
        return total / len(tfft.f_t), n


@dataclass
class _TemplateFFT:
    """Transforms of one scaled template (flipped, masked) at one transform size."""

    shape: tuple[int, int]
    template_shape: tuple[int, int]
    f_tm: np.ndarray
    f_t: list
    f_tt: list


def template_fft(templates: list[np.ndarray], tmask: np.ndarray, shape: tuple[int, int]) -> _TemplateFFT:
    """The template-side transforms :meth:`_MaskedNCC.scores` needs."""
    flip = (slice(None, None, -1), slice(None, None, -1))
    tm = tmask.astype(NCC_DTYPE)[flip]
    tts = [np.where(tmask, t, 0.0).astype(NCC_DTYPE)[flip] for t in templates]
    return _TemplateFFT(shape=tuple(shape), template_shape=tmask.shape, f_tm=fft.rfft2(tm, shape),
                        f_t=[fft.rfft2(tt, shape) for tt in tts], f_tt=[fft.rfft2(tt * tt, shape) for tt in tts])


def _gradients(depth: np.ndarray, mask: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """Depth gradients (pixel units) and the mask of pixels where both are trustworthy: inside the
    surface, away from the silhouette, and not steeper than :data:`MAX_SLOPE`."""
    d = np.where(mask, depth, 0.0)
    gy, gx = np.gradient(d)
    inner = ndimage.binary_erosion(mask, iterations=1)
    ok = inner & (np.abs(gx) < MAX_SLOPE) & (np.abs(gy) < MAX_SLOPE)
    return [gx, gy], ok


#: Slope (depth per pixel) above which a pixel is a silhouette or a fold, not face shape.
MAX_SLOPE = 3.0


@dataclass
class FaceLocation:
    similarity: Similarity  # target -> reference frame (no rotation)
    score: float
    iod_target: float       # estimated IOD in target units
    candidates: list = None  # the best placement at each scale (score, Similarity), best first


def locate_face(template: FaceTemplate, vertices: np.ndarray, faces: np.ndarray, *,
                depth_fn: DepthFn | None = None, pixels: int = SEARCH_PIXELS) -> FaceLocation:
    """Find the face in the target by masked NCC of the reference face template over scales.

    The match runs on depth gradients: NCC removes each channel's mean, so a face turned up to
    about 20 degrees (a constant extra slope) still matches its frontal template.
    """

    v = np.asarray(vertices, dtype=np.float64)
    lo = v[:, :2].min(0)
    hi = v[:, :2].max(0)
    ext = float((hi - lo).max()) * 1.04
    c = (lo + hi) / 2
    bounds = ((c[0] - ext / 2, c[0] + ext / 2), (c[1] - ext / 2, c[1] + ext / 2))
    img = render_depth(v, faces, bounds, (pixels, pixels), depth_fn=depth_fn)
    pt = ext / pixels
    chans, imask = _gradients(img.depth / pt, img.mask)
    ncc_engine = _MaskedNCC(chans, imask)
    image_pixels = int(imask.sum())
    found = []
    for k in SEARCH_IOD_PX:
        scaled = _scaled_template(template, float(k), ncc_engine)
        if scaled.pixels == 0 or MIN_OVERLAP * scaled.pixels > image_pixels:
            continue  # the template cannot overlap the image enough anywhere
        ncc, n = ncc_engine.scores(scaled.fft)
        ok = n >= MIN_OVERLAP * scaled.pixels
        if not ok.any():
            continue
        ncc = np.where(ok, ncc, -np.inf)
        idx = np.unravel_index(int(np.argmax(ncc)), ncc.shape)
        found.append((float(ncc[idx]), (k, idx, scaled.shape)))
    if not found:
        raise ValueError("no placement of the face template overlaps the mesh")
    found.sort(key=lambda c: -c[0])
    cands = [(sc, _placement(template, img, pt, *arg)) for sc, arg in found]
    return FaceLocation(cands[0][1], cands[0][0], template.iod / cands[0][1].scale, cands)


def placement_ncc(template: FaceTemplate, vertices: np.ndarray, faces: np.ndarray, *,
                  depth_fn: DepthFn | None = None) -> float:
    """The face search's NCC (depth gradients, masked) of ``template`` against the target at one
    placement: ``vertices`` already in the template's reference frame, rendered over the
    template's own box at its resolution. -1 where the two overlap on under :data:`MIN_OVERLAP` of
    the template's trustworthy pixels."""
    h, w = template.depth.shape
    x0 = template.center_xy[0] - w * template.px / 2
    y1 = template.center_xy[1] + h * template.px / 2
    img = render_depth(vertices, faces, ((x0, x0 + w * template.px), (y1 - h * template.px, y1)), (h, w),
                       depth_fn=depth_fn)
    tch, tok = _gradients(template.depth / template.px, template.mask)
    ich, iok = _gradients(img.depth / template.px, img.mask)
    both = tok & iok
    if both.sum() < max(MIN_OVERLAP * tok.sum(), 1):
        return -1.0
    total = 0.0
    for a, b in zip(tch, ich):
        a, b = a[both] - a[both].mean(), b[both] - b[both].mean()
        den = np.sqrt((a * a).sum() * (b * b).sum())
        total += float(np.clip((a * b).sum() / den, -1.0, 1.0)) if den > 0 else 0.0
    return total / len(tch)


def scale_templates(template: FaceTemplate) -> None:
    """Scale ``template`` to every :data:`SEARCH_IOD_PX` size of the face search now (the cache
    :func:`locate_face` fills as it goes; its search image is always SEARCH_PIXELS square)."""
    n = SEARCH_PIXELS
    engine = _MaskedNCC([np.zeros((n, n)), np.zeros((n, n))], np.zeros((n, n), dtype=bool))
    for k in SEARCH_IOD_PX:
        _scaled_template(template, float(k), engine)


@dataclass
class _ScaledTemplate:
    shape: tuple[int, int]  # template size in search-image pixels
    pixels: int             # trustworthy template pixels
    fft: _TemplateFFT


def _scaled_template(template: FaceTemplate, k: float, engine: _MaskedNCC) -> _ScaledTemplate:
    """The template at ``k`` search pixels per IOD, with its transforms (cached on the template: they
    depend on the search-image size only, never on the target)."""
    key = (k, engine.h, engine.w)
    cached = template.scaled.get(key)
    if cached is not None:
        return cached
    from skimage.transform import resize

    f = k / template.iod_px
    shape = (max(3, int(round(template.depth.shape[0] * f))), max(3, int(round(template.depth.shape[1] * f))))
    tdepth = np.where(template.mask, template.depth, 0.0)
    tm = resize(template.mask.astype(np.float64), shape, order=1, anti_aliasing=False) > 0.99
    td = resize(tdepth, shape, order=1, anti_aliasing=f < 1) / (template.px / f)
    tch, tok = _gradients(td, tm)
    cached = _ScaledTemplate(shape=shape, pixels=int(tok.sum()),
                             fft=template_fft(tch, tok, engine.fft_shape(shape)))
    template.scaled[key] = cached
    return cached


#: Template placements (per yaw) handed on to the ICP, which picks the one that fits the surface
#: best (NCC alone favours small templates, which match by chance more easily) ...
CANDIDATES = 3
#: ... and when even the best of those fits worse than this (ICP residual over the IOD; a good frame
#: fits to ~0.03), the best placements at every other scale too (a face mask whose brow and eyes
#: matched the template's nose and mouth at twice the size: 0.16 -> 0.03).
RETRY_RESIDUAL_IOD = 0.06
#: The turned searches (:data:`TRY_YAW_DEG`) are skipped when the target as given fits this well
#: (ICP residual over the IOD). Measured on 96 frames (8 seeds x 6 variants, each also turned by a
#: random 10-20 degrees): 0.03 skips them for 64 % of the targets, halves the stage's time and moves
#: no frame by more than 1 % IOD; 0.035 moved two by 1.1 %.
EARLY_ACCEPT_IOD = 0.03


def _placement(template, img, pt, k, ij, shape) -> Similarity:
    i, j = ij
    # The template's centre pixel ((h // 2, w // 2) after the flip) sits at (i, j).
    ci = i + (shape[0] - 1) / 2 - (shape[0] // 2)
    cj = j + (shape[1] - 1) / 2 - (shape[1] // 2)
    center = img.pixels_to_xy(np.array([[ci, cj]]))[0]
    iod_t = k * pt
    s = template.iod / iod_t
    # z: match the template's median depth to the target's under it.
    tz = np.nanmedian(template.depth)
    hh, ww = shape
    r0 = max(0, int(round(ci - hh / 2)))
    c0 = max(0, int(round(cj - ww / 2)))
    patch = img.depth[r0:r0 + hh, c0:c0 + ww]
    z = np.nanmedian(patch) if np.isfinite(patch).any() else np.nanmedian(img.depth)
    t = np.array([template.center_xy[0] - s * center[0], template.center_xy[1] - s * center[1], tz - s * z])
    return Similarity(s, np.eye(3), t)


def _quantile(x: np.ndarray, q: float) -> float:
    """``np.quantile(x, q)`` of a 1-D array (linear interpolation): the same value, computed as
    numpy does from the two order statistics of one partition, in a twentieth of the time (13
    against 270 us for 1500 values)."""
    n = len(x)
    vi = (n - 1) * q
    lo = int(np.floor(vi))
    hi = min(lo + 1, n - 1)
    t = vi - lo
    part = np.partition(x, (lo, hi))
    a, b = part[lo], part[hi]
    diff = b - a
    return float(b - diff * (1 - t)) if t >= 0.5 else float(a + diff * t)


def refine_similarity(ref_points: np.ndarray, target_points: np.ndarray, init: Similarity, *,
                      iterations: int = 20, keep: float = 0.8, with_rotation: bool = True,
                      tree: KDTree | None = None, ref_normals: np.ndarray | None = None,
                      target_normals: np.ndarray | None = None) -> tuple[Similarity, float]:
    """Trimmed similarity ICP: reference face points onto the target point set.

    Parameters
    ----------
    ref_points : (k, 3) float64
        Reference face samples, in the reference frame.
    target_points : (n, 3) float64
        Target surface samples, in the target's own frame.
    init : Similarity
        Target -> reference frame, from :func:`locate_face`.

    Returns
    -------
    (Similarity target -> reference, mean trimmed residual in reference units)
    """
    tree = tree or KDTree(target_points)
    sim = init  # target -> ref
    res = np.inf
    for it in range(iterations):
        inv = sim.inverse()
        p = inv(ref_points)  # reference samples in the target frame
        d, idx = tree.query(p)
        q = target_points[idx]
        if ref_normals is not None and target_normals is not None:
            # Pairs whose normals disagree (the chin against the neck or a shoulder) do not count.
            cos = ((ref_normals @ sim.rotation) * target_normals[idx]).sum(1)
            d = np.where(cos > MIN_NORMAL_COS, d, np.inf)
        fin = np.isfinite(d)
        if fin.sum() < 10:
            break
        thr = _quantile(d[fin], keep)
        m = d <= thr
        # Fit ref = S(target) on the kept pairs.
        new = fit_similarity(q[m], ref_points[m])
        if not with_rotation:
            new = Similarity(new.scale, np.eye(3), ref_points[m].mean(0) - new.scale * q[m].mean(0))
        res = float(np.mean(d[m]) * sim.scale * (1.0 + (1.0 - fin.mean())))
        delta = np.abs(new.scale / sim.scale - 1) + np.linalg.norm(new.rotation - sim.rotation)
        sim = new
        if delta < 1e-5 and it > 3:
            break
    return sim, res


@dataclass
class ScaledFrame:
    """``y = scales * sim(x) + shift``: a similarity, then a scale along each reference axis (the
    target face's proportions made the reference's)."""

    sim: Similarity
    scales: np.ndarray  # (3,)
    shift: np.ndarray   # (3,)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.sim(x) * self.scales + self.shift

    def inverse(self) -> "_InverseScaledFrame":
        return _InverseScaledFrame(self)


@dataclass
class _InverseScaledFrame:
    frame: ScaledFrame

    def __call__(self, y: np.ndarray) -> np.ndarray:
        f = self.frame
        return f.sim.inverse()((np.asarray(y, dtype=np.float64) - f.shift) / f.scales)


#: Each reference axis's scale of :func:`fit_axis_scales` stays within these bounds ...
AXIS_SCALE_RANGE = (0.75, 1.35)
#: ... and its iterations stop when no scale changes by more than this (relative).
AXIS_FIT_TOL = 1e-4
#: The per-axis fit is a local one: from the similarity it may stop at a compromise where a face's
#: height differs much from the reference's for its width (seed16688/base, an old asian face, short
#: and wide: from the similarity 1.02 along y, residual 0.0187 IOD; from 1.3, 1.32 and 0.0138; FP
#: error 8.9 -> 1.4 %). The frame's fit is also run from these scales (x, y, z), on
#: AXIS_START_SAMPLES of the reference's samples, and the best of them is fitted on all of them
#: where both residuals are under AXIS_START_MARGIN of the fit from the similarity's (30-60 ms at
#: 12k triangles, median 37 over bench.rig_speed's 5 faces in a slow hour; the first fit 26-77).
AXIS_STARTS = ((1.0, 1.15, 1.0), (1.0, 1.3, 1.0), (1.0, 0.87, 1.0))
AXIS_START_SAMPLES = 300
AXIS_START_MARGIN = 0.95
#: A start still fitting this much worse than the similarity's fit after this many iterations is
#: given up (it goes back to that fit's minimum, slowly: 1.15-1.55 x after 12 on faces of ordinary
#: proportions; the starts that won, 0.94-1.01 x).
AXIS_START_GIVE_UP = (12, 1.2)
#: ... and one whose scales end within this of the first fit's is in its minimum (not refitted).
AXIS_START_SAME = 0.05


def fit_axis_scales(ref_points: np.ndarray, ref_normals: np.ndarray, points: np.ndarray, normals: np.ndarray, *,
                    iterations: int = 40, keep: float = 0.8, starts: Sequence[Sequence[float]] = ()
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Trimmed ICP of a rotation, then a scale and a shift along each axis:
    ``ref_points ~ scales * (points @ rotation.T) + shift`` (the target's surface samples
    ``points``, in the reference frame after the similarity; pairs whose normals disagree dropped,
    the nearest ``keep`` share kept; each iteration fits the rotation with the scales fixed, then
    the scales). A similarity fits a face much narrower or longer than the reference by a
    compromise, its pitch included (seed15249: its FPs are 1.17 x and 0.88 x the reference's
    along x and y after the best similarity; this fit measures 1.16 and 0.90 on its surface; faces
    of ordinary proportions 0.96-1.03). Scales converge slowly (an ICP's linear rate: seed15249's
    face mask reached 0.95, 0.90 and 0.85 down after 10, 20 and 40 iterations); faces of ordinary
    proportions stop after a few (:data:`AXIS_FIT_TOL`).

    ``starts``: scales (x, y, z) to fit from too (about the centre of the pairs at the start), as
    well as from the similarity (ones): each fitted on :data:`AXIS_START_SAMPLES` of
    ``ref_points`` (given up as :data:`AXIS_START_GIVE_UP` says), the best compared with the first
    fit's residual on them and, where it fits better by :data:`AXIS_START_MARGIN` and ends away
    from the first fit's scales (:data:`AXIS_START_SAME`), refitted on all of them and returned
    where it fits better there by that margin too (:data:`AXIS_STARTS`).

    Returns (rotation (3, 3), scales (3,), shift (3,), residual: the last iteration's mean kept
    pair distance, times one plus the share of pairs dropped for their normals, as
    :func:`refine_similarity`'s)."""
    tree = KDTree(points)
    best = _axis_icp(tree, ref_points, ref_normals, points, normals, np.ones(3), np.zeros(3), iterations, keep)
    if not len(starts):
        return best

    def shift(p: np.ndarray, d: np.ndarray) -> np.ndarray:
        # scales d about the centre of the pairs as they are
        _, j = tree.query(p)
        return p.mean(0) - d * points[j].mean(0)

    # The starts are compared on a subsample (a fit from one takes as many iterations as the first),
    # the best one fitted on all the samples where it fits better.
    starts = np.asarray(starts, dtype=np.float64)
    pick = np.random.default_rng(0).choice(len(ref_points), min(AXIS_START_SAMPLES, len(ref_points)), replace=False)
    sp, sn = ref_points[pick], ref_normals[pick]
    pairs = _axis_pairs(tree, sp, sn, normals, *best[:3], keep)
    first = np.inf if pairs is None else pairs[0]  # the first fit's residual, on the subsample
    fits = [_axis_icp(tree, sp, sn, points, normals, d, shift(sp, d), iterations, keep,
                      give_up=(AXIS_START_GIVE_UP[0], AXIS_START_GIVE_UP[1] * first)) for d in starts]
    k = int(np.argmin([f[3] for f in fits]))
    # (one that ends near the first fit's scales is in its minimum: not refitted)
    if fits[k][3] < AXIS_START_MARGIN * first and np.abs(fits[k][1] - best[1]).max() > AXIS_START_SAME:
        d = starts[k]
        fit = _axis_icp(tree, ref_points, ref_normals, points, normals, d, shift(ref_points, d), iterations, keep)
        if fit[3] < AXIS_START_MARGIN * best[3]:
            best = fit
    return best


def _axis_pairs(tree: KDTree, ref_points: np.ndarray, ref_normals: np.ndarray, normals: np.ndarray,
                rot: np.ndarray, d: np.ndarray, t: np.ndarray, keep: float
                ) -> tuple[float, np.ndarray, np.ndarray] | None:
    """(residual, kept pairs' mask, their target indices) of :func:`_axis_icp` at ``rot``, ``d``,
    ``t``; None where fewer than 10 pairs agree in their normals."""
    # Reference samples in the points' frame: undo the shift, the scales and the rotation.
    dist, j = tree.query(((ref_points - t) / d) @ rot)
    ok = ((ref_normals * d) @ rot * normals[j]).sum(1) > MIN_NORMAL_COS * np.linalg.norm(ref_normals * d, axis=1)
    if ok.sum() < 10:
        return None
    m = ok & (dist <= _quantile(dist[ok], keep))
    return float(np.mean(dist[m]) * (1.0 + (1.0 - ok.mean()))), m, j


def _axis_icp(tree: KDTree, ref_points: np.ndarray, ref_normals: np.ndarray, points: np.ndarray,
              normals: np.ndarray, d: np.ndarray, t: np.ndarray, iterations: int, keep: float,
              give_up: tuple[int, float] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """:func:`fit_axis_scales` from scales ``d`` and shift ``t`` (``tree``: over ``points``);
    ``give_up`` (iteration, residual): the fit stops there, its residual inf, if it is still over
    that residual."""
    rot = np.eye(3)
    res = np.inf
    lo, hi = AXIS_SCALE_RANGE
    for it in range(iterations):
        if give_up is not None and it == give_up[0] and res > give_up[1]:
            return rot, d, t, np.inf
        pairs = _axis_pairs(tree, ref_points, ref_normals, normals, rot, d, t, keep)
        if pairs is None:
            break
        res, m, j = pairs
        q, r = points[j[m]], ref_points[m]
        # The rotation, scales fixed: q onto the reference samples with the scales undone.
        rot = fit_similarity(q, (r - t) / d, with_scale=False).rotation
        qr = q @ rot.T
        qm, rm = qr.mean(0), r.mean(0)
        qc = qr - qm
        new = np.clip(((qc * (r - rm)).sum(0)) / np.maximum((qc * qc).sum(0), 1e-30), lo, hi)
        t = rm - new * qm
        change = float(np.abs(new / d - 1).max())
        d = new
        if change < AXIS_FIT_TOL and it > 2:
            break
    return rot, d, t, res


def rotation_angle_deg(r: np.ndarray) -> float:
    """Angle of rotation matrix ``r`` in degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0))))


def frontal_view_bounds(fp: np.ndarray, iod: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """Square XY bounds of the registration depth images in the reference frame: the face and a
    margin of about half an IOD (forehead, cheeks, chin)."""
    (x0, x1), (y0, y1) = face_box(fp, iod)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    half = max(x1 - x0, y1 - y0) / 2 + 0.3 * iod
    return ((cx - half, cx + half), (cy - half, cy + half))


__all__ = ["FaceTemplate", "make_template", "locate_face", "scale_templates", "refine_similarity", "face_box",
           "fit_axis_scales", "ScaledFrame", "frontal_view_bounds", "DepthImage", "ndimage"]


#: With ``axis_rank``, candidate frames fitting within this factor of the best ICP residual whose
#: scales differ from its by more than :data:`AXIS_RANK_SCALE_GAP` (relative) are ranked again
#: by the residual after :func:`fit_axis_scales` (of :data:`AXIS_RANK_ITERATIONS`): a face of
#: other proportions fits a similarity of the wrong scale better than the right one, and the
#: per-axis fit from there finds no better (seed15249's bust: 1.25 x the scale of its FPs' best
#: similarity, residual 0.033 against 0.040 for the one at 1.03, whose per-axis fit reaches 0.016
#: against 0.023).
AXIS_RANK_RESIDUAL = 1.5
#: Each candidate placement's ICP (on the 600-point subsample): FIT_ITERATIONS, except that one
#: whose residual after FIT_FIRST_ITERATIONS is over FIT_KEEP_FACTOR times the best so far stops
#: there (the winners fit to 0.01-0.06 IOD, the others 0.1-0.25; over AXIS_RANK_RESIDUAL times the
#: best, they are never chosen). Measured on 240 fresh targets (seeds 15500-15539 x 6 variants) and
#: 30 turned 20 degrees (15600-15614 x base, face mask): the same FP errors, weight errors and lip
#: bleed to the digits printed; 12k, interleaved over seeds 1000-1007: 0.99 of the time (0.95-1.01
#: per face), more where the turned or the other placements are searched.
FIT_ITERATIONS = 10
FIT_FIRST_ITERATIONS = 4
FIT_KEEP_FACTOR = 2.0
AXIS_RANK_SCALE_GAP = 0.08
AXIS_RANK_ITERATIONS = 20


def _rank_by_axis_fit(fitted: list, best: tuple, sub: np.ndarray, subn: np.ndarray, pts: np.ndarray,
                      tn: np.ndarray) -> tuple:
    """The candidate (similarity, residual, score) of ``fitted`` whose per-axis fit fits best, among
    those near ``best`` in residual that disagree with it in scale (else ``best``)."""
    near = [c for c in fitted if c[1] <= AXIS_RANK_RESIDUAL * best[1]]
    if not any(abs(c[0].scale / best[0].scale - 1) > AXIS_RANK_SCALE_GAP for c in near):
        return best
    # One per scale (the same placement found again from another yaw fits the same).
    pool: list = []
    for c in sorted(near, key=lambda c: c[1]):
        if all(abs(c[0].scale / o[0].scale - 1) > 0.02 for o in pool):
            pool.append(c)

    def after_axes(c):
        sim = c[0]
        return fit_axis_scales(sub, subn, sim(pts), tn @ sim.rotation.T, iterations=AXIS_RANK_ITERATIONS)[3]

    return min(pool, key=after_axes)


#: Templates of other proportions (the built-in reference's younger humans, rigging.reference) are
#: compared where the best placement fits the default one worse than this (IOD): adults fit it to
#: 0.012-0.020 on the development faces (170 of the bench's 240 targets fit worse: coarse meshes
#: and faces of other proportions), 11-year-olds 0.016-0.024, 6-year-olds 0.022-0.032 and
#: 1-year-olds 0.038-0.049 (6 faces each, seeds 16130-16135) ...
TEMPLATE_GATE_IOD = 0.018
#: ... each refitted from that placement by this many ICP iterations (the default one too), and
#: the best is chosen where it fits better than this share of the default one's residual.
TEMPLATE_ITERATIONS = 10
TEMPLATE_MARGIN = 0.95
#: ... and where, after a per-axis fit (:func:`fit_axis_scales`) of both, it still fits better than
#: this share of the default one's residual. Measured (ratio, younger over default) on the bench's
#: 240 adult targets (seeds 12000-12039 x 6 variants; 40 reached this test): 0.89 at least (0.9
#: took seed12034 as 11 years old: 1.6 -> 1.9 %); on 60 11-year-old targets (seeds 16150-16159 x
#: 6 variants) 0.41-0.84 for 40 of them, the rest (decimated, re-tessellated) 0.85-1.02; 6-year-olds
#: 0.22-0.84.
TEMPLATE_AXIS_MARGIN = 0.85
#: ... and this for a one-ethnicity template (rigging.reference.ETHNIC_TEMPLATE_NAMES, the
#: ``siblings`` of :func:`_pick_template`), which differs from the default one less than a child's
#: (0.017-0.029 IOD at the median against 0.027-0.097). Chosen on asian and african faces alone
#: (seeds 16330-16335 x 6 variants): 0.85 -> 0.9 moved p90 3.64 -> 3.54 % and 3.88 -> 3.59 %, the
#: medians the same; then measured on seeds 16320-16329 (the usual mix unchanged, 1.91 -> 1.92 %)
#: and held out on 16340-16349.
TEMPLATE_SIBLING_AXIS_MARGIN = 0.9
#: Where the chain of younger templates stops at one that fits within this factor of the one
#: before it (a near tie; not after the default one), the two are told apart by their per-axis
#: fits (:func:`fit_axis_scales`, the lower residual wins): a 1-year-old (seed18739/base) fit the
#: 6-year-old's template at a scale 13 % too small at 0.0342 IOD, its own at 0.0351 (FP error
#: 18.6 %; by the per-axis fits, 0.70 x: 2.9 %). 0 turns it off. Measured against off: the
#: bench's 1-year-olds (seeds 12000-12019 x 6 variants) 4 targets changed, all better (seed12010:
#: 2.59 -> 1.92, 2.03 -> 1.19, 2.08 -> 1.02, 2.45 -> 2.03 %; median 2.08 -> 2.01 %), fresh ones
#: (19300-19329 x 4) 3, all better (2.85 -> 2.38, 3.21 -> 2.13, 3.19 -> 2.17 %); 6-year-olds
#: (19400-19429 x 4) 3 (1.69 -> 1.04, 2.44 -> 2.70, 2.85 -> 4.12 %: a decimated one taken as 1
#: year old); 11-year-olds (19450-19469 x 3) 1 (2.66 -> 2.33 %); the bench's 240 adult targets
#: the same to the bit. The per-axis fits' ratio (younger over older) was 0.66-0.93 where it
#: helped and 0.83 and 0.92 where it did not: no margin tells them apart. Held out: 1-year-olds
#: 19750-19779 x 4, 5 targets changed, all better (seed19752's four 2.4-2.6 -> 0.85-1.63 %;
#: median 1.93 -> 1.78 %); 6-year-olds 19780-19799 x 4, none.
TEMPLATE_NEAR = 1.05


def _pick_template(lead: tuple, templates: Sequence[tuple[np.ndarray, np.ndarray | None, float]], pick: np.ndarray,
                   pts: np.ndarray, tn: np.ndarray, tree: KDTree, siblings: Sequence[bool] = ()
                   ) -> tuple[int, list[float], tuple]:
    """Which of ``templates`` (each its samples' points, normals and IOD; the default one first, then
    the others in order of growing difference from it: the younger ages) the target fits best from
    the lead placement ``(similarity, _, score)``: (its index, 0 for the default one; every
    template's residual over its IOD; its (similarity, residual, score) refitted from there). The
    caller compares them only where the default one fits worse than :data:`TEMPLATE_GATE_IOD`.

    Each is fitted from the best placement so far, and the chain stops at the first that fits
    worse (a 1-year-old's placement on the adult is too far off for its own template's ICP to
    recover in a few iterations; from the 6-year-old's it does). ``siblings[k - 1]``: the k-th
    template is not in the chain but fitted from the default one's fit (the one-ethnicity ones,
    which differ from it a little each in its own way); a template the chain stopped before is not
    compared (residual inf)."""
    def sibling(k: int) -> bool:
        return bool(k and k - 1 < len(siblings) and siblings[k - 1])

    compared, fits = [], []
    start, chain, near = lead[0], True, None
    for k, (p, n, unit) in enumerate(templates):
        if k and not sibling(k) and not chain:
            compared.append(np.inf)
            fits.append(None)
            continue
        sim, res = refine_similarity(p[pick], pts, fits[0][0] if sibling(k) else start,
                                     iterations=TEMPLATE_ITERATIONS, tree=tree,
                                     ref_normals=None if n is None else n[pick], target_normals=tn)
        compared.append(res / unit)
        fits.append((sim, res, lead[2]))
        if sibling(k):
            continue
        if k and compared[-1] >= min(compared[:-1]):
            chain = False
            if TEMPLATE_NEAR and k > 1 and compared[-1] < TEMPLATE_NEAR * min(compared[:-1]):
                near = k
        start = sim
    axis_fits: dict[int, float] = {}

    def axis_residual(j: int) -> float:
        # template j's per-axis fit (fit_axis_scales) from its fit above, over its IOD; once each
        if j not in axis_fits:
            p, n, unit = templates[j]
            sim = fits[j][0]
            axis_fits[j] = fit_axis_scales(p[pick], n[pick], sim(pts), tn @ sim.rotation.T,
                                           iterations=AXIS_RANK_ITERATIONS)[3] / unit
        return axis_fits[j]

    k = int(np.argmin(compared))
    if near is not None and k == near - 1 and templates[0][1] is not None:
        # A near tie with the next younger template: decided by the two's per-axis fits (a
        # 1-year-old fit the 6-year-old's template at too small a scale a little better).
        if axis_residual(near) < axis_residual(k):
            k = near
    if not k or compared[k] >= TEMPLATE_MARGIN * compared[0] or templates[0][1] is None:
        return 0, compared, fits[0]
    # A face of other proportions fits the default template after its per-axis fit (which the
    # caller does next) as well as a younger one: the choice is confirmed on that fit's residual.
    axis = [axis_residual(0), axis_residual(k)]
    compared += axis
    if axis[1] < (TEMPLATE_SIBLING_AXIS_MARGIN if sibling(k) else TEMPLATE_AXIS_MARGIN) * axis[0]:
        return k, compared, fits[k]
    return 0, compared, fits[0]


def align_to_reference(ref_points: np.ndarray, template: FaceTemplate, vertices: np.ndarray, faces: np.ndarray,
                       *, depth_fn: DepthFn | None = None, with_rotation: bool = True,
                       ref_normals: np.ndarray | None = None, axis_rank: bool = False,
                       polish_iterations: int = 15, normals: np.ndarray | None = None,
                       alternatives: Sequence[tuple] | Callable[[], Sequence[tuple]] = ()
                       ) -> tuple[Similarity, dict]:
    """The similarity target -> reference frame: face location by NCC, then trimmed ICP from each
    candidate placement; the candidate whose ICP fits best (residual over the reference IOD) wins
    (``axis_rank``: the best after a per-axis fit where close candidates disagree in scale,
    :func:`_rank_by_axis_fit`, for a caller that fits :func:`fit_axis_scales` next); then
    ``polish_iterations`` of ICP on all ``ref_points`` (0: the winner's fit on the 600-point
    subsample as it is, for a caller whose next fit uses them all). ``normals``: the target's vertex
    normals, if the caller has them. ``alternatives``: other templates' positions of the same
    samples (points, normals, IOD and, optionally, a callable giving its :class:`FaceTemplate`, for
    a face the default one's depth template does not find), of other proportions
    (:func:`_pick_template`), or a callable giving them when they are needed; the one chosen is
    fitted from then on.

    Returns (similarity, info) with info keys ``ncc``, ``residual_iod``, ``rotation_deg``,
    ``yaws_searched`` (1, or 3 with the turned searches), ``template`` (0: ``ref_points``, k: the
    k-th of ``alternatives``) and ``template_residuals_iod`` (each one's, where they were compared).
    """
    # The NCC runs on the target as given and, unless that already fits well
    # (:data:`EARLY_ACCEPT_IOD`), turned by +-TRY_YAW_DEG about Y: a face turned up to about 20 degrees
    # matches one of them; the ICP then picks the best and finds the exact rotation.
    from rigging.geometry import median_edge_length, used_vertices, vertex_normals

    used = used_vertices(faces, len(vertices))
    pts = vertices[used]
    tn = (vertex_normals(vertices, faces) if normals is None else normals)[used]
    tree = KDTree(pts)
    rng = np.random.default_rng(0)
    pick = rng.choice(len(ref_points), size=min(600, len(ref_points)), replace=False)
    sub = ref_points[pick]
    subn = None if ref_normals is None else ref_normals[pick]
    c = vertices.mean(0)
    unit = template.iod  # the residuals' unit: the IOD of the template fitted

    def placements(yaw: float, pixels: int = SEARCH_PIXELS, base: np.ndarray | None = None,
                   face: FaceTemplate | None = None) -> list:
        a = np.radians(yaw)
        rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        if base is not None:
            rot = rot @ base
        turn = Similarity(1.0, rot, c - rot @ c)
        try:
            loc = locate_face(template if face is None else face, turn(vertices), faces, depth_fn=depth_fn,
                              pixels=pixels)
        except ValueError as exc:
            failures.append(str(exc))
            return []  # nothing to match from this side
        return [(score, init.compose(turn)) for score, init in loc.candidates]

    fitted: list = []  # (similarity, residual, NCC score) of every placement fitted
    failures: list = []  # why a side had nothing to match

    def fit(batch: list) -> None:
        # Every placement gets FIT_FIRST_ITERATIONS; only those then within FIT_KEEP_FACTOR of the
        # best residual yet get the rest of FIT_ITERATIONS.
        first = [(refine_similarity(sub, pts, init, iterations=FIT_FIRST_ITERATIONS, with_rotation=with_rotation,
                                    tree=tree, ref_normals=subn, target_normals=tn), score) for score, init in batch]
        if not first:
            return
        bar = FIT_KEEP_FACTOR * min([r for (_, r), _ in first] + [c[1] for c in fitted])
        for (sim, res), score in first:
            if res <= bar and FIT_ITERATIONS > FIT_FIRST_ITERATIONS:
                sim, res = refine_similarity(sub, pts, sim, iterations=FIT_ITERATIONS - FIT_FIRST_ITERATIONS,
                                             with_rotation=with_rotation, tree=tree, ref_normals=subn,
                                             target_normals=tn)
            fitted.append((sim, res, score))

    def best_residual() -> float:
        return min((c[1] for c in fitted), default=np.inf)

    cands = [placements(0.0)]
    fit(cands[0][:CANDIDATES])
    yaws = 1
    if with_rotation and (EARLY_ACCEPT_IOD is None or best_residual() > EARLY_ACCEPT_IOD * unit):
        for yaw in (-TRY_YAW_DEG, TRY_YAW_DEG):
            cands.append(placements(yaw))
            fit(cands[-1][:CANDIDATES])
        yaws = 3
    if best_residual() > RETRY_RESIDUAL_IOD * unit:
        fit([p for per_yaw in cands for p in per_yaw[CANDIDATES:]])
    # Templates of other proportions (a child's face, one ethnicity alone): compared from the best
    # placement where it fits the default one poorly (_pick_template); the chosen one's samples are
    # fitted from then on (the NCC placements come from the default one's depth template, but in
    # younger_search below).
    default = (ref_points, ref_normals, unit)
    chosen, compared = 0, []

    def resolved() -> Sequence[tuple]:
        nonlocal alternatives
        if callable(alternatives):
            alternatives = alternatives()
        return alternatives

    def take(k: int, fits: list) -> None:
        # Template k (0: the default one) is fitted from now on, from the placements ``fits``.
        nonlocal chosen, ref_points, ref_normals, unit, sub, subn, fitted
        chosen = k
        ref_points, ref_normals, unit = alternatives[k - 1][:3] if k else default
        sub, subn = ref_points[pick], None if ref_normals is None else ref_normals[pick]
        fitted = fits

    def choose(lead: tuple, final: bool = False) -> None:
        # The templates compared from the placement ``lead``; the one chosen is fitted from then on.
        # Before the search ends (not ``final``), a younger one is taken only where it fits as well
        # as a face that needs no search (the orientation bar): on a wrong placement (a body's
        # chest, the back of a head) a younger, flatter face may fit less badly than the default
        # one, and the search must go on with the default one.
        nonlocal compared
        if not (alternatives and with_rotation and resolved()):
            return
        k, compared, refit = _pick_template(lead, [default, *(a[:3] for a in alternatives)], pick, pts, tn, tree,
                                            siblings=[len(a) > 4 and a[4] for a in alternatives])
        if k and not final and refit[1] > _orient_bar(alternatives[k - 1][2], edge, refit[0]):
            k = 0
        if k or chosen:
            take(k, [refit])

    edge = median_edge_length(vertices, faces)
    if fitted and best_residual() > TEMPLATE_GATE_IOD * unit:
        choose(min(fitted, key=lambda c: c[1]))
    wide = turns = 0
    done: set = set()  # (turn index, yaw) searched

    def best_fit() -> tuple:
        # The best placement, upright unless a turned one fits much better (TURNED_MARGIN).
        best = min(fitted, key=lambda c: c[1])  # the first of equal residuals
        if turns and rotation_angle_deg(best[0].rotation) > UPRIGHT_DEG:
            upright = [c for c in fitted if rotation_angle_deg(c[0].rotation) <= UPRIGHT_DEG]
            if upright:
                u = min(upright, key=lambda c: c[1])
                if best[1] > TURNED_MARGIN * u[1]:
                    return u
        return best

    def found(before: float) -> None:
        # A search step found a plausible placement: the templates are compared on it (a child's
        # face turned fits no orientation of the default one well enough to end the search).
        if not chosen and TEMPLATE_GATE_IOD * unit < best_residual() < before:
            choose(min(fitted, key=lambda c: c[1]))

    def turned(k: int, yaw: float) -> None:
        nonlocal turns
        if (k, yaw) not in done:
            done.add((k, yaw))
            before = best_residual()
            fit(placements(yaw, base=_AXIS_TURNS[k])[:TURN_CANDIDATES])
            turns += 1
            found(before)

    young_fits: list = []  # (similarity, residual, score, template index) of younger_search
    young_taken = False  # whether younger_search has taken its best fit

    def best_young() -> tuple | None:
        # The best of younger_search's fits, each over its template's IOD.
        return min(young_fits, key=lambda c: c[1] / alternatives[c[3] - 1][2], default=None)

    def younger_search(pixels: int) -> None:
        # The default face's depth template may find no placement of a child's face that its ICP
        # can recover (a 1-year-old's face in its whole body or bust: eyes lower on a larger
        # cranium; seed16229's body, seed12017's bust): the face is searched for with each
        # younger template's own depth template, after the default one's searches (on the
        # search's image, then on the finer one), each placement fitted to its template; where
        # the best fit of all (residual over its template's IOD) clears the orientation bar, it is
        # taken (else it is compared with what the rest of the search finds, at its end), and the
        # templates are compared again at the end of the search (:func:`_pick_template`). A
        # placement on a small part of a coarse mesh (a hand) may clear the bar, which grows with
        # the edge length it places (seed16229's body: 0.0100 against 0.0101 at five times the
        # face's scale), but it fits worse than the face.
        nonlocal bar, wide_bar, young_taken
        if not (pixels and with_rotation):
            return
        for k, alt in enumerate(resolved(), 1):
            if len(alt) < 4 or alt[3] is None:
                continue
            p, n = alt[0], alt[1]
            face = alt[3]() if callable(alt[3]) else alt[3]
            ksubn = None if n is None else n[pick]
            young_fits.extend((*refine_similarity(p[pick], pts, init, iterations=FIT_ITERATIONS, with_rotation=True,
                                                  tree=tree, ref_normals=ksubn, target_normals=tn), score, k)
                              for score, init in placements(0.0, pixels, face=face)[:CANDIDATES])
        lead = best_young()
        if lead is not None and lead[1] <= _orient_bar(alternatives[lead[3] - 1][2], edge, lead[0]):
            take(lead[3], [c[:3] for c in young_fits if c[3] == lead[3]])
            young_taken = True
            bar = _orient_bar(unit, edge, lead[0])  # the bars in the chosen template's unit
            wide_bar = max(WIDE_SEARCH_RESIDUAL_IOD * unit, bar)

    lead = min(fitted, key=lambda c: c[1], default=None)
    bar = ORIENT_SEARCH_RESIDUAL_IOD * unit if lead is None else _orient_bar(unit, edge, lead[0])
    wide_bar = max(WIDE_SEARCH_RESIDUAL_IOD * unit, bar)
    if with_rotation and lead is not None and lead[1] > bar:
        # The best placement may only need more iterations (a face turned 20 degrees about an
        # oblique axis converges slowly): fit it on before searching further.
        sim2, res2 = refine_similarity(sub, pts, lead[0], iterations=2 * FIT_ITERATIONS, with_rotation=True,
                                       tree=tree, ref_normals=subn, target_normals=tn)
        fitted.append((sim2, res2, lead[2]))
    if with_rotation and ORIENT_SEARCH_RESIDUAL_IOD and best_residual() > wide_bar:
        # The likeliest other orientations first, as given (cheap; a head in a Z-up file or
        # looking down -Z is commoner than a whole body).
        for k in range(QUICK_TURNS):
            turned(k, 0.0)
            if best_residual() <= bar:
                break
    if WIDE_SEARCH_PIXELS and with_rotation and best_residual() > wide_bar:
        # Still no fit: the face may be a small part of the mesh (a whole body, a scene): search
        # again on a finer image of the whole extent. (Not for the paper method's frame, which
        # fits without rotation and so fits more coarsely: it would search wide for a fifth of
        # ordinary faces.)
        for yaw in (0.0, -TRY_YAW_DEG, TRY_YAW_DEG):
            before = best_residual()
            fit(placements(yaw, WIDE_SEARCH_PIXELS)[:WIDE_CANDIDATES])
            wide += 1
            found(before)
            if best_residual() <= EARLY_ACCEPT_IOD * unit:
                break
    # The younger templates' searches, where the default one's found nothing that fits as well as
    # the orientation bar asks (not only the wide search's: a 1-year-old's bust, seed16281, fit the
    # default human at 0.044 IOD, under the wide search's bar, and the turns found its back).
    for pixels in (SEARCH_PIXELS, WIDE_SEARCH_PIXELS):
        if with_rotation and best_residual() > bar:
            younger_search(pixels)
    if with_rotation and ORIENT_SEARCH_RESIDUAL_IOD and best_residual() > bar:
        # Still a poor fit: the face may look along another axis (a Z-up export, a face looking
        # down -Z, upside down): the other 23 axis-aligned turns, the likeliest first, each as
        # given and turned by +-TRY_YAW_DEG, until one fits as well as a face that needs no search.
        for k in range(len(_AXIS_TURNS)):
            for yaw in (0.0, -TRY_YAW_DEG, TRY_YAW_DEG):
                turned(k, yaw)
                if best_residual() <= bar:
                    break
            if best_residual() <= bar:
                break
        if WIDE_SEARCH_PIXELS and best_residual() > bar:
            # A whole figure lying along another axis (a Z-up export of a body): its height is
            # its longest extent; the turns that stand that axis up, on the finer image.
            longest = int(np.argmax(np.ptp(pts, axis=0)))
            for base in _AXIS_TURNS:
                if abs(base[1, longest]) < 0.5:
                    continue
                before = best_residual()
                fit(placements(0.0, WIDE_SEARCH_PIXELS, base=base)[:WIDE_CANDIDATES])
                wide += 1
                turns += 1
                found(before)
                if best_residual() <= bar:
                    break
    if not fitted:
        raise ValueError(failures[0] if failures else "no placement of the face template fits the mesh")
    if young_fits and fitted and (not chosen or (YOUNG_OVER_TURNED and not young_taken)):
        # No younger template cleared the bar, and the search found nothing better: its best fit
        # is taken where it fits better than the best placement (upright, better than a turned one
        # by TURNED_MARGIN, as best_fit()). A 1-year-old's body (seed16284) fits its face no
        # template better than 0.04 IOD, and the back of its head at 0.057. Also where the turns
        # chose a template on a turned placement (YOUNG_OVER_TURNED).
        lead = best_young()
        k = lead[3]
        mine, best = lead[1] / alternatives[k - 1][2], best_fit()
        turned_best = rotation_angle_deg(best[0].rotation) > UPRIGHT_DEG >= rotation_angle_deg(lead[0].rotation)
        if (not chosen or turned_best) and mine < best[1] / unit * (1.0 / TURNED_MARGIN if turned_best else 1.0):
            take(k, [c[:3] for c in young_fits if c[3] == k])
    if (turns or wide or young_fits) and fitted and (chosen or best_residual() > TEMPLATE_GATE_IOD * unit):
        # Compared again on the placement the search found (the first comparison may have been
        # on a wrong one).
        choose(best_fit(), final=True)
    best = best_fit()
    if axis_rank and subn is not None and len(fitted) > 1:
        best = _rank_by_axis_fit(fitted, best, sub, subn, pts, tn)
    sim, res = best[0], best[1]
    if polish_iterations > 0:
        sim, res = refine_similarity(ref_points, pts, sim, iterations=polish_iterations, with_rotation=with_rotation,
                                     tree=tree, ref_normals=ref_normals, target_normals=tn)
    return sim, {"ncc": best[2], "residual_iod": res / unit, "rotation_deg": rotation_angle_deg(sim.rotation),
                 "yaws_searched": yaws, "wide_searches": wide, "turns_searched": turns, "template": chosen,
                 "template_residuals_iod": compared}
