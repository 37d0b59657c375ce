"""Dynamic-programming helpers shared by ``"pi"``, ``"vi"``, :func:`lmcontrol.gamma_max` and
:func:`lmcontrol.certify_policy`.

Everything here works on the *restricted* data of :meth:`lmcontrol.TransferModel.restricted`
(the paper's P^1_a on the non-target boxes), sparse throughout, without Python loops over boxes.

Notation: ``n`` restricted boxes, ``M`` controls, a policy ``u`` is an ``(n,)`` array of control
indices and ``P_u`` its closed loop (row j of ``P1[u[j]]``). With gamma > 1 the Bellman operator
``T V = min_a (G^a + gamma P^1_a V)`` is *not* a contraction: a policy is only meaningful when
``gamma P_u`` is transient (spectral radius below one). Two facts are used throughout, both
Collatz-Wielandt bounds for a nonnegative matrix A:

* if ``x > 0`` (strictly) and ``A x <= r x`` then ``rho(A) <= r`` (a *proof* of transience
  when ``r < 1``; for ``A = gamma P_u'`` and ``x = mu`` solving ``(I - A) mu = m > 0`` it
  is the test of :func:`evaluate`);
* if ``w >= 0``, ``w != 0`` and ``P^1_a w >= r w`` for *every* control a, then every policy
  has ``rho(P_u) >= r``; at ``gamma >= 1/r`` such a w is a Farkas certificate that the primal
  (Lyapunov-measure) LP is infeasible: any feasible theta would give
  ``0 < m'w = sum_a theta_a' (I - gamma P^1_a) w <= 0``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import breadth_first_order

from ..errors import InputError
from ..transfer import TransferModel

__all__ = [
    "DPData",
    "Evaluation",
    "SpectralResult",
    "ABSORB_TOL",
    "greedy",
    "evaluate",
    "theta_from_policy",
    "unreachable_boxes",
    "reach_policy",
    "nilpotent_policy",
    "farkas_lower_bound",
    "min_spectral_radius",
    "restricted_policy",
    "VIResult",
    "value_iteration",
    "Feasibility",
    "find_transient_policy",
    "unreachable_message",
]

#: A row of P^1_a that sums below ``1 - ABSORB_TOL`` loses mass to the target (or out of the
#: domain); such a box can leave the restricted chain in one step.
ABSORB_TOL = 1e-9


@dataclass
class DPData:
    """Restricted data in the layout the DP routines need.

    Attributes
    ----------
    P1, G1, m1
        As returned by :meth:`lmcontrol.TransferModel.restricted`.
    stacked
        ``(M n, n)`` CSR: row ``a n + j`` is row j of ``P1[a]`` (one product gives every
        ``P^1_a V``, and fancy row indexing gives any closed loop).
    """

    P1: list[sp.csr_matrix]
    G1: np.ndarray
    m1: np.ndarray
    stacked: sp.csr_matrix = field(repr=False)

    @classmethod
    def from_arrays(cls, P1: list[Any], G1: np.ndarray, m1: np.ndarray) -> DPData:
        """Build from restricted ``P1`` (list of n x n), ``G1`` (M, n) and ``m1`` (n,)."""
        P1 = [sp.csr_matrix(Pa, dtype=float) for Pa in P1]
        stacked = sp.vstack(P1, format="csr")
        return cls(P1, np.asarray(G1, dtype=float), np.asarray(m1, dtype=float), stacked)

    @classmethod
    def from_model(cls, model: TransferModel) -> DPData:
        """Build from a :class:`~lmcontrol.TransferModel` (its restricted data)."""
        if not isinstance(model, TransferModel):
            raise InputError("model", type(model).__name__, "Pass an lmcontrol.TransferModel.")
        return cls.from_arrays(*model.restricted())

    @property
    def n(self) -> int:
        """Number of restricted (non-target) boxes."""
        return self.P1[0].shape[0]

    @property
    def M(self) -> int:
        """Number of controls."""
        return len(self.P1)

    def rows(self, u: np.ndarray) -> np.ndarray:
        """Row indices of ``stacked`` that make up the closed loop of ``u``."""
        return np.asarray(u, dtype=np.int64) * self.n + np.arange(self.n)

    def closed_loop(self, u: np.ndarray) -> sp.csr_matrix:
        """``P_u``: row j of ``P1[u[j]]`` for every box j."""
        return self.stacked[self.rows(u)]

    def cost(self, u: np.ndarray) -> np.ndarray:
        """``G_u``: ``G1[u[j], j]``."""
        return self.G1[np.asarray(u, dtype=np.int64), np.arange(self.n)]

    def products(self, x: np.ndarray) -> np.ndarray:
        """``(M, n)`` array of ``P^1_a x`` for every control a."""
        return (self.stacked @ x).reshape(self.M, self.n)

    def q_values(self, V: np.ndarray, gamma: float) -> np.ndarray:
        """``(M, n)`` Bellman values ``G^a + gamma P^1_a V``."""
        return self.G1 + gamma * self.products(V)

    def row_deficit(self) -> np.ndarray:
        """``(M, n)``: ``1 - sum_k P^1_a[j, k]``, the mass leaving the chain in one step."""
        sums = np.asarray(self.stacked.sum(axis=1)).ravel().reshape(self.M, self.n)
        return 1.0 - sums


def restricted_policy(model: TransferModel, policy: Any, argument: str = "policy") -> np.ndarray:
    """Turn a full ``(N,)`` policy (-1 on target boxes) or a restricted ``(n,)`` one into
    restricted control indices, validating it.

    Raises
    ------
    InputError
        On a wrong length, non-integers, or indices outside ``0..M-1`` on non-target boxes.
    """
    try:
        arr = np.asarray(policy)
    except Exception:  # pragma: no cover - numpy accepts nearly anything
        raise InputError(argument, policy, "Give an integer array of control indices.") from None
    N, M = model.n_boxes, model.n_controls
    keep = model.nontarget
    if arr.ndim != 1 or arr.size not in (N, keep.size):
        raise InputError(argument, arr, f"Give a policy of length N = {N} (control index per "
                         f"box, -1 on target boxes) or of length n = {keep.size} (non-target "
                         "boxes only).", problem="wrong length")
    try:
        as_float = arr.astype(float)
    except (TypeError, ValueError):
        raise InputError(argument, arr, "Policy entries must be integers (control "
                         "indices).") from None
    if arr.size and not (np.all(np.isfinite(as_float))
                         and np.all(as_float == np.round(as_float))):
        raise InputError(argument, arr, "Policy entries must be finite integers (control "
                         "indices).")
    arr = as_float.astype(np.int64)
    u = arr[keep] if arr.size == N and N != keep.size else arr
    if u.size and (u.min() < 0 or u.max() >= M):
        bad = int(np.nonzero((u < 0) | (u >= M))[0][0])
        raise InputError(argument, int(u[bad]), f"Every non-target box needs a control index in "
                         f"0..{M - 1} (box {int(keep[bad])} has {int(u[bad])}).",
                         problem="control index out of range")
    return u


# ---------------------------------------------------------------------------------- policies
def greedy(Q: np.ndarray, current: np.ndarray | None = None, rel_eps: float = 0.0) -> np.ndarray:
    """Greedy policy ``argmin_a Q[a, j]`` with ties to the smallest index.

    Parameters
    ----------
    Q
        ``(M, n)`` values.
    current
        If given, box j keeps ``current[j]`` unless another control is better by more than
        ``rel_eps * (1 + |Q_min|)`` (Howard's rule; prevents cycling on numerical ties).
    rel_eps
        Relative improvement threshold.
    """
    best = np.argmin(Q, axis=0)
    if current is None:
        return best.astype(np.int64)
    n = Q.shape[1]
    qmin = Q[best, np.arange(n)]
    qcur = Q[current, np.arange(n)]
    keep = qcur <= qmin + rel_eps * (1.0 + np.abs(qmin))
    return np.where(keep, current, best).astype(np.int64)


@dataclass
class Evaluation:
    """Exact evaluation of one policy at one gamma.

    Attributes
    ----------
    V
        ``(I - gamma P_u)^{-1} G_u`` (NaN where singular).
    mu
        ``(I - gamma P_u')^{-1} m``, the closed-loop Lyapunov measure.
    transient
        ``mu > 0`` and the Collatz-Wielandt bound ``max_j (gamma P_u' mu)_j / mu_j < 1``:
        a proof that ``rho(gamma P_u) < 1``.
    rho_bound
        That bound (inf when mu is not positive).
    """

    policy: np.ndarray
    gamma: float
    V: np.ndarray
    mu: np.ndarray
    transient: bool
    rho_bound: float
    message: str = ""


def evaluate(data: DPData, u: np.ndarray, gamma: float, refine: int = 1) -> Evaluation:
    """Solve ``V = G_u + gamma P_u V`` and ``mu = m + gamma P_u' mu`` with one sparse LU.

    ``refine`` steps of iterative refinement follow (they matter close to gamma_max, where
    ``I - gamma P_u`` is ill-conditioned). The answer is only meaningful when ``transient`` is
    True (checked, never assumed).
    """
    n = data.n
    u = np.asarray(u, dtype=np.int64)
    B = gamma * data.closed_loop(u)
    A = (sp.identity(n, format="csr") - B).tocsc()
    nan = np.full(n, np.nan)
    try:
        with np.errstate(all="ignore"):
            lu = spla.splu(A)
            g = data.cost(u)
            V = lu.solve(g)
            mu = lu.solve(data.m1, trans="T")
            for _ in range(refine):  # iterative refinement: near gamma_max A is ill-conditioned
                V = V + lu.solve(g - A @ V)
                mu = mu + lu.solve(data.m1 - A.T @ mu, trans="T")
    except RuntimeError as e:  # exactly singular: gamma P_u has eigenvalue one
        return Evaluation(u, gamma, nan, nan.copy(), False, float("inf"),
                          f"I - gamma P_u is singular ({e})")
    if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(V))):
        return Evaluation(u, gamma, V, mu, False, float("inf"),
                          "closed-loop solve is not finite (gamma P_u not transient)")
    if mu.min() <= 0:
        return Evaluation(u, gamma, V, mu, False, float("inf"),
                          f"the closed-loop Lyapunov measure has a nonpositive entry "
                          f"(min mu = {mu.min():.3g}): gamma P_u is not transient")
    bound = float(np.max((B.T @ mu) / mu)) if n else 0.0
    ok = bound < 1.0
    return Evaluation(u, gamma, V, mu, ok, bound,
                      "" if ok else f"Collatz-Wielandt bound {bound:.6g} >= 1")


def theta_from_policy(u: np.ndarray, mu: np.ndarray, M: int) -> np.ndarray:
    """``(M, n)`` theta with ``theta[u[j], j] = mu[j]`` and zeros elsewhere."""
    n = mu.size
    theta = np.zeros((M, n))
    theta[np.asarray(u, dtype=np.int64), np.arange(n)] = mu
    return theta


# ------------------------------------------------------------------------------ graph checks
def _union_graph(data: DPData) -> sp.csr_matrix:
    S = abs(data.P1[0])
    for Pa in data.P1[1:]:
        S = S + abs(Pa)
    S = S.tocsr()
    S.eliminate_zeros()
    S.data[:] = 1.0
    return S


def _reverse_bfs(data: DPData) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """BFS from a super node (index n) standing for "left the chain", on the reversed union
    graph. Returns ``(order, predecessors, absorbing, deficit)``."""
    n = data.n
    deficit = data.row_deficit()
    absorbing = (deficit > ABSORB_TOL).any(axis=0)
    S = _union_graph(data)
    src = np.nonzero(absorbing)[0]
    R = sp.csr_matrix((np.ones(S.nnz + src.size),
                       (np.concatenate([S.indices, np.full(src.size, n)]),
                        np.concatenate([np.repeat(np.arange(n), np.diff(S.indptr)), src]))),
                      shape=(n + 1, n + 1))
    order, pred = breadth_first_order(R, n, directed=True, return_predecessors=True)
    return order, pred, absorbing, deficit


def unreachable_boxes(data: DPData) -> np.ndarray:
    """Boolean ``(n,)``: boxes from which no control sequence ever leaves the chain.

    A box is *reachable* when some path in the union of the supports of the P^1_a leads to a
    box whose row (for some control) loses mass to the target. The unreachable boxes form a set
    that every policy keeps with probability one, so ``rho(P_u) = 1`` for every u: the LP is
    infeasible for every gamma >= 1 (and feasible for every gamma < 1).
    """
    order, _, _, _ = _reverse_bfs(data)
    mask = np.ones(data.n + 1, dtype=bool)
    mask[order] = False
    return mask[: data.n]


def reach_policy(data: DPData) -> np.ndarray | None:
    """A policy under which every box reaches the target with positive probability.

    Built by breadth-first search backwards from the boxes that can leave the chain: each box
    takes a control with positive probability of moving one step closer. Its closed loop has
    ``rho(P_u) < 1`` (transient at every gamma <= 1). None when some box cannot reach the target.
    """
    order, pred, absorbing, deficit = _reverse_bfs(data)
    if order.size < data.n + 1:
        return None
    u = np.argmax(deficit > ABSORB_TOL, axis=0).astype(np.int64)
    j = np.nonzero(~absorbing)[0]
    if j.size:
        k = pred[j]
        vals = np.stack([np.asarray(Pa[j, k]).ravel() for Pa in data.P1])  # (M, |j|)
        u[j] = np.argmax(vals > 0, axis=0)
    return u


def nilpotent_policy(data: DPData, max_layers: int | None = None) -> np.ndarray | None:
    """A policy whose closed loop is nilpotent (the target is reached surely in at most n
    steps), or None when none exists.

    Layer 0: boxes with a control whose whole row leaves the chain; layer k: boxes with a
    control whose row only reaches layers < k. Every box layered means ``rho(P_u) = 0`` for the
    layered policy, so every gamma is feasible (gamma_max is infinite). When some box is never
    layered, every policy has a cycle among the unlayered boxes and ``min_u rho(P_u) > 0``.
    """
    n, M = data.n, data.M
    pattern = data.stacked.copy()
    pattern.eliminate_zeros()
    pattern.data[:] = 1.0
    remaining = np.diff(pattern.indptr).astype(np.int64).reshape(M, n)  # successors left
    layered = np.zeros(n, dtype=bool)
    u = np.zeros(n, dtype=np.int64)
    new = (remaining == 0).any(axis=0)
    limit = n + 1 if max_layers is None else max_layers
    for _ in range(limit):
        if not new.any():
            break
        u[new] = np.argmax(remaining[:, new] == 0, axis=0)
        layered |= new
        remaining -= np.rint(pattern @ new.astype(float)).astype(np.int64).reshape(M, n)
        new = (remaining == 0).any(axis=0) & ~layered
    return u if layered.all() else None


# ----------------------------------------------------------------------- spectral radius
def farkas_lower_bound(data: DPData, w: np.ndarray) -> float:
    """``min_{j: w_j > 0} min_a (P^1_a w)_j / w_j``: a lower bound on ``rho(P_u)`` for every
    policy u (valid for any ``w >= 0``, ``w != 0``); 0 when w has no positive entry."""
    pos = w > 0
    if not pos.any():
        return 0.0
    low = data.products(w).min(axis=0)
    return float(np.min(low[pos] / w[pos]))


def _best_lower(data: DPData, y: np.ndarray) -> tuple[float, np.ndarray]:
    """Best Farkas lower bound over thresholded copies of ``y`` (drops small entries)."""
    best, best_w = 0.0, y
    top = float(y.max())
    for thr in (0.0, 1e-14, 1e-12, 1e-10, 1e-8, 1e-6, 1e-4, 1e-3, 1e-2, 1e-1, 0.3):
        w = np.where(y > thr * top, y, 0.0)
        lb = farkas_lower_bound(data, w)
        if lb > best:
            best, best_w = lb, w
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
    decided: str = ""  # "feasible" / "infeasible" in decision mode
    message: str = ""
    history: list[tuple[float, float]] = field(default_factory=list)


def min_spectral_radius(
    data: DPData,
    *,
    tol: float = 1e-7,
    max_iter: int = 2000,
    start: np.ndarray | None = None,
    decide_gamma: float | None = None,
    time_limit: float | None = None,
    shift: float = 1e-3,
    switch_tol: float = 1e-9,
    settle_tol: float = 1e-9,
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
    data
        Restricted data; every box must be able to reach the target (see
        :func:`unreachable_boxes`), else the minimal spectral radius is one.
    tol
        Stop when ``upper <= (1 + tol) lower``.
    max_iter
        Inverse-iteration steps in total.
    start
        First policy (default: :func:`reach_policy`).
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
    inner_max
        Inverse-iteration steps per policy before an improvement step regardless.
    floor
        ``eps`` above: keeps the ratios of boxes outside the Perron support meaningful.
    pure_steps
        Inverse-iteration steps without the floor before each lower bound (they wash the
        floor's bias out of the boxes where the Perron vector is small).
    """
    t0 = time.perf_counter()
    n = data.n
    u = reach_policy(data) if start is None else np.asarray(start, dtype=np.int64).copy()
    if u is None:
        raise InputError("data", "unreachable boxes", "Some box cannot reach the target: the "
                         "minimal spectral radius is one (see unreachable_boxes).")
    cols = np.arange(n)
    s = 1.0 + shift  # rho(P_u) <= 1 for every substochastic P_u
    y = np.ones(n)
    best_upper, best_lower = float("inf"), 0.0
    best_u, best_x, best_w = u.copy(), y.copy(), np.zeros(n)
    history: list[tuple[float, float]] = []
    changes = 0
    it = 0
    decided, message, converged = "", "", False
    Pu = data.closed_loop(u)
    lu = None
    inner = 0
    stalls = 0
    while it < max_iter:
        if time_limit is not None and time.perf_counter() - t0 > time_limit:
            message = "time limit reached"
            break
        if lu is None:
            try:
                lu = spla.splu((s * sp.identity(n, format="csr") - Pu).tocsc())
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
            decided = "feasible"
            break
        if s > upper * (1.0 + 10 * shift):  # the shift lags behind the bound: move it closer
            s = upper * (1.0 + shift)
            lu = None
        if change > settle_tol and inner < inner_max:
            continue
        # y has settled: lower bound from a few pure inverse-iteration steps
        if lu is None:
            lu = spla.splu((s * sp.identity(n, format="csr") - Pu).tocsc())
        v = y
        with np.errstate(all="ignore"):
            for _ in range(pure_steps):
                # entries below rounding (~1e-16 max) may come out negative: clip them
                v2 = np.clip(lu.solve(v), 0.0, None)
                if not (np.all(np.isfinite(v2)) and v2.max() > 0):
                    break
                v = v2 / v2.max()
        lower, w = _best_lower(data, v)
        if lower > best_lower:
            best_lower, best_w = lower, w
        history.append((best_lower, best_upper))
        if decide_gamma is not None and decide_gamma * best_lower >= 1.0:
            decided = "infeasible"
            break
        if best_upper <= (1.0 + tol) * best_lower:
            converged = True
            break
        # policy improvement on the settled vector
        Q = data.products(y)
        best = np.argmin(Q, axis=0)
        gain = Q[u, cols] - Q[best, cols]
        switch = gain > switch_tol * upper * np.maximum(y, 1e-3)
        inner = 0
        if switch.any():
            changes += 1
            u = np.where(switch, best, u).astype(np.int64)
            Pu = data.closed_loop(u)
            s = upper * (1.0 + shift)  # rho(P_u_new) <= upper (Collatz-Wielandt with y)
            lu = None
            continue
        # no improvement: sharpen the eigenvector (closer shift, tighter settling)
        stalls += 1
        shift = max(shift / 10.0, 1e-10)
        settle_tol = max(settle_tol / 100.0, 1e-15)
        s = upper * (1.0 + shift)
        lu = None
        if stalls > 8:
            message = "no further improvement: the bounds are limited by rounding"
            break
    if not converged and not decided and not message:
        message = f"iteration limit ({max_iter}) reached"
    return SpectralResult(best_lower, best_upper, best_u, best_x, best_w, it, changes, converged,
                          decided, message, history)


# ------------------------------------------------------------------- value iteration
@dataclass
class VIResult:
    """Outcome of :func:`value_iteration`.

    ``status`` is ``"converged"``, ``"transient"`` (stopped early: ``stop_when_transient`` and
    a greedy policy proved transient), ``"infeasible"`` (a Farkas certificate ``w`` was found),
    ``"diverging"`` (growth seen, not certified), ``"iteration_limit"`` or ``"time_limit"``.
    """

    status: str
    V: np.ndarray
    policy: np.ndarray
    iterations: int
    delta: float
    w: np.ndarray | None = None
    lower: float = 0.0
    message: str = ""


def value_iteration(
    data: DPData,
    gamma: float,
    *,
    tol: float = 1e-10,
    max_iter: int = 100_000,
    time_limit: float | None = None,
    check_every: int = 50,
    stop_when_transient: bool = False,
    V0: np.ndarray | None = None,
) -> VIResult:
    """``V_{k+1} = min_a (G^a + gamma P^1_a V_k)`` from ``V_0 = 0``.

    For nonnegative G the iterates increase monotonically (``V_k`` is the optimal k-step cost).
    Convergence: ``max |V_{k+1} - V_k| <= tol (1 + max |V_k|)``. Every ``check_every``
    iterations the increments ``d_k >= 0`` are tested as a Farkas vector (thresholded copies,
    :func:`farkas_lower_bound`): ``gamma * lower >= 1`` proves the primal LP infeasible. Growing
    increments without such a proof end as ``"diverging"``.

    With ``stop_when_transient``, stop at the first k where the greedy policy u of ``V_k``
    satisfies ``V_{k+1} - V_k < G_u`` (then ``gamma P_u V_k < V_k`` with ``V_k > 0``, which
    proves ``rho(gamma P_u) < 1``).
    """
    t0 = time.perf_counter()
    n = data.n
    V = np.zeros(n) if V0 is None else np.asarray(V0, dtype=float).copy()
    u = np.argmin(data.G1, axis=0).astype(np.int64)
    delta = float("inf")
    last_check = float("inf")
    growing = 0
    k = 0
    while k < max_iter:
        Q = data.q_values(V, gamma)
        u = np.argmin(Q, axis=0).astype(np.int64)
        TV = Q[u, np.arange(n)]
        d = TV - V
        k += 1
        if not np.all(np.isfinite(TV)):
            return VIResult("diverging", V, u, k, float("inf"),
                            message="value iteration overflowed (V is not finite)")
        delta = float(np.max(np.abs(d))) if n else 0.0
        scale = 1.0 + float(np.max(np.abs(TV))) if n else 1.0
        if stop_when_transient and k > 1 and np.all(d < data.cost(u)) and V.min() > 0:
            return VIResult("transient", V, u, k, delta)
        V = TV
        if delta <= tol * scale:
            return VIResult("converged", V, u, k, delta)
        if k % check_every == 0:
            if delta >= last_check:
                growing += 1
                w_src = np.clip(d, 0.0, None)
                if w_src.max() > 0:
                    lower, w = _best_lower(data, w_src / w_src.max())
                    if gamma * lower >= 1.0:
                        return VIResult("infeasible", V, u, k, delta, w=w, lower=lower,
                                        message="the value-iteration increments d satisfy "
                                        "d <= gamma P^1_a d for every control a (a Farkas "
                                        "certificate that no policy is stabilizing)")
                if growing >= 3 and stop_when_transient:
                    return VIResult("diverging", V, u, k, delta,
                                    message="value-iteration increments keep growing")
            else:
                growing = 0
            last_check = delta
            if time_limit is not None and time.perf_counter() - t0 > time_limit:
                return VIResult("time_limit", V, u, k, delta, message="time limit reached")
            if growing >= 6:
                return VIResult("diverging", V, u, k, delta,
                                message="value-iteration increments keep growing")
    return VIResult("iteration_limit", V, u, k, delta,
                    message=f"no convergence within {max_iter} iterations")


# ------------------------------------------------------------ a transient starting policy
@dataclass
class Feasibility:
    """Whether some policy makes ``gamma P^1_u`` transient, with the proof.

    ``status`` is ``"feasible"`` (``evaluation`` holds a transient policy), ``"infeasible"``
    (``w`` is a certificate, or ``unreachable`` lists boxes that cannot reach the target) or
    ``"unknown"`` (gamma too close to gamma_max to decide within the limits).
    """

    status: str
    method: str
    evaluation: Evaluation | None = None
    w: np.ndarray | None = None
    unreachable: np.ndarray | None = None
    message: str = ""
    info: dict[str, Any] = field(default_factory=dict)


def unreachable_message(unreach: np.ndarray, keep: np.ndarray | None = None) -> str:
    """A sentence naming the boxes that cannot reach the target."""
    idx = np.nonzero(unreach)[0]
    if keep is not None:
        idx = keep[idx]
    shown = ", ".join(str(int(i)) for i in idx[:8]) + (", ..." if idx.size > 8 else "")
    return (f"{idx.size} box(es) cannot reach the target under any control sequence (boxes "
            f"{shown}): every policy keeps them forever, rho(P^1_u) = 1, so no gamma >= 1 is "
            "stabilizable")


def find_transient_policy(
    data: DPData,
    gamma: float,
    *,
    start: str | np.ndarray = "auto",
    vi_iters: int = 500,
    time_limit: float | None = None,
    spectral_iters: int = 500,
) -> Feasibility:
    """Find a policy with ``rho(gamma P^1_u) < 1`` or prove that none exists.

    ``start``: ``"auto"`` (value iteration from 0, stopped at the first greedy policy proved
    transient), ``"vi"`` (the same), ``"reach"`` (graph search, :func:`reach_policy`),
    ``"spectral"`` (:func:`min_spectral_radius` in decision mode) or a restricted policy array.
    At gamma <= 1 the reach policy is tried first (it is transient there). Whatever start fails
    falls back to a nilpotent policy (if one exists) and then to the spectral decision, so the
    answer is always proved feasible, proved infeasible, or ``"unknown"``.
    """
    t0 = time.perf_counter()
    info: dict[str, Any] = {}
    unreach = unreachable_boxes(data)
    if unreach.any() and gamma >= 1.0:
        w = unreach.astype(float)
        return Feasibility("infeasible", "reachability", w=w, unreachable=unreach,
                           message=unreachable_message(unreach))
    if gamma < 1.0:  # rho(gamma P_u) <= gamma < 1 for every policy
        ev = evaluate(data, np.argmin(data.G1, axis=0), gamma)
        if ev.transient:
            return Feasibility("feasible", "any policy (gamma < 1)", ev)
    tried: list[str] = []
    if not isinstance(start, str):
        ev = evaluate(data, np.asarray(start, dtype=np.int64), gamma)
        tried.append("given")
        if ev.transient:
            return Feasibility("feasible", "given", ev)
    elif start not in ("auto", "vi", "reach", "spectral"):
        raise InputError("start", start, "Use start='auto', 'vi', 'reach', 'spectral' or a "
                         "policy array.")
    if gamma <= 1.0 or start == "reach":
        u = reach_policy(data)
        if u is not None:
            ev = evaluate(data, u, gamma)
            tried.append("reach")
            if ev.transient:
                return Feasibility("feasible", "reach", ev)
    if isinstance(start, str) and start in ("auto", "vi"):
        left = None if time_limit is None else max(0.0, time_limit - (time.perf_counter() - t0))
        vi = value_iteration(data, gamma, max_iter=vi_iters, time_limit=left,
                             stop_when_transient=True)
        info["vi_iterations"] = vi.iterations
        tried.append("vi")
        if vi.status == "infeasible":
            return Feasibility("infeasible", "vi", w=vi.w, message=vi.message, info=info)
        if vi.status in ("transient", "converged"):
            ev = evaluate(data, vi.policy, gamma)
            if ev.transient:
                return Feasibility("feasible", "vi", ev, info=info)
    nil = nilpotent_policy(data)
    if nil is not None:
        ev = evaluate(data, nil, gamma)
        if ev.transient:
            return Feasibility("feasible", "nilpotent", ev, info=info)
    left = None if time_limit is None else max(0.0, time_limit - (time.perf_counter() - t0))
    sr = min_spectral_radius(data, decide_gamma=gamma, max_iter=spectral_iters, time_limit=left)
    info["spectral_iterations"] = sr.iterations
    info["rho_bracket"] = (sr.lower, sr.upper)
    tried.append("spectral")
    info["tried"] = tried
    if sr.decided == "feasible":
        ev = evaluate(data, sr.policy, gamma)
        if ev.transient:
            return Feasibility("feasible", "spectral", ev, info=info)
    if sr.decided == "infeasible":
        return Feasibility(
            "infeasible", "spectral", w=sr.w, info=info,
            message=f"no policy is stabilizing at gamma={gamma:g}: a vector w >= 0 with "
            f"P^1_a w >= {sr.lower:.10g} w for every control (Farkas certificate) proves "
            f"min_u rho(P^1_u) >= {sr.lower:.10g}, i.e. gamma_max <= {1 / sr.lower:.10g}")
    return Feasibility("unknown", "spectral", info=info,
                       message=f"could not decide whether gamma={gamma:g} is stabilizable: "
                       f"min_u rho(P^1_u) lies in [{sr.lower:.10g}, {sr.upper:.10g}] "
                       f"({sr.message})")
