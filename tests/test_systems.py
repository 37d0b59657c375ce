"""Systems: noise models, the cart pendulum and the convergence of its integrator."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import lmcontrol as lmc
from lmcontrol.errors import InputError
from lmcontrol.model.systems.pendulum import (
    DEFAULT_SUBSTEPS,
    PENDULUM_CONSTANTS,
    damping_field,
    erasure_field,
)


def test_uniform_noise_midpoints_and_sampler():
    nz = lmc.systems.uniform_noise(-0.1, 0.1, 10)
    assert nz.values.shape == (10, 1)
    np.testing.assert_allclose(nz.values[:, 0], np.linspace(-0.09, 0.09, 10))
    np.testing.assert_allclose(nz.probs, 0.1)
    draws = nz.sample(np.random.default_rng(0), 20000)
    assert draws.min() >= -0.1 and draws.max() <= 0.1
    # the continuous law, not the 10 quantized values
    assert np.unique(draws).size > 1000
    assert abs(draws.mean()) < 3 * 0.2 / np.sqrt(12 * 20000)


def test_bernoulli_and_deterministic_noise():
    nz = lmc.systems.bernoulli_noise(0.85)
    np.testing.assert_allclose(nz.values[:, 0], [1.0, 0.0])
    np.testing.assert_allclose(nz.probs, [0.85, 0.15])
    draws = nz.sample(np.random.default_rng(1), 40000)
    assert set(np.unique(draws)) == {0.0, 1.0}
    assert abs(draws.mean() - 0.85) < 0.01
    det = lmc.systems.deterministic_noise()
    assert det.n_values == 1 and det.probs[0] == 1.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"values": [0.0, 1.0], "probs": [0.5, -0.5]}, "negative"),
        ({"values": [0.0, 1.0], "probs": [0.5, 0.4]}, "sum to one"),
        ({"values": [0.0, 1.0], "probs": [1.0]}, "one probability per noise value"),
    ],
)
def test_noise_validation(kwargs, match):
    with pytest.raises(InputError, match=match):
        lmc.systems.discrete_noise(**kwargs)


def test_pendulum_paper_constants_and_controls():
    s1 = lmc.systems.cart_pendulum(noise="damping", sigma=0.1)
    np.testing.assert_allclose(s1.controls[:, 0], np.arange(-80, 81, 10))
    assert s1.n_controls == 17
    np.testing.assert_allclose(s1.domain.lower, [-np.pi, -10])
    np.testing.assert_allclose(s1.domain.upper, [np.pi, 10])
    assert list(s1.domain.periodic) == [True, False]
    assert s1.noise.n_values == 10
    s2 = lmc.systems.cart_pendulum(noise="erasure", p=0.85)
    np.testing.assert_allclose(s2.noise.probs, [0.85, 0.15])
    c = PENDULUM_CONSTANTS
    assert (c["g"], c["l"], c["m"], c["M"], c["den"]) == (9.8, 0.5, 2.0, 8.0, 1.33)
    # the cost x^2 + xdot^2 + u^2
    cost = s1.stage_cost(np.array([[1.0, 2.0]]), np.array([[3.0]]), np.array([[0.0]]))
    assert cost[0] == pytest.approx(14.0)


def test_pendulum_vector_field_by_hand():
    # at x = pi/2, y = 1, u = 10, zeta = 0.05 the formula of section 5 gives:
    m_r, a, b = 2 / 10, 9.8 / 0.5, (2 / 10) / (2 * 0.5)
    th, om, u, zeta = np.pi / 2, 1.0, 10.0, 0.05
    expect = (a * np.sin(th) - 0.5 * m_r * om**2 * np.sin(2 * th) - b * np.cos(th) * u) / (
        1.33 - m_r * np.cos(th) ** 2
    ) - 2 * zeta * np.sqrt(a) * om
    out = np.empty((2, 1))
    damping_field(np.array([[th], [om]]), np.array([[u]]), np.array([[zeta]]), out)
    np.testing.assert_allclose(out[:, 0], [om, expect], rtol=1e-14)
    # the erasure field: the input term times xi, no damping
    expect2 = (a * np.sin(th) - 0.5 * m_r * om**2 * np.sin(2 * th) - 0.3 * b * np.cos(th) * u) / (
        1.33 - m_r * np.cos(th) ** 2)
    erasure_field(np.array([[th], [om]]), np.array([[u]]), np.array([[0.3]]), out)
    np.testing.assert_allclose(out[:, 0], [om, expect2], rtol=1e-14)


def test_origin_is_equilibrium_and_erasure_kills_the_input():
    s2 = lmc.systems.cart_pendulum(noise="erasure", p=0.5)
    x = np.array([[0.3, -1.0]])
    received = s2(x, [[50.0]], [[1.0]])
    erased = s2(x, [[50.0]], [[0.0]])
    free = s2(x, [[0.0]], [[1.0]])
    np.testing.assert_allclose(erased, free)
    assert not np.allclose(received, erased)
    s1 = lmc.systems.cart_pendulum()
    np.testing.assert_allclose(s1(np.zeros((1, 2)), [[0.0]], [[0.1]]), 0.0, atol=1e-15)


def test_default_integrator_converged_well_below_a_box_width():
    """RK4 with the default substeps against DOP853 at rtol 1e-12, over the whole domain."""
    rng = np.random.default_rng(0)
    n = 60
    x = np.column_stack([rng.uniform(-np.pi, np.pi, n), rng.uniform(-10, 10, n)])
    u = rng.choice(np.arange(-80, 81, 10.0), n)
    zeta = rng.uniform(-0.1, 0.1, n)
    ref = np.empty_like(x)
    for i in range(n):
        def f(t, y, i=i):
            out = np.empty((2, 1))
            damping_field(y[:, None], u[None, i : i + 1], zeta[None, i : i + 1], out)
            return out[:, 0]

        ref[i] = solve_ivp(f, (0, 0.1), x[i], method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
    s = lmc.systems.cart_pendulum()
    assert s.params["substeps"] == DEFAULT_SUBSTEPS
    err = np.abs(s.step(x, u[:, None], zeta[:, None]) - ref).max(axis=0)
    width = np.array([2 * np.pi / 70, 20 / 70])  # the paper's 70 x 70 boxes
    assert np.all(err / width < 1e-4), err / width
    # and a single RK4 step is not (so the test can fail)
    coarse = lmc.systems.cart_pendulum(substeps=1).step(x, u[:, None], zeta[:, None])
    assert np.abs(coarse - ref).max(axis=0)[1] / width[1] > 1e-2


def test_system_validation_messages():
    base = lmc.systems.cart_pendulum()
    with pytest.raises(InputError, match="empty control set"):
        lmc.systems.ControlledSystem(base.step, base.domain, np.zeros((0, 1)), base.noise,
                                     base.cost, np.zeros(2))
    with pytest.raises(InputError, match="lower bound >= upper bound"):
        lmc.systems.Domain([0.0, 1.0], [1.0, 1.0])
    with pytest.raises(InputError, match="noise"):
        lmc.systems.cart_pendulum(noise="gaussian")
    with pytest.raises(InputError, match="equilibrium"):
        lmc.systems.ControlledSystem(base.step, base.domain, base.controls, base.noise,
                                     base.cost, np.zeros(3))
