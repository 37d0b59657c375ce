"""One validator per kind of argument, shared by every public entry point.

Each function returns the value in its canonical type or raises
:class:`~lmcontrol.errors.InputError` naming the argument, the value seen and the fix. Nothing
is coerced silently: a string is not a number, and a bool is neither an integer nor a float
(``True`` would otherwise pass as 1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from numbers import Integral, Real
from typing import Any, Literal, overload

import numpy as np

from .errors import InputError

#: The largest count (iterations, sweeps, ...) lmcontrol accepts: the largest int64, the type
#: its compiled kernels and numpy count in.
MAX_COUNT = int(np.iinfo(np.int64).max)

__all__ = [
    "MAX_COUNT",
    "as_real_vector",
    "check_bool",
    "check_choice",
    "check_count",
    "check_float",
    "check_gamma",
    "check_int",
    "check_max_iter",
    "check_radius",
    "check_seed",
    "check_time_limit",
]


def _is_bool(value: object) -> bool:
    return isinstance(value, bool | np.bool_)


def check_int(name: str, value: object, *, minimum: int | None = None,
              maximum: int | None = None) -> int:
    """An integer (Python or numpy, not bool, not float) within ``[minimum, maximum]``."""
    if _is_bool(value) or not isinstance(value, Integral):
        raise InputError(name, value, _int_fix(minimum, maximum), problem="not an integer")
    v = int(value)
    if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        raise InputError(name, value, _int_fix(minimum, maximum), problem="out of range")
    return v


def _int_fix(minimum: int | None, maximum: int | None) -> str:
    if minimum is not None and maximum is not None:
        return f"Give an integer in [{minimum}, {maximum}]."
    if minimum is not None:
        return f"Give an integer >= {minimum}."
    return "Give an integer."


@overload
def check_float(name: str, value: object, *, positive: bool = ..., nonnegative: bool = ...,
                finite: bool = ..., allow_none: Literal[False] = ..., example: str = ...
                ) -> float: ...
@overload
def check_float(name: str, value: object, *, positive: bool = ..., nonnegative: bool = ...,
                finite: bool = ..., allow_none: bool, example: str = ...) -> float | None: ...
def check_float(name: str, value: object, *, positive: bool = False, nonnegative: bool = False,
                finite: bool = True, allow_none: bool = False, example: str = "") -> float | None:
    """A real number (not bool, not str): finite unless ``finite=False``, and signed as asked."""
    if value is None and allow_none:
        return None
    hint = f", e.g. {example}" if example else ""
    kind = "a positive" if positive else "a nonnegative" if nonnegative else "a"
    fix = f"Give {kind} {'finite ' if finite else ''}number{hint}" + (
        " (or None)." if allow_none else ".")
    if _is_bool(value) or not isinstance(value, Real):
        raise InputError(name, value, fix, problem="not a number")
    try:
        v = float(value)
    except OverflowError:  # a Python int (or Fraction) beyond the largest float, ~1.8e308
        raise InputError(name, value, fix, problem="too large for a float") from None
    if math.isnan(v) or (finite and not math.isfinite(v)):
        raise InputError(name, value, fix, problem="not finite")
    if positive and not v > 0:
        raise InputError(name, value, fix, problem="not positive")
    if nonnegative and not v >= 0:
        raise InputError(name, value, fix, problem="negative")
    return v


def check_gamma(gamma: object, name: str = "gamma") -> float:
    """The paper's gamma as a float: finite and positive (gamma > 1 is allowed).

    NaN, infinities and integers too large for a float (``10**400``) raise InputError.
    """
    return check_float(name, gamma, positive=True, example="1.05 (the paper allows gamma > 1)")


def check_count(name: str, value: object, *, minimum: int = 1, maximum: int = MAX_COUNT) -> int:
    """A count in ``[minimum, maximum]`` (default ``[1, MAX_COUNT]``) as an int.

    An integer (Python or numpy, not bool), or a float whose value is an integer (``1e6``, as
    JSON and scientific notation write counts; converted exactly). Other floats, NaN, infinity,
    strings and counts beyond ``maximum`` (``10**30``) raise InputError.
    """
    top = "2**63 - 1, the largest int64" if maximum == MAX_COUNT else str(maximum)
    fix = f"Give an integer from {minimum} to {top}."
    if _is_bool(value) or not isinstance(value, Real):
        raise InputError(name, value, fix, problem="not an integer")
    if isinstance(value, Integral):
        v_int = int(value)
    else:
        v = float(value)
        if not (math.isfinite(v) and v.is_integer()):
            raise InputError(name, value, fix, problem="not an integer")
        v_int = int(v)
    if not minimum <= v_int <= maximum:
        raise InputError(name, value, fix, problem="out of range")
    return v_int


def check_max_iter(max_iter: object, name: str = "max_iter") -> int:
    """An iteration limit: a positive count of at most :data:`MAX_COUNT` (see
    :func:`check_count`), e.g. ``1000``."""
    return check_count(name, max_iter, minimum=1)


def check_time_limit(time_limit: object, name: str = "time_limit") -> float | None:
    """Seconds (positive, finite) or None for no limit."""
    return check_float(name, time_limit, positive=True, allow_none=True, example="60")


def check_bool(name: str, value: object) -> bool:
    """A bool (Python or numpy); 0/1 and strings are refused."""
    if not _is_bool(value):
        raise InputError(name, value, "Give True or False.", problem="not a bool")
    return bool(value)


def check_seed(seed: object, name: str = "seed") -> int | None:
    """A seed for :func:`numpy.random.default_rng`: a nonnegative integer or None."""
    if seed is None:
        return None
    return check_int(name, seed, minimum=0)


def check_choice(name: str, value: object, choices: Sequence[Any]) -> Any:
    """One of ``choices`` (compared exactly: ``"Primal"`` is not ``"primal"``)."""
    if not isinstance(value, str | int | float | type(None)) or value not in choices:
        shown = ", ".join(repr(c) for c in choices)
        raise InputError(name, value, f"Use one of {shown}.", problem="unknown choice")
    return value


def check_radius(radius: object, dim: int, name: str = "target_radius") -> np.ndarray | None:
    """None, or half-widths: a nonnegative finite scalar or ``dim`` of them, as a ``(dim,)``
    array (bools and strings refused)."""
    if radius is None:
        return None
    fix = f"Give a nonnegative number or {dim} nonnegative half-widths (or None)."
    try:
        arr = np.asarray(radius)
    except Exception:
        raise InputError(name, radius, fix, problem="not numbers") from None
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.integer)
                                 or np.issubdtype(arr.dtype, np.floating)):
        raise InputError(name, radius, fix, problem="not numbers")
    if arr.ndim > 1 or (arr.ndim == 1 and arr.size not in (1, dim)):
        raise InputError(name, radius, fix, problem="wrong length")
    r = np.broadcast_to(arr.astype(float), (dim,)).copy()
    if not np.all(np.isfinite(r)) or np.any(r < 0):
        raise InputError(name, radius, fix, problem="negative or not finite")
    return r


def as_real_vector(name: str, value: object) -> np.ndarray:
    """``value`` as a flat float array; anything that is not real numbers (strings, bools,
    complex, objects) raises InputError. Shape and finiteness are the caller's to check."""
    try:
        arr = np.asarray(value)
    except Exception:
        arr = np.asarray(None, dtype=object)
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.integer)
                                 or np.issubdtype(arr.dtype, np.floating)):
        raise InputError(name, value, "Give an array of real numbers.",
                         problem="not an array of numbers")
    return arr.astype(float).ravel()
