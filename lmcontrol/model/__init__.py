"""The model layer: systems, the box grid, the Ulam build and the immutable TransferModel.

Nothing here knows about solvers: :mod:`lmcontrol.mdp` and everything above build on it. The
model's file formats are :mod:`lmcontrol.io.model_file` and :mod:`lmcontrol.io.chunked`. The
systems (``lmcontrol.model.systems``) are documented, and imported by users, as
:mod:`lmcontrol.systems`.
"""

from . import distributed
from . import systems as systems  # the subpackage; its documented path is lmcontrol.systems
from .grid import EXIT_RULES, BoxGrid, Domain, check_exit
from .partition import Partition, Refinement, TreePartition
from .policy import full_policy, restricted_policy
from .transfer import TransferModel
from .tree_build import discretize_partition
from .ulam import discretize

__all__ = [
    "EXIT_RULES",
    "BoxGrid",
    "Domain",
    "Partition",
    "Refinement",
    "TransferModel",
    "TreePartition",
    "check_exit",
    "discretize",
    "discretize_partition",
    "distributed",
    "full_policy",
    "restricted_policy",
]
