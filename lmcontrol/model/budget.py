"""How much memory an Ulam build needs, estimated before :func:`~lmcontrol.discretize` allocates.

A build maps the ``L S`` images of every box (N boxes, S samples per box, L noise values) block
by block, ``B`` images at a time (``discretize(chunk_samples=B)``). The estimate counts, in
bytes:

* what the whole build holds: the sample points ``(N, S, q)``, G ``(M, N)`` and m;
* one block's working arrays: the ``(B, q)`` points and images with the integrator's stages
  (:data:`STEP_TEMPORARIES` arrays of that size), the noise values ``(B, p)``, and
  :data:`INDEX_ARRAYS` integer arrays of ``B`` entries (box indices, rows, weights, sort keys);
* the model: M matrices of at most ``min(L S, N)`` entries per row (12 bytes an entry, plus
  ``indptr``), the optional per-noise matrices, and a second copy while the blocks' rows are
  concatenated and frozen.

Two figures come out: ``peak_bytes`` with the smallest model (one matrix entry per row) and
``peak_bound`` with the largest (every image in a box of its own); the real peak lies between
(``tests/test_budget.py`` checks both against the peak measured with :mod:`tracemalloc` on the
numpy engine; the compiled engine's block arrays are of the same size). :func:`check_build`
refuses a build whose ``peak_bytes`` exceeds :func:`memory_limit` and warns when only
``peak_bound`` does. The limit is :data:`MEMORY_FRACTION` of the memory available now, or the
environment variable ``LMCONTROL_MAX_MEMORY`` (bytes, or with a suffix ``K``, ``M``, ``G``,
``T``).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import MemoryBudgetError
from ..validation import check_int

__all__ = ["BuildEstimate", "estimate_build", "estimate_simulation", "available_memory",
           "memory_limit", "check_build", "check_memory", "samples_count", "MEMORY_FRACTION",
           "STEP_TEMPORARIES", "ENV_VAR"]

#: A build may use at most this share of the memory available when it starts.
MEMORY_FRACTION = 0.8
#: Arrays of the images' size alive while one block's points are mapped (RK4 stages etc.).
STEP_TEMPORARIES = 8
#: Integer arrays of one entry per image while a block is assembled (box indices, rows,
#: weights, sort keys and order).
INDEX_ARRAYS = 8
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
        out = M * (12 * N * per_row + 8 * (N + 1))
        if keep_noise_matrices:
            out += M * L * (12 * N * per_row_noise + 8 * (N + 1))
        return out

    low = model(1, 1)  # one entry per row: the images of a box land in one box
    high = model(min(L * S, N), min(S, N))  # every sample point lands in a box of its own
    return BuildEstimate(N, S, L, M, q, held + block + 2 * low, low,
                         held + block + 2 * high, high)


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
    """Refuse a build whose estimated peak exceeds ``limit`` (default :func:`memory_limit`).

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
    elif limit is not None and estimate.peak_bound > limit:
        warnings.warn(f"the build needs at least {_gib(estimate.peak_bytes)} and, if the images "
                      f"of a box spread over many boxes, up to {_gib(estimate.peak_bound)}, "
                      f"more than the limit of {_gib(limit)} ({ENV_VAR})", stacklevel=3)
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
