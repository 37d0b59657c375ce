"""Scale-free claims (issue 19, item 1): no status, policy or check depends on the units of the
costs or of the measure, and every claim is checked against an independent computation (brute
force over all policies, scipy's linprog on the rescaled data).

The reproducer of the issue: a 7-box, 3-control random model (seed 7) whose costs, scaled by
1e-6 .. 1e-12, made HiGHS, highspy and Clarabel report ``optimal`` policies 19-28 % (up to 15x
for Clarabel) above the optimum, and made policy iteration stop on a policy 26 % worse, because
the certificate's "relative" tolerances were divided by ``1 + |x|``.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from problems import restricted_dense
from scipy.optimize import linprog

import lmcontrol as lmc
from lmcontrol.mdp import certify, evaluate, restrict
from lmcontrol.solvers.registry import get_backend

GAMMA = 1.05
INSTALLED = set(lmc.available_solvers())
#: Backends whose answers are exact up to rounding (a vertex, or an exact policy evaluation):
#: their objective is reproduced to 1e-12 at every scale.
EXACT = [s for s in ("pi", "vi", "highs", "highspy", "glop", "scipy") if s in INSTALLED]
#: Interior-point and first-order backends: the same status, policy and checks at every scale.
INEXACT = [s for s in ("clarabel", "highspy-ipm", "osqp", "scs", "pdlp") if s in INSTALLED]


def issue_model(scale_G: float = 1.0, scale_m: float = 1.0) -> lmc.TransferModel:
    """The issue's 7-box, 3-control model (target box 0), its costs and measure scaled."""
    rng = np.random.default_rng(7)
    P = []
    for _ in range(3):
        A = rng.random((7, 7)) * (rng.random((7, 7)) < 0.5)
        A[np.arange(7), rng.integers(0, 7, 7)] += 0.1  # one extra 0.1 per row
        P.append(A / A.sum(axis=1, keepdims=True))
    G = rng.random((3, 7))
    return lmc.TransferModel.from_matrices(P, G * scale_G, [0], m=np.full(7, scale_m))


def brute_force(model: lmc.TransferModel, gamma: float) -> tuple[float, tuple[int, ...]]:
    """``(m' V*, u*)`` over every policy whose closed loop has spectral radius below one
    (dense eigenvalues and dense solves, nothing of lmcontrol's kernel)."""
    P1, G1, m1 = restricted_dense(model)
    n = m1.size
    best: tuple[float, tuple[int, ...]] | None = None
    for u in itertools.product(range(len(P1)), repeat=n):
        B = gamma * np.stack([P1[a][j] for j, a in enumerate(u)])
        if np.max(np.abs(np.linalg.eigvals(B))) >= 1:
            continue
        value = float(m1 @ np.linalg.solve(np.eye(n) - B, G1[list(u), np.arange(n)]))
        if best is None or value < best[0]:
            best = (value, u)
    assert best is not None
    return best


def restricted(sol: lmc.Solution, model: lmc.TransferModel) -> tuple[int, ...]:
    return tuple(int(a) for a in sol.policy[model.nontarget])


@pytest.mark.parametrize("scale", [1e-6, 1e-8, 1e-12])
@pytest.mark.parametrize("solver, form", [("pi", "primal"), ("highs", "dual"),
                                          ("highspy", "dual"), ("clarabel", "dual"),
                                          ("clarabel", "primal")])
@pytest.mark.parametrize("bound", [True, False])
def test_the_issues_reproducers_are_optimal_and_right(scale, solver, form, bound):
    """At every cost scale, each backend's answer is the brute-force optimum (policy and value);
    an answer called optimal is never a worse policy."""
    if solver not in INSTALLED:
        pytest.skip(f"{solver} is not installed")
    model = issue_model(scale)
    best, u_star = brute_force(model, GAMMA)
    sol = lmc.solve(model, GAMMA, solver=solver, form=form, bound=bound)
    assert sol.status == "optimal", sol.message
    assert restricted(sol, model) == u_star
    assert sol.certificate.policy_objective == pytest.approx(best, rel=1e-9)
    assert sol.objective == pytest.approx(best, rel=1e-6)


@pytest.mark.parametrize("scale", [1e-8, 1e-12])
@pytest.mark.parametrize("solver", [s for s in ("highs", "highspy", "clarabel")
                                    if s in INSTALLED])
def test_the_certificate_alone_refuses_an_answer_for_the_wrong_units(scale, solver):
    """The LP backend run on the *unnormalized* tiny-cost chain (as lmc.solve did before) stops
    on a poor answer; lmcontrol's certificate must refuse it at strict tolerances whenever its
    policy is not the brute-force optimum to 1e-6 (the old 1 + |x| rule passed them)."""
    model = issue_model(scale)
    best, u_star = brute_force(model, GAMMA)
    mdp = restrict(model)
    raw = get_backend(solver).run(mdp, GAMMA, "dual", {}, None)
    assert raw.V is not None and raw.theta is not None
    cert = certify(mdp, GAMMA, raw.V, raw.theta, bound=True)
    worse = cert.policy_objective > best * (1 + 1e-6) or tuple(cert.policy) != u_star
    off = abs(float(mdp.m1 @ raw.V) - best) > 1e-6 * best
    if worse or off:
        assert not cert.ok, cert.summary()
    else:
        assert cert.ok


def test_pi_on_tiny_costs_is_the_optimum_without_the_bound():
    """Howard's tie rule is relative to each box's own value: at G x 1e-12 policy iteration
    improves to the optimal policy (before, the rule absorbed the real differences)."""
    model = issue_model(1e-12)
    best, u_star = brute_force(model, GAMMA)
    dp = lmc.mdp.policy_iteration(restrict(model), GAMMA)
    assert tuple(dp.evaluation.policy) == u_star
    assert float(restrict(model).m1 @ dp.evaluation.V) == pytest.approx(best, rel=1e-12)
    vi = lmc.mdp.value_iteration(restrict(model), GAMMA)
    assert tuple(vi.evaluation.policy) == u_star


SCALES = [(k, j) for k in (-300, -100, -12, -6, 0, 6, 12, 100, 300)
          for j in (-300, -8, 0, 8, 300) if abs(k + j) <= 300]


def _scaled(k: int, j: int) -> lmc.TransferModel:
    base = issue_model()
    return base.replace(G=np.asarray(base.G) * 10.0 ** k, m=np.asarray(base.m) * 10.0 ** j)


@pytest.mark.parametrize("solver", EXACT + INEXACT)
def test_scaling_costs_and_measure_changes_no_status_policy_or_check(solver):
    """The property of issue 19: G x 10^k and m x 10^j (k, j from -300 to 300) leave every
    backend's status, policy and failed checks as at k = j = 0, and scale the objective by
    10^(k+j) (relative 1e-12 for the exact backends; within the certificate's own 1e-6 for the
    inexact ones, whose float path may round differently)."""
    backend = get_backend(solver)
    for form in backend.forms:
        ref = lmc.solve(_scaled(0, 0), GAMMA, solver=solver, form=form)
        ref_policy = restricted(ref, _scaled(0, 0)) if ref.policy is not None else None
        for k, j in SCALES:
            model = _scaled(k, j)
            sol = lmc.solve(model, GAMMA, solver=solver, form=form)
            where = f"{solver} {form} G x 1e{k} m x 1e{j}: {sol.message}"
            assert sol.status == ref.status, where
            if ref.certificate is None:
                assert sol.certificate is None, where
                continue
            assert restricted(sol, model) == ref_policy, where
            assert sol.certificate.failures == ref.certificate.failures, where
            rel = 1e-12 if solver in EXACT else 1e-6
            assert sol.objective / 10.0 ** (k + j) == pytest.approx(ref.objective, rel=rel), where
            assert (sol.certificate.policy_objective / 10.0 ** (k + j)
                    == pytest.approx(ref.certificate.policy_objective, rel=1e-12)), where


@pytest.mark.parametrize("k, j", [(-8, 0), (0, -8), (8, 8), (-250, 40)])
def test_the_objective_is_linprogs_on_the_rescaled_data(k, j):
    """An independent optimum: scipy's linprog (HiGHS, dense) of the dual LP written here on
    data rescaled to size one, scaled back, against lmcontrol's certified pi."""
    model = _scaled(k, j)
    P1, G1, m1 = restricted_dense(model)
    cG, cm = G1.max(), m1.max()
    n = m1.size
    A = np.vstack([np.eye(n) - GAMMA * Pa for Pa in P1])
    res = linprog(-(m1 / cm), A_ub=A, b_ub=(G1 / cG).ravel(), bounds=[(None, None)] * n,
                  method="highs")
    assert res.status == 0
    sol = lmc.solve(model, GAMMA)
    assert sol.status == "optimal"
    assert sol.objective == pytest.approx(-res.fun * cG * cm, rel=1e-9)
    lo, hi = sol.certificate.bound.objective_bounds
    assert lo <= -res.fun * cG * cm * (1 + 1e-9) and -res.fun * cG * cm <= hi * (1 + 1e-9)


def test_an_objective_outside_the_proved_interval_is_not_optimal():
    """The Clarabel reproducer: a reported objective 3.6e-4 off the optimum lies outside the
    verified bound's proved interval, so the bound check fails (it passed before)."""
    model = issue_model(1e-6)
    mdp = restrict(model)
    sol = lmc.solve(model, GAMMA)
    keep = model.nontarget
    V = sol.V[keep] * (1 - 3.6e-4)  # still dual feasible, objective 3.6e-4 low
    cert = certify(mdp, GAMMA, V, sol.theta[:, keep], bound=True)
    assert cert.bound.verified
    lo, hi = cert.bound.objective_bounds
    assert cert.dual_objective < lo
    assert cert.bound_distance == pytest.approx((lo - cert.dual_objective) / hi, rel=1e-6)
    assert "verified_bound" in cert.failures and not cert.ok
    exact = certify(mdp, GAMMA, sol.V[keep], sol.theta[:, keep], bound=True)
    assert exact.ok and exact.bound_distance <= 1e-12


def test_certify_policy_reports_checks_true_by_construction_as_not_applicable():
    model = issue_model()
    _, u_star = brute_force(model, GAMMA)
    u = model.expand(np.array(u_star), fill=-1)
    cert = lmc.certify_policy(model, u, GAMMA, bound=True)
    assert cert.ok
    assert set(cert.not_applicable) == {"primal_residual", "duality_gap", "complementarity",
                                        "policy_gap"}
    assert set(cert.checks(lmc.mdp.STRICT)) == {"primal_negativity", "dual_infeasibility",
                                                 "lyapunov_measure", "spectral_radius",
                                                 "verified_bound"}
    assert cert.summary().count("n/a (holds by construction)") == 4
    # a worse policy fails a check that does apply: another control is better somewhere
    worse = list(u_star)
    worse[0] = (worse[0] + 1) % 3
    bad = lmc.certify_policy(model, model.expand(np.array(worse), fill=-1), GAMMA)
    assert not bad.ok and "dual_infeasibility" in bad.failures or "lyapunov_measure" in \
        bad.failures


# --------------------------------------------------------------------- legal extreme models
def test_a_leak_of_1e_10_is_a_leak():
    """Reachability is structural (item 10): a box that leaks 1e-10 to the target per step
    reaches it, so gamma = 1 is stabilizable and V = G / 1e-10 (dense reference)."""
    P = [np.array([[1.0, 0, 0], [1e-10, 1 - 1e-10, 0], [0, 1.0, 0]])]
    model = lmc.TransferModel.from_matrices(P, np.ones((1, 3)), [0])
    assert not lmc.mdp.unreachable_boxes(restrict(model)).any()
    gm = lmc.gamma_max(model)
    assert gm.method == "spectral policy iteration" and gm.upper > 1.0
    sol = lmc.solve(model, gamma=1.0)
    assert sol.status == "optimal", sol.message
    P1, G1, _ = restricted_dense(model)
    V = np.linalg.solve(np.eye(2) - P1[0], G1[0])
    np.testing.assert_allclose(sol.V[1:], V, rtol=1e-6)


def test_a_subnormal_measure_entry_is_solved_by_every_exact_backend():
    """One entry of m at 1e-310 (item 11): the closed loop's transience is a fact of P alone,
    so it is proved even where mu's tiny entry is lost in rounding."""
    base = issue_model()
    m = np.ones(7)
    m[3] = 1e-310
    model = base.replace(m=m)
    best, u_star = brute_force(model, GAMMA)
    for solver in EXACT:
        sol = lmc.solve(model, GAMMA, solver=solver, form="dual" if solver != "pi" else
                        "primal")
        assert sol.status == "optimal", (solver, sol.message)
        assert sol.objective == pytest.approx(best, rel=1e-9)


def test_a_measure_spanning_600_orders_is_solved_by_policy_iteration():
    base = issue_model()
    model = base.replace(m=np.logspace(-300, 300, 7))
    best, u_star = brute_force(model, GAMMA)
    sol = lmc.solve(model, GAMMA)
    assert sol.status == "optimal", sol.message
    assert sol.objective == pytest.approx(best, rel=1e-9)


def test_a_nilpotent_closed_loop_is_transient_at_any_gamma():
    """A chain that reaches the target in n steps (item 11): rho(gamma P_u) = 0 at every gamma,
    proved structurally where the Collatz-Wielandt ratio rounds to one; where its values
    overflow double precision the status says so instead of "could not decide"."""
    n = 40
    P = np.zeros((n, n))
    P[0, 0] = 1.0
    P[np.arange(1, n), np.arange(n - 1)] = 1.0
    model = lmc.TransferModel.from_matrices([P, np.eye(n)], np.ones((2, n)), [0])
    mdp = restrict(model)
    step = np.zeros(n - 1, dtype=np.int64)
    for gamma in (1e3, 1e10):
        assert evaluate(mdp, step, gamma).transient
        assert not evaluate(mdp, np.ones(n - 1, dtype=np.int64), gamma).transient  # staying
    sol = lmc.solve(model, gamma=1e3)
    assert sol.status in ("optimal", "optimal_inaccurate")
    assert restricted(sol, model) == tuple(step)
    # V_j = sum_{k<j} gamma^k exactly (j steps of cost one)
    j = np.arange(1, n)
    np.testing.assert_allclose(sol.V[1:], (1e3 ** j - 1) / (1e3 - 1), rtol=1e-12)
    big = lmc.solve(model, gamma=1e10)
    assert big.status == "error" and "overflow double precision" in big.message
    assert "could not decide" not in big.message
