"""Rigorous bounds on floating-point results: what the verified checks are built on.

numpy computes in IEEE double precision with round-to-nearest. Two facts make its results
usable in proofs without exact arithmetic:

* one rounded operation is within one ulp of the exact result, so ``nextafter(r, -inf) <=
  exact <= nextafter(r, +inf)`` for ``r = fl(a op b)`` (:func:`down`, :func:`up`);
* a sparse product ``y = A x`` with at most k terms per row, summed in any order (with or
  without fused multiply-adds), satisfies ``|y - A x| <= gamma_k |A| |x| + k eta``
  componentwise, with ``gamma_k = k u / (1 - k u)``, ``u = 2^-53`` and ``eta = 2^-1074`` the
  smallest subnormal (Higham, *Accuracy and Stability of Numerical Algorithms*, 2nd ed.,
  section 3.1; the ``k eta`` term covers underflow) (:func:`matvec_enclosure`).

``|A| |x|`` is itself computed in floating point; its rounding is covered by evaluating it with
the same bound and taking an upper bound (:func:`up`).
"""

from __future__ import annotations

from typing import overload

import numpy as np
import scipy.sparse as sp

__all__ = ["UNIT_ROUNDOFF", "ETA", "gamma_k", "down", "up", "matvec_enclosure",
           "enclosure_error", "dot_enclosure", "max_row_nnz", "collatz_wielandt_upper"]

UNIT_ROUNDOFF = 2.0**-53
ETA = 2.0**-1074


def gamma_k(k: int) -> float:
    """``k u / (1 - k u)``, rounded up (a slight overestimate is still a valid bound)."""
    ku = k * UNIT_ROUNDOFF
    if ku >= 0.5:
        raise ValueError(f"sums of {k} terms are too long for the a priori error bound")
    return float(np.nextafter(ku / (1.0 - ku), np.inf)) * (1.0 + 4 * UNIT_ROUNDOFF)


@overload
def down(x: float) -> float: ...
@overload
def down(x: np.ndarray) -> np.ndarray: ...
def down(x: np.ndarray | float) -> np.ndarray | float:
    """The float below ``x`` (a lower bound of the exact value behind one rounded result):
    elementwise for an array, a numpy float (a ``float``) for a number."""
    return np.nextafter(x, -np.inf)


@overload
def up(x: float) -> float: ...
@overload
def up(x: np.ndarray) -> np.ndarray: ...
def up(x: np.ndarray | float) -> np.ndarray | float:
    """The float above ``x`` (an upper bound of the exact value behind one rounded result):
    elementwise for an array, a numpy float (a ``float``) for a number."""
    return np.nextafter(x, np.inf)


def max_row_nnz(A: sp.csr_matrix) -> int:
    """The largest number of stored entries in a row of a CSR matrix."""
    return int(np.max(np.diff(A.indptr))) if A.shape[0] else 0


def matvec_enclosure(A: sp.csr_matrix, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(y, err)`` with ``y = A @ x`` as computed and ``|y - A x| <= err`` exactly.

    ``A`` is the CSR matrix as stored (its floats are the data the proof is about).
    """
    x = np.asarray(x, dtype=float)
    y = A @ x
    absA = abs(A)
    return y, enclosure_error(absA @ np.abs(x), max_row_nnz(A))


def enclosure_error(mag: np.ndarray, k: int) -> np.ndarray:
    """The ``err`` of :func:`matvec_enclosure` from ``mag = |A| |x|`` as computed, for rows of
    at most ``k`` stored entries: ``|y - A x| <= err`` exactly for ``y = A @ x`` as computed
    (the one place this bound is written)."""
    k = max(int(k), 1)
    g = gamma_k(k + 2)  # the bound for |A||x| itself needs the same k, plus safety
    # exact |A||x| <= mag (1 + g) + k eta; then the error of y is at most g times that
    return up(up(g * up(mag * (1.0 + g) + k * ETA)) + k * ETA)


def collatz_wielandt_upper(A: sp.csr_matrix, x: np.ndarray) -> float:
    """A proved upper bound on ``rho(A)`` for a nonnegative A: ``max_j (A x)_j / x_j`` for a
    positive x, every rounding bounded upward (``inf`` where x is not finite and positive).

    For ``A >= 0`` and ``x > 0``, ``A x <= c x`` gives ``rho(A) <= c`` (Collatz-Wielandt); the
    exact ``(A x)_j`` lies below ``up(y_j + err_j)`` (:func:`matvec_enclosure`) and each
    quotient is rounded up.
    """
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return 0.0
    if not (np.all(np.isfinite(x)) and x.min() > 0):
        return float("inf")
    y, err = matvec_enclosure(A, x)
    return float(up(np.max(up(up(y + err) / x))))


def dot_enclosure(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """``(s, err)`` with ``s = a @ b`` as computed and ``|s - a'b| <= err`` exactly."""
    a = np.asarray(a, dtype=float).ravel()
    b = np.asarray(b, dtype=float).ravel()
    s = float(a @ b)
    k = max(a.size, 1)
    g = gamma_k(k + 2)
    mag = float(np.abs(a) @ np.abs(b))
    err = float(up(up(g * up(mag * (1.0 + g) + k * ETA)) + k * ETA))
    return s, err
