"""Closed-loop speed: plant + the [MB08] controller in one compiled loop.

Prints steps/s at h = 1e-4 for the three scenarios (best of several repeats, warm numba
cache), and the CPU time per 5-s cycle for comparison with [MB08, §8.3] (11.2 s per cycle
at h = 1e-4 on a 2008 Core 2).

    python benchmarks/bench_closed_loop.py            # table
    python benchmarks/bench_closed_loop.py --json     # {"cases": [{"scenario", "h", ...}]}
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from controllers.scenarios import SCENARIOS, run_scenario


def bench(name: str, h: float, cycles: int, repeats: int) -> dict:
    run_scenario(name, cycles=1, h=h, log_every=0)  # warm-up (compile or load the cache)
    best = None
    for _ in range(repeats):
        res = run_scenario(name, cycles=cycles, h=h, log_every=0)
        if best is None or res.wall_time < best.wall_time:
            best = res
    period = best.controller.reference.period
    return {
        "scenario": name,
        "h": h,
        "steps": best.steps,
        "seconds": round(best.wall_time, 6),
        "steps_per_s": round(best.steps / best.wall_time, 1),
        "ms_per_5s_of_motion": round(1e3 * best.wall_time * 5.0 / (cycles * period), 3),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--h", type=float, default=1e-4, help="time step [s]")
    ap.add_argument("--cycles", type=int, default=5, help="cycles per timed run")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per case (best kept)")
    args = ap.parse_args(argv)
    cases = [bench(name, args.h, args.cycles, args.repeats) for name in SCENARIOS]
    if args.json:
        print(json.dumps({"cases": cases}))
        return 0
    print(f"{'scenario':<10} {'h':>8} {'steps':>10} {'seconds':>9} {'M steps/s':>10} "
          f"{'ms per 5 s':>11}")
    for c in cases:
        print(f"{c['scenario']:<10} {c['h']:>8.0e} {c['steps']:>10d} {c['seconds']:>9.3f} "
              f"{c['steps_per_s'] / 1e6:>10.2f} {c['ms_per_5s_of_motion']:>11.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
