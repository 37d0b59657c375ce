"""Tests written for the survivors of the full mutation run of ``mdp/evaluate.py``
(``benchmarks/mutation.py``, issue 19; the survivors argued equivalent are listed in
``benchmarks/README.md``).

:func:`lmcontrol.mdp.evaluate` documents that its transience proof does not trust the solver:
"each vector is checked as it stands: any positive x with a bound below one is a proof,
whatever solver made it and however it is scaled". Here the closed-loop solves are replaced by
an adversary that returns, call by call, a wrong vector (not positive, badly scaled, a useless
positive one), and every verdict is checked against the closed loop's spectral radius by dense
numpy and against the vectors' Collatz-Wielandt ratios computed here. The tests are tiny and
run first for every mutant and in CI.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol.mdp import evaluate, restrict
from lmcontrol.mdp.linsolve import PROOF_STEPS, ClosedLoopSystem

#: Box 1 -> box 2 with probability 0.99, box 2 -> box 1 with 0.001, the rest to the target:
#: rho(P_u) = sqrt(0.99e-3) ~ 0.031. With m_2 = 1e-300 mu's ratio on box 2, 1 - m_2 / mu_2,
#: rounds to 1.0, so the proof needs an inverse-iteration vector.
LOPSIDED = np.array([[1.0, 0, 0], [0.01, 0, 0.99], [0.999, 0.001, 0]])


def lopsided():
    return restrict(lmc.TransferModel.from_matrices([LOPSIDED], np.ones((1, 3)), [0],
                                                    m=[1.0, 1.0, 1e-300]))


def cw(B: np.ndarray, x: np.ndarray) -> float:
    """The Collatz-Wielandt ratio ``max_j (B' x)_j / x_j`` of a positive x, by numpy here."""
    return float(np.max((B.T @ x) / x))


def lying(monkeypatch, answers, which="lu"):
    """Replace the transposed solves of ``ClosedLoopSystem.lu`` (or ``.krylov``) by
    ``answers(k, exact)``: the k-th transposed solve (0: mu) gets that vector instead of the
    exact one. Returns the list of k's asked for."""
    real = getattr(ClosedLoopSystem, which)
    asked: list[int] = []

    def fake(self, b, *args, trans=False, **kw):
        exact = real(self, b, *args, trans=trans, **kw)
        if not trans:
            return exact
        asked.append(len(asked))
        return answers(asked[-1], exact)

    monkeypatch.setattr(ClosedLoopSystem, which, fake)
    return asked


@pytest.mark.parametrize("mu", [[0.0, -1.0], [0.0, 1.0], [-5.0, 4.0]])
def test_a_measure_that_is_not_positive_proves_nothing(monkeypatch, mu):
    """Box 1 keeps its mass (rho = 1.5 at gamma 1.5: not transient), box 2 moves to box 1
    with 1/4 and stays with 1/2. Every transposed solve answers ``mu``: with a zero or
    negative entry no ratio is a bound (with [0, -1] box 2's would read 0.75 and box 1's
    -inf), so the loop is not transient, its bound is inf and the message names the
    nonpositive entry; ([-5, 4] is the exact mu.)"""
    P = np.array([[1.0, 0, 0], [0, 1, 0], [0.25, 0.25, 0.5]])
    mdp = restrict(lmc.TransferModel.from_matrices([P], np.ones((1, 3)), [0]))
    assert np.max(np.abs(np.linalg.eigvals(1.5 * P[1:, 1:]))) == 1.5
    lying(monkeypatch, lambda k, exact: np.array(mu))
    ev = evaluate(mdp, np.zeros(2, dtype=int), 1.5)
    assert not ev.transient and ev.rho_bound == float("inf")
    assert "nonpositive entry" in ev.message


def test_where_bicgstab_fails_the_lu_makes_the_proof_steps(monkeypatch):
    """BiCGSTAB asked for (``method="krylov"``) but failing every solve: V and mu come from
    the LU, and so do the inverse-iteration steps that prove the lopsided loop transient (its
    mu rounds to a ratio of 1), with the bound of the exact x = (I - P_u')^-1 1."""
    monkeypatch.setattr(ClosedLoopSystem, "krylov", lambda self, *a, **k: None)
    ev = evaluate(lopsided(), np.zeros(2, dtype=int), 1.0, method="krylov")
    B = LOPSIDED[1:, 1:]
    x = np.linalg.solve(np.eye(2) - B.T, np.ones(2))
    assert ev.solver == "lu" and ev.transient
    assert ev.rho_bound == pytest.approx(cw(B, x), rel=1e-12)


def test_each_step_is_checked_as_it_stands_whatever_its_scale(monkeypatch):
    """The solves answer 1e200 times the exact vector, and the first step a positive vector
    that proves nothing ((1, 1e-10) x 1e200: box 2's ratio is ~1e10). The second step, from
    that vector normalized, proves transience; a step from an unnormalized one would
    overflow. Three transposed solves: mu, x_1, x_2."""
    def answers(k, exact):
        return np.array([1e200, 1e190]) if k == 1 else exact * 1e200

    asked = lying(monkeypatch, answers)
    B = LOPSIDED[1:, 1:]
    assert cw(B, np.array([1.0, 1e-10])) > 1
    ev = evaluate(lopsided(), np.zeros(2, dtype=int), 1.0)
    x2 = np.linalg.solve(np.eye(2) - B.T, np.array([1.0, 1e-10]))
    assert ev.transient and asked == [0, 1, 2]
    assert ev.rho_bound == pytest.approx(cw(B, x2), rel=1e-9)


@pytest.mark.parametrize("which", ["lu", "krylov"])
def test_useless_steps_stop_at_the_documented_budget(monkeypatch, which):
    """Every step answers a positive vector with a ratio above one: the LU makes
    ``PROOF_STEPS`` steps after mu, BiCGSTAB (each step costs hundreds of products) one;
    then the loop is not proved transient, with the smallest ratio seen as its bound (mu's,
    which rounds to 1.0)."""
    bad = np.array([1.0, 1e-10])
    asked = lying(monkeypatch, lambda k, exact: exact if k == 0 else bad.copy(), which)
    method = "auto" if which == "lu" else "krylov"
    ev = evaluate(lopsided(), np.zeros(2, dtype=int), 1.0, method=method)
    assert ev.solver == which
    assert len(asked) == 1 + (PROOF_STEPS if which == "lu" else 1)
    assert not ev.transient
    B = LOPSIDED[1:, 1:]
    assert ev.rho_bound == 1.0 == pytest.approx(cw(B, ev.mu), rel=1e-15)
    assert cw(B, bad) > 1e9
    assert "Collatz-Wielandt bound" in ev.message


def test_a_step_that_is_not_positive_ends_the_steps(monkeypatch):
    """The first step answers a vector with a zero entry: no ratio of it bounds anything and
    no further step is made from it (two transposed solves), however good the next would be."""
    asked = lying(monkeypatch, lambda k, exact: exact if k != 1 else np.array([1.0, 0.0]))
    ev = evaluate(lopsided(), np.zeros(2, dtype=int), 1.0)
    assert asked == [0, 1] and not ev.transient


def test_a_later_evaluation_is_kept_unless_it_would_replace_a_proof():
    """The chain keeps the latest evaluation of a policy at a gamma, asked again by the same
    method, except that a proof of transience is never replaced by a failed one: two
    non-transient evaluations (LU, then the M-matrix LU) leave the second kept, and asking
    for it again returns that very object."""
    P = np.array([[1.0, 0, 0], [0, 1, 0], [0.25, 0.25, 0.5]])
    mdp = restrict(lmc.TransferModel.from_matrices([P], np.ones((1, 3)), [0]))
    u = np.zeros(2, dtype=int)
    first = evaluate(mdp, u, 1.5)
    second = evaluate(mdp, u, 1.5, method="mlu")
    assert not first.transient and not second.transient
    assert evaluate(mdp, u, 1.5, method="mlu") is second
    assert evaluate(mdp, u, 1.5) is second  # "auto" takes whatever is kept


def test_an_evaluation_is_its_numbers_not_the_system_it_solved_with():
    """Equality of evaluations leaves out the ClosedLoopSystem (how it was solved)."""
    ev = evaluate(lopsided(), np.zeros(2, dtype=int), 1.0)
    assert ev.system is not None
    assert ev == dataclasses.replace(ev, system=None)


@pytest.mark.parametrize("what", ["cost", "measure"])
def test_a_transient_loop_whose_value_overflows_is_transient_and_says_why(what):
    """Box 1 goes to the target at cost 1; box 2 stays with probability 1/2 at cost 1e308 (or
    with measure 1e308). At gamma 1.5, rho(gamma P_u) = 0.75 (mu = (1, 4) exactly, its ratio
    0.75 exactly) while V_2 = 1e308 / 0.25 (or mu_2) overflows: the loop is transient (a fact
    of P_u), with that bound, and the message names the overflow; policy iteration then ends
    ``error`` with that reason, not with "not transient"."""
    P = np.array([[1.0, 0, 0], [1, 0, 0], [0.5, 0, 0.5]])
    if what == "cost":
        model = lmc.TransferModel.from_matrices([P], np.array([[0.0, 1.0, 1e308]]), [0])
    else:  # the measure of box 2 is 1e308: mu_2 = 4e308 overflows, V = (1, 4) does not
        model = lmc.TransferModel.from_matrices([P], np.ones((1, 3)), [0],
                                                m=[1.0, 1.0, 1e308])
    ev = evaluate(restrict(model), np.zeros(2, dtype=int), 1.5)
    if what == "cost":
        assert ev.V[0] == 1.0 and not np.isfinite(ev.V[1])  # (inf, or NaN after refinement)
        np.testing.assert_array_equal(ev.mu, [1.0, 4.0])
        assert ev.rho_bound == 0.75
    else:
        np.testing.assert_array_equal(ev.V, [1.0, 4.0])
        assert ev.mu[0] == 1.0 and not np.isfinite(ev.mu[1])
        # proved by the inverse-iteration vector x = (I - 1.5 P_u')^-1 1 = (1, 4): ratio 0.75
        assert ev.rho_bound == pytest.approx(0.75, rel=1e-15)
    assert ev.transient and "transient (rho <= 0.75)" in ev.message and "overflow" in ev.message
    sol = lmc.solve(model, gamma=1.5, solver="pi")
    assert sol.status == "error" and "overflow" in sol.message


def test_a_step_whose_ratio_is_exactly_one_is_no_proof_and_the_next_step_is_made(monkeypatch):
    """The first step answers x_1 = (1, 0.99): box 2's ratio is 0.99 * 1 / 0.99 = 1.0 exactly
    (no rounding), a bound rho <= 1 that proves nothing; the next step, from x_1, is exact
    and proves transience. Three transposed solves."""
    x1 = np.array([1.0, 0.99])
    B = LOPSIDED[1:, 1:]
    assert cw(B, x1) == 1.0
    asked = lying(monkeypatch, lambda k, exact: x1.copy() if k == 1 else exact)
    ev = evaluate(lopsided(), np.zeros(2, dtype=int), 1.0)
    x2 = np.linalg.solve(np.eye(2) - B.T, x1)
    assert asked == [0, 1, 2] and ev.transient
    assert ev.rho_bound == pytest.approx(cw(B, x2), rel=1e-12)


def test_a_loop_that_is_not_transient_with_a_measure_that_overflows_says_so():
    """Box 1 keeps its mass (rho = 1.5 at gamma 1.5), box 2 stays with 1/2 and has measure
    1e308: mu_2 = 1e308 / 0.25 overflows while mu_1 = -2 is finite. Not transient, bound inf,
    and the reason is the solve that is not finite (not only its negative entry)."""
    P = np.array([[1.0, 0, 0], [0, 1, 0], [0.5, 0, 0.5]])
    model = lmc.TransferModel.from_matrices([P], np.ones((1, 3)), [0], m=[1.0, 1.0, 1e308])
    ev = evaluate(restrict(model), np.zeros(2, dtype=int), 1.5)
    assert ev.mu[0] == -2.0 and not np.isfinite(ev.mu[1])
    assert not ev.transient and ev.rho_bound == float("inf")
    assert "not finite" in ev.message
