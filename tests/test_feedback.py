"""The feedback law u = ctrl(x) is the controller simulate and trajectory apply, and it drives a
python-control system to the same states (the documented example)."""

from __future__ import annotations

import dataclasses
import runpy
from pathlib import Path

import numpy as np
import pytest

import lmcontrol as lmc

EXAMPLE = Path(__file__).parent.parent / "examples" / "python_control.py"


@pytest.fixture(scope="module")
def case(solved_pendulum):
    return solved_pendulum(12)


def test_the_law_is_the_policy_outside_the_target(case):
    _, model, sol = case
    ctrl = lmc.controller(model, sol)
    x = model.grid.centers()
    u = ctrl(x)
    assert u.shape == (model.n_boxes, 1)
    out = np.setdiff1d(np.arange(model.n_boxes), model.target)
    np.testing.assert_array_equal(u[out, 0], model.controls[sol.policy[out], 0])
    # inside the target the saturated LQR acts: within the control bounds
    assert np.all(np.abs(u[model.target]) <= np.abs(model.controls).max())
    np.testing.assert_array_equal(ctrl(x[0]), u[:1])  # one state (q,) gives (1, d)


def test_simulate_applies_exactly_the_controller(case):
    system, model, sol = case
    S = 2
    n = model.n_boxes * S
    seen: list[tuple[np.ndarray, np.ndarray]] = []

    def recording_step(x, u, xi):
        if x.shape[0] == n:  # the rollout (not the LQR design, which steps a few points)
            seen.append((x.copy(), u.copy()))
        return system.step(x, u, xi)

    recorder = dataclasses.replace(system, step=recording_step)
    sim = lmc.simulate(recorder, model, sol, samples_per_box=S, steps=15, seed=4)
    assert len(seen) == 15
    ctrl = lmc.controller(model, sol, system=system)
    for x, u in seen:
        # the box controls exactly; the LQR's u = -K x up to the rounding of a matrix product
        # over a different number of rows
        np.testing.assert_allclose(u, ctrl(x), rtol=1e-12, atol=1e-12)
        box = ~ctrl.in_target(x)
        np.testing.assert_array_equal(u[box], ctrl(x)[box])
    # and the recorded states are the run's: the first its initial states (wrapped)
    np.testing.assert_allclose(seen[0][0], sim.initial_states, rtol=0, atol=1e-12)


def test_trajectory_is_the_controller_stepped_by_hand():
    system = lmc.systems.cart_pendulum(noise="none", substeps=4)
    model = lmc.discretize(system, boxes=(12, 12), samples_per_box=3, quiet=True)
    sol = lmc.solve(model, gamma=1.05)
    ctrl = lmc.controller(model, sol)
    x = np.array([2.0, 0.0])
    tr = lmc.trajectory(system, x, steps=40, policy=sol, model=model)
    dom = system.domain
    for k in range(40):
        x = dom.confine(dom.wrap(system(x, ctrl(x), 0.0)))[0]
        np.testing.assert_allclose(tr[k + 1], x, rtol=0, atol=1e-12)


def test_python_control_example_gives_the_same_closed_loop(case):
    control = pytest.importorskip("control", reason="python-control: lmcontrol[control]")
    _, model, sol = case
    example = runpy.run_path(str(EXAMPLE))
    nominal = lmc.systems.cart_pendulum(noise="none", substeps=4)
    ctrl = lmc.controller(model, sol, system=nominal)
    loop = example["closed_loop"](nominal, ctrl)
    assert isinstance(loop, control.InputOutputSystem) and loop.dt == nominal.dt
    t = np.arange(61) * nominal.dt
    resp = control.input_output_response(loop, t, 0, X0=[2.0, 0.0])
    ours = lmc.trajectory(nominal, [2.0, 0.0], steps=60, policy=sol, model=model)
    np.testing.assert_allclose(resp.states.T, ours, rtol=0, atol=1e-12)
    assert np.max(np.abs(ours[-1])) < 0.05  # and the loop is stabilized


def test_the_documented_python_control_example_runs():
    pytest.importorskip("control", reason="python-control: lmcontrol[control]")
    import lmcontrol.control.feedback as feedback

    doc = feedback.__doc__
    code = doc[doc.index("::\n") + 3: doc.index("``resp.states``")]
    code = "\n".join(line[4:] for line in code.splitlines())
    small = code.replace("boxes=(40, 40), samples_per_box=10", "boxes=(12, 12), samples_per_box=3")
    assert small != code, "the documented example changed: update this test"
    env: dict = {}
    exec(compile(small, "feedback.__doc__", "exec"), env)
    states = env["resp"].states.T
    assert states.shape == (101, 2) and np.allclose(states[0], [2.0, 0.0])
    ours = lmc.trajectory(env["plant"], [2.0, 0.0], steps=100, policy=env["ctrl"].policy,
                          model=env["model"])
    np.testing.assert_allclose(states, ours, rtol=0, atol=1e-12)


def test_a_target_radius_needs_the_equilibrium(case):
    # with equilibrium=None the radius test compared NaNs and no state was ever in the target
    _, model, sol = case
    ctrl = lmc.controller(model, sol, target_radius=0.3)
    assert ctrl.equilibrium is not None
    near = ctrl.equilibrium + 0.1
    assert ctrl.in_target(near[None, :])[0]
    with pytest.raises(lmc.errors.InputError, match="radius without equilibrium"):
        dataclasses.replace(ctrl, equilibrium=None)
