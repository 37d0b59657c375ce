"""Elementary functions for vector fields, with a compiled twin (:mod:`lmcontrol.kernels._compiled`
overloads them for numba)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["sincos"]


def sincos(x: Any) -> tuple[Any, Any]:
    """``(sin x, cos x)``: numpy's in Python, a vectorizable polynomial in compiled code.

    In a vector field this is the fast way to get both: numpy's ``np.sin``/``np.cos`` on the
    numpy path (so that path reproduces a model built with them bit for bit), a branch-free
    reduction and Cephes' polynomials in compiled code (vectorized by LLVM across the points
    of a block; within 2 ulp of the C library away from the zeros of sin and cos, within
    2^-52 of it everywhere, and sin(-x) = -sin(x), cos(-x) = cos(x) bit for bit).
    """
    return np.sin(x), np.cos(x)
