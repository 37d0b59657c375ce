"""``lmc.solve(..., "pi", start_values=V)``: the transient start's value sweeps begin from V.

Only the start changes: whatever finite values are given, the answer is the optimum that the
dense value LP (scipy's linprog, :func:`problems.dense_dual`) gives independently, certified
as any other; values near the optimum stop the sweeps within a few dozen. ``lmc.adapt`` carries
each round's certified values over to the next partition.
"""

from __future__ import annotations

import numpy as np
import pytest
from problems import dense_dual, pick_gamma, random_model

import lmcontrol as lmc
from lmcontrol.adaptive import AdaptOptions
from lmcontrol.errors import InputError


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("kind", ["optimal", "zeros", "random", "huge", "negative"])
def test_any_finite_start_gives_the_dense_lp_optimum(seed, kind):
    model = random_model(seed, 9, 3)
    gamma = pick_gamma(model)
    V_lp, obj_lp = dense_dual(model, gamma)
    cold = lmc.solve(model, gamma, "pi")
    rng = np.random.default_rng(seed)
    start = {"optimal": np.asarray(cold.V), "zeros": np.zeros(model.n_boxes),
             "random": rng.uniform(0, 50, model.n_boxes),
             "huge": np.full(model.n_boxes, 1e12),
             "negative": -rng.uniform(0, 50, model.n_boxes)}[kind]
    warm = lmc.solve(model, gamma, "pi", start_values=start)
    assert warm.status == "optimal" and warm.certificate.ok
    assert warm.objective == pytest.approx(obj_lp, rel=1e-9, abs=0)
    keep = np.setdiff1d(np.arange(model.n_boxes), model.target)
    np.testing.assert_allclose(np.asarray(warm.V)[keep], V_lp, rtol=1e-9, atol=0)
    assert warm.options["start_values"] == "value array"


def test_the_optimal_values_stop_the_sweeps_at_once():
    """From the certified values the first sweep finds them converged (``max |T V - V| <= tol
    max |T V|``) and hands over their greedy policy, the optimal one, with no improvement
    left; from 0 the sweeps take dozens."""
    from problems import solved_pendulum

    _, model, cold = solved_pendulum(16)
    warm = lmc.solve(model, cold.gamma, "pi", start_values=cold.V)
    assert cold.info["vi_iterations"] > 50
    assert warm.info["vi_iterations"] == 1 and warm.iterations == 0
    assert warm.objective == pytest.approx(cold.objective, rel=1e-12, abs=0)
    np.testing.assert_array_equal(warm.policy, cold.policy)


def test_bad_start_values_are_refused_by_name():
    model = random_model(0, 6, 2)
    gamma = pick_gamma(model)
    for bad, problem in [(np.zeros(5), "wrong length"), ("abc", "not an array"),
                         (np.r_[0.0, np.nan, np.zeros(4)], "not finite"),
                         (np.r_[0.0, np.inf, np.zeros(4)], "not finite")]:
        with pytest.raises(InputError, match="start_values") as e:
            lmc.solve(model, gamma, "pi", start_values=bad)
        assert problem in str(e.value)
    target_nan = np.zeros(6)
    target_nan[model.target] = np.nan  # ignored: the target's value is 0 by definition
    assert lmc.solve(model, gamma, "pi", start_values=target_nan).status == "optimal"
    with pytest.raises(InputError, match="start_values"):
        lmc.solve(model, gamma, "highs", start_values=np.zeros(6))  # a "pi" option only


def test_adapt_starts_each_round_from_the_last_rounds_values(monkeypatch):
    """Each round after the first is solved from the last certified values carried to the new
    boxes (a box takes the value of the box it was cut from); every round's answer is the
    optimum of its model, equal to a cold solve's."""
    import lmcontrol.adaptive as ad

    calls: list[tuple[lmc.TransferModel, np.ndarray | None, lmc.Solution]] = []
    real = ad.solve

    def spy(model, gamma, solver, **kw):
        sol = real(model, gamma, solver, **kw)
        calls.append((model, kw.get("start_values"), sol))
        return sol

    monkeypatch.setattr(ad, "solve", spy)
    system = lmc.systems.cart_pendulum(noise="damping", sigma=0.1)
    r = lmc.adapt(system, boxes=8, max_boxes=110, samples_per_box=4, gamma=1.05, seed=0,
                  fraction=0.25, quiet=True)
    assert len(calls) == len(r.history) >= 3
    assert calls[0][1] is None
    for (m_prev, _, s_prev), (m, start, sol) in zip(calls, calls[1:], strict=False):
        assert start is not None and start.shape == (m.n_boxes,)
        inside = m_prev.partition.index(m.partition.centers())  # the box each was cut from
        V_prev = np.asarray(s_prev.V, dtype=float)
        np.testing.assert_array_equal(start, np.where(np.isfinite(V_prev[inside]),
                                                      V_prev[inside], 0.0))
        cold = lmc.solve(m, 1.05, "pi")
        assert sol.status == cold.status == "optimal"
        assert sol.objective == pytest.approx(cold.objective, rel=1e-9, abs=0)
    off = lmc.adapt(system, boxes=8, max_boxes=110, samples_per_box=4, gamma=1.05, seed=0,
                    fraction=0.25, quiet=True, options=AdaptOptions(warm_start=False))
    assert off.partition.n_boxes == r.partition.n_boxes


@pytest.mark.parametrize("start", ["zeros", "random"])
def test_a_start_does_not_hide_boxes_that_cannot_reach_the_target(start):
    """With start values the graph search for boxes that cannot reach the target waits until
    the starts have failed (a transient policy proves there is none); where there are such
    boxes the model is still proved infeasible at gamma >= 1 (by the graph search without a
    start; with one, by value iteration's own Farkas vector or the graph search after it):
    box 3 only stays where it is, and the verified Farkas vector lies on it (checked here:
    ``P_a w >= w`` for both controls)."""
    P = np.array([[1.0, 0, 0, 0], [0.5, 0.5, 0, 0], [0, 0.3, 0.7, 0], [0, 0, 0, 1.0]])
    model = lmc.TransferModel.from_matrices([P, P.copy()], np.ones((2, 4)), [0])
    V0 = (np.zeros(4) if start == "zeros"
          else np.random.default_rng(0).uniform(0, 10, 4))
    for values in (None, V0):
        sol = lmc.solve(model, 1.05, "pi", **({} if values is None else
                                               {"start_values": values}))
        assert str(sol.status) == "infeasible" and sol.farkas.verified
        w = np.asarray(sol.farkas_vector, dtype=float)
        assert w[3] > 0 and np.all(w[:3] == 0)
        assert np.all(P @ w >= w)  # no policy leaves box 3: P_a w >= w for both controls
