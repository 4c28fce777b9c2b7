"""One Euro filter (Casiez, Roussel, Vogel 2012): low lag when moving, low jitter when still.

The cutoff frequency rises with speed: ``cutoff = min_cutoff + beta * |dx/dt|``. Vectorised over
any array shape. A constant input comes out exactly constant (updates are ``prev + a (x - prev)``),
so a still face gives exactly zero offsets.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OneEuroParams:
    """Tuning of :class:`OneEuroFilter`.

    Attributes
    ----------
    min_cutoff : float
        Cutoff at rest, Hz: lower removes more jitter and adds lag.
    beta : float
        Cutoff gain per unit of speed (signal units per second): higher follows fast motion closer.
    d_cutoff : float
        Cutoff of the speed estimate, Hz.
    """

    min_cutoff: float = 1.0
    beta: float = 0.0
    d_cutoff: float = 1.0


def _alpha(cutoff: np.ndarray | float, dt: float) -> np.ndarray | float:
    tau = 1.0 / (2.0 * math.pi * cutoff)
    return 1.0 / (1.0 + tau / dt)


class OneEuroFilter:
    """Filter a stream of equally shaped arrays: ``y = f(x, t)``; ``reset()`` forgets the past."""

    def __init__(self, params: OneEuroParams = OneEuroParams()) -> None:
        if params.min_cutoff <= 0 or params.d_cutoff <= 0 or params.beta < 0:
            raise ValueError(f"One Euro needs min_cutoff > 0, d_cutoff > 0, beta >= 0; got {params}")
        self.params = params
        self.reset()

    def reset(self) -> None:
        self._x: np.ndarray | None = None
        self._dx: np.ndarray | None = None
        self._t: float | None = None

    def __call__(self, x: np.ndarray, t: float) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if self._x is None or self._t is None or self._x.shape != x.shape or t <= self._t:
            if self._x is not None and self._x.shape == x.shape and self._t is not None and t <= self._t:
                return self._x.copy()
            self._x, self._dx, self._t = x.copy(), np.zeros_like(x), float(t)
            return x.copy()
        dt = float(t) - self._t
        p = self.params
        dx = (x - self._x) / dt
        self._dx = self._dx + _alpha(p.d_cutoff, dt) * (dx - self._dx)
        a = _alpha(p.min_cutoff + p.beta * np.abs(self._dx), dt)
        self._x = self._x + a * (x - self._x)
        self._t = float(t)
        return self._x.copy()
