"""The solution file format: a :class:`~lmcontrol.Solution` that travels without its model.

``res.save("sol.lmc")`` writes, and ``lmc.Solution.load("sol.lmc")`` reads, a zip of ``.npy``
arrays (:func:`lmcontrol.io.container.write_npz`) with a content checksum, like a model file
(:mod:`lmcontrol.io.model_file`): the solution's own arrays
(:meth:`lmcontrol.Solution.to_arrays`, read back by :meth:`~lmcontrol.Solution.from_arrays`)
and the entries this module adds and checks around them (``format``, ``version``,
``checksum``, and that no entry but the known ones, :data:`ENTRIES`, is present):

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

:meth:`Solution.load <lmcontrol.Solution.load>` (through :func:`read`) trusts nothing: the
container is checked entry by entry before it is read, then the checksum, the format version
and the entry names (here), then (:meth:`~lmcontrol.Solution.from_arrays`) every key of
``meta`` and its type, every array's shape, dtype and range (policy indices within the
controls, target boxes within the grid, one box count everywhere), and the grid through
:class:`~lmcontrol.BoxGrid`'s own validation. Every failure raises
:class:`~lmcontrol.errors.SolutionFileError`. The checksum is unkeyed: it detects corruption,
not tampering; a tampered file with a recomputed checksum is still fully validated.

The stored status is never taken as it is (:meth:`lmcontrol.Solution.load`). Without a model,
the stored numbers must agree with each other (V and theta finite, the policy the
certificate's, mu the certificate's, lengths, gamma and objective those of the certificate,
target and controls recorded) and a claimed optimum's status is decided by the stored checks
(:meth:`~lmcontrol.mdp.Certificate.passes`), not by the stored ``ok``; what the file cannot
show without the model's data (a V that is not the LP's optimum, a Farkas vector that does not
verify) needs ``Solution.load(path, model=model)``, which refuses another model's solution and
certifies the stored V, theta and policy again (:func:`lmcontrol.mdp.certify`,
:func:`lmcontrol.mdp.check_farkas`). :attr:`~lmcontrol.Solution.load_check` says which was done.

This module knows the file, not the class: it works on a plain dict of arrays and imports only
:mod:`lmcontrol.io.container`, :mod:`lmcontrol.errors` and numpy, so :class:`~lmcontrol.Solution`
imports it with no import circle.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TypeVar

import numpy as np

from ..errors import InputError, SolutionFileError
from .container import array_text, content_digest, read_npz, text_array, write_npz

__all__ = ["write", "read", "file_entries", "ENTRIES", "FORMAT", "FORMAT_VERSION"]

FORMAT = "lmcontrol.Solution"
FORMAT_VERSION = 1
#: The entries a solution file may hold besides ``format``, ``version`` and ``checksum``.
ENTRIES = frozenset({
    "meta", "V", "theta", "policy", "mu", "target", "controls", "grid_lower", "grid_upper",
    "grid_shape", "grid_periodic", "grid_labels", "certificate_policy", "certificate_mu",
    "certificate_bound_lower", "certificate_bound_upper", "farkas_w"})

T = TypeVar("T")


def file_entries(arrays: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """What a solution file holds but its checksum: the solution's ``arrays`` (those of
    :meth:`~lmcontrol.Solution.to_arrays`) with the ``format`` and ``version`` entries."""
    return {"format": text_array(FORMAT), "version": np.asarray(FORMAT_VERSION, dtype=np.int64),
            **arrays}


def write(path: str | os.PathLike[str], arrays: Mapping[str, np.ndarray]) -> Path:
    """Write a solution file of the solution's ``arrays`` to ``path`` atomically (see the
    module docstring for the format)."""
    entries = file_entries(arrays)
    entries["checksum"] = text_array(content_digest(entries))
    return write_npz(path, entries)


def read(path: str | os.PathLike[str], build: Callable[[dict[str, np.ndarray]], T]) -> T:
    """``build`` of the solution's arrays in the solution file at ``path``; refuse anything
    that is not one.

    The file's own entries are checked here (sizes, format tag, checksum, version, no unknown
    entry) and removed; ``build`` (:meth:`lmcontrol.Solution.from_arrays`) checks the rest.

    Raises
    ------
    SolutionFileError
        For a missing, truncated, corrupted, crafted or unknown-version file, whatever went
        wrong inside (zip, zlib, JSON or array decoding, or an error of ``build``: content that
        is not a solution).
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
    del arrays["format"], arrays["version"]
    try:
        unknown = sorted(set(arrays) - ENTRIES)
        if unknown:
            raise InputError("entries", unknown, "expected only the entries of a solution file")
        return build(arrays)
    except Exception as e:  # InputError from validation, KeyError, JSON, ...
        raise SolutionFileError(f"{name} does not hold a valid solution: "
                                f"{type(e).__name__}: {e}") from e
