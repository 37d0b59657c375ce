"""Every "infeasible" / "unbounded" is lmcontrol's own (issue 9, item 2); the Farkas check
behind it is tested in tests/test_farkas.py.

Near gamma_max the backends' own verdicts are unreliable (measured: HiGHS's interior point,
Clarabel, OSQP and SCS claim infeasibility below the certified lower end); lmcontrol must never
pass such a claim on as proved, and must say so when it can prove the LP feasible.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from problems import chain_model

import lmcontrol as lmc
from lmcontrol.mdp import check_farkas, restrict
from lmcontrol.mdp.verified import prove_transient
from lmcontrol.status import Status

PROVED_INFEASIBLE = (Status.INFEASIBLE, Status.UNBOUNDED)


def _solve(*args, **kwargs) -> lmc.Solution:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return lmc.solve(*args, **kwargs)


@pytest.fixture(scope="module")
def pendulum20(pendulum):
    """Issue 9's model: 20 x 20 boxes, 4 samples per box, seed 0."""
    _, model = pendulum(20, 4)
    return model, lmc.gamma_max(model)


@pytest.fixture(scope="module")
def pendulum10(pendulum):
    _, model = pendulum(10, 3)
    return model, lmc.gamma_max(model)


def _assert_honest(sol: lmc.Solution, model: lmc.TransferModel) -> None:
    """Below gamma_max.lower: no proved infeasibility, and a refuted claim says so."""
    assert sol.status not in PROVED_INFEASIBLE, (sol.solver, sol.form, sol.message)
    if sol.claimed_status is not None and sol.claimed_status.is_infeasibility_claim:
        assert sol.status in (Status.ERROR, Status.INFEASIBLE_INACCURATE,
                              Status.UNBOUNDED_INACCURATE)
        if sol.status is Status.ERROR:
            assert "PROVED the LP feasible" in sol.message
    if sol.status.has_solution:
        assert sol.certificate is not None and sol.certificate.passes(lmc.mdp.LOOSE)


def test_highspy_ipm_false_infeasible_at_099_gamma_max(pendulum20):
    """Issue 9: highspy-ipm said "infeasible" here while "pi" certifies an optimum."""
    model, gm = pendulum20
    gamma = 0.99 * gm.lower
    ref = _solve(model, gamma, "pi")
    assert ref.status == "optimal"
    sol = _solve(model, gamma, "highspy-ipm", "primal", time_limit=30)
    _assert_honest(sol, model)
    if sol.claimed_status is Status.INFEASIBLE:  # what HiGHS 1.16 does here
        assert sol.status is Status.ERROR
        u = np.asarray(ref.policy)[model.nontarget]
        assert prove_transient(restrict(model), u, gamma).verified


@pytest.mark.skipif("scs" not in lmc.available_solvers(), reason="SCS not installed")
def test_scs_approximate_ray_is_not_a_proof(pendulum20):
    """Issue 9: SCS at gamma = lower (1 - 1e-6) was reported infeasible "(verified by
    lmcontrol)": a 1e-6 tolerance accepted an approximate ray."""
    model, gm = pendulum20
    gamma = gm.lower * (1 - 1e-6)
    for form in ("primal", "dual"):
        sol = _solve(model, gamma, "scs", form, time_limit=30)
        _assert_honest(sol, model)
        if sol.farkas is not None:
            assert not sol.farkas.verified


def test_no_backend_proves_infeasibility_a_hair_below_gamma_max(pendulum10):
    model, gm = pendulum10
    gamma = gm.lower * (1 - 1e-6)
    assert gm.lower_verified
    seen = []
    for solver in lmc.available_solvers():
        for form in ("primal", "dual"):
            sol = _solve(model, gamma, solver, form, time_limit=0.5)
            _assert_honest(sol, model)
            seen.append((solver, form, sol.status))
    assert ("pi", "primal", Status.OPTIMAL) in seen


def test_no_backend_reports_an_optimum_a_hair_above_gamma_max(pendulum10):
    model, gm = pendulum10
    gamma = gm.upper * (1 + 1e-6)
    assert gm.upper_verified
    for solver in lmc.available_solvers():
        sol = _solve(model, gamma, solver, "primal", time_limit=0.5)
        assert not sol.status.has_solution, (solver, sol.message)
        if sol.status is Status.INFEASIBLE:
            assert sol.farkas is not None and sol.farkas.verified
            w = sol.farkas.w
            assert check_farkas(restrict(model), gamma, w).verified


def test_unproved_claim_is_inaccurate_not_proved(monkeypatch):
    """A backend claim lmcontrol can neither prove nor refute is infeasible_inaccurate."""
    import importlib

    from lmcontrol.solvers.base import BackendResult

    solve_module = importlib.import_module("lmcontrol.solvers.solve")

    model = chain_model()
    backend = lmc.solvers.get_backend("highspy")
    monkeypatch.setattr(type(backend), "run", lambda self, *a, **k: BackendResult(
        Status.INFEASIBLE, native_status="kInfeasible"))
    sol = _solve(model, 1.5, "highspy", verify_claims=False)
    assert sol.status is Status.INFEASIBLE_INACCURATE and "not proved" in sol.message
    sol = _solve(model, 1.5, "highspy", "dual", verify_claims=False)
    assert sol.status is Status.UNBOUNDED_INACCURATE
    # with the check on, lmcontrol proves the chain feasible at 1.5: the claim is wrong
    sol = _solve(model, 1.5, "highspy")
    assert sol.status is Status.ERROR and "PROVED the LP feasible" in sol.message
    # and a float-transient policy whose rigorous proof fails is not called a proof
    monkeypatch.setattr(solve_module, "prove_transient", lambda *a: type(
        "P", (), {"verified": False, "message": "no proof"})())
    sol = _solve(model, 1.5, "highspy")
    assert sol.status is Status.INFEASIBLE_INACCURATE and "not proved" in sol.message
