"""The solver-free kernel: restricted data, policy evaluation, graph and spectral facts,
Farkas certificates, the optimality certificate, gamma_max, and policy and value iteration.

Nothing here imports cvxpy, highspy, pandas or matplotlib; the LP backends in
:mod:`lmcontrol.solvers` sit on top of it, and every answer they give is checked here.

Each mathematical fact has one home: :func:`evaluate` is the only policy evaluation (used by
policy iteration, the certificate, :func:`certify_policy` and :func:`gamma_max`),
:meth:`RestrictedMDP.closed_loop` the only closed loop, :func:`check_farkas` the only
infeasibility proof.
"""

from .certificate import (
    LOOSE,
    STRICT,
    Certificate,
    Tolerances,
    certify,
    certify_policy,
    extract_policy,
)
from .evaluate import Evaluation, PolicyEvaluation, evaluate, evaluate_policy
from .farkas import FarkasCertificate, check_farkas, farkas_lower_bound, repair_farkas
from .gamma import GammaMax, gamma_max
from .graph import nilpotent_policy, reach_policy, unreachable_boxes
from .iteration import (
    DPResult,
    Feasibility,
    find_transient_policy,
    greedy,
    policy_iteration,
    value_iteration,
    value_sweeps,
)
from .restricted import RestrictedMDP, restrict
from .spectral import Decision, SpectralResult, min_spectral_radius

__all__ = [
    "LOOSE",
    "STRICT",
    "Certificate",
    "DPResult",
    "Decision",
    "Evaluation",
    "FarkasCertificate",
    "Feasibility",
    "GammaMax",
    "PolicyEvaluation",
    "RestrictedMDP",
    "SpectralResult",
    "Tolerances",
    "certify",
    "certify_policy",
    "check_farkas",
    "evaluate",
    "evaluate_policy",
    "extract_policy",
    "farkas_lower_bound",
    "find_transient_policy",
    "gamma_max",
    "greedy",
    "min_spectral_radius",
    "nilpotent_policy",
    "policy_iteration",
    "reach_policy",
    "repair_farkas",
    "restrict",
    "unreachable_boxes",
    "value_iteration",
    "value_sweeps",
]
