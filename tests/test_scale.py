"""The solve at scale: iterative policy evaluation, the compiled Bellman sweep, the spectral
method's Krylov solves, and warm starts, each against the direct (LU / numpy) computation."""

from __future__ import annotations

import numpy as np
import pytest
from problems import pick_gamma, random_model

import lmcontrol as lmc
from lmcontrol import kernels
from lmcontrol.mdp import linsolve, restrict
from lmcontrol.mdp.evaluate import evaluate
from lmcontrol.mdp.iteration import policy_iteration
from lmcontrol.mdp.spectral import min_spectral_radius


@pytest.fixture(scope="module")
def pendulum_model(pendulum) -> lmc.TransferModel:
    return pendulum(40, 4, substeps=3)[1]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_krylov_evaluation_agrees_with_lu(seed):
    model = random_model(seed, 60, 3)
    mdp = restrict(model)
    gamma = pick_gamma(model)
    u = np.argmin(mdp.G1, axis=0)
    for pol in (u, np.zeros(mdp.n, dtype=np.int64)):
        lu = evaluate(mdp, pol, gamma, method="lu")
        kr = evaluate(mdp, pol, gamma, method="krylov")
        assert lu.transient == kr.transient
        if lu.transient:
            assert kr.solver == "krylov" and kr.iterations > 0
            np.testing.assert_allclose(kr.V, lu.V, rtol=1e-11, atol=0)
            np.testing.assert_allclose(kr.mu, lu.mu, rtol=1e-11, atol=0)
            assert kr.rho_bound == pytest.approx(lu.rho_bound, rel=1e-9)


def test_krylov_evaluation_on_the_pendulum(pendulum_model):
    mdp = restrict(pendulum_model)
    sol = lmc.solve(pendulum_model, gamma=1.05, solver="pi")
    u = sol.policy[pendulum_model.nontarget]
    lu = evaluate(mdp, u, 1.05, method="lu")
    kr = evaluate(mdp, u, 1.05, method="krylov")
    assert kr.solver == "krylov" and lu.transient and kr.transient
    np.testing.assert_allclose(kr.V, lu.V, rtol=1e-10)
    np.testing.assert_allclose(kr.mu, lu.mu, rtol=1e-10)
    # residuals of the iterative answer, computed independently
    A = np.eye(mdp.n) - 1.05 * mdp.closed_loop(u).toarray()
    assert np.max(np.abs(A @ kr.V - mdp.cost(u))) <= 1e-11 * np.max(np.abs(kr.V))
    assert np.max(np.abs(A.T @ kr.mu - mdp.m1)) <= 1e-11 * np.max(np.abs(kr.mu))
    # asked again, the chain's kept evaluation is returned, not solved again
    assert evaluate(mdp, u, 1.05, method="krylov") is kr
    # a warm start from this evaluation converges at once
    mdp.forget_evaluations()
    warm = evaluate(mdp, u, 1.05, method="krylov", guess=kr)
    assert warm.iterations < kr.iterations
    np.testing.assert_allclose(warm.V, lu.V, rtol=1e-10)


def test_a_non_transient_policy_is_never_proved_transient(pendulum_model):
    mdp = restrict(pendulum_model)
    zero = np.full(mdp.n, pendulum_model.n_controls // 2)  # u = 0 everywhere: it falls over
    for method in ("lu", "krylov"):
        ev = evaluate(mdp, zero, 1.05, method=method)
        assert not ev.transient


@pytest.mark.skipif(not kernels.NUMBA_AVAILABLE, reason="numba is not installed")
def test_compiled_bellman_sweep_is_the_numpy_sweep(pendulum_model, monkeypatch):
    mdp = restrict(pendulum_model)
    V = np.random.default_rng(0).uniform(0, 50, mdp.n)
    u, TV = mdp.bellman(V, 1.05)
    Q = mdp.q_values(V, 1.05)
    ref = np.argmin(Q, axis=0)
    assert np.array_equal(u, ref)
    assert np.array_equal(TV, Q[ref, np.arange(mdp.n)])
    monkeypatch.setattr(kernels, "NUMBA_AVAILABLE", False)
    u2, TV2 = mdp.bellman(V, 1.05)
    assert np.array_equal(u, u2) and np.array_equal(TV, TV2)


def test_spectral_krylov_solves_give_the_lu_bracket(pendulum_model, monkeypatch):
    mdp = restrict(pendulum_model)
    ref = min_spectral_radius(mdp, tol=1e-7)
    monkeypatch.setattr(linsolve, "SHIFTED_ITERATIVE_MIN", 100)
    kr = min_spectral_radius(mdp, tol=1e-7)
    assert ref.converged and kr.converged
    # both brackets are proved (upper: Collatz-Wielandt, lower: a Farkas vector), so they
    # must overlap
    assert kr.lower <= ref.upper * (1 + 1e-12) and ref.lower <= kr.upper * (1 + 1e-12)
    assert kr.upper <= kr.lower * (1 + 1e-7)


def test_warm_start_along_a_gamma_sweep(pendulum_model):
    mdp = restrict(pendulum_model)
    first = policy_iteration(mdp, 1.05)
    assert first.status == "optimal"
    cold = policy_iteration(mdp, 1.1)
    warm = policy_iteration(mdp, 1.1, start=first.evaluation.policy)
    assert warm.status == cold.status == "optimal"
    assert warm.start == "given"
    np.testing.assert_allclose(warm.evaluation.V, cold.evaluation.V, rtol=1e-9)
    # the solve registry takes the same warm start
    sol = lmc.solve(pendulum_model, gamma=1.1, solver="pi",
                    start=pendulum_model.expand(first.evaluation.policy, fill=-1))
    assert sol.status == "optimal"
    assert sol.objective == pytest.approx(float(mdp.m1 @ cold.evaluation.V), rel=1e-9)
