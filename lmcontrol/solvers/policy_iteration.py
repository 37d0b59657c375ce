"""Howard's policy iteration, certified: registry entry ``"pi"``.

Policy iteration solves the paper's LPs without an LP solver. From a policy u whose closed loop
``gamma P^1_u`` is transient it evaluates ``V_u = (I - gamma P^1_u)^{-1} G_u`` and the Lyapunov
measure ``mu = (I - gamma P^1_u')^{-1} m`` with one sparse LU, then switches every box to the
control minimizing ``G^a + gamma P^1_a V_u`` where that is strictly better. With ``G >= 0``
every policy it visits stays transient (a closed class created by a switch would need a strict
improvement on a class where the Lyapunov inequality is tight), and it stops at a policy whose
``V_u`` satisfies ``V_u <= G^a + gamma P^1_a V_u`` for every a. Then ``theta^{u(j)}_j = mu_j``
(zero elsewhere) is primal feasible, ``V_u`` is dual feasible and both objectives equal
``m' V_u``: the pair is optimal for both LPs, which the registry's certificate checks.

With gamma > 1 the iteration must *start* transient: ``start="auto"`` tries the graph-search
("reach") policy, then value iteration from 0 (stopped at the first greedy policy proved
transient), then spectral policy iteration on ``min_u rho(P^1_u)``, which either finds a
transient policy or proves that none exists (a Farkas vector), so an infeasible gamma is reported
``"infeasible"`` with the reason, never with a garbage value function. Both forms
(``"primal"``, ``"dual"``) are accepted: the answer fills V and theta either way.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..errors import InputError
from ..solution import ERROR, INFEASIBLE, OPTIMAL, TIME_LIMIT
from ..transfer import TransferModel
from . import _dp
from ._registry import FORMS, Backend, RawResult, register

__all__ = ["PolicyIteration", "policy_iteration"]

_STARTS = ("auto", "vi", "reach", "spectral")


def _version() -> str:
    import scipy

    try:
        from importlib.metadata import version

        own = version("lmcontrol")
    except Exception:  # pragma: no cover - not installed as a distribution
        own = "dev"
    return f"lmcontrol {own} (scipy {scipy.__version__} splu)"


def _check_options(options: dict[str, Any], allowed: dict[str, Any], solver: str) -> dict:
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise InputError(unknown[0], options[unknown[0]],
                         f"Solver {solver!r} accepts the options {', '.join(sorted(allowed))}.",
                         problem="unknown option")
    out = dict(allowed)
    out.update(options)
    return out


def _positive(name: str, value: Any, integer: bool = False) -> None:
    ok = isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)
    if ok:
        ok = np.isfinite(value) and value > 0 and (not integer or float(value).is_integer())
    if not ok:
        kind = "a positive integer" if integer else "a positive number"
        raise InputError(name, value, f"Give {kind}.")


def policy_iteration(
    data: _dp.DPData,
    gamma: float,
    *,
    tol: float = 1e-11,
    max_iter: int = 1000,
    start: str | np.ndarray = "auto",
    vi_iters: int = 500,
    time_limit: float | None = None,
) -> RawResult:
    """Policy iteration on restricted data; returns a :class:`RawResult` (restricted arrays).

    Parameters
    ----------
    data
        Restricted data (:class:`lmcontrol.solvers._dp.DPData`).
    gamma
        The paper's gamma.
    tol
        A box switches only when another control is better by more than ``tol (1 + |Q|)``.
    max_iter
        Policy improvements at most.
    start
        ``"auto"``, ``"vi"``, ``"reach"``, ``"spectral"`` or a restricted policy array (see
        :func:`lmcontrol.solvers._dp.find_transient_policy`).
    vi_iters
        Value-iteration sweeps allowed to find a transient start.
    time_limit
        Seconds.
    """
    t0 = time.perf_counter()
    M = data.M
    feas = _dp.find_transient_policy(data, gamma, start=start, vi_iters=vi_iters,
                                     time_limit=time_limit)
    info: dict[str, Any] = {"start": feas.method, **feas.info}
    if feas.status == "infeasible":
        if feas.w is not None:
            info["farkas_vector"] = feas.w
        return RawResult(INFEASIBLE, native_status=f"no transient policy ({feas.method})",
                         message=feas.message, info=info,
                         solve_time=time.perf_counter() - t0, iterations=0)
    if feas.status != "feasible" or feas.evaluation is None:
        status = TIME_LIMIT if "time limit" in feas.message else ERROR
        return RawResult(status, native_status="undecided", message=feas.message, info=info,
                         solve_time=time.perf_counter() - t0, iterations=0)
    ev = feas.evaluation
    u = ev.policy
    changes: list[int] = []
    status, native, message = OPTIMAL, "policy stable", ""
    for _ in range(max_iter):
        Q = data.q_values(ev.V, gamma)
        u_new = _dp.greedy(Q, current=u, rel_eps=tol)
        k = int(np.count_nonzero(u_new != u))
        if k == 0:
            break
        changes.append(k)
        ev_new = _dp.evaluate(data, u_new, gamma)
        if not ev_new.transient:  # cannot happen in exact arithmetic (see module docstring)
            status, native = ERROR, "improved policy not transient"
            message = ("policy improvement produced a policy whose closed loop is not proved "
                       f"transient ({ev_new.message}); this is a numerical breakdown")
            break
        u, ev = u_new, ev_new
        if time_limit is not None and time.perf_counter() - t0 > time_limit:
            status, native, message = TIME_LIMIT, "time limit", "time limit reached"
            break
    else:
        status, native = TIME_LIMIT, "iteration limit"
        message = f"policy still changing after {max_iter} improvements"
    info["policy_changes"] = changes
    info["rho_bound"] = ev.rho_bound
    theta = _dp.theta_from_policy(u, ev.mu, M)
    return RawResult(status, native_status=native, V=ev.V, theta=theta,
                     objective=float(data.m1 @ ev.V), iterations=len(changes),
                     solve_time=time.perf_counter() - t0, message=message, info=info, policy=u)


def _expand_info(model: TransferModel, raw: RawResult, keys: tuple[str, ...]) -> None:
    """Put restricted vectors of ``raw.info`` (e.g. the infeasibility proof) on all N boxes."""
    for key in keys:
        if raw.info.get(key) is not None:
            raw.info[key] = model.expand(raw.info[key])


class DPBackend(Backend):
    """Shared by the dynamic-programming backends: always installed (scipy), both forms."""

    forms = FORMS
    extra = ""
    package = "scipy"

    def available(self) -> bool:
        return True

    def version(self) -> str:
        return _version()


class PolicyIteration(DPBackend):
    """Howard's policy iteration with a transient start; certified by the registry."""

    name = "pi"
    description = ("Howard's policy iteration (sparse LU; transient start from value iteration "
                   "or spectral policy iteration), certified optimal without an LP solver")

    def run(self, model: TransferModel, gamma: float, form: str, options: dict[str, Any],
            time_limit: float | None) -> RawResult:
        opts = _check_options(options, {"tol": 1e-11, "max_iter": 1000, "start": "auto",
                                        "vi_iters": 500}, self.name)
        _positive("tol", opts["tol"])
        _positive("max_iter", opts["max_iter"], integer=True)
        _positive("vi_iters", opts["vi_iters"], integer=True)
        start = opts["start"]
        if isinstance(start, str):
            if start not in _STARTS:
                raise InputError("start", start, f"Use start in {_STARTS} or a policy array.")
        else:
            start = _dp.restricted_policy(model, start, "start")
        t0 = time.perf_counter()
        data = _dp.DPData.from_model(model)
        compile_time = time.perf_counter() - t0
        raw = policy_iteration(data, gamma, tol=float(opts["tol"]),
                               max_iter=int(opts["max_iter"]), start=start,
                               vi_iters=int(opts["vi_iters"]), time_limit=time_limit)
        raw.compile_time = compile_time
        _expand_info(model, raw, ("farkas_vector",))
        shown = dict(opts)
        if not isinstance(opts["start"], str):
            shown["start"] = "policy array"
        raw.options = {**shown, "form": form}
        raw.info["form"] = form
        return raw


register(PolicyIteration())
