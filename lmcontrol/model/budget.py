"""How much memory an Ulam build and a solve need, estimated before they allocate.

A build maps the ``L S`` images of every box (N boxes, S samples per box, L noise values) block
by block, ``B`` images at a time (``discretize(chunk_samples=B)``). The estimate counts, in
bytes:

* what the whole build holds: the sample points ``(N, S, q)``, G ``(M, N)`` and m;
* one block's working arrays: the ``(B, q)`` points and images with the integrator's stages
  (:data:`STEP_TEMPORARIES` arrays of that size), the noise values ``(B, p)``, and
  :data:`INDEX_ARRAYS` integer arrays of ``B`` entries (box indices, rows, weights, sort keys);
* the model, filled in place as the blocks come (one copy): M matrices of ``k`` entries per row
  (:data:`ENTRY_BYTES` an entry: float64 data and 32-bit column indices), their 64-bit row
  pointers while they are filled, and :data:`GROWTH` to spare, plus the optional per-noise
  matrices.

Before the first block ``k`` is unknown: ``peak_bytes`` takes one entry per row (the smallest
model), ``peak_bound`` every image in a box of its own (the largest); the real peak lies between
(``tests/test_budget.py`` checks both against :mod:`tracemalloc`). :func:`check_build` refuses
a build whose ``peak_bytes`` exceeds :func:`memory_limit`; the build then narrows the estimate
by measuring its blocks: after each block :func:`project_build` extrapolates the entries per
row seen so far to the whole grid, and :func:`check_projection` stops the build with
:class:`~lmcontrol.errors.MemoryBudgetError` as soon as the projection passes the limit, before
the memory is used.

A solve (:func:`~lmcontrol.mdp.restrict`, then policy iteration and the certificate) reads the
model's matrices in place and needs, at its peak, a working set of about
:data:`SOLVE_WORKING_BYTES` an entry (the closed loops ``P_u`` and ``I - gamma P_u`` of the kept
evaluations, the chunked passes' temporaries) and its vectors: :func:`estimate_solve`, checked
by :func:`lmcontrol.mdp.restrict` before the solve starts.

The limit is :data:`MEMORY_FRACTION` of the memory available now, or the environment variable
``LMCONTROL_MAX_MEMORY`` (bytes, or with a suffix ``K``, ``M``, ``G``, ``T``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import MemoryBudgetError
from ..validation import check_int

__all__ = ["BuildEstimate", "estimate_build", "project_build", "check_projection",
           "estimate_solve", "estimate_simulation", "available_memory", "memory_limit",
           "check_build", "check_memory", "samples_count", "MEMORY_FRACTION",
           "STEP_TEMPORARIES", "ENTRY_BYTES", "GROWTH", "SOLVE_WORKING_BYTES", "ENV_VAR"]

#: A build may use at most this share of the memory available when it starts.
MEMORY_FRACTION = 0.8
#: Arrays of the images' size alive while one block's points are mapped (RK4 stages etc.).
STEP_TEMPORARIES = 8
#: Integer arrays of one entry per image while a block is assembled (box indices, rows,
#: weights, sort keys and order).
INDEX_ARRAYS = 8
#: Bytes a matrix entry takes: float64 data and a 32-bit column index (64-bit past 2**31 boxes).
ENTRY_BYTES = 12
#: Share of the model's entries the build's arrays may hold beyond them while they grow.
GROWTH = 0.05
#: Bytes per restricted entry that a solve's working set takes at its peak, beside its vectors
#: (:func:`estimate_solve`): the closed loops ``P_u`` and ``I - gamma P_u`` of the kept
#: evaluations (each about 12 / M bytes an entry) and what the allocator keeps of the chunked
#: passes' temporaries. The chain itself reads the model's matrices (no copy). Fitted to the
#: peaks ``benchmarks/bench_scale.py`` measured at 300 x 300, 500 x 500 and 1000 x 1000 (1.6,
#: 3.5 and 4.1 bytes an entry beyond the vectors and row arrays: the share the allocator keeps
#: grows with the size), so that all three lie within 25 % (+16, -14 and -22 %); the benchmark
#: prints the guard's prediction against every grid's measured peak.
SOLVE_WORKING_BYTES = 2.5
#: Environment variable overriding :func:`memory_limit`.
ENV_VAR = "LMCONTROL_MAX_MEMORY"
_SUFFIX = {"": 1, "B": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


@dataclass(frozen=True)
class BuildEstimate:
    """The estimated peak memory of one Ulam build (see the module docstring).

    Attributes
    ----------
    n_boxes, samples, noise_values, controls, dim
        N, S, L, M and q of the build.
    peak_bytes
        Estimated peak of the build with the smallest model (one matrix entry per row): what
        the build needs at least, the figure :func:`check_build` compares with the limit.
    model_bytes
        Size of that smallest model.
    peak_bound, model_bound
        The same with the largest model (every sample point in a box of its own): what the
        build needs at most.
    """

    n_boxes: int
    samples: int
    noise_values: int
    controls: int
    dim: int
    peak_bytes: int
    model_bytes: int
    peak_bound: int
    model_bound: int

    def summary(self) -> str:
        """One line: the sizes and the estimate."""
        return (f"{self.n_boxes} boxes x {self.samples} samples x {self.noise_values} noise "
                f"values x {self.controls} controls: {_gib(self.peak_bytes)} to "
                f"{_gib(self.peak_bound)} at peak")


def samples_count(samples_per_box: int | Sequence[int], sampling: str = "random") -> int:
    """S, the number of sample points per box, for either sampling rule (validated)."""
    if (sampling == "grid" and not isinstance(samples_per_box, int)
            and np.ndim(samples_per_box) == 1):
        counts = [check_int("samples_per_box", c, minimum=1) for c in samples_per_box]
        return int(np.prod(counts, dtype=object))
    return check_int("samples_per_box", samples_per_box, minimum=1)


def estimate_build(n_boxes: int, samples: int, dim: int, controls: int, noise_values: int,
                   noise_dim: int = 1, keep_noise_matrices: bool = False,
                   chunk_samples: int | None = None) -> BuildEstimate:
    """The :class:`BuildEstimate` of a build of these sizes (exact integers, no allocation).

    ``chunk_samples`` is the build's block size in images (``discretize(chunk_samples=)``;
    None: one block of all ``L N S`` images).
    """
    N, S, q, M, L, p = (int(v) for v in (n_boxes, samples, dim, controls, noise_values,
                                          noise_dim))
    K = L * N * S
    per_block = K if chunk_samples is None else max(1, int(chunk_samples) // max(L * S, 1))
    B = min(N, per_block) * L * S  # images of one block
    held = 8 * (N * S * q) + 8 * M * N + 8 * N  # sample points, G, m
    block = 8 * B * q * (1 + STEP_TEMPORARIES) + 8 * B * p + 8 * B * INDEX_ARRAYS + B

    def model(per_row: int, per_row_noise: int) -> int:
        if keep_noise_matrices:
            return _model_bytes(N, M, M * N * per_row, M * L * N * per_row_noise, M * L)
        return _model_bytes(N, M, M * N * per_row)

    low = model(1, 1)  # one entry per row: the images of a box land in one box
    high = model(min(L * S, N), min(S, N))  # every sample point lands in a box of its own
    return BuildEstimate(N, S, L, M, q, held + block + low, low, held + block + high, high)


def _model_bytes(N: int, M: int, entries: float, noise_entries: float = 0.0,
                 noise_matrices: int = 0) -> int:
    """Bytes of ``M`` (plus ``noise_matrices``) N x N matrices holding ``entries`` (and
    ``noise_entries``) in all, as the build fills them: :data:`ENTRY_BYTES` an entry with
    :data:`GROWTH` to spare, 8-byte row pointers and their 4-byte final copy."""
    stored = int(entries + noise_entries) * ENTRY_BYTES
    return stored + int(stored * GROWTH) + (M + noise_matrices) * 12 * (N + 1)


def project_build(estimate: BuildEstimate, rows_done: int, entries: int,
                  noise_entries: int = 0) -> BuildEstimate:
    """``estimate`` narrowed by what the build has measured: after ``rows_done`` of the N boxes,
    the matrices hold ``entries`` (and the per-noise matrices ``noise_entries``); the entries
    per row seen so far are extrapolated to every box. ``peak_bytes`` and ``peak_bound`` of the
    result are both the projection."""
    e = estimate
    rows = max(int(rows_done), 1)
    scale = e.n_boxes / rows
    L = e.noise_values if noise_entries else 0
    model = _model_bytes(e.n_boxes, e.controls, entries * scale, noise_entries * scale,
                         e.controls * L)
    other = e.peak_bytes - e.model_bytes
    return BuildEstimate(e.n_boxes, e.samples, e.noise_values, e.controls, e.dim,
                         other + model, model, other + model, model)


def check_projection(projected: BuildEstimate, rows_done: int, limit: int | None) -> None:
    """Stop a build whose :func:`project_build` passes ``limit`` (None: no check).

    Raises
    ------
    MemoryBudgetError
        With the projection, the boxes measured and what to do.
    """
    if limit is None or projected.peak_bytes <= limit:
        return
    scale = (limit / projected.peak_bytes) ** (1.0 / max(projected.dim, 1))
    check_memory(projected.peak_bytes, "the build", "boxes", f"{projected.n_boxes} boxes",
                 f"projected from the entries per row of the first {rows_done} boxes: "
                 f"{projected.summary()}", f"Use fewer boxes (about {scale:.2g} times as many "
                 "per dimension fit) or fewer samples_per_box", limit)


def estimate_solve(entries: int, rows: int, n: int, controls: int, stacked: bool = False
                   ) -> int:
    """Bytes a solve needs beyond the model, whose matrices it reads in place (``entries``
    restricted entries in ``rows`` = M n rows of n boxes): the working set of
    :data:`SOLVE_WORKING_BYTES` an entry, the row counts and kernel row pointers (16 bytes a
    row) and about ``6 M + 40`` vectors of n floats (costs, the sweep's Q-values, reduced
    costs and their enclosures, the evaluations' vectors); with ``stacked``, also the stacked
    copy that :func:`~lmcontrol.mdp.restrict` makes of a small chain (:data:`ENTRY_BYTES` an
    entry)."""
    entries, rows, n, M = int(entries), int(rows), int(n), int(controls)
    copy = ENTRY_BYTES * entries + 4 * (rows + 1) if stacked else 0
    return copy + int(SOLVE_WORKING_BYTES * entries) + 16 * rows + 8 * n * (6 * M + 40)


def available_memory() -> int | None:
    """Bytes of memory available now (Linux ``MemAvailable``, else free pages), or None."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):  # pragma: no cover - not POSIX
        return None


def memory_limit() -> int | None:
    """The most a build may use: ``$LMCONTROL_MAX_MEMORY``, else :data:`MEMORY_FRACTION` of
    :func:`available_memory` (None when neither is known: no check)."""
    text = os.environ.get(ENV_VAR, "").strip().upper()
    if text:
        unit = text[-1] if text[-1] in _SUFFIX else ""
        number = text[:-1] if unit else text
        try:
            value = float(number) * _SUFFIX[unit]
        except ValueError:
            value = float("nan")
        if not value > 0 or not np.isfinite(value):
            raise MemoryBudgetError(ENV_VAR, os.environ[ENV_VAR],
                                    "Set it to a positive number of bytes, e.g. 8G or "
                                    "8589934592, or unset it.", problem="not a memory size")
        return int(value)
    avail = available_memory()
    return None if avail is None else int(MEMORY_FRACTION * avail)


def check_build(estimate: BuildEstimate, limit: int | None = None) -> BuildEstimate:
    """Refuse a build whose smallest estimated peak exceeds ``limit`` (default
    :func:`memory_limit`); a wide estimate (``peak_bound`` above the limit) is narrowed while
    the build runs (:func:`project_build`, :func:`check_projection`).

    Raises
    ------
    MemoryBudgetError
        With the estimate, the limit and what to do.
    """
    limit = memory_limit() if limit is None else limit
    if limit is not None and estimate.peak_bytes > limit:
        scale = (limit / estimate.peak_bytes) ** (1.0 / max(estimate.dim, 1))
        check_memory(estimate.peak_bytes, "the build", "boxes", f"{estimate.n_boxes} boxes",
                     f"{estimate.summary()}", f"Use fewer boxes (about {scale:.2g} times as "
                     "many per dimension fit) or fewer samples_per_box", limit)
    return estimate


def estimate_simulation(n_boxes: int, samples: int, steps: int, stored: int, dim: int) -> int:
    """Bytes a closed-loop simulation needs at least: the ``N S`` states with the integrator's
    temporaries, and the stored trajectories ``(stored, steps + 1, q)``."""
    n = int(n_boxes) * int(samples)
    return 8 * n * int(dim) * (3 + STEP_TEMPORARIES) + 8 * int(stored) * (int(steps) + 1) * int(
        dim) + 8 * (int(steps) + 1)


def check_memory(need: int, what: str, argument: str, value: object, detail: str,
                 remedy: str, limit: int | None = None) -> None:
    """Raise :class:`~lmcontrol.errors.MemoryBudgetError` when ``need`` bytes exceed ``limit``
    (default :func:`memory_limit`), naming ``argument``, the figure and the ``remedy``."""
    limit = memory_limit() if limit is None else limit
    if limit is None or need <= limit:
        return
    source = f"${ENV_VAR}" if os.environ.get(ENV_VAR) else (
        f"{MEMORY_FRACTION:.0%} of the memory available now")
    raise MemoryBudgetError(
        argument, value,
        f"{what[0].upper() + what[1:]} would need about {_gib(need)} ({detail}); the limit is "
        f"{_gib(limit)} ({source}). {remedy}, or raise the limit with {ENV_VAR}=<bytes, e.g. "
        "64G> if the machine has the memory.", problem=f"{what} does not fit in memory")


def _gib(n: int) -> str:
    if n >= 2**30:
        return f"{n / 2**30:.3g} GiB"
    return f"{n / 2**20:.3g} MiB"
