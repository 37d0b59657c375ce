"""Verified bounds: how far a float answer can be from the exact optimum, proved.

The certificate (:mod:`lmcontrol.mdp.certificate`) checks residuals against tolerances in
floating point. This module turns the same float data into *rigorous* statements about the
exact problem stored in the model (the floats of ``P^1_a``, ``G^a``, ``m`` and gamma, taken as
exact numbers), using only the a priori rounding-error bounds of :mod:`lmcontrol.mdp.rounding`
(every inequality is decided on a bound computed with outward rounding, ``down``/``up``).

For a policy u with closed loop ``B = gamma P^1_u`` and its float evaluation ``Vp``
(``V_u`` as computed):

1. **Transience and a bound on the inverse** (:func:`prove_transient`). ``x`` solves ``(I - B) x
   = 1`` in floats. If ``x >= 0`` and, rigorously, ``(I - B) x >= delta > 0`` componentwise,
   then ``x > 0`` (a zero ``x_j`` would give ``(B x)_j < 0``), ``B x < x`` so ``rho(B) < 1``
   (Collatz-Wielandt), ``(I - B)^{-1} = sum_k B^k >= 0`` and ``(I - B)^{-1} 1 <= x / delta``.
   Where x's entries span more than sixteen orders (a hair below gamma_max) the rounding of
   ``(I - B) x`` in its large entries exceeds 1 and nothing is proved; then inverse-iteration
   vectors ``x_k = (I - B)^{-1} x_{k-1}`` are tried, with the proved slack ``d = (I - B) x_k
   >= d_low > 0`` box by box (``(I - B)^{-1} d_low <= x_k``); they tend to the Perron vector,
   whose slack ``(1 - rho(B)) x`` keeps each entry's own size, and step 2 divides by d box by
   box.
2. **The exact policy value.** With a rigorous bound ``|r| <= R`` on the residual ``r = G_u + B
   Vp - Vp``, the exact ``V_u = (I - B)^{-1} G_u`` satisfies ``|V_u - Vp| = |(I - B)^{-1} r| <=
   max R * x / delta =: e``. Also ``V_u >= 0`` (``G >= 0``).
3. **The exact optimum.** Let ``L = max(Vp - e, 0) <= V_u``. Rigorous lower bounds of the
   reduced costs at ``V_u``, ``s^a = G^a + gamma P^1_a V_u - V_u >= G^a + gamma P^1_a L - (Vp +
   e)``, give ``eta^a = max(0, -s^a_low)`` (0 on the policy's own controls, where ``s = 0``
   exactly). With ``lambda = min {G^a_j / (G^a_j + eta^a_j) : eta^a_j > 0}`` (1 if none; 0 if
   some such G^a_j = 0), ``lambda V_u`` is dual feasible: ``lambda (V_u - gamma P^1_a V_u) =
   lambda (G^a - s^a) <= lambda (G^a + eta^a) <= G^a`` where ``s^a < 0``, and ``<= lambda G^a
   <= G^a`` elsewhere. The dual-feasible set is closed under componentwise maxima and bounded
   by ``V_u`` (any feasible V has ``(I - B) V <= G_u``, so ``V <= V_u``), so the LP optimum
   ``V*`` is its largest element and::

       lambda L  <=  lambda V_u  <=  V*  <=  V_u  <=  Vp + e      (componentwise).

   Hence the policy's gap ``0 <= V_u - V* <= (1 - lambda) V_u`` and, for any float V (the
   certified one), ``|V - V*| <= max(V - lambda L, Vp + e - V)``.

``tests/test_verified.py`` checks these bounds against exact rational arithmetic
(:mod:`fractions`) on small problems and against deliberately perturbed V. The cost is one
more float solve with ``I - gamma P_u`` (for ``x``; BiCGSTAB on large problems) and a few
sparse products; ``benchmarks/bench_verified.py``
measures it against the float certificate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..validation import as_real_vector, check_gamma
from .linsolve import PROOF_STEPS, ClosedLoopSystem
from .restricted import RestrictedMDP
from .rounding import dot_enclosure, down, matvec_enclosure, up
from .twins import twin_of

__all__ = ["TransienceProof", "VerifiedBound", "prove_transient", "verify_bound"]


@dataclass(frozen=True)
class TransienceProof:
    """A rigorous proof that ``gamma P^1_u`` is transient, with a bound on its resolvent.

    Attributes
    ----------
    verified
        ``x >= 0`` and ``(I - gamma P^1_u) x >= delta > 0`` proved: then ``rho(gamma P^1_u) <
        1`` and ``(I - gamma P^1_u)^{-1} 1 <= x / delta``.
    delta
        The proved lower bound of ``min_j ((I - gamma P^1_u) x)_j`` (<= 0: no proof).
    x
        ``(n,)`` the float solution of ``(I - gamma P^1_u) x = 1``, or where that one proves
        nothing, an inverse-iteration vector ``x_k = (I - gamma P^1_u)^{-1} x_{k-1}`` (``x_1``
        as above): it tends to the Perron vector of ``P^1_u``, whose proved slack
        ``(I - gamma P^1_u) x = (1 - gamma rho) x`` keeps its size entry by entry where the
        entries span twenty orders of magnitude (a hair below gamma_max).
    message
        What was proved, or why not.
    d
        ``(n,)`` proved lower bounds of ``(I - gamma P^1_u) x`` box by box, all positive,
        so ``(I - gamma P^1_u)^{-1} d <= x``; None for the first x, whose bound is stated
        uniformly (``d = delta``, every entry).
    """

    policy: np.ndarray = field(repr=False)
    gamma: float
    verified: bool
    delta: float
    x: np.ndarray = field(repr=False)
    message: str = ""
    d: np.ndarray | None = field(default=None, repr=False)


@dataclass(frozen=True)
class VerifiedBound:
    """Rigorous bounds on a float answer's distance from the exact optimum (module docstring).

    All bounds are about the exact LP on the stored data; every one is an upper bound proved
    with outward rounding.

    Attributes
    ----------
    verified
        The policy's closed loop was proved transient and every bound below is finite.
    value_error
        ``max_j |V_j - V*_j|`` for the certified V.
    policy_error
        ``max_j |V_u,j - Vp_j|``: the float policy value against the exact one (``e``).
    policy_gap
        ``max_j (V_u - V*)_j``: how much worse the policy is than optimal, box by box (>= 0).
    objective_gap
        ``m' (V_u - V*)``: the policy's cost above the optimum (>= 0).
    relative_gap
        ``objective_gap / (proved lower bound of m' V*)`` (inf when that bound is 0).
    objective_bounds
        ``(low, high)``: the exact optimum ``m' V*`` lies in between.
    lam
        The lambda of the module docstring (1: the float reduced costs alone prove optimality
        up to ``e``).
    residual
        The proved bound ``max R`` on the policy equation's residual at Vp.
    delta
        :attr:`TransienceProof.delta`.
    V_lower, V_upper
        ``(n,)`` the proved enclosure of V* (not in :meth:`to_dict`).
    message
        A sentence for reports.
    """

    gamma: float
    verified: bool
    value_error: float
    policy_error: float
    policy_gap: float
    objective_gap: float
    relative_gap: float
    objective_bounds: tuple[float, float]
    lam: float
    residual: float
    delta: float
    V_lower: np.ndarray | None = field(default=None, repr=False, compare=False)
    V_upper: np.ndarray | None = field(default=None, repr=False, compare=False)
    message: str = ""

    def to_dict(self) -> dict:
        """The scalars, JSON-ready."""
        return {"gamma": self.gamma, "verified": self.verified, "value_error": self.value_error,
                "policy_error": self.policy_error, "policy_gap": self.policy_gap,
                "objective_gap": self.objective_gap, "relative_gap": self.relative_gap,
                "objective_bounds": list(self.objective_bounds), "lam": self.lam,
                "residual": self.residual, "delta": self.delta, "message": self.message}

    @classmethod
    def from_dict(cls, d: dict, V_lower: np.ndarray | None = None,
                  V_upper: np.ndarray | None = None) -> VerifiedBound:
        """The bound written by :meth:`to_dict` (validated), with its enclosure arrays when
        they were stored separately."""
        keys = {"verified", "value_error", "policy_error", "policy_gap", "objective_gap",
                "relative_gap", "objective_bounds", "lam", "residual", "delta", "message",
                "gamma"}
        given = dict(d) if isinstance(d, dict) else None
        if given is None or not set(given) <= keys or not set(given) >= keys - {"gamma"}:
            raise InputError("bound", d, f"Give a dict with the keys {sorted(keys)}.")

        def num(key: str) -> float:
            v = given[key]
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise InputError(f"bound.{key}", v, "Give a number.")
            return float(v)

        ob = given["objective_bounds"]
        if not (isinstance(ob, list | tuple) and len(ob) == 2
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in ob)):
            raise InputError("bound.objective_bounds", ob, "Give two numbers.")
        if not isinstance(given["verified"], bool) or not isinstance(given["message"], str):
            raise InputError("bound", (given["verified"], given["message"]),
                             "Give verified as a bool and message as a string.")
        return cls(num("gamma") if "gamma" in given else float("nan"), given["verified"],
                   num("value_error"), num("policy_error"), num("policy_gap"),
                   num("objective_gap"), num("relative_gap"), (float(ob[0]), float(ob[1])),
                   num("lam"), num("residual"), num("delta"), V_lower, V_upper,
                   given["message"])

    def summary(self) -> str:
        """One line."""
        if not self.verified:
            return f"verified bound: NOT proved ({self.message})"
        lo, hi = self.objective_bounds
        gap = ("the policy is proved exactly optimal" if self.lam == 1 else
               f"policy gap m'(V_u - V*) <= {self.objective_gap:.3e} (relative "
               f"{self.relative_gap:.2e})")
        return (f"verified bound: max|V - V*| <= {self.value_error:.3e}, {gap}, "
                f"m'V* in [{lo:.12g}, {hi:.12g}]")


def _checked_policy(mdp: RestrictedMDP, u: np.ndarray) -> np.ndarray:
    if not isinstance(mdp, RestrictedMDP):
        raise InputError("mdp", type(mdp).__name__, "Pass the RestrictedMDP of the model "
                         "(lmcontrol.mdp.restrict(model)).")
    u = np.asarray(u)
    if (u.shape != (mdp.n,) or not np.issubdtype(u.dtype, np.integer)
            or (mdp.n and (u.min() < 0 or u.max() >= mdp.M))):
        raise InputError("policy", u, f"Give {mdp.n} control indices in 0..{mdp.M - 1}.")
    return u.astype(np.int64)


class _Resolvent:
    """Float solves with ``I - gamma P_u`` (:class:`~lmcontrol.mdp.linsolve.ClosedLoopSystem`:
    BiCGSTAB on large problems, a sparse LU on small ones or where BiCGSTAB fails) and
    rigorous lower bounds of ``(I - gamma P_u) z``. The solves need not be accurate: every
    use of their result is checked with outward rounding."""

    def __init__(self, mdp: RestrictedMDP, u: np.ndarray, gamma: float):
        self.gamma = gamma
        # the system of this chain's own kept evaluation of u at gamma, where there is one (no
        # second assembly of I - gamma P_u, and its LU reused); never one handed in from
        # outside, and the proof does not depend on it
        kept = mdp._remembered(gamma, u)
        system = kept.system if kept is not None else None
        if system is None or not system.belongs_to(mdp, u, gamma):
            system = ClosedLoopSystem(mdp, u, gamma)
        self.system: ClosedLoopSystem = system
        self.Pu = system.Pu

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``(I - gamma P_u)^{-1} b`` in floats (``RuntimeError`` when exactly singular)."""
        return self.system.solve(b)

    def lower(self, z: np.ndarray) -> np.ndarray:
        """A proved lower bound of ``(I - gamma P_u) z`` (the stored floats taken as exact)."""
        with np.errstate(all="ignore"):
            y, err = matvec_enclosure(self.Pu, z)
            return down(z - up(self.gamma * up(y + err)))


def prove_transient(mdp: RestrictedMDP, u: np.ndarray, gamma: float) -> TransienceProof:
    """Prove ``rho(gamma P^1_u) < 1`` rigorously and bound ``(I - gamma P^1_u)^{-1} 1``.

    See step 1 of the module docstring. One float solve with ``I - gamma P^1_u`` (BiCGSTAB on
    large problems, as policy evaluation solves); the proof itself uses only outward-rounded
    products of the stored data.
    """
    gamma = check_gamma(gamma)
    u = _checked_policy(mdp, u)
    return _prove_transient(mdp, u, gamma)[0]


def _prove_transient(mdp: RestrictedMDP, u: np.ndarray, gamma: float
                     ) -> tuple[TransienceProof, _Resolvent]:
    n = mdp.n  # >= 1: a model's target never covers its domain
    res = _Resolvent(mdp, u, gamma)
    try:
        x = res.solve(np.ones(n))
    except RuntimeError as e:  # exactly singular
        return TransienceProof(u, gamma, False, -np.inf, np.full(n, np.nan),
                               f"I - gamma P_u is singular ({e})"), res
    if not np.all(np.isfinite(x)) or x.min() < 0:
        return TransienceProof(u, gamma, False, -np.inf, x,
                               "the solution of (I - gamma P_u) x = 1 is not finite and "
                               "nonnegative: gamma P_u is not transient (or too ill-conditioned)"
                               ), res
    delta = float(np.min(res.lower(x)))
    if delta > 0:
        return TransienceProof(u, gamma, True, delta, x,
                               f"proved rho(gamma P_u) < 1 and (I - gamma P_u)^-1 1 <= x / "
                               f"{delta:.6g} (max x = {float(np.max(x)):.6g})"), res
    first = TransienceProof(u, gamma, False, delta, x,
                            f"(I - gamma P_u) x >= delta not proved (delta <= {delta:.3g})")
    for k in range(2, PROOF_STEPS + 1):
        with np.errstate(all="ignore"):
            x = res.solve(x / np.max(x))
        if not (np.all(np.isfinite(x)) and x.min() >= 0):
            break  # (a zero x cannot pass below: (I - B) 0 >= d > 0 fails)
        d = res.lower(x)
        if d.min() > 0:
            dmin = float(d.min())
            return TransienceProof(u, gamma, True, dmin, x,
                                   f"proved rho(gamma P_u) < 1 and (I - gamma P_u)^-1 d <= x "
                                   f"for a proved d >= {dmin:.6g} (x: {k} inverse-iteration "
                                   f"steps, max x = {float(np.max(x)):.6g})", d), res
    return first, res


def _policy_error(mdp: RestrictedMDP, gamma: float, u: np.ndarray, Vp: np.ndarray,
                  res: _Resolvent, transience: TransienceProof) -> tuple[np.ndarray, float]:
    """Step 2: ``(e, R)`` with ``|V_u - Vp| <= e`` box by box and ``R = max |r|`` for the
    residual ``r = G_u + gamma P_u Vp - Vp``: ``|V_u - Vp| <= (I - B)^-1 R <= z0 + tau x``,
    with z0 a float solve of ``(I - B) z = R`` and tau >= 0 making ``(I - B)(z0 + tau x) >= R``
    proved (so ``e <= max R x / delta``, and tighter box by box; with a box-by-box slack d,
    ``tau = max_j short_j / d_j`` and ``e <= max_j (R_j / d_j) x``)."""
    Gu = mdp.cost(u)
    y, err = matvec_enclosure(res.Pu, Vp)
    r_up = up(up(Gu + up(gamma * up(y + err))) - Vp)
    r_lo = down(down(Gu + down(gamma * down(y - err))) - Vp)
    Rv = np.maximum(np.abs(r_up), np.abs(r_lo))
    R = float(np.max(Rv))
    z0 = res.solve(Rv)
    short = up(Rv - res.lower(z0))  # >= R - (I - B) z0
    if transience.d is None:  # (I - B) x >= delta, every entry
        tau = float(up(max(float(np.max(short)), 0.0) / transience.delta))
        crude = up(up(R * transience.x) / transience.delta)
    else:  # (I - B) x >= d box by box: tau d >= short and (R_j / d_j) d >= Rv
        d = transience.d
        tau = float(np.max(up(np.maximum(short, 0.0) / d)))
        crude = np.minimum(up(float(np.max(up(Rv / d))) * transience.x), _scaled(res, z0, Rv))
    e = up(z0 + up(tau * transience.x))
    return np.where(np.isfinite(e), np.minimum(e, crude), crude), R


def _scaled(res: _Resolvent, z0: np.ndarray, Rv: np.ndarray) -> np.ndarray:
    """``c z0`` with ``(I - B)(c z0) >= Rv`` proved, so ``(I - B)^-1 Rv <= c z0`` (B is
    transient: its resolvent is nonnegative, so ``c z0`` is too), ``c = max_j Rv_j / low_j``
    for a proved lower bound ``low > 0`` of ``(I - B) z0``; inf where low is not positive in
    every box (where ``Rv_j = 0`` the float ``low_j`` is at rounding level). Where the
    entries span many orders (a hair below gamma_max) this keeps each box's bound the size of
    its own ``z0_j``, which no single vector x does."""
    low = res.lower(z0)
    if not np.all(low > 0):
        return np.full(z0.shape, np.inf)
    return up(float(np.max(up(Rv / low))) * z0)


def _dual_scale(mdp: RestrictedMDP, gamma: float, u: np.ndarray, L: np.ndarray,
                U: np.ndarray) -> float:
    """Step 3: the lambda of the module docstring, from proved lower bounds of the reduced
    costs at V_u (``L <= V_u <= U``): ``lambda V_u`` is dual feasible."""
    n = mdp.n
    yL, errL = mdp.enclosure(L)
    s_low = down(down(mdp.G1.ravel() + down(gamma * down(yL - errL)))
                 - np.tile(U, mdp.M)).reshape(mdp.M, n)
    # a twin of the policy's control (the same row, bit for bit) has the reduced cost
    # G^a_j - G^{u(j)}_j exactly: no rounding of gamma P^1_a V_u, which is huge a hair below
    # gamma_max while the cost difference is not
    twin = twin_of(mdp)
    cols = np.arange(n)
    same = twin == twin[u, cols][None, :]
    s_low = np.where(same, down(mdp.G1 - mdp.G1[u, cols][None, :]), s_low)
    eta = np.maximum(-s_low, 0.0)
    eta[u, cols] = 0.0  # s^{u(j)}_j(V_u) = 0 exactly
    pos = eta > 0
    if not pos.any():
        return 1.0
    G = mdp.G1[pos]  # >= 0 (a model's costs are), and eta > 0 here: each ratio in [0, 1)
    return float(max(np.min(down(G / up(G + eta[pos]))), 0.0))


def verify_bound(mdp: RestrictedMDP, gamma: float, policy: np.ndarray,
                 V_policy: np.ndarray, V: np.ndarray | None = None) -> VerifiedBound:
    """Rigorous bounds on ``|V - V*|`` and on the policy's optimality gap (module docstring).

    Parameters
    ----------
    mdp
        The restricted data.
    gamma
        The paper's gamma.
    policy
        ``(n,)`` the policy u whose value ``V_policy`` approximates.
    V_policy
        ``(n,)`` the float evaluation of u (``Vp``; e.g. :attr:`Evaluation.V`).
    V
        ``(n,)`` the float answer to bound (default ``V_policy``).

    The float solves use the ``I - gamma P_u`` of this chain's kept evaluation of u at gamma
    where there is one (:meth:`RestrictedMDP._remembered`), else one assembled here.
    """
    gamma = check_gamma(gamma)
    u = _checked_policy(mdp, policy)
    n = mdp.n
    Vp = as_real_vector("V_policy", V_policy)
    Vc = Vp if V is None else as_real_vector("V", V)
    if Vp.shape != (n,) or Vc.shape != (n,):
        raise InputError("V", (Vp.shape, Vc.shape), f"Give values of shape ({n},).")
    transience, res = _prove_transient(mdp, u, gamma)
    inf = float("inf")

    def failed(why: str) -> VerifiedBound:
        return VerifiedBound(gamma, False, inf, inf, inf, inf, inf, (-inf, inf), 0.0, inf,
                             transience.delta, None, None, why)

    if not transience.verified:
        return failed(transience.message)
    if not (np.all(np.isfinite(Vp)) and np.all(np.isfinite(Vc))):
        return failed("the values are not finite")
    if not mdp.G1.any():
        # no costs at all: V* = 0 exactly (V = 0 is dual feasible, and every dual-feasible V
        # is <= V_u = 0 for the transient u), so the policy is exactly optimal; outward
        # rounding of the zeros below would leave subnormal slacks and a useless lambda = 0
        zero = np.zeros(n)
        value_error = float(np.max(np.abs(Vc)))
        return VerifiedBound(gamma, True, value_error, float(np.max(np.abs(Vp))), 0.0, 0.0,
                             0.0, (0.0, 0.0), 1.0, 0.0, transience.delta, zero, zero.copy(),
                             "no costs: V* = 0 exactly and every transient policy is optimal")
    with np.errstate(all="ignore"):
        e, R = _policy_error(mdp, gamma, u, Vp, res, transience)
        L = np.maximum(down(Vp - e), 0.0)
        U = up(Vp + e)
        lam = _dual_scale(mdp, gamma, u, L, U)
        V_low = down(lam * L) if lam < 1 else L
        # 1 - lam is exact for lam in [1/2, 1] (Sterbenz): lam = 1 gives a gap of exactly 0
        one_minus = 1.0 - lam if lam >= 0.5 else float(up(1.0 - lam))
        value_error = float(np.max(np.maximum(up(Vc - V_low), up(U - Vc))))
        mU, mU_err = dot_enclosure(mdp.m1, U)
        mL, mL_err = dot_enclosure(mdp.m1, V_low)
        high = float(up(mU + mU_err))
        low = float(max(down(mL - mL_err), 0.0))
        policy_gap = float(up(one_minus * float(np.max(U)))) if one_minus else 0.0
        objective_gap = float(up(one_minus * high)) if one_minus else 0.0
        relative = (float(up(objective_gap / low)) if low > 0 else inf) if one_minus else 0.0
    bounds = (value_error, float(np.max(e)), policy_gap, objective_gap)
    if not all(np.isfinite(b) for b in bounds):
        return failed("a bound overflowed")
    how = ("the reduced costs at the exact V_u are proved nonnegative: the policy is exactly "
           "optimal" if lam == 1 else f"lambda V_u is proved dual feasible for lambda = "
           f"{lam:.17g}")
    return VerifiedBound(gamma, True, value_error, float(np.max(e)), policy_gap, objective_gap,
                         relative, (low, high), lam, R, transience.delta, V_low, U,
                         f"proved with rounding-error bounds; {how}")
