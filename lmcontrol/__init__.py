"""lmcontrol: optimal stabilization of stochastic systems with Lyapunov measures.

The data flow is ``system -> partition -> transfer model -> LP (primal | dual) -> solver ->
solution + certificate -> policy -> closed-loop simulation -> plots / reports``.
"""

from . import errors, lp, systems
from .certificate import Certificate, certify
from .compare import compare
from .gamma import GammaMax, gamma_max
from .partition import BoxGrid
from .policy import certify_policy
from .simulate import SimulationResult, lqr_gain, simulate, trajectory
from .solution import Solution
from .solvers import available_solvers, solve
from .transfer import TransferModel, discretize

__version__ = "0.1.0"

__all__ = [
    "BoxGrid",
    "Certificate",
    "GammaMax",
    "SimulationResult",
    "Solution",
    "TransferModel",
    "__version__",
    "available_solvers",
    "certify",
    "certify_policy",
    "compare",
    "discretize",
    "errors",
    "gamma_max",
    "lp",
    "lqr_gain",
    "simulate",
    "solve",
    "systems",
    "trajectory",
]


def __getattr__(name: str):  # lazy: matplotlib is an optional extra
    if name == "plotting":
        import importlib

        return importlib.import_module(".plotting", __name__)
    raise AttributeError(f"module 'lmcontrol' has no attribute {name!r}")
