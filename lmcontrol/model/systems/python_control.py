"""A :class:`ControlledSystem` from a python-control ``control.NonlinearIOSystem``.

python-control's ``nlsys(updfcn, ...)`` holds the model as ``updfcn(t, x, u, params)``: the
next state of a discrete-time system (``dt=True`` or a period), the vector field ``xdot`` of a
continuous-time one (``dt=0``). :func:`from_python_control` makes it the map
``x' = T(x, u, xi)`` of lmcontrol: the update itself for a discrete-time system, the field
integrated over one sampling period by lmcontrol's RK4 (:func:`~lmcontrol.model.systems.rk4`,
u and xi held) for a continuous-time one. The noise xi enters as the inputs that follow the
controls. python-control is optional (``pip install "lmcontrol[control]"``) and imported only
here, when the function is called.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import import_module
from typing import Any

import numpy as np

from ...errors import InputError, MissingExtraError
from ...validation import check_float, check_int
from ..grid import Domain
from .base import ControlledSystem, CostFn, NoiseModel, QuadraticCost, deterministic_noise
from .integrate import rk4

__all__ = ["from_python_control", "PythonControlMap"]

#: RK4 steps per sampling period of a continuous-time system when ``substeps`` is not given.
DEFAULT_SUBSTEPS = 10


@dataclass(frozen=True, eq=False)  # compared and hashed by identity: params is a dict
class PythonControlMap:
    """The map ``T(x, u, xi)`` of a python-control system's ``updfcn(t, x, u, params)``.

    Parameters
    ----------
    updfcn
        python-control's update function, called with ``t = 0`` (lmcontrol's systems are
        time-invariant) and the input vector ``(u, xi)``: the controls, then the noise.
    params
        The ``params`` it is called with (the nlsys's own).
    n_states
        State dimension q.
    noise_inputs
        Whether the noise values are inputs of the system (appended after the controls).
    dt
        None for a discrete-time system (``T = updfcn``); the sampling period of a
        continuous-time one (``T`` = the field integrated over ``dt`` by RK4).
    substeps
        RK4 steps per period (continuous time).
    vectorized
        Whether ``updfcn`` takes all points at once, coordinate-major (``x[k]`` an array over
        points, as numpy code such as ``[x[1], -np.sin(x[0]) + u[0]]`` does); otherwise it is
        called once per point.
    """

    updfcn: Callable[..., Any]
    params: dict[str, Any]
    n_states: int
    noise_inputs: bool
    dt: float | None = None
    substeps: int = 1
    vectorized: bool = True

    def rhs(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``updfcn(0, x, v)`` at the points ``x (n, q)`` with inputs ``v (n, m)``: ``(n, q)``."""
        n, q = x.shape[0], self.n_states
        if n == 0:
            return np.empty((0, q))
        if self.vectorized:
            out = np.asarray(self.updfcn(0.0, x.T, v.T, self.params), dtype=float)
            return np.broadcast_to(out.reshape(q, -1), (q, n)).T
        return np.array([np.asarray(self.updfcn(0.0, xk, vk, self.params), dtype=float)
                         .reshape(q) for xk, vk in zip(x, v, strict=True)])

    def __call__(self, x: np.ndarray, u: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """The images of the points ``x (n, q)`` under ``u (n, d)`` and ``xi (n, p)``."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        v = np.hstack([u, np.asarray(xi, dtype=float)]) if self.noise_inputs else u
        if self.dt is None:
            return self.rhs(x, v)
        return rk4(lambda z: self.rhs(z, v), x, self.dt, self.substeps)


def _python_control() -> Any:
    """The ``control`` module, or the error that names the extra."""
    try:  # by name: python-control ships no type information (it is optional, untyped here)
        return import_module("control")
    except ImportError as e:
        raise MissingExtraError("control", "control") from e


def _timing(nlsys: Any, dt: float | None, substeps: int | None
            ) -> tuple[float | None, float | None, int]:
    """``(integrate_over, period, substeps)``: the RK4 period (None: a discrete-time update),
    the system's sampling period (None: no time scale) and the RK4 steps per period."""
    if nlsys.dt is None:
        raise InputError("nlsys", "dt=None", "Give the nlsys a timebase: dt=0 for a continuous-"
                         "time system (lmcontrol integrates its vector field), dt=True or a "
                         "period for a discrete-time one.", problem="no timebase")
    if dt is not None:
        dt = check_float("dt", dt, positive=True, example="0.1")
    if nlsys.isdtime(strict=True):
        if substeps is not None:
            raise InputError("substeps", substeps, "A discrete-time nlsys is its own map: "
                             "leave substeps out (it is for continuous-time systems).")
        own = None if nlsys.dt is True else float(nlsys.dt)
        if own is not None and dt is not None and dt != own:
            raise InputError("dt", dt, f"The nlsys is sampled with dt = {own:g}; give the same "
                             "period or leave dt out.", problem="another sampling period")
        return None, own if own is not None else dt, 1
    if dt is None:
        raise InputError("dt", None, "A continuous-time nlsys (dt=0) is sampled by lmcontrol: "
                         "give the sampling period dt= (its vector field is integrated over "
                         "dt by RK4, with u and xi held).", problem="no sampling period")
    k = DEFAULT_SUBSTEPS if substeps is None else check_int("substeps", substeps, minimum=1)
    return dt, dt, k


def _named_domain(domain: Domain | None, labels: Sequence[str]) -> Domain:
    """The domain, its default coordinate names (``x0, x1, ...``) replaced by the nlsys's state
    labels."""
    if domain is None:
        raise InputError("domain", None, "Give the state domain, e.g. domain=lmc.Domain("
                         "[-np.pi, -8], [np.pi, 8], periodic=[True, False]): the nlsys does "
                         "not say where its states live.", problem="missing")
    if not isinstance(domain, Domain):
        raise InputError("domain", domain, "Pass an lmcontrol.Domain(lower, upper, periodic=..., "
                         "units=...).")
    if domain.dim != len(labels):
        raise InputError("domain", f"{domain.dim} dimensions", f"The nlsys has {len(labels)} "
                         f"states ({', '.join(labels)}); give a domain with one bound pair "
                         "per state.", problem="wrong number of states")
    if domain.names == tuple(f"x{k}" for k in range(domain.dim)):
        return Domain(domain.lower, domain.upper, domain.periodic, names=tuple(labels),
                      units=domain.units)
    return domain


def _input_split(nlsys: Any, controls: Any, noise: NoiseModel | None
                 ) -> tuple[np.ndarray, NoiseModel, bool]:
    """``(controls (M, d), noise, noise_inputs)``: the first d inputs take the controls, the
    remaining ones the noise."""
    if controls is None:
        raise InputError("controls", None, "Give the quantized control set u^1..u^M, e.g. "
                         "controls=np.linspace(-20, 20, 9) (one column per control input).",
                         problem="missing")
    ctrl = np.array(controls, dtype=float)
    ctrl = ctrl[:, None] if ctrl.ndim == 1 else ctrl
    if ctrl.ndim != 2 or ctrl.shape[0] == 0:
        raise InputError("controls", controls, "Give an (M,) or (M, d) array of control values.")
    if noise is not None and not isinstance(noise, NoiseModel):
        raise InputError("noise", noise, "Pass an lmcontrol NoiseModel (lmc.systems."
                         "uniform_noise, bernoulli_noise, discrete_noise) or None.")
    m, d = nlsys.ninputs, ctrl.shape[1]
    rest = m - d
    labels = list(nlsys.input_labels)
    if rest < 0 or (rest > 0 and noise is None):
        raise InputError("controls", f"{d} control coordinates", f"The nlsys has {m} inputs "
                         f"({', '.join(labels)}): give one control column per input, or a "
                         "noise= for the inputs after the controls.",
                         problem="wrong number of inputs")
    if noise is None:
        return ctrl, deterministic_noise(), False
    if rest != noise.dim:
        raise InputError("noise", noise.name, f"The nlsys has {m} inputs ({', '.join(labels)})"
                         f" and {d} are controls: the noise must have the remaining {rest} "
                         f"coordinates, this one has {noise.dim}. Declare the noise inputs "
                         "after the controls in the nlsys's inputs=.",
                         problem="wrong number of noise inputs")
    return ctrl, noise, True


def _vectorizes(step: PythonControlMap, x: np.ndarray, v: np.ndarray) -> bool:
    """Whether ``updfcn`` called on all points at once gives what it gives point by point.
    Raises the error that names ``nlsys`` when it fails point by point."""
    one = PythonControlMap(step.updfcn, step.params, step.n_states, step.noise_inputs,
                           vectorized=False)
    try:
        ref = one.rhs(x, v)
    except Exception as e:
        raise InputError("nlsys", getattr(step.updfcn, "__name__", step.updfcn),
                         f"Its update function raised {type(e).__name__}: {e}, called as "
                         f"updfcn(0, x, u, params) with x of shape ({x.shape[1]},) and u of "
                         f"shape ({v.shape[1]},).", problem="the update function fails") from e
    try:
        with np.errstate(all="ignore"):
            got = PythonControlMap(step.updfcn, step.params, step.n_states,
                                   step.noise_inputs).rhs(x, v)
    except Exception:
        return False
    scale = float(np.max(np.abs(ref), initial=0.0))
    return bool(np.allclose(got, ref, rtol=1e-12, atol=1e-12 * scale, equal_nan=True))


def _probe(domain: Domain, ctrl: np.ndarray, noise: NoiseModel, noise_inputs: bool
           ) -> tuple[np.ndarray, np.ndarray]:
    """Seeded points of the domain, each with the next control and noise value in turn, as
    ``(x (n, q), inputs (n, m))``."""
    q = domain.dim
    n = q + 3
    x = domain.lower + np.random.default_rng(0).random((n, q)) * domain.span
    k = np.arange(n)
    u = ctrl[k % ctrl.shape[0]]
    v = np.hstack([u, noise.values[k % noise.n_values]]) if noise_inputs else u
    return x, v


def from_python_control(
    nlsys: Any,
    *,
    domain: Domain | None = None,
    controls: np.ndarray | Sequence[float] | Sequence[Sequence[float]] | None = None,
    noise: NoiseModel | None = None,
    cost: CostFn | None = None,
    equilibrium: np.ndarray | Sequence[float] | None = None,
    dt: float | None = None,
    substeps: int | None = None,
    **kwargs: Any,
) -> ControlledSystem:
    """A :class:`ControlledSystem` from a python-control ``control.NonlinearIOSystem``.

    A discrete-time nlsys (``dt=True`` or a period) is the map itself: ``T(x, u, xi) =
    updfcn(0, x, (u, xi), params)``. A continuous-time one (``dt=0``) is sampled: its vector
    field is integrated over ``dt`` by lmcontrol's RK4 with ``substeps`` steps, u and xi held
    (zero-order hold), as :meth:`ControlledSystem.from_vector_field` does. The system must be
    time-invariant (``updfcn`` is called with ``t = 0``) and its state fully measured (the
    output function is not used). When ``updfcn`` takes arrays over points, coordinate-major
    (``x[k]`` an array, as numpy arithmetic on ``x[0]``, ``u[0]`` does), it is called once for
    all points; otherwise once per point, which is slow, and a warning says so.

    Parameters
    ----------
    nlsys
        The ``control.nlsys``; its state labels become the domain's coordinate names (unless the
        domain names them) and the first input labels the control names.
    domain
        The state domain X (required: the nlsys does not say where its states live), with
        ``periodic=`` for angles and ``units=``.
    controls
        The quantized control set u^1..u^M, ``(M, d)`` or ``(M,)``; the nlsys's first d inputs.
    noise
        The :class:`NoiseModel` of xi, fed to the inputs after the controls (their number must
        be the noise's dimension); None: no noise, and every input is a control.
    cost
        Stage cost ``G(x, u, xi) -> (n,)``; default
        :class:`~lmcontrol.model.systems.QuadraticCost` ``(Q=1, R=1, x0=equilibrium)``, the
        paper's ``|x|^2 + |u|^2``.
    equilibrium
        The point to stabilize; default the origin.
    dt
        Sampling period in seconds: required for a continuous-time nlsys; for a discrete-time
        one the nlsys's own (``dt=True`` has none: give it here for a time scale).
    substeps
        RK4 steps per period of a continuous-time nlsys (default 10).
    **kwargs
        Passed to :class:`ControlledSystem` (``name``, ``control_names``, ``control_units``,
        ``nominal_noise``, ``control_free_noise``, ``linearization``).

    Returns
    -------
    ControlledSystem
        Checked on probe points, like :meth:`ControlledSystem.from_map`.

    Raises
    ------
    InputError
        Naming ``nlsys`` (not an nlsys, no timebase, a failing update function), ``domain``
        (missing, or another number of states), ``controls``/``noise`` (inputs that do not add
        up), ``dt`` or ``substeps``.
    MissingExtraError
        When python-control is not installed (``pip install "lmcontrol[control]"``).

    Examples
    --------
    A pendulum with torque u, written for python-control and solved by lmcontrol::

        import control
        import numpy as np
        import lmcontrol as lmc

        def pendulum(t, x, u, params):
            return [x[1], 9.8 * np.sin(x[0]) - 0.5 * x[1] + u[0]]

        plant = control.nlsys(pendulum, None, states=["theta", "omega"], inputs=["tau"])
        system = lmc.systems.from_python_control(
            plant, domain=lmc.Domain([-np.pi, -8], [np.pi, 8], periodic=[True, False],
                                     units=("rad", "rad/s")),
            controls=np.linspace(-20, 20, 9), dt=0.1, substeps=4)
    """
    control = _python_control()
    if not isinstance(nlsys, control.NonlinearIOSystem):
        raise InputError("nlsys", type(nlsys).__name__, "Pass a control.NonlinearIOSystem "
                         "(control.nlsys(updfcn, outfcn, states=..., inputs=..., dt=...)); a "
                         "linear system converts with control.nlsys(sys).",
                         problem="not a python-control nlsys")
    period, sampled, k = _timing(nlsys, dt, substeps)
    dom = _named_domain(domain, list(nlsys.state_labels))
    ctrl, nz, noise_inputs = _input_split(nlsys, controls, noise)
    step = PythonControlMap(nlsys.updfcn, dict(nlsys.params), dom.dim, noise_inputs,
                            period, k)
    if not _vectorizes(step, *_probe(dom, ctrl, nz, noise_inputs)):
        warnings.warn(f"the update function of nlsys {nlsys.name!r} does not take arrays of "
                      "points (x[k] an array over points), so lmcontrol calls it once per "
                      "point, which is slow; write it with numpy operations on x[k] and u[k] "
                      "to vectorize it.", stacklevel=2)
        step = PythonControlMap(step.updfcn, step.params, step.n_states, noise_inputs,
                                period, k, vectorized=False)
    eq = np.zeros(dom.dim) if equilibrium is None else equilibrium
    kwargs.setdefault("name", nlsys.name)
    kwargs.setdefault("control_names", tuple(nlsys.input_labels[:ctrl.shape[1]]))
    params = {"source": "python-control", "nlsys": nlsys.name,
              "time": "discrete" if period is None else "continuous"}
    if period is not None:
        params.update(dt=period, substeps=k)
    params.update(kwargs.pop("params", None) or {})
    return ControlledSystem.from_map(
        step, dom, ctrl, nz, QuadraticCost(x0=eq) if cost is None else cost, eq,
        dt=sampled, params=params, **kwargs)
