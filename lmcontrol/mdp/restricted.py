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
from ..model.transfer import ROW_SUM_TOL, TransferModel, csr_from_arrays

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
        rows = [Pa[keep] for Pa in model.P]
        P1 = tuple(R[:, keep].tocsr() for R in rows)
        # structural: a row leaks when it has a positive entry in a target column (however
        # small), or loses mass out of the domain beyond the rounding of its row sum
        into_target = np.stack([np.asarray((R[:, np.asarray(model.target)] > 0).sum(axis=1))
                                .ravel() > 0 for R in rows])
        mdp = RestrictedMDP._trusted(P1, np.asarray(model.G)[:, keep], np.asarray(model.m)[keep],
                                     into_target)
        _CACHE[model] = mdp
    return mdp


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
        M = len(P1)
        n = P1[0].shape[0]
        stacked = sp.vstack(tuple(P1), format="csr")
        stacked.sort_indices()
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
            indptr = stacked.indptr[a * n:(a + 1) * n + 1] - lo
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
        return self._min_q(self._no_costs, x, 1.0)

    @cached_property
    def _no_costs(self) -> np.ndarray:
        return np.zeros((self.M, self.n))

    def _min_q(self, G: np.ndarray, V: np.ndarray, gamma: float
               ) -> tuple[np.ndarray, np.ndarray]:
        from .. import kernels

        fast = (kernels.bellman_sweep(self.box_major, G, V, gamma)
                if kernels.numba_available() else None)
        if fast is not None:
            TV, u = fast
            return u, TV
        Q = G + gamma * self.products(V)
        u = np.argmin(Q, axis=0).astype(np.int64)
        return u, Q[u, np.arange(self.n)]

    def reduced_costs(self, V: np.ndarray, gamma: float) -> np.ndarray:
        """``(M, n)`` slacks ``s^a = G^a + gamma P^1_a V - V`` (``>= 0``: V is dual feasible)."""
        return self.q_values(V, gamma) - V[None, :]

    def flow(self, theta: np.ndarray, gamma: float) -> np.ndarray:
        """``(n,)`` ``sum_a (theta^a - gamma P^1_a' theta^a)``: equals m at primal feasibility."""
        theta = np.asarray(theta, dtype=float).reshape(self.M, self.n)
        return theta.sum(axis=0) - gamma * (self.stacked.T @ theta.ravel())

    @cached_property
    def box_major(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """CSR arrays ``(indptr, indices, data)`` of the ``(n M, n)`` matrix whose row ``j M +
        a`` is row j of ``P1[a]`` (a box's M rows adjacent in memory), with unsigned indices:
        the layout of the compiled Bellman sweep (built on first use)."""
        perm = (np.arange(self.M)[None, :] * self.n + np.arange(self.n)[:, None]).ravel()
        out = self.stacked[perm]
        arrays = (out.indptr.astype(np.uint64), out.indices.astype(np.uint32 if self.n < 2**32
                                                                     else np.uint64),
                  out.data)
        for arr in arrays:
            arr.setflags(write=False)
        return arrays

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
