"""Benchmark of the simulator: compiled PD loop, Python-level step, batch, start-up.

* ``cases`` — steps/s of :meth:`sim.Simulator.run` (PD law and Moreau–Jean step in one
  compiled loop) at h = 1e-4, >= 2e6 steps per case after a warm-up:

  - ``two_link_floor``: two-link arm [MB08, §8.1] over a floor (e = 0.7); the PD target
    alternates between 3 cm below the floor (2 s: impacts, an accumulation, then a
    persistent contact) and 5 cm above it (0.5 s: take-off and free motion);
  - ``two_link_floor_wall``: the same with the wall x <= 0.7, target pressed into the
    corner (0.72, -0.02) / lifted to (0.6, 0.08);
  - ``three_link_corner``: ``ArmConfig.three_link()``, floor and x <= 0.7, same targets;
  - the same three cases with Coulomb friction ``mu = 0.5`` on every wall (``+mu``; issue
    17, two walls in the last two), run in the same process, with their speed relative to
    the frictionless case (target >= 0.7x).

  The fraction of steps with an active contact and the impacts per cycle are measured on a
  separate recorded run and printed with each case.
* ``python_step_us`` — µs per :meth:`sim.Simulator.step` call from Python (float64 torque
  array of the right shape: the fast path), two-link + floor.
* ``batch`` — :meth:`sim.BatchSimulator.run` throughput (system-steps/s) on 1 and 2 threads.
* ``startup`` — wall time from launching a fresh ``python -c`` process to its first completed
  step (reset, step): twice with the repository's numba cache (the second run is warm),
  then with ``NUMBA_CACHE_DIR`` set to a fresh temporary directory (cold: everything is
  compiled); ``cold_compile_s`` is cold minus warm. A failing child is reported with its
  error instead of a time.

Run from the repository root::

    python benchmarks/bench_sim.py            # table
    python benchmarks/bench_sim.py --json     # one JSON object
    python benchmarks/bench_sim.py --quick    # fewer steps, no start-up runs (smoke test)
    python benchmarks/bench_sim.py --cases-only --mu 0.3   # another friction coefficient
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np
from scipy.optimize import least_squares

from sim import (
    ArmConfig,
    BatchSimulator,
    Model,
    PDLaw,
    SimConfig,
    Simulator,
    Wall,
)

H = 1e-4
KP, KD = 50.0, 10.0
PRESS_STEPS = 20_000        # 2 s with the target inside the walls
SMOOTH_SCHEME = "explicit"  # SimConfig.smooth_scheme of the cases (--smooth-scheme)
LIFT_STEPS = 5_000          # 0.5 s with the target in free space
FRICTION_MU = 0.5           # Wall.mu of the frictional cases (--mu)


def inverse_kinematics(model: Model, p, guess) -> np.ndarray:
    """Joint angles with end effector at ``p`` (least squares from ``guess``; a small
    pull towards ``guess`` picks one posture of a redundant arm)."""
    guess = np.asarray(guess, float)

    def residual(th):
        return np.concatenate([model.fk(th) - p, 1e-3 * (th - guess)])

    return least_squares(residual, guess, xtol=1e-14, ftol=1e-14).x


def make_case(name: str, mu: float = 0.0):
    """``(simulator factory, initial theta, press target, lift target)`` of a case; ``mu``
    is the friction coefficient of every wall."""
    if name == "two_link_floor":
        cfg, walls = ArmConfig.two_link(), [Wall.floor(e=0.7, mu=mu)]
        press, lift, guess = (0.6, -0.03), (0.6, 0.05), (0.9, -1.8)
    elif name == "two_link_floor_wall":
        cfg = ArmConfig.two_link()
        walls = [Wall.floor(e=0.7, mu=mu), Wall.x_max(0.7, e=0.7, mu=mu)]
        press, lift, guess = (0.72, -0.02), (0.6, 0.08), (0.9, -1.8)
    elif name == "three_link_corner":
        cfg = ArmConfig.three_link()
        walls = [Wall.floor(e=0.7, mu=mu), Wall.x_max(0.7, e=0.7, mu=mu)]
        press, lift, guess = (0.72, -0.02), (0.6, 0.08), (0.9, -1.0, -0.6)
    else:
        raise ValueError(f"unknown case {name!r}")
    model = Model(cfg)
    th_press = inverse_kinematics(model, np.array(press), guess)
    th_lift = inverse_kinematics(model, np.array(lift), guess)

    def factory():
        return Simulator(model, walls, SimConfig(h=H, smooth_scheme=SMOOTH_SCHEME))

    return factory, th_lift, th_press, th_lift


CASES = ("two_link_floor", "two_link_floor_wall", "three_link_corner")


def run_cycles(s: Simulator, press, lift, n_steps: int) -> int:
    """Alternate the PD target between ``press`` and ``lift``; returns steps done."""
    laws = (PDLaw(kp=KP, kd=KD, theta_ref=tuple(press)),
            PDLaw(kp=KP, kd=KD, theta_ref=tuple(lift)))
    lengths = (PRESS_STEPS, LIFT_STEPS)
    done, k = 0, 0
    while done < n_steps:
        n = min(lengths[k % 2], n_steps - done)
        s.run(laws[k % 2], n)
        done += n
        k += 1
    return done


def contact_stats(factory, theta0, press, lift):
    """Fraction of steps with an active wall and impacts per press/lift cycle (3 cycles)."""
    s = factory()
    s.reset(theta0)
    active = 0
    impacts = 0
    n = 0
    for _ in range(3):
        for ref, steps in ((press, PRESS_STEPS), (lift, LIFT_STEPS)):
            tr = s.run(PDLaw(kp=KP, kd=KD, theta_ref=tuple(ref)), steps, record_every=1)
            active += int(np.count_nonzero((tr.P[1:] > 0).any(axis=1)))
            impacts += int(tr.impact[1:].sum())
            n += steps
    return active / n, impacts / 3


def bench_case(name: str, n_steps: int, repeats: int = 3, mu: float = 0.0) -> dict:
    factory, theta0, press, lift = make_case(name, mu)
    warm = factory()
    warm.reset(theta0)
    run_cycles(warm, press, lift, 2 * (PRESS_STEPS + LIFT_STEPS))      # compile / warm up
    best = np.inf
    for _ in range(repeats):
        s = factory()
        s.reset(theta0)
        t0 = time.perf_counter()
        done = run_cycles(s, press, lift, n_steps)
        best = min(best, time.perf_counter() - t0)
    frac, imp = contact_stats(factory, theta0, press, lift)
    return {"case": name + ("+mu" if mu > 0 else ""), "mu": mu, "h": H, "steps": int(done),
            "seconds": best,
            "steps_per_s": done / best, "contact_fraction": frac, "impacts_per_cycle": imp}


def bench_python_step(n_calls: int) -> float:
    """µs per ``Simulator.step(u)`` call (best of 3)."""
    factory, theta0, _, _ = make_case("two_link_floor")
    s = factory()
    s.reset(theta0)
    u = np.zeros(2)
    for _ in range(1000):
        s.step(u)
    best = np.inf
    for _ in range(3):
        s.reset(theta0)
        step = s.step
        t0 = time.perf_counter()
        for _ in range(n_calls):
            step(u)
        best = min(best, time.perf_counter() - t0)
    return best / n_calls * 1e6


def bench_batch(n_systems: int, n_steps: int) -> dict:
    """System-steps/s of ``BatchSimulator.run`` (two-link + floor, pressed targets spread
    along the floor) on 1 and 2 threads."""
    factory, theta0, press, _ = make_case("two_link_floor")
    model = factory().model
    rng = np.random.default_rng(0)
    refs = np.array([inverse_kinematics(model, np.array([x, -0.03]), press)
                     for x in rng.uniform(0.45, 0.75, n_systems)])
    law = PDLaw(kp=KP, kd=KD, theta_ref=tuple(press))
    out = {"case": "two_link_floor", "systems": n_systems, "steps": n_steps}
    for threads in (1, 2):
        b = BatchSimulator(model, factory().walls, SimConfig(h=H), n_systems=n_systems,
                           threads=threads)
        b.reset(theta0)
        b.run(law, 1000, theta_ref=refs)                              # compile / warm up
        best = np.inf
        for _ in range(3):
            b.reset(theta0)
            t0 = time.perf_counter()
            b.run(law, n_steps, theta_ref=refs)
            best = min(best, time.perf_counter() - t0)
        out[f"threads_{threads}_seconds"] = best
        out[f"threads_{threads}_system_steps_per_s"] = n_systems * n_steps / best
    out["speedup"] = out["threads_2_system_steps_per_s"] / out["threads_1_system_steps_per_s"]
    return out


_STARTUP_CHILD = """
import sys, time, json
t_spawn = float(sys.argv[1])
import numpy as np
from sim import ArmConfig, SimConfig, Simulator, Wall
t_import = time.time()
s = Simulator(ArmConfig.two_link(), [Wall.floor(e=0.7)], SimConfig(h=1e-4))
s.reset([0.9, -1.6])
s.step(np.zeros(2))
t_step = time.time()
print(json.dumps({"import_s": t_import - t_spawn, "first_step_s": t_step - t_spawn}))
"""


def _startup_child(env) -> dict:
    """One fresh ``python -c`` process: import, build, reset, one step. Returns its timings
    (seconds since the launch), or ``{"error": ...}`` if it failed."""
    t0 = time.time()
    res = subprocess.run([sys.executable, "-c", _STARTUP_CHILD, repr(t0)], cwd=ROOT,
                         env=env, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        last = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
        err = next((ln for ln in last if "Error" in ln), last[-1] if last else "?")
        return {"error": err.strip()[:200], "seconds_to_failure": time.time() - t0}
    return json.loads(res.stdout.strip().splitlines()[-1])


def bench_startup() -> dict:
    """Fresh-process time to the first completed step.

    ``first`` / ``second``: twice with the repository's numba cache (the second is warm).
    ``cold``: with ``NUMBA_CACHE_DIR`` set to a fresh temporary directory (everything is
    compiled). ``cold_compile_s`` = cold - second (``None`` if a run failed).
    """
    out = {"first": _startup_child(dict(os.environ)),
           "second": _startup_child(dict(os.environ))}
    with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
        out["cold"] = _startup_child(dict(os.environ, NUMBA_CACHE_DIR=cache))
    cold, warm = out["cold"].get("first_step_s"), out["second"].get("first_step_s")
    out["cold_compile_s"] = None if cold is None or warm is None else cold - warm
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--steps", type=int, default=2_000_000,
                    help="steps per compiled case (default 2e6)")
    ap.add_argument("--quick", action="store_true",
                    help="1e5 steps per case, small batch, no start-up subprocesses")
    ap.add_argument("--smooth-scheme", choices=["explicit", "theta"], default="explicit",
                    help="SimConfig.smooth_scheme of the compiled cases (default explicit)")
    ap.add_argument("--cases-only", action="store_true",
                    help="only the compiled cases (no Python step, batch, start-up)")
    ap.add_argument("--mu", type=float, default=FRICTION_MU,
                    help=f"friction coefficient of the +mu cases (default {FRICTION_MU}; "
                         f"0 skips them)")
    args = ap.parse_args(argv)
    global SMOOTH_SCHEME
    SMOOTH_SCHEME = args.smooth_scheme
    steps = 100_000 if args.quick else args.steps
    cases = []
    for name in CASES:               # each frictional case right after its frictionless one
        cases.append(bench_case(name, steps))
        if args.mu > 0:
            cases.append(bench_case(name, steps, mu=args.mu))
            cases[-1]["vs_frictionless"] = cases[-1]["steps_per_s"] / cases[-2]["steps_per_s"]
    result = {
        "load_avg_1min_before": os.getloadavg()[0],
        "smooth_scheme": SMOOTH_SCHEME,
        "cases": cases,
    }
    if not args.cases_only:
        result.update({
            "python_step_us": bench_python_step(20_000 if args.quick else 300_000),
            "batch": bench_batch(8 if args.quick else 64, 2_000 if args.quick else 50_000),
            "startup": {} if args.quick else bench_startup(),
        })
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"Simulator.run (PD law + Moreau-Jean, compiled), h = {H:g}, smooth_scheme = "
          f"{SMOOTH_SCHEME}  "
          f"[1-min load average before the run: {result['load_avg_1min_before']:.2f} on "
          f"{os.cpu_count()} cores; other processes skew the figures, the batch speed-up most]")
    print(f"{'case':<25}{'steps':>10}{'seconds':>10}{'steps/s':>14}{'contact':>9}"
          f"{'impacts/cycle':>15}{'vs mu=0':>9}")
    for c in result["cases"]:
        ratio = f"{c['vs_frictionless']:>8.2f}x" if "vs_frictionless" in c else ""
        print(f"{c['case']:<25}{c['steps']:>10d}{c['seconds']:>10.3f}{c['steps_per_s']:>14,.0f}"
              f"{c['contact_fraction']:>9.1%}{c['impacts_per_cycle']:>15.1f}{ratio}")
    if args.cases_only:
        return 0
    print(f"\nSimulator.step(u) from Python: {result['python_step_us']:.2f} µs per call")
    b = result["batch"]
    print(f"\nBatchSimulator.run, {b['systems']} systems x {b['steps']} steps ({b['case']}):")
    for t in (1, 2):
        print(f"  {t} thread{'s' if t > 1 else ' '}: {b[f'threads_{t}_system_steps_per_s']:>14,.0f}"
              f" system-steps/s  ({b[f'threads_{t}_seconds']:.3f} s)")
    print(f"  speed-up: {b['speedup']:.2f}x")
    if result["startup"]:
        print("\nStart-up, fresh `python -c` process to the first completed step:")
        names = {"first": "repo cache, 1st run", "second": "repo cache, 2nd run (warm)",
                 "cold": "empty NUMBA_CACHE_DIR"}
        for key, label in names.items():
            r = result["startup"][key]
            if "error" in r:
                print(f"  {label:<28} FAILED after {r['seconds_to_failure']:.2f} s: {r['error']}")
            else:
                print(f"  {label:<28} {r['first_step_s']:7.2f} s  (import {r['import_s']:.2f} s)")
        v = result["startup"]["cold_compile_s"]
        print(f"  {'cold compile (cold - warm)':<28} " + ("n/a" if v is None else f"{v:7.2f} s"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
