"""Twin rows: controls whose restricted transition rows out of a box are identical.

Where row j of ``P^1_a`` equals row j of ``P^1_b`` bit for bit, the two controls' Q-values at
box j differ by exactly ``G^a_j - G^b_j`` for every V, and so do their reduced costs. In
floating point that difference drowns when ``V_j`` is large: a hair below gamma_max V spans
twenty orders, a cost difference of 2,500 sits on a Q-value of 2e17, and both a relative tie
rule and an outward-rounded enclosure of ``G^a + gamma P^1_a V - V`` lose it. Measured on the
pendulum's Case 1 at 150 x 150 and 0.99 gamma_max: 104 boxes kept a control whose twin costs
less, and the verified bound's lambda fell to 4e-4.

This module finds the twins once per chain (a 64-bit hash of each row, then an exact
comparison of the candidate pairs, so a twin is never claimed that is not one), so that

* policy iteration never keeps a control whose twin is cheaper (:func:`dominated`), and
* the verified bound takes a twin's reduced cost as the exact cost difference
  (:func:`twin_of`).
"""

from __future__ import annotations

from collections.abc import Iterator
from weakref import WeakKeyDictionary

import numpy as np
import scipy.sparse as sp

from .. import kernels
from .restricted import RestrictedMDP

__all__ = ["twin_of", "dominated"]

#: Seed of the random hash weights (any seed: a collision is caught by the exact comparison).
_HASH_SEED = 20_261_217


def twin_of(mdp: RestrictedMDP) -> np.ndarray:
    """``(M, n)`` int64: for each control a and box j, the smallest control b whose row j of
    ``P^1_b`` is bit for bit the row j of ``P^1_a`` (a itself where no smaller one is).

    Two controls are twins at box j exactly when their entries agree: ``twin_of[a, j] ==
    twin_of[b, j]``. Only verified pairs are reported (rows that hash alike but differ, or
    that agree up to stored zeros, are left apart, which is always safe). Made once per
    chain (read-only)."""
    kept = _KEPT.get(mdp)
    if kept is not None:
        return kept
    twin = _twins(mdp)
    twin.setflags(write=False)
    _KEPT[mdp] = twin
    return twin


#: Each chain's twins, made once (policy iteration and the verified bound both ask), kept as
#: long as the chain lives.
_KEPT: WeakKeyDictionary[RestrictedMDP, np.ndarray] = WeakKeyDictionary()


def _twins(mdp: RestrictedMDP) -> np.ndarray:
    """Compiled on the stacked matrix where the chain has made it, else box chunk by box chunk
    (:meth:`RestrictedMDP.box_rows`): the rows of a box are grouped
    by hash and length, and each row is compared entry by entry with its group's first
    (smallest) control, all of a chunk's pairs at once; a row that differs from it (a hash
    collision) is compared with every smaller control in turn. The smallest match is the
    twin. Memory: the ``(M, n)`` result and one chunk's rows and hashes."""
    M, n = mdp.M, mdp.n
    twin = np.tile(np.arange(M, dtype=np.int64)[:, None], (1, n))
    if M * n == 0 or M == 1:
        return twin
    if not mdp._in_place:  # the stacked matrix is made: every box's rows read where they lie
        whole = kernels.box_twins(mdp.stacked, M, n, steps=(1, n))
        if whole is not None:
            return whole
    for j0, j1 in mdp.box_chunks():
        w = j1 - j0
        S = mdp.box_rows(j0, j1)
        fast = kernels.box_twins(S, M, w)
        if fast is not None:  # the same twins, compiled in one pass over the entries
            twin[:, j0:j1] = fast
            continue
        indptr = S.indptr
        h = _row_hash(S, indptr).reshape(M, w)
        length = np.diff(indptr).reshape(M, w)
        out = twin[:, j0:j1]
        ctl = np.repeat(np.arange(M, dtype=np.int64), w)
        box = np.tile(np.arange(w, dtype=np.int64), M)
        hf, lf = h.ravel(), length.ravel()
        order = np.lexsort((ctl, lf, hf, box))  # by box, hash, length, then control
        b, c = box[order], ctl[order]
        hs, ls = hf[order], lf[order]
        start = np.concatenate(([True], (b[1:] != b[:-1]) | (hs[1:] != hs[:-1])
                                | (ls[1:] != ls[:-1])))
        first = c[np.flatnonzero(start)][np.cumsum(start) - 1]
        a, j, f = c[~start], b[~start], first[~start]
        same = _rows_equal(S, indptr, a * w + j, f * w + j)
        out[a[same], j[same]] = f[same]
        for ai, ji in zip(a[~same].tolist(), j[~same].tolist(), strict=True):
            for bi in range(ai):  # a collision with the group's first: every smaller control
                if (h[bi, ji] == h[ai, ji] and length[bi, ji] == length[ai, ji]
                        and _rows_equal(S, indptr, np.array([ai * w + ji]),
                                        np.array([bi * w + ji]))[0]):
                    out[ai, ji] = bi
                    break
    return twin


#: Stored entries hashed or compared at a time: the temporaries stay a few MiB, never a copy
#: of the stacked matrix's nonzeros.
CHUNK = 2**16


def _spans(ends: np.ndarray) -> Iterator[tuple[int, int]]:
    """Consecutive item spans ``[i0, i1)`` of about :data:`CHUNK` entries each (at least one
    item), for items whose entries end at the cumulative counts ``ends``."""
    i0, size = 0, ends.size
    while i0 < size:
        start = int(ends[i0 - 1]) if i0 else 0
        i1 = min(size, max(i0 + 1, int(np.searchsorted(ends, start + CHUNK, side="right"))))
        yield i0, i1
        i0 = i1


def _row_hash(S: sp.csr_matrix, indptr: np.ndarray) -> np.ndarray:
    """A 64-bit hash of each stacked row's entries (every bit of every value and column
    counts; integer arithmetic wraps): equal rows hash equal. Row spans of about
    :data:`CHUNK` entries at a time."""
    rng = np.random.default_rng(_HASH_SEED)
    mix = rng.integers(1, 2**63, size=2, dtype=np.uint64) | np.uint64(1)
    out = np.empty(indptr.size - 1, dtype=np.uint64)
    for r0, r1 in _spans(indptr[1:]):
        lo, hi = int(indptr[r0]), int(indptr[r1])
        bits = np.ascontiguousarray(S.data[lo:hi], dtype=np.float64).view(np.uint64)
        with np.errstate(over="ignore"):
            term = bits * mix[0] + (S.indices[lo:hi].astype(np.uint64) + np.uint64(1)) * mix[1]
            term ^= term >> np.uint64(29)
            csum = np.concatenate(([np.uint64(0)], np.cumsum(term, dtype=np.uint64)))
        at = indptr[r0:r1 + 1] - lo
        out[r0:r1] = csum[at[1:]] - csum[at[:-1]]
    return out


def _rows_equal(S: sp.csr_matrix, indptr: np.ndarray, r: np.ndarray, f: np.ndarray
                ) -> np.ndarray:
    """Whether stacked rows ``r[i]`` and ``f[i]`` (of equal length) store the same entries
    (pairs compared in batches of about :data:`CHUNK` entries)."""
    k = indptr[r + 1] - indptr[r]
    out = np.ones(r.size, dtype=bool)
    for i0, i1 in _spans(np.cumsum(k)):
        kk = k[i0:i1]
        if not kk.sum():
            continue
        pair = np.repeat(np.arange(i1 - i0), kk)
        step = np.arange(int(kk.sum())) - np.repeat(np.cumsum(kk) - kk, kk)
        ia, ib = indptr[r[i0:i1]][pair] + step, indptr[f[i0:i1]][pair] + step
        bad = (S.indices[ia] != S.indices[ib]) | (S.data[ia] != S.data[ib])
        out[i0:i1] = np.bincount(pair[bad], minlength=i1 - i0) == 0
    return out


def dominated(mdp: RestrictedMDP, twin: np.ndarray | None = None) -> np.ndarray:
    """``(M, n)`` bool: control a at box j has a twin b that costs less (``G^b_j < G^a_j``),
    or the same with a smaller index. Such an a is never the paper's choice ``a(j) = min{a :
    theta^a_j > 0}`` of an optimal policy: its Q-value exceeds b's by exactly the cost
    difference, for every V. ``twin`` is :func:`twin_of` of ``mdp`` where already made."""
    twin = twin_of(mdp) if twin is None else twin
    fast = kernels.dominated_twins(twin, mdp.G1)
    if fast is not None:  # (the same booleans, compiled)
        return fast
    M, n = mdp.M, mdp.n
    out = np.zeros((M, n), dtype=bool)
    # only the boxes where some control has a twin (a smaller control with its row)
    cols = np.flatnonzero((twin != np.arange(M, dtype=np.int64)[:, None]).any(axis=0))
    if cols.size == 0:
        return out
    tw = np.ascontiguousarray(twin[:, cols])  # (a column gather is laid out by columns)
    G = np.ascontiguousarray(mdp.G1[:, cols])
    there = np.zeros((M, cols.size), dtype=bool)
    smaller = np.arange(M)[:, None]
    for a in range(M):  # against every b at once (b = a is never better than itself)
        better = (G < G[a]) | ((G == G[a]) & (smaller < a))
        there[a] = ((tw == tw[a]) & better).any(axis=0)
    out[:, cols] = there
    return out
