"""Value iteration: registry entry ``"vi"``.

``V_{k+1} = min_a (G^a + gamma P^1_a V_k)`` from ``V_0 = 0``. For nonnegative G the iterates
increase monotonically to the LP optimum when a stabilizing policy exists (``V_k`` is the optimal
k-step cost). With gamma > 1 the operator is not a contraction: without a stabilizing policy the
iterates grow without bound. This backend

* reports ``"infeasible"`` at once when some box cannot reach the target (gamma >= 1), or when
  the increments ``d_k = V_{k+1} - V_k`` become a Farkas vector (``d <= gamma P^1_a d`` for
  every a), or when, after sustained growth, spectral policy iteration proves that no policy is
  stabilizing;
* on convergence (``max |d_k| <= tol (1 + max |V|)``) extracts the greedy policy (ties to the
  smallest index) and returns its *exact* evaluation ``V_u``, ``mu``, so the certificate is
  sharp; if ``V_u`` is not yet Bellman-consistent the iteration continues with a tighter tol;
* reports ``"time_limit"`` when ``max_iter`` or the time limit is reached first.

Both forms are accepted; the answer fills V and theta either way.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..solution import ERROR, INFEASIBLE, OPTIMAL, TIME_LIMIT
from ..transfer import TransferModel
from . import _dp
from ._registry import RawResult, register
from .policy_iteration import DPBackend, _check_options, _expand_info, _positive

__all__ = ["ValueIteration", "value_iteration"]


def value_iteration(
    data: _dp.DPData,
    gamma: float,
    *,
    tol: float = 1e-10,
    max_iter: int = 200_000,
    time_limit: float | None = None,
    check_every: int = 50,
    refinements: int = 4,
    bellman_tol: float = 1e-9,
) -> RawResult:
    """Value iteration on restricted data; returns a :class:`RawResult` (restricted arrays).

    Parameters
    ----------
    data
        Restricted data.
    gamma
        The paper's gamma.
    tol
        Relative sup-norm change that stops the sweeps.
    max_iter
        Sweeps in total.
    time_limit
        Seconds.
    check_every
        Sweeps between divergence checks.
    refinements
        How often tol is divided by 100 when the greedy policy of the converged V is not yet
        optimal (Bellman residual of ``V_u`` above ``bellman_tol``).
    bellman_tol
        ``max (V_u - min_a (G^a + gamma P^1_a V_u)) / (1 + max |V_u|)`` accepted as optimal.
    """
    t0 = time.perf_counter()
    n, M = data.n, data.M
    info: dict[str, Any] = {}
    unreach = _dp.unreachable_boxes(data)
    if unreach.any() and gamma >= 1.0:
        info["farkas_vector"] = unreach.astype(float)
        return RawResult(INFEASIBLE, native_status="unreachable boxes",
                         message=_dp.unreachable_message(unreach), info=info, iterations=0,
                         solve_time=time.perf_counter() - t0)
    V = np.zeros(n)
    sweeps = 0
    spectral_done = False
    cur_tol = tol
    for _ in range(refinements + 1):
        while True:
            left = None if time_limit is None else time_limit - (time.perf_counter() - t0)
            if left is not None and left <= 0:
                return _stop(TIME_LIMIT, "time limit reached", V, sweeps, t0, info)
            res = _dp.value_iteration(data, gamma, tol=cur_tol, max_iter=max_iter - sweeps,
                                      time_limit=left, check_every=check_every, V0=V)
            sweeps += res.iterations
            V = res.V
            if res.status == "infeasible":
                info["farkas_vector"] = res.w
                return RawResult(INFEASIBLE, native_status="diverging (certified)",
                                 message=f"value iteration diverges: {res.message}; "
                                 f"min_u rho(P^1_u) >= {res.lower:.10g}",
                                 iterations=sweeps, info=info,
                                 solve_time=time.perf_counter() - t0)
            if res.status == "diverging" and not spectral_done:
                # growth without a certificate yet: settle feasibility once, rigorously
                spectral_done = True
                feas = _dp.find_transient_policy(data, gamma, start="spectral",
                                                 time_limit=left)
                info["divergence_check"] = feas.method
                if feas.status == "infeasible":
                    if feas.w is not None:
                        info["farkas_vector"] = feas.w
                    return RawResult(INFEASIBLE, native_status="diverging (certified)",
                                     message=f"value iteration diverges: {feas.message}",
                                     iterations=sweeps, info=info,
                                     solve_time=time.perf_counter() - t0)
                continue  # feasible (a slow transient): keep iterating
            if res.status == "diverging":
                continue
            if res.status in ("time_limit", "iteration_limit"):
                return _stop(TIME_LIMIT, res.message, V, sweeps, t0, info)
            break  # converged
        u = _dp.greedy(data.q_values(V, gamma))
        ev = _dp.evaluate(data, u, gamma)
        if ev.transient:
            Q = data.q_values(ev.V, gamma)
            resid = float(np.max(ev.V - Q.min(axis=0))) / (1.0 + float(np.max(np.abs(ev.V))))
            info["bellman_residual"] = resid
            if resid <= bellman_tol:
                info["tol"] = cur_tol
                return RawResult(OPTIMAL, native_status="converged", V=ev.V,
                                 theta=_dp.theta_from_policy(u, ev.mu, M),
                                 objective=float(data.m1 @ ev.V), iterations=sweeps,
                                 solve_time=time.perf_counter() - t0, info=info, policy=u)
        elif not spectral_done:
            spectral_done = True
            feas = _dp.find_transient_policy(data, gamma, start="spectral")
            if feas.status == "infeasible":
                if feas.w is not None:
                    info["farkas_vector"] = feas.w
                return RawResult(INFEASIBLE, native_status="no transient greedy policy",
                                 message=f"value iteration reached a fixed point whose greedy "
                                 f"policy is not stabilizing: {feas.message}",
                                 iterations=sweeps, info=info,
                                 solve_time=time.perf_counter() - t0)
        cur_tol /= 100.0
    return RawResult(ERROR, native_status="greedy policy not optimal", iterations=sweeps,
                     message="value iteration converged, but its greedy policy is not optimal "
                     "(or not transient) even at tol "
                     f"{cur_tol * 100:.1e}; zero-cost cycles make the greedy policy ambiguous: "
                     "use solver='pi'", info=info, solve_time=time.perf_counter() - t0)


def _stop(status: str, message: str, V: np.ndarray, sweeps: int, t0: float,
          info: dict[str, Any]) -> RawResult:
    info["V_last"] = V
    return RawResult(status, native_status=message, iterations=sweeps, message=message,
                     info=info, solve_time=time.perf_counter() - t0)


class ValueIteration(DPBackend):
    """Value iteration from V = 0 with divergence detection; exact policy evaluation at the end."""

    name = "vi"
    description = ("value iteration from V = 0 (divergence detected and certified), exact "
                   "evaluation of the greedy policy")

    def run(self, model: TransferModel, gamma: float, form: str, options: dict[str, Any],
            time_limit: float | None) -> RawResult:
        opts = _check_options(options, {"tol": 1e-10, "max_iter": 200_000, "check_every": 50},
                              self.name)
        _positive("tol", opts["tol"])
        _positive("max_iter", opts["max_iter"], integer=True)
        _positive("check_every", opts["check_every"], integer=True)
        t0 = time.perf_counter()
        data = _dp.DPData.from_model(model)
        compile_time = time.perf_counter() - t0
        raw = value_iteration(data, gamma, tol=float(opts["tol"]),
                              max_iter=int(opts["max_iter"]), time_limit=time_limit,
                              check_every=int(opts["check_every"]))
        raw.compile_time = compile_time
        _expand_info(model, raw, ("farkas_vector", "V_last"))
        raw.options = {**opts, "form": form}
        raw.info["form"] = form
        return raw


register(ValueIteration())
