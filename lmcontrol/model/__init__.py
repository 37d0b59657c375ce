"""The model layer: systems, the box grid, the Ulam build, the immutable TransferModel and its file.

Nothing here knows about solvers: :mod:`lmcontrol.mdp` and everything above build on it.
"""

from . import distributed, systems
from .chunked_io import load_chunked, save_chunked
from .grid import EXIT_RULES, BoxGrid, Domain, check_exit
from .io import load_model, save_model
from .policy import full_policy, restricted_policy
from .transfer import TransferModel
from .ulam import discretize

__all__ = [
    "EXIT_RULES",
    "BoxGrid",
    "Domain",
    "TransferModel",
    "check_exit",
    "discretize",
    "distributed",
    "full_policy",
    "load_chunked",
    "load_model",
    "restricted_policy",
    "save_chunked",
    "save_model",
    "systems",
]
