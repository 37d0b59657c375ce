"""The reverse search of :mod:`lmcontrol.mdp.graph` against scipy's breadth-first search on the
union graph built the plain way (every ``|P^1_a|`` summed, transposed, a super node for
"left the chain"): the same order, the same predecessors, the same reach policy, with and
without chunking, on random sparse chains and the pendulum."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from problems import random_model
from scipy.sparse.csgraph import breadth_first_order

import lmcontrol as lmc
from lmcontrol.mdp import graph, reach_policy, restrict, unreachable_boxes
from lmcontrol.mdp.restricted import RestrictedMDP


def _scipy_bfs(mdp: RestrictedMDP) -> tuple[np.ndarray, np.ndarray]:
    n = mdp.n
    S = sum(abs(Pa) for Pa in mdp.P1).tocsr()
    S.eliminate_zeros()
    src = np.flatnonzero(mdp.leaks.any(axis=0))
    rows = np.repeat(np.arange(n), np.diff(S.indptr))
    R = sp.csr_matrix((np.ones(S.nnz + src.size),
                       (np.concatenate([S.indices, np.full(src.size, n)]),
                        np.concatenate([rows, src]))), shape=(n + 1, n + 1))
    return breadth_first_order(R, n, directed=True, return_predecessors=True)


def _sparse_chain(seed: int, n: int, M: int, density: float) -> RestrictedMDP:
    """Random substochastic chains with explicit zeros and some boxes that never leak, some
    that cannot reach the leaking ones."""
    rng = np.random.default_rng(seed)
    P = []
    for _ in range(M):
        A = sp.random(n, n, density=density, random_state=rng, format="csr")
        A.data[rng.random(A.nnz) < 0.1] = 0.0  # stored zeros: not edges
        sums = np.asarray(A.sum(axis=1)).ravel()
        full = rng.random(n) < 0.6  # these rows keep all their mass
        share = np.where(full, 1.0, rng.uniform(0.7, 1.0, n))
        scale = np.where(sums > 0, share / np.where(sums > 0, sums, 1.0), 0.0)
        B = (sp.diags(scale) @ A).tolil()
        trap = np.arange(n - 5, n)  # a cycle no control leaves: unreachable
        for j, k in zip(trap, np.roll(trap, 1), strict=True):
            B.rows[j], B.data[j] = [int(k)], [1.0]
        P.append(B.tocsr())
    return RestrictedMDP.from_arrays(P, np.ones((M, n)), np.ones(n))


@pytest.mark.parametrize("chunk", [graph.CHUNK, 7, 1])
@pytest.mark.parametrize("seed", range(6))
def test_reverse_search_matches_scipy(monkeypatch, seed, chunk):
    monkeypatch.setattr(graph, "CHUNK", chunk)
    if seed < 3:
        mdp = _sparse_chain(seed, 60 + 20 * seed, 1 + seed, 0.03)
    else:
        mdp = restrict(random_model(seed, 40, 3))
    order, pred = _scipy_bfs(mdp)
    mine, mine_pred, _, _ = graph._bfs(mdp)
    np.testing.assert_array_equal(mine, order)
    np.testing.assert_array_equal(mine_pred, pred)
    if seed < 3:  # the trap and whatever only feeds it
        assert order.size <= mdp.n - 4 and unreachable_boxes(mdp)[-5:].all()


@pytest.mark.parametrize("in_place", [False, True])
def test_pendulum_reach_policy_and_reachability_are_unchanged(monkeypatch, in_place):
    """On the chain's stacked copy and on the model's matrices read in place (small chunks:
    many of them)."""
    from lmcontrol.mdp import restricted

    if in_place:
        monkeypatch.setattr(restricted, "IN_PLACE_MIN", 0)
        monkeypatch.setattr(graph, "CHUNK", 5000)
    model = lmc.discretize(lmc.systems.cart_pendulum(noise="damping", sigma=0.1),
                           boxes=(30, 30), samples_per_box=4, seed=0, quiet=True, substeps=3)
    mdp = restrict(model)
    assert mdp._in_place == in_place
    mine, mine_pred, _, _ = graph._bfs(mdp)
    u = reach_policy(mdp)
    assert mdp._in_place == in_place  # the search and the reach policy made no copy
    order, pred = _scipy_bfs(mdp)
    np.testing.assert_array_equal(mine, order)
    np.testing.assert_array_equal(mine_pred, pred)
    assert not unreachable_boxes(mdp).any()
    assert u is not None
    # every box's control moves it one BFS level closer with positive probability
    Pu = mdp.closed_loop(u)
    level = np.empty(mdp.n + 1, dtype=np.int64)
    level[order] = np.arange(order.size)  # BFS position: the predecessor comes first
    absorbing = mdp.leaks.any(axis=0)
    for j in np.flatnonzero(~absorbing):
        assert Pu[j, pred[j]] > 0 and level[pred[j]] < level[j]


def test_unreachable_boxes_and_no_edges():
    # box 2 only reaches itself; box 1 leaks; box 0 reaches box 1
    P = [sp.csr_matrix(np.array([[0.0, 1.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 1.0]]))]
    mdp = RestrictedMDP.from_arrays(P, np.ones((1, 3)), np.ones(3))
    np.testing.assert_array_equal(unreachable_boxes(mdp), [False, False, True])
    assert reach_policy(mdp) is None
    empty = RestrictedMDP.from_arrays([sp.csr_matrix((2, 2))], np.ones((1, 2)), np.ones(2))
    np.testing.assert_array_equal(unreachable_boxes(empty), [False, False])
    np.testing.assert_array_equal(reach_policy(empty), [0, 0])


def _layered_reference(mdp: RestrictedMDP) -> np.ndarray | None:
    """The layering of :func:`nilpotent_policy` on an explicit 0/1 pattern (a copy of the
    stacked matrix, as it was first written)."""
    n, M = mdp.n, mdp.M
    pattern = mdp.stacked.copy()
    pattern.data = (pattern.data > 0).astype(float)
    pattern.eliminate_zeros()
    remaining = np.diff(pattern.indptr).astype(np.int64).reshape(M, n)
    layered = np.zeros(n, dtype=bool)
    u = np.zeros(n, dtype=np.int64)
    new = (remaining == 0).any(axis=0)
    while new.any():
        u[new] = np.argmax(remaining[:, new] == 0, axis=0)
        layered |= new
        remaining -= np.rint(pattern @ new.astype(float)).astype(np.int64).reshape(M, n)
        new = (remaining == 0).any(axis=0) & ~layered
    return u if layered.all() else None


@pytest.mark.parametrize("chunk", [graph.CHUNK, 5])
@pytest.mark.parametrize("seed", range(8))
def test_nilpotent_policy_matches_the_pattern_layering(monkeypatch, seed, chunk):
    """Half the chains have a control moving every box to a lower index (a nilpotent
    policy exists); stored zeros are not edges."""
    monkeypatch.setattr(graph, "CHUNK", chunk)
    rng = np.random.default_rng(seed)
    n, M = 40, 3
    P = []
    for a in range(M):
        A = sp.random(n, n, density=0.08, random_state=rng, format="csr").toarray()
        if a == 1 and seed % 2 == 0:
            A = np.tril(A, -1)  # strictly below the diagonal
        A[rng.random((n, n)) < 0.05] = 0.0
        sums = A.sum(axis=1, keepdims=True)
        A = np.where(sums > 0, A / np.where(sums > 0, sums, 1.0) * 0.9, 0.0)
        S = sp.csr_matrix(A)
        S.data[rng.random(S.nnz) < 0.05] = 0.0  # stored zeros
        P.append(S)
    mdp = RestrictedMDP.from_arrays(P, np.ones((M, n)), np.ones(n))
    ref = _layered_reference(mdp)
    got = graph._nilpotent_policy(mdp)
    assert (got is None) == (ref is None)
    if ref is not None:
        np.testing.assert_array_equal(got, ref)
        assert graph.is_nilpotent(mdp.closed_loop(got))
    if seed % 2 == 0:
        assert got is not None
