"""Mutation testing of the kernel: does the test suite catch small plausible bugs?

A small AST mutator (no dependency beyond the standard library): for each target module it
makes every single-site mutant of these kinds, one at a time,

* comparisons: ``<`` <-> ``<=``, ``>`` <-> ``>=``, ``==`` <-> ``!=``, ``<`` <-> ``>``;
* arithmetic: ``+`` <-> ``-``, ``*`` <-> ``/``; ``and`` <-> ``or``; ``not x`` -> ``x``;
* numpy reductions: ``np.all`` <-> ``np.any``, ``np.min`` <-> ``np.max``, ``np.argmin`` <->
  ``np.argmax``, ``np.minimum`` <-> ``np.maximum``;
* constants: ``True`` <-> ``False``, an integer ``k`` -> ``k + 1``, a float ``x`` -> ``2 x``
  (``0.0`` -> ``1.0``),

writes it into a scratch copy of the repository (the working tree is never touched) and runs
the module's tests there (``pytest -x``, with a time limit of ``--timeout-factor`` times the
unmutated run). A mutant is *killed* when the tests fail or time out, *survived* otherwise.
Docstrings, ``__all__``, signature defaults and message-building code (f-strings, ``raise``
arguments) are not mutated. Some survivors are equivalent mutants (the
mutation changes nothing observable, e.g. a tolerance that only affects speed); the CSV lists
every survivor with its line so that each can be judged.

Usage::

    python benchmarks/mutation.py                         # certificate, farkas, gamma
    python benchmarks/mutation.py --modules all           # + evaluate, iteration, verified
    python benchmarks/mutation.py --modules farkas --sample 40 --seed 1
    python benchmarks/mutation.py --quick                 # 8 mutants per module

Results go to ``benchmarks/results/mutation.csv`` (one row per mutant) and the score per module
is printed. Not run in CI (a full run takes tens of minutes).
"""

from __future__ import annotations

import argparse
import ast
import csv
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"

#: module -> the tests that exercise it (run with -x for each mutant)
TARGETS: dict[str, tuple[str, tuple[str, ...]]] = {
    "certificate": ("lmcontrol/mdp/certificate.py",
                    ("tests/test_certificate.py", "tests/test_verified.py", "tests/test_dp.py")),
    "farkas": ("lmcontrol/mdp/farkas.py",
               ("tests/test_farkas.py",
                "tests/test_claims.py::test_unproved_claim_is_inaccurate_not_proved",
                "tests/test_solvers.py::test_farkas_check_on_the_chain",
                "tests/test_gamma.py", "tests/test_dp.py")),
    "gamma": ("lmcontrol/mdp/gamma.py", ("tests/test_gamma.py", "tests/test_dp.py")),
    "evaluate": ("lmcontrol/mdp/evaluate.py",
                 ("tests/test_dp.py", "tests/test_certificate.py", "tests/test_gamma.py")),
    "iteration": ("lmcontrol/mdp/iteration.py", ("tests/test_dp.py", "tests/test_gamma.py")),
    "verified": ("lmcontrol/mdp/verified.py", ("tests/test_verified.py",)),
}
DEFAULT = ("certificate", "farkas", "gamma")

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


def _run_tests(copy: Path, tests: tuple[str, ...], timeout: float,
               show: bool = False) -> tuple[str, float]:
    env = {**os.environ, "PYTHONPATH": str(copy), "MPLBACKEND": "Agg",
           "PYTHONDONTWRITEBYTECODE": "1"}
    # a fixed hypothesis seed: every mutant meets the same examples
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
           "--hypothesis-seed=0", *tests]
    t0 = time.perf_counter()
    try:
        res = subprocess.run(cmd, cwd=copy, env=env, capture_output=True, timeout=timeout,
                             text=True)
    except subprocess.TimeoutExpired:
        return "killed (timeout)", time.perf_counter() - t0
    if show and res.returncode:
        print(res.stdout[-3000:], res.stderr[-2000:], sep="\n")
    return ("survived" if res.returncode == 0 else "killed"), time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--modules", default=",".join(DEFAULT),
                    help=f"comma separated, from {', '.join(TARGETS)}, or 'all'")
    ap.add_argument("--sample", type=int, default=0,
                    help="mutants per module, drawn at random (0: every one)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="8 mutants per module")
    ap.add_argument("--timeout-factor", type=float, default=4.0)
    args = ap.parse_args()
    names = list(TARGETS) if args.modules == "all" else args.modules.split(",")
    sample = 8 if args.quick else args.sample
    rows = []
    with tempfile.TemporaryDirectory(prefix="lmcontrol-mutation-") as tmp:
        copy = Path(tmp) / "repo"
        shutil.copytree(ROOT, copy, ignore=shutil.ignore_patterns(
            ".git", "__pycache__", "*.npz", ".hypothesis", "results", "notebooks"))
        print(f"scratch copy in {copy}; load average {os.getloadavg()[0]:.2f} on "
              f"{os.cpu_count()} cores", flush=True)
        for name in names:
            rel, tests = TARGETS[name]
            path = copy / rel
            original = path.read_text()
            status, base = _run_tests(copy, tests, timeout=3600, show=True)
            if status != "survived":
                raise SystemExit(f"the unmutated tests of {name} fail: fix them first")
            found = mutants(original)
            chosen = found
            if sample and sample < len(found):
                chosen = sorted(random.Random(args.seed).sample(found, sample),
                                key=lambda m: m.index)
            print(f"\n{name}: {len(found)} mutants, running {len(chosen)}; tests "
                  f"{' '.join(tests)} take {base:.1f} s unmutated", flush=True)
            killed = 0
            try:
                for k, m in enumerate(chosen, 1):
                    path.write_text(mutate(original, m))
                    outcome, secs = _run_tests(copy, tests, args.timeout_factor * base + 30)
                    killed += outcome.startswith("killed")
                    rows.append({"module": name, "line": m.line, "kind": m.kind,
                                 "before": m.before, "after": m.after, "outcome": outcome,
                                 "seconds": round(secs, 2)})
                    mark = "" if outcome.startswith("killed") else "   <-- SURVIVED"
                    print(f"  [{k}/{len(chosen)}] line {m.line:4d} {m.kind:8s} "
                          f"{m.before!r} -> {m.after}: {outcome} ({secs:.1f} s){mark}",
                          flush=True)
            finally:
                path.write_text(original)
            score = 100 * killed / max(len(chosen), 1)
            print(f"{name}: {killed}/{len(chosen)} killed = {score:.1f} %", flush=True)
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / "mutation.csv"
    with out.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["module"])
        w.writeheader()
        w.writerows(rows)
    total = len(rows)
    killed = sum(r["outcome"].startswith("killed") for r in rows)
    print(f"\ntotal: {killed}/{total} killed = {100 * killed / max(total, 1):.1f} %; wrote {out}")
    for name in names:
        mine = [r for r in rows if r["module"] == name]
        k = sum(r["outcome"].startswith("killed") for r in mine)
        print(f"  {name:12s} {k:4d}/{len(mine):<4d} {100 * k / max(len(mine), 1):5.1f} %")


if __name__ == "__main__":
    main()
