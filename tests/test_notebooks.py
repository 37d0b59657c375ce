"""The study notebooks run end to end at small sizes and conclude what their own data says.

Each notebook has one cell tagged ``parameters`` (papermill's convention); the test inserts a
cell with small values after it, exactly as papermill would, runs the notebook in a fresh
kernel with matplotlib's inline backend (so figures are displayed, as in Jupyter), and checks
that every figure was shown and saved and that the computed conclusion was displayed.

Each notebook runs at two parameter sets (:data:`CI_PARAMETERS` and :data:`SECOND_PARAMETERS`,
chosen so that different branches of the conclusion are taken: one grid or several, an
infeasible grid in the middle or first). Its conclusion is then checked against numbers this
file recomputes from the results table the notebook saves (``OUT/results.csv``): counts per
grid, changes between named grids, fitted slopes. A probe cell appended after the notebook
reads the drawn figures back (legends against data points, colour limits, hollow markers).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

NOTEBOOKS = {p.stem: p for p in sorted((Path(__file__).parent.parent / "notebooks")
                                        .glob("*.ipynb"))}
CI_PARAMETERS = {
    "adaptive_study": {"REFERENCE": 12, "BASE": 5, "MAX_BOXES": 48, "FRACTION": 0.25,
                       "SAMPLES": 4, "STATES": 200,
                       "STEPS": 40, "CARTPOLE_BASE": 3, "CARTPOLE_MAX_BOXES": 700,
                       "CARTPOLE_REFERENCE": [4, 4, 8, 8], "CARTPOLE_SAMPLES": 2,
                       "CARTPOLE_STATES": 150, "CARTPOLE_STEPS": 80},
    "gamma_study": {"BOXES": 12, "SAMPLES": 3, "SIM_SAMPLES": 1, "STEPS": 40, "FINE": 3,
                    "COARSE": 2},
    "grid_study": {"GRIDS": [10, 14, 18], "SAMPLES": 3, "SIM_SAMPLES": 1, "STEPS": 40},
    "solver_comparison": {"GRIDS": [8, 10], "SAMPLES": 3, "TIME_LIMIT": 30.0,
                          "SOLVERS": ["pi", "highs", "highspy", "clarabel"]},
}
#: A second set: other sizes, a grid infeasible first (grid study), a single grid (solvers),
#: one paper case by another indicator and no cart-pole (adaptive study).
SECOND_PARAMETERS = {
    "adaptive_study": {"CASES": ["case1_damping_sigma0.1"], "REFERENCE": 14, "BASE": 5,
                       "MAX_BOXES": 70, "FRACTION": 0.25, "INDICATOR": "residual", "SAMPLES": 3,
                       "STATES": 150, "STEPS": 30, "CARTPOLE_BASE": 0},
    "gamma_study": {"BOXES": 10, "SAMPLES": 2, "SIM_SAMPLES": 2, "STEPS": 30, "FINE": 4,
                    "COARSE": 1},
    "grid_study": {"GRIDS": [9, 12, 16], "SAMPLES": 2, "SIM_SAMPLES": 2, "STEPS": 30,
                   "GAMMA": 1.03},
    "solver_comparison": {"GRIDS": [12], "SAMPLES": 2, "TIME_LIMIT": 30.0,
                          "SOLVERS": ["pi", "highs", "clarabel"]},
}
SETS = {"ci": CI_PARAMETERS, "second": SECOND_PARAMETERS}
RUNS = [(name, s) for name in sorted(CI_PARAMETERS) for s in SETS]
FIGURES = {"adaptive_study": ["adaptive_partitions.png", "adaptive_vs_uniform.png"],
           "gamma_study": ["gamma_sweep.png", "lyapunov_measure_vs_gamma.png"],
           "grid_study": ["grid_convergence.png"],
           "solver_comparison": ["solver_comparison.png"]}

#: Appended after the notebook: the drawn data of every figure the notebook keeps in a variable.
PROBE = r'''
import json as _json

import numpy as _np
from matplotlib.backends.backend_agg import FigureCanvasAgg as _Canvas
from matplotlib.figure import Figure as _Figure
from matplotlib.legend import Legend as _Legend


def _drawn(line):
    """A line's points in display coordinates, and 10 per segment between two drawn points."""
    with _np.errstate(invalid="ignore", divide="ignore"):
        pts = line.get_transform().transform(_np.asarray(line.get_xydata(), dtype=float))
    good = _np.all(_np.isfinite(pts), axis=1)
    out = [pts[good]]
    if line.get_linestyle() not in ("None", "none", "", " ") and len(pts) > 1:
        both = good[:-1] & good[1:]
        a, b = pts[:-1][both], pts[1:][both]
        t = _np.linspace(0.0, 1.0, 12)[1:-1, None, None]
        out.append((a + t * (b - a)).reshape(-1, 2))
    return _np.concatenate(out)


def _probe(fig):
    canvas = _Canvas(fig)  # a shown (closed) figure has lost its canvas: lay it out again
    canvas.draw()
    renderer = canvas.get_renderer()
    legends = [*fig.legends, *(c for a in fig.axes for c in a.get_children()
                               if isinstance(c, _Legend))]
    boxes = [leg.get_window_extent(renderer) for leg in legends]
    covered, panels = [], []
    for ax in fig.axes:
        for line in ax.get_lines():
            for x, y in _drawn(line):
                if ax.bbox.contains(x, y) and any(b.contains(x, y) for b in boxes):
                    covered.append([ax.get_title(), line.get_label(), float(x), float(y)])
        panels.append({"title": ax.get_title(),
                       "clims": [list(map(float, m.get_clim())) for m in ax.collections
                                 if hasattr(m, "get_clim") and m.get_array() is not None],
                       "hollow_x": sorted(float(x) for line in ax.get_lines()
                                          if str(line.get_markerfacecolor()) == "none"
                                          for x in line.get_xdata())})
    return {"covered": covered, "panels": panels,
            "legend_texts": [t.get_text() for leg in legends for t in leg.get_texts()],
            "suptitle": fig.get_suptitle()}


print("PROBE " + _json.dumps({k: _probe(v) for k, v in dict(globals()).items()
                              if isinstance(v, _Figure) and not k.startswith("_")}))
'''


def test_every_notebook_is_tested_and_committed_without_outputs():
    nbformat = pytest.importorskip("nbformat")
    for parameters in SETS.values():
        assert set(NOTEBOOKS) == set(parameters), "a notebook without test parameters"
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


@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    """``executed(name, set)``: the notebook run once per module at that parameter set, as
    ``(outputs of its own cells, probe facts, output folder, parameters)``."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    cache: dict = {}

    def run(name: str, which: str):
        if (name, which) not in cache:
            folder = tmp_path_factory.mktemp(f"{name}-{which}")
            nb = nbformat.read(NOTEBOOKS[name], as_version=4)
            inject(nb, {**SETS[which][name], "OUT": str(folder / "out")})
            nb.cells.append(nbformat.v4.new_code_cell(PROBE))
            client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                             resources={"metadata": {"path": str(folder)}})
            with pytest.MonkeyPatch.context() as mp:
                mp.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend
                client.execute()
            probe = "".join(o.get("text", "") for o in nb.cells[-1].outputs)
            assert probe.startswith("PROBE "), probe[-2000:]
            outputs = [o for c in nb.cells[:-1] if c.cell_type == "code" for o in c.outputs]
            cache[name, which] = (outputs, json.loads(probe[6:]), folder / "out",
                                  {**SETS[which][name]})
        return cache[name, which]

    return run


@pytest.mark.parametrize(("name", "which"), RUNS)
def test_notebook_runs_and_concludes(name, which, executed):
    outputs, _, out, _ = executed(name, which)
    shown = sum("image/png" in o.get("data", {}) for o in outputs)
    assert shown == len(FIGURES[name]), f"{shown} figures displayed"
    for fig in FIGURES[name]:
        assert (out / fig).stat().st_size > 5000, fig
    markdown = [o["data"]["text/markdown"] for o in outputs if "text/markdown" in
                o.get("data", {})]
    assert markdown, "no computed conclusion displayed"
    conclusion = markdown[-1]
    assert conclusion == (out / "conclusion.md").read_text().rstrip("\n")
    assert "Run time" in conclusion and any(ch.isdigit() for ch in conclusion)
    errors = [o for o in outputs if o.get("output_type") == "error"]
    assert not errors


@pytest.mark.parametrize(("name", "which"), RUNS)
def test_no_key_covers_a_point(name, which, executed):
    _, probe, _, _ = executed(name, which)
    assert probe, "no figure kept in a variable"
    for figure, facts in probe.items():
        assert facts["legend_texts"], f"{figure}: no key"
        assert not facts["covered"], f"{figure}: points under a key: {facts['covered'][:5]}"


@pytest.mark.parametrize(("name", "which"), RUNS)
def test_conclusion_is_what_the_results_say(name, which, executed):
    pd = pytest.importorskip("pandas")
    outputs, probe, out, values = executed(name, which)
    table = pd.read_csv(out / "results.csv")
    conclusion = (out / "conclusion.md").read_text()
    CHECKS[name](conclusion, table, probe, values)


def _line(conclusion: str, head: str) -> str:
    found = [ln for ln in conclusion.splitlines() if ln.startswith(f"- **{head}**")]
    assert len(found) == 1, f"one line for {head!r}: {found}"
    return found[0]


def pct(x: float) -> str:
    return f"{100 * x:.2f}%"


# ------------------------------------------------------------------------- solver comparison
def check_solver_comparison(conclusion, table, probe, values) -> None:
    """Each grid's line counts that grid's runs only; the closing line counts them all."""
    assert sorted(set(table["n"])) == sorted(values["GRIDS"])
    for n, t in table.groupby("n"):
        line = _line(conclusion, f"{n} x {n} boxes")
        ok = t[t["status"] == "optimal"]
        split = ok[ok["multi_control_boxes"] > 0]
        assert f"{len(ok)} of {len(t)} runs certified optimal" in line, line
        for got, total in re.findall(r"(\d+) of (?:these )?(\d+)", line):
            assert int(got) <= int(total) <= len(t), line  # nothing counted from other grids
        if len(ok):
            fast = re.search(r"fastest certified (\S+) (\S+) in", line).groups()
            slow = re.search(r"slowest (\S+) (\S+) in", line).groups()
            runs = {(r.solver, r.form): r.solve_s for r in ok.itertuples()}
            assert runs[fast] == ok["solve_s"].min() and runs[slow] == ok["solve_s"].max()
            assert (f"{len(ok) - len(split)} of these {len(ok)} certified runs put every box on "
                    f"exactly one control, {len(split)} split") in line, line
            for r in split.itertuples():
                assert f"{r.solver} {r.form}" in line.split("split")[1], line
    together = [ln for ln in conclusion.splitlines() if "grid" in ln and "**" in ln
                and "boxes**" not in ln]
    assert len(together) == 1, together
    cert = table[table["status"] == "optimal"]
    assert f"{len(cert)} of {len(table)} runs certified optimal" in together[0]
    if len(cert):
        assert f"at most {cert['duality_gap'].max():.1e}" in together[0]


# ------------------------------------------------------------------------------ grid study
def _grid_case(line, rs, gamma) -> None:
    solved = rs[rs["status"] == "optimal"]
    known = rs[np.isfinite(rs["gamma_max"])]
    if len(solved) >= 2:
        prev, fine = solved.iloc[-2], solved.iloc[-1]
        d = abs(fine["objective"] - prev["objective"]) / abs(fine["objective"])
        assert (f"from {prev['n']}^2 to {fine['n']}^2 the optimal cost changes by "
                f"{pct(d)}") in line, line
        assert np.all(solved["reference_n"] == fine["n"]) and fine["agreement"] == 1.0
        for r in solved.iloc[:-1].itertuples():
            assert f"{100 * r.agreement:.1f}% at {r.n}^2" in line, line
        close = np.abs(solved["attracted"].to_numpy() - fine["attracted"]) <= 0.01
        k = len(close) - 1
        while k > 0 and close[k - 1]:
            k -= 1
        assert f"{pct(fine['attracted'])} at {fine['n']}^2" in line
        within = re.findall(r"within 1 percentage point of it from (\d+)\^2 on", line)
        assert within == ([str(solved.iloc[k]["n"])] if k < len(solved) - 1 else []), line
        assert ("no coarser grid is within" in line) == (k == len(solved) - 1), line
    if len(known) >= 2:
        a, b = known.iloc[-2], known.iloc[-1]
        d = abs(b["gamma_max"] - a["gamma_max"]) / b["gamma_max"]
        assert f"{pct(d)} ({a['gamma_max']:.4f} -> {b['gamma_max']:.4f})" in line, line
    for r in rs[rs["status"] != "optimal"].itertuples():
        assert f"on {r.n}^2 the solve is {r.status} at gamma = {gamma}" in line, line
    named = re.findall(r"from (\d+)\^2 to (\d+)\^2", line)
    assert len(named) == len(set(named)), f"a pair of grids named twice: {line}"
    assert {int(n) for n in re.findall(r"(\d+)\^2", line)} <= set(rs["n"]), line


def check_grid_study(conclusion, table, probe, values) -> None:
    """Per case: the changes between the grids it names, the infeasible grids named and
    drawn hollow; the slopes refitted from the warm timings of the first case."""
    gamma = values.get("GAMMA", 1.05)
    cases = list(dict.fromkeys(table["case"]))
    for case in cases:
        _grid_case(_line(conclusion, case), table[table["case"] == case], gamma)
    rs = table[table["case"] == cases[0]]
    N = rs["N"].to_numpy(dtype=float)
    timing = conclusion.split("N^slope")[1]
    assert "after a" in timing and "warm-up" in timing
    for stage, label in [("build", "build"), ("gamma_max_s", "gamma_max"), ("solve", "solve"),
                         ("certify", "certify"), ("simulate", "simulate")]:
        t = rs[stage].to_numpy(dtype=float)
        ok = np.isfinite(t) & (t > 0)
        if ok.sum() > 1:
            slope = np.polyfit(np.log(N[ok]), np.log(t[ok]), 1)[0]
            assert f"{label} {slope:.2f}" in timing, timing
    figure = probe["fig_grid"]
    unsolved = table[table["status"] != "optimal"]
    if len(unsolved):
        assert any("infeasible" in t for t in figure["legend_texts"]), figure["legend_texts"]
        for panel in ("optimal cost", "policy agreement", "closed loop"):
            drawn = next(p for p in figure["panels"] if p["title"].startswith(panel))
            assert sorted(drawn["hollow_x"]) == sorted(unsolved["N"].astype(float)), panel


def test_a_grid_study_run_meets_an_infeasible_grid(executed):
    """The hollow-marker checks above are not vacuous: one of the two runs has one."""
    pd = pytest.importorskip("pandas")
    statuses = [pd.read_csv(executed("grid_study", which)[2] / "results.csv")["status"]
                for which in SETS]
    assert any((s != "optimal").any() for s in statuses)


# ----------------------------------------------------------------------------- gamma study
def check_gamma_study(conclusion, table, probe, values) -> None:
    """Per case: the attracted fractions at gamma 1, at its best and near 1.05, the growth
    of cost and measure; the verdict counts; the measure panels share one colour scale."""
    short = 0
    for case, rs in table.groupby("case", sort=False):
        line = _line(conclusion, case)
        best = rs["attracted"].max()
        start = rs.loc[rs["attracted"] >= 0.99 * best, "gamma"].iloc[0]
        near = rs.iloc[int(np.argmin(np.abs(rs["gamma"].to_numpy() - 1.05)))]
        first, last = rs.iloc[0], rs.iloc[-1]
        short += first["attracted"] < 0.99 * best
        for text in [f"attracts {pct(first['attracted'])} of the initial states",
                     f"({pct(best)}) at gamma = {start:.3f}",
                     f"at gamma = {near['gamma']:.3f} it is {pct(near['attracted'])} "
                     f"({pct(near['attracted_exit'])} under the exit rule)",
                     f"grows {last['objective'] / first['objective']:.1f}-fold from gamma = 1 "
                     f"to {last['gamma']:.4f}",
                     f"mass {last['mu_mass'] / first['mu_mass']:.1f}-fold",
                     f"{int(rs['changed'].sum())} box-control changes",
                     f"[{first['gamma_max_lower']:.5f}, {first['gamma_max_upper']:.5f}]"]:
            assert text in line, (text, line)
    n_cases = table["case"].nunique()
    assert (f"in {short} of {n_cases} cases" in conclusion) or (
        short == 0 and "already reaches that level in every case swept" in conclusion), conclusion
    measure = [p for p in probe["fig_measure"]["panels"] if p["title"]]
    first_case = table["case"].iloc[0]
    assert len(measure) == 3 and all(first_case in p["title"] for p in measure)
    clims = [tuple(c) for p in measure for c in p["clims"]]
    assert len(clims) == 3 and len(set(clims)) == 1, clims


# -------------------------------------------------------------------------- adaptive study
def _adaptive_measured(line, r, gamma) -> None:
    if r.status != "optimal":
        assert f"{r.partition} ({r.boxes} boxes) is {r.status} at gamma = {gamma}" in line, line
        return
    assert (f"{r.partition} ({r.boxes} boxes) attracts {pct(r.attracted)} "
            f"({pct(r.attracted_exit)} under the exit rule) at closed-loop cost {r.cost:.4g} "
            f"in {r.seconds:.2f} s") in line, line
    # one rollout read under both rules: a state kept (never lost) ends where it ends when
    # saturated, so the exit rule attracts no state the saturated run does not
    assert r.attracted_exit <= r.attracted


def _adaptive_verdict(line, a, u) -> int:
    """The comparison of the adaptive row with one uniform row; -1, 0, 1: fewer, as many,
    more states (None where either is unsolved)."""
    named = f"states than {u.partition} (" in line or f"states as {u.partition} (" in line
    if a.status != "optimal" or u.status != "optimal":
        assert not named, line
        return None
    d = 100 * (a.attracted - u.attracted)
    cost = "lower" if a.cost < u.cost else "higher" if a.cost > u.cost else "the same"
    if abs(d) <= 0.5:
        text = f"as many states as {u.partition} (within 0.5 points: {d:+.2f} points)"
    else:
        text = f"{'more' if d > 0 else 'fewer'} states than {u.partition} ({d:+.2f} points)"
    assert f"{text} at {cost} closed-loop cost ({a.cost / u.cost:.2f} x its)" in line, line
    return 0 if abs(d) <= 0.5 else int(np.sign(d))


def check_adaptive_study(conclusion, table, probe, values) -> None:
    """Per problem: every partition's measurements, the adaptive run's verdicts against the
    uniform grid of equal boxes and the reference grid, its rounds; the counts of the closing
    line; the uniform grids' sizes; the hollow markers at the unsolved partitions."""
    gamma = values.get("GAMMA", 1.05)
    cases = values.get("CASES", ["case1_damping_sigma0.1", "case2_erasure0.15",
                                 "case2_erasure0.5"])
    names = list(dict.fromkeys(table["case"]))
    assert sorted(names) == sorted(cases + (["cartpole4d_damping_sigma0.1"]
                                            if values.get("CARTPOLE_BASE", 4) else []))
    counts, cheaper, solved = [], 0, 0
    for name in names:
        line = _line(conclusion, name)
        rs = {r.kind: r for r in table[table["case"] == name].itertuples()}
        a, eq, ref = rs["adaptive"], rs["equal"], rs["reference"]
        cart = name.startswith("cartpole")
        q = 4 if cart else 2
        limit = values["CARTPOLE_MAX_BOXES"] if cart else values["MAX_BOXES"]
        assert a.boxes <= a.last_boxes <= limit
        assert eq.boxes == max(2, round(a.boxes ** (1 / q))) ** q
        assert ref.boxes == (np.prod(values["CARTPOLE_REFERENCE"]) if cart
                             else values["REFERENCE"] ** 2)
        for r in (a, eq, ref):
            _adaptive_measured(line, r, gamma)
        assert f"(round {a.chosen_round:.0f} of {a.rounds:.0f}" in line, line
        assert ("are not certified" in line) == (a.last_boxes != a.boxes), line
        for u in (eq, ref):
            v = _adaptive_verdict(line, a, u)
            if u is eq and v is not None:
                counts.append(v)
                cheaper += a.cost < eq.cost
        solved += a.status == "optimal"
        levels = [c for c in table.columns if c.startswith("level_")]
        if cart:
            for c in levels:
                assert f"{c[6:]} {getattr(a, c):.2f}" in line, line
    closing = [ln for ln in conclusion.splitlines() if ln.startswith("At equal numbers")]
    assert len(closing) == 1, closing
    assert (f"in the {len(counts)} of {len(names)} problems where both are solved, the adaptive "
            f"partition attracts more states in {counts.count(1)}, as many (within 0.5 points) in "
            f"{counts.count(0)} and fewer in {counts.count(-1)}; its closed-loop cost is lower "
            f"in {cheaper} of {len(counts)}") in closing[0], closing[0]
    titles = [p["title"] for p in probe["fig_partition"]["panels"]]
    for name in names:
        a = table[(table["case"] == name) & (table["kind"] == "adaptive")].iloc[0]
        assert any(t.startswith(f"{name}\n{a.boxes} boxes") for t in titles), titles
    for k, kind in enumerate(("adaptive", "equal", "reference")):
        rs = table[table["kind"] == kind].set_index("case").reindex(names)
        hollow = [i + 0.2 * (k - 1) for i, st in enumerate(rs["status"]) if st != "optimal"]
        for panel in probe["fig_compare"]["panels"][:3]:
            drawn = [x for x in panel["hollow_x"] if abs(x - round(x) - 0.2 * (k - 1)) < 1e-9]
            assert np.allclose(drawn, hollow), (kind, panel["hollow_x"], hollow)


def test_an_adaptive_study_run_meets_an_unsolved_partition(executed):
    """The hollow-marker checks above are not vacuous: one of the runs has one."""
    pd = pytest.importorskip("pandas")
    statuses = [pd.read_csv(executed("adaptive_study", which)[2] / "results.csv")["status"]
                for which in SETS]
    assert any((s != "optimal").any() for s in statuses)


CHECKS = {"solver_comparison": check_solver_comparison, "grid_study": check_grid_study,
          "gamma_study": check_gamma_study, "adaptive_study": check_adaptive_study}
