"""Set-oriented (Ulam) discretization: transfer matrices and expected costs of a system.

For every control u^a and noise value xi^l the map is applied to the sample points of every box;
``P_{a,l}[i, j]`` is the fraction of box i's points that land in box j (row-stochastic, row i =
from box i, the paper's orientation) and ``P[a] = sum_l v^l P_{a,l}``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..validation import check_bool, check_choice, check_radius, check_seed
from .budget import check_build, estimate_build, samples_count
from .grid import BoxGrid, check_exit
from .systems.base import ControlledSystem
from .transfer import TransferModel

__all__ = ["discretize"]


def discretize(
    system: ControlledSystem,
    boxes: int | Sequence[int] = (70, 70),
    samples_per_box: int | Sequence[int] = 10,
    seed: int | None = 0,
    *,
    sampling: str = "random",
    exit: str = "saturate",
    target: Sequence[int] | np.ndarray | None = None,
    target_radius: float | Sequence[float] | None = None,
    measure: str | np.ndarray = "lebesgue",
    keep_noise_matrices: bool = False,
    quiet: bool = False,
) -> TransferModel:
    """Ulam discretization of a stochastic controlled system (the paper's section 4).

    For every control u^a and noise value xi^l the map is applied to ``samples_per_box`` sample
    points of every box; ``P_{a,l}[i, j]`` is the fraction of box i's points that land in box
    j, and ``P[a] = sum_l v^l P_{a,l}``. ``G[a, i]`` is the stage cost averaged over box i's
    samples and the noise. All sample points of one control are mapped in one vectorized call.

    Parameters
    ----------
    system
        The :class:`~lmcontrol.model.systems.ControlledSystem`.
    boxes
        Boxes per dimension (an int is used for every dimension).
    samples_per_box
        Sample points per box (see :meth:`BoxGrid.sample_points`).
    seed
        Seed of the random sample points.
    sampling
        ``"random"`` (seeded uniform) or ``"grid"`` (regular sub-grid).
    exit
        Rule for images beyond a non-periodic bound: ``"saturate"`` (default: onto the boundary
        box) or ``"exit"`` (the mass leaves the domain, so rows sum below one; note that in the
        LPs mass that leaves costs nothing more, like mass reaching the target).
    target
        Explicit target box indices; default: the boxes meeting ``equilibrium +- target_radius``
        (with no radius, the boxes whose closure contains the equilibrium).
    target_radius
        Half-widths of the target neighbourhood of the equilibrium.
    measure
        ``"lebesgue"`` (box volumes) or an ``(N,)`` array of positive weights m.
    keep_noise_matrices
        Also keep the per-noise matrices P_{a,l} in ``model.P_noise``.
    quiet
        Turn the progress bar (shown on builds longer than a second) off.
    """
    if not isinstance(system, ControlledSystem):
        raise InputError("system", type(system).__name__, "Pass an lmcontrol ControlledSystem.")
    check_exit(exit)
    check_choice("sampling", sampling, ("random", "grid"))
    seed = check_seed(seed)
    keep_noise_matrices = check_bool("keep_noise_matrices", keep_noise_matrices)
    quiet = check_bool("quiet", quiet)
    dom = system.domain
    if isinstance(boxes, int | np.integer) and not isinstance(boxes, bool | np.bool_):
        shape: tuple = (boxes,) * dom.dim
    elif isinstance(boxes, tuple | list):
        shape = tuple(boxes)
    else:
        raise InputError("boxes", boxes, f"Give a positive integer or {dom.dim} positive "
                         "integers, one box count per dimension.", problem="not integers")
    check_radius(target_radius, dom.dim)
    grid = BoxGrid.from_domain(dom, shape)
    check_build(estimate_build(grid.n_boxes, samples_count(samples_per_box, sampling), dom.dim,
                               system.n_controls, system.noise.n_values, system.noise.dim,
                               keep_noise_matrices))  # refuse before allocating
    N = grid.n_boxes
    pts = grid.sample_points(samples_per_box, sampling, seed)  # (N, S, q)
    S = pts.shape[1]
    X = pts.reshape(N * S, dom.dim)
    noise = system.noise
    L = noise.n_values
    XL = np.tile(X, (L, 1))  # (L*N*S, q): noise value l is block l
    XiL = np.repeat(noise.values, N * S, axis=0)
    rows = np.tile(np.repeat(np.arange(N), S), L)
    # sum the noise probabilities of the points first and divide by S once, so that counts
    # stay exact (ten points of weight 1/10 would not sum to exactly one)
    weights = np.repeat(noise.probs, N * S)

    if target is None:
        target_idx = grid.target_boxes(system.equilibrium, target_radius)
    else:
        target_idx = TransferModel._check_target(target, N)
    if isinstance(measure, str):
        if measure != "lebesgue":
            raise InputError("measure", measure, "Use 'lebesgue' or pass an (N,) array.")
        m = grid.volumes()
    else:
        m = measure  # validated by TransferModel

    from tqdm.auto import tqdm

    M = system.n_controls
    P: list[sp.csr_matrix] = []
    P_noise: list[list[sp.csr_matrix]] | None = [] if keep_noise_matrices else None
    G = np.empty((M, N))
    t0 = time.perf_counter()
    bar = tqdm(total=M, desc="Ulam matrices", unit="control", disable=quiet, delay=1.0,
               leave=False)
    try:
        for a in range(M):
            u = np.broadcast_to(system.controls[a], (XL.shape[0], system.control_dim))
            Y = np.asarray(system.step(XL, u, XiL), dtype=float)
            if Y.shape != XL.shape:
                raise InputError("system.step", Y.shape,
                                 f"step must return an array of shape (n, {dom.dim}).")
            _check_finite(Y, "image", a, rows, noise.values, grid)
            cost = np.asarray(system.cost(XL, u, XiL), dtype=float).reshape(-1)
            _check_finite(cost, "cost", a, rows, noise.values, grid)
            G[a] = np.bincount(rows, weights=weights * cost, minlength=N) / S
            cols = grid.index(Y, exit=exit)
            keep = cols >= 0
            Pa = sp.coo_matrix((weights[keep], (rows[keep], cols[keep])), shape=(N, N)).tocsr()
            Pa.data /= S
            P.append(Pa)
            if P_noise is not None:
                block = N * S
                row_l = []
                for l in range(L):
                    sl = slice(l * block, (l + 1) * block)
                    k = keep[sl]
                    Pal = sp.coo_matrix(
                        (np.ones(k.sum()), (rows[sl][k], cols[sl][k])), shape=(N, N)
                    ).tocsr()
                    Pal.data /= S
                    row_l.append(Pal)
                P_noise.append(row_l)
            bar.update(1)
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0
    params = {
        "system": system.name,
        "system_params": system.params,
        "boxes": list(shape),
        "samples_per_box": int(S),
        "sampling": sampling,
        "seed": seed,
        "exit": exit,
        "target_radius": target_radius,
        "noise": noise.name,
        "noise_values": noise.values,
        "noise_probs": noise.probs,
        "equilibrium": system.equilibrium,
        "map_evaluations": int(M * L * N * S),
        "control_names": list(system.control_names or ()),
        "control_units": list(system.control_units or ()),
        "dt": system.dt,
    }
    return TransferModel(tuple(P), G, target_idx, m, system.controls, grid, params,
                         None if P_noise is None else tuple(tuple(r) for r in P_noise),
                         build_seconds=elapsed, system=system)


def _check_finite(values: np.ndarray, what: str, a: int, rows: np.ndarray,
                  noise_values: np.ndarray, grid: BoxGrid) -> None:
    flat = values.reshape(values.shape[0], -1)
    ok = np.all(np.isfinite(flat), axis=1)
    if ok.all():
        return
    k = int(np.argmin(ok))
    box = int(rows[k])
    l = k // (rows.size // noise_values.shape[0])
    centre = np.array2string(grid.centers([box])[0], precision=4)
    raise InputError(
        f"system.{'step' if what == 'image' else 'cost'}",
        flat[k].tolist(),
        f"The {what} is not finite for control {a}, noise value {l} "
        f"(xi = {noise_values[l].tolist()}), box {box} (centre {centre}). Check the map for "
        "overflow or division by zero on the domain, or shrink the domain.",
        problem=f"non-finite {what}",
    )
