"""Writes replace only a regular file or an absent path (issue 19, item 2; issue 22, item 7).

A FIFO, a character device, a socket or a folder at the path is refused before anything is
written and is still what it was afterwards; a symbolic link is followed (its target is written
atomically, the link kept); a path whose folder does not exist is refused and no folder is
created. Every writer of lmcontrol goes through :func:`lmcontrol.io.container.atomic_open`, so the
checks run through the public savers (``model.save``, ``Solution.save``) and the CLI.
"""

from __future__ import annotations

import os
import socket
import stat
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from problems import CHAIN_GAMMA, chain_model

import lmcontrol as lmc
from lmcontrol.apps.cli import main
from lmcontrol.errors import InputError
from lmcontrol.io import container
from lmcontrol.io.container import TMP_SUFFIX, atomic_open, atomic_write_json, atomic_write_text


@pytest.fixture(scope="module")
def model() -> lmc.TransferModel:
    return chain_model()


@pytest.fixture(scope="module")
def solution(model) -> lmc.Solution:
    return lmc.solve(model, CHAIN_GAMMA, "pi")


def _writers(model, solution) -> dict[str, Callable[[Path], object]]:
    return {
        "model.save": model.save,
        "Solution.save": solution.save,
        "atomic_write_text": lambda p: atomic_write_text(p, "text"),
        "atomic_write_json": lambda p: atomic_write_json(p, {"a": 1}),
        "write_npz": lambda p: container.write_npz(p, {"x": np.arange(3)}),
    }


WRITERS = ["model.save", "Solution.save", "atomic_write_text", "atomic_write_json",
           "write_npz"]


def _kind(path: Path) -> int:
    return stat.S_IFMT(os.lstat(path).st_mode)


def _no_temporaries(folder: Path) -> bool:
    return not list(folder.glob(f".*{TMP_SUFFIX}"))


def _fifo(path: Path) -> None:
    os.mkfifo(path)


def _chardev(path: Path) -> None:
    if os.geteuid() != 0:
        pytest.skip("making a device node needs root")
    try:
        os.mknod(path, 0o666 | stat.S_IFCHR, os.makedev(1, 3))  # a second /dev/null
    except PermissionError:
        pytest.skip("device nodes cannot be made here")


def _socket(path: Path) -> socket.socket:
    if len(os.fsencode(path)) >= 100:
        pytest.skip("the temporary path is too long for a unix socket")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.bind(os.fspath(path))
    return s


@pytest.mark.parametrize("writer", WRITERS)
@pytest.mark.parametrize("node, words", [
    ("fifo", "is a FIFO (named pipe)"),
    ("chardev", "is a character device"),
    ("socket", "is a socket"),
    ("folder", "is a folder"),
])
def test_a_special_file_or_folder_is_refused_and_left_as_it_was(tmp_path, model, solution,
                                                                writer, node, words):
    path = tmp_path / "target.npz"
    keep = None
    if node == "fifo":
        _fifo(path)
    elif node == "chardev":
        _chardev(path)
    elif node == "socket":
        keep = _socket(path)
    else:
        path.mkdir()
        (path / "inside").write_text("kept")
    before = _kind(path)
    try:
        with pytest.raises(InputError) as e:
            _writers(model, solution)[writer](path)
    finally:
        if keep is not None:
            keep.close()
    msg = str(e.value)
    assert e.value.argument == "path" and str(path) in msg and words in msg, msg
    assert _kind(path) == before  # still the FIFO / device / socket / folder
    if node == "folder":
        assert (path / "inside").read_text() == "kept"
    assert _no_temporaries(tmp_path)


def _no_write(*args, **kwargs):
    raise AssertionError("a write was started")


def test_dev_null_is_refused_before_any_write(monkeypatch, model):
    """The report's `--out /dev/null`: refused by the check alone (a temporary file is never
    even opened, so a regression could not replace the real device)."""
    monkeypatch.setattr(container.tempfile, "mkstemp", _no_write)
    rdev = os.stat("/dev/null").st_rdev
    for write in (model.save, lambda p: atomic_write_text(p, "x")):
        with pytest.raises(InputError, match="is a character device"):
            write("/dev/null")
    assert stat.S_ISCHR(os.lstat("/dev/null").st_mode)
    assert os.stat("/dev/null").st_rdev == rdev


@pytest.mark.parametrize("writer", WRITERS)
def test_a_symlink_keeps_being_a_link_and_its_target_gets_the_content(tmp_path, model,
                                                                       solution, writer):
    real = tmp_path / "real.npz"
    real.write_text("old content")
    link = tmp_path / "link.npz"
    link.symlink_to("real.npz")  # relative, as `ln -s` makes it
    chain = tmp_path / "chain.npz"
    chain.symlink_to(link)  # a link to the link
    _writers(model, solution)[writer](chain)
    assert chain.is_symlink() and os.readlink(chain) == str(link)
    assert link.is_symlink() and os.readlink(link) == "real.npz"
    assert real.is_file() and not real.is_symlink()
    reference = tmp_path / "reference.npz"
    _writers(model, solution)[writer](reference)
    assert real.read_bytes() == reference.read_bytes()  # the content, written in full
    assert sorted(p.name for p in tmp_path.iterdir()) == ["chain.npz", "link.npz", "real.npz",
                                                          "reference.npz"]


def test_a_saved_model_and_solution_load_through_the_link(tmp_path, model, solution):
    (tmp_path / "m.npz").write_text("old")
    (tmp_path / "link-m.npz").symlink_to("m.npz")
    model.save(tmp_path / "link-m.npz")
    assert lmc.TransferModel.load(tmp_path / "m.npz").digest == model.digest
    (tmp_path / "link-s.lmc").symlink_to(tmp_path / "s.lmc")  # dangling: the target is created
    solution.save(tmp_path / "link-s.lmc")
    assert (tmp_path / "link-s.lmc").is_symlink() and (tmp_path / "s.lmc").is_file()
    np.testing.assert_array_equal(lmc.Solution.load(tmp_path / "s.lmc").policy, solution.policy)


def test_a_link_to_a_fifo_a_folder_or_a_loop_is_refused(tmp_path, model):
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "to-fifo").symlink_to("fifo")
    (tmp_path / "dir").mkdir()
    (tmp_path / "to-dir").symlink_to("dir")
    (tmp_path / "loop-a").symlink_to("loop-b")
    (tmp_path / "loop-b").symlink_to("loop-a")
    cases = {"to-fifo": f"FIFO (named pipe) at the symbolic link's target "
                        f"{str(tmp_path / 'fifo')!r}",
             "to-dir": "is a folder at the symbolic link's target",
             "loop-a": "its symbolic links loop"}
    for name, words in cases.items():
        with pytest.raises(InputError) as e:
            model.save(tmp_path / name)
        assert words in str(e.value), str(e.value)
        assert (tmp_path / name).is_symlink()
    assert stat.S_ISFIFO(os.lstat(tmp_path / "fifo").st_mode)
    assert list((tmp_path / "dir").iterdir()) == []
    assert _no_temporaries(tmp_path)


@pytest.mark.parametrize("writer", WRITERS)
def test_a_missing_folder_is_refused_and_not_created(tmp_path, model, solution, writer):
    missing = tmp_path / "nonexistent" / "deeper"
    with pytest.raises(InputError) as e:
        _writers(model, solution)[writer](missing / "x.lmc")
    msg = str(e.value)
    assert "no such folder" in msg and f"Create the folder {str(missing)!r} first" in msg
    assert not (tmp_path / "nonexistent").exists()


def test_a_file_on_the_way_is_refused(tmp_path, model):
    (tmp_path / "afile").write_text("keep")
    with pytest.raises(InputError, match="its folder is a file"):
        model.save(tmp_path / "afile" / "x.npz")
    assert (tmp_path / "afile").read_text() == "keep"


def test_a_regular_file_is_still_replaced_and_a_new_one_created(tmp_path, model):
    path = tmp_path / "m.npz"
    model.save(path)
    first = path.read_bytes()
    path.write_text("not a model")
    model.save(path)
    assert path.read_bytes() == first and _kind(path) == stat.S_IFREG


def test_a_path_turned_into_a_fifo_during_the_write_is_not_replaced(tmp_path):
    """The rule is checked again just before the rename."""
    path = tmp_path / "out.txt"
    path.write_text("old")
    with pytest.raises(InputError, match="FIFO"), atomic_open(path, "w") as fh:
        fh.write("new")
        path.unlink()
        os.mkfifo(path)
    assert stat.S_ISFIFO(os.lstat(path).st_mode)
    assert _no_temporaries(tmp_path)


def test_empty_and_non_paths_are_refused(model):
    for bad, words in [("", "empty path"), (3, "not a path"), (b"x.npz", "not a str path")]:
        with pytest.raises(InputError, match=words):
            model.save(bad)


# ----------------------------------------------------------------------------- the CLI


@pytest.mark.parametrize("flag", ["--out", "--json", "--save-model"])
def test_the_cli_refuses_a_fifo_before_any_work(tmp_path, capsys, no_work, flag):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    assert main(["solve", flag, str(fifo)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"lmcontrol: error: invalid `{flag}`: is a FIFO") and "\n" == err[-1]
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_the_cli_refuses_dev_null_before_any_work(capsys, no_work, monkeypatch):
    monkeypatch.setattr(container.tempfile, "mkstemp", _no_write)
    assert main(["solve", "--out", "/dev/null"]) == 2
    assert "invalid `--out`: is a character device" in capsys.readouterr().err
    assert stat.S_ISCHR(os.lstat("/dev/null").st_mode)


def test_the_cli_writes_through_a_symlink(tmp_path, capsys):
    (tmp_path / "sol.json").write_text("{}")
    (tmp_path / "link.json").symlink_to("sol.json")
    assert main(["solve", "--boxes", "6", "--samples", "2", "--json",
                 str(tmp_path / "link.json"), "--quiet"]) == 0
    assert (tmp_path / "link.json").is_symlink()
    assert '"status": "optimal"' in (tmp_path / "sol.json").read_text()
