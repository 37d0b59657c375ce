"""Farkas certificates: the one check behind every "infeasible" and "unbounded" lmcontrol reports.

A vector w on the non-target boxes with

    m' w > 0   and   gamma P^1_a w >= w   for every control a

proves the measure (primal) LP infeasible at gamma: any feasible theta >= 0 would give
``0 < m' w = sum_a theta_a' (I - gamma P^1_a) w <= 0``. The same w is a direction along which
the value (dual) LP is unbounded (``V = t w`` stays feasible as t grows, and ``m' V`` grows).
When also ``w >= 0``, ``gamma' P^1_a w >= w`` holds for every ``gamma' >= gamma``: the LP is
infeasible from gamma on, and ``min_a min_{j: w_j > 0} (P^1_a w)_j / w_j`` is a lower bound on
the spectral radius of every closed loop (a Collatz-Wielandt bound).

:func:`check_farkas` verifies both conditions *rigorously*: each inequality is decided on a
lower bound of the exact value computed with the a priori rounding-error bounds of
:mod:`lmcontrol.mdp.rounding`, so a vector that passes is a proof about the stored model, not a
floating-point impression. Rows the error bound cannot decide (a tight row, where ``gamma
(P^1_a w)_j = w_j`` exactly) are decided in exact rational arithmetic (:mod:`fractions`) on
the stored floats. A vector that is almost a certificate (violation at rounding level) fails;
:func:`repair_farkas` tries the thresholded copies of a candidate that the spectral method
produces.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..validation import as_real_vector, check_gamma
from .restricted import RestrictedMDP
from .rounding import ETA, dot_enclosure, down, up

__all__ = ["FarkasCertificate", "check_farkas", "farkas_lower_bound", "repair_farkas",
           "thresholded", "THRESHOLDS"]

#: At most this many products are summed in exact rational arithmetic per check (tight rows).
EXACT_TERMS = 500_000


@dataclass(frozen=True)
class FarkasCertificate:
    """A candidate Farkas vector and what lmcontrol verified about it.

    Attributes
    ----------
    w
        ``(n,)`` the vector on the non-target boxes (scaled exactly by a power of two to
        ``1/2 <= max |w| < 1``).
    gamma
        The gamma it was checked at.
    verified
        ``m' w > 0`` and ``gamma P^1_a w >= w`` for every a, proved with rounding-error bounds.
    nonnegative
        ``w >= 0``: then the proof holds for every ``gamma' >= gamma`` as well.
    violation
        ``max_{a,j} (w - gamma P^1_a w)_j^+ / (m'w / sum m)`` in floating point (0 for a
        certificate; small positive values are near misses).
    rho_lower
        For ``w >= 0``: ``min_a min_{j: w_j > 0} (P^1_a w)_j / w_j``, a lower bound on the
        spectral radius of every closed loop ``P^1_u`` (0 otherwise).
    source
        Where the vector came from (``"spectral"``, ``"reachability"``, ``"highspy ray"``, ...).
    message
        A sentence for reports.
    """

    w: np.ndarray
    gamma: float
    verified: bool
    nonnegative: bool
    violation: float
    rho_lower: float
    source: str = ""
    message: str = ""


def farkas_lower_bound(mdp: RestrictedMDP, w: np.ndarray, low: np.ndarray | None = None
                       ) -> float:
    """``min_{j: w_j > 0} min_a (P^1_a w)_j / w_j`` in floating point: for ``w >= 0``,
    ``w != 0`` a lower bound on ``rho(P_u)`` for every policy u; 0 without positive entries.
    ``low``: ``min_a P^1_a w`` where the caller has it (:meth:`RestrictedMDP.min_products`)."""
    pos = w > 0
    if not pos.any():
        return 0.0
    if low is None:
        low = mdp.products(w).min(axis=0)
    return float(np.min(low[pos] / w[pos]))


def check_farkas(mdp: RestrictedMDP, gamma: float, w: np.ndarray | None,
                 source: str = "") -> FarkasCertificate:
    """Verify ``w`` as a Farkas certificate of infeasibility at ``gamma`` (see the module).

    A candidate that is not a finite nonzero vector on the n boxes is not a certificate (the
    result says so); one that is not numbers at all raises
    :class:`~lmcontrol.errors.InputError`, as do a bad ``mdp`` or ``gamma``.
    """
    if not isinstance(mdp, RestrictedMDP):
        raise InputError("mdp", type(mdp).__name__, "Pass the RestrictedMDP of the model "
                         "(lmcontrol.mdp.restrict(model)).")
    gamma = check_gamma(gamma)
    n = mdp.n
    empty = np.zeros(n)
    if w is None:
        return FarkasCertificate(empty, gamma, False, False, float("inf"), 0.0, source,
                                 "no candidate vector")
    w = as_real_vector("w", w)
    if w.shape != (n,) or not np.all(np.isfinite(w)) or not np.any(w != 0):
        return FarkasCertificate(empty if w.shape != (n,) else np.nan_to_num(w), gamma, False,
                                 False, float("inf"), 0.0, source,
                                 "the candidate is not a finite nonzero vector on the boxes")
    _, e = np.frexp(float(np.max(np.abs(w))))
    w = np.ldexp(w, -int(e))  # scale by a power of two: exact, so tight rows stay tight
    nonneg = bool(np.all(w >= 0))
    # m'w > 0, rigorously (for w >= 0, w != 0 it holds exactly, since m > 0)
    s, s_err = dot_enclosure(mdp.m1, w)
    m_positive = True if nonneg else bool(down(s - s_err) > 0)
    # gamma (P^1_a w)_j >= w_j for all a, j, rigorously: a lower bound of the left side
    y, err = mdp.enclosure(w)
    low = down(gamma * down(y - err))
    wt = np.tile(w, mdp.M)
    if nonneg:  # P^1_a >= 0 and w >= 0: (P^1_a w)_j >= 0 >= w_j where w_j = 0, exactly
        low = np.maximum(low, 0.0)
    undecided = np.nonzero(low < wt)[0]
    holds = undecided.size == 0
    if not holds:
        # rows the error bound cannot decide (tight rows: gamma (P w)_j = w_j, e.g. exact
        # integers) are decided in exact rational arithmetic, as long as there are few; a row
        # whose upper bound is below w_j is violated, and then no exact arithmetic is needed
        with np.errstate(all="ignore"):
            high = up(gamma * up(y[undecided] + err[undecided]))
        if (np.all(high >= wt[undecided])
                and int(mdp.row_nnz.ravel()[undecided].sum()) <= EXACT_TERMS):
            holds = _exact_rows_hold(mdp.stacked_rows(undecided), undecided % n, w, gamma)
    with np.errstate(all="ignore"):
        md = max(s, ETA) / float(np.sum(mdp.m1))
        violation = float(max(np.max(wt - gamma * y), 0.0) / md) if s > 0 else float("inf")
    rho = farkas_lower_bound(mdp, w) if nonneg else 0.0
    verified = holds and m_positive
    if verified:
        extra = (f"; w >= 0, so every gamma >= {gamma:.10g} is infeasible too and "
                 f"min_u rho(P^1_u) >= {rho:.10g}") if nonneg else ""
        msg = (f"lmcontrol verified a Farkas vector w (m'w > 0, gamma P^1_a w >= w for all "
               f"{mdp.M} controls, with rounding-error bounds){extra}")
    elif not m_positive:
        msg = "the candidate has m'w <= 0: it proves nothing"
    else:
        msg = (f"the candidate violates gamma P^1_a w >= w (relative violation "
               f"{violation:.2e}): not a proof")
    return FarkasCertificate(w, gamma, verified, nonneg, violation, rho, source, msg)


#: The thresholds (relative to the largest entry) of the thresholded copies of a candidate
#: Farkas vector: the one ladder of :func:`repair_farkas` and the spectral lower bounds.
THRESHOLDS = (0.0, 1e-14, 1e-12, 1e-10, 1e-8, 1e-6, 1e-4, 1e-3, 1e-2, 1e-1, 0.3)


def thresholded(v: np.ndarray) -> Iterator[np.ndarray]:
    """Copies of ``v`` with the entries at or below ``thr * max v`` set to zero, for each
    threshold of :data:`THRESHOLDS` in turn."""
    top = float(v.max())
    for thr in THRESHOLDS:
        yield np.where(v > thr * top, v, 0.0)


def repair_farkas(mdp: RestrictedMDP, gamma: float, w: np.ndarray | None,
                  source: str = "") -> FarkasCertificate:
    """:func:`check_farkas` on ``w`` and on its thresholded copies; the first that verifies.

    A numerical candidate (a solver's ray, a Perron vector) often carries tiny entries on boxes
    outside the infeasible set whose ratios spoil the check; dropping entries below a threshold
    (relative to ``max w``) keeps the set that actually proves infeasibility. Negative entries
    of a nonnegative-looking candidate below rounding level are clipped to zero in the copies.
    Returns the best attempt: the first that verifies, else the one with the smallest
    violation (the earliest of equal ones: the candidate's own check unless a copy does
    strictly better). A candidate that is not a finite vector on the boxes is not repaired.
    """
    first = check_farkas(mdp, gamma, w, source)
    if first.verified or w is None:
        return first
    base = np.asarray(w, dtype=float).ravel()
    if base.shape != (mdp.n,) or not np.all(np.isfinite(base)):
        return first
    # scaled by a power of two (exact: a tight row of the candidate stays tight in its copies)
    base = np.ldexp(base, -int(np.frexp(base.max())[1]))
    best = first
    for cand in thresholded(base):
        res = check_farkas(mdp, gamma, cand, source)
        if res.verified:
            return res
        if res.violation < best.violation:
            best = res
    return best



def _exact_rows_hold(A: sp.csr_matrix, boxes: np.ndarray, w: np.ndarray, gamma: float) -> bool:
    """``gamma (A w)_i >= w_{boxes[i]}`` for every row i of ``A``, in exact rational
    arithmetic."""
    g = Fraction(gamma)
    wf = {}
    for r, box in enumerate(boxes):
        lo, hi = A.indptr[r], A.indptr[r + 1]
        total = Fraction(0)
        for k in range(lo, hi):
            c = int(A.indices[k])
            if c not in wf:
                wf[c] = Fraction(float(w[c]))
            total += Fraction(float(A.data[k])) * wf[c]
        if g * total < Fraction(float(w[box])):
            return False
    return True
