"""Image descriptors applied to depth images before each watershed step (paper section 5.1.2).

Each descriptor turns a depth image into a "topographic" image whose catchment basins the watershed
finds. The sequence runs coarse to fine (Gaussian at several radii, inverted depth, Laplacian then
Gaussian, vertical and horizontal anti-symmetry) and is data: a list of :class:`DescriptorStep` that
a user may extend with a descriptor of their own (register it in :data:`DESCRIPTORS`).

Radii are given as fractions of the reference face's inter-ocular distance (IOD), so a step means the
same thing at every image resolution.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy import ndimage


@dataclass(frozen=True)
class DescriptorStep:
    """One step of the sequence.

    Attributes
    ----------
    name : str
        Key of :data:`DESCRIPTORS`.
    radius : float
        Filter radius (Gaussian sigma) as a fraction of the IOD.
    seeds : {'max', 'min'}
        Whether basins grow from local maxima or local minima of the filtered image.
    min_separation : float
        Minimum distance between two seeds, fraction of the IOD.
    """

    name: str
    radius: float
    seeds: str = "max"
    min_separation: float = 0.15
    params: dict = field(default_factory=dict)


def gaussian(depth: np.ndarray, sigma_px: float, **_) -> np.ndarray:
    """Gaussian-smoothed depth: its maxima are the nose, forehead, cheekbones, chin."""
    return ndimage.gaussian_filter(depth, sigma_px, mode="nearest")


def inverted(depth: np.ndarray, sigma_px: float, **_) -> np.ndarray:
    """Smoothed inverted depth: its maxima are the hollows (eye corners beside the nose, mouth slit)."""
    return -ndimage.gaussian_filter(depth, sigma_px, mode="nearest")


def laplacian_gaussian(depth: np.ndarray, sigma_px: float, **_) -> np.ndarray:
    """Laplacian followed by a Gaussian: edges and ridges (face border, nose wings, lips)."""
    lap = ndimage.laplace(ndimage.gaussian_filter(depth, max(1.0, 0.5 * sigma_px), mode="nearest"))
    return -ndimage.gaussian_filter(lap, sigma_px, mode="nearest")


def antisymmetry_vertical(depth: np.ndarray, sigma_px: float, **_) -> np.ndarray:
    """Vertical anti-symmetry: the odd (derivative-of-Gaussian) response along the rows' axis, y."""
    return -ndimage.gaussian_filter(depth, sigma_px, order=(1, 0), mode="nearest") * sigma_px


def antisymmetry_horizontal(depth: np.ndarray, sigma_px: float, **_) -> np.ndarray:
    """Horizontal anti-symmetry: the odd response along x; the face's mirror pairs light up."""
    return np.abs(ndimage.gaussian_filter(depth, sigma_px, order=(0, 1), mode="nearest")) * sigma_px


#: Descriptor name -> function(depth (H, W) with the background filled, sigma_px) -> (H, W) image.
DESCRIPTORS: dict[str, Callable[..., np.ndarray]] = {
    "gaussian": gaussian,
    "inverted": inverted,
    "laplacian_gaussian": laplacian_gaussian,
    "antisymmetry_vertical": antisymmetry_vertical,
    "antisymmetry_horizontal": antisymmetry_horizontal,
}

#: The paper's figure 3 sequence, coarse to fine.
DEFAULT_SEQUENCE: tuple[DescriptorStep, ...] = (
    DescriptorStep("gaussian", 0.35, "max", 0.5),
    DescriptorStep("gaussian", 0.15, "max", 0.25),
    DescriptorStep("inverted", 0.10, "max", 0.2),
    DescriptorStep("laplacian_gaussian", 0.10, "max", 0.2),
    DescriptorStep("laplacian_gaussian", 0.05, "max", 0.12),
    DescriptorStep("laplacian_gaussian", 0.05, "min", 0.12),
    DescriptorStep("antisymmetry_vertical", 0.06, "max", 0.12),
    DescriptorStep("antisymmetry_vertical", 0.06, "min", 0.12),
    DescriptorStep("antisymmetry_horizontal", 0.06, "max", 0.12),
)


def apply_descriptor(step: DescriptorStep, depth_filled: np.ndarray, pixels_per_iod: float) -> np.ndarray:
    """Filter a background-filled depth image by ``step``; returns (H, W) float64."""
    try:
        fn = DESCRIPTORS[step.name]
    except KeyError:
        raise ValueError(f"unknown descriptor {step.name!r}; known: {', '.join(DESCRIPTORS)}") from None
    return np.asarray(fn(depth_filled, max(0.5, step.radius * pixels_per_iod), **step.params), dtype=np.float64)
