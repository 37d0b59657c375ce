"""Figures of the paper's section 5: measure, control, cost, attraction, orbits, phase portrait.

Every function returns ``(fig, ax)`` and draws into ``ax`` when one is given (otherwise it makes
a new figure). Matplotlib is imported lazily, inside the functions, and no backend is forced:
set ``MPLBACKEND=Agg`` (or call ``matplotlib.use("Agg")``) for headless use. Without matplotlib
the functions raise :class:`~lmcontrol.errors.MissingExtraError` naming ``lmcontrol[plots]``.

Box fields are drawn on 2-d grids with ``pcolormesh`` over the box edges; the first state
dimension is the horizontal axis. Boxes shown blank are NaN (target boxes, undefined values).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import InputError, MissingExtraError
from .model.grid import BoxGrid
from .model.policy import full_policy
from .model.systems.base import ControlledSystem

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from .model.transfer import TransferModel
    from .simulate import SimulationResult

__all__ = [
    "plot_attraction_curve",
    "plot_attraction_map",
    "plot_box_field",
    "plot_control_map",
    "plot_lyapunov_measure",
    "plot_phase_portrait",
    "plot_trajectories",
    "plot_value_function",
]



def _pyplot() -> Any:
    try:
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover - exercised only without matplotlib
        raise MissingExtraError("matplotlib", "plots") from e
    return plt


def _figure_axes(ax: Axes | None) -> tuple[Figure, Axes]:
    plt = _pyplot()
    if ax is None:
        fig, ax = plt.subplots(figsize=(5.5, 4.5))
        return fig, ax
    return ax.figure, ax


# ====================================================================== box fields
def plot_box_field(
    grid: BoxGrid,
    values: np.ndarray | Sequence[float],
    title: str = "",
    cmap: str = "viridis",
    ax: Axes | None = None,
    log: bool = False,
    label: str | None = None,
    *,
    vmin: float | None = None,
    vmax: float | None = None,
    xlabel: str | None = None,
    ylabel: str | None = None,
) -> tuple[Figure, Axes]:
    """Draw one value per box of a 2-d :class:`~lmcontrol.BoxGrid`.

    Parameters
    ----------
    grid
        A 2-d box grid; box ``i`` has multi-index ``np.unravel_index(i, grid.shape)`` (C order).
    values
        ``(N,)`` values; NaN boxes are left blank.
    title
        Axes title.
    cmap
        Matplotlib colour map name.
    ax
        Axes to draw into (default: a new figure).
    log
        Logarithmic colour scale; nonpositive values are then left blank too.
    label
        Colour-bar label.
    vmin, vmax
        Colour limits (default: the finite data range).
    xlabel, ylabel
        Axis labels (default: the grid's coordinate names and units, ``"name [unit]"``).
    """
    if not isinstance(grid, BoxGrid):
        raise InputError("grid", type(grid).__name__, "Pass an lmcontrol BoxGrid.")
    if grid.dim != 2:
        raise InputError("grid", grid.shape, "Box fields are drawn for 2-d grids only.")
    vals = np.asarray(values, dtype=float).ravel()
    if vals.shape != (grid.n_boxes,):
        raise InputError("values", vals, f"Give one value per box: shape ({grid.n_boxes},).")
    from matplotlib.colors import LogNorm, Normalize

    fig, ax = _figure_axes(ax)
    Z = vals.reshape(grid.shape).T  # rows: second dimension, columns: first dimension
    if log:
        Z = np.where(Z > 0, Z, np.nan)
    Zm = np.ma.masked_invalid(Z)
    finite = Zm.compressed()
    lo = vmin if vmin is not None else (float(finite.min()) if finite.size else None)
    hi = vmax if vmax is not None else (float(finite.max()) if finite.size else None)
    if lo is not None and hi is not None and lo == hi:
        lo, hi = (lo / 2, hi * 2) if log else (lo - 0.5, hi + 0.5)
    norm = LogNorm(vmin=lo, vmax=hi) if log else Normalize(vmin=lo, vmax=hi)
    xe = np.linspace(grid.lower[0], grid.upper[0], grid.shape[0] + 1)
    ye = np.linspace(grid.lower[1], grid.upper[1], grid.shape[1] + 1)
    mesh = ax.pcolormesh(xe, ye, Zm, cmap=cmap, norm=norm, shading="flat")
    cbar = fig.colorbar(mesh, ax=ax)
    if label:
        cbar.set_label(label)
    ax.set_xlabel(grid.domain.label(0) if xlabel is None else xlabel)
    ax.set_ylabel(grid.domain.label(1) if ylabel is None else ylabel)
    ax.set_xlim(grid.lower[0], grid.upper[0])
    ax.set_ylim(grid.lower[1], grid.upper[1])
    if title:
        ax.set_title(title)
    return fig, ax


def _model_field(model: TransferModel, values: Any, name: str) -> tuple[BoxGrid, np.ndarray]:
    """Values on all N boxes (or on the non-target boxes), with the target set to NaN."""
    grid = getattr(model, "grid", None)
    if grid is None:
        raise InputError("model", "model without a grid",
                         "Plots need the box grid; build the model with lmcontrol.discretize.")
    vals = np.asarray(values, dtype=float).ravel()
    N = model.n_boxes
    keep = model.nontarget
    if vals.shape == (keep.size,) and keep.size != N:
        full = np.full(N, np.nan)
        full[keep] = vals
        vals = full
    elif vals.shape == (N,):
        vals = vals.copy()
    else:
        raise InputError(name, vals, f"Give one value per box ({N},) or per non-target box "
                                     f"({keep.size},).")
    vals[model.target] = np.nan
    return grid, vals


def plot_lyapunov_measure(model: TransferModel, mu: np.ndarray, ax: Axes | None = None,
                          title: str = "Lyapunov measure") -> tuple[Figure, Axes]:
    """The Lyapunov measure per box, on a log colour scale (it spans decades).

    ``mu`` is given on all N boxes (or on the non-target boxes); target boxes and boxes with
    zero measure are blank.
    """
    grid, vals = _model_field(model, mu, "mu")
    return plot_box_field(grid, vals, title, "viridis", ax=ax, log=True,
                          label="Lyapunov measure (log scale)")


def plot_control_map(model: TransferModel, policy: np.ndarray, ax: Axes | None = None,
                     title: str = "Optimal control") -> tuple[Figure, Axes]:
    """The control value ``model.controls[policy, 0]`` per box; target and ``-1`` boxes blank."""
    pol = full_policy(model, policy, allow_unset=True)
    u = np.where(pol >= 0, model.controls[np.clip(pol, 0, None), 0], np.nan)
    grid, vals = _model_field(model, u, "policy")
    span = float(np.nanmax(np.abs(model.controls[:, 0]))) or 1.0
    return plot_box_field(grid, vals, title, "coolwarm", ax=ax, label=_control_label(model),
                          vmin=-span, vmax=span)


def _control_label(model: TransferModel) -> str:
    names = model.params.get("control_names") or ["u"]
    units = model.params.get("control_units") or [""]
    return f"{names[0]} [{units[0]}]" if units and units[0] else str(names[0])


def plot_value_function(model: TransferModel, V: np.ndarray, ax: Axes | None = None,
                        title: str = "Optimal cost", log: bool = False) -> tuple[Figure, Axes]:
    """The optimal cost (value function) per box; target boxes blank."""
    grid, vals = _model_field(model, V, "V")
    return plot_box_field(grid, vals, title, "magma", ax=ax, log=log, label="optimal cost V")


def plot_attraction_map(sim_result: SimulationResult, model: TransferModel,
                        ax: Axes | None = None,
                        title: str = "Fraction attracted, by initial box") -> tuple[Figure, Axes]:
    """The fraction of each box's initial states attracted at the end of a simulation."""
    grid = getattr(model, "grid", None)
    by_box = np.asarray(sim_result.attracted_by_box, dtype=float)
    if grid is None or by_box.shape != (grid.n_boxes,):
        raise InputError("model", getattr(model, "n_boxes", None),
                         "Pass the model (with its grid) the simulation ran on.")
    return plot_box_field(grid, by_box, title, "viridis", ax=ax, label="fraction attracted",
                          vmin=0.0, vmax=1.0)


# ====================================================================== curves
def plot_attraction_curve(sim_result: SimulationResult, ax: Axes | None = None,
                          paper_value: float | None = None,
                          label: str = "simulation") -> tuple[Figure, Axes]:
    """Percentage of initial states in the target neighbourhood against the time step.

    ``paper_value`` (a percentage) adds a dashed horizontal line for the paper's figure.
    """
    fig, ax = _figure_axes(ax)
    pct = 100.0 * np.asarray(sim_result.attracted_over_time, dtype=float)
    ax.plot(np.arange(pct.size), pct, lw=2, label=label)
    if paper_value is not None:
        ax.axhline(float(paper_value), color="k", ls="--", lw=1,
                   label=f"paper: {float(paper_value):g}%")
    ax.set_xlabel("time step")
    ax.set_ylabel("initial conditions attracted [%]")
    ax.set_ylim(0, 105)
    ax.set_xlim(0, max(pct.size - 1, 1))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right")
    return fig, ax


def plot_trajectories(
    t: float | np.ndarray,
    open_loop: np.ndarray | None,
    closed_loop: np.ndarray | None,
    component: int = 0,
    ax: Axes | None = None,
    period: float | None = None,
    ylabel: str | None = None,
) -> tuple[Figure, Axes]:
    """Sample trajectories, open versus closed loop, of one state component.

    Parameters
    ----------
    t
        The time axis: an array of times (one per row), or a scalar sampling period ``dt``
        (times ``dt * k``).
    open_loop, closed_loop
        ``(steps + 1, q)`` trajectories (from :func:`lmcontrol.simulate.trajectory`); either
        may be None, not both.
    component
        State index: 0 for the angle x, 1 for the velocity xdot.
    ax
        Axes to draw into.
    period
        Period of a wrapped component (``2 * pi`` for the angle): the line is broken where the
        component jumps by more than half a period, instead of drawing the wrap as a vertical
        stroke. Default: no breaks.
    ylabel
        Label of the vertical axis (default ``x{component}``; pass ``system.domain.label(k)``).
    """
    trajs = {"open loop": open_loop, "closed loop": closed_loop}
    trajs = {k: np.asarray(v, dtype=float) for k, v in trajs.items() if v is not None}
    if not trajs:
        raise InputError("open_loop/closed_loop", None, "Give at least one trajectory.")
    for name, tr in trajs.items():
        if tr.ndim != 2 or not (0 <= component < tr.shape[1]):
            raise InputError(name.replace(" ", "_"), tr,
                             f"Give a (steps + 1, q) trajectory with q > component={component}.")
    fig, ax = _figure_axes(ax)
    styles = {"open loop": dict(color="tab:red", ls="--"), "closed loop": dict(color="tab:blue")}
    for name, tr in trajs.items():
        if np.ndim(t) == 0:
            time = float(t) * np.arange(tr.shape[0])
        else:
            time = np.asarray(t, dtype=float)
            if time.shape != (tr.shape[0],):
                raise InputError("t", time, f"Give {tr.shape[0]} times or a scalar dt.")
        y = tr[:, component]
        if period is not None:
            jumps = np.nonzero(np.abs(np.diff(y)) > 0.5 * float(period))[0] + 1
            time, y = np.insert(time, jumps, np.nan), np.insert(y, jumps, np.nan)
        ax.plot(time, y, lw=1.8, label=name, **styles[name])
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"x{component}" if ylabel is None else ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend()
    return fig, ax


def plot_phase_portrait(
    system: ControlledSystem,
    grid_density: int = 25,
    ax: Axes | None = None,
    steps: int = 0,
    n_trajectories: int = 8,
    seed: int = 0,
) -> tuple[Figure, Axes]:
    """Phase portrait of the uncontrolled (u = 0) system at its nominal noise.

    The vector field is approximated on a ``grid_density x grid_density`` grid by
    ``(step(x, 0, nominal) - x) / dt`` (``dt = system.params["dt"]``, else 1), with the
    difference of periodic coordinates wrapped, and drawn with ``streamplot``. With ``steps > 0``
    it also overlays ``n_trajectories`` open-loop orbits of ``steps`` steps from seeded random
    initial states. The equilibrium is marked.
    """
    if not isinstance(system, ControlledSystem):
        raise InputError("system", type(system).__name__, "Pass an lmcontrol ControlledSystem.")
    if system.state_dim != 2:
        raise InputError("system", system.state_dim, "Phase portraits need a 2-d state.")
    if int(grid_density) != grid_density or grid_density < 2:
        raise InputError("grid_density", grid_density, "Give an integer >= 2.")
    dom = system.domain
    dt = float(system.dt) if system.dt is not None else 1.0
    gx = np.linspace(dom.lower[0], dom.upper[0], int(grid_density))
    gy = np.linspace(dom.lower[1], dom.upper[1], int(grid_density))
    XX, YY = np.meshgrid(gx, gy)  # (ny, nx)
    pts = np.stack([XX.ravel(), YY.ravel()], axis=1)
    n = pts.shape[0]
    u = np.zeros((n, system.control_dim))
    xi = np.repeat(np.asarray(system.nominal_noise, dtype=float).reshape(1, -1), n, axis=0)
    diff = np.asarray(system.step(pts, u, xi), dtype=float) - pts
    span = dom.upper - dom.lower
    per = dom.periodic
    diff[:, per] = np.mod(diff[:, per] + 0.5 * span[per], span[per]) - 0.5 * span[per]
    vel = diff / dt
    U, W = vel[:, 0].reshape(XX.shape), vel[:, 1].reshape(XX.shape)
    fig, ax = _figure_axes(ax)
    speed = np.hypot(U, W)
    ax.streamplot(gx, gy, U, W, color=speed, cmap="Greys", density=1.2, linewidth=0.8,
                  arrowsize=0.8)
    if steps and steps > 0 and n_trajectories > 0:
        from .simulate import trajectory

        rng = np.random.default_rng(seed)
        starts = dom.lower + rng.random((int(n_trajectories), 2)) * span
        for k, x0 in enumerate(starts):
            tr = trajectory(system, x0, int(steps), seed=seed + k)
            # break the line where a periodic coordinate wraps
            jump = np.any(np.abs(np.diff(tr, axis=0)) > 0.5 * span, axis=1)
            tr_plot = tr.copy()
            if jump.any():
                tr_plot = np.insert(tr_plot, np.nonzero(jump)[0] + 1, np.nan, axis=0)
            ax.plot(tr_plot[:, 0], tr_plot[:, 1], lw=1.2)
    eq = system.equilibrium
    ax.plot([eq[0]], [eq[1]], "r*", ms=10, label="equilibrium")
    ax.set_xlim(dom.lower[0], dom.upper[0])
    ax.set_ylim(dom.lower[1], dom.upper[1])
    ax.set_xlabel(dom.label(0))
    ax.set_ylabel(dom.label(1))
    ax.set_title(f"Phase portrait, u = 0 ({system.name})")
    return fig, ax
