"""The numba code behind :mod:`lmcontrol.kernels` (imported only when it is used).

Two kinds of function live here:

* module-level compiled helpers (``njit(cache=True)``): the polynomial ``sincos``, the box index
  of points, the domain's wrap and clip, the per-box assembly of Ulam rows, the Bellman sweep;
* *templates*: plain functions that call a global ``FIELD`` (the user's vector field) or
  ``FLOW`` (its RK4 flow). :func:`specialize` copies a template's code into a new function whose
  globals hold the field, so numba inlines the field into the kernel and caches the result on
  disk under a name that carries the field's digest (a kernel that takes the field as an
  argument, or closes over it, cannot be cached: the dispatcher's pickle differs per process).

Two RK4 flows serve each field. The *array* flow calls the field on ``(q, B)`` blocks, as numpy
does: its elementwise expressions become loops over the block, each with its own temporary.
The *point* flow calls it on one point at a time, ``x``, ``u``, ``xi`` and ``out`` being short
vectors on the stack (:func:`stack_vector`): with the field inlined, LLVM keeps every stage in
registers and vectorizes the loop over the block's points (AVX2: four points per
instruction; ``benchmarks/README.md`` measures it). Both perform the same operations in the same
order, so their images are bit for bit the same. The point flow is used where the field
compiles for scalars (arithmetic, ``np.*`` and ``math.*`` functions, :func:`sincos`); its
``sincos`` is the polynomial without the branch to the C library (which would stop the
vectorization): an argument beyond the polynomial's range gives NaN, and a block with a
non-finite image is integrated again by the array flow (compiled then, and only then), which
handles such arguments. A field that does not compile for scalars runs on the array flow alone.

Compiling less: every kernel is compiled serially and without the GIL, and
:mod:`lmcontrol.kernels` runs it on disjoint rows in several threads (``parallel=True`` would
double each kernel's compilation); each takes read-only C-contiguous inputs of one dtype, so
it has one specialization; one point kernel per field serves the Ulam build (followed by the
field-free box index) and the simulation alike.

Nothing here is fast-math: without ``fastmath`` LLVM neither reassociates nor contracts to FMA,
so the compiled RK4 performs the numpy path's operations in the numpy path's order, and the only
difference from numpy is the polynomial ``sincos`` (which uses FMA explicitly, inside itself).
The kernels are compiled with LLVM's loop vectorizer interleaving :data:`INTERLEAVE` vectors of
points (:func:`compile_interleaved`), which changes the speed, never the bits.
"""

from __future__ import annotations

import math
import time
import types
from collections.abc import Callable
from typing import Any, Literal, TypedDict

import llvmlite.binding as llvm  # noqa: E402
import numba as nb  # noqa: E402
import numpy as np  # noqa: E402
from llvmlite import ir as llvm_ir  # noqa: E402
from numba.core import cgutils  # noqa: E402
from numba.core import event as nb_event  # noqa: E402
from numba.core import types as nbtypes  # noqa: E402
from numba.core.compiler_lock import global_compiler_lock  # noqa: E402
from numba.extending import intrinsic, overload  # noqa: E402
from numba.np.arrayobj import make_array, populate_array  # noqa: E402

from .elementary import sincos  # noqa: E402

__all__ = ["CompileWatch", "specialize", "assemble_rows", "FIELD_OPTIONS", "stack_vector",
           "point_field", "compile_interleaved", "ensure_compiled", "INTERLEAVE"]



class FieldOptions(TypedDict):
    """The ``numba.njit`` keywords of a compiled vector field, typed (a plain dict at run
    time) so that numba's stubs check ``njit(**FIELD_OPTIONS)``."""

    error_model: Literal["python", "numpy"]


class _KernelOptions(FieldOptions):
    cache: bool
    nogil: bool


#: Options every compiled vector field gets: numpy's error model (x / 0 is inf, as in numpy,
#: not ZeroDivisionError), which also lets LLVM vectorize loops that divide.
FIELD_OPTIONS: FieldOptions = {"error_model": "numpy"}
#: Options of every kernel: cached on disk, and without the GIL, so that
#: :mod:`lmcontrol.kernels` runs it on several threads at once over disjoint rows (a kernel
#: compiled serially costs about half the compilation of one with ``parallel=True``).
_KERNEL: _KernelOptions = {"error_model": "numpy", "cache": True, "nogil": True}

# ---------------------------------------------------------------------------- compile events
class CompileWatch(nb_event.Listener):
    """Numba's ``numba:compile`` events (sent only when a function is really compiled, not
    when it is loaded from the disk cache), for lmcontrol's own functions: ``start()`` as
    the outermost compilation begins, ``end(name, signature, seconds, cpu_seconds,
    outermost)`` as each ends (wall-clock and this thread's CPU seconds: compiling runs on the
    calling thread). Registered with numba on construction, for the life of the process."""

    def __init__(self, start: Callable[[], None],
                 end: Callable[[str, str, float, float, bool], None]):
        self._start, self._end = start, end
        self._stack: list[tuple[float, float, bool]] = []
        nb_event.register("numba:compile", self)

    def on_start(self, event: Any) -> None:
        ours = _ours(event.data["dispatcher"])
        outer = not any(o for _, _, o in self._stack)
        self._stack.append((time.perf_counter(), time.thread_time(), ours))
        if ours and outer:
            self._start()

    def on_end(self, event: Any) -> None:
        t0, c0, ours = self._stack.pop()
        if ours:
            disp = event.data["dispatcher"]
            name = getattr(disp.py_func, "__qualname__", repr(disp))
            sig = ", ".join(str(a) for a in event.data["args"])
            self._end(name, sig, time.perf_counter() - t0, time.thread_time() - c0,
                      not any(o for _, _, o in self._stack))


def _ours(dispatcher: Any) -> bool:
    return str(getattr(dispatcher.py_func, "__module__", "")).startswith("lmcontrol")


# ---------------------------------------------------------------------------- sincos
@intrinsic
def _bits(typingctx, x):  # pragma: no cover - typing hook
    """The IEEE bits of a float64 as an int64 (a bitcast: free, and it vectorizes)."""
    if x != nbtypes.float64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvm_ir.IntType(64))

    return nbtypes.int64(nbtypes.float64), codegen


@intrinsic
def _from_bits(typingctx, i):  # pragma: no cover - typing hook
    """The float64 with these IEEE bits (the inverse of :func:`_bits`)."""
    if i != nbtypes.int64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], llvm_ir.DoubleType())

    return nbtypes.float64(nbtypes.int64), codegen


@intrinsic
def _fma(typingctx, a, b, c):  # pragma: no cover - typing hook
    """``a * b + c`` rounded once (``llvm.fma``: the FMA instruction where the CPU has one)."""
    if not a == b == c == nbtypes.float64:
        return None

    def codegen(context, builder, signature, args):
        d = llvm_ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], llvm_ir.FunctionType(d, [d] * 3))
        return builder.call(fn, args)

    return nbtypes.float64(nbtypes.float64, nbtypes.float64, nbtypes.float64), codegen


# sin/cos: reduction to r = x - n pi/2 with n the nearest integer to x 2/pi (Cody-Waite, pi/2 in
# the three parts of Cephes' pi/4 doubled: n * _PIO2_1 and n * _PIO2_2 are exact for |n| < 2^29),
# Cephes' minimax polynomials on [-pi/4, pi/4] evaluated with FMA, and the quadrant n mod 4 read
# off the low bits of the rounding x 2/pi + 1.5 * 2^52: branch-free, no integer conversion
# (which AVX2 lacks for 64-bit lanes), no selects on floating-point comparisons, so LLVM
# vectorizes a loop over it. An odd n swaps sin and cos; bit 1 of n (of n + 1 for cos) flips the
# sign bit. Symmetric: sin(-x) = -sin(x) and cos(-x) = cos(x) bit for bit.
_PIO2_1 = 2 * 7.85398125648498535156e-1
_PIO2_2 = 2 * 3.77489470793079817668e-8
_PIO2_3 = 2 * 2.69515142907905952645e-15
_TWO_OVER_PI = 0.636619772367581343076
_ROUND = 6755399441055744.0  # 1.5 * 2^52: x + _ROUND rounds x to an integer in the low bits
_SC_LIMIT = 1.0e8  # beyond this the reduction loses bits: use the C library
_SIN = (1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6,
        -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1)
_COS = (-1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7,
        2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2)


# unannotated (float -> (float, float)): mypy would read the intrinsics' typing signatures
@nb.njit(inline="always", **FIELD_OPTIONS)
def _sincos_poly(x):  # pragma: no cover - compiled
    t = _fma(x, _TWO_OVER_PI, _ROUND)
    n = t - _ROUND
    q = _bits(t)  # its low bits are n mod 2^52 (two's complement)
    r = _fma(-n, _PIO2_3, _fma(-n, _PIO2_2, _fma(-n, _PIO2_1, x)))
    zz = r * r
    ps = _fma(_fma(_fma(_fma(_fma(_SIN[0], zz, _SIN[1]), zz, _SIN[2]), zz, _SIN[3]), zz,
                   _SIN[4]), zz, _SIN[5])
    ps = _fma(r * zz, ps, r)
    pc = _fma(_fma(_fma(_fma(_fma(_COS[0], zz, _COS[1]), zz, _COS[2]), zz, _COS[3]), zz,
                   _COS[4]), zz, _COS[5])
    pc = _fma(zz * zz, pc, _fma(-0.5, zz, 1.0))
    odd = -(q & 1)  # all ones for an odd quadrant
    bs = _bits(ps)
    bc = _bits(pc)
    sv = (bs & ~odd) | (bc & odd)
    cv = (bc & ~odd) | (bs & odd)
    return _from_bits(sv ^ ((q & 2) << 62)), _from_bits(cv ^ (((q + 1) & 2) << 62))


@nb.njit(inline="always", **FIELD_OPTIONS)
def _sincos_scalar(x: float) -> tuple[float, float]:  # pragma: no cover - compiled
    if abs(x) < _SC_LIMIT:
        return _sincos_poly(x)
    return math.sin(x), math.cos(x)


# a literal: numba types jit_options as its own (stub-only) TypedDict of every option, which
# FieldOptions, holding one of them, is not structurally compatible with
@overload(sincos, inline="always", jit_options={"error_model": FIELD_OPTIONS["error_model"]})
def _sincos_overload(x):  # pragma: no cover - typing hook
    if isinstance(x, nbtypes.Float | nbtypes.Integer):
        return lambda x: _sincos_scalar(float(x))
    if isinstance(x, nbtypes.Array) and x.ndim == 1:
        def impl(x):
            n = x.shape[0]
            s = np.empty(n)
            c = np.empty(n)
            big = False
            for i in range(n):
                s[i], c[i] = _sincos_poly(x[i])
                big |= not abs(x[i]) < _SC_LIMIT
            if big:  # a point beyond the reduction's range: the C library for all
                for i in range(n):
                    s[i] = math.sin(x[i])
                    c[i] = math.cos(x[i])
            return s, c
        return impl
    return None


@nb.njit(**_KERNEL)
def sincos_array(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
    """The compiled ``sincos`` on a 1-d array (for tests of its accuracy)."""
    return sincos(x)


@nb.njit(inline="always", **FIELD_OPTIONS)
def _sincos_lane(x: float) -> tuple[float, float]:  # pragma: no cover - compiled
    """:func:`sincos` of one point in the point flow: the polynomial, branch-free (so the loop
    over points vectorizes); NaN beyond its range, which sends the block to the array flow."""
    s, c = _sincos_poly(x)
    ok = abs(x) < _SC_LIMIT
    return (s if ok else np.nan), (c if ok else np.nan)


# ---------------------------------------------------------------------------- point fields
@intrinsic
def stack_vector(typingctx, n):  # pragma: no cover - typing hook
    """``stack_vector(n)``: an uninitialized float64 vector of constant length n on the stack
    (no allocation, no reference count), for the point flow's per-point vectors; LLVM keeps
    it in registers once the field is inlined."""
    if not isinstance(n, nbtypes.IntegerLiteral):
        return None
    size = n.literal_value
    arrty = nbtypes.Array(nbtypes.float64, 1, "C")

    def codegen(context, builder, signature, args):
        ptr = cgutils.alloca_once(builder, context.get_value_type(nbtypes.float64), size=size)
        ary = make_array(arrty)(context, builder)
        itemsize = context.get_constant(nbtypes.intp, 8)
        populate_array(ary, data=ptr, shape=[context.get_constant(nbtypes.intp, size)],
                       strides=[itemsize], itemsize=itemsize, meminfo=None)
        return ary._getvalue()

    return arrty(n), codegen


def point_field(field: Callable[..., object]) -> object:
    """The vector field, compiled for the point flow: a copy whose globals bound to
    :func:`sincos` are the branch-free lane version, inlined into the flow (numba IR)."""
    py = getattr(field, "py_func", field)
    glb = {k: (_sincos_lane if v is sincos else v) for k, v in py.__globals__.items()}
    fn = types.FunctionType(py.__code__, glb, py.__name__, py.__defaults__, py.__closure__)
    fn.__qualname__ = py.__qualname__
    fn.__module__ = py.__module__
    return nb.njit(inline="always", **FIELD_OPTIONS)(fn)


# ---------------------------------------------------------------------------- box index
@nb.njit(inline="always", **_KERNEL)
def _pymod(a: float, b: float) -> float:  # pragma: no cover - compiled
    """numpy's ``np.mod`` for floats (the sign of the divisor), bit for bit.

    numpy computes ``m = fmod(a, b)``, adds b when m and b differ in sign, and returns +0 for
    m = 0. For b > 0 and ``-b <= a < 2b`` (every wrap of a point a step away from the domain,
    and every box index) that is, without the slow ``fmod`` call: a itself on ``[0, b)``;
    ``a + b`` (rounded as numpy rounds it) on ``[-b, 0)``, where ``fmod(a, b) = a``; and the
    exact ``a - b`` on ``[b, 2b)`` (Sterbenz); zero is +0 throughout.
    """
    if b > 0.0:
        if 0.0 <= a < b:
            return a if a != 0.0 else 0.0
        if -b <= a < 0.0:
            return a + b
        if b <= a < 2.0 * b:
            return a - b
    m = np.fmod(a, b)
    if m != 0.0:
        if (b < 0.0) != (m < 0.0):
            m += b
    else:
        m = math.copysign(0.0, b)
    return m


@nb.njit(inline="always", **_KERNEL)
def _box_index(x: np.ndarray, c: int, lower: np.ndarray, widths: np.ndarray,
               span: np.ndarray, shape: np.ndarray, periodic: np.ndarray,
               saturate: bool) -> int:  # pragma: no cover - compiled
    """:meth:`BoxGrid.index` of the point ``x[:, c]``, bit for bit; -2 for a non-finite point
    (the build reports it), -1 outside under the exit rule or when the index overflows."""
    q = x.shape[0]
    flat = 0
    finite = True
    outside = False
    for k in range(q):
        v = x[k, c]
        if not math.isfinite(v):
            return -2
        if periodic[k]:
            v = lower[k] + _pymod(v - lower[k], span[k])
        r = math.floor((v - lower[k]) / widths[k])
        if not math.isfinite(r):
            finite = False
            r = 0.0
        n = float(shape[k])
        if periodic[k]:
            r = _pymod(r, n)
        if r < 0.0 or r >= n:
            outside = True
        if r < 0.0:
            r = 0.0
        elif r > n - 1.0:
            r = n - 1.0
        flat = flat * shape[k] + np.int64(r)
    if not finite or (outside and not saturate):
        return -1
    return flat


@nb.njit(**_KERNEL)
def box_index_points(points: np.ndarray, lower: np.ndarray, widths: np.ndarray,
                     span: np.ndarray, shape: np.ndarray, periodic: np.ndarray,
                     saturate: bool, nonfinite: int,
                     out: np.ndarray) -> None:  # pragma: no cover - compiled
    """:meth:`BoxGrid.index` of the rows of ``points`` (n, q) into ``out`` (``nonfinite`` for
    a non-finite point: -1 in :meth:`BoxGrid.index`, -2 in the Ulam build, which reports it)."""
    n, q = points.shape
    col = np.empty((q, 1))
    for k in range(n):
        for j in range(q):
            col[j, 0] = points[k, j]
        r = _box_index(col, 0, lower, widths, span, shape, periodic, saturate)
        out[k] = nonfinite if r == -2 else r


@nb.njit(**_KERNEL)
def tree_leaf_points(points: np.ndarray, start: np.ndarray, lower: np.ndarray,
                     upper: np.ndarray, span: np.ndarray, periodic: np.ndarray,
                     split_dim: np.ndarray, split_value: np.ndarray, child: np.ndarray,
                     node_leaf: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover
    """:meth:`TreePartition.index` of the rows of ``points`` (n, q) from their base cells
    ``start`` (-1: none) into ``out``: the descent of ``TreePartition._descend``
    (:func:`_descend_group`), then the leaf's box."""
    n = points.shape[0]
    node = np.empty(DESCENT_GROUP, dtype=np.int64)
    for k0 in range(0, n, DESCENT_GROUP):
        m = min(DESCENT_GROUP, n - k0)
        _descend_group(points, start, k0, m, node, lower, upper, span, periodic, split_dim,
                       split_value, child)
        for g in range(m):
            out[k0 + g] = node_leaf[node[g]] if node[g] >= 0 else -1


#: Points whose descents :func:`_descend_group` interleaves: a level is a chain of dependent
#: loads (split dimension, coordinate, split value, child), so one descent waits on memory
#: at every level, and several at once overlap those waits (eight measured best against 1,
#: 4, 16 and 32: benchmarks/README.md, "The adaptive run's time, a third time").
DESCENT_GROUP = 8


@nb.njit(inline="always", **_KERNEL)
def _descend_group(points: np.ndarray, start: np.ndarray, k0: int, m: int, node: np.ndarray,
                   lower: np.ndarray, upper: np.ndarray, span: np.ndarray,
                   periodic: np.ndarray, split_dim: np.ndarray, split_value: np.ndarray,
                   child: np.ndarray) -> None:  # pragma: no cover - compiled
    """The leaf nodes ``node[:m]`` of rows ``k0 .. k0 + m - 1`` of ``points`` from their
    base cells ``start`` (-1: none, kept), all m descents a level at a time: each
    coordinate settled as ``TreePartition._settled`` settles it (:func:`_descent_coordinate`),
    one comparison ``>= split_value`` per level."""
    for g in range(m):
        node[g] = start[k0 + g]
    active = True
    while active:
        active = False
        for g in range(m):
            nd = node[g]
            if nd < 0:
                continue
            d = split_dim[nd]
            if d < 0:
                continue
            active = True
            v = _descent_coordinate(points[k0 + g, d], lower[d], upper[d], span[d],
                                    periodic[d])
            node[g] = child[nd] + (1 if v >= split_value[nd] else 0)


@nb.njit(inline="always", **_KERNEL)
def _descent_coordinate(v: float, lower: float, upper: float, span: float,
                        periodic: bool) -> float:  # pragma: no cover - compiled
    """The coordinate the tree's descent compares (``TreePartition._settled``): a periodic
    one wrapped as numpy wraps it (:func:`_pymod`), and taken as the lower bound where it
    rounds to the upper one; any other as it is."""
    if periodic:
        v = lower + _pymod(v - lower, span)
        if v >= upper:
            v = lower
    return v


#: The side count compiled with a constant trip count (unrolled, branch-free: about ten
#: times the speed of the loop with a run-time count); ``partition.CODE_SIDES``.
UNROLLED_SIDES = 7


@nb.njit(inline="always", **_KERNEL)
def _sides_code(v: float, a: float, b: float, sides: int) -> int:  # pragma: no cover
    """The marker 1 followed by the ``sides`` sides (``>=``: 1) of ``v`` at the nested
    midpoints ``a + 0.5 * (b - a)`` of ``[a, b]``."""
    c = 1
    for _ in range(sides):  # selects, not branches: the sides are coin flips
        mid = a + 0.5 * (b - a)
        up = v >= mid
        c = 2 * c + (1 if up else 0)
        a = mid if up else a
        b = b if up else mid
    return c


#: Points per block of :func:`tree_leaf_sides`'s flat loop over their coordinates.
SIDES_BLOCK = 256


@nb.njit(**_KERNEL)
def tree_leaf_sides(points: np.ndarray, start: np.ndarray, lower: np.ndarray,
                    upper: np.ndarray, span: np.ndarray, periodic: np.ndarray,
                    split_dim: np.ndarray, split_value: np.ndarray, child: np.ndarray,
                    node_leaf: np.ndarray, node_lower: np.ndarray, node_upper: np.ndarray,
                    sides: int, out: np.ndarray, codes: np.ndarray) -> None:  # pragma: no cover
    """:func:`tree_leaf_points` and, per coordinate of each point, the marker 1 followed by
    the ``sides`` sides (``>=``: 1) of the nested midpoints ``a + 0.5 * (b - a)`` of its
    leaf's bounds (``TreePartition.locate``); code 1 where the point has no box. The codes
    run over the coordinates of a block of :data:`SIDES_BLOCK` points as one flat sequence
    (each its own chain of midpoints), so that the loop vectorizes whatever the dimension;
    a loop over one point's q coordinates does only where q fills the machine's vectors,
    and is branches elsewhere (the sides are coin flips: several times slower in 2-d)."""
    n, q = points.shape
    group = np.empty(DESCENT_GROUP, dtype=np.int64)
    x = np.empty(SIDES_BLOCK * q)
    a = np.empty(SIDES_BLOCK * q)
    b = np.empty(SIDES_BLOCK * q)
    flat = codes.reshape(-1)
    for b0 in range(0, n, SIDES_BLOCK):
        nb_ = min(SIDES_BLOCK, n - b0)
        for k0 in range(b0, b0 + nb_, DESCENT_GROUP):  # the descents, their coordinates
            m = min(DESCENT_GROUP, b0 + nb_ - k0)
            _descend_group(points, start, k0, m, group, lower, upper, span, periodic,
                           split_dim, split_value, child)
            for g in range(m):
                k = k0 + g
                leaf = group[g]
                out[k] = node_leaf[leaf] if leaf >= 0 else -1
                node = max(leaf, 0)  # a point with no box reads node 0 (code 1 below)
                for j in range(q):
                    i = (k - b0) * q + j
                    x[i] = _descent_coordinate(points[k, j], lower[j], upper[j], span[j],
                                               periodic[j])
                    a[i] = node_lower[node, j]
                    b[i] = node_upper[node, j]
        first = b0 * q
        if sides == UNROLLED_SIDES:  # a constant trip count: unrolled, branch-free
            for i in range(nb_ * q):
                flat[first + i] = _sides_code(x[i], a[i], b[i], UNROLLED_SIDES)
        else:
            for i in range(nb_ * q):
                flat[first + i] = _sides_code(x[i], a[i], b[i], sides)
        for k in range(b0, b0 + nb_):
            if out[k] < 0:
                for j in range(q):
                    codes[k, j] = 1


@nb.njit(inline="always", **_KERNEL)
def _base_cells(points: np.ndarray, lower: np.ndarray, widths: np.ndarray, span: np.ndarray,
                shape: np.ndarray, periodic: np.ndarray,
                saturate: bool) -> np.ndarray:  # pragma: no cover - compiled
    """The base-grid cell of every row of ``points`` (:func:`box_index_points`, -1 where it
    has none: non-finite, or outside under ``exit="exit"``)."""
    n, q = points.shape
    first = np.empty(n, dtype=np.int64)
    col = np.empty((q, 1))
    for k in range(n):
        for j in range(q):
            col[j, 0] = points[k, j]
        r = _box_index(col, 0, lower, widths, span, shape, periodic, saturate)
        first[k] = r if r >= 0 else -1
    return first


@nb.njit(**_KERNEL)
def tree_locate_points(points: np.ndarray, glower: np.ndarray, gwidths: np.ndarray,
                       gspan: np.ndarray, gshape: np.ndarray, gperiodic: np.ndarray,
                       saturate: bool, lower: np.ndarray, upper: np.ndarray, span: np.ndarray,
                       periodic: np.ndarray, split_dim: np.ndarray, split_value: np.ndarray,
                       child: np.ndarray, node_leaf: np.ndarray,
                       out: np.ndarray) -> None:  # pragma: no cover - compiled
    """:func:`tree_leaf_points` from the base cells this call finds itself
    (:func:`_base_cells`): the base grid's index and the descent in one pass of the threads,
    the points read while they are in cache."""
    first = _base_cells(points, glower, gwidths, gspan, gshape, gperiodic, saturate)
    tree_leaf_points(points, first, lower, upper, span, periodic, split_dim, split_value,
                     child, node_leaf, out)


@nb.njit(**_KERNEL)
def tree_locate_sides(points: np.ndarray, glower: np.ndarray, gwidths: np.ndarray,
                      gspan: np.ndarray, gshape: np.ndarray, gperiodic: np.ndarray,
                      saturate: bool, lower: np.ndarray, upper: np.ndarray, span: np.ndarray,
                      periodic: np.ndarray, split_dim: np.ndarray, split_value: np.ndarray,
                      child: np.ndarray, node_leaf: np.ndarray, node_lower: np.ndarray,
                      node_upper: np.ndarray, sides: int, out: np.ndarray,
                      codes: np.ndarray) -> None:  # pragma: no cover - compiled
    """:func:`tree_leaf_sides` from the base cells this call finds itself
    (:func:`_base_cells`), in one pass of the threads."""
    first = _base_cells(points, glower, gwidths, gspan, gshape, gperiodic, saturate)
    tree_leaf_sides(points, first, lower, upper, span, periodic, split_dim, split_value,
                    child, node_leaf, node_lower, node_upper, sides, out, codes)


@nb.njit(**_KERNEL)
def box_twins(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, bits: np.ndarray,
              M: int, w: int, box_step: int, control_step: int, hashed: bool,
              out: np.ndarray) -> None:  # pragma: no cover
    """``twin_of`` of a chunk of ``w`` boxes (:func:`lmcontrol.mdp.twins.twin_of`): row
    ``jj box_step + a control_step`` of the CSR ``(indptr, indices, data)`` is the row of
    control a at box jj, ``bits`` its data's bits. ``out[a, jj]`` is the smallest control
    whose row stores the
    same entries (a itself where none does): each row is compared entry by entry with every
    smaller control that is its own twin, of equal length and, with ``hashed``, of equal
    64-bit hash (so a collision costs a comparison, never a wrong twin)."""
    h = np.empty(M, dtype=np.uint64)
    length = np.empty(M, dtype=np.int64)
    mix0 = np.uint64(0x9E3779B97F4A7C15)
    mix1 = np.uint64(0xC2B2AE3D27D4EB4F)
    one = np.uint64(1)
    for jj in range(w):
        for a in range(M):
            r = jj * box_step + a * control_step
            length[a] = indptr[r + 1] - indptr[r]
            x = np.uint64(0)
            if hashed:
                for e in range(indptr[r], indptr[r + 1]):
                    t = bits[e] * mix0 + (np.uint64(indices[e]) + one) * mix1
                    x += t ^ (t >> np.uint64(29))
            h[a] = x
        for a in range(M):
            out[a, jj] = a
            ra = indptr[jj * box_step + a * control_step]
            for b in range(a):
                if out[b, jj] != b or h[b] != h[a] or length[b] != length[a]:
                    continue
                rb = indptr[jj * box_step + b * control_step]
                same = True
                for e in range(length[a]):
                    if indices[ra + e] != indices[rb + e] or data[ra + e] != data[rb + e]:
                        same = False
                        break
                if same:
                    out[a, jj] = b
                    break


@nb.njit(**_KERNEL)
def dominated_twins(twin: np.ndarray, G: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover
    """:func:`lmcontrol.mdp.twins.dominated` from the twins ``twin`` ``(M, n)`` and costs
    ``G``: ``out[a, j]`` where some other control b with ``twin[b, j] == twin[a, j]`` costs
    less at box j, or the same with a smaller index."""
    M, n = twin.shape
    for j in range(n):
        alone = True
        for a in range(M):
            if twin[a, j] != a:
                alone = False
                break
        for a in range(M):
            out[a, j] = False
        if alone:
            continue
        for a in range(M):
            for b in range(M):
                if b != a and twin[b, j] == twin[a, j] and (
                        G[b, j] < G[a, j] or (G[b, j] == G[a, j] and b < a)):
                    out[a, j] = True
                    break


@nb.njit(**_KERNEL)
def refine_images(images: np.ndarray, codes: np.ndarray, rows: np.ndarray, slots: np.ndarray,
                  o2n: np.ndarray, split_dim: np.ndarray, low: np.ndarray, high: np.ndarray,
                  group: int, out: np.ndarray, out_codes: np.ndarray, out_rows: np.ndarray,
                  moved: np.ndarray, stale: np.ndarray) -> None:  # pragma: no cover - compiled
    """The tracked images of a refinement (``kernels.refine_images``): row ``rows[r]`` of
    ``images`` ``(N, K)`` and ``codes`` ``(N, K, q)`` into row ``out_rows[r]`` of ``out`` and
    ``out_codes``, sample ``t`` of each (control, noise value) read from sample
    ``slots[r, t]`` (``K`` runs over (control, noise value, sample); a negative slot: -2, a
    point with no image yet), each box renumbered by ``o2n``; one in a box that was split
    (o2n < 0) goes to its half ``low`` or ``high`` by the code's next side along
    ``split_dim``, which is dropped, or is -2 where the code has no side left.
    ``moved[out_row, c // group]`` is set where an image was in a split box,
    ``stale[out_row]`` where one is -2."""
    q = codes.shape[2]
    S = slots.shape[1]
    for r in range(rows.size):
        src, dst = rows[r], out_rows[r]
        for g in range(images.shape[1] // S):  # (control, noise value), then its samples:
            for t in range(S):  # no division per entry
                c = g * S + t
                if slots[r, t] < 0:
                    out[dst, c] = -2
                    stale[dst] = True
                    for j in range(q):
                        out_codes[dst, c, j] = 1
                    continue
                e = g * S + slots[r, t]
                for j in range(q):
                    out_codes[dst, c, j] = codes[src, e, j]
                v = images[src, e]
                if v < 0:
                    out[dst, c] = -1
                    continue
                w = o2n[v]
                if w >= 0:
                    out[dst, c] = w
                    continue
                moved[dst, c // group] = True
                d = split_dim[v]
                code = np.int64(codes[src, e, d])
                if code < 2:
                    out[dst, c] = -2
                    stale[dst] = True
                    continue
                top = 1
                while (code >> (top + 1)) != 0:
                    top += 1
                out[dst, c] = high[v] if (code >> (top - 1)) & 1 else low[v]
                out_codes[dst, c, d] = (code & ((1 << (top - 1)) - 1)) | (1 << (top - 1))


@nb.njit(**_KERNEL)
def settle_points(points: np.ndarray, lower: np.ndarray, upper: np.ndarray, span: np.ndarray,
                  periodic: np.ndarray, saturate: bool,
                  code: np.ndarray) -> None:  # pragma: no cover - compiled
    """:meth:`Domain.settle` of the rows of ``points`` (in place) into ``code``: numpy's wrap
    ``lower + mod(v - lower, span)`` (:func:`_pymod`), its clip, and the same tests."""
    n, q = points.shape
    for k in range(n):
        finite = True
        inside = True
        for j in range(q):
            v = points[k, j]
            if periodic[j]:
                v = lower[j] + _pymod(v - lower[j], span[j])
                points[k, j] = v
            elif not (lower[j] <= v <= upper[j]):
                inside = False
                if saturate:  # np.clip: NaN stays NaN
                    if v < lower[j]:
                        points[k, j] = lower[j]
                    elif v > upper[j]:
                        points[k, j] = upper[j]
            finite &= math.isfinite(v)
        code[k] = 0 if finite and inside else (1 if finite else 2)


# ---------------------------------------------------------------------------- templates
FIELD = None  # replaced by the vector field in every specialized copy
FLOW = None  # replaced by the specialized RK4 flow
PFIELD = None  # replaced by the field compiled for the point flow (point_field)
POINTS = None  # replaced by the specialized point flow (or _no_points)
Q = D = P = 0  # replaced by the state, control and noise dimensions of the point flow


@nb.njit(inline="always", **_KERNEL)
def _stage(t: np.ndarray, x: np.ndarray, c: float, k: np.ndarray) -> None:  # pragma: no cover
    """``t = x + c k`` (an RK4 stage point), elementwise."""
    q, B = x.shape
    for j in range(q):
        for i in range(B):
            t[j, i] = x[j, i] + c * k[j, i]


def _rk4_template(x, u, xi, h, substeps):  # pragma: no cover - compiled
    """``substeps`` classical RK4 steps of ``FIELD`` on the points ``x`` (q, B), in place.

    The operations and their order are those of :func:`lmcontrol.model.systems.rk4`:
    ``x + (0.5 h) k1``, ``x + (0.5 h) k2``, ``x + h k3``, ``x + (h / 6)(((k1 + 2 k2) + 2 k3) +
    k4)``.
    """
    q, B = x.shape
    t = np.empty((q, B))
    k1 = np.empty((q, B))
    k2 = np.empty((q, B))
    k3 = np.empty((q, B))
    k4 = np.empty((q, B))
    hh = 0.5 * h
    h6 = h / 6.0
    for _ in range(substeps):
        FIELD(x, u, xi, k1)
        _stage(t, x, hh, k1)
        FIELD(t, u, xi, k2)
        _stage(t, x, hh, k2)
        FIELD(t, u, xi, k3)
        _stage(t, x, h, k3)
        FIELD(t, u, xi, k4)
        for j in range(q):
            for c in range(B):
                x[j, c] = x[j, c] + h6 * (k1[j, c] + 2.0 * k2[j, c] + 2.0 * k3[j, c]
                                          + k4[j, c])


def _rk4_points_template(x, u, xi, h, substeps):  # pragma: no cover - compiled
    """The point flow of ``_rk4_template`` on the points ``x (q, B)``, each with its control
    ``u[:, i]`` and noise ``xi[:, i]``: the same operations in the same order, one point at a
    time on stack vectors of the constant lengths ``Q``, ``D``, ``P``. Returns whether every
    image is finite (if not, the caller integrates the block again with ``FLOW``)."""
    B = x.shape[1]
    xs = stack_vector(Q)
    t = stack_vector(Q)
    k1 = stack_vector(Q)
    k2 = stack_vector(Q)
    k3 = stack_vector(Q)
    k4 = stack_vector(Q)
    us = stack_vector(D)
    xv = stack_vector(P)
    hh = 0.5 * h
    h6 = h / 6.0
    for _ in range(substeps):
        for i in range(B):
            for j in range(D):
                us[j] = u[j, i]
            for j in range(P):
                xv[j] = xi[j, i]
            for j in range(Q):
                xs[j] = x[j, i]
            PFIELD(xs, us, xv, k1)
            for j in range(Q):
                t[j] = xs[j] + hh * k1[j]
            PFIELD(t, us, xv, k2)
            for j in range(Q):
                t[j] = xs[j] + hh * k2[j]
            PFIELD(t, us, xv, k3)
            for j in range(Q):
                t[j] = xs[j] + h * k3[j]
            PFIELD(t, us, xv, k4)
            for j in range(Q):
                x[j, i] = xs[j] + h6 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    return _all_finite(x)


@nb.njit(inline="always", **_KERNEL)
def _all_finite(x: np.ndarray) -> bool:  # pragma: no cover - compiled
    ok = True
    q, B = x.shape
    for j in range(q):
        for i in range(B):
            ok &= math.isfinite(x[j, i])
    return ok


@nb.njit(inline="always", **_KERNEL)
def _no_points(x: np.ndarray, u: np.ndarray, xi: np.ndarray, h: float,
               substeps: int) -> bool:  # pragma: no cover - compiled
    """The point flow of a field that does not compile for scalars: none (use ``FLOW``)."""
    return False


@nb.njit(inline="always", **_KERNEL)
def _nan_flow(x: np.ndarray, u: np.ndarray, xi: np.ndarray, h: float,
              substeps: int) -> None:  # pragma: no cover - compiled
    """The ``FLOW`` of the point kernels: NaN for every point of a block the point flow could
    not integrate, which sends that block to the array kernels (:mod:`lmcontrol.kernels`
    integrates it again there). The array flow is thus compiled only where it is needed."""
    q, B = x.shape
    for j in range(q):
        for i in range(B):
            x[j, i] = np.nan


def _flow_points_template(x, u, xi, h, substeps, block, out):  # pragma: no cover - compiled
    """``out[k] = FLOW(x[k], u[k], xi[k])`` for every point (rows), block by block; returns
    the number of blocks the point flow could not integrate (``FLOW`` did them)."""
    n, q = x.shape
    d = u.shape[1]
    p = xi.shape[1]
    nblocks = (n + block - 1) // block
    failed = 0
    for b in range(nblocks):
        k0 = b * block
        k1_ = min(k0 + block, n)
        B = k1_ - k0
        xs = np.empty((q, B))
        us = np.empty((d, B))
        xis = np.empty((p, B))
        for c in range(B):
            for j in range(d):
                us[j, c] = u[k0 + c, j]
            for j in range(p):
                xis[j, c] = xi[k0 + c, j]
        for c in range(B):
            for j in range(q):
                xs[j, c] = x[k0 + c, j]
        if not POINTS(xs, us, xis, h, substeps):
            failed += 1
            for c in range(B):
                for j in range(q):
                    xs[j, c] = x[k0 + c, j]
            FLOW(xs, us, xis, h, substeps)
        for c in range(B):
            for j in range(q):
                out[k0 + c, j] = xs[j, c]
    return failed


def specialize(template: Callable[..., object], suffix: str, **inject: object) -> object:
    """A compiled copy of ``template`` whose globals also hold ``inject`` (e.g. ``FIELD``).

    The copy's qualified name carries ``suffix`` (the field's digest), so numba's on-disk cache
    keeps one entry per field and never serves one field's kernel for another.
    """
    assert isinstance(template, types.FunctionType)  # the templates are plain functions
    glb = dict(template.__globals__)
    glb.update(inject)
    fn = types.FunctionType(template.__code__, glb, f"{template.__name__}__{suffix}",
                            template.__defaults__, None)
    fn.__qualname__ = fn.__name__
    fn.__module__ = template.__module__
    fn.__doc__ = template.__doc__
    return nb.njit(**_KERNEL)(fn)


#: Vector iterations that LLVM's loop vectorizer interleaves in the flow kernels' loops. The
#: point flow is one long dependent chain per point (four field evaluations per substep), so
#: with one vector of points per iteration the core waits on latencies; four independent
#: vectors, interleaved instruction by instruction, keep its pipelines busy
#: (benchmarks/bench_build.py measures the kernels). The points are independent, so the images
#: are bit for bit those of one vector per iteration.
INTERLEAVE = 4
_INTERLEAVE_OPTION = "-force-vector-interleave"


def compile_interleaved(kernel: Any, args: tuple[object, ...]) -> None:
    """Compile ``kernel`` for ``args`` (or load it from numba's disk cache) with
    :data:`INTERLEAVE`: LLVM's option is global, so it is set under numba's compiler lock for
    this compilation alone and reset to LLVM's default (0: its own cost model) after it."""
    if kernel.overloads:  # its one specialization (see ensure_compiled)
        return
    sig = tuple(nb.typeof(a) for a in args)
    with global_compiler_lock:
        llvm.set_option("lmcontrol", f"{_INTERLEAVE_OPTION}={INTERLEAVE}")
        try:
            kernel.compile(sig)
        finally:
            llvm.set_option("lmcontrol", f"{_INTERLEAVE_OPTION}=0")


def ensure_compiled(kernel: Any, args: tuple[object, ...]) -> None:
    """Compile ``kernel`` for ``args`` (or load it from numba's disk cache) in the calling
    thread, before :mod:`lmcontrol.kernels` runs it in several threads, unless it has its
    specialization already: its inputs come with one type each (:func:`lmcontrol.kernels._ro`),
    and typing the arguments of every call costs more than a small kernel (should other types
    come, the call compiles them)."""
    if not kernel.overloads:
        kernel.compile(tuple(nb.typeof(a) for a in args))


def flow_kernels(field: Callable[..., object], suffix: str,
                 dims: tuple[int, int, int] | None = None) -> tuple[object, object]:
    """``(flow, flow_points)`` compiled for one vector field: on the point flow
    for a field on ``dims = (q, d, p)`` (state, control, noise dimensions; a block it cannot
    integrate comes back NaN, and ``flow`` is :func:`_nan_flow`), or on the array flow alone
    (``dims=None``)."""
    block: object  # the point flow, compiled
    flow: object  # the array flow, compiled
    if dims is None:
        block = _no_points
        flow = specialize(_rk4_template, suffix, FIELD=field)
    else:
        flow = _nan_flow
        q, d, p = dims
        pfield = point_field(getattr(field, "py_func", field))
        suffix = f"{suffix}_p{q}_{d}_{p}"
        consts = {"PFIELD": pfield, "Q": q, "D": d, "P": p}
        block = specialize(_rk4_points_template, suffix, **consts)
    points = specialize(_flow_points_template, suffix, FLOW=flow, POINTS=block)
    return flow, points


# ---------------------------------------------------------------------------- assembly
@nb.njit(**_KERNEL)
def assemble_rows(idx: np.ndarray, probs: np.ndarray, counts: np.ndarray, cols: np.ndarray,
                  vals: np.ndarray) -> None:  # pragma: no cover - compiled
    """Ulam rows of a box range from the box of every image, ``idx[i, l, s]`` (< 0: dropped).

    Row i gets, for every distinct column j among its images, ``(sum of probs[l] over its
    images in box j, added in (l, s) order) / S``, into ``counts, cols, vals``: row i's
    entries are ``cols[i, :counts[i]]`` (sorted) and ``vals[i, :counts[i]]`` (``cols`` and
    ``vals`` have ``L * S`` columns). Memory: the box range times the ``L * S`` images of a
    box, never the whole grid.
    """
    n, L, S = idx.shape
    for i in range(n):
        k = 0
        for l in range(L):
            w = probs[l]
            for s in range(S):
                j = idx[i, l, s]
                if j < 0:
                    continue
                pos = -1
                for t in range(k):
                    if cols[i, t] == j:
                        pos = t
                        break
                if pos < 0:
                    cols[i, k] = j
                    vals[i, k] = w
                    k += 1
                else:
                    vals[i, pos] += w
        # insertion sort by column (k <= L * S is small)
        for a in range(1, k):
            cj = cols[i, a]
            vj = vals[i, a]
            b = a - 1
            while b >= 0 and cols[i, b] > cj:
                cols[i, b + 1] = cols[i, b]
                vals[i, b + 1] = vals[i, b]
                b -= 1
            cols[i, b + 1] = cj
            vals[i, b + 1] = vj
        for a in range(k):
            vals[i, a] = vals[i, a] / S
        counts[i] = k


@nb.njit(**_KERNEL)
def pack_rows(counts: np.ndarray, cols: np.ndarray, vals: np.ndarray, starts: np.ndarray,
              out_cols: np.ndarray, out_vals: np.ndarray) -> None:  # pragma: no cover
    """Row i's entries ``cols[i, :counts[i]]``, ``vals[i, :counts[i]]`` (:func:`assemble_rows`)
    into ``out_cols`` and ``out_vals`` from position ``starts[i]`` on (the CSR arrays)."""
    for i in range(counts.size):
        p = starts[i]
        for t in range(counts[i]):
            out_cols[p + t] = cols[i, t]
            out_vals[p + t] = vals[i, t]


@nb.njit(**_KERNEL)
def merge_rows(a_ptr: np.ndarray, a_idx: np.ndarray, a_val: np.ndarray, o2n: np.ndarray,
               reuse: np.ndarray, b_ptr: np.ndarray, b_idx: np.ndarray, b_val: np.ndarray,
               fresh: np.ndarray, out_ptr: np.ndarray, out_idx: np.ndarray,
               out_val: np.ndarray) -> None:  # pragma: no cover
    """The CSR arrays of a refined model's matrix (:func:`lmcontrol.kernels.merge_rows`): row
    ``o2n[r]`` is the old row r (``r`` in ``reuse``) with its columns renumbered by ``o2n``,
    row ``fresh[k]`` the new row k without its explicit zeros, in their stored order;
    ``out_ptr`` (zeros, ``N + 1``) becomes the row pointer."""
    N = out_ptr.size - 1
    for t in range(reuse.size):
        r = reuse[t]
        out_ptr[o2n[r] + 1] = a_ptr[r + 1] - a_ptr[r]
    for k in range(fresh.size):
        c = 0
        for s in range(b_ptr[k], b_ptr[k + 1]):
            if b_val[s] != 0.0:
                c += 1
        out_ptr[fresh[k] + 1] = c
    for i in range(N):
        out_ptr[i + 1] += out_ptr[i]
    for t in range(reuse.size):
        r = reuse[t]
        p = out_ptr[o2n[r]]
        for s in range(a_ptr[r], a_ptr[r + 1]):
            out_idx[p] = o2n[a_idx[s]]
            out_val[p] = a_val[s]
            p += 1
    for k in range(fresh.size):
        p = out_ptr[fresh[k]]
        for s in range(b_ptr[k], b_ptr[k + 1]):
            if b_val[s] != 0.0:
                out_idx[p] = b_idx[s]
                out_val[p] = b_val[s]
                p += 1


@nb.njit(**_KERNEL)
def chain_counts(indptr: np.ndarray, indices: np.ndarray, keep: np.ndarray, colmap: np.ndarray,
                 outside: np.ndarray, live: np.ndarray) -> None:  # pragma: no cover
    """Of each row ``keep[j]`` of one CSR block, the stored entries in the columns ``colmap``
    marks -1 (``outside[j]``) and in the others (``live[j]``)."""
    for j in range(keep.size):
        r = keep[j]
        c = 0
        for s in range(indptr[r], indptr[r + 1]):
            if colmap[indices[s]] >= 0:
                c += 1
        live[j] = c
        outside[j] = indptr[r + 1] - indptr[r] - c


@nb.njit(**_KERNEL)
def chain_rows(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, keep: np.ndarray,
               colmap: np.ndarray, starts: np.ndarray, out_idx: np.ndarray,
               out_val: np.ndarray) -> None:  # pragma: no cover
    """Row ``keep[j]`` of one CSR block without its entries in the columns ``colmap`` marks
    -1, the others' columns numbered by ``colmap``, in their stored order, from position
    ``starts[j]`` of ``out_idx`` and ``out_val``."""
    for j in range(keep.size):
        r = keep[j]
        p = starts[j]
        for s in range(indptr[r], indptr[r + 1]):
            c = colmap[indices[s]]
            if c >= 0:
                out_idx[p] = c
                out_val[p] = data[s]
                p += 1


@nb.njit(**_KERNEL)
def transition_checks(indptr: np.ndarray, data: np.ndarray
                      ) -> tuple[int, int, int, float]:  # pragma: no cover
    """:func:`lmcontrol.kernels.transition_checks` in one pass: the first entry that is not
    finite (-1 where none is), the first smallest entry, the first row of the largest sum and
    that sum, each row summed in its stored order from 0."""
    bad = -1
    low = 0
    top = 0
    best = -np.inf
    for i in range(indptr.size - 1):
        acc = 0.0
        for s in range(indptr[i], indptr[i + 1]):
            x = data[s]
            if bad < 0 and not np.isfinite(x):
                bad = s
            if x < data[low]:
                low = s
            acc += x
        if acc > best:
            best = acc
            top = i
    return bad, low, top, best


# ---------------------------------------------------------------------------- Bellman sweep
@nb.njit(**_KERNEL)
def bellman_sweep(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, G1: np.ndarray,
                  V: np.ndarray, gamma: float, box_step: int, control_step: int, j0: int,
                  j1: int, TV: np.ndarray, u: np.ndarray) -> None:  # pragma: no cover
    """``TV[j] = min_a G1[a, j] + gamma (P_a V)_j`` and ``u[j]`` its first argmin for the
    boxes ``j0 <= j < j1``, where row j of ``P_a`` is the CSR's row ``j box_step + a
    control_step``: ``(M, 1)`` for the box-major stack (a box's rows adjacent in memory),
    ``(1, n)`` for the control-major one (``P_0`` over ``P_1`` ...); each product is summed in
    the row's stored order from 0, as scipy's CSR product does."""
    M = G1.shape[0]
    for j in range(j0, j1):
        best = np.inf
        arg = 0
        for a in range(M):
            r = j * box_step + a * control_step
            acc = 0.0
            for k in range(indptr[r], indptr[r + 1]):
                acc += data[k] * V[indices[k]]
            q = G1[a, j] + gamma * acc
            if q < best:
                best = q
                arg = a
        TV[j] = best
        u[j] = arg


# ------------------------------------------------------------------- transposed product
@nb.njit(**_KERNEL)
def add_transposed(indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, x: np.ndarray,
                   out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``out += A' x`` for the CSR ``A``: row r's entries, rows in order, each added into
    ``out`` as ``out[c] += A[r, c] x[r]``, the order of scipy's CSC product (``A.T @ x``)
    from ``out``'s values. Serial (each entry of ``out`` gathers from many rows)."""
    for r in range(indptr.size - 1):
        xr = x[r]
        for k in range(indptr[r], indptr[r + 1]):
            out[indices[k]] += data[k] * xr
