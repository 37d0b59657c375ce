"""THE policy evaluation: value, Lyapunov measure and a proof of transience, in one place.

For a policy u (one control per non-target box) and the paper's gamma,

* ``V_u = (I - gamma P_u)^{-1} G_u``, the policy's cost (the value equation ``V = G_u + gamma
  P_u V``);
* ``mu = (I - gamma P_u')^{-1} m``, the closed-loop Lyapunov measure (the paper's Theorem, part
  3: ``gamma P_u' mu - mu = -m``);
* a proof that ``gamma P_u`` is transient (spectral radius below one): ``mu > 0`` and the
  Collatz-Wielandt bound ``max_j (gamma P_u' mu)_j / mu_j < 1``.

Policy iteration, value iteration's final step, the certificate, :func:`certify_policy` and
:func:`~lmcontrol.mdp.gamma.gamma_max` all call :func:`evaluate`, so they cannot disagree.
With gamma > 1 a policy is only meaningful when its closed loop is transient; an evaluation
says whether it is, never assumes it.

How the two linear systems are solved does not enter the proof: transience is decided on the
vector mu that comes out (any positive mu with ``max_j (gamma P_u' mu)_j / mu_j < 1`` proves
``rho(gamma P_u) < 1``), and the certificate recomputes every residual from V and mu. So the
solver is chosen for speed, in :mod:`lmcontrol.mdp.linsolve` (BiCGSTAB with explicit residual
checks on large problems, warm-started from a previous evaluation; a sparse LU on small ones and
wherever BiCGSTAB's answer is not accepted; ``benchmarks/bench_scale.py`` measures both).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..model.policy import full_policy
from ..model.transfer import TransferModel
from ..validation import check_gamma
from .graph import is_nilpotent
from .linsolve import METHODS, PROOF_STEPS, ClosedLoopSystem
from .restricted import RestrictedMDP, restrict

__all__ = ["Evaluation", "evaluate", "PolicyEvaluation", "evaluate_policy"]

@dataclass(frozen=True)
class Evaluation:
    """Exact evaluation of one restricted policy at one gamma (see the module docstring).

    Attributes
    ----------
    policy
        ``(n,)`` control indices.
    gamma
        The paper's gamma.
    V
        ``(n,)`` ``V_u`` (NaN where the solve failed).
    mu
        ``(n,)`` closed-loop Lyapunov measure.
    transient
        ``mu > 0`` and the Collatz-Wielandt bound below one: ``rho(gamma P_u) < 1`` proved.
    rho_bound
        That bound on ``rho(gamma P_u)`` (inf when mu is not positive).
    message
        Why the closed loop is not proved transient, when it is not.
    solver
        How the systems were solved: ``"lu"``, ``"mlu"`` (the M-matrix LU) or ``"krylov"``.
    iterations
        BiCGSTAB iterations of both solves (0 for LU).
    system
        The :class:`ClosedLoopSystem` it solved with (its LU, where it made one, is kept): the
        verified bound solves with the same one instead of assembling ``I - gamma P_u`` again.
    """

    policy: np.ndarray
    gamma: float
    V: np.ndarray
    mu: np.ndarray
    transient: bool
    rho_bound: float
    message: str = ""
    solver: str = "lu"
    iterations: int = 0
    system: ClosedLoopSystem | None = field(default=None, repr=False, compare=False)


def evaluate(mdp: RestrictedMDP, u: np.ndarray, gamma: float, refine: int = 1, *,
             guess: Evaluation | None = None, method: str = "auto",
             V0: np.ndarray | None = None) -> Evaluation:
    """Evaluate policy ``u`` at ``gamma``: ``V_u``, ``mu`` and the proof of transience.

    Parameters
    ----------
    mdp
        The restricted data.
    u
        ``(n,)`` control indices in ``0..M-1`` (validated by the callers' entry points).
    gamma
        The paper's gamma.
    refine
        Iterative-refinement steps after an LU (near gamma_max ``I - gamma P_u`` is
        ill-conditioned).
    guess
        A previous evaluation (of a nearby policy, or the same policy at a nearby gamma): its V
        and mu start BiCGSTAB.
    V0
        A start for V when there is no ``guess`` (e.g. value iteration's last iterate).
    method
        One of :data:`~lmcontrol.mdp.linsolve.METHODS`. ``"auto"``: BiCGSTAB from
        :data:`~lmcontrol.mdp.linsolve.ITERATIVE_MIN` boxes on, a
        sparse LU (one factorization for both systems) below that and whenever BiCGSTAB's
        answer does not pass the residual check. ``"mlu"``: the M-matrix LU without pivoting,
        accurate entry by entry for a transient closed loop (for policies known to be
        transient, a hair below gamma_max).

    Notes
    -----
    The chain keeps its most recent evaluations (:meth:`RestrictedMDP._remembered`): asking
    again for the same policy at the same gamma (the certificate after policy iteration) returns
    the kept one, made on this very chain, instead of solving again. An evaluation is never
    handed from one chain to another: callers pass policies, not evaluations.
    """
    if not isinstance(mdp, RestrictedMDP):
        raise InputError("mdp", type(mdp).__name__, "Pass the RestrictedMDP of the model "
                         "(lmcontrol.mdp.restrict(model)).")
    gamma = check_gamma(gamma)
    if method not in METHODS:
        raise InputError("method", method, f"Use one of {METHODS}.")
    u = _checked_policy(mdp, u)
    kept = mdp._remembered(gamma, u)
    if kept is not None and refine == 1 and method in ("auto", kept.solver):
        return kept
    ev = _evaluate(mdp, u, gamma, refine, guess, method, V0)
    if kept is None or ev.transient or not kept.transient:
        mdp._remember(ev)
    return ev


def _checked_policy(mdp: RestrictedMDP, u: np.ndarray) -> np.ndarray:
    """``u`` as ``(n,)`` int64 control indices in ``0..M-1`` (InputError otherwise)."""
    arr = np.asarray(u)
    if (arr.shape != (mdp.n,) or not np.issubdtype(arr.dtype, np.integer)
            or arr.min() < 0 or arr.max() >= mdp.M):  # (n >= 1: a target never covers all)
        raise InputError("policy", arr if arr.size <= 8 else f"shape {arr.shape}",
                         f"Give {mdp.n} control indices in 0..{mdp.M - 1}.")
    return arr.astype(np.int64)


def _evaluate(mdp: RestrictedMDP, u: np.ndarray, gamma: float, refine: int,
              guess: Evaluation | None, method: str, V0: np.ndarray | None) -> Evaluation:
    n = mdp.n
    system = ClosedLoopSystem(mdp, u, gamma, method)
    nan = np.full(n, np.nan)
    g = mdp.cost(u)
    pair = _by_krylov(system, g, mdp.m1, guess, V0) if system.iterative else None
    solver = "krylov" if pair is not None else "mlu" if method == "mlu" else "lu"
    iterations = system.iterations
    if pair is None:  # both by the LU (where BiCGSTAB failed on either, or was not asked)
        try:
            pair = system.lu(g, refine), system.lu(mdp.m1, refine, trans=True)
        except RuntimeError as e:  # exactly singular: gamma P_u has eigenvalue one
            if is_nilpotent(system.Pu):  # never singular (det = 1): the factorization overflowed
                return Evaluation(u, gamma, nan, nan.copy(), True, 0.0, _overflow(gamma), solver,
                                  iterations, system)
            return Evaluation(u, gamma, nan, nan.copy(), False, float("inf"),
                              f"I - gamma P_u is singular ({e})", solver, iterations, system)
    V, mu = pair
    # transience is decided from P_u alone (mu, or the inverse-iteration vectors where mu is
    # not finite or its ratio rounds to one), whether or not V and mu overflowed
    bound = _transience_bound(system, mu, refine)
    if not bound < 1.0:
        if not np.all(np.isfinite(mu)):
            bound, why = float("inf"), ("the closed-loop solve is not finite (gamma P_u is not "
                                        "transient)")
        elif mu.min() <= 0:  # (n >= 1)
            bound, why = float("inf"), (f"the closed-loop Lyapunov measure has a nonpositive "
                                        f"entry (min mu = {mu.min():.3g}): gamma P_u is not "
                                        "transient")
        else:
            why = f"Collatz-Wielandt bound {bound:.6g} >= 1"
        return Evaluation(u, gamma, V, mu, False, bound, why, solver, system.iterations, system)
    finite = np.all(np.isfinite(V)) and np.all(np.isfinite(mu))
    return Evaluation(u, gamma, V, mu, True, bound, "" if finite else _overflow(gamma, bound),
                      solver, system.iterations, system)


def _by_krylov(system: ClosedLoopSystem, g: np.ndarray, m1: np.ndarray,
               guess: Evaluation | None, V0: np.ndarray | None
               ) -> tuple[np.ndarray, np.ndarray] | None:
    """V and mu by BiCGSTAB (from ``guess``'s where it has the right shape, else V from
    ``V0``); None where either solve fails its residual check."""
    start = guess if guess is not None and guess.V.shape == g.shape else None
    V = system.krylov(g, start.V if start is not None and np.all(np.isfinite(start.V)) else V0)
    if V is None:
        return None
    mu = system.krylov(m1, start.mu if start is not None else None, trans=True)
    return None if mu is None else (V, mu)


def _transience_bound(system: ClosedLoopSystem, mu: np.ndarray, refine: int) -> float:
    """The best Collatz-Wielandt bound on ``rho(gamma P_u)`` from mu and, where mu's does not
    prove transience, from inverse-iteration vectors ``x_k = (I - gamma P_u')^{-k} 1``.

    Transience is a fact of P_u alone, and mu's bound ``max_j 1 - m_j / mu_j`` rounds to one
    wherever mu_j exceeds m_j by sixteen orders of magnitude (a hair below gamma_max mu spans
    twenty), or where m's entries span many orders (one subnormal). A closed loop without
    cycles has ``rho = 0`` exactly (bound 0), even where the ratios round to one: that
    structural check comes next. The vectors x_k tend to the left Perron vector of ``P_u``
    (``(I - gamma P_u')^{-1}`` has the dominant eigenvalue ``1 / (1 - gamma rho)``, its others
    are smaller in modulus by the factor ``|1 - gamma rho| / |1 - gamma lambda_2|``), whose
    bound is ``gamma rho`` itself: one step by BiCGSTAB (each costs hundreds of products), up
    to ``PROOF_STEPS`` by the LU (a triangular solve each, once factored). Each vector is
    checked as it stands: any positive x with a bound below one is a proof, whatever solver
    made it and however it is scaled; the steps stop at the first x that is not positive."""
    B = system.B
    bound = _collatz_wielandt(B, mu)
    if bound < 1.0:
        return bound
    if is_nilpotent(system.Pu):
        return 0.0
    krylov = system.iterative and not system.factored
    b = np.ones(system.n)
    for _ in range(1 if krylov else PROOF_STEPS):
        try:
            x = system.krylov(b, trans=True) if krylov else system.lu(b, refine, trans=True)
        except RuntimeError:
            break
        if x is None:
            break
        step = _collatz_wielandt(B, x)
        if step < 1.0:
            return step
        if step == float("inf"):  # x is not positive: no further step from it
            break
        bound = min(bound, step)
        b = x / x.max()
    return bound


def _overflow(gamma: float, bound: float = 0.0) -> str:
    """Why a transient closed loop's value or measure is not finite (bound: its proved bound
    on ``rho(gamma P_u)``, 0 for a nilpotent one)."""
    what = ("the closed loop is nilpotent (rho(gamma P_u) = 0, transient at every gamma)"
            if bound == 0.0 else f"gamma P_u is transient (rho <= {bound:.6g})")
    return (f"{what}, but its values overflow double precision at gamma={gamma:g} (V_u and mu "
            "grow like 1 / (1 - rho), or like gamma^depth): solve at a smaller gamma or with "
            "smaller costs")


def _collatz_wielandt(B: sp.csr_matrix, x: np.ndarray) -> float:
    """``max_j (B' x)_j / x_j`` where ``x > 0`` and finite (then ``rho(B) <=`` it); inf
    otherwise (n >= 1)."""
    if not (np.all(np.isfinite(x)) and x.min() > 0):
        return float("inf")
    with np.errstate(all="ignore"):
        return float(np.max((B.T @ x) / x))


@dataclass(frozen=True)
class PolicyEvaluation:
    """A policy evaluated at one gamma, on all N boxes (0 / -1 on the target).

    Attributes
    ----------
    policy
        ``(N,)`` control indices, -1 on target boxes.
    gamma
        The paper's gamma.
    V
        ``(N,)`` ``V_u = (I - gamma P^1_u)^{-1} G_u`` (NaN where the solve failed).
    mu
        ``(N,)`` closed-loop Lyapunov measure ``(I - gamma P^1_u')^{-1} m``.
    theta
        ``(M, N)`` with ``theta[u(j), j] = mu_j``.
    objective
        ``m' V_u``.
    transient
        ``rho(gamma P^1_u) < 1`` proved (see :class:`Evaluation`).
    rho_bound
        The Collatz-Wielandt bound on ``rho(gamma P^1_u)``.
    message
        Why the closed loop is not transient, when it is not.
    evaluation
        The restricted :class:`Evaluation` it was expanded from.
    """

    policy: np.ndarray
    gamma: float
    V: np.ndarray
    mu: np.ndarray
    theta: np.ndarray
    objective: float
    transient: bool
    rho_bound: float
    message: str
    evaluation: Evaluation


def evaluate_policy(model: TransferModel, policy: np.ndarray, gamma: float) -> PolicyEvaluation:
    """Evaluate ``policy`` exactly at ``gamma`` (:func:`evaluate` on the model's restricted
    chain: a sparse LU on small models, BiCGSTAB with a residual check on large ones).

    Parameters
    ----------
    model
        The :class:`~lmcontrol.TransferModel`.
    policy
        ``(N,)`` control indices (entries on target boxes are ignored; -1 by convention), or
        ``(n,)`` on the non-target boxes in the order of ``model.nontarget``.
    gamma
        The paper's gamma.
    """
    gamma = check_gamma(gamma)
    full = full_policy(model, policy)
    mdp = restrict(model)
    u = full[model.nontarget]
    ev = evaluate(mdp, u, gamma)
    theta = mdp.theta_from_policy(u, ev.mu)  # NaN where the solve failed, as V and mu
    objective = float(mdp.m1 @ ev.V)
    return PolicyEvaluation(full, gamma, model.expand(ev.V), model.expand(ev.mu),
                            model.expand(theta), objective, ev.transient, ev.rho_bound,
                            ev.message, ev)
