"""Clarabel (interior point) through cvxpy (``solver="clarabel"``).

Defaults: Clarabel's own (``tol_gap_abs = tol_gap_rel = 1e-8``, ``tol_feas = 1e-8``,
``max_iter = 200``). An interior-point answer is not a vertex: on ties it splits a box's mass
over several controls, which the certificate reports (``multi_control_boxes``) while the
policy is still extracted as the paper's Theorem does. A time limit is Clarabel's
``time_limit`` (seconds); other Clarabel settings pass through by name (``tol_gap_rel=1e-10``,
``max_iter=500``, ...).
"""

from __future__ import annotations

from typing import Any

from .runner import CvxpyBackend

__all__ = ["ClarabelBackend"]


class ClarabelBackend(CvxpyBackend):
    """Clarabel (interior point, Apache 2.0) through cvxpy."""

    name = "clarabel"
    solver = "CLARABEL"
    requires = ("cvxpy", "clarabel")
    description = "Clarabel interior point through cvxpy (not a vertex: may split ties)"
    defaults: dict[str, Any] = {}
    time_limit_option = "time_limit"

