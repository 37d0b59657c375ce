"""OSQP (ADMM) through cvxpy (``solver="osqp"``).

OSQP is a QP solver; cvxpy hands it the LP with a zero quadratic term. With cvxpy's defaults
(``eps_abs = eps_rel = 1e-5``, ``max_iter = 10000``) it stopped at its iteration limit 16-25 %
off the optimum of the 40 x 40 pendulum LP. lmcontrol's defaults (see :data:`OSQP_DEFAULTS`):
the data scaled to size one (``scale=True``: m / max m, G / max G, undone exactly), tighter
tolerances, a much larger iteration limit, and solution polishing (an active-set refinement
that returns a vertex-accurate answer when it succeeds). Whatever it reaches is certified by the
registry; an iteration or time limit comes back as ``"time_limit"``. A time limit is OSQP's
``time_limit`` (seconds). Other OSQP settings pass through by name.

Measured at 40 x 40, gamma 1.1, 120 s limit: OSQP still does not converge on these LPs; it
stops at its limits 1.3e-4 (primal, 120 s, about 8e4 iterations) and 2.5e-2 (dual, 1e5
iterations) off the optimum, reported ``"time_limit"``. Also tried without success (20 x 20,
1e5 iterations): ``eps_abs = eps_rel = 1e-5``, ``alpha = 1`` with ``adaptive_rho_interval =
25``, ``adaptive_rho = False`` with ``rho = 0.01``, ``scaling = 50``, and unscaled data.
"""

from __future__ import annotations

from typing import Any

from ._cvxpy import CvxpyBackend
from ._registry import register

__all__ = ["OsqpBackend", "OSQP_DEFAULTS"]

#: lmcontrol's OSQP defaults (OSQP >= 1.0 names; cvxpy renames ``polishing`` for OSQP 0.6).
OSQP_DEFAULTS: dict[str, Any] = {
    "eps_abs": 1e-7,
    "eps_rel": 1e-7,
    "max_iter": 100_000,
    "polishing": True,
    "polish_refine_iter": 10,
}


class OsqpBackend(CvxpyBackend):
    """OSQP (ADMM first-order QP solver, Apache 2.0) through cvxpy."""

    name = "osqp"
    solver = "OSQP"
    package = "osqp"
    description = "OSQP (ADMM) through cvxpy; scaled data, tight tolerances, polishing"
    defaults = OSQP_DEFAULTS
    time_limit_option = "time_limit"
    default_scale = True

    def solver_options(self, options: dict[str, Any], time_limit: float | None) -> dict[str, Any]:
        out = super().solver_options(options, time_limit)
        try:
            import osqp

            if int(str(osqp.__version__).split(".")[0]) < 1 and "polishing" in out:
                out["polish"] = out.pop("polishing")
        except Exception:  # pragma: no cover - version unknown: keep the 1.x name
            pass
        return out


register(OsqpBackend())
