"""The restricted problem: the paper's P^1_a, G^a and m on the non-target boxes.

Notation used throughout :mod:`lmcontrol.mdp`: ``n`` restricted (non-target) boxes, ``M``
controls, a policy ``u`` is an ``(n,)`` array of control indices, ``P_u`` its closed loop (row
j of ``P^1_{u[j]}``) and ``G_u`` its cost (``G^{u[j]}_j``). Matrices are row-stochastic, row i =
from box i, as in the paper.
"""

from __future__ import annotations

import weakref
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from .. import kernels
from ..errors import InputError
from ..model.budget import check_memory, estimate_solve
from ..model.transfer import ROW_SUM_TOL, TransferModel, csr_from_arrays, index_dtype
from .rounding import enclosure_error

if TYPE_CHECKING:
    from .evaluate import Evaluation

__all__ = ["RestrictedMDP", "restrict"]

#: Evaluations a RestrictedMDP keeps (the most recent ones; see :meth:`RestrictedMDP._remember`).
EVALUATIONS_KEPT = 2

_CACHE: weakref.WeakKeyDictionary[TransferModel, RestrictedMDP] = weakref.WeakKeyDictionary()


def restrict(model: TransferModel) -> RestrictedMDP:
    """The :class:`RestrictedMDP` of ``model`` (computed once per model: models are immutable).

    The chain reads the model's own matrices (no copy of their nonzeros): its boxes are rows
    and columns ``model.nontarget`` of each ``P[a]``, the target's rows and columns skipped as
    they are read. One pass over the entries finds the rows with an entry in the target.
    """
    if not isinstance(model, TransferModel):
        raise InputError("model", type(model).__name__, "Pass an lmcontrol.TransferModel.")
    mdp = _CACHE.get(model)
    if mdp is None:
        keep = model.nontarget
        n, M = keep.size, model.n_controls
        entries = sum(int(Pa.nnz) for Pa in model.P)
        copy = entries < IN_PLACE_MIN
        check_memory(estimate_solve(entries, M * n, n, M, stacked=copy),
                     "the solve", "model", repr(model),
                     "the solve's working set" + (" and the stacked matrix" if copy else
                                                  " on the model's matrices"),
                     "Use a model with fewer boxes or samples_per_box")
        mdp = RestrictedMDP._on_blocks(tuple(model.P), keep, np.asarray(model.G)[:, keep],
                                       np.asarray(model.m)[keep])
        if copy:
            mdp.stacked  # noqa: B018 - made now: the products then read it in one pass
        _CACHE[model] = mdp
    return mdp


#: Model entries from which :func:`restrict` leaves the chain on the model's matrices alone;
#: below, it also makes the stacked matrix (at most about 200 MB), whose single-pass products
#: and sweeps avoid the M per-block passes' overhead, which dominates on small chains (the
#: side-by-side timings are in ``benchmarks/README.md``, *Speed and scale*). The answers are the
#: same bit for bit either way.
IN_PLACE_MIN = 2**24


#: Entries of a chain read at once where it is read in pieces (the target entries counted at
#: :func:`restrict`, the stacked matrix gathered, the reachability search's union graph): the
#: temporaries are a few arrays of this length, whatever the chain's size.
RESTRICT_CHUNK = 2**20


def _row_chunks(indptr: np.ndarray, size: int) -> list[tuple[int, int]]:
    """Consecutive row ranges ``(r0, r1)`` of a CSR matrix holding about ``size`` entries each
    (at least one row)."""
    rows = indptr.size - 1
    cuts = np.searchsorted(indptr, np.arange(size, int(indptr[-1]), size), side="left")
    edges = np.unique(np.concatenate(([0], cuts, [rows]))).tolist()
    return list(zip(edges[:-1], edges[1:], strict=False))


def _outside_counts(block: sp.csr_matrix, colmap: np.ndarray) -> np.ndarray:
    """``(N,)``: each row's stored entries in the columns ``colmap`` marks -1 (the target),
    read in row chunks of about :data:`RESTRICT_CHUNK` entries."""
    out = np.zeros(block.shape[0], dtype=np.int64)
    for r0, r1 in _row_chunks(block.indptr, RESTRICT_CHUNK):
        lo, hi = int(block.indptr[r0]), int(block.indptr[r1])
        rows = np.repeat(np.arange(r1 - r0), np.diff(block.indptr[r0:r1 + 1]))
        out[r0:r1] = np.bincount(rows[colmap[block.indices[lo:hi]] < 0], minlength=r1 - r0)
    return out


@dataclass(frozen=True, eq=False)
class RestrictedMDP:
    """Restricted data ``(P1, G1, m1)`` in the layout the kernel needs (immutable).

    The chain's rows live in :attr:`blocks`: M square CSR matrices whose rows and columns
    :attr:`keep` are its boxes (the model's own ``P[a]``, read in place: row j of ``P^1_a`` is
    row ``keep[j]`` of ``blocks[a]`` without its entries in the other columns, which are the
    target's), or the chain's own matrices where it was given as such (:meth:`from_arrays`,
    ``keep`` then every row). Products embed a vector on the boxes into the blocks' columns
    (zeros on the target), so every sum adds the same terms, in the same order, as a product
    with ``P^1_a`` itself, plus exact zeros.

    Attributes
    ----------
    G1
        ``(M, n)`` costs G^a on the non-target boxes.
    m1
        ``(n,)`` positive measure m on the non-target boxes.
    blocks
        The M matrices the chain's rows are read from.
    keep
        ``(n,)`` the rows and columns of :attr:`blocks` that are the chain's boxes, ascending.
    into_target
        ``(M, n)`` rows with a stored entry in a column outside :attr:`keep` (an entry into
        the target), or None where there is none by construction.
    P1
        Tuple of M ``(n, n)`` CSR matrices, the paper's P^1_a (made on first use where the
        chain reads a model's matrices: a copy of the nonzeros, for the LP backends).
    stacked
        ``(M n, n)`` CSR: row ``a n + j`` is row j of ``P1[a]`` (likewise made on first use).
    """

    G1: np.ndarray
    m1: np.ndarray
    blocks: tuple[sp.csr_matrix, ...] = field(repr=False)
    keep: np.ndarray = field(repr=False)
    into_target: np.ndarray | None = field(default=None, repr=False)
    _evaluations: OrderedDict = field(default_factory=OrderedDict, repr=False)

    # ---------------------------------------------------------------- construction
    @classmethod
    def _on_blocks(cls, blocks: tuple[sp.csr_matrix, ...], keep: np.ndarray, G1: np.ndarray,
                   m1: np.ndarray) -> RestrictedMDP:
        """The chain on rows and columns ``keep`` of the canonical square CSR ``blocks``
        (read in place, not copied)."""
        M, n = len(blocks), keep.size
        keep = np.array(keep, dtype=np.int64)
        G1 = np.array(G1, dtype=float, order="C")
        m1 = np.array(m1, dtype=float, order="C")
        for arr in (G1, m1, keep):
            arr.setflags(write=False)
        colmap = _box_of(blocks[0].shape[0], keep)
        counted = kernels.chain_counts(blocks, keep, colmap) if M else None
        if counted is not None:
            outside, nnz = counted
        else:
            outside = np.stack([_outside_counts(B, colmap)[keep] for B in blocks]) if M else \
                np.zeros((0, n), dtype=np.int64)
            nnz = np.stack([np.diff(B.indptr)[keep] for B in blocks]) - outside if M else \
                outside
        into = outside > 0
        into.setflags(write=False)
        mdp = cls(G1, m1, tuple(_Nonnegative.adopt(B) for B in blocks), keep, into)
        nnz.setflags(write=False)
        mdp.__dict__["colmap"] = colmap
        mdp.__dict__["row_nnz"] = nnz
        return mdp

    @classmethod
    def _trusted(cls, P1: Sequence[sp.csr_matrix], G1: np.ndarray,
                 m1: np.ndarray, into_target: np.ndarray | None = None) -> RestrictedMDP:
        stacked = sp.vstack(tuple(P1), format="csr")
        stacked.sort_indices()
        return cls._from_stacked(stacked, len(P1), G1, m1, into_target)

    @classmethod
    def _from_stacked(cls, stacked: sp.csr_matrix, M: int, G1: np.ndarray, m1: np.ndarray,
                      into_target: np.ndarray | None = None) -> RestrictedMDP:
        """The chain of a canonical ``(M n, n)`` stacked CSR (kept, not copied: its arrays
        become read-only) and its costs and measure: the blocks are its row views."""
        n = stacked.shape[1]
        stacked = _Nonnegative.adopt(stacked)
        G1 = np.array(G1, dtype=float, order="C")
        m1 = np.array(m1, dtype=float, order="C")
        for arr in (G1, m1, stacked.data, stacked.indices, stacked.indptr):
            arr.setflags(write=False)
        views = tuple(_row_view(stacked, a * n, (a + 1) * n, n) for a in range(M))
        if into_target is not None:
            into_target = np.array(into_target, dtype=bool).reshape(M, n)
            into_target.setflags(write=False)
        keep = np.arange(n, dtype=np.int64)
        keep.setflags(write=False)
        mdp = cls(G1, m1, views, keep, into_target)
        mdp.__dict__["stacked"] = stacked
        mdp.__dict__["P1"] = views
        return mdp

    @classmethod
    def from_arrays(cls, P1: Sequence[Any], G1: Any, m1: Any) -> RestrictedMDP:
        """From your own restricted data: M substochastic ``(n, n)`` matrices, ``(M, n)`` costs
        and an ``(n,)`` positive measure (validated)."""
        if isinstance(P1, str | bytes) or not isinstance(P1, Sequence) or not P1:
            raise InputError("P1", type(P1).__name__, "Give a non-empty list of matrices.")
        mats: list[sp.csr_matrix] = []
        for a, Pa in enumerate(P1):
            A = sp.csr_matrix(Pa, dtype=float) if not sp.issparse(Pa) else Pa.tocsr()
            n = A.shape[0]
            if A.shape != (n, n) or (mats and A.shape != mats[0].shape):
                raise InputError(f"P1[{a}]", A.shape, "Give square matrices of one shape.")
            A = csr_from_arrays(A.data, A.indices, A.indptr, n, f"P1[{a}]")
            if A.data.size and (not np.all(np.isfinite(A.data)) or A.data.min() < 0
                                or np.asarray(A.sum(axis=1)).max() > 1 + ROW_SUM_TOL):
                raise InputError(f"P1[{a}]", "entries", "Entries must be finite, nonnegative, "
                                 "with rows summing to at most one.")
            mats.append(A)
        M, n = len(mats), mats[0].shape[0]
        G1 = np.asarray(G1, dtype=float)
        m1 = np.asarray(m1, dtype=float).ravel()
        if G1.shape != (M, n) or not np.all(np.isfinite(G1)) or (G1.size and G1.min() < 0):
            raise InputError("G1", G1.shape, f"Give finite nonnegative costs of shape ({M}, {n}).")
        if m1.shape != (n,) or not np.all(np.isfinite(m1)) or (m1.size and m1.min() <= 0):
            raise InputError("m1", m1.shape, f"Give a finite positive measure of shape ({n},).")
        return cls._trusted(mats, G1, m1)

    # ---------------------------------------------------------------- the layout
    @property
    def n(self) -> int:
        """Number of restricted (non-target) boxes."""
        return int(self.keep.size)

    @property
    def M(self) -> int:
        """Number of controls."""
        return len(self.blocks)

    @property
    def _in_place(self) -> bool:
        """Whether the products read :attr:`blocks` (a model's matrices) rather than a
        :attr:`stacked` matrix already made."""
        return "stacked" not in self.__dict__

    @cached_property
    def colmap(self) -> np.ndarray:
        """``(N,)`` the box of each row and column of :attr:`blocks`, -1 outside the chain."""
        return _box_of(self.blocks[0].shape[0] if self.blocks else 0, self.keep)

    @cached_property
    def row_nnz(self) -> np.ndarray:
        """``(M, n)`` stored entries of each row of each ``P^1_a``."""
        out = np.diff(self.stacked.indptr).astype(np.int64).reshape(self.M, self.n)
        out.setflags(write=False)
        return out

    @cached_property
    def max_row_nnz(self) -> int:
        """The most stored entries of a row of any ``P^1_a`` (the k of the rounding bounds)."""
        return int(self.row_nnz.max(initial=0))

    @property
    def nnz(self) -> int:
        """Stored entries of all ``P^1_a`` together."""
        return int(self.row_nnz.sum())

    def _embed(self, x: np.ndarray) -> np.ndarray:
        """``x`` on the boxes as a vector on the blocks' columns, zero outside the chain."""
        if self.keep.size == self.blocks[0].shape[0]:
            return x
        out = np.zeros(self.blocks[0].shape[0], dtype=x.dtype)
        out[self.keep] = x
        return out

    @cached_property
    def _block_arrays(self) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]:
        """Each block's CSR arrays as the compiled kernels read them: ``indptr`` unsigned
        64-bit (a copy where it is 32-bit), ``indices`` seen as unsigned, ``data`` itself."""
        return tuple(_kernel_arrays(B) for B in self.blocks)

    @cached_property
    def P1(self) -> tuple[sp.csr_matrix, ...]:
        """The M ``(n, n)`` matrices ``P^1_a``: row views of :attr:`stacked`."""
        S, n = self.stacked, self.n
        return tuple(_row_view(S, a * n, (a + 1) * n, n) for a in range(self.M))

    @cached_property
    def stacked(self) -> sp.csr_matrix:
        """``(M n, n)`` CSR, row ``a n + j`` = row j of ``P^1_a`` (made here, on first use, where
        the chain reads a model's matrices: the LP backends want it)."""
        out = _Nonnegative.adopt(self._every_row())
        for arr in (out.data, out.indices, out.indptr):
            arr.setflags(write=False)
        return out

    def _every_row(self) -> sp.csr_matrix:
        """:meth:`_gather` of every row in order (``a`` major, then ``j``), read from slices of
        the blocks' arrays: the chain's boxes are the rows ``keep`` (ascending), so a block's
        rows from ``keep[0]`` to ``keep[-1]`` are one run of entries, of which the target's
        rows and columns are dropped by the box map."""
        n = self.n
        counts = self.row_nnz.ravel()
        total = int(counts.sum())
        idx = index_dtype(n, total, self.M * n)
        indptr: np.ndarray = np.zeros(self.M * n + 1, dtype=idx)
        np.cumsum(counts, out=indptr[1:])
        out = sp.csr_matrix((self.M * n, n), dtype=float)
        out.indptr = indptr
        fast = kernels.chain_rows(self.blocks, self.keep, self.colmap, indptr, idx)
        if fast is not None:  # (the same entries in the same order, in one compiled pass)
            out.indices, out.data = fast
        else:
            runs = [self.block_entries(c, 0, n) for c in range(self.M)]
            out.indices = np.concatenate([col.astype(idx) for _, col, _ in runs])
            out.data = np.concatenate([data for _, _, data in runs])
        out.has_canonical_format = True
        return out

    def block_entries(self, c: int, j0: int, j1: int
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(box, col, data)``: the stored entries of rows ``j0 <= j < j1`` of ``P^1_c`` in
        their stored order (box by box), each with its box, its chain column and its value,
        read from one slice of the block's arrays: the boxes' rows are the run from
        ``keep[j0]`` to ``keep[j1 - 1]`` of the block, of which the target's rows and columns
        are dropped by the box map (square blocks: :attr:`colmap` numbers rows too)."""
        B, colmap = self.blocks[c], self.colmap
        r0, r1 = int(self.keep[j0]), int(self.keep[j1 - 1]) + 1
        lo, hi = int(B.indptr[r0]), int(B.indptr[r1])
        col = colmap[B.indices[lo:hi]]
        box = np.repeat(colmap[r0:r1], np.diff(B.indptr[r0:r1 + 1]))
        live = (col >= 0) & (box >= 0)
        return box[live], col[live], B.data[lo:hi][live]

    def _gather(self, a: np.ndarray, j: np.ndarray) -> sp.csr_matrix:
        """``(len(a), n)`` CSR whose row i is row ``j[i]`` of ``P^1_{a[i]}`` (entries in their
        stored order, target entries left out): the one place the chain's rows are assembled
        from the blocks (the reverse search of :mod:`lmcontrol.mdp.graph` reads only their
        pattern, itself). 32-bit indices where they fit."""
        counts = self.row_nnz[a, j]
        total = int(counts.sum())
        idx = index_dtype(self.n, total, a.size)
        indptr: np.ndarray = np.zeros(a.size + 1, dtype=idx)
        np.cumsum(counts, out=indptr[1:])
        indices: np.ndarray = np.empty(total, dtype=idx)
        data = np.empty(total)
        colmap = self.colmap
        for c in range(self.M):
            sel = np.flatnonzero(a == c)
            if not sel.size:
                continue
            B = self.blocks[c]
            rows = self.keep[j[sel]]
            sub = B[rows]
            col = colmap[sub.indices]
            live = col >= 0
            rowid = np.repeat(np.arange(sel.size), np.diff(sub.indptr))[live]
            first = np.cumsum(counts[sel]) - counts[sel]
            pos = indptr[sel][rowid] + (np.arange(rowid.size) - first[rowid])
            indices[pos] = col[live]
            data[pos] = sub.data[live]
        out = sp.csr_matrix((a.size, self.n), dtype=float)
        out.indptr, out.indices, out.data = indptr, indices, data
        out.has_canonical_format = True
        return out

    # ---------------------------------------------------------------- the chain
    def rows(self, u: np.ndarray) -> np.ndarray:
        """Row indices of :attr:`stacked` that make up the closed loop of ``u``."""
        return np.asarray(u, dtype=np.int64) * self.n + np.arange(self.n)

    def closed_loop(self, u: np.ndarray) -> sp.csr_matrix:
        """``P_u``: row j of ``P1[u[j]]`` for every box j (the one place a closed loop is built)."""
        return self.stacked_rows(self.rows(u))

    def stacked_rows(self, r: np.ndarray) -> sp.csr_matrix:
        """``(len(r), n)`` CSR of the rows ``r`` of :attr:`stacked` (row ``a n + j``: row j of
        ``P^1_a``), read without making the stacked matrix."""
        r = np.asarray(r, dtype=np.int64)
        if not self._in_place:
            return self.stacked[r]
        return self._gather(r // self.n, r % self.n)

    def box_chunks(self, size: int | None = None) -> list[tuple[int, int]]:
        """Consecutive box ranges ``[j0, j1)`` whose rows (every control's) hold about
        ``size`` (default :data:`RESTRICT_CHUNK`) stored entries together (at least one box
        each)."""
        ends = np.concatenate(([0], np.cumsum(self.row_nnz.sum(axis=0))))
        return _row_chunks(ends, RESTRICT_CHUNK if size is None else size)

    def box_rows(self, j0: int, j1: int) -> sp.csr_matrix:
        """``(M w, n)`` CSR (``w = j1 - j0``): row ``a w + (j - j0)`` is row j of ``P^1_a``, for
        the boxes ``j0 <= j < j1`` (a chunk of :meth:`box_chunks`, read without making the
        stacked matrix)."""
        w = j1 - j0
        a = np.repeat(np.arange(self.M, dtype=np.int64), w)
        return self.stacked_rows(a * self.n + np.tile(np.arange(j0, j1, dtype=np.int64), self.M))

    def cost(self, u: np.ndarray) -> np.ndarray:
        """``G_u``: ``G1[u[j], j]``."""
        return self.G1[np.asarray(u, dtype=np.int64), np.arange(self.n)]

    def products(self, x: np.ndarray) -> np.ndarray:
        """``(M, n)`` array of ``P^1_a x`` for every control a."""
        if not self._in_place:
            return (self.stacked @ x).reshape(self.M, self.n)
        x = np.asarray(x)
        xe = self._embed(x)
        out = np.empty((self.M, self.n), dtype=np.result_type(x.dtype, float))
        for a, B in enumerate(self.blocks):
            out[a] = (B @ xe)[self.keep]
        return out

    def enclosure(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(y, err)``, ``(M n,)`` each: ``y`` the stacked product ``P^1 x`` as computed and
        ``|y - P^1 x| <= err`` exactly (:func:`lmcontrol.mdp.rounding.enclosure`; the entries
        are nonnegative, so ``|P^1| |x|`` is a product with ``|x|``)."""
        x = np.asarray(x, dtype=float)
        y = self.products(x).ravel()
        mag = self.products(np.abs(x)).ravel()
        return y, enclosure_error(mag, self.max_row_nnz)

    def q_values(self, V: np.ndarray, gamma: float) -> np.ndarray:
        """``(M, n)`` Bellman values ``G^a + gamma P^1_a V``."""
        return self.G1 + gamma * self.products(V)

    def bellman(self, V: np.ndarray, gamma: float) -> tuple[np.ndarray, np.ndarray]:
        """``(u, TV)``: the greedy policy (ties to the smallest index) and ``TV = min_a (G^a +
        gamma P^1_a V)``, one value-iteration sweep. Compiled and parallel over boxes when numba
        is installed (the same floats as :meth:`q_values`, without the ``(M, n)`` array)."""
        return self._min_q(True, V, gamma)

    def min_products(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(u, Tx)``: ``Tx = min_a P^1_a x`` and its first argmin u, the min-operator of the
        spectral iterations (:meth:`bellman` without costs, gamma 1: compiled where it is)."""
        return self._min_q(False, x, 1.0)

    def _min_q(self, costs: bool, V: np.ndarray, gamma: float) -> tuple[np.ndarray, np.ndarray]:
        """``(u, min_a G1[a] + gamma P^1_a V)`` (``costs`` False: without ``G1``), ties to the
        smallest index: where numba is, one compiled parallel pass over the boxes of the
        stacked matrix gives each box's minimum and first minimizer, or one pass over the rows
        of every block (one dispatch, no copy of the nonzeros) every Q-value, then the first
        minimizer per box as the compiled sweep takes it; else numpy on the Q-values."""
        if not kernels.numba_available():
            Q = gamma * self.products(V)
            if costs:
                Q = self.G1 + Q
            u = np.argmin(Q, axis=0).astype(np.int64)
            return u, Q[u, np.arange(self.n)]
        if self._in_place:
            # each block's rows in the model's numbering: the same Q-values as the stacked
            # sweep's on the chain's rows, minimized there, read at the chain's boxes at the end
            rows = kernels.products_sweep(self._block_arrays,
                                          self._embed(np.asarray(V, dtype=float)), gamma,
                                          self._embedded_costs if costs else None)
            assert rows is not None
            return _first_minimum(rows, self.keep)
        G = self.G1 if costs else np.zeros((self.M, self.n))
        fast = kernels.bellman_sweep(self._sweep_arrays, G, V, gamma, control_major=True)
        assert fast is not None
        return fast[1], fast[0]

    @cached_property
    def _embedded_costs(self) -> np.ndarray:
        """``(M, N)``: :attr:`G1` on the blocks' rows (zero on the target), for the sweep."""
        out = np.stack([self._embed(g) for g in self.G1])
        out.setflags(write=False)
        return out

    @cached_property
    def _sweep_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The CSR arrays of :attr:`stacked` as :func:`kernels.bellman_sweep
        <lmcontrol.kernels.bellman_sweep>` reads them (:func:`_kernel_arrays`)."""
        return _kernel_arrays(self.stacked)

    def reduced_costs(self, V: np.ndarray, gamma: float) -> np.ndarray:
        """``(M, n)`` slacks ``s^a = G^a + gamma P^1_a V - V`` (``>= 0``: V is dual feasible)."""
        return self.q_values(V, gamma) - V[None, :]

    def flow(self, theta: np.ndarray, gamma: float) -> np.ndarray:
        """``(n,)`` ``sum_a (theta^a - gamma P^1_a' theta^a)``: equals m at primal feasibility."""
        from .. import kernels

        theta = np.asarray(theta, dtype=float).reshape(self.M, self.n)
        if self._in_place and kernels.numba_available():
            out = np.zeros(self.blocks[0].shape[0])
            for a, arrays in enumerate(self._block_arrays):
                kernels.add_transposed(arrays, self._embed(theta[a]), out)
            return theta.sum(axis=0) - gamma * out[self.keep]
        return theta.sum(axis=0) - gamma * (self.stacked.T @ theta.ravel())

    @cached_property
    def row_deficit(self) -> np.ndarray:
        """``(M, n)``: ``1 - sum_k P^1_a[j, k]``, the mass leaving the chain in one step."""
        if self._in_place:
            sums = self.products(np.ones(self.n))
        else:
            sums = np.asarray(self.stacked.sum(axis=1)).ravel().reshape(self.M, self.n)
        out = 1.0 - sums
        out.setflags(write=False)
        return out

    @cached_property
    def leaks(self) -> np.ndarray:
        """``(M, n)`` bool: row j of ``P^1_a`` loses mass (to the target or out of the domain).

        A structural fact, not a threshold on the amount: a row leaks when it has any positive
        entry in a target column (known from the model) or when its sum falls short of one by
        more than the rounding of summing its entries (``2 k eps`` for k entries), so a leak of
        1e-10 counts as much as one of 0.5."""
        rounding = 2.0 * (self.row_nnz + 1) * np.finfo(float).eps
        out = self.row_deficit > rounding
        if self.into_target is not None:
            out = out | self.into_target
        out.setflags(write=False)
        return out

    def normalized(self) -> tuple[RestrictedMDP, float, float]:
        """``(mdp, cG, cm)``: the same chain with costs ``G1 / cG`` and measure ``m1 / cm``,
        where ``cG = max G1`` and ``cm = max m1`` (1 where that is 0).

        The LP backends solve this copy (sharing the matrices, no copy of the nonzeros): their
        own tolerances are absolute, so without it a model whose costs are 1e-8 would be
        "solved" at once. The LP solutions scale back exactly as ``V = cG V_n``,
        ``theta = cm theta_n``, and the normalized problem of ``10^k G`` and ``10^j m`` is
        that of ``G`` and ``m`` up to rounding of the division."""
        cached = self.__dict__.get("_normalized")
        if cached is not None:
            return cached
        cG = float(np.max(self.G1, initial=0.0))
        cm = float(np.max(self.m1, initial=0.0))
        cG = cG if np.isfinite(cG) and cG > 0 else 1.0
        cm = cm if np.isfinite(cm) and cm > 0 else 1.0
        if cG == 1.0 and cm == 1.0:
            out = (self, 1.0, 1.0)
        else:
            G = self.G1 / cG
            m = self.m1 / cm
            for arr in (G, m):
                arr.setflags(write=False)
            twin = RestrictedMDP(G, m, self.blocks, self.keep, self.into_target)
            # the same structure: its layout, leaks and graph facts shared, not recomputed
            for name in ("colmap", "row_nnz", "stacked", "P1", "_block_arrays",
                         "_sweep_arrays"):
                if name in self.__dict__:
                    twin.__dict__[name] = self.__dict__[name]
            twin.__dict__["leaks"] = self.leaks
            twin.__dict__["_graph_facts"] = self.__dict__.setdefault("_graph_facts", {})
            out = (twin, cG, cm)
        self.__dict__["_normalized"] = out
        return out

    # -- the evaluations of this chain (lmcontrol.mdp.evaluate.evaluate keeps them here) --
    def _remembered(self, gamma: float, u: np.ndarray) -> Evaluation | None:
        """The evaluation of policy ``u`` at ``gamma`` made on this chain, if still kept."""
        key = (float(gamma), np.asarray(u, dtype=np.int64).tobytes())
        ev = self._evaluations.get(key)
        if ev is not None:
            self._evaluations.move_to_end(key)
        return ev

    def _remember(self, ev: Evaluation) -> None:
        """Keep ``ev`` (an evaluation made on this chain) for the next :meth:`_remembered`; only
        the :data:`EVALUATIONS_KEPT` most recent are kept."""
        key = (float(ev.gamma), np.asarray(ev.policy, dtype=np.int64).tobytes())
        self._evaluations[key] = ev
        self._evaluations.move_to_end(key)
        while len(self._evaluations) > EVALUATIONS_KEPT:
            self._evaluations.popitem(last=False)

    def forget_evaluations(self) -> None:
        """Drop the kept evaluations (their vectors and factorizations)."""
        self._evaluations.clear()

    def theta_from_policy(self, u: np.ndarray, mu: np.ndarray) -> np.ndarray:
        """``(M, n)`` theta with ``theta[u[j], j] = mu[j]`` and zeros elsewhere."""
        theta = np.zeros((self.M, self.n))
        theta[np.asarray(u, dtype=np.int64), np.arange(self.n)] = mu
        return theta

    def __repr__(self) -> str:
        nnz = self.nnz
        return f"RestrictedMDP(n={self.n} boxes, M={self.M} controls, nnz={nnz})"


class _Nonnegative(sp.csr_matrix):
    """The stacked CSR of a chain: an ordinary ``csr_matrix`` whose ``abs()`` is itself where
    its entries are all nonnegative (as transition probabilities are) and read-only, so that a
    rounding bound's ``|A| |x|`` (:func:`lmcontrol.mdp.rounding.matvec_enclosure`) reads the
    same nonzeros instead of copying them. Anything derived from it is checked again: ``abs``
    of a matrix with a negative entry (``I - gamma P_u``, say) or with writable arrays (a
    closed loop) is computed as usual, a new matrix."""

    @classmethod
    def adopt(cls, A: sp.csr_matrix) -> _Nonnegative:
        out = cls(A.shape, dtype=float)
        out.indptr, out.indices, out.data = A.indptr, A.indices, A.data
        out.has_canonical_format = A.has_canonical_format
        return out

    def __abs__(self) -> sp.csr_matrix:
        if not self.data.flags.writeable and (self.data.size == 0
                                              or float(self.data.min()) >= 0.0):
            return self
        return super().__abs__()


def _row_view(S: sp.csr_matrix, r0: int, r1: int, n: int) -> sp.csr_matrix:
    """Rows ``r0..r1-1`` of the CSR ``S`` as an ``(r1 - r0, n)`` CSR sharing its arrays (set
    after construction: scipy's constructor copies a view of a much larger array)."""
    lo, hi = int(S.indptr[r0]), int(S.indptr[r1])
    indptr = S.indptr[r0:r1 + 1] - S.indptr.dtype.type(lo)
    indptr.setflags(write=False)
    view = sp.csr_matrix((r1 - r0, n), dtype=float)
    view.indptr, view.indices, view.data = indptr, S.indices[lo:hi], S.data[lo:hi]
    view.has_sorted_indices = True
    return view


def _kernel_arrays(A: sp.csr_matrix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The CSR arrays ``(indptr, indices, data)`` of ``A`` as the compiled kernels read them:
    ``indptr`` unsigned 64-bit (8 bytes a row; a copy where it is 32-bit), ``indices`` seen as
    unsigned (the same bytes), ``data`` itself."""
    ip = A.indptr
    unsigned = np.uint32 if A.indices.dtype == np.int32 else np.uint64
    ptr = ip.view(np.uint64) if ip.dtype == np.int64 else ip.astype(np.uint64)
    ptr.setflags(write=False)
    return ptr, A.indices.view(unsigned), A.data


def _first_minimum(Q: Sequence[np.ndarray], at: np.ndarray | None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``(u, min_a Q[a])`` elementwise with the first minimizer (strict ``<``, as the compiled
    sweep takes it), read at the entries ``at`` (all where None)."""
    best = np.full(Q[0].shape, np.inf)
    u = np.zeros(Q[0].shape, dtype=np.int64)
    for a, q in enumerate(Q):
        better = q < best  # strict: the first minimizer, as the compiled sweep
        np.copyto(best, q, where=better)
        np.copyto(u, a, where=better)
    return (u, best) if at is None else (u[at], best[at])


def _box_of(N: int, keep: np.ndarray) -> np.ndarray:
    """``(N,)`` read-only: the position of each of ``0..N-1`` in ``keep``, -1 where absent."""
    out = np.full(N, -1, dtype=np.int64)
    out[keep] = np.arange(keep.size)
    out.setflags(write=False)
    return out
