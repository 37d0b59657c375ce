"""The command line: `paper --quick` writes every file; solve/compare/solvers/gamma-max run."""

from __future__ import annotations

import json

import pytest

from lmcontrol.apps.cli import main
from lmcontrol.apps.paper import PAPER_CASES


def test_paper_quick_writes_all_files(tmp_path, capsys):
    out = tmp_path / "paper"
    rc = main(["paper", "--quick", "--out", str(out)])
    printed = capsys.readouterr().out
    assert rc == 0
    report = json.loads((out / "report.json").read_text())
    assert [c["case"] for c in report["cases"]] == [c.case for c in PAPER_CASES]
    for c in report["cases"]:
        for key in ("case", "gamma", "solver", "status", "objective", "certificate_ok",
                    "attracted_fraction", "paper_attracted_fraction"):
            assert key in c
        assert c["status"] == "optimal" and c["certificate_ok"] is True
        assert c["gamma"] > 1
        assert 0.0 <= c["attracted_fraction"] <= 1.0
    names = [n for v in report["figures"].values() for n in v]
    assert "phase_portrait.png" in names and len(names) == 14
    for name in names:
        assert (out / name).stat().st_size > 1000
    md = (out / "report.md").read_text()
    assert all(f"]({n})" in md for n in names)
    assert "case1_damping_sigma0.1" in printed and "attracted" in printed


def test_solvers_lists_backends(capsys):
    assert main(["solvers"]) == 0
    out = capsys.readouterr().out
    assert "highs" in out and "pi" in out


def test_solve_writes_solution_json(tmp_path, capsys):
    path = tmp_path / "sol.json"
    rc = main(["solve", "--boxes", "10", "--samples", "3", "--solver", "pi", "--gamma", "1.05",
               "--out", str(path)])
    assert rc == 0
    sol = json.loads(path.read_text())
    assert sol["status"] == "optimal" and len(sol["V"]) == 100 and len(sol["policy"]) == 100
    assert sol["certificate"]["ok"] is True


def test_compare_prints_table_and_writes_csv_json(tmp_path, capsys):
    rc = main(["compare", "--boxes", "8", "--samples", "3", "--solvers", "highs,clarabel,pi",
               "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0
    assert "rel_objective_error" in out and "clarabel" in out
    rows = json.loads((tmp_path / "compare.json").read_text())
    assert {r["solver"] for r in rows} == {"highs", "clarabel", "pi"}
    assert (tmp_path / "compare.csv").read_text().startswith("solver,form,status")


def test_gamma_max_prints(capsys):
    assert main(["gamma-max", "--boxes", "8", "--samples", "3"]) == 0
    assert "gamma" in capsys.readouterr().out.lower()


def test_bad_model_file_is_a_clean_error(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    assert main(["solve", "--model", str(bad)]) == 2
    assert "not a readable lmcontrol model" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["solve", "--form", "middle"], ["nonsense"]])
def test_argument_errors_exit_2(argv):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2


# ----------------------------------------------------------------------------- issue 9, item 7
@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if the CLI starts any work (a build, a load or a solve)."""
    import lmcontrol as lmc

    def refuse(*args, **kwargs):
        raise AssertionError("the CLI started working before checking its arguments")

    for name in ("discretize", "solve", "compare", "gamma_max"):
        monkeypatch.setattr(lmc, name, refuse)
    monkeypatch.setattr(lmc.TransferModel, "load", refuse)


def _error(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("lmcontrol: error: ") and "Traceback" not in err
    return err


@pytest.mark.parametrize("argv, words", [
    (["solve", "--out", "{file}/sol.json"], ["--out", "is a file"]),
    (["solve", "--out", "{dir}"], ["--out", "is a folder"]),
    (["solve", "--save-model", "{file}/m.npz"], ["--save-model"]),
    (["compare", "--out", "{file}"], ["--out", "not a folder"]),
    (["paper", "--out", "{file}/sub"], ["--out"]),
    (["compare", "--forms", "Primal"], ["--forms", "'Primal'", "'primal', 'dual'"]),
    (["compare", "--forms", "primal,"], ["--forms"]),
    (["compare", "--solvers", "pi,nosuch"], ["nosuch"]),
    (["solve", "--solver", "nosuch"], ["nosuch"]),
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
    assert main(["solve", "--boxes", "6", "--samples", "2"]) == 2
    err = _error(capsys)
    assert "ZeroDivisionError: boom" in err and "bug" in err


def test_a_good_out_path_in_a_new_folder_still_works(tmp_path, capsys):
    path = tmp_path / "new" / "deeper" / "sol.json"
    assert main(["solve", "--boxes", "8", "--samples", "3", "--out", str(path),
                 "--save-model", str(tmp_path / "new2" / "m.npz")]) == 0
    assert json.loads(path.read_text())["status"] == "optimal"
    assert (tmp_path / "new2" / "m.npz").is_file()
