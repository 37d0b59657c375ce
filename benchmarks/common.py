"""Helpers the benchmark scripts share (run them as ``python benchmarks/<script>.py``)."""

from __future__ import annotations

import csv
import os
import platform
import resource
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def write_csv(rows: list[dict], path: Path, fields: list[str] | tuple[str, ...] | None = None
              ) -> Path:
    """Write ``rows`` as CSV to ``path`` (folders created): the columns ``fields`` (default the
    first row's keys), a key a row lacks left empty, a key not among them left out."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(fields or rows[0]), restval="",
                           extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    return path


def machine() -> str:
    """A line on the machine and its load, for every benchmark's first line."""
    return (f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
            f"load average {os.getloadavg()[0]:.2f}")


def reset_peak_rss() -> bool:
    """Reset this process's peak resident memory (Linux ``clear_refs``); False where it cannot."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def _status_mib(key: str) -> float | None:
    """The ``key`` line of ``/proc/self/status`` in MiB (None off Linux or without it)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def rss_mib() -> float:
    """This process's resident memory now, in MiB (Linux; 0 elsewhere)."""
    now = _status_mib("VmRSS")
    return 0.0 if now is None else now


def peak_rss_mib() -> float:
    """This process's peak resident memory in MiB since start (or since :func:`reset_peak_rss`)."""
    peak = _status_mib("VmHWM")
    if peak is not None:
        return peak
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
