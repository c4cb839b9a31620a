"""Reproduce [MB08, §8] side by side: Tables 1-3 and Figures 6-12, the paper's numbers
beside two configurations of ours (the default and a paper-faithful one) and the runs that
attribute every difference between them to one option.

``python -m experiments.reproduce`` (alias: ``python -m controllers.reproduce``) runs every
cell of :func:`experiments.plan.build_plan` as an independent, cached job
(:mod:`experiments.sweep`), then writes ``REPRODUCTION.md`` (:mod:`experiments.report`),
``reproduction/tables.json`` (:mod:`experiments.tables`) and ``reproduction/figures/``
(:mod:`experiments.figures`).

Options: ``--quick`` (h >= 1e-4 and shorter runs, for the tests), ``--jobs N``,
``--backend {loky,threading,dask,ray}``, ``--scheduler ADDRESS`` (dask), ``--out DIR``,
``--cache-dir DIR``, ``--clear-cache``.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import sys
import time
from pathlib import Path

from experiments import figures, tables
from experiments.impact_law import standard_newton_available
from experiments.plan import SCENARIOS_T, build_plan
from experiments.report import write_report
from experiments.sweep import (
    BACKENDS,
    SALT_SOURCES,
    SweepError,
    _atomic_write_bytes,
    clear_cache,
    code_salt,
    run_sweep,
)
from sim.errors import ComplementarityGymError

ROOT = Path(__file__).resolve().parent.parent
#: The files whose uncommitted changes make the report "dirty": the sources hashed into the
#: cells' code salt (everything a cell's result depends on) and the experiments package.
CODE_PATHS = tuple(SALT_SOURCES) + ("experiments/*.py",)


def build_parser(prog: str = "python -m experiments.reproduce") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Reproduce [MB08] §8 (Tables 1-3, "
                                                       "Figs. 6-12) side by side with the paper.")
    p.add_argument("--quick", action=argparse.BooleanOptionalAction, default=False,
                   help="h >= 1e-4 only and 10-s runs (a smoke test, minutes -> seconds)")
    p.add_argument("--jobs", type=int, default=None, help="parallel jobs (default: all cores)")
    p.add_argument("--backend", choices=BACKENDS, default="loky",
                   help="joblib backend (dask: LocalCluster unless --scheduler is given)")
    p.add_argument("--scheduler", default=None,
                   help="dask scheduler address, e.g. tcp://127.0.0.1:8786 (dask backend)")
    p.add_argument("--out", type=Path, default=ROOT,
                   help="output folder: OUT/REPRODUCTION.md and OUT/reproduction/")
    p.add_argument("--cache-dir", type=Path, default=None,
                   help="cell cache (default OUT/reproduction/cache)")
    p.add_argument("--clear-cache", action=argparse.BooleanOptionalAction, default=False,
                   help="delete the cached cells before running (everything is recomputed)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True,
                   help="show a tqdm progress bar")
    return p


def code_state() -> dict:
    """The code that produced the report: HEAD's commit and tree hash, and the uncommitted
    files under :data:`CODE_PATHS` (dirty if any)."""
    import subprocess

    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True,
                                  timeout=20, check=False).stdout
        except (OSError, subprocess.SubprocessError):
            return ""

    dirty = [line[3:].strip() for line in git("status", "--porcelain", "--",
                                              *(f":(glob){p}" for p in CODE_PATHS))
             .splitlines() if len(line) > 3 and not line[3:].strip().endswith(".pyc")]
    return {"commit": git("rev-parse", "--short", "HEAD").strip() or "unknown",
            "tree": git("rev-parse", "--short", "HEAD^{tree}").strip() or "unknown",
            "dirty": dirty}


def main(argv=None, prog: str = "python -m experiments.reproduce") -> int:
    """The CLI. A refusal (a bad configuration, a missing optional dependency) prints its
    message alone on stderr and exits with status 2, as argparse does."""
    t_start = time.perf_counter()
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    try:
        return _main(args, t_start)
    except (ComplementarityGymError, SweepError) as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2


def _main(args, t_start: float) -> int:
    out = args.out.resolve()
    repro = out / "reproduction"
    cache_dir = (args.cache_dir or repro / "cache").resolve()
    if args.clear_cache:
        n = clear_cache(cache_dir)
        print(f"--clear-cache: removed {n} cached files from {cache_dir}")
    repro.mkdir(parents=True, exist_ok=True)
    gi = repro / ".gitignore"
    if not gi.exists():
        _atomic_write_bytes(gi, b"cache/\n")
    plan = build_plan(quick=args.quick)
    jobs = args.jobs or os.cpu_count() or 1
    sweep = run_sweep(plan.cells.values(), cache_dir=cache_dir, backend=args.backend,
                      n_jobs=jobs, scheduler=args.scheduler, progress=args.progress,
                      desc="reproduce")
    tabs = tables.all_tables(sweep, plan)
    doc = {"tables": tabs,
           "attribution": tables.attribution(tabs),
           "table2_slopes": tables.table2_slopes(tabs),
           "lambda_budget": tables.lambda_budget(tabs),
           "sensitivity": tables.sensitivity(sweep, plan),
           "theorem1": tables.theorem1_table(sweep, plan),
           "verdicts": tables.verdicts(tabs, sweep, plan)}
    figs = figures.make_figures(sweep, plan, repro / "figures")
    wall = time.perf_counter() - t_start
    doc["meta"] = {"date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
                   "wall_time": wall, "cpus": os.cpu_count(), "backend": args.backend,
                   "jobs": jobs, "computed": len(sweep.computed), "cached": len(sweep.cached),
                   "cache_dir": os.path.relpath(cache_dir, out), "salt": code_salt(),
                   "quick": plan.quick, "python": platform.python_version(),
                   "sweep_wall_time": sweep.wall_time, "warmup_time": sweep.warmup_time,
                   "standard_newton": standard_newton_available(), **code_state()}
    doc["figures"] = [os.path.relpath(p, out) for p in figs]
    doc["runs"] = {name: {"cell": c.describe(), "key": sweep.keys[c], "ok": sweep[c]["ok"],
                          "error": sweep[c].get("error")} for name, c in plan.cells.items()}
    _atomic_write_bytes(repro / "tables.json",
                        json.dumps(doc, indent=1, allow_nan=False).encode())
    md = write_report(out, doc, plan, sweep)
    print(f"\n{md}\n{repro / 'tables.json'}\n" + "\n".join(str(p) for p in figs))
    print(f"\n{len(sweep.computed)} cells computed, {len(sweep.cached)} from the cache, "
          f"{len(sweep.failed)} failed; wall time {wall:.1f} s")
    print("\nVerdicts:")
    for v in doc["verdicts"]:
        paper = f" (paper: {v['paper']})" if "paper" in v else ""
        print(f"  [{v['scenario']}] {v['claim']}: {v['ours'].upper()}{paper} — {v['detail']}")
    return 0


__all__ = ["main", "build_parser", "code_state", "SCENARIOS_T"]

if __name__ == "__main__":
    sys.exit(main())
