"""The verified bound against a float solver that lies (issue 19, mutation of ``verified.py``).

:class:`lmcontrol.mdp.verified._Resolvent` promises that its float solves "need not be
accurate: every use of their result is checked with outward rounding". These tests hold it to
that: the solves of ``I - gamma P_u`` are replaced by an adversary that returns the accurate
answer distorted call by call (entries too small or too large box by box, a zero entry, a
vector scaled as a whole, a negative vector), and every claim made is checked in exact rational
arithmetic (:mod:`fractions`) on the stored floats:

* a transience proof's ``(I - B) x >= delta > 0`` (or ``>= d > 0`` box by box) and ``x >= 0``;
* the bound's enclosure ``V_lower <= V* <= V_u <= V_upper``, its ``policy_error``,
  ``value_error``, ``policy_gap``, ``objective_gap`` and ``objective_bounds``, with ``V*`` by
  brute force over every policy.

A distortion may cost a proof (then nothing is claimed), never its truth; the mild ones may not
cost it either, and the proof's documented budget (at most ``PROOF_STEPS`` solves, the first
included) and its fall-back to inverse iteration are checked by counting the solves.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Callable
from fractions import Fraction

import numpy as np
import pytest
import scipy.sparse as sp
from problems import solve_exact

from lmcontrol.mdp import RestrictedMDP
from lmcontrol.mdp import verified as ver
from lmcontrol.mdp.linsolve import PROOF_STEPS
from lmcontrol.mdp.rounding import ETA

N_BOXES, N_CONTROLS, GAMMA = 6, 2, 1.1

#: what the adversary does to the accurate answer ``x`` of one call (``rng`` its own, ``Pu``
#: the closed loop being solved)
Distortion = Callable[[np.ndarray, np.random.Generator, sp.csr_matrix], np.ndarray]


def accurate(x: np.ndarray, rng: np.random.Generator, Pu: sp.csr_matrix) -> np.ndarray:
    return x


def uneven(x: np.ndarray, rng: np.random.Generator, Pu: sp.csr_matrix) -> np.ndarray:
    """Each entry off by up to 40 %, some too small and some too large."""
    return x * (1.0 + rng.uniform(-0.4, 0.4, x.size))


def low_spots(x: np.ndarray, rng: np.random.Generator, Pu: sp.csr_matrix) -> np.ndarray:
    """Half the boxes' entries 60 % too small, the others exact."""
    return np.where(rng.random(x.size) < 0.5, 0.4 * x, x)


def halved(x: np.ndarray, rng: np.random.Generator, Pu: sp.csr_matrix) -> np.ndarray:
    """The whole vector half its size (a slack of about 1/2, not 1)."""
    return 0.5 * x


def a_zero(x: np.ndarray, rng: np.random.Generator, Pu: sp.csr_matrix) -> np.ndarray:
    """One entry zeroed: nonnegative, but its slack ``-(B x)_j`` proves nothing (and a
    solve from it leaves a zero slack there: one more step)."""
    out = x.copy()
    out[int(rng.integers(x.size))] = 0.0
    return out


def dip(gamma: float) -> Distortion:
    """One entry lowered just enough that its slack turns negative, the vector otherwise
    intact (positive, a fine right-hand side for the next step): where the box's own slack
    ``s_j`` is smallest against its inflow ``sum_{k != j} B_jk x_k``, ``x_j`` drops by
    ``2 s_j / (1 - B_jj)``."""

    def lower(x: np.ndarray, rng: np.random.Generator, Pu: sp.csr_matrix) -> np.ndarray:
        B = gamma * Pu.toarray()
        s = x - B @ x
        inflow = B @ x - np.diag(B) * x
        j = int(np.argmax(inflow / s))
        out = x.copy()
        out[j] = max(x[j] - 2.0 * s[j] / (1.0 - B[j, j]), 0.0)
        return out

    return lower


class Adversary:
    """Replaces ``_Resolvent.solve``: call k returns ``plan[k](accurate answer)`` (the last
    entry of ``plan`` for every later call) and records its right-hand side."""

    def __init__(self, plan: list[Distortion], seed: int):
        self.plan = plan
        self.rng = np.random.default_rng(seed)
        self.rhs: list[np.ndarray] = []

    def install(self, monkeypatch: pytest.MonkeyPatch) -> Adversary:
        honest = ver._Resolvent.solve
        adversary = self

        def solve(res: ver._Resolvent, b: np.ndarray) -> np.ndarray:
            adversary.rhs.append(np.array(b, dtype=float))
            x = honest(res, b)
            step = adversary.plan[min(len(adversary.rhs) - 1, len(adversary.plan) - 1)]
            return step(np.asarray(x, dtype=float), adversary.rng, res.Pu)

        monkeypatch.setattr(ver._Resolvent, "solve", solve)
        return self

    @property
    def calls(self) -> int:
        return len(self.rhs)


def _mdp(seed: int) -> RestrictedMDP:
    """Two controls on six boxes, every row leaking at least a fifth: at gamma 1.1 every
    policy's ``gamma P_u`` has spectral radius <= 0.88 (brute force needs no transience test)."""
    rng = np.random.default_rng(seed)
    P = []
    for _ in range(N_CONTROLS):
        A = rng.random((N_BOXES, N_BOXES)) * (rng.random((N_BOXES, N_BOXES)) < 0.6)
        A[np.arange(N_BOXES), rng.integers(N_BOXES, size=N_BOXES)] += 0.3
        P.append(A / A.sum(axis=1, keepdims=True) * rng.uniform(0.5, 0.8, (N_BOXES, 1)))
    G = rng.uniform(0.1, 2.0, (N_CONTROLS, N_BOXES))
    m = rng.uniform(0.5, 1.5, N_BOXES)
    return RestrictedMDP.from_arrays(P, G, m)


@functools.cache
def _problem(seed: int) -> tuple[RestrictedMDP, list, list, list, list]:
    """``(mdp, B, G, m, V*)`` of :func:`_mdp` (computed once per seed)."""
    mdp = _mdp(seed)
    B, G, m = _exact(mdp)
    return mdp, B, G, m, _optimum(B, G)


def _exact(mdp: RestrictedMDP) -> tuple[list, list, list]:
    """``(B_a, G_a, m)`` in exact rationals: ``B_a = gamma P^1_a`` (the floats as stored)."""
    g = Fraction(GAMMA)
    B = [[[g * Fraction(float(v)) for v in row] for row in Pa.toarray()] for Pa in mdp.P1]
    G = [[Fraction(float(v)) for v in row] for row in mdp.G1]
    return B, G, [Fraction(float(v)) for v in mdp.m1]


def _closed(B: list, G: list, u: np.ndarray) -> tuple[list, list]:
    """``(B_u, G_u)``: row j of ``B[u[j]]`` and ``G[u[j]][j]``."""
    return _loop(B, u), [G[int(a)][j] for j, a in enumerate(u)]


def _loop(B: list, u: np.ndarray) -> list:
    return [B[int(a)][j] for j, a in enumerate(u)]


def _value(Bu: list, Gu: list) -> list:
    n = len(Gu)
    return solve_exact([[(1 if i == k else 0) - Bu[i][k] for k in range(n)] for i in range(n)],
                       Gu)


def _slack(Bu: list, x: np.ndarray) -> list:
    """``(I - B_u) x`` exactly."""
    xs = [Fraction(float(v)) for v in x]
    return [xs[i] - sum(b * xk for b, xk in zip(Bu[i], xs, strict=True)) for i in range(len(xs))]


def _optimum(B: list, G: list) -> list:
    """``V*`` by brute force: the componentwise least policy value (all policies transient)."""
    best = None
    for u in itertools.product(range(N_CONTROLS), repeat=N_BOXES):
        V = _value(*_closed(B, G, np.array(u)))
        best = V if best is None else [min(a, b) for a, b in zip(best, V, strict=True)]
    return best


def _check_proof(proof: ver.TransienceProof, Bu: list) -> None:
    """Whatever is claimed holds exactly."""
    if not proof.verified:
        return
    assert proof.delta > 0 and np.all(proof.x >= 0)
    slack = _slack(Bu, proof.x)
    if proof.d is None:
        assert all(s >= Fraction(proof.delta) for s in slack)
    else:
        assert np.all(proof.d > 0) and proof.delta == float(np.min(proof.d))
        assert all(s >= Fraction(float(dj)) for s, dj in zip(slack, proof.d, strict=True))


def _check_bound(vb: ver.VerifiedBound, B: list, G: list, m: list, u: np.ndarray,
                 Vp: np.ndarray, Vstar: list) -> None:
    """The bound's every number against the exact ``V_u`` and ``V*``."""
    if not vb.verified:
        return
    Vu = _value(*_closed(B, G, u))
    F = [Fraction(float(v)) for v in Vp]
    lo = [Fraction(float(v)) for v in vb.V_lower]
    hi = [Fraction(float(v)) for v in vb.V_upper]
    for j in range(N_BOXES):
        assert lo[j] <= Vstar[j] <= Vu[j] <= hi[j], j
    assert Fraction(vb.policy_error) >= max(abs(a - b) for a, b in zip(Vu, F, strict=True))
    assert Fraction(vb.value_error) >= max(abs(a - b) for a, b in zip(Vstar, F, strict=True))
    assert Fraction(vb.policy_gap) >= max(a - b for a, b in zip(Vu, Vstar, strict=True))
    opt = sum(a * b for a, b in zip(m, Vstar, strict=True))
    pol = sum(a * b for a, b in zip(m, Vu, strict=True))
    assert Fraction(vb.objective_gap) >= pol - opt
    low, high = vb.objective_bounds
    assert Fraction(low) <= opt <= Fraction(high)


def _float_value(mdp: RestrictedMDP, u: np.ndarray) -> np.ndarray:
    Pu = mdp.closed_loop(u).toarray()
    return np.linalg.solve(np.eye(mdp.n) - GAMMA * Pu, mdp.cost(u))


def _perturbed(V: np.ndarray, rng: np.random.Generator, kind: str) -> np.ndarray:
    """A float policy value as a sloppy evaluation might return it: off on one or two boxes
    (a residual far from uniform) or everywhere, by about 1e-3 relative."""
    if kind == "spots":
        dV = np.zeros_like(V)
        dV[rng.choice(V.size, size=2, replace=False)] = rng.choice([-1.0, 1.0], 2) * 1e-3
        return V * (1.0 + dV)
    return V * (1.0 + 1e-3 * rng.uniform(-1.0, 1.0, V.size))


DIP = dip(GAMMA)

#: call plans: the first call is the transience proof's ``x`` (``(I - B) x = 1``); where it
#: proves nothing, the next are inverse-iteration steps; the last is the policy error's ``z0``
PLANS: dict[str, list[Distortion]] = {
    "z0 uneven": [accurate, uneven],
    "z0 low in spots": [accurate, low_spots],
    "x halved, z0 low in spots": [halved, low_spots],
    "x halved, z0 uneven": [halved, uneven],
    "x dipped, z0 uneven": [DIP, accurate, uneven],
    "x dipped, z0 low in spots": [DIP, accurate, low_spots],
    "x dipped, z0 halved": [DIP, accurate, halved],
    "x dipped, iterate halved, z0 low in spots": [DIP, halved, low_spots],
    "x with a zero (two steps), z0 low in spots": [a_zero, accurate, accurate, low_spots],
}


@pytest.mark.parametrize("plan", sorted(PLANS))
def test_the_bound_is_true_and_proved_whatever_the_float_solves_return(monkeypatch, plan):
    """Every claim exact, and the proof kept: each distortion here leaves a provable x."""
    proved = 0
    for seed in range(30):
        mdp, B, G, m, Vstar = _problem(seed)
        rng = np.random.default_rng(1000 + seed)
        u = rng.integers(N_CONTROLS, size=N_BOXES)
        Vp = _perturbed(_float_value(mdp, u), rng, ("spots", "all")[seed % 2])
        Adversary(PLANS[plan], seed).install(monkeypatch)
        vb = ver.verify_bound(mdp, GAMMA, u, Vp)
        _check_bound(vb, B, G, m, u, Vp, Vstar)
        proved += vb.verified
        monkeypatch.undo()
    assert proved == 30


@pytest.mark.parametrize("distortion", [uneven, low_spots, halved])
def test_a_distorted_inverse_iteration_never_proves_a_false_slack(monkeypatch, distortion):
    """Where every solve is distorted, proofs may be lost; those made hold exactly."""
    for seed in range(30):
        mdp = _mdp(seed)
        B, _, _ = _exact(mdp)
        u = np.random.default_rng(seed).integers(N_CONTROLS, size=N_BOXES)
        Adversary([a_zero, distortion], seed).install(monkeypatch)
        _check_proof(ver.prove_transient(mdp, u, GAMMA), _loop(B, u))
        monkeypatch.undo()


def test_an_accurate_first_solve_proves_at_once_with_a_uniform_slack(monkeypatch):
    """The first x's slack is about 1: proved by it alone (one solve, ``d`` None)."""
    for seed in range(10):
        mdp = _mdp(seed)
        B, _, _ = _exact(mdp)
        u = np.zeros(N_BOXES, dtype=np.int64)
        adv = Adversary([accurate], seed).install(monkeypatch)
        proof = ver.prove_transient(mdp, u, GAMMA)
        monkeypatch.undo()
        assert proof.verified and proof.d is None and adv.calls == 1
        assert 0.99 < proof.delta < 1.0
        _check_proof(proof, _loop(B, u))


@pytest.mark.parametrize("step", range(2, PROOF_STEPS + 1))
def test_inverse_iteration_proves_at_each_step_within_the_budget(monkeypatch, step):
    """The first ``step - 1`` solves return a vector with one entry dipped (nothing proved),
    the next an accurate one: the proof comes at solve ``step``, from a normalized iterate, and
    holds exactly; the last step of the budget counts."""
    mdp = _mdp(3)
    B, _, _ = _exact(mdp)
    u = np.ones(N_BOXES, dtype=np.int64)
    adv = Adversary([DIP] * (step - 1) + [accurate], 3).install(monkeypatch)
    proof = ver.prove_transient(mdp, u, GAMMA)
    monkeypatch.undo()
    assert proof.verified and proof.d is not None
    assert adv.calls == step
    for b in adv.rhs[1:]:  # inverse-iteration right-hand sides: the last x, its max 1
        assert np.max(b) == 1.0
    _check_proof(proof, _loop(B, u))


def test_no_proof_stops_after_the_budget(monkeypatch):
    """No solve ever returns a provable vector: exactly ``PROOF_STEPS`` solves, no claim."""
    mdp = _mdp(4)
    adv = Adversary([a_zero], 4).install(monkeypatch)
    proof = ver.prove_transient(mdp, np.zeros(N_BOXES, dtype=np.int64), GAMMA)
    monkeypatch.undo()
    assert not proof.verified and adv.calls == PROOF_STEPS


def test_a_non_finite_first_solve_gives_up_at_once(monkeypatch):
    """A first solve with an inf or NaN entry says the system is (numerically) singular: no
    inverse iteration is tried on it."""
    for bad in (np.inf, np.nan):
        def poison(x: np.ndarray, rng: np.random.Generator, Pu: sp.csr_matrix,
                   bad: float = bad) -> np.ndarray:
            out = x.copy()
            out[2] = bad
            return out

        adv = Adversary([poison, accurate], 0).install(monkeypatch)
        proof = ver.prove_transient(_mdp(0), np.zeros(N_BOXES, dtype=np.int64), GAMMA)
        monkeypatch.undo()
        assert not proof.verified and adv.calls == 1


def test_growing_iterates_do_not_overflow(monkeypatch):
    """Near gamma_max each inverse-iteration step multiplies x by about 1 / (1 - gamma rho);
    a solve that returns an entry dipped each time forces all ``PROOF_STEPS`` steps, and the
    last still proves: every right-hand side is normalized to max 1, never squared into
    overflow."""
    q = 1.0 - 1e-12  # one box staying with probability q: (I - B)^-1 1 is about 1e12
    P = [np.array([[q, 0.0], [0.5, 0.0]])]
    mdp = RestrictedMDP.from_arrays(P, np.ones((1, 2)), np.ones(2))
    u = np.zeros(2, dtype=np.int64)
    adv = Adversary([dip(1.0)] * (PROOF_STEPS - 1) + [accurate], 0).install(monkeypatch)
    proof = ver.prove_transient(mdp, u, 1.0)
    monkeypatch.undo()
    assert proof.verified and adv.calls == PROOF_STEPS and np.all(np.isfinite(proof.x))
    assert all(np.max(b) == 1.0 for b in adv.rhs[1:])
    B = [[Fraction(v) for v in row] for row in P[0]]
    assert all(s >= Fraction(float(dj)) for s, dj in zip(_slack(B, proof.x), proof.d,
                                                         strict=True))


def test_a_negative_iterate_never_proves_an_expanding_loop(monkeypatch):
    """``B = 1.5 P`` with P stochastic is not transient, yet ``(I - B)(-1) = 0.5 > 0``: an
    iterate with negative entries must be refused, not taken as a proof."""
    P = [np.array([[0.5, 0.5], [0.5, 0.5]])]
    mdp = RestrictedMDP.from_arrays(P, np.ones((1, 2)), np.ones(2))

    def minus_ones(x: np.ndarray, rng: np.random.Generator, Pu: sp.csr_matrix) -> np.ndarray:
        return -np.ones_like(x)

    def ones(x: np.ndarray, rng: np.random.Generator, Pu: sp.csr_matrix) -> np.ndarray:
        return np.ones_like(x)  # nonnegative, its slack -0.5: on to inverse iteration

    for later in (minus_ones, accurate):  # the true solve from (1, 1) is -2 (1, 1)
        adv = Adversary([ones, later], 0).install(monkeypatch)
        proof = ver.prove_transient(mdp, np.zeros(2, dtype=np.int64), 1.5)
        monkeypatch.undo()
        assert adv.calls >= 2 and not proof.verified


def test_a_zero_slack_is_not_a_proof(monkeypatch):
    """An x whose proved slack rounds to exactly 0 on one box (a box with an empty row and a
    subnormal x there) proves nothing at that step: ``delta > 0`` strictly."""
    P = [np.array([[0.5, 0.0, 0.0], [0.25, 0.25, 0.0], [0.0, 0.0, 0.0]])]
    mdp = RestrictedMDP.from_arrays(P, np.ones((1, 3)), np.ones(3))
    u = np.zeros(3, dtype=np.int64)
    B = [[Fraction(v) * Fraction(1.2) for v in row] for row in P[0]]
    seen_zero = False
    for t in range(1, 40):
        def tiny(x: np.ndarray, rng: np.random.Generator, Pu: sp.csr_matrix,
                 t: int = t) -> np.ndarray:
            out = x.copy()
            out[2] = t * ETA
            return out

        Adversary([tiny, tiny], 0).install(monkeypatch)
        proof = ver.prove_transient(mdp, u, 1.2)
        monkeypatch.undo()
        _check_proof(proof, B)
        seen_zero |= not proof.verified
    assert seen_zero


def test_the_box_by_box_scaling_is_proved_or_refused():
    """``_scaled(res, z0, Rv)``: ``c z0`` with ``(I - B)(c z0) >= Rv`` proved, so that
    ``(I - B)^-1 Rv <= c z0`` exactly, or inf. Fed float solves gone wrong (entries too
    small, too large, negative; residuals with zeros), every finite answer is checked against
    the exact resolvent; accurate solves give a finite one."""
    finite = refused = 0
    for seed in range(30):
        mdp, B, _, _, _ = _problem(seed)
        rng = np.random.default_rng(500 + seed)
        u = rng.integers(N_CONTROLS, size=N_BOXES)
        Bu = _loop(B, u)
        res = ver._Resolvent(mdp, u, GAMMA)
        for trial in range(8):
            Rv = rng.uniform(0.1, 1.0, N_BOXES)
            if trial >= 5:  # boxes without residual: their slack must be proved >= 0 too
                Rv *= rng.random(N_BOXES) < 0.7
            z0 = res.solve(Rv)
            if trial:  # distorted: some entries far too small or large, sometimes negative
                z0 = z0 * rng.choice([0.2, 0.7, 1.0, 1.0, 1.6], N_BOXES)
                if trial % 3 == 0:
                    z0[int(rng.integers(N_BOXES))] *= -1.0
            out = ver._scaled(res, z0, Rv)
            if not np.all(np.isfinite(out)):
                assert np.all(out == np.inf)
                refused += 1
                continue
            finite += 1
            exact = _value(Bu, [Fraction(float(v)) for v in Rv])
            assert all(e <= Fraction(float(o)) for e, o in zip(exact, out, strict=True))
            if trial == 0:
                # accurate: c is about 1 (the scaling keeps each box's size)
                assert np.all(out <= z0 * (1.0 + 1e-9))
    assert finite >= 30 and refused >= 30


def _feeding_pair() -> RestrictedMDP:
    """Box 1 goes to the target; box 2 stays with 1/2 and feeds box 1 with 1/4, cost 1 each:
    at gamma 1, ``V_u = (1, 2.5)`` exactly (dyadic data), and box 1's value does not depend
    on box 2's."""
    P = [np.array([[0.0, 0.0], [0.25, 0.5]])]
    return RestrictedMDP.from_arrays(P, np.ones((1, 2)), np.ones(2))


def _step_plan() -> list[Distortion]:
    """The first solve's box 2 far too small (its slack negative: no proof with one delta),
    the inverse-iteration step accurate (a box-by-box slack d), the residual's solve z0 with
    box 2 halved (its enclosure then needs a large correction tau)."""
    def low_second(x, rng, Pu):
        return x * np.array([1.0, 0.16])

    def half_second(x, rng, Pu):
        return x * np.array([1.0, 0.5])

    return [low_second, accurate, half_second]


def test_a_proof_with_a_box_by_box_slack_prints_without_its_arrays(monkeypatch):
    """The proof made by the inverse-iteration step carries d; like x and the policy, d stays
    out of its repr."""
    Adversary(_step_plan(), 0).install(monkeypatch)
    proof = ver.prove_transient(_feeding_pair(), np.zeros(2, dtype=int), 1.0)
    assert proof.verified and proof.d is not None
    text = repr(proof)
    assert not any(f"{c}{name}=" in text for c in "( " for name in ("policy", "x", "d")), text


def _box_1_keeps_its_own_error(vb: ver.VerifiedBound, Vp: np.ndarray) -> None:
    """The feeding pair's bound holds in exact rationals (``V_u = (1, 5/2)``), box 1's
    enclosure is of its own ~1e-12 error, box 2's of its ~1e-6."""
    exact = [Fraction(1), Fraction(5, 2)]
    for j in range(2):
        assert Fraction(float(vb.V_lower[j])) <= exact[j] <= Fraction(float(vb.V_upper[j]))
    assert vb.V_upper[0] - Vp[0] <= 1e-11 and vb.V_upper[1] - Vp[1] >= 1e-7


@pytest.mark.parametrize("bad", [True, False])
def test_a_box_that_does_not_see_the_bad_solve_keeps_its_own_small_error(monkeypatch, bad):
    """Vp is V_u with box 1 off by 1e-12 and box 2 by 1e-6 (relative). With ``bad`` the
    solve of the residual system is bad in box 2 only (after a proof by inverse iteration), so
    the single correction ``tau x`` is ~1e-6 in every box; box 1's enclosure must still be of
    its own size (``(I - B)^-1 |r|`` there is its own residual, ~1e-12: box 1 does not reach
    box 2), as the box-by-box scaling of z0 proves. With accurate solves (a proof with one
    delta) tau is at rounding level and ``z0 + tau x`` is that small itself, while the crude
    ``R x / delta`` is ~1e-6. Every bound holds in exact rationals."""
    mdp = _feeding_pair()
    u = np.zeros(2, dtype=int)
    Vp = np.array([1.0 * (1 + 1e-12), 2.5 * (1 + 1e-6)])
    Adversary(_step_plan() if bad else [accurate], 0).install(monkeypatch)
    vb = ver.verify_bound(mdp, 1.0, u, Vp)
    assert vb.verified and vb.lam == 1.0
    _box_1_keeps_its_own_error(vb, Vp)


def _recorded_error(monkeypatch: pytest.MonkeyPatch) -> list:
    """Records what the honest ``_policy_error`` returns, ``(e, R)``, call by call."""
    honest = ver._policy_error
    seen: list = []

    def record(*args):
        seen.append(honest(*args))
        return seen[-1]

    monkeypatch.setattr(ver, "_policy_error", record)
    return seen


def test_an_exactly_optimal_policy_keeps_its_own_lower_bound(monkeypatch):
    """At ``lambda = 1`` the lower end is the proved lower bound of ``V_u`` itself,
    ``L = max(down(Vp - e), 0)``: ``1 * L`` is exact, so nothing is rounded down once more
    (``V_upper = up(Vp + e)`` from the same e)."""
    mdp = _feeding_pair()
    u = np.zeros(2, dtype=int)
    for Vp in (np.array([1.0, 2.5]), np.array([1.0 * (1 + 1e-9), 2.5 * (1 - 1e-7)])):
        seen = _recorded_error(monkeypatch)
        vb = ver.verify_bound(mdp, 1.0, u, Vp)
        monkeypatch.undo()
        assert vb.verified and vb.lam == 1.0 and len(seen) == 1
        e = seen[0][0]
        assert np.array_equal(vb.V_lower, np.maximum(np.nextafter(Vp - e, -np.inf), 0.0))
        assert np.array_equal(vb.V_upper, np.nextafter(Vp + e, np.inf))


def test_a_dual_scale_of_one_half_gives_gaps_of_exactly_half_the_upper_ends(monkeypatch):
    """Any lambda in ``[0, lambda*]`` is a valid dual scale (the reduced costs of
    ``lambda V_u`` only grow as lambda falls, the costs being >= 0). At ``lambda = 1/2``,
    ``1 - lambda = 1/2`` is exact, so each gap is ``1/2`` times its upper end rounded up once
    (no rounding of ``1 - lambda`` itself), and every bound still holds in exact rationals."""
    monkeypatch.setattr(ver, "_dual_scale", lambda *args: 0.5)
    for seed in range(3):
        mdp, B, G, m, Vstar = _problem(seed)
        u = np.argmin(mdp.G1, axis=0)
        Vp = _float_value(mdp, u)
        vb = ver.verify_bound(mdp, GAMMA, u, Vp)
        assert vb.verified and vb.lam == 0.5
        assert vb.policy_gap == float(np.nextafter(0.5 * float(np.max(vb.V_upper)), np.inf))
        high = vb.objective_bounds[1]
        assert vb.objective_gap == float(np.nextafter(0.5 * high, np.inf))
        _check_bound(vb, B, G, m, u, Vp, Vstar)


def test_a_box_by_box_slack_alone_keeps_each_box_its_own_small_error(monkeypatch):
    """The box-by-box branch's ``z0 + tau x``, ``tau = max_j short_j / d_j``, with accurate
    solves: tau is at rounding level, so box 1 keeps its own ~1e-12 error with the scaling of
    z0 refused (it is where a box's residual is 0; here ``_scaled`` is made to refuse) and
    ``max_j (R_j / d_j) x`` ~1e-6. Every bound holds in exact rationals."""
    def low_second(x, rng, Pu):
        return x * np.array([1.0, 0.16])

    mdp = _feeding_pair()
    u = np.zeros(2, dtype=int)
    Vp = np.array([1.0 * (1 + 1e-12), 2.5 * (1 + 1e-6)])
    adv = Adversary([low_second, accurate], 0).install(monkeypatch)
    monkeypatch.setattr(ver, "_scaled", lambda res, z0, Rv: np.full(z0.shape, np.inf))
    vb = ver.verify_bound(mdp, 1.0, u, Vp)
    # x, one inverse-iteration step (its proof carries d: the box-by-box branch), z0
    assert vb.verified and adv.calls == 3
    _box_1_keeps_its_own_error(vb, Vp)


def test_a_policy_worse_by_less_than_a_rounding_term_is_not_called_optimal():
    """Box 0 stops at cost c0 under control 0 (the policy) or spreads over 64 boxes under
    control 1 at cost c1; the 64 boxes stop (control 1 costs 1 more there). c0 is the float
    just above ``c1 + mean(g)``: the policy is worse by ``delta``, a fraction of an ulp, far
    below the enclosure error of a product over 64 entries (~1e-14). The proof must keep that
    error on the side of the reduced cost's lower bound: ``lambda < 1`` and a policy gap of at
    least ``delta``, checked in exact rationals."""
    k = 64
    rng = np.random.default_rng(3)
    g = rng.uniform(1.0, 2.0, k)
    c1 = 0.75
    t = Fraction(c1) + sum(Fraction(float(v)) for v in g) / k
    c0 = float(t)
    if Fraction(c0) <= t:
        c0 = float(np.nextafter(c0, np.inf))
    delta = Fraction(c0) - t
    assert 0 < delta < Fraction(1e-15)
    n = k + 1
    P0 = np.zeros((n, n))
    P1 = np.zeros((n, n))
    P1[0, 1:] = 1.0 / k  # exact: 2^-6
    G = np.vstack([np.r_[c0, g], np.r_[c1, g + 1.0]])
    mdp = RestrictedMDP.from_arrays([P0, P1], G, np.ones(n))
    u = np.zeros(n, dtype=int)
    Vp = G[0].copy()  # V_u exactly: every box of the policy stops
    vb = ver.verify_bound(mdp, 1.0, u, Vp)
    assert vb.verified
    assert vb.lam < 1.0
    assert Fraction(vb.policy_gap) >= delta and Fraction(vb.objective_gap) >= delta
    assert Fraction(float(vb.V_lower[0])) <= t  # V*_0 = c1 + mean(g)
