"""What a solver backend is, and the typed result it hands back.

A backend receives the restricted data (:class:`~lmcontrol.mdp.restricted.RestrictedMDP`), the
paper's gamma, the LP form and its options, and returns a :class:`BackendResult`: its *claim*
(mapped into :class:`~lmcontrol.status.Status`) and what it computed. It never decides the final
status: :func:`lmcontrol.solve` certifies every claim (see :mod:`lmcontrol.solvers.solve`).

A backend module must import its solver package lazily (inside :meth:`Backend.run`), so that
listing backends, or running lmcontrol without an optional package, never imports it.
"""

from __future__ import annotations

import importlib.util
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InputError
from ..mdp.farkas import FarkasCertificate
from ..mdp.restricted import RestrictedMDP
from ..status import Status
from ..validation import check_count, check_float
from ..versions import distribution_version

__all__ = ["FORMS", "Backend", "BackendResult", "check_options", "positive_option"]

#: The two LP forms: ``"primal"`` (the Lyapunov-measure LP in theta) and ``"dual"`` (the value
#: LP in V).
FORMS = ("primal", "dual")


@dataclass
class BackendResult:
    """What a backend hands back, on the non-target boxes (order of ``model.nontarget``).

    Attributes
    ----------
    status
        The backend's claim mapped into the shared set (certified afterwards).
    native_status
        The backend's own status words.
    V, theta
        ``(n,)`` and ``(M, n)`` when the backend has them (None otherwise).
    policy
        ``(n,)`` when the backend knows the policy it means (the DP backends).
    farkas_candidate
        ``(n,)`` a vector the backend offers for an infeasible / unbounded claim (a solver's
        ray), checked by lmcontrol.
    farkas
        A Farkas certificate the backend already ran through
        :func:`~lmcontrol.mdp.farkas.check_farkas` (DP backends).
    iterations
        Backend iterations.
    compile_time, solve_time
        Seconds spent modelling and solving.
    message
        A sentence from the backend.
    options
        The options it ran with (recorded in the Solution).
    info
        Extras with the keys of :data:`lmcontrol.solution.INFO_KEYS`.
    log
        The solver's own output, captured.
    """

    status: Status
    native_status: str = ""
    V: np.ndarray | None = None
    theta: np.ndarray | None = None
    policy: np.ndarray | None = None
    farkas_candidate: np.ndarray | None = None
    farkas: FarkasCertificate | None = None
    iterations: int | None = None
    compile_time: float = 0.0
    solve_time: float = 0.0
    message: str = ""
    options: dict[str, Any] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    log: str = ""


class Backend(ABC):
    """One solver backend. Concrete backends live one per file under :mod:`lmcontrol.solvers`
    and are listed in :data:`lmcontrol.solvers.registry.REGISTRY`."""

    #: registry name, e.g. ``"highs"``
    name: str = ""
    #: which LP forms it solves
    forms: tuple[str, ...] = FORMS
    #: one line for ``lmcontrol solvers``
    description: str = ""
    #: the Python modules it needs (checked with ``importlib.util.find_spec``, not imported)
    requires: tuple[str, ...] = ()
    #: the distribution whose version :meth:`version` reports
    distribution: str = ""
    #: how to install what it needs
    install_hint: str = ""
    #: options whose value is a policy: :func:`lmcontrol.solve` validates them against the
    #: model and passes the restricted ``(n,)`` policy
    policy_options: tuple[str, ...] = ()
    #: options whose value is a value function: :func:`lmcontrol.solve` validates them against
    #: the model (one finite number per box) and passes the restricted ``(n,)`` values
    value_options: tuple[str, ...] = ()
    #: whether :func:`lmcontrol.solve` hands the backend the normalized chain
    #: (:meth:`~lmcontrol.mdp.RestrictedMDP.normalized`: max G = max m = 1) and scales its
    #: answer back. True for the LP solvers, whose tolerances are absolute; the DP backends,
    #: whose every tolerance is relative, solve the data as given.
    normalize: bool = True

    def available(self) -> bool:
        """Whether the backend can run here (its modules are installed)."""
        try:
            return all(importlib.util.find_spec(m) is not None for m in self.requires)
        except (ImportError, ValueError):
            return False

    def missing(self) -> list[str]:
        """The required modules that are not installed."""
        out = []
        for m in self.requires:
            try:
                if importlib.util.find_spec(m) is None:
                    out.append(m)
            except (ImportError, ValueError):
                out.append(m)
        return out

    def version(self) -> str:
        """Version of the underlying solver (its distribution's metadata)."""
        dist = self.distribution or (self.requires[-1] if self.requires else "")
        return (distribution_version(dist) or "unknown") if dist else "unknown"

    @abstractmethod
    def run(self, mdp: RestrictedMDP, gamma: float, form: str, options: dict[str, Any],
            time_limit: float | None) -> BackendResult:
        """Solve and return the claim; raise :class:`~lmcontrol.errors.SolverError` on a
        backend failure and :class:`~lmcontrol.errors.InputError` on a bad option."""


def check_options(options: dict[str, Any], allowed: dict[str, Any], solver: str) -> dict[str, Any]:
    """``allowed`` (name -> default) updated by ``options``; unknown names raise InputError."""
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise InputError(unknown[0], options[unknown[0]],
                         f"Solver {solver!r} accepts the options {', '.join(sorted(allowed))}.",
                         problem="unknown option")
    out = dict(allowed)
    out.update(options)
    return out


def positive_option(name: str, value: Any, integer: bool = False) -> None:
    """Raise InputError unless ``value`` is a positive number (a count of at most 2**63 - 1 if
    ``integer``: ``max_iter=10**30`` is refused, not passed on to overflow)."""
    if integer:
        check_count(name, value)
    else:
        check_float(name, value, positive=True)
