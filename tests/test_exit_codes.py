"""Issue 22, item 7 (and item 2's heartbeat): what the command line says and how it exits, on
tiny models. Exit statuses, each reached through ``main``: 0 certified optimal, 1 solved but not
optimal (a proved infeasibility included) or a solver failure while running, 2 a usage or input
error, 130 interrupted. Each message printed once; times in one format; each backend run
reported on stderr when it starts and ends."""

from __future__ import annotations

import io
import json
import re
import time

import pytest

import lmcontrol as lmc
from lmcontrol.apps.cli import EXIT_CODES, main
from lmcontrol.progress import Heartbeat, format_seconds

TINY = ["--boxes", "6", "--samples", "2"]


@pytest.fixture(scope="module")
def above_gamma_max(pendulum) -> str:
    """A gamma 10 % above the tiny model's proved gamma_max (so every LP there is infeasible),
    computed from the model that ``TINY`` builds, not written in."""
    _, model = pendulum(6, 2)
    gmax = lmc.gamma_max(model)
    return f"{1.1 * gmax.upper:.6f}"


def test_the_codes_are_the_documented_ones():
    assert set(EXIT_CODES) == {0, 1, 2, 130}
    doc = " ".join((main.__doc__ or "").split())
    for code in EXIT_CODES:
        assert f"* {code}:" in doc, code


def test_a_certified_optimum_exits_0(capsys):
    assert main(["solve", *TINY, "--solver", "pi", "--quiet"]) == 0
    assert ": optimal" in capsys.readouterr().out


@pytest.mark.parametrize("solver, form", [("pi", "primal"), ("highs", "primal"),
                                          ("highs", "dual")])
def test_a_proved_infeasibility_exits_1(capsys, above_gamma_max, solver, form):
    rc = main(["solve", *TINY, "--solver", solver, "--form", form, "--gamma", above_gamma_max,
               "--quiet"])
    out = capsys.readouterr().out
    want = "infeasible" if form == "primal" else "unbounded"
    assert f": {want}" in out.splitlines()[0]
    assert rc == 1


def test_an_uncertified_answer_exits_1(capsys):
    if "osqp" not in lmc.available_solvers():
        pytest.skip("osqp is not installed")
    rc = main(["solve", *TINY, "--solver", "osqp", "--option", "max_iter=20", "--quiet"])
    head = capsys.readouterr().out.splitlines()[0]
    assert ": optimal" not in head.replace(": optimal_inaccurate", "")
    assert rc == 1


def test_compare_exits_0_only_when_every_run_is_optimal(tmp_path, capsys, above_gamma_max):
    argv = ["compare", *TINY, "--solvers", "pi,highs", "--quiet"]
    assert main([*argv, "--out", str(tmp_path / "a")]) == 0
    assert main([*argv, "--out", str(tmp_path / "b"), "--gamma", above_gamma_max]) == 1
    assert "no run certified optimal" in capsys.readouterr().out


def test_gamma_max_exits_0(capsys):
    assert main(["gamma-max", *TINY, "--quiet"]) == 0


@pytest.mark.parametrize("ok, code", [(True, 0), (False, 1)])
def test_paper_exits_1_when_a_certificate_fails(monkeypatch, tmp_path, ok, code):
    from lmcontrol.apps import paper

    def fake_run(**kwargs):
        return {"cases": [{"certificate_ok": True}, {"certificate_ok": ok}]}

    monkeypatch.setattr(paper, "run_paper", fake_run)
    assert main(["paper", "--out", str(tmp_path / "p"), "--quiet"]) == code


@pytest.mark.parametrize("argv", [["solve", "--form", "middle"], ["nonsense"], []])
def test_an_argparse_usage_error_exits_2(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2


@pytest.mark.parametrize("argv", [["solve", "--gamma", "-1"], ["solve", "--option", "nokey"],
                                  ["solve", "--out", "/nonexistent/x.lmc"]])
def test_an_input_error_exits_2(argv, capsys, no_work):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("lmcontrol: error: ") and err.count("\n") == 1, err


def test_an_unreadable_model_file_exits_2(tmp_path, capsys):
    assert main(["solve", "--model", str(tmp_path / "missing.npz")]) == 2
    assert capsys.readouterr().err.startswith("lmcontrol: error: ")


def test_a_missing_backend_package_exits_2(capsys, monkeypatch):
    from lmcontrol.errors import SolverNotAvailableError

    def missing(*args, **kwargs):
        raise SolverNotAvailableError("solver 'highs' needs highspy: pip install highspy")

    monkeypatch.setattr(lmc, "solve", missing)
    assert main(["solve", *TINY, "--quiet"]) == 2
    assert "pip install" in capsys.readouterr().err


def test_a_solver_failure_while_running_exits_1(capsys, monkeypatch):
    from lmcontrol.errors import SolverError

    def fails(*args, **kwargs):
        raise SolverError("the backend crashed")

    monkeypatch.setattr(lmc, "solve", fails)
    assert main(["solve", *TINY, "--quiet"]) == 1
    assert capsys.readouterr().err == "lmcontrol: error: the backend crashed\n"


def test_an_interrupt_exits_130(capsys, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(lmc, "discretize", interrupted)
    assert main(["solve", *TINY, "--quiet"]) == 130
    assert capsys.readouterr().err == "lmcontrol: interrupted\n"


# ----------------------------------------------------------------------------- messages once
def _clauses(text: str) -> list[str]:
    """The lines of ``text`` cut at "; ", the parts long enough to be sentences."""
    return [c.strip() for line in text.splitlines() for c in line.split("; ")
            if len(c.strip()) >= 20]


def _repeated(items: list[str]) -> list[str]:
    return sorted({x for x in items if items.count(x) > 1})


@pytest.mark.parametrize("solver", ["pi", "highs", "highspy"])
def test_an_infeasible_solve_says_each_sentence_once(capsys, above_gamma_max, solver):
    """Item 7: the Farkas sentence was printed twice (in the message and on the Farkas
    line); the Farkas line still says where the certificate came from and that it holds."""
    if solver not in lmc.available_solvers():
        pytest.skip(f"{solver} is not installed")
    assert main(["solve", *TINY, "--solver", solver, "--gamma", above_gamma_max,
                 "--quiet"]) == 1
    out = capsys.readouterr().out
    assert _repeated(out.splitlines()) == [] and _repeated(_clauses(out)) == [], out
    assert out.count("lmcontrol verified a Farkas vector") <= 1, out
    farkas = [line for line in out.splitlines() if line.strip().startswith("Farkas certificate")]
    assert len(farkas) == 1 and ": verified" in farkas[0], out


def test_compare_prints_each_message_once(tmp_path, capsys, above_gamma_max):
    """One note per message: a solver's primal and dual runs share theirs."""
    solvers = [s for s in ("pi", "highs", "highspy") if s in lmc.available_solvers()]
    assert main(["compare", *TINY, "--solvers", ",".join(solvers), "--gamma", above_gamma_max,
                 "--out", str(tmp_path), "--quiet"]) == 1
    out = capsys.readouterr().out
    assert _repeated(out.splitlines()) == [], out
    notes = [line for line in out.splitlines() if line.startswith("- ")]
    messages = [line.split("): ", 1)[1] for line in notes]
    assert _repeated(messages) == [] and len(notes) <= len(solvers)
    rows = json.loads((tmp_path / "compare.json").read_text())
    assert {r["message"] for r in rows} == set(messages)  # every run's message, once
    for solver in solvers:  # each run named, with its status
        note = [n for n in notes if solver in re.split(r"[ ,()]+", n.split("): ")[0])]
        assert len(note) == 1, notes
        assert "primal: infeasible" in note[0] and "dual: unbounded" in note[0], note


def test_a_certificate_says_nothing_of_an_arnoldi_estimate_not_computed(pendulum, capsys):
    """Item 7: "(Arnoldi nan)" when the estimate was not computed."""
    _, model = pendulum(6, 2)
    sol = lmc.solve(model, 1.05, "pi")
    assert "Arnoldi" not in sol.certificate.summary()
    assert main(["solve", *TINY, "--solver", "pi", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "Arnoldi" not in out and "nan" not in out.lower(), out
    with_estimate = lmc.certify_policy(model, sol.policy, 1.05, spectral=True)
    rho = with_estimate.spectral_radius
    assert 0 < rho < 1 and f"(Arnoldi {rho:.6f})" in with_estimate.summary()


def test_compare_prints_times_with_three_decimals_aligned(tmp_path, capsys):
    """Item 7: the seconds column mixed 0.0906 and 38."""
    assert format_seconds(0.0906) == "0.091" and format_seconds(38) == "38.000"
    assert format_seconds(0.0004) == "0.000" and format_seconds(1234.5678) == "1234.568"
    assert main(["compare", *TINY, "--solvers", "pi,highs", "--out", str(tmp_path),
                 "--quiet"]) == 0
    lines = capsys.readouterr().out.splitlines()[2:7]
    cells = [line.split()[-1] for line in lines[1:]]
    assert all(re.fullmatch(r"\d+\.\d{3}", c) for c in cells), cells
    assert len({line.rindex(".") for line in lines[1:]}) == 1  # decimal points aligned
    rows = json.loads((tmp_path / "compare.json").read_text())
    assert cells == [format_seconds(r["total_s"]) for r in rows]


def test_compare_and_solve_report_each_run_on_stderr(tmp_path, capsys):
    """Item 2: compare ran silently for minutes. A line per run when it starts (stderr is
    no terminal here) and one when it ends, with its status and time; --quiet: none."""
    assert main(["compare", *TINY, "--solvers", "pi,highs", "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err.splitlines()
    rows = json.loads((tmp_path / "compare.json").read_text())
    runs = [f"[{k}/{len(rows)}] {r['solver']} ({r['form']})" for k, r in enumerate(rows, 1)]
    for run, row in zip(runs, rows, strict=True):
        assert f"{run} ..." in err
        end = [line for line in err if line.startswith(f"{run}: ")]
        assert len(end) == 1 and re.fullmatch(re.escape(f"{run}: {row['status']}, ")
                                              + r"\d+\.\d{3} s", end[0]), err
        seconds = float(end[0].split(", ")[-1][:-2])
        assert seconds >= row["total_s"] - 1e-3  # the wall time around the solve
    assert main(["solve", *TINY, "--solver", "highs"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert "highs (primal) ..." in err
    assert [line for line in err if line.startswith("highs (primal): optimal, ")]
    assert main(["solve", *TINY, "--solver", "highs", "--quiet"]) == 0
    assert "highs (primal)" not in capsys.readouterr().err


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_heartbeat_counts_seconds_on_a_terminal_and_clears_its_bar():
    screen = _Terminal()
    with Heartbeat("osqp (dual)", stream=screen, every=0.05) as beat:
        time.sleep(2.0)  # a second of ticks in which to show 00:01, even on a loaded machine
        beat.outcome = "time_limit"
    text = screen.getvalue()
    assert "osqp (dual): 00:01 elapsed" in text and "osqp (dual) ..." not in text
    bar, end = text.rsplit("\r", 1)
    assert bar.rsplit("\r", 1)[1].strip() == ""  # the bar was wiped before the last line
    assert re.fullmatch(r"osqp \(dual\): time_limit, \d+\.\d{3} s\n", end), end
    assert beat.elapsed >= 2.0
    quiet = _Terminal()
    with Heartbeat("osqp (dual)", stream=quiet, quiet=True):
        pass
    assert quiet.getvalue() == ""
