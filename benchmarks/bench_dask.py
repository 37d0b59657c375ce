"""The Ulam build on a Dask cluster: 1 against 2 workers, against the serial build.

One model (by default the 4-d cart-pole of ``lmc.systems.cart_pole_4d``, Case 1, at 14^4 =
38,416 boxes, 4 samples per box, 3 RK4 substeps: 26 M map evaluations) is built

* serially in a fresh process with one numba thread (``NUMBA_NUM_THREADS=1``) and with two;
* on a ``LocalCluster`` of 1 and of 2 worker processes, one Dask thread and one numba thread
  each (``NUMBA_NUM_THREADS=1`` in the workers' environment), the default chunking (the
  serial block's boxes, at least four tasks per worker) and, with ``--chunks``, others;

each ``--repeat`` times (the best is reported), after a warm-up build that compiles the
kernels (or loads them from numba's cache) everywhere. Every distributed model is checked to
be the serial one (same digest). Reported: wall time, speed-up against the 1-worker build, the
CPU seconds each worker process spent per build (how the work divides, whatever else the
machine runs) and the peak RSS of the worker processes (their high-water mark, reset before the
timed builds).

Usage::

    python benchmarks/bench_dask.py
    python benchmarks/bench_dask.py --system pendulum --boxes 150
    python benchmarks/bench_dask.py --quick

Results: ``<out>/bench_dask.csv`` (default ``benchmarks/results``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from common import RESULTS, machine, peak_rss_mib, reset_peak_rss, write_csv

FIELDS = ("run", "workers", "chunks", "tasks", "seconds", "speedup_vs_1_worker",
          "cpu_seconds_per_worker", "worker_peak_rss_MiB", "identical", "load")


def _system(args: argparse.Namespace):  # noqa: ANN202
    import lmcontrol as lmc

    if args.system == "pendulum":
        return lmc.systems.cart_pendulum(noise="damping", sigma=0.1, substeps=args.substeps)
    return lmc.systems.cart_pole_4d(noise="damping", sigma=0.1, substeps=args.substeps)


def _kw(args: argparse.Namespace) -> dict:
    return {"boxes": args.boxes, "samples_per_box": args.samples, "seed": 0, "quiet": True}


def serial_child(args: argparse.Namespace) -> dict:
    import lmcontrol as lmc

    system = _system(args)
    lmc.discretize(system, **{**_kw(args), "boxes": 3})  # compile / load the kernels
    best = float("inf")
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        model = lmc.discretize(system, **_kw(args))
        best = min(best, time.perf_counter() - t0)
    return {"seconds": best, "digest": model.digest}


def dask_run(args: argparse.Namespace, workers: int, chunks: dict | None) -> dict:
    import distributed

    import lmcontrol as lmc

    system = _system(args)
    env = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    with distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                  dashboard_address=":0", env=env) as cluster, \
            distributed.Client(cluster) as client:
        lmc.discretize(system, **{**_kw(args), "boxes": 3}, client=client)  # warm-up
        client.run(reset_peak_rss)
        cpu0 = client.run(time.process_time)
        best = float("inf")
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            model = lmc.discretize(system, **_kw(args), client=client, chunks=chunks)
            best = min(best, time.perf_counter() - t0)
        cpu1 = client.run(time.process_time)
        cpu = sorted((cpu1[w] - cpu0[w]) / args.repeat for w in cpu1)
        peaks = client.run(peak_rss_mib)
        from lmcontrol.model.distributed import chunk_sizes, plan
        from lmcontrol.model.ulam import CHUNK_SAMPLES

        N, M, L = model.n_boxes, model.n_controls, system.noise.n_values
        nb, nc, nl = chunk_sizes(chunks, N, M, L, args.samples, CHUNK_SAMPLES,
                                 workers)
        tasks = len(plan(N, M, L, nb, nc, nl))
    return {"seconds": best, "digest": model.digest, "peak": max(peaks.values()),
            "tasks": tasks, "cpu": " / ".join(f"{c:.1f}" for c in cpu)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--system", choices=("cartpole", "pendulum"), default="cartpole")
    ap.add_argument("--boxes", type=int, default=None, help="boxes per dimension (default "
                    "14 for the cart-pole, 150 for the pendulum)")
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--substeps", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--chunks", default="", help="extra chunkings for 2 workers, as JSON "
                    "dicts separated by ';', e.g. '{\"boxes\": 2000};{\"noise\": 5}'")
    ap.add_argument("--quick", action="store_true", help="6^4 boxes, one repeat")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--serial-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.boxes is None:
        args.boxes = 14 if args.system == "cartpole" else 150
    if args.quick:
        args.boxes, args.repeat = (6 if args.system == "cartpole" else 30), 1
    if args.serial_child:
        print(json.dumps(serial_child(args)), flush=True)
        return 0
    print(f"{machine()}; {args.system} at {args.boxes} boxes per dimension, {args.samples} "
          f"samples per box, {args.substeps} substeps, best of {args.repeat}", flush=True)
    rows = []
    cmd = [sys.executable, __file__, "--serial-child", "--system", args.system, "--boxes",
           str(args.boxes), "--samples", str(args.samples), "--substeps", str(args.substeps),
           "--repeat", str(args.repeat)]
    ref = None
    for threads in (1, 2):
        env = dict(os.environ, NUMBA_NUM_THREADS=str(threads))
        out = json.loads(subprocess.run(cmd, env=env, capture_output=True, text=True,
                                        check=True).stdout.strip().splitlines()[-1])
        ref = ref or out["digest"]
        rows.append({"run": f"serial, {threads} numba thread{'s' * (threads > 1)}",
                     "workers": 0, "chunks": "", "tasks": "", "seconds": out["seconds"],
                     "worker_peak_rss_MiB": "", "identical": out["digest"] == ref,
                     "load": round(os.getloadavg()[0], 2)})
        print(rows[-1], flush=True)
    runs = [(1, None), (2, None)] + [(2, json.loads(c)) for c in args.chunks.split(";") if c]
    one = None
    for workers, chunks in runs:
        out = dask_run(args, workers, chunks)
        one = one or out["seconds"]
        rows.append({"run": f"dask, {workers} worker{'s' * (workers > 1)}",
                     "workers": workers, "chunks": json.dumps(chunks) if chunks else "default",
                     "tasks": out["tasks"], "seconds": out["seconds"],
                     "speedup_vs_1_worker": one / out["seconds"],
                     "cpu_seconds_per_worker": out["cpu"],
                     "worker_peak_rss_MiB": out["peak"], "identical": out["digest"] == ref,
                     "load": round(os.getloadavg()[0], 2)})
        print(rows[-1], flush=True)
    path = write_csv(rows, Path(args.out) / "bench_dask.csv", FIELDS)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
