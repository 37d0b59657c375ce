"""The container of every lmcontrol file: atomic writes with the umask's permissions, the
rules for what a write may replace, one JSON encoding, ``.npy`` zips and their checksum.

Every file lmcontrol writes goes through :func:`atomic_open`: it is written under a temporary
name in the target folder, flushed and fsynced, given the mode a plain ``open()`` would give it
(``0o666`` less the umask; :func:`tempfile.mkstemp` alone would leave ``0o600``) and renamed
over the target, so an interrupted write never leaves a half-written file.

What a write may replace (:func:`write_target`, checked before anything is written and again
just before the rename): only a **regular file** or an **absent path** in an existing folder. A
folder, a FIFO, a character or block device (``/dev/null``) or a socket at the path is refused
with :class:`~lmcontrol.errors.InputError`, and so is a path whose folder does not exist (no
folder is ever created for a file). A **symbolic link** is followed: the file it points to
(through any chain of links) is written atomically under the same rules, and the link itself is
kept; a dangling link creates its target, a loop of links is refused.

:func:`write_npz` and :func:`read_npz` are the container of lmcontrol's binary formats (a zip of
``.npy`` arrays, as :func:`numpy.savez`): written with sorted entries and a fixed timestamp, so
the bytes are a pure function of the arrays, and read back without trusting the file (each
entry's declared size is checked against the zip's before it is read, no pickles, no objects).
:func:`content_digest` is the checksum the formats store beside the arrays (and the model's
:attr:`~lmcontrol.TransferModel.digest`); :func:`text_array`, :func:`array_text` and
:func:`int_scalar` read and write the text and count entries every format has.

This module imports nothing of lmcontrol at import time (only :mod:`lmcontrol.errors`, when an
error is raised), so every layer may use it; the formats built on it are
:mod:`lmcontrol.io.model_file`, :mod:`lmcontrol.io.chunked` and :mod:`lmcontrol.io.solution_file`.
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import io
import json
import os
import re
import socket
import stat
import tempfile
import zipfile
from collections.abc import Iterator, Mapping
from dataclasses import asdict, is_dataclass
from enum import Enum
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = ["atomic_open", "atomic_write_text", "atomic_write_json", "to_jsonable", "umask_mode",
           "remove_stale_temporaries", "check_writable", "write_target", "write_npz", "read_npz",
           "text_array", "array_text", "int_scalar", "content_digest"]

#: Suffix of the temporary files, named ``.<name>.<host>-<pid>.<random>.tmp``.
TMP_SUFFIX = ".tmp"
#: This machine, in temporary-file names: a stale file is removed only by the host that made it.
_HOST = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]


def umask_mode() -> int:
    """The mode ``open()`` gives a new file: ``0o666`` less the process umask."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _kind(mode: int) -> str:
    """What a non-regular file is, in words."""
    for test, word in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return word
    return "not a regular file"


def write_target(path: str | os.PathLike[str], argument: str = "path") -> Path:
    """The file that a write to ``path`` replaces or creates, checked: ``path`` itself, or for
    a symbolic link the file it points to.

    Parameters
    ----------
    path
        Where the caller wants to write.
    argument
        The name of the argument that gave ``path`` (in the error message).

    Returns
    -------
    Path
        ``path``, or the resolved target of a symbolic link: a regular file, or an absent name
        in an existing folder.

    Raises
    ------
    InputError
        Naming ``argument`` when ``path`` is empty or not a path, when the file at it (or at
        the link's target) is a folder, a FIFO, a device or a socket, when links loop, and when
        the folder that would hold the file does not exist or is a file. Nothing is written or
        created.
    """
    from ..errors import InputError

    try:
        raw = os.fspath(path)
    except TypeError:
        raise InputError(argument, path, "Give a path (a str or os.PathLike).",
                         problem="not a path") from None
    if not isinstance(raw, str):
        raise InputError(argument, path, "Give the path as a str, not bytes.",
                         problem="not a str path")
    if not raw:
        raise InputError(argument, raw, "Give a non-empty file path.", problem="empty path")
    given = Path(raw)
    target = given
    at = ""  # where the problem is, for a symbolic link
    if given.is_symlink():
        target = Path(os.path.realpath(given))
        if target.is_symlink():  # realpath stops where a chain of links loops
            raise InputError(argument, raw, "Give the path of a regular file or a new file "
                             "name.", problem="its symbolic links loop")
        at = f" at the symbolic link's target {str(target)!r}"
    try:
        st: os.stat_result | None = os.lstat(target)
    except (FileNotFoundError, NotADirectoryError):  # absent, or a folder on the way is a file
        st = None
    except OSError as e:
        raise InputError(argument, raw, "Choose another path.",
                         problem=f"cannot be inspected{at} ({e.strerror or e})") from None
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise InputError(argument, raw, "Give a file name (e.g. one inside that folder).",
                         problem=f"is a folder{at}")
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise InputError(argument, raw, "lmcontrol replaces only a regular file or writes a "
                         "new one: give a regular file's path or a new file name (to send the "
                         "data to a device or pipe, write a file and copy it there).",
                         problem=f"is {_kind(st.st_mode)}{at}, not a regular file")
    if st is None and not target.parent.is_dir():
        folder = target.parent
        culprit = _first_file(folder)
        if culprit.exists() and not culprit.is_dir():
            raise InputError(argument, raw, f"{str(culprit)!r} is a file, not a folder; "
                             "choose another path.", problem=f"its folder is a file{at}")
        raise InputError(argument, raw, f"Create the folder {str(folder)!r} first, or choose "
                         "a path in an existing folder (lmcontrol does not create folders for "
                         "the files it writes).", problem=f"no such folder{at}")
    return target


def _first_file(folder: Path) -> Path:
    """The first existing non-folder on the way to ``folder`` (``folder`` if none)."""
    for p in [*reversed(folder.parents), folder]:
        if p.exists() and not p.is_dir():
            return p
    return folder


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "wb", *,
                argument: str = "path") -> Iterator[IO]:
    """Open a temporary file beside the file ``path`` names; on success fsync it and rename it
    over that file.

    Only a regular file or an absent path in an existing folder is replaced; a symbolic link's
    target is written and the link kept (:func:`write_target`, which raises
    :class:`~lmcontrol.errors.InputError` naming ``argument`` otherwise, before anything is
    written, and is checked again just before the rename). On any exception the temporary
    file is removed and ``path`` is left as it was. A process killed mid-write (``kill -9``)
    cannot clean up; its temporary file is removed by the next write to the same path
    (:func:`remove_stale_temporaries`).
    """
    target = write_target(path, argument)
    folder = target.parent
    remove_stale_temporaries(target)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.{_HOST}-{os.getpid()}.",
                               suffix=TMP_SUFFIX, dir=folder)
    try:
        os.fchmod(fd, umask_mode())
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        if write_target(path, argument) != target:  # the link was re-pointed meanwhile
            from ..errors import InputError

            raise InputError(argument, os.fspath(path), "The symbolic link changed while the "
                             "file was written; nothing was replaced. Write again.",
                             problem="changed during the write")
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def remove_stale_temporaries(path: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporary files of writes to ``path`` whose process is gone; return them.

    A temporary file is stale when it was made on this host (its name says so) by a process
    that no longer runs. Files of live processes, of other hosts (a shared folder) and files
    named otherwise are left alone.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    pattern = re.compile(re.escape(f".{path.name}.{_HOST}-") + r"(\d+)\..*" + re.escape(TMP_SUFFIX))
    removed = []
    for name in glob.glob(glob.escape(f".{path.name}.{_HOST}-") + "*" + TMP_SUFFIX,
                          root_dir=folder):
        match = pattern.fullmatch(name)
        if match is None or _alive(int(match.group(1))):
            continue
        try:
            os.unlink(folder / name)
            removed.append(folder / name)
        except OSError:  # removed meanwhile, or not ours to remove
            continue
    return removed


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True  # exists (another user's), or cannot tell: keep the file
    return True


def check_writable(path: str | os.PathLike[str], argument: str, *, folder: bool = False) -> Path:
    """Check, before any work, that ``path`` (a file, or a folder with ``folder=True``) can be
    written: raise :class:`~lmcontrol.errors.InputError` naming ``argument`` otherwise.

    A file path must pass :func:`write_target` (a regular file or an absent name in an
    existing folder; a symbolic link is checked at its target) and its folder must be one in
    which a file can be created (tried: a temporary file is made and removed, so read-only
    file systems and permissions are caught even for root). A folder path (``folder=True``,
    for commands that create their output folder) must be a folder or absent, and the nearest
    existing folder on the way to it writable. Nothing is created. Returns the path given.
    """
    from ..errors import InputError

    if not folder:
        target = write_target(path, argument)
        probe_in = target.parent
        shown = os.fspath(path)
    else:
        try:
            raw = os.fspath(path)
        except TypeError:
            raise InputError(argument, path, "Give a path.", problem="not a path") from None
        if not isinstance(raw, str) or not raw:
            raise InputError(argument, raw, "Give a non-empty folder path.",
                             problem="empty path" if raw == "" else "not a str path")
        shown, target = raw, Path(raw)
        if target.exists() and not target.is_dir():
            raise InputError(argument, raw, "Give a folder; this is a file.",
                             problem="not a folder")
        probe_in = target if target.is_dir() else target.parent
        while not probe_in.exists() and probe_in != probe_in.parent:
            probe_in = probe_in.parent
        if not probe_in.is_dir():
            raise InputError(argument, raw, f"{str(probe_in)!r} is a file, not a folder; "
                             "choose another path.", problem="cannot be created")
    try:
        with tempfile.TemporaryFile(dir=probe_in):
            pass
    except OSError as e:
        raise InputError(argument, shown, f"Cannot write in {str(probe_in)!r} "
                         f"({e.strerror or e}); choose a writable location.",
                         problem="not writable") from None
    return Path(shown)


def atomic_write_text(path: str | os.PathLike[str], text: str, *, argument: str = "path"
                      ) -> Path:
    """Write ``text`` to ``path`` atomically (what may be replaced: :func:`atomic_open`;
    ``argument`` names ``path`` in its errors)."""
    with atomic_open(path, "w", argument=argument) as fh:
        fh.write(text)
    return Path(path)


def atomic_write_json(path: str | os.PathLike[str], obj: Any, indent: int | None = 1) -> Path:
    """Write ``obj`` (through :func:`to_jsonable`) as JSON to ``path`` atomically."""
    return atomic_write_text(path, json.dumps(to_jsonable(obj), indent=indent,
                                              allow_nan=True) + "\n")


def to_jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON types: dicts with str keys, lists, str, int, float, bool, None.

    numpy scalars and arrays become Python numbers and lists, enums their value, dataclasses
    their fields, paths strings; anything else its ``repr``. Floats stay floats (NaN and
    infinity are written as JSON's ``NaN`` / ``Infinity`` extensions, which :mod:`json` reads).
    """
    if isinstance(obj, Enum):
        return to_jsonable(obj.value)
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable(asdict(obj))
    return repr(obj)


# ====================================================================== zips of .npy arrays
#: The zip timestamp of every entry (the earliest zip allows): no time in the bytes.
ZIP_TIME = (1980, 1, 1, 0, 0, 0)
#: Largest single entry :func:`read_npz` reads (bytes, uncompressed).
MAX_ENTRY_BYTES = 1 << 36


def text_array(s: str) -> np.ndarray:
    """A string as a ``uint8`` array (how text is stored in a zip of arrays)."""
    return np.frombuffer(s.encode(), dtype=np.uint8)


def array_text(a: np.ndarray) -> str:
    """The string stored by :func:`text_array` (invalid UTF-8 raises ``UnicodeDecodeError``)."""
    return bytes(np.asarray(a, dtype=np.uint8)).decode()


def int_scalar(arrays: Mapping[str, np.ndarray], key: str) -> int:
    """The entry ``key`` of ``arrays``, which must be an integer scalar (a count, a version).

    Raises ``KeyError`` when it is absent and :class:`~lmcontrol.errors.InputError` naming
    ``key`` when it is not an integer scalar.
    """
    from ..errors import InputError

    arr = arrays[key]
    if arr.shape != () or not np.issubdtype(arr.dtype, np.integer):
        raise InputError(key, arr, "expected an integer scalar")
    return int(arr)


def content_digest(arrays: Mapping[str, np.ndarray]) -> str:
    """SHA-256 over the sorted keys, dtypes, shapes and bytes of ``arrays``."""
    h = hashlib.sha256()
    for key in sorted(arrays):
        arr = np.ascontiguousarray(arrays[key])
        h.update(key.encode())
        h.update(str(arr.dtype).encode())
        h.update(str(arr.shape).encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def write_npz(path: str | os.PathLike[str], arrays: dict[str, np.ndarray]) -> Path:
    """Write ``arrays`` atomically as a deflated zip of ``<key>.npy`` entries, sorted by key.

    The bytes depend on the arrays alone (fixed timestamps and permissions, sorted entries).
    What may be replaced: see :func:`atomic_open`.
    """
    with atomic_open(path, "wb") as fh:
        with zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for key in sorted(arrays):
                buf = io.BytesIO()
                # np.require keeps 0-d arrays 0-d (np.ascontiguousarray would not)
                np.lib.format.write_array(buf, np.require(arrays[key], requirements="C"),
                                          allow_pickle=False)
                info = zipfile.ZipInfo(f"{key}.npy", date_time=ZIP_TIME)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                zf.writestr(info, buf.getvalue())
    return Path(path)


def read_npz(path: str | os.PathLike[str], error: type[Exception],
             what: str = "lmcontrol file") -> dict[str, np.ndarray]:
    """Every ``.npy`` entry of a zip written by :func:`write_npz`, checked before it is read.

    Any problem (no such file, not a zip, a truncated or crafted entry, objects, Fortran order,
    an unknown ``.npy`` version) raises ``error`` with a message naming the file and ``what``
    it should have been.
    """
    path = Path(path)
    name = repr(str(path))
    if not path.is_file():
        raise error(f"no {what} at {name}")
    out: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                entry = repr(info.filename)
                if not info.filename.endswith(".npy"):
                    raise error(f"{name}: unexpected entry {entry}")
                if info.file_size > MAX_ENTRY_BYTES:
                    raise error(f"{name}: entry {entry} declares {info.file_size} bytes, more "
                                "than lmcontrol reads")
                with zf.open(info) as fh:
                    version = np.lib.format.read_magic(fh)
                    if version == (1, 0):
                        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
                    elif version == (2, 0):
                        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
                    else:
                        raise error(f"{name}: entry {entry} has .npy version {version}")
                    if dtype.hasobject or fortran:
                        raise error(f"{name}: entry {entry} holds objects or Fortran-ordered "
                                    "data")
                    count = int(np.prod(shape, dtype=np.int64)) if shape else 1
                    need = count * dtype.itemsize
                    if count < 0 or need > info.file_size:
                        raise error(f"{name}: entry {entry} declares {need} bytes of data but "
                                    f"holds at most {info.file_size}")
                    raw = fh.read(need)
                    if len(raw) != need:
                        raise error(f"{name}: entry {entry} is truncated")
                    out[info.filename[:-4]] = np.frombuffer(raw, dtype=dtype).reshape(
                        shape).copy()
    except error:
        raise
    except Exception as e:  # zipfile, zlib, numpy header parsing, ...
        raise error(f"{name} is not a readable {what} (truncated or corrupted?): "
                    f"{type(e).__name__}: {e}") from e
    return out
