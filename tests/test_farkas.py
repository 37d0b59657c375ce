"""check_farkas, the one proof behind every "infeasible" and "unbounded": strict, rigorous and
honest about what it could not decide (the tests that catch a loosened check: np.all -> np.any
over the rows, a lower bound loosened to an upper bound, m'w decided in floating point)."""

from __future__ import annotations

import numpy as np
import pytest
from problems import chain_model

import lmcontrol as lmc
from lmcontrol.mdp import check_farkas, restrict


def _two_box_model():
    """Target 0; box 1 stays under both controls; box 2 goes to the target under both."""
    P = np.array([[1.0, 0, 0], [0, 1, 0], [1, 0, 0]])
    return lmc.TransferModel.from_matrices([P, P], np.ones((2, 3)), [0])


def test_farkas_must_hold_for_every_control_not_one():
    """A vector with gamma P^1_a w >= w for the "stay" control only proves nothing (a check
    loosened from np.all to np.any over the rows would accept it)."""
    mdp = restrict(chain_model())  # restricted boxes (1, 2); controls go, stay
    w = np.array([1.0, 1.0])
    cert = check_farkas(mdp, 1.5, w)
    assert not cert.verified and cert.violation > 0
    # the stay control alone satisfies it: a one-control model accepts it
    stay_only = restrict(lmc.TransferModel.from_matrices([np.eye(3)], np.ones((1, 3)), [0]))
    assert check_farkas(stay_only, 1.5, w).verified
    # the trapped box is a genuine certificate for both controls
    trap = restrict(lmc.TransferModel.from_matrices(
        [np.array([[1.0, 0, 0], [1, 0, 0], [0, 0, 1]]), np.eye(3)], np.ones((2, 3)), [0]))
    assert check_farkas(trap, 1.5, np.array([0.0, 1.0])).verified


def test_farkas_needs_m_w_positive_for_mixed_signs():
    mdp = restrict(_two_box_model())
    w = np.array([1.0, -5.0])  # rows hold for both controls, but m'w = -4 < 0
    cert = check_farkas(mdp, 1.5, w)
    assert not cert.nonnegative and not cert.verified
    assert check_farkas(mdp, 1.5, np.array([1.0, -0.5])).verified  # m'w = 0.5 > 0
    assert not check_farkas(mdp, 1.5, np.array([0.0, -1.0])).verified


def test_farkas_tight_rows_are_decided_exactly():
    mdp = restrict(_two_box_model())
    w = np.array([1.0, 0.0])  # gamma = 1: (P w)_1 = w_1 exactly, a tight row
    assert check_farkas(mdp, 1.0, w).verified
    below = float(np.nextafter(1.0, 0.0))  # one ulp below: the tight row fails
    assert not check_farkas(mdp, below, w).verified
    leak = restrict(lmc.TransferModel.from_matrices(
        [np.array([[1.0, 0], [0.5, 0.5]])], np.ones((1, 2)), [0]))
    assert check_farkas(leak, 2.0, np.array([1.0])).verified  # 2 * 0.5 = 1 exactly
    assert not check_farkas(leak, float(np.nextafter(2.0, 0.0)), np.array([1.0])).verified


def test_farkas_rejects_garbage_candidates():
    mdp = restrict(chain_model())
    for w in (None, np.zeros(2), np.array([np.nan, 1.0]), np.array([np.inf, 1.0]),
              np.ones(3)):
        assert not check_farkas(mdp, 1.5, w).verified


def _three_box_model():
    """Target 0; box 1 stays (under both controls), boxes 2 and 3 go to the target."""
    P = np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0]])
    return lmc.TransferModel.from_matrices([P, P], np.ones((2, 4)), [0])


def test_farkas_m_w_is_decided_rigorously_not_in_floating_point():
    """m'w = 2^54 - 1 - 2^54 = -1 exactly, but 0 in floating point: not a certificate (a
    check on the float sum, or on its upper bound, would call it >= 0 or > 0)."""
    mdp = restrict(_three_box_model())
    w = np.array([2.0**54, -1.0, -(2.0**54)])
    assert float(mdp.m1 @ w) == 0.0  # the float sum hides the sign
    assert not check_farkas(mdp, 1.5, w).verified
    assert check_farkas(mdp, 1.5, np.array([2.0**54, -1.0, -(2.0**50)])).verified


def test_farkas_reported_numbers_follow_their_definitions():
    mdp = restrict(chain_model())  # boxes (1, 2); go: 1 -> target, 2 -> 1; stay: identity
    gamma = 1.2
    w = np.array([0.5, 0.75])  # scaled by a power of two to [1/2, 1): unchanged
    cert = check_farkas(mdp, gamma, w)
    Pw = np.array([[0.0, 0.5], [0.5, 0.75]])  # P_go w and P_stay w
    viol = max(np.max(w - gamma * Pw), 0.0) / (float(np.sum(w)) / 2)  # m = 1: m'w / sum m
    assert cert.violation == pytest.approx(viol, rel=1e-12)
    rho = min(np.min(Pw[:, j] / w[j]) for j in range(2))
    assert cert.rho_lower == pytest.approx(rho, rel=1e-12)
    assert cert.nonnegative and not cert.verified
    np.testing.assert_array_equal(cert.w, w)
    big = check_farkas(mdp, gamma, 8 * w)  # scaled exactly back to [1/2, 1)
    np.testing.assert_array_equal(big.w, w)
    assert big.violation == cert.violation
    trap = restrict(lmc.TransferModel.from_matrices(
        [np.array([[1.0, 0, 0], [1, 0, 0], [0, 0.5, 0.5]]), np.eye(3)], np.ones((2, 3)), [0]))
    cert = check_farkas(trap, 2.0, np.array([0.0, 1.0]))  # box 2 keeps half under control 0
    assert cert.verified and cert.rho_lower == 0.5 and cert.violation == 0.0


def test_repair_finds_the_certificate_under_solver_noise():
    from lmcontrol.mdp import repair_farkas

    mdp = restrict(_three_box_model())
    clean = np.array([1.0, 0.0, 0.0])
    assert check_farkas(mdp, 1.5, clean).verified
    noisy = clean + np.array([0.0, 3e-9, 2e-11])  # a ray with crumbs on the other boxes
    assert not check_farkas(mdp, 1.5, noisy).verified
    fixed = repair_farkas(mdp, 1.5, noisy, "ray")
    assert fixed.verified and fixed.source == "ray"
    np.testing.assert_array_equal(fixed.w > 0, clean > 0)
    hopeless = repair_farkas(mdp, 1.5, np.array([0.0, 1.0, 1.0]))
    assert not hopeless.verified


def _uniform_trap(k: int = 32):
    """Target 0; each of k boxes sends 2^-6 to every one of the k boxes (k = 32: half of its
    mass) and the rest to the target. P w = w / 2 exactly for w = 1: gamma_max = 2 exactly."""
    N = k + 1
    P = np.zeros((N, N))
    P[0, 0] = 1.0
    P[1:, 1:] = 2.0**-6
    P[1:, 0] = 1.0 - k * 2.0**-6
    return lmc.TransferModel.from_matrices([P], np.ones((1, N)), [0])


def test_a_violation_below_the_rounding_error_bound_is_found_exactly(monkeypatch):
    """At gamma = 2 (1 - 2^-52) every row misses by 2^-52, less than the a priori error bound
    of a 32-term product: only exact arithmetic can tell, and it must say no (a lower bound
    loosened to y + err would accept it). At gamma = 2 every row is tight and holds."""
    from lmcontrol.mdp import farkas

    mdp = restrict(_uniform_trap())
    w = np.ones(32)
    below = 2.0 * (1.0 - 2.0**-52)
    assert not check_farkas(mdp, below, w).verified
    assert check_farkas(mdp, 2.0, w).verified
    # the exact decision needs 32 x 32 = 1024 products: within a budget of 1024, not of 1023
    monkeypatch.setattr(farkas, "EXACT_TERMS", 1024)
    assert check_farkas(mdp, 2.0, w).verified
    monkeypatch.setattr(farkas, "EXACT_TERMS", 1023)
    assert not check_farkas(mdp, 2.0, w).verified  # undecidable within the budget: no proof
    # a certificate with slack needs no exact arithmetic at all
    monkeypatch.setattr(farkas, "EXACT_TERMS", 0)
    assert check_farkas(mdp, 2.0 * (1 + 1e-12), w).verified
    trap = restrict(lmc.TransferModel.from_matrices(
        [np.array([[1.0, 0, 0], [1, 0, 0], [0, 0.5, 0.5]]), np.eye(3)], np.ones((2, 3)), [0]))
    assert check_farkas(trap, 2.5, np.array([0.0, 1.0])).verified  # zero entries: no exact


def test_farkas_certificates_are_frozen_and_garbage_is_reported_as_such():
    import dataclasses

    from lmcontrol.mdp import farkas_lower_bound

    mdp = restrict(chain_model())
    for w in (None, np.zeros(2), np.array([np.nan, 1.0]), np.array([1.0, np.inf]), np.ones(3)):
        cert = check_farkas(mdp, 1.5, w, "test")
        assert not cert.verified and not cert.nonnegative
        assert cert.violation == float("inf") and cert.rho_lower == 0.0
        assert cert.w.shape == (2,) and cert.source == "test"
        assert "candidate" in cert.message
    with pytest.raises(dataclasses.FrozenInstanceError):
        cert.verified = True  # type: ignore[misc]
    assert farkas_lower_bound(mdp, np.array([-1.0, 0.0])) == 0.0
    mixed = check_farkas(restrict(_two_box_model()), 1.5, np.array([1.0, -0.5]))
    assert mixed.verified and mixed.rho_lower == 0.0 and not mixed.nonnegative
    negative = check_farkas(restrict(_two_box_model()), 1.5, np.array([1.0, -5.0]))
    assert "m'w <= 0" in negative.message
    assert "violates" in check_farkas(mdp, 1.5, np.ones(2)).message


def test_scaling_keeps_the_largest_entry_in_one_half_to_one():
    mdp = restrict(chain_model())
    w = np.array([0.25, 0.75])
    for k in (-3, 0, 5):
        np.testing.assert_array_equal(check_farkas(mdp, 1.2, np.ldexp(w, k)).w, w)


def test_repair_returns_its_best_attempt():
    from lmcontrol.mdp import repair_farkas

    mdp = restrict(chain_model())
    w = np.array([1.0, 1.0])
    first = check_farkas(mdp, 1.5, w)
    best = repair_farkas(mdp, 1.5, w)
    assert not best.verified and best.violation <= first.violation
    assert repair_farkas(mdp, 1.5, None).message == "no candidate vector"
    # dropping the 0.3 entry (the last threshold) makes it worse: the candidate itself is best
    w = np.array([1.0, 0.3])
    best = repair_farkas(mdp, 1.5, w)
    assert best.violation == check_farkas(mdp, 1.5, w).violation
    assert best.violation < check_farkas(mdp, 1.5, np.array([1.0, 0.0])).violation
    good = repair_farkas(restrict(_uniform_trap()), 2.0, np.ones(32))
    np.testing.assert_array_equal(good.w, np.full(32, 0.5))  # the candidate itself, scaled
