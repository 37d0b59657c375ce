"""Certify a given policy: is it optimal for the paper's LPs at this gamma?

From a policy u (one control per non-target box) lmcontrol solves the closed-loop Lyapunov
measure equation ``gamma (P^1_u)' mu - mu = -m`` (the paper's Theorem, part 3) and the value
equation ``V = G_u + gamma P^1_u V``, sets ``theta^{u(j)}_j = mu_j`` (zero for the other
controls) and checks, with :func:`lmcontrol.certificate.certify`:

* ``mu >= 0`` with ``rho(gamma P^1_u) < 1`` (theta is primal feasible),
* ``V <= gamma P^1_a V + G^a`` for every control a (V is dual feasible),
* equal objectives ``sum_a G^a' theta^a = m' V`` (true by construction when both solves hold).

Together these prove that theta and V are optimal for the primal and dual LPs, without an LP
solver. A non-optimal policy fails the dual-feasibility check (``dual_infeasibility > 0``); a
policy that does not stabilize at this gamma fails the Lyapunov-measure check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._checks import check_gamma
from .certificate import STRICT, Certificate, Tolerances, certify
from .errors import InputError
from .solvers import _dp
from .transfer import TransferModel

__all__ = ["PolicyEvaluation", "evaluate_policy", "certify_policy"]


@dataclass
class PolicyEvaluation:
    """A policy evaluated exactly at one gamma (arrays on all N boxes, 0 / -1 on the target).

    Attributes
    ----------
    policy
        ``(N,)`` control indices, -1 on target boxes.
    V
        ``(N,)`` ``V_u = (I - gamma P^1_u)^{-1} G_u`` (NaN where the solve failed).
    mu
        ``(N,)`` closed-loop Lyapunov measure ``(I - gamma P^1_u')^{-1} m``.
    theta
        ``(M, N)`` with ``theta[u(j), j] = mu_j``.
    objective
        ``m' V_u``.
    transient
        ``mu > 0`` and the Collatz-Wielandt bound below one: ``rho(gamma P^1_u) < 1`` proved.
    rho_bound
        That bound on ``rho(gamma P^1_u)``.
    message
        Why the closed loop is not transient, when it is not.
    """

    policy: np.ndarray
    gamma: float
    V: np.ndarray
    mu: np.ndarray
    theta: np.ndarray
    objective: float
    transient: bool
    rho_bound: float
    message: str = ""


def evaluate_policy(model: TransferModel, policy: np.ndarray, gamma: float) -> PolicyEvaluation:
    """Evaluate ``policy`` exactly at ``gamma`` (one sparse LU).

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
    if not isinstance(model, TransferModel):
        raise InputError("model", type(model).__name__, "Pass an lmcontrol.TransferModel.")
    gamma = check_gamma(gamma)
    u = _dp.restricted_policy(model, policy)
    data = _dp.DPData.from_model(model)
    ev = _dp.evaluate(data, u, gamma)
    keep = model.nontarget
    N, M = model.n_boxes, model.n_controls
    full_u = np.full(N, -1, dtype=np.int64)
    full_u[keep] = u
    V = np.zeros(N)
    V[keep] = ev.V
    mu = np.zeros(N)
    mu[keep] = ev.mu
    theta = np.zeros((M, N))
    theta[:, keep] = _dp.theta_from_policy(u, np.nan_to_num(ev.mu, nan=0.0), M)
    objective = float(data.m1 @ ev.V) if np.all(np.isfinite(ev.V)) else float("nan")
    return PolicyEvaluation(full_u, gamma, V, mu, theta, objective, ev.transient, ev.rho_bound,
                            ev.message)


def certify_policy(
    model: TransferModel,
    policy: np.ndarray,
    gamma: float,
    tolerances: Tolerances = STRICT,
    spectral: bool = True,
) -> Certificate:
    """Certify that ``policy`` is optimal for the paper's primal and dual LPs at ``gamma``.

    Parameters
    ----------
    model
        The :class:`~lmcontrol.TransferModel`.
    policy
        ``(N,)`` control indices, -1 on target boxes (or ``(n,)`` on the non-target boxes).
    gamma
        The paper's gamma.
    tolerances
        Thresholds of ``certificate.ok``.
    spectral
        Also report an Arnoldi estimate of ``rho(gamma P^1_u)``.

    Returns
    -------
    Certificate
        The same fields as the LP solvers' certificates. ``ok`` is True when the policy is
        optimal; ``dual_infeasibility > 0`` shows a box where another control is better;
        ``mu_nonnegative`` False shows that the policy does not stabilize at this gamma.

    Examples
    --------
    >>> sol = lmc.solve(model, gamma=1.1, solver="pi")          # doctest: +SKIP
    >>> certify_policy(model, sol.policy, 1.1).ok               # doctest: +SKIP
    True
    """
    ev = evaluate_policy(model, policy, gamma)
    keep = model.nontarget
    P1, G1, m1 = model.restricted()
    V = ev.V[keep]
    theta = ev.theta[:, keep]
    if not np.all(np.isfinite(V)):
        # singular closed loop: certify a zero V so that every field is still defined;
        # the Lyapunov-measure check fails, as it must
        V = np.zeros_like(V)
    cert, _, _ = certify(P1, G1, m1, ev.gamma, V, theta, tolerances, policy=ev.policy[keep],
                         spectral=spectral)
    return cert
