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
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from types import TracebackType
from typing import Any, TextIO

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # TqdmWarning "IProgress not found", TqdmExperimentalWarning
    from tqdm.auto import tqdm as _tqdm

__all__ = ["progress", "quiet", "notice", "add_compile_seconds", "compile_seconds", "Heartbeat",
           "format_seconds"]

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


def format_seconds(seconds: float) -> str:
    """A wall time as printed by lmcontrol: fixed three decimals (``0.091``, ``38.204``), so
    that a column of times aligns on its decimal point."""
    return f"{float(seconds):.3f}"


class Heartbeat:
    """Say on ``stream`` (stderr) that ``label`` runs and, when it ends, how long it took.

    ``with Heartbeat("highs (primal)") as beat: ...; beat.outcome = "optimal"`` prints
    ``highs (primal) ...`` when the block starts (where no bar can be drawn) and
    ``highs (primal): optimal, 12.345 s`` when it ends (``interrupted`` or the exception's
    name when it raised). On a terminal, a bar ``highs (primal): 00:12 elapsed`` (from
    :func:`progress`) counts the seconds in between, refreshed every ``every`` seconds by a
    background thread and removed at the end.

    Parameters
    ----------
    label
        What runs, e.g. ``"highs (primal)"``.
    quiet
        Print nothing.
    bar
        Draw the bar where ``stream`` is a terminal (off while a backend prints itself).
    stream
        Where to write (default :data:`sys.stderr`, looked up when the block starts).
    lines
        Print the start and end lines where no bar is drawn (the command line's heartbeat);
        False: the bar only (a library call's, silent in logs and pipes).
    every
        Seconds between two refreshes of the bar, and before it first appears.
    """

    def __init__(self, label: str, *, quiet: bool = False, bar: bool = True,
                 stream: TextIO | None = None, every: float = 1.0, lines: bool = True) -> None:
        self.label, self.quiet, self.every = label, bool(quiet), float(every)
        self.lines = bool(lines)
        self._want_bar, self._stream = bool(bar), stream
        self.outcome = ""
        self.elapsed = 0.0
        self._t0 = 0.0
        self._bar: Any = None
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None

    def __enter__(self) -> Heartbeat:
        self._t0 = time.perf_counter()
        if self.quiet:
            return self
        out = self._out()
        self._bar = progress(total=None, desc=self.label, unit="s", file=out,
                             disable=not self._want_bar, delay=self.every,
                             bar_format="{desc}: {elapsed} elapsed")
        if self._bar.disable:
            if self.lines:
                print(f"{self.label} ...", file=out, flush=True)
        else:
            self._ticker = threading.Thread(target=self._tick, daemon=True)
            self._ticker.start()
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 trace: TracebackType | None) -> None:
        self.elapsed = time.perf_counter() - self._t0
        if self.quiet:
            return
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join()
        self._bar.close()
        if kind is not None:
            self.outcome = "interrupted" if issubclass(kind, KeyboardInterrupt) else kind.__name__
        if not self.lines and self._ticker is None:
            return
        what = f"{self.outcome}, " if self.outcome else ""
        print(f"{self.label}: {what}{format_seconds(self.elapsed)} s", file=self._out(),
              flush=True)

    def _out(self) -> TextIO:
        return sys.stderr if self._stream is None else self._stream

    def _tick(self) -> None:
        while not self._stop.wait(self.every):
            self._bar.update(0)  # redraws the elapsed time (and lets close clear it)
