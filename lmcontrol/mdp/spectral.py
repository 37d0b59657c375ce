"""The smallest spectral radius over policies, ``rho* = min_u rho(P^1_u)``, with proofs.

The measure LP is feasible at gamma exactly when some policy makes ``gamma P^1_u`` transient,
i.e. ``gamma < 1 / rho*`` (rows are chosen independently, so one policy attains the minimum).
:func:`min_spectral_radius` brackets ``rho*`` by Howard-type spectral policy iteration: the
upper end is proved by a policy and a positive vector (Collatz-Wielandt), the lower end by a
nonnegative vector w with ``P^1_a w >= lower w`` for every control (the Farkas vector of
:mod:`lmcontrol.mdp.farkas`).

Cost: the sparse LU factorizations of ``s I - P_u`` dominate on small and medium grids, so the
iteration is arranged to need few. The first policy comes from a cheap *policy search*, the
nonlinear power method ``y <- min_a P^1_a (y + eps)`` (one compiled Bellman sweep each, no
solve); policy iteration then starts from its greedy policy and vector, at a shift just above
their Collatz-Wielandt bound. A factorization serves at least :data:`MIN_SOLVES_PER_SHIFT`
solves before the shift is moved closer, and ``s I - P_u`` is factorized without pivoting: for
``s > rho(P_u)`` it is a nonsingular M-matrix, whose LU exists with positive pivots in every
symmetric ordering (and is stable), so the fill-reducing ordering is kept as it is.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import InputError
from ..validation import check_gamma, check_max_iter
from .evaluate import _bicgstab
from .farkas import farkas_lower_bound
from .graph import reach_policy
from .restricted import RestrictedMDP

#: Relative shift ``s / upper - 1`` from which the inverse iteration's solves use BiCGSTAB (at
#: smaller shifts ``s I - P_u`` is too ill-conditioned and one LU serves many solves).
KRYLOV_SHIFT = 1e-5
#: Restricted boxes from which the inverse iteration solves with BiCGSTAB. Below, one LU serves
#: the several solves at a shift and is cheaper (measured at 70 x 70 boxes: 34 LUs and 280
#: solves 2.8 s, BiCGSTAB 3.5 s); above, the LU's fill grows faster than the problem (one LU
#: of the 200 x 200 pendulum takes ~20 s, BiCGSTAB's solves grow linearly).
KRYLOV_MIN = 20_000


#: Sweeps of the policy search at most, and how many consecutive sweeps its greedy policy must
#: stay unchanged before policy iteration takes it over.
SEARCH_SWEEPS = 400
SEARCH_STABLE = 40
#: Solves one factorization serves before the shift may move closer to the bound (one LU costs
#: as much as dozens of its solves: at 70 x 70 boxes ~60 ms against ~1.5 ms).
MIN_SOLVES_PER_SHIFT = 5


class _Shifted:
    """Solves ``(s I - P_u) z = b``: BiCGSTAB on large problems while the shift is not tiny
    (memory linear in the nonzeros, no fill), a sparse LU otherwise or when BiCGSTAB does not
    return a positive, converged z (z > 0 holds exactly for b > 0 and s > rho(P_u))."""

    def __init__(self, Pu: sp.csr_matrix, s: float, rel_shift: float) -> None:
        n = Pu.shape[0]
        self.A = (s * sp.identity(n, format="csr") - Pu).tocsr()
        self.krylov = n >= KRYLOV_MIN and rel_shift >= KRYLOV_SHIFT
        self.lu: spla.SuperLU | None = None
        self.last: np.ndarray | None = None
        self.uses = 0

    def solve(self, b: np.ndarray) -> np.ndarray:
        self.uses += 1
        if self.krylov:
            with np.errstate(all="ignore"):
                x0 = None if self.last is None else self.last * (b.max() / self.last.max())
                z, _ = _bicgstab(self.A, b, x0, 1e-12, 400)
                r = b - self.A @ z
            if (np.all(np.isfinite(z)) and z.min() > 0
                    and np.max(np.abs(r)) <= 1e-10 * np.max(np.abs(b))):
                self.last = z
                return z
            self.krylov = False
        if self.lu is None:
            # s > rho(P_u): a nonsingular M-matrix, so no pivoting is needed (see the module)
            self.lu = spla.splu(self.A.tocsc(), diag_pivot_thresh=0.0,
                                options={"SymmetricMode": True})
        return self.lu.solve(b)


def _search(mdp: RestrictedMDP, floor: float, deadline: float | None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
    """The policy search: ``y <- min_a P^1_a (y + floor)``, normalized to ``max y = 1``.

    Returns ``(u, x, y, upper)``: the greedy policy u of the last sweep, the positive vector
    ``x = y_prev + floor`` it is greedy for, the next iterate y, and ``upper = max_j (P_u x)_j /
    x_j``, a Collatz-Wielandt bound ``rho(P_u) <= upper`` (since ``P_u x = min_a P^1_a x``);
    None when the products vanish (a nilpotent start exists; the caller falls back).
    """
    n = mdp.n
    y = np.ones(n)
    last: np.ndarray | None = None
    same = 0
    for _ in range(SEARCH_SWEEPS):
        x = y + floor
        u, Tx = mdp.min_products(x)
        top = float(Tx.max())
        if not (np.isfinite(top) and top > 0):
            return None
        y = Tx / top
        same = same + 1 if last is not None and np.array_equal(u, last) else 0
        last = u
        if same >= SEARCH_STABLE or (deadline is not None and time.perf_counter() > deadline):
            break
    return u, x, y, float(np.max(Tx / x))

__all__ = ["Decision", "SpectralResult", "min_spectral_radius", "best_lower_bound",
           "polished_lower_bound"]


class Decision(StrEnum):
    """Whether some policy makes ``gamma P^1_u`` transient at a given gamma."""

    FEASIBLE = "feasible"  # proved by a policy (Collatz-Wielandt bound below one)
    INFEASIBLE = "infeasible"  # proved by a Farkas vector
    UNKNOWN = "unknown"  # not decided within the limits


def best_lower_bound(mdp: RestrictedMDP, y: np.ndarray) -> tuple[float, np.ndarray]:
    """Best Farkas lower bound over thresholded copies of ``y`` (drops small entries)."""
    best, best_w = 0.0, y
    top = float(y.max())
    for thr in (0.0, 1e-14, 1e-12, 1e-10, 1e-8, 1e-6, 1e-4, 1e-3, 1e-2, 1e-1, 0.3):
        w = np.where(y > thr * top, y, 0.0)
        lb = farkas_lower_bound(mdp, w)
        if lb > best:
            best, best_w = lb, w
    return best, best_w


#: Sweeps of the min-power iteration that polishes a candidate Farkas vector at most.
POLISH_SWEEPS = 300


def polished_lower_bound(mdp: RestrictedMDP, v: np.ndarray, goal: float = np.inf,
                         sweeps: int = POLISH_SWEEPS) -> tuple[float, np.ndarray]:
    """The best Farkas lower bound of ``v`` (:func:`best_lower_bound`) and, unless it reaches
    ``goal``, along the min-power iteration ``w <- T w = min_a P^1_a w`` from v.

    Every iterate's ``min_{w_j > 0} (T w)_j / w_j`` bounds ``rho(P^1_u)`` from below for every
    policy u (``T w >= lam w``), and it does not decrease along the iteration (T is monotone and
    homogeneous: ``T w >= lam w`` gives ``T T w >= lam T w``). T computes every entry from
    nonnegative terms, so small entries keep small relative errors; an inverse-iteration vector
    from Krylov solves, accurate only to ~1e-12 of its largest entry, has garbage there, and its
    thresholded copies lose the mass of the dropped entries (the 150 x 150 pendulum: no lower
    bound at all without the polish). Stops at ``goal``.
    """
    best, best_w = best_lower_bound(mdp, v)
    top = float(v.max()) if v.size else 0.0
    if best >= goal or not top > 0:
        return best, best_w
    w = v / top
    for _ in range(sweeps):
        _, Tw = mdp.min_products(w)
        lam = farkas_lower_bound(mdp, w, Tw)
        if lam > best:
            best, best_w = lam, w
            if best >= goal:
                break
        top = float(Tw.max())
        if not (np.isfinite(top) and top > 0):
            break
        w = Tw / top
    return best, best_w


@dataclass
class SpectralResult:
    """Bracket on ``rho* = min_u rho(P^1_u)`` from spectral policy iteration.

    ``upper`` is proved by ``policy`` (a positive ``x`` with ``P_u x <= upper x``), ``lower`` by
    the Farkas vector ``w`` (``P^1_a w >= lower w`` for every a).
    """

    lower: float
    upper: float
    policy: np.ndarray
    x: np.ndarray
    w: np.ndarray
    iterations: int
    policy_changes: int
    converged: bool
    decided: Decision = Decision.UNKNOWN  # in decision mode (``decide_gamma``)
    message: str = ""
    hit_time_limit: bool = False
    history: list[tuple[float, float]] = field(default_factory=list)


def min_spectral_radius(
    mdp: RestrictedMDP,
    *,
    tol: float = 1e-7,
    max_iter: int = 2000,
    start: np.ndarray | None = None,
    decide_gamma: float | None = None,
    time_limit: float | None = None,
    shift: float = 1e-3,
    switch_tol: float = 1e-9,
    settle_tol: float = 1e-9,
    search_tol: float = 1e-5,
    inner_max: int = 40,
    floor: float = 1e-10,
    pure_steps: int = 12,
) -> SpectralResult:
    """Minimize the spectral radius of ``P^1_u`` over policies (rows chosen independently).

    Howard-type spectral policy iteration. For the current policy u, shifted inverse iteration
    ``y <- (s I - P_u)^{-1} (y + eps)`` (``s`` above ``rho(P_u)``, ``max y = 1``) keeps
    ``y > 0`` and gives the Collatz-Wielandt upper bound ``U = max_j (P_u y)_j / y_j >=
    rho(P_u)``. Once y has settled, every box switches to the control minimizing
    ``(P^1_a y)_j`` where that is smaller by more than ``switch_tol U max(y_j, 1e-3)``; the new
    policy still has ``P_u' y <= U y``, so the upper bound never increases (it is proved for the
    policy it belongs to). For the lower bound ``pure_steps`` inverse-iteration steps without
    the floor from y give a vector whose thresholded copies are tested with
    :func:`farkas_lower_bound`.
    At a fixed point, y is the Perron vector of an optimal policy and the bounds meet.

    Parameters
    ----------
    mdp
        Restricted data; every box must be able to reach the target (see
        :func:`unreachable_boxes`), else the minimal spectral radius is one.
    tol
        Stop when ``upper <= (1 + tol) lower``.
    max_iter
        Inverse-iteration steps in total.
    start
        First policy (default: the policy search of the module docstring, its vector and its
        Collatz-Wielandt bound; :func:`reach_policy` where the search's products vanish).
    decide_gamma
        Stop as soon as ``decide_gamma * upper < 1`` (feasible) or ``decide_gamma * lower >= 1``
        (infeasible) is proved.
    time_limit
        Seconds.
    shift
        Relative gap of the shift ``s`` above the current upper bound (refined when stalling).
    switch_tol
        Relative gain a switch needs.
    settle_tol
        y has settled when ``max |y_new - y| <= settle_tol``.
    search_tol
        The same while the policy still changes: a rough Perron vector is enough to improve
        the policy, so the solves of a full settling (and of the lower bound) are spent only
        once it is stable (at 70 x 70 boxes of the paper's pendulum this cut the LU
        factorizations of gamma_max from 35 to the ones listed in benchmarks/README.md).
    inner_max
        Inverse-iteration steps per policy before an improvement step regardless.
    floor
        ``eps`` above: keeps the ratios of boxes outside the Perron support meaningful.
    pure_steps
        Inverse-iteration steps without the floor before each lower bound (they wash the
        floor's bias out of the boxes where the Perron vector is small).
    """
    t0 = time.perf_counter()
    max_iter = check_max_iter(max_iter)
    if decide_gamma is not None:
        decide_gamma = check_gamma(decide_gamma, "decide_gamma")
    n = mdp.n
    reach = reach_policy(mdp)
    if reach is None:
        raise InputError("mdp", "unreachable boxes", "Some box cannot reach the target: the "
                         "minimal spectral radius is one (see unreachable_boxes).")
    s = 1.0 + shift  # rho(P_u) <= 1 for every substochastic P_u
    y = np.ones(n)
    best_upper, best_lower = float("inf"), 0.0
    found = None
    if start is None:
        found = _search(mdp, floor, None if time_limit is None else t0 + 0.5 * time_limit)
    if found is not None:
        u, best_x, y, best_upper = found
        s = min(best_upper, 1.0) * (1.0 + shift)  # above rho(P_u): a Collatz-Wielandt bound
    else:
        u = reach if start is None else np.asarray(start, dtype=np.int64).copy()
        best_x = y.copy()
    cols = np.arange(n)
    best_u, best_w = u.copy(), np.zeros(n)
    history: list[tuple[float, float]] = []
    changes = 0
    it = 0
    decided, message, converged = Decision.UNKNOWN, "", False
    hit_limit = False
    Pu = mdp.closed_loop(u)
    lu = None
    inner = 0
    stalls = 0
    searched = False  # policy search (loose settling) done
    while it < max_iter:
        if time_limit is not None and time.perf_counter() - t0 > time_limit:
            message = "time limit reached"
            hit_limit = True
            break
        if lu is None:
            try:
                lu = _Shifted(Pu, s, s / min(best_upper, 1.0) - 1.0)
                if not lu.krylov:
                    lu.solve(y + floor)  # factorize now, so a singular shift is caught here
            except RuntimeError:  # s hit an eigenvalue exactly
                s = s * (1.0 + 10 * shift)
                continue
        with np.errstate(all="ignore"):
            z = lu.solve(y + floor)
        it += 1
        inner += 1
        if not (np.all(np.isfinite(z)) and z.min() > 0):
            # s is not above rho(P_u) numerically: move it up, restart from a positive vector
            s = s * (1.0 + 10 * shift) if s >= 1.0 else min(1.0 + shift, s * (1.0 + 100 * shift))
            lu = None
            y = np.ones(n)
            continue
        z = z / z.max()
        change = float(np.max(np.abs(z - y)))
        y = z
        upper = float(np.max((Pu @ y) / y))
        if upper < best_upper:
            best_upper, best_u, best_x = upper, u.copy(), y.copy()
        if decide_gamma is not None and decide_gamma * best_upper < 1.0:
            decided = Decision.FEASIBLE
            break
        if s > upper * (1.0 + 10 * shift) and lu.uses >= MIN_SOLVES_PER_SHIFT:
            s = upper * (1.0 + shift)  # the shift lags behind the bound: move it closer
            lu = None
        if change > (settle_tol if searched else search_tol) and inner < inner_max:
            continue
        # y has settled: policy improvement on it first (a rough Perron vector is enough to
        # improve the policy; the lower bound is only worth its solves at a stable policy)
        Q = mdp.products(y)
        best = np.argmin(Q, axis=0)
        gain = Q[u, cols] - Q[best, cols]
        switch = gain > switch_tol * upper * np.maximum(y, 1e-3)
        inner = 0
        if switch.any():
            changes += 1
            u = np.where(switch, best, u).astype(np.int64)
            Pu = mdp.closed_loop(u)
            s = upper * (1.0 + shift)  # rho(P_u_new) <= upper (Collatz-Wielandt with y)
            lu = None
            continue
        if not searched:  # the policy is stable at the search tolerance: settle y fully
            searched = True
            continue
        # lower bound from a few pure inverse-iteration steps
        if lu is None:
            lu = _Shifted(Pu, s, s / upper - 1.0)
        v = y
        with np.errstate(all="ignore"):
            for _ in range(pure_steps):
                # entries below rounding (~1e-16 max) may come out negative: clip them
                v2 = np.clip(lu.solve(v), 0.0, None)
                if not (np.all(np.isfinite(v2)) and v2.max() > 0):
                    break
                v = v2 / v2.max()
        lower, w = polished_lower_bound(mdp, v, goal=best_upper / (1.0 + tol))
        if lower > best_lower:
            best_lower, best_w = lower, w
        history.append((best_lower, best_upper))
        if decide_gamma is not None and decide_gamma * best_lower >= 1.0:
            decided = Decision.INFEASIBLE
            break
        if best_upper <= (1.0 + tol) * best_lower:
            converged = True
            break
        # no improvement: sharpen the eigenvector (closer shift, tighter settling)
        stalls += 1
        shift = max(shift / 10.0, 1e-10)
        settle_tol = max(settle_tol / 100.0, 1e-15)
        s = upper * (1.0 + shift)
        lu = None
        if stalls > 8:
            message = "no further improvement: the bounds are limited by rounding"
            break
    if not converged and decided is Decision.UNKNOWN and not message:
        message = f"iteration limit ({max_iter}) reached"
    return SpectralResult(best_lower, best_upper, best_u, best_x, best_w, it, changes, converged,
                          decided, message, hit_limit, history)
