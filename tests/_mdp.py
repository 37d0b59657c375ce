"""Random small Markov decision problems shared by the solver tests."""

from __future__ import annotations

import numpy as np

import lmcontrol as lmc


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
