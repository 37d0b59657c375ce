"""Box grids: indexing, wrap, saturation, targets and sample points."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.sparse as sp
from problems import recorded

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


# ---------------------------------------------------------------------- tree partitions
from lmcontrol.model.partition import (  # noqa: E402
    CODE_SIDES,
    MAX_DEPTH,
    Partition,
    TreePartition,
    next_side,
)


def random_tree(seed=0, rounds=5, base=(6, 5), periodic=(True, False)):
    """A tree over [-pi, pi) x [-10, 10] (or, for a 3-d base, [-1, 1] x [-pi, pi) x [-2, 3])
    refined at random leaves along random dimensions."""
    rng = np.random.default_rng(seed)
    if len(base) == 3:
        grid = lmc.BoxGrid([-1.0, -np.pi, -2.0], [1.0, np.pi, 3.0], base, periodic)
    else:
        grid = lmc.BoxGrid([-np.pi, -10.0], [np.pi, 10.0], base, periodic)
    t = TreePartition(grid)
    for _ in range(rounds):
        pick = rng.choice(t.n_boxes, size=max(1, t.n_boxes // 3), replace=False)
        t = t.refine(pick, rng.integers(0, t.dim, pick.size)).partition
    return t


def brute_force_index(t, pts, exit):
    """The box of each point by testing every box's bounds (independent of the descent):
    periodic coordinates wrapped; boxes are half-open [lo, hi), and under "saturate" a box on
    a non-periodic bound of the domain reaches beyond it to infinity (the boundary box takes
    what lies beyond), while "exit" refuses points beyond."""
    lo, hi = t.bounds()
    dom = t.domain
    p = pts.copy()
    per = dom.periodic
    p[:, per] = dom.lower[per] + np.mod(p[:, per] - dom.lower[per], dom.span[per])
    out_of = np.any(((p < dom.lower) | (p > dom.upper)) & ~per, axis=1)
    tol = 1e-9 * dom.span
    lo = np.where(~per & (lo <= dom.lower + tol), -np.inf, lo)
    hi = np.where(~per & (hi >= dom.upper - tol), np.inf, hi)
    inside = (p[:, None, :] >= lo[None]) & (p[:, None, :] < hi[None])
    hit = np.all(inside, axis=2)
    count = hit.sum(axis=1)
    idx = np.where(count == 1, np.argmax(hit, axis=1), -2)
    bad = ~np.all(np.isfinite(pts), axis=1) | (out_of if exit == "exit" else False)
    return np.where(bad, -1, idx)


def near_a_cell_face(t, pts, rel=1e-9):
    """Points within ``rel`` cell widths of a face of the base grid (where the grid's floor
    arithmetic, not the bounds, decides the cell)."""
    g = t.base
    with np.errstate(invalid="ignore"):
        u = (t.wrap(pts) - g.lower) / g.widths
        return np.any(np.abs(u - np.round(u)) < rel, axis=1)


@pytest.mark.parametrize("exit", ["saturate", "exit"])
def test_tree_index_matches_brute_force_over_the_leaf_bounds(exit):
    t = random_tree(1)
    assert t.leaf_depth.max() >= 3 and not t.is_uniform
    rng = np.random.default_rng(7)
    n = 4000
    # inside, beyond the periodic seam (wraps) and beyond the non-periodic bounds
    pts = np.column_stack([rng.uniform(-3 * np.pi, 3 * np.pi, n), rng.uniform(-13, 13, n)])
    # points on the split faces inside base cells: a deep leaf's lower corner in the split dim
    lo, hi = t.bounds()
    cell_lo = t.base.bounds()[0][t.leaf_cell]
    deep = np.flatnonzero(np.any(lo != cell_lo, axis=1))
    k = np.argmax(lo[deep] != cell_lo[deep], axis=1)
    face = t.centers(deep)
    face[np.arange(deep.size), k] = lo[deep, k]
    pts = np.vstack([pts, face, [[np.nan, 0.0], [0.0, np.inf]]])
    keep = ~near_a_cell_face(t, pts)
    got = t.index(pts, exit=exit)
    want = brute_force_index(t, pts, exit)
    assert np.all(want[keep] >= -1), "a point in no leaf or in two"
    np.testing.assert_array_equal(got[keep], want[keep])
    assert face.shape[0] > 50 and keep[n:n + face.shape[0]].mean() > 0.9
    assert np.all(got[-2:] == -1)
    if exit == "exit":
        assert np.sum(got == -1) > 500  # the points beyond xdot = +-10 left
    # points on the faces of the base grid: the grid's cell, and a leaf whose closed box
    # holds the point
    on = ~keep[:n]
    cells = t.base.index(pts[:n][on], exit=exit)
    g = got[:n][on]
    np.testing.assert_array_equal(np.where(g >= 0, t.leaf_cell[g], -1), cells)


def test_tree_index_matches_brute_force_in_three_dimensions():
    t = random_tree(9, rounds=6, base=(3, 4, 2), periodic=(False, True, False))
    assert set(t.split_dim[t.split_dim >= 0]) == {0, 1, 2}
    rng = np.random.default_rng(1)
    pts = rng.uniform([-1.5, -7.0, -3.0], [1.5, 7.0, 4.0], (5000, 3))
    keep = ~near_a_cell_face(t, pts)
    for exit in ("saturate", "exit"):
        want = brute_force_index(t, pts, exit)
        assert np.all(want[keep] >= -1)
        np.testing.assert_array_equal(t.index(pts, exit=exit)[keep], want[keep])
    np.testing.assert_array_equal(t.index(t.centers()), np.arange(t.n_boxes))


def test_a_point_that_wraps_onto_the_seam_lies_in_the_first_half():
    """Just below -pi an angle wraps to -pi + 2 pi, which rounds to pi: the grid puts it in the
    first cell (the seam), and the descent in that cell's lower half."""
    t = TreePartition.uniform(lmc.Domain([-np.pi, -1.0], [np.pi, 1.0], [True, False]), (4, 1))
    t = t.refine([0], 0).partition.refine([0], 0).partition
    x = np.nextafter(-np.pi, -np.inf)
    assert t.wrap(np.array([[x, 0.0]]))[0, 0] == np.pi
    assert t.index(np.array([[x, 0.0], [-np.pi, 0.0], [np.pi, 0.0]])).tolist() == [0, 0, 0]


def test_tree_index_in_chunks_equals_it_at_once():
    t = random_tree(2, rounds=7, base=(10, 10))
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-np.pi, np.pi, 200_000), rng.uniform(-10, 10, 200_000)])
    whole = t.index(pts)
    parts = np.concatenate([t.index(pts[i:i + 7_000]) for i in range(0, pts.shape[0], 7_000)])
    np.testing.assert_array_equal(whole, parts)
    # every point lands in a box holding it
    lo, hi = t.bounds()
    assert np.all((pts >= lo[whole]) & (pts <= hi[whole]))


def test_a_tree_never_split_is_its_base_grid_bit_for_bit():
    g = lmc.BoxGrid([-np.pi, -10.0], [np.pi, 10.0], (9, 7), (True, False), names=("x", "v"))
    t = TreePartition.uniform(g.domain, (9, 7))
    assert t.is_uniform and t.base == g and t.n_boxes == g.n_boxes == len(t)
    assert isinstance(t, Partition) and isinstance(g, Partition)
    rng = np.random.default_rng(5)
    pts = np.column_stack([rng.uniform(-7, 7, 5000), rng.uniform(-12, 12, 5000)])
    pts = np.vstack([pts, g.centers(), g.bounds()[0], [[np.nan, 1.0]]])
    for exit in ("saturate", "exit"):
        np.testing.assert_array_equal(t.index(pts, exit=exit), g.index(pts, exit=exit))
    for a, b in zip(t.bounds(), g.bounds(), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(t.centers(), g.centers())
    np.testing.assert_array_equal(t.volumes(), g.volumes())
    for method, S in (("random", 4), ("grid", 9)):
        np.testing.assert_array_equal(t.sample_points(S, method, 11),
                                      g.sample_points(S, method, 11))
        np.testing.assert_array_equal(t.sample_points(S, method, 11, boxes=(5, 20)),
                                      g.sample_points(S, method, 11, boxes=(5, 20)))
    for radius in (None, 0.3, [1.0, 2.0]):
        np.testing.assert_array_equal(t.target_boxes([0.0, 0.0], radius),
                                      g.target_boxes([0.0, 0.0], radius))
    np.testing.assert_array_equal(t.target_boxes([np.pi, 0.5]), g.target_boxes([np.pi, 0.5]))
    lo, hi = g.box_bounds(17)
    np.testing.assert_array_equal(t.box_bounds(17)[0], lo)
    np.testing.assert_array_equal(g.bounds()[1][17], hi)


def test_target_boxes_of_a_tree_are_the_boxes_meeting_the_neighbourhood():
    t = TreePartition.uniform(lmc.Domain([-np.pi, -10.0], [np.pi, 10.0], [True, False]), (6, 6))
    for k in range(4):  # bisect around the origin and the seam, so splits pass through both
        c = t.centers()
        near = (np.abs(c[:, 0]) < 2.0) | (np.abs(c[:, 0]) > 2.5)
        t = t.refine(np.flatnonzero(near & (np.abs(c[:, 1]) < 6.0)), k % 2).partition
    lo, hi = t.bounds()
    assert np.any(lo[:, 0] == 0.0) and np.any(lo[:, 1] == 0.0)  # faces through the origin

    tol = 1e-9 * (hi - lo)  # the grid's rule: closures meet within 1e-9 box widths

    def brute(x0, r):
        a, b = np.asarray(x0) - r, np.asarray(x0) + r
        ok = np.ones(t.n_boxes, dtype=bool)
        for k in range(2):
            shifts = (-2 * np.pi, 0.0, 2 * np.pi) if k == 0 else (0.0,)  # k = 0 wraps
            hit = np.zeros(t.n_boxes, dtype=bool)
            for s in shifts:
                hit |= (hi[:, k] + tol[:, k] >= a[k] + s) & (lo[:, k] - tol[:, k] <= b[k] + s)
            ok &= hit
        return np.flatnonzero(ok)

    for x0, r in (([0.0, 0.0], None), ([0.0, 0.0], 0.7), ([np.pi, 0.3], 0.2),
                  ([-np.pi + 0.5, 0.0], 0.5), ([-3.0, 1.0], [0.5, 2.0]), ([0.1, 9.9], 0.05)):
        got = t.target_boxes(x0, r)
        np.testing.assert_array_equal(got, brute(x0, 0.0 if r is None else np.asarray(r)))
    assert t.target_boxes([0.0, 0.0]).size == 4


def test_refine_maps_old_leaves_to_new_ones_and_keeps_their_points():
    t = random_tree(3, rounds=3)
    split = np.array([0, 5, t.n_boxes - 1, 17])
    r = t.refine(split, [1, 0, 1, 0])
    new = r.partition
    assert new.n_boxes == t.n_boxes + split.size
    kept = np.setdiff1d(np.arange(t.n_boxes), split)
    assert np.all(r.old_to_new[split] == -1)
    moved = r.old_to_new[kept]
    assert np.all(np.diff(moved) > 0)  # the numbering keeps its order
    np.testing.assert_array_equal(r.parent[moved], kept)
    for a, b in zip(t.bounds(), new.bounds(), strict=True):
        np.testing.assert_array_equal(a[kept], b[moved])
    # the points of an unsplit leaf do not depend on the numbering of the others
    np.testing.assert_array_equal(t.sample_points(6, seed=4)[kept],
                                  new.sample_points(6, seed=4)[moved])
    # each split leaf has two halves, holding it exactly
    lo, hi = t.bounds()
    nlo, nhi = new.bounds()
    vol, nvol = t.volumes(), new.volumes()
    for i, d in zip(split, [1, 0, 1, 0], strict=True):
        kids = np.flatnonzero(r.parent == i)
        assert kids.size == 2 and kids[1] == kids[0] + 1  # lower half first
        np.testing.assert_array_equal(nlo[kids[0]], lo[i])
        np.testing.assert_array_equal(nhi[kids[1]], hi[i])
        assert nhi[kids[0], d] == nlo[kids[1], d] == lo[i, d] + 0.5 * (hi[i, d] - lo[i, d])
        assert nvol[kids].sum() == vol[i]
    with pytest.raises(InputError, match="repeated leaf"):
        t.refine([1, 1], 0)
    with pytest.raises(InputError, match="dims"):
        t.refine([1], 2)
    with pytest.raises(InputError, match="leaves"):
        t.refine([t.n_boxes], 0)


def test_volumes_sum_to_the_domain_and_match_the_bounds():
    t = random_tree(4, rounds=6)
    lo, hi = t.bounds()
    assert np.all(lo < hi)
    total = 2 * np.pi * 20
    assert abs(t.volumes().sum() - total) <= 1e-12 * total
    np.testing.assert_allclose(t.volumes(), np.prod(hi - lo, axis=1), rtol=1e-12)
    # the boxes tile the domain: the volumes of the boxes holding random points agree with
    # their frequencies
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-np.pi, np.pi, 200_000), rng.uniform(-10, 10, 200_000)])
    freq = np.bincount(t.index(pts), minlength=t.n_boxes) / pts.shape[0]
    big = t.volumes() / total > 0.01
    np.testing.assert_allclose(freq[big], t.volumes()[big] / total, rtol=0.15)


def test_sample_points_lie_in_their_boxes_and_follow_the_seed():
    t = random_tree(5, rounds=4)
    pts = t.sample_points(7, seed=2)
    assert pts.shape == (t.n_boxes, 7, 2)
    np.testing.assert_array_equal(t.index(pts.reshape(-1, 2)), np.repeat(np.arange(t.n_boxes), 7))
    np.testing.assert_array_equal(t.sample_points(7, seed=2, boxes=(3, 40)), pts[3:40])
    assert not np.array_equal(t.sample_points(7, seed=3), pts)
    # uniform within a deep box: the mean of many points is its centre
    deep = int(np.argmax(t.leaf_depth))
    many = t.sample_points(4000, seed=0, boxes=(deep, deep + 1))[0]
    lo, hi = t.box_bounds(deep)
    np.testing.assert_allclose((many.mean(axis=0) - lo) / (hi - lo), 0.5, atol=0.02)
    grid = t.sample_points(4, "grid")
    np.testing.assert_allclose((grid[deep] - lo) / (hi - lo), [[0.25, 0.25], [0.25, 0.75],
                                                               [0.75, 0.25], [0.75, 0.75]])


def test_a_half_keeps_the_points_of_its_parent_on_its_side():
    """``"nested"`` points (:meth:`TreePartition.points_and_origins`): a half's
    points are those of its parent (the box it was cut from, before the cut) on its side of
    the cut, in their order, then points drawn for itself, S in all; the two halves draw S
    between them; every point lies in its box; and the points stay uniform in a deep box
    (the mean and the spread of many points, per dimension, those of the uniform law)."""
    t = random_tree(7, rounds=3)
    S = 9
    before = t.sample_points(S, "nested", seed=4)
    r = t.refine(np.arange(0, t.n_boxes, 3), np.arange(0, t.n_boxes, 3) % 2)
    new = r.partition
    pts, origin = new.points_and_origins(np.arange(new.n_boxes), S, "nested", seed=4)
    np.testing.assert_array_equal(pts, new.sample_points(S, "nested", seed=4))
    np.testing.assert_array_equal(t.sample_points(S, "nested", 4)[t.leaf_depth == 0],
                                  t.sample_points(S, "random", 4)[t.leaf_depth == 0])
    plain, none = new.points_and_origins(np.arange(new.n_boxes), S, "random", seed=4)
    assert np.all(none == -1) and not np.array_equal(plain, pts)
    born = np.flatnonzero(r.old_to_new[r.parent] < 0)
    kept_any = 0
    for lower, upper in zip(born[0::2], born[1::2], strict=True):
        p = r.parent[lower]
        total = 0
        for half in (lower, upper):
            lo, hi = new.box_bounds(half)
            assert np.all((pts[half] >= lo) & (pts[half] <= hi))
            mine = new.index(before[p]) == half  # the parent's points on this side
            k = int(mine.sum())
            assert np.all(origin[half, :k] >= 0) and np.all(origin[half, k:] == -1)
            np.testing.assert_array_equal(origin[half, :k], np.flatnonzero(mine))
            np.testing.assert_array_equal(pts[half, :k], before[p][mine])
            total += S - k
            kept_any += k
        assert total == S
    assert kept_any > 0
    unsplit = np.flatnonzero(r.old_to_new >= 0)
    np.testing.assert_array_equal(pts[r.old_to_new[unsplit]], before[unsplit])
    assert np.all(origin[r.old_to_new[unsplit]][new.leaf_depth[r.old_to_new[unsplit]] == 0]
                  == -1)
    # many points in a box five bisections deep: uniform (mean 1/2, variance 1/12 in units)
    deep = TreePartition.uniform(lmc.Domain([0.0, -1.0], [1.0, 1.0]), 2)
    for d in (0, 1, 0, 1, 1):
        deep = deep.refine([0], d).partition
    many, orig = deep.points_and_origins([0], 20_000, "nested", seed=1)
    lo, hi = deep.box_bounds(0)
    unit = (many[0] - lo) / (hi - lo)
    assert (orig >= 0).sum() > 400  # inherited from its ancestors' points
    np.testing.assert_allclose(unit.mean(axis=0), 0.5, atol=0.01)
    np.testing.assert_allclose(unit.var(axis=0), 1 / 12, atol=0.005)
    grid_pts, grid_orig = deep.points_and_origins([0], 4, "grid")
    assert np.all(grid_orig == -1)


def test_arrays_round_trip_and_equal_trees_give_equal_arrays():
    t = random_tree(6, rounds=5)
    d = t.to_arrays()
    assert all(k.startswith("tree1_") for k in d)
    back = TreePartition.from_arrays(d)
    assert back == t and back.n_boxes == t.n_boxes
    for a, b in zip(back.bounds(), t.bounds(), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(back.sample_points(3, seed=1), t.sample_points(3, seed=1))
    # the same bisections in another order: the same partition and the same arrays
    base = TreePartition.uniform(lmc.Domain([0.0, 0.0], [1.0, 1.0]), 3)
    a = base.refine([0, 4], [0, 1]).partition.refine([0], 1).partition
    b = base.refine([0], 0).partition.refine([0, 5], 1).partition
    assert a == b and a != base
    for k, v in a.to_arrays().items():
        np.testing.assert_array_equal(v, b.to_arrays()[k])
    # a bisection of a leaf that does not exist, and one out of order, are refused
    bad = dict(d)
    bad["tree1_split_key"] = d["tree1_split_key"].copy()
    bad["tree1_split_key"][-1] ^= np.uint64(1)
    with pytest.raises(InputError, match="bisection"):
        TreePartition.from_arrays(bad)
    bad = {k: (v[::-1].copy() if "split" in k else v) for k, v in d.items()}
    with pytest.raises(InputError):
        TreePartition.from_arrays(bad)
    bad = dict(d, tree1_split_dim=np.full_like(d["tree1_split_dim"], 5))
    with pytest.raises(InputError, match="dims"):
        TreePartition.from_arrays(bad)


def test_depth_limit():
    t = TreePartition.uniform(lmc.Domain([0.0], [1.0]), 1)
    for _ in range(MAX_DEPTH):
        t = t.refine([0], 0).partition
    assert t.n_boxes == MAX_DEPTH + 1 and t.leaf_depth[0] == MAX_DEPTH
    assert t.index(np.array([[0.0], [2.0**-MAX_DEPTH], [1.0]])).tolist() == [0, 1, MAX_DEPTH]
    with pytest.raises(InputError, match="too deep"):
        t.refine([0], 0)


# ---------------------------------------------------------------------- the build on a tree
from lmcontrol.model.tree_build import discretize_partition  # noqa: E402

ENGINES = ["numpy"] + (["compiled"] if lmc.kernels.numba_available() else [])


def case2(p=0.5):
    return lmc.systems.cart_pendulum(noise="erasure", p=p, substeps=2)


def assert_same_model(a, b):
    for Pa, Pb in zip(a.P, b.P, strict=True):
        np.testing.assert_array_equal(Pa.indptr, Pb.indptr)
        np.testing.assert_array_equal(Pa.indices, Pb.indices)
        np.testing.assert_array_equal(Pa.data, Pb.data)
    for name in ("G", "target", "m", "controls"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def case1():
    return lmc.systems.cart_pendulum(noise="damping", n_noise=3, substeps=2)


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("system, sampling, S, exit", [
    (case2, "random", 5, "saturate"), (case2, "grid", 4, "exit"), (case1, "random", 3, "exit")])
def test_the_build_on_an_unsplit_tree_is_the_uniform_build(engine, system, sampling, S, exit):
    s = system()
    kw = {"sampling": sampling, "exit": exit, "quiet": True, "engine": engine}
    ref = lmc.discretize(s, boxes=(12, 11), samples_per_box=S, seed=3, **kw)
    tree = TreePartition.uniform(s.domain, (12, 11))
    # blocks of 7 boxes: the blocks' points, rows and costs must join up
    got = discretize_partition(s, tree, S, 3, chunk_samples=7 * S * s.noise.n_values, **kw)
    assert_same_model(got, ref)
    assert got.params["engine"] == engine and got.grid is None
    if exit == "exit":
        assert np.asarray(got.P[0].sum(axis=1)).min() < 1  # mass left the domain
    # and on the grid itself (the other Partition)
    assert_same_model(discretize_partition(s, ref.grid, S, 3, **kw), ref)


def refined_case2_tree(s):
    t = TreePartition.uniform(s.domain, (12, 12))
    for k in range(3):
        pick = np.flatnonzero(np.abs(t.centers()[:, 0]) < 1.5 / (k + 1))
        t = t.refine(pick, k % 2).partition
    return t


def test_unsplit_rows_of_a_refined_build_are_the_old_rows_renumbered():
    s = case2()
    t = refined_case2_tree(s)
    old = discretize_partition(s, t, 5, 1, quiet=True)
    r = t.refine(np.flatnonzero(t.leaf_depth == 3)[::4], 0)
    new = discretize_partition(s, r.partition, 5, 1, quiet=True)
    reused = 0
    for Po, Pn in zip(old.P, new.P, strict=True):
        for i in np.flatnonzero(r.old_to_new >= 0)[::7]:
            cols = Po.indices[Po.indptr[i]:Po.indptr[i + 1]]
            if np.all(r.old_to_new[cols] >= 0):  # no column box was split
                row = Pn[r.old_to_new[i]]
                np.testing.assert_array_equal(row.indices, r.old_to_new[cols])
                np.testing.assert_array_equal(row.data, Po.data[Po.indptr[i]:Po.indptr[i + 1]])
                reused += 1
    assert reused > 100
    np.testing.assert_array_equal(new.G[:, r.old_to_new[r.old_to_new >= 0]],
                                  old.G[:, r.old_to_new >= 0])


def test_policy_iteration_certifies_a_refined_tree_model():
    s = case2(0.85)
    t = refined_case2_tree(s)
    assert t.n_boxes > 2 * 144 and t.leaf_depth.max() == 3
    model = discretize_partition(s, t, 5, 3, quiet=True)
    assert model.n_boxes == t.n_boxes
    np.testing.assert_array_equal(model.target, t.target_boxes([0.0, 0.0]))
    np.testing.assert_allclose(np.asarray(model.P[0].sum(axis=1)).ravel(), 1.0, rtol=1e-12)
    sol = lmc.solve(model, 1.05, solver="pi")
    assert sol.status == "optimal" and sol.certificate.ok, sol.summary()
    assert sol.certificate.bound.verified


@pytest.mark.skipif(len(ENGINES) < 2, reason="numba is not installed")
def test_the_engines_agree_on_a_refined_tree():
    s = case2()
    t = refined_case2_tree(s)
    a = discretize_partition(s, t, 5, 2, quiet=True, engine="numpy")
    b = discretize_partition(s, t, 5, 2, quiet=True, engine="compiled")
    np.testing.assert_array_equal(a.G, b.G)
    moved = sum(0.5 * abs(Pa - Pb).sum() for Pa, Pb in zip(a.P, b.P, strict=True))
    images = t.n_boxes * s.noise.n_values * s.n_controls  # mass of all images, per sample
    assert moved <= lmc.kernels.BOX_CHANGE_BOUND * images


def test_a_tree_pickles_and_a_foreign_partition_is_refused():
    import pickle

    t = random_tree(8, rounds=3)
    back = pickle.loads(pickle.dumps(t))
    assert back == t
    pts = np.random.default_rng(0).uniform(-3, 3, (500, 2))
    np.testing.assert_array_equal(back.index(pts), t.index(pts))
    s = case2()
    other = TreePartition.uniform(lmc.Domain([-1.0, -1.0], [1.0, 1.0], [True, False]), 4)
    with pytest.raises(InputError, match="another domain"):
        discretize_partition(s, other, 3, quiet=True)
    with pytest.raises(InputError, match="partition"):
        discretize_partition(s, "70x70", 3, quiet=True)


from lmcontrol.model.partition import model_partition, tree_from_json, tree_to_json  # noqa: E402
from lmcontrol.model.tree_build import refine_model  # noqa: E402


def test_points_of_are_the_rows_of_sample_points_in_any_order():
    t = random_tree(4, rounds=4)
    boxes = np.random.default_rng(1).permutation(t.n_boxes)[:40]
    boxes = np.r_[boxes, boxes[:3]]  # repeats too
    for method, S in (("random", 6), ("grid", 4)):
        full = t.sample_points(S, method, 9)
        np.testing.assert_array_equal(t.points_of(boxes, S, method, 9), full[boxes])
    with pytest.raises(InputError, match="boxes"):
        t.points_of([t.n_boxes], 3)


def test_a_models_tree_is_its_partition_and_survives_save_and_load(tmp_path):
    s = case2()
    t = refined_case2_tree(s)
    model = discretize_partition(s, t, 3, 1, quiet=True)
    assert model.grid is None and model.partition is t and model_partition(model) is t
    back = lmc.TransferModel.load(model.save(tmp_path / "tree.lmc"))
    assert model_partition(back) == t and back.digest == model.digest
    assert tree_from_json(tree_to_json(t)) == t
    grid = lmc.discretize(s, boxes=(6, 6), samples_per_box=2, quiet=True)
    assert model_partition(grid) is grid.grid
    assert model_partition(lmc.TransferModel.from_matrices([np.eye(2)], [[0.0, 1.0]], [0])) \
        is None
    with pytest.raises(InputError, match="expected"):
        tree_from_json({"lower": [0.0]})


@pytest.mark.parametrize("exit", ["saturate", "exit"])
def test_a_refined_model_equals_a_fresh_build_of_its_partition(exit):
    s = case2()
    t = refined_case2_tree(s)
    model = discretize_partition(s, t, 4, 2, exit=exit, quiet=True)
    rng = np.random.default_rng(5)
    for _ in range(2):
        r = t.refine(np.sort(rng.choice(t.n_boxes, 25, replace=False)), rng.integers(0, 2, 25))
        got = refine_model(model, s, r, quiet=True)
        fresh = discretize_partition(s, r.partition, 4, 2, exit=exit, quiet=True)
        assert_same_model(got.model, fresh)
        assert got.model.digest == fresh.digest
        assert got.reused > 0 and got.reused + got.rebuilt.size == r.partition.n_boxes
        born = np.flatnonzero(r.old_to_new[r.parent] < 0)  # halves of split boxes
        assert np.isin(born, got.rebuilt).all()
        t, model = r.partition, got.model
    with pytest.raises(InputError, match="another partition"):
        refine_model(lmc.discretize(s, boxes=(6, 6), samples_per_box=2, quiet=True), s, r)


def carried_sides(code):
    """The sides left in each of :meth:`TreePartition.locate`'s codes."""
    left = np.zeros(code.shape, dtype=int)
    for k in range(1, CODE_SIDES + 1):
        left[code >= 1 << k] = k
    return left


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("system, exit, sampling, sides", [
    (case2, "saturate", "random", CODE_SIDES), (case2, "exit", "random", CODE_SIDES),
    (case1, "saturate", "random", CODE_SIDES), (case2, "saturate", "grid", CODE_SIDES),
    (case2, "exit", "nested", CODE_SIDES), (case1, "saturate", "nested", CODE_SIDES),
    (case2, "exit", "random", 1), (case1, "saturate", "nested", 0)])
def test_a_rebuild_from_tracked_images_equals_a_fresh_build(monkeypatch, engine, system, exit,
                                                            sampling, sides):
    """With the images tracked (:func:`discretize_tracked`), :func:`refine_model` sends an
    image in a split box to the half its code names and maps again only those whose codes
    have no side left (Case 2's erased input once for every control, Case 1's every noise
    value under its own control; with one side recorded, or none, most of them): over three
    refinements the model is a fresh build of the new partition bit for bit, its tracked
    images those of a fresh tracked build and their codes the first sides of the fresh ones,
    and it is the model of the rebuild without them and of the rebuild without codes. On
    the numpy engine numba is switched off, so the sides are recorded and followed by the
    numpy code."""
    from lmcontrol.model import partition as partition_module
    from lmcontrol.model.tree_build import discretize_tracked

    monkeypatch.setattr(partition_module, "CODE_SIDES", sides)
    if engine == "numpy":
        monkeypatch.setattr(lmc.kernels, "NUMBA_AVAILABLE", False)
    s = system()
    t = refined_case2_tree(s)
    kw = {"exit": exit, "engine": engine, "quiet": True, "sampling": sampling}
    tracked = discretize_tracked(s, t, 4, 2, **kw)
    assert_same_model(tracked.model, discretize_partition(s, t, 4, 2, **kw))
    model, images, codes = tracked
    assert images.shape == (t.n_boxes, s.n_controls, s.noise.n_values, 4)
    assert codes.shape == (*images.shape, 2) and codes.dtype == np.uint8
    rng = np.random.default_rng(11)
    for _ in range(3):
        r = t.refine(np.sort(rng.choice(t.n_boxes, 25, replace=False)), rng.integers(0, 2, 25))
        got = refine_model(model, s, r, quiet=True, images=images, codes=codes)
        fresh = discretize_tracked(s, r.partition, 4, 2, **kw)
        assert_same_model(got.model, fresh.model)
        assert got.model.digest == fresh.model.digest
        np.testing.assert_array_equal(got.images, fresh.images)
        left = carried_sides(got.codes)
        on = got.images >= 0
        np.testing.assert_array_equal(
            (fresh.codes.astype(int) >> (sides - left))[on], got.codes[on])
        assert_same_model(got.model, refine_model(model, s, r, quiet=True).model)
        blind = refine_model(model, s, r, quiet=True, images=images)  # codes unknown
        assert_same_model(got.model, blind.model)
        np.testing.assert_array_equal(blind.images, got.images)
        assert 0 < got.reused and got.reused + got.rebuilt.size == r.partition.n_boxes
        t, model, images, codes = r.partition, got.model, got.images, got.codes
    with pytest.raises(InputError, match="another model's images"):
        refine_model(model, s, t.refine([0], 0), images=images[1:])
    with pytest.raises(InputError, match="another model's codes"):
        refine_model(model, s, t.refine([0], 0), images=images, codes=codes[..., :1])
    with pytest.raises(InputError, match="TreePartition"):
        discretize_tracked(s, lmc.BoxGrid.from_domain(s.domain, (4, 4)), 4, 2, **kw)


@pytest.mark.parametrize("sampling", ["random", "nested"])
def test_a_rebuild_says_which_half_has_an_image_that_is_not_finite(sampling):
    """The halves' own points are mapped for every control and noise value at once
    (``tree_build._mapped``); an image that is not finite is reported with its control,
    noise value and box, a half of a split box (the boxes kept are not mapped again)."""
    from lmcontrol.model.systems import ControlledSystem, QuadraticCost
    from lmcontrol.model.tree_build import discretize_tracked

    def system(step):
        return ControlledSystem.from_map(
            step, domain=lmc.Domain([-1.0, -1.0], [1.0, 1.0]), controls=[-1.0, 0.0, 1.0],
            noise=lmc.systems.uniform_noise(-0.1, 0.1, 2), cost=QuadraticCost(Q=[1.0, 1.0]),
            equilibrium=[0.0, 0.0], dt=0.1)

    def fine(x, u, xi):
        return np.column_stack([x[:, 0] + 0.1 * x[:, 1], x[:, 1] + 0.1 * (u[:, 0] + xi[:, 0])])

    def bad(x, u, xi):  # finite unless control 2 (u = 1) meets noise value 1 (xi > 0)
        y = fine(x, u, xi)
        y[(u[:, 0] > 0.5) & (xi[:, 0] > 0), 1] = np.nan
        return y

    t = TreePartition.uniform(lmc.Domain([-1.0, -1.0], [1.0, 1.0]), (4, 4))
    model, images, codes = discretize_tracked(system(fine), t, 3, 1, sampling=sampling,
                                              engine="numpy", quiet=True)
    r = t.refine([5, 9], [0, 1])
    halves = np.flatnonzero(r.old_to_new[r.parent] < 0)
    with np.errstate(invalid="ignore"), pytest.raises(InputError) as err:
        refine_model(model, system(bad), r, images=images, codes=codes, quiet=True)
    text = str(err.value)
    assert "image is not finite for control 2, noise value 1" in text, text
    assert int(text.split(", box ")[1].split(" ")[0]) in halves, text


@pytest.mark.parametrize("exit", ["saturate", "exit"])
def test_the_sides_of_a_point_are_where_later_bisections_put_it(exit):
    """:meth:`TreePartition.locate`'s codes name the half that holds each point when its box
    is bisected later: bisect every box holding a point, over and over (CODE_SIDES + 2
    rounds, along one dimension or cycling through them), and after each round the box of
    every point (:meth:`TreePartition.index` of the refined tree) is the half the next side
    of its code names, until the code has none left; points inside, beyond the bounds and on
    the split faces."""
    for seed, cycle in ((2, False), (5, True)):
        t = random_tree(seed, rounds=3)
        rng = np.random.default_rng(seed)
        dom = t.domain
        pts = dom.lower - 0.3 * dom.span + rng.random((3000, t.dim)) * 1.6 * dom.span
        box, code = t.locate(pts, exit=exit)
        pts = np.vstack([pts, t.centers(np.unique(box[box >= 0]))])  # a midpoint: a face
        box, code = t.locate(pts, exit=exit)
        if exit == "exit":
            assert (box == -1).sum() > 100 and np.all(code[box == -1] == 1)
        used = np.zeros(t.dim, dtype=int)
        for k in range(CODE_SIDES + 2):
            d = k % t.dim if cycle else 0
            leaves = np.unique(box[box >= 0])
            r = t.refine(leaves, d)
            now = r.partition.index(pts, exit=exit)
            side, rest = next_side(code[:, d])
            inside = box >= 0
            assert np.array_equal(now[~inside], box[~inside])
            # the two halves of a split box are consecutive leaves, the lower one first
            first_half = np.empty(r.partition.n_boxes, dtype=np.int64)
            born = np.flatnonzero(r.old_to_new[r.parent] < 0)
            first_half[born[0::2]] = born[0::2]
            first_half[born[1::2]] = born[0::2]
            got = now[inside] - first_half[now[inside]]
            known = side[inside] >= 0
            assert np.array_equal(got[known], side[inside][known])
            used[d] += 1
            if used[d] <= CODE_SIDES:
                assert known.all()
            else:
                assert not known.any()
            code[:, d] = rest
            t, box = r.partition, now
        # a fresh locate on the refined tree agrees with the codes carried down
        fresh_box, fresh = t.locate(pts, exit=exit)
        assert np.array_equal(fresh_box, box)
        left = carried_sides(code)
        on = box >= 0
        assert np.array_equal((fresh >> (CODE_SIDES - left))[on], code[on])


@pytest.mark.skipif(not lmc.kernels.NUMBA_AVAILABLE, reason="numba is not installed")
@pytest.mark.parametrize("exit", ["saturate", "exit"])
def test_the_compiled_descent_is_the_numpy_descent_bit_for_bit(monkeypatch, exit):
    """:func:`lmcontrol.kernels.tree_locate` (the base cells and the descent of
    :meth:`TreePartition.index` in one compiled pass, from 4,096 points on) and
    :func:`lmcontrol.kernels.tree_leaf` (the descent alone, from the base grid's cells)
    against the numpy descent they replace, on 2-d and 3-d trees with periodic seams: points
    inside, beyond every bound, on the split faces, on the wrap seam (just below the lower
    bound of a periodic coordinate), and not finite."""
    lmc.kernels._numba()  # the compiled path runs once numba is imported
    calls: list = []
    counted = functools.partial(recorded, calls=calls)
    for t in (random_tree(1), random_tree(9, rounds=6, base=(3, 4, 2),
                                         periodic=(False, True, False))):
        rng = np.random.default_rng(3)
        dom = t.domain
        pts = dom.lower - 0.6 * dom.span + rng.random((20_000, t.dim)) * 2.2 * dom.span
        lo, hi = t.bounds()
        faces = np.vstack([lo, hi, t.centers()])
        seam = t.centers()
        per = np.flatnonzero(dom.periodic)
        seam[:, per] = np.nextafter(dom.lower[per], -np.inf)
        bad = np.full((4, t.dim), 0.0)
        bad[0, 0], bad[1, -1], bad[2, 0], bad[3] = np.nan, np.inf, -np.inf, np.nan
        pts = np.vstack([pts, faces, seam, bad])
        monkeypatch.setattr(lmc.kernels, "tree_locate", counted("tree_locate"))
        got = t.index(pts, exit=exit)
        located, codes = t.locate(pts, exit=exit)
        monkeypatch.setattr(lmc.kernels, "tree_locate", lambda *args: None)
        monkeypatch.setattr(lmc.kernels, "tree_leaf", counted("tree_leaf"))
        leaf = t.index(pts, exit=exit)
        leaf_located, leaf_codes = t.locate(pts, exit=exit)
        monkeypatch.setattr(lmc.kernels, "tree_leaf", lambda *args: None)
        want = t.index(pts, exit=exit)
        want_located, want_codes = t.locate(pts, exit=exit)
        monkeypatch.undo()
        for a, b in ((got, want), (located, want), (want_located, want), (leaf, want),
                     (leaf_located, want), (codes, want_codes), (leaf_codes, want_codes)):
            np.testing.assert_array_equal(a, b)
        assert codes.dtype == np.uint8 and np.all(codes[got < 0] == 1)
        assert np.all(codes[got >= 0] >= 1 << CODE_SIDES)
        assert np.all(got[-4:] == -1)
        if exit == "saturate":
            assert np.all(got[:-4] >= 0)
        else:
            assert np.sum(got[:-4] == -1) > 1000  # the points beyond the non-periodic bounds
    assert calls == [("tree_locate", True)] * 2 + [("tree_leaf", True)] * 2 + (
        [("tree_locate", True)] * 2 + [("tree_leaf", True)] * 2)


def test_dropping_zeros_keeps_every_row_even_empty_ones_at_the_end():
    """``_drop_zeros`` (the builds' rows without their explicit zeros) against a row-by-row
    filter, on rows that are empty (first, inside and last: a box whose images all left the
    domain), all zeros, and mixed; a last empty row once made ``np.add.reduceat`` fail."""
    from lmcontrol.model.ulam_block import _drop_zeros

    rng = np.random.default_rng(5)
    for _ in range(50):
        lens = rng.integers(0, 4, 12)
        lens[[0, -1]] = rng.integers(0, 2, 2) * lens[[0, -1]]
        indptr = np.concatenate([[0], np.cumsum(lens)])
        indices = rng.integers(0, 9, indptr[-1])
        data = np.where(rng.random(indptr[-1]) < 0.4, 0.0, rng.random(indptr[-1]))
        got = _drop_zeros((indptr, indices, data))
        rows = [(indices[a:b][data[a:b] != 0], data[a:b][data[a:b] != 0])
                for a, b in zip(indptr[:-1], indptr[1:], strict=True)]
        np.testing.assert_array_equal(got[0], np.concatenate([[0], np.cumsum(
            [r[0].size for r in rows])]))
        np.testing.assert_array_equal(got[1], np.concatenate([r[0] for r in rows]))
        np.testing.assert_array_equal(got[2], np.concatenate([r[1] for r in rows]))
    empty_last = (np.array([0, 2, 2]), np.array([1, 3]), np.array([0.0, 0.5]))
    np.testing.assert_array_equal(_drop_zeros(empty_last)[0], [0, 1, 1])


@pytest.mark.parametrize("engine", ["compiled", "numpy"])
def test_a_rebuilds_merged_matrix_is_its_rows_put_together_row_by_row(monkeypatch, engine):
    """``tree_build._merge`` (compiled, :func:`lmcontrol.kernels.merge_rows`, and in numpy)
    against the matrix written row by row: the reused old rows at their new places with
    their columns renumbered, the new rows (given in any order of boxes, in one block or
    several, with explicit zeros, empty ones first and last) at theirs without their zeros,
    the same dtypes and a frozen canonical result."""
    from lmcontrol.model.transfer import FrozenCSR
    from lmcontrol.model.tree_build import _merge

    if engine == "numpy":
        monkeypatch.setattr(lmc.kernels, "NUMBA_AVAILABLE", False)
    elif not lmc.kernels.NUMBA_AVAILABLE:
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(11)
    for trial in range(40):
        n_old = int(rng.integers(3, 12))
        split = rng.random(n_old) < 0.3
        split[rng.integers(n_old)] = True
        N = n_old + int(split.sum())  # each split box leaves two halves
        o2n = np.full(n_old, -1, dtype=np.int64)
        keep_cols = np.sort(rng.choice(N, n_old - int(split.sum()), replace=False))
        o2n[~split] = keep_cols  # increasing: the order of the unsplit boxes is kept
        dense_old = np.where(rng.random((n_old, n_old)) < 0.4, rng.random((n_old, n_old)), 0)
        dense_old[:, split] = 0.0  # the reused rows have no entry in a split box
        A = FrozenCSR.freeze(sp.csr_matrix(dense_old))
        unsplit = np.flatnonzero(~split)
        reuse = unsplit[rng.random(unsplit.size) < 0.6]
        fresh = rng.permutation(np.setdiff1d(np.arange(N), o2n[reuse]))
        lens = rng.integers(0, 4, fresh.size)
        lens[[0, -1]] = rng.integers(0, 2, 2) * lens[[0, -1]]
        cols = [np.sort(rng.choice(N, int(k), replace=False)) for k in lens]
        vals = [np.where(rng.random(c.size) < 0.3, 0.0, rng.random(c.size)) for c in cols]
        cut = int(rng.integers(0, fresh.size + 1)) if trial % 2 else fresh.size
        parts = []
        for lo, hi in ((0, cut), (cut, fresh.size)):
            if hi > lo or not parts:
                ptr = np.concatenate([[0], np.cumsum(lens[lo:hi])]).astype(np.int64)
                parts.append((ptr, np.concatenate([np.zeros(0, np.int64), *cols[lo:hi]]),
                              np.concatenate([np.zeros(0), *vals[lo:hi]])))
        want = np.zeros((N, N))
        for r in reuse:
            row = dense_old[r]
            want[o2n[r], o2n[np.flatnonzero(row)]] = row[row != 0]
        for k, f in enumerate(fresh):
            want[f, cols[k]] = vals[k]
        got = _merge(A, o2n, reuse, fresh, parts, N)
        assert isinstance(got, FrozenCSR) and got.shape == (N, N)
        assert got.indices.dtype == got.indptr.dtype == np.int32
        assert not np.any(got.data == 0) and got.has_sorted_indices
        np.testing.assert_array_equal(got.toarray(), want)
        np.testing.assert_array_equal(np.diff(got.indptr), np.count_nonzero(want, axis=1))


@pytest.mark.parametrize("exit", ["saturate", "exit"])
def test_a_noise_value_of_probability_zero_stores_no_zeros_in_a_tree_build(exit):
    """A noise value of probability 0 gives its images entries of 0: the uniform build drops
    them, and so must the tree build, its tracked rebuild and the rebuild without images
    (the same matrices bit for bit, no explicit zero stored)."""
    import dataclasses

    from lmcontrol.model.systems.base import NoiseModel
    from lmcontrol.model.tree_build import discretize_tracked

    s = case1()
    s = dataclasses.replace(s, noise=NoiseModel(s.noise.values, [0.5, 0.5, 0.0], None, "two"))
    ref = lmc.discretize(s, boxes=(12, 12), samples_per_box=4, seed=2, quiet=True, exit=exit)
    t = TreePartition.uniform(s.domain, (12, 12))
    tracked = discretize_tracked(s, t, 4, 2, quiet=True, exit=exit)
    assert_same_model(tracked.model, ref)
    r = t.refine(np.arange(0, t.n_boxes, 5), 1)
    fresh = discretize_partition(s, r.partition, 4, 2, quiet=True, exit=exit)
    for got in (refine_model(tracked.model, s, r, quiet=True, images=tracked.images,
                             codes=tracked.codes).model,
                refine_model(tracked.model, s, r, quiet=True).model, fresh):
        assert_same_model(got, fresh)
        assert all(A.nnz and (A.data > 0).all() for A in got.P)


@pytest.mark.parametrize("chunk, calls", [(1, 17), (9_000, 6), (60_000, 1)])
def test_a_tracked_rebuild_is_the_same_however_its_controls_are_batched(monkeypatch, chunk,
                                                                       calls):
    """The rows of the 17 controls of a tracked rebuild (about 240 boxes each, 12 images a
    box) are assembled in calls of at most ``CHUNK_SAMPLES`` images, or one control a call:
    each control alone, three together, all at once; the model is a fresh build's bit for bit
    whatever the batches."""
    from lmcontrol.model import tree_build
    from lmcontrol.model.tree_build import discretize_tracked

    s = case1()
    t = refined_case2_tree(s)
    tracked = discretize_tracked(s, t, 4, 2, quiet=True)
    r = t.refine(np.arange(0, t.n_boxes, 7), 0)
    seen = []
    assemble = tree_build._assemble
    monkeypatch.setattr(tree_build, "_assemble", lambda idx, *a: seen.append(idx.shape[0])
                        or assemble(idx, *a))
    monkeypatch.setattr(tree_build, "CHUNK_SAMPLES", chunk)
    got = refine_model(tracked.model, s, r, quiet=True, images=tracked.images,
                       codes=tracked.codes)
    monkeypatch.undo()
    assert len(seen) == calls
    assert_same_model(got.model, discretize_partition(s, r.partition, 4, 2, quiet=True))


@pytest.mark.parametrize("system, exit, sampling", [
    (case2, "saturate", "random"), (case2, "exit", "nested"), (case1, "exit", "grid")])
def test_a_tracked_build_is_the_block_by_block_build_bit_for_bit(monkeypatch, system, exit,
                                                                 sampling):
    """:func:`discretize_tracked` on the compiled engine maps each chunk of boxes under every
    (control, noise value) at once and assembles the controls together; the block-by-block
    build (:func:`partition_block`, one flow and one location per control) gives the same
    model, images and codes bit for bit (Case 2's erased input, Case 1's noise; a refined
    tree)."""
    from lmcontrol.model import tree_build

    s = system()
    t = refined_case2_tree(s)
    kw = {"exit": exit, "sampling": sampling, "quiet": True, "engine": "compiled"}
    new = tree_build.discretize_tracked(s, t, 4, 2, **kw)

    monkeypatch.setattr(tree_build, "_tracked_rows",
                        lambda plan: tree_build._run(plan, None, None, True))
    old = tree_build.discretize_tracked(s, t, 4, 2, **kw)
    assert_same_model(new.model, old.model)
    assert new.model.digest == old.model.digest
    np.testing.assert_array_equal(new.images, old.images)
    np.testing.assert_array_equal(new.codes, old.codes)
