"""Build the paper's Case 1 transfer model and print time, peak memory and map evaluations/s.

Usage: python benchmarks/bench_build.py [--boxes 70] [--samples 10] [--quick]

Peak memory is measured two ways: tracemalloc's peak of Python and numpy allocations during the
build (what the build itself allocates), and the process's peak resident set size.
"""

from __future__ import annotations

import argparse
import csv
import resource
import sys
import time
import tracemalloc
from pathlib import Path

import lmcontrol as lmc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boxes", type=int, default=70)
    ap.add_argument("--samples", type=int, default=10)
    ap.add_argument("--quick", action="store_true", help="20 x 20 boxes (for CI)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args(argv)
    boxes = 20 if args.quick else args.boxes
    system = lmc.systems.cart_pendulum(noise="damping", sigma=0.1)
    tracemalloc.start()
    t0 = time.perf_counter()
    model = lmc.discretize(system, boxes=(boxes, boxes), samples_per_box=args.samples, seed=0,
                           quiet=True)
    elapsed = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB -> MiB on Linux
    evals = model.params["map_evaluations"]
    nnz = sum(Pa.nnz for Pa in model.P)
    row = {
        "boxes": f"{boxes}x{boxes}", "controls": model.n_controls,
        "noise_values": len(model.params["noise_probs"]), "samples_per_box": args.samples,
        "seconds": round(elapsed, 3), "peak_alloc_MiB": round(peak / 2**20, 1),
        "peak_rss_MiB": round(rss, 1), "map_evaluations": evals,
        "evaluations_per_second": round(evals / elapsed), "nnz_P": nnz,
    }
    for k, v in row.items():
        print(f"{k:>24}: {v}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"bench_build_{boxes}.csv"
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(row))
        w.writeheader()
        w.writerow(row)
    print(f"saved {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
