"""Files: atomic writes with the umask's permissions, and one JSON encoding.

Every file lmcontrol writes goes through :func:`atomic_open`: it is written under a temporary
name in the target folder, flushed and fsynced, given the mode a plain ``open()`` would give it
(``0o666`` less the umask; :func:`tempfile.mkstemp` alone would leave ``0o600``) and renamed
over the target, so an interrupted write never leaves a half-written file.
"""

from __future__ import annotations

import contextlib
import glob
import hashlib
import json
import os
import re
import socket
import tempfile
from collections.abc import Iterator
from dataclasses import asdict, is_dataclass
from enum import Enum
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = ["atomic_open", "atomic_write_text", "atomic_write_json", "to_jsonable", "umask_mode",
           "remove_stale_temporaries", "check_writable"]

#: Suffix of the temporary files, named ``.<name>.<host>-<pid>.<random>.tmp``.
TMP_SUFFIX = ".tmp"
#: This machine, in temporary-file names: a stale file is removed only by the host that made it.
_HOST = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]


def umask_mode() -> int:
    """The mode ``open()`` gives a new file: ``0o666`` less the process umask."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file beside ``path``; on success fsync it and rename it over ``path``.

    On any exception the temporary file is removed and ``path`` is left as it was. A process
    killed mid-write (``kill -9``) cannot clean up; its temporary file is removed by the next
    write to the same path (:func:`remove_stale_temporaries`).
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{_HOST}-{os.getpid()}.", suffix=TMP_SUFFIX,
                               dir=folder)
    try:
        os.fchmod(fd, umask_mode())
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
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

    The nearest existing folder on the way to ``path`` must be a folder in which a file can be
    created (tried: a temporary file is made and removed, so read-only file systems and
    permissions are caught even for root); an existing ``path`` must be a file (or, with
    ``folder=True``, a folder). Nothing is created.
    """
    from .errors import InputError

    try:
        target = Path(os.fspath(path))
    except TypeError:
        raise InputError(argument, path, "Give a path.", problem="not a path") from None
    if not str(target):
        raise InputError(argument, path, "Give a non-empty path.", problem="empty path")
    if target.exists():
        if folder and not target.is_dir():
            raise InputError(argument, str(target), "Give a folder; this is a file.",
                             problem="not a folder")
        if not folder and target.is_dir():
            raise InputError(argument, str(target), "Give a file name; this is a folder.",
                             problem="is a folder")
    probe_in = target if (folder and target.is_dir()) else target.parent
    while not probe_in.exists() and probe_in != probe_in.parent:
        probe_in = probe_in.parent
    if not probe_in.is_dir():
        raise InputError(argument, str(target), f"{str(probe_in)!r} is a file, not a folder; "
                         "choose another path.", problem="cannot be created")
    try:
        with tempfile.TemporaryFile(dir=probe_in):
            pass
    except OSError as e:
        raise InputError(argument, str(target), f"Cannot write in {str(probe_in)!r} "
                         f"({e.strerror or e}); choose a writable location.",
                         problem="not writable") from None
    return target


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    with atomic_open(path, "w") as fh:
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
