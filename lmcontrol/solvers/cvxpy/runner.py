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
   under the user's options, and the time limit mapped to the solver's own option. It takes
   ``Problem.solve``'s three steps itself (``get_problem_data``, the solver's
   ``solve_via_data``, ``unpack_results``) so that it keeps the solver's raw result;
5. reads the claim from the solver's *native* status code in that raw result, through the
   backend's declarative :attr:`CvxpyBackend.status_table`
   (:mod:`lmcontrol.solvers.status_table`): a stop at a time or iteration limit is
   ``"time_limit"`` because the code says so (SCS's inaccurate codes, OSQP's
   ``MAX_ITER_REACHED``, Clarabel's ``MaxIterations``, SciPy's status 1, ...), with or without
   a solution; no solver message is parsed and no wall clock is compared with the limit;
6. reads V and theta from variables and constraint duals (sign conventions in
   :mod:`lmcontrol.lp.problems`) *only* when a solution is present (cvxpy fills ``.value`` even
   for inaccurate or time-limited runs; the registry certifies every answer);
7. on a primal ``"infeasible"``, hands the solver's Farkas ray (the balance constraint's dual
   value, where cvxpy gives one) to :func:`lmcontrol.solve`, which verifies it (or finds its own
   proof) before reporting ``"infeasible"``.

Measured timings and accuracies of every backend live in ``benchmarks/`` (``bench_solvers.py``
and ``benchmarks/results/``), not here.

The structural facts the status tables use (a claimed "unbounded" measure LP or "infeasible"
value LP cannot be true and is ``error``) are stated in :mod:`lmcontrol.solvers.status_table`.
"""

from __future__ import annotations

import importlib.util
import time
import weakref
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ...errors import InputError, SolverError
from ...mdp.restricted import RestrictedMDP
from ...status import Status
from ..base import Backend, BackendResult, positive_option
from ..status_table import StatusTable, lookup, native_text

if TYPE_CHECKING:  # pragma: no cover
    from ...lp.problems import MeasureLP, ValueLP

__all__ = ["CvxpyBackend", "run_cvxpy", "build_lp", "clear_lp_cache", "scaling_for",
           "option_error", "check_proto_options", "solve_keeping_code"]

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


@dataclass(frozen=True)
class _Plan:
    """What one :func:`run_cvxpy` call does: the solver's options, the data scaling, the
    runner's own options, and the options the Solution records."""

    solver_opts: dict[str, Any]
    scale: tuple[float, float]
    canon_backend: str
    reuse: bool
    recorded: dict[str, Any]


@dataclass(frozen=True)
class _Run:
    """What the solver returned: its native code (as text), the claim read from the backend's
    status table, whether cvxpy unpacked a solution, and the wall time of the solve."""

    native: str
    status: Status
    message: str
    unpacked: bool
    wall: float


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
    other option goes to the solver, over ``backend.defaults``.
    """
    plan = _plan(backend, mdp, options, time_limit)
    try:
        lp, build_time, reused = build_lp(mdp, gamma, form, plan.scale, reuse=plan.reuse)
    except MemoryError as e:
        raise SolverError(f"building the {form} LP for cvxpy ran out of memory") from e
    run = _solve(backend, lp, form, plan)
    return _result(backend, lp, form, plan, run,
                   {"build_time": build_time, "reused_lp": reused})


def _plan(backend: CvxpyBackend, mdp: RestrictedMDP, options: dict[str, Any],
          time_limit: float | None) -> _Plan:
    """Split the runner's options from the solver's and check both before any work."""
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
    recorded = {**{k: _recordable(v) for k, v in solver_opts.items()}, "scale": scale,
                "scale_m": sm, "scale_G": sg, "canon_backend": canon_backend}
    return _Plan(solver_opts, (sm, sg), canon_backend, reuse, recorded)


def _solve(backend: CvxpyBackend, lp: Any, form: str, plan: _Plan) -> _Run:
    """Compile, run the solver and unpack its answer, as ``Problem.solve`` does, but keeping
    the solver's raw result: the claim is read from its native status code."""
    import cvxpy as cp

    prob = lp.problem
    opts = backend.copy_options(plan.solver_opts)
    t0 = time.perf_counter()
    try:
        data, chain, inverse = prob.get_problem_data(
            backend.solver, canon_backend=plan.canon_backend, solver_opts=opts)
        raw = backend.solve_data(prob, chain, data, opts)
        code = backend.native_code(raw)
        unpacked = _unpack(prob, raw, chain, inverse)
    except cp.error.SolverError as e:
        raise SolverError(f"cvxpy solver {backend.solver} failed on the {form} LP: {e}") from e
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as e:  # any crash inside cvxpy or the solver is a backend failure
        raise SolverError(f"cvxpy solver {backend.solver} raised {type(e).__name__} on the "
                          f"{form} LP: {e}") from e
    wall = time.perf_counter() - t0
    table = backend.status_table
    status, message = lookup(table, code, form, f"the solver returned status {code!r}")
    native = native_text(table, code, backend.native_words(raw))
    if not unpacked and status is not Status.TIME_LIMIT and not status.is_infeasibility_claim:
        # cvxpy found no solution in the raw result: a solver failure, as Problem.solve raises
        raise SolverError(f"cvxpy solver {backend.solver} failed on the {form} LP: the solver "
                          f"returned {native}" + (f" ({message})" if message else ""))
    return _Run(native, status, message, unpacked, wall)


def _unpack(prob: Any, raw: Any, chain: Any, inverse: Any) -> bool:
    """Put the solver's answer into the problem's variables; False where cvxpy finds none
    (its status for the raw result is an error, e.g. no solution at a time limit)."""
    import cvxpy as cp

    try:
        prob.unpack_results(raw, chain, inverse)
    except cp.error.SolverError:
        return False
    return True


def _result(backend: CvxpyBackend, lp: Any, form: str, plan: _Plan, run: _Run,
            build: dict[str, Any]) -> BackendResult:
    """The BackendResult of a finished run: V and theta only when a solution is present."""
    prob = lp.problem
    cvxpy_compile = float(prob.compilation_time or 0.0)
    stats = prob.solver_stats if run.unpacked else None  # not stale stats of an earlier solve
    solve_time = getattr(stats, "solve_time", None)
    if solve_time is None or not np.isfinite(solve_time):
        solve_time = max(run.wall - cvxpy_compile, 0.0)
    iters = getattr(stats, "num_iters", None)
    status, message = run.status, run.message
    V = theta = None
    if run.unpacked and status in (Status.OPTIMAL, Status.OPTIMAL_INACCURATE, Status.TIME_LIMIT):
        try:
            V, theta = lp.values()
        except SolverError:
            V = theta = None
        if (V is None or theta is None) and status is not Status.TIME_LIMIT:
            status = Status.ERROR
            message = (f"the solver reported {run.native} but cvxpy returned no primal or "
                       "dual values")
    if status is Status.TIME_LIMIT and V is None:
        message = _join(message, "the solver returned no solution")
    ray = _ray(lp, form) if run.unpacked and status.is_infeasibility_claim else None
    info = {**build, "cvxpy_compile_time": cvxpy_compile, "wall_time": run.wall,
            "cvxpy_solver": backend.solver}
    return BackendResult(status=status, native_status=run.native, V=V, theta=theta,
                         iterations=None if iters is None else int(iters),
                         compile_time=cvxpy_compile + build["build_time"],
                         solve_time=float(solve_time), message=message, options=plan.recorded,
                         info=info, farkas_candidate=ray)


def _ray(lp: Any, form: str) -> np.ndarray | None:
    """The solver's Farkas direction, where cvxpy keeps one, as a candidate w.

    Primal form: the balance constraint's dual value is a certificate of infeasibility (sign
    conventions in :mod:`lmcontrol.lp.problems`); dual form: the direction of V along which the
    value LP is unbounded is not exposed by cvxpy, so None. The solver's sign is not relied on:
    the sign that makes the larger entries positive is offered, and lmcontrol's Farkas check
    decides.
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
    #: the solver's native status code -> the shared status and a sentence, per LP form
    #: (:mod:`lmcontrol.solvers.status_table`); the code is read by :meth:`native_code`
    status_table: StatusTable = {}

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

    def solve_data(self, problem: Any, chain: Any, data: Any, options: dict[str, Any]) -> Any:
        """Run the solver on cvxpy's compiled ``data``; returns the solver's raw result (what
        ``Problem.solve`` hands to ``unpack_results``)."""
        return chain.solve_via_data(problem, data, False, False, options)

    def native_code(self, raw: Any) -> Hashable:
        """The solver's own status code in its raw result (a key of :attr:`status_table`)."""
        raise NotImplementedError(f"backend {self.name!r} does not read its native status")

    def native_words(self, raw: Any) -> str:
        """The solver's own status words, where it has them (recorded, never parsed)."""
        return ""

    def run(self, mdp: RestrictedMDP, gamma: float, form: str, options: dict[str, Any],
            time_limit: float | None) -> BackendResult:
        return run_cvxpy(self, mdp, gamma, form, options, time_limit)


def solve_keeping_code(problem: Any, chain: Any, data: Any, options: dict[str, Any],
                       read: Callable[[Any], int]) -> dict[str, Any]:
    """Run cvxpy's OR-Tools interface (GLOP, PDLP), whose raw result keeps only cvxpy's own
    status, keeping the native code as ``raw["native_status"]``.

    The interface's ``_status_map`` (which receives GLOP's ``MPSolutionResponse`` or PDLP's
    ``SolveLog``) is wrapped in a subclass; ``read`` takes the code from its argument. Where
    the interface never reaches it (a refused parameter proto) the code is None.
    """
    seen: list[int] = []
    base = type(chain.solver)

    class Keeping(base):  # type: ignore[misc, valid-type]
        def _status_map(self, arg: Any) -> Any:
            seen.append(int(read(arg)))
            return super()._status_map(arg)

    raw = dict(Keeping().solve_via_data(data, False, False, options, None))
    raw["native_status"] = seen[-1] if seen else None
    return raw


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
