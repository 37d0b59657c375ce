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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..model.policy import full_policy
from ..model.transfer import TransferModel
from ..validation import check_gamma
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
    """

    policy: np.ndarray
    gamma: float
    V: np.ndarray
    mu: np.ndarray
    transient: bool
    rho_bound: float
    message: str = ""


def evaluate(mdp: RestrictedMDP, u: np.ndarray, gamma: float, refine: int = 1) -> Evaluation:
    """Evaluate policy ``u`` exactly at ``gamma`` with one sparse LU of ``I - gamma P_u``.

    The same factorization solves the value equation and (transposed) the measure equation;
    ``refine`` steps of iterative refinement follow, because near gamma_max ``I - gamma P_u``
    is ill-conditioned.

    Parameters
    ----------
    mdp
        The restricted data.
    u
        ``(n,)`` control indices in ``0..M-1`` (validated by the callers' entry points).
    gamma
        The paper's gamma.
    refine
        Iterative-refinement steps.
    """
    n = mdp.n
    u = np.asarray(u, dtype=np.int64)
    B = gamma * mdp.closed_loop(u)
    A = (sp.identity(n, format="csr") - B).tocsc()
    nan = np.full(n, np.nan)
    g = mdp.cost(u)
    try:
        with np.errstate(all="ignore"):
            lu = spla.splu(A)
            V = lu.solve(g)
            mu = lu.solve(mdp.m1, trans="T")
            for _ in range(refine):
                V = V + lu.solve(g - A @ V)
                mu = mu + lu.solve(mdp.m1 - A.T @ mu, trans="T")
    except RuntimeError as e:  # exactly singular: gamma P_u has eigenvalue one
        return Evaluation(u, gamma, nan, nan.copy(), False, float("inf"),
                          f"I - gamma P_u is singular ({e})")
    if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(V))):
        return Evaluation(u, gamma, V, mu, False, float("inf"),
                          "the closed-loop solve is not finite (gamma P_u is not transient)")
    if n and mu.min() <= 0:
        return Evaluation(u, gamma, V, mu, False, float("inf"),
                          f"the closed-loop Lyapunov measure has a nonpositive entry "
                          f"(min mu = {mu.min():.3g}): gamma P_u is not transient")
    with np.errstate(all="ignore"):
        bound = float(np.max((B.T @ mu) / mu)) if n else 0.0
    ok = bound < 1.0
    return Evaluation(u, gamma, V, mu, ok, bound,
                      "" if ok else f"Collatz-Wielandt bound {bound:.6g} >= 1")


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
    """Evaluate ``policy`` exactly at ``gamma`` (one sparse LU; see :func:`evaluate`).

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
    theta = mdp.theta_from_policy(u, np.nan_to_num(ev.mu, nan=0.0))
    objective = float(mdp.m1 @ ev.V) if np.all(np.isfinite(ev.V)) else float("nan")
    return PolicyEvaluation(full, gamma, model.expand(ev.V), model.expand(ev.mu),
                            model.expand(theta), objective, ev.transient, ev.rho_bound,
                            ev.message, ev)
