"""The README's examples run as written (on a smaller grid), and every command of the README and
the guide is accounted for: run by a test exactly as written (here, or as a console line by
tests/test_docs.py), or listed in :data:`COMMANDS` with the test or CI step that runs it or the
reason it is not run (too slow for CI, an install, a name in prose)."""

from __future__ import annotations

import re
import shlex
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from docs_text import console_lines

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


# ------------------------------------------------------------------ every documented command
ROOT = README.parent
DOCS = ROOT / "docs"
#: What a command starts with (a literal that is exactly one of these, or one followed by a
#: space, is a command of the docs).
PROGRAMS = ("lmcontrol", "python", "python3", "pip", "papermill", "jupyter", ".ci/run", "bash")
#: Console lines of the guide that tests/test_docs.py does not run (its NOT_RUN).
CONSOLE_NOT_RUN = ("python -m pip install", "python -m sphinx")
HERE = "run here, exactly as written (test_the_commands_marked_here_run)"
CONSOLE = "run exactly as written by tests/test_docs.py::test_every_console_example_runs"


def _pages() -> list[Path]:
    return [README, *sorted(DOCS.glob("*.rst")), *sorted((DOCS / "measurements").glob("*.inc"))]


def _is_command(text: str) -> bool:
    return any(text == p or text.startswith(p + " ") for p in PROGRAMS)


def _fenced(text: str) -> list[str]:
    """Lines of the Markdown shell blocks (```bash, ```sh, ```console or plain ```), a
    leading ``$ `` and a trailing ``  # comment`` removed."""
    out = []
    for lang, body in re.findall(r"^```(\w*)\n(.*?)^```", text, re.S | re.M):
        if lang not in ("", "bash", "sh", "console"):
            continue
        for line in body.replace("\\\n", " ").splitlines():
            line = re.sub(r"\s{2,}#.*$", "", line.strip()).removeprefix("$ ").strip()
            if _is_command(line):
                out.append(line)
    return out




def _inline(page: Path, text: str) -> list[str]:
    """Inline literals that are commands (``...`` in reST, `...` in Markdown; reST's line
    breaks inside a literal read as spaces)."""
    if page.suffix == ".md":
        prose = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
        found = re.findall(r"(?<!`)`([^`\n]+)`(?!`)", prose)
    else:
        found = re.findall(r"``(.+?)``", re.sub(r"\n\s*", " ", text))
    return [c.strip() for c in found if _is_command(c.strip())]


def documented_commands() -> dict[str, list[str]]:
    """``{command: [where it is written, ...]}`` over the README and the guide; a console line
    of the guide is recorded with the marker ``console``."""
    found: dict[str, list[str]] = {}
    for page in _pages():
        text = page.read_text()
        name = str(page.relative_to(ROOT))
        console = console_lines(text) if page.suffix != ".md" else []
        for command in _fenced(text) if page.suffix == ".md" else []:
            found.setdefault(command, []).append(name)
        for command in console:
            found.setdefault(command, []).append(f"{name} (console)")
        for command in _inline(page, text):
            found.setdefault(command, []).append(name)
    return found


INSTALL = ("installs packages: not run by the suite (CI's new venv runs the README's two "
           "installs); test_every_install_names_an_extra_that_exists checks its extra")
#: Every command of the README and the guide that is not a console line run by
#: tests/test_docs.py, with how it is covered: HERE (run by this file, exactly as written), run
#: by another named test or by .ci/run, or not run, with the reason. A command added to the
#: docs must be added here (test_every_documented_command_is_accounted_for).
COMMANDS: dict[str, str] = {
    "python3 -m pip install -e . && lmcontrol paper":
        ".ci/run runs it exactly as written, first, in a brand-new virtual environment",
    'python3 -m pip install -e ".[test]" && python3 -m pytest':
        ".ci/run runs it exactly as written, second, in the same environment",
    "lmcontrol paper [--out DIR] [--quick] [--format png|pdf|svg] [--dpi N]":
        "a synopsis, not a command (brackets mark optional parts); "
        "test_the_synopsis_names_the_parsers_options checks its options",
    "lmcontrol solve --solver highs --form dual --boxes 30 --out sol.lmc": HERE,
    "lmcontrol compare --boxes 20":
        "too slow for CI: every installed backend on the 20 x 20 model, 99 s on this project's "
        "2-core machine, 71 s of it OSQP (issue 22); docs/cli.rst's console example runs "
        "compare at 10 x 10",
    "lmcontrol solvers": HERE,
    "lmcontrol gamma-max --boxes 30": HERE,
    'python3 -m pip install -e ".[docs]" && python3 -m sphinx -W -b html docs docs/_build/html':
        "the install is not run (see INSTALL); tests/test_docs.py runs the same build "
        "(python -m sphinx -W -b html docs, into a temporary folder)",
    "python3 -m sphinx -W -b doctest docs docs/_build/doctest":
        "tests/test_docs.py runs the same doctest build (-W, into a temporary folder); "
        "test_the_docs_extra_holds_what_the_build_and_its_examples_import checks its extra",
    "lmcontrol paper --quick":
        "tests/test_cli.py runs it (with --out in a temporary folder and --quiet); "
        "tests/test_identity.py checks the bytes it writes",
    "lmcontrol paper": "the main job: .ci/run runs it exactly as written",
    "python -m lmcontrol": "the program's other name, not a command (tests/test_cli.py runs it)",
    "lmcontrol": "the program's name, not a command",
    "lmcontrol compare": "a command's name in prose, not a command",
    "lmcontrol COMMAND --help": "a pattern: test_every_command_has_its_help runs it for every "
                                "COMMAND",
    ".ci/run": "CI itself",
    "python benchmarks/run_notebooks.py":
        "too slow for CI: the three studies at their full parameters (hours); "
        "tests/test_notebooks.py runs them at small ones",
    "jupyter nbconvert --to notebook --execute notebooks/gamma_study.ipynb --output-dir out":
        "too slow for CI: the gamma study at its full parameters (70 x 70, 29 gammas); the "
        "papermill console line of docs/studies.rst runs a notebook from the command line",
    'pip install -e ".[control]"': INSTALL,
    'pip install -e ".[distributed]"': INSTALL,
    'pip install -e ".[plots]"': INSTALL,
    "python -m pip install -e .": INSTALL,
    "pip install -e .": INSTALL,
    'python -m pip install -e ".[notebooks]"': INSTALL,
    "pip install jupyterlab": "installs a package that is not lmcontrol's (JupyterLab, to open "
                              "the notebooks): not run",
}


def _how(command: str, where: list[str]) -> str | None:
    """How a documented command is covered (None: nowhere)."""
    if any(w.endswith("(console)") for w in where) and not command.startswith(CONSOLE_NOT_RUN):
        return CONSOLE
    return COMMANDS.get(command)


def test_every_documented_command_is_accounted_for():
    found = documented_commands()
    assert len(found) >= 20 and "lmcontrol solvers" in found
    unknown = {c: w for c, w in found.items() if _how(c, w) is None}
    assert not unknown, ("commands of the docs that no test runs and no reason excuses; run "
                         f"them in a test or add them to COMMANDS: {unknown}")
    stale = sorted(set(COMMANDS) - set(found))
    assert not stale, f"COMMANDS lists what the docs no longer say: {stale}"


def test_the_command_finder_sees_every_kind_of_command():
    md = "```bash\n$ lmcontrol solvers   # list\n```\nprose `pip install x` and `numpy`\n"
    assert _fenced(md) == ["lmcontrol solvers"]
    assert _inline(Path("x.md"), md) == ["pip install x"]
    rst = ".. code-block:: console\n\n   $ papermill a b -y \"X: 1\"\n\nsee ``lmcontrol\n   paper``"
    assert console_lines(rst) == ['papermill a b -y "X: 1"']
    assert _inline(Path("x.rst"), rst) == ["lmcontrol paper"]


@pytest.mark.parametrize("command", sorted(c for c, how in COMMANDS.items() if how == HERE))
def test_the_commands_marked_here_run(command, tmp_path, monkeypatch, capsys):
    from lmcontrol.apps.cli import main

    monkeypatch.chdir(tmp_path)
    argv = shlex.split(command)
    assert argv[0] == "lmcontrol", f"no runner for {command!r}"
    t0 = time.perf_counter()
    rc = main(argv[1:])
    out = capsys.readouterr()
    assert rc == 0, f"`{command}` exited {rc}:\n{out.out}\n{out.err}"
    print(f"`{command}`: {time.perf_counter() - t0:.1f} s")
    if "--out" in argv:
        assert (tmp_path / argv[argv.index("--out") + 1]).is_file()


def test_every_command_has_its_help(capsys):
    from lmcontrol.apps.cli import build_parser, main

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name in sub.choices:
        with pytest.raises(SystemExit) as e:
            main([name, "--help"])
        assert e.value.code == 0
        assert f"lmcontrol {name}" in capsys.readouterr().out


def test_the_synopsis_names_the_parsers_options():
    from lmcontrol.apps.cli import build_parser

    synopsis = next(c for c in COMMANDS if c.startswith("lmcontrol paper ["))
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    flags = {f for a in sub.choices["paper"]._actions for f in a.option_strings}
    written = set(re.findall(r"--[\w-]+", synopsis))
    assert written and written <= flags, written - flags
    fmt = next(a for a in sub.choices["paper"]._actions if "--format" in a.option_strings)
    assert set(re.search(r"--format ([\w|]+)", synopsis).group(1).split("|")) == set(fmt.choices)


def _extras() -> dict[str, list[str]]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]


def _names(requirements: list[str]) -> set[str]:
    return {re.sub(r"[-_.]+", "-", re.match(r"[A-Za-z0-9_.\-]+", r).group(0)).lower()
            for r in requirements}


def test_every_install_names_an_extra_that_exists():
    extras = _extras()
    named = set()
    for command in documented_commands():
        if "pip install" not in command:
            continue
        for group in re.findall(r"(?:\.|lmcontrol)\[([\w,-]+)\]", command):
            named |= set(group.split(","))
    assert {"test", "docs", "notebooks", "control", "distributed"} <= named
    assert named <= set(extras), f"installs of extras that do not exist: {named - set(extras)}"


def test_the_notebooks_extra_holds_what_runs_the_notebooks():
    """papermill and nbconvert (docs/studies.rst's commands), a kernel, and every package the
    notebooks import beyond the core ones (or what those packages install themselves)."""
    import ast
    import importlib.metadata as md
    import json
    import sys

    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extra = _names(_extras()["notebooks"])
    assert {"papermill", "nbconvert", "ipykernel", "nbclient", "nbformat"} <= extra
    allowed = extra | _names(meta["dependencies"])
    for dist in list(extra):   # and what they install (ipykernel brings IPython)
        allowed |= _names([r for r in md.requires(dist) or [] if "extra ==" not in r])
    owners = md.packages_distributions()
    missing = {}
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        cells = json.loads(path.read_text())["cells"]
        source = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
        tree = ast.parse("\n".join(line for line in source.splitlines()
                                   if not line.lstrip().startswith(("%", "!"))))
        for node in ast.walk(tree):
            mods = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                    [node.module] if isinstance(node, ast.ImportFrom) and node.module and
                    node.level == 0 else [])
            for m in {m.split(".")[0] for m in mods} - {"lmcontrol"}:
                if m in sys.stdlib_module_names:
                    continue
                dists = _names(owners.get(m, [m]))
                if not dists & allowed:
                    missing.setdefault(path.name, set()).add(m)
    assert not missing, f"notebooks import what the notebooks extra lacks: {missing}"


def test_the_test_extra_installs_every_extra_the_suite_runs():
    """The suite runs the docs' commands and every optional feature, so CI's
    ``pip install -e ".[test]"`` installs those extras (python-control among them)."""
    groups = [g for r in _extras()["test"] for g in re.findall(r"^lmcontrol\[([\w,-]+)\]", r)]
    assert {"docs", "distributed", "notebooks", "control"} <= {
        e for g in groups for e in g.split(",")}
    assert "control" in _names(_extras()["control"])
