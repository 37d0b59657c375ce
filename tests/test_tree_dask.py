"""Tree partitions built on a Dask cluster (two workers) are the local build, bit for bit.

The local build is the reference: the model of ``discretize_partition(..., client=...)``, of
``refine_model(..., client=...)`` and the result of ``lmc.adapt(..., client=...)`` must equal
the ones built here in every stored array, and the blocks must really have run on the cluster
(the task stream counts them). A closed client is refused as the uniform build refuses it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol import kernels
from lmcontrol.errors import InputError
from lmcontrol.model.partition import TreePartition
from lmcontrol.model.tree_build import discretize_partition, refine_model

distributed = pytest.importorskip("distributed", reason="pip install 'lmcontrol[distributed]'")

ENGINES = ["numpy", "compiled"] if kernels.NUMBA_AVAILABLE else ["numpy"]
#: Images per block: with S = 4 samples and L = 2 noise values, blocks of 7 boxes, so the
#: builds below have several blocks each (a block boundary inside every control's rows).
CHUNK = 56


def case2() -> lmc.systems.ControlledSystem:
    return lmc.systems.cart_pendulum(noise="erasure", p=0.5, substeps=2)


def tree(system: lmc.systems.ControlledSystem) -> TreePartition:
    """A 6 x 6 base refined twice near the upright position (boxes of three depths)."""
    t = TreePartition.uniform(system.domain, (6, 6))
    for k in range(2):
        t = t.refine(np.flatnonzero(np.abs(t.centers()[:, 0]) < 1.5 / (k + 1)), k).partition
    return t


def assert_identical(a: lmc.TransferModel, b: lmc.TransferModel) -> None:
    """Every array the model file stores, bit for bit (dtype included), and the digest."""
    xa, xb = a.to_arrays(), b.to_arrays()
    assert sorted(xa) == sorted(xb)
    for name in xa:
        assert xa[name].dtype == xb[name].dtype, name
        assert np.array_equal(xa[name], xb[name]), name
    assert a.digest == b.digest


def tree_tasks(stream: list[dict]) -> int:
    """How many of the tree build's block tasks the cluster ran."""
    return sum(1 for t in stream if str(t["key"]).startswith("lmc-tree-rows-"))


@pytest.mark.parametrize("engine", ENGINES)
def test_a_tree_model_built_on_two_workers_is_the_local_one(client, engine):
    s, t = case2(), tree(case2())
    kw = dict(samples_per_box=4, seed=3, engine=engine, chunk_samples=CHUNK, quiet=True)
    local = discretize_partition(s, t, **kw)
    with distributed.get_task_stream(client) as ts:
        remote = discretize_partition(s, t, client=client, **kw)
    assert tree_tasks(ts.data) == -(-t.n_boxes // 7) > 2
    assert remote.partition == t and remote.grid is None
    assert_identical(remote, local)


@pytest.mark.parametrize("engine", ENGINES)
def test_a_rebuild_on_two_workers_is_the_local_rebuild(client, engine):
    s, t = case2(), tree(case2())
    model = discretize_partition(s, t, 4, 3, engine=engine, quiet=True)
    rng = np.random.default_rng(7)
    r = t.refine(np.sort(rng.choice(t.n_boxes, 20, replace=False)), rng.integers(0, 2, 20))
    local = refine_model(model, s, r, quiet=True)
    with distributed.get_task_stream(client) as ts:
        remote = refine_model(model, s, r, quiet=True, client=client)
    assert tree_tasks(ts.data) >= 1
    assert np.array_equal(remote.rebuilt, local.rebuilt) and remote.reused == local.reused
    assert_identical(remote.model, local.model)
    # and both are the fresh build of the refined partition
    assert_identical(remote.model, discretize_partition(s, r.partition, 4, 3, engine=engine,
                                                        quiet=True))


def test_adapt_gives_the_same_answer_with_and_without_a_client(client):
    kw = dict(boxes=8, max_boxes=110, samples_per_box=4, gamma=1.02, fraction=0.3, seed=2,
              quiet=True)
    local = lmc.adapt(case2(), **kw)
    with distributed.get_task_stream(client) as ts:
        remote = lmc.adapt(case2(), client=client, **kw)
    rounds = len(local.history)
    assert rounds >= 3 and tree_tasks(ts.data) >= rounds  # every build and rebuild ran there
    assert remote.partition == local.partition and remote.final_partition == local.final_partition
    assert_identical(remote.model, local.model)
    np.testing.assert_array_equal(remote.solution.policy, local.solution.policy)
    np.testing.assert_array_equal(remote.solution.V, local.solution.V)
    assert remote.chosen == local.chosen

    def no_time(r):
        return [dataclasses.asdict(dataclasses.replace(h, seconds={})) for h in r.history]

    np.testing.assert_equal(no_time(remote), no_time(local))  # NaN equal to NaN


def test_a_closed_client_is_refused_as_the_uniform_build_refuses_it():
    s = case2()
    t = TreePartition.uniform(s.domain, (4, 4))
    model = discretize_partition(s, t, 2, 0, quiet=True)
    r = t.refine([0, 5], 0)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=":0") as cluster:
        closed = distributed.Client(cluster)
        closed.close()
        with pytest.raises(InputError) as uniform:
            lmc.discretize(s, boxes=(4, 4), samples_per_box=2, quiet=True, client=closed)
        calls = [lambda: discretize_partition(s, t, 2, 0, quiet=True, client=closed),
                 lambda: refine_model(model, s, r, quiet=True, client=closed),
                 lambda: lmc.adapt(s, boxes=4, max_boxes=20, samples_per_box=2, quiet=True,
                                   client=closed)]
        for call in calls:
            with pytest.raises(InputError) as e:
                call()
            assert e.value.argument == "client"
            assert str(e.value) == str(uniform.value)
    assert "status='closed'" in str(uniform.value) and "client=None" in str(uniform.value)


def test_something_that_is_not_a_client_is_refused_by_name():
    s = case2()
    with pytest.raises(InputError, match="dask.distributed.Client") as e:
        discretize_partition(s, TreePartition.uniform(s.domain, (4, 4)), 2, 0, quiet=True,
                             client="tcp://nowhere:8786")
    assert e.value.argument == "client"
