"""Local intersphinx inventories for the numpy, scipy, cvxpy and Python names the docs link to.

The machines that build these docs (a developer's, CI's) reach package registries only, so
intersphinx cannot download ``objects.inv`` from numpy.org, docs.scipy.org or cvxpy.org. Instead
this script writes a small inventory per project holding exactly the objects the docs reference,
each with the page and anchor of the real documentation; ``conf.py`` points
``intersphinx_mapping`` at those files, so the links in the built pages go to the real sites.

``-W`` keeps the table complete: the docs are built with ``nitpicky``, so a reference to an
object of one of these projects that is not in :data:`OBJECTS` fails the build (see
``docs/conf.py``), and ``tests/test_docs.py`` checks that every entry here is used. (The
Python entries are the few standard-library classes of lmcontrol's signatures.)

The anchors follow each project's own Sphinx build (an object's anchor is its full name). The
scipy and Python entries were checked with ``--verify`` against the real ``objects.inv`` of
scipy 1.10 and Python 3.11 (Debian's ``python-scipy-doc`` and ``python3.11-doc``); the cvxpy
pages against cvxpy's documentation sources (``doc/source/api_reference/*.rst``: which page
documents which class), and the numpy pages against numpy's published pages. Where the real
inventories can be reached, check them all::

    python docs/inventories.py --verify numpy=https://numpy.org/doc/stable/objects.inv \\
        scipy=https://docs.scipy.org/doc/scipy/objects.inv \\
        cvxpy=https://www.cvxpy.org/objects.inv python=https://docs.python.org/3/objects.inv

``--verify`` also takes local ``objects.inv`` files. ``python docs/inventories.py --out DIR``
writes the inventories (``conf.py`` does this at every build, into ``docs/_build/inventories``).
"""

from __future__ import annotations

import argparse
import re
import sys
import zlib
from pathlib import Path

#: ``{project: (documentation root URL, [(name, domain:role, page#anchor), ...])}``.
#: The URL joined with the page is the link; ``$`` in a page stands for the name.
OBJECTS: dict[str, tuple[str, list[tuple[str, str, str]]]] = {
    "numpy": ("https://numpy.org/doc/stable/", [
        ("numpy.ndarray", "py:class", "reference/generated/numpy.ndarray.html#$"),
        ("numpy.random.Generator", "py:class", "reference/random/generator.html#$"),
        ("numpy.random.default_rng", "py:function", "reference/random/generator.html#$"),
    ]),
    "scipy": ("https://docs.scipy.org/doc/scipy/", [
        ("scipy.sparse.csr_matrix", "py:class",
         "reference/generated/scipy.sparse.csr_matrix.html#$"),
        ("scipy.linalg.solve_discrete_are", "py:function",
         "reference/generated/scipy.linalg.solve_discrete_are.html#$"),
    ]),
    "python": ("https://docs.python.org/3/", [
        ("collections.abc.Callable", "py:class", "library/collections.abc.html#$"),
        ("collections.abc.Sequence", "py:class", "library/collections.abc.html#$"),
        ("os.PathLike", "py:class", "library/os.html#$"),
        ("pathlib.Path", "py:class", "library/pathlib.html#$"),
    ]),
    "cvxpy": ("https://www.cvxpy.org/", [
        ("cvxpy.Problem", "py:class", "api_reference/cvxpy.problems.html#$"),
        ("cvxpy.expressions.variable.Variable", "py:class",
         "api_reference/cvxpy.expressions.html#$"),
        ("cvxpy.expressions.constants.parameter.Parameter", "py:class",
         "api_reference/cvxpy.expressions.html#$"),
        ("cvxpy.constraints.constraint.Constraint", "py:class",
         "api_reference/cvxpy.constraints.html#$"),
    ]),
}

#: Names the docs use for an object that its project documents under another name: private
#: defining modules that type hints evaluate to, and short public aliases. ``conf.py`` rewrites
#: a reference to the key into one to the value, which must be in :data:`OBJECTS`.
ALIASES: dict[str, str] = {
    "np.ndarray": "numpy.ndarray",
    "sp.csr_matrix": "scipy.sparse.csr_matrix",
    "scipy.sparse._csr.csr_matrix": "scipy.sparse.csr_matrix",
    "numpy.random._generator.Generator": "numpy.random.Generator",
    "cvxpy.Parameter": "cvxpy.expressions.constants.parameter.Parameter",
    "cvxpy.Variable": "cvxpy.expressions.variable.Variable",
    "cvxpy.problems.problem.Problem": "cvxpy.Problem",
}

#: One line of a version-2 inventory: name, domain:role, priority, uri, display name (the same
#: pattern Sphinx reads them with).
_LINE = re.compile(r"(.+?)\s+(\S+)\s+(-?\d+)\s+?(\S*)\s+(.*)")


def inventory_bytes(project: str) -> bytes:
    """The ``objects.inv`` (version 2) of ``project``'s entries in :data:`OBJECTS`."""
    _, entries = OBJECTS[project]
    header = ("# Sphinx inventory version 2\n"
              f"# Project: {project}\n"
              "# Version: \n"
              "# The remainder of this file is compressed using zlib.\n").encode()
    lines = "".join(f"{name} {role} 1 {uri} -\n" for name, role, uri in sorted(entries))
    return header + zlib.compress(lines.encode())


def write(outdir: Path) -> dict[str, tuple[str, str]]:
    """Write one ``<project>.inv`` per project; return an ``intersphinx_mapping`` for them.

    A file is rewritten only when its bytes change.
    """
    outdir.mkdir(parents=True, exist_ok=True)
    mapping = {}
    for project, (url, _) in OBJECTS.items():
        path = outdir / f"{project}.inv"
        data = inventory_bytes(project)
        if not path.exists() or path.read_bytes() != data:
            path.write_bytes(data)
        mapping[project] = (url, str(path))
    return mapping


def read_inventory(source: str) -> dict[tuple[str, str], str]:
    """``{(name, domain:role): page#anchor}`` of a real ``objects.inv`` (a path or a URL)."""
    if "://" in source:
        from urllib.request import urlopen

        with urlopen(source, timeout=30) as fh:
            raw = fh.read()
    else:
        raw = Path(source).read_bytes()
    parts = raw.split(b"\n", 4)
    if not parts[0].startswith(b"# Sphinx inventory version 2"):
        raise ValueError(f"{source}: not a version-2 Sphinx inventory")
    out = {}
    for line in zlib.decompress(parts[4]).decode().splitlines():
        m = _LINE.match(line.rstrip())
        if m is None:
            continue
        name, role, _, uri, _ = m.groups()
        out[(name, role)] = uri[:-1] + name if uri.endswith("$") else uri
    return out


def verify(project: str, source: str) -> list[str]:
    """The entries of ``project`` whose page or anchor differs from the real inventory."""
    real = read_inventory(source)
    problems = []
    for name, role, uri in OBJECTS[project][1]:
        want = uri[:-1] + name if uri.endswith("$") else uri
        got = real.get((name, role))
        if got is None:
            problems.append(f"{project}: {name} ({role}) is not in {source}")
        elif got != want:
            problems.append(f"{project}: {name} ({role}) is at {got}, not {want}")
    return problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="write the inventories into this folder")
    ap.add_argument("--verify", nargs="+", metavar="PROJECT=INVENTORY", default=[],
                    help="compare with a real objects.inv (path or URL)")
    args = ap.parse_args(argv)
    if args.out:
        for project, (_, path) in write(args.out).items():
            print(f"{project}: {len(OBJECTS[project][1])} objects -> {path}")
    problems = []
    for item in args.verify:
        project, _, source = item.partition("=")
        if project not in OBJECTS or not source:
            ap.error(f"--verify expects PROJECT=INVENTORY with PROJECT in {sorted(OBJECTS)}")
        found = verify(project, source)
        problems += found
        print(f"{project}: {len(OBJECTS[project][1]) - len(found)} of "
              f"{len(OBJECTS[project][1])} entries match {source}")
    for p in problems:
        print(p, file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
