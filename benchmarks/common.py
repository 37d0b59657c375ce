"""Helpers the benchmark scripts share (run them as ``python benchmarks/<script>.py``)."""

from __future__ import annotations

import csv
import os
import platform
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
