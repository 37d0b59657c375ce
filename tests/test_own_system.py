"""Your own system, both routes, end to end: a vector field (Van der Pol) and a discrete map
(a double integrator), with the checks that catch the usual mistakes early.

The two routes are checked against each other on a system where RK4 is exact (the double
integrator: its field is nilpotent, so one RK4 step is the exact sampled map), and the
Van der Pol model against the numpy engine and the certificate; the labels of every figure come
from the names and units the user gave.
"""

from __future__ import annotations

import pickle
import threading

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol import kernels, plotting
from lmcontrol.errors import InputError
from lmcontrol.model.systems import ControlledSystem, QuadraticCost

DT = 0.1


def van_der_pol(x, u, xi, out):
    """Van der Pol oscillator pushed by a force ``u + xi`` (the input arrives with noise)."""
    out[0] = x[1]
    out[1] = (1.0 - x[0] * x[0]) * x[1] - x[0] + u[0] + xi[0]


def vdp_system(substeps: int = 4) -> ControlledSystem:
    return ControlledSystem.from_vector_field(
        van_der_pol, dt=DT, substeps=substeps,
        domain=lmc.Domain([-3.0, -4.0], [3.0, 4.0], names=("x", "v"), units=("m", "m/s")),
        controls=np.linspace(-4.0, 4.0, 9),
        noise=lmc.systems.uniform_noise(-0.5, 0.5, n_values=5),
        cost=QuadraticCost(Q=[1.0, 1.0], R=0.1),
        equilibrium=[0.0, 0.0], name="Van der Pol with input noise",
        control_names=("F",), control_units=("N",))


def integrator_step(x, u, xi):
    """The double integrator sampled exactly: acceleration ``u + xi`` held over DT."""
    p, v, a = x[:, 0], x[:, 1], u[:, 0] + xi[:, 0]
    return np.column_stack([p + DT * v + 0.5 * DT**2 * a, v + DT * a])


def integrator_field(x, u, xi, out):
    out[0] = x[1]
    out[1] = u[0] + xi[0]


INTEGRATOR = dict(
    domain=lmc.Domain([-1.0, -1.0], [1.0, 1.0], names=("p", "v"), units=("m", "m/s")),
    controls=np.linspace(-1.0, 1.0, 9), noise=lmc.systems.uniform_noise(-0.2, 0.2, 5),
    cost=QuadraticCost(Q=[1.0, 1.0], R=0.1), equilibrium=[0.0, 0.0], dt=DT)


@pytest.fixture(scope="module")
def vdp():
    system = vdp_system()
    model = lmc.discretize(system, boxes=(24, 24), samples_per_box=6, seed=0, quiet=True)
    res = lmc.solve(model, gamma=1.05)
    return system, model, res


# ----------------------------------------------------------------------------- end to end
def test_a_vector_field_system_end_to_end(vdp, tmp_path):
    system, model, res = vdp
    assert system.flow is not None and system.dt == DT
    # the compiled build is the numpy build (the field is arithmetic only: bit for bit)
    if kernels.NUMBA_AVAILABLE:
        assert model.params["engine"] == "compiled"
        ref = lmc.discretize(system, boxes=(24, 24), samples_per_box=6, seed=0, quiet=True,
                             engine="numpy")
        for Pa, Pb in zip(ref.P, model.P, strict=True):
            assert (Pa != Pb).nnz == 0
        assert np.array_equal(ref.G, model.G)
    # solved, certified, and the certificate's claim checked independently here: the policy's
    # closed loop gamma P_u is transient and V solves its value equation
    assert res.status == "optimal" and res.certificate.ok
    keep = model.nontarget
    pol = res.policy[keep]
    Pu = np.array([model.P[a].getrow(i).toarray()[0, keep] for i, a in zip(keep, pol,
                                                                           strict=True)])
    Gu = model.G[pol, keep]
    assert np.max(np.abs(np.linalg.eigvals(1.05 * Pu))) < 1
    V = np.linalg.solve(np.eye(keep.size) - 1.05 * Pu, Gu)
    np.testing.assert_allclose(res.V[keep] if res.V.size == model.n_boxes else res.V, V,
                               rtol=1e-9)
    # the closed loop on the true system (continuous noise) reaches the target
    sim = lmc.simulate(system, model, res, samples_per_box=2, steps=100, seed=1, quiet=True)
    assert sim.attracted_fraction > 0.99
    # names and units carried through: model, plots, summary
    assert model.grid.names == ("x", "v") and model.params["control_units"] == ["N"]
    ax = plotting.plot_control_map(model, res.policy)
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [m]", "v [m/s]")
    assert ax.collections[0].colorbar.ax.get_ylabel() == "F [N]"
    ax = plotting.plot_lyapunov_measure(model, res.mu)
    assert ax.collections[0].colorbar.ax.get_ylabel().startswith("Lyapunov measure μ [m·m/s]")
    ax = plotting.plot_simulated_trajectories(sim, 1, domain=system.domain, dt=system.dt)
    assert ax.get_ylabel() == "v [m/s]" and ax.get_xlabel() == "time [s]"
    text = system.summary()
    assert "x [m] in [-3, 3]" in text and "F [N] in [-4, 4]" in text and "dt = 0.1 s" in text
    # a saved and reloaded model keeps the labels
    again = lmc.TransferModel.load(model.save(tmp_path / "vdp.npz"))
    assert plotting.plot_control_map(again, res.policy).get_xlabel() == "x [m]"


def test_the_two_routes_give_the_same_double_integrator():
    """RK4 of the nilpotent field ``(v, u + xi)`` is the exact sampled map: the map route and
    the vector-field route build the same model up to images on box faces (rounding)."""
    by_map = ControlledSystem.from_map(integrator_step, **INTEGRATOR)
    by_field = ControlledSystem.from_vector_field(integrator_field, substeps=1, **{
        k: v for k, v in INTEGRATOR.items() if k != "dt"}, dt=DT)
    rng = np.random.default_rng(3)
    x = rng.uniform(-1, 1, (500, 2))
    u = rng.uniform(-1, 1, (500, 1))
    xi = rng.uniform(-0.2, 0.2, (500, 1))
    np.testing.assert_allclose(by_field.step(x, u, xi), integrator_step(x, u, xi),
                               rtol=0, atol=1e-15)
    a = lmc.discretize(by_map, boxes=(20, 20), samples_per_box=6, quiet=True)
    b = lmc.discretize(by_field, boxes=(20, 20), samples_per_box=6, quiet=True)
    assert a.params["engine"] == "numpy"
    diff = sum(abs(Pa - Pb).sum() for Pa, Pb in zip(a.P, b.P, strict=True))
    images = a.n_controls * a.n_boxes * 6 * 5
    assert diff * 6 * 5 / 2 <= 1e-4 * images  # a few images on faces at most
    np.testing.assert_allclose(a.G, b.G, rtol=1e-14)
    ra, rb = lmc.solve(a, gamma=1.05), lmc.solve(b, gamma=1.05)
    assert ra.certificate.ok and rb.certificate.ok
    assert abs(ra.objective - rb.objective) <= 1e-3 * ra.objective


def test_quadratic_cost_is_the_quadratic_form_and_pickles():
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(7, 3)), rng.normal(size=(7, 2))
    Q = np.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.0], [0.0, 0.0, 3.0]])
    c = QuadraticCost(Q=Q, R=[1.0, 4.0], x0=[1.0, 0.0, 0.0])
    e = x - [1.0, 0.0, 0.0]
    want = np.array([e[k] @ Q @ e[k] + u[k, 0] ** 2 + 4 * u[k, 1] ** 2 for k in range(7)])
    np.testing.assert_allclose(c(x, u, None), want, rtol=1e-13)
    np.testing.assert_allclose(QuadraticCost(2.0, 0.5)(x, u, None),
                               2 * np.sum(x**2, 1) + 0.5 * np.sum(u**2, 1), rtol=1e-13)
    again = pickle.loads(pickle.dumps(c))
    np.testing.assert_array_equal(again(x, u, None), c(x, u, None))
    with pytest.raises(InputError, match="indefinite weight"):
        QuadraticCost(Q=[[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(InputError, match="square matrix"):
        QuadraticCost(Q=np.ones((2, 3)))


@pytest.mark.parametrize("cost", [QuadraticCost(), QuadraticCost(Q=[2.0, 0.5, 1.0, 3.0], R=0.1,
                                                     x0=[0.5, 0.0, 0.0, 1.0]),
                                  QuadraticCost(Q=np.diag([1.0, 2.0, 3.0, 4.0]))])
def test_the_build_evaluates_a_quadratic_cost_once_per_point_with_the_same_floats(cost):
    """``ulam_block._costs`` evaluates a :class:`QuadraticCost` with scalar or diagonal
    weights by its state part once per block and its control part once per control, not
    on every (sample, noise value, control): G is the general path's bit for bit (the
    noise does not enter the cost, and each row's floats are its own); a matrix weight
    takes the general path."""
    from lmcontrol.model import ulam_block

    base = lmc.systems.cart_pole_4d(noise="damping", sigma=0.1)
    s = ControlledSystem(base.step, base.domain, base.controls, base.noise, cost,
                         base.equilibrium)
    grid = lmc.BoxGrid.from_domain(s.domain, (3, 4, 3, 2))
    pts = grid.sample_points(5, "random", 7)
    fast = ulam_block._costs(s, grid, pts, 0, grid.n_boxes, range(s.n_controls))
    calls = []
    real = type(cost).__call__

    def counted(self, x, u, xi):
        calls.append(x.shape[0])
        return real(self, x, u, xi)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ulam_block, "_rowwise_quadratic", lambda c: None)
        mp.setattr(QuadraticCost, "__call__", counted)
        slow = ulam_block._costs(s, grid, pts, 0, grid.n_boxes, range(s.n_controls))
    np.testing.assert_array_equal(fast, slow)
    assert len(calls) == s.n_controls  # the general path: every control on every point
    assert (ulam_block._rowwise_quadratic(cost) is cost) == (np.ndim(cost.Q) < 2)


# ----------------------------------------------------------------------------- mistakes
def _field_system(field):
    kw = {k: v for k, v in INTEGRATOR.items() if k != "dt"}
    return ControlledSystem.from_vector_field(field, DT, 2, **kw)


def test_row_major_vector_field_is_refused_with_the_convention():
    def row_major(x, u, xi, out):
        out[:, 0] = x[:, 1]
        out[:, 1] = u[:, 0]

    with pytest.raises(InputError, match="coordinate-major: x\\[k\\] is coordinate k") as e:
        _field_system(row_major)
    assert "wrote only some points of out" in str(e.value)

    def row_major_vectors(x, u, xi, out):
        out[0] = x[:, 1]  # a point (2 values) into a coordinate (5 points)
        out[1] = u[:, 0]

    with pytest.raises(InputError, match="the field fails on probe points"):
        _field_system(row_major_vectors)


def test_a_field_that_returns_its_derivative_is_refused():
    def returns(x, u, xi, out):
        return np.stack([x[1], u[0]])

    with pytest.raises(InputError, match=r"never wrote out\[0\], out\[1\] .*returned a value"):
        _field_system(returns)

    def half(x, u, xi, out):
        out[0] = x[1]

    with pytest.raises(InputError, match=r"never wrote out\[1\] "):
        _field_system(half)


def test_a_field_that_writes_into_its_inputs_is_refused():
    def clobber(x, u, xi, out):
        x[0] = 0.0
        out[0] = x[1]
        out[1] = u[0]

    with pytest.raises(InputError, match="writes into its inputs"):
        _field_system(clobber)


def test_a_field_non_finite_somewhere_is_accepted_until_the_build_says_where():
    def sqrt_field(x, u, xi, out):
        out[0] = np.sqrt(x[0] + 0.5)  # NaN left of -0.5
        out[1] = u[0]

    system = _field_system(sqrt_field)
    with np.errstate(invalid="ignore"), pytest.raises(InputError, match="image is not finite"):
        lmc.discretize(system, boxes=(4, 4), samples_per_box=1, engine="numpy", quiet=True)


def test_a_map_with_the_wrong_shape_or_a_negative_cost_is_refused():
    with pytest.raises(InputError, match=r"wrong shape of the image.*\(5, 2\)"):
        ControlledSystem.from_map(lambda x, u, xi: x.T, **INTEGRATOR)
    with pytest.raises(InputError, match="the map fails on probe points"):
        ControlledSystem.from_map(lambda x, u, xi: x[:, 2], **INTEGRATOR)
    with pytest.raises(InputError, match="negative cost"):
        ControlledSystem.from_map(integrator_step, **{**INTEGRATOR,
                                                      "cost": lambda x, u, xi: x[:, 0]})
    with pytest.raises(InputError, match="wrong shape of the cost"):
        ControlledSystem.from_map(integrator_step, **{**INTEGRATOR,
                                                      "cost": lambda x, u, xi: x ** 2})


@pytest.mark.skipif(not kernels.NUMBA_AVAILABLE, reason="numba is not installed")
def test_a_field_numba_cannot_compile_runs_on_numpy_with_a_warning():
    lock = threading.Lock()

    def opaque(x, u, xi, out):
        with lock:  # fine in numpy, not in numba
            out[0] = x[1]
            out[1] = u[0] + xi[0]

    system = _field_system(opaque)
    with pytest.warns(UserWarning, match="numba cannot compile the vector field"):
        auto = lmc.discretize(system, boxes=(6, 6), samples_per_box=2, quiet=True)
    assert auto.params["engine"] == "numpy"
    ref = lmc.discretize(system, boxes=(6, 6), samples_per_box=2, quiet=True, engine="numpy")
    assert auto.digest == ref.digest  # the same model, params (engine "numpy") included
    with pytest.raises(InputError, match="the vector field does not compile"):
        lmc.discretize(system, boxes=(6, 6), samples_per_box=2, quiet=True, engine="compiled")
