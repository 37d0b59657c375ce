"""What fewer RK4 substeps do to the model, the optimum and the closed loop.

For the paper's pendulum (``--case``, ``--boxes`` x ``--boxes`` boxes, 10 samples per box, seed
0) the model is built with each of ``--substeps`` (default 2, 3, 5, 10) and with a
high-accuracy reference (``--reference`` substeps, default 64: RK4's error is then (10/64)^4 =
6e-4 of the error at 10), and for each count the study prints

* the largest image error in box widths, over every sample point, control and noise value
  (against the reference images), and the tolerance-based choice of
  :func:`lmcontrol.model.substeps.choose_substeps` at ``--tol``;
* the fraction of sample images that land in another box than the reference's;
* the matrices' distance from the reference: the mean over boxes and controls of the L1
  distance of the rows, ``mean |P_k[a][i] - P_ref[a][i]|_1`` (0: identical, 2: disjoint);
* the optimum at gamma 1.05 (certified ``"pi"``): objective relative to the reference's, the
  boxes whose optimal control differs, and the closed-loop attracted fraction (simulated on
  the system with 10 substeps, 8 states per box, 100 steps, as ``lmcontrol paper`` does);
* the build time.

Usage::

    python benchmarks/study_substeps.py                   # 70 x 70, Case 1
    python benchmarks/study_substeps.py --case erasure
    python benchmarks/study_substeps.py --quick           # 20 x 20

Results: ``<out>/study_substeps_<case>_<boxes>.csv`` (default ``benchmarks/results``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from common import RESULTS, machine, write_csv

import lmcontrol as lmc
from lmcontrol import kernels
from lmcontrol.model.substeps import choose_substeps


def images(system: lmc.systems.ControlledSystem, grid: lmc.BoxGrid, pts: np.ndarray,
           substeps: int) -> np.ndarray:
    """``(M, L, N, S, q)`` images of every sample (compiled when available)."""
    flow = system.flow.with_substeps(substeps)
    M, L = system.n_controls, system.noise.n_values
    X = pts.reshape(-1, grid.dim)
    out = np.empty((M, L, X.shape[0], grid.dim))
    for a in range(M):
        for l in range(L):
            u = np.broadcast_to(system.controls[a], (X.shape[0], system.control_dim))
            xi = np.broadcast_to(system.noise.values[l], (X.shape[0], system.noise.dim))
            if kernels.numba_available():
                out[a, l] = kernels.flow_points(flow.vector_field, X, u, xi, flow.dt, substeps)
            else:
                out[a, l] = flow(X, u, xi)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boxes", type=int, default=70)
    ap.add_argument("--case", choices=("damping", "erasure"), default="damping")
    ap.add_argument("--substeps", default="2,3,5,10")
    ap.add_argument("--reference", type=int, default=64)
    ap.add_argument("--tol", type=float, default=1e-3)
    ap.add_argument("--gamma", type=float, default=1.05)
    ap.add_argument("--quick", action="store_true", help="20 x 20 boxes, no simulation")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    n = 20 if args.quick else args.boxes
    kw = {"noise": "damping", "sigma": 0.1} if args.case == "damping" else {
        "noise": "erasure", "p": 0.85}
    system = lmc.systems.cart_pendulum(**kw)
    grid = lmc.BoxGrid.from_domain(system.domain, (n, n))
    pts = grid.sample_points(10, "random", 0)
    counts = [int(k) for k in args.substeps.split(",") if k]
    print(f"{machine()}; {args.case}, {n} x {n} boxes, 10 samples per box, reference "
          f"{args.reference} substeps", flush=True)
    choice = choose_substeps(system, grid, args.tol)
    print(choice.summary(), flush=True)
    ref_img = images(system, grid, pts, args.reference)
    ref_box = grid.index(ref_img.reshape(-1, 2)).reshape(ref_img.shape[:-1])
    ref_model = lmc.discretize(system, boxes=(n, n), samples_per_box=10, seed=0, quiet=True,
                               substeps=args.reference)
    ref_sol = lmc.solve(ref_model, gamma=args.gamma, solver="pi")
    sim_system = lmc.systems.cart_pendulum(**kw)  # the true system: 10 substeps

    def simulate(model: lmc.TransferModel, sol: lmc.Solution) -> float:
        if args.quick:
            return float("nan")
        return lmc.simulate(sim_system, model, sol.policy, samples_per_box=8, steps=100,
                            seed=1, quiet=True).attracted_fraction

    ref_att = simulate(ref_model, ref_sol)
    rows = []
    for k in [*counts, args.reference]:
        img = images(system, grid, pts, k)
        err = float(np.max(np.abs(img - ref_img) / grid.widths))
        box = grid.index(img.reshape(-1, 2)).reshape(img.shape[:-1])
        n_changed = int(np.count_nonzero(box != ref_box))
        changed = n_changed / box.size
        t0 = time.perf_counter()
        model = lmc.discretize(system, boxes=(n, n), samples_per_box=10, seed=0, quiet=True,
                               substeps=k)
        t_build = time.perf_counter() - t0
        dist = float(np.mean([np.asarray(abs(A - B).sum(axis=1)).mean()
                              for A, B in zip(model.P, ref_model.P, strict=True)]))
        sol = lmc.solve(model, gamma=args.gamma, solver="pi")
        obj = (sol.objective - ref_sol.objective) / abs(ref_sol.objective)
        differ = int(np.count_nonzero(sol.policy != ref_sol.policy))
        att = simulate(model, sol)
        row = {"substeps": k, "max_image_error_box_widths": err,
               "samples_changing_box": changed, "samples_changing_box_count": n_changed,
               "mean_row_L1_distance": dist,
               "status": str(sol.status), "objective_rel_diff": obj,
               "boxes_with_other_control": differ, "attracted_fraction": att,
               "reference_attracted_fraction": ref_att, "build_s": t_build}
        rows.append(row)
        print(f"substeps {k:3d}: image error {err:.2e} box widths, {n_changed} of {box.size} "
              f"sample images ({100 * changed:.2e}%) in another box, row L1 distance "
              f"{dist:.2e}; optimum {sol.status}, "
              f"objective {obj:+.2e} relative, {differ} of {model.n_boxes} boxes with another "
              f"control, attracted {100 * att:.2f}% (reference {100 * ref_att:.2f}%); build "
              f"{t_build:.2f} s", flush=True)
    path = write_csv(rows, Path(args.out) / f"study_substeps_{args.case}_{n}.csv")
    print(f"saved {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
