"""discretize estimates its memory before it allocates, and refuses a build that cannot fit
(issue 9: ``boxes=(100000, 100000)`` died with a raw MemoryError)."""

from __future__ import annotations

import time
import tracemalloc

import pytest

import lmcontrol as lmc
from lmcontrol.errors import InputError, MemoryBudgetError
from lmcontrol.model import budget

SYSTEM = lmc.systems.cart_pendulum(noise="damping", sigma=0.1)


def test_huge_grid_is_refused_at_once_with_the_figure_and_the_remedy():
    t0 = time.perf_counter()
    with pytest.raises(MemoryBudgetError) as info:
        lmc.discretize(SYSTEM, boxes=(100000, 100000), samples_per_box=10, quiet=True)
    assert time.perf_counter() - t0 < 1.0  # nothing was allocated
    text = str(info.value)
    assert "GiB" in text and "fewer boxes" in text and budget.ENV_VAR in text
    assert isinstance(info.value, MemoryError) and isinstance(info.value, InputError)
    assert info.value.argument == "boxes"


def test_the_limit_can_be_set_and_is_checked(monkeypatch):
    monkeypatch.setenv(budget.ENV_VAR, "1M")
    with pytest.raises(MemoryBudgetError, match=budget.ENV_VAR):
        lmc.discretize(SYSTEM, boxes=(20, 20), samples_per_box=10, quiet=True)
    monkeypatch.setenv(budget.ENV_VAR, "64G")
    assert lmc.discretize(SYSTEM, boxes=(4, 4), samples_per_box=2, quiet=True).n_boxes == 16
    for bad in ("lots", "-3G", "0"):
        monkeypatch.setenv(budget.ENV_VAR, bad)
        with pytest.raises(MemoryBudgetError, match="memory size"):
            lmc.discretize(SYSTEM, boxes=(4, 4), samples_per_box=2, quiet=True)


def test_estimate_is_exact_integer_arithmetic_and_monotone():
    small = budget.estimate_build(100, 10, 2, 17, 10)
    big = budget.estimate_build(10**10, 10, 2, 17, 10)
    assert isinstance(big.peak_bytes, int) and big.peak_bytes > 10**12  # no int64 overflow
    assert small.peak_bytes <= small.peak_bound
    assert budget.estimate_build(200, 10, 2, 17, 10).peak_bytes > small.peak_bytes
    assert budget.estimate_build(100, 10, 2, 17, 10, keep_noise_matrices=True).peak_bytes > \
        small.peak_bytes
    assert budget.samples_count((3, 4), "grid") == 12
    assert budget.samples_count(9, "grid") == 9
    with pytest.raises(InputError):
        budget.samples_count("9")


@pytest.mark.parametrize("noise, boxes, samples, keep, chunk", [
    ("damping", (20, 20), 8, False, None), ("erasure", (30, 30), 6, False, None),
    ("damping", (16, 16), 6, True, None), ("damping", (40, 40), 4, False, 2**12)])
def test_estimate_brackets_the_measured_peak(noise, boxes, samples, keep, chunk):
    """The estimate against tracemalloc's peak of the real (numpy-engine) build: ``peak_bound``
    must never be below it, and ``peak_bytes`` (the figure a build is refused on) must not be
    far above it. A rewrite of the build that changes its memory use fails here: recalibrate
    :data:`lmcontrol.model.budget.STEP_TEMPORARIES` and ``INDEX_ARRAYS`` then."""
    from lmcontrol.model.ulam import CHUNK_SAMPLES

    chunk = CHUNK_SAMPLES if chunk is None else chunk
    system = lmc.systems.cart_pendulum(noise=noise)
    est = budget.estimate_build(boxes[0] * boxes[1], samples, 2, system.n_controls,
                                system.noise.n_values, system.noise.dim, keep, chunk)
    tracemalloc.start()
    try:
        lmc.discretize(system, boxes=boxes, samples_per_box=samples, quiet=True,
                       keep_noise_matrices=keep, engine="numpy", chunk_samples=chunk)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert est.peak_bytes <= 1.6 * peak, (est.peak_bytes, peak)
    assert peak <= est.peak_bound, (peak, est.peak_bound)


def test_a_wide_estimate_is_narrowed_by_the_first_blocks(monkeypatch):
    """A limit above the smallest estimate but below the real model: the build starts, and its
    first blocks' entries per row, extrapolated, stop it with MemoryBudgetError before it has
    allocated the limit (tracemalloc's peak stays below it)."""
    boxes, S, chunk = (60, 60), 10, 2**14
    est = budget.estimate_build(boxes[0] * boxes[1], S, 2, SYSTEM.n_controls,
                                SYSTEM.noise.n_values, SYSTEM.noise.dim, False, chunk)
    model = lmc.discretize(SYSTEM, boxes=boxes, samples_per_box=S, quiet=True,
                           chunk_samples=chunk)
    real = sum(P.data.nbytes + P.indices.nbytes for P in model.P)
    limit = est.peak_bytes + real // 2
    assert est.peak_bytes < limit < est.peak_bytes + real
    monkeypatch.setenv(budget.ENV_VAR, str(limit))
    tracemalloc.start()
    try:
        with pytest.raises(MemoryBudgetError, match="projected from the entries per row") as info:
            lmc.discretize(SYSTEM, boxes=boxes, samples_per_box=S, quiet=True,
                           chunk_samples=chunk)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < limit, (peak, limit)
    assert info.value.argument == "boxes" and "fewer boxes" in str(info.value)
    # the projection of the whole grid is the model the build would have made, within 25 %
    full = budget.project_build(est, model.n_boxes, sum(P.nnz for P in model.P))
    assert abs(full.model_bytes - real) <= 0.25 * real


def test_the_solve_is_refused_before_restrict_allocates(monkeypatch):
    model = lmc.discretize(SYSTEM, boxes=(30, 30), samples_per_box=4, quiet=True)
    nnz = sum(P.nnz for P in model.P)
    need = budget.estimate_solve(nnz, model.n_controls * model.nontarget.size,
                                 model.nontarget.size, model.n_controls)
    assert need >= budget.SOLVE_WORKING_BYTES * nnz + 8 * model.nontarget.size * (
        6 * model.n_controls + 40)
    monkeypatch.setenv(budget.ENV_VAR, str(need // 2))
    with pytest.raises(MemoryBudgetError, match="the solve"):
        lmc.solve(model, gamma=1.05, solver="pi")
