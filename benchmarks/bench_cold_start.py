"""Cold start: the first ``lmcontrol paper`` (numba compiling its kernels) against the second.

Runs the default main job, ``lmcontrol paper``, twice in a subprocess, both times with the same
fresh ``NUMBA_CACHE_DIR``: the first run compiles every kernel and writes the cache (cold), the
second loads it (warm). Prints both wall-clock times, their ratio and whether issue 22's target
(cold <= 2 x warm) is met, the CPU seconds of each run, the machine's load before and after
(``os.getloadavg``), and the kernels compiled in the cold run with the wall-clock and CPU
seconds of each (``lmcontrol.kernels.COMPILATIONS``; a kernel's seconds include the functions
compiled within it). Writes
``results/cold_start.csv`` (one row per run) and ``results/cold_start_kernels.csv``.

    python benchmarks/bench_cold_start.py            # the full lmcontrol paper, cold and warm
    python benchmarks/bench_cold_start.py --quick    # lmcontrol paper --quick (CI)

``--label`` names the result files (e.g. ``--label before`` with ``PYTHONPATH`` pointing at an
older checkout, which the children inherit).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS, machine, write_csv  # noqa: E402

#: The child: ``lmcontrol paper`` as the console script runs it (lmcontrol.apps.cli.main), then
#: the kernels it compiled, as JSON, into the file named by argv[1].
CHILD = """
import json, sys
from lmcontrol.apps.cli import main
code = main(sys.argv[2:])
import lmcontrol.kernels as k
with open(sys.argv[1], "w") as fh:
    json.dump(getattr(k, "COMPILATIONS", []), fh)  # none before the list existed
sys.exit(code)
"""


def run_once(args: list[str], cache: Path, work: Path, label: str) -> dict:
    """One ``lmcontrol paper`` in a subprocess with ``NUMBA_CACHE_DIR=cache``: its wall-clock
    seconds, the load average before it and the kernels it compiled."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    log = work / f"{label}.json"
    load = os.getloadavg()[0]
    cpu0 = _children_cpu()
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-c", CHILD, str(log), "paper",
                          "--out", str(work / label), *args], env=env, capture_output=True,
                         text=True)
    seconds = time.perf_counter() - t0
    cpu = _children_cpu() - cpu0
    if run.returncode != 0:
        sys.exit(f"lmcontrol paper failed ({label}, exit {run.returncode}):\n{run.stderr}")
    kernels = json.loads(log.read_text())
    return {"run": label, "seconds": seconds, "cpu_seconds": cpu, "load_before": load,
            "kernels_compiled": len(kernels),
            "compile_cpu_seconds": sum(c[3] for c in kernels if len(c) > 3),
            "compile_log": kernels, "notice": "compiling numerical kernels" in run.stderr}


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="lmcontrol paper --quick")
    ap.add_argument("--label", default="", help="suffix of the result files")
    a = ap.parse_args()
    args = ["--quick"] if a.quick else []
    print(machine())
    print(f"job: lmcontrol paper {' '.join(args)}".rstrip())
    with tempfile.TemporaryDirectory(prefix="lmc-cold-") as tmp:
        work = Path(tmp)
        cache = work / "numba-cache"
        runs = [run_once(args, cache, work, "cold"), run_once(args, cache, work, "warm")]
    cold, warm = runs
    ratio = cold["seconds"] / warm["seconds"]
    for r in runs:
        print(f"{r['run']}: {r['seconds']:.1f} s wall, {r['cpu_seconds']:.1f} s CPU (load "
              f"before {r['load_before']:.2f}; {r['kernels_compiled']} compilations, "
              f"notice printed: {r['notice']})")
    print(f"load after: {os.getloadavg()[0]:.2f}")
    print(f"cold / warm = {ratio:.2f}; target cold <= 2 x warm: "
          f"{'met' if ratio <= 2 else 'not met'}")
    print(f"CPU: cold / warm = {cold['cpu_seconds'] / warm['cpu_seconds']:.2f}")
    print("kernels compiled in the cold run (wall and CPU seconds, nested ones included):")
    for name, sig, s, c in sorted(cold["compile_log"], key=lambda c: -c[2]):
        print(f"  {s:7.2f} {c:7.2f}  {name}({sig[:90]}{'...' if len(sig) > 90 else ''})")
    tag = ("_quick" if a.quick else "") + (f"_{a.label}" if a.label else "")
    write_csv([{k: v for k, v in r.items() if k != "compile_log"} for r in runs],
              RESULTS / f"cold_start{tag}.csv")
    if cold["compile_log"]:
        write_csv([{"kernel": n, "signature": s, "seconds": t, "cpu_seconds": c}
                   for n, s, t, c in cold["compile_log"]],
                  RESULTS / f"cold_start{tag}_kernels.csv")


if __name__ == "__main__":
    main()
