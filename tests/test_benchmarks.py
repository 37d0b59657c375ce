"""The benchmark scripts' ``--quick`` modes run on a fresh checkout and write their results.

The figures themselves are measured by the full runs (``benchmarks/README.md``); this only
guards the scripts against rotting as the library changes: each runs as a user would start it
(``python benchmarks/<script>.py --quick --out DIR``), exits 0 and leaves a non-empty CSV.
"""

from __future__ import annotations

import csv
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: script -> the CSV files its quick run must write (relative to --out)
SCRIPTS = {
    "bench_solvers.py": ("runs.csv", "summary.csv"),
    "bench_build.py": ("bench_build_damping_20.csv",),
    "cartpole4d.py": ("cartpole4d_damping.csv",),
    "bench_dask.py": ("bench_dask.csv",),
    "bench_gamma.py": ("bench_gamma.csv",),
    "bench_sweeps.py": ("bench_sweeps.csv",),
}


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_quick_mode_runs_and_writes_its_csv(script, tmp_path):
    if script == "bench_dask.py" and importlib.util.find_spec("distributed") is None:
        pytest.skip("the distributed extra is not installed")
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), "--quick",
                           "--out", str(tmp_path)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{script}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert ": failed (" not in proc.stdout, proc.stdout[-3000:]  # cartpole4d's failed child
    for name in SCRIPTS[script]:
        with (tmp_path / name).open() as fh:
            rows = list(csv.DictReader(fh))
        assert rows, f"{script}: {name} has no rows"
