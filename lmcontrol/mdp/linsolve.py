"""THE linear solves of the kernel: which method, and how, in one place.

Two kinds of systems are solved with the restricted closed loop ``P_u`` of a policy:

* the resolvent ``(I - gamma P_u) x = b`` and its transpose (:class:`ClosedLoopSystem`: the
  policy's value and Lyapunov measure in :func:`~lmcontrol.mdp.evaluate.evaluate`, the float
  solves of the verified bound);
* the shifted system ``(s I - P_u) z = b`` with ``s`` just above ``rho(P_u)``
  (:class:`ShiftedSystem`: the inverse iteration of spectral policy iteration).

Both choose between BiCGSTAB (memory linear in the nonzeros; a few hundred products) and a
sparse LU (fill that grows faster than the problem, but one factorization serves many solves)
by :func:`use_krylov`, from the one set of thresholds below. No result depends on the choice
for its proof: every iterative answer passes an explicit residual check before it is used, and
the proofs (Collatz-Wielandt bounds, the verified bound) are decided on the vectors that come
out. ``benchmarks/bench_scale.py`` measures where each method pays.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import InputError
from .restricted import RestrictedMDP

__all__ = ["ClosedLoopSystem", "ShiftedSystem", "use_krylov", "near_singular_method",
           "bicgstab", "ITERATIVE_MIN", "SHIFTED_ITERATIVE_MIN", "KRYLOV_SHIFT", "RESIDUAL_TOL",
           "KRYLOV_MAXITER", "METHODS", "PROOF_STEPS"]

#: Restricted boxes from which the resolvent ``I - gamma P_u`` is solved with BiCGSTAB first.
ITERATIVE_MIN = 2500
#: Restricted boxes from which the shifted system ``s I - P_u`` of the inverse iteration is
#: solved with BiCGSTAB. It is nearly singular by design (``s`` hugs ``rho(P_u)``), so BiCGSTAB
#: needs many more iterations there and one LU serves the several solves of a shift: the LU
#: pays up to a much larger size than for the resolvent.
SHIFTED_ITERATIVE_MIN = 20_000
#: Relative shift ``s / rho_bound - 1`` from which the shifted solves may use BiCGSTAB (at
#: smaller shifts ``s I - P_u`` is too ill-conditioned for it).
KRYLOV_SHIFT = 1e-5
#: An iterative solution x of ``A x = b`` is accepted when
#: ``max |b - A x| <= RESIDUAL_TOL * (max |b| + max |x|)``.
RESIDUAL_TOL = 1e-14
#: BiCGSTAB iterations per solve, at most.
KRYLOV_MAXITER = 3000
#: Ways to solve the resolvent: ``"auto"`` (:func:`use_krylov`), ``"lu"``, ``"krylov"``
#: (BiCGSTAB, LU only on failure) or ``"mlu"``: the LU of the M-matrix ``I - gamma P_u``
#: without pivoting, in a symmetric fill-reducing ordering. For a transient closed loop its
#: pivots are all positive and its triangular solves of a positive right-hand side add
#: positive terms only, so every entry of V and mu keeps a small *relative* error where a
#: pivoted LU's error is relative to the largest entry (a hair below gamma_max the entries span
#: twenty orders of magnitude and a pivoted LU returns negative ones).
METHODS = ("auto", "lu", "krylov", "mlu")
#: Inverse-iteration vectors ``(I - gamma P_u)^{-k} 1`` (or its transpose's) a transience proof
#: tries at most, the first included, where the first vector's proof rounds away (a hair below
#: gamma_max): :func:`~lmcontrol.mdp.evaluate.evaluate` and
#: :func:`~lmcontrol.mdp.verified.prove_transient`.
PROOF_STEPS = 8


def use_krylov(n: int, *, shifted: bool = False, rel_shift: float | None = None) -> bool:
    """Whether a system of ``n`` restricted boxes is solved with BiCGSTAB first.

    The resolvent from :data:`ITERATIVE_MIN` boxes on; the shifted system from
    :data:`SHIFTED_ITERATIVE_MIN` boxes on and only while its relative shift is at least
    :data:`KRYLOV_SHIFT`. The one place this choice is made."""
    if not shifted:
        return n >= ITERATIVE_MIN
    return n >= SHIFTED_ITERATIVE_MIN and (rel_shift is None or rel_shift >= KRYLOV_SHIFT)


def near_singular_method(n: int) -> str:
    """The method for a resolvent known to be nearly singular (an evaluation a hair inside
    gamma_max): the LU wherever the shifted solves would factorize too, since BiCGSTAB then
    needs thousands of iterations; ``"auto"`` above that size."""
    return "auto" if use_krylov(n, shifted=True) else "lu"


def _accepted(A: sp.csr_matrix, b: np.ndarray, x: np.ndarray) -> bool:
    if not np.all(np.isfinite(x)):
        return False
    r = b - A @ x
    return bool(np.max(np.abs(r), initial=0.0)
                <= RESIDUAL_TOL * (np.max(np.abs(b), initial=0.0) + np.max(np.abs(x), initial=0.0)))


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    # numpy's own pairwise sum, not BLAS: a multi-threaded BLAS dot of a few 10^4 entries
    # spends its time waking threads
    return float(np.add.reduce(a * b))


def bicgstab(A: sp.csr_matrix, b: np.ndarray, x0: np.ndarray | None, rtol: float,
              maxiter: int) -> tuple[np.ndarray, int]:
    """BiCGSTAB (van der Vorst) for ``A x = b`` until ``||b - A x||_2 <= rtol ||b||_2``;
    restarted from the current iterate on a breakdown. Returns ``(x, iterations)``."""
    x = np.zeros_like(b) if x0 is None else np.array(x0, dtype=float)
    bnorm = np.sqrt(_dot(b, b))
    if bnorm == 0.0:
        return np.zeros_like(b), 0
    target = rtol * bnorm
    r = b - A @ x
    it = 0
    while it < maxiter:
        rhat = r.copy()
        rho_old = alpha = omega = 1.0
        v = np.zeros_like(b)
        p = np.zeros_like(b)
        while it < maxiter:
            it += 1
            rho = _dot(rhat, r)
            if rho == 0.0 or omega == 0.0 or not np.isfinite(rho):
                break  # breakdown: restart
            beta = (rho / rho_old) * (alpha / omega)
            p = r + beta * (p - omega * v)
            v = A @ p
            den = _dot(rhat, v)
            if den == 0.0 or not np.isfinite(den):
                break
            alpha = rho / den
            s_ = r - alpha * v
            if np.sqrt(_dot(s_, s_)) <= target:
                x += alpha * p
                return x, it
            t = A @ s_
            tt = _dot(t, t)
            omega = _dot(t, s_) / tt if tt > 0 else 0.0
            x += alpha * p + omega * s_
            r = s_ - omega * t
            rn = np.sqrt(_dot(r, r))
            if not np.isfinite(rn):
                return x, it
            if rn <= target:
                return x, it
            rho_old = rho
        r = b - A @ x
        if np.sqrt(_dot(r, r)) <= target or not np.all(np.isfinite(x)):
            return x, it
    return x, it


def _krylov(A: sp.csr_matrix, b: np.ndarray, x0: np.ndarray | None) -> tuple[np.ndarray | None,
                                                                             int]:
    """BiCGSTAB for ``A x = b`` plus up to three refinement solves on the residual; None when
    the result does not pass :func:`_accepted`."""
    with np.errstate(all="ignore"):
        x, count = bicgstab(A, b, x0, 1e-13, KRYLOV_MAXITER)
        for _ in range(3):
            if not np.all(np.isfinite(x)):
                return None, count
            if _accepted(A, b, x):
                return x, count
            d, k = bicgstab(A, b - A @ x, None, 1e-9, KRYLOV_MAXITER)
            count += k
            x = x + d
    return (x, count) if _accepted(A, b, x) else (None, count)


class ClosedLoopSystem:
    """``I - gamma P_u`` of one policy, and THE way its linear systems are solved.

    :meth:`krylov` is BiCGSTAB with refinement, accepted only on the residual check
    (:data:`RESIDUAL_TOL`); :meth:`lu` a sparse LU (factored once, kept) with ``refine``
    refinement steps; :meth:`solve` chooses by :func:`use_krylov` (BiCGSTAB from
    :data:`ITERATIVE_MIN` boxes on, the LU below that and whenever BiCGSTAB is not accepted).
    :func:`~lmcontrol.mdp.evaluate.evaluate` and the verified bound
    (:mod:`lmcontrol.mdp.verified`) both solve here.

    Attributes
    ----------
    Pu
        The closed loop ``P^1_u`` (CSR), as stored.
    A
        ``I - gamma P^1_u`` (CSR).

    Memory: the system holds the closed loop's rows twice (``Pu`` and ``A``, 12 bytes an entry
    each); ``B = gamma P_u`` is made on demand (sharing ``Pu``'s index arrays) and the
    transposed solves read ``A`` through its transpose view (a CSC product, the same floats
    as a CSR copy of ``A'``: each entry summed in the same order from zero).
    """

    def __init__(self, mdp: RestrictedMDP, u: np.ndarray, gamma: float, method: str = "auto"):
        if method not in METHODS:
            raise InputError("method", method, f"Use one of {METHODS}.")
        #: the chain it was assembled from: a system is only ever used with this one
        self.mdp = mdp
        self.n = mdp.n
        self.gamma = gamma
        self.method = method
        self.u = np.asarray(u, dtype=np.int64)
        self.Pu = mdp.closed_loop(u)
        self.A = (sp.identity(self.n, format="csr") - self.B).tocsr()
        self._factor: tuple[sp.csc_matrix, spla.SuperLU] | None = None
        self.iterations = 0

    @property
    def B(self) -> sp.csr_matrix:
        """``gamma P^1_u`` (CSR, made on each use: ``gamma`` times ``Pu``'s entries on its index
        arrays, the floats of ``gamma * Pu``)."""
        Pu = self.Pu
        return sp.csr_matrix((self.gamma * Pu.data, Pu.indices, Pu.indptr), shape=Pu.shape)

    @property
    def factored(self) -> bool:
        """Whether the sparse LU has been computed (and is kept)."""
        return self._factor is not None

    @property
    def iterative(self) -> bool:
        """Whether :meth:`solve` tries BiCGSTAB first."""
        return self.method == "krylov" or (self.method == "auto" and use_krylov(self.n))

    def krylov(self, b: np.ndarray, x0: np.ndarray | None = None, trans: bool = False
               ) -> np.ndarray | None:
        """BiCGSTAB for ``A x = b`` (``A' x = b`` with ``trans``) from ``x0`` (ignored unless
        finite); None when the answer does not pass the residual check."""
        A = self.A.T if trans else self.A
        start = x0 if x0 is not None and np.all(np.isfinite(x0)) else None
        x, it = _krylov(A, b, start)
        self.iterations += it
        return x

    def lu(self, b: np.ndarray, refine: int = 1, trans: bool = False) -> np.ndarray:
        """``A^{-1} b`` (``A'^{-1} b`` with ``trans``) by a sparse LU plus ``refine``
        refinement steps (the M-matrix LU without pivoting where :attr:`method` is ``"mlu"``,
        a pivoted one otherwise). Raises ``RuntimeError`` when ``A`` is exactly singular."""
        with np.errstate(all="ignore"):
            if self._factor is None:
                Ac = self.A.tocsc()
                self._factor = (Ac, spla.splu(Ac, diag_pivot_thresh=0.0,
                                              options={"SymmetricMode": True})
                                if self.method == "mlu" else spla.splu(Ac))
            Ac, lu = self._factor
            t = "T" if trans else "N"
            x = lu.solve(b, trans=t)
            for _ in range(refine):
                x = x + lu.solve(b - (Ac.T @ x if trans else Ac @ x), trans=t)
            return x

    def belongs_to(self, mdp: RestrictedMDP, u: np.ndarray, gamma: float) -> bool:
        """Whether this is ``I - gamma P_u`` of policy ``u`` on ``mdp`` (the same object)."""
        return (self.mdp is mdp and self.gamma == gamma
                and np.array_equal(self.u, np.asarray(u, dtype=np.int64)))

    def solve(self, b: np.ndarray, x0: np.ndarray | None = None, trans: bool = False,
              refine: int = 1) -> np.ndarray:
        """``A^{-1} b``: BiCGSTAB where :attr:`iterative`, the LU otherwise or on failure
        (``RuntimeError`` when exactly singular)."""
        if self.iterative:
            x = self.krylov(b, x0, trans)
            if x is not None:
                return x
        return self.lu(b, refine, trans)


class ShiftedSystem:
    """``(s I - P_u) z = b`` for the inverse iteration of spectral policy iteration.

    BiCGSTAB where :func:`use_krylov` says so (warm-started from the last solution, accepted
    only when it returns a positive z with a small residual), else, or after BiCGSTAB failed
    once, a sparse LU. For ``s > rho(P_u)`` the matrix is a nonsingular M-matrix: its LU exists
    with positive pivots in every symmetric ordering, so it is factorized without pivoting and
    the fill-reducing ordering is kept (z > 0 holds exactly for b > 0)."""

    def __init__(self, Pu: sp.csr_matrix, s: float, rel_shift: float) -> None:
        n = Pu.shape[0]
        self.A = (s * sp.identity(n, format="csr") - Pu).tocsr()
        self.krylov = use_krylov(n, shifted=True, rel_shift=rel_shift)
        self.factor: spla.SuperLU | None = None
        self.last: np.ndarray | None = None
        self.uses = 0

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``(s I - P_u)^{-1} b`` (``RuntimeError`` when ``s`` is exactly an eigenvalue)."""
        self.uses += 1
        if self.krylov:
            with np.errstate(all="ignore"):
                x0 = None if self.last is None else self.last * (b.max() / self.last.max())
                z, _ = bicgstab(self.A, b, x0, 1e-12, 400)
                r = b - self.A @ z
            if (np.all(np.isfinite(z)) and z.min() > 0
                    and np.max(np.abs(r)) <= 1e-10 * np.max(np.abs(b))):
                self.last = z
                return z
            self.krylov = False
        if self.factor is None:
            self.factor = spla.splu(self.A.tocsc(), diag_pivot_thresh=0.0,
                                    options={"SymmetricMode": True})
        return self.factor.solve(b)
