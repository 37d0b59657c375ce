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
  numba kernels of :mod:`lmcontrol.kernels` (map, box index and per-box assembly in one
  pass, parallel over boxes);
* ``"numpy"``: the reference, for any system: the map on all the block's points at once,
  :meth:`BoxGrid.index`, and scipy's COO-to-CSR assembly.

Same seed, same sample points, same model: the engines agree exactly where the field uses no
:func:`~lmcontrol.kernels.sincos` and, where it does, up to
:data:`~lmcontrol.kernels.BOX_CHANGE_BOUND` of the samples changing box (and the
rounding of a sum of unequal noise probabilities, see :func:`lmcontrol.kernels.assemble`).
Noise values that erase the input (``system.control_free_noise``) are integrated once per block,
not once per control: their images are the same for every control, so the model is unchanged.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, TypeVar

import numpy as np

from ..errors import InputError
from ..progress import progress
from ..validation import check_bool, check_choice, check_int, check_radius, check_seed
from .budget import (
    GROWTH,
    BuildEstimate,
    check_build,
    check_projection,
    estimate_build,
    memory_limit,
    project_build,
    samples_count,
)
from .grid import BoxGrid, check_exit
from .substeps import SUBSTEP_TOL, choose_substeps
from .systems.base import ControlledSystem
from .transfer import FrozenCSR, TransferModel, index_dtype
from .ulam_block import (
    CHUNK_SAMPLES,
    ENGINES,
    NotCompilable,
    UlamBlock,
    _check_control_free,
    _drop_zeros,
    resolve_engine,
    ulam_block,
)

__all__ = ["discretize", "ulam_block", "UlamBlock", "ENGINES", "resolve_engine",
           "CHUNK_SAMPLES"]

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
    options = _BuildOptions(boxes, samples_per_box, seed, sampling, exit, target, target_radius,
                            measure, keep_noise_matrices, quiet, engine, substeps, substep_tol,
                            chunk_samples, client, chunks)
    plan = _plan(system, options)
    pts = _sample_points(plan)
    _check_control_free(plan.system, plan.grid, pts, plan.options.exit)
    target_idx, m = _target_and_measure(plan)
    t0 = time.perf_counter()
    blocks = _run_blocks(plan, pts)
    P, P_noise = blocks.matrices()
    elapsed = time.perf_counter() - t0
    return TransferModel(P, blocks.G, target_idx, m, plan.system.controls, plan.grid,
                         _params(plan, pts.shape[1], blocks.engine), P_noise,
                         build_seconds=elapsed, system=plan.system)


# ====================================================================== the build's steps
Rows = tuple[np.ndarray, np.ndarray, np.ndarray]  # (indptr, indices, data) of a box range
_EMPTY_ROWS: Rows = (np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0))
_T = TypeVar("_T")


@dataclass(frozen=True)
class _BuildOptions:
    """The keywords of :func:`discretize` (as given; :func:`_plan` checks them)."""

    boxes: int | Sequence[int]
    samples_per_box: int | Sequence[int]
    seed: int | None
    sampling: str
    exit: str
    target: Sequence[int] | np.ndarray | None
    target_radius: float | Sequence[float] | None
    measure: str | np.ndarray
    keep_noise_matrices: bool
    quiet: bool
    engine: str
    substeps: int | str | None
    substep_tol: float
    chunk_samples: int
    client: Any
    chunks: Mapping[str, int] | None


@dataclass(frozen=True)
class _BuildPlan:
    """One build, checked and fixed before any block runs: the system (with the substeps the
    build integrates with), the grid and its box counts, the checked options (with a
    distributed build's seed drawn), the engine resolved from ``options.engine`` and the
    substep choice of ``substeps="auto"``."""

    system: ControlledSystem
    grid: BoxGrid
    shape: tuple[int, ...]
    options: _BuildOptions
    engine: str
    substep_choice: Any = None
    estimate: BuildEstimate | None = None
    limit: int | None = None


def _plan(system: ControlledSystem, options: _BuildOptions) -> _BuildPlan:
    """Check the options in the order the messages assume, refuse a build the machine cannot
    hold before anything is allocated, and fix the system, grid, engine and seed."""
    if not isinstance(system, ControlledSystem):
        raise InputError("system", type(system).__name__, "Pass an lmcontrol ControlledSystem.")
    o = options
    check_exit(o.exit)
    check_choice("sampling", o.sampling, ("random", "grid"))
    o = replace(o, seed=check_seed(o.seed),
                keep_noise_matrices=check_bool("keep_noise_matrices", o.keep_noise_matrices),
                quiet=check_bool("quiet", o.quiet),
                chunk_samples=check_int("chunk_samples", o.chunk_samples, minimum=1))
    dom = system.domain
    shape = _box_shape(o.boxes, dom.dim)
    check_radius(o.target_radius, dom.dim)
    grid = BoxGrid.from_domain(dom, shape)
    limit = memory_limit()
    estimate = check_build(estimate_build(
        grid.n_boxes, samples_count(o.samples_per_box, o.sampling), dom.dim, system.n_controls,
        system.noise.n_values, system.noise.dim, o.keep_noise_matrices, o.chunk_samples), limit)
    system, choice = _with_substeps(system, grid, o)
    engine = resolve_engine(o.engine, system)
    if o.client is None and o.chunks is not None:
        raise InputError("chunks", o.chunks, "chunks= cuts a distributed build into tasks; "
                         "pass client= too (or chunk_samples= for the serial blocks).")
    if o.client is not None and o.seed is None:  # every worker must draw the same points
        o = replace(o, seed=int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> 1))
    return _BuildPlan(system, grid, shape, o, engine, choice, estimate, limit)


def _box_shape(boxes: object, dim: int) -> tuple:
    """Boxes per dimension from an int (every dimension) or one count per dimension."""
    if isinstance(boxes, int | np.integer) and not isinstance(boxes, bool | np.bool_):
        return (boxes,) * dim
    if isinstance(boxes, tuple | list):
        return tuple(boxes)
    raise InputError("boxes", boxes, f"Give a positive integer or {dim} positive "
                     "integers, one box count per dimension.", problem="not integers")


def _with_substeps(system: ControlledSystem, grid: BoxGrid, o: _BuildOptions
                   ) -> tuple[ControlledSystem, Any]:
    """The system with the substeps asked for, and the choice of ``substeps="auto"``."""
    if o.substeps is None:
        return system, None
    if not isinstance(o.substeps, str):
        return system.with_substeps(check_int("substeps", o.substeps, minimum=1)), None
    if o.substeps != "auto":
        raise InputError("substeps", o.substeps, "Give None, a positive integer or 'auto'.")
    choice = choose_substeps(system, grid, o.substep_tol,
                             engine="numpy" if o.engine == "numpy" else "auto")
    return system.with_substeps(choice.substeps), choice


def _sample_points(plan: _BuildPlan) -> np.ndarray:
    """The ``(N, S, q)`` sample points of a serial build; a distributed build's workers draw
    their own, so only the first 64 boxes' (those the control-free check reads)."""
    o, grid = plan.options, plan.grid
    if o.client is None:
        return grid.sample_points(o.samples_per_box, o.sampling, o.seed)
    return grid.sample_points(o.samples_per_box, o.sampling, o.seed,
                              boxes=(0, min(grid.n_boxes, 64)))


def _target_and_measure(plan: _BuildPlan) -> tuple[np.ndarray, np.ndarray]:
    """The target boxes and the measure m of the model."""
    o, grid = plan.options, plan.grid
    if o.target is None:
        target_idx = grid.target_boxes(plan.system.equilibrium, o.target_radius)
    else:
        target_idx = TransferModel._check_target(o.target, grid.n_boxes)
    if not isinstance(o.measure, str):
        return target_idx, o.measure  # validated by TransferModel
    if o.measure != "lebesgue":
        raise InputError("measure", o.measure, "Use 'lebesgue' or pass an (N,) array.")
    return target_idx, grid.volumes()


class _Rows:
    """One ``N x N`` matrix filled box range by box range, in order: the rows go straight into
    arrays grown as they fill (by at most a quarter, and at most to the entries per row so far
    extrapolated to N rows with :data:`~lmcontrol.model.budget.GROWTH` to spare) and at the end
    shrunk to the entries, in place (``ndarray.resize``: ``realloc``, which moves a large
    array's pages without copying them; it zero-fills what it adds, so the spare capacity is
    resident and kept small), so the build holds the model's nonzeros once, at 12 bytes an
    entry with 32-bit indices, and no list of blocks."""

    def __init__(self, N: int):
        self.N = N
        self.idx = index_dtype(N)
        self.indptr = np.empty(N + 1, dtype=np.int64)
        self.indptr[0] = 0
        self.rows = 0
        self.data = np.empty(0)
        self.indices: np.ndarray = np.empty(0, dtype=self.idx)

    @property
    def entries(self) -> int:
        """The entries of the rows filled so far."""
        return int(self.indptr[self.rows])

    def add(self, rows: Rows) -> None:
        """Append the next box range's CSR rows (explicit zeros dropped)."""
        indptr, indices, data = _drop_zeros(rows)
        nb, k = indptr.size - 1, int(indices.size)
        pos = int(self.indptr[self.rows])
        if pos + k > self.data.size:  # by at most a quarter, at most to the projection + 5 %
            done = self.rows + nb
            projected = int((pos + k) * (1.0 + GROWTH) * self.N / max(done, 1)) + 16
            want = max(pos + k, min(projected, int(1.25 * (pos + k)) + 1024))
            self.data.resize(want, refcheck=False)  # only this object refers to them
            self.indices.resize(want, refcheck=False)
        self.indptr[self.rows + 1:self.rows + nb + 1] = indptr[1:] + pos
        self.indices[pos:pos + k] = indices
        self.data[pos:pos + k] = data
        self.rows += nb

    def matrix(self) -> FrozenCSR:
        """The frozen matrix, its arrays shrunk to the entries (and the indices to 32 bits
        where the row pointers fit)."""
        if self.rows != self.N:  # pragma: no cover - the blocks cover the grid
            raise AssertionError(f"{self.rows} of {self.N} rows built")
        nnz = int(self.indptr[-1])
        self.data.resize(nnz, refcheck=False)
        self.indices.resize(nnz, refcheck=False)
        idx = index_dtype(self.N, nnz)
        data, indices = self.data, self.indices
        indptr: np.ndarray = self.indptr.astype(idx)
        self.data, self.indices = np.empty(0), np.empty(0, dtype=self.idx)
        return FrozenCSR.adopt(data, indices.astype(idx, copy=False), indptr, (self.N, self.N))


@dataclass
class _Blocks:
    """What the blocks of a build return, collected: per control the rows of every box range
    in order (and per noise value with ``keep_noise_matrices``), filled into their matrices as
    they come (:class:`_Rows`), ``G``, and the engine that computed them."""

    rows: list[_Rows]
    noise_rows: list[list[_Rows]]
    G: np.ndarray
    engine: str
    keep_noise: bool
    estimate: BuildEstimate | None = None
    limit: int | None = None

    def add(self, blk: UlamBlock) -> None:
        """Copy a block's rows into their matrices, and its costs."""
        self.add_rows(blk.rows, blk.noise_rows)
        self.G[:, blk.lo:blk.hi] = blk.G

    def add_rows(self, rows: Sequence[Rows], noise_rows: Sequence[Sequence[Rows]] | None
                 ) -> None:
        """The next box range's rows of every control (and noise value), copied once the
        estimate narrowed by them (:func:`~lmcontrol.model.budget.project_build`: the entries
        per row so far, these included, extrapolated to the grid) is within the limit."""
        if self.estimate is not None:
            done = (self.rows[0].rows if self.rows else 0) + (rows[0][0].size - 1 if rows else 0)
            noise = sum(int(rl[1].size) for per in noise_rows or () for rl in per
                        ) if self.keep_noise else 0
            check_projection(project_build(
                self.estimate, done, sum(r.entries for r in self.rows)
                + sum(int(r[1].size) for r in rows),
                sum(r.entries for per in self.noise_rows for r in per) + noise), done, self.limit)
        for a, r in enumerate(rows):
            self.rows[a].add(r)
            if noise_rows is not None and self.keep_noise:
                for l, rl in enumerate(noise_rows[a]):
                    self.noise_rows[a][l].add(rl)

    def matrices(self) -> tuple[tuple[FrozenCSR, ...],
                                tuple[tuple[FrozenCSR, ...], ...] | None]:
        """``P[a]`` and, where kept, ``P_{a,l}``, each one frozen ``N x N`` CSR on the arrays
        the blocks were copied into."""
        P = tuple(r.matrix() for r in self.rows)
        if not self.keep_noise:
            return P, None
        return P, tuple(tuple(r.matrix() for r in per) for per in self.noise_rows)


def _run_blocks(plan: _BuildPlan, pts: np.ndarray) -> _Blocks:
    """Every block of the build, on the client or here, behind one progress bar."""
    M, L, N = plan.system.n_controls, plan.system.noise.n_values, plan.grid.n_boxes
    keep = plan.options.keep_noise_matrices
    blocks = _Blocks([_Rows(N) for _ in range(M)],
                     [[_Rows(N) for _ in range(L if keep else 0)] for _ in range(M)],
                     np.empty((M, N)), plan.engine, keep, plan.estimate, plan.limit)
    bar = progress(total=N, desc="Ulam matrices", unit="box", disable=plan.options.quiet)
    try:
        if plan.options.client is not None:
            _distributed_blocks(plan, pts.shape[1], bar, blocks)
        else:
            _serial_blocks(plan, pts, bar, blocks)
    finally:
        bar.close()
    return blocks


def _serial_blocks(plan: _BuildPlan, pts: np.ndarray, bar: Any, blocks: _Blocks) -> None:
    """The blocks of ``chunk_samples`` images each, in order (the first may fall back)."""
    o, N = plan.options, plan.grid.n_boxes
    per_block = max(1, o.chunk_samples // (plan.system.noise.n_values * pts.shape[1]))
    for lo in range(0, N, per_block):
        hi = min(lo + per_block, N)

        def block(engine: str, lo: int = lo, hi: int = hi) -> UlamBlock:
            return ulam_block(plan.system, plan.grid, pts, lo, hi, exit=o.exit, engine=engine,
                              keep_noise_matrices=o.keep_noise_matrices)

        if lo == 0:
            blk, blocks.engine = _falling_back(plan, block)
        else:
            blk = block(blocks.engine)
        blocks.add(blk)
        bar.update(hi - lo)


def _distributed_blocks(plan: _BuildPlan, S: int, bar: Any, blocks: _Blocks) -> None:
    """The build's tasks on ``options.client`` (see :mod:`lmcontrol.model.distributed`)."""
    from . import distributed

    o = plan.options
    if o.seed is None:  # pragma: no cover - unreachable: _plan draws one when client is set
        from ..errors import LmcontrolError

        raise LmcontrolError("internal error: a distributed build without a seed (this "
                             "is a bug in lmcontrol; please report it)")
    seed = o.seed

    def build(engine: str) -> Any:
        return distributed.build(o.client, plan.system, plan.grid, o.samples_per_box,
                                 o.sampling, seed, o.exit, engine, o.keep_noise_matrices,
                                 o.chunks, o.chunk_samples, S, bar)

    (parts, noise_parts, G, _), blocks.engine = _falling_back(plan, build)
    blocks.G = G
    for k in range(len(parts[0]) if parts else 0):  # the tasks' box ranges, in order
        blocks.add_rows([p[k] for p in parts],
                        None if noise_parts is None else [[q[k] for q in per]
                                                          for per in noise_parts])
        for p in parts:  # each range's arrays released once copied
            p[k] = _EMPTY_ROWS
        for per in noise_parts or ():
            for q in per:
                q[k] = _EMPTY_ROWS


def _falling_back(plan: _BuildPlan, run: Callable[[str], _T]) -> tuple[_T, str]:
    """``run(plan.engine)`` and the engine it ran on: where the compiled engine cannot compile
    the vector field and the engine was ``"auto"``, a warning and ``run("numpy")``."""
    try:
        return run(plan.engine), plan.engine
    except NotCompilable as e:
        if plan.options.engine != "auto":
            raise
        # stacklevel: the warning names the caller of discretize
        warnings.warn(f"{e} The build runs on the numpy engine.", stacklevel=5)
        return run("numpy"), "numpy"


def _params(plan: _BuildPlan, S: int, engine: str) -> dict[str, Any]:
    """``model.params``: what the model was built from and how."""
    system, o, noise = plan.system, plan.options, plan.system.noise
    M, L, N = system.n_controls, noise.n_values, plan.grid.n_boxes
    params = {
        "system": system.name,
        "system_params": system.params,
        "boxes": list(plan.shape),
        "samples_per_box": int(S),
        "sampling": o.sampling,
        "seed": o.seed,
        "exit": o.exit,
        "target_radius": o.target_radius,
        "noise": noise.name,
        "noise_values": noise.values,
        "noise_probs": noise.probs,
        "equilibrium": system.equilibrium,
        "map_evaluations": int(M * L * N * S),
        "control_names": list(system.control_names or ()),
        "control_units": list(system.control_units or ()),
        "dt": system.dt,
    }
    if system.flow is not None:
        params["substeps"] = system.flow.substeps
        free = len(system.control_free_noise)
        params["integrations"] = int(((M * (L - free)) + (free if M else 0)) * N * S)
    if plan.substep_choice is not None:
        c = plan.substep_choice
        params["substep_choice"] = {"tol": c.tol, "errors": c.errors, "met": c.met}
    params["engine"] = engine
    return params
