"""GLOP (OR-Tools' primal/dual simplex) through cvxpy (``solver="glop"``).

Needs OR-Tools: ``pip install 'lmcontrol[ortools]'``. Default: the data scaled to size one
(``scale=True``: m / max m, G / max G, undone exactly), GLOP's own parameters otherwise:
GLOP's tolerances are absolute, and on the unscaled pendulum LPs (costs up to thousands) it
ends with status IMPRECISE, which cvxpy raises as a solver failure. A time limit is
cvxpy's ``time_limit_sec`` for GLOP; GLOP parameters go in ``parameters_proto`` (an
``ortools.glop.parameters_pb2.GlopParameters``).

GLOP's presolve cannot tell an infeasible LP from an unbounded one and OR-Tools then says
"infeasible"; on the value (dual) LP, which is always feasible (V = 0), lmcontrol reads that as
"unbounded" and says so in the message.
"""

from __future__ import annotations

from typing import Any

from .runner import CvxpyBackend, check_proto_options

__all__ = ["GlopBackend"]


class GlopBackend(CvxpyBackend):
    """GLOP (OR-Tools simplex, Apache 2.0) through cvxpy."""

    name = "glop"
    solver = "GLOP"
    requires = ("cvxpy", "ortools")
    install_hint = "pip install 'lmcontrol[ortools]'"
    description = "GLOP (OR-Tools simplex) through cvxpy; scaled data"
    defaults: dict[str, Any] = {}
    time_limit_option = "time_limit_sec"
    # OR-Tools' MPSolver reports GLOP's presolve verdict INFEASIBLE_OR_UNBOUNDED as INFEASIBLE
    # (measured: the unbounded value LP came back "infeasible" with presolve, "unbounded"
    # with use_preprocessing=False)
    infeasible_or_unbounded = True

    def check_solver_options(self, options: dict[str, Any]) -> None:
        """cvxpy's GLOP interface reads ``parameters_proto`` and ``time_limit_sec`` only (and
        ignores anything else), so any other name is refused."""
        from ortools.glop import parameters_pb2

        check_proto_options(self.name, options, parameters_pb2.GlopParameters)

