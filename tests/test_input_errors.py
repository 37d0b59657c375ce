"""Bad inputs raise an ``lmcontrol.errors`` error naming the argument (issue 19, items 9 and 12).

Each reproducer of the report: ``gamma=10**400`` (OverflowError before), ``max_iter=10**30``
(TypeError before, "unexpected TypeError" in the CLI), ``solver="PI"`` (accepted though names
are exact), ``discretize(client=<closed client>)`` and a Dask worker that always dies (raw
RuntimeError / TypeError before), the CLI's empty options and an output that is an input.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from problems import CHAIN_GAMMA, chain_model

import lmcontrol as lmc
from lmcontrol.errors import ClusterError, InputError, SolverNotAvailableError
from lmcontrol.validation import (
    MAX_COUNT,
    check_count,
    check_float,
    check_gamma,
    check_max_iter,
    check_time_limit,
)


# ----------------------------------------------------------------------------- validators
@pytest.mark.parametrize("gamma, problem", [
    (10**400, "too large for a float"),
    (-(10**400), "too large for a float"),
    (Fraction(10**400, 3), "too large for a float"),
    (float("nan"), "not finite"),
    (float("inf"), "not finite"),
    (-math.inf, "not finite"),
    (np.float64("nan"), "not finite"),
    (0, "not positive"),
    ("1.05", "not a number"),
    (True, "not a number"),
])
def test_check_gamma_refuses_what_is_not_a_finite_positive_float(gamma, problem):
    with pytest.raises(InputError) as e:
        check_gamma(gamma)
    assert e.value.argument == "gamma" and problem in str(e.value) and "1.05" in str(e.value)


def test_check_gamma_accepts_big_but_representable_numbers():
    assert check_gamma(10**300) == 1e300
    assert check_gamma(np.float32(1.5)) == 1.5
    assert check_gamma(Fraction(21, 20)) == 1.05


def test_solve_refuses_an_overflowing_gamma_by_name():
    """The report's `solve(gamma=10**400)`: OverflowError before."""
    with pytest.raises(InputError, match="invalid `gamma`: too large for a float"):
        lmc.solve(chain_model(), gamma=10**400)


def test_every_float_validator_refuses_an_overflowing_int():
    with pytest.raises(InputError, match="invalid `time_limit`: too large"):
        check_time_limit(10**400)
    with pytest.raises(InputError, match="invalid `tol`: too large"):
        check_float("tol", 10**400, finite=False)


@pytest.mark.parametrize("value, problem", [
    (10**30, "out of range"), (1e30, "out of range"), (MAX_COUNT + 1, "out of range"),
    (0, "out of range"), (-5, "out of range"), (1.5, "not an integer"),
    (float("nan"), "not an integer"), (float("inf"), "not an integer"),
    (True, "not an integer"), ("1000", "not an integer"), (None, "not an integer"),
])
def test_check_max_iter_refuses_huge_and_non_integer_counts(value, problem):
    with pytest.raises(InputError) as e:
        check_max_iter(value)
    assert e.value.argument == "max_iter" and problem in str(e.value)
    assert "2**63 - 1" in str(e.value)


@pytest.mark.parametrize("value, expected", [
    (1000, 1000), (np.int64(7), 7), (np.uint8(3), 3), (1e6, 1_000_000), (MAX_COUNT, MAX_COUNT),
])
def test_check_max_iter_accepts_integer_counts_exactly(value, expected):
    out = check_max_iter(value)
    assert type(out) is int and out == expected


def test_check_count_bounds_are_the_callers():
    assert check_count("check_every", 0, minimum=0) == 0
    with pytest.raises(InputError, match="invalid `n`: out of range .* from 2 to 9"):
        check_count("n", 10, minimum=2, maximum=9)


# ----------------------------------------------------------------------------- solver names
@pytest.mark.parametrize("name, right", [("PI", "pi"), ("Highs", "highs"), ("higs", "highs"),
                                         ("highspy_ipm", "highspy-ipm"), (" pi", "pi")])
def test_solver_names_are_exact_and_the_error_gives_the_spelling(name, right):
    with pytest.raises(SolverNotAvailableError) as e:
        lmc.solvers.get_backend(name)
    assert f"unknown solver {name!r} (did you mean {right!r}?)" in str(e.value)
    assert "names are exact" in str(e.value)


def test_solve_with_solver_PI_is_refused_and_pi_solves():
    """The report's `solver="PI"`, accepted before though matching is documented exact."""
    model = chain_model()
    with pytest.raises(SolverNotAvailableError, match="did you mean 'pi'"):
        lmc.solve(model, CHAIN_GAMMA, solver="PI")
    assert lmc.solve(model, CHAIN_GAMMA, solver="pi").status == "optimal"


def test_an_unlike_name_gets_no_suggestion():
    with pytest.raises(SolverNotAvailableError) as e:
        lmc.solvers.get_backend("gurobi")
    assert "did you mean" not in str(e.value) and "pi, vi, highs" in str(e.value)


# ----------------------------------------------------------------------------- Dask clients
def _pendulum():
    return lmc.systems.cart_pendulum(noise="none", substeps=2)


def test_a_closed_client_is_refused_by_name():
    """The report's `discretize(client=<closed client>)`: a raw RuntimeError before."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=":0") as cluster:
        client = distributed.Client(cluster)
        client.close()
        with pytest.raises(InputError) as e:
            lmc.discretize(_pendulum(), boxes=(4, 4), samples_per_box=2, quiet=True,
                           client=client)
    assert e.value.argument == "client"
    assert "status='closed'" in str(e.value) and "client=None" in str(e.value)


_MAIN_PID = None


def _dies_on_workers(x, u, xi):
    """The pendulum's map, except that it kills any process but the test's own."""
    import os

    if os.getpid() != _MAIN_PID:
        os._exit(3)
    return _pendulum().step(x, u, xi)


@pytest.mark.parametrize("failures", [0, 3], ids=["killed-worker", "tasks-cancelled"])
def test_a_worker_that_always_dies_is_a_cluster_error_naming_client(failures):
    """The report's TypeError "'FutureCancelledError' object is not subscriptable": with the
    retries (Dask's default 3) the scattered settings die with the worker and the tasks come
    back cancelled; with none the scheduler reports KilledWorker. Both are ClusterErrors."""
    import os

    distributed = pytest.importorskip("distributed")
    dask = pytest.importorskip("dask")
    global _MAIN_PID
    _MAIN_PID = os.getpid()
    base = _pendulum()
    system = lmc.systems.ControlledSystem.from_map(_dies_on_workers, base.domain, base.controls,
                                                   base.noise, base.cost, base.equilibrium)
    with dask.config.set({"distributed.scheduler.allowed-failures": failures}), \
            distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                     dashboard_address=":0", silence_logs=50) as cluster, \
            distributed.Client(cluster) as client:
        with pytest.raises(ClusterError) as e:
            lmc.discretize(system, boxes=(4, 4), samples_per_box=2, quiet=True, client=client,
                           engine="numpy")
    msg = str(e.value)
    assert "the distributed build on `client` failed" in msg and "client=None" in msg
    assert "chunks=" in msg and e.value.__cause__ is not None


# ----------------------------------------------------------------------------- no assert
def test_paper_checks_the_exit_rule_reading_without_assert(tmp_path, monkeypatch):
    """apps/paper.py's `assert sim_exit is not None` (gone under `python -O`) is an explicit
    check: a simulate that broke its promise is an LmcontrolError, not an AttributeError."""
    import dataclasses

    from lmcontrol.apps.paper import run_paper
    from lmcontrol.errors import LmcontrolError

    real = lmc.simulate

    def no_exit_reading(*args, **kwargs):
        return dataclasses.replace(real(*args, **kwargs), exit_rule=None)

    monkeypatch.setattr(lmc, "simulate", no_exit_reading)
    with pytest.raises(LmcontrolError, match=r"simulate\(exit='both'\) returned no exit-rule"):
        run_paper(out=tmp_path / "paper", quick=True, boxes=6, quiet=True, figures=False)
