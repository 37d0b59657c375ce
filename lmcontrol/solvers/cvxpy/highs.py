"""HiGHS through cvxpy (``solver="highs"``).

Defaults: cvxpy's and HiGHS's own (HiGHS ``solver="choose"``, which runs the dual simplex on
these LPs, presolve on), so the answer is a vertex and the extracted policy has one control per
box. A time limit is HiGHS's ``time_limit`` option (seconds). HiGHS options pass through by
their HiGHS names, e.g. ``lmc.solve(model, solver="highs", presolve="off")``; HiGHS's own
``solver`` option clashes with lmcontrol's argument, so write it ``highs_solver="ipm"`` (or pass
``highs_options={"solver": "ipm"}``, which cvxpy merges in). Statuses: the highspy backends'
table :data:`lmcontrol.solvers.highspy.HIGHS_STATUS`, from the model status name in cvxpy's raw
result.
"""

from __future__ import annotations

from typing import Any

from ..highspy import HIGHS_STATUS, check_highs_options
from .runner import CvxpyBackend

__all__ = ["HighsBackend"]


class HighsBackend(CvxpyBackend):
    """HiGHS (dual simplex by default; MIT licence) through cvxpy."""

    name = "highs"
    solver = "HIGHS"
    requires = ("cvxpy", "highspy")
    description = "HiGHS through cvxpy (dual simplex by default: vertex solutions)"
    defaults: dict[str, Any] = {}
    time_limit_option = "time_limit"
    status_table = HIGHS_STATUS

    def native_code(self, raw: Any) -> str:
        return str(raw["model_status"])

    def solver_options(self, options: dict[str, Any], time_limit: float | None) -> dict[str, Any]:
        opts = dict(options)
        if "highs_solver" in opts:
            nested = dict(opts.pop("highs_options", None) or {})
            nested["solver"] = opts.pop("highs_solver")
            opts["highs_options"] = nested
        return super().solver_options(opts, time_limit)

    def check_solver_options(self, options: dict[str, Any]) -> None:
        """HiGHS's own check (:func:`lmcontrol.solvers.highspy.check_highs_options`) on every
        option, the nested ``highs_options`` included."""
        from ...errors import InputError

        flat = {k: v for k, v in options.items() if k not in ("highs_options",
                                                               "write_model_file")}
        nested = options.get("highs_options") or {}
        if not isinstance(nested, dict):
            raise InputError("highs_options", nested, "Give a dict of HiGHS options.")
        check_highs_options({**flat, **nested}, self.name)

