"""Solutions travel: save/load round trips exactly, the bytes are reproducible, the file is
written atomically with the umask's mode, a bad file is refused, and a loaded solution drives
the feedback law and the simulation exactly as the original does."""

from __future__ import annotations

import json
import os
import zipfile

import numpy as np
import pytest

import lmcontrol as lmc
from lmcontrol.errors import InputError, LmcontrolError, SolutionFileError
from lmcontrol.io.container import content_digest, text_array, to_jsonable, write_npz
from lmcontrol.io.solution_file import file_entries


@pytest.fixture(scope="module")
def case(solved_pendulum):
    return solved_pendulum(10)


def _same(a: lmc.Solution, b: lmc.Solution) -> None:
    for key in ("V", "theta", "policy", "mu", "target", "controls"):
        x, y = getattr(a, key), getattr(b, key)
        assert (x is None) == (y is None), key
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=key)
            assert np.asarray(x).dtype == np.asarray(y).dtype, key
    for key in ("status", "objective", "gamma", "solver", "form", "times", "iterations",
                "version", "message", "native_status", "claimed_status", "log", "model_digest"):
        assert getattr(a, key) == getattr(b, key) or (
            key == "objective" and np.isnan(a.objective) and np.isnan(b.objective)), key
    # every check and the tolerances (through JSON, where NaN equals NaN)
    assert json.dumps(to_jsonable(a.certificate)) == json.dumps(to_jsonable(b.certificate))
    if a.certificate is not None:
        np.testing.assert_array_equal(a.certificate.policy, b.certificate.policy)
        np.testing.assert_array_equal(a.certificate.mu, b.certificate.mu)
    assert a.grid == b.grid
    if a.grid is not None:
        assert (a.grid.names, a.grid.units) == (b.grid.names, b.grid.units)


def test_round_trip_keeps_everything(case, tmp_path):
    _, model, sol = case
    path = sol.save(tmp_path / "sol.lmc")
    back = lmc.Solution.load(path)
    _same(sol, back)
    assert back.status is lmc.Status.OPTIMAL and back.ok
    assert sol.model_digest == model.digest and len(model.digest) == 64  # which model it solves
    assert back.grid.names == ("x", "xdot") and back.grid.units == ("rad", "rad/s")
    assert back.summary() == sol.summary()
    # options and info come back as JSON data
    assert set(back.info) == set(sol.info)


def test_bytes_are_reproducible_and_a_loaded_solution_saves_the_same_file(case, tmp_path):
    _, _, sol = case
    a, b, c = tmp_path / "a.lmc", tmp_path / "b.lmc", tmp_path / "c.lmc"
    sol.save(a)
    sol.save(b)
    lmc.Solution.load(a).save(c)
    assert a.read_bytes() == b.read_bytes() == c.read_bytes()


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_file_mode_follows_the_umask(case, tmp_path, mask, mode):
    _, _, sol = case
    old = os.umask(mask)
    try:
        path = sol.save(tmp_path / "sol.lmc")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == mode


def test_a_failed_save_leaves_the_old_file_and_no_temporary(case, tmp_path, monkeypatch):
    _, _, sol = case
    path = sol.save(tmp_path / "sol.lmc")
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(zipfile.ZipFile, "writestr", boom)
    with pytest.raises(OSError, match="disk full"):
        sol.save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sol.lmc"]


def test_an_infeasible_answer_keeps_its_farkas_certificate(tmp_path):
    system = lmc.systems.cart_pendulum(noise="erasure", p=0.5, substeps=4)
    model = lmc.discretize(system, boxes=(8, 8), samples_per_box=3, quiet=True)
    sol = lmc.solve(model, gamma=50.0, solver="pi")
    assert sol.status == "infeasible" and sol.farkas is not None and sol.farkas.verified
    back = lmc.Solution.load(sol.save(tmp_path / "inf.lmc"))
    _same(sol, back)
    np.testing.assert_array_equal(back.farkas.w, sol.farkas.w)
    assert back.farkas.message == sol.farkas.message
    np.testing.assert_array_equal(back.farkas_vector, sol.farkas_vector)


def test_a_loaded_solution_drives_the_controller_and_simulate_as_the_original(case, tmp_path):
    system, model, sol = case
    back = lmc.Solution.load(sol.save(tmp_path / "sol.lmc"))
    x = model.grid.sample_points(3, "random", seed=5).reshape(-1, 2)
    np.testing.assert_array_equal(lmc.controller(model, back)(x), lmc.controller(model, sol)(x))
    a = lmc.simulate(system, model, sol, samples_per_box=2, steps=30, seed=3)
    b = lmc.simulate(system, model, back, samples_per_box=2, steps=30, seed=3)
    np.testing.assert_array_equal(a.final_states, b.final_states)
    assert a.attracted_fraction == b.attracted_fraction


def test_a_solution_of_another_model_is_refused_by_the_controller(case, tmp_path):
    system, _, sol = case
    other = lmc.discretize(system, boxes=(12, 12), samples_per_box=3, quiet=True)
    back = lmc.Solution.load(sol.save(tmp_path / "sol.lmc"))
    with pytest.raises(InputError, match="another model"):
        lmc.controller(other, back)


# ---------------------------------------------------------------------- bad files
def _rewrite(sol, path, change):
    """Save ``sol`` with ``change(arrays)`` applied and a recomputed (valid) checksum."""
    arrays = file_entries(sol.to_arrays())
    change(arrays)
    arrays["checksum"] = text_array(content_digest(arrays))
    write_npz(path, arrays)
    return path


def _meta(arrays, **edits):
    meta = json.loads(bytes(arrays["meta"]).decode())
    for k, v in edits.items():
        if v is KeyError:
            del meta[k]
        else:
            meta[k] = v
    arrays["meta"] = text_array(json.dumps(meta))


CRAFTED = {
    "policy out of range": lambda a: a.__setitem__("policy", a["policy"] + 100),
    "policy as floats": lambda a: a.__setitem__("policy", a["policy"].astype(float)),
    "V of the wrong length": lambda a: a.__setitem__("V", a["V"][:-1]),
    "theta of the wrong shape": lambda a: a.__setitem__("theta", a["theta"][:, :-1]),
    "target out of range": lambda a: a.__setitem__("target", a["target"] + 1000),
    "grid of another size": lambda a: a.__setitem__("grid_shape", np.array([5, 5])),
    "grid bounds reversed": lambda a: a.__setitem__("grid_upper", a["grid_lower"] - 1),
    "controls not finite": lambda a: a.__setitem__("controls", np.full_like(a["controls"], np.inf)),
    "an unknown entry": lambda a: a.__setitem__("extra", np.zeros(1)),
    "unknown status": lambda a: _meta(a, status="great"),
    "unknown form": lambda a: _meta(a, form="middle"),
    "negative gamma": lambda a: _meta(a, gamma=-1.0),
    "gamma as text": lambda a: _meta(a, gamma="1.05"),
    "a missing key": lambda a: _meta(a, solver=KeyError),
    "optimal without a certificate": lambda a: _meta(a, certificate=None),
    "a certificate with a missing check": lambda a: _meta(a, certificate={"ok": True}),
    "times not numbers": lambda a: _meta(a, times={"total": "fast"}),
    "meta not JSON": lambda a: a.__setitem__("meta", text_array("{not json")),
    "a future version": lambda a: a.__setitem__("version", np.asarray(99, dtype=np.int64)),
}


@pytest.mark.parametrize("what", CRAFTED)
def test_a_crafted_file_with_a_valid_checksum_is_refused(case, tmp_path, what):
    _, _, sol = case
    path = _rewrite(sol, tmp_path / "bad.lmc", CRAFTED[what])
    with pytest.raises(SolutionFileError):
        lmc.Solution.load(path)


def test_corrupt_truncated_and_foreign_files_are_refused(case, tmp_path):
    _, model, sol = case
    path = sol.save(tmp_path / "sol.lmc")
    raw = path.read_bytes()
    flipped = bytearray(raw)
    # a byte inside the compressed data of an entry (a flip in a zip timestamp changes nothing
    # that is read, and where the middle of the file falls depends on the entries)
    import zipfile

    info = zipfile.ZipFile(path).getinfo("meta.npy")
    data_start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    flipped[data_start + info.compress_size // 2] ^= 0xFF
    cases = {"flipped.lmc": bytes(flipped), "truncated.lmc": raw[: len(raw) // 2],
             "empty.lmc": b"", "text.lmc": b"not a zip at all"}
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(SolutionFileError):
            lmc.Solution.load(tmp_path / name)
    with pytest.raises(SolutionFileError, match="not an lmcontrol solution"):
        lmc.Solution.load(model.save(tmp_path / "model.npz"))
    with pytest.raises(SolutionFileError, match="no lmcontrol solution"):
        lmc.Solution.load(tmp_path / "missing.lmc")
    assert issubclass(SolutionFileError, LmcontrolError)
