"""Progress bars: one tqdm bar factory for every phase that can take more than about a second.

:func:`progress` returns a :class:`tqdm.auto.tqdm` bar: an ipywidgets bar in a notebook where
ipywidgets is installed, a text bar on stderr everywhere else. Importing :mod:`tqdm.auto` in a
notebook kernel without ipywidgets makes tqdm warn "IProgress not found" (at import, so even a
disabled bar did); this module imports it once with that warning silenced, and every later
``from tqdm.auto import tqdm`` in lmcontrol reuses that import. ``import lmcontrol`` imports this
module first, so the warning never appears, whatever ``quiet`` says.

Compilation: the first run of a numerical kernel compiles it (:mod:`lmcontrol.kernels`), which
can take seconds; :mod:`lmcontrol.kernels` reports those seconds here
(:func:`add_compile_seconds`) and every bar leaves them out of its rate, so its estimate of the
time left is that of the work, not of the compiler (its elapsed time stays the clock's). A bar
opened with ``disable=True`` (``quiet=True``) also silences :func:`notice` until it is closed.
"""

from __future__ import annotations

import sys
import threading
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # TqdmWarning "IProgress not found", TqdmExperimentalWarning
    from tqdm.auto import tqdm as _tqdm

__all__ = ["progress", "quiet", "notice", "add_compile_seconds", "compile_seconds"]

_LOCK = threading.Lock()
_STATE = {"quiet": 0, "compile_seconds": 0.0}
_SAID: set[str] = set()


def add_compile_seconds(seconds: float) -> None:
    """Count ``seconds`` of compilation (open bars leave them out of their rates)."""
    with _LOCK:
        _STATE["compile_seconds"] += float(seconds)


def compile_seconds() -> float:
    """Seconds of compilation counted so far in this process (:func:`add_compile_seconds`)."""
    return float(_STATE["compile_seconds"])


def _hush(by: int) -> None:
    with _LOCK:
        _STATE["quiet"] += by


@contextmanager
def quiet(enabled: bool = True) -> Iterator[None]:
    """Within the block, :func:`notice` prints nothing (where ``enabled``)."""
    _hush(int(enabled))
    try:
        yield
    finally:
        _hush(-int(enabled))


def notice(key: str, text: str) -> bool:
    """Print ``text`` on stderr once per process for ``key`` (above any open bar), unless
    inside :func:`quiet` or a bar opened with ``disable=True``. Returns whether it printed;
    a silenced notice may print later."""
    with _LOCK:
        if _STATE["quiet"] or key in _SAID:
            return False
        _SAID.add(key)
    _tqdm.write(text, file=sys.stderr)
    return True


class _Bar(_tqdm):
    """tqdm's bar, with the seconds of compilation since it opened left out of its rate."""

    def __init__(self, *args: Any, disable: bool | None = None, **kwargs: Any):
        self._hushed = disable is True
        self._compile0 = self._compile_seen = compile_seconds()
        if self._hushed:
            _hush(1)
        super().__init__(*args, disable=disable, **kwargs)

    def update(self, n: float | None = 1) -> bool | None:
        """As :meth:`tqdm.tqdm.update`, the interval since the last one shortened by the
        compilation it held (so the smoothed rate never sees it)."""
        c = compile_seconds()
        if c > self._compile_seen and not self.disable:
            self.last_print_t += c - self._compile_seen
        self._compile_seen = c
        result: bool | None = super().update(n)
        return result

    @property
    def format_dict(self) -> dict[str, Any]:
        """As tqdm's, with an unsmoothed rate counted over the time not spent compiling."""
        d: dict[str, Any] = super().format_dict
        work = d["elapsed"] - (self._compile_seen - self._compile0)
        if d["rate"] is None and d["n"] > d["initial"] and 0 < work < d["elapsed"]:
            d["rate"] = (d["n"] - d["initial"]) / work
        return d

    def close(self) -> None:
        """As :meth:`tqdm.tqdm.close`; a quiet bar's silence ends here."""
        if self._hushed:
            self._hushed = False
            _hush(-1)
        super().close()


def progress(total: int | None = None, desc: str = "", unit: str = "it", *,
             disable: bool = False, delay: float = 1.0, leave: bool = False,
             **kwargs: Any) -> Any:
    """A progress bar that appears only if its phase lasts longer than ``delay`` seconds.

    Parameters
    ----------
    total, desc, unit
        As in :class:`tqdm.tqdm`.
    disable
        No bar at all (``quiet=True``). Otherwise a bar is shown where stderr is a terminal
        (or in a notebook), not in logs and pipes (tqdm's ``disable=None``).
    delay
        Seconds before the bar is first shown (so short phases print nothing).
    leave
        Keep the finished bar on the terminal.
    **kwargs
        Passed to :class:`tqdm.tqdm`.
    """
    return _Bar(total=total, desc=desc, unit=unit, disable=True if disable else None,
                 delay=delay, leave=leave, dynamic_ncols=True, **kwargs)
