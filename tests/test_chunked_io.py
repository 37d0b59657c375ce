"""The chunked model format: the one-file format's guarantees, one file per control."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol.errors import InputError, ModelFileError
from lmcontrol.io import load_chunked, save_chunked
from lmcontrol.io.chunked import MANIFEST, is_chunked


@pytest.fixture(scope="module")
def model():
    system = lmc.systems.cart_pendulum(noise="erasure", p=0.8, substeps=2)
    return lmc.discretize(system, boxes=(9, 7), samples_per_box=3, seed=1, quiet=True,
                          keep_noise_matrices=True)


def _files(folder):
    return {f.name: f.read_bytes() for f in sorted(folder.iterdir())}


def test_round_trip_is_the_same_model_as_one_file(model, tmp_path):
    folder = save_chunked(model, tmp_path / "m.lmcd")
    assert is_chunked(folder)
    names = sorted(f.name for f in folder.iterdir())
    assert len(names) == model.n_controls + 2  # one file per control, meta, manifest
    again = load_chunked(folder)
    assert again.digest == model.digest
    one = lmc.TransferModel.load(model.save(tmp_path / "m.npz"))
    assert again.digest == one.digest
    for Pa, Pb in zip(again.P, model.P, strict=True):
        assert (Pa != Pb).nnz == 0
    assert again.P_noise is not None and len(again.P_noise[0]) == 2
    assert again.grid == model.grid and again.grid.names == model.grid.names
    np.testing.assert_array_equal(again.G, model.G)
    # the matrices are frozen, as every model's
    with pytest.raises(InputError, match="read-only"):
        again.P[0][0, 0] = 1.0


def test_bytes_are_a_pure_function_of_the_model(model, tmp_path):
    a = _files(save_chunked(model, tmp_path / "a"))
    b = _files(save_chunked(model, tmp_path / "b"))
    assert a == b
    # saving the loaded model again gives the same folder too
    c = _files(save_chunked(load_chunked(tmp_path / "a"), tmp_path / "c"))
    assert c == a


def test_saving_over_an_old_model_replaces_it(model, tmp_path):
    folder = tmp_path / "m"
    other = model.replace(G=2 * model.G)
    save_chunked(other, folder)
    save_chunked(model, folder)
    assert load_chunked(folder).digest == model.digest
    # the old model's meta file (G changed) is gone; the control files it shared stay
    assert len(list(folder.iterdir())) == model.n_controls + 2
    assert not any(f.name.startswith(".") for f in folder.iterdir())


def test_a_failed_write_leaves_the_old_model(model, tmp_path, monkeypatch):
    folder = save_chunked(model, tmp_path / "m")
    before = _files(folder)
    from lmcontrol.io import chunked

    calls = {"n": 0}
    real = chunked.write_npz

    def failing(path, arrays):
        calls["n"] += 1
        if calls["n"] == 5:
            raise OSError("disk full")
        return real(path, arrays)

    monkeypatch.setattr(chunked, "write_npz", failing)
    with pytest.raises(OSError, match="disk full"):
        save_chunked(model.replace(G=3 * model.G), folder)
    monkeypatch.undo()
    assert load_chunked(folder).digest == model.digest
    assert _files(folder) == before  # nothing new left behind


def test_corruption_is_refused(model, tmp_path):
    folder = save_chunked(model, tmp_path / "m")
    manifest = json.loads((folder / MANIFEST).read_text())
    chunk = folder / manifest["files"]["controls"][3]["name"]
    raw = bytearray(chunk.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    chunk.write_bytes(bytes(raw))
    with pytest.raises(ModelFileError, match="corrupted"):
        load_chunked(folder)
    chunk.unlink()
    with pytest.raises(ModelFileError, match="missing"):
        load_chunked(folder)


def test_a_tampered_manifest_is_refused(model, tmp_path):
    folder = save_chunked(model, tmp_path / "m")
    text = (folder / MANIFEST).read_text()
    (folder / MANIFEST).write_text(text.replace('"M": 17', '"M": 16'))
    with pytest.raises(ModelFileError, match="manifest is corrupted"):
        load_chunked(folder)
    (folder / MANIFEST).write_text("{not json")
    with pytest.raises(ModelFileError, match="not readable JSON"):
        load_chunked(folder)


def test_files_of_another_model_are_refused(model, tmp_path):
    """Each file matches its listed hash, but they do not make up the listed model."""
    a = save_chunked(model, tmp_path / "a")
    other = model.replace(G=model.G + 1.0)
    b = save_chunked(other, tmp_path / "b")
    ma = json.loads((a / MANIFEST).read_text())
    mb = json.loads((b / MANIFEST).read_text())
    for f in b.iterdir():
        if f.name != MANIFEST:
            os.replace(f, a / f.name)
    ma["files"]["meta"] = mb["files"]["meta"]
    from lmcontrol.io.chunked import _manifest_checksum

    ma["checksum"] = _manifest_checksum(ma)
    (a / MANIFEST).write_text(json.dumps(ma))
    with pytest.raises(ModelFileError, match="digest does not match"):
        load_chunked(a)


def test_paths_that_are_not_model_folders(model, tmp_path):
    with pytest.raises(ModelFileError, match="not a folder"):
        load_chunked(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ModelFileError, match="holds no manifest.json"):
        load_chunked(tmp_path / "empty")
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="not a model folder"):
        save_chunked(model, busy)
    assert (busy / "notes.txt").read_text() == "mine"
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="this is a file"):
        save_chunked(model, tmp_path / "file")
