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
from ...validation import check_float, check_int
from ..grid import Domain
from .base import (
    ControlledSystem,
    NoiseModel,
    bernoulli_noise,
    deterministic_noise,
    uniform_noise,
)
from .integrate import rk4

__all__ = ["cart_pendulum", "PENDULUM_CONSTANTS"]

PENDULUM_CONSTANTS = {"g": 9.8, "l": 0.5, "m": 2.0, "M": 8.0, "den": 1.33}

#: RK4 substeps per dt; tests/test_systems.py shows the error is below 1e-5 of a box width.
DEFAULT_SUBSTEPS = 10


def _vector_field(x: np.ndarray, u: np.ndarray, zeta: np.ndarray | float,
                  gain: np.ndarray | float) -> np.ndarray:
    c = PENDULUM_CONSTANTS
    m_r = c["m"] / (c["m"] + c["M"])
    a = c["g"] / c["l"]
    b = m_r / (c["m"] * c["l"])
    th, om = x[:, 0], x[:, 1]
    s, co = np.sin(th), np.cos(th)
    # sin(2x) = 2 sin(x) cos(x): one transcendental less per evaluation
    num = a * s - m_r * om * om * s * co - (gain * b) * co * u
    out = np.empty_like(x)
    out[:, 0] = om
    out[:, 1] = num / (c["den"] - m_r * co * co) - (2.0 * np.sqrt(a)) * zeta * om
    return out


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
    kind = noise.lower()
    nominal: np.ndarray | None = None
    nz: NoiseModel
    if kind == "damping":
        if not (sigma >= 0 and np.isfinite(sigma)):
            raise InputError("sigma", sigma, "Give a finite, nonnegative damping half-width.")
        nz = uniform_noise(-sigma, sigma, n_noise) if sigma > 0 else deterministic_noise()

        def step(x: np.ndarray, u: np.ndarray, xi: np.ndarray) -> np.ndarray:
            uu, zeta = u[:, 0], xi[:, 0]
            return rk4(lambda z: _vector_field(z, uu, zeta, 1.0), x, dt, substeps)

        name = f"cart pendulum, random damping sigma={sigma:g}"
    elif kind == "erasure":
        nz = bernoulli_noise(p)
        nominal = np.array([1.0])

        def step(x: np.ndarray, u: np.ndarray, xi: np.ndarray) -> np.ndarray:
            uu, gain = u[:, 0], xi[:, 0]
            return rk4(lambda z: _vector_field(z, uu, 0.0, gain), x, dt, substeps)

        name = f"cart pendulum, input erasure 1-p={1 - p:g}"
    elif kind == "none":
        nz = deterministic_noise()

        def step(x: np.ndarray, u: np.ndarray, xi: np.ndarray) -> np.ndarray:
            return rk4(lambda z: _vector_field(z, u[:, 0], 0.0, 1.0), x, dt, substeps)

        name = "cart pendulum, deterministic"
    else:
        raise InputError("noise", noise, "Use 'damping' (Case 1), 'erasure' (Case 2) or 'none'.")

    def cost(x: np.ndarray, u: np.ndarray, xi: np.ndarray) -> np.ndarray:
        return x[:, 0] ** 2 + x[:, 1] ** 2 + np.sum(u**2, axis=1)

    (xl, xh), (yl, yh) = domain
    return ControlledSystem(
        step=step,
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
        dt=float(dt),
    )
