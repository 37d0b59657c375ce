"""Shared pytest configuration and fixtures: headless matplotlib, figures closed after every
test, and the paper's pendulum models built once per session for every test file that needs
one (:func:`pendulum` and :func:`solved_pendulum`; the problems themselves are written in
``tests/problems.py``)."""

from __future__ import annotations

import os
import sys

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(autouse=True)
def _close_figures():
    """Close every matplotlib figure a test opened (only when matplotlib is in use)."""
    yield
    if "matplotlib.pyplot" in sys.modules:
        sys.modules["matplotlib.pyplot"].close("all")


@pytest.fixture(scope="session")
def pendulum():
    """``pendulum(boxes, samples, *, substeps=None, seed=0, noise="damping", **params)`` ->
    ``(system, model)``: the paper's cart pendulum discretized on ``boxes x boxes``, built once
    per session for each set of arguments (models are immutable, so sharing is safe)."""
    import lmcontrol as lmc

    built: dict[tuple, tuple] = {}

    def build(boxes: int, samples: int, *, substeps: int | None = None, seed: int | None = 0,
              noise: str = "damping", **params: float) -> tuple:
        key = (boxes, samples, substeps, seed, noise, tuple(sorted(params.items())))
        if key not in built:
            if noise == "damping":
                params.setdefault("sigma", 0.1)
            kw = {} if substeps is None else {"substeps": substeps}
            system = lmc.systems.cart_pendulum(noise=noise, **params, **kw)
            model = lmc.discretize(system, boxes=(boxes, boxes), samples_per_box=samples,
                                   seed=seed, quiet=True)
            built[key] = (system, model)
        return built[key]

    return build


@pytest.fixture(scope="session")
def solved_pendulum():
    """``solved_pendulum(boxes, samples=3)`` -> ``(system, model, solution)``: Case 1 solved by
    certified policy iteration at gamma = 1.05 (:func:`problems.solved_pendulum`), once per
    session for each size."""
    from problems import solved_pendulum as solve

    solved: dict[tuple[int, int], tuple] = {}

    def get(boxes: int, samples: int = 3) -> tuple:
        if (boxes, samples) not in solved:
            solved[(boxes, samples)] = solve(boxes, samples)
        return solved[(boxes, samples)]

    return get


@pytest.fixture
def no_work(monkeypatch):
    """Fail the test if the CLI starts any work (a build, a load or a solve): what it must
    check (arguments, paths) it checks first."""
    import lmcontrol as lmc

    def refuse(*args, **kwargs):
        raise AssertionError("the CLI started working before checking its arguments")

    for name in ("discretize", "solve", "compare", "gamma_max"):
        monkeypatch.setattr(lmc, name, refuse)
    monkeypatch.setattr(lmc.TransferModel, "load", refuse)


@pytest.fixture(scope="module")
def client():
    """A two-worker in-process Dask cluster (one per test module that asks for it)."""
    distributed = pytest.importorskip("distributed", reason="pip install 'lmcontrol[distributed]'")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                       dashboard_address=":0")
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()
