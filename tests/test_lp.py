"""The cvxpy modeling layer: structure, DPP gamma sweeps, scaling and the sign conventions."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
from problems import (
    CHAIN_GAMMA,
    CHAIN_OBJ,
    CHAIN_S,
    CHAIN_THETA,
    CHAIN_V,
    chain_model,
    restricted_dense,
)

import lmcontrol as lmc
from lmcontrol import lp
from lmcontrol.errors import InputError, SolverError


def test_cvxpy_dual_sign_pitfall():
    """cvxpy reports -1 for the equality of min x0 + 2 x1 s.t. x0 + x1 == 1, x >= 0."""
    x = cp.Variable(2)
    eq, nn = x[0] + x[1] == 1, x >= 0
    cp.Problem(cp.Minimize(x[0] + 2 * x[1]), [eq, nn]).solve(solver="HIGHS")
    assert eq.dual_value == pytest.approx(-1.0)
    assert np.allclose(nn.dual_value, [0.0, 1.0])  # reduced costs c + A'y, nonnegative


def test_highs_and_cvxpy_signs_are_opposite_and_both_lps_give_plus_V():
    """The one sign convention (lmcontrol.lp.problems): for the same row HiGHS's row_dual is
    +1 where cvxpy's dual_value is -1; lmcontrol's cvxpy and highspy measure LPs both give
    V = +dual (balance.dual_value, row_dual)."""
    import highspy

    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    toy = highspy.HighsLp()
    toy.num_col_, toy.num_row_ = 2, 1
    toy.col_cost_, toy.col_lower_ = np.array([1.0, 2.0]), np.zeros(2)
    toy.col_upper_ = np.full(2, highspy.kHighsInf)
    toy.row_lower_ = toy.row_upper_ = np.ones(1)
    toy.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    toy.a_matrix_.start_ = np.array([0, 1, 2], dtype=np.int32)
    toy.a_matrix_.index_ = np.array([0, 0], dtype=np.int32)
    toy.a_matrix_.value_ = np.ones(2)
    h.passModel(toy)
    h.run()
    assert list(h.getSolution().row_dual) == pytest.approx([1.0])
    m = lp.measure_lp(chain_model(), CHAIN_GAMMA)
    m.problem.solve(solver="HIGHS")
    np.testing.assert_allclose(m.balance.dual_value, CHAIN_V, atol=1e-9)
    direct = lmc.solve(chain_model(), CHAIN_GAMMA, "highspy", "primal")
    np.testing.assert_allclose(direct.V[1:], CHAIN_V, atol=1e-9)


def test_structure_and_dpp():
    model = chain_model()
    m = lp.measure_lp(model, 1.2)
    assert m.theta.shape == (4,) and m.M == 2 and m.n == 2
    assert not m.theta.attributes["nonneg"]  # explicit theta >= 0 (PDLP refuses nonneg vars)
    assert m.constraints == [m.balance, m.nonneg]
    assert m.problem.is_dpp() and m.gamma.is_nonneg() and m.gamma.value == 1.2
    d = lp.value_lp(model, 1.2)
    assert d.V.shape == (2,) and d.constraints == [d.bellman] and d.problem.is_dpp()
    assert d.bellman.shape == (4,)


@pytest.mark.parametrize("solver", ["HIGHS", "CLARABEL"])
def test_sign_conventions_primal(solver):
    m = lp.measure_lp(chain_model(), CHAIN_GAMMA)
    m.problem.solve(solver=solver)
    assert m.problem.status == cp.OPTIMAL
    V, theta = m.values()
    # no sign flip: V is the balance constraint's dual value as cvxpy reports it
    assert np.allclose(V, m.balance.dual_value, atol=0)
    assert np.allclose(V, CHAIN_V, atol=1e-6)
    assert np.allclose(theta, CHAIN_THETA, atol=1e-6)
    assert np.allclose(m.theta_matrix(), CHAIN_THETA, atol=1e-6)
    # theta[a, j] = flat index a * n + j
    assert np.allclose(m.theta.value.reshape(2, 2), theta)
    assert np.allclose(m.reduced_costs(), CHAIN_S, atol=1e-6)
    assert m.objective() == pytest.approx(CHAIN_OBJ, rel=1e-7)


@pytest.mark.parametrize("solver", ["HIGHS", "CLARABEL"])
def test_sign_conventions_dual(solver):
    d = lp.value_lp(chain_model(), CHAIN_GAMMA)
    d.problem.solve(solver=solver)
    assert d.problem.status == cp.OPTIMAL
    V, theta = d.values()
    assert np.allclose(theta.ravel(), d.bellman.dual_value, atol=0)
    assert np.allclose(V, CHAIN_V, atol=1e-6)
    assert np.allclose(theta, CHAIN_THETA, atol=1e-6)
    assert d.objective() == pytest.approx(CHAIN_OBJ, rel=1e-7)


def test_values_satisfy_both_lps():
    """Whatever the form, (V, theta) is primal and dual feasible with zero gap."""
    model = chain_model()
    P1, G1, m1 = restricted_dense(model)
    for builder in (lp.measure_lp, lp.value_lp):
        obj = builder(model, CHAIN_GAMMA)
        obj.problem.solve(solver="HIGHS")
        V, theta = obj.values()
        flow = theta.sum(0) - CHAIN_GAMMA * sum(P1[a].T @ theta[a] for a in range(2))
        assert np.allclose(flow, m1)
        slack = G1 + CHAIN_GAMMA * np.stack([Pa @ V for Pa in P1]) - V
        assert slack.min() > -1e-9
        assert np.sum(G1 * theta) == pytest.approx(m1 @ V)


def test_gamma_sweep_without_rebuilding():
    model = chain_model(p_exit=0.5)
    m = lp.measure_lp(model, 1.2)
    first = []
    for g in (1.2, 1.5, 1.8):
        m.gamma.value = g
        m.problem.solve(solver="HIGHS", warm_start=False)
        fresh = lp.measure_lp(model, g)
        fresh.problem.solve(solver="HIGHS")
        assert m.objective() == pytest.approx(fresh.objective(), rel=1e-9)
        first.append(m.objective())
    assert first[0] < first[1] < first[2]  # cost grows with gamma


@pytest.mark.parametrize("builder", [lp.measure_lp, lp.value_lp])
def test_scaling_is_undone_exactly(builder):
    model = chain_model()
    base = builder(model, CHAIN_GAMMA)
    base.problem.solve(solver="HIGHS")
    scaled = builder(model, CHAIN_GAMMA, scale_m=4.0, scale_G=0.25)
    scaled.problem.solve(solver="HIGHS")
    for a, b in zip(base.values(), scaled.values(), strict=True):
        assert np.allclose(a, b, atol=1e-9)
    assert scaled.objective() == pytest.approx(base.objective(), rel=1e-12)
    assert scaled.problem.value == pytest.approx(base.objective() / (4.0 * 0.25))


def test_values_before_solve_raise():
    with pytest.raises(SolverError, match="solve it first"):
        lp.measure_lp(chain_model()).values()
    with pytest.raises(SolverError, match="solve it first"):
        lp.value_lp(chain_model()).values()


@pytest.mark.parametrize("gamma", [0, -1.0, float("nan"), "x"])
def test_bad_gamma(gamma):
    with pytest.raises(InputError, match="gamma"):
        lp.measure_lp(chain_model(), gamma)


def test_bad_inputs():
    with pytest.raises(InputError, match="model"):
        lp.value_lp(np.eye(3))
    with pytest.raises(InputError, match="scale_m"):
        lp.measure_lp(chain_model(), scale_m=0)
    with pytest.raises(InputError, match="scale_G"):
        lp.value_lp(chain_model(), scale_G=float("inf"))


def test_lp_takes_the_restricted_data_too():
    model = chain_model()
    a = lp.value_lp(model, CHAIN_GAMMA)
    b = lp.value_lp(lmc.mdp.restrict(model), CHAIN_GAMMA)
    for obj in (a, b):
        obj.problem.solve(solver="HIGHS")
    assert a.objective() == b.objective() == pytest.approx(CHAIN_OBJ)


def test_pdlp_accepts_the_primal():
    """The explicit theta >= 0 keeps cvxpy's PDLP interface working on the primal."""
    if "PDLP" not in cp.installed_solvers():
        pytest.skip("PDLP not installed")
    m = lp.measure_lp(chain_model(), CHAIN_GAMMA)
    m.problem.solve(solver="PDLP")
    assert m.problem.status == cp.OPTIMAL
    assert np.allclose(m.values()[1], CHAIN_THETA, atol=1e-5)
