"""Each backend's declarative status table (issue 20, item 5): it covers every native status
code its solver can return, names each code as the solver does, and a stop at a time or
iteration limit is ``time_limit`` because the native code says so (no message is parsed, no
wall clock compared with the limit)."""

from __future__ import annotations

import warnings

import pytest
from problems import chain_model

import lmcontrol as lmc
from lmcontrol.solvers import get_backend
from lmcontrol.solvers.cvxpy.clarabel import CLARABEL_STATUS
from lmcontrol.solvers.cvxpy.glop import GLOP_STATUS
from lmcontrol.solvers.cvxpy.osqp import OSQP_STATUS
from lmcontrol.solvers.cvxpy.pdlp import PDLP_STATUS
from lmcontrol.solvers.cvxpy.scipy import SCIPY_STATUS
from lmcontrol.solvers.cvxpy.scs import SCS_STATUS
from lmcontrol.solvers.highspy import HIGHS_STATUS
from lmcontrol.solvers.status_table import Verdict, lookup

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

TABLES = {"highspy": HIGHS_STATUS, "scs": SCS_STATUS, "osqp": OSQP_STATUS,
          "clarabel": CLARABEL_STATUS, "scipy": SCIPY_STATUS, "glop": GLOP_STATUS,
          "pdlp": PDLP_STATUS}


def _solve(*args, **kwargs) -> lmc.Solution:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return lmc.solve(*args, **kwargs)


def _native_codes(backend: str) -> dict:
    """code -> name, from the installed solver package itself."""
    if backend == "highspy":
        import highspy

        return {name: name for name in highspy.HighsModelStatus.__members__}
    if backend == "scs":
        import scs

        return {v: k for k, v in vars(scs).items()
                if k.isupper() and isinstance(v, int) and k != "UNFINISHED"}  # never returned
    if backend == "osqp":
        import osqp

        return {int(m.value): name for name, m in osqp.SolverStatus.__members__.items()}
    if backend == "clarabel":
        import clarabel

        return {name: name for name in dir(clarabel.SolverStatus) if not name.startswith("_")}
    if backend == "scipy":  # linprog's documented statuses
        return {0: "OPTIMAL", 1: "LIMIT_REACHED", 2: "INFEASIBLE", 3: "UNBOUNDED",
                4: "NUMERICAL_DIFFICULTIES"}
    if backend == "glop":
        pytest.importorskip("ortools")
        from ortools.linear_solver import linear_solver_pb2

        return {v: k for k, v in linear_solver_pb2.MPSolverResponseStatus.items()}
    pytest.importorskip("ortools")
    from ortools.pdlp import solve_log_pb2

    return {v: k for k, v in solve_log_pb2.TerminationReason.items()}


@pytest.mark.parametrize("backend", sorted(TABLES))
def test_table_covers_every_native_code_by_its_name(backend):
    table, native = TABLES[backend], _native_codes(backend)
    assert set(table) == set(native)
    for code, verdict in table.items():
        assert isinstance(verdict, Verdict) and verdict.name == native[code]
        for form in ("primal", "dual"):
            status, sentence = verdict.for_form(form)
            assert isinstance(status, lmc.Status) and isinstance(sentence, str)
            if status in (lmc.Status.TIME_LIMIT, lmc.Status.ERROR):
                assert sentence, (backend, code, form)  # says what happened


LIMITS = {"highspy": {"kTimeLimit", "kIterationLimit", "kObjectiveBound", "kObjectiveTarget",
                      "kSolutionLimit"},
          "scs": {2, -6, -7}, "osqp": {7, 8}, "clarabel": {"MaxIterations", "MaxTime"},
          "scipy": {1}, "glop": {1, 6}, "pdlp": {4, 5, 8}}


@pytest.mark.parametrize("backend", sorted(TABLES))
def test_limit_codes_and_only_they_are_time_limit(backend):
    for code, verdict in TABLES[backend].items():
        for form in ("primal", "dual"):
            is_limit = verdict.for_form(form)[0] is lmc.Status.TIME_LIMIT
            assert is_limit == (code in LIMITS[backend]), (backend, code, form)


@pytest.mark.parametrize("backend", sorted(TABLES))
def test_structural_facts_per_form(backend):
    """A claimed infeasible value LP or unbounded measure LP cannot be true: error."""
    for verdict in TABLES[backend].values():
        primal, dual = verdict.primal[0], verdict.dual[0]
        assert primal not in (lmc.Status.UNBOUNDED, lmc.Status.UNBOUNDED_INACCURATE)
        assert dual not in (lmc.Status.INFEASIBLE, lmc.Status.INFEASIBLE_INACCURATE)
        if primal is lmc.Status.INFEASIBLE:
            assert dual in (lmc.Status.ERROR, lmc.Status.UNBOUNDED)


def test_unknown_code_is_an_error():
    assert lookup(SCS_STATUS, 42, "primal", "unknown")[0] is lmc.Status.ERROR
    assert lookup(HIGHS_STATUS, "kOptimal", "dual", "")[0] is lmc.Status.OPTIMAL


# ------------------------------------------------------------------ limits read from the code
LIMIT_RUNS = [
    ("scs", {"max_iters": 1}, "SOLVED_INACCURATE UNBOUNDED_INACCURATE INFEASIBLE_INACCURATE"),
    ("scs", {"time_limit_secs": 1e-9, "eps_abs": 1e-12, "eps_rel": 1e-12},
     "SOLVED_INACCURATE UNBOUNDED_INACCURATE INFEASIBLE_INACCURATE"),
    ("osqp", {"max_iter": 1, "polishing": False}, "OSQP_MAX_ITER_REACHED"),
    ("osqp", {"time_limit": 1e-9, "polishing": False}, "OSQP_TIME_LIMIT_REACHED"),
    ("clarabel", {"max_iter": 1}, "MaxIterations"),
    ("clarabel", {"time_limit": 1e-9}, "MaxTime"),
    ("scipy", {"maxiter": 1, "presolve": False}, "LIMIT_REACHED"),
    ("highs", {"simplex_iteration_limit": 1, "presolve": "off"}, "kIterationLimit"),
    ("highs", {"time_limit": 1e-9}, "kTimeLimit"),
    ("highspy", {"simplex_iteration_limit": 1, "presolve": "off"}, "kIterationLimit"),
]


@pytest.mark.parametrize("form", ["primal", "dual"])
@pytest.mark.parametrize(("solver", "options", "names"), LIMIT_RUNS,
                         ids=[f"{s}-{next(iter(o))}" for s, o, _ in LIMIT_RUNS])
def test_limit_is_time_limit_from_the_native_code(solver, options, names, form):
    if solver not in lmc.available_solvers():
        pytest.skip(f"{solver} not installed")
    sol = _solve(chain_model(0.5), 1.9, solver, form, **options)
    assert sol.status == "time_limit", sol.summary()
    assert sol.native_status.split(" ")[0] in names.split(), sol.native_status


def test_glop_iteration_limit_from_the_native_code():
    if "glop" not in lmc.available_solvers():
        pytest.skip("glop not installed")
    from ortools.glop import parameters_pb2

    p = parameters_pb2.GlopParameters(max_number_of_iterations=1, use_preprocessing=False)
    for form in ("primal", "dual"):
        sol = _solve(chain_model(0.5), 1.9, "glop", form, parameters_proto=p)
        assert sol.status == "time_limit", sol.summary()
        assert sol.native_status in ("MPSOLVER_NOT_SOLVED", "MPSOLVER_FEASIBLE")


def test_words_are_recorded_never_read(monkeypatch):
    """SCS's words say "reached max_iters"; without them the status is the same."""
    backend = type(get_backend("scs"))
    monkeypatch.setattr(backend, "native_words", lambda self, raw: "")
    sol = _solve(chain_model(0.5), 1.9, "scs", "dual", max_iters=5)
    assert sol.status == "time_limit" and sol.native_status == "UNBOUNDED_INACCURATE"
