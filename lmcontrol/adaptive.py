"""Adaptive partitions (issue 23): solve, estimate where the boxes are too coarse, refine there,
rebuild only the rows that changed, and solve again.

:func:`adapt` starts from a uniform tree (:class:`~lmcontrol.model.partition.TreePartition`)
and repeats, until ``max_boxes`` (or, with :attr:`AdaptOptions.tol`, until two consecutive
certified rounds' objectives agree to that relative tolerance):

1. solve at ``gamma`` (certified policy iteration by default; lmcontrol's certificate on
   every round, the verified bound, ``lmc.solve(bound=True)``, on the round the run returns:
   on the last round, or proved afterwards with :meth:`lmcontrol.Solution.certified_on`
   where another one is returned; measured in benchmarks/README.md, "The adaptive run's
   time, a fourth time");
2. estimate a nonnegative indicator per box from the certified solution (:data:`INDICATORS`),
   or, where the partition is infeasible at ``gamma``, the verified Farkas vector times the
   box measure, ``w_i m_i`` (:attr:`lmcontrol.Solution.farkas_vector`: its weight lies on the
   boxes that cannot yet be stabilized; times m_i, so that of two boxes of equal weight the
   coarser is split first);
3. bisect the worst ``fraction`` of the boxes, each along its longest dimension relative to the
   domain's span (ties to the lower dimension) or, with ``AdaptOptions(split="value")``, along
   the dimension in which the pointwise Bellman value varies most (:func:`split_dims`), and the
   target boxes that are wider than the target neighbourhood where one is given (a round
   that would leave the next one less than half of its share of ``max_boxes`` takes that
   rest at once, so that no certified solve follows a sliver of a refinement);
4. rebuild the model with :func:`lmcontrol.model.tree_build.refine_model`: the rows of split
   boxes are built from their sample points (with ``sampling="nested"`` a half keeps its
   parent's points on its side and draws the rest); with the images tracked
   (:attr:`AdaptOptions.track_images`) an image that landed in a split box is sent to the
   half its recorded sides name and the rows they change assembled, else every row with mass
   in a split box is built again from its (unchanged) sample points; every other row is the
   old one renumbered, and the result equals a fresh build of the new partition bit for bit;
5. solve the next round, with ``"pi"`` its value sweeps to a proved transient first policy
   starting from the last round's values carried over to the halves of each split box
   (:attr:`AdaptOptions.warm_start`; measured to halve the solves, where the last round's
   *policy* as the start was slower than a cold start: benchmarks/README.md, "Adaptive
   partitions").

The indicators, all computed from a certified solution (V, policy, mu) and the true map at
sample points; on target boxes every indicator is 0 (the local law acts there):

``"residual"``
    Grune's a-posteriori estimator (Numer. Math. 99, 2004) for the value equation
    ``V = min_a (G^a + gamma P^a V)``: at ``test_points`` fresh points x of box i (a stream
    independent of the build's),
    ``eta_i = max_x | min_a Q(x, a) - V_i |`` with
    ``Q(x, a) = E_xi[c(x, u^a, xi)] + gamma E_xi[V(box of f(x, u^a, xi))]``.
``"spread"``
    The spread of the greedy control ``argmin_a Q(x, a)`` over box i's own sample points: the
    largest, over the control's coordinates, of ``(max - min) / (range of the control set)``.
``"measure"``
    The Lyapunov measure's mass mu_i (where the closed loop spends its time).
``"failures"``
    ``m_i`` times the fraction of ``sim_samples`` states per box that the closed loop of the
    true system (:func:`lmcontrol.simulate`, ``sim_steps`` steps) does not bring into the target.

Ties are broken by the larger box, then the lower index, so a run is a function of its
arguments (and the seed) alone.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputError
from .model.partition import MAX_DEPTH, TreePartition
from .model.systems.base import ControlledSystem
from .model.transfer import TransferModel
from .model.tree_build import (
    discretize_partition,
    discretize_tracked,
    point_boxes,
    refine_model,
)
from .progress import progress
from .simulate import simulate
from .solution import Solution
from .solvers.solve import solve
from .validation import (
    check_bool,
    check_choice,
    check_float,
    check_gamma,
    check_int,
    check_radius,
    check_seed,
)

__all__ = ["adapt", "AdaptOptions", "AdaptRound", "AdaptResult", "INDICATORS",
           "DEFAULT_INDICATOR", "indicator", "SPLITS", "split_dims", "TRACK_IMAGES_BYTES"]

#: The a-posteriori indicators :func:`adapt` can refine by.
INDICATORS = ("residual", "spread", "measure", "failures")
#: The default, chosen by measurement (benchmarks/bench_adaptive.py, benchmarks/README.md): on
#: Case 2 at p = 0.5 it attracted the most states at the lowest closed-loop cost of the four.
DEFAULT_INDICATOR = "measure"
#: How a refined box picks its dimension (:attr:`AdaptOptions.split`, :func:`split_dims`).
SPLITS = ("longest", "value")
#: Points x (times noise values) evaluated at once by the point-wise indicators.
_CHUNK_POINTS = 1 << 18
#: The most memory :attr:`AdaptOptions.track_images` keeps for the images of ``max_boxes``
#: boxes and their codes (beyond it the rows with mass in a split box are rebuilt whole).
TRACK_IMAGES_BYTES = 1 << 30


@dataclass(frozen=True)
class AdaptOptions:
    """The settings of :func:`adapt` beyond its keywords (one frozen object, passed down).

    Attributes
    ----------
    solver
        The backend of every solve (:func:`lmcontrol.solve`), default certified policy
        iteration ``"pi"``.
    target_radius
        Target neighbourhood half-widths (as for :func:`lmcontrol.discretize`); target boxes
        wider than ``2 * target_radius`` in some dimension are bisected too, so that the target
        shrinks to the neighbourhood. None: the boxes containing the equilibrium.
    test_points
        Fresh points per box of the ``"residual"`` indicator.
    sim_samples, sim_steps
        States per box and steps of the ``"failures"`` indicator.
    sampling, exit, engine
        As for :func:`lmcontrol.discretize`; ``sampling="nested"`` too
        (:meth:`~lmcontrol.model.partition.TreePartition.sample_points`: a half of a split
        box keeps its parent's random points on its side and draws the rest, so a tracked
        refinement maps half as many new points; measured faster and, on the 4-d cart-pole,
        a little less accurate than ``"random"``: benchmarks/README.md).
    split
        How a box chosen for refinement picks the dimension it is bisected along (see
        :data:`SPLITS`): ``"longest"`` its longest side relative to the domain's span;
        ``"value"`` the side along which the pointwise Bellman value varies most.
    split_points
        Fresh points per box of ``split="value"`` (at least the state dimension plus two).
    tol
        Stop before ``max_boxes`` once two consecutive rounds are certified ``optimal`` and
        their objectives ``m' V`` differ by at most ``tol`` times the larger one (relative:
        scaling the costs or the measure changes nothing); None (default): refine until
        ``max_boxes``.
    warm_start
        With the ``"pi"`` solver, start each round's value sweeps (the search for a transient
        first policy) from the last round's certified values, each box taking the value of the
        box it was cut from (default True); False: from 0. The answer is certified either way.
    track_images
        Keep the box of every sample's image and its sides in the next bisections of that box
        (:meth:`~lmcontrol.model.partition.TreePartition.locate`; ``4 + q`` bytes each, ``M L
        S`` per box; during a refinement the old partition's and the new one's), so that a
        refinement sends an image that landed in a split box to its half without mapping it
        again (mapping and locating again only those whose sides have run out), not every row
        with mass there rebuilt (:func:`~lmcontrol.model.tree_build.refine_model`; the same
        model either way). Default True; it is off with a Dask client (whose workers build
        the rows) and where the images of ``max_boxes`` boxes would take more than
        :data:`TRACK_IMAGES_BYTES`.
    """

    solver: str = "pi"
    target_radius: float | Sequence[float] | None = None
    test_points: int = 4
    sim_samples: int = 2
    sim_steps: int = 100
    sampling: str = "random"
    exit: str = "saturate"
    engine: str = "auto"
    split: str = "longest"
    split_points: int = 12
    tol: float | None = None
    warm_start: bool = True
    track_images: bool = True


@dataclass(frozen=True)
class AdaptRound:
    """One round of :func:`adapt`: the model it solved and what it refined.

    Attributes
    ----------
    round
        0 for the base partition.
    boxes
        Boxes N of the model solved.
    status, objective
        The solution's status and ``m' V`` (NaN when not solved); the status by lmcontrol's
        certificate, without the verified bound except on the last round (the solution the
        run returns has it: :attr:`AdaptResult.solution`).
    indicator
        The indicator this round refined by (``"farkas"`` where the model was infeasible,
        ``""`` in the last round).
    indicator_max, indicator_mean, indicator_total
        Its summary over the non-target boxes (NaN in the last round).
    refined
        Boxes bisected after this round.
    rebuilt, reused
        Boxes of this round's model whose rows were built from sample points or, with the
        images tracked, assembled again from re-located images (the halves of split boxes and
        the boxes with an image in a split box), and boxes whose rows were reused from the
        previous model (all rows are built in round 0).
    seconds
        ``build``, ``solve``, ``indicator`` and ``total`` wall seconds of the round.
    """

    round: int
    boxes: int
    status: str
    objective: float
    indicator: str
    indicator_max: float
    indicator_mean: float
    indicator_total: float
    refined: int
    rebuilt: int
    reused: int
    seconds: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class AdaptResult:
    """What :func:`adapt` returns.

    Attributes
    ----------
    model
        The model of the last round whose solution is certified (the last round where none
        is).
    solution
        Its solution at ``gamma`` (certified where :attr:`ok`, with the verified bound:
        :attr:`lmcontrol.mdp.certificate.Certificate.bound`).
    partition
        Its :class:`~lmcontrol.model.partition.TreePartition`.
    chosen
        The round of :attr:`history` they are from (the last one unless a later refinement
        was infeasible at ``gamma`` until ``max_boxes``).
    final_partition
        The partition of the last round (the same as :attr:`partition` where it is certified).
    history
        One :class:`AdaptRound` per solve.
    seconds
        Wall seconds of the whole run.
    stop
        Why the loop ended: ``"max_boxes"`` (the partition reached it), ``"tolerance"``
        (:attr:`AdaptOptions.tol` met) or ``"nothing to refine"``.
    """

    model: TransferModel
    solution: Solution
    partition: TreePartition
    history: tuple[AdaptRound, ...]
    seconds: float
    chosen: int = -1
    final_partition: TreePartition | None = None
    stop: str = ""

    @property
    def ok(self) -> bool:
        """Whether the final solution is certified."""
        return bool(self.solution.ok)

    def summary(self) -> str:
        """A line per round."""
        lines = [f"adaptive partition: {self.partition!r}, {len(self.history)} rounds, "
                 f"{self.seconds:.3f} s; status {self.solution.status} (round "
                 f"{self.chosen % max(len(self.history), 1)}); stopped: {self.stop}"]
        for r in self.history:
            lines.append(f"  round {r.round:2d}: {r.boxes:6d} boxes, {r.status:<12s} "
                         f"objective {r.objective:.6g}, refine {r.refined:5d} by "
                         f"{r.indicator or '-'} (rows rebuilt {r.rebuilt}, reused {r.reused}); "
                         f"{r.seconds.get('total', 0.0):.3f} s")
        return "\n".join(lines)


def adapt(
    system: ControlledSystem,
    boxes: int | Sequence[int] = 10,
    max_boxes: int = 1000,
    samples_per_box: int = 10,
    gamma: float = 1.05,
    seed: int = 0,
    fraction: float = 0.25,
    indicator: str = DEFAULT_INDICATOR,
    quiet: bool = False,
    *,
    options: AdaptOptions | None = None,
    client: Any = None,
) -> AdaptResult:
    """Refine a tree of boxes where the control problem needs them, until ``max_boxes`` (or
    until the objective settles: :attr:`AdaptOptions.tol`).

    Parameters
    ----------
    system
        The :class:`~lmcontrol.model.systems.ControlledSystem`.
    boxes
        Base cells per dimension (an int for all, or one per dimension). The base matters
        (benchmarks/README.md, "Adaptive partitions"): in 2-d a base fine enough to resolve
        the swing-up, about half of ``max_boxes``, refined in small steps (``fraction`` 0.1)
        did best; in 4-d a coarse base, which leaves the indicator room to concentrate.
    max_boxes
        Stop once the partition has this many boxes (the last refinement is cut to fit; a
        round that would leave less than half a round's share takes the rest at once).
    samples_per_box
        Ulam sample points S per box (every box, however small).
    gamma
        The paper's gamma.
    seed
        Seed of the sample points (and of every indicator's points): the run is a function of
        its arguments.
    fraction
        Share of the boxes bisected per round, in (0, 1].
    indicator
        One of :data:`INDICATORS` (module docstring).
    quiet
        Turn the progress bar off.
    options
        :class:`AdaptOptions` (solver, target radius, indicator points, build options).
    client
        A ``dask.distributed.Client``: every build and rebuild of the rows runs on its workers
        (:func:`~lmcontrol.model.tree_build.discretize_partition`), the result the same as
        without one; None (default): here.

    Returns
    -------
    AdaptResult
        The last certified round's model, solution and partition (the last round's where no
        round is certified), and the history of rounds.
    """
    t_start = time.perf_counter()
    o = options if options is not None else AdaptOptions()
    run = _Run(system, check_gamma(gamma), _seed(seed),
               check_int("samples_per_box", samples_per_box, minimum=1),
               check_choice("indicator", indicator, INDICATORS), _checked(o, system))
    frac = check_float("fraction", fraction, positive=True)
    if frac > 1:
        raise InputError("fraction", fraction, "Give a share of the boxes in (0, 1].")
    t0 = time.perf_counter()
    tree = TreePartition.uniform(system.domain, boxes)
    limit = check_int("max_boxes", max_boxes, minimum=2)
    images: np.ndarray | None = None
    codes: np.ndarray | None = None
    S = tree.points_of([0], run.samples, o.sampling, run.seed).shape[1]  # ("grid": k^q >= S)
    if o.track_images and client is None and (4 + tree.dim) * (
            limit * system.n_controls * system.noise.n_values * S) <= TRACK_IMAGES_BYTES:
        model, images, codes = discretize_tracked(system, tree, run.samples, run.seed,
                                           sampling=o.sampling, exit=o.exit,
                                           target_radius=o.target_radius, engine=o.engine,
                                           quiet=True)
    else:
        model = discretize_partition(system, tree, run.samples, run.seed, sampling=o.sampling,
                                     exit=o.exit, target_radius=o.target_radius,
                                     engine=o.engine, quiet=True, client=client)
    built = (time.perf_counter() - t0, tree.n_boxes, 0)
    history: list[AdaptRound] = []
    best: tuple[int, TransferModel, Solution, TreePartition] | None = None
    bar = progress(total=limit, desc="adaptive partition", unit="box", disable=check_bool(
        "quiet", quiet))
    bar.update(min(tree.n_boxes, limit))
    stop = ""
    start: np.ndarray | None = None  # the value sweeps' start of the next solve
    try:
        while True:
            sol, step = _round(run, model, tree, limit, frac, built, len(history), start,
                               bound=tree.n_boxes >= limit)
            history.append(step.record)
            if sol.ok or best is None or not best[2].ok:
                best = (len(history) - 1, model, sol, tree)
            if step.leaves.size == 0:
                stop = "max_boxes" if tree.n_boxes >= limit else "nothing to refine"
                break
            if o.tol is not None and _settled(history, o.tol):
                stop = "tolerance"
                break
            t0 = time.perf_counter()
            ref = tree.refine(step.leaves, step.dims)
            rb = refine_model(model, system, ref, target_radius=o.target_radius,
                              engine=o.engine, quiet=True, client=client, images=images,
                              codes=codes)
            images, codes = rb.images, rb.codes
            bar.update(min(ref.partition.n_boxes, limit) - min(tree.n_boxes, limit))
            tree, model = ref.partition, rb.model
            built = (time.perf_counter() - t0, int(rb.rebuilt.size), rb.reused)
            start = _carried_values(sol, ref.parent) if o.warm_start else None
    finally:
        bar.close()
    assert best is not None  # the loop ran at least one round
    last = tree
    k, model, sol, tree = best
    if sol.ok and sol.certificate is not None and sol.certificate.bound is None:
        sol = sol.certified_on(model)  # a round that stopped the run before max_boxes
    return AdaptResult(model, sol, tree, tuple(history), time.perf_counter() - t_start, k,
                       last, stop)


def _settled(history: Sequence[AdaptRound], tol: float) -> bool:
    """Whether the last two rounds are certified optimal with objectives within ``tol`` of
    each other, relative to the larger (:attr:`AdaptOptions.tol`)."""
    if len(history) < 2:
        return False
    a, b = history[-2], history[-1]
    if a.status != "optimal" or b.status != "optimal":
        return False
    x, y = abs(a.objective), abs(b.objective)
    if not (np.isfinite(x) and np.isfinite(y)):
        return False
    return bool(abs(a.objective - b.objective) <= tol * max(x, y))


@dataclass(frozen=True)
class _Run:
    system: ControlledSystem
    gamma: float
    seed: int
    samples: int
    indicator: str
    options: AdaptOptions


@dataclass(frozen=True)
class _Step:
    record: AdaptRound
    leaves: np.ndarray
    dims: np.ndarray


def _checked(o: AdaptOptions, system: ControlledSystem) -> AdaptOptions:
    if not isinstance(o, AdaptOptions):
        raise InputError("options", o, "Pass an lmcontrol.adaptive.AdaptOptions.")
    check_choice("options.split", o.split, SPLITS)
    check_int("options.split_points", o.split_points, minimum=system.state_dim + 2)
    check_float("options.tol", o.tol, nonnegative=True, allow_none=True)
    check_bool("options.warm_start", o.warm_start)
    check_bool("options.track_images", o.track_images)
    return o


def _seed(seed: object) -> int:
    s = check_seed(seed)
    if s is None:
        raise InputError("seed", seed, "Give an integer seed: an adaptive run is reproducible.")
    return s


def _carried_values(sol: Solution, parent: np.ndarray) -> np.ndarray | None:
    """The last round's certified values on the new partition: each box takes the value of the
    box it lies in (``parent``), a former target box 0; None where nothing was certified (a
    certified V is finite, 0 on the target)."""
    if not sol.ok or sol.V is None:
        return None
    return np.asarray(sol.V, dtype=float)[parent]


def _round(run: _Run, model: TransferModel, tree: TreePartition, limit: int, fraction: float,
           built: tuple[float, int, int], k: int, start: np.ndarray | None = None,
           bound: bool = True) -> tuple[Solution, _Step]:
    """Solve ``model`` (the value sweeps of ``"pi"``'s transient start from ``start``, where
    given; the verified bound proved where ``bound``), estimate, and choose the leaves to
    bisect (none at ``limit``)."""
    t0 = time.perf_counter()
    warm: dict[str, Any] = ({} if start is None or run.options.solver != "pi"
                            else {"start_values": start})
    sol = solve(model, run.gamma, run.options.solver, bound=bound, **warm)
    t1 = time.perf_counter()
    eta, name = None, ""
    if tree.n_boxes < limit:
        eta, name = _estimate(run, model, tree, sol)
    leaves = dims = np.zeros(0, dtype=np.int64)
    if eta is not None:
        leaves, dims = _choose(run, model, tree, eta, fraction, limit)
        if run.options.split == "value" and sol.ok:
            free = ~np.isin(leaves, model.target)  # a target box keeps its forced dimension
            dims[free] = split_dims(run.system, tree, sol, leaves[free], method="value",
                                    seed=run.seed, options=run.options)
    t2 = time.perf_counter()
    on = np.ones(model.n_boxes, dtype=bool)
    on[model.target] = False
    summary = (float("nan"),) * 3 if eta is None else (
        float(eta[on].max()), float(eta[on].mean()), float(eta[on].sum()))
    rec = AdaptRound(k, tree.n_boxes, str(sol.status), float(sol.objective), name, *summary,
                     int(leaves.size), built[1], built[2],
                     {"build": built[0], "solve": t1 - t0, "indicator": t2 - t1,
                      "total": built[0] + t2 - t0})
    return sol, _Step(rec, leaves, dims)


def _estimate(run: _Run, model: TransferModel, tree: TreePartition, sol: Solution
              ) -> tuple[np.ndarray | None, str]:
    """The indicator of a certified solution, the Farkas vector of a proved infeasibility, or
    nothing (a solve that neither solved nor proved anything: the run stops there)."""
    if sol.ok:
        return indicator(run.indicator, run.system, model, sol, tree, seed=run.seed,
                         options=run.options), run.indicator
    w = sol.farkas_vector
    if w is not None and str(sol.status).startswith("infeasible"):
        return np.maximum(np.asarray(w, dtype=float), 0.0) * model.m, "farkas"
    return None, ""


def indicator(name: str, system: ControlledSystem, model: TransferModel, solution: Solution,
              partition: TreePartition, *, seed: int = 0,
              options: AdaptOptions | None = None) -> np.ndarray:
    """``(N,)`` nonnegative indicator ``name`` (:data:`INDICATORS`) of a certified solution on
    ``model`` (built on ``partition``), 0 on the target boxes; see the module docstring."""
    o = options if options is not None else AdaptOptions()
    check_choice("indicator", name, INDICATORS)
    if not solution.ok or solution.V is None:
        raise InputError("solution", str(solution.status), "Pass a certified solution (the "
                         "indicators read its value function and policy).",
                         problem="no certified solution")
    if name == "measure":
        eta = np.asarray(solution.mu, dtype=float).copy()
    elif name == "failures":
        res = simulate(system, model, solution, samples_per_box=o.sim_samples,
                       steps=o.sim_steps, seed=seed, target_radius=o.target_radius,
                       exit="exit" if o.exit == "exit" else "saturate", engine=o.engine,
                       quiet=True)
        eta = (1.0 - res.attracted_by_box) * model.m
    else:
        eta = _pointwise(name, system, model, solution, partition, seed, o)
    eta[model.target] = 0.0
    return eta


def _pointwise(name: str, system: ControlledSystem, model: TransferModel, sol: Solution,
               tree: TreePartition, seed: int, o: AdaptOptions) -> np.ndarray:
    """The ``"residual"`` (fresh points) and ``"spread"`` (the build's own points)
    indicators, over chunks of boxes."""
    N, L = tree.n_boxes, system.noise.n_values
    S = o.test_points if name == "residual" else int(model.params["samples_per_box"])
    pts_seed = _fresh_seed(seed) if name == "residual" else seed
    V = np.asarray(sol.V, dtype=float)
    u = np.asarray(system.controls, dtype=float)
    span = u.max(axis=0) - u.min(axis=0)
    span[span == 0] = 1.0
    eta = np.zeros(N)
    per = max(1, _CHUNK_POINTS // (S * L))
    for lo in range(0, N, per):
        idx = np.arange(lo, min(lo + per, N))
        pts = tree.points_of(idx, S, o.sampling, pts_seed)
        Q = _q_values(system, tree, V, pts, sol.gamma, o)
        if name == "residual":
            eta[idx] = np.max(np.abs(Q.min(axis=2) - V[idx][:, None]), axis=1)
        else:
            best = u[np.argmin(Q, axis=2)]  # (n, S, d); ties to the smallest index
            eta[idx] = np.max((best.max(axis=1) - best.min(axis=1)) / span, axis=1)
    return eta


def _fresh_seed(seed: int, stream: int = 23) -> int:
    """The seed of the test points: a stream independent of the build's ``seed``."""
    return int(np.random.SeedSequence([seed, stream]).generate_state(1, np.uint64)[0] >> 1)


def split_dims(system: ControlledSystem, partition: TreePartition, solution: Solution,
               leaves: np.ndarray, *, method: str = "value", seed: int = 0,
               options: AdaptOptions | None = None) -> np.ndarray:
    """For each leaf, the dimension it is bisected along by ``method`` (:data:`SPLITS`):
    ``"longest"`` its longest side relative to the domain's span (ties to the lower
    dimension); ``"value"`` the dimension along which the pointwise Bellman value ``v(x) =
    min_a Q(x, a)`` (module docstring, ``"residual"``) varies most across the box.

    ``v`` is evaluated at ``options.split_points`` fresh points of each box (a stream of its
    own) and fitted by least squares with an affine function of the box's own coordinates
    ``t = (x - lower) / (upper - lower)``: its coefficient of ``t_d`` is the change of v over
    the box's width along d, and the largest in absolute value decides. A box on which v is
    fitted constant (no coefficient above 1e-12 of ``max |v|``) is split along its longest
    side, as ``split="longest"`` does. Returns ``(len(leaves),)`` dimensions.
    """
    o = options if options is not None else AdaptOptions()
    leaves = np.asarray(leaves, dtype=np.int64)
    dims = _longest(partition, leaves)
    if check_choice("method", method, SPLITS) == "longest" or leaves.size == 0:
        return dims
    S = o.split_points
    V = np.asarray(solution.V, dtype=float)
    lo, hi = partition.bounds()
    per = max(1, _CHUNK_POINTS // (S * system.noise.n_values))
    for k in range(0, leaves.size, per):
        idx = leaves[k:k + per]
        pts = partition.points_of(idx, S, "random", _fresh_seed(seed, 31))
        v = _q_values(system, partition, V, pts, solution.gamma, o).min(axis=2)  # (n, S)
        t = (pts - lo[idx][:, None, :]) / (hi[idx] - lo[idx])[:, None, :] - 0.5
        A = np.concatenate([np.ones((*t.shape[:2], 1)), t], axis=2)  # (n, S, q + 1)
        coef = np.abs((np.linalg.pinv(A) @ v[:, :, None])[:, 1:, 0])  # (n, q)
        flat = coef.max(axis=1) <= 1e-12 * np.max(np.abs(v), axis=1)
        dims[k:k + per] = np.where(flat, dims[k:k + per], np.argmax(coef, axis=1))
    return dims


def _q_values(system: ControlledSystem, tree: TreePartition, V: np.ndarray, pts: np.ndarray,
              gamma: float, o: AdaptOptions) -> np.ndarray:
    """``(n, S, M)``: ``Q(x, a) = E_xi c(x, u^a, xi) + gamma E_xi V(box of f(x, u^a, xi))`` at
    the points ``pts[k, s]`` (an image lost under ``exit="exit"`` adds no value, as the
    model's rows lose its mass)."""
    n, S, q = pts.shape
    noise = system.noise
    L = noise.n_values
    X = np.tile(pts.reshape(n * S, q), (L, 1))
    XI = np.repeat(noise.values, n * S, axis=0)
    probs = np.asarray(noise.probs, dtype=float)
    Q = np.empty((n, S, system.n_controls))
    for a in range(system.n_controls):
        idx = point_boxes(system, tree, pts, a, engine=o.engine, exit=o.exit)  # (n, L, S)
        Vn = np.where(idx >= 0, V[np.maximum(idx, 0)], 0.0)
        ua = np.broadcast_to(system.controls[a], (X.shape[0], system.control_dim))
        c = np.asarray(system.cost(X, ua, XI), dtype=float).reshape(L, n, S)
        Q[:, :, a] = np.einsum("l,lns->ns", probs, c) + gamma * np.einsum("l,nls->ns", probs,
                                                                         Vn)
    return Q


def _choose(run: _Run, model: TransferModel, tree: TreePartition, eta: np.ndarray,
            fraction: float, limit: int) -> tuple[np.ndarray, np.ndarray]:
    """The leaves to bisect and their dimensions: the target boxes wider than the
    neighbourhood (along the dimension they exceed it most), then the worst ``fraction`` of
    the others by ``eta`` (ties: the larger box, then the lower index; along the longest
    dimension), at most ``limit - N`` in all (each bisection adds one box). A round that
    would leave the next one less than half of its share (``fraction`` of its boxes) takes
    that rest of the budget now: no round, a whole certified solve, refines only a sliver."""
    N = tree.n_boxes
    budget = limit - N
    can = tree.leaf_depth < MAX_DEPTH
    forced, fdims = _oversized_target(run, model, tree)
    keep = can[forced]
    forced, fdims = forced[keep][:budget], fdims[keep][:budget]
    score = np.where(can, eta, 0.0)
    score[model.target] = 0.0
    cand = np.flatnonzero(score > 0)
    k = max(0, min(math.ceil(fraction * N), budget - forced.size, cand.size))
    rest = budget - forced.size - k
    if 0 < rest < math.ceil(fraction * (N + forced.size + k)) / 2:
        k = min(k + rest, cand.size)
    vol = tree.volumes()
    order = np.lexsort((cand, -vol[cand], -score[cand]))
    picked = cand[order[:k]]
    leaves = np.concatenate([forced, picked]).astype(np.int64)
    dims = np.concatenate([fdims, _longest(tree, picked)]).astype(np.int64)
    order = np.argsort(leaves, kind="stable")
    return leaves[order], dims[order]


def _oversized_target(run: _Run, model: TransferModel, tree: TreePartition
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Target boxes wider than ``2 * target_radius`` in some dimension, and the dimension of
    each that exceeds it most (none without a radius)."""
    r = check_radius(run.options.target_radius, tree.dim)
    if r is None:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    lo, hi = tree.bounds()
    t = model.target
    with np.errstate(divide="ignore"):
        over = (hi[t] - lo[t]) / (2 * r)
    wide = np.any(over > 1, axis=1)
    return t[wide].astype(np.int64), np.argmax(over[wide], axis=1).astype(np.int64)


def _longest(tree: TreePartition, leaves: np.ndarray) -> np.ndarray:
    """The dimension of each leaf that is longest relative to the domain's span (ties to the
    lower dimension)."""
    if leaves.size == 0:
        return np.zeros(0, dtype=np.int64)
    lo, hi = tree.bounds()
    rel = (hi[leaves] - lo[leaves]) / (tree.upper - tree.lower)
    return np.argmax(rel, axis=1).astype(np.int64)
