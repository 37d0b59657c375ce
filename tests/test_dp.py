"""Policy iteration ("pi"), value iteration ("vi") and certify_policy on small MDPs."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from problems import dense_dual, pick_gamma, random_model, restricted_dense

import lmcontrol as lmc
from lmcontrol.errors import InputError
from lmcontrol.mdp import (
    certify_policy,
    evaluate,
    evaluate_policy,
    gamma_max,
    greedy,
    nilpotent_policy,
    policy_iteration,
    reach_policy,
    restrict,
    unreachable_boxes,
)

SETTINGS = settings(max_examples=25, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


# ------------------------------------------------------------------------------- helpers
def q_gap(model: lmc.TransferModel, V: np.ndarray, gamma: float) -> np.ndarray:
    """Per box: second-best minus best Bellman value (inf with one control)."""
    P1, G1, _ = restricted_dense(model)
    Q = G1 + gamma * np.stack([Pa @ V for Pa in P1])
    if Q.shape[0] == 1:
        return np.full(Q.shape[1], np.inf)
    s = np.sort(Q, axis=0)
    return s[1] - s[0]


def unreachable_model() -> lmc.TransferModel:
    """Box 2 keeps itself forever under both controls: the target cannot be reached."""
    P0 = np.array([[1, 0, 0], [0.5, 0.5, 0], [0, 0, 1.0]])
    P1 = np.array([[1, 0, 0], [0.2, 0.8, 0], [0, 0, 1.0]])
    return lmc.TransferModel.from_matrices([P0, P1], np.ones((2, 3)), [0])


# ----------------------------------------------------------------------------- agreement
@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), N=st.integers(2, 10), M=st.integers(1, 3))
def test_pi_vi_agree_with_independent_lp(seed: int, N: int, M: int) -> None:
    model = random_model(seed, N, M)
    gamma = pick_gamma(model)
    V_ref, obj_ref = dense_dual(model, gamma)
    scale = 1.0 + np.max(np.abs(V_ref))
    keep = model.nontarget
    sols = {s: lmc.solve(model, gamma, s) for s in ("pi", "vi")}
    for name, sol in sols.items():
        assert sol.status == "optimal", (name, sol.message)
        assert sol.certificate.ok
        np.testing.assert_allclose(sol.V[keep], V_ref, atol=1e-6 * scale, err_msg=name)
        assert abs(sol.objective - obj_ref) <= 1e-6 * max(1.0, abs(obj_ref))
        assert np.all(sol.policy[model.target] == -1)
    if np.min(q_gap(model, V_ref, gamma)) > 1e-6 * scale:  # unique optimal policy
        np.testing.assert_array_equal(sols["pi"].policy, sols["vi"].policy)
        P1, G1, _ = restricted_dense(model)
        Q = G1 + gamma * np.stack([Pa @ V_ref for Pa in P1])
        np.testing.assert_array_equal(sols["pi"].policy[keep], np.argmin(Q, axis=0))


@SETTINGS
@given(seed=st.integers(0, 2**31 - 1), N=st.integers(3, 10), M=st.integers(2, 3))
def test_certificate_accepts_optimum_and_rejects_perturbed_policy(seed: int, N: int,
                                                                  M: int) -> None:
    model = random_model(seed, N, M)
    gamma = pick_gamma(model)
    sol = lmc.solve(model, gamma, "pi")
    assert sol.status == "optimal", sol.message
    cert = certify_policy(model, sol.policy, gamma)
    assert cert.ok, cert.summary()
    assert cert.dual_infeasibility <= 1e-9
    assert abs(cert.policy_objective - sol.objective) <= 1e-9 * max(1.0, abs(sol.objective))
    # switch one box to a strictly worse control that keeps the loop transient
    keep = model.nontarget
    V = sol.V[keep]
    P1, G1, _ = restricted_dense(model)
    Q = G1 + gamma * np.stack([Pa @ V for Pa in P1])
    u = sol.policy[keep]
    worse = Q - Q[u, np.arange(keep.size)]
    for j in np.argsort(-worse.max(axis=0)):
        a = int(np.argmax(worse[:, j]))
        if worse[a, j] <= 1e-6 * (1 + np.abs(V).max()):
            continue
        pert = sol.policy.copy()
        pert[keep[j]] = a
        ev = evaluate_policy(model, pert, gamma)
        if not ev.transient:
            # not stabilizing at this gamma: the Lyapunov-measure check must fail
            bad = certify_policy(model, pert, gamma)
            assert not bad.ok
            continue
        bad = certify_policy(model, pert, gamma)
        assert not bad.ok
        assert bad.dual_infeasibility > 0, bad.summary()
        assert "dual_infeasibility" in bad.failures
        assert ev.objective > sol.objective
        break


def test_pi_theta_is_mu_on_the_policy() -> None:
    model = random_model(7, 8, 3)
    gamma = pick_gamma(model)
    sol = lmc.solve(model, gamma, "pi", form="dual")
    assert sol.status == "optimal"
    assert sol.options["form"] == "dual"
    keep = model.nontarget
    theta = sol.theta[:, keep]
    u = sol.policy[keep]
    np.testing.assert_allclose(theta[u, np.arange(keep.size)], sol.mu[keep], rtol=1e-12)
    assert np.count_nonzero(theta) == keep.size  # one control per box
    ev = evaluate_policy(model, sol.policy, gamma)
    np.testing.assert_allclose(ev.V, sol.V, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("start", ["auto", "vi", "reach", "spectral"])
def test_pi_starts_agree(start: str) -> None:
    model = random_model(11, 10, 3)
    gamma = pick_gamma(model)
    ref = lmc.solve(model, gamma, "pi")
    sol = lmc.solve(model, gamma, "pi", start=start)
    assert sol.status == "optimal", sol.message
    assert abs(sol.objective - ref.objective) <= 1e-9 * abs(ref.objective)


def test_pi_accepts_a_start_policy_array() -> None:
    model = random_model(3, 9, 2)
    gamma = pick_gamma(model)
    ref = lmc.solve(model, gamma, "pi")
    sol = lmc.solve(model, gamma, "pi", start=ref.policy)
    assert sol.status == "optimal"
    assert sol.iterations == 0
    assert sol.info["start"] == "given"


def test_pi_falls_back_when_the_start_policy_is_not_transient() -> None:
    # the unstabilizing "stay" policy on the chain: the given start fails, pi still finds the
    # optimum through its other starts
    from problems import CHAIN_GAMMA, CHAIN_OBJ, chain_model

    model = chain_model()
    stay = np.array([-1, 1, 1])
    sol = lmc.solve(model, CHAIN_GAMMA, "pi", start=stay)
    assert sol.status == "optimal", sol.message
    assert sol.objective == pytest.approx(CHAIN_OBJ)
    assert sol.info["start"] != "given"


def test_case1_small_grid() -> None:
    model = lmc.discretize(lmc.systems.cart_pendulum(noise="damping", sigma=0.1),
                           boxes=(12, 12), samples_per_box=4, seed=0, quiet=True)
    pi = lmc.solve(model, 1.1, "pi")
    vi = lmc.solve(model, 1.1, "vi")
    assert pi.status == vi.status == "optimal"
    assert abs(pi.objective - vi.objective) <= 1e-9 * pi.objective
    np.testing.assert_array_equal(pi.policy, vi.policy)
    assert certify_policy(model, pi.policy, 1.1).ok


# ---------------------------------------------------------------------------- infeasible
def test_unreachable_target_is_infeasible_for_pi_and_vi() -> None:
    model = unreachable_model()
    for solver in ("pi", "vi"):
        for form in ("primal", "dual"):
            sol = lmc.solve(model, 1.1, solver, form)
            expected = "infeasible" if form == "primal" else "unbounded"
            assert sol.status == expected, (solver, sol.message)
            assert "cannot reach the target" in sol.message
            assert sol.V is None and sol.theta is None
            assert sol.farkas.verified
            w = sol.farkas_vector
            assert w.shape == (3,) and w[2] > 0
    # below gamma = 1 every policy is transient: feasible
    assert lmc.solve(model, 0.9, "pi").status == "optimal"
    assert lmc.solve(model, 0.9, "vi").status == "optimal"


def test_above_gamma_max_is_infeasible_with_a_farkas_certificate() -> None:
    # one restricted box with self-loop 0.8 or 0.5: gamma_max = 2
    P = [np.array([[1, 0], [0.2, 0.8]]), np.array([[1, 0], [0.5, 0.5]])]
    model = lmc.TransferModel.from_matrices(P, np.array([[1.0, 1.0], [1.0, 3.0]]), [0])
    for solver in ("pi", "vi"):
        sol = lmc.solve(model, 2.02, solver)
        assert sol.status == "infeasible", (solver, sol.message)
        assert sol.farkas.verified
        w = sol.farkas_vector[model.nontarget]
        P1, _, _ = restricted_dense(model)
        assert np.all(2.02 * np.stack([Pa @ w for Pa in P1]) >= w)
        ok = lmc.solve(model, 1.98, solver)
        assert ok.status == "optimal"
        # only control 1 stabilizes (1.98 * 0.8 > 1): V = G / (1 - gamma q) = 3 / 0.01
        assert ok.V[1] == pytest.approx(3 / (1 - 1.98 * 0.5))
        assert ok.policy[1] == 1


def test_pi_never_returns_garbage_near_gamma_max() -> None:
    model = random_model(5, 10, 3)
    gm = gamma_max(model, tol=1e-8)
    if not np.isfinite(gm.upper) or gm.method != "spectral policy iteration":
        pytest.skip("needs a finite gamma_max")
    above = lmc.solve(model, gm.upper * 1.001, "pi")
    assert above.status == "infeasible" and above.V is None
    below = lmc.solve(model, gm.lower * 0.999, "pi")
    assert below.status in ("optimal", "optimal_inaccurate")
    assert below.certificate.mu_nonnegative


# ----------------------------------------------------------------------- limits, options
def test_vi_iteration_limit_is_time_limit() -> None:
    model = random_model(2, 10, 3)
    gamma = pick_gamma(model)
    sol = lmc.solve(model, gamma, "vi", max_iter=2)
    assert sol.status == "time_limit"
    assert sol.V is None


def test_bad_options_raise_input_error() -> None:
    model = random_model(1, 5, 2)
    with pytest.raises(InputError):
        lmc.solve(model, 1.1, "pi", bogus=1)
    with pytest.raises(InputError):
        lmc.solve(model, 1.1, "pi", start="nope")
    with pytest.raises(InputError):
        lmc.solve(model, 1.1, "vi", tol=-1)
    with pytest.raises(InputError):
        lmc.solve(model, 1.1, "pi", start=np.array([0, 5, 0, 0, 0]))
    with pytest.raises(InputError):
        certify_policy(model, np.array([0, 1]), 1.1)
    with pytest.raises(InputError):
        certify_policy(model, np.zeros(5, dtype=int), -1.0)


# --------------------------------------------------------------------------- helpers
def test_greedy_ties_to_smallest_index_and_keeps_current() -> None:
    Q = np.array([[1.0, 2.0, 3.0], [1.0, 1.0, 3.0]])
    np.testing.assert_array_equal(greedy(Q), [0, 1, 0])
    np.testing.assert_array_equal(greedy(Q, current=np.array([1, 0, 1])), [1, 1, 1])


def test_reach_and_nilpotent_policies() -> None:
    # 0 target; 1 -> 0 surely under control 1; 2 -> 1 surely under control 0
    P0 = sp.csr_matrix(np.array([[1, 0, 0], [0, 1.0, 0], [0, 1.0, 0]]))
    P1 = sp.csr_matrix(np.array([[1, 0, 0], [1.0, 0, 0], [0, 0, 1.0]]))
    model = lmc.TransferModel.from_matrices([P0, P1], np.ones((2, 3)), [0])
    mdp = restrict(model)
    u = reach_policy(mdp)
    np.testing.assert_array_equal(u, [1, 0])
    np.testing.assert_array_equal(nilpotent_policy(mdp), [1, 0])
    assert not unreachable_boxes(mdp).any()
    # every gamma is feasible
    sol = lmc.solve(model, 50.0, "pi")
    assert sol.status == "optimal"
    assert sol.V[2] == pytest.approx(1 + 50.0 * 1.0)


def test_evaluate_detects_non_transient_policy() -> None:
    model = unreachable_model()
    ev = evaluate(restrict(model), np.array([0, 0]), 1.1)
    assert not ev.transient
    cert = certify_policy(model, np.array([-1, 0, 0]), 1.1)
    assert not cert.ok and not cert.mu_nonnegative


def test_greedy_keeps_the_current_control_on_a_near_tie() -> None:
    """Howard's rule: a box switches only when another control is better by more than
    ``rel_eps (1 + |Q_min|)``; flipping the sign of that margin would switch on near ties
    (and cycle on rounding noise)."""
    eps = 1e-9
    Q = np.array([[1.0, 2.0, 1.0],
                  [1.0 + 1e-12, 1.0, 1.0 + 1e-6]])
    current = np.array([1, 0, 1])
    # box 0: current is worse by 1e-12 < eps (1 + 1): kept; box 1: worse by 1: switches;
    # box 2: worse by 1e-6 > 2e-9: switches
    np.testing.assert_array_equal(greedy(Q, current=current, rel_eps=eps), [1, 1, 0])
    np.testing.assert_array_equal(greedy(Q, current=current), [0, 1, 0])  # no margin
    np.testing.assert_array_equal(greedy(Q, current=np.array([0, 1, 0]), rel_eps=eps),
                                  [0, 1, 0])


def test_policy_iteration_keeps_a_start_that_is_optimal_within_its_tolerance() -> None:
    # box 1: control 0 reaches the target at cost 1; control 1 stays with probability 1e-14
    # (Q = 1 + 1.5e-14 V, a different row), cost 1
    P0 = np.array([[1.0, 0], [1.0, 0]])
    P1 = np.array([[1.0, 0], [1 - 1e-14, 1e-14]])
    model = lmc.TransferModel.from_matrices([P0, P1], np.array([[0.0, 1.0], [0.0, 1.0]]), [0])
    mdp = restrict(model)
    res = policy_iteration(mdp, 1.5, start=np.array([1]), tol=1e-11)
    assert res.evaluation.policy.tolist() == [1] and not res.policy_changes
    res = policy_iteration(mdp, 1.5, start=np.array([1]), tol=1e-15)
    assert res.evaluation.policy.tolist() == [0]


@pytest.mark.parametrize("tol", [1e-11, 1e-3])
def test_policy_iteration_never_keeps_a_control_whose_twin_row_costs_less(tol) -> None:
    # box 1: both controls reach the target (the same row, bit for bit), at costs 1 and
    # 1 + 1e-13: control 1's Q-value is higher by exactly 1e-13 for every V, whatever the tie
    # tolerance says
    P = np.array([[1.0, 0], [1.0, 0]])
    model = lmc.TransferModel.from_matrices([P, P], np.array([[0.0, 1.0], [0.0, 1 + 1e-13]]),
                                            [0])
    res = policy_iteration(restrict(model), 1.5, start=np.array([1]), tol=tol)
    assert res.evaluation.policy.tolist() == [0] and res.policy_changes == (1,)


def test_a_rough_krylov_evaluation_of_a_transient_policy_is_redone_by_the_m_matrix_lu(
        monkeypatch):
    """Near gamma_max BiCGSTAB's (or a pivoted LU's) mu can miss the Collatz-Wielandt proof of
    a policy that is transient; the evaluation of such a policy (the spectral decision's, or an
    improved one) is then redone with the M-matrix LU, not reported as a breakdown."""
    from dataclasses import replace

    import lmcontrol.mdp.iteration as it
    from lmcontrol.mdp import restrict

    model = random_model(3, 10, 3)
    mdp = restrict(model)
    gamma = pick_gamma(model)
    real = it.evaluate
    calls = []

    def rough(mdp_, u, g, *args, method="auto", **kw):
        calls.append(method)
        ev = real(mdp_, u, g, *args, method=method, **kw)
        if method == "auto":  # as a too rough BiCGSTAB answer would come back
            return replace(ev, transient=False, solver="krylov", rho_bound=1.0,
                           message="Collatz-Wielandt bound 1 >= 1")
        return ev

    monkeypatch.setattr(it, "evaluate", rough)
    sr = lmc.mdp.spectral.min_spectral_radius(mdp)
    ev = it._evaluate_transient(mdp, sr.policy, gamma)
    assert ev.transient and calls == ["auto", "mlu"]
    assert ev.solver == "mlu"


# ------------------------------------------------------------ the transient start's probes
def test_value_sweeps_stop_at_the_first_probe_whose_greedy_policy_is_transient(monkeypatch):
    """``stop_when_transient`` evaluates the greedy policy at the sweeps of ``probe_sweeps``
    (25, 50, ..., 125, then a quarter more each time): on the pendulum (Case 2, 12 x 12) the
    stop is at such a sweep, its policy is transient (``rho(gamma P^1_u) < 1`` by numpy's
    dense eigenvalues), every earlier probe's greedy policy (value iteration redone densely
    here) is not, and the test on V_k alone would have stopped later."""
    import itertools

    from lmcontrol.mdp import iteration

    system = lmc.systems.cart_pendulum(noise="erasure", p=0.85)
    model = lmc.discretize(system, boxes=(12, 12), samples_per_box=4, seed=0, quiet=True)
    mdp = restrict(model)
    gamma = 1.05
    probes = list(itertools.islice(iteration.probe_sweeps(), 30))
    assert probes[:7] == [25, 50, 75, 100, 125, 156, 195]
    vi = iteration.value_sweeps(mdp, gamma, max_iter=2000, stop_when_transient=True)
    assert vi.stop is iteration.VIStop.TRANSIENT and vi.iterations in probes
    assert "evaluation" in vi.message
    P1, G1, _ = restricted_dense(model)

    def rho(u):
        B = gamma * np.stack([P1[a][j] for j, a in enumerate(u)])
        return float(np.max(np.abs(np.linalg.eigvals(B))))

    assert rho(vi.policy) < 1.0
    V = np.zeros(G1.shape[1])
    for k in range(1, vi.iterations):
        Q = G1 + gamma * np.stack([Pa @ V for Pa in P1])
        if k in probes:
            assert rho(np.argmin(Q, axis=0)) >= 1.0, k
        V = Q.min(axis=0)
    monkeypatch.setattr(iteration, "probe_sweeps", lambda: itertools.count(10**9))
    alone = iteration.value_sweeps(mdp, gamma, max_iter=2000, stop_when_transient=True)
    assert alone.iterations > vi.iterations and "evaluation" not in alone.message
    # a chain solved by BiCGSTAB first (from ITERATIVE_MIN boxes) is not probed: the same stop
    monkeypatch.undo()
    monkeypatch.setattr(iteration, "use_krylov", lambda n: True)
    big = iteration.value_sweeps(mdp, gamma, max_iter=2000, stop_when_transient=True)
    assert big.iterations == alone.iterations and "evaluation" not in big.message
