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

from .runner import CvxpyBackend, option_error

__all__ = ["ClarabelBackend"]


class ClarabelBackend(CvxpyBackend):
    """Clarabel (interior point, Apache 2.0) through cvxpy."""

    name = "clarabel"
    solver = "CLARABEL"
    requires = ("cvxpy", "clarabel")
    description = "Clarabel interior point through cvxpy (not a vertex: may split ties)"
    defaults: dict[str, Any] = {}
    time_limit_option = "time_limit"

    def check_solver_options(self, options: dict[str, Any]) -> None:
        """Each option is set on a ``clarabel.DefaultSettings()``: Clarabel's own check."""
        import clarabel

        settings = clarabel.DefaultSettings()
        known = [k for k in dir(settings)
                 if not k.startswith("_") and not callable(getattr(settings, k))]
        for key, value in options.items():
            if key not in known:
                raise option_error(self.name, key, value, known)
            try:
                setattr(settings, key, value)
            except Exception as e:  # TypeError, ValueError from the Rust binding
                raise option_error(self.name, key, value,
                                   detail=f"Clarabel refuses the value ({e})") from None

