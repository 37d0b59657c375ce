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
    assert "phase_portrait.png" in names and len(names) == 15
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
    assert main(["solve", "--model", str(bad)]) == 1
    assert "not a readable lmcontrol model" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["solve", "--form", "middle"], ["nonsense"]])
def test_argument_errors_exit_2(argv):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
