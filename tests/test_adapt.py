"""The adaptive loop (issue 23, items 2 and 3): determinism, reuse of unchanged rows equal to a
fresh build, a certified solution every round, recovery from an infeasible start."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol.adaptive import DEFAULT_INDICATOR, INDICATORS, AdaptOptions, adapt, indicator
from lmcontrol.errors import InputError
from lmcontrol.model.partition import TreePartition, model_partition
from lmcontrol.model.tree_build import discretize_partition


def case2():
    return lmc.systems.cart_pendulum(noise="erasure", p=0.5, substeps=2)


KW = {"boxes": 10, "max_boxes": 160, "samples_per_box": 5, "gamma": 1.02, "fraction": 0.3,
      "quiet": True}


@pytest.fixture(scope="module")
def run():
    return adapt(case2(), seed=4, **KW)


def no_time(r):
    return [dataclasses.asdict(dataclasses.replace(h, seconds={})) for h in r.history]



def test_a_round_that_would_leave_a_sliver_takes_the_rest_of_the_budget():
    # 100 boxes, a share of 0.3: 30 splits would leave 10 of the 140 for a round whose share
    # is 39, less than half of it, so the first round takes all 40 and the run ends
    r = adapt(case2(), seed=4, **{**KW, "max_boxes": 140})
    assert [(h.boxes, h.refined) for h in r.history] == [(100, 40), (140, 0)]
    assert r.ok and r.stop == "max_boxes" and r.solution.certificate.bound.verified
    # at 20 left over (more than half of 39) the next round refines them
    r = adapt(case2(), seed=4, **{**KW, "max_boxes": 150})
    assert [(h.boxes, h.refined) for h in r.history] == [(100, 30), (130, 20), (150, 0)]

def test_a_run_is_a_function_of_its_arguments(run):
    again = adapt(case2(), seed=4, **KW)
    assert again.partition == run.partition and again.model.digest == run.model.digest
    np.testing.assert_equal(no_time(again), no_time(run))  # NaN equal to NaN
    np.testing.assert_array_equal(again.solution.V, run.solution.V)
    other = adapt(case2(), seed=5, **{**KW, "max_boxes": 120})
    assert other.model.digest != run.model.digest


def test_the_rebuilt_model_equals_a_fresh_build_of_its_partition(run):
    fresh = discretize_partition(case2(), run.partition, 5, 4, quiet=True)
    assert fresh.digest == run.model.digest
    for a, b in zip(fresh.P, run.model.P, strict=True):
        np.testing.assert_array_equal(a.indptr, b.indptr)
        np.testing.assert_array_equal(a.indices, b.indices)
        np.testing.assert_array_equal(a.data, b.data)
    np.testing.assert_array_equal(fresh.G, run.model.G)
    assert model_partition(run.model) == run.partition
    assert sum(h.reused for h in run.history) > 0  # rows were reused, not all rebuilt


def test_tracked_images_change_the_work_and_not_the_answer(run, monkeypatch):
    """The default run tracks its images (:attr:`AdaptOptions.track_images`); without them,
    or above the memory budget (:data:`lmcontrol.adaptive.TRACK_IMAGES_BYTES`), every row with
    mass in a split box is built again: the same partitions, models, solutions and history."""
    from lmcontrol import adaptive

    plain = adapt(case2(), seed=4, **KW, options=AdaptOptions(track_images=False))
    monkeypatch.setattr(adaptive, "TRACK_IMAGES_BYTES", 0)
    over = adapt(case2(), seed=4, **KW)
    for other in (plain, over):
        assert other.partition == run.partition and other.model.digest == run.model.digest
        np.testing.assert_equal(no_time(other), no_time(run))
        np.testing.assert_array_equal(other.solution.V, run.solution.V)
    with pytest.raises(InputError, match="track_images"):
        adapt(case2(), seed=4, **KW, options=AdaptOptions(track_images=1))


def test_nested_points_change_the_partition_not_the_rules():
    """``AdaptOptions(sampling="nested")``: the halves keep their parent's points, so the
    models (and so the run) are others than ``"random"``'s, every round still certified, the
    final model a fresh ``"nested"`` build of its partition, and the run the same with the
    images tracked and without."""
    from lmcontrol.model.tree_build import discretize_partition

    nested = AdaptOptions(sampling="nested")
    a = adapt(case2(), seed=4, **KW, options=nested)
    b = adapt(case2(), seed=4, **KW, options=AdaptOptions(sampling="nested",
                                                            track_images=False))
    plain = adapt(case2(), seed=4, **KW)
    assert all(h.status == "optimal" for h in a.history)
    assert a.partition == b.partition and a.model.digest == b.model.digest
    np.testing.assert_equal(no_time(a), no_time(b))
    assert a.model.digest != plain.model.digest and a.model.params["sampling"] == "nested"
    fresh = discretize_partition(case2(), a.partition, KW["samples_per_box"], 4,
                                 sampling="nested", quiet=True,
                                 target_radius=nested.target_radius)
    np.testing.assert_array_equal(fresh.G, a.model.G)
    for x, y in zip(fresh.P, a.model.P, strict=True):
        assert (x != y).nnz == 0


def test_every_round_is_certified_and_the_history_says_what_happened(run):
    h = run.history
    assert h[0].boxes == 100 and h[0].rebuilt == 100 and h[0].reused == 0
    assert h[-1].boxes == run.partition.n_boxes == KW["max_boxes"] and h[-1].refined == 0
    for prev, nxt in zip(h, h[1:], strict=False):
        assert nxt.boxes == prev.boxes + prev.refined
        assert nxt.rebuilt + nxt.reused == nxt.boxes
        assert 0 < prev.refined <= int(np.ceil(KW["fraction"] * prev.boxes))
    for r in h:
        assert r.status == "optimal" and np.isfinite(r.objective)
        assert set(r.seconds) == {"build", "solve", "indicator", "total"}
        assert r.seconds["total"] >= r.seconds["solve"] >= 0
    assert [r.indicator for r in h[:-1]] == [DEFAULT_INDICATOR] * (len(h) - 1)
    assert h[0].indicator_max >= h[0].indicator_mean > 0
    sol = run.solution
    assert sol.ok and sol.certificate.ok and sol.certificate.bound.verified
    assert sol.options["start"] == "auto"  # each round solved afresh (measured faster)
    assert sol.objective == h[-1].objective and run.ok and run.chosen == len(h) - 1
    assert str(run.partition.n_boxes) in run.summary()
    # the final policy drives the true system through the tree's boxes
    res = lmc.simulate(case2(), run.model, sol, samples_per_box=1, steps=10, quiet=True)
    assert res.attracted_by_box.shape == (run.partition.n_boxes,)


def test_an_infeasible_start_is_refined_where_the_farkas_vector_lies():
    s = case2()
    kw = {"boxes": 6, "samples_per_box": 5, "gamma": 1.03, "seed": 0, "fraction": 0.3,
          "quiet": True}
    r = adapt(s, max_boxes=60, **kw)
    first = r.history[0]
    assert first.status == "infeasible" and first.indicator == "farkas" and first.refined > 0
    assert r.ok and r.history[-1].status == "optimal"
    # the boxes split first are those where the verified Farkas vector weighs most
    base = discretize_partition(s, TreePartition.uniform(s.domain, 6), 5, 0, quiet=True)
    w = lmc.solve(base, 1.03, "pi").farkas_vector
    eta = w * base.m  # the weight times the measure (equal boxes: the weight's order)
    assert w is not None and first.indicator_max == pytest.approx(eta.max(), rel=1e-12)
    assert r.chosen == len(r.history) - 1 and r.final_partition == r.partition
    one = adapt(s, max_boxes=36 + first.refined, **kw).partition
    split = np.unique(one.leaf_cell[one.leaf_depth > 0])
    assert split.size == first.refined and np.all(w[split] > 0)
    rest = np.setdiff1d(np.arange(36), np.r_[split, base.target])
    assert w[split].min() >= w[rest].max()


@pytest.mark.parametrize("name", INDICATORS)
def test_every_indicator_is_nonnegative_and_zero_on_the_target(run, name):
    opts = AdaptOptions(sim_steps=20, sim_samples=1)
    eta = indicator(name, case2(), run.model, run.solution, run.partition, seed=1, options=opts)
    assert eta.shape == (run.partition.n_boxes,) and np.all(eta >= 0)
    assert np.all(eta[run.model.target] == 0) and eta.max() > 0
    if name == "spread":
        assert eta.max() <= 1.0
    if name == "measure":
        np.testing.assert_array_equal(np.flatnonzero(eta), np.flatnonzero(run.solution.mu))


def test_the_residual_vanishes_on_average_over_the_builds_own_points(run):
    """At the build's sample points, the box average of Q(x, a) is G^a + gamma P^a V: for the
    policy's control it is V (the value equation), so the Bellman residual has its meaning
    only on fresh points: there it is not zero."""
    from lmcontrol.adaptive import _q_values

    s, m, sol, t = case2(), run.model, run.solution, run.partition
    boxes = np.setdiff1d(np.arange(t.n_boxes), m.target)[:30]
    pts = t.points_of(boxes, 5, "random", 4)
    Q = _q_values(s, t, np.asarray(sol.V), pts, sol.gamma, AdaptOptions())
    got = Q.mean(axis=1)[np.arange(boxes.size), sol.policy[boxes]]
    np.testing.assert_allclose(got, sol.V[boxes], rtol=1e-9, atol=1e-9 * np.abs(sol.V).max())
    eta = indicator("residual", s, m, sol, t, seed=4)
    assert eta[boxes].max() > 1e-6 * np.abs(sol.V).max()


def test_bad_arguments_are_refused():
    s = case2()
    with pytest.raises(InputError, match="fraction"):
        adapt(s, fraction=1.5, quiet=True)
    with pytest.raises(InputError, match="indicator"):
        adapt(s, indicator="curvature", quiet=True)
    with pytest.raises(InputError, match="seed"):
        adapt(s, seed=None, quiet=True)
