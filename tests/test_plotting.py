"""What the figures draw: the data of their lines and images, their limits, labels and units.

Each plot function takes ``ax=`` and returns that Axes (matplotlib's convention); the tests read
back what it drew (line data, mesh arrays, colour limits, labels) and compare it with the
numbers it was given, computed here independently: one colour scale per quantity across the
paper's cases, a key for every mark and line, unwrapped angles, labels with the state names.
"""

from __future__ import annotations

import dataclasses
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
from matplotlib.collections import LineCollection, PathCollection, QuadMesh  # noqa: E402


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


def _legend(ax: Axes) -> list[str]:
    """The legend's entries, in order ([] without a legend)."""
    legend = ax.get_legend()
    return [] if legend is None else [t.get_text() for t in legend.get_texts()]


def _unkeyed(ax: Axes) -> list[str]:
    """The marks and lines of ``ax`` that the reader cannot look up: a line or a collection
    (other than the colour-mapped ones, which have a colour bar) whose label is not in the
    legend, unless it repeats the style of a keyed line (the copies of one reference line)."""
    keys = set(_legend(ax))
    keyed_styles = {(ln.get_color(), ln.get_linestyle()) for ln in ax.get_lines()
                    if ln.get_label() in keys}
    missing = []
    for ln in ax.get_lines():
        if ln.get_label() not in keys and (ln.get_color(), ln.get_linestyle()) not in \
                keyed_styles:
            missing.append(f"line {ln.get_label()!r}")
    for c in ax.collections:
        if getattr(c, "colorbar", None) is not None:
            continue  # colour-mapped: keyed by its labelled colour bar
        if c.get_label() not in keys:
            missing.append(f"{type(c).__name__} {c.get_label()!r}")
    return missing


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
    assert _colorbar_label(ax) == "Lyapunov measure μ [rad·rad/s] of each box (log scale)"
    assert type(_mesh(ax).norm).__name__ == "LogNorm"
    keep = np.setdiff1d(np.arange(model.n_boxes), model.target)
    assert _mesh(ax).norm.vmin == pytest.approx(mu[keep].min())
    # also accepted on the non-target boxes only, with the same picture
    ax1 = plotting.plot_lyapunov_measure(model, mu[model.nontarget])
    np.testing.assert_array_equal(np.ma.getdata(_mesh(ax1).get_array()).ravel()[
        ~np.ma.getmaskarray(_mesh(ax1).get_array()).ravel()],
        np.ma.getdata(_mesh(ax).get_array()).ravel()[
        ~np.ma.getmaskarray(_mesh(ax).get_array()).ravel()])


def _linear_system():
    """A small 2-d linear system with its own names and units (built without compiling)."""
    dom = lmc.Domain([0.0, -1.0], [2.0, 1.0], names=("q", "p"), units=("m", "m/s"))
    return lmc.model.systems.base.ControlledSystem(
        step=lambda x, u, xi: 0.5 * x + 0.1 * u, domain=dom, controls=np.array([-1.0, 1.0]),
        noise=lmc.model.systems.base.deterministic_noise(),
        cost=lambda x, u, xi: np.sum(x**2, axis=1), equilibrium=np.array([1.0, 0.0]),
        control_names=("F",), control_units=("kN",), dt=0.5)


def test_lyapunov_density_is_the_measure_per_unit_area_for_initial_mass_one(case):
    # mu = m + gamma P' mu: mu / m(X - target) is per unit of initial mass, / |D_i| per area;
    # the same density on two grids of different box sizes draws the same values
    models = [lmc.discretize(_linear_system(), boxes=(b, b), samples_per_box=2, quiet=True)
              for b in (4, 8)]
    for model in models:
        boxes = model.grid.shape[0]
        grid = model.grid
        centres = grid.lower + (grid.multi_index(np.arange(grid.n_boxes)) + 0.5) * grid.widths
        f = 1.0 + centres[:, 0] ** 2  # a density in 1/(rad·rad/s), the same on both grids
        mass = model.m[model.nontarget].sum()
        mu = f * grid.volumes() * mass
        sub, dens = plotting.lyapunov_density(model, mu)
        keep = model.nontarget
        np.testing.assert_allclose(dens[keep], f[keep], rtol=1e-12)
        assert np.all(np.isnan(dens[model.target]))
        ax = plotting.plot_lyapunov_measure(model, mu, density=True)
        Z = _mesh(ax).get_array().reshape(boxes, boxes).T.ravel()
        np.testing.assert_allclose(np.ma.getdata(Z)[keep], f[keep], rtol=1e-12)
        assert _colorbar_label(ax) == "Lyapunov measure density [1/(m·m/s)]"
    ax = plotting.plot_lyapunov_measure(case[1], np.ones(case[1].n_boxes), density=True)
    assert _colorbar_label(ax) == "Lyapunov measure density [1/(rad·rad/s)]"
    with pytest.raises(InputError, match="how='sum'"):
        plotting.plot_lyapunov_measure(model, mu, density=True, how="mean")
    dom = lmc.Domain([0, 0, 0], [1, 1, 1], units=("m", "", "s"))
    assert (plotting.density_unit(dom), plotting.density_unit(dom, (0, 1)),
            plotting.density_unit(dom, (1,))) == ("1/(m·s)", "1/m", "")
    assert plotting.density_unit(lmc.Domain([0], [1], units=("rad/s",))) == "1/(rad/s)"


def test_maps_of_a_model_outline_its_target_set(case):
    """The outline drawn is the boundary of the union of the target boxes: its length is
    the boxes' perimeters less twice every edge two target boxes share."""
    system, model, policy = case
    grid = model.grid
    w = grid.widths
    mi = grid.multi_index(model.target)
    inside = {tuple(v) for v in mi}
    shared_x = sum((i + 1, j) in inside for i, j in inside)  # edges of length w[1]
    shared_y = sum((i, j + 1) in inside for i, j in inside)  # edges of length w[0]
    want = len(inside) * 2 * (w[0] + w[1]) - 2 * (shared_x * w[1] + shared_y * w[0])
    for ax in (plotting.plot_control_map(model, policy),
               plotting.plot_value_function(model, np.ones(model.n_boxes)),
               plotting.plot_lyapunov_measure(model, np.ones(model.n_boxes))):
        outline = [c for c in ax.collections if isinstance(c, LineCollection)]
        assert len(outline) == 1 and outline[0].get_label() == "target set"
        segs = outline[0].get_segments()
        length = sum(np.hypot(*(s[1] - s[0])) for s in segs)
        assert length == pytest.approx(want, rel=1e-12)
        for s in segs:  # every edge lies on the target's bounding box or inside it
            lo = grid.lower + mi.min(axis=0) * w
            hi = grid.lower + (mi.max(axis=0) + 1) * w
            assert np.all(s >= lo - 1e-12 * w) and np.all(s <= hi + 1e-12 * w)
        assert "target set" in _legend(ax) and not _unkeyed(ax)
        assert isinstance(_mesh(ax), QuadMesh)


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
    system = _linear_system()
    dom = system.domain
    model = lmc.discretize(system, boxes=(4, 4), samples_per_box=2, quiet=True)
    ax = plotting.plot_control_map(model, np.zeros(16, dtype=int))
    assert (ax.get_xlabel(), ax.get_ylabel(), _colorbar_label(ax)) == ("q [m]", "p [m/s]",
                                                                      "F [kN]")
    ax = plotting.plot_lyapunov_measure(model, np.ones(16))
    assert _colorbar_label(ax) == "Lyapunov measure μ [m·m/s] of each box (log scale)"
    ax = plotting.plot_lyapunov_measure(model, np.ones(16), density=True)
    assert _colorbar_label(ax) == "Lyapunov measure density [1/(m·m/s)]"
    ax = plotting.plot_trajectories(system.dt, np.zeros((3, 2)), None, 1, domain=dom)
    assert ax.get_ylabel() == "p [m/s]" and ax.get_xlabel() == "time [s]"
    # the system (or its model) is accepted for its domain: its names, never "x1"
    for given in (system, model, model.grid):
        ax = plotting.plot_trajectories(system.dt, np.zeros((3, 2)), None, 0, domain=given)
        assert ax.get_ylabel() == "q [m]"
    ax = plotting.plot_controls(system.dt, np.ones(2), ylabel=system.control_label(0),
                                limits=(-1, 1))
    assert ax.get_ylabel() == "F [kN]" and "control bounds -1, 1 kN" in _legend(ax)
    with pytest.raises(InputError, match="Domain"):
        plotting.plot_trajectories(0.5, np.zeros((3, 2)), None, 0, domain="q")


def test_every_axis_label_names_its_state(case, sim):
    """The axis labels of every state axis hold the system's own state name and unit."""
    system, model, policy = case
    names = [system.domain.label(k) for k in range(2)]
    assert names == ["x [rad]", "xdot [rad/s]"]  # the paper's (and the system's) names
    axes = [plotting.plot_box_field(model.grid, np.ones(model.n_boxes)),
            plotting.plot_lyapunov_measure(model, np.ones(model.n_boxes), density=True),
            plotting.plot_control_map(model, policy),
            plotting.plot_value_function(model, np.ones(model.n_boxes)),
            plotting.plot_attraction_map(sim, model),
            plotting.plot_phase_portrait(system, grid_density=5)]
    for ax in axes:
        assert (ax.get_xlabel(), ax.get_ylabel()) == tuple(names)
    for k in range(2):
        ax = plotting.plot_trajectories(0.1, None, np.zeros((3, 2)), k, domain=system)
        assert ax.get_ylabel().startswith(names[k])
        ax = plotting.plot_simulated_trajectories(sim, k, domain=system, dt=0.1)
        assert ax.get_ylabel().startswith(names[k])


def test_plot_value_function(case, tmp_path):
    _, model, _ = case
    V = np.random.default_rng(2).random(model.n_boxes) * 100
    ax = plotting.plot_value_function(model, V, title="V")
    _saved(ax, tmp_path / "V.png")
    # the pendulum's stage cost adds rad², (rad/s)² and N² with unit weights: a plain number
    assert _colorbar_label(ax) == "optimal cost V [–] (dimensionless)"
    keep = model.nontarget
    assert _mesh(ax).norm.vmax == pytest.approx(V[keep].max())
    ax = plotting.plot_value_function(model, V, unit="J", vmin=0.0, vmax=200.0)
    assert _colorbar_label(ax) == "optimal cost V [J]"
    assert (_mesh(ax).norm.vmin, _mesh(ax).norm.vmax) == (0.0, 200.0)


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


def test_attraction_map_pools_the_failures_on_a_fixed_scale(case, sim):
    _, model, _ = case
    S = sim.samples_per_box
    failed = 100 * (1 - sim.attracted_by_box.reshape(10, 10))
    assert failed.min() == 0 < failed.max()  # some boxes lose none, others some
    # single boxes: the per-box percentage not attracted, on the fixed 0-100 % scale; the
    # boxes that lose none are blank
    ax = plotting.plot_attraction_map(sim, model, block=None)
    Z = _mesh(ax).get_array().reshape(10, 10).T
    some = failed > 0
    np.testing.assert_allclose(np.ma.getdata(Z)[some], failed[some])
    np.testing.assert_array_equal(np.ma.getmaskarray(Z), ~some)
    assert (_mesh(ax).norm.vmin, _mesh(ax).norm.vmax) == (0.0, 100.0)
    assert _legend(ax) == ["final state of a state not attracted", "target set",
                           "all attracted"]
    assert _colorbar_label(ax) == "initial states not attracted [%] (square-root scale)"
    assert type(_mesh(ax).norm).__name__ == "PowerNorm" and _mesh(ax).norm.gamma == 0.5
    assert list(_mesh(ax).colorbar.get_ticks()) == [0, 1, 5, 10, 20, 40, 60, 80, 100]
    # 5 x 5 blocks: each region is the share of its 25 * S states not attracted
    ax = plotting.plot_attraction_map(sim, model, block=5)
    Z = np.ma.getdata(_mesh(ax).get_array()).reshape(2, 2).T
    lost = np.rint(S * (1 - sim.attracted_by_box)).reshape(10, 10)
    ref = 100 * np.array([[lost[:5, :5].sum(), lost[:5, 5:].sum()],
                          [lost[5:, :5].sum(), lost[5:, 5:].sum()]]) / (25 * S)
    np.testing.assert_allclose(Z, ref)
    assert "5 x 5 boxes" in ax.get_title()
    # the final states of the states not attracted are drawn, and only those
    dots = [c for c in ax.collections if isinstance(c, PathCollection)]
    assert len(dots) == 1
    np.testing.assert_array_equal(dots[0].get_offsets(), sim.final_states[~sim.attracted])
    # auto: S = 4 needs 4 x 4 boxes for 64 states; 5 divides 10 evenly
    ax = plotting.plot_attraction_map(sim, model)
    assert _mesh(ax).get_array().size == 4
    with pytest.raises(InputError):
        plotting.plot_attraction_map(sim, model, block=0)


def test_attraction_map_leaves_the_attracted_regions_blank_and_keys_them(case, sim):
    _, model, _ = case
    # every state of the left half attracted, one state lost in each box of the right half
    by_box = np.ones((10, 10))
    by_box[5:] = 1 - 1 / sim.samples_per_box
    done = dataclasses.replace(sim, attracted_by_box=by_box.ravel(),
                               attracted=np.ones(sim.n_states, dtype=bool))
    ax = plotting.plot_attraction_map(done, model, block=None)
    Z = _mesh(ax).get_array().reshape(10, 10).T
    assert np.all(np.ma.getmaskarray(Z)[:5]) and not np.any(np.ma.getmaskarray(Z)[5:])
    np.testing.assert_allclose(np.ma.getdata(Z)[5:], 100 / sim.samples_per_box)
    assert _legend(ax) == ["target set", "all attracted"]  # no dots: none recorded lost
    assert (_mesh(ax).norm.vmin, _mesh(ax).norm.vmax) == (0.0, 100.0)


def test_the_paper_cases_share_one_colour_scale_per_quantity(case):
    """The paper's figures of the three cases, drawn by its own code on a 10 x 10 model with
    a closed loop that fails differently in each case: one norm per quantity across them."""
    from lmcontrol.apps import paper

    _, model, _ = case
    sol = lmc.solve(model, 1.05)
    drawn: dict[str, list] = {}

    class Keep(paper._Figures):
        def write(self, stem, figure):
            drawn[stem] = figure.axes
            return [stem]

    keep = Keep(None, "png", 50)
    for c in paper.PAPER_CASES:
        system = paper._system(c)
        sim = simulate(system, model, sol.policy, samples_per_box=4, steps=15, seed=1)
        paper._case_figures(keep, c, system, model, sol, sim, 1.05)
    maps = [drawn[f"{c.case}_attraction_map"][0] for c in paper.PAPER_CASES]
    data = [np.ma.getdata(_mesh(ax).get_array()) for ax in maps]
    assert len({round(float(np.nanmax(d)), 6) for d in data}) > 1  # the data differ
    assert {(_mesh(ax).norm.vmin, _mesh(ax).norm.vmax) for ax in maps} == {(0.0, 100.0)}
    controls = [drawn[f"{c.case}_control_map"][0] for c in paper.PAPER_CASES]
    assert {(_mesh(ax).norm.vmin, _mesh(ax).norm.vmax) for ax in controls} == {(-80.0, 80.0)}
    # Case 1's Lyapunov measure is drawn as a density per unit area
    c1 = paper.PAPER_CASES[0].case
    assert _colorbar_label(drawn[f"{c1}_lyapunov_measure"][0]) == \
        "Lyapunov measure density [1/(rad·rad/s)]"
    # the angle is unwrapped, the equilibrium keyed; every line of every figure has a key
    angle = drawn[f"{c1}_trajectory_x"][0]
    for ln in angle.get_lines()[:2]:
        assert np.abs(np.diff(ln.get_ydata())).max() < np.pi
    assert "equilibrium x = 0 (mod 2π)" in _legend(angle)
    for stem, axes in drawn.items():
        assert not _unkeyed(axes[0]), stem


def test_plot_trajectories_in_seconds_with_the_angle_unwrapped(case, tmp_path):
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
    assert _legend(ax) == ["open loop", "closed loop"] and not _unkeyed(ax)
    # a wrapped angle (periodic in the domain) is unwrapped: one continuous line
    wrapped = np.array([[3.0, 0], [3.1, 0], [-3.1, 0], [-3.0, 0]])
    ax = plotting.plot_trajectories(0.1, None, wrapped, 0, domain=system.domain)
    y = ax.get_lines()[0].get_ydata()
    np.testing.assert_allclose(y, [3.0, 3.1, 2 * np.pi - 3.1, 2 * np.pi - 3.0])
    assert ax.get_ylabel() == "x [rad] (unwrapped)"
    with pytest.raises(InputError):
        plotting.plot_trajectories(0.1, None, None, 0)


def test_the_angle_line_never_jumps_by_more_than_pi(case):
    """The open loop from x = 2 swings through the bottom, where the stored angle wraps from
    +pi to -pi: the drawn line is the same angle modulo 2 pi, without the jumps."""
    system, _, _ = case
    tr = trajectory(system, np.array([2.0, 0.0]), steps=60, seed=1)
    assert np.abs(np.diff(tr[:, 0])).max() > np.pi  # the stored angle does wrap
    ax = plotting.plot_trajectories(system.dt, tr, None, 0, domain=system)
    line = [ln for ln in ax.get_lines() if ln.get_label() == "open loop"][0]
    y = np.asarray(line.get_ydata(), dtype=float)
    assert np.isfinite(y).all() and np.abs(np.diff(y)).max() < np.pi
    np.testing.assert_allclose(np.mod(y - tr[:, 0] + np.pi, 2 * np.pi) - np.pi, 0,
                               atol=1e-12 * np.pi)
    # given the system, its equilibrium angle is drawn dotted and keyed once, with its
    # copies 2 pi apart: the nearest copy to every point of the line (it swings about pi,
    # between the copies 0 and 2 pi)
    eq = [ln for ln in ax.get_lines() if ln.get_linestyle() == ":"]
    levels = np.array(sorted(float(ln.get_ydata()[0]) for ln in eq))
    assert levels.size >= 2 and np.all(np.abs(y[:, None] - levels).min(axis=1) <= np.pi)
    np.testing.assert_allclose(np.diff(levels), 2 * np.pi)
    assert _legend(ax) == ["open loop", "equilibrium x = 0 (mod 2π)"] and not _unkeyed(ax)
    # the stored closed-loop trajectories too, with the state's name and unit
    sims = dataclasses.replace(simulate(system, *case[1:], samples_per_box=1, steps=2),
                               trajectories=tr[None])
    ax = plotting.plot_simulated_trajectories(sims, 0, domain=system, dt=system.dt)
    assert np.abs(np.diff(ax.get_lines()[0].get_ydata())).max() < np.pi
    assert ax.get_ylabel() == "x [rad] (unwrapped)" and not _unkeyed(ax)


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
    # the staircase and the two bound lines are keyed (the bounds once, with their unit)
    assert _legend(ax) == ["closed loop", "control bounds -80, 80 N"] and not _unkeyed(ax)
    with pytest.raises(InputError):
        plotting.plot_controls(0.1, np.zeros((0, 1)))


def test_plot_phase_portrait(case, tmp_path):
    system, _, _ = case
    ax = plotting.plot_phase_portrait(system, grid_density=15)
    _saved(ax, tmp_path / "phase.png")
    # the speed shading has a labelled colour bar: speeds in domain widths per second
    stream = [c for c in ax.collections if isinstance(c, LineCollection)][0]
    assert stream.colorbar.ax.get_ylabel() == "speed of the flow, u = 0 [domain widths/s]"
    assert _legend(ax) == ["equilibrium (x = 0, xdot = 0)"] and not _unkeyed(ax)
    orbits = open_loop_trajectories(system, 3, 10)
    assert orbits.shape == (3, 11, 2)
    for k in range(3):  # orbit k is the open-loop trajectory with seed k from a seeded start
        np.testing.assert_array_equal(orbits[k], lmc.trajectory(system, orbits[k, 0], 10, seed=k))
    ax = plotting.plot_phase_portrait(system, grid_density=10, trajectories=orbits,
                                      orbit_label="open loop")
    _saved(ax, tmp_path / "phase_traj.png")
    assert ax.get_xlabel() == "x [rad]" and ax.get_ylabel() == "xdot [rad/s]"
    eq = [ln for ln in ax.get_lines() if ln.get_label().startswith("equilibrium")][0]
    assert (eq.get_xdata()[0], eq.get_ydata()[0]) == (0.0, 0.0)
    assert eq.get_marker() == "*"
    drawn = [ln for ln in ax.get_lines() if ln is not eq]
    assert len(drawn) == 3  # the given orbits, nothing simulated by the plot
    for ln, orbit in zip(drawn, orbits, strict=True):
        x = np.asarray(ln.get_xdata(), dtype=float)
        np.testing.assert_array_equal(x[~np.isnan(x)], orbit[:, 0])
    assert _legend(ax) == ["open loop", "equilibrium (x = 0, xdot = 0)"]
    one = plotting.plot_phase_portrait(system, grid_density=10, trajectories=orbits[0])
    assert len(one.get_lines()) == 2 and _legend(one)[0] == "orbit"
    with pytest.raises(InputError, match="open_loop_trajectories"):
        plotting.plot_phase_portrait(system, grid_density=10, trajectories=10)


def test_phase_portrait_speed_is_the_field_relative_to_the_domain():
    # a linear field f(x) = (x1, -x0) on [-1, 1] x [-4, 4]: speed |(x1 / 2, -x0 / 8)| per s
    dom = lmc.Domain([-1.0, -4.0], [1.0, 4.0], names=("q", "p"), units=("m", "m/s"))
    dt = 1e-3
    system = lmc.model.systems.base.ControlledSystem(
        step=lambda x, u, xi: x + dt * np.stack([x[:, 1], -x[:, 0]], 1), domain=dom,
        controls=np.array([0.0]), noise=lmc.model.systems.base.deterministic_noise(),
        cost=lambda x, u, xi: np.sum(x**2, axis=1), equilibrium=np.zeros(2), dt=dt)
    ax = plotting.plot_phase_portrait(system, grid_density=9)
    stream = [c for c in ax.collections if isinstance(c, LineCollection)][0]
    speed = np.asarray(stream.get_array())
    # the colour scale spans |(x1 / 2, -x0 / 8)| over the 9 x 9 grid: 0 at the centre, the
    # corners' hypot(4 / 2, 1 / 8) (the units m/s and m/s² never added)
    top = np.hypot(4 / 2, 1 / 8)
    assert stream.norm.vmin == pytest.approx(0.0, abs=1e-9 * top)
    assert stream.norm.vmax == pytest.approx(top, rel=1e-9)
    assert speed.min() >= 0 and speed.max() <= top * (1 + 1e-9)
    assert _legend(ax) == ["equilibrium (q = 0, p = 0)"]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("q [m]", "p [m/s]")


def test_box_field_rejects_wrong_length(case):
    _, model, _ = case
    with pytest.raises(InputError):
        plotting.plot_box_field(model.grid, np.zeros(7), "bad", "viridis")


def test_the_figure_digest_sees_colour_limits_and_keys(case, sim):
    """tests/figure_data.py (the identity golden's digests) changes when only a colour scale
    or only a legend entry changes, so the golden guards both."""
    from figure_data import axes_digest

    _, model, _ = case
    base = axes_digest(plotting.plot_attraction_map(sim, model))
    assert axes_digest(plotting.plot_attraction_map(sim, model)) == base
    assert axes_digest(plotting.plot_attraction_map(sim, model, vmax=50.0)) != base
    field = np.linspace(1e-3, 1, model.n_boxes)
    linear, log = (axes_digest(plotting.plot_box_field(model.grid, field, log=lg))
                   for lg in (False, True))
    assert linear != log  # the same data and limits, another colour scale
    ax = plotting.plot_controls(0.1, np.ones(3), ylabel="u [N]", limits=(-1, 1))
    other = plotting.plot_controls(0.1, np.ones(3), ylabel="u [N]", limits=(-1, 1),
                                   label="other")
    assert [d for d in axes_digest(ax) if not d.startswith("legend")] == \
        [d for d in axes_digest(other) if not d.startswith("legend")]
    assert axes_digest(ax) != axes_digest(other)
