.. The measured solver comparison, included by docs/solvers.rst: the last full run of
   benchmarks/bench_solvers.py (its figures are quoted in benchmarks/README.md and README.md).
   Regenerate after a new full run; nothing else in the docs depends on this file.

The last full run of ``benchmarks/bench_solvers.py`` (2026-12-14, the project's 2-core machine at
load 3-5, 60 s limit per run): the paper's three models, the LP backends on 20 x 20 to 40 x 40
boxes at gamma 1.05 (Case 1 also at 1.0, 1.1 and 0.999 gamma_max), the DP backends also on
50 x 50 to 100 x 100; 353 runs, each certified by lmcontrol. The shifted geometric mean of the
solve time (shift 10 s) counts a failed run at the limit; the slope is that of log(solve time)
against log(boxes) over the certified runs. Seconds depend on the machine and on solver
versions; the ranking and the statuses are what carries over.

.. list-table::
   :header-rows: 1

   * - backend
     - form
     - runs
     - certified optimal
     - not certified
     - shifted geometric mean [s]
     - log-log slope
   * - ``pi``
     - both
     - 34
     - 34
     - none
     - 0.50
     - 0.89
   * - ``highspy-ipm``
     - dual
     - 13
     - 13
     - none
     - 1.60
     - 1.62
   * - ``highs``
     - primal
     - 13
     - 13
     - none
     - 1.71
     - 1.98
   * - ``highspy``
     - primal
     - 13
     - 13
     - none
     - 1.73
     - 2.19
   * - ``scipy``
     - primal
     - 13
     - 13
     - none
     - 1.79
     - 2.15
   * - ``vi``
     - both
     - 34
     - 34
     - none
     - 2.01
     - 0.66
   * - ``glop``
     - primal
     - 13
     - 13
     - none
     - 2.09
     - 1.66
   * - ``clarabel``
     - dual
     - 13
     - 12
     - 1 error
     - 2.67
     - 2.08
   * - ``highspy``
     - dual
     - 13
     - 13
     - none
     - 3.26
     - 2.48
   * - ``highs``
     - dual
     - 13
     - 13
     - none
     - 3.42
     - 2.22
   * - ``scipy``
     - dual
     - 13
     - 13
     - none
     - 3.44
     - 2.42
   * - ``scipy-linprog``
     - dual
     - 13
     - 13
     - none
     - 3.57
     - 2.38
   * - ``highspy-ipm``
     - primal
     - 13
     - 11
     - 2 error
     - 4.38
     - 1.57
   * - ``scs``
     - primal
     - 13
     - 11
     - 2 error
     - 4.78
     - 1.72
   * - ``clarabel``
     - primal
     - 13
     - 11
     - 1 error, 1 optimal_inaccurate
     - 4.97
     - 2.21
   * - ``glop``
     - dual
     - 13
     - 11
     - 2 error
     - 5.35
     - 1.58
   * - ``pdlp``
     - dual
     - 13
     - 11
     - 2 time_limit
     - 10.85
     - 1.42
   * - ``pdlp``
     - primal
     - 13
     - 10
     - 3 time_limit
     - 15.69
     - 1.15
   * - ``scs``
     - dual
     - 13
     - 9
     - 1 error, 3 time_limit
     - 20.17
     - 2.62
   * - ``highspy-pdlp``
     - dual
     - 13
     - 11
     - 2 time_limit
     - 22.43
     - 1.09
   * - ``highspy-pdlp``
     - primal
     - 13
     - 10
     - 3 time_limit
     - 28.65
     - 1.14
   * - ``osqp``
     - primal
     - 13
     - 1
     - 12 time_limit
     - 59.61
     - n/a
   * - ``osqp``
     - dual
     - 13
     - 0
     - 13 time_limit
     - 60.00
     - n/a

Peer ``mdpsolver`` (C++ modified policy iteration; discount below one only), 70 x 70: at gamma
0.99 1.5-1.8 s against 0.64-0.83 s for ``"pi"``, at 0.999 19.8-22.5 s against 1.2-1.9 s (the
same optimum to 3e-13); at the paper's gamma = 1.05 it refuses (``SystemExit``: the discount
must lie in (0, 1)). Apart from the first-order solvers' time limits, every failure is at
gamma 1.0 (GLOP's dual) or at 0.999 gamma_max, where HiGHS IPM and SCS claim infeasibility
that lmcontrol disproves (status ``error``, with the proof of feasibility), SCS's answer fails
the certificate and Clarabel fails or is ``optimal_inaccurate``.

Against cold HiGHS at the paper's 70 x 70 boxes (``benchmarks/bench_certified.py``, gamma 1.1):
certified ``"pi"`` 0.28 s, HiGHS IPM with crossover 38.1 s (primal) and 29.7 s (dual), all
objectives equal to 1.8e-14.
