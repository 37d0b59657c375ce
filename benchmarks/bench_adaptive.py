"""Adaptive partitions against uniform grids (issue 23's targets, the paper's Case 2 at p = 0.5
and Case 1).

For each case the script builds and solves uniform grids (70 x 70, 40 x 40 and the square grid
with about as many boxes as the adaptive run ends with) and one :func:`lmcontrol.adaptive.adapt`
run per indicator from a 30 x 30 base (``--base``; ``--fraction`` 0.1 of the boxes bisected per
round) to at most a third of 70 x 70's boxes, its
target refined down to the 70 x 70 target's size (``--no-shrink-target``: the base's target).
Every policy is simulated on the true system from one FIXED set of random initial states
(uniform on the domain, ``--states`` of them, seeded by ``--state-seed``) for 100 steps; a
state counts as attracted when it ends within one 70 x 70 box width of the equilibrium in every
coordinate (periodic coordinates wrapped) and was never lost: the same set and the same rule
for every partition, so the fractions are comparable. The closed-loop cost is the mean over the
states of ``sum_t c(x_t, u(x_t))`` along the simulated trajectories (the commanded control).

Targets (printed as met or missed): the adaptive partition with at most a third of 70 x 70's
boxes attracts at least as many states as 70 x 70 (within 0.5 points) at no higher closed-loop
cost; at equal boxes it attracts more than the uniform grid; the whole adaptive run takes at
most twice the uniform build and solve of its final number of boxes (in 2-d the medians of
``--repeats`` runs of each, alternating, since this machine's speed drifts within minutes).

    python benchmarks/bench_adaptive.py                      # both cases, every indicator
    python benchmarks/bench_adaptive.py --cases case2 --indicators residual
    python benchmarks/bench_adaptive.py --quick              # a small smoke run
    python benchmarks/bench_adaptive.py --cases cartpole4d --indicators measure

``cartpole4d`` is the 4-d cart-pole (Case 1, damping sigma = 0.1; issue 23's target: >= 99.5 %
attracted with at most 80,000 boxes, found without being told which dimensions matter): one
adaptive run per indicator and split rule from a 6^4 base (``--base-4d``, ``--fraction-4d``
0.25) to 80,000 boxes (``--samples-4d`` 8 samples a box, for every 4-d partition alike;
the target refined to the boxes within (1 m, 1 m/s, 0.3 rad, 1 rad/s), where the LQR law acts),
against uniform 17^4 (83,521 boxes, the square grid closest to 80,000) and the hand-tuned
10 x 10 x 40 x 40 (160,000); attracted = within that neighbourhood after 300 steps (30 s) and
never lost, from one fixed set of uniform random states (``--states-4d``).
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

import numpy as np
from common import RESULTS, machine, write_csv

import lmcontrol as lmc
from lmcontrol.adaptive import INDICATORS, SPLITS, AdaptOptions, adapt
from lmcontrol.simulate import trajectory_costs

CASES = {
    "case2": ("Case 2, erasure p = 0.5", {"noise": "erasure", "p": 0.5}),
    "case1": ("Case 1, damping sigma = 0.1", {"noise": "damping", "sigma": 0.1}),
}
#: The issue's reference grid and the tolerance of "as many states".
REFERENCE, POINTS = 70, 0.5


def attracted_and_cost(system, model, sol, x0, radius, steps):
    """Fraction of the fixed states ``x0`` ending within ``radius`` of the equilibrium (never
    lost), and the mean closed-loop cost along their trajectories."""
    if not sol.ok:
        return float("nan"), float("nan")
    res = lmc.simulate(system, model, sol, steps=steps, seed=1, target_radius=radius,
                       store_trajectories=x0.shape[0], initial_states=x0, quiet=True)
    e = system.domain.difference(res.final_states, np.asarray(system.equilibrium))
    ok = np.all(np.abs(e) <= radius, axis=1) & ~res.lost
    law = lmc.controller(model, sol, system=system, target_radius=radius,
                         allow_unproved=True)
    return float(ok.mean()), float(trajectory_costs(system, res, law).mean())


def uniform(system, side, samples, gamma, seed):
    """Build and solve the uniform ``side x side`` grid: model, solution, seconds."""
    t0 = time.perf_counter()
    model = lmc.discretize(system, boxes=(side, side), samples_per_box=samples, seed=seed,
                           quiet=True)
    sol = lmc.solve(model, gamma, "pi")
    return model, sol, time.perf_counter() - t0


def row(case, kind, boxes, sol, seconds, frac, cost, **extra):
    return {"case": case, "kind": kind, "boxes": boxes, "status": str(sol.status),
            "objective": float(sol.objective), "attracted_pct": 100 * frac,
            "closed_loop_cost": cost, "seconds": seconds, **extra}


def run_case(name, args, x0_seed):
    title, kw = CASES[name]
    s = lmc.systems.cart_pendulum(**kw)
    dom = s.domain
    radius = dom.span / REFERENCE
    x0 = dom.lower + np.random.default_rng(x0_seed).random((args.states, s.state_dim)) * dom.span
    cap = args.reference**2 // 3
    print(f"\n{title}: {args.states} fixed initial states, {args.steps} steps; attracted = "
          f"within {np.round(radius, 4).tolist()} of the equilibrium")
    rows, ref = [], {}
    for side in sorted({args.reference, args.small}):
        m, sol, sec = uniform(s, side, args.samples, args.gamma, args.seed)
        frac, cost = attracted_and_cost(s, m, sol, x0, radius, args.steps)
        ref[side] = rows_append(rows, row(name, f"uniform {side}x{side}", m.n_boxes, sol, sec,
                                          frac, cost))
    for ind, split in [(i, sp) for i in args.indicators for sp in args.splits]:
        def run_adaptive(ind=ind, split=split):
            t0 = time.perf_counter()
            r = adapt(s, boxes=args.base, max_boxes=cap, samples_per_box=args.samples,
                      gamma=args.gamma, seed=args.seed, fraction=args.fraction, indicator=ind,
                      quiet=True, options=AdaptOptions(
                          target_radius=0.999 * radius if args.shrink_target else None,
                          split=split, sampling=args.sampling))
            return r, time.perf_counter() - t0

        r, sec = run_adaptive()
        frac, cost = attracted_and_cost(s, r.model, r.solution, x0, radius, args.steps)
        side = max(2, round(math.sqrt(r.partition.n_boxes)))
        um, usol, usec = uniform(s, side, args.samples, args.gamma, args.seed)
        ufrac, ucost = attracted_and_cost(s, um, usol, x0, radius, args.steps)
        # the time target from --repeats more runs of each, alternating (this machine's speed
        # drifts within minutes): the medians, each run the same partition and answer
        times, utimes = [sec], [usec]
        for _ in range(args.repeats - 1):
            again, t = run_adaptive()
            assert again.model.digest == r.model.digest
            times.append(t)
            utimes.append(uniform(s, side, args.samples, args.gamma, args.seed)[2])
        sec, usec = float(np.median(times)), float(np.median(utimes))
        rows_append(rows, row(name, f"uniform {side}x{side}", um.n_boxes, usol, usec, ufrac,
                              ucost))
        a = rows_append(rows, row(name, f"adaptive {ind}, {split}", r.partition.n_boxes,
                                  r.solution, sec,
                                  frac, cost, rounds=len(r.history),
                                  runs=len(times),
                                  rebuilt=sum(h.rebuilt for h in r.history[1:]),
                                  reused=sum(h.reused for h in r.history),
                                  **{f"{k}_s": sum(h.seconds[k] for h in r.history)
                                     for k in ("build", "solve", "indicator")}))
        targets(a, ref[args.reference], ufrac, usec, side, cap)
    return rows


#: The 4-d cart-pole's target neighbourhood and the issue's target.
CP_RADIUS, CP_TARGET, CP_BOXES = (1.0, 1.0, 0.3, 1.0), 99.5, 80_000


def run_cartpole(args, x0_seed):
    """The 4-d case (module docstring): uniform grids, then adaptive runs."""
    s = lmc.systems.cart_pole_4d(noise="damping", sigma=0.1)
    dom, radius = s.domain, np.asarray(CP_RADIUS)
    x0 = dom.lower + np.random.default_rng(x0_seed).random((args.states_4d, 4)) * dom.span
    print(f"\n4-d cart-pole: {args.states_4d} fixed initial states, 300 steps; attracted = "
          f"within {CP_RADIUS} of the equilibrium")
    rows, usec = [], {}
    for shape in ((17, 17, 17, 17), (10, 10, 40, 40)):
        t0 = time.perf_counter()
        m = lmc.discretize(s, boxes=shape, samples_per_box=args.samples_4d, seed=args.seed,
                           quiet=True, target_radius=CP_RADIUS)
        sol = lmc.solve(m, args.gamma, "pi")
        usec[shape] = time.perf_counter() - t0
        frac, cost = attracted_and_cost(s, m, sol, x0, radius, 300)
        rows_append(rows, row("cartpole4d", "uniform " + "x".join(map(str, shape)),
                              m.n_boxes, sol, usec[shape], frac, cost))
    equal = rows[0]
    for ind, split in [(i, sp) for i in args.indicators for sp in args.splits]:
        t0 = time.perf_counter()
        r = adapt(s, boxes=args.base_4d, max_boxes=CP_BOXES, samples_per_box=args.samples_4d,
                  gamma=args.gamma, seed=args.seed, fraction=args.fraction_4d, indicator=ind,
                  quiet=True,
                  options=AdaptOptions(target_radius=CP_RADIUS, split=split,
                                       sampling=args.sampling))
        sec = time.perf_counter() - t0
        frac, cost = attracted_and_cost(s, r.model, r.solution, x0, radius, 300)
        lo, hi = r.partition.bounds()
        cells = np.round(np.log2(dom.span / (hi - lo)).mean(axis=0), 2).tolist()
        a = rows_append(rows, row("cartpole4d", f"adaptive {ind}, {split}", r.partition.n_boxes,
                                  r.solution, sec, frac, cost, rounds=len(r.history),
                                  rebuilt=sum(h.rebuilt for h in r.history[1:]),
                                  reused=sum(h.reused for h in r.history),
                                  mean_bisections_per_dim=" ".join(map(str, cells)),
                                  **{f"{k}_s": sum(h.seconds[k] for h in r.history)
                                     for k in ("build", "solve", "indicator")}))
        print(f"    mean bisections per dimension (x, xdot, theta, thetadot): {cells}")
        targets_4d(a, equal, usec[(17, 17, 17, 17)])
    return rows


def targets_4d(a, equal, usec):
    """Print the 4-d targets for one adaptive run as met or missed."""
    checks = [(a["boxes"] <= CP_BOXES and a["attracted_pct"] >= CP_TARGET,
               f">= {CP_TARGET} % attracted with <= {CP_BOXES} boxes ({a['attracted_pct']:.2f} "
               f"% with {a['boxes']})"),
              (a["attracted_pct"] > equal["attracted_pct"],
               f"more attracted than {equal['kind']} ({a['attracted_pct']:.2f} % vs "
               f"{equal['attracted_pct']:.2f} %)"),
              (a["seconds"] <= 2 * usec, f"whole run {a['seconds']:.1f} s <= 2 x uniform "
               f"build and solve {usec:.1f} s")]
    for ok, text in checks:
        print(f"    target {'MET' if ok else 'MISSED'}: {text}")
    a["targets"] = " ".join("met" if ok else "missed" for ok, _ in checks)


def rows_append(rows, r):
    rows.append(r)
    print(f"  {r['kind']:<28s} {r['boxes']:6d} boxes  {r['status']:<11s} attracted "
          f"{r['attracted_pct']:6.2f} %  cost {r['closed_loop_cost']:10.4g}  "
          f"{r['seconds']:8.2f} s" + (f"  ({r['rounds']} rounds, rows rebuilt {r['rebuilt']}, "
                                      f"reused {r['reused']}; build {r['build_s']:.2f} s, "
                                      f"solve {r['solve_s']:.2f} s, indicator "
                                      f"{r['indicator_s']:.2f} s)" if "rounds" in r else ""))
    return r


def targets(a, ref, ufrac, usec, side, cap):
    """Print the issue's three targets for one adaptive run as met or missed."""
    def say(ok, text):
        a.setdefault("targets", []).append("met" if ok else "missed")
        print(f"    target {'MET' if ok else 'MISSED'}: {text}")

    say(a["boxes"] <= cap and a["attracted_pct"] >= ref["attracted_pct"] - POINTS
        and a["closed_loop_cost"] <= ref["closed_loop_cost"],
        f"<= {cap} boxes ({a['boxes']}) attract >= {ref['attracted_pct']:.2f} - {POINTS} % "
        f"({a['attracted_pct']:.2f} %) at cost <= {ref['closed_loop_cost']:.4g} "
        f"({a['closed_loop_cost']:.4g})")
    say(a["attracted_pct"] > 100 * ufrac,
        f"more attracted than uniform {side}x{side} ({a['attracted_pct']:.2f} % vs "
        f"{100 * ufrac:.2f} %)")
    say(a["seconds"] <= 2 * usec, f"whole run {a['seconds']:.2f} s <= 2 x uniform build and "
        f"solve {usec:.2f} s (medians of {a['runs']} alternating runs; ratio "
        f"{a['seconds'] / usec:.2f})")
    a["targets"] = " ".join(a["targets"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", choices=[*sorted(CASES), "cartpole4d"],
                    default=["case2", "case1"])
    ap.add_argument("--indicators", nargs="+", choices=INDICATORS, default=list(INDICATORS))
    ap.add_argument("--splits", nargs="+", choices=SPLITS, default=["longest"],
                    help="how refined boxes choose their dimension (AdaptOptions.split)")
    ap.add_argument("--reference", type=int, default=REFERENCE)
    ap.add_argument("--small", type=int, default=40)
    ap.add_argument("--base", type=int, default=30,
                    help="base cells per side of the 2-d cases (benchmarks/README: 30 x 30, "
                    "55 %% of the box budget, against 20 x 20 and others)")
    ap.add_argument("--fraction", type=float, default=0.1,
                    help="share of the boxes bisected per round, 2-d cases")
    ap.add_argument("--base-4d", type=int, default=6, help="base cells per side, 4-d case")
    ap.add_argument("--samples-4d", type=int, default=8,
                    help="sample points per box of every 4-d partition (benchmarks/README: 8 "
                    "against 4)")
    ap.add_argument("--fraction-4d", type=float, default=0.25,
                    help="share of the boxes bisected per round, 4-d case")
    ap.add_argument("--samples", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=5,
                    help="alternating runs of each 2-d adaptive run and its uniform build and "
                    "solve for the time target (the medians)")
    ap.add_argument("--sampling", choices=["random", "nested"], default="random",
                    help="the adaptive runs' sample points (AdaptOptions.sampling)")
    ap.add_argument("--gamma", type=float, default=1.05)
    ap.add_argument("--states", type=int, default=3000)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--states-4d", type=int, default=2000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0],
                    help="build seeds (sample points); each repeats every case")
    ap.add_argument("--state-seed", type=int, default=2026)
    ap.add_argument("--shrink-target", action=argparse.BooleanOptionalAction, default=True,
                    help="refine the target down to one 70 x 70 box width "
                    "(AdaptOptions.target_radius; default on)")
    ap.add_argument("--quick", action="store_true", help="a small smoke run")
    ap.add_argument("--out", type=Path, default=RESULTS, help="folder for bench_adaptive.csv")
    args = ap.parse_args(argv)
    if args.quick:
        args.cases, args.indicators, args.reference, args.small = ["case2"], ["residual"], 18, 10
        args.base, args.samples, args.states, args.steps = 6, 4, 300, 40
        args.fraction, args.repeats = 0.25, 1
    print(machine())
    rows = []
    for seed in args.seeds:
        args.seed = seed
        print(f"\nbuild seed {seed}")
        rows += [{"seed": seed, **r} for name in args.cases for r in (
            run_cartpole(args, args.state_seed) if name == "cartpole4d"
            else run_case(name, args, args.state_seed))]
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    print(f"wrote {write_csv(rows, args.out / 'bench_adaptive.csv', list(_fields(rows)))}")
    return 0


def _fields(rows):
    seen = {}
    for r in rows:
        seen.update(dict.fromkeys(r))
    return seen


if __name__ == "__main__":
    raise SystemExit(main())
