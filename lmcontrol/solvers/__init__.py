"""Solver registry: one file per backend, each registering itself on import.

``lmc.available_solvers()`` lists what is installed; ``lmc.solve(model, gamma, solver, form)``
runs one backend and returns a certified :class:`~lmcontrol.solution.Solution`.
"""

from __future__ import annotations

import importlib
import importlib.util

from ._registry import (
    FORMS,
    Backend,
    RawResult,
    available_solvers,
    get_backend,
    register,
    registered_solvers,
    solve,
)

# Backend modules, in the order `available_solvers()` lists them. Each one registers its
# backends whether or not the solver package is installed (`available()` says which are).
_BACKEND_MODULES = (
    "highs_",  # HiGHS through cvxpy
    "clarabel_",  # Clarabel (interior point) through cvxpy
    "osqp_",  # OSQP (ADMM) through cvxpy
    "scs_",  # SCS (ADMM, splitting conic) through cvxpy
    "glop_",  # GLOP (OR-Tools simplex) through cvxpy
    "pdlp_",  # PDLP (OR-Tools first-order) through cvxpy
    "scipy_",  # SciPy's linprog (HiGHS inside) through cvxpy
    "highspy_",  # HiGHS directly through highspy: simplex, IPM with crossover, PDLP
    "policy_iteration",  # Howard's policy iteration, certified ("pi")
    "value_iteration",  # value iteration ("vi")
)

for _mod in _BACKEND_MODULES:
    if importlib.util.find_spec(f"{__name__}.{_mod}") is not None:
        importlib.import_module(f"{__name__}.{_mod}")

__all__ = [
    "FORMS",
    "Backend",
    "RawResult",
    "available_solvers",
    "get_backend",
    "register",
    "registered_solvers",
    "solve",
]
