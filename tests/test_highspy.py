"""The direct highspy backends: forms, signs, statuses, warm start, errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from problems import dense_dual, pick_gamma, random_model

import lmcontrol as lmc
from lmcontrol.errors import InputError, SolverError
from lmcontrol.mdp import restrict
from lmcontrol.solvers import highspy as highspy_backends

highspy = pytest.importorskip("highspy")

BACKENDS = ("highspy", "highspy-ipm")
FORMS = ("primal", "dual")


feasible_gamma = pick_gamma


# --------------------------------------------------------------------------- agreement
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), N=st.integers(2, 10), M=st.integers(1, 3))
@example(seed=90594, N=9, M=2)  # HiGHS's IPM calls this primal infeasible (found by CI)
def test_direct_highspy_agrees_with_pi_and_dense_lp(seed: int, N: int, M: int) -> None:
    """Every answer is the dense LP's optimum (scipy's linprog), or, for the interior-point
    method, a wrong infeasibility claim that lmcontrol refused with its proof of feasibility
    (the LP is feasible: linprog solved it)."""
    model = random_model(seed, N, M)
    gamma = feasible_gamma(model)
    V_ref, obj_ref = dense_dual(model, gamma)
    pi = lmc.solve(model, gamma, "pi")
    assert pi.status == "optimal"
    keep = model.nontarget
    scale = 1 + np.abs(V_ref).max()
    for solver in BACKENDS:
        for form in FORMS:
            sol = lmc.solve(model, gamma, solver, form)
            if solver == "highspy-ipm" and sol.status == "error":
                assert "PROVED the LP feasible" in sol.message, sol.message
                assert "the backend's claim is wrong" in sol.message, sol.message
                continue
            assert sol.status == "optimal", (solver, form, sol.message)
            assert sol.form == form and sol.options["form"] == form
            assert abs(sol.objective - obj_ref) <= 1e-7 * max(1, abs(obj_ref))
            np.testing.assert_allclose(sol.V[keep], V_ref, atol=1e-6 * scale)
            np.testing.assert_allclose(sol.V, pi.V, atol=1e-6 * scale)
            if solver == "highspy":  # a vertex: one control per box, the paper's policy
                assert sol.certificate.multi_control_boxes == 0
                assert abs(sol.certificate.policy_objective - pi.objective) <= 1e-7 * max(
                    1, abs(pi.objective))


def test_pdlp_runs_and_is_certified() -> None:
    model = random_model(3, 6, 2)
    gamma = feasible_gamma(model)
    ref = lmc.solve(model, gamma, "pi")
    for form in FORMS:
        sol = lmc.solve(model, gamma, "highspy-pdlp", form)
        assert sol.status in ("optimal", "optimal_inaccurate"), sol.message
        assert sol.objective == pytest.approx(ref.objective, rel=1e-4)
        assert sol.info["pdlp_iterations"] > 0


# ------------------------------------------------------------------------------- signs
def test_highs_row_dual_sign_is_opposite_to_cvxpy() -> None:
    # min x0 + 2 x1 s.t. x0 + x1 == 1, x >= 0: the multiplier is +1 in HiGHS's convention
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    inf = highspy.kHighsInf
    h.addVars(2, np.zeros(2), np.full(2, inf))
    h.changeColsCost(2, np.array([0, 1], dtype=np.int32), np.array([1.0, 2.0]))
    h.addRows(1, np.array([1.0]), np.array([1.0]), 2, np.array([0], dtype=np.int32),
              np.array([0, 1], dtype=np.int32), np.array([1.0, 1.0]))
    h.run()
    assert list(h.getSolution().row_dual) == pytest.approx([1.0])
    cp = pytest.importorskip("cvxpy")
    x = cp.Variable(2, nonneg=True)
    con = x[0] + x[1] == 1
    cp.Problem(cp.Minimize(x[0] + 2 * x[1]), [con]).solve(solver="HIGHS")
    assert float(con.dual_value) == pytest.approx(-1.0)


def test_primal_form_V_is_plus_row_dual() -> None:
    # one box, self-loop q: V = G / (1 - gamma q) = m-multiplier of the only row
    q, g, gamma = 0.5, 3.0, 1.2
    P = [np.array([[1.0, 0.0], [1 - q, q]])]
    model = lmc.TransferModel.from_matrices(P, np.array([[1.0, g]]), [0], m=np.array([1, 2.0]))
    for form in FORMS:
        sol = lmc.solve(model, gamma, "highspy", form)
        assert sol.status == "optimal"
        assert sol.V[1] == pytest.approx(g / (1 - gamma * q))
        assert sol.theta[0, 1] == pytest.approx(2.0 / (1 - gamma * q))  # mu = m / (1 - gq)
        assert sol.objective == pytest.approx(2.0 * g / (1 - gamma * q))


# ---------------------------------------------------------------------------- statuses
@pytest.mark.parametrize("presolve", ["on", "off"])
def test_unreachable_target_is_infeasible(presolve: str) -> None:
    P0 = np.array([[1, 0, 0], [0.5, 0.5, 0], [0, 0, 1.0]])
    P1 = np.array([[1, 0, 0], [0.2, 0.8, 0], [0, 0, 1.0]])
    model = lmc.TransferModel.from_matrices([P0, P1], np.ones((2, 3)), [0])
    for solver in BACKENDS:
        primal = lmc.solve(model, 1.1, solver, "primal", presolve=presolve)
        assert primal.status == "infeasible", (solver, primal.native_status, primal.message)
        assert primal.farkas is not None and primal.farkas.verified
        assert primal.V is None or primal.certificate is None or not primal.certificate.ok
        dual = lmc.solve(model, 1.1, solver, "dual", presolve=presolve)
        assert dual.status == "unbounded", (solver, dual.native_status, dual.message)
        assert dual.options["presolve"] == presolve


def test_map_status() -> None:
    m = highspy_backends.map_status
    assert m("kOptimal", "primal")[0] == "optimal"
    assert m("kInfeasible", "primal")[0] == "infeasible"
    assert m("kInfeasible", "dual")[0] == "error"
    assert m("kUnbounded", "dual")[0] == "unbounded"
    assert m("kUnbounded", "primal")[0] == "error"
    assert m("kUnboundedOrInfeasible", "primal")[0] == "infeasible"
    assert m("kUnboundedOrInfeasible", "dual")[0] == "unbounded"
    assert m("kTimeLimit", "primal")[0] == "time_limit"
    assert m("kIterationLimit", "dual")[0] == "time_limit"
    assert m("kSolveError", "primal")[0] == "error"


def test_iteration_limit_is_time_limit() -> None:
    model = random_model(5, 10, 3)
    sol = lmc.solve(model, feasible_gamma(model), "highspy", simplex_iteration_limit=1,
                    presolve="off")
    assert sol.status == "time_limit", sol.native_status


# -------------------------------------------------------------------------- warm start
@pytest.mark.parametrize("form", FORMS)
def test_warm_start_from_the_optimal_policy(form: str) -> None:
    model = random_model(21, 80, 4)
    gamma = feasible_gamma(model)
    pi = lmc.solve(model, gamma, "pi")
    cold = lmc.solve(model, gamma, "highspy", form, presolve="off")
    warm = lmc.solve(model, gamma, "highspy", form, basis_from_policy=pi.policy)
    restricted = lmc.solve(model, gamma, "highspy", form,
                           basis_from_policy=pi.policy[model.nontarget])
    assert cold.status == warm.status == restricted.status == "optimal"
    assert warm.iterations <= 3
    assert restricted.iterations == warm.iterations
    assert cold.iterations > warm.iterations
    assert warm.objective == pytest.approx(pi.objective, rel=1e-10)
    assert warm.options["basis_from_policy"] is True
    assert warm.options["presolve"] == "off"


def test_warm_start_from_a_suboptimal_policy_still_converges() -> None:
    model = random_model(22, 40, 3)
    gamma = feasible_gamma(model)
    pi = lmc.solve(model, gamma, "pi")
    reach = lmc.solve(model, gamma, "pi", start="reach", max_iter=1)
    u = pi.policy.copy()
    u[model.nontarget[:3]] = (u[model.nontarget[:3]] + 1) % 3
    for pol in (u, reach.policy if reach.policy is not None else u):
        sol = lmc.solve(model, gamma, "highspy", basis_from_policy=pol)
        assert sol.status == "optimal"
        assert sol.objective == pytest.approx(pi.objective, rel=1e-9)


# ------------------------------------------------------------------------- options, errors
def test_options_recorded_and_validated() -> None:
    model = random_model(1, 6, 2)
    gamma = feasible_gamma(model)
    sol = lmc.solve(model, gamma, "highspy", simplex_strategy="primal", presolve="off",
                    threads=1)
    assert sol.status == "optimal"
    assert sol.options["simplex_strategy"] == "primal"
    assert sol.options["presolve"] == "off"
    assert sol.options["threads"] == 1
    ipm = lmc.solve(model, gamma, "highspy-ipm")
    assert ipm.options["crossover"] == "on" and ipm.options["solver"] == "ipm"
    with pytest.raises(InputError):
        lmc.solve(model, gamma, "highspy", simplex_strategy="sideways")
    with pytest.raises(InputError):
        lmc.solve(model, gamma, "highspy", no_such_highs_option=3)
    with pytest.raises(InputError):
        lmc.solve(model, gamma, "highspy", presolve="maybe")
    with pytest.raises(InputError):
        lmc.solve(model, gamma, "highspy-ipm", basis_from_policy=np.zeros(6, dtype=int))
    with pytest.raises(InputError):
        lmc.solve(model, gamma, "highspy", basis_from_policy=np.zeros(4, dtype=int))
    from lmcontrol.solvers import get_backend

    with pytest.raises(InputError):
        get_backend("highspy").run(restrict(model), gamma, "primal", {"solver": "ipm"}, None)


def test_highspy_exceptions_become_solver_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    model = random_model(2, 5, 2)

    def boom(self: object) -> None:
        raise RuntimeError("kaboom")

    monkeypatch.setattr(highspy.Highs, "run", boom)
    with pytest.raises(SolverError) as info:
        lmc.solve(model, 1.05, "highspy", raise_on_error=True)
    assert isinstance(info.value.__cause__, RuntimeError)
    sol = lmc.solve(model, 1.05, "highspy")
    assert sol.status == "error" and "kaboom" in sol.message


def test_available_and_version() -> None:
    names = lmc.available_solvers()
    for name in ("highspy", "highspy-ipm", "highspy-pdlp", "pi", "vi"):
        assert name in names
    from lmcontrol.solvers import get_backend

    assert get_backend("highspy").version().startswith("HiGHS ")
