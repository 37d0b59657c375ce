"""The study notebooks run end to end at small sizes and produce their figures and conclusion.

Each notebook has one cell tagged ``parameters`` (papermill's convention); the test inserts a
cell with small values after it, exactly as papermill would, runs the notebook in a fresh
kernel with matplotlib's inline backend (so figures are displayed, as in Jupyter), and checks
that every figure was shown and saved and that the computed conclusion was displayed.
"""

from __future__ import annotations

from pathlib import Path

import pytest

NOTEBOOKS = {p.stem: p for p in sorted((Path(__file__).parent.parent / "notebooks")
                                        .glob("*.ipynb"))}
CI_PARAMETERS = {
    "gamma_study": {"BOXES": 12, "SAMPLES": 3, "SIM_SAMPLES": 1, "STEPS": 40, "FINE": 3,
                    "COARSE": 2},
    "grid_study": {"GRIDS": [10, 14, 18], "SAMPLES": 3, "SIM_SAMPLES": 1, "STEPS": 40},
    "solver_comparison": {"GRIDS": [8, 10], "SAMPLES": 3, "TIME_LIMIT": 30.0,
                          "SOLVERS": ["pi", "highs", "highspy", "clarabel"]},
}
FIGURES = {"gamma_study": ["gamma_sweep.png", "lyapunov_measure_vs_gamma.png"],
           "grid_study": ["grid_convergence.png"],
           "solver_comparison": ["solver_comparison.png"]}


def test_every_notebook_is_tested_and_committed_without_outputs():
    nbformat = pytest.importorskip("nbformat")
    assert set(NOTEBOOKS) == set(CI_PARAMETERS), "a notebook without CI parameters"
    for path in NOTEBOOKS.values():
        nb = nbformat.read(path, as_version=4)
        tagged = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
        assert len(tagged) == 1, f"{path.name}: one cell tagged 'parameters'"
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert not cell.outputs and cell.execution_count is None, path.name
                assert "matplotlib.use(" not in cell.source, path.name  # figures show inline


def inject(nb, values: dict) -> None:
    """Insert a cell with ``values`` after the ``parameters`` cell (papermill's behaviour)."""
    import nbformat

    k = next(i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", []))
    src = "\n".join(f"{name} = {value!r}" for name, value in values.items())
    cell = nbformat.v4.new_code_cell(src)
    cell.metadata["tags"] = ["injected-parameters"]
    nb.cells.insert(k + 1, cell)


@pytest.mark.parametrize("name", sorted(CI_PARAMETERS))
def test_notebook_runs_and_concludes(name, tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend, as Jupyter
    nb = nbformat.read(NOTEBOOKS[name], as_version=4)
    inject(nb, {**CI_PARAMETERS[name], "OUT": str(tmp_path / "out")})
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    shown = sum("image/png" in o.get("data", {}) for o in outputs)
    assert shown == len(FIGURES[name]), f"{shown} figures displayed"
    for fig in FIGURES[name]:
        assert (tmp_path / "out" / fig).stat().st_size > 5000, fig
    markdown = [o["data"]["text/markdown"] for o in outputs if "text/markdown" in
                o.get("data", {})]
    assert markdown, "no computed conclusion displayed"
    conclusion = markdown[-1]
    assert conclusion == (tmp_path / "out" / "conclusion.md").read_text().rstrip("\n")
    assert "Run time" in conclusion and any(ch.isdigit() for ch in conclusion)
    errors = [o for o in outputs if o.get("output_type") == "error"]
    assert not errors
