"""HiGHS directly through highspy, without cvxpy: ``"highspy"`` (simplex), ``"highspy-ipm"``
(interior point with crossover) and ``"highspy-pdlp"`` (HiGHS's first-order PDLP).

The LP is passed as one :class:`highspy.HighsLp` built from CSC arrays (no Python loops):

* ``form="primal"``: columns ``theta[a, j]`` at index ``a n + j`` (``theta >= 0``, cost
  ``G^a_j``), one equality row per box: ``sum_a (I - gamma P^1_a') theta^a = m``;
* ``form="dual"``: columns V (free), minimize ``-m' V``, rows ``a n + j``:
  ``((I - gamma P^1_a) V)_j <= G^a_j``.

**Sign conventions** (the one statement for lmcontrol is in :mod:`lmcontrol.lp.problems`):
HiGHS reports duals with ``c - A' y = z`` (``z = col_dual``, the reduced costs). The primal
form's rows are written ``sum_a (I - gamma P^1_a') theta^a = m``, so their multipliers *are*
the value function, ``V = +row_dual``. (cvxpy reports the opposite sign for the same row, but
lmcontrol's cvxpy LP writes that row negated, so there too ``V = +dual_value``.) For the dual
form, minimized as ``-m' V``, the multipliers of the ``<=`` rows are ``row_dual <= 0`` and
``theta = -row_dual``.

**Statuses** are one table, :data:`HIGHS_STATUS` (every ``HighsModelStatus``): ``kOptimal``
-> ``"optimal"`` (then certified by the registry); ``kInfeasible`` -> ``"infeasible"`` (primal
form); ``kUnbounded`` -> ``"unbounded"`` (dual form); ``kUnboundedOrInfeasible`` (what presolve
often says) is resolved by the structure: the primal cannot be unbounded (``G >= 0``,
``theta >= 0``), so it is ``"infeasible"``; the dual cannot be infeasible (``V = 0`` is feasible
for ``G >= 0``), so it is ``"unbounded"``. ``kTimeLimit`` and ``kIterationLimit`` (and the
objective/solution limits) -> ``"time_limit"``; everything else -> ``"error"``.

**Options** (``lmc.solve(..., solver="highspy", presolve="off")``): ``presolve`` ("on" default,
"off", "choose"; HiGHS presolve can dominate the run time on these LPs: record both),
``simplex_strategy`` ("dual" default, "primal", "auto", or HiGHS's integer),
``basis_from_policy`` (simplex only: a policy, full ``(N,)`` or restricted ``(n,)``, turned into
a starting basis: the column ``theta^{u(j)}_j`` basic in every row for the primal form, the rows
``(u(j), j)`` nonbasic at their upper bound for the dual; presolve is switched off, as HiGHS
needs the basis of the unreduced LP), ``crossover`` (ipm only, "on" default), and any other HiGHS
option by its HiGHS name (e.g. ``threads=1``, ``primal_feasibility_tolerance=1e-9``).
Every highspy exception is re-raised as :class:`lmcontrol.errors.SolverError`.

**Claims of infeasibility** are checked by lmcontrol (:mod:`lmcontrol.solvers.solve`): HiGHS's
dual ray (primal form) or primal ray (dual form), when it has one, is offered as the Farkas
candidate ``w`` with ``(I - gamma P^1_a) w <= 0`` for every a and ``m' w > 0``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..errors import InputError, SolverError
from ..mdp.restricted import RestrictedMDP
from ..status import Status
from ..versions import distribution_version
from .base import FORMS, Backend, BackendResult
from .status_table import (
    Verdict,
    infeasible,
    infeasible_or_unbounded,
    limit,
    lookup,
    same,
    unbounded,
)

__all__ = ["HighspySimplex", "HighspyIPM", "HighspyPDLP", "build_lp", "map_status", "HIGHS_STATUS",
           "basis_from_policy", "check_highs_options"]

_STRATEGIES = {"auto": 0, "choose": 0, "dual": 1, "primal": 4}
_PRESOLVE = {"on": "on", "off": "off", "choose": "choose", True: "on", False: "off"}


def _highspy() -> Any:
    try:
        import highspy
    except ImportError as e:  # pragma: no cover - highspy is a core dependency
        raise SolverError("highspy is not installed: pip install highspy") from e
    return highspy


def check_highs_options(options: dict[str, Any], solver: str) -> None:
    """Raise :class:`~lmcontrol.errors.InputError` for an option HiGHS itself refuses.

    Each option is set on a fresh ``highspy.Highs``: an unknown name or a value of the wrong
    type or range is refused by HiGHS's own ``setOptionValue``. Used by the highspy backends
    and by cvxpy's HiGHS (``solver="highs"``), so both refuse the same options.
    """
    _with_options(options, solver)


def _with_options(options: dict[str, Any], solver: str) -> Any:
    """A quiet ``highspy.Highs`` with ``options`` set, each one refused (InputError naming
    it) where HiGHS's own ``setOptionValue`` refuses it: the one place options reach HiGHS."""
    hs = _highspy()
    h = hs.Highs()
    h.setOptionValue("output_flag", False)
    for key, value in options.items():
        if isinstance(value, np.generic):
            value = value.item()
        try:
            st = h.setOptionValue(key, value)
        except Exception:  # a value of a type the binding cannot pass at all
            st = hs.HighsStatus.kError
        if st == hs.HighsStatus.kError:
            raise InputError(key, value, f"Not a valid HiGHS option or value for solver "
                             f"{solver!r}; see https://ergo-code.github.io/HiGHS/stable/"
                             "options/definitions/", problem="rejected by HiGHS")
    return h


def build_lp(mdp: RestrictedMDP, gamma: float, form: str) -> Any:
    """The paper's LP in one form as a :class:`highspy.HighsLp` (column-wise matrix)."""
    hs = _highspy()
    P1, G1, m1 = mdp.P1, mdp.G1, mdp.m1
    M, n = mdp.M, mdp.n
    eye = sp.identity(n, format="csr")
    inf = hs.kHighsInf
    lp = hs.HighsLp()
    if form == "primal":
        A = sp.hstack([(eye - gamma * Pa).T for Pa in P1], format="csc")  # n x Mn
        lp.num_col_, lp.num_row_ = M * n, n
        lp.col_cost_ = np.ascontiguousarray(G1, dtype=float).ravel()
        lp.col_lower_ = np.zeros(M * n)
        lp.col_upper_ = np.full(M * n, inf)
        lp.row_lower_ = np.asarray(m1, dtype=float)
        lp.row_upper_ = np.asarray(m1, dtype=float)
    else:
        A = sp.vstack([eye - gamma * Pa for Pa in P1], format="csc")  # Mn x n
        lp.num_col_, lp.num_row_ = n, M * n
        lp.col_cost_ = -np.asarray(m1, dtype=float)
        lp.col_lower_ = np.full(n, -inf)
        lp.col_upper_ = np.full(n, inf)
        lp.row_lower_ = np.full(M * n, -inf)
        lp.row_upper_ = np.ascontiguousarray(G1, dtype=float).ravel()
    A.sort_indices()
    lp.a_matrix_.format_ = hs.MatrixFormat.kColwise
    lp.a_matrix_.num_col_ = lp.num_col_
    lp.a_matrix_.num_row_ = lp.num_row_
    lp.a_matrix_.start_ = A.indptr.astype(np.int32)
    lp.a_matrix_.index_ = A.indices.astype(np.int32)
    lp.a_matrix_.value_ = A.data.astype(float)
    return lp


def basis_from_policy(u: np.ndarray, M: int, form: str) -> Any:
    """A simplex starting basis from a restricted policy ``u`` (see the module docstring)."""
    hs = _highspy()
    S = hs.HighsBasisStatus
    n = u.size
    codes = np.array([S.kLower, S.kBasic, S.kUpper], dtype=object)
    chosen = np.asarray(u, dtype=np.int64) * n + np.arange(n)
    basis = hs.HighsBasis()
    if form == "primal":
        col = np.zeros(M * n, dtype=np.int64)  # kLower
        col[chosen] = 1  # kBasic
        basis.col_status = codes[col].tolist()
        basis.row_status = codes[np.zeros(n, dtype=np.int64)].tolist()
    else:
        basis.col_status = codes[np.ones(n, dtype=np.int64)].tolist()
        row = np.ones(M * n, dtype=np.int64)
        row[chosen] = 2  # active: nonbasic at the upper bound G
        basis.row_status = codes[row].tolist()
    basis.valid = True
    return basis


def _highs_limit(name: str) -> Verdict:
    return limit(name, f"HiGHS stopped at a limit ({name})")


def _highs_error(name: str) -> Verdict:
    return same(name, Status.ERROR, f"HiGHS ended with model status {name}")


#: HiGHS's model statuses (``highspy.HighsModelStatus`` names) -> the shared set, per LP form.
#: Used by the highspy backends and by cvxpy's HiGHS (``solver="highs"``), whose raw result
#: carries the same name.
HIGHS_STATUS: dict[str, Verdict] = {
    "kOptimal": same("kOptimal", Status.OPTIMAL),
    "kInfeasible": infeasible(
        "kInfeasible",
        dual="HiGHS reported the value (dual) LP infeasible, but V = 0 is feasible for G >= 0"),
    "kUnbounded": unbounded(
        "kUnbounded",
        primal="HiGHS reported the measure (primal) LP unbounded, but its objective is "
               "nonnegative"),
    "kUnboundedOrInfeasible": infeasible_or_unbounded(
        "kUnboundedOrInfeasible",
        primal="HiGHS said 'unbounded or infeasible'; the measure LP cannot be unbounded "
               "(G >= 0, theta >= 0), so it is infeasible",
        dual="HiGHS said 'unbounded or infeasible'; the value LP cannot be infeasible "
             "(V = 0 is feasible), so it is unbounded"),
    **{name: _highs_limit(name) for name in ("kTimeLimit", "kIterationLimit", "kObjectiveBound",
                                             "kObjectiveTarget", "kSolutionLimit")},
    **{name: _highs_error(name) for name in (
        "kNotset", "kLoadError", "kModelError", "kPresolveError", "kSolveError",
        "kPostsolveError", "kModelEmpty", "kUnknown", "kInterrupt", "kMemoryLimit",
        "kHighsInterrupt")},
}


def map_status(native: str, form: str) -> tuple[Status, str]:
    """A HiGHS model status name (e.g. ``"kOptimal"``) -> ``(shared status, reason)``, read
    from :data:`HIGHS_STATUS`."""
    return lookup(HIGHS_STATUS, native, form, f"HiGHS ended with model status {native}")


class _HighspyBackend(Backend):
    """Shared code of the three direct HiGHS backends."""

    forms = FORMS
    requires = ("highspy",)
    install_hint = "pip install highspy (a core dependency: pip install lmcontrol)"
    #: HiGHS's ``solver`` option
    highs_solver = "simplex"

    def version(self) -> str:
        hs = _highspy()
        py = distribution_version("highspy") or "unknown"
        return (f"HiGHS {hs.HIGHS_VERSION_MAJOR}.{hs.HIGHS_VERSION_MINOR}."
                f"{hs.HIGHS_VERSION_PATCH} (highspy {py})")

    # ---------------------------------------------------------------------- options
    def _options(self, mdp: RestrictedMDP, options: dict[str, Any]) -> tuple[dict, dict, Any]:
        """Split lmcontrol's options from HiGHS's; returns (recorded, highs, policy)."""
        opts = dict(options)
        recorded: dict[str, Any] = {"solver": self.highs_solver}
        highs: dict[str, Any] = {"solver": self.highs_solver}
        pres = opts.pop("presolve", "on")
        if not isinstance(pres, str | bool) or pres not in _PRESOLVE:
            raise InputError("presolve", pres, "Use presolve='on', 'off' or 'choose'.")
        recorded["presolve"] = highs["presolve"] = _PRESOLVE[pres]
        policy = None
        if self.highs_solver == "simplex":
            strat = opts.pop("simplex_strategy", "dual")
            if isinstance(strat, str):
                if strat not in _STRATEGIES:
                    raise InputError("simplex_strategy", strat,
                                     "Use 'dual', 'primal', 'auto' or a HiGHS integer.")
                highs["simplex_strategy"] = _STRATEGIES[strat]
            elif isinstance(strat, int | np.integer) and not isinstance(strat, bool):
                highs["simplex_strategy"] = int(strat)
            else:
                raise InputError("simplex_strategy", strat,
                                 "Use 'dual', 'primal', 'auto' or a HiGHS integer.")
            recorded["simplex_strategy"] = strat
            given = opts.pop("basis_from_policy", None)
            if given is not None:
                if not (isinstance(given, np.ndarray) and given.shape == (mdp.n,)):
                    raise InputError("basis_from_policy", given, "Give a policy array "
                                     "(validated against the model by lmc.solve).")
                policy = np.asarray(given, dtype=np.int64)
                recorded["basis_from_policy"] = True
                recorded["presolve"] = highs["presolve"] = "off"
        else:
            if "simplex_strategy" in opts or "basis_from_policy" in opts:
                key = "simplex_strategy" if "simplex_strategy" in opts else "basis_from_policy"
                raise InputError(key, opts[key], f"{key!r} applies to the simplex backend "
                                 "solver='highspy' only.")
        if self.highs_solver == "ipm":
            cross = opts.pop("crossover", "on")
            if isinstance(cross, bool):
                cross = "on" if cross else "off"
            if not isinstance(cross, str) or cross not in ("on", "off", "choose"):
                raise InputError("crossover", cross, "Use crossover='on' or 'off'.")
            recorded["crossover"] = highs["run_crossover"] = cross
        if "solver" in opts:
            raise InputError("solver", opts["solver"], "Pick the HiGHS method by backend: "
                             "'highspy' (simplex), 'highspy-ipm' or 'highspy-pdlp'.")
        for key, value in opts.items():
            recorded[key] = value
            highs[key] = value
        check_highs_options(opts, self.name)  # before any work, as every backend does
        return recorded, highs, policy

    # -------------------------------------------------------------------------- run
    def run(self, mdp: RestrictedMDP, gamma: float, form: str, options: dict[str, Any],
            time_limit: float | None) -> BackendResult:
        recorded, highs_opts, policy = self._options(mdp, options)
        t0 = time.perf_counter()
        try:
            h = _configured(build_lp(mdp, gamma, form), highs_opts, time_limit,
                            None if policy is None else basis_from_policy(policy, mdp.M, form))
            compile_time = time.perf_counter() - t0
            t1 = time.perf_counter()
            run_status = h.run()
            solve_time = time.perf_counter() - t1
            out = _read(h, form)
        except (InputError, SolverError):
            raise
        except Exception as e:  # any highspy failure
            raise SolverError(f"highspy failed: {type(e).__name__}: {e}") from e
        status, message = map_status(out.native, form)
        if run_status == _highspy().HighsStatus.kError and status is Status.ERROR:
            message += " (Highs.run() returned kError)"
        V, theta = _values(out, form, mdp.M, mdp.n)
        if status is Status.OPTIMAL and (V is None or theta is None):
            status = Status.ERROR
            message = "HiGHS reported optimal without a valid primal-dual solution"
        key = {"simplex": "simplex_iterations", "ipm": "ipm_iterations"}.get(
            self.highs_solver, "pdlp_iterations")
        return BackendResult(status, native_status=out.native, V=V, theta=theta,
                             iterations=out.counts[key], compile_time=compile_time,
                             solve_time=solve_time, message=message,
                             options={**recorded, "form": form}, farkas_candidate=out.ray,
                             info={**out.counts, "highs_run_time": out.run_time})


def _configured(lp: Any, highs_opts: dict[str, Any], time_limit: float | None,
                basis: Any) -> Any:
    """A ``highspy.Highs`` holding ``lp``, with the options, time limit and starting basis."""
    hs = _highspy()
    h = _with_options(highs_opts, "highspy")
    if time_limit is not None:
        h.setOptionValue("time_limit", float(time_limit))
    if h.passModel(lp) == hs.HighsStatus.kError:
        raise SolverError("HiGHS rejected the LP (passModel returned kError)")
    if basis is not None and h.setBasis(basis) == hs.HighsStatus.kError:
        raise SolverError("HiGHS rejected the starting basis built from the policy")
    if "threads" in highs_opts:
        # HiGHS's thread pool is global: a new thread count needs a fresh scheduler
        hs.Highs.resetGlobalScheduler(True)
    return h


@dataclass(frozen=True)
class _Readout:
    """What a finished ``Highs`` run reports: model status name, iteration counts, the primal
    columns and row duals (None where HiGHS marks them invalid) and the Farkas candidate."""

    native: str
    counts: dict[str, int]
    col: np.ndarray | None
    row_dual: np.ndarray | None
    run_time: float
    ray: np.ndarray | None


def _read(h: Any, form: str) -> _Readout:
    status_obj = h.getModelStatus()
    native = status_obj.name if hasattr(status_obj, "name") else str(status_obj)
    native = native.split(".")[-1]
    info = h.getInfo()
    sol = h.getSolution()
    counts = {"simplex_iterations": int(info.simplex_iteration_count),
              "ipm_iterations": int(info.ipm_iteration_count),
              "crossover_iterations": int(info.crossover_iteration_count),
              "pdlp_iterations": int(info.pdlp_iteration_count)}
    col = np.asarray(sol.col_value, dtype=float) if bool(sol.value_valid) else None
    row_dual = np.asarray(sol.row_dual, dtype=float) if bool(sol.dual_valid) else None
    claim = map_status(native, form)[0]
    ray = _ray(h, form) if claim.is_infeasibility_claim else None
    return _Readout(native, counts, col, row_dual, float(h.getRunTime()), ray)


def _values(out: _Readout, form: str, M: int, n: int) -> tuple[np.ndarray | None,
                                                                np.ndarray | None]:
    """``(V, theta)`` from HiGHS's columns and row duals (signs: see the module docstring)."""
    if out.col is None or out.row_dual is None:
        return None, None
    if form == "primal":
        return out.row_dual, out.col.reshape(M, n)  # V = +row_dual
    return out.col, -out.row_dual.reshape(M, n)  # <= rows of a min problem: row_dual <= 0


class HighspySimplex(_HighspyBackend):
    """HiGHS simplex through highspy (dual simplex by default; warm start from a policy)."""

    name = "highspy"
    highs_solver = "simplex"
    policy_options = ("basis_from_policy",)
    description = ("HiGHS simplex directly through highspy (dual by default; "
                   "basis_from_policy= warm start)")


class HighspyIPM(_HighspyBackend):
    """HiGHS interior point with crossover through highspy."""

    name = "highspy-ipm"
    highs_solver = "ipm"
    description = "HiGHS interior point with crossover directly through highspy"


class HighspyPDLP(_HighspyBackend):
    """HiGHS's PDLP (first-order primal-dual) through highspy."""

    name = "highspy-pdlp"
    highs_solver = "pdlp"
    description = "HiGHS PDLP (first-order, restarted primal-dual) directly through highspy"



def _ray(h: Any, form: str) -> np.ndarray | None:
    """HiGHS's certificate direction as a candidate w (sign chosen so that m' w could be > 0).

    Primal form: the dual ray y of the equality rows satisfies ``A' y <= 0`` up to sign, i.e.
    ``(I - gamma P^1_a) y <= 0``. Dual form: the primal ray d of V satisfies ``(I - gamma
    P^1_a) d <= 0`` with ``-m' d < 0``. HiGHS's sign is not relied on: the sign that makes the
    larger entries positive is offered, and lmcontrol's Farkas check decides.
    """
    try:
        if form == "primal":
            _, has, vec = h.getDualRay()
        else:
            _, has, vec = h.getPrimalRay()
    except Exception:  # pragma: no cover - older highspy without rays
        return None
    if not has:
        return None
    w = np.asarray(vec, dtype=float).ravel()
    if not np.all(np.isfinite(w)) or not np.any(w):
        return None
    # the valid sign makes the larger entries positive (w is >= 0 on the infeasible set)
    return w if w.max() >= -w.min() else -w
