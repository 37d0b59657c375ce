"""Model data never crashes the process (issue 9, items 1, 4 and 6).

* ``from_matrices`` and ``load`` validate the full CSR structure before scipy or the kernel
  sees it: a column index >= N once segfaulted ``restricted()`` after a crafted load;
* a saved model with one flipped bit raises only :class:`ModelFileError` (600 seeded flips;
  issue 9 measured zlib.error, TokenError, NotImplementedError, KeyError, JSONDecodeError and
  TypeError escaping);
* two processes building the same model write the same bytes.
"""

from __future__ import annotations

import io
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from problems import random_model

import lmcontrol as lmc
from lmcontrol.errors import InputError, ModelFileError
from lmcontrol.io.container import content_digest
from lmcontrol.io.model_file import file_entries
from lmcontrol.model.transfer import csr_from_arrays

ROOT = Path(__file__).resolve().parents[1]


def _raw_csr(data, indices, indptr, n):
    """A scipy CSR matrix holding exactly these arrays (scipy's own constructor would refuse
    some of them; a user or a crafted file can still produce them)."""
    A = sp.csr_matrix((n, n))
    A.data = np.asarray(data)
    A.indices = np.asarray(indices)
    A.indptr = np.asarray(indptr)
    return A


GOOD = ([0.5, 0.5, 1.0, 1.0], [0, 1, 1, 2], [0, 2, 3, 4])  # 3 x 3, rows sum to one
BAD_STRUCTURES = {
    "column index >= N": ([0.5, 0.5, 1.0, 1.0], [0, 1, 1, 3], [0, 2, 3, 4]),
    "column index far out": ([0.5, 0.5, 1.0, 1.0], [0, 1, 1, 10**9], [0, 2, 3, 4]),
    "negative column index": ([0.5, 0.5, 1.0, 1.0], [0, -1, 1, 2], [0, 2, 3, 4]),
    "indptr decreasing": ([0.5, 0.5, 1.0, 1.0], [0, 1, 1, 2], [0, 3, 2, 4]),
    "indptr too short": ([0.5, 0.5, 1.0, 1.0], [0, 1, 1, 2], [0, 2, 4]),
    "indptr not starting at 0": ([0.5, 0.5, 1.0, 1.0], [0, 1, 1, 2], [1, 2, 3, 4]),
    "indptr past the data": ([0.5, 0.5, 1.0, 1.0], [0, 1, 1, 2], [0, 2, 3, 5]),
    "fewer indices than data": ([0.5, 0.5, 1.0, 1.0], [0, 1, 1], [0, 2, 3, 4]),
    "float indices": ([0.5, 0.5, 1.0, 1.0], [0.0, 1.0, 1.0, 2.0], [0, 2, 3, 4]),
    "nan entry": ([np.nan, 0.5, 1.0, 1.0], [0, 1, 1, 2], [0, 2, 3, 4]),
    "inf entry": ([np.inf, 0.5, 1.0, 1.0], [0, 1, 1, 2], [0, 2, 3, 4]),
    "duplicates summing above one": ([0.7, 0.7, 1.0, 1.0], [1, 1, 1, 2], [0, 2, 3, 4]),
    "bool data": ([True, True, True, True], [0, 1, 1, 2], [0, 2, 3, 4]),
}


@pytest.mark.parametrize("name", BAD_STRUCTURES)
def test_from_matrices_refuses_malformed_csr(name):
    data, indices, indptr = BAD_STRUCTURES[name]
    A = _raw_csr(data, indices, indptr, 3)
    with pytest.raises(InputError):
        lmc.TransferModel.from_matrices([A], np.ones((1, 3)), [0])
    if name != "duplicates summing above one":  # structurally fine; the row sum is not
        with pytest.raises(InputError):
            csr_from_arrays(data, indices, indptr, 3, "P")


def test_good_raw_csr_and_duplicates_are_canonicalized():
    A = _raw_csr(*GOOD, 3)
    model = lmc.TransferModel.from_matrices([A], np.ones((1, 3)), [0])
    assert model.P[0].has_canonical_format
    dup = _raw_csr([0.25, 0.25, 1.0, 1.0], [1, 1, 1, 2], [0, 2, 3, 4], 3)  # (0, 1) twice
    m2 = lmc.TransferModel.from_matrices([dup], np.ones((1, 3)), [0])
    assert m2.P[0].nnz == 3 and m2.P[0][0, 1] == 0.5
    assert lmc.solve(model, 0.9, "pi").status == "optimal"


def _write(path: Path, arrays: dict, recompute_checksum: bool = True) -> Path:
    arrays = dict(arrays)
    if recompute_checksum:
        arrays.pop("checksum", None)
        digest = content_digest(arrays)
        arrays["checksum"] = np.frombuffer(digest.encode(), dtype=np.uint8)
    with zipfile.ZipFile(path, "w") as zf:
        for key in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.require(arrays[key], requirements="C"),
                                      allow_pickle=True)
            zf.writestr(f"{key}.npy", buf.getvalue())
    return path


def _crafted(model) -> dict:
    return {
        "shifted P0_indices": lambda d: d.update(P0_indices=d["P0_indices"] + 3),
        "P0_indices beyond N": lambda d: d.update(
            P0_indices=np.where(np.arange(d["P0_indices"].size) == 0, 10**6,
                                d["P0_indices"]).astype(d["P0_indices"].dtype)),
        "negative P1_indices": lambda d: d.update(P1_indices=-d["P1_indices"] - 1),
        "P0_indptr reversed": lambda d: d.update(P0_indptr=d["P0_indptr"][::-1].copy()),
        "P0_indptr truncated": lambda d: d.update(P0_indptr=d["P0_indptr"][:-2].copy()),
        "float P0_indices": lambda d: d.update(P0_indices=d["P0_indices"].astype(float)),
        "nan in P0_data": lambda d: d.update(P0_data=np.full_like(d["P0_data"], np.nan)),
        "negative P0_data": lambda d: d.update(P0_data=-d["P0_data"]),
        "M larger than stored": lambda d: d.update(M=np.asarray(d["M"] + 1)),
        "N smaller than indices": lambda d: d.update(N=np.asarray(3)),
        "N negative": lambda d: d.update(N=np.asarray(-5)),
        "N a float": lambda d: d.update(N=np.asarray(float(d["N"]))),
        "G wrong shape": lambda d: d.update(G=d["G"][:, :-1].copy()),
        "target out of range": lambda d: d.update(target=np.asarray([10**6])),
        "object array": lambda d: d.update(G=np.array([object()], dtype=object)),
        "params not JSON": lambda d: d.update(params=np.frombuffer(b"{nope", dtype=np.uint8)),
        "params a list": lambda d: d.update(params=np.frombuffer(b"[1]", dtype=np.uint8)),
        "version from the future": lambda d: d.update(version=np.asarray(99)),
        "no G": lambda d: d.pop("G"),
        "grid shape not integers": lambda d: d.update(grid_shape=np.asarray([1.5, 2.0])),
    }


@pytest.mark.parametrize("name", list(_crafted(None)))
def test_crafted_file_with_recomputed_checksum_is_refused(tmp_path, name):
    system = lmc.systems.cart_pendulum()
    model = lmc.discretize(system, boxes=(6, 6), samples_per_box=2, quiet=True)
    arrays = file_entries(model.to_arrays())
    _crafted(model)[name](arrays)
    path = _write(tmp_path / "crafted.npz", arrays)
    with pytest.raises(ModelFileError):
        lmc.TransferModel.load(path)


def test_crafted_file_never_crashes_the_process(tmp_path):
    """The issue-9 crash, end to end in a fresh process: a shifted ``P0_indices`` with a
    recomputed checksum once loaded and then segfaulted in ``restricted()``."""
    model = random_model(0, 8, 2)
    arrays = file_entries(model.to_arrays())
    arrays["P0_indices"] = arrays["P0_indices"] + 3
    path = _write(tmp_path / "shifted.npz", arrays)
    code = ("import sys, lmcontrol as lmc\n"
            "try:\n"
            "    m = lmc.TransferModel.load(sys.argv[1])\n"
            "    lmc.mdp.restrict(m); lmc.solve(m, 0.9)\n"
            "    print('LOADED')\n"
            "except lmc.errors.ModelFileError as e:\n"
            "    print('REFUSED', e)\n")
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                         text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert out.returncode == 0, out.stderr  # a segfault would be -11
    assert out.stdout.startswith("REFUSED") and "column index out of range" in out.stdout


def test_seeded_bit_flips_raise_only_model_file_error(tmp_path):
    """600 single-bit flips at seeded random positions of a saved model: each load either
    raises ModelFileError or (a flip in zip metadata nobody reads) gives the same model."""
    system = lmc.systems.cart_pendulum(noise="erasure", p=0.85)
    full = lmc.discretize(system, boxes=(4, 4), samples_per_box=2, quiet=True,
                          keep_noise_matrices=True)
    # three controls keep the file small (every kind of entry, fewer of them): fast loads
    model = lmc.TransferModel(full.P[:3], full.G[:3], full.target, full.m, full.controls[:3],
                              full.grid, full.params, full.P_noise[:3])
    raw = bytearray(model.save(tmp_path / "m.npz").read_bytes())
    rng = np.random.default_rng(2017)
    path = tmp_path / "flipped.npz"
    refused = same = 0
    for pos, bit in zip(rng.integers(0, len(raw), 600), rng.integers(0, 8, 600), strict=True):
        flipped = bytearray(raw)
        flipped[pos] ^= 1 << int(bit)
        path.write_bytes(bytes(flipped))
        try:
            back = lmc.TransferModel.load(path)
        except ModelFileError:
            refused += 1
            continue
        assert back.digest == model.digest, f"byte {pos} bit {bit} changed the model"
        same += 1
    # most flips hit array data or checked zip fields; the rest (timestamps, attributes)
    # change nothing that is read
    assert refused + same == 600 and refused > 400


_BUILD = """
import sys
import lmcontrol as lmc
s = lmc.systems.cart_pendulum(noise="damping", sigma=0.1)
m = lmc.discretize(s, boxes=(9, 7), samples_per_box=3, seed=0, quiet=True)
m.save(sys.argv[1])
print(m.digest)
"""


def test_two_processes_write_identical_bytes(tmp_path):
    outs = []
    for seed, name in ((1, "a.npz"), (2, "b.npz")):
        env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONHASHSEED": str(seed)}
        outs.append(subprocess.run([sys.executable, "-c", _BUILD, str(tmp_path / name)],
                                   capture_output=True, text=True, env=env, timeout=120,
                                   check=True).stdout.strip())
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    assert outs[0] == outs[1] == lmc.TransferModel.load(tmp_path / "a.npz").digest
