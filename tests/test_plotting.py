"""Every plot function draws a figure that can be saved as a non-empty PNG."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol import plotting
from lmcontrol.errors import InputError
from lmcontrol.simulate import simulate, trajectory

matplotlib = pytest.importorskip("matplotlib")
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402


@pytest.fixture(scope="module")
def pendulum():
    system = lmc.systems.cart_pendulum(noise="damping", sigma=0.1, substeps=4)
    model = lmc.discretize(system, boxes=(10, 10), samples_per_box=2, quiet=True)
    policy = np.zeros(model.n_boxes, dtype=np.int64)
    policy[model.target] = -1
    return system, model, policy


@pytest.fixture(scope="module")
def sim(pendulum):
    system, model, policy = pendulum
    return simulate(system, model, policy, samples_per_box=1, steps=5)


def _saved(fig, ax, path) -> None:
    assert isinstance(fig, Figure)
    assert isinstance(ax, Axes)
    fig.savefig(path)
    assert path.stat().st_size > 0


def test_plot_box_field(pendulum, tmp_path):
    _, model, _ = pendulum
    values = np.arange(model.n_boxes, dtype=float)
    values[model.target] = np.nan
    fig, ax = plotting.plot_box_field(model.grid, values, "field", "viridis", label="v")
    _saved(fig, ax, tmp_path / "field.png")
    assert ax.get_xlabel() == "x [rad]" and ax.get_ylabel() == "xdot [rad/s]"
    # the mesh holds values.reshape(shape).T: row = second dimension, column = first
    mesh = ax.collections[0]
    Z = np.ma.getdata(mesh.get_array()).reshape(10, 10)
    np.testing.assert_array_equal(Z[3, 7], values.reshape(10, 10)[7, 3])


def test_plot_box_field_on_given_axes_and_log(pendulum, tmp_path):
    _, model, _ = pendulum
    plt = pytest.importorskip("matplotlib.pyplot")
    fig0, ax0 = plt.subplots()
    fig, ax = plotting.plot_box_field(model.grid, np.linspace(1e-6, 1.0, 100), "log", "magma",
                                      ax=ax0, log=True)
    assert fig is fig0 and ax is ax0
    _saved(fig, ax, tmp_path / "log.png")


def test_plot_lyapunov_measure(pendulum, tmp_path):
    _, model, _ = pendulum
    mu = np.random.default_rng(0).lognormal(0, 3, model.n_boxes)
    fig, ax = plotting.plot_lyapunov_measure(model, mu)
    _saved(fig, ax, tmp_path / "mu.png")
    # also accepted on the non-target boxes only
    fig, ax = plotting.plot_lyapunov_measure(model, mu[model.nontarget])
    _saved(fig, ax, tmp_path / "mu1.png")


def test_plot_control_map(pendulum, tmp_path):
    _, model, policy = pendulum
    rng = np.random.default_rng(1)
    pol = rng.integers(0, model.n_controls, model.n_boxes)
    pol[model.target] = -1
    for p in (policy, pol):
        fig, ax = plotting.plot_control_map(model, p)
        _saved(fig, ax, tmp_path / "u.png")
    with pytest.raises(InputError):
        plotting.plot_control_map(model, np.full(model.n_boxes, model.n_controls))


def test_plot_value_function(pendulum, tmp_path):
    _, model, _ = pendulum
    V = np.random.default_rng(2).random(model.n_boxes) * 100
    fig, ax = plotting.plot_value_function(model, V)
    _saved(fig, ax, tmp_path / "V.png")


def test_plot_attraction_map_and_curve(pendulum, sim, tmp_path):
    _, model, _ = pendulum
    fig, ax = plotting.plot_attraction_map(sim, model)
    _saved(fig, ax, tmp_path / "map.png")
    fig, ax = plotting.plot_attraction_curve(sim, paper_value=100.0)
    _saved(fig, ax, tmp_path / "curve.png")
    line = ax.get_lines()[0]
    np.testing.assert_allclose(line.get_ydata(), 100 * sim.attracted_over_time)


def test_plot_trajectories(pendulum, tmp_path):
    system, model, policy = pendulum
    x0 = np.array([0.3, 0.0])
    open_loop = trajectory(system, x0, steps=20)
    closed = trajectory(system, x0, steps=20, policy=policy, model=model)
    for component in (0, 1):
        fig, ax = plotting.plot_trajectories(0.1, open_loop, closed, component,
                                             period=2 * np.pi if component == 0 else None)
        _saved(fig, ax, tmp_path / f"traj{component}.png")
    fig, ax = plotting.plot_trajectories(np.arange(21) * 0.1, None, closed, 1,
                                         ylabel=system.domain.label(1))
    _saved(fig, ax, tmp_path / "traj_t.png")
    assert ax.get_ylabel() == "xdot [rad/s]"
    with pytest.raises(InputError):
        plotting.plot_trajectories(0.1, None, None, 0)


def test_plot_phase_portrait(pendulum, tmp_path):
    system, _, _ = pendulum
    fig, ax = plotting.plot_phase_portrait(system, grid_density=15)
    _saved(fig, ax, tmp_path / "phase.png")
    fig, ax = plotting.plot_phase_portrait(system, grid_density=10, steps=10, n_trajectories=3)
    _saved(fig, ax, tmp_path / "phase_traj.png")
    assert ax.get_xlabel() == "x [rad]" and ax.get_ylabel() == "xdot [rad/s]"


def test_box_field_rejects_wrong_length(pendulum):
    _, model, _ = pendulum
    with pytest.raises(InputError):
        plotting.plot_box_field(model.grid, np.zeros(7), "bad", "viridis")
