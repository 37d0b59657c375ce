"""An LP solve from Python shows its elapsed time on a terminal and prints nothing in a pipe.

The bar writes to a duplicate of descriptor 2 taken before the solve's output capture
redirects it, so it reaches the terminal while the backend's own banner goes to the log.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

#: A child that solves a tiny model with HiGHS, its backend slowed to 2.5 s (the bar appears
#: after one second).
CHILD = """
import time
import lmcontrol as lmc
from lmcontrol.solvers.registry import get_backend

backend = get_backend("highs")
real = type(backend).run
def slow(self, *args):
    time.sleep(2.5)
    return real(self, *args)
type(backend).run = slow
system = lmc.systems.cart_pendulum(noise="damping", sigma=0.1)
model = lmc.discretize(system, boxes=(8, 8), samples_per_box=2, seed=0, quiet=True)
print("status", lmc.solve(model, solver="highs", form="dual", bound=False).status)
"""


def _has_highs() -> bool:
    import lmcontrol as lmc

    return "highs" in lmc.available_solvers()


@pytest.mark.skipif(sys.platform == "win32", reason="needs a pseudo-terminal")
def test_an_lp_solve_shows_its_elapsed_time_on_a_terminal_only(tmp_path) -> None:
    if not _has_highs():
        pytest.skip("cvxpy's HiGHS is not installed")
    import fcntl
    import pty
    import struct
    import termios

    env = {**os.environ, "COLUMNS": "100"}
    master, slave = pty.openpty()
    # a terminal 100 columns wide (a fresh pseudo-terminal has none, and tqdm draws nothing)
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    try:
        proc = subprocess.run([sys.executable, "-c", CHILD], stdout=subprocess.PIPE,
                              stderr=slave, env=env, timeout=300, cwd=tmp_path)
    finally:
        os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # the slave side is closed and drained
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    terminal = b"".join(chunks).decode(errors="replace")
    assert proc.returncode == 0 and b"status optimal" in proc.stdout
    assert "highs (dual): 00:0" in terminal  # the bar, with its elapsed time
    assert "highs (dual): " in terminal.splitlines()[-1] and " s" in terminal.splitlines()[-1]
    # in a pipe: not a character
    piped = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True,
                           env=env, timeout=300, cwd=tmp_path)
    assert piped.returncode == 0 and "status optimal" in piped.stdout
    assert "highs (dual)" not in piped.stderr
