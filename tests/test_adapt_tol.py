"""The adaptive loop's tolerance stop (issue 23, item 3: "until max_boxes or a tolerance"):
it stops where two consecutive certified rounds' objectives agree to ``tol`` (relative), its
rounds are those of the run without it, and the rule does not depend on the problem's scale."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol.adaptive import AdaptOptions, AdaptRound, _settled, adapt
from lmcontrol.errors import InputError

KW = {"boxes": 10, "max_boxes": 160, "samples_per_box": 5, "gamma": 1.02, "fraction": 0.3,
      "quiet": True, "seed": 4}


def case2():
    return lmc.systems.cart_pendulum(noise="erasure", p=0.5, substeps=2)


def rows(r):
    return [dataclasses.asdict(dataclasses.replace(h, seconds={})) for h in r.history]


@pytest.fixture(scope="module")
def full():
    return adapt(case2(), **KW)


def test_without_a_tolerance_it_refines_to_max_boxes(full):
    assert full.stop == "max_boxes" and full.partition.n_boxes == KW["max_boxes"]


def test_a_tolerance_stops_at_the_first_settled_pair_of_rounds(full):
    objectives = [h.objective for h in full.history]
    ok = [h.status == "optimal" for h in full.history]
    change = [abs(b - a) / max(abs(a), abs(b)) if (oa and ob) else np.inf
              for a, b, oa, ob in zip(objectives, objectives[1:], ok, ok[1:], strict=False)]
    assert len(change) >= 2
    # a tolerance between the smallest and the largest change: the loop stops at the first
    # pair of rounds whose change is within it, with the rounds the full run made up to there
    finite = sorted(c for c in change if np.isfinite(c))
    tol = 0.5 * (finite[0] + finite[-1]) if finite[0] < finite[-1] else finite[0]
    first = next(i for i, c in enumerate(change) if c <= tol)
    r = adapt(case2(), **KW, options=AdaptOptions(tol=tol))
    assert r.stop == "tolerance"
    assert len(r.history) == first + 2 < len(full.history)
    np.testing.assert_equal(rows(r), rows(full)[:first + 2])
    assert r.partition.n_boxes < KW["max_boxes"] and r.ok
    # the round that stopped it was solved without the verified bound (only the last round
    # by max_boxes is); the solution returned has it, proved on the same numbers
    assert r.solution.certificate.bound is not None and r.solution.certificate.bound.verified
    assert r.solution.objective == pytest.approx(r.history[-1].objective, rel=1e-13)
    shown = ", ".join(f"{c:.3g}" for c in change)
    print(f"changes {shown}, tol {tol:.3g}: stopped after round "
          f"{first + 1} at {r.partition.n_boxes} boxes")


def test_a_zero_tolerance_never_stops_early_on_changing_objectives(full):
    r = adapt(case2(), **{**KW, "max_boxes": 130}, options=AdaptOptions(tol=0.0))
    assert r.stop == "max_boxes"
    assert len({h.objective for h in r.history}) == len(r.history)  # all differ


def _round(obj: float, status: str = "optimal") -> AdaptRound:
    return AdaptRound(0, 10, status, obj, "", np.nan, np.nan, np.nan, 0, 0, 0)


@pytest.mark.parametrize("scale", [1e-300, 1e-8, 1.0, 1e8, 1e300])
def test_the_rule_is_relative(scale):
    a, b = _round(1.00 * scale), _round(1.01 * scale)
    assert _settled([a, b], 0.02) and not _settled([a, b], 0.005)
    assert not _settled([a], 1.0)  # one round settles nothing
    assert not _settled([a, _round(1.0 * scale, "optimal_inaccurate")], 1.0)  # unproved
    assert not _settled([_round(np.nan), b], 1.0)


@pytest.mark.parametrize("bad", [-0.1, np.nan, "0.1", True])
def test_a_bad_tolerance_is_named(bad):
    with pytest.raises(InputError, match="options.tol"):
        adapt(case2(), **KW, options=AdaptOptions(tol=bad))
