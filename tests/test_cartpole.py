"""The 4-d cart-pole: its equations against mechanics and the paper's 2-d model, and the whole
pipeline (build, solve, certificate, simulation, projected figures) on a small grid."""

from __future__ import annotations

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol import plotting
from lmcontrol.control.lqr import linearize
from lmcontrol.errors import InputError
from lmcontrol.model.systems.pendulum import PENDULUM_CONSTANTS

C = PENDULUM_CONSTANTS
G_, L_, M_POLE, M_CART, DEN = C["g"], C["l"], C["m"], C["M"], C["den"]


def _points(system, n=2000, seed=0):
    rng = np.random.default_rng(seed)
    x = system.domain.lower + rng.random((n, 4)) * system.domain.span
    u = rng.uniform(-80, 80, (n, 1))
    return x, u, rng


@pytest.mark.parametrize("noise", ["damping", "erasure"])
def test_the_angle_subsystem_is_the_papers_pendulum(noise):
    """(theta, theta') of the 4-d field and flow are the 2-d model's, bit for bit."""
    s4 = lmc.systems.cart_pole_4d(noise=noise)
    s2 = lmc.systems.cart_pendulum(noise=noise)
    x, u, rng = _points(s4)
    xi = (rng.uniform(-0.1, 0.1, (x.shape[0], 1)) if noise == "damping"
          else rng.integers(0, 2, (x.shape[0], 1)).astype(float))
    np.testing.assert_array_equal(s4.flow.derivative(x, u, xi)[:, 2:],
                                  s2.flow.derivative(x[:, 2:], u, xi))
    np.testing.assert_array_equal(s4.step(x, u, xi)[:, 2:], s2.step(x[:, 2:], u, xi))
    # and the linearization's angle block is the 2-d model's
    A4, B4 = linearize(s4)
    A2, B2 = linearize(s2)
    np.testing.assert_allclose(A4[2:, 2:], A2, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(B4[2:], B2, rtol=1e-7)
    assert np.all(A4[2:, :2] == 0)  # the angle does not see the cart


def test_momentum_balance_and_the_angle_equation_of_motion():
    """(M + m) x'' + m l (theta'' cos theta - theta'^2 sin theta) = u (horizontal momentum)
    and, without damping, den l theta'' + x'' cos theta = g sin theta (Euler-Lagrange)."""
    s4 = lmc.systems.cart_pole_4d(noise="damping")
    x, u, rng = _points(s4)
    xi = rng.uniform(-0.1, 0.1, (x.shape[0], 1))
    d = s4.flow.derivative(x, u, xi)
    th, om, xdd, thdd = x[:, 2], x[:, 3], d[:, 1], d[:, 3]
    np.testing.assert_array_equal(d[:, 0], x[:, 1])
    np.testing.assert_array_equal(d[:, 2], om)
    momentum = (M_CART + M_POLE) * xdd + M_POLE * L_ * (thdd * np.cos(th)
                                                        - om**2 * np.sin(th))
    np.testing.assert_allclose(momentum, u[:, 0], rtol=1e-12, atol=1e-10)
    d0 = s4.flow.derivative(x, u, np.zeros_like(xi))
    lagrange = DEN * L_ * d0[:, 3] + d0[:, 1] * np.cos(th)
    np.testing.assert_allclose(lagrange, G_ * np.sin(th), rtol=1e-12, atol=1e-10)
    # with u = 0 the momentum is conserved along the (integrated) motion, damping or not
    x0 = x[:200]
    mom = lambda z: (M_CART + M_POLE) * z[:, 1] + M_POLE * L_ * z[:, 3] * np.cos(z[:, 2])  # noqa: E731
    z = x0.copy()
    for _ in range(10):
        z = s4.step(z, np.zeros((200, 1)), xi[:200])
    np.testing.assert_allclose(mom(z), mom(x0), rtol=0, atol=1e-6 * np.abs(mom(x0)).max())


def test_erasure_loses_the_force_in_both_equations():
    s4 = lmc.systems.cart_pole_4d(noise="erasure", p=0.7)
    assert s4.control_free_noise == (1,)
    np.testing.assert_allclose(s4.noise.probs, [0.7, 0.3])
    x, u, _ = _points(s4, 50)
    zero = np.zeros((50, 1))
    np.testing.assert_array_equal(s4.step(x, u, zero), s4.step(x, 2 * u, zero))
    assert not np.allclose(s4.step(x, u, zero + 1)[:, 1], s4.step(x, 2 * u, zero + 1)[:, 1])


def test_the_4d_system_is_described_by_its_names_and_units():
    s4 = lmc.systems.cart_pole_4d()
    assert s4.domain.names == ("x", "xdot", "theta", "thetadot")
    assert [s4.state_label(k) for k in range(4)] == ["x [m]", "xdot [m/s]", "theta [rad]",
                                                    "thetadot [rad/s]"]
    assert s4.domain.periodic.tolist() == [False, False, True, False]
    assert s4.n_controls == 17 and s4.control_label() == "u [N]" and s4.dt == 0.1
    assert "theta [rad] in [-3.14159, 3.14159] (periodic)" in s4.summary()
    with pytest.raises(InputError, match="four"):
        lmc.systems.cart_pole_4d(domain=((-1, 1), (-1, 1)))
    with pytest.raises(InputError, match="noise"):
        lmc.systems.cart_pole_4d(noise="gaussian")


@pytest.fixture(scope="module")
def small():
    s4 = lmc.systems.cart_pole_4d(noise="damping", substeps=2)
    model = lmc.discretize(s4, boxes=6, samples_per_box=2, seed=0, quiet=True,
                           target_radius=[1.0, 1.0, 0.3, 1.0])
    return s4, model, lmc.solve(model, gamma=1.05)


def test_the_4d_pipeline_on_6_boxes_per_dimension(small):
    s4, model, res = small
    assert model.n_boxes == 6**4 and model.grid.names[2] == "theta"
    assert res.status == "optimal" and res.certificate.ok
    # a second, independent method agrees: value iteration's certified answer
    vi = lmc.solve(model, gamma=1.05, solver="vi")
    assert vi.certificate.ok
    np.testing.assert_allclose(vi.objective, res.objective, rtol=1e-8)
    sim = lmc.simulate(s4, model, res, samples_per_box=1, steps=20, seed=1, quiet=True)
    assert sim.final_states.shape == (6**4, 4)
    assert 0 < sim.attracted_over_time[-1] and sim.attracted_over_time[0] < 0.2


def test_projected_figures_of_the_4d_model(small):
    s4, model, res = small
    ax = plotting.plot_control_map(model, res.policy, dims=(2, 3))
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("theta [rad]", "thetadot [rad/s]")
    assert "(mean over x, xdot)" in ax.get_title()
    assert ax.collections[0].colorbar.ax.get_ylabel() == "u [N]"
    ax = plotting.plot_lyapunov_measure(model, res.mu, dims=(0, 1))
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [m]", "xdot [m/s]")
    assert "(sum over theta, thetadot)" in ax.get_title()
    assert ax.collections[0].colorbar.ax.get_ylabel().startswith(
        "Lyapunov measure μ [m·m/s·rad·rad/s]")
    # the drawn marginal is the sum of mu over the other two dimensions
    mu = model.expand(res.mu, np.nan) if res.mu.size != model.n_boxes else res.mu.copy()
    mu[model.target] = np.nan
    Z = np.ma.getdata(ax.collections[0].get_array()).reshape(6, 6).T
    want = np.nansum(mu.reshape(6, 6, 6, 6), axis=(2, 3))
    np.testing.assert_allclose(Z[want > 0], want[want > 0], rtol=1e-12)
    with pytest.raises(InputError, match="two different state dimensions"):
        plotting.plot_control_map(model, res.policy, dims=(2, 2))
