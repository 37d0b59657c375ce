"""Fixed-step integration of vector fields over one sampling period."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["rk4"]


def rk4(
    f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, dt: float, substeps: int
) -> np.ndarray:
    """Integrate ``xdot = f(x)`` from ``x`` over ``dt`` with ``substeps`` classical RK4 steps.

    ``f`` acts on arrays of points ``(n, q)``; every point takes the same steps, so the call is
    vectorized over points. Parameters held fixed over the period (control, noise) are closed
    over by ``f``.
    """
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x
