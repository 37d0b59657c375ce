"""The house rule of issue 20: orchestrators read as short pipelines of named steps.

In the kernel (``lmcontrol/mdp``), the Ulam build (``model/ulam.py``, ``model/ulam_block.py``),
the solvers, the simulation and the apps, no function body is longer than
:data:`MAX_LINES` lines (its docstring not counted) and none takes more than
:data:`MAX_PARAMS` parameters (``self``/``cls`` and ``*args``/``**kwargs`` not counted), except
the public entry points in :data:`PUBLIC_SIGNATURES`, whose keyword lists are the documented
API (``../shared/API.md``): their bodies obey the line rule all the same.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import lmcontrol as lmc

ROOT = Path(lmc.__file__).parent
MAX_LINES = 60
MAX_PARAMS = 8
FILES = sorted({*ROOT.glob("mdp/*.py"), ROOT / "model" / "ulam.py",
                ROOT / "model" / "ulam_block.py", *ROOT.glob("solvers/**/*.py"),
                ROOT / "simulate.py", *ROOT.glob("apps/*.py")})
#: ``module:function`` whose parameter lists are public API (keywords users write).
PUBLIC_SIGNATURES = {
    "solvers/solve.py:solve", "model/ulam.py:discretize", "simulate.py:simulate",
    "simulate.py:trajectory", "mdp/certificate.py:certify", "model/ulam_block.py:ulam_block",
    "apps/paper.py:run_paper", "solvers/compare.py:compare",
}


def shape(tree: ast.AST) -> list[tuple[str, int, int, int]]:
    """``(name, line, body lines without the docstring, parameters)`` of every function."""
    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            continue
        body = node.body
        first = body[0]
        if (isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant)
                and isinstance(first.value.value, str)):
            start = body[1].lineno if len(body) > 1 else node.end_lineno
        else:
            start = first.lineno
        a = node.args
        params = [x.arg for x in (*a.posonlyargs, *a.args, *a.kwonlyargs)
                  if x.arg not in ("self", "cls")]
        out.append((node.name, node.lineno, node.end_lineno - start + 1, len(params)))
    return out


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_long_function_and_no_long_parameter_list(path: Path) -> None:
    rel = str(path.relative_to(ROOT))
    too_long = []
    for name, line, lines, params in shape(ast.parse(path.read_text())):
        if lines > MAX_LINES:
            too_long.append(f"{rel}:{line} {name}: {lines} lines")
        if params > MAX_PARAMS and f"{rel}:{name}" not in PUBLIC_SIGNATURES:
            too_long.append(f"{rel}:{line} {name}: {params} parameters")
    assert not too_long, "split into named steps / an options object: " + "; ".join(too_long)


def test_the_rule_catches_a_long_function_and_a_long_parameter_list() -> None:
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES + 1))
    source = f'def long(a, b):\n    """Doc."""\n{body}\n\n' \
             "def wide(a, b, c, d, e, f, g, h, i):\n    return a\n\n" \
             "def fine(self, a, *, b=1, **kw):\n    return a\n"
    got = {name: (lines, params) for name, _, lines, params in shape(ast.parse(source))}
    assert got["long"] == (MAX_LINES + 1, 2)  # the docstring is not counted
    assert got["wide"][1] == MAX_PARAMS + 1
    assert got["fine"] == (1, 2)  # self and **kw are not parameters to count


def test_every_public_signature_named_exists() -> None:
    names = {(str(p.relative_to(ROOT)), n) for p in FILES
             for n, *_ in shape(ast.parse(p.read_text()))}
    for entry in PUBLIC_SIGNATURES:
        rel, name = entry.split(":")
        assert (rel, name) in names, entry
