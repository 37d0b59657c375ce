"""Certificates of optimality computed by lmcontrol itself from (V, theta).

A certificate never takes a solver's word: it recomputes, on the non-target boxes (the paper's
restricted P^1_a), every condition that makes theta optimal for the primal (Lyapunov measure)
LP and V optimal for the dual (value function) LP:

* primal feasibility: ``theta >= 0`` and ``sum_a (theta^a - gamma P^1_a' theta^a) = m``;
* dual feasibility: ``V <= gamma P^1_a V + G^a`` for every a;
* equal objectives ``sum_a G^a' theta^a = m' V`` (zero duality gap) and complementary slackness
  ``theta^a_j (G^a + gamma P^1_a V - V)_j = 0``;
* the extracted policy ``a(j) = min{a : theta^a_j > tol}`` (the paper's Theorem, part 2): its
  closed-loop Lyapunov measure mu solving ``gamma (P^1_u)' mu - mu = -m`` is nonnegative, the
  spectral radius of ``gamma P^1_u`` is below one, and its cost ``m' V_u`` equals the optimum.

Every check is relative to the problem's own scale, never to 1: a residual is divided by the
size of the terms it is a residual of (norms of m, theta, V and G), a gap by the objectives.
Multiplying the costs by ``10^k`` and the measure by ``10^j`` multiplies V by ``10^k``, theta by
``10^j`` and the objective by ``10^(k+j)``, and changes no check (``tests/test_scale_free.py``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np
import scipy.sparse.linalg as spla

from ..errors import InputError
from ..model.policy import full_policy
from ..model.transfer import TransferModel
from ..validation import check_gamma
from .evaluate import evaluate
from .restricted import RestrictedMDP, restrict
from .verified import VerifiedBound, verify_bound

__all__ = ["Certificate", "Tolerances", "STRICT", "LOOSE", "certify", "certify_policy",
           "extract_policy"]


@dataclass(frozen=True)
class Tolerances:
    """Thresholds of :attr:`Certificate.ok` (all relative to the problem's scale, see the
    module docstring)."""

    feasibility: float = 1e-6
    gap: float = 1e-6
    complementarity: float = 1e-6
    #: theta^a_j counts as positive when above ``support * sum_a theta^a_j``
    support: float = 1e-6


STRICT = Tolerances()
#: Looser thresholds: an answer passing these but not STRICT is ``optimal_inaccurate``.
LOOSE = Tolerances(feasibility=1e-3, gap=1e-3, complementarity=1e-3, support=1e-6)


@dataclass(frozen=True)
class Certificate:
    """What lmcontrol verified about a primal-dual pair (V, theta) at a given gamma.

    Attributes
    ----------
    primal_residual
        ``max_j |sum_a (theta^a - gamma P^1_a' theta^a) - m|_j / (max m + max_j sum_a
        |theta^a_j|)``.
    primal_negativity
        ``max(0, -min theta) / max |theta|``.
    dual_infeasibility
        ``max_{a,j} (V - gamma P^1_a V - G^a)_j^+ / (max |V| + max G)``.
    primal_objective, dual_objective
        ``sum_a G^a' theta^a`` and ``m' V`` recomputed here.
    duality_gap
        ``|p - d| / max(|p|, |d|)``.
    complementarity
        ``sum_{a,j} |theta^a_j s^a_j| / (|p| + |d|)`` with reduced costs
        ``s^a = G^a + gamma P^1_a V - V``.
    multi_control_boxes
        Number of boxes where more than one control carries mass (above ``tol.support``).
    max_split
        Largest share of a box's mass not on its extracted control (0 at a vertex).
    mu_min
        Smallest entry of the closed-loop Lyapunov measure mu of the extracted policy
        (relative to ``max mu``); negative or NaN means no Lyapunov measure exists.
    mu_nonnegative
        ``mu_min >= -tolerances.feasibility`` (:meth:`passes` decides it again at its own
        tolerances).
    spectral_radius_bound
        Collatz-Wielandt bound ``max_j (gamma P_u' mu)_j / mu_j`` on the spectral radius of
        ``gamma P^1_u`` (valid where mu > 0); below one proves the closed loop transient.
    spectral_radius
        An Arnoldi estimate of the same spectral radius (NaN when not asked for, or where it did
        not converge); informational, the bound above is the proof.
    policy_objective
        ``m' V_u`` for the extracted policy u, with ``V_u = (I - gamma P^1_u)^{-1} G_u``.
    policy_gap
        ``|policy_objective - d| / |d|``: the policy achieves the LP optimum.
    bound_distance
        With a verified bound: how far the reported objective ``d`` and the policy's
        ``policy_objective`` lie outside the proved interval of ``m' V*``
        (:attr:`~lmcontrol.mdp.verified.VerifiedBound.objective_bounds`), relative to its upper
        end (0 inside it); NaN without a bound.
    not_applicable
        Checks that hold by construction for this kind of certificate and so prove nothing:
        :func:`certify_policy` builds V and theta from the policy's own evaluation, so its
        residual, duality gap, complementarity and policy gap are reported as not applicable
        (never as passed).
    ok
        Every check passed at the tolerances in ``tolerances``.
    failures
        Names of the failed checks.
    policy
        ``(n,)`` the restricted policy that was checked (not in :meth:`to_dict`).
    mu
        ``(n,)`` its closed-loop Lyapunov measure (not in :meth:`to_dict`).
    bound
        With ``certify(..., bound=True)``: the :class:`~lmcontrol.mdp.verified.VerifiedBound`,
        rigorous bounds on ``max |V - V*|`` and on the policy's optimality gap (then
        ``verified_bound`` is one of the checks: the bound is proved and its relative gap
        ``objective_gap / m'V*`` is within the gap tolerance).
    """

    gamma: float
    primal_residual: float
    primal_negativity: float
    dual_infeasibility: float
    primal_objective: float
    dual_objective: float
    duality_gap: float
    complementarity: float
    multi_control_boxes: int
    max_split: float
    mu_min: float
    mu_nonnegative: bool
    spectral_radius_bound: float
    spectral_radius: float
    policy_objective: float
    policy_gap: float
    bound_distance: float = float("nan")
    not_applicable: tuple[str, ...] = ()
    tolerances: Tolerances = field(default_factory=Tolerances)
    ok: bool = False
    failures: tuple[str, ...] = ()
    policy: np.ndarray | None = field(default=None, repr=False, compare=False)
    mu: np.ndarray | None = field(default=None, repr=False, compare=False)
    bound: VerifiedBound | None = field(default=None, repr=False, compare=False)

    def checks(self, tol: Tolerances) -> dict[str, bool]:
        """Each applicable check and whether it passes at ``tol`` (decided here from the
        numbers, never read from :attr:`ok`)."""
        n_a = set(self.not_applicable)
        mu_ok = bool(self.mu_min >= -tol.feasibility)  # False for NaN
        checks = {
            "primal_residual": self.primal_residual <= tol.feasibility,
            "primal_negativity": self.primal_negativity <= tol.feasibility,
            "dual_infeasibility": self.dual_infeasibility <= tol.feasibility,
            "duality_gap": self.duality_gap <= tol.gap,
            "complementarity": self.complementarity <= tol.complementarity,
            "lyapunov_measure": mu_ok,
            "spectral_radius": bool(self.spectral_radius_bound < 1.0),
            "policy_gap": self.policy_gap <= tol.gap,
        }
        if self.bound is not None:
            # proved, proving the policy optimal to the gap tolerance, and the reported
            # objective and the policy's value inside the proved interval of m'V*
            checks["verified_bound"] = bool(self.bound.verified
                                            and self.bound.relative_gap <= tol.gap
                                            and self.bound_distance <= tol.gap)
        return {k: bool(v) for k, v in checks.items() if k not in n_a}

    def passes(self, tol: Tolerances) -> tuple[bool, tuple[str, ...]]:
        """Whether the certificate passes at other tolerances, and what fails."""
        failed = tuple(k for k, v in self.checks(tol).items() if not v)
        return (not failed), failed

    def to_dict(self) -> dict:
        """The checks as JSON-ready scalars (the arrays ``policy`` and ``mu`` left out);
        :meth:`from_dict` reads it back."""
        d = {k: v for k, v in asdict(self).items() if k not in ("policy", "mu", "bound")}
        if self.bound is not None:
            d["bound"] = self.bound.to_dict()
        d["tolerances"] = asdict(self.tolerances)
        d["failures"] = list(self.failures)
        d["not_applicable"] = list(self.not_applicable)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], policy: np.ndarray | None = None,
                  mu: np.ndarray | None = None, bound_lower: np.ndarray | None = None,
                  bound_upper: np.ndarray | None = None) -> Certificate:
        """The certificate written by :meth:`to_dict` (validated: keys, types), with its arrays.

        ``ok`` and ``failures`` are not taken from ``d``: they are decided again from the
        numbers by :meth:`passes` at the stored tolerances (a stored ``ok`` that its own
        numbers contradict is not believed), and ``mu_nonnegative`` from ``mu_min``."""
        if not isinstance(d, dict):
            raise InputError("certificate", type(d).__name__, "Give a dict from to_dict().")
        c = dict(d)
        bound = c.pop("bound", None)  # the verified bound is optional (certify(bound=True))
        names = {f.name for f in fields(cls)} - {"policy", "mu", "bound"}
        if set(c) != names:
            raise InputError("certificate", sorted(set(c) ^ names),
                             f"Give exactly the keys {sorted(names)}.")
        tol = c.pop("tolerances")
        tnames = {f.name for f in fields(Tolerances)}
        if not isinstance(tol, dict) or set(tol) != tnames:
            raise InputError("certificate.tolerances", tol, f"Give the keys {sorted(tnames)}.")
        tolerances = Tolerances(**{k: _number(v, f"certificate.tolerances.{k}")
                                   for k, v in tol.items()})
        labels = {}
        for key in ("failures", "not_applicable"):
            v = c.pop(key)
            if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
                raise InputError(f"certificate.{key}", v, "Give a list of strings.")
            labels[key] = tuple(v)
        for key in ("ok", "mu_nonnegative"):
            if not isinstance(c.pop(key), bool):
                raise InputError(f"certificate.{key}", d[key], "Give a boolean.")
        split = c.pop("multi_control_boxes")
        if isinstance(split, bool) or not isinstance(split, int) or split < 0:
            raise InputError("certificate.multi_control_boxes", split,
                             "Give a nonnegative integer.")
        scalars: dict[str, Any] = {k: _number(v, f"certificate.{k}") for k, v in c.items()}
        vb = None if bound is None else VerifiedBound.from_dict(bound, bound_lower, bound_upper)
        draft = cls(**scalars, multi_control_boxes=split,
                    mu_nonnegative=bool(scalars["mu_min"] >= -tolerances.feasibility),
                    not_applicable=labels["not_applicable"], tolerances=tolerances,
                    policy=policy, mu=mu, bound=vb)
        ok, failures = draft.passes(tolerances)
        return replace(draft, ok=ok, failures=failures)

    def summary(self) -> str:
        """A readable account of every check."""
        mark = "OK" if self.ok else "FAILED (" + ", ".join(self.failures) + ")"
        t = self.tolerances
        n_a = set(self.not_applicable)

        def value(name: str, x: float) -> str:
            return "n/a (holds by construction)" if name in n_a else f"{x:.2e}"

        arnoldi = ("" if not np.isfinite(self.spectral_radius)
                   else f" (Arnoldi {self.spectral_radius:.6f})")
        lines = [
            f"certificate at gamma={self.gamma:g}: {mark}",
            f"  primal residual      {value('primal_residual', self.primal_residual)}  (tol "
            f"{t.feasibility:.0e}), negativity {self.primal_negativity:.2e}",
            f"  dual infeasibility   {self.dual_infeasibility:.2e}  (tol {t.feasibility:.0e})",
            f"  objectives           primal {self.primal_objective:.10g}, dual "
            f"{self.dual_objective:.10g}, gap {value('duality_gap', self.duality_gap)} (tol "
            f"{t.gap:.0e})",
            f"  complementarity      {value('complementarity', self.complementarity)}  (tol "
            f"{t.complementarity:.0e})",
            f"  one control per box  {self.multi_control_boxes} boxes split, max split "
            f"{self.max_split:.2e}",
            f"  Lyapunov measure     min mu/max mu {self.mu_min:.2e} "
            f"({'nonnegative' if self.mu_min >= -t.feasibility else 'NOT nonnegative'})",
            f"  closed loop          rho(gamma P_u) <= {self.spectral_radius_bound:.6f}"
            + arnoldi,
            f"  policy cost          {self.policy_objective:.10g}, gap "
            f"{value('policy_gap', self.policy_gap)}",
        ]
        if self.bound is not None:
            lines.append(f"  {self.bound.summary()}")
            if np.isfinite(self.bound_distance) and self.bound_distance > 0:
                lines.append(f"  reported objective outside the proved interval by "
                             f"{self.bound_distance:.2e} (relative; tol {t.gap:.0e})")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()


def extract_policy(theta: np.ndarray, support: float = STRICT.support,
                   reduced_costs: np.ndarray | None = None, V: np.ndarray | None = None,
                   tie: float = 1e-7) -> np.ndarray:
    """The paper's ``a(j) = min{a : theta^a_j > 0}``, with "> 0" read as above a threshold.

    At a vertex solution exactly one control per box carries mass and this is the paper's rule.
    An interior-point answer may leave a sliver of mass above the threshold on a control that is
    not optimal on that box; given the reduced costs ``s^a = G^a + gamma P^1_a V - V`` the rule
    keeps, among the positive controls, only those whose reduced cost is within
    ``tie * |V_j|`` of the smallest one (relative to the box's own value, so the rule does not
    depend on the scale of the costs; on exact ties: all of them, so the paper's smallest index
    is still chosen).

    Parameters
    ----------
    theta
        ``(M, n)`` with ``theta[a, j]`` = theta^a_j.
    support
        theta^a_j counts as positive when ``theta[a, j] > support * sum_a theta[:, j]``.
    reduced_costs
        Optional ``(M, n)`` reduced costs s^a (see above).
    V
        ``(n,)`` values scaling the tie tolerance (with ``reduced_costs``; without V the
        largest finite reduced cost sets the scale).
    tie
        Relative tolerance of a tie between reduced costs.

    Returns
    -------
    numpy.ndarray
        ``(n,)`` control indices; -1 where a box carries no positive mass at all.
    """
    theta = np.asarray(theta, dtype=float)
    positive = _support(theta, support)
    if reduced_costs is not None:
        s = np.where(positive, reduced_costs, np.inf)
        if V is not None:
            scale = np.abs(np.asarray(V, dtype=float))
        else:
            finite = np.abs(reduced_costs[np.isfinite(reduced_costs)])
            scale = float(finite.max()) if finite.size else 0.0
        positive &= s <= s.min(axis=0) + tie * scale
    pol = np.argmax(positive, axis=0)
    pol[~positive.any(axis=0)] = -1
    return pol.astype(np.int64)


def _support(theta: np.ndarray, support: float) -> np.ndarray:
    """``(M, n)``: theta^a_j counts as positive, ``theta^a_j > support * sum_a (theta^a_j)^+``
    on a box with mass (the one support rule of :func:`extract_policy` and :func:`certify`)."""
    # where a box has no mass (total 0) no theta^a_j exceeds 0: support >= 0
    return theta > support * np.clip(theta, 0, None).sum(axis=0)


def _spectral_radius(B) -> float:
    if B.shape[0] <= 2:
        return float(np.max(np.abs(np.linalg.eigvals(B.toarray()))))
    try:
        vals = spla.eigs(B, k=1, which="LM", return_eigenvectors=False, tol=1e-10,
                         maxiter=5000)
        return float(np.abs(vals[0]))
    except (spla.ArpackNoConvergence, spla.ArpackError, ValueError):
        return float("nan")


def _ratio(num: float, scale: float) -> float:
    """``num / scale`` for a residual ``num >= 0`` against the size ``scale`` of its terms:
    0 when the residual is exactly 0 (whatever the scale), inf when only the scale is 0."""
    if num == 0:
        return 0.0
    return float(num / scale) if scale > 0 else float("inf")


def _vmax(x: np.ndarray) -> float:
    return float(np.max(np.abs(x), initial=0.0))


def certify(
    mdp: RestrictedMDP,
    gamma: float,
    V: np.ndarray,
    theta: np.ndarray,
    tolerances: Tolerances = STRICT,
    policy: np.ndarray | None = None,
    *,
    spectral: bool = False,
    bound: bool = False,
    not_applicable: tuple[str, ...] = (),
) -> Certificate:
    """Check a primal-dual pair ``(V, theta)`` of the paper's LPs on the restricted data.

    Parameters
    ----------
    mdp
        The restricted data (:func:`lmcontrol.mdp.restrict` of a model).
    gamma
        The paper's gamma.
    V
        ``(n,)`` value function on the non-target boxes.
    theta
        ``(M, n)`` measures, ``theta[a, j]`` = theta^a_j.
    tolerances
        Thresholds of ``ok``.
    policy
        The restricted policy to check; default the one extracted from theta.
    spectral
        Also compute an Arnoldi estimate of ``rho(gamma P^1_u)`` (informational; costly on
        large models).
    bound
        Also prove rigorous bounds on ``max |V - V*|`` and the policy's optimality gap
        (:func:`~lmcontrol.mdp.verified.verify_bound`: two more solves with ``I - gamma P_u``).
    not_applicable
        Names of checks that hold by construction for the caller's (V, theta) and so are not
        reported as passed (:func:`certify_policy` uses it).

    Returns
    -------
    Certificate
        Every check, ``ok``, the failures, and the policy and measure that were checked.

    Notes
    -----
    The policy is evaluated by :func:`~lmcontrol.mdp.evaluate.evaluate` on ``mdp`` itself (a
    kept evaluation of the same policy on the same chain is reused): no evaluation is taken
    from the caller, so a certificate is always about the data it was given.
    """
    if not isinstance(mdp, RestrictedMDP):
        raise InputError("mdp", type(mdp).__name__, "Pass the RestrictedMDP of the model "
                         "(lmcontrol.mdp.restrict(model)).")
    gamma = check_gamma(gamma)
    if not isinstance(tolerances, Tolerances):
        raise InputError("tolerances", tolerances, "Pass an lmcontrol.mdp.Tolerances.")
    unknown = set(not_applicable) - set(_CHECKS)
    if unknown:
        raise InputError("not_applicable", sorted(unknown), f"Name checks among {_CHECKS}.")
    V, theta = _checked_pair(mdp, V, theta)
    slack = mdp.reduced_costs(V, gamma)  # s^a >= 0 at dual feasibility
    pair = _pair_checks(mdp, gamma, V, theta, slack)
    policy, split = _checked_policy(theta, slack, V, policy, tolerances.support, mdp.M)
    loop = _policy_checks(mdp, gamma, policy, V, pair["dual_objective"], spectral, bound)
    mu = loop.pop("mu")
    draft = Certificate(
        gamma=gamma, **pair, **split, **loop,
        mu_nonnegative=bool(loop["mu_min"] >= -tolerances.feasibility),
        not_applicable=tuple(not_applicable), tolerances=tolerances,
    )
    ok, failures = draft.passes(tolerances)
    return replace(draft, ok=ok, failures=failures, policy=policy, mu=mu)


def _checked_pair(mdp: RestrictedMDP, V: Any, theta: Any) -> tuple[np.ndarray, np.ndarray]:
    M, n = mdp.M, mdp.n
    try:
        V = np.asarray(V, dtype=float).reshape(n)
        theta = np.asarray(theta, dtype=float).reshape(M, n)
    except (TypeError, ValueError):
        raise InputError("V/theta", (np.shape(V), np.shape(theta)),
                         f"Give V of shape ({n},) and theta of shape ({M}, {n}).") from None
    if not (np.all(np.isfinite(V)) and np.all(np.isfinite(theta))):
        raise InputError("V/theta", "non-finite entries", "Certify finite V and theta only.")
    return V, theta


def _pair_checks(mdp: RestrictedMDP, gamma: float, V: np.ndarray, theta: np.ndarray,
                 slack: np.ndarray) -> dict[str, Any]:
    """Feasibility, objectives, gap and complementarity of (V, theta), each relative to the
    size of the terms it is a residual of, never to 1: rounding alone leaves ~eps * sum_a
    theta_j, and theta (the Lyapunov measure) grows without bound as gamma nears gamma_max."""
    m1 = mdp.m1
    flow = mdp.flow(theta, gamma)
    colsum = float(np.max(np.abs(theta).sum(axis=0), initial=0.0))
    p = float(np.sum(mdp.G1 * theta))
    d = float(m1 @ V)
    return {
        "primal_residual": _ratio(_vmax(flow - m1), _vmax(m1) + colsum),
        "primal_negativity": _ratio(_vmax(np.minimum(theta, 0.0)), _vmax(theta)),
        "dual_infeasibility": _ratio(_vmax(np.minimum(slack, 0.0)), _vmax(V) + _vmax(mdp.G1)),
        "primal_objective": p, "dual_objective": d,
        "duality_gap": _ratio(abs(p - d), max(abs(p), abs(d))),
        "complementarity": _ratio(float(np.sum(np.abs(np.clip(theta, 0, None) * slack))),
                                  abs(p) + abs(d)),
    }


def _checked_policy(theta: np.ndarray, slack: np.ndarray, V: np.ndarray,
                    policy: np.ndarray | None, support: float, M: int
                    ) -> tuple[np.ndarray, dict[str, Any]]:
    """The policy to check (given, or extracted from theta) and how theta splits over it."""
    n = theta.shape[1]
    if policy is None:
        policy = extract_policy(theta, support, slack, V)
        # a box without mass (-1) cannot be given a control from theta; fall back to the
        # control attaining the Bellman minimum so the closed loop is still defined
        policy = np.where(policy < 0, np.argmin(slack, axis=0), policy)
    policy = np.asarray(policy)
    if (policy.shape != (n,) or not (np.issubdtype(policy.dtype, np.integer) or n == 0)
            or (n and (policy.min() < 0 or policy.max() >= M))):
        raise InputError("policy", policy, f"Give {n} control indices in 0..{M - 1}.")
    policy = policy.astype(np.int64)
    pos = np.clip(theta, 0, None)
    total = pos.sum(axis=0)
    share = np.divide(pos[policy, np.arange(n)], total, out=np.zeros(n), where=total > 0)
    return policy, {"multi_control_boxes": int(np.sum(_support(theta, support).sum(axis=0) > 1)),
                    "max_split": float(np.max(1.0 - share))}  # n >= 1


def _policy_checks(mdp: RestrictedMDP, gamma: float, policy: np.ndarray, V: np.ndarray,
                   d: float, spectral: bool, bound: bool) -> dict[str, Any]:
    """The policy's closed loop, evaluated here on ``mdp``: its Lyapunov measure, spectral
    bound, cost against the optimum and (with ``bound``) the verified bound."""
    evaluation = evaluate(mdp, policy, gamma)
    mu, Vu = evaluation.mu, evaluation.V
    # relative to mu's own scale; mu = 0 cannot solve (I - gamma P_u') mu = m > 0 (n >= 1)
    with np.errstate(invalid="ignore"):
        mu_min = float(mu.min() / _vmax(mu)) if np.all(np.isfinite(mu)) else float("nan")
    pol_obj = float(mdp.m1 @ Vu) if np.all(np.isfinite(Vu)) else float("inf")
    vb = verify_bound(mdp, gamma, policy, Vu, V) if bound else None
    distance = float("nan")
    if vb is not None:
        distance = _outside(vb.objective_bounds, (d, pol_obj)) if vb.verified else float("inf")
    return {
        "mu": mu, "mu_min": mu_min, "spectral_radius_bound": evaluation.rho_bound,
        "spectral_radius": (_spectral_radius(gamma * mdp.closed_loop(policy)) if spectral
                            else float("nan")),
        "policy_objective": pol_obj,
        "policy_gap": float(_ratio(abs(pol_obj - d), abs(d)) if np.isfinite(pol_obj)
                            else float("inf")),
        "bound_distance": distance, "bound": vb,
    }


#: The names of the checks (:meth:`Certificate.checks`).
_CHECKS = ("primal_residual", "primal_negativity", "dual_infeasibility", "duality_gap",
           "complementarity", "lyapunov_measure", "spectral_radius", "policy_gap",
           "verified_bound")


def _outside(interval: tuple[float, float], values: tuple[float, ...]) -> float:
    """How far the farthest of ``values`` lies outside ``[low, high]``, relative to
    ``max(|low|, |high|)`` (0 when all are inside; inf for a non-finite value)."""
    low, high = interval
    worst = 0.0
    for v in values:
        if not np.isfinite(v):
            return float("inf")
        worst = max(worst, low - v, v - high)
    return _ratio(worst, max(abs(low), abs(high)))


def _number(v: Any, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise InputError(key, v, "Give a number.")
    return float(v)


def certify_policy(
    model: TransferModel,
    policy: np.ndarray,
    gamma: float,
    tolerances: Tolerances = STRICT,
    spectral: bool = False,
    bound: bool = False,
) -> Certificate:
    """Certify that ``policy`` is optimal for the paper's primal and dual LPs at ``gamma``.

    From the policy alone, lmcontrol evaluates it (:func:`~lmcontrol.mdp.evaluate.evaluate`:
    ``V_u`` and the closed-loop Lyapunov measure mu), sets ``theta^{u(j)}_j = mu_j`` and zero
    for the other controls, and runs :func:`certify`: mu > 0 with ``rho(gamma P^1_u) < 1``
    makes theta primal feasible; ``V_u <= gamma P^1_a V_u + G^a`` for every a makes V dual
    feasible; the objectives agree by construction. Together these prove both optimal without
    an LP solver.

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
    bound
        Also prove rigorous bounds on the distance to the exact optimum (see :func:`certify`).

    Returns
    -------
    Certificate
        ``ok`` is True when the policy is optimal; ``dual_infeasibility > 0`` shows a box where
        another control is better; ``mu_nonnegative`` False shows that the policy does not
        stabilize at this gamma.

    Examples
    --------
    >>> sol = lmc.solve(model, gamma=1.05)                      # doctest: +SKIP
    >>> lmc.certify_policy(model, sol.policy, 1.05).ok          # doctest: +SKIP
    True

    Notes
    -----
    V and theta come from the policy's own evaluation, so the primal residual, the duality gap,
    complementarity and the policy gap hold by construction (up to the evaluation's rounding):
    they are listed in :attr:`Certificate.not_applicable`, not reported as passed. What proves
    the policy optimal is dual feasibility of ``V_u``, the Lyapunov measure, the spectral bound
    and, with ``bound=True``, the verified bound.
    """
    gamma = check_gamma(gamma)
    u = full_policy(model, policy)[model.nontarget]
    mdp = restrict(model)
    ev = evaluate(mdp, u, gamma)
    # a singular closed loop: certify a zero V and theta so that every field is defined; the
    # Lyapunov-measure check fails, as it must
    V = ev.V if np.all(np.isfinite(ev.V)) else np.zeros(mdp.n)
    mu = ev.mu if np.all(np.isfinite(ev.mu)) else np.zeros(mdp.n)
    theta = mdp.theta_from_policy(u, mu)
    return certify(mdp, gamma, V, theta, tolerances, policy=u, spectral=spectral, bound=bound,
                   not_applicable=BY_CONSTRUCTION)


#: The checks that hold by construction when V and theta come from the policy's own
#: evaluation (:func:`certify_policy`): they measure only the evaluation's rounding.
BY_CONSTRUCTION = ("primal_residual", "duality_gap", "complementarity", "policy_gap")
