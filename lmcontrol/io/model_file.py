"""The model file format: a zip of ``.npy`` arrays with a content checksum.

A saved model is a zip archive (``.npz``) of named arrays, written by :func:`save_model`:

=====================  ========================================================================
``format``             the bytes ``lmcontrol.TransferModel``
``version``            format version (2; version-1 files are still read)
``N``, ``M``           numbers of boxes and controls
``G``, ``target``,     the model's arrays (see :class:`~lmcontrol.model.transfer.TransferModel`)
``m``, ``controls``
``P{a}_data``,         CSR arrays of ``P[a]`` (canonical: sorted, no duplicates; int32 indices)
``P{a}_indices``,
``P{a}_indptr``
``L``,                 optional per-noise matrices ``P_noise[a][l]``
``Pn{a}_{l}_*``
``grid_*``             optional grid: ``lower``, ``upper``, ``shape``, ``periodic``, and
                       ``labels`` (JSON: names and units)
``params``             JSON (sorted keys) of how the model was built
``checksum``           SHA-256 (hex) over every other entry's key, dtype, shape and bytes
                       (:func:`lmcontrol.io.container.content_digest`)
=====================  ========================================================================

The bytes are a pure function of the model: entries are written in sorted order with a fixed
zip timestamp, and nothing time-dependent (the build time) is stored, so a model file can be
content-addressed and diffed.

:func:`load_model` trusts nothing: it checks each entry's declared size against the zip's
before reading it, the checksum, the version and then every array (the full CSR structure
included) before any of it reaches scipy, and turns every failure into
:class:`~lmcontrol.errors.ModelFileError`. The checksum is unkeyed: it detects corruption, not
tampering; a tampered file with a recomputed checksum is still fully validated.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError, ModelFileError
from ..model.grid import BoxGrid
from ..model.transfer import TransferModel, csr_from_arrays
from .container import content_digest, read_npz, text_array, write_npz

__all__ = ["save_model", "load_model", "model_arrays", "FORMAT", "FORMAT_VERSION"]

FORMAT = "lmcontrol.TransferModel"
FORMAT_VERSION = 2


def _index_dtype(n: int) -> type:
    return np.int32 if n < 2**31 - 1 else np.int64


def model_arrays(model: TransferModel) -> dict[str, np.ndarray]:
    """The named arrays that represent ``model`` on disk (checksum excluded)."""
    N, M = model.n_boxes, model.n_controls
    idx = _index_dtype(max(N, max(Pa.nnz for Pa in model.P) + 1))
    out: dict[str, np.ndarray] = {
        "format": text_array(FORMAT),
        "version": np.asarray(FORMAT_VERSION, dtype=np.int64),
        "N": np.asarray(N, dtype=np.int64),
        "M": np.asarray(M, dtype=np.int64),
        "G": np.asarray(model.G, dtype=float),
        "target": np.asarray(model.target, dtype=np.int64),
        "m": np.asarray(model.m, dtype=float),
        "controls": np.asarray(model.controls, dtype=float),
        "params": text_array(json.dumps(dict(model.params), sort_keys=True,
                                   separators=(",", ":"))),
    }

    def put(key: str, A: Any) -> None:
        out[f"{key}_data"] = np.asarray(A.data, dtype=float)
        out[f"{key}_indices"] = np.asarray(A.indices, dtype=idx)
        out[f"{key}_indptr"] = np.asarray(A.indptr, dtype=idx)

    for a, Pa in enumerate(model.P):
        put(f"P{a}", Pa)
    if model.P_noise is not None:
        out["L"] = np.asarray(len(model.P_noise[0]), dtype=np.int64)
        for a, row in enumerate(model.P_noise):
            for l, Pal in enumerate(row):
                put(f"Pn{a}_{l}", Pal)
    g = model.grid
    if g is not None:
        out["grid_lower"] = np.asarray(g.lower, dtype=float)
        out["grid_upper"] = np.asarray(g.upper, dtype=float)
        out["grid_shape"] = np.asarray(g.shape, dtype=np.int64)
        out["grid_periodic"] = np.asarray(g.periodic, dtype=bool)
        out["grid_labels"] = text_array(json.dumps({"names": list(g.names), "units": list(g.units)},
                                              sort_keys=True, separators=(",", ":")))
    return out


def _scalar_int(d: dict[str, np.ndarray], key: str) -> int:
    arr = d[key]
    if arr.shape != () or not np.issubdtype(arr.dtype, np.integer):
        raise InputError(key, arr, "expected an integer scalar")
    return int(arr)


def _from_arrays(d: dict[str, np.ndarray]) -> TransferModel:
    """The model of the entries :func:`model_arrays` writes, validated by
    :func:`~lmcontrol.model.transfer.csr_from_arrays`, :class:`BoxGrid` and
    :class:`TransferModel`."""
    N, M = _scalar_int(d, "N"), _scalar_int(d, "M")
    if N < 2 or M < 1 or M > 1_000_000:
        raise InputError("N/M", (N, M), "expected N >= 2 boxes and M >= 1 controls")

    def mat(key: str) -> Any:
        return csr_from_arrays(d[f"{key}_data"], d[f"{key}_indices"], d[f"{key}_indptr"], N,
                               key)

    P = tuple(mat(f"P{a}") for a in range(M))
    P_noise = None
    if "L" in d:
        L = _scalar_int(d, "L")
        if L < 1:
            raise InputError("L", L, "expected L >= 1 noise values")
        P_noise = tuple(tuple(mat(f"Pn{a}_{l}") for l in range(L)) for a in range(M))
    grid = _grid(d)
    params = _params(d)
    params.pop("build_seconds", None)  # version-1 files stored the build time
    return TransferModel(P, d["G"], d["target"], d["m"], d["controls"], grid, params, P_noise)


def _grid(d: dict[str, np.ndarray]) -> BoxGrid | None:
    """The stored grid (checked by :class:`BoxGrid`), or None; the reader of the ``grid_*``
    entries :func:`model_arrays` writes (a chunked model's meta file holds the same)."""
    if "grid_lower" not in d:
        return None
    shape = d["grid_shape"]
    if shape.ndim != 1 or not np.issubdtype(shape.dtype, np.integer):
        raise InputError("grid_shape", shape, "expected integer box counts")
    labels = json.loads(bytes(d["grid_labels"]).decode()) if "grid_labels" in d else {}
    if d["grid_periodic"].dtype != bool:
        raise InputError("grid_periodic", d["grid_periodic"].dtype, "expected booleans")
    return BoxGrid(d["grid_lower"], d["grid_upper"], tuple(int(s) for s in shape),
                   d["grid_periodic"], labels.get("names"), labels.get("units"))


def _params(d: dict[str, np.ndarray]) -> dict[str, Any]:
    """The stored build parameters (a JSON object)."""
    params = json.loads(bytes(d["params"]).decode())
    if not isinstance(params, dict):
        raise InputError("params", type(params).__name__, "expected a JSON object")
    return params


def save_model(model: TransferModel, path: str | os.PathLike[str]) -> Path:
    """Write ``model`` to ``path`` atomically (see the module docstring for the format)."""
    if not isinstance(model, TransferModel):
        raise InputError("model", type(model).__name__, "Pass an lmcontrol.TransferModel.")
    arrays = model_arrays(model)
    arrays["checksum"] = text_array(content_digest(arrays))
    return write_npz(path, arrays)


def load_model(path: str | os.PathLike[str]) -> TransferModel:
    """Read a model written by :func:`save_model`; refuse anything that is not one.

    Raises
    ------
    ModelFileError
        For a missing, truncated, corrupted, crafted or unknown-version file, whatever went
        wrong inside (zip, zlib, JSON or array decoding, or a structurally invalid matrix).
    """
    path = Path(path)
    arrays = read_npz(path, ModelFileError, "lmcontrol model")
    if "format" not in arrays or "checksum" not in arrays:
        raise ModelFileError(f"{str(path)!r} is not an lmcontrol model file")
    if bytes(arrays["format"]).decode(errors="replace") != FORMAT:
        raise ModelFileError(f"{str(path)!r} is not an lmcontrol model file")
    stored = bytes(arrays.pop("checksum")).decode(errors="replace")
    if content_digest(arrays) != stored:
        raise ModelFileError(f"{str(path)!r} is corrupted: its checksum does not match")
    try:
        version = int(arrays["version"])
    except Exception as e:
        raise ModelFileError(f"{str(path)!r} has no valid format version") from e
    if version > FORMAT_VERSION or version < 1:
        raise ModelFileError(f"{str(path)!r} has format version {version}; this lmcontrol "
                             f"reads versions 1 to {FORMAT_VERSION}: upgrade lmcontrol")
    try:
        return _from_arrays(arrays)
    except Exception as e:  # InputError from validation, KeyError, JSON, ...
        raise ModelFileError(f"{str(path)!r} does not hold a valid model: "
                             f"{type(e).__name__}: {e}") from e

