"""The one validator of policies (one control index per box) and of value functions given
as a start (one real number per box).

A policy is an integer array of control indices into ``model.controls``. On all N boxes it has
``-1`` on target boxes (where the LP policy is undefined and a local controller acts); on the n
non-target boxes (order of ``model.nontarget``) it is the restricted policy the kernel
:mod:`lmcontrol.mdp` works with. Every entry point that takes a policy (policy evaluation, the
certificate, warm starts, simulation, the feedback law, plots) goes through :func:`full_policy`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import InputError
from ..validation import as_real_vector
from .transfer import TransferModel

__all__ = ["full_policy", "restricted_policy", "restricted_values"]


def full_policy(model: TransferModel, policy: Any, argument: str = "policy", *,
                allow_unset: bool = False) -> np.ndarray:
    """``policy`` as an ``(N,)`` int64 array, -1 on target boxes, validated.

    Parameters
    ----------
    model
        The :class:`~lmcontrol.model.transfer.TransferModel` the policy belongs to.
    policy
        ``(N,)`` control indices (entries on target boxes are ignored), ``(n,)`` indices on the
        non-target boxes, or an object with a ``policy`` attribute (a
        :class:`~lmcontrol.Solution`). Integer arrays, or float arrays of whole numbers.
    argument
        Name used in error messages.
    allow_unset
        Accept ``-1`` on non-target boxes too ("no control from the policy here": simulation
        then uses the local controller).

    Raises
    ------
    InputError
        On a wrong length, non-integers, bools, or indices out of range.
    """
    if not isinstance(model, TransferModel):
        raise InputError("model", type(model).__name__, "Pass an lmcontrol.TransferModel.")
    if policy is not None and not isinstance(policy, np.ndarray | list | tuple):
        inner = getattr(policy, "policy", None)
        if inner is not None:
            policy = inner
    N, M = model.n_boxes, model.n_controls
    keep = model.nontarget
    fix = (f"Give a policy of length N = {N} (a control index in 0..{M - 1} per box, -1 on "
           f"target boxes) or of length n = {keep.size} (non-target boxes only).")
    if policy is None:
        raise InputError(argument, None, fix)
    try:
        arr = np.asarray(policy)
    except Exception:
        raise InputError(argument, type(policy).__name__, fix) from None
    if arr.ndim != 1 or arr.size not in (N, keep.size):
        raise InputError(argument, arr, fix, problem="wrong length")
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.integer)
                                 or np.issubdtype(arr.dtype, np.floating)):
        raise InputError(argument, arr, "Policy entries must be integers (control indices).",
                         problem="not integers")
    if np.issubdtype(arr.dtype, np.floating) and not (
            np.all(np.isfinite(arr)) and np.all(arr == np.round(arr))):
        raise InputError(argument, arr, "Policy entries must be whole numbers (control "
                         "indices).", problem="non-integer entries")
    if np.issubdtype(arr.dtype, np.floating) and arr.size and np.max(np.abs(arr)) > 2**62:
        raise InputError(argument, arr, fix, problem="control index out of range")
    arr = arr.astype(np.int64)
    if arr.size == N:
        u = arr[keep]
    else:
        u = arr
    low = -1 if allow_unset else 0
    bad = np.nonzero((u < low) | (u >= M))[0]
    if bad.size:
        b = int(bad[0])
        allowed = f"0..{M - 1}" + (" or -1" if allow_unset else "")
        raise InputError(argument, int(u[b]), f"Every non-target box needs a control index in "
                         f"{allowed} (box {int(keep[b])} has {int(u[b])}).",
                         problem="control index out of range")
    out = np.full(N, -1, dtype=np.int64)
    out[keep] = u
    return out


def restricted_policy(model: TransferModel, policy: Any, argument: str = "policy") -> np.ndarray:
    """``policy`` on the non-target boxes: ``(n,)`` int64 in ``0..M-1`` (see
    :func:`full_policy`)."""
    return full_policy(model, policy, argument)[model.nontarget]


def restricted_values(model: TransferModel, values: Any, argument: str = "values"
                      ) -> np.ndarray:
    """``values``, one real number per box of ``model`` (``(N,)``; entries on target boxes are
    ignored), on the non-target boxes: ``(n,)`` float, every entry finite."""
    v = as_real_vector(argument, values)
    if v.size != model.n_boxes:
        raise InputError(argument, f"{v.size} values", f"Give one value per box of the model "
                         f"({model.n_boxes}, target boxes included).", problem="wrong length")
    out = v[model.nontarget]
    if not np.all(np.isfinite(out)):
        raise InputError(argument, "non-finite values", "Give finite values on every "
                         "non-target box.", problem="not finite")
    return out
