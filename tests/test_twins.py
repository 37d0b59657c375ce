"""Twin rows (lmcontrol.mdp.twins): controls with bit-identical rows out of a box, found by
hash and exact comparison, checked against a brute-force comparison of every pair."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import lmcontrol as lmc
from lmcontrol.mdp import evaluate, restrict
from lmcontrol.mdp.twins import dominated, twin_of
from lmcontrol.mdp.verified import verify_bound


def _model_with_twins(seed: int, N: int = 9, M: int = 4) -> lmc.TransferModel:
    """Random rows, then a third of the (control, box) rows copied from another control's row
    of the same box, one copy perturbed in its last bit (not a twin), costs with ties."""
    rng = np.random.default_rng(seed)
    P = [rng.random((N, N)) * (rng.random((N, N)) < 0.4) + 0.05 * np.eye(N)[::-1]
         for _ in range(M)]
    P = [A / A.sum(axis=1, keepdims=True) for A in P]
    for _ in range(N * M // 3):
        a, b, j = rng.integers(M), rng.integers(M), rng.integers(1, N)
        P[a][j] = P[b][j]
    a, j = 0, 1 + rng.integers(N - 1)
    P[a][j] = P[1][j]
    k = int(np.flatnonzero(P[a][j])[-1])
    P[a][j, k] = np.nextafter(P[a][j, k], 0.0)  # one ulp off: not a twin
    G = rng.integers(1, 4, size=(M, N)).astype(float)
    return lmc.TransferModel.from_matrices([sp.csr_matrix(A) for A in P], G, [0])


def _brute(mdp) -> np.ndarray:
    rows = [mdp.P1[a].toarray() for a in range(mdp.M)]
    twin = np.empty((mdp.M, mdp.n), dtype=np.int64)
    for a in range(mdp.M):
        for j in range(mdp.n):
            twin[a, j] = next(b for b in range(mdp.M) if np.array_equal(rows[b][j], rows[a][j]))
    return twin


PATHS = ["numpy"] + (["compiled"] if lmc.kernels.numba_available() else [])
#: compiled on the stacked matrix, or chunk by chunk on a chain read in place
CHAIN_PATHS = PATHS + (["compiled in place"] if lmc.kernels.numba_available() else [])


@pytest.mark.parametrize("path", CHAIN_PATHS)
@pytest.mark.parametrize("seed", range(8))
def test_twins_are_exactly_the_identical_rows(seed, path, monkeypatch):
    """Every way of finding them (``kernels.box_twins`` compiled on the stacked matrix or on
    chunks of a chain read in place, the numpy grouping without numba) against every pair
    compared."""
    from lmcontrol.mdp import restricted

    if path == "numpy":
        monkeypatch.setattr(lmc.kernels, "NUMBA_AVAILABLE", False)
    if path == "compiled in place":
        monkeypatch.setattr(restricted, "IN_PLACE_MIN", 0)
    mdp = restrict(_model_with_twins(seed))
    assert mdp._in_place == (path == "compiled in place")
    twin = twin_of(mdp)
    np.testing.assert_array_equal(twin, _brute(mdp))
    assert (twin != np.arange(mdp.M)[:, None]).any()  # the planted copies are found


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("seed", range(8))
def test_dominated_controls_against_brute_force(seed, path, monkeypatch):
    """:func:`dominated` (compiled, ``kernels.dominated_twins``, and in numpy) against every
    pair of controls compared."""
    if path == "numpy":
        monkeypatch.setattr(lmc.kernels, "NUMBA_AVAILABLE", False)
    mdp = restrict(_model_with_twins(seed))
    twin, G = _brute(mdp), mdp.G1
    want = np.zeros((mdp.M, mdp.n), dtype=bool)
    for a in range(mdp.M):
        for j in range(mdp.n):
            want[a, j] = any(twin[b, j] == twin[a, j] and (G[b, j], b) < (G[a, j], a)
                             for b in range(mdp.M) if b != a)
    np.testing.assert_array_equal(dominated(mdp), want)
    # every box keeps one control that is not dominated
    assert (~dominated(mdp)).any(axis=0).all()


def test_a_twin_that_costs_more_is_proved_suboptimal_by_its_exact_cost_difference():
    """A cycle that leaks 1e-20 a round at 0.999 gamma_max (V spans twenty orders), and a
    second control with the same rows at cost 1 + 1e-9 per step: its reduced cost is exactly
    1e-9 everywhere, far below the rounding of gamma P V (about 1e5 at V = 1e21). The bound
    proves the first control exactly optimal (lambda = 1) only because it knows the rows are
    twins."""
    from problems import leak_cycle

    base = leak_cycle(10, 1e-20)
    P = base.P[0]
    model = lmc.TransferModel.from_matrices([P, P.copy()],
                                            np.vstack([np.ones(11), np.full(11, 1 + 1e-9)]),
                                            [0])
    mdp = restrict(model)
    gamma = 0.999 / 1e-20 ** 0.1
    u = np.zeros(mdp.n, dtype=np.int64)
    ev = evaluate(mdp, u, gamma)
    assert ev.transient and ev.V.max() > 1e18
    b = verify_bound(mdp, gamma, u, ev.V)
    assert b.verified and b.lam == 1.0, b.message
    sol = lmc.solve(model, gamma=gamma, solver="pi")
    assert str(sol.status) == "optimal" and set(sol.policy[1:]) == {0}


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("seed", range(4))
def test_hash_collisions_never_make_or_lose_a_twin(seed, path, monkeypatch):
    """With every row hashing alike, the exact comparisons alone decide (numpy: grouping
    again the rows that differ from their group's first; compiled: every pair of rows of
    equal length compared)."""
    import lmcontrol.mdp.twins as tw

    mdp = restrict(_model_with_twins(seed))
    if path == "numpy":
        monkeypatch.setattr(lmc.kernels, "NUMBA_AVAILABLE", False)
        monkeypatch.setattr(tw, "_row_hash",
                            lambda S, indptr: np.zeros(indptr.size - 1, np.uint64))
    else:
        box_twins = lmc.kernels.box_twins
        monkeypatch.setattr(lmc.kernels, "box_twins",
                            lambda S, M, w, hashed=True, steps=None: box_twins(
                                S, M, w, hashed=False, steps=steps))
    np.testing.assert_array_equal(tw.twin_of(mdp), _brute(mdp))
