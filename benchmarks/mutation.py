"""Mutation testing of the kernel: does the test suite catch small plausible bugs?

A small AST mutator (no dependency beyond the standard library): for each target module it
makes every single-site mutant of these kinds, one at a time,

* comparisons: ``<`` <-> ``<=``, ``>`` <-> ``>=``, ``==`` <-> ``!=``, ``<`` <-> ``>``;
* arithmetic: ``+`` <-> ``-``, ``*`` <-> ``/``; ``and`` <-> ``or``; ``not x`` -> ``x``;
* numpy reductions: ``np.all`` <-> ``np.any``, ``np.min`` <-> ``np.max``, ``np.argmin`` <->
  ``np.argmax``, ``np.minimum`` <-> ``np.maximum``;
* constants: ``True`` <-> ``False``, an integer ``k`` -> ``k + 1``, a float ``x`` -> ``2 x``
  (``0.0`` -> ``1.0``),

writes it into a scratch copy of the repository (the working tree is never touched; one copy per
``--jobs``) and runs the module's tests there (``KILLERS`` first, then the module's selection
in ``TARGETS``; ``nice -n 10 pytest -x``, with a time limit of
``--timeout-factor`` times the unmutated run plus 30 s). A mutant is *killed* when the tests
fail or time out, *survived* otherwise.
Docstrings, ``__all__``, signature defaults and message-building code (f-strings, ``raise``
arguments) are not mutated. Some survivors are equivalent mutants (the
mutation changes nothing observable, e.g. a tolerance that only affects speed); the CSV lists
every survivor with its line so that each can be judged.

Usage::

    python benchmarks/mutation.py --jobs 2                # all: certificate, verified,
                                                          # farkas, gamma, evaluate, spectral
    python benchmarks/mutation.py --modules iteration     # (not in all)
    python benchmarks/mutation.py --modules farkas --sample 40 --seed 1
    python benchmarks/mutation.py --quick                 # 8 mutants per module
    python benchmarks/mutation.py --survivors-of benchmarks/results/mutation.csv \\
        --csv /tmp/recheck.csv                            # only an earlier run's survivors
    python benchmarks/mutation.py --modules evaluate --survivors-of FULL.csv --update \\
        --killers-only --csv PASS2.csv                    # ... against KILLERS alone
    python benchmarks/mutation.py --modules evaluate --resume X.partial.csv  # go on
    python benchmarks/mutation.py --modules farkas --head   # the last commit, not the tree

Results go to ``benchmarks/results/mutation.csv`` (one row per mutant) and the score per module
is printed. Not run in CI (a full run takes tens of minutes).
"""

from __future__ import annotations

import argparse
import ast
import csv
import os
import queue
import random
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"

#: Tests every module's selection starts with: the killing tests written for the survivors
#: of earlier runs (fast, each checked against an independent computation): the full runs of
#: the merged kernel's (``test_mutants_kernel.py``) and of the gamma_max bounds'
#: (``test_mutants_bounds.py``: farkas, gamma, spectral), spectral's and the verified bound's
#: against a lying float solver (``test_mutants_verified.py``), evaluate's transience proof
#: against lying solves (``test_mutants_evaluate.py``) first, then the earlier ones.
KILLERS = ("tests/test_mutants_kernel.py", "tests/test_mutants_bounds.py",
           "tests/test_mutants_spectral.py", "tests/test_mutants_verified.py",
           "tests/test_mutants_evaluate.py", "tests/test_mutants.py")
_SF = "tests/test_scale_free.py::"
#: The scale-free tests (issue 19), trimmed: the reproducers for policy iteration and HiGHS at
#: the two smallest scales, the property test for pi only (the other backends repeat the same
#: kernel checks and cost a second each).
_SCALE_FREE = (*(f"{_SF}test_the_issues_reproducers_are_optimal_and_right[{b}-{s}-{k}]"
                 for b in ("True", "False") for s in ("pi-primal", "highs-dual")
                 for k in ("1e-08", "1e-12")),
               f"{_SF}test_an_objective_outside_the_proved_interval_is_not_optimal",
               f"{_SF}test_certify_policy_reports_checks_true_by_construction_as_not_applicable",
               f"{_SF}test_a_leak_of_1e_10_is_a_leak",
               f"{_SF}test_a_subnormal_measure_entry_is_solved_by_every_exact_backend",
               f"{_SF}test_a_measure_spanning_600_orders_is_solved_by_policy_iteration",
               f"{_SF}test_a_nilpotent_closed_loop_is_transient_at_any_gamma",
               f"{_SF}test_scaling_costs_and_measure_changes_no_status_policy_or_check[pi]")
_V = "tests/test_verified.py::"
_D = "tests/test_dp.py::"

#: module -> (its file, the tests that exercise it). Each mutant runs ``KILLERS`` and then these
#: with ``pytest -x`` (in this order: the fast, sharp ones first, so that a killed mutant stops
#: within seconds; a survivor costs the whole selection, ~10-15 s).
TARGETS: dict[str, tuple[str, tuple[str, ...]]] = {
    "certificate": ("lmcontrol/mdp/certificate.py",
                    ("tests/test_certificate.py", *_SCALE_FREE,
                     f"{_V}test_optimal_needs_the_proved_gap_within_the_tolerance",
                     f"{_V}test_the_certificate_carries_the_bound_and_checks_it",
                     f"{_D}test_certificate_accepts_optimum_and_rejects_perturbed_policy")),
    "verified": ("lmcontrol/mdp/verified.py",
                 ("tests/test_verified.py", "tests/test_near_gamma_max.py",
                  f"{_SF}test_an_objective_outside_the_proved_interval_is_not_optimal",
                  f"{_SF}test_a_nilpotent_closed_loop_is_transient_at_any_gamma")),
    "farkas": ("lmcontrol/mdp/farkas.py",
               ("tests/test_farkas.py",
                "tests/test_claims.py::test_unproved_claim_is_inaccurate_not_proved",
                "tests/test_solvers.py::test_farkas_check_on_the_chain",
                f"{_D}test_above_gamma_max_is_infeasible_with_a_farkas_certificate",
                f"{_D}test_unreachable_target_is_infeasible_for_pi_and_vi",
                "tests/test_gamma.py")),
    "gamma": ("lmcontrol/mdp/gamma.py",
              ("tests/test_gamma.py",
               f"{_D}test_above_gamma_max_is_infeasible_with_a_farkas_certificate",
               f"{_D}test_pi_never_returns_garbage_near_gamma_max")),
    "evaluate": ("lmcontrol/mdp/evaluate.py",
                 ("tests/test_dp.py", "tests/test_certificate.py", *_SCALE_FREE,
                  f"{_V}test_transience_proofs_agree_with_exact_arithmetic",
                  f"{_V}test_the_bound_solves_with_the_chains_kept_system_and_proves_the_same")),
    "spectral": ("lmcontrol/mdp/spectral.py",
                 ("tests/test_gamma.py", "tests/test_power_phase.py",
                  "tests/test_certificate.py::test_spectral_estimate_is_the_dense_spectral_radius",
                  f"{_D}test_above_gamma_max_is_infeasible_with_a_farkas_certificate",
                  f"{_D}test_pi_never_returns_garbage_near_gamma_max")),
    "linsolve": ("lmcontrol/mdp/linsolve.py",
                 ("tests/test_scale.py", "tests/test_dp.py", "tests/test_verified.py",
                  *_SCALE_FREE)),
    "iteration": ("lmcontrol/mdp/iteration.py",
                  ("tests/test_dp.py", *_SCALE_FREE, "tests/test_gamma.py")),
}
#: ``--modules all``: the kernel's trust path (issue 19); ``iteration`` on request.
ALL = ("certificate", "verified", "farkas", "gamma", "evaluate", "spectral", "linsolve")
DEFAULT = ALL

_CMP = {ast.Lt: (ast.LtE, ast.Gt), ast.LtE: (ast.Lt,), ast.Gt: (ast.GtE, ast.Lt),
        ast.GtE: (ast.Gt,), ast.Eq: (ast.NotEq,), ast.NotEq: (ast.Eq,)}
_BIN = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult}
_NP = {"all": "any", "any": "all", "min": "max", "max": "min", "argmin": "argmax",
       "argmax": "argmin", "minimum": "maximum", "maximum": "minimum"}


@dataclass(frozen=True)
class Mutant:
    """One single-site mutation: which node (by walk order), what it does, where."""

    index: int
    kind: str
    line: int
    before: str
    after: str


def _skipped_nodes(tree: ast.AST) -> set[int]:
    """Nodes not mutated: docstrings, ``__all__``, signature defaults (a default iteration
    count of 2001 instead of 2000 is no bug), and what only builds messages (f-strings and the
    arguments of ``raise``)."""
    skip: set[int] = set()

    def whole(node: ast.AST) -> None:
        for sub in ast.walk(node):
            skip.add(id(sub))

    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                skip.add(id(body[0].value))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            for d in (*node.args.defaults, *node.args.kw_defaults):
                if d is not None:
                    whole(d)
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            whole(node)
        if isinstance(node, ast.JoinedStr | ast.Raise):
            whole(node)
    return skip


def _options(node: ast.AST) -> list[tuple[str, str]]:
    """The mutations possible at ``node``: (kind, description of the replacement)."""
    out: list[tuple[str, str]] = []
    if isinstance(node, ast.Compare) and len(node.ops) == 1:
        for new in _CMP.get(type(node.ops[0]), ()):
            out.append(("compare", new.__name__))
    elif isinstance(node, ast.BinOp) and type(node.op) in _BIN:
        out.append(("arith", _BIN[type(node.op)].__name__))
    elif isinstance(node, ast.BoolOp):
        out.append(("bool", "Or" if isinstance(node.op, ast.And) else "And"))
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
        out.append(("not", "drop not"))
    elif (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
          and node.value.id == "np" and node.attr in _NP):
        out.append(("numpy", _NP[node.attr]))
    elif isinstance(node, ast.Constant) and not isinstance(node.value, str | bytes):
        v = node.value
        if isinstance(v, bool):
            out.append(("constant", str(not v)))
        elif isinstance(v, int):
            out.append(("constant", str(v + 1)))
        elif isinstance(v, float):
            out.append(("constant", repr(2 * v if v else 1.0)))
    return out


def _apply(node: ast.AST, choice: str) -> None:
    if isinstance(node, ast.Compare):
        node.ops = [getattr(ast, choice)()]
    elif isinstance(node, ast.BinOp):
        node.op = getattr(ast, choice)()
    elif isinstance(node, ast.BoolOp):
        node.op = getattr(ast, choice)()
    elif isinstance(node, ast.Attribute):
        node.attr = choice
    elif isinstance(node, ast.Constant):
        node.value = {"True": True, "False": False}.get(choice, None)
        if node.value is None:
            node.value = float(choice) if "." in choice or "e" in choice else int(choice)


def mutants(source: str) -> list[Mutant]:
    """Every single-site mutant of ``source`` (in a stable order)."""
    tree = ast.parse(source)
    skip = _skipped_nodes(tree)
    out = []
    for i, node in enumerate(ast.walk(tree)):
        if id(node) in skip:
            continue
        for kind, choice in _options(node):
            out.append(Mutant(i, kind, getattr(node, "lineno", 0),
                              ast.unparse(node)[:60], choice))
    return out


def mutate(source: str, m: Mutant) -> str:
    """``source`` with mutant ``m`` applied (and everything else unchanged)."""
    tree = ast.parse(source)
    for i, node in enumerate(ast.walk(tree)):
        if i == m.index:
            if isinstance(node, ast.UnaryOp) and m.kind == "not":
                node.op = ast.UAdd()  # "+x" on a bool is the int 0/1: truthiness kept
            else:
                _apply(node, m.after)
            break
    return ast.unparse(tree) + "\n"


def _run_tests(copy: Path, tests: tuple[str, ...], timeout: float, show: bool = False,
               killers: tuple[str, ...] = KILLERS) -> tuple[str, float]:
    env = {**os.environ, "PYTHONPATH": str(copy), "MPLBACKEND": "Agg",
           "PYTHONDONTWRITEBYTECODE": "1"}
    # niced (the machine is shared); a fixed hypothesis seed: every mutant meets the same
    # examples; -x: the first failure kills the mutant
    cmd = ["nice", "-n", str(NICE), sys.executable, "-m", "pytest", "-x", "-q", "--no-header",
           "-p", "no:cacheprovider", "--hypothesis-seed=0", *killers, *tests]
    t0 = time.perf_counter()
    try:
        res = subprocess.run(cmd, cwd=copy, env=env, capture_output=True, timeout=timeout,
                             text=True)
    except subprocess.TimeoutExpired:
        return "killed (timeout)", time.perf_counter() - t0
    if show and res.returncode:
        print(res.stdout[-3000:], res.stderr[-2000:], sep="\n")
    return ("survived" if res.returncode == 0 else "killed"), time.perf_counter() - t0


#: niceness of the test subprocesses
NICE = 10


def _copy_repo(dest: Path, head: bool = False) -> Path:
    """A scratch copy of the working tree, or (``head``) of the last commit: the files as
    committed, so that others' uncommitted edits in a shared working tree do not reach it."""
    if head:
        dest.mkdir(parents=True)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", "HEAD"], check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
        return dest
    shutil.copytree(ROOT, dest, ignore=shutil.ignore_patterns(
        ".git", "__pycache__", "*.npz", ".hypothesis", "results", "notebooks", ".venv",
        "*.egg-info", "build", "dist"))
    return dest


def _previous_survivors(path: Path) -> set[tuple[str, int, str]]:
    """(module, index, after) of every mutant a CSV of an earlier run lists as survived."""
    with path.open() as fh:
        return {(r["module"], int(r["index"]), r["after"]) for r in csv.DictReader(fh)
                if r["outcome"] == "survived" and r.get("index", "") != ""}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--modules", default=",".join(DEFAULT),
                    help=f"comma separated, from {', '.join(TARGETS)}, or 'all' "
                         f"({', '.join(ALL)})")
    ap.add_argument("--sample", default="0",
                    help="mutants per module, drawn at random (0: every one); one number for "
                         "every module or per module, e.g. 'evaluate=80,farkas=30'")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="8 mutants per module")
    ap.add_argument("--jobs", type=int, default=1,
                    help="mutants run in parallel (each in its own scratch copy)")
    ap.add_argument("--timeout-factor", type=float, default=4.0)
    ap.add_argument("--survivors-of", type=Path, default=None,
                    help="run only the mutants a CSV of an earlier run lists as survived (a "
                         "quick check of new tests; the score then counts only those)")
    ap.add_argument("--csv", type=Path, default=RESULTS / "mutation.csv",
                    help="where the per-mutant rows go")
    ap.add_argument("--update", action="store_true",
                    help="with --survivors-of: write that CSV's rows with the re-run mutants' "
                         "rows replaced (the others were killed there and stay so: the tests "
                         "only grew)")
    ap.add_argument("--killers-only", action="store_true",
                    help="run only KILLERS. With --survivors-of (the earlier survivors passed "
                         "the module's whole selection then, and KILLERS run first in it) a "
                         "mutant that fails KILLERS now is killed and one that passes them is "
                         "a survivor of the whole selection again; without it the score is a "
                         "lower bound (a mutant passing KILLERS may fail the selection)")
    ap.add_argument("--killers", default=None,
                    help="with --killers-only: run only these of KILLERS (comma-separated; "
                         "KILLERS run first in every selection, so a mutant they kill is "
                         "killed by it): a quick pass of one new killer file")
    ap.add_argument("--head", action="store_true",
                    help="mutate the last commit (git archive HEAD), not the working tree: "
                         "others' uncommitted edits stay out of the scratch copies")
    ap.add_argument("--lines", default=None,
                    help="only the mutants on these source lines, 'FIRST-LAST[,FIRST-LAST...]' "
                         "(new code in a module whose other mutants were run before)")
    ap.add_argument("--resume", type=Path, default=None,
                    help="a CSV (e.g. the .partial.csv of a stopped run) whose rows are kept as "
                         "they are: its mutants are not run again (killed stays killed, the "
                         "tests only grow; rerun its survivors with --survivors-of)")
    args = ap.parse_args()
    killers = KILLERS
    if args.killers is not None:
        killers = tuple(k for k in args.killers.split(",") if k)
        if not args.killers_only or not killers or not set(killers) <= set(KILLERS):
            ap.error(f"--killers needs --killers-only and names among {', '.join(KILLERS)}")
    names = list(ALL) if args.modules == "all" else args.modules.split(",")
    unknown = [n for n in names if n not in TARGETS]
    if unknown:
        raise SystemExit(f"unknown modules {unknown}: choose from {', '.join(TARGETS)}")
    if "=" in args.sample:
        per = {k: int(v) for k, v in (x.split("=") for x in args.sample.split(","))}
    else:
        per = {n: int(args.sample) for n in names}
    if args.quick:
        per = {n: 8 for n in names}
    only = _previous_survivors(args.survivors_of) if args.survivors_of else None
    kept: dict[tuple[str, int, str], dict] = {}
    if args.resume is not None:
        with args.resume.open() as fh:
            kept = {(r["module"], int(r["index"]), r["after"]): r for r in csv.DictReader(fh)}
    jobs = max(1, args.jobs)
    rows: list[dict] = []
    started = time.time()
    fieldnames = ["module", "index", "line", "kind", "before", "after", "outcome", "seconds"]
    # rows are written as they come (a run stopped early keeps what it did); the final
    # write below puts them in order
    partial = args.csv.with_suffix(".partial.csv")
    partial.parent.mkdir(parents=True, exist_ok=True)
    with partial.open("w", newline="") as fh:
        csv.DictWriter(fh, fieldnames=fieldnames).writeheader()
    with tempfile.TemporaryDirectory(prefix="lmcontrol-mutation-") as tmp:
        copies: queue.Queue[Path] = queue.Queue()
        for w in range(jobs):
            copies.put(_copy_repo(Path(tmp) / f"repo{w}", args.head))
        print(f"{jobs} scratch copies in {tmp}; load average "
              f"{' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores",
              flush=True)
        for name in names:
            rel, tests = TARGETS[name]
            if args.killers_only:
                tests = ()
            original = (subprocess.run(["git", "-C", str(ROOT), "show", f"HEAD:{rel}"],
                                       check=True, capture_output=True, text=True).stdout
                        if args.head else (ROOT / rel).read_text())
            probe = copies.get()
            try:
                status, base = _run_tests(probe, tests, timeout=3600, show=True,
                                          killers=killers)
            finally:
                copies.put(probe)
            if status != "survived":
                raise SystemExit(f"the unmutated tests of {name} fail: fix them first")
            found = mutants(original)
            chosen = found
            if args.lines:
                spans = [tuple(int(v) for v in r.split("-")) for r in args.lines.split(",")]
                found = [m for m in found if any(a <= m.line <= b for a, b in spans)]
                chosen = found
            if only is not None:
                chosen = [m for m in found if (name, m.index, m.after) in only]
            elif 0 < per.get(name, 0) < len(found):
                chosen = sorted(random.Random(args.seed).sample(found, per[name]),
                                key=lambda m: m.index)
            resumed = [kept[k] for m in chosen if (k := (name, m.index, m.after)) in kept]
            chosen = [m for m in chosen if (name, m.index, m.after) not in kept]
            print(f"\n{name}: {len(found)} mutants, {len(resumed)} kept from {args.resume}, "
                  f"running {len(chosen)} ({jobs} at a time); "
                  f"tests {' '.join((*killers, *tests))} take {base:.1f} s unmutated",
                  flush=True)
            limit = args.timeout_factor * base + 30
            lock = threading.Lock()
            done = [0, 0]  # finished, killed

            def one(m: Mutant, rel: str = rel, original: str = original, name: str = name,
                    limit: float = limit, lock: threading.Lock = lock,
                    done: list[int] = done, total: int = len(chosen),
                    tests: tuple[str, ...] = tests) -> dict:
                copy = copies.get()
                path = copy / rel
                try:
                    path.write_text(mutate(original, m))
                    outcome, secs = _run_tests(copy, tests, limit, killers=killers)
                finally:
                    path.write_text(original)
                    copies.put(copy)
                row = {"module": name, "index": m.index, "line": m.line, "kind": m.kind,
                       "before": m.before, "after": m.after, "outcome": outcome,
                       "seconds": round(secs, 2)}
                with lock:
                    with partial.open("a", newline="") as fh:
                        csv.DictWriter(fh, fieldnames=fieldnames).writerow(row)
                    done[0] += 1
                    done[1] += outcome.startswith("killed")
                    mark = "" if outcome.startswith("killed") else "   <-- SURVIVED"
                    print(f"  [{done[0]}/{total}] #{m.index} line {m.line:4d} {m.kind:8s} "
                          f"{m.before!r} -> {m.after}: {outcome} ({secs:.1f} s){mark}",
                          flush=True)
                return row

            with ThreadPoolExecutor(max_workers=jobs) as pool:
                mine = list(pool.map(one, chosen))
            mine = sorted([*resumed, *mine], key=lambda r: int(r["index"]))
            rows.extend(mine)
            k = sum(r["outcome"].startswith("killed") for r in mine)
            print(f"{name}: {k}/{len(mine)} killed = {100 * k / max(len(mine), 1):.1f} %",
                  flush=True)
    if args.update and args.survivors_of:
        new = {(r["module"], str(r["index"]), r["after"]): r for r in rows}
        with args.survivors_of.open() as fh:
            old = list(csv.DictReader(fh))
        rows = [new.get((r["module"], r["index"], r["after"]), r) for r in old]
        names = list(dict.fromkeys(r["module"] for r in rows))
    args.csv.parent.mkdir(parents=True, exist_ok=True)
    with args.csv.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fieldnames)
        w.writeheader()
        w.writerows(rows)
    partial.unlink(missing_ok=True)
    total = len(rows)
    killed = sum(r["outcome"].startswith("killed") for r in rows)
    print(f"\ntotal: {killed}/{total} killed = {100 * killed / max(total, 1):.1f} % in "
          f"{(time.time() - started) / 60:.1f} min; load average now "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}; wrote {args.csv}")
    print("| module | mutants | killed | survived | score |\n|---|---|---|---|---|")
    for name in names:
        mine = [r for r in rows if r["module"] == name]
        k = sum(r["outcome"].startswith("killed") for r in mine)
        print(f"| `mdp/{name}.py` | {len(mine)} | {k} | {len(mine) - k} | "
              f"{100 * k / max(len(mine), 1):.1f} % |")
    for r in rows:
        if r["outcome"] == "survived":
            print(f"  survived: {r['module']}.py:{r['line']} {r['kind']} {r['before']!r} -> "
                  f"{r['after']}")


if __name__ == "__main__":
    main()
