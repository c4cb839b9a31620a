"""Compile budget: cold and warm seconds to the first result of each entry point.

Every entry point runs in a fresh subprocess. *Cold*: ``NUMBA_CACHE_DIR`` is a new, empty
directory, so the process compiles every kernel it needs (what a new user, a CI run or a
fresh Dask worker pays); its CPU seconds are given too, which depend less on what else
runs on the machine, and the CPU seconds of its background compiles (child processes that
compile into the same cache while it compiles the closed loop, docs/compile.md) are
given apart. *Warm*: the same command again with that directory, now filled
(every later start). Python's bytecode cache is new with numba's (``PYTHONPYCACHEPREFIX``):
compiled by the cold run, read by the warm one. The time runs from before the first import
to the first result.
In the same run, with a warm cache, the script also measures the closed loop's steps/s
(``run_scenario("floor")``) and the single env's steps/s (``TwoLinkFloor-v0``).

    python benchmarks/bench_compile.py                 # table
    python benchmarks/bench_compile.py --json          # one JSON object
    python benchmarks/bench_compile.py --only env_first_step,run_scenario_floor
    python benchmarks/bench_compile.py --repo /tmp/old # another checkout, same machine
    python benchmarks/bench_compile.py --only env_first_step --compare /tmp/old

``--repo`` runs the subprocesses against another checkout of the project (for example an
older commit in a scratch ``git worktree``); ``--compare`` measures the warm steps/s of a
second checkout interleaved with the first, so that both see the same load.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_T0 = "import time as _time; _t0 = _time.perf_counter(); _c0 = _time.process_time()\n"
_DONE = "import json as _json, resource as _res; _ch = _res.getrusage(_res.RUSAGE_CHILDREN); " \
        "print('RESULT', _json.dumps({'seconds': _time.perf_counter() - _t0, " \
        "'cpu_seconds': _time.process_time() - _c0, " \
        "'child_cpu_seconds': _ch.ru_utime + _ch.ru_stime}))\n"

#: entry point -> code that produces its first result (timed from its first line)
ENTRY_POINTS = {
    "simulator_run": """
        from sim import ArmConfig, PDLaw, SimConfig, Simulator, Wall
        sim = Simulator(ArmConfig.two_link(), [Wall.floor(e=0.7)], SimConfig(h=1e-4))
        sim.reset(theta=[0.9, -1.6])
        sim.run(PDLaw(kp=50, kd=10, theta_ref=(0.3, -1.0)), n_steps=1000)
    """,
    "simulator_step": """
        from sim import ArmConfig, SimConfig, Simulator, Wall
        sim = Simulator(ArmConfig.two_link(), [Wall.floor(e=0.7)], SimConfig(h=1e-4))
        sim.reset(theta=[0.9, -1.6])
        sim.step([0.0, 0.0])
    """,
    "batch_simulator": """
        from sim import ArmConfig, BatchSimulator, SimConfig, Wall
        sim = BatchSimulator(ArmConfig.two_link(), [Wall.floor(e=0.7)], SimConfig(h=1e-4),
                             n_systems=4)
        sim.reset(theta=[0.9, -1.6])
        sim.step([[0.0, 0.0]] * 4, n_substeps=10)
    """,
    "run_scenario_floor": """
        from controllers.scenarios import run_scenario
        run_scenario("floor", cycles=1)
    """,
    "env_make_reset": """
        import gymnasium as gym
        import envs
        env = gym.make("Complementarity/TwoLinkFloor-v0")
        env.reset(seed=0)
    """,
    "env_first_step": """
        import gymnasium as gym
        import envs
        env = gym.make("Complementarity/TwoLinkFloor-v0")
        env.reset(seed=0)
        env.step(env.action_space.sample())
    """,
    "vector_env_first_step": """
        import gymnasium as gym
        import envs
        env = gym.make_vec("Complementarity/TwoLinkFloor-v0", num_envs=4,
                           vectorization_mode="vector_entry_point", threads=1)
        env.reset(seed=0)
        env.step(env.action_space.sample())
    """,
}

#: warm steady-state rates, measured after the entry points (cache filled): short windows
#: (one 5-s cycle of the closed loop, ``{steps}`` env steps) repeated for ``{seconds}`` s
#: each; the best window and the median are kept. This machine's speed comes in bursts (a
#: third from one second to the next), which slow a window and never speed it up, so the
#: best of many short windows is the figure that repeats.
RATES = """
    import json, statistics, time
    import numpy as np
    from controllers.scenarios import run_scenario
    run_scenario("floor", cycles=1, log_every=0)
    loop = []
    t_end = time.perf_counter() + {seconds}
    while time.perf_counter() < t_end or len(loop) < 3:
        res = run_scenario("floor", cycles=1, log_every=0)
        loop.append(res.steps / res.wall_time)
    import gymnasium as gym
    import envs
    env = gym.make("Complementarity/TwoLinkFloor-v0")
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, ({steps}, *env.action_space.shape)).astype(np.float32)
    env.reset(seed=0)
    for a in acts[:200]:
        *_, te, tr, _ = env.step(a)
        if te or tr:
            env.reset()
    windows = []
    t_end = time.perf_counter() + {seconds}
    while time.perf_counter() < t_end or len(windows) < 3:
        env.reset(seed=0)
        t = time.perf_counter()
        for a in acts:
            *_, te, tr, _ = env.step(a)
            if te or tr:
                env.reset()
        windows.append(len(acts) / (time.perf_counter() - t))
    print("RESULT", json.dumps({{"closed_loop_steps_per_s": max(loop),
                                 "closed_loop_median": statistics.median(loop),
                                 "env_steps_per_s": max(windows),
                                 "env_median": statistics.median(windows),
                                 "windows": [len(loop), len(windows)]}}))
"""


def _run(code: str, cache_dir: str, repo: str, timeout: float) -> dict:
    # Python's bytecode goes to a directory beside numba's cache, new with it: the cold run
    # compiles the sources as a new user's first start does, the warm run reads the .pyc
    # files as every later start does (and the checkout is left as it was)
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, PYTHONPATH=repo,
               PYTHONPYCACHEPREFIX=cache_dir.rstrip(os.sep) + "-pyc")
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], cwd=repo, env=env,
                          capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"the subprocess failed (exit {proc.returncode}):\n"
                           f"{proc.stderr[-3000:]}")
    out = json.loads(lines[-1][len("RESULT "):])
    out["process_s"] = wall
    return out


def bench_entry(name: str, repo: str, timeout: float) -> dict:
    code = _T0 + textwrap.dedent(ENTRY_POINTS[name]) + _DONE
    with tempfile.TemporaryDirectory(prefix="numba-cold-") as cache:
        try:
            cold = _run(code, cache, repo, timeout)
            warm = _run(code, cache, repo, timeout)
            size = sum(os.path.getsize(os.path.join(d, f))
                       for d, _, fs in os.walk(cache) for f in fs)
        finally:
            shutil.rmtree(cache.rstrip(os.sep) + "-pyc", ignore_errors=True)
    return {"entry": name, "cold_s": round(cold["seconds"], 2),
            "cold_cpu_s": round(cold["cpu_seconds"], 2),
            "cold_child_cpu_s": round(cold.get("child_cpu_seconds", 0.0), 2),
            "warm_s": round(warm["seconds"], 3),
            "cache_mb": round(size / 2**20, 2)}


def bench_rates(repos: list[str], steps: int, seconds: float, rounds: int,
                timeout: float) -> list[dict]:
    """Warm steps/s of each checkout in ``repos`` (the best window of :data:`RATES`, and
    the median of every round's windows); with several, the measurements are interleaved
    (``rounds`` rounds, best kept) so that they share the machine's load."""
    code = textwrap.dedent(RATES.format(steps=steps, seconds=seconds))
    best = [{"repo": r, "closed_loop_steps_per_s": 0.0, "env_steps_per_s": 0.0,
             "closed_loop_medians": [], "env_medians": []} for r in repos]
    with tempfile.TemporaryDirectory(prefix="numba-rates-") as tmp:
        caches = [os.path.join(tmp, str(i)) for i in range(len(repos))]  # pyc: tmp/i-pyc
        for repo, cache in zip(repos, caches):  # fill each cache once
            _run(_T0 + textwrap.dedent(ENTRY_POINTS["env_first_step"]) + _DONE, cache, repo,
                 timeout)
        for _ in range(rounds):
            for row, repo, cache in zip(best, repos, caches):
                out = _run(code, cache, repo, timeout)
                for key in ("closed_loop_steps_per_s", "env_steps_per_s"):
                    row[key] = round(max(row[key], out[key]), 1)
                row["closed_loop_medians"].append(round(out["closed_loop_median"], 1))
                row["env_medians"].append(round(out["env_median"], 1))
    return best


def _load() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--only", default="", help="comma-separated entry points (default: all; "
                    f"choose from {', '.join(ENTRY_POINTS)}; 'none': the rates only)")
    ap.add_argument("--repo", default=ROOT, help="checkout of the project to measure")
    ap.add_argument("--compare", default="", help="another checkout (e.g. the previous "
                    "commit in a scratch git worktree) whose warm steps/s are measured "
                    "interleaved with --repo's")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds of the rates")
    ap.add_argument("--no-rates", action="store_true", help="skip the warm steps/s")
    ap.add_argument("--steps", type=int, default=500, help="env steps per timed window")
    ap.add_argument("--seconds", type=float, default=4.0,
                    help="seconds of timed windows per rate and round")
    ap.add_argument("--timeout", type=float, default=1800.0, help="per subprocess [s]")
    args = ap.parse_args(argv)
    names = [s.strip() for s in args.only.split(",") if s.strip()] or list(ENTRY_POINTS)
    if names == ["none"]:
        names = []
    unknown = [s for s in names if s not in ENTRY_POINTS]
    if unknown:
        ap.error(f"unknown entry point(s) {unknown}; expected some of {list(ENTRY_POINTS)}")
    repo = os.path.abspath(args.repo)
    report = {"repo": repo, "load_before": _load(), "entries": []}
    for name in names:
        row = bench_entry(name, repo, args.timeout)
        report["entries"].append(row)
        if not args.json:
            print(f"{name:<24} cold {row['cold_s']:>8.2f} s ({row['cold_cpu_s']:>7.2f} s CPU, "
                  f"{row['cold_child_cpu_s']:>6.2f} s in background compiles)"
                  f"   warm {row['warm_s']:>7.3f} s   cache {row['cache_mb']:>6.2f} MB",
                  flush=True)
    if not args.no_rates:
        repos = [repo] + ([os.path.abspath(args.compare)] if args.compare else [])
        report["rates"] = bench_rates(repos, args.steps, args.seconds, args.rounds,
                                      args.timeout)
        if not args.json:
            for r in report["rates"]:
                print(f"{r['repo']}: closed loop floor "
                      f"{r['closed_loop_steps_per_s'] / 1e6:.3f} M steps/s (medians "
                      f"{', '.join(f'{v / 1e6:.2f}' for v in r['closed_loop_medians'])}); "
                      f"env TwoLinkFloor-v0 {r['env_steps_per_s']:.0f} steps/s (medians "
                      f"{', '.join(f'{v:.0f}' for v in r['env_medians'])})")
    report["load_after"] = _load()
    if args.json:
        print(json.dumps(report))
    else:
        print(f"load average: {report['load_before']} before, {report['load_after']} after")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
