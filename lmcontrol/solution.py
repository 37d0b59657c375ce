"""The solution object every backend returns, with its certificate."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .certificate import Certificate

__all__ = ["Solution", "STATUSES", "OPTIMAL", "OPTIMAL_INACCURATE", "INFEASIBLE", "UNBOUNDED",
           "TIME_LIMIT", "ERROR", "STATUS_MEANING"]

OPTIMAL = "optimal"
OPTIMAL_INACCURATE = "optimal_inaccurate"
INFEASIBLE = "infeasible"
UNBOUNDED = "unbounded"
TIME_LIMIT = "time_limit"
ERROR = "error"
#: The shared set of statuses every backend maps its native status into.
STATUSES = (OPTIMAL, OPTIMAL_INACCURATE, INFEASIBLE, UNBOUNDED, TIME_LIMIT, ERROR)

STATUS_MEANING = {
    OPTIMAL: "certified optimal: lmcontrol's own certificate passed at strict tolerances",
    OPTIMAL_INACCURATE: "approximately optimal: the certificate passed only at loose tolerances",
    INFEASIBLE: "the Lyapunov-measure (primal) LP is infeasible at this gamma: no policy on "
                "this partition makes gamma P^1_u transient, so the target cannot be reached "
                "with geometric decay faster than 1/gamma; lower gamma (see lmc.gamma_max)",
    UNBOUNDED: "the value-function (dual) LP is unbounded at this gamma, which means the primal "
               "is infeasible: no stabilizing policy at this gamma; lower gamma "
               "(see lmc.gamma_max)",
    TIME_LIMIT: "the solver stopped at its time or iteration limit before reaching optimality",
    ERROR: "the solver failed, or its answer failed lmcontrol's certificate",
}


@dataclass
class Solution:
    """An answer to the paper's LPs, with where it came from and its certificate.

    Attributes
    ----------
    status
        One of :data:`STATUSES`; ``"optimal"`` only when :attr:`certificate` passed.
    objective
        ``m' V`` (equal to ``sum_a G^a' theta^a`` at the optimum); NaN when not solved.
    V
        ``(N,)`` value function, 0 on target boxes (None when not solved).
    theta
        ``(M, N)`` measures, ``theta[a, j]`` = theta^a_j, 0 on target boxes.
    policy
        ``(N,)`` control indices a(j), -1 on target boxes.
    mu
        ``(N,)`` Lyapunov measure of the extracted policy, 0 on target boxes.
    gamma, solver, form
        What was solved and by which backend (form ``"primal"`` or ``"dual"``).
    times
        Seconds: ``compile`` (modeling), ``solve`` (backend), ``total`` (incl. certificate).
    iterations
        Backend iterations (None when unknown).
    version, options
        Backend version and the options it ran with.
    certificate
        The :class:`~lmcontrol.certificate.Certificate` (None when there was nothing to check).
    message
        A sentence on what the status means for this run.
    native_status
        The backend's own status string.
    """

    status: str
    objective: float
    V: np.ndarray | None
    theta: np.ndarray | None
    policy: np.ndarray | None
    gamma: float
    solver: str
    form: str
    times: dict[str, float] = field(default_factory=dict)
    iterations: int | None = None
    version: str = ""
    options: dict[str, Any] = field(default_factory=dict)
    certificate: Certificate | None = None
    message: str = ""
    native_status: str = ""
    mu: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when the status is ``"optimal"`` (certified)."""
        return self.status == OPTIMAL

    def summary(self) -> str:
        lines = [
            f"{self.solver} ({self.form}) at gamma={self.gamma:g}: {self.status}"
            + (f" [{self.native_status}]" if self.native_status else ""),
            f"  objective {self.objective:.10g}; times: "
            + ", ".join(f"{k} {v:.3g}s" for k, v in self.times.items())
            + (f"; iterations {self.iterations}" if self.iterations is not None else ""),
        ]
        if self.message:
            lines.append(f"  {self.message}")
        if self.certificate is not None:
            lines.append("  " + self.certificate.summary().replace("\n", "\n  "))
        return "\n".join(lines)

    def __repr__(self) -> str:
        return (f"Solution(solver={self.solver!r}, form={self.form!r}, status={self.status!r}, "
                f"objective={self.objective:.10g}, gamma={self.gamma:g})")

    def to_dict(self, arrays: bool = False) -> dict[str, Any]:
        """A JSON-ready dict (arrays included when ``arrays=True``)."""
        out: dict[str, Any] = {
            "status": self.status, "objective": self.objective, "gamma": self.gamma,
            "solver": self.solver, "form": self.form, "times": dict(self.times),
            "iterations": self.iterations, "version": self.version,
            "options": {k: (v if isinstance(v, bool | int | float | str) or v is None
                            else repr(v)) for k, v in self.options.items()},
            "message": self.message, "native_status": self.native_status,
            "certificate": None if self.certificate is None else self.certificate.to_dict(),
        }
        if arrays:
            for k in ("V", "theta", "policy", "mu"):
                v = getattr(self, k)
                out[k] = None if v is None else np.asarray(v).tolist()
        return out
