"""Tests written for the survivors of the kernel's mutation runs (``benchmarks/mutation.py``,
issue 19; the survivors and why the remaining ones are equivalent: ``benchmarks/README.md``).

Each test checks real mathematics against an independent computation: exact rational
arithmetic (:mod:`fractions`) for the verified bound, brute force over every policy and dense
numpy eigenvalues and solves for the certificate, the evaluation and the spectral radius. They
are kept small (tiny models) because they run first for every mutant and in CI.
"""

from __future__ import annotations

import itertools
from fractions import Fraction

import numpy as np
import pytest
from problems import (
    brute_force_rho,
    chain_model,
    leak_chain,
    pick_gamma,
    random_model,
    restricted_dense,
    solve_exact,
)

import lmcontrol as lmc
from lmcontrol.mdp import certify, evaluate, restrict
from lmcontrol.mdp.certificate import Certificate
from lmcontrol.mdp.verified import prove_transient, verify_bound


# ----------------------------------------------------------------------------- references
def exact_value(model, gamma, u):
    """``V_u = (I - gamma P_u)^{-1} G_u`` in exact rationals (the stored floats taken exact)."""
    P1, G1, _ = restricted_dense(model)
    n = G1.shape[1]
    g = Fraction(gamma)
    A = [[Fraction(int(i == j)) - g * Fraction(float(P1[u[i]][i, j])) for j in range(n)]
         for i in range(n)]
    return solve_exact(A, [Fraction(float(G1[u[i], i])) for i in range(n)])


def dense_optimum(model, gamma):
    """``(V*, u*)`` by brute force over every policy with a transient closed loop (dense
    eigenvalues and solves): the componentwise smallest value, which the optimum is."""
    P1, G1, _ = restricted_dense(model)
    n = G1.shape[1]
    best = None
    for u in itertools.product(range(len(P1)), repeat=n):
        B = gamma * np.stack([P1[a][j] for j, a in enumerate(u)])
        if n and np.max(np.abs(np.linalg.eigvals(B))) >= 1:
            continue
        V = np.linalg.solve(np.eye(n) - B, G1[list(u), np.arange(n)])
        if best is None or V.sum() < best[0].sum():
            best = (V, np.array(u))
    return best


def two_direct_boxes(c0, c1):
    """Boxes 1 and 2 go straight to the target (box 0) under both controls, at cost
    ``c0[j]`` under control 0 and ``c1[j]`` under control 1: ``V*_j = min(c0_j, c1_j)`` and
    the value of any policy is its own cost, whatever gamma."""
    P = np.array([[1.0, 0, 0], [1, 0, 0], [1, 0, 0]])
    G = np.array([[0.0, *c0], [0.0, *c1]])
    return lmc.TransferModel.from_matrices([P, P.copy()], G, [0])


# ----------------------------------------------------------------------------- verified.py
@pytest.mark.parametrize("scale", [1.0, 1e-3])
def test_the_proved_lower_bound_of_a_suboptimal_policy_holds_exactly(scale):
    """lambda is the *smallest* ratio G / (G + eta) over the other controls (verified.py):
    with two boxes whose ratios differ (1/2 and 1/4), any larger lambda puts lambda V_u above
    V* on the second box, an unsound "proof". Checked exactly: V* = (1, 1) scale, V_u = (2, 4)
    scale; the bounds' documented formulas and their soundness (values below 1 at scale 1e-3:
    nothing may be clipped at 1)."""
    model = two_direct_boxes((scale, scale), (2 * scale, 4 * scale))
    mdp = restrict(model)
    u = np.array([1, 1])
    ev = evaluate(mdp, u, 1.5)
    b = verify_bound(mdp, 1.5, u, ev.V)
    assert b.verified
    Vstar = [Fraction(scale), Fraction(scale)]
    Vu = [Fraction(2 * scale), Fraction(4 * scale)]
    assert exact_value(model, 1.5, [0, 0]) == Vstar and exact_value(model, 1.5, [1, 1]) == Vu
    for j in range(2):
        assert Fraction(float(b.V_lower[j])) <= Vstar[j] <= Fraction(float(b.V_upper[j]))
        assert Fraction(float(b.V_upper[j])) >= Vu[j]
    lo, hi = b.objective_bounds
    assert Fraction(lo) <= 2 * Fraction(scale) <= Fraction(hi)
    assert Fraction(b.objective_gap) >= 4 * Fraction(scale)
    assert Fraction(b.policy_gap) >= 3 * Fraction(scale)
    assert 0.25 * (1 - 1e-12) <= b.lam <= 0.25  # min(1/2, 1/4), rounded down
    assert Fraction(b.value_error) >= 3 * Fraction(scale)  # |V_u - V*| = 3 scale on box 2
    # the documented formulas (module docstring of verified.py), up to outward rounding
    U = float(np.max(b.V_upper))
    assert b.policy_gap == pytest.approx(0.75 * U, rel=1e-12)
    assert b.objective_gap == pytest.approx(0.75 * hi, rel=1e-12)
    assert b.relative_gap == pytest.approx(b.objective_gap / lo, rel=1e-12)
    np.testing.assert_allclose(b.V_lower, 0.25 * ev.V, rtol=1e-12)
    assert b.value_error == pytest.approx(float(np.max(ev.V - b.V_lower)), rel=1e-12)
    assert lo == pytest.approx(0.25 * 6 * scale, rel=1e-12)
    assert hi == pytest.approx(6 * scale, rel=1e-12)


def test_a_lambda_above_one_half_gives_the_documented_gap():
    """Ratios 3/4 and 3/5: lambda = 3/5, the policy gap (1 - lambda) max V_u = 2 and the
    objective gap (1 - lambda) m'V_u = 3.6 >= the true 3 (exact), V_lower = lambda V_u."""
    model = two_direct_boxes((3.0, 3.0), (4.0, 5.0))
    mdp = restrict(model)
    u = np.array([1, 1])
    ev = evaluate(mdp, u, 2.0)
    b = verify_bound(mdp, 2.0, u, ev.V)
    assert b.verified and 0.6 * (1 - 1e-12) <= b.lam <= 0.6
    assert "lambda V_u is proved dual feasible" in b.message and "policy gap" in b.summary()
    assert b.policy_gap == pytest.approx(0.4 * 5, rel=1e-12)
    assert b.objective_gap == pytest.approx(0.4 * 9, rel=1e-12)
    assert Fraction(b.objective_gap) >= 3
    np.testing.assert_allclose(b.V_lower, [2.4, 3.0], rtol=1e-12)
    lo, hi = b.objective_bounds
    assert Fraction(lo) <= 6 <= Fraction(hi) and lo == pytest.approx(5.4, rel=1e-12)
    # the optimal policy: lambda = 1, no gap at all, V* enclosed to rounding
    best = verify_bound(mdp, 2.0, np.array([0, 0]), np.array([3.0, 3.0]))
    assert best.lam == 1.0 and best.objective_gap == 0.0 and best.policy_gap == 0.0
    assert best.relative_gap == 0.0 and best.value_error <= 1e-14
    assert best.objective_bounds[0] <= 6 <= best.objective_bounds[1]


@pytest.mark.parametrize("seed", [0, 2])
def test_transience_proofs_and_residual_bounds_hold_exactly_and_are_sharp(seed):
    """For every policy of a small model: the proved delta is a lower bound of min((I - B) x)
    in exact rationals for the x it reports, and within 1e-9 of it; for a transient policy the
    proved residual bound R covers the exact residual of its float value, and the proved
    |V_u - Vp| (policy_error) covers the exact error and is at most R max(x) / delta."""
    model = random_model(seed, 4, 2)
    mdp = restrict(model)
    gamma = 0.97 / brute_force_rho(model)
    P1, G1, _ = restricted_dense(model)
    n = mdp.n
    g = Fraction(gamma)
    proved = 0
    for w in itertools.product(range(mdp.M), repeat=n):
        u = np.array(w)
        proof = prove_transient(mdp, u, gamma)
        if not np.all(np.isfinite(proof.x)):
            assert not proof.verified
            continue
        x = [Fraction(float(v)) for v in proof.x]
        Pf = [[Fraction(float(P1[w[i]][i, j])) for j in range(n)] for i in range(n)]
        exact = min(x[i] - g * sum(Pf[i][j] * x[j] for j in range(n)) for i in range(n))
        if proof.verified or np.isfinite(proof.delta):
            assert Fraction(proof.delta) <= exact
            assert proof.delta >= float(exact) - 1e-9 * float(max(x))
        assert proof.verified == (proof.delta > 0 and min(x) >= 0)
        if not proof.verified:
            continue
        proved += 1
        ev = evaluate(mdp, u, gamma)
        b = verify_bound(mdp, gamma, u, ev.V)
        assert b.verified and b.delta == proof.delta
        Vp = [Fraction(float(v)) for v in ev.V]
        r = [Fraction(float(G1[w[i], i])) + g * sum(Pf[i][j] * Vp[j] for j in range(n)) - Vp[i]
             for i in range(n)]
        assert Fraction(b.residual) >= max(abs(v) for v in r)
        Vu = exact_value(model, gamma, list(w))
        assert Fraction(b.policy_error) >= max(abs(a - c) for a, c in zip(Vu, Vp, strict=True))
        # and no looser than documented: e <= max R x / delta
        assert b.policy_error <= b.residual * float(np.max(proof.x)) / proof.delta * (1 + 1e-12)
    assert proved


def test_the_value_enclosure_is_tight_box_by_box():
    """A value wrong by 1e-3 on one box only: the proved |V_u - Vp| is, box by box, about
    (I - B)^{-1} |r| (dense numpy, r the residual computed independently), so boxes that never
    reach the wrong one keep an enclosure at rounding level, and every box's enclosure holds
    exactly (Fractions)."""
    model = random_model(6, 6, 2)
    mdp = restrict(model)
    gamma = pick_gamma(model)
    u = lmc.solve(model, gamma, "pi").policy[model.nontarget]
    ev = evaluate(mdp, u, gamma)
    B, g, _ = _dense_closed_loop(model, u, gamma)
    reach = np.linalg.matrix_power(np.eye(mdp.n) + (B > 0), mdp.n) > 0  # j reaches k
    k = int(np.argmin(reach.sum(axis=0)))  # the box reached by the fewest
    assert not reach[:, k].all()
    Vp = ev.V.copy()
    Vp[k] += 1e-3 * float(np.max(np.abs(ev.V)))
    bnd = verify_bound(mdp, gamma, u, Vp)
    assert bnd.verified
    r = np.abs(g + B @ Vp - Vp)
    e_ref = np.linalg.solve(np.eye(mdp.n) - B, r)
    e = np.maximum(bnd.V_upper - Vp, 0)
    scale = float(np.max(np.abs(ev.V)))
    assert np.all(e <= e_ref * (1 + 1e-6) + 1e-12 * scale), (e, e_ref)
    Vu = exact_value(model, gamma, [int(a) for a in u])
    for j in range(mdp.n):
        assert Fraction(float(bnd.V_upper[j])) >= Vu[j]
        assert abs(Vu[j] - Fraction(float(Vp[j]))) <= Fraction(bnd.policy_error)


def test_a_single_box_gets_a_real_bound():
    """One box, two controls (leak_chain): the suboptimal control's proved gap covers the
    exact one, V* = G / (1 - gamma q) is enclosed, and the optimum is proved exactly."""
    model = leak_chain((0.5, 0.25), G=(1.0, 3.0))
    mdp = restrict(model)
    gamma = 1.5
    # control 0: V = 1 / (1 - 0.75) = 4; control 1: V = 3 / (1 - 0.375) = 4.8
    for a, Va in ((0, Fraction(4)), (1, Fraction(24, 5))):
        assert exact_value(model, gamma, [a]) == [Va]
        b = verify_bound(mdp, gamma, np.array([a]), evaluate(mdp, np.array([a]), gamma).V)
        assert b.verified
        assert Fraction(float(b.V_lower[0])) <= 4 <= Fraction(float(b.V_upper[0]))
        assert Fraction(b.objective_gap) >= Va - 4 and Fraction(b.policy_error) >= 0
        if a == 1:
            assert b.lam < 1 and b.objective_gap > 0.8 and b.value_error > 0.8
        else:
            assert b.lam == 1 and b.objective_gap == 0


def test_a_free_better_control_gives_lambda_zero_and_an_honest_relative_gap():
    """Box 1 could reach the target at cost 0: lambda = 0 (G = 0 where eta > 0), the proved
    lower objective bound is 0, the relative gap inf, and the bounds still hold exactly."""
    model = two_direct_boxes((0.0, 1.0), (2.0, 4.0))
    mdp = restrict(model)
    u = np.array([1, 1])
    b = verify_bound(mdp, 1.5, u, evaluate(mdp, u, 1.5).V)
    assert b.verified and b.lam == 0.0 and b.objective_bounds[0] == 0.0
    assert b.relative_gap == float("inf")
    assert Fraction(b.objective_gap) >= 5 and Fraction(b.objective_bounds[1]) >= 1
    assert np.all(b.V_lower <= 0.0) and np.all(b.V_lower > -1e-300)  # lambda L = 0, rounded down


@pytest.mark.parametrize("gamma", [float(np.nextafter(2.0, 0.0)), 2.0 * (1 - 2e-16),
                                   2.0 * (1 - 1e-15), 2.0 * (1 - 1e-12)])
def test_a_proof_is_claimed_only_with_a_positive_delta(gamma):
    """Right below the singular gamma = 2 of a box that stays with probability 1/2: x of
    (I - B) x = 1 is huge and positive, and the rounding bound may leave delta <= 0; then
    nothing is claimed. A claimed proof has delta > 0, and delta <= min((I - B) x) exactly."""
    mdp = restrict(leak_chain((0.5,)))
    proof = prove_transient(mdp, np.array([0]), gamma)
    assert proof.verified == (proof.delta > 0)
    if np.all(np.isfinite(proof.x)):
        x = Fraction(float(proof.x[0]))
        exact = x - Fraction(gamma) * Fraction(1, 2) * x
        assert not proof.verified or Fraction(proof.delta) <= exact
    # two boxes: box 1 as above, box 2 moves to box 1; delta is the smallest row's bound
    P = np.array([[1.0, 0, 0], [0.5, 0.5, 0], [0, 1, 0]])
    mdp2 = restrict(lmc.TransferModel.from_matrices([P], np.ones((1, 3)), [0]))
    proof = prove_transient(mdp2, np.array([0, 0]), gamma)
    assert proof.verified == (proof.delta > 0)
    if proof.verified:
        x1, x2 = (Fraction(float(v)) for v in proof.x)
        g = Fraction(gamma)
        exact = min(x1 - g * x1 / 2, x2 - g * x1)
        assert Fraction(proof.delta) <= exact


def test_bounds_are_frozen_round_trip_and_refuse_malformed_input():
    """TransienceProof and VerifiedBound are frozen; a VerifiedBound survives to_dict /
    from_dict; a V of the wrong shape (even with the right V_policy) is refused; the summary
    says what was proved."""
    import dataclasses

    from lmcontrol.errors import InputError
    from lmcontrol.mdp.verified import VerifiedBound

    mdp = restrict(chain_model())
    u = np.array([0, 0])
    proof = prove_transient(mdp, u, 1.5)
    b = verify_bound(mdp, 1.5, u, evaluate(mdp, u, 1.5).V)
    for obj, name in ((proof, "delta"), (b, "lam")):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(obj, name, 0.0)
    d = b.to_dict()
    assert VerifiedBound.from_dict(d, b.V_lower, b.V_upper).to_dict() == d
    older = VerifiedBound.from_dict({k: v for k, v in d.items() if k != "gamma"})  # optional
    assert np.isnan(older.gamma) and older.lam == b.lam
    for key, value in (("verified", 1), ("message", 3), ("lam", "one"), ("lam", True),
                       ("objective_bounds", [1.0]), ("objective_bounds", [True, 1.0]),
                       ("objective_bounds", [1.0, "2"]), ("surprise", 1.0)):
        bad = {**d, key: value}
        with pytest.raises(InputError):
            VerifiedBound.from_dict(bad)
    with pytest.raises(InputError):
        VerifiedBound.from_dict({k: v for k, v in d.items() if k != "delta"})
    with pytest.raises(InputError):
        VerifiedBound.from_dict(list(d.items()))
    with pytest.raises(InputError):
        verify_bound(mdp, 1.5, u, np.array([1.0, 2.5]), np.zeros(3))
    for bad in (np.array([0, 2]), np.array([-1, 0]), np.array([0.0, 0.0]), np.array([0])):
        with pytest.raises(InputError):  # M = 2 controls: index 2 is out of range
            verify_bound(mdp, 1.5, bad, np.array([1.0, 2.5]))
        with pytest.raises(InputError):
            prove_transient(mdp, bad, 1.5)
    assert b.summary().startswith("verified bound: max|V - V*| <=")
    assert "proved exactly optimal" in b.summary() and "exactly optimal" in b.message
    assert not verify_bound(mdp, 1.5, u, np.array([1.0, 2.5]), np.array([np.nan, 0.0])).verified
    failed = verify_bound(mdp, 1.5, np.array([1, 1]), np.zeros(2))
    assert "NOT proved" in failed.summary() and not failed.verified


# ----------------------------------------------------------------------------- certificate.py
def test_a_certificate_survives_its_dict_round_trip():
    model = random_model(1, 5, 2)
    sol = lmc.solve(model, 1.2, "pi")
    cert = sol.certificate
    d = cert.to_dict()
    back = Certificate.from_dict(d, cert.policy, cert.mu)
    assert back.to_dict() == d and back.ok == cert.ok


@pytest.mark.parametrize("edit", ["missing key", "extra key", "bool number", "not a dict",
                                  "tolerances", "labels", "ok type", "split"])
def test_a_malformed_certificate_dict_is_refused(edit):
    from lmcontrol.errors import InputError

    d = lmc.solve(chain_model(), 1.5, "pi").certificate.to_dict()
    if edit == "missing key":
        del d["max_split"]
    elif edit == "extra key":
        d["surprise"] = 1.0
    elif edit == "bool number":
        d["max_split"] = True
    elif edit == "not a dict":
        d = list(d.items())
    elif edit == "tolerances":
        d["tolerances"] = {**d["tolerances"], "extra": 1.0}
    elif edit == "labels":
        d["failures"] = [1]
    elif edit == "ok type":
        d["ok"] = 1
    elif edit == "split":
        d["multi_control_boxes"] = -1
    with pytest.raises(InputError):
        Certificate.from_dict(d)


# ----------------------------------------------------------------------------- evaluate.py
def _dense_closed_loop(model, u, gamma):
    P1, G1, m1 = restricted_dense(model)
    n = m1.size
    B = gamma * np.stack([P1[a][j] for j, a in enumerate(u)])
    return B, G1[list(u), np.arange(n)], m1


@pytest.mark.parametrize("method", ["lu", "krylov"])
@pytest.mark.parametrize("seed", [0, 3])
def test_every_policy_is_evaluated_as_dense_numpy_says(method, seed):
    """For every policy of a small model: transient exactly when the dense spectral radius is
    below one (clear cases), then V, mu as dense solves, rho_bound a Collatz-Wielandt bound
    (>= the dense spectral radius, = max (B' mu) / mu); otherwise not transient."""
    model = random_model(seed, 5, 2)
    gamma = 0.97 / brute_force_rho(model)  # the best policies transient, not all
    mdp = restrict(model)
    seen = {True: 0, False: 0}
    for u in itertools.product(range(mdp.M), repeat=mdp.n):
        u = np.array(u)
        B, g, m1 = _dense_closed_loop(model, u, gamma)
        rho = float(np.max(np.abs(np.linalg.eigvals(B))))
        mdp.forget_evaluations()
        ev = evaluate(mdp, u, gamma, method=method)
        if abs(rho - 1) < 1e-6:
            continue
        assert ev.transient == (rho < 1), (u, rho, ev.message)
        seen[ev.transient] += 1
        if rho < 1:
            I = np.eye(mdp.n)
            V = np.linalg.solve(I - B, g)
            mu = np.linalg.solve((I - B).T, m1)
            np.testing.assert_allclose(ev.V, V, rtol=1e-10, atol=0)
            np.testing.assert_allclose(ev.mu, mu, rtol=1e-10, atol=0)
            assert ev.rho_bound >= rho * (1 - 1e-12)
            assert ev.rho_bound == pytest.approx(float(np.max(B.T @ mu / mu)), rel=1e-9)
            assert ev.solver == method and (ev.iterations > 0) == (method == "krylov")
            assert ev.message == ""
        else:
            assert not ev.rho_bound < 1 and ev.message
    assert seen[True] and seen[False]


def test_the_chain_keeps_its_evaluation_and_refines_on_request():
    """Asked again for the same policy at the same gamma, evaluate returns the kept
    evaluation itself (documented); a different refinement or gamma is solved anew, and
    agrees with dense numpy."""
    model = random_model(3, 6, 2)
    mdp = restrict(model)
    gamma = pick_gamma(model)
    u = lmc.solve(model, gamma, "pi").policy[model.nontarget]
    mdp.forget_evaluations()
    first = evaluate(mdp, u, gamma)
    assert evaluate(mdp, u, gamma) is first
    again = evaluate(mdp, u, gamma, refine=3)
    assert again is not first
    B, g, _ = _dense_closed_loop(model, u, gamma)
    ref = np.linalg.solve(np.eye(mdp.n) - B, g)
    assert np.max(np.abs(again.V - ref)) <= 1e-12 * np.max(np.abs(ref))
    other = evaluate(mdp, u, gamma * 0.9)
    assert other is not first and other.gamma == gamma * 0.9


def test_a_policy_of_booleans_or_out_of_range_is_refused_by_evaluate():
    from lmcontrol.errors import InputError

    mdp = restrict(chain_model())
    for bad in (np.array([True, False]), np.array([0, 2]), np.array([-1, 0]), np.array([0]),
                np.array([0.0, 1.0])):
        with pytest.raises(InputError):
            evaluate(mdp, bad, 1.5)
    assert evaluate(mdp, np.array([0, 0]), 1.5).transient


def test_bicgstab_solves_a_nonsymmetric_system_as_numpy_does():
    import scipy.sparse as sp

    from lmcontrol.mdp.linsolve import bicgstab as _bicgstab

    rng = np.random.default_rng(0)
    n = 30
    A = np.eye(n) * 3 + rng.uniform(-1, 1, (n, n)) * (rng.random((n, n)) < 0.2)
    b = rng.uniform(-1, 1, n)
    x, it = _bicgstab(sp.csr_matrix(A), b, None, 1e-13, 500)
    ref = np.linalg.solve(A, b)
    assert 0 < it < 500
    assert np.max(np.abs(x - ref)) <= 1e-11 * np.max(np.abs(ref))
    x2, it2 = _bicgstab(sp.csr_matrix(A), b, ref, 1e-13, 500)  # warm start: at once
    assert it2 <= 2 and np.max(np.abs(x2 - ref)) <= 1e-11 * np.max(np.abs(ref))
    z, k = _bicgstab(sp.csr_matrix(A), np.zeros(n), None, 1e-13, 500)
    assert k == 0 and not z.any()


def test_a_krylov_evaluation_meets_the_documented_residual_check():
    """A BiCGSTAB answer is accepted only with max |b - A x| <= 1e-14 (max |b| + max |x|)."""
    from lmcontrol.mdp.linsolve import ClosedLoopSystem

    model = random_model(2, 40, 3)
    mdp = restrict(model)
    gamma = pick_gamma(model)
    u = lmc.solve(model, gamma, "pi").policy[model.nontarget]
    system = ClosedLoopSystem(mdp, u, gamma, method="krylov")
    B, g, m1 = _dense_closed_loop(model, u, gamma)
    A = np.eye(mdp.n) - B
    for trans, rhs, M in ((False, g, A), (True, m1, A.T)):
        x = system.krylov(rhs, trans=trans)
        assert x is not None
        assert np.max(np.abs(rhs - M @ x)) <= 1e-14 * (np.max(np.abs(rhs)) + np.max(np.abs(x)))
        ref = np.linalg.solve(M, rhs)
        assert np.max(np.abs(x - ref)) <= 1e-11 * np.max(np.abs(ref))
        assert np.max(np.abs(system.solve(rhs, trans=trans) - ref)) <= 1e-11 * np.max(
            np.abs(ref))
    assert system.iterations > 0 and system.iterative and not system.factored
    x = system.lu(g, refine=0)
    assert system.factored
    ref = np.linalg.solve(A, g)
    assert np.max(np.abs(x - ref)) <= 1e-11 * np.max(np.abs(ref))


def test_a_model_without_costs_is_optimal_with_every_residual_exactly_zero():
    """G = 0: V* = 0 and every objective is 0. A residual that is exactly 0 is 0 whatever its
    scale (certificate._ratio), so the exact answer passes; 0 / 0 is not inf."""
    model = chain_model().replace(G=np.zeros((2, 3)))
    sol = lmc.solve(model, 1.5, "pi", bound=False)
    cert = sol.certificate
    assert sol.status == "optimal" and cert.ok, cert.summary()
    for key in ("primal_residual", "dual_infeasibility", "duality_gap", "complementarity",
                "policy_gap", "primal_objective", "dual_objective", "policy_objective"):
        assert getattr(cert, key) == 0.0, key
    assert not sol.V.any()


def test_a_model_without_costs_is_optimal_with_the_verified_bound():
    """At G = 0 the exact optimum is V = 0 and every transient policy is optimal: the bound
    proves it (outward rounding of the zeros had left lambda = 0 and an infinite gap)."""
    model = chain_model().replace(G=np.zeros((2, 3)))
    sol = lmc.solve(model, 1.5, "pi")
    assert sol.status == "optimal", sol.certificate.summary()


def test_a_duality_gap_of_exactly_one_is_reported_relative_to_the_objectives():
    """On the hand-solved chain (optimum 3.5) V raised so that m'V = 4.5: the gap |p - d| is
    exactly 1, reported as 1 / 4.5, and the pair is not optimal."""
    mdp = restrict(chain_model())
    theta = np.array([[2.5, 1.0], [0.0, 0.0]])
    V = np.array([1.0, 3.5])  # m'V = 4.5; box 2: V2 > 1.5 V1 + 1, dual infeasible by 1
    cert = certify(mdp, 1.5, V, theta)
    assert cert.primal_objective == 3.5 and cert.dual_objective == 4.5
    assert cert.duality_gap == pytest.approx(1 / 4.5, rel=1e-15)
    assert cert.dual_infeasibility == pytest.approx(1 / (3.5 + 2.0), rel=1e-15)
    assert not cert.ok and {"duality_gap", "dual_infeasibility"} <= set(cert.failures)


# ----------------------------------------------------------------------------- farkas.py
def _dyadic_model():
    """4 boxes (box 0 the target), 2 controls, every probability a multiple of 1/4 and the
    measure (1, 1, 2, 1/2): the rows of gamma P^1_a w are exact in floats for dyadic w, and
    many are tight (gamma (P w)_j = w_j) at gamma = 2."""
    P0 = np.array([[1, 0, 0, 0], [1, 2, 1, 0], [0, 1, 2, 1], [0, 0, 2, 2]]) / 4
    P1 = np.array([[4, 0, 0, 0], [0, 2, 0, 2], [1, 0, 2, 1], [0, 2, 0, 2]]) / 4
    return lmc.TransferModel.from_matrices([P0, P1], np.ones((2, 4)), [0],
                                           m=np.array([1.0, 1.0, 2.0, 0.5]))


@pytest.mark.parametrize("gamma", [1.5, 2.0, 8 / 3])
def test_farkas_verdicts_are_exact_on_every_small_candidate(gamma):
    """check_farkas proves infeasibility with w exactly when m'w > 0 and gamma P^1_a w >= w for
    every control, in exact rationals: for every w in {-1, -1/2, 0, 1/2, 1}^3 (tight rows
    included), verified is exactly that truth; rho_lower and violation follow their
    definitions (Fractions / dense numpy)."""
    from lmcontrol.mdp.farkas import check_farkas

    model = _dyadic_model()
    mdp = restrict(model)
    P1, _, m1 = restricted_dense(model)
    g = Fraction(gamma)
    Pf = [[[Fraction(float(v)) for v in row] for row in Pa] for Pa in P1]
    counts = {True: 0, False: 0}
    for w in itertools.product((-1.0, -0.5, 0.0, 0.5, 1.0), repeat=3):
        w = np.array(w)
        if not w.any():
            continue
        wf = [Fraction(float(x)) for x in w]
        mw = sum(Fraction(float(a)) * b for a, b in zip(m1, wf, strict=True))
        rows = all(g * sum(Pa[j][k] * wf[k] for k in range(3)) >= wf[j]
                   for Pa in Pf for j in range(3))
        truth = mw > 0 and rows
        cert = check_farkas(mdp, gamma, w * 3.0)  # any positive scale: the same verdict
        assert cert.verified == truth, (w, cert.message)
        assert cert.nonnegative == bool(np.all(w >= 0))
        counts[truth] += 1
        if np.all(w >= 0):
            pos = w > 0
            ratios = [float(np.min((Pa @ w)[pos] / w[pos])) for Pa in P1]
            assert cert.rho_lower == pytest.approx(min(ratios), rel=1e-15)
        else:
            assert cert.rho_lower == 0.0
        ws = cert.w
        excess = max(float(np.max(ws - gamma * (Pa @ ws))) for Pa in P1)
        if m1 @ ws > 0:
            md = max(float(m1 @ ws), 1e-300) / float(m1.sum())
            assert cert.violation == pytest.approx(max(excess, 0.0) / md, rel=1e-12, abs=1e-300)
        else:
            assert cert.violation == float("inf")
    assert counts[True] and counts[False]


# ----------------------------------------------------------------------------- spectral.py
@pytest.mark.parametrize("seed, N, M", [(0, 5, 2), (1, 6, 3), (4, 7, 2)])
def test_the_spectral_bracket_and_its_proofs_against_brute_force(seed, N, M):
    """min_spectral_radius: lower <= rho* <= upper with rho* = min_u rho(P^1_u) by brute force
    (dense eigenvalues of every policy), the upper end proved by its policy and vector
    (P_u x <= upper x, x > 0), the lower end by w (P^1_a w >= lower w for every a, w >= 0),
    and converged means upper <= (1 + tol) lower."""
    from lmcontrol.mdp.spectral import Decision, min_spectral_radius

    model = random_model(seed, N, M)
    mdp = restrict(model)
    P1, _, _ = restricted_dense(model)
    rho_star = brute_force_rho(model)
    tol = 1e-9
    sr = min_spectral_radius(mdp, tol=tol)
    assert sr.converged and sr.decided is Decision.UNKNOWN
    assert sr.lower <= rho_star * (1 + 1e-12) and rho_star <= sr.upper * (1 + 1e-12)
    assert sr.upper <= (1 + tol) * sr.lower and sr.lower > 0
    Pu = np.stack([P1[a][j] for j, a in enumerate(sr.policy)])
    assert np.all(sr.x > 0) and np.all(Pu @ sr.x <= sr.upper * sr.x * (1 + 1e-12))
    assert float(np.max(np.abs(np.linalg.eigvals(Pu)))) == pytest.approx(rho_star, rel=1e-8)
    assert np.all(sr.w >= 0) and sr.w.any()
    for Pa in P1:
        assert np.all(Pa @ sr.w >= sr.lower * sr.w * (1 - 1e-12))
    assert sr.iterations > 0 and sr.message == "" and not sr.hit_time_limit
    # decision mode: feasible below 1 / rho*, infeasible above, each proved by its end
    below = min_spectral_radius(mdp, decide_gamma=0.9 / rho_star)
    assert below.decided is Decision.FEASIBLE and 0.9 / rho_star * below.upper < 1
    above = min_spectral_radius(mdp, decide_gamma=1.1 / rho_star)
    assert above.decided is Decision.INFEASIBLE and 1.1 / rho_star * above.lower >= 1
    # from a given start policy: the same bracket
    start = min_spectral_radius(mdp, tol=tol, start=np.zeros(mdp.n, dtype=np.int64))
    assert start.lower <= rho_star * (1 + 1e-12) <= start.upper * (1 + 2e-12)
    assert start.converged


def test_the_farkas_lower_bound_of_a_vector_is_its_smallest_ratio():
    """best_lower_bound / polished_lower_bound: min over w_j > 0 of min_a (P^1_a w)_j / w_j
    (dense numpy), never above rho*, and the polish does not lose the first bound."""
    from lmcontrol.mdp.spectral import best_lower_bound, polished_lower_bound

    model = random_model(1, 6, 3)
    mdp = restrict(model)
    P1, _, _ = restricted_dense(model)
    rho_star = brute_force_rho(model)
    rng = np.random.default_rng(3)
    for _ in range(5):
        y = rng.random(mdp.n) * (rng.random(mdp.n) < 0.8)
        y[0] = 1.0
        lb, w = best_lower_bound(mdp, y)
        pos = w > 0
        ref = min(float(np.min((Pa @ w)[pos] / w[pos])) for Pa in P1)
        assert lb == pytest.approx(ref, rel=1e-13) and lb <= rho_star * (1 + 1e-12)
        pl, pw = polished_lower_bound(mdp, y)
        assert lb <= pl <= rho_star * (1 + 1e-12)
        pos = pw > 0
        assert pl == pytest.approx(min(float(np.min((Pa @ pw)[pos] / pw[pos])) for Pa in P1),
                                   rel=1e-12)
    # the polish converges to rho* (min-power iteration from a positive vector)
    pl, _ = polished_lower_bound(mdp, np.ones(mdp.n), sweeps=2000)
    assert pl == pytest.approx(rho_star, rel=1e-6)


def test_the_summary_names_a_distance_outside_the_proved_interval_only_when_there_is_one():
    model = random_model(0, 5, 2)
    sol = lmc.solve(model, pick_gamma(model), "pi")
    cert = sol.certificate
    assert cert.ok and cert.bound is not None and cert.bound_distance == 0.0
    assert "outside the proved interval" not in cert.summary()
    lo, hi = cert.bound.objective_bounds
    mdp = restrict(model)
    keep = model.nontarget
    far = certify(mdp, sol.gamma, sol.V[keep] * 1.01, sol.theta[:, keep], bound=True)
    assert far.bound_distance > 0 and "outside the proved interval" in far.summary()
    assert far.bound_distance == pytest.approx((far.dual_objective - hi) / hi, rel=1e-9)


@pytest.mark.parametrize("seed, N", [(0, 7), (2, 9)])
def test_the_arnoldi_estimate_is_the_dense_spectral_radius(seed, N):
    """certify(spectral=True): the informational spectral_radius is the largest |eigenvalue|
    of gamma P^1_u (dense numpy), and the Collatz-Wielandt bound is above it."""
    model = random_model(seed, N, 2)
    gamma = pick_gamma(model)
    sol = lmc.solve(model, gamma, "pi")
    mdp = restrict(model)
    keep = model.nontarget
    cert = certify(mdp, gamma, sol.V[keep], sol.theta[:, keep], spectral=True)
    B, _, _ = _dense_closed_loop(model, cert.policy, gamma)
    rho = float(np.max(np.abs(np.linalg.eigvals(B))))
    assert cert.spectral_radius == pytest.approx(rho, rel=1e-8)
    assert rho <= cert.spectral_radius_bound * (1 + 1e-12) and cert.spectral_radius_bound < 1


@pytest.mark.parametrize("model", [leak_chain((0.5, 0.25)), chain_model()],
                         ids=["one box", "two boxes"])
def test_a_policy_of_floats_is_refused(model):
    from lmcontrol.errors import InputError

    mdp = restrict(model)
    V = np.zeros(mdp.n)
    theta = np.ones((mdp.M, mdp.n))
    with pytest.raises(InputError):
        certify(mdp, 1.2, V, theta, policy=np.zeros(mdp.n))
    assert certify(mdp, 1.2, V, theta, policy=np.zeros(mdp.n, dtype=int)).policy.tolist() == [
        0] * mdp.n

