"""``lmc.show_versions()``: what a bug report needs to say about this installation.

The versions are read from the installed distributions' metadata (``importlib.metadata``), so
nothing is imported: an optional package that is absent is listed as not installed.
"""

from __future__ import annotations

import functools
import importlib.metadata
import platform
import sys

__all__ = ["DISTRIBUTIONS", "versions", "show_versions", "distribution_version"]

#: The distributions lmcontrol runs on (core first, then the optional extras).
DISTRIBUTIONS = ("lmcontrol", "numpy", "scipy", "numba", "llvmlite", "cvxpy", "highspy",
                 "clarabel", "osqp", "scs", "pandas", "matplotlib", "tqdm", "ortools",
                 "distributed", "control", "mdpsolver")


@functools.cache
def distribution_version(name: str) -> str | None:
    """The installed version of distribution ``name`` (None where it is not installed), read
    from its metadata once per process: every solution records its backend's version, and the
    lookup would otherwise be repeated on every solve."""
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def versions() -> dict[str, str | None]:
    """``{name: version}`` for Python, the platform and every distribution of
    :data:`DISTRIBUTIONS` (None where it is not installed)."""
    out: dict[str, str | None] = {"python": sys.version.split()[0],
                                  "platform": platform.platform()}
    for name in DISTRIBUTIONS:  # read afresh: a bug report shows what is installed now
        out[name] = distribution_version.__wrapped__(name)
    return out


def show_versions() -> dict[str, str | None]:
    """Print the versions of lmcontrol, Python, the platform and lmcontrol's dependencies, one
    per line (paste them into a bug report); return them as :func:`versions` does."""
    found = versions()
    width = max(len(k) for k in found)
    for name, version in found.items():
        print(f"{name:<{width}}  {version if version is not None else 'not installed'}")
    return found
