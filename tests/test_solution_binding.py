"""A Solution is bound to its model (issue 19, items 5, 6, 8 and 9's controller parts).

* the controller, simulate and the plots refuse a solution of another model (the Case 1
  damping solution on the Case 2 erasure model: same grid, controls and target, other P);
* ``Solution.load(path, model=...)`` certifies the stored numbers again on the model's data
  and refuses another model; without a model the status is re-derived from the stored numbers
  and their consistency, never read from the file (tampered files are rewritten through
  :meth:`lmcontrol.Solution.to_arrays` with a recomputed checksum, as a forger would);
* the feedback law refuses NaN/inf states and anything that is not a real (n, q) array.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from test_solution_io import _meta, _rewrite

import lmcontrol as lmc
from lmcontrol import plotting
from lmcontrol.errors import InputError, SolutionFileError
from lmcontrol.solution import certificate_status, check_same_model


@pytest.fixture(scope="module")
def case1(solved_pendulum):
    """The paper's Case 1 (damping) on 8 x 8 boxes, solved and certified."""
    return solved_pendulum(8)


@pytest.fixture(scope="module")
def erasure_model(pendulum):
    """Case 2 (input erasure) on the same 8 x 8 grid: same grid, controls and target."""
    return pendulum(8, 3, substeps=4, noise="erasure", p=0.5)


@pytest.fixture
def saved(case1, tmp_path):
    _, _, sol = case1
    return sol.save(tmp_path / "sol.lmc")


def _edit_meta_certificate(arrays, **edits):
    meta = json.loads(bytes(arrays["meta"]).decode())
    meta["certificate"].update(edits)
    _meta(arrays, certificate=meta["certificate"])


# ---------------------------------------------------------------------- the binding
def test_the_two_cases_differ_only_in_their_matrices(case1, erasure_model):
    _, model, _ = case1
    _, other = erasure_model
    assert other.grid == model.grid
    np.testing.assert_array_equal(other.controls, model.controls)
    np.testing.assert_array_equal(other.target, model.target)
    assert other.digest != model.digest


def test_the_controller_refuses_a_solution_of_another_model(case1, erasure_model):
    _, model, sol = case1
    _, other = erasure_model
    with pytest.raises(InputError, match="another model") as e:
        lmc.controller(other, sol, local="zero")
    assert e.value.argument == "solution"
    assert "transition matrices" in str(e.value)  # what differs
    assert "Solve this model" in str(e.value) and "load the model" in str(e.value)  # the fix
    # its own model is accepted, and a policy array is the explicit way to apply it elsewhere
    lmc.controller(model, sol, local="zero")
    u = lmc.controller(other, sol.policy, local="zero")(model.grid.centers())
    assert u.shape == (model.n_boxes, 1)


def test_the_message_names_the_grid_when_the_grid_differs(case1):
    system, _, sol = case1
    bigger = lmc.discretize(system, boxes=(10, 10), samples_per_box=2, quiet=True)
    with pytest.raises(InputError, match="another model") as e:
        lmc.controller(bigger, sol, local="zero")
    assert "grid (8x8 boxes against the model's 10x10)" in str(e.value)


def test_simulate_refuses_a_solution_of_another_model(case1, erasure_model):
    system2, other = erasure_model
    _, _, sol = case1
    with pytest.raises(InputError, match="another model") as e:
        lmc.simulate(system2, other, sol, samples_per_box=1, steps=2, quiet=True)
    assert e.value.argument == "policy"


@pytest.mark.parametrize("plot, field", [(plotting.plot_control_map, "policy"),
                                         (plotting.plot_value_function, "V"),
                                         (plotting.plot_lyapunov_measure, "mu")])
def test_the_plots_refuse_a_solution_of_another_model(case1, erasure_model, plot, field):
    _, model, sol = case1
    _, other = erasure_model
    with pytest.raises(InputError, match="another model") as e:
        plot(other, sol)
    assert e.value.argument == field
    # on its own model the solution draws exactly what its array draws
    a = plot(model, sol).collections[0].get_array()
    b = plot(model, getattr(sol, field)).collections[0].get_array()
    np.testing.assert_array_equal(np.ma.filled(a, -1.0), np.ma.filled(b, -1.0))


def test_a_solution_without_a_digest_is_refused_with_the_way_out(case1):
    _, model, sol = case1
    anonymous = dataclasses.replace(sol, model_digest="")
    with pytest.raises(InputError, match="unknown model") as e:
        lmc.controller(model, anonymous, local="zero")
    assert "solution.policy" in str(e.value)
    lmc.controller(model, anonymous.policy, local="zero")  # the documented way out


def test_a_matching_digest_with_other_recorded_data_is_refused(case1):
    _, model, sol = case1
    for edit in ({"target": sol.target[:-1]}, {"grid": None}, {"controls": None}):
        with pytest.raises(InputError, match="inconsistent"):
            check_same_model(model, dataclasses.replace(sol, **edit))
    check_same_model(model, sol)  # the genuine one passes


def test_certificate_status_is_the_status_solve_gave(case1):
    _, _, sol = case1
    assert certificate_status(sol.certificate) == (lmc.Status.OPTIMAL, "")
    failed = dataclasses.replace(sol.certificate, primal_residual=0.5, ok=False,
                                 failures=("primal_residual",))
    status, why = certificate_status(failed)
    assert status is lmc.Status.ERROR and "primal_residual" in why


# ---------------------------------------------------------------------- load with a model
def test_load_with_its_model_recertifies_and_gives_the_solve_status(case1, saved):
    _, model, sol = case1
    back = lmc.Solution.load(saved, model=model)
    assert back.status is sol.status is lmc.Status.OPTIMAL
    assert back.load_check == "model"
    assert back.certificate is not sol.certificate and back.certificate.ok
    assert back.certificate.bound is not None and back.certificate.bound.verified
    np.testing.assert_array_equal(back.policy, sol.policy)
    np.testing.assert_allclose(back.mu, sol.mu, rtol=1e-12, atol=0)
    assert back.objective == pytest.approx(sol.objective, rel=1e-12)
    lmc.controller(model, back, local="zero")


def test_a_solution_solved_without_the_bound_gets_it_on_its_model(case1, erasure_model):
    """``Solution.certified_on(model)``: the same numbers, certified again with the verified
    bound, which is the bound a solve with it proves (the same floats: PI is deterministic);
    another model is refused, and a V changed on one box fails there."""
    gamma, model, sol = case1
    plain = lmc.solve(model, sol.gamma, "pi", bound=False)
    assert plain.ok and plain.certificate.bound is None
    back = plain.certified_on(model)
    assert back.status is lmc.Status.OPTIMAL and back.certificate.ok
    assert back.certificate.bound is not None and back.certificate.bound.verified
    assert "verified_bound" in back.certificate.checks(lmc.mdp.STRICT)
    for name in ("V", "theta", "policy"):
        np.testing.assert_array_equal(getattr(back, name), getattr(plain, name))
    assert back.objective == pytest.approx(plain.objective, rel=1e-13)
    full = lmc.solve(model, sol.gamma, "pi")
    np.testing.assert_array_equal(back.certificate.bound.V_lower, full.certificate.bound.V_lower)
    np.testing.assert_array_equal(back.certificate.bound.V_upper, full.certificate.bound.V_upper)
    assert back.load_check == plain.load_check == ""
    with pytest.raises(InputError, match="another model") as e:
        plain.certified_on(erasure_model[1])
    assert e.value.argument == "model"
    V = plain.V.copy()
    V[model.nontarget[0]] *= 1.5
    bad = dataclasses.replace(plain, V=V).certified_on(model)
    assert bad.status is lmc.Status.ERROR and "certified again on the model" in bad.message


def test_load_with_another_model_is_refused(saved, erasure_model):
    _, other = erasure_model
    with pytest.raises(InputError, match="another model") as e:
        lmc.Solution.load(saved, model=other)
    assert e.value.argument == "model"


def test_load_with_a_model_recomputes_what_the_file_claims(case1, tmp_path):
    """A stored check edited to fail is recomputed from the model's data, where it passes."""
    _, model, sol = case1
    path = _rewrite(sol, tmp_path / "res.lmc",
                    lambda a: _edit_meta_certificate(a, primal_residual=0.5))
    assert lmc.Solution.load(path).status is lmc.Status.ERROR  # the stored numbers fail
    assert lmc.Solution.load(path, model=model).status is lmc.Status.OPTIMAL  # the truth


@pytest.mark.parametrize("edit", ["V alone", "V, objective and certificate"])
def test_load_with_a_model_catches_a_value_function_the_file_cannot(case1, tmp_path, edit):
    """V changed on one box: without the model's data (m, P, G) the file's own numbers cannot
    show it; the model's certificate does (V is no longer dual feasible / optimal)."""
    _, model, sol = case1
    keep = model.nontarget
    V = sol.V.copy()
    V[keep[0]] *= 1.5
    forged = dataclasses.replace(sol, V=V)
    if edit != "V alone":
        d = float(model.m[keep] @ V[keep])
        forged = dataclasses.replace(forged, objective=d, certificate=dataclasses.replace(
            sol.certificate, dual_objective=d))
    path = forged.save(tmp_path / "forged.lmc")
    assert lmc.Solution.load(path).status is lmc.Status.OPTIMAL  # its own numbers pass
    back = lmc.Solution.load(path, model=model)
    assert back.status is lmc.Status.ERROR and not back.certificate.ok
    assert "dual_infeasibility" in back.certificate.failures
    assert "re-certified against the model" in back.message


def test_an_infeasibility_proof_is_verified_again_on_the_model(tmp_path):
    system = lmc.systems.cart_pendulum(noise="erasure", p=0.5, substeps=4)
    model = lmc.discretize(system, boxes=(8, 8), samples_per_box=3, quiet=True)
    sol = lmc.solve(model, gamma=50.0, solver="pi")
    assert sol.status is lmc.Status.INFEASIBLE
    path = sol.save(tmp_path / "inf.lmc")
    assert lmc.Solution.load(path, model=model).status is lmc.Status.INFEASIBLE
    forged = _rewrite(sol, tmp_path / "neg.lmc", lambda a: a.__setitem__("farkas_w",
                                                                         -a["farkas_w"]))
    back = lmc.Solution.load(forged, model=model)
    assert back.status is lmc.Status.INFEASIBLE_INACCURATE
    assert not back.farkas.verified


# ---------------------------------------------------------------------- load without a model
def _set(key, value):
    def change(a):
        a[key] = value(a[key])
    return change


#: what is changed, and the entry the refusal must name
TAMPERED = {
    "policy all 0": (_set("policy", lambda p: np.zeros_like(p)), "`policy`"),
    "V all NaN": (_set("V", lambda v: np.full_like(v, np.nan)), "`V`"),
    "V all inf": (_set("V", lambda v: np.full_like(v, np.inf)), "`V`"),
    "theta with an inf": (_set("theta", lambda t: np.where(t == t.max(), np.inf, t)),
                          "`theta`"),
    "certificate policy 1e9": (_set("certificate_policy", lambda p: np.full_like(p, 10**9)),
                               "`certificate_policy`"),
    "certificate policy -7": (_set("certificate_policy", lambda p: np.full_like(p, -7)),
                              "`certificate_policy`"),
    "certificate mu of length 1e5": (_set("certificate_mu", lambda m: np.ones(10**5)),
                                     "`certificate_mu`"),
    "mu not the certificate's": (_set("mu", lambda m: 2 * m), "`mu`"),
    "another objective": (lambda a: _meta(a, objective=0.5), "`objective`"),
    "another gamma in the certificate": (lambda a: _edit_meta_certificate(a, gamma=2.0),
                                         "`certificate.gamma`"),
    "no target entry": (lambda a: a.pop("target"), "`target`"),
    "no controls entry": (lambda a: a.pop("controls"), "`controls`"),
    "no V": (lambda a: a.pop("V"), "`V/theta/policy/mu`"),
}


@pytest.mark.parametrize("what", TAMPERED)
def test_a_tampered_file_with_a_recomputed_checksum_is_refused(case1, tmp_path, what):
    _, _, sol = case1
    change, entry = TAMPERED[what]
    path = _rewrite(sol, tmp_path / "bad.lmc", change)
    with pytest.raises(SolutionFileError) as e:
        lmc.Solution.load(path)
    assert f"invalid {entry}" in str(e.value)


def test_a_genuine_file_loads_with_its_status_from_the_numbers(case1, saved):
    _, _, sol = case1
    back = lmc.Solution.load(saved)
    assert back.status is lmc.Status.OPTIMAL and back.load_check == "stored numbers"
    assert back.message == sol.message


def test_a_stored_ok_that_its_numbers_contradict_is_recomputed(case1, tmp_path):
    _, model, sol = case1
    path = _rewrite(sol, tmp_path / "ok.lmc",
                    lambda a: _edit_meta_certificate(a, primal_residual=0.5, ok=True,
                                                     failures=[]))
    back = lmc.Solution.load(path)
    assert back.status is lmc.Status.ERROR
    assert not back.certificate.ok and "primal_residual" in back.certificate.failures
    assert "'optimal' before" in back.message
    with pytest.raises(InputError, match="no certified policy"):
        lmc.controller(model, back, local="zero")


def test_checks_declared_not_applicable_in_a_file_are_refused(case1, tmp_path):
    """A forger cannot hide a failed check by declaring it not applicable: only certify_policy
    makes such certificates, never a solve, so a solution file with any is refused."""
    from lmcontrol.errors import SolutionFileError

    _, _, sol = case1
    path = _rewrite(sol, tmp_path / "na.lmc",
                    lambda a: _edit_meta_certificate(a, primal_residual=0.5,
                                                     not_applicable=["primal_residual"]))
    with pytest.raises(SolutionFileError, match="not_applicable"):
        lmc.Solution.load(path)


def test_the_stored_status_is_not_read(case1, tmp_path):
    """Stored words that the numbers contradict either way are replaced by the numbers'."""
    _, _, sol = case1
    path = _rewrite(sol, tmp_path / "s.lmc", lambda a: _meta(a, status="optimal_inaccurate"))
    assert lmc.Solution.load(path).status is lmc.Status.OPTIMAL
    path = _rewrite(sol, tmp_path / "l.lmc",
                    lambda a: _edit_meta_certificate(a, duality_gap=1e-4))
    back = lmc.Solution.load(path)
    assert back.status is lmc.Status.OPTIMAL_INACCURATE  # passes only at LOOSE
    assert "duality_gap" in back.message


def test_a_file_without_its_grid_loads_but_is_refused_by_its_model(case1, tmp_path):
    """A model built from matrices has no grid, so a file may lack one; the model check
    still sees that this one's model has a grid."""
    _, model, sol = case1
    path = _rewrite(sol, tmp_path / "nogrid.lmc",
                    lambda a: [a.pop(k) for k in list(a) if k.startswith("grid_")])
    back = lmc.Solution.load(path)
    assert back.grid is None
    with pytest.raises(InputError, match="inconsistent"):
        lmc.Solution.load(path, model=model)
    with pytest.raises(InputError, match="inconsistent"):
        lmc.controller(model, back, local="zero")


def test_save_refuses_a_solution_it_could_not_bind_on_load(case1, tmp_path):
    _, _, sol = case1
    with pytest.raises(InputError, match="target"):
        dataclasses.replace(sol, target=None).save(tmp_path / "x.lmc")
    assert not (tmp_path / "x.lmc").exists()


# ---------------------------------------------------------------------- the states
@pytest.mark.parametrize("x", [[[np.nan, 0.0]], [[0.0, np.inf]], [[0.1, 0.2], [-np.inf, 0]]])
def test_a_non_finite_state_is_refused_not_given_the_last_box(case1, x):
    _, model, sol = case1
    ctrl = lmc.controller(model, sol, local="zero")
    with pytest.raises(InputError, match="non-finite state") as e:
        ctrl(x)
    assert e.value.argument == "x"


@pytest.mark.parametrize("x", ["0.3,0.0", [[0.3], [0.1, 0.2]],
                               np.array([[0.3, None]], dtype=object),
                               np.array([[0.3, 0.0]], dtype=complex),
                               np.array([["0.3", "0.0"]]), [[True, False]], [[0.1, 0.2, 0.3]]])
def test_anything_but_real_states_is_refused_naming_x(case1, x):
    _, model, sol = case1
    ctrl = lmc.controller(model, sol, local="zero")
    with pytest.raises(InputError) as e:
        ctrl(x)
    assert e.value.argument == "x" and "(n, 2)" in str(e.value)


def test_a_finite_state_outside_the_domain_gets_its_boundary_box(case1):
    _, model, sol = case1
    ctrl = lmc.controller(model, sol, local="zero")
    g = model.grid
    inside = np.array([[g.lower[0] + 0.5 * g.widths[0], g.upper[1] - 0.5 * g.widths[1]]])
    outside = np.array([[inside[0, 0], g.upper[1] + 100.0]])  # velocity far above the domain
    np.testing.assert_array_equal(ctrl(outside), ctrl(inside))
    ctrl(np.array([[0.3, 0.0]], dtype=object))  # an object array of numbers is numbers
