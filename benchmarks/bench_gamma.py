"""gamma_max at grid sizes where it used to stall: the greedy and the Howard spectral methods.

Issue 21's targets, on the paper's Case 1 (random damping, sigma = 0.1, 10 samples a box):
a proved bracket of relative width <= 1e-6 at 150 x 150 in under 60 s and at 300 x 300 in under
5 min. For each grid the model is built once, then ``lmc.gamma_max`` runs with each method asked
for (side by side, on the same model, in this one process), and the script prints the bracket,
its width, whether both ends are proved, the Perron computations, the seconds and the target as
met or missed. The build is not part of the time.

    python benchmarks/bench_gamma.py                        # 150 and 300, greedy
    python benchmarks/bench_gamma.py --grids 100 150 --methods greedy howard --limit 120
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from common import RESULTS, machine, write_csv

import lmcontrol as lmc

#: Seconds the issue allows per grid side (none for other sizes).
TARGETS = {150: 60.0, 300: 300.0}
WIDTH = 1e-6


def run(n: int, samples: int, methods: list[str], limit: float | None, seed: int) -> list[dict]:
    """Build Case 1 at ``n x n`` and time gamma_max with each method."""
    t = time.perf_counter()
    system = lmc.systems.cart_pendulum(noise="damping", sigma=0.1)
    model = lmc.discretize(system, boxes=(n, n), samples_per_box=samples, seed=seed,
                           quiet=True)
    build = time.perf_counter() - t
    rows = []
    for method in methods:
        t = time.perf_counter()
        gm = lmc.gamma_max(model, tol=WIDTH, time_limit=limit, method=method)
        took = time.perf_counter() - t
        target = TARGETS.get(n)
        met = (gm.converged and gm.lower_verified and gm.upper_verified
               and (target is None or took < target))
        rows.append({"grid": n, "samples": samples, "method": method, "lower": gm.lower,
                     "upper": gm.upper, "width": gm.accuracy, "proved": gm.lower_verified
                     and gm.upper_verified, "iterations": gm.iterations, "seconds": took,
                     "build_seconds": build, "target_s": target, "met": met})
        verdict = "" if target is None else (f"  target < {target:.0f} s and width <= "
                                             f"{WIDTH:.0e}: {'MET' if met else 'MISSED'}")
        print(f"{n:>4}^2 {samples:>3} samples  {method:<6} [{gm.lower:.10g}, {gm.upper:.10g}]"
              f"  width {gm.accuracy:.1e}  proved {rows[-1]['proved']}  "
              f"{gm.iterations} its  {took:7.1f} s (build {build:.1f} s){verdict}", flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grids", type=int, nargs="+", default=[150, 300])
    ap.add_argument("--samples", type=int, nargs="+", default=[10])
    ap.add_argument("--methods", nargs="+", default=["greedy"], choices=["greedy", "howard"])
    ap.add_argument("--limit", type=float, default=None, help="seconds per gamma_max call")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="a 30 x 30 smoke run, both methods")
    ap.add_argument("--out", type=Path, default=RESULTS, help="folder for bench_gamma.csv")
    args = ap.parse_args(argv)
    if args.quick:
        args.grids, args.methods, args.limit = [30], ["greedy", "howard"], 60.0
    print(machine())
    rows = []
    for n in args.grids:
        for samples in args.samples:
            rows += run(n, samples, args.methods, args.limit, args.seed)
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    path = write_csv(rows, args.out / "bench_gamma.csv")
    print(f"wrote {path}")
    return 0 if all(r["met"] for r in rows if r["target_s"] is not None) else 1


if __name__ == "__main__":
    raise SystemExit(main())
