"""Smooth-phase error of the two smooth schemes of :class:`sim.SimConfig` against a fine
reference (scipy ``solve_ivp``, DOP853, rtol = 1e-12, atol = 1e-12).

No wall is active (the smooth phase between impacts). For each case, scheme
(``explicit``, ``theta``) and h in 1e-3, 1e-4, 1e-5 the table gives the largest
end-effector position error over the run [m] (sampled every millisecond), the same
divided by h [m/s] (the constant of a first-order method) and the observed order
``log10(err(10 h) / err(h))``:

* ``fall`` — the two-link arm [MB08, §8.1] under gravity with zero torque (held torque
  is exact), from theta = (0.9, -1.6) rad with dtheta = (1, -2) rad/s, 0.5 s;
* ``fall3`` — the same for ``ArmConfig.three_link()`` from (0.3, -1.0, 0.8),
  dtheta = (1.5, -2, 2.5), 0.5 s;
* ``pd`` — the two-link arm under the PD law kp = 50, kd = 10 with gravity compensation
  towards the joint target of the end-effector point (0.6, -0.03) (a PD-into-floor run, the
  floor removed), 0.3 s. The scheme holds the torque over each step (sampled control); the
  reference integrates the continuous law, so this error contains the zero-order hold's
  own O(h) error, common to both schemes.

The θ-method is linearised once per step (one Newton iteration); with ``M(theta_k)`` it
is first order, like the explicit scheme, with a smaller constant.

Run from the repository root::

    python benchmarks/bench_smooth_error.py           # table
    python benchmarks/bench_smooth_error.py --json    # one JSON object
"""

from __future__ import annotations

import argparse
import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np
from scipy.integrate import solve_ivp

from sim import ArmConfig, Model, PDLaw, SimConfig, Simulator

H_ALL = (1e-3, 1e-4, 1e-5)
SCHEMES = ("explicit", "theta")
SAMPLE = 1e-3          # sampling period of the error [s]


def _pd_target(model: Model) -> np.ndarray:
    from scipy.optimize import least_squares

    return least_squares(lambda th: model.fk(th) - np.array([0.6, -0.03]),
                         np.array([0.9, -1.8]), xtol=1e-14, ftol=1e-14).x


def make_case(name: str):
    """``(ArmConfig, theta0, dtheta0, duration, PDLaw)`` of a case."""
    if name == "fall":
        cfg = ArmConfig.two_link()
        return cfg, np.array([0.9, -1.6]), np.array([1.0, -2.0]), 0.5, None
    if name == "fall3":
        cfg = ArmConfig.three_link()
        return cfg, np.array([0.3, -1.0, 0.8]), np.array([1.5, -2.0, 2.5]), 0.5, None
    if name == "pd":
        cfg = ArmConfig.two_link()
        ref = _pd_target(Model(cfg))
        return cfg, np.array([0.9, -1.6]), np.zeros(2), 0.3, PDLaw(
            kp=50.0, kd=10.0, theta_ref=tuple(ref), gravity_compensation=True)
    raise ValueError(f"unknown case {name!r}; choose one of {CASES}.")


CASES = ("fall", "fall3", "pd")


def reference(name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(t, end-effector positions (K, 2))`` of the case by solve_ivp (rtol 1e-12)."""
    cfg, th0, dth0, T, law = make_case(name)
    model = Model(cfg)
    n = cfg.n
    if law is not None:
        kp, kd, ref, _ = law.arrays(n)

    def rhs(_t, x):
        th, v = x[:n], x[n:]
        u = np.zeros(n)
        if law is not None:
            u = kp * (ref - th) - kd * v + model.G(th)
        f = u - model.C(th, v) @ v - model.G(th)
        return np.concatenate([v, np.linalg.solve(model.M(th), f)])

    t = np.arange(0.0, T + 0.5 * SAMPLE, SAMPLE)
    sol = solve_ivp(rhs, (0.0, T), np.concatenate([th0, dth0]), method="DOP853",
                    t_eval=t, rtol=1e-12, atol=1e-12)
    assert sol.success, sol.message
    return t, np.array([model.fk(x[:n]) for x in sol.y.T])


def scheme_path(name: str, h: float, scheme: str) -> np.ndarray:
    """End-effector positions of the scheme at the reference's sample times."""
    cfg, th0, dth0, T, law = make_case(name)
    model = Model(cfg)
    s = Simulator(cfg, [], SimConfig(h=h, smooth_scheme=scheme))
    s.reset(th0, dth0)
    every = round(SAMPLE / h)
    if law is None:
        law = PDLaw(kp=0.0, kd=0.0, theta_ref=(0.0,) * cfg.n, gravity_compensation=False)
    tr = s.run(law, round(T / h), record_every=every)
    return np.array([model.fk(th) for th in tr.theta])


def measure(cases=CASES, hs=H_ALL) -> list[dict]:
    rows = []
    for name in cases:
        _, p_ref = reference(name)
        for scheme in SCHEMES:
            prev, prev_h = None, None
            for h in hs:
                p = scheme_path(name, h, scheme)
                err = float(np.linalg.norm(p - p_ref, axis=1).max())
                order = None if prev is None else float(np.log10(prev / err)
                                                        / np.log10(prev_h / h))
                rows.append({"case": name, "scheme": scheme, "h": h, "max_error_m": err,
                             "error_over_h": err / h, "order": order})
                prev, prev_h = err, h
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    args = ap.parse_args(argv)
    rows = measure(args.cases)
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"{'case':6} {'scheme':8} {'h':>7} {'max |p - p_ref| [m]':>20} {'/ h [m/s]':>10} "
          f"{'order':>6}")
    for r in rows:
        order = "-" if r["order"] is None else f"{r['order']:.2f}"
        print(f"{r['case']:6} {r['scheme']:8} {r['h']:7.0e} {r['max_error_m']:20.3e} "
              f"{r['error_over_h']:10.4f} {order:>6}")
    by = {(r["case"], r["scheme"], r["h"]): r["max_error_m"] for r in rows}
    print()
    for name in args.cases:
        ratios = ", ".join(f"h={h:g}: {by[(name, 'explicit', h)] / by[(name, 'theta', h)]:.1f}x"
                           for h in H_ALL)
        print(f"{name}: explicit / theta error: {ratios}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
