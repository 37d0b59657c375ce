"""Local control near the equilibrium: linearization and a saturated LQR law.

Inside the target set the LP policy is undefined (its boxes were removed); the paper assumes a
local controller there. lmcontrol's default is the discrete-time LQR law of the linearization at
the equilibrium, saturated to the control set's bounds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from ..errors import InputError
from ..model.grid import Domain
from ..model.systems.base import ControlledSystem

__all__ = ["linearize", "lqr_gain", "LQRController", "lqr_controller", "check_system",
           "format_vector"]


def check_system(system: Any) -> ControlledSystem:
    """Validate a system argument."""
    if not isinstance(system, ControlledSystem):
        raise InputError("system", type(system).__name__, "Pass an lmcontrol ControlledSystem "
                         "(e.g. lmc.systems.cart_pendulum()).")
    return system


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
    check_system(system)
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
    domain
        The state domain, for the wrap-around difference.
    """

    K: np.ndarray
    equilibrium: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    domain: Domain

    def __call__(self, x: np.ndarray) -> np.ndarray:
        e = self.domain.difference(np.asarray(x, dtype=float), self.equilibrium)
        return np.clip(-e @ self.K.T, self.u_min, self.u_max)

    @property
    def description(self) -> str:
        gain = np.array2string(self.K, precision=4, separator=", ")
        lo, hi = format_vector(self.u_min), format_vector(self.u_max)
        return f"saturated LQR u = clip(-K (x - x_eq), {lo}, {hi}), K = {gain}"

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
    return LQRController(K, system.equilibrium.copy(), c.min(axis=0), c.max(axis=0),
                         system.domain)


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


def format_vector(v: np.ndarray) -> str:
    """A vector as ``"1, 2"`` (a scalar as ``"1"``) for messages and descriptions."""
    v = np.atleast_1d(v)
    text = ", ".join(f"{float(t):g}" for t in v)
    return text if v.size == 1 else f"[{text}]"
