"""The verified bound (lmcontrol.mdp.verified) against exact rational arithmetic.

On small random MDPs the exact optimum V* is computed here with :mod:`fractions` (exact policy
evaluation by Gaussian elimination and exact policy iteration, and certified by checking every
reduced cost is >= 0 exactly), independently of lmcontrol's floats. Every bound lmcontrol proves
must then hold exactly: for the optimal policy, for deliberately perturbed V, and for
suboptimal policies.
"""

from __future__ import annotations

import itertools
from fractions import Fraction

import numpy as np
import pytest
from problems import chain_model, pick_gamma, random_model, restricted_dense, solve_exact

import lmcontrol as lmc
from lmcontrol.errors import InputError
from lmcontrol.mdp import evaluate, restrict
from lmcontrol.mdp.verified import prove_transient, verify_bound


# ----------------------------------------------------------------------------- exact reference
def _exact_data(model, gamma):
    P1, G1, m1 = restricted_dense(model)
    g = Fraction(gamma)
    P = [[[Fraction(float(v)) for v in row] for row in Pa] for Pa in P1]
    G = [[Fraction(float(v)) for v in row] for row in G1]
    m = [Fraction(float(v)) for v in m1]
    return g, P, G, m


def _exact_value(g, P, G, u):
    n = len(u)
    A = [[(1 if i == j else 0) - g * P[u[i]][i][j] for j in range(n)] for i in range(n)]
    return solve_exact(A, [G[u[i]][i] for i in range(n)])


def _reduced(g, P, G, V):
    n = len(V)
    return [[G[a][j] + g * sum(P[a][j][k] * V[k] for k in range(n)) - V[j] for j in range(n)]
            for a in range(len(P))]


def exact_optimum(model, gamma, start):
    """Exact V* by exact policy iteration from a transient policy, certified dual feasible."""
    g, P, G, m = _exact_data(model, gamma)
    u = [int(a) for a in start]
    for _ in range(100):
        V = _exact_value(g, P, G, u)
        s = _reduced(g, P, G, V)
        better = [min(range(len(P)), key=lambda a, j=j: s[a][j]) for j in range(len(u))]
        new = [b if s[b][j] < 0 else u[j] for j, b in enumerate(better)]
        if new == u:
            break
        u = new
    assert all(v >= 0 for row in _reduced(g, P, G, V) for v in row)  # V* certified exactly
    return V, u, (g, P, G, m)


CASES = [(seed, N, M) for seed, N, M in ((0, 4, 2), (1, 5, 2), (2, 6, 3), (3, 5, 3),
                                          (4, 7, 2), (5, 6, 2))]


def _setup(seed, N, M):
    model = random_model(seed, N, M)
    gamma = pick_gamma(model)
    sol = lmc.solve(model, gamma, "pi")
    assert sol.status == "optimal"
    mdp = restrict(model)
    u = sol.policy[model.nontarget]
    return model, gamma, mdp, u


@pytest.mark.parametrize("seed, N, M", CASES)
def test_bounds_hold_exactly_at_the_optimum(seed, N, M):
    model, gamma, mdp, u = _setup(seed, N, M)
    ev = evaluate(mdp, u, gamma)
    b = verify_bound(mdp, gamma, u, ev.V)
    assert b.verified, b.message
    Vstar, ustar, (g, P, G, m) = exact_optimum(model, gamma, u)
    Vu = _exact_value(g, P, G, [int(a) for a in u])
    for j, vs in enumerate(Vstar):
        assert Fraction(float(b.V_lower[j])) <= vs <= Fraction(float(b.V_upper[j]))
        assert abs(Fraction(float(ev.V[j])) - vs) <= Fraction(b.value_error)
        assert abs(Fraction(float(ev.V[j])) - Vu[j]) <= Fraction(b.policy_error)
    lo, hi = b.objective_bounds
    mV = sum(mj * vj for mj, vj in zip(m, Vstar, strict=True))
    assert Fraction(lo) <= mV <= Fraction(hi)
    assert b.value_error < 1e-9 * (1 + float(np.max(np.abs(ev.V))))  # and it is sharp
    # the float optimum's policy is exactly optimal here: the bound proves it (lambda = 1)
    assert Vu == Vstar and b.lam == 1.0 and b.objective_gap == 0.0


@pytest.mark.parametrize("seed, N, M", CASES[:4])
@pytest.mark.parametrize("scale", [1e-9, 1e-6, 1e-3])
def test_bounds_hold_for_perturbed_values(seed, N, M, scale):
    model, gamma, mdp, u = _setup(seed, N, M)
    ev = evaluate(mdp, u, gamma)
    rng = np.random.default_rng(seed)
    Vstar, _, (g, P, G, m) = exact_optimum(model, gamma, u)
    size = 1 + float(np.max(np.abs(ev.V)))
    for _ in range(3):
        noise = scale * size * rng.uniform(-1, 1, mdp.n)
        V = ev.V + noise
        # the perturbed vector as the policy value (a bad evaluation) and as the answer
        b = verify_bound(mdp, gamma, u, V)
        assert b.verified
        actual = max(abs(Fraction(float(V[j])) - Vstar[j]) for j in range(mdp.n))
        assert actual <= Fraction(b.value_error)
        for j in range(mdp.n):
            assert Fraction(float(b.V_lower[j])) <= Vstar[j] <= Fraction(float(b.V_upper[j]))
        # not vacuous: within a modest factor of the perturbation's effect
        assert b.value_error <= 1e3 * float(np.max(np.abs(noise))) + 1e-9 * size
        # the certified V perturbed, the policy value exact
        b2 = verify_bound(mdp, gamma, u, ev.V, V)
        assert actual <= Fraction(b2.value_error)


@pytest.mark.parametrize("seed, N, M", CASES)
def test_suboptimal_transient_policy_gets_an_honest_gap(seed, N, M):
    model, gamma, mdp, u = _setup(seed, N, M)
    Vstar, _, (g, P, G, m) = exact_optimum(model, gamma, u)
    mV = sum(mj * vj for mj, vj in zip(m, Vstar, strict=True))
    tried = 0
    for w in itertools.product(range(mdp.M), repeat=mdp.n):  # every policy (M^n <= 729)
        w = np.array(w, dtype=np.int64)
        if np.array_equal(w, u):
            continue
        ev = evaluate(mdp, w, gamma)
        if not ev.transient:
            # not proved transient in floats: the rigorous proof must not claim it either,
            # unless the float check was merely too strict
            continue
        b = verify_bound(mdp, gamma, w, ev.V)
        assert b.verified
        Vw = _exact_value(g, P, G, [int(a) for a in w])
        true_gap = sum(mj * (a - b_) for mj, a, b_ in zip(m, Vw, Vstar, strict=True))
        assert true_gap <= Fraction(b.objective_gap)
        assert max(a - b_ for a, b_ in zip(Vw, Vstar, strict=True)) <= Fraction(b.policy_gap)
        lo, hi = b.objective_bounds
        assert Fraction(lo) <= mV <= Fraction(hi)
        if true_gap > 0:
            assert b.lam < 1 and b.objective_gap > 0
        tried += 1
        if tried >= 12:
            break
    if tried == 0:
        pytest.skip("no other transient policy on this model")


def test_non_transient_policy_is_not_proved():
    model = chain_model()  # "stay" everywhere: gamma P_u = 1.5 I is not transient
    mdp = restrict(model)
    proof = prove_transient(mdp, np.array([1, 1]), 1.5)
    assert not proof.verified
    b = verify_bound(mdp, 1.5, np.array([1, 1]), np.zeros(2))
    assert not b.verified and b.value_error == float("inf")
    assert prove_transient(mdp, np.array([0, 0]), 1.5).verified


def test_the_certificate_carries_the_bound_and_checks_it():
    model = chain_model()
    cert = lmc.certify_policy(model, np.array([-1, 0, 0]), 1.5, bound=True)
    assert cert.ok and cert.bound is not None and cert.bound.verified
    assert cert.bound.objective_bounds[0] <= 3.5 <= cert.bound.objective_bounds[1]
    assert "verified bound" in cert.summary() and cert.to_dict()["bound"]["verified"]
    assert lmc.certify_policy(model, np.array([-1, 0, 0]), 1.5).bound is None
    # a policy whose closed loop is not transient fails the verified_bound check too
    bad = lmc.certify_policy(model, np.array([-1, 1, 1]), 1.5, bound=True)
    assert "verified_bound" in bad.failures


def test_bad_arguments():
    mdp = restrict(chain_model())
    with pytest.raises(InputError):
        verify_bound(mdp, 1.5, np.array([0, 5]), np.zeros(2))
    with pytest.raises(InputError):
        verify_bound(mdp, float("nan"), np.array([0, 0]), np.zeros(2))
    with pytest.raises(InputError):
        verify_bound(mdp, 1.5, np.array([0, 0]), np.zeros(3))
    assert not verify_bound(mdp, 1.5, np.array([0, 0]), np.array([np.nan, 0.0])).verified


@pytest.mark.parametrize("seed, N, M", CASES[:3])
def test_transience_proofs_agree_with_exact_arithmetic(seed, N, M):
    """For every policy: a proved transience must hold exactly ((I - B)^{-1} 1 > 0 exactly, the
    M-matrix criterion for B >= 0), and a well-conditioned transient policy gets a proof."""
    model, gamma, mdp, _ = _setup(seed, N, M)
    g, P, G, m = _exact_data(model, gamma)
    n = mdp.n
    for w in itertools.product(range(mdp.M), repeat=n):
        proof = prove_transient(mdp, np.array(w), gamma)
        A = [[(1 if i == j else 0) - g * P[w[i]][i][j] for j in range(n)] for i in range(n)]
        try:
            x = solve_exact(A, [Fraction(1)] * n)
            exact = all(v > 0 for v in x)
        except StopIteration:  # singular
            exact, x = False, None
        if proof.verified:
            assert exact, w
        elif exact and max(x) < 1e6:
            raise AssertionError(f"transient policy {w} (max x = {float(max(x)):.3g}) "
                                 f"not proved: {proof.message}")


@pytest.mark.parametrize("gamma", [2.0, float(np.nextafter(2.0, 3.0)), 2.5])
def test_singular_or_expanding_closed_loop_is_never_proved(gamma):
    from problems import leak_chain

    mdp = restrict(leak_chain((0.5,)))  # gamma P_u = gamma / 2: singular at gamma = 2
    assert not prove_transient(mdp, np.array([0]), gamma).verified
    assert prove_transient(mdp, np.array([0]), float(np.nextafter(2.0, 0.0)) * 0.999).verified


def test_optimal_needs_the_proved_gap_within_the_tolerance():
    """A hair below gamma_max the float certificate passes but the proof says little: that
    answer is optimal_inaccurate, its message gives the proved gap; well inside, optimal."""
    system = lmc.systems.cart_pendulum(noise="damping", sigma=0.1)
    model = lmc.discretize(system, boxes=(40, 40), samples_per_box=10, seed=0, quiet=True)
    lower = lmc.gamma_max(model).lower
    # (at 0.999999 lower the bound is now tight: exact reduced costs of twin rows, issue 21)
    near = lmc.solve(model, gamma=(1 - 1e-7) * lower, solver="pi")
    b = near.certificate.bound
    assert b.verified and b.relative_gap > near.certificate.tolerances.gap
    assert near.status == "optimal_inaccurate"
    assert near.certificate.failures == ("verified_bound",)
    assert f"{b.relative_gap:.2e}" in near.message
    inside = lmc.solve(model, gamma=0.99 * lower, solver="pi")
    assert inside.status == "optimal" and inside.certificate.bound.relative_gap <= 1e-6
    # the same answer, certified without the proof, passes every float check
    loose = lmc.solve(model, gamma=(1 - 1e-7) * lower, solver="pi", bound=False)
    assert loose.status == "optimal"


def test_the_bound_solves_with_the_chains_kept_system_and_proves_the_same():
    """The bound solves with the ClosedLoopSystem of its own chain's kept evaluation (no
    second assembly, the LU reused); the proved numbers are those of a fresh system."""
    from lmcontrol.mdp.verified import verify_bound

    model = random_model(5, 12, 3)
    mdp = restrict(model)
    gamma = pick_gamma(model)
    sol = lmc.solve(model, gamma=gamma, solver="pi")
    u = sol.certificate.policy  # restricted: one control per non-target box
    ev = evaluate(mdp, u, gamma)
    assert ev.system is not None and ev.system.belongs_to(mdp, u, gamma)
    shared = verify_bound(mdp, gamma, u, ev.V)
    mdp.forget_evaluations()
    fresh = verify_bound(mdp, gamma, u, ev.V)
    assert shared.to_dict() == fresh.to_dict()
