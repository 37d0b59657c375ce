"""The solver registry: every backend maps its answer into one :class:`Solution`.

A backend returns a :class:`RawResult` on the *restricted* (non-target) boxes. The registry, not
the backend, decides the final status: an answer the backend calls optimal is reported
``"optimal"`` only when lmcontrol's own certificate passes at strict tolerances,
``"optimal_inaccurate"`` when it passes only at loose ones, and ``"error"`` otherwise.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._checks import check_gamma
from ..certificate import LOOSE, STRICT, Tolerances, certify
from ..errors import InputError, SolverError, SolverNotAvailableError
from ..solution import (
    ERROR,
    INFEASIBLE,
    OPTIMAL,
    OPTIMAL_INACCURATE,
    STATUS_MEANING,
    STATUSES,
    UNBOUNDED,
    Solution,
)
from ..transfer import TransferModel

__all__ = ["Backend", "RawResult", "register", "get_backend", "available_solvers",
           "registered_solvers", "solve", "FORMS"]

FORMS = ("primal", "dual")


@dataclass
class RawResult:
    """What a backend hands back, on the non-target boxes (order of ``model.nontarget``).

    ``V`` is ``(n,)`` and ``theta`` is ``(M, n)``; both may be None when not solved. ``status``
    is the backend's claim mapped into the shared set; the registry then certifies it.
    """

    status: str
    native_status: str = ""
    V: np.ndarray | None = None
    theta: np.ndarray | None = None
    objective: float = float("nan")
    iterations: int | None = None
    compile_time: float = 0.0
    solve_time: float = 0.0
    message: str = ""
    options: dict[str, Any] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    policy: np.ndarray | None = None


class Backend(ABC):
    """One solver backend. Subclasses live one per file in :mod:`lmcontrol.solvers`."""

    #: registry name, e.g. ``"highs"``
    name: str = ""
    #: which LP forms it solves
    forms: tuple[str, ...] = FORMS
    #: one line for ``lmcontrol solvers``
    description: str = ""
    #: the pip extra that installs it
    extra: str = ""
    #: the Python package it needs
    package: str = ""

    @abstractmethod
    def available(self) -> bool:
        """Whether the backend can run here (its package imports)."""

    @abstractmethod
    def version(self) -> str:
        """Version string of the underlying solver."""

    @abstractmethod
    def run(self, model: TransferModel, gamma: float, form: str, options: dict[str, Any],
            time_limit: float | None) -> RawResult:
        """Solve and return the raw answer; raise :class:`SolverError` on a backend failure."""


_REGISTRY: dict[str, Backend] = {}


def register(backend: Backend) -> Backend:
    """Add a backend instance to the registry (the last registration of a name wins)."""
    if not backend.name:
        raise InputError("backend.name", backend.name, "Give the backend a registry name.")
    _REGISTRY[backend.name] = backend
    return backend


def registered_solvers() -> list[str]:
    """Every registered backend name, installed or not."""
    return list(_REGISTRY)


def available_solvers() -> list[str]:
    """The backends whose packages are installed here, in registry order."""
    out = []
    for name, b in _REGISTRY.items():
        try:
            if b.available():
                out.append(name)
        except Exception:  # pragma: no cover - a broken install counts as absent
            continue
    return out


def get_backend(name: str) -> Backend:
    """The backend registered as ``name`` (case-insensitive)."""
    key = str(name).lower()
    if key not in _REGISTRY:
        raise SolverNotAvailableError(
            f"unknown solver {name!r}; registered solvers: {', '.join(_REGISTRY)}"
        )
    b = _REGISTRY[key]
    if not b.available():
        extra = f"pip install 'lmcontrol[{b.extra}]'" if b.extra else f"pip install {b.package}"
        raise SolverNotAvailableError(
            f"solver {name!r} needs the package {b.package!r}, which is not installed; "
            f"install it with: {extra}"
        )
    return b


def solve(
    model: TransferModel,
    gamma: float = 1.1,
    solver: str = "highs",
    form: str = "primal",
    *,
    time_limit: float | None = None,
    tolerances: Tolerances = STRICT,
    raise_on_error: bool = False,
    **options: Any,
) -> Solution:
    """Solve the paper's LP (primal: Lyapunov measure, dual: value function) with one backend.

    Parameters
    ----------
    model
        The :class:`~lmcontrol.TransferModel`.
    gamma
        The paper's gamma (> 1 allowed).
    solver
        A name from :func:`available_solvers`.
    form
        ``"primal"`` (the measure LP in theta) or ``"dual"`` (the value LP in V).
    time_limit
        Seconds the backend may run; past it the status is ``"time_limit"``.
    tolerances
        Thresholds of the certificate for ``"optimal"``.
    raise_on_error
        Raise :class:`SolverError` on a backend failure instead of returning status ``"error"``.
    **options
        Passed through to the backend (e.g. ``presolve="off"`` for HiGHS).

    Returns
    -------
    Solution
        Certified: ``status == "optimal"`` only when the certificate passed.
    """
    if not isinstance(model, TransferModel):
        raise InputError("model", type(model).__name__, "Pass an lmcontrol.TransferModel.")
    gamma = check_gamma(gamma)
    if form not in FORMS:
        raise InputError("form", form, "Use form='primal' (measure LP) or form='dual' (value LP).")
    backend = get_backend(solver)
    if form not in backend.forms:
        raise InputError("form", form, f"Solver {backend.name!r} solves forms {backend.forms}.")
    if time_limit is not None and not (float(time_limit) > 0):
        raise InputError("time_limit", time_limit, "Give a positive number of seconds or None.")
    t0 = time.perf_counter()
    try:
        raw = backend.run(model, gamma, form, dict(options), time_limit)
    except SolverError as e:
        if raise_on_error:
            raise
        return Solution(status=ERROR, objective=float("nan"), V=None, theta=None, policy=None,
                        gamma=gamma, solver=backend.name, form=form,
                        times={"total": time.perf_counter() - t0}, version=_version(backend),
                        options=dict(options), message=f"{STATUS_MEANING[ERROR]}: {e}",
                        native_status=type(e.__cause__ or e).__name__)
    if raw.status not in STATUSES:
        raise SolverError(f"backend {backend.name!r} returned unknown status {raw.status!r}")
    return _finish(model, gamma, backend, form, raw, tolerances, t0)


def _version(backend: Backend) -> str:
    try:
        return backend.version()
    except Exception:  # pragma: no cover
        return "unknown"


def _finish(model: TransferModel, gamma: float, backend: Backend, form: str, raw: RawResult,
            tolerances: Tolerances, t0: float) -> Solution:
    P1, G1, m1 = model.restricted()
    status, message = raw.status, raw.message
    cert = None
    V = theta = policy = mu = None
    objective = float("nan")
    claimed = raw.status in (OPTIMAL, OPTIMAL_INACCURATE)
    if raw.V is not None and raw.theta is not None and np.all(np.isfinite(raw.V)) and np.all(
        np.isfinite(raw.theta)
    ):
        cert, pol1, mu1 = certify(P1, G1, m1, gamma, raw.V, raw.theta, tolerances,
                                  policy=raw.policy)
        V, theta = raw.V, raw.theta
        policy, mu = pol1, mu1
        objective = float(m1 @ raw.V)
        if claimed:
            loose_ok, _ = cert.passes(LOOSE)
            if cert.ok:
                status = OPTIMAL
            elif loose_ok:
                status = OPTIMAL_INACCURATE
                message = _join(message, "certificate passed only at loose tolerances ("
                                + ", ".join(cert.failures) + " above strict tolerance)")
            else:
                status = ERROR
                message = _join(message, f"the backend reported {raw.native_status or raw.status}"
                                ", but its answer failed lmcontrol's certificate ("
                                + ", ".join(cert.failures) + ")")
    elif claimed:
        status = ERROR
        message = _join(message, "the backend reported success but returned no usable "
                        "(finite) V and theta")
    if status in (INFEASIBLE, UNBOUNDED) or (status not in (OPTIMAL, OPTIMAL_INACCURATE)
                                             and not message):
        message = _join(message, STATUS_MEANING[status])
    total = time.perf_counter() - t0
    return Solution(
        status=status,
        objective=objective,
        V=model.expand(V),
        theta=model.expand(theta),
        policy=model.expand(policy, fill=-1),
        gamma=gamma,
        solver=backend.name,
        form=form,
        times={"compile": raw.compile_time, "solve": raw.solve_time, "total": total},
        iterations=raw.iterations,
        version=_version(backend),
        options=raw.options,
        certificate=cert,
        message=message,
        native_status=raw.native_status,
        mu=model.expand(mu),
        info=raw.info,
    )


def _join(a: str, b: str) -> str:
    return b if not a else f"{a}; {b}"
