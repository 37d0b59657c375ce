"""Validation shared by the modeling layer, the registry and policy evaluation."""

from __future__ import annotations

import numpy as np

from .errors import InputError

__all__ = ["check_gamma"]


def check_gamma(gamma: object) -> float:
    """The paper's gamma as a float: finite and positive (gamma > 1 is allowed)."""
    try:
        g = float(gamma)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError("gamma", gamma, "Give gamma as a positive number, e.g. 1.1.") from None
    if not np.isfinite(g) or g <= 0:
        raise InputError("gamma", gamma, "gamma must be a finite positive number (the paper "
                         "allows gamma > 1), e.g. 1.1.")
    return g
