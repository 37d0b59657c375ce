"""Clarabel (interior point) through cvxpy (``solver="clarabel"``).

Defaults: Clarabel's own (``tol_gap_abs = tol_gap_rel = 1e-8``, ``tol_feas = 1e-8``,
``max_iter = 200``). An interior-point answer is not a vertex: on ties it splits a box's mass
over several controls, which the certificate reports (``multi_control_boxes``) while the
policy is still extracted as the paper's Theorem does. A time limit is Clarabel's
``time_limit`` (seconds); other Clarabel settings pass through by name (``tol_gap_rel=1e-10``,
``max_iter=500``, ...). Statuses: :data:`CLARABEL_STATUS`, from Clarabel's ``SolverStatus``.
"""

from __future__ import annotations

from typing import Any

from ...status import Status
from ..status_table import Verdict, infeasible, limit, same, unbounded
from .runner import CvxpyBackend, option_error

__all__ = ["ClarabelBackend", "CLARABEL_STATUS"]

_LOOSE = "Clarabel reported {} at its reduced ('almost') tolerances"

#: Clarabel's ``SolverStatus`` (by name, as ``str(status)`` gives it) -> the shared set.
CLARABEL_STATUS: dict[str, Verdict] = {
    "Solved": same("Solved", Status.OPTIMAL),
    "AlmostSolved": same("AlmostSolved", Status.OPTIMAL_INACCURATE, _LOOSE.format("solved")),
    "PrimalInfeasible": infeasible(
        "PrimalInfeasible", dual="Clarabel reported the value LP infeasible, which cannot be: "
        "V = 0 is feasible since G >= 0; a numerical failure"),
    "AlmostPrimalInfeasible": infeasible(
        "AlmostPrimalInfeasible", primal=_LOOSE.format("primal infeasible"),
        dual="Clarabel reported the value LP almost infeasible, which cannot be: V = 0 is "
        "feasible since G >= 0"),
    "DualInfeasible": unbounded(
        "DualInfeasible", primal="Clarabel reported the measure LP unbounded, which cannot be: "
        "its objective is >= 0 since G >= 0 and theta >= 0; a numerical failure"),
    "AlmostDualInfeasible": unbounded(
        "AlmostDualInfeasible", primal="Clarabel reported the measure LP almost unbounded, "
        "which cannot be: its objective is >= 0", dual=_LOOSE.format("dual infeasible")),
    "MaxIterations": limit("MaxIterations", "Clarabel stopped at its iteration limit (max_iter)"),
    "MaxTime": limit("MaxTime", "Clarabel stopped at its time limit"),
    "NumericalError": same("NumericalError", Status.ERROR, "Clarabel hit a numerical error"),
    "InsufficientProgress": same("InsufficientProgress", Status.ERROR,
                                 "Clarabel stopped for insufficient progress"),
    "CallbackTerminated": same("CallbackTerminated", Status.ERROR,
                               "a Clarabel callback stopped the solve"),
    "Unsolved": same("Unsolved", Status.ERROR, "Clarabel left the problem unsolved"),
}


class ClarabelBackend(CvxpyBackend):
    """Clarabel (interior point, Apache 2.0) through cvxpy."""

    name = "clarabel"
    solver = "CLARABEL"
    requires = ("cvxpy", "clarabel")
    description = "Clarabel interior point through cvxpy (not a vertex: may split ties)"
    defaults: dict[str, Any] = {}
    time_limit_option = "time_limit"
    status_table = CLARABEL_STATUS

    def native_code(self, raw: Any) -> str:
        return str(raw.status)

    def check_solver_options(self, options: dict[str, Any]) -> None:
        """Each option is set on a ``clarabel.DefaultSettings()``: Clarabel's own check."""
        import clarabel

        settings = clarabel.DefaultSettings()
        known = [k for k in dir(settings)
                 if not k.startswith("_") and not callable(getattr(settings, k))]
        for key, value in options.items():
            if key not in known:
                raise option_error(self.name, key, value, known)
            try:
                setattr(settings, key, value)
            except Exception as e:  # TypeError, ValueError from the Rust binding
                raise option_error(self.name, key, value,
                                   detail=f"Clarabel refuses the value ({e})") from None

