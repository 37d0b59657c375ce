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

The boxes of a tree (:class:`~lmcontrol.model.partition.TreePartition`, a model of
:func:`lmcontrol.adapt`) are drawn as their rectangles, one filled polygon per box coloured by
its value (with the colour scale of the grid's drawing: a tree that was never split is coloured
box for box as its grid). A tree of more than two dimensions is drawn as a slice, not a
projection (its boxes share no cells): the boxes that contain the point ``at`` in the
dimensions not shown (:func:`slice_boxes`; the model's maps take ``at=``, by default the
model's equilibrium, else the domain's centre), drawn over the two dimensions ``dims``. A grid
is drawn so too when ``at=`` is given. :func:`plot_partition` draws the boxes' edges alone.

Every mark and line has a key: the maps of a model outline its target set ("target set" in the
legend below the axes), the control bounds, the equilibrium, the orbits and the phase
portrait's speed shading (a colour bar) are named. One quantity has one colour scale across
figures: the control map spans the whole control set, the attraction map the fixed 0-100 %
(``vmin``/``vmax`` share any other scale). A periodic coordinate plotted against time is
unwrapped (``np.unwrap`` with the domain's period), so an angle never jumps by a period.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple, TypedDict

import numpy as np

from .errors import InputError, MissingExtraError
from .model.grid import BoxGrid, Domain
from .model.partition import Partition, TreePartition, model_partition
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
    "plot_partition",
    "plot_phase_portrait",
    "plot_projection",
    "plot_simulated_trajectories",
    "plot_trajectories",
    "plot_value_function",
    "control_label",
    "density_unit",
    "lyapunov_density",
    "measure_unit",
    "project",
    "slice_boxes",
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


def density_unit(domain: Domain, dims: Sequence[int] | None = None) -> str:
    """The unit of a density per unit volume on ``domain`` (on its coordinates ``dims``, all
    by default): one over :func:`measure_unit`.

    ``"1/(rad·rad/s)"`` for the pendulum's (rad, rad/s), ``"1/m"`` for one coordinate in m;
    ``""`` when every coordinate is dimensionless.
    """
    keep = range(domain.dim) if dims is None else dims
    units = [domain.units[k] for k in keep if domain.units[k]]
    if not units:
        return ""
    prod = "·".join(units)
    return f"1/({prod})" if len(units) > 1 or "/" in prod else f"1/{prod}"


def lyapunov_density(model: TransferModel, mu: Any, dims: Sequence[int] | None = None
                     ) -> tuple[BoxGrid | TreePartition, np.ndarray]:
    """The Lyapunov measure as a density per unit volume, for initial mass one.

    ``mu`` solves ``mu = m + gamma P_u' mu`` on the non-target boxes (``m`` the model's box
    measure), so ``mu(D_i) / m(X \\ target)`` is the gamma-weighted expected number of steps
    spent in box ``D_i`` by initial states distributed as ``m`` normalized to one; divided by
    the box's volume ``|D_i|`` it becomes a density, in one over the unit of volume
    (:func:`density_unit`), that does not depend on the box size. On a grid of more than two
    dimensions (or with ``dims``) the marginal measure of each cell of the two dimensions
    ``dims`` is divided by that cell's area. Target boxes are NaN. On a tree of boxes the
    density of every box is its measure over its own volume (in one over the unit of the whole
    state space's volume, whatever ``dims``: a slice shows the density at the slice).

    Returns
    -------
    tuple
        ``(grid2, density)``: the 2-d :class:`~lmcontrol.BoxGrid` and one value per cell; for a
        tree, the tree and one value per box.
    """
    grid, vals = _model_field(model, mu, "mu")
    if not isinstance(grid, BoxGrid):
        return grid, _box_density(model, mu)
    sub, marginal = project(grid, vals, dims, "sum")
    return sub, marginal / (sub.volumes() * _mass(model))


def _mass(model: TransferModel) -> float:
    """``m(X \\ target)``, the initial mass the density is normalized by."""
    return float(np.sum(np.asarray(model.m, dtype=float)[model.nontarget]))


def _box_density(model: TransferModel, mu: Any) -> np.ndarray:
    """The density of every box, ``mu(D_i) / (|D_i| m(X \\ target))`` (NaN on the target)."""
    boxes, vals = _model_field(model, mu, "mu")
    return vals / (boxes.volumes() * _mass(model))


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
    grid: BoxGrid | TreePartition,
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
    dims: Sequence[int] | None = None,
    at: np.ndarray | Sequence[float] | None = None,
) -> Axes:
    """Draw one value per box of a 2-d :class:`~lmcontrol.BoxGrid` (or of a tree of boxes, or
    a slice of either); return the Axes.

    Parameters
    ----------
    grid
        A 2-d box grid; box ``i`` has multi-index ``np.unravel_index(i, grid.shape)`` (C order).
        Or a :class:`~lmcontrol.model.partition.TreePartition` (any dimension), drawn box by
        box as rectangles.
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
    dims, at
        The slice drawn (:func:`slice_boxes`): the two dimensions shown (default the first
        two) and a point whose other coordinates the drawn boxes contain (default the domain's
        centre). Given for a grid, the grid is drawn as rectangles too.
    """
    if isinstance(grid, TreePartition) or (isinstance(grid, BoxGrid) and (
            dims is not None or at is not None)):
        style = {"title": title, "cmap": cmap, "scale": "log" if log else "linear",
                 "label": label, "vmin": vmin, "vmax": vmax, "xlabel": xlabel,
                 "ylabel": ylabel}
        return _draw_boxes(grid, values, slice_boxes(grid, dims, at), ax, style)
    if not isinstance(grid, BoxGrid):
        raise InputError("grid", type(grid).__name__, "Pass an lmcontrol BoxGrid or "
                         "TreePartition.")
    if grid.dim != 2:
        raise InputError("grid", grid.shape, "Box fields are drawn for 2-d grids only.")
    vals = np.asarray(values, dtype=float).ravel()
    if vals.shape != (grid.n_boxes,):
        raise InputError("values", vals, f"Give one value per box: shape ({grid.n_boxes},).")
    xe = np.linspace(grid.lower[0], grid.upper[0], grid.shape[0] + 1)
    ye = np.linspace(grid.lower[1], grid.upper[1], grid.shape[1] + 1)
    return _draw_field(grid.domain, xe, ye, vals.reshape(grid.shape), title, cmap, ax,
                       "log" if log else "linear",
                       label, vmin, vmax, xlabel, ylabel)


def _draw_field(domain: Domain, xe: np.ndarray, ye: np.ndarray, Z: np.ndarray, title: str,
                cmap: str, ax: Axes | None, scale: str, label: str | None, vmin: float | None,
                vmax: float | None, xlabel: str | None, ylabel: str | None) -> Axes:
    """``Z[i, j]`` on the cell ``[xe[i], xe[i+1]] x [ye[j], ye[j+1]]``, with a colour bar;
    ``scale`` is the colour scale: ``"linear"``, ``"log"`` or ``"sqrt"`` (a power norm with
    exponent 1/2, which spreads the small values of a fixed 0-100 % scale)."""
    ax = _axes(ax)
    Z = Z.T  # rows: second dimension, columns: first dimension
    log = scale == "log"
    if log:
        Z = np.where(Z > 0, Z, np.nan)
    Zm = np.ma.masked_invalid(Z)
    norm = _color_norm(Zm.compressed(), scale, vmin, vmax)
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


def _color_norm(finite: np.ndarray, scale: str, vmin: float | None, vmax: float | None
                ) -> Any:
    """The colour norm of the finite values drawn (``scale`` as for :func:`_draw_field`):
    ``vmin``, ``vmax`` or the data range, widened where it is a single value."""
    from matplotlib.colors import LogNorm, Normalize, PowerNorm

    log = scale == "log"
    lo = vmin if vmin is not None else (float(finite.min()) if finite.size else None)
    hi = vmax if vmax is not None else (float(finite.max()) if finite.size else None)
    if lo is not None and hi is not None and lo == hi:
        lo, hi = (lo / 2, hi * 2) if log else (lo - 0.5, hi + 0.5)
    return (LogNorm(vmin=lo, vmax=hi) if log else PowerNorm(0.5, vmin=lo, vmax=hi)
            if scale == "sqrt" else Normalize(vmin=lo, vmax=hi))


# ====================================================================== boxes as rectangles
class Slice(NamedTuple):
    """What :func:`slice_boxes` returns: the dimensions drawn, the point the slice passes
    through, and the boxes it cuts (sorted)."""

    dims: tuple[int, int]
    at: np.ndarray
    boxes: np.ndarray


def slice_boxes(partition: Partition, dims: Sequence[int] | None = None,
                at: np.ndarray | Sequence[float] | None = None) -> Slice:
    """The boxes a plane through ``at`` parallel to the dimensions ``dims`` cuts.

    Box ``i`` is in the slice when it contains ``at``'s coordinates in every dimension other
    than ``dims``, that is when the point with ``at``'s other coordinates and box ``i``'s centre
    in ``dims`` lies in box ``i`` (:meth:`Partition.index` decides, so the half-open faces, the
    wrap of periodic coordinates and the upper bound go as for any point). The rectangles of
    these boxes over ``dims`` tile the plane.

    Parameters
    ----------
    partition
        A :class:`~lmcontrol.BoxGrid` or :class:`~lmcontrol.model.partition.TreePartition`
        (at least two dimensions).
    dims
        ``(i, j)``, the horizontal and vertical dimension (default ``(0, 1)``).
    at
        ``(q,)`` a point of the domain (its coordinates in ``dims`` are not used); default the
        domain's centre.
    """
    if not isinstance(partition, Partition):
        raise InputError("partition", type(partition).__name__, "Pass a BoxGrid or a "
                         "TreePartition.")
    if partition.dim < 2:
        raise InputError("partition", partition.dim, "A slice needs at least two dimensions.")
    i, j = _dims(partition, dims)
    dom = partition.domain
    point = 0.5 * (dom.lower + dom.upper) if at is None else np.array(at, dtype=float).ravel()
    if point.shape != (partition.dim,) or not np.all(np.isfinite(point)) or not bool(
            dom.contains(point[None, :])[0]):
        raise InputError("at", at, f"Give a point of the domain, {partition.dim} finite "
                         "coordinates (those of the dimensions drawn are not used).")
    probe = np.repeat(point[None, :], partition.n_boxes, axis=0)
    probe[:, [i, j]] = partition.centers()[:, [i, j]]
    boxes = np.flatnonzero(partition.index(probe) == np.arange(partition.n_boxes))
    return Slice((i, j), point, boxes)


def _rectangles(partition: Partition, cut: Slice, boxes: np.ndarray) -> np.ndarray:
    """``(n, 4, 2)`` corners of the rectangles of ``boxes`` over the slice's dimensions."""
    lo, hi = partition.bounds()
    i, j = cut.dims
    x0, x1, y0, y1 = lo[boxes, i], hi[boxes, i], lo[boxes, j], hi[boxes, j]
    return np.stack([np.stack([x0, y0], 1), np.stack([x1, y0], 1), np.stack([x1, y1], 1),
                     np.stack([x0, y1], 1)], 1)


def _slice_title(partition: Partition, cut: Slice, title: str) -> str:
    """``title``, with where the slice lies when there are dimensions not drawn."""
    others = [k for k in range(partition.dim) if k not in cut.dims]
    if not others:
        return title
    note = "(slice at " + ", ".join(f"{partition.names[k]} = {cut.at[k]:.3g}"
                                    + (f" {partition.units[k]}" if partition.units[k] else "")
                                    for k in others) + ")"
    return f"{title}\n{note}" if title else note


def _draw_boxes(partition: Partition, values: Any, cut: Slice, ax: Axes | None,
                style: dict[str, Any]) -> Axes:
    """One filled rectangle per box of the slice, coloured by its value (NaN boxes, and
    nonpositive ones on a log scale, left blank), with a colour bar, as :func:`_draw_field`
    draws a grid."""
    from matplotlib.collections import PolyCollection

    vals = np.asarray(values, dtype=float).ravel()
    if vals.shape != (partition.n_boxes,):
        raise InputError("values", vals, f"Give one value per box: shape "
                         f"({partition.n_boxes},).")
    v = vals[cut.boxes]
    shown = np.isfinite(v) & ((v > 0) if style["scale"] == "log" else True)
    norm = _color_norm(v[shown], style["scale"], style["vmin"], style["vmax"])
    ax = _axes(ax)
    coll = PolyCollection(list(_rectangles(partition, cut, cut.boxes[shown])),
                          array=v[shown], cmap=style["cmap"], norm=norm, edgecolors="none",
                          linewidths=0.0)
    ax.add_collection(coll, autolim=False)
    cbar = ax.figure.colorbar(coll, ax=ax)
    if style["label"]:
        cbar.set_label(style["label"])
    return _plane_axes(ax, partition, cut, style)


def _plane_axes(ax: Axes, partition: Partition, cut: Slice, style: dict[str, Any]) -> Axes:
    """Labels, limits and title of a drawn slice."""
    i, j = cut.dims
    dom = partition.domain
    ax.set_xlabel(dom.label(i) if style.get("xlabel") is None else style["xlabel"])
    ax.set_ylabel(dom.label(j) if style.get("ylabel") is None else style["ylabel"])
    ax.set_xlim(dom.lower[i], dom.upper[i])
    ax.set_ylim(dom.lower[j], dom.upper[j])
    title = _slice_title(partition, cut, style.get("title") or "")
    if title:
        ax.set_title(title)
    return ax


def plot_partition(model_or_partition: Any, ax: Axes | None = None, title: str = "", *,
                   dims: Sequence[int] | None = None,
                   at: np.ndarray | Sequence[float] | None = None, color: str = "k",
                   linewidth: float = 0.5) -> Axes:
    """Draw the boxes of a partition (or of a model's :attr:`~lmcontrol.TransferModel.partition`)
    as the edges of their rectangles; return the Axes.

    Parameters
    ----------
    model_or_partition
        A :class:`~lmcontrol.TransferModel` with boxes, a
        :class:`~lmcontrol.model.partition.TreePartition` or a :class:`~lmcontrol.BoxGrid`.
    ax, title
        Axes to draw into (default: a new figure) and its title.
    dims, at
        The slice drawn (:func:`slice_boxes`) where there are more than two dimensions; a
        model's default ``at`` is its equilibrium.
    color, linewidth
        Of the edges.
    """
    from matplotlib.collections import PolyCollection

    if isinstance(model_or_partition, Partition):
        partition, point = model_or_partition, at
    else:
        partition, point = _partition_of(model_or_partition), _slice_point(
            model_or_partition, at)
    cut = slice_boxes(partition, dims, point)
    ax = _axes(ax)
    ax.add_collection(PolyCollection(list(_rectangles(partition, cut, cut.boxes)),
                                     facecolors="none", edgecolors=color,
                                     linewidths=linewidth), autolim=False)
    return _plane_axes(ax, partition, cut, {"title": title})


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


def _model_field(model: TransferModel, values: Any, name: str
                 ) -> tuple[BoxGrid | TreePartition, np.ndarray]:
    """Values on all N boxes (or on the non-target boxes), with the target set to NaN."""
    values = _of_solution(model, values, name)
    grid = _partition_of(model)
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
                          dims: Sequence[int] | None = None, how: str = "sum",
                          density: bool = False, vmin: float | None = None,
                          vmax: float | None = None,
                          at: np.ndarray | Sequence[float] | None = None) -> Axes:
    """The Lyapunov measure per box, or its density, on a log colour scale (it spans decades).

    ``mu`` is given on all N boxes (or on the non-target boxes), or as a
    :class:`~lmcontrol.Solution` of ``model`` (its ``mu``; a solution of another model is
    refused); target boxes and boxes with zero measure are blank, the target set is outlined.
    mu solves ``gamma P_u' mu - mu = -m`` with ``m`` the boxes' volumes, so it is a measure on
    the state space: the measure of each box has the unit of volume, the product of the grid's
    coordinate units (:func:`measure_unit`). With ``density=True`` the figure shows
    :func:`lyapunov_density` instead, per unit volume for initial mass one (unit
    :func:`density_unit`, e.g. ``1/(rad·rad/s)``): it does not depend on the box size, so
    grids of different resolution compare. On a grid of more than two dimensions the measure
    is projected onto ``dims`` (default the first two); ``how="sum"`` (default, the only
    aggregation of a density) gives the marginal measure of each cell of those two
    dimensions. ``vmin``, ``vmax`` fix the colour limits (one scale across several panels).
    On a tree of boxes (or a grid with ``at``) the boxes are drawn as rectangles, a slice
    through ``at`` where there are more than two dimensions (see the module docstring).
    """
    if _as_slice(model, at):
        return _lyapunov_slice(model, mu, dims, at, {"ax": ax, "title": title,
                                                    "density": density, "vmin": vmin,
                                                    "vmax": vmax})
    grid = _grid_of(model)
    if density:
        if how != "sum":
            raise InputError("how", how, "A density is drawn from the marginal measure: "
                             "use how='sum' with density=True.")
        sub, vals = lyapunov_density(model, mu, dims)
        unit = density_unit(grid.domain, _dims(grid, dims))
        label = _label("Lyapunov measure density", unit)
        ax = plot_box_field(sub, vals, _projected_title(grid, dims, how, title), "viridis",
                            ax=ax, log=True, label=label, vmin=vmin, vmax=vmax)
        return _model_key(ax, model, dims)
    vals = _model_field(model, mu, "mu")[1]
    label = _label("Lyapunov measure μ", measure_unit(grid.domain))
    label += (" of each box" if grid.dim == 2 and dims is None else " of each cell")
    label += " (log scale)"
    return _draw_model_field(model, vals, dims, how, ax=ax, title=title, cmap="viridis",
                             log=True, label=label, vmin=vmin, vmax=vmax)


def _lyapunov_slice(model: TransferModel, mu: Any, dims: Sequence[int] | None, at: Any,
                    style: dict[str, Any]) -> Axes:
    """:func:`plot_lyapunov_measure` of a model drawn box by box (a tree, or ``at`` given)."""
    boxes = _partition_of(model)
    if style.pop("density"):
        vals = _box_density(model, mu)
        label = _label("Lyapunov measure density", density_unit(boxes.domain))
    else:
        vals = _model_field(model, mu, "mu")[1]
        label = _label("Lyapunov measure μ", measure_unit(boxes.domain)) + " of each box"
    return _draw_model_field(model, vals, dims, "sum", at=at, cmap="viridis", log=True,
                             label=label + " (log scale)", **style)


def plot_control_map(model: TransferModel, policy: np.ndarray, ax: Axes | None = None,
                     title: str = "Optimal control", *, dims: Sequence[int] | None = None,
                     how: str = "mean", at: np.ndarray | Sequence[float] | None = None) -> Axes:
    """The control value ``model.controls[policy, 0]`` per box; target and ``-1`` boxes blank.

    ``policy`` is an ``(N,)`` (or ``(n,)``) policy array or a :class:`~lmcontrol.Solution` of
    ``model`` (a solution of another model is refused).

    The colour scale is symmetric about 0 over the whole control set, so equal colours mean
    equal controls across figures of the same model (and of models with the same control
    set). The target set is outlined. On a grid of more than two dimensions the map is
    projected onto ``dims`` (default the first two): ``how="mean"`` (default) shows the mean
    control over the boxes of each cell. On a tree of boxes (or a grid with ``at``) the boxes
    are drawn as rectangles, a slice through ``at`` where there are more dimensions.
    """
    pol = full_policy(model, _of_solution(model, policy, "policy"), allow_unset=True)
    u = np.where(pol >= 0, model.controls[np.clip(pol, 0, None), 0], np.nan)
    _, vals = _model_field(model, u, "policy")
    span = float(np.nanmax(np.abs(model.controls[:, 0]))) or 1.0
    return _draw_model_field(model, vals, dims, how, ax=ax, title=title, cmap="coolwarm",
                             label=control_label(model), vmin=-span, vmax=span, at=at)


def plot_value_function(model: TransferModel, V: np.ndarray, ax: Axes | None = None,
                        title: str = "Optimal cost", log: bool = False, *,
                        dims: Sequence[int] | None = None, how: str = "mean",
                        unit: str | None = None, vmin: float | None = None,
                        vmax: float | None = None,
                        at: np.ndarray | Sequence[float] | None = None) -> Axes:
    """The optimal cost (value function) V per box; target boxes blank and outlined.

    ``V`` is an ``(N,)`` (or ``(n,)``) array or a :class:`~lmcontrol.Solution` of ``model``
    (its ``V``; a solution of another model is refused).

    V is a sum of stage costs ``G``, so it carries the stage cost's unit: ``unit`` when the
    cost has one (e.g. ``"J"``); by default the colour bar says it is dimensionless
    (``"[–]"``), as a stage cost such as ``x^2 + xdot^2 + u^2`` that adds rad², (rad/s)² and
    N² with unit weights is. On a grid of more than two dimensions it is projected onto
    ``dims`` (``how="mean"`` by default). ``vmin``, ``vmax`` fix the colour limits. On a tree
    of boxes (or a grid with ``at``) the boxes are drawn as rectangles, a slice through ``at``
    where there are more dimensions.
    """
    _, vals = _model_field(model, V, "V")
    label = f"optimal cost V [{unit}]" if unit else "optimal cost V [–] (dimensionless)"
    return _draw_model_field(model, vals, dims, how, ax=ax, title=title, cmap="magma",
                             log=log, label=label, vmin=vmin, vmax=vmax, at=at)


def _grid_of(model: TransferModel) -> BoxGrid:
    grid = getattr(model, "grid", None)
    if grid is None:
        raise InputError("model", "model without a grid",
                         "Plots need the box grid; build the model with lmcontrol.discretize.")
    return grid


def _partition_of(model: TransferModel) -> BoxGrid | TreePartition:
    """The model's boxes (:func:`~lmcontrol.model.partition.model_partition`)."""
    boxes = model_partition(model)
    if not isinstance(boxes, BoxGrid | TreePartition):
        raise InputError("model", "model without boxes", "Plots need the model's boxes; build "
                         "the model with lmcontrol.discretize or lmcontrol.adapt.")
    return boxes


def _as_slice(model: TransferModel, at: Any) -> bool:
    """Whether a model's field is drawn box by box: on a tree, or with ``at`` given."""
    return at is not None or isinstance(_partition_of(model), TreePartition)


def _slice_point(model: TransferModel, at: Any) -> Any:
    """``at``, or by default the model's equilibrium (its ``params``) where it has one."""
    if at is not None:
        return at
    eq = model.params.get("equilibrium") if isinstance(model.params, Mapping) else None
    boxes = _partition_of(model)
    ok = isinstance(eq, Sequence) and len(eq) == boxes.dim and all(
        isinstance(v, int | float) for v in eq)
    return np.asarray(eq, dtype=float) if ok else None


def _projected_title(grid: BoxGrid, dims: Sequence[int] | None, how: str, title: str) -> str:
    """``title``, with what a projection aggregated (as :func:`plot_projection` writes it)."""
    i, j = _dims(grid, dims)
    others = [grid.names[k] for k in range(grid.dim) if k not in (i, j)]
    if not others:
        return title
    note = f"({how} over {', '.join(others)})"
    return f"{title}\n{note}" if title else note


def _draw_model_field(model: TransferModel, vals: np.ndarray, dims: Sequence[int] | None,
                      how: str, at: Any = None, **style: Any) -> Axes:
    """A model's box field (projected onto ``dims`` where the grid has more than two
    dimensions or ``dims`` is given; on a tree, or with ``at``, the slice through ``at``), with
    its target set outlined and keyed."""
    if _as_slice(model, at):
        boxes = _partition_of(model)
        cut = slice_boxes(boxes, dims, _slice_point(model, at))
        log = bool(style.pop("log", False))
        ax = _draw_boxes(boxes, vals, cut, style.pop("ax", None),
                         {"scale": "log" if log else "linear", "xlabel": None,
                          "ylabel": None, **style})
        return _slice_key(ax, model, boxes, cut)
    grid = _grid_of(model)
    if grid.dim != 2 or dims is not None:
        ax = plot_projection(grid, vals, dims, how, **style)
    else:
        title = style.pop("title")
        cmap = style.pop("cmap")
        ax = plot_box_field(grid, vals, title, cmap, **style)
    return _model_key(ax, model, dims)


def _model_key(ax: Axes, model: TransferModel, dims: Sequence[int] | None,
               extra: Sequence[Any] = ()) -> Axes:
    """Outline the model's target set (its boxes' cells on the drawn plane) and draw the
    legend below the axes (with the ``extra`` handles: keys of marks not on the axes)."""
    grid = _grid_of(model)
    mask = np.zeros(grid.n_boxes)
    mask[model.target] = 1.0
    sub, cells = project(grid, mask, dims, "max")
    _outline(ax, sub, cells.reshape(sub.shape) > 0, "target set")
    _key(ax, [*ax.get_legend_handles_labels()[0], *extra])
    return ax


def _slice_key(ax: Axes, model: TransferModel, boxes: Partition, cut: Slice,
               extra: Sequence[Any] = ()) -> Axes:
    """Outline the target boxes of a drawn slice (each its rectangle) and draw the legend
    (with the ``extra`` handles: keys of marks not on the axes)."""
    from matplotlib.collections import PolyCollection

    target = np.intersect1d(cut.boxes, model.target)
    if target.size:
        ax.add_collection(PolyCollection(list(_rectangles(boxes, cut, target)),
                                         facecolors="none", edgecolors="k", linewidths=1.2,
                                         label="target set"), autolim=False)
    _key(ax, [*ax.get_legend_handles_labels()[0], *extra])
    return ax


def _outline(ax: Axes, grid: BoxGrid, inside: np.ndarray, label: str) -> None:
    """The boundary of the cells where ``inside`` (``grid.shape``, boolean) is True: every
    cell edge between an inside and an outside cell, as one LineCollection keyed ``label``."""
    from matplotlib.collections import LineCollection

    xe = np.linspace(grid.lower[0], grid.upper[0], grid.shape[0] + 1)
    ye = np.linspace(grid.lower[1], grid.upper[1], grid.shape[1] + 1)
    pad = np.pad(inside, 1)
    # edges x = xe[i] from ye[j] to ye[j + 1]; edges y = ye[j] from xe[i] to xe[i + 1]
    i, j = np.nonzero(pad[1:, 1:-1] != pad[:-1, 1:-1])
    vert = np.stack([np.stack([xe[i], ye[j]], 1), np.stack([xe[i], ye[j + 1]], 1)], 1)
    i, j = np.nonzero(pad[1:-1, 1:] != pad[1:-1, :-1])
    horiz = np.stack([np.stack([xe[i], ye[j]], 1), np.stack([xe[i + 1], ye[j]], 1)], 1)
    segments = np.concatenate([vert, horiz])
    if segments.size:
        ax.add_collection(LineCollection(list(segments), colors="k", linewidths=1.2,
                                         capstyle="projecting", label=label), autolim=False)


def _key(ax: Axes, handles: list[Any] | None = None) -> None:
    """The legend of a map, below the axes (below the axis label), so it covers no data."""
    if handles is None:
        handles = ax.get_legend_handles_labels()[0]
    if handles:
        from matplotlib.collections import PathCollection
        from matplotlib.legend_handler import HandlerPathCollection

        # scatter dots keyed at a readable size (the drawn dots may be tiny)
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.0),
                  borderaxespad=4.0, ncol=min(len(handles), 3), fontsize="small",
                  frameon=False,
                  handler_map={PathCollection: HandlerPathCollection(sizes=[30.0])})


# ====================================================================== projections
def _dims(grid: Partition, dims: Sequence[int] | None) -> tuple[int, int]:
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
    return plot_box_field(sub, vals, _projected_title(grid, dims, how, title), cmap, ax=ax,
                          log=log, label=label, vmin=vmin, vmax=vmax)


def plot_attraction_map(sim_result: SimulationResult, model: TransferModel,
                        ax: Axes | None = None, title: str = "Initial states not attracted",
                        block: int | Sequence[int] | str | None = "auto", *,
                        vmax: float = 100.0, final_states: bool = True) -> Axes:
    """Where and how initial states fail: the percentage *not* attracted of each region.

    With a handful of initial states per box (8 in the paper) a single box's fraction is mostly
    sampling noise (one state more or less is 12.5 points), which hides the structure. The map
    therefore pools the boxes into ``block`` x ``block`` regions (``"auto"``: the smallest
    square block holding at least 64 initial states, enlarged up to twice that side to divide
    the grid evenly; ``None`` or 1: single boxes) and draws the percentage of each region's
    initial states that are not in the target neighbourhood at the end, on the fixed scale
    from 0 to ``vmax`` (100 % by default), so colours mean the same in every case's map; the
    scale is a square root (matplotlib's ``PowerNorm(0.5)``), which spreads the few percent
    that a good controller loses over a visible part of the colour map.
    Regions where every initial state is attracted are left blank (keyed "all attracted"),
    so only the failing regions are coloured; the target set is outlined. With
    ``final_states`` (and a result that records which states were attracted) the final states
    of the states not attracted are drawn as dots: where the failing states end up.

    On a tree of boxes (:func:`lmcontrol.adapt`) the boxes differ in size and do not pool into
    regions: each box is drawn as its rectangle with the percentage of its own initial states
    not attracted (``block`` must be ``"auto"``, None or 1), on the same scale; with more than
    two dimensions, the slice through the model's equilibrium (:func:`slice_boxes`), without
    the final states.
    """
    by_box = np.asarray(sim_result.attracted_by_box, dtype=float)
    if isinstance(_partition_of(model), TreePartition):
        return _tree_attraction(sim_result, model, by_box, ax, title,
                                {"block": block, "vmax": vmax, "final_states": final_states})
    grid = getattr(model, "grid", None)
    if grid is None or by_box.shape != (grid.n_boxes,):
        raise InputError("model", getattr(model, "n_boxes", None),
                         "Pass the model (with its grid) the simulation ran on.")
    if grid.dim != 2:
        raise InputError("model", grid.shape, "Attraction maps are drawn for 2-d grids only.")
    S = int(sim_result.samples_per_box)
    blocks = _blocks(block, grid, S)
    xe, ye, failed, states = _pool_failures(grid, by_box, S, blocks)
    pct = np.where(failed > 0, 100.0 * failed / states, np.nan)
    if blocks != (1, 1):
        title = (f"{title}\n(pooled over {blocks[0]} x {blocks[1]} boxes, "
                 f"{blocks[0] * blocks[1] * S} initial states each)")
    ax = _draw_field(grid.domain, xe, ye, pct, title, "plasma_r", ax, "sqrt",
                     "initial states not attracted [%] (square-root scale)", 0.0,
                     float(vmax), None, None)
    ticks = [t for t in (0, 1, 5, 10, 20, 40, 60, 80, 100) if t <= vmax]
    ax.collections[-1].colorbar.set_ticks(ticks)  # type: ignore[union-attr]
    lost = ~np.asarray(sim_result.attracted, dtype=bool)
    ends = np.asarray(sim_result.final_states, dtype=float)
    if final_states and lost.shape == (ends.shape[0],) and lost.any():
        ax.scatter(ends[lost, 0], ends[lost, 1], s=3.0, c="k", marker=".", linewidths=0,
                   alpha=0.5, rasterized=True, label="final state of a state not attracted")
    extra = []
    if np.any(failed == 0):
        from matplotlib.patches import Patch

        extra.append(Patch(facecolor=ax.get_facecolor(), edgecolor="0.6",
                           label="all attracted"))
    return _model_key(ax, model, None, extra)


def _tree_attraction(sim_result: SimulationResult, model: TransferModel, by_box: np.ndarray,
                     ax: Axes | None, title: str, opts: dict[str, Any]) -> Axes:
    """:func:`plot_attraction_map` on a tree of boxes: box by box (see there)."""
    boxes = _partition_of(model)
    if by_box.shape != (boxes.n_boxes,):
        raise InputError("model", getattr(model, "n_boxes", None),
                         "Pass the model the simulation ran on.")
    if opts["block"] not in ("auto", None, 1):
        raise InputError("block", opts["block"], "A tree's boxes are drawn one by one: use "
                         "'auto', None or 1.")
    S = int(sim_result.samples_per_box)
    lost = 100.0 * (1.0 - by_box)
    pct = np.where(lost > 0, lost, np.nan)  # all attracted: blank
    cut = slice_boxes(boxes, None, _slice_point(model, None))
    ax = _draw_boxes(boxes, pct, cut, ax, {
        "scale": "sqrt", "cmap": "plasma_r", "vmin": 0.0, "vmax": float(opts["vmax"]),
        "label": "initial states not attracted [%] (square-root scale)", "xlabel": None,
        "ylabel": None, "title": f"{title}\n(box by box, {S} initial states each)"})
    ticks = [t for t in (0, 1, 5, 10, 20, 40, 60, 80, 100) if t <= opts["vmax"]]
    ax.collections[-1].colorbar.set_ticks(ticks)  # type: ignore[union-attr]
    failed = ~np.asarray(sim_result.attracted, dtype=bool)
    ends = np.asarray(sim_result.final_states, dtype=float)
    if (opts["final_states"] and boxes.dim == 2 and failed.shape == (ends.shape[0],)
            and failed.any()):
        ax.scatter(ends[failed, 0], ends[failed, 1], s=3.0, c="k", marker=".", linewidths=0,
                   alpha=0.5, rasterized=True, label="final state of a state not attracted")
    extra = []
    if np.any(lost[cut.boxes] == 0):
        from matplotlib.patches import Patch

        extra.append(Patch(facecolor=ax.get_facecolor(), edgecolor="0.6",
                           label="all attracted"))
    return _slice_key(ax, model, boxes, cut, extra)


def _blocks(block: int | Sequence[int] | str | None, grid: BoxGrid, S: int) -> tuple[int, int]:
    """Boxes per region side of :func:`plot_attraction_map` (see its ``block``)."""
    if isinstance(block, str):
        if block != "auto":
            raise InputError("block", block, "Use 'auto', None or a positive integer (boxes "
                             "per region side), or one per dimension.")
        b = 1
        while b * b * S < 64 and b < min(grid.shape):
            b += 1
        # prefer a block size that divides both box counts (no ragged last region)
        even = [c for c in range(b, 2 * b + 1) if all(s % c == 0 for s in grid.shape)]
        return (even[0], even[0]) if even else (b, b)
    if block is None:
        return (1, 1)
    raw = np.broadcast_to(np.asarray(block), (2,))
    if not all(int(v) == v and v >= 1 for v in raw):
        raise InputError("block", block, "Give a positive integer number of boxes per "
                         "region side (or one per dimension).")
    return (int(raw[0]), int(raw[1]))


def _pool_failures(grid: BoxGrid, by_box: np.ndarray, S: int, blocks: tuple[int, int]
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Region edges ``xe``, ``ye`` and per region ``(nx, ny)`` the number of initial states
    not attracted and of initial states: region ``(i // b0, j // b1)`` holds box ``(i, j)``,
    every box has S initial states."""
    shape = grid.shape
    nx, ny = -(-shape[0] // blocks[0]), -(-shape[1] // blocks[1])
    mi = grid.multi_index(np.arange(grid.n_boxes))
    region = (mi[:, 0] // blocks[0]) * ny + mi[:, 1] // blocks[1]
    failed_by_box = np.rint(S * (1.0 - by_box))  # counts: S * fraction is an integer
    failed = np.bincount(region, failed_by_box, nx * ny).reshape(nx, ny)
    states = S * np.bincount(region, minlength=nx * ny).reshape(nx, ny).astype(float)
    w = grid.widths
    xe = np.minimum(grid.lower[0] + np.arange(nx + 1) * blocks[0] * w[0], grid.upper[0])
    ye = np.minimum(grid.lower[1] + np.arange(ny + 1) * blocks[1] * w[1], grid.upper[1])
    return xe, ye, failed, states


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
    _key(ax)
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


def _domain_of(obj: Any) -> Domain | None:
    """The :class:`~lmcontrol.Domain` given, or that of a system or grid (``.domain``) or of
    a model (``.grid.domain``); None for None."""
    if obj is None or isinstance(obj, Domain):
        return obj
    for dom in (getattr(obj, "domain", None), getattr(getattr(obj, "grid", None), "domain",
                                                         None)):
        if isinstance(dom, Domain):
            return dom
    raise InputError("domain", type(obj).__name__, "Pass an lmcontrol Domain "
                     "(system.domain), or the system or model it belongs to.")


def _state_label(domain: Domain | None, k: int, unwrapped: bool) -> str:
    """Axis label of state coordinate k: the domain's ``"name [unit]"`` (``x{k}`` without a
    domain), with ``" (unwrapped)"`` for an unwrapped periodic coordinate."""
    label = domain.label(k) if domain is not None else f"x{k}"
    return f"{label} (unwrapped)" if unwrapped else label


def _equilibrium_lines(ax: Axes, domain: Domain, k: int, value: float,
                       period: float | None) -> None:
    """The equilibrium's coordinate k as dotted horizontal lines keyed once: the value, and
    for an unwrapped coordinate its copies ``value + j * period`` within half a period of the
    lines' range (the copy nearest to every drawn point, so a line that settles at a copy
    ends on a drawn one)."""
    ys = np.concatenate([np.asarray(ln.get_ydata(), dtype=float) for ln in ax.get_lines()])
    ys = ys[np.isfinite(ys)]
    copies = [0]
    if period is not None and ys.size:
        lo = np.ceil((ys.min() - value) / period - 0.5)
        hi = np.floor((ys.max() - value) / period + 0.5)
        copies = list(range(int(min(lo, 0)), int(max(hi, 0)) + 1))
    key = f"equilibrium {domain.names[k]} = {value:g}"
    if period is not None:
        key += " (mod 2π)" if np.isclose(period, 2 * np.pi) else f" (mod {period:.4g})"
    for n, j in enumerate(copies):
        ax.axhline(value + j * period if period is not None else value, color="k", ls=":",
                   lw=1.0, label=key if n == 0 else "_")


def _unwrap(y: np.ndarray, period: float | None) -> np.ndarray:
    """``y`` unwrapped with ``period`` (no step larger than half a period; the finite entries
    only, NaN entries stay NaN); unchanged for None."""
    if period is None:
        return y
    out = np.array(y, dtype=float, copy=True)
    ok = np.isfinite(out)
    out[ok] = np.unwrap(out[ok], period=float(period))
    return out


def _finish_time_axes(ax: Axes, t: Any, ylabel: str, title: str) -> Axes:
    """Time axis in seconds (time steps without a ``dt``), grid, legend and title."""
    ax.set_xlabel("time step" if t is None else "time [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    _key(ax)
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
        Period of a wrapped component: the line is unwrapped (``np.unwrap`` with this period),
        so it is continuous instead of jumping by a period where the stored state wraps.
        Default: the domain's span when ``domain`` marks the component periodic, else none.
    ylabel
        Label of the vertical axis (default ``domain.label(component)``, with
        ``" (unwrapped)"`` for an unwrapped component; ``x{component}`` without a domain).
    domain
        The state :class:`~lmcontrol.Domain`: names, units and periodicity; the system (or a
        model, or a grid) is accepted for its domain. Given the system, its equilibrium's
        value of the component is drawn dotted (with its copies a period apart where the
        line is unwrapped) and keyed.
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
    dom = _domain_of(domain)
    if period is None and dom is not None and dom.periodic[component]:
        period = float(dom.span[component])
    if ylabel is None:
        ylabel = _state_label(dom, component, unwrapped=period is not None)
    ax = _axes(ax)
    styles: dict[str, _LineStyle] = {"open loop": {"color": "tab:red", "ls": "--"},
                                     "closed loop": {"color": "tab:blue"}}
    for name, tr in trajs.items():
        time = _time_axis(t, tr.shape[0], name)
        ax.plot(time, _unwrap(tr[:, component], period), lw=1.8, label=name, **styles[name])
    eq = getattr(domain, "equilibrium", None)
    if eq is not None and dom is not None:
        _equilibrium_lines(ax, dom, component, float(np.asarray(eq)[component]), period)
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
    time (seconds with ``dt``, else time steps); a periodic component is unwrapped.

    Parameters
    ----------
    sim_result
        A :class:`~lmcontrol.SimulationResult` (its ``trajectories``).
    component
        State index k.
    ax
        Axes to draw into.
    domain
        The state :class:`~lmcontrol.Domain` (or the system, model or grid, for its domain):
        the axis label (``domain.label(k)``) and the periodicity.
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
    dom = _domain_of(domain)
    n = min(int(n), trajs.shape[0])
    step = _dt(dt)
    time = _time_axis(step, trajs.shape[1], "the trajectories")
    period = float(dom.span[component]) if dom is not None and dom.periodic[component] else None
    ax = _axes(ax)
    for k in range(n):
        ax.plot(time, _unwrap(trajs[k, :, component], period), lw=1.0, alpha=0.8,
                label=f"closed loop ({n} of {trajs.shape[0]} stored)" if k == 0 else "_")
    ax.set_xlabel("time step" if step is None else "time [s]")
    ax.set_ylabel(_state_label(dom, component, unwrapped=period is not None))
    ax.grid(True, alpha=0.3)
    _key(ax)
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
        The control set's bounds (``model.controls.min()``, ``.max()``), drawn dotted and keyed
        "control bounds".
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
        unit = ylabel[ylabel.rfind("[") + 1:-1] if ylabel and ylabel.endswith("]") else ""
        key = "control bounds " + ", ".join(f"{float(v):g}" for v in limits)
        for k, v in enumerate(limits):
            ax.axhline(float(v), color="0.5", ls=":", lw=1,
                       label=f"{key} {unit}".rstrip() if k == 0 else "_")
    return _finish_time_axes(ax, t, "u" if ylabel is None else ylabel, title)


def plot_phase_portrait(
    system: ControlledSystem,
    grid_density: int = 25,
    ax: Axes | None = None,
    trajectories: Any = None,
    title: str | None = None,
    orbit_label: str = "orbit",
) -> Axes:
    """Phase portrait of the uncontrolled (u = 0) system at its nominal noise.

    The vector field ``f`` is approximated on a ``grid_density x grid_density`` grid by
    ``(step(x, 0, nominal) - x) / dt`` (``dt = system.dt``, else 1), with the difference of
    periodic coordinates wrapped, and drawn with ``streamplot``. The streamlines are shaded by
    the speed, each component taken relative to the domain's width in it,
    ``|(f_0 / w_0, f_1 / w_1)|`` (the components have different units: rad/s and rad/s² for
    the pendulum), in domain widths per second (per step without ``dt``), with a colour bar.
    The equilibrium is marked; every mark and line is keyed in the legend below the axes.

    ``trajectories`` are orbits to overlay, computed beforehand (this function simulates
    nothing): a ``(T + 1, 2)`` array, an ``(n, T + 1, 2)`` array or a list of such, or a
    :class:`~lmcontrol.simulate.SimulationResult` (its stored trajectories). Open-loop orbits
    from seeded random states: ``lmcontrol.simulate.open_loop_trajectories(system, 8, steps)``.
    A line is broken where a periodic coordinate wraps (a phase plane has no room to unwrap
    it); the first orbit is keyed ``orbit_label``.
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
    span = dom.span
    speed = np.hypot(U / span[0], W / span[1])
    stream = ax.streamplot(gx, gy, U, W, color=speed, cmap="Greys", density=1.2,
                           linewidth=0.8, arrowsize=0.8)
    per = "s" if system.dt is not None else "step"
    ax.figure.colorbar(stream.lines, ax=ax).set_label(
        f"speed of the flow, u = 0 [domain widths/{per}]")
    for k, tr in enumerate(_orbits(trajectories)):
        # break the line where a periodic coordinate wraps
        jump = np.any(np.abs(np.diff(tr, axis=0)) > 0.5 * span, axis=1)
        tr_plot = tr.copy()
        if jump.any():
            tr_plot = np.insert(tr_plot, np.nonzero(jump)[0] + 1, np.nan, axis=0)
        ax.plot(tr_plot[:, 0], tr_plot[:, 1], lw=1.2, label=orbit_label if k == 0 else "_")
    eq = system.equilibrium
    at = ", ".join(f"{dom.names[k]} = {eq[k]:g}" for k in range(2))
    ax.plot([eq[0]], [eq[1]], "r*", ms=10, label=f"equilibrium ({at})")
    _key(ax)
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
