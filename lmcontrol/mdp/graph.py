"""Graph facts of the restricted chain: who can reach the target, and nilpotent policies.

These need no numerics beyond the sparsity pattern of the P^1_a (plus which rows lose mass):

* a box is *reachable* when some path in the union of the supports leads to a box whose row
  (for some control) loses mass to the target or out of the domain. Unreachable boxes form a set
  that every policy keeps forever, so ``rho(P_u) = 1`` for every u: the LP is infeasible for
  every gamma >= 1 (:func:`unreachable_boxes`);
* a *reach policy* moves every box one step closer to the exit with positive probability, so
  ``rho(P_u) < 1`` (:func:`reach_policy`);
* a *nilpotent policy* reaches the target surely within n steps: ``rho(P_u) = 0`` and every
  gamma is stabilizable (:func:`nilpotent_policy`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..model.transfer import index_dtype
from .restricted import RestrictedMDP

_T = TypeVar("_T")

__all__ = ["unreachable_boxes", "reach_policy", "nilpotent_policy", "unreachable_message",
           "is_nilpotent"]


def _once(mdp: RestrictedMDP, name: str, compute: Callable[[], _T]) -> _T:
    """``compute()`` once per chain: a RestrictedMDP is immutable, so its graph facts are
    computed on first use and kept with it (read-only where they are arrays)."""
    facts = mdp.__dict__.setdefault("_graph_facts", {})
    if name not in facts:
        value = compute()
        for arr in (value if isinstance(value, tuple) else (value,)):
            if isinstance(arr, np.ndarray):
                arr.setflags(write=False)
        facts[name] = value
    return facts[name]


#: Stored entries of the stacked matrix read at a time by :func:`_reversed_union`: its
#: temporaries are a few arrays of this length, whatever the chain's size.
CHUNK = 2**20


def _reverse_bfs(mdp: RestrictedMDP) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """BFS from a super node (index n) standing for "left the chain", on the reversed union
    graph. Returns ``(order, predecessors, absorbing, leaks)``: a box is absorbing when
    some control's row leaks (:attr:`RestrictedMDP.leaks`, a structural fact). Once per
    chain."""
    return _once(mdp, "reverse_bfs", lambda: _bfs(mdp))


def _union_edges(mdp: RestrictedMDP, j0: int, j1: int) -> tuple[np.ndarray, np.ndarray]:
    """``(j, k)``: the edges ``j -> k`` of the union of the supports (some control's row j
    has a positive entry in column k) for the boxes ``j0 <= j < j1``, each once, sorted by
    ``(j, k)``, read from each block's rows of those boxes (target columns left out)."""
    n = mdp.n
    keys = []
    for c in range(mdp.M):  # read in place (RestrictedMDP.block_entries)
        box, col, data = mdp.block_entries(c, j0, j1)
        live = data > 0
        keys.append((box[live] - j0) * n + col[live])
    key = np.concatenate(keys)
    key.sort(kind="stable")  # M sorted runs (each block's rows are): merged, not re-sorted
    key = key[np.concatenate(([True], key[1:] != key[:-1]))] if key.size else key
    return key // n + j0, key % n


def _reversed_union(mdp: RestrictedMDP) -> tuple[np.ndarray, np.ndarray]:
    """``(indptr, indices)`` of the reversed union graph in CSR: row k lists, ascending and
    once each, the boxes j with an edge ``j -> k``. Two passes over the stacked rows in box
    chunks (count, then fill): memory the result and one chunk's arrays, no float data and
    no COO copy."""
    n = mdp.n
    chunks = mdp.box_chunks(CHUNK)
    counts = np.zeros(n, dtype=np.int64)
    for j0, j1 in chunks:
        counts += np.bincount(_union_edges(mdp, j0, j1)[1], minlength=n)
    total = int(counts.sum())
    idx = index_dtype(n, total)
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    indices: np.ndarray = np.empty(total, dtype=idx)
    nxt = indptr[:-1].copy()
    for j0, j1 in chunks:  # ascending j: each row k fills in ascending j
        j, k = _union_edges(mdp, j0, j1)
        by_k = np.argsort(k, kind="stable")
        k, j = k[by_k], j[by_k]
        start = np.flatnonzero(np.concatenate(([True], k[1:] != k[:-1])))
        rank = np.arange(k.size) - np.repeat(start, np.diff(np.append(start, k.size)))
        indices[nxt[k] + rank] = j
        nxt += np.bincount(k, minlength=n)
    return indptr, indices


def _bfs(mdp: RestrictedMDP) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Breadth-first search level by level: each level's unvisited neighbours in the order
    of their first appearance (neighbours of the level's boxes in order, each box's
    ascending), with the box that found them as predecessor; the order and predecessors of
    :func:`scipy.sparse.csgraph.breadth_first_order` on the same graph (-9999 where none)."""
    n = mdp.n
    leaks = mdp.leaks
    absorbing = np.any(leaks, axis=0)  # (n,): some control leaks mass
    indptr, indices = _reversed_union(mdp)
    pred = np.full(n + 1, -9999, dtype=np.int32 if n < 2**31 - 1 else np.int64)
    visited = np.zeros(n + 1, dtype=bool)
    visited[n] = True
    level = np.flatnonzero(absorbing)
    visited[level] = True
    pred[level] = n
    found = [np.array([n]), level]
    while level.size:
        starts, lengths = indptr[level], indptr[level + 1] - indptr[level]
        offsets = np.repeat(starts - (np.cumsum(lengths) - lengths), lengths)
        nb = indices[np.arange(int(lengths.sum())) + offsets]
        src = np.repeat(level, lengths)
        fresh = ~visited[nb]
        nb, src = nb[fresh], src[fresh]
        _, first = np.unique(nb, return_index=True)
        first.sort()
        level = nb[first].astype(np.int64)
        visited[level] = True
        pred[level] = src[first]
        found.append(level)
    return np.concatenate(found).astype(np.int32), pred, absorbing, leaks


def unreachable_boxes(mdp: RestrictedMDP) -> np.ndarray:
    """Boolean ``(n,)``: boxes from which no control sequence ever leaves the chain.

    A box is *reachable* when some path in the union of the supports of the P^1_a leads to a
    box whose row (for some control) loses mass to the target. The unreachable boxes form a set
    that every policy keeps with probability one, so ``rho(P_u) = 1`` for every u: the LP is
    infeasible for every gamma >= 1 (and feasible for every gamma < 1). Computed once per
    chain (read-only).
    """
    def compute() -> np.ndarray:
        order, _, _, _ = _reverse_bfs(mdp)
        mask = np.ones(mdp.n + 1, dtype=bool)
        mask[order] = False
        return mask[: mdp.n]

    return _once(mdp, "unreachable", compute)


def reach_policy(mdp: RestrictedMDP) -> np.ndarray | None:
    """A policy under which every box reaches the target with positive probability.

    Built by breadth-first search backwards from the boxes that can leave the chain: each box
    takes a control with positive probability of moving one step closer. Its closed loop has
    ``rho(P_u) < 1`` (transient at every gamma <= 1). None when some box cannot reach the target.
    Computed once per chain (read-only).
    """
    return _once(mdp, "reach_policy", lambda: _reach_policy(mdp))


def _reach_policy(mdp: RestrictedMDP) -> np.ndarray | None:
    order, pred, absorbing, leaks = _reverse_bfs(mdp)
    if order.size < mdp.n + 1:
        return None
    u = np.argmax(leaks, axis=0).astype(np.int64)
    j = np.nonzero(~absorbing)[0]
    if j.size:
        k = pred[j]
        rows, cols = mdp.keep[j], mdp.keep[k]  # P^1_a[j, k], read in the blocks
        vals = np.stack([np.asarray(B[rows, cols]).ravel() for B in mdp.blocks])  # (M, |j|)
        u[j] = np.argmax(vals > 0, axis=0)
    return u


def nilpotent_policy(mdp: RestrictedMDP) -> np.ndarray | None:
    """A policy whose closed loop is nilpotent (the target is reached surely in at most n
    steps), or None when none exists.

    Layer 0: boxes with a control whose whole row leaves the chain; layer k: boxes with a
    control whose row only reaches layers < k. Every box layered means ``rho(P_u) = 0`` for the
    layered policy, so every gamma is feasible (gamma_max is infinite). When some box is never
    layered, every policy has a cycle among the unlayered boxes and ``min_u rho(P_u) > 0``.
    Computed once per chain (read-only).
    """
    return _once(mdp, "nilpotent_policy", lambda: _nilpotent_policy(mdp))


def _nilpotent_policy(mdp: RestrictedMDP) -> np.ndarray | None:
    n, M = mdp.n, mdp.M
    remaining = _positive_counts(mdp, None).reshape(M, n)  # successors left
    layered = np.zeros(n, dtype=bool)
    u = np.zeros(n, dtype=np.int64)
    new = (remaining == 0).any(axis=0)
    for _ in range(n + 1):
        if not new.any():
            break
        u[new] = np.argmax(remaining[:, new] == 0, axis=0)
        layered |= new
        remaining -= _positive_counts(mdp, new).reshape(M, n)
        new = (remaining == 0).any(axis=0) & ~layered
    return u if layered.all() else None


def _positive_counts(mdp: RestrictedMDP, columns: np.ndarray | None) -> np.ndarray:
    """``(M n,)``: each stacked row's positive entries (in the ``columns`` marked, or all),
    read in box chunks of about :data:`CHUNK` entries (no copy of the pattern)."""
    M, n = mdp.M, mdp.n
    out = np.zeros((M, n), dtype=np.int64)
    for j0, j1 in mdp.box_chunks(CHUNK):
        S = mdp.box_rows(j0, j1)
        hit = S.data > 0
        if columns is not None:
            hit &= columns[S.indices]
        rows = np.repeat(np.arange(S.shape[0]), np.diff(S.indptr))
        out[:, j0:j1] = np.bincount(rows[hit], minlength=S.shape[0]).reshape(M, j1 - j0)
    return out.ravel()


def is_nilpotent(P: sp.csr_matrix) -> bool:
    """Whether the square nonnegative matrix ``P`` is nilpotent (``rho(P) = 0``, at any gamma).

    A structural fact: ``P^k = 0`` for some k exactly when the graph of its positive entries
    has no cycle, i.e. every strongly connected component is a single box without a self-loop.
    One pass over the nonzeros (``scipy.sparse.csgraph.connected_components``)."""
    A = sp.csr_matrix(P, copy=True)
    A.data = (A.data > 0).astype(float)
    A.eliminate_zeros()
    if A.shape[0] == 0:
        return True
    if np.any(A.diagonal() > 0):
        return False
    count, _ = connected_components(A, directed=True, connection="strong")
    return bool(count == A.shape[0])


def unreachable_message(unreach: np.ndarray, keep: np.ndarray | None = None) -> str:
    """A sentence naming the boxes that cannot reach the target."""
    idx = np.nonzero(unreach)[0]
    if keep is not None:
        idx = keep[idx]
    shown = ", ".join(str(int(i)) for i in idx[:8]) + (", ..." if idx.size > 8 else "")
    return (f"{idx.size} box(es) cannot reach the target under any control sequence (boxes "
            f"{shown}): every policy keeps them forever, rho(P^1_u) = 1, so no gamma >= 1 is "
            "stabilizable")
