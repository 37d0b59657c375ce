"""SciPy's ``linprog`` through cvxpy (``solver="scipy"``).

Defaults: ``method="highs"`` (SciPy's bundled HiGHS, simplex or IPM as HiGHS chooses), so this
is a second, independently packaged HiGHS. Options go to ``linprog``'s ``options`` dict: pass
them by name (``method="highs-ds"``, ``presolve=False``, ...) or as ``scipy_options={...}``.
A time limit is linprog's ``time_limit`` (seconds).
"""

from __future__ import annotations

from typing import Any

from .runner import CvxpyBackend

__all__ = ["ScipyBackend"]


class ScipyBackend(CvxpyBackend):
    """scipy.optimize.linprog (HiGHS inside) through cvxpy."""

    name = "scipy"
    solver = "SCIPY"
    requires = ("cvxpy", "scipy")
    description = "SciPy linprog (bundled HiGHS) through cvxpy"
    defaults: dict[str, Any] = {"method": "highs"}

    def solver_options(self, options: dict[str, Any], time_limit: float | None) -> dict[str, Any]:
        # cvxpy wants every linprog option inside one dict called scipy_options
        opts = dict(options)
        nested = {**self.defaults, **dict(opts.pop("scipy_options", None) or {}), **opts}
        if time_limit is not None:
            nested["time_limit"] = float(time_limit)
        return {"scipy_options": nested}

