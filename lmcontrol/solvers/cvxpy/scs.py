"""SCS (ADMM, splitting conic solver) through cvxpy (``solver="scs"``).

lmcontrol's defaults (see :data:`SCS_DEFAULTS`): the data scaled to size one (``scale=True``:
m / max m, G / max G, undone exactly; unscaled, SCS is many times slower on these LPs),
``eps_abs = eps_rel = 1e-7`` and a larger iteration limit. SCS's own normalization and Anderson
acceleration stay on. SCS words a stop at its limit "solved (inaccurate - reached
time_limit_secs)", which the runner reads as ``"time_limit"``. Measurements:
``benchmarks/results/solver_notes.md``.

A time limit is SCS's ``time_limit_secs``; other SCS settings pass through by name, except
SCS's own ``scale`` (its initial dual step scaling), which clashes with lmcontrol's
data-scaling option ``scale``: write it ``scs_scale=0.1``.
"""

from __future__ import annotations

from typing import Any

from .runner import CvxpyBackend, option_error

__all__ = ["ScsBackend", "SCS_DEFAULTS"]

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

