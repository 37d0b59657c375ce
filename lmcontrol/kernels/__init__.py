"""Compiled kernels: the Ulam build, the closed-loop step and the Bellman sweep at native speed.

The one leaf of compiled code (numba), shared by :mod:`lmcontrol.model` (the Ulam build, the
box index, the RK4 flow, a tree's descent, a refined model's merged rows, a model's checks),
:mod:`lmcontrol.mdp` (the restricted chain's rows, its twins, the Bellman sweep and the
min-operator of the spectral iterations) and :mod:`lmcontrol.simulate` (the closed-loop
step); it imports nothing of lmcontrol but its own modules.

A system whose map is the RK4 flow of a vector field (:class:`~lmcontrol.model.systems.RK4Flow`,
e.g. ``ControlledSystem.from_vector_field``) runs through compiled kernels: one point kernel
per field (the flow of every point; the Ulam build and the simulation share it), then the
field-free box index and per-box assembly of the sparse rows, with memory proportional to a
range of boxes plus the nonzeros. Without numba, or for a system with its own ``step``,
everything runs through the pure-numpy path, which is also the reference the compiled path is
tested against.

The vector field is written once, in *coordinate-major* style, and serves both paths::

    from lmcontrol.kernels import sincos

    def field(x, u, xi, out):         # x[k]: coordinate k; u[k], xi[k] likewise
        s, c = sincos(x[0])
        out[0] = x[1]
        out[1] = -s - 0.1 * x[1] + c * u[0] + xi[0]

numpy calls it on ``(q, n)`` arrays (``x[0]`` is the vector of all first coordinates), the
compiled kernel on ``(q, B)`` blocks of points. Use numpy functions (``np.sin``,
``np.exp``, ...) and arithmetic only; write into ``out[k]``, never into x, u or xi.

Floating point: the compiled path performs numpy's operations in numpy's order (no fast-math,
no FMA contraction), so a field of arithmetic and numpy functions gives **bit-identical**
images. The one exception is :func:`sincos`: numpy's ``np.sin``/``np.cos`` in numpy, a
vectorizable polynomial in compiled code (it is what makes the pendulum fast), within 2 ulp of
the C library away from the zeros of sin and cos and within 2^-52 of it everywhere (tests).
Its images differ from numpy's by a few ulp, so a sample whose image lies within ~1e-14 of a
box face may land in the neighbouring box: the build's tests bound the number of such samples
(:data:`BOX_CHANGE_BOUND`) and the paper's models show none.

Threads: every kernel is compiled serially and without the GIL, and runs on disjoint spans of
rows in a pool of ``NUMBA_NUM_THREADS`` threads (numba's setting, default all cores): the
same bits as one call on all rows, at half the compilation of numba's ``parallel=True``.
Unless ``OMP_WAIT_POLICY`` is set, lmcontrol sets it to ``PASSIVE`` before importing numba
(should numba start OpenMP threads of its own, waiting ones sleep instead of spinning).

Compilation: each kernel is compiled on its first use, for one type per argument (inputs are
passed read-only and C-contiguous, :func:`_ro`), and cached on disk by numba (next to this
module, or under ``NUMBA_CACHE_DIR``), under names that carry a digest of the vector field
(:func:`field_digest`). The first compilation in a process prints :data:`COMPILE_NOTICE`
once on stderr (not a load from the cache; silenced by ``quiet``), progress bars leave
compilation out of their estimates (:mod:`lmcontrol.progress`), :data:`COMPILATIONS` lists
what was compiled, and :func:`warmup` (``lmcontrol warmup``) compiles the default job's
kernels ahead.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import sys
import threading
import time
from collections.abc import Callable, Sequence
from importlib.util import find_spec
from types import SimpleNamespace
from typing import Any

import numpy as np

from .elementary import sincos

__all__ = [
    "NUMBA_AVAILABLE",
    "BOX_CHANGE_BOUND",
    "sincos",
    "compiled_field",
    "field_digest",
    "image_boxes",
    "flow_points",
    "assemble",
    "merge_rows",
    "chain_counts",
    "chain_rows",
    "transition_checks",
    "box_twins",
    "dominated_twins",
    "box_index",
    "settle",
    "bellman_sweep",
    "add_transposed",
    "products_sweep",
    "numba_available",
    "COMPILED_INDEX_MIN",
    "warmup",
    "warmup_field",
    "WARMUP_FIELDS",
    "COMPILE_NOTICE",
    "COMPILATIONS",
]

#: Whether numba can be imported (checked without importing it; tests monkeypatch this flag).
NUMBA_AVAILABLE = find_spec("numba") is not None

#: Stated bound on the fraction of sample points whose image lands in another box on the
#: compiled path than on the numpy path (only fields using :func:`sincos` can differ at all).
BOX_CHANGE_BOUND = 1e-5

#: Points integrated together in one block of the compiled kernels.
BLOCK_POINTS = 1024

#: :meth:`BoxGrid.index` uses the compiled kernel from this many points on (and only once
#: numba has been imported for another kernel: a small query never pays numba's import).
COMPILED_INDEX_MIN = 4096


def _ro(a: Any, dtype: Any = float) -> np.ndarray:
    """``a`` as a read-only C-contiguous array of ``dtype`` (a view where it already is one):
    every input array of a kernel is passed this way, so each kernel compiles one
    specialization per dtype whatever its caller holds (writable or not, any layout)."""
    a = np.ascontiguousarray(a, dtype=dtype)
    if a.flags.writeable:
        a = a.view()
        a.setflags(write=False)
    return a


def numba_available() -> bool:
    """Whether the compiled path can be used (:data:`NUMBA_AVAILABLE`, read at call time)."""
    return bool(NUMBA_AVAILABLE)


_LOCK = threading.RLock()
_FIELDS: dict[int, tuple[Any, Any]] = {}
_KERNELS: dict[tuple[str, tuple[int, int, int] | None], tuple[Any, Any]] = {}
_NO_POINTS: set[tuple[str, tuple[int, int, int]]] = set()


def _numba() -> Any:
    """The compiled module, imported on first use. Before that first import (and so before
    numba starts its threads), waiting OpenMP threads are asked to sleep instead of spinning:
    on a machine shared with other work spinning threads steal the cores the kernels need
    (``benchmarks/README.md``). Read by libgomp when numba first starts its threads; a value
    the user set is kept."""
    if "lmcontrol.kernels._compiled" not in sys.modules:
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from . import _compiled

    if _WATCH[0] is None:
        with _LOCK:
            if _WATCH[0] is None:
                _WATCH[0] = _compiled.CompileWatch(_compiling, _compiled_for)
    return _compiled


#: The notice printed (once per process, on stderr) when a kernel starts compiling, that is when
#: numba finds it neither in memory nor in its disk cache.
COMPILE_NOTICE = ("lmcontrol: compiling numerical kernels (first run only, under a minute; "
                  "`lmcontrol warmup` does it ahead) ...")

_WATCH: list[Any] = [None]
#: ``(kernel, signature, seconds, cpu_seconds)`` of every compilation of a kernel of lmcontrol
#: in this process, in the order they ended (nested ones too: a kernel's time includes the
#: functions compiled within it); loads from numba's disk cache are not compilations.
COMPILATIONS: list[tuple[str, str, float, float]] = []


def _compiling() -> None:
    """A kernel of lmcontrol starts compiling (not loading from the cache): the notice."""
    from ..progress import notice

    notice("lmcontrol.kernels.compiling", COMPILE_NOTICE)


def _compiled_for(name: str, signature: str, seconds: float, cpu: float,
                  outermost: bool) -> None:
    """A compilation ended: logged, and counted by the progress bars where outermost."""
    from ..progress import add_compile_seconds

    with _LOCK:
        COMPILATIONS.append((name, signature, seconds, cpu))
    if outermost:
        add_compile_seconds(seconds)


def field_digest(field: Callable[..., Any]) -> str:
    """A short digest of a vector field: its code, and the globals and closure it reads.

    It names the field's compiled kernels in numba's on-disk cache, so an edited field (or an
    edited constant or helper function it uses) gets new kernels: numba's cache does not notice
    edits of a called function on its own.
    """
    h = hashlib.sha256()
    _digest_into(h, field, set())
    return h.hexdigest()[:16]


def _digest_into(h: Any, obj: Any, seen: set[int]) -> None:
    py = getattr(obj, "py_func", obj)
    if id(py) in seen:
        return
    seen.add(id(py))
    h.update(f"{getattr(py, '__module__', '')}.{getattr(py, '__qualname__', '')}".encode())
    code = getattr(py, "__code__", None)
    if code is None:
        h.update(repr(py).encode())
        return
    glb = getattr(py, "__globals__", {})

    def walk(c: Any) -> None:
        h.update(c.co_code)
        h.update(repr(c.co_names).encode())
        for k in c.co_consts:
            if hasattr(k, "co_code"):
                walk(k)
            else:
                h.update(repr(k).encode())
        for name in c.co_names:
            if name not in glb:
                continue
            v = glb[name]
            if isinstance(v, bool | int | float | complex | str | bytes | tuple):
                h.update(f"{name}={v!r}".encode())
            elif isinstance(v, np.ndarray):
                h.update(name.encode())
                h.update(v.tobytes())
            elif callable(v) and hasattr(getattr(v, "py_func", v), "__code__"):
                _digest_into(h, v, seen)

    walk(code)
    for cell in getattr(py, "__closure__", None) or ():
        try:
            h.update(pickle.dumps(cell.cell_contents))
        except Exception:
            h.update(repr(cell.cell_contents).encode())


def compiled_field(field: Callable[..., Any]) -> Any:
    """The numba dispatcher of a vector field (compiled with numpy's error model; an existing
    dispatcher is used as it is). Cached per field object."""
    with _LOCK:
        hit = _FIELDS.get(id(field))
        if hit is not None and hit[0] is field:
            return hit[1]
        nk = _numba()
        import numba as nb
        from numba.core.registry import CPUDispatcher

        if isinstance(field, CPUDispatcher):
            disp = field
        else:
            disp = nb.njit(**nk.FIELD_OPTIONS)(field)
        _FIELDS[id(field)] = (field, disp)
        return disp


def _kernels(field: Callable[..., Any], dims: tuple[int, int, int] | None
             ) -> tuple[Any, Any]:
    """The compiled ``(flow, flow_points)`` of a field: with the point flow for
    ``dims = (q, d, p)``, on the array flow alone for ``dims=None`` (and wherever the field
    proved not to compile for scalars)."""
    key = field_digest(field)
    with _LOCK:
        if dims is not None and (key, dims) in _NO_POINTS:
            dims = None
        hit = _KERNELS.get((key, dims))
        if hit is None:
            hit = _numba().flow_kernels(compiled_field(field), key, dims)
            _KERNELS[(key, dims)] = hit
        return hit


_POOL: list[Any] = [None]
# a forked child has none of its parent's threads: it starts a pool of its own
os.register_at_fork(after_in_child=lambda: _POOL.__setitem__(0, None))
#: The least rows a thread gets: points of the box index and the wrap, boxes of the assembly
#: and the Bellman sweep (fewer are not worth a thread).
_SPAN_POINTS = 4096
_SPAN_BOXES = 64
#: The least stored entries a thread's span of a sweep reads (:func:`bellman_sweep`,
#: :func:`products_sweep`): a span is a few microseconds of work per thousand entries, and a
#: hand-off to the pool costs tens of microseconds (benchmarks/bench_sweeps.py).
SPAN_ENTRIES = 1 << 16
#: Spans of rows per thread of the pool (a few: a thread slowed down by other work hands the
#: rest to the others).
_SPANS_PER_THREAD = 4


def _threads() -> int:
    """Threads the kernels run on: numba's ``NUMBA_NUM_THREADS`` (default: every core)."""
    from numba.core import config

    return max(1, int(getattr(config, "NUMBA_NUM_THREADS", 1)))  # set at run time: no stub


def _rows_in_threads(kernel: Any, rows: Callable[[int, int], tuple[Any, ...]], n: int,
                     step: int) -> list[Any]:
    """``kernel(*rows(r0, r1))`` over ``0..n-1`` cut into spans of a multiple of ``step`` rows
    (:data:`_SPANS_PER_THREAD` per thread, or fewer where ``step`` is large), run at once by a
    pool of threads (the kernels release the GIL; a thread that finishes early takes the next
    span, so one slowed down by other work on the machine delays no one). The kernel is
    compiled first, here; the spans are disjoint, so the result is that of one call on all
    rows, bit for bit. Returns what each span's call returned, in order."""
    if n <= 0:
        return []
    _numba().ensure_compiled(kernel, rows(0, n))
    threads = _threads()
    share = -(n // -(threads * _SPANS_PER_THREAD))  # ceil(n / spans)
    per = -(share // -step) * step  # rounded up to a multiple of step
    spans = [(r, min(r + per, n)) for r in range(0, n, per)]
    if len(spans) <= 1 or threads == 1:
        return [kernel(*rows(0, n))]
    return list(_pool(threads).map(lambda span: kernel(*rows(*span)), spans))


def _pool(threads: int) -> Any:
    """The kernels' thread pool (made on first use, again after a fork)."""
    with _LOCK:
        if _POOL[0] is None:
            from concurrent.futures import ThreadPoolExecutor

            _POOL[0] = ThreadPoolExecutor(threads, thread_name_prefix="lmcontrol-kernels")
        return _POOL[0]


def _run(field: Callable[..., Any], dims: tuple[int, int, int],
         rows: Callable[[int, int], tuple[Any, ...]], n: int) -> bool:
    """The point kernel of ``field`` (:func:`flow_points`) on rows ``0..n-1``; where its point
    flow does not compile (a field written for arrays only), the array flow's kernel instead.
    Returns whether the point kernel ran and a block came back NaN (one it could not
    integrate, for :func:`_again` to integrate on the array flow)."""
    from numba.core.errors import NumbaError

    nk = _numba()
    try:
        kernel = _kernels(field, dims)[1]
        nk.compile_interleaved(kernel, rows(0, n))
    except NumbaError:
        with _LOCK:
            if (field_digest(field), dims) in _NO_POINTS:
                raise
            _NO_POINTS.add((field_digest(field), dims))
        kernel = _kernels(field, None)[1]
        nk.compile_interleaved(kernel, rows(0, n))
    failed = sum(_rows_in_threads(kernel, rows, n, BLOCK_POINTS))
    return bool(failed) and (field_digest(field), dims) not in _NO_POINTS


def _again(field: Callable[..., Any], bad: np.ndarray,
           rows: Callable[[int, int], tuple[Any, ...]]) -> None:
    """Integrate again, on the array flow, every block of :data:`BLOCK_POINTS` rows with a row
    in ``bad`` (bool per row): ``rows(r0, r1)`` gives the kernel's arguments for rows
    ``r0..r1-1``. The blocks are those of the point kernel, so the images are those of one
    array-flow pass."""
    nk = _numba()
    kernel = _kernels(field, None)[1]
    for b in np.unique(np.flatnonzero(bad) // BLOCK_POINTS):
        args = rows(int(b * BLOCK_POINTS), int(min((b + 1) * BLOCK_POINTS, bad.size)))
        nk.compile_interleaved(kernel, args)
        kernel(*args)


def image_boxes(field: Callable[..., Any], points: np.ndarray, lo: int, hi: int,
                u: np.ndarray, xis: np.ndarray, dt: float, substeps: int, grid: Any,
                exit: str) -> np.ndarray:
    """Box of the image of every sample point of boxes ``lo..hi-1`` (compiled).

    Parameters
    ----------
    field
        The vector field (coordinate-major, see the module docstring).
    points
        ``(N, S, q)`` sample points (:meth:`BoxGrid.sample_points`); only rows lo..hi-1 are read.
    lo, hi
        The box range.
    u
        ``(d,)`` the control, held over the period.
    xis
        ``(L', p)`` noise values, each held over the period.
    dt, substeps
        The RK4 flow: ``substeps`` steps of ``dt / substeps``.
    grid
        The :class:`~lmcontrol.model.grid.BoxGrid`.
    exit
        ``"saturate"`` or ``"exit"`` (see :meth:`BoxGrid.index`).

    Returns
    -------
    numpy.ndarray
        ``(hi - lo, L', S)`` int64 flat box indices; -1 where the image left the domain (exit
        rule) or overflowed the index, -2 where it is not finite.
    """
    n, S, q = hi - lo, points.shape[1], points.shape[2]
    L = xis.shape[0]
    out = np.empty((n, L, S), dtype=np.int64)
    if n <= 0:
        return out
    x = np.broadcast_to(points[lo:hi][None], (L, n, S, q)).reshape(L * n * S, q)
    xi = np.broadcast_to(np.asarray(xis, dtype=float)[:, None, :], (L, n * S, xis.shape[1]))
    y = flow_points(field, x, np.asarray(u, dtype=float)[None, :], xi.reshape(L * n * S, -1),
                    dt, substeps)
    idx = _index_points(y, grid, exit, -2)
    out[...] = idx.reshape(L, n, S).transpose(1, 0, 2)
    return out


def flow_points(field: Callable[..., Any], x: np.ndarray, u: np.ndarray, xi: np.ndarray,
                dt: float, substeps: int) -> np.ndarray:
    """The RK4 flow of every point ``x[k]`` under its own control ``u[k]`` and noise ``xi[k]``
    (compiled; rows are points, as in :attr:`ControlledSystem.step`)."""
    x = _ro(x)
    u = _ro(np.broadcast_to(u, (x.shape[0], np.shape(u)[-1])))
    xi = _ro(np.broadcast_to(xi, (x.shape[0], np.shape(xi)[-1])))
    out = np.empty_like(x)
    if x.shape[0]:
        dims = (int(x.shape[1]), int(u.shape[1]), int(xi.shape[1]))

        def rows(r0: int, r1: int) -> tuple[Any, ...]:
            return (x[r0:r1], u[r0:r1], xi[r0:r1], float(dt / substeps), int(substeps),
                    BLOCK_POINTS, out[r0:r1])

        if _run(field, dims, rows, x.shape[0]):
            _again(field, ~np.isfinite(out).all(axis=1), rows)
    return out


def assemble(idx: np.ndarray, probs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR rows ``(indptr, indices, data)`` of a box range from the boxes of its images.

    ``idx[i, l, s]`` is the box of sample s of row i under noise value l (negative: dropped);
    entry ``(i, j)`` is the sum of ``probs[l]`` over the images in box j, added in ``(l, s)``
    order, divided by S (compiled, rows in parallel; ``idx`` int32, as a tree's tracked images
    are, or int64, read as it is). Each row's entries are then packed into the CSR arrays by
    a second parallel pass.
    """
    idx = _ro(idx, np.int32 if np.asarray(idx).dtype == np.int32 else np.int64)
    probs = _ro(probs)
    n, L, S = idx.shape
    counts = np.zeros(n, dtype=np.int64)
    cols = np.empty((n, L * S), dtype=np.int64)
    vals = np.empty((n, L * S))
    _rows_in_threads(_numba().assemble_rows, lambda r0, r1: (
        idx[r0:r1], probs, counts[r0:r1], cols[r0:r1], vals[r0:r1]), n, _SPAN_BOXES)
    indptr = np.zeros(counts.size + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    out_cols = np.empty(int(indptr[-1]), dtype=np.int64)
    out_vals = np.empty(int(indptr[-1]))
    _rows_in_threads(_numba().pack_rows, lambda r0, r1: (
        counts[r0:r1], cols[r0:r1], vals[r0:r1], indptr[r0:r1], out_cols, out_vals), n,
        _SPAN_BOXES)
    return indptr, out_cols, out_vals


def merge_rows(old: tuple[np.ndarray, np.ndarray, np.ndarray], o2n: np.ndarray,
               reuse: np.ndarray, new: tuple[np.ndarray, np.ndarray, np.ndarray],
               fresh: np.ndarray, N: int, dtype_for: Callable[[int], Any]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The CSR arrays ``(indptr, indices, data)`` of a refined model's ``N x N`` matrix, in
    one compiled pass: row ``o2n[r]`` is row r of the old CSR arrays ``old`` (r in
    ``reuse``) with its columns renumbered by ``o2n``, row ``fresh[k]`` is row k of the CSR
    arrays ``new`` without its explicit zeros, each in its stored order; every other row is
    empty. ``indptr`` and ``indices`` have the dtype ``dtype_for(nnz)``. None without numba
    (the caller merges in numpy)."""
    if not numba_available():
        return None
    a_ptr, a_idx, a_val = old
    b_ptr, b_idx, b_val = new
    reuse, fresh, o2n = _ro(reuse, np.int64), _ro(fresh, np.int64), _ro(o2n, np.int64)
    a_ptr, b_ptr, b_val = _ro(a_ptr, np.int64), _ro(b_ptr, np.int64), _ro(b_val)
    a_idx, b_idx = (_ro(i, np.int32 if i.dtype == np.int32 else np.int64)
                    for i in (a_idx, b_idx))
    total = int((a_ptr[reuse + 1] - a_ptr[reuse]).sum()) + int(np.count_nonzero(b_val))
    idx = dtype_for(total)
    out_ptr = np.zeros(N + 1, dtype=np.int64)
    out_idx = np.empty(total, dtype=idx)
    out_val = np.empty(total)
    args = (a_ptr, a_idx, _ro(a_val), o2n, reuse, b_ptr, b_idx, b_val, fresh, out_ptr,
            out_idx, out_val)
    nk = _numba()
    nk.ensure_compiled(nk.merge_rows, args)
    nk.merge_rows(*args)
    return out_ptr.astype(idx, copy=False), out_idx, out_val


def _csr(block: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A CSR matrix's arrays as the chain kernels read them (``indptr`` 64-bit, ``indices``
    as stored where it is 32-bit)."""
    idx = block.indices
    return (_ro(block.indptr, np.int64), _ro(idx, np.int32 if idx.dtype == np.int32
                                               else np.int64), _ro(block.data))


def chain_counts(blocks: Sequence[Any], keep: np.ndarray, colmap: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray] | None:
    """``(outside, live)``, ``(M, n)`` int64: of row ``keep[j]`` of each square CSR block
    (the chain's boxes, :class:`~lmcontrol.mdp.restricted.RestrictedMDP`), the stored entries
    in the columns ``colmap`` marks -1 (the target) and in the others, compiled; None where
    that is not worth it (numba not imported yet, or a small chain) or not available (the
    caller counts in numpy)."""
    if not _pays(sum(int(B.nnz) for B in blocks)):
        return None
    keep, colmap = _ro(keep, np.int64), _ro(colmap, np.int64)
    outside = np.empty((len(blocks), keep.size), dtype=np.int64)
    live = np.empty_like(outside)
    nk = _numba()
    for a, B in enumerate(blocks):
        ptr, idx, _ = _csr(B)
        args = (ptr, idx, keep, colmap, outside[a], live[a])
        nk.ensure_compiled(nk.chain_counts, args)
        nk.chain_counts(*args)
    return outside, live


def chain_rows(blocks: Sequence[Any], keep: np.ndarray, colmap: np.ndarray,
               indptr: np.ndarray, dtype: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """``(indices, data)`` of the stacked chain whose row ``a n + j`` is row ``keep[j]`` of
    ``blocks[a]`` without its entries in the columns ``colmap`` marks -1, the others'
    columns numbered by ``colmap``, in their stored order (``indptr`` its row pointer, from
    :func:`chain_counts`; ``indices`` of ``dtype``), compiled; None as for
    :func:`chain_counts`."""
    if not _pays(sum(int(B.nnz) for B in blocks)):
        return None
    total = int(indptr[-1])
    keep, colmap = _ro(keep, np.int64), _ro(colmap, np.int64)
    starts = _ro(indptr, np.int64)
    out_idx = np.empty(total, dtype=dtype)
    out_val = np.empty(total)
    n = keep.size
    nk = _numba()
    for a, B in enumerate(blocks):
        args = (*_csr(B), keep, colmap, starts[a * n:(a + 1) * n], out_idx, out_val)
        nk.ensure_compiled(nk.chain_rows, args)
        nk.chain_rows(*args)
    return out_idx, out_val


def transition_checks(A: Any) -> tuple[int, int, int, float] | None:
    """Of a CSR matrix with at least one row and one entry, in one compiled pass: the first
    entry that is not finite (-1 where none is), the first smallest entry, the first row of
    the largest sum and that sum (each row summed in its stored order from 0, as scipy's
    product with a vector of ones sums it); None as for :func:`chain_counts`."""
    if not _pays(int(A.nnz)):
        return None
    args = (_ro(A.indptr, np.int64), _ro(A.data))
    nk = _numba()
    nk.ensure_compiled(nk.transition_checks, args)
    bad, low, top, best = nk.transition_checks(*args)
    return int(bad), int(low), int(top), float(best)


def _geometry(grid: Any) -> tuple[np.ndarray, ...]:
    """``(lower, widths, span, shape, periodic)`` of a box grid as the kernels take them."""
    return (_ro(grid.lower), _ro(grid.widths), _ro(grid.upper - grid.lower),
            _ro(grid.shape, np.int64), _ro(grid.periodic, bool))


def _pays(n: int) -> bool:
    """Whether a per-point kernel (box index, settle) or a pass over a chain's entries should
    run compiled on n points or entries: numba installed and already imported (a small query
    never pays its import), n large enough."""
    import sys

    return numba_available() and n >= COMPILED_INDEX_MIN and "numba" in sys.modules


def settle(points: np.ndarray, domain: Any, saturate: bool) -> np.ndarray | None:
    """:meth:`Domain.settle <lmcontrol.model.grid.Domain.settle>` of ``(n, q)`` points, compiled
    and bit for bit, in place; None when the compiled path is not worth it or not available
    (or ``points`` is not a C-contiguous float array: the caller uses numpy)."""
    if (points.ndim != 2 or points.dtype != np.float64 or not points.flags.c_contiguous
            or not _pays(points.shape[0])):
        return None
    code = np.empty(points.shape[0], dtype=np.int8)
    box = (_ro(domain.lower), _ro(domain.upper), _ro(domain.span), _ro(domain.periodic, bool))
    _rows_in_threads(_numba().settle_points, lambda r0, r1: (
        points[r0:r1], *box, bool(saturate), code[r0:r1]), points.shape[0], _SPAN_POINTS)
    return code


def refine_images(images: np.ndarray, codes: np.ndarray, rows: np.ndarray, slots: np.ndarray,
                  o2n: np.ndarray, halves: tuple[np.ndarray, np.ndarray, np.ndarray],
                  group: int, out: np.ndarray, out_codes: np.ndarray, out_rows: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray] | None:
    """The tracked images of a refinement, compiled and parallel over rows: row ``rows[r]`` of
    ``images`` ``(N, K)`` int32 and of their sides ``codes`` ``(N, K, q)`` uint8
    (``TreePartition.locate``) into row ``out_rows[r]`` of ``out`` and ``out_codes``, sample
    ``t`` of every (control, noise value) of output row r (``K`` runs over (control, noise
    value, sample)) read from sample ``slots[r, t]`` of its input row (``slots``
    ``(len(rows), S)``), -2 and code 1 where that is negative (a point with no image yet). A
    box is renumbered by ``o2n``, -1 kept; an image in
    a split box (``o2n`` negative) goes to the half its code's next side names
    (``halves = (split_dim, lower half, upper half)`` of every old box), the side dropped, or
    is -2 where its code has none left. Returns ``moved`` ``(N', K // group)`` (an image of
    the row's group was in a split box) and ``stale`` ``(N',)`` (the row has a -2); None
    without numba (the caller does it in numpy)."""
    if not numba_available():
        return None
    src, sides = _ro(images, np.int32), _ro(codes, np.uint8)
    first, dest = _ro(rows, np.int64), _ro(out_rows, np.int64)
    take = _ro(slots, np.int64)
    table = _ro(o2n, np.int64)
    dims, low, high = (_ro(h, np.int64) for h in halves)
    moved = np.zeros((out.shape[0], out.shape[1] // group), dtype=bool)
    stale = np.zeros(out.shape[0], dtype=bool)
    step = max(1, SPAN_ENTRIES // max(1, images.shape[1]))
    _rows_in_threads(_numba().refine_images, lambda r0, r1: (
        src, sides, first[r0:r1], take[r0:r1], table, dims, low, high, int(group), out,
        out_codes, dest[r0:r1], moved, stale), rows.size, step)
    return moved, stale


def box_twins(rows: Any, M: int, w: int, hashed: bool = True,
              steps: tuple[int, int] | None = None) -> np.ndarray | None:
    """:func:`lmcontrol.mdp.twins.twin_of` of a chunk of ``w`` boxes, ``(M, w)`` int64, from
    the CSR ``rows`` whose row ``jj box_step + a control_step`` is control a's at box jj
    (``steps = (box_step, control_step)``, default ``(1, w)``: a chunk gathered control by
    control; ``(1, n)`` reads a chain's control-major stacked matrix where it lies), compiled,
    one pass over the entries; ``hashed=False`` compares every pair of rows of equal length,
    for the tests. None without numba (the caller does it in numpy)."""
    if not numba_available():
        return None
    box_step, control_step = (1, w) if steps is None else steps
    data = _ro(rows.data)
    idx = rows.indices
    out = np.empty((M, w), dtype=np.int64)
    args = (_ro(rows.indptr, np.int64), _ro(idx, np.int32 if idx.dtype == np.int32
                                            else np.int64), data,
            data.view(np.uint64), int(M), int(w), int(box_step), int(control_step),
            bool(hashed), out)
    nk = _numba()
    nk.ensure_compiled(nk.box_twins, args)
    nk.box_twins(*args)
    return out


def dominated_twins(twin: np.ndarray, G: np.ndarray) -> np.ndarray | None:
    """:func:`lmcontrol.mdp.twins.dominated` of the twins ``twin`` ``(M, n)`` and the costs
    ``G`` ``(M, n)``, compiled: ``(M, n)`` bool; None without numba (the caller does it in
    numpy)."""
    if not numba_available():
        return None
    out = np.empty(np.shape(twin), dtype=bool)
    args = (_ro(twin, np.int64), _ro(G), out)
    nk = _numba()
    nk.ensure_compiled(nk.dominated_twins, args)
    nk.dominated_twins(*args)
    return out


def tree_locate(points: np.ndarray, grid: Any, exit: str, split_dim: np.ndarray,
                split_value: np.ndarray, child: np.ndarray, node_leaf: np.ndarray,
                sides: tuple[np.ndarray, np.ndarray, int] | None = None
                ) -> tuple[np.ndarray, np.ndarray | None] | None:
    """:func:`tree_leaf` from each point's cell of the tree's base grid ``grid`` (its
    :meth:`~lmcontrol.model.grid.BoxGrid.index` under ``exit``, the arithmetic of
    :func:`box_index`), found in the same compiled pass as the descent; None when the
    compiled path is not worth it or not available."""
    if not _pays(points.shape[0]):
        return None
    base = (*_geometry(grid), exit == "saturate")
    nk = _numba()
    return _descents((nk.tree_locate_points, nk.tree_locate_sides), _ro(points),
                     lambda r0, r1: base, grid.domain, (split_dim, split_value, child,
                                                       node_leaf), sides)


def tree_leaf(points: np.ndarray, start: np.ndarray, domain: Any, split_dim: np.ndarray,
              split_value: np.ndarray, child: np.ndarray, node_leaf: np.ndarray,
              sides: tuple[np.ndarray, np.ndarray, int] | None = None
              ) -> tuple[np.ndarray, np.ndarray | None] | None:
    """The box of each row of ``points`` in a
    :class:`~lmcontrol.model.partition.TreePartition` from its base cell ``start`` (-1 where
    none: -1): the tree's descent, its coordinates settled as it settles them, compiled and bit
    for bit, and with ``sides = (node_lower, node_upper, count)`` the codes of
    ``TreePartition.locate`` (else None); None when the compiled path is not worth it or not
    available (the caller descends in numpy)."""
    if not _pays(points.shape[0]):
        return None
    first = _ro(start, np.int64)
    nk = _numba()
    return _descents((nk.tree_leaf_points, nk.tree_leaf_sides), _ro(points),
                     lambda r0, r1: (first[r0:r1],), domain,
                     (split_dim, split_value, child, node_leaf), sides)


def _descents(kernels: tuple[Any, Any], pts: np.ndarray,
              lead: Callable[[int, int], tuple[Any, ...]], domain: Any,
              tree_arrays: tuple[np.ndarray, ...],
              sides: tuple[np.ndarray, np.ndarray, int] | None
              ) -> tuple[np.ndarray, np.ndarray | None]:
    """Run the tree kernel pair ``kernels`` (without sides, with them) over the rows of
    ``pts`` in threads: each span's arguments are its points, ``lead(r0, r1)`` (its base
    cells, or the base grid), the domain, the tree and its outputs."""
    box = (_ro(domain.lower), _ro(domain.upper), _ro(domain.span), _ro(domain.periodic, bool))
    split_dim, split_value, child, node_leaf = tree_arrays
    tree = (_ro(split_dim, np.int64), _ro(split_value), _ro(child, np.int64),
            _ro(node_leaf, np.int64))
    out = np.empty(pts.shape[0], dtype=np.int64)
    if sides is None:
        _rows_in_threads(kernels[0], lambda r0, r1: (
            pts[r0:r1], *lead(r0, r1), *box, *tree, out[r0:r1]), pts.shape[0], _SPAN_POINTS)
        return out, None
    lo, hi, count = _ro(sides[0]), _ro(sides[1]), int(sides[2])
    codes = np.empty(pts.shape, dtype=np.uint8)
    _rows_in_threads(kernels[1], lambda r0, r1: (
        pts[r0:r1], *lead(r0, r1), *box, *tree, lo, hi, count, out[r0:r1], codes[r0:r1]),
        pts.shape[0], _SPAN_POINTS)
    return out, codes


def box_index(points: np.ndarray, grid: Any, exit: str) -> np.ndarray | None:
    """:meth:`BoxGrid.index` of ``(n, q)`` finite-or-not points, compiled and bit for bit; None
    when the compiled path is not worth it or not available (the caller uses numpy)."""
    if not _pays(points.shape[0]):
        return None
    return _index_points(points, grid, exit, -1)


def _index_points(points: np.ndarray, grid: Any, exit: str, nonfinite: int) -> np.ndarray:
    """The box index of every row of ``points``, ``nonfinite`` for a non-finite point."""
    points, geometry = _ro(points), _geometry(grid)
    out = np.empty(points.shape[0], dtype=np.int64)
    _rows_in_threads(_numba().box_index_points, lambda r0, r1: (
        points[r0:r1], *geometry, exit == "saturate", nonfinite, out[r0:r1]),
        points.shape[0], _SPAN_POINTS)
    return out


def bellman_sweep(box_major: tuple[np.ndarray, np.ndarray, np.ndarray], G1: np.ndarray,
                  V: np.ndarray, gamma: float, *, control_major: bool = False
                  ) -> tuple[np.ndarray, np.ndarray] | None:
    """``(min_a Q_a, argmin)`` of ``Q_a = G1[a] + gamma P_a V`` over the box-major CSR arrays
    ``(indptr, indices, data)`` (row ``j M + a`` = row j of P_a; unsigned indices, so the
    compiled loop needs no negative-index test), or with ``control_major`` over the stack of
    ``P_0, P_1, ...`` (row ``a n + j``), compiled and parallel over boxes, the same floats as
    ``G1 + gamma * (stacked @ V).reshape(M, n)`` with the first minimizer (ties to the
    smallest index); None without numba (the caller uses numpy)."""
    if not numba_available():
        return None
    M, n = G1.shape
    TV = np.empty(n)
    u = np.empty(n, dtype=np.int64)
    indptr, indices, data = box_major
    args = (_ro(indptr, np.uint64), _ro(indices, indices.dtype), _ro(data), _ro(G1), _ro(V),
            float(gamma), *((1, n) if control_major else (M, 1)))
    _rows_in_threads(_numba().bellman_sweep, lambda j0, j1: (*args, j0, j1, TV, u), n,
                     _sweep_span(n, int(indptr[-1]) if indptr.size else 0))
    return TV, u


def _sweep_span(rows: int, entries: int) -> int:
    """The least rows of a thread's span of a sweep over ``rows`` rows that store ``entries``
    in all: the rows cut into ``entries // SPAN_ENTRIES`` equal spans (at least one: a sweep
    of fewer entries runs on the calling thread alone), of at least :data:`_SPAN_BOXES`
    rows."""
    spans = max(1, entries // SPAN_ENTRIES)
    return max(_SPAN_BOXES, -(-rows // spans))


def products_sweep(blocks: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], V: np.ndarray,
                   gamma: float, costs: np.ndarray | None = None) -> list[np.ndarray] | None:
    """``costs[a] + gamma (B_a V)`` for each of several square CSR matrices ``B_a`` (their
    arrays as :func:`bellman_sweep` takes them; ``costs`` ``(M, N)``, None for zeros), the
    floats of the sweep of each block alone, all blocks' rows in one dispatch to the threads
    (one call per block would wait for the threads once per block). None without numba."""
    if not numba_available():
        return None
    if not blocks:
        return []
    kernel = _numba().bellman_sweep
    N = blocks[0][0].size - 1
    zero = _ro(np.zeros((1, N)))
    Vr = _ro(V)
    outs, parts = [], []
    for a, (indptr, indices, data) in enumerate(blocks):
        TV = np.empty(N)
        u = np.empty(N, dtype=np.int64)
        row = zero if costs is None else _ro(costs[a:a + 1])
        args = (_ro(indptr, np.uint64), _ro(indices, indices.dtype), _ro(data), row, Vr,
                float(gamma), 1, 0)
        parts.append(lambda j0, j1, args=args, TV=TV, u=u: (*args, j0, j1, TV, u))
        outs.append(TV)
    entries = sum(int(indptr[-1]) for indptr, _, _ in blocks if indptr.size)
    _parts_in_threads(kernel, parts, N, _sweep_span(N * len(blocks), entries))
    return outs


def _parts_in_threads(kernel: Any, parts: Sequence[Callable[[int, int], tuple[Any, ...]]],
                      n: int, step: int) -> None:
    """``kernel(*part(r0, r1))`` over ``0..n-1`` of every part, the rows of all parts one
    after the other cut into spans of at least ``step`` rows (as :func:`_rows_in_threads`
    cuts one part's; a span may cover the end of one part and the start of the next) and run
    by one pool of threads, or here where one span holds them all; each part's calls are on
    disjoint rows, so each part's result is that of one call on all its rows, bit for bit.
    """
    if n <= 0 or not parts:
        return
    _numba().ensure_compiled(kernel, parts[0](0, n))
    threads = _threads()
    total = n * len(parts)
    share = -(total // -(threads * _SPANS_PER_THREAD))
    per = max(step, -(share // -step) * step)

    def span(lo: int) -> None:
        hi = min(lo + per, total)
        for k in range(lo // n, (hi - 1) // n + 1):
            kernel(*parts[k](max(lo, k * n) - k * n, min(hi, (k + 1) * n) - k * n))

    starts = range(0, total, per)
    if threads == 1 or len(starts) <= 1:
        for part in parts:
            kernel(*part(0, n))
        return
    list(_pool(threads).map(span, starts))


def add_transposed(csr: tuple[np.ndarray, np.ndarray, np.ndarray], x: np.ndarray,
                   out: np.ndarray) -> bool:
    """``out += A' x`` for the CSR arrays ``(indptr, indices, data)`` of ``A`` (unsigned
    indices, as :func:`bellman_sweep` takes them), compiled: the same floats, in the same
    order, as scipy's ``A.T @ x`` added into ``out`` entry by entry, so that calls on the
    blocks of a stacked matrix, one after the other into one ``out``, give ``stacked.T @ x``
    bit for bit. False without numba (``out`` untouched: the caller uses scipy)."""
    if not numba_available():
        return False
    indptr, indices, data = csr
    kernel = _numba().add_transposed
    args = (_ro(indptr, np.uint64), _ro(indices, indices.dtype), _ro(data), _ro(x), out)
    _numba().ensure_compiled(kernel, args)
    kernel(*args)
    return True


#: The vector fields whose kernels :func:`warmup` compiles, with their ``(q, d, p)`` state,
#: control and noise dimensions: those of the default job (``lmcontrol paper``), registered by
#: the modules that define them (:func:`warmup_field`).
WARMUP_FIELDS: dict[str, tuple[Callable[..., Any], tuple[int, int, int]]] = {}


def warmup_field(q: int, d: int, p: int) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Decorator: :func:`warmup` compiles this vector field's kernels for ``q`` states, ``d``
    controls and ``p`` noise values (the field itself is returned unchanged)."""

    def register(field: Callable[..., Any]) -> Callable[..., Any]:
        WARMUP_FIELDS[f"{field.__module__}.{field.__qualname__}"] = (field, (q, d, p))
        return field

    return register


class _Grid:
    """The attributes of a box grid (and of its domain) that the kernels read: the unit box
    ``[0, 1]^q`` in two boxes per dimension, the first dimension periodic."""

    def __init__(self, q: int):
        self.lower = np.zeros(q)
        self.upper = np.ones(q)
        self.span = self.upper - self.lower
        self.widths = np.full(q, 0.5)
        self.shape = (2,) * q
        self.periodic = np.arange(q) == 0
        self.domain = self  # (the attributes of its domain are its own)


def warmup(*, quiet: bool = False) -> float:
    """Compile every kernel of the default job (``lmcontrol paper``) now, or load it from
    numba's disk cache: the Ulam build and the flow of every field of :data:`WARMUP_FIELDS`,
    the box index, the domain's wrap and clip, the assembly of Ulam rows and the Bellman
    sweep; and those of :func:`lmcontrol.adapt`'s tree (the descent, with and without the
    sides of :meth:`~lmcontrol.model.partition.TreePartition.locate`, and the refinement of
    tracked images). ``lmcontrol warmup`` runs it (for cluster and CI images: the cache is
    written next to this module, or under ``NUMBA_CACHE_DIR``).

    Parameters
    ----------
    quiet
        Print nothing.

    Returns
    -------
    float
        Seconds spent (compiling, or loading from the cache).
    """
    from ..progress import quiet as hush

    t0 = time.perf_counter()
    if not numba_available():
        if not quiet:
            print("lmcontrol warmup: numba is not installed; nothing to compile",
                  file=sys.stderr)
        return time.perf_counter() - t0
    with hush(quiet):
        _numba()
        for field, (q, d, p) in list(WARMUP_FIELDS.values()):
            _warm_field(field, q, d, p)
        _warm_shared(2)
        _warm_tree()
    return time.perf_counter() - t0


def _warm_field(field: Callable[..., Any], q: int, d: int, p: int) -> None:
    """Compile the image and point-flow kernels of one field on a few points."""
    grid = _Grid(q)
    points = np.full((2, 3, q), 0.25)
    image_boxes(field, points, 0, 2, np.zeros(d), np.zeros((2, p)), 0.1, 2, grid, "saturate")
    flow_points(field, np.full((3, q), 0.25), np.zeros((3, d)), np.zeros((3, p)), 0.1, 2)


def _warm_shared(q: int) -> None:
    """Compile the field-free kernels (box index, settle, assembly, Bellman sweep, the
    twins of a chunk of boxes, the restricted chain's rows, a model's checks)."""
    grid = _Grid(q)
    pts = np.full((COMPILED_INDEX_MIN, q), 0.25)
    box_index(pts, grid, "saturate")
    settle(pts, grid, True)
    indptr, _, _ = assemble(np.zeros((2, 2, 3), dtype=np.int64), np.array([0.5, 0.5]))
    assemble(np.zeros((2, 2, 3), dtype=np.int32), np.array([0.5, 0.5]))  # (tracked images)
    n, M = 2, 2
    ptr = np.arange(n * M + 1, dtype=np.uint64)
    cols = np.zeros(n * M, dtype=np.uint32)
    vals = np.full(n * M, 0.5)
    bellman_sweep((ptr, cols, vals), np.ones((M, n)), np.zeros(n), 1.5)
    add_transposed((ptr, cols, vals), np.ones(n * M), np.zeros(n))
    box_twins(SimpleNamespace(indptr=np.arange(3), indices=np.arange(2), data=np.ones(2)), 2, 1)
    box_twins(SimpleNamespace(indptr=np.arange(3), indices=np.arange(2, dtype=np.int32),
                              data=np.ones(2)), 2, 1, steps=(1, 1))  # (a chain's stacked rows)
    dominated_twins(np.zeros((2, 1), dtype=np.int64), np.ones((2, 1)))
    # a chain of 63 boxes (32-bit indices, as a model's are) on a 64-box block, box 0 the target
    dense = SimpleNamespace(indptr=np.arange(0, 4097, 64, dtype=np.int32), nnz=4096,
                            indices=np.tile(np.arange(64, dtype=np.int32), 64),
                            data=np.full(4096, 1 / 64))
    keep, colmap = np.arange(1, 64), np.arange(-1, 63)
    counted = chain_counts([dense], keep, colmap)
    if counted is not None:
        chain_rows([dense], keep, colmap, np.concatenate([[0], np.cumsum(counted[1])]), np.int32)
    transition_checks(dense)


def _warm_tree() -> None:
    """Compile the tree kernels (:func:`tree_leaf` and :func:`tree_locate` with and without
    sides, :func:`refine_images`, :func:`merge_rows`) on a tree of one cell split in two
    (their types do not depend on the dimension)."""
    grid = _Grid(2)
    pts = np.full((COMPILED_INDEX_MIN, 2), 0.25)
    start = np.zeros(COMPILED_INDEX_MIN, dtype=np.int64)
    tree = (np.array([0, -1, -1]), np.array([0.5, 0.0, 0.0]), np.array([1, -1, -1]),
            np.array([-1, 0, 1]))
    tree_leaf(pts, start, grid, *tree)
    tree_leaf(pts, start, grid, *tree, (np.zeros((3, 2)), np.ones((3, 2)), 7))
    for exit in ("saturate", "exit"):
        tree_locate(pts, grid, exit, *tree)
        tree_locate(pts, grid, exit, *tree, (np.zeros((3, 2)), np.ones((3, 2)), 7))
    one = np.zeros(1, dtype=np.int64)
    refine_images(np.zeros((1, 2), dtype=np.int32), np.ones((1, 2, 2), dtype=np.uint8), one,
                  np.zeros((1, 2), dtype=np.int64), np.array([-1]),
                  (one, np.array([0]), np.array([0])), 2, np.empty((1, 2), dtype=np.int32),
                  np.empty((1, 2, 2), dtype=np.uint8), one)
    # a rebuilt matrix (32-bit, as a model's are): box 0 kept, box 1 split into 1 and 2
    merge_rows((np.array([0, 1, 1], dtype=np.int32), np.zeros(1, dtype=np.int32), np.ones(1)),
               np.array([0, -1]), one, (np.array([0, 1, 2]), np.array([0, 2]), np.ones(2)),
               np.array([1, 2]), 3, lambda nnz: np.int32)
