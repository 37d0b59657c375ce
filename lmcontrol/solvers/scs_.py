"""SCS (ADMM, splitting conic solver) through cvxpy (``solver="scs"``).

Unscaled, SCS took 6 s on the 40 x 40 pendulum primal and 239 s on the dual. lmcontrol's
defaults (see :data:`SCS_DEFAULTS`): the data scaled to size one (``scale=True``: m / max m,
G / max G, undone exactly), ``eps_abs = eps_rel = 1e-7`` and a larger iteration limit. SCS's
own normalization and Anderson acceleration stay on. Measured at 40 x 40, gamma 1.1, 120 s
limit: the primal is solved in 1.3 s (475 iterations, 1e-8 off); the dual still needs more
than 120 s (about 6e4 iterations; 3e-8 off, certificate passes only at loose tolerances) and
comes back ``"time_limit"``: SCS words that "solved (inaccurate - reached time_limit_secs)",
which the runner reads as a limit. ``eps = 1e-6``, ``acceleration_lookback = 0``,
``scs_scale = 10`` and unscaled data did not converge within 90-120 s either.

A time limit is SCS's ``time_limit_secs``; other SCS settings pass through by name, except
SCS's own ``scale`` (its initial dual step scaling), which clashes with lmcontrol's
data-scaling option ``scale``: write it ``scs_scale=0.1``.
"""

from __future__ import annotations

from typing import Any

from ._cvxpy import CvxpyBackend
from ._registry import register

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
    package = "scs"
    description = "SCS (ADMM conic) through cvxpy; scaled data, tight tolerances"
    defaults = SCS_DEFAULTS
    time_limit_option = "time_limit_secs"
    default_scale = True

    def solver_options(self, options: dict[str, Any], time_limit: float | None) -> dict[str, Any]:
        opts = dict(options)
        if "scs_scale" in opts:
            opts["scale"] = opts.pop("scs_scale")
        return super().solver_options(opts, time_limit)


register(ScsBackend())
