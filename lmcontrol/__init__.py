"""lmcontrol: optimal stabilization of stochastic systems with Lyapunov measures.

The data flow is the package layout::

    model   (systems, box grid, Ulam build, TransferModel)
      -> mdp      (the solver-free kernel: restricted data, policy evaluation, certificate,
                   Farkas proofs, gamma_max, policy and value iteration)
      -> lp, solvers   (the two LPs in cvxpy; a registry of backends; solve)
      -> io       (the model, chunked-model and solution files, on one container)
      -> control, simulate, plotting, compare
      -> apps     (the command line and the paper runner)

``import lmcontrol`` needs only numpy, scipy and tqdm: cvxpy is imported by :mod:`lmcontrol.lp`
and the LP backends when used, matplotlib by :mod:`lmcontrol.plotting`, pandas by
:func:`compare`.
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from typing import Any

# .progress imports tqdm.auto once, without its notebook warning "IProgress not found"
from . import errors, mdp, progress, systems  # noqa: F401
from .adaptive import adapt
from .control import controller, lqr_gain
from .mdp import Certificate, GammaMax, certify, certify_policy, gamma_max
from .model import BoxGrid, Domain, TransferModel, discretize
from .simulate import SimulationResult, simulate, trajectory
from .solution import Solution
from .solvers import available_solvers, compare, solve
from .status import Status
from .versions import show_versions

try:
    __version__ = version("lmcontrol")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0+unknown"

__all__ = [
    "BoxGrid",
    "Certificate",
    "Domain",
    "GammaMax",
    "SimulationResult",
    "Solution",
    "Status",
    "TransferModel",
    "__version__",
    "adapt",
    "available_solvers",
    "certify",
    "certify_policy",
    "compare",
    "controller",
    "discretize",
    "errors",
    "gamma_max",
    "io",
    "lp",
    "lqr_gain",
    "mdp",
    "plotting",
    "show_versions",
    "simulate",
    "solve",
    "systems",
    "trajectory",
]

_LAZY = {"lp": ".lp", "plotting": ".plotting", "apps": ".apps", "io": ".io"}


def __getattr__(name: str) -> Any:
    """Import :mod:`lmcontrol.lp` (cvxpy), :mod:`lmcontrol.plotting` (matplotlib) and the file
    formats (:mod:`lmcontrol.io`) on use."""
    if name in _LAZY:
        return import_module(_LAZY[name], __name__)
    raise AttributeError(f"module 'lmcontrol' has no attribute {name!r}")
