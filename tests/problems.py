"""Shared test problems with known answers (as cvxpy's ``solver_test_helpers.py`` does).

* :func:`chain_model` -- the 3-box chain, solved by hand (optimum, V, theta, reduced costs);
* :func:`tie_model` -- two controls tie on one box (a face of optimal solutions);
* :func:`trap_model` -- a box no control can leave (infeasible for every gamma >= 1);
* :func:`leak_chain` -- one box that stays with probability q[a] (gamma_max = 1 / min q);
* :func:`random_model` -- random sparse MDPs;
* :func:`dense_dual` / :func:`brute_force_rho` -- independent dense references;
* :func:`pick_gamma` -- a gamma where a model's LP is feasible and well conditioned;
* :func:`solved_pendulum` -- the paper's Case 1 on a small grid, with its certified solution.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.optimize import linprog

import lmcontrol as lmc

# ----------------------------------------------------------------------------- the 3-box chain
#: Box 0 is the target. Control 0 ("go") moves box 2 -> 1 -> 0 at cost 1; control 1 ("stay")
#: keeps every box at cost 2.
GO = np.array([[1.0, 0, 0], [1, 0, 0], [0, 1, 0]])
STAY = np.eye(3)
CHAIN_GAMMA = 1.5
#: By hand at gamma = 1.5 on the restricted boxes (1, 2) with m = (1, 1):
#: dual: V1 <= 1.5*0 + 1 (go) and V1 <= 1.5 V1 + 2 (stay, i.e. V1 >= -4), so V1 = 1;
#: V2 <= 1.5 V1 + 1 = 2.5 and V2 <= 1.5 V2 + 2, so V2 = 2.5; m'V = 3.5.
CHAIN_V = np.array([1.0, 2.5])
#: primal with theta^stay = 0: box 2 receives nothing, theta^go_2 = m_2 = 1; box 1 receives
#: gamma theta^go_2, theta^go_1 = 1 + 1.5 = 2.5; cost 2.5 + 1 = 3.5.
CHAIN_THETA = np.array([[2.5, 1.0], [0.0, 0.0]])
#: reduced costs s^a = G^a + gamma P^a V - V: s^go = (0, 0), s^stay = (2.5, 3.25).
CHAIN_S = np.array([[0.0, 0.0], [2.5, 3.25]])
CHAIN_OBJ = 3.5


def chain_model(p_exit: float = 1.0, go_first: bool = True) -> lmc.TransferModel:
    """The 3-box chain. With ``p_exit < 1`` box 1 reaches the target only with that
    probability (else stays): the largest stabilizable gamma is then ``1 / (1 - p_exit)``.
    ``go_first=False`` swaps the two controls (go becomes index 1)."""
    go = GO.copy()
    go[1] = [p_exit, 1 - p_exit, 0]
    G = np.array([[0.0, 1, 1], [0, 2, 2]])
    if go_first:
        return lmc.TransferModel.from_matrices([go, STAY], G, [0])
    return lmc.TransferModel.from_matrices([STAY, go], G[::-1].copy(), [0])


def tie_model() -> lmc.TransferModel:
    """Two controls tie on box 1.

    Box 0 is the target. Control 0: box 1 -> target at cost 1, box 2 -> box 1 at cost 1.
    Control 1: box 1 -> target at cost 1 (the tie), box 2 stays at cost 2.
    At gamma = 1.5 with m = (1, 1): V1 = 1 (either control), V2 = 1 + 1.5 * V1 = 2.5,
    objective 3.5. theta^0_2 = 1 and box 1 carries m_1 + 1.5 * theta^0_2 = 2.5 in total, split
    between the two controls in any proportion (a face of optimal solutions).
    """
    P0 = np.array([[1.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    P1 = np.array([[1.0, 0, 0], [1, 0, 0], [0, 0, 1]])
    G = np.array([[0.0, 1, 1], [0, 1, 2]])
    return lmc.TransferModel.from_matrices([P0, P1], G, [0])


def trap_model() -> lmc.TransferModel:
    """Box 2 can never leave itself under any control: infeasible for every gamma >= 1."""
    P0 = np.array([[1.0, 0, 0], [1, 0, 0], [0, 0, 1]])
    G = np.array([[0.0, 1, 1], [0, 2, 2]])
    return lmc.TransferModel.from_matrices([P0, np.eye(3)], G, [0])


def leak_chain(q: tuple[float, ...], G: tuple[float, ...] | None = None) -> lmc.TransferModel:
    """Box 0 target; box 1 stays with probability q[a] under control a, else hits the target:
    ``gamma_max = 1 / min_a q[a]``."""
    P = [np.array([[1.0, 0.0], [1 - qa, qa]]) for qa in q]
    Gm = np.ones((len(q), 2)) if G is None else np.array([[1.0, g] for g in G])
    return lmc.TransferModel.from_matrices(P, Gm, [0])


def leak_cycle(n: int, q: float) -> lmc.TransferModel:
    """Box 0 target; boxes 1..n a cycle (box i to box i+1, box n back to box 1 with
    probability q, else to the target), one control, cost 1: ``rho(P^1) = q^(1/n)``. A hair
    below ``gamma_max = q^(-1/n)`` its value and measure span ``1/q`` (twenty orders for q =
    1e-20)."""
    P = np.zeros((n + 1, n + 1))
    P[0, 0] = 1.0
    for i in range(1, n):
        P[i, i + 1] = 1.0
    P[n, 1], P[n, 0] = q, 1.0 - q
    return lmc.TransferModel.from_matrices([P], np.ones((1, n + 1)), [0])


# ----------------------------------------------------------------------------- random MDPs
def random_model(seed: int, N: int, M: int, n_target: int = 1, g_high: float = 10.0,
                 random_m: bool = True) -> lmc.TransferModel:
    """Random row-stochastic MDP: each row spreads over 1-3 random boxes; boxes 0.. are target.

    Costs are uniform on [0.1, g_high]; m is uniform on [0.5, 2] (or all ones).
    """
    rng = np.random.default_rng(seed)
    P = []
    for _ in range(M):
        A = np.zeros((N, N))
        for i in range(N):
            k = int(rng.integers(1, 4))
            cols = rng.choice(N, size=min(k, N), replace=False)
            A[i, cols] = rng.random(cols.size) + 0.05
            A[i] /= A[i].sum()
        P.append(A)
    G = rng.uniform(0.1, g_high, size=(M, N))
    m = rng.uniform(0.5, 2.0, size=N) if random_m else None
    return lmc.TransferModel.from_matrices(P, G, np.arange(n_target), m=m)


# ----------------------------------------------------------------------------- references
def restricted_dense(model: lmc.TransferModel) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """``(P1, G1, m1)`` as dense arrays, computed here from the model (not by lmcontrol)."""
    keep = np.setdiff1d(np.arange(model.n_boxes), model.target)
    P1 = [Pa.toarray()[np.ix_(keep, keep)] for Pa in model.P]
    return P1, np.asarray(model.G)[:, keep], np.asarray(model.m)[keep]


def dense_dual(model: lmc.TransferModel, gamma: float) -> tuple[np.ndarray, float]:
    """Independent answer: the dual LP max m'V s.t. (I - gamma P_a) V <= G_a, written densely
    for scipy's linprog."""
    P1, G1, m1 = restricted_dense(model)
    n = m1.size
    A = np.vstack([np.eye(n) - gamma * Pa for Pa in P1])
    res = linprog(-m1, A_ub=A, b_ub=G1.ravel(), bounds=[(None, None)] * n, method="highs")
    assert res.status == 0, res.message
    return res.x, float(m1 @ res.x)


def solve_exact(A: list, b: list) -> list:
    """``A^{-1} b`` by Gauss-Jordan elimination in exact rationals (``fractions.Fraction``
    entries; A square and nonsingular): the exact reference of the verified-bound tests."""
    n = len(b)
    M = [list(A[i]) + [b[i]] for i in range(n)]
    for c in range(n):
        p = next(r for r in range(c, n) if M[r][c] != 0)
        M[c], M[p] = M[p], M[c]
        for r in range(n):
            if r != c and M[r][c] != 0:
                f = M[r][c] / M[c][c]
                M[r] = [a - f * b_ for a, b_ in zip(M[r], M[c], strict=True)]
    return [M[i][n] / M[i][i] for i in range(n)]


def brute_force_rho(model: lmc.TransferModel) -> float:
    """min over every policy of the spectral radius of P^1_u (dense eigenvalues)."""
    dense, _, _ = restricted_dense(model)
    n = dense[0].shape[0]
    best = np.inf
    for u in itertools.product(range(len(dense)), repeat=n):
        Pu = np.stack([dense[a][j] for j, a in enumerate(u)])
        best = min(best, float(np.max(np.abs(np.linalg.eigvals(Pu)))))
    return best


def pick_gamma(model: lmc.TransferModel) -> float:
    """A gamma at which the LP is feasible and not too ill-conditioned."""
    gm = lmc.gamma_max(model, tol=1e-6)
    if gm.method == "reachability":
        return 0.9
    if not np.isfinite(gm.lower):
        return 1.5
    if gm.lower <= 1.0:
        return 0.7 * gm.lower
    # at most 0.95 gamma_max: value iteration contracts like gamma / gamma_max, and a gamma
    # within 1e-4 of gamma_max (1 + 0.7 (gamma_max - 1) for gamma_max = 1.0001) ran it into
    # its iteration limit, an honest time_limit
    return min(1.0 + 0.7 * (gm.lower - 1.0), 0.95 * gm.lower)


def solved_pendulum(boxes: int, samples: int = 3) -> tuple:
    """``(system, model, solution)``: Case 1 on ``boxes x boxes`` boxes (4 RK4 substeps),
    solved by certified policy iteration at gamma = 1.05."""
    system = lmc.systems.cart_pendulum(noise="damping", sigma=0.1, substeps=4)
    model = lmc.discretize(system, boxes=(boxes, boxes), samples_per_box=samples, quiet=True)
    sol = lmc.solve(model, gamma=1.05, solver="pi")
    assert sol.ok, sol.summary()
    return system, model, sol


def count_sweeps(monkeypatch, mdp, script=None) -> list[int]:
    """Count ``mdp.min_products`` calls (one Bellman sweep each) for the rest of a test; with
    ``script`` (sweep number -> policy), return that policy instead of the computed one (the
    products are the real ones)."""
    calls: list[int] = []
    real = type(mdp).min_products

    def counted(self, x):
        u, Tx = real(self, x)
        calls.append(1)
        return (u if script is None else script(len(calls))), Tx

    monkeypatch.setattr(type(mdp), "min_products", counted)
    return calls


def recorded(name: str, calls: list) -> object:
    """``lmcontrol.kernels.<name>`` wrapped to append ``(name, answered)`` to ``calls`` at each
    call (``answered``: the compiled path gave a result rather than None, which sends its
    caller to numpy); monkeypatch it in to see which path ran."""
    real = getattr(lmc.kernels, name)

    def call(*args):
        out = real(*args)
        calls.append((name, out is not None))
        return out
    return call
