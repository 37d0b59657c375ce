"""Stochastic controlled maps ``x' = T(x, u, xi)`` and their noise models."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ...errors import InputError
from ..grid import Domain
from .integrate import RK4Flow, VectorField, check_vector_field

__all__ = [
    "NoiseModel",
    "ControlledSystem",
    "QuadraticCost",
    "uniform_noise",
    "bernoulli_noise",
    "deterministic_noise",
    "discrete_noise",
]

StepFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
CostFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
Sampler = Callable[[np.random.Generator, int], np.ndarray]


@dataclass(frozen=True, init=False)
class NoiseModel:
    """The noise xi: quantized values for the discretization, a sampler for simulation.

    Parameters
    ----------
    values
        ``(L, p)`` quantized values xi^l used to build the Ulam matrices.
    probs
        ``(L,)`` probabilities v^l, nonnegative, summing to one.
    sampler
        ``sampler(rng, n) -> (n, p)`` draws the *true* noise (continuous or Bernoulli) used in
        closed-loop simulation. Defaults to drawing from the quantized distribution.
    name
        Short description shown in reports.
    """

    # the constructor takes sequences; the fields hold the validated (L, p) and (L,) arrays
    values: np.ndarray
    probs: np.ndarray
    sampler: Sampler | None
    name: str

    def __init__(self, values: np.ndarray | Sequence[float] | Sequence[Sequence[float]],
                 probs: np.ndarray | Sequence[float], sampler: Sampler | None = None,
                 name: str = "discrete") -> None:
        object.__setattr__(self, "sampler", sampler)
        object.__setattr__(self, "name", name)
        values = np.asarray(values, dtype=float)
        if values.ndim == 1:
            values = values[:, None]
        probs = np.atleast_1d(np.asarray(probs, dtype=float))
        if values.ndim != 2 or values.shape[0] == 0 or probs.shape != (values.shape[0],):
            raise InputError(
                "probs", probs,
                f"Give one probability per noise value ({values.shape[0]} values).",
            )
        if not np.all(np.isfinite(values)):
            raise InputError("values", values, "Noise values must be finite.")
        if np.any(probs < 0) or not np.all(np.isfinite(probs)):
            raise InputError("probs", probs, "Probabilities must be finite and nonnegative.",
                             problem="negative probability")
        if abs(probs.sum() - 1.0) > 1e-9:
            raise InputError("probs", float(probs.sum()),
                             "Probabilities must sum to one; normalise them.",
                             problem="probabilities do not sum to one")
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "probs", probs)

    @property
    def n_values(self) -> int:
        """Number L of quantized values."""
        return self.values.shape[0]

    @property
    def dim(self) -> int:
        """Dimension p of the noise."""
        return self.values.shape[1]

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Draw ``n`` samples of the true noise, shape ``(n, p)``."""
        if self.sampler is not None:
            out = np.asarray(self.sampler(rng, n), dtype=float)
            return out.reshape(n, self.dim)
        idx = rng.choice(self.n_values, size=n, p=self.probs)
        return self.values[idx]


def _mean_noise(noise: NoiseModel) -> np.ndarray:
    """``sum_l v^l xi^l``, shape ``(p,)``: the default nominal noise of a system."""
    return noise.probs @ noise.values


def discrete_noise(values: Sequence[float] | np.ndarray, probs: Sequence[float] | np.ndarray,
                   name: str = "discrete") -> NoiseModel:
    """A noise that takes finitely many values; simulation draws from the same distribution."""
    return NoiseModel(values, probs, None, name)


def uniform_noise(low: float, high: float, n_values: int = 10) -> NoiseModel:
    """Uniform noise on ``[low, high]``, quantized into ``n_values`` equally spaced values.

    The interval is cut into ``n_values`` cells of equal width; the quantized values are the
    cell midpoints, each with probability ``1 / n_values`` (the midpoint rule for the uniform
    law). The paper's "divided into 10 uniformly spaced discrete values" is ``n_values=10``.
    Simulation draws from the continuous uniform law.
    """
    if not (np.isfinite(low) and np.isfinite(high)) or low > high:
        raise InputError("low/high", (low, high), "Give finite bounds with low <= high.")
    if int(n_values) != n_values or n_values < 1:
        raise InputError("n_values", n_values, "Give a positive integer number of values.")
    n = int(n_values)
    edges = np.linspace(low, high, n + 1)
    mids = 0.5 * (edges[:-1] + edges[1:])

    def sampler(rng: np.random.Generator, k: int) -> np.ndarray:
        return rng.uniform(low, high, size=(k, 1))

    return NoiseModel(mids[:, None], np.full(n, 1.0 / n), sampler, f"uniform[{low:g}, {high:g}]")


def bernoulli_noise(p: float) -> NoiseModel:
    """Bernoulli noise: 1 with probability ``p``, 0 with probability ``1 - p``."""
    if not (0.0 <= p <= 1.0):
        raise InputError("p", p, "Give a probability in [0, 1].")

    def sampler(rng: np.random.Generator, k: int) -> np.ndarray:
        return (rng.random((k, 1)) < p).astype(float)

    return NoiseModel(np.array([[1.0], [0.0]]), np.array([p, 1.0 - p]), sampler,
                      f"bernoulli(p={p:g})")


def deterministic_noise() -> NoiseModel:
    """No noise: the single value 0 with probability 1."""
    return NoiseModel(np.zeros((1, 1)), np.ones(1), None, "none")


@dataclass(frozen=True, init=False)
class ControlledSystem:
    """A stochastic controlled map ``x' = T(x, u, xi)`` on a box domain.

    Parameters
    ----------
    step
        Vectorized map ``step(x, u, xi) -> x_next`` on arrays ``x (n, q)``, ``u (n, d)``,
        ``xi (n, p)``. It need not wrap periodic coordinates: the partition does. An
        :class:`~lmcontrol.model.systems.RK4Flow` (see :meth:`from_vector_field`) is such a
        map that the Ulam build and the simulation also run through compiled kernels.
    domain
        The state domain X, a :class:`Domain`.
    controls
        The quantized control set u^1..u^M, shape ``(M, d)`` (a 1-d array means d = 1).
    noise
        The :class:`NoiseModel` of xi.
    cost
        Stage cost ``G(x, u, xi) -> (n,)``, nonnegative.
    equilibrium
        The point x = 0 of the paper: the equilibrium to stabilize, shape ``(q,)``.
    name
        Short description.
    nominal_noise
        The noise value of the nominal model (used for linearization); default: the mean.
    params
        Parameters the system was built from (shown in reports).
    linearization
        Optional ``(A, B)`` of the map at (equilibrium, u = 0, nominal noise).
    control_names, control_units
        Names and units of the control coordinates (plots and reports; default ``u``, ``""``).
        The state's names and units are the domain's (:class:`~lmcontrol.model.grid.Domain`).
    dt
        Sampling period of the map in seconds, when it is a sampled continuous-time system
        (plots then show time in seconds); None for a map without a time scale.
    control_free_noise
        Indices l of noise values under which the map does not depend on the control (an
        erased input: ``T(x, u, xi^l)`` is the same for every u). The Ulam build integrates
        those images once instead of once per control; :func:`lmcontrol.discretize` checks
        the claim on sample points and refuses a wrong one.
    """

    # the constructor takes sequences and None defaults; the fields hold the validated,
    # read-only values (nominal_noise, control_names and control_units are never None)
    step: StepFn
    domain: Domain
    controls: np.ndarray
    noise: NoiseModel
    cost: CostFn
    equilibrium: np.ndarray
    name: str
    nominal_noise: np.ndarray
    params: dict[str, Any]
    linearization: tuple[np.ndarray, np.ndarray] | None
    control_names: tuple[str, ...]
    control_units: tuple[str, ...]
    dt: float | None
    control_free_noise: tuple[int, ...]

    def __init__(
        self,
        step: StepFn,
        domain: Domain,
        controls: np.ndarray | Sequence[float] | Sequence[Sequence[float]],
        noise: NoiseModel,
        cost: CostFn,
        equilibrium: np.ndarray | Sequence[float],
        name: str = "system",
        nominal_noise: np.ndarray | Sequence[float] | None = None,
        params: dict[str, Any] | None = None,
        linearization: tuple[np.ndarray, np.ndarray] | None = None,
        control_names: Sequence[str] | None = None,
        control_units: Sequence[str] | None = None,
        dt: float | None = None,
        control_free_noise: Sequence[int] = (),
    ) -> None:
        if not callable(step):
            raise InputError("step", step, "Pass a callable step(x, u, xi) -> x_next.")
        if not callable(cost):
            raise InputError("cost", cost, "Pass a callable cost(x, u, xi) -> (n,).")
        if not isinstance(domain, Domain):
            raise InputError("domain", domain, "Pass an lmcontrol.Domain.")
        ctrl = np.array(controls, dtype=float)
        if ctrl.ndim == 1:
            ctrl = ctrl[:, None]
        if ctrl.ndim != 2 or ctrl.shape[0] == 0:
            raise InputError("controls", controls,
                             "Give at least one control value, as an (M,) or (M, d) array.",
                             problem="empty control set")
        if not np.all(np.isfinite(ctrl)):
            raise InputError("controls", ctrl, "Control values must be finite.")
        eq = np.atleast_1d(np.array(equilibrium, dtype=float))
        if eq.shape != (domain.dim,):
            raise InputError("equilibrium", eq, f"Give {domain.dim} coordinates.")
        nominal = (
            _mean_noise(noise)
            if nominal_noise is None
            else np.atleast_1d(np.array(nominal_noise, dtype=float))
        )
        d = ctrl.shape[1]
        names = ("u",) if d == 1 else tuple(f"u{k}" for k in range(d))
        cnames = names if control_names is None else tuple(control_names)
        cunits = ("",) * d if control_units is None else tuple(control_units)
        if len(cnames) != d or len(cunits) != d or not all(
                isinstance(v, str) for v in (*cnames, *cunits)):
            raise InputError("control_names/control_units", (cnames, cunits),
                             f"Give {d} strings each, one per control coordinate.")
        if dt is not None and not (isinstance(dt, int | float) and not isinstance(dt, bool)
                                   and np.isfinite(dt) and dt > 0):
            raise InputError("dt", dt, "Give the sampling period in seconds (a positive "
                             "number), or None for a map without a time scale.")
        free: tuple[int, ...] | None
        try:
            free = tuple(sorted({int(v) for v in control_free_noise}))
        except (TypeError, ValueError):
            free = None
        if free is None or any(v < 0 or v >= noise.n_values for v in free) or any(
                isinstance(v, bool) for v in control_free_noise):
            raise InputError("control_free_noise", control_free_noise,
                             f"Give indices of noise values in 0..{noise.n_values - 1}.")
        if isinstance(step, RK4Flow) and dt is not None and step.dt != float(dt):
            raise InputError("dt", dt, f"The RK4Flow integrates over dt = {step.dt}; "
                             "give the same sampling period (or dt=None).")
        for arr in (ctrl, eq, nominal):
            arr.setflags(write=False)
        object.__setattr__(self, "step", step)
        object.__setattr__(self, "domain", domain)
        object.__setattr__(self, "controls", ctrl)
        object.__setattr__(self, "noise", noise)
        object.__setattr__(self, "cost", cost)
        object.__setattr__(self, "equilibrium", eq)
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "nominal_noise", nominal)
        object.__setattr__(self, "params", {} if params is None else params)
        object.__setattr__(self, "linearization", linearization)
        object.__setattr__(self, "control_names", cnames)
        object.__setattr__(self, "control_units", cunits)
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "control_free_noise", free)

    @classmethod
    def from_vector_field(
        cls,
        vector_field: VectorField,
        dt: float,
        substeps: int,
        domain: Domain,
        controls: np.ndarray | Sequence[float],
        noise: NoiseModel,
        cost: CostFn,
        equilibrium: np.ndarray | Sequence[float],
        **kwargs: Any,
    ) -> ControlledSystem:
        """A sampled continuous-time system: the vector field written once, RK4 over ``dt``.

        The map is :class:`~lmcontrol.model.systems.RK4Flow` ``(vector_field, dt, substeps)``:
        ``xdot = f(x, u, xi)`` integrated over ``dt`` with u and xi held. numpy evaluates the
        field for all points at once; with numba installed, :func:`lmcontrol.discretize` and
        :func:`lmcontrol.simulate` compile the same function into their kernels (so write it
        with arithmetic and numpy functions, coordinate-major, into ``out``).

        Parameters
        ----------
        vector_field
            ``f(x, u, xi, out)``: ``x[k]``, ``u[k]``, ``xi[k]`` are coordinate k of the state,
            control and noise (arrays over points in numpy, blocks of points in compiled code);
            write ``xdot[k]`` into ``out[k]``.
        dt
            Sampling period.
        substeps
            RK4 steps per period (:func:`lmcontrol.model.systems.choose_substeps` picks them
            from a tolerance relative to the box width).
        domain, controls, noise, cost, equilibrium, **kwargs
            As for :class:`ControlledSystem`.

        Examples
        --------
        A damped pendulum with torque u and a random damping xi::

            import numpy as np
            import lmcontrol as lmc
            from lmcontrol.kernels import sincos

            def pendulum(x, u, xi, out):
                s, c = sincos(x[0])          # fast in compiled code, np.sin/np.cos in numpy
                out[0] = x[1]
                out[1] = 9.8 * s - xi[0] * x[1] + u[0]

            def cost(x, u, xi):                 # rows are points, as always
                return x[:, 0] ** 2 + x[:, 1] ** 2 + u[:, 0] ** 2

            sys_ = lmc.systems.ControlledSystem.from_vector_field(
                pendulum, dt=0.05, substeps=4,
                domain=lmc.Domain([-np.pi, -8.0], [np.pi, 8.0], periodic=[True, False]),
                controls=np.linspace(-20, 20, 9),
                noise=lmc.systems.uniform_noise(0.0, 0.2, 5),
                cost=cost, equilibrium=[0.0, 0.0])
            model = lmc.discretize(sys_, boxes=(60, 60), samples_per_box=8)
        """
        flow = RK4Flow(vector_field, dt, substeps)
        params = dict(kwargs.pop("params", {}) or {})
        params.setdefault("dt", flow.dt)
        params.setdefault("substeps", flow.substeps)
        system = cls(flow, domain, controls, noise, cost, equilibrium, params=params,
                     dt=flow.dt, **kwargs)
        x, u, xi = system.probe_points()
        check_vector_field(vector_field, x, u, xi)
        system.check()
        return system

    @classmethod
    def from_map(
        cls,
        step: StepFn,
        domain: Domain,
        controls: np.ndarray | Sequence[float],
        noise: NoiseModel,
        cost: CostFn,
        equilibrium: np.ndarray | Sequence[float],
        **kwargs: Any,
    ) -> ControlledSystem:
        """A discrete-time system ``x' = step(x, u, xi)``, checked on probe points.

        The same as ``ControlledSystem(step, domain, ...)`` followed by :meth:`check`: the map
        and the cost are called once on a few points (the equilibrium and seeded points of the
        domain, with the controls and noise values in turn), so a wrong shape or an exception
        shows here, with the convention, rather than in the middle of a build. The map runs
        on the numpy path (vectorized over points); a sampled continuous-time system is
        better written as a vector field (:meth:`from_vector_field`), which also runs
        compiled.

        Parameters
        ----------
        step
            ``step(x, u, xi) -> x_next`` on arrays whose rows are points: ``x (n, q)``,
            ``u (n, d)``, ``xi (n, p)``; returns ``(n, q)``.
        domain, controls, noise, cost, equilibrium, **kwargs
            As for :class:`ControlledSystem` (``dt=`` gives the map a time scale).

        Examples
        --------
        A double integrator sampled every 0.1 s, the acceleration ``u + xi`` held::

            def step(x, u, xi):
                p, v, a = x[:, 0], x[:, 1], u[:, 0] + xi[:, 0]
                return np.column_stack([p + 0.1 * v + 0.005 * a, v + 0.1 * a])

            sys_ = lmc.systems.ControlledSystem.from_map(
                step, lmc.Domain([-1, -1], [1, 1], names=("p", "v"), units=("m", "m/s")),
                controls=np.linspace(-1, 1, 9), noise=lmc.systems.uniform_noise(-0.2, 0.2, 5),
                cost=lmc.systems.QuadraticCost(Q=[1, 1], R=0.1), equilibrium=[0, 0], dt=0.1)
        """
        system = cls(step, domain, controls, noise, cost, equilibrium, **kwargs)
        system.check()
        return system

    def probe_points(self, n: int | None = None, seed: int = 0
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x, u, xi)`` on which :meth:`check` calls the map: the equilibrium and ``n - 1``
        seeded points of the domain (default ``n = q + 3``, never equal to q, so that a
        transposed array shows as a shape error), each with the next control and noise value
        in turn."""
        q = self.state_dim
        n = q + 3 if n is None else int(n)
        rng = np.random.default_rng(seed)
        x = np.empty((n, q))
        x[0] = self.equilibrium
        x[1:] = self.domain.lower + rng.random((n - 1, q)) * self.domain.span
        k = np.arange(n)
        u = np.ascontiguousarray(self.controls[k % self.n_controls])
        xi = np.ascontiguousarray(self.noise.values[k % self.noise.n_values])
        return x, u, xi

    def check(self) -> ControlledSystem:
        """Call the map and the cost on :meth:`probe_points`; refuse exceptions, wrong shapes
        and a negative cost. Values are not judged otherwise: a map may be non-finite somewhere
        on its domain (:func:`lmcontrol.discretize` says in which box). Returns the system.

        Raises
        ------
        InputError
            Naming ``step`` or ``cost``, what was seen and the convention.
        """
        x, u, xi = self.probe_points()
        n, q = x.shape
        rows = (f"rows are points: x ({n}, {q}), u ({n}, {self.control_dim}), xi "
                f"({n}, {self.noise.dim})")
        with np.errstate(all="ignore"):
            try:
                y = np.asarray(self.step(x.copy(), u.copy(), xi.copy()), dtype=float)
            except Exception as e:
                raise InputError("step", getattr(self.step, "__name__", self.step),
                                 f"It raised {type(e).__name__}: {e} on {n} probe points. It "
                                 f"is called on arrays whose {rows}, and returns ({n}, {q}).",
                                 problem="the map fails on probe points") from e
            if y.shape != (n, q):
                raise InputError("step", y.shape, f"The map must return one row per point, "
                                 f"shape ({n}, {q}), when called with {rows}.",
                                 problem="wrong shape of the image")
            try:
                c = np.asarray(self.cost(x.copy(), u.copy(), xi.copy()), dtype=float)
            except Exception as e:
                raise InputError("cost", getattr(self.cost, "__name__", self.cost),
                                 f"It raised {type(e).__name__}: {e} on {n} probe points. It "
                                 f"is called on arrays whose {rows}, and returns ({n},).",
                                 problem="the cost fails on probe points") from e
        if c.shape != (n,):
            raise InputError("cost", c.shape, f"The cost must return one value per point, "
                             f"shape ({n},), when called with {rows} (e.g. x[:, 0] ** 2 + "
                             "u[:, 0] ** 2).", problem="wrong shape of the cost")
        if np.any(c < 0):
            k = int(np.argmax(c < 0))
            raise InputError("cost", float(c[k]), f"Stage costs must be nonnegative; at x = "
                             f"{x[k].tolist()}, u = {u[k].tolist()} it is not (shift the cost "
                             "by a constant).", problem="negative cost")
        return self

    @property
    def flow(self) -> RK4Flow | None:
        """The :class:`~lmcontrol.model.systems.RK4Flow` behind :attr:`step`, or None when the
        map is a user's own function (then only the numpy path applies)."""
        return self.step if isinstance(self.step, RK4Flow) else None

    def with_substeps(self, substeps: int) -> ControlledSystem:
        """A copy whose RK4 flow takes ``substeps`` steps per period (needs :attr:`flow`)."""
        if self.flow is None:
            raise InputError("system", self.name, "Only a system built from a vector field "
                             "(an RK4Flow step) has substeps to change.",
                             problem="no RK4 flow")
        flow = self.flow.with_substeps(substeps)
        params = dict(self.params)
        params["substeps"] = flow.substeps
        return replace(self, step=flow, params=params, nominal_noise=self.nominal_noise)

    @property
    def state_dim(self) -> int:
        return self.domain.dim

    @property
    def control_dim(self) -> int:
        return self.controls.shape[1]

    @property
    def n_controls(self) -> int:
        return self.controls.shape[0]

    def control_label(self, k: int = 0) -> str:
        """Axis label of control coordinate k: ``"name [unit]"``."""
        unit = self.control_units[k]
        name = self.control_names[k]
        return f"{name} [{unit}]" if unit else name

    def __call__(self, x: np.ndarray, u: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """Evaluate the map on broadcast-compatible arrays (see :attr:`step`)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        n = x.shape[0]
        u = np.broadcast_to(np.asarray(u, dtype=float).reshape(-1, self.control_dim),
                            (n, self.control_dim))
        xi = np.broadcast_to(np.asarray(xi, dtype=float).reshape(-1, self.noise.dim),
                             (n, self.noise.dim))
        return np.asarray(self.step(x, u, xi), dtype=float)

    def stage_cost(self, x: np.ndarray, u: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """Evaluate the stage cost on broadcast-compatible arrays, shape ``(n,)``."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        n = x.shape[0]
        u = np.broadcast_to(np.asarray(u, dtype=float).reshape(-1, self.control_dim),
                            (n, self.control_dim))
        xi = np.broadcast_to(np.asarray(xi, dtype=float).reshape(-1, self.noise.dim),
                             (n, self.noise.dim))
        return np.broadcast_to(np.asarray(self.cost(x, u, xi), dtype=float), (n,))

    def state_label(self, k: int) -> str:
        """Axis label of state coordinate k: ``"name [unit]"`` (see :meth:`Domain.label`)."""
        return self.domain.label(k)

    def summary(self) -> str:
        """A few lines on the system: states with their units and bounds, controls, noise,
        sampling period."""
        dom = self.domain
        states = ", ".join(
            f"{self.state_label(k)} in [{dom.lower[k]:g}, {dom.upper[k]:g}]"
            + (" (periodic)" if dom.periodic[k] else "") for k in range(dom.dim))
        c = self.controls
        ctrl = ", ".join(f"{self.control_label(k)} in [{c[:, k].min():g}, {c[:, k].max():g}]"
                         for k in range(self.control_dim))
        kind = ("vector field, RK4 with "
                f"{self.flow.substeps} substeps" if self.flow is not None else "map")
        period = f"dt = {self.dt:g} s" if self.dt is not None else "no time scale"
        eq = ", ".join(f"{v:g}" for v in self.equilibrium)
        return "\n".join([
            f"{self.name}: {kind}, {period}",
            f"  states ({dom.dim}): {states}",
            f"  controls ({self.n_controls} values): {ctrl}",
            f"  noise: {self.noise.name} ({self.noise.n_values} quantized values)",
            f"  equilibrium: ({eq})",
        ])

    def with_noise(self, noise: NoiseModel) -> ControlledSystem:
        """A copy with another noise model (which noise values erase the input is forgotten:
        declare ``control_free_noise`` again for the new values)."""
        return replace(self, noise=noise, nominal_noise=_mean_noise(noise),
                       control_free_noise=())


@dataclass(frozen=True)
class QuadraticCost:
    """The stage cost ``(x - x0)' Q (x - x0) + u' R u`` (picklable, so it travels to workers).

    Parameters
    ----------
    Q
        ``(q, q)`` state weight, ``q`` diagonal entries, or a scalar times the identity.
    R
        ``(d, d)`` control weight, ``d`` diagonal entries, or a scalar.
    x0
        The point the state cost is measured from (default the origin). Differences are plain
        (a periodic angle in ``[-pi, pi)`` measured from 0 needs no wrapping).
    """

    Q: Any = 1.0
    R: Any = 1.0
    x0: Any = None

    def __post_init__(self) -> None:
        for name in ("Q", "R"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.ndim > 2 or not np.all(np.isfinite(arr)) or (
                    arr.ndim == 2 and arr.shape[0] != arr.shape[1]):
                raise InputError(name, getattr(self, name), "Give a square matrix, its "
                                 "diagonal or a scalar, finite.")
            if np.any(np.linalg.eigvalsh(np.atleast_2d(arr) if arr.ndim == 2 else
                                         np.diag(np.atleast_1d(arr))) < -1e-12):
                raise InputError(name, getattr(self, name), "The weight must be positive "
                                 "semidefinite, so that the cost is nonnegative.",
                                 problem="indefinite weight")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if self.x0 is not None:
            x0 = np.asarray(self.x0, dtype=float)
            x0.setflags(write=False)
            object.__setattr__(self, "x0", x0)

    @staticmethod
    def _form(W: np.ndarray, z: np.ndarray) -> np.ndarray:
        if W.ndim == 2:
            return np.einsum("ni,ij,nj->n", z, W, z)
        return np.sum(W * z * z, axis=1)

    def state_part(self, x: np.ndarray) -> np.ndarray:
        """``(x - x0)' Q (x - x0)`` of every row of ``x``, ``(n,)``."""
        return self._form(self.Q, x if self.x0 is None else x - self.x0)

    def control_part(self, u: np.ndarray) -> np.ndarray:
        """``u' R u`` of every row of ``u``, ``(n,)``."""
        return self._form(self.R, u)

    def __call__(self, x: np.ndarray, u: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """The cost of every row: :meth:`state_part` plus :meth:`control_part` (the noise
        does not enter), each row's floats independent of the others'."""
        return self.state_part(x) + self.control_part(u)
