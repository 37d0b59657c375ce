"""``lmc.show_versions()``: what a bug report needs to say about this installation.

The versions are read from the installed distributions' metadata (``importlib.metadata``), so
nothing is imported: an optional package that is absent is listed as not installed.
"""

from __future__ import annotations

import importlib.metadata
import platform
import sys

__all__ = ["DISTRIBUTIONS", "versions", "show_versions"]

#: The distributions lmcontrol runs on (core first, then the optional extras).
DISTRIBUTIONS = ("lmcontrol", "numpy", "scipy", "numba", "llvmlite", "cvxpy", "highspy",
                 "clarabel", "osqp", "scs", "pandas", "matplotlib", "tqdm", "ortools",
                 "distributed", "control", "mdpsolver")


def versions() -> dict[str, str | None]:
    """``{name: version}`` for Python, the platform and every distribution of
    :data:`DISTRIBUTIONS` (None where it is not installed)."""
    out: dict[str, str | None] = {"python": sys.version.split()[0],
                                  "platform": platform.platform()}
    for name in DISTRIBUTIONS:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def show_versions() -> dict[str, str | None]:
    """Print the versions of lmcontrol, Python, the platform and lmcontrol's dependencies, one
    per line (paste them into a bug report); return them as :func:`versions` does."""
    found = versions()
    width = max(len(k) for k in found)
    for name, version in found.items():
        print(f"{name:<{width}}  {version if version is not None else 'not installed'}")
    return found
