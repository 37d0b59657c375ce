"""Digests of what a run reports and draws, for the before/after identity tests
(tests/test_identity.py, tests/test_cli.py): the numbers of the paper's table and every drawn
line, image and collection of every figure with its colour limits, and every legend's
entries, hashed exactly (hex floats, no rounding)."""

from __future__ import annotations

import hashlib
import json
from typing import Any

import numpy as np


def _h(*arrays: Any) -> str:
    sha = hashlib.sha256()
    for a in arrays:
        arr = np.ma.filled(np.ma.asarray(a, dtype=float), np.nan)
        sha.update(str(arr.shape).encode())
        sha.update(np.ascontiguousarray(arr).tobytes())
    return sha.hexdigest()[:16]


def _limits(artist: Any) -> str:
    """`` kind vmin vmax`` (the norm's class, hex limits; a power norm's exponent too) of a
    colour-mapped artist, ``""`` for one without."""
    norm = getattr(artist, "norm", None)
    if getattr(artist, "get_array", lambda: None)() is None or norm is None \
            or not norm.scaled():
        return ""
    kind = type(norm).__name__ + (f"({float(norm.gamma).hex()})" if hasattr(norm, "gamma")
                                  else "")
    return f" {kind} {float(norm.vmin).hex()} {float(norm.vmax).hex()}"


def axes_digest(ax: Any) -> list[str]:
    """One digest per drawn artist of ``ax``: lines (x, y), images (array and colour limits),
    collections (offsets, colour values and colour limits), patches (their path's vertices),
    in drawing order; then the legend's entries (its texts, hashed), where there is one."""
    out = [f"line {_h(*line.get_data())}" for line in ax.get_lines()]
    out += [f"image {_h(im.get_array())}{_limits(im)}" for im in ax.get_images()]
    for c in ax.collections:
        arr = c.get_array()
        out.append(f"collection {_h(c.get_offsets(), [] if arr is None else arr)}"
                   f"{_limits(c)}")
    out += [f"patch {_h(p.get_path().vertices)}" for p in ax.patches]
    legend = ax.get_legend()
    if legend is not None:
        texts = json.dumps([t.get_text() for t in legend.get_texts()])
        out.append(f"legend {hashlib.sha256(texts.encode()).hexdigest()[:16]}")
    return out


def figure_digest(drawn: dict[str, Any]) -> dict[str, list[list[str]]]:
    """``stem -> [axes_digest(ax) for ax in its axes]`` for figures kept by stem."""
    return {stem: [axes_digest(ax) for ax in axes] for stem, axes in sorted(drawn.items())}


def report_digest(report: dict[str, Any]) -> str:
    """The paper's table: per case its gamma, solver, status, objective, certificate and
    attracted fractions (exact), hashed."""
    rows = [[c["case"], float(c["gamma"]).hex(), c["solver"], c["status"],
             float(c["objective"]).hex(), bool(c["certificate_ok"]),
             float(c["attracted_fraction"]).hex(), c.get("attracted_fraction_exit_rule")]
            for c in report["cases"]]
    return hashlib.sha256(json.dumps(rows, sort_keys=True).encode()).hexdigest()
