"""Measurements behind the impact-law defaults of :class:`sim.SimConfig` (docs/impact_law.md).

* ``ball`` — the bouncing ball (point mass, floor e = 0.7, dropped from rest at y0 = 1 m,
  g = 9.81 m/s^2, and a "hard push" g = 50 m/s^2) at h = 1e-3, 1e-4, 1e-5, for each impact
  law: the number of impacts, the last impact against the closed-form accumulation time
  ``t_inf = t1 + 2 e v1 / (g (1 - e))``, whether impacts go on to the end of the run (the
  hovering limit cycle: ``late`` = impacts in the last second, ``apex`` = highest gap then),
  and the final contact force against ``m g``.
* ``scenario`` — :func:`controllers.scenarios.run_scenario` for ``floor``, ``corner``,
  ``corner3`` at the given h and cycles, per impact law: per cycle, the impacts and
  lambda[I_k] of its first transition, the impacts counted during the constrained phases
  (chatter), the fraction of constrained-phase samples in which a wall that should carry a
  force (lambda_d > 0) carries none, and the relative force error.

The impact laws compared (:data:`LAWS`): ``ours`` (SimConfig(): no restitution
threshold since issue 9), ``threshold2`` (ours with restitution_threshold = 2, the former
default), ``no_threshold`` (= ours), ``standard`` (SimConfig.standard_newton()), and
ablations: ``ours-X`` is ours with option X off, ``standard+X`` the standard law with X on.

Run from the repository root::

    python benchmarks/bench_impact_law.py ball
    python benchmarks/bench_impact_law.py scenario --h 1e-3 1e-4 --cycles 2
    python benchmarks/bench_impact_law.py ball --json
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import sys
import time
import warnings

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import numpy as np

from sim import PDLaw, PointMassConfig, SimConfig, Simulator, Wall

LAWS = {
    "ours": SimConfig(),
    "threshold2": SimConfig(restitution_threshold=2.0),   # the default before issue 9
    "no_threshold": SimConfig(restitution_threshold=0.0),
    "standard": SimConfig.standard_newton(),
    "standard+plastic": SimConfig.standard_newton(persistent_plastic=True),
    # ours with one option off
    "ours-hold": SimConfig(contact_hold_acc=0.0),
    "ours-drift": SimConfig(contact_gap_rate=0.0),
    "ours-plastic": SimConfig(persistent_plastic=False),
    # the standard law with one of ours on
    "standard+hold": SimConfig.standard_newton(contact_hold_acc=1.0),
    "standard+plastic+hold": SimConfig.standard_newton(persistent_plastic=True,
                                                       contact_hold_acc=1.0),
}
E = 0.7
Y0 = 1.0


def ball(h: float, law: SimConfig, g: float = 9.81, rest: float = 2.0) -> dict:
    """One bouncing-ball run, ``rest`` seconds past t_inf (see the module docstring);
    ``late``: the last second of the run (>= t_inf + 1 s), where the ball should rest."""
    t1 = np.sqrt(2 * Y0 / g)
    v1 = g * t1
    t_inf = t1 + 2 * E * v1 / (g * (1 - E))
    t_end = t_inf + rest
    s = Simulator(PointMassConfig(g=g), [Wall.floor(e=E)], dataclasses.replace(law, h=h))
    s.reset([0.0, Y0])
    zero = PDLaw(kp=0.0, kd=0.0, theta_ref=(0.0, 0.0), gravity_compensation=False)
    tr = s.run(zero, round(t_end / h), record_every=1)
    hits = tr.t[np.flatnonzero(tr.impact[:, 0])]
    late = tr.t > t_end - 1.0
    return {
        "h": h, "g": g, "impacts": int(hits.size),
        "t_last": float(hits[-1]) if hits.size else None, "t_inf": float(t_inf),
        "t_inf_err": float(hits[-1] - t_inf) if hits.size else None,
        "late_impacts": int(tr.impact[late, 0].sum()),
        "late_apex": float(tr.theta[late, 1].max()),
        "force_over_mg": float(s.report.P[0] / h / g),
    }


def _constrained_stats(result) -> dict:
    from controllers.phases import Phase

    tr = result.trace
    con = tr.phase == Phase.CONSTRAINED
    m = tr.lam.shape[1]
    chatter = int(tr.impact[con].sum())
    should = con[:, None] & (tr.lam_d > 0)
    lost = int((should & (tr.lam <= 0)).sum())
    rel = []
    for w in range(m):
        sel = should[:, w] & (tr.lam[:, w] > 0)
        if sel.any():
            rel.append(float(np.abs(tr.lam[sel, w] - tr.lam_d[sel, w]).mean()
                             / tr.lam_d[sel, w].mean()))
    return {"constrained_impacts": chatter,
            "constrained_lost_frac": lost / max(int(should.sum()), 1),
            "force_mean_rel_err": max(rel) if rel else None}


def scenario(name: str, h: float, cycles: int, law: SimConfig, e: float | None = None) -> dict:
    """One closed-loop run (see the module docstring); ``e`` replaces every wall's
    restitution (plant and controller) if given."""
    from controllers.scenarios import get_scenario, run_scenario

    sc = get_scenario(name)
    sc = dataclasses.replace(sc, sim=dataclasses.replace(law, h=h))
    if e is not None:
        sc = dataclasses.replace(sc, walls=tuple(dataclasses.replace(w, e=e)
                                                 for w in sc.walls))
    t = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = run_scenario(sc, cycles=cycles)
    wall = time.perf_counter() - t
    rows = []
    for c in res.cycle_table():
        rows.append({"cycle": c["cycle"], "n_impacts": c["n_impacts"],
                     "lambda_I": c["lambda_I"], "t_f_minus_t0": (
                         c["t_f"] - c["t0"] if c["t_f"] is not None and c["t0"] is not None
                         else None),
                     "impacts_all_transitions": sum(tr["n_impacts"]
                                                    for tr in c["transitions"]),
                     "max_penetration": c["max_penetration"]})
    return {"scenario": name, "h": h, "cycles": rows, **_constrained_stats(res),
            "unfinished_warning": any("unfinished" in str(w.message) for w in caught),
            "wall_s": wall}


def _fmt(x, f=".4g"):
    return "-" if x is None else format(x, f)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=["ball", "scenario"])
    ap.add_argument("--h", type=float, nargs="+", default=[1e-3, 1e-4, 1e-5])
    ap.add_argument("--cycles", type=int, default=2)
    ap.add_argument("--scenarios", nargs="+", default=["floor", "corner", "corner3"])
    ap.add_argument("--laws", nargs="+", default=list(LAWS), choices=list(LAWS))
    ap.add_argument("--e", type=float, nargs="+", default=[None],
                    help="restitution of every wall (scenario; default: the scenario's)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    out = []
    if args.what == "ball":
        for g in (9.81, 50.0):
            for h in args.h:
                for name in args.laws:
                    out.append({"law": name, **ball(h, LAWS[name], g=g)})
        if not args.json:
            print(f"{'g':>5} {'h':>7} {'law':>17} {'impacts':>7} {'t_last':>8} "
                  f"{'t_inf err':>10} {'err/h':>7} {'late imp':>8} {'late apex':>10} "
                  f"{'P/(h m g)':>9}")
            for r in out:
                err_h = None if r["t_inf_err"] is None else r["t_inf_err"] / r["h"]
                print(f"{r['g']:5g} {r['h']:7.0e} {r['law']:>17} {r['impacts']:7d} "
                      f"{_fmt(r['t_last'], '.5f'):>8} {_fmt(r['t_inf_err'], '.3e'):>10} "
                      f"{_fmt(err_h, '.1f'):>7} {r['late_impacts']:8d} "
                      f"{r['late_apex']:10.2e} {r['force_over_mg']:9.4f}")
    else:
        for name in args.scenarios:
            for h, e, law in itertools.product(args.h, args.e, args.laws):
                r = {"law": law, "e": e, **scenario(name, h, args.cycles, LAWS[law], e)}
                out.append(r)
                if not args.json:
                    cyc = "; ".join(
                        f"c{c['cycle']}: {c['n_impacts']} imp "
                        f"(all {c['impacts_all_transitions']}), "
                        f"λ={_fmt(c['lambda_I'], '.4f')}, tf-t0={_fmt(c['t_f_minus_t0'], '.4f')}"
                        for c in r["cycles"])
                    print(f"{name:8} h={h:.0e} e={e} {law:>17}: {cyc} | constrained impacts "
                          f"{r['constrained_impacts']}, lost {r['constrained_lost_frac']:.3f}, "
                          f"force err {_fmt(r['force_mean_rel_err'], '.3g')}, "
                          f"unfinished {r['unfinished_warning']}, {r['wall_s']:.1f} s",
                          flush=True)
    if args.json:
        print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
