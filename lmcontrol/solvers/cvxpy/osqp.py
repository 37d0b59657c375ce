"""OSQP (ADMM) through cvxpy (``solver="osqp"``).

OSQP is a QP solver; cvxpy hands it the LP with a zero quadratic term. With cvxpy's defaults
(``eps_abs = eps_rel = 1e-5``, ``max_iter = 10000``) it stops far from the optimum of the
pendulum LPs. lmcontrol's defaults (see :data:`OSQP_DEFAULTS`):
the data scaled to size one (``scale=True``: m / max m, G / max G, undone exactly), tighter
tolerances, a much larger iteration limit, and solution polishing (an active-set refinement
that returns a vertex-accurate answer when it succeeds). Whatever it reaches is certified by the
registry; an iteration or time limit comes back as ``"time_limit"``. A time limit is OSQP's
``time_limit`` (seconds). Other OSQP settings pass through by name. Even so OSQP does not
converge on these LPs within minutes; what was measured and tried is in
``benchmarks/results/solver_notes.md``.
"""

from __future__ import annotations

from typing import Any

from .runner import CvxpyBackend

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
    requires = ("cvxpy", "osqp")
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

