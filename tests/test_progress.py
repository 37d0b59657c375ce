"""Progress bars: in a notebook without ipywidgets tqdm's "IProgress not found" never shows."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

# A Jupyter kernel as tqdm.autonotebook detects one, with ipywidgets missing.
NOTEBOOK = textwrap.dedent("""
    import sys, types, warnings
    sys.modules["ipykernel.zmqshell"] = types.ModuleType("ipykernel.zmqshell")
    class ZMQInteractiveShell:
        pass
    ipython = types.ModuleType("IPython")
    ipython.get_ipython = lambda: ZMQInteractiveShell()
    sys.modules["IPython"] = ipython
    sys.modules["ipywidgets"] = None   # `import ipywidgets` raises ImportError
    warnings.simplefilter("always")
    with warnings.catch_warnings(record=True) as seen:
    {body}
    print([str(w.message) for w in seen])
""")


def _warnings_in_a_notebook(body: str) -> str:
    code = NOTEBOOK.format(body=textwrap.indent(textwrap.dedent(body).strip(), " " * 4))
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120)
    return run.stdout + run.stderr


@pytest.fixture(scope="module")
def fake_notebook_works():
    """The check below can fail: bare tqdm.auto warns in the simulated notebook (older tqdm
    releases detect a notebook differently; then there is nothing to check)."""
    if "IProgress not found" not in _warnings_in_a_notebook("from tqdm.auto import tqdm"):
        pytest.skip("this tqdm release does not detect the simulated notebook")


def test_lmcontrol_in_a_notebook_never_warns_about_iprogress(fake_notebook_works):
    out = _warnings_in_a_notebook("""
        import lmcontrol as lmc
        system = lmc.systems.cart_pendulum(noise="damping", sigma=0.1, substeps=2)
        lmc.discretize(system, boxes=(4, 4), samples_per_box=1, quiet=True)
        lmc.discretize(system, boxes=(4, 4), samples_per_box=1, quiet=False)
        from lmcontrol.progress import progress
        progress(total=3, desc="x").close()
    """)
    assert "IProgress" not in out, out
