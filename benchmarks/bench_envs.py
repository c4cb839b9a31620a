"""Environment speed: env steps/s of each id (through ``gym.make``, wrappers included), the
native vector env's aggregate rate, and the time to the first ``gym.make`` + ``reset``.

MuJoCo's ``Reacher-v5`` is measured in the same run as the speed anchor when
``gymnasium[mujoco]`` is installed (``pip install -e ".[bench]"``); otherwise it is
reported as null with a note.

    python benchmarks/bench_envs.py            # tables
    python benchmarks/bench_envs.py --json     # {"envs": [...], "reacher_v5_steps_per_s":
                                               #  ..., "vector": [...], "first_make_s": {...}}
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import gymnasium as gym
import numpy as np

import envs

FIRST_MAKE = (
    "import time; t = time.perf_counter(); import gymnasium as gym, envs; "
    "e = gym.make('Complementarity/TwoLinkFloor-v0'); e.reset(seed=0); "
    "t1 = time.perf_counter(); e.step(e.action_space.sample()); "
    "print(t1 - t, time.perf_counter() - t)"
)


def _rate(env, steps: int, repeats: int, seed: int = 0) -> tuple[float, float]:
    """Best (wall, CPU) steps per second over ``repeats`` runs of ``steps`` steps with
    random actions (resets included when an episode ends)."""
    rng = np.random.default_rng(seed)
    shape = env.action_space.shape
    actions = rng.uniform(-1, 1, (steps, *shape)).astype(np.float32)
    env.reset(seed=seed)
    for a in actions[:200]:  # warm-up: compile or load the numba cache
        *_, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    best_wall = best_cpu = 0.0
    for _ in range(repeats):
        env.reset(seed=seed)
        t, c = time.perf_counter(), time.process_time()
        for a in actions:
            *_, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        best_wall = max(best_wall, steps / wall)
        best_cpu = max(best_cpu, steps / max(cpu, 1e-9))
    return best_wall, best_cpu


def bench_ids(steps: int, repeats: int) -> list[dict]:
    out = []
    for env_id in envs.ENV_IDS:
        env = gym.make(env_id)
        wall, cpu = _rate(env, steps, repeats)
        cfg = env.unwrapped.config
        out.append({"id": env_id, "mode": cfg.mode, "substeps": cfg.n_sub,
                    "steps_per_s": round(wall, 1), "steps_per_cpu_s": round(cpu, 1)})
    return out


def bench_reacher(steps: int, repeats: int) -> tuple[float | None, float | None, str]:
    try:
        env = gym.make("Reacher-v5")
    except Exception as exc:  # mujoco missing: say so, do not fail
        return None, None, f"Reacher-v5 unavailable ({type(exc).__name__}: {exc}); install "\
                           f"the bench extra: pip install -e '.[bench]'"
    wall, cpu = _rate(env, steps, repeats)
    return round(wall, 1), round(cpu, 1), ""


def bench_vector(num_envs_list, threads_list, steps: int, repeats: int) -> list[dict]:
    out = []
    for threads in threads_list:
        for N in num_envs_list:
            vec = gym.make_vec("Complementarity/TwoLinkFloor-v0", num_envs=N, threads=threads)
            rng = np.random.default_rng(0)
            actions = rng.uniform(-1, 1, (steps, N, 2)).astype(np.float32)
            vec.reset(seed=0)
            for a in actions[:20]:
                vec.step(a)
            best = 0.0
            for _ in range(repeats):
                vec.reset(seed=0)
                t = time.perf_counter()
                for a in actions:
                    vec.step(a)
                best = max(best, N * steps / (time.perf_counter() - t))
            out.append({"num_envs": N, "threads": threads, "steps_per_s": round(best, 1)})
    return out


def first_make(cold: bool) -> dict:
    env = dict(os.environ)
    tmp = None
    if cold:
        tmp = tempfile.mkdtemp(prefix="numba-cold-")
        env["NUMBA_CACHE_DIR"] = tmp
    out = subprocess.run([sys.executable, "-c", FIRST_MAKE], capture_output=True, text=True,
                         env=env, timeout=1800, check=True)
    make_reset, first_step = (float(x) for x in out.stdout.split()[-2:])
    return {"make_reset": round(make_reset, 3), "to_first_step": round(first_step, 3)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--steps", type=int, default=4000, help="env steps per timed run")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per case (best kept)")
    ap.add_argument("--vector-steps", type=int, default=200, help="vector steps per run")
    ap.add_argument("--skip-cold", action="store_true",
                    help="skip the cold-cache start-up (it recompiles every kernel)")
    args = ap.parse_args(argv)
    ids = bench_ids(args.steps, args.repeats)
    reacher, reacher_cpu, note = bench_reacher(args.steps, args.repeats)
    vector = bench_vector((1, 8, 64), (1, 2), args.vector_steps, args.repeats)
    warm = first_make(cold=False)
    cold = None if args.skip_cold else first_make(cold=True)
    result = {
        "envs": ids,
        "reacher_v5_steps_per_s": reacher,
        "reacher_v5_steps_per_cpu_s": reacher_cpu,
        "vector": vector,
        "first_make_s": {"cold": None if cold is None else cold["make_reset"],
                         "warm": warm["make_reset"]},
        "first_step_s": {"cold": None if cold is None else cold["to_first_step"],
                         "warm": warm["to_first_step"]},
        "load_average": os.getloadavg()[0],
        "note": note,
    }
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"{'id':<38} {'substeps':>8} {'steps/s':>10} {'steps/CPU-s':>12}")
    for e in ids:
        print(f"{e['id']:<38} {e['substeps']:>8d} {e['steps_per_s']:>10.0f} "
              f"{e['steps_per_cpu_s']:>12.0f}")
    if reacher is None:
        print(f"Reacher-v5: {note}")
    else:
        print(f"{'Reacher-v5 (MuJoCo)':<38} {'':>8} {reacher:>10.0f} {reacher_cpu:>12.0f}")
    print(f"\n{'num_envs':>8} {'threads':>8} {'steps/s':>10}")
    for v in vector:
        print(f"{v['num_envs']:>8d} {v['threads']:>8d} {v['steps_per_s']:>10.0f}")
    print(f"\nfirst gym.make + reset: warm {warm['make_reset']:.2f} s"
          + ("" if cold is None else f", cold {cold['make_reset']:.2f} s")
          + f"; to the first step: warm {warm['to_first_step']:.2f} s"
          + ("" if cold is None else f", cold {cold['to_first_step']:.2f} s"))
    print(f"load average: {result['load_average']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
