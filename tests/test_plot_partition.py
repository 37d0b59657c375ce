"""Box fields of a tree of boxes (issue 23, item 1): drawn as their rectangles, coloured box for
box as a grid's drawing colours them, and, in more than two dimensions, sliced through a point
(the boxes that contain its other coordinates, checked by brute force over the leaf bounds)."""

from __future__ import annotations

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol import plotting
from lmcontrol.errors import InputError
from lmcontrol.model.partition import TreePartition
from lmcontrol.model.tree_build import discretize_partition

pytest.importorskip("matplotlib")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import PolyCollection, QuadMesh  # noqa: E402


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def case2():
    return lmc.systems.cart_pendulum(noise="erasure", p=0.5, substeps=2)


def random_tree(domain, base, rounds, seed):
    rng = np.random.default_rng(seed)
    t = TreePartition.uniform(domain, base)
    for _ in range(rounds):
        pick = np.sort(rng.choice(t.n_boxes, max(1, t.n_boxes // 4), replace=False))
        t = t.refine(pick, rng.integers(0, t.dim, pick.size)).partition
    return t


def rectangles(coll):
    """``(n, 2)`` lower and upper corners of every polygon of a PolyCollection."""
    v = [p.vertices for p in coll.get_paths()]
    return np.array([a.min(axis=0) for a in v]), np.array([a.max(axis=0) for a in v])


def box_colours(coll, partition, dims=(0, 1), at=None):
    """``{box: rgba}`` of the polygons drawn, each box found by the partition's own index at
    its polygon's centre (with ``at``'s other coordinates)."""
    lo, hi = rectangles(coll)
    pts = np.tile(np.zeros(partition.dim) if at is None else np.asarray(at, float),
                  (lo.shape[0], 1))
    pts[:, list(dims)] = 0.5 * (lo + hi)
    boxes = partition.index(pts)
    rgba = coll.to_rgba(coll.get_array())
    return dict(zip(boxes.tolist(), map(tuple, rgba), strict=True))


def mesh_colours(mesh, grid):
    """``{box: rgba}`` of the cells of a grid's pcolormesh (rows: second dimension)."""
    arr = np.ma.asarray(mesh.get_array()).reshape(grid.shape[1], grid.shape[0])
    out = {}
    for b in range(grid.n_boxes):
        i, j = np.unravel_index(b, grid.shape)
        if not np.ma.is_masked(arr[j, i]):
            out[b] = tuple(mesh.to_rgba(np.asarray([arr[j, i]]))[0])
    return out


@pytest.fixture(scope="module")
def uniform_pair():
    s = case2()
    grid_model = lmc.discretize(s, boxes=(8, 7), samples_per_box=3, seed=2, quiet=True)
    tree_model = discretize_partition(s, TreePartition.uniform(s.domain, (8, 7)), 3, 2,
                                      quiet=True)
    sol = lmc.solve(grid_model, 0.9, "pi")
    assert sol.ok
    return grid_model, tree_model, sol


@pytest.mark.parametrize("draw", ["value", "value_log", "control", "measure", "density"])
def test_a_uniform_tree_is_coloured_box_for_box_as_its_grid(uniform_pair, draw):
    grid_model, tree_model, sol = uniform_pair
    tree_sol = lmc.solve(tree_model, 0.9, "pi")
    np.testing.assert_array_equal(tree_sol.policy, sol.policy)

    def plot(model, s):
        if draw.startswith("value"):
            return plotting.plot_value_function(model, s, log=draw == "value_log")
        if draw == "control":
            return plotting.plot_control_map(model, s)
        return plotting.plot_lyapunov_measure(model, s, density=draw == "density")

    g_ax, t_ax = plot(grid_model, sol), plot(tree_model, tree_sol)
    mesh = g_ax.collections[0]
    coll = t_ax.collections[0]
    assert isinstance(mesh, QuadMesh) and isinstance(coll, PolyCollection)
    assert (coll.norm.vmin, coll.norm.vmax) == (mesh.norm.vmin, mesh.norm.vmax)
    assert type(coll.norm) is type(mesh.norm) and coll.get_cmap().name == mesh.get_cmap().name
    want, got = mesh_colours(mesh, grid_model.grid), box_colours(coll, tree_model.partition)
    assert sorted(got) == sorted(want) and len(got) == len(coll.get_paths())
    assert len(want) > 0.8 * grid_model.n_boxes
    for b in want:
        assert got[b] == want[b], b
    assert t_ax.get_xlabel() == g_ax.get_xlabel() and t_ax.get_ylabel() == g_ax.get_ylabel()
    assert t_ax.get_xlim() == g_ax.get_xlim() and t_ax.get_ylim() == g_ax.get_ylim()
    legend = t_ax.get_legend()
    assert legend is not None and [t.get_text() for t in legend.get_texts()] == ["target set"]
    # the target outline: the target boxes' rectangles
    lo, hi = rectangles(t_ax.collections[1])
    tl, th = tree_model.partition.bounds()
    order = np.lexsort(lo.T[::-1])
    np.testing.assert_array_equal(lo[order], tl[tree_model.target])
    np.testing.assert_array_equal(hi[order], th[tree_model.target])


def test_plot_partition_draws_every_leaf_with_its_bounds():
    s = case2()
    t = random_tree(s.domain, (5, 4), rounds=4, seed=1)
    assert not t.is_uniform
    for ax in (plotting.plot_partition(t),
               plotting.plot_partition(discretize_partition(s, t, 2, 0, quiet=True))):
        (coll,) = ax.collections
        lo, hi = rectangles(coll)
        assert lo.shape == (t.n_boxes, 2)
        want_lo, want_hi = t.bounds()
        np.testing.assert_array_equal(lo, want_lo)  # drawn in box order
        np.testing.assert_array_equal(hi, want_hi)
        assert ax.get_xlim() == (s.domain.lower[0], s.domain.upper[0])
        assert ax.get_xlabel() == s.domain.label(0)
    # the rectangles tile the domain
    assert np.sum(np.prod(hi - lo, axis=1)) == pytest.approx(np.prod(t.upper - t.lower),
                                                            rel=1e-12)


def test_a_refined_models_field_is_drawn_on_its_leaves():
    s = case2()
    t = random_tree(s.domain, (6, 6), rounds=3, seed=4)
    model = discretize_partition(s, t, 3, 1, quiet=True)
    V = np.arange(model.n_boxes, dtype=float) + 1.0
    ax = plotting.plot_value_function(model, V)
    coll = ax.collections[0]
    got = box_colours(coll, t)
    keep = np.setdiff1d(np.arange(t.n_boxes), model.target)
    assert sorted(got) == keep.tolist()
    colours = coll.to_rgba(V[keep])
    for k, b in enumerate(keep):
        assert got[int(b)] == tuple(colours[k])
    assert (coll.norm.vmin, coll.norm.vmax) == (V[keep].min(), V[keep].max())


def brute_slice(t, dims, at):
    """The boxes whose bounds contain ``at``'s coordinates off ``dims``, box by box."""
    lo, hi = t.bounds()
    a = t.wrap(np.asarray(at, dtype=float)[None, :])[0]
    out = []
    for b in range(t.n_boxes):
        ok = True
        for k in range(t.dim):
            if k in dims:
                continue
            # the upper bound belongs to the boundary boxes (whose upper face may round off it)
            top = not t.periodic[k] and a[k] >= t.upper[k] and hi[b, k] == hi[:, k].max()
            ok &= bool(lo[b, k] <= a[k] < hi[b, k] or top)
        if ok:
            out.append(b)
    return np.array(out, dtype=np.int64)


def test_a_slice_of_a_3d_tree_is_the_boxes_containing_the_point():
    dom = lmc.Domain([-1.0, 0.0, -2.0], [1.0, 2 * np.pi, 3.0], [False, True, False],
                     names=("a", "b", "c"), units=("m", "rad", ""))
    t = random_tree(dom, (3, 4, 2), rounds=5, seed=7)
    lo, hi = t.bounds()
    rng = np.random.default_rng(0)
    split_face = lo[np.argmax(t.leaf_depth)]  # a point on faces the bisections made
    points = [rng.uniform(dom.lower, dom.upper) for _ in range(6)]
    points += [split_face, dom.upper.copy(), dom.lower.copy()]
    for at in points:
        for dims in ((0, 1), (2, 0), (1, 2)):
            cut = plotting.slice_boxes(t, dims, at)
            want = brute_slice(t, dims, at)
            np.testing.assert_array_equal(cut.boxes, want)
            ax = plotting.plot_partition(t, dims=dims, at=at)
            rlo, rhi = rectangles(ax.collections[0])
            np.testing.assert_array_equal(rlo, lo[want][:, list(dims)])
            np.testing.assert_array_equal(rhi, hi[want][:, list(dims)])
            area = np.prod(dom.upper[list(dims)] - dom.lower[list(dims)])
            assert np.sum(np.prod(rhi - rlo, axis=1)) == pytest.approx(area, rel=1e-12)
            other = next(k for k in range(3) if k not in dims)
            assert f"slice at {dom.names[other]} = " in ax.get_title()
            plt.close(ax.figure)
    with pytest.raises(InputError, match="at"):
        plotting.slice_boxes(t, (0, 1), [0.0, 0.0, 99.0])
    with pytest.raises(InputError, match="at"):
        plotting.slice_boxes(t, (0, 1), [0.0, 0.0])


def test_a_4d_tree_models_maps_are_slices_through_the_equilibrium():
    s = lmc.systems.cart_pole_4d()
    t = random_tree(s.domain, (3, 3, 2, 2), rounds=2, seed=3)
    model = discretize_partition(s, t, 2, 0, quiet=True)
    policy = np.zeros(model.n_boxes, dtype=np.int64)
    ax = plotting.plot_control_map(model, policy, dims=(2, 3))
    want = brute_slice(t, (2, 3), s.equilibrium)
    drawn = np.setdiff1d(want, model.target)
    assert len(ax.collections[0].get_paths()) == drawn.size
    assert set(box_colours(ax.collections[0], t, (2, 3), s.equilibrium)) == set(drawn.tolist())
    assert "slice at" in ax.get_title()
    at = np.asarray(s.equilibrium, dtype=float) + np.r_[0.3, 0.1, 0.0, 0.0]
    ax = plotting.plot_value_function(model, np.ones(model.n_boxes), dims=(2, 3), at=at)
    assert len(ax.collections[0].get_paths()) == np.setdiff1d(
        brute_slice(t, (2, 3), at), model.target).size


def test_a_grid_model_with_at_is_drawn_as_rectangles_too(uniform_pair):
    grid_model, _, sol = uniform_pair
    g = grid_model.grid
    ax = plotting.plot_value_function(grid_model, sol, at=[0.0, 0.0])
    coll = ax.collections[0]
    assert isinstance(coll, PolyCollection)
    assert box_colours(coll, g) == mesh_colours(
        plotting.plot_value_function(grid_model, sol).collections[0], g)


def test_the_attraction_map_of_a_tree_is_drawn_box_by_box():
    """Each box coloured by the share of its own initial states not attracted, counted here
    from the per-state flags (state k starts in box k // S); fully attracted boxes blank and
    keyed; pooled blocks refused on a tree."""
    s = lmc.systems.cart_pendulum(noise="damping", sigma=0.1, substeps=2)
    t = random_tree(s.domain, (8, 8), rounds=3, seed=4)
    model = discretize_partition(s, t, 3, 1, quiet=True)
    sol = lmc.solve(model, 1.02)
    assert sol.ok
    S = 3
    sim = lmc.simulate(s, model, sol, samples_per_box=S, steps=40, seed=2)
    pct = 100.0 * (1.0 - sim.attracted.reshape(model.n_boxes, S).mean(axis=1))
    ax = plotting.plot_attraction_map(sim, model)
    coll = ax.collections[0]
    got = box_colours(coll, t)
    failing = np.flatnonzero(pct > 0)
    assert failing.size and sorted(got) == failing.tolist()
    colours = coll.to_rgba(pct[failing])
    for k, b in enumerate(failing):
        assert got[int(b)] == tuple(colours[k])
    assert (coll.norm.vmin, coll.norm.vmax) == (0.0, 100.0) and coll.norm.gamma == 0.5
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "all attracted" in labels and "target set" in labels
    with pytest.raises(InputError, match="block"):
        plotting.plot_attraction_map(sim, model, block=2)
