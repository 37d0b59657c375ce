"""Closed-loop simulation: behaviour checked against independent computations."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

import lmcontrol as lmc
from lmcontrol.control import LQRController, linearize, lqr_controller, lqr_gain
from lmcontrol.errors import InputError
from lmcontrol.model.systems import (
    ControlledSystem,
    Domain,
    deterministic_noise,
    uniform_noise,
)
from lmcontrol.simulate import SimulationResult, simulate, trajectory

A_STABLE = np.array([[0.5, 0.2], [-0.1, 0.6]])
B_COL = np.array([[0.0], [1.0]])


def _quadratic_cost(x: np.ndarray, u: np.ndarray, xi: np.ndarray) -> np.ndarray:
    return np.sum(x**2, axis=1) + np.sum(u**2, axis=1)


def linear_system(A, B, controls, lower, upper, noise=None, noise_gain=0.0, periodic=None,
                  equilibrium=None) -> ControlledSystem:
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)

    def step(x, u, xi):
        return x @ A.T + u @ B.T + noise_gain * xi[:, :1]

    q = A.shape[0]
    return ControlledSystem(
        step=step,
        domain=Domain(lower, upper, periodic=periodic),
        controls=np.asarray(controls, dtype=float),
        noise=noise if noise is not None else deterministic_noise(),
        cost=_quadratic_cost,
        equilibrium=np.zeros(q) if equilibrium is None else equilibrium,
        name="linear test system",
    )


@pytest.fixture(scope="module")
def stable2d():
    system = linear_system(A_STABLE, B_COL, [0.0], [-1, -1], [1, 1])
    model = lmc.discretize(system, boxes=(10, 10), samples_per_box=4, quiet=True)
    return system, model


@pytest.fixture(scope="module")
def unstable1d():
    """x' = 1.2 x + u on [-1, 1], controls -1, -0.98, ..., 1, 40 boxes."""
    controls = np.round(np.arange(-1.0, 1.0 + 1e-9, 0.02), 10)
    system = linear_system([[1.2]], [[1.0]], controls, [-1.0], [1.0])
    model = lmc.discretize(system, boxes=(40,), samples_per_box=4, quiet=True)
    return system, model


def _policy_from_law(model, law) -> np.ndarray:
    """Per box, the control index closest to law(box centre); -1 on target boxes."""
    c = model.grid.centers()
    wanted = law(c)  # (N, d)
    pol = np.argmin(np.abs(model.controls[None, :, 0] - wanted[:, None, 0]), axis=1)
    pol[model.target] = -1
    return pol


def _zero_policy(model) -> np.ndarray:
    pol = np.zeros(model.n_boxes, dtype=np.int64)
    pol[model.target] = -1
    return pol


# ---------------------------------------------------------------------- trajectories
def test_open_loop_trajectory_is_matrix_powers(stable2d):
    system, _ = stable2d
    x0 = np.array([0.9, -0.7])
    tr = trajectory(system, x0, steps=40)
    expected = np.array([np.linalg.matrix_power(A_STABLE, k) @ x0 for k in range(41)])
    assert tr.shape == (41, 2)
    np.testing.assert_allclose(tr, expected, rtol=0, atol=1e-13)
    assert np.linalg.norm(tr[-1]) < 1e-6


def test_zero_policy_trajectory_is_matrix_powers(stable2d):
    # controls = {0}: the saturated LQR local controller is clipped to [0, 0] as well
    system, model = stable2d
    x0 = np.array([-0.95, 0.8])
    tr = trajectory(system, x0, steps=30, policy=_zero_policy(model), model=model)
    expected = np.array([np.linalg.matrix_power(A_STABLE, k) @ x0 for k in range(31)])
    np.testing.assert_allclose(tr, expected, rtol=0, atol=1e-13)


def test_trajectory_matches_stored_simulation_trajectory(stable2d):
    system, model = stable2d
    pol = _zero_policy(model)
    res = simulate(system, model, pol, samples_per_box=2, steps=12, store_trajectories=5)
    for k, i in enumerate(res.trajectory_indices):
        tr = trajectory(system, res.initial_states[i], steps=12, policy=pol, model=model)
        # same code path; only BLAS rounding of a batched vs a single matmul may differ
        np.testing.assert_allclose(tr, res.trajectories[k], rtol=1e-12, atol=1e-15)


# ---------------------------------------------------------------------- simulate
def test_stable_system_every_state_attracted(stable2d):
    system, model = stable2d
    res = simulate(system, model, _zero_policy(model), samples_per_box=8, steps=40)
    assert isinstance(res, SimulationResult)
    n = 100 * 8
    assert res.initial_states.shape == (n, 2) and res.final_states.shape == (n, 2)
    # independent: deterministic linear map, x_40 = A^40 x_0
    A40 = np.linalg.matrix_power(A_STABLE, 40)
    np.testing.assert_allclose(res.final_states, res.initial_states @ A40.T, atol=1e-13)
    assert res.attracted_fraction == 1.0
    np.testing.assert_array_equal(res.attracted_by_box, np.ones(100))
    # target = the 4 boxes of width 0.2 meeting the origin, i.e. the open square |x| < 0.2
    in_square = np.all(np.abs(res.initial_states) < 0.2, axis=1)
    assert res.attracted_over_time.shape == (41,)
    assert res.attracted_over_time[0] == pytest.approx(in_square.mean())
    assert res.attracted_over_time[-1] == 1.0


def test_stabilizing_policy_reaches_target(unstable1d):
    system, model = unstable1d
    pol = _policy_from_law(model, lambda c: -1.0 * c)
    res = simulate(system, model, pol, samples_per_box=8, steps=40)
    assert res.attracted_fraction == 1.0
    assert np.all(res.attracted_by_box == 1.0)
    assert np.all(np.abs(res.final_states) < 0.05)


def test_destabilizing_policy_fails(unstable1d):
    system, model = unstable1d
    pol = _policy_from_law(model, lambda c: +1.0 * c)
    res = simulate(system, model, pol, samples_per_box=8, steps=60)
    assert res.attracted_fraction < 1.0
    # only the states that start in the 2 target boxes (of 40) stay there, under local LQR
    assert res.attracted_fraction == pytest.approx(2 / 40)
    np.testing.assert_array_equal(np.nonzero(res.attracted_by_box)[0], model.target)
    # the others are pushed onto the boundary and clipped there (exit="saturate")
    np.testing.assert_allclose(np.abs(res.final_states[~res.attracted, 0]), 1.0)
    assert res.lost_fraction == 0.0


def test_exit_rule_loses_states(unstable1d):
    system, model = unstable1d
    pol = _policy_from_law(model, lambda c: +1.0 * c)
    res = simulate(system, model, pol, samples_per_box=8, steps=60, exit="exit")
    assert res.lost_fraction == pytest.approx(38 / 40)
    assert not np.any(res.attracted & res.lost)


def _assert_same_result(a: SimulationResult, b: SimulationResult) -> None:
    """Every figure and array of two simulation results, bit for bit."""
    assert a.attracted_fraction == b.attracted_fraction
    assert a.exit == b.exit
    for name in ("attracted_over_time", "attracted_by_box", "initial_states", "final_states",
                 "trajectories", "trajectory_boxes", "attracted", "lost",
                 "trajectory_indices"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def _noisy_unstable1d():
    """x' = 1.2 x + u + 0.1 xi, xi uniform on [-1, 1]: a noisy plant some states leave."""
    controls = np.round(np.arange(-1.0, 1.0 + 1e-9, 0.1), 10)
    system = linear_system([[1.2]], [[1.0]], controls, [-1.0], [1.0],
                           noise=uniform_noise(-1, 1), noise_gain=0.1)
    return system, lmc.discretize(system, boxes=(40,), samples_per_box=4, quiet=True)


@pytest.mark.parametrize("gain", [-0.9, -0.2, 0.5])
def test_exit_both_is_two_runs_in_one(gain):
    """exit="both": the saturated run and, in exit_rule, exactly a separate exit-rule run
    (the same noise); the exit rule loses states the saturated run keeps."""
    system, model = _noisy_unstable1d()
    pol = _policy_from_law(model, lambda c: gain * c)
    kw = dict(samples_per_box=6, steps=30, seed=5, store_trajectories=40)
    sat = simulate(system, model, pol, exit="saturate", **kw)
    ext = simulate(system, model, pol, exit="exit", **kw)
    both = simulate(system, model, pol, exit="both", **kw)
    _assert_same_result(both, sat)
    assert both.exit_rule is not None and sat.exit_rule is None
    _assert_same_result(both.exit_rule, ext)
    assert not sat.lost.any()
    assert ext.lost.any() == (gain > -0.5)  # 1.2 - 0.9 contracts; 1.0 and 1.7 do not
    # attracted under the exit rule = attracted under saturation and never left the domain
    np.testing.assert_array_equal(ext.attracted, sat.attracted & ~ext.lost)
    assert "under the exit rule" in both.summary()


def test_exit_both_on_the_pendulum():
    """The same on the compiled pendulum (Case 1, a coarse grid, an unsolved policy that
    drives states off the velocity bounds)."""
    system = lmc.systems.cart_pendulum(noise="damping", sigma=0.1, substeps=4)
    model = lmc.discretize(system, boxes=(12, 12), samples_per_box=3, quiet=True)
    pol = np.where(model.grid.centers()[:, 1] > 0, model.n_controls - 1, 0)
    pol[model.target] = -1
    kw = dict(samples_per_box=5, steps=25, seed=2, quiet=True)
    both = simulate(system, model, pol, exit="both", **kw)
    _assert_same_result(both, simulate(system, model, pol, exit="saturate", **kw))
    ext = simulate(system, model, pol, exit="exit", **kw)
    _assert_same_result(both.exit_rule, ext)
    assert 0 < ext.lost_fraction < 1


def test_all_minus_one_policy_is_local_controller_everywhere(unstable1d):
    system, model = unstable1d
    pol = np.full(model.n_boxes, -1)
    res = simulate(system, model, pol, samples_per_box=4, steps=40)
    assert res.attracted_fraction == 1.0
    assert "LQR" in res.local_controller

    # a user callable: the dead-beat law u = -1.2 x puts every state at 0 after one step
    def deadbeat(x):
        return -1.2 * x

    res = simulate(system, model, pol, samples_per_box=4, steps=3, local_controller=deadbeat)
    np.testing.assert_allclose(res.final_states, 0.0, atol=1e-15)
    np.testing.assert_array_equal(res.attracted_over_time[1:], 1.0)
    assert "deadbeat" in res.local_controller

    # no local controller: only states starting at the equilibrium could stay
    res = simulate(system, model, pol, samples_per_box=4, steps=40, local_controller="zero")
    assert res.attracted_fraction == 0.0


def test_target_radius_neighbourhood(stable2d):
    system, model = stable2d
    res = simulate(system, model, _zero_policy(model), samples_per_box=8, steps=0,
                   target_radius=[0.3, 0.15])
    expected = np.mean((np.abs(res.initial_states[:, 0]) <= 0.3)
                       & (np.abs(res.initial_states[:, 1]) <= 0.15))
    assert res.attracted_over_time.shape == (1,)
    assert res.attracted_fraction == pytest.approx(expected)
    res = simulate(system, model, _zero_policy(model), samples_per_box=4, steps=60,
                   target_radius=1e-6)
    assert res.attracted_fraction == 1.0


def test_target_radius_wraps_periodic_dimension():
    # the identity map on the circle [-pi, pi), equilibrium at 3.0 near the seam
    system = linear_system([[1.0]], [[0.0]], [0.0], [-np.pi], [np.pi], periodic=[True],
                           equilibrium=[3.0])
    model = lmc.discretize(system, boxes=(20,), samples_per_box=2, quiet=True)
    res = simulate(system, model, np.full(20, -1), samples_per_box=50, steps=2,
                   target_radius=0.3, local_controller="zero")
    x = res.initial_states[:, 0]
    distance = np.abs(np.angle(np.exp(1j * (x - 3.0))))
    assert np.any(x < -2.9)  # some states lie across the seam
    assert res.attracted_fraction == pytest.approx(np.mean(distance <= 0.3))


def test_same_seed_same_result_different_seed_different_states():
    system = linear_system(A_STABLE, B_COL, [-0.5, 0.0, 0.5], [-1, -1], [1, 1],
                           noise=uniform_noise(-1, 1), noise_gain=0.05)
    model = lmc.discretize(system, boxes=(6, 6), samples_per_box=2, quiet=True)
    pol = _zero_policy(model)
    a = simulate(system, model, pol, samples_per_box=3, steps=15, seed=3, store_trajectories=7)
    b = simulate(system, model, pol, samples_per_box=3, steps=15, seed=3, store_trajectories=7)
    c = simulate(system, model, pol, samples_per_box=3, steps=15, seed=4, store_trajectories=7)
    for name in ("initial_states", "final_states", "trajectories", "attracted_over_time",
                 "trajectory_indices"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.initial_states, c.initial_states)
    # the initial states are the grid's seeded sample points, box-major
    pts = model.grid.sample_points(3, "random", 3).reshape(-1, 2)
    np.testing.assert_array_equal(a.initial_states, pts)
    # the noise is drawn: the final states differ from the noiseless map
    A15 = np.linalg.matrix_power(A_STABLE, 15)
    assert not np.allclose(a.final_states, a.initial_states @ A15.T, atol=1e-6)
    # stored trajectories start and end where the states do
    assert a.trajectories.shape == (7, 16, 2)
    np.testing.assert_array_equal(a.trajectories[:, 0], a.initial_states[a.trajectory_indices])
    np.testing.assert_array_equal(a.trajectories[:, -1], a.final_states[a.trajectory_indices])
    np.testing.assert_array_equal(a.trajectory_boxes, a.trajectory_indices // 3)
    t1 = trajectory(system, [0.5, 0.5], 10, seed=9)
    t2 = trajectory(system, [0.5, 0.5], 10, seed=9)
    np.testing.assert_array_equal(t1, t2)


def test_summary_and_repr(stable2d):
    system, model = stable2d
    res = simulate(system, model, _zero_policy(model), samples_per_box=2, steps=5)
    assert "attracted_fraction=1.0000" in repr(res)
    text = res.summary()
    assert "100.00%" in text and "local controller" in text and "200 initial states" in text


# ---------------------------------------------------------------------- LQR
def test_lqr_gain_matches_riccati_solution():
    A = np.array([[1.1, 0.1], [0.0, 0.9]])
    B = np.array([[0.0], [1.0]])
    system = linear_system(A, B, [-1.0, 1.0], [-2, -2], [2, 2])
    A_num, B_num = linearize(system)
    np.testing.assert_allclose(A_num, A, atol=1e-8)
    np.testing.assert_allclose(B_num, B, atol=1e-8)
    for Q, R in [(np.eye(2), np.eye(1)), (np.diag([2.0, 0.5]), np.array([[0.3]]))]:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
        expected = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        np.testing.assert_allclose(lqr_gain(system, Q, R), expected, rtol=1e-6)
    K = lqr_gain(system)
    assert K.shape == (1, 2)
    assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1


def test_lqr_controller_saturates_and_wraps():
    system = linear_system([[1.2]], [[1.0]], [-0.5, 0.25], [-np.pi], [np.pi], periodic=[True])
    ctrl = lqr_controller(system)
    assert isinstance(ctrl, LQRController)
    K = float(ctrl.K[0, 0])
    x = np.array([[0.1], [3.0], [-3.0], [2 * np.pi - 0.1]])
    u = ctrl(x)[:, 0]
    wrapped = np.array([0.1, 3.0, -3.0, -0.1])
    np.testing.assert_allclose(u, np.clip(-K * wrapped, -0.5, 0.25))
    assert "LQR" in repr(ctrl)


def test_lqr_gain_stabilizes_cart_pendulum():
    system = lmc.systems.cart_pendulum(noise="damping", sigma=0.1, substeps=4)
    A, B = linearize(system)
    K = lqr_gain(system)
    assert np.max(np.abs(np.linalg.eigvals(A))) > 1  # the upright position is a saddle
    assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1


# ---------------------------------------------------------------------- validation
@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        ({"policy": np.zeros(99, dtype=int)}, "policy"),
        ({"policy": np.full(100, 1)}, "policy"),  # only control 0 exists
        ({"policy": np.full(100, -2)}, "policy"),
        ({"policy": np.full(100, 0.5)}, "policy"),
        ({"steps": -1}, "steps"),
        ({"samples_per_box": 0}, "samples_per_box"),
        ({"exit": "bounce"}, "exit"),
        ({"local_controller": "pid"}, "local_controller"),
        ({"target_radius": -0.1}, "target_radius"),
        ({"store_trajectories": -3}, "store_trajectories"),
    ],
)
def test_simulate_rejects_bad_input(stable2d, kwargs, argument):
    system, model = stable2d
    args = {"policy": _zero_policy(model), "steps": 2, "samples_per_box": 1}
    args.update(kwargs)
    with pytest.raises(InputError) as info:
        simulate(system, model, **args)
    assert info.value.argument == argument


def test_simulate_rejects_model_without_grid(stable2d):
    system, _ = stable2d
    bare = lmc.TransferModel.from_matrices([np.eye(4)], np.ones((1, 4)), [0])
    with pytest.raises(InputError, match="grid"):
        simulate(system, bare, np.array([-1, 0, 0, 0]), steps=1)


def test_bad_local_controller_output_is_reported(stable2d):
    system, model = stable2d
    with pytest.raises(InputError, match="local controller"):
        simulate(system, model, np.full(100, -1), samples_per_box=1, steps=1,
                 local_controller=lambda x: np.zeros((x.shape[0], 3)))


def test_trajectory_rejects_bad_input(stable2d):
    system, model = stable2d
    with pytest.raises(InputError):
        trajectory(system, [0.1, 0.2, 0.3])
    with pytest.raises(InputError):
        trajectory(system, [0.1, 0.2], steps=-1)
    with pytest.raises(InputError):
        trajectory(system, [0.1, 0.2], policy=_zero_policy(model))  # no model


def test_simulate_and_controller_read_the_policy_through_a_tree_partition():
    from lmcontrol.model.partition import TreePartition
    from lmcontrol.model.tree_build import discretize_partition

    s = lmc.systems.cart_pendulum(noise="erasure", p=0.85, substeps=2)
    t = TreePartition.uniform(s.domain, 8)
    t = t.refine(np.flatnonzero(np.abs(t.centers()[:, 0]) < 1.0), 1).partition
    model = discretize_partition(s, t, 3, 0, quiet=True)
    sol = lmc.solve(model, 1.05, solver="pi")
    assert sol.ok, sol.summary()
    law = lmc.controller(model, sol)
    x = t.sample_points(2, seed=4).reshape(-1, 2)
    box = t.index(x)
    off = sol.policy[box] >= 0
    np.testing.assert_array_equal(law(x)[off], model.controls[sol.policy[box[off]]])
    res = simulate(s, model, sol, samples_per_box=2, steps=20, seed=3, quiet=True)
    assert res.attracted_by_box.shape == (t.n_boxes,) and res.n_states == 2 * t.n_boxes
    np.testing.assert_array_equal(res.initial_states, t.sample_points(2, "random", 3)
                                  .reshape(-1, 2))
    # the same states given explicitly: the same run, bit for bit
    again = simulate(s, model, sol, steps=20, seed=3, quiet=True,
                     initial_states=res.initial_states)
    np.testing.assert_array_equal(again.final_states, res.final_states)
    np.testing.assert_array_equal(again.attracted_by_box, res.attracted_by_box)
    np.testing.assert_array_equal(again.trajectory_boxes, res.trajectory_boxes)
    one = simulate(s, model, sol, steps=5, quiet=True, initial_states=res.initial_states[:3])
    assert one.n_states == 3 and np.isnan(one.attracted_by_box).sum() >= t.n_boxes - 3
    with pytest.raises(InputError, match="initial_states"):
        simulate(s, model, sol, steps=5, quiet=True, initial_states=np.zeros((2, 3)))
