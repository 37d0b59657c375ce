"""Compile time against solve time of the paper's LPs through cvxpy, per backend and form.

Two parts, on ``cart_pendulum`` discretized at ``--boxes`` x ``--boxes``:

1. canonicalization: for each form and each cvxpy ``canon_backend``, a fresh LP is built and
   compiled for HiGHS (``problem.get_problem_data``) twice: once from scratch and once after a
   change of the gamma parameter (the DPP re-compile a gamma sweep pays);
2. solving: ``lmc.solve`` with every installed cvxpy backend (``reuse=False``: a fresh LP each),
   reporting the compile / solve / total seconds, the status and the objective error against
   the best certified answer.

Usage::

    python benchmarks/bench_lp_compile.py             # 40 x 40 boxes
    python benchmarks/bench_lp_compile.py --quick     # 15 x 15 boxes
    python benchmarks/bench_lp_compile.py --boxes 30 --solvers highs,clarabel --time-limit 60

Results go to ``benchmarks/results/lp_compile_<boxes>.csv`` (and are printed).
"""

from __future__ import annotations

import argparse
import csv
import math
import time
import warnings
from pathlib import Path

import cvxpy as cp

import lmcontrol as lmc
from lmcontrol import lp
from lmcontrol.solvers.cvxpy.runner import CvxpyBackend

RESULTS = Path(__file__).resolve().parent / "results"
CVXPY_BACKENDS = ("highs", "clarabel", "osqp", "scs", "glop", "pdlp", "scipy")
FIELDS = ("part", "boxes", "form", "solver", "canon_backend", "build_s", "compile_s",
          "recompile_s", "solve_s", "total_s", "status", "native_status", "objective",
          "rel_error", "iterations", "multi_control_boxes", "cert_failures", "message")


def canon_rows(model: lmc.TransferModel, boxes: int, gamma: float, forms: list[str],
               backends: list[str]) -> list[dict]:
    rows = []
    # warm cvxpy's code paths once so the first timed backend is not charged for imports
    tiny = lmc.TransferModel.from_matrices([[[1.0, 0], [1, 0]]], [[0.0, 1]], [0])
    for builder in (lp.measure_lp, lp.value_lp):
        for cb in backends:
            builder(tiny, gamma).problem.get_problem_data(cp.HIGHS, canon_backend=cb)
    for form in forms:
        builder = lp.measure_lp if form == "primal" else lp.value_lp
        for cb in backends:
            t0 = time.perf_counter()
            obj = builder(model, gamma)
            build = time.perf_counter() - t0
            t0 = time.perf_counter()
            obj.problem.get_problem_data(cp.HIGHS, canon_backend=cb)
            compile1 = time.perf_counter() - t0
            obj.gamma.value = gamma * 0.99
            t0 = time.perf_counter()
            obj.problem.get_problem_data(cp.HIGHS, canon_backend=cb)
            compile2 = time.perf_counter() - t0
            rows.append({"part": "canon", "boxes": boxes, "form": form, "solver": "HIGHS",
                         "canon_backend": cb, "build_s": build, "compile_s": compile1,
                         "recompile_s": compile2})
            print(f"canon  {form:6s} {cb:6s} build {build:7.3f}s  compile {compile1:7.3f}s  "
                  f"re-compile {compile2:7.3f}s", flush=True)
    return rows


def solve_rows(model: lmc.TransferModel, boxes: int, gamma: float, forms: list[str],
               solvers: list[str], time_limit: float) -> list[dict]:
    rows = []
    for solver in solvers:
        for form in forms:
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sol = lmc.solve(model, gamma, solver, form, time_limit=time_limit, reuse=False)
            total = time.perf_counter() - t0
            rows.append({"part": "solve", "boxes": boxes, "form": form, "solver": solver,
                         "canon_backend": sol.options.get("canon_backend", ""),
                         "build_s": sol.info.get("build_time", math.nan),
                         "compile_s": sol.times.get("compile", math.nan),
                         "solve_s": sol.times.get("solve", math.nan), "total_s": total,
                         "status": sol.status, "native_status": sol.native_status,
                         "objective": sol.objective, "iterations": sol.iterations,
                         "multi_control_boxes": (sol.certificate.multi_control_boxes
                                                 if sol.certificate else ""),
                         "cert_failures": (" ".join(sol.certificate.failures)
                                           if sol.certificate else ""),
                         "message": sol.message[:200]})
            print(f"solve  {solver:9s} {form:6s} {sol.status:18s} compile "
                  f"{rows[-1]['compile_s']:7.3f}s  solve {rows[-1]['solve_s']:8.2f}s  total "
                  f"{total:8.2f}s  objective {sol.objective:.10g}  [{sol.native_status}]",
                  flush=True)
    best = [r["objective"] for r in rows if r["status"] == "optimal"]
    ref = min(best, key=lambda v: abs(v - sorted(best)[len(best) // 2])) if best else math.nan
    for r in rows:
        r["rel_error"] = abs(r["objective"] - ref) / abs(ref) if ref == ref else math.nan
    print(f"objective errors against the median certified optimum {ref:.12g}:")
    for r in rows:
        print(f"  {r['solver']:9s} {r['form']:6s} {r['status']:18s} {r['rel_error']:.1e}")
    return rows


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boxes", type=int, default=40, help="boxes per axis (default 40)")
    ap.add_argument("--quick", action="store_true", help="15 x 15 boxes, short time limit")
    ap.add_argument("--gamma", type=float, default=1.1)
    ap.add_argument("--solvers", default="", help="comma-separated (default: every installed "
                    "cvxpy backend)")
    ap.add_argument("--forms", default="primal,dual")
    ap.add_argument("--canon-backends", default="CPP,SCIPY,COO")
    ap.add_argument("--time-limit", type=float, default=120.0, help="seconds per solve")
    ap.add_argument("--skip-solve", action="store_true", help="only the compile part")
    args = ap.parse_args(argv)
    boxes = 15 if args.quick else args.boxes
    time_limit = min(args.time_limit, 30.0) if args.quick else args.time_limit
    forms = [f for f in args.forms.split(",") if f]
    installed = lmc.available_solvers()
    if args.solvers:
        solvers = [s for s in args.solvers.split(",") if s]
    else:
        solvers = [s for s in CVXPY_BACKENDS if s in installed]
    for s in solvers:
        if not isinstance(lmc.solvers.get_backend(s), CvxpyBackend):
            raise SystemExit(f"{s!r} is not a cvxpy backend; this benchmark times cvxpy")

    t0 = time.perf_counter()
    model = lmc.discretize(lmc.systems.cart_pendulum(), boxes=(boxes, boxes), quiet=True)
    print(f"{model} discretized in {time.perf_counter() - t0:.1f}s; cvxpy {cp.__version__}",
          flush=True)
    rows = canon_rows(model, boxes, args.gamma, forms, args.canon_backends.split(","))
    if not args.skip_solve:
        rows += solve_rows(model, boxes, args.gamma, forms, solvers, time_limit)
    RESULTS.mkdir(parents=True, exist_ok=True)
    out = RESULTS / f"lp_compile_{boxes}.csv"
    with out.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in FIELDS})
    print(f"wrote {out}")
    return out


if __name__ == "__main__":
    main()
