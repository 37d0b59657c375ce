"""Closed-loop time-domain simulation of a discretized policy (the paper's section 5 check).

The paper validates its optimal policy by "time domain simulation with eight initial conditions
in each box iterated over 100 time steps" and reports the percentage of initial conditions
attracted to the origin. :func:`simulate` does exactly that, on the *true* system (continuous
state, true noise law), with the box-wise policy read off the partition:

* outside the target set the control of the state's current box is applied,
  ``u = model.controls[policy[box]]``;
* inside the target set (where the LP policy is undefined, ``-1``) a *local controller* takes
  over; by default a saturated LQR law designed on the linearization at the equilibrium
  (:mod:`lmcontrol.control.lqr`).

The law is :func:`lmcontrol.controller`'s :class:`~lmcontrol.control.feedback.FeedbackLaw`, the
one place a box policy becomes a controller of the true system.

Conventions
-----------
* A local controller is any callable ``controller(x) -> u`` mapping states ``(n, q)`` to
  controls ``(n, d)`` (the type alias :data:`LocalController`).
* Periodic coordinates are wrapped back into the domain after each step; a non-periodic
  coordinate that leaves the domain is clipped onto its boundary (``exit="saturate"``, the
  default, the same rule as :func:`lmcontrol.discretize`), or, with ``exit="exit"``, the state is
  *lost*: it is frozen where it left and never counts as attracted. A state whose image is not
  finite is lost under either rule. ``exit="both"`` reads one rollout under both rules: the noise
  is drawn for every state at every step, so the two rules' trajectories coincide until a state
  first leaves the domain, and a state is attracted under the exit rule exactly when it is
  attracted under saturation and never left (the result's :attr:`SimulationResult.exit_rule`
  is what a separate ``exit="exit"`` run gives, bit for bit, at the cost of one run).
* Random streams: the initial states are ``partition.sample_points(S, "random", seed)`` on the
  model's partition (its grid, or the tree of :mod:`lmcontrol.model.tree_build`), unless given; the
  true noise and the choice of stored trajectories use independent streams spawned from
  ``numpy.random.SeedSequence(seed)``, so the same seed reproduces a run exactly.
* Engines: for a system built from a vector field (an
  :class:`~lmcontrol.model.systems.RK4Flow`) the map runs through the compiled kernel of
  :mod:`lmcontrol.kernels` (``engine="auto"``, the default, when numba is installed);
  everything else (the feedback law, the noise, wrapping and the exit rule) is the same numpy
  code on both engines. The compiled map is bit-identical to numpy's for a field of arithmetic
  and numpy functions and within a few ulp where it uses ``sincos``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import kernels
from .control.feedback import FeedbackLaw, LocalController, check_radius, controller
from .control.lqr import check_system, format_vector
from .errors import InputError
from .model.budget import check_memory, estimate_simulation
from .model.grid import BoxGrid, check_exit
from .model.partition import Partition, model_partition
from .model.systems.base import ControlledSystem
from .model.transfer import TransferModel
from .progress import progress
from .solution import check_same_model
from .validation import check_bool, check_choice, check_int, check_seed

#: Engines of the closed-loop step (as for :func:`lmcontrol.discretize`).
ENGINES = ("auto", "compiled", "numpy")
#: Exit rules of :func:`simulate`: the discretization's two, and both read from one rollout.
SIMULATION_EXIT_RULES = ("saturate", "exit", "both")

__all__ = ["SimulationResult", "simulate", "trajectory", "trajectory_costs",
           "open_loop_trajectories",
           "LocalController"]


@dataclass(repr=False)
class SimulationResult:
    """Outcome of :func:`simulate`.

    Attributes
    ----------
    attracted_fraction
        Fraction of all initial states inside the target neighbourhood at the final step.
    attracted_over_time
        ``(steps + 1,)`` fraction inside the target neighbourhood at each step (index 0 is the
        initial time).
    attracted_by_box
        ``(N,)`` fraction of each box's initial states attracted at the end.
    initial_states, final_states
        ``(N * S, q)`` states, box-major (state ``k`` started in box ``k // S``).
    trajectories
        ``(n_stored, steps + 1, q)`` trajectories of a seeded subset of the initial states.
    trajectory_boxes
        ``(n_stored,)`` initial box of each stored trajectory.
    steps, samples_per_box, seed
        The run's settings.
    local_controller
        Description of the local controller.
    attracted
        ``(N * S,)`` boolean: attracted at the end.
    lost
        ``(N * S,)`` boolean: left the domain (``exit="exit"``) or became non-finite.
    trajectory_indices
        ``(n_stored,)`` rows of :attr:`initial_states` of the stored trajectories.
    target
        Description of the target neighbourhood.
    exit
        The rule for non-periodic coordinates leaving the domain.
    exit_rule
        With ``exit="both"``: the same rollout read under the exit rule, a complete
        :class:`SimulationResult` equal to that of a separate ``exit="exit"`` run (this result is
        the saturated one); None otherwise.
    """

    attracted_fraction: float
    attracted_over_time: np.ndarray
    attracted_by_box: np.ndarray
    initial_states: np.ndarray
    final_states: np.ndarray
    trajectories: np.ndarray
    trajectory_boxes: np.ndarray
    steps: int
    samples_per_box: int
    seed: int | None
    local_controller: str
    attracted: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    lost: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    trajectory_indices: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    target: str = "target boxes"
    exit: str = "saturate"
    exit_rule: SimulationResult | None = None

    @property
    def n_states(self) -> int:
        """Number of simulated initial states, N * S."""
        return int(self.initial_states.shape[0])

    @property
    def percent_over_time(self) -> np.ndarray:
        """:attr:`attracted_over_time` in percent."""
        return 100.0 * self.attracted_over_time

    @property
    def lost_fraction(self) -> float:
        """Fraction of states lost (left the domain under ``exit="exit"``, or non-finite)."""
        return float(self.lost.mean()) if self.lost.size else 0.0

    def summary(self) -> str:
        """A few lines on the run."""
        n_boxes = self.attracted_by_box.size
        marks = sorted({0, self.steps // 4, self.steps // 2, (3 * self.steps) // 4, self.steps})
        over = ", ".join(f"t={t}: {100 * self.attracted_over_time[t]:.1f}%" for t in marks)
        lines = [
            f"closed-loop simulation: {100 * self.attracted_fraction:.2f}% of {self.n_states} "
            f"initial states ({self.samples_per_box} per box, {n_boxes} boxes) in the target "
            f"neighbourhood after {self.steps} steps (seed {self.seed})",
            f"  target neighbourhood: {self.target}",
            f"  local controller: {self.local_controller}",
            f"  exit rule: {self.exit}; lost: {100 * self.lost_fraction:.2f}%",
        ]
        if self.exit_rule is not None:
            lines.append(f"  under the exit rule (the same rollout): "
                         f"{100 * self.exit_rule.attracted_fraction:.2f}% attracted, "
                         f"{100 * self.exit_rule.lost_fraction:.2f}% lost")
        lines += [
            f"  in target over time: {over}",
            f"  boxes with every state attracted: "
            f"{int(np.sum(self.attracted_by_box == 1.0))} / {n_boxes}",
        ]
        return "\n".join(lines)

    def __repr__(self) -> str:
        return (f"SimulationResult(attracted_fraction={self.attracted_fraction:.4f}, "
                f"steps={self.steps}, n_states={self.n_states}, "
                f"samples_per_box={self.samples_per_box}, seed={self.seed}, "
                f"stored_trajectories={self.trajectories.shape[0]})")


# ====================================================================== simulation
def simulate(
    system: ControlledSystem,
    model: TransferModel,
    policy: np.ndarray | Sequence[int] | Any,
    samples_per_box: int = 8,
    steps: int = 100,
    seed: int | None = 1,
    local_controller: str | LocalController | None = "lqr",
    target_radius: float | Sequence[float] | None = None,
    store_trajectories: int = 64,
    exit: str = "saturate",
    *,
    engine: str = "auto",
    quiet: bool = False,
    initial_states: np.ndarray | None = None,
) -> SimulationResult:
    """Simulate the closed loop from ``samples_per_box`` random initial states in every box.

    Parameters
    ----------
    system
        The true system (its map and its true noise sampler are used).
    model
        The :class:`~lmcontrol.TransferModel` the policy was computed on; it must have a
        partition (a grid, or a tree: :func:`lmcontrol.model.partition.model_partition`).
    policy
        ``(N,)`` integer control indices into ``model.controls``, ``-1`` on target boxes (an
        object with a ``policy`` attribute, such as :class:`lmcontrol.solution.Solution`, is
        accepted too, and refused when it was computed on another model, see
        :func:`lmcontrol.solution.check_same_model`). An entry of ``-1`` *outside* the target
        means "use the local controller in this box" too, so a policy of all ``-1`` applies
        the local controller everywhere.
    samples_per_box
        Initial states per box ``S`` (8 in the paper), drawn by
        ``partition.sample_points(S, "random", seed)``; target boxes are included.
    steps
        Number of time steps (100 in the paper); 0 gives the initial statistics only.
    seed
        Seed of the initial states; the noise and the stored-trajectory subset use independent
        streams spawned from ``SeedSequence(seed)``.
    local_controller
        ``"lqr"`` (default: :func:`lqr_controller` of ``system``), ``"zero"`` (u = 0; also
        ``None``) or a callable ``controller(x (n, q)) -> u (n, d)``. It acts on states in the
        target neighbourhood and in boxes whose policy entry is ``-1``.
    target_radius
        Target neighbourhood: by default the union of the target boxes ``model.target``; with a
        radius, the states with ``|x - x_eq| <= radius`` componentwise (periodic coordinates
        measured with wrap-around). A scalar or one value per dimension. With a radius the local
        controller acts on the union of both sets.
    store_trajectories
        How many full trajectories to keep (a seeded random subset of the initial states).
    exit
        ``"saturate"`` (default): clip non-periodic coordinates onto the domain after each step;
        ``"exit"``: a state leaving the domain is lost (frozen, never attracted); ``"both"``: the
        saturated run, with the same rollout read under the exit rule in its
        :attr:`~SimulationResult.exit_rule` (one rollout instead of two).
    engine
        ``"auto"`` (compiled map where the system is an RK4 flow and numba is installed),
        ``"compiled"`` or ``"numpy"``.
    quiet
        Turn the progress bar (shown on runs longer than a second) off.
    initial_states
        ``(n, q)`` finite states to start from instead of ``samples_per_box`` per box (a fixed
        set, comparable across partitions); ``samples_per_box`` is then unused, and
        :attr:`SimulationResult.attracted_by_box` is over the states starting in each box
        (NaN for a box none starts in).

    Returns
    -------
    SimulationResult
    """
    check_system(system)
    grid = _model_grid(model, system)
    given = _given_states(initial_states, grid.dim)
    S = check_int("samples_per_box", samples_per_box, minimum=1) if given is None else 1
    n_states = grid.n_boxes * S if given is None else given.shape[0]
    T = check_int("steps", steps, minimum=0)
    n_keep = check_int("store_trajectories", store_trajectories, minimum=0)
    check_memory(estimate_simulation(n_states, 1, T, min(n_keep, n_states), grid.dim),
                 "the simulation", "samples_per_box/steps", (S, T), f"{n_states} states, "
                 f"{T} steps", "Use fewer samples_per_box or steps")
    _check_simulation_exit(exit)
    seed = check_seed(seed)
    radius = check_radius(target_radius, grid.dim)
    law = _law(model, policy, system, local_controller, target_radius)
    x0, rng, keep = _initial_states(grid, S, seed, n_keep, given)
    spec = _RolloutSpec(system, grid.domain, T, law, _stepper(system, engine), keep, exit,
                        law.in_target, check_bool("quiet", quiet))
    run = _rollout(spec, x0, rng)
    start = None if given is None else grid.index(x0)
    return _Readout(law, x0, keep, S, T, seed, _target_text(model, radius),
                    start).result(run, exit)


def _given_states(states: object, q: int) -> np.ndarray | None:
    """The ``(n, q)`` finite initial states given to :func:`simulate` (a copy), or None."""
    if states is None:
        return None
    try:
        x = np.array(states, dtype=float)
    except (TypeError, ValueError):
        x = np.zeros((0, 0))
    if x.ndim != 2 or x.shape[1] != q or x.shape[0] == 0 or not np.all(np.isfinite(x)):
        raise InputError("initial_states", getattr(x, "shape", states),
                         f"Give a non-empty (n, {q}) array of finite states.")
    return x


def _initial_states(grid: Partition, S: int, seed: int | None, n_keep: int,
                    given: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.random.Generator, np.ndarray]:
    """The ``(N * S, q)`` initial states (box-major; or the ``given`` ones, wrapped into the
    domain), the true noise's stream and the sorted rows of the stored trajectories
    (independent streams spawned from ``SeedSequence(seed)``)."""
    if given is None:
        x0 = grid.sample_points(S, "random", seed).reshape(grid.n_boxes * S, grid.dim)
    else:
        x0 = grid.wrap(given)
    noise_seq, pick_seq = np.random.SeedSequence(seed).spawn(2)
    rng = np.random.default_rng(noise_seq)
    n = x0.shape[0]
    keep = np.sort(np.random.default_rng(pick_seq).choice(n, size=min(n_keep, n), replace=False))
    return x0, rng, keep


def _target_text(model: TransferModel, radius: np.ndarray | None) -> str:
    if radius is None:
        return f"union of the {model.target.size} target boxes"
    return f"|x - x_eq| <= {format_vector(radius)} componentwise (periodic: wrap-around)"


@dataclass(frozen=True)
class _Readout:
    """What turns a rollout of :func:`simulate` into its :class:`SimulationResult`: the law
    (whose ``in_target`` says who is attracted), the initial states, the stored rows, the
    settings and the description of the target neighbourhood."""

    law: FeedbackLaw
    x0: np.ndarray
    keep: np.ndarray
    samples_per_box: int
    steps: int
    seed: int | None
    target: str
    start_box: np.ndarray | None = None

    def result(self, run: _Run, exit: str) -> SimulationResult:
        """The result of ``run`` under ``exit`` (with ``"both"``: the saturated reading, the
        exit rule's in its ``exit_rule``)."""
        ex = run.exit_view  # _rollout reads the exit rule off the rollout exactly when "both"
        if ex is None:
            return self._reading(run, exit)
        return self._reading(run, "saturate", self._reading(ex, "exit"))

    def _reading(self, run: _Run, rule: str, exit_rule: SimulationResult | None = None
                 ) -> SimulationResult:
        S, n = self.samples_per_box, self.x0.shape[0]
        attracted = self.law.in_target(run.final) & ~run.lost
        return SimulationResult(
            attracted_fraction=float(attracted.mean()),
            attracted_over_time=run.counts / n,
            attracted_by_box=self._by_box(attracted),
            initial_states=self.x0,
            final_states=run.final,
            trajectories=run.traj,
            trajectory_boxes=self.keep // S if self.start_box is None
            else self.start_box[self.keep],
            steps=self.steps,
            samples_per_box=S,
            seed=self.seed,
            local_controller=self.law.description,
            attracted=attracted,
            lost=run.lost,
            trajectory_indices=self.keep,
            target=self.target,
            exit=rule,
            exit_rule=exit_rule,
        )


    def _by_box(self, attracted: np.ndarray) -> np.ndarray:
        """The fraction attracted of the states starting in each box (box-major per-box
        samples, or the given states' boxes; NaN where none starts)."""
        if self.start_box is None:
            return attracted.reshape(-1, self.samples_per_box).mean(axis=1)
        N = self.law.grid.n_boxes
        count = np.bincount(self.start_box, minlength=N).astype(float)
        hits = np.bincount(self.start_box, weights=attracted.astype(float), minlength=N)
        with np.errstate(invalid="ignore"):
            return hits / count


def _check_simulation_exit(exit: object) -> str:
    """An exit rule of :func:`simulate` (:data:`SIMULATION_EXIT_RULES`)."""
    if not isinstance(exit, str) or exit not in SIMULATION_EXIT_RULES:
        raise InputError("exit", exit, f"Use one of {SIMULATION_EXIT_RULES}: 'saturate' keeps "
                         "states on the domain's boundary, 'exit' loses a state that leaves, "
                         "'both' reads one rollout under both rules.")
    return exit


def trajectory(
    system: ControlledSystem,
    x0: np.ndarray | Sequence[float],
    steps: int = 100,
    policy: np.ndarray | Sequence[int] | Any | None = None,
    model: TransferModel | None = None,
    seed: int | None = 1,
    local_controller: str | LocalController | None = "lqr",
    target_radius: float | Sequence[float] | None = None,
    exit: str = "saturate",
    *,
    engine: str = "auto",
) -> np.ndarray:
    """One sample trajectory of the true system from ``x0``.

    With ``policy=None`` the loop is open: ``u = 0`` at every step (the uncontrolled system, as
    in the paper's open-loop comparison); ``model`` and ``local_controller`` are then unused.
    With a policy, the control law is the one of :func:`simulate` (``model`` is required). The
    stepping, wrapping and clipping code is the one :func:`simulate` uses.

    Parameters
    ----------
    system
        The true system.
    x0
        Initial state, shape ``(q,)``.
    steps
        Number of steps.
    policy, model, local_controller, target_radius, exit, engine
        As in :func:`simulate`.
    seed
        Seed of the noise stream.

    Returns
    -------
    numpy.ndarray
        ``(steps + 1, q)``; row 0 is ``x0`` (wrapped into the domain). A state lost under
        ``exit="exit"`` stays at its last value.
    """
    check_system(system)
    x = _one_state(system, x0)
    T = check_int("steps", steps, minimum=0)
    check_exit(exit)
    seed = check_seed(seed)
    grid, control = _trajectory_law(system, policy, model, local_controller, target_radius)
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[0])
    spec = _RolloutSpec(system, grid.domain, T, control, _stepper(system, engine),
                        np.zeros(1, dtype=np.int64), exit)
    return _rollout(spec, x[None, :], rng).traj[0]


def trajectory_costs(system: ControlledSystem, result: SimulationResult,
                     law: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """The closed-loop cost of each stored trajectory: ``sum_{t < T} c(x_t, law(x_t), xi)``
    with the commanded control ``law(x_t)`` and the nominal noise (the cost of the true
    system's path, comparable across partitions: it does not depend on the boxes).

    Parameters
    ----------
    system
        The system simulated.
    result
        A :class:`SimulationResult` (its stored trajectories; store every state with
        ``store_trajectories`` at least the number of initial states).
    law
        The feedback that drove it, e.g. ``lmc.controller(model, solution, system=system)``.

    Returns
    -------
    numpy.ndarray
        ``(n_stored,)``, in the order of the initial states (sorted
        :attr:`SimulationResult.trajectory_indices`).
    """
    traj = result.trajectories[np.argsort(result.trajectory_indices)]
    x = traj[:, :-1].reshape(-1, system.state_dim)
    c = system.stage_cost(x, law(x), system.nominal_noise)
    return np.asarray(c, dtype=float).reshape(traj.shape[0], -1).sum(axis=1)


def open_loop_trajectories(system: ControlledSystem, n_trajectories: int = 8, steps: int = 100,
                           seed: int = 0) -> np.ndarray:
    """``(n_trajectories, steps + 1, q)`` orbits of the uncontrolled (u = 0) true system from
    states drawn uniformly on the domain with ``default_rng(seed)``; orbit k is
    :func:`trajectory` with ``seed + k`` (what :func:`lmcontrol.plotting.plot_phase_portrait`
    overlays, given as its ``trajectories``)."""
    check_system(system)
    n = check_int("n_trajectories", n_trajectories, minimum=0)
    T = check_int("steps", steps, minimum=0)
    seed = check_int("seed", seed, minimum=0)
    dom = system.domain
    starts = dom.lower + np.random.default_rng(seed).random((n, system.state_dim)) * dom.span
    if n == 0:
        return np.zeros((0, T + 1, system.state_dim))
    return np.stack([trajectory(system, x0, T, seed=seed + k) for k, x0 in enumerate(starts)])


def _one_state(system: ControlledSystem, x0: Any) -> np.ndarray:
    """``x0`` as one finite ``(q,)`` state, or an error naming it."""
    q = system.state_dim
    try:
        x = np.asarray(x0, dtype=float)
    except (TypeError, ValueError):
        raise InputError("x0", x0, f"Give one finite initial state of shape ({q},).") from None
    if x.shape != (q,) or not np.all(np.isfinite(x)):
        raise InputError("x0", x, f"Give one finite initial state of shape ({q},).")
    return x


def _trajectory_law(system: ControlledSystem, policy: Any, model: TransferModel | None,
                    local_controller: str | LocalController | None,
                    target_radius: float | Sequence[float] | None
                    ) -> tuple[Partition, Callable[[np.ndarray], np.ndarray]]:
    """The grid and the law of :func:`trajectory`: u = 0 without a policy (on the model's grid,
    else one box of the domain), else the law of :func:`simulate`."""
    if policy is not None:
        if model is None:
            raise InputError("model", None, "Pass the TransferModel the policy was computed on.")
        grid = _model_grid(model, system)
        return grid, _law(model, policy, system, local_controller, target_radius)
    own = None if model is None else model_partition(model)
    if own is not None:
        grid = own
    else:
        grid = BoxGrid.from_domain(system.domain, (1,) * system.state_dim)
    zeros = np.zeros((1, system.control_dim))

    def zero_control(z: np.ndarray) -> np.ndarray:
        return np.broadcast_to(zeros, (z.shape[0], zeros.shape[1]))

    return grid, zero_control


def _stepper(system: ControlledSystem, engine: str
             ) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """The map ``(x, u, xi) -> x_next`` of the chosen engine; it returns a new array, which
    the caller may change in place."""
    check_choice("engine", engine, ENGINES)
    flow = system.flow
    can = flow is not None and kernels.numba_available()
    if engine == "compiled" and not can:
        raise InputError("engine", engine, "The compiled engine needs numba and a system built "
                         "from a vector field (ControlledSystem.from_vector_field); use "
                         "engine='numpy' or 'auto'.", problem="compiled engine unavailable")
    if engine == "numpy" or flow is None or not can:
        def numpy_step(x: np.ndarray, u: np.ndarray, xi: np.ndarray) -> np.ndarray:
            # copies both ways: the user's step never holds the rollout's own arrays
            return np.array(system.step(x.copy(), u, xi), dtype=float)

        return numpy_step

    def compiled(x: np.ndarray, u: np.ndarray, xi: np.ndarray) -> np.ndarray:
        return kernels.flow_points(flow.vector_field, x, u, xi, flow.dt, flow.substeps)

    return compiled


# ====================================================================== the stepping helper
@dataclass(frozen=True)
class _RolloutSpec:
    """One rollout: ``x <- settle(step(x, control(x), xi))`` on ``domain`` for ``steps`` steps
    under the rule ``exit`` (``"both"``: saturated, with the exit rule read off it), storing the
    trajectories of the rows ``keep`` and, with ``inside`` (the target neighbourhood's
    indicator), the number of states inside at each step."""

    system: ControlledSystem
    domain: Any
    steps: int
    control: Callable[[np.ndarray], np.ndarray]
    step: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
    keep: np.ndarray
    exit: str = "saturate"
    inside: Callable[[np.ndarray], np.ndarray] | None = None
    quiet: bool = True


@dataclass
class _Run:
    """What a rollout returns: the final states, the lost mask, the number of states inside the
    target neighbourhood at each step (``(steps + 1,)``, zeros without ``inside``), the stored
    trajectories ``(len(keep), steps + 1, q)``, and with ``exit="both"`` the same rollout read
    under the exit rule (``exit_view``)."""

    final: np.ndarray
    lost: np.ndarray
    counts: np.ndarray
    traj: np.ndarray
    exit_view: _Run | None = None


class _ExitView:
    """The exit rule read off a saturated rollout (``exit="both"``).

    Until a state first leaves the domain both rules move it alike (the noise is drawn for
    every state at every step, and a state inside the domain is not changed by clipping);
    the exit rule then freezes it where it was and never counts it again. So this keeps, per
    state, whether it has left and where it was when it did.
    """

    def __init__(self, x: np.ndarray, keep: np.ndarray, steps: int) -> None:
        self.left = np.zeros(x.shape[0], dtype=bool)
        self.frozen = np.empty_like(x)
        self.counts = np.zeros(steps + 1)
        self.traj = np.empty((keep.size, steps + 1, x.shape[1]))

    def leave(self, rows: np.ndarray, x: np.ndarray) -> None:
        """States ``rows`` (still on the domain under the exit rule) leave now, from ``x``."""
        rows = rows[~self.left[rows]]
        self.frozen[rows] = x[rows]
        self.left[rows] = True

    def record(self, t: int, x: np.ndarray, lost: np.ndarray, keep: np.ndarray,
               inside: np.ndarray | None) -> None:
        """Step t's stored trajectories and count (``lost``: the saturated run's lost mask;
        ``inside``: whether each state is in the target neighbourhood)."""
        self.traj[:, t] = np.where(self.left[keep, None], self.frozen[keep], x[keep])
        if inside is not None:
            self.counts[t] = np.count_nonzero(inside & ~lost & ~self.left)

    def states(self, x: np.ndarray) -> np.ndarray:
        """The exit rule's states, given the saturated run's ``x``."""
        return np.where(self.left[:, None], self.frozen, x)


class _Loop:
    """The changing state of a rollout: the states ``x`` (moved in place), the lost mask, the
    counts, the stored trajectories and, with ``exit="both"``, the exit rule's view."""

    def __init__(self, spec: _RolloutSpec, x0: np.ndarray) -> None:
        n, q = x0.shape
        dom = spec.domain
        self.spec = spec
        self.x = dom.confine(dom.wrap(x0))
        self.lost = np.zeros(n, dtype=bool)
        self.counts = np.zeros(spec.steps + 1)
        self.traj = np.empty((spec.keep.size, spec.steps + 1, q))
        self.view = _ExitView(self.x, spec.keep, spec.steps) if spec.exit == "both" else None

    def record(self, t: int) -> None:
        """Store step t's trajectories and in-target counts (of both rules with a view)."""
        x, keep, inside = self.x, self.spec.keep, self.spec.inside
        self.traj[:, t] = x[keep]
        mask = inside(x) if inside is not None else None
        if mask is not None:
            self.counts[t] = np.count_nonzero(mask & ~self.lost)
        if self.view is not None:
            self.view.record(t, x, self.lost, keep, mask)

    def advance(self, rng: np.random.Generator) -> None:
        """One step of every state not lost (the noise is drawn for all of them)."""
        spec, x, lost = self.spec, self.x, self.lost
        n, q = x.shape
        saturate = spec.exit != "exit"
        xi = spec.system.noise.sample(rng, n)  # drawn for every state, so streams stay aligned
        everyone = not lost.any()  # then no copies of the states: all of them step
        active = np.arange(n) if everyone else np.nonzero(~lost)[0]
        if not active.size:
            return
        xa = x if everyone else x[active]
        u = np.asarray(spec.control(xa), dtype=float).reshape(active.size,
                                                              spec.system.control_dim)
        y = np.asarray(spec.step(xa, u, xi if everyone else xi[active]), dtype=float)
        if y.shape != (active.size, q):
            raise InputError("system.step", y.shape,
                             f"step must return an array of shape (n, {q}).")
        code = spec.domain.settle(y, saturate)  # in place: the stepper's array is ours
        if self.view is not None:  # finite and off the domain: lost under the exit rule
            self.view.leave(active[code == 1], x)
        bad = code != 0 if not saturate else code == 2
        if everyone and not bad.any():
            x[...] = y
        else:
            x[active[~bad]] = y[~bad]
            lost[active[bad]] = True

    def run(self) -> _Run:
        """The rollout's outcome (with the exit rule's reading where there is a view)."""
        out = _Run(self.x, self.lost, self.counts, self.traj)
        if self.view is not None:
            v = self.view
            out.exit_view = _Run(v.states(self.x), self.lost | v.left, v.counts, v.traj)
        return out


def _rollout(spec: _RolloutSpec, x0: np.ndarray, rng: np.random.Generator) -> _Run:
    """Iterate ``x <- wrap/clip(step(x, control(x), xi))`` for all states at once (see
    :class:`_RolloutSpec` and :class:`_Run`)."""
    loop = _Loop(spec, x0)
    loop.record(0)
    bar = progress(total=spec.steps, desc="closed loop", unit="step", disable=spec.quiet)
    try:
        for t in range(1, spec.steps + 1):
            loop.advance(rng)
            loop.record(t)
            bar.update(1)
    finally:
        bar.close()
    return loop.run()


# ====================================================================== helpers
def _law(model: TransferModel, policy: Any, system: ControlledSystem,
         local: str | LocalController | None,
         target_radius: float | Sequence[float] | None) -> FeedbackLaw:
    """The feedback law of :func:`lmcontrol.controller` for this simulation (a Solution of
    another model is refused, naming ``policy``)."""
    check_same_model(model, policy, "policy")
    if getattr(policy, "status", None) is not None and not policy.status.has_solution:
        raise InputError("policy", f"a Solution with status {policy.status}",
                         "This solution has no certified policy; simulate a policy array "
                         "explicitly if you mean to (e.g. sol.policy).",
                         problem="no certified policy")
    return controller(model, policy, local, system=system, target_radius=target_radius,
                      allow_unproved=True, local_name="local_controller")


def _model_grid(model: Any, system: ControlledSystem) -> Partition:
    """The model's partition (:func:`~lmcontrol.model.partition.model_partition`), checked
    against the system."""
    if not isinstance(model, TransferModel):
        raise InputError("model", type(model).__name__,
                         "Pass the lmcontrol.TransferModel the policy was computed on.")
    grid = model_partition(model)
    if grid is None:
        raise InputError("model", "model without a grid",
                         "Simulation needs the box grid to read the policy; build the model "
                         "with lmcontrol.discretize (TransferModel.from_matrices has no grid).",
                         problem="the model has no grid")
    if grid.dim != system.state_dim:
        raise InputError("model", grid.dim,
                         f"The model's grid has dimension {grid.dim} but the system's "
                         f"state has {system.state_dim}; pass the matching model.")
    if model.controls.shape[1] != system.control_dim:
        raise InputError("model", model.controls.shape,
                         f"The model's controls have dimension {model.controls.shape[1]}, the "
                         f"system's {system.control_dim}; pass the matching model.")
    if grid.domain != system.domain:
        raise InputError("system", system.name,
                         "The system's domain differs from the domain the model's grid covers; "
                         "simulate the system the model was discretized from.",
                         problem="domain mismatch")
    return grid
