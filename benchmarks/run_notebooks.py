"""Run the study notebooks at their own (full) parameters and keep what they concluded.

Each notebook in ``notebooks/`` is executed in a fresh kernel as it is committed (the values of
its ``parameters`` cell are the study's; ``--set NAME=VALUE`` overrides one, papermill-style, in
an injected cell), with ``OUT`` pointing at ``<out>/<notebook>/``. Kept there: the executed
notebook (outputs included), the figures the notebook saves, the table its conclusion is
computed from (``results.csv``, one row per run, grid or gamma) and that ``conclusion.md``;
``<out>/conclusions.md`` collects every conclusion with the run's machine line and run time.
The small values the test suite runs them at are in ``tests/test_notebooks.py``.

Usage::

    python benchmarks/run_notebooks.py                         # all four, full parameters
    python benchmarks/run_notebooks.py grid_study --set "GRIDS=[20, 50, 100]"
    python benchmarks/run_notebooks.py adaptive_study --set CARTPOLE_BASE=0   # 2-d cases only

Default output: ``benchmarks/results/notebooks`` (ignored by git). Needs the ``notebooks``
extra (``pip install -e .[notebooks]``).
"""

from __future__ import annotations

import argparse
import ast
import sys
import time
from pathlib import Path

from common import RESULTS, machine

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"


def _override(text: str) -> tuple[str, object]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip().isidentifier():
        raise argparse.ArgumentTypeError(f"--set {text!r}: write NAME=VALUE, e.g. BOXES=50")
    try:
        return name.strip(), ast.literal_eval(value.strip())
    except (ValueError, SyntaxError):
        raise argparse.ArgumentTypeError(
            f"--set {text!r}: the value must be a Python literal (a number, list or string "
            "in quotes)") from None


def run(name: str, values: dict, out: Path, timeout: float) -> tuple[float, str]:
    """Execute one notebook with ``values`` injected after its parameters cell; return the
    wall time and its conclusion."""
    import nbclient
    import nbformat

    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    k = next(i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", []))
    cell = nbformat.v4.new_code_cell("\n".join(f"{key} = {val!r}" for key, val in
                                               {**values, "OUT": str(folder)}.items()))
    cell.metadata["tags"] = ["injected-parameters"]
    nb.cells.insert(k + 1, cell)
    t0 = time.perf_counter()
    client = nbclient.NotebookClient(nb, timeout=timeout, kernel_name="python3",
                                     resources={"metadata": {"path": str(folder)}})
    try:
        client.execute()
    finally:
        nbformat.write(nb, folder / f"{name}.ipynb")
    seconds = time.perf_counter() - t0
    return seconds, (folder / "conclusion.md").read_text().strip()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    available = sorted(p.stem for p in NOTEBOOKS.glob("*.ipynb"))
    ap.add_argument("names", nargs="*", help=f"notebooks (default: all of {available})")
    ap.add_argument("--set", dest="overrides", action="append", type=_override, default=[],
                    metavar="NAME=VALUE", help="override one parameter (repeatable)")
    ap.add_argument("--out", default=str(RESULTS / "notebooks"))
    ap.add_argument("--timeout", type=float, default=7200.0, help="seconds per cell")
    args = ap.parse_args(argv)
    names = args.names or available
    unknown = sorted(set(names) - set(available))
    if unknown:
        ap.error(f"unknown notebook(s) {unknown}; choose from {available}")
    out = Path(args.out)
    head = machine()
    print(head, flush=True)
    sections = []
    for name in names:
        values = dict(args.overrides)
        print(f"{name}: running" + (f" with {values}" if values else " at its own parameters"),
              flush=True)
        seconds, conclusion = run(name, values, out, args.timeout)
        print(f"{name}: {seconds:.0f} s\n{conclusion}\n", flush=True)
        sections.append(f"## {name} ({seconds:.0f} s{', ' + repr(values) if values else ''})"
                        f"\n\n{conclusion}\n")
    path = out / "conclusions.md"
    path.write_text(f"# Study notebooks\n\n{head}; finished {time.strftime('%Y-%m-%d %H:%M')}"
                    "\n\n" + "\n".join(sections))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
