"""The certificate against hand-computed optima of a 3-box chain."""

from __future__ import annotations

import numpy as np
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
