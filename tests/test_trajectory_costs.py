"""``lmcontrol.simulate.trajectory_costs``: the closed-loop cost of stored trajectories."""

from __future__ import annotations

import numpy as np

import lmcontrol as lmc
from lmcontrol.simulate import trajectory_costs


def test_the_cost_of_each_path_is_its_stage_costs_summed_step_by_step(solved_pendulum):
    """Against a plain loop over the states of each trajectory, one at a time (the stage cost
    of the state and of the control the law commands there, at the nominal noise), in the
    order of the initial states."""
    system, model, sol = solved_pendulum(20)
    rng = np.random.default_rng(4)
    x0 = system.domain.lower + rng.random((6, 2)) * system.domain.span
    res = lmc.simulate(system, model, sol, steps=5, initial_states=x0, store_trajectories=6,
                       quiet=True)
    law = lmc.controller(model, sol, system=system, allow_unproved=True)
    got = trajectory_costs(system, res, law)
    want = []
    for i in range(6):
        k = int(np.flatnonzero(res.trajectory_indices == i)[0])
        total = 0.0
        for x in res.trajectories[k, :-1]:
            u = law(x[None, :])
            total += float(system.cost(x[None, :], u, system.nominal_noise[None, :])[0])
        want.append(total)
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=0)
    np.testing.assert_array_equal(res.initial_states[np.sort(res.trajectory_indices)], x0)
