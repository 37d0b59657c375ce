"""Tests written for the survivors of the full mutation runs of the gamma_max bounds
(``benchmarks/mutation.py``, issue 19: ``farkas.py``, ``gamma.py``, ``spectral.py``; the
survivors argued equivalent are listed in ``benchmarks/README.md``).

As in ``tests/test_mutants_kernel.py``, each test checks the mathematics against an independent
computation (the Farkas inequalities in exact rationals, dense numpy on dyadic data whose sums
are exact, a hand-derived chain) on small models, so that it is fast: these run first for
every mutant and in CI.
"""

from __future__ import annotations

import dataclasses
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


# ----------------------------------------------------------------------------- spectral.py
#: Small random models (problems.random_model) whose every box reaches the target: brute
#: force over their 3^7, 2^8, 2^6 policies is cheap.
SMALL = ((1, 8, 3), (3, 9, 2), (5, 7, 2))


def _small(seed: int, N: int, M: int):
    """The model, its restricted data, and (rho*, the worst policy) by brute force over every
    policy (dense eigenvalues, computed here)."""
    import itertools

    from problems import random_model, restricted_dense

    model = random_model(seed, N, M, g_high=5.0, random_m=False)
    dense, _, _ = restricted_dense(model)
    n = dense[0].shape[0]
    radii = {u: float(np.max(np.abs(np.linalg.eigvals(
        np.stack([dense[a][j] for j, a in enumerate(u)])))))
        for u in itertools.product(range(M), repeat=n)}
    worst = max(radii, key=radii.__getitem__)
    return model, restrict(model), min(radii.values()), np.array(worst, dtype=np.int64)


def _count_factorizations(monkeypatch) -> tuple[list[float], list[int]]:
    """Record the shift of every ShiftedSystem spectral.py factorizes, and every solve."""
    from lmcontrol.mdp import spectral

    made: list[float] = []
    solves: list[int] = []
    real = spectral.ShiftedSystem

    class Counted:
        def __init__(self, *args, **kwargs):
            self._system = real(*args, **kwargs)
            made.append(args[1])

        def solve(self, b, *args, **kwargs):
            solves.append(len(made))
            return self._system.solve(b, *args, **kwargs)

        def __getattr__(self, name):
            return getattr(self._system, name)

    monkeypatch.setattr(spectral, "ShiftedSystem", Counted)
    return made, solves


@pytest.mark.parametrize("case", SMALL)
@pytest.mark.parametrize("bad_start", [False, True])
def test_the_greedy_method_brackets_rho_star_at_the_documented_cost(monkeypatch, case,
                                                                    bad_start):
    """rho* by brute force over every policy lies in [lower, upper], of relative width at most
    tol. The cost is the documented one where the Perron estimate is exact (dense eigenvalues,
    n <= DENSE_MAX): each improvement step one factorization (the first shift just above the
    estimate is positive, and an improvement step needs no more), the final step at the fine
    accuracy two (just above and just below), so ``factorizations = iterations + 1`` and
    ``iterations = policy changes + 2``; each positive try three inverse steps, the failed
    one (just below) one solve, and the lower bound one more: ``solves = 3 iterations + 2``.
    The policy search finds an optimal policy on these models (no change); from the worst
    policy (rho = 1) a few switches reach one."""
    from lmcontrol.mdp.spectral import min_spectral_radius

    _, mdp, rho, worst = _small(*case)
    made, solves = _count_factorizations(monkeypatch)
    sr = min_spectral_radius(mdp, tol=1e-9, start=worst if bad_start else None)
    assert sr.converged and sr.message == ""
    assert sr.lower <= rho * (1 + 1e-12) and rho <= sr.upper * (1 + 1e-12)
    assert sr.upper <= (1 + 1e-9) * sr.lower
    Pu = mdp.closed_loop(sr.policy).toarray()
    assert float(np.max(np.abs(np.linalg.eigvals(Pu)))) == pytest.approx(rho, rel=1e-12)
    assert len(made) == sr.iterations + 1 and sr.iterations == sr.policy_changes + 2
    assert len(solves) == 3 * sr.iterations + 2
    assert (sr.policy_changes >= 1) if bad_start else (sr.policy_changes == 0)
    # both ends are what they claim: P_u x <= upper x, and min_a P^1_a w >= lower w
    assert np.all(mdp.closed_loop(sr.policy) @ sr.x <= sr.upper * sr.x * (1 + 1e-12))
    low = mdp.products(sr.w).min(axis=0)
    pos = sr.w > 0
    assert pos.any() and np.all(low[pos] >= sr.lower * sr.w[pos] * (1 - 1e-12))


@pytest.mark.parametrize("k", [-900, 900])
def test_the_lower_bounds_and_the_perron_bound_are_scale_free(k):
    """Multiplying the vector by 2^k (exact) changes no bound and no normalized vector: the
    thresholded, pruned and polished lower bounds and the Perron bound of the optimal closed
    loop are bit for bit those of the unscaled vector (their vectors are scaled by 2^k or
    normalized to max 1)."""
    from lmcontrol.mdp import spectral

    _, mdp, rho, _ = _small(*SMALL[0])
    sr = spectral.min_spectral_radius(mdp, tol=1e-9)
    rng = np.random.default_rng(0)
    v = sr.x * rng.uniform(0.9, 1.1, sr.x.size)  # not the Perron vector: the bounds differ
    v /= v.max()
    c = 2.0**k
    lb, w = spectral.best_lower_bound(mdp, v)
    lb_c, w_c = spectral.best_lower_bound(mdp, c * v)
    assert 0 < lb <= rho and lb_c == lb
    np.testing.assert_array_equal(w_c, c * w)
    target = rho * 0.8
    pr, pw = spectral.pruned_lower_bound(mdp, v, target)
    pr_c, pw_c = spectral.pruned_lower_bound(mdp, c * v, target)
    assert pr_c == pr and pr > 0
    np.testing.assert_array_equal(pw_c, c * pw)
    po, qw = spectral.polished_lower_bound(mdp, v, goal=rho * (1 - 1e-9))
    po_c, qw_c = spectral.polished_lower_bound(mdp, c * v, goal=rho * (1 - 1e-9))
    assert po_c == po and lb <= po <= rho * (1 + 1e-12)
    assert qw_c.max() in (1.0, c) and np.array_equal(qw_c / qw_c.max(), qw / qw.max())
    Pu = mdp.closed_loop(sr.policy)
    U, x, _ = spectral.perron_bound(Pu, 1.0, v, 1e-9)
    U_c, x_c, _ = spectral.perron_bound(Pu, 1.0, c * v, 1e-9)
    assert U_c == U and x.max() == x_c.max() == 1.0
    np.testing.assert_array_equal(x_c, x)
    assert rho <= U * (1 + 1e-12) and U <= rho * (1 + 3e-9)


def _exactly_one_over(x: float) -> float | None:
    """A float g with ``g * x == 1.0`` exactly in floating point (None if the neighbours of
    1/x miss)."""
    g = 1.0 / x
    for _ in range(4):
        for cand in (g, float(np.nextafter(g, np.inf)), float(np.nextafter(g, 0.0))):
            if cand * x == 1.0:
                return cand
        g = float(np.nextafter(g, np.inf))
    return None


@pytest.mark.parametrize("case", SMALL[1:])  # both ends have an exact reciprocal there
def test_decide_gamma_at_the_ends_of_the_bracket(case):
    """``decide_gamma * lower >= 1`` is infeasible (gamma P^1_a w >= gamma lower w = w: a Farkas
    vector, the boundary included), ``decide_gamma * upper < 1`` feasible and only then (at
    ``gamma upper = 1`` the closed loop ``gamma P_u`` may have spectral radius one: no
    proof). At a gamma with ``gamma * lower == 1.0`` exactly the run says infeasible; at one
    with ``gamma * upper == 1.0`` exactly it does not say feasible. Both ends are those of the
    same run without decide_gamma (the run is deterministic)."""
    from lmcontrol.mdp.spectral import Decision, min_spectral_radius

    _, mdp, rho, _ = _small(*case)
    sr = min_spectral_radius(mdp, tol=1e-9)
    assert sr.decided == Decision.UNKNOWN and sr.lower <= rho * (1 + 1e-12)
    at_lower = _exactly_one_over(sr.lower)
    at_upper = _exactly_one_over(sr.upper)
    assert at_lower is not None and at_upper is not None
    low = min_spectral_radius(mdp, tol=1e-9, decide_gamma=at_lower)
    assert low.lower == sr.lower and low.decided == Decision.INFEASIBLE
    high = min_spectral_radius(mdp, tol=1e-9, decide_gamma=at_upper)
    assert high.upper == sr.upper and high.decided != Decision.FEASIBLE
    if at_upper * sr.lower < 1.0:  # inside the bracket's gap: neither end is proved
        assert high.decided == Decision.UNKNOWN
    below = min_spectral_radius(mdp, tol=1e-9, decide_gamma=float(np.nextafter(at_upper, 0)))
    assert below.decided == Decision.FEASIBLE


@pytest.mark.parametrize("case", SMALL)
def test_a_bracket_wider_than_its_tolerance_is_not_called_converged(case):
    """At tol = 1e-16 the proved bracket (a relative 2e-16 to 4e-16 wide here, the lower
    bound at its rounding floor) is wider than asked: not converged, and said so; every
    converged bracket is within ``(1 + tol) lower``. Both ends still hold rho* (brute force)."""
    from lmcontrol.mdp.spectral import min_spectral_radius

    _, mdp, rho, _ = _small(*case)
    for tol in (1e-16, 1e-9):
        sr = min_spectral_radius(mdp, tol=tol)
        assert sr.lower <= rho * (1 + 1e-12) and sr.upper >= rho * (1 - 1e-12)
        assert sr.converged == (sr.upper <= (1 + tol) * sr.lower)
        assert sr.converged or "short of the upper" in sr.message


def test_a_run_stopped_by_its_time_limit_says_so():
    from lmcontrol.mdp.spectral import Decision, min_spectral_radius

    _, mdp, _, _ = _small(*SMALL[0])
    sr = min_spectral_radius(mdp, tol=1e-9, time_limit=1e-9, decide_gamma=1.5)
    assert sr.hit_time_limit and sr.message == "time limit reached"
    assert not sr.converged and sr.decided == Decision.UNKNOWN
    assert not min_spectral_radius(mdp, tol=1e-9).hit_time_limit


# ----------------------------------------------------------------------------- gamma.py
def test_a_gamma_max_prints_its_bracket_not_its_certificate():
    """repr and str of a GammaMax name the bracket; the Farkas vector (one entry per box, the
    grid's size) stays out of the repr (``field(repr=False)``)."""
    from problems import leak_chain

    from lmcontrol.mdp import gamma_max

    gm = gamma_max(leak_chain((0.8, 0.5, 0.9)), tol=1e-9)
    assert gm.certificate is not None and gm.upper_verified
    text = repr(gm)
    assert "certificate=" not in text and f"lower={gm.lower!r}" in text
    assert "gamma_max = " in str(gm)


@pytest.mark.parametrize("refused", [0, 3, 8])
def test_the_upper_end_tries_the_documented_bumps_in_order(monkeypatch, refused):
    """gamma_max's upper end (spectral method) is the first of ``(1 / rho_lower)(1 + k eps)``
    for k = 64 (``UPPER_ULPS``), 128, 256, ... at which the Farkas vector verifies, eight
    tries (``_verified_upper``'s docstring). The check is spied on and its first ``refused``
    verdicts turned down: the tries are exactly that ladder, the upper end is the first
    accepted bump and is a Farkas vector in exact rationals, and after eight refusals the end
    is the eighth bump, reported unverified."""
    import importlib

    from lmcontrol.mdp import gamma_max

    gmod = importlib.import_module("lmcontrol.mdp.gamma")
    real, tried = gmod.check_farkas, []

    def spy(mdp, g, w):
        tried.append(g)
        res = real(mdp, g, w)
        return res if len(tried) > refused else dataclasses.replace(res, verified=False)

    monkeypatch.setattr(gmod, "check_farkas", spy)
    from problems import restricted_dense

    model, mdp, _, _ = _small(*SMALL[0])
    gm = gamma_max(model, tol=1e-9)
    assert gm.method == "spectral policy iteration"
    eps = np.finfo(float).eps
    ladder = [(1.0 / gm.rho_lower) * (1.0 + k * eps) for k in (64 * 2 ** i for i in range(8))]
    assert tried == ladder[:min(refused + 1, 8)]
    assert gm.upper == ladder[min(refused, 7)] and gm.upper_verified == (refused < 8)
    if refused < 8:
        dense, _, _ = restricted_dense(model)
        assert exact_farkas(list(dense), mdp.m1, gm.upper, gm.certificate[model.nontarget])


@pytest.mark.parametrize("verify", [True, False])
def test_the_tolerance_is_split_as_documented(monkeypatch, verify):
    """gamma_max's Notes: the spectral method is asked for tol / 2, and the lower end is 1 /
    rho_upper divided by 1 + tol / 10 (exactly so without verification, rounded down twice
    with it); the bracket still contains 1 / rho* (brute force) and is within tol."""
    import importlib

    from lmcontrol.mdp import gamma_max

    gmod = importlib.import_module("lmcontrol.mdp.gamma")
    real, asked = gmod.min_spectral_radius, []

    def spy(mdp, **kw):
        asked.append(kw["tol"])
        return real(mdp, **kw)

    monkeypatch.setattr(gmod, "min_spectral_radius", spy)
    model, _, rho, _ = _small(*SMALL[1])
    tol = 1e-6
    gm = gamma_max(model, tol=tol, verify=verify)
    assert asked == [0.5 * tol]
    inside = (1.0 / gm.rho_upper) / (1.0 + 0.1 * tol)
    if verify:
        assert inside * (1 - 4 * np.finfo(float).eps) <= gm.lower <= inside
    else:
        assert gm.lower == inside
    assert gm.lower <= 1.0 / rho <= gm.upper and gm.converged and gm.accuracy <= tol


def test_the_reachability_bumps_start_at_the_bound_itself(monkeypatch):
    """Where some box cannot reach the target the upper end's tries are ``1 / lam``, then
    ``(1 / lam)(1 + k eps)`` for k = 8, 16, 32, ...: the spy refuses the first three."""
    import importlib

    from lmcontrol.mdp import gamma_max

    gmod = importlib.import_module("lmcontrol.mdp.gamma")
    real, tried = gmod.check_farkas, []

    def spy(mdp, g, w):
        tried.append(g)
        res = real(mdp, g, w)
        return res if len(tried) > 3 else dataclasses.replace(res, verified=False)

    monkeypatch.setattr(gmod, "check_farkas", spy)
    P = np.zeros((4, 4))
    P[0, 0] = 1.0
    P[1:, 1:] = 1 / 3
    gm = gamma_max(lmc.TransferModel.from_matrices([P], np.ones((1, 4)), [0]))
    assert gm.method == "reachability" and gm.upper_verified
    eps = np.finfo(float).eps
    start = tried[0]
    assert tried == [start * (1.0 + k * eps) for k in (0, 8, 16, 32)] and gm.upper == tried[3]


@pytest.mark.parametrize("row", [(0.33, 0.56, 0.11), (1 / 3, 1 / 3, 1 / 3)])
def test_the_reachability_bracket_where_row_sums_round(row):
    """Three boxes that never reach the target, each row ``row`` over the three: gamma_max =
    1 by reachability. The stored rows sum, in exact rationals, to a hair above one (0.33 +
    0.56 + 0.11: floating point says 1 + 2^-52) or below it (3 x fl(1/3): floating point says
    1). Where the exact sums are at least one, w = 1 is a Farkas vector at gamma = 1 itself:
    upper = 1 exactly (accuracy 0). Where they are below one, gamma = 1 is no proof (exact
    rationals) and the upper end is the first bump that is, (1 + 8 eps), with accuracy upper
    - 1 > 0. Either way rho_lower <= 1 = rho_upper: a lower end above the upper one would be
    no bracket."""
    from lmcontrol.mdp import gamma_max

    P = np.zeros((4, 4))
    P[0, 0] = 1.0
    P[1:, 1:] = row
    model = lmc.TransferModel.from_matrices([P], np.ones((1, 4)), [0])
    exact = sum(Fraction(x) for x in row)
    gm = gamma_max(model)
    assert gm.method == "reachability" and gm.upper_verified and gm.converged
    assert gm.lower == gm.value == 1.0 and gm.rho_upper == 1.0 and gm.rho_lower <= 1.0
    assert gm.accuracy == gm.upper - 1.0
    if exact >= 1:
        assert float(P[1, 1:].sum()) > 1.0 and gm.upper == 1.0
    else:
        assert exact_farkas([P[1:, 1:]], np.ones(3), 1.0, np.ones(3)) is False
        eps = np.finfo(float).eps
        assert gm.upper == 1.0 + 8 * eps and exact_farkas([P[1:, 1:]], np.ones(3), gm.upper,
                                                           np.ones(3))


def _spoiled_perron_vector(seed: int):
    """Model (seed, 9, 2), rho* by brute force, and the Perron vector of its optimal closed
    loop (dense numpy) with its small entries spoiled by up to 80 % (as a Krylov solve leaves
    them): its thresholded copies bound rho* poorly."""
    from lmcontrol.mdp.spectral import min_spectral_radius

    _, mdp, rho, _ = _small(seed, 9, 2)
    sr = min_spectral_radius(mdp, tol=1e-12)
    vals, vecs = np.linalg.eig(mdp.closed_loop(sr.policy).toarray())
    v = np.abs(np.real(vecs[:, np.argmax(np.abs(vals))]))
    v /= v.max()
    noise = np.random.default_rng(seed).uniform(0.2, 1.8, v.size)
    return mdp, rho, np.where(v > 0.5, v, v * noise)


@pytest.mark.parametrize("k", [-900, 900])
def test_the_polish_is_scale_free_and_stops_at_its_goal(monkeypatch, k):
    """The min-power polish of a spoiled Perron vector reaches rho* (brute force) from below;
    scaled by 2^k (exact) the vector gives the same bound and the same normalized w bit for
    bit. Where the thresholded copies already reach the goal, no sweep is made (counted)."""
    from lmcontrol.mdp.spectral import best_lower_bound, polished_lower_bound

    mdp, rho, v = _spoiled_perron_vector(0)
    goal = rho * (1 - 1e-9)
    plain, plain_w = best_lower_bound(mdp, v)
    assert plain < 0.99 * rho
    po, w = polished_lower_bound(mdp, v, goal=goal)
    po_c, w_c = polished_lower_bound(mdp, 2.0**k * v, goal=goal)
    assert goal <= po <= rho * (1 + 1e-12) and po_c == po and w.max() == 1.0
    np.testing.assert_array_equal(w_c, w)
    from problems import count_sweeps

    sweeps = count_sweeps(monkeypatch, mdp)
    got, got_w = polished_lower_bound(mdp, v, goal=plain)
    assert got == plain and sweeps == []
    np.testing.assert_array_equal(got_w, plain_w)


def test_the_polish_of_a_zero_vector_divides_by_nothing():
    """A vector without a positive entry proves nothing: (0, the vector), and no 0 / 0 on the
    way (numpy would warn the user; here the warning is an error)."""
    import warnings

    from lmcontrol.mdp.spectral import polished_lower_bound

    mdp, _, _ = _spoiled_perron_vector(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lower, w = polished_lower_bound(mdp, np.zeros(mdp.n))
    assert lower == 0.0 and not np.any(w)


def test_where_pruning_falls_short_the_polish_gives_the_lower_bound(monkeypatch):
    """With the pruned bound forced to nothing (as where the vector's small entries are too
    inaccurate to prune), the greedy method's lower end comes from the polish: still a proved
    bound within tol of rho* (brute force), and a Farkas vector that says so."""
    from lmcontrol.mdp import spectral

    _, mdp, rho, _ = _small(*SMALL[0])
    monkeypatch.setattr(spectral, "pruned_lower_bound", lambda mdp, v, target: (0.0, v))
    sr = spectral.min_spectral_radius(mdp, tol=1e-9)
    assert sr.converged and sr.lower <= rho * (1 + 1e-12) <= sr.upper * (1 + 2e-12)
    low = mdp.products(sr.w).min(axis=0)
    pos = sr.w > 0
    assert np.all(low[pos] >= sr.lower * sr.w[pos] * (1 - 1e-12))


def test_spectral_results_and_options_are_frozen():
    from lmcontrol.mdp.spectral import SpectralOptions, min_spectral_radius

    _, mdp, _, _ = _small(*SMALL[2])
    sr = min_spectral_radius(mdp, tol=1e-9)
    with pytest.raises(dataclasses.FrozenInstanceError):
        sr.lower = 0.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        SpectralOptions().coarse = 1.0  # type: ignore[misc]


def test_pruning_proves_its_target_or_returns_nothing():
    """The Perron vector of an optimal closed loop (dense numpy) with junk (0.05) on the box
    outside its support: that box's ratio is low, and pruning to 0.99 rho* drops it and only
    it, leaving w with min_a P^1_a w >= target w on its support: a bound of at least the
    target and at most rho* (brute force). Above rho* no nonnegative vector proves the target
    (Collatz-Wielandt), and pruning returns nothing: (0, v)."""
    from lmcontrol.mdp.spectral import min_spectral_radius, pruned_lower_bound

    _, mdp, rho, _ = _small(0, 9, 2)
    sr = min_spectral_radius(mdp, tol=1e-12)
    vals, vecs = np.linalg.eig(mdp.closed_loop(sr.policy).toarray())
    v = np.abs(np.real(vecs[:, np.argmax(np.abs(vals))]))
    v /= v.max()
    junk = v <= 1e-12
    assert junk.sum() == 1
    u = np.where(junk, 0.05, v)
    assert farkas.farkas_lower_bound(mdp, u) < 0.9 * rho  # the junk spoils the plain bound
    target = 0.99 * rho
    lower, w = pruned_lower_bound(mdp, u, target)
    assert target <= lower <= rho * (1 + 1e-12)
    np.testing.assert_array_equal(w, np.where(junk, 0.0, u))
    low = mdp.products(w).min(axis=0)
    pos = w > 0
    assert np.all(low[pos] >= target * w[pos])
    lower, back = pruned_lower_bound(mdp, u, 1.01 * rho)
    assert lower == 0.0 and back is u
