"""Drive a python-control system with lmcontrol's feedback law ``u = ctrl(x)``.

The cart pendulum of the paper's section 5 as a discrete-time ``control.nlsys`` (the sampled
map ``x[k+1] = T(x[k], u[k], xi)`` over dt = 0.1 s, the angle wrapped into [-pi, pi)), and the
optimal policy of the Lyapunov-measure LP as a static ``control.nlsys`` feedback, connected with
``control.interconnect`` and simulated with ``control.input_output_response``.

    pip install "lmcontrol[control]"
    python examples/python_control.py

The closed loop is the one :func:`lmcontrol.trajectory` simulates (tests/test_feedback.py checks
that the two give the same states), so any python-control analysis applies to it.
"""

from __future__ import annotations

import numpy as np

import lmcontrol as lmc


def closed_loop(system, ctrl):
    """``control.interconnect`` of the plant (input u, output x) and the feedback u = ctrl(x)."""
    import control  # python-control: pip install "lmcontrol[control]"

    q, d = system.state_dim, system.control_dim
    xi = np.asarray(system.nominal_noise, dtype=float)

    def update(t, x, u, params):
        # one step of the sampled map, periodic coordinates wrapped, the others kept on the domain
        x_next = system(x, u, xi)
        return system.domain.confine(system.domain.wrap(x_next))[0]

    plant = control.nlsys(update, lambda t, x, u, params: x, dt=system.dt, name="plant",
                          inputs=[f"u[{i}]" for i in range(d)],
                          outputs=[f"y[{i}]" for i in range(q)],
                          states=list(system.domain.names))
    feedback = control.nlsys(None, lambda t, x, y, params: ctrl(y[None, :])[0], dt=system.dt,
                             name="feedback", inputs=[f"y[{i}]" for i in range(q)],
                             outputs=[f"u[{i}]" for i in range(d)])
    return control.interconnect([plant, feedback], inplist=[], outlist=["plant.y[0]",
                                                                         "plant.y[1]"],
                                connections=[[f"plant.u[{i}]", f"feedback.u[{i}]"]
                                             for i in range(d)]
                                + [[f"feedback.y[{i}]", f"plant.y[{i}]"] for i in range(q)],
                                dt=system.dt)


def main(boxes: int = 40, steps: int = 100) -> np.ndarray:
    """Solve the paper's Case 1 on ``boxes x boxes`` boxes and simulate from x0 = (2, 0)."""
    import control

    case1 = lmc.systems.cart_pendulum(noise="damping", sigma=0.1)
    model = lmc.discretize(case1, boxes=(boxes, boxes), samples_per_box=10, seed=0)
    sol = lmc.solve(model)                                   # certified policy iteration
    nominal = lmc.systems.cart_pendulum(noise="none")          # the noise-free plant
    ctrl = lmc.controller(model, sol, system=nominal)         # u = ctrl(x) on (n, 2) arrays
    loop = closed_loop(nominal, ctrl)
    t = np.arange(steps + 1) * nominal.dt
    resp = control.input_output_response(loop, t, 0, X0=[2.0, 0.0])
    x = resp.states.T                                          # (steps + 1, 2)
    print(f"x(0) = {x[0]}, x({t[-1]:g} s) = {x[-1]}")
    return x


if __name__ == "__main__":
    main()
