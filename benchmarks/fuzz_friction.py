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

Run from the repository root::

    python benchmarks/fuzz_friction.py                  # seeds 0-9, 2000 trials each
    python benchmarks/fuzz_friction.py --seeds 0 1 --trials 500
"""

from __future__ import annotations

import argparse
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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(10)),
                        help="seeds of the random trials")
    parser.add_argument("--trials", type=int, default=2000, help="trials per seed")
    args = parser.parse_args(argv)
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
