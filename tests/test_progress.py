"""Progress bars: in a notebook without ipywidgets tqdm's "IProgress not found" never shows."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import textwrap
from importlib.util import find_spec
from typing import Any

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


class _Terminal(io.StringIO):
    """A stderr that says it is a terminal, so that tqdm draws the bar."""

    def isatty(self) -> bool:
        return True


class _Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _bar_after(compile_first: float, seconds: list[float]) -> Any:
    """A bar of 100 items on a fake clock: the first item takes ``seconds[0]`` of which
    ``compile_first`` are counted as compilation, the others ``seconds[k]`` each."""
    from lmcontrol import progress as pg

    clock = _Clock()
    bar = pg.progress(total=100, file=_Terminal(), delay=0, mininterval=0, miniters=1)
    bar._time = clock
    bar.start_t = bar.last_print_t = clock()
    for k, dt in enumerate(seconds):
        clock.t += dt
        if k == 0 and compile_first:
            pg.add_compile_seconds(compile_first)
        bar.update(1)
    return bar


def test_a_bars_estimate_leaves_out_the_compilation_it_held():
    """The first item takes 10 s, 9.9 of them compiling; the next ones 0.1 s each: the rate
    is that of the work (10 items/s), not one dragged down by the compiler, and the elapsed
    time stays the clock's."""
    work = [10.0] + [0.1] * 4
    bar = _bar_after(9.9, work)
    fair = bar.format_dict
    bar.close()
    assert fair["elapsed"] == pytest.approx(sum(work))
    assert fair["rate"] == pytest.approx(10.0, rel=1e-6)
    bar = _bar_after(0.0, work)  # the same times, none of it compiling: the plain tqdm rate
    plain = bar.format_dict
    bar.close()
    assert plain["rate"] < 2.0
    assert "<00:09" in _bar_text(9.9, work)  # 95 items left at 10 per second
    assert "<00:09" not in _bar_text(0.0, work)


def _bar_text(compile_first: float, seconds: list[float]) -> str:
    bar = _bar_after(compile_first, seconds)
    text = str(bar)
    bar.close()
    return text


def test_unsmoothed_rate_also_leaves_out_compilation():
    """With ``smoothing=0`` tqdm divides the items by the elapsed time: the compilation is
    taken off that time."""
    from lmcontrol import progress as pg

    clock = _Clock()
    bar = pg.progress(total=10, file=_Terminal(), delay=0, mininterval=0, miniters=1,
                      smoothing=0)
    bar._time = clock
    bar.start_t = bar.last_print_t = clock()
    clock.t += 5.0
    pg.add_compile_seconds(4.0)
    bar.update(2)
    assert bar.format_dict["rate"] == pytest.approx(2.0)
    bar.close()


def test_a_quiet_bar_silences_notices_until_closed(capsys):
    from lmcontrol import progress as pg

    bar = pg.progress(total=3, disable=True)
    assert not pg.notice("test.quiet-bar", "should not print")
    bar.close()
    bar.close()  # closing twice ends the silence once
    with pg.quiet():
        assert not pg.notice("test.quiet-bar", "should not print")
    assert pg.notice("test.quiet-bar", "printed once")
    assert not pg.notice("test.quiet-bar", "printed once")
    assert capsys.readouterr().err.count("printed once") == 1
    assert "should not print" not in capsys.readouterr().err


#: A kernel compiled (or loaded) in a fresh process: the cheapest one, the Bellman sweep, then
#: the assembly (two more); prints the notice count and whether compiled seconds were counted.
COMPILE = textwrap.dedent("""
    import sys, numpy as np
    import lmcontrol.kernels as k
    from lmcontrol import progress as pg
    def run():
        box_major = (np.arange(5, dtype=np.uint64), np.zeros(4, dtype=np.uint32), np.ones(4))
        k.bellman_sweep(box_major, np.ones((2, 2)), np.zeros(2), 1.5)
        k.assemble(np.zeros((2, 1, 2), dtype=np.int64), np.array([1.0]))
    if sys.argv[1] == "quiet":
        with pg.quiet():
            run()
    else:
        run()
    print("compiled", sorted({c[0] for c in k.COMPILATIONS}), pg.compile_seconds() > 0)
""")


def _compile_in(cache, mode: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    return subprocess.run([sys.executable, "-c", COMPILE, mode], capture_output=True,
                          text=True, check=True, timeout=600, env=env)


@pytest.mark.skipif(find_spec("numba") is None, reason="numba not installed")
def test_the_compile_notice_appears_once_and_only_when_compiling(tmp_path):
    """A fresh cache: the notice once (three kernels compile), the compilations listed and
    counted for the bars. The same cache again: loaded, not compiled, so no notice. A fresh
    cache under quiet: compiled, but silently."""
    from lmcontrol.kernels import COMPILE_NOTICE

    cold = _compile_in(tmp_path / "a", "loud")
    assert cold.stderr.count(COMPILE_NOTICE) == 1, cold.stderr
    assert "compiled ['assemble_rows', 'bellman_sweep', 'pack_rows'] True" in cold.stdout
    warm = _compile_in(tmp_path / "a", "loud")
    assert COMPILE_NOTICE not in warm.stderr
    assert "compiled [] False" in warm.stdout
    hushed = _compile_in(tmp_path / "b", "quiet")
    assert COMPILE_NOTICE not in hushed.stderr
    assert "compiled ['assemble_rows', 'bellman_sweep', 'pack_rows'] True" in hushed.stdout
