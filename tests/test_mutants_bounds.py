"""Tests written for the survivors of the full mutation runs of the gamma_max bounds
(``benchmarks/mutation.py``, issue 19: ``farkas.py``, ``gamma.py``, ``spectral.py``; the
survivors argued equivalent are listed in ``benchmarks/README.md``).

As in ``tests/test_mutants_kernel.py``, each test checks the mathematics against an independent
computation (the Farkas inequalities in exact rationals, dense numpy on dyadic data whose sums
are exact, a hand-derived chain) on small models, so that it is fast: these run first for
every mutant and in CI.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol.mdp import check_farkas, farkas, repair_farkas, restrict


def exact_farkas(P: list[np.ndarray], m: np.ndarray, gamma: float, w: np.ndarray) -> bool:
    """``m'w > 0`` and ``gamma P_a w >= w`` for every control, in exact rationals (``P`` the
    matrices on the non-target boxes as stored, row i = from box i)."""
    g = Fraction(gamma)
    wf = [Fraction(float(x)) for x in w]
    if sum(Fraction(float(a)) * b for a, b in zip(m, wf, strict=True)) <= 0:
        return False
    return all(g * sum(Fraction(float(p)) * b for p, b in zip(row, wf, strict=True)) >= wj
               for Pa in P for row, wj in zip(Pa, wf, strict=True))


# ----------------------------------------------------------------------------- farkas.py
#: The ladder of repair_farkas, as documented (farkas.THRESHOLDS)
LADDER = (0.0, 1e-14, 1e-12, 1e-10, 1e-8, 1e-6, 1e-4, 1e-3, 1e-2, 1e-1, 0.3)


def _ladder_model():
    """Target 0 and five boxes: the core (1) keeps half of its mass, ``need`` (2) goes to the
    core, ``dep`` (3) to ``need``, the spoiler (4) to the target and ``z`` (5) to the spoiler.
    At gamma 2.5 a nonnegative w on core, need and dep with ``w_dep <= 2.5 w_need`` is a Farkas
    vector; a positive entry on the spoiler is not (its row is 0 < w_4), nor is a negative one
    (then z's row is 2.5 w_4 < 0 = w_5). Returns the model and its matrix."""
    P = np.zeros((6, 6))
    P[0, 0] = 1.0
    P[1, 1] = P[1, 0] = 0.5
    P[2, 1] = P[3, 2] = P[4, 0] = P[5, 4] = 1.0
    return lmc.TransferModel.from_matrices([P], np.ones((1, 6)), [0]), P


@pytest.mark.parametrize("rung", range(len(LADDER)))
def test_each_rung_of_the_ladder_is_the_first_to_repair_a_candidate_spoiled_below_it(rung):
    """A candidate whose spoiler sits at 0.9 t (t the rung's threshold; a crumb -1e-20 for
    the first rung, t = 0) and whose needed entries at 1.5 t and 3 t (1.5e-15 and 3e-15 for
    the first rung) lie above it: the copy at that rung drops the spoiler and keeps the rest,
    so it is the first copy that is a Farkas vector (exact rationals). repair_farkas returns
    exactly that copy (a multiple of it by a power of two): a rung moved up (t -> 2 t) drops
    the needed entry and returns a smaller support or nothing."""
    gamma = 2.5
    model, P0 = _ladder_model()
    mdp = restrict(model)
    P = [P0[1:, 1:]]
    t = LADDER[rung]
    need = (1.5 * t, 3 * t) if t else (1.5e-15, 3e-15)
    spoiler = 0.9 * t if t else -1e-20
    cand = np.array([1.0, *need, spoiler, 0.0])
    expected = np.array([1.0, *need, 0.0, 0.0])
    assert not exact_farkas(P, mdp.m1, gamma, cand)
    assert exact_farkas(P, mdp.m1, gamma, expected)
    for lower in LADDER[:rung]:  # every lower rung keeps the spoiler (or the crumb)
        copy = np.where(cand > lower, cand, 0.0)
        assert copy[3] == spoiler and not exact_farkas(P, mdp.m1, gamma, copy)
    fixed = repair_farkas(mdp, gamma, cand, "ladder")
    assert fixed.verified and fixed.nonnegative and fixed.source == "ladder"
    np.testing.assert_array_equal(fixed.w / fixed.w[0], expected)
    assert exact_farkas(P, mdp.m1, gamma, fixed.w)


def test_thresholded_zeroes_the_entries_at_the_threshold_and_keeps_those_above():
    """"Entries at or below thr * max v set to zero": an entry exactly at a threshold goes,
    the next float above it stays (max v = 1, so thr * max v = thr exactly)."""
    levels = np.asarray(farkas.THRESHOLDS)
    above = np.nextafter(levels, 1.0)
    copies = list(farkas.thresholded(np.array([1.0, *levels, *above])))
    assert len(copies) == levels.size
    for thr, copy in zip(levels, copies, strict=True):
        assert copy[0] == 1.0
        np.testing.assert_array_equal(copy[1:levels.size + 1], np.where(levels > thr, levels, 0))
        np.testing.assert_array_equal(copy[levels.size + 1:], np.where(above > thr, above, 0))


def _two_box_model():
    """Target 0; box 1 stays, box 2 goes to the target: (1, 0) is a Farkas vector at 1.5."""
    P = np.array([[1.0, 0, 0], [0, 1, 0], [1, 0, 0]])
    return lmc.TransferModel.from_matrices([P, P], np.ones((2, 3)), [0])


def test_a_candidate_that_is_not_finite_is_not_repaired():
    """(1, -inf) (an overflowed ray) is not a finite vector: repair_farkas returns its failed
    check, though its thresholded copy (1, 0) would be a Farkas vector (exact rationals)."""
    mdp = restrict(_two_box_model())
    P = [np.array([[1.0, 0], [0, 0]])] * 2
    assert exact_farkas(P, mdp.m1, 1.5, np.array([1.0, 0.0]))
    for bad in ([1.0, -np.inf], [1.0, np.nan], [np.inf, 0.0]):
        res = repair_farkas(mdp, 1.5, np.array(bad))
        assert not res.verified and res.violation == float("inf")
        assert "finite" in res.message


def test_rows_proved_violated_need_no_exact_arithmetic(monkeypatch):
    """Target 0; box 1 keeps half of its mass (at gamma 2 a tight row: 2 * 1/2 = 1), box 2
    goes to the target. w = (1, 1) is no Farkas vector (box 2's row: 0 < 1, in exact
    rationals), and its upper bound already says so: refused without exact arithmetic, though
    box 1's row is one only exact arithmetic decides. w = (1, 0) is decided exactly (and holds)."""
    P = np.array([[1.0, 0, 0], [0.5, 0.5, 0], [1, 0, 0]])
    mdp = restrict(lmc.TransferModel.from_matrices([P], np.ones((1, 3)), [0]))
    Pr = [P[1:, 1:]]
    calls = []
    exact = farkas._exact_rows_hold

    def spy(A, rows, w, gamma):
        calls.append(len(rows))
        return exact(A, rows, w, gamma)

    monkeypatch.setattr(farkas, "_exact_rows_hold", spy)
    assert not exact_farkas(Pr, mdp.m1, 2.0, np.ones(2))
    assert not check_farkas(mdp, 2.0, np.ones(2)).verified
    assert calls == []
    assert exact_farkas(Pr, mdp.m1, 2.0, np.array([1.0, 0.0]))
    assert check_farkas(mdp, 2.0, np.array([1.0, 0.0])).verified
    assert calls == [1]


def test_the_exact_budget_is_the_documented_500000_products():
    """512 boxes, two controls, gamma 2, w = 1: 979 rows are tight (their dyadic entries sum
    to exactly 1/2, so numpy's sums are exact: w is a Farkas vector), with 500,001 products
    between them; the other 45 rows keep all their mass (slack). One product beyond the
    documented budget of 500,000: undecided, so no proof (conservative)."""
    n = 512
    P0 = np.zeros((n + 1, n + 1))
    P0[0, 0] = 1.0
    P0[1:, 1:] = 2.0**-10  # 512 successors: 1/2
    P1 = np.zeros_like(P0)
    P1[0, 0] = 1.0
    P1[1:465, 1:] = 2.0**-10  # 464 rows of 512 products
    P1[465, 1:257] = 2.0**-9  # 256
    P1[466, 1:33] = 2.0**-6  # 32
    P1[467, 1] = 0.5  # 1
    P1[468:, 1] = 1.0  # slack rows: 2 * 1 > 1
    tight = sum(int(np.count_nonzero(Pa[1:, 1:][Pa[1:, 1:].sum(axis=1) == 0.5]))
                for Pa in (P0, P1))
    assert tight == 500_001
    for Pa in (P0, P1):  # sums of powers of two: exact in floating point
        sums = Pa[1:, 1:] @ np.ones(n)
        assert np.all((sums == 0.5) | (sums == 1.0))
    mdp = restrict(lmc.TransferModel.from_matrices([P0, P1], np.ones((2, n + 1)), [0]))
    cert = check_farkas(mdp, 2.0, np.ones(n))
    assert not cert.verified and cert.violation == 0.0
