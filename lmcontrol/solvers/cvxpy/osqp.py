"""OSQP (ADMM) through cvxpy (``solver="osqp"``).

OSQP is a QP solver; cvxpy hands it the LP with a zero quadratic term. With cvxpy's defaults
(``eps_abs = eps_rel = 1e-5``, ``max_iter = 10000``) it stops far from the optimum of the
pendulum LPs. lmcontrol's defaults (see :data:`OSQP_DEFAULTS`):
the data scaled to size one (``scale=True``: m / max m, G / max G, undone exactly), tighter
tolerances, a much larger iteration limit, and solution polishing (an active-set refinement
that returns a vertex-accurate answer when it succeeds). Whatever it reaches is certified by the
registry; an iteration or time limit comes back as ``"time_limit"``, read from OSQP's
``info.status_val`` (:data:`OSQP_STATUS`; OSQP 0.6's codes: :data:`OSQP06_STATUS`). A time
limit is OSQP's
``time_limit`` (seconds). Other OSQP settings pass through by name. Even so OSQP does not
converge on these LPs within minutes; what was measured and tried is in
``benchmarks/results/solver_notes.md``.
"""

from __future__ import annotations

from typing import Any

from ...status import Status
from ..status_table import StatusTable, Verdict, infeasible, limit, same, unbounded
from .runner import CvxpyBackend, option_error

__all__ = ["OsqpBackend", "OSQP_DEFAULTS", "OSQP_STATUS", "OSQP06_STATUS"]

_IMPOSSIBLE_UNBOUNDED = ("OSQP reported the measure LP dual infeasible (unbounded), which "
                         "cannot be: its objective is >= 0 since G >= 0 and theta >= 0")
_IMPOSSIBLE_INFEASIBLE = ("OSQP reported the value LP primal infeasible, which cannot be: "
                          "V = 0 is feasible since G >= 0")
_LOOSE = " (detected at a loose tolerance)"


def _osqp_table(codes: dict[str, int]) -> dict[int, Verdict]:
    """OSQP's status names -> verdicts, keyed by the integer codes of one OSQP version."""
    verdicts = {
        "OSQP_SOLVED": same("OSQP_SOLVED", Status.OPTIMAL),
        "OSQP_SOLVED_INACCURATE": same("OSQP_SOLVED_INACCURATE", Status.OPTIMAL_INACCURATE,
                                       "OSQP reported solved_inaccurate"),
        "OSQP_PRIMAL_INFEASIBLE": infeasible("OSQP_PRIMAL_INFEASIBLE",
                                             dual=_IMPOSSIBLE_INFEASIBLE),
        "OSQP_PRIMAL_INFEASIBLE_INACCURATE": infeasible(
            "OSQP_PRIMAL_INFEASIBLE_INACCURATE", primal="OSQP reported primal infeasible"
            + _LOOSE, dual=_IMPOSSIBLE_INFEASIBLE + _LOOSE),
        "OSQP_DUAL_INFEASIBLE": unbounded("OSQP_DUAL_INFEASIBLE", primal=_IMPOSSIBLE_UNBOUNDED),
        "OSQP_DUAL_INFEASIBLE_INACCURATE": unbounded(
            "OSQP_DUAL_INFEASIBLE_INACCURATE", primal=_IMPOSSIBLE_UNBOUNDED + _LOOSE,
            dual="OSQP reported dual infeasible (unbounded)" + _LOOSE),
        "OSQP_MAX_ITER_REACHED": limit("OSQP_MAX_ITER_REACHED",
                                       "OSQP stopped at its iteration limit (max_iter)"),
        "OSQP_TIME_LIMIT_REACHED": limit("OSQP_TIME_LIMIT_REACHED",
                                         "OSQP stopped at its time limit"),
        "OSQP_NON_CVX": same("OSQP_NON_CVX", Status.ERROR, "OSQP called the problem nonconvex"),
        "OSQP_SIGINT": same("OSQP_SIGINT", Status.ERROR, "OSQP was interrupted"),
        "OSQP_UNSOLVED": same("OSQP_UNSOLVED", Status.ERROR, "OSQP left the problem unsolved"),
    }
    return {code: verdicts[name] for name, code in codes.items()}


#: OSQP >= 1.0's ``info.status_val`` (``osqp.SolverStatus``) -> the shared set, per LP form.
OSQP_STATUS = _osqp_table({
    "OSQP_SOLVED": 1, "OSQP_SOLVED_INACCURATE": 2, "OSQP_PRIMAL_INFEASIBLE": 3,
    "OSQP_PRIMAL_INFEASIBLE_INACCURATE": 4, "OSQP_DUAL_INFEASIBLE": 5,
    "OSQP_DUAL_INFEASIBLE_INACCURATE": 6, "OSQP_MAX_ITER_REACHED": 7,
    "OSQP_TIME_LIMIT_REACHED": 8, "OSQP_NON_CVX": 9, "OSQP_SIGINT": 10, "OSQP_UNSOLVED": 11})
#: OSQP 0.6's codes (the same names, other integers).
OSQP06_STATUS = _osqp_table({
    "OSQP_SOLVED": 1, "OSQP_SOLVED_INACCURATE": 2, "OSQP_MAX_ITER_REACHED": -2,
    "OSQP_PRIMAL_INFEASIBLE": -3, "OSQP_PRIMAL_INFEASIBLE_INACCURATE": 3,
    "OSQP_DUAL_INFEASIBLE": -4, "OSQP_DUAL_INFEASIBLE_INACCURATE": 4, "OSQP_SIGINT": -5,
    "OSQP_TIME_LIMIT_REACHED": -6, "OSQP_NON_CVX": -7, "OSQP_UNSOLVED": -10})


def _osqp_major() -> int:
    import osqp

    try:
        return int(str(osqp.__version__).split(".")[0])
    except Exception:  # pragma: no cover - version unknown: the 1.x codes
        return 1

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

    @property
    def status_table(self) -> StatusTable:  # type: ignore[override]
        return OSQP06_STATUS if _osqp_major() < 1 else OSQP_STATUS

    def native_code(self, raw: Any) -> int:
        return int(raw.info.status_val)

    def native_words(self, raw: Any) -> str:
        return str(raw.info.status)

    def solver_options(self, options: dict[str, Any], time_limit: float | None) -> dict[str, Any]:
        out = super().solver_options(options, time_limit)
        if _osqp_major() < 1 and "polishing" in out:
            out["polish"] = out.pop("polishing")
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

