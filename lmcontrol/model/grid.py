"""The state space and its box partition (the paper's partition X_N = {D_1, ..., D_N}).

:class:`Domain` is the compact box ``[lower, upper]`` of R^q with its periodic dimensions and
the names and units of its coordinates (which plots and reports use). :class:`BoxGrid` is a
regular partition of a domain. Boxes are numbered ``0..N-1`` in C (row-major) order of their
multi-index: the last dimension varies fastest. Periodic dimensions wrap; images that leave a
non-periodic dimension are handled by an exit rule (:data:`EXIT_RULES`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..io.container import text_array
from ..validation import check_int, check_radius, check_seed

__all__ = ["Domain", "BoxGrid", "EXIT_RULES", "check_exit"]

#: Rules for points outside a non-periodic dimension of the domain.
#: ``"saturate"`` clips the point onto the boundary (mass stays in the domain);
#: ``"exit"``: the point leaves the domain (index -1; the Ulam row sums drop below one, and a
#: simulated state is lost).
EXIT_RULES = ("saturate", "exit")


def check_exit(exit: object) -> str:
    """Validate an exit rule (one of :data:`EXIT_RULES`)."""
    if not isinstance(exit, str) or exit not in EXIT_RULES:
        raise InputError("exit", exit, f"Use one of {EXIT_RULES}: 'saturate' keeps points on "
                         "the domain's boundary, 'exit' lets them leave.")
    return exit


def _bounds(lower: object, upper: object, what: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        lo = np.atleast_1d(np.asarray(lower, dtype=float))
        hi = np.atleast_1d(np.asarray(upper, dtype=float))
    except (TypeError, ValueError):
        raise InputError(what, (lower, upper), "Give lower and upper bounds as sequences of "
                         "numbers.") from None
    if lo.ndim != 1 or lo.shape != hi.shape or lo.size == 0:
        raise InputError(what, (lo.shape, hi.shape),
                         "Give one lower and one upper bound per dimension, as 1-d arrays of "
                         "equal length.")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise InputError(what, (lo, hi), "Bounds must be finite numbers.")
    bad = np.nonzero(~(lo < hi))[0]
    if bad.size:
        k = int(bad[0])
        raise InputError(what, (float(lo[k]), float(hi[k])),
                         f"Each lower bound must be below its upper bound; dimension {k} is "
                         "not.", problem="lower bound >= upper bound")
    return lo, hi


def _labels(value: object, q: int, what: str, default: Sequence[str]) -> tuple[str, ...]:
    if value is None:
        return tuple(default)
    if isinstance(value, str) or not isinstance(value, Sequence) or len(value) != q or not all(
            isinstance(v, str) for v in value):
        raise InputError(what, value, f"Give {q} strings, one per dimension.")
    return tuple(value)


@dataclass(frozen=True, eq=False, init=False)
class Domain:
    """A compact box ``[lower, upper]`` of R^q; ``periodic[k]`` marks wrapping dimensions.

    Parameters
    ----------
    lower, upper
        Bounds, one per dimension, ``lower < upper``.
    periodic
        Which dimensions wrap around (e.g. an angle on ``[-pi, pi)``); default none.
    names
        Coordinate names for plots and reports (default ``x0, x1, ...``).
    units
        Coordinate units (default ``""``: dimensionless).
    """

    # the constructor takes sequences and None defaults; the fields hold the validated,
    # read-only values (hence init=False and the explicit __init__)
    lower: np.ndarray
    upper: np.ndarray
    periodic: np.ndarray
    names: tuple[str, ...]
    units: tuple[str, ...]

    def __init__(self, lower: np.ndarray | Sequence[float], upper: np.ndarray | Sequence[float],
                 periodic: np.ndarray | Sequence[bool] | None = None,
                 names: Sequence[str] | None = None, units: Sequence[str] | None = None
                 ) -> None:
        lower, upper = _bounds(lower, upper, "domain")
        q = lower.size
        if periodic is None:
            periodic = np.zeros(q, dtype=bool)
        else:
            given = periodic
            periodic = np.atleast_1d(np.asarray(given))
            if periodic.shape != (q,) or periodic.dtype != bool:
                raise InputError("periodic", given, f"Give {q} booleans, one per dimension.")
        names = _labels(names, q, "names", [f"x{k}" for k in range(q)])
        units = _labels(units, q, "units", [""] * q)
        for arr in (lower, upper, periodic):
            arr.setflags(write=False)
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)
        object.__setattr__(self, "periodic", periodic)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "units", units)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Domain):
            return NotImplemented
        return (np.array_equal(self.lower, other.lower) and np.array_equal(self.upper,
                                                                           other.upper)
                and np.array_equal(self.periodic, other.periodic))

    def __hash__(self) -> int:
        return hash((self.lower.tobytes(), self.upper.tobytes(), self.periodic.tobytes()))

    @property
    def dim(self) -> int:
        """Dimension q of the state space."""
        return self.lower.size

    @property
    def span(self) -> np.ndarray:
        """``upper - lower``."""
        return self.upper - self.lower

    def label(self, k: int) -> str:
        """Axis label of coordinate k: ``"name [unit]"`` (just the name without a unit)."""
        unit = self.units[k]
        return f"{self.names[k]} [{unit}]" if unit else self.names[k]

    def wrap(self, points: np.ndarray) -> np.ndarray:
        """Map periodic coordinates back into ``[lower, upper)`` (a copy); others unchanged."""
        pts = np.array(points, dtype=float, copy=True)
        if self.periodic.any():
            k = self.periodic
            pts[..., k] = self.lower[k] + np.mod(pts[..., k] - self.lower[k], self.span[k])
        return pts

    def confine(self, points: np.ndarray) -> np.ndarray:
        """Clip non-periodic coordinates onto ``[lower, upper]`` (in place; returns points)."""
        free = ~self.periodic
        if free.any():
            points[..., free] = np.clip(points[..., free], self.lower[free], self.upper[free])
        return points

    def settle(self, points: np.ndarray, saturate: bool) -> np.ndarray:
        """Put the images of a step back on the domain, in place, and say how each fared.

        Wraps the periodic coordinates (:meth:`wrap`) and, with ``saturate``, clips the others
        (:meth:`confine`). Returns a code per point: 0 on the domain, 1 finite but off the
        domain before clipping, 2 not finite. Compiled (:func:`lmcontrol.kernels.settle`,
        bit for bit the same) where that pays.
        """
        from .. import kernels

        code = kernels.settle(points, self, saturate)
        if code is not None:
            return code
        points[...] = self.wrap(points)
        finite = np.all(np.isfinite(points), axis=-1)
        code = np.where(finite, np.where(self.contains(points), 0, 1), 2).astype(np.int8)
        if saturate:
            self.confine(points)
        return code

    def difference(self, x: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """``x - x0`` with periodic coordinates taken as the shortest signed difference."""
        e = np.asarray(x, dtype=float) - np.asarray(x0, dtype=float)
        if self.periodic.any():
            k = self.periodic
            e[..., k] = np.mod(e[..., k] + 0.5 * self.span[k], self.span[k]) - 0.5 * self.span[k]
        return e

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether each point lies in the domain (periodic coordinates always do)."""
        pts = np.asarray(points, dtype=float)
        inside = (pts >= self.lower) & (pts <= self.upper)
        return np.all(inside | self.periodic, axis=-1)


def neighbourhood(equilibrium: np.ndarray | Sequence[float],
                  radius: float | Sequence[float] | np.ndarray | None, dim: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``(x0 - r, x0 + r)``: the target neighbourhood of a partition of ``dim`` dimensions
    (``radius=None``: the point itself), validated (the one rule for every partition)."""
    x0 = np.atleast_1d(np.asarray(equilibrium, dtype=float))
    if x0.shape != (dim,):
        raise InputError("equilibrium", x0, f"Give {dim} coordinates.")
    r = check_radius(radius, dim)
    if r is None:
        r = np.zeros(dim)
    return x0 - r, x0 + r


@dataclass(frozen=True, eq=False, init=False)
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
    names, units
        Coordinate names and units (see :class:`Domain`).
    """

    # as in Domain: the constructor takes sequences and None defaults, the fields hold the
    # validated values
    lower: np.ndarray
    upper: np.ndarray
    shape: tuple[int, ...]
    periodic: np.ndarray
    names: tuple[str, ...]
    units: tuple[str, ...]
    domain: Domain = field(init=False, repr=False)

    def __init__(self, lower: np.ndarray | Sequence[float], upper: np.ndarray | Sequence[float],
                 shape: int | Sequence[int] | np.ndarray,
                 periodic: np.ndarray | Sequence[bool] | None = None,
                 names: Sequence[str] | None = None, units: Sequence[str] | None = None
                 ) -> None:
        dom = Domain(lower, upper, periodic, names, units)
        raw = shape
        items: list[object] = (list(raw) if isinstance(raw, tuple | list | np.ndarray)
                               else [raw])
        counts = tuple(int(s) for s in items if isinstance(s, int | np.integer)
                       and not isinstance(s, bool | np.bool_) and s >= 1)
        if len(items) != dom.dim or len(counts) != len(items):
            raise InputError("boxes", raw, f"Give {dom.dim} positive integers, one box count "
                             "per dimension.")
        object.__setattr__(self, "domain", dom)
        object.__setattr__(self, "lower", dom.lower)
        object.__setattr__(self, "upper", dom.upper)
        object.__setattr__(self, "periodic", dom.periodic)
        object.__setattr__(self, "names", dom.names)
        object.__setattr__(self, "units", dom.units)
        object.__setattr__(self, "shape", counts)

    @classmethod
    def from_domain(cls, domain: Domain, shape: Sequence[int]) -> BoxGrid:
        """A grid of ``shape`` boxes over ``domain`` (names and units carried over)."""
        return cls(domain.lower, domain.upper, tuple(shape), domain.periodic, domain.names,
                   domain.units)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, BoxGrid):
            return NotImplemented
        return self.shape == other.shape and self.domain == other.domain

    def __hash__(self) -> int:
        return hash((self.shape, hash(self.domain)))

    # ------------------------------------------------------------------ geometry
    @property
    def dim(self) -> int:
        """Dimension q of the state space."""
        return self.lower.size

    @property
    def n_boxes(self) -> int:
        """Number of boxes N (an exact integer: no int64 overflow for absurd shapes)."""
        return math.prod(self.shape)

    @property
    def widths(self) -> np.ndarray:
        """Edge lengths of one box, per dimension."""
        return (self.upper - self.lower) / np.asarray(self.shape, dtype=float)

    @property
    def box_volume(self) -> float:
        """Lebesgue measure of one box."""
        return float(np.prod(self.widths))

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The grid as the entries of lmcontrol's files (the model and the solution formats
        store it alike): bounds, shape, periodic flags and the coordinates' names and units."""
        labels = json.dumps({"names": list(self.names), "units": list(self.units)},
                            sort_keys=True, separators=(",", ":"))
        return {"grid_lower": np.asarray(self.lower, dtype=float),
                "grid_upper": np.asarray(self.upper, dtype=float),
                "grid_shape": np.asarray(self.shape, dtype=np.int64),
                "grid_periodic": np.asarray(self.periodic, dtype=bool),
                "grid_labels": text_array(labels)}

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

    def centers(self, boxes: np.ndarray | Sequence[int] | None = None) -> np.ndarray:
        """Centres of the boxes (all boxes by default), shape ``(n, q)``."""
        flat = np.arange(self.n_boxes) if boxes is None else np.asarray(boxes)
        return self.lower + (self.multi_index(flat) + 0.5) * self.widths

    def box_bounds(self, box: int) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corner of one box."""
        lo = self.lower + self.multi_index(np.asarray([box]))[0] * self.widths
        return lo, lo + self.widths

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners of every box, two ``(N, q)`` arrays (as :meth:`box_bounds`
        gives them one by one; the :class:`~lmcontrol.model.partition.Partition` interface)."""
        lo = self.lower + self.multi_index(np.arange(self.n_boxes)) * self.widths
        return lo, lo + self.widths

    def wrap(self, points: np.ndarray) -> np.ndarray:
        """Map periodic coordinates back into ``[lower, upper)`` (see :meth:`Domain.wrap`)."""
        return self.domain.wrap(points)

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
        check_exit(exit)
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != self.dim:
            raise InputError("points", pts, f"Pass an array of shape (n, {self.dim}).")
        from .. import kernels

        fast = kernels.box_index(pts, self, exit)  # the same arithmetic, compiled
        if fast is not None:
            return fast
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
        """Whether each point lies in the domain (see :meth:`Domain.contains`)."""
        return self.domain.contains(points)

    # ------------------------------------------------------------------ boxes meeting sets
    def boxes_meeting(self, lower: np.ndarray | Sequence[float],
                      upper: np.ndarray | Sequence[float]) -> np.ndarray:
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
        self, equilibrium: np.ndarray | Sequence[float],
        radius: float | Sequence[float] | np.ndarray | None = None,
    ) -> np.ndarray:
        """The target set D_N: boxes meeting the neighbourhood ``equilibrium +- radius``.

        With ``radius=None`` these are the boxes whose closure contains the equilibrium.
        """
        return self.boxes_meeting(*neighbourhood(equilibrium, radius, self.dim))

    # ------------------------------------------------------------------ sample points
    def sample_points(
        self, samples_per_box: int | Sequence[int], method: str = "random", seed: int | None = 0,
        *, boxes: tuple[int, int] | None = None,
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
        boxes
            ``(lo, hi)``: only the points of boxes ``lo..hi-1``, shape ``(hi - lo, S, q)``, equal
            bit for bit to rows lo..hi-1 of the full array (the generator is advanced past the
            draws of the boxes before lo instead of drawing them), so a distributed build gives
            each worker its boxes' points without the others'.
        """
        N = self.n_boxes
        if boxes is None:
            lo, hi = 0, N
        else:
            try:
                lo, hi = (check_int("boxes", v, minimum=0) for v in boxes)
            except (TypeError, ValueError):
                lo, hi = -1, -1
            if not 0 <= lo <= hi <= N:
                raise InputError("boxes", boxes, f"Give a box range (lo, hi) with 0 <= lo <= "
                                 f"hi <= {N}.")
        w = self.widths
        if method == "random":
            s = check_int("samples_per_box", samples_per_box, minimum=1)
            rng = np.random.default_rng(check_seed(seed))
            _skip(rng, lo * s * self.dim)
            unit = rng.random((hi - lo, s, self.dim))
        elif method == "grid":
            counts = _grid_counts(samples_per_box, self.dim)
            axes = [(np.arange(c) + 0.5) / c for c in counts]
            mesh = np.meshgrid(*axes, indexing="ij")
            sub = np.stack([m.ravel() for m in mesh], axis=-1)  # (S, q)
            unit = np.broadcast_to(sub, (hi - lo, *sub.shape))
        else:
            raise InputError("sampling", method, "Use 'random' or 'grid'.")
        corners = self.lower + self.multi_index(np.arange(lo, hi)) * w
        return corners[:, None, :] + unit * w


def _skip(rng: np.random.Generator, n: int) -> None:
    """Advance ``rng`` past ``n`` float64 draws of :meth:`numpy.random.Generator.random` (one
    64-bit output each) without drawing them where the bit generator can jump."""
    if n <= 0:
        return
    bitgen = rng.bit_generator
    if hasattr(bitgen, "advance"):
        bitgen.advance(n)
        return
    while n > 0:  # pragma: no cover - default_rng's PCG64 can jump
        k = min(n, 1 << 20)
        rng.random(k)
        n -= k


def _grid_counts(samples_per_box: int | Sequence[int], dim: int) -> tuple[int, ...]:
    if not isinstance(samples_per_box, int) and np.ndim(samples_per_box) == 1:
        counts = tuple(check_int("samples_per_box", c, minimum=1) for c in samples_per_box)
        if len(counts) != dim:
            raise InputError("samples_per_box", samples_per_box, f"Give {dim} counts.")
        return counts
    s = check_int("samples_per_box", samples_per_box, minimum=1)
    k = round(s ** (1.0 / dim))
    if k**dim != s:
        raise InputError(
            "samples_per_box", s,
            f"With sampling='grid' give a perfect {dim}-th power (e.g. {max(k, 1) ** dim} or "
            f"{(k + 1) ** dim}) or a tuple of {dim} per-dimension counts.",
        )
    return (k,) * dim
