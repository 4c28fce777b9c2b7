"""A generic frontal face layout of the 30 FPs, the default tracking target when no rig is given.

The tracker needs a target rig for three things: the frontal 2D layout that automatic marker
assignment fits to, the FP depths that head-pose estimation uses, and the IOD that scales the
retargeted offsets. Anything with ``.fp_positions`` (30, 3) float64 and ``.iod`` (float) serves,
a :class:`rigging.rig.Rig` included; :class:`GenericTarget` is the fallback.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from rigging.rig import FP_NAMES, fp_index

# An average adult face in millimetres, DESIGN.md's frame: +X is the subject's left, +Y up, +Z
# toward the camera; origin between the outer eye corners. Hand-placed from anthropometric means
# (outer canthal width 90 mm, nose tip 25 mm in front of the eye corners, mouth 62 mm below them).
_LAYOUT_MM = {
    "brow_inner_l": (14.0, 18.0, 2.0), "brow_mid_l": (30.0, 22.0, 0.0), "brow_outer_l": (46.0, 17.0, -10.0),
    "eye_inner_l": (15.0, 0.0, -5.0), "eye_outer_l": (45.0, 0.0, -12.0),
    "eyelid_upper_l": (30.0, 5.5, -3.0), "eyelid_lower_l": (30.0, -5.5, -4.0),
    "nose_tip": (0.0, -35.0, 25.0), "nostril_l": (15.0, -40.0, 10.0),
    "cheek_l": (36.0, -25.0, -2.0),
    "mouth_corner_l": (25.0, -62.0, 0.0), "lip_upper_mid": (0.0, -55.0, 12.0), "lip_lower_mid": (0.0, -70.0, 10.0),
    "lip_upper_l": (12.5, -56.0, 9.0), "lip_lower_l": (12.5, -68.5, 7.0),
    "chin": (0.0, -95.0, 5.0), "jaw_l": (40.0, -80.0, -15.0),
}

#: Millimetres per unit of :data:`DEFAULT_FP_LAYOUT`: metres, the reference rig's units.
_MM_PER_UNIT = 1000.0


def _mirror_layout() -> np.ndarray:
    out = np.zeros((len(FP_NAMES), 3))
    for name in FP_NAMES:
        if name in _LAYOUT_MM:
            out[fp_index(name)] = _LAYOUT_MM[name]
        else:
            x, y, z = _LAYOUT_MM[name[:-2] + "_l"]
            out[fp_index(name)] = (-x, y, z)
    return out / _MM_PER_UNIT


#: (30, 3) float64, metres: the generic face's FPs in :data:`rigging.rig.FP_NAMES` order.
DEFAULT_FP_LAYOUT: np.ndarray = _mirror_layout()
DEFAULT_FP_LAYOUT.setflags(write=False)

#: Target IOD (metres) used when ``easyrig track`` gets no ``--rig``: 0.09 m, the generic face's
#: outer canthal width, close to the MakeHuman reference rig's. Offsets come out in metres.
DEFAULT_TARGET_IOD: float = float(
    np.linalg.norm(DEFAULT_FP_LAYOUT[fp_index("eye_outer_l")] - DEFAULT_FP_LAYOUT[fp_index("eye_outer_r")])
)

#: Head centre of the generic face (metres): the pivot of head rotation, 90 mm behind the eyes.
DEFAULT_HEAD_CENTRE: np.ndarray = np.array([0.0, -0.02, -0.09])


class Target(Protocol):
    """What the tracker needs from a target rig (a :class:`rigging.rig.Rig` qualifies)."""

    @property
    def fp_positions(self) -> np.ndarray: ...

    @property
    def iod(self) -> float: ...


@dataclass(frozen=True)
class GenericTarget:
    """The generic face as a :class:`Target`; ``scale`` rescales it (``iod`` = 0.09 m x scale)."""

    scale: float = 1.0

    @property
    def fp_positions(self) -> np.ndarray:
        return DEFAULT_FP_LAYOUT * self.scale

    @property
    def iod(self) -> float:
        return DEFAULT_TARGET_IOD * self.scale


def validate_target(target: object) -> tuple[np.ndarray, float]:
    """(fp_positions (30, 3) float64, iod) of ``target``; ValueError saying what is wrong otherwise."""
    try:
        fps = np.asarray(target.fp_positions, dtype=np.float64)  # type: ignore[attr-defined]
        iod = float(target.iod)  # type: ignore[attr-defined]
    except AttributeError as exc:
        raise ValueError(f"a tracking target needs .fp_positions (30, 3) and .iod; {type(target).__name__} lacks {exc.name}") from None
    if fps.shape != (len(FP_NAMES), 3) or not np.all(np.isfinite(fps)):
        raise ValueError(f"target fp_positions must be (30, 3) finite numbers; got shape {fps.shape}")
    if not np.isfinite(iod) or iod <= 0:
        raise ValueError(f"target IOD must be positive; got {iod}")
    return fps, iod
