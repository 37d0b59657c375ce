"""Ulam transfer models: matrices of maps with known transitions, validation, persistence."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import lmcontrol as lmc
from lmcontrol.errors import InputError, ModelFileError
from lmcontrol.model.systems import ControlledSystem, Domain, deterministic_noise, discrete_noise


def line_system(step, controls=(0.0,), noise=None, periodic=False, lower=0.0, upper=1.0,
                equilibrium=0.0):
    return ControlledSystem(
        step=step,
        domain=Domain([lower], [upper], [periodic]),
        controls=np.asarray(controls),
        noise=noise or deterministic_noise(),
        cost=lambda x, u, xi: x[:, 0] ** 2 + u[:, 0] ** 2,
        equilibrium=[equilibrium],
    )


def test_shift_by_one_box_is_a_cyclic_permutation():
    n = 8
    s = line_system(lambda x, u, xi: x + 1.0 / n, periodic=True)
    model = lmc.discretize(s, boxes=n, samples_per_box=4, sampling="grid", quiet=True)
    expect = np.roll(np.eye(n), 1, axis=1)  # row i -> column i+1 (row i = from box i)
    np.testing.assert_array_equal(model.P[0].toarray(), expect)


def test_half_box_shift_splits_each_row_evenly():
    n = 5
    s = line_system(lambda x, u, xi: x + 0.5 / n, periodic=True)
    model = lmc.discretize(s, boxes=n, samples_per_box=4, sampling="grid", quiet=True)
    expect = 0.5 * np.eye(n) + 0.5 * np.roll(np.eye(n), 1, axis=1)
    np.testing.assert_allclose(model.P[0].toarray(), expect)


def test_contraction_by_half_known_exactly_and_controls_and_noise_average():
    # x' = x / 2 + u + xi on [0, 1] with 4 boxes:
    # u = 0, xi = 0: boxes 0,1 -> 0 and 2,3 -> 1; xi = 0.25 shifts every image one box up.
    noise = discrete_noise([0.0, 0.25], [0.75, 0.25])
    s = line_system(lambda x, u, xi: x / 2 + u + xi, controls=[0.0, 0.5], noise=noise)
    model = lmc.discretize(s, boxes=4, samples_per_box=10, seed=3, quiet=True,
                           keep_noise_matrices=True)
    P00 = np.array([[1, 0, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 1, 0, 0.0]])
    P01 = np.roll(P00, 1, axis=1)
    np.testing.assert_array_equal(model.P_noise[0][0].toarray(), P00)
    np.testing.assert_array_equal(model.P_noise[0][1].toarray(), P01)
    np.testing.assert_allclose(model.P[0].toarray(), 0.75 * P00 + 0.25 * P01)
    # u = 0.5 shifts by two boxes; the saturating exit rule keeps images above 1 in box 3
    P10 = np.array([[0, 0, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 0, 1.0]])
    P11 = np.array([[0, 0, 0, 1], [0, 0, 0, 1], [0, 0, 0, 1], [0, 0, 0, 1.0]])
    np.testing.assert_allclose(model.P[1].toarray(), 0.75 * P10 + 0.25 * P11)
    # expected cost: mean of x^2 over the box's samples plus u^2
    pts = model.grid.sample_points(10, "random", seed=3)[:, :, 0]
    np.testing.assert_allclose(model.G[0], (pts**2).mean(axis=1))
    np.testing.assert_allclose(model.G[1], (pts**2).mean(axis=1) + 0.25)
    # with the exit rule the mass above 1 leaves: row sums drop below one
    ex = lmc.discretize(s, boxes=4, samples_per_box=10, seed=3, quiet=True, exit="exit")
    np.testing.assert_allclose(np.asarray(ex.P[1].sum(axis=1)).ravel(), [1, 1, 0.75, 0.75])


def test_pendulum_rows_sum_to_one_and_seeds():
    s = lmc.systems.cart_pendulum()
    a = lmc.discretize(s, boxes=(12, 12), samples_per_box=5, seed=0, quiet=True)
    b = lmc.discretize(s, boxes=(12, 12), samples_per_box=5, seed=0, quiet=True)
    c = lmc.discretize(s, boxes=(12, 12), samples_per_box=5, seed=1, quiet=True)
    assert len(a.P) == 17 and a.G.shape == (17, 144)
    for Pa in a.P:
        assert isinstance(Pa, sp.csr_matrix)
        np.testing.assert_allclose(np.asarray(Pa.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    for Pa, Pb in zip(a.P, b.P, strict=True):
        assert (Pa != Pb).nnz == 0
    np.testing.assert_array_equal(a.G, b.G)
    assert any((Pa != Pc).nnz > 0 for Pa, Pc in zip(a.P, c.P, strict=True))
    assert not np.array_equal(a.G, c.G)
    assert a.target.size == 4
    np.testing.assert_allclose(a.m, (2 * np.pi / 12) * (20 / 12))
    assert a.params["map_evaluations"] == 17 * 10 * 144 * 5


def test_restricted_removes_target_rows_and_columns():
    P = [np.array([[1, 0, 0], [0.5, 0.5, 0], [0, 0.25, 0.75]])]
    model = lmc.TransferModel.from_matrices(P, np.array([[0.0, 1.0, 2.0]]), [0])
    mdp = lmc.mdp.restrict(model)
    P1, G1, m1 = mdp.P1, mdp.G1, mdp.m1
    assert lmc.mdp.restrict(model) is mdp  # computed once per (immutable) model
    np.testing.assert_allclose(P1[0].toarray(), [[0.5, 0], [0.25, 0.75]])
    np.testing.assert_allclose(G1, [[1.0, 2.0]])
    np.testing.assert_allclose(m1, [1.0, 1.0])
    np.testing.assert_array_equal(model.nontarget, [1, 2])


@pytest.mark.parametrize(
    "P, G, target, m, match",
    [
        ([np.ones((2, 3)) / 3], np.zeros((1, 2)), [0], None, "not square"),
        ([np.eye(2), np.eye(3)], np.zeros((2, 2)), [0], None, "shape of P\\[0\\]"),
        ([np.array([[1.0, 0], [-0.5, 1.5]])], np.zeros((1, 2)), [0], None, "negative entry"),
        ([np.array([[1.0, 0], [0.7, 0.7]])], np.zeros((1, 2)), [0], None, "row sum above one"),
        ([np.eye(2)], np.zeros((1, 3)), [0], None, "mismatched shapes"),
        ([np.eye(2)], np.array([[0.0, np.inf]]), [0], None, "control 0, box 1"),
        ([np.eye(2)], np.array([[0.0, -1.0]]), [0], None, "negative cost"),
        ([np.eye(2)], np.zeros((1, 2)), [], None, "empty target"),
        ([np.eye(2)], np.zeros((1, 2)), [0, 1], None, "whole domain"),
        ([np.eye(2)], np.zeros((1, 2)), [5], None, "indices in 0..1"),
        ([np.eye(2)], np.zeros((1, 2)), [0], np.array([1.0, 0.0]), "finite and positive"),
        ([], np.zeros((0, 2)), [0], None, "empty control set"),
        ([np.eye(2)], np.zeros((1, 2)), [0.5], None, "integer box indices"),
        ([np.eye(2)], np.zeros((1, 2)), None, None, "target"),
        ([np.eye(2).astype(bool)], np.zeros((1, 2)), [0], None, "real numbers"),
    ],
)
def test_from_matrices_validation(P, G, target, m, match):
    with pytest.raises(InputError, match=match):
        lmc.TransferModel.from_matrices(P, G, target, m=m)


@pytest.mark.parametrize("engine", ["compiled", "numpy"])
def test_a_large_matrix_is_checked_entry_by_entry_on_both_paths(monkeypatch, engine):
    """The checks of P[a] on a matrix large enough for the compiled pass
    (:func:`lmcontrol.kernels.transition_checks`) and in numpy: the first non-finite entry,
    the first negative one (its row and column named), the row whose sum exceeds one (the
    first of equal ones), each against a dense reference; a valid matrix passes."""
    pytest.importorskip("numba")  # (the compiled pass runs once numba is imported)
    if engine == "numpy":
        monkeypatch.setattr(lmc.kernels, "NUMBA_AVAILABLE", False)
    rng = np.random.default_rng(3)
    n = 120
    dense = np.where(rng.random((n, n)) < 0.4, rng.random((n, n)), 0.0)
    dense /= dense.sum(axis=1, keepdims=True) * (1 + rng.random((n, 1)))
    assert np.count_nonzero(dense) >= lmc.kernels.COMPILED_INDEX_MIN
    G = np.zeros((1, n))
    lmc.TransferModel.from_matrices([dense], G, [0])  # valid: no error
    for value, match in ((np.nan, "non-finite entry"), (-0.25, "negative entry"),
                         (2.0, "row sum above one")):
        bad = dense.copy()
        rows, cols = np.nonzero(bad)
        at = rng.choice(rows.size, 3, replace=False)
        bad[rows[at], cols[at]] = value
        with pytest.raises(InputError, match=match) as err:
            lmc.TransferModel.from_matrices([bad], G, [0])
        if value == -0.25:
            first = np.argmax((bad < 0).ravel())  # (row-major: the CSR's stored order)
            i, j = divmod(int(first), n)
            assert f"(row {i}, column {j})" in str(err.value)
        if value == 2.0:
            i = int(np.argmax(bad.sum(axis=1)))
            assert f"Row {i} sums above one" in str(err.value)
    tie = dense.copy()
    tie[[5, 9]] = 0.0
    tie[[5, 9], [3, 7]] = 3.0  # two rows of the same largest sum: the first is named
    with pytest.raises(InputError, match="Row 5 sums above one"):
        lmc.TransferModel.from_matrices([tie], G, [0])


def test_non_finite_image_names_control_and_box():
    def step(x, u, xi):
        y = x.copy()
        y[(x[:, 0] > 0.5) & (u[:, 0] > 0)] = np.nan
        return y

    s = line_system(step, controls=[0.0, 1.0])
    with pytest.raises(InputError, match=r"control 1, noise value 0 .* box 5"):
        lmc.discretize(s, boxes=10, samples_per_box=3, quiet=True)


def test_save_load_roundtrip(tmp_path):
    s = lmc.systems.cart_pendulum(noise="erasure", p=0.85)
    model = lmc.discretize(s, boxes=(8, 8), samples_per_box=3, quiet=True,
                           keep_noise_matrices=True)
    (tmp_path / "sub").mkdir()  # lmcontrol writes into existing folders only
    path = model.save(tmp_path / "sub" / "model.npz")
    back = lmc.TransferModel.load(path)
    for Pa, Pb in zip(model.P, back.P, strict=True):
        assert (Pa != Pb).nnz == 0
    np.testing.assert_array_equal(model.G, back.G)
    np.testing.assert_array_equal(model.target, back.target)
    np.testing.assert_array_equal(model.m, back.m)
    np.testing.assert_array_equal(model.controls, back.controls)
    assert back.grid == model.grid
    assert back.grid.shape == (8, 8) and list(back.grid.periodic) == [True, False]
    assert (back.P_noise[3][1] != model.P_noise[3][1]).nnz == 0
    assert back.params["samples_per_box"] == 3
    # no temporary file is left behind
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == ["model.npz"]


def test_truncated_and_corrupted_files_are_refused(tmp_path):
    model = lmc.TransferModel.from_matrices([np.eye(3), np.full((3, 3), 1 / 3)],
                                            np.ones((2, 3)), [0])
    path = model.save(tmp_path / "m.npz")
    raw = path.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelFileError, match="truncated or corrupted"):
        lmc.TransferModel.load(tmp_path / "trunc.npz")
    # flip bytes inside an array: the checksum catches it even when the zip still opens
    arrays = dict(np.load(path))
    arrays["G"] = arrays["G"] * 2
    np.savez(tmp_path / "tampered.npz", **arrays)
    with pytest.raises(ModelFileError, match="checksum"):
        lmc.TransferModel.load(tmp_path / "tampered.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ModelFileError, match="not an lmcontrol model"):
        lmc.TransferModel.load(tmp_path / "other.npz")
    with pytest.raises(ModelFileError, match="no lmcontrol model at"):
        lmc.TransferModel.load(tmp_path / "missing.npz")


def test_model_is_immutable_and_a_changed_copy_gives_the_new_answer():
    import dataclasses

    P = [np.array([[1.0, 0, 0], [0.5, 0.5, 0], [0, 1.0, 0]])]
    model = lmc.TransferModel.from_matrices(P, np.array([[0.0, 1.0, 1.0]]), [0])
    first = lmc.solve(model, 1.2, "pi")
    with pytest.raises(ValueError, match="read-only"):
        model.G *= 2  # the in-place edit that once returned the old, certified answer
    with pytest.raises(ValueError, match="read-only"):
        model.m[1] = 5.0
    with pytest.raises(ValueError, match="read-only"):
        model.P[0].data[:] = 0.0
    with pytest.raises(InputError, match="read-only"):
        model.P[0][1, 2] = 0.1
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.G = model.G * 2  # type: ignore[misc]
    doubled = model.replace(G=np.asarray(model.G) * 2)
    again = lmc.solve(model, 1.2, "pi")
    second = lmc.solve(doubled, 1.2, "pi")
    assert again.objective == first.objective
    assert second.objective == pytest.approx(2 * first.objective, rel=1e-12)
    assert second.ok and first.ok


def test_saves_are_byte_identical_and_carry_no_build_time(tmp_path):
    s = lmc.systems.cart_pendulum()
    a = lmc.discretize(s, boxes=(6, 6), samples_per_box=2, quiet=True)
    b = lmc.discretize(s, boxes=(6, 6), samples_per_box=2, quiet=True)
    assert a.build_seconds is not None and "build_seconds" not in a.params
    pa, pb = a.save(tmp_path / "a.npz"), b.save(tmp_path / "b.npz")
    assert pa.read_bytes() == pb.read_bytes()
    assert a.digest == b.digest == lmc.TransferModel.load(pa).digest


def test_params_none_is_no_params_and_a_non_mapping_is_refused():
    # the refusal's message has always said "a dict or None"; None was refused until the
    # constructor was typed (params: Mapping | None)
    P = [np.array([[1.0, 0.0], [0.5, 0.5]])]
    model = lmc.TransferModel(P, np.zeros((1, 2)), [0], None, None, params=None)
    assert dict(model.params) == {}
    assert model.replace(params=None).params == model.params
    with pytest.raises(InputError, match="a dict or None"):
        lmc.TransferModel(P, np.zeros((1, 2)), [0], None, None, params=[("a", 1)])
