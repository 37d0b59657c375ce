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
