"""``lmc.solve``: run one backend, then check its claim with lmcontrol's own proofs.

The backend's claim (:attr:`BackendResult.status`) is never the final word:

* a claimed optimum is ``"optimal"`` only when :func:`lmcontrol.mdp.certify` passes at strict
  tolerances and (with ``bound=True``, the default) the verified bound of
  :mod:`lmcontrol.mdp.verified` is proved, with a relative gap within the gap tolerance: then
  the certificate states rigorous bounds on ``max |V - V*|`` and on the policy's optimality gap.
  ``"optimal_inaccurate"`` when it passes at loose tolerances (or everything but the rigorous
  proof passes: not proved, or too wide, as a hair below gamma_max), ``"error"`` otherwise;
* a claimed infeasibility (primal form) or unboundedness (dual form) is ``"infeasible"`` /
  ``"unbounded"`` only with a Farkas vector that :func:`lmcontrol.mdp.check_farkas` verifies:
  the backend's own (a ray, or the DP backends' certificate) or, failing that, one lmcontrol
  finds itself by spectral policy iteration. When lmcontrol instead *proves the LP feasible*
  (a policy with ``rho(gamma P^1_u) < 1``, proved with rounding-error bounds by
  :func:`lmcontrol.mdp.verified.prove_transient`), the claim is wrong and the status is
  ``"error"``;
  when it can decide neither, the status is ``"infeasible_inaccurate"`` /
  ``"unbounded_inaccurate"``: the claim is reported, not proved.

The measure LP is infeasible exactly when the value LP is unbounded, so a proof is reported in
the words of the form that was solved.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError, SolverError
from ..mdp.certificate import STRICT, Certificate, Tolerances, certify
from ..mdp.farkas import FarkasCertificate, repair_farkas
from ..mdp.iteration import find_transient_policy
from ..mdp.restricted import RestrictedMDP, restrict
from ..mdp.spectral import Decision
from ..mdp.verified import prove_transient
from ..model.policy import restricted_policy, restricted_values
from ..model.transfer import TransferModel
from ..progress import Heartbeat
from ..solution import Solution, certificate_status
from ..status import Status
from ..validation import check_bool, check_choice, check_gamma, check_time_limit
from .base import FORMS, Backend, BackendResult
from .capture import captured
from .registry import DEFAULT_SOLVER, get_backend

__all__ = ["solve", "DEFAULT_GAMMA"]

#: The default gamma everywhere (``lmc.solve``, ``lmcontrol solve``, ``lmcontrol paper``): the
#: smallest gamma at which the paper's three models attract as many states as they ever do
#: (``notebooks/gamma_study.ipynb``); it is below gamma_max for all three.
DEFAULT_GAMMA = 1.05

#: Seconds lmcontrol spends deciding an unproved infeasibility claim itself (at most).
CLAIM_CHECK_SECONDS = 60.0


def solve(
    model: TransferModel,
    gamma: float = DEFAULT_GAMMA,
    solver: str = DEFAULT_SOLVER,
    form: str = "primal",
    *,
    time_limit: float | None = None,
    tolerances: Tolerances = STRICT,
    verbose: bool = False,
    raise_on_error: bool = False,
    verify_claims: bool = True,
    bound: bool = True,
    **options: Any,
) -> Solution:
    """Solve the paper's LP (primal: Lyapunov measure, dual: value function) with one backend.

    Parameters
    ----------
    model
        The :class:`~lmcontrol.TransferModel`.
    gamma
        The paper's gamma (> 1 allowed); default :data:`DEFAULT_GAMMA`.
    solver
        A name from :func:`lmcontrol.available_solvers`; default ``"pi"`` (certified policy
        iteration, no LP solver needed).
    form
        ``"primal"`` (the measure LP in theta) or ``"dual"`` (the value LP in V).
    time_limit
        Seconds the backend may run; past it the status is ``"time_limit"``.
    tolerances
        Thresholds of the certificate for ``"optimal"``.
    verbose
        Let the solver print to the terminal (by default its output is captured into
        :attr:`Solution.log`).
    raise_on_error
        Raise :class:`~lmcontrol.errors.SolverError` on a backend failure instead of returning
        status ``"error"``.
    verify_claims
        Let lmcontrol decide an infeasibility claim it cannot verify from the backend's own
        vector (spectral policy iteration, at most :data:`CLAIM_CHECK_SECONDS`).
    bound
        Prove rigorous bounds on ``max |V - V*|`` and the policy's optimality gap
        (:attr:`Certificate.bound`); ``"optimal"`` then needs the proof. Two more solves with
        ``I - gamma P_u`` and a few sparse products (``benchmarks/bench_verified.py`` measures
        the cost against the float certificate).
    **options
        Passed to the backend (e.g. ``presolve="off"`` for HiGHS); see each backend's page.

    Returns
    -------
    Solution
        ``status == "optimal"`` only when the certificate passed; see :mod:`lmcontrol.status`.
    """
    req = _request(model, gamma, solver, form, options, time_limit=time_limit,
                   tolerances=tolerances, verbose=verbose, raise_on_error=raise_on_error,
                   verify_claims=verify_claims, bound=bound)
    t0 = time.perf_counter()
    try:
        with _heartbeat(req.backend, req.form, req.verbose), captured(not req.verbose) as cap:
            raw = _run(req.backend, req.mdp, req.gamma, req.form, req.options, req.time_limit)
    except SolverError as e:
        if req.raise_on_error:
            raise
        return _solution(req, status=Status.ERROR, times={"total": time.perf_counter() - t0},
                         options=_recordable(req.options), log=cap.text,
                         message=f"{Status.ERROR.meaning}: {e}",
                         native_status=type(e.__cause__ or e).__name__)
    if not isinstance(raw.status, Status):
        raise SolverError(f"backend {req.backend.name!r} returned an untyped status "
                          f"{raw.status!r}")
    raw.log = (raw.log + cap.text) if raw.log else cap.text
    return _finish(req, raw, t0)


@dataclass(frozen=True)
class _Request:
    """One validated call of :func:`solve`: what to solve, with which backend, how checked."""

    model: TransferModel
    mdp: RestrictedMDP
    gamma: float
    backend: Backend
    form: str
    options: dict[str, Any]
    time_limit: float | None
    tolerances: Tolerances
    verbose: bool
    raise_on_error: bool
    verify_claims: bool
    bound: bool


def _request(model: Any, gamma: Any, solver: Any, form: Any, options: dict[str, Any], *,
             time_limit: Any, tolerances: Any, **switches: Any) -> _Request:
    """Every argument of :func:`solve` checked (InputError naming it), before any work;
    ``switches`` are its four flags (verbose, raise_on_error, verify_claims, bound)."""
    if not isinstance(model, TransferModel):
        raise InputError("model", type(model).__name__, "Pass an lmcontrol.TransferModel.")
    if not isinstance(tolerances, Tolerances):
        raise InputError("tolerances", tolerances, "Pass an lmcontrol.mdp.Tolerances.")
    gamma = check_gamma(gamma)
    form = check_choice("form", form, FORMS)
    flags = {name: check_bool(name, switches[name])
             for name in ("verbose", "raise_on_error", "verify_claims", "bound")}
    time_limit = check_time_limit(time_limit)
    backend = get_backend(solver)
    if form not in backend.forms:
        raise InputError("form", form, f"Solver {backend.name!r} solves forms {backend.forms}.")
    opts = dict(options)
    for key in backend.policy_options:
        if opts.get(key) is not None and not isinstance(opts[key], str):
            opts[key] = restricted_policy(model, opts[key], key)
    for key in backend.value_options:
        if opts.get(key) is not None:
            opts[key] = restricted_values(model, opts[key], key)
    return _Request(model, restrict(model), gamma, backend, form, opts, time_limit, tolerances,
                    **flags)


def _solution(req: _Request, **fields: Any) -> Solution:
    """THE Solution of a request: ``fields`` over what every solution records (the model's
    target, controls, grid and digest; the solver, form and gamma)."""
    base: dict[str, Any] = dict(
        objective=float("nan"), V=None, theta=None, policy=None, gamma=req.gamma,
        solver=req.backend.name, form=req.form, version=_version(req.backend),
        target=np.asarray(req.model.target), controls=np.asarray(req.model.controls),
        grid=req.model.grid, model_digest=req.model.digest)
    base.update(fields)
    return Solution(**base)


@contextlib.contextmanager
def _heartbeat(backend: Backend, form: str, verbose: bool) -> Iterator[None]:
    """An LP backend's elapsed-time bar on the terminal while it solves (silent in logs, pipes
    and for the DP backends, which take well under a second; off with ``verbose``, where the
    backend prints its own log). It writes to a duplicate of the terminal's descriptor, taken
    before :func:`captured` redirects descriptor 2 into the solution's log."""
    if verbose or not backend.normalize:
        yield
        return
    try:
        sys.stderr.flush()
        out = os.fdopen(os.dup(2), "w")
    except (OSError, ValueError, AttributeError):  # no descriptor 2 (embedded use)
        yield
        return
    with out, Heartbeat(f"{backend.name} ({form})", stream=out, lines=False):
        yield


def _run(backend: Backend, mdp: RestrictedMDP, gamma: float, form: str,
         options: dict[str, Any], time_limit: float | None) -> BackendResult:
    """The backend's answer on ``mdp``'s own scale.

    An LP backend (:attr:`Backend.normalize`) solves the normalized chain (max G = max m = 1)
    and its V and theta are scaled back: its tolerances are absolute, so a model
    whose costs are 1e-8 would otherwise be "solved" before it starts, and one whose costs are
    1e8 never. A Farkas vector depends on P alone and is not scaled."""
    if not backend.normalize:
        return backend.run(mdp, gamma, form, options, time_limit)
    scaled, cG, cm = mdp.normalized()
    raw = backend.run(scaled, gamma, form, options, time_limit)
    with np.errstate(over="ignore"):
        if raw.V is not None:
            raw.V = np.asarray(raw.V, dtype=float) * cG
        if raw.theta is not None:
            raw.theta = np.asarray(raw.theta, dtype=float) * cm
    return raw


def _version(backend: Backend) -> str:
    try:
        return backend.version()
    except Exception:  # pragma: no cover
        return "unknown"


def _recordable(options: dict[str, Any]) -> dict[str, Any]:
    return {k: (("policy array" if np.issubdtype(v.dtype, np.integer) else "value array")
                if isinstance(v, np.ndarray) else v) for k, v in options.items()}


def _join(*parts: str) -> str:
    return "; ".join(p for p in parts if p)


def _certify_answer(mdp: RestrictedMDP, gamma: float, raw: BackendResult,
                    tolerances: Tolerances, bound: bool) -> Certificate | None:
    if raw.V is None or raw.theta is None:
        return None
    V = np.asarray(raw.V, dtype=float)
    theta = np.asarray(raw.theta, dtype=float)
    if V.shape != (mdp.n,) or theta.shape != (mdp.M, mdp.n):
        raise SolverError(f"backend returned V {V.shape} and theta {theta.shape}; expected "
                          f"({mdp.n},) and ({mdp.M}, {mdp.n})")
    if not (np.all(np.isfinite(V)) and np.all(np.isfinite(theta))):
        return None
    return certify(mdp, gamma, V, theta, tolerances, policy=raw.policy, bound=bound)


def _check_claim(mdp: RestrictedMDP, gamma: float, form: str, raw: BackendResult,
                 verify: bool, time_limit: float | None
                 ) -> tuple[Status, FarkasCertificate | None, str, str]:
    """Decide an infeasible / unbounded claim: ``(status, certificate, message, how)``."""
    proved = Status.INFEASIBLE if form == "primal" else Status.UNBOUNDED
    unproved = (Status.INFEASIBLE_INACCURATE if form == "primal"
                else Status.UNBOUNDED_INACCURATE)
    what = "the measure LP infeasible" if form == "primal" else "the value LP unbounded"
    if raw.farkas is not None and raw.farkas.verified:
        return proved, raw.farkas, raw.farkas.message, "backend certificate, verified"
    best = raw.farkas
    if raw.farkas_candidate is not None:
        cert = repair_farkas(mdp, gamma, raw.farkas_candidate, "backend ray")
        if cert.verified:
            return proved, cert, "the backend's ray, checked by lmcontrol: " + cert.message, \
                "backend ray, verified"
        best = cert
    if not verify:
        why = best.message if best is not None else "the backend gave no certificate"
        return unproved, best, f"the backend reported {what}; not proved by lmcontrol ({why})", \
            "not checked"
    budget = CLAIM_CHECK_SECONDS if time_limit is None else min(CLAIM_CHECK_SECONDS,
                                                                max(time_limit, 1.0))
    feas = find_transient_policy(mdp, gamma, start="spectral", time_limit=budget)
    if feas.decision is Decision.INFEASIBLE and feas.farkas is not None:
        return proved, feas.farkas, ("lmcontrol proved it itself: " + feas.message), \
            "lmcontrol spectral decision"
    if feas.decision is Decision.FEASIBLE and feas.evaluation is not None:
        proof = prove_transient(mdp, feas.evaluation.policy, gamma)
        if proof.verified:
            return Status.ERROR, best, (
                f"the backend reported {what}, but lmcontrol PROVED the LP feasible at "
                f"gamma={gamma:.17g}: a policy ({feas.method}) has rho(gamma P^1_u) < 1 "
                f"(Collatz-Wielandt bound {feas.evaluation.rho_bound:.12g}, 1 - bound = "
                f"{1 - feas.evaluation.rho_bound:.3g}; {proof.message}); the backend's claim "
                "is wrong"), "lmcontrol proved feasibility"
        return unproved, best, (
            f"the backend reported {what}; lmcontrol could not prove it, and a policy "
            f"({feas.method}) looks transient in floating point (rho bound "
            f"{feas.evaluation.rho_bound:.12g}) but that is not proved ({proof.message})"), \
            "undecided"
    why = best.message if best is not None else "the backend gave no certificate"
    return unproved, best if best is not None else feas.farkas, (
        f"the backend reported {what}; lmcontrol could not prove it ({why}) nor prove the LP "
        f"feasible ({feas.message})"), "undecided"


def _finish(req: _Request, raw: BackendResult, t0: float) -> Solution:
    """The backend's claim checked: a claimed optimum by the certificate, a claimed
    infeasibility by a Farkas vector (or lmcontrol's own decision)."""
    t_cert = time.perf_counter()
    model, mdp, claimed = req.model, req.mdp, raw.status
    status, message = claimed, raw.message
    info = dict(raw.info)
    farkas = raw.farkas
    cert = (_certify_answer(mdp, req.gamma, raw, req.tolerances, req.bound)
            if not claimed.is_infeasibility_claim else None)
    arrays: dict[str, Any] = {}
    if cert is not None:
        V = np.asarray(raw.V, dtype=float)
        arrays = dict(objective=float(mdp.m1 @ V), V=model.expand(V),
                      theta=model.expand(np.asarray(raw.theta, dtype=float)),
                      policy=model.expand(cert.policy, fill=-1), mu=model.expand(cert.mu))
        if claimed.has_solution:
            status, why = certificate_status(cert)
            if status is Status.ERROR:
                why = (f"the backend reported {raw.native_status or claimed}, but its answer "
                       + why.removeprefix("the answer "))
            message = _join(message, why)
    elif claimed.has_solution:
        status = Status.ERROR
        message = _join(message, "the backend reported success but returned no usable (finite) "
                        "V and theta")
    if claimed.is_infeasibility_claim:
        status, farkas, why, how = _check_claim(mdp, req.gamma, req.form, raw,
                                                req.verify_claims, req.time_limit)
        message = _join(message, why)
        info["claim_check"] = how
    if status is not Status.OPTIMAL and not message:
        message = status.meaning
    t_end = time.perf_counter()
    times = {"compile": raw.compile_time, "solve": raw.solve_time,
             "certify": t_end - t_cert, "total": t_end - t0}
    return _solution(req, status=status, times=times, iterations=raw.iterations,
                     options=raw.options, certificate=cert, message=message,
                     native_status=raw.native_status, info=info, farkas=farkas,
                     claimed_status=claimed, log=raw.log, **arrays)
