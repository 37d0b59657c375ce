"""A python-control ``control.nlsys`` becomes an lmcontrol system (issue 22, item 8).

The paper's cart pendulum is written twice: once natively (:func:`lmc.systems.cart_pendulum`,
an RK4 flow) and once as a python-control system, continuous-time (its vector field, sampled by
lmcontrol) and discrete-time (the sampled map written for python-control). On the same sample
points both give the same transition matrices, the same optimum and policy, and the same closed
loop; bad inputs are refused with an error naming the argument.
"""

from __future__ import annotations

import sys
import warnings

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol.errors import InputError, MissingExtraError
from lmcontrol.model.systems import rk4
from lmcontrol.model.systems.pendulum import PENDULUM_CONSTANTS

control = pytest.importorskip("control", reason="python-control: pip install -e '.[control]'")

BOXES = (20, 20)
SAMPLES = 3
CONTROLS = np.linspace(-80.0, 80.0, 9)
SIGMA = 0.1
SUBSTEPS = 4
DT = 0.1

# the constants of lmcontrol.model.systems.pendulum, derived here from its published table
_C = PENDULUM_CONSTANTS
M_R = _C["m"] / (_C["m"] + _C["M"])
A = _C["g"] / _C["l"]
B = M_R / (_C["m"] * _C["l"])
DEN = _C["den"]
DAMP = 2.0 * float(np.sqrt(A))


def pendulum_rhs(t, x, u, params):
    """The paper's pendulum for python-control: inputs (u, zeta), the damping zeta as noise.
    Written with numpy on x[k], so it also takes arrays over points."""
    s, co = np.sin(x[0]), np.cos(x[0])
    num = A * s - M_R * x[1] * x[1] * s * co - B * co * u[0]
    return np.array([x[1], num / (DEN - M_R * co * co) - DAMP * u[1] * x[1]])


def pendulum_rhs_scalar(t, x, u, params):
    """The same field written for one point only (``float()`` refuses arrays)."""
    th, om = float(x[0]), float(x[1])
    s, co = np.sin(th), np.cos(th)
    num = A * s - M_R * om * om * s * co - B * co * float(u[0])
    return np.array([om, num / (DEN - M_R * co * co) - DAMP * float(u[1]) * om])


def pendulum_update(t, x, u, params):
    """The sampled map for a discrete-time nlsys: RK4 over dt with u held (numpy on x[k], so
    one point or arrays over points alike)."""
    return rk4(lambda z: pendulum_rhs(t, z, u, params), np.asarray(x, dtype=float),
               params["dt"], SUBSTEPS)


def native():
    return lmc.systems.cart_pendulum(noise="damping", sigma=SIGMA, n_noise=3, dt=DT,
                                     substeps=SUBSTEPS, controls=CONTROLS)


def domain():
    return lmc.Domain([-np.pi, -10.0], [np.pi, 10.0], periodic=[True, False],
                      units=("rad", "rad/s"))


def continuous_nlsys(rhs=pendulum_rhs):
    return control.nlsys(rhs, None, states=["theta", "omega"], inputs=["F", "zeta"],
                         outputs=["theta", "omega"], name="pendulum")


def from_nlsys(nlsys, **kw):
    args = dict(domain=domain(), controls=CONTROLS,
                noise=lmc.systems.uniform_noise(-SIGMA, SIGMA, 3), control_units=("N",))
    if nlsys.isctime():
        args.update(dt=DT, substeps=SUBSTEPS)
    return lmc.systems.from_python_control(nlsys, **{**args, **kw})


def build(system):
    return lmc.discretize(system, boxes=BOXES, samples_per_box=SAMPLES, seed=0, quiet=True,
                          engine="numpy")


@pytest.fixture(scope="module")
def reference():
    system = native()
    model = build(system)
    return system, model, lmc.solve(model)


def assert_same_model(model, ref) -> None:
    for Pa, Pb in zip(model.P, ref.P, strict=True):
        assert Pa.shape == Pb.shape
        # the same arithmetic on the same sample points: the same matrices, bit for bit
        assert (Pa != Pb).nnz == 0, "the transition matrices differ"
    assert np.array_equal(model.G, ref.G)


def test_a_continuous_time_nlsys_is_the_native_pendulum(reference):
    system, ref, ref_sol = reference
    ours = from_nlsys(continuous_nlsys())
    assert ours.step.vectorized
    assert ours.domain.names == ("theta", "omega") and ours.control_names == ("F",)
    assert ours.dt == DT and ours.domain.periodic.tolist() == [True, False]
    # the same images on the same points, then the same model, optimum and policy
    rng = np.random.default_rng(3)
    x = ours.domain.lower + rng.random((50, 2)) * ours.domain.span
    for u in (-80.0, 0.0, 40.0):
        for xi in ours.noise.values[:, 0]:
            a, b = ours(x, u, xi), system(x, u, xi)
            assert np.allclose(a, b, rtol=1e-13, atol=1e-13 * np.abs(b).max())
    model = build(ours)
    assert_same_model(model, ref)
    sol = lmc.solve(model)
    assert sol.ok and ref_sol.ok
    assert abs(sol.objective - ref_sol.objective) <= 1e-10 * abs(ref_sol.objective)
    assert np.array_equal(sol.policy, ref_sol.policy)
    # the figures name the states as the nlsys does
    ax = lmc.plotting.plot_control_map(model, sol.policy)
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("theta [rad]", "omega [rad/s]")
    # the closed loop on the true system: the same states attracted
    sim = lmc.simulate(ours, model, sol.policy, samples_per_box=1, steps=60, seed=1,
                       quiet=True)
    ref_sim = lmc.simulate(system, ref, ref_sol.policy, samples_per_box=1, steps=60, seed=1,
                           quiet=True, engine="numpy")
    assert sim.n_states == ref_sim.n_states == BOXES[0] * BOXES[1]
    assert abs(sim.attracted_fraction - ref_sim.attracted_fraction) <= 2 / sim.n_states
    assert sim.attracted_fraction > 0.5


def test_a_discrete_time_nlsys_is_its_own_map(reference):
    system, ref, ref_sol = reference
    plant = control.nlsys(pendulum_update, None, states=["theta", "omega"],
                          inputs=["F", "zeta"], dt=DT, params={"dt": DT})
    ours = from_nlsys(plant)
    assert ours.step.vectorized and ours.dt == DT and ours.params["time"] == "discrete"
    model = build(ours)
    assert_same_model(model, ref)
    sol = lmc.solve(model)
    assert sol.ok and np.array_equal(sol.policy, ref_sol.policy)


def test_a_per_point_field_gives_the_same_images():
    with pytest.warns(UserWarning, match="once per point"):
        slow = from_nlsys(continuous_nlsys(pendulum_rhs_scalar))
    fast = from_nlsys(continuous_nlsys())
    x = np.array([[0.3, -1.0], [2.0, 4.0], [-3.0, 9.0]])
    assert np.array_equal(slow(x, 10.0, 0.05), fast(x, 10.0, 0.05))


def test_a_domain_that_names_its_coordinates_keeps_them():
    named = lmc.Domain([-np.pi, -10.0], [np.pi, 10.0], periodic=[True, False],
                       names=("x", "xdot"))
    ours = from_nlsys(continuous_nlsys(), domain=named)
    assert ours.domain.names == ("x", "xdot")


def test_no_noise_means_every_input_is_a_control():
    plant = control.nlsys(lambda t, x, u, p: [x[1], u[0]], None, states=["p", "v"],
                          inputs=["a"])
    ours = lmc.systems.from_python_control(plant, domain=lmc.Domain([-1, -1], [1, 1]),
                                           controls=[-1.0, 0.0, 1.0], dt=0.5, substeps=1)
    assert ours.noise.n_values == 1 and ours.control_names == ("a",)
    # one RK4 step is exact for the double integrator
    got = ours(np.array([[0.2, 0.4]]), 1.0, 0.0)
    assert np.allclose(got, [[0.2 + 0.5 * 0.4 + 0.125, 0.4 + 0.5]], rtol=1e-15)


@pytest.mark.parametrize("bad, argument", [
    (dict(nlsys="pendulum"), "nlsys"),
    (dict(nlsys=None), "nlsys"),
    (dict(domain=None), "domain"),
    (dict(domain=lmc.Domain([0, 0, 0], [1, 1, 1])), "domain"),
    (dict(domain=[(-3, 3), (-10, 10)]), "domain"),
    (dict(controls=None), "controls"),
    (dict(controls=np.zeros((3, 3))), "controls"),
    (dict(noise=None), "controls"),
    (dict(noise=lmc.systems.NoiseModel(np.zeros((1, 2)), [1.0])), "noise"),
    (dict(noise="uniform"), "noise"),
    (dict(dt=None), "dt"),
    (dict(dt=-0.1), "dt"),
    (dict(substeps=0), "substeps"),
])
def test_bad_inputs_name_the_argument(bad, argument):
    nlsys = bad.pop("nlsys", continuous_nlsys())
    with pytest.raises(InputError) as e:
        if isinstance(nlsys, control.NonlinearIOSystem):
            from_nlsys(nlsys, **bad)
        else:
            lmc.systems.from_python_control(nlsys, domain=domain(), controls=CONTROLS)
    assert e.value.argument == argument, str(e.value)
    assert f"invalid `{argument}`" in str(e.value)


def test_discrete_time_refusals():
    plant = control.nlsys(pendulum_update, None, states=2, inputs=2, dt=DT,
                          params={"dt": DT})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        with pytest.raises(InputError, match="`dt`: another sampling period"):
            from_nlsys(plant, dt=0.2)
        with pytest.raises(InputError, match="`substeps`"):
            from_nlsys(plant, substeps=4)
    untimed = control.nlsys(pendulum_rhs, None, states=2, inputs=2, dt=None)
    with pytest.raises(InputError, match="`nlsys`: no timebase"):
        from_nlsys(untimed)


def test_a_failing_update_function_is_reported():
    def broken(t, x, u, params):
        raise RuntimeError("boom")

    with pytest.raises(InputError, match="`nlsys`: the update function fails.*boom"):
        from_nlsys(continuous_nlsys(broken))


def test_without_python_control_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "control", None)   # what an absent package looks like
    with pytest.raises(MissingExtraError, match=r"lmcontrol\[control\]"):
        lmc.systems.from_python_control(object(), domain=domain(), controls=CONTROLS)
