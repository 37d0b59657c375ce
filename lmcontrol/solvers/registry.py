"""The solver registry: an explicit table of backends, imported only when asked for.

Importing :mod:`lmcontrol.solvers` imports no backend module and no solver package; a backend
module is imported the first time :func:`get_backend` is called for it, and whether its solver
package is installed is checked with ``importlib.util.find_spec`` (:meth:`Backend.available`).
"""

from __future__ import annotations

import importlib
from typing import Any

from ..errors import SolverNotAvailableError
from .base import Backend

__all__ = ["REGISTRY", "DEFAULT_SOLVER", "get_backend", "available_solvers",
           "registered_solvers", "backend_table"]

#: The default backend everywhere (``lmc.solve``, ``lmcontrol solve``, ``lmcontrol paper``):
#: certified policy iteration, which needs only numpy and scipy.
DEFAULT_SOLVER = "pi"

#: name -> (module, class). The order is the order of :func:`available_solvers`.
REGISTRY: dict[str, tuple[str, str]] = {
    "pi": ("lmcontrol.solvers.dp", "PolicyIterationBackend"),
    "vi": ("lmcontrol.solvers.dp", "ValueIterationBackend"),
    "highs": ("lmcontrol.solvers.cvxpy.highs", "HighsBackend"),
    "clarabel": ("lmcontrol.solvers.cvxpy.clarabel", "ClarabelBackend"),
    "osqp": ("lmcontrol.solvers.cvxpy.osqp", "OsqpBackend"),
    "scs": ("lmcontrol.solvers.cvxpy.scs", "ScsBackend"),
    "glop": ("lmcontrol.solvers.cvxpy.glop", "GlopBackend"),
    "pdlp": ("lmcontrol.solvers.cvxpy.pdlp", "PdlpBackend"),
    "scipy": ("lmcontrol.solvers.cvxpy.scipy", "ScipyBackend"),
    "highspy": ("lmcontrol.solvers.highspy", "HighspySimplex"),
    "highspy-ipm": ("lmcontrol.solvers.highspy", "HighspyIPM"),
    "highspy-pdlp": ("lmcontrol.solvers.highspy", "HighspyPDLP"),
}

_INSTANCES: dict[str, Backend] = {}


def _instance(name: str) -> Backend:
    b = _INSTANCES.get(name)
    if b is None:
        module, cls = REGISTRY[name]
        b = getattr(importlib.import_module(module), cls)()
        _INSTANCES[name] = b
    return b


def registered_solvers() -> list[str]:
    """Every registered backend name, installed or not."""
    return list(REGISTRY)


def available_solvers() -> list[str]:
    """The backends that can run here, in registry order."""
    out = []
    for name in REGISTRY:
        try:
            if _instance(name).available():
                out.append(name)
        except Exception:  # pragma: no cover - a broken install counts as absent
            continue
    return out


def get_backend(name: str, *, require_available: bool = True) -> Backend:
    """The backend registered as ``name``, matched exactly (``"pi"``, not ``"PI"``).

    Raises
    ------
    SolverNotAvailableError
        For an unknown name (the message suggests the registered spelling when the name
        differs from one in case or by a typo), or (with ``require_available``) a backend
        whose packages are not installed; the message gives the install command.
    """
    if not isinstance(name, str):
        raise SolverNotAvailableError(f"give the solver as a name, one of "
                                      f"{', '.join(REGISTRY)} (got {name!r})")
    if name not in REGISTRY:
        raise SolverNotAvailableError(f"unknown solver {name!r}{_suggestion(name)}; "
                                      f"registered solvers (names are exact): "
                                      f"{', '.join(REGISTRY)}")
    b = _instance(name)
    if require_available and not b.available():
        raise SolverNotAvailableError(
            f"solver {name!r} needs {', '.join(b.missing())}, which is not installed here; "
            f"install it with: {b.install_hint}")
    return b


def _suggestion(name: str) -> str:
    """``" (did you mean 'pi'?)"`` for a registered name that ``name`` resembles, else ``""``."""
    import difflib

    folded = name.strip().lower().replace("_", "-")
    if folded in REGISTRY:
        return f" (did you mean {folded!r}?)"
    close = difflib.get_close_matches(folded, list(REGISTRY), n=1, cutoff=0.75)
    return f" (did you mean {close[0]!r}?)" if close else ""


def backend_table() -> list[dict[str, Any]]:
    """One row per registered backend: name, installed, version, forms, description, install."""
    rows = []
    for name in REGISTRY:
        b = _instance(name)
        ok = b.available()
        rows.append({"name": name, "installed": ok, "version": b.version() if ok else "",
                     "forms": ",".join(b.forms), "description": b.description,
                     "install": "" if ok else b.install_hint})
    return rows
