"""Policy iteration and value iteration on the restricted problem, with a transient start.

With gamma > 1 the Bellman operator ``T V = min_a (G^a + gamma P^1_a V)`` is *not* a
contraction, so both methods need care:

* policy iteration must start from a policy whose closed loop ``gamma P_u`` is transient;
  :func:`find_transient_policy` finds one (value iteration stopped at the first greedy policy
  proved transient, a graph search, a nilpotent policy, or spectral policy iteration) or proves
  that none exists with a Farkas vector (:mod:`lmcontrol.mdp.farkas`). Howard's improvement
  step then keeps every policy transient (the improved policy's value is below the old one's);
* value iteration from ``V = 0`` increases monotonically to the optimum when a stabilizing
  policy exists and diverges otherwise; its increments become a Farkas vector.

Every policy is evaluated by :func:`lmcontrol.mdp.evaluate.evaluate`, and every Farkas vector
is checked by :func:`lmcontrol.mdp.farkas.check_farkas`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, TypedDict

import numpy as np

from ..errors import InputError
from ..status import Status
from ..validation import check_count, check_gamma, check_max_iter
from .evaluate import Evaluation, evaluate
from .farkas import FarkasCertificate, check_farkas, repair_farkas
from .graph import nilpotent_policy, reach_policy, unreachable_boxes, unreachable_message
from .linsolve import use_krylov
from .restricted import RestrictedMDP
from .spectral import Decision, best_lower_bound, min_spectral_radius
from .twins import dominated

__all__ = [
    "STARTS",
    "DPResult",
    "Feasibility",
    "VIStop",
    "VIResult",
    "find_transient_policy",
    "greedy",
    "policy_iteration",
    "value_iteration",
    "value_sweeps",
]

#: Named ways of finding a transient starting policy (or pass a restricted policy array).
STARTS = ("auto", "vi", "reach", "spectral")


def greedy(Q: np.ndarray, current: np.ndarray | None = None, rel_eps: float = 0.0) -> np.ndarray:
    """Greedy policy ``argmin_a Q[a, j]`` with ties to the smallest index.

    Parameters
    ----------
    Q
        ``(M, n)`` values.
    current
        If given, box j keeps ``current[j]`` unless another control is better by more than
        ``rel_eps * |Q_min,j|`` (Howard's rule; it prevents cycling on numerical ties). The
        threshold is relative to the box's own value (the Q-values are sums of nonnegative
        terms, so ``|Q_min,j|`` is their size): scaling the costs changes no decision.
    rel_eps
        Relative improvement threshold.
    """
    best = np.argmin(Q, axis=0)
    if current is None:
        return best.astype(np.int64)
    n = Q.shape[1]
    qmin = Q[best, np.arange(n)]
    qcur = Q[current, np.arange(n)]
    keep = qcur <= qmin + rel_eps * np.abs(qmin)
    return np.where(keep, current, best).astype(np.int64)


# ------------------------------------------------------------------- value-iteration sweeps
class VIStop(StrEnum):
    """Why :func:`value_sweeps` stopped."""

    CONVERGED = "converged"
    TRANSIENT = "transient"  # stop_when_transient: a greedy policy was proved transient
    INFEASIBLE = "infeasible"  # the increments are a (verified) Farkas vector
    DIVERGING = "diverging"  # growth seen, not (yet) proved
    ITERATION_LIMIT = "iteration_limit"
    TIME_LIMIT = "time_limit"


@dataclass(frozen=True)
class VIResult:
    """Outcome of :func:`value_sweeps`."""

    stop: VIStop
    V: np.ndarray
    policy: np.ndarray
    iterations: int
    delta: float
    farkas: FarkasCertificate | None = None
    message: str = ""


def value_sweeps(
    mdp: RestrictedMDP,
    gamma: float,
    *,
    tol: float = 1e-10,
    max_iter: int = 100_000,
    time_limit: float | None = None,
    check_every: int = 50,
    stop_when_transient: bool = False,
    V0: np.ndarray | None = None,
) -> VIResult:
    """``V_{k+1} = min_a (G^a + gamma P^1_a V_k)`` from ``V_0`` (default 0).

    For nonnegative G the iterates from 0 increase monotonically (``V_k`` is the optimal k-step
    cost). Convergence: ``max |V_{k+1} - V_k| <= tol max |V_{k+1}|`` (relative to V's own
    scale, so scaling the costs changes nothing). Every ``check_every``
    sweeps, growing increments ``d_k >= 0`` are tried as a Farkas vector (thresholded copies,
    verified by :func:`~lmcontrol.mdp.farkas.check_farkas`). Growth without such a proof ends
    as ``DIVERGING``.

    With ``stop_when_transient``, stop at the first k where the greedy policy u of ``V_k``
    is proved transient: ``V_{k+1} - V_k < G_u`` with ``V_k > 0`` (then ``gamma P_u V_k <
    V_k``, which proves ``rho(gamma P_u) < 1``), tested at every sweep, or, on a chain whose
    evaluation is one sparse LU (below :data:`~lmcontrol.mdp.linsolve.ITERATIVE_MIN` boxes),
    its evaluation (:func:`~lmcontrol.mdp.evaluate.evaluate`, kept by the chain for its
    caller) at the sweeps of :func:`probe_sweeps`: the greedy policy is often transient long
    before ``V_k`` proves it. (Above that size a policy that is not transient costs BiCGSTAB
    its whole budget before the LU: benchmarks/bench_sweeps.py.)
    """
    t0 = time.perf_counter()
    gamma = check_gamma(gamma)
    max_iter = check_count("max_iter", max_iter, minimum=0)
    n = mdp.n
    V = np.zeros(n) if V0 is None else np.asarray(V0, dtype=float).copy()
    u = np.argmin(mdp.G1, axis=0).astype(np.int64)
    delta = float("inf")
    last_check = float("inf")
    growing = 0
    k = 0
    probes = probe_sweeps()
    probe = next(probes) if stop_when_transient and not use_krylov(n) else -1
    while k < max_iter:
        u, TV = mdp.bellman(V, gamma)
        d = TV - V
        k += 1
        if not np.all(np.isfinite(TV)):
            return VIResult(VIStop.DIVERGING, V, u, k, float("inf"),
                            message="value iteration overflowed (V is not finite)")
        delta = float(np.max(np.abs(d))) if n else 0.0
        scale = float(np.max(np.abs(TV))) if n else 0.0
        if stop_when_transient and k > 1 and np.all(d < mdp.cost(u)) and V.min() > 0:
            return VIResult(VIStop.TRANSIENT, V, u, k, delta)
        if k == probe:
            probe = next(probes)
            if evaluate(mdp, u, gamma, V0=V).transient:
                return VIResult(VIStop.TRANSIENT, V, u, k, delta,
                                message="the greedy policy's evaluation proves it transient")
        V = TV
        if delta <= tol * scale:
            return VIResult(VIStop.CONVERGED, V, u, k, delta)
        if k % check_every == 0:
            if delta >= last_check:
                growing += 1
                w_src = np.clip(d, 0.0, None)
                if w_src.max() > 0:
                    lower, w = best_lower_bound(mdp, w_src / w_src.max())
                    if gamma * lower >= 1.0:
                        cert = repair_farkas(mdp, gamma, w, "value-iteration increments")
                        if cert.verified:
                            return VIResult(VIStop.INFEASIBLE, V, u, k, delta, farkas=cert,
                                            message="the value-iteration increments d satisfy "
                                            "d <= gamma P^1_a d for every control a (a Farkas "
                                            "certificate that no policy is stabilizing)")
                if growing >= 3 and stop_when_transient:
                    return VIResult(VIStop.DIVERGING, V, u, k, delta,
                                    message="value-iteration increments keep growing")
            else:
                growing = 0
            last_check = delta
            if time_limit is not None and time.perf_counter() - t0 > time_limit:
                return VIResult(VIStop.TIME_LIMIT, V, u, k, delta, message="time limit reached")
            if growing >= 6:
                return VIResult(VIStop.DIVERGING, V, u, k, delta,
                                message="value-iteration increments keep growing")
    return VIResult(VIStop.ITERATION_LIMIT, V, u, k, delta,
                    message=f"no convergence within {max_iter} iterations")


# ------------------------------------------------------------ a transient starting policy
@dataclass(frozen=True)
class Feasibility:
    """Whether some policy makes ``gamma P^1_u`` transient, with the proof.

    Attributes
    ----------
    decision
        ``FEASIBLE`` (``evaluation`` holds a transient policy), ``INFEASIBLE`` (``farkas`` is a
        verified certificate) or ``UNKNOWN`` (gamma too close to gamma_max to decide within
        the limits, or a candidate certificate that did not verify).
    method
        What decided it: ``"any policy (gamma < 1)"``, ``"given"``, ``"reach"``, ``"vi"``,
        ``"nilpotent"``, ``"spectral"`` or ``"reachability"``.
    evaluation
        The transient policy's :class:`~lmcontrol.mdp.evaluate.Evaluation` (feasible case).
    farkas
        The Farkas certificate (infeasible case, or the candidate that failed).
    hit_time_limit
        The search stopped at its time limit.
    vi_iterations, spectral_iterations
        Work done.
    rho_bracket
        ``(lower, upper)`` on ``min_u rho(P^1_u)`` when the spectral method ran.
    message
        A sentence for reports.
    """

    decision: Decision
    method: str
    evaluation: Evaluation | None = None
    farkas: FarkasCertificate | None = None
    hit_time_limit: bool = False
    vi_iterations: int = 0
    spectral_iterations: int = 0
    rho_bracket: tuple[float, float] | None = None
    message: str = ""


class _SpectralFields(TypedDict):
    """The :class:`Feasibility` fields every spectral decision reports."""

    vi_iterations: int
    spectral_iterations: int
    rho_bracket: tuple[float, float]


#: The first sweeps at which :func:`value_sweeps` evaluates its greedy policy
#: (``stop_when_transient``), then a quarter more sweeps each time.
PROBE_FIRST = 25


def probe_sweeps() -> Iterator[int]:
    """The sweeps k at which :func:`value_sweeps` evaluates its greedy policy: every
    :data:`PROBE_FIRST` sweeps up to ``5 PROBE_FIRST``, then a quarter more each time (25, 50,
    ..., 125, 156, 195, ...): the evaluations cost a bounded share of the sweeps, and a
    transient greedy policy is found at most a quarter of the sweeps late."""
    k = 0
    while True:
        k = k + PROBE_FIRST if k < 5 * PROBE_FIRST else k + k // 4
        yield k


def find_transient_policy(
    mdp: RestrictedMDP,
    gamma: float,
    *,
    start: str | np.ndarray = "auto",
    vi_iters: int = 500,
    time_limit: float | None = None,
    spectral_iters: int = 500,
    V0: np.ndarray | None = None,
) -> Feasibility:
    """Find a policy with ``rho(gamma P^1_u) < 1`` or prove that none exists.

    ``start``: ``"auto"`` (value iteration from ``V0``, default 0, stopped at the first greedy
    policy proved transient: a V0 near the optimal values, such as a coarser model's carried
    over, stops it much sooner; with a V0 the search for boxes that cannot reach the target
    waits until the starts have failed, since a transient policy proves there is none),
    ``"vi"`` (the same), ``"reach"`` (graph search,
    :func:`~lmcontrol.mdp.graph.reach_policy`), ``"spectral"``
    (:func:`~lmcontrol.mdp.spectral.min_spectral_radius` in decision mode) or a restricted
    policy array. At gamma <= 1 the reach policy is tried first (it is transient there).
    Whatever start fails falls back to a nilpotent policy (if one exists) and then to the
    spectral decision, so the answer is proved feasible, proved infeasible, or ``UNKNOWN``.
    """
    t0 = time.perf_counter()
    gamma = check_gamma(gamma)
    if isinstance(start, str) and start not in STARTS:
        raise InputError("start", start, f"Use start in {STARTS} or a policy array.")

    def left() -> float | None:
        return None if time_limit is None else max(0.0, time_limit - (time.perf_counter() - t0))

    vi_iterations = 0
    if V0 is None:
        decided = _by_reachability(mdp, gamma)
        if decided is None:
            decided, vi_iterations = _by_cheap_starts(mdp, gamma, start, vi_iters, left, V0)
    else:  # a start near the values (a coarser model's) finds a transient policy at once, and
        # a transient policy proves that every box reaches the target: the graph search waits
        decided, vi_iterations = _by_cheap_starts(mdp, gamma, start, vi_iters, left, V0)
        if decided is None:
            decided = _by_reachability(mdp, gamma)
    if decided is None:
        decided = _by_spectral_decision(mdp, gamma, spectral_iters, left(), vi_iterations)
    return decided


def _by_reachability(mdp: RestrictedMDP, gamma: float) -> Feasibility | None:
    """Infeasible at gamma >= 1 when some box cannot reach the target (a structural fact)."""
    unreach = unreachable_boxes(mdp)
    if not (unreach.any() and gamma >= 1.0):
        return None
    cert = check_farkas(mdp, gamma, unreach.astype(float), "reachability")
    msg = unreachable_message(unreach)
    if cert.verified:
        return Feasibility(Decision.INFEASIBLE, "reachability", farkas=cert, message=msg)
    return Feasibility(Decision.UNKNOWN, "reachability", farkas=cert,
                       message=msg + f"; at gamma = {gamma:.17g} this is within rounding "
                       "of the row sums and not proved")


def _by_cheap_starts(mdp: RestrictedMDP, gamma: float, start: str | np.ndarray, vi_iters: int,
                     left: Callable[[], float | None], V0: np.ndarray | None = None
                     ) -> tuple[Feasibility | None, int]:
    """The starts that cost at most a few evaluations, in order: any policy (gamma < 1), the
    given one, the reach policy (gamma <= 1 or asked for), value iteration stopped at a proved
    transient greedy policy (``"auto"``/``"vi"``), a nilpotent policy. Returns the decision
    (None if none of them decided) and the value-iteration sweeps spent."""
    named = isinstance(start, str)
    candidates: list[tuple[str, Callable[[], np.ndarray | None]]] = []
    if gamma < 1.0:  # rho(gamma P_u) <= gamma < 1 for every policy
        candidates.append(("any policy (gamma < 1)", lambda: np.argmin(mdp.G1, axis=0)))
    if not named:
        candidates.append(("given", lambda: np.asarray(start, dtype=np.int64)))
    if gamma <= 1.0 or (named and start == "reach"):
        candidates.append(("reach", lambda: reach_policy(mdp)))
    for method, policy in candidates:
        u = policy()
        if u is not None:
            ev = evaluate(mdp, u, gamma)
            if ev.transient:
                return Feasibility(Decision.FEASIBLE, method, ev), 0
    vi_iterations = 0
    if named and start in ("auto", "vi"):
        vi = value_sweeps(mdp, gamma, max_iter=vi_iters, time_limit=left(),
                          stop_when_transient=True, V0=V0)
        vi_iterations = vi.iterations
        if vi.stop is VIStop.INFEASIBLE:
            return Feasibility(Decision.INFEASIBLE, "vi", farkas=vi.farkas,
                               vi_iterations=vi_iterations, message=vi.message), vi_iterations
        if vi.stop in (VIStop.TRANSIENT, VIStop.CONVERGED):
            ev = evaluate(mdp, vi.policy, gamma, V0=vi.V)
            if ev.transient:
                return Feasibility(Decision.FEASIBLE, "vi", ev,
                                   vi_iterations=vi_iterations), vi_iterations
    nil = nilpotent_policy(mdp)
    if nil is not None:
        ev = evaluate(mdp, nil, gamma)
        if ev.transient:
            return Feasibility(Decision.FEASIBLE, "nilpotent", ev,
                               vi_iterations=vi_iterations), vi_iterations
    return None, vi_iterations


def _by_spectral_decision(mdp: RestrictedMDP, gamma: float, spectral_iters: int,
                          time_limit: float | None, vi_iterations: int) -> Feasibility:
    """Spectral policy iteration in decision mode: a proved transient policy, a verified Farkas
    vector, or UNKNOWN with the bracket it reached."""
    sr = min_spectral_radius(mdp, decide_gamma=gamma, max_iter=spectral_iters,
                             time_limit=time_limit)
    common: _SpectralFields = {"vi_iterations": vi_iterations,
                               "spectral_iterations": sr.iterations,
                               "rho_bracket": (sr.lower, sr.upper)}
    note = sr.message
    if sr.decided is Decision.FEASIBLE:
        ev = _evaluate_transient(mdp, sr.policy, gamma)
        if ev.transient:
            return Feasibility(Decision.FEASIBLE, "spectral", ev, **common)
        note = (f"its policy has rho(P^1_u) <= {sr.upper:.10g} < 1/gamma, but its evaluation "
                f"does not prove the closed loop transient: {ev.message}")
    if sr.decided is Decision.INFEASIBLE:
        cert = repair_farkas(mdp, gamma, sr.w, "spectral policy iteration")
        if cert.verified:
            return Feasibility(
                Decision.INFEASIBLE, "spectral", farkas=cert, **common,
                message=f"no policy is stabilizing at gamma={gamma:g}: a vector w >= 0 with "
                f"P^1_a w >= {sr.lower:.10g} w for every control (Farkas certificate, "
                f"verified) proves min_u rho(P^1_u) >= {sr.lower:.10g}, i.e. gamma_max <= "
                f"{1 / sr.lower:.10g}")
        return Feasibility(Decision.UNKNOWN, "spectral", farkas=cert, **common,
                           message=f"gamma={gamma:g} is within rounding of gamma_max: the "
                           f"spectral Farkas vector does not verify ({cert.message})")
    return Feasibility(Decision.UNKNOWN, "spectral", hit_time_limit=sr.hit_time_limit,
                       **common,
                       message=f"could not decide whether gamma={gamma:g} is stabilizable: "
                       f"min_u rho(P^1_u) lies in [{sr.lower:.10g}, {sr.upper:.10g}]"
                       + (f" ({note})" if note else ""))


def _evaluate_transient(mdp: RestrictedMDP, u: np.ndarray, gamma: float,
                        guess: Evaluation | None = None) -> Evaluation:
    """:func:`evaluate` of a policy that is transient in exact arithmetic (proved by spectral
    policy iteration, or improved from a transient one). A hair below gamma_max BiCGSTAB's or
    a pivoted LU's mu can be too rough in its small entries (negative ones, even) for the
    Collatz-Wielandt proof; then the M-matrix LU (``method="mlu"``), accurate entry by entry
    for a transient closed loop, is tried (at its cost, only there)."""
    ev = evaluate(mdp, u, gamma, guess=guess)
    if not ev.transient and ev.solver != "mlu":
        ev = evaluate(mdp, u, gamma, method="mlu")
    return ev


# ------------------------------------------------------------------- the two DP methods
@dataclass(frozen=True)
class DPResult:
    """What policy or value iteration claims, on the restricted boxes.

    Attributes
    ----------
    status
        ``OPTIMAL`` (a transient, Bellman-consistent policy: still to be certified),
        ``INFEASIBLE`` (``farkas`` verified), ``INFEASIBLE_INACCURATE`` (boxes that cannot
        reach the target up to rounding, at a gamma too close to one to prove it),
        ``TIME_LIMIT`` or ``ERROR``.
    evaluation
        The final policy's :class:`~lmcontrol.mdp.evaluate.Evaluation` (V, mu, the policy).
    farkas
        The Farkas certificate of an infeasible answer.
    iterations
        Policy improvements (pi) or sweeps (vi).
    policy_changes
        Boxes switched in each improvement (pi).
    start
        How the transient start was found (pi).
    feasibility
        The start search's :class:`Feasibility` (pi).
    bellman_residual
        ``max (V_u - min_a Q_a(V_u)) / max |V_u|`` at the end (vi).
    message
        A sentence for reports.
    seconds
        Wall time.
    """

    status: Status
    evaluation: Evaluation | None = None
    farkas: FarkasCertificate | None = None
    iterations: int = 0
    policy_changes: tuple[int, ...] = ()
    start: str = ""
    feasibility: Feasibility | None = None
    bellman_residual: float | None = None
    message: str = ""
    seconds: float = 0.0


def _not_feasible(feas: Feasibility, t0: float) -> DPResult:
    if feas.decision is Decision.INFEASIBLE:
        return DPResult(Status.INFEASIBLE, farkas=feas.farkas, start=feas.method,
                        feasibility=feas, message=feas.message,
                        seconds=time.perf_counter() - t0)
    if feas.method == "reachability":
        # boxes that cannot reach the target up to rounding of the row sums: infeasible as
        # far as floating point can tell, but not proved at this gamma
        status = Status.INFEASIBLE_INACCURATE
    else:
        status = Status.TIME_LIMIT if feas.hit_time_limit else Status.ERROR
    return DPResult(status, farkas=feas.farkas, start=feas.method, feasibility=feas,
                    message=feas.message, seconds=time.perf_counter() - t0)


def policy_iteration(
    mdp: RestrictedMDP,
    gamma: float,
    *,
    tol: float = 1e-11,
    max_iter: int = 1000,
    start: str | np.ndarray = "auto",
    vi_iters: int = 500,
    time_limit: float | None = None,
    V0: np.ndarray | None = None,
) -> DPResult:
    """Howard's policy iteration from a transient start (see :func:`find_transient_policy`).

    Parameters
    ----------
    mdp
        Restricted data.
    gamma
        The paper's gamma.
    tol
        A box switches only when another control is better by more than ``tol |Q|`` (relative
        to the box's own value; see :func:`greedy`).
    max_iter
        Policy improvements at most.
    start
        ``"auto"``, ``"vi"``, ``"reach"``, ``"spectral"`` or a restricted policy array.
    vi_iters
        Value-iteration sweeps allowed to find a transient start.
    time_limit
        Seconds.
    V0
        Restricted ``(n,)`` values the transient start's value sweeps begin from (default 0;
        see :func:`find_transient_policy`).
    """
    t0 = time.perf_counter()
    gamma = check_gamma(gamma)
    max_iter = check_max_iter(max_iter)
    feas = find_transient_policy(mdp, gamma, start=start, vi_iters=vi_iters,
                                 time_limit=time_limit, V0=V0)
    if feas.decision is not Decision.FEASIBLE or feas.evaluation is None:
        return _not_feasible(feas, t0)
    ev = feas.evaluation
    if not (np.all(np.isfinite(ev.V)) and np.all(np.isfinite(ev.mu))):
        return DPResult(Status.ERROR, ev, start=feas.method, feasibility=feas,
                        message=f"gamma={gamma:g} is stabilizable ({feas.method} policy), but "
                        f"{ev.message or 'its evaluation is not finite'}",
                        seconds=time.perf_counter() - t0)
    u = ev.policy
    changes: list[int] = []
    status, message = Status.OPTIMAL, ""
    # a control whose twin row costs less is never kept: its Q-value is higher by exactly the
    # cost difference, which the relative tie rule cannot see where V_j is huge
    beaten = dominated(mdp)
    for _ in range(max_iter):
        Q = mdp.q_values(ev.V, gamma)
        Q[beaten] = np.inf
        u_new = greedy(Q, current=u, rel_eps=tol)
        k = int(np.count_nonzero(u_new != u))
        if k == 0:
            break
        changes.append(k)
        ev_new = _evaluate_transient(mdp, u_new, gamma, guess=ev)
        if not ev_new.transient:  # cannot happen in exact arithmetic (see module docstring)
            status = Status.ERROR
            message = ("policy improvement produced a policy whose closed loop is not proved "
                       f"transient ({ev_new.message}); this is a numerical breakdown")
            break
        u, ev = u_new, ev_new
        if time_limit is not None and time.perf_counter() - t0 > time_limit:
            status, message = Status.TIME_LIMIT, "time limit reached"
            break
    else:
        status = Status.TIME_LIMIT
        message = f"policy still changing after {max_iter} improvements"
    return DPResult(status, ev, iterations=len(changes), policy_changes=tuple(changes),
                    start=feas.method, feasibility=feas, message=message,
                    seconds=time.perf_counter() - t0)


def value_iteration(
    mdp: RestrictedMDP,
    gamma: float,
    *,
    tol: float = 1e-10,
    max_iter: int = 200_000,
    time_limit: float | None = None,
    check_every: int = 50,
    refinements: int = 4,
    bellman_tol: float = 1e-9,
) -> DPResult:
    """Value iteration from ``V = 0`` with divergence detection and an exact final evaluation.

    * infeasible at once when some box cannot reach the target (gamma >= 1), or when the
      increments become a verified Farkas vector, or when, after sustained growth, spectral
      policy iteration proves that no policy is stabilizing;
    * on convergence the greedy policy (ties to the smallest index) is evaluated exactly, so the
      certificate is sharp; if ``V_u`` is not yet Bellman-consistent (residual above
      ``bellman_tol``) the sweeps continue with tol divided by 100, up to ``refinements`` times;
    * ``TIME_LIMIT`` when ``max_iter`` or the time limit is reached first.
    """
    t0 = time.perf_counter()
    gamma = check_gamma(gamma)
    max_iter = check_max_iter(max_iter)
    if unreachable_boxes(mdp).any() and gamma >= 1.0:
        return _not_feasible(find_transient_policy(mdp, gamma, start="reach"), t0)
    run = _VIRun(np.zeros(mdp.n), t0, time_limit, max_iter)
    cur_tol = tol
    for _ in range(refinements + 1):
        done = _sweep_until_converged(mdp, gamma, run, cur_tol, check_every)
        if done is None:
            done = _greedy_checked(mdp, gamma, run, bellman_tol)
        if done is not None:
            return done
        cur_tol /= 100.0
    return DPResult(Status.ERROR, iterations=run.sweeps, bellman_residual=run.resid,
                    message="value iteration converged, but its greedy policy is not optimal "
                    f"(or not transient) even at tol {cur_tol * 100:.1e}; zero-cost cycles make "
                    "the greedy policy ambiguous: use solver='pi'", seconds=run.seconds())


@dataclass
class _VIRun:
    """The state of one :func:`value_iteration` (mutable, private)."""

    V: np.ndarray
    t0: float
    time_limit: float | None
    max_iter: int
    sweeps: int = 0
    spectral_done: bool = False
    resid: float | None = None

    def seconds(self) -> float:
        return time.perf_counter() - self.t0

    def left(self) -> float | None:
        return None if self.time_limit is None else self.time_limit - self.seconds()

    def result(self, status: Status, **fields: Any) -> DPResult:
        return DPResult(status, iterations=self.sweeps, seconds=self.seconds(), **fields)


def _sweep_until_converged(mdp: RestrictedMDP, gamma: float, run: _VIRun, tol: float,
                           check_every: int) -> DPResult | None:
    """Sweeps until they converge at ``tol`` (None) or something else decides the answer: a
    verified Farkas vector, spectral policy iteration proving infeasibility after sustained
    growth, overflow, or a limit."""
    while True:
        left = run.left()
        if left is not None and left <= 0:
            return run.result(Status.TIME_LIMIT, message="time limit reached")
        res = value_sweeps(mdp, gamma, tol=tol, max_iter=run.max_iter - run.sweeps,
                           time_limit=left, check_every=check_every, V0=run.V)
        run.sweeps += res.iterations
        run.V = res.V
        if res.stop is VIStop.INFEASIBLE:
            return run.result(Status.INFEASIBLE, farkas=res.farkas,
                              message=f"value iteration diverges: {res.message}")
        if res.stop is VIStop.DIVERGING and not run.spectral_done:
            # growth without a certificate yet: settle feasibility once, rigorously
            run.spectral_done = True
            feas = find_transient_policy(mdp, gamma, start="spectral", time_limit=left)
            if feas.decision is Decision.INFEASIBLE:
                return run.result(Status.INFEASIBLE, farkas=feas.farkas, feasibility=feas,
                                  message=f"value iteration diverges: {feas.message}")
            continue  # feasible (a slow transient) or undecided: keep iterating
        if res.stop is VIStop.DIVERGING and not np.isfinite(res.delta):
            return run.result(Status.ERROR, message="value iteration overflowed: the values "
                              f"exceed double precision at gamma={gamma:g} and lmcontrol could "
                              "not decide whether the LP is feasible there")
        if res.stop is VIStop.DIVERGING:
            continue
        if res.stop in (VIStop.TIME_LIMIT, VIStop.ITERATION_LIMIT):
            why = (res.message if res.stop is VIStop.TIME_LIMIT else
                   f"no convergence within {run.sweeps} sweeps (max_iter={run.max_iter})")
            return run.result(Status.TIME_LIMIT, message=why)
        return None  # converged


def _greedy_checked(mdp: RestrictedMDP, gamma: float, run: _VIRun,
                    bellman_tol: float) -> DPResult | None:
    """The greedy policy of the converged V, evaluated exactly: OPTIMAL when it is transient
    and Bellman-consistent to ``bellman_tol``, INFEASIBLE when it is not transient and spectral
    policy iteration proves no policy is, None to refine the sweeps."""
    ev = evaluate(mdp, greedy(mdp.q_values(run.V, gamma)), gamma)
    if ev.transient:
        Q = mdp.q_values(ev.V, gamma)
        excess = float(np.max(ev.V - Q.min(axis=0), initial=0.0))
        size = float(np.max(np.abs(ev.V), initial=0.0))
        run.resid = 0.0 if excess <= 0 else (excess / size if size > 0 else float("inf"))
        if run.resid <= bellman_tol:
            return run.result(Status.OPTIMAL, evaluation=ev, bellman_residual=run.resid)
    elif not run.spectral_done:
        run.spectral_done = True
        left = run.left()
        if left is not None and left <= 0:
            return run.result(Status.TIME_LIMIT, message="time limit reached")
        feas = find_transient_policy(mdp, gamma, start="spectral", time_limit=left)
        if feas.decision is Decision.INFEASIBLE:
            return run.result(Status.INFEASIBLE, farkas=feas.farkas, feasibility=feas,
                              message="value iteration reached a fixed point whose greedy "
                              f"policy is not stabilizing: {feas.message}")
    return None
