"""Files: atomic replacement with the umask's mode, and no stale temporaries after a kill -9
(issue 9, items 8: "files are written mode 0600 whatever the umask", "stale .tmp files after
a kill")."""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
from problems import chain_model

from lmcontrol.io.container import (
    TMP_SUFFIX,
    atomic_open,
    atomic_write_json,
    atomic_write_text,
    remove_stale_temporaries,
)

ROOT = Path(__file__).resolve().parents[1]


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture
def umask():
    """Set the process umask for one test and restore it afterwards."""
    old = os.umask(0o022)
    os.umask(old)

    def set_mask(mask: int) -> None:
        os.umask(mask)

    yield set_mask
    os.umask(old)


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664),
                                        (0o000, 0o666)])
def test_new_and_replaced_files_get_the_umask_mode(tmp_path, umask, mask, mode):
    umask(mask)
    writers = {
        "a.txt": lambda p: atomic_write_text(p, "x"),
        "b.json": lambda p: atomic_write_json(p, {"a": 1}),
        "m.npz": lambda p: chain_model().save(p),
    }
    for name, write in writers.items():
        path = tmp_path / name
        write(path)
        assert _mode(path) == mode, name
        os.chmod(path, 0o400)  # an existing file is replaced, with the umask's mode again
        write(path)
        assert _mode(path) == mode, name
    assert not list(tmp_path.glob(f".*{TMP_SUFFIX}"))


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "keep.txt"
    atomic_write_text(path, "old")
    with pytest.raises(RuntimeError), atomic_open(path, "w") as fh:
        fh.write("half")
        raise RuntimeError("interrupted")
    assert path.read_text() == "old"
    assert not list(tmp_path.glob(f".*{TMP_SUFFIX}"))


_WRITER = """
import sys, time
from lmcontrol.io.container import atomic_open
with atomic_open(sys.argv[1], "w") as fh:
    fh.write("half of the new content")
    fh.flush()
    print("writing", flush=True)
    time.sleep(60)
"""


def test_kill_9_mid_write_keeps_the_old_file_and_the_next_write_cleans_up(tmp_path):
    path = tmp_path / "model.txt"
    atomic_write_text(path, "old")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], env=env,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "writing"
        stale = list(tmp_path.glob(f".{path.name}.*{TMP_SUFFIX}"))
        assert len(stale) == 1 and str(proc.pid) in stale[0].name
        # a live writer's temporary is never removed
        assert remove_stale_temporaries(path) == []
        assert stale[0].exists()
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert path.read_text() == "old"  # the kill left the old file intact
    assert stale[0].exists()  # ... and a stale temporary, as issue 9 found
    atomic_write_text(path, "new")  # the next write to the same path removes it
    assert path.read_text() == "new"
    assert not list(tmp_path.glob(f".*{TMP_SUFFIX}"))


def test_only_this_hosts_dead_writers_are_cleaned(tmp_path):
    path = tmp_path / "x.txt"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    time.sleep(0.05)
    from lmcontrol.io import container

    mine_dead = tmp_path / f".x.txt.{container._HOST}-{dead.pid}.abc{TMP_SUFFIX}"
    mine_alive = tmp_path / f".x.txt.{container._HOST}-{os.getpid()}.abc{TMP_SUFFIX}"
    other_host = tmp_path / f".x.txt.0000zzzz-{dead.pid}.abc{TMP_SUFFIX}"
    other_name = tmp_path / f".y.txt.{container._HOST}-{dead.pid}.abc{TMP_SUFFIX}"
    for f in (mine_dead, mine_alive, other_host, other_name):
        f.write_text("stale?")
    assert remove_stale_temporaries(path) == [mine_dead]
    assert not mine_dead.exists()
    assert mine_alive.exists() and other_host.exists() and other_name.exists()
