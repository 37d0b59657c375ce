"""Partitions of the state space: the interface the build, the solvers and the plots read, and a
tree of boxes that refines where the control problem needs it (issue 23).

:class:`Partition` is what downstream code may ask of the boxes D_1, ..., D_N of a model:
their number, where a point lies (:meth:`~Partition.index`), their centres, volumes and bounds,
the boxes meeting a set (the target), and seeded sample points per box (the Ulam build and the
simulation's initial states). :class:`~lmcontrol.model.grid.BoxGrid` is its uniform case.

:class:`TreePartition` is a forest of binary trees over a base :class:`BoxGrid`: every base
cell is the root of a tree, and any leaf may be bisected at its midpoint along any dimension
(:meth:`TreePartition.refine`). The leaves are the boxes, numbered by base cell (C order, as in
the grid) and, within a cell, depth first with the lower half before the upper one. A tree no
leaf of which was split *is* its base grid, bit for bit: the cell of a point is found by
:meth:`BoxGrid.index` (the same arithmetic, compiled where it pays), then the point descends
the cell's tree by comparing one coordinate with one split value per level; centres, volumes,
bounds, target boxes and sample points of unsplit cells are the grid's own.

Sample points (:meth:`TreePartition.sample_points`): a leaf that is a whole base cell gets the
grid's points (:meth:`BoxGrid.sample_points`, one seeded stream in cell order); a leaf below
that gets points from a counter-based stream keyed by ``(seed, cell, depth, path)``
(splitmix64), or (``"nested"``) keeps the points of its parent that lie in it and draws only
the rest from that stream, so a leaf's points depend on the leaf and its ancestors alone,
never on the numbering of the others: refining some leaves leaves every other leaf's points,
and so its Ulam row, unchanged (and with ``"nested"`` the two halves of a split box share its
images, :func:`lmcontrol.model.tree_build.refine_model`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from ..errors import InputError
from ..io.container import array_text, text_array
from ..validation import check_int, check_seed
from .grid import BoxGrid, Domain, check_exit, neighbourhood

__all__ = ["Partition", "TreePartition", "Refinement", "TREE_FORMAT", "TREE_PREFIX",
           "MAX_DEPTH", "CODE_SIDES", "TREE_SAMPLINGS", "next_side", "model_partition",
           "tree_to_json", "tree_from_json"]

#: Version of the tree's entries in a file (their keys start ``tree1_``); a later layout gets
#: new keys, so a reader never mistakes one for the other.
TREE_FORMAT = 1
#: The prefix of the tree's entries in a file (:meth:`TreePartition.to_arrays`).
TREE_PREFIX = f"tree{TREE_FORMAT}_"
_P = TREE_PREFIX
#: Most bisections below a base cell (a leaf's path is kept in the bits of one uint64).
MAX_DEPTH = 62
#: The sample point rules of a tree (:meth:`TreePartition.sample_points`).
TREE_SAMPLINGS = ("random", "grid", "nested")
#: The bisections ahead :meth:`TreePartition.locate` records per dimension (one uint8 each).
CODE_SIDES = 7


@runtime_checkable
class Partition(Protocol):
    """The boxes D_1, ..., D_N of a model, as the build, the solvers, the simulation and the
    plots use them. Boxes are numbered ``0..N-1``; every method is vectorized over points or
    boxes. :class:`~lmcontrol.model.grid.BoxGrid` and :class:`TreePartition` implement it."""

    @property
    def dim(self) -> int:
        """Dimension q of the state space."""
        ...

    @property
    def n_boxes(self) -> int:
        """Number of boxes N."""
        ...

    @property
    def domain(self) -> Domain:
        """The domain the boxes cover (bounds, periodic dimensions, names and units)."""
        ...

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds of the domain, ``(q,)``."""
        ...

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds of the domain, ``(q,)``."""
        ...

    @property
    def periodic(self) -> np.ndarray:
        """Which dimensions wrap, ``(q,)`` booleans."""
        ...

    @property
    def names(self) -> tuple[str, ...]:
        """Coordinate names (plots and reports)."""
        ...

    @property
    def units(self) -> tuple[str, ...]:
        """Coordinate units."""
        ...

    def index(self, points: np.ndarray, exit: str = "saturate") -> np.ndarray:
        """Box of each of ``(n, q)`` points, ``(n,)`` int64: periodic coordinates wrap, a point
        beyond a non-periodic bound gets the boundary box (``"saturate"``) or -1 (``"exit"``),
        a non-finite point -1."""
        ...

    def centers(self, boxes: np.ndarray | Sequence[int] | None = None) -> np.ndarray:
        """Centres of the boxes (all by default), ``(n, q)``."""
        ...

    def volumes(self) -> np.ndarray:
        """Lebesgue measure m(D_i) of every box, ``(N,)``."""
        ...

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners of every box, two ``(N, q)`` arrays."""
        ...

    def box_bounds(self, box: int) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corner of one box."""
        ...

    def boxes_meeting(self, lower: np.ndarray | Sequence[float],
                      upper: np.ndarray | Sequence[float]) -> np.ndarray:
        """Sorted boxes whose closure meets the closed box ``[lower, upper]`` (wrapping)."""
        ...

    def target_boxes(self, equilibrium: np.ndarray | Sequence[float],
                     radius: float | Sequence[float] | np.ndarray | None = None) -> np.ndarray:
        """The target D_N: boxes meeting ``equilibrium +- radius`` (None: containing it)."""
        ...

    def sample_points(self, samples_per_box: int | Sequence[int], method: str = "random",
                      seed: int | None = 0, *, boxes: tuple[int, int] | None = None
                      ) -> np.ndarray:
        """``(N, S, q)`` seeded sample points per box, box-major (``boxes=(lo, hi)``: rows
        lo..hi-1 of it, bit for bit, without drawing the others)."""
        ...

    def wrap(self, points: np.ndarray) -> np.ndarray:
        """Periodic coordinates mapped back into ``[lower, upper)`` (a copy)."""
        ...

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether each point lies in the domain."""
        ...

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The partition as named flat arrays (the entries of lmcontrol's files)."""
        ...


class Refinement(NamedTuple):
    """What :meth:`TreePartition.refine` returns.

    Attributes
    ----------
    partition
        The refined partition.
    old_to_new
        ``(N_old,)``: the new index of every old leaf that was not split, -1 for a split one.
        A row of an old model whose leaf and every column leaf map to ``>= 0`` is a row of the
        new model with its indices renumbered.
    parent
        ``(N_new,)``: the old leaf holding every new leaf (itself where it was not split).
    """

    partition: TreePartition
    old_to_new: np.ndarray
    parent: np.ndarray


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    if a.flags.writeable:
        a = a.copy()
        a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False, init=False)
class TreePartition:
    """A binary tree of boxes over every cell of a base grid; the leaves are the boxes.

    Node arrays (one entry per node; nodes ``0..base.n_boxes-1`` are the base cells, the roots)
    are read-only: ``cell`` (the base cell below which the node lies), ``depth`` (bisections
    below the cell), ``key`` (the path from the cell: bit ``63 - k`` is set where the k-th
    bisection took the upper half, so leaves sort by ``(cell, key)`` in depth-first order),
    ``split_dim`` (-1 for a leaf), ``split_value`` (the midpoint; a point goes to the upper
    child where its coordinate is ``>=`` it), ``child`` (the lower child; the upper one is
    ``child + 1``), ``node_lower`` and ``node_upper`` ``(n_nodes, q)``. ``leaf_node[i]`` is
    the node of box i.

    Parameters
    ----------
    base
        The base grid: the partition before any bisection (equal to it, bit for bit).
    """

    base: BoxGrid
    cell: np.ndarray
    depth: np.ndarray
    key: np.ndarray
    split_dim: np.ndarray
    split_value: np.ndarray
    child: np.ndarray
    node_lower: np.ndarray
    node_upper: np.ndarray
    leaf_node: np.ndarray

    def __init__(self, base: BoxGrid) -> None:
        if not isinstance(base, BoxGrid):
            raise InputError("base", type(base).__name__, "Pass the BoxGrid of the base cells "
                             "(TreePartition.uniform builds one from a domain and a shape).")
        n = base.n_boxes
        if n >= 2**62:
            raise InputError("base", base.shape, "Give a base grid of fewer than 2**62 cells.")
        lo, hi = base.bounds()
        self._set(base, {"cell": np.arange(n, dtype=np.int64),
                         "depth": np.zeros(n, dtype=np.int64),
                         "key": np.zeros(n, dtype=np.uint64),
                         "split_dim": np.full(n, -1, dtype=np.int64),
                         "split_value": np.full(n, np.nan),
                         "child": np.full(n, -1, dtype=np.int64),
                         "node_lower": lo, "node_upper": hi})

    def _set(self, base: BoxGrid, nodes: dict[str, np.ndarray]) -> None:
        """Store the base and the node arrays (read-only) and number the leaves."""
        object.__setattr__(self, "base", base)
        for name, arr in nodes.items():
            object.__setattr__(self, name, _ro(arr))
        leaves = np.flatnonzero(self.split_dim < 0)
        order = np.lexsort((self.key[leaves], self.cell[leaves]))
        object.__setattr__(self, "leaf_node", _ro(leaves[order].astype(np.int64)))

    @classmethod
    def _from_nodes(cls, base: BoxGrid, nodes: dict[str, np.ndarray]) -> TreePartition:
        tree = cls.__new__(cls)
        tree._set(base, nodes)
        return tree

    def _nodes(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in _NODE_ARRAYS}

    # ------------------------------------------------------------------ construction
    @classmethod
    def uniform(cls, domain: Domain | BoxGrid, shape: int | Sequence[int]) -> TreePartition:
        """The unrefined tree over ``shape`` base cells of ``domain`` (a grid's domain is
        taken from the grid); it equals ``BoxGrid.from_domain(domain, shape)`` bit for bit."""
        dom = domain.domain if isinstance(domain, BoxGrid) else domain
        if not isinstance(dom, Domain):
            raise InputError("domain", type(domain).__name__, "Pass a Domain or a BoxGrid.")
        counts = (shape,) * dom.dim if isinstance(shape, int | np.integer) else tuple(shape)
        return cls(BoxGrid.from_domain(dom, counts))

    def refine(self, leaves: np.ndarray | Sequence[int] | int,
               dims: np.ndarray | Sequence[int] | int) -> Refinement:
        """Bisect leaves at their midpoints: leaf ``leaves[k]`` along dimension ``dims[k]``.

        Parameters
        ----------
        leaves
            Distinct box indices of this partition.
        dims
            One dimension per leaf, or one for all.

        Returns
        -------
        Refinement
            The new partition, the new index of every unsplit old leaf (-1 for a split one) and
            the old leaf holding every new leaf.
        """
        idx, d = self._check_refine(leaves, dims)
        nodes = {k: v.copy() for k, v in self._nodes().items()}
        parent_nodes = self.leaf_node[idx]
        lo, hi = self.node_lower[parent_nodes], self.node_upper[parent_nodes]
        rows = np.arange(idx.size)
        a, b = lo[rows, d], hi[rows, d]
        mid = a + 0.5 * (b - a)
        if np.any(~((a < mid) & (mid < b))):
            k = int(np.argmin((a < mid) & (mid < b)))
            raise InputError("leaves", int(idx[k]), f"Leaf {int(idx[k])} is too thin to bisect "
                             f"along dimension {int(d[k])} in floating point.",
                             problem="box too small")
        first = self.cell.size
        nodes["split_dim"][parent_nodes] = d
        nodes["split_value"][parent_nodes] = mid
        nodes["child"][parent_nodes] = first + 2 * rows
        nodes.update(_children(nodes, parent_nodes, d, mid))
        new = TreePartition._from_nodes(self.base, nodes)
        return Refinement(new, *_leaf_maps(self, new, first))

    def _check_refine(self, leaves: object, dims: object) -> tuple[np.ndarray, np.ndarray]:
        """The leaves (distinct, in range, not at :data:`MAX_DEPTH`) and their dimensions."""
        N, q = self.n_boxes, self.dim
        idx = _int_array("leaves", leaves).ravel()
        if idx.size and (idx.min() < 0 or idx.max() >= N):
            raise InputError("leaves", idx, f"Give box indices in 0..{N - 1}.")
        if np.unique(idx).size != idx.size:
            raise InputError("leaves", idx, "Give each leaf once (refine again to split a new "
                             "leaf further).", problem="repeated leaf")
        d = _int_array("dims", dims).ravel()
        if d.size == 1:
            d = np.broadcast_to(d, idx.shape)
        if d.shape != idx.shape or (d.size and (d.min() < 0 or d.max() >= q)):
            raise InputError("dims", dims, f"Give one dimension in 0..{q - 1} per leaf, or one "
                             "for all.")
        deep = self.depth[self.leaf_node[idx]] >= MAX_DEPTH
        if deep.any():
            raise InputError("leaves", int(idx[np.argmax(deep)]), f"A leaf may lie at most "
                             f"{MAX_DEPTH} bisections below its base cell.",
                             problem="too deep")
        return idx.astype(np.int64), d.astype(np.int64)

    # ------------------------------------------------------------------ the Partition interface
    @property
    def domain(self) -> Domain:
        """The domain (that of the base grid)."""
        return self.base.domain

    @property
    def dim(self) -> int:
        """Dimension q of the state space."""
        return self.base.dim

    @property
    def n_boxes(self) -> int:
        """Number of boxes N: the leaves."""
        return int(self.leaf_node.size)

    def __len__(self) -> int:
        return self.n_boxes

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds of the domain."""
        return self.base.lower

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds of the domain."""
        return self.base.upper

    @property
    def periodic(self) -> np.ndarray:
        """Which dimensions wrap."""
        return self.base.periodic

    @property
    def names(self) -> tuple[str, ...]:
        """Coordinate names."""
        return self.base.names

    @property
    def units(self) -> tuple[str, ...]:
        """Coordinate units."""
        return self.base.units

    @property
    def leaf_cell(self) -> np.ndarray:
        """``(N,)`` base cell of every box."""
        return self.cell[self.leaf_node]

    @property
    def leaf_depth(self) -> np.ndarray:
        """``(N,)`` bisections of every box below its base cell (0: the whole cell)."""
        return self.depth[self.leaf_node]

    @property
    def is_uniform(self) -> bool:
        """Whether no cell was split (the partition is its base grid)."""
        return self.n_boxes == self.base.n_boxes

    def wrap(self, points: np.ndarray) -> np.ndarray:
        """See :meth:`Domain.wrap`."""
        return self.domain.wrap(points)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """See :meth:`Domain.contains`."""
        return self.domain.contains(points)

    def index(self, points: np.ndarray, exit: str = "saturate") -> np.ndarray:
        """Box of each point (vectorized): the base cell by :meth:`BoxGrid.index`, then one
        comparison per level of the cell's tree.

        Parameters
        ----------
        points
            ``(n, q)`` array.
        exit
            ``"saturate"``: a point beyond a non-periodic bound gets the boundary box;
            ``"exit"``: -1. Periodic coordinates wrap; a non-finite point gets -1.

        Returns
        -------
        numpy.ndarray
            ``(n,)`` int64 box indices.
        """
        return self._locate(points, exit, False)[0]

    def locate(self, points: np.ndarray, exit: str = "saturate"
               ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`index`, and where each point goes in the next bisections of its box: per
        dimension, the sides (``>=`` the midpoint: 1) it takes in the next :data:`CODE_SIDES`
        bisections of its box along that dimension, each half bisected again, with the
        arithmetic of :meth:`refine` and of the descent (so :func:`next_side` tells which half
        of a box bisected later holds the point, as :meth:`index` of the refined tree would).

        Returns
        -------
        (numpy.ndarray, numpy.ndarray)
            The ``(n,)`` boxes and ``(n, q)`` uint8 codes: a marker bit above the sides, the
            first side highest (:func:`next_side` reads and drops it; a code of 1 has none
            left). A point with no box (-1) gets code 1.
        """
        boxes, codes = self._locate(points, exit, True)
        assert codes is not None
        return boxes, codes

    def _locate(self, points: np.ndarray, exit: str, codes: bool
                ) -> tuple[np.ndarray, np.ndarray | None]:
        check_exit(exit)
        pts = np.asarray(points, dtype=float)
        if self.is_uniform and not codes:
            return self.base.index(pts, exit=exit), None
        from .. import kernels

        sides = (self.node_lower, self.node_upper, CODE_SIDES) if codes else None
        if pts.ndim == 2 and pts.shape[1] == self.dim:  # (else base.index says what is wrong)
            fast = kernels.tree_locate(pts, self.base, exit, self.split_dim,
                                       self.split_value, self.child, self._node_leaf, sides)
            if fast is not None:  # the base cells, the descent and the sides, compiled
                return fast
        node = self.base.index(pts, exit=exit)  # checks the shape; the cells are nodes 0..
        fast = kernels.tree_leaf(pts, node, self.domain, self.split_dim, self.split_value,
                                 self.child, self._node_leaf, sides)
        if fast is not None:  # the same descent and sides, compiled
            return fast
        inside = node >= 0
        act = np.flatnonzero(inside)
        act = act[self.split_dim[node[act]] >= 0]
        if act.size:
            node[act] = self._descend(self._settled(pts[act]), node[act])
        out = np.full(node.shape, -1, dtype=np.int64)
        out[inside] = self._node_leaf[node[inside]]
        if not codes:
            return out, None
        code = np.ones(pts.shape, dtype=np.uint8)
        at = np.flatnonzero(inside)
        if at.size:
            code[at] = _sides(self._settled(pts[at]), self.node_lower[node[at]],
                              self.node_upper[node[at]])
        return out, code

    def _settled(self, pts: np.ndarray) -> np.ndarray:
        """The coordinates the descent compares: wrapped, and a periodic coordinate that rounds
        to the upper bound taken as the lower one, as the cell index has it. A coordinate
        beyond a non-periodic bound needs no clipping: it lies beyond every split value of its
        boundary cell, on the side of the boundary box."""
        dom = self.domain
        pts = dom.wrap(pts)
        if dom.periodic.any():
            k = dom.periodic
            pts[:, k] = np.where(pts[:, k] >= dom.upper[k], dom.lower[k], pts[:, k])
        return pts

    def _descend(self, pts: np.ndarray, node: np.ndarray) -> np.ndarray:
        """The leaf node below each start node holding each point (all start nodes split):
        one gather of the split dimension, the split value, the coordinate and the child per
        level, on the points still above a leaf."""
        node = node.copy()
        flat = np.ascontiguousarray(pts).ravel()
        rows = np.arange(node.size)
        nd = node
        q = pts.shape[1]
        while rows.size:
            d = self.split_dim[nd]
            upper = flat[rows * q + d] >= self.split_value[nd]
            nd = self.child[nd] + upper
            more = self.split_dim[nd] >= 0
            if not more.all():
                done = ~more
                node[rows[done]] = nd[done]
                rows, nd = rows[more], nd[more]
        return node

    @property
    def _node_leaf(self) -> np.ndarray:
        """``(n_nodes,)`` box of every leaf node, -1 for a split node."""
        cached = self.__dict__.get("_node_leaf_cache")
        if cached is None:
            cached = np.full(self.cell.size, -1, dtype=np.int64)
            cached[self.leaf_node] = np.arange(self.leaf_node.size)
            cached.setflags(write=False)
            object.__setattr__(self, "_node_leaf_cache", cached)
        return cached

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners of every box, two ``(N, q)`` arrays (those of a whole base
        cell are :meth:`BoxGrid.bounds`; a bisection's halves meet at its split value)."""
        return self.node_lower[self.leaf_node], self.node_upper[self.leaf_node]

    def box_bounds(self, box: int) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corner of one box."""
        b = check_int("box", box, minimum=0, maximum=self.n_boxes - 1)
        n = self.leaf_node[b]
        return self.node_lower[n].copy(), self.node_upper[n].copy()

    def volumes(self) -> np.ndarray:
        """Lebesgue measure of every box: the base cell's volume halved once per bisection
        (exactly, so that the volumes of a cell's leaves sum to the cell's)."""
        return np.ldexp(self.base.box_volume, -self.leaf_depth.astype(np.int32))

    def centers(self, boxes: np.ndarray | Sequence[int] | None = None) -> np.ndarray:
        """Centres of the boxes (all by default), ``(n, q)``: the grid's centre for a whole
        base cell, the midpoint of the bounds below."""
        flat = np.arange(self.n_boxes) if boxes is None else np.asarray(boxes, dtype=np.int64)
        nodes = self.leaf_node[flat]
        lo, hi = self.node_lower[nodes], self.node_upper[nodes]
        out = lo + 0.5 * (hi - lo)
        whole = self.depth[nodes] == 0
        if whole.any():
            out[whole] = self.base.centers(self.cell[nodes[whole]])
        return out

    def boxes_meeting(self, lower: np.ndarray | Sequence[float],
                      upper: np.ndarray | Sequence[float]) -> np.ndarray:
        """Boxes whose closure meets the closed box ``[lower, upper]`` (sorted), with the base
        grid's rule (periodic dimensions wrap; a tolerance of 1e-9 box widths): the boxes of
        the base cells :meth:`BoxGrid.boxes_meeting` finds that are whole cells, or below them
        meet it themselves."""
        cells = self.base.boxes_meeting(lower, upper)  # checks the corners
        hit = np.zeros(self.base.n_boxes, dtype=bool)
        hit[cells] = True
        boxes = np.flatnonzero(hit[self.leaf_cell])
        deep = self.leaf_depth[boxes] > 0
        if deep.any():
            lo, hi = self.bounds()
            sub = boxes[deep]
            keep = _meets(lo[sub], hi[sub], np.asarray(lower, dtype=float).ravel(),
                          np.asarray(upper, dtype=float).ravel(), self.domain)
            boxes = np.sort(np.concatenate([boxes[~deep], sub[keep]]))
        return boxes.astype(np.int64)

    def target_boxes(self, equilibrium: np.ndarray | Sequence[float],
                     radius: float | Sequence[float] | np.ndarray | None = None) -> np.ndarray:
        """The target D_N: boxes meeting ``equilibrium +- radius`` (see
        :meth:`BoxGrid.target_boxes`)."""
        return self.boxes_meeting(*neighbourhood(equilibrium, radius, self.dim))

    # ------------------------------------------------------------------ sample points
    def sample_points(self, samples_per_box: int | Sequence[int], method: str = "random",
                      seed: int | None = 0, *, boxes: tuple[int, int] | None = None
                      ) -> np.ndarray:
        """Sample points in every box, ``(N, S, q)`` (box-major).

        A box that is a whole base cell gets the base grid's points
        (:meth:`BoxGrid.sample_points` with the same arguments, ``"random"`` for
        ``"nested"``: a uniform tree's points are the grid's, bit for bit). A box below gets
        ``lower + unit * (upper - lower)``, where ``unit`` is the regular sub-grid
        (``"grid"``) or, for ``"random"``, a splitmix64 stream keyed by the seed, the cell,
        the depth and the path of the box; for ``"nested"``, the points of its parent that lie
        in it (in their order), then the first ``S - k`` points of that stream: ``S``
        independent uniform points of the box as well, of which a refinement maps only ``S``
        new ones for the two halves of a split box (:meth:`points_and_origins`; their
        estimates share the parent's sampling noise, which chose the box for refinement:
        benchmarks/README.md measures what that does). Either way a box's points depend on
        the box and its ancestors alone, never on the numbering or the refinement of the
        other boxes.

        Parameters
        ----------
        samples_per_box, method, seed
            As for :meth:`BoxGrid.sample_points`, and ``method="nested"`` (above); with
            ``seed=None`` one seed is drawn for both kinds of box.
        boxes
            ``(lo, hi)``: only the points of boxes ``lo..hi-1``, equal to those rows of the full
            array.
        """
        lo, hi = _box_range(boxes, self.n_boxes)
        return self.points_of(np.arange(lo, hi), samples_per_box, method, seed)

    def points_of(self, boxes: np.ndarray | Sequence[int], samples_per_box: int | Sequence[int],
                  method: str = "random", seed: int | None = 0) -> np.ndarray:
        """The sample points of the listed boxes, ``(len(boxes), S, q)``: row k is row
        ``boxes[k]`` of :meth:`sample_points` with the same arguments, bit for bit (what a
        rebuild of some rows of a model draws, :func:`lmcontrol.model.tree_build.refine_model`).

        Parameters
        ----------
        boxes
            Box indices, any order, repeats allowed.
        samples_per_box, method, seed
            As for :meth:`sample_points`.
        """
        return self.points_and_origins(boxes, samples_per_box, method, seed)[0]

    def points_and_origins(self, boxes: np.ndarray | Sequence[int],
                           samples_per_box: int | Sequence[int], method: str = "random",
                           seed: int | None = 0) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`points_of`, and where each point came from: ``(len(boxes), S)`` int64, the
        index among the points of the box's parent node of a point the box inherited from it
        (``"nested"``: a half keeps its parent's points that lie in it, in their order, and
        draws the rest), -1 for a point drawn for the box itself (every point of a whole base
        cell, and every ``"random"`` and ``"grid"`` point)."""
        if method not in TREE_SAMPLINGS:
            raise InputError("sampling", method, "Use 'random', 'grid' or 'nested'.")
        idx = _int_array("boxes", boxes).ravel()
        if idx.size and (idx.min() < 0 or idx.max() >= self.n_boxes):
            raise InputError("boxes", idx, f"Give box indices in 0..{self.n_boxes - 1}.")
        seed = check_seed(seed)
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> 1)
        nodes = self.leaf_node[idx]
        if method == "nested":
            return self._nested_points(nodes, check_int("samples_per_box", samples_per_box,
                                                        minimum=1), seed)
        S = _count(samples_per_box, method, self.dim)
        out = np.empty((nodes.size, S, self.dim))
        deep = np.flatnonzero(self.depth[nodes] > 0)
        if deep.size:
            dn = nodes[deep]
            unit = _unit_points(self.dim, samples_per_box, method, seed,
                                (self.cell[dn], self.depth[dn], self.key[dn]))
            a, b = self.node_lower[dn], self.node_upper[dn]
            out[deep] = a[:, None, :] + unit * (b - a)[:, None, :]
        whole = np.flatnonzero(self.depth[nodes] == 0)
        if whole.size:
            out[whole] = self._cell_points(self.cell[nodes[whole]], samples_per_box, method,
                                           seed)
        return out, np.full((nodes.size, S), -1, dtype=np.int64)

    def _cell_points(self, cells: np.ndarray, samples_per_box: int | Sequence[int],
                     method: str, seed: int) -> np.ndarray:
        """The base grid's points of ``cells`` (:meth:`BoxGrid.sample_points`)."""
        c0, c1 = int(cells.min()), int(cells.max()) + 1
        return self.base.sample_points(samples_per_box, method, seed, boxes=(c0, c1))[cells - c0]

    def _nested_points(self, nodes: np.ndarray, S: int, seed: int
                       ) -> tuple[np.ndarray, np.ndarray]:
        """The ``"nested"`` points of ``nodes`` and their origins (:meth:`points_and_origins`),
        made down the tree from the base cells, one depth at a time: a half takes the points
        of its parent on its side of the split (``>=`` the split value: the upper half, as
        :meth:`index` has it), in their order, then the first ``S - k`` points of its own
        stream (``lower + unit * (upper - lower)``, keyed by the seed, the cell, the depth and
        the path)."""
        q = self.dim
        parent = self._parent
        need, cur = [nodes], nodes
        while cur.size:
            cur = np.unique(parent[cur])
            cur = cur[cur >= 0]
            need.append(cur)
        every = np.unique(np.concatenate(need))
        row = np.full(self.cell.size, -1, dtype=np.int64)
        row[every] = np.arange(every.size)
        pts = np.empty((every.size, S, q))
        origin = np.full((every.size, S), -1, dtype=np.int64)
        depth = self.depth[every]
        roots = every[depth == 0]
        if roots.size:
            pts[row[roots]] = self._cell_points(self.cell[roots], S, "random", seed)
        slot = np.arange(S)
        for d in range(1, int(depth.max(initial=0)) + 1):
            lv = every[depth == d]
            if lv.size == 0:
                continue
            par = parent[lv]
            P = pts[row[par]]
            n = lv.size
            side = P[np.arange(n)[:, None], slot[None, :], self.split_dim[par][:, None]]
            keep = (side >= self.split_value[par][:, None]) == (lv == self.child[par] + 1)[:, None]
            k = keep.sum(axis=1)[:, None]
            order = np.argsort(~keep, axis=1, kind="stable")  # the kept ones first, in order
            unit = _unit_points(q, S, "random", seed, (self.cell[lv], self.depth[lv],
                                                       self.key[lv]))
            a, b = self.node_lower[lv], self.node_upper[lv]
            drawn = a[:, None, :] + unit * (b - a)[:, None, :]
            kept = slot[None, :] < k
            mine = np.take_along_axis(drawn, np.where(kept, 0, slot[None, :] - k)[:, :, None],
                                      axis=1)
            pts[row[lv]] = np.where(kept[:, :, None],
                                    np.take_along_axis(P, order[:, :, None], axis=1), mine)
            origin[row[lv]] = np.where(kept, order, -1)
        return pts[row[nodes]], origin[row[nodes]]

    @property
    def _parent(self) -> np.ndarray:
        """``(n_nodes,)`` parent of every node, -1 for a base cell."""
        cached = self.__dict__.get("_parent_cache")
        if cached is None:
            cached = np.full(self.cell.size, -1, dtype=np.int64)
            split = np.flatnonzero(self.child >= 0)
            cached[self.child[split]] = split
            cached[self.child[split] + 1] = split
            cached.setflags(write=False)
            object.__setattr__(self, "_parent_cache", cached)
        return cached

    # ------------------------------------------------------------------ files and equality
    def to_arrays(self) -> dict[str, np.ndarray]:
        """The tree as flat arrays (keys ``tree1_*``, :data:`TREE_FORMAT`): the base grid's
        entries (as :meth:`BoxGrid.to_arrays` writes them, renamed) and every bisection as
        ``(cell, depth, key, dim)``, sorted by depth, cell and key. Equal partitions give equal
        arrays, however they were refined; :meth:`from_arrays` rebuilds the tree by replaying
        the bisections."""
        out = {_P + k.removeprefix("grid_"): v for k, v in self.base.to_arrays().items()}
        split = np.flatnonzero(self.split_dim >= 0)
        order = np.lexsort((self.key[split], self.cell[split], self.depth[split]))
        split = split[order]
        out[_P + "split_cell"] = self.cell[split].astype(np.int64)
        out[_P + "split_depth"] = self.depth[split].astype(np.int64)
        out[_P + "split_key"] = self.key[split].astype(np.uint64)
        out[_P + "split_dim"] = self.split_dim[split].astype(np.int64)
        return out

    @classmethod
    def from_arrays(cls, d: dict[str, np.ndarray]) -> TreePartition:
        """The tree of :meth:`to_arrays`' entries, trusting none of them: the base grid is
        checked by :class:`BoxGrid`, and every bisection must split a leaf that exists (its
        parent split before it) along a dimension of the domain.

        Raises
        ------
        InputError
            For entries that describe no tree; ``KeyError`` for a missing one.
        """
        tree = cls(_base_from_arrays(d))
        names = ("split_cell", "split_depth", "split_key", "split_dim")
        arrs = [np.asarray(d[_P + n]) for n in names]
        if len({a.shape for a in arrs}) != 1 or arrs[0].ndim != 1 or not all(
                np.issubdtype(a.dtype, np.integer) for a in arrs):
            raise InputError(_P + "split_*", [a.shape for a in arrs],
                             "expected four 1-d integer arrays of one length")
        cell, depth, key, dim = (a.astype(t) for a, t in zip(arrs, (np.int64, np.int64,
                                                                   np.uint64, np.int64),
                                                              strict=True))
        for k in np.unique(depth):
            at = depth == k
            leaves = _lookup(tree, cell[at], key[at], int(k))
            tree = tree.refine(leaves, dim[at]).partition
        canon = tree.to_arrays()
        if not all(np.array_equal(canon[_P + n], a) for n, a in zip(
                names, (cell, depth, key, dim), strict=True)):
            raise InputError(_P + "split_*", "bisections out of order",
                             "expected the bisections sorted by depth, cell and key")
        return tree

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TreePartition):
            return NotImplemented
        if self.base != other.base or self.n_boxes != other.n_boxes:
            return False
        mine, theirs = self.to_arrays(), other.to_arrays()
        return all(np.array_equal(mine[k], theirs[k]) for k in mine if "split" in k)

    def __hash__(self) -> int:
        return hash((hash(self.base), self.n_boxes))

    def __repr__(self) -> str:
        shape = "x".join(map(str, self.base.shape))
        deepest = int(self.depth.max()) if self.depth.size else 0
        return (f"TreePartition({self.n_boxes} boxes over a {shape} base grid, "
                f"at most {deepest} bisections deep)")


_NODE_ARRAYS = ("cell", "depth", "key", "split_dim", "split_value", "child", "node_lower",
                "node_upper")


def _int_array(name: str, value: object) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.integer) or arr.size == 0):
        raise InputError(name, value, "Give integers.", problem="not integers")
    return arr.astype(np.int64)


def _children(nodes: dict[str, np.ndarray], parents: np.ndarray, d: np.ndarray,
              mid: np.ndarray) -> dict[str, np.ndarray]:
    """The node arrays with the two halves of every parent appended (lower, upper, in the
    parents' order)."""
    n = parents.size
    rows = np.arange(n)
    lo = np.repeat(nodes["node_lower"][parents], 2, axis=0)
    hi = np.repeat(nodes["node_upper"][parents], 2, axis=0)
    hi[2 * rows, d] = mid
    lo[2 * rows + 1, d] = mid
    depth = np.repeat(nodes["depth"][parents] + 1, 2)
    bit = np.left_shift(np.uint64(1), (64 - depth).astype(np.uint64))
    key = np.repeat(nodes["key"][parents], 2)
    key[1::2] |= bit[1::2]
    new = {"cell": np.repeat(nodes["cell"][parents], 2), "depth": depth, "key": key,
           "split_dim": np.full(2 * n, -1, dtype=np.int64), "split_value": np.full(2 * n, np.nan),
           "child": np.full(2 * n, -1, dtype=np.int64), "node_lower": lo, "node_upper": hi}
    return {k: np.concatenate([nodes[k], v]) for k, v in new.items()}


def _leaf_maps(old: TreePartition, new: TreePartition, first: int
               ) -> tuple[np.ndarray, np.ndarray]:
    """``old_to_new`` and ``parent`` of a refinement whose new nodes start at ``first`` (the
    halves of old leaf node p are nodes ``new.child[p]`` and ``new.child[p] + 1``)."""
    old_to_new = new._node_leaf[old.leaf_node]  # -1 where the old leaf's node is split now
    split = np.flatnonzero(new.child >= first)
    halves = np.empty(new.cell.size - first, dtype=np.int64)
    halves[new.child[split] - first] = split
    halves[new.child[split] + 1 - first] = split
    holder = new.leaf_node.copy()  # the old leaf node holding each new leaf
    born = holder >= first
    holder[born] = halves[holder[born] - first]
    return _ro(old_to_new.astype(np.int64)), _ro(old._node_leaf[holder])


def _lookup(tree: TreePartition, cell: np.ndarray, key: np.ndarray, depth: int) -> np.ndarray:
    """The boxes of ``tree`` at ``(cell, key)`` and ``depth``, refused where there is none."""
    lc, lk = tree.leaf_cell, tree.key[tree.leaf_node]
    n = lc.size
    order = np.lexsort((np.r_[np.zeros(n), np.ones(cell.size)], np.r_[lk, key],
                        np.r_[lc, cell]))
    is_query = order >= n
    last = np.maximum.accumulate(np.where(is_query, -1, np.arange(order.size)))
    found = order[np.maximum(last[is_query], 0)]
    q = order[is_query] - n
    out = np.full(cell.size, -1, dtype=np.int64)
    ok = (last[is_query] >= 0) & (found < n)
    ok[ok] &= (lc[found[ok]] == cell[q[ok]]) & (lk[found[ok]] == key[q[ok]])
    out[q[ok]] = found[ok]
    if np.any(out < 0) or np.any(tree.leaf_depth[np.maximum(out, 0)] != depth):
        raise InputError(_P + "split_*", "a bisection of no leaf",
                         "expected every bisection to split a leaf its parents made")
    return out


def _base_from_arrays(d: dict[str, np.ndarray]) -> BoxGrid:
    """The base grid of the ``tree1_*`` entries (checked by :class:`BoxGrid`)."""
    shape = np.asarray(d[_P + "shape"])
    if shape.ndim != 1 or not np.issubdtype(shape.dtype, np.integer):
        raise InputError(_P + "shape", shape, "expected integer box counts")
    periodic = np.asarray(d[_P + "periodic"])
    if periodic.dtype != bool:
        raise InputError(_P + "periodic", periodic.dtype, "expected booleans")
    labels = json.loads(array_text(d[_P + "labels"])) if _P + "labels" in d else {}
    if not isinstance(labels, dict):
        raise InputError(_P + "labels", type(labels).__name__, "expected a JSON object")
    return BoxGrid(d[_P + "lower"], d[_P + "upper"], tuple(int(s) for s in shape), periodic,
                   labels.get("names"), labels.get("units"))


def _box_range(boxes: tuple[int, int] | None, N: int) -> tuple[int, int]:
    if boxes is None:
        return 0, N
    try:
        lo, hi = (check_int("boxes", v, minimum=0) for v in boxes)
    except (TypeError, ValueError):
        lo, hi = -1, -1
    if not 0 <= lo <= hi <= N:
        raise InputError("boxes", boxes, f"Give a box range (lo, hi) with 0 <= lo <= hi <= {N}.")
    return lo, hi


# ---------------------------------------------------------------------- the leaves' streams
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _mix(z: np.ndarray) -> np.ndarray:
    """splitmix64's finalizer (Steele, Lea and Flood 2014), elementwise on uint64 (wrapping)."""
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def _sides(v: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """:meth:`TreePartition.locate`'s codes of the settled points ``v`` ``(n, q)`` in boxes
    ``[lower, upper]``: per dimension, the marker 1 followed by :data:`CODE_SIDES` sides of
    the nested midpoints ``a + 0.5 * (b - a)``."""
    code = np.ones(v.shape, dtype=np.int64)
    a, b = lower.copy(), upper.copy()
    for _ in range(CODE_SIDES):
        mid = a + 0.5 * (b - a)
        up = v >= mid
        code = 2 * code + up
        a = np.where(up, mid, a)
        b = np.where(up, b, mid)
    return code.astype(np.uint8)


def next_side(code: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The side of the next bisection in :meth:`TreePartition.locate`'s codes (0: lower half,
    1: upper, -1: none left) and the codes with it dropped (unchanged where none is left)."""
    c = np.asarray(code).astype(np.int64)
    top = np.zeros(c.shape, dtype=np.int64)  # the marker's bit
    for k in range(1, CODE_SIDES + 1):
        top[c >= (1 << k)] = k
    has = top >= 1
    shift = np.maximum(top - 1, 0)
    side = np.where(has, (c >> shift) & 1, -1)
    rest = np.where(has, (c & ((1 << shift) - 1)) | (1 << shift), c)
    return side, rest.astype(np.uint8)


def _count(samples_per_box: int | Sequence[int], method: str, q: int) -> int:
    """S, the sample points per box (checked as :meth:`BoxGrid.sample_points` checks it)."""
    return int(BoxGrid(np.zeros(q), np.ones(q), (1,) * q).sample_points(
        samples_per_box, method, 0).shape[1]) if method == "grid" else check_int(
        "samples_per_box", samples_per_box, minimum=1)


def _unit_points(q: int, samples_per_box: int | Sequence[int], method: str, seed: int,
                 leaves: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    """``(n, S, q)`` points of the unit cube for the leaves ``(cell, depth, key)``."""
    unit_cube = BoxGrid(np.zeros(q), np.ones(q), (1,) * q)
    n = leaves[0].size
    if method == "grid":  # the grid's sub-grid of one unit box: 0 + sub * 1, exactly
        sub = unit_cube.sample_points(samples_per_box, "grid")[0]
        return np.broadcast_to(sub, (n, *sub.shape))
    S = check_int("samples_per_box", samples_per_box, minimum=1)
    w0, w1 = np.random.SeedSequence(seed).generate_state(2, np.uint64)
    cell, depth, key = leaves
    with np.errstate(over="ignore"):
        z = _mix(w0 ^ cell.astype(np.uint64))
        z = _mix(z ^ key.astype(np.uint64))
        z = _mix(z ^ (depth.astype(np.uint64) + w1))
        count = np.arange(1, S * q + 1, dtype=np.uint64) * _GOLDEN
        bits = _mix(z[:, None] + count[None, :])
    return ((bits >> np.uint64(11)).astype(float) * 2.0**-53).reshape(n, S, q)


def _meets(lo: np.ndarray, hi: np.ndarray, a: np.ndarray, b: np.ndarray, dom: Domain
           ) -> np.ndarray:
    """Whether each closed box ``[lo[k], hi[k]]`` meets ``[a, b]`` (periodic dimensions
    wrap; a tolerance of 1e-9 of each box's width), as :meth:`BoxGrid.boxes_meeting` decides
    it for its cells."""
    tol = 1e-9 * (hi - lo)
    ok = np.ones(lo.shape[0], dtype=bool)
    for k in range(dom.dim):
        left, right, t = lo[:, k], hi[:, k], tol[:, k]
        span = dom.upper[k] - dom.lower[k]
        if dom.periodic[k] and b[k] - a[k] >= span:
            continue
        if dom.periodic[k]:
            s = dom.lower[k] + np.mod(a[k] - dom.lower[k], span)
            e = s + (b[k] - a[k])
            hit = np.zeros(lo.shape[0], dtype=bool)
            for shift in (0.0, span, -span):
                hit |= (right + shift >= s - t) & (left + shift <= e + t)
        else:
            hit = (right >= a[k] - t) & (left <= b[k] + t)
        ok &= hit
    return ok


# ---------------------------------------------------------------------- a model's partition
_TREE_KEYS = {"lower": float, "upper": float, "shape": np.int64, "periodic": bool,
              "split_cell": np.int64, "split_depth": np.int64, "split_key": np.uint64,
              "split_dim": np.int64}


def tree_to_json(tree: TreePartition) -> dict[str, Any]:
    """The entries of :meth:`TreePartition.to_arrays` as plain JSON data (lists, and the
    labels as text): the form version-2 model files kept a tree in, in
    ``params["partition"]["tree"]`` (a version-3 file stores the entries themselves). Floats
    are written by :func:`repr` (exact), the uint64 keys as Python ints (exact)."""
    arrays = tree.to_arrays()
    out: dict[str, Any] = {k: arrays[_P + k].tolist() for k in _TREE_KEYS}
    out["labels"] = array_text(arrays[_P + "labels"])
    return out


def tree_from_json(entry: Mapping[str, Any]) -> TreePartition:
    """The tree of :func:`tree_to_json`'s data, checked as :meth:`TreePartition.from_arrays`
    checks a file's entries (what reads the tree of a version-2 model file).

    Raises
    ------
    InputError
        For data that describe no tree (a missing entry included).
    """
    if not isinstance(entry, Mapping) or not set(_TREE_KEYS) <= set(entry):
        raise InputError("params['partition']['tree']", type(entry).__name__,
                         f"expected the entries {sorted(_TREE_KEYS)} and 'labels'")
    try:
        arrays = {_P + k: np.asarray(entry[k], dtype=t) for k, t in _TREE_KEYS.items()}
    except (TypeError, ValueError, OverflowError) as e:
        raise InputError("params['partition']['tree']", str(e), "expected numbers") from None
    arrays[_P + "labels"] = text_array(str(entry.get("labels", "{}")))
    return TreePartition.from_arrays(arrays)


def model_partition(model: Any) -> Partition | None:
    """The boxes a model was built on: its :attr:`~lmcontrol.TransferModel.partition` (a
    :class:`~lmcontrol.model.grid.BoxGrid` or a :class:`TreePartition`, decided by the model
    itself), or, for an object without one, its ``grid``; None for a model of user data. What
    downstream code (the feedback law, the simulation) asks where a state lies."""
    own = getattr(model, "partition", None)
    if isinstance(own, Partition):
        return own
    grid = getattr(model, "grid", None)
    return grid if isinstance(grid, Partition) else None


if TYPE_CHECKING:  # pragma: no cover - mypy proves that both kinds of boxes are Partitions
    def _both_are_partitions(grid: BoxGrid, tree: TreePartition) -> tuple[Partition, Partition]:
        return grid, tree
