"""The printed depth law of (14) and the closed-form approach time [MB08, (14)-(15)].

* ``depth_law="printed"``: ``phi V^(1/3)(tau0)`` with no bounds (known answers, and in a run);
* t0 - tau0 = delta + D t', 3 t'^2 - 2 t'^3 = a0 / (a0 + d): the closed form against the
  runs, within the bound that Lemma 1 gives for the tracking error at t0.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from controllers.closed_loop import TrackingController
from controllers.config import DEPTH_LAWS, ControllerConfig
from controllers.law import set_depth
from controllers.phases import new_state, new_stats
from controllers.scenarios import SCENARIOS, run_scenario
from controllers.theorem1 import approach_time
from sim.errors import ConfigError


def _depth(cfg: ControllerConfig, V: float, V1: float) -> float:
    sc = SCENARIOS["floor"]
    cp = TrackingController(sc.arm, sc.walls, sc.reference, cfg).cp
    rec, stats = new_state(), new_stats(1)
    rec[0]["row"] = 0
    set_depth(rec[0], stats, cp, V, V1)
    return float(rec[0]["depth"])


@pytest.mark.parametrize("V, expected", [
    (6.4e-11, 100 * 4e-4),    # 0.04, inside the default bounds
    (1e-12, 100 * 1e-4),      # 0.01: below depth_min = 0.03, not clamped
    (1e-6, 100 * 1e-2),       # 1.0: above depth_max = 0.05, not clamped
    (0.0, 0.0),               # V(tau0) = 0: no depth at all (a tangential approach)
])
def test_printed_law_has_no_bounds(V, expected):
    cfg = replace(SCENARIOS["floor"].controller, depth_law="printed")
    assert _depth(cfg, V, 1.0) == pytest.approx(expected, rel=1e-12, abs=0.0)


def test_depth_law_names():
    assert "printed" in DEPTH_LAWS
    with pytest.raises(ConfigError, match=r"Did you mean 'printed'"):
        ControllerConfig(depth_law="printd")


def test_t_f_rule_names():
    with pytest.raises(ConfigError, match=r"t_f_rule must be one of .*Did you mean 'two_steps'"):
        ControllerConfig(t_f_rule="two_step")


@pytest.mark.parametrize("r", [0.0, 0.1, 0.25, 0.5, 0.9, 1.0])
def test_approach_time_inverts_the_cubic(r):
    """3 t'^2 - 2 t'^3 = a0/(a0 + d) at t' = (t0 - tau0 - delta)/D."""
    d = 0.03
    a0 = r * d / (1.0 - r) if r < 1.0 else 1e12
    t = approach_time(delta=0.4, descent=1.0, depth=d, a0=a0)
    tp = t - 0.4
    assert 0.0 <= tp <= 1.0
    assert 3 * tp ** 2 - 2 * tp ** 3 == pytest.approx(a0 / (a0 + d), abs=1e-12)


def test_approach_time_refuses_bad_input():
    with pytest.raises(ValueError, match="depth > 0"):
        approach_time(delta=0.4, descent=1.0, depth=0.0, a0=0.01)


@pytest.mark.parametrize("law", ["V13", "printed"])
def test_closed_form_approach_matches_the_runs(law):
    """t0 - tau0 of every transition of a floor run (h = 1e-4, 2 cycles) equals the closed
    form with the run's a0 = q^nc(tau0) and depth, within h (t0 is the end of the impact
    step) plus the time that the position error at t0 takes at the speed of q_d*: the
    closed form is where q_d* = 0, the impact where q_p = -eps (eps = ||q_p(t0)||, the
    step's penetration), and |q~(t0-)| <= sqrt(V(t0-)/(gamma1 gamma2)) by (13). (Lemma 1
    bounds it by V(tau0), assuming (b) on the approach; measured, V(t0-) can exceed V(tau0)
    when V(tau0) ~ 1e-12 J, see the Theorem 1 certificate.)"""
    sc = SCENARIOS["floor"]
    sc = replace(sc, controller=replace(sc.controller, depth_law=law))
    res = run_scenario(sc, cycles=2, h=1e-4)
    cfg = res.controller.config
    rows = [r for c in res.cycle_table() for r in c["transitions"]]
    assert len(rows) == 2
    for r in rows:
        d, a0 = r["depth"], r["q_nc_tau0"]
        assert 0.0 < a0 <= cfg.psi
        closed = approach_time(delta=cfg.delta, descent=cfg.descent, depth=d, a0=a0)
        tp = closed - cfg.delta
        speed = 6.0 * (a0 + d) * tp * (1.0 - tp) / cfg.descent  # |dq_d*/dt| at t0
        q_err = math.sqrt(r["V_t0_minus"] / (cfg.gamma1 * cfg.gamma2)) + r["eps_t0"]
        bound = 1e-4 + q_err / speed + 1e-9
        assert abs((r["t0"] - r["tau0"]) - closed) <= bound, (law, r, closed, bound)
        # lambda[I_k] = the closed-form approach + the measured accumulation t_f - t0
        assert r["lambda_I"] == pytest.approx(closed + r["accumulation"], abs=bound)


def test_printed_law_depth_in_a_run_is_unbounded():
    """With the printed law the depth is phi V^(1/3)(tau0) even below depth_min: at
    h = 1e-4 the second floor transition starts with V(tau0) ~ 1e-12 J, so its depth is a few
    cm at most (and different from the clamped one), while V13 clamps it to depth_min."""
    sc = SCENARIOS["floor"]
    res = run_scenario(replace(sc, controller=replace(sc.controller, depth_law="printed")),
                       cycles=2, h=1e-4)
    cfg = res.controller.config
    tr = res.transitions
    np.testing.assert_allclose(tr["depth"], cfg.phi * tr["V_tau0"] ** (1 / 3), rtol=1e-12)
    assert (tr["depth"] < cfg.depth_min).any() or (tr["depth"] > cfg.depth_max).any()
