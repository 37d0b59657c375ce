"""Small-model solves: the Bellman sweep's cut into threads, and the transient start's probes.

Two measurements, each side by side in one process (the same models, the rules switched in
turn, repeated and the best kept, since this machine is noisy):

* **sweep** -- one Bellman sweep (``RestrictedMDP.bellman``) of the pendulum's Case 2 at
  ``side x side`` boxes, with its rows cut into thread spans of at least 64 rows (the rule
  before the tenth session: ``kernels.SPAN_ENTRIES = 1``) and of at least
  ``kernels.SPAN_ENTRIES`` stored entries (now: a sweep below that runs on one thread);
* **start** -- :func:`lmcontrol.mdp.find_transient_policy` at gamma 1.05 with the greedy
  policy's evaluation at the probe sweeps (now) and without (the test on ``V_k`` alone, as
  before: ``iteration.probe_sweeps`` made to yield nothing reachable), with the sweeps spent and
  the method that decided.

    python benchmarks/bench_sweeps.py            # sides 20 .. 200
    python benchmarks/bench_sweeps.py --quick    # sides 12 and 20

Writes ``results/bench_sweeps.csv``.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS, machine, write_csv  # noqa: E402

import lmcontrol as lmc  # noqa: E402
from lmcontrol import kernels  # noqa: E402
from lmcontrol.mdp import iteration, restrict  # noqa: E402


def best_of(fn, repeats: int, inner: int) -> float:
    """The least mean seconds of ``inner`` calls, over ``repeats`` tries."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        best = min(best, (time.perf_counter() - t0) / inner)
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sides", type=int, nargs="+", default=[20, 32, 45, 64, 90, 128, 200])
    ap.add_argument("--gamma", type=float, default=1.05)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=RESULTS)
    a = ap.parse_args(argv)
    sides = [12, 20] if a.quick else a.sides
    print(machine())
    system = lmc.systems.cart_pendulum(noise="erasure", p=0.5)
    rows = []
    entries = kernels.SPAN_ENTRIES
    probes = iteration.probe_sweeps

    def no_probe():
        return itertools.count(10**12)

    for side in sides:
        model = lmc.discretize(system, boxes=(side, side), samples_per_box=10, seed=0,
                               quiet=True)
        mdp = restrict(model)
        V = np.random.default_rng(0).random(mdp.n)
        sweep = {}
        for rule in ("64 rows (before)", "entries (now)"):
            kernels.SPAN_ENTRIES = 1 if rule.startswith("64") else entries
            try:
                mdp.bellman(V, a.gamma)
                sweep[rule] = best_of(functools.partial(mdp.bellman, V, a.gamma), 5, 20)
            finally:
                kernels.SPAN_ENTRIES = entries
        start = {}
        iteration.find_transient_policy(mdp, a.gamma)  # the chain's graph, kept for both
        mdp.forget_evaluations()
        for rule in ("probes (now)", "V_k alone (before)"):
            iteration.probe_sweeps = probes if rule.startswith("probes") else no_probe
            try:
                t0 = time.perf_counter()
                f = iteration.find_transient_policy(mdp, a.gamma)
                start[rule] = (time.perf_counter() - t0, f)
            finally:
                iteration.probe_sweeps = probes
            mdp.forget_evaluations()
        nnz = sum(int(P.nnz) for P in model.P)
        print(f"{side:4d}^2 boxes, {nnz:9d} entries: sweep "
              + ", ".join(f"{k} {1e3 * v:.3f} ms" for k, v in sweep.items())
              + "; transient start "
              + ", ".join(f"{k} {s:.3f} s ({f.method}, {f.vi_iterations} sweeps)"
                          for k, (s, f) in start.items()))
        rows.append({"boxes": model.n_boxes, "entries": nnz,
                     **{f"sweep_ms {k}": 1e3 * v for k, v in sweep.items()},
                     **{f"start_s {k}": s for k, (s, _) in start.items()},
                     **{f"start_method {k}": f.method for k, (_, f) in start.items()},
                     **{f"start_sweeps {k}": f.vi_iterations for k, (_, f) in start.items()}})
    path = write_csv(rows, a.out / "bench_sweeps.csv")
    print(f"{machine()}\nwrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
