"""The ``lmcontrol`` command line: ``paper``, ``solve``, ``compare``, ``solvers``, ``gamma-max``.

Every option has a help text that shows its default and its choices (``lmcontrol CMD --help``).
Tables are aligned and fit a terminal by default; ``--wide`` shows every column. Solver banners
and third-party warnings never reach the terminal: they are captured into each solution's log
(``--verbose`` lets the solvers print). Long phases show tqdm progress bars on a terminal, and
every backend run says on stderr when it starts and ends, with its wall time
(``lmcontrol.progress.Heartbeat``; ``--quiet`` silences both).

Exit status (``EXIT_CODES``): 0 success (every answer certified ``optimal``), 1 the command
ran but an answer is not certified optimal (any other status, a proved infeasibility included)
or a solver failed while running, 2 a usage or input error, 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from .. import __version__
from ..errors import (
    InputError,
    LmcontrolError,
    MissingExtraError,
    SolverNotAvailableError,
)
from ..io.container import atomic_write_text
from ..progress import Heartbeat, format_seconds
from ..solvers import DEFAULT_GAMMA, DEFAULT_SOLVER, FORMS, registered_solvers

__all__ = ["main", "build_parser", "COMPARE_COLUMNS", "EXIT_CODES"]

#: The exit statuses of ``lmcontrol`` and what each one means.
EXIT_CODES = {
    0: "success: every answer certified optimal (gamma-max: the bracket proved; solvers: "
       "listed)",
    1: "not optimal: the command ran but an answer is not certified optimal (any other status, "
       "a proved infeasible or unbounded LP included), or a solver failed while running",
    2: "usage or input error: a bad argument, option or path, an unreadable input file, a "
       "missing package (one line `lmcontrol: error: ...`, before any work where it can be "
       "seen then)",
    130: "interrupted (Ctrl-C)",
}
_OK, _NOT_OPTIMAL, _USAGE, _INTERRUPTED = 0, 1, 2, 130

#: Width that the default (not ``--wide``) tables fit.
NARROW = 100
#: The columns ``lmcontrol compare`` prints without ``--wide`` (display name: column).
COMPARE_COLUMNS = {
    "solver": "solver", "form": "form", "status": "status", "objective": "objective",
    "rel_err": "rel_objective_error", "gap": "duality_gap", "cert": "certificate_ok",
    "V_diff": "V_agreement", "same_policy": "policy_agreement", "iters": "iterations",
    "seconds": "total_s",
}


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Help that states each option's default (unless it is None or off)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if ("%(default)" not in text and action.option_strings and default is not None
                and default is not False and default != argparse.SUPPRESS):
            text += " (default: %(default)s)"
        return text


def _choices(names: Sequence[str]) -> str:
    return "one of: " + ", ".join(names)


def _model_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("model (the paper's cart pendulum unless --model is given)")
    g.add_argument("--model", metavar="PATH",
                   help="load a TransferModel saved with model.save(PATH) instead of building "
                        "the pendulum")
    g.add_argument("--case", choices=["damping", "erasure"], default="damping",
                   help="the paper's Case 1 (random damping) or Case 2 (input erasure)")
    g.add_argument("--sigma", type=float, default=0.1,
                   help="Case 1: half-width of the uniform damping noise")
    g.add_argument("--p", type=float, default=0.85,
                   help="Case 2: probability that the input is received (erasure 1 - p)")
    g.add_argument("--boxes", type=int, default=30, metavar="N",
                   help="boxes per dimension (N x N grid)")
    g.add_argument("--samples", type=int, default=10, metavar="S",
                   help="sample points per box of the Ulam discretization")
    g.add_argument("--seed", type=int, default=0, help="seed of the sample points")
    g.add_argument("--save-model", metavar="PATH",
                   help="also save the built model to PATH (.npz), for --model later")
    g.add_argument("--quiet", action="store_true", help="no progress bars")


def _build_model(args: argparse.Namespace) -> Any:
    import lmcontrol as lmc

    if args.model is not None:
        return lmc.TransferModel.load(args.model)
    system = lmc.systems.cart_pendulum(noise=args.case, sigma=args.sigma, p=args.p)
    model = lmc.discretize(system, boxes=(args.boxes, args.boxes), samples_per_box=args.samples,
                           seed=args.seed, quiet=args.quiet)
    if args.save_model:
        model.save(args.save_model)
    return model


# ====================================================================== tables
def format_table(rows: list[dict[str, Any]], formats: dict[str, Callable[[Any], str]] | None = None,
                 left: Sequence[str] = ()) -> str:
    """An aligned text table (pandas): text columns in ``left`` flush left, the rest right.

    ``formats`` maps a column to a function from cell to text (default ``str``; missing
    values, None and NaN, print as ``-``).
    """
    import pandas as pd

    formats = formats or {}
    cols = list(rows[0]) if rows else []

    def cell(col: str, v: Any) -> str:
        if v is None or (isinstance(v, float) and v != v):
            return "-"
        return formats.get(col, str)(v)

    text = {c: [cell(c, r[c]) for r in rows] for c in cols}
    width = {c: max([len(c), *map(len, text[c])]) for c in cols}
    frame = pd.DataFrame({c: [s.ljust(width[c]) if c in left else s for s in text[c]]
                          for c in cols})
    header = [c.ljust(width[c]) if c in left else c for c in cols]
    return "\n".join(line.rstrip() for line in frame.to_string(index=False,
                                                                 header=header).splitlines())


def _g(digits: int) -> Callable[[Any], str]:
    return lambda v: f"{float(v):.{digits}g}"


def _without_repeats(text: str) -> str:
    """``text`` with every clause (a ``"; "``-separated part of a line, 20 characters or more)
    that an earlier line already holds left out, and a line with nothing left dropped: a
    summary whose message quotes its Farkas certificate's sentence prints that sentence once."""
    kept: list[str] = []
    for line in text.splitlines():
        before = "\n".join(kept)
        parts = [c.strip() for c in line.split("; ")]
        parts = [c for c in parts if len(c) < 20 or c not in before]
        if parts:
            kept.append(line[: len(line) - len(line.lstrip())] + "; ".join(parts))
    return "\n".join(kept)


def _notes(table: Any) -> list[str]:
    """One line per message of the runs that are not optimal: runs that share a message (a
    solver's two forms, two interfaces to one solver) are named together and it is printed
    once."""
    groups: dict[str, dict[str, list[tuple[str, str]]]] = {}
    for r in table.to_dict("records"):
        if r["status"] != "optimal" and r["message"]:
            groups.setdefault(r["message"], {}).setdefault(r["solver"], []).append(
                (r["form"], r["status"]))
    lines = []
    for message, by_solver in groups.items():
        alike: dict[tuple[tuple[str, str], ...], list[str]] = {}
        for solver, runs in by_solver.items():
            alike.setdefault(tuple(runs), []).append(solver)
        which = " and ".join(f"{', '.join(names)} ({_runs_text(runs)})"
                             for runs, names in alike.items())
        lines.append(f"- {which}: {message}")
    return lines


def _runs_text(runs: Sequence[tuple[str, str]]) -> str:
    """``primal, dual: time_limit``, or ``primal: infeasible; dual: unbounded``."""
    statuses = {status for _, status in runs}
    if len(statuses) == 1:
        return f"{', '.join(form for form, _ in runs)}: {statuses.pop()}"
    return "; ".join(f"{form}: {status}" for form, status in runs)


def _compare_table(table: Any, wide: bool) -> str:
    records = table.to_dict("records")
    if wide:
        cols = {c: c for c in table.columns if c != "message"}
    else:
        cols = COMPARE_COLUMNS
    rows = [{name: r[col] for name, col in cols.items()} for r in records]
    fmt: dict[str, Callable[[Any], str]] = {c: _g(3) for c in cols}
    fmt.update({c: format_seconds for c in ("seconds", "compile_s", "solve_s", "total_s")})
    fmt.update({"solver": str, "form": str, "status": str, "version": str,
                "objective": _g(10 if wide else 7),
                "cert": lambda v: "ok" if v else "FAIL",
                "certificate_ok": lambda v: "ok" if v else "FAIL",
                "same_policy": lambda v: f"{100 * float(v):.1f}%",
                "iters": lambda v: str(int(v)), "iterations": lambda v: str(int(v)),
                "multi_control_boxes": lambda v: str(int(v))})
    return format_table(rows, fmt, left=("solver", "form", "status", "version"))


# ====================================================================== commands
def _cmd_solvers(args: argparse.Namespace) -> int:
    from ..solvers import backend_table

    rows = [{"name": r["name"], "installed": "yes" if r["installed"] else "no",
             "version": r["version"] or "-", "forms": r["forms"],
             "description": r["description"] + (f" ({r['install']})" if r["install"] else "")}
            for r in backend_table()]
    if not args.wide:  # cut the descriptions so that a row fits NARROW characters
        used = sum(max(len(k), *(len(r[k]) for r in rows)) + 2 for k in
                   ("name", "installed", "version", "forms"))
        room = max(NARROW - used, 20)
        for r in rows:
            if len(r["description"]) > room:
                r["description"] = r["description"][: room - 1] + "…"
    print(f"lmcontrol {__version__}: registered solver backends "
          f"(default {DEFAULT_SOLVER!r}{'' if args.wide else '; --wide for full descriptions'})")
    print(format_table(rows, left=tuple(rows[0]) if rows else ()))
    return 0


def _cmd_solve(args: argparse.Namespace) -> int:
    import lmcontrol as lmc

    model = _build_model(args)
    opts = _parse_options(args.option)
    with Heartbeat(f"{args.solver} ({args.form})", quiet=args.quiet,
                   bar=not args.verbose) as beat:
        sol = lmc.solve(model, gamma=args.gamma, solver=args.solver, form=args.form,
                        time_limit=args.time_limit, verbose=args.verbose, **opts)
        beat.outcome = str(sol.status)
    print(_without_repeats(sol.summary()))
    if args.out:
        sol.save(args.out)
        print(f"wrote {args.out} (lmcontrol.Solution.load reads it)")
    if args.json:
        atomic_write_text(args.json, json.dumps(sol.to_dict(arrays=True), indent=1),
                          argument="--json")
        print(f"wrote {args.json}")
    return _OK if sol.ok else _NOT_OPTIMAL


def _cmd_compare(args: argparse.Namespace) -> int:
    from ..solvers import compare

    model = _build_model(args)
    solvers = args.solvers.split(",") if args.solvers is not None else None
    table = compare(model, gamma=args.gamma, solvers=solvers, forms=tuple(args.forms.split(",")),
                    time_limit=args.time_limit, quiet=args.quiet, verbose=args.verbose)
    ref = table.attrs["reference"]
    print(f"{model!r}\ngamma = {args.gamma:g}; " + (
        f"agreement measured against {ref}" if ref is not None
        else "no run certified optimal, so no agreement is measured"))
    print(_compare_table(table, args.wide))
    for line in _notes(table):
        print(line)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)  # the output folder is created, as paper's is
    atomic_write_text(out / "compare.csv", table.to_csv(index=False), argument="--out")
    atomic_write_text(out / "compare.json", table.to_json(orient="records", indent=1),
                      argument="--out")
    print(f"wrote {out / 'compare.csv'} and {out / 'compare.json'} (every column)")
    return _OK if (table["status"] == "optimal").all() else _NOT_OPTIMAL


def _cmd_gamma_max(args: argparse.Namespace) -> int:
    from ..mdp.gamma import gamma_max

    model = _build_model(args)
    res = gamma_max(model, tol=args.tol)
    print(res)
    return 0


def _cmd_paper(args: argparse.Namespace) -> int:
    from .paper import run_paper

    report = run_paper(out=args.out, quick=args.quick, solver=args.solver, gamma=args.gamma,
                       boxes=args.boxes, quiet=args.quiet, fmt=args.format, dpi=args.dpi)
    return _OK if all(c["certificate_ok"] for c in report["cases"]) else _NOT_OPTIMAL


def _parse_options(items: list[str] | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise InputError("--option", item, "Give KEY=VALUE, e.g. --option presolve=off.",
                             problem="not KEY=VALUE")
        k, v = item.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``lmcontrol`` (every option with help, default and choices)."""
    solvers = registered_solvers()
    ap = argparse.ArgumentParser(
        prog="lmcontrol", formatter_class=_HelpFormatter,
        description="Optimal stabilization of stochastic systems with Lyapunov measures "
                    "(Das, Raghunathan and Vaidya, ACC 2017).")
    ap.add_argument("--version", action="version", version=f"lmcontrol {__version__}",
                    help="print the version and exit")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _paper_parser(sub, solvers)
    _solve_parser(sub, solvers)
    _compare_parser(sub, solvers)
    p = _command(sub, "solvers", "list the solver backends, their versions and what is "
                 "installed")
    p.add_argument("--wide", action="store_true", help="print the descriptions in full")
    p.set_defaults(func=_cmd_solvers)
    p = _command(sub, "gamma-max", "the largest stabilizable gamma of a model, with proofs")
    _model_args(p)
    p.add_argument("--tol", type=float, default=1e-6, help="relative accuracy of the bracket")
    p.set_defaults(func=_cmd_gamma_max)
    _warmup_parser(sub)
    return ap


def _warmup_parser(sub: Any) -> None:
    p = _command(sub, "warmup", "compile the numerical kernels of `lmcontrol paper` (and of "
                 "lmc.adapt's tree) now and cache them on disk (for cluster and CI images)")
    p.add_argument("--quiet", action="store_true", help="print nothing")
    p.set_defaults(func=_cmd_warmup)


def _cmd_warmup(args: argparse.Namespace) -> int:
    from ..kernels import warmup

    seconds = warmup(quiet=args.quiet)
    if not args.quiet:
        print(f"lmcontrol warmup: kernels ready in {seconds:.1f} s")
    return 0


def _command(sub: Any, name: str, text: str) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = sub.add_parser(name, help=text, description=text,
                                                     formatter_class=_HelpFormatter)
    return parser


def _solver_arg(p: argparse.ArgumentParser, solvers: Sequence[str]) -> None:
    p.add_argument("--solver", default=DEFAULT_SOLVER, choices=solvers, metavar="NAME",
                   help=f"backend, {_choices(solvers)} ('pi': certified policy iteration; "
                        "`lmcontrol solvers` says which are installed)")


def _gamma_arg(p: argparse.ArgumentParser, default: float | None) -> None:
    p.add_argument("--gamma", type=float, default=default,
                   help="the paper's gamma > 1" + ("" if default is not None else
                                                   f" (default: {DEFAULT_GAMMA:g})"))


def _verbose_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--verbose", action="store_true",
                   help="let the solvers print their own output (otherwise captured into "
                        "each solution's log)")


def _paper_parser(sub: Any, solvers: Sequence[str]) -> None:
    from .paper import DEFAULT_DPI, FIGURE_FORMATS

    p = _command(sub, "paper", "run the paper's section 5 and write its figures and a report")
    p.add_argument("--out", default="lmcontrol-paper", metavar="DIR",
                   help="output folder (created)")
    p.add_argument("--quick", action="store_true",
                   help="a coarse grid (24 x 24 boxes) that runs in well under a minute")
    p.add_argument("--boxes", type=int, default=None, metavar="N",
                   help="boxes per dimension (default: 70, the paper's; 24 with --quick)")
    _solver_arg(p, solvers)
    _gamma_arg(p, None)
    p.add_argument("--format", default="png", choices=FIGURE_FORMATS,
                   help="figure format, " + _choices(FIGURE_FORMATS))
    p.add_argument("--dpi", type=int, default=DEFAULT_DPI,
                   help="resolution of raster figures (dots per inch)")
    p.add_argument("--quiet", action="store_true", help="print nothing, no progress bars")
    p.set_defaults(func=_cmd_paper)


def _solve_parser(sub: Any, solvers: Sequence[str]) -> None:
    p = _command(sub, "solve", "solve one LP with one backend and print its certificate")
    _model_args(p)
    _gamma_arg(p, DEFAULT_GAMMA)
    _solver_arg(p, solvers)
    p.add_argument("--form", choices=FORMS, default="primal",
                   help="the primal (Lyapunov measure) or dual (value function) LP, "
                        + _choices(FORMS))
    p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="stop the backend after this many seconds (default: no limit)")
    p.add_argument("--option", action="append", metavar="KEY=VALUE",
                   help="a backend option, JSON value or text (repeatable)")
    p.add_argument("--out", metavar="PATH",
                   help="save the solution (V, theta, policy, certificate, grid, controls, "
                        "target) to PATH, e.g. sol.lmc; read it with lmcontrol.Solution.load")
    p.add_argument("--json", metavar="PATH",
                   help="also write the solution's scalars and arrays as JSON to PATH")
    _verbose_arg(p)
    p.set_defaults(func=_cmd_solve)


def _compare_parser(sub: Any, solvers: Sequence[str]) -> None:
    p = _command(sub, "compare", "run every backend on the same model and compare the answers")
    _model_args(p)
    _gamma_arg(p, DEFAULT_GAMMA)
    p.add_argument("--solvers", metavar="A,B,...",
                   help="comma-separated backends, from: " + ", ".join(solvers)
                        + " (default: every installed one)")
    p.add_argument("--forms", default="primal,dual", metavar="FORMS",
                   help="comma-separated LP forms, from: " + ", ".join(FORMS))
    p.add_argument("--time-limit", type=float, default=60.0, metavar="SECONDS",
                   help="seconds each run may take")
    p.add_argument("--out", default="lmcontrol-compare", metavar="DIR",
                   help="folder for compare.csv and compare.json (every column; created)")
    p.add_argument("--wide", action="store_true",
                   help="print every column (default: the " + str(len(COMPARE_COLUMNS))
                        + " that fit a terminal)")
    _verbose_arg(p)
    p.set_defaults(func=_cmd_compare)


#: ``--option`` keys that are iteration counts (:func:`~lmcontrol.validation.check_max_iter`).
COUNT_OPTIONS = ("max_iter", "max_iters", "vi_iters", "check_every")
#: The path options that name a file the command reads, and those that name what it writes.
INPUT_OPTIONS = ("model",)
OUTPUT_OPTIONS = ("out", "json", "save_model")


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def _outputs(args: argparse.Namespace) -> list[tuple[str, str]]:
    """``(flag, path)`` of every file the command writes (compare's two files in --out)."""
    out = []
    for dest in OUTPUT_OPTIONS:
        value = getattr(args, dest, None)
        if value is None:
            continue
        if dest == "out" and args.command == "compare":
            out += [("--out", os.path.join(value, "compare.csv")),
                    ("--out", os.path.join(value, "compare.json"))]
        elif not (dest == "out" and args.command == "paper"):  # paper: its own file names
            out.append((_flag(dest), value))
    return out


def _same_file(a: str, b: str) -> bool:
    """Whether paths ``a`` and ``b`` name one file: :func:`os.path.samefile` where both exist
    (hard and symbolic links included), else their resolved absolute paths are equal."""
    if os.path.exists(a) and os.path.exists(b):
        try:
            return os.path.samefile(a, b)
        except OSError:  # pragma: no cover - vanished meanwhile: compare the names
            pass
    return os.path.realpath(a) == os.path.realpath(b)


def _check_paths(args: argparse.Namespace) -> None:
    """No empty path option; no output that is an input or another output."""

    for dest in (*INPUT_OPTIONS, *OUTPUT_OPTIONS):
        if getattr(args, dest, None) == "":
            raise InputError(_flag(dest), "", f"Give {_flag(dest)} a path, or leave the option "
                             "out.", problem="empty path")
    outputs = _outputs(args)
    inputs = [(_flag(d), getattr(args, d)) for d in INPUT_OPTIONS
              if getattr(args, d, None) is not None]
    for k, (flag, path) in enumerate(outputs):
        for other, known in [*inputs, *outputs[:k]]:
            if _same_file(path, known):
                what = "an input" if (other, known) in inputs else "another output"
                raise InputError(flag, path, f"Give {flag} and {other} different paths: "
                                 f"{flag} would overwrite {what}.",
                                 problem=f"the same file as {other}")


def _check_options(items: list[str] | None) -> dict[str, Any]:
    """The ``--option`` values, with the iteration counts (and any other integer too large
    for a solver) refused before any work."""
    from ..validation import MAX_COUNT, check_max_iter

    opts = _parse_options(items)
    for key, value in opts.items():
        if key in COUNT_OPTIONS:
            check_max_iter(value, f"--option {key}")
        elif isinstance(value, int) and not isinstance(value, bool) and abs(value) > MAX_COUNT:
            raise InputError(f"--option {key}", value, f"Give a number of magnitude at most "
                             f"{MAX_COUNT} (no backend option is larger).", problem="too large")
    return opts


def _check_args(args: argparse.Namespace) -> None:
    """Every argument and output path, before any work (a bad one raises InputError)."""
    from ..io.container import check_writable
    from ..solvers import FORMS, get_backend
    from ..validation import check_choice, check_gamma, check_int, check_time_limit

    if getattr(args, "gamma", None) is not None:
        check_gamma(args.gamma, "--gamma")
    if getattr(args, "time_limit", None) is not None:
        check_time_limit(args.time_limit, "--time-limit")
    for flag in ("boxes", "samples"):
        if getattr(args, flag, None) is not None:
            check_int(f"--{flag}", getattr(args, flag), minimum=1)
    if getattr(args, "forms", None) is not None:
        for form in args.forms.split(","):
            check_choice("--forms", form, FORMS)
    if getattr(args, "solvers", None) == "":
        raise InputError("--solvers", "", "Give comma-separated backend names (e.g. "
                         "pi,highs), or leave the option out for every installed one.",
                         problem="empty")
    for name in (args.solvers.split(",") if getattr(args, "solvers", None) else []):
        get_backend(name)
    if getattr(args, "solver", None) is not None:
        get_backend(args.solver)
    if getattr(args, "option", None) is not None:
        _check_options(args.option)
    _check_paths(args)
    if getattr(args, "save_model", None) is not None:
        check_writable(args.save_model, "--save-model")
    if getattr(args, "json", None) is not None:
        check_writable(args.json, "--json")
    if getattr(args, "out", None) is not None:
        check_writable(args.out, "--out", folder=args.command in ("compare", "paper"))
        if args.command == "compare":  # the two files it writes in --out, where they exist
            for flag, path in _outputs(args):
                if flag == "--out" and os.path.lexists(path):
                    check_writable(path, flag)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``lmcontrol`` console script; returns the exit status.

    * 0: success; ``solve``: the answer is certified ``optimal``; ``compare``: every run is;
      ``paper``: every case's certificate passed; ``gamma-max``: the bracket is proved.
    * 1: the command ran but an answer is not certified optimal: any other status
      (``optimal_inaccurate``, ``time_limit``, ``error``, ...), a *proved* ``infeasible`` or
      ``unbounded`` LP included (a gamma above ``gamma_max``), or a solver failed while running
      (also a bug in lmcontrol, reported in one line).
    * 2: a usage or input error: a bad argument or option (argparse's own exit status), a path
      that cannot be written, an input file that cannot be read, a backend or package that is
      not installed; one line ``lmcontrol: error: ...``, never a traceback.
    * 130: interrupted (Ctrl-C).

    ``EXIT_CODES`` holds the same list.
    """
    args = build_parser().parse_args(argv)
    try:
        _check_args(args)
        return int(args.func(args))
    except (InputError, MissingExtraError, SolverNotAvailableError, OSError) as e:
        print(f"lmcontrol: error: {e}", file=sys.stderr)  # file errors are OSErrors too
        return _USAGE
    except LmcontrolError as e:  # a solver or cluster failure while running
        print(f"lmcontrol: error: {e}", file=sys.stderr)
    except KeyboardInterrupt:
        print("lmcontrol: interrupted", file=sys.stderr)
        return _INTERRUPTED
    except Exception as e:  # a bug: say so in one line instead of a traceback
        print(f"lmcontrol: error: unexpected {type(e).__name__}: {e} (this is a bug in "
              "lmcontrol; please report it)", file=sys.stderr)
    return _NOT_OPTIMAL


if __name__ == "__main__":
    sys.exit(main())
