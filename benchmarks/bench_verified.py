"""Cost and sharpness of the verified bound against the float certificate.

On ``cart_pendulum(noise="damping", sigma=0.1)`` discretized at each of ``--boxes`` (10
samples per box, seed 0), the optimal policy is found by ``"pi"`` at each gamma (the paper's
1.05 and fractions of gamma_max below its certified lower end), then, side by side in one
process and ``--repeat`` times each (the median is reported):

* ``float``: ``certify_policy(model, policy, gamma)`` (lmcontrol's float certificate);
* ``verified``: the same with ``bound=True`` (adds :func:`lmcontrol.mdp.verified.verify_bound`:
  one more sparse LU and outward-rounded products).

Printed and saved per row: the two times and their ratio, and what the bound proves
(``max |V - V*|`` relative to ``max V``, the policy's relative optimality gap, lambda).

Usage::

    python benchmarks/bench_verified.py               # 20, 40 and 70 boxes per dimension
    python benchmarks/bench_verified.py --quick       # 20 x 20 only, one repeat

Results go to ``benchmarks/results/bench_verified.csv``.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import time
from pathlib import Path

import lmcontrol as lmc

RESULTS = Path(__file__).resolve().parent / "results"
FIELDS = ("boxes", "gamma", "gamma_over_lower", "float_s", "verified_s", "ratio", "ok",
          "bound_verified", "value_error_rel", "relative_gap", "lam", "policy_exactly_optimal")


def _timed(fn, repeat: int):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--boxes", default="20,40,70")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--fractions", default="0.99,0.9999,0.999999",
                    help="gamma / gamma_max.lower values besides the paper's gamma 1.05")
    args = ap.parse_args()
    boxes = [20] if args.quick else [int(b) for b in args.boxes.split(",")]
    repeat = 1 if args.quick else args.repeat
    system = lmc.systems.cart_pendulum(noise="damping", sigma=0.1)
    rows = []
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; median of "
          f"{repeat}")
    print(f"{'boxes':>5} {'gamma':>14} {'float s':>9} {'verified s':>10} {'ratio':>6} "
          f"{'max|V-V*|/maxV':>15} {'rel. gap':>9} {'lambda':>10}")
    for b in boxes:
        model = lmc.discretize(system, boxes=(b, b), samples_per_box=10, seed=0, quiet=True)
        lower = lmc.gamma_max(model).lower
        gammas = [1.05] + [f * lower for f in map(float, args.fractions.split(","))]
        for gamma in gammas:
            sol = lmc.solve(model, gamma, "pi")
            if sol.policy is None:
                print(f"{b:5d} {gamma:14.10g}  no policy ({sol.status})")
                continue
            t_f, c_f = _timed(lambda m=model, g=gamma, p=sol.policy:
                              lmc.certify_policy(m, p, g), repeat)
            t_v, c_v = _timed(lambda m=model, g=gamma, p=sol.policy:
                              lmc.certify_policy(m, p, g, bound=True), repeat)
            bd = c_v.bound
            vmax = float(abs(sol.V).max()) or 1.0
            r = {"boxes": b, "gamma": gamma, "gamma_over_lower": gamma / lower,
                 "float_s": t_f, "verified_s": t_v, "ratio": t_v / t_f, "ok": c_f.ok,
                 "bound_verified": bd.verified, "value_error_rel": bd.value_error / vmax,
                 "relative_gap": bd.relative_gap, "lam": bd.lam,
                 "policy_exactly_optimal": bd.verified and bd.lam == 1.0}
            rows.append(r)
            print(f"{b:5d} {gamma:14.10g} {t_f:9.4f} {t_v:10.4f} {r['ratio']:6.2f} "
                  f"{r['value_error_rel']:15.3e} {bd.relative_gap:9.2e} {bd.lam:10.6g}",
                  flush=True)
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / "bench_verified.csv"
    with out.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
