"""The answer every backend returns: a :class:`Solution` that carries its own certificate."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
from .mdp import LOOSE, STRICT, Certificate, FarkasCertificate, Tolerances
from .model.grid import BoxGrid
from .model.transfer import TransferModel
from .status import Status

__all__ = ["Solution", "INFO_KEYS", "certificate_status", "check_same_model"]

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
        :attr:`lmcontrol.TransferModel.digest` of the model it solves; :func:`lmcontrol.controller`,
        :func:`lmcontrol.simulate` and the plots refuse a solution whose digest is not their
        model's (:func:`check_same_model`).
    load_check
        How :meth:`load` decided the status (not stored in the file): ``""`` for a solution
        that was not loaded, ``"stored numbers"`` when it was re-derived from the file's own
        numbers and their consistency (not re-certified against a model), ``"model"`` when
        the stored V, theta and policy were certified again on the model's data.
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
    load_check: str = ""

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
        pure function of the solution. See :mod:`lmcontrol.io.solution_file`.
        """
        from .io.solution_file import save_solution  # deferred: the format builds on Solution

        return save_solution(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike[str], model: TransferModel | None = None, *,
             tolerances: Tolerances = STRICT, bound: bool = True) -> Solution:
        """Read a solution written by :meth:`save`; the status is re-derived, never read.

        Parameters
        ----------
        path
            The file (e.g. ``"sol.lmc"``).
        model
            The :class:`~lmcontrol.TransferModel` the solution was computed on. With it, a
            solution of another model is refused and the stored V, theta and policy are
            certified again on the model's data (:func:`lmcontrol.mdp.certify`): the status is
            the one :func:`lmcontrol.solve` gives that certificate. Without it, the status is
            re-derived from the stored numbers and their consistency (see
            :func:`lmcontrol.io.solution_file.load_solution`).
        tolerances
            The tolerances the status is decided at (those of the solve, default
            :data:`lmcontrol.mdp.STRICT`).
        bound
            With ``model``: prove the verified bound again (as ``lmc.solve(bound=True)``).

        Raises
        ------
        SolutionFileError
            A missing, truncated, corrupted, crafted or inconsistent file.
        InputError
            ``model`` is not the model the solution was computed on.
        """
        from .io.solution_file import load_solution

        return load_solution(path, model, tolerances=tolerances, bound=bound)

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
            "model_digest": self.model_digest, "load_check": self.load_check,
        }
        if arrays:
            for k in ("V", "theta", "policy", "mu"):
                v = getattr(self, k)
                out[k] = None if v is None else np.asarray(v).tolist()
        return out


def certificate_status(certificate: Certificate) -> tuple[Status, str]:
    """The status a claimed optimum earns from its certificate, and why (one sentence or "").

    ``"optimal"`` when the certificate passed at its own tolerances; ``"optimal_inaccurate"``
    when every check but the verified bound passes at :data:`~lmcontrol.mdp.LOOSE`; ``"error"``
    otherwise. This is the one mapping from a certificate to a status (:func:`lmcontrol.solve`
    and :meth:`Solution.load` use it).
    """
    if not isinstance(certificate, Certificate):
        raise InputError("certificate", type(certificate).__name__,
                         "Pass an lmcontrol.mdp.Certificate.")
    if certificate.ok:
        return Status.OPTIMAL, ""
    _, loose_failures = certificate.passes(LOOSE)
    if [f for f in loose_failures if f != "verified_bound"]:
        return Status.ERROR, ("the answer failed lmcontrol's certificate ("
                              + ", ".join(certificate.failures) + ")")
    parts = []
    loose = [f for f in certificate.failures if f != "verified_bound"]
    if loose:
        parts.append("certificate passed only at loose tolerances (" + ", ".join(loose)
                     + " above strict tolerance)")
    b = certificate.bound
    tol = certificate.tolerances.gap
    if "verified_bound" in certificate.failures and b is not None:
        if not b.verified:
            parts.append(f"the rigorous bound on |V - V*| could not be proved ({b.message})")
        else:
            # say what was proved and what was not; never guess a cause
            if b.relative_gap > tol:
                parts.append("the rigorous bound proves the policy optimal only to a relative "
                             f"gap of {b.relative_gap:.2e} (tolerance {tol:.0e})")
            if certificate.bound_distance > tol:
                lo, hi = b.objective_bounds
                parts.append("the reported objective or the policy's value lies outside the "
                             f"proved interval [{lo:.12g}, {hi:.12g}] of the optimum by "
                             f"{certificate.bound_distance:.2e} of it (tolerance {tol:.0e})")
    return Status.OPTIMAL_INACCURATE, "; ".join(parts)


def _differences(model: TransferModel, solution: Solution) -> list[str]:
    """What of the model a solution records (grid, controls, target) differs from ``model``;
    an entry the solution does not record counts as differing (where the model has it)."""
    out = []
    g = solution.grid
    if g != model.grid:
        shape = "none recorded" if g is None else "x".join(map(str, g.shape)) + " boxes"
        mine = "none" if model.grid is None else "x".join(map(str, model.grid.shape))
        out.append(f"grid ({shape} against the model's {mine})")
    c = solution.controls
    if c is None or not np.array_equal(np.asarray(c), model.controls):
        had = "none recorded" if c is None else f"{np.asarray(c).shape[0]}"
        out.append(f"controls ({had} against the model's {model.n_controls})")
    t = solution.target
    if t is None or not np.array_equal(np.sort(np.asarray(t)), model.target):
        had = "none recorded" if t is None else f"{np.asarray(t).size} boxes"
        out.append(f"target ({had} against the model's {model.target.size} boxes)")
    return out


def check_same_model(model: TransferModel, solution: Any, argument: str = "solution") -> None:
    """Refuse a :class:`Solution` that was not computed on ``model``.

    The test is :attr:`Solution.model_digest` against :attr:`lmcontrol.TransferModel.digest`
    (the SHA-256 of everything the model file holds: P, G, m, target, controls, grid and
    parameters). A solution with an empty digest (built by hand, not by :func:`lmcontrol.solve`)
    does not say which model it solves and is refused too: pass its policy array instead if
    you know it is this model's. Anything that is not a Solution (a policy array) is not
    checked here.

    Raises
    ------
    InputError
        Naming ``argument``, saying what differs and the fix.
    """
    if not isinstance(solution, Solution):
        return
    if not isinstance(model, TransferModel):
        raise InputError("model", type(model).__name__,
                         "Pass the lmcontrol.TransferModel the solution was computed on.")
    if not solution.model_digest:
        raise InputError(argument, "a Solution with an empty model_digest",
                         "It does not record which model it solves, so lmcontrol cannot check "
                         "that it is this model's: solve this model (lmc.solve(model)), or pass "
                         "its policy array (solution.policy) if you know it was computed on "
                         "this model.", problem="a solution of an unknown model")
    what = _differences(model, solution)
    if solution.model_digest == model.digest:
        if not what:
            return
        # the digest says "this model" but the recorded grid/controls/target do not agree
        raise InputError(argument, "a Solution whose " + ", ".join(what) + " differ",
                         "The solution records this model's digest but not its "
                         "grid, controls and target: it was edited or built by hand. Solve this "
                         "model again (lmc.solve(model)).", problem="an inconsistent solution")
    differs = ("its " + ", ".join(what) if what else
               "the same grid, controls and target, but its transition matrices, costs, "
               "measure m or build parameters")
    raise InputError(argument, f"model_digest {solution.model_digest[:12]}..., the model's is "
                     f"{model.digest[:12]}...",
                     f"The solution was computed on another model ({differs} differ). Solve "
                     "this model (lmc.solve(model)), or load the model the solution was "
                     "computed on (lmc.TransferModel.load, or lmc.discretize with the same "
                     "settings).", problem="a solution of another model")
