"""The certificate against hand-computed optima of a 3-box chain."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from problems import CHAIN_GAMMA as GAMMA
from problems import (
    CHAIN_THETA,
    CHAIN_V,
    GO,
    chain_model,
    pick_gamma,
    random_model,
    restricted_dense,
)

import lmcontrol as lmc
from lmcontrol.mdp import certify, extract_policy, restrict


def test_certificate_of_the_hand_optimum():
    # V1 = 1, V2 = 1 + gamma V1 = 2.5; mu2 = 1, mu1 = 1 + gamma mu2 = 2.5; objective 3.5
    cert = certify(restrict(chain_model()), GAMMA, CHAIN_V, CHAIN_THETA)
    assert cert.ok, cert.summary()
    np.testing.assert_array_equal(cert.policy, [0, 0])
    np.testing.assert_allclose(cert.mu, [2.5, 1.0])
    assert cert.primal_objective == cert.dual_objective == cert.policy_objective == 3.5
    assert cert.multi_control_boxes == 0 and cert.max_split == 0
    assert cert.spectral_radius_bound < 1


def test_certificate_rejects_a_non_optimal_pair():
    # the "stay" policy is not transient at all: no Lyapunov measure, dual V too large
    cert = certify(restrict(chain_model()), GAMMA, np.array([1.0, 3.0]),
                   np.array([[0.0, 0.0], [2.5, 1.0]]))
    assert not cert.ok
    assert {"dual_infeasibility", "primal_residual", "lyapunov_measure"} <= set(cert.failures)


def test_sliver_of_mass_on_a_worse_control_does_not_pick_it():
    # optimal control is index 1 ("go"); an interior-point sliver sits on index 0 ("stay")
    mdp = restrict(chain_model(go_first=False))
    V = np.array([1.0, 2.5])
    theta = np.array([[1e-4, 0.0], [2.5, 1.0]])
    assert extract_policy(theta)[0] == 0  # the bare paper rule takes the sliver
    s = mdp.G1 + GAMMA * np.stack([P @ V for P in mdp.P1]) - V
    np.testing.assert_array_equal(extract_policy(theta, reduced_costs=s, V=V), [1, 1])
    cert = certify(mdp, GAMMA, V, theta)
    np.testing.assert_array_equal(cert.policy, [1, 1])
    assert cert.policy_gap < 1e-12
    assert cert.multi_control_boxes == 1  # the split is still reported
    assert 0 < cert.max_split < 1e-4


def test_exact_tie_keeps_the_smallest_index():
    # two identical "go" controls: the split is real and the paper's min{a} is chosen
    model = lmc.TransferModel.from_matrices([GO, GO], np.array([[0, 1, 1.0], [0, 1, 1]]), [0])
    theta = np.array([[1.25, 0.5], [1.25, 0.5]])
    cert = certify(restrict(model), GAMMA, np.array([1.0, 2.5]), theta)
    assert cert.ok
    np.testing.assert_array_equal(cert.policy, [0, 0])
    assert cert.multi_control_boxes == 2 and cert.max_split == 0.5


def test_certificate_to_dict_is_scalars_only():
    cert = certify(restrict(chain_model()), GAMMA, CHAIN_V, CHAIN_THETA)
    d = cert.to_dict()
    assert "policy" not in d and "mu" not in d
    assert d["ok"] is True and d["failures"] == []


def test_a_suboptimal_policy_fails_on_policy_gap_alone():
    """(V, theta) optimal, the policy checked transient but worse: only ``policy_gap`` can
    catch it (dropping that check from Certificate.passes must fail this test)."""
    both_go = np.array([[1.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    G = np.array([[0.0, 1, 1], [0, 1, 3]])  # box 2: cost 1 under control 0, 3 under 1
    model = lmc.TransferModel.from_matrices([both_go, both_go], G, [0])
    mdp = restrict(model)
    V, theta = np.array([1.0, 2.5]), np.array([[2.5, 1.0], [0.0, 0.0]])
    good = certify(mdp, GAMMA, V, theta)
    assert good.ok and good.failures == ()
    bad = certify(mdp, GAMMA, V, theta, policy=np.array([0, 1]))
    assert bad.policy_objective == pytest.approx(1 + 4.5)  # V_u = (1, 3 + 1.5 * 1)
    assert not bad.ok and bad.failures == ("policy_gap",)
    assert bad.mu_nonnegative and bad.spectral_radius_bound < 1
    ok, failed = replace(good, policy_gap=0.5).passes(lmc.mdp.STRICT)
    assert not ok and failed == ("policy_gap",)


@pytest.mark.parametrize("field, value", [
    ("primal_residual", 1e-3), ("primal_negativity", 1e-3), ("dual_infeasibility", 1e-3),
    ("duality_gap", 1e-3), ("complementarity", 1e-3), ("mu_min", -1e-3),
    ("mu_min", float("nan")), ("spectral_radius_bound", 1.0), ("policy_gap", 1e-3)])
def test_every_check_of_passes_can_fail(field, value):
    """Each check in Certificate.passes decides ``ok`` on its own."""
    cert = certify(restrict(chain_model()), GAMMA, CHAIN_V, CHAIN_THETA)
    assert cert.ok
    ok, failed = replace(cert, **{field: value}).passes(lmc.mdp.STRICT)
    name = {"mu_min": "lyapunov_measure",
            "spectral_radius_bound": "spectral_radius"}.get(field, field)
    assert not ok and failed == (name,)
    # each check is decided at the tolerances passed, the Lyapunov measure's included (a
    # min mu of -1e-3 is within LOOSE's 1e-3, a NaN within none)
    assert replace(cert, **{field: value}).passes(lmc.mdp.LOOSE)[0] == (
        field in ("primal_residual", "primal_negativity", "dual_infeasibility", "duality_gap",
                  "complementarity", "policy_gap") or (field == "mu_min" and value == -1e-3))
    assert not replace(cert, **{field: value}).passes(lmc.mdp.Tolerances(
        feasibility=1e-4, gap=1e-4, complementarity=1e-4))[0]


# ----------------------------------------------------------------------------- independent
def _independent(model, gamma, V, theta, policy, support=1e-6):
    """Every documented field of the certificate, computed here from dense matrices."""
    P1, G1, m1 = restricted_dense(model)
    M, n = G1.shape
    flow = theta.sum(axis=0) - gamma * sum(P1[a].T @ theta[a] for a in range(M))
    size = np.max(np.abs(m1)) + np.max(np.abs(theta).sum(axis=0))
    s = np.stack([G1[a] + gamma * P1[a] @ V - V for a in range(M)])
    p, d = float(np.sum(G1 * theta)), float(m1 @ V)
    Pu = np.stack([P1[policy[j]][j] for j in range(n)])
    Gu = G1[policy, np.arange(n)]
    A = np.eye(n) - gamma * Pu
    Vu, mu = np.linalg.solve(A, Gu), np.linalg.solve(A.T, m1)
    pos = np.clip(theta, 0, None)
    total = pos.sum(axis=0)
    share = pos[policy, np.arange(n)] / np.where(total > 0, total, 1.0)
    return {
        "primal_residual": np.max(np.abs(flow - m1)) / size,
        "primal_negativity": max(0.0, -theta.min()) / np.max(np.abs(theta)),
        "dual_infeasibility": max(0.0, -s.min()) / (np.max(np.abs(V)) + np.max(G1)),
        "primal_objective": p, "dual_objective": d,
        "duality_gap": abs(p - d) / max(abs(p), abs(d)),
        "complementarity": np.sum(np.abs(pos * s)) / (abs(p) + abs(d)),
        "multi_control_boxes": int(np.sum((pos > support * total).sum(axis=0) > 1)),
        "max_split": float(np.max(1 - share)),
        "mu_min": mu.min() / np.max(np.abs(mu)),
        "spectral_radius_bound": float(np.max(gamma * (Pu.T @ mu) / mu)),
        "policy_objective": float(m1 @ Vu),
        "policy_gap": abs(float(m1 @ Vu) - d) / abs(d),
    }


@pytest.mark.parametrize("seed, scale", [(0, 1.0), (1, 1.0), (2, 1e-3), (3, 1e-3)])
def test_every_field_matches_an_independent_computation(seed, scale):
    """``scale`` shrinks the costs and the measure so that the objectives and mu are below one
    (where a measure relative to ``1 + |x|`` would be absolute: these are relative at every
    scale)."""
    base = random_model(seed, 7, 3)
    model = base.replace(G=np.asarray(base.G) * scale, m=np.asarray(base.m) * scale)
    gamma = pick_gamma(model)
    mdp = restrict(model)
    sol = lmc.solve(model, gamma, "pi")
    keep = model.nontarget
    rng = np.random.default_rng(seed)
    V = sol.V[keep] * (1 + 1e-3 * rng.standard_normal(mdp.n))
    theta = sol.theta[:, keep] * (1 + 1e-2 * rng.random((mdp.M, mdp.n)))
    theta[rng.integers(mdp.M), rng.integers(mdp.n)] -= 1e-3  # a negative entry
    theta[:, 0] += np.linspace(1e-9, 3e-4, mdp.M)  # slivers on every control of box 0
    policy = sol.policy[keep]
    cert = certify(mdp, gamma, V, theta, policy=policy)
    ref = _independent(model, gamma, V, theta, policy)
    for key, value in ref.items():
        assert getattr(cert, key) == pytest.approx(value, rel=1e-8, abs=1e-14), key
    assert not cert.ok  # the perturbed pair is not optimal
    # the policy extracted from the perturbed pair: the documented rule, and the Bellman
    # minimum on boxes where no control carries mass
    slack = np.stack([G1 + gamma * P @ V - V for P, G1 in zip(
        restricted_dense(model)[0], restricted_dense(model)[1], strict=True)])
    theta[:, 1] = 0.0  # box 1 carries no mass
    expect = _ref_extract(theta, 1e-6, slack, V)
    expect = np.where(expect < 0, np.argmin(slack, axis=0), expect)
    np.testing.assert_array_equal(certify(mdp, gamma, V, theta).policy, expect)
    exact = certify(mdp, gamma, sol.V[keep], sol.theta[:, keep], policy=policy)
    ref = _independent(model, gamma, sol.V[keep], sol.theta[:, keep], policy)
    for key, value in ref.items():
        assert getattr(exact, key) == pytest.approx(value, rel=1e-8, abs=1e-12), key
    assert exact.ok


def test_multi_control_boxes_is_relative_to_the_boxs_total():
    mdp = restrict(chain_model())
    theta = np.array([[1e-3 - 5e-9, 1.0], [5e-9, 0.0]])  # box 1: a 5e-6 share on control 1
    cert = certify(mdp, GAMMA, CHAIN_V, theta)
    assert cert.multi_control_boxes == 1
    assert cert.max_split == pytest.approx(5e-6, rel=1e-6)
    theta = np.array([[1.0, 1.0], [5e-7, 0.0]])  # a 5e-7 share: below support
    assert certify(mdp, GAMMA, CHAIN_V, theta).multi_control_boxes == 0


def _ref_extract(theta, support, s=None, V=None, tie=1e-7):
    """extract_policy's documented rule, written out box by box."""
    M, n = theta.shape
    out = np.full(n, -1)
    for j in range(n):
        total = sum(max(t, 0.0) for t in theta[:, j])
        cands = [a for a in range(M) if total > 0 and theta[a, j] > support * total]
        if s is not None and cands:
            best = min(s[a, j] for a in cands)
            scale = abs(V[j]) if V is not None else float(np.max(np.abs(s[np.isfinite(s)])))
            cands = [a for a in cands if s[a, j] <= best + tie * scale]
        out[j] = min(cands) if cands else -1
    return out


@pytest.mark.parametrize("seed", range(20))
def test_extract_policy_follows_its_documented_rule(seed):
    rng = np.random.default_rng(seed)
    M, n = 3, 6
    theta = rng.random((M, n)) * (rng.random((M, n)) < 0.6)
    theta[:, 0] = 0.0  # a box without mass
    theta[1, 1] = 1e-6 * theta[:, 1].sum() if theta[:, 1].sum() else 0.0  # at the threshold
    theta[2, 2] = -0.5  # a negative entry is never positive
    s = np.round(rng.random((M, n)), 1)  # ties
    V = rng.random(n) * 10
    for tie in (0.0, 1e-7, 0.2):
        np.testing.assert_array_equal(extract_policy(theta, 1e-6, s, V, tie=tie),
                                      _ref_extract(theta, 1e-6, s, V, tie))
    np.testing.assert_array_equal(extract_policy(theta, 1e-6), _ref_extract(theta, 1e-6))
    np.testing.assert_array_equal(extract_policy(theta, 0.3), _ref_extract(theta, 0.3))


def test_the_certificate_evaluates_on_its_own_chain():
    """No evaluation is handed to the certificate (issue 19, item 4): model A's evaluation of a
    policy, kept on A's chain, never enters model B's certificate, even with the same shapes,
    policy and gamma; B's certificate equals the independent computation on B."""
    import inspect
    import json

    assert "evaluation" not in inspect.signature(certify).parameters

    def text(c):
        return json.dumps(c.to_dict(), sort_keys=True)  # NaN == NaN in JSON text

    a, b = random_model(0, 7, 3), random_model(1, 7, 3)
    gamma = min(pick_gamma(a), pick_gamma(b))
    sol = lmc.solve(b, gamma, "pi")
    keep = b.nontarget
    policy = sol.policy[keep]
    lmc.mdp.evaluate(restrict(a), policy, gamma)  # kept on A's chain
    cert = certify(restrict(b), gamma, sol.V[keep], sol.theta[:, keep], policy=policy)
    ref = _independent(b, gamma, sol.V[keep], sol.theta[:, keep], policy)
    for key, value in ref.items():
        assert getattr(cert, key) == pytest.approx(value, rel=1e-8, abs=1e-14), key
    restrict(b).forget_evaluations()
    fresh = certify(restrict(b), gamma, sol.V[keep], sol.theta[:, keep], policy=policy)
    assert text(fresh) == text(cert)


def test_the_bound_never_uses_a_system_of_another_chain():
    """verified._Resolvent takes the system of its own chain's kept evaluation, and only when
    it is that chain's (same object), that policy's and that gamma's."""
    from lmcontrol.mdp.verified import _Resolvent

    a, b = restrict(random_model(0, 7, 3)), restrict(random_model(1, 7, 3))
    u = np.zeros(a.n, dtype=np.int64)
    ev = lmc.mdp.evaluate(a, u, 1.01)
    assert _Resolvent(a, u, 1.01).system is ev.system
    assert _Resolvent(b, u, 1.01).system is not ev.system
    assert _Resolvent(b, u, 1.01).system.mdp is b
    assert not ev.system.belongs_to(b, u, 1.01)
    assert not ev.system.belongs_to(a, u, 1.02)


def test_certify_refuses_non_finite_or_misshapen_input():
    from lmcontrol.errors import InputError

    mdp = restrict(chain_model())
    for V, theta in ((np.array([np.nan, 1.0]), CHAIN_THETA),
                     (CHAIN_V, np.array([[np.inf, 1.0], [0, 0]])),
                     (CHAIN_V[:1], CHAIN_THETA)):
        with pytest.raises(InputError):
            certify(mdp, GAMMA, V, theta)
    for bad in (np.array([0]), np.array([0, 0, 0]), np.array([[0, 0]]), np.array([0, 2]),
                np.array([-1, 0])):
        with pytest.raises(InputError):
            certify(mdp, GAMMA, CHAIN_V, CHAIN_THETA, policy=bad)


def test_tolerances_are_the_documented_ones_and_certificates_are_frozen():
    """README's Guarantees state strict 1e-6 and loose 1e-3 (relative)."""
    import dataclasses

    assert lmc.mdp.STRICT == lmc.mdp.Tolerances(1e-6, 1e-6, 1e-6, 1e-6)
    assert lmc.mdp.LOOSE == lmc.mdp.Tolerances(1e-3, 1e-3, 1e-3, 1e-6)
    cert = certify(restrict(chain_model()), GAMMA, CHAIN_V, CHAIN_THETA)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cert.ok = False  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        lmc.mdp.STRICT.gap = 1.0  # type: ignore[misc]


def test_spectral_estimate_is_the_dense_spectral_radius():
    two = lmc.TransferModel.from_matrices(  # n = 2 with eigenvalues 0.6 and 0.3
        [np.array([[1.0, 0, 0], [0.4, 0.6, 0], [0.7, 0, 0.3]])], np.ones((1, 3)), [0])
    for model in (two, random_model(3, 9, 3)):  # the dense path and ARPACK's
        mdp = restrict(model)
        gamma = pick_gamma(model)
        sol = lmc.solve(model, gamma, "pi")
        u = sol.policy[model.nontarget]
        cert = certify(mdp, gamma, sol.V[model.nontarget], sol.theta[:, model.nontarget],
                       policy=u, spectral=True)
        P1, _, _ = restricted_dense(model)
        B = gamma * np.stack([P1[u[j]][j] for j in range(mdp.n)])
        assert cert.spectral_radius == pytest.approx(np.max(np.abs(np.linalg.eigvals(B))),
                                                     rel=1e-8)
        assert cert.spectral_radius <= cert.spectral_radius_bound * (1 + 1e-12)
        assert np.isnan(certify(mdp, gamma, sol.V[model.nontarget],
                                sol.theta[:, model.nontarget], policy=u).spectral_radius)


def test_a_box_without_mass_gets_the_bellman_minimum():
    mdp = restrict(chain_model())
    theta = np.array([[2.5, 0.0], [0.0, 0.0]])  # box 2 carries no mass
    cert = certify(mdp, GAMMA, CHAIN_V, theta)
    np.testing.assert_array_equal(cert.policy, [0, 0])  # s^go_2 = 0 < s^stay_2 = 3.25
    assert cert.max_split == 1.0  # the empty box has all its (zero) mass elsewhere
    # where mass sits, the mass decides, even if another control has a smaller reduced cost
    V = np.array([-10.0, -20.0])  # s^go = (11, 6), s^stay = (-3, -8): stay is the minimum
    np.testing.assert_array_equal(certify(mdp, GAMMA, V, theta).policy, [0, 1])
    swapped = restrict(chain_model(go_first=False))  # go is control 1 now
    cert = certify(swapped, GAMMA, CHAIN_V, theta[::-1].copy())
    np.testing.assert_array_equal(cert.policy, [1, 1])


def test_thresholds_are_strict():
    """theta^a_j counts as positive only *above* support * total (the paper's "> 0")."""
    theta = np.array([[1.0], [3.0]])  # 0.25 * total = 1 = theta^0 exactly
    assert extract_policy(theta, 0.25).tolist() == [1]
    assert extract_policy(theta, 0.2499).tolist() == [0]
    mdp = restrict(lmc.TransferModel.from_matrices([np.eye(2), np.eye(2)], np.ones((2, 2)),
                                                   [0]))
    at = certify(mdp, 0.5, np.zeros(1), theta, lmc.mdp.Tolerances(support=0.25))
    assert at.multi_control_boxes == 0
    below = certify(mdp, 0.5, np.zeros(1), theta, lmc.mdp.Tolerances(support=0.2499))
    assert below.multi_control_boxes == 1


def test_tie_scale_without_values_is_the_largest_reduced_cost():
    """Without V the tie scale is the largest finite reduced cost (never 1): the rule is the
    same at every scale of the costs."""
    theta = np.ones((2, 1))
    for k in (-12, 0, 12):
        c = 10.0 ** k
        s = np.array([[1.5e-7], [0.0], ]) * c + np.array([[1.0], [1.0]]) * c
        s[1, 0] = 1.0 * c  # control 0 is worse by 1.5e-7 of the largest reduced cost
        assert extract_policy(theta, 1e-6, s, tie=1e-7).tolist() == [1], k
        assert extract_policy(theta, 1e-6, s, tie=2e-7).tolist() == [0], k
        assert extract_policy(theta, 1e-6, s, V=np.array([0.5 * c]), tie=1e-7).tolist() == [1]
        assert extract_policy(theta, 1e-6, s, V=np.array([2.0 * c]), tie=1e-7).tolist() == [0]


def test_a_singular_closed_loop_fails_every_policy_check():
    model = chain_model()  # "stay" at gamma = 1: I - P_u = 0, singular
    cert = lmc.certify_policy(model, np.array([-1, 1, 1]), 1.0)
    assert not cert.ok and not cert.mu_nonnegative and np.isnan(cert.mu_min)
    assert cert.policy_objective == float("inf") and cert.policy_gap == float("inf")
    assert {"lyapunov_measure", "spectral_radius"} <= set(cert.failures)
    # V and theta come from the policy's own evaluation: the policy gap proves nothing there
    assert "policy_gap" in cert.not_applicable and "policy_gap" not in cert.failures
    text = cert.summary()
    assert text.startswith("certificate at gamma=1: FAILED (") and "n/a" in text
    ok = certify(restrict(model), GAMMA, CHAIN_V, CHAIN_THETA).summary()
    assert ok.startswith("certificate at gamma=1.5: OK")


@pytest.mark.parametrize("bad", [np.inf, np.nan])
def test_a_non_finite_lyapunov_measure_fails_the_check(bad):
    """An evaluation whose mu has one infinite (or NaN) entry is no Lyapunov measure, even
    where every other entry and every other check is fine (the mutation run found that an
    infinite entry slipped through when finiteness was tested with np.any)."""
    import lmcontrol.mdp.certificate as certificate_module
    from lmcontrol.mdp.evaluate import evaluate

    mdp = restrict(chain_model())
    good = certify(mdp, GAMMA, CHAIN_V, CHAIN_THETA)
    ev = evaluate(mdp, good.policy, GAMMA)
    mu = ev.mu.copy()
    mu[0] = bad
    with pytest.MonkeyPatch.context() as mp:  # the evaluation the certificate makes, spoiled
        mp.setattr(certificate_module, "evaluate", lambda *a, **k: replace(ev, mu=mu))
        cert = certify(mdp, GAMMA, CHAIN_V, CHAIN_THETA, policy=good.policy)
    assert good.ok and good.mu_nonnegative
    assert not cert.mu_nonnegative and not cert.ok, cert.summary()
