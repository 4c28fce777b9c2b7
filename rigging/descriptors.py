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


def _ndimage_gaussian(img: np.ndarray, sigma: float, order=0) -> np.ndarray:
    return ndimage.gaussian_filter(img, sigma, order=order, mode="nearest")


#: Filter the *target's* images (:func:`rigging.landmarks.find_landmarks`) by dense matrix
#: products (BLAS) instead of ``ndimage.gaussian_filter``: several times faster at 256 x 256, the
#: same sums in another order (equal to a few units in the last place, not bit for bit, so an exact
#: tie between two pixels could break the other way). Measured on seeds 300-309 x 4 variants: the
#: same FPs on all 40 (< 1e-6 IOD). The reference's images (computed once, cached) keep ndimage:
#: the symmetric reference has exact midline ties, and there the order decides the seed.
MATRIX_FILTER_TARGET = True

_GAUSS_MATRICES: dict = {}


def _kernel1d(sigma: float, order: int, radius: int) -> np.ndarray:
    """``scipy.ndimage._filters._gaussian_kernel1d``."""
    exponent_range = np.arange(order + 1)
    sigma2 = sigma * sigma
    x = np.arange(-radius, radius + 1)
    phi_x = np.exp(-0.5 / sigma2 * x ** 2)
    phi_x = phi_x / phi_x.sum()
    if order == 0:
        return phi_x
    q = np.zeros(order + 1)
    q[0] = 1
    q_deriv = np.diag(exponent_range[1:], 1) + np.diag(np.ones(order) / -sigma2, -1)
    for _ in range(order):
        q = q_deriv.dot(q)
    q = (x[:, None] ** exponent_range).dot(q)
    return q * phi_x


def _gauss_matrix(n: int, sigma: float, order: int) -> np.ndarray:
    """(n, n) matrix of ``gaussian_filter1d(x, sigma, order=order, mode='nearest')`` (truncate 4)."""
    key = (n, float(sigma), int(order))
    m = _GAUSS_MATRICES.get(key)
    if m is None:
        lw = int(4.0 * float(sigma) + 0.5)
        wts = _kernel1d(float(sigma), int(order), lw)[::-1]
        cols = np.clip(np.arange(n)[:, None] + np.arange(-lw, lw + 1)[None, :], 0, n - 1)
        m = np.zeros((n, n))
        np.add.at(m, (np.repeat(np.arange(n), 2 * lw + 1), cols.ravel()), np.tile(wts, n))
        if len(_GAUSS_MATRICES) > 64:
            _GAUSS_MATRICES.clear()
        _GAUSS_MATRICES[key] = m
    return m


def _matrix_gaussian(img: np.ndarray, sigma: float, order=0) -> np.ndarray:
    """``ndimage.gaussian_filter(img, sigma, order=order, mode='nearest')`` of a 2-D image by two
    matrix products (wide kernels on images up to 512 a side; otherwise ndimage itself)."""
    img = np.asarray(img, dtype=np.float64)
    od = (order, order) if np.isscalar(order) else tuple(order)
    if img.ndim != 2 or max(img.shape) > 512 or int(4.0 * float(sigma) + 0.5) < 8:
        return _ndimage_gaussian(img, sigma, order)
    return (_gauss_matrix(img.shape[0], sigma, od[0]) @ img) @ _gauss_matrix(img.shape[1], sigma, od[1]).T


def gaussian(depth: np.ndarray, sigma_px: float, *, gauss=_ndimage_gaussian, **_) -> np.ndarray:
    """Gaussian-smoothed depth: its maxima are the nose, forehead, cheekbones, chin."""
    return gauss(depth, sigma_px)


def inverted(depth: np.ndarray, sigma_px: float, *, gauss=_ndimage_gaussian, **_) -> np.ndarray:
    """Smoothed inverted depth: its maxima are the hollows (eye corners beside the nose, mouth slit)."""
    return -gauss(depth, sigma_px)


def laplacian_gaussian(depth: np.ndarray, sigma_px: float, *, gauss=_ndimage_gaussian, **_) -> np.ndarray:
    """Laplacian followed by a Gaussian: edges and ridges (face border, nose wings, lips)."""
    lap = ndimage.laplace(gauss(depth, max(1.0, 0.5 * sigma_px)))
    return -gauss(lap, sigma_px)


def antisymmetry_vertical(depth: np.ndarray, sigma_px: float, *, gauss=_ndimage_gaussian, **_) -> np.ndarray:
    """Vertical anti-symmetry: the odd (derivative-of-Gaussian) response along the rows' axis, y."""
    return -gauss(depth, sigma_px, (1, 0)) * sigma_px


def antisymmetry_horizontal(depth: np.ndarray, sigma_px: float, *, gauss=_ndimage_gaussian, **_) -> np.ndarray:
    """Horizontal anti-symmetry: the odd response along x; the face's mirror pairs light up."""
    return np.abs(gauss(depth, sigma_px, (0, 1))) * sigma_px


#: Descriptor name -> function(depth (H, W) with the background filled, sigma_px) -> (H, W) image.
DESCRIPTORS: dict[str, Callable[..., np.ndarray]] = {
    "gaussian": gaussian,
    "inverted": inverted,
    "laplacian_gaussian": laplacian_gaussian,
    "antisymmetry_vertical": antisymmetry_vertical,
    "antisymmetry_horizontal": antisymmetry_horizontal,
}

_BUILTIN = frozenset(DESCRIPTORS.values())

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


def apply_descriptor(step: DescriptorStep, depth_filled: np.ndarray, pixels_per_iod: float, *,
                     matrix_filter: bool = False) -> np.ndarray:
    """Filter a background-filled depth image by ``step``; returns (H, W) float64.

    ``matrix_filter``: the built-in descriptors' Gaussians by matrix products (see
    :data:`MATRIX_FILTER_TARGET`)."""
    try:
        fn = DESCRIPTORS[step.name]
    except KeyError:
        raise ValueError(f"unknown descriptor {step.name!r}; known: {', '.join(DESCRIPTORS)}") from None
    sigma = max(0.5, step.radius * pixels_per_iod)
    if matrix_filter and fn in _BUILTIN:
        return np.asarray(fn(depth_filled, sigma, gauss=_matrix_gaussian, **step.params), dtype=np.float64)
    return np.asarray(fn(depth_filled, sigma, **step.params), dtype=np.float64)
