"""``lmc.show_versions()`` and the documented module path ``lmcontrol.systems`` (issue 22,
items 4 and 8)."""

from __future__ import annotations

import importlib
import importlib.metadata
import subprocess
import sys

import lmcontrol as lmc


def test_show_versions_prints_every_distribution_with_its_installed_version(capsys):
    found = lmc.show_versions()
    out = capsys.readouterr().out.splitlines()
    assert len(out) == len(found) and found["python"] == sys.version.split()[0]
    for name in lmc.versions.DISTRIBUTIONS:
        try:
            expected = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            expected = None
        assert found[name] == expected, name
        line = next(row for row in out if row.split()[0] == name)
        assert line.split()[-1] == (expected or "installed")  # "... not installed"
    assert found["numpy"] is not None and found["lmcontrol"] == lmc.__version__


def test_show_versions_imports_nothing():
    """Reading metadata only: the optional solvers are not imported by it."""
    code = ("import sys, lmcontrol; before = set(sys.modules); lmcontrol.show_versions(); "
            "new = set(sys.modules) - before; "
            "print(sorted(n for n in new if n.split('.')[0] in ('cvxpy', 'matplotlib', "
            "'pandas', 'ortools', 'distributed', 'control')))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert res.stdout.strip().splitlines()[-1] == "[]"


def test_lmcontrol_systems_imports_by_its_documented_path():
    module = importlib.import_module("lmcontrol.systems")
    from lmcontrol.systems import cart_pendulum, cart_pole_4d

    assert module is lmc.systems
    assert cart_pendulum is lmc.model.systems.cart_pendulum
    assert cart_pole_4d is lmc.model.systems.cart_pole_4d
    assert set(module.__all__) == set(lmc.model.systems.__all__)
    res = subprocess.run([sys.executable, "-c",
                          "from lmcontrol.systems import cart_pendulum; print(cart_pendulum)"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_a_solve_reads_its_backend_version_from_the_metadata_once(monkeypatch):
    """Every solution records its backend's version; the lookup is cached per process
    (``distribution_version``), while ``versions()`` reads the metadata afresh each time."""
    import importlib.metadata

    import numpy as np

    from lmcontrol import versions as v

    calls: list[str] = []
    real = importlib.metadata.version

    def counted(name):
        calls.append(name)
        return real(name)

    monkeypatch.setattr(importlib.metadata, "version", counted)
    v.distribution_version.cache_clear()
    P = np.array([[1.0, 0.0], [0.5, 0.5]])
    model = lmc.TransferModel.from_matrices([P], np.ones((1, 2)), [0])
    first = lmc.solve(model, 1.0, "pi")
    after_first = len(calls)
    second = lmc.solve(model, 1.0, "pi")
    assert after_first >= 1 and len(calls) == after_first  # cached: no second lookup
    assert first.version == second.version
    assert first.version.startswith(f"lmcontrol {real('lmcontrol')} (scipy {real('scipy')})")
    v.versions()
    v.versions()
    assert calls.count("numpy") == 2  # versions() is not cached
