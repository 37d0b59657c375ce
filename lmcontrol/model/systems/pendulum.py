"""The inverted pendulum on a cart of the paper's section 5.

The angle x (0 = upright) and angular velocity y = xdot obey

    xddot = (a sin x - 0.5 m_r y^2 sin 2x - b cos(x) u) / (1.33 - m_r cos^2 x) - 2 zeta sqrt(a) y

with g = 9.8, l = 0.5, m = 2, M = 8, m_r = m / (m + M), a = g / l, b = m_r / (m l).
The map T is this ODE integrated over dt = 0.1 with the control u and the noise held constant
over the period (zero-order hold), by classical RK4 with ``substeps`` steps.

Noise
-----
Case 1 (``noise="damping"``): the damping zeta is uniform on [-sigma, sigma]; the discretization
uses 10 equally spaced values (cell midpoints), simulation the continuous law.

Case 2 (``noise="erasure"``): the paper's Bernoulli variable multiplying the input, read as an
*erasure* of the control: with probability p the term ``b cos(x) u`` is applied as designed, with
probability 1 - p the input is lost and the term is zero. (Reading "b" literally as the constant
b being replaced by 0 or 1 would change the input gain by a factor 1/b = 10 when the input is
received; we keep the nominal model and erase the input, which is what "erasure probability 1 - p"
describes.) Zeta is 0 in Case 2.
"""

from __future__ import annotations

import numpy as np

from ...errors import InputError
from ...kernels import sincos, warmup_field
from ...validation import check_float, check_int
from ..grid import Domain
from .base import (
    ControlledSystem,
    NoiseModel,
    bernoulli_noise,
    deterministic_noise,
    uniform_noise,
)

__all__ = ["cart_pendulum", "PENDULUM_CONSTANTS", "damping_field", "erasure_field"]

PENDULUM_CONSTANTS = {"g": 9.8, "l": 0.5, "m": 2.0, "M": 8.0, "den": 1.33}

#: RK4 substeps per dt (the paper's models are built with it; tests/test_systems.py shows the
#: error is below 1e-5 of a box width, and benchmarks/study_substeps.py what fewer give).
DEFAULT_SUBSTEPS = 10

_C = PENDULUM_CONSTANTS
_M_R = _C["m"] / (_C["m"] + _C["M"])
_A = _C["g"] / _C["l"]
_B = _M_R / (_C["m"] * _C["l"])
_DEN = _C["den"]
_DAMP = 2.0 * float(np.sqrt(_A))


@warmup_field(2, 1, 1)  # the default job's fields: `lmcontrol warmup` compiles them
def damping_field(x, u, xi, out):
    """The pendulum's vector field with damping ``zeta = xi[0]`` (Case 1; xi = 0: no noise).

    Coordinate-major (see :mod:`lmcontrol.kernels`): ``x[0]`` the angle, ``x[1]`` the
    angular velocity, ``u[0]`` the control; ``sin 2x = 2 sin x cos x`` saves a transcendental.
    """
    th = x[0]
    om = x[1]
    s, co = sincos(th)
    num = _A * s - _M_R * om * om * s * co - _B * co * u[0]
    out[0] = om
    out[1] = num / (_DEN - _M_R * co * co) - _DAMP * xi[0] * om


@warmup_field(2, 1, 1)
def erasure_field(x, u, xi, out):
    """The pendulum's vector field with the input multiplied by ``xi[0]`` (Case 2: 1 received,
    0 erased), no damping."""
    th = x[0]
    om = x[1]
    s, co = sincos(th)
    num = _A * s - _M_R * om * om * s * co - (xi[0] * _B) * co * u[0]
    out[0] = om
    out[1] = num / (_DEN - _M_R * co * co)


def paper_noise(noise: object, sigma: float, p: float, n_noise: int
                ) -> tuple[str, NoiseModel, np.ndarray | None, tuple[int, ...]]:
    """The paper's noise (section 5), validated: ``(kind, model, nominal, free)``.

    ``kind`` is ``"damping"`` (Case 1: a damping uniform on ``[-sigma, sigma]``, ``n_noise``
    values), ``"erasure"`` (Case 2: the input received with probability ``p``) or ``"none"``;
    ``nominal`` the noise value of the nominal system (None: the model's own); ``free`` the
    noise values whose image does not depend on the control (Case 2's value 0, index 1).
    """
    kind = noise.lower() if isinstance(noise, str) else noise
    if kind == "damping":
        if not (sigma >= 0 and np.isfinite(sigma)):
            raise InputError("sigma", sigma, "Give a finite, nonnegative damping half-width.")
        nz = uniform_noise(-sigma, sigma, n_noise) if sigma > 0 else deterministic_noise()
        return kind, nz, None, ()
    if kind == "erasure":
        return kind, bernoulli_noise(p), np.array([1.0]), (1,)
    if kind == "none":
        return kind, deterministic_noise(), None, ()
    raise InputError("noise", noise, "Use 'damping' (Case 1), 'erasure' (Case 2) or 'none'.")


def cart_pendulum(
    noise: str = "damping",
    sigma: float = 0.1,
    p: float = 0.85,
    n_noise: int = 10,
    dt: float = 0.1,
    substeps: int = DEFAULT_SUBSTEPS,
    controls: np.ndarray | None = None,
    domain: tuple[tuple[float, float], tuple[float, float]] = ((-np.pi, np.pi), (-10.0, 10.0)),
) -> ControlledSystem:
    """The paper's inverted pendulum on a cart as a :class:`ControlledSystem`.

    Parameters
    ----------
    noise
        ``"damping"`` (Case 1: zeta ~ U[-sigma, sigma]), ``"erasure"`` (Case 2: the input is
        applied with probability p, lost otherwise) or ``"none"`` (deterministic, zeta = 0).
    sigma
        Half-width of the damping interval (Case 1).
    p
        Probability that the control input is received (Case 2); the erasure probability is 1 - p.
    n_noise
        Number of quantized damping values (Case 1), 10 in the paper.
    dt
        Sampling period (0.1 in the paper).
    substeps
        RK4 steps per period.
    controls
        Control set; default ``{-80, -70, ..., 80}`` (17 values).
    domain
        ``((x_lo, x_hi), (y_lo, y_hi))``; the angle (first) dimension is periodic.

    Returns
    -------
    ControlledSystem
        State ``(x, xdot)``, scalar control, scalar noise, cost ``x^2 + xdot^2 + u^2``,
        equilibrium at the origin.
    """
    if not isinstance(noise, str):
        raise InputError("noise", noise, "Use noise='damping', 'erasure' or 'none'.",
                         problem="not a name")
    sigma = check_float("sigma", sigma, nonnegative=True, example="0.1")
    p = check_float("p", p, nonnegative=True, example="0.85")
    n_noise = check_int("n_noise", n_noise, minimum=1)
    dt = check_float("dt", dt, positive=True, example="0.1")
    substeps = check_int("substeps", substeps, minimum=1)
    if controls is None:
        controls = np.arange(-80.0, 80.0 + 1e-9, 10.0)
    kind, nz, nominal, free = paper_noise(noise, sigma, p, n_noise)
    field = erasure_field if kind == "erasure" else damping_field
    name = {"damping": f"cart pendulum, random damping sigma={sigma:g}",
            "erasure": f"cart pendulum, input erasure 1-p={1 - p:g}",
            "none": "cart pendulum, deterministic"}[kind]

    def cost(x: np.ndarray, u: np.ndarray, xi: np.ndarray) -> np.ndarray:
        return x[:, 0] ** 2 + x[:, 1] ** 2 + u[:, 0] ** 2  # u is scalar

    (xl, xh), (yl, yh) = domain
    return ControlledSystem.from_vector_field(
        field, dt, substeps,
        domain=Domain([xl, yl], [xh, yh], periodic=[True, False], names=("x", "xdot"),
                      units=("rad", "rad/s")),
        controls=np.asarray(controls, dtype=float),
        noise=nz,
        cost=cost,
        equilibrium=np.zeros(2),
        name=name,
        nominal_noise=nominal,
        params={"noise": kind, "sigma": sigma, "p": p, "dt": dt, "substeps": substeps,
                "n_noise": n_noise},
        control_names=("u",),
        control_units=("N",),
        control_free_noise=free,
    )
