"""A model saved in chunks: a folder with one file per control, for models too big for one file.

:func:`lmcontrol.io.save_chunked` writes a folder (through :func:`write`);
:func:`lmcontrol.io.load_chunked` reads it back (through :func:`read`)::

    model.lmcd/
      manifest.json          what the folder holds (below), written last
      meta-<hash>.npz        everything but the matrices: N, M, G, target, m, controls, params,
                             the grid (the entries of a one-file model, lmcontrol.io.model_file)
      P0-<hash>.npz          control 0: the CSR arrays of P[0] (and of P_noise[0][l], if kept)
      P1-<hash>.npz          ...

Each ``.npz`` holds exactly the entries a one-file model (:mod:`lmcontrol.io.model_file`) stores
for it, under the same names, so the two formats describe a model by the same arrays and a
chunked model has the one-file model's :attr:`~lmcontrol.TransferModel.digest`. The guarantees
are those of the one-file format:

* **atomic**: every file is written under a temporary name and renamed into place; files are
  named by their content (``<hash>`` is the start of their SHA-256), and the manifest, which
  lists them, is written last, by one rename. A reader sees the old model or the new one,
  never a mixture; files the new manifest no longer lists are removed afterwards.
* **checksummed**: the manifest holds each file's SHA-256, the model's digest and its own
  checksum; :func:`read` checks all three.
* **validated on load**: each file is read through :func:`lmcontrol.io.container.read_npz` (sizes
  checked before reading, no pickles), and the model through
  :meth:`~lmcontrol.TransferModel.from_arrays` (each matrix by
  :func:`~lmcontrol.model.transfer.csr_from_arrays`); any failure is a
  :class:`~lmcontrol.errors.ModelFileError`.
* **reproducible bytes**: every file is a pure function of the model (sorted entries, fixed
  timestamps, sorted JSON keys, no times), so saving a model twice gives identical folders.

Memory: saving streams one control at a time; loading holds the model plus one control's
arrays (:func:`read` hands the model's arrays to their reader as a mapping that loads one
control's file at a time).

Like :mod:`lmcontrol.io.model_file`, this module knows the files, not the class: it splits and
joins the model's arrays dict (:meth:`~lmcontrol.TransferModel.to_arrays`) and imports nothing
of lmcontrol but the container, the one-file format and the errors.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from ..errors import InputError, ModelFileError
from . import model_file
from .container import atomic_write_text, int_scalar, read_npz, write_npz

__all__ = ["write", "read", "is_chunked", "FORMAT", "FORMAT_VERSION", "MANIFEST"]

T = TypeVar("T")

FORMAT = "lmcontrol.TransferModel.chunked"
FORMAT_VERSION = 1
#: The manifest's file name inside the folder.
MANIFEST = "manifest.json"
_CHUNK = re.compile(r"^(meta|P\d+)-[0-9a-f]{16}\.npz$")
_OWN_KEY = re.compile(r"^Pn?(\d+)_")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _manifest_checksum(manifest: dict[str, Any]) -> str:
    body = {k: v for k, v in manifest.items() if k != "checksum"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":"))
                          .encode()).hexdigest()


def is_chunked(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a folder holding a chunked model's manifest."""
    return (Path(path) / MANIFEST).is_file()


def _split(arrays: dict[str, np.ndarray], M: int) -> tuple[dict, list[dict]]:
    """The one-file model's entries, split into the meta entries and one dict per control."""
    meta: dict[str, np.ndarray] = {}
    per: list[dict[str, np.ndarray]] = [{} for _ in range(M)]
    for key, arr in arrays.items():
        hit = _OWN_KEY.match(key)
        if hit is None:
            meta[key] = arr
        else:
            per[int(hit.group(1))][key] = arr
    return meta, per


def _write_chunk(folder: Path, stem: str, arrays: dict[str, np.ndarray]) -> dict[str, str]:
    staging = folder / f".{stem}.staging.npz"
    write_npz(staging, arrays)
    digest = _sha256(staging)
    name = f"{stem}-{digest[:16]}.npz"
    os.replace(staging, folder / name)
    return {"name": name, "sha256": digest}


def write(path: str | os.PathLike[str], arrays: Mapping[str, np.ndarray]) -> Path:
    """Write the model's ``arrays`` (:meth:`~lmcontrol.TransferModel.to_arrays`) as a folder of
    one file per control (see the module docstring).

    ``path`` is a folder: new, empty, or a chunked model written before (it is replaced
    atomically). Returns the folder.
    """
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise InputError("path", str(folder), "A chunked model is a folder; this is a file. "
                         "Choose another path (or save it as one file with model.save).")
    if folder.is_dir() and not is_chunked(folder) and any(folder.iterdir()):
        raise InputError("path", str(folder), "The folder holds other files and no chunked "
                         "model; choose a new or empty folder.", problem="not a model folder")
    folder.mkdir(parents=True, exist_ok=True)
    N, M = int(arrays["N"]), int(arrays["M"])
    meta, per = _split(model_file.file_entries(arrays), M)
    before = {f.name for f in folder.iterdir()}
    try:
        meta_file = _write_chunk(folder, "meta", meta)
        control_files = [_write_chunk(folder, f"P{a}", per[a]) for a in range(len(per))]
    except BaseException:  # leave the folder as it was: the old model, nothing new
        for f in folder.iterdir():
            if f.name not in before and (_CHUNK.match(f.name) or f.name.endswith(".staging.npz")):
                f.unlink()
        raise
    manifest: dict[str, Any] = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "N": N,
        "M": M,
        "noise_matrices": "L" in arrays,
        "digest": model_file.digest(arrays),
        "files": {"meta": meta_file, "controls": control_files},
    }
    manifest["checksum"] = _manifest_checksum(manifest)
    atomic_write_text(folder / MANIFEST, json.dumps(manifest, sort_keys=True, indent=1) + "\n")
    keep = {meta_file["name"], *(f["name"] for f in control_files)}
    for f in folder.iterdir():  # files of an earlier model in the same folder
        if _CHUNK.match(f.name) and f.name not in keep:
            f.unlink()
    return folder


def _manifest(folder: Path) -> dict[str, Any]:
    name = repr(str(folder))
    if not folder.is_dir():
        raise ModelFileError(f"no chunked model at {name} (not a folder)")
    path = folder / MANIFEST
    if not path.is_file():
        raise ModelFileError(f"{name} holds no {MANIFEST}: not a chunked lmcontrol model")
    try:
        manifest = json.loads(path.read_text())
    except Exception as e:
        raise ModelFileError(f"{name}: the manifest is not readable JSON "
                             f"({type(e).__name__}: {e})") from e
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise ModelFileError(f"{name} is not a chunked lmcontrol model")
    if manifest.get("checksum") != _manifest_checksum(manifest):
        raise ModelFileError(f"{name}: the manifest is corrupted (its checksum does not "
                             "match)")
    version = manifest.get("version")
    if not isinstance(version, int) or not 1 <= version <= FORMAT_VERSION:
        raise ModelFileError(f"{name} has format version {version!r}; this lmcontrol reads "
                             f"versions 1 to {FORMAT_VERSION}: upgrade lmcontrol")
    return manifest


def _entry(folder: Path, item: Any) -> dict[str, np.ndarray]:
    """The arrays of one listed file, after its SHA-256 matched the manifest's."""
    if not (isinstance(item, dict) and isinstance(item.get("name"), str)
            and _CHUNK.match(item["name"]) and isinstance(item.get("sha256"), str)):
        raise ModelFileError(f"{str(folder)!r}: the manifest lists a malformed file entry "
                             f"{item!r}")
    path = folder / item["name"]
    if not path.is_file():
        raise ModelFileError(f"{str(folder)!r}: the file {item['name']!r} is missing")
    if _sha256(path) != item["sha256"]:
        raise ModelFileError(f"{str(folder)!r}: {item['name']!r} is corrupted (its SHA-256 "
                             "does not match the manifest)")
    return read_npz(path, ModelFileError, "chunk of an lmcontrol model")


class _Joined(Mapping[str, np.ndarray]):
    """The model's arrays of a chunked folder as one mapping: the meta file's entries (less
    the file's own ``format`` and ``version``), and each control's entries read from its file
    when first asked for, one control's file held at a time."""

    def __init__(self, folder: Path, meta: dict[str, np.ndarray], controls: list[Any]) -> None:
        self._folder = folder
        self._meta = {k: v for k, v in meta.items() if k not in ("format", "version")}
        self._controls = controls
        self._held: tuple[int, dict[str, np.ndarray]] | None = None

    def _control(self, a: int) -> dict[str, np.ndarray]:
        if self._held is None or self._held[0] != a:
            self._held = None  # let the last control's arrays go before reading the next
            self._held = (a, _entry(self._folder, self._controls[a]))
        return self._held[1]

    def __getitem__(self, key: str) -> np.ndarray:
        own = _OWN_KEY.match(key)
        if own is None:
            return self._meta[key]
        a = int(own.group(1))
        if a >= len(self._controls):
            raise KeyError(key)
        return self._control(a)[key]

    def __iter__(self) -> Iterator[str]:
        yield from self._meta
        for a in range(len(self._controls)):
            yield from self._control(a)

    def __len__(self) -> int:
        return sum(1 for _ in self)


def read(path: str | os.PathLike[str], build: Callable[[Mapping[str, np.ndarray]], T],
         digest: Callable[[T], str]) -> T:
    """``build`` of the model's arrays in the folder written by :func:`write`; refuse anything
    that is not one.

    The folder's own facts are checked here (the manifest, its checksum and version, each
    file's SHA-256 and sizes, the numbers of boxes and controls); ``build``
    (:meth:`lmcontrol.TransferModel.from_arrays`) checks the arrays, and ``digest`` of what it
    built (:attr:`lmcontrol.TransferModel.digest`) must be the manifest's.

    Raises
    ------
    ModelFileError
        For a missing folder, manifest or file, a corrupted or crafted one, an unknown
        version, or content that is not a valid model (including files that do not belong to
        the manifest's model: the loaded model's digest must be the manifest's).
    """
    folder = Path(path)
    manifest = _manifest(folder)
    name = repr(str(folder))
    try:
        files = manifest["files"]
        meta = _entry(folder, files["meta"])
        N, M = int_scalar(meta, "N"), int_scalar(meta, "M")
        if N < 2 or M < 1 or manifest.get("N") != N or manifest.get("M") != M or not (
                isinstance(files["controls"], list) and len(files["controls"]) == M):
            raise InputError("N/M", (N, M), "the manifest and the meta file disagree on the "
                             "numbers of boxes and controls")
        model = build(_Joined(folder, meta, files["controls"]))
    except ModelFileError:
        raise
    except Exception as e:  # KeyError, InputError from validation, JSON, ...
        raise ModelFileError(f"{name} does not hold a valid model: {type(e).__name__}: "
                             f"{e}") from e
    if digest(model) != manifest.get("digest"):
        raise ModelFileError(f"{name}: the files do not make up the manifest's model (its "
                             "digest does not match)")
    return model
