"""The compiled kernels against the pure-numpy reference: build, simulation, sincos, substeps.

The compiled path must give the numpy path's model: bit for bit for a field of arithmetic
(a user system in 3-d with 2 controls and 2 noise coordinates, periodic and saturated
dimensions, both exit rules, unequal noise probabilities), and within the stated bound on
samples that change box for the pendulum, whose field uses the polynomial ``sincos``.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import lmcontrol as lmc
from lmcontrol import kernels
from lmcontrol.errors import InputError
from lmcontrol.model.grid import BoxGrid, Domain
from lmcontrol.model.substeps import REFERENCE_SUBSTEPS, choose_substeps
from lmcontrol.model.systems import ControlledSystem, RK4Flow, discrete_noise
from lmcontrol.model.ulam import ulam_block

needs_numba = pytest.mark.skipif(not kernels.NUMBA_AVAILABLE, reason="numba is not installed")


def twist_field(x, u, xi, out):
    """A 3-d field of arithmetic only (so both engines must agree bit for bit); the input is
    multiplied by xi[0], so the noise value with xi[0] = 0 erases it."""
    out[0] = 1.0 + 0.3 * x[1] + 0.1 * xi[0] * u[0]
    out[1] = -0.5 * x[1] + 0.2 * x[2] * x[0] + xi[0] * u[1]
    out[2] = 0.4 * x[1] - 0.3 * x[2] * (1.0 + xi[1]) + 0.05 * x[0] * x[0]


def twist_cost(x, u, xi):
    return x[:, 0] ** 2 + x[:, 1] ** 2 + np.sum(u**2, axis=1) + xi[:, 1]


def twist_system(free: tuple[int, ...] = (2,), substeps: int = 3) -> ControlledSystem:
    controls = np.array([[-1.0, 0.5], [0.0, 0.0], [1.0, -0.5], [0.5, 1.5]])
    noise = discrete_noise([[1.0, 0.0], [1.0, 0.5], [0.0, 1.0]], [0.5, 0.3, 0.2])
    return ControlledSystem.from_vector_field(
        twist_field, 0.3, substeps,
        domain=Domain([0.0, -2.0, -2.0], [2 * np.pi, 2.0, 2.0], periodic=[True, False, False]),
        controls=controls, noise=noise, cost=twist_cost, equilibrium=[np.pi, 0.0, 0.0],
        name="twist", control_free_noise=free)


def assert_same_model(a: lmc.TransferModel, b: lmc.TransferModel) -> None:
    for Pa, Pb in zip(a.P, b.P, strict=True):
        assert np.array_equal(Pa.indptr, Pb.indptr)
        assert np.array_equal(Pa.indices, Pb.indices)
        assert np.array_equal(Pa.data, Pb.data)
    assert np.array_equal(a.G, b.G)
    assert np.array_equal(a.target, b.target)


# ----------------------------------------------------------------------------- box index
def _hard_values(b: float, rng: np.random.Generator) -> np.ndarray:
    """Values around the edges of numpy's mod by b: 0, -0, multiples of b and their float
    neighbours, tiny negatives, far away, non-finite."""
    k = np.arange(-5.0, 6.0)
    edges = np.concatenate([k * b, np.nextafter(k * b, np.inf), np.nextafter(k * b, -np.inf)])
    return np.concatenate([edges, [0.0, -0.0, -1e-300, 1e-300, -5e-324, -1e-17, 1e3 * b,
                                   -1e7 * b, np.inf, -np.inf, np.nan],
                           rng.uniform(-3 * b, 3 * b, 4000), rng.uniform(-1e6, 1e6, 1000)])


@needs_numba
def test_compiled_mod_is_numpys_mod_bit_for_bit():
    import numba

    from lmcontrol.kernels import _compiled as nk

    @numba.njit
    def mods(a, b):
        out = np.empty_like(a)
        for i in range(a.size):
            out[i] = nk._pymod(a[i], b)
        return out

    rng = np.random.default_rng(3)
    for b in (2 * np.pi, 1.0, 70.0, 3.0, 0.1):
        a = _hard_values(b, rng)
        with np.errstate(invalid="ignore"):
            got, ref = mods(a, b), np.mod(a, b)
        assert np.array_equal(got, ref, equal_nan=True), b
        fin = np.isfinite(ref)
        assert np.array_equal(np.signbit(got[fin]), np.signbit(ref[fin])), b


@needs_numba
@pytest.mark.parametrize("exit", ["saturate", "exit"])
def test_compiled_box_index_is_the_numpy_index(exit, monkeypatch):
    """BoxGrid.index through the compiled kernel (4096 points or more) equals numpy's, point
    for point: in and out of the domain, on faces and periodic seams, far away, non-finite."""
    grid = BoxGrid.from_domain(Domain([-np.pi, -10.0, 0.0], [np.pi, 10.0, 1.0],
                                      periodic=[True, False, True]), (70, 70, 7))
    rng = np.random.default_rng(4)
    cols = []
    for k in range(3):
        lo, hi = grid.lower[k], grid.upper[k]
        faces = lo + np.arange(grid.shape[k] + 1) * grid.widths[k]
        vals = np.concatenate([_hard_values(hi - lo, rng) + lo, faces,
                               np.nextafter(faces, np.inf), np.nextafter(faces, -np.inf)])
        cols.append(rng.choice(vals, 60_000))
    pts = np.stack(cols, axis=1)
    pts[:4096] = grid.sample_points(1, "random", 5)[:4096, 0]
    import numba  # noqa: F401  (the compiled index waits until numba is imported)

    assert pts.shape[0] >= kernels.COMPILED_INDEX_MIN
    fast = kernels.box_index(pts, grid, exit)
    assert fast is not None
    monkeypatch.setattr(kernels, "NUMBA_AVAILABLE", False)
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(fast, grid.index(pts, exit=exit))


@needs_numba
@pytest.mark.parametrize("saturate", [True, False])
def test_compiled_settle_is_numpys_bit_for_bit(monkeypatch, saturate):
    """Domain.settle (wrap, clip, codes) compiled against numpy on hard points: on and next to
    the faces and the periodic seams, far off, signed zeros, NaN and infinities."""
    dom = Domain([-np.pi, -10.0, 0.0], [np.pi, 10.0, 1.0], periodic=[True, False, True])
    rng = np.random.default_rng(8)
    cols = []
    for k in range(3):
        lo, hi = dom.lower[k], dom.upper[k]
        edges = np.array([lo, hi, lo - (hi - lo), hi + (hi - lo), 0.0, -0.0])
        vals = np.concatenate([_hard_values(hi - lo, rng) + lo, edges, np.nextafter(edges, np.inf),
                               np.nextafter(edges, -np.inf), [np.nan, np.inf, -np.inf, 1e300]])
        cols.append(rng.choice(vals, 50_000))
    pts = np.stack(cols, axis=1)
    import numba  # noqa: F401  (the compiled path waits until numba is imported)

    fast_pts = pts.copy()
    fast = kernels.settle(fast_pts, dom, saturate)
    assert fast is not None
    monkeypatch.setattr(kernels, "NUMBA_AVAILABLE", False)
    ref_pts = pts.copy()
    with np.errstate(invalid="ignore"):
        ref = dom.settle(ref_pts, saturate)
    np.testing.assert_array_equal(fast, ref)
    assert set(np.unique(ref)) == {0, 1, 2}
    ok = ref != 2  # the points of the non-finite ones are unused; the others, bit for bit
    assert np.array_equal(fast_pts[ok].view(np.int64), ref_pts[ok].view(np.int64))
    on = pts[:, 1] == np.clip(pts[:, 1], -10, 10)
    assert np.all(ref[np.isfinite(pts).all(axis=1) & on] == 0)  # periodic ones always fit


# ----------------------------------------------------------------------------- sincos
@needs_numba
def test_sincos_is_within_two_ulp_of_the_c_library():
    from lmcontrol.kernels import _compiled as nk

    rng = np.random.default_rng(0)
    for lo, hi in [(-4.0, 4.0), (-1e4, 1e4), (-5e7, 5e7)]:
        x = rng.uniform(lo, hi, 50_000)
        s, c = nk.sincos_array(x)
        for got, want in ((s, np.sin(x)), (c, np.cos(x))):
            ulp = np.abs(got - want) / np.spacing(np.abs(want))
            assert ulp.max() <= 2.0
    big = np.array([1e9, -3e12, 2.5e15])  # beyond the reduction's range: the C library
    s, c = nk.sincos_array(big)
    assert np.array_equal(s, np.sin(big)) and np.array_equal(c, np.cos(big))
    # numpy's sincos is numpy's sin and cos exactly
    ns, nc = kernels.sincos(big)
    assert np.array_equal(ns, np.sin(big)) and np.array_equal(nc, np.cos(big))


@needs_numba
def test_sincos_near_every_quadrant_edge():
    """The quadrant, read off the bits of a rounding, is right at and next to every multiple
    of pi/4 and at the roundings' half-way points: a wrong quadrant or sign would be an O(1)
    error, while the kernel stays within 2^-52 of the C library everywhere (in ulp, near a zero
    of sin or cos, the reduction's last bits show: there only the absolute error is small)."""
    from lmcontrol.kernels import _compiled as nk

    k = np.arange(-20_000, 20_000, dtype=float)
    edges = np.concatenate([k * (np.pi / 4), (k + 0.5) / nk._TWO_OVER_PI])
    x = np.concatenate([edges, np.nextafter(edges, np.inf), np.nextafter(edges, -np.inf),
                        [0.0, -0.0, 5e-324, -5e-324, 1e-300, -1e-10]])
    s, c = nk.sincos_array(x)
    assert np.abs(s - np.sin(x)).max() <= 2.0**-52
    assert np.abs(c - np.cos(x)).max() <= 2.0**-52
    tiny = np.abs(x) < 1e-8  # sin x = x to the last bit there
    assert np.array_equal(s[tiny], x[tiny]) and np.all(c[tiny] == 1.0)


@needs_numba
def test_sincos_is_odd_and_even_bit_for_bit():
    from lmcontrol.kernels import _compiled as nk

    x = np.random.default_rng(3).uniform(0, 9.9e7, 200_000)
    s, c = nk.sincos_array(x)
    ms, mc = nk.sincos_array(-x)
    assert np.array_equal(ms, -s) and np.array_equal(mc, c)


@needs_numba
def test_kernels_are_compiled_once_with_the_interleave_and_it_is_reset():
    """The kernel a build calls is the one compile_interleaved compiled (no second
    compilation at the call without the option), and LLVM's global option is back at its
    default afterwards: a function compiled next is the same code as in a process that never
    set it (the same number of vector instructions)."""
    import re

    import numba as nb

    from lmcontrol.kernels import _compiled as nk

    def field(x, u, xi, out):
        out[0] = x[1]
        out[1] = -0.5 * x[0] * x[0] * x[1] + u[0] + xi[0]

    sys_ = ControlledSystem.from_vector_field(
        field, 0.1, 2, domain=Domain([-1.0, -1.0], [1.0, 1.0]), controls=[-1.0, 1.0],
        noise=discrete_noise([0.0, 0.1], [0.5, 0.5]), cost=lambda x, u, xi: x[:, 0] ** 2,
        equilibrium=[0.0, 0.0])
    lmc.discretize(sys_, boxes=(6, 6), samples_per_box=3, quiet=True, engine="compiled")
    points = kernels._kernels(field, (2, 1, 1))[1]
    assert len(points.overloads) == 1

    def axpy(a, b):
        for i in range(a.size):
            a[i] = np.sqrt(a[i] * b[i] + 1.0) * a[i]  # too long for LLVM to interleave

    def vector_ops(fn):
        a = np.ones(64)
        fn(a, a)
        return len(re.findall("ymm|xmm", next(iter(fn.inspect_asm().values()))))

    after = vector_ops(nb.njit(axpy))
    with nk.global_compiler_lock:
        nk.llvm.set_option("test", f"{nk._INTERLEAVE_OPTION}={nk.INTERLEAVE}")
        try:
            forced = vector_ops(nb.njit(axpy))
        finally:
            nk.llvm.set_option("test", f"{nk._INTERLEAVE_OPTION}=0")
    assert forced > after  # the option does act, and was not left on


# ----------------------------------------------------------------------------- the build
@needs_numba
@pytest.mark.parametrize("exit", ["saturate", "exit"])
def test_user_system_compiled_build_is_bit_identical(exit):
    sys_ = twist_system()
    kw = dict(boxes=(7, 6, 5), samples_per_box=4, seed=3, exit=exit, quiet=True,
              keep_noise_matrices=True)
    fast = lmc.discretize(sys_, engine="compiled", **kw)
    ref = lmc.discretize(sys_, engine="numpy", **kw)
    assert fast.params["engine"] == "compiled" and ref.params["engine"] == "numpy"
    assert_same_model(fast, ref)
    for ra, rb in zip(fast.P_noise, ref.P_noise, strict=True):
        for A, B in zip(ra, rb, strict=True):
            assert (A != B).nnz == 0
    rows = np.asarray(fast.P[0].sum(axis=1)).ravel()
    if exit == "exit":  # some mass leaves through the saturated faces
        assert rows.min() < 1 - 1e-12
    else:
        np.testing.assert_allclose(rows, 1.0, atol=1e-12)


def test_erased_input_is_integrated_once_without_changing_the_model():
    shared = twist_system(free=(2,))
    plain = twist_system(free=())
    kw = dict(boxes=(6, 5, 5), samples_per_box=3, seed=1, quiet=True, engine="numpy")
    a = lmc.discretize(shared, **kw)
    b = lmc.discretize(plain, **kw)
    assert_same_model(a, b)
    M, L, N, S = 4, 3, 150, 3
    assert a.params["integrations"] == (M * (L - 1) + 1) * N * S
    assert b.params["integrations"] == M * L * N * S
    # a wrong claim (the first value does not erase the input) is refused
    with pytest.raises(InputError, match="control matters"):
        lmc.discretize(twist_system(free=(0,)), **kw)


def test_blocks_of_any_size_give_the_same_model():
    sys_ = twist_system()
    kw = dict(boxes=(5, 4, 4), samples_per_box=3, seed=2, quiet=True)
    one = lmc.discretize(sys_, chunk_samples=10**9, **kw)
    many = lmc.discretize(sys_, chunk_samples=7, **kw)  # 1 box per block
    assert_same_model(one, many)
    # a block of some controls holds the same rows as the whole model
    grid = one.grid
    pts = grid.sample_points(3, "random", 2)
    blk = ulam_block(sys_, grid, pts, 10, 30, controls=[3, 1])
    for k, a in enumerate((3, 1)):
        indptr, indices, data = blk.rows[k]
        sub = one.P[a][10:30]
        assert np.array_equal(indptr, sub.indptr) and np.array_equal(indices, sub.indices)
        assert np.array_equal(data, sub.data)
        assert np.array_equal(blk.G[k], one.G[a, 10:30])


@needs_numba
@pytest.mark.parametrize("noise", ["damping", "erasure"])
def test_pendulum_compiled_build_within_the_stated_bound(noise):
    """The pendulum's images differ from numpy's by a few ulp (sincos): count the samples whose
    image lands in another box (bound: BOX_CHANGE_BOUND of them), and check the models."""
    sys_ = lmc.systems.cart_pendulum(noise=noise, substeps=4)
    grid = BoxGrid.from_domain(sys_.domain, (16, 16))
    pts = grid.sample_points(4, "random", 0)
    flow = sys_.flow
    changed = total = 0
    X = pts.reshape(-1, 2)
    for a in range(sys_.n_controls):
        idx = kernels.image_boxes(flow.vector_field, pts, 0, grid.n_boxes, sys_.controls[a],
                                  sys_.noise.values, flow.dt, flow.substeps, grid, "saturate")
        for l in range(sys_.noise.n_values):
            u = np.broadcast_to(sys_.controls[a], (X.shape[0], 1))
            xi = np.broadcast_to(sys_.noise.values[l], (X.shape[0], 1))
            ref = grid.index(flow(X, u, xi)).reshape(grid.n_boxes, 4)
            changed += int(np.count_nonzero(idx[:, l, :] != ref))
            total += ref.size
    assert changed <= kernels.BOX_CHANGE_BOUND * total
    kw = dict(boxes=(16, 16), samples_per_box=4, seed=0, quiet=True)
    fast = lmc.discretize(sys_, engine="compiled", **kw)
    ref = lmc.discretize(sys_, engine="numpy", **kw)
    if changed == 0:
        assert_same_model(fast, ref)
    else:  # pragma: no cover - each changed sample moves at most 2 entries per control
        moved = sum((A != B).nnz for A, B in zip(fast.P, ref.P, strict=True))
        assert moved <= 2 * changed


@needs_numba
def test_compiled_build_reports_a_non_finite_image():
    def blowup(x, u, xi, out):
        out[0] = np.sqrt(x[0] - 0.5)  # NaN left of 0.5
        out[1] = x[1]

    sys_ = ControlledSystem.from_vector_field(
        blowup, 1.0, 1, domain=Domain([0.0, 0.0], [1.0, 1.0]), controls=[0.0, 1.0],
        noise=lmc.systems.deterministic_noise(), cost=lambda x, u, xi: np.ones(x.shape[0]),
        equilibrium=[0.1, 0.1])
    for engine in ("compiled", "numpy"):
        with np.errstate(invalid="ignore"), pytest.raises(InputError,
                                                           match="image is not finite"):
            lmc.discretize(sys_, boxes=(2, 2), samples_per_box=1, sampling="grid",
                           engine=engine, quiet=True, target=[0])


def test_without_numba_everything_runs_on_numpy(monkeypatch):
    monkeypatch.setattr(kernels, "NUMBA_AVAILABLE", False)
    sys_ = twist_system()
    model = lmc.discretize(sys_, boxes=(4, 4, 3), samples_per_box=2, quiet=True)
    assert model.params["engine"] == "numpy"
    with pytest.raises(InputError, match="compiled engine unavailable"):
        lmc.discretize(sys_, boxes=(4, 4, 3), samples_per_box=2, engine="compiled", quiet=True)
    pol = np.zeros(model.n_boxes, dtype=np.int64)
    sim = lmc.simulate(sys_, model, pol, samples_per_box=1, steps=3, local_controller="zero",
                       quiet=True)
    assert sim.final_states.shape == (model.n_boxes, 3)
    with pytest.raises(InputError, match="compiled engine unavailable"):
        lmc.simulate(sys_, model, pol, samples_per_box=1, steps=1, engine="compiled")


def test_a_system_with_its_own_step_uses_numpy():
    base = lmc.systems.cart_pendulum(noise="none", substeps=2)

    def own(x, u, xi):
        return base.step(x, u, xi)

    mine = ControlledSystem(own, base.domain, base.controls[::4], base.noise, base.cost,
                            base.equilibrium)
    assert mine.flow is None
    m = lmc.discretize(mine, boxes=(6, 6), samples_per_box=2, quiet=True)
    assert m.params["engine"] == "numpy"
    with pytest.raises(InputError, match="compiled engine unavailable"):
        lmc.discretize(mine, boxes=(6, 6), samples_per_box=2, engine="compiled")


# ----------------------------------------------------------------------------- simulation
@needs_numba
def test_compiled_simulation_is_the_numpy_rollout_for_an_arithmetic_field():
    sys_ = twist_system()
    model = lmc.discretize(sys_, boxes=(5, 4, 4), samples_per_box=2, quiet=True)
    pol = np.random.default_rng(0).integers(0, sys_.n_controls, model.n_boxes)
    runs = [lmc.simulate(sys_, model, pol, samples_per_box=3, steps=25, seed=4,
                         local_controller="zero", exit=ex, engine=eng, quiet=True)
            for ex in ("saturate", "exit") for eng in ("compiled", "numpy")]
    for fast, ref in (runs[:2], runs[2:]):
        assert np.array_equal(fast.final_states, ref.final_states)
        assert np.array_equal(fast.trajectories, ref.trajectories)
        assert np.array_equal(fast.lost, ref.lost)
        assert np.array_equal(fast.attracted_over_time, ref.attracted_over_time)
    assert runs[2].lost.any()  # the exit rule loses states: the comparison covers it
    x0 = [1.0, 0.5, -0.5]
    a = lmc.trajectory(sys_, x0, steps=30, policy=pol, model=model, local_controller="zero",
                       engine="compiled")
    b = lmc.trajectory(sys_, x0, steps=30, policy=pol, model=model, local_controller="zero",
                       engine="numpy")
    assert np.array_equal(a, b)


@needs_numba
def test_compiled_pendulum_simulation_agrees_with_numpy():
    sys_ = lmc.systems.cart_pendulum(substeps=4)
    model = lmc.discretize(sys_, boxes=(16, 16), samples_per_box=4, quiet=True)
    sol = lmc.solve(model, gamma=1.05, solver="pi")
    fast = lmc.simulate(sys_, model, sol.policy, samples_per_box=2, steps=30, seed=2,
                        engine="compiled", quiet=True)
    ref = lmc.simulate(sys_, model, sol.policy, samples_per_box=2, steps=30, seed=2,
                       engine="numpy", quiet=True)
    # a few ulp per step (sincos); a state near a switching face may take the other box's
    # control once and then follow another trajectory, so compare state by state
    close = np.all(np.abs(fast.final_states - ref.final_states) <= 1e-9, axis=1)
    assert close.mean() >= 0.98
    assert abs(fast.attracted_fraction - ref.attracted_fraction) <= 0.02


def _array_flow_only(monkeypatch, field, dims) -> None:
    """Make the kernels of ``field`` on ``dims`` run on the array flow alone."""
    monkeypatch.setattr(kernels, "_NO_POINTS", {(kernels.field_digest(field), dims)})


def _flow_points_pair(monkeypatch, field, x, u, xi, dt=0.1, substeps=4):
    """``flow_points`` through the point flow, then through the array flow alone."""
    fast = kernels.flow_points(field, x, u, xi, dt, substeps)
    with monkeypatch.context() as m:
        _array_flow_only(m, field, (x.shape[1], u.shape[1], xi.shape[1]))
        ref = kernels.flow_points(field, x, u, xi, dt, substeps)
    return fast, ref


@needs_numba
@pytest.mark.parametrize("which", ["damping", "erasure", "twist"])
def test_point_flow_is_the_array_flow_bit_for_bit(which, monkeypatch):
    """The point flow (one point at a time, vectorized across points) performs the array
    flow's operations in its order: the same images, the same model."""
    if which == "twist":
        system = twist_system()
    else:
        system = lmc.systems.cart_pendulum(noise=which, substeps=4)
    rng = np.random.default_rng(8)
    n = 5000  # several blocks and a partial one
    lo, hi = system.domain.lower, system.domain.upper
    x = rng.uniform(lo - 0.5, hi + 0.5, (n, system.state_dim))
    u = system.controls[rng.integers(0, system.n_controls, n)]
    xi = system.noise.values[rng.integers(0, system.noise.n_values, n)]
    fast, ref = _flow_points_pair(monkeypatch, system.flow.vector_field, x, u, xi,
                                  system.flow.dt, system.flow.substeps)
    assert np.array_equal(fast, ref)
    model = lmc.discretize(system, boxes=(9,) * system.state_dim, samples_per_box=3,
                           quiet=True, engine="compiled")
    dims = (system.state_dim, system.controls.shape[1], system.noise.dim)
    _array_flow_only(monkeypatch, system.flow.vector_field, dims)
    assert_same_model(model, lmc.discretize(system, boxes=(9,) * system.state_dim,
                                            samples_per_box=3, quiet=True,
                                            engine="compiled"))


@needs_numba
def test_an_angle_beyond_the_polynomial_sends_its_block_to_the_array_flow(monkeypatch):
    """sincos beyond the polynomial's range: the point flow gives NaN, the block is integrated
    again by the array flow, which uses the C library there."""
    field = lmc.systems.cart_pendulum().flow.vector_field
    rng = np.random.default_rng(9)
    x = np.column_stack([rng.uniform(-3, 3, 3000), rng.uniform(-9, 9, 3000)])
    x[1500, 0] = 3e9
    u, xi = np.full((3000, 1), 20.0), np.full((3000, 1), 0.05)
    fast, ref = _flow_points_pair(monkeypatch, field, x, u, xi)
    assert np.all(np.isfinite(fast)) and np.array_equal(fast, ref)


def _quadratic_cost(x, u, xi):
    return np.sum(x**2, axis=1) + np.sum(u**2, axis=1)


def scalar_unfriendly_field(x, u, xi, out):
    """Arithmetic, but written for arrays only (``.shape`` of a coordinate): the compiled path
    must run it on the array flow."""
    ones = np.ones(x[0].shape[0])
    out[0] = x[1] * ones
    out[1] = -0.5 * x[0] + u[0] * ones + xi[0]


@needs_numba
def test_a_field_written_for_arrays_runs_on_the_array_flow(monkeypatch):
    system = ControlledSystem.from_vector_field(
        scalar_unfriendly_field, 0.2, 3, domain=Domain([-2.0, -2.0], [2.0, 2.0]),
        controls=np.array([[-1.0], [0.0], [1.0]]), noise=discrete_noise([[0.0], [0.1]],
                                                                        [0.5, 0.5]),
        cost=_quadratic_cost, equilibrium=[0.0, 0.0], name="array-only field")
    compiled = lmc.discretize(system, boxes=(8, 8), samples_per_box=3, quiet=True,
                              engine="compiled")
    reference = lmc.discretize(system, boxes=(8, 8), samples_per_box=3, quiet=True,
                               engine="numpy")
    assert_same_model(compiled, reference)
    key = (kernels.field_digest(scalar_unfriendly_field), (2, 1, 1))
    assert key in kernels._NO_POINTS


def test_rk4flow_numpy_path_is_rk4_of_the_field():
    flow = RK4Flow(twist_field, 0.3, 5)
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (6, 3))
    u = rng.uniform(-1, 1, (6, 2))
    xi = rng.uniform(0, 1, (6, 2))

    def f(z):
        return flow.derivative(z, u, xi)

    np.testing.assert_array_equal(flow(x, u, xi), lmc.systems.rk4(f, x, 0.3, 5))
    with pytest.raises(InputError, match="substeps"):
        RK4Flow(twist_field, 0.3, 0)
    with pytest.raises(InputError, match="dt"):
        RK4Flow(twist_field, -1.0, 2)


# ----------------------------------------------------------------------------- substeps
def test_substeps_chosen_from_the_tolerance_and_checked_against_dop853():
    sys_ = lmc.systems.cart_pendulum()
    grid = BoxGrid.from_domain(sys_.domain, (70, 70))
    choice = choose_substeps(sys_, grid, tol=1e-3, probes=16, engine="numpy")
    k = choice.substeps
    assert choice.met and choice.errors[k] <= 1e-3
    smaller = [j for j in choice.errors if j < k]
    assert smaller and all(choice.errors[j] > 1e-3 for j in smaller)
    errs = [choice.errors[j] for j in sorted(choice.errors)]
    assert all(e1 > e2 for e1, e2 in zip(errs, errs[1:], strict=False))  # RK4 converges
    # independently: RK4 with k substeps against DOP853 at tight tolerance, on fresh points
    rng = np.random.default_rng(5)
    x = np.column_stack([rng.uniform(-np.pi, np.pi, 12), rng.uniform(-10, 10, 12)])
    u = rng.choice(sys_.controls[:, 0], 12)
    zeta = rng.choice(sys_.noise.values[:, 0], 12)
    flow = sys_.flow.with_substeps(k)
    got = flow(x, u[:, None], zeta[:, None])
    for i in range(12):
        def rhs(t, y, i=i):
            return flow.derivative(y[None, :], u[None, i:i + 1].T, zeta[None, i:i + 1].T)[0]

        ref = solve_ivp(rhs, (0, flow.dt), x[i], method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
        assert np.all(np.abs(got[i] - ref) / grid.widths <= 1e-3)
    # a tighter tolerance needs more substeps; discretize records its choice
    assert choose_substeps(sys_, grid, tol=1e-6, probes=16, engine="numpy").substeps > k
    small = lmc.systems.cart_pendulum(noise="erasure")
    m = lmc.discretize(small, boxes=(6, 6), samples_per_box=2, quiet=True, substeps="auto",
                       substep_tol=1e-2)
    assert m.params["substeps"] == m.params["system_params"]["substeps"]
    assert m.params["substep_choice"]["met"]
    assert REFERENCE_SUBSTEPS >= 64
    with pytest.raises(InputError, match="substeps"):
        lmc.discretize(small, boxes=(6, 6), substeps="fast")


def test_default_substeps_reproduce_the_system():
    sys_ = lmc.systems.cart_pendulum(noise="erasure", substeps=2)
    kw = dict(boxes=(6, 6), samples_per_box=2, quiet=True, engine="numpy")
    assert_same_model(lmc.discretize(sys_, **kw),
                      lmc.discretize(lmc.systems.cart_pendulum(noise="erasure", substeps=7),
                                     substeps=2, **kw))


#: In a fresh numba cache: warmup, then the paper's main job at a small size with a
#: simulation large enough for the compiled box index and wrap, and an adaptive run from a
#: base large enough for the compiled tree descent; prints what warmup compiled and what the
#: job compiled after it.
AFTER_WARMUP = """
import json
import lmcontrol as lmc
import lmcontrol.kernels as k
k.warmup(quiet=True)
warm = sorted({c[0].split("__")[0] for c in k.COMPILATIONS})
n = len(k.COMPILATIONS)
for noise in ("damping", "erasure"):
    system = lmc.systems.cart_pendulum(noise=noise, substeps=2)
    model = lmc.discretize(system, boxes=(24, 24), samples_per_box=2, seed=0, quiet=True)
    sol = lmc.solve(model, gamma=1.05, solver="pi")
    lmc.simulate(system, model, sol.policy, samples_per_box=8, steps=3, seed=1, exit="both",
                 quiet=True)
    lmc.trajectory(system, [2.0, 0.0], steps=3, policy=sol.policy, model=model, seed=1)
lmc.adapt(system, boxes=24, max_boxes=700, samples_per_box=4, seed=0, quiet=True)
print(json.dumps([warm, [c[:2] for c in k.COMPILATIONS[n:]]]))
"""


@needs_numba
def test_warmup_compiles_every_kernel_of_the_paper_job(tmp_path):
    """After :func:`warmup`, the paper's steps (build, solve, simulate, trajectory, for both
    of its fields) and an adaptive run on one of them compile nothing: one specialization per
    kernel, all made ahead."""
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    run = subprocess.run([sys.executable, "-c", AFTER_WARMUP], capture_output=True, text=True,
                         env=env, timeout=900, check=True)
    warm, after = json.loads(run.stdout.strip().splitlines()[-1])
    assert after == []
    assert kernels.COMPILE_NOTICE not in run.stderr  # warmup(quiet=True) compiled silently
    assert {"assemble_rows", "bellman_sweep", "box_index_points", "settle_points",
            "_flow_points_template", "tree_leaf_points", "tree_leaf_sides",
            "tree_locate_points", "tree_locate_sides", "refine_images"} <= set(warm)


def _random_csr_arrays(rng: np.random.Generator, n: int, density: float):
    import scipy.sparse as sp

    A = sp.random(n, n, density=density, random_state=rng, format="csr")
    A.sort_indices()
    return A, (A.indptr.astype(np.uint64), A.indices.astype(np.uint32), A.data)


@needs_numba
@pytest.mark.parametrize("span_entries", [1, 50, 700, 1 << 16])
@pytest.mark.parametrize("threads", [1, 2, 3])
def test_the_sweeps_are_the_same_floats_however_the_rows_are_cut(monkeypatch, span_entries,
                                                                  threads):
    """:func:`kernels.products_sweep` and :func:`kernels.bellman_sweep` cut the rows of their
    blocks into spans by work (:data:`kernels.SPAN_ENTRIES` entries; a span may run across
    two blocks): whatever the cut and the number of threads, every entry is scipy's
    ``c + gamma (B V)`` of its block bit for bit, and the minimum is the first minimizer's."""
    monkeypatch.setattr(kernels, "SPAN_ENTRIES", span_entries)
    monkeypatch.setattr(kernels, "_threads", lambda: threads)
    rng = np.random.default_rng(span_entries + 10 * threads)
    n, M, gamma = 301, 5, 1.07
    mats = [_random_csr_arrays(rng, n, 0.05) for _ in range(M)]
    costs = rng.random((M, n))
    V = rng.random(n)
    outs = kernels.products_sweep([arrays for _, arrays in mats], V, gamma, costs)
    for a, (A, _) in enumerate(mats):
        assert np.array_equal(outs[a], costs[a] + gamma * (A @ V))
    bare = kernels.products_sweep([arrays for _, arrays in mats], V, gamma)
    for a, (A, _) in enumerate(mats):
        assert np.array_equal(bare[a], 0.0 + gamma * (A @ V))
    import scipy.sparse as sp

    # the box-major stack (row j M + a = row j of block a) of bellman_sweep, one control
    stacked = sp.vstack([A for A, _ in mats]).tocsr()
    order = np.arange(M * n).reshape(M, n).T.ravel()
    box_major = stacked[order].tocsr()
    box_major.sort_indices()
    arrays = (box_major.indptr.astype(np.uint64), box_major.indices.astype(np.uint32),
              box_major.data)
    G = costs.T.reshape(1, -1)
    TV, _ = kernels.bellman_sweep(arrays, G, V, gamma)
    assert np.array_equal(TV, G[0] + gamma * (box_major @ V))
    # the control-major stack (row a n + j) with control 3 a copy of control 2 (a tie at every
    # box): each box's minimum of scipy's Q-values and its first minimizer
    blocks = [A for A, _ in mats]
    blocks[3] = blocks[2]
    tied = costs.copy()
    tied[3] = tied[2]
    stacked = sp.vstack(blocks).tocsr()
    stacked.sort_indices()
    Q = tied + gamma * (stacked @ V).reshape(M, n)
    TV, u = kernels.bellman_sweep((stacked.indptr.astype(np.uint64),
                                   stacked.indices.astype(np.uint32), stacked.data), tied, V,
                                  gamma, control_major=True)
    assert np.array_equal(TV, Q.min(axis=0)) and np.array_equal(u, np.argmin(Q, axis=0))
    assert (u != 3).all() and (u == 2).any()


@pytest.mark.skipif(not kernels.NUMBA_AVAILABLE, reason="numba is not installed")
def test_refined_images_follow_their_codes(monkeypatch):
    """:func:`kernels.refine_images` (the tracked images of a refinement, compiled, in spans
    of rows) against a loop written here with :func:`next_side`: each entry of the chosen
    rows is ``o2n`` of it, -1 stays -1, and an entry in a split box goes to the lower or upper
    half its code's next side along the split dimension names, that side dropped, or is -2
    where the code has none left, each sample read from the slot ``slots`` gives (-2 and code
    1 for a negative slot: a point with no image yet); ``moved`` marks the (row, group) with
    an entry in a split box, ``stale`` the rows with a -2, and the rows not chosen are
    untouched."""
    from lmcontrol.model.partition import CODE_SIDES, next_side

    monkeypatch.setattr(kernels, "SPAN_ENTRIES", 64)  # several spans
    rng = np.random.default_rng(4)
    N, K, q, group = 300, 40, 3, 8
    images = rng.integers(-1, N, (N, K)).astype(np.int32)
    left = rng.integers(0, CODE_SIDES + 1, (N, K, q))  # sides left: 0 (none) .. all
    codes = ((1 << left) | (rng.integers(0, 1 << CODE_SIDES, (N, K, q)) & ((1 << left) - 1))
             ).astype(np.uint8)
    split = rng.random(N) < 0.2
    o2n = np.where(split, -1, np.cumsum(~split) - 1)
    dims = np.where(split, rng.integers(0, q, N), -1)
    low = np.where(split, rng.integers(0, 199, N), -1)
    high = np.where(split, low + 1, -1)
    rows = np.sort(rng.choice(np.flatnonzero(~split), 150, replace=False))
    dest = rng.permutation(200)[:150]  # rows of a larger output, any order
    got = np.full((200, K), 7, dtype=np.int32)
    got_codes = np.full((200, K, q), 9, dtype=np.uint8)
    S = 4  # K = 40: ten (control, noise value) groups of four samples
    slots = rng.integers(-1, S, (rows.size, S))  # a sample from any sample, or none (-1)
    moved, stale = kernels.refine_images(images, codes, rows, slots, o2n, (dims, low, high),
                                         group, got, got_codes, dest)
    want = np.full((200, K), 7, dtype=np.int32)
    want_codes = np.full((200, K, q), 9, dtype=np.uint8)
    want_moved = np.zeros((200, K // group), dtype=bool)
    want_stale = np.zeros(200, dtype=bool)
    for r, src in enumerate(rows):
        for c in range(K):
            t = c % S
            if slots[r, t] < 0:
                want[dest[r], c], want_codes[dest[r], c], want_stale[dest[r]] = -2, 1, True
                continue
            e = c - t + slots[r, t]
            v, d = images[src, e], dims[images[src, e]]
            want_codes[dest[r], c] = codes[src, e]
            if v < 0 or o2n[v] >= 0:
                want[dest[r], c] = -1 if v < 0 else o2n[v]
                continue
            side, rest = next_side(codes[src, e, d:d + 1])
            want_moved[dest[r], c // group] = True
            if side[0] < 0:
                want[dest[r], c], want_stale[dest[r]] = -2, True
            else:
                want[dest[r], c] = high[v] if side[0] else low[v]
                want_codes[dest[r], c, d] = rest[0]
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got_codes, want_codes)
    np.testing.assert_array_equal(moved, want_moved)
    np.testing.assert_array_equal(stale, want_stale)
    assert (got == -2).any() and (got == -1).any() and want_moved.any() and not moved.all()
    monkeypatch.setattr(kernels, "NUMBA_AVAILABLE", False)
    assert kernels.refine_images(images, codes, rows, slots, o2n, (dims, low, high), group,
                                 got, got_codes, dest) is None


@pytest.mark.skipif(not kernels.NUMBA_AVAILABLE, reason="numba is not installed")
def test_the_compiled_sides_are_unrolled_for_the_partitions_count():
    """The compiled sides kernel runs its unrolled, branch-free loop for exactly the count
    :meth:`TreePartition.locate` asks for (any other count takes the general loop)."""
    from lmcontrol.model.partition import CODE_SIDES

    assert kernels._numba().UNROLLED_SIDES == CODE_SIDES


def test_next_side_reads_the_codes_locate_writes():
    """:func:`next_side` against the codes' layout (marker 1 above the sides, first side
    highest): drop sides one by one from codes written here, -1 once none is left."""
    from lmcontrol.model.partition import CODE_SIDES, next_side

    rng = np.random.default_rng(0)
    sides = rng.integers(0, 2, (500, CODE_SIDES))
    code = np.ones(500, dtype=np.int64)
    for k in range(CODE_SIDES):
        code = 2 * code + sides[:, k]
    code = code.astype(np.uint8)
    for k in range(CODE_SIDES):
        side, code = next_side(code)
        np.testing.assert_array_equal(side, sides[:, k])
    assert np.all(code == 1)
    side, again = next_side(code)
    assert np.all(side == -1) and np.all(again == 1)


@needs_numba
@pytest.mark.parametrize("threads", [1, 2])
def test_the_compiled_assembly_is_the_reference_assembly_bit_for_bit(monkeypatch, threads):
    """:func:`kernels.assemble` (the rows in parallel, then packed into CSR arrays by a
    second pass) on int64 images and on int32 ones (a tree's tracked images) against the
    numpy reference assembly: the same indptr, columns and values bit for bit, with images
    lost (-1), rows with no image left and unequal noise probabilities."""
    from lmcontrol.model.ulam_block import _numpy_rows

    monkeypatch.setattr(kernels, "_threads", lambda: threads)
    rng = np.random.default_rng(7)
    n, L, S, N = 700, 3, 5, 40
    idx = rng.integers(-1, N, (n, L, S))
    idx[::17] = -1  # rows whose images are all lost
    probs = np.array([0.2, 0.7, 0.1])
    want = _numpy_rows(idx, probs, N)
    for images in (idx, idx.astype(np.int32)):
        got = kernels.assemble(images, probs)
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)
            assert a.dtype == b.dtype
    assert np.all(np.diff(want[0])[::17] == 0) and want[0][-1] > 0
