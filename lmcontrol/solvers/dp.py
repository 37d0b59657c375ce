"""The dynamic-programming backends ``"pi"`` and ``"vi"``, registry entries over the kernel.

``"pi"``: Howard's policy iteration from a transient start
(:func:`lmcontrol.mdp.policy_iteration`); ``"vi"``: value iteration from ``V = 0`` with
divergence detection and an exact final evaluation (:func:`lmcontrol.mdp.value_iteration`).
Both answer both LP forms at once (V is the value LP's solution, theta the measure LP's) and
need only numpy and scipy. Their answer is a policy with its exact evaluation, so the registry's
certificate is sharp (it finds that evaluation kept on the chain, it is not handed over); an
infeasible answer carries a Farkas certificate already verified. Every tolerance is relative to
the problem's own scale, so these backends solve the model as given (the LP backends solve its
normalized copy, :meth:`~lmcontrol.mdp.RestrictedMDP.normalized`).

Options: ``pi`` -- ``tol`` (1e-11: a box switches only when another control is better by more
than ``tol |Q|``, relative to the box's own value), ``max_iter`` (1000 improvements),
``start`` (``"auto"``, ``"vi"``, ``"reach"``, ``"spectral"`` or a policy array), ``vi_iters``
(500 sweeps to find a transient start), ``start_values`` (None: the values, one per box of the
model, the transient start's value sweeps begin from instead of 0, e.g. a coarser model's
carried over; only where they start, the answer is certified as any other); ``vi`` -- ``tol``
(1e-10), ``max_iter`` (200000 sweeps), ``check_every`` (50).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..errors import InputError
from ..mdp.iteration import STARTS, DPResult, policy_iteration, value_iteration
from ..mdp.restricted import RestrictedMDP
from ..status import Status
from ..versions import distribution_version
from .base import FORMS, Backend, BackendResult, check_options, positive_option

__all__ = ["PolicyIterationBackend", "ValueIterationBackend"]


def _lmcontrol_version() -> str:
    """lmcontrol's installed version, from its distribution's metadata (as the package top
    reads it, without importing the package top from inside it)."""
    return distribution_version("lmcontrol") or "0+unknown"


def _result(mdp: RestrictedMDP, dp: DPResult, compile_time: float, options: dict[str, Any],
            native: str) -> BackendResult:
    ev = dp.evaluation
    V = theta = policy = None
    if ev is not None:
        V, policy = ev.V, ev.policy
        theta = mdp.theta_from_policy(ev.policy, ev.mu)
    info: dict[str, Any] = {}
    if dp.start:
        info["start"] = dp.start
    if dp.policy_changes:
        info["policy_changes"] = list(dp.policy_changes)
    feas = dp.feasibility
    if feas is not None:
        if feas.vi_iterations:
            info["vi_iterations"] = feas.vi_iterations
        if feas.spectral_iterations:
            info["spectral_iterations"] = feas.spectral_iterations
        if feas.rho_bracket is not None:
            info["rho_bracket"] = list(feas.rho_bracket)
    if dp.bellman_residual is not None:
        info["bellman_residual"] = dp.bellman_residual
    return BackendResult(dp.status, native_status=native, V=V, theta=theta, policy=policy,
                         farkas=dp.farkas, iterations=dp.iterations,
                         compile_time=compile_time, solve_time=dp.seconds, message=dp.message,
                         options=options, info=info)


class _DPBackend(Backend):
    forms = FORMS
    normalize = False
    requires = ("numpy", "scipy")
    distribution = "scipy"
    install_hint = "pip install lmcontrol"

    #: option name -> default; numeric defaults declare positive numbers (int: integers)
    defaults: dict[str, Any] = {}

    def version(self) -> str:
        return f"lmcontrol {_lmcontrol_version()} (scipy {super().version()})"

    def checked_options(self, options: dict[str, Any]) -> dict[str, Any]:
        """The defaults updated by ``options``; unknown names and bad numbers raise."""
        opts = check_options(options, self.defaults, self.name)
        for key, default in self.defaults.items():
            if isinstance(default, int | float) and not isinstance(default, bool):
                positive_option(key, opts[key], integer=isinstance(default, int))
        return opts


class PolicyIterationBackend(_DPBackend):
    """Howard's policy iteration with a transient start; certified by the registry."""

    name = "pi"
    description = ("Howard's policy iteration (sparse LU; transient start from value iteration "
                   "or spectral policy iteration); certified optimal without an LP solver")
    policy_options = ("start",)
    value_options = ("start_values",)
    defaults: dict[str, Any] = {"tol": 1e-11, "max_iter": 1000, "start": "auto",
                                "vi_iters": 500, "start_values": None}

    def run(self, mdp: RestrictedMDP, gamma: float, form: str, options: dict[str, Any],
            time_limit: float | None) -> BackendResult:
        opts = self.checked_options(options)
        start = opts["start"]
        if isinstance(start, str):
            if start not in STARTS:
                raise InputError("start", start, f"Use start in {STARTS} or a policy array.")
        elif not (isinstance(start, np.ndarray) and start.shape == (mdp.n,)):
            raise InputError("start", start, "Give a policy array (validated by lmc.solve).")
        t0 = time.perf_counter()
        values = opts["start_values"]
        if values is not None and not (isinstance(values, np.ndarray)
                                       and values.shape == (mdp.n,)):
            raise InputError("start_values", values, "Give one value per box (validated by "
                             "lmc.solve).")
        dp = policy_iteration(mdp, gamma, tol=float(opts["tol"]),
                              max_iter=int(opts["max_iter"]), start=start,
                              vi_iters=int(opts["vi_iters"]), time_limit=time_limit,
                              V0=values)
        shown = {**opts, "form": form}
        if not isinstance(start, str):
            shown["start"] = "policy array"
        if values is None:  # the default: recorded as before there was this option
            del shown["start_values"]
        else:
            shown["start_values"] = "value array"
        native = {Status.OPTIMAL: "policy stable",
                  Status.INFEASIBLE: "no transient policy"}.get(dp.status, dp.status.value)
        return _result(mdp, dp, time.perf_counter() - t0 - dp.seconds, shown, native)


class ValueIterationBackend(_DPBackend):
    """Value iteration from V = 0 with divergence detection; exact policy evaluation at the end."""

    name = "vi"
    description = ("value iteration from V = 0 (divergence detected and certified), exact "
                   "evaluation of the greedy policy")
    defaults: dict[str, Any] = {"tol": 1e-10, "max_iter": 200_000, "check_every": 50}

    def run(self, mdp: RestrictedMDP, gamma: float, form: str, options: dict[str, Any],
            time_limit: float | None) -> BackendResult:
        opts = self.checked_options(options)
        t0 = time.perf_counter()
        dp = value_iteration(mdp, gamma, tol=float(opts["tol"]),
                             max_iter=int(opts["max_iter"]), time_limit=time_limit,
                             check_every=int(opts["check_every"]))
        native = {Status.OPTIMAL: "converged",
                  Status.INFEASIBLE: "diverging (certified)"}.get(dp.status, dp.status.value)
        return _result(mdp, dp, time.perf_counter() - t0 - dp.seconds, {**opts, "form": form},
                       native)
