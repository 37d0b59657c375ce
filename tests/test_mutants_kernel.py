"""Tests written for the survivors of the full mutation runs of the merged kernel
(``benchmarks/mutation.py``, issue 19: certificate, verified, farkas, evaluate, linsolve; the
survivors argued equivalent are listed in ``benchmarks/README.md``).

As in ``tests/test_mutants.py``, each test checks the mathematics against an independent
computation (exact rationals, a hand-derived small chain, brute force over policies, dense
numpy) on tiny models, so that it is fast: these run first for every mutant and in CI.
"""

from __future__ import annotations

import itertools
from dataclasses import fields
from fractions import Fraction

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol.mdp import certify, evaluate, restrict
from lmcontrol.mdp.certificate import Certificate, Tolerances, certify_policy
from lmcontrol.mdp.verified import VerifiedBound, prove_transient, verify_bound

#: Every relative tolerance 0: a check passes only where its residual is exactly 0.
EXACT = Tolerances(feasibility=0.0, gap=0.0, complementarity=0.0)


def two_direct_boxes(c0, c1):
    """Boxes 1 and 2 go straight to the target (box 0) under both controls, at cost ``c0[j]``
    under control 0 and ``c1[j]`` under control 1: ``V*_j = min(c0_j, c1_j)`` exactly, and
    every quantity of the optimal policy (V, mu = m = 1, theta) is an exact small integer."""
    P = np.array([[1.0, 0, 0], [1, 0, 0], [1, 0, 0]])
    G = np.array([[0.0, *c0], [0.0, *c1]])
    return lmc.TransferModel.from_matrices([P, P.copy()], G, [0])


def overflowing_chain():
    """Box 1 goes to the target; boxes 2..6 form the chain 6 -> 5 -> 4 -> 3 -> 2 -> target,
    one step each at cost 1. At gamma the value of box k (k >= 2) is exactly
    ``sum_{i < k - 1} gamma^i``: at gamma = 1e78 box 6's is about 1e312, beyond double
    precision, while box 1's is exactly 1."""
    N = 7
    P = np.zeros((N, N))
    P[0, 0] = P[1, 0] = P[2, 0] = 1.0
    for i in range(3, N):
        P[i, i - 1] = 1.0
    return lmc.TransferModel.from_matrices([P], np.ones((1, N)), [0])


# ----------------------------------------------------------------------------- certificate.py
def _exact_optimum():
    """The optimum of two_direct_boxes((1, 2), (3, 4)) at gamma 1.5 and its certificate at
    tolerance 0 with the verified bound: V* = (1, 2), theta^0 = mu = (1, 1), objective 3."""
    model = two_direct_boxes((1.0, 2.0), (3.0, 4.0))
    mdp = restrict(model)
    V = np.array([1.0, 2.0])
    theta = np.array([[1.0, 1.0], [0.0, 0.0]])
    return model, mdp, V, theta, certify(mdp, 1.5, V, theta, EXACT, bound=True)


def test_an_exact_optimum_passes_every_check_at_tolerance_zero():
    """Hand-derived: V* = (1, 2) (each box's cheaper control), theta^0 = m = (1, 1), objective
    3 = m'V*, every residual exactly 0; the verified bound proves the optimal policy with a
    gap of exactly 0 and the objective inside its interval. So every check passes with every
    tolerance 0: a check at its boundary (residual = tolerance) passes, as documented
    ("<= tol")."""
    _, _, _, _, c = _exact_optimum()
    assert c.primal_objective == c.dual_objective == c.policy_objective == 3.0
    assert c.bound is not None and c.bound.verified
    assert c.bound.relative_gap == 0.0 and c.bound_distance == 0.0
    lo, hi = c.bound.objective_bounds
    assert lo <= 3.0 <= hi
    checks = c.checks(EXACT)
    assert checks["verified_bound"] and all(checks.values()), checks
    assert c.ok and c.failures == ()
    np.testing.assert_array_equal(c.policy, [0, 0])


def test_mu_nonnegative_is_the_lyapunov_check_at_its_own_boundary():
    """The chain's "stay" control at gamma 1.5 (problems.chain_model): box 1 keeps its mass,
    so mu_1 = m_1 / (1 - 1.5) = -2 < 0 and no Lyapunov measure exists. At a feasibility
    tolerance equal to -mu_min exactly, ``mu_min >= -tol`` holds: ``mu_nonnegative`` (set by
    certify and by from_dict) must agree with the lyapunov check, at the boundary too."""
    from problems import chain_model

    model = chain_model()
    c = certify_policy(model, np.array([-1, 1, 0]), 1.5)
    assert c.mu_min < 0 and not c.mu_nonnegative and not c.ok
    at = Tolerances(feasibility=-c.mu_min)
    edge = certify_policy(model, np.array([-1, 1, 0]), 1.5, at)
    assert edge.mu_min == c.mu_min
    assert edge.checks(at)["lyapunov_measure"] and edge.mu_nonnegative
    d = edge.to_dict()
    back = Certificate.from_dict(d, edge.policy, edge.mu)
    assert back.mu_nonnegative and back.checks(at)["lyapunov_measure"]
    # one ulp beyond: negative
    d["mu_min"] = float(np.nextafter(c.mu_min, -np.inf))
    assert not Certificate.from_dict(d).mu_nonnegative


def test_a_certificate_built_by_hand_is_not_ok_until_checked():
    """``ok`` is decided by :meth:`Certificate.passes`, never assumed: the same numbers given
    to the constructor without ``ok`` give a certificate that is not ok, and equal
    certificates of the same data compare equal (the arrays are not compared: an element-wise
    comparison has no single truth value) and print without their n-long arrays."""
    _, mdp, V, theta, c = _exact_optimum()
    numbers = {f.name: getattr(c, f.name) for f in fields(Certificate)
               if f.name not in ("ok", "failures")}
    assert not Certificate(**numbers).ok
    c = certify(mdp, 1.5, V, theta, EXACT, bound=True, spectral=True)  # no NaN field
    again = certify(mdp, 1.5, V.copy(), theta.copy(), EXACT, bound=True, spectral=True)
    assert again.policy is not c.policy and c.spectral_radius == pytest.approx(0.0, abs=1e-12)
    assert again == c
    back = Certificate.from_dict(c.to_dict(), c.policy.copy(), c.mu.copy(),
                                 c.bound.V_lower.copy(), c.bound.V_upper.copy())
    assert back == c
    text = repr(c)
    assert not any(f" {name}=" in text for name in ("policy", "mu", "bound")), text
    assert " mu_min=" in text  # (the scalars are there)


def test_a_value_beyond_double_precision_is_an_infinite_cost_and_a_failed_certificate():
    """overflowing_chain at gamma 1e78: box 6's exact value exceeds 1e308, so m'V_u is +inf in
    double precision (never NaN), while box 1's value is exactly 1. certify_policy must return
    a failed certificate (no Lyapunov measure in double precision), not raise on the partly
    finite evaluation, and a caller's finite V is certified against the same infinite cost."""
    model = overflowing_chain()
    gamma = 1e78
    # exact: box 6 (index 5 of the restricted boxes) has value 1 + g + g^2 + g^3 + g^4
    assert sum(10 ** (78 * i) for i in range(5)) > 10 ** 312 > 2 ** 1024
    mdp = restrict(model)
    ev = evaluate(mdp, np.zeros(6, dtype=int), gamma)
    assert ev.V[0] == 1.0 and not np.all(np.isfinite(ev.V))
    c = certify_policy(model, np.zeros(7, dtype=int), gamma)
    assert not c.ok and "lyapunov_measure" in c.failures
    assert c.policy_objective == float("inf")
    theta = mdp.theta_from_policy(np.zeros(6, dtype=int), np.ones(6))
    c2 = certify(mdp, gamma, np.ones(6), theta)
    assert c2.policy_objective == float("inf") and c2.policy_gap == float("inf")
    assert not c2.ok


@pytest.mark.parametrize("scale", [1.0, 2.0 ** -60])
def test_tolerance_zero_still_rejects_a_wrong_objective(scale):
    """The same exact optimum with a dual V off by 2^-30 on box 2: the duality gap is then
    positive, the policy's (exact) cost differs from m'V, so the gap checks fail at tolerance 0
    while they pass at the default tolerance (relative, whatever the scale of the costs)."""
    model = two_direct_boxes((scale, 2 * scale), (3 * scale, 4 * scale))
    mdp = restrict(model)
    V = np.array([scale, 2 * scale * (1 - 2.0 ** -30)])
    theta = np.array([[1.0, 1.0], [0.0, 0.0]])
    c = certify(mdp, 1.5, V, theta, EXACT)
    assert not c.ok and {"duality_gap", "policy_gap"} <= set(c.failures)
    assert c.passes(Tolerances())[0]


# ----------------------------------------------------------------------------- verified.py
def _exact(x) -> Fraction:
    return Fraction(float(x))


def three_box_model():
    """Boxes 1-3 (box 0 the target) under two controls with inexact binary data (0.3, 0.7,
    ...): every float product and sum rounds, so a rounding bound left out shows. Control 0 is
    cheap and slow, control 1 dear and fast; the optimal policy mixes them."""
    P0 = np.array([[1.0, 0, 0, 0], [0.1, 0.6, 0.3, 0], [0, 0.3, 0.3, 0.4], [0.2, 0, 0.7, 0.1]])
    P1 = np.array([[1.0, 0, 0, 0], [0.7, 0.1, 0.2, 0], [0.3, 0, 0.1, 0.6], [0.6, 0.1, 0, 0.3]])
    G = np.array([[0.0, 0.3, 0.7, 1.1], [0.0, 1.3, 0.9, 2.1]])
    return lmc.TransferModel.from_matrices([P0, P1], G, [0], m=[1.0, 0.7, 1.3, 0.9])


def _exact_data(model, gamma):
    from problems import restricted_dense, solve_exact

    P1, G1, m1 = restricted_dense(model)
    n = m1.size
    g = Fraction(gamma)
    Pf = [[[_exact(P[i, j]) for j in range(n)] for i in range(n)] for P in P1]
    Gf = [[_exact(v) for v in row] for row in G1]

    def value(u):
        A = [[Fraction(int(i == j)) - g * Pf[u[i]][i][j] for j in range(n)] for i in range(n)]
        return solve_exact(A, [Gf[u[i]][i] for i in range(n)])

    values = {u: value(u) for u in itertools.product(range(len(P1)), repeat=n)}
    # V* is the componentwise smallest policy value (all closed loops here are transient)
    Vstar = [min(v[j] for v in values.values()) for j in range(n)]
    return Pf, Gf, [_exact(v) for v in m1], values, Vstar


@pytest.mark.parametrize("gamma", [1.0, 1.08])
def test_every_proved_bound_holds_exactly_for_every_policy_and_perturbation(gamma):
    """three_box_model, every policy u, its float value Vp perturbed by 0 and by relative
    1e-13 .. 1e-6 (both signs, so residuals of both signs and of rounding size): each bound of
    verify_bound holds in exact rational arithmetic (V* by brute force over the 8 policies):
    the residual bound R >= max |r|, the proved policy error >= max |V_u - Vp|, the enclosure
    V_lower <= V* <= V_upper, the objective interval around m'V*, the policy and objective gaps
    >= the exact ones, value_error >= max |V - V*|, delta <= min (I - B) x. And sharp: the
    policy error is at most R max(x) / delta (the documented crude bound)."""
    model = three_box_model()
    mdp = restrict(model)
    Pf, Gf, mf, values, Vstar = _exact_data(model, gamma)
    n = mdp.n
    g = Fraction(gamma)
    obj_star = sum(a * b for a, b in zip(mf, Vstar, strict=True))
    best = min(values, key=lambda w: sum(values[w]))
    assert values[best] == Vstar
    for u, Vu in values.items():
        ev = evaluate(mdp, np.array(u), gamma)
        proof = prove_transient(mdp, np.array(u), gamma)
        assert proof.verified
        x = [_exact(v) for v in proof.x]
        rows = [x[i] - g * sum(Pf[u[i]][i][j] * x[j] for j in range(n)) for i in range(n)]
        assert _exact(proof.delta) <= min(rows)
        for rel in (0.0, 1e-13, -1e-13, 1e-10, -1e-9, 1e-6, -1e-6):
            Vp = ev.V * (1 + rel)
            b = verify_bound(mdp, gamma, np.array(u), Vp)
            assert b.verified, (u, rel, b.message)
            Vpf = [_exact(v) for v in Vp]
            r = [Gf[u[i]][i] + g * sum(Pf[u[i]][i][j] * Vpf[j] for j in range(n)) - Vpf[i]
                 for i in range(n)]
            assert _exact(b.residual) >= max(abs(v) for v in r), (u, rel)
            err = max(abs(a - c) for a, c in zip(Vu, Vpf, strict=True))
            assert _exact(b.policy_error) >= err, (u, rel)
            assert b.policy_error <= b.residual * float(np.max(proof.x)) / proof.delta * (
                1 + 1e-12)
            for j in range(n):
                assert _exact(b.V_lower[j]) <= Vstar[j] <= _exact(b.V_upper[j]), (u, rel, j)
                assert _exact(b.V_upper[j]) >= Vu[j]
            lo, hi = b.objective_bounds
            assert _exact(lo) <= obj_star <= _exact(hi), (u, rel)
            assert _exact(b.policy_gap) >= max(a - c for a, c in zip(Vu, Vstar, strict=True))
            obj_u = sum(a * c for a, c in zip(mf, Vu, strict=True))
            assert _exact(b.objective_gap) >= obj_u - obj_star
            assert _exact(b.value_error) >= max(abs(a - c) for a, c in zip(Vpf, Vstar,
                                                                          strict=True))
            if b.objective_gap > 0:
                assert _exact(b.relative_gap) >= _exact(b.objective_gap) / obj_star
            _assert_sharp(b, u, rel, Vpf, r, Vstar, Pf, gamma, u == best)


def _assert_sharp(b, u, rel, Vpf, r, Vstar, Pf, gamma, optimal):
    """The bounds are also no looser than documented: box by box the proved |V_u - Vp| is
    about (I - B)^{-1} |r| (dense numpy, once the residual dominates rounding), the value
    error at most the true error plus the enclosure's width (V* lies in it), and the optimal
    policy's float reduced costs prove it optimal (lambda = 1) when Vp is accurate."""
    n = len(Vpf)
    B = gamma * np.array([[float(Pf[u[i]][i][j]) for j in range(n)] for i in range(n)])
    if abs(rel) >= 1e-9:
        e_ref = np.linalg.solve(np.eye(n) - B, np.abs([float(v) for v in r]))
        assert b.policy_error <= float(np.max(e_ref)) * (1 + 1e-3), (u, rel)
    true = max(abs(a - c) for a, c in zip(Vpf, Vstar, strict=True))
    width = float(np.max(b.V_upper - b.V_lower))
    assert b.value_error <= float(true) + width * (1 + 1e-9) + 1e-300, (u, rel)
    if optimal and abs(rel) <= 1e-10:
        assert b.lam == 1.0 and b.objective_gap == 0.0 and b.relative_gap == 0.0, (u, rel)


def test_one_box_that_keeps_its_mass_is_not_proved_transient():
    """One box (leak_chain) that stays with probability 1 at gamma 1.5: gamma P_u = 1.5, not
    transient (V_u = G / (1 - 1.5) < 0). Nothing may be proved, whatever n is; with stay
    probability 1/2 it is transient (1 - 0.75 = 1/4 > 0 exactly) and the bound real."""
    from problems import leak_chain

    mdp = restrict(leak_chain((1.0,)))
    proof = prove_transient(mdp, np.array([0]), 1.5)
    assert not proof.verified and not proof.delta > 0
    b = verify_bound(mdp, 1.5, np.array([0]), np.array([-2.0]))
    assert not b.verified and "NOT proved" in b.summary()
    ok = prove_transient(restrict(leak_chain((0.5,))), np.array([0]), 1.5)
    assert ok.verified and 0 < ok.delta <= 1.0  # (1 - 0.75) x with x = 4: exactly 1


def test_a_failed_bound_claims_nothing():
    """A bound that could not be proved (a closed loop that is not transient) claims no
    optimality: lambda 0 (not "the reduced costs prove optimality"), infinite gaps and errors,
    the interval of m'V* everything, no enclosure; its dict and summary say so."""
    from problems import leak_chain

    b = verify_bound(restrict(leak_chain((1.0,))), 1.5, np.array([0]), np.array([-2.0]))
    inf = float("inf")
    assert not b.verified and b.lam == 0.0
    assert (b.value_error, b.policy_error, b.policy_gap, b.objective_gap, b.relative_gap,
            b.residual) == (inf,) * 6
    assert b.objective_bounds == (-inf, inf) and b.V_lower is None and b.V_upper is None
    assert VerifiedBound.from_dict(b.to_dict()).to_dict() == b.to_dict()


def test_values_that_are_not_finite_are_refused_by_name():
    """A finite policy value with a non-finite certified V (and the reverse): not verified,
    and the reason names the values (not an overflow of the bound)."""
    model = two_direct_boxes((1.0, 2.0), (3.0, 4.0))
    mdp = restrict(model)
    u = np.array([0, 0])
    for Vp, V in ((np.array([1.0, 2.0]), np.array([np.nan, 2.0])),
                  (np.array([1.0, np.inf]), np.array([1.0, 2.0]))):
        b = verify_bound(mdp, 1.5, u, Vp, V)
        assert not b.verified and "not finite" in b.message, b.message


def test_bounds_and_proofs_compare_equal_and_print_without_their_arrays():
    """Two bounds of the same data are equal (their enclosure arrays are not compared: an
    element-wise comparison has no single truth value), and their repr leaves out the arrays
    (V_lower, V_upper; the proof's policy and x)."""
    model = three_box_model()
    mdp = restrict(model)
    u = np.array([1, 0, 1])
    V = evaluate(mdp, u, 1.0).V
    a, b = verify_bound(mdp, 1.0, u, V), verify_bound(mdp, 1.0, u, V.copy())
    assert a.V_lower is not b.V_lower and a == b
    assert "V_lower=" not in repr(a) and "V_upper=" not in repr(a)
    p = prove_transient(mdp, u, 1.0)
    text = repr(p)
    assert not any(f"{c}{name}=" in text for c in "( " for name in ("policy", "x")), text
    assert "delta=" in text


def test_the_bound_reuses_the_chains_kept_factorization(monkeypatch):
    """After evaluate, verify_bound solves with the evaluation's own ClosedLoopSystem (kept on
    the chain): no second I - gamma P_u is assembled, and the bound is the same as one made
    after the chain forgot its evaluations (where it must assemble its own)."""
    import lmcontrol.mdp.verified as verified

    model = three_box_model()
    mdp = restrict(model)
    u = np.array([0, 1, 1])
    ev = evaluate(mdp, u, 1.0)
    made = []
    real = verified.ClosedLoopSystem

    def counting(*args, **kwargs):
        made.append(args)
        return real(*args, **kwargs)

    monkeypatch.setattr(verified, "ClosedLoopSystem", counting)
    kept = verify_bound(mdp, 1.0, u, ev.V)
    assert made == []
    mdp.forget_evaluations()
    fresh = verify_bound(mdp, 1.0, u, ev.V)
    assert len(made) == 1 and fresh == kept


def test_a_sum_over_many_boxes_keeps_the_optimum_inside_its_interval():
    """50 boxes straight to the target at cost 1 (two controls, the other at cost 2): V* = 1
    on every box exactly, m'V* = 50, the float evaluation exact. The proved interval of m'V*
    must contain 50 exactly, though its ends are rounded sums of 50 terms (whose rounding
    bound is far wider than the enclosure of V*)."""
    N = 51
    P = np.zeros((N, N))
    P[:, 0] = 1.0
    G = np.vstack([np.r_[0.0, np.ones(N - 1)], np.r_[0.0, 2 * np.ones(N - 1)]])
    model = lmc.TransferModel.from_matrices([P, P.copy()], G, [0])
    mdp = restrict(model)
    u = np.zeros(N - 1, dtype=int)
    ev = evaluate(mdp, u, 1.5)
    assert np.all(ev.V == 1.0)
    b = verify_bound(mdp, 1.5, u, ev.V)
    lo, hi = b.objective_bounds
    assert b.verified and b.lam == 1.0
    assert _exact(lo) <= 50 <= _exact(hi)
    assert hi - lo <= 1e-11 * 50


def _through_a_transition(direct: float):
    """Box 2 goes to the target at cost 1 (control 0) or 2 (control 1). Box 1: control 0 to
    the target at cost ``direct``, control 1 to box 2 at cost 1. The restricted chain."""
    P0 = np.array([[1.0, 0, 0], [1, 0, 0], [1, 0, 0]])
    P1 = np.array([[1.0, 0, 0], [0, 0, 1], [1, 0, 0]])
    G = np.array([[0.0, direct, 1], [0, 1, 2]])
    return restrict(lmc.TransferModel.from_matrices([P0, P1], G, [0]))


def test_lambda_is_the_smallest_ratio_through_a_transition():
    """:func:`_through_a_transition` with direct cost 4. For u = (0, 0) at gamma 1.5,
    exactly: V_u = (4, 1), the reduced cost of control 1 on box 1 is s = 1 + 1.5 V_2 - 4 =
    -1.5, so eta = 1.5 and lambda = G / (G + eta) = 1 / 2.5 = 0.4 (rounded down); V* = (2.5,
    1)."""
    mdp = _through_a_transition(4.0)
    u = np.array([0, 0])
    b = verify_bound(mdp, 1.5, u, evaluate(mdp, u, 1.5).V)
    assert b.verified and 0.4 * (1 - 1e-12) <= b.lam <= 0.4
    assert _exact(b.V_lower[0]) <= Fraction(5, 2) and _exact(b.V_lower[1]) <= 1
    assert b.V_lower[0] >= 1.6 * (1 - 1e-12)  # lambda * 4
    best = verify_bound(mdp, 1.5, np.array([1, 0]), np.array([2.5, 1.0]))
    assert best.lam == 1.0 and _exact(best.objective_bounds[0]) <= Fraction(7, 2)


def test_the_policy_gap_uses_the_exact_one_minus_lambda():
    """As in the test above with box 1's direct cost 2.75: eta = 0.25 and lambda = 1 / 1.25 =
    0.8 (rounded down). For lambda in [1/2, 1], 1 - lambda is exact in floating point
    (Sterbenz; checked in rationals), so the policy gap is ``(1 - lambda) max V_upper``
    rounded up once, and the objective gap likewise from the upper end of the objective's
    interval: no second rounding of 1 - lambda. Both are checked against exact rationals."""
    from lmcontrol.mdp.rounding import up

    mdp = _through_a_transition(2.75)
    u = np.array([0, 0])
    b = verify_bound(mdp, 1.5, u, evaluate(mdp, u, 1.5).V)
    assert b.verified and 0.8 * (1 - 1e-12) <= b.lam < 0.8
    one_minus = 1.0 - b.lam
    assert Fraction(one_minus) == 1 - Fraction(b.lam)  # exact
    assert b.policy_gap == float(up(one_minus * float(np.max(b.V_upper))))
    assert b.objective_gap == float(up(one_minus * b.objective_bounds[1]))
    # the true gap of u: m'(V_u - V*) = 2.75 - 2.5 = 0.25, inside the proved one
    assert Fraction(1, 4) <= _exact(b.objective_gap)


@pytest.mark.parametrize("gamma", [2.0 * (1 - 1e-12), 2.0 * (1 - 1e-9)])
def test_delta_is_the_smallest_row_near_the_singular_gamma(gamma):
    """Box 1 stays with probability 1/2, box 2 moves to box 1; gamma a hair below the singular
    2: x of (I - B) x = 1 is ~1e12 and the float solve leaves rows of (I - B) x that differ
    visibly. The proved delta must be below the smallest row, in exact arithmetic."""
    P = np.array([[1.0, 0, 0], [0.5, 0.5, 0], [0, 1, 0]])
    mdp = restrict(lmc.TransferModel.from_matrices([P], np.ones((1, 3)), [0]))
    proof = prove_transient(mdp, np.array([0, 0]), gamma)
    assert proof.verified == (proof.delta > 0)
    g = Fraction(gamma)
    x = [_exact(v) for v in proof.x]
    rows = [x[0] - g * Fraction(1, 2) * x[0], x[1] - g * x[0]]
    if np.isfinite(proof.delta):
        assert _exact(proof.delta) <= min(rows)


# ----------------------------------------------------------------------------- evaluate.py
def test_evaluations_are_frozen_and_a_hand_built_one_did_no_iterations():
    """A kept evaluation is shared by every caller on the chain, so it cannot be changed (nor
    its expansion to all boxes); one built by hand is an LU evaluation with no BiCGSTAB
    iterations, no message and no system (the documented defaults), and its repr leaves the
    system out."""
    from dataclasses import FrozenInstanceError

    from lmcontrol.mdp.evaluate import Evaluation, evaluate_policy

    model = three_box_model()
    ev = evaluate(restrict(model), np.array([0, 1, 1]), 1.0)
    with pytest.raises(FrozenInstanceError):
        ev.transient = False  # type: ignore[misc]
    pe = evaluate_policy(model, np.array([-1, 0, 1, 1]), 1.0)
    with pytest.raises(FrozenInstanceError):
        pe.objective = 0.0  # type: ignore[misc]
    hand = Evaluation(ev.policy, 1.0, ev.V, ev.mu, True, ev.rho_bound)
    assert (hand.solver, hand.iterations, hand.message, hand.system) == ("lu", 0, "", None)
    assert "system=" not in repr(ev) and "rho_bound=" in repr(ev)


@pytest.mark.parametrize(("a", "b"), [(0.53, 0.6), (0.55, 0.7), (0.53, 0.9)])
def test_a_loop_that_never_leaks_is_not_transient_where_its_ratio_rounds_to_one(a, b):
    """Boxes 1 and 2 pass their mass between them and never reach the target: rows (a, 1 - a)
    and (1 - b, b), which sum to 1 exactly in the stored floats (checked in rationals), so
    gamma P_u = P_u is stochastic and rho = 1 at gamma 1: not transient. Rounding leaves the LU
    nonsingular and the Collatz-Wielandt ratio of the positive mu exactly 1.0: a bound of 1
    proves nothing, and it is reported as computed (mu > 0: not a nonpositive entry). Box 3
    feeds box 1 and receives nothing: its mu is its measure 0.5 exactly."""
    P = np.array([[1.0, 0, 0, 0], [0, a, 1 - a, 0], [0, 1 - b, b, 0], [0, 1, 0, 0]])
    assert all(sum(Fraction(float(v)) for v in row) == 1 for row in P)
    model = lmc.TransferModel.from_matrices([P], np.ones((1, 4)), [0], m=[1, 1, 1, 0.5])
    ev = evaluate(restrict(model), np.zeros(3, dtype=int), 1.0)
    assert np.all(ev.mu > 0) and ev.mu[2] == 0.5
    assert not ev.transient and ev.rho_bound == 1.0
    assert "Collatz-Wielandt bound 1 >= 1" in ev.message


def test_one_box_gets_its_exact_collatz_wielandt_bound():
    """One box staying with probability q at gamma: gamma P_u = gamma q, and the ratio
    (B' mu) / mu is exactly that number (one box: no rounding but the product's); q = 1 at
    gamma 1.5 is not transient (mu = 1 / (1 - 1.5) = -2 < 0), whatever the number of boxes."""
    from problems import leak_chain

    ev = evaluate(restrict(leak_chain((0.5,))), np.array([0]), 1.5)
    assert ev.transient and ev.rho_bound == 0.75 and ev.mu[0] == 4.0
    bad = evaluate(restrict(leak_chain((1.0,))), np.array([0]), 1.5)
    assert bad.mu[0] == -2.0 and not bad.transient and bad.rho_bound == float("inf")
    assert "nonpositive entry" in bad.message


def test_a_closed_loop_that_keeps_its_mass_and_overflows_is_not_transient():
    """One box that keeps all its mass at gamma 1.5, at cost 1e308: V_u = 1e308 / (1 - 1.5)
    overflows, mu = -2 (no Lyapunov measure), rho(gamma P_u) = 1.5. The non-finite solve
    must not be taken for transience (only a nilpotent loop is transient there)."""
    from problems import leak_chain

    ev = evaluate(restrict(leak_chain((1.0,), G=(1e308,))), np.array([0]), 1.5)
    assert not np.all(np.isfinite(ev.V)) and not ev.transient
    assert ev.rho_bound == float("inf")


def test_a_two_step_chain_at_a_huge_gamma_is_transient_though_its_ratio_rounds_to_one():
    """Box 2 -> box 1 -> target: nilpotent, rho(gamma P_u) = 0 at every gamma. At gamma = 1e17
    mu = (1 + gamma, 1) and box 1's ratio gamma / (1 + gamma) rounds to exactly 1.0 (gamma >
    2^53): the structural fact still proves transience, with bound 0."""
    P = np.array([[1.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    mdp = restrict(lmc.TransferModel.from_matrices([P], np.ones((1, 3)), [0]))
    gamma = 1e17
    assert float(gamma / (1 + gamma)) == 1.0
    ev = evaluate(mdp, np.zeros(2, dtype=int), gamma)
    assert ev.transient and ev.rho_bound == 0.0
    np.testing.assert_array_equal(ev.V, [1.0, 1.0 + gamma])


@pytest.mark.parametrize(("gamma", "what"), [(2.0, "cost"), (2.0, "measure"), (1e78, "both"),
                                             (1e300, "both")])
def test_a_nilpotent_loop_whose_values_overflow_says_so(gamma, what):
    """Box 1 -> target; box 2 -> target; box 3 -> box 2 (nilpotent: rho(gamma P_u) = 0), at
    cost 1 and measure 1 but for one entry of 1e308. At gamma 2 with cost 1e308 on box 2,
    V_3 = 1 + 2e308 overflows while V_1 = 1 and mu = (1, 1 + gamma, 1) stay finite; with
    measure 1e308 on box 3, mu_2 = 1 + 2e308 overflows while V = (1, 1, 3) stays finite; at
    gamma 1e78 the deep chain of overflowing_chain overflows in both. Each evaluation is
    transient and its message names the overflow (an evaluation with a non-finite part never
    passes as a plain one). Where mu is finite its own Collatz-Wielandt ratio is the bound
    (computed here: mu = (1, 3, 1), inflow (0, 2, 0), ratio 2/3), as for a finite value; where
    it is not, nilpotency gives 0."""
    P = np.array([[1.0, 0, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0]])
    if what == "cost":
        model = lmc.TransferModel.from_matrices([P], np.array([[0.0, 1.0, 1e308, 1.0]]), [0])
    elif what == "measure":
        model = lmc.TransferModel.from_matrices([P], np.ones((1, 4)), [0],
                                                m=[1.0, 1.0, 1.0, 1e308])
    else:
        model = overflowing_chain()
    mdp = restrict(model)
    ev = evaluate(mdp, np.zeros(mdp.n, dtype=int), gamma)
    if what == "cost":
        assert ev.V[0] == 1.0 and not np.all(np.isfinite(ev.V))
        np.testing.assert_array_equal(ev.mu, [1.0, 3.0, 1.0])
    elif what == "measure":
        np.testing.assert_array_equal(ev.V, [1.0, 1.0, 3.0])
        assert ev.mu[0] == 1.0 and not np.all(np.isfinite(ev.mu))
    assert ev.transient and ev.rho_bound == (2.0 / 3.0 if what == "cost" else 0.0)
    assert "overflow double precision" in ev.message
    assert ("nilpotent" in ev.message) == (ev.rho_bound == 0.0)


def test_a_guess_from_another_chain_is_ignored():
    """BiCGSTAB (method "krylov") started from a guess of the wrong size (another model's
    evaluation) ignores it, and from a good guess agrees: both equal the LU evaluation."""
    from problems import leak_chain

    model = three_box_model()
    mdp = restrict(model)
    u = np.array([1, 0, 1])
    ref = evaluate(mdp, u, 1.0, method="lu")
    other = evaluate(restrict(leak_chain((0.5,))), np.array([0]), 1.0)
    for guess in (other, ref):
        mdp.forget_evaluations()
        ev = evaluate(mdp, u, 1.0, guess=guess, method="krylov")
        np.testing.assert_allclose(ev.V, ref.V, rtol=1e-12)
        np.testing.assert_allclose(ev.mu, ref.mu, rtol=1e-12)
        assert ev.transient


# ----------------------------------------------------------------------------- linsolve.py
def _random_system(n, seed=0):
    rng = np.random.default_rng(seed)
    A = np.eye(n) * 3 + rng.uniform(-1, 1, (n, n)) * (rng.random((n, n)) < 0.2)
    return A, rng.uniform(-1, 1, n)


@pytest.mark.parametrize("n", [30, 60])
def test_bicgstab_meets_its_stopping_rule_in_few_iterations(n):
    """BiCGSTAB on a well-conditioned nonsymmetric system (diagonal 3, 20 % entries in
    [-1, 1]): it stops with ||b - A x||_2 <= rtol ||b||_2 (its documented rule; residual
    recomputed here) after far fewer than n iterations (17 and 29 for n = 30, 60: a slack of
    a third), agrees with numpy.linalg.solve, honours maxiter, and restarts from a start
    vector (the exact solution: done in one step)."""
    import scipy.sparse as sp

    from lmcontrol.mdp.linsolve import bicgstab

    A, b = _random_system(n)
    As = sp.csr_matrix(A)
    x, it = bicgstab(As, b, None, 1e-13, 500)
    assert np.linalg.norm(b - A @ x) <= 1e-13 * np.linalg.norm(b)
    assert 0 < it <= {30: 23, 60: 39}[n]
    ref = np.linalg.solve(A, b)
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-11 * np.max(np.abs(ref)))
    _, capped = bicgstab(As, b, None, 1e-13, 5)
    assert capped == 5
    x1, one = bicgstab(As, b, ref, 1e-10, 500)
    assert one == 1 and np.linalg.norm(b - A @ x1) <= 1e-10 * np.linalg.norm(b)


def test_the_closed_loop_solves_and_their_transposes_agree_with_numpy():
    """ClosedLoopSystem of three_box_model at gamma 1.08 (ill-conditioned, rho 0.995): the LU
    with 0, 1, 2 refinement steps and BiCGSTAB, for A and A', against dense numpy; BiCGSTAB's
    answer passes the documented acceptance max |b - A x| <= 1e-14 (max |b| + max |x|)."""
    from lmcontrol.mdp.linsolve import RESIDUAL_TOL, ClosedLoopSystem

    model = three_box_model()
    mdp = restrict(model)
    u = np.array([0, 0, 0])
    gamma = 1.08
    P1 = [Pa.toarray()[1:, 1:] for Pa in model.P]
    A = np.eye(3) - gamma * np.stack([P1[a][j] for j, a in enumerate(u)])
    b = np.array([0.3, 0.7, 1.1])
    for trans, M in ((False, A), (True, A.T)):
        ref = np.linalg.solve(M, b)
        system = ClosedLoopSystem(mdp, u, gamma, method="krylov")
        x = system.krylov(b, trans=trans)
        assert x is not None
        assert np.max(np.abs(b - M @ x)) <= RESIDUAL_TOL * (np.max(np.abs(b)) + np.max(np.abs(x)))
        np.testing.assert_allclose(x, ref, rtol=1e-12)
        for refine in (0, 1, 2):
            np.testing.assert_allclose(system.lu(b, refine, trans=trans), ref, rtol=1e-12)
        np.testing.assert_allclose(system.solve(b, trans=trans), ref, rtol=1e-12)


def test_a_singular_closed_loop_fails_both_ways():
    """Two boxes that pass their mass between them with dyadic probabilities at gamma 1: I -
    gamma P_u is exactly singular and (I - P_u) x = 1 has no solution. BiCGSTAB's answer is
    not accepted (None), the LU raises, as documented, and the evaluation is not transient."""
    from lmcontrol.mdp.linsolve import ClosedLoopSystem

    P = np.array([[1.0, 0, 0], [0, 0.5, 0.5], [0, 0.25, 0.75]])
    mdp = restrict(lmc.TransferModel.from_matrices([P], np.ones((1, 3)), [0]))
    u = np.zeros(2, dtype=int)
    assert ClosedLoopSystem(mdp, u, 1.0, method="krylov").krylov(np.ones(2)) is None
    with pytest.raises(RuntimeError):
        ClosedLoopSystem(mdp, u, 1.0, method="lu").solve(np.ones(2), trans=True)
    # and the evaluation: not transient (rho = 1), said to be singular
    ev = evaluate(mdp, u, 1.0)
    assert not ev.transient and ev.rho_bound == float("inf") and "singular" in ev.message


def test_a_system_belongs_only_to_its_own_chain_policy_and_gamma():
    from lmcontrol.mdp.linsolve import ClosedLoopSystem

    model = three_box_model()
    mdp = restrict(model)
    u = np.array([0, 1, 0])
    system = ClosedLoopSystem(mdp, u, 1.0)
    assert system.belongs_to(mdp, u.copy(), 1.0)
    assert not system.belongs_to(mdp, np.array([0, 1, 1]), 1.0)
    assert not system.belongs_to(mdp, u, 1.0 + 2 ** -52)
    other = restrict(lmc.TransferModel.from_matrices(list(model.P), model.G, [0],
                                                     m=model.m))
    assert other is not mdp and not system.belongs_to(other, u, 1.0)


def test_the_method_thresholds_are_where_documented():
    """BiCGSTAB first from ITERATIVE_MIN boxes on (the resolvent) and from
    SHIFTED_ITERATIVE_MIN on (the shifted system) while the relative shift is at least
    KRYLOV_SHIFT (or unknown); a nearly singular resolvent uses the LU wherever the shifted
    solves would."""
    from lmcontrol.mdp import linsolve as ls

    assert ls.use_krylov(ls.ITERATIVE_MIN) and not ls.use_krylov(ls.ITERATIVE_MIN - 1)
    big = ls.SHIFTED_ITERATIVE_MIN
    assert ls.use_krylov(big, shifted=True) and not ls.use_krylov(big - 1, shifted=True)
    assert ls.use_krylov(big, shifted=True, rel_shift=ls.KRYLOV_SHIFT)
    assert not ls.use_krylov(big, shifted=True, rel_shift=ls.KRYLOV_SHIFT / 2)
    assert not ls.use_krylov(ls.ITERATIVE_MIN, shifted=True)
    assert ls.near_singular_method(big - 1) == "lu" and ls.near_singular_method(big) == "auto"


@pytest.mark.parametrize("rel", [1e-2, 1e-4, 1e-12])
def test_the_shifted_solves_are_positive_and_right_with_either_method(rel):
    """(s I - P) z = b with s = rho(P) (1 + rel) (P random, substochastic, 40 boxes; rho by
    dense eigenvalues): BiCGSTAB (forced on, as on large models) or, where it cannot meet
    the check (rel 1e-12), the LU: z > 0 for b > 0 (an M-matrix) and the residual below
    1e-10 max b (BiCGSTAB's acceptance; for the LU a backward-stable residual), for a first
    solve and a warm-started second one."""
    import scipy.sparse as sp

    from lmcontrol.mdp.linsolve import ShiftedSystem

    rng = np.random.default_rng(0)
    n = 40
    P = rng.random((n, n)) * (rng.random((n, n)) < 0.3)
    P = 0.95 * P / P.sum(axis=1, keepdims=True)
    s = float(np.max(np.abs(np.linalg.eigvals(P)))) * (1 + rel)
    system = ShiftedSystem(sp.csr_matrix(P), s, rel)
    assert not system.krylov  # 40 boxes: the LU; forced on below
    system.krylov = True
    M = s * np.eye(n) - P
    for scale in (1.0, 3.0):
        b = scale * (rng.random(n) + 0.1)
        z = system.solve(b)
        assert np.all(z > 0)
        # BiCGSTAB's own acceptance; the LU: a backward-stable residual (z ~ 1e12 at rel 1e-12)
        slack = 1e-10 * np.max(b) if rel >= 1e-4 else 1e-13 * np.max(np.abs(M) @ z)
        assert np.max(np.abs(b - M @ z)) <= slack
    assert system.uses == 2
    assert system.krylov == (rel >= 1e-4)


def test_a_boolean_policy_of_one_box_is_refused():
    """A policy is control indices: ``[True]`` (or ``[False]``) on a one-box chain is refused
    by name, as on larger chains, not read as control 1 (or 0)."""
    from problems import leak_chain

    from lmcontrol.errors import InputError

    mdp = restrict(leak_chain((0.5, 0.25)))
    for bad in (np.array([True]), np.array([False])):
        with pytest.raises(InputError, match="policy"):
            evaluate(mdp, bad, 1.5)
    assert evaluate(mdp, np.array([1]), 1.5).V[0] == pytest.approx(1 / (1 - 0.375))


@pytest.mark.parametrize("method", ["auto", "krylov"])
@pytest.mark.parametrize("m2", [1e-300, 1e-20])
def test_a_tiny_measure_entry_does_not_hide_transience_of_a_lopsided_loop(m2, method):
    """Box 1 -> box 2 with probability 0.99, box 2 -> box 1 with probability 0.001 (the rest
    to the target): rho(P_u) = sqrt(0.99 * 0.001) ~ 0.031 at gamma 1 (dense eigenvalues).
    With m_2 = 1e-300 (or 1e-20) box 2's Collatz-Wielandt ratio of mu, 1 - m_2 / mu_2, rounds
    to 1.0; the proof is then made with x = (I - gamma P_u')^-1 1 (the transposed system:
    ratios 1 - 1 / x_j, here at most 0.498), not with (I - gamma P_u)^-1 1, whose ratio on
    box 2 is 0.99 x_1 / x_2 ~ 1.98 for this lopsided loop. With the LU (small models) and
    with BiCGSTAB (as on large ones)."""
    P = np.array([[1.0, 0, 0], [0.01, 0, 0.99], [0.999, 0.001, 0]])
    assert np.max(np.abs(np.linalg.eigvals(P[1:, 1:]))) == pytest.approx(np.sqrt(0.99e-3))
    model = lmc.TransferModel.from_matrices([P], np.ones((1, 3)), [0], m=[1.0, 1.0, m2])
    ev = evaluate(restrict(model), np.zeros(2, dtype=int), 1.0, method=method)
    assert ev.solver == ("lu" if method == "auto" else "krylov")
    x = np.linalg.solve(np.eye(2) - P[1:, 1:].T, np.ones(2))
    assert ev.transient and ev.rho_bound == pytest.approx(float(np.max(1 - 1 / x)), rel=1e-12)


@pytest.mark.parametrize("k", [1e-12, 1e-14, 3e-15])
@pytest.mark.parametrize("rel", [0.0, 1e-6])
def test_the_bound_stays_sound_where_the_solve_is_far_from_exact(k, rel):
    """Box 1 stays with probability 1/2 (cost 0.3), box 2 moves to box 1 (cost 0.7), at gamma
    = 2 (1 - k): I - B is nearly singular, x of (I - B) x = 1 is ~1 / k, and the float solve
    leaves rows of (I - B) x as far as 1/2 from 1 (delta ~ 0.5 at k = 3e-15), so the
    corrections of the enclosure (tau x, 1 / delta) are large, not rounding-level. Exactly
    (one control: V* = V_u = (0.3 / (1 - g/2), 0.7 + g V_1)): the proved error covers
    |V_u - Vp|, the enclosure contains V_u, and delta is below every row of (I - B) x."""
    P = np.array([[1.0, 0, 0], [0.5, 0.5, 0], [0, 1, 0]])
    mdp = restrict(lmc.TransferModel.from_matrices([P], np.array([[0.0, 0.3, 0.7]]), [0]))
    u = np.zeros(2, dtype=int)
    gamma = 2.0 * (1 - k)
    proof = prove_transient(mdp, u, gamma)
    assert proof.verified
    g = Fraction(gamma)
    x = [_exact(v) for v in proof.x]
    assert _exact(proof.delta) <= min(x[0] - g / 2 * x[0], x[1] - g * x[0])
    V1 = _exact(0.3) / (1 - g / 2)
    Vu = [V1, _exact(0.7) + g * V1]
    Vp = evaluate(mdp, u, gamma).V * (1 + rel)
    b = verify_bound(mdp, gamma, u, Vp)
    assert b.verified
    assert _exact(b.policy_error) >= max(abs(a - _exact(c)) for a, c in zip(Vu, Vp, strict=True))
    for j in range(2):
        assert _exact(b.V_lower[j]) <= Vu[j] <= _exact(b.V_upper[j])


def test_a_model_without_costs_has_every_gap_exactly_zero():
    """G = 0: V* = 0 exactly (V = 0 is dual feasible and every feasible V is <= V_u = 0), so a
    transient policy is exactly optimal: every gap and the residual of V_u = 0 are exactly 0,
    lambda 1, the interval of m'V* is [0, 0], and the errors are those of the floats given
    (max |Vp|, max |V|)."""
    from problems import chain_model

    mdp = restrict(chain_model().replace(G=np.zeros((2, 3))))
    u = np.array([0, 0])
    b = verify_bound(mdp, 1.5, u, np.array([0.0, 2.0 ** -40]), np.array([3e-9, 0.0]))
    assert b.verified and b.lam == 1.0
    assert (b.policy_gap, b.objective_gap, b.relative_gap, b.residual) == (0.0,) * 4
    assert b.objective_bounds == (0.0, 0.0)
    assert b.policy_error == 2.0 ** -40 and b.value_error == 3e-9
    np.testing.assert_array_equal(b.V_lower, [0.0, 0.0])
    np.testing.assert_array_equal(b.V_upper, [0.0, 0.0])


# ----------------------------------------------------------------------------- farkas.py
def test_repair_keeps_a_verified_candidate_and_never_flips_a_negative_one():
    """Box 1 stays under both controls (trapped), box 2 goes to the target: at gamma 1.5,
    w = (1, -1/2) is a Farkas vector (1.5 w_1 >= w_1, 0 >= w_2, m'w = 1/2 > 0; exact), and so
    is its thresholded copy (1, 0). repair_farkas returns the verified candidate itself (scaled
    by a power of two), not a copy; a candidate without positive entries, (-1, -1/2) (m'w < 0:
    no proof), is returned as checked, not divided by its negative maximum into (2, 1)."""
    from lmcontrol.mdp import repair_farkas
    from lmcontrol.mdp.farkas import check_farkas

    P = np.array([[1.0, 0, 0], [0, 1, 0], [1, 0, 0]])
    mdp = restrict(lmc.TransferModel.from_matrices([P, P], np.ones((2, 3)), [0]))
    w = np.array([1.0, -0.5])
    assert check_farkas(mdp, 1.5, w).verified
    assert check_farkas(mdp, 1.5, np.array([1.0, 0.0])).verified
    fixed = repair_farkas(mdp, 1.5, w)
    assert fixed.verified
    np.testing.assert_array_equal(fixed.w, [0.5, -0.25])
    negative = np.array([-1.0, -0.5])
    first = check_farkas(mdp, 1.5, negative)
    back = repair_farkas(mdp, 1.5, negative)
    assert not back.verified and back.violation == first.violation == float("inf")
    np.testing.assert_array_equal(back.w, first.w)
