"""The power phase of ``min_spectral_radius`` (issue 21: gamma_max on Case 2 at 300 x 300).

From :data:`~lmcontrol.mdp.spectral.POWER_MIN` boxes on, the min-power iteration ``y <- T y``
goes on after the policy search while its bracket closes; where the optimal closed loop has a
spectral gap it closes the bracket with no factorization, elsewhere it hands over to the greedy
method. Checked against the greedy method itself (power phase off) and against ARPACK's radius
of the returned policy; both ends are checked as the inequalities they claim. The chains are
random expanders (a large spectral gap, and no small separators: their LU fills in almost
densely), so the tests lower POWER_MIN to a size whose LU is cheap.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from problems import count_sweeps

from lmcontrol.mdp import spectral
from lmcontrol.mdp.restricted import RestrictedMDP


def _expander(n: int, seed: int, dead: int = 0) -> RestrictedMDP:
    """Two controls, each box to 4 random boxes with rows summing to 0.5-0.95 (a large
    spectral gap); the first ``dead`` boxes go to the target under every control (their rows
    are zero, so ``T y`` vanishes there)."""
    rng = np.random.default_rng(seed)
    mats = []
    for _ in range(2):
        rows = np.repeat(np.arange(n), 4)
        cols = rng.integers(0, n, 4 * n)
        W = rng.uniform(0.1, 1.0, (n, 4))
        W *= (rng.uniform(0.5, 0.95, n) / W.sum(axis=1))[:, None]
        W[:dead] = 0.0
        mats.append(sp.csr_matrix((W.ravel(), (rows, cols)), shape=(n, n)))
    return RestrictedMDP.from_arrays(mats, np.ones((2, n)), np.ones(n))


#: POWER_MIN as the module sets it (read before any fixture lowers it).
POWER_MIN_AT_IMPORT = spectral.POWER_MIN
#: The boxes of the test chains, and POWER_MIN while they run.
N = 600


@pytest.fixture(autouse=True)
def _small_power_min(monkeypatch):
    monkeypatch.setattr(spectral, "POWER_MIN", N)


def test_the_documented_defaults_of_the_power_phase():
    assert (spectral.POWER_SWEEPS, spectral.POWER_CHECK, spectral.POWER_SHRINK,
            spectral.POWER_WIDTH) == (3000, 50, 0.5, 1e-12)


def _count_factorizations(monkeypatch) -> list[int]:
    made: list[int] = []
    real = spectral.ShiftedSystem

    def counted(*args):
        made.append(1)
        return real(*args)

    monkeypatch.setattr(spectral, "ShiftedSystem", counted)
    return made


def _check_ends(mdp: RestrictedMDP, sr) -> None:
    """``P_u x <= upper x`` with x > 0, ``min_a P^1_a w >= lower w`` on w's support, and
    ARPACK's radius of the policy inside the bracket."""
    Pu = mdp.closed_loop(sr.policy)
    assert np.all(sr.x > 0) and np.all(Pu @ sr.x <= sr.upper * sr.x * (1 + 1e-12))
    low = mdp.products(sr.w).min(axis=0)
    pos = sr.w > 0
    assert pos.any() and np.all(low[pos] >= sr.lower * sr.w[pos] * (1 - 1e-12))
    vals = spla.eigs(Pu, k=1, which="LM", return_eigenvectors=False, tol=1e-12)
    rho = float(np.abs(vals).max())
    assert sr.lower <= rho * (1 + 1e-10) and rho <= sr.upper * (1 + 1e-10)


@pytest.mark.parametrize("tol", [1e-7, 1e-11])
def test_a_gapped_chain_is_bracketed_by_the_power_phase_alone(monkeypatch, tol):
    """No factorization, no greedy step; the bracket within ``1 + tol`` (the power phase aims
    at ``min(POWER_WIDTH, tol / 10)``, where rounding allows) and overlapping the greedy
    method's own bracket (power phase off)."""
    mdp = _expander(N, seed=1)
    made = _count_factorizations(monkeypatch)
    sr = spectral.min_spectral_radius(mdp, tol=tol)
    assert made == [] and sr.iterations == 0 and sr.policy_changes == 0
    assert sr.converged and sr.upper <= (1 + tol) * sr.lower and "min-power" in sr.message
    assert not sr.hit_time_limit and sr.decided is spectral.Decision.UNKNOWN  # no limit set
    _check_ends(mdp, sr)
    monkeypatch.setattr(spectral, "POWER_MIN", N + 1)
    ref = spectral.min_spectral_radius(mdp, tol=tol)
    assert ref.converged and ref.iterations > 0 and len(made) > 0
    assert max(sr.lower, ref.lower) <= min(sr.upper, ref.upper)


def test_below_power_min_and_in_decision_mode_the_greedy_method_runs(monkeypatch):
    """One box fewer than POWER_MIN, or a decide_gamma: the greedy method as documented."""
    made = _count_factorizations(monkeypatch)
    sr = spectral.min_spectral_radius(_expander(N - 1, seed=1), tol=1e-7)
    assert sr.converged and sr.iterations > 0 and len(made) > 0
    made.clear()
    mdp = _expander(N, seed=1)
    dec = spectral.min_spectral_radius(mdp, tol=1e-7, decide_gamma=1.01)
    assert dec.iterations > 0 and len(made) > 0


def test_zeros_in_the_iterate_hand_over_to_the_greedy_method(monkeypatch):
    """Boxes whose every row is zero leave zeros in ``y``: no Collatz-Wielandt bound from it,
    so the power phase stops at its first check (POWER_CHECK sweeps) and the greedy method
    (with its floor) brackets rho*."""
    mdp = _expander(N, seed=2, dead=20)
    searched: list[int] = []
    search = spectral._search

    def spy(*args):
        got = search(*args)
        searched.append(len(sweeps))
        return got

    monkeypatch.setattr(spectral, "_search", spy)
    sweeps = count_sweeps(monkeypatch, mdp)
    made = _count_factorizations(monkeypatch)
    power = spectral._power_phase
    ran: list[object] = []
    monkeypatch.setattr(spectral, "_power_phase",
                        lambda *a: ran.append(power(*a)) or ran[-1])
    sr = spectral.min_spectral_radius(mdp, tol=1e-7)
    assert len(ran) == 1 and ran[0] is not None and ran[0].sweeps == spectral.POWER_CHECK
    assert not np.isfinite(ran[0].upper)
    assert sr.converged and sr.iterations > 0 and len(made) > 0
    assert len(sweeps) > searched[0] + spectral.POWER_CHECK
    _check_ends(mdp, sr)


def _lazy(n: int, seed: int, stay: float = 0.8) -> RestrictedMDP:
    """A lazy expander: each control keeps ``stay`` of a box's mass on it (times 0.99) and
    spreads the rest as :func:`_expander` does. Its second eigenvalue is about ``stay / rho``
    of the first, so the power phase needs several checks: at its first, the bracket is wide."""
    base = _expander(n, seed)
    mats = [0.99 * (stay * sp.identity(n, format="csr") + (1 - stay) * P)
            for P in base.P1]
    return RestrictedMDP.from_arrays(mats, np.ones((2, n)), np.ones(n))


def test_a_slowly_closing_bracket_is_proved_at_every_check(monkeypatch):
    """On the lazy chain the power phase closes its bracket after several checks (not at the
    first), alone, and what it returns is what it claims: ``P_u x <= upper x`` and ARPACK's
    radius inside."""
    mdp = _lazy(N, seed=1)
    first = spectral._power_phase(mdp, np.ones(N), np.inf, None)  # stop at the first check
    assert first is not None and first.sweeps == spectral.POWER_CHECK
    assert first.upper > (1 + 1e-6) * first.lower  # wide there: the claim below is tested
    made = _count_factorizations(monkeypatch)
    sr = spectral.min_spectral_radius(mdp, tol=1e-9)
    assert made == [] and sr.converged and "min-power" in sr.message
    _check_ends(mdp, sr)


def test_a_power_phase_cut_short_hands_its_open_bracket_to_the_greedy_method(monkeypatch):
    """With its sweeps capped below what the lazy chain needs, the power phase ends with a wide
    bracket; it is not returned as converged, and the greedy method closes it."""
    mdp = _lazy(N, seed=1)
    monkeypatch.setattr(spectral, "POWER_SWEEPS", 2 * spectral.POWER_CHECK)
    made = _count_factorizations(monkeypatch)
    sr = spectral.min_spectral_radius(mdp, tol=1e-9)
    assert sr.converged and sr.iterations > 0 and len(made) > 0
    assert sr.upper <= (1 + 1e-9) * sr.lower
    _check_ends(mdp, sr)


def test_a_power_phase_whose_products_vanish_returns_nothing_without_a_warning():
    import warnings

    mdp = _expander(N, seed=3, dead=N)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert spectral._power_phase(mdp, np.ones(N), 1e-12, None) is None


def test_power_min_is_10000_boxes():
    assert POWER_MIN_AT_IMPORT == 10_000  # (the fixture lowers it for the other tests)


def test_a_power_phase_makes_exactly_its_budget_of_sweeps(monkeypatch):
    """POWER_SWEEPS caps the sweeps (each one ``min_products``), and the bracket returned is of
    the last check: on the lazy chain, whose bracket still shrinks by more than half from check
    to check, a budget of 120 sweeps makes 120 and returns the check at sweep 100, wide."""
    mdp = _lazy(N, seed=1)
    monkeypatch.setattr(spectral, "POWER_SWEEPS", 120)
    calls = count_sweeps(monkeypatch, mdp)
    pb = spectral._power_phase(mdp, np.ones(N), 1e-300, None)
    assert len(calls) == 120 and pb is not None and pb.sweeps == 100
    assert pb.upper > (1 + 1e-6) * pb.lower
    # the wide bracket is what it claims: P_u y <= upper y (y > 0) and T y >= lower y
    Pu = mdp.closed_loop(pb.u)
    assert np.all(pb.y > 0) and np.all(Pu @ pb.y <= pb.upper * pb.y * (1 + 1e-12))
    assert np.all(mdp.products(pb.y).min(axis=0) >= pb.lower * pb.y * (1 - 1e-12))


@pytest.mark.parametrize("tol", [1e-7, 1e-13])
def test_the_power_phase_aims_at_a_tenth_of_the_tolerance_and_the_search_at_half_the_time(
        monkeypatch, tol):
    """POWER_WIDTH's comment: the power phase aims at a relative width of at most a tenth of
    the tolerance (POWER_WIDTH = 1e-12 unless tol / 10 is smaller); ``_greedy``: the search
    and the power phase share half of the time limit (their deadline is t0 + limit / 2)."""
    import time

    mdp = _expander(N, seed=4)
    seen: list[tuple[float, float | None]] = []
    real = spectral._power_phase

    def spy(mdp_, y, width, deadline):
        seen.append((width, deadline))
        return real(mdp_, y, width, deadline)

    monkeypatch.setattr(spectral, "_power_phase", spy)
    before = time.perf_counter()
    spectral.min_spectral_radius(mdp, tol=tol, time_limit=1000.0)
    after = time.perf_counter()
    (width, deadline), = seen
    assert width == min(spectral.POWER_WIDTH, 0.1 * tol)
    assert deadline is not None and before + 500.0 <= deadline <= after + 500.0
