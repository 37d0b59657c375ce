"""One copy of the nonzeros from the build to the certificate (issue 21): 32-bit and 64-bit
index paths give the same model and the same answers; the chain reads the model's matrices in
place (restrict, solve and certificate allocate no copy of them: tracemalloc's peak of each
stage against bounds computed from the model's size), and gives the answers of the stacked copy
that small chains get, bit for bit."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
import scipy.sparse as sp
from problems import recorded

import lmcontrol as lmc
from lmcontrol.mdp import certify_policy, restrict
from lmcontrol.model import transfer

SYSTEM = lmc.systems.cart_pendulum(noise="damping", sigma=0.1)


def _build(boxes: tuple[int, int], samples: int) -> lmc.TransferModel:
    return lmc.discretize(SYSTEM, boxes=boxes, samples_per_box=samples, seed=0, quiet=True,
                          substeps=3)


def _matrix_bytes(A: sp.csr_matrix) -> int:
    return A.data.nbytes + A.indices.nbytes + A.indptr.nbytes


def test_32_and_64_bit_indices_give_the_same_model_and_answers(monkeypatch, tmp_path):
    small = _build((24, 24), 4)
    assert all(P.indices.dtype == np.int32 == P.indptr.dtype for P in small.P)
    mdp32 = restrict(small)
    assert mdp32.stacked.indices.dtype == np.int32
    sol32 = lmc.solve(small, gamma=1.05, solver="pi")
    monkeypatch.setattr(transfer, "INDEX32_MAX", 0)  # every index array in 64 bits
    wide = _build((24, 24), 4)
    assert all(P.indices.dtype == np.int64 == P.indptr.dtype for P in wide.P)
    mdp64 = restrict(wide)
    assert mdp64.stacked.indices.dtype == np.int64
    loaded = lmc.TransferModel.load(small.save(tmp_path / "m.npz"))  # read back: checked
    for other in (wide, loaded):
        assert other.digest == small.digest  # the saved bytes do not depend on the layout
        for A, B in zip(small.P, other.P, strict=True):
            np.testing.assert_array_equal(A.indptr, B.indptr)
            np.testing.assert_array_equal(A.indices, B.indices)
            np.testing.assert_array_equal(A.data, B.data)
        sol = lmc.solve(other, gamma=1.05, solver="pi")
        assert sol.status == sol32.status == "optimal"
        np.testing.assert_array_equal(sol.policy, sol32.policy)
        np.testing.assert_array_equal(sol.V, sol32.V)  # bit for bit
        np.testing.assert_array_equal(sol.mu, sol32.mu)
    for name in ("indptr", "indices", "data"):
        np.testing.assert_array_equal(getattr(mdp32.stacked, name), getattr(mdp64.stacked, name))
    V = np.linspace(0.0, 1.0, mdp32.n)
    for f in (lambda m: m.bellman(V, 1.05), lambda m: m.min_products(V)):
        for x, y in zip(f(mdp32), f(mdp64), strict=True):
            np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("engine", ["compiled", "numpy"])
def test_restrict_matches_slicing_the_model_and_shares_its_views(monkeypatch, engine):
    """The one-pass restriction (compiled, :func:`lmcontrol.kernels.chain_counts` and
    :func:`~lmcontrol.kernels.chain_rows`, and in numpy) against scipy's row and column
    slicing of each P[a]; P1[a] are views of the stacked arrays, the model's P[a] own exactly
    their entries."""
    model = _build((30, 30), 6)
    used: list = []
    for name in ("chain_counts", "chain_rows"):
        monkeypatch.setattr(lmc.kernels, name, recorded(name, used))
    if engine == "numpy":
        monkeypatch.setattr(lmc.kernels, "NUMBA_AVAILABLE", False)
    elif not lmc.kernels.NUMBA_AVAILABLE:
        pytest.skip("numba is not installed")
    mdp = restrict(model)
    assert used == [("chain_counts", engine == "compiled"), ("chain_rows", engine == "compiled")]
    keep = model.nontarget
    for a, Pa in enumerate(model.P):
        assert Pa.data.size == Pa.nnz  # no spare capacity left in the model
        ref = Pa[keep][:, keep].tocsr()
        ref.sort_indices()
        P1 = mdp.P1[a]
        assert np.shares_memory(P1.data, mdp.stacked.data)
        np.testing.assert_array_equal(P1.indptr, ref.indptr)
        np.testing.assert_array_equal(P1.indices, ref.indices)
        np.testing.assert_array_equal(P1.data, ref.data)
        into = np.asarray(Pa[keep][:, model.target].sum(axis=1)).ravel() > 0
        np.testing.assert_array_equal(mdp.into_target[a], into)
    # |A| of the nonnegative, read-only stacked matrix reads the same nonzeros; a derived
    # matrix with negative entries gets its true absolute value
    assert abs(mdp.stacked) is mdp.stacked
    neg = mdp.stacked * -1.0
    assert type(neg) is type(mdp.stacked)  # scipy keeps the class of derived matrices
    neg.data.setflags(write=False)
    assert abs(neg) is not neg
    np.testing.assert_array_equal(abs(neg).data, mdp.stacked.data)
    loop = mdp.closed_loop(np.zeros(mdp.n, np.int64))  # writable: a new matrix, as usual
    assert abs(loop) is not loop and (abs(loop) != loop).nnz == 0


def _traced_peak(fn) -> int:  # noqa: ANN001
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.fixture(scope="module")
def mid() -> lmc.TransferModel:
    return _build((120, 120), 10)


def test_no_stage_copies_the_nonzeros(mid, monkeypatch):
    """The chain reads the model's matrices in place: restrict allocates a few ``(M, N)``
    count arrays and one chunk's temporaries, not the stacked matrix; the solve and the
    certificate with the verified bound never make it and stay below one more copy of the
    model's nonzeros at their peaks (the old layout copied them into a stacked matrix, made a
    box-major copy for the sweeps, a second copy for ``|A|`` in the verified bound and two
    for each closed loop)."""
    model = mid
    from lmcontrol.mdp import graph, restricted

    # the pieces read at a time, small against this grid's 2.7 M entries (their temporaries
    # are fixed: a few MiB at the defaults, whatever the model's size); the chain in place
    # from its first entry (by default a chain this small also gets a stacked copy)
    monkeypatch.setattr(restricted, "IN_PLACE_MIN", 0)
    monkeypatch.setattr(restricted, "RESTRICT_CHUNK", 2**17)
    monkeypatch.setattr(graph, "CHUNK", 2**17)
    # the same stages once on a small model first, so that numba compiles its kernels (with a
    # cold cache, on a fresh machine) outside the traced regions
    small = _build((8, 8), 2)
    restrict(small)
    certify_policy(small, lmc.solve(small, gamma=1.05, solver="pi").policy, 1.05, bound=True)
    holder = {}
    peak = _traced_peak(lambda: holder.setdefault("mdp", restrict(model)))
    mdp = holder["mdp"]
    size = sum(_matrix_bytes(P) for P in model.P)
    vectors = 8 * mdp.M * model.n_boxes
    chunk = 32 * min(restricted.RESTRICT_CHUNK, max(P.nnz for P in model.P))
    print(f"restrict: traced peak {peak / 2**20:.1f} MiB, model {size / 2**20:.1f} MiB")
    assert peak <= chunk + 4 * vectors < size / 2, (peak, size)
    for B, P in zip(mdp.blocks, model.P, strict=True):
        assert np.shares_memory(B.data, P.data) and np.shares_memory(B.indices, P.indices)
    sol = {}
    peak = _traced_peak(lambda: sol.setdefault("s", lmc.solve(model, gamma=1.05, solver="pi")))
    assert sol["s"].status == "optimal"
    print(f"solve: traced peak {peak / 2**20:.1f} MiB")
    assert peak < size, (peak, size)
    mdp.forget_evaluations()
    cert = {}
    peak = _traced_peak(lambda: cert.setdefault("c", certify_policy(model, sol["s"].policy,
                                                                    1.05, bound=True)))
    assert cert["c"].ok and cert["c"].bound is not None and cert["c"].bound.verified
    print(f"certificate: traced peak {peak / 2**20:.1f} MiB")
    assert peak < size, (peak, size)
    assert "stacked" not in mdp.__dict__  # never made: no stage read it
    assert mdp.stacked.nnz == mdp.nnz  # made on request (the LP backends)


def test_the_build_holds_one_copy_of_the_nonzeros():
    """The build's traced peak: the model once (12 bytes an entry), its growth margin and one
    block's arrays, not the blocks' rows and a concatenated copy beside them."""
    _build((6, 6), 2)  # compiled (or loaded) before anything is traced
    model = {}
    peak = _traced_peak(lambda: model.setdefault("m", lmc.discretize(
        SYSTEM, boxes=(80, 80), samples_per_box=10, seed=0, quiet=True, substeps=3,
        chunk_samples=2**16)))
    m = model["m"]
    size = sum(_matrix_bytes(P) for P in m.P)
    assert size <= 12.5 * sum(P.nnz for P in m.P) + 8 * m.n_controls * (m.n_boxes + 1)
    block = 2**16 * 8 * 20  # one block's images, points and index arrays (generous)
    print(f"build: traced peak {peak / 2**20:.1f} MiB, model {size / 2**20:.1f} MiB")
    assert peak <= 1.3 * size + block + 8 * (m.G.size + 20 * m.n_boxes), (peak, size)


def test_the_in_place_chain_and_its_stacked_copy_give_the_same_answers_bit_for_bit(
        monkeypatch):
    """A small chain gets a stacked copy (one pass per product), a large one is read in place
    from the model's matrices (a pass per control): every answer the same, bit for bit."""
    from lmcontrol.mdp import gamma_max, restricted

    small = _build((24, 24), 4)
    copied = restrict(small)
    assert not copied._in_place
    monkeypatch.setattr(restricted, "IN_PLACE_MIN", 0)
    twin = _build((24, 24), 4)
    shared = restrict(twin)
    assert shared._in_place
    for gamma in (1.05, 1.2):
        a = lmc.solve(small, gamma=gamma, solver="pi")
        b = lmc.solve(twin, gamma=gamma, solver="pi")
        assert a.status == b.status
        for name in ("V", "mu", "policy", "theta"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        np.testing.assert_equal(a.certificate.to_dict(), b.certificate.to_dict())  # NaN = NaN
        ca = certify_policy(small, a.policy, gamma, bound=True)
        cb = certify_policy(twin, b.policy, gamma, bound=True)
        np.testing.assert_equal(ca.to_dict(), cb.to_dict())
    ga, gb = gamma_max(small, tol=1e-6), gamma_max(twin, tol=1e-6)
    assert (ga.lower, ga.upper) == (gb.lower, gb.upper)
    V = np.linspace(0.0, 1.0, copied.n)
    theta = np.abs(np.sin(np.arange(copied.M * copied.n))).reshape(copied.M, copied.n)
    np.testing.assert_array_equal(copied.flow(theta, 1.1), shared.flow(theta, 1.1))
    np.testing.assert_array_equal(copied.products(V), shared.products(V))
    np.testing.assert_array_equal(copied.leaks, shared.leaks)
    for r in (np.arange(copied.M * copied.n)[::7], np.array([0, copied.n, 5])):
        x, y = copied.stacked_rows(r), shared.stacked_rows(r)
        for f in ("indptr", "indices", "data"):
            np.testing.assert_array_equal(getattr(x, f), getattr(y, f))
    assert shared._in_place  # none of it made the stacked copy


@pytest.mark.parametrize("seed", range(6))
def test_the_stacked_copy_is_every_blocks_rows_and_columns_off_the_target(seed):
    """:attr:`RestrictedMDP.stacked` (read from slices of the blocks) against scipy's
    slicing of each P[a] to the non-target rows and columns, stacked: random models whose
    targets include the first and the last box (seeds 0 and 1) or lie anywhere."""
    rng = np.random.default_rng(seed)
    N, M = int(rng.integers(5, 40)), int(rng.integers(1, 5))
    P = []
    for _ in range(M):
        A = rng.random((N, N)) * (rng.random((N, N)) < 0.3) + 0.1 * np.eye(N)
        P.append(sp.csr_matrix(A / A.sum(axis=1, keepdims=True)))
    target = {0: [0, N - 1], 1: [0, 1, N - 1]}.get(
        seed, np.sort(rng.choice(N, size=int(rng.integers(1, N // 3 + 1)), replace=False)))
    model = lmc.TransferModel.from_matrices(P, rng.random((M, N)), target)
    keep = model.nontarget
    ref = sp.vstack([Pa[keep][:, keep] for Pa in model.P]).tocsr()
    ref.sort_indices()
    got = restrict(model).stacked
    np.testing.assert_array_equal(got.indptr, ref.indptr)
    np.testing.assert_array_equal(got.indices, ref.indices)
    np.testing.assert_array_equal(got.data, ref.data)
