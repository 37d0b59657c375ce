"""A model on a tree of boxes in the model file (issue 23, item 1): the tree is the file's own
``tree1_*`` entries (format version 3), a version-2 file that kept it in ``params`` still reads
to the same model, and a tampered tree is refused."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol.errors import InputError, ModelFileError
from lmcontrol.io.container import content_digest, text_array
from lmcontrol.io.model_file import FORMAT_VERSION, TREE_VERSION, file_entries
from lmcontrol.model.partition import TREE_PREFIX, TreePartition, tree_to_json
from lmcontrol.model.tree_build import discretize_partition

DATA = Path(__file__).parent / "data"


def case2():
    return lmc.systems.cart_pendulum(noise="erasure", p=0.5, substeps=2)


def v2_tree(s):
    """The tree of tests/data/tree_model_v2.npz, which the code of b2ea8e9 (format version 2)
    wrote: base 6 x 6, two rounds of bisection, 3 samples per box, seed 7."""
    t = TreePartition.uniform(s.domain, (6, 6))
    t = t.refine(np.flatnonzero(np.abs(t.centers()[:, 0]) < 1.5), 0).partition
    return t.refine(np.flatnonzero(np.abs(t.centers()[:, 1]) < 3.0)[::2], 1).partition


@pytest.fixture(scope="module")
def tree_model():
    s = case2()
    return discretize_partition(s, v2_tree(s), 3, 7, quiet=True)


def _write(path: Path, arrays: dict) -> Path:
    """A model file of exactly these entries, the checksum recomputed (a crafted file)."""
    arrays = {k: v for k, v in arrays.items() if k != "checksum"}
    arrays["checksum"] = text_array(content_digest(arrays))
    with zipfile.ZipFile(path, "w") as zf:
        for key in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.require(arrays[key], requirements="C"))
            zf.writestr(f"{key}.npy", buf.getvalue())
    return path


def _version(path: Path) -> int:
    with np.load(path) as f:
        return int(f["version"])


def test_the_partition_field(tree_model):
    m = tree_model
    assert isinstance(m.partition, TreePartition) and m.grid is None
    assert "tree" not in m.params["partition"]  # the tree is the field, not a parameter
    np.testing.assert_array_equal(m.m, m.partition.volumes())
    pts = m.partition.centers()
    np.testing.assert_array_equal(m.partition.index(pts), np.arange(m.n_boxes))
    uniform = lmc.discretize(case2(), boxes=(6, 6), samples_per_box=2, quiet=True)
    assert uniform.partition is uniform.grid
    assert lmc.TransferModel.from_matrices([np.eye(2)], [[0.0, 1.0]], [0]).partition is None
    # replace: the one given decides the other; two different partitions are refused
    assert uniform.replace(G=2 * uniform.G).partition is uniform.grid
    assert uniform.replace(grid=None).partition is None
    assert uniform.replace(partition=None).grid is None
    with pytest.raises(InputError, match="two different partitions"):
        lmc.TransferModel(m.P, m.G, m.target, m.m, m.controls, m.partition.base,
                          partition=m.partition)
    with pytest.raises(InputError, match="partition"):
        m.replace(partition=TreePartition.uniform(case2().domain, (5, 5)))
    with pytest.raises(InputError, match="grid"):
        lmc.TransferModel(m.P, m.G, m.target, m.m, m.controls, m.partition)


def test_a_tree_model_round_trips_through_its_file(tree_model, tmp_path):
    m = tree_model
    path = m.save(tmp_path / "tree.npz")
    assert _version(path) == TREE_VERSION == FORMAT_VERSION == 3
    back = lmc.TransferModel.load(path)
    assert isinstance(back.partition, TreePartition) and back.partition == m.partition
    assert back.grid is None and dict(back.params) == dict(m.params)
    mine, theirs = m.to_arrays(), back.to_arrays()
    assert sorted(mine) == sorted(theirs)
    assert any(k.startswith(TREE_PREFIX) for k in mine)
    for k in mine:
        assert mine[k].dtype == theirs[k].dtype and mine[k].shape == theirs[k].shape, k
        assert mine[k].tobytes() == theirs[k].tobytes(), k
    assert back.digest == m.digest
    assert back.save(tmp_path / "again.npz").read_bytes() == path.read_bytes()
    a, b = lmc.solve(m, 0.9, "pi"), lmc.solve(back, 0.9, "pi")
    assert a.status == b.status == "optimal" and a.certificate.ok
    assert a.objective == b.objective
    np.testing.assert_array_equal(a.policy, b.policy)
    np.testing.assert_array_equal(a.V, b.V)


def test_a_uniform_models_file_stays_version_2(tmp_path):
    """Version 3 only adds the tree: a grid's (or user data's) file is the oldest version that
    holds it, the bytes it was before version 3 (test_identity checks them)."""
    uniform = lmc.discretize(case2(), boxes=(6, 6), samples_per_box=2, quiet=True)
    assert _version(uniform.save(tmp_path / "u.npz")) == 2
    user = lmc.TransferModel.from_matrices([np.eye(2)], [[0.0, 1.0]], [0])
    assert _version(user.save(tmp_path / "d.npz")) == 2


def test_a_version_2_file_with_the_tree_in_params_reads_to_the_same_model(tree_model):
    """tests/data/tree_model_v2.npz was written by the code of b2ea8e9, which kept the tree in
    params["partition"]["tree"] (format version 2)."""
    path = DATA / "tree_model_v2.npz"
    assert _version(path) == 2
    with np.load(path) as f:
        old_params = json.loads(bytes(f["params"]).decode())
        assert not any(k.startswith(TREE_PREFIX) for k in f.files)
    assert old_params["partition"]["tree"] == tree_to_json(tree_model.partition)
    back = lmc.TransferModel.load(path)
    assert back.partition == tree_model.partition and back.grid is None
    old_params["partition"].pop("tree")
    assert dict(back.params) == old_params == dict(tree_model.params)
    mine, theirs = tree_model.to_arrays(), back.to_arrays()
    assert sorted(mine) == sorted(theirs)
    for k in mine:
        assert mine[k].tobytes() == theirs[k].tobytes(), k
    assert back.digest == tree_model.digest


def _tampered(model) -> dict:
    cut = TREE_PREFIX + "split_cell"
    return {
        "bisection of no leaf": lambda d: d.update({cut: d[cut] + 10**6}),
        "bisection out of order": lambda d: d.update({cut: d[cut][::-1].copy()}),
        "split along no dimension": lambda d: d.update(
            {TREE_PREFIX + "split_dim": d[TREE_PREFIX + "split_dim"] + 5}),
        "a split dropped": lambda d: d.update(
            {k: d[k][:-1].copy() for k in list(d) if k.startswith(TREE_PREFIX + "split_")}),
        "split arrays of two lengths": lambda d: d.update({cut: d[cut][:-1].copy()}),
        "float split keys": lambda d: d.update(
            {TREE_PREFIX + "split_key": d[TREE_PREFIX + "split_key"].astype(float)}),
        "base shape not integers": lambda d: d.update(
            {TREE_PREFIX + "shape": np.asarray([6.0, 6.0])}),
        "no base bounds": lambda d: d.pop(TREE_PREFIX + "lower"),
        "tree and grid": lambda d: d.update(
            {k: v for k, v in model.partition.base.to_arrays().items()}),
        "tree in a version-2 file": lambda d: d.update(version=np.asarray(2, dtype=np.int64)),
        "tree in params too": lambda d: d.update(params=text_array(json.dumps(
            {**model.params, "partition": {**model.params["partition"],
                                           "tree": tree_to_json(model.partition)}}))),
        "params' tree broken": lambda d: (
            [d.pop(k) for k in list(d) if k.startswith(TREE_PREFIX)],
            d.update(version=np.asarray(2, dtype=np.int64), params=text_array(json.dumps(
                {**model.params, "partition": {"kind": "tree", "tree": {"lower": [0]}}})))),
    }


@pytest.mark.parametrize("name", list(_tampered(None)))
def test_a_tampered_tree_entry_is_a_model_file_error(tree_model, tmp_path, name):
    arrays = file_entries(tree_model.to_arrays())
    _write(tmp_path / "ok.npz", arrays)
    lmc.TransferModel.load(tmp_path / "ok.npz")  # the untampered entries read
    _tampered(tree_model)[name](arrays)
    with pytest.raises(ModelFileError):
        lmc.TransferModel.load(_write(tmp_path / "bad.npz", arrays))
