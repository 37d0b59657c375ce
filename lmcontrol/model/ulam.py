"""Set-oriented (Ulam) discretization: transfer matrices and expected costs of a system.

For every control u^a and noise value xi^l the map is applied to the sample points of every box;
``P_{a,l}[i, j]`` is the fraction of box i's points that land in box j (row-stochastic, row i =
from box i, the paper's orientation) and ``P[a] = sum_l v^l P_{a,l}``.

The build is a loop over *blocks* (a range of boxes, every control): :func:`ulam_block` computes
one block's sparse rows and costs, and :func:`discretize` concatenates the blocks. A block's
memory is its boxes times their ``L * S`` images, never the whole grid, so the peak memory of a
build is the model's nonzeros plus one block; and a block is the unit a distributed build
hands to a worker. Two engines compute a block:

* ``"compiled"``: for a system whose map is an :class:`~lmcontrol.model.systems.RK4Flow`, the
  numba kernels of :mod:`lmcontrol.model.kernels` (map, box index and per-box assembly in one
  pass, parallel over boxes);
* ``"numpy"``: the reference, for any system: the map on all the block's points at once,
  :meth:`BoxGrid.index`, and scipy's COO-to-CSR assembly.

Same seed, same sample points, same model: the engines agree exactly where the field uses no
:func:`~lmcontrol.model.kernels.sincos` and, where it does, up to
:data:`~lmcontrol.model.kernels.BOX_CHANGE_BOUND` of the samples changing box (and the
rounding of a sum of unequal noise probabilities, see :func:`lmcontrol.model.kernels.assemble`).
Noise values that erase the input (``system.control_free_noise``) are integrated once per block,
not once per control: their images are the same for every control, so the model is unchanged.
"""

from __future__ import annotations

import functools
import re
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..progress import progress
from ..validation import check_bool, check_choice, check_int, check_radius, check_seed
from . import kernels
from .budget import check_build, estimate_build, samples_count
from .grid import BoxGrid, check_exit
from .substeps import SUBSTEP_TOL, choose_substeps
from .systems.base import ControlledSystem
from .transfer import FrozenCSR, TransferModel

__all__ = ["discretize", "ulam_block", "UlamBlock", "ENGINES", "resolve_engine",
           "CHUNK_SAMPLES"]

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
    """

    lo: int
    hi: int
    controls: tuple[int, ...]
    rows: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]
    G: np.ndarray
    noise_rows: tuple[tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...], ...] | None = None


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


def _numpy_images(system: ControlledSystem, grid: BoxGrid, points: np.ndarray, lo: int,
                  hi: int, a: int, noise_idx: np.ndarray, exit: str, first: int = 0
                  ) -> np.ndarray:
    """The numpy engine's ``(hi - lo, L', S)`` box indices (the reference); ``points[k]`` are
    the samples of box ``first + k``."""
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
    cols = grid.index(Y, exit=exit)
    return cols.reshape(Lc, nb, S).transpose(1, 0, 2)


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
        "and numpy functions only (see lmcontrol.model.kernels), or pass engine='numpy'.",
        problem="the vector field does not compile")


def _compiled_images(system: ControlledSystem, grid: BoxGrid, points: np.ndarray, lo: int,
                     hi: int, a: int, noise_idx: np.ndarray, exit: str, first: int = 0
                     ) -> np.ndarray:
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
    for k, a in enumerate(controls):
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
    lo, hi = int(lo), int(hi)
    first = int(first)
    if not 0 <= lo <= hi <= N:
        raise InputError("lo/hi", (lo, hi), f"Give a box range within 0..{N}.")
    if points.ndim != 3 or points.shape[2] != grid.dim or not (
            0 <= first <= lo and hi <= first + points.shape[0]):
        raise InputError("points", points.shape, f"Give the (N, S, q) = ({N}, S, {grid.dim}) "
                         "sample points of grid.sample_points, or those of a box range "
                         f"holding {lo}..{hi - 1} with first= its first box.")
    lo, hi = lo - first, hi - first  # rows of points from here on
    M = system.n_controls
    ctrl = tuple(range(M)) if controls is None else tuple(int(a) for a in controls)
    if any(a < 0 or a >= M for a in ctrl):
        raise InputError("controls", ctrl, f"Give control indices in 0..{M - 1}.")
    noise = system.noise
    L = noise.n_values
    images = _compiled_images if eng == "compiled" else _numpy_images
    free = np.array([l for l in system.control_free_noise if l < L], dtype=np.int64)
    dep = np.array([l for l in range(L) if l not in set(free.tolist())], dtype=np.int64)
    shared = (images(system, grid, points, lo, hi, ctrl[0], free, exit, first)
              if free.size and ctrl else None)
    rows, noise_rows = [], []
    for a in ctrl:
        part = images(system, grid, points, lo, hi, a, dep, exit, first) if dep.size else None
        if shared is None:
            idx = part
        else:
            idx = np.empty((hi - lo, L, points.shape[1]), dtype=np.int64)
            idx[:, free] = shared
            if part is not None:
                idx[:, dep] = part
        assert idx is not None
        if eng == "compiled":
            rows.append(kernels.assemble(idx, noise.probs))
        else:
            rows.append(_numpy_rows(idx, noise.probs, N))
        if keep_noise_matrices:
            one = np.ones(1)
            noise_rows.append(tuple(
                kernels.assemble(idx[:, l:l + 1], one) if eng == "compiled"
                else _numpy_rows(idx[:, l:l + 1], one, N) for l in range(L)))
    G = _costs(system, grid, points, lo, hi, ctrl, first)
    return UlamBlock(first + lo, first + hi, ctrl, tuple(rows), G,
                     tuple(noise_rows) if keep_noise_matrices else None)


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


def discretize(
    system: ControlledSystem,
    boxes: int | Sequence[int] = (70, 70),
    samples_per_box: int | Sequence[int] = 10,
    seed: int | None = 0,
    *,
    sampling: str = "random",
    exit: str = "saturate",
    target: Sequence[int] | np.ndarray | None = None,
    target_radius: float | Sequence[float] | None = None,
    measure: str | np.ndarray = "lebesgue",
    keep_noise_matrices: bool = False,
    quiet: bool = False,
    engine: str = "auto",
    substeps: int | str | None = None,
    substep_tol: float = SUBSTEP_TOL,
    chunk_samples: int = CHUNK_SAMPLES,
    client: Any = None,
    chunks: Mapping[str, int] | None = None,
) -> TransferModel:
    """Ulam discretization of a stochastic controlled system (the paper's section 4).

    For every control u^a and noise value xi^l the map is applied to ``samples_per_box``
    sample points of every box; ``P_{a,l}[i, j]`` is the fraction of box i's points that land
    in box j, and ``P[a] = sum_l v^l P_{a,l}``. ``G[a, i]`` is the stage cost averaged over box
    i's samples and the noise. The build runs block by block (see :func:`ulam_block`).

    Parameters
    ----------
    system
        The :class:`~lmcontrol.model.systems.ControlledSystem`.
    boxes
        Boxes per dimension (an int is used for every dimension).
    samples_per_box
        Sample points per box (see :meth:`BoxGrid.sample_points`).
    seed
        Seed of the random sample points.
    sampling
        ``"random"`` (seeded uniform) or ``"grid"`` (regular sub-grid).
    exit
        Rule for images beyond a non-periodic bound: ``"saturate"`` (default: onto the boundary
        box) or ``"exit"`` (the mass leaves the domain, so rows sum below one; note that in the
        LPs mass that leaves costs nothing more, like mass reaching the target).
    target
        Explicit target box indices; default: the boxes meeting ``equilibrium +- target_radius``
        (with no radius, the boxes whose closure contains the equilibrium).
    target_radius
        Half-widths of the target neighbourhood of the equilibrium.
    measure
        ``"lebesgue"`` (box volumes) or an ``(N,)`` array of positive weights m.
    keep_noise_matrices
        Also keep the per-noise matrices P_{a,l} in ``model.P_noise``.
    quiet
        Turn the progress bar (shown on builds longer than a second) off.
    engine
        ``"auto"`` (default: compiled where it applies), ``"compiled"`` (numba kernels; needs a
        system built from a vector field) or ``"numpy"`` (the reference path).
    substeps
        RK4 substeps of a system built from a vector field: None (default) keeps the system's
        own (the paper's pendulum: 10, today's model), an integer overrides them, ``"auto"``
        takes the fewest whose image error is below ``substep_tol`` box widths
        (:func:`~lmcontrol.model.substeps.choose_substeps`; recorded in ``model.params``).
    substep_tol
        Tolerance of ``substeps="auto"``, in box widths.
    chunk_samples
        Images per block: the build's working memory beyond the model itself.
    client
        A ``dask.distributed.Client``: run the build on its cluster (the optional extra
        ``pip install "lmcontrol[distributed]"``), chunked over boxes, controls and noise
        values; the matrices are identical to the serial build's for the same seed (see
        :mod:`lmcontrol.model.distributed`). With ``seed=None`` a seed is drawn once on the
        client and recorded in ``model.params``. None (default): the serial build.
    chunks
        With a client: ``{"boxes": ..., "controls": ..., "noise": ...}``, the boxes, controls
        and noise values per task (each optional; default: every control and noise value, and
        the serial block's boxes, at least four tasks per worker).
    """
    if not isinstance(system, ControlledSystem):
        raise InputError("system", type(system).__name__, "Pass an lmcontrol ControlledSystem.")
    check_exit(exit)
    check_choice("sampling", sampling, ("random", "grid"))
    seed = check_seed(seed)
    keep_noise_matrices = check_bool("keep_noise_matrices", keep_noise_matrices)
    quiet = check_bool("quiet", quiet)
    chunk_samples = check_int("chunk_samples", chunk_samples, minimum=1)
    dom = system.domain
    if isinstance(boxes, int | np.integer) and not isinstance(boxes, bool | np.bool_):
        shape: tuple = (boxes,) * dom.dim
    elif isinstance(boxes, tuple | list):
        shape = tuple(boxes)
    else:
        raise InputError("boxes", boxes, f"Give a positive integer or {dom.dim} positive "
                         "integers, one box count per dimension.", problem="not integers")
    check_radius(target_radius, dom.dim)
    grid = BoxGrid.from_domain(dom, shape)
    check_build(estimate_build(grid.n_boxes, samples_count(samples_per_box, sampling), dom.dim,
                               system.n_controls, system.noise.n_values, system.noise.dim,
                               keep_noise_matrices, chunk_samples))  # refuse before allocating
    choice = None
    if substeps is not None:
        if isinstance(substeps, str):
            if substeps != "auto":
                raise InputError("substeps", substeps, "Give None, a positive integer or "
                                 "'auto'.")
            choice = choose_substeps(system, grid, substep_tol,
                                     engine="numpy" if engine == "numpy" else "auto")
            system = system.with_substeps(choice.substeps)
        else:
            system = system.with_substeps(check_int("substeps", substeps, minimum=1))
    eng = resolve_engine(engine, system)
    N = grid.n_boxes
    if client is None:
        if chunks is not None:
            raise InputError("chunks", chunks, "chunks= cuts a distributed build into tasks; "
                             "pass client= too (or chunk_samples= for the serial blocks).")
        pts = grid.sample_points(samples_per_box, sampling, seed)  # (N, S, q)
    else:
        if seed is None:  # every worker must draw the same points: fix the seed here
            seed = int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> 1)
        pts = grid.sample_points(samples_per_box, sampling, seed, boxes=(0, min(N, 64)))
    S = pts.shape[1]
    noise = system.noise
    L = noise.n_values
    _check_control_free(system, grid, pts, exit)

    if target is None:
        target_idx = grid.target_boxes(system.equilibrium, target_radius)
    else:
        target_idx = TransferModel._check_target(target, N)
    if isinstance(measure, str):
        if measure != "lebesgue":
            raise InputError("measure", measure, "Use 'lebesgue' or pass an (N,) array.")
        m = grid.volumes()
    else:
        m = measure  # validated by TransferModel

    M = system.n_controls
    per_block = max(1, chunk_samples // (L * S))
    starts = list(range(0, N, per_block)) if client is None else []
    Rows = tuple[np.ndarray, np.ndarray, np.ndarray]  # (indptr, indices, data) of a box range
    parts: list[list[Rows]] = [[] for _ in range(M)]
    noise_parts: list[list[list[Rows]]] = [[[] for _ in range(L)] for _ in range(M)]
    G = np.empty((M, N))
    t0 = time.perf_counter()
    bar = progress(total=N, desc="Ulam matrices", unit="box", disable=quiet)
    try:
        if client is not None:
            from . import distributed

            if seed is None:  # pragma: no cover - unreachable: drawn above when client is set
                from ..errors import LmcontrolError

                raise LmcontrolError("internal error: a distributed build without a seed (this "
                                     "is a bug in lmcontrol; please report it)")
            build = functools.partial(distributed.build, client, system, grid,
                                      samples_per_box, sampling, seed, exit)
            rest = (keep_noise_matrices, chunks, chunk_samples, S, bar)
            try:
                out = build(eng, *rest)
            except NotCompilable as e:
                if engine != "auto":
                    raise
                warnings.warn(f"{e} The build runs on the numpy engine.", stacklevel=2)
                eng = "numpy"
                out = build(eng, *rest)
            parts, dist_noise, G, _ = out
            if dist_noise is not None:
                noise_parts = dist_noise
        for lo in starts:
            hi = min(lo + per_block, N)
            try:
                blk = ulam_block(system, grid, pts, lo, hi, exit=exit, engine=eng,
                                 keep_noise_matrices=keep_noise_matrices)
            except NotCompilable as e:
                if engine != "auto" or lo != 0:
                    raise
                warnings.warn(f"{e} The build runs on the numpy engine.", stacklevel=2)
                eng = "numpy"
                blk = ulam_block(system, grid, pts, lo, hi, exit=exit, engine=eng,
                                 keep_noise_matrices=keep_noise_matrices)
            for a in range(M):
                parts[a].append(blk.rows[a])
                if blk.noise_rows is not None:
                    for l in range(L):
                        noise_parts[a][l].append(blk.noise_rows[a][l])
            G[:, lo:hi] = blk.G
            bar.update(hi - lo)
    finally:
        bar.close()
    P = tuple(_concat(p, N) for p in parts)
    P_noise = (tuple(tuple(_concat(noise_parts[a][l], N) for l in range(L)) for a in range(M))
               if keep_noise_matrices else None)
    elapsed = time.perf_counter() - t0
    flow = system.flow
    params = {
        "system": system.name,
        "system_params": system.params,
        "boxes": list(shape),
        "samples_per_box": int(S),
        "sampling": sampling,
        "seed": seed,
        "exit": exit,
        "target_radius": target_radius,
        "noise": noise.name,
        "noise_values": noise.values,
        "noise_probs": noise.probs,
        "equilibrium": system.equilibrium,
        "map_evaluations": int(M * L * N * S),
        "control_names": list(system.control_names or ()),
        "control_units": list(system.control_units or ()),
        "dt": system.dt,
    }
    if flow is not None:
        params["substeps"] = flow.substeps
        free = len(system.control_free_noise)
        params["integrations"] = int(((M * (L - free)) + (free if M else 0)) * N * S)
    if choice is not None:
        params["substep_choice"] = {"tol": choice.tol, "errors": choice.errors,
                                    "met": choice.met}
    params["engine"] = eng
    return TransferModel(P, G, target_idx, m, system.controls, grid, params, P_noise,
                         build_seconds=elapsed, system=system)


def _concat(parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]], N: int) -> FrozenCSR:
    """One frozen ``N x N`` CSR from the blocks' rows (sorted and summed already; explicit
    zeros, from a noise value of probability zero, are removed as the model's validation
    would)."""
    parts = [_drop_zeros(p) for p in parts]
    nnz = [p[1].size for p in parts]
    indptr = np.empty(N + 1, dtype=np.int64)
    indptr[0] = 0
    pos, off = 1, 0
    for (ip, _, _), k in zip(parts, nnz, strict=True):
        n = ip.size - 1
        indptr[pos:pos + n] = ip[1:] + off
        pos += n
        off += k
    idx_dtype = np.int32 if N < 2**31 - 1 and off < 2**31 - 1 else np.int64
    indices = np.concatenate([p[1] for p in parts]).astype(idx_dtype, copy=False) if parts \
        else np.zeros(0, dtype=idx_dtype)
    data = np.concatenate([p[2] for p in parts]) if parts else np.zeros(0)
    A = sp.csr_matrix((data, indices, indptr.astype(idx_dtype)), shape=(N, N))
    A.has_canonical_format = True
    return FrozenCSR.freeze(A)


def _drop_zeros(rows: tuple[np.ndarray, np.ndarray, np.ndarray]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    indptr, indices, data = rows
    zero = data == 0
    if not zero.any():
        return rows
    keep = ~zero
    counts = np.add.reduceat(keep.astype(np.int64), indptr[:-1]) if data.size else \
        np.zeros(indptr.size - 1, dtype=np.int64)
    counts[np.diff(indptr) == 0] = 0
    out = np.zeros_like(indptr)
    np.cumsum(counts, out=out[1:])
    return out, indices[keep], data[keep]
