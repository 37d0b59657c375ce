"""One block of the Ulam build: the images of a range of boxes' sample points under every
control and noise value, and their sparse rows (the paper's ``P_{a,l}[i, j]``, row i = from box
i). :func:`lmcontrol.discretize` (:mod:`lmcontrol.model.ulam`) runs the blocks in this process,
:mod:`lmcontrol.model.distributed` on a Dask cluster; both call :func:`ulam_block`, so a build
is the same wherever its blocks run.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .. import kernels
from ..errors import InputError
from ..validation import check_choice
from .grid import BoxGrid, check_exit
from .systems.base import ControlledSystem, QuadraticCost

__all__ = ["ulam_block", "UlamBlock", "ENGINES", "resolve_engine", "CHUNK_SAMPLES",
           "NotCompilable"]


#: Engines of the build: ``"auto"`` picks ``"compiled"`` where it applies.
ENGINES = ("auto", "compiled", "numpy")
#: Images per block of the build (boxes per block = this / (L * S)).
CHUNK_SAMPLES = 2**19


def resolve_engine(engine: str, system: ControlledSystem) -> str:
    """``"compiled"`` or ``"numpy"`` for ``engine`` (``"auto"``: compiled when the system is an
    RK4 flow and numba is installed)."""
    check_choice("engine", engine, ENGINES)
    can = system.flow is not None and kernels.numba_available()
    if engine == "compiled" and not can:
        why = ("numba is not installed (pip install numba)" if system.flow is not None
               else "the system's map is its own step function, not an RK4Flow of a vector "
               "field (build it with ControlledSystem.from_vector_field)")
        raise InputError("engine", engine, f"The compiled engine needs {why}; use "
                         "engine='numpy' or 'auto'.", problem="compiled engine unavailable")
    if engine == "auto":
        return "compiled" if can else "numpy"
    return engine


@dataclass(frozen=True)
class UlamBlock:
    """The sparse rows and costs of boxes ``lo..hi-1`` for the listed controls.

    Attributes
    ----------
    lo, hi
        The box range (rows).
    controls
        The control indices a of the rows below, in order.
    rows
        One ``(indptr, indices, data)`` per control: CSR rows of ``P[a][lo:hi]`` (global
        column indices; ``indptr`` starts at 0).
    G
        ``(len(controls), hi - lo)`` costs ``G[a, lo:hi]``.
    noise_rows
        Per control, one ``(indptr, indices, data)`` per noise value (``P_{a,l}[lo:hi]``), or
        None when not asked for.
    images
        ``(hi - lo, len(controls), L, S)`` int32: the box of every sample's image under every
        control and noise value (-1 where lost), or None when not asked for (the tree build's
        tracked images, :func:`lmcontrol.model.tree_build.discretize_tracked`).
    codes
        ``(hi - lo, len(controls), L, S, q)`` uint8: the sides of every image in the next
        bisections of its box (:meth:`~lmcontrol.model.partition.TreePartition.locate`),
        kept with the images of a tree, else None.
    """

    lo: int
    hi: int
    controls: tuple[int, ...]
    rows: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]
    G: np.ndarray
    noise_rows: tuple[tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...], ...] | None = None
    images: np.ndarray | None = None
    codes: np.ndarray | None = None


def _nonfinite(what: str, values: np.ndarray, a: int, l: int, box: int, xi: np.ndarray,
               grid: BoxGrid) -> InputError:
    centre = np.array2string(grid.centers([box])[0], precision=4)
    return InputError(
        f"system.{'step' if what == 'image' else 'cost'}",
        np.asarray(values).tolist(),
        f"The {what} is not finite for control {a}, noise value {l} "
        f"(xi = {np.asarray(xi).tolist()}), box {box} (centre {centre}). Check the map for "
        "overflow or division by zero on the domain, or shrink the domain.",
        problem=f"non-finite {what}",
    )


def _numpy_images(system: ControlledSystem, grid: BoxGrid, points: np.ndarray,
                  rows: tuple[int, int, int], a: int, noise_idx: np.ndarray, exit: str
                  ) -> np.ndarray:
    """The numpy engine's ``(hi - lo, L', S)`` box indices (the reference) for
    ``rows = (lo, hi, first)``: ``points[k]`` are the samples of box ``first + k``, and rows
    ``lo..hi`` of them are mapped."""
    lo, hi, _ = rows
    cols = grid.index(_numpy_flow(system, grid, points, rows, a, noise_idx), exit=exit)
    return cols.reshape(noise_idx.size, hi - lo, points.shape[1]).transpose(1, 0, 2)


def _numpy_flow(system: ControlledSystem, grid: BoxGrid, points: np.ndarray,
                rows: tuple[int, int, int], a: int, noise_idx: np.ndarray) -> np.ndarray:
    """The numpy engine's images of :func:`_numpy_images`, ``(L' * (hi - lo) * S, q)`` in
    (noise value, box, sample) order, checked finite."""
    lo, hi, first = rows
    nb, S, q = hi - lo, points.shape[1], points.shape[2]
    X = points[lo:hi].reshape(nb * S, q)
    xis = system.noise.values[noise_idx]
    Lc = xis.shape[0]
    XL = np.tile(X, (Lc, 1))
    XiL = np.repeat(xis, nb * S, axis=0)
    u = np.broadcast_to(system.controls[a], (XL.shape[0], system.control_dim))
    Y = np.asarray(system.step(XL, u, XiL), dtype=float)
    if Y.shape != XL.shape:
        raise InputError("system.step", Y.shape,
                         f"step must return an array of shape (n, {q}).")
    ok = np.all(np.isfinite(Y), axis=1)
    if not ok.all():
        k = int(np.argmin(ok))
        l = int(noise_idx[k // (nb * S)])
        raise _nonfinite("image", Y[k], a, l, first + lo + (k % (nb * S)) // S,
                         system.noise.values[l], grid)
    return Y


class NotCompilable(InputError):
    """numba cannot compile the system's vector field (the numpy engine still runs it)."""


def _not_compilable(system: ControlledSystem, error: Exception) -> NotCompilable:
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(error))
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    skip = ("Failed in", "File ", "During:", "<source elided>", "^")
    why = next((line for line in lines if not line.startswith(skip)), lines[0] if lines else "")
    where = next((line for line in lines if line.startswith("File ")
                  and "lmcontrol" not in line), "")
    return NotCompilable(
        "engine", "compiled",
        f"numba cannot compile the vector field of {system.name!r}: {why[:200]}"
        f"{' (' + where.rstrip(':') + ')' if where else ''}. Write the field with arithmetic "
        "and numpy functions only (see lmcontrol.kernels), or pass engine='numpy'.",
        problem="the vector field does not compile")


def _compiled_images(system: ControlledSystem, grid: BoxGrid, points: np.ndarray,
                     rows: tuple[int, int, int], a: int, noise_idx: np.ndarray, exit: str
                     ) -> np.ndarray:
    """The compiled engine's box indices, as :func:`_numpy_images`."""
    lo, hi, first = rows
    flow = system.flow
    assert flow is not None
    xis = system.noise.values[noise_idx]
    try:
        idx = kernels.image_boxes(flow.vector_field, points, lo, hi, system.controls[a], xis,
                                  flow.dt, flow.substeps, grid, exit)
    except Exception as e:
        from numba.core.errors import NumbaError

        if isinstance(e, NumbaError):
            raise _not_compilable(system, e) from e
        raise
    bad = idx == -2
    if bad.any():
        i, l, s = (int(v[0]) for v in np.nonzero(bad))
        y = system.step(points[lo + i, s][None, :], system.controls[a][None, :],
                        xis[l][None, :])[0]
        raise _nonfinite("image", y, a, int(noise_idx[l]), first + lo + i, xis[l], grid)
    return idx


def _numpy_rows(idx: np.ndarray, probs: np.ndarray, N: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reference assembly: entry ``(i, j)`` is the sum of ``probs[l]`` over the images of
    box i in box j, added one by one in ``(l, s)`` order, divided by S.

    The probabilities are summed first and divided by S once, so that counts stay exact (ten
    points of weight 1/10 would not sum to exactly one). The order of the additions is fixed
    (a stable sort, then :func:`numpy.add.at`, which adds in order), so the compiled assembly
    can reproduce it exactly; with unequal probabilities (Case 2) the order matters in the last
    bit.
    """
    nb, L, S = idx.shape
    cols = idx.transpose(1, 0, 2).ravel()
    rows = np.tile(np.repeat(np.arange(nb, dtype=np.int64), S), L)
    weights = np.repeat(probs, nb * S)
    entries = _sorted_entries(rows, cols, nb, N)
    vals = np.zeros(entries.indices.size)
    np.add.at(vals, entries.group, weights[entries.pick])
    return entries.indptr, entries.indices, vals / S


@dataclass(frozen=True)
class _Entries:
    """Entries ``(rows[k], cols[k])`` with ``cols[k] >= 0``, sorted by (row, column) with a
    stable sort: ``pick`` indexes them in sorted order, ``group[t]`` is the distinct (row,
    column) of entry ``pick[t]``, and ``indptr``, ``indices`` are the CSR pattern of the
    distinct ones."""

    pick: np.ndarray
    group: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray


def _sorted_entries(rows: np.ndarray, cols: np.ndarray, nb: int, N: int) -> _Entries:
    """Sort and dedupe the entries of ``nb`` rows of an ``N``-column matrix (negative columns
    dropped); the one sort of the serial assembly and of a distributed chunk's counts."""
    pick = np.flatnonzero(cols >= 0)
    key = rows[pick] * N + cols[pick]
    order = np.argsort(key, kind="stable")
    key, pick = key[order], pick[order]
    indptr = np.zeros(nb + 1, dtype=np.int64)
    if key.size == 0:
        return _Entries(pick, np.zeros(0, dtype=np.int64), indptr, np.zeros(0, dtype=np.int64))
    first = np.empty(key.size, dtype=bool)
    first[0] = True
    np.not_equal(key[1:], key[:-1], out=first[1:])
    group = np.cumsum(first) - 1
    ukey = key[first]
    np.cumsum(np.bincount(ukey // N, minlength=nb), out=indptr[1:])
    return _Entries(pick, group, indptr, ukey % N)


def _costs(system: ControlledSystem, grid: BoxGrid, points: np.ndarray, lo: int, hi: int,
           controls: Sequence[int], first: int = 0) -> np.ndarray:
    """``G[controls, lo:hi]``: the stage cost averaged over each box's samples and the noise
    (numpy, the one definition of the cost; sums in (l, s) order, as :func:`np.bincount`).
    The states, noise values, rows and weights are laid out once for all the controls."""
    nb, S, q = hi - lo, points.shape[1], points.shape[2]
    noise = system.noise
    L = noise.n_values
    X = points[lo:hi].reshape(nb * S, q)
    XL = np.tile(X, (L, 1))
    XiL = np.repeat(noise.values, nb * S, axis=0)
    rows = np.tile(np.repeat(np.arange(nb), S), L)
    weights = np.repeat(noise.probs, nb * S)
    G = np.empty((len(controls), nb))
    quad = _rowwise_quadratic(system.cost)
    state = None if quad is None else np.tile(quad.state_part(X), L)
    for k, a in enumerate(controls):
        if quad is not None and state is not None:  # the same floats, the state part once
            u1 = np.asarray(system.controls[a], dtype=float).reshape(1, -1)
            cost = state + quad.control_part(u1)[0]
        else:
            u = np.broadcast_to(system.controls[a], (XL.shape[0], system.control_dim))
            cost = np.asarray(system.cost(XL, u, XiL), dtype=float).reshape(-1)
        if cost.shape != (XL.shape[0],):
            raise InputError("system.cost", cost.shape, "cost must return one value per point.")
        ok = np.isfinite(cost)
        if not ok.all():
            i = int(np.argmin(ok))
            l = i // (nb * S)
            raise _nonfinite("cost", cost[i:i + 1], a, l, first + lo + (i % (nb * S)) // S,
                             noise.values[l], grid)
        G[k] = np.bincount(rows, weights=weights * cost, minlength=nb) / S
    return G


def _rowwise_quadratic(cost: object) -> QuadraticCost | None:
    """``cost`` where it is a :class:`QuadraticCost` with scalar or diagonal weights (each
    row's value is then its own elementwise products summed along the row, the same floats on
    any number of rows, and the noise does not enter: :func:`_costs` evaluates the state part
    once per block and the control part once per control); else None."""
    if isinstance(cost, QuadraticCost) and np.ndim(cost.Q) < 2 and np.ndim(cost.R) < 2:
        return cost
    return None


def ulam_block(
    system: ControlledSystem,
    grid: BoxGrid,
    points: np.ndarray,
    lo: int,
    hi: int,
    controls: Sequence[int] | None = None,
    *,
    exit: str = "saturate",
    engine: str = "auto",
    keep_noise_matrices: bool = False,
    first: int = 0,
) -> UlamBlock:
    """The Ulam rows and costs of boxes ``lo..hi-1`` for some controls (one unit of a build).

    Parameters
    ----------
    system
        The system.
    grid
        The partition.
    points
        Sample points (:meth:`BoxGrid.sample_points`): ``points[k]`` are the ``S`` samples of
        box ``first + k``; the rows of boxes lo..hi-1 are used. Either all ``(N, S, q)``
        (``first=0``) or only a range's (``sample_points(..., boxes=(first, hi))``, as a
        worker of a distributed build holds them).
    lo, hi
        The box range.
    controls
        Control indices (default all). Noise values in ``system.control_free_noise`` are
        integrated once for all of them.
    exit
        Exit rule (see :func:`discretize`).
    engine
        ``"auto"``, ``"compiled"`` or ``"numpy"``.
    keep_noise_matrices
        Also return the per-noise rows ``P_{a,l}[lo:hi]``.
    first
        The box of ``points[0]``.

    Returns
    -------
    UlamBlock
    """
    check_exit(exit)
    eng = resolve_engine(engine, system)
    N = grid.n_boxes
    lo, hi, first = _block_range(grid, points, lo, hi, first)
    ctrl = _block_controls(controls, system.n_controls)
    lo, hi = lo - first, hi - first  # rows of points from here on
    noise = system.noise
    L = noise.n_values
    images = _compiled_images if eng == "compiled" else _numpy_images

    def images_of(a: int, which: np.ndarray) -> np.ndarray:
        return images(system, grid, points, (lo, hi, first), a, which, exit)

    free = _control_free_values(system)
    dep = np.array([l for l in range(L) if l not in set(free.tolist())], dtype=np.int64)
    shared = images_of(ctrl[0], free) if free.size and ctrl else None
    rows, noise_rows = [], []
    for a in ctrl:
        idx = _merged(shared, free, images_of(a, dep) if dep.size else None, dep,
                      (hi - lo, L, points.shape[1]))
        rows.append(_assemble(idx, noise.probs, N, eng))
        if keep_noise_matrices:
            one = np.ones(1)
            noise_rows.append(tuple(_assemble(idx[:, l:l + 1], one, N, eng) for l in range(L)))
    G = _costs(system, grid, points, lo, hi, ctrl, first)
    return UlamBlock(first + lo, first + hi, ctrl, tuple(rows), G,
                     tuple(noise_rows) if keep_noise_matrices else None)


def _block_range(grid: BoxGrid, points: np.ndarray, lo: int, hi: int, first: int
                 ) -> tuple[int, int, int]:
    """``lo, hi, first`` as ints, refused unless the box range lies in the grid and in the
    sample points given."""
    N = grid.n_boxes
    lo, hi = int(lo), int(hi)
    first = int(first)
    if not 0 <= lo <= hi <= N:
        raise InputError("lo/hi", (lo, hi), f"Give a box range within 0..{N}.")
    if points.ndim != 3 or points.shape[2] != grid.dim or not (
            0 <= first <= lo and hi <= first + points.shape[0]):
        raise InputError("points", points.shape, f"Give the (N, S, q) = ({N}, S, {grid.dim}) "
                         "sample points of grid.sample_points, or those of a box range "
                         f"holding {lo}..{hi - 1} with first= its first box.")
    return lo, hi, first


def _block_controls(controls: Sequence[int] | None, M: int) -> tuple[int, ...]:
    ctrl = tuple(range(M)) if controls is None else tuple(int(a) for a in controls)
    if any(a < 0 or a >= M for a in ctrl):
        raise InputError("controls", ctrl, f"Give control indices in 0..{M - 1}.")
    return ctrl


def _control_free_values(system: ControlledSystem) -> np.ndarray:
    """The noise values (indices, ascending as declared) that erase the control
    (``system.control_free_noise``): their images are the same under every control, so the
    build maps them once, under control 0."""
    L = system.noise.n_values
    return np.array([l for l in system.control_free_noise if l < L], dtype=np.int64)


def _merged(shared: np.ndarray | None, free: np.ndarray, part: np.ndarray | None,
            dep: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    """One control's ``(nb, L, S)`` images from those of the control-free noise values
    (``shared``, computed once per block) and its own (``part``, noise values ``dep``)."""
    if shared is None:
        assert part is not None
        return part
    idx = np.empty(shape, dtype=np.int64)
    idx[:, free] = shared
    if part is not None:
        idx[:, dep] = part
    return idx


def _assemble(idx: np.ndarray, probs: np.ndarray, N: int, engine: str
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The CSR rows of images ``idx`` weighted by ``probs`` (the engine's assembly)."""
    if engine == "compiled":
        return kernels.assemble(idx, probs)
    return _numpy_rows(np.asarray(idx, dtype=np.int64), probs, N)


def _check_control_free(system: ControlledSystem, grid: BoxGrid, points: np.ndarray,
                        exit: str) -> None:
    """Refuse a ``control_free_noise`` claim that the map contradicts on sample points."""
    if not system.control_free_noise or system.n_controls < 2:
        return
    nb = min(grid.n_boxes, 64)
    S, q = points.shape[1], points.shape[2]
    X = points[:nb].reshape(nb * S, q)
    M = system.n_controls
    for l in system.control_free_noise:
        XM = np.tile(X, (M, 1))
        u = np.repeat(system.controls, nb * S, axis=0)
        xi = np.broadcast_to(system.noise.values[l], (XM.shape[0], system.noise.dim))
        Y = np.asarray(system.step(XM, u, xi), dtype=float).reshape(M, nb * S, q)
        if not np.array_equal(Y, np.broadcast_to(Y[:1], Y.shape), equal_nan=True):
            raise InputError("system.control_free_noise", system.control_free_noise,
                             f"Under noise value {l} (xi = {system.noise.values[l].tolist()}) "
                             "the map's images depend on the control; list only noise values "
                             "that erase the input.", problem="the control matters")


def _drop_zeros(rows: tuple[np.ndarray, np.ndarray, np.ndarray]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR rows ``(indptr, indices, data)`` without their explicit zeros (a noise value of
    probability 0); the rows themselves where they have none."""
    indptr, indices, data = rows
    zero = data == 0
    if not zero.any():
        return rows
    keep = ~zero
    kept = np.zeros(data.size + 1, dtype=np.int64)  # entries kept before each position
    np.cumsum(keep, out=kept[1:])
    return kept[indptr].astype(indptr.dtype, copy=False), indices[keep], data[keep]
