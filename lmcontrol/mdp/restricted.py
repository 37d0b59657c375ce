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

from ..errors import InputError
from ..model.budget import check_memory, estimate_solve
from ..model.transfer import ROW_SUM_TOL, TransferModel, csr_from_arrays, index_dtype

if TYPE_CHECKING:
    from .evaluate import Evaluation

__all__ = ["RestrictedMDP", "restrict"]

#: Evaluations a RestrictedMDP keeps (the most recent ones; see :meth:`RestrictedMDP._remember`).
EVALUATIONS_KEPT = 2

_CACHE: weakref.WeakKeyDictionary[TransferModel, RestrictedMDP] = weakref.WeakKeyDictionary()


def restrict(model: TransferModel) -> RestrictedMDP:
    """The :class:`RestrictedMDP` of ``model`` (computed once per model: models are immutable)."""
    if not isinstance(model, TransferModel):
        raise InputError("model", type(model).__name__, "Pass an lmcontrol.TransferModel.")
    mdp = _CACHE.get(model)
    if mdp is None:
        keep = model.nontarget
        stacked, into_target = _restricted_stack(model)
        mdp = RestrictedMDP._from_stacked(stacked, model.n_controls, np.asarray(model.G)[:, keep],
                                          np.asarray(model.m)[keep], into_target)
        _CACHE[model] = mdp
    return mdp


#: Entries of the model handled at once by :func:`_restricted_stack` (its temporaries are a few
#: arrays of this length, whatever the model's size).
RESTRICT_CHUNK = 2**22


def _restricted_stack(model: TransferModel) -> tuple[sp.csr_matrix, np.ndarray]:
    """The ``(M n, n)`` stacked P^1 of ``model`` and its ``(M n,)`` rows with an entry into the
    target, in one pass over the model's rows: target rows skipped, entries in target columns
    dropped (and noted), the other columns renumbered ``0..n-1`` (monotone, so each row stays
    sorted). The nonzeros are written once, into arrays of their final size; 32-bit indices
    where ``n`` and the entries fit."""
    N, M = model.n_boxes, model.n_controls
    keep = model.nontarget
    n = keep.size
    target_row = np.zeros(N, dtype=bool)
    target_row[model.target] = True
    bound = sum(int(Pa.nnz) for Pa in model.P)  # an upper bound of the kept entries
    check_memory(estimate_solve(bound, M * n, n, M), "the solve", "model", repr(model),
                 f"the restricted matrix of {bound} entries and the solve's working set",
                 "Use a model with fewer boxes or samples_per_box")
    idx = index_dtype(n, bound, M * n)
    col: np.ndarray = np.full(N, -1, dtype=idx)
    col[keep] = np.arange(n, dtype=idx)
    data = np.empty(bound)
    indices: np.ndarray = np.empty(bound, dtype=idx)
    counts: np.ndarray = np.zeros(M * n, dtype=idx)
    into = np.zeros(M * n, dtype=bool)
    rank = np.cumsum(~target_row) - 1  # the restricted row of each non-target box
    pos = 0
    for a, Pa in enumerate(model.P):
        for r0, r1 in _row_chunks(Pa.indptr, RESTRICT_CHUNK):
            pos = _restrict_rows(Pa, (r0, r1), col, target_row, (data, indices, pos),
                                 (counts, into, a * n + rank[r0:r1]))
    indptr: np.ndarray = np.zeros(M * n + 1, dtype=idx)
    np.cumsum(counts, out=indptr[1:])
    stacked = sp.csr_matrix((M * n, n), dtype=float)
    stacked.indptr, stacked.indices, stacked.data = indptr, indices[:pos], data[:pos]
    stacked.has_canonical_format = True
    return stacked, into


def _row_chunks(indptr: np.ndarray, size: int) -> list[tuple[int, int]]:
    """Consecutive row ranges ``(r0, r1)`` of a CSR matrix holding about ``size`` entries each
    (at least one row)."""
    rows = indptr.size - 1
    cuts = np.searchsorted(indptr, np.arange(size, int(indptr[-1]), size), side="left")
    edges = np.unique(np.concatenate(([0], cuts, [rows]))).tolist()
    return list(zip(edges[:-1], edges[1:], strict=False))


def _restrict_rows(Pa: sp.csr_matrix, span: tuple[int, int], col: np.ndarray,
                   target_row: np.ndarray, out: tuple[np.ndarray, np.ndarray, int],
                   per_row: tuple[np.ndarray, np.ndarray, np.ndarray]) -> int:
    """Rows ``r0..r1-1`` of one ``P[a]`` into the stacked arrays from ``out = (data, indices,
    pos)``; ``per_row = (counts, into, where)``: their kept entries and target entries are
    recorded at the stacked rows ``where`` (those of the non-target rows among them). Returns
    the next free position."""
    r0, r1 = span
    data, indices, pos = out
    counts, into, where = per_row
    lo, hi = int(Pa.indptr[r0]), int(Pa.indptr[r1])
    c = col[Pa.indices[lo:hi]]
    row = np.repeat(np.arange(r1 - r0), np.diff(Pa.indptr[r0:r1 + 1]))
    live = ~target_row[r0:r1]
    inside = c >= 0
    kept = inside & live[row]
    k = int(np.count_nonzero(kept))
    indices[pos:pos + k] = c[kept]
    data[pos:pos + k] = Pa.data[lo:hi][kept]
    rows = np.flatnonzero(live)
    counts[where[rows]] = np.bincount(row[kept], minlength=r1 - r0)[rows]
    into[where[rows]] = np.bincount(row[~inside], minlength=r1 - r0)[rows] > 0
    return pos + k


@dataclass(frozen=True, eq=False)
class RestrictedMDP:
    """Restricted data ``(P1, G1, m1)`` in the layout the kernel needs (immutable).

    Attributes
    ----------
    P1
        Tuple of M ``(n, n)`` CSR matrices, the paper's P^1_a: rows and columns of the
        non-target boxes; mass entering the target leaves the restricted chain.
    G1
        ``(M, n)`` costs G^a on the non-target boxes.
    m1
        ``(n,)`` positive measure m on the non-target boxes.
    stacked
        ``(M n, n)`` CSR: row ``a n + j`` is row j of ``P1[a]``. One product gives every
        ``P^1_a x``, and row indexing gives any closed loop.
    """

    P1: tuple[sp.csr_matrix, ...]
    G1: np.ndarray
    m1: np.ndarray
    stacked: sp.csr_matrix = field(repr=False)
    #: ``(M, n)`` rows known to have an entry into the target (from the model), or None
    into_target: np.ndarray | None = field(default=None, repr=False)
    _evaluations: OrderedDict = field(default_factory=OrderedDict, repr=False)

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
        become read-only) and its costs and measure."""
        n = stacked.shape[1]
        stacked = _Nonnegative.adopt(stacked)
        G1 = np.array(G1, dtype=float, order="C")
        m1 = np.array(m1, dtype=float, order="C")
        for arr in (G1, m1, stacked.data, stacked.indices, stacked.indptr):
            arr.setflags(write=False)
        # P1[a] are views of the stacked arrays: one copy of the nonzeros, not two. The arrays
        # are set after construction because scipy's constructor copies a view of a much
        # larger array (sparse ``prune``).
        views = []
        for a in range(M):
            lo, hi = int(stacked.indptr[a * n]), int(stacked.indptr[(a + 1) * n])
            indptr = stacked.indptr[a * n:(a + 1) * n + 1] - stacked.indptr.dtype.type(lo)
            indptr.setflags(write=False)
            view = sp.csr_matrix((n, n), dtype=float)
            view.indptr, view.indices, view.data = (indptr, stacked.indices[lo:hi],
                                                    stacked.data[lo:hi])
            view.has_sorted_indices = True
            views.append(view)
        if into_target is not None:
            into_target = np.array(into_target, dtype=bool).reshape(M, n)
            into_target.setflags(write=False)
        return cls(tuple(views), G1, m1, stacked, into_target)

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

    @property
    def n(self) -> int:
        """Number of restricted (non-target) boxes."""
        return self.P1[0].shape[0]

    @property
    def M(self) -> int:
        """Number of controls."""
        return len(self.P1)

    def rows(self, u: np.ndarray) -> np.ndarray:
        """Row indices of :attr:`stacked` that make up the closed loop of ``u``."""
        return np.asarray(u, dtype=np.int64) * self.n + np.arange(self.n)

    def closed_loop(self, u: np.ndarray) -> sp.csr_matrix:
        """``P_u``: row j of ``P1[u[j]]`` for every box j (the one place a closed loop is built)."""
        return self.stacked[self.rows(u)]

    def cost(self, u: np.ndarray) -> np.ndarray:
        """``G_u``: ``G1[u[j], j]``."""
        return self.G1[np.asarray(u, dtype=np.int64), np.arange(self.n)]

    def products(self, x: np.ndarray) -> np.ndarray:
        """``(M, n)`` array of ``P^1_a x`` for every control a."""
        return (self.stacked @ x).reshape(self.M, self.n)

    def q_values(self, V: np.ndarray, gamma: float) -> np.ndarray:
        """``(M, n)`` Bellman values ``G^a + gamma P^1_a V``."""
        return self.G1 + gamma * self.products(V)

    def bellman(self, V: np.ndarray, gamma: float) -> tuple[np.ndarray, np.ndarray]:
        """``(u, TV)``: the greedy policy (ties to the smallest index) and ``TV = min_a (G^a +
        gamma P^1_a V)``, one value-iteration sweep. Compiled and parallel over boxes when numba
        is installed (the same floats as :meth:`q_values`, without the ``(M, n)`` array)."""
        return self._min_q(self.G1, V, gamma)

    def min_products(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(u, Tx)``: ``Tx = min_a P^1_a x`` and its first argmin u, the min-operator of the
        spectral iterations (:meth:`bellman` without costs, gamma 1: compiled where it is)."""
        return self._min_q(None, x, 1.0)

    def _min_q(self, G: np.ndarray | None, V: np.ndarray, gamma: float
               ) -> tuple[np.ndarray, np.ndarray]:
        """``(u, min_a G[a] + gamma P^1_a V)`` (``G`` None: no costs), ties to the smallest
        index: where numba is, one compiled parallel pass over :attr:`stacked`'s rows (as one
        "control" of ``M n`` rows: no copy of the nonzeros) gives every Q-value, then the first
        minimizer per box as the compiled sweep takes it; else numpy on the Q-values."""
        from .. import kernels

        if not kernels.numba_available():
            Q = gamma * self.products(V) if G is None else G + gamma * self.products(V)
            u = np.argmin(Q, axis=0).astype(np.int64)
            return u, Q[u, np.arange(self.n)]
        costs = np.zeros((1, self.M * self.n)) if G is None else G.reshape(1, -1)
        fast = kernels.bellman_sweep(self._sweep_arrays, costs, V, gamma)
        assert fast is not None
        Q = fast[0].reshape(self.M, self.n)
        best = np.full(self.n, np.inf)
        u = np.zeros(self.n, dtype=np.int64)
        for a in range(self.M):
            better = Q[a] < best  # strict: the first minimizer, as the compiled sweep
            np.copyto(best, Q[a], where=better)
            np.copyto(u, a, where=better)
        return u, best

    @cached_property
    def _sweep_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The CSR arrays ``(indptr, indices, data)`` of :attr:`stacked` as
        :func:`kernels.bellman_sweep <lmcontrol.kernels.bellman_sweep>` reads them: ``indptr``
        unsigned 64-bit (8 bytes a row; a copy where it is 32-bit), ``indices`` seen as
        unsigned (the same bytes), ``data`` itself."""
        ip = self.stacked.indptr
        unsigned = np.uint32 if self.stacked.indices.dtype == np.int32 else np.uint64
        ptr = ip.view(np.uint64) if ip.dtype == np.int64 else ip.astype(np.uint64)
        ptr.setflags(write=False)
        return ptr, self.stacked.indices.view(unsigned), self.stacked.data

    def reduced_costs(self, V: np.ndarray, gamma: float) -> np.ndarray:
        """``(M, n)`` slacks ``s^a = G^a + gamma P^1_a V - V`` (``>= 0``: V is dual feasible)."""
        return self.q_values(V, gamma) - V[None, :]

    def flow(self, theta: np.ndarray, gamma: float) -> np.ndarray:
        """``(n,)`` ``sum_a (theta^a - gamma P^1_a' theta^a)``: equals m at primal feasibility."""
        theta = np.asarray(theta, dtype=float).reshape(self.M, self.n)
        return theta.sum(axis=0) - gamma * (self.stacked.T @ theta.ravel())

    @cached_property
    def row_deficit(self) -> np.ndarray:
        """``(M, n)``: ``1 - sum_k P^1_a[j, k]``, the mass leaving the chain in one step."""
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
        nnz = np.diff(self.stacked.indptr).reshape(self.M, self.n)
        rounding = 2.0 * (nnz + 1) * np.finfo(float).eps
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
            out = (RestrictedMDP(self.P1, G, m, self.stacked, self.into_target), cG, cm)
            # the same structure: its leaks and graph facts shared, not recomputed
            out[0].__dict__["leaks"] = self.leaks
            out[0].__dict__["_graph_facts"] = self.__dict__.setdefault("_graph_facts", {})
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
        nnz = self.stacked.nnz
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
