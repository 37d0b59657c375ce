"""The Ulam build on any :class:`~lmcontrol.model.partition.Partition` (issue 23, item 1).

:func:`discretize_partition` is :func:`lmcontrol.discretize` with the boxes given as a
partition instead of a box count per dimension: every box's ``S`` sample points
(:meth:`Partition.sample_points`) are mapped under every control and noise value,
``P_{a,l}[i, j]`` is the fraction of box i's points that land in box j (row-stochastic, row i =
from box i, the paper's orientation), ``P[a] = sum_l v^l P_{a,l}``, and ``G[a, i]`` is the
stage cost averaged over box i's samples and the noise.

It reuses the uniform build's pieces, so a :class:`~lmcontrol.model.partition.TreePartition`
that was never refined gives the matrices, costs, target and measure of
``discretize(system, boxes=shape)`` bit for bit, on either engine: the sample points are the
grid's, the images are located by the grid's arithmetic, the rows are assembled by the same
assembly (:func:`lmcontrol.kernels.assemble` compiled, the reference one in numpy) and the
costs by the one definition of the cost (``ulam_block``'s). The compiled engine integrates with
:func:`lmcontrol.kernels.flow_points`, the point kernel the uniform build's
:func:`lmcontrol.kernels.image_boxes` runs, and locates the images with
:meth:`Partition.index` instead of the grid's compiled index.

A model built here keeps its boxes in :attr:`TransferModel.partition
<lmcontrol.model.transfer.TransferModel.partition>` (a tree's model has ``grid=None``) and saves
them with it (the ``tree1_*`` entries of a version-3 model file).

With ``client=`` (a ``dask.distributed.Client``) both build their blocks of rows on the
cluster: the same blocks as here, each computed on a worker by the same code from the boxes'
own sample points (drawn there), farmed out by :func:`lmcontrol.model.distributed.map_blocks`
(Dask's retries; a closed client or a worker that always dies is an error naming ``client``),
so the model is the local build's bit for bit.

Not yet here (the integration of issue 23): the per-noise matrices, substeps other than the
system's own and the memory estimate.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np
import scipy.sparse as sp

from .. import kernels
from ..errors import InputError
from ..progress import progress
from ..validation import check_bool, check_choice, check_int, check_radius, check_seed
from .grid import check_exit
from .partition import TREE_SAMPLINGS, Partition, Refinement, TreePartition, next_side
from .systems.base import ControlledSystem
from .transfer import FrozenCSR, TransferModel, index_dtype
from .ulam_block import (
    CHUNK_SAMPLES,
    NotCompilable,
    UlamBlock,
    _assemble,
    _check_control_free,
    _control_free_values,
    _costs,
    _drop_zeros,
    _merged,
    _nonfinite,
    _not_compilable,
    _numpy_flow,
    resolve_engine,
)

__all__ = ["discretize_partition", "discretize_tracked", "Tracked", "partition_block",
           "refine_model", "Rebuild", "point_boxes"]

Rows = tuple[np.ndarray, np.ndarray, np.ndarray]


def discretize_partition(
    system: ControlledSystem,
    partition: Partition,
    samples_per_box: int = 10,
    seed: int | None = 0,
    *,
    sampling: str = "random",
    exit: str = "saturate",
    target: np.ndarray | None = None,
    target_radius: float | Sequence[float] | np.ndarray | None = None,
    measure: str | np.ndarray = "lebesgue",
    engine: str = "auto",
    chunk_samples: int = CHUNK_SAMPLES,
    quiet: bool = False,
    client: Any = None,
) -> TransferModel:
    """Ulam discretization of ``system`` on the boxes of ``partition``.

    Parameters
    ----------
    system
        The :class:`~lmcontrol.model.systems.ControlledSystem`; its domain must be the
        partition's.
    partition
        The boxes: a :class:`~lmcontrol.model.partition.TreePartition` or a
        :class:`~lmcontrol.model.grid.BoxGrid`.
    samples_per_box, seed, sampling, exit, target, target_radius, measure, engine,
    chunk_samples, quiet
        As for :func:`lmcontrol.discretize` (``measure="lebesgue"``: the boxes' volumes).
    client
        A ``dask.distributed.Client``: the blocks of ``chunk_samples`` images are built on its
        workers (module docstring), the model bit for bit the local one; None: here.

    Returns
    -------
    TransferModel
        With ``partition`` the partition (and ``grid`` it where it is a ``BoxGrid``, None
        for a tree).
    """
    plan = _plan(system, partition, _Options(samples_per_box, seed, sampling, exit,
                                             chunk_samples, check_bool("quiet", quiet)), engine)
    return _discretize(plan, target, target_radius, measure, client, False)[0]


class Tracked(NamedTuple):
    """What :func:`discretize_tracked` returns: the model, the box of every sample's image,
    ``(N, M, L, S)`` int32 (-1 where ``exit="exit"`` loses it), and the image's sides in the
    next bisections of its box, ``(N, M, L, S, q)`` uint8 (:meth:`TreePartition.locate`)."""

    model: TransferModel
    images: np.ndarray
    codes: np.ndarray


def discretize_tracked(system: ControlledSystem, partition: TreePartition,
                       samples_per_box: int = 10, seed: int | None = 0, *,
                       sampling: str = "random", exit: str = "saturate",
                       target_radius: float | Sequence[float] | np.ndarray | None = None,
                       engine: str = "auto", quiet: bool = False) -> Tracked:
    """:func:`discretize_partition` that also keeps where every sample's image landed, so
    that :func:`refine_model` maps and locates again only the images in the boxes it splits
    (what :func:`lmcontrol.adapt` does with :attr:`AdaptOptions.track_images
    <lmcontrol.adaptive.AdaptOptions.track_images>`).

    Parameters
    ----------
    system, partition, samples_per_box, seed, sampling, exit, target_radius, engine, quiet
        As for :func:`discretize_partition` (the measure is the boxes' volumes; the build
        runs here: the rows of a client's workers are not tracked).

    Returns
    -------
    Tracked
        The model, its ``(N, M, L, S)`` int32 images and their ``(N, M, L, S, q)`` uint8
        codes: ``4 + q`` bytes an image, ``N M L S`` images in all.
    """
    if not isinstance(partition, TreePartition):
        raise InputError("partition", type(partition).__name__, "Pass a TreePartition "
                         "(TreePartition.uniform(system.domain, shape)): images are tracked "
                         "for refinements.")
    plan = _plan(system, partition, _Options(samples_per_box, seed, sampling, exit,
                                             CHUNK_SAMPLES, check_bool("quiet", quiet)), engine)
    model, tracked = _discretize(plan, None, target_radius, "lebesgue", None, True)
    assert tracked is not None
    return Tracked(model, *tracked)


def _discretize(plan: _Plan, target: np.ndarray | None, target_radius: Any,
                measure: str | np.ndarray, client: Any, keep_images: bool
                ) -> tuple[TransferModel, tuple[np.ndarray, np.ndarray] | None]:
    """The build of :func:`discretize_partition`, and the images and codes where kept."""
    system, partition, o = plan.system, plan.partition, plan.options
    first = partition.sample_points(o.samples, o.sampling, o.seed,
                                    boxes=(0, min(partition.n_boxes, 64)))
    _check_control_free(system, _as_grid(partition), first, o.exit)
    target_idx = _target(plan, target, target_radius)
    m = _measure(partition, measure)
    t0 = time.perf_counter()
    rows, G, used, images = (_tracked_rows(plan) if keep_images and client is None
                             else _run(plan, None, client, keep_images))
    N = partition.n_boxes
    P = tuple(_concat(r, N) for r in rows)
    elapsed = time.perf_counter() - t0
    return TransferModel(P, G, target_idx, m, system.controls, None, _params(plan, used),
                         build_seconds=elapsed, system=system, partition=partition), images


def _tracked_rows(plan: _Plan) -> tuple[list[list[Rows]], np.ndarray, str,
                                        tuple[np.ndarray, np.ndarray] | None]:
    """:func:`_run` with the images kept, on the compiled engine with the pieces of a tracked
    rebuild (every box taken as a half that drew all its points): each chunk of boxes mapped
    under every (control, noise value) in one flow and one location (:func:`_mapped`), the
    rows of the controls assembled together (:func:`_assembled`); the rows, costs, images
    and codes of :func:`_run`'s blocks bit for bit, without their flow and location per
    control. On the numpy engine, or where the field does not compile, :func:`_run` itself
    (which falls back or raises as it does)."""
    system, tree, o = plan.system, plan.partition, plan.options
    if plan.engine != "compiled" or not isinstance(tree, TreePartition):
        return _run(plan, None, None, True)
    M, L, S, q, N = (system.n_controls, system.noise.n_values, o.samples, tree.dim,
                     tree.n_boxes)
    images = np.empty((N, M, L, S), dtype=np.int32)
    codes = np.empty((N, M, L, S, q), dtype=np.uint8)
    G = np.empty((M, N))
    per = max(1, CHUNK_SAMPLES // (M * L * S))
    bar = progress(total=N, desc="Ulam matrices", unit="box", disable=o.quiet)
    try:
        for lo in range(0, N, per):
            hi = min(lo + per, N)
            pts = tree.sample_points(S, o.sampling, o.seed, boxes=(lo, hi))
            _mapped(plan, images.reshape(N, -1), codes.reshape(N, -1, q),
                    np.arange(lo, hi), pts, None, plan.engine)
            G[:, lo:hi] = _costs(system, _as_grid(tree), pts, 0, hi - lo, tuple(range(M)), lo)
            bar.update(hi - lo)
    except NotCompilable:
        return _run(plan, None, None, True)
    finally:
        bar.close()
    parts = _assembled(images, [np.arange(N)] * M, system.noise.probs, N, plan.engine)
    return [[part] for part in parts], G, plan.engine, (images, codes)


@dataclass(frozen=True)
class _Options:
    samples: int
    seed: int | None
    sampling: str
    exit: str
    chunk_samples: int
    quiet: bool


@dataclass(frozen=True)
class _Plan:
    system: ControlledSystem
    partition: Partition
    options: _Options
    engine: str
    auto: bool


def _plan(system: ControlledSystem, partition: Partition, o: _Options, engine: str) -> _Plan:
    """The checked options, the engine, and a seed drawn once where none was given (every
    block must draw from the same streams)."""
    if not isinstance(system, ControlledSystem):
        raise InputError("system", type(system).__name__, "Pass an lmcontrol ControlledSystem.")
    if not isinstance(partition, Partition):
        raise InputError("partition", type(partition).__name__,
                         "Pass a TreePartition or a BoxGrid.")
    if partition.domain != system.domain:
        raise InputError("partition", partition.domain.lower.tolist() + partition.domain.upper
                         .tolist(), "Partition the system's own domain (TreePartition.uniform("
                         "system.domain, shape)).", problem="another domain")
    check_exit(o.exit)
    check_choice("sampling", o.sampling, TREE_SAMPLINGS if isinstance(partition, TreePartition)
                 else ("random", "grid"))
    seed = check_seed(o.seed)
    if seed is None:
        seed = int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> 1)
    S = int(partition.sample_points(o.samples, o.sampling, seed, boxes=(0, 1)).shape[1])
    o = _Options(S, seed, o.sampling, o.exit, check_int("chunk_samples", o.chunk_samples,
                                                         minimum=1), o.quiet)
    return _Plan(system, partition, o, resolve_engine(engine, system), engine == "auto")


def _measure(partition: Partition, measure: str | np.ndarray) -> np.ndarray:
    """The measure m: the boxes' volumes for ``"lebesgue"``, else the array given (checked by
    the model)."""
    if not isinstance(measure, str):
        return measure
    if measure != "lebesgue":
        raise InputError("measure", measure, "Use 'lebesgue' or pass an (N,) array.")
    return partition.volumes()


def _target(plan: _Plan, target: object, radius: object) -> np.ndarray:
    """The target boxes: given, or those meeting ``equilibrium +- radius``."""
    if target is not None:
        return TransferModel._check_target(target, plan.partition.n_boxes)
    r = check_radius(radius, plan.partition.dim)
    return plan.partition.target_boxes(plan.system.equilibrium, r)


def _run(plan: _Plan, boxes: np.ndarray | None = None, client: Any = None,
         keep_images: bool = False
         ) -> tuple[list[list[Rows]], np.ndarray, str, tuple[np.ndarray, np.ndarray] | None]:
    """Every block, in order, behind one progress bar, here or on ``client``; the engine the
    blocks ran on (``"auto"`` falls back to numpy where the field does not compile, with a
    warning), and with ``keep_images`` (on a tree) the ``(N, M, L, S)`` boxes of the samples'
    images and their ``(N, M, L, S, q)`` codes (:meth:`TreePartition.locate`; else None).
    With ``boxes`` (a tree's box indices) only their rows, in that order (``G`` then has one
    column each)."""
    system, o = plan.system, plan.options
    N = plan.partition.n_boxes if boxes is None else boxes.size
    per_block = max(1, o.chunk_samples // (system.noise.n_values * o.samples))
    ranges = [(lo, min(lo + per_block, N)) for lo in range(0, N, per_block)]
    spec = _BlockSpec(system, plan.partition, o, plan.engine, boxes, keep_images)
    done: dict[int, UlamBlock] = {}
    G = np.empty((system.n_controls, N))
    shape = (N, system.n_controls, system.noise.n_values, o.samples)
    images = np.empty(shape, dtype=np.int32) if keep_images else None
    codes = (np.empty((*shape, plan.partition.dim), dtype=np.uint8) if keep_images
             else None)
    bar = progress(total=N, desc="Ulam matrices", unit="box", disable=o.quiet)

    def collect(blk: UlamBlock) -> None:
        done[blk.lo] = blk
        G[:, blk.lo:blk.hi] = blk.G
        if images is not None and blk.images is not None:
            images[blk.lo:blk.hi] = blk.images
        if codes is not None and blk.codes is not None:
            codes[blk.lo:blk.hi] = blk.codes
        bar.update(blk.hi - blk.lo)

    try:
        try:
            _farm(spec, ranges, collect, client)
        except NotCompilable as e:
            if not plan.auto or (client is None and done):
                raise
            warnings.warn(f"{e} The build runs on the numpy engine.", stacklevel=4)
            spec = replace(spec, engine="numpy")
            _farm(spec, ranges, collect, client)  # every block again
    finally:
        bar.close()
    rows = [[done[lo].rows[a] for lo, _ in ranges] for a in range(system.n_controls)]
    tracked = None if images is None or codes is None else (images, codes)
    return rows, G, spec.engine, tracked


@dataclass(frozen=True)
class _BlockSpec:
    """What a block of rows needs besides its range (sent once to every Dask worker)."""

    system: ControlledSystem
    partition: Partition
    options: _Options
    engine: str
    boxes: np.ndarray | None
    keep_images: bool = False


def _block_task(spec: _BlockSpec, lo: int, hi: int) -> UlamBlock:
    """The rows and costs of boxes ``lo..hi-1`` (or of ``spec.boxes[lo:hi]``, numbered
    ``lo..hi-1``), from their own sample points: one block, here or on a worker."""
    o, boxes = spec.options, spec.boxes
    if boxes is None:
        pts = spec.partition.sample_points(o.samples, o.sampling, o.seed, boxes=(lo, hi))
    else:
        assert isinstance(spec.partition, TreePartition)
        pts = spec.partition.points_of(boxes[lo:hi], o.samples, o.sampling, o.seed)
    return partition_block(spec.system, spec.partition, pts, lo, engine=spec.engine,
                           exit=o.exit, keep_images=spec.keep_images)


def _farm(spec: _BlockSpec, ranges: Sequence[tuple[int, int]],
          collect: Callable[[UlamBlock], None], client: Any) -> None:
    """Every block of ``ranges``, in order here or on ``client``'s workers
    (:func:`lmcontrol.model.distributed.map_blocks`), each passed to ``collect``."""
    if client is None:
        for lo, hi in ranges:
            collect(_block_task(spec, lo, hi))
        return
    from . import distributed

    distributed.map_blocks(client, spec, _block_task, ranges, collect, "tree-rows")


class Rebuild(NamedTuple):
    """What :func:`refine_model` returns: the model of the refined partition, the boxes whose
    rows were computed from their sample points (with tracked images: the halves of split
    boxes and the boxes with an image in a split box), the number of rows reused, and the
    images of the new partition and their codes where they were tracked (else None)."""

    model: TransferModel
    rebuilt: np.ndarray
    reused: int
    images: np.ndarray | None = None
    codes: np.ndarray | None = None


def refine_model(model: TransferModel, system: ControlledSystem, refinement: Refinement, *,
                 target_radius: float | Sequence[float] | np.ndarray | None = None,
                 engine: str | None = None, quiet: bool = False, client: Any = None,
                 images: np.ndarray | None = None, codes: np.ndarray | None = None
                 ) -> Rebuild:
    """The model of ``refinement.partition`` from the model of the partition it refined,
    equal to ``discretize_partition`` of the new partition with the model's own options (its
    ``params``: samples, seed, sampling, exit; the Lebesgue measure), bit for bit.

    A row is reused when its box was not split and none of its images lands in a split box:
    its entries are the old ones, the columns renumbered by ``refinement.old_to_new`` (which
    keeps their order). Every other row (the halves of split boxes, and the unsplit boxes with
    mass in a split box, whose images must be located again) is built from its sample points,
    which a refinement leaves unchanged (:meth:`TreePartition.points_of`).

    Parameters
    ----------
    model
        A model built by :func:`discretize_partition` (or this function) on the refined
        partition's parent.
    system
        The system it was built from.
    refinement
        :meth:`TreePartition.refine`'s result.
    target_radius
        As for :func:`discretize_partition` (the target is located again on the new boxes).
    engine
        As for :func:`discretize_partition`; default the engine the model was built with.
    quiet
        Turn the progress bar off.
    client
        A ``dask.distributed.Client``: the rebuilt rows' blocks are built on its workers, as
        by :func:`discretize_partition`; None: here.
    images
        The model's tracked images (:func:`discretize_tracked`, or the ``images`` of the
        :class:`Rebuild` that made the model; not with a client): then an image that landed
        in a split box goes to the half its code names, and is mapped and located again
        (:func:`_relocated`) only where its code has no side left; a half of a split box
        takes the images of the points it keeps from its parent (``sampling="nested"``,
        :meth:`TreePartition.points_and_origins`) the same way and maps only the points it
        draws (:func:`_drawn_images`); the rows of the halves and of the boxes with an
        image in a split box are assembled from the images; the result is the same model,
        and :attr:`Rebuild.images` and :attr:`Rebuild.codes` the new partition's.
    codes
        The images' codes (:attr:`Tracked.codes`, :attr:`Rebuild.codes`); None: every image
        in a split box is mapped and located again.
    """
    new = refinement.partition
    prm = model.params
    if not isinstance(model.partition, TreePartition) or (
            model.n_boxes != refinement.old_to_new.size):
        raise InputError("model", model.n_boxes, "Pass the model discretize_partition built "
                         "on the partition that was refined.", problem="another partition")
    plan = _plan(system, new, _Options(prm["samples_per_box"], prm["seed"], prm["sampling"],
                                       prm["exit"], CHUNK_SAMPLES, check_bool("quiet", quiet)),
                 engine or str(prm["engine"]))
    o2n = refinement.old_to_new
    split = o2n < 0
    if images is not None:
        if client is not None:
            raise InputError("images", "tracked images", "Rebuild without the tracked images "
                             "on a Dask client (their rows are built on the workers).",
                             problem="images with a client")
        return _refine_tracked(model, plan, refinement, images, codes, target_radius)
    keep = ~split
    for A in model.P:  # unsplit rows with an image in a split box
        keep[np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))[split[A.indices]]] = False
    reuse_old = np.flatnonzero(keep)
    fresh = np.setdiff1d(np.arange(new.n_boxes), o2n[reuse_old])
    t0 = time.perf_counter()
    rows, G_new, used, _ = _run(plan, fresh, client)
    G = np.empty((system.n_controls, new.n_boxes))
    G[:, o2n[reuse_old]] = model.G[:, reuse_old]
    G[:, fresh] = G_new
    P = tuple(_merge(A, o2n, reuse_old, fresh, r, new.n_boxes)
              for A, r in zip(model.P, rows, strict=True))
    target = _target(plan, None, target_radius)
    out = TransferModel(P, G, target, new.volumes(), system.controls, None, _params(plan, used),
                        build_seconds=time.perf_counter() - t0, system=system, partition=new)
    return Rebuild(out, fresh, int(reuse_old.size))


def _refine_tracked(model: TransferModel, plan: _Plan, refinement: Refinement,
                    images: np.ndarray, codes: np.ndarray | None, target_radius: Any
                    ) -> Rebuild:
    """:func:`refine_model` with the old partition's images ``(N_old, M, L, S)`` and codes
    ``(N_old, M, L, S, q)``: every image of an unsplit box, and of a point a half keeps
    from its parent, renumbered or sent to the half its code names (:func:`_sent_to_halves`),
    the points the halves draw mapped (:func:`_drawn_images`), the images whose code has no
    side left located again (:func:`_relocated`), and per control the rows of the halves and
    of the boxes with an image in a split box assembled from their images; every other row
    is the old one renumbered."""
    system, new, o = plan.system, plan.partition, plan.options
    assert isinstance(new, TreePartition)
    M, L, S, q = system.n_controls, system.noise.n_values, o.samples, new.dim
    o2n = refinement.old_to_new
    split = o2n < 0
    if images.shape != (model.n_boxes, M, L, S):
        raise InputError("images", images.shape, f"Pass the ({model.n_boxes}, {M}, {L}, {S}) "
                         "images tracked for this model.", problem="another model's images")
    if codes is None:
        codes = np.ones((*images.shape, q), dtype=np.uint8)  # no side known: locate again
    elif codes.shape != (*images.shape, q):
        raise InputError("codes", codes.shape, f"Pass the {(*images.shape, q)} codes tracked "
                         "with the images.", problem="another model's codes")
    t0 = time.perf_counter()
    assert isinstance(model.partition, TreePartition)
    old_nodes = model.partition.leaf_node
    K = M * L * S
    unsplit = np.flatnonzero(~split)
    dest = o2n[unsplit]
    halves = np.setdiff1d(np.arange(new.n_boxes), dest)
    tracked = np.empty((new.n_boxes, M, L, S), dtype=np.int32)  # the new partition's images
    sides = np.empty((new.n_boxes, M, L, S, q), dtype=np.uint8)
    flat, flat_sides = tracked.reshape(new.n_boxes, K), sides.reshape(new.n_boxes, K, q)
    old, old_sides = images.reshape(model.n_boxes, K), codes.reshape(model.n_boxes, K, q)
    table = _halves_table(refinement, old_nodes)
    same = np.broadcast_to(np.arange(S), (unsplit.size, S))
    moved, stale = _sent_to_halves(refinement, table, old, old_sides, unsplit, same, dest,
                                   flat, flat_sides, L * S)
    # a half's points: those of its parent on its side (their images sent on as any other),
    # then its own (-2 here: mapped below, with the images whose codes ran out); a half that
    # inherits none (every "random" one) is left to _drawn_images whole
    pts_h, origin = new.points_and_origins(halves, S, o.sampling, o.seed)
    heirs = np.flatnonzero((origin >= 0).any(axis=1))
    _, stale_h = _sent_to_halves(refinement, table, old, old_sides,
                                 refinement.parent[halves[heirs]], origin[heirs], halves[heirs],
                                 flat, flat_sides, L * S)
    used = plan.engine
    _drawn_images(plan, flat, flat_sides, halves, pts_h, origin, used)
    rows = np.flatnonzero(stale | stale_h)  # (codes run out)
    at = np.flatnonzero(tracked[rows].reshape(-1) == -2)
    hits = np.unravel_index(at, (rows.size, M, L, S))
    _relocated(plan, tracked, sides, (rows[hits[0]], *hits[1:]), used, (halves, pts_h))
    G = np.empty((M, new.n_boxes))
    G[:, dest] = model.G[:, unsplit]
    per = max(1, CHUNK_SAMPLES // (L * S))
    for c0 in range(0, halves.size, per):
        G[:, halves[c0:c0 + per]] = _costs(system, _as_grid(new), pts_h, c0,
                                           min(c0 + per, halves.size), tuple(range(M)))
    # per control the rows to assemble: the halves, then the boxes whose images under that
    # control landed in a split box
    fresh = [np.concatenate([halves, np.flatnonzero(moved[:, a])]) for a in range(M)]
    parts = _assembled(tracked, fresh, system.noise.probs, new.n_boxes, used)
    P = [_merge(model.P[a], o2n, unsplit[~moved[dest, a]], fresh[a], [parts[a]], new.n_boxes)
         for a in range(M)]
    target = _target(plan, None, target_radius)
    out = TransferModel(tuple(P), G, target, new.volumes(), system.controls, None,
                        _params(plan, used), build_seconds=time.perf_counter() - t0,
                        system=system, partition=new)
    changed = np.flatnonzero(moved.any(axis=1))
    rebuilt = np.union1d(halves, changed)
    return Rebuild(out, rebuilt, int(unsplit.size - changed.size), tracked, sides)


def _assembled(tracked: np.ndarray, fresh: list[np.ndarray], probs: np.ndarray, N: int,
               engine: str) -> list[Rows]:
    """Per control a, the CSR rows of the boxes ``fresh[a]`` from their images under it
    (``tracked`` ``(N, M, L, S)``), the controls taken together in calls of about
    :data:`CHUNK_SAMPLES` images (so that a refinement of a few boxes pays the assembly's
    fixed cost once, not once per control, and a large one holds one control's at a time)."""
    L, S = tracked.shape[2:]
    out: list[Rows] = []
    a0 = 0
    while a0 < len(fresh):
        a1, rows = a0 + 1, fresh[a0].size
        while a1 < len(fresh) and (rows + fresh[a1].size) * L * S <= CHUNK_SAMPLES:
            rows += fresh[a1].size
            a1 += 1
        at = np.concatenate([[0], np.cumsum([f.size for f in fresh[a0:a1]])])
        ctrl = np.repeat(np.arange(a0, a1), np.diff(at))
        indptr, cols, vals = _assemble(tracked[np.concatenate(fresh[a0:a1]), ctrl], probs, N,
                                       engine)
        for k in range(a1 - a0):
            lo, hi = indptr[at[k]], indptr[at[k + 1]]
            out.append((indptr[at[k]:at[k + 1] + 1] - lo, cols[lo:hi], vals[lo:hi]))
        a0 = a1
    return out


def _halves_table(refinement: Refinement, old_nodes: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per old box (of the refined tree whose leaves' nodes are ``old_nodes``): the dimension
    it was split along, its lower half and its upper half in the new partition (-1 for an
    unsplit box)."""
    o2n = refinement.old_to_new
    born = np.flatnonzero(o2n[refinement.parent] < 0)  # the halves, lower before upper
    low = np.full(o2n.size, -1, dtype=np.int64)
    low[refinement.parent[born[0::2]]] = born[0::2]
    high = np.where(low >= 0, low + 1, -1)
    return refinement.partition.split_dim[old_nodes], low, high


def _sent_to_halves(refinement: Refinement, table: tuple[np.ndarray, np.ndarray, np.ndarray],
                    images: np.ndarray, codes: np.ndarray, rows: np.ndarray, slots: np.ndarray,
                    dest: np.ndarray, out: np.ndarray, out_codes: np.ndarray, group: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``rows`` of old-partition images ``(n, K)`` and their codes ``(n, K, q)`` (the
    old boxes' split dimensions and halves in ``table``, :func:`_halves_table`) as images of
    the new partition,
    written into rows ``dest`` of ``out`` ``(N_new, K)`` and ``out_codes``, sample t of each
    (control, noise value) from sample ``slots[r, t]`` (-2 and code 1 where that is
    negative: a point with no image yet): a box renumbered,
    -1 kept, an image in a split box sent to the half the next side of its code names
    (:func:`~lmcontrol.model.partition.next_side`, the side dropped), -2 where its code has
    none left. Returns ``moved`` ``(N_new, K // group)`` (the row of that control had an
    image in a split box) and ``stale`` ``(N_new,)`` (the box has a -2); compiled where numba
    is."""
    o2n = refinement.old_to_new
    dims, low, high = table
    fast = kernels.refine_images(images, codes, rows, slots, o2n, table, group, out,
                                 out_codes, dest)
    if fast is not None:
        return fast
    n, S = slots.shape
    if n == 0:
        return (np.zeros((out.shape[0], out.shape[1] // group), dtype=bool),
                np.zeros(out.shape[0], dtype=bool))
    take = np.maximum(slots, 0)[:, None, :]
    old = np.take_along_axis(images[rows].reshape(n, -1, S), take, axis=2).reshape(n, -1)
    oc = np.take_along_axis(codes[rows].reshape(n, -1, S, codes.shape[2]), take[..., None],
                            axis=2).reshape(n, -1, codes.shape[2])
    none = np.broadcast_to((slots < 0)[:, None, :], (n, old.shape[1] // S, S)).reshape(n, -1)
    old = old.astype(np.int64)
    now = np.where(old < 0, -1, o2n[np.maximum(old, 0)])
    now[none] = -2
    oc[none] = 1
    r, c = np.nonzero((old >= 0) & (now < 0) & ~none)
    v = old[r, c]
    side, rest = next_side(oc[r, c, dims[v]])
    now[r, c] = np.where(side < 0, -2, np.where(side == 1, high[v], low[v]))
    oc[r, c, dims[v]] = rest
    out[dest], out_codes[dest] = now, oc
    moved = np.zeros((out.shape[0], out.shape[1] // group), dtype=bool)
    moved[dest[r], c // group] = True
    stale = np.zeros(out.shape[0], dtype=bool)
    stale[dest[r[side < 0]]] = True
    stale[dest[none.any(axis=1)]] = True
    return moved, stale


def _drawn_images(plan: _Plan, flat: np.ndarray, flat_sides: np.ndarray, halves: np.ndarray,
                  points: np.ndarray, origin: np.ndarray, engine: str) -> None:
    """The images and codes of the points the halves of split boxes drew for themselves
    (``origin < 0`` in :meth:`TreePartition.points_and_origins`), written into the new
    partition's flat images ``flat`` ``(N, K)`` and codes ``flat_sides`` ``(N, K, q)`` by
    :func:`_mapped`: a half that drew all its points (``sampling="random"``) as a box of S
    samples, its images written as one block of its row; the points of the others one by one
    (each as a box of one sample)."""
    drawn = origin < 0
    whole: np.ndarray = np.all(drawn, axis=1)
    if whole.any():
        rows = np.flatnonzero(whole)
        _mapped(plan, flat, flat_sides, halves[rows], points[rows], None, engine)
    hr, hs = np.nonzero(drawn & ~whole[:, None])
    if hr.size:
        _mapped(plan, flat, flat_sides, halves[hr], points[hr, hs][:, None, :], hs, engine)


def _mapped(plan: _Plan, flat: np.ndarray, flat_sides: np.ndarray, boxes: np.ndarray,
            x: np.ndarray, slot: np.ndarray | None, engine: str) -> None:
    """Map the points ``x`` ``(n, s, q)`` of boxes ``boxes`` (``(n,)``) and write their
    images and codes into the new partition's ``flat`` ``(N, K)`` and ``flat_sides``: with
    ``slot`` None, ``x[k]`` are all S samples of box ``boxes[k]``; else ``x[k]`` is the one
    sample ``slot[k]`` of it (``s = 1``). Every (control, noise value) of a chunk of boxes
    is one flow and one location (:func:`_image_jobs`), so that a refinement of a few boxes
    pays the kernels' fixed costs once, not once per control."""
    system, new = plan.system, plan.partition
    assert isinstance(new, TreePartition)
    M, L = system.n_controls, system.noise.n_values
    S, q, s = flat.shape[1] // (M * L), new.dim, x.shape[1]
    ctrl, noise, job = _image_jobs(system)
    J = ctrl.size
    images = flat.reshape(-1, M, L, S)
    codes = flat_sides.reshape(-1, M, L, S, q)
    controls = np.asarray(system.controls, dtype=float)
    values = np.asarray(system.noise.values, dtype=float)
    per = max(1, CHUNK_SAMPLES // (J * s))
    for c0 in range(0, boxes.size, per):
        n = min(per, boxes.size - c0)
        b = boxes[c0:c0 + n]
        # laid out (box, job, sample), so that a box's images are one block of its row
        pts = np.broadcast_to(x[c0:c0 + n][:, None], (n, J, s, q)).reshape(n * J * s, q)
        u = np.broadcast_to(controls[ctrl][None, :, None], (n, J, s, controls.shape[1]))
        xi = np.broadcast_to(values[noise][None, :, None], (n, J, s, values.shape[1]))
        y = _flow_points(system, pts, u.reshape(n * J * s, -1), xi.reshape(n * J * s, -1),
                         engine)
        if not np.isfinite(y).all():  # (one pass over the flat array; rows only to report)
            bad = int(np.argmin(np.all(np.isfinite(y), axis=1)))
            k, j = divmod(bad // s, J)
            raise _nonfinite("image", y[bad], int(ctrl[j]), int(noise[j]), int(b[k]),
                             values[noise[j]], _as_grid(new))
        got, code = new.locate(y, exit=plan.options.exit)
        # (n, J, s) per job -> (n, M, L, s) per (control, noise value), an erased input's
        # image under every control
        every = (slice(None),) if J == M * L else (slice(None), job)  # (no control erased)
        got_all = got.reshape(n, J, s)[every].reshape(n, M, L, s)
        code_all = code.reshape(n, J, s, q)[every].reshape(n, M, L, s, q)
        if slot is None:
            images[b] = got_all
            codes[b] = code_all
        else:
            j = slot[c0:c0 + n]
            images[b, :, :, j] = got_all[..., 0]
            codes[b, :, :, j] = code_all[..., 0, :]


def _image_jobs(system: ControlledSystem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The distinct flows of a sample point: ``(J,)`` controls and ``(J,)`` noise values (a
    noise value that erases the control once, under control 0, first; then every other
    under every control), and the ``(M, L)`` job of every (control, noise value)."""
    M, L = system.n_controls, system.noise.n_values
    free = _control_free_values(system)
    dep = np.setdiff1d(np.arange(L), free).astype(np.int64)
    ctrl = np.concatenate([np.zeros(free.size, np.int64), np.repeat(np.arange(M), dep.size)])
    noise = np.concatenate([free, np.tile(dep, M)])
    job = np.empty((M, L), dtype=np.int64)
    job[:, free] = np.arange(free.size)
    job[:, dep] = free.size + np.arange(M * dep.size).reshape(M, dep.size)
    return ctrl, noise, job


def _flow_points(system: ControlledSystem, x: np.ndarray, u: np.ndarray, xi: np.ndarray,
                 engine: str) -> np.ndarray:
    """The images of the points ``x`` ``(n, q)`` under their own controls ``u`` and noise
    values ``xi``: the compiled flow (:func:`lmcontrol.kernels.flow_points`) or the system's
    ``step`` (numpy), point by point the build's floats."""
    if engine == "compiled":
        flow = system.flow
        assert flow is not None
        try:
            return kernels.flow_points(flow.vector_field, x, u, xi, flow.dt, flow.substeps)
        except Exception as e:
            from numba.core.errors import NumbaError

            if isinstance(e, NumbaError):
                raise _not_compilable(system, e) from e
            raise
    y = np.asarray(system.step(x, u, xi), dtype=float)
    if y.shape != x.shape:
        raise InputError("system.step", y.shape,
                         f"step must return an array of shape (n, {x.shape[1]}).")
    return y


def _relocated(plan: _Plan, now: np.ndarray, sides: np.ndarray, hits: tuple[np.ndarray, ...],
               engine: str, known: tuple[np.ndarray, np.ndarray] | None = None) -> None:
    """Map again, in place in the new partition's images ``now`` ``(N, M, L, S)`` and their
    codes ``sides``, those at ``hits`` (the index arrays ``(box, control, noise value,
    sample)``): each such sample from its sample point (unchanged by a refinement; ``known``
    = ``(boxes, points)`` gives those of sorted boxes already drawn), in flows of up to
    ``CHUNK_SAMPLES`` points under their own controls and noise values, on the ``engine`` the
    build ran on (point by point the build's floats), located by the new partition's
    :meth:`~TreePartition.locate`. Under a noise value that erases the control
    (``system.control_free_noise``) every control's image is the same (the build maps it
    once, under control 0): it is mapped once, under control 0."""
    system, new, o = plan.system, plan.partition, plan.options
    assert isinstance(new, TreePartition)
    k, a, l, j = hits
    if k.size == 0:
        return
    free = np.zeros(system.noise.n_values, dtype=bool)
    free[_control_free_values(system)] = True
    once = ~free[l] | (a == 0)
    k, a, l, j = k[once], a[once], l[once], j[once]
    mark = np.zeros(now.shape[0], dtype=bool)
    mark[k] = True
    boxes = np.flatnonzero(mark)  # (sorted, without a sort of the hits)
    row = np.empty(now.shape[0], dtype=np.int64)
    row[boxes] = np.arange(boxes.size)
    at = row[k]
    pts = np.empty((boxes.size, o.samples, new.dim))
    have = np.zeros(boxes.size, dtype=bool)
    if known is not None and known[0].size:
        pos = np.minimum(np.searchsorted(known[0], boxes), known[0].size - 1)
        have = known[0][pos] == boxes
        pts[have] = known[1][pos[have]]
    if not have.all():
        pts[~have] = new.points_of(boxes[~have], o.samples, o.sampling, o.seed)
    controls = np.asarray(system.controls, dtype=float)
    values = np.asarray(system.noise.values, dtype=float)
    N, M, L, S = now.shape
    flat, flat_sides = now.reshape(-1), sides.reshape(-1, new.dim)
    for c0 in range(0, k.size, CHUNK_SAMPLES):
        c = slice(c0, c0 + CHUNK_SAMPLES)
        kc, ac, lc, jc = k[c], a[c], l[c], j[c]
        x = pts[at[c], jc]
        u = controls[np.where(free[lc], 0, ac)]
        xi = values[lc]
        got, code = new.locate(_flow_points(system, x, u, xi, engine), exit=o.exit)
        # flat entries (box, control, noise value, sample); an erased input's for every control
        shared = free[lc]
        every = np.broadcast_to(np.arange(M), (int(shared.sum()), M))
        ctrl = np.concatenate([ac[~shared], every.ravel()])
        pick = np.concatenate([np.flatnonzero(~shared), np.repeat(np.flatnonzero(shared), M)])
        at_flat = ((kc[pick] * M + ctrl) * L + lc[pick]) * S + jc[pick]
        flat[at_flat] = got[pick]
        flat_sides[at_flat] = code[pick]


def _merge(A: sp.csr_matrix, o2n: np.ndarray, reuse_old: np.ndarray, fresh: np.ndarray,
           parts: list[Rows], N: int) -> FrozenCSR:
    """The new ``N x N`` matrix, frozen on its arrays: the old rows ``reuse_old`` of ``A`` at
    rows ``o2n[reuse_old]`` with their columns renumbered (none of them has an entry in a
    split box, and ``o2n`` keeps the order of the others, so they stay sorted), the rows of
    the blocks ``parts`` (the assembly's: sorted), in order, at rows ``fresh``, without their
    explicit zeros; in one compiled pass where numba is (:func:`kernels.merge_rows`), else
    in numpy (:func:`_merge_numpy`), the same arrays."""
    joined = None if len(parts) == 1 else _concat(parts, fresh.size, N)
    rows = parts[0] if joined is None else (joined.indptr, joined.indices, joined.data)
    fast = kernels.merge_rows((A.indptr, A.indices, A.data), o2n, reuse_old, rows, fresh, N,
                              lambda nnz: index_dtype(N, nnz))
    if fast is not None:
        indptr, indices, data = fast
        return FrozenCSR.adopt(data, indices, indptr, (N, N))
    return _merge_numpy(A, o2n, reuse_old, fresh,
                        joined if joined is not None else _concat(parts, fresh.size, N))


def _merge_numpy(A: sp.csr_matrix, o2n: np.ndarray, reuse_old: np.ndarray, fresh: np.ndarray,
                 B: sp.csr_matrix) -> FrozenCSR:
    """:func:`_merge` in numpy, from the new rows as one matrix ``B`` (:func:`_concat`'s:
    sorted, without zeros)."""
    N = B.shape[1]
    dest = np.concatenate([o2n[reuse_old], fresh])
    src_ptr = np.concatenate([A.indptr[reuse_old], B.indptr[:-1] + A.nnz])
    counts = np.concatenate([np.diff(A.indptr)[reuse_old], np.diff(B.indptr)])
    cols = np.concatenate([o2n[A.indices], B.indices])
    data = np.concatenate([A.data, B.data])
    indptr = np.zeros(N + 1, dtype=np.int64)
    indptr[dest + 1] = counts
    np.cumsum(indptr, out=indptr)
    order = np.argsort(dest, kind="stable")
    starts, lens = src_ptr[order], counts[order]
    take = np.repeat(starts - np.cumsum(lens) + lens, lens) + np.arange(int(lens.sum()))
    idx = index_dtype(N, take.size)
    return FrozenCSR.adopt(data[take], cols[take].astype(idx, copy=False),
                           indptr.astype(idx, copy=False), (N, N))


def point_boxes(system: ControlledSystem, partition: Partition, points: np.ndarray, a: int, *,
                engine: str = "auto", exit: str = "saturate") -> np.ndarray:
    """``(n, L, S)``: the box of the image of every sample point ``points[k, s]`` under
    control ``a`` and every noise value (the build's own images, on either engine; -1 where
    ``exit="exit"`` loses it). What the adaptive indicators read point by point."""
    eng = resolve_engine(engine, system)
    n = points.shape[0]
    every = np.arange(system.noise.n_values, dtype=np.int64)
    return np.asarray(_images(system, partition, points, (0, n, 0), a, every, exit, eng,
                              False)[0])


def partition_block(system: ControlledSystem, partition: Partition, points: np.ndarray,
                    first: int, *, engine: str = "auto", exit: str = "saturate",
                    keep_images: bool = False) -> UlamBlock:
    """The Ulam rows and costs of boxes ``first .. first + len(points) - 1`` of ``partition``
    for every control (the unit of :func:`discretize_partition`).

    Parameters
    ----------
    system
        The system.
    partition
        The boxes.
    points
        ``(n, S, q)``: ``points[k]`` are the samples of box ``first + k``
        (``partition.sample_points(..., boxes=(first, first + n))``).
    first
        The first box.
    engine, exit
        As for :func:`lmcontrol.discretize`.
    keep_images
        Also return the box of every sample's image (:attr:`UlamBlock.images`).

    Returns
    -------
    UlamBlock
        Rows ``first .. first + n - 1`` of every ``P[a]`` (global column indices) and their
        costs.
    """
    eng = resolve_engine(engine, system)
    n, N = points.shape[0], partition.n_boxes
    if points.ndim != 3 or points.shape[2] != partition.dim or not 0 <= first <= N - n:
        raise InputError("points", points.shape, f"Give the (n, S, {partition.dim}) sample "
                         f"points of boxes first..first+n-1 of the {N} boxes.")
    grid = _as_grid(partition)
    sides = keep_images and isinstance(partition, TreePartition)
    noise = system.noise
    L, S = noise.n_values, points.shape[1]
    free = _control_free_values(system)
    dep = np.setdiff1d(np.arange(L), free).astype(np.int64)

    def images_of(a: int, which: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        return _images(system, partition, points, (0, n, first), a, which, exit, eng, sides)

    ctrl = tuple(range(system.n_controls))
    shared = images_of(0, free) if free.size and ctrl else None
    rows = []
    kept = np.empty((n, len(ctrl), L, S), dtype=np.int32) if keep_images else None
    codes = (np.empty((n, len(ctrl), L, S, partition.dim), dtype=np.uint8) if sides
             else None)
    for a in ctrl:
        own = images_of(a, dep) if dep.size else None
        idx = _merged(None if shared is None else shared[0], free,
                      None if own is None else own[0], dep, (n, L, S))
        rows.append(_assemble(idx, noise.probs, N, eng))
        if kept is not None:
            kept[:, a] = idx
        if codes is not None:
            for got, which in ((shared, free), (own, dep)):
                if got is not None and got[1] is not None:
                    codes[:, a, which] = got[1]
    G = _costs(system, grid, points, 0, n, ctrl, first)
    return UlamBlock(first, first + n, ctrl, tuple(rows), G, images=kept, codes=codes)


def _as_grid(partition: Partition) -> Any:
    """The partition where ``ulam_block``'s helpers take "the grid": they read only
    ``n_boxes``, ``dim``, ``index`` and ``centers`` (the last in error messages), which every
    :class:`Partition` has; their annotations say ``BoxGrid`` until they are widened."""
    return partition


def _images(system: ControlledSystem, partition: Partition, points: np.ndarray,
            rows: tuple[int, int, int], a: int, noise_idx: np.ndarray, exit: str, engine: str,
            sides: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """The ``(hi - lo, L', S)`` boxes of the images of ``points[lo:hi]`` under control ``a``
    and the noise values ``noise_idx``, and with ``sides`` their ``(hi - lo, L', S, q)`` codes
    (:meth:`TreePartition.locate`; else None): on the compiled engine the flow of
    :func:`lmcontrol.kernels.flow_points` on the points laid out as
    :func:`lmcontrol.kernels.image_boxes` lays them out (noise value, box, sample), on numpy
    the reference step (``ulam_block``'s), located by :meth:`Partition.index`; both as views
    of the flat located arrays (their readers copy them where they write them)."""
    lo, hi, first = rows
    n, S, q = hi - lo, points.shape[1], points.shape[2]
    y = (_compiled_flow(system, partition, points, rows, a, noise_idx) if engine == "compiled"
         else _numpy_flow(system, _as_grid(partition), points, rows, a, noise_idx))
    Lc = noise_idx.size
    if sides:
        assert isinstance(partition, TreePartition)
        idx, codes = partition.locate(y, exit=exit)
        return (idx.reshape(Lc, n, S).transpose(1, 0, 2),
                codes.reshape(Lc, n, S, q).transpose(1, 0, 2, 3))
    idx = partition.index(y, exit=exit)
    return idx.reshape(Lc, n, S).transpose(1, 0, 2), None


def _compiled_flow(system: ControlledSystem, partition: Partition, points: np.ndarray,
                   rows: tuple[int, int, int], a: int, noise_idx: np.ndarray) -> np.ndarray:
    """The compiled images of :func:`_images`, ``(L' * (hi - lo) * S, q)``, checked finite."""
    lo, hi, first = rows
    n, S, q = hi - lo, points.shape[1], points.shape[2]
    xis = np.asarray(system.noise.values[noise_idx], dtype=float)
    Lc = xis.shape[0]
    x = np.broadcast_to(points[lo:hi][None], (Lc, n, S, q)).reshape(Lc * n * S, q)
    xi = np.broadcast_to(xis[:, None, :], (Lc, n * S, xis.shape[1])).reshape(Lc * n * S, -1)
    y = _flow_points(system, x, np.asarray(system.controls[a], dtype=float)[None, :], xi,
                     "compiled")
    if not np.isfinite(y).all():  # (one pass over the flat array; rows only to report)
        k = int(np.argmin(np.all(np.isfinite(y), axis=1)))
        l, box = divmod(k, n * S)
        raise _nonfinite("image", y[k], a, int(noise_idx[l]), first + lo + box // S, xis[l],
                         _as_grid(partition))
    return y


def _concat(parts: list[Rows], N: int, n_cols: int | None = None) -> FrozenCSR:
    """One ``N x N`` (or ``N x n_cols``) CSR matrix from the blocks' rows (sorted by the
    assembly), in order, explicit zeros dropped (a noise value of probability 0), frozen on
    its arrays (the model's constructor checks its entries)."""
    parts = [_drop_zeros(p) for p in parts]
    indptr = np.zeros(N + 1, dtype=np.int64)
    counts = np.concatenate([np.diff(p[0]) for p in parts]) if parts else np.zeros(0)
    np.cumsum(counts, out=indptr[1:])
    indices = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0, np.int64)
    data = np.concatenate([p[2] for p in parts]) if parts else np.zeros(0)
    idx = index_dtype(max(N, n_cols or N), indices.size)
    return FrozenCSR.adopt(data.astype(float, copy=False), indices.astype(idx, copy=False),
                           indptr.astype(idx, copy=False),
                           (N, n_cols or N))


def _params(plan: _Plan, engine: str) -> dict[str, Any]:
    """``model.params``: what the model was built from and how."""
    system, o, p = plan.system, plan.options, plan.partition
    M, L, N = system.n_controls, system.noise.n_values, p.n_boxes
    if isinstance(p, TreePartition):
        kind = {"kind": "tree", "format": 1, "base": list(p.base.shape), "boxes": N,
                "max_depth": int(p.leaf_depth.max())}
    else:
        kind = {"kind": type(p).__name__, "boxes": N}
    return {
        "system": system.name,
        "system_params": system.params,
        "partition": kind,
        "samples_per_box": int(o.samples),
        "sampling": o.sampling,
        "seed": o.seed,
        "exit": o.exit,
        "noise": system.noise.name,
        "equilibrium": system.equilibrium,
        "map_evaluations": int(M * L * N * o.samples),
        "dt": system.dt,
        "engine": engine,
    }
