"""Certified optimum without an LP solver against cold HiGHS, on the paper's Case 1 model.

One run, on ``cart_pendulum(noise="damping", sigma=0.1)`` discretized at ``--boxes`` x
``--boxes`` (10 samples per box, seed 0), gamma = 1.1:

1. ``"pi"``: policy iteration, certified by lmcontrol's certificate, on a model whose
   restricted data is not cached yet (so its time includes building it), and ``"vi"`` for
   reference;
2. warm-started simplex: ``"highspy"`` with ``basis_from_policy=`` the policy of step 1, both
   forms (the iteration count shows how much work is left to confirm optimality);
3. cold HiGHS directly through highspy: interior point (``"highspy-ipm"``, with crossover) by
   default, or simplex / PDLP (``--cold``), forms and presolve settings as given, each with
   ``--time-limit`` seconds.

Every ratio is wall time of one ``lmc.solve`` call against the wall time of the certified
``"pi"`` call (both include lmcontrol's certificate of the answer); the target is at least
100 x against cold IPM.

Usage::

    python benchmarks/bench_certified.py                  # 70 x 70 boxes (the paper's grid)
    python benchmarks/bench_certified.py --quick          # 20 x 20 boxes
    python benchmarks/bench_certified.py --cold simplex,ipm --forms primal,dual --presolve on,off

Results go to ``benchmarks/results/bench_certified_<boxes>.csv`` (and are printed).
"""

from __future__ import annotations

import argparse
import math
import time

from common import RESULTS, machine, write_csv

import lmcontrol as lmc
from lmcontrol.mdp import certify_policy

FIELDS = ("run", "solver", "form", "presolve", "status", "native_status", "objective",
          "rel_error", "iterations", "compile_s", "solve_s", "total_s", "wall_s", "ratio_to_pi",
          "message")
TARGET = 100.0
COLD = {"simplex": "highspy", "ipm": "highspy-ipm", "pdlp": "highspy-pdlp"}


def timed(*args, **kwargs) -> tuple[lmc.Solution, float]:  # type: ignore[no-untyped-def]
    """``lmc.solve(*args, **kwargs)`` and its wall time."""
    t0 = time.perf_counter()
    sol = lmc.solve(*args, **kwargs)
    return sol, time.perf_counter() - t0


def row(run: str, sol: lmc.Solution, ref: float | None, presolve: str = "",
        wall: float = float("nan")) -> dict:
    rel = (abs(sol.objective - ref) / max(1.0, abs(ref))
           if ref is not None and math.isfinite(sol.objective) else float("nan"))
    return {"run": run, "solver": sol.solver, "form": sol.form, "presolve": presolve,
            "status": sol.status, "native_status": sol.native_status,
            "objective": sol.objective, "rel_error": rel, "iterations": sol.iterations,
            "compile_s": sol.times.get("compile", float("nan")),
            "solve_s": sol.times.get("solve", float("nan")),
            "total_s": sol.times.get("total", float("nan")), "wall_s": wall,
            "ratio_to_pi": float("nan"), "message": sol.message[:200]}


def show(r: dict) -> None:
    it = "" if r["iterations"] is None else str(r["iterations"])
    ratio = "" if not math.isfinite(r["ratio_to_pi"]) else f"{r['ratio_to_pi']:9.1f}x"
    print(f"{r['run']:14s} {r['solver']:12s} {r['form']:6s} {r['presolve']:4s} "
          f"{r['status']:18s} {r['objective']:18.10g} {r['rel_error']:9.1e} {it:>8s} "
          f"{r['solve_s']:9.3f} {r['wall_s']:9.3f} {ratio:>11s}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--boxes", type=int, default=70)
    ap.add_argument("--quick", action="store_true", help="20 x 20 boxes")
    ap.add_argument("--gamma", type=float, default=1.1)
    ap.add_argument("--samples", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time-limit", type=float, default=900.0,
                    help="seconds for each cold HiGHS run (default 900)")
    ap.add_argument("--cold", default="ipm",
                    help="cold HiGHS methods: simplex, ipm, pdlp (comma separated)")
    ap.add_argument("--presolve", default="on", help="presolve settings of the cold runs")
    ap.add_argument("--forms", default="primal")
    ap.add_argument("--warm", action="store_true",
                    help="also run the warm-started simplex from pi's policy")
    ap.add_argument("--model", default=None,
                    help="a saved TransferModel (.npz) to use instead of discretizing")
    args = ap.parse_args()
    boxes = 20 if args.quick else args.boxes
    forms = [f for f in args.forms.split(",") if f]
    cold_methods = [c for c in args.cold.split(",") if c]
    presolves = [p for p in args.presolve.split(",") if p]
    for c in cold_methods:
        if c not in COLD:
            ap.error(f"unknown cold method {c!r}; use {', '.join(COLD)}")

    print(f"{machine()}; lmcontrol {lmc.__version__}")
    t0 = time.perf_counter()
    if args.model:
        model = lmc.TransferModel.load(args.model)
    else:
        model = lmc.discretize(lmc.systems.cart_pendulum(noise="damping", sigma=0.1),
                               boxes=(boxes, boxes), samples_per_box=args.samples,
                               seed=args.seed, quiet=True)
    print(f"{model}  (built in {time.perf_counter() - t0:.1f} s), gamma = {args.gamma}")
    # load every backend and compiled kernel once (numba's on-disk cache, highspy's import) on
    # a small model, so that no timed run below pays a one-off start-up
    tiny = lmc.discretize(lmc.systems.cart_pendulum(noise="damping", sigma=0.1), boxes=(8, 8),
                          samples_per_box=2, quiet=True)
    for name in ("pi", "vi", *(COLD[c] for c in cold_methods)):
        lmc.solve(tiny, args.gamma, name)
    print(f"{'run':14s} {'solver':12s} {'form':6s} {'pre':4s} {'status':18s} "
          f"{'objective':>18s} {'rel err':>9s} {'iters':>8s} {'solve s':>9s} {'wall s':>9s} "
          f"{'cold / pi':>11s}")
    rows: list[dict] = []

    pi, wall = timed(model, args.gamma, "pi")
    ref = pi.objective
    r = row("certified pi", pi, ref, wall=wall)
    rows.append(r)
    show(r)
    again, wall2 = timed(model, args.gamma, "pi")  # restricted data cached now
    print(f"{'':14s} again (restricted data cached): {wall2:.3f} s, status {again.status}")
    t1 = time.perf_counter()
    cert = certify_policy(model, pi.policy, args.gamma)
    t_cert = time.perf_counter() - t1
    print(f"{'':14s} certify_policy(pi.policy): ok={cert.ok}, {t_cert:.3f} s "
          f"(dual infeasibility {cert.dual_infeasibility:.1e}, gap {cert.duality_gap:.1e})")
    vi, wall = timed(model, args.gamma, "vi")
    rows.append(row("vi", vi, ref, wall=wall))
    show(rows[-1])

    if args.warm:
        for form in forms:
            warm, wall = timed(model, args.gamma, "highspy", form, basis_from_policy=pi.policy)
            rows.append(row("warm simplex", warm, ref, warm.options.get("presolve", ""), wall))
            show(rows[-1])

    for method in cold_methods:
        for form in forms:
            for pres in presolves:
                sol, wall = timed(model, args.gamma, COLD[method], form, presolve=pres,
                                  time_limit=args.time_limit)
                r = row(f"cold {method}", sol, ref, pres, wall)
                r["ratio_to_pi"] = r["wall_s"] / rows[0]["wall_s"]
                rows.append(r)
                show(r)

    out = write_csv(rows, RESULTS / f"bench_certified_{boxes}.csv", FIELDS)

    pi_total = rows[0]["wall_s"]
    cold = [r for r in rows if r["run"].startswith("cold")]
    solved = [r for r in cold if r["status"] in ("optimal", "optimal_inaccurate")]
    print()
    print(f"certified policy iteration: {pi_total:.3f} s wall "
          f"(policy iteration {rows[0]['solve_s']:.3f} s, certificate "
          f"{pi.times.get('certify', float('nan')):.3f} s, {pi.iterations} improvements, "
          f"start {pi.info.get('start')} after {pi.info.get('vi_iterations')} value-iteration "
          f"sweeps), status {pi.status}")
    for r in rows:
        if r["run"] == "warm simplex":
            print(f"warm-started simplex ({r['form']}): {r['total_s']:.3f} s, "
                  f"{r['iterations']} iterations, rel. objective error {r['rel_error']:.1e}")
    if cold:
        fastest = min(cold, key=lambda r: r["wall_s"])
        for r in cold:
            print(f"cold {r['solver']:12s} {r['form']:6s} presolve {r['presolve']:3s}: "
                  f"{r['wall_s']:9.2f} s ({r['status']}) -> {r['ratio_to_pi']:8.1f} x the "
                  "certified optimum")
        verdict = "met" if fastest["ratio_to_pi"] >= TARGET else "NOT met"
        print(f"fastest cold HiGHS run: {fastest['solver']} {fastest['form']} presolve "
              f"{fastest['presolve']} {fastest['wall_s']:.2f} s = {fastest['ratio_to_pi']:.1f}"
              f" x slower than certified pi (target >= {TARGET:g} x: {verdict})")
        simplex = [r for r in cold if r["solver"] == "highspy"]
        if simplex:
            best = min(simplex, key=lambda r: r["wall_s"])
            print(f"fastest cold simplex: {best['form']} presolve {best['presolve']} "
                  f"{best['wall_s']:.2f} s = {best['ratio_to_pi']:.1f} x certified pi")
        if solved:
            worst = max(r["rel_error"] for r in solved)
            print(f"largest relative objective difference among solved cold runs: {worst:.1e}")
    print(f"saved {out}")


if __name__ == "__main__":
    main()
