"""The package layout keeps its promises: imports flow one way, the kernel needs no solver,
and the public names of ``shared/API.md`` import."""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import lmcontrol as lmc

ROOT = Path(lmc.__file__).parent

#: Layers in the order imports may flow (a module may import its own layer and those before).
#: The file container (lmcontrol.io.container: atomic writes, JSON, .npy zips, checksums) and
#: the formats built on it (lmcontrol.io.model_file, .chunked, .solution_file) know the files,
#: not the classes: they import only each other, errors and numpy, so they sit at the bottom
#: and the data classes call them (model.save, Solution.load). The package lmcontrol.io itself
#: (its save_model, load_chunked, ... over the classes) sits above the classes it calls.
LAYERS = [
    ("lmcontrol.errors", "lmcontrol.status", "lmcontrol.validation", "lmcontrol.io.container",
     "lmcontrol.io.model_file", "lmcontrol.io.chunked", "lmcontrol.io.solution_file",
     "lmcontrol.progress", "lmcontrol.kernels", "lmcontrol.versions"),
    ("lmcontrol.model", "lmcontrol.systems"),
    ("lmcontrol.mdp",),
    ("lmcontrol.solution", "lmcontrol.lp", "lmcontrol.solvers"),
    ("lmcontrol.io",),
    ("lmcontrol.control", "lmcontrol.simulate", "lmcontrol.plotting"),
    ("lmcontrol.adaptive",),  # solves, simulates and rebuilds: above all it drives
    ("lmcontrol.apps",),
]
HEAVY = ("cvxpy", "highspy", "pandas", "matplotlib", "ortools", "clarabel", "osqp", "scs")


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _layer(name: str) -> int | None:
    for k, prefixes in enumerate(LAYERS):
        if any(name == p or name.startswith(p + ".") for p in prefixes):
            return k
    return None


def _imports(path: Path) -> list[tuple[str, list[str], int]]:
    """(module imported, names imported, line) for every import in the file, resolved."""
    mod = _module_name(path)
    return _imports_in(path.read_text(), mod, path.name == "__init__.py")


def _imports_in(source: str, mod: str, is_package: bool) -> list[tuple[str, list[str], int]]:
    """:func:`_imports` of ``source`` as the text of module ``mod``."""
    package = mod if is_package else mod.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(source)):  # every import, deferred ones too
        if isinstance(node, ast.Import):
            for a in node.names:
                out.append((a.name, [], node.lineno))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.append((target, [a.name for a in node.names], node.lineno))
    return out


def _deferred_lines(path: Path) -> set[int]:
    """The lines of the imports made inside a function (when it is called, not at import)."""
    lines = set()
    for fn in ast.walk(ast.parse(path.read_text())):
        if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
            lines |= {n.lineno for n in ast.walk(fn) if isinstance(n, ast.Import | ast.ImportFrom)}
    return lines


MODULES = sorted(p for p in ROOT.rglob("*.py"))


def _layer_violations(me: str, imports: list[tuple[str, list[str], int]]) -> list[str]:
    """The imports of module ``me`` that flow the wrong way: from a later layer, of a heavy
    package into the kernel, or from no layer at all. Only ``lmcontrol.__version__`` may be
    read from the package top; ``from .. import plotting`` is an import of lmcontrol.plotting
    like any other (issue 20: the top used to be exempt as a whole)."""
    mine = _layer(me)
    if mine is None:
        return [f"{me} is in no layer of the data flow"]
    out = []
    for target, names, line in imports:
        if not target.startswith("lmcontrol"):
            if mine <= 2 and me.split(".")[1] in ("model", "mdp", "errors", "status",
                                                    "validation", "io", "kernels"):
                if target.split(".")[0] in HEAVY:
                    out.append(f"{me}:{line} imports {target}")
            continue
        for full in [f"{target}.{n}" for n in names] or [target]:
            if full == "lmcontrol.__version__":
                continue  # the package's own version string
            if full == "lmcontrol":  # the curated top re-exports everything: the top layer
                full, theirs = "lmcontrol (the package top)", len(LAYERS) - 1
                if theirs > mine:
                    out.append(f"{me}:{line} imports {full} from a later layer")
                continue
            theirs = _layer(full)
            if theirs is None and target != "lmcontrol":
                theirs = _layer(target)
            if theirs is None or theirs > mine:
                out.append(f"{me}:{line} imports {full} from a later layer")
    return out


@pytest.mark.parametrize("path", MODULES, ids=lambda p: _module_name(p))
def test_imports_flow_one_way(path: Path) -> None:
    me = _module_name(path)
    if me in ("lmcontrol", "lmcontrol.__main__"):
        return  # the curated re-exports and the entry point sit on top of everything
    assert not _layer_violations(me, _imports(path))


def test_the_layer_rule_fails_on_a_planted_upward_import() -> None:
    """A kernel module importing plotting through the package top, the apps, or a heavy
    package is caught; its version string and its own layer are not."""
    planted = ("from .. import plotting\n"
               "from ..apps import cli\n"
               "import matplotlib\n"
               "from .. import __version__\n"
               "from .restricted import RestrictedMDP\n"
               "from .. import errors\n"
               "import lmcontrol\n")
    found = _layer_violations("lmcontrol.mdp.planted",
                              _imports_in(planted, "lmcontrol.mdp.planted", False))
    assert found == ["lmcontrol.mdp.planted:1 imports lmcontrol.plotting from a later layer",
                     "lmcontrol.mdp.planted:2 imports lmcontrol.apps.cli from a later layer",
                     "lmcontrol.mdp.planted:3 imports matplotlib",
                     "lmcontrol.mdp.planted:7 imports lmcontrol (the package top) from a later "
                     "layer"]


@pytest.mark.parametrize("path", MODULES, ids=lambda p: _module_name(p))
def test_no_private_names_across_packages(path: Path) -> None:
    me = _module_name(path)
    my_pkg = me if path.name == "__init__.py" else me.rpartition(".")[0]
    for target, names, line in _imports(path):
        if not target.startswith("lmcontrol"):
            continue
        target_pkg = target if (ROOT.parent / target.replace(".", "/") / "__init__.py").exists() \
            else target.rpartition(".")[0]
        private = [n for n in names if n.startswith("_") and n != "__version__"]
        private += [p for p in target.split(".") if p.startswith("_") and p != "__init__"]
        if private and target_pkg != my_pkg:
            pytest.fail(f"{me}:{line} reaches into {target} for {private}")


# ---------------------------------------------------------------------- import circles
#: Circles that close only through an import inside a function, each one that issue 20 is
#: removing. (The persistence pairs, model.transfer <-> io.model_file and solution <->
#: io.solution_file, went when the formats stopped importing the classes they store.)
DEFERRED_CIRCLES = [
]


def _import_graph(deferred: bool) -> dict[str, set[str]]:
    """Each lmcontrol module -> the lmcontrol modules it imports (``from pkg import mod`` is an
    import of ``mod``): at import time (module level, outside ``if TYPE_CHECKING:``) or, with
    ``deferred``, also inside functions."""
    names = {_module_name(p) for p in MODULES}
    graph: dict[str, set[str]] = {}
    for path in MODULES:
        me = _module_name(path)
        tree = ast.parse(path.read_text())
        typing_only = {n.lineno for node in ast.walk(tree) if isinstance(node, ast.If)
                       and "TYPE_CHECKING" in ast.unparse(node.test)
                       for n in ast.walk(node) if isinstance(n, ast.Import | ast.ImportFrom)}
        skip = typing_only | (set() if deferred else _deferred_lines(path))
        graph[me] = set()
        for target, imported, line in _imports(path):
            if line in skip or not target.startswith("lmcontrol"):
                continue
            for mod in [f"{target}.{n}" for n in imported if f"{target}.{n}" in names] or [
                    target]:
                while mod not in names:
                    mod = mod.rpartition(".")[0]
                if mod != me:
                    graph[me].add(mod)
    return graph


def _circles(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while not comp or v not in comp:
                comp.add(stack.pop())
            if len(comp) > 1:
                out.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_circle_finder_finds_a_planted_circle() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _circles(graph) == [{"a", "b", "c"}]
    assert _circles({"a": {"b"}, "b": set()}) == []


def test_no_import_circle_at_import_time() -> None:
    assert _circles(_import_graph(deferred=False)) == []


def test_every_deferred_circle_is_a_known_one() -> None:
    """Counting the imports inside functions too, the only circles are the listed ones (those
    that issue 20 is removing)."""
    unknown = [c for c in _circles(_import_graph(deferred=True)) if c not in DEFERRED_CIRCLES]
    assert not unknown, f"new import circles: {unknown}"


def test_public_names_of_the_api_import() -> None:
    import lmcontrol.mdp  # noqa: F401

    for name in ("systems", "discretize", "TransferModel", "lp", "available_solvers", "solve",
                 "compare", "gamma_max", "GammaMax", "Solution", "controller", "simulate",
                 "SimulationResult", "trajectory", "BoxGrid", "certify", "certify_policy",
                 "Certificate", "errors", "mdp", "Status", "plotting"):
        assert getattr(lmc, name) is not None, name
    assert callable(lmc.systems.cart_pendulum)
    assert callable(lmc.lp.measure_lp) and callable(lmc.lp.value_lp)
    assert callable(lmc.TransferModel.from_matrices) and callable(lmc.TransferModel.load)
    assert isinstance(lmc.__version__, str) and lmc.__version__[0].isdigit()


NO_HEAVY = textwrap.dedent("""
    import sys
    for name in {heavy!r}:
        sys.modules[name] = None  # unimportable
    import numpy as np
    import lmcontrol as lmc
    from lmcontrol.errors import MissingExtraError, SolverNotAvailableError
    system = lmc.systems.cart_pendulum(substeps=2)
    model = lmc.discretize(system, boxes=(10, 10), samples_per_box=3, quiet=True)
    sol = lmc.solve(model, 1.05, solver="pi")
    assert sol.status == "optimal" and sol.certificate.ok, sol.summary()
    assert lmc.certify_policy(model, sol.policy, 1.05).ok
    gm = lmc.gamma_max(model)
    assert gm.lower_verified and gm.upper_verified and gm.lower > 1.05
    names = lmc.available_solvers()
    assert "pi" in names and "vi" in names, names
    for name in ("highs", "clarabel", "osqp", "scs", "scipy", "highspy", "highspy-ipm"):
        assert name not in names, name
        try:
            lmc.solve(model, 1.05, solver=name)
        except SolverNotAvailableError as e:
            assert "pip install" in str(e), str(e)
        else:
            raise AssertionError(name + " ran without its package")
    try:
        lmc.lp.measure_lp(model)
    except MissingExtraError as e:
        assert "pip install" in str(e)
    else:
        raise AssertionError("lmc.lp imported without cvxpy")
    for name in {heavy!r}:
        assert sys.modules[name] is None, name + " was imported"
    print("OK")
""")


def test_kernel_works_without_cvxpy_highspy_pandas_matplotlib() -> None:
    heavy = ["cvxpy", "highspy", "pandas", "matplotlib", "matplotlib.pyplot", "ortools"]
    res = subprocess.run([sys.executable, "-c", NO_HEAVY.format(heavy=heavy)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.strip().endswith("OK")


def test_certificate_and_policy_iteration_agree_near_gamma_max() -> None:
    """Within 1e-6 of gamma_max, the two share one evaluation and so agree to the last bit."""
    model = lmc.discretize(lmc.systems.cart_pendulum(substeps=2), boxes=(12, 12),
                           samples_per_box=3, quiet=True)
    gm = lmc.gamma_max(model, tol=1e-9)
    assert gm.lower_verified and gm.converged
    keep = model.nontarget
    for rel in (1e-6, 1e-7):
        gamma = gm.lower * (1 - rel)
        sol = lmc.solve(model, gamma, "pi")
        # every float check passes; the rigorous bound is proved but wide this close to
        # gamma_max, so the status may be optimal_inaccurate (its only failure)
        assert sol.status in ("optimal", "optimal_inaccurate"), sol.summary()
        assert set(sol.certificate.failures) <= {"verified_bound"}, sol.summary()
        assert sol.certificate.bound.verified
        cert = lmc.certify_policy(model, sol.policy, gamma)
        assert cert.ok, cert.summary()
        assert cert.policy_objective == sol.certificate.policy_objective
        assert np.array_equal(cert.mu, sol.mu[keep])
        assert cert.spectral_radius_bound == sol.certificate.spectral_radius_bound < 1
