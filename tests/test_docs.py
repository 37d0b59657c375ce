"""The documentation builds with warnings as errors, and every example in it runs.

One HTML build (``python -m sphinx -W -b html``, the README's command) and one doctest build on
the same doctrees run once per session; the tests below read what they produced. The guide's
Python examples are ``testcode`` blocks (run by the doctest builder), its shell examples
``console`` blocks (run here, on small grids), and nothing else in the guide may look like code.
"""

from __future__ import annotations

import html
import importlib
import importlib.util
import os
import re
import shlex
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import pytest
from docs_text import console_lines

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
NEEDED = ["sphinx", "furo", "numpydoc", "myst_nb", "sphinxarg", "sphinx-mathjax-offline",
          "matplotlib"]
MISSING = [m for m in NEEDED if importlib.util.find_spec(m) is None]

pytestmark = pytest.mark.skipif(
    bool(MISSING), reason=f"the docs build needs {', '.join(MISSING)}: "
                          "python -m pip install -e '.[docs]'")

#: The names of ../shared/API.md, the public surface users rely on: each must have an API page.
API_NAMES = [
    "lmcontrol.systems.cart_pendulum", "lmcontrol.systems.cart_pole_4d",
    "lmcontrol.discretize", "lmcontrol.TransferModel",
    "lmcontrol.TransferModel.P", "lmcontrol.TransferModel.G", "lmcontrol.TransferModel.target",
    "lmcontrol.TransferModel.m", "lmcontrol.TransferModel.controls",
    "lmcontrol.TransferModel.grid", "lmcontrol.TransferModel.from_matrices",
    "lmcontrol.TransferModel.save", "lmcontrol.TransferModel.load",
    "lmcontrol.BoxGrid", "lmcontrol.BoxGrid.index", "lmcontrol.BoxGrid.centers",
    "lmcontrol.BoxGrid.volumes",
    "lmcontrol.lp", "lmcontrol.lp.measure_lp", "lmcontrol.lp.value_lp",
    "lmcontrol.lp.MeasureLP.problem", "lmcontrol.lp.MeasureLP.theta",
    "lmcontrol.lp.MeasureLP.constraints", "lmcontrol.lp.ValueLP.problem",
    "lmcontrol.lp.ValueLP.V", "lmcontrol.lp.ValueLP.constraints",
    "lmcontrol.available_solvers", "lmcontrol.solve", "lmcontrol.Solution",
    "lmcontrol.Solution.status", "lmcontrol.Solution.objective", "lmcontrol.Solution.V",
    "lmcontrol.Solution.theta", "lmcontrol.Solution.policy", "lmcontrol.Solution.times",
    "lmcontrol.Solution.certificate", "lmcontrol.Certificate.ok",
    "lmcontrol.Solution.save", "lmcontrol.Solution.load",
    "lmcontrol.compare", "lmcontrol.gamma_max", "lmcontrol.GammaMax",
    "lmcontrol.GammaMax.value", "lmcontrol.GammaMax.lower", "lmcontrol.GammaMax.upper",
    "lmcontrol.controller", "lmcontrol.mdp", "lmcontrol.simulate", "lmcontrol.SimulationResult",
    "lmcontrol.SimulationResult.attracted_fraction", "lmcontrol.Status",
    "lmcontrol.show_versions", "lmcontrol.systems.from_python_control", "lmcontrol.adapt",
]
#: API.md names that the package does not have yet (other issues add them). Each gets its page
#: automatically once it exists (the API pages are generated from ``__all__``); until then it
#: must be absent from the package, not merely undocumented.
PENDING: set[str] = set()  # every API.md name exists (lmcontrol.adapt: issue 23)
#: Console lines of the guide that are not examples: installing and building the docs.
NOT_RUN = ("python -m pip install", "python -m sphinx")


def _sphinx(builder: str, out: Path, doctrees: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    cmd = [sys.executable, "-m", "sphinx", "-W", "-q", "-b", builder, "-d", str(doctrees),
           str(DOCS), str(out)]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="session")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    out = tmp_path_factory.mktemp("docs")
    html = _sphinx("html", out / "html", out / "doctrees")
    doctest = _sphinx("doctest", out / "doctest", out / "doctrees") if html.returncode == 0 \
        else None
    return {"out": out, "html": html, "doctest": doctest}


def _docs_module(name: str):  # noqa: ANN202
    sys.path.insert(0, str(DOCS))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(DOCS))


def test_html_builds_with_warnings_as_errors(built: dict) -> None:
    proc = built["html"]
    assert proc.returncode == 0, f"sphinx -W -b html failed:\n{proc.stdout}\n{proc.stderr}"
    assert (built["out"] / "html" / "index.html").is_file()


def test_every_guide_example_passes_its_doctest(built: dict) -> None:
    proc = built["doctest"]
    assert proc is not None, "the HTML build failed first"
    report = (built["out"] / "doctest" / "output.txt").read_text()
    assert proc.returncode == 0, f"doctests failed:\n{report}\n{proc.stderr}"
    ran = sum(int(n) for n in re.findall(r"^(\d+) tests in \d+ items\.$", report, re.M))
    written = sum(p.read_text().count(".. testcode::") for p in _guide_sources())
    assert ran == written > 0, f"{ran} doctest examples ran, the guide has {written}:\n{report}"
    assert re.search(r"^\s*0 failures in tests$", report, re.M), report
    for page in ("getting_started", "method", "solvers", "own_system", "beyond", "statuses",
                 "file_format"):
        assert f"Document: {page}\n" in report, f"no doctest ran on {page}"


def _inventory(built: dict) -> dict[tuple[str, str], str]:
    return _docs_module("inventories").read_inventory(str(built["out"] / "html" / "objects.inv"))


def _exists(name: str) -> bool:
    """Whether the package has ``name`` (a class's dataclass fields and annotations count)."""
    parts = name.split(".")
    obj: object = importlib.import_module(parts[0])
    for k, part in enumerate(parts[1:], 2):
        if hasattr(obj, part):
            obj = getattr(obj, part)
            continue
        annotated = isinstance(obj, type) and any(
            part in getattr(c, "__annotations__", {}) for c in obj.__mro__)
        return annotated and k == len(parts)
    return True


def test_every_api_md_name_has_an_api_page(built: dict) -> None:
    documented = {name for name, role in _inventory(built) if role.startswith("py:")}
    missing = [n for n in API_NAMES if _exists(n) and n not in documented]
    assert not missing, f"public names without an API page: {missing}"
    absent = [n for n in API_NAMES if not _exists(n)]
    assert set(absent) <= PENDING, f"API.md names missing from the package: {absent}"
    pages = built["out"] / "html" / "api" / "generated"
    assert (pages / "lmcontrol.TransferModel.html").is_file()
    assert (pages / "lmcontrol.systems.cart_pendulum.html").is_file()


def test_the_name_list_covers_api_md() -> None:
    """Every ``lmc.X`` of the workspace's API.md is in API_NAMES. The suite reads nothing
    outside the repository by itself: point LMCONTROL_API_MD at the file to run this check
    (e.g. ``LMCONTROL_API_MD=../shared/API.md``)."""
    given = os.environ.get("LMCONTROL_API_MD")
    if not given:
        pytest.skip("set LMCONTROL_API_MD to the workspace's API.md to compare the name list")
    api_md = Path(given)
    assert api_md.is_file(), f"LMCONTROL_API_MD={given} is not a file"
    written = {"lmcontrol." + m for m in re.findall(r"\blmc\.([A-Za-z_][\w.]*[A-Za-z_\d])",
                                                     api_md.read_text())}
    assert written - set(API_NAMES) == set(), "add these API.md names to API_NAMES"


def _longest_module(name: str) -> tuple[object, list[str]] | None:
    """``(module, rest)``: the longest prefix of ``name`` that ``import_module`` imports and
    the parts after it (None when not even the first part imports)."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        try:
            return importlib.import_module(".".join(parts[:k])), parts[k:]
        except ImportError:
            continue
    return None


def unimportable(entries: list[tuple[str, str]]) -> list[str]:
    """The Python objects of an inventory ``[(name, role)]`` that do not import by the path
    their page gives: ``from M import A`` (then ``A.b``, ...) with M the longest prefix that
    imports as a module. A module reached only as an attribute (``lmcontrol.systems`` when it
    was ``lmcontrol.model.systems`` re-exported: ``from lmcontrol.systems import ...`` then
    fails) is refused; a dataclass field or an annotated attribute counts, as in
    :func:`_exists`."""
    bad = []
    for name, role in sorted(entries):
        if not role.startswith("py:"):
            continue
        found = _longest_module(name)
        if found is None:
            bad.append(f"{name} ({role}): `import {name.split('.')[0]}` fails")
            continue
        obj, rest = found
        parts = name.split(".")
        for k, part in enumerate(rest, len(parts) - len(rest) + 1):
            if hasattr(obj, part):
                obj = getattr(obj, part)
                if isinstance(obj, types.ModuleType):
                    bad.append(f"{name} ({role}): {'.'.join(parts[:k])} is a module only as "
                               "an attribute (`import` of it fails)")
                    break
            elif not (k == len(parts) and isinstance(obj, type) and any(
                    part in getattr(c, "__annotations__", {}) for c in obj.__mro__)):
                bad.append(f"{name} ({role}): `{part}` is not in {getattr(obj, '__name__', obj)}")
                break
    return bad


def test_every_name_on_an_api_page_imports_by_its_documented_path(built: dict) -> None:
    """Walks the built inventory (every object of every API page): ``lmcontrol.systems`` is
    a module, so ``from lmcontrol.systems import cart_pendulum`` works as its page says."""
    entries = list(_inventory(built))
    python = [e for e in entries if e[1].startswith("py:")]
    assert len(python) > 100 and ("lmcontrol.systems", "py:module") in python
    assert unimportable(python) == []


def test_the_api_page_walk_catches_a_wrong_path(monkeypatch: pytest.MonkeyPatch) -> None:
    import lmcontrol
    from lmcontrol.model import grid

    # a module re-exported as an attribute only: what `lmcontrol.systems` once was
    monkeypatch.setattr(lmcontrol, "aliased", grid, raising=False)
    got = unimportable([("lmcontrol.systems", "py:module"), ("lmcontrol.nowhere", "py:module"),
                        ("lmcontrol.systems.cart_pendulum", "py:function"),
                        ("lmcontrol.systems.no_such", "py:function"),
                        ("lmcontrol.systems.ControlledSystem.domain", "py:attribute"),
                        ("lmcontrol.systems.ControlledSystem.no_field", "py:attribute"),
                        ("lmcontrol.aliased.Domain", "py:class"),
                        ("lmcontrol.simulate.SimulationResult", "py:class"),
                        ("elsewhere.thing", "py:function")])
    assert [g.split(" ")[0] for g in got] == [
        "elsewhere.thing", "lmcontrol.aliased.Domain", "lmcontrol.nowhere",
        "lmcontrol.systems.ControlledSystem.no_field", "lmcontrol.systems.no_such"], got
    assert "lmcontrol.aliased is a module only as an attribute" in got[1]


def _distributions(modules: set[str]) -> dict[str, set[str]]:
    """``{module: {distribution names, normalized}}`` of installed top-level modules."""
    import importlib.metadata as md

    owners = md.packages_distributions()
    return {m: {re.sub(r"[-_.]+", "-", d).lower() for d in owners.get(m, [])} for m in modules}


def _requirement_names(requirements: list[str]) -> set[str]:
    return {re.sub(r"[-_.]+", "-", re.match(r"[A-Za-z0-9_.\-]+", r).group(0)).lower()
            for r in requirements}


def _third_party(source: str) -> set[str]:
    """Top-level modules a piece of Python imports, less the standard library and lmcontrol."""
    import ast

    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
    return {m for m in found if m not in sys.stdlib_module_names and m != "lmcontrol"}


def _testcode_blocks() -> list[str]:
    blocks = []
    for page in _guide_sources():
        lines = page.read_text().splitlines()
        for k, line in enumerate(lines):
            if re.match(r"\s*\.\. testcode::", line):
                body = []
                for text in lines[k + 1:]:
                    if text.strip() and not text.startswith(" "):
                        break
                    body.append(text)
                blocks.append(textwrap.dedent("\n".join(body)))
    return blocks


def test_the_docs_extra_holds_what_the_build_and_its_examples_import() -> None:
    """``pip install -e '.[docs]'`` then the README's sphinx commands: every package the
    build (conf.py and its extensions) and the guide's examples import is a core dependency
    or in the docs extra (beyond.rst's Dask build once needed the distributed extra too)."""
    import tomllib

    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    allowed = _requirement_names(meta["dependencies"]) | _requirement_names(
        meta["optional-dependencies"]["docs"])
    conf = (DOCS / "conf.py").read_text()
    extensions = re.search(r"^extensions = \[(.*?)\]", conf, re.S | re.M)
    assert extensions is not None
    modules = _third_party(conf) - {"apigen", "inventories"}
    modules |= {e.split(".")[0] for e in re.findall(r"\"([\w.]+)\"", extensions.group(1))}
    for block in _testcode_blocks():
        modules |= _third_party(block)
    assert {"sphinx", "distributed", "numpy"} <= modules
    missing = {m: sorted(d) for m, d in _distributions(modules).items() if not d & allowed}
    assert not missing, f"the docs build imports these without the docs extra: {missing}"


def test_every_public_name_has_an_api_page(built: dict) -> None:
    """``lmcontrol.__all__`` and each public module's ``__all__``: a page at that path or, for
    an object re-exported at the top level, at ``lmcontrol.<name>``."""
    apigen = _docs_module("apigen")
    documented = {name for name, role in _inventory(built) if role.startswith("py:")}
    import lmcontrol

    top = {id(getattr(lmcontrol, n)): f"lmcontrol.{n}" for n in lmcontrol.__all__
           if n != "__version__"}
    missing = []
    for path in ["lmcontrol", *(p for p, _ in apigen.MODULES)]:
        module = apigen.resolve(path)
        for name in module.__all__:
            if name == "__version__":
                continue
            here = f"{path}.{name}"
            if here not in documented and top.get(id(getattr(module, name))) not in documented:
                missing.append(here)
    assert not missing, f"public names without an API page: {missing}"


def _guide_sources() -> list[Path]:
    pages = sorted(DOCS.glob("*.rst")) + sorted((DOCS / "measurements").glob("*.inc"))
    assert len(pages) >= 10
    return pages


def test_the_guide_holds_no_unrun_code() -> None:
    """Python examples are testcode (doctested), shell examples console (run below); a plain
    ``::`` block, a ``>>>`` session or another language would escape both."""
    bad = []
    for page in _guide_sources():
        for k, line in enumerate(page.read_text().splitlines(), 1):
            where = f"{page.relative_to(ROOT)}:{k}"
            directive = re.match(r"\s*\.\. (code-block|code|sourcecode|highlight)::\s*(\S*)", line)
            if directive and directive.group(2) not in ("console", "text"):
                bad.append(f"{where}: {line.strip()}")
            elif re.match(r"\s*\.\. doctest::", line) or line.lstrip().startswith(">>>"):
                bad.append(f"{where}: use testcode/testoutput")
            elif line.rstrip().endswith("::") and not re.match(r"\s*\.\. [\w:-]+::", line) \
                    and not line.lstrip().startswith(".."):
                bad.append(f"{where}: a literal block (use testcode, console or text)")
    assert not bad, "\n".join(bad)


def _console_commands() -> list[tuple[str, str]]:
    commands = []
    for page in _guide_sources():
        commands += [(page.name, line) for line in console_lines(page.read_text())]
    return commands


def _run_papermill(command: str, where: Path) -> None:
    """Run a ``papermill notebooks/...`` line exactly as written, from a folder where
    ``notebooks`` is the repository's (so its outputs land in ``where``), and check that the
    parameters arrived with their types (``-p`` would have passed a list as a string)."""
    if importlib.util.find_spec("papermill") is None:
        pytest.fail(f"`{command}` needs papermill: python -m pip install -e '.[notebooks]'")
    if not (where / "notebooks").exists():
        (where / "notebooks").symlink_to(ROOT / "notebooks")
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    proc = subprocess.run(command, shell=True, cwd=where, env=env, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, f"`{command}` failed:\n{proc.stdout}\n{proc.stderr[-3000:]}"
    import nbformat

    out = nbformat.read(where / shlex.split(command)[2], as_version=4)
    injected = [c for c in out.cells if "injected-parameters" in c.metadata.get("tags", [])]
    assert len(injected) == 1, "papermill injected no parameters cell"
    names: dict = {}
    exec(injected[0].source, names)
    for value in names.values():
        assert not (isinstance(value, str) and value.startswith("[")), \
            f"`{command}` passed a list as the string {value!r} (use -y)"


def test_every_console_example_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    """``lmcontrol`` lines run in this process, ``papermill`` lines in a shell, each exactly
    as written (only installs and the docs build itself are left out: NOT_RUN)."""
    from lmcontrol.apps.cli import main

    monkeypatch.chdir(tmp_path)
    ran = 0
    for page, command in _console_commands():
        if command.startswith(NOT_RUN):
            continue
        argv = shlex.split(command)
        if argv[0] == "papermill":
            _run_papermill(command, tmp_path)
            ran += 1
            continue
        assert argv[0] == "lmcontrol" or argv[:3] == ["python", "-m", "lmcontrol"], \
            f"{page}: unknown console example {command!r}"
        argv = argv[1:] if argv[0] == "lmcontrol" else argv[3:]
        assert main(argv) == 0, f"{page}: `{command}` failed:\n{capsys.readouterr().out}"
        ran += 1
    assert ran >= 6, f"only {ran} console examples found"
    assert (tmp_path / "sol.json").is_file() and (tmp_path / "cmp" / "compare.csv").is_file()
    assert (tmp_path / "grid_study_output" / "conclusion.md").is_file()


def test_the_local_inventories_are_exactly_what_the_docs_link(built: dict) -> None:
    """Each numpy, scipy and cvxpy entry is linked from the built pages, to its real URL."""
    inventories = _docs_module("inventories")
    pages = "\n".join(p.read_text() for p in (built["out"] / "html").rglob("*.html"))
    unused = []
    for project, (url, entries) in inventories.OBJECTS.items():
        for name, _, uri in entries:
            link = url + (uri[:-1] + name if uri.endswith("$") else uri)
            if f'href="{link}"' not in pages:
                unused.append(f"{project}: {name} ({link})")
    assert not unused, f"inventory entries no page links to: {unused}"
    for alias, target in inventories.ALIASES.items():
        names = {n for _, (_, entries) in inventories.OBJECTS.items() for n, _, _ in entries}
        assert target in names, f"alias {alias} -> {target}, which has no inventory entry"


def test_inventory_files_round_trip(tmp_path: Path) -> None:
    inventories = _docs_module("inventories")
    mapping = inventories.write(tmp_path)
    for project, (url, path) in mapping.items():
        assert url == inventories.OBJECTS[project][0]
        read = inventories.read_inventory(path)
        want = {(n, r): (u[:-1] + n if u.endswith("$") else u)
                for n, r, u in inventories.OBJECTS[project][1]}
        assert read == want
        assert inventories.verify(project, path) == []
    # a wrong page is reported
    first = inventories.OBJECTS["numpy"][1][0]
    bad = tmp_path / "bad.inv"
    bad.write_bytes(b"# Sphinx inventory version 2\n# Project: numpy\n# Version: \n"
                    b"# The remainder of this file is compressed using zlib.\n"
                    + __import__("zlib").compress(f"{first[0]} {first[1]} 1 wrong.html -\n"
                                                  .encode()))
    problems = inventories.verify("numpy", str(bad))
    assert any("wrong.html" in p for p in problems)


def test_the_changelog_page(built: dict) -> None:
    page = (built["out"] / "html" / "changelog.html").read_text()
    changelog = ROOT / "CHANGELOG.md"
    if changelog.is_file():
        heading = next(line.lstrip("#").strip() for line in changelog.read_text().splitlines()
                       if line.startswith("#"))
        assert heading in page
    else:
        assert "has no <code class=\"docutils literal notranslate\"><span class=\"pre\">" \
               "CHANGELOG.md</span></code> yet" in page


def test_the_notebooks_are_rendered_without_running(built: dict) -> None:
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        page = built["out"] / "html" / "notebooks" / f"{nb.stem}.html"
        assert page.is_file(), f"{nb.name} is not rendered"
        assert "cell_output" not in page.read_text(), f"{nb.name} shows outputs (was it run?)"


def test_the_cli_reference_is_generated_from_the_parser(built: dict) -> None:
    from lmcontrol.apps.cli import build_parser

    raw = (built["out"] / "html" / "cli.html").read_text()
    page = html.unescape(re.sub(r"<[^>]+>", "", raw))
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name, parser in sub.choices.items():
        assert f"lmcontrol {name}" in page
        for action in parser._actions:
            if "--help" in action.option_strings:
                continue  # sphinx-argparse leaves out -h/--help
            for flag in action.option_strings:
                assert flag in page, f"`lmcontrol {name} {flag}` is not in the CLI reference"
