"""Bad arguments over the public API: only lmcontrol.errors exceptions escape (issue 9, items
4 and 8), they name the argument, nothing is coerced silently, and nothing prints LAPACK
noise.

Two layers: the explicit cases issue 9 measured (``boxes=None``, ``boxes="10"``,
``seed="x"``, ``time_limit="x"``, ``target=None``, ``target=[1.7]``, ``gamma=True``,
``certify`` with an out-of-range policy, ``certify(gamma=nan)``, ``forms="primal"``, ...), and
hypothesis strategies that substitute hostile values for one argument at a time of every public
entry point, and that corrupt matrices handed to ``from_matrices``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from problems import CHAIN_THETA, CHAIN_V, chain_model

import lmcontrol as lmc
from lmcontrol.errors import InputError, LmcontrolError
from lmcontrol.mdp import certify, restrict

SYSTEM = lmc.systems.cart_pendulum(noise="damping", sigma=0.1)
CHAIN = chain_model()
GRID_MODEL = lmc.discretize(SYSTEM, boxes=(4, 4), samples_per_box=2, seed=0, quiet=True)
NOISE = ("LAPACK", "illegal value", "** On entry", "Traceback")


def _lmc_error(call, argument: str | None = None) -> LmcontrolError:
    with pytest.raises(LmcontrolError) as info:
        call()
    e = info.value
    if argument is not None and isinstance(e, InputError):
        assert argument in e.argument or e.argument in argument, (argument, e.argument, e)
        assert e.fix  # the message says what to do
    return e


# ----------------------------------------------------------------------------- issue 9's list
ISSUE_CASES = {
    "discretize boxes=None": (lambda: lmc.discretize(SYSTEM, boxes=None, quiet=True), "boxes"),
    "discretize boxes='10'": (lambda: lmc.discretize(SYSTEM, boxes="10", quiet=True), "boxes"),
    "discretize boxes=(4.0, 4)": (lambda: lmc.discretize(SYSTEM, boxes=(4.0, 4), quiet=True),
                                  "boxes"),
    "discretize boxes=(True, 4)": (lambda: lmc.discretize(SYSTEM, boxes=(True, 4),
                                                          quiet=True), "boxes"),
    "discretize seed='x'": (lambda: lmc.discretize(SYSTEM, boxes=4, seed="x", quiet=True),
                            "seed"),
    "discretize seed=1.5": (lambda: lmc.discretize(SYSTEM, boxes=4, seed=1.5, quiet=True),
                            "seed"),
    "discretize target=[1.7]": (lambda: lmc.discretize(SYSTEM, boxes=4, target=[1.7],
                                                       quiet=True), "target"),
    "discretize target_radius='x'": (lambda: lmc.discretize(SYSTEM, boxes=4,
                                                            target_radius="x", quiet=True),
                                     "target_radius"),
    "discretize samples_per_box='3'": (lambda: lmc.discretize(SYSTEM, boxes=4,
                                                              samples_per_box="3",
                                                              quiet=True), "samples_per_box"),
    "from_matrices target=None": (lambda: lmc.TransferModel.from_matrices(
        [np.eye(3)], np.ones((1, 3)), None), "target"),
    "from_matrices target=[1.7]": (lambda: lmc.TransferModel.from_matrices(
        [np.eye(3)], np.ones((1, 3)), [1.7]), "target"),
    "from_matrices target='0'": (lambda: lmc.TransferModel.from_matrices(
        [np.eye(3)], np.ones((1, 3)), "0"), "target"),
    "solve gamma=True": (lambda: lmc.solve(CHAIN, gamma=True), "gamma"),
    "solve gamma=nan": (lambda: lmc.solve(CHAIN, gamma=float("nan")), "gamma"),
    "solve gamma='1.5'": (lambda: lmc.solve(CHAIN, gamma="1.5"), "gamma"),
    "solve time_limit='x'": (lambda: lmc.solve(CHAIN, 1.5, time_limit="x"), "time_limit"),
    "solve form='Primal'": (lambda: lmc.solve(CHAIN, 1.5, form="Primal"), "form"),
    "solve verbose=1": (lambda: lmc.solve(CHAIN, 1.5, verbose=1), "verbose"),
    "solve model=None": (lambda: lmc.solve(None, 1.5), "model"),
    "solve solver=None": (lambda: lmc.solve(CHAIN, 1.5, solver=None), None),
    "compare forms='primal'": (lambda: lmc.compare(CHAIN, 1.5, ["pi"], forms="primal"),
                               "forms"),
    "compare forms=('Primal',)": (lambda: lmc.compare(CHAIN, 1.5, ["pi"], forms=("Primal",)),
                                  "forms"),
    "compare solvers='pi'": (lambda: lmc.compare(CHAIN, 1.5, "pi"), "solvers"),
    "certify policy out of range": (lambda: certify(restrict(CHAIN), 1.5, CHAIN_V, CHAIN_THETA,
                                                    policy=np.array([0, 5])), "policy"),
    "certify gamma=nan": (lambda: certify(restrict(CHAIN), float("nan"), CHAIN_V, CHAIN_THETA),
                          "gamma"),
    "certify_policy out of range": (lambda: lmc.certify_policy(CHAIN, [-1, 0, 7], 1.5),
                                    "policy"),
    "certify_policy gamma=True": (lambda: lmc.certify_policy(CHAIN, [-1, 0, 0], True),
                                  "gamma"),
    "gamma_max tol='x'": (lambda: lmc.gamma_max(CHAIN, tol="x"), "tol"),
    "gamma_max verify=1": (lambda: lmc.gamma_max(CHAIN, verify=1), "verify"),
    "simulate steps='x'": (lambda: lmc.simulate(SYSTEM, GRID_MODEL, np.zeros(16, int),
                                                steps="x"), "steps"),
}


@pytest.mark.parametrize("case", ISSUE_CASES)
def test_issue_9_bad_arguments_raise_lmcontrol_errors(case, capfd):
    call, argument = ISSUE_CASES[case]
    _lmc_error(call, argument)
    out, err = capfd.readouterr()
    assert not any(word in out + err for word in NOISE), out + err


def test_simulate_refuses_a_solution_without_a_certified_policy():
    """A non-optimal Solution's policy is never used without a word."""
    sol = lmc.solve(GRID_MODEL, 1.05, "vi", max_iter=1)
    assert not sol.status.has_solution
    e = _lmc_error(lambda: lmc.simulate(SYSTEM, GRID_MODEL, sol, steps=2), "policy")
    assert "no certified policy" in str(e)
    _lmc_error(lambda: lmc.controller(GRID_MODEL, sol), "solution")


def test_simulate_checks_the_domain_against_the_grid():
    moved = lmc.systems.cart_pendulum(noise="damping", sigma=0.1,
                                      domain=((-np.pi, np.pi), (-20.0, 20.0)))
    e = _lmc_error(lambda: lmc.simulate(moved, GRID_MODEL, np.zeros(16, int), steps=1),
                   "system")
    assert "domain" in str(e)


# ----------------------------------------------------------------------------- hypothesis
HOSTILE = st.sampled_from([
    None, True, False, np.True_, "", "10", "x", "primal", b"1", 1j, float("nan"),
    float("inf"), -float("inf"), -1, 0, -0.5, 1.5, 10**30, -(10**30), 2**63, [], [1.7],
    [[1]], (1, "2"), {}, {"a": 1}, object(), np.array([np.nan]), np.array([]),
    np.float64("nan"), np.int64(-3), np.array(["a"]), sp.eye(2).tocsr(), slice(1),
])

# entry point -> (call with keyword arguments, valid keyword arguments)
ENTRY_POINTS = {
    "solve": (lambda kw: lmc.solve(**kw),
              {"model": CHAIN, "gamma": 1.5, "solver": "pi", "form": "primal",
               "time_limit": 30.0, "verbose": False, "raise_on_error": False,
               "verify_claims": True, "bound": True}),
    "gamma_max": (lambda kw: lmc.gamma_max(**kw),
                  {"model": CHAIN, "tol": 1e-6, "max_iter": 100, "time_limit": 10.0,
                   "verify": True}),
    "certify_policy": (lambda kw: lmc.certify_policy(**kw),
                       {"model": CHAIN, "policy": np.array([-1, 0, 0]), "gamma": 1.5}),
    "evaluate_policy": (lambda kw: lmc.mdp.evaluate_policy(**kw),
                        {"model": CHAIN, "policy": np.array([-1, 0, 0]), "gamma": 1.5}),
    "certify": (lambda kw: certify(**kw),
                {"mdp": restrict(CHAIN), "gamma": 1.5, "V": CHAIN_V, "theta": CHAIN_THETA}),
    "from_matrices": (lambda kw: lmc.TransferModel.from_matrices(**kw),
                      {"P": [np.eye(3)], "G": np.ones((1, 3)), "target": [0],
                       "m": None, "controls": None}),
    "discretize": (lambda kw: lmc.discretize(**kw),
                   {"system": SYSTEM, "boxes": (3, 3), "samples_per_box": 2, "seed": 0,
                    "sampling": "random", "exit": "saturate", "target": None,
                    "target_radius": None, "measure": "lebesgue",
                    "keep_noise_matrices": False, "quiet": True}),
    "simulate": (lambda kw: lmc.simulate(**kw),
                 {"system": SYSTEM, "model": GRID_MODEL, "policy": np.zeros(16, int),
                  "samples_per_box": 1, "steps": 2, "seed": 1, "local_controller": "lqr",
                  "target_radius": None, "store_trajectories": 2, "exit": "saturate"}),
    "controller": (lambda kw: lmc.controller(**kw),
                   {"model": GRID_MODEL, "solution": np.zeros(16, int)}),
    "compare": (lambda kw: lmc.compare(**kw),
                {"model": CHAIN, "gamma": 1.5, "solvers": ["pi"], "forms": ("primal",),
                 "time_limit": 10.0}),
    "cart_pendulum": (lambda kw: lmc.systems.cart_pendulum(**kw),
                      {"noise": "damping", "sigma": 0.1, "p": 0.85}),
    "check_farkas": (lambda kw: lmc.mdp.check_farkas(**kw),
                     {"mdp": restrict(CHAIN), "gamma": 1.5, "w": np.ones(2)}),
    "verify_bound": (lambda kw: lmc.mdp.verified.verify_bound(**kw),
                     {"mdp": restrict(CHAIN), "gamma": 1.5, "policy": np.array([0, 0]),
                      "V_policy": CHAIN_V}),
}

HYPO = settings(max_examples=300, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@pytest.mark.parametrize("name", sorted(ENTRY_POINTS))
def test_the_base_arguments_are_valid(name):
    """Each entry point's base arguments work, so a failure below is the hostile value's."""
    call, kwargs = ENTRY_POINTS[name]
    call(dict(kwargs))


@HYPO
@given(data=st.data())
def test_one_hostile_argument_raises_only_lmcontrol_errors(data, capfd):
    name = data.draw(st.sampled_from(sorted(ENTRY_POINTS)), label="entry point")
    call, base = ENTRY_POINTS[name]
    argument = data.draw(st.sampled_from(sorted(base)), label="argument")
    value = data.draw(HOSTILE, label="value")
    kwargs = {**base, argument: value}
    try:
        call(kwargs)
    except LmcontrolError as e:
        if isinstance(e, InputError):
            assert e.fix and str(e)
    # anything else propagates and fails the test
    out, err = capfd.readouterr()
    assert not any(word in out + err for word in NOISE), out + err


def _no_silent_coercion(name: str, argument: str, value: object) -> None:
    call, base = ENTRY_POINTS[name]
    _lmc_error(lambda: call({**base, argument: value}), argument)


@pytest.mark.parametrize("name, argument", [
    ("solve", "gamma"), ("solve", "time_limit"), ("gamma_max", "tol"),
    ("gamma_max", "max_iter"), ("certify_policy", "gamma"), ("discretize", "seed"),
    ("discretize", "samples_per_box"), ("simulate", "steps"), ("simulate", "seed"),
    ("compare", "gamma"), ("cart_pendulum", "sigma"), ("verify_bound", "gamma")])
@pytest.mark.parametrize("value", [True, "1", np.True_])
def test_bools_and_strings_are_not_numbers(name, argument, value):
    _no_silent_coercion(name, argument, value)


@pytest.mark.parametrize("name, argument", [
    ("solve", "verbose"), ("solve", "bound"), ("solve", "raise_on_error"),
    ("discretize", "quiet"), ("discretize", "keep_noise_matrices"), ("gamma_max", "verify")])
@pytest.mark.parametrize("value", [1, 0, "yes", None])
def test_numbers_and_strings_are_not_bools(name, argument, value):
    _no_silent_coercion(name, argument, value)


# ----------------------------------------------------------------------------- malformed matrices
@st.composite
def malformed_csr(draw):
    """A CSR triple for an n x n matrix, valid or corrupted in one of the ways a file or a
    careless user produces."""
    n = draw(st.integers(2, 6))
    dense = draw(st.lists(st.lists(st.floats(0, 1), min_size=n, max_size=n), min_size=n,
                          max_size=n))
    A = sp.csr_matrix(np.array(dense))
    A.data = A.data / max(1.0, float(np.max(np.asarray(A.sum(axis=1)), initial=1.0)))
    data, indices, indptr = A.data.copy(), A.indices.copy(), A.indptr.copy()
    kind = draw(st.sampled_from(["none", "index", "indptr", "data", "lengths", "dtype"]))
    if kind == "index" and indices.size:
        k = draw(st.integers(0, indices.size - 1))
        indices[k] = draw(st.sampled_from([n, n + 1, -1, 2**31 - 1, -(2**31)]))
    elif kind == "indptr":
        k = draw(st.integers(0, n))
        indptr[k] = draw(st.integers(-3, indices.size + 3))
    elif kind == "data" and data.size:
        k = draw(st.integers(0, data.size - 1))
        data[k] = draw(st.sampled_from([np.nan, np.inf, -np.inf, -1e-3, 2.0, 1e308]))
    elif kind == "lengths":
        cut = draw(st.sampled_from(["data", "indices"]))
        if cut == "data":
            data = data[:-1] if data.size else np.ones(1)
        else:
            indices = indices[:-1] if indices.size else np.zeros(1, dtype=np.int32)
    elif kind == "dtype":
        indices = indices.astype(draw(st.sampled_from([float, np.uint8, bool])))
    return n, data, indices, indptr, kind


@settings(max_examples=400, deadline=None, derandomize=True)
@given(malformed_csr())
def test_malformed_matrices_raise_input_error_or_give_a_valid_model(case):
    n, data, indices, indptr, kind = case
    A = sp.csr_matrix((n, n))
    A.data, A.indices, A.indptr = data, indices, indptr
    G = np.ones((1, n))
    try:
        model = lmc.TransferModel.from_matrices([A], G, [0])
    except InputError:
        return
    # accepted: then it is a valid model the kernel can use
    P = model.P[0]
    assert P.indptr[0] == 0 and np.all(np.diff(P.indptr) >= 0) and P.indptr[-1] == P.nnz
    assert P.nnz == 0 or (P.indices.min() >= 0 and P.indices.max() < n)
    assert np.all(np.isfinite(P.data)) and (P.nnz == 0 or P.data.min() >= 0)
    assert float(np.max(np.asarray(P.sum(axis=1)))) <= 1 + 1e-9
    sol = lmc.solve(model, 0.5, "pi")
    assert sol.status in ("optimal", "optimal_inaccurate") and math.isfinite(sol.objective)
