"""Benchmark of the compiled LCP kernels of :mod:`sim.lcp`.

Prints the time per solve in nanoseconds, measured inside a compiled (numba) loop the way
the Moreau–Jean integrator calls the kernels:

* ``lcp_small`` for m = 1..4 (default 1e6 solves each),
* ``lcp_lemke`` and ``lcp_murty`` for m = 10 (default 2e4 solves each),

on random problems ``w = A z + b`` with ``A = B B^T + 0.1 I`` (symmetric positive definite,
like a Delassus matrix) and ``b ~ N(0, 1)`` (about half the constraints active). A pool of
``--pool`` problems is cycled through; the loop overhead (reading a problem, a checksum) is
included in the figures. Run from the repository root::

    python benchmarks/bench_lcp.py            # table
    python benchmarks/bench_lcp.py --json     # {"cases": [{"solver", "m", "ns_per_solve"}]}
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np
from numba import njit

from sim.lcp import (
    SMALL_SCRATCH,
    default_max_iter,
    lcp_lemke,
    lcp_murty,
    lcp_small,
)

SOLVER_IDS = {"small": 0, "murty": 1, "lemke": 2}


# Not cached on purpose: numba's cache does not notice edits of sim/lcp.py (the callee is in
# another file), so a cached loop could time stale kernels.
@njit
def _loop(solver, A_pool, b_pool, m, n_solves, max_iter):
    """Solve ``n_solves`` problems cycling through the pool; returns (checksum, failures)."""
    z = np.zeros(m)
    w = np.zeros(m)
    scratch = np.zeros(max(SMALL_SCRATCH, m * m + 4 * m))
    iwork = np.zeros(m, dtype=np.int64)
    tableau = np.zeros((m, 2 * m + 2))
    n_pool = A_pool.shape[0]
    checksum = 0.0
    fails = 0
    k = 0
    for _ in range(n_solves):
        if solver == 0:
            status = lcp_small(A_pool[k], b_pool[k], m, z, w, scratch)
        elif solver == 1:
            status, _it = lcp_murty(A_pool[k], b_pool[k], m, z, w, scratch, iwork, max_iter)
        else:
            status, _it = lcp_lemke(A_pool[k], b_pool[k], m, z, w, tableau, iwork, max_iter)
        fails += status != 0
        checksum += z[0]
        k += 1
        if k == n_pool:
            k = 0
    return checksum, fails


def random_spd_problems(rng, n, m):
    """``n`` problems ``A = B B^T + 0.1 I`` (m, m), ``b ~ N(0, 1)`` (m,)."""
    B = rng.standard_normal((n, m, m))
    A = B @ B.transpose(0, 2, 1) + 0.1 * np.eye(m)
    b = rng.standard_normal((n, m))
    return np.ascontiguousarray(A), np.ascontiguousarray(b)


def time_case(solver, m, n_solves, pool, rng, repeats=3):
    """Best-of-``repeats`` nanoseconds per solve of ``solver`` at size ``m``."""
    A, b = random_spd_problems(rng, pool, m)
    sid = SOLVER_IDS[solver]
    max_iter = default_max_iter(m)
    _loop(sid, A, b, m, min(n_solves, 1000), max_iter)        # compile + warm up
    best = np.inf
    fails = 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        _, fails = _loop(sid, A, b, m, n_solves, max_iter)
        best = min(best, time.perf_counter() - t0)
    if fails:
        print(f"warning: {solver} m={m}: {fails} of {n_solves} solves failed", file=sys.stderr)
    return best / n_solves * 1e9


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--n-small", type=int, default=1_000_000,
                        help="solves per case for lcp_small (m = 1..4)")
    parser.add_argument("--n-large", type=int, default=20_000,
                        help="solves per case for lemke/murty (m = 10)")
    parser.add_argument("--pool", type=int, default=1000, help="distinct random problems")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    cases = []
    for m in (1, 2, 3, 4):
        cases.append({"solver": "small", "m": m,
                      "ns_per_solve": time_case("small", m, args.n_small, args.pool, rng)})
    for solver in ("lemke", "murty"):
        cases.append({"solver": solver, "m": 10,
                      "ns_per_solve": time_case(solver, 10, args.n_large, args.pool, rng)})
    if args.json:
        print(json.dumps({"cases": [dict(c, ns_per_solve=round(c["ns_per_solve"], 1))
                                    for c in cases]}))
    else:
        print(f"{'solver':<8}{'m':>4}{'ns/solve':>12}")
        for c in cases:
            print(f"{c['solver']:<8}{c['m']:>4}{c['ns_per_solve']:>12.1f}")


if __name__ == "__main__":
    main()
