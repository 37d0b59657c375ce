"""The solution file format: a :class:`~lmcontrol.Solution` that travels without its model.

``res.save("sol.lmc")`` writes, and ``lmc.Solution.load("sol.lmc")`` reads, a zip of ``.npy``
arrays (:func:`lmcontrol.files.write_npz`) with a content checksum, like a model file
(:mod:`lmcontrol.model.io`):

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
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError, SolutionFileError
from .files import array_text, read_npz, text_array, to_jsonable, write_npz
from .mdp.certificate import Certificate, Tolerances
from .mdp.farkas import FarkasCertificate
from .mdp.verified import VerifiedBound
from .model.grid import BoxGrid
from .model.transfer import content_digest
from .solution import Solution
from .status import Status

__all__ = ["save_solution", "load_solution", "solution_arrays", "FORMAT", "FORMAT_VERSION",
           "SUFFIX"]

FORMAT = "lmcontrol.Solution"
FORMAT_VERSION = 1
#: The suffix ``lmcontrol solve --out`` suggests.
SUFFIX = ".lmc"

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
        "farkas": None if farkas is None else {k: v for k, v in asdict(farkas).items()
                                               if k != "w"},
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


def load_solution(path: str | os.PathLike[str]) -> Solution:
    """Read a solution written by :func:`save_solution`; refuse anything that is not one.

    Raises
    ------
    SolutionFileError
        For a missing, truncated, corrupted, crafted or unknown-version file, whatever went
        wrong inside (zip, zlib, JSON or array decoding, or content that is not a solution).
    """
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
        stored = array_text(arrays.pop("checksum"))
    except (UnicodeDecodeError, ValueError, TypeError):
        stored = ""
    if content_digest(arrays) != stored:
        raise SolutionFileError(f"{name} is corrupted: its checksum does not match")
    version = arrays.get("version")
    if (version is None or version.shape != () or not np.issubdtype(version.dtype, np.integer)
            or not 1 <= int(version) <= FORMAT_VERSION):
        raise SolutionFileError(f"{name} has format version {version!r}; this lmcontrol reads "
                                f"version {FORMAT_VERSION} solutions: upgrade lmcontrol")
    try:
        return _from_arrays(arrays)
    except Exception as e:  # InputError from validation, KeyError, JSON, ...
        raise SolutionFileError(f"{name} does not hold a valid solution: "
                                f"{type(e).__name__}: {e}") from e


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
    c = dict(_dict(c, "certificate"))
    bound = c.pop("bound", None)  # the verified bound is optional (certify(bound=True))
    names = {f.name for f in fields(Certificate)} - {"policy", "mu", "bound"}
    if set(c) != names:
        raise _bad("certificate", sorted(set(c) ^ names), f"exactly the keys {sorted(names)}")
    tol = _dict(c.pop("tolerances"), "certificate.tolerances")
    tnames = {f.name for f in fields(Tolerances)}
    if set(tol) != tnames:
        raise _bad("certificate.tolerances", sorted(tol), f"the keys {sorted(tnames)}")
    tolerances = Tolerances(**{k: _number(v, f"tolerances.{k}") for k, v in tol.items()})
    failures = c.pop("failures")
    if not isinstance(failures, list) or not all(isinstance(f, str) for f in failures):
        raise _bad("certificate.failures", failures, "a list of strings")
    ok = c.pop("ok")
    mu_nonneg = c.pop("mu_nonnegative")
    if not isinstance(ok, bool) or not isinstance(mu_nonneg, bool):
        raise _bad("certificate.ok", (ok, mu_nonneg), "booleans")
    split = c.pop("multi_control_boxes")
    if isinstance(split, bool) or not isinstance(split, int) or split < 0:
        raise _bad("certificate.multi_control_boxes", split, "a nonnegative integer")
    scalars = {k: _number(v, f"certificate.{k}") for k, v in c.items()}
    return Certificate(**scalars, multi_control_boxes=split, mu_nonnegative=mu_nonneg,
                       tolerances=tolerances, ok=ok, failures=tuple(failures), policy=policy,
                       mu=mu, bound=None if bound is None else VerifiedBound.from_dict(
                           bound, *enclosure))


def _farkas(f: dict[str, Any], w: np.ndarray) -> FarkasCertificate:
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
    # the statuses lmcontrol proves come with their proof
    if status == Status.OPTIMAL and (certificate is None or not certificate.ok):
        raise _bad("status", status, "a passing certificate behind an 'optimal' status")
    if status in (Status.INFEASIBLE, Status.UNBOUNDED) and (farkas is None
                                                            or not farkas.verified):
        raise _bad("status", status, f"a verified Farkas certificate behind {status!r}")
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
