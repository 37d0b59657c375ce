"""gamma_max: the largest stabilizable gamma, with a certified bracket."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from problems import brute_force_rho, restricted_dense
from problems import leak_chain as chain
from problems import random_model as _random_model

import lmcontrol as lmc
from lmcontrol.errors import InputError
from lmcontrol.mdp import GammaMax, gamma_max, restrict


def random_model(seed: int, N: int, M: int) -> lmc.TransferModel:
    return _random_model(seed, N, M, g_high=5.0, random_m=False)


def test_single_box_chain_is_one_over_q() -> None:
    model = chain((0.8, 0.5, 0.9))
    gm = gamma_max(model, tol=1e-9)
    assert isinstance(gm, GammaMax)
    assert gm.method == "spectral policy iteration"
    assert gm.lower <= 2.0 <= gm.upper
    assert gm.upper - gm.lower <= 1e-9 * gm.lower
    assert gm.value == pytest.approx(2.0, rel=1e-9)
    assert gm.lower_verified and gm.upper_verified and gm.converged
    assert gm.policy.tolist() == [-1, 1]
    assert gm.rho_lower <= 0.5 <= gm.rho_upper
    assert "gamma_max" in gm.summary()


@pytest.mark.parametrize("solver", ["pi", "vi", "highspy", "highspy-ipm"])
def test_solve_feasible_below_and_infeasible_above(solver: str) -> None:
    model = chain((0.8, 0.5), G=(1.0, 3.0))
    gm = gamma_max(model)
    g = 0.99 * gm.lower
    below = lmc.solve(model, g, solver, "primal")
    assert below.status == "optimal", below.message
    assert below.V[1] == pytest.approx(3 / (1 - g * 0.5), rel=1e-9)
    above = lmc.solve(model, 1.01 * gm.upper, solver, "primal")
    assert above.status == "infeasible", above.message
    dual = lmc.solve(model, 1.01 * gm.upper, solver, "dual")
    # the value LP is unbounded there: the same proof, in the words of the form solved
    assert dual.status == "unbounded", dual.message
    assert above.farkas.verified and dual.farkas.verified


def test_periodic_two_box_cycle() -> None:
    # boxes 1 <-> 2 swap with probabilities p, q (rest to the target): eigenvalues +-sqrt(pq)
    p, q = 0.9, 0.4
    P0 = np.array([[1, 0, 0], [1 - p, 0, p], [1 - q, q, 0]])
    P1 = np.array([[1, 0, 0], [0.05, 0.95, 0], [0.05, 0, 0.95]])  # worse: self-loops 0.95
    model = lmc.TransferModel.from_matrices([P0, P1], np.ones((2, 3)), [0])
    gm = gamma_max(model, tol=1e-10)
    assert gm.value == pytest.approx(1 / np.sqrt(p * q), rel=1e-9)
    assert gm.policy.tolist() == [-1, 0, 0]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), N=st.integers(2, 6), M=st.integers(1, 3))
def test_matches_brute_force_over_all_policies(seed: int, N: int, M: int) -> None:
    model = random_model(seed, N, M)
    gm = gamma_max(model, tol=1e-7)
    rho = brute_force_rho(model)
    assert gm.lower_verified and gm.upper_verified
    if gm.method == "reachability":
        assert rho == pytest.approx(1.0, abs=1e-9)
        assert gm.value == 1.0
        # at gamma = 1 exactly the proof depends on the last bit of the row sums
        assert lmc.solve(model, 1.0, "pi").status in ("infeasible", "infeasible_inaccurate")
        assert lmc.solve(model, 1.0 + 1e-9, "pi").status == "infeasible"
        assert lmc.solve(model, 0.95, "pi").status == "optimal"
    elif gm.method == "nilpotent policy":
        assert rho <= 1e-6
        assert gm.value == np.inf
    else:
        assert gm.converged
        assert gm.upper - gm.lower <= 1e-7 * gm.lower
        assert 1 / gm.upper <= rho * (1 + 1e-7) and rho <= (1 / gm.lower) * (1 + 1e-7)


def test_unreachable_target_gives_one() -> None:
    P = [np.array([[1, 0, 0], [0.5, 0.5, 0], [0, 0, 1.0]])]
    model = lmc.TransferModel.from_matrices(P, np.ones((1, 3)), [0])
    gm = gamma_max(model)
    assert gm.method == "reachability"
    assert gm.value == gm.lower == 1.0
    assert gm.upper == pytest.approx(1.0)
    assert gm.policy is None
    assert gm.certificate.tolist() == [0.0, 0.0, 1.0]
    assert "cannot reach the target" in gm.message


def test_nilpotent_gives_infinity() -> None:
    P = [np.array([[1, 0, 0], [1.0, 0, 0], [0, 1.0, 0]])]
    model = lmc.TransferModel.from_matrices(P, np.ones((1, 3)), [0])
    gm = gamma_max(model)
    assert gm.method == "nilpotent policy"
    assert gm.value == gm.lower == gm.upper == np.inf
    assert lmc.solve(model, 1e3, "pi").status == "optimal"


def test_case1_small_grid_bracket() -> None:
    model = lmc.discretize(lmc.systems.cart_pendulum(noise="damping", sigma=0.1),
                           boxes=(12, 12), samples_per_box=4, seed=0, quiet=True)
    gm = gamma_max(model, tol=1e-6)
    assert gm.converged and gm.lower_verified and gm.upper_verified
    assert gm.lower > 1.1
    assert lmc.solve(model, 0.999 * gm.lower, "pi").status in ("optimal", "optimal_inaccurate")
    assert lmc.solve(model, 1.001 * gm.upper, "pi").status == "infeasible"
    assert lmc.solve(model, 1.001 * gm.upper, "highspy").status == "infeasible"


def test_unconverged_bracket_is_still_honest() -> None:
    model = random_model(4, 8, 3)
    gm = gamma_max(model, max_iter=1)
    if gm.method != "spectral policy iteration":
        pytest.skip("trivial model")
    assert gm.lower_verified
    assert gm.lower <= gm.upper


def test_bad_input() -> None:
    model = chain((0.5,))
    with pytest.raises(InputError):
        gamma_max(model, tol=0)
    with pytest.raises(InputError):
        gamma_max(model, max_iter=0)
    with pytest.raises(InputError):
        gamma_max("model")  # type: ignore[arg-type]


@pytest.mark.parametrize("seed, N, M", [(0, 6, 2), (1, 8, 3), (2, 10, 3), (5, 7, 2)])
def test_bracket_fields_and_proofs_checked_independently(seed: int, N: int, M: int) -> None:
    """Each field of GammaMax against its definition, and both ends re-proved here: the lower
    end by the rigorous transience proof of lmcontrol.mdp.verified (not gamma_max's own
    check), the upper end by check_farkas on the returned certificate."""
    from lmcontrol.mdp import check_farkas, restrict
    from lmcontrol.mdp.verified import prove_transient

    model = random_model(seed, N, M)
    tol = 1e-7
    gm = gamma_max(model, tol=tol)
    if gm.method != "spectral policy iteration":
        pytest.skip(f"{gm.method} model")
    mdp = restrict(model)
    rho = brute_force_rho(model)
    assert gm.value == 0.5 * (gm.lower + gm.upper)
    assert gm.accuracy == (gm.upper - gm.lower) / gm.lower
    assert gm.converged == (gm.accuracy <= tol) and gm.converged and gm.tol == tol
    assert gm.rho_lower <= rho * (1 + 1e-12) and rho <= gm.rho_upper * (1 + 1e-12)
    assert gm.rho_upper - gm.rho_lower <= tol * gm.rho_upper
    # the lower end is just inside 1 / rho_upper, the upper end just outside 1 / rho_lower
    assert (1 / gm.rho_upper) / (1 + tol) <= gm.lower <= 1 / gm.rho_upper
    assert 1 / gm.rho_lower <= gm.upper <= (1 / gm.rho_lower) * (1 + 1e-13)
    u = gm.policy[model.nontarget]
    assert gm.lower_verified and prove_transient(mdp, u, gm.lower).verified
    # ... and that policy is (near) optimal in spectral radius: not transient just above
    assert not prove_transient(mdp, u, gm.upper * (1 + 1e-9)).verified
    w = gm.certificate[model.nontarget]
    assert np.all(w >= 0) and np.all(gm.certificate[model.target] == 0)
    assert gm.upper_verified and check_farkas(mdp, gm.upper, w).verified
    assert not check_farkas(mdp, gm.lower, w).verified
    assert gm.iterations > 0 and gm.time > 0
    d = gm.to_dict()
    assert d["lower"] == gm.lower and d["upper"] == gm.upper and "policy" not in d


def test_time_limit_and_input_types() -> None:
    model = random_model(1, 8, 3)
    with pytest.raises(InputError):
        gamma_max(model, tol=True)
    with pytest.raises(InputError):
        gamma_max(model, tol=1.0)
    with pytest.raises(InputError):
        gamma_max(model, tol=1e-14)
    with pytest.raises(InputError):
        gamma_max(model, time_limit=-1.0)
    with pytest.raises(InputError):
        gamma_max(model, verify="yes")
    quick = gamma_max(model, tol=1e-12, max_iter=2)
    assert quick.lower <= quick.upper and quick.lower_verified


def test_special_cases_report_every_field() -> None:
    import time

    P = [np.array([[1, 0, 0], [0.5, 0.5, 0], [0, 0, 1.0]])]  # box 2 never reaches the target
    model = lmc.TransferModel.from_matrices(P, np.ones((1, 3)), [0])
    t0 = time.perf_counter()
    gm = gamma_max(model)
    wall = time.perf_counter() - t0
    assert gm.method == "reachability" and gm.lower == 1.0 and gm.value == 1.0
    assert gm.rho_upper == 1.0 and gm.rho_lower == pytest.approx(1.0)
    assert gm.accuracy == max(0.0, gm.upper - 1.0) and gm.converged
    assert gm.lower_verified and gm.upper_verified and gm.iterations == 0
    assert 0 < gm.time <= wall
    P = [np.array([[1, 0, 0], [1.0, 0, 0], [0, 1.0, 0]])]  # nilpotent: 2 -> 1 -> target
    t0 = time.perf_counter()
    gm = gamma_max(lmc.TransferModel.from_matrices(P, np.ones((1, 3)), [0]))
    wall = time.perf_counter() - t0
    assert gm.rho_lower == gm.rho_upper == 0.0 and gm.accuracy == 0.0
    assert gm.lower_verified and gm.upper_verified and gm.converged and gm.iterations == 0
    assert gm.certificate is None and 0 < gm.time <= wall
    assert gm.policy.tolist() == [-1, 0, 0]  # -1 on the target, as every policy
    model = random_model(1, 8, 3)
    t0 = time.perf_counter()
    gm = gamma_max(model)
    assert 0 < gm.time <= time.perf_counter() - t0


def test_lower_end_without_the_re_check_is_still_inside_the_bracket() -> None:
    model = random_model(2, 10, 3)
    tol = 1e-7
    gm = gamma_max(model, tol=tol, verify=False)
    # without the re-check the lower end is not claimed as verified (issue 19, item 7) ...
    assert gm.method == "spectral policy iteration" and not gm.lower_verified
    assert (1 / gm.rho_upper) / (1 + tol) <= gm.lower <= 1 / gm.rho_upper
    # ... though it is feasible: an independent evaluation of the policy proves it there
    mdp = restrict(model)
    u = gm.policy[model.nontarget]
    P1, _, _ = restricted_dense(model)
    B = gm.lower * np.stack([P1[u[j]][j] for j in range(mdp.n)])
    assert np.max(np.abs(np.linalg.eigvals(B))) < 1
    assert gamma_max(model, tol=tol).lower_verified
    assert gamma_max(model, tol=1e-13, max_iter=3).tol == 1e-13  # the smallest tol accepted


def test_an_unproved_upper_end_is_reported_as_such(monkeypatch) -> None:
    """When the Farkas vector cannot be verified, upper_verified is False (never assumed)."""
    from lmcontrol.mdp import gamma as gamma_module
    from lmcontrol.mdp.farkas import FarkasCertificate

    def never(mdp, g, w, source=""):
        return FarkasCertificate(np.asarray(w), g, False, True, 1.0, 0.0, source, "refused")

    monkeypatch.setattr(gamma_module, "check_farkas", never)
    gm = gamma_max(random_model(1, 8, 3))
    assert gm.method == "spectral policy iteration"
    assert not gm.upper_verified and gm.lower_verified
    gm = gamma_max(random_model(4, 8, 3), max_iter=1)
    assert not gm.upper_verified
    assert not gm.converged and "not reached" in gm.message


def test_gamma_max_results_are_frozen() -> None:
    import dataclasses

    gm = gamma_max(chain((0.5,)))
    with pytest.raises(dataclasses.FrozenInstanceError):
        gm.lower = 10.0  # type: ignore[misc]


def test_a_failed_lower_re_check_is_reported_as_such(monkeypatch) -> None:
    """When the closed loop cannot be proved transient at the lower end, lower_verified is
    False (never assumed)."""
    from lmcontrol.mdp import gamma as gamma_module

    monkeypatch.setattr(gamma_module, "collatz_wielandt_upper", lambda A, x: float("inf"))
    gm = gamma_max(random_model(1, 8, 3))
    assert gm.method == "spectral policy iteration" and not gm.lower_verified


def _known_model(q: np.ndarray, cycle: bool) -> lmc.TransferModel:
    """Box 0 is the target; under control a, box j >= 1 moves on with probability q[a, j - 1]
    (to itself, or along the cycle 1 -> 2 -> ... -> n -> 1) and to the target otherwise."""
    M, n = q.shape
    P = []
    for a in range(M):
        A = sp.lil_matrix((n + 1, n + 1))
        A[0, 0] = 1.0
        for j in range(1, n + 1):
            nxt = (j % n) + 1 if cycle else j
            A[j, nxt] = q[a, j - 1]
            A[j, 0] = 1.0 - q[a, j - 1]
        P.append(A.tocsr())
    return lmc.TransferModel.from_matrices(P, np.ones((M, n + 1)), np.array([0]))


@pytest.mark.parametrize("n", [7, 900])  # dense eigenvalues, and the sparse (ARPACK) path
@pytest.mark.parametrize("cycle", [False, True])
def test_gamma_max_of_chains_with_known_gamma_max_to_1e9(n: int, cycle: bool) -> None:
    """Closed loops ``diag(q_u)`` (rho = max_j q[u_j, j]) and ``diag(q_u) C`` with C a cyclic
    permutation (rho = (prod_j q[u_j, j])^(1/n), eigenvalues spread over a circle): the
    smallest spectral radius is attained row by row, so gamma_max = 1 / max_j min_a q[a, j]
    and 1 / (prod_j min_a q[a, j])^(1/n), known in closed form."""
    rng = np.random.default_rng(n + cycle)
    q = rng.uniform(0.2, 0.9, size=(3, n))
    best = q.min(axis=0)
    exact = 1.0 / (np.exp(np.mean(np.log(best))) if cycle else best.max())
    gm = gamma_max(_known_model(q, cycle), tol=1e-9)
    assert gm.converged and gm.lower_verified and gm.upper_verified
    assert gm.lower <= exact <= gm.upper
    assert gm.upper - gm.lower <= 1e-9 * gm.lower
    if cycle:  # the policy attains it: every row at its smallest q
        assert np.array_equal(gm.policy[1:], q.argmin(axis=0))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_polishing_recovers_the_lower_bound_of_a_vector_with_garbage_in_its_small_entries(
        seed: int) -> None:
    """An inverse-iteration vector from Krylov solves is accurate to ~1e-12 of its largest
    entry only: its small entries are wrong (here: by up to 80 %). Its thresholded copies then
    bound rho* poorly; the min-power polish recovers rho* (brute force over every policy) from
    below, and never passes it."""
    from lmcontrol.mdp import restrict
    from lmcontrol.mdp.spectral import best_lower_bound, polished_lower_bound

    model = random_model(seed, 9, 2)
    mdp = restrict(model)
    rho = brute_force_rho(model)
    sr = lmc.mdp.spectral.min_spectral_radius(mdp, tol=1e-12)
    assert sr.upper == pytest.approx(rho, rel=1e-9)
    Pu = mdp.closed_loop(sr.policy).toarray()
    vals, vecs = np.linalg.eig(Pu)  # right Perron vector of the optimal closed loop
    v = np.abs(np.real(vecs[:, np.argmax(np.abs(vals))]))
    v /= v.max()
    noise = np.random.default_rng(seed).uniform(0.2, 1.8, v.size)
    spoiled = np.where(v > 0.5, v, v * noise)  # the small entries off by up to 80 %
    plain, _ = best_lower_bound(mdp, spoiled)
    polished, w = polished_lower_bound(mdp, spoiled)
    assert plain < 0.999 * rho  # the failure the polish is for
    assert polished >= plain
    assert rho * (1 - 1e-9) <= polished <= rho * (1 + 1e-12)
    # and w is what it claims: min_a (P^1_a w)_j >= polished w_j where w_j > 0
    low = mdp.products(w).min(axis=0)
    assert np.all(low[w > 0] >= polished * w[w > 0] * (1 - 1e-12))


def test_the_polish_of_a_zero_vector_is_no_bound() -> None:
    """A vector without a positive entry proves nothing: 0, not NaN from dividing by its max."""
    from lmcontrol.mdp import restrict
    from lmcontrol.mdp.spectral import polished_lower_bound

    mdp = restrict(random_model(0, 9, 2))
    lower, w = polished_lower_bound(mdp, np.zeros(mdp.n))
    assert lower == 0.0 and not np.any(w)


@pytest.mark.parametrize("cycle", [False, True])
def test_a_perron_bound_is_tight_and_cheap_where_the_estimate_is_good(monkeypatch,
                                                                      cycle: bool) -> None:
    """perron_bound at n = 900 (the Arnoldi path) lies within 3 rel of the exact rho. Where the
    estimate is good (a diagonal closed loop) one factorization serves the estimate, one just
    above it (a positive solve) and one just below (a nonpositive one) confirm the bound: no
    bisection. On the cycle, whose eigenvalues crowd a circle, Arnoldi gives up within its
    restarts and the bisection finds the bound alone."""
    from lmcontrol.mdp import restrict, spectral

    rng = np.random.default_rng(5)
    q = rng.uniform(0.2, 0.9, size=(2, 900))
    mdp = restrict(_known_model(q, cycle))
    u = np.zeros(mdp.n, dtype=np.int64)
    rho = np.exp(np.mean(np.log(q[0]))) if cycle else q[0].max()
    made = []
    real = spectral.ShiftedSystem

    def counted(*args, **kwargs):
        made.append(args[1])
        return real(*args, **kwargs)

    monkeypatch.setattr(spectral, "ShiftedSystem", counted)
    got = spectral.perron_bound(mdp.closed_loop(u), 1.0, np.ones(mdp.n), 1e-9)
    assert got is not None
    U, x, _ = got
    assert rho <= U * (1 + 1e-12) and U <= rho * (1 + 3e-9) and x.min() > 0
    assert len(made) <= (spectral.PERRON_TRIES + 1 if cycle else 3), made
