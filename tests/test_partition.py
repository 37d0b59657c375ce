"""Box grids: indexing, wrap, saturation, targets and sample points."""

from __future__ import annotations

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol.errors import InputError


def grid2(periodic=(True, False)):
    return lmc.BoxGrid([-np.pi, -10.0], [np.pi, 10.0], (70, 70), periodic)


def test_index_matches_floor_formula_and_centres_roundtrip():
    g = grid2()
    c = g.centers()
    assert c.shape == (4900, 2)
    np.testing.assert_array_equal(g.index(c), np.arange(4900))
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(-np.pi, np.pi, 1000), rng.uniform(-10, 10, 1000)])
    i = np.floor((pts[:, 0] + np.pi) / (2 * np.pi / 70)).astype(int)
    j = np.floor((pts[:, 1] + 10) / (20 / 70)).astype(int)
    np.testing.assert_array_equal(g.index(pts), i * 70 + j)
    np.testing.assert_allclose(g.volumes(), (2 * np.pi / 70) * (20 / 70))
    assert g.box_volume * g.n_boxes == pytest.approx(40 * np.pi)


def test_periodic_wrap_and_saturation():
    g = grid2()
    # an angle of pi + 0.01 wraps to -pi + 0.01 (first column); xdot beyond 10 saturates
    pts = np.array([[np.pi + 0.01, 0.05], [-np.pi - 0.01, 0.05], [0.01, 25.0], [0.01, -25.0]])
    idx = g.index(pts)
    mi = g.multi_index(idx)
    assert mi[0, 0] == 0 and mi[1, 0] == 69
    assert mi[2, 1] == 69 and mi[3, 1] == 0
    # the exit rule drops the two points that left the non-periodic dimension
    ex = g.index(pts, exit="exit")
    np.testing.assert_array_equal(ex[:2], idx[:2])
    np.testing.assert_array_equal(ex[2:], [-1, -1])
    # non-finite points never get a box
    assert g.index(np.array([[np.nan, 0.0]]))[0] == -1
    # the upper bound of a periodic dimension is the lower one
    assert g.multi_index(g.index(np.array([[np.pi, 0.0]])))[0, 0] == 0


def test_default_target_is_the_four_boxes_meeting_at_the_origin():
    g = grid2()
    t = g.target_boxes([0.0, 0.0])
    assert t.size == 4
    c = g.centers(t)
    np.testing.assert_allclose(np.abs(c), [[np.pi / 70, 10 / 70]] * 4)


def test_target_neighbourhood_and_periodic_corner():
    g = lmc.BoxGrid([0.0, 0.0], [1.0, 1.0], (10, 10), (True, False))
    # a neighbourhood of radius 0.15 around (0.5, 0.5) meets boxes 3..6 in both dims
    t = g.target_boxes([0.5, 0.5], 0.15)
    mi = g.multi_index(t)
    assert set(mi[:, 0]) == {3, 4, 5, 6} and set(mi[:, 1]) == {3, 4, 5, 6}
    # a point on the periodic seam touches the first and the last column
    t0 = g.target_boxes([0.0, 0.55])
    assert set(g.multi_index(t0)[:, 0]) == {0, 9}
    assert set(g.multi_index(t0)[:, 1]) == {5}


def test_sample_points_random_and_grid():
    g = lmc.BoxGrid([0.0], [1.0], (4,))
    a = g.sample_points(10, "random", seed=0)
    b = g.sample_points(10, "random", seed=0)
    c = g.sample_points(10, "random", seed=1)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all(g.index(a.reshape(-1, 1)) == np.repeat(np.arange(4), 10))
    gp = g.sample_points(4, "grid")
    np.testing.assert_allclose(gp[0, :, 0], [1 / 32, 3 / 32, 5 / 32, 7 / 32])
    with pytest.raises(InputError, match="perfect 2-th power"):
        grid2().sample_points(10, "grid")


def test_grid_validation():
    with pytest.raises(InputError, match="lower bound >= upper bound"):
        lmc.BoxGrid([0.0], [0.0], (3,))
    with pytest.raises(InputError, match="boxes"):
        lmc.BoxGrid([0.0], [1.0], (0,))
    with pytest.raises(InputError, match="exit"):
        lmc.BoxGrid([0.0], [1.0], (3,)).index(np.zeros((1, 1)), exit="wrap")
