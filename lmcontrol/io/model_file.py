"""The model file format: a zip of ``.npy`` arrays with a content checksum.

A saved model is a zip archive (``.npz``) of named arrays: the model's own arrays
(:meth:`lmcontrol.TransferModel.to_arrays`, read back by
:meth:`~lmcontrol.TransferModel.from_arrays`) and the entries this module adds around them
(``format``, ``version``, ``checksum``). :meth:`model.save <lmcontrol.TransferModel.save>`
writes one through :func:`write`:

=====================  ========================================================================
``format``             the bytes ``lmcontrol.TransferModel``
``version``            format version: 3 for a model on a tree of boxes, 2 otherwise (a file
                       is stamped with the oldest version that holds it, so a uniform model's
                       file is the same bytes as before version 3); versions 1 to 3 are read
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
``tree1_*``            optional tree of boxes (version 3; instead of ``grid_*``): the base
                       grid's entries (``lower``, ``upper``, ``shape``, ``periodic``,
                       ``labels``) and every bisection ``split_cell``, ``split_depth``,
                       ``split_key``, ``split_dim``
                       (:meth:`~lmcontrol.model.partition.TreePartition.to_arrays`)
``params``             JSON (sorted keys) of how the model was built
``checksum``           SHA-256 (hex) over every other entry's key, dtype, shape and bytes
                       (:func:`lmcontrol.io.container.content_digest`)
=====================  ========================================================================

The bytes are a pure function of the model: entries are written in sorted order with a fixed
zip timestamp, and nothing time-dependent (the build time) is stored, so a model file can be
content-addressed and diffed.

Versions: 1 stored the build time in ``params`` (dropped on reading); 2 did not; 3 adds the
``tree1_*`` entries of a model on a :class:`~lmcontrol.model.partition.TreePartition`, which a
version-2 file could only keep inside ``params["partition"]["tree"]`` (JSON lists; such a file
is still read, into the same model). A file of version 1 or 2 holding ``tree1_*`` entries is
refused.

This module knows the file, not the class: it works on a plain dict of arrays and imports only
:mod:`lmcontrol.io.container`, :mod:`lmcontrol.errors` and numpy, so the model imports it (and
:mod:`lmcontrol.io.chunked` shares its entries) with no import circle.

:meth:`TransferModel.load <lmcontrol.TransferModel.load>` (through :func:`read`) trusts
nothing: this module checks each entry's declared size against the zip's before reading it, the
format tag, the checksum and the version; :meth:`~lmcontrol.TransferModel.from_arrays` then
checks every array (the full CSR structure included) before any of it reaches scipy; every
failure is a :class:`~lmcontrol.errors.ModelFileError`. The checksum is unkeyed: it detects
corruption, not tampering; a tampered file with a recomputed checksum is still fully validated.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TypeVar

import numpy as np

from ..errors import ModelFileError
from .container import content_digest, read_npz, text_array, write_npz

__all__ = ["write", "read", "digest", "file_entries", "version_of", "FORMAT", "FORMAT_VERSION",
           "TREE_VERSION"]

FORMAT = "lmcontrol.TransferModel"
FORMAT_VERSION = 3
#: The first version with a tree of boxes, and the keys of its entries (``tree1_*``, ...).
TREE_VERSION = 3
_TREE_KEY = re.compile(r"^tree\d+_")

T = TypeVar("T")


def version_of(arrays: Mapping[str, np.ndarray]) -> int:
    """The version a file of the model's ``arrays`` is stamped with: the oldest that holds
    them (:data:`TREE_VERSION` where they hold a tree of boxes, 2 otherwise)."""
    return TREE_VERSION if any(_TREE_KEY.match(k) for k in arrays) else 2


def file_entries(arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """What a model file holds but its checksum: the model's ``arrays`` (those of
    :meth:`~lmcontrol.TransferModel.to_arrays`) with the ``format`` and ``version``
    (:func:`version_of`) entries."""
    return {**arrays, "format": text_array(FORMAT),
            "version": np.asarray(version_of(arrays), dtype=np.int64)}


def digest(arrays: Mapping[str, np.ndarray]) -> str:
    """The checksum a file of the model's ``arrays`` stores (the model's
    :attr:`~lmcontrol.TransferModel.digest`)."""
    return content_digest(file_entries(arrays))


def write(path: str | os.PathLike[str], arrays: Mapping[str, np.ndarray]) -> Path:
    """Write a model file of the model's ``arrays`` to ``path`` atomically (see the module
    docstring for the format)."""
    entries = file_entries(arrays)
    entries["checksum"] = text_array(content_digest(entries))
    return write_npz(path, entries)


def read(path: str | os.PathLike[str], build: Callable[[dict[str, np.ndarray]], T]) -> T:
    """``build`` of the model's arrays in the model file at ``path``; refuse anything that is
    not one.

    The file's own entries are checked here (sizes, format tag, checksum, version) and removed;
    ``build`` (:meth:`lmcontrol.TransferModel.from_arrays`) checks the rest.

    Raises
    ------
    ModelFileError
        For a missing, truncated, corrupted, crafted or unknown-version file, whatever went
        wrong inside (zip, zlib, JSON or array decoding, or an error of ``build``: a
        structurally invalid matrix, say).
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
    del arrays["format"], arrays["version"]
    if version < TREE_VERSION and version_of(arrays) >= TREE_VERSION:
        raise ModelFileError(f"{str(path)!r} has format version {version} but holds a tree of "
                             f"boxes, which only version {TREE_VERSION} files hold")
    try:
        return build(_without_build_time(arrays))
    except Exception as e:  # InputError from validation, KeyError, JSON, ...
        raise ModelFileError(f"{str(path)!r} does not hold a valid model: "
                             f"{type(e).__name__}: {e}") from e


def _without_build_time(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``arrays`` without the build time that version-1 files stored in ``params`` (a model
    file never carries one back into a model).

    A ``params`` entry that is not a JSON object is left as it is, for ``build`` to refuse."""
    try:
        params = json.loads(bytes(arrays["params"]).decode())
    except (KeyError, ValueError, TypeError):
        return arrays
    if not isinstance(params, dict) or "build_seconds" not in params:
        return arrays
    del params["build_seconds"]
    return {**arrays, "params": text_array(json.dumps(params, separators=(",", ":")))}
