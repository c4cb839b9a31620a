"""The three named scenarios end to end: every transition I_k ends, in finite time.

For floor, corner and corner3 at h = 1e-3 and 1e-4 (20 cycles, ~0.2-2.6 s each once
compiled) and h = 1e-5 (3 cycles, slow): every transition has a finite t_f (Assumption 1,
a finite accumulation of impacts, and our t_f criterion), its approach t0 - tau0 between
delta and the closed form of the slowest design, its accumulation at least settle_time, and
at least one impact; one transition per wall per cycle. The slow convergence
test compares lambda[I_k] at h = 1e-4 and 1e-5.

No timing is asserted anywhere (steps/s depends on the machine).
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers.theorem1 import approach_time

SCENARIO_NAMES = ("floor", "corner", "corner3")
FAST_H = (1e-3, 1e-4)
CYCLES = 20
SLOW_H = 1e-5
SLOW_CYCLES = 3
#: walls approached per cycle (one transition each)
WALLS = {"floor": 1, "corner": 2, "corner3": 2}


def check_transitions(res, name: str, cycles: int):
    tr = res.transitions
    assert len(tr) == cycles * WALLS[name]
    assert np.array_equal(tr["cycle"], np.repeat(np.arange(cycles), WALLS[name]))
    # corner: the floor first, then the wall, every cycle
    assert np.array_equal(tr["walls"], np.tile([1, 2][:WALLS[name]], cycles))
    assert np.all(np.isfinite(tr["t_f"])), f"unfinished transitions: {tr[~np.isfinite(tr['t_f'])]}"
    lam = tr["t_f"] - tr["tau0"]
    cfg = res.controller.config
    h = res.sim_config.h
    # derived bounds: the approach is at most the closed form of the slowest design (a0 = psi,
    # d = depth_min; q_d* reaches the wall at t' < 1), plus a step and 10 ms of tracking
    # error; it is at least delta (q_d* stays on the re-timed reference, which does not
    # reach the wall within delta from psi at the circle's speed); the accumulation lasts at
    # least settle_time (the t_f rule) and, with e <= 0.7, less than the approach
    slowest = approach_time(delta=cfg.delta, descent=cfg.descent, depth=cfg.depth_min,
                            a0=cfg.psi)
    approach = tr["t0"] - tr["tau0"]
    assert np.all((approach > cfg.delta) & (approach <= slowest + h + 0.01)), approach
    acc = tr["t_f"] - tr["t0"]
    assert np.all((acc >= cfg.settle_time - 1e-9) & (acc <= approach)), acc
    assert np.all(tr["n_impacts"] >= 1)
    return lam


@pytest.mark.parametrize("h", FAST_H)
@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_every_transition_ends(scenario_run, name, h):
    """Every transition ends, within the derived bounds of :func:`check_transitions`."""
    check_transitions(scenario_run(name, h), name, CYCLES)


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_every_transition_ends_at_h_1e5(scenario_run, name):
    """Every transition ends at h = 1e-5, within the same derived bounds."""
    check_transitions(scenario_run(name, SLOW_H, cycles=SLOW_CYCLES), name, SLOW_CYCLES)


#: |lambda(1e-4) - lambda(1e-5)| [s] per transition. Where both runs chose the same depths
#: in the cycle so far (the clamp of (14) to [depth_min, depth_max]), lambda converges:
#: measured <= 7.8e-4 (floor), 6.6e-4 (corner), 5.7e-4 (corner3); bound 2e-3. corner3's
#: k >= 1 floor transitions get the unclamped depth phi V(tau0)^(1/3) = 0.039 m at h = 1e-4
#: but the clamped 0.03 m at h = 1e-5, because V(tau0) is the scheme's O(h²) residual
#: (6e-11 vs 6e-13): measured 0.053 s on those rows (with delta = 0.4 s, descent = 1 s;
#: 0.0245 s with the earlier 0.05 s / 0.3 s) and 1.8e-3 s on the wall transition that
#: follows; bound 0.08 s.
CONV_SAME_DEPTH = 2e-3
CONV_OTHER_DEPTH = 0.08


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENARIO_NAMES)
def test_lambda_converges_in_h(scenario_run, name):
    coarse = scenario_run(name, 1e-4).transitions[:SLOW_CYCLES * WALLS[name]]
    fine = scenario_run(name, SLOW_H, cycles=SLOW_CYCLES).transitions
    assert np.array_equal(coarse["walls"], fine["walls"])
    diff = np.abs((coarse["t_f"] - coarse["tau0"]) - (fine["t_f"] - fine["tau0"]))
    same_row = np.isclose(coarse["depth"], fine["depth"], rtol=1e-9, atol=0)
    rows = np.arange(len(coarse))
    same = np.array([same_row[(coarse["cycle"] == coarse["cycle"][i]) & (rows <= i)].all()
                     for i in rows])
    if name != "corner3":
        assert same.all()  # the depth differs only on corner3
    assert np.all(diff[same] <= CONV_SAME_DEPTH), diff
    assert np.all(diff[~same] <= CONV_OTHER_DEPTH), diff
