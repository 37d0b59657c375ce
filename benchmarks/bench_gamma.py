"""gamma_max at grid sizes where it used to stall (the Howard-type iteration before issue 21).

Issue 21's targets, on the paper's Case 1 (random damping, sigma = 0.1, 10 samples a box):
a proved bracket of relative width <= 1e-6 at 150 x 150 in under 60 s and at 300 x 300 in under
5 min, at every sample count; ``--cases`` runs the paper's other cases (Case 2, input erasure
0.15 and 0.5) against the same times (the grid study runs all three to 300 x 300). For each
case, grid and sample count the model is built once (not timed), then ``lmc.gamma_max`` runs;
the script prints the bracket, its width, whether both ends are proved, the Perron
computations, the seconds and the target as met or missed.

    python benchmarks/bench_gamma.py                          # 150^2 and 300^2, 10 samples
    python benchmarks/bench_gamma.py --grids 150 --samples 3 30
    python benchmarks/bench_gamma.py --grids 150 200 --cases all
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from common import RESULTS, machine, write_csv

import lmcontrol as lmc
from lmcontrol.apps.paper import PAPER_CASES, PaperCase

#: Seconds the issue allows per grid side (none for other sizes).
TARGETS = {150: 60.0, 300: 300.0}
WIDTH = 1e-6
#: The paper's cases by name (``--cases``); Case 1 is the default.
CASES = {case.case: case for case in PAPER_CASES}


def run(case: PaperCase, n: int, samples: int, limit: float | None, seed: int) -> dict:
    """Build ``case`` at ``n x n`` and time gamma_max on it."""
    t = time.perf_counter()
    system = lmc.systems.cart_pendulum(noise=case.noise, sigma=case.sigma, p=case.p)
    model = lmc.discretize(system, boxes=(n, n), samples_per_box=samples, seed=seed,
                           quiet=True)
    build = time.perf_counter() - t
    t = time.perf_counter()
    gm = lmc.gamma_max(model, tol=WIDTH, time_limit=limit)
    took = time.perf_counter() - t
    target = TARGETS.get(n)
    proved = gm.lower_verified and gm.upper_verified
    met = gm.converged and proved and (target is None or took < target)
    verdict = "" if target is None else (f"  target < {target:.0f} s and width <= "
                                         f"{WIDTH:.0e}: {'MET' if met else 'MISSED'}")
    print(f"{case.case:<24} {n:>4}^2 {samples:>3} samples  [{gm.lower:.10g}, {gm.upper:.10g}]  "
          f"width {gm.accuracy:.1e}  proved {proved}  {gm.iterations} Perron computations  "
          f"{took:7.1f} s (build {build:.1f} s){verdict}", flush=True)
    return {"case": case.case, "grid": n, "samples": samples, "lower": gm.lower, "upper": gm.upper,
            "width": gm.accuracy, "proved": proved, "iterations": gm.iterations,
            "seconds": took, "build_seconds": build, "target_s": target, "met": met}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grids", type=int, nargs="+", default=[150, 300])
    ap.add_argument("--samples", type=int, nargs="+", default=[10])
    ap.add_argument("--limit", type=float, default=None, help="seconds per gamma_max call")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cases", nargs="+", default=[PAPER_CASES[0].case],
                    choices=[*CASES, "all"], help="the paper's cases (default Case 1)")
    ap.add_argument("--quick", action="store_true", help="a 30 x 30 smoke run")
    ap.add_argument("--out", type=Path, default=RESULTS, help="folder for bench_gamma.csv")
    args = ap.parse_args(argv)
    if args.quick:
        args.grids, args.limit = [30], 60.0
    print(machine())
    cases = list(CASES.values()) if "all" in args.cases else [CASES[c] for c in args.cases]
    rows = [run(case, n, samples, args.limit, args.seed)
            for case in cases for n in args.grids for samples in args.samples]
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    print(f"wrote {write_csv(rows, args.out / 'bench_gamma.csv')}")
    return 0 if all(r["met"] for r in rows if r["target_s"] is not None) else 1


if __name__ == "__main__":
    raise SystemExit(main())
