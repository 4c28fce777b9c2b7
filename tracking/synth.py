"""Synthetic marker videos with exact ground truth (``easyrig synth``).

This module owns the animation (expression units blended over time, head rotation and
translation), the nuisances (light change, sensor noise, motion blur, compression, occluders over
some markers for some frames), the truth record and the video writing. The picture of each frame
comes from an injected renderer: any callable

    render_frame(fp_offsets (30, 3), head_rotation (3, 3), head_translation (3,))
        -> (image (h, w, 3) uint8 BGR, marker_2d (30, 2) float64 pixels, visibility (30,) bool)

with a ``size`` attribute (w, h); the pose is ``posed = head_rotation @ (rest + fp_offsets) +
head_translation`` in the rig's units. A renderer may also say ``layout`` (30, 3) (its rest FPs),
``pivot`` (3,) (the head centre the head turns about) and ``dot_radius_px``. The GL renderer of a
skinned rig (:class:`shaders.synth_render.GLMarkerRenderer`) plugs in here; :class:`DotFaceRenderer`
is the pure-OpenCV fallback that needs no GL: a skin-coloured face with a dot at each FP.

Frame ``i`` is at ``t = i / fps``; motion blur averages sub-frames spread over the shutter around
``t``, so the truth at ``t`` is the centre of each blurred dot. The first ``neutral_frames`` frames
hold the neutral face still, so the tracker's neutral is the truth's rest pose.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Protocol

import cv2
import numpy as np

from rigging.rig import FP_NAMES, fp_index
from tracking.layout import DEFAULT_FP_LAYOUT, DEFAULT_HEAD_CENTRE

#: Nuisances ``easyrig synth`` can apply (all by default).
NUISANCES: tuple[str, ...] = ("light", "noise", "blur", "compression", "occlusion")

#: Video codec by file suffix: MPEG-4 part 2 in .mp4 (the one OpenCV's FFmpeg always has),
#: Motion-JPEG in .avi, lossless FFV1 in .mkv.
CODECS = {".mp4": "mp4v", ".avi": "MJPG", ".mkv": "FFV1"}

#: JPEG quality of the "compression" nuisance: a webcam's MJPEG stream at its usual setting.
COMPRESSION_JPEG_QUALITY = 75

#: Sensor noise of the "noise" nuisance: standard deviation in grey levels of a webcam in daylight.
NOISE_SIGMA = 2.5

#: Share of a frame interval the shutter is open, and sub-frames averaged, for motion blur.
SHUTTER_FRACTION = 0.5
BLUR_SUBFRAMES = 5  # odd: the middle one is the frame's own time


class FrameRenderer(Protocol):
    """The injection point: see the module docstring."""

    size: tuple[int, int]

    def __call__(
        self, fp_offsets: np.ndarray, head_rotation: np.ndarray, head_translation: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class SynthConfig:
    """What to make.

    Attributes
    ----------
    size : (w, h)
    frames : int
    fps : float
    seed : int
        Seeds the animation, the occluders, the noise and the default units.
    nuisances : frozenset of str
        Subset of :data:`NUISANCES`.
    neutral_frames : int
        Still neutral frames at the start.
    head_rotation_deg : float
        Peak head rotation about each axis.
    head_shift_iod : float
        Peak head translation in x and y, IODs; depth moves a third of it.
    occlusions : int
        Occluders passing over the face (each hides some markers for some frames).
    expression_gain : float
        Peak weight of each expression unit.
    active_units : float or None
        Mean number of expression units active at once, each bump of weight going to a random
        unit (for large unit sets such as MakeHuman's 34); None gives every unit its own bumps,
        one per 2.5 s.
    """

    size: tuple[int, int] = (640, 480)
    frames: int = 150
    fps: float = 30.0
    seed: int = 0
    nuisances: frozenset[str] = frozenset(NUISANCES)
    neutral_frames: int = 10
    head_rotation_deg: float = 12.0
    head_shift_iod: float = 0.3
    occlusions: int = 3
    expression_gain: float = 1.0
    active_units: float | None = None

    def __post_init__(self) -> None:
        bad = set(self.nuisances) - set(NUISANCES)
        if bad:
            raise ValueError(f"unknown nuisance(s) {sorted(bad)}; choose from {', '.join(NUISANCES)}")
        if self.frames < 1 or self.fps <= 0 or min(self.size) < 64:
            raise ValueError(f"synth needs frames >= 1, fps > 0 and a size of at least 64 x 64; got {self}")


# -- expression units and animation ------------------------------------------------------------

#: Groups of FPs that move together in the default units, with a typical direction of motion in
#: IODs (x toward the subject's left for _l FPs, mirrored for _r; y up; z forward).
_UNIT_GROUPS: tuple[tuple[tuple[str, ...], tuple[float, float, float]], ...] = (
    (("brow_inner", "brow_mid", "brow_outer"), (0.0, 0.09, 0.01)),  # brows up
    (("brow_inner",), (-0.04, -0.05, 0.0)),  # frown
    (("mouth_corner", "lip_upper", "lip_lower"), (0.08, 0.04, -0.01)),  # smile
    (("lip_lower_mid", "lip_lower", "chin", "jaw"), (0.0, -0.14, -0.02)),  # jaw open
    (("lip_upper_mid", "lip_upper", "lip_lower_mid", "lip_lower", "mouth_corner"), (-0.05, 0.0, 0.04)),  # pucker
    (("cheek", "nostril"), (0.0, 0.04, 0.01)),  # sneer
    (("eyelid_upper",), (0.0, -0.02, 0.0)),  # lids lowered
    (("eyelid_lower", "cheek"), (0.0, 0.015, 0.0)),  # squint
)


def _side_names(stem: str) -> list[str]:
    """``chin`` -> [chin]; ``jaw`` -> [jaw_l, jaw_r]."""
    return [stem] if stem in FP_NAMES else [stem + "_l", stem + "_r"]


def make_expression_units(layout: np.ndarray = DEFAULT_FP_LAYOUT, *, seed: int = 0) -> np.ndarray:
    """(k, 30, 3) float64 plausible expression units in the layout's units (tests and defaults).

    Each unit moves a group of FPs (brows up, frown, smile, jaw open, pucker, sneer, lids) along a
    mirrored direction, with a seeded per-FP jitter of a quarter of the motion so no two FPs move
    alike. The eye corners and the nose tip stay put, as on real faces.
    """
    layout = np.asarray(layout, dtype=np.float64)
    iod = float(np.linalg.norm(layout[fp_index("eye_outer_l")] - layout[fp_index("eye_outer_r")]))
    rng = np.random.default_rng(seed)
    units = np.zeros((len(_UNIT_GROUPS), len(FP_NAMES), 3))
    for u, (stems, direction) in enumerate(_UNIT_GROUPS):
        for stem in stems:
            for name in _side_names(stem):
                d = np.array(direction, dtype=np.float64)
                if name.endswith("_r"):
                    d[0] = -d[0]
                jitter = 1.0 + 0.25 * rng.standard_normal(3)
                units[u, fp_index(name)] = d * jitter * iod
    return units


@dataclass(frozen=True)
class Animation:
    """A continuous animation: expression weights and head pose as functions of time.

    Expression weight of unit j: a sum of smooth bumps (raised cosines) with random starts,
    lengths and heights; head rotation: sums of two sines per axis; all fade in after the
    neutral frames.
    """

    units: np.ndarray  # (k, 30, 3)
    bumps: np.ndarray  # (nb, 4): unit, start s, length s, height
    rot_terms: np.ndarray  # (3, 2, 3): axis, term, (amplitude rad, frequency Hz, phase)
    shift_terms: np.ndarray  # (3, 2, 3): axis, term, (amplitude units, frequency, phase)
    start: float  # seconds of stillness
    pivot: np.ndarray  # (3,) head centre, rotation pivot

    def weights(self, t: float) -> np.ndarray:
        w = np.zeros(len(self.units))
        for unit, s, length, height in self.bumps:
            x = (t - s) / length
            if 0.0 < x < 1.0:
                w[int(unit)] += height * 0.5 * (1.0 - np.cos(2.0 * np.pi * x))
        return w

    def _envelope(self, t: float) -> float:
        x = np.clip((t - self.start) / 0.5, 0.0, 1.0)
        return float(x * x * (3 - 2 * x))

    def head(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(rotation (3, 3), translation (3,)): posed = R rest + T, rotating about the pivot."""
        e = self._envelope(t)
        tt = t - self.start

        def wave(terms: np.ndarray) -> np.ndarray:
            return np.array([sum(a * (np.sin(2 * np.pi * f * tt + p) - np.sin(p)) for a, f, p in axis) for axis in terms])

        angles = e * wave(self.rot_terms)
        shift = e * wave(self.shift_terms)
        rot = cv2.Rodrigues(angles)[0]
        return rot, self.pivot - rot @ self.pivot + shift

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(fp_offsets (30, 3), head_rotation (3, 3), head_translation (3,)) at time ``t``."""
        offsets = np.tensordot(self.weights(t), self.units, axes=1)
        rot, trans = self.head(t)
        return offsets, rot, trans


def make_animation(
    config: SynthConfig, units: np.ndarray, *, iod: float, pivot: np.ndarray, rng: np.random.Generator
) -> Animation:
    """A seeded random animation of ``units`` (k, 30, 3) over the config's length."""
    units = np.asarray(units, dtype=np.float64)
    if units.ndim != 3 or units.shape[1:] != (len(FP_NAMES), 3):
        raise ValueError(f"expression units must be (k, 30, 3); got {units.shape}")
    start = config.neutral_frames / config.fps
    duration = max(config.frames / config.fps - start, 0.1)
    bumps = []
    if config.active_units is None:
        schedule = [unit for unit in range(len(units)) for _ in range(max(1, int(round(duration / 2.5))))]
    else:  # bumps last 1.4 s on average
        count = max(1, int(round(config.active_units * duration / 1.4)))
        schedule = list(rng.integers(0, len(units), count))
    for unit in schedule:
        length = rng.uniform(0.8, 2.0)
        s = start + rng.uniform(0.3, max(duration - 0.5, 0.35))
        bumps.append((unit, s, length, config.expression_gain * rng.uniform(0.5, 1.0)))
    amp = np.deg2rad(config.head_rotation_deg)
    rot_terms = np.stack(
        [np.column_stack([amp * rng.uniform(0.3, 0.6, 2), rng.uniform(0.1, 0.5, 2), rng.uniform(0, 2 * np.pi, 2)]) for _ in range(3)]
    )
    shift = config.head_shift_iod * iod
    shift_terms = np.stack(
        [
            np.column_stack([s * rng.uniform(0.3, 0.6, 2), rng.uniform(0.1, 0.4, 2), rng.uniform(0, 2 * np.pi, 2)])
            for s in (shift, shift, shift / 3)
        ]
    )
    return Animation(units, np.array(bumps, dtype=np.float64).reshape(-1, 4), rot_terms, shift_terms, start, np.asarray(pivot, float))


# -- the fallback renderer -----------------------------------------------------------------------


def _blend_discs(image: np.ndarray, centres: np.ndarray, radius: float, colour: np.ndarray, opacity: np.ndarray) -> None:
    """Paint anti-aliased discs: coverage ``clip(radius + 0.5 - distance, 0, 1)``, symmetric about
    each sub-pixel centre, so a dot's centroid is its centre."""
    h, w = image.shape[:2]
    half = int(np.ceil(radius)) + 2
    offs = np.arange(-half, half + 1)
    for (cx, cy), a in zip(centres, opacity):
        if a <= 0 or not (np.isfinite(cx) and np.isfinite(cy)):
            continue
        ix, iy = int(round(cx)), int(round(cy))
        if ix - half < 0 or iy - half < 0 or ix + half >= w or iy + half >= h:
            continue
        dist = np.hypot(offs[None, :] + ix - cx, offs[:, None] + iy - cy)
        cover = (np.clip(radius + 0.5 - dist, 0.0, 1.0) * a).astype(np.float32)[..., None]
        sl = (slice(iy - half, iy + half + 1), slice(ix - half, ix + half + 1))
        image[sl] = (image[sl] * (1 - cover) + colour * cover + 0.5).astype(np.uint8)


class DotFaceRenderer:
    """A face drawn with OpenCV: skin ellipse, faint eyes, brows and mouth, a dark dot per FP.

    Parameters
    ----------
    layout : (30, 3) float64
        Rest FP positions in rig units (default: the generic face, metres).
    size : (w, h)
    projection : "perspective" or "orthographic"
    face_height : float
        Share of the image height from the brows to the chin.
    camera_distance_iod : float
        Camera distance from the rig origin, IODs (perspective only).
    dot_radius_iod : float
        Marker dot radius, IODs (0.025 IOD: about 2.3 mm on a real face).
    seed : int
        Seeds the background and skin textures.
    marked : (30,) bool, optional
        Which FPs carry a dot (default all): fewer markers than FPs.
    """

    def __init__(
        self,
        layout: np.ndarray = DEFAULT_FP_LAYOUT,
        size: tuple[int, int] = (640, 480),
        *,
        projection: str = "perspective",
        face_height: float = 0.5,
        camera_distance_iod: float = 7.0,
        dot_radius_iod: float = 0.025,
        seed: int = 0,
        marked: np.ndarray | None = None,
    ) -> None:
        if projection not in ("perspective", "orthographic"):
            raise ValueError(f"projection must be 'perspective' or 'orthographic'; got {projection!r}")
        self.layout = np.asarray(layout, dtype=np.float64)
        self.size = (int(size[0]), int(size[1]))
        self.projection = projection
        self.marked = np.ones(len(FP_NAMES), bool) if marked is None else np.asarray(marked, dtype=bool)
        w, h = self.size
        self.iod = float(np.linalg.norm(self.layout[fp_index("eye_outer_l")] - self.layout[fp_index("eye_outer_r")]))
        brow, chin = self.layout[:, 1].max(), self.layout[:, 1].min()
        self.centre = np.array([0.0, 0.5 * (brow + chin), 0.0])
        self.pixels_per_unit = face_height * h / (brow - chin)
        # skin well beyond the outer markers (forehead, temples, below the chin), as on a head
        top, bottom = brow + 0.7 * self.iod, chin - 0.45 * self.iod
        self.distance = camera_distance_iod * self.iod
        self.dot_radius_px = dot_radius_iod * self.iod * self.pixels_per_unit
        rng = np.random.default_rng(seed)
        noise = rng.normal(0, 1, (h // 8 + 2, w // 8 + 2)).astype(np.float32)
        tex = cv2.resize(noise, (w, h), interpolation=cv2.INTER_CUBIC)
        base = np.array(rng.uniform([70, 80, 90], [140, 150, 160]), dtype=np.float32)
        self._background = np.clip(base + 18.0 * tex[..., None], 0, 255).astype(np.uint8)
        skin_noise = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 2.0)
        self._skin = np.array([150, 175, 215], dtype=np.float32) + rng.uniform(-15, 15, 3).astype(np.float32)
        self._skin_image = np.clip(self._skin + 3.0 * skin_noise[..., None], 0, 255).astype(np.uint8)
        # face outline: an ellipse in a plane behind the eyes
        a = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        rx, ry = 1.0 * self.iod, 0.5 * (top - bottom)
        self._outline = np.column_stack([rx * np.cos(a), 0.5 * (top + bottom) + ry * np.sin(a), np.full_like(a, -0.3 * self.iod)])
        # normals for marker visibility: away from the head centre
        normals = self.layout - DEFAULT_HEAD_CENTRE * (self.iod / 0.09)
        self._normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)

    def project(self, points: np.ndarray) -> np.ndarray:
        """(n, 2) pixel positions of rig-space points (n, 3), camera on +Z looking at -Z."""
        w, h = self.size
        p = np.asarray(points, dtype=np.float64) - self.centre
        if self.projection == "perspective":
            f = self.distance / (self.distance - p[:, 2])
            p = p * f[:, None]
        return np.column_stack([w / 2 + p[:, 0] * self.pixels_per_unit, h / 2 - p[:, 1] * self.pixels_per_unit])

    def __call__(
        self, fp_offsets: np.ndarray, head_rotation: np.ndarray, head_translation: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        R = np.asarray(head_rotation, dtype=np.float64)
        T = np.asarray(head_translation, dtype=np.float64)
        fps = (self.layout + fp_offsets) @ R.T + T
        markers = self.project(fps)
        visible = (self._normals @ R.T)[:, 2] > 0.2
        img = self._background.copy()
        outline = self.project(self._outline @ R.T + T)
        x0, y0 = np.maximum(np.floor(outline.min(0)).astype(int) - 2, 0)
        x1, y1 = np.minimum(np.ceil(outline.max(0)).astype(int) + 3, self.size)
        if x1 > x0 and y1 > y0:
            mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
            poly = np.round((outline - (x0, y0)) * 16).astype(np.int32)
            cv2.fillPoly(mask, [poly], 255, lineType=cv2.LINE_AA, shift=4)
            m = mask.astype(np.float32) / 255.0
            roi = img[y0:y1, x0:x1]
            img[y0:y1, x0:x1] = cv2.blendLinear(roi, self._skin_image[y0:y1, x0:x1], 1.0 - m, m)
        self._draw_features(img, markers)
        dark = np.array([40, 35, 30], dtype=np.float32)
        _blend_discs(img, markers, self.dot_radius_px, dark, (visible & self.marked).astype(np.float32))
        return img, markers, visible & self.marked

    def _draw_features(self, img: np.ndarray, markers: np.ndarray) -> None:
        """Faint eyes, brows and mouth, a few grey levels darker than the skin (not markers)."""
        tone = (self._skin * 0.85).tolist()
        lw = max(1, int(round(self.dot_radius_px * 0.4)))

        def line(names: list[str]) -> None:
            pts = np.round(markers[[fp_index(n) for n in names]] * 16).astype(np.int32)
            cv2.polylines(img, [pts], False, tone, lw, cv2.LINE_AA, shift=4)

        for side in ("l", "r"):
            line([f"brow_inner_{side}", f"brow_mid_{side}", f"brow_outer_{side}"])
            line([f"eye_inner_{side}", f"eyelid_upper_{side}", f"eye_outer_{side}", f"eyelid_lower_{side}", f"eye_inner_{side}"])
        line(["mouth_corner_r", "lip_upper_r", "lip_upper_mid", "lip_upper_l", "mouth_corner_l"])
        line(["mouth_corner_r", "lip_lower_r", "lip_lower_mid", "lip_lower_l", "mouth_corner_l"])


# -- nuisances -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Occluder:
    """An ellipse (a hand, a cup) crossing the face from ``start`` to ``end`` seconds."""

    start: float
    end: float
    path: np.ndarray  # (2, 2) pixel centre at start and end
    axes: tuple[float, float]  # semi-axes, pixels
    angle_deg: float
    colour: tuple[float, float, float]

    def centre(self, t: float) -> np.ndarray:
        x = (t - self.start) / (self.end - self.start)
        return self.path[0] + (self.path[1] - self.path[0]) * x

    def active(self, t: float) -> bool:
        return self.start <= t <= self.end

    def covers(self, t: float, points: np.ndarray, margin: float) -> np.ndarray:
        """(n,) bool: points within ``margin`` pixels of the ellipse at time ``t``."""
        if not self.active(t):
            return np.zeros(len(points), bool)
        c = self.centre(t)
        a = np.deg2rad(self.angle_deg)
        rot = np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
        q = (np.asarray(points) - c) @ rot.T
        return (q[:, 0] / (self.axes[0] + margin)) ** 2 + (q[:, 1] / (self.axes[1] + margin)) ** 2 <= 1.0

    def draw(self, img: np.ndarray, t: float) -> None:
        if self.active(t):
            c = self.centre(t)
            centre = (int(round(c[0] * 16)), int(round(c[1] * 16)))
            axes = (int(round(self.axes[0] * 16)), int(round(self.axes[1] * 16)))
            cv2.ellipse(img, centre, axes, self.angle_deg, 0, 360, self.colour, -1, cv2.LINE_AA, shift=4)


def make_occluders(config: SynthConfig, markers_at_rest: np.ndarray, iod_px: float, rng: np.random.Generator) -> list[Occluder]:
    """Occluders that each pass over a random FP once, after the neutral frames, 0.2-0.6 s long."""
    out = []
    start_min = config.neutral_frames / config.fps + 0.3
    room = config.frames / config.fps - start_min - 0.3  # the last 0.3 s show every marker again
    if room < 0.25:
        return out
    for _ in range(config.occlusions):
        target = markers_at_rest[rng.integers(len(FP_NAMES))]
        length = rng.uniform(0.2, min(0.6, room))
        start = rng.uniform(start_min, start_min + room - length)
        direction = rng.normal(size=2)
        direction /= np.linalg.norm(direction)
        travel = rng.uniform(0.2, 0.4) * iod_px
        path = np.stack([target - direction * travel, target + direction * travel])
        axes = (rng.uniform(0.12, 0.2) * iod_px, rng.uniform(0.06, 0.12) * iod_px)
        colour = tuple(float(c) for c in rng.uniform([90, 110, 140], [140, 160, 200]))
        out.append(Occluder(start, start + length, path, axes, float(rng.uniform(0, 180)), colour))
    return out


def _apply_light(img: np.ndarray, t: float, phase: np.ndarray) -> np.ndarray:
    """Global gain and a slowly turning brightness gradient (uneven, changing light)."""
    h, w = img.shape[:2]
    gain = 1.0 + 0.15 * np.sin(2 * np.pi * 0.2 * t + phase[0])
    ang = phase[1] + 0.5 * t
    ys, xs = np.ogrid[:h, :w]
    grad = 1.0 + 0.2 * ((xs / w - 0.5) * np.cos(ang) + (ys / h - 0.5) * np.sin(ang))
    out = img.astype(np.float32) * (gain * grad)[..., None].astype(np.float32)
    return np.clip(out, 0, 255).astype(np.uint8)


# -- the whole video ---------------------------------------------------------------------------


@dataclass
class SynthFrame:
    """One frame and its truth."""

    index: int
    t: float
    image: np.ndarray  # (h, w, 3) uint8
    markers: np.ndarray  # (30, 2) pixels at t
    visible: np.ndarray  # (30,) bool
    fp_offsets: np.ndarray  # (30, 3) rig units
    head_rotation: np.ndarray  # (3, 3)
    head_translation: np.ndarray  # (3,)
    weights: np.ndarray  # (k,)


@dataclass
class SynthScene:
    """A configured scene: the renderer, the animation and the occluders, ready to generate frames."""

    config: SynthConfig
    render_frame: Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray]]
    animation: Animation
    occluders: list[Occluder] = field(default_factory=list)
    light_phase: np.ndarray = field(default_factory=lambda: np.zeros(2))
    dot_radius_px: float = 3.0
    layout: np.ndarray = field(default_factory=lambda: DEFAULT_FP_LAYOUT.copy())

    def frames(self) -> Iterator[SynthFrame]:
        cfg = self.config
        nz = cfg.nuisances
        rng = np.random.default_rng([cfg.seed, 1])
        for i in range(cfg.frames):
            t = i / cfg.fps
            offsets, rot, trans = self.animation.at(t)
            image, markers, visible = self._render(t, offsets, rot, trans, "blur" in nz)
            visible = visible.copy()
            if "occlusion" in nz:
                for occ in self.occluders:
                    # hidden if covered at any moment of the exposure
                    for ts in self._shutter_times(t, "blur" in nz):
                        visible &= ~occ.covers(ts, markers, self.dot_radius_px + 1.0)
            if "light" in nz:
                image = _apply_light(image, t, self.light_phase)
            if "noise" in nz:
                noise = np.empty(image.shape, np.int16)
                cv2.setRNGSeed(int(rng.integers(2**31)))
                cv2.randn(noise, 0, NOISE_SIGMA)
                image = np.clip(image.astype(np.int16) + noise, 0, 255).astype(np.uint8)
            if "compression" in nz:
                ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, COMPRESSION_JPEG_QUALITY])
                image = cv2.imdecode(buf, cv2.IMREAD_COLOR)
            yield SynthFrame(i, t, image, markers, visible, offsets, rot, trans, self.animation.weights(t))

    def _shutter_times(self, t: float, blur: bool) -> np.ndarray:
        if not blur:
            return np.array([t])
        half = 0.5 * SHUTTER_FRACTION / self.config.fps
        return t + np.linspace(-half, half, BLUR_SUBFRAMES)

    def _render(self, t: float, offsets, rot, trans, blur: bool):
        """The frame at ``t`` (the mean of the shutter's sub-frames with blur) and its truth."""
        image, markers, visible = self.render_frame(offsets, rot, trans)
        occluders = self.occluders if "occlusion" in self.config.nuisances else []
        if not blur:
            for occ in occluders:
                occ.draw(image, t)
            return image, markers, visible
        times = self._shutter_times(t, blur)
        acc = np.zeros(image.shape, np.float32)
        for k, ts in enumerate(times):
            sub = image if k == len(times) // 2 else self.render_frame(*self.animation.at(ts))[0]
            for occ in occluders:
                occ.draw(sub, ts)
            acc += sub
        return (acc / len(times) + 0.5).astype(np.uint8), markers, visible


def make_scene(
    config: SynthConfig,
    *,
    render_frame: Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None,
    units: np.ndarray | None = None,
    layout: np.ndarray | None = None,
) -> SynthScene:
    """A scene from a config; ``render_frame`` defaults to :class:`DotFaceRenderer` on ``layout``.

    ``layout`` (30, 3) is the rig's rest FPs (default the renderer's ``layout``, else the generic
    face); ``units`` (k, 30, 3) the expression units in the same units (default
    :func:`make_expression_units`, seeded). The head turns about the renderer's ``pivot`` (default
    the generic face's head centre, scaled to the layout's IOD).
    """
    if layout is None:
        layout = getattr(render_frame, "layout", DEFAULT_FP_LAYOUT)
    layout = np.asarray(layout, dtype=np.float64)
    if layout.shape != (len(FP_NAMES), 3):
        raise ValueError(f"layout must be (30, 3); got {layout.shape}")
    if render_frame is None:
        render_frame = DotFaceRenderer(layout, config.size, seed=config.seed)
    if tuple(getattr(render_frame, "size", config.size)) != tuple(config.size):
        raise ValueError(f"the renderer draws {render_frame.size} frames but the config asks for {config.size}")
    units = make_expression_units(layout, seed=config.seed) if units is None else np.asarray(units, dtype=np.float64)
    iod = float(np.linalg.norm(layout[fp_index("eye_outer_l")] - layout[fp_index("eye_outer_r")]))
    rng = np.random.default_rng(config.seed)
    pivot = getattr(render_frame, "pivot", None)
    pivot = DEFAULT_HEAD_CENTRE * (iod / 0.09) if pivot is None else np.asarray(pivot, dtype=np.float64)
    animation = make_animation(config, units, iod=iod, pivot=pivot, rng=rng)
    _, rest, _ = render_frame(np.zeros((len(FP_NAMES), 3)), np.eye(3), np.zeros(3))
    iod_px = float(np.linalg.norm(rest[fp_index("eye_outer_l")] - rest[fp_index("eye_outer_r")]))
    occluders = make_occluders(config, rest, iod_px, rng)
    dot = float(getattr(render_frame, "dot_radius_px", 0.03 * iod_px))
    return SynthScene(config, render_frame, animation, occluders, rng.uniform(0, 2 * np.pi, 2), dot, layout)


def truth_record(scene: SynthScene, frames: list[dict]) -> dict:
    """TRUTH.json content: the scene's settings, then one entry per frame."""
    cfg = scene.config
    layout = scene.layout
    return {
        "fps": cfg.fps,
        "size": list(cfg.size),
        "seed": cfg.seed,
        "nuisances": sorted(cfg.nuisances),
        "fp_names": list(FP_NAMES),
        "layout": layout.tolist(),
        "iod": float(np.linalg.norm(layout[fp_index("eye_outer_l")] - layout[fp_index("eye_outer_r")])),
        "dot_radius_px": scene.dot_radius_px,
        "units": scene.animation.units.tolist(),
        "occluders": [
            {"start": o.start, "end": o.end, "path": o.path.tolist(), "axes": list(o.axes)} for o in scene.occluders
        ] if "occlusion" in cfg.nuisances else [],
        "frames": frames,
    }


def frame_truth(f: SynthFrame) -> dict:
    """The truth of one frame as JSON-ready data."""
    return {
        "t": f.t,
        "markers": {n: [float(x), float(y)] for n, (x, y) in zip(FP_NAMES, f.markers)},
        "visible": {n: bool(v) for n, v in zip(FP_NAMES, f.visible)},
        "fp_offsets": {n: [float(v) for v in d] for n, d in zip(FP_NAMES, f.fp_offsets)},
        "head": {"rotation": f.head_rotation.tolist(), "translation": f.head_translation.tolist()},
        "weights": [float(w) for w in f.weights],
    }


def open_writer(path: str | Path, *, fps: float, size: tuple[int, int], suffix: str | None = None) -> cv2.VideoWriter:
    """A cv2.VideoWriter for ``path`` with the codec of its suffix (:data:`CODECS`)."""
    p = Path(path)
    suffix = (suffix or p.suffix).lower()
    if suffix not in CODECS:
        raise ValueError(f"{p}: video suffix must be one of {', '.join(CODECS)}; got {suffix!r}")
    writer = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*CODECS[suffix]), fps, tuple(size))
    if not writer.isOpened():
        raise ValueError(f"{p}: OpenCV cannot write {CODECS[suffix]} video here; try another suffix ({', '.join(CODECS)})")
    return writer


def synthesize(
    video_path: str | Path,
    config: SynthConfig,
    *,
    render_frame: Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None,
    units: np.ndarray | None = None,
    layout: np.ndarray | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> dict:
    """Write a marker video to ``video_path`` and return its truth record (see :func:`truth_record`).

    Writes to exactly ``video_path`` (the caller makes it atomic). Parameters as :func:`make_scene`.
    """
    scene = make_scene(config, render_frame=render_frame, units=units, layout=layout)
    writer = open_writer(video_path, fps=config.fps, size=config.size)
    frames = []
    try:
        for f in scene.frames():
            writer.write(f.image)
            frames.append(frame_truth(f))
            if progress is not None:
                progress("rendering", (f.index + 1) / config.frames)
    finally:
        writer.release()
    return truth_record(scene, frames)
