"""Theorem 1 bookkeeping [MB08, Prop. 1, Lemma 1, Theorem 1 and its proof].

* the constants of the proof (gamma, K, K', K1, K2, xi) against hand-computed values;
* the recorded quantities are tied to each other and to the trace: V(t_f) - V(t0-) is
  exactly sigma_V(t0) + sum_{l>=1} sigma_V(t_l) + the flow between impacts (so no part can be
  dropped, e.g. a sigma_V_rest left at 0), one recorded later jump per later impact, each
  one < 0 with e < 1 (so (35) is not checked vacuously), and t_inf / t_f are the physical
  events of the trace;
* the per-cycle certificate is in the cycle table.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.phases import Phase
from controllers.theorem1 import certificate, gamma_of, proof_constants


def test_gamma_known_answer():
    # lmax = 2, g1 = 8, g2 = 7: max{2*15/16, (2*9 + 16)/112} = max{1.875, 0.3036} -> 1/1.875
    assert gamma_of(2.0, 8.0, 7.0) == pytest.approx(1.0 / 1.875, rel=1e-15)
    # lmax = 0.1, g1 = 10, g2 = 0.5: max{0.1*2/20, (0.1*2.5 + 20)/10} = 2.025
    assert gamma_of(0.1, 10.0, 0.5) == pytest.approx(1.0 / 2.025, rel=1e-15)


def test_proof_constants_known_answers():
    c = proof_constants(gamma1=4.0, gamma2=1.0, phi=1.0, psi=0.25, eps=0.01, descent=2.0,
                        p=1, lam_min=2.0, lam_max=3.0)
    K = 6 * math.sqrt(0.25 * 0.01) / 2                       # 0.15
    Kp = 3 * math.sqrt((1 / 2 + 1) * 1.25 + 0.01)            # 3 sqrt(1.885)
    assert c["K"] == pytest.approx(K, rel=1e-14)
    assert c["K_prime"] == pytest.approx(Kp, rel=1e-14)
    assert c["K1"] == pytest.approx(4 * 1 * 1 * 0.01, rel=1e-14)
    assert c["xi"] == pytest.approx(1.5 * K ** 2 + 0.01 * K + 0.5 * 1e-4, rel=1e-14)
    r, a = 0.5, 1.0  # sqrt(g2/g1), sqrt(2/lmin)
    K2 = 3 * (3 * K * Kp + 1.5 * Kp ** 2 + 0.5 * r + math.sqrt(2 / 8) + 0.5
              + (Kp + K) * (3 * r + a) + 0.01 * (2 * r + a + Kp))
    assert c["K2"] == pytest.approx(K2, rel=1e-14)


@pytest.fixture(scope="module")
def floor_every_step(scenario_run):
    return scenario_run("floor", 1e-4, cycles=1, log_every=1)


def test_lyapunov_budget_of_the_transition_adds_up(floor_every_step):
    """V(t_f) - V(t0-) = sigma_V(t0) + sum_{l>=1} sigma_V(t_l) + flow, to rounding."""
    for r in floor_every_step.cycle_table()[0]["transitions"]:
        lhs = r["V_t_f"] - r["V_t0_minus"]
        rhs = r["sigma_V_first"] + r["sigma_V_rest"] + r["flow_V_sum"]
        assert lhs == pytest.approx(rhs, rel=1e-9, abs=1e-15)
        assert r["flow_V_sum"] != 0.0 and r["sigma_V_rest"] != 0.0


def test_every_later_jump_is_recorded_and_negative(scenario_run):
    """(35) is checked on every later impact: n_jumps_rest = n_impacts - 1 > 0 and every
    recorded jump < 0 (e = 0.7 < 1 dissipates: T_L < 0), so sigma_V_rest < 0 strictly."""
    tr = scenario_run("floor", 1e-4).transitions
    assert (tr["n_impacts"] > 1).all()
    np.testing.assert_array_equal(tr["n_jumps_rest"], tr["n_impacts"] - 1)
    assert (tr["sigma_V_rest_max"] < 0).all() and (tr["sigma_V_rest"] < 0).all()


def test_jumps_equal_the_trace(floor_every_step):
    """sigma_V_first and sigma_V_rest are V's changes over the impact steps of the trace
    (sampled every step: V[k] at the start of step k, its impulse in lam[k])."""
    res = floor_every_step
    tr = res.trace
    row = res.cycle_table()[0]
    t = tr.t
    k = np.flatnonzero((tr.impact[:, 0] != 0) & (t >= row["t0"] - 1.5e-4) & (t < row["t_f"]))
    jumps = tr.V[k + 1] - tr.V[k]
    assert k.size == row["n_impacts"]
    assert jumps[0] == pytest.approx(row["sigma_V_first"], rel=1e-12)
    assert jumps[1:].sum() == pytest.approx(row["sigma_V_rest"], rel=1e-9)


def test_t_inf_and_t_f_are_the_physical_events(floor_every_step):
    """t_inf = the end of the first step of the last uninterrupted run of impulse steps
    before t_f; t_f = t_inf + settle_time (to a step), and the phase timeline switches to
    CONSTRAINED exactly at t_f (U_c starts there)."""
    res = floor_every_step
    tr, h = res.trace, res.sim_config.h
    cfg = res.controller.config
    row = res.cycle_table()[0]
    k_f = int(np.argmin(np.abs(tr.t - row["t_f"])))
    assert abs(tr.t[k_f] - row["t_f"]) < 1e-9
    assert tr.phase[k_f] == Phase.CONSTRAINED and tr.phase[k_f - 1] == Phase.IMPACTS
    impulse = tr.lam[:, 0] > 0
    j = k_f - 1
    while impulse[j - 1]:
        j -= 1
    assert tr.t[j] + h == pytest.approx(row["t_inf"], abs=1e-9)
    assert row["t_f"] - row["t_inf"] == pytest.approx(cfg.settle_time, abs=h + 1e-9)


def test_certificate_in_the_cycle_table(scenario_run):
    res = scenario_run("floor", 1e-4)
    table = res.cycle_table()
    for c in table:
        cert = c["transitions"][0]["theorem1"]
        assert cert == c["theorem1"]
        for key in ("gamma", "K1", "K2", "xi", "R", "eps", "lam_min", "lam_max", "c", "d", "e",
                    "b_approach", "held", "why"):
            assert key in cert, key
        assert cert["d"] == (c["V_tau0"] <= 1.0)
        assert 0 < cert["lam_min"] <= cert["lam_max"]
        assert cert["eq35"] is True
        assert c["theorem1_held"] == all(t["theorem1"]["held"] for t in c["transitions"])


def test_certificate_fails_where_a_condition_fails(scenario_run):
    """The certificate is not a constant: a transition with V(tau0) > 1 fails (d)."""
    res = scenario_run("floor", 1e-4)
    row = dict(res.cycle_table()[0]["transitions"][0])
    row["V_tau0"] = 2.0
    cert = certificate(res, row, None)
    assert cert["d"] is False and cert["held"] is False and "d" in cert["why"]
