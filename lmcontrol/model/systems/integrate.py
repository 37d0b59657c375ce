"""Fixed-step integration of vector fields over one sampling period.

:func:`rk4` integrates any vectorized right-hand side. :class:`RK4Flow` is the map of a sampled
continuous-time system written as a *vector field* once (coordinate-major, see
:mod:`lmcontrol.kernels`): numpy evaluates it for every point at once, and the compiled
kernels of the Ulam build and of the closed-loop simulation evaluate the same function.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ...errors import InputError
from ...validation import check_int

__all__ = ["rk4", "RK4Flow", "VectorField", "check_vector_field"]

#: ``field(x, u, xi, out)``: writes ``xdot[k]`` into ``out[k]`` for coordinates ``x[k]``,
#: controls ``u[k]`` and noise ``xi[k]`` (coordinate-major; see :mod:`lmcontrol.kernels`).
VectorField = Callable[[Any, Any, Any, Any], None]


def rk4(
    f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, dt: float, substeps: int
) -> np.ndarray:
    """Integrate ``xdot = f(x)`` from ``x`` over ``dt`` with ``substeps`` classical RK4 steps.

    ``f`` acts on arrays of points ``(n, q)``; every point takes the same steps, so the call is
    vectorized over points. Parameters held fixed over the period (control, noise) are closed
    over by ``f``.
    """
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


@dataclass(frozen=True)
class RK4Flow:
    """The map ``T(x, u, xi)``: ``xdot = field(x, u, xi)`` integrated over ``dt`` by ``substeps``
    classical RK4 steps, with u and xi held over the period (zero-order hold).

    Use it as the ``step`` of a :class:`~lmcontrol.model.systems.ControlledSystem` (or build the
    system with ``ControlledSystem.from_vector_field``): numpy then evaluates the field on
    ``(q, n)`` coordinate-major views, and :func:`lmcontrol.discretize` and
    :func:`lmcontrol.simulate` run the same field through compiled kernels when numba is
    installed.

    Parameters
    ----------
    vector_field
        ``field(x, u, xi, out)``, coordinate-major (``x[k]`` is coordinate k of every point);
        numba-compatible for the compiled path (arithmetic and numpy functions; see
        :mod:`lmcontrol.kernels`).
    dt
        The sampling period.
    substeps
        RK4 steps per period.
    """

    vector_field: VectorField
    dt: float
    substeps: int

    def __post_init__(self) -> None:
        if not callable(self.vector_field):
            raise InputError("vector_field", self.vector_field,
                             "Pass a function field(x, u, xi, out) that writes xdot[k] into "
                             "out[k].")
        dt = self.dt
        if isinstance(dt, bool) or not isinstance(dt, int | float | np.floating) or not (
                np.isfinite(dt) and dt > 0):
            raise InputError("dt", dt, "Give a positive sampling period.")
        object.__setattr__(self, "dt", float(dt))
        object.__setattr__(self, "substeps", check_int("substeps", self.substeps, minimum=1))

    def derivative(self, x: np.ndarray, u: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """``xdot`` at the points ``x (n, q)`` with ``u (n, d)`` and ``xi (n, p)`` (numpy)."""
        out = np.empty_like(x)
        self.vector_field(x.T, u.T, xi.T, out.T)
        return out

    def __call__(self, x: np.ndarray, u: np.ndarray, xi: np.ndarray) -> np.ndarray:
        """The numpy path: the images of the points ``x (n, q)``."""
        x = np.asarray(x, dtype=float)
        uT, xiT = np.asarray(u, dtype=float).T, np.asarray(xi, dtype=float).T

        def f(z: np.ndarray) -> np.ndarray:
            out = np.empty_like(z)
            self.vector_field(z.T, uT, xiT, out.T)
            return out

        return rk4(f, x, self.dt, self.substeps)

    def with_substeps(self, substeps: int) -> RK4Flow:
        """The same flow with another number of RK4 steps per period."""
        return replace(self, substeps=substeps)

    @property
    def step_size(self) -> float:
        """``dt / substeps``."""
        return self.dt / self.substeps


_CONVENTION = (
    "A vector field is called coordinate-major: x[k] is coordinate k of every point (an array "
    "over points), u[k] and xi[k] likewise, and it writes xdot[k] into out[k] (e.g. "
    "out[0] = x[1]; out[1] = -x[0] + u[0]). Row-major code such as x[:, 0] reads one point "
    "instead of one coordinate."
)


def check_vector_field(field: Callable[[Any, Any, Any, Any], object], x: np.ndarray,
                       u: np.ndarray, xi: np.ndarray) -> None:
    """Call ``field`` on probe points and refuse the usual mistakes with a message that says
    what to write instead.

    The field is evaluated twice (numpy path) on ``x (n, q)``, ``u (n, d)``, ``xi (n, p)``
    with ``out`` prefilled by two different sentinels: a coordinate still holding the
    sentinel in both runs was never written. Refused: an exception (typically an index or
    shape error of row-major code), a changed input, a coordinate never written (with a hint
    when the field *returned* its derivative instead). Values are not judged: a field may be
    non-finite somewhere (:func:`lmcontrol.discretize` reports where). ``field`` is typed as
    any callable of four arguments, not :data:`VectorField`: it is the user's function, not
    yet checked, and one that returns its derivative gets the hint.

    Raises
    ------
    InputError
        Naming ``vector_field``, what went wrong and the convention.
    """
    n, q = x.shape
    d, p = u.shape[1], xi.shape[1]
    where = (f"when called on {n} probe points ({q} state, {d} control and {p} noise "
             "coordinates)")
    stale = np.ones((n, q), dtype=bool)
    returned = None
    for fill in (np.nan, 7.25e300):
        out = np.full((n, q), fill)
        xs, us, xis = x.copy(), u.copy(), xi.copy()
        try:
            with np.errstate(all="ignore"):
                returned = field(xs.T, us.T, xis.T, out.T)
        except Exception as e:
            raise InputError("vector_field", getattr(field, "__name__", field),
                             f"It raised {type(e).__name__}: {e} {where}. {_CONVENTION}",
                             problem="the field fails on probe points") from e
        if not (np.array_equal(xs, x) and np.array_equal(us, u) and np.array_equal(xi, xis)):
            raise InputError("vector_field", getattr(field, "__name__", field),
                             f"It changed its inputs x, u or xi {where}; write only into "
                             "out.", problem="the field writes into its inputs")
        stale &= np.isnan(out) if np.isnan(fill) else out == fill
    if stale.any():
        never = np.all(stale, axis=0)
        if never.any():
            missing = ", ".join(f"out[{k}]" for k in np.nonzero(never)[0])
            hint = (" It returned a value instead: the return value is ignored, write into "
                    "out." if returned is not None else "")
            what = f"It never wrote {missing} {where}.{hint}"
        else:
            what = (f"It wrote only some points of out {where}: out[:, k] = ... writes "
                    "one point, not one coordinate.")
        raise InputError("vector_field", getattr(field, "__name__", field),
                         f"{what} {_CONVENTION}", problem="the field leaves values unwritten")
