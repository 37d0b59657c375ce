"""Solver backends: an explicit registry, one file per backend, and ``solve``.

``lmc.available_solvers()`` lists what can run here; ``lmc.solve(model, gamma, solver, form)``
runs one backend and returns a :class:`~lmcontrol.Solution` whose status lmcontrol certified;
``lmc.compare`` runs several side by side.
Importing this package imports no solver: backends load on first use (:mod:`.registry`).
"""

from .base import FORMS, Backend, BackendResult
from .compare import compare  # noqa: E402  (after solve: it runs solve on each backend)
from .registry import (
    DEFAULT_SOLVER,
    REGISTRY,
    available_solvers,
    backend_table,
    get_backend,
    registered_solvers,
)
from .solve import DEFAULT_GAMMA, solve

__all__ = [
    "DEFAULT_GAMMA",
    "DEFAULT_SOLVER",
    "FORMS",
    "REGISTRY",
    "Backend",
    "BackendResult",
    "available_solvers",
    "backend_table",
    "compare",
    "get_backend",
    "registered_solvers",
    "solve",
]
