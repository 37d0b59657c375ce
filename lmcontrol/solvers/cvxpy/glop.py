"""GLOP (OR-Tools' primal/dual simplex) through cvxpy (``solver="glop"``).

Needs OR-Tools: ``pip install 'lmcontrol[ortools]'``. Default: the data scaled to size one
(``scale=True``: m / max m, G / max G, undone exactly), GLOP's own parameters otherwise:
GLOP's tolerances are absolute, and on the unscaled pendulum LPs (costs up to thousands) it
ends with status IMPRECISE, which cvxpy raises as a solver failure. A time limit is
cvxpy's ``time_limit_sec`` for GLOP; GLOP parameters go in ``parameters_proto`` (an
``ortools.glop.parameters_pb2.GlopParameters``).

Statuses: :data:`GLOP_STATUS`, from OR-Tools' ``MPSolverResponseStatus`` (kept by
:func:`~lmcontrol.solvers.cvxpy.runner.solve_keeping_code`). GLOP's presolve cannot tell an
infeasible LP from an unbounded one and OR-Tools then says ``MPSOLVER_INFEASIBLE`` (measured: the
unbounded value LP came back "infeasible" with presolve, "unbounded" with
``use_preprocessing=False``); on the value (dual) LP, which is always feasible (V = 0), lmcontrol
reads that as "unbounded" and says so in the message. ``MPSOLVER_NOT_SOLVED`` (GLOP stopped
before any verdict: measured at an iteration limit) and ``MPSOLVER_FEASIBLE`` are limits.
"""

from __future__ import annotations

from typing import Any

from ...status import Status
from ..status_table import Verdict, infeasible_or_unbounded, limit, same, unbounded
from .runner import CvxpyBackend, check_proto_options, solve_keeping_code

__all__ = ["GlopBackend", "GLOP_STATUS"]


def _error(name: str) -> Verdict:
    return same(name, Status.ERROR, f"GLOP (OR-Tools) ended with {name}")


#: OR-Tools' ``MPSolverResponseStatus`` values -> the shared set, per LP form.
GLOP_STATUS: dict[int, Verdict] = {
    0: same("MPSOLVER_OPTIMAL", Status.OPTIMAL),
    1: limit("MPSOLVER_FEASIBLE", "GLOP stopped at its time or iteration limit with a feasible, "
             "unproved point"),
    2: infeasible_or_unbounded(
        "MPSOLVER_INFEASIBLE", primal="",
        dual="the solver reported infeasible, which for it means infeasible or unbounded; the "
             "value LP is feasible (V = 0), so it is unbounded"),
    3: unbounded("MPSOLVER_UNBOUNDED", primal="GLOP reported the measure LP unbounded, which "
                 "cannot be: its objective is >= 0 since G >= 0 and theta >= 0; a numerical "
                 "failure"),
    6: limit("MPSOLVER_NOT_SOLVED", "GLOP stopped before a verdict, at its time or iteration "
             "limit"),
    **{code: _error(name) for code, name in (
        (4, "MPSOLVER_ABNORMAL"), (5, "MPSOLVER_MODEL_INVALID"),
        (7, "MPSOLVER_SOLVER_TYPE_UNAVAILABLE"), (84, "MPSOLVER_MODEL_INVALID_SOLUTION_HINT"),
        (85, "MPSOLVER_MODEL_INVALID_SOLVER_PARAMETERS"), (97, "MPSOLVER_MODEL_IS_VALID"),
        (98, "MPSOLVER_CANCELLED_BY_USER"), (99, "MPSOLVER_UNKNOWN_STATUS"),
        (113, "MPSOLVER_INCOMPATIBLE_OPTIONS"))},
}


class GlopBackend(CvxpyBackend):
    """GLOP (OR-Tools simplex, Apache 2.0) through cvxpy."""

    name = "glop"
    solver = "GLOP"
    requires = ("cvxpy", "ortools")
    install_hint = "pip install 'lmcontrol[ortools]'"
    description = "GLOP (OR-Tools simplex) through cvxpy; scaled data"
    defaults: dict[str, Any] = {}
    time_limit_option = "time_limit_sec"
    status_table = GLOP_STATUS

    def solve_data(self, problem: Any, chain: Any, data: Any, options: dict[str, Any]) -> Any:
        return solve_keeping_code(problem, chain, data, options, lambda response: response.status)

    def native_code(self, raw: Any) -> int | None:
        return raw["native_status"]

    def check_solver_options(self, options: dict[str, Any]) -> None:
        """cvxpy's GLOP interface reads ``parameters_proto`` and ``time_limit_sec`` only (and
        ignores anything else), so any other name is refused."""
        from ortools.glop import parameters_pb2

        check_proto_options(self.name, options, parameters_pb2.GlopParameters)

