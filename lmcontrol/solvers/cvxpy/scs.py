"""SCS (ADMM, splitting conic solver) through cvxpy (``solver="scs"``).

lmcontrol's defaults (see :data:`SCS_DEFAULTS`): the data scaled to size one (``scale=True``:
m / max m, G / max G, undone exactly; unscaled, SCS is many times slower on these LPs),
``eps_abs = eps_rel = 1e-7`` and a larger iteration limit. SCS's own normalization and Anderson
acceleration stay on. Statuses: :data:`SCS_STATUS`, from SCS's integer ``info["status_val"]``.
SCS returns its three *inaccurate* codes only when it stops unconverged at ``max_iters`` or
``time_limit_secs`` (its ``set_unfinished`` labels the best iterate solved, infeasible or
unbounded, "inaccurate"; measured: a feasible value LP at ``max_iters = 5`` comes back
``UNBOUNDED_INACCURATE``), so all three are ``"time_limit"``. Measurements:
``benchmarks/results/solver_notes.md``.

A time limit is SCS's ``time_limit_secs``; other SCS settings pass through by name, except
SCS's own ``scale`` (its initial dual step scaling), which clashes with lmcontrol's
data-scaling option ``scale``: write it ``scs_scale=0.1``.
"""

from __future__ import annotations

from typing import Any

from ...status import Status
from ..status_table import Verdict, infeasible, limit, same, unbounded
from .runner import CvxpyBackend, option_error

__all__ = ["ScsBackend", "SCS_DEFAULTS", "SCS_STATUS"]

_SCS_LIMIT = ("SCS stopped unconverged at its iteration or time limit and labelled its best "
              "iterate {}; the registry checks it but does not call it optimal")

#: SCS's exit flags (``info["status_val"]``, SCS >= 3) -> the shared set, per LP form.
SCS_STATUS: dict[int, Verdict] = {
    1: same("SOLVED", Status.OPTIMAL),
    2: limit("SOLVED_INACCURATE", _SCS_LIMIT.format("solved")),
    -1: unbounded("UNBOUNDED", primal="SCS reported the measure LP unbounded, which cannot be: "
                  "its objective is >= 0 since G >= 0 and theta >= 0; a numerical failure"),
    -2: infeasible("INFEASIBLE", dual="SCS reported the value LP infeasible, which cannot be: "
                   "V = 0 is feasible since G >= 0; a numerical failure"),
    -6: limit("UNBOUNDED_INACCURATE", _SCS_LIMIT.format("unbounded")),
    -7: limit("INFEASIBLE_INACCURATE", _SCS_LIMIT.format("infeasible")),
    -3: same("INDETERMINATE", Status.ERROR, "SCS could not recover a solution (indeterminate)"),
    -4: same("FAILED", Status.ERROR, "SCS failed (usually a data input error)"),
    -5: same("SIGINT", Status.ERROR, "SCS was interrupted"),
}

#: lmcontrol's SCS defaults.
SCS_DEFAULTS: dict[str, Any] = {
    "eps_abs": 1e-7,
    "eps_rel": 1e-7,
    "max_iters": 200_000,
}


class ScsBackend(CvxpyBackend):
    """SCS (ADMM conic solver, MIT licence) through cvxpy."""

    name = "scs"
    solver = "SCS"
    requires = ("cvxpy", "scs")
    description = "SCS (ADMM conic) through cvxpy; scaled data, tight tolerances"
    defaults = SCS_DEFAULTS
    time_limit_option = "time_limit_secs"
    status_table = SCS_STATUS

    def native_code(self, raw: Any) -> int:
        return int(raw["info"]["status_val"])

    def native_words(self, raw: Any) -> str:
        return str(raw["info"].get("status", ""))

    def solver_options(self, options: dict[str, Any], time_limit: float | None) -> dict[str, Any]:
        opts = dict(options)
        if "scs_scale" in opts:
            opts["scale"] = opts.pop("scs_scale")
        return super().solver_options(opts, time_limit)

    def check_solver_options(self, options: dict[str, Any]) -> None:
        """Each option is handed to SCS with a one-variable problem: SCS's own check.

        cvxpy's own SCS keys (``eps``, ``use_indirect``, ``use_quad_obj``) are accepted as
        cvxpy documents them.
        """
        import numpy as np
        import scipy.sparse as sp
        import scs

        data = {"A": sp.csc_matrix(np.ones((1, 1))), "b": np.ones(1), "c": np.ones(1)}
        for key, value in options.items():
            if key in _CVXPY_SCS_KEYS:
                continue
            try:
                scs.SCS(data, {"l": 1}, verbose=False, **{key: value})
            except TypeError as e:
                if "keyword argument" in str(e):
                    raise option_error(self.name, key, value,
                                       detail="SCS has no such setting") from None
                raise option_error(self.name, key, value,
                                   detail=f"SCS refuses the value ({e})") from None
            except Exception as e:  # ValueError: out of range
                raise option_error(self.name, key, value,
                                   detail=f"SCS refuses the value ({e})") from None


#: Keys cvxpy's SCS interface consumes itself.
_CVXPY_SCS_KEYS = ("eps", "use_indirect", "use_quad_obj")

