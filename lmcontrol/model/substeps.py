"""Choosing the RK4 substeps of a sampled flow from an error tolerance relative to the box width.

The Ulam build only needs each image accurate to a small fraction of a box: an image error of
``e`` box widths moves a sample into a neighbouring box with probability about ``e`` (the chance
that the exact image lies within ``e`` of a box face). :func:`choose_substeps` measures the
integration error of candidate substep counts against a high-accuracy reference (the same flow
with :data:`REFERENCE_SUBSTEPS` substeps) on seeded probe points, for every control and noise
value, and returns the smallest count whose largest error is below ``tol`` box widths.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import kernels
from ..errors import InputError
from ..validation import check_float, check_int, check_seed
from .grid import BoxGrid
from .systems.base import ControlledSystem

__all__ = ["SubstepChoice", "choose_substeps", "SUBSTEP_TOL", "REFERENCE_SUBSTEPS",
           "CANDIDATE_SUBSTEPS", "flow_images"]

#: Default tolerance of ``substeps="auto"``: the largest image error, in box widths.
SUBSTEP_TOL = 1e-3
#: Substeps of the reference flow (RK4 error ~ (k / 256)^4 of the error at k substeps).
REFERENCE_SUBSTEPS = 256
#: Substep counts tried, smallest first.
CANDIDATE_SUBSTEPS = (1, 2, 3, 4, 5, 6, 8, 10, 12, 16, 20, 24, 32, 48, 64)


@dataclass(frozen=True)
class SubstepChoice:
    """The substeps chosen for a grid, with the errors that decided it.

    Attributes
    ----------
    substeps
        The smallest candidate whose error is at most ``tol`` box widths (the largest candidate
        when none is).
    tol
        The tolerance, in box widths.
    errors
        ``{k: largest error in box widths}`` for every candidate measured.
    met
        Whether ``errors[substeps] <= tol``.
    probes
        Number of probe points (each under every control and noise value).
    """

    substeps: int
    tol: float
    errors: dict[int, float] = field(default_factory=dict)
    met: bool = True
    probes: int = 0

    def summary(self) -> str:
        errs = ", ".join(f"{k}: {e:.2e}" for k, e in self.errors.items())
        err = self.errors.get(self.substeps, float("nan"))
        return (f"RK4 substeps {self.substeps} (largest image error {err:.2e} "
                f"box widths, tolerance {self.tol:.1e}{'' if self.met else ', NOT met'}; "
                f"measured {errs})")


def flow_images(system: ControlledSystem, x: np.ndarray, u: np.ndarray, xi: np.ndarray,
                substeps: int, engine: str = "auto") -> np.ndarray:
    """Images of the points ``x (n, q)`` under ``u (n, d)``, ``xi (n, p)`` with ``substeps``
    RK4 steps: compiled when numba is available (``engine="auto"``), else numpy."""
    flow = system.flow
    if flow is None:
        raise InputError("system", system.name, "Only a system built from a vector field has "
                         "RK4 substeps.", problem="no RK4 flow")
    if engine != "numpy" and kernels.numba_available():
        return kernels.flow_points(flow.vector_field, x, u, xi, flow.dt, substeps)
    return flow.with_substeps(substeps)(x, u, xi)


def choose_substeps(
    system: ControlledSystem,
    grid: BoxGrid,
    tol: float = SUBSTEP_TOL,
    *,
    candidates: tuple[int, ...] = CANDIDATE_SUBSTEPS,
    probes: int = 64,
    seed: int | None = 0,
    engine: str = "auto",
) -> SubstepChoice:
    """The fewest RK4 substeps whose image error is below ``tol`` box widths.

    The error of k substeps is ``max |T_k(x) - T_ref(x)|_j / width_j`` over ``probes`` seeded
    uniform points of the domain, every control u^a and every noise value xi^l, and every
    coordinate j (``T_ref``: :data:`REFERENCE_SUBSTEPS` substeps).

    Parameters
    ----------
    system
        A system built from a vector field (:attr:`ControlledSystem.flow`).
    grid
        The partition (its box widths set the scale).
    tol
        Largest error allowed, in box widths.
    candidates
        Substep counts tried, in increasing order.
    probes
        Probe points.
    seed
        Seed of the probe points.
    engine
        ``"auto"`` (compiled when available) or ``"numpy"``.
    """
    tol = check_float("substep_tol", tol, positive=True, example="1e-3")
    probes = check_int("probes", probes, minimum=1)
    seed = check_seed(seed)
    if not candidates or any(int(k) != k or k < 1 for k in candidates):
        raise InputError("candidates", candidates, "Give positive integer substep counts.")
    if system.flow is None:
        raise InputError("substeps", "auto", "substeps='auto' needs a system built from a vector "
                         "field (ControlledSystem.from_vector_field); this one has its own step.",
                         problem="no RK4 flow")
    rng = np.random.default_rng(seed)
    dom = system.domain
    x0 = dom.lower + rng.random((probes, dom.dim)) * dom.span
    M, L = system.n_controls, system.noise.n_values
    # every probe under every (control, noise value): rows (a, l, probe)
    x = np.tile(x0, (M * L, 1))
    u = np.repeat(system.controls, L * probes, axis=0)
    xi = np.tile(np.repeat(system.noise.values, probes, axis=0), (M, 1))
    ref = flow_images(system, x, u, xi, REFERENCE_SUBSTEPS, engine)
    ok = np.all(np.isfinite(ref), axis=1)
    errors: dict[int, float] = {}
    for k in sorted(int(c) for c in candidates):
        y = flow_images(system, x, u, xi, k, engine)
        with np.errstate(invalid="ignore"):
            e = np.abs(y[ok] - ref[ok]) / grid.widths
        err = float(np.max(e)) if e.size else 0.0
        errors[k] = err if np.isfinite(err) else float("inf")
        if errors[k] <= tol:
            return SubstepChoice(k, tol, errors, True, probes)
    k = max(errors)
    return SubstepChoice(k, tol, errors, False, probes)
