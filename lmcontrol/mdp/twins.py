"""Twin rows: controls whose restricted transition rows out of a box are identical.

Where row j of ``P^1_a`` equals row j of ``P^1_b`` bit for bit, the two controls' Q-values at
box j differ by exactly ``G^a_j - G^b_j`` for every V, and so do their reduced costs. In
floating point that difference drowns when ``V_j`` is large: a hair below gamma_max V spans
twenty orders, a cost difference of 2,500 sits on a Q-value of 2e17, and both a relative tie
rule and an outward-rounded enclosure of ``G^a + gamma P^1_a V - V`` lose it. Measured on the
pendulum's Case 1 at 150 x 150 and 0.99 gamma_max: 104 boxes kept a control whose twin costs
less, and the verified bound's lambda fell to 4e-4.

This module finds the twins once per chain (a hash of each row, then an exact comparison of
the candidate pairs: a twin is never claimed that is not one), so that

* policy iteration never keeps a control whose twin is cheaper (:func:`dominated`), and
* the verified bound takes a twin's reduced cost as the exact cost difference
  (:func:`twin_of`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .restricted import RestrictedMDP

__all__ = ["twin_of", "dominated"]

#: Seed of the random hash weights (any seed: a collision is caught by the exact comparison).
_HASH_SEED = 20_261_217


def twin_of(mdp: RestrictedMDP) -> np.ndarray:
    """``(M, n)`` int64: for each control a and box j, the smallest control b whose row j of
    ``P^1_b`` is bit for bit the row j of ``P^1_a`` (a itself where no smaller one is).

    Two controls are twins at box j exactly when their entries agree: ``twin_of[a, j] ==
    twin_of[b, j]``. Only verified pairs are reported (rows that hash alike but differ, or
    that agree up to stored zeros, are left apart, which is always safe)."""
    M, n = mdp.M, mdp.n
    S = mdp.stacked
    rows = M * n
    twin = np.tile(np.arange(M, dtype=np.int64)[:, None], (1, n))
    if rows == 0 or M == 1:
        return twin
    indptr = np.asarray(S.indptr, dtype=np.int64)
    box, ctrl = np.arange(rows) % n, np.arange(rows) // n
    keys = (np.diff(indptr), _row_hash(S, indptr), box)
    pending = np.arange(rows)
    while pending.size > 1:
        # group the unresolved rows by (box, length, hash); each group's first (smallest
        # control) is compared with the others, entry by entry
        order = pending[np.lexsort(tuple(k[pending] for k in (ctrl, *keys)))]
        k = np.stack([key[order] for key in keys])
        new = np.ones(order.size, dtype=bool)
        new[1:] = np.any(k[:, 1:] != k[:, :-1], axis=0)
        first = order[np.maximum.accumulate(np.where(new, np.arange(order.size), 0))]
        r, f = order[~new], first[~new]
        same = _rows_equal(S, indptr, r, f)
        twin[ctrl[r[same]], box[r[same]]] = ctrl[f[same]]
        pending = r[~same]  # equal hashes, different rows: grouped again among themselves
    return twin


def _row_hash(S: sp.csr_matrix, indptr: np.ndarray) -> np.ndarray:
    """A 64-bit hash of each stacked row's entries (every bit of every value and column
    counts; integer arithmetic wraps): equal rows hash equal."""
    rng = np.random.default_rng(_HASH_SEED)
    mix = rng.integers(1, 2**63, size=2, dtype=np.uint64) | np.uint64(1)
    bits = np.ascontiguousarray(S.data, dtype=np.float64).view(np.uint64)
    with np.errstate(over="ignore"):
        term = bits * mix[0] + (S.indices.astype(np.uint64) + np.uint64(1)) * mix[1]
        term ^= term >> np.uint64(29)
        csum = np.concatenate(([np.uint64(0)], np.cumsum(term, dtype=np.uint64)))
        return csum[indptr[1:]] - csum[indptr[:-1]]


def _rows_equal(S: sp.csr_matrix, indptr: np.ndarray, r: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Whether stacked rows ``r[i]`` and ``f[i]`` (of equal length) store the same entries."""
    k = indptr[r + 1] - indptr[r]
    if not k.sum():
        return np.ones(r.size, dtype=bool)
    pair = np.repeat(np.arange(r.size), k)
    step = np.arange(int(k.sum())) - np.repeat(np.cumsum(k) - k, k)
    a, b = indptr[r][pair] + step, indptr[f][pair] + step
    bad = (S.indices[a] != S.indices[b]) | (S.data[a] != S.data[b])
    return np.bincount(pair[bad], minlength=r.size) == 0


def dominated(mdp: RestrictedMDP, twin: np.ndarray | None = None) -> np.ndarray:
    """``(M, n)`` bool: control a at box j has a twin b that costs less (``G^b_j < G^a_j``),
    or the same with a smaller index. Such an a is never the paper's choice ``a(j) = min{a :
    theta^a_j > 0}`` of an optimal policy: its Q-value exceeds b's by exactly the cost
    difference, for every V. ``twin`` is :func:`twin_of` of ``mdp`` where already made."""
    twin = twin_of(mdp) if twin is None else twin
    M, n = mdp.M, mdp.n
    G = mdp.G1
    out = np.zeros((M, n), dtype=bool)
    for a in range(M):
        for b in range(M):
            if a == b:
                continue
            pair = twin[a] == twin[b]
            better = (G[b] < G[a]) | ((G[b] == G[a]) & (b < a))
            out[a] |= pair & better
    return out
