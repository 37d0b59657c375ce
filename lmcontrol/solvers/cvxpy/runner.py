"""The shared runner of every backend that goes through cvxpy.

A backend subclasses :class:`CvxpyBackend`, names the cvxpy solver, its defaults and how a time
limit is written for it, and is listed in :data:`lmcontrol.solvers.registry.REGISTRY`.
Nothing here imports cvxpy at module import time. :func:`run_cvxpy` then

1. builds the LP of the requested form with :mod:`lmcontrol.lp` (or re-uses the one built for
   the same model, form and scaling: models are immutable, so only ``gamma.value`` changes and
   cvxpy's DPP cache makes the re-compile cheap);
2. optionally scales the data (``scale=True``, the default for the first-order solvers OSQP,
   SCS and PDLP, and for GLOP, whose tolerances are absolute): m is divided by ``max m`` and
   G by ``max G``; since the optimal theta is linear in m and the optimal V linear in G, V and
   theta are multiplied back exactly (HiGHS gains nothing from it and Clarabel loses accuracy,
   measured at 40 x 40, so they run unscaled);
3. checks every solver option with the solver itself before solving
   (:meth:`CvxpyBackend.check_solver_options`: Clarabel's and OSQP's settings objects, SCS and
   SciPy on a one-variable probe problem, HiGHS's ``setOptionValue``, the two names cvxpy's
   OR-Tools interfaces read), so an unknown or ill-typed option raises
   :class:`~lmcontrol.errors.InputError` on every backend, as it does for ``"pi"``, ``"vi"``
   and the highspy backends;
4. solves with ``warm_start=False`` (cvxpy would otherwise warm-start HiGHS and OSQP from the
   previous answer, which falsifies timings and hides failures), the backend's defaults merged
   under the user's options, and the time limit mapped to the solver's own option;
5. maps cvxpy's status into the shared set and reads V and theta from variables and constraint
   duals (sign conventions in :mod:`lmcontrol.lp`) *only* when a solution is present (cvxpy fills
   ``.value`` even for inaccurate or time-limited runs; the registry certifies every answer);
6. reads a stop at a limit as ``"time_limit"`` whatever cvxpy calls it: SCS words its
   iteration or time limit as ``optimal_inaccurate`` and even ``unbounded_inaccurate`` (on a
   feasible LP), SciPy as ``optimal_inaccurate``, and SciPy and GLOP return no solution at a
   time limit, which cvxpy raises as a failure;
7. on a primal ``"infeasible"``, hands the solver's Farkas ray (the balance constraint's dual
   value, where cvxpy gives one) to :func:`lmcontrol.solve`, which verifies it (or finds its own
   proof) before reporting ``"infeasible"``.

Measured timings and accuracies of every backend live in ``benchmarks/`` (``bench_solvers.py``
and ``benchmarks/results/``), not here.

Structural facts used in the status mapping: ``V = 0`` is feasible for the dual LP (G >= 0), and
the primal objective is bounded below by 0 (G >= 0, theta >= 0). So a solver's "infeasible or
unbounded" means "primal infeasible" in the primal form and "dual unbounded" in the dual form,
while a claimed "unbounded" primal or "infeasible" dual cannot be true and is reported ``error``.
"""

from __future__ import annotations

import importlib.util
import time
import weakref
from typing import TYPE_CHECKING, Any

import numpy as np

from ...errors import InputError, SolverError
from ...mdp.restricted import RestrictedMDP
from ...status import Status
from ..base import Backend, BackendResult, positive_option

if TYPE_CHECKING:  # pragma: no cover
    from ...lp.problems import MeasureLP, ValueLP

__all__ = ["CvxpyBackend", "run_cvxpy", "build_lp", "clear_lp_cache", "map_status",
           "scaling_for", "native_detail", "option_error", "check_proto_options"]

#: Built LPs, per restricted model (immutable, so an LP can never go stale), form and scaling.
_LP_CACHE: weakref.WeakKeyDictionary[RestrictedMDP, dict[tuple, Any]] = \
    weakref.WeakKeyDictionary()
#: How many LPs are kept per model.
LP_CACHE_SIZE = 4

#: Options the runner consumes itself; everything else goes to the cvxpy solver.
RUNNER_OPTIONS = ("scale", "canon_backend", "reuse")


def clear_lp_cache() -> None:
    """Forget every LP the runner has built (frees their memory)."""
    _LP_CACHE.clear()


def scaling_for(mdp: RestrictedMDP, scale: Any) -> tuple[float, float]:
    """``(scale_m, scale_G)`` for ``scale``: False -> (1, 1); True -> (max m1, max G1).

    A pair of positive numbers is used as given.
    """
    if scale is None or scale is False:
        return 1.0, 1.0
    if scale is True:
        sm = float(np.max(mdp.m1)) if mdp.m1.size else 1.0
        sg = float(np.max(mdp.G1)) if mdp.G1.size else 1.0
        return (sm if sm > 0 else 1.0), (sg if sg > 0 else 1.0)
    try:
        sm, sg = (float(v) for v in scale)
    except (TypeError, ValueError):
        raise InputError("scale", scale, "Use scale=True (divide m by max m and G by max G), "
                         "scale=False, or a pair (scale_m, scale_G) of positive numbers.") from None
    if not (np.isfinite(sm) and np.isfinite(sg) and sm > 0 and sg > 0):
        raise InputError("scale", scale, "Both scale factors must be positive and finite.")
    return sm, sg


def build_lp(mdp: RestrictedMDP, gamma: float, form: str, scale: tuple[float, float] = (1, 1),
             reuse: bool = True) -> tuple[MeasureLP | ValueLP, float, bool]:
    """The LP of ``form`` at ``gamma``: ``(lp, build_seconds, reused)``.

    With ``reuse`` an LP built earlier for the same (immutable) model, form and scaling is
    taken from the cache and only its gamma parameter is set.
    """
    from ...lp.problems import measure_lp, value_lp

    if form not in ("primal", "dual"):
        raise InputError("form", form, "Use form='primal' or form='dual'.")
    sm, sg = float(scale[0]), float(scale[1])
    key = (form, sm, sg)
    t0 = time.perf_counter()
    per_model = _LP_CACHE.setdefault(mdp, {})
    if reuse and key in per_model:
        lp = per_model.pop(key)
        per_model[key] = lp  # most recently used last
        lp.gamma.value = float(gamma)
        return lp, time.perf_counter() - t0, True
    builder = measure_lp if form == "primal" else value_lp
    lp = builder(mdp, gamma, scale_m=sm, scale_G=sg)
    if reuse:
        per_model[key] = lp
        while len(per_model) > LP_CACHE_SIZE:
            per_model.pop(next(iter(per_model)))
    return lp, time.perf_counter() - t0, False


def map_status(cvxpy_status: str | None, form: str,
               infeasible_or_unbounded: bool = False) -> tuple[Status, str]:
    """cvxpy's status -> ``(shared status, message)`` for the LP ``form`` that was solved.

    ``infeasible_or_unbounded``: the solver words "infeasible or unbounded" as ``infeasible``
    (GLOP does when its presolve decides). The value LP is feasible, so for the dual form such
    an ``infeasible`` is read as ``unbounded``.
    """
    import cvxpy.settings as s

    st = cvxpy_status
    if infeasible_or_unbounded and form == "dual" and st in (s.INFEASIBLE,
                                                             s.INFEASIBLE_INACCURATE):
        return Status.UNBOUNDED, (f"the solver reported {st}, which for it means infeasible or "
                           "unbounded; the value LP is feasible (V = 0), so it is unbounded")
    if st == s.OPTIMAL:
        return Status.OPTIMAL, ""
    if st == s.OPTIMAL_INACCURATE:
        return Status.OPTIMAL_INACCURATE, "the solver reported optimal_inaccurate"
    if st in (s.INFEASIBLE, s.INFEASIBLE_INACCURATE):
        inacc = st == s.INFEASIBLE_INACCURATE
        if form == "primal":
            return Status.INFEASIBLE, ("the solver reported infeasible_inaccurate (infeasibility "
                                "detected at a loose tolerance)" if inacc else "")
        return Status.ERROR, (f"the solver reported the value LP {st}, which cannot be: V = 0 is "
                       "feasible since G >= 0; a numerical failure")
    if st in (s.UNBOUNDED, s.UNBOUNDED_INACCURATE):
        inacc = st == s.UNBOUNDED_INACCURATE
        if form == "dual":
            return Status.UNBOUNDED, ("the solver reported unbounded_inaccurate (unboundedness "
                               "detected at a loose tolerance)" if inacc else "")
        return Status.ERROR, (f"the solver reported the measure LP {st}, which cannot be: its "
                       "objective is >= 0 since G >= 0 and theta >= 0; a numerical failure")
    if st == getattr(s, "INFEASIBLE_OR_UNBOUNDED", "infeasible_or_unbounded"):
        if form == "primal":
            return Status.INFEASIBLE, ("the solver reported infeasible_or_unbounded; the measure "
                                       "LP is bounded below, so it is infeasible")
        return Status.UNBOUNDED, ("the solver reported infeasible_or_unbounded; the value LP is "
                           "feasible (V = 0), so it is unbounded")
    if st == s.USER_LIMIT:
        return Status.TIME_LIMIT, "the solver stopped at a user limit (time or iteration limit)"
    return Status.ERROR, f"the solver returned status {st!r}"


def native_detail(problem: Any) -> str:
    """The solver's own status words where cvxpy keeps them (SCS, OSQP, Clarabel), else ""."""
    stats = getattr(problem, "solver_stats", None)
    extra = getattr(stats, "extra_stats", None) if stats is not None else None
    if extra is None:
        return ""
    try:
        if isinstance(extra, dict):
            info = extra.get("info")
            if isinstance(info, dict) and isinstance(info.get("status"), str):
                return info["status"]  # SCS
            return ""
        info = getattr(extra, "info", None)
        if info is not None and isinstance(getattr(info, "status", None), str):
            return info.status  # OSQP
        st = getattr(extra, "status", None)  # Clarabel
        return str(st) if st is not None and not isinstance(st, int | float) else ""
    except Exception:  # pragma: no cover - best effort only
        return ""


def _limit_words(detail: str) -> bool:
    d = detail.lower()
    return any(w in d for w in ("reached max_iters", "reached time_limit", "maximum iterations",
                                "time limit reached", "maxiterations", "maxtime"))


def _at_time_limit(wall: float, time_limit: float | None) -> bool:
    return time_limit is not None and wall >= 0.9 * float(time_limit)


def _recordable(value: Any) -> Any:
    """Protobuf parameters (GLOP, PDLP) as one line of text, for ``Solution.options``."""
    if hasattr(value, "SerializeToString") and hasattr(value, "ListFields"):
        try:
            from google.protobuf import text_format

            return f"{type(value).__name__}({text_format.MessageToString(value, as_one_line=True)})"
        except Exception:  # pragma: no cover - fall back to repr
            return repr(value)
    return value


def _join(a: str, b: str) -> str:
    return b if not a else f"{a}; {b}"


def _solution_present(status: Status) -> bool:
    return status in (Status.OPTIMAL, Status.OPTIMAL_INACCURATE, Status.TIME_LIMIT)


def run_cvxpy(
    backend: CvxpyBackend,
    mdp: RestrictedMDP,
    gamma: float,
    form: str,
    options: dict[str, Any],
    time_limit: float | None,
) -> BackendResult:
    """Solve ``form`` at ``gamma`` with ``backend``'s cvxpy solver; see the module docstring.

    Runner options (popped from ``options``): ``scale`` (bool or pair, default False: the
    chain :func:`lmcontrol.solve` hands every LP backend is already normalized to max G = max m
    = 1, :meth:`~lmcontrol.mdp.RestrictedMDP.normalized`; a pair applies further factors),
    ``canon_backend`` (default
    :data:`lmcontrol.lp.DEFAULT_CANON_BACKEND`) and ``reuse`` (True: re-use a built LP). Every
    other option goes to the solver, over ``backend.defaults``. The solver runs verbosely (its
    output is captured into the Solution's log, or shown with ``lmc.solve(..., verbose=True)``).
    """
    import cvxpy as cp

    from ...lp.problems import DEFAULT_CANON_BACKEND

    opts = dict(options)
    scale = opts.pop("scale", False)
    canon_backend = opts.pop("canon_backend", DEFAULT_CANON_BACKEND)
    reuse = opts.pop("reuse", True)
    if not isinstance(reuse, bool):
        raise InputError("reuse", reuse, "Give True or False.")
    if "verbose" in opts:
        raise InputError("verbose", opts["verbose"], "Pass verbose= to lmc.solve itself (it "
                         "shows the solver's output instead of capturing it).")
    solver_opts = backend.solver_options(opts, time_limit)
    backend.check_solver_options(solver_opts)  # unknown or ill-typed: InputError, before solving
    sm, sg = scaling_for(mdp, scale)
    used = {**{k: _recordable(v) for k, v in solver_opts.items()}, "scale": scale,
            "scale_m": sm, "scale_G": sg, "canon_backend": canon_backend}

    try:
        lp, build_time, reused = build_lp(mdp, gamma, form, (sm, sg), reuse=reuse)
    except InputError:
        raise
    except MemoryError as e:
        raise SolverError(f"building the {form} LP for cvxpy ran out of memory") from e

    t0 = time.perf_counter()
    try:
        lp.problem.solve(solver=backend.solver, warm_start=False, verbose=False,
                         canon_backend=canon_backend, **backend.copy_options(solver_opts))
    except cp.error.SolverError as e:
        wall = time.perf_counter() - t0
        if _at_time_limit(wall, time_limit):
            # SciPy and GLOP return no solution at their time limit and cvxpy raises
            return BackendResult(status=Status.TIME_LIMIT, native_status="SolverError",
                                 compile_time=build_time, solve_time=wall,
                                 message=f"the solver stopped at the time limit "
                                 f"({time_limit:g} s) without a solution (cvxpy: {e})",
                                 options=used,
                                 info={"build_time": build_time, "reused_lp": reused,
                                       "wall_time": wall, "cvxpy_solver": backend.solver},
                                 time_limit_hit=True)
        raise SolverError(f"cvxpy solver {backend.solver} failed on the {form} LP: {e}") from e
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as e:  # any crash inside cvxpy or the solver is a backend failure
        raise SolverError(f"cvxpy solver {backend.solver} raised {type(e).__name__} on the "
                          f"{form} LP: {e}") from e
    wall = time.perf_counter() - t0

    prob = lp.problem
    compile_time = float(prob.compilation_time or 0.0) + build_time
    stats = prob.solver_stats
    solve_time = getattr(stats, "solve_time", None) if stats is not None else None
    if solve_time is None or not np.isfinite(solve_time):
        solve_time = max(wall - float(prob.compilation_time or 0.0), 0.0)
    iters = getattr(stats, "num_iters", None) if stats is not None else None
    native = str(prob.status)
    status, message = map_status(prob.status, form, backend.infeasible_or_unbounded)
    detail = native_detail(prob)
    if detail:
        native = f"{native} ({detail})"
    if _limit_words(detail) or (status is Status.OPTIMAL_INACCURATE
                                and _at_time_limit(solve_time, time_limit)):
        # SCS words "stopped at a limit" as optimal_inaccurate or even unbounded_inaccurate
        # (measured on a feasible LP at max_iters = 5), SciPy as optimal_inaccurate: a limit
        status = Status.TIME_LIMIT
        message = (f"the solver stopped at its iteration or time limit ({native}); the "
                   "registry checks its last iterate but does not call it optimal")
    info: dict[str, Any] = {}
    ray = None
    if status.is_infeasibility_claim:
        ray = _ray(lp, form)

    V = theta = None
    objective = float("nan")
    if _solution_present(status):
        try:
            V, theta = lp.values()
        except SolverError:
            V = theta = None
        if V is None or theta is None:
            if status is not Status.TIME_LIMIT:
                status = Status.ERROR
                message = ("the solver reported " + native
                           + " but cvxpy returned no primal or dual values")
        objective = lp.objective()
    info.update({"build_time": build_time, "reused_lp": reused, "cvxpy_compile_time":
                 float(prob.compilation_time or 0.0), "wall_time": wall,
                 "cvxpy_solver": backend.solver})
    return BackendResult(status=status, native_status=native, V=V, theta=theta,
                         objective=float(objective),
                         iterations=None if iters is None else int(iters),
                         compile_time=compile_time, solve_time=float(solve_time),
                         message=message, options=used, info=info, farkas_candidate=ray,
                         time_limit_hit=status is Status.TIME_LIMIT)


def _ray(lp: Any, form: str) -> np.ndarray | None:
    """The solver's Farkas direction, where cvxpy keeps one, as a candidate w (unscaled sign).

    Primal form: the balance constraint's dual value is a certificate of infeasibility (cvxpy's
    sign: ``V = +dual_value``, see :mod:`lmcontrol.lp`); dual form: the direction of V along
    which the value LP is unbounded is not exposed by cvxpy, so None.
    """
    if form != "primal":
        return None
    ray = getattr(getattr(lp, "balance", None), "dual_value", None)
    if ray is None:
        return None
    w = np.asarray(ray, dtype=float).ravel()
    if not np.all(np.isfinite(w)) or not np.any(w):
        return None
    return w if w.max() >= -w.min() else -w


class CvxpyBackend(Backend):
    """A backend that hands the LP to cvxpy's solver :attr:`solver`.

    Subclasses set ``name``, ``solver`` (the cvxpy name), ``requires`` (``("cvxpy",
    package)``), ``defaults`` (solver options merged under the user's) and
    ``time_limit_option`` (the solver's own name for a limit in seconds), or override
    :meth:`solver_options` where a limit is written differently.
    """

    install_hint = "pip install lmcontrol (cvxpy and the solver are core dependencies)"

    #: cvxpy's name of the solver, e.g. ``"HIGHS"``
    solver: str = ""
    #: the distribution whose version :meth:`version` reports (default: ``package``)
    distribution: str = ""
    #: solver options merged under the user's
    defaults: dict[str, Any] = {}
    #: the solver's option for a time limit in seconds ("" when there is none)
    time_limit_option: str = ""
    #: the solver's "infeasible" may mean "infeasible or unbounded" (see :func:`map_status`)
    infeasible_or_unbounded: bool = False

    def available(self) -> bool:
        """The packages are installed and cvxpy lists :attr:`solver` among its solvers."""
        if not super().available():
            return False
        return self.solver in _installed_cvxpy_solvers()

    def solver_options(self, options: dict[str, Any], time_limit: float | None) -> dict[str, Any]:
        """The solver options: defaults, then the user's, then the time limit."""
        out = {**self.copy_options(self.defaults), **options}
        if time_limit is not None and self.time_limit_option:
            out[self.time_limit_option] = float(time_limit)
        return out

    def check_solver_options(self, options: dict[str, Any]) -> None:
        """Raise :class:`~lmcontrol.errors.InputError` for an option the solver would not take.

        Every backend asks the solver itself (its settings object, or a one-variable probe
        problem), so that an unknown name or an ill-typed value is refused *before* the solve on
        every backend alike, instead of failing inside cvxpy (status ``"error"``) on some and
        being silently ignored on others.
        """
        raise NotImplementedError(f"backend {self.name!r} does not check its options")

    @staticmethod
    def copy_options(options: dict[str, Any]) -> dict[str, Any]:
        """A copy deep enough that cvxpy, which edits option dicts in place, leaves ours."""
        return {k: (dict(v) if isinstance(v, dict) else v) for k, v in options.items()}

    def run(self, mdp: RestrictedMDP, gamma: float, form: str, options: dict[str, Any],
            time_limit: float | None) -> BackendResult:
        return run_cvxpy(self, mdp, gamma, form, options, time_limit)


def check_proto_options(solver: str, options: dict[str, Any], proto: type) -> None:
    """The options of cvxpy's OR-Tools interfaces (GLOP, PDLP): ``parameters_proto`` (an
    instance of ``proto``) and ``time_limit_sec`` (seconds); cvxpy ignores any other name."""
    known = ("parameters_proto", "time_limit_sec")
    for key, value in options.items():
        if key not in known:
            raise option_error(solver, key, value, known)
    given = options.get("parameters_proto")
    if given is not None and not isinstance(given, proto):
        raise option_error(solver, "parameters_proto", given,
                           detail=f"give an {proto.__module__}.{proto.__name__}")
    if "time_limit_sec" in options:
        positive_option("time_limit_sec", options["time_limit_sec"])


def option_error(solver: str, key: str, value: Any, known: Any = None,
                 detail: str = "") -> InputError:
    """The InputError for option ``key`` that ``solver`` refuses (unknown name or bad value)."""
    if known is not None:
        names = ", ".join(sorted(known))
        fix = (f"Solver {solver!r} takes the options {names} (and lmcontrol's "
               f"{', '.join(RUNNER_OPTIONS)}).")
        problem = "unknown option"
    else:
        fix = f"Check the name and type against solver {solver!r}'s documentation."
        problem = "rejected by the solver"
    if detail:
        fix = f"{detail}. {fix}"
    return InputError(key, value, fix, problem=problem)


_CVXPY_SOLVERS: list[str] | None = None


def _installed_cvxpy_solvers() -> list[str]:
    """cvxpy's installed solvers (asked once; importing cvxpy takes about a second)."""
    global _CVXPY_SOLVERS
    if _CVXPY_SOLVERS is None:
        try:
            if importlib.util.find_spec("cvxpy") is None:
                _CVXPY_SOLVERS = []
            else:
                import cvxpy as cp

                _CVXPY_SOLVERS = list(cp.installed_solvers())
        except Exception:  # pragma: no cover - a broken cvxpy counts as absent
            _CVXPY_SOLVERS = []
    return _CVXPY_SOLVERS
