"""The README's example runs as written (on a smaller grid)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

README = Path(__file__).parent.parent / "README.md"


def test_the_readme_example_runs(tmp_path, monkeypatch):
    text = README.read_text()
    start = text.index("## What it does")
    code = re.search(r"```python\n(.*?)```", text[start:], re.S).group(1)
    small = code.replace("boxes=(70, 70)", "boxes=(12, 12)").replace("samples_per_box=10",
                                                                     "samples_per_box=3")
    small = small.replace("samples_per_box=8", "samples_per_box=2")
    assert small != code, "the README's example changed: update this test's substitutions"
    monkeypatch.chdir(tmp_path)
    env: dict = {}
    exec(compile(small, str(README), "exec"), env)
    assert env["u"].shape == (2, 1) and np.all(np.abs(env["u"]) <= 80)
    assert (tmp_path / "sol.lmc").is_file() and env["res"].ok


def test_the_readme_own_system_example_runs(tmp_path, monkeypatch):
    text = README.read_text()
    start = text.index("## Your own system")
    code = re.search(r"```python\n(.*?)```", text[start:], re.S).group(1)
    small = code.replace("samples_per_box=6", "samples_per_box=3").replace(
        "samples_per_box=2, steps=100", "samples_per_box=1, steps=60")
    assert small != code, "the README's example changed: update this test's substitutions"
    monkeypatch.chdir(tmp_path)
    env: dict = {}
    exec(compile(small, str(README), "exec"), env)
    assert env["res"].ok and env["sim"].attracted_fraction > 0.95
    assert (env["ax"].get_xlabel(), env["ax"].get_ylabel()) == ("x [m]", "v [m/s]")
