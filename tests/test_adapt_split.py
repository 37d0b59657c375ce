"""Which dimension a refined box is cut along (``AdaptOptions.split``, ``split_dims``).

On a system whose first coordinate is inert (it never moves, costs nothing, and the target
spans it), the value function does not depend on it at all, so the pointwise Bellman value
varies along the second coordinate only: ``split="value"`` must cut every box whose value
varies along the second, whatever the boxes' shapes, while ``"longest"`` cuts by shape alone.
"""

from __future__ import annotations

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol.adaptive import AdaptOptions, adapt, split_dims
from lmcontrol.errors import InputError
from lmcontrol.model.partition import TreePartition
from lmcontrol.model.systems.base import ControlledSystem, deterministic_noise
from lmcontrol.model.tree_build import discretize_partition


def _step(x, u, xi, swap):
    a, b = (1, 0) if swap else (0, 1)
    out = np.array(x, dtype=float, copy=True)
    out[:, b] = 0.8 * x[:, b] + 0.5 * u[:, 0]
    return out


def inert(swap: bool = False) -> ControlledSystem:
    """``x_a' = x_a`` (inert), ``x_b' = 0.8 x_b + u / 2``, cost ``x_b^2 + u^2 / 10``; with
    ``swap`` the roles of the two coordinates are exchanged."""
    b = 0 if swap else 1

    def cost(x, u, xi):
        return x[:, b] ** 2 + 0.1 * u[:, 0] ** 2

    return ControlledSystem(lambda x, u, xi: _step(x, u, xi, swap),
                            lmc.Domain([-1.0, -1.0], [1.0, 1.0]), [-1.0, 0.0, 1.0],
                            deterministic_noise(), cost, [0.0, 0.0], name="inert")


def _radius(swap: bool):
    return (0.1, 1.0) if swap else (1.0, 0.1)


@pytest.mark.parametrize("swap", [False, True])
def test_the_value_split_cuts_along_the_coordinate_the_value_depends_on(swap):
    """Boxes three times as long along the inert coordinate as along the other: "longest"
    cuts the inert one everywhere; "value" cuts the live one wherever v is not flat, and only
    a box whose fitted v is constant falls back to its longest side."""
    system = inert(swap)
    shape = (4, 12) if not swap else (12, 4)
    tree = TreePartition.uniform(system.domain, shape)
    model = discretize_partition(system, tree, 6, 0, target_radius=_radius(swap), quiet=True)
    sol = lmc.solve(model, 1.05, "pi")
    assert sol.ok
    live, dead = (0, 1) if swap else (1, 0)
    boxes = np.setdiff1d(np.arange(tree.n_boxes), model.target)
    longest = split_dims(system, tree, sol, boxes, method="longest")
    assert np.all(longest == dead)
    dims = split_dims(system, tree, sol, boxes)
    assert np.count_nonzero(dims == live) >= 0.8 * boxes.size
    # where the fit is flat the cut is the longest side: never the live one by accident
    assert np.all((dims == live) | (dims == longest))


def test_value_splits_are_reproducible_and_used_by_adapt():
    """The same seed gives the same cuts; an adaptive run with ``split="value"`` refines the
    live coordinate more finely and ends certified."""
    system = inert()
    r = adapt(system, boxes=(4, 4), max_boxes=60, samples_per_box=4, seed=3, quiet=True,
              indicator="residual",
              options=AdaptOptions(split="value", target_radius=_radius(False)))
    again = adapt(system, boxes=(4, 4), max_boxes=60, samples_per_box=4, seed=3, quiet=True,
                  indicator="residual",
                  options=AdaptOptions(split="value", target_radius=_radius(False)))
    assert r.ok and r.partition.n_boxes == 60
    lo, hi = r.partition.bounds()
    np.testing.assert_array_equal(lo, again.partition.bounds()[0])
    cells = np.log2((system.domain.upper - system.domain.lower) / (hi - lo))
    assert cells[:, 1].mean() > cells[:, 0].mean() + 0.5


@pytest.mark.parametrize("bad, param", [({"split": "widest"}, "options.split"),
                                        ({"split": "value", "split_points": 3},
                                         "options.split_points")])
def test_bad_split_options_are_refused_by_name(bad, param):
    with pytest.raises(InputError, match=param):
        adapt(inert(), boxes=(4, 4), max_boxes=20, quiet=True, options=AdaptOptions(**bad))
