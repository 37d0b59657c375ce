"""Progress bars: one tqdm bar factory for every phase that can take more than about a second.

:func:`progress` returns a :class:`tqdm.auto.tqdm` bar: an ipywidgets bar in a notebook where
ipywidgets is installed, a text bar on stderr everywhere else. Importing :mod:`tqdm.auto` in a
notebook kernel without ipywidgets makes tqdm warn "IProgress not found" (at import, so even a
disabled bar did); this module imports it once with that warning silenced, and every later
``from tqdm.auto import tqdm`` in lmcontrol reuses that import. ``import lmcontrol`` imports this
module first, so the warning never appears, whatever ``quiet`` says.
"""

from __future__ import annotations

import warnings
from typing import Any

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # TqdmWarning "IProgress not found", TqdmExperimentalWarning
    from tqdm.auto import tqdm as _tqdm

__all__ = ["progress"]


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
    return _tqdm(total=total, desc=desc, unit=unit, disable=True if disable else None,
                 delay=delay, leave=leave, dynamic_ncols=True, **kwargs)
