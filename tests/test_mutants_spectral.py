"""Tests written for the survivors of ``mdp/spectral.py``'s full mutation run (issue 19).

spectral.py brackets ``rho* = min_u rho(P^1_u)``; both ends are proved whatever its heuristics
do, so most of its survivors changed *how much work* a bracket takes, or which of equally good
vectors is kept, not the bracket. These tests pin that work where the module documents it (the
search's and the polish's sweep budgets, the greedy method's cost where the Perron estimate is
good, the bisection's tries), its tie rules (the earliest of equal bounds, the largest support),
and the guards that keep a 0 / 0 away from the user. Every count is derived here from the
documented rule, on models whose spectra are known in closed form (diagonal closed loops with
dyadic entries) or by dense numpy.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from problems import count_sweeps

import lmcontrol as lmc
from lmcontrol.mdp import restrict, spectral


def _model(rows: list[list[list[float]]]):
    """A model from closed-loop rows on boxes 1.. (box 0 is the target, which absorbs); each
    control's restricted matrix is given, and the rest of each row leaks to the target."""
    mats = []
    for P1 in rows:
        P1 = np.asarray(P1, dtype=float)
        n = P1.shape[0]
        P = np.zeros((n + 1, n + 1))
        P[0, 0] = 1.0
        P[1:, 1:] = P1
        P[1:, 0] = 1.0 - P1.sum(axis=1)
        mats.append(P)
    G = np.ones((len(mats), mats[0].shape[0]))
    return restrict(lmc.TransferModel.from_matrices(mats, G, [0]))


#: A two-box closed loop with the spectrum {1/4, 1/2}: every product below is exact.
DIAG = [[[0.25, 0.0], [0.0, 0.5]]]


# ----------------------------------------------------------------------------- the search
def test_the_search_stops_after_forty_unchanged_sweeps(monkeypatch):
    """One control: the greedy policy never changes, so the search stops once it has stayed
    the same for SEARCH_STABLE = 40 sweeps after the first: 41 sweeps."""
    mdp = _model(DIAG)
    calls = count_sweeps(monkeypatch, mdp)
    u, x, y = spectral._search(mdp, 1e-10, None)
    assert len(calls) == 41 and not u.any()
    np.testing.assert_array_equal(mdp.closed_loop(u) @ x, mdp.products(x).min(axis=0))


@pytest.mark.parametrize("change_at", [2, 5, 17])
def test_the_search_counts_unchanged_sweeps_from_the_last_change(monkeypatch, change_at):
    """A policy that alternates until sweep ``change_at`` and then stays: the count restarts
    at every change, so the search stops 40 sweeps after the last one."""
    mdp = _model(DIAG)
    calls = count_sweeps(monkeypatch, mdp, lambda t: np.full(2, min(t, change_at) % 2))
    spectral._search(mdp, 1e-10, None)
    assert len(calls) == change_at + 40


def test_a_search_whose_policy_never_settles_stops_at_400_sweeps(monkeypatch):
    """SEARCH_SWEEPS = 400 sweeps at most; what it returns is still a positive vector."""
    mdp = _model(DIAG)
    calls = count_sweeps(monkeypatch, mdp, lambda t: np.full(2, t % 2))
    u, x, y = spectral._search(mdp, 1e-10, None)
    assert len(calls) == 400 and np.all(x > 0)


def test_a_search_whose_products_vanish_gives_up_at_once(monkeypatch):
    """Every box goes straight to the target: the first products are 0 and the search returns
    None after one sweep, without a 0 / 0 (a warning here is an error)."""
    mdp = _model([[[0.0, 0.0], [0.0, 0.0]]])
    calls = count_sweeps(monkeypatch, mdp)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert spectral._search(mdp, 1e-10, None) is None
    assert len(calls) == 1


# ----------------------------------------------------------------------------- lower bounds
def test_of_equal_thresholded_bounds_the_largest_support_is_kept():
    """v = (1, 1e-13) on the spectrum {1/4, 1/2}: every thresholded copy proves exactly 1/4
    (box 1 decides), and the first (v itself, the largest support) is the one returned."""
    mdp = _model(DIAG)
    v = np.array([1.0, 1e-13])
    lb, w = spectral.best_lower_bound(mdp, v)
    assert lb == 0.25
    np.testing.assert_array_equal(w, v)


def test_the_polish_keeps_the_first_of_equal_bounds_and_sweeps_300_times(monkeypatch):
    """From (1, 1) every iterate proves exactly 1/4, so the polish never improves: it makes
    its POLISH_SWEEPS = 300 sweeps (the products never vanish) and returns v itself."""
    mdp = _model(DIAG)
    calls = count_sweeps(monkeypatch, mdp)
    v = np.ones(2)
    lb, w = spectral.polished_lower_bound(mdp, v)
    assert lb == 0.25 and len(calls) == 300
    np.testing.assert_array_equal(w, v)


def test_the_polish_stops_at_the_sweep_that_reaches_its_goal_exactly(monkeypatch):
    """The goal set to the bound the polish reaches at its k-th sweep (taken from runs with
    k - 1 and k sweeps): it stops at that sweep, not later."""
    import test_mutants_bounds as tb

    mdp, _, v = tb._spoiled_perron_vector(0)
    bests = [spectral.polished_lower_bound(mdp, v, sweeps=k)[0] for k in range(8)]
    k = next(k for k in range(1, 8) if bests[k] > bests[k - 1])
    calls = count_sweeps(monkeypatch, mdp)
    lb, _ = spectral.polished_lower_bound(mdp, v, goal=bests[k])
    assert lb == bests[k] and len(calls) == k


def test_a_polish_whose_products_vanish_stops_without_a_division_by_zero(monkeypatch):
    mdp = _model([[[0.0, 0.0], [0.0, 0.0]]])
    calls = count_sweeps(monkeypatch, mdp)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lb, w = spectral.polished_lower_bound(mdp, np.ones(2))
    assert lb == 0.0 and len(calls) == 1


def test_pruning_drops_negative_entries_and_keeps_a_ratio_exactly_at_its_target():
    """On {1/4, 1/2}: a target of exactly 1/4 keeps box 1 (its ratio is not *below* it) and the
    bound is 1/4; a negative entry is a zero of w (never a positive weight)."""
    mdp = _model(DIAG)
    lb, w = spectral.pruned_lower_bound(mdp, np.ones(2), 0.25)
    assert lb == 0.25
    np.testing.assert_array_equal(w, np.ones(2))
    lb, w = spectral.pruned_lower_bound(mdp, np.array([-0.5, 1.0]), 0.5)
    assert lb == 0.5
    np.testing.assert_array_equal(w, [0.0, 1.0])
    lb, w = spectral.pruned_lower_bound(mdp, np.array([1.0, -0.5]), 0.25)  # kept at zero
    assert lb == 0.25
    np.testing.assert_array_equal(w, [1.0, 0.0])
    lb, w = spectral.pruned_lower_bound(mdp, np.ones(2), 0.3)  # box 1 (1/4) is dropped
    assert lb == 0.5
    np.testing.assert_array_equal(w, [0.0, 1.0])


# ----------------------------------------------------------------------------- budgets
def test_the_documented_defaults_of_the_greedy_method():
    """The defaults benchmarks/README's gamma_max figures were measured with (a change must be
    deliberate and change this test)."""
    assert spectral.SpectralOptions() == spectral.SpectralOptions(
        floor=1e-10, switch_tol=1e-12, coarse=1e-6)


@pytest.mark.parametrize("max_iter, limit", [(2000, 100), (7, 7)])
def test_the_greedy_method_evaluates_at_most_100_policies(monkeypatch, max_iter, limit):
    """A step that always changes the policy: the run stops at GREEDY_POLICIES = 100 (or
    ``max_iter``) policies and says so, with no lower bound claimed."""
    mdp = _model(DIAG)
    steps: list[int] = []

    def always_changes(mdp, g, rel, opts):
        steps.append(1)
        g.best_upper = min(g.best_upper, 0.75)
        return True

    monkeypatch.setattr(spectral, "_greedy_step", always_changes)
    sr = spectral.min_spectral_radius(mdp, max_iter=max_iter)
    assert len(steps) == limit and sr.message == f"policy limit ({limit}) reached"
    assert sr.lower == 0.0 and not sr.converged


def test_the_perron_bound_tries_60_shifts_at_most(monkeypatch):
    mdp = _model(DIAG)
    tries: list[float] = []
    monkeypatch.setattr(spectral, "_inverse_steps", lambda Pu, s, x: tries.append(s))
    assert spectral.perron_bound(mdp.closed_loop(np.zeros(2, dtype=np.int64)), 0.6,
                                 np.ones(2), 1e-9) is None
    assert len(tries) == 60


def _banded(n: int, seed: int = 0) -> sp.csr_matrix:
    """A substochastic closed loop on a ring (each box to itself and its two neighbours, rows
    summing to 0.9-0.99): sparse LU without fill beyond the band's corners."""
    rng = np.random.default_rng(seed)
    W = rng.uniform(0.1, 1.0, (n, 3))
    W *= (rng.uniform(0.9, 0.99, n) / W.sum(axis=1))[:, None]
    i = np.arange(n)
    rows = np.repeat(i, 3)
    cols = np.stack([(i - 1) % n, i, (i + 1) % n], axis=1).ravel()
    return sp.csr_matrix((W.ravel(), (rows, cols)), shape=(n, n))


@pytest.mark.parametrize("n", [400, 401])
def test_the_perron_estimate_is_dense_up_to_400_boxes_and_arnoldi_above(monkeypatch, n):
    """DENSE_MAX = 400: up to it the estimate is the dense spectral radius exactly; above it
    shift-invert Arnoldi, with the documented knobs (two eigenvalues, 20 Lanczos vectors at
    most, ARNOLDI_RESTARTS = 30, the requested tolerance), agreeing with the dense radius."""
    Pu = _banded(n)
    dense = float(np.max(np.abs(np.linalg.eigvals(Pu.toarray()))))
    calls: list[dict] = []
    real = spectral.spla.eigs

    def spy(*args, **kwargs):
        calls.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(spectral.spla, "eigs", spy)
    est = spectral._perron_estimate(Pu, 1.0, np.ones(n), 1e-10)
    if n <= 400:
        assert calls == [] and est == dense
    else:
        assert len(calls) == 1 and est == pytest.approx(dense, rel=1e-9, abs=0)
        kw = calls[0]
        assert (kw["k"], kw["ncv"], kw["maxiter"], kw["tol"]) == (2, 20, 30, 1e-10)
        spectral._perron_estimate(Pu, 1.0, np.ones(n), 1e-16)
        assert calls[1]["tol"] == 1e-14  # ARPACK's tolerance no finer than 1e-14


def test_the_perron_bound_asks_arnoldi_for_a_tenth_of_its_accuracy(monkeypatch):
    Pu = _banded(401)
    asked: list[float] = []
    real = spectral._perron_estimate

    def spy(Pu, sigma, v0, rel):
        asked.append(rel)
        return real(Pu, sigma, v0, rel)

    monkeypatch.setattr(spectral, "_perron_estimate", spy)
    assert spectral.perron_bound(Pu, 1.0, np.ones(401), 1e-6) is not None
    assert asked == [pytest.approx(1e-7, rel=1e-15, abs=0)]


def test_the_shifted_solves_are_lu_solves_at_every_size(monkeypatch):
    """The inverse steps and the Arnoldi estimate factorize ``s I - P_u`` and never call
    BiCGSTAB (whose small entries have only absolute accuracy), also from
    SHIFTED_ITERATIVE_MIN boxes on, where other shifted systems would try it first."""
    from lmcontrol.mdp import linsolve

    n = linsolve.SHIFTED_ITERATIVE_MIN
    Pu = _banded(n)
    krylov: list[int] = []
    real = linsolve.bicgstab

    def spy(*args, **kwargs):
        krylov.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(linsolve, "bicgstab", spy)
    assert linsolve.ShiftedSystem(Pu, 1.0, 1.0).solve(np.ones(n)).min() > 0
    assert krylov  # the spy sees BiCGSTAB where a shifted system does use it
    krylov.clear()
    got = spectral._inverse_steps(Pu, 1.0, np.ones(n))
    assert got is not None and got[0].factor is not None and krylov == []
    assert spectral._perron_estimate(Pu, 1.0, np.ones(n), 1e-8) is not None and krylov == []


# ----------------------------------------------------------------------------- the bisection
@pytest.mark.parametrize("sigma_rel", [1e-12, 1e-3])
def test_a_low_estimate_is_recovered_from_above_sigma(monkeypatch, sigma_rel):
    """An Arnoldi estimate 0.1 % below rho(P_u) (dense): the first shift fails, the next is
    just above the known bound sigma (tight or loose), and the bisection then closes on rho:
    a Collatz-Wielandt bound within 4 rel of rho, in far fewer than 60 tries."""
    Pu = _banded(450, seed=3)
    rho = float(np.max(np.abs(np.linalg.eigvals(Pu.toarray()))))
    monkeypatch.setattr(spectral, "_perron_estimate", lambda *a: rho * (1 - 1e-3))
    tries: list[float] = []
    real = spectral._inverse_steps

    def spy(Pu, s, x):
        tries.append(s)
        return real(Pu, s, x)

    monkeypatch.setattr(spectral, "_inverse_steps", spy)
    rel = 1e-8
    got = spectral.perron_bound(Pu, rho * (1 + sigma_rel), np.ones(450), rel)
    assert got is not None
    U, x, _ = got
    assert rho * (1 - 1e-13) <= U <= rho * (1 + 4 * rel) and np.all(Pu @ x <= U * x)
    assert tries[0] < rho < tries[1] <= rho * (1 + sigma_rel) * (1 + 2 * rel)
    assert len(tries) <= 30


# ------------------------------------------------------------ the cost above DENSE_MAX
@pytest.mark.parametrize("bad_start", [False, True])
def test_the_greedy_cost_where_arnoldi_estimates(monkeypatch, bad_start):
    """459 boxes (Arnoldi estimates rho(P_u)): where the estimate is good the cost is the
    documented one: per evaluated policy one Arnoldi factorization and one inverse-step
    factorization, the last step one more (just below rho), three solves each and one for the
    lower bound: ``inverse factorizations = iterations + 1 = Arnoldi ones + 1``, ``solves =
    3 iterations + 2``, ``iterations = policy changes + 2``; and the bracket is proved and
    contains the dense radius of its policy."""
    from problems import random_model

    mdp = restrict(random_model(0, 460, 2, g_high=5.0, random_m=False))
    made: list[bool] = []  # per factorization: made by the inverse steps (not by Arnoldi)
    solves: list[int] = []
    real, estimate = spectral.ShiftedSystem, spectral._perron_estimate
    arnoldi = [False]

    def flagged(*args):
        arnoldi[0] = True
        try:
            return estimate(*args)
        finally:
            arnoldi[0] = False

    class Counted:
        def __init__(self, Pu, s, rel_shift):
            self._system = real(Pu, s, rel_shift)
            self.inverse = not arnoldi[0]
            made.append(self.inverse)

        def solve(self, b):
            solves.extend([1] if self.inverse else [])
            return self._system.solve(b)

    monkeypatch.setattr(spectral, "_perron_estimate", flagged)
    monkeypatch.setattr(spectral, "ShiftedSystem", Counted)
    start = np.ones(mdp.n, dtype=np.int64) if bad_start else None
    sr = spectral.min_spectral_radius(mdp, tol=1e-9, start=start)
    inverse = sum(made)
    assert sr.converged and sr.message == ""
    assert inverse == sr.iterations + 1 and len(made) - inverse == sr.iterations
    assert sr.iterations == sr.policy_changes + 2 and len(solves) == 3 * sr.iterations + 2
    rho = float(np.max(np.abs(np.linalg.eigvals(mdp.closed_loop(sr.policy).toarray()))))
    assert sr.lower <= rho * (1 + 1e-12) and rho <= sr.upper * (1 + 1e-12)
    assert sr.upper <= (1 + 1e-9) * sr.lower
    assert (sr.policy_changes >= 1) if bad_start else (sr.policy_changes == 0)


@pytest.mark.parametrize("tol, fine", [(1e-7, 1e-9), (1e-12, 1e-13)])
def test_the_final_step_brackets_rho_to_the_documented_accuracy(monkeypatch, tol, fine):
    """Once the policy is stable the Perron bound is confirmed at ``min(1e-9, tol / 10)``
    (SpectralOptions.coarse): where the estimate is exact (dense, n <= DENSE_MAX) its last two
    shifts are ``rho (1 + fine)`` (positive: above rho) and ``U (1 - 2 fine)`` with U = rho up
    to rounding (negative: below), rho by dense numpy."""
    import test_mutants_bounds as tb

    _, mdp, rho, _ = tb._small(*tb.SMALL[0])
    tries: list[tuple[float, bool]] = []
    real = spectral._inverse_steps

    def spy(Pu, s, x):
        got = real(Pu, s, x)
        tries.append((s, got is not None))
        return got

    monkeypatch.setattr(spectral, "_inverse_steps", spy)
    sr = spectral.min_spectral_radius(mdp, tol=tol)
    (above, ok_above), (below, ok_below) = tries[-2:]
    assert sr.converged and ok_above and not ok_below
    assert above == pytest.approx(rho * (1 + fine), rel=1e-14, abs=0)
    assert below == pytest.approx(rho * (1 - 2 * fine), rel=1e-14, abs=0)


def test_the_inverse_steps_add_a_floor_of_1e_12_of_the_largest_entry():
    """On the diagonal loop {1/4, 1/2} the three steps ``x <- (s I - P_u)^{-1} (x + 1e-12
    max x)`` (normalized) are computed here box by box: box 1, outside the Perron support,
    keeps a weight that the floor (GREEDY_FLOOR = 1e-12) raises measurably above its start's."""
    mdp = _model(DIAG)
    Pu = mdp.closed_loop(np.zeros(2, dtype=np.int64))
    s = 0.5 * (1 + 1e-6)
    x = np.array([1.0, 1.0])
    for _ in range(3):
        z = (x + 1e-12 * x.max()) / (s - np.array([0.25, 0.5]))
        x = z / z.max()
    got = spectral._inverse_steps(Pu, s, np.ones(2))
    assert got is not None
    np.testing.assert_allclose(got[1], x, rtol=1e-12, atol=0)
    r = (s - 0.5) / (s - 0.25)  # box 1's share per step without the floor: r^3 after three
    assert x[0] > 1.2 * r**3  # the floor is a fifth of box 1's weight here


def test_a_distant_deadline_does_not_cut_the_search_short(monkeypatch):
    """With a time limit of 1000 s the search gets half of it: on the one-control loop it
    still stops by its own rule (41 sweeps), not at the deadline; called directly with a
    deadline 1000 s away, the same."""
    import time

    mdp = _model(DIAG)
    calls = count_sweeps(monkeypatch, mdp)
    spectral._search(mdp, 1e-10, time.perf_counter() + 1000.0)
    assert len(calls) == 41
    searched: list[int] = []
    search = spectral._search

    def spy(*args):
        calls.clear()
        got = search(*args)
        searched.append(len(calls))
        return got

    monkeypatch.setattr(spectral, "_search", spy)
    sr = spectral.min_spectral_radius(mdp, tol=1e-9, time_limit=1000.0)
    assert searched == [41] and sr.converged


def test_where_the_search_is_exact_its_bound_starts_the_greedy_method_above_rho(monkeypatch):
    """On {1/4, 1/2} the search's Collatz-Wielandt bound is exactly rho = 1/2 and is the
    greedy method's first sigma; its first shift is ``min(estimate, sigma) (1 + rel)``, above
    rho, so the run has the documented cost (factorizations = iterations + 1 = 3), not one
    more."""
    import test_mutants_bounds as tb

    mdp = _model(DIAG)
    made, _ = tb._count_factorizations(monkeypatch)
    sr = spectral.min_spectral_radius(mdp, tol=1e-9)
    assert sr.converged and sr.lower <= 0.5 <= sr.upper
    assert len(made) == sr.iterations + 1 == 3 and min(made) > 0.5 * (1 - 1e-8)


@pytest.mark.parametrize("case", [0, 1, 2])
def test_where_pruning_reaches_its_target_no_polish_is_needed(monkeypatch, case):
    """At the greedy fixed point of the small models the pruned inverse-iteration vector
    proves ``upper / (1 + tol / 2)`` at once: the polish is never called, and the lower end is
    at least that target (rho* by brute force inside the bracket)."""
    import test_mutants_bounds as tb

    _, mdp, rho, _ = tb._small(*tb.SMALL[case])
    polished: list[int] = []
    real = spectral.polished_lower_bound
    monkeypatch.setattr(spectral, "polished_lower_bound",
                        lambda *a, **k: polished.append(1) or real(*a, **k))
    tol = 1e-9
    sr = spectral.min_spectral_radius(mdp, tol=tol)
    assert polished == [] and sr.converged
    assert sr.lower >= sr.upper / (1 + 0.5 * tol)
    assert sr.lower <= rho * (1 + 1e-12) <= sr.upper * (1 + 2e-12)


# ------------------------------------------------- the bisection's steps and its stop rule
def _recorded_tries(monkeypatch, Pu) -> list[tuple[float, float | None]]:
    """Record every shift the Perron bound tries, with the Collatz-Wielandt bound U of its
    positive x (None where the try failed), computed here from the returned x."""
    tries: list[tuple[float, float | None]] = []
    real = spectral._inverse_steps

    def spy(P, s, x):
        got = real(P, s, x)
        tries.append((s, None if got is None else float(np.max((Pu @ got[1]) / got[1]))))
        return got

    monkeypatch.setattr(spectral, "_inverse_steps", spy)
    return tries


def test_a_high_estimate_is_left_in_steps_of_ten_percent(monkeypatch):
    """An estimate 50 % above rho(P_u), under a loose sigma: while no shift has failed, the
    next shift is ``hi (1 - 2 rel)`` after the first, then ``hi (1 - 0.1)``, where hi is
    ``min(s, U)`` of the last positive try; once one fails the shifts bisect, and the result
    is a proved bound within 4 rel of rho (dense numpy)."""
    Pu = _banded(450, seed=5)
    rho = float(np.max(np.abs(np.linalg.eigvals(Pu.toarray()))))
    monkeypatch.setattr(spectral, "_perron_estimate", lambda *a: 1.5 * rho)
    tries = _recorded_tries(monkeypatch, Pu)
    rel = 1e-8
    U, x, _ = spectral.perron_bound(Pu, 2.0, np.ones(450), rel)  # a loose sigma
    assert rho * (1 - 1e-13) <= U <= rho * (1 + 4 * rel) and np.all(Pu @ x <= U * x)
    first_fail = next(k for k, (_, u) in enumerate(tries) if u is None)
    assert first_fail >= 2  # the first step down (2 rel) is still above rho
    for k in range(1, first_fail + 1):
        s_prev, U_prev = tries[k - 1]
        factor = 1 - 2 * rel if k == 1 else 0.9
        assert tries[k][0] == pytest.approx(min(s_prev, U_prev) * factor, rel=1e-15, abs=0)


def test_the_bisection_stops_once_the_bracket_is_within_three_rel(monkeypatch):
    """A low estimate (0.1 % below rho): the shifts bisect ``[lo, hi]`` (lo the last failed
    shift, hi ``min(s, U)`` of the last positive try) and stop at the first try after which
    ``hi <= lo (1 + 3 rel)``, not before and not later (the width halves each try, so a stop at
    6 rel would come one try early)."""
    Pu = _banded(450, seed=3)
    rho = float(np.max(np.abs(np.linalg.eigvals(Pu.toarray()))))
    monkeypatch.setattr(spectral, "_perron_estimate", lambda *a: rho * (1 - 1e-3))
    tries = _recorded_tries(monkeypatch, Pu)
    rel = 1e-8
    assert spectral.perron_bound(Pu, 1.0, np.ones(450), rel) is not None
    lo, hi, closed = 0.0, np.inf, []
    for s, U in tries:
        lo, hi = (lo, min(s, U)) if U is not None else (s, hi)
        closed.append(hi <= lo * (1 + 3 * rel))
    assert closed[-1] and not any(closed[:-1]) and len(tries) > 5


@pytest.mark.parametrize("below, first_positive", [(1.5e-15, 3), (0.5e-15, 2)])
def test_below_rounding_the_shift_rises_by_1e_15_per_failed_try(monkeypatch, below,
                                                              first_positive):
    """With ``rel = 0`` and a bound sigma a few ulps below rho (a Collatz-Wielandt bound
    rounded down), each shift after a failed one is ``max(sigma, lo) (1 + rel) (1 + 1e-15)``:
    on the 1 x 1 loop ``[1/2]`` the first try is sigma itself and fails, and a shift passes rho
    once the factors ``1 + 1e-15`` have made up the gap."""
    Pu = sp.csr_matrix(np.array([[0.5]]))
    tries = _recorded_tries(monkeypatch, Pu)
    sigma = 0.5 * (1 - below)
    got = spectral.perron_bound(Pu, sigma, np.ones(1), 0.0, confirm=False)
    assert got is not None and got[0] == 0.5
    ok = [U is not None for _, U in tries]
    assert ok == [False] * (first_positive - 1) + [True]
    assert all(s < 0.5 for s, _ in tries[:-1]) and tries[-1][0] > 0.5


# ------------------------------------------------------------ the lower end and its target
def test_a_slower_class_within_tol_but_outside_half_of_it_is_pruned():
    """Two boxes that do not communicate, with rates 1/2 and r just below ``1/2 / (1 + tol/2)``
    (inside tol of rho* = 1/2, outside half of it): pruning to ``upper / (1 + tol / 2)`` drops
    the slower box, so the lower end is rho* exactly, proved by the first box alone."""
    tol = 1e-7
    r = 0.5 / (1 + 0.75 * tol)
    mdp = _model([[[0.5, 0.0], [0.0, r]]])
    sr = spectral.min_spectral_radius(mdp, tol=tol)
    assert sr.converged and sr.upper == 0.5 and sr.lower == 0.5
    assert sr.w[1] == 0.0 and sr.w[0] > 0.0


def test_a_policy_limit_claims_no_lower_end(monkeypatch):
    """From the worst policy, one evaluated policy (``max_iter=1``) is an improvement step, not
    a fixed point: the run stops at the policy limit with a proved upper end (rho of the
    policy it evaluated, by dense numpy, is at most it) and no lower end (0, w = 0), as
    documented; with the limit lifted the same start converges."""
    import test_mutants_bounds as tb

    _, mdp, rho, worst = tb._small(*tb.SMALL[0])
    sr = spectral.min_spectral_radius(mdp, tol=1e-9, start=worst, max_iter=1)
    assert sr.message == "policy limit (1) reached" and sr.iterations == 1
    assert sr.lower == 0.0 and not sr.w.any() and not sr.converged
    radius = float(np.max(np.abs(np.linalg.eigvals(mdp.closed_loop(sr.policy).toarray()))))
    assert radius <= sr.upper * (1 + 1e-12) and rho <= sr.upper * (1 + 1e-12)
    full = spectral.min_spectral_radius(mdp, tol=1e-9, start=worst)
    assert full.converged and full.lower > 0.0
