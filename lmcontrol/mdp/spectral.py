"""The smallest spectral radius over policies, ``rho* = min_u rho(P^1_u)``, with proofs.

The measure LP is feasible at gamma exactly when some policy makes ``gamma P^1_u`` transient,
i.e. ``gamma < 1 / rho*`` (rows are chosen independently, so one policy attains the minimum).
:func:`min_spectral_radius` brackets ``rho*`` by the selective greedy method for the Perron
eigenvalue over a product family: the upper end is proved by a policy and a positive vector
(Collatz-Wielandt), the lower end by a nonnegative vector w with ``P^1_a w >= lower w`` for
every control (the Farkas vector of :mod:`lmcontrol.mdp.farkas`).

The first policy comes from a cheap *policy search*, the nonlinear power method ``y <- min_a
P^1_a (y + eps)`` (one compiled Bellman sweep each, no solve). On large models (from
:data:`POWER_MIN` boxes) the same iteration without the floor goes on while its own bracket
closes (:func:`_power_phase`): where the optimal closed loop has a spectral gap (the paper's
Case 2) that bracket is the answer, with no factorization. Each greedy step then costs an
Arnoldi estimate and one or two sparse LU factorizations of ``s I - P_u``, which for ``s >
rho(P_u)`` is a nonsingular M-matrix: its LU exists with positive pivots in every symmetric
ordering (and is stable), so it is factorized without pivoting and the fill-reducing ordering
is kept. ``benchmarks/bench_gamma.py`` measures it; ``benchmarks/README.md`` compares it with
the Howard-type iteration it replaced, which did not converge at 150 x 150.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import InputError
from ..validation import check_gamma, check_max_iter
from .farkas import farkas_lower_bound, thresholded
from .graph import reach_policy
from .linsolve import ShiftedSystem
from .restricted import RestrictedMDP


def _late(deadline: float | None) -> bool:
    """Whether the clock is past ``deadline`` (never, for None): the one clock test of the
    module's searches and limits."""
    return deadline is not None and time.perf_counter() > deadline


#: Sweeps of the policy search at most, and how many consecutive sweeps its greedy policy must
#: stay unchanged before the greedy method takes it over.
SEARCH_SWEEPS = 400
SEARCH_STABLE = 40


def _search(mdp: RestrictedMDP, floor: float, deadline: float | None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The policy search: ``y <- min_a P^1_a (y + floor)``, normalized to ``max y = 1``.

    Returns ``(u, x, y)``: the greedy policy u of the last sweep, the positive vector ``x =
    y_prev + floor`` it is greedy for (``P_u x = min_a P^1_a x``), and the next iterate y;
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
        if same >= SEARCH_STABLE or _late(deadline):
            break
    return u, x, y


#: Restricted boxes from which the min-power iteration goes on after the policy search, before
#: any factorization, while its bracket closes (:func:`_power_phase`). The LU of ``s I - P_u``
#: fills in much faster than n grows where the closed loop is one big strongly connected class
#: (Case 2's erasure: 84 % of the boxes at 150 x 150; 11 M nonzeros in the LU at 150 x 150, 26 M
#: at 200 x 200, 3 s and 30 s a factorization), while a sweep costs the stacked nonzeros; below
#: this size an LU is cheap and the greedy method's documented cost stands.
POWER_MIN = 10_000
#: Sweeps of the power phase at most, sweeps between two checks of its bracket, and the factor
#: by which the bracket's relative width must shrink from one check to the next for it to go on.
POWER_SWEEPS = 3000
POWER_CHECK = 50
POWER_SHRINK = 0.5
#: Relative width of the bracket the power phase aims at (at most a tenth of the tolerance):
#: far below any tolerance, so that its bracket matches the greedy method's, whose Perron
#: bound is exact to rounding, and the remaining sweeps cost little (the width shrinks by a
#: factor of at least 1 / POWER_SHRINK every POWER_CHECK sweeps).
POWER_WIDTH = 1e-12


class _PowerBracket(NamedTuple):
    """The power phase's bracket on one iterate y: ``P_u y <= upper y`` (where y > 0) and
    ``T y >= lower y``."""

    upper: float
    u: np.ndarray
    lower: float
    y: np.ndarray
    sweeps: int


def _power_phase(mdp: RestrictedMDP, y: np.ndarray, tol: float, deadline: float | None
                 ) -> _PowerBracket | None:
    """The min-power iteration ``y <- T y / max(T y)`` (``T y = min_a P^1_a y``, no floor)
    from the search's last iterate, checked every :data:`POWER_CHECK` sweeps: with u the greedy
    policy of y, ``P_u y = T y``, so ``upper = max_j (T y)_j / y_j`` bounds ``rho(P_u)`` from
    above where ``y > 0`` (Collatz-Wielandt) and ``lower = min_{y_j > 0} (T y)_j / y_j`` bounds
    rho* from below (:func:`farkas_lower_bound`). Where the optimal closed loop has a spectral
    gap the bracket closes like ``(|lambda_2| / rho)^k`` (Case 2 at 150 x 150 and 200 x 200:
    0.94 to 0.97 a sweep; from ``y = 1`` a width of 1e-7 after ~400 sweeps, 1e-13 after ~800)
    with no factorization. Stops at
    ``upper <= (1 + tol) lower``, when the width shrank by less than :data:`POWER_SHRINK`
    since the last check (a small gap, or zeros in y: the greedy method's case), after
    :data:`POWER_SWEEPS` sweeps or at the deadline. Returns the last checked bracket (None
    before the first check)."""
    got: _PowerBracket | None = None
    width_prev = np.inf
    for k in range(1, POWER_SWEEPS + 1):
        u, Ty = mdp.min_products(y)
        top = float(Ty.max())
        if not (np.isfinite(top) and top > 0):
            break
        if k % POWER_CHECK == 0:
            with np.errstate(all="ignore"):
                upper = float(np.max(Ty / y)) if y.min() > 0 else np.inf
            lower = farkas_lower_bound(mdp, y, Ty)
            got = _PowerBracket(upper, u, lower, y, k)
            width = upper / lower - 1.0 if lower > 0 and np.isfinite(upper) else np.inf
            if (width <= tol or not width < POWER_SHRINK * width_prev
                    or _late(deadline)):
                break
            width_prev = width
        y = Ty / top
    return got

__all__ = ["Decision", "SpectralResult", "SpectralOptions", "min_spectral_radius",
           "best_lower_bound", "polished_lower_bound", "pruned_lower_bound", "perron_bound"]



class Decision(StrEnum):
    """Whether some policy makes ``gamma P^1_u`` transient at a given gamma."""

    FEASIBLE = "feasible"  # proved by a policy (Collatz-Wielandt bound below one)
    INFEASIBLE = "infeasible"  # proved by a Farkas vector
    UNKNOWN = "unknown"  # not decided within the limits


def best_lower_bound(mdp: RestrictedMDP, y: np.ndarray) -> tuple[float, np.ndarray]:
    """Best Farkas lower bound over thresholded copies of ``y`` (drops small entries)."""
    best, best_w = 0.0, y
    for w in thresholded(y):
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
    top = float(v.max())  # n >= 1: a target never covers the domain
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


@dataclass(frozen=True)
class SpectralResult:
    """Bracket on ``rho* = min_u rho(P^1_u)`` from spectral policy iteration.

    ``upper`` is proved by ``policy`` and ``x`` (a positive vector with ``P_u x <= upper x``),
    ``lower`` by the Farkas vector ``w`` (``P^1_a w >= lower w`` for every a). The greedy
    method computes a lower end only at a fixed point of its policy: after a policy or time
    limit ``lower`` is 0 and ``w`` is zero.
    """

    lower: float
    upper: float
    policy: np.ndarray
    x: np.ndarray
    w: np.ndarray
    iterations: int
    policy_changes: int
    converged: bool
    decided: Decision  # UNKNOWN outside decision mode (``decide_gamma``)
    message: str
    hit_time_limit: bool


@dataclass(frozen=True)
class SpectralOptions:
    """The knobs of the greedy method (:func:`min_spectral_radius`).

    Attributes
    ----------
    floor
        ``eps`` of the policy search ``y <- min_a P^1_a (y + eps)``: keeps the ratios of boxes
        outside the Perron support meaningful.
    switch_tol
        Relative margin by which a control must beat the current one on a box before the
        greedy method switches there (the *selective* rule; products carry relative errors
        ~1e-15).
    coarse
        Relative accuracy of the bound U against ``rho(P_u)`` while the policy still changes
        (an improvement step needs only a positive x with a good bound, not the Perron vector
        to the last digit); once the policy is stable at it, the accuracy is ``min(1e-9, tol
        / 10)``.
    """

    floor: float = 1e-10
    switch_tol: float = 1e-12
    coarse: float = 1e-6


def min_spectral_radius(
    mdp: RestrictedMDP,
    *,
    tol: float = 1e-7,
    max_iter: int = 2000,
    start: np.ndarray | None = None,
    decide_gamma: float | None = None,
    time_limit: float | None = None,
    options: SpectralOptions | None = None,
) -> SpectralResult:
    """Minimize the spectral radius of ``P^1_u`` over policies (rows chosen independently).

    The greedy method for the Perron eigenvalue over a product family (Cvetkovic and
    Protasov, "The greedy strategy for optimizing the Perron eigenvalue", Math. Programming
    2020), in its *selective* form: for the current policy u an accurate positive vector x with
    ``P_u x <= U x`` (U within a hair of ``rho(P_u)``, see :func:`perron_bound`), then every
    box switches to the control minimizing ``(P^1_a x)_j`` where that is smaller *by a
    relative margin* (``options.switch_tol``), and only there (the plain greedy method cycles
    on sparse families). ``P_u' x <= P_u x <= U x`` proves ``rho(P_u') <= U``: the upper bound
    never increases, and at a fixed point x is (up to the floor) the Perron vector of ``T x =
    min_a P^1_a x``; the lower bound then comes from one pure inverse-iteration step on x and
    :func:`pruned_lower_bound` (:func:`polished_lower_bound` where pruning falls short). It
    converges in a handful of Perron computations. From :data:`POWER_MIN` boxes on, outside
    decision mode and without ``start``, the power phase (:func:`_power_phase`) runs first and
    its bracket is returned where it reaches ``tol`` (``iterations == 0``: no Perron
    computation, no factorization).

    Parameters
    ----------
    mdp
        Restricted data; every box must be able to reach the target (see
        :func:`unreachable_boxes`), else the minimal spectral radius is one.
    tol
        Stop when ``upper <= (1 + tol) lower``.
    max_iter
        Policies evaluated at most (also at most :data:`GREEDY_POLICIES`).
    start
        First policy (default: the policy search of the module docstring, its vector and its
        Collatz-Wielandt bound; :func:`reach_policy` where the search's products vanish).
    decide_gamma
        Stop as soon as ``decide_gamma * upper < 1`` (feasible) or ``decide_gamma * lower >= 1``
        (infeasible) is proved.
    time_limit
        Seconds.
    options
        :class:`SpectralOptions` (default ``SpectralOptions()``).
    """
    t0 = time.perf_counter()
    max_iter = check_max_iter(max_iter)
    if decide_gamma is not None:
        decide_gamma = check_gamma(decide_gamma, "decide_gamma")
    opts = SpectralOptions() if options is None else options
    if not isinstance(opts, SpectralOptions):
        raise InputError("options", opts, "Pass an lmcontrol.mdp.spectral.SpectralOptions.")
    return _greedy(mdp, _Limits(tol, max_iter, decide_gamma, time_limit, t0), start, opts)


class _Limits(NamedTuple):
    """What one run of :func:`min_spectral_radius` is asked for."""

    tol: float
    max_iter: int
    decide_gamma: float | None
    time_limit: float | None
    t0: float

    def out_of_time(self) -> bool:
        return _late(None if self.time_limit is None else self.t0 + self.time_limit)


#: Policies the greedy method evaluates at most (it converges in a handful: each step is a
#: Newton-type step on the Perron eigenvalue).
GREEDY_POLICIES = 100
#: Restarts of the Arnoldi estimate at most: where it needs more (eigenvalues crowding
#: around the Perron one), the bisection of :func:`perron_bound` is cheaper.
ARNOLDI_RESTARTS = 30
#: Dimension up to which the Perron eigenvalue estimate is computed densely.
DENSE_MAX = 400
#: The floor of the greedy inverse iteration, relative to ``max x``: keeps x positive on boxes
#: outside the Perron support, whose ratios then stay below the shift.
GREEDY_FLOOR = 1e-12


def _perron_estimate(Pu: sp.csr_matrix, sigma: float, v0: np.ndarray, rel: float
                     ) -> float | None:
    """An estimate of ``rho(P_u)`` from shift-invert Arnoldi at ``sigma``, a bound on
    ``rho(P_u)`` (dense eigenvalues for small n); None where it fails.

    The estimate is the largest modulus among the eigenvalues returned: every eigenvalue has
    modulus at most ``rho(P_u)``, and ``rho(P_u)`` is one of them (Perron-Frobenius), the one
    nearest to ``sigma``. Only an estimate: ARPACK's residuals say little for these non-normal
    matrices, so :func:`perron_bound` proves what it uses."""
    n = Pu.shape[0]
    if n <= DENSE_MAX:
        return float(np.max(np.abs(np.linalg.eigvals(Pu.toarray()))))  # n >= 1
    try:
        system = ShiftedSystem(Pu, sigma, 0.0)  # rel_shift 0: the LU, exact solves for ARPACK
        op = spla.LinearOperator((n, n), matvec=lambda b: -system.solve(b), dtype=float)
        vals = spla.eigs(Pu, k=2, sigma=sigma, OPinv=op, v0=v0, tol=max(rel, 1e-14),
                         ncv=20, maxiter=ARNOLDI_RESTARTS,  # n > DENSE_MAX
                         return_eigenvectors=False)
    except spla.ArpackNoConvergence as e:
        vals = e.eigenvalues
    except (RuntimeError, ValueError):  # sigma hit an eigenvalue; a failed factorization
        return None
    return float(np.max(np.abs(vals))) if vals.size else None


def perron_bound(Pu: sp.csr_matrix, sigma: float, y0: np.ndarray, rel: float,
                 confirm: bool = True) -> tuple[float, np.ndarray, ShiftedSystem] | None:
    """A positive x with ``P_u x <= U x`` and U within about ``rel`` of ``rho(P_u)``.

    ``sigma`` is a known upper bound on ``rho(P_u)`` (a Collatz-Wielandt bound). Each try
    solves ``z = (s I - P_u)^{-1} (x + floor)`` (three inverse-iteration steps, by a sparse LU:
    no Krylov, since the LU of this M-matrix gives the small entries of x with small
    *relative* errors, which both bounds need). A positive z proves ``s > rho(P_u)``, a
    nonpositive one ``s <= rho(P_u)`` (for ``b > 0``, ``(s I - P) z = b`` has a positive
    solution exactly when ``s > rho(P)``), so the shifts bisect a bracket on ``rho(P_u)``; the
    first shift is just above the Arnoldi estimate (:func:`_perron_estimate`), the second just
    below it, and two tries suffice where the estimate is good. The bound returned is the
    least ``U = max_j (P_u x)_j / x_j`` of the positive x found, with that x: a Collatz-
    Wielandt bound whatever the tries decided. ``confirm=False`` stops at the first positive
    x (its U is as tight as the estimate; the greedy method's improvement steps need no more).
    Returns ``(U, x, system)`` or None.
    """
    est = _perron_estimate(Pu, sigma, y0, 0.1 * rel)
    est = sigma if est is None else min(est, sigma)  # (finite: a dense or real ARPACK value)
    lo, hi, step = 0.0, float("inf"), 2.0 * rel
    s = est * (1.0 + rel)
    best: tuple[float, np.ndarray, ShiftedSystem] | None = None
    for _ in range(PERRON_TRIES):
        got = _inverse_steps(Pu, s, best[1] if best is not None else y0)
        if got is not None:
            system, x = got
            with np.errstate(all="ignore"):
                U = float(np.max((Pu @ x) / x))
            if best is None or U <= best[0]:
                best = (U, x, system)
            hi = min(s, U)
        else:
            lo = s
        if best is not None and (not confirm or hi <= lo * (1.0 + 3.0 * rel)):
            break
        if hi == float("inf"):  # not above rho yet: sigma (1 + rel) is, up to rounding
            s = max(sigma, lo) * (1.0 + rel) * (1.0 + 1e-15)
        elif lo == 0.0:  # just below the estimate first, then in steps of 10 %
            s, step = hi * (1.0 - step), 0.1
        else:
            s = float(np.sqrt(lo * hi))
    return best


#: Shifts :func:`perron_bound` tries at most (a bisection to 1e-9 from a 10 % bracket takes
#: ~25; a good Arnoldi estimate two).
PERRON_TRIES = 60


def _inverse_steps(Pu: sp.csr_matrix, s: float, x: np.ndarray
                   ) -> tuple[ShiftedSystem, np.ndarray] | None:
    """Three steps ``x <- (s I - P_u)^{-1} (x + floor)`` (normalized); None where one is not
    finite and positive (then ``s <= rho(P_u)``, up to rounding) or s is an eigenvalue."""
    x = np.asarray(x, dtype=float)
    try:
        system = ShiftedSystem(Pu, s, 0.0)
        with np.errstate(all="ignore"):
            for _ in range(3):
                z = system.solve(x + GREEDY_FLOOR * x.max())
                if not (np.all(np.isfinite(z)) and z.min() > 0):
                    return None
                x = z / z.max()
    except RuntimeError:  # s is an eigenvalue of P_u
        return None
    return system, x


def pruned_lower_bound(mdp: RestrictedMDP, v: np.ndarray, target: float,
                       rounds: int = 500) -> tuple[float, np.ndarray]:
    """A Farkas lower bound from v by pruning: the boxes whose ratio ``(T w)_j / w_j`` (with
    ``T w = min_a P^1_a w``) lies below ``target`` are set to zero, until none does.

    Dropping a box only lowers the others' ratios, so the loop ends at the largest support on
    which v proves ``target`` (or at an empty one). Boxes that cannot reach the Perron support
    of the optimal closed loop carry ratios of smaller classes; a vector close to the Perron
    vector of T, accurate in its small entries, loses nothing else. Returns
    ``(farkas_lower_bound(w), w)``; ``(0, v)`` where nothing is left.
    """
    w = np.maximum(v, 0.0)
    for _ in range(rounds):
        _, Tw = mdp.min_products(w)
        low = Tw < target * w  # (none where w_j = 0: Tw >= 0)
        if not low.any():
            break
        w = np.where(low, 0.0, w)
    if not w.any():
        return 0.0, v
    return farkas_lower_bound(mdp, w), w


@dataclass
class _Greedy:
    """The state of one greedy run (mutable, private to this module)."""

    u: np.ndarray
    x: np.ndarray
    sigma: float  # a Collatz-Wielandt upper bound on rho(P_u) of the current u
    Pu: sp.csr_matrix  # the closed loop of u, built once per policy
    best_upper: float = float("inf")
    best_u: np.ndarray | None = None
    best_x: np.ndarray | None = None
    system: ShiftedSystem | None = None
    solves: int = 0
    changes: int = 0


def _greedy_start(mdp: RestrictedMDP, start: np.ndarray | None, opts: SpectralOptions,
                  deadline: float | None) -> tuple[_Greedy, np.ndarray | None]:
    """The first policy: the policy search's (or ``start``, or the reach policy), and the
    search's last iterate y (None where there was no search)."""
    reach = reach_policy(mdp)
    if reach is None:
        raise InputError("mdp", "unreachable boxes", "Some box cannot reach the target: the "
                         "minimal spectral radius is one (see unreachable_boxes).")
    found = _search(mdp, opts.floor, deadline) if start is None else None
    if found is not None:
        u, x, y = found
    else:
        u = reach if start is None else np.asarray(start, dtype=np.int64).copy()
        x, y = np.ones(mdp.n), None
    Pu = mdp.closed_loop(u)
    return _Greedy(u=u, x=x, sigma=_upper_bound(Pu, x), Pu=Pu), y


def _upper_bound(Pu: sp.csr_matrix, x: np.ndarray) -> float:
    """A Collatz-Wielandt bound on ``rho(P_u)``: the smaller of ``max_j (P_u x)_j / x_j`` (x
    positive) and the largest row sum (the bound of the ones vector; at most one)."""
    with np.errstate(all="ignore"):
        return min(float(np.max((Pu @ x) / x)), float(Pu.sum(axis=1).max()))


def _greedy_step(mdp: RestrictedMDP, g: _Greedy, rel: float, opts: SpectralOptions
                 ) -> bool | None:
    """Bound the current policy (:func:`perron_bound`) and switch where it pays; True when
    the policy changed, False at a fixed point, None when no bound could be computed."""
    got = perron_bound(g.Pu, g.sigma, g.x, rel, confirm=rel < opts.coarse)
    if got is None:
        return None
    U, x, g.system = got
    g.solves += 1
    g.x = x
    if U < g.best_upper:
        g.best_upper, g.best_u, g.best_x = U, g.u.copy(), x.copy()
    Q = mdp.products(x)
    cols = np.arange(mdp.n)
    best = np.argmin(Q, axis=0)
    switch = Q[best, cols] < Q[g.u, cols] * (1.0 - opts.switch_tol)
    if not switch.any():
        g.sigma = U  # rho(P_u) <= U (perron_bound tries just above it)
        return False
    g.changes += 1
    g.u = np.where(switch, best, g.u).astype(np.int64)
    g.Pu = mdp.closed_loop(g.u)
    g.sigma = _upper_bound(g.Pu, x)  # P_u' x <= P_u x <= U x: at most U, up to rounding
    return True


def _greedy(mdp: RestrictedMDP, lim: _Limits, start: np.ndarray | None,
            opts: SpectralOptions) -> SpectralResult:
    """The selective greedy method (see :func:`min_spectral_radius`), after the power phase
    (:func:`_power_phase`) on large models outside decision mode."""
    deadline = None if lim.time_limit is None else lim.t0 + 0.5 * lim.time_limit
    g, y = _greedy_start(mdp, start, opts, deadline)
    if y is not None and mdp.n >= POWER_MIN and lim.decide_gamma is None:
        pb = _power_phase(mdp, y, min(POWER_WIDTH, 0.1 * lim.tol), deadline)
        if pb is not None and pb.upper <= (1.0 + lim.tol) * pb.lower:
            return SpectralResult(pb.lower, pb.upper, pb.u, pb.y, pb.y, 0, 0, True,
                                  Decision.UNKNOWN, f"closed by {pb.sweeps} min-power sweeps "
                                  "after the search (no factorization)", False)
    fine = min(1e-9, 0.1 * lim.tol)
    rel, message, hit_limit, stable = opts.coarse, "", False, False
    decided = Decision.UNKNOWN
    for _ in range(min(GREEDY_POLICIES, lim.max_iter)):
        if lim.out_of_time():
            message, hit_limit = "time limit reached", True
            break
        changed = _greedy_step(mdp, g, rel, opts)
        if changed is None:
            message = "no Perron bound for the current policy (rounding)"
            break
        if lim.decide_gamma is not None and lim.decide_gamma * g.best_upper < 1.0:
            decided = Decision.FEASIBLE
            break
        if changed is False:
            if rel <= fine:
                stable = True
                break
            rel = fine  # stable at the coarse accuracy: once more, accurately
    else:
        message = f"policy limit ({min(GREEDY_POLICIES, lim.max_iter)}) reached"
    lower, w = 0.0, np.zeros(mdp.n)
    if stable and g.system is not None:
        lower, w = _greedy_lower(mdp, g.system, g, lim.tol)
        if lim.decide_gamma is not None and lim.decide_gamma * lower >= 1.0:
            decided = Decision.INFEASIBLE
    converged = bool(stable and g.best_upper <= (1.0 + lim.tol) * lower)
    if stable and not converged:
        message = "the lower bound stays short of the upper one (rounding)"
    best_u = g.u if g.best_u is None else g.best_u
    best_x = g.x if g.best_x is None else g.best_x
    return SpectralResult(lower, g.best_upper, best_u, best_x, w, g.solves, g.changes,
                          converged, decided, message, hit_limit)


def _greedy_lower(mdp: RestrictedMDP, system: ShiftedSystem, g: _Greedy, tol: float
                  ) -> tuple[float, np.ndarray]:
    """The lower bound at the greedy fixed point: one pure inverse-iteration step on x (no
    floor: the floor's bias leaves the boxes outside the Perron support), then pruning to
    ``upper / (1 + tol / 2)``; the polished bound where pruning falls short."""
    v = system.solve(g.x)  # > 0: the LU of an M-matrix, b = x > 0 (see ShiftedSystem)
    target = g.best_upper / (1.0 + 0.5 * tol)
    lower, w = pruned_lower_bound(mdp, v, target)
    if lower < target:
        polished, pw = polished_lower_bound(mdp, v, goal=target)
        if polished > lower:
            lower, w = polished, pw
    return lower, w
