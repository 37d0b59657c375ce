"""What the figures draw: the data of their lines and images, their limits, labels and units.

Each plot function takes ``ax=`` and returns that Axes (matplotlib's convention); the tests read
back what it drew (line data, mesh arrays, colour limits, labels) and compare it with the
numbers it was given, computed here independently.
"""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol import plotting
from lmcontrol.errors import InputError
from lmcontrol.simulate import open_loop_trajectories, simulate, trajectory

matplotlib = pytest.importorskip("matplotlib")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402


@pytest.fixture(scope="module")
def case(pendulum):
    """The 10 x 10 pendulum (2 samples per box, 4 substeps) with the all-zero-index policy."""
    system, model = pendulum(10, 2, substeps=4)
    policy = np.zeros(model.n_boxes, dtype=np.int64)
    policy[model.target] = -1
    return system, model, policy


@pytest.fixture(scope="module")
def sim(case):
    system, model, policy = case
    return simulate(system, model, policy, samples_per_box=4, steps=5)


def _mesh(ax: Axes):
    return ax.collections[0]


def _colorbar_label(ax: Axes) -> str:
    return _mesh(ax).colorbar.ax.get_ylabel()


def _saved(ax, path) -> None:
    assert isinstance(ax, Axes)
    ax.figure.savefig(path)
    assert path.stat().st_size > 0


def test_plot_box_field_draws_the_values_box_by_box(case, tmp_path):
    _, model, _ = case
    values = np.arange(model.n_boxes, dtype=float)
    values[model.target] = np.nan
    ax = plotting.plot_box_field(model.grid, values, "field", "viridis", label="v [m]")
    _saved(ax, tmp_path / "field.png")
    assert ax.get_xlabel() == "x [rad]" and ax.get_ylabel() == "xdot [rad/s]"
    assert ax.get_title() == "field" and _colorbar_label(ax) == "v [m]"
    np.testing.assert_allclose(ax.get_xlim(), (-np.pi, np.pi))
    np.testing.assert_allclose(ax.get_ylim(), (-10, 10))
    # the mesh holds values.reshape(shape).T: row = second dimension, column = first
    Z = _mesh(ax).get_array().reshape(10, 10)
    np.testing.assert_array_equal(np.ma.getdata(Z)[3, 7], values.reshape(10, 10)[7, 3])
    # target boxes are masked (blank), every other box holds its value
    i, j = np.unravel_index(model.target, (10, 10))
    assert np.all(np.ma.getmaskarray(Z)[j, i])
    assert np.ma.count_masked(Z) == model.target.size
    # colour limits: the finite data range
    norm = _mesh(ax).norm
    assert (norm.vmin, norm.vmax) == (np.nanmin(values), np.nanmax(values))


def test_plots_draw_into_the_given_axes_and_return_it(case, sim):
    system, model, policy = case
    fig, axes = plt.subplots(2, 4)
    calls = [
        lambda ax: plotting.plot_box_field(model.grid, np.linspace(1e-6, 1, 100), ax=ax,
                                           log=True),
        lambda ax: plotting.plot_lyapunov_measure(model, np.ones(model.n_boxes), ax=ax),
        lambda ax: plotting.plot_control_map(model, policy, ax=ax),
        lambda ax: plotting.plot_value_function(model, np.ones(model.n_boxes), ax=ax),
        lambda ax: plotting.plot_attraction_map(sim, model, ax=ax),
        lambda ax: plotting.plot_attraction_curve(sim, ax=ax, dt=0.1),
        lambda ax: plotting.plot_trajectories(0.1, None, np.zeros((3, 2)), ax=ax),
        lambda ax: plotting.plot_controls(0.1, np.zeros((2, 1)), ax=ax),
    ]
    for call, ax in zip(calls, axes.ravel(), strict=True):
        assert call(ax) is ax
        assert ax.figure is fig
    assert len(plt.get_fignums()) == 1  # nothing drew a figure of its own


def test_lyapunov_measure_on_a_log_scale_with_the_measure_unit(case, tmp_path):
    _, model, _ = case
    mu = np.random.default_rng(0).lognormal(0, 3, model.n_boxes)
    ax = plotting.plot_lyapunov_measure(model, mu)
    _saved(ax, tmp_path / "mu.png")
    # mu solves gamma P' mu - mu = -m with m the box volumes: unit rad * rad/s
    assert _colorbar_label(ax) == "Lyapunov measure μ [rad·rad/s] (log scale)"
    assert type(_mesh(ax).norm).__name__ == "LogNorm"
    keep = np.setdiff1d(np.arange(model.n_boxes), model.target)
    assert _mesh(ax).norm.vmin == pytest.approx(mu[keep].min())
    # also accepted on the non-target boxes only, with the same picture
    ax1 = plotting.plot_lyapunov_measure(model, mu[model.nontarget])
    np.testing.assert_array_equal(np.ma.getdata(_mesh(ax1).get_array()).ravel()[
        ~np.ma.getmaskarray(_mesh(ax1).get_array()).ravel()],
        np.ma.getdata(_mesh(ax).get_array()).ravel()[
        ~np.ma.getmaskarray(_mesh(ax).get_array()).ravel()])


def test_plot_control_map_shows_the_control_values_with_their_unit(case, tmp_path):
    _, model, policy = case
    rng = np.random.default_rng(1)
    pol = rng.integers(0, model.n_controls, model.n_boxes)
    pol[model.target] = -1
    ax = plotting.plot_control_map(model, pol)
    _saved(ax, tmp_path / "u.png")
    Z = _mesh(ax).get_array().reshape(10, 10).T  # back to (first, second) dimension
    u = model.controls[np.clip(pol, 0, None), 0].reshape(10, 10)
    keep = pol.reshape(10, 10) >= 0
    np.testing.assert_array_equal(np.ma.getdata(Z)[keep], u[keep])
    assert np.all(np.ma.getmaskarray(Z)[~keep])
    assert _colorbar_label(ax) == "u [N]"  # from the model's control_names/units
    assert (_mesh(ax).norm.vmin, _mesh(ax).norm.vmax) == (-80.0, 80.0)
    with pytest.raises(InputError):
        plotting.plot_control_map(model, np.full(model.n_boxes, model.n_controls))


def test_labels_come_from_the_model_not_the_pendulum():
    # a 2-d system with other names and units: every label follows it
    dom = lmc.Domain([0.0, -1.0], [2.0, 1.0], names=("q", "p"), units=("m", "m/s"))
    system = lmc.model.systems.base.ControlledSystem(
        step=lambda x, u, xi: 0.5 * x + 0.1 * u, domain=dom, controls=np.array([-1.0, 1.0]),
        noise=lmc.model.systems.base.deterministic_noise(),
        cost=lambda x, u, xi: np.sum(x**2, axis=1), equilibrium=np.array([1.0, 0.0]),
        control_names=("F",), control_units=("kN",), dt=0.5)
    model = lmc.discretize(system, boxes=(4, 4), samples_per_box=2, quiet=True)
    ax = plotting.plot_control_map(model, np.zeros(16, dtype=int))
    assert (ax.get_xlabel(), ax.get_ylabel(), _colorbar_label(ax)) == ("q [m]", "p [m/s]",
                                                                      "F [kN]")
    ax = plotting.plot_lyapunov_measure(model, np.ones(16))
    assert _colorbar_label(ax) == "Lyapunov measure μ [m·m/s] (log scale)"
    ax = plotting.plot_trajectories(system.dt, np.zeros((3, 2)), None, 1, domain=dom)
    assert ax.get_ylabel() == "p [m/s]" and ax.get_xlabel() == "time [s]"
    ax = plotting.plot_controls(system.dt, np.ones(2), ylabel=system.control_label(0))
    assert ax.get_ylabel() == "F [kN]"


def test_plot_value_function(case, tmp_path):
    _, model, _ = case
    V = np.random.default_rng(2).random(model.n_boxes) * 100
    ax = plotting.plot_value_function(model, V, title="V")
    _saved(ax, tmp_path / "V.png")
    assert _colorbar_label(ax) == "optimal cost V [stage-cost units]"
    keep = model.nontarget
    assert _mesh(ax).norm.vmax == pytest.approx(V[keep].max())


def test_attraction_curve_draws_percent_over_seconds_and_the_reference_line(sim):
    ax = plotting.plot_attraction_curve(sim, reference=0.66, dt=0.1, title="Case 2")
    curve, ref = ax.get_lines()
    np.testing.assert_allclose(curve.get_ydata(), 100 * sim.attracted_over_time)
    np.testing.assert_allclose(curve.get_xdata(), 0.1 * np.arange(sim.steps + 1))
    # the paper's 66 % for erasure 0.5, drawn at 66 on the percent axis (not at 0.66)
    np.testing.assert_allclose(ref.get_ydata(), [66.0, 66.0])
    assert ref.get_linestyle() == "--"
    assert ax.get_ylim() == (0, 105)
    np.testing.assert_allclose(ax.get_xlim(), (0, 0.1 * sim.steps))
    assert ax.get_xlabel() == "time [s]" and ax.get_ylabel() == "initial states attracted [%]"
    assert ax.get_title() == "Case 2"
    assert "paper: 66 %" in [t.get_text() for t in ax.get_legend().get_texts()]
    # without dt the axis is in time steps; a percentage given as the reference is refused
    ax = plotting.plot_attraction_curve(sim)
    assert ax.get_xlabel() == "time step"
    np.testing.assert_allclose(ax.get_lines()[0].get_xdata(), np.arange(sim.steps + 1))
    with pytest.raises(InputError, match="fraction"):
        plotting.plot_attraction_curve(sim, reference=66.0)


def test_paper_attraction_curves_put_the_reference_at_the_papers_percentage(tmp_path):
    from lmcontrol.apps.paper import PAPER_CASES

    fake = lmc.SimulationResult(0.5, np.linspace(0, 0.5, 11), np.zeros(4), np.zeros((4, 2)),
                                np.zeros((4, 2)), np.zeros((0, 11, 2)), np.zeros(0), 10, 1, 0,
                                "zero")
    expected = {"case1_damping_sigma0.1": 100.0, "case2_erasure0.15": 97.0,
                "case2_erasure0.5": 66.0}
    for case in PAPER_CASES:
        ax = plotting.plot_attraction_curve(fake, reference=case.paper_attracted_fraction)
        assert ax.get_lines()[1].get_ydata()[0] == pytest.approx(expected[case.case])


def test_attraction_map_pools_boxes_and_scales_to_the_data(case, sim):
    _, model, _ = case
    # single boxes: the per-box percentages, colour scale from the data's floor to 100
    ax = plotting.plot_attraction_map(sim, model, block=None)
    Z = np.ma.getdata(_mesh(ax).get_array()).reshape(10, 10).T
    np.testing.assert_allclose(Z, 100 * sim.attracted_by_box.reshape(10, 10))
    assert _mesh(ax).norm.vmax == 100.0
    assert _mesh(ax).norm.vmin == min(np.floor(100 * sim.attracted_by_box.min() / 5) * 5, 99)
    assert _colorbar_label(ax) == "initial states attracted [%]"
    # 5 x 5 blocks: each region is the mean over its 25 boxes (every box has S states)
    ax = plotting.plot_attraction_map(sim, model, block=5)
    Z = np.ma.getdata(_mesh(ax).get_array()).reshape(2, 2).T
    by = sim.attracted_by_box.reshape(10, 10)
    ref = 100 * np.array([[by[:5, :5].mean(), by[:5, 5:].mean()],
                          [by[5:, :5].mean(), by[5:, 5:].mean()]])
    np.testing.assert_allclose(Z, ref)
    assert "5 x 5 boxes" in ax.get_title()
    # auto: S = 4 needs 4 x 4 boxes for 64 states; 5 divides 10 evenly
    ax = plotting.plot_attraction_map(sim, model)
    assert _mesh(ax).get_array().size == 4
    with pytest.raises(InputError):
        plotting.plot_attraction_map(sim, model, block=0)


def test_plot_trajectories_in_seconds_with_wraps_broken(case, tmp_path):
    system, model, policy = case
    x0 = np.array([0.3, 0.0])
    open_loop = trajectory(system, x0, steps=20)
    closed = trajectory(system, x0, steps=20, policy=policy, model=model)
    ax = plotting.plot_trajectories(0.1, open_loop, closed, 1, domain=system.domain)
    _saved(ax, tmp_path / "traj.png")
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    np.testing.assert_allclose(lines["closed loop"].get_ydata(), closed[:, 1])
    np.testing.assert_allclose(lines["open loop"].get_xdata(), 0.1 * np.arange(21))
    assert ax.get_ylabel() == "xdot [rad/s]" and ax.get_xlabel() == "time [s]"
    # a wrapped angle (periodic in the domain) is broken by a NaN, not drawn as a stroke
    wrapped = np.array([[3.0, 0], [3.1, 0], [-3.1, 0], [-3.0, 0]])
    ax = plotting.plot_trajectories(0.1, None, wrapped, 0, domain=system.domain)
    y = ax.get_lines()[0].get_ydata()
    assert np.isnan(y).sum() == 1 and np.isnan(y[2])
    assert ax.get_ylabel() == "x [rad]"
    with pytest.raises(InputError):
        plotting.plot_trajectories(0.1, None, None, 0)


def test_plot_controls_is_a_zero_order_hold(tmp_path):
    u = np.array([[10.0], [-20.0], [0.0]])
    ax = plotting.plot_controls(0.1, u, ylabel="u [N]", limits=(-80, 80))
    _saved(ax, tmp_path / "u.png")
    stairs = ax.patches[0]
    values, edges, _ = stairs.get_data()
    np.testing.assert_allclose(values, [10, -20, 0])
    np.testing.assert_allclose(edges, [0, 0.1, 0.2, 0.3])
    np.testing.assert_allclose([ln.get_ydata()[0] for ln in ax.get_lines()], [-80, 80])
    assert ax.get_xlabel() == "time [s]" and ax.get_ylabel() == "u [N]"
    with pytest.raises(InputError):
        plotting.plot_controls(0.1, np.zeros((0, 1)))


def test_plot_phase_portrait(case, tmp_path):
    system, _, _ = case
    ax = plotting.plot_phase_portrait(system, grid_density=15)
    _saved(ax, tmp_path / "phase.png")
    orbits = open_loop_trajectories(system, 3, 10)
    assert orbits.shape == (3, 11, 2)
    for k in range(3):  # orbit k is the open-loop trajectory with seed k from a seeded start
        np.testing.assert_array_equal(orbits[k], lmc.trajectory(system, orbits[k, 0], 10, seed=k))
    ax = plotting.plot_phase_portrait(system, grid_density=10, trajectories=orbits)
    _saved(ax, tmp_path / "phase_traj.png")
    assert ax.get_xlabel() == "x [rad]" and ax.get_ylabel() == "xdot [rad/s]"
    eq = [ln for ln in ax.get_lines() if ln.get_label() == "equilibrium"][0]
    assert (eq.get_xdata()[0], eq.get_ydata()[0]) == (0.0, 0.0)
    drawn = [ln for ln in ax.get_lines() if ln.get_label() != "equilibrium"]
    assert len(drawn) == 3  # the given orbits, nothing simulated by the plot
    for ln, orbit in zip(drawn, orbits, strict=True):
        x = np.asarray(ln.get_xdata(), dtype=float)
        np.testing.assert_array_equal(x[~np.isnan(x)], orbit[:, 0])
    one = plotting.plot_phase_portrait(system, grid_density=10, trajectories=orbits[0])
    assert len(one.get_lines()) == 2
    with pytest.raises(InputError, match="open_loop_trajectories"):
        plotting.plot_phase_portrait(system, grid_density=10, trajectories=10)


def test_box_field_rejects_wrong_length(case):
    _, model, _ = case
    with pytest.raises(InputError):
        plotting.plot_box_field(model.grid, np.zeros(7), "bad", "viridis")
