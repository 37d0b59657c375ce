"""The full cart-pole: cart position and velocity, pole angle and angular velocity (4-d).

The paper's 2-d model (:mod:`lmcontrol.model.systems.pendulum`) is the angle subsystem of the
standard cart-pole (a uniform pole of mass m and half-length l on a cart of mass M, pushed by a
horizontal force u): with the pole angle theta (0 = upright) and the cart position x_c,

    theta'' = (a sin theta - m_r theta'^2 sin theta cos theta - b cos(theta) u)
              / (den - m_r cos^2 theta)  -  2 zeta sqrt(a) theta'
    x_c''   = (u + m l (theta'^2 sin theta - theta'' cos theta)) / (M + m)

with g = 9.8, l = 0.5, m = 2, M = 8, m_r = m / (m + M), a = g / l, b = m_r / (m l) =
1 / ((M + m) l) and den = 1.33 (the paper's value of 4/3, the rod's moment of inertia about its
end over m l^2). The first line is the paper's equation (``0.5 m_r theta'^2 sin 2 theta`` is
the same term), so the angle dynamics do not depend on the cart: the (theta, theta') part of a
4-d trajectory is the 2-d pendulum's trajectory. The second line is the horizontal momentum
balance of cart and pole, ``(M + m) x_c'' + m l (theta'' cos theta - theta'^2 sin theta) = u``;
it holds whatever torque acts at the joint, so the random damping (a joint torque) enters it
through theta'' only, and with u = 0 the horizontal momentum ``(M + m) x_c' + m l theta' cos
theta`` is conserved exactly. Without damping the two lines are the Euler-Lagrange equations
of the cart-pole, ``den l theta'' + x_c'' cos theta = g sin theta`` being the angle's
(``tests/test_cartpole.py`` checks the momentum balance, this equation and the angle subsystem
against the 2-d model).

Noise, as in the paper: ``"damping"`` (zeta uniform on [-sigma, sigma], 10 quantized values)
or ``"erasure"`` (the force is applied with probability p and lost otherwise: u is multiplied
by xi in both equations, as in the 2-d model's erasure reading).
"""

from __future__ import annotations

import numpy as np

from ...errors import InputError
from ...kernels import sincos
from ...validation import check_int
from ..grid import Domain
from .base import (
    ControlledSystem,
    QuadraticCost,
)
from .pendulum import PENDULUM_CONSTANTS, paper_noise

__all__ = ["cart_pole_4d", "cart_pole_damping_field", "cart_pole_erasure_field",
           "CART_POLE_DOMAIN", "CART_POLE_NAMES", "CART_POLE_UNITS"]

#: State order and labels of :func:`cart_pole_4d`: cart position, cart velocity, pole angle,
#: pole angular velocity.
CART_POLE_NAMES = ("x", "xdot", "theta", "thetadot")
CART_POLE_UNITS = ("m", "m/s", "rad", "rad/s")
#: Default domain: the cart within +-3 m at +-3 m/s, the pole's full circle (periodic) at
#: +-10 rad/s (the paper's angular velocity range).
CART_POLE_DOMAIN = ((-3.0, 3.0), (-3.0, 3.0), (-np.pi, np.pi), (-10.0, 10.0))

_C = PENDULUM_CONSTANTS
_M = _C["M"]
_MP = _C["m"]
_L = _C["l"]
_M_R = _MP / (_MP + _M)
_A = _C["g"] / _C["l"]
_B = _M_R / (_MP * _L)
_DEN = _C["den"]
_DAMP = 2.0 * float(np.sqrt(_A))
_ML = _MP * _L
_TOTAL = _M + _MP


def cart_pole_damping_field(x, u, xi, out):
    """The cart-pole's vector field with joint damping ``zeta = xi[0]`` (coordinate-major).

    ``x[0]`` cart position, ``x[1]`` cart velocity, ``x[2]`` pole angle, ``x[3]`` angular
    velocity, ``u[0]`` the force on the cart.
    """
    th = x[2]
    om = x[3]
    s, co = sincos(th)
    num = _A * s - _M_R * om * om * s * co - _B * co * u[0]
    acc = num / (_DEN - _M_R * co * co) - _DAMP * xi[0] * om
    out[0] = x[1]
    out[1] = (u[0] + _ML * (om * om * s - acc * co)) / _TOTAL
    out[2] = om
    out[3] = acc


def cart_pole_erasure_field(x, u, xi, out):
    """The cart-pole's vector field with the force multiplied by ``xi[0]`` (1 received,
    0 erased), no damping."""
    th = x[2]
    om = x[3]
    s, co = sincos(th)
    f = xi[0] * u[0]
    num = _A * s - _M_R * om * om * s * co - _B * co * f
    acc = num / (_DEN - _M_R * co * co)
    out[0] = x[1]
    out[1] = (f + _ML * (om * om * s - acc * co)) / _TOTAL
    out[2] = om
    out[3] = acc


def cart_pole_4d(
    noise: str = "damping",
    sigma: float = 0.1,
    p: float = 0.85,
    n_noise: int = 10,
    dt: float = 0.1,
    substeps: int = 10,
    controls: np.ndarray | None = None,
    domain: tuple[tuple[float, float], ...] = CART_POLE_DOMAIN,
    cost: QuadraticCost | None = None,
) -> ControlledSystem:
    """The full cart-pole as a :class:`ControlledSystem` (see the module docstring).

    Parameters
    ----------
    noise
        ``"damping"`` (zeta ~ U[-sigma, sigma], the paper's Case 1), ``"erasure"`` (the force
        is applied with probability p, lost otherwise: Case 2) or ``"none"``.
    sigma
        Half-width of the damping interval.
    p
        Probability that the force is received (erasure probability 1 - p).
    n_noise
        Quantized damping values (10 in the paper).
    dt
        Sampling period in seconds (0.1, as the paper).
    substeps
        RK4 steps per period.
    controls
        Force values in N; default the paper's ``{-80, -70, ..., 80}`` (17 values).
    domain
        Four ``(low, high)`` bounds in the state order ``(x, xdot, theta, thetadot)``; the
        angle is periodic (give its full circle, e.g. ``(-pi, pi)``). Default
        :data:`CART_POLE_DOMAIN`.
    cost
        Stage cost; default ``x^2 + xdot^2 + theta^2 + thetadot^2 + u^2`` (the paper's cost on
        the pendulum's coordinates, extended to the cart's), a :class:`QuadraticCost`.

    Returns
    -------
    ControlledSystem
        State ``(x, xdot, theta, thetadot)`` in (m, m/s, rad, rad/s), force u in N,
        equilibrium at the origin (pole upright, cart at rest at x = 0).
    """
    if isinstance(dt, bool) or not isinstance(dt, int | float) or not (
            np.isfinite(dt) and dt > 0):
        raise InputError("dt", dt, "Give a positive sampling period.")
    substeps = check_int("substeps", substeps, minimum=1)
    if controls is None:
        controls = np.arange(-80.0, 80.0 + 1e-9, 10.0)
    try:
        bounds = np.asarray(domain, dtype=float)
    except (TypeError, ValueError):
        bounds = np.zeros(0)
    if bounds.shape != (4, 2):
        raise InputError("domain", domain, "Give four (low, high) bounds, in the order (x, "
                         "xdot, theta, thetadot).")
    kind, nz, nominal, free = paper_noise(noise, sigma, p, n_noise)
    field = cart_pole_erasure_field if kind == "erasure" else cart_pole_damping_field
    name = {"damping": f"cart-pole 4-d, random damping sigma={sigma:g}",
            "erasure": f"cart-pole 4-d, input erasure 1-p={1 - p:g}",
            "none": "cart-pole 4-d, deterministic"}[kind]
    return ControlledSystem.from_vector_field(
        field, float(dt), substeps,
        domain=Domain(bounds[:, 0], bounds[:, 1], periodic=[False, False, True, False],
                      names=CART_POLE_NAMES, units=CART_POLE_UNITS),
        controls=np.asarray(controls, dtype=float),
        noise=nz,
        cost=QuadraticCost(Q=1.0, R=1.0) if cost is None else cost,
        equilibrium=np.zeros(4),
        name=name,
        nominal_noise=nominal,
        params={"noise": kind, "sigma": sigma, "p": p, "dt": float(dt), "substeps": substeps,
                "n_noise": n_noise, "domain": bounds.tolist()},
        control_names=("u",),
        control_units=("N",),
        control_free_noise=free,
    )
