"""The answer every backend returns: a :class:`Solution` that carries its own certificate."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
from .io import solution_file
from .io.container import array_text, text_array, to_jsonable
from .mdp import (
    LOOSE,
    STRICT,
    Certificate,
    FarkasCertificate,
    Tolerances,
    certify,
    check_farkas,
    restrict,
)
from .model.grid import BoxGrid
from .model.transfer import TransferModel
from .status import Status
from .validation import check_bool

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

    # ------------------------------------------------------------------ persistence
    def to_arrays(self) -> dict[str, np.ndarray]:
        """The solution as named arrays, as a solution file stores them (read back by
        :meth:`from_arrays`): ``meta`` (JSON of the scalars, the certificate's checks and the
        Farkas certificate's scalars), ``V``, ``theta``, ``policy``, ``mu``, ``target``,
        ``controls``, the ``grid_*``, ``certificate_*`` and ``farkas_w`` entries. The file's own
        entries (format, version, checksum) are :mod:`lmcontrol.io.solution_file`'s.

        Raises
        ------
        InputError
            For a solution without target or controls (a file of it could not be bound to
            its model on load).
        """
        if self.target is None or self.controls is None:
            raise InputError("solution", "a Solution without target or controls",
                             "A solution file records its model's target boxes and controls, so "
                             "that a load can check it against its model: build the Solution with "
                             "target= and controls= (lmc.solve does).",
                             problem="nothing to bind the file to its model")
        cert = self.certificate
        farkas = self.farkas
        meta = {
            "status": str(self.status), "objective": float(self.objective),
            "gamma": float(self.gamma), "solver": self.solver, "form": self.form,
            "times": {str(k): float(v) for k, v in self.times.items()},
            "iterations": None if self.iterations is None else int(self.iterations),
            "version": self.version, "options": self.options, "message": self.message,
            "native_status": self.native_status,
            "claimed_status": None if self.claimed_status is None
            else str(self.claimed_status),
            "info": self.info, "log": self.log, "model_digest": self.model_digest,
            "certificate": None if cert is None else cert.to_dict(),
            "farkas": None if farkas is None else _farkas_dict(farkas),
        }
        out: dict[str, np.ndarray] = {"meta": text_array(_json(meta))}
        for key in _ARRAYS:
            value = getattr(self, key)
            if value is not None:
                out[key] = np.asarray(value, dtype=np.int64 if key == "policy" else float)
        if self.target is not None:
            out["target"] = np.asarray(self.target, dtype=np.int64)
        if self.controls is not None:
            out["controls"] = np.asarray(self.controls, dtype=float)
        if self.grid is not None:
            out.update(self.grid.to_arrays())
        if cert is not None:
            if cert.policy is not None:
                out["certificate_policy"] = np.asarray(cert.policy, dtype=np.int64)
            if cert.mu is not None:
                out["certificate_mu"] = np.asarray(cert.mu, dtype=float)
            if cert.bound is not None and cert.bound.V_lower is not None:
                out["certificate_bound_lower"] = np.asarray(cert.bound.V_lower, dtype=float)
                out["certificate_bound_upper"] = np.asarray(cert.bound.V_upper, dtype=float)
        if farkas is not None:
            out["farkas_w"] = np.asarray(farkas.w, dtype=float)
        return out

    @classmethod
    def from_arrays(cls, d: Mapping[str, np.ndarray]) -> Solution:
        """The solution of the arrays :meth:`to_arrays` gives, every key of ``meta`` and its
        type, every array's shape, dtype and range and the grid checked (the status is the
        stored one: :meth:`load` re-derives it).

        Raises
        ------
        InputError
            Naming the entry that cannot be part of a solution; ``KeyError`` for a missing
            one, ``json.JSONDecodeError`` for ``meta`` that is not JSON.
        """
        meta = _dict(json.loads(array_text(d["meta"])), "meta")
        if set(meta) != _META_KEYS:
            raise _bad("meta", sorted(set(meta) ^ _META_KEYS), f"the keys {sorted(_META_KEYS)}")
        status_words = {s.value for s in Status}
        status = _str(meta, "status")
        claimed = meta["claimed_status"]
        if status not in status_words or not (claimed is None or claimed in status_words):
            raise _bad("status", (status, claimed), f"one of {sorted(status_words)}")
        form = _str(meta, "form")
        if form not in ("primal", "dual"):
            raise _bad("form", form, "'primal' or 'dual'")
        gamma = _number(meta["gamma"], "gamma")
        if not (math.isfinite(gamma) and gamma > 0):
            raise _bad("gamma", gamma, "a finite positive number")
        times = {str(k): _number(v, f"times.{k}") for k, v in _dict(meta["times"], "times").items()}

        # the grid, then one N and one M for every array
        grid = None
        if "grid_lower" in d:
            shape = d["grid_shape"]
            if shape.ndim != 1 or not np.issubdtype(shape.dtype, np.integer):
                raise _bad("grid_shape", shape, "integer box counts")
            q = shape.size
            labels = _dict(json.loads(array_text(d["grid_labels"])), "grid_labels")
            if set(labels) != {"names", "units"}:
                raise _bad("grid_labels", sorted(labels), "the keys names and units")
            grid = BoxGrid(_array(d, "grid_lower", (q,), "f", True),
                           _array(d, "grid_upper", (q,), "f", True),
                           tuple(int(s) for s in shape), _array(d, "grid_periodic", (q,), "b"),
                           labels["names"], labels["units"])
        sizes = {d[k].shape[-1] for k in ("V", "policy", "mu", "theta") if k in d and d[k].ndim}
        if grid is not None:
            sizes.add(grid.n_boxes)
        if len(sizes) > 1:
            raise _bad("V/theta/policy/mu/grid", sorted(sizes), "one number of boxes N throughout")
        N = sizes.pop() if sizes else None
        M = None
        if "controls" in d:
            c = d["controls"]
            if c.ndim != 2 or c.shape[0] < 1 or c.shape[1] < 1:
                raise _bad("controls", c.shape, "an (M, d) array")
            M = c.shape[0]
            controls = _array(d, "controls", c.shape, "f", True)
        else:
            controls = None
        if "theta" in d:
            if d["theta"].ndim != 2 or (M is not None and d["theta"].shape[0] != M):
                raise _bad("theta", d["theta"].shape, f"an (M, N) array with M = {M}")
            M = d["theta"].shape[0]

        arr: dict[str, np.ndarray | None] = {}
        for key in _ARRAYS:
            if key not in d:
                arr[key] = None
                continue
            want = (M, N) if key == "theta" else (N,)
            arr[key] = _array(d, key, want, "i" if key == "policy" else "f")
        target = None
        if "target" in d:
            target = d["target"]
            if (target.ndim != 1 or not np.issubdtype(target.dtype, np.integer)
                    or np.unique(target).size != target.size
                    or (N is not None and target.size and not (0 <= target.min()
                                                               and target.max() < N))):
                raise _bad("target", target, "distinct box indices within 0..N-1")
        policy = arr["policy"]
        if policy is not None:
            top = M if M is not None else np.iinfo(np.int64).max
            if policy.size and (policy.min() < -1 or policy.max() >= top):
                raise _bad("policy", (int(policy.min()), int(policy.max())),
                           f"control indices in -1..{top - 1}")
        certificate = None
        if meta["certificate"] is not None:
            cp = d.get("certificate_policy")
            cm = d.get("certificate_mu")
            if cp is not None and (cp.ndim != 1 or not np.issubdtype(cp.dtype, np.integer)):
                raise _bad("certificate_policy", cp, "an integer vector")
            if cm is not None and (cm.ndim != 1 or not np.issubdtype(cm.dtype, np.floating)):
                raise _bad("certificate_mu", cm, "a float vector")
            lo, hi = d.get("certificate_bound_lower"), d.get("certificate_bound_upper")
            for key, a in (("certificate_bound_lower", lo), ("certificate_bound_upper", hi)):
                if a is not None and (a.ndim != 1 or not np.issubdtype(a.dtype, np.floating)
                                      or (cp is not None and a.shape != cp.shape)):
                    raise _bad(key, a, "a float vector, one value per non-target box")
            if (lo is None) != (hi is None):
                raise _bad("certificate_bound_lower/upper", None, "both enclosure vectors or none")
            certificate = _certificate(meta["certificate"], cp, cm, (lo, hi))
        farkas = None
        if meta["farkas"] is not None:
            if "farkas_w" not in d or d["farkas_w"].ndim != 1:
                raise _bad("farkas_w", None, "the Farkas vector next to its certificate")
            farkas = _farkas(meta["farkas"], _array(d, "farkas_w", d["farkas_w"].shape, "f"))
        return cls(
            status=Status(status), objective=_number(meta["objective"], "objective"),
            V=arr["V"], theta=arr["theta"], policy=policy, gamma=gamma,
            solver=_str(meta, "solver"), form=form, times=times,
            iterations=_optional_int(meta["iterations"], "iterations"),
            version=_str(meta, "version"), options=_dict(meta["options"], "options"),
            certificate=certificate, message=_str(meta, "message"),
            native_status=_str(meta, "native_status"), mu=arr["mu"],
            info=_dict(meta["info"], "info"), farkas=farkas,
            claimed_status=None if claimed is None else Status(claimed), log=_str(meta, "log"),
            target=target, controls=controls, grid=grid,
            model_digest=_str(meta, "model_digest"),
        )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the solution to ``path`` (e.g. ``"sol.lmc"``) atomically, with a checksum.

        The file holds V, theta, the policy, mu, the certificate, status, gamma, solver, form,
        times, message, the backend's log and info, and the model's grid (with coordinate names
        and units), control values and target boxes, so that it can be used without the
        model's matrices: ``lmc.controller(model, lmc.Solution.load(path))``. The bytes are a
        pure function of the solution. See :mod:`lmcontrol.io.solution_file`.
        """
        return solution_file.write(path, self.to_arrays())

    @classmethod
    def load(cls, path: str | os.PathLike[str], model: TransferModel | None = None, *,
             tolerances: Tolerances = STRICT, bound: bool = True) -> Solution:
        """Read a solution written by :meth:`save`; the status is re-derived, never read.

        The status stored in the file is never taken as it is:

        * with ``model``, a solution of another model is refused (:func:`check_same_model`),
          the stored V, theta and policy are certified again on the model's data
          (:func:`lmcontrol.mdp.certify` at ``tolerances``, with the verified bound when
          ``bound``) and a Farkas vector is verified again (:func:`lmcontrol.mdp.check_farkas`);
          the status is the one :func:`lmcontrol.solve` gives that certificate
          (:func:`certificate_status`); :attr:`load_check` says ``"model"``;
        * without it, the stored numbers must agree with each other (V, theta, policy and mu
          with the certificate, its gamma and objective with the solution's) and the
          status of a claimed optimum is decided by the stored certificate's checks at
          ``tolerances`` (:meth:`~lmcontrol.mdp.Certificate.passes`), never by its stored
          ``ok``; :attr:`load_check` says ``"stored numbers"``.

        Parameters
        ----------
        path
            The file (e.g. ``"sol.lmc"``).
        model
            The :class:`~lmcontrol.TransferModel` the solution was computed on, or None.
        tolerances
            The tolerances the status is decided at (those of the solve, default
            :data:`lmcontrol.mdp.STRICT`).
        bound
            With ``model``: prove the verified bound again (``"optimal"`` then needs it, as
            with ``lmc.solve(bound=True)``).

        Raises
        ------
        SolutionFileError
            A missing, truncated, corrupted, crafted, inconsistent or unknown-version file,
            whatever went wrong inside (zip, zlib, JSON or array decoding, or content that is
            not a solution).
        InputError
            ``model`` is not the model the solution was computed on, or bad
            ``tolerances``/``bound``.
        """
        if model is not None and not isinstance(model, TransferModel):
            raise InputError("model", type(model).__name__, "Pass the lmcontrol.TransferModel "
                             "the solution was computed on, or None.")
        _check_tolerances(tolerances)
        bound = check_bool("bound", bound)

        def decode(d: dict[str, np.ndarray]) -> tuple[Solution, Solution]:
            stored = cls.from_arrays(d)
            return stored, _rederive(stored, tolerances)

        stored, solution = solution_file.read(path, decode)
        if model is None:
            return solution
        check_same_model(model, solution, "model")
        return _recertify(stored, solution, model, tolerances, bound,
                          "re-certified against the model on load", "model")

    def certified_on(self, model: TransferModel, tolerances: Tolerances = STRICT,
                     bound: bool = True) -> Solution:
        """This solution's V, theta and policy certified again on ``model``, the model it
        was computed on, with the verified bound where ``bound`` (as ``lmc.solve(bound=True)``
        proves it): the same numbers, a new :attr:`certificate` and the status it decides,
        as :func:`lmcontrol.solve` decides it. For a solution solved with ``bound=False``
        whose rigorous bound is wanted after all (:func:`lmcontrol.adaptive.adapt` proves
        it on the round it returns).

        Raises
        ------
        InputError
            ``model`` is not the model the solution was computed on, or bad
            ``tolerances``/``bound``.
        """
        _check_tolerances(tolerances)
        check_same_model(model, self, "model")
        return _recertify(self, self, model, tolerances, check_bool("bound", bound),
                          "certified again on the model", self.load_check)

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


# ====================================================================== the file's meta
_ARRAYS = ("V", "theta", "policy", "mu")
_META_KEYS = {
    "status", "objective", "gamma", "solver", "form", "times", "iterations", "version",
    "options", "message", "native_status", "claimed_status", "info", "log", "model_digest",
    "certificate", "farkas",
}


def _json(obj: Any) -> str:
    # keys in the solution's own order (times: compile, solve, ...), which a load keeps
    return json.dumps(to_jsonable(obj), separators=(",", ":"), allow_nan=True)


# ====================================================================== the status on load
def _message(stored: Solution, status: Status, why: str, how: str) -> str:
    """The stored message while the status stands; otherwise why it changed."""
    if status is stored.status:
        return stored.message
    text = why or status.meaning
    return f"{text} ({how}; {str(stored.status)!r} before)"


def _check_tolerances(tolerances: Any) -> None:
    """Refuse anything but a :class:`~lmcontrol.mdp.Tolerances` (InputError naming it)."""
    if not isinstance(tolerances, Tolerances):
        raise InputError("tolerances", tolerances, "Pass an lmcontrol.mdp.Tolerances "
                         "(e.g. lmcontrol.mdp.STRICT).")


def _certified_arrays(sol: Solution) -> tuple[np.ndarray, ...]:
    """``(V, theta, policy, mu)`` of a solution with a certificate, ``()`` of one without;
    any other combination is refused (lmc.solve stores all four exactly with a certificate)."""
    got = (sol.V, sol.theta, sol.policy, sol.mu)
    have = sol.certificate is not None
    if any((a is not None) != have for a in got):
        raise _bad("V/theta/policy/mu", [a is not None for a in got],
                   "all four arrays with a certificate, none without one")
    return tuple(a for a in got if a is not None)


def _rederive(sol: Solution, tolerances: Tolerances) -> Solution:
    """Check the stored numbers against each other and re-derive the status from them.

    Refused (the numbers of a genuine file always agree): no target or controls recorded;
    non-finite V or theta; V, theta, policy and mu not all present exactly when a certificate
    is; a certificate policy of the wrong length or outside ``0..M-1``; a certificate mu or
    enclosure of the wrong length; a solution policy other than the certificate's on the
    non-target boxes or other than -1 on the target boxes; mu other than the certificate's mu;
    V or theta nonzero on the target; a certificate of another gamma, or of another objective
    ``m'V``; a Lyapunov measure called nonnegative that is not finite; a claimed optimum
    without a certificate; a claimed infeasibility without a verified, finite, nonzero Farkas
    vector on the non-target boxes.

    Re-derived: the certificate's ``ok`` and ``failures`` by :meth:`Certificate.passes` at
    ``tolerances``; a claimed optimum's status by
    :func:`~lmcontrol.solution.certificate_status`. Other statuses (error, time limit and the
    unproved claims) promise nothing and are kept.
    """
    missing = [k for k in ("target", "controls") if getattr(sol, k) is None]
    if missing:
        raise _bad(" and ".join(missing), None,
                   "the model's target boxes and controls, which every solution file records "
                   "(lmc.solve writes them); this file was edited: save the solution again from "
                   "lmc.solve")
    M = int(np.asarray(sol.controls).shape[0])
    target = np.asarray(sol.target)
    for key in ("V", "theta"):
        a = getattr(sol, key)
        if a is not None and not np.all(np.isfinite(a)):
            raise _bad(key, "non-finite values", "finite values (lmc.solve stores V and theta "
                       "only when they are finite)")
    cert = sol.certificate
    status = sol.status
    arrays = _certified_arrays(sol)
    if cert is not None:
        V, theta, policy, mu = arrays
        N = V.size
        nontarget = np.setdiff1d(np.arange(N), target)
        n = nontarget.size
        cp, cm = cert.policy, cert.mu
        if cp is None or cp.shape != (n,) or (n and (cp.min() < 0 or cp.max() >= M)):
            raise _bad("certificate_policy", cp, f"{n} control indices in 0..{M - 1}, one per "
                       "non-target box")
        if cm is None or cm.shape != (n,):
            raise _bad("certificate_mu", cm, f"a vector of {n} values, one per non-target box")
        b = cert.bound
        lo, hi = (None, None) if b is None else (b.V_lower, b.V_upper)
        if (lo is not None and lo.shape != (n,)) or (hi is not None and hi.shape != (n,)):
            raise _bad("certificate_bound_lower/upper", None if lo is None else lo.shape,
                       f"({n},) enclosures, one value per non-target box")
        if not (np.array_equal(policy[nontarget], cp) and np.all(policy[target] == -1)):
            raise _bad("policy", policy, "the certificate's policy on the non-target boxes "
                       "and -1 on the target boxes")
        if not (np.array_equal(mu[nontarget], cm, equal_nan=True) and np.all(mu[target] == 0)):
            raise _bad("mu", mu, "the certificate's Lyapunov measure on the non-target "
                       "boxes and 0 on the target boxes")
        if np.any(V[target] != 0) or np.any(theta[:, target] != 0):
            raise _bad("V/theta", "nonzero values on target boxes", "0 on every target box")
        if cert.gamma != sol.gamma:
            raise _bad("certificate.gamma", cert.gamma, f"the solution's gamma {sol.gamma!r}")
        d = cert.dual_objective
        if not (sol.objective == d or (np.isfinite(d) and np.isclose(sol.objective, d,
                                                                     rtol=1e-12, atol=0.0))):
            raise _bad("objective", sol.objective, f"the certificate's m'V = {d!r}")
        if cert.mu_nonnegative and not np.all(np.isfinite(cm)):
            raise _bad("certificate.mu_nonnegative", True, "False for a Lyapunov measure that "
                       "is not finite")
        ok, failures = cert.passes(tolerances)  # never the stored ok
        cert = replace(cert, tolerances=tolerances, ok=ok, failures=failures)
    if status.has_solution:
        if cert is None:
            raise _bad("status", str(status), "a certificate behind a claimed optimum")
        status, why = certificate_status(cert)
        message = _message(sol, status, why, "re-derived from the stored numbers on load")
    else:
        message = sol.message
    if status in (Status.INFEASIBLE, Status.UNBOUNDED):
        f = sol.farkas
        n_boxes = sol.n_boxes
        if (f is None or not f.verified or not np.all(np.isfinite(f.w)) or not np.any(f.w != 0)
                or (n_boxes is not None and f.w.shape != (n_boxes - target.size,))):
            raise _bad("status", str(status), "a verified Farkas certificate: a finite nonzero "
                       "vector on the non-target boxes")
    return replace(sol, status=status, certificate=cert, message=message,
                   load_check="stored numbers")


def _recertify(stored: Solution, sol: Solution, model: TransferModel, tolerances: Tolerances,
               bound: bool, how: str, load_check: str) -> Solution:
    """``sol`` (:func:`_rederive` of the file's ``stored`` solution, or a solution in memory
    itself, already checked to be ``model``'s) certified again on the model's data;
    ``stored.status`` is what was claimed, and the new certificate decides it as
    :func:`lmcontrol.solve` would (``how`` says in a changed status's message how it was
    checked; ``load_check`` is the result's :attr:`Solution.load_check`)."""
    mdp = restrict(model)
    keep = model.nontarget
    status, message = stored.status, stored.message
    cert, mu, objective = sol.certificate, sol.mu, sol.objective
    if cert is not None:
        V, theta, policy, _ = _certified_arrays(sol)
        cert = certify(mdp, sol.gamma, V[keep], theta[:, keep], tolerances,
                       policy=policy[keep], bound=bound)
        mu = model.expand(cert.mu)
        objective = cert.dual_objective
        if stored.status.has_solution:
            status, why = certificate_status(cert)
            message = _message(stored, status, why, how)
    farkas = sol.farkas
    if farkas is not None:
        farkas = check_farkas(mdp, sol.gamma, farkas.w, farkas.source)
        if stored.status in (Status.INFEASIBLE, Status.UNBOUNDED) and not farkas.verified:
            status = (Status.INFEASIBLE_INACCURATE if stored.status is Status.INFEASIBLE
                      else Status.UNBOUNDED_INACCURATE)
            message = _message(stored, status, "the stored Farkas vector does not verify on this "
                               f"model ({farkas.message})", how)
    return replace(sol, status=status, certificate=cert, mu=mu, objective=objective,
                   message=message, farkas=farkas, load_check=load_check)


# ====================================================================== validation
def _bad(key: str, value: Any, expected: str) -> InputError:
    return InputError(key, value, f"expected {expected}")


def _str(d: dict[str, Any], key: str) -> str:
    v = d[key]
    if not isinstance(v, str):
        raise _bad(key, v, "a string")
    return v


def _number(v: Any, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise _bad(key, v, "a number")
    return float(v)


def _optional_int(v: Any, key: str) -> int | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int):
        raise _bad(key, v, "an integer or null")
    return v


def _dict(v: Any, key: str) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise _bad(key, type(v).__name__, "a JSON object")
    return v


def _array(d: Mapping[str, np.ndarray], key: str, shape: tuple[int | None, ...], kind: str,
           finite: bool = False) -> np.ndarray:
    """``d[key]``, checked: of the dtype ``kind`` and of ``shape`` (None, a size no other
    array gave, matches nothing)."""
    a = d[key]
    ok = {"f": np.issubdtype(a.dtype, np.floating), "i": np.issubdtype(a.dtype, np.integer),
          "b": a.dtype == bool}[kind]
    if not ok or a.shape != shape:
        raise _bad(key, f"{a.dtype} array of shape {a.shape}",
                   f"a {dict(f='float', i='integer', b='boolean')[kind]} array of shape {shape}")
    if finite and not np.all(np.isfinite(a)):
        raise _bad(key, "non-finite values", "finite values")
    return a


def _certificate(c: dict[str, Any], policy: np.ndarray | None, mu: np.ndarray | None,
                 enclosure: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
                 ) -> Certificate:
    """The stored certificate, read by :meth:`Certificate.from_dict` (the one reader of
    :meth:`Certificate.to_dict`; it decides ``ok`` again from the numbers).

    A solution's certificate checks a solver's answer (:func:`lmcontrol.mdp.certify`), where
    every check applies: a file that declares checks not applicable (as only
    :func:`~lmcontrol.certify_policy`'s certificates do) would hide them, and is refused."""
    c = _dict(c, "certificate")
    if c.get("not_applicable"):
        raise _bad("certificate.not_applicable", c["not_applicable"],
                   "an empty list (every check applies to a solution)")
    return Certificate.from_dict(c, policy, mu, *enclosure)


def _farkas_dict(farkas: FarkasCertificate) -> dict[str, Any]:
    """The Farkas certificate's scalars as ``meta["farkas"]`` stores them (the vector ``w`` is
    the entry ``farkas_w``); read back by :func:`_farkas`."""
    return {k: v for k, v in asdict(farkas).items() if k != "w"}


def _farkas(f: dict[str, Any], w: np.ndarray) -> FarkasCertificate:
    """The Farkas certificate of :func:`_farkas_dict`'s scalars and the vector ``w``, every key
    and type checked."""
    f = _dict(f, "farkas")
    names = {x.name for x in fields(FarkasCertificate)} - {"w"}
    if set(f) != names:
        raise _bad("farkas", sorted(f), f"exactly the keys {sorted(names)}")
    if not isinstance(f["verified"], bool) or not isinstance(f["nonnegative"], bool):
        raise _bad("farkas.verified", (f["verified"], f["nonnegative"]), "booleans")
    return FarkasCertificate(w, _number(f["gamma"], "farkas.gamma"), f["verified"],
                             f["nonnegative"], _number(f["violation"], "farkas.violation"),
                             _number(f["rho_lower"], "farkas.rho_lower"),
                             _str(f, "source"), _str(f, "message"))
