"""Run several backends on the same data and tabulate how their certified answers agree.

While each run solves, a ``Heartbeat`` tells a person which one runs and for how long: a
line on stderr when it starts (where no bar can be drawn) and one when it ends, with its wall
time, and on a terminal a bar between the two that counts the seconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import InputError
from ..model.transfer import TransferModel
from ..progress import Heartbeat
from ..solution import Solution
from ..status import Status
from ..validation import check_bool, check_choice, check_time_limit
from .base import FORMS
from .registry import available_solvers, get_backend
from .solve import DEFAULT_GAMMA, solve

__all__ = ["compare", "COLUMNS"]

COLUMNS = [
    "solver", "form", "status", "objective", "rel_objective_error", "duality_gap",
    "primal_residual", "dual_infeasibility", "complementarity", "multi_control_boxes",
    "max_split", "certificate_ok", "V_agreement", "policy_agreement", "iterations",
    "compile_s", "solve_s", "total_s", "version", "message",
]


def compare(
    model: TransferModel,
    gamma: float = DEFAULT_GAMMA,
    solvers: Sequence[str] | None = None,
    forms: Sequence[str] = ("primal", "dual"),
    *,
    time_limit: float | None = 60.0,
    options: dict[str, dict[str, Any]] | None = None,
    return_solutions: bool = False,
    quiet: bool = False,
    verbose: bool = False,
) -> Any:
    """Solve with every backend and form and compare the answers side by side.

    Parameters
    ----------
    model
        The :class:`~lmcontrol.TransferModel`.
    gamma
        The paper's gamma.
    solvers
        Backend names; default every installed one (:func:`lmcontrol.available_solvers`).
    forms
        LP forms to run, from ``("primal", "dual")``; a backend that solves only some forms
        runs those.
    time_limit
        Seconds each run may take (``None``: no limit).
    options
        Per-backend options, e.g. ``{"highs": {"presolve": "off"}}``.
    return_solutions
        Also return the list of :class:`~lmcontrol.Solution` objects.
    quiet
        Nothing on stderr. Otherwise each run reports itself there
        (``lmcontrol.progress.Heartbeat``): a line ``[k/n] solver (form): status,
        seconds s`` when it ends, a line when it starts where stderr is no terminal, and on a
        terminal a bar counting its elapsed seconds.
    verbose
        Let the backends print to the terminal (their output is otherwise captured into each
        :attr:`Solution.log <lmcontrol.Solution.log>`, warnings included).

    Returns
    -------
    pandas.DataFrame
        One row per (solver, form) with the columns :data:`COLUMNS`. ``rel_objective_error``,
        ``V_agreement`` (``max |V - V_ref| / (1 + max |V_ref|)``) and ``policy_agreement``
        (fraction of non-target boxes with the reference's control) are measured against the
        reference: the ``"optimal"`` answer with the smallest duality gap plus residuals.
    """
    try:
        import pandas as pd
    except ImportError as e:
        from ..errors import MissingExtraError

        raise MissingExtraError("pandas") from e
    runs, time_limit, options = _runs(model, solvers, forms, time_limit, options)
    quiet, verbose = check_bool("quiet", quiet), check_bool("verbose", verbose)
    sols = _solve_all(model, gamma, runs, options, time_limit=time_limit, verbose=verbose,
                      quiet=quiet)
    ref = _reference(sols)
    table = pd.DataFrame([_row(s, ref, model.nontarget) for s in sols], columns=COLUMNS)
    table.attrs["gamma"] = float(gamma)
    table.attrs["reference"] = None if ref is None else f"{ref.solver} ({ref.form})"
    return (table, sols) if return_solutions else table


def _runs(model: TransferModel, solvers: Sequence[str] | None, forms: Sequence[str],
          time_limit: float | None, options: dict[str, dict[str, Any]] | None
          ) -> tuple[list[tuple[str, str]], float | None, dict[str, dict[str, Any]]]:
    """The checked ``(solver, form)`` runs, time limit and per-solver options (every check
    before any solve: an unknown or missing solver fails here)."""
    if not isinstance(model, TransferModel):
        raise InputError("model", type(model).__name__, "Pass an lmcontrol.TransferModel.")
    if solvers is not None and (isinstance(solvers, str) or not isinstance(solvers, Sequence)
                                or not all(isinstance(s, str) for s in solvers)):
        raise InputError("solvers", solvers, "Give a list of solver names, e.g. ['pi', 'highs'] "
                         "(or None for every installed one).", problem="not a list of names")
    names = list(available_solvers() if solvers is None else solvers)
    if not names:
        raise InputError("solvers", solvers, "Give at least one solver name.")
    for name in names:
        get_backend(name)  # an unknown or missing solver fails before any solve
    if isinstance(forms, str) or not isinstance(forms, Sequence):
        raise InputError("forms", forms, "Give a sequence of forms, e.g. ('primal', 'dual').",
                         problem="not a sequence of forms")
    forms = tuple(check_choice("forms", f, FORMS) for f in forms)
    if not forms:
        raise InputError("forms", forms, "Give at least one of 'primal', 'dual'.")
    time_limit = check_time_limit(time_limit)
    options = options or {}
    if not isinstance(options, dict) or not all(isinstance(v, dict) for v in options.values()):
        raise InputError("options", options, "Give per-solver options as a dict of dicts, e.g. "
                         "{'highs': {'presolve': 'off'}}.")
    runs = [(name, form) for name in names for form in forms
            if form in get_backend(name).forms]
    return runs, time_limit, options


def _solve_all(model: TransferModel, gamma: float, runs: list[tuple[str, str]],
               options: dict[str, dict[str, Any]], *, time_limit: float | None, verbose: bool,
               quiet: bool) -> list[Solution]:
    """Every run in turn, each with its ``Heartbeat`` (no bar while the backends print)."""
    sols: list[Solution] = []
    for k, (name, form) in enumerate(runs, 1):
        with Heartbeat(f"[{k}/{len(runs)}] {name} ({form})", quiet=quiet, bar=not verbose) as beat:
            sol = solve(model, gamma, name, form, time_limit=time_limit, verbose=verbose,
                        **options.get(name, {}))
            beat.outcome = str(sol.status)
        sols.append(sol)
    return sols


def _row(s: Solution, ref: Solution | None, keep: np.ndarray) -> dict[str, Any]:
    """One table row: the answer, its certificate's numbers and its agreement with ``ref``."""
    c = s.certificate
    row: dict[str, Any] = {
        "solver": s.solver, "form": s.form, "status": str(s.status),
        "objective": s.objective,
        "rel_objective_error": np.nan, "duality_gap": np.nan, "primal_residual": np.nan,
        "dual_infeasibility": np.nan, "complementarity": np.nan,
        "multi_control_boxes": np.nan, "max_split": np.nan,
        "certificate_ok": bool(c.ok) if c is not None else False,
        "V_agreement": np.nan, "policy_agreement": np.nan, "iterations": s.iterations,
        "compile_s": s.times.get("compile", np.nan), "solve_s": s.times.get("solve", np.nan),
        "total_s": s.times.get("total", np.nan), "version": s.version, "message": s.message,
    }
    if c is not None:
        row.update(duality_gap=c.duality_gap, primal_residual=c.primal_residual,
                   dual_infeasibility=c.dual_infeasibility, complementarity=c.complementarity,
                   multi_control_boxes=c.multi_control_boxes, max_split=c.max_split)
    # solve() gives V and the policy together (from the certificate), a reference too
    if (ref is not None and ref.V is not None and ref.policy is not None
            and s.V is not None and s.policy is not None):
        # relative to the reference's own scale (never 1 + |x|: small-cost models would agree)
        row["rel_objective_error"] = _relative(abs(s.objective - ref.objective),
                                               abs(ref.objective))
        row["V_agreement"] = _relative(float(np.max(np.abs(s.V[keep] - ref.V[keep]), initial=0.0)),
                                       float(np.max(np.abs(ref.V[keep]), initial=0.0)))
        row["policy_agreement"] = float(np.mean(s.policy[keep] == ref.policy[keep]))
    return row


def _relative(diff: float, scale: float) -> float:
    """``diff / scale``; 0 for an exact match on a zero scale, inf for any other."""
    if scale > 0:
        return diff / scale
    return 0.0 if diff == 0 else float("inf")


def _reference(sols: list[Solution]) -> Solution | None:
    good = [s for s in sols if s.status is Status.OPTIMAL and s.certificate is not None]
    if not good:
        return None

    def badness(s: Solution) -> float:
        c = s.certificate
        assert c is not None
        return c.duality_gap + c.primal_residual + c.dual_infeasibility

    return min(good, key=badness)
