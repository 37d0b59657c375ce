"""PDLP (OR-Tools' primal-dual hybrid gradient) through cvxpy (``solver="pdlp"``).

Needs OR-Tools: ``pip install 'lmcontrol[ortools]'``. lmcontrol's defaults: the data scaled to
size one (``scale=True``: m / max m, G / max G, undone exactly) and tighter termination
(``eps_optimal_absolute = eps_optimal_relative = 1e-7``, see :func:`default_parameters`;
PDLP's own defaults are 1e-6). cvxpy turns on PDLP's GLOP presolve.
Options: ``parameters_proto`` (an ``ortools.pdlp.solvers_pb2.PrimalDualHybridGradientParams``,
merged over the defaults), or the shortcuts ``eps_optimal_absolute``, ``eps_optimal_relative``
and ``iteration_limit``. A time limit is cvxpy's ``time_limit_sec`` for PDLP. Statuses:
:data:`PDLP_STATUS`, from PDLP's ``TerminationReason`` (kept by
:func:`~lmcontrol.solvers.cvxpy.runner.solve_keeping_code`); a numerical error is ``"error"``
(cvxpy calls it a user limit).
"""

from __future__ import annotations

from typing import Any

from ...errors import InputError
from ...status import Status
from ..base import positive_option
from ..status_table import Verdict, infeasible, infeasible_or_unbounded, limit, same, unbounded
from .runner import CvxpyBackend, check_proto_options, option_error, solve_keeping_code

__all__ = ["PdlpBackend", "default_parameters", "PDLP_STATUS"]


def _error(name: str) -> Verdict:
    return same(name, Status.ERROR, f"PDLP ended with {name}")


def _limit(name: str) -> Verdict:
    return limit(name, f"PDLP stopped at a limit ({name})")


#: PDLP's ``TerminationReason`` values (``ortools.pdlp.solve_log_pb2``) -> the shared set.
PDLP_STATUS: dict[int, Verdict] = {
    1: same("TERMINATION_REASON_OPTIMAL", Status.OPTIMAL),
    2: infeasible("TERMINATION_REASON_PRIMAL_INFEASIBLE",
                  dual="PDLP reported the value LP infeasible, which cannot be: V = 0 is "
                  "feasible since G >= 0; a numerical failure"),
    3: unbounded("TERMINATION_REASON_DUAL_INFEASIBLE",
                 primal="PDLP reported the measure LP unbounded, which cannot be: its "
                 "objective is >= 0 since G >= 0 and theta >= 0; a numerical failure"),
    11: infeasible_or_unbounded(
        "TERMINATION_REASON_PRIMAL_OR_DUAL_INFEASIBLE",
        primal="PDLP reported primal or dual infeasible; the measure LP is bounded below, so "
               "it is infeasible",
        dual="PDLP reported primal or dual infeasible; the value LP is feasible (V = 0), so "
             "it is unbounded"),
    **{code: _limit(name) for code, name in (
        (4, "TERMINATION_REASON_TIME_LIMIT"), (5, "TERMINATION_REASON_ITERATION_LIMIT"),
        (8, "TERMINATION_REASON_KKT_MATRIX_PASS_LIMIT"))},
    **{code: _error(name) for code, name in (
        (0, "TERMINATION_REASON_UNSPECIFIED"), (6, "TERMINATION_REASON_NUMERICAL_ERROR"),
        (7, "TERMINATION_REASON_OTHER"), (9, "TERMINATION_REASON_INVALID_PROBLEM"),
        (10, "TERMINATION_REASON_INVALID_PARAMETER"),
        (12, "TERMINATION_REASON_INTERRUPTED_BY_USER"),
        (13, "TERMINATION_REASON_INVALID_INITIAL_SOLUTION"))},
}

#: the termination tolerances lmcontrol sets (PDLP's own defaults are 1e-6): a margin below
#: the certificate's strict 1e-6 (the trade-off measured is in benchmarks/results/).
PDLP_EPS = 1e-7
_SHORTCUTS = ("eps_optimal_absolute", "eps_optimal_relative", "iteration_limit")


def default_parameters() -> Any:
    """lmcontrol's PDLP parameters (a ``PrimalDualHybridGradientParams`` protobuf)."""
    from ortools.pdlp import solvers_pb2

    p = solvers_pb2.PrimalDualHybridGradientParams()
    crit = p.termination_criteria.simple_optimality_criteria
    crit.eps_optimal_absolute = PDLP_EPS
    crit.eps_optimal_relative = PDLP_EPS
    return p


class PdlpBackend(CvxpyBackend):
    """PDLP (first-order LP solver from OR-Tools, Apache 2.0) through cvxpy."""

    name = "pdlp"
    solver = "PDLP"
    requires = ("cvxpy", "ortools")
    install_hint = "pip install 'lmcontrol[ortools]'"
    description = "PDLP (OR-Tools first-order) through cvxpy; scaled data, tol 1e-7"
    defaults: dict[str, Any] = {}
    time_limit_option = "time_limit_sec"
    status_table = PDLP_STATUS

    def solve_data(self, problem: Any, chain: Any, data: Any, options: dict[str, Any]) -> Any:
        return solve_keeping_code(problem, chain, data, options,
                                  lambda log: log.termination_reason)

    def native_code(self, raw: Any) -> int | None:
        return raw["native_status"]

    def solver_options(self, options: dict[str, Any], time_limit: float | None) -> dict[str, Any]:
        from ortools.pdlp import solvers_pb2

        opts = dict(options)
        params = default_parameters()
        user = opts.pop("parameters_proto", None)
        if user is not None:
            if not isinstance(user, solvers_pb2.PrimalDualHybridGradientParams):
                raise option_error(self.name, "parameters_proto", user, detail="give an "
                                   "ortools.pdlp.solvers_pb2.PrimalDualHybridGradientParams")
            params.MergeFrom(user)
        crit = params.termination_criteria.simple_optimality_criteria
        for key in _SHORTCUTS:
            if key in opts:
                value = opts.pop(key)
                positive_option(key, value, integer=key == "iteration_limit")
                if key == "iteration_limit":
                    params.termination_criteria.iteration_limit = int(value)
                else:
                    setattr(crit, key, float(value))
        opts["parameters_proto"] = params
        return super().solver_options(opts, time_limit)

    def check_solver_options(self, options: dict[str, Any]) -> None:
        """cvxpy's PDLP interface reads ``parameters_proto`` and ``time_limit_sec`` only (the
        shortcuts are folded into the proto by :meth:`solver_options`); any other name is
        refused."""
        from ortools.pdlp import solvers_pb2

        try:
            check_proto_options(self.name, options, solvers_pb2.PrimalDualHybridGradientParams)
        except InputError as e:  # check_proto_options refuses only with InputError
            if e.argument not in ("parameters_proto", "time_limit_sec"):
                raise option_error(self.name, e.argument, options[e.argument],
                                   (*_SHORTCUTS, "parameters_proto")) from None
            raise

