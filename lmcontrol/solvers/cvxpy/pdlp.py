"""PDLP (OR-Tools' primal-dual hybrid gradient) through cvxpy (``solver="pdlp"``).

Needs OR-Tools: ``pip install 'lmcontrol[ortools]'``. lmcontrol's defaults: the data scaled to
size one (``scale=True``: m / max m, G / max G, undone exactly) and tighter termination
(``eps_optimal_absolute = eps_optimal_relative = 1e-7``, see :func:`default_parameters`;
PDLP's own defaults are 1e-6). cvxpy turns on PDLP's GLOP presolve.
Options: ``parameters_proto`` (an ``ortools.pdlp.solvers_pb2.PrimalDualHybridGradientParams``,
merged over the defaults), or the shortcuts ``eps_optimal_absolute``, ``eps_optimal_relative``
and ``iteration_limit``. A time limit is cvxpy's ``time_limit_sec`` for PDLP.
"""

from __future__ import annotations

from typing import Any

from ...errors import InputError
from ..base import positive_option
from .runner import CvxpyBackend, check_proto_options, option_error

__all__ = ["PdlpBackend", "default_parameters"]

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

