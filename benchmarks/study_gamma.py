"""Study of gamma for the paper's three pendulum models: the basis of the default gamma.

For each case (Case 1 damping sigma = 0.1; Case 2 erasure 0.15 and 0.5) and each gamma, solve
with certified policy iteration and simulate the closed loop (8 initial states per box, 100
steps, true noise). Prints the table and saves CSV to benchmarks/results/study_gamma_<N>.csv.

Usage: python benchmarks/study_gamma.py [--boxes 70] [--gammas 1.0,1.02,...] [--quick]
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import lmcontrol as lmc
from lmcontrol.apps.paper import PAPER_CASES


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boxes", type=int, default=70)
    ap.add_argument("--samples", type=int, default=10)
    ap.add_argument("--sim-samples", type=int, default=8)
    ap.add_argument("--gammas", default="1.0,1.01,1.02,1.05,1.1,1.2")
    ap.add_argument("--solver", default="pi")
    ap.add_argument("--quick", action="store_true", help="20 x 20 boxes, 2 states per box")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args(argv)
    n = 20 if args.quick else args.boxes
    sims = 2 if args.quick else args.sim_samples
    gammas = [float(g) for g in args.gammas.split(",")]
    rows = []
    print(f"{'case':<26}{'gamma':>7}{'status':>13}{'objective':>15}{'attracted':>11}{'s':>7}")
    for case in PAPER_CASES:
        system = lmc.systems.cart_pendulum(noise=case.noise, sigma=case.sigma, p=case.p)
        model = lmc.discretize(system, boxes=(n, n), samples_per_box=args.samples, seed=0,
                               quiet=True)
        for g in gammas:
            t0 = time.perf_counter()
            sol = lmc.solve(model, gamma=g, solver=args.solver)
            frac = float("nan")
            if sol.status == "optimal":
                frac = lmc.simulate(system, model, sol.policy, samples_per_box=sims, steps=100,
                                    seed=1).attracted_fraction
            dt = time.perf_counter() - t0
            rows.append({"case": case.case, "boxes": n, "gamma": g, "status": sol.status,
                         "objective": sol.objective, "attracted_fraction": frac,
                         "paper_attracted_fraction": case.paper_attracted_fraction,
                         "seconds": round(dt, 3)})
            print(f"{case.case:<26}{g:>7.3f}{sol.status:>13}{sol.objective:>15.6g}"
                  f"{100 * frac:>10.2f}%{dt:>7.1f}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"study_gamma_{n}.csv"
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"saved {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
