"""A hair below gamma_max (issue 21, item 4): closed loops whose value and Lyapunov measure span
twenty orders of magnitude are evaluated, proved transient and bounded rigorously.

The reference is a cycle that leaks ``q`` per round (``tests/problems.leak_cycle``): its
spectral radius ``q^(1/n)`` is known in closed form and its value is solved exactly in
rationals. Before the M-matrix LU and the inverse-iteration proofs, every case here was "not
transient" (mu's Collatz-Wielandt ratio rounds to one) and the verified bound unproved.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from problems import leak_cycle, pick_gamma, random_model, solve_exact

import lmcontrol as lmc
from lmcontrol.mdp import evaluate, restrict
from lmcontrol.mdp.verified import prove_transient, verify_bound

#: (boxes in the cycle, leak per round, gamma / gamma_max)
CASES = [(10, 1e-20, 0.99), (10, 1e-20, 0.999), (30, 1e-20, 0.999), (30, 1e-30, 0.99)]


def _case(n: int, q: float, f: float):
    model = leak_cycle(n, q)
    return model, restrict(model), f / q ** (1.0 / n), np.zeros(n, dtype=np.int64)


def _exact(mdp, gamma: float, rhs) -> list[Fraction]:
    """``(I - gamma P^1)^{-1} rhs`` in exact rationals (the stored floats taken as exact)."""
    P = mdp.closed_loop(np.zeros(mdp.n, dtype=np.int64)).toarray()
    g = Fraction(gamma)
    A = [[(1 if i == j else 0) - g * Fraction(float(P[i, j])) for j in range(mdp.n)]
         for i in range(mdp.n)]
    return solve_exact(A, [Fraction(float(v)) for v in rhs])


@pytest.mark.parametrize(("n", "q", "f"), CASES)
def test_a_measure_spanning_twenty_orders_still_proves_transience(n, q, f):
    model, mdp, gamma, u = _case(n, q, f)
    ev = evaluate(mdp, u, gamma)
    B = gamma * mdp.closed_loop(u)
    assert ev.mu.max() / ev.mu.min() > 1e16
    assert np.max((B.T @ ev.mu) / ev.mu) >= 1.0  # mu's own bound rounds to one: no proof
    assert ev.transient, ev.message
    # a Collatz-Wielandt bound: at least gamma rho = f, and below one
    assert f * (1 - 1e-9) <= ev.rho_bound < 1.0


@pytest.mark.parametrize(("n", "q", "f"), CASES[:3])
def test_the_transience_proof_holds_in_exact_arithmetic(n, q, f):
    model, mdp, gamma, u = _case(n, q, f)
    proof = prove_transient(mdp, u, gamma)
    assert proof.verified and proof.d is not None, proof.message
    assert "inverse-iteration" in proof.message and np.all(proof.d > 0)
    # the claim: (I - gamma P)^-1 d <= x, exactly
    y = _exact(mdp, gamma, proof.d)
    assert all(yj <= Fraction(float(xj)) for yj, xj in zip(y, proof.x, strict=True))


@pytest.mark.parametrize(("n", "q", "f"), CASES[:3])
def test_the_verified_bound_encloses_the_exact_value_tightly(n, q, f):
    model, mdp, gamma, u = _case(n, q, f)
    ev = evaluate(mdp, u, gamma)
    b = verify_bound(mdp, gamma, u, ev.V)
    assert b.verified and b.lam == 1.0, b.message  # one control: V_u = V*, proved optimal
    V = _exact(mdp, gamma, mdp.cost(u))
    for j, vj in enumerate(V):
        assert Fraction(float(b.V_lower[j])) <= vj <= Fraction(float(b.V_upper[j]))
    assert b.value_error <= 1e-10 * float(np.max(ev.V))  # relative to the largest entry
    assert np.all(b.V_upper - b.V_lower <= 1e-10 * ev.V)  # and box by box


@pytest.mark.parametrize(("n", "q", "f"), CASES[:2])
def test_policy_iteration_solves_it_certified_optimal(n, q, f):
    model, mdp, gamma, u = _case(n, q, f)
    sol = lmc.solve(model, gamma=gamma, solver="pi")
    assert str(sol.status) == "optimal", sol.message
    V = _exact(mdp, gamma, mdp.cost(u))
    exact = sum(Fraction(float(mj)) * vj for mj, vj in zip(mdp.m1, V, strict=True))
    assert abs(Fraction(sol.objective) - exact) <= Fraction(1e-12) * exact


@pytest.mark.parametrize("seed", range(6))
def test_the_m_matrix_lu_agrees_with_the_pivoted_one(seed):
    model = random_model(seed, 12, 3)
    mdp = restrict(model)
    gamma = pick_gamma(model)
    rng = np.random.default_rng(seed)
    for _ in range(4):
        u = rng.integers(0, mdp.M, mdp.n)
        a = evaluate(mdp, u, gamma, method="lu")
        b = evaluate(mdp, u, gamma, method="mlu")
        assert a.transient == b.transient and b.solver == "mlu"
        if a.transient:
            np.testing.assert_allclose(b.V, a.V, rtol=1e-10)
            np.testing.assert_allclose(b.mu, a.mu, rtol=1e-10)
