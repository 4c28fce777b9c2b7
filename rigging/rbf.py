"""Warps between point sets: similarity transforms and radial basis functions (paper section 4).

``y = F(x) = A x + b + sum_i w_i phi(|x - c_i|)``: an affine part plus radial terms centred on the
landmarks (interpolation, the paper's form) or on a chosen subset of them (regularised least squares,
used by the refinement, where thousands of point pairs drive a few hundred centres).

The first trial (DESIGN.md) showed a thin-plate RBF through a few, nearly collinear or wrong pairs
extrapolates wildly; :func:`fit_robust_warp` therefore uses a similarity until enough well-spread
landmarks exist, smooths the thin-plate fit, and drops pairs that disagree with a fit of the others.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg


def _kernel(r: np.ndarray, kind: str, dim: int, sigma: float) -> np.ndarray:
    if kind == "tps":
        if dim == 2:
            with np.errstate(divide="ignore", invalid="ignore"):
                out = r * r * np.log(r)
            out[r == 0] = 0.0
            return out
        return r  # the 3D biharmonic spline
    if kind == "gaussian":
        return np.exp(-((r / sigma) ** 2))
    if kind == "linear":
        return r
    raise ValueError(f"unknown RBF kernel {kind!r}; use 'tps', 'gaussian' or 'linear'")


def _dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
    return np.sqrt(np.maximum(d2, 0.0))


@dataclass
class Similarity:
    """``y = scale * R x + t``. R : (d, d) rotation, t : (d,)."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        return self.scale * x @ self.rotation.T + self.translation

    def inverse(self) -> "Similarity":
        rt = self.rotation.T
        return Similarity(1.0 / self.scale, rt, -(rt @ self.translation) / self.scale)

    def compose(self, other: "Similarity") -> "Similarity":
        """``self(other(x))``."""
        return Similarity(
            self.scale * other.scale,
            self.rotation @ other.rotation,
            self.scale * self.rotation @ other.translation + self.translation,
        )

    @classmethod
    def identity(cls, dim: int = 3) -> "Similarity":
        return cls(1.0, np.eye(dim), np.zeros(dim))


def _det_sign(m: np.ndarray) -> float:
    """The sign of ``det(m)`` for the orthogonal factors of an SVD (det +-1): closed forms in 2 and
    3 dimensions (np.linalg.det's overhead dominates at this size)."""
    if m.shape == (2, 2):
        return float(m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0])
    if m.shape == (3, 3):
        return float(m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
                     - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
                     + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]))
    return float(np.linalg.det(m))


def _median(x: np.ndarray) -> float:
    """``np.median`` of a small 1-D array (the same value: the middle element, or the mean of the
    two middle ones; NaN if any is NaN), without its overhead."""
    x = np.asarray(x, dtype=np.float64).ravel()
    n = len(x)
    if n == 0:
        return float(np.median(x))
    srt = np.sort(x)
    if np.isnan(srt[-1]):
        return float("nan")
    h = n // 2
    if n % 2:
        return float(srt[h])
    return float((srt[h - 1] + srt[h]) / 2.0)


def fit_similarity(src: np.ndarray, dst: np.ndarray, *, weights: np.ndarray | None = None,
                   with_scale: bool = True) -> Similarity:
    """Least-squares similarity ``dst ~ s R src + t`` (Umeyama 1991); (n, d) arrays, n >= 1."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    n, d = src.shape
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    ms = w @ src
    md = w @ dst
    a = src - ms
    b = dst - md
    if n < 2:
        return Similarity(1.0, np.eye(d), md - ms)
    cov = (b * w[:, None]).T @ a
    u, sv, vt = np.linalg.svd(cov)
    sign = np.ones(d)
    if _det_sign(u) * _det_sign(vt) < 0:
        sign[-1] = -1.0
    rot = (u * sign) @ vt
    var = (w * (a * a).sum(1)).sum()
    s = float((sv * sign).sum() / var) if (with_scale and var > 0) else 1.0
    if not np.isfinite(s) or s <= 0:
        s = 1.0
    return Similarity(s, rot, md - s * rot @ ms)


class RBFWarp:
    """An RBF warp ``R^d -> R^d``: affine part plus radial terms (paper section 4).

    Parameters
    ----------
    src, dst : (n, d) float64
        Point pairs: ``F(src[i]) ~ dst[i]``.
    kernel : {'tps', 'gaussian', 'linear'}
        ``'tps'`` is the thin-plate spline (r^2 log r in 2D, r in 3D).
    smoothing : float
        Regularisation relative to the kernel's scale: 0 interpolates; larger values trade exactness
        for smoothness where landmarks crowd.
    centers : (k, d) float64, optional
        Radial centres; default the ``src`` points (interpolation). Fewer centres than pairs gives a
        regularised least-squares fit.
    sigma : float, optional
        Gaussian kernel width (default: the median nearest-centre spacing times 3).
    """

    def __init__(self, src: np.ndarray, dst: np.ndarray, *, kernel: str = "tps", smoothing: float = 0.0,
                 centers: np.ndarray | None = None, sigma: float | None = None,
                 weights: np.ndarray | None = None) -> None:
        src = np.asarray(src, dtype=np.float64)
        dst = np.asarray(dst, dtype=np.float64)
        if src.ndim != 2 or src.shape != dst.shape:
            raise ValueError(f"RBFWarp expects src and dst of the same shape (n, d); got {src.shape} and {dst.shape}")
        n, d = src.shape
        self.dim = d
        self.kernel = kernel
        c = src if centers is None else np.asarray(centers, dtype=np.float64)
        self.centers = c
        if sigma is None and kernel == "gaussian":
            from rigging.kdtree import KDTree

            dd, _ = KDTree(c).query(c, k=2) if len(c) > 1 else (np.ones((1, 2)), None)
            sigma = 3.0 * float(np.median(dd[:, 1])) if len(c) > 1 else 1.0
        self.sigma = float(sigma or 1.0)
        # Centre and scale for conditioning.
        self._mu = src.mean(0)
        self._sc = float(np.sqrt(((src - self._mu) ** 2).sum(1).mean())) or 1.0
        xs = (src - self._mu) / self._sc
        cs = (c - self._mu) / self._sc
        sig = self.sigma / self._sc
        phi = _kernel(_dist(xs, cs), kernel, d, sig)
        p = np.hstack([np.ones((n, 1)), xs])
        k = len(c)
        kcc = phi if centers is None else _kernel(_dist(cs, cs), kernel, d, sig)
        scale = float(np.abs(kcc).mean()) or 1.0
        lam = smoothing * scale
        if centers is None and weights is None:
            # Interpolation (or smoothing spline): [[K + lam I, P], [P^T, 0]] [w; a] = [y; 0].
            a = np.zeros((n + d + 1, n + d + 1))
            a[:n, :n] = phi + lam * np.eye(n)
            a[:n, n:] = p
            a[n:, :n] = p.T
            rhs = np.zeros((n + d + 1, d))
            rhs[:n] = dst
            try:
                sol = linalg.solve(a, rhs, assume_a="sym")
            except (linalg.LinAlgError, ValueError):
                sol = np.linalg.lstsq(a, rhs, rcond=None)[0]
            self._w = sol[:n]
            self._a = sol[n:]
        else:
            # Regularised least squares over the pairs: min |[phi P][w; a] - y|^2_W + lam w^T Kcc w.
            wts = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
            m = np.hstack([phi, p])
            mw = m * wts[:, None]
            reg = np.zeros((k + d + 1, k + d + 1))
            reg[:k, :k] = lam * kcc + 1e-9 * scale * np.eye(k)
            lhs = m.T @ mw + reg
            rhs = mw.T @ dst
            try:
                sol = linalg.solve(lhs, rhs, assume_a="sym")
            except (linalg.LinAlgError, ValueError):
                sol = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
            self._w = sol[:k]
            self._a = sol[k:]
        self._cs = cs
        self._sig = sig

    def __call__(self, x: np.ndarray, *, chunk: int = 20000) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        out = np.empty((len(x), self.dim))
        for s in range(0, len(x), chunk):
            xs = (x[s:s + chunk] - self._mu) / self._sc
            phi = _kernel(_dist(xs, self._cs), self.kernel, self.dim, self._sig)
            out[s:s + chunk] = phi @ self._w + self._a[0] + xs @ self._a[1:]
        return out


class Warp:
    """A warp made of a similarity followed (optionally) by an RBF: ``rbf(sim(x))`` or ``sim(x)``."""

    def __init__(self, similarity: Similarity, rbf: RBFWarp | None = None) -> None:
        self.similarity = similarity
        self.rbf = rbf

    def __call__(self, x: np.ndarray) -> np.ndarray:
        y = self.similarity(x)
        return self.rbf(y) if self.rbf is not None else y


def fit_robust_warp(src: np.ndarray, dst: np.ndarray, *, min_rbf: int = 12, smoothing: float = 0.01,
                    reject: float = 3.0, kernel: str = "tps", prior: Similarity | None = None,
                    ) -> tuple[Warp, np.ndarray]:
    """A warp src -> dst that stays sane with few or wrong pairs.

    A similarity while fewer than ``min_rbf`` pairs exist; beyond that a smoothed RBF on top of the
    similarity, after dropping pairs whose leave-out residual exceeds ``reject`` times the median.

    Returns
    -------
    warp : Warp
    inliers : (n,) bool
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    n, d = src.shape
    inl = np.ones(n, dtype=bool)
    if n < 3:
        sim = prior or Similarity.identity(d)
        if n:
            sim = Similarity(sim.scale, sim.rotation, sim.translation + (dst - sim(src)).mean(0))
        return Warp(sim), inl
    # Robust similarity: iteratively reweighted, dropping gross outliers.
    sim = fit_similarity(src, dst)
    for _ in range(3):
        res = np.linalg.norm(sim(src) - dst, axis=1)
        med = _median(res) + 1e-12
        inl = res <= max(reject * 1.4826 * med, 1e-9)
        if inl.sum() < 3:
            break
        sim = fit_similarity(src[inl], dst[inl])
    if inl.sum() < min_rbf:
        return Warp(sim), inl
    ys = sim(src)
    rbf = RBFWarp(ys[inl], dst[inl], kernel=kernel, smoothing=smoothing)
    # Leave-out-ish check: residual of each pair under a more strongly smoothed fit.
    loose = RBFWarp(ys[inl], dst[inl], kernel=kernel, smoothing=smoothing * 30.0)
    res = np.linalg.norm(loose(ys) - dst, axis=1)
    med = _median(res[inl]) + 1e-12
    ok = res <= max(reject * 1.4826 * med, 1e-9) * 2.0
    new_inl = inl & ok
    if new_inl.sum() >= min_rbf and new_inl.sum() < inl.sum():
        inl = new_inl
        rbf = RBFWarp(ys[inl], dst[inl], kernel=kernel, smoothing=smoothing)
    return Warp(sim, rbf), inl
