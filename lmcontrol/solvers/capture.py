"""Capture what a solver prints, at the file-descriptor level, and the warnings it raises.

Compiled solvers (HiGHS, OSQP, SCS, ...) write banners straight to file descriptors 1 and 2,
past Python's ``sys.stdout``; cvxpy raises ``UserWarning``s. :func:`captured` redirects both
descriptors to a temporary file and records warnings for the duration of a solve, so the text
ends up in :attr:`lmcontrol.Solution.log` instead of the terminal. With ``verbose=True``
nothing is redirected.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import warnings
from collections.abc import Iterator

__all__ = ["Capture", "captured"]


class Capture:
    """The text collected by :func:`captured` (available after the ``with`` block)."""

    def __init__(self) -> None:
        self.text = ""


@contextlib.contextmanager
def captured(enabled: bool = True) -> Iterator[Capture]:
    """Redirect fds 1 and 2 and record warnings while the block runs (if ``enabled``)."""
    cap = Capture()
    if not enabled:
        yield cap
        return
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # pragma: no cover - a closed stream
            pass
    saved: list[tuple[int, int]] = []
    with tempfile.TemporaryFile(mode="w+b") as tmp, warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        try:
            for fd in (1, 2):
                try:
                    saved.append((fd, os.dup(fd)))
                    os.dup2(tmp.fileno(), fd)
                except OSError:  # pragma: no cover - no such descriptor (embedded use)
                    continue
            yield cap
        finally:
            for stream in (sys.stdout, sys.stderr):
                try:
                    stream.flush()
                except Exception:  # pragma: no cover
                    pass
            for fd, copy in saved:
                os.dup2(copy, fd)
                os.close(copy)
            tmp.seek(0)
            text = tmp.read().decode(errors="replace")
            lines = [f"{m.category.__name__}: {m.message}" for m in w]
            cap.text = text + ("\n".join(lines) + "\n" if lines else "")
