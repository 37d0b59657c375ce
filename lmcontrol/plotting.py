"""Figures of the paper's section 5: measure, control, cost, attraction, orbits, u(t), phases.

Every function follows matplotlib's convention: it draws into ``ax`` when one is given (a new
figure otherwise) and returns that :class:`~matplotlib.axes.Axes` (``ax.figure`` is its figure).
Axis and colour-bar labels come from the data's own names and units, never from a particular
system: state coordinates from the grid's :class:`~lmcontrol.Domain` (``Domain.label(k)``, e.g.
``"x [rad]"``), controls from the model's ``control_names``/``control_units`` (or the system's
:meth:`~lmcontrol.model.systems.base.ControlledSystem.control_label`), time in seconds from the
sampling period ``dt`` (in time steps when a map has none).

Matplotlib (a core dependency) is imported inside the functions and no backend is forced: set
``MPLBACKEND=Agg`` (or call ``matplotlib.use("Agg")``) for headless use.

Box fields are drawn on 2-d grids with ``pcolormesh`` over the box edges; the first state
dimension is the horizontal axis. Boxes shown blank are NaN (target boxes, undefined values).
A field on a grid of more dimensions is drawn as a projection onto two of them
(:func:`project`, :func:`plot_projection`; the model's maps take ``dims=``): the values of the
boxes that share a cell of the two dimensions are aggregated over the others (mean, sum,
min or max, NaN boxes left out).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, TypedDict

import numpy as np

from .errors import InputError, MissingExtraError
from .model.grid import BoxGrid, Domain
from .model.policy import full_policy
from .model.systems.base import ControlledSystem
from .solution import Solution, check_same_model

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes

    from .model.transfer import TransferModel
    from .simulate import SimulationResult

__all__ = [
    "plot_attraction_curve",
    "plot_attraction_map",
    "plot_box_field",
    "plot_control_map",
    "plot_controls",
    "plot_lyapunov_measure",
    "plot_phase_portrait",
    "plot_projection",
    "plot_simulated_trajectories",
    "plot_trajectories",
    "plot_value_function",
    "control_label",
    "measure_unit",
    "project",
    "PROJECTIONS",
]

#: Aggregations of :func:`project` over the dimensions not shown.
PROJECTIONS = ("mean", "sum", "min", "max")


def _pyplot() -> Any:
    try:
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover - exercised only in a broken install
        raise MissingExtraError("matplotlib") from e
    return plt


def _axes(ax: Axes | None) -> Axes:
    if ax is None:
        _, ax = _pyplot().subplots(figsize=(5.5, 4.5))
    return ax


def _label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


def measure_unit(domain: Domain) -> str:
    """The unit of a measure (volume) on ``domain``: the product of its coordinates' units.

    ``"rad·rad/s"`` for the pendulum's (rad, rad/s); ``""`` when every coordinate is
    dimensionless.
    """
    return "·".join(u for u in domain.units if u)


def control_label(model: TransferModel, k: int = 0) -> str:
    """Label of control coordinate k, ``"name [unit]"``, from the model's build parameters.

    :func:`lmcontrol.discretize` records the system's ``control_names`` and ``control_units``
    in ``model.params``; a model without them gets ``"u"`` (``"u{k}"`` for several controls).
    """
    names = list(model.params.get("control_names") or [])
    units = list(model.params.get("control_units") or [])
    d = int(model.controls.shape[1])
    name = names[k] if k < len(names) else ("u" if d == 1 else f"u{k}")
    unit = units[k] if k < len(units) else ""
    return _label(str(name), str(unit))


def _dt(value: Any) -> float | None:
    if value is None:
        return None
    try:
        dt = float(value)
    except (TypeError, ValueError):
        raise InputError("dt", value, "Give the sampling period in seconds (a positive "
                         "number) or None for time steps.") from None
    if not (np.isfinite(dt) and dt > 0):
        raise InputError("dt", value, "Give the sampling period in seconds (a positive "
                         "number) or None for time steps.")
    return dt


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
) -> Axes:
    """Draw one value per box of a 2-d :class:`~lmcontrol.BoxGrid`; return the Axes.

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
        Colour-bar label (with its unit, ``"name [unit]"``).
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
    xe = np.linspace(grid.lower[0], grid.upper[0], grid.shape[0] + 1)
    ye = np.linspace(grid.lower[1], grid.upper[1], grid.shape[1] + 1)
    return _draw_field(grid.domain, xe, ye, vals.reshape(grid.shape), title, cmap, ax, log,
                       label, vmin, vmax, xlabel, ylabel)


def _draw_field(domain: Domain, xe: np.ndarray, ye: np.ndarray, Z: np.ndarray, title: str,
                cmap: str, ax: Axes | None, log: bool, label: str | None, vmin: float | None,
                vmax: float | None, xlabel: str | None, ylabel: str | None) -> Axes:
    """``Z[i, j]`` on the cell ``[xe[i], xe[i+1]] x [ye[j], ye[j+1]]``, with a colour bar."""
    from matplotlib.colors import LogNorm, Normalize

    ax = _axes(ax)
    Z = Z.T  # rows: second dimension, columns: first dimension
    if log:
        Z = np.where(Z > 0, Z, np.nan)
    Zm = np.ma.masked_invalid(Z)
    finite = Zm.compressed()
    lo = vmin if vmin is not None else (float(finite.min()) if finite.size else None)
    hi = vmax if vmax is not None else (float(finite.max()) if finite.size else None)
    if lo is not None and hi is not None and lo == hi:
        lo, hi = (lo / 2, hi * 2) if log else (lo - 0.5, hi + 0.5)
    norm = LogNorm(vmin=lo, vmax=hi) if log else Normalize(vmin=lo, vmax=hi)
    mesh = ax.pcolormesh(xe, ye, Zm, cmap=cmap, norm=norm, shading="flat")
    cbar = ax.figure.colorbar(mesh, ax=ax)
    if label:
        cbar.set_label(label)
    ax.set_xlabel(domain.label(0) if xlabel is None else xlabel)
    ax.set_ylabel(domain.label(1) if ylabel is None else ylabel)
    ax.set_xlim(xe[0], xe[-1])
    ax.set_ylim(ye[0], ye[-1])
    if title:
        ax.set_title(title)
    return ax


def _of_solution(model: TransferModel, values: Any, name: str) -> Any:
    """``values``, or the solution's field ``name`` (``"V"``, ``"mu"``, ``"policy"``) when
    ``values`` is a :class:`~lmcontrol.Solution` of ``model`` (one of another model is
    refused: :func:`lmcontrol.solution.check_same_model`)."""
    if not isinstance(values, Solution):
        return values
    check_same_model(model, values, name)
    field = getattr(values, name)
    if field is None:
        raise InputError(name, f"a Solution with status {values.status} and no {name}",
                         "Plot a solution that has one (status optimal or optimal_inaccurate).")
    return field


def _model_field(model: TransferModel, values: Any, name: str) -> tuple[BoxGrid, np.ndarray]:
    """Values on all N boxes (or on the non-target boxes), with the target set to NaN."""
    values = _of_solution(model, values, name)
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
                          title: str = "Lyapunov measure", *,
                          dims: Sequence[int] | None = None, how: str = "sum") -> Axes:
    """The Lyapunov measure per box, on a log colour scale (it spans decades).

    ``mu`` is given on all N boxes (or on the non-target boxes), or as a
    :class:`~lmcontrol.Solution` of ``model`` (its ``mu``; a solution of another model is
    refused); target boxes and boxes with zero measure are blank. mu solves
    ``gamma P_u' mu - mu = -m`` with ``m`` the boxes' volumes, so it is a measure on the state
    space: its unit is the product of the grid's coordinate units (:func:`measure_unit`). On a
    grid of more than two dimensions the measure is projected onto ``dims`` (default the first
    two); ``how="sum"`` (default) gives the marginal measure of each cell of those two
    dimensions.
    """
    grid, vals = _model_field(model, mu, "mu")
    unit = measure_unit(grid.domain)
    label = _label("Lyapunov measure μ", unit) + " (log scale)"
    if grid.dim != 2 or dims is not None:
        return plot_projection(grid, vals, dims, how, ax=ax, title=title, cmap="viridis",
                               log=True, label=label)
    return plot_box_field(grid, vals, title, "viridis", ax=ax, log=True, label=label)


def plot_control_map(model: TransferModel, policy: np.ndarray, ax: Axes | None = None,
                     title: str = "Optimal control", *, dims: Sequence[int] | None = None,
                     how: str = "mean") -> Axes:
    """The control value ``model.controls[policy, 0]`` per box; target and ``-1`` boxes blank.

    ``policy`` is an ``(N,)`` (or ``(n,)``) policy array or a :class:`~lmcontrol.Solution` of
    ``model`` (a solution of another model is refused).

    The colour scale is symmetric about 0 over the whole control set, so equal colours mean
    equal controls across figures of the same model. On a grid of more than two dimensions
    the map is projected onto ``dims`` (default the first two): ``how="mean"`` (default)
    shows the mean control over the boxes of each cell.
    """
    pol = full_policy(model, _of_solution(model, policy, "policy"), allow_unset=True)
    u = np.where(pol >= 0, model.controls[np.clip(pol, 0, None), 0], np.nan)
    grid, vals = _model_field(model, u, "policy")
    span = float(np.nanmax(np.abs(model.controls[:, 0]))) or 1.0
    if grid.dim != 2 or dims is not None:
        return plot_projection(grid, vals, dims, how, ax=ax, title=title, cmap="coolwarm",
                               label=control_label(model), vmin=-span, vmax=span)
    return plot_box_field(grid, vals, title, "coolwarm", ax=ax, label=control_label(model),
                          vmin=-span, vmax=span)


def plot_value_function(model: TransferModel, V: np.ndarray, ax: Axes | None = None,
                        title: str = "Optimal cost", log: bool = False, *,
                        dims: Sequence[int] | None = None, how: str = "mean") -> Axes:
    """The optimal cost (value function) V per box; target boxes blank.

    ``V`` is an ``(N,)`` (or ``(n,)``) array or a :class:`~lmcontrol.Solution` of ``model``
    (its ``V``; a solution of another model is refused).

    V is a sum of stage costs ``G``, so it carries the stage cost's unit: the colour bar says
    so (the stage cost of a model is a plain number). On a grid of more than two dimensions
    it is projected onto ``dims`` (``how="mean"`` by default).
    """
    grid, vals = _model_field(model, V, "V")
    label = "optimal cost V [stage-cost units]"
    if grid.dim != 2 or dims is not None:
        return plot_projection(grid, vals, dims, how, ax=ax, title=title, cmap="magma",
                               log=log, label=label)
    return plot_box_field(grid, vals, title, "magma", ax=ax, log=log, label=label)


# ====================================================================== projections
def _dims(grid: BoxGrid, dims: Sequence[int] | None) -> tuple[int, int]:
    if dims is None:
        return (0, 1)
    try:
        pair = tuple(int(k) for k in dims)
        ok = len(pair) == 2 and all(int(k) == k for k in dims)
    except (TypeError, ValueError):
        pair, ok = (), False
    if not ok or pair[0] == pair[1] or not all(0 <= k < grid.dim for k in pair):
        names = ", ".join(f"{k}: {n}" for k, n in enumerate(grid.names))
        raise InputError("dims", dims, f"Give two different state dimensions (horizontal, "
                         f"vertical) among {names}.")
    return pair[0], pair[1]


def project(grid: BoxGrid, values: np.ndarray | Sequence[float],
            dims: Sequence[int] | None = (0, 1), how: str = "mean"
            ) -> tuple[BoxGrid, np.ndarray]:
    """A box field of any dimension aggregated onto two of its dimensions.

    Parameters
    ----------
    grid
        The :class:`~lmcontrol.BoxGrid` of the field (q >= 2 dimensions).
    values
        ``(N,)`` one value per box (C order of the multi-index); NaN boxes are left out.
    dims
        ``(i, j)``: the dimensions kept, in this order (i becomes the horizontal axis).
    how
        ``"mean"``, ``"sum"``, ``"min"`` or ``"max"`` over the boxes that share a cell of
        ``(i, j)`` (:data:`PROJECTIONS`); a cell whose boxes are all NaN is NaN. ``"sum"`` of a
        measure is its marginal.

    Returns
    -------
    tuple
        ``(grid2, values2)``: the 2-d :class:`~lmcontrol.BoxGrid` of dimensions i and j (their
        bounds, box counts, periodicity, names and units) and its ``(n_i * n_j,)`` values.
    """
    if not isinstance(grid, BoxGrid):
        raise InputError("grid", type(grid).__name__, "Pass an lmcontrol BoxGrid.")
    if grid.dim < 2:
        raise InputError("grid", grid.shape, "A projection needs at least two dimensions.")
    if how not in PROJECTIONS:
        raise InputError("how", how, f"Use one of {PROJECTIONS}.")
    i, j = _dims(grid, dims)
    vals = np.asarray(values, dtype=float).ravel()
    if vals.shape != (grid.n_boxes,):
        raise InputError("values", vals, f"Give one value per box: shape ({grid.n_boxes},).")
    field = vals.reshape(grid.shape)
    others = tuple(k for k in range(grid.dim) if k not in (i, j))
    present = ~np.isnan(field)
    count = present.sum(axis=others) if others else present.astype(int)
    filled = np.where(present, field, 0.0)
    if how in ("mean", "sum"):
        out = filled.sum(axis=others) if others else filled
        if how == "mean":
            out = out / np.maximum(count, 1)
    else:
        big = np.inf if how == "min" else -np.inf
        pad = np.where(present, field, big)
        out = (pad.min(axis=others) if how == "min" else pad.max(axis=others)) if others \
            else pad
    out = np.where(count > 0, out, np.nan)
    if i > j:  # the reduction keeps ascending order; put i first
        out = out.T
    sub = BoxGrid(grid.lower[[i, j]], grid.upper[[i, j]], (grid.shape[i], grid.shape[j]),
                  grid.periodic[[i, j]], (grid.names[i], grid.names[j]),
                  (grid.units[i], grid.units[j]))
    return sub, np.ascontiguousarray(out).ravel()


def plot_projection(
    grid: BoxGrid,
    values: np.ndarray | Sequence[float],
    dims: Sequence[int] | None = (0, 1),
    how: str = "mean",
    *,
    ax: Axes | None = None,
    title: str = "",
    cmap: str = "viridis",
    log: bool = False,
    label: str | None = None,
    vmin: float | None = None,
    vmax: float | None = None,
) -> Axes:
    """Draw a box field of any dimension projected onto two of its dimensions; return the Axes.

    The values are aggregated by :func:`project` (``how`` over the other dimensions, NaN boxes
    left out); the axes are labelled with the two dimensions' names and units, and the title
    says what was aggregated (``"(mean over xdot, thetadot)"``).

    Parameters
    ----------
    grid, values, dims, how
        As for :func:`project`.
    ax, title, cmap, log, label, vmin, vmax
        As for :func:`plot_box_field`.
    """
    sub, vals = project(grid, values, dims, how)
    i, j = _dims(grid, dims)
    others = [grid.names[k] for k in range(grid.dim) if k not in (i, j)]
    if others:
        note = f"({how} over {', '.join(others)})"
        title = f"{title}\n{note}" if title else note
    return plot_box_field(sub, vals, title, cmap, ax=ax, log=log, label=label, vmin=vmin,
                          vmax=vmax)


def plot_attraction_map(sim_result: SimulationResult, model: TransferModel,
                        ax: Axes | None = None, title: str = "Initial states attracted",
                        block: int | Sequence[int] | str | None = "auto") -> Axes:
    """Where the initial states that are *not* attracted start: percent attracted per region.

    With a handful of initial states per box (8 in the paper) a single box's fraction is mostly
    sampling noise (one state more or less is 12.5 points), which hides the structure. The map
    therefore pools the boxes into ``block`` x ``block`` regions (``"auto"``: the smallest
    square block holding at least 64 initial states, enlarged up to twice that side to divide
    the grid evenly; ``None`` or 1: single boxes) and draws the
    percentage of each region's initial states attracted, on a colour scale from the smallest
    region's value to 100 % (a map where every state is attracted is one colour at 100 %).
    """
    grid = getattr(model, "grid", None)
    by_box = np.asarray(sim_result.attracted_by_box, dtype=float)
    if grid is None or by_box.shape != (grid.n_boxes,):
        raise InputError("model", getattr(model, "n_boxes", None),
                         "Pass the model (with its grid) the simulation ran on.")
    if grid.dim != 2:
        raise InputError("model", grid.shape, "Attraction maps are drawn for 2-d grids only.")
    S = int(sim_result.samples_per_box)
    if isinstance(block, str):
        if block != "auto":
            raise InputError("block", block, "Use 'auto', None or a positive integer (boxes "
                             "per region side), or one per dimension.")
        b = 1
        while b * b * S < 64 and b < min(grid.shape):
            b += 1
        # prefer a block size that divides both box counts (no ragged last region)
        even = [c for c in range(b, 2 * b + 1) if all(s % c == 0 for s in grid.shape)]
        blocks = (even[0], even[0]) if even else (b, b)
    elif block is None:
        blocks = (1, 1)
    else:
        raw = np.broadcast_to(np.asarray(block), (2,))
        if not all(int(v) == v and v >= 1 for v in raw):
            raise InputError("block", block, "Give a positive integer number of boxes per "
                             "region side (or one per dimension).")
        blocks = (int(raw[0]), int(raw[1]))
    # pool: region (i // b0, j // b1) holds box (i, j); every box has S initial states
    shape = grid.shape
    nx, ny = -(-shape[0] // blocks[0]), -(-shape[1] // blocks[1])
    mi = grid.multi_index(np.arange(grid.n_boxes))
    region = (mi[:, 0] // blocks[0]) * ny + mi[:, 1] // blocks[1]
    pooled = (np.bincount(region, by_box, nx * ny)
              / np.bincount(region, minlength=nx * ny)).reshape(nx, ny)
    w = grid.widths
    xe = np.minimum(grid.lower[0] + np.arange(nx + 1) * blocks[0] * w[0], grid.upper[0])
    ye = np.minimum(grid.lower[1] + np.arange(ny + 1) * blocks[1] * w[1], grid.upper[1])
    pct = 100.0 * pooled
    lo = float(np.floor(np.nanmin(pct) / 5.0) * 5.0)
    if blocks != (1, 1):
        title = (f"{title}\n(pooled over {blocks[0]} x {blocks[1]} boxes, "
                 f"{blocks[0] * blocks[1] * S} initial states each)")
    return _draw_field(grid.domain, xe, ye, pct, title, "viridis", ax, False,
                       "initial states attracted [%]", min(lo, 99.0), 100.0, None, None)


# ====================================================================== curves
def plot_attraction_curve(sim_result: SimulationResult, ax: Axes | None = None,
                          reference: float | None = None, label: str = "simulation", *,
                          dt: float | None = None, reference_label: str = "paper",
                          title: str = "") -> Axes:
    """Percentage of initial states in the target neighbourhood against time.

    Parameters
    ----------
    sim_result
        A :class:`~lmcontrol.SimulationResult`.
    ax
        Axes to draw into.
    reference
        A reference *fraction* in [0, 1] (as :attr:`SimulationResult.attracted_fraction`, e.g.
        the paper's 0.66), drawn as a dashed line at that percentage (66 %).
    label
        Legend label of the simulated curve.
    dt
        Sampling period in seconds: the time axis is then ``dt * k`` in seconds; None gives
        time steps.
    reference_label
        Legend label of the reference line.
    title
        Axes title.
    """
    if reference is not None:
        try:
            ref = float(reference)
        except (TypeError, ValueError):
            ref = float("nan")
        if not 0.0 <= ref <= 1.0:
            raise InputError("reference", reference, "Give the reference as a fraction in "
                             "[0, 1] (0.66 for 66 %), like attracted_fraction.")
    step = _dt(dt)
    ax = _axes(ax)
    pct = 100.0 * np.asarray(sim_result.attracted_over_time, dtype=float)
    k = np.arange(pct.size, dtype=float)
    time = k if step is None else step * k
    ax.plot(time, pct, lw=2, label=label)
    if reference is not None:
        ax.axhline(100.0 * ref, color="k", ls="--", lw=1,
                   label=f"{reference_label}: {100.0 * ref:g} %")
    ax.set_xlabel("time step" if step is None else "time [s]")
    ax.set_ylabel("initial states attracted [%]")
    ax.set_ylim(0, 105)
    ax.set_xlim(0, max(float(time[-1]), step or 1.0))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right")
    if title:
        ax.set_title(title)
    return ax


class _LineStyle(TypedDict, total=False):
    """Line2D keywords of a trajectory's line."""

    color: str
    ls: str


def _time_axis(t: float | np.ndarray | None, n: int, what: str) -> np.ndarray:
    """Times of n rows: ``dt * k`` for a scalar ``dt``, ``k`` (time steps) for None."""
    if t is None:
        return np.arange(n, dtype=float)
    if np.ndim(t) == 0:
        dt = _dt(t)
        assert dt is not None  # t is not None here
        return dt * np.arange(n)
    time = np.asarray(t, dtype=float)
    if time.shape != (n,):
        raise InputError("t", time, f"Give {n} times (one per row of {what}) or a scalar dt.")
    return time


def _finish_time_axes(ax: Axes, t: Any, ylabel: str, title: str) -> Axes:
    """Time axis in seconds (time steps without a ``dt``), grid, legend and title."""
    ax.set_xlabel("time step" if t is None else "time [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend()
    if title:
        ax.set_title(title)
    return ax


def plot_trajectories(
    t: float | np.ndarray,
    open_loop: np.ndarray | None,
    closed_loop: np.ndarray | None,
    component: int = 0,
    ax: Axes | None = None,
    period: float | None = None,
    ylabel: str | None = None,
    *,
    domain: Domain | None = None,
    title: str = "",
) -> Axes:
    """Sample trajectories, open versus closed loop, of one state component; time in seconds.

    Parameters
    ----------
    t
        The time axis in seconds: an array of times (one per row), or a scalar sampling period
        ``dt`` (times ``dt * k``); None for a map without a time scale (time steps).
    open_loop, closed_loop
        ``(steps + 1, q)`` trajectories (from :func:`lmcontrol.simulate.trajectory`); either
        may be None, not both.
    component
        State index k.
    ax
        Axes to draw into.
    period
        Period of a wrapped component: the line is broken where the component jumps by more
        than half a period, instead of drawing the wrap as a vertical stroke. Default: the
        domain's span when ``domain`` marks the component periodic, else no breaks.
    ylabel
        Label of the vertical axis (default ``domain.label(component)``, else ``x{component}``).
    domain
        The state :class:`~lmcontrol.Domain` (``system.domain``): names, units and periodicity.
    title
        Axes title.
    """
    given = {"open loop": open_loop, "closed loop": closed_loop}
    trajs = {k: np.asarray(v, dtype=float) for k, v in given.items() if v is not None}
    if not trajs:
        raise InputError("open_loop/closed_loop", None, "Give at least one trajectory.")
    for name, tr in trajs.items():
        if tr.ndim != 2 or not (0 <= component < tr.shape[1]):
            raise InputError(name.replace(" ", "_"), tr,
                             f"Give a (steps + 1, q) trajectory with q > component={component}.")
    if domain is not None and not isinstance(domain, Domain):
        raise InputError("domain", type(domain).__name__, "Pass an lmcontrol Domain "
                         "(system.domain).")
    if period is None and domain is not None and domain.periodic[component]:
        period = float(domain.span[component])
    if ylabel is None:
        ylabel = domain.label(component) if domain is not None else f"x{component}"
    ax = _axes(ax)
    styles: dict[str, _LineStyle] = {"open loop": {"color": "tab:red", "ls": "--"},
                                     "closed loop": {"color": "tab:blue"}}
    for name, tr in trajs.items():
        time = _time_axis(t, tr.shape[0], name)
        y = tr[:, component]
        if period is not None:
            jumps = np.nonzero(np.abs(np.diff(y)) > 0.5 * float(period))[0] + 1
            time, y = np.insert(time, jumps, np.nan), np.insert(y, jumps, np.nan)
        ax.plot(time, y, lw=1.8, label=name, **styles[name])
    return _finish_time_axes(ax, t, ylabel, title)


def plot_simulated_trajectories(
    sim_result: SimulationResult,
    component: int = 0,
    ax: Axes | None = None,
    *,
    domain: Domain | None = None,
    dt: float | None = None,
    n: int = 10,
    title: str | None = None,
) -> Axes:
    """Some of a closed-loop simulation's stored trajectories, one state component against
    time (seconds with ``dt``, else time steps); wraps of a periodic component are broken.

    Parameters
    ----------
    sim_result
        A :class:`~lmcontrol.SimulationResult` (its ``trajectories``).
    component
        State index k.
    ax
        Axes to draw into.
    domain
        The state :class:`~lmcontrol.Domain` (``system.domain``): the axis label
        (``domain.label(k)``) and the periodicity.
    dt
        Sampling period in seconds (``system.dt``).
    n
        How many of the stored trajectories to draw (the first n).
    title
        Axes title (default ``"n closed-loop trajectories"``; ``""`` for none).
    """
    trajs = np.asarray(sim_result.trajectories, dtype=float)
    if trajs.ndim != 3 or trajs.shape[0] == 0:
        raise InputError("sim_result", trajs.shape, "The simulation stored no trajectories "
                         "(simulate(..., store_trajectories=k) with k > 0).")
    if not 0 <= component < trajs.shape[2]:
        raise InputError("component", component, f"Give a state index in 0..{trajs.shape[2] - 1}.")
    if domain is not None and not isinstance(domain, Domain):
        raise InputError("domain", type(domain).__name__, "Pass an lmcontrol Domain "
                         "(system.domain).")
    n = min(int(n), trajs.shape[0])
    step = _dt(dt)
    time = _time_axis(step, trajs.shape[1], "the trajectories")
    period = (float(domain.span[component])
              if domain is not None and domain.periodic[component] else None)
    ax = _axes(ax)
    for k in range(n):
        t, y = time, trajs[k, :, component]
        if period is not None:
            jumps = np.nonzero(np.abs(np.diff(y)) > 0.5 * period)[0] + 1
            t, y = np.insert(t, jumps, np.nan), np.insert(y, jumps, np.nan)
        ax.plot(t, y, lw=1.0, alpha=0.8)
    ax.set_xlabel("time step" if step is None else "time [s]")
    ax.set_ylabel(domain.label(component) if domain is not None else f"x{component}")
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{n} closed-loop trajectories" if title is None else title)
    return ax


def plot_controls(
    t: float | np.ndarray,
    u: np.ndarray,
    component: int = 0,
    ax: Axes | None = None,
    ylabel: str | None = None,
    *,
    limits: tuple[float, float] | None = None,
    label: str = "closed loop",
    title: str = "",
) -> Axes:
    """The control ``u(t)`` applied along a trajectory, as a zero-order hold (a staircase).

    Parameters
    ----------
    t
        The times in seconds at which each control starts (one per row of ``u``), or a scalar
        sampling period ``dt`` (None: time steps); ``u[k]`` is held over ``[t_k, t_k + dt)``.
    u
        ``(steps, d)`` controls (``ctrl(trajectory[:-1])`` with ``ctrl = lmc.controller(...)``),
        or ``(steps,)`` for d = 1.
    component
        Control index.
    ax
        Axes to draw into.
    ylabel
        Label of the vertical axis (``system.control_label(k)`` or
        :func:`control_label`); default ``u``.
    limits
        The control set's bounds (``model.controls.min()``, ``.max()``), drawn dotted.
    label
        Legend label.
    title
        Axes title.
    """
    arr = np.asarray(u, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[0] == 0 or not (0 <= component < arr.shape[1]):
        raise InputError("u", arr, f"Give (steps, d) controls with d > component={component}.")
    time = _time_axis(t, arr.shape[0], "u")
    if t is not None and np.ndim(t) == 0:
        step = float(t)
    else:
        step = float(time[-1] - time[-2]) if time.size > 1 else 1.0
    ax = _axes(ax)
    y = arr[:, component]
    # a staircase: u[k] on [t_k, t_{k+1}), the last one held for one more period
    ax.stairs(y, np.append(time, time[-1] + step), lw=1.8, color="tab:blue", label=label,
              baseline=None)
    if limits is not None:
        for v in limits:
            ax.axhline(float(v), color="0.5", ls=":", lw=1)
    return _finish_time_axes(ax, t, "u" if ylabel is None else ylabel, title)


def plot_phase_portrait(
    system: ControlledSystem,
    grid_density: int = 25,
    ax: Axes | None = None,
    trajectories: Any = None,
    title: str | None = None,
) -> Axes:
    """Phase portrait of the uncontrolled (u = 0) system at its nominal noise.

    The vector field is approximated on a ``grid_density x grid_density`` grid by
    ``(step(x, 0, nominal) - x) / dt`` (``dt = system.dt``, else 1), with the difference of
    periodic coordinates wrapped, and drawn with ``streamplot``. The equilibrium is marked.

    ``trajectories`` are orbits to overlay, computed beforehand (this function simulates
    nothing): a ``(T + 1, 2)`` array, an ``(n, T + 1, 2)`` array or a list of such, or a
    :class:`~lmcontrol.simulate.SimulationResult` (its stored trajectories). Open-loop orbits
    from seeded random states: ``lmcontrol.simulate.open_loop_trajectories(system, 8, steps)``.
    A line is broken where a periodic coordinate wraps.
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
    diff = dom.difference(np.asarray(system.step(pts, u, xi), dtype=float), pts)
    vel = diff / dt
    U, W = vel[:, 0].reshape(XX.shape), vel[:, 1].reshape(XX.shape)
    ax = _axes(ax)
    speed = np.hypot(U, W)
    ax.streamplot(gx, gy, U, W, color=speed, cmap="Greys", density=1.2, linewidth=0.8,
                  arrowsize=0.8)
    span = dom.span
    for tr in _orbits(trajectories):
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
    ax.set_title(f"Phase portrait, u = 0 ({system.name})" if title is None else title)
    return ax


def _orbits(trajectories: Any) -> list[np.ndarray]:
    """The ``(T + 1, 2)`` orbits of :func:`plot_phase_portrait`'s ``trajectories``."""
    if trajectories is None:
        return []
    given = getattr(trajectories, "trajectories", trajectories)
    arrays = list(given) if isinstance(given, list | tuple) else [given]
    out: list[np.ndarray] = []
    for a in arrays:
        try:
            arr = np.asarray(a, dtype=float)
        except (TypeError, ValueError):
            arr = np.zeros(0)
        if arr.ndim == 2:
            arr = arr[None]
        if arr.ndim != 3 or arr.shape[2] != 2 or arr.shape[1] == 0:
            raise InputError("trajectories", np.shape(a),
                             "Give (T + 1, 2) or (n, T + 1, 2) state trajectories, or a "
                             "SimulationResult; for open-loop orbits pass "
                             "lmcontrol.simulate.open_loop_trajectories(system, n, steps) "
                             "(the plot no longer simulates).", problem="not trajectories")
        out.extend(arr)
    return out
