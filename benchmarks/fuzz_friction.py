"""The fuzz of the frictional step (issue 30) over more seeds than the test runs.

The trials and the checks are those of ``tests/test_friction_fuzz.py`` (its module
docstring): random arms (a point mass, 1-3 links), tilted walls and corners, mu in [0, 2],
e in [0, 1], h in {1e-3, 1e-4, 1e-5}, velocity scales from 1e-8 to 30 and 1e-320, both
impact-law presets; each trial is stepped three times under
``frictional_impact_law="newton"`` and ``"dissipative"``. Prints, per law, the counts:
trials, steps, frictional LCPs, accepted, refused, refused but solvable (by an
enumeration of all complementary index sets), accepted answers that are not a textbook
solution, report-invariant violations, plastic fallbacks, impact steps and
energy-creating impact steps. Exits with status 1 if a check failed.

``--chatter`` measures instead the sliding arm of docs/friction.md (the standard preset's
chatter): the two-link arm at theta = (-0.85, -0.65), tip on the floor (e = 0.7,
mu = 0.3, h = 1e-4), pressed down with 10 N and dragged along -x at 0.4 m/s by a
task-space damper (60 N s/m) for 0.5 s, under each impact law: impacts, steps with the
floor out of the index set, and the RMS of the contact force P / h about its mean.

Run from the repository root::

    python benchmarks/fuzz_friction.py                  # seeds 0-9, 2000 trials each
    python benchmarks/fuzz_friction.py --seeds 0 1 --trials 500
    python benchmarks/fuzz_friction.py --chatter
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_friction_fuzz import LAWS, fuzz

KEYS = ("trials", "steps", "frictional LCPs", "accepted", "refused", "refused but solvable",
        "accepted but not a textbook solution", "invariant violations",
        "work != kinetic energy change", "v_free != the model's", "plastic fallbacks",
        "plastic fallbacks: one wall",
        "plastic fallbacks: one wall, arm of 2-3 links",
        "plastic fallbacks: corner, one frictionless wall",
        "plastic fallbacks: corner, mu1 mu2 < 1", "plastic fallbacks: corner, mu1 mu2 >= 1",
        "impact steps", "energy-creating impact steps",
        "energy-creating: every loaded wall sticks", "energy-creating: no slip reversal",
        "energy-creating: mu <= 0.5")


def chatter() -> None:
    """The sliding arm under each impact law (module docstring)."""
    import numpy as np

    from sim import ArmConfig, Model, SimConfig, Simulator, Wall

    model = Model(ArmConfig.two_link())
    theta0 = np.array([-0.85, -0.65])
    h = 1e-4
    std = SimConfig.standard_newton(h=h)
    laws = {
        "default": SimConfig(h=h),
        "standard_newton": std,
        "standard + persistent_plastic": dataclasses.replace(std, persistent_plastic=True),
        "standard + contact_hold_acc=1": dataclasses.replace(std, contact_hold_acc=1.0),
        "standard + hold 1 + gap rate 0.5": dataclasses.replace(
            std, contact_hold_acc=1.0, contact_gap_rate=0.5),
    }
    floor = Wall.floor(y=float(model.fk(theta0)[1]) + 1e-13, e=0.7, mu=0.3)
    print(f"{'law':34s} {'impacts':>8s} {'inactive':>9s} {'mean P/h [N]':>13s} "
          f"{'RMS [N]':>8s}")
    for name, config in laws.items():
        s = Simulator(model, [floor], config)
        s.reset(theta0, np.linalg.solve(model.jacobian(theta0), [-0.4, 0.0]))
        impacts = inactive = 0
        force = []
        for _ in range(5000):
            J = model.jacobian(s.theta)
            v_tip = J @ s.dtheta
            rep = s.step(J.T @ np.array([60.0 * (-0.4 - v_tip[0]), -10.0]))
            impacts += int(rep.impact[0])
            inactive += int(rep.active[0] == 0)
            force.append(rep.P[0] / h)
        f = np.array(force)
        rms = float(np.sqrt(((f - f.mean()) ** 2).mean()))
        print(f"{name:34s} {impacts:8d} {inactive:9d} {f.mean():13.3f} {rms:8.3f}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)),
                        help="seeds of the random trials")
    parser.add_argument("--trials", type=int, default=2000, help="trials per seed")
    parser.add_argument("--chatter", action="store_true",
                        help="measure the standard preset's chatter on a sliding arm instead")
    args = parser.parse_args(argv)
    if args.chatter:
        chatter()
        return 0
    t0 = time.perf_counter()
    counts, failures = fuzz(args.seeds, args.trials)
    width = max(len(k) for k in KEYS)
    print(f"seeds {args.seeds}, {args.trials} trials each, "
          f"{time.perf_counter() - t0:.0f} s")
    print(f"{'':{width}}  " + "  ".join(f"{law:>11}" for law in LAWS))
    for key in KEYS:
        print(f"{key:{width}}  " + "  ".join(f"{counts[law][key]:>11}" for law in LAWS))
    for f in failures[:20]:
        print("FAILED:", f[:2000])
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
