"""The package's type hints hold (it ships py.typed, so they are a promise to its users): mypy,
with the configuration in pyproject.toml, finds no error. Skipped where mypy is not installed
(it comes with the ``dev`` extra, not with ``test``)."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_mypy_finds_no_error_in_the_package(monkeypatch):
    api = pytest.importorskip("mypy.api")
    # mypy finds the package from the working directory: the repository's, not an installed copy
    monkeypatch.chdir(ROOT)
    out, err, status = api.run(["--config-file", str(ROOT / "pyproject.toml")])
    assert status == 0, f"mypy found errors:\n{out}{err}"
    # and it checked every module of the package, not an empty selection
    n_modules = len(list((ROOT / "lmcontrol").rglob("*.py")))
    assert out.strip() == f"Success: no issues found in {n_modules} source files", out
