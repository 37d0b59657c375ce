"""The Ulam build on a Dask cluster: ``lmc.discretize(..., client=client)``.

The build is cut into tasks over **boxes, controls and noise values**; every task returns sparse
blocks, so a worker's memory is proportional to its chunk (its boxes' sample points, their
images and the resulting rows), never to the grid, and the client receives only finished
sparse rows, which it concatenates as the serial build does. The matrices are **identical** to
the serial build's for the same seed and engine:

* the sample points are those of the serial build: each task generates its boxes' points
  itself (:meth:`BoxGrid.sample_points` with ``boxes=``, which advances the seeded generator
  past the other boxes' draws), so no points travel;
* a task over all noise values computes its rows with the serial build's own code
  (:func:`~lmcontrol.model.ulam_block.ulam_block`);
* a task over some noise values returns, per control, the number of images of each box in each
  box under each of its noise values (integers: exact), and a *combine* task per box range and
  control chunk folds them in the serial order, adding ``v^l`` once per image for l = 0, 1, ...
  and dividing by S, which is the floating-point sum the serial assembly performs, so the
  entries agree bit for bit. It also computes the costs ``G`` (which need every noise value).

What travels to the workers: once, the :class:`BuildSpec` (the system, the grid, the sampling
settings and the seed; scattered to every worker), and per task a few integers. The system must
therefore be picklable: Dask pickles with cloudpickle, which sends functions defined in a
script, a notebook or a closure *by value* (the vector field, map and cost of your own system
travel like that; numba compiles the field again on each worker) and functions of an
importable module *by reference* (the module must be installed on the workers, e.g.
``lmcontrol`` itself, or sent with ``client.upload_file``). :func:`build` checks this before
submitting anything.

Tree partitions (:func:`~lmcontrol.model.tree_build.discretize_partition`,
:func:`~lmcontrol.model.tree_build.refine_model`, ``lmc.adapt``) send their own blocks of rows
through :func:`map_blocks`; both builds run on :func:`farm`, the one place that scatters the
settings, submits the tasks, collects their results and turns a failing cluster into a
:class:`~lmcontrol.errors.ClusterError`.

Threads: each task's compiled kernel runs on numba's threads. Give each worker process one
Dask thread and let numba use the cores (``NUMBA_NUM_THREADS``), or run one process per core
with ``NUMBA_NUM_THREADS=1``; more Dask threads per process than that oversubscribe the cores.
"""

from __future__ import annotations

import contextlib
import itertools
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ClusterError, InputError, MissingExtraError
from ..validation import check_int
from .grid import BoxGrid
from .systems.base import ControlledSystem
from .ulam_block import _compiled_images, _costs, _numpy_images, _sorted_entries, ulam_block

__all__ = ["BuildSpec", "Chunk", "chunk_sizes", "plan", "build", "rows_task", "counts_task",
           "combine_task", "CHUNK_KEYS", "farm", "map_blocks", "n_workers", "check_client"]

#: Keys of the ``chunks=`` argument of :func:`lmcontrol.discretize`.
CHUNK_KEYS = ("boxes", "controls", "noise")

Rows = tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class BuildSpec:
    """Everything a worker needs besides its chunk (sent once to every worker).

    Attributes
    ----------
    system
        The :class:`~lmcontrol.model.systems.ControlledSystem` (must be picklable).
    grid
        The :class:`~lmcontrol.BoxGrid`.
    samples_per_box, sampling, seed
        The sample points, as :meth:`BoxGrid.sample_points` draws them.
    exit
        The exit rule.
    engine
        ``"compiled"`` or ``"numpy"`` (resolved on the client).
    keep_noise_matrices
        Also build the per-noise rows.
    """

    system: ControlledSystem
    grid: BoxGrid
    samples_per_box: Any
    sampling: str
    seed: int
    exit: str
    engine: str
    keep_noise_matrices: bool

    def points(self, lo: int, hi: int) -> np.ndarray:
        """The serial build's sample points of boxes ``lo..hi-1``."""
        return self.grid.sample_points(self.samples_per_box, self.sampling, self.seed,
                                       boxes=(lo, hi))


@dataclass(frozen=True)
class Chunk:
    """One task: boxes ``lo..hi-1``, some controls, some noise values."""

    lo: int
    hi: int
    controls: tuple[int, ...]
    noise: tuple[int, ...]


def chunk_sizes(chunks: Mapping[str, int] | None, N: int, M: int, L: int, S: int,
                 chunk_samples: int, workers: int) -> tuple[int, int, int]:
    """Boxes, controls and noise values per task (validated) of a build of ``N`` boxes, ``M``
    controls, ``L`` noise values and ``S`` samples per box on ``workers`` workers: ``chunks``
    where given, else the serial block of ``chunk_samples`` images but at least four tasks per
    worker, all controls and noise values together."""
    given = {} if chunks is None else chunks
    if not isinstance(given, Mapping) or set(given) - set(CHUNK_KEYS):
        raise InputError("chunks", chunks, f"Give a dict with some of the keys {CHUNK_KEYS}: "
                         "boxes, controls and noise values per task (positive integers).")
    n_ctrl = check_int("chunks['controls']", given.get("controls", M), minimum=1)
    n_noise = check_int("chunks['noise']", given.get("noise", L), minimum=1)
    n_ctrl, n_noise = min(n_ctrl, M), min(n_noise, L)
    if "boxes" in given:
        n_boxes = check_int("chunks['boxes']", given["boxes"], minimum=1)
    else:
        # the serial block (chunk_samples images), but at least 4 tasks per worker
        n_boxes = max(1, chunk_samples // (n_noise * S))
        n_boxes = min(n_boxes, max(1, -(-N // (4 * max(workers, 1)))))
    return min(n_boxes, N), n_ctrl, n_noise


def plan(N: int, M: int, L: int, boxes: int, controls: int, noise: int) -> list[Chunk]:
    """The tasks: box ranges of ``boxes`` boxes times control chunks times noise chunks (each
    a run of consecutive indices; the last of each may be shorter)."""
    out = []
    for lo in range(0, N, boxes):
        for a0 in range(0, M, controls):
            for l0 in range(0, L, noise):
                out.append(Chunk(lo, min(lo + boxes, N), tuple(range(a0, min(a0 + controls, M))),
                                 tuple(range(l0, min(l0 + noise, L)))))
    return out


# ====================================================================== worker side
def rows_task(spec: BuildSpec, lo: int, hi: int, controls: tuple[int, ...]) -> dict:
    """A chunk over every noise value: the serial build's rows and costs of boxes lo..hi-1."""
    blk = ulam_block(spec.system, spec.grid, spec.points(lo, hi), lo, hi, controls,
                     exit=spec.exit, engine=spec.engine,
                     keep_noise_matrices=spec.keep_noise_matrices, first=lo)
    return {"lo": lo, "hi": hi, "controls": controls, "rows": blk.rows, "G": blk.G,
            "noise_rows": blk.noise_rows}


def counts_task(spec: BuildSpec, lo: int, hi: int, controls: tuple[int, ...],
                noise: tuple[int, ...]) -> dict:
    """A chunk over some noise values: per control, ``(indptr, indices, counts)`` with
    ``counts[k, t]`` the number of the samples of the row's box whose image under noise value
    ``noise[t]`` lies in column ``indices[k]`` (noise values that erase the input are
    integrated once for all the chunk's controls, as in the serial build)."""
    system, grid = spec.system, spec.grid
    pts = spec.points(lo, hi)
    images = _compiled_images if spec.engine == "compiled" else _numpy_images
    nz = np.asarray(noise, dtype=np.int64)
    free_set = set(system.control_free_noise)
    is_free = np.array([l in free_set for l in noise], dtype=bool)
    nb = hi - lo
    shared = (images(system, grid, pts, (0, nb, lo), controls[0], nz[is_free], spec.exit)
              if is_free.any() else None)
    out = []
    for a in controls:
        idx = np.empty((nb, nz.size, pts.shape[1]), dtype=np.int64)
        if shared is not None:
            idx[:, is_free] = shared
        if not is_free.all():
            idx[:, ~is_free] = images(system, grid, pts, (0, nb, lo), a, nz[~is_free], spec.exit)
        out.append(_count_rows(idx, grid.n_boxes))
    return {"lo": lo, "hi": hi, "controls": controls, "noise": noise, "counts": out}


def _count_rows(idx: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(indptr, indices, counts)`` of images ``idx[i, t, s]`` (negative: dropped)."""
    nb, T, S = idx.shape
    rows = np.repeat(np.arange(nb, dtype=np.int64), T * S)
    col = idx.reshape(-1)
    which = np.tile(np.repeat(np.arange(T, dtype=np.int64), S), nb)
    entries = _sorted_entries(rows, col, nb, N)
    counts = np.zeros((entries.indices.size, T), dtype=np.int32)
    np.add.at(counts, (entries.group, which[entries.pick]), 1)
    return entries.indptr, entries.indices, counts


def _fold(parts: Sequence[tuple[tuple[int, ...], tuple[np.ndarray, np.ndarray, np.ndarray]]],
          probs: np.ndarray, S: int, nb: int, N: int, keep_noise: bool
          ) -> tuple[Rows, tuple[Rows, ...] | None]:
    """The rows of one control from its noise chunks' counts, summed as the serial build does:
    ``v^l`` added once per image in the order l = 0, 1, ..., then divided by S."""
    L = probs.size
    keys, blocks = [], []
    for noise, (indptr, indices, counts) in parts:
        rows = np.repeat(np.arange(nb, dtype=np.int64), np.diff(indptr))
        keys.append(rows * N + indices)
        blocks.append((noise, counts))
    ukey, inv = np.unique(np.concatenate(keys), return_inverse=True)
    full = np.zeros((ukey.size, L), dtype=np.int32)
    start = 0
    for k, (noise, counts) in zip(keys, blocks, strict=True):
        full[inv[start:start + k.size][:, None], np.asarray(noise)[None, :]] = counts
        start += k.size
    data = np.zeros(ukey.size)
    for l in range(L):
        c = full[:, l]
        for n in range(int(c.max(initial=0))):
            hit = c > n
            data[hit] += probs[l]
    indptr = np.zeros(nb + 1, dtype=np.int64)
    np.cumsum(np.bincount(ukey // N, minlength=nb), out=indptr[1:])
    cols = ukey % N
    main = (indptr, cols, data / S)
    if not keep_noise:
        return main, None
    per = []
    for l in range(L):
        hit = full[:, l] > 0
        ip = np.zeros(nb + 1, dtype=np.int64)
        np.cumsum(np.bincount(ukey[hit] // N, minlength=nb), out=ip[1:])
        per.append((ip, cols[hit], full[hit, l] / S))
    return main, tuple(per)


def combine_task(spec: BuildSpec, lo: int, hi: int, controls: tuple[int, ...],
                 *parts: dict) -> dict:
    """The rows and costs of boxes lo..hi-1 and some controls from their noise chunks."""
    system, grid = spec.system, spec.grid
    nb, N = hi - lo, grid.n_boxes
    probs = system.noise.probs
    pts = spec.points(lo, hi)
    S = pts.shape[1]
    rows, noise_rows = [], []
    for k in range(len(controls)):
        mine = [(p["noise"], p["counts"][k]) for p in parts]
        main, per = _fold(mine, probs, S, nb, N, spec.keep_noise_matrices)
        rows.append(main)
        noise_rows.append(per)
    G = _costs(system, grid, pts, 0, nb, controls, lo)
    return {"lo": lo, "hi": hi, "controls": controls, "rows": tuple(rows), "G": G,
            "noise_rows": tuple(noise_rows) if spec.keep_noise_matrices else None}


# ====================================================================== client side
def _distributed() -> Any:
    try:
        import distributed
    except ImportError as e:
        raise MissingExtraError("distributed", "distributed") from e
    return distributed


def check_client(client: Any) -> Any:
    """The ``distributed`` module, once ``client`` is a running ``dask.distributed.Client``
    (else an :class:`~lmcontrol.errors.InputError` naming ``client``)."""
    distributed = _distributed()
    if not isinstance(client, distributed.Client):
        raise InputError("client", type(client).__name__, "Pass a dask.distributed.Client "
                         "(e.g. Client(LocalCluster(n_workers=2)) or a client of a "
                         "dask-jobqueue / Kubernetes cluster), or None for the serial build.")
    status = getattr(client, "status", None)
    if status != "running":
        raise InputError("client", f"Client(status={status!r})", "Pass a connected client: "
                         "open a new one (distributed.Client(...)) if this one was closed, or "
                         "pass client=None for the serial build.", problem="not running")
    return distributed


#: What the fix of a failed distributed build is, in every :class:`ClusterError`.
_CLUSTER_FIX = ("Check the workers' logs: a worker that dies on every try usually runs out of "
                "memory (give the workers more memory or smaller tasks with chunks="
                "{'boxes': ...}) or crashes in the system's code; then pass a running client "
                "again, or client=None for the serial build.")


def _cluster_error(what: str, error: BaseException | None = None) -> ClusterError:
    cause = f" ({type(error).__name__}: {error})" if error is not None else ""
    return ClusterError(f"the distributed build on `client` failed: {what}{cause}. "
                        f"{_CLUSTER_FIX}")


def _check_picklable(spec: Any) -> None:
    import cloudpickle

    try:
        cloudpickle.dumps(spec)
    except Exception as e:
        raise InputError(
            "system", spec.system.name,
            f"The system must be picklable to travel to Dask workers, and this one is not "
            f"({type(e).__name__}: {e}). Its map, vector field, cost and noise sampler may be "
            "functions of a script, a notebook or a module (module functions travel by name: "
            "install the module on the workers or send it with client.upload_file); they "
            "must not hold open files, locks or other unpicklable state.",
            problem="the system cannot be pickled") from e


def build(
    client: Any,
    system: ControlledSystem,
    grid: BoxGrid,
    samples_per_box: Any,
    sampling: str,
    seed: int,
    exit: str,
    engine: str,
    keep_noise_matrices: bool,
    chunks: Mapping[str, int] | None,
    chunk_samples: int,
    S: int,
    bar: Any = None,
) -> tuple[list[list[Rows]], list[list[list[Rows]]] | None, np.ndarray, dict]:
    """Run the build's tasks on ``client``; return, per control, the rows of every box range in
    order (as the serial build collects them), the per-noise rows, ``G`` and a description of
    the chunking (workers, tasks and their sizes, seconds)."""
    workers = n_workers(client)
    N, M, L = grid.n_boxes, system.n_controls, system.noise.n_values
    nb, nc, nl = chunk_sizes(chunks, N, M, L, S, chunk_samples, workers)
    tasks = plan(N, M, L, nb, nc, nl)
    spec = BuildSpec(system, grid, samples_per_box, sampling, seed, exit, engine,
                     keep_noise_matrices)

    def submit(remote: Any, token: str) -> list[Any]:
        finals = []
        if nl >= L:
            for k, t in enumerate(tasks):
                finals.append(client.submit(rows_task, remote, t.lo, t.hi, t.controls,
                                            key=f"lmc-ulam-rows-{token}-{k}", pure=False))
            return finals
        groups = itertools.groupby(tasks, key=lambda t: (t.lo, t.hi, t.controls))
        for k, ((lo, hi, ctrl), group) in enumerate(groups):
            counts = [client.submit(counts_task, remote, lo, hi, ctrl, t.noise,
                                    key=f"lmc-ulam-counts-{token}-{k}-{t.noise[0]}",
                                    pure=False) for t in group]
            finals.append(client.submit(combine_task, remote, lo, hi, ctrl, *counts,
                                        key=f"lmc-ulam-combine-{token}-{k}", pure=False))
            del counts  # the combine task holds them; released once it has run
        return finals

    starts = sorted({t.lo for t in tasks})
    slot = {lo: k for k, lo in enumerate(starts)}
    parts: list[list[Rows | None]] = [[None] * len(starts) for _ in range(M)]
    noise_parts: list[list[list[Rows | None]]] | None = (
        [[[None] * len(starts) for _ in range(L)] for _ in range(M)]
        if keep_noise_matrices else None)
    G = np.empty((M, N))
    seconds = farm(client, spec, submit,
                   lambda res: _collect(res, parts, noise_parts, G, slot, L, bar))
    info = {"workers": workers, "tasks": len(tasks), "boxes_per_task": nb,
            "controls_per_task": nc, "noise_per_task": nl, "seconds": seconds}
    noise = (None if noise_parts is None
             else [[_filled(slots) for slots in row] for row in noise_parts])
    return [_filled(slots) for slots in parts], noise, G, info


def n_workers(client: Any) -> int:
    """The number of workers of ``client`` (checked: a running ``dask.distributed.Client``;
    at least 1 where the scheduler does not say)."""
    check_client(client)
    try:
        return len(client.scheduler_info().get("workers", {})) or 1
    except (OSError, RuntimeError, AttributeError, TimeoutError) as e:  # no scheduler
        raise _cluster_error("the client cannot reach its scheduler", e) from e


def map_blocks(client: Any, spec: Any, task: Callable[[Any, int, int], Any],
               ranges: Sequence[tuple[int, int]], collect: Callable[[Any], None],
               name: str) -> float:
    """``task(spec, lo, hi)`` for every ``(lo, hi)`` of ``ranges`` on ``client``'s workers
    (:func:`farm`), each result passed to ``collect`` as it arrives; the seconds it took.
    ``task`` must be a function of an importable module (it travels by name)."""

    def submit(remote: Any, token: str) -> list[Any]:
        return [client.submit(task, remote, lo, hi, key=f"lmc-{name}-{token}-{k}", pure=False)
                for k, (lo, hi) in enumerate(ranges)]

    return farm(client, spec, submit, collect)


def farm(client: Any, spec: Any, submit: Callable[[Any, str], list[Any]],
         collect: Callable[[Any], None]) -> float:
    """The one place where a build's tasks run on a Dask cluster: check ``client``, check that
    ``spec`` (anything with a ``system``) pickles, scatter it once to every worker,
    ``submit(remote_spec, token)`` the tasks (their final futures; keys made unique by the
    token), and pass each finished result to ``collect`` in the order they finish. A failure
    of the cluster (a worker that dies on every try of Dask's retries, tasks cancelled or lost,
    no scheduler) is a :class:`~lmcontrol.errors.ClusterError` naming ``client``, and the
    remaining tasks are cancelled; an exception raised by a task itself propagates as raised.
    Returns the seconds from the scatter to the last result."""
    distributed = check_client(client)
    _check_picklable(spec)
    t0 = time.perf_counter()
    try:
        remote = client.scatter(spec, broadcast=True, hash=False)
    except (OSError, RuntimeError, AttributeError, TimeoutError) as e:
        raise _cluster_error("the build's settings could not be sent to the workers", e) from e
    finals: list[Any] = []
    killed = getattr(distributed, "KilledWorker", ())
    done = False
    try:
        finals = submit(remote, uuid.uuid4().hex[:12])
        try:
            for fut, res in distributed.as_completed(finals, with_results=True):
                if isinstance(res, BaseException) or fut.status != "finished":
                    # cancelled or lost: e.g. the workers holding the scattered settings died
                    error = res if isinstance(res, BaseException) else None
                    raise _cluster_error(f"task {fut.key!r} came back {fut.status!r} (a "
                                         "worker died, or the data it needed died with one)",
                                         error) from error
                collect(res)
                fut.release()
        except killed as e:  # a worker died on every try of a task
            raise _cluster_error("a worker died running a task on every try", e) from e
        done = True
    finally:
        if not done:
            with contextlib.suppress(Exception):  # the cluster may be gone: keep our error
                client.cancel(finals)
        with contextlib.suppress(Exception):
            remote.release()
    return time.perf_counter() - t0


def _collect(res: dict, parts: list[list[Rows | None]],
             noise_parts: list[list[list[Rows | None]]] | None, G: np.ndarray,
             slot: dict[int, int], L: int, bar: Any) -> None:
    """File one finished task's rows, per-noise rows and costs into their slots."""
    lo, hi = res["lo"], res["hi"]
    for k, a in enumerate(res["controls"]):
        parts[a][slot[lo]] = res["rows"][k]
        if noise_parts is not None:
            for l in range(L):
                noise_parts[a][l][slot[lo]] = res["noise_rows"][k][l]
    G[list(res["controls"]), lo:hi] = res["G"]
    if bar is not None and res["controls"][0] == 0:
        bar.update(hi - lo)


def _filled(slots: list[Rows | None]) -> list[Rows]:
    """The rows of every box range, in order, once each task has filled its slot."""
    rows = [r for r in slots if r is not None]
    if len(rows) != len(slots):  # pragma: no cover - as_completed yields every future
        raise RuntimeError(f"{len(slots) - len(rows)} box ranges of the build got no rows")
    return rows

