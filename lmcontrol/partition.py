"""Box partitions of a compact box domain (the paper's partition X_N = {D_1, ..., D_N}).

Boxes are numbered ``0..N-1`` in C (row-major) order of their multi-index: the last dimension
varies fastest. Periodic dimensions wrap; images that leave a non-periodic dimension are handled
by the rule ``exit`` (see :meth:`BoxGrid.index`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError

__all__ = ["BoxGrid", "EXIT_RULES"]

#: Rules for points outside a non-periodic dimension of the domain.
#: ``"saturate"`` clips the point onto the boundary box (mass stays in the domain);
#: ``"exit"`` gives index -1: that mass leaves the domain, so the Ulam row sums drop below one.
EXIT_RULES = ("saturate", "exit")


@dataclass(frozen=True, eq=False)
class BoxGrid:
    """A regular grid of boxes over ``[lower, upper]`` with ``shape[k]`` boxes along dimension k.

    Parameters
    ----------
    lower, upper
        Bounds of the domain, one entry per dimension, ``lower < upper``.
    shape
        Number of boxes per dimension (positive integers).
    periodic
        Which dimensions wrap around (e.g. an angle on ``[-pi, pi)``).
    """

    lower: np.ndarray
    upper: np.ndarray
    shape: tuple[int, ...]
    periodic: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        lower = np.atleast_1d(np.asarray(self.lower, dtype=float))
        upper = np.atleast_1d(np.asarray(self.upper, dtype=float))
        if lower.ndim != 1 or lower.shape != upper.shape:
            raise InputError(
                "lower/upper", (lower.shape, upper.shape),
                "Give one lower and one upper bound per dimension, as 1-d arrays of equal length.",
            )
        if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
            raise InputError("lower/upper", (lower, upper), "Bounds must be finite numbers.")
        bad = np.nonzero(lower >= upper)[0]
        if bad.size:
            k = int(bad[0])
            raise InputError(
                "lower/upper", (float(lower[k]), float(upper[k])),
                f"Each lower bound must be below its upper bound; dimension {k} is not.",
                problem="lower bound >= upper bound",
            )
        shape = tuple(int(s) for s in np.atleast_1d(self.shape))
        if len(shape) != lower.size or any(s < 1 for s in shape) or not all(
            float(s) == float(t) for s, t in zip(shape, np.atleast_1d(self.shape), strict=True)
        ):
            raise InputError(
                "boxes", self.shape,
                f"Give {lower.size} positive integers, one box count per dimension.",
            )
        periodic = (
            np.zeros(lower.size, dtype=bool)
            if self.periodic is None
            else np.atleast_1d(np.asarray(self.periodic, dtype=bool))
        )
        if periodic.shape != lower.shape:
            raise InputError(
                "periodic", self.periodic, f"Give {lower.size} booleans, one per dimension."
            )
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "periodic", periodic)
        for arr in (lower, upper, periodic):
            arr.setflags(write=False)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, BoxGrid):
            return NotImplemented
        return (self.shape == other.shape and np.array_equal(self.lower, other.lower)
                and np.array_equal(self.upper, other.upper)
                and np.array_equal(self.periodic, other.periodic))

    def __hash__(self) -> int:
        return hash((self.shape, self.lower.tobytes(), self.upper.tobytes(),
                     self.periodic.tobytes()))

    # ------------------------------------------------------------------ geometry
    @property
    def dim(self) -> int:
        """Dimension q of the state space."""
        return self.lower.size

    @property
    def n_boxes(self) -> int:
        """Number of boxes N."""
        return int(np.prod(self.shape))

    @property
    def widths(self) -> np.ndarray:
        """Edge lengths of one box, per dimension."""
        return (self.upper - self.lower) / np.asarray(self.shape, dtype=float)

    @property
    def box_volume(self) -> float:
        """Lebesgue measure of one box."""
        return float(np.prod(self.widths))

    def volumes(self) -> np.ndarray:
        """Lebesgue measure m(D_i) of every box, shape ``(N,)``."""
        return np.full(self.n_boxes, self.box_volume)

    def multi_index(self, flat: np.ndarray) -> np.ndarray:
        """Multi-indices, shape ``(n, q)``, of flat box indices."""
        return np.stack(np.unravel_index(np.asarray(flat), self.shape), axis=-1)

    def flat_index(self, multi: np.ndarray) -> np.ndarray:
        """Flat box indices of multi-indices of shape ``(n, q)``."""
        multi = np.asarray(multi)
        return np.ravel_multi_index(tuple(multi.T), self.shape)

    def centers(self, boxes: np.ndarray | None = None) -> np.ndarray:
        """Centres of the boxes (all boxes by default), shape ``(n, q)``."""
        flat = np.arange(self.n_boxes) if boxes is None else np.asarray(boxes)
        return self.lower + (self.multi_index(flat) + 0.5) * self.widths

    def box_bounds(self, box: int) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corner of one box."""
        lo = self.lower + self.multi_index(np.asarray([box]))[0] * self.widths
        return lo, lo + self.widths

    def wrap(self, points: np.ndarray) -> np.ndarray:
        """Map periodic coordinates back into ``[lower, upper)``; other coordinates unchanged."""
        pts = np.array(points, dtype=float, copy=True)
        if self.periodic.any():
            k = self.periodic
            span = self.upper[k] - self.lower[k]
            pts[..., k] = self.lower[k] + np.mod(pts[..., k] - self.lower[k], span)
        return pts

    def index(self, points: np.ndarray, exit: str = "saturate") -> np.ndarray:
        """Flat index of the box holding each point (vectorized).

        Parameters
        ----------
        points
            Array of shape ``(n, q)``.
        exit
            Rule for points beyond a non-periodic bound: ``"saturate"`` assigns the boundary box,
            ``"exit"`` returns -1. Periodic coordinates always wrap.

        Returns
        -------
        numpy.ndarray
            Integer array of shape ``(n,)``. Non-finite points give -1 under either rule.
        """
        if exit not in EXIT_RULES:
            raise InputError("exit", exit, f"Use one of {EXIT_RULES}.")
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != self.dim:
            raise InputError("points", pts, f"Pass an array of shape (n, {self.dim}).")
        pts = self.wrap(pts)
        shape = np.asarray(self.shape)
        raw = np.floor((pts - self.lower) / self.widths)
        finite = np.all(np.isfinite(raw), axis=1)
        raw = np.where(np.isfinite(raw), raw, 0.0)
        # Periodic coordinates equal to `upper` after rounding land in the first box.
        raw = np.where(self.periodic, np.mod(raw, shape), raw)
        outside = np.any((raw < 0) | (raw >= shape), axis=1)
        idx = np.clip(raw, 0, shape - 1).astype(np.int64)
        flat = np.ravel_multi_index(tuple(idx.T), self.shape).astype(np.int64)
        bad = ~finite
        if exit == "exit":
            bad = bad | outside
        flat[bad] = -1
        return flat

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether each point lies in the domain (periodic coordinates always do)."""
        pts = np.asarray(points, dtype=float)
        inside = (pts >= self.lower) & (pts <= self.upper)
        return np.all(inside | self.periodic, axis=1)

    # ------------------------------------------------------------------ boxes meeting sets
    def boxes_meeting(self, lower: Sequence[float], upper: Sequence[float]) -> np.ndarray:
        """Boxes whose closure meets the closed box ``[lower, upper]`` (sorted flat indices).

        A point (``lower == upper``) selects the boxes whose closure contains it, e.g. the 4
        boxes meeting at a grid vertex in 2-d. Periodic dimensions wrap.
        """
        lo = np.atleast_1d(np.asarray(lower, dtype=float))
        hi = np.atleast_1d(np.asarray(upper, dtype=float))
        if lo.shape != (self.dim,) or hi.shape != (self.dim,) or np.any(lo > hi):
            raise InputError(
                "neighbourhood", (lo, hi),
                f"Give lower <= upper corners with {self.dim} coordinates each.",
            )
        tol = 1e-9 * self.widths
        per_dim = []
        for k in range(self.dim):
            n, w, a = self.shape[k], self.widths[k], self.lower[k]
            i = np.arange(n)
            left, right = a + i * w, a + (i + 1) * w
            if self.periodic[k] and hi[k] - lo[k] < self.upper[k] - a:
                span = self.upper[k] - a
                # shift the interval so that it starts inside [a, a + span)
                s = a + np.mod(lo[k] - a, span)
                e = s + (hi[k] - lo[k])
                hit = (right >= s - tol[k]) & (left <= e + tol[k])
                # the interval may run past the top and wrap to the bottom
                hit |= (right + span >= s - tol[k]) & (left + span <= e + tol[k])
                # or touch the bottom boundary, which equals the top one
                hit |= (right - span >= s - tol[k]) & (left - span <= e + tol[k])
            elif self.periodic[k]:
                hit = np.ones(n, dtype=bool)
            else:
                hit = (right >= lo[k] - tol[k]) & (left <= hi[k] + tol[k])
            per_dim.append(np.nonzero(hit)[0])
        mesh = np.meshgrid(*per_dim, indexing="ij")
        multi = np.stack([m.ravel() for m in mesh], axis=-1)
        if multi.size == 0:
            return np.zeros(0, dtype=np.int64)
        return np.unique(self.flat_index(multi)).astype(np.int64)

    def target_boxes(
        self, equilibrium: Sequence[float], radius: float | Sequence[float] | None = None
    ) -> np.ndarray:
        """The target set D_N: boxes meeting the neighbourhood ``equilibrium +- radius``.

        With ``radius=None`` these are the boxes whose closure contains the equilibrium.
        """
        x0 = np.atleast_1d(np.asarray(equilibrium, dtype=float))
        if x0.shape != (self.dim,):
            raise InputError("equilibrium", x0, f"Give {self.dim} coordinates.")
        r = np.zeros(self.dim) if radius is None else np.broadcast_to(
            np.asarray(radius, dtype=float), (self.dim,)
        )
        if np.any(r < 0) or not np.all(np.isfinite(r)):
            raise InputError("target_radius", radius, "Give a finite, nonnegative radius.")
        return self.boxes_meeting(x0 - r, x0 + r)

    # ------------------------------------------------------------------ sample points
    def sample_points(
        self, samples_per_box: int | Sequence[int], method: str = "random", seed: int | None = 0
    ) -> np.ndarray:
        """Sample points in every box, shape ``(N, S, q)`` (box-major).

        Parameters
        ----------
        samples_per_box
            ``S`` for ``method="random"``; for ``method="grid"`` either a per-dimension tuple
            or an integer that is a perfect q-th power (e.g. 9 = 3 x 3 in 2-d).
        method
            ``"random"``: seeded uniform points; ``"grid"``: a regular sub-grid of cell centres.
        seed
            Seed of :func:`numpy.random.default_rng` for ``"random"``.
        """
        w = self.widths
        if method == "random":
            s = _positive_int("samples_per_box", samples_per_box)
            rng = np.random.default_rng(seed)
            unit = rng.random((self.n_boxes, s, self.dim))
        elif method == "grid":
            counts = _grid_counts(samples_per_box, self.dim)
            axes = [(np.arange(c) + 0.5) / c for c in counts]
            mesh = np.meshgrid(*axes, indexing="ij")
            sub = np.stack([m.ravel() for m in mesh], axis=-1)  # (S, q)
            unit = np.broadcast_to(sub, (self.n_boxes, *sub.shape))
        else:
            raise InputError("sampling", method, "Use 'random' or 'grid'.")
        corners = self.lower + self.multi_index(np.arange(self.n_boxes)) * w
        return corners[:, None, :] + unit * w


def _positive_int(name: str, value: object) -> int:
    try:
        v = int(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(name, value, "Give a positive integer.") from None
    if v < 1 or v != value:
        raise InputError(name, value, "Give a positive integer.")
    return v


def _grid_counts(samples_per_box: int | Sequence[int], dim: int) -> tuple[int, ...]:
    if np.ndim(samples_per_box) == 1:
        counts = tuple(_positive_int("samples_per_box", c) for c in samples_per_box)  # type: ignore[union-attr]
        if len(counts) != dim:
            raise InputError("samples_per_box", samples_per_box, f"Give {dim} counts.")
        return counts
    s = _positive_int("samples_per_box", samples_per_box)
    k = round(s ** (1.0 / dim))
    if k**dim != s:
        raise InputError(
            "samples_per_box", s,
            f"With sampling='grid' give a perfect {dim}-th power (e.g. {max(k, 1) ** dim} or "
            f"{(k + 1) ** dim}) or a tuple of {dim} per-dimension counts.",
        )
    return (k,) * dim
