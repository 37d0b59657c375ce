"""The command line: `paper` writes every figure with the right data, `solve` writes a solution
that loads, `compare` prints a narrow aligned table and no solver banner, every option has
help with its default and choices."""

from __future__ import annotations

import argparse
import json
import os
import re
import warnings

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol.apps import paper as paper_module
from lmcontrol.apps.cli import COMPARE_COLUMNS, NARROW, build_parser, main
from lmcontrol.apps.paper import PAPER_CASES


@pytest.fixture(scope="module")
def quick_paper(tmp_path_factory):
    """`lmcontrol paper --quick`, with the figures it drew kept for inspection."""
    out = tmp_path_factory.mktemp("paper")
    drawn: dict[str, object] = {}
    original = paper_module._Figures.write

    def keep(self, stem, figure):
        drawn[stem] = figure.axes
        return original(self, stem, figure)

    paper_module._Figures.write = keep
    old = os.umask(0o022)
    try:
        rc = main(["paper", "--quick", "--out", str(out), "--quiet"])
    finally:
        os.umask(old)
        paper_module._Figures.write = original
    return rc, out, drawn


def test_paper_quick_writes_all_files(quick_paper):
    rc, out, _ = quick_paper
    assert rc == 0
    report = json.loads((out / "report.json").read_text())
    assert [c["case"] for c in report["cases"]] == [c.case for c in PAPER_CASES]
    # read off the cases' systems, not written in by hand
    assert report["settings"]["controls"] == lmc.systems.cart_pendulum().n_controls == 17
    for c in report["cases"]:
        for key in ("case", "gamma", "solver", "status", "objective", "certificate_ok",
                    "attracted_fraction", "paper_attracted_fraction"):
            assert key in c
        assert c["status"] == "optimal" and c["certificate_ok"] is True
        assert c["gamma"] > 1
        assert 0.0 <= c["attracted_fraction"] <= 1.0
    names = [n for v in report["figures"].values() for n in v]
    assert "phase_portrait.png" in names and len(names) == 15
    assert {"case1_damping_sigma0.1_trajectory_u.png",
            "case1_damping_sigma0.1_trajectory_x.png"} <= set(names)
    for name in names:
        assert (out / name).stat().st_size > 1000
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    md = (out / "report.md").read_text()
    assert all(f"]({n})" in md for n in names)
    # written with the umask's mode (0o644 under umask 022), not mkstemp's 0o600
    for path in out.iterdir():
        assert path.stat().st_mode & 0o777 == 0o644, path.name


def test_paper_table_and_figure_data_are_those_before_the_refactor(quick_paper):
    """Issue 20's identity check: the quick paper's numbers and every drawn datum."""
    from test_identity import check_paper

    _, out, drawn = quick_paper
    check_paper(json.loads((out / "report.json").read_text()), drawn)


def test_paper_figures_draw_the_right_data(quick_paper):
    _, out, drawn = quick_paper
    report = json.loads((out / "report.json").read_text())
    for case, row in zip(PAPER_CASES, report["cases"], strict=True):
        ax = drawn[f"{case.case}_attraction_curve"][0]
        curve, ref = ax.get_lines()
        # the dashed reference at the paper's percentage: 100, 97, 66 (not 1, 0.97, 0.66)
        np.testing.assert_allclose(ref.get_ydata(), 2 * [100 * case.paper_attracted_fraction])
        assert curve.get_ydata()[-1] == pytest.approx(100 * row["attracted_fraction"])
        np.testing.assert_allclose(curve.get_xdata()[:3], [0, 0.1, 0.2])  # seconds, dt = 0.1
        assert ax.get_xlabel() == "time [s]" and ax.get_ylim() == (0, 105)
        # every title names the case and gamma; every colour bar has a label with a unit
        for stem, axes in drawn.items():
            if stem.startswith(case.case):
                assert case.title in axes[0].get_title(), stem
                assert f"γ = {row['gamma']:.4g}" in axes[0].get_title(), stem
                for cax in axes[1:]:
                    assert re.search(r"\[.+\]", cax.get_ylabel()), (stem, cax.get_ylabel())
    u_ax = drawn["case1_damping_sigma0.1_trajectory_u"][0]
    values, edges, _ = u_ax.patches[0].get_data()
    assert values.size == 100 and edges[-1] == pytest.approx(10.0)
    # box controls from the policy, the saturated LQR inside the target: all within the set
    controls = lmc.systems.cart_pendulum().controls[:, 0]
    assert np.isin(values, controls).any() and np.all(np.abs(values) <= 80)
    assert u_ax.get_ylabel() == "u [N]"


def test_paper_other_format_and_dpi(tmp_path):
    out = tmp_path / "svg"
    rc = main(["paper", "--quick", "--boxes", "10", "--format", "svg", "--dpi", "60",
               "--out", str(out), "--quiet"])
    assert rc == 0
    report = json.loads((out / "report.json").read_text())
    assert report["settings"]["figure_format"] == "svg" and report["settings"]["dpi"] == 60
    names = [n for v in report["figures"].values() for n in v]
    assert names and all(n.endswith(".svg") for n in names)
    assert all((out / n).read_text().lstrip().startswith("<?xml") for n in names)
    assert "](phase_portrait.svg)" in (out / "report.md").read_text()
    with pytest.raises(SystemExit):
        main(["paper", "--format", "gif"])


def test_solvers_lists_backends_narrowly(capsys):
    assert main(["solvers"]) == 0
    out = capsys.readouterr().out
    assert "highs" in out and "pi" in out
    lines = out.splitlines()
    assert max(len(line) for line in lines) <= NARROW
    # aligned: every row's second column starts where the header's does
    col = lines[1].index("installed")
    assert all(line[col:col + 3] in ("yes", "no ") for line in lines[2:])
    assert main(["solvers", "--wide"]) == 0
    assert max(len(line) for line in capsys.readouterr().out.splitlines()) > NARROW


def test_solve_writes_a_solution_that_loads_and_json(tmp_path, capsys):
    path, js = tmp_path / "sol.lmc", tmp_path / "sol.json"
    rc = main(["solve", "--boxes", "10", "--samples", "3", "--solver", "pi", "--gamma", "1.05",
               "--out", str(path), "--json", str(js), "--quiet"])
    assert rc == 0
    sol = lmc.Solution.load(path)
    assert sol.ok and sol.V.shape == (100,) and sol.grid.shape == (10, 10)
    system = lmc.systems.cart_pendulum(noise="damping", sigma=0.1)
    model = lmc.discretize(system, boxes=(10, 10), samples_per_box=3, quiet=True)
    np.testing.assert_array_equal(sol.policy, lmc.solve(model, 1.05, "pi").policy)
    data = json.loads(js.read_text())
    assert data["status"] == "optimal" and len(data["V"]) == 100 and len(data["policy"]) == 100
    assert data["certificate"]["ok"] is True


def test_compare_prints_a_narrow_table_and_no_solver_output(tmp_path, capfd):
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        rc = main(["compare", "--boxes", "8", "--samples", "3", "--solvers",
                   "highs,highspy,clarabel,osqp,pi", "--out", str(tmp_path), "--quiet"])
    out, err = capfd.readouterr()
    rows = json.loads((tmp_path / "compare.json").read_text())
    assert rc == (0 if all(r["status"] == "optimal" for r in rows) else 1)  # issue 22
    lines = out.splitlines()[2:]
    header = lines[0].split()
    assert header == list(COMPARE_COLUMNS)
    table = lines[1:11]
    assert all(len(line) <= NARROW for line in lines[:11])
    # aligned: each column's header ends where its right-aligned values end
    end = lines[0].index("seconds") + len("seconds")
    assert all(len(line) == end for line in table)
    assert {line.split()[0] for line in table} == {"highs", "highspy", "clarabel", "osqp", "pi"}
    # nothing from the solvers: no HiGHS banner, no OSQP/Clarabel log, no cvxpy warning
    for text in (out, err):
        assert "HiGHS" not in text and "Running" not in text and "OSQP v" not in text
        assert "Warning" not in text
    assert not [w for w in seen if issubclass(w.category, UserWarning)]
    assert {r["solver"] for r in rows} == {"highs", "highspy", "clarabel", "osqp", "pi"}
    assert (tmp_path / "compare.csv").read_text().startswith("solver,form,status")


def test_compare_wide_prints_every_column(tmp_path, capsys):
    assert main(["compare", "--boxes", "8", "--samples", "3", "--solvers", "pi", "--wide",
                 "--out", str(tmp_path), "--quiet"]) == 0
    out = capsys.readouterr().out
    for col in ("rel_objective_error", "primal_residual", "complementarity", "compile_s",
                "version"):
        assert col in out


def test_the_osqp_warning_goes_to_the_log():
    # OSQP at its iteration limit makes cvxpy warn; the warning lands in the solution's log
    system = lmc.systems.cart_pendulum(noise="damping", sigma=0.1, substeps=4)
    model = lmc.discretize(system, boxes=(8, 8), samples_per_box=3, quiet=True)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        sol = lmc.solve(model, 1.05, "osqp", max_iter=50)
    assert not seen
    assert "UserWarning" in sol.log or "OSQP" in sol.log


def test_gamma_max_prints(capsys):
    assert main(["gamma-max", "--boxes", "8", "--samples", "3", "--quiet"]) == 0
    assert "gamma" in capsys.readouterr().out.lower()


def test_bad_model_file_is_a_clean_error(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    assert main(["solve", "--model", str(bad)]) == 2
    assert "not a readable lmcontrol model" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["solve", "--form", "middle"], ["nonsense"],
                                  ["solve", "--solver", "nope"]])
def test_argument_errors_exit_2(argv):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise AssertionError("no subcommands")


def test_help_lists_every_option_with_its_default_and_choices(capsys):
    parser = build_parser()
    commands = _subcommands(parser)
    assert set(commands) == {"paper", "solve", "compare", "solvers", "gamma-max", "warmup"}
    for name, sub in commands.items():
        with pytest.raises(SystemExit):
            main([name, "--help"])
        text = " ".join(capsys.readouterr().out.split())  # unwrap the help's line breaks
        for action in sub._actions:
            if not action.option_strings or action.dest == "help":
                continue
            flag = action.option_strings[-1]
            assert flag in text, (name, flag)
            assert action.help and len(action.help) > 10, (name, flag, "no help text")
            default = action.default
            if default is not None and default is not False:
                assert f"(default: {default})" in text, (name, flag, default)
            for choice in action.choices or ():
                assert str(choice) in text, (name, flag, choice)
    # `python -m lmcontrol` is the same program
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-m", "lmcontrol", "--version"], capture_output=True,
                         text=True, check=True)
    assert run.stdout.strip() == f"lmcontrol {lmc.__version__}"


# ----------------------------------------------------------------------------- issue 9, item 7


def _error(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("lmcontrol: error: ") and "Traceback" not in err
    return err


@pytest.mark.parametrize("argv, words", [
    (["solve", "--out", "{file}/sol.json"], ["--out", "is a file"]),
    (["solve", "--out", "{dir}"], ["--out", "is a folder"]),
    (["solve", "--save-model", "{file}/m.npz"], ["--save-model"]),
    (["solve", "--json", "{dir}"], ["--json", "is a folder"]),
    (["compare", "--out", "{file}"], ["--out", "not a folder"]),
    (["paper", "--out", "{file}/sub"], ["--out"]),
    (["compare", "--forms", "Primal"], ["--forms", "'Primal'", "'primal', 'dual'"]),
    (["compare", "--forms", "primal,"], ["--forms"]),
    (["compare", "--solvers", "pi,nosuch"], ["nosuch"]),
    (["solve", "--gamma", "-1"], ["--gamma"]),
    (["solve", "--gamma", "nan"], ["--gamma"]),
    (["solve", "--time-limit", "0"], ["--time-limit"]),
    (["solve", "--boxes", "0"], ["--boxes"]),
    (["gamma-max", "--samples", "-2"], ["--samples"]),
])
def test_bad_arguments_and_outputs_fail_before_any_work(tmp_path, capsys, no_work, argv,
                                                        words):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    argv = [a.format(file=a_file, dir=tmp_path) for a in argv]
    assert main(argv) == 2
    err = _error(capsys)
    for w in words:
        assert w in err, (w, err)


def test_unwritable_folder_is_caught_even_as_root(tmp_path, capsys, no_work, monkeypatch):
    import tempfile as _tempfile

    def read_only(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(_tempfile, "TemporaryFile", read_only)
    assert main(["solve", "--out", str(tmp_path / "sol.json")]) == 2
    assert "not writable" in _error(capsys)


def test_unexpected_failure_is_one_line_not_a_traceback(capsys, monkeypatch):
    import lmcontrol as lmc

    def boom(*args, **kwargs):
        raise ZeroDivisionError("boom")

    monkeypatch.setattr(lmc, "discretize", boom)
    assert main(["solve", "--boxes", "6", "--samples", "2"]) == 1  # no usage error (issue 22)
    err = _error(capsys)
    assert "ZeroDivisionError: boom" in err and "bug" in err


def test_good_out_paths_in_existing_folders_work(tmp_path, capsys):
    (tmp_path / "new" / "deeper").mkdir(parents=True)
    (tmp_path / "new2").mkdir()
    path = tmp_path / "new" / "deeper" / "sol.lmc"
    js = tmp_path / "sol.json"
    assert main(["solve", "--boxes", "8", "--samples", "3", "--out", str(path), "--json",
                 str(js), "--save-model", str(tmp_path / "new2" / "m.npz"), "--quiet"]) == 0
    assert lmc.Solution.load(path).status == "optimal"
    assert json.loads(js.read_text())["status"] == "optimal"
    assert (tmp_path / "new2" / "m.npz").is_file()


@pytest.mark.parametrize("flag", ["--out", "--json", "--save-model"])
def test_a_file_in_a_missing_folder_is_refused_and_no_folder_created(tmp_path, capsys, no_work,
                                                                     flag):
    """Issue 22, item 7: `--out /nonexistent/x.lmc` created /nonexistent/."""
    missing = tmp_path / "nonexistent"
    assert main(["solve", flag, str(missing / "x.lmc")]) == 2
    err = _error(capsys)
    assert flag in err and "no such folder" in err and str(missing) in err
    assert not missing.exists()


def test_compare_and_paper_create_their_output_folder(tmp_path, capsys):
    """An output *folder* (compare's, paper's) is still created, parents included."""
    out = tmp_path / "a" / "cmp"
    assert main(["compare", "--boxes", "6", "--samples", "2", "--solvers", "pi", "--forms",
                 "primal", "--out", str(out), "--quiet"]) == 0
    assert (out / "compare.csv").is_file() and (out / "compare.json").is_file()


# ----------------------------------------------------------------------------- issue 19
@pytest.mark.parametrize("argv, flag", [
    (["solve", "--out", ""], "--out"),
    (["solve", "--json", ""], "--json"),
    (["solve", "--model", ""], "--model"),
    (["solve", "--save-model", ""], "--save-model"),
    (["compare", "--out", ""], "--out"),
    (["paper", "--out", ""], "--out"),
    (["gamma-max", "--model", ""], "--model"),
    (["compare", "--solvers", ""], "--solvers"),
    (["compare", "--forms", ""], "--forms"),
])
def test_an_empty_option_is_a_usage_error_naming_it(capsys, no_work, argv, flag):
    """Item 12: `--out ""` and `--json ""` were ignored, `--model ""` built the pendulum and
    `compare --solvers ""` ran every backend."""
    assert main(argv) == 2
    err = _error(capsys)
    assert f"invalid `{flag}`" in err and err.count("\n") == 1, err


@pytest.mark.parametrize("value", ["1000000000000000000000000000000", "1.5", "0", "true",
                                   '"many"'])
def test_a_bad_max_iter_option_is_a_usage_error(capsys, no_work, value):
    """Item 9: `--option max_iter=10**30` was "unexpected TypeError"."""
    assert main(["solve", "--option", f"max_iter={value}"]) == 2
    err = _error(capsys)
    assert "invalid `--option max_iter`" in err and "unexpected" not in err, err


def test_a_huge_integer_in_any_option_is_a_usage_error(capsys, no_work):
    assert main(["solve", "--solver", "highs", "--option", "presolve=" + "9" * 40]) == 2
    assert "invalid `--option presolve`: too large" in _error(capsys)


def test_good_count_options_still_run(capsys):
    assert main(["solve", "--boxes", "6", "--samples", "2", "--option", "max_iter=1e3",
                 "--option", "vi_iters=50", "--quiet"]) == 0
    assert "optimal" in capsys.readouterr().out


@pytest.fixture
def saved_model(tmp_path):
    from problems import chain_model

    path = tmp_path / "m.npz"
    chain_model().save(path)
    return path


@pytest.mark.parametrize("argv, flag, other", [
    (["solve", "--model", "{m}", "--out", "{m}"], "--out", "--model"),
    (["solve", "--model", "{m}", "--json", "{m}"], "--json", "--model"),
    (["solve", "--model", "{m}", "--save-model", "{m}"], "--save-model", "--model"),
    (["solve", "--model", "{m}", "--out", "{dir}/sub/../m.npz"], "--out", "--model"),
    (["solve", "--model", "{m}", "--out", "{dir}/link.npz"], "--out", "--model"),
    (["solve", "--model", "{m}", "--out", "{dir}/hard.npz"], "--out", "--model"),
    (["solve", "--json", "{dir}/x", "--out", "{dir}/x"], "--json", "--out"),
    (["solve", "--json", "{dir}/new", "--save-model", "{dir}/new"], "--save-model", "--json"),
    (["compare", "--model", "{dir}/compare.csv", "--out", "{dir}"], "--out", "--model"),
])
def test_an_output_that_is_an_input_or_another_output_is_refused(tmp_path, capsys, no_work,
                                                                 saved_model, argv, flag, other):
    """Item 3: `solve --model m.npz --out m.npz` exited 0 and m.npz was no model any more;
    `--json X --out X` wrote both to one path. Compared resolved: `..`, symbolic and hard
    links included."""
    (tmp_path / "sub").mkdir()
    (tmp_path / "link.npz").symlink_to(saved_model)
    os.link(saved_model, tmp_path / "hard.npz")
    (tmp_path / "compare.csv").write_text("x")
    before = saved_model.read_bytes()
    argv = [a.format(m=saved_model, dir=tmp_path) for a in argv]
    assert main(argv) == 2
    err = _error(capsys)
    assert f"invalid `{flag}`: the same file as {other}" in err and err.count("\n") == 1, err
    assert saved_model.read_bytes() == before
    assert not (tmp_path / "x").exists() and not (tmp_path / "new").exists()


def test_distinct_outputs_beside_the_input_still_work(tmp_path, capsys, saved_model):
    out, js = tmp_path / "sol.lmc", tmp_path / "sol.json"
    assert main(["solve", "--model", str(saved_model), "--gamma", "1.5", "--out", str(out),
                 "--json", str(js)]) == 0
    assert lmc.Solution.load(out).status == "optimal"
    assert json.loads(js.read_text())["status"] == "optimal"
    assert lmc.TransferModel.load(saved_model).n_boxes == 3

