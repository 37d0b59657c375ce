"""The 4-d cart-pole: how fine a grid the policy needs to stabilize the true system, and what
each stage costs.

For each grid (``--grids``, each in a fresh process) the stages are

* ``build``: :func:`lmcontrol.discretize` of ``lmc.systems.cart_pole_4d`` (Case 1, random
  damping sigma = 0.1, 17 controls, 10 noise values; ``--samples`` points per box, seed 0,
  ``substeps="auto"``: the fewest RK4 substeps within 1e-3 box widths of 256), with the target
  the boxes meeting ``|x| <= 1 m, |xdot| <= 1 m/s, |theta| <= 0.3 rad, |thetadot| <= 1 rad/s``
  (``--target-radius``): where the local LQR law takes over;
* ``solve``: :func:`lmcontrol.solve`, certified policy iteration at gamma 1.05;
* ``simulation``: :func:`lmcontrol.simulate` on the *true* system (10 RK4 substeps, the
  continuous damping law), ``--sim-samples`` initial states per box, ``--steps`` steps of 0.1 s;

and records each stage's wall time, its peak RSS (the high-water mark reset before each
stage) and bytes per nonzero of the model (that peak less the RSS before the build, over the
model's nonzeros: the memory model of ``docs/beyond.rst``); a grid of at least 1,000,000 boxes
(``--grids 16x16x64x64``) also prints issue 21's target (built, solved and certified, and
simulated in < 15 min and < 12 GiB) as met or missed. "attracted" is the fraction
of initial states in the target set at 10, 20 and 30 s; "at the origin" the fraction within
(0.1 m, 0.1 m/s, 0.05 rad, 0.1 rad/s) of the upright equilibrium at the end; "LQR from target"
the fraction of 4 sample states per target box that the saturated LQR law alone brings there
within 30 s (the LP treats the target set as absorbing; this checks that the local law makes it
so, and puts the failures of the closed loop outside it, where the box policy acts).

The grid ``--main`` also gets its figures: projections of the control map and of the Lyapunov
measure onto (theta, thetadot) and (x, xdot), sample trajectories, the attraction curve and the
fraction attracted by initial state projected onto both planes.

Usage::

    python benchmarks/cartpole4d.py                          # the study (about 20 min here)
    python benchmarks/cartpole4d.py --grids 10x10x40x40 --noise erasure
    python benchmarks/cartpole4d.py --quick                  # 6^4 and 8^4, 50 steps (CI)

Results: ``<out>/cartpole4d.csv`` and ``<out>/cartpole4d_*.png`` (default
``benchmarks/results``; ``--figures`` puts the PNGs elsewhere, e.g. ``benchmarks/figures``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from common import RESULTS, machine, peak_rss_mib, reset_peak_rss, rss_mib, write_csv

FIELDS = ("grid", "N", "noise", "substeps", "nnz", "target_boxes", "build_s", "solve_s",
          "solve_detail", "certified", "sim_s", "sim_states", "attracted_10s", "attracted_20s",
          "attracted_30s", "attracted_end", "at_origin", "lqr_from_target", "peak_rss_MiB",
          "build_peak_MiB", "solve_peak_MiB", "sim_peak_MiB", "build_B_per_nnz",
          "solve_B_per_nnz", "sim_B_per_nnz")
ORIGIN = (0.1, 0.1, 0.05, 0.1)
#: Issue 21's target: a grid of at least this many boxes built, solved (certified) and
#: simulated within these.
TARGET = {"boxes": 1_000_000, "seconds": 900.0, "peak_GiB": 12.0}


def verdict(row: dict) -> str:
    """Issue 21's target for a grid of at least :data:`TARGET` boxes, met or missed."""
    secs = sum(row.get(k, float("nan")) for k in ("build_s", "solve_s", "sim_s"))
    peak = row["peak_rss_MiB"] / 1024
    ok = (row["N"] >= TARGET["boxes"] and row.get("certified") and secs < TARGET["seconds"]
          and peak < TARGET["peak_GiB"])
    return (f"target >= {TARGET['boxes']:,} boxes built, solved, certified and simulated in "
            f"< {TARGET['seconds'] / 60:.0f} min and < {TARGET['peak_GiB']:.0f} GiB: "
            f"{secs:.0f} s, {peak:.2f} GiB, attracted {100 * row.get('attracted_end', 0):.1f}%"
            f": {'met' if ok else 'missed'}")


def _grid(text: str) -> tuple[int, ...]:
    parts = [int(v) for v in text.lower().split("x")]
    return tuple(parts * 4) if len(parts) == 1 else tuple(parts)


def _name(shape: tuple[int, ...]) -> str:
    return f"{shape[0]}^4" if len(set(shape)) == 1 else "x".join(map(str, shape))


def lqr_from_target(system, model, law, seconds: float = 30.0) -> float:  # noqa: ANN001
    """Fraction of 4 sample states per target box that the local law alone brings within
    :data:`ORIGIN` of the equilibrium in ``seconds`` (true system, true noise)."""
    import numpy as np

    rng = np.random.default_rng(5)
    grid = model.grid
    lo = grid.lower + grid.multi_index(np.repeat(model.target, 4)) * grid.widths
    x = lo + rng.random(lo.shape) * grid.widths
    for _ in range(int(round(seconds / system.dt))):
        x = system.domain.confine(system.domain.wrap(
            system.step(x, law.local(x), system.noise.sample(rng, x.shape[0]))))
    return float(np.all(np.abs(x) <= ORIGIN, axis=1).mean())


def child(shape: tuple[int, ...], args: argparse.Namespace) -> dict:
    import numpy as np

    import lmcontrol as lmc

    kw = {"noise": "damping", "sigma": 0.1} if args.noise == "damping" else {
        "noise": "erasure", "p": args.p}
    system = lmc.systems.cart_pole_4d(**kw)
    radius = [float(v) for v in args.target_radius.split(",")]
    # compile (or load from numba's cache) on a tiny grid first, so no stage times a compile
    tiny = lmc.discretize(system, boxes=3, samples_per_box=1, quiet=True, substeps=2)
    lmc.simulate(system, tiny, np.zeros(tiny.n_boxes, dtype=np.int64), samples_per_box=1,
                 steps=1, quiet=True)
    row: dict = {"grid": _name(shape), "N": int(np.prod(shape)), "noise": args.noise}
    start = rss_mib()
    t0 = time.perf_counter()
    reset_peak_rss()
    model = lmc.discretize(system, boxes=shape, samples_per_box=args.samples, seed=0,
                           quiet=True, substeps="auto", target_radius=radius)
    row.update(build_s=time.perf_counter() - t0, substeps=model.params["substeps"],
               nnz=sum(P.nnz for P in model.P), target_boxes=int(model.target.size))
    row["build_peak_MiB"] = peak_rss_mib()
    row["build_B_per_nnz"] = (row["build_peak_MiB"] - start) * 2**20 / row["nnz"]
    t0 = time.perf_counter()
    reset_peak_rss()
    res = lmc.solve(model, gamma=args.gamma)
    row.update(solve_s=time.perf_counter() - t0, certified=bool(res.certificate is not None
                                                                and res.certificate.ok))
    row["solve_peak_MiB"] = peak_rss_mib()
    row["solve_B_per_nnz"] = (row["solve_peak_MiB"] - start) * 2**20 / row["nnz"]
    row["solve_detail"] = (f"policy iteration {res.times.get('solve', float('nan')):.1f} s "
                           f"({res.iterations} improvements, {res.info.get('vi_iterations')} VI "
                           f"sweeps), certificate {res.times.get('certify', float('nan')):.1f} s")
    if res.policy is None:
        row.update(peak_rss_MiB=max(row["build_peak_MiB"], row["solve_peak_MiB"]))
        return row
    reset_peak_rss()
    t0 = time.perf_counter()
    sim = lmc.simulate(system, model, res, samples_per_box=args.sim_samples, steps=args.steps,
                       seed=1, quiet=True, store_trajectories=24)
    row["sim_s"] = time.perf_counter() - t0
    row["sim_states"] = sim.n_states
    over = sim.attracted_over_time
    for s in (10, 20, 30):
        k = int(round(s / system.dt))
        row[f"attracted_{s}s"] = float(over[k]) if k < over.size else float("nan")
    row["attracted_end"] = float(over[-1])
    row["at_origin"] = float(np.all(np.abs(sim.final_states) <= ORIGIN, axis=1).mean())
    law = lmc.controller(model, res, system=system)
    row["lqr_from_target"] = lqr_from_target(system, model, law)
    row["sim_peak_MiB"] = peak_rss_mib()
    row["sim_B_per_nnz"] = (row["sim_peak_MiB"] - start) * 2**20 / row["nnz"]
    row["peak_rss_MiB"] = max(row["build_peak_MiB"], row["solve_peak_MiB"], row["sim_peak_MiB"])
    if args.figures_for == row["grid"]:
        figures(system, model, res, sim, Path(args.figures), args)
    return row


def figures(system, model, res, sim, out: Path, args: argparse.Namespace) -> None:  # noqa: ANN001
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lmcontrol import plotting

    out.mkdir(parents=True, exist_ok=True)
    tag = f"cartpole4d_{args.noise}"
    planes = ((2, 3), (0, 1))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, dims in zip(axes, planes, strict=True):
        plotting.plot_control_map(model, res.policy, ax=ax, dims=dims)
    fig.tight_layout()
    fig.savefig(out / f"{tag}_control_map.png", dpi=110)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, dims in zip(axes, planes, strict=True):
        plotting.plot_lyapunov_measure(model, res.mu, ax=ax, dims=dims)
    fig.tight_layout()
    fig.savefig(out / f"{tag}_lyapunov_measure.png", dpi=110)
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True)
    for k, ax in enumerate(axes.ravel()):
        plotting.plot_simulated_trajectories(sim, k, ax=ax, domain=system.domain, dt=system.dt,
                                             n=8, title="")
    fig.suptitle("8 closed-loop trajectories of the true system")
    fig.tight_layout()
    fig.savefig(out / f"{tag}_trajectories.png", dpi=110)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.2))
    plotting.plot_attraction_curve(sim, ax=axes[0], dt=system.dt, label="closed loop",
                                   title="initial states in the target set")
    pct = 100.0 * sim.attracted_by_box
    low = min(plotting.project(model.grid, pct, dims, "mean")[1].min() for dims in planes)
    for ax, dims in zip(axes[1:], planes, strict=True):
        plotting.plot_projection(model.grid, pct, dims, "mean", ax=ax,
                                 title=f"attracted after {sim.steps * system.dt:g} s",
                                 label="initial states attracted [%]",
                                 vmin=min(5.0 * (low // 5.0), 99.0), vmax=100.0)
    fig.tight_layout()
    fig.savefig(out / f"{tag}_attraction.png", dpi=110)
    plt.close("all")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grids", default="12,16,20,8x8x32x32,10x10x40x40,12x12x48x48",
                    help="grids: n (n^4) or n0xn1xn2xn3, comma separated")
    ap.add_argument("--main", default="10x10x40x40", help="the grid whose figures are drawn")
    ap.add_argument("--noise", choices=("damping", "erasure"), default="damping")
    ap.add_argument("--p", type=float, default=0.85, help="erasure: force received with p")
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--sim-samples", type=int, default=1)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--gamma", type=float, default=1.05)
    ap.add_argument("--target-radius", default="1.0,1.0,0.3,1.0")
    ap.add_argument("--quick", action="store_true", help="6^4 and 8^4, 50 steps")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--figures", default=None, help="folder of the PNGs (default --out)")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--figures-for", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None:
        print(json.dumps(child(_grid(args.child), args)), flush=True)
        return 0
    if args.quick:
        args.grids, args.main, args.steps = "6,8", "8", 50
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    figs = Path(args.figures) if args.figures else out
    main_name = _name(_grid(args.main))
    print(f"{machine()}; cart-pole 4-d, noise {args.noise}, {args.samples} samples per box, "
          f"gamma {args.gamma}, target radius {args.target_radius}, {args.steps} steps",
          flush=True)
    rows = []
    for text in [g for g in args.grids.split(",") if g]:
        shape = _grid(text)
        cmd = [sys.executable, __file__, "--child", "x".join(map(str, shape)),
               "--noise", args.noise, "--p", str(args.p), "--samples", str(args.samples),
               "--sim-samples", str(args.sim_samples), "--steps", str(args.steps),
               "--gamma", str(args.gamma), "--target-radius", args.target_radius,
               "--figures", str(figs), "--figures-for", main_name]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            print(f"{_name(shape)}: failed ({proc.returncode})\n{proc.stderr[-3000:]}",
                  flush=True)
            continue
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"{row['grid']:>14} N={row['N']:>7} substeps {row['substeps']} "
              f"nnz {row['nnz']:>9} | build {row['build_s']:6.1f} s, solve "
              f"{row['solve_s']:6.1f} s (certified {row['certified']}), simulation "
              f"{row.get('sim_s', float('nan')):6.1f} s | attracted 10/20/30 s: "
              f"{100 * row.get('attracted_10s', float('nan')):5.1f}% "
              f"{100 * row.get('attracted_20s', float('nan')):5.1f}% "
              f"{100 * row.get('attracted_30s', float('nan')):5.1f}% (end "
              f"{100 * row.get('attracted_end', float('nan')):5.1f}%), at origin "
              f"{100 * row.get('at_origin', float('nan')):5.1f}%, LQR from target "
              f"{100 * row.get('lqr_from_target', float('nan')):5.1f}% | peak "
              f"{row['peak_rss_MiB']:.0f} MiB | {machine().split('; ')[0].split(', ')[-1]}\n"
              f"{'':>15}solve: {row.get('solve_detail', '')}\n"
              f"{'':>15}bytes per nonzero at the peak of build / solve / simulation: "
              f"{row.get('build_B_per_nnz', float('nan')):.1f} / "
              f"{row.get('solve_B_per_nnz', float('nan')):.1f} / "
              f"{row.get('sim_B_per_nnz', float('nan')):.1f}", flush=True)
        if row["N"] >= TARGET["boxes"]:
            print(f"{'':>15}{verdict(row)}", flush=True)
    if rows:
        path = write_csv(rows, out / f"cartpole4d_{args.noise}.csv", FIELDS)
        print(f"wrote {path}" + (f" and figures of {main_name} in {figs}"
                                  if any(r["grid"] == main_name for r in rows) else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
