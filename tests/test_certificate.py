"""The certificate against hand-computed optima of a 3-box chain."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from problems import CHAIN_GAMMA as GAMMA
from problems import CHAIN_THETA, CHAIN_V, GO, chain_model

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
    ("duality_gap", 1e-3), ("complementarity", 1e-3), ("mu_nonnegative", False),
    ("spectral_radius_bound", 1.0), ("policy_gap", 1e-3)])
def test_every_check_of_passes_can_fail(field, value):
    """Each check in Certificate.passes decides ``ok`` on its own."""
    cert = certify(restrict(chain_model()), GAMMA, CHAIN_V, CHAIN_THETA)
    assert cert.ok
    ok, failed = replace(cert, **{field: value}).passes(lmc.mdp.STRICT)
    name = {"mu_nonnegative": "lyapunov_measure",
            "spectral_radius_bound": "spectral_radius"}.get(field, field)
    assert not ok and failed == (name,)
    assert replace(cert, **{field: value}).passes(lmc.mdp.LOOSE)[0] == (
        field in ("primal_residual", "primal_negativity", "dual_infeasibility", "duality_gap",
                  "complementarity", "policy_gap"))
