"""SciPy's ``linprog`` through cvxpy (``solver="scipy"``).

Defaults: ``method="highs"`` (SciPy's bundled HiGHS, simplex or IPM as HiGHS chooses), so this
is a second, independently packaged HiGHS. Options go to ``linprog``'s ``options`` dict: pass
them by name (``method="highs-ds"``, ``presolve=False``, ...) or as ``scipy_options={...}``.
A time limit is linprog's ``time_limit`` (seconds). Statuses: :data:`SCIPY_STATUS`, from
``linprog``'s integer ``status`` (1: its iteration or time limit, with or without a solution).
"""

from __future__ import annotations

from typing import Any

from ...status import Status
from ..status_table import Verdict, infeasible, limit, same, unbounded
from .runner import CvxpyBackend, option_error

__all__ = ["ScipyBackend", "SCIPY_STATUS"]

#: ``scipy.optimize.linprog``'s integer ``status`` (names from its documentation) -> the shared
#: set, per LP form.
SCIPY_STATUS: dict[int, Verdict] = {
    0: same("OPTIMAL", Status.OPTIMAL),
    1: limit("LIMIT_REACHED", "linprog stopped at its iteration or time limit"),
    2: infeasible("INFEASIBLE", dual="linprog reported the value LP infeasible, which cannot "
                  "be: V = 0 is feasible since G >= 0; a numerical failure"),
    3: unbounded("UNBOUNDED", primal="linprog reported the measure LP unbounded, which cannot "
                 "be: its objective is >= 0 since G >= 0 and theta >= 0; a numerical failure"),
    4: same("NUMERICAL_DIFFICULTIES", Status.ERROR,
            "linprog reported numerical difficulties"),
}


class ScipyBackend(CvxpyBackend):
    """scipy.optimize.linprog (HiGHS inside) through cvxpy."""

    name = "scipy"
    solver = "SCIPY"
    requires = ("cvxpy", "scipy")
    description = "SciPy linprog (bundled HiGHS) through cvxpy"
    defaults: dict[str, Any] = {"method": "highs"}
    status_table = SCIPY_STATUS

    def native_code(self, raw: Any) -> int:
        return int(raw["status"])

    def native_words(self, raw: Any) -> str:
        return str(raw.get("message", "") or "")

    def solver_options(self, options: dict[str, Any], time_limit: float | None) -> dict[str, Any]:
        # cvxpy wants every linprog option inside one dict called scipy_options
        opts = dict(options)
        nested = {**self.defaults, **dict(opts.pop("scipy_options", None) or {}), **opts}
        if time_limit is not None:
            nested["time_limit"] = float(time_limit)
        return {"scipy_options": nested}

    def check_solver_options(self, options: dict[str, Any]) -> None:
        """Each ``linprog`` option is tried on a one-variable LP: an option ``linprog`` does
        not know (its "Unrecognized options" warning, other than HiGHS options it passes on) or
        a value it refuses raises. ``bounds`` and ``integrality`` would change the LP: refused.
        """
        import warnings

        from scipy.optimize import linprog

        nested = dict(options.get("scipy_options") or {})
        method = nested.pop("method", "highs")
        if method not in _METHODS:
            raise option_error(self.name, "method", method,
                               detail=f"use one of {', '.join(_METHODS)}")
        for key, value in nested.items():
            if key in ("bounds", "integrality"):
                raise option_error(self.name, key, value,
                                   detail="it would change the paper's LP")
            with warnings.catch_warnings(record=True) as seen:
                warnings.simplefilter("always")
                try:
                    linprog([1.0], bounds=[(0, 1)], method=method, options={key: value})
                except Exception as e:
                    raise option_error(self.name, key, value, detail=f"linprog refuses the "
                                       f"value ({str(e).splitlines()[0]})") from None
            if any("Unrecognized options" in str(w.message)
                   and "verbatim" not in str(w.message) for w in seen):
                raise option_error(self.name, key, value,
                                   detail="neither linprog nor HiGHS knows this option")


#: The linprog methods cvxpy can use here.
_METHODS = ("highs", "highs-ds", "highs-ipm")

