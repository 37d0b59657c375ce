"""The Ulam build, compiled against pure numpy, side by side in one run.

Builds the same model (the paper's pendulum, ``--case`` damping = Case 1 or erasure = Case 2,
``--boxes`` x ``--boxes`` boxes, ``--samples`` per box, seed 0) with ``engine="compiled"`` (numba
kernels) and ``engine="numpy"`` (the reference path), checks that the matrices are identical
(or counts the entries that differ), and prints both times, their ratio, the map evaluations
per second and the peak memory of each build (tracemalloc: what Python and numpy allocate;
the process's peak RSS at the end). The kernels' compile time is measured separately, by a
first build on a 4 x 4 grid (numba caches the kernels on disk, so it is near zero after the
first run).

Usage::

    python benchmarks/bench_build.py                     # 70 x 70, Case 1 (the issue's target)
    python benchmarks/bench_build.py --case erasure      # Case 2 (one image per erased input)
    python benchmarks/bench_build.py --quick             # 20 x 20 (CI)

Results go to ``<out>/bench_build_<case>_<boxes>.csv`` (default ``benchmarks/results``).
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
from common import RESULTS, machine, write_csv

import lmcontrol as lmc

#: Issue 10's target for the paper's 70 x 70 Case 1 build: compiled against numpy, same run.
TARGET_RATIO = 15.0


def build(system: lmc.systems.ControlledSystem, boxes: int, samples: int, engine: str,
          substeps: int | str | None = None) -> tuple[lmc.TransferModel, float, float]:
    """``(model, seconds, peak MiB allocated)`` of one build."""
    tracemalloc.start()
    t0 = time.perf_counter()
    model = lmc.discretize(system, boxes=(boxes, boxes), samples_per_box=samples, seed=0,
                           quiet=True, engine=engine, substeps=substeps)
    seconds = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return model, seconds, peak / 2**20


def differences(a: lmc.TransferModel, b: lmc.TransferModel) -> tuple[int, int, float]:
    """``(entries with another structure, entries with another value, largest |difference|)``
    over all P[a]; G is compared too (added to the value count)."""
    structure = values = 0
    worst = 0.0
    for Pa, Pb in zip(a.P, b.P, strict=True):
        if not (np.array_equal(Pa.indptr, Pb.indptr) and np.array_equal(Pa.indices,
                                                                         Pb.indices)):
            structure += int(abs(Pa - Pb).nnz)
            continue
        diff = Pa.data != Pb.data
        values += int(np.count_nonzero(diff))
        if diff.any():
            worst = max(worst, float(np.max(np.abs(Pa.data - Pb.data))))
    gdiff = a.G != b.G
    values += int(np.count_nonzero(gdiff))
    return structure, values, worst


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boxes", type=int, default=70)
    ap.add_argument("--samples", type=int, default=10)
    ap.add_argument("--case", choices=("damping", "erasure"), default="damping")
    ap.add_argument("--quick", action="store_true", help="20 x 20 boxes (for CI)")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    boxes = 20 if args.quick else args.boxes
    kwargs = {"noise": "damping", "sigma": 0.1} if args.case == "damping" else {
        "noise": "erasure", "p": 0.85}
    system = lmc.systems.cart_pendulum(**kwargs)
    print(f"{machine()}; lmcontrol {lmc.__version__}, numba "
          f"{'yes' if lmc.kernels.numba_available() else 'NO'}")
    t0 = time.perf_counter()
    lmc.discretize(system, boxes=(4, 4), samples_per_box=2, quiet=True, engine="compiled")
    compile_s = time.perf_counter() - t0
    fast, t_fast, mem_fast = build(system, boxes, args.samples, "compiled")
    ref, t_ref, mem_ref = build(system, boxes, args.samples, "numpy")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    structure, values, worst = differences(fast, ref)
    evals = fast.params["map_evaluations"]
    integrations = fast.params.get("integrations", evals)
    ratio = t_ref / t_fast
    row = {
        "case": args.case, "boxes": f"{boxes}x{boxes}", "controls": fast.n_controls,
        "noise_values": len(fast.params["noise_probs"]), "samples_per_box": args.samples,
        "substeps": fast.params.get("substeps"), "map_evaluations": evals,
        "integrations_compiled": integrations,
        "compile_or_cache_s": round(compile_s, 3),
        "compiled_s": round(t_fast, 3), "numpy_s": round(t_ref, 3), "ratio": round(ratio, 2),
        "compiled_evals_per_s": round(evals / t_fast), "numpy_evals_per_s": round(evals / t_ref),
        "compiled_peak_alloc_MiB": round(mem_fast, 1), "numpy_peak_alloc_MiB": round(mem_ref, 1),
        "peak_rss_MiB": round(rss, 1), "nnz_P": sum(Pa.nnz for Pa in fast.P),
        "entries_other_structure": structure, "entries_other_value": values,
        "largest_value_difference": worst, "load_average": round(os.getloadavg()[0], 2),
    }
    for k, v in row.items():
        print(f"{k:>26}: {v}")
    same = "identical" if structure == values == 0 else (
        f"{structure} entries with another structure, {values} with another value "
        f"(largest difference {worst:.1e})")
    print(f"\ncompiled build {t_fast:.2f} s, numpy build {t_ref:.2f} s: {ratio:.1f} x faster; "
          f"matrices {same}")
    if args.case == "damping" and boxes == 70 and args.samples == 10:
        print(f"issue 10's target, {TARGET_RATIO:g}x for this build: "
              f"{'met' if ratio >= TARGET_RATIO else 'NOT met'}")
    path = write_csv([row], Path(args.out) / f"bench_build_{args.case}_{boxes}.csv")
    print(f"saved {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
