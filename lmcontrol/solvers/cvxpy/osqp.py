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

from .runner import CvxpyBackend, option_error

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

    def solver_options(self, options: dict[str, Any], time_limit: float | None) -> dict[str, Any]:
        out = super().solver_options(options, time_limit)
        try:
            import osqp

            if int(str(osqp.__version__).split(".")[0]) < 1 and "polishing" in out:
                out["polish"] = out.pop("polishing")
        except Exception:  # pragma: no cover - version unknown: keep the 1.x name
            pass
        return out

    def check_solver_options(self, options: dict[str, Any]) -> None:
        """Each option is set on OSQP's own settings object (OSQP >= 1.0), or checked against
        the OSQP 0.6 names."""
        import osqp

        try:
            settings = osqp.OSQP().ext.OSQPSettings()
        except Exception:  # pragma: no cover - OSQP 0.6 has no settings object
            settings = None
        if settings is None:  # pragma: no cover
            known = list(_OSQP06_SETTINGS)
        else:
            known = [k for k in dir(settings) if not k.startswith("_")]
        for key, value in options.items():
            if key not in known:
                raise option_error(self.name, key, value, known)
            if settings is None:  # pragma: no cover
                continue
            try:
                setattr(settings, key, value)
            except Exception as e:  # TypeError from the pybind11 binding
                raise option_error(self.name, key, value,
                                   detail=f"OSQP refuses the value ({str(e).splitlines()[0]})"
                                   ) from None


#: OSQP 0.6's setting names (used only with OSQP < 1.0, which has no settings object).
_OSQP06_SETTINGS = ("rho", "sigma", "max_iter", "eps_abs", "eps_rel", "eps_prim_inf",
                    "eps_dual_inf", "alpha", "linsys_solver", "delta", "polish",
                    "polish_refine_iter", "verbose", "scaled_termination", "check_termination",
                    "warm_start", "scaling", "adaptive_rho", "adaptive_rho_interval",
                    "adaptive_rho_tolerance", "adaptive_rho_fraction", "time_limit")

