"""Projections of box fields of any dimension onto two of them, against a loop over boxes."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol import plotting
from lmcontrol.errors import InputError

pytest.importorskip("matplotlib")

GRID = lmc.BoxGrid([0.0, -1.0, -np.pi, 0.0], [2.0, 1.0, np.pi, 5.0], (3, 4, 5, 2),
                   [False, False, True, False], ("a", "b", "c", "d"), ("m", "", "rad", "s"))


def _brute(values, dims, how):
    """The projection by a loop over every box and its multi-index."""
    i, j = dims
    cells: dict[tuple[int, int], list[float]] = {}
    for box in range(GRID.n_boxes):
        mi = np.unravel_index(box, GRID.shape)
        if not np.isnan(values[box]):
            cells.setdefault((mi[i], mi[j]), []).append(values[box])
    out = np.full((GRID.shape[i], GRID.shape[j]), np.nan)
    agg = {"mean": np.mean, "sum": np.sum, "min": np.min, "max": np.max}[how]
    for (a, b), vals in cells.items():
        out[a, b] = agg(vals)
    return out.ravel()


@pytest.mark.parametrize("how", plotting.PROJECTIONS)
@pytest.mark.parametrize("dims", [(0, 1), (2, 3), (3, 0), (1, 2)])
def test_project_aggregates_over_the_other_dimensions(dims, how):
    rng = np.random.default_rng(7)
    values = rng.normal(size=GRID.n_boxes)
    values[rng.random(GRID.n_boxes) < 0.3] = np.nan
    # a whole (dims) cell of NaN boxes stays NaN
    mi = GRID.multi_index(np.arange(GRID.n_boxes))
    values[(mi[:, dims[0]] == 0) & (mi[:, dims[1]] == 1)] = np.nan
    sub, got = plotting.project(GRID, values, dims, how)
    want = _brute(values, dims, how)
    np.testing.assert_allclose(got, want, rtol=1e-12, equal_nan=True)
    assert np.isnan(got.reshape(sub.shape)[0, 1])
    assert sub.shape == (GRID.shape[dims[0]], GRID.shape[dims[1]])
    assert sub.names == (GRID.names[dims[0]], GRID.names[dims[1]])
    np.testing.assert_array_equal(sub.lower, GRID.lower[list(dims)])
    np.testing.assert_array_equal(sub.periodic, GRID.periodic[list(dims)])


def test_plot_projection_draws_the_projection_with_the_grids_labels():
    values = np.arange(GRID.n_boxes, dtype=float)
    ax = plotting.plot_projection(GRID, values, (2, 0), "max", title="field", label="v")
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("c [rad]", "a [m]")
    assert ax.get_title() == "field\n(max over b, d)"
    Z = np.ma.getdata(ax.collections[0].get_array()).reshape(3, 5)  # rows: a, columns: c
    np.testing.assert_array_equal(Z.T.ravel(), _brute(values, (2, 0), "max"))
    np.testing.assert_allclose(ax.get_xlim(), (-np.pi, np.pi))
    # a 2-d grid projects onto itself
    g2 = lmc.BoxGrid([0, 0], [1, 1], (2, 3))
    sub, got = plotting.project(g2, np.arange(6.0), (0, 1))
    np.testing.assert_array_equal(got, np.arange(6.0))
    _, got = plotting.project(g2, np.arange(6.0), (1, 0))
    np.testing.assert_array_equal(got, np.arange(6.0).reshape(2, 3).T.ravel())


def test_project_refuses_bad_arguments():
    with pytest.raises(InputError, match="two different state dimensions"):
        plotting.project(GRID, np.zeros(GRID.n_boxes), (1, 1))
    with pytest.raises(InputError, match="two different state dimensions"):
        plotting.project(GRID, np.zeros(GRID.n_boxes), (0, 4))
    with pytest.raises(InputError, match="how"):
        plotting.project(GRID, np.zeros(GRID.n_boxes), (0, 1), "median")
    with pytest.raises(InputError, match="one value per box"):
        plotting.project(GRID, np.zeros(3), (0, 1))
