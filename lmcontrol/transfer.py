"""Set-oriented discretization: Ulam transfer matrices and expected costs.

Orientation: every matrix here is **row-stochastic, row i = from box i**, as in the paper:
``P[a][i, j]`` is the probability that a point of box D_i lands in box D_j under control u^a.
(GAIO.jl stores the transpose.) The Perron-Frobenius operator acts on measures as ``mu' P``.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from ._io import atomic_open
from .errors import InputError, ModelFileError
from .partition import EXIT_RULES, BoxGrid
from .systems.base import ControlledSystem

__all__ = ["TransferModel", "discretize"]

_FORMAT = "lmcontrol.TransferModel"
_FORMAT_VERSION = 1
#: Rows of P may sum above one by at most this much (rounding of sample fractions).
ROW_SUM_TOL = 1e-9


@dataclass
class TransferModel:
    """The discretized controlled Perron-Frobenius data of the paper's section 4.

    Attributes
    ----------
    P
        List of M ``scipy.sparse.csr_matrix`` of shape (N, N): ``P[a] = sum_l v^l P_{a,l}``, the
        paper's P_{T_a}. Row-stochastic (rows may sum below one where mass exits the domain).
    G
        ``(M, N)`` expected stage cost: ``G[a, i]`` is the paper's G^a on box D_i.
    target
        Sorted box indices of the attractor set D_N (removed in the restricted problem).
    m
        ``(N,)`` positive box measure (the paper's m; Lebesgue by default).
    controls
        ``(M, d)`` control values u^a.
    grid
        The :class:`~lmcontrol.partition.BoxGrid` the model was built on, or None for user data.
    params
        How the model was built (system, boxes, samples, seed, timings, ...).
    P_noise
        Optional ``P_noise[a][l]``, the per-noise-value matrices P_{a,l}.
    """

    P: list[sp.csr_matrix]
    G: np.ndarray
    target: np.ndarray
    m: np.ndarray
    controls: np.ndarray
    grid: BoxGrid | None = None
    params: dict[str, Any] = field(default_factory=dict)
    P_noise: list[list[sp.csr_matrix]] | None = None
    _restricted: tuple | None = field(default=None, init=False, repr=False, compare=False)

    # ------------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        P = self.P
        if isinstance(P, np.ndarray | sp.spmatrix | sp.sparray) and np.ndim(P) == 2:
            P = [P]
        if not isinstance(P, list | tuple) or len(P) == 0:
            raise InputError("P", type(P).__name__,
                             "Give a non-empty list of M square matrices, one per control.",
                             problem="empty control set")
        mats: list[sp.csr_matrix] = []
        for a, Pa in enumerate(P):
            A = sp.csr_matrix(Pa, dtype=float)
            A.sum_duplicates()
            A.eliminate_zeros()
            if A.shape[0] != A.shape[1]:
                raise InputError(f"P[{a}]", A.shape, "Each P[a] must be square (N x N).",
                                 problem="matrix is not square")
            if mats and A.shape != mats[0].shape:
                raise InputError(f"P[{a}]", A.shape,
                                 f"All P[a] must have the shape of P[0], {mats[0].shape}.")
            if not np.all(np.isfinite(A.data)):
                raise InputError(f"P[{a}]", "non-finite entries", "Entries must be finite.")
            if A.data.size and A.data.min() < 0:
                k = int(np.argmin(A.data))
                i = int(np.searchsorted(A.indptr, k, side="right") - 1)
                raise InputError(f"P[{a}]", float(A.data[k]),
                                 f"Transition probabilities must be nonnegative (row {i}, "
                                 f"column {int(A.indices[k])}).", problem="negative entry")
            rows = np.asarray(A.sum(axis=1)).ravel()
            if rows.size and rows.max() > 1 + ROW_SUM_TOL:
                i = int(np.argmax(rows))
                raise InputError(f"P[{a}]", float(rows[i]),
                                 f"Row {i} sums above one; rows are probabilities from box i "
                                 "(row-stochastic, row i = from box i). Transpose a "
                                 "column-stochastic matrix, or normalise the rows.",
                                 problem="row sum above one")
            mats.append(A)
        self.P = mats
        M, N = len(mats), mats[0].shape[0]
        G = np.asarray(self.G, dtype=float)
        if G.ndim == 1 and M == 1:
            G = G[None, :]
        if G.shape != (M, N):
            raise InputError("G", G.shape, f"G must have shape (M, N) = ({M}, {N}).",
                             problem="mismatched shapes")
        if not np.all(np.isfinite(G)):
            a, i = (int(v[0]) for v in np.nonzero(~np.isfinite(G)))
            raise InputError("G", float(G[a, i]),
                             f"Costs must be finite; control {a}, box {i} is not.",
                             problem="non-finite cost")
        if G.min() < 0:
            a, i = np.unravel_index(int(np.argmin(G)), G.shape)
            raise InputError("G", float(G[a, i]),
                             f"Stage costs must be nonnegative (control {a}, box {i}); "
                             "shift the cost by a constant.", problem="negative cost")
        self.G = G
        target = np.asarray(self.target)
        if target.dtype == bool:
            if target.shape != (N,):
                raise InputError("target", target.shape, f"A boolean mask needs shape ({N},).")
            target = np.nonzero(target)[0]
        target = np.unique(np.asarray(target, dtype=np.int64).ravel())
        if target.size == 0:
            raise InputError("target", "[]", "Give at least one target (attractor) box.",
                             problem="empty target")
        if target[0] < 0 or target[-1] >= N:
            raise InputError("target", (int(target[0]), int(target[-1])),
                             f"Target boxes must be indices in 0..{N - 1}.")
        if target.size == N:
            raise InputError("target", f"all {N} boxes",
                             "The target may not cover the whole domain; nothing would be left "
                             "to stabilize.", problem="target covers the whole domain")
        self.target = target
        m = np.ones(N) if self.m is None else np.asarray(self.m, dtype=float).ravel()
        if m.shape != (N,):
            raise InputError("m", m.shape, f"m must have one entry per box, shape ({N},).",
                             problem="mismatched shapes")
        if not np.all(np.isfinite(m)) or m.min() <= 0:
            raise InputError("m", float(m.min()), "The box measure m must be finite and positive.")
        self.m = m
        if self.controls is None:
            controls = np.arange(M, dtype=float)[:, None]
        else:
            controls = np.asarray(self.controls, dtype=float)
            if controls.ndim == 1:
                controls = controls[:, None]
        if controls.ndim != 2 or controls.shape[0] != M:
            raise InputError("controls", controls.shape,
                             f"Give one control value per matrix: {M} rows.",
                             problem="mismatched shapes")
        self.controls = controls
        if self.grid is not None and self.grid.n_boxes != N:
            raise InputError("grid", self.grid.n_boxes, f"The grid must have N = {N} boxes.")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_matrices(
        cls,
        P: Sequence[Any],
        G: np.ndarray,
        target: Sequence[int] | np.ndarray,
        m: np.ndarray | None = None,
        controls: np.ndarray | None = None,
    ) -> TransferModel:
        """Build a model from your own Markov data (row-stochastic, row i = from box i).

        Parameters
        ----------
        P
            M matrices (dense or sparse), each N x N, nonnegative, rows summing to at most one.
        G
            ``(M, N)`` nonnegative costs.
        target
            Target box indices (or a boolean mask of length N).
        m
            Box measure; default all ones.
        controls
            Control values; default ``0..M-1``.
        """
        return cls(list(P), G, target, m, controls, params={"source": "from_matrices"})

    # ------------------------------------------------------------------ derived data
    @property
    def n_boxes(self) -> int:
        """N, the number of boxes."""
        return self.P[0].shape[0]

    @property
    def n_controls(self) -> int:
        """M, the number of controls."""
        return len(self.P)

    @property
    def nontarget(self) -> np.ndarray:
        """Sorted indices of the boxes outside the target (the rows of the restricted P^1)."""
        mask = np.ones(self.n_boxes, dtype=bool)
        mask[self.target] = False
        return np.nonzero(mask)[0]

    def expand(self, values: np.ndarray | None, fill: float = 0.0) -> np.ndarray | None:
        """Values on the non-target boxes (last axis, order of :attr:`nontarget`) on all N boxes.

        Target boxes get ``fill``; None stays None. Works for ``(n,)`` and ``(M, n)`` arrays.
        """
        if values is None:
            return None
        values = np.asarray(values)
        out = np.full((*values.shape[:-1], self.n_boxes), fill, dtype=values.dtype)
        out[..., self.nontarget] = values
        return out

    def restricted(self) -> tuple[list[sp.csr_matrix], np.ndarray, np.ndarray]:
        """``(P1, G1, m1)`` on the non-target boxes: the paper's restricted P^1_a.

        ``P1[a]`` keeps the rows and columns of the non-target boxes (in the order of
        :attr:`nontarget`); mass entering the target leaves the restricted chain.
        """
        if self._restricted is None:
            keep = self.nontarget
            P1 = [Pa[keep][:, keep].tocsr() for Pa in self.P]
            self._restricted = (P1, self.G[:, keep], self.m[keep])
        return self._restricted

    def __repr__(self) -> str:
        nnz = sum(Pa.nnz for Pa in self.P)
        shape = "x".join(map(str, self.grid.shape)) if self.grid is not None else "user data"
        return (f"TransferModel(N={self.n_boxes} boxes [{shape}], M={self.n_controls} controls, "
                f"target={self.target.size} boxes, nnz(P)={nnz})")

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the model to ``path`` (a ``.npz`` file) atomically, with a checksum.

        The file is written to a temporary name in the same folder and renamed over ``path``
        only once complete, so an interrupted save never leaves a half-written model.
        """
        path = Path(path)
        arrays = self._to_arrays()
        arrays["checksum"] = np.frombuffer(_digest(arrays).encode(), dtype=np.uint8)
        with atomic_open(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TransferModel:
        """Read a model written by :meth:`save`; refuse a truncated or corrupted file."""
        path = Path(path)
        if not path.is_file():
            raise ModelFileError(f"no model file at {str(path)!r}")
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
        except (zipfile.BadZipFile, ValueError, EOFError, OSError, KeyError) as e:
            raise ModelFileError(
                f"{str(path)!r} is not a readable lmcontrol model (truncated or corrupted?): {e}"
            ) from e
        if "format" not in arrays or "checksum" not in arrays:
            raise ModelFileError(f"{str(path)!r} is not an lmcontrol model file")
        if bytes(arrays["format"]).decode(errors="replace") != _FORMAT:
            raise ModelFileError(f"{str(path)!r} is not an lmcontrol model file")
        stored = bytes(arrays.pop("checksum")).decode(errors="replace")
        if _digest(arrays) != stored:
            raise ModelFileError(f"{str(path)!r} is corrupted: its checksum does not match")
        version = int(arrays["version"])
        if version > _FORMAT_VERSION:
            raise ModelFileError(
                f"{str(path)!r} has format version {version}; this lmcontrol reads up to "
                f"{_FORMAT_VERSION}: upgrade lmcontrol"
            )
        return cls._from_arrays(arrays)

    def _to_arrays(self) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {
            "format": np.frombuffer(_FORMAT.encode(), dtype=np.uint8),
            "version": np.asarray(_FORMAT_VERSION),
            "N": np.asarray(self.n_boxes),
            "M": np.asarray(self.n_controls),
            "G": self.G,
            "target": self.target,
            "m": self.m,
            "controls": self.controls,
            "params": np.frombuffer(json.dumps(_jsonable(self.params)).encode(), dtype=np.uint8),
        }
        for a, Pa in enumerate(self.P):
            out[f"P{a}_data"], out[f"P{a}_indices"], out[f"P{a}_indptr"] = (
                Pa.data, Pa.indices, Pa.indptr)
        if self.P_noise is not None:
            out["L"] = np.asarray(len(self.P_noise[0]))
            for a, row in enumerate(self.P_noise):
                for l, Pal in enumerate(row):
                    key = f"Pn{a}_{l}"
                    out[f"{key}_data"], out[f"{key}_indices"], out[f"{key}_indptr"] = (
                        Pal.data, Pal.indices, Pal.indptr)
        if self.grid is not None:
            out["grid_lower"] = self.grid.lower
            out["grid_upper"] = self.grid.upper
            out["grid_shape"] = np.asarray(self.grid.shape)
            out["grid_periodic"] = self.grid.periodic
        return out

    @classmethod
    def _from_arrays(cls, d: dict[str, np.ndarray]) -> TransferModel:
        N, M = int(d["N"]), int(d["M"])

        def mat(key: str) -> sp.csr_matrix:
            return sp.csr_matrix((d[f"{key}_data"], d[f"{key}_indices"], d[f"{key}_indptr"]),
                                 shape=(N, N))

        P = [mat(f"P{a}") for a in range(M)]
        P_noise = None
        if "L" in d:
            L = int(d["L"])
            P_noise = [[mat(f"Pn{a}_{l}") for l in range(L)] for a in range(M)]
        grid = None
        if "grid_lower" in d:
            grid = BoxGrid(d["grid_lower"], d["grid_upper"], tuple(int(s) for s in d["grid_shape"]),
                           d["grid_periodic"])
        params = json.loads(bytes(d["params"]).decode())
        return cls(P, d["G"], d["target"], d["m"], d["controls"], grid, params, P_noise)


def _digest(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for key in sorted(arrays):
        arr = np.ascontiguousarray(arrays[key])
        h.update(key.encode())
        h.update(str(arr.dtype).encode())
        h.update(str(arr.shape).encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    return repr(obj)


# ====================================================================== discretize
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
        The :class:`~lmcontrol.systems.ControlledSystem`.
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
    if exit not in EXIT_RULES:
        raise InputError("exit", exit, f"Use one of {EXIT_RULES}.")
    dom = system.domain
    shape = (boxes,) * dom.dim if np.ndim(boxes) == 0 else tuple(boxes)  # type: ignore[arg-type]
    if len(shape) != dom.dim:
        raise InputError("boxes", boxes, f"Give {dom.dim} box counts, one per dimension.")
    grid = BoxGrid(dom.lower, dom.upper, shape, dom.periodic)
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
        target_idx = np.asarray(target)
    if isinstance(measure, str):
        if measure != "lebesgue":
            raise InputError("measure", measure, "Use 'lebesgue' or pass an (N,) array.")
        m = grid.volumes()
    else:
        m = np.asarray(measure, dtype=float)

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
        "build_seconds": elapsed,
    }
    return TransferModel(P, G, target_idx, m, system.controls, grid, params, P_noise)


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
