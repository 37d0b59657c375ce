"""Builds on a Dask cluster (two workers) are the serial build, bit for bit, however chunked.

The serial build is the reference; the distributed build is cut over boxes (box ranges that end
inside a control's rows), controls and noise values (a chunk boundary between noise values
with unequal probabilities, where the order of the floating-point sum shows: the naive
``sum_l v^l P_{a,l}`` differs from the serial entries, the distributed one must not).
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol import kernels
from lmcontrol.errors import InputError
from lmcontrol.model import distributed as dist

distributed = pytest.importorskip("distributed", reason="pip install 'lmcontrol[distributed]'")

ENGINES = ["numpy", "compiled"] if kernels.NUMBA_AVAILABLE else ["numpy"]


def twist_field(x, u, xi, out):
    """3-d, arithmetic only; xi[0] = 0 erases the input."""
    out[0] = 1.0 + 0.3 * x[1] + 0.1 * xi[0] * u[0]
    out[1] = -0.5 * x[1] + 0.2 * x[2] * x[0] + xi[0] * u[1]
    out[2] = 0.4 * x[1] - 0.3 * x[2] * (1.0 + xi[1]) + 0.05 * x[0] * x[0]


def twist() -> lmc.systems.ControlledSystem:
    noise = lmc.systems.discrete_noise([[1.0, 0.0], [1.0, 0.5], [0.0, 1.0]], [0.5, 0.3, 0.2])
    return lmc.systems.ControlledSystem.from_vector_field(
        twist_field, 0.3, 3,
        domain=lmc.Domain([0.0, -2.0, -2.0], [2 * np.pi, 2.0, 2.0],
                          periodic=[True, False, False]),
        controls=np.array([[-1.0, 0.5], [0.0, 0.0], [1.0, -0.5], [0.5, 1.5]]), noise=noise,
        cost=lambda x, u, xi: x[:, 0] ** 2 + np.sum(u**2, axis=1) + xi[:, 1],
        equilibrium=[np.pi, 0.0, 0.0], control_free_noise=(2,))


def assert_identical(a: lmc.TransferModel, b: lmc.TransferModel) -> None:
    for Pa, Pb in zip(a.P, b.P, strict=True):
        assert np.array_equal(Pa.indptr, Pb.indptr)
        assert np.array_equal(Pa.indices, Pb.indices)
        assert np.array_equal(Pa.data, Pb.data)  # bit for bit
    assert np.array_equal(a.G, b.G)
    if a.P_noise is not None:
        for ra, rb in zip(a.P_noise, b.P_noise, strict=True):
            for Pa, Pb in zip(ra, rb, strict=True):
                assert (Pa != Pb).nnz == 0
    assert a.digest == b.digest  # params (seed, engine, ...) included


CHUNKS = [None, {"boxes": 7}, {"boxes": 7, "controls": 3}, {"boxes": 11, "noise": 1},
          {"boxes": 5, "controls": 2, "noise": 2}]


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("chunks", CHUNKS, ids=lambda c: str(c))
def test_a_user_system_builds_identically_on_two_workers(client, engine, chunks):
    system = twist()
    kw = dict(boxes=(5, 4, 3), samples_per_box=3, seed=11, quiet=True, engine=engine,
              keep_noise_matrices=True)
    serial = lmc.discretize(system, **kw)
    assert_identical(lmc.discretize(system, client=client, chunks=chunks, **kw), serial)


@pytest.mark.parametrize("engine", ENGINES)
def test_the_erasure_pendulum_across_a_noise_chunk_boundary(client, engine):
    system = lmc.systems.cart_pendulum(noise="erasure", p=0.7, substeps=3)
    kw = dict(boxes=(9, 8), samples_per_box=4, seed=5, quiet=True, engine=engine,
              keep_noise_matrices=True)
    serial = lmc.discretize(system, **kw)
    # the order of the sum matters here: the naive combination of the per-noise matrices
    # differs from the serial entries (so equality below is not luck)
    naive = sum(int(np.count_nonzero((0.7 * Pn[0] + 0.3 * Pn[1]).tocsr().data != Pa.data))
                for Pn, Pa in zip(serial.P_noise, serial.P, strict=True))
    assert naive > 100
    # 72 boxes in ranges of 10: every range boundary cuts a control's rows; noise 0 | noise 1
    chunked = lmc.discretize(system, client=client, chunks={"boxes": 10, "controls": 5,
                                                            "noise": 1}, **kw)
    assert_identical(chunked, serial)
    assert_identical(lmc.discretize(system, client=client, **kw), serial)


def test_the_paper_case_1_model_on_two_workers(client):
    system = lmc.systems.cart_pendulum(noise="damping", sigma=0.1, substeps=2)
    kw = dict(boxes=(12, 10), samples_per_box=3, seed=0, quiet=True)
    serial = lmc.discretize(system, **kw)
    assert_identical(lmc.discretize(system, client=client, chunks={"boxes": 17, "noise": 3},
                                    **kw), serial)


def test_seed_none_is_fixed_on_the_client_and_recorded(client):
    system = lmc.systems.cart_pendulum(noise="none", substeps=2)
    a = lmc.discretize(system, boxes=(6, 6), samples_per_box=2, seed=None, quiet=True,
                       client=client)
    seed = a.params["seed"]
    assert isinstance(seed, int)
    assert_identical(a, lmc.discretize(system, boxes=(6, 6), samples_per_box=2, seed=seed,
                                       quiet=True))


def test_the_plan_covers_every_box_control_and_noise_value_once():
    tasks = dist.plan(N=23, M=5, L=3, boxes=7, controls=2, noise=2)
    seen = np.zeros((23, 5, 3), dtype=int)
    for t in tasks:
        for a in t.controls:
            for l in t.noise:
                seen[t.lo:t.hi, a, l] += 1
    assert np.all(seen == 1)
    assert len(tasks) == 4 * 3 * 2


def test_bad_clients_and_chunks_are_refused(client):
    system = lmc.systems.cart_pendulum(noise="none", substeps=2)
    with pytest.raises(InputError, match="dask.distributed.Client"):
        lmc.discretize(system, boxes=(4, 4), quiet=True, client="tcp://nowhere:8786")
    with pytest.raises(InputError, match="pass client= too"):
        lmc.discretize(system, boxes=(4, 4), quiet=True, chunks={"boxes": 3})
    with pytest.raises(InputError, match="chunks"):
        lmc.discretize(system, boxes=(4, 4), quiet=True, client=client, chunks={"rows": 3})
    with pytest.raises(InputError, match="chunks\\['noise'\\]"):
        lmc.discretize(system, boxes=(4, 4), quiet=True, client=client, chunks={"noise": 0})


def test_an_unpicklable_system_is_refused_before_anything_runs(client):
    lock = threading.Lock()
    base = lmc.systems.cart_pendulum(noise="none", substeps=2)

    def locked_step(x, u, xi):
        with lock:
            return base.step(x, u, xi)

    system = lmc.systems.ControlledSystem.from_map(
        locked_step, base.domain, base.controls, base.noise, base.cost, base.equilibrium)
    with pytest.raises(InputError, match="the system cannot be pickled"):
        lmc.discretize(system, boxes=(4, 4), quiet=True, client=client)


def test_worker_processes_receive_a_vector_field_defined_here():
    """Real worker processes: the field below (a closure) travels by value (cloudpickle) and
    is compiled there; the model is the serial one."""
    k = 0.7

    def spring(x, u, xi, out):
        out[0] = x[1]
        out[1] = -k * x[0] - 0.1 * x[1] + u[0] + xi[0]

    system = lmc.systems.ControlledSystem.from_vector_field(
        spring, 0.2, 2, domain=lmc.Domain([-2.0, -2.0], [2.0, 2.0]),
        controls=[-1.0, 0.0, 1.0], noise=lmc.systems.uniform_noise(-0.1, 0.1, 3),
        cost=lmc.systems.QuadraticCost(), equilibrium=[0.0, 0.0])
    kw = dict(boxes=(10, 10), samples_per_box=3, seed=2, quiet=True)
    serial = lmc.discretize(system, **kw)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=":0") as cluster, \
            distributed.Client(cluster) as c:
        assert_identical(lmc.discretize(system, client=c, chunks={"boxes": 30}, **kw), serial)
