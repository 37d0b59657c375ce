.. The measured solver comparison, included by docs/solvers.rst. Everything here is quoted from
   files committed with the figures' provenance: README.md ("Solvers on the paper's data,
   measured") and benchmarks/results/solver_notes.md. When the fuller benchmark lands
   (benchmarks/bench_solvers.py), replace this file with its table; nothing else in the docs
   depends on its contents.

The figures below were measured on the project's 2-core development machine and are quoted from
``README.md`` and ``benchmarks/results/solver_notes.md``; rerun the scripts named to measure
them on yours. Seconds depend on the machine and on solver versions; the ratios and statuses are
what carries over.

**Case 1 at the paper's 70 x 70 boxes, gamma = 1.1** (``benchmarks/bench_certified.py``, one
run; all answers certified and equal to 1e-13):

.. list-table::
   :header-rows: 1

   * - run
     - seconds
     - iterations
     - certified policy iteration is faster by
   * - certified policy iteration (``"pi"``)
     - 0.37
     - 1
     - —
   * - value iteration (``"vi"``)
     - 0.41
     - 166 sweeps
     -
   * - simplex warm-started from the policy's basis (``"highspy"``), primal / dual
     - 0.45 / 0.64
     - 0 / 0
     -
   * - cold HiGHS simplex, primal, presolve on / off
     - 246 / 204
     - 47372 / 48416
     - 673x / 558x
   * - cold HiGHS simplex, dual, presolve on / off
     - 319 / 140
     - 17853 / 19843
     - 872x / 382x
   * - cold HiGHS IPM + crossover, primal, presolve on / off
     - 16.0 / 11.7
     - 50 / 42
     - 44x / 32x
   * - cold HiGHS IPM + crossover, dual, presolve on / off
     - 13.2 / 14.4
     - 48 / 47
     - 36x / 39x

**Every cvxpy backend at 40 x 40 boxes** (n = 1596 non-target boxes, M = 17), gamma = 1.1, 120 s
limit per run (``benchmarks/bench_lp_compile.py --boxes 40``; cvxpy 1.9.3, HiGHS 1.16, Clarabel
0.11, OSQP 1.1, SCS 3.3, OR-Tools 9.15). Status, seconds compile / solve, and the relative
objective error against the median certified optimum:

.. list-table::
   :header-rows: 1

   * - backend
     - primal
     - dual
   * - highs
     - optimal, 0.06 / 7.8, 0
     - optimal, 0.06 / 8.8, 1e-12
   * - clarabel
     - optimal [#split]_, 0.08 / 7.7, 2e-9
     - optimal, 0.06 / 7.0, 1e-9
   * - osqp
     - time_limit, 0.05 / 120, 1e-4
     - time_limit, 0.06 / 108 (1e5 iterations), 2.5e-2
   * - scs
     - optimal, 0.09 / 1.3, 1e-8
     - time_limit [#scs]_, 0.12 / 120, 3e-8
   * - glop
     - optimal, 0.38 / 2.2, 1e-13
     - optimal, 0.23 / 1.9, 9e-13
   * - pdlp
     - optimal, 0.09 / 21.3, 1e-9
     - optimal, 0.06 / 14.8, 3e-9
   * - scipy
     - optimal, 0.06 / 8.8, 0
     - optimal, 0.07 / 10.2, 1e-12

Modelling (cvxpy compilation) is under 1% of a solve at this size.

.. [#split] Measured ``optimal_inaccurate`` at first: the interior point left slivers of mass on
   worse controls in 236 boxes. Since the policy extraction ignores such slivers it is certified
   ``optimal``.
.. [#scs] SCS reports "solved (inaccurate - reached time_limit_secs)"; its last iterate passes
   the certificate only at loose tolerances.
