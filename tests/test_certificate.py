"""The certificate against hand-computed optima of a 3-box chain."""

from __future__ import annotations

import numpy as np

import lmcontrol as lmc
from lmcontrol.certificate import certify, extract_policy

# Box 0 is the target. Control "go" moves box 2 -> 1 -> 0; control "stay" keeps every box.
GO = np.array([[1, 0, 0], [1, 0, 0], [0, 1, 0.0]])
STAY = np.eye(3)
GAMMA = 1.5


def chain(go_first: bool = True):
    P = [GO, STAY] if go_first else [STAY, GO]
    G = np.array([[0, 1, 1.0], [0, 2, 2]]) if go_first else np.array([[0, 2, 2.0], [0, 1, 1]])
    return lmc.TransferModel.from_matrices(P, G, [0])


def test_certificate_of_the_hand_optimum():
    # V1 = 1, V2 = 1 + gamma V1 = 2.5; mu2 = 1, mu1 = 1 + gamma mu2 = 2.5; objective 3.5
    P1, G1, m1 = chain().restricted()
    cert, pol, mu = certify(P1, G1, m1, GAMMA, np.array([1.0, 2.5]),
                            np.array([[2.5, 1.0], [0.0, 0.0]]))
    assert cert.ok, cert.summary()
    np.testing.assert_array_equal(pol, [0, 0])
    np.testing.assert_allclose(mu, [2.5, 1.0])
    assert cert.primal_objective == cert.dual_objective == cert.policy_objective == 3.5
    assert cert.multi_control_boxes == 0 and cert.max_split == 0
    assert cert.spectral_radius_bound < 1


def test_certificate_rejects_a_non_optimal_pair():
    P1, G1, m1 = chain().restricted()
    # the "stay" policy is not transient at all: no Lyapunov measure, dual V too large
    cert, _, _ = certify(P1, G1, m1, GAMMA, np.array([1.0, 3.0]),
                         np.array([[0.0, 0.0], [2.5, 1.0]]))
    assert not cert.ok
    assert {"dual_infeasibility", "primal_residual", "lyapunov_measure"} <= set(cert.failures)


def test_sliver_of_mass_on_a_worse_control_does_not_pick_it():
    # optimal control is index 1 ("go"); an interior-point sliver sits on index 0 ("stay")
    P1, G1, m1 = chain(go_first=False).restricted()
    V = np.array([1.0, 2.5])
    theta = np.array([[1e-4, 0.0], [2.5, 1.0]])
    assert extract_policy(theta)[0] == 0  # the bare paper rule takes the sliver
    s = G1 + GAMMA * np.stack([P @ V for P in P1]) - V
    np.testing.assert_array_equal(extract_policy(theta, reduced_costs=s, V=V), [1, 1])
    cert, pol, _ = certify(P1, G1, m1, GAMMA, V, theta)
    np.testing.assert_array_equal(pol, [1, 1])
    assert cert.policy_gap < 1e-12
    assert cert.multi_control_boxes == 1  # the split is still reported
    assert 0 < cert.max_split < 1e-4


def test_exact_tie_keeps_the_smallest_index():
    # two identical "go" controls: the split is real and the paper's min{a} is chosen
    model = lmc.TransferModel.from_matrices([GO, GO], np.array([[0, 1, 1.0], [0, 1, 1]]), [0])
    P1, G1, m1 = model.restricted()
    theta = np.array([[1.25, 0.5], [1.25, 0.5]])
    cert, pol, _ = certify(P1, G1, m1, GAMMA, np.array([1.0, 2.5]), theta)
    assert cert.ok
    np.testing.assert_array_equal(pol, [0, 0])
    assert cert.multi_control_boxes == 2 and cert.max_split == 0.5
