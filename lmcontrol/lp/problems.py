"""The paper's two linear programs as cvxpy problems, on the restricted (non-target) boxes.

``measure_lp`` writes the Lyapunov-measure LP (the paper's *lyaMeasLP*) and ``value_lp`` its dual,
the value-function LP (*lyaLP*). Both take a :class:`~lmcontrol.TransferModel` (or its
restricted data, :func:`lmcontrol.mdp.restrict`): ``P1, G1, m1`` on the n non-target boxes, M
controls:

primal (measure LP)
    ``min sum_a G1[a]' theta_a``  s.t. ``gamma sum_a P1[a]' theta_a - sum_a theta_a = -m1``,
    ``theta >= 0``.
dual (value LP)
    ``max m1' V``  s.t. ``V <= gamma P1[a] V + G1[a]`` for every a.

The controls are stacked so that each LP has one block constraint, whatever M:

* the primal has one flat variable ``theta`` of length ``M n`` (entry ``a n + j`` is
  theta^a_j), the equality ``gamma * (PT @ theta) - S @ theta == -m1`` with
  ``PT = [P1[0]' ... P1[M-1]']`` and ``S = [I ... I]``, and an *explicit* constraint
  ``theta >= 0`` (not ``Variable(nonneg=True)``: cvxpy's PDLP interface raises on nonneg
  variables, and a bound records no dual value);
* the dual has ``V`` of length n and the inequality ``R @ V <= gamma * (Pstack @ V) + Gflat``
  with ``R = [I; ...; I]``, ``Pstack = [P1[0]; ...; P1[M-1]]`` and ``Gflat = vec(G1)``.

gamma is a :class:`cvxpy.Parameter` and both problems are DPP, so a gamma sweep sets
``lp.gamma.value`` and calls ``lp.problem.solve(...)`` again without rebuilding: the second
compile only re-applies the parameter. gamma multiplies the *product* (``gamma * (PT @ theta)``),
never the matrix: a parameter-scaled matrix is DPP as well but exhausted memory at full size.

Sign conventions (the one statement for lmcontrol; checked in ``tests/test_lp.py``)
------------------------------------------------------------------------------------
For one and the same row, cvxpy's ``dual_value`` and HiGHS's ``row_dual`` have opposite signs:
cvxpy writes the Lagrangian of ``min c'x s.t. A x == b`` as ``c'x + y'(A x - b)``, HiGHS as
``c - A'y = z``; for ``min x0 + 2 x1 s.t. x0 + x1 == 1, x >= 0`` cvxpy returns
``dual_value = -1`` and HiGHS ``row_dual = +1``. Each of lmcontrol's LPs writes its balance row so
that the value function comes out with a plus sign:

* cvxpy measure LP (this module): the row is ``(gamma PT - S) theta == -m1``, so
  ``V = +balance.dual_value`` (no sign flip), and the reduced costs
  ``s_a = G1[a] + gamma P1[a] V - V >= 0`` are ``nonneg.dual_value``;
* highspy measure LP (:mod:`lmcontrol.solvers.highspy`): the row is
  ``sum_a (I - gamma P1[a]') theta_a = m1``, so ``V = +row_dual``;
* value LP: ``theta = bellman.dual_value`` in cvxpy (the multipliers of
  ``V <= gamma P V + G`` are returned nonnegative and satisfy
  ``sum_a (I - gamma P1[a]') theta_a = m1``); in highspy, minimized as ``-m' V``, the ``<=``
  rows have ``row_dual <= 0`` and ``theta = -row_dual``.

A solver's Farkas ray is offered with the sign that makes its larger entries positive; lmcontrol's
own Farkas check decides whether it proves anything, so no solver's ray sign is relied on.

Scaling
-------
``scale_m`` and ``scale_G`` divide the data before it enters cvxpy (``m1 / scale_m`` and
``G1 / scale_G``); first-order solvers (OSQP, SCS, PDLP) converge much better on data of
size one. The LP's optimal theta is linear in m and its optimal V linear in G, so
:meth:`values` multiplies back exactly: ``theta = scale_m * theta_scaled``,
``V = scale_G * V_scaled`` and ``objective = scale_m * scale_G * problem.value``.

Canonicalization backend
------------------------
lmcontrol's runner compiles with :data:`DEFAULT_CANON_BACKEND` = ``"SCIPY"``, the fastest of
cvxpy's backends on large models (measurements in ``benchmarks/results/solver_notes.md``); pass
``canon_backend=`` to override (to ``lmc.solve`` for the runner, to ``problem.solve`` for an LP
you solve yourself).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from ..errors import InputError, SolverError
from ..mdp.restricted import RestrictedMDP, restrict
from ..model.transfer import TransferModel
from ..validation import check_gamma

__all__ = ["MeasureLP", "ValueLP", "measure_lp", "value_lp", "DEFAULT_CANON_BACKEND",
           "restricted_data"]

#: cvxpy canonicalization backend used by lmcontrol's runner (fastest measured, see above).
DEFAULT_CANON_BACKEND = "SCIPY"


def _check_scale(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(name, value, "Give a positive finite number (1.0: no scaling).") from None
    if not np.isfinite(v) or v <= 0:
        raise InputError(name, value, "Give a positive finite number (1.0: no scaling).")
    return v


def restricted_data(model: TransferModel | RestrictedMDP
                    ) -> tuple[tuple[sp.csr_matrix, ...], np.ndarray, np.ndarray]:
    """``(P1, G1, m1)`` of a model or of restricted data, type-checked."""
    mdp = _chain(model)
    return mdp.P1, mdp.G1, mdp.m1


def _chain(model: TransferModel | RestrictedMDP) -> RestrictedMDP:
    if isinstance(model, RestrictedMDP):
        return model
    if not isinstance(model, TransferModel):
        raise InputError("model", type(model).__name__, "Pass an lmcontrol.TransferModel.")
    return restrict(model)


@dataclass
class _LPBase:
    problem: cp.Problem
    gamma: cp.Parameter
    constraints: list[cp.Constraint]
    n: int
    M: int
    scale_m: float = 1.0
    scale_G: float = 1.0
    info: dict[str, Any] = field(default_factory=dict)

    form: str = ""

    def objective(self) -> float:
        """The LP optimum in the unscaled data (``scale_m * scale_G * problem.value``)."""
        v = self.problem.value
        if v is None:
            return float("nan")
        return float(v) * self.scale_m * self.scale_G

    def _need_solution(self, value: Any, what: str) -> np.ndarray:
        if value is None:
            raise SolverError(f"the {self.form} LP has no value for {what}: solve it first "
                              f"(status {self.problem.status!r})")
        return np.asarray(value, dtype=float)


@dataclass
class MeasureLP(_LPBase):
    """The primal (Lyapunov-measure) LP, built by :func:`measure_lp`.

    Attributes
    ----------
    problem
        The ``cvxpy.Problem``: ``min Gflat' theta`` s.t. ``balance``, ``nonneg``.
    gamma
        ``cvxpy.Parameter`` (nonneg); set ``gamma.value`` and re-solve for a sweep.
    theta
        Flat ``cvxpy.Variable(M * n)``; entry ``a * n + j`` is theta^a_j (scaled by
        ``1 / scale_m``).
    balance
        The equality ``gamma * (PT @ theta) - S @ theta == -m1 / scale_m``.
    nonneg
        The explicit ``theta >= 0``; its dual values are the reduced costs.
    constraints
        ``[balance, nonneg]``.
    n, M
        Number of non-target boxes and of controls.
    scale_m, scale_G
        The data scaling (see module docstring); :meth:`values` undoes it.
    """

    # required, keyword-only (the base's fields have defaults): measure_lp always sets them
    theta: cp.Variable = field(kw_only=True)
    balance: cp.Constraint = field(kw_only=True)
    nonneg: cp.Constraint = field(kw_only=True)
    form: str = "primal"

    def theta_matrix(self) -> np.ndarray:
        """``(M, n)`` theta from the variable, unscaled: ``out[a, j]`` = theta^a_j."""
        t = self._need_solution(self.theta.value, "theta")
        return self.scale_m * t.reshape(self.M, self.n)

    def values(self) -> tuple[np.ndarray, np.ndarray]:
        """``(V, theta)``, unscaled: theta from the variable, V from the equality's dual.

        ``V = balance.dual_value`` with no sign flip (see module docstring).
        """
        theta = self.theta_matrix()
        V = self._need_solution(self.balance.dual_value, "the balance dual (V)")
        return self.scale_G * V.reshape(self.n), theta

    def reduced_costs(self) -> np.ndarray:
        """``(M, n)`` multipliers of ``theta >= 0``: ``s_a = G1[a] + gamma P1[a] V - V``."""
        s = self._need_solution(self.nonneg.dual_value, "the theta >= 0 dual")
        return self.scale_G * s.reshape(self.M, self.n)


@dataclass
class ValueLP(_LPBase):
    """The dual (value-function) LP, built by :func:`value_lp`.

    Attributes
    ----------
    problem
        The ``cvxpy.Problem``: ``max m1' V`` s.t. ``bellman``.
    gamma
        ``cvxpy.Parameter`` (nonneg); set ``gamma.value`` and re-solve for a sweep.
    V
        ``cvxpy.Variable(n)`` (scaled by ``1 / scale_G``).
    bellman
        The stacked ``R @ V <= gamma * (Pstack @ V) + Gflat / scale_G`` (M n rows, row
        ``a * n + j`` is control a on box j); its dual values are theta.
    constraints
        ``[bellman]``.
    """

    # required, keyword-only (the base's fields have defaults): value_lp always sets them
    V: cp.Variable = field(kw_only=True)
    bellman: cp.Constraint = field(kw_only=True)
    form: str = "dual"

    def theta_matrix(self) -> np.ndarray:
        """``(M, n)`` theta from the Bellman constraints' duals, unscaled."""
        t = self._need_solution(self.bellman.dual_value, "the Bellman duals (theta)")
        return self.scale_m * t.reshape(self.M, self.n)

    def values(self) -> tuple[np.ndarray, np.ndarray]:
        """``(V, theta)``, unscaled: V from the variable, theta from the constraint duals."""
        V = self._need_solution(self.V.value, "V")
        return self.scale_G * V.reshape(self.n), self.theta_matrix()


def _gamma_param(gamma: float) -> cp.Parameter:
    return cp.Parameter(nonneg=True, value=check_gamma(gamma), name="gamma")


def measure_lp(model: TransferModel | RestrictedMDP, gamma: float = 1.05, *, scale_m: float = 1.0,
               scale_G: float = 1.0) -> MeasureLP:
    """The primal Lyapunov-measure LP (lyaMeasLP) as a cvxpy problem.

    Parameters
    ----------
    model
        The :class:`~lmcontrol.TransferModel`; its restricted (non-target) data is used.
    gamma
        Initial value of the gamma parameter.
    scale_m, scale_G
        Divide m and G by these before building (1.0: none); undone by :meth:`MeasureLP.values`.

    Returns
    -------
    MeasureLP
        Holding the problem, the gamma parameter, ``theta`` and the constraints.

    Examples
    --------
    >>> lp = measure_lp(model, gamma=1.05)             # doctest: +SKIP
    >>> lp.problem.solve(solver="HIGHS")               # doctest: +SKIP
    >>> V, theta = lp.values()                         # doctest: +SKIP
    """
    P1, G1, m1 = restricted_data(model)
    sm, sg = _check_scale("scale_m", scale_m), _check_scale("scale_G", scale_G)
    M, n = len(P1), P1[0].shape[0]
    g = _gamma_param(gamma)
    PT = sp.hstack([Pa.T for Pa in P1], format="csr")
    S = sp.hstack([sp.identity(n, format="csr")] * M, format="csr")
    theta = cp.Variable(M * n, name="theta")
    balance = g * (PT @ theta) - S @ theta == -(m1 / sm)
    nonneg = theta >= 0
    obj = cp.Minimize((np.asarray(G1, dtype=float).ravel() / sg) @ theta)
    prob = cp.Problem(obj, [balance, nonneg])
    return MeasureLP(problem=prob, gamma=g, constraints=[balance, nonneg], n=n, M=M,
                     scale_m=sm, scale_G=sg, theta=theta, balance=balance, nonneg=nonneg)


def value_lp(model: TransferModel | RestrictedMDP, gamma: float = 1.05, *, scale_m: float = 1.0,
             scale_G: float = 1.0) -> ValueLP:
    """The dual value-function LP (lyaLP) as a cvxpy problem.

    Parameters
    ----------
    model
        The :class:`~lmcontrol.TransferModel`; its restricted (non-target) data is used.
    gamma
        Initial value of the gamma parameter.
    scale_m, scale_G
        Divide m and G by these before building (1.0: none); undone by :meth:`ValueLP.values`.

    Returns
    -------
    ValueLP
        Holding the problem, the gamma parameter, ``V`` and the stacked Bellman constraint.
    """
    mdp = _chain(model)
    G1, m1 = mdp.G1, mdp.m1
    sm, sg = _check_scale("scale_m", scale_m), _check_scale("scale_G", scale_G)
    M, n = mdp.M, mdp.n
    g = _gamma_param(gamma)
    Pstack = mdp.stacked  # the kernel's stacked P^1_a, not a second copy
    R = sp.vstack([sp.identity(n, format="csr")] * M, format="csr")
    V = cp.Variable(n, name="V")
    bellman = R @ V <= g * (Pstack @ V) + np.asarray(G1, dtype=float).ravel() / sg
    prob = cp.Problem(cp.Maximize((m1 / sm) @ V), [bellman])
    return ValueLP(problem=prob, gamma=g, constraints=[bellman], n=n, M=M, scale_m=sm,
                   scale_G=sg, V=V, bellman=bellman)
