"""The discretized controlled Perron-Frobenius data: an immutable :class:`TransferModel`.

Orientation: every matrix here is **row-stochastic, row i = from box i**, as in the paper:
``P[a][i, j]`` is the probability that a point of box D_i lands in box D_j under control u^a.
(GAIO.jl stores the transpose.) The Perron-Frobenius operator acts on measures as ``mu' P``.

A model is frozen: its arrays are read-only and its matrices refuse item assignment, so anything
computed from it (the restricted data, a built LP) can be cached and never goes stale. A changed
model is a new model: ``model.replace(G=2 * model.G)``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from functools import cached_property
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, overload

import numpy as np
import scipy.sparse as sp

from .. import kernels
from ..errors import InputError
from ..io import model_file
from ..io.container import int_scalar, text_array, to_jsonable
from .grid import BoxGrid
from .partition import TREE_PREFIX, Partition, TreePartition, tree_from_json

if TYPE_CHECKING:  # pragma: no cover
    import os

    from .systems.base import ControlledSystem

__all__ = ["TransferModel", "FrozenCSR", "csr_from_arrays", "index_dtype", "ROW_SUM_TOL",
           "INDEX32_MAX"]

#: Rows of P may sum above one by at most this much (rounding of sample fractions).
ROW_SUM_TOL = 1e-9
#: Sizes (columns, entries) up to which the matrices in memory keep 32-bit indices.
INDEX32_MAX = 2**31 - 2
_FROZEN_ATTRS = frozenset({"data", "indices", "indptr", "_shape"})


class FrozenCSR(sp.csr_matrix):
    """A CSR matrix whose arrays are read-only and which refuses item assignment.

    Products, slicing, transposes and conversions work as for any ``csr_matrix`` and return
    ordinary (writable) matrices.
    """

    _frozen = False

    def __setattr__(self, name: str, value: Any) -> None:
        if self._frozen and name in _FROZEN_ATTRS:
            raise _read_only()
        super().__setattr__(name, value)

    def __setitem__(self, key: Any, value: Any) -> None:
        if self._frozen:
            raise _read_only()
        super().__setitem__(key, value)

    def resize(self, *args: Any, **kwargs: Any) -> None:
        if self._frozen:
            raise _read_only()
        super().resize(*args, **kwargs)

    def setdiag(self, *args: Any, **kwargs: Any) -> None:
        if self._frozen:
            raise _read_only()
        super().setdiag(*args, **kwargs)

    def eliminate_zeros(self) -> None:
        if self._frozen:
            raise _read_only()
        super().eliminate_zeros()

    def prune(self) -> None:
        if self._frozen:
            if self.indptr[-1] == self.indices.size == self.data.size:
                return  # nothing to prune: the arrays are exactly the entries
            raise _read_only()  # pragma: no cover - freeze() stores exact arrays
        super().prune()

    def sum_duplicates(self) -> None:
        if self._frozen:
            if self.has_canonical_format:
                return
            raise _read_only()  # pragma: no cover - freeze() canonicalizes
        super().sum_duplicates()

    def sort_indices(self) -> None:
        if self._frozen:
            if self.has_sorted_indices:
                return
            raise _read_only()  # pragma: no cover - freeze() sorts
        super().sort_indices()

    @classmethod
    def freeze(cls, A: sp.csr_matrix) -> FrozenCSR:
        """A frozen copy of a canonical CSR matrix (sorted indices, no duplicates)."""
        out = cls((A.data.copy(), A.indices.copy(), A.indptr.copy()), shape=A.shape)
        out.has_canonical_format = True
        for arr in (out.data, out.indices, out.indptr):
            arr.setflags(write=False)
        object.__setattr__(out, "_frozen", True)
        return out

    @classmethod
    def adopt(cls, data: np.ndarray, indices: np.ndarray, indptr: np.ndarray,
              shape: tuple[int, int]) -> FrozenCSR:
        """A frozen matrix *on* the given canonical CSR arrays, without copying them (they
        become read-only; views of one larger array stay views of it).

        The arrays must already be canonical (sorted indices, no duplicates) with ``indices``
        and ``indptr`` of one integer dtype: the build (:func:`lmcontrol.discretize`) hands
        over the arrays it filled, so the model holds the one copy of its nonzeros.
        """
        out = cls(shape, dtype=float)
        if indices.dtype != indptr.dtype:
            raise InputError("indices/indptr", (indices.dtype, indptr.dtype),
                             "Give index arrays of one dtype.", problem="malformed CSR structure")
        for arr in (data, indices, indptr):
            arr.setflags(write=False)
        out.indptr, out.indices, out.data = indptr, indices, data
        out.has_canonical_format = True
        object.__setattr__(out, "_frozen", True)
        return out

    def __reduce__(self) -> tuple:
        return (_rebuild_frozen, (np.asarray(self.data), np.asarray(self.indices),
                                  np.asarray(self.indptr), self.shape))


def _rebuild_frozen(data: np.ndarray, indices: np.ndarray, indptr: np.ndarray,
                    shape: tuple[int, int]) -> FrozenCSR:
    return FrozenCSR.freeze(sp.csr_matrix((data, indices, indptr), shape=shape))


def _read_only() -> InputError:
    return InputError("model", "an assignment into a TransferModel",
                      "A TransferModel is immutable, so that nothing computed from it can go "
                      "stale; build a changed copy with model.replace(P=..., G=..., ...).",
                      problem="the model is read-only")


def index_dtype(*sizes: int) -> type:
    """The index dtype of a CSR matrix in memory whose column count and entries are ``sizes``:
    ``int32`` while every one is at most :data:`INDEX32_MAX` (4 bytes an entry, not 8), else
    ``int64``; ``indices`` and ``indptr`` share it, as scipy wants. (A model file chooses its
    own, :meth:`TransferModel.to_arrays`.)"""
    return np.int32 if all(int(k) <= INDEX32_MAX for k in sizes) else np.int64


def csr_from_arrays(data: Any, indices: Any, indptr: Any, n: int, name: str) -> sp.csr_matrix:
    """An ``n x n`` CSR matrix from raw arrays, checked before scipy ever reads them.

    The full structure is validated (``indptr`` of length n + 1, starting at 0, nondecreasing,
    ending at ``len(indices) == len(data)``; every column index in ``0..n-1``; integer index
    arrays, real finite data), so malformed arrays (from a crafted file, say) raise
    :class:`~lmcontrol.errors.InputError` instead of reaching compiled code. The result is
    canonical: sorted indices, duplicates summed, explicit zeros removed.
    """
    data = np.asarray(data)
    indices = np.asarray(indices)
    indptr = np.asarray(indptr)
    if data.ndim != 1 or indices.ndim != 1 or indptr.ndim != 1:
        raise InputError(name, (data.shape, indices.shape, indptr.shape),
                         "CSR arrays data, indices and indptr must be 1-d.",
                         problem="malformed CSR structure")
    if not (np.issubdtype(indices.dtype, np.integer) and np.issubdtype(indptr.dtype, np.integer)):
        raise InputError(name, (indices.dtype, indptr.dtype),
                         "CSR index arrays must be integers.", problem="malformed CSR structure")
    if data.dtype == bool or not (np.issubdtype(data.dtype, np.floating)
                                  or np.issubdtype(data.dtype, np.integer)):
        raise InputError(name, data.dtype, "Matrix entries must be real numbers.",
                         problem="malformed CSR structure")
    if indptr.size != n + 1 or indptr[0] != 0 or indptr[-1] != indices.size or (
            indices.size != data.size) or np.any(np.diff(indptr) < 0):
        raise InputError(name, f"indptr of length {indptr.size} ending at "
                         f"{int(indptr[-1]) if indptr.size else None}, {indices.size} indices, "
                         f"{data.size} values",
                         f"A CSR matrix of {n} rows needs indptr of length {n + 1}, starting "
                         "at 0, nondecreasing and ending at len(indices) == len(data).",
                         problem="malformed CSR structure")
    if indices.size and (indices.min() < 0 or indices.max() >= n):
        k = int(np.argmax((indices < 0) | (indices >= n)))
        raise InputError(name, int(indices[k]), f"Column indices must lie in 0..{n - 1}.",
                         problem="column index out of range")
    if not np.all(np.isfinite(data)):
        k = int(np.argmin(np.isfinite(data)))
        raise InputError(name, float(data[k]), "Matrix entries must be finite.",
                         problem="non-finite entry")
    idx = index_dtype(n, indices.size)
    A = sp.csr_matrix((data.astype(float), indices.astype(idx), indptr.astype(idx)),
                      shape=(n, n))
    A.sum_duplicates()
    A.eliminate_zeros()
    return A


def _as_csr(Pa: Any, name: str) -> sp.csr_matrix:
    """Any dense or sparse square matrix as a canonical float CSR (structure validated)."""
    if sp.issparse(Pa):
        if Pa.ndim != 2 or Pa.shape[0] != Pa.shape[1]:
            raise InputError(name, Pa.shape, "Each P[a] must be square (N x N).",
                             problem="matrix is not square")
        A = Pa.tocsr()
        return csr_from_arrays(A.data, A.indices, A.indptr, A.shape[0], name)
    try:
        D = np.asarray(Pa)
    except Exception:
        raise InputError(name, type(Pa).__name__, "Give a dense or scipy.sparse matrix.") from None
    if D.dtype == bool or not (np.issubdtype(D.dtype, np.floating)
                               or np.issubdtype(D.dtype, np.integer)):
        raise InputError(name, D.dtype, "Matrix entries must be real numbers.")
    if D.ndim != 2 or D.shape[0] != D.shape[1]:
        raise InputError(name, D.shape, "Each P[a] must be square (N x N).",
                         problem="matrix is not square")
    A = sp.csr_matrix(D.astype(float))
    A.eliminate_zeros()
    return A


def _check_transition(A: sp.csr_matrix, name: str) -> None:
    """Finite, nonnegative entries and row sums at most ``1 + ROW_SUM_TOL``: in one compiled
    pass where that pays (:func:`lmcontrol.kernels.transition_checks`), else in numpy; the
    same checks and the same errors either way."""
    fast = kernels.transition_checks(A) if A.data.size and A.shape[0] else None
    if fast is not None:
        bad, k, i, top = fast
        finite, low = bad < 0, float(A.data[k])
    else:
        finite = bool(np.all(np.isfinite(A.data)))
        k = int(np.argmin(A.data)) if A.data.size else 0
        low = float(A.data[k]) if A.data.size else 0.0
        rows = np.asarray(A.sum(axis=1)).ravel()
        i = int(np.argmax(rows)) if rows.size else 0
        top = float(rows[i]) if rows.size else 0.0
    if not finite:
        raise InputError(name, "non-finite entries", "Entries must be finite.",
                         problem="non-finite entry")
    if low < 0:
        i = int(np.searchsorted(A.indptr, k, side="right") - 1)
        raise InputError(name, low, f"Transition probabilities must be nonnegative "
                         f"(row {i}, column {int(A.indices[k])}).", problem="negative entry")
    if top > 1 + ROW_SUM_TOL:
        raise InputError(name, top,
                         f"Row {i} sums above one; rows are probabilities from box i "
                         "(row-stochastic, row i = from box i). Transpose a column-stochastic "
                         "matrix, or normalise the rows.", problem="row sum above one")


def _real_array(value: Any, name: str) -> np.ndarray:
    try:
        arr = np.array(value)
    except Exception:
        raise InputError(name, type(value).__name__, "Give an array of numbers.") from None
    if arr.dtype == bool or arr.dtype == object or not (
            np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise InputError(name, arr.dtype, "Give an array of real numbers.",
                         problem="not an array of numbers")
    return arr.astype(float)


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(arr)
    if arr.base is not None or arr.flags.writeable:
        arr = arr.copy()
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False, init=False)
class TransferModel:
    """The discretized controlled Perron-Frobenius data of the paper's section 4.

    Attributes
    ----------
    P
        Tuple of M CSR matrices of shape (N, N): ``P[a] = sum_l v^l P_{a,l}``, the paper's
        P_{T_a}. Row-stochastic (rows may sum below one where mass exits the domain).
    G
        ``(M, N)`` expected stage cost: ``G[a, i]`` is the paper's G^a on box D_i.
    target
        Sorted box indices of the attractor set D_N (removed in the restricted problem).
    m
        ``(N,)`` positive box measure (the paper's m; Lebesgue by default).
    controls
        ``(M, d)`` control values u^a.
    grid
        The :class:`~lmcontrol.model.grid.BoxGrid` the model was built on where its boxes are a
        uniform grid; None for a tree of boxes and for user data.
    params
        How the model was built (system, boxes, samples, seed, ...): plain JSON data, saved
        with the model.
    P_noise
        Optional ``P_noise[a][l]``, the per-noise-value matrices P_{a,l}.
    build_seconds
        Wall time of the build (not saved: a saved file is a pure function of the model).
    system
        The system the model was discretized from (not saved; None for user data or a loaded
        model). :func:`lmcontrol.controller` uses it for the local LQR law.
    partition
        The boxes D_1, ..., D_N (a :class:`~lmcontrol.model.partition.Partition`: ``index``,
        ``centers``, ``volumes``, ``bounds``): the :class:`~lmcontrol.model.grid.BoxGrid` of a
        uniform model (the same object as ``grid``), the
        :class:`~lmcontrol.model.partition.TreePartition` of an adaptive one (``grid`` is then
        None), None for user data. The constructor takes either ``grid`` or ``partition`` (or
        both, naming the same grid) and decides the other; saved with the model.
    """

    # the constructor takes lists, dense or sparse matrices and None defaults; the fields hold
    # the validated, read-only values (m and controls are never None)
    P: tuple[sp.csr_matrix, ...]
    G: np.ndarray
    target: np.ndarray
    m: np.ndarray
    controls: np.ndarray
    grid: BoxGrid | None
    params: Mapping[str, Any]
    P_noise: tuple[tuple[sp.csr_matrix, ...], ...] | None
    build_seconds: float | None = field(compare=False)
    system: ControlledSystem | None = field(compare=False, repr=False)
    partition: BoxGrid | TreePartition | None = None

    # ------------------------------------------------------------------ validation
    def __init__(
        self,
        P: Sequence[Any] | np.ndarray | sp.spmatrix,
        G: np.ndarray | Sequence[float] | Sequence[Sequence[float]],
        target: np.ndarray | Sequence[int] | Sequence[bool],
        m: np.ndarray | Sequence[float] | None,
        controls: np.ndarray | Sequence[float] | Sequence[Sequence[float]] | None,
        grid: BoxGrid | None = None,
        params: Mapping[str, Any] | None = None,
        P_noise: Sequence[Sequence[Any]] | None = None,
        build_seconds: float | None = None,
        system: ControlledSystem | None = None,
        *,
        partition: Partition | None = None,
    ) -> None:
        if params is None:
            params = {}
        if sp.issparse(P) or (isinstance(P, np.ndarray) and P.ndim == 2):
            P = [P]
        if isinstance(P, str | bytes) or not isinstance(P, Sequence) or len(P) == 0:
            raise InputError("P", type(P).__name__,
                             "Give a non-empty list of M square matrices, one per control.",
                             problem="empty control set")
        mats: list[sp.csr_matrix] = []
        for a, Pa in enumerate(P):
            A = Pa if isinstance(Pa, FrozenCSR) and Pa._frozen else _as_csr(Pa, f"P[{a}]")
            if mats and A.shape != mats[0].shape:
                raise InputError(f"P[{a}]", A.shape,
                                 f"All P[a] must have the shape of P[0], {mats[0].shape}.",
                                 problem="mismatched shapes")
            _check_transition(A, f"P[{a}]")
            mats.append(A if isinstance(A, FrozenCSR) and A._frozen else FrozenCSR.freeze(A))
        M, N = len(mats), mats[0].shape[0]
        if N < 2:
            raise InputError("P", f"{N} x {N}", "Give at least two boxes (a target and one "
                             "box to stabilize).", problem="too few boxes")
        G = _real_array(G, "G")
        if G.ndim == 1 and M == 1:
            G = G[None, :]
        if G.shape != (M, N):
            raise InputError("G", G.shape, f"G must have shape (M, N) = ({M}, {N}).",
                             problem="mismatched shapes")
        if not np.all(np.isfinite(G)):
            a, i = (int(v[0]) for v in np.nonzero(~np.isfinite(G)))
            raise InputError("G", float(G[a, i]),
                             f"Costs must be finite; control {a}, box {i} is not.",
                             problem="non-finite cost")
        if G.min() < 0:
            a, i = (int(v) for v in np.unravel_index(int(np.argmin(G)), G.shape))
            raise InputError("G", float(G[a, i]),
                             f"Stage costs must be nonnegative (control {a}, box {i}); "
                             "shift the cost by a constant.", problem="negative cost")
        target = self._check_target(target, N)
        if m is None:
            m = np.ones(N)
        else:
            m = _real_array(m, "m").ravel()
        if m.shape != (N,):
            raise InputError("m", m.shape, f"m must have one entry per box, shape ({N},).",
                             problem="mismatched shapes")
        if not np.all(np.isfinite(m)) or m.min() <= 0:
            raise InputError("m", float(np.min(m)),
                             "The box measure m must be finite and positive.")
        if controls is None:
            controls = np.arange(M, dtype=float)[:, None]
        else:
            controls = _real_array(controls, "controls")
            if controls.ndim == 1:
                controls = controls[:, None]
        if controls.ndim != 2 or controls.shape[0] != M or not np.all(np.isfinite(controls)):
            raise InputError("controls", controls.shape,
                             f"Give one finite control value per matrix: {M} rows.",
                             problem="mismatched shapes")
        boxes = _check_boxes(grid, partition, N)
        if not isinstance(params, Mapping):
            raise InputError("params", type(params).__name__, "Give a dict or None.")
        frozen_noise = None
        if P_noise is not None:
            frozen_noise = tuple(
                tuple(FrozenCSR.freeze(_as_csr(Pal, f"P_noise[{a}][{l}]"))
                      for l, Pal in enumerate(row))
                for a, row in enumerate(P_noise))
            if len(frozen_noise) != M or len({len(r) for r in frozen_noise}) != 1 or any(
                    Pal.shape != (N, N) for r in frozen_noise for Pal in r):
                raise InputError("P_noise", len(frozen_noise),
                                 f"Give M = {M} rows of L matrices of shape ({N}, {N}).")
        object.__setattr__(self, "P", tuple(mats))
        object.__setattr__(self, "G", _frozen(G))
        object.__setattr__(self, "target", _frozen(target))
        object.__setattr__(self, "m", _frozen(m))
        object.__setattr__(self, "controls", _frozen(controls))
        object.__setattr__(self, "grid", boxes if isinstance(boxes, BoxGrid) else None)
        object.__setattr__(self, "partition", boxes)
        object.__setattr__(self, "params", MappingProxyType(to_jsonable(dict(params))))
        object.__setattr__(self, "P_noise", frozen_noise)
        object.__setattr__(self, "build_seconds", build_seconds)
        object.__setattr__(self, "system", system)

    @staticmethod
    def _check_target(value: Any, N: int) -> np.ndarray:
        if value is None:
            raise InputError("target", None, "Give the target (attractor) box indices, or a "
                             f"boolean mask of length {N}.")
        try:
            target = np.asarray(value)
        except Exception:
            raise InputError("target", type(value).__name__, "Give box indices.") from None
        if target.dtype == bool:
            if target.shape != (N,):
                raise InputError("target", target.shape, f"A boolean mask needs shape ({N},).")
            target = np.nonzero(target)[0]
        elif not np.issubdtype(target.dtype, np.integer):
            if target.size == 0:
                target = target.astype(np.int64)
            else:
                raise InputError("target", value, f"Give integer box indices in 0..{N - 1} (or "
                                 f"a boolean mask of length {N}).", problem="not integers")
        target = np.unique(target.astype(np.int64).ravel())
        if target.size == 0:
            raise InputError("target", "[]", "Give at least one target (attractor) box.",
                             problem="empty target")
        if target[0] < 0 or target[-1] >= N:
            raise InputError("target", (int(target[0]), int(target[-1])),
                             f"Target boxes must be indices in 0..{N - 1}.")
        if target.size == N:
            raise InputError("target", f"all {N} boxes",
                             "The target may not cover the whole domain; nothing would be left "
                             "to stabilize.", problem="target covers the whole domain")
        return target

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_matrices(
        cls,
        P: Sequence[Any],
        G: np.ndarray | Sequence[float] | Sequence[Sequence[float]],
        target: Sequence[int] | np.ndarray,
        m: np.ndarray | Sequence[float] | None = None,
        controls: np.ndarray | Sequence[float] | Sequence[Sequence[float]] | None = None,
    ) -> TransferModel:
        """Build a model from your own Markov data (row-stochastic, row i = from box i).

        Parameters
        ----------
        P
            M matrices (dense or sparse), each N x N, nonnegative, rows summing to at most one.
        G
            ``(M, N)`` nonnegative costs.
        target
            Target box indices (or a boolean mask of length N).
        m
            Box measure; default all ones.
        controls
            Control values; default ``0..M-1``.
        """
        if isinstance(P, str | bytes) or not isinstance(P, Sequence | np.ndarray):
            if not sp.issparse(P):
                raise InputError("P", type(P).__name__, "Give a list of M square matrices.")
        mats = [P] if sp.issparse(P) or (isinstance(P, np.ndarray) and P.ndim == 2) else list(P)
        return cls(tuple(mats), G, target, m, controls, params={"source": "from_matrices"})

    def replace(self, **changes: Any) -> TransferModel:
        """A new, validated model with some fields changed (the model itself never changes)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            name = sorted(unknown)[0]
            raise InputError(name, changes[name], "Change one of the fields P, G, target, m, "
                             "controls, grid, partition, params, P_noise.",
                             problem="unknown field")
        if "P" in changes and "P_noise" not in changes:
            changes["P_noise"] = None  # the per-noise matrices no longer add up to P
        if ("grid" in changes) != ("partition" in changes):  # the one given decides both
            changes.setdefault("grid", None)
            changes.setdefault("partition", None)
        return replace(self, **changes)

    # ------------------------------------------------------------------ derived data
    @property
    def n_boxes(self) -> int:
        """N, the number of boxes."""
        return self.P[0].shape[0]

    @property
    def n_controls(self) -> int:
        """M, the number of controls."""
        return len(self.P)

    @cached_property
    def nontarget(self) -> np.ndarray:
        """Sorted indices of the boxes outside the target (the rows of the restricted P^1)."""
        mask = np.ones(self.n_boxes, dtype=bool)
        mask[self.target] = False
        return _frozen(np.nonzero(mask)[0])

    @overload
    def expand(self, values: np.ndarray, fill: float = ...) -> np.ndarray: ...
    @overload
    def expand(self, values: None, fill: float = ...) -> None: ...
    def expand(self, values: np.ndarray | None, fill: float = 0.0) -> np.ndarray | None:
        """Values on the non-target boxes (last axis, order of :attr:`nontarget`) on all N boxes.

        Target boxes get ``fill``; None stays None. Works for ``(n,)`` and ``(M, n)`` arrays.
        """
        if values is None:
            return None
        values = np.asarray(values)
        out = np.full((*values.shape[:-1], self.n_boxes), fill, dtype=values.dtype)
        out[..., self.nontarget] = values
        return out

    @cached_property
    def digest(self) -> str:
        """SHA-256 of the model's content (what :meth:`save` writes), for caching and diffs."""
        return model_file.digest(self.to_arrays())

    def __repr__(self) -> str:
        nnz = sum(Pa.nnz for Pa in self.P)
        boxes = self.partition
        shape = ("x".join(map(str, boxes.shape)) if isinstance(boxes, BoxGrid) else
                 "tree over " + "x".join(map(str, boxes.base.shape)) if boxes is not None
                 else "user data")
        return (f"TransferModel(N={self.n_boxes} boxes [{shape}], M={self.n_controls} controls, "
                f"target={self.target.size} boxes, nnz(P)={nnz})")

    # ------------------------------------------------------------------ persistence
    def to_arrays(self) -> dict[str, np.ndarray]:
        """The model as named arrays, as a model file stores them (read back by
        :meth:`from_arrays`): ``N``, ``M``, ``G``, ``target``, ``m``, ``controls``, ``params``
        (JSON, sorted keys), the CSR arrays ``P{a}_data``, ``_indices``, ``_indptr`` of each
        ``P[a]`` (and ``L`` and ``Pn{a}_{l}_*`` for ``P_noise``) and the partition's entries:
        ``grid_*`` for a grid, ``tree1_*`` for a tree (:meth:`TreePartition.to_arrays`).
        The file's own entries (format, version, checksum) are :mod:`lmcontrol.io.model_file`'s.
        """
        N, M = self.n_boxes, self.n_controls
        idx = _index_dtype(max(N, max(Pa.nnz for Pa in self.P) + 1))
        out: dict[str, np.ndarray] = {
            "N": np.asarray(N, dtype=np.int64),
            "M": np.asarray(M, dtype=np.int64),
            "G": np.asarray(self.G, dtype=float),
            "target": np.asarray(self.target, dtype=np.int64),
            "m": np.asarray(self.m, dtype=float),
            "controls": np.asarray(self.controls, dtype=float),
            "params": text_array(json.dumps(dict(self.params), sort_keys=True,
                                            separators=(",", ":"))),
        }

        def put(key: str, A: Any) -> None:
            out[f"{key}_data"] = np.asarray(A.data, dtype=float)
            out[f"{key}_indices"] = np.asarray(A.indices, dtype=idx)
            out[f"{key}_indptr"] = np.asarray(A.indptr, dtype=idx)

        for a, Pa in enumerate(self.P):
            put(f"P{a}", Pa)
        if self.P_noise is not None:
            out["L"] = np.asarray(len(self.P_noise[0]), dtype=np.int64)
            for a, row in enumerate(self.P_noise):
                for l, Pal in enumerate(row):
                    put(f"Pn{a}_{l}", Pal)
        if self.partition is not None:
            out.update(self.partition.to_arrays())
        return out

    @classmethod
    def from_arrays(cls, d: Mapping[str, np.ndarray]) -> TransferModel:
        """The model of the arrays :meth:`to_arrays` gives, trusting none of them: each matrix
        is checked by :func:`csr_from_arrays` before scipy reads it, the grid by
        :class:`~lmcontrol.model.grid.BoxGrid`, a tree by
        :meth:`TreePartition.from_arrays <lmcontrol.model.partition.TreePartition.from_arrays>`
        and the whole by the constructor.

        The arrays of a version-2 model file kept a tree in ``params["partition"]["tree"]``
        (:func:`~lmcontrol.model.partition.tree_to_json`); it is read from there into
        :attr:`partition` and dropped from ``params``, so such a file reads to the model that a
        build today makes (and saves as version 3).

        The matrices are read control by control (``P{a}``, then its ``Pn{a}_{l}``), so a
        mapping that loads one control's arrays at a time (a chunked model's) holds no more.

        Raises
        ------
        InputError
            For an array that cannot be part of a model; ``KeyError`` for a missing one.
        """
        N, M = int_scalar(d, "N"), int_scalar(d, "M")
        if N < 2 or M < 1 or M > 1_000_000:
            raise InputError("N/M", (N, M), "expected N >= 2 boxes and M >= 1 controls")
        L = None
        if "L" in d:
            L = int_scalar(d, "L")
            if L < 1:
                raise InputError("L", L, "expected L >= 1 noise values")

        def mat(key: str) -> FrozenCSR:  # csr_from_arrays made new canonical arrays: kept
            A = csr_from_arrays(d[f"{key}_data"], d[f"{key}_indices"], d[f"{key}_indptr"], N,
                                key)
            return FrozenCSR.adopt(A.data, A.indices, A.indptr, A.shape)

        P, P_noise = [], []
        for a in range(M):
            P.append(mat(f"P{a}"))
            if L is not None:
                P_noise.append(tuple(mat(f"Pn{a}_{l}") for l in range(L)))
        boxes, params = _boxes_from_arrays(d, _params_from_arrays(d))
        return cls(tuple(P), d["G"], d["target"], d["m"], d["controls"], None, params,
                   None if L is None else tuple(P_noise), partition=boxes)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the model to ``path`` (a ``.npz`` file) atomically, with a checksum.

        The bytes written are a pure function of the model (no times, fixed zip metadata), so
        two saves of the same model are identical. See :mod:`lmcontrol.io.model_file`.
        """
        return model_file.write(path, self.to_arrays())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TransferModel:
        """Read a model written by :meth:`save`; refuse a truncated, corrupted or crafted file
        (:class:`~lmcontrol.errors.ModelFileError`)."""
        return model_file.read(path, cls.from_arrays)


def _index_dtype(n: int) -> type:
    return np.int32 if n < 2**31 - 1 else np.int64


def _check_boxes(grid: object, partition: object, N: int) -> BoxGrid | TreePartition | None:
    """The model's boxes from the constructor's ``grid`` and ``partition``: either one, or both
    naming the same grid; a grid or a tree of ``N`` boxes (the kinds a model file holds)."""
    if grid is not None and not isinstance(grid, BoxGrid):
        raise InputError("grid", type(grid).__name__, "Pass a BoxGrid or None (a tree of boxes "
                         "goes to partition=).")
    if partition is not None and not isinstance(partition, BoxGrid | TreePartition):
        raise InputError("partition", type(partition).__name__,
                         "Pass a BoxGrid, a TreePartition or None.")
    if grid is not None and partition is not None and partition != grid:
        raise InputError("partition", partition, "Give grid= or partition=, or both naming the "
                         "same grid.", problem="two different partitions")
    boxes = partition if partition is not None else grid
    if boxes is not None and boxes.n_boxes != N:
        name = "grid" if partition is None else "partition"
        raise InputError(name, boxes.n_boxes, f"The {name} must have N = {N} boxes.")
    return boxes


def _boxes_from_arrays(d: Mapping[str, np.ndarray], params: dict[str, Any]
                       ) -> tuple[BoxGrid | TreePartition | None, dict[str, Any]]:
    """The stored boxes (the ``grid_*`` or the tree's entries, or a version-2 file's tree in
    ``params``) and the params without that tree; more than one of them is refused."""
    grid = _grid_from_arrays(d)
    tree_keys = [k for k in d if k.startswith(TREE_PREFIX)]
    tree = TreePartition.from_arrays({k: d[k] for k in tree_keys}) if tree_keys else None
    entry = params.get("partition")
    if isinstance(entry, Mapping) and "tree" in entry:  # a version-2 file's tree
        if grid is not None or tree is not None:
            raise InputError("params['partition']['tree']", "a second partition",
                             "expected one partition: the grid or the tree entries")
        tree = tree_from_json(entry["tree"])
        params = {**params, "partition": {k: v for k, v in entry.items() if k != "tree"}}
    if grid is not None and tree is not None:
        raise InputError(TREE_PREFIX + "*", "a tree beside grid_* entries",
                         "expected one partition: the grid or the tree entries")
    return (grid if tree is None else tree), params


def _grid_from_arrays(d: Mapping[str, np.ndarray]) -> BoxGrid | None:
    """The stored grid (checked by :class:`BoxGrid`), or None; the reader of the ``grid_*``
    entries :meth:`TransferModel.to_arrays` writes."""
    if "grid_lower" not in d:
        return None
    shape = d["grid_shape"]
    if shape.ndim != 1 or not np.issubdtype(shape.dtype, np.integer):
        raise InputError("grid_shape", shape, "expected integer box counts")
    labels = json.loads(bytes(d["grid_labels"]).decode()) if "grid_labels" in d else {}
    if d["grid_periodic"].dtype != bool:
        raise InputError("grid_periodic", d["grid_periodic"].dtype, "expected booleans")
    return BoxGrid(d["grid_lower"], d["grid_upper"], tuple(int(s) for s in shape),
                   d["grid_periodic"], labels.get("names"), labels.get("units"))


def _params_from_arrays(d: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The stored build parameters (a JSON object)."""
    params = json.loads(bytes(d["params"]).decode())
    if not isinstance(params, dict):
        raise InputError("params", type(params).__name__, "expected a JSON object")
    return params
