"""Time and peak memory of every stage against the number of boxes, with log-log slopes.

For each grid size (the paper's pendulum, Case 1 by default: 17 controls, 10 noise values,
``--samples`` points per box, seed 0) one fresh process runs the stages

* ``build``: :func:`lmcontrol.discretize` (compiled engine when numba is installed);
* ``restrict``: :func:`lmcontrol.mdp.restrict`, the restricted stacked matrix the solve reads;
* ``solve``: :func:`lmcontrol.solve` with certified policy iteration (``"pi"``) at gamma 1.05
  and the verified bound (its default); its ``solve`` time is policy iteration, ``certify`` the
  registry's certificate (which reuses the solve's evaluation);
* ``certificate``: :func:`lmcontrol.mdp.certify_policy` of the policy from scratch with the
  verified bound (``bound=True``; restricted data already built, a fresh evaluation and every
  check): what an independent check costs;
* ``simulation``: :func:`lmcontrol.simulate` of the policy, ``--sim-samples`` states per box,
  100 steps;

and records each stage's wall time and peak resident memory (the kernel's high-water mark,
reset before each stage through ``/proc/self/clear_refs``; without it, the process's peak so
far), and the memory per nonzero of the model: ``B/nnz`` is the stage's peak RSS less the
process's RSS before the build, over the model's nonzeros (the memory model of
``docs/beyond.rst``). Each size also prints the memory guard's predictions against the
measured peaks (the build's :func:`~lmcontrol.model.budget.project_build` of the whole grid
against the build's peak above the start, :func:`~lmcontrol.model.budget.estimate_solve`
against the highest of restrict, solve and certificate above the model) and, for 1000 x 1000,
issue 21's target (built, solved and certified in < 10 min and < 12 GiB) as met or missed.
The results are printed, saved as CSV, and plotted (log-log, one line per stage against the
number of boxes N, with the fitted slope ``d log t / d log N`` over the sizes from 10^4 boxes
on, or all sizes when fewer).

Usage::

    python benchmarks/bench_scale.py                        # 50^2 .. 300^2
    python benchmarks/bench_scale.py --sizes 50,100,200,300,500 --substeps auto
    python benchmarks/bench_scale.py --quick                # 20^2 .. 40^2 (CI)

Results: ``<out>/bench_scale.csv`` and ``<out>/bench_scale.png`` (default
``benchmarks/results``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from common import RESULTS, machine, peak_rss_mib, reset_peak_rss, rss_mib, write_csv

STAGES = ("build", "restrict", "solve", "certificate", "simulation")
FIELDS = ("boxes", "N", "stage", "seconds", "peak_rss_MiB", "bytes_per_nnz", "predicted_MiB",
          "detail")
#: Issue 21's target for the pendulum: 1000 x 1000 built, solved and certified within these.
TARGET = {"boxes": 1000, "seconds": 600.0, "peak_GiB": 12.0}
#: The memory guard's predictions must lie within this share of the measured peaks.
GUARD_TOL = 0.25


def child(n: int, args: argparse.Namespace) -> list[dict]:
    """Run the stages for an n x n grid in this process; return one row per stage."""
    import numpy as np

    import lmcontrol as lmc
    from lmcontrol.mdp import certify_policy, restrict
    from lmcontrol.model import budget
    from lmcontrol.model.ulam import CHUNK_SAMPLES

    kw = {"noise": "damping", "sigma": 0.1} if args.case == "damping" else {
        "noise": "erasure", "p": 0.85}
    system = lmc.systems.cart_pendulum(**kw)
    substeps: int | str | None = None
    if args.substeps not in (None, "", "default"):
        substeps = args.substeps if args.substeps == "auto" else int(args.substeps)
    # compile (or load from numba's cache) on a tiny grid first, so no stage times a compile
    tiny = lmc.discretize(system, boxes=(6, 6), samples_per_box=2, quiet=True)
    lmc.solve(tiny, gamma=args.gamma, solver="pi")
    lmc.simulate(system, tiny, np.zeros(tiny.n_boxes, dtype=np.int64), samples_per_box=1,
                 steps=1, quiet=True)
    rows = []
    start = rss_mib()
    nnz = [1]

    def stage(name: str, fn, detail) -> object:  # type: ignore[no-untyped-def]
        reset_peak_rss()
        t0 = time.perf_counter()
        out = fn()
        peak = peak_rss_mib()
        rows.append({"boxes": f"{n}x{n}", "N": n * n, "stage": name,
                     "seconds": time.perf_counter() - t0, "peak_rss_MiB": peak,
                     "bytes_per_nnz": (peak - start) * 2**20 / nnz[0], "detail": detail(out)})
        return out

    model = stage("build", lambda: lmc.discretize(system, boxes=(n, n),
                                                  samples_per_box=args.samples, seed=0,
                                                  quiet=True, substeps=substeps),
                  lambda m: f"nnz {sum(P.nnz for P in m.P)}, substeps {m.params.get('substeps')}"
                  f", engine {m.params.get('engine')}")
    nnz[0] = sum(P.nnz for P in model.P)
    rows[0]["bytes_per_nnz"] = (rows[0]["peak_rss_MiB"] - start) * 2**20 / nnz[0]
    est = budget.estimate_build(n * n, args.samples, 2, system.n_controls,
                                system.noise.n_values, system.noise.dim,
                                chunk_samples=CHUNK_SAMPLES)
    rows[0]["predicted_MiB"] = budget.project_build(est, n * n, nnz[0]).peak_bytes / 2**20
    after_build = rss_mib()
    mdp = stage("restrict", lambda: restrict(model), lambda r: f"{r!r}")
    sol = stage("solve", lambda: lmc.solve(model, gamma=args.gamma, solver="pi"),
                lambda s: f"{s.status}, pi {s.times['solve']:.3f} s + registry certificate "
                f"{s.times['certify']:.3f} s, {s.iterations} improvements, start "
                f"{s.info.get('start')} ({s.info.get('vi_iterations')} VI sweeps)")
    stage("certificate", lambda: certify_policy(model, sol.policy, args.gamma, bound=True),
          lambda c: f"ok={c.ok}, rho <= {c.spectral_radius_bound:.4f}, verified "
          f"{getattr(c.bound, 'verified', None)}")
    solve_need = budget.estimate_solve(nnz[0], mdp.M * mdp.n, mdp.n, mdp.M) / 2**20
    for r in rows[1:]:
        r["predicted_MiB"] = solve_need + after_build
    if args.sim_samples > 0:
        stage("simulation", lambda: lmc.simulate(system, model, sol.policy,
                                                 samples_per_box=args.sim_samples, steps=100,
                                                 seed=1, quiet=True),
              lambda r: f"{r.n_states} states x 100 steps, attracted "
              f"{100 * r.attracted_fraction:.2f}%")
    for r in rows:
        r["start_MiB"], r["after_build_MiB"] = start, after_build
    return rows


def verdicts(got: list[dict]) -> list[str]:
    """The memory guard's predictions against the measured peaks, and the 1000^2 target."""
    by = {r["stage"]: r for r in got}
    start, after = got[0]["start_MiB"], got[0]["after_build_MiB"]
    build = by["build"]["peak_rss_MiB"] - start
    pred_b = by["build"]["predicted_MiB"]
    solve = max(by[s]["peak_rss_MiB"] for s in ("restrict", "solve", "certificate")) - after
    pred_s = by["solve"]["predicted_MiB"] - after
    out = []
    for what, pred, meas in (("build", pred_b, build), ("solve", pred_s, solve)):
        ok = abs(pred - meas) <= GUARD_TOL * meas
        out.append(f"guard {what}: predicted {pred:.0f} MiB, measured {meas:.0f} MiB above "
                   f"{'the start' if what == 'build' else 'the model'} "
                   f"({100 * (pred / meas - 1):+.0f} %): {'met' if ok else 'missed'} "
                   f"(within {GUARD_TOL:.0%})")
    if got[0]["boxes"] == f"{TARGET['boxes']}x{TARGET['boxes']}":
        secs = sum(by[s]["seconds"] for s in ("build", "restrict", "solve", "certificate"))
        peak = max(by[s]["peak_rss_MiB"] for s in ("build", "restrict", "solve",
                                                   "certificate")) / 1024
        ok = secs < TARGET["seconds"] and peak < TARGET["peak_GiB"]
        out.append(f"target {TARGET['boxes']}^2 built, solved with 'pi' and certified in "
                   f"< {TARGET['seconds'] / 60:.0f} min and < {TARGET['peak_GiB']:.0f} GiB: "
                   f"{secs:.0f} s, {peak:.2f} GiB peak RSS: {'met' if ok else 'missed'}")
    return out


def fit_slopes(rows: list[dict]) -> dict[str, float]:
    import numpy as np

    out = {}
    for st in STAGES:
        pts = sorted((r["N"], r["seconds"]) for r in rows if r["stage"] == st)
        big = [p for p in pts if p[0] >= 10_000]
        use = big if len(big) >= 2 else pts
        if len(use) >= 2:
            x, y = np.log([p[0] for p in use]), np.log([max(p[1], 1e-6) for p in use])
            out[st] = float(np.polyfit(x, y, 1)[0])
    return out


def plot(rows: list[dict], slopes: dict[str, float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for st in STAGES:
        pts = sorted((r["N"], r["seconds"], r["peak_rss_MiB"]) for r in rows
                     if r["stage"] == st)
        if not pts:
            continue
        N = [p[0] for p in pts]
        label = f"{st} (slope {slopes[st]:.2f})" if st in slopes else st
        ax.loglog(N, [p[1] for p in pts], "o-", label=label)
        ax2.loglog(N, [p[2] for p in pts], "o-", label=st)
    ax.set_xlabel("boxes N")
    ax.set_ylabel("seconds")
    ax.set_title("time per stage")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax2.set_xlabel("boxes N")
    ax2.set_ylabel("peak RSS [MiB]")
    ax2.set_title("peak memory per stage")
    ax2.grid(True, which="both", alpha=0.3)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="50,70,100,150,200,300",
                    help="boxes per dimension, comma separated")
    ap.add_argument("--samples", type=int, default=10)
    ap.add_argument("--substeps", default=None, help="RK4 substeps: default (the system's "
                    "10), an integer, or auto")
    ap.add_argument("--sim-samples", type=int, default=2,
                    help="initial states per box of the simulation stage (0: skip it)")
    ap.add_argument("--gamma", type=float, default=1.05)
    ap.add_argument("--case", choices=("damping", "erasure"), default="damping")
    ap.add_argument("--quick", action="store_true", help="20, 30, 40 boxes per dimension")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None:
        print(json.dumps(child(args.child, args)), flush=True)
        return 0
    sizes = [20, 30, 40] if args.quick else [int(s) for s in args.sizes.split(",") if s]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"{machine()}; case {args.case}, {args.samples} samples "
          f"per box, substeps {args.substeps or 'default'}, gamma {args.gamma}", flush=True)
    rows: list[dict] = []
    for n in sizes:
        cmd = [sys.executable, __file__, "--child", str(n), "--samples", str(args.samples),
               "--sim-samples", str(args.sim_samples), "--gamma", str(args.gamma),
               "--case", args.case]
        if args.substeps:
            cmd += ["--substeps", str(args.substeps)]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            print(f"{n}x{n}: failed ({proc.returncode})\n{proc.stderr[-2000:]}", flush=True)
            continue
        got = json.loads(proc.stdout.strip().splitlines()[-1])
        rows += got
        total = sum(r["seconds"] for r in got if r["stage"] in ("build", "restrict", "solve",
                                                                  "certificate"))
        peak = max(r["peak_rss_MiB"] for r in got)
        print(f"{n}x{n} ({n * n} boxes, {time.perf_counter() - t0:.0f} s with start-up; "
              f"load {os.getloadavg()[0]:.2f}): build + restrict + solve + certificate "
              f"{total:.1f} s, peak RSS {peak:.0f} MiB", flush=True)
        for r in got:
            print(f"   {r['stage']:>11}: {r['seconds']:8.2f} s  {r['peak_rss_MiB']:7.0f} MiB  "
                  f"{r['bytes_per_nnz']:5.1f} B/nnz  {r['detail']}", flush=True)
        for line in verdicts(got):
            print(f"   {line}", flush=True)
    slopes = fit_slopes(rows)
    print("log-log slopes (d log t / d log N): "
          + ", ".join(f"{k} {v:.2f}" for k, v in slopes.items()))
    name = "bench_scale_quick" if args.quick else "bench_scale"
    write_csv(rows, out / f"{name}.csv", FIELDS)
    try:
        plot(rows, slopes, out / f"{name}.png")
        print(f"saved {out / (name + '.csv')} and {out / (name + '.png')}")
    except ImportError:
        print(f"saved {out / (name + '.csv')} (no matplotlib: no plot)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
