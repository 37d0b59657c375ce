"""Closed-loop time-domain simulation of a discretized policy (the paper's section 5 check).

The paper validates its optimal policy by "time domain simulation with eight initial conditions
in each box iterated over 100 time steps" and reports the percentage of initial conditions
attracted to the origin. :func:`simulate` does exactly that, on the *true* system (continuous
state, true noise law), with the box-wise policy read off the partition:

* outside the target set the control of the state's current box is applied,
  ``u = model.controls[policy[box]]``;
* inside the target set (where the LP policy is undefined, ``-1``) a *local controller* takes
  over; by default a saturated LQR law designed on the linearization at the equilibrium
  (:func:`lqr_gain`, :class:`LQRController`).

Conventions
-----------
* A local controller is any callable ``controller(x) -> u`` mapping states ``(n, q)`` to
  controls ``(n, d)`` (the type alias :data:`LocalController`).
* Periodic coordinates are wrapped back into the domain after each step; a non-periodic
  coordinate that leaves the domain is clipped onto its boundary (``exit="saturate"``, the
  default, the same rule as :func:`lmcontrol.discretize`), or, with ``exit="exit"``, the state is
  *lost*: it is frozen where it left and never counts as attracted. A state whose image is not
  finite is lost under either rule.
* Random streams: the initial states are ``model.grid.sample_points(S, "random", seed)``; the
  true noise and the choice of stored trajectories use independent streams spawned from
  ``numpy.random.SeedSequence(seed)``, so the same seed reproduces a run exactly.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg

from .errors import InputError
from .partition import BoxGrid
from .systems.base import ControlledSystem
from .transfer import TransferModel

__all__ = [
    "LocalController",
    "LQRController",
    "SimulationResult",
    "linearize",
    "lqr_controller",
    "lqr_gain",
    "simulate",
    "trajectory",
]

#: A local controller: ``controller(x) -> u`` with ``x`` of shape ``(n, q)`` and ``u`` ``(n, d)``.
LocalController = Callable[[np.ndarray], np.ndarray]

_EXIT_RULES = ("saturate", "exit")


# ====================================================================== linearization and LQR
def linearize(system: ControlledSystem, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians ``(A, B)`` of ``system.step`` at the equilibrium, u = 0, nominal noise.

    Central differences with absolute step ``eps`` in every state and control coordinate;
    periodic coordinates are *not* wrapped (the step is small). When the system carries an
    attribute ``linearization = (A, B)`` that is not None, it is returned instead.

    Parameters
    ----------
    system
        The controlled system.
    eps
        Finite-difference step (positive).

    Returns
    -------
    tuple of numpy.ndarray
        ``A`` of shape ``(q, q)`` and ``B`` of shape ``(q, d)``.
    """
    _check_system(system)
    q, d = system.state_dim, system.control_dim
    given = getattr(system, "linearization", None)
    if given is not None:
        A, B = (np.asarray(M, dtype=float) for M in given)
        if A.shape != (q, q) or B.shape != (q, d):
            raise InputError("system.linearization", (A.shape, B.shape),
                             f"Give (A, B) with shapes ({q}, {q}) and ({q}, {d}).")
        return A, B
    if not (np.isfinite(eps) and eps > 0):
        raise InputError("eps", eps, "Give a positive finite-difference step, e.g. 1e-6.")
    x0 = system.equilibrium
    xi0 = np.asarray(system.nominal_noise, dtype=float).reshape(1, system.noise.dim)
    # one vectorized call: +-eps along each state and each control coordinate
    dx = np.concatenate([np.eye(q), -np.eye(q), np.zeros((2 * d, q))]) * eps
    du = np.concatenate([np.zeros((2 * q, d)), np.eye(d), -np.eye(d)]) * eps
    n = 2 * q + 2 * d
    Y = np.asarray(system.step(x0 + dx, du, np.repeat(xi0, n, axis=0)), dtype=float)
    if Y.shape != (n, q) or not np.all(np.isfinite(Y)):
        raise InputError("system.step", Y.shape,
                         f"step must return finite values of shape (n, {q}) near the "
                         "equilibrium.")
    A = (Y[:q] - Y[q:2 * q]).T / (2 * eps)
    B = (Y[2 * q:2 * q + d] - Y[2 * q + d:]).T / (2 * eps)
    return A, B


def lqr_gain(
    system: ControlledSystem,
    Q: np.ndarray | float | None = None,
    R: np.ndarray | float | None = None,
    eps: float = 1e-6,
) -> np.ndarray:
    """Discrete-time LQR gain of the linearization at the equilibrium.

    With ``(A, B) = linearize(system, eps)`` and ``P`` the stabilizing solution of the
    discrete algebraic Riccati equation (:func:`scipy.linalg.solve_discrete_are`),
    ``K = (R + B' P B)^{-1} B' P A`` and the law is ``u = -K (x - x_eq)``.

    Parameters
    ----------
    system
        The controlled system.
    Q, R
        State and control weights: ``(q, q)`` / ``(d, d)`` matrices, 1-d diagonals or scalars
        (times the identity). Default: identity, matching the cost ``x^2 + xdot^2 + u^2``.
    eps
        Finite-difference step of :func:`linearize`.

    Returns
    -------
    numpy.ndarray
        ``K`` of shape ``(d, q)``.
    """
    A, B = linearize(system, eps)
    q, d = B.shape
    Qm = _weight("Q", Q, q)
    Rm = _weight("R", R, d)
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Qm, Rm)
    except (np.linalg.LinAlgError, ValueError) as e:
        raise InputError(
            "system", system.name,
            "The linearization at the equilibrium admits no stabilizing LQR solution (is it "
            "stabilizable?). Pass local_controller='zero' or your own callable.",
            problem=f"the Riccati equation failed ({e})",
        ) from e
    return np.linalg.solve(Rm + B.T @ P @ B, B.T @ P @ A)


@dataclass(frozen=True)
class LQRController:
    """The saturated linear law ``u = clip(-K (x - x_eq), u_min, u_max)``.

    Differences ``x - x_eq`` in periodic coordinates are taken with wrap-around (the shortest
    signed angle), so the law is continuous across ``-pi = pi``.

    Attributes
    ----------
    K
        ``(d, q)`` gain.
    equilibrium
        ``(q,)`` equilibrium.
    u_min, u_max
        ``(d,)`` saturation bounds.
    lower, upper, periodic
        Domain bounds and periodic flags, used for the wrap-around difference.
    """

    K: np.ndarray
    equilibrium: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    periodic: np.ndarray

    def __call__(self, x: np.ndarray) -> np.ndarray:
        e = _wrapped_difference(np.asarray(x, dtype=float), self.equilibrium, self.lower,
                                self.upper, self.periodic)
        return np.clip(-e @ self.K.T, self.u_min, self.u_max)

    @property
    def description(self) -> str:
        gain = np.array2string(self.K, precision=4, separator=", ")
        return (f"saturated LQR u = clip(-K (x - x_eq), {_fmt(self.u_min)}, {_fmt(self.u_max)}), "
                f"K = {gain}")

    def __repr__(self) -> str:
        return f"LQRController({self.description})"


def lqr_controller(
    system: ControlledSystem,
    Q: np.ndarray | float | None = None,
    R: np.ndarray | float | None = None,
    eps: float = 1e-6,
    controls: np.ndarray | None = None,
) -> LQRController:
    """The default local controller: :func:`lqr_gain`, saturated to the control bounds.

    The bounds are ``controls.min(axis=0)`` and ``controls.max(axis=0)`` of ``controls``
    (default: ``system.controls``).
    """
    K = lqr_gain(system, Q, R, eps)
    c = system.controls if controls is None else np.asarray(controls, dtype=float)
    c = c.reshape(c.shape[0], -1)
    dom = system.domain
    return LQRController(K, system.equilibrium.copy(), c.min(axis=0), c.max(axis=0),
                         dom.lower.copy(), dom.upper.copy(), dom.periodic.copy())


# ====================================================================== results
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
) -> SimulationResult:
    """Simulate the closed loop from ``samples_per_box`` random initial states in every box.

    Parameters
    ----------
    system
        The true system (its map and its true noise sampler are used).
    model
        The :class:`~lmcontrol.TransferModel` the policy was computed on; it must have a grid.
    policy
        ``(N,)`` integer control indices into ``model.controls``, ``-1`` on target boxes (an
        object with a ``policy`` attribute, such as :class:`lmcontrol.solution.Solution`, is
        accepted too). An entry of ``-1`` *outside* the target means "use the local controller
        in this box" too, so a policy of all ``-1`` applies the local controller everywhere.
    samples_per_box
        Initial states per box ``S`` (8 in the paper), drawn by
        ``model.grid.sample_points(S, "random", seed)``; target boxes are included.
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
        ``"exit"``: a state leaving the domain is lost (frozen, never attracted).

    Returns
    -------
    SimulationResult
    """
    _check_system(system)
    grid = _model_grid(model, system)
    pol = _check_policy(policy, model)
    S = _nonneg_int("samples_per_box", samples_per_box, minimum=1)
    T = _nonneg_int("steps", steps)
    n_keep = _nonneg_int("store_trajectories", store_trajectories)
    _check_exit(exit)
    radius = _check_radius(target_radius, grid.dim)
    controller, description = _local_controller(local_controller, system, model.controls)

    N, q = grid.n_boxes, grid.dim
    x0 = grid.sample_points(S, "random", seed).reshape(N * S, q)
    noise_seq, pick_seq = np.random.SeedSequence(seed).spawn(2)
    rng = np.random.default_rng(noise_seq)
    n = x0.shape[0]
    n_keep = min(n_keep, n)
    keep = np.sort(np.random.default_rng(pick_seq).choice(n, size=n_keep, replace=False))

    target_mask = np.zeros(N, dtype=bool)
    target_mask[model.target] = True
    in_radius = _radius_test(radius, system.equilibrium, grid)

    def inside(x: np.ndarray) -> np.ndarray:
        if in_radius is not None:
            return in_radius(x)
        return target_mask[grid.index(x)]

    control = _closed_loop_control(grid, model.controls, pol, target_mask, in_radius, controller,
                                   system.control_dim)
    final, lost, inside_counts, traj = _rollout(system, grid, x0, T, control, rng, exit,
                                                inside, keep)
    attracted = inside(final) & ~lost
    by_box = attracted.reshape(N, S).mean(axis=1)
    if radius is None:
        target_text = f"union of the {model.target.size} target boxes"
    else:
        target_text = f"|x - x_eq| <= {_fmt(radius)} componentwise (periodic: wrap-around)"
    return SimulationResult(
        attracted_fraction=float(attracted.mean()),
        attracted_over_time=inside_counts / n,
        attracted_by_box=by_box,
        initial_states=x0,
        final_states=final,
        trajectories=traj,
        trajectory_boxes=keep // S,
        steps=T,
        samples_per_box=S,
        seed=seed,
        local_controller=description,
        attracted=attracted,
        lost=lost,
        trajectory_indices=keep,
        target=target_text,
        exit=exit,
    )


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
    policy, model, local_controller, target_radius, exit
        As in :func:`simulate`.
    seed
        Seed of the noise stream.

    Returns
    -------
    numpy.ndarray
        ``(steps + 1, q)``; row 0 is ``x0`` (wrapped into the domain). A state lost under
        ``exit="exit"`` stays at its last value.
    """
    _check_system(system)
    q = system.state_dim
    x = np.asarray(x0, dtype=float)
    if x.shape != (q,) or not np.all(np.isfinite(x)):
        raise InputError("x0", x, f"Give one finite initial state of shape ({q},).")
    T = _nonneg_int("steps", steps)
    _check_exit(exit)
    if policy is None:
        if model is not None and model.grid is not None:
            grid = model.grid
        else:
            dom = system.domain
            grid = BoxGrid(dom.lower, dom.upper, (1,) * q, dom.periodic)
        zeros = np.zeros((1, system.control_dim))

        def control(z: np.ndarray) -> np.ndarray:
            return np.broadcast_to(zeros, (z.shape[0], zeros.shape[1]))
    else:
        if model is None:
            raise InputError("model", None, "Pass the TransferModel the policy was computed on.")
        grid = _model_grid(model, system)
        pol = _check_policy(policy, model)
        radius = _check_radius(target_radius, q)
        controller, _ = _local_controller(local_controller, system, model.controls)
        target_mask = np.zeros(grid.n_boxes, dtype=bool)
        target_mask[model.target] = True
        control = _closed_loop_control(grid, model.controls, pol, target_mask,
                                       _radius_test(radius, system.equilibrium, grid),
                                       controller, system.control_dim)
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[0])
    *_, traj = _rollout(system, grid, x[None, :], T, control, rng, exit, None,
                        np.zeros(1, dtype=np.int64))
    return traj[0]


# ====================================================================== the stepping helper
def _rollout(
    system: ControlledSystem,
    grid: BoxGrid,
    x0: np.ndarray,
    steps: int,
    control: Callable[[np.ndarray], np.ndarray],
    rng: np.random.Generator,
    exit: str,
    inside: Callable[[np.ndarray], np.ndarray] | None,
    keep: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Iterate ``x <- wrap/clip(step(x, control(x), xi))`` for all states at once.

    Returns the final states, the lost mask, the number of states inside the target
    neighbourhood at each step (``(steps + 1,)``, zeros when ``inside`` is None) and the
    trajectories of the rows ``keep``, ``(len(keep), steps + 1, q)``.
    """
    n, q = x0.shape
    d = system.control_dim
    x = _confine(grid.wrap(x0), grid)
    lost = np.zeros(n, dtype=bool)
    counts = np.zeros(steps + 1)
    traj = np.empty((keep.size, steps + 1, q))
    traj[:, 0] = x[keep]
    if inside is not None:
        counts[0] = np.count_nonzero(inside(x) & ~lost)
    for t in range(1, steps + 1):
        xi = system.noise.sample(rng, n)  # drawn for every state, so streams stay aligned
        active = np.nonzero(~lost)[0]
        if active.size:
            xa = x[active]
            u = np.asarray(control(xa), dtype=float).reshape(active.size, d)
            y = np.asarray(system.step(xa, u, xi[active]), dtype=float)
            if y.shape != (active.size, q):
                raise InputError("system.step", y.shape,
                                 f"step must return an array of shape (n, {q}).")
            y = grid.wrap(y)
            bad = ~np.all(np.isfinite(y), axis=1)
            if exit == "exit":
                bad |= ~grid.contains(y)
            else:
                y = _confine(y, grid)
            good = ~bad
            x[active[good]] = y[good]
            lost[active[bad]] = True
        traj[:, t] = x[keep]
        if inside is not None:
            counts[t] = np.count_nonzero(inside(x) & ~lost)
    return x, lost, counts, traj


def _closed_loop_control(
    grid: BoxGrid,
    controls: np.ndarray,
    policy: np.ndarray,
    target_mask: np.ndarray,
    in_radius: Callable[[np.ndarray], np.ndarray] | None,
    controller: LocalController,
    d: int,
) -> Callable[[np.ndarray], np.ndarray]:
    """The feedback ``x -> u``: box policy outside the target, local controller inside."""

    def control(x: np.ndarray) -> np.ndarray:
        box = grid.index(x)
        a = policy[box]
        local = target_mask[box] | (a < 0)
        if in_radius is not None:
            local |= in_radius(x)
        u = controls[np.where(local, 0, a)].copy()
        if local.any():
            ul = np.asarray(controller(x[local]), dtype=float)
            k = int(local.sum())
            if ul.size != k * d:
                raise InputError("local_controller", ul.shape,
                                 f"The local controller must map states (n, {grid.dim}) to "
                                 f"controls (n, {d}); it returned shape {ul.shape} for n = {k}.")
            u[local] = ul.reshape(k, d)
        return u

    return control


# ====================================================================== helpers
def _wrapped_difference(x: np.ndarray, x_eq: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                        periodic: np.ndarray) -> np.ndarray:
    e = x - x_eq
    if np.any(periodic):
        span = (upper - lower)[periodic]
        e[..., periodic] = np.mod(e[..., periodic] + 0.5 * span, span) - 0.5 * span
    return e


def _confine(x: np.ndarray, grid: BoxGrid) -> np.ndarray:
    """Clip non-periodic coordinates onto the domain (periodic ones are already wrapped)."""
    free = ~grid.periodic
    if free.any():
        x[:, free] = np.clip(x[:, free], grid.lower[free], grid.upper[free])
    return x


def _radius_test(radius: np.ndarray | None, x_eq: np.ndarray,
                 grid: BoxGrid) -> Callable[[np.ndarray], np.ndarray] | None:
    if radius is None:
        return None

    def test(x: np.ndarray) -> np.ndarray:
        e = _wrapped_difference(np.asarray(x, dtype=float), x_eq, grid.lower, grid.upper,
                                grid.periodic)
        return np.all(np.abs(e) <= radius, axis=1)

    return test


def _local_controller(spec: str | LocalController | None, system: ControlledSystem,
                      controls: np.ndarray) -> tuple[LocalController, str]:
    if spec is None or (isinstance(spec, str) and spec.lower() == "zero"):
        d = system.control_dim

        def zero(x: np.ndarray) -> np.ndarray:
            return np.zeros((x.shape[0], d))

        return zero, "zero (u = 0)"
    if isinstance(spec, str):
        if spec.lower() != "lqr":
            raise InputError("local_controller", spec,
                             "Use 'lqr', 'zero' or a callable controller(x (n, q)) -> u (n, d).")
        ctrl = lqr_controller(system, controls=controls)
        return ctrl, ctrl.description
    if not callable(spec):
        raise InputError("local_controller", spec,
                         "Use 'lqr', 'zero' or a callable controller(x (n, q)) -> u (n, d).")
    text = getattr(spec, "description", None) or getattr(spec, "__name__", None) or repr(spec)
    return spec, f"user callable {text}"


def _check_system(system: Any) -> None:
    if not isinstance(system, ControlledSystem):
        raise InputError("system", type(system).__name__, "Pass an lmcontrol ControlledSystem.")


def _model_grid(model: Any, system: ControlledSystem) -> BoxGrid:
    if not isinstance(model, TransferModel):
        raise InputError("model", type(model).__name__,
                         "Pass the lmcontrol.TransferModel the policy was computed on.")
    if model.grid is None:
        raise InputError("model", "model without a grid",
                         "Simulation needs the box grid to read the policy; build the model "
                         "with lmcontrol.discretize (TransferModel.from_matrices has no grid).",
                         problem="the model has no grid")
    if model.grid.dim != system.state_dim:
        raise InputError("model", model.grid.dim,
                         f"The model's grid has dimension {model.grid.dim} but the system's "
                         f"state has {system.state_dim}; pass the matching model.")
    if model.controls.shape[1] != system.control_dim:
        raise InputError("model", model.controls.shape,
                         f"The model's controls have dimension {model.controls.shape[1]}, the "
                         f"system's {system.control_dim}; pass the matching model.")
    return model.grid


def _check_policy(policy: Any, model: TransferModel) -> np.ndarray:
    if policy is not None and not isinstance(policy, np.ndarray | list | tuple):
        inner = getattr(policy, "policy", None)
        if inner is not None:
            policy = inner
    if policy is None:
        raise InputError("policy", None,
                         "Pass an (N,) array of control indices (-1 on target boxes); for the "
                         "local controller everywhere pass np.full(N, -1).")
    arr = np.asarray(policy)
    N, M = model.n_boxes, model.n_controls
    if arr.shape != (N,):
        raise InputError("policy", arr, f"Give one control index per box: shape ({N},).",
                         problem="wrong length")
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.integer)
                                 or np.issubdtype(arr.dtype, np.floating)):
        raise InputError("policy", arr, "Give integer control indices.")
    if np.issubdtype(arr.dtype, np.floating):
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            raise InputError("policy", arr, "Give integer control indices.",
                             problem="non-integer entries")
    pol = arr.astype(np.int64)
    bad = np.nonzero((pol < -1) | (pol >= M))[0]
    if bad.size:
        i = int(bad[0])
        raise InputError("policy", int(pol[i]),
                         f"Control indices must lie in 0..{M - 1} (or -1 for the local "
                         f"controller); box {i} is out of range.", problem="index out of range")
    return pol


def _check_exit(exit: str) -> None:
    if exit not in _EXIT_RULES:
        raise InputError("exit", exit, f"Use one of {_EXIT_RULES}.")


def _check_radius(radius: Any, q: int) -> np.ndarray | None:
    if radius is None:
        return None
    try:
        r = np.broadcast_to(np.asarray(radius, dtype=float), (q,)).copy()
    except (ValueError, TypeError):
        raise InputError("target_radius", radius,
                         f"Give a scalar or {q} nonnegative half-widths.") from None
    if not np.all(np.isfinite(r)) or np.any(r < 0):
        raise InputError("target_radius", radius, "Give finite, nonnegative half-widths.")
    return r


def _nonneg_int(name: str, value: Any, minimum: int = 0) -> int:
    ok = isinstance(value, int | np.integer) and not isinstance(value, bool)
    if not ok or int(value) < minimum:
        raise InputError(name, value, f"Give an integer >= {minimum}.")
    return int(value)


def _weight(name: str, W: Any, k: int) -> np.ndarray:
    if W is None:
        return np.eye(k)
    arr = np.asarray(W, dtype=float)
    if arr.ndim == 0:
        arr = float(arr) * np.eye(k)
    elif arr.ndim == 1 and arr.size == k:
        arr = np.diag(arr)
    if arr.shape != (k, k) or not np.all(np.isfinite(arr)):
        raise InputError(name, arr, f"Give a ({k}, {k}) matrix, {k} diagonal entries or a scalar.")
    return arr


def _fmt(v: np.ndarray) -> str:
    v = np.atleast_1d(v)
    text = ", ".join(f"{float(t):g}" for t in v)
    return text if v.size == 1 else f"[{text}]"
