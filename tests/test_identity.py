"""Before/after identity (issue 20): the house refactors change no saved byte, no number of the
paper's table and no drawn datum.

The golden digests (tests/data/identity_golden.json) were recorded from the code of 0285c2b
(issue 19 landed, before the house refactors), on this project's machine kind; any refactor
that changes one of them changed behaviour. Regenerate them only for an intended change of
output, and say why in the commit.

Re-recorded since: the two solution digests in the tenth session, when the search for a
transient first policy began to evaluate value iteration's greedy policy (issue 23): every
array of the file (V, mu, theta, policy, the certificate's) is the same, only the solve's
record of its work (``vi_iterations``, ``policy_changes``, ``iterations``) changed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from figure_data import figure_digest, report_digest

import lmcontrol as lmc

#: sha256 of the saved model, solution (times zeroed: they are measured) and chunked model
#: files; report_digest and figure_digest of `lmcontrol paper --quick`
GOLDEN = json.loads((Path(__file__).parent / "data" / "identity_golden.json").read_text())


def _sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.mark.parametrize("noise, params", [("damping", {"sigma": 0.1}), ("erasure", {"p": 0.85})])
def test_saved_bytes_and_answers_are_those_before_the_refactor(noise, params, tmp_path):
    from lmcontrol.io import save_chunked

    gold = GOLDEN["files"][noise]
    system = lmc.systems.cart_pendulum(noise=noise, **params)
    model = lmc.discretize(system, boxes=(12, 12), samples_per_box=4, seed=0, quiet=True)
    assert _sha(model.save(tmp_path / "m.npz")) == gold["model"]
    sol = lmc.solve(model, 1.05)
    assert str(sol.status) == gold["status"] and sol.objective.hex() == gold["objective"]
    fixed = dataclasses.replace(sol, times={k: 0.0 for k in sol.times})
    fixed.save(tmp_path / "s.lmc")
    assert _sha(tmp_path / "s.lmc") == gold["solution"]
    folder = Path(save_chunked(model, tmp_path / "chunked"))
    assert {p.name: _sha(p) for p in sorted(folder.iterdir())} == gold["chunked"]
    sim = lmc.simulate(system, model, sol.policy, samples_per_box=2, steps=30, seed=1)
    assert float(sim.attracted_fraction).hex() == gold["attracted"]
    # and the files read back to the same model and solution
    assert lmc.TransferModel.load(tmp_path / "m.npz").digest == model.digest
    back = lmc.Solution.load(tmp_path / "s.lmc", model=model)
    np.testing.assert_array_equal(back.policy, sol.policy)


def check_paper(report: dict, drawn: dict) -> None:
    """The paper's quick table and figure data against the golden digests (used by
    tests/test_cli.py on its `lmcontrol paper --quick` run)."""
    assert report_digest(report) == GOLDEN["paper_report"], json.dumps(report["cases"], indent=1)
    got = figure_digest(drawn)
    assert sorted(got) == sorted(GOLDEN["paper_figures"])
    for stem, axes in GOLDEN["paper_figures"].items():
        assert got[stem] == axes, stem
