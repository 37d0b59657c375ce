"""Every solver backend, and the peers a user would pick instead, on the paper's three models.

Usage::

    python benchmarks/bench_solvers.py --quick          # seconds: a smoke run
    python benchmarks/bench_solvers.py                  # the full run (about an hour here)
    python benchmarks/bench_solvers.py --grids 20,30 --gammas 1.05 --cases case1

For each case (the paper's Case 1 and Case 2 at erasure 0.15 and 0.5) and grid size (the LP
backends on 20^2 to 40^2, the DP backends also on 50^2 to 200^2), at the default gamma 1.05,
and on Case 1 also at gamma 1.0, 1.1 and ``near`` = 0.999 gamma_max.lower (the LP backends up
to 30 x 30 there), every available backend runs both LP forms (the DP backends once: they
answer both) with a time limit of 60 s, and the row records: lmcontrol's status
(certified), the objective error against the certified optimum of ``"pi"``, the certificate's
duality gap, residuals and one-control-per-box violations, compile and solve time, and the
peak resident memory the solve added (sampled every 5 ms). A run that fails or hits its limit
is a row like any other, never dropped.

Peers, side by side on the same data:

* ``scipy-linprog``: ``scipy.optimize.linprog(method="highs")`` called directly on the dual LP
  (what a user without lmcontrol would write), certified by lmcontrol afterwards;
* ``mdpsolver`` (pip ``mdpsolver``, C++ parallel modified policy iteration; optional extra
  ``bench``): it accepts only a discount below one, so it runs at gamma 0.99 and 0.999 with the
  target as an absorbing zero-cost state, against ``"pi"`` at the same gamma; at gamma >= 1
  its refusal is recorded.

The summary prints, per backend and form, the shifted geometric mean of solve time (shift 10 s,
failures counted at the time limit, as the public LP benchmarks do), the failure count and the
fitted slope of log(solve time) against log(number of boxes). CSV files and a log-log PNG go to
``--out`` (default ``benchmarks/results/solvers``).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from common import RESULTS as ALL_RESULTS
from common import machine, write_csv

import lmcontrol as lmc
from lmcontrol.apps.paper import PAPER_CASES

RESULTS = ALL_RESULTS / "solvers"
SHIFT = 10.0  # seconds, the shift of the shifted geometric mean
DP = ("pi", "vi")
FIELDS = ["case", "boxes", "n_boxes", "gamma", "gamma_label", "solver", "form", "status",
          "rel_objective_error", "duality_gap", "primal_residual", "dual_infeasibility",
          "multi_control_boxes", "compile_s", "solve_s", "total_s", "peak_MiB", "iterations",
          "message"]


# ----------------------------------------------------------------------------- measuring
class PeakRSS:
    """Peak resident memory while the block runs, above the level at its start (MiB)."""

    def __init__(self, every: float = 0.005) -> None:
        self.every = every
        self.peak = 0.0
        self._stop = threading.Event()

    @staticmethod
    def _rss() -> float:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

    def _watch(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, self._rss() - self.base)
            time.sleep(self.every)

    def __enter__(self) -> PeakRSS:
        self.base = self._rss()
        self._thread = threading.Thread(target=self._watch, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self._rss() - self.base)


def measured(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    """``(result, wall seconds, peak MiB)`` of ``fn()``."""
    with PeakRSS() as mem:
        t0 = time.perf_counter()
        out = fn()
        wall = time.perf_counter() - t0
    return out, wall, mem.peak


def row_of(sol: lmc.Solution, ref: float | None, peak: float, **keys: Any) -> dict[str, Any]:
    c = sol.certificate
    err = (abs(sol.objective - ref) / max(1.0, abs(ref))
           if ref is not None and np.isfinite(sol.objective) else float("nan"))
    return {**keys, "solver": sol.solver, "form": sol.form, "status": str(sol.status),
            "rel_objective_error": err,
            "duality_gap": c.duality_gap if c else float("nan"),
            "primal_residual": c.primal_residual if c else float("nan"),
            "dual_infeasibility": c.dual_infeasibility if c else float("nan"),
            "multi_control_boxes": c.multi_control_boxes if c else "",
            "compile_s": sol.times.get("compile", float("nan")),
            "solve_s": sol.times.get("solve", float("nan")),
            "total_s": sol.times.get("total", float("nan")), "peak_MiB": peak,
            "iterations": sol.iterations if sol.iterations is not None else "",
            "message": sol.message[:200].replace("\n", " ")}


# ----------------------------------------------------------------------------- peers
def linprog_peer(model: lmc.TransferModel, g: float, time_limit: float,
                 ref: float | None, **keys: Any) -> dict[str, Any]:
    """The dual LP written for scipy.optimize.linprog directly, then certified by lmcontrol."""
    import scipy.sparse as sp
    from scipy.optimize import linprog

    mdp = lmc.mdp.restrict(model)
    n, M = mdp.n, mdp.M

    def run() -> Any:
        A = sp.vstack([sp.identity(n, format="csr") - g * Pa for Pa in mdp.P1], "csr")
        return linprog(-mdp.m1, A_ub=A, b_ub=mdp.G1.ravel(), bounds=(None, None),
                       method="highs", options={"time_limit": time_limit})

    res, wall, peak = measured(run)
    out = {**keys, "solver": "scipy-linprog", "form": "dual", "solve_s": wall,
           "compile_s": 0.0, "total_s": wall, "peak_MiB": peak,
           "iterations": getattr(res, "nit", ""), "message": str(res.message)[:200]}
    if res.status == 0 and getattr(res, "ineqlin", None) is not None:
        V = np.asarray(res.x)
        theta = -np.asarray(res.ineqlin.marginals).reshape(M, n)
        cert = lmc.mdp.certify(mdp, g, V, theta)
        obj = float(mdp.m1 @ V)
        out.update(status="optimal" if cert.ok else "error (certificate)",
                   rel_objective_error=abs(obj - ref) / max(1.0, abs(ref)) if ref else "",
                   duality_gap=cert.duality_gap, primal_residual=cert.primal_residual,
                   dual_infeasibility=cert.dual_infeasibility,
                   multi_control_boxes=cert.multi_control_boxes)
    else:
        out["status"] = {1: "time_limit", 2: "infeasible", 3: "unbounded"}.get(res.status,
                                                                               "error")
    return out


def mdpsolver_rows(model: lmc.TransferModel, gammas: list[float], time_limit: float,
                   **keys: Any) -> list[dict[str, Any]]:
    """mdpsolver (discounted MDP, discount < 1 only) against "pi" at the same gamma."""
    try:
        import mdpsolver
    except ImportError:
        return [{**keys, "solver": "mdpsolver", "status": "not installed",
                 "message": "pip install 'lmcontrol[bench]' (mdpsolver)"}]
    mdp = lmc.mdp.restrict(model)
    n, M = mdp.n, mdp.M
    # states 0..n-1 are the non-target boxes, state n the target (absorbing, cost 0)
    probs: list[list[list[float]]] = []
    cols: list[list[list[int]]] = []
    deficit = mdp.row_deficit
    for j in range(n):
        rp, rc = [], []
        for a in range(M):
            A = mdp.P1[a]
            lo, hi = A.indptr[j], A.indptr[j + 1]
            p = A.data[lo:hi].tolist()
            c = A.indices[lo:hi].tolist()
            if deficit[a, j] > 0:
                p.append(float(deficit[a, j]))
                c.append(n)
            rp.append(p)
            rc.append(c)
        probs.append(rp)
        cols.append(rc)
    probs.append([[1.0]] * M)
    cols.append([[n]] * M)
    rewards = [(-mdp.G1[:, j]).tolist() for j in range(n)] + [[0.0] * M]
    rows = []
    for g in gammas:
        label = dict(keys, gamma=g, gamma_label=f"{g:g}")
        ref_sol = lmc.solve(model, g, "pi")
        ref = ref_sol.objective if ref_sol.ok else None
        rows.append(row_of(ref_sol, ref, 0.0, **label))
        if g >= 1:  # asked, so that its own refusal is what the row records
            try:
                mdpsolver.model().mdp(discount=g, rewards=rewards, tranMatProbs=probs,
                                      tranMatColumns=cols)
                status, message = "accepted (not solved here)", ""
            except (Exception, SystemExit) as e:  # it raises SystemExit on a bad discount
                status, message = "refused", f"{type(e).__name__}: {e}"
            rows.append({**label, "solver": "mdpsolver", "form": "dual", "status": status,
                         "message": message})
            continue

        def run(g: float = g) -> Any:
            m = mdpsolver.model()
            m.mdp(discount=g, rewards=rewards, tranMatProbs=probs, tranMatColumns=cols)
            m.solve(algorithm="mpi", tolerance=1e-9, verbose=False)
            return m

        m, wall, peak = measured(run)
        V = -np.asarray(m.getValueVector(), dtype=float)[:n]
        obj = float(mdp.m1 @ V)
        u = np.asarray(m.getPolicy(), dtype=np.int64)[:n]
        cert = lmc.certify_policy(model, model.expand(u, fill=-1), g)
        rows.append({**label, "solver": "mdpsolver", "form": "dual",
                     "status": "optimal" if cert.ok else "policy not optimal",
                     "rel_objective_error": abs(obj - ref) / max(1.0, abs(ref)) if ref else "",
                     "solve_s": wall, "compile_s": 0.0, "total_s": wall, "peak_MiB": peak,
                     "duality_gap": "", "primal_residual": "", "dual_infeasibility":
                     cert.dual_infeasibility, "multi_control_boxes": 0,
                     "message": "tolerance 1e-9; its policy certified by lmcontrol"})
    return rows


# ----------------------------------------------------------------------------- the sweep
def cases(names: list[str]) -> list[Any]:
    by = {"case1": PAPER_CASES[0], "erasure0.15": PAPER_CASES[1], "erasure0.5": PAPER_CASES[2]}
    return [by[k] for k in names]


def sweep(args: argparse.Namespace) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    available = lmc.available_solvers()
    solvers = [s for s in (args.solvers or available) if s in available]
    for case in cases(args.cases):
        system = lmc.systems.cart_pendulum(noise=case.noise, sigma=case.sigma, p=case.p)
        grids = sorted(set(args.grids) | set(args.dp_grids))
        for nb in grids:
            model = lmc.discretize(system, boxes=(nb, nb), samples_per_box=args.samples,
                                   seed=0, quiet=True)
            gm = lmc.gamma_max(model)
            sweep_here = case.case.split("_")[0] in args.sweep_cases or any(
                case.case.endswith(c) for c in args.sweep_cases)
            labels = list(args.gammas) + [g for g in args.gamma_sweep if g not in args.gammas
                                          and sweep_here]
            for glabel in labels:
                in_sweep = glabel not in args.gammas
                g = 0.999 * gm.lower if glabel == "near" else float(glabel)
                keys = {"case": case.case, "boxes": f"{nb}x{nb}", "n_boxes": nb * nb,
                        "gamma": g, "gamma_label": glabel}
                ref_sol = lmc.solve(model, g, "pi")
                ref = ref_sol.objective if ref_sol.ok else None
                for s in solvers:
                    if s not in DP and (nb not in args.grids
                                        or (in_sweep and nb > args.sweep_max_grid)):
                        continue  # the LP backends stop at the LP grids (and sweep grids)
                    forms = ("primal",) if s in DP else ("primal", "dual")
                    for form in forms:
                        with warnings.catch_warnings(), PeakRSS() as mem:
                            warnings.simplefilter("ignore")
                            sol = lmc.solve(model, g, s, form, time_limit=args.time_limit)
                        peak = mem.peak
                        r = row_of(sol, ref, peak, **keys)
                        if s in DP:
                            r["form"] = "both"
                        rows.append(r)
                        print(f"{case.case:24s} {nb:4d}^2 gamma {g:<8.5g} {s:13s} "
                              f"{r['form']:6s} {r['status']:22s} solve {r['solve_s']:8.3f}s "
                              f"err {r['rel_objective_error']:.1e}", flush=True)
                if args.peers and nb in args.grids and not (in_sweep
                                                             and nb > args.sweep_max_grid):
                    r = linprog_peer(model, g, args.time_limit, ref, **keys)
                    rows.append(r)
                    print(f"{case.case:24s} {nb:4d}^2 gamma {g:<8.5g} scipy-linprog dual   "
                          f"{r['status']:22s} solve {r['solve_s']:8.3f}s", flush=True)
            if args.peers and nb in args.mdpsolver_grids:
                for r in mdpsolver_rows(model, args.discounts, args.time_limit,
                                        case=case.case, boxes=f"{nb}x{nb}", n_boxes=nb * nb):
                    rows.append(r)
                    print(f"{case.case:24s} {nb:4d}^2 gamma {r.get('gamma', '')!s:8s} "
                          f"{r['solver']:13s} {r['status']:22s} "
                          f"solve {float(r.get('solve_s', float('nan'))):8.3f}s", flush=True)
            write_csv(rows, Path(args.out) / "runs.csv", FIELDS)  # so far: a cut run keeps it
    return rows


# ----------------------------------------------------------------------------- summary
def _num(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def summarize(rows: list[dict[str, Any]], time_limit: float) -> list[dict[str, Any]]:
    """Shifted geometric mean of solve time, failures and log-log slope per solver and form."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        if r.get("gamma_label") in ("0.99", "0.999") and r["solver"] not in ("mdpsolver",):
            continue  # the discount study is reported on its own
        groups.setdefault((r["solver"], r.get("form", "")), []).append(r)
    out = []
    for (solver, form), rs in sorted(groups.items()):
        times = []
        fails = 0
        for r in rs:
            ok = r["status"] == "optimal"
            t = _num(r.get("solve_s"))
            if not ok:
                fails += 1
                t = max(t if np.isfinite(t) else 0.0, time_limit)
            times.append(t)
        sgm = math.exp(float(np.mean(np.log(np.asarray(times) + SHIFT)))) - SHIFT
        pts = [(r["n_boxes"], _num(r.get("solve_s"))) for r in rs
               if r["status"] == "optimal" and _num(r.get("solve_s")) > 0]
        slope = float("nan")
        if len({p[0] for p in pts}) >= 2:
            x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
            slope = float(np.polyfit(x, y, 1)[0])
        out.append({"solver": solver, "form": form, "runs": len(rs), "failures": fails,
                    "sgm_solve_s": sgm, "loglog_slope": slope})
    return out


def plot(rows: list[dict[str, Any]], summary: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5))
    slopes = {(s["solver"], s["form"]): s["loglog_slope"] for s in summary}
    keys = sorted({(r["solver"], r.get("form", "")) for r in rows})
    colours = plt.get_cmap("tab20")(np.linspace(0, 1, max(len(keys), 2)))
    styles = {"primal": "-", "dual": "--", "both": "-"}
    for k, (solver, form) in enumerate(keys):
        pts = sorted((r["n_boxes"], _num(r.get("solve_s"))) for r in rows
                     if r["solver"] == solver and r.get("form", "") == form
                     and r["status"] == "optimal" and r.get("gamma_label") not in
                     ("0.99", "0.999") and _num(r.get("solve_s")) > 0)
        if not pts:
            continue
        by_n: dict[int, list[float]] = {}
        for nb, t in pts:
            by_n.setdefault(nb, []).append(t)
        xs = sorted(by_n)
        ys = [float(np.median(by_n[x])) for x in xs]
        slope = slopes.get((solver, form), float("nan"))
        ax.loglog(xs, ys, marker="os^vD"[k % 5], ls=styles.get(form, "-"), ms=4,
                  color=colours[k], lw=2.5 if solver in DP else 1.2,
                  label=f"{solver} {form} (slope {slope:.2f})")
    ax.set_xlabel("number of boxes N")
    ax.set_ylabel("solve time [s] (median over cases and gammas; certified runs)")
    ax.set_title("Solve time against grid size")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a smoke run of seconds")
    ap.add_argument("--cases", default="case1,erasure0.15,erasure0.5",
                    help="comma-separated: case1, erasure0.15, erasure0.5")
    ap.add_argument("--grids", default="20,30,40", help="boxes per side, LP backends")
    ap.add_argument("--dp-grids", default="50,70,100,150,200",
                    help="extra boxes per side for the DP backends only")
    ap.add_argument("--gammas", default="1.05",
                    help="comma-separated gammas run on every case and grid; 'near' is "
                         "0.999 * gamma_max.lower")
    ap.add_argument("--gamma-sweep", default="1.0,1.1,near",
                    help="further gammas, run on the --sweep-cases only")
    ap.add_argument("--sweep-cases", default="case1",
                    help="cases that get the --gamma-sweep (comma-separated)")
    ap.add_argument("--sweep-max-grid", type=int, default=30,
                    help="largest LP grid of the gamma sweep (the DP backends run on all)")
    ap.add_argument("--discounts", default="0.99,0.999,1.05",
                    help="gammas for the mdpsolver study (it refuses gamma >= 1: recorded)")
    ap.add_argument("--mdpsolver-grids", default="70", help="boxes per side for mdpsolver")
    ap.add_argument("--samples", type=int, default=10, help="sample points per box")
    ap.add_argument("--time-limit", type=float, default=60.0, help="seconds per run")
    ap.add_argument("--solvers", default=None, help="comma-separated backends (default all)")
    ap.add_argument("--no-peers", dest="peers", action="store_false",
                    help="skip scipy-linprog and mdpsolver")
    ap.add_argument("--out", default=str(RESULTS), help="output folder")
    args = ap.parse_args(argv)
    if args.quick:
        args.cases, args.grids, args.dp_grids = "case1", "10,14", "20"
        args.gammas, args.discounts, args.mdpsolver_grids = "1.05", "0.99", "10"
        args.gamma_sweep, args.sweep_max_grid = "near", 14
        args.samples, args.time_limit = 3, 20.0
        args.solvers = args.solvers or "pi,vi,highs,highspy,highspy-ipm,clarabel,scipy"
    args.cases = args.cases.split(",")
    args.grids = [int(v) for v in args.grids.split(",") if v]
    args.dp_grids = [int(v) for v in args.dp_grids.split(",") if v]
    args.gammas = args.gammas.split(",")
    args.gamma_sweep = [g for g in args.gamma_sweep.split(",") if g]
    args.sweep_cases = [c for c in args.sweep_cases.split(",") if c]
    args.discounts = [float(v) for v in args.discounts.split(",") if v]
    args.mdpsolver_grids = [int(v) for v in args.mdpsolver_grids.split(",") if v]
    args.solvers = args.solvers.split(",") if args.solvers else None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"lmcontrol {lmc.__version__}, Python {platform.python_version()}; {machine()}; "
          f"time limit {args.time_limit:g} s", flush=True)
    t0 = time.perf_counter()
    rows = sweep(args)
    summary = summarize(rows, args.time_limit)
    write_csv(rows, out / "runs.csv", FIELDS)
    write_csv(summary, out / "summary.csv",
              ["solver", "form", "runs", "failures", "sgm_solve_s", "loglog_slope"])
    plot(rows, summary, out / "solve_time_vs_boxes.png")
    print(f"\n{'solver':14s}{'form':8s}{'runs':>6s}{'fail':>6s}{'sgm solve [s]':>15s}"
          f"{'slope':>8s}")
    for s in summary:
        print(f"{s['solver']:14s}{s['form']:8s}{s['runs']:6d}{s['failures']:6d}"
              f"{s['sgm_solve_s']:15.3f}{s['loglog_slope']:8.2f}")
    print(f"\n{len(rows)} runs in {time.perf_counter() - t0:.0f} s; wrote {out}/runs.csv, "
          f"summary.csv, solve_time_vs_boxes.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
