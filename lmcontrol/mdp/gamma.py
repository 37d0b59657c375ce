"""The largest stabilizable gamma of a model: the paper's gamma_bar_N.

The primal (Lyapunov-measure) LP is feasible at gamma exactly when some policy u makes
``gamma P^1_u`` transient, i.e. ``gamma < gamma_max = 1 / rho*`` with
``rho* = min_u rho(P^1_u)`` (rows chosen independently, so the minimum is attained by one
policy). :func:`gamma_max` computes ``rho*`` by the selective greedy spectral method
(:func:`lmcontrol.mdp.spectral.min_spectral_radius`) and returns a *certified* bracket:

* ``lower``: the returned policy u has a positive vector x with ``lower * P^1_u x < x``,
  proved with rounding-error bounds (``lower_verified``;
  :func:`lmcontrol.mdp.rounding.collatz_wielandt_upper`): ``lower P^1_u`` is transient, so
  its closed-loop Lyapunov measure ``mu = sum_k (lower P^1_u')^k m`` is a feasible point of the
  LP at every ``gamma <= lower``. (Re-solving for mu there is no check at all: at a hair below
  gamma_max the system is too ill-conditioned for any float solve to decide its sign.)
* ``upper``: a vector ``w >= 0``, ``w != 0`` with ``upper * P^1_a w >= w`` for every control
  a, a Farkas certificate that the primal LP is infeasible at ``upper`` and beyond
  (``upper_verified``: proved with rounding-error bounds by
  :func:`lmcontrol.mdp.farkas.check_farkas`).

Special cases: when some box cannot reach the target under any control, ``rho* = 1`` and
``gamma_max = 1`` (every gamma < 1 is feasible, no gamma >= 1 is); when some policy reaches the
target surely in a bounded number of steps (nilpotent closed loop), ``gamma_max = inf``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InputError
from ..model.transfer import TransferModel
from ..validation import check_float, check_max_iter, check_time_limit
from .farkas import check_farkas, farkas_lower_bound
from .graph import nilpotent_policy, unreachable_boxes, unreachable_message
from .restricted import restrict
from .rounding import collatz_wielandt_upper, down
from .spectral import min_spectral_radius

__all__ = ["GammaMax", "gamma_max"]

#: The upper end is first tried this many ulps (relative) above ``1 / rho_lower``: the Farkas
#: vector's tightest rows then hold in floating point with their error bounds, not only in
#: exact rational arithmetic (much slower); the bracket widens by ~1e-14, far below any
#: tolerance.
UPPER_ULPS = 64


@dataclass(frozen=True)
class GammaMax:
    """The largest stabilizable gamma, with its certified bracket.

    Attributes
    ----------
    value
        Midpoint of ``[lower, upper]`` (``inf`` when every gamma is stabilizable).
    lower
        Certified feasible: the LP is feasible for every gamma <= lower (for the reachability
        case, every gamma < 1).
    upper
        Certified infeasible: the LP is infeasible for every gamma >= upper.
    accuracy
        ``(upper - lower) / lower``, the relative width achieved.
    tol
        The relative width asked for.
    method
        ``"spectral policy iteration"``, ``"reachability"`` or ``"nilpotent policy"``.
    policy
        ``(N,)`` the policy attaining the smallest spectral radius found (-1 on target boxes);
        None in the reachability case.
    rho_lower, rho_upper
        The bracket on ``rho* = min_u rho(P^1_u) = 1 / gamma_max``.
    lower_verified, upper_verified
        Whether the two ends passed the independent re-checks described in the module.
    converged
        Whether ``accuracy <= tol`` was reached.
    certificate
        ``(N,)`` the Farkas vector w behind ``upper`` (0 on target boxes), or None.
    iterations, time
        Perron-vector computations (policies bounded) and seconds.
    message
        What the numbers mean.
    """

    value: float
    lower: float
    upper: float
    accuracy: float
    tol: float
    method: str
    policy: np.ndarray | None
    rho_lower: float
    rho_upper: float
    lower_verified: bool
    upper_verified: bool
    converged: bool
    certificate: np.ndarray | None = field(repr=False)
    iterations: int
    time: float
    message: str = ""

    def summary(self) -> str:
        """A readable account of the bracket."""
        lines = [
            f"gamma_max = {self.value:.10g}  in [{self.lower:.10g}, {self.upper:.10g}]"
            f"  (relative width {self.accuracy:.1e}, asked {self.tol:.0e}; {self.method})",
            f"  min_u rho(P^1_u) in [{self.rho_lower:.10g}, {self.rho_upper:.10g}]",
            f"  lower end {'verified' if self.lower_verified else 'NOT verified'} feasible, "
            f"upper end {'verified' if self.upper_verified else 'NOT verified'} infeasible; "
            f"{self.iterations} iterations, {self.time:.3g} s",
        ]
        if self.message:
            lines.append(f"  {self.message}")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (policy and certificate left out)."""
        return {k: getattr(self, k) for k in (
            "value", "lower", "upper", "accuracy", "tol", "method", "rho_lower", "rho_upper",
            "lower_verified", "upper_verified", "converged", "iterations", "time", "message")}


def gamma_max(
    model: TransferModel,
    tol: float = 1e-6,
    *,
    max_iter: int = 2000,
    time_limit: float | None = None,
    verify: bool = True,
) -> GammaMax:
    """The largest gamma at which the paper's LP is feasible (the paper's gamma_bar_N).

    Parameters
    ----------
    model
        The :class:`~lmcontrol.TransferModel`.
    tol
        Relative width of the certified bracket: ``upper - lower <= tol * lower``.
    max_iter
        Iterations of the spectral method at most (policies, for the greedy method).
    time_limit
        Seconds (the bracket reached so far is returned, with ``converged=False``).
    verify
        Prove the lower end with rounding-error bounds (else ``lower_verified`` is False).

    Returns
    -------
    GammaMax
        ``value``, the certified ``[lower, upper]``, the minimizing policy and the proofs.

    Notes
    -----
    Where neither reachability nor a nilpotent policy decides it, the tolerance is split: the
    spectral method (:func:`~lmcontrol.mdp.spectral.min_spectral_radius`) is asked for a
    bracket on ``rho*`` of relative width ``tol / 2``, and the lower end is ``1 /
    rho_upper`` divided by ``1 + tol / 10``, a margin inside the proved region (rounded down
    where it is verified).

    Examples
    --------
    >>> gm = gamma_max(model)                      # doctest: +SKIP
    >>> lmc.solve(model, gamma=0.99 * gm.lower)    # feasible    # doctest: +SKIP
    """
    t0 = time.perf_counter()
    if not isinstance(model, TransferModel):
        raise InputError("model", type(model).__name__, "Pass an lmcontrol.TransferModel.")
    tol = check_float("tol", tol, example="1e-6")
    if not 1e-13 <= tol < 1:  # (nonpositive, NaN and too tight alike)
        raise InputError("tol", tol, "Give a relative tolerance in [1e-13, 1), e.g. 1e-6.")
    max_iter = check_max_iter(max_iter)
    time_limit = check_time_limit(time_limit)
    if not isinstance(verify, bool):
        raise InputError("verify", verify, "Give True or False.")
    mdp = restrict(model)
    found = _by_reachability(model, mdp, tol, t0)
    if found is None:
        found = _by_nilpotent_policy(model, mdp, tol, t0)
    if found is None:
        found = _by_spectral_iteration(model, mdp, tol, max_iter, time_limit, verify, t0)
    return found


def _by_reachability(model: TransferModel, mdp: Any, tol: float, t0: float) -> GammaMax | None:
    """Some box cannot reach the target: gamma_max = 1 (feasible exactly for gamma < 1)."""
    unreach = unreachable_boxes(mdp)
    if not unreach.any():
        return None
    w = unreach.astype(float)
    # 1 up to rounding of the row sums: an unreachable box keeps all its mass among them
    lam = farkas_lower_bound(mdp, w)
    upper = max(1.0, 1.0 / lam)
    upper, upper_ok = _verified_upper(mdp, w, upper)
    return GammaMax(
        value=1.0, lower=1.0, upper=upper, accuracy=max(0.0, upper - 1.0), tol=tol,
        method="reachability", policy=None, rho_lower=min(1.0, lam), rho_upper=1.0,
        lower_verified=True, upper_verified=upper_ok,
        converged=True, certificate=model.expand(w), iterations=0,
        time=time.perf_counter() - t0,
        message=unreachable_message(unreach, model.nontarget)
        + "; the LP is feasible exactly for gamma < 1 (gamma_max = 1 is not attained)")


def _by_nilpotent_policy(model: TransferModel, mdp: Any, tol: float,
                         t0: float) -> GammaMax | None:
    """A policy reaches the target surely in bounded time: every gamma is stabilizable."""
    nil = nilpotent_policy(mdp)
    if nil is None:
        return None
    return GammaMax(
        value=float("inf"), lower=float("inf"), upper=float("inf"), accuracy=0.0, tol=tol,
        method="nilpotent policy", rho_lower=0.0, certificate=None,
        policy=model.expand(np.asarray(nil, dtype=np.int64), fill=-1),
        rho_upper=0.0, lower_verified=True, upper_verified=True, converged=True,
        iterations=0, time=time.perf_counter() - t0,
        message="a policy reaches the target surely within a bounded number of steps "
                "(its closed loop P^1_u is nilpotent, rho = 0): every gamma is stabilizable")


def _by_spectral_iteration(model: TransferModel, mdp: Any, tol: float, max_iter: int,
                           time_limit: float | None, verify: bool, t0: float) -> GammaMax:
    """The greedy spectral method's bracket on rho*, both ends proved again here."""
    sr = min_spectral_radius(mdp, tol=0.5 * tol, max_iter=max_iter, time_limit=time_limit)
    rho_lo, rho_hi = sr.lower, sr.upper
    lower = (1.0 / rho_hi) / (1.0 + 0.1 * tol)  # slightly inside the region sr found
    lower_ok = False
    if verify:  # proved again from the policy's vector, with rounding-error bounds
        proved = collatz_wielandt_upper(mdp.closed_loop(sr.policy), sr.x)
        if np.isfinite(proved):  # (> 0: a Collatz-Wielandt bound of a positive x)
            rho_hi = max(rho_hi, proved)
            lower = float(down(down(1.0 / rho_hi) / (1.0 + 0.1 * tol)))
            lower_ok = True
    # upper end: the Farkas vector, re-checked (bumped by a few ulps where rounding needs it)
    if rho_lo > 0:
        upper, upper_ok = _verified_upper(mdp, sr.w, 1.0 / rho_lo, UPPER_ULPS)
    else:
        upper, upper_ok = float("inf"), False
    accuracy = (upper - lower) / lower if np.isfinite(upper) else float("inf")
    converged = bool(accuracy <= tol)
    msg = ("feasible (LP solvable) for every gamma <= lower, infeasible for every "
           "gamma >= upper")
    if not converged:
        msg += f"; requested accuracy {tol:.0e} not reached ({sr.message})"
    return GammaMax(
        value=0.5 * (lower + upper) if np.isfinite(upper) else float("nan"), lower=lower,
        upper=upper, accuracy=accuracy, tol=tol, method="spectral policy iteration",
        policy=model.expand(np.asarray(sr.policy, dtype=np.int64), fill=-1),
        rho_lower=rho_lo, rho_upper=rho_hi,
        lower_verified=lower_ok, upper_verified=upper_ok, converged=converged,
        certificate=model.expand(sr.w), iterations=sr.iterations,
        time=time.perf_counter() - t0, message=msg)


def _verified_upper(mdp: Any, w: np.ndarray, upper: float, ulps: int = 0
                    ) -> tuple[float, bool]:
    """The first of ``upper (1 + k eps)`` for k = ulps, then k = 8 ulps, 16, 32, ... (where
    ``ulps`` is 0: 0, 8, 16, ..., as for an exact bound) at which w verifies as a Farkas vector
    (:func:`check_farkas`); eight tries."""
    eps = np.finfo(float).eps
    k = ulps
    for _ in range(8):
        bumped = upper * (1.0 + k * eps)
        if check_farkas(mdp, bumped, w).verified:
            return bumped, True
        k = max(8, 2 * k)
    return bumped, False
