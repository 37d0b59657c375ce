"""The solution file format: a :class:`~lmcontrol.Solution` that travels without its model.

``res.save("sol.lmc")`` writes, and ``lmc.Solution.load("sol.lmc")`` reads, a zip of ``.npy``
arrays (:func:`lmcontrol.io.container.write_npz`) with a content checksum, like a model file
(:mod:`lmcontrol.io.model_file`):

=====================  ========================================================================
``format``             the bytes ``lmcontrol.Solution``
``version``            format version (1)
``meta``               JSON: status, objective, gamma, solver, form, times,
                       iterations, version, options, message, native_status, claimed_status,
                       info, log, model_digest, the certificate's checks and the Farkas
                       certificate's scalars
``V``, ``theta``,      the solution's arrays, each present when the solution has it
``policy``, ``mu``
``target``,            the model's target boxes and ``(M, d)`` control values
``controls``
``grid_*``             the model's grid: ``lower``, ``upper``, ``shape``, ``periodic`` and
                       ``labels`` (JSON: coordinate names and units)
``certificate_*``      the certificate's restricted ``policy`` and ``mu``, and its verified
                       bound's enclosure ``bound_lower``, ``bound_upper`` of V*, when present
``farkas_w``           the Farkas vector, when there is one
``checksum``           SHA-256 (hex) over every other entry's key, dtype, shape and bytes
=====================  ========================================================================

The bytes are a pure function of the solution (sorted entries, fixed zip timestamps, JSON keys
in the solution's own order, which loading keeps), so saving the same solution twice, or saving
a loaded solution again, gives the same file. ``options`` and ``info`` are stored as JSON:
numbers, strings, lists and dicts come back as such (arrays as lists), anything else as its
``repr``.

:func:`load_solution` trusts nothing: the container is checked entry by entry before it is read,
then the checksum, the format version, every key of ``meta`` and its type, every array's shape,
dtype and range (policy indices within the controls, target boxes within the grid, one box
count everywhere), and the grid through :class:`~lmcontrol.BoxGrid`'s own validation. Every
failure raises :class:`~lmcontrol.errors.SolutionFileError`. The checksum is unkeyed: it detects
corruption, not tampering; a tampered file with a recomputed checksum is still fully validated.

The stored status is never taken as it is. Without a model, the stored numbers must agree with
each other (:func:`_rederive`: V and theta finite, the policy the certificate's, mu the
certificate's, lengths, gamma and objective those of the certificate, target and controls
recorded) and a claimed optimum's status is decided by the stored checks
(:meth:`~lmcontrol.mdp.Certificate.passes`), not by the stored ``ok``; what the file cannot
show without the model's data (a V that is not the LP's optimum, a Farkas vector that does not
verify) needs ``Solution.load(path, model=model)``, which refuses another model's solution and
certifies the stored V, theta and policy again (:func:`lmcontrol.mdp.certify`,
:func:`lmcontrol.mdp.check_farkas`). :attr:`~lmcontrol.Solution.load_check` says which was done.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError, SolutionFileError
from ..mdp import (
    STRICT,
    Certificate,
    FarkasCertificate,
    Tolerances,
    certify,
    check_farkas,
    restrict,
)
from ..model.grid import BoxGrid
from ..model.transfer import TransferModel
from ..solution import Solution, certificate_status, check_same_model
from ..status import Status
from ..validation import check_bool
from .container import array_text, content_digest, read_npz, text_array, to_jsonable, write_npz

__all__ = ["save_solution", "load_solution", "solution_arrays", "FORMAT", "FORMAT_VERSION"]

FORMAT = "lmcontrol.Solution"
FORMAT_VERSION = 1

_ARRAYS = ("V", "theta", "policy", "mu")
_META_KEYS = {
    "status", "objective", "gamma", "solver", "form", "times", "iterations", "version",
    "options", "message", "native_status", "claimed_status", "info", "log", "model_digest",
    "certificate", "farkas",
}


def _json(obj: Any) -> str:
    # keys in the solution's own order (times: compile, solve, ...), which a load keeps
    return json.dumps(to_jsonable(obj), separators=(",", ":"), allow_nan=True)


def solution_arrays(solution: Solution) -> dict[str, np.ndarray]:
    """The named arrays that represent ``solution`` on disk (checksum excluded)."""
    if not isinstance(solution, Solution):
        raise InputError("solution", type(solution).__name__, "Pass an lmcontrol.Solution.")
    if solution.target is None or solution.controls is None:
        raise InputError("solution", "a Solution without target or controls",
                         "A solution file records its model's target boxes and controls, so "
                         "that a load can check it against its model: build the Solution with "
                         "target= and controls= (lmc.solve does).",
                         problem="nothing to bind the file to its model")
    cert = solution.certificate
    farkas = solution.farkas
    meta = {
        "status": str(solution.status), "objective": float(solution.objective),
        "gamma": float(solution.gamma), "solver": solution.solver, "form": solution.form,
        "times": {str(k): float(v) for k, v in solution.times.items()},
        "iterations": None if solution.iterations is None else int(solution.iterations),
        "version": solution.version, "options": solution.options, "message": solution.message,
        "native_status": solution.native_status,
        "claimed_status": None if solution.claimed_status is None
        else str(solution.claimed_status),
        "info": solution.info, "log": solution.log, "model_digest": solution.model_digest,
        "certificate": None if cert is None else cert.to_dict(),
        "farkas": None if farkas is None else _farkas_dict(farkas),
    }
    out: dict[str, np.ndarray] = {
        "format": text_array(FORMAT),
        "version": np.asarray(FORMAT_VERSION, dtype=np.int64),
        "meta": text_array(_json(meta)),
    }
    for key in _ARRAYS:
        value = getattr(solution, key)
        if value is not None:
            out[key] = np.asarray(value, dtype=np.int64 if key == "policy" else float)
    if solution.target is not None:
        out["target"] = np.asarray(solution.target, dtype=np.int64)
    if solution.controls is not None:
        out["controls"] = np.asarray(solution.controls, dtype=float)
    g = solution.grid
    if g is not None:
        out["grid_lower"] = np.asarray(g.lower, dtype=float)
        out["grid_upper"] = np.asarray(g.upper, dtype=float)
        out["grid_shape"] = np.asarray(g.shape, dtype=np.int64)
        out["grid_periodic"] = np.asarray(g.periodic, dtype=bool)
        out["grid_labels"] = text_array(_json({"names": list(g.names),
                                               "units": list(g.units)}))
    if cert is not None:
        if cert.policy is not None:
            out["certificate_policy"] = np.asarray(cert.policy, dtype=np.int64)
        if cert.mu is not None:
            out["certificate_mu"] = np.asarray(cert.mu, dtype=float)
        if cert.bound is not None and cert.bound.V_lower is not None:
            out["certificate_bound_lower"] = np.asarray(cert.bound.V_lower, dtype=float)
            out["certificate_bound_upper"] = np.asarray(cert.bound.V_upper, dtype=float)
    if farkas is not None:
        out["farkas_w"] = np.asarray(farkas.w, dtype=float)
    return out


def save_solution(solution: Solution, path: str | os.PathLike[str]) -> Path:
    """Write ``solution`` to ``path`` atomically (see the module docstring for the format)."""
    arrays = solution_arrays(solution)
    arrays["checksum"] = text_array(content_digest(arrays))
    return write_npz(path, arrays)


def load_solution(path: str | os.PathLike[str], model: TransferModel | None = None, *,
                  tolerances: Tolerances = STRICT, bound: bool = True) -> Solution:
    """Read a solution written by :func:`save_solution`; refuse anything that is not one.

    The status stored in the file is never taken as it is:

    * with ``model``, a solution of another model is refused (:func:`~lmcontrol.solution.
      check_same_model`), the stored V, theta and policy are certified again on the model's
      data (:func:`lmcontrol.mdp.certify` at ``tolerances``, with the verified bound when
      ``bound``) and a Farkas vector is verified again (:func:`lmcontrol.mdp.check_farkas`);
      the status is the one :func:`lmcontrol.solve` gives that certificate
      (:func:`~lmcontrol.solution.certificate_status`);
    * without it, the stored numbers must be consistent (see :func:`_rederive`) and the status
      of a claimed optimum is decided by the stored certificate's checks at ``tolerances``
      (:meth:`~lmcontrol.mdp.Certificate.passes`), never by its stored ``ok``;
      :attr:`~lmcontrol.Solution.load_check` says ``"stored numbers"``.

    Parameters
    ----------
    path
        The file.
    model
        The :class:`~lmcontrol.TransferModel` the solution was computed on, or None.
    tolerances
        The tolerances the status is decided at (default :data:`lmcontrol.mdp.STRICT`).
    bound
        With ``model``: prove the verified bound again (``"optimal"`` then needs it, as with
        ``lmc.solve(bound=True)``).

    Raises
    ------
    SolutionFileError
        For a missing, truncated, corrupted, crafted, inconsistent or unknown-version file,
        whatever went wrong inside (zip, zlib, JSON or array decoding, or content that is not a
        solution).
    InputError
        For a ``model`` the solution was not computed on, or bad ``tolerances``/``bound``.
    """
    if model is not None and not isinstance(model, TransferModel):
        raise InputError("model", type(model).__name__, "Pass the lmcontrol.TransferModel the "
                         "solution was computed on, or None.")
    if not isinstance(tolerances, Tolerances):
        raise InputError("tolerances", tolerances, "Pass an lmcontrol.mdp.Tolerances "
                         "(e.g. lmcontrol.mdp.STRICT).")
    bound = check_bool("bound", bound)
    path = Path(path)
    name = repr(str(path))
    arrays = read_npz(path, SolutionFileError, "lmcontrol solution")
    try:
        is_ours = "format" in arrays and array_text(arrays["format"]) == FORMAT
    except (UnicodeDecodeError, ValueError, TypeError):
        is_ours = False
    if not is_ours or "checksum" not in arrays:
        raise SolutionFileError(f"{name} is not an lmcontrol solution file")
    try:
        checksum = array_text(arrays.pop("checksum"))
    except (UnicodeDecodeError, ValueError, TypeError):
        checksum = ""
    if content_digest(arrays) != checksum:
        raise SolutionFileError(f"{name} is corrupted: its checksum does not match")
    version = arrays.get("version")
    if (version is None or version.shape != () or not np.issubdtype(version.dtype, np.integer)
            or not 1 <= int(version) <= FORMAT_VERSION):
        raise SolutionFileError(f"{name} has format version {version!r}; this lmcontrol reads "
                                f"version {FORMAT_VERSION} solutions: upgrade lmcontrol")
    try:
        stored = _from_arrays(arrays)
        solution = _rederive(stored, tolerances)
    except Exception as e:  # InputError from validation, KeyError, JSON, ...
        raise SolutionFileError(f"{name} does not hold a valid solution: "
                                f"{type(e).__name__}: {e}") from e
    if model is None:
        return solution
    check_same_model(model, solution, "model")
    return _recertify(stored, solution, model, tolerances, bound)


# ====================================================================== the status
def _message(stored: Solution, status: Status, why: str, how: str) -> str:
    """The stored message while the status stands; otherwise why it changed."""
    if status is stored.status:
        return stored.message
    text = why or status.meaning
    return f"{text} ({how}; the file said {str(stored.status)!r})"


def _solution_arrays(sol: Solution) -> tuple[np.ndarray, ...]:
    """``(V, theta, policy, mu)`` of a solution with a certificate, ``()`` of one without;
    any other combination is refused (lmc.solve stores all four exactly with a certificate)."""
    got = (sol.V, sol.theta, sol.policy, sol.mu)
    have = sol.certificate is not None
    if any((a is not None) != have for a in got):
        raise _bad("V/theta/policy/mu", [a is not None for a in got],
                   "all four arrays with a certificate, none without one")
    return tuple(a for a in got if a is not None)


def _rederive(sol: Solution, tolerances: Tolerances) -> Solution:
    """Check the stored numbers against each other and re-derive the status from them.

    Refused (the numbers of a genuine file always agree): no target or controls recorded;
    non-finite V or theta; V, theta, policy and mu not all present exactly when a certificate
    is; a certificate policy of the wrong length or outside ``0..M-1``; a certificate mu or
    enclosure of the wrong length; a solution policy other than the certificate's on the
    non-target boxes or other than -1 on the target boxes; mu other than the certificate's mu;
    V or theta nonzero on the target; a certificate of another gamma, or of another objective
    ``m'V``; a Lyapunov measure called nonnegative that is not finite; a claimed optimum
    without a certificate; a claimed infeasibility without a verified, finite, nonzero Farkas
    vector on the non-target boxes.

    Re-derived: the certificate's ``ok`` and ``failures`` by :meth:`Certificate.passes` at
    ``tolerances``; a claimed optimum's status by
    :func:`~lmcontrol.solution.certificate_status`. Other statuses (error, time limit and the
    unproved claims) promise nothing and are kept.
    """
    missing = [k for k in ("target", "controls") if getattr(sol, k) is None]
    if missing:
        raise _bad(" and ".join(missing), None,
                   "the model's target boxes and controls, which every solution file records "
                   "(lmc.solve writes them); this file was edited: save the solution again from "
                   "lmc.solve")
    M = int(np.asarray(sol.controls).shape[0])
    target = np.asarray(sol.target)
    for key in ("V", "theta"):
        a = getattr(sol, key)
        if a is not None and not np.all(np.isfinite(a)):
            raise _bad(key, "non-finite values", "finite values (lmc.solve stores V and theta "
                       "only when they are finite)")
    cert = sol.certificate
    status = sol.status
    arrays = _solution_arrays(sol)
    if cert is not None:
        V, theta, policy, mu = arrays
        N = V.size
        nontarget = np.setdiff1d(np.arange(N), target)
        n = nontarget.size
        cp, cm = cert.policy, cert.mu
        if cp is None or cp.shape != (n,) or (n and (cp.min() < 0 or cp.max() >= M)):
            raise _bad("certificate_policy", cp, f"{n} control indices in 0..{M - 1}, one per "
                       "non-target box")
        if cm is None or cm.shape != (n,):
            raise _bad("certificate_mu", cm, f"a vector of {n} values, one per non-target box")
        b = cert.bound
        lo, hi = (None, None) if b is None else (b.V_lower, b.V_upper)
        if (lo is not None and lo.shape != (n,)) or (hi is not None and hi.shape != (n,)):
            raise _bad("certificate_bound_lower/upper", None if lo is None else lo.shape,
                       f"({n},) enclosures, one value per non-target box")
        if not (np.array_equal(policy[nontarget], cp) and np.all(policy[target] == -1)):
            raise _bad("policy", policy, "the certificate's policy on the non-target boxes "
                       "and -1 on the target boxes")
        if not (np.array_equal(mu[nontarget], cm, equal_nan=True) and np.all(mu[target] == 0)):
            raise _bad("mu", mu, "the certificate's Lyapunov measure on the non-target "
                       "boxes and 0 on the target boxes")
        if np.any(V[target] != 0) or np.any(theta[:, target] != 0):
            raise _bad("V/theta", "nonzero values on target boxes", "0 on every target box")
        if cert.gamma != sol.gamma:
            raise _bad("certificate.gamma", cert.gamma, f"the solution's gamma {sol.gamma!r}")
        d = cert.dual_objective
        if not (sol.objective == d or (np.isfinite(d) and np.isclose(sol.objective, d,
                                                                     rtol=1e-12, atol=0.0))):
            raise _bad("objective", sol.objective, f"the certificate's m'V = {d!r}")
        if cert.mu_nonnegative and not np.all(np.isfinite(cm)):
            raise _bad("certificate.mu_nonnegative", True, "False for a Lyapunov measure that "
                       "is not finite")
        ok, failures = cert.passes(tolerances)  # never the stored ok
        cert = replace(cert, tolerances=tolerances, ok=ok, failures=failures)
    if status.has_solution:
        if cert is None:
            raise _bad("status", str(status), "a certificate behind a claimed optimum")
        status, why = certificate_status(cert)
        message = _message(sol, status, why, "re-derived from the stored numbers on load")
    else:
        message = sol.message
    if status in (Status.INFEASIBLE, Status.UNBOUNDED):
        f = sol.farkas
        n_boxes = sol.n_boxes
        if (f is None or not f.verified or not np.all(np.isfinite(f.w)) or not np.any(f.w != 0)
                or (n_boxes is not None and f.w.shape != (n_boxes - target.size,))):
            raise _bad("status", str(status), "a verified Farkas certificate: a finite nonzero "
                       "vector on the non-target boxes")
    return replace(sol, status=status, certificate=cert, message=message,
                   load_check="stored numbers")


def _recertify(stored: Solution, sol: Solution, model: TransferModel, tolerances: Tolerances,
               bound: bool) -> Solution:
    """``sol`` (:func:`_rederive` of the file's ``stored`` solution, already checked to be
    ``model``'s) certified again on the model's data; ``stored.status`` is what the file
    claims, and the new certificate decides it as :func:`lmcontrol.solve` would."""
    mdp = restrict(model)
    keep = model.nontarget
    status, message = stored.status, stored.message
    cert, mu, objective = sol.certificate, sol.mu, sol.objective
    how = "re-certified against the model on load"
    if cert is not None:
        V, theta, policy, _ = _solution_arrays(sol)
        cert = certify(mdp, sol.gamma, V[keep], theta[:, keep], tolerances,
                       policy=policy[keep], bound=bound)
        mu = model.expand(cert.mu)
        objective = cert.dual_objective
        if stored.status.has_solution:
            status, why = certificate_status(cert)
            message = _message(stored, status, why, how)
    farkas = sol.farkas
    if farkas is not None:
        farkas = check_farkas(mdp, sol.gamma, farkas.w, farkas.source)
        if stored.status in (Status.INFEASIBLE, Status.UNBOUNDED) and not farkas.verified:
            status = (Status.INFEASIBLE_INACCURATE if stored.status is Status.INFEASIBLE
                      else Status.UNBOUNDED_INACCURATE)
            message = _message(stored, status, "the stored Farkas vector does not verify on this "
                               f"model ({farkas.message})", how)
    return replace(sol, status=status, certificate=cert, mu=mu, objective=objective,
                   message=message, farkas=farkas, load_check="model")


# ====================================================================== validation
def _bad(key: str, value: Any, expected: str) -> InputError:
    return InputError(key, value, f"expected {expected}")


def _str(d: dict[str, Any], key: str) -> str:
    v = d[key]
    if not isinstance(v, str):
        raise _bad(key, v, "a string")
    return v


def _number(v: Any, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise _bad(key, v, "a number")
    return float(v)


def _optional_int(v: Any, key: str) -> int | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int):
        raise _bad(key, v, "an integer or null")
    return v


def _dict(v: Any, key: str) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise _bad(key, type(v).__name__, "a JSON object")
    return v


def _array(d: dict[str, np.ndarray], key: str, shape: tuple[int | None, ...], kind: str,
           finite: bool = False) -> np.ndarray:
    """``d[key]``, checked: of the dtype ``kind`` and of ``shape`` (None, a size no other
    array gave, matches nothing)."""
    a = d[key]
    ok = {"f": np.issubdtype(a.dtype, np.floating), "i": np.issubdtype(a.dtype, np.integer),
          "b": a.dtype == bool}[kind]
    if not ok or a.shape != shape:
        raise _bad(key, f"{a.dtype} array of shape {a.shape}",
                   f"a {dict(f='float', i='integer', b='boolean')[kind]} array of shape {shape}")
    if finite and not np.all(np.isfinite(a)):
        raise _bad(key, "non-finite values", "finite values")
    return a


def _certificate(c: dict[str, Any], policy: np.ndarray | None, mu: np.ndarray | None,
                 enclosure: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
                 ) -> Certificate:
    """The stored certificate, read by :meth:`Certificate.from_dict` (the one reader of
    :meth:`Certificate.to_dict`; it decides ``ok`` again from the numbers).

    A solution's certificate checks a solver's answer (:func:`lmcontrol.mdp.certify`), where
    every check applies: a file that declares checks not applicable (as only
    :func:`~lmcontrol.certify_policy`'s certificates do) would hide them, and is refused."""
    c = _dict(c, "certificate")
    if c.get("not_applicable"):
        raise _bad("certificate.not_applicable", c["not_applicable"],
                   "an empty list (every check applies to a solution)")
    return Certificate.from_dict(c, policy, mu, *enclosure)


def _farkas_dict(farkas: FarkasCertificate) -> dict[str, Any]:
    """The Farkas certificate's scalars as ``meta["farkas"]`` stores them (the vector ``w`` is
    the entry ``farkas_w``); read back by :func:`_farkas`."""
    return {k: v for k, v in asdict(farkas).items() if k != "w"}


def _farkas(f: dict[str, Any], w: np.ndarray) -> FarkasCertificate:
    """The Farkas certificate of :func:`_farkas_dict`'s scalars and the vector ``w``, every key
    and type checked."""
    f = _dict(f, "farkas")
    names = {x.name for x in fields(FarkasCertificate)} - {"w"}
    if set(f) != names:
        raise _bad("farkas", sorted(f), f"exactly the keys {sorted(names)}")
    if not isinstance(f["verified"], bool) or not isinstance(f["nonnegative"], bool):
        raise _bad("farkas.verified", (f["verified"], f["nonnegative"]), "booleans")
    return FarkasCertificate(w, _number(f["gamma"], "farkas.gamma"), f["verified"],
                             f["nonnegative"], _number(f["violation"], "farkas.violation"),
                             _number(f["rho_lower"], "farkas.rho_lower"),
                             _str(f, "source"), _str(f, "message"))


def _from_arrays(d: dict[str, np.ndarray]) -> Solution:
    known = {"format", "version", "meta", *_ARRAYS, "target", "controls", "grid_lower",
             "grid_upper", "grid_shape", "grid_periodic", "grid_labels", "certificate_policy",
             "certificate_mu", "certificate_bound_lower", "certificate_bound_upper", "farkas_w"}
    unknown = sorted(set(d) - known)
    if unknown:
        raise _bad("entries", unknown, "only the entries of a solution file")
    meta = _dict(json.loads(array_text(d["meta"])), "meta")
    if set(meta) != _META_KEYS:
        raise _bad("meta", sorted(set(meta) ^ _META_KEYS), f"the keys {sorted(_META_KEYS)}")
    status_words = {s.value for s in Status}
    status = _str(meta, "status")
    claimed = meta["claimed_status"]
    if status not in status_words or not (claimed is None or claimed in status_words):
        raise _bad("status", (status, claimed), f"one of {sorted(status_words)}")
    form = _str(meta, "form")
    if form not in ("primal", "dual"):
        raise _bad("form", form, "'primal' or 'dual'")
    gamma = _number(meta["gamma"], "gamma")
    if not (math.isfinite(gamma) and gamma > 0):
        raise _bad("gamma", gamma, "a finite positive number")
    times = {str(k): _number(v, f"times.{k}") for k, v in _dict(meta["times"], "times").items()}

    # the grid, then one N and one M for every array
    grid = None
    if "grid_lower" in d:
        shape = d["grid_shape"]
        if shape.ndim != 1 or not np.issubdtype(shape.dtype, np.integer):
            raise _bad("grid_shape", shape, "integer box counts")
        q = shape.size
        labels = _dict(json.loads(array_text(d["grid_labels"])), "grid_labels")
        if set(labels) != {"names", "units"}:
            raise _bad("grid_labels", sorted(labels), "the keys names and units")
        grid = BoxGrid(_array(d, "grid_lower", (q,), "f", True),
                       _array(d, "grid_upper", (q,), "f", True),
                       tuple(int(s) for s in shape), _array(d, "grid_periodic", (q,), "b"),
                       labels["names"], labels["units"])
    sizes = {d[k].shape[-1] for k in ("V", "policy", "mu", "theta") if k in d and d[k].ndim}
    if grid is not None:
        sizes.add(grid.n_boxes)
    if len(sizes) > 1:
        raise _bad("V/theta/policy/mu/grid", sorted(sizes), "one number of boxes N throughout")
    N = sizes.pop() if sizes else None
    M = None
    if "controls" in d:
        c = d["controls"]
        if c.ndim != 2 or c.shape[0] < 1 or c.shape[1] < 1:
            raise _bad("controls", c.shape, "an (M, d) array")
        M = c.shape[0]
        controls = _array(d, "controls", c.shape, "f", True)
    else:
        controls = None
    if "theta" in d:
        if d["theta"].ndim != 2 or (M is not None and d["theta"].shape[0] != M):
            raise _bad("theta", d["theta"].shape, f"an (M, N) array with M = {M}")
        M = d["theta"].shape[0]

    arr: dict[str, np.ndarray | None] = {}
    for key in _ARRAYS:
        if key not in d:
            arr[key] = None
            continue
        want = (M, N) if key == "theta" else (N,)
        arr[key] = _array(d, key, want, "i" if key == "policy" else "f")
    target = None
    if "target" in d:
        target = d["target"]
        if (target.ndim != 1 or not np.issubdtype(target.dtype, np.integer)
                or np.unique(target).size != target.size
                or (N is not None and target.size and not (0 <= target.min()
                                                           and target.max() < N))):
            raise _bad("target", target, "distinct box indices within 0..N-1")
    policy = arr["policy"]
    if policy is not None:
        top = M if M is not None else np.iinfo(np.int64).max
        if policy.size and (policy.min() < -1 or policy.max() >= top):
            raise _bad("policy", (int(policy.min()), int(policy.max())),
                       f"control indices in -1..{top - 1}")
    certificate = None
    if meta["certificate"] is not None:
        cp = d.get("certificate_policy")
        cm = d.get("certificate_mu")
        if cp is not None and (cp.ndim != 1 or not np.issubdtype(cp.dtype, np.integer)):
            raise _bad("certificate_policy", cp, "an integer vector")
        if cm is not None and (cm.ndim != 1 or not np.issubdtype(cm.dtype, np.floating)):
            raise _bad("certificate_mu", cm, "a float vector")
        lo, hi = d.get("certificate_bound_lower"), d.get("certificate_bound_upper")
        for key, a in (("certificate_bound_lower", lo), ("certificate_bound_upper", hi)):
            if a is not None and (a.ndim != 1 or not np.issubdtype(a.dtype, np.floating)
                                  or (cp is not None and a.shape != cp.shape)):
                raise _bad(key, a, "a float vector, one value per non-target box")
        if (lo is None) != (hi is None):
            raise _bad("certificate_bound_lower/upper", None, "both enclosure vectors or none")
        certificate = _certificate(meta["certificate"], cp, cm, (lo, hi))
    farkas = None
    if meta["farkas"] is not None:
        if "farkas_w" not in d or d["farkas_w"].ndim != 1:
            raise _bad("farkas_w", None, "the Farkas vector next to its certificate")
        farkas = _farkas(meta["farkas"], _array(d, "farkas_w", d["farkas_w"].shape, "f"))
    return Solution(
        status=Status(status), objective=_number(meta["objective"], "objective"),
        V=arr["V"], theta=arr["theta"], policy=policy, gamma=gamma,
        solver=_str(meta, "solver"), form=form, times=times,
        iterations=_optional_int(meta["iterations"], "iterations"),
        version=_str(meta, "version"), options=_dict(meta["options"], "options"),
        certificate=certificate, message=_str(meta, "message"),
        native_status=_str(meta, "native_status"), mu=arr["mu"],
        info=_dict(meta["info"], "info"), farkas=farkas,
        claimed_status=None if claimed is None else Status(claimed), log=_str(meta, "log"),
        target=target, controls=controls, grid=grid,
        model_digest=_str(meta, "model_digest"),
    )
