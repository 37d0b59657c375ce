"""Sphinx configuration of the lmcontrol documentation.

Build (the command of the README and CONTRIBUTING)::

    python -m pip install -e ".[docs]"
    python -m sphinx -W -b html docs docs/_build/html

and run the Python examples of the guide (its console examples run in the test)::

    python -m sphinx -W -b doctest docs docs/_build/doctest

``tests/test_docs.py`` does both. Nothing here reaches the internet: the intersphinx
inventories of numpy, scipy, cvxpy and Python are written locally by ``docs/inventories.py``,
the API pages by ``docs/apigen.py``, and the notebooks are rendered as committed, unexecuted.
"""

from __future__ import annotations

import importlib
import importlib.util
import shutil
import sys
from pathlib import Path

from sphinx.ext import intersphinx
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import get_node_source, make_refnode

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
# Document this checkout, whatever copy of lmcontrol is installed; docs helpers sit beside us.
sys.path[:0] = [str(ROOT), str(DOCS)]

import apigen  # noqa: E402
import inventories  # noqa: E402

import lmcontrol  # noqa: E402

project = "lmcontrol"
author = "lmcontrol developers"
copyright = "lmcontrol developers"
release = lmcontrol.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.doctest",
    "sphinx.ext.intersphinx",
    "sphinx.ext.mathjax",
    "sphinx-mathjax-offline",  # MathJax 3 copied into the site: math renders without a CDN
    "numpydoc",
    "myst_nb",
    "sphinxarg.ext",
]

html_theme = "furo"
html_title = f"lmcontrol {release}"
exclude_patterns = ["_build", "README.md", "**.ipynb_checkpoints"]
smartquotes_action = "qe"  # quotes and ellipses; "--" stays "--" (command-line flags)
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}

# ---------------------------------------------------------------- the API reference
#: ``lmc.systems`` is ``lmcontrol.model.systems`` re-exported; ``import lmcontrol.systems`` fails.
#: While Sphinx reads the sources, autodoc may import it under the name users write; once
#: reading is done (``env-updated``, before any doctest runs) the alias is gone again, so the
#: examples see lmcontrol exactly as users do.
ALIASED_MODULES = {path: apigen.resolve(path) for path, _ in apigen.MODULES
                   if apigen.resolve(path).__name__ != path}
for _path, _module in ALIASED_MODULES.items():
    sys.modules.setdefault(_path, _module)


def _unalias_modules(*_) -> None:
    for path, module in ALIASED_MODULES.items():
        if sys.modules.get(path) is module:
            del sys.modules[path]


apigen.write(DOCS / "api")
autosummary_generate = False  # apigen.py writes each name's page
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_preserve_defaults = True
python_maximum_signature_line_length = 90
numpydoc_show_class_members = False  # a class page lists its members (autodoc :members:)
numpydoc_attributes_as_param_list = True
numpydoc_xref_param_type = False  # parameter types are the signature's type hints
numpydoc_validation_checks: set[str] = set()  # style is ruff's business, not the build's

# ---------------------------------------------------------------- cross-references
# Every reference must resolve (nitpicky + -W), with one exception: a reference inside a library
# docstring (the generated API pages) to an lmcontrol name that has no page of its own (a
# private helper, an attribute documented in prose) renders as code, as Sphinx does without
# nitpicky. References to numpy, scipy and cvxpy must resolve everywhere: they go through the
# local inventories, so a missing entry there is an error, never a silent unlinked name.
nitpicky = True
intersphinx_mapping = inventories.write(DOCS / "_build" / "inventories")
#: References into these projects must resolve everywhere (the Python standard library's do
#: where an entry exists; a signature's ``collections.abc.Mapping`` may stay unlinked).
EXTERNAL = ("numpy", "scipy", "cvxpy")

# ---------------------------------------------------------------- notebooks and Markdown
nb_execution_mode = "off"  # rendered as committed; tests/test_notebooks.py executes them
myst_enable_extensions = ["dollarmath"]
NOTEBOOKS = ROOT / "notebooks"

# ---------------------------------------------------------------- doctest (the guide's code)
# The guide's examples are testcode blocks. ">>>" blocks are not collected: the library's few
# docstring examples need a model they do not build and are marked "+SKIP" by their authors.
doctest_test_doctest_blocks = ""


def _copy_notebooks() -> None:
    """Copy ``notebooks/*.ipynb`` into ``docs/notebooks`` (Sphinx reads only its source dir)."""
    dest = DOCS / "notebooks"
    dest.mkdir(exist_ok=True)
    wanted = {nb.name for nb in NOTEBOOKS.glob("*.ipynb")}
    for nb in NOTEBOOKS.glob("*.ipynb"):
        out = dest / nb.name
        if not out.exists() or out.read_bytes() != nb.read_bytes():
            shutil.copyfile(nb, out)
    for old in dest.glob("*.ipynb"):
        if old.name not in wanted:
            old.unlink()


_copy_notebooks()


def _import(path: str) -> object:
    """The object a user reaches at a dotted path (attributes first, as ``lmc.mdp.evaluate``
    is the function that shadows the submodule of that name), or None."""
    head, *rest = path.split(".")
    try:
        obj: object = importlib.import_module(head)
    except ImportError:
        return None
    for k, part in enumerate(rest, 2):
        if hasattr(obj, part):
            obj = getattr(obj, part)
            continue
        try:
            obj = importlib.import_module(".".join(path.split(".")[:k]))
        except ImportError:
            return None
    return obj


_BY_IDENTITY: dict[int, dict[int, tuple[str, object]]] = {}


def _documented(env) -> dict[int, tuple[str, object]]:
    """``{id(object): (documented name, entry)}`` of the documented functions and classes."""
    if id(env) not in _BY_IDENTITY:
        out = {}
        for name, entry in env.get_domain("py").objects.items():
            if not entry.aliased and entry.objtype in ("function", "class", "exception"):
                obj = _import(name)
                if obj is not None:
                    out[id(obj)] = (name, entry)
        _BY_IDENTITY[id(env)] = out
    return _BY_IDENTITY[id(env)]


def _resolve_more(app, env, node, contnode):
    """Resolve what the python domain and intersphinx could not, where the target is certain.

    * An external object named at its private defining path (a type hint evaluates
      ``sp.csr_matrix`` to ``scipy.sparse._csr.csr_matrix``) or at a shorter public alias
      (``cvxpy.Parameter``): :data:`inventories.ALIASES` names its documented object, which
      intersphinx then resolves (or, if the alias is wrong, fails to).
    * An lmcontrol object named at another of its public paths (``lmcontrol.mdp.certify`` is
      ``lmcontrol.certify``, documented once): resolved by identity.
    * An lmcontrol name written short (``Certificate.ok`` in a docstring of another module):
      resolved when exactly one documented object of a fitting type has that name.
    """
    if node.get("refdomain") != "py":
        return None
    target = node.get("reftarget", "")
    if target in inventories.ALIASES:
        node["reftarget"] = inventories.ALIASES[target]
        return intersphinx.missing_reference(app, env, node, contnode)
    root = target.split(".")[0]
    if not target or root != "lmcontrol" and importlib.util.find_spec(root) is not None:
        return None  # another project's name (numpy..., pathlib...): intersphinx's business
    py = env.get_domain("py")
    hit = None
    if target.startswith("lmcontrol."):
        obj = _import(target)
        hit = _documented(env).get(id(obj)) if obj is not None else None
    if hit is None:
        types = set(py.objtypes_for_role(node.get("reftype", "obj")) or ())
        hits = [(name, entry) for name, entry in py.objects.items()
                if (name == target or name.endswith("." + target)) and not entry.aliased
                and (not types or entry.objtype in types)]
        if len(hits) != 1:
            return None
        hit = hits[0]
    name, entry = hit
    return make_refnode(app.builder, node["refdoc"], entry.docname, entry.node_id, contnode,
                        name)


def _tolerate(app, domain, node) -> bool | None:
    """Let an lmcontrol-internal reference in a library docstring stay unlinked (see above)."""
    target = node.get("reftarget", "").lstrip("~.")
    if target.startswith(EXTERNAL):
        return None
    if node.get("refdoc", "").startswith("api/generated/"):
        return True  # an autodoc page: a docstring or a signature's type hint
    try:
        source = get_node_source(node)
    except ValueError:
        return None
    if ":docstring of " in source or source.endswith("<autosummary>"):
        return True  # a module docstring or a summary line on a module page
    return None


class ChangelogDirective(SphinxDirective):
    """``.. lmcontrol-changelog:: ../CHANGELOG.md``: include that Markdown file if it exists.

    The changelog is written in parallel with the docs and may be absent from a checkout; the
    page then says so, instead of the build failing on a missing include. The file is parsed
    as MyST Markdown under the same ``-W`` rules as every page.
    """

    required_arguments = 1

    def run(self) -> list:
        rel = self.arguments[0]
        here = Path(self.env.doc2path(self.env.docname)).parent
        source, line = self.state_machine.get_source_and_line(self.lineno)
        if (here / rel).is_file():
            text = [f".. include:: {rel}", "   :parser: myst_parser.sphinx_"]
        else:
            text = ["Changelog", "=========", "",
                    f"This checkout has no ``{Path(rel).name}`` yet; ``git log`` has the "
                    "history."]
        self.state_machine.insert_input(text, source)
        return []


def _changelog_outdated(app, env, added, changed, removed) -> list[str]:
    """Re-read the changelog page at every build: CHANGELOG.md may have appeared or gone."""
    return ["changelog"] if "changelog" in env.found_docs else []


def setup(app) -> None:
    app.add_directive("lmcontrol-changelog", ChangelogDirective)
    app.connect("env-get-outdated", _changelog_outdated)
    app.connect("env-updated", _unalias_modules)
    app.connect("missing-reference", _resolve_more, priority=900)
    app.connect("warn-missing-reference", _tolerate)
