"""The answer every backend returns: a :class:`Solution` that carries its own certificate."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .mdp.certificate import Certificate
from .mdp.farkas import FarkasCertificate
from .model.grid import BoxGrid
from .status import Status

__all__ = ["Solution", "INFO_KEYS"]

#: The documented keys of :attr:`Solution.info` (each backend fills those that apply).
INFO_KEYS: dict[str, str] = {
    "build_time": "seconds spent building the LP (cvxpy, highspy)",
    "reused_lp": "the cvxpy LP was reused from an earlier solve of the same model (cvxpy)",
    "cvxpy_compile_time": "cvxpy's own compilation time (cvxpy)",
    "cvxpy_solver": "cvxpy's name of the solver (cvxpy)",
    "wall_time": "wall time of the backend call (cvxpy)",
    "simplex_iterations": "HiGHS simplex iterations (highspy)",
    "ipm_iterations": "HiGHS interior-point iterations (highspy)",
    "crossover_iterations": "HiGHS crossover iterations (highspy)",
    "pdlp_iterations": "HiGHS PDLP iterations (highspy)",
    "highs_run_time": "HiGHS's own run time (highspy)",
    "start": "how the transient starting policy was found (pi)",
    "policy_changes": "boxes switched in each policy improvement (pi)",
    "vi_iterations": "value-iteration sweeps spent finding a transient start (pi)",
    "spectral_iterations": "spectral policy-iteration steps spent deciding feasibility (pi, vi)",
    "rho_bracket": "bracket on min_u rho(P^1_u) when the spectral method ran (pi, vi)",
    "bellman_residual": "relative Bellman residual of the final policy's value (vi)",
    "claim_check": "how lmcontrol checked an infeasible/unbounded claim (every backend)",
}


@dataclass(frozen=True)
class Solution:
    """An answer to the paper's LPs, with where it came from and what lmcontrol verified.

    Attributes
    ----------
    status
        A :class:`~lmcontrol.status.Status` (a ``str`` enum): ``"optimal"`` only when
        :attr:`certificate` passed, ``"infeasible"``/``"unbounded"`` only with a verified
        :attr:`farkas` certificate (see :mod:`lmcontrol.status`).
    objective
        ``m' V`` (equal to ``sum_a G^a' theta^a`` at the optimum); NaN when not solved.
    V
        ``(N,)`` value function, 0 on target boxes (None when not solved).
    theta
        ``(M, N)`` measures, ``theta[a, j]`` = theta^a_j, 0 on target boxes.
    policy
        ``(N,)`` control indices a(j), -1 on target boxes.
    gamma, solver, form
        What was solved and by which backend (form ``"primal"`` or ``"dual"``).
    times
        Seconds: ``compile`` (modeling), ``solve`` (backend), ``certify`` (lmcontrol's checks),
        ``total``.
    iterations
        Backend iterations (None when unknown).
    version, options
        Backend version and the options it ran with.
    certificate
        The :class:`~lmcontrol.mdp.certificate.Certificate` (None when there was nothing to
        check).
    message
        A sentence on what the status means for this run.
    native_status
        The backend's own status words.
    mu
        ``(N,)`` Lyapunov measure of the extracted policy, 0 on target boxes.
    info
        Backend extras, with the keys documented in :data:`INFO_KEYS`.
    farkas
        The Farkas certificate behind an infeasible or unbounded status (restricted vector),
        or the candidate that failed to verify.
    claimed_status
        What the backend itself claimed, mapped into :class:`Status` before lmcontrol's checks.
    log
        The solver's own output, captured (shown on the terminal only with ``verbose=True``).
    target, controls, grid
        The model's target boxes, control values and grid (None for user data), so that a
        saved solution can be used without its model.
    model_digest
        :attr:`lmcontrol.TransferModel.digest` of the model it solves.
    """

    status: Status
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
    farkas: FarkasCertificate | None = None
    claimed_status: Status | None = None
    log: str = ""
    target: np.ndarray | None = None
    controls: np.ndarray | None = None
    grid: BoxGrid | None = None
    model_digest: str = ""

    @property
    def ok(self) -> bool:
        """True when the status is ``"optimal"`` (certified)."""
        return self.status is Status.OPTIMAL

    @property
    def farkas_vector(self) -> np.ndarray | None:
        """The Farkas vector on all N boxes (0 on the target), or None."""
        if self.farkas is None or self.target is None:
            return None
        n_boxes = self.n_boxes
        if n_boxes is None:
            return None
        keep = np.setdiff1d(np.arange(n_boxes), self.target)
        out = np.zeros(n_boxes)
        out[keep] = self.farkas.w
        return out

    @property
    def n_boxes(self) -> int | None:
        """N, when known."""
        for arr in (self.V, self.policy, self.mu):
            if arr is not None:
                return int(np.asarray(arr).shape[-1])
        if self.grid is not None:
            return self.grid.n_boxes
        if self.farkas is not None and self.target is not None:
            return int(self.farkas.w.size + self.target.size)
        return None

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the solution to ``path`` (e.g. ``"sol.lmc"``) atomically, with a checksum.

        The file holds V, theta, the policy, mu, the certificate, status, gamma, solver, form,
        times, message, the backend's log and info, and the model's grid (with coordinate names
        and units), control values and target boxes, so that it can be used without the
        model's matrices: ``lmc.controller(model, lmc.Solution.load(path))``. The bytes are a
        pure function of the solution. See :mod:`lmcontrol.solution_io`.
        """
        from .solution_io import save_solution

        return save_solution(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Solution:
        """Read a solution written by :meth:`save`; refuse a truncated, corrupted or crafted
        file with :class:`~lmcontrol.errors.SolutionFileError`."""
        from .solution_io import load_solution

        return load_solution(path)

    def summary(self) -> str:
        """A readable account: status, objective, times and every check."""
        head = f"{self.solver} ({self.form}) at gamma={self.gamma:g}: {self.status}"
        if self.native_status and self.native_status != str(self.status):
            head += f" (backend: {self.native_status})"
        lines = [head, f"  objective {self.objective:.10g}; times: "
                 + ", ".join(f"{k} {v:.3g}s" for k, v in self.times.items())
                 + (f"; iterations {self.iterations}" if self.iterations is not None else "")]
        if self.message:
            lines.append(f"  {self.message}")
        if self.certificate is not None:
            lines.append("  " + self.certificate.summary().replace("\n", "\n  "))
        if self.farkas is not None:
            lines.append(f"  Farkas certificate ({self.farkas.source or 'candidate'}): "
                         f"{'verified' if self.farkas.verified else 'NOT verified'}; "
                         f"{self.farkas.message}")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return (f"Solution(solver={self.solver!r}, form={self.form!r}, "
                f"status={str(self.status)!r}, objective={self.objective:.10g}, "
                f"gamma={self.gamma:g})")

    def to_dict(self, arrays: bool = False) -> dict[str, Any]:
        """A JSON-ready dict of the scalars (and the arrays with ``arrays=True``)."""
        out: dict[str, Any] = {
            "status": str(self.status), "objective": self.objective, "gamma": self.gamma,
            "solver": self.solver, "form": self.form, "times": dict(self.times),
            "iterations": self.iterations, "version": self.version,
            "options": {k: (v if isinstance(v, bool | int | float | str) or v is None
                            else repr(v)) for k, v in self.options.items()},
            "message": self.message, "native_status": self.native_status,
            "claimed_status": None if self.claimed_status is None else str(self.claimed_status),
            "certificate": None if self.certificate is None else self.certificate.to_dict(),
            "farkas_verified": None if self.farkas is None else bool(self.farkas.verified),
            "model_digest": self.model_digest,
        }
        if arrays:
            for k in ("V", "theta", "policy", "mu"):
                v = getattr(self, k)
                out[k] = None if v is None else np.asarray(v).tolist()
        return out
