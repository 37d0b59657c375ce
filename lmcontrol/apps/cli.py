"""The ``lmcontrol`` command line: ``paper``, ``solve``, ``compare``, ``solvers``, ``gamma-max``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from .. import __version__
from ..errors import LmcontrolError
from ..files import atomic_write_text
from ..solvers import DEFAULT_GAMMA, DEFAULT_SOLVER

__all__ = ["main"]


def _model_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("model (the paper's cart pendulum unless --model is given)")
    g.add_argument("--model", help="load a TransferModel saved with model.save(PATH)")
    g.add_argument("--case", choices=["damping", "erasure"], default="damping",
                   help="Case 1 (random damping, default) or Case 2 (input erasure)")
    g.add_argument("--sigma", type=float, default=0.1, help="damping half-width (Case 1)")
    g.add_argument("--p", type=float, default=0.85,
                   help="probability that the input is received (Case 2)")
    g.add_argument("--boxes", type=int, default=30, help="boxes per dimension (default 30)")
    g.add_argument("--samples", type=int, default=10, help="sample points per box")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--save-model", help="also save the built model to this .npz path")


def _build_model(args: argparse.Namespace) -> Any:
    import lmcontrol as lmc

    if args.model:
        return lmc.TransferModel.load(args.model)
    system = lmc.systems.cart_pendulum(noise=args.case, sigma=args.sigma, p=args.p)
    model = lmc.discretize(system, boxes=(args.boxes, args.boxes), samples_per_box=args.samples,
                           seed=args.seed, quiet=False)
    if args.save_model:
        model.save(args.save_model)
    return model


def _cmd_solvers(args: argparse.Namespace) -> int:
    from ..solvers import backend_table

    rows = backend_table()
    print(f"lmcontrol {__version__}: registered solver backends")
    width = {k: max(len(k), *(len(str(r[k])) for r in rows)) + 2
             for k in ("name", "version", "forms")}
    print(f"{'name':<{width['name']}}{'installed':<11}{'version':<{width['version']}}"
          f"{'forms':<{width['forms']}}description")
    for r in rows:
        hint = f"  ({r['install']})" if r["install"] else ""
        print(f"{r['name']:<{width['name']}}{'yes' if r['installed'] else 'no':<11}"
              f"{r['version'] or '-':<{width['version']}}{r['forms']:<{width['forms']}}"
              f"{r['description']}{hint}")
    return 0


def _cmd_solve(args: argparse.Namespace) -> int:
    import lmcontrol as lmc

    model = _build_model(args)
    opts = _parse_options(args.option)
    sol = lmc.solve(model, gamma=args.gamma, solver=args.solver, form=args.form,
                    time_limit=args.time_limit, **opts)
    print(sol.summary())
    if args.out:
        atomic_write_text(args.out, json.dumps(sol.to_dict(arrays=True), indent=1))
        print(f"wrote {args.out}")
    return 0 if sol.ok else 2


def _cmd_compare(args: argparse.Namespace) -> int:
    import pandas as pd

    from ..compare import compare

    model = _build_model(args)
    solvers = args.solvers.split(",") if args.solvers else None
    table = compare(model, gamma=args.gamma, solvers=solvers, forms=tuple(args.forms.split(",")),
                    time_limit=args.time_limit)
    shown = table.drop(columns=["message", "version"])
    with pd.option_context("display.width", 250, "display.max_columns", 40,
                           "display.float_format", "{:.3g}".format):
        print(f"{model!r}, gamma = {args.gamma}; reference: {table.attrs['reference']}")
        print(shown.to_string(index=False))
    for _, r in table.iterrows():
        if r["status"] != "optimal" and r["message"]:
            print(f"- {r['solver']} ({r['form']}): {r['status']}: {r['message']}")
    out = Path(args.out)
    atomic_write_text(out / "compare.csv", table.to_csv(index=False))
    atomic_write_text(out / "compare.json", table.to_json(orient="records", indent=1))
    print(f"wrote {out / 'compare.csv'} and {out / 'compare.json'}")
    return 0


def _cmd_gamma_max(args: argparse.Namespace) -> int:
    from ..mdp.gamma import gamma_max

    model = _build_model(args)
    res = gamma_max(model, tol=args.tol)
    print(res)
    return 0


def _cmd_paper(args: argparse.Namespace) -> int:
    from .paper import run_paper

    report = run_paper(out=args.out, quick=args.quick, solver=args.solver, gamma=args.gamma)
    return 0 if all(c["certificate_ok"] for c in report["cases"]) else 2


def _parse_options(items: list[str] | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise LmcontrolError(f"--option expects KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="lmcontrol",
        description="Optimal stabilization of stochastic systems with Lyapunov measures.")
    ap.add_argument("--version", action="version", version=f"lmcontrol {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("paper", help="run the paper's section 5 and write figures and a report")
    p.add_argument("--out", default="lmcontrol-paper", help="output folder")
    p.add_argument("--quick", action="store_true", help="a coarse grid, well under a minute")
    p.add_argument("--solver", default=DEFAULT_SOLVER,
                   help="backend (default: %(default)s, certified policy iteration)")
    p.add_argument("--gamma", type=float, default=None, help="override the default gamma")
    p.set_defaults(func=_cmd_paper)

    p = sub.add_parser("solve", help="solve one LP with one backend")
    _model_args(p)
    p.add_argument("--gamma", type=float, default=DEFAULT_GAMMA,
                   help="the paper's gamma (default %(default)s)")
    p.add_argument("--solver", default=DEFAULT_SOLVER, help="backend (default %(default)s)")
    p.add_argument("--form", choices=["primal", "dual"], default="primal")
    p.add_argument("--time-limit", type=float, default=None)
    p.add_argument("--option", action="append", help="backend option KEY=VALUE (repeatable)")
    p.add_argument("--out", help="write the solution (JSON, with arrays) here")
    p.set_defaults(func=_cmd_solve)

    p = sub.add_parser("compare", help="run every backend on the same data and compare")
    _model_args(p)
    p.add_argument("--gamma", type=float, default=DEFAULT_GAMMA,
                   help="the paper's gamma (default %(default)s)")
    p.add_argument("--solvers", help="comma-separated backend names (default: all installed)")
    p.add_argument("--forms", default="primal,dual")
    p.add_argument("--time-limit", type=float, default=60.0, help="seconds per run")
    p.add_argument("--out", default="lmcontrol-compare", help="folder for compare.csv/json")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("solvers", help="list the solver backends and their versions")
    p.set_defaults(func=_cmd_solvers)

    p = sub.add_parser("gamma-max", help="the largest stabilizable gamma of a model")
    _model_args(p)
    p.add_argument("--tol", type=float, default=1e-6, help="relative accuracy")
    p.set_defaults(func=_cmd_gamma_max)
    return ap


def _check_args(args: argparse.Namespace) -> None:
    """Every argument and output path, before any work (a bad one raises InputError)."""
    from ..files import check_writable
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
    for name in (args.solvers.split(",") if getattr(args, "solvers", None) else []):
        get_backend(name)
    if getattr(args, "solver", None) is not None:
        get_backend(args.solver)
    if getattr(args, "save_model", None):
        check_writable(args.save_model, "--save-model")
    if getattr(args, "out", None):
        check_writable(args.out, "--out", folder=args.command in ("compare", "paper"))


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``lmcontrol`` console script.

    Exit status 0 on success, 2 on a usage or input error (``lmcontrol: error: ...``, never a
    traceback) and on an uncertified answer; 130 when interrupted.
    """
    args = build_parser().parse_args(argv)
    try:
        _check_args(args)
        return int(args.func(args))
    except LmcontrolError as e:
        print(f"lmcontrol: error: {e}", file=sys.stderr)
    except OSError as e:
        print(f"lmcontrol: error: {e}", file=sys.stderr)
    except KeyboardInterrupt:
        print("lmcontrol: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # a bug: say so in one line instead of a traceback
        print(f"lmcontrol: error: unexpected {type(e).__name__}: {e} (this is a bug in "
              "lmcontrol; please report it)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
