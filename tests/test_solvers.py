"""Every cvxpy backend on reference problems with hand-computed optima, infeasible models,
status mapping, and property tests on random small Markov decision problems."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from problems import chain_model, tie_model, trap_model

import lmcontrol as lmc
from lmcontrol.errors import InputError, SolverError
from lmcontrol.mdp import check_farkas, extract_policy, restrict
from lmcontrol.solvers import get_backend
from lmcontrol.solvers.cvxpy import runner as _cvxpy

CVXPY_BACKENDS = ("highs", "clarabel", "osqp", "scs", "glop", "pdlp", "scipy")
FIRST_ORDER = ("osqp", "scs", "pdlp")
VERTEX = ("highs", "glop", "scipy")  # simplex by default: basic (vertex) solutions
INSTALLED = [s for s in CVXPY_BACKENDS if s in lmc.available_solvers()]
FORMS = ("primal", "dual")

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def tol(solver: str) -> float:
    return 1e-4 if solver in FIRST_ORDER else 1e-6


def _solve(*args, **kwargs) -> lmc.Solution:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return lmc.solve(*args, **kwargs)


# ----------------------------------------------------------------------------- availability
def test_backends_registered_and_available():
    assert set(CVXPY_BACKENDS) <= set(lmc.solvers.registered_solvers())
    for name in ("highs", "clarabel", "osqp", "scs", "scipy"):  # hard dependencies
        assert name in lmc.available_solvers()
    for name in INSTALLED:
        b = get_backend(name)
        assert b.available() and b.version() not in ("", "unknown")
        assert b.description and "cvxpy" in b.requires


def test_unavailable_when_cvxpy_lacks_solver(monkeypatch):
    b = get_backend("highs")
    monkeypatch.setattr(b, "solver", "NOT_A_SOLVER")
    assert not b.available()


# ----------------------------------------------------------------------------- reference problems
@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("solver", INSTALLED)
def test_chain(solver, form):
    sol = _solve(chain_model(), 1.5, solver, form)
    assert sol.status == "optimal", sol.summary()
    t = tol(solver)
    assert sol.objective == pytest.approx(3.5, rel=t)
    assert np.allclose(sol.V, [0.0, 1.0, 2.5], atol=10 * t)
    assert np.allclose(sol.theta, [[0, 2.5, 1.0], [0, 0, 0]], atol=10 * t)
    assert sol.policy.tolist() == [-1, 0, 0]
    assert sol.certificate.ok and sol.certificate.multi_control_boxes == 0
    assert sol.times["compile"] >= 0 and sol.times["solve"] >= 0
    assert sol.times["total"] >= sol.times["solve"]


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("solver", INSTALLED)
def test_tie(solver, form):
    sol = _solve(tie_model(), 1.5, solver, form)
    assert sol.status in ("optimal", "optimal_inaccurate"), sol.summary()
    if solver not in FIRST_ORDER:
        assert sol.status == "optimal", sol.summary()
    t = tol(solver)
    assert sol.objective == pytest.approx(3.5, rel=t)
    assert np.allclose(sol.V, [0, 1.0, 2.5], atol=10 * t)
    th = sol.theta
    assert th[0, 2] == pytest.approx(1.0, abs=10 * t) and abs(th[1, 2]) < 10 * t
    assert th[0, 1] + th[1, 1] == pytest.approx(2.5, abs=10 * t)  # any split of box 1
    assert sol.policy[0] == -1 and sol.policy[1] in (0, 1) and sol.policy[2] == 0
    # the certificate counts split boxes honestly: recount from theta
    cert = sol.certificate
    pos = np.clip(th[:, 1:], 0, None)
    split = int(np.sum((pos > cert.tolerances.support * pos.sum(0)).sum(0) > 1))
    assert cert.multi_control_boxes == split
    share = pos[sol.policy[1:], [0, 1]] / pos.sum(0)
    assert cert.max_split == pytest.approx(float(np.max(1 - share)), abs=1e-12)
    if solver in VERTEX:
        assert split == 0  # a vertex puts box 1 on one control
    if solver == "clarabel":  # interior point: the centre of the optimal face, split evenly
        assert split == 1 and cert.max_split == pytest.approx(0.5, abs=1e-3)


@pytest.mark.parametrize("solver", INSTALLED)
@pytest.mark.parametrize(
    ("model", "gamma"),
    [(chain_model(0.5), 2.5), (trap_model(), 1.0), (trap_model(), 1.2)],
    ids=["gamma_too_large", "trap_gamma_1", "trap_gamma_1.2"],
)
def test_infeasible_reported_not_optimal(solver, model, gamma):
    primal = _solve(model, gamma, solver, "primal")
    assert primal.status == "infeasible", primal.summary()
    dual = _solve(model, gamma, solver, "dual")
    assert dual.status == "unbounded", dual.summary()
    for sol in (primal, dual):
        assert not sol.ok and np.isnan(sol.objective) and sol.V is None
        assert "gamma" in sol.message  # says what it means


@pytest.mark.parametrize("solver", [s for s in ("highs", "clarabel", "osqp", "scs")
                                    if s in INSTALLED])
def test_infeasibility_claim_verified(solver):
    sol = _solve(chain_model(0.5), 2.5, solver, "primal")
    assert sol.status == "infeasible"
    assert sol.farkas is not None and sol.farkas.verified, sol.message
    assert sol.claimed_status == "infeasible"
    assert sol.info["claim_check"] in ("backend ray, verified", "lmcontrol spectral decision")


def test_farkas_check_on_the_chain():
    mdp = restrict(chain_model(0.5))
    # d = (4, 10): d1 - 2.5 * 0.5 * d1 = -1, d2 - 2.5 * d1 = 0 (a tight row, decided exactly),
    # and staying only lowers it
    assert check_farkas(mdp, 2.5, np.array([4.0, 10.0])).verified
    bad = check_farkas(mdp, 1.5, np.array([4.0, 10.0]))  # a feasible gamma
    assert not bad.verified and bad.violation > 0.1
    assert not check_farkas(mdp, 2.5, np.array([-4.0, -10.0])).verified  # m'd < 0
    assert not check_farkas(mdp, 2.5, np.zeros(2)).verified


@pytest.mark.parametrize("solver", INSTALLED)
def test_just_below_gamma_max_is_feasible(solver):
    sol = _solve(chain_model(0.5), 1.5, solver, "dual")
    assert sol.status == "optimal", sol.summary()
    # V1 = 1 / (1 - 1.5 * 0.5) = 4, V2 = 1 + 1.5 * 4 = 7
    assert np.allclose(sol.V[1:], [4.0, 7.0], rtol=tol(solver))


# ----------------------------------------------------------------------------- options, limits
@pytest.mark.parametrize(
    ("solver", "key"),
    [("highs", "time_limit"), ("clarabel", "time_limit"), ("osqp", "time_limit"),
     ("scs", "time_limit_secs"), ("glop", "time_limit_sec"), ("pdlp", "time_limit_sec")],
)
def test_time_limit_maps_to_solver_option(solver, key):
    if solver not in INSTALLED:
        pytest.skip(f"{solver} not installed")
    opts = get_backend(solver).solver_options({}, 7.0)
    assert opts[key] == 7.0


def test_pdlp_parameters():
    if "pdlp" not in INSTALLED:
        pytest.skip("pdlp not installed")
    from ortools.pdlp import solvers_pb2

    user = solvers_pb2.PrimalDualHybridGradientParams()
    user.termination_criteria.iteration_limit = 99
    opts = get_backend("pdlp").solver_options(
        {"eps_optimal_relative": 1e-5, "parameters_proto": user}, 4.0)
    p = opts["parameters_proto"]
    crit = p.termination_criteria.simple_optimality_criteria
    assert crit.eps_optimal_relative == 1e-5 and crit.eps_optimal_absolute == 1e-7
    assert p.termination_criteria.iteration_limit == 99 and opts["time_limit_sec"] == 4.0


def test_scale_option_checked():
    model = restrict(chain_model())
    assert _cvxpy.scaling_for(model, False) == (1.0, 1.0)
    assert _cvxpy.scaling_for(model, True) == (1.0, 2.0)
    assert _cvxpy.scaling_for(model, (3, 4)) == (3.0, 4.0)
    for bad in ("yes", (0, 1), (1, float("nan"))):
        with pytest.raises(lmc.errors.InputError, match="scale"):
            _cvxpy.scaling_for(model, bad)


def test_scipy_options_nested():
    opts = get_backend("scipy").solver_options({"presolve": False}, 3.0)
    assert opts == {"scipy_options": {"method": "highs", "presolve": False, "time_limit": 3.0}}


def test_highs_solver_option_renamed():
    opts = get_backend("highs").solver_options({"highs_solver": "ipm"}, None)
    assert opts == {"highs_options": {"solver": "ipm"}}
    sol = _solve(chain_model(), 1.5, "highs", "primal", highs_solver="ipm")
    assert sol.status == "optimal"


def test_options_pass_through_and_are_recorded():
    sol = _solve(chain_model(), 1.5, "osqp", "dual", max_iter=1234, scale=False)
    assert sol.options["max_iter"] == 1234 and sol.options["scale"] is False
    assert sol.options["scale_m"] == 1.0 and sol.options["eps_abs"] == 1e-7


def test_iteration_limit_is_honest():
    sol = _solve(chain_model(0.5), 1.9, "osqp", "primal", max_iter=5, polishing=False)
    assert sol.status == "time_limit", sol.summary()
    assert sol.iterations is not None and sol.iterations <= 5


def test_scs_limit_is_a_limit():
    """SCS labels its unconverged iterate at max_iters UNBOUNDED_INACCURATE (on a feasible
    value LP): its code alone says it stopped at a limit; its words are only recorded."""
    sol = _solve(chain_model(0.5), 1.9, "scs", "dual", max_iters=5, eps_abs=1e-12,
                 eps_rel=1e-12)
    assert sol.status == "time_limit", sol.summary()
    assert sol.native_status.startswith("UNBOUNDED_INACCURATE") and "max_iters" in sol.native_status


def test_limit_without_a_solution_is_time_limit_from_the_code():
    """SciPy's linprog returns no solution at its limit (status 1, x None); cvxpy would raise.
    The status comes from the code, not from how long the run took."""
    _cvxpy.clear_lp_cache()
    sol = _solve(chain_model(), 1.5, "scipy", "primal", maxiter=1, presolve=False)
    assert sol.status == "time_limit" and "limit" in sol.message, sol.summary()
    assert sol.native_status.startswith("LIMIT_REACHED") and sol.V is None


def test_no_wall_clock_heuristic(monkeypatch):
    """A run that takes longer than its time limit but whose solver says optimal is optimal;
    a failure without a solution is an error, however long it took."""
    import time

    from lmcontrol.solvers.cvxpy.scipy import ScipyBackend

    real = ScipyBackend.solve_data

    def slow(self, *args, **kwargs):
        time.sleep(0.06)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(ScipyBackend, "solve_data", slow)
    _cvxpy.clear_lp_cache()
    assert _solve(chain_model(), 1.5, "scipy", "primal", time_limit=0.05).status == "optimal"

    def failed(self, problem, chain, data, options):
        out = real(self, problem, chain, data, options)
        out["status"], out["x"] = 4, None  # linprog's "numerical difficulties", no solution
        time.sleep(0.06)
        return out

    monkeypatch.setattr(ScipyBackend, "solve_data", failed)
    sol = _solve(chain_model(), 1.5, "scipy", "primal", time_limit=0.05)
    assert sol.status == "error" and "NUMERICAL_DIFFICULTIES" in sol.message, sol.summary()
    _cvxpy.clear_lp_cache()


def test_solver_crash_becomes_error(monkeypatch):
    def crash(self, *args, **kwargs):
        raise ValueError("the solver crashed")

    monkeypatch.setattr(_cvxpy.CvxpyBackend, "solve_data", crash)
    sol = _solve(chain_model(), 1.5, "highs", "primal")
    assert sol.status == "error" and "HIGHS" in sol.message and "crashed" in sol.message
    with pytest.raises(SolverError) as info:
        _solve(chain_model(), 1.5, "highs", "primal", raise_on_error=True)
    assert isinstance(info.value.__cause__, ValueError)


@pytest.mark.parametrize("solver", lmc.available_solvers())
def test_unknown_option_is_refused_before_solving_on_every_backend(solver, monkeypatch):
    """Issue 9: an unknown option raised on some backends, returned status "error" on others
    (cvxpy's HiGHS, Clarabel, OSQP, SCS) and was silently ignored by GLOP, PDLP and SciPy."""
    import cvxpy as cp
    import highspy

    from lmcontrol.solvers import dp

    def no_solve(*args, **kwargs):
        raise AssertionError("the solver ran despite an unknown option")

    monkeypatch.setattr(cp.Problem, "solve", no_solve)
    monkeypatch.setattr(_cvxpy.CvxpyBackend, "solve_data", no_solve)
    for backend in ("glop", "pdlp"):
        if backend in INSTALLED:
            monkeypatch.setattr(type(get_backend(backend)), "solve_data", no_solve)
    monkeypatch.setattr(highspy.Highs, "run", no_solve)
    monkeypatch.setattr(dp, "policy_iteration", no_solve)
    monkeypatch.setattr(dp, "value_iteration", no_solve)
    with pytest.raises(InputError) as info:
        lmc.solve(chain_model(), 1.5, solver, no_such_option_xyz=1)
    assert info.value.argument == "no_such_option_xyz"
    assert "no_such_option_xyz" in str(info.value)


BAD_VALUES = {"highs": {"time_limit": "x"}, "highspy": {"threads": "x"},
              "clarabel": {"max_iter": "x"}, "osqp": {"max_iter": "x"},
              "scs": {"max_iters": -3}, "scipy": {"dual_feasibility_tolerance": "x"},
              "pdlp": {"iteration_limit": -1}, "glop": {"parameters_proto": 5},
              "pi": {"tol": "x"}, "vi": {"max_iter": 0}}


@pytest.mark.parametrize("solver", [s for s in BAD_VALUES if s in lmc.available_solvers()])
def test_ill_typed_option_is_an_input_error(solver):
    (key, value), = BAD_VALUES[solver].items()
    with pytest.raises(InputError) as info:
        lmc.solve(chain_model(), 1.5, solver, **{key: value})
    assert info.value.argument == key


@pytest.mark.parametrize("solver", [s for s in (*FIRST_ORDER, "glop") if s in INSTALLED])
def test_first_order_backends_solve_the_normalized_chain(solver):
    """lmc.solve hands every LP backend the chain normalized to max G = max m = 1 (so the
    runner scales no further) and scales the answer back to the model's units."""
    base = chain_model()
    model = base.replace(G=base.G * 1000.0)
    sol = _solve(model, 1.5, solver, "dual")
    assert sol.options["scale_G"] == 1.0 and sol.options["scale_m"] == 1.0
    assert sol.status == "optimal"
    assert sol.objective == pytest.approx(3500.0, rel=1e-4)
    exact = _solve(model, 1.5, "highs", "dual")
    assert exact.options["scale_G"] == 1.0 and exact.objective == pytest.approx(3500.0,
                                                                              rel=1e-12)


def test_lp_reuse_across_gamma():
    model = chain_model(0.5)
    _cvxpy.clear_lp_cache()
    a = _solve(model, 1.2, "highs", "dual")
    b = _solve(model, 1.6, "highs", "dual")
    c = _solve(model, 1.2, "highs", "dual", reuse=False)
    assert not a.info["reused_lp"] and b.info["reused_lp"] and not c.info["reused_lp"]
    assert a.objective == pytest.approx(c.objective, rel=1e-12)
    assert b.objective > a.objective
    _cvxpy.clear_lp_cache()


# ----------------------------------------------------------------------------- property tests
@st.composite
def mdps(draw):
    """Random small MDPs: N <= 8 boxes (box 0 the target), M <= 3, sparse substochastic rows.

    Control 0 always moves box i to box i - 1 with probability >= 0.3, so the target is
    reachable and rho(P1_0) < 1; gamma is drawn between 1 and a feasible bound.
    """
    N = draw(st.integers(3, 8))
    M = draw(st.integers(1, 3))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    P = []
    for a in range(M):
        A = np.where(rng.random((N, N)) < 0.35, rng.random((N, N)), 0.0)
        A[0] = 0
        A[0, 0] = 1
        if a == 0:
            for i in range(1, N):
                A[i, i - 1] = max(A[i, i - 1], 0.3 * A[i].sum() + 0.3)
        rows = A.sum(1, keepdims=True)
        leak = rng.uniform(0.9, 1.0, (N, 1))  # up to 10 % of the mass leaves the domain
        A = np.where(rows > 0, A / np.where(rows > 0, rows, 1) * leak, 0)
        A[0] = 0
        A[0, 0] = 1
        P.append(A)
    G = rng.uniform(0, 5, (M, N)).round(2)
    m = rng.uniform(0.5, 1.5, N)
    model = lmc.TransferModel.from_matrices(P, G, [0], m=m)
    P1 = restrict(model).P1[0].toarray()
    rho = float(np.max(np.abs(np.linalg.eigvals(P1))))
    g_hi = 1.0 / rho if rho > 0 else 2.0
    frac = draw(st.floats(0.05, 0.6))
    gamma = 1.0 + frac * (min(g_hi, 2.0) - 1.0)
    return model, gamma


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mdps())
def test_random_mdps_primal_dual_agree(case):
    model, gamma = case
    hp = _solve(model, gamma, "highs", "primal")
    hd = _solve(model, gamma, "highs", "dual")
    cd = _solve(model, gamma, "clarabel", "dual")
    cp_ = _solve(model, gamma, "clarabel", "primal")
    for sol in (hp, hd):
        assert sol.status == "optimal", sol.summary()
    for sol in (hp, hd, cd, cp_):
        # the LP itself is solved: feasibility, zero gap and complementary slackness. (For
        # Clarabel the registry may still refuse "optimal": an interior point can leave a
        # sliver of mass above the support threshold on a worse control, which
        # min{a : theta^a_j > tol} then picks -- the certificate's policy_gap reports it.)
        c = sol.certificate
        assert c is not None and sol.status != "time_limit", sol.summary()
        assert max(c.primal_residual, c.primal_negativity, c.dual_infeasibility) < 1e-6
        assert c.complementarity < 1e-6
        assert c.duality_gap < 1e-6
    ref = hp.objective
    for sol in (hd, cd, cp_):
        assert sol.objective == pytest.approx(ref, rel=1e-6, abs=1e-8)
        assert np.allclose(sol.V, hp.V, rtol=1e-5, atol=1e-6)
    # a vertex (HiGHS simplex) has exactly one positive control per non-target box
    keep = model.nontarget
    th = hp.theta[:, keep]
    positive = th > 1e-9 * th.sum(0)
    assert np.all(positive.sum(0) == 1)
    assert hp.certificate.multi_control_boxes == 0
    assert np.array_equal(hp.policy[keep], extract_policy(th))
    # the policy achieves the optimum: its value function equals V
    assert hp.certificate.policy_gap < 1e-6


@pytest.mark.parametrize("solver", [s for s in ("highs", "pi", "highspy") if s in
                                    lmc.available_solvers()])
def test_no_stale_answer_after_changing_the_model(solver):
    """Issue 9, item 3: a changed model is a new model, so no cached LP, restricted data or
    answer of the old one is reused (the cvxpy LP cache is keyed by the immutable model)."""
    model = chain_model()
    first = _solve(model, 1.5, solver)
    doubled = model.replace(G=np.asarray(model.G) * 2)
    second = _solve(doubled, 1.5, solver)
    again = _solve(model, 1.5, solver)
    assert first.status == second.status == again.status == "optimal"
    assert second.objective == pytest.approx(2 * first.objective, rel=1e-9)
    assert again.objective == pytest.approx(first.objective, rel=1e-12)
    assert restrict(doubled) is not restrict(model)
    with pytest.raises(ValueError, match="read-only"):
        model.G[0, 1] = 5.0
