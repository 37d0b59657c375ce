"""The exception hierarchy of lmcontrol.

Every error lmcontrol raises derives from :class:`LmcontrolError`, so ``except
lmc.errors.LmcontrolError`` catches all of them. Bad input raises :class:`InputError`, which is
also a :class:`ValueError`; its message names the argument, the value seen and the fix.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "LmcontrolError",
    "InputError",
    "MemoryBudgetError",
    "ModelFileError",
    "SolutionFileError",
    "SolverError",
    "SolverNotAvailableError",
    "MissingExtraError",
    "ClusterError",
]


class LmcontrolError(Exception):
    """Base class of every exception raised by lmcontrol."""


class InputError(LmcontrolError, ValueError):
    """An argument has the wrong shape, type or value.

    Parameters
    ----------
    argument
        Name of the offending argument (as the user wrote it).
    value
        What was seen (shortened in the message).
    fix
        What the user should do instead.
    """

    def __init__(self, argument: str, value: Any, fix: str, problem: str | None = None):
        self.argument = argument
        self.value = value
        self.fix = fix
        shown = _short(value)
        head = f"invalid `{argument}`"
        if problem:
            head += f": {problem}"
        super().__init__(f"{head} (got {shown}). {fix}")


class MemoryBudgetError(InputError, MemoryError):
    """A computation would need more memory than lmcontrol allows itself (checked before it
    allocates); the message gives the estimate, the limit and the remedy."""


class ModelFileError(LmcontrolError, OSError):
    """A saved model file is missing, truncated, corrupted or of an unknown format."""


class SolutionFileError(LmcontrolError, OSError):
    """A saved solution file is missing, truncated, corrupted or of an unknown format."""


class SolverError(LmcontrolError, RuntimeError):
    """A solver backend failed in a way that is not a statement about the problem.

    The original exception, when there is one, is attached as ``__cause__``.
    """


class SolverNotAvailableError(SolverError):
    """The requested solver is unknown or its package is not installed."""


class MissingExtraError(LmcontrolError, ImportError):
    """A dependency is missing; the message gives the exact ``pip install``.

    ``extra`` names the lmcontrol extra that installs it; None for a core dependency that is
    absent (a broken install).
    """

    def __init__(self, package: str, extra: str | None = None):
        self.package = package
        self.extra = extra
        if extra:
            hint = f"pip install 'lmcontrol[{extra}]'"
            what = "the optional package"
        else:
            hint = f"pip install {package} (a core dependency of lmcontrol)"
            what = "the package"
        super().__init__(f"this feature needs {what} `{package}`; install it with: {hint}")


class ClusterError(LmcontrolError, RuntimeError):
    """The Dask cluster of a distributed build (``discretize(..., client=...)``) failed to run
    it: a worker died, tasks were cancelled or lost, or the client lost its scheduler. The
    message names ``client`` and the fix; the Dask exception is attached as ``__cause__``.
    """


def _short(value: Any, limit: int = 80) -> str:
    try:
        import numpy as np

        if isinstance(value, np.ndarray):
            text = f"array of shape {value.shape}, dtype {value.dtype}"
            return text
    except Exception:  # pragma: no cover - numpy is a hard dependency
        pass
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
