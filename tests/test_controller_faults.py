"""Faults found in review of the controller (issue 9, section 6), each with a test that
fails on the fault:

* a transition that starts inside the tangential blend of the previous t_f: q_d* must not
  jump at tau0 or tau0 + delta;
* two walls released together: the take-off acceleration uses the whole block A1;
* U_t after t0 feeds back s-bar built on q_d* with gamma2 [MB08, (12)];
* settle_time: t_f needs a contact impulse in every step for settle_time; too small values
  are refused.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controllers.closed_loop import TrackingController, check_settle_time, run_closed_loop
from controllers.law import control_law, make_ctrl_work, takeoff_acceleration
from controllers.phases import Phase, new_state
from controllers.scenarios import SCENARIOS, run_scenario
from sim.config import SimConfig
from sim.errors import ConfigError
from sim.model import make_params, make_work


# ----------------------------------------------------------------------------------------
# blend and tau0
# ----------------------------------------------------------------------------------------
def test_q_d_star_is_continuous_when_a_transition_starts_inside_the_blend():
    """corner: the wall's transition starts 0.3-0.4 s after the floor's t_f. With
    blend_time = 2 s it starts inside the blend. q_d* (the input's reference) must move by
    at most its speed times h per step: |dq_d*| <= 0.5 m/s here (circle speed 0.094 m/s,
    the cubic descent's 6 (a0 + d)/4 / descent <= 0.09 m/s), so <= 5e-5 m per step of 1e-4 s.
    Before the fix q_d* jumped at tau0 by the blend's remaining gap (mm)."""
    sc = SCENARIOS["corner"]
    sc = replace(sc, controller=replace(sc.controller, blend_time=2.0))
    res = run_scenario(sc, cycles=1, h=1e-4, log_every=1)
    rows = res.cycle_table()[0]["transitions"]
    wall = next(r for r in rows if r["walls"] == ["wall"])
    floor = next(r for r in rows if r["walls"] == ["floor"])
    assert 0.0 < wall["tau0"] - floor["t_f"] < 2.0  # starts inside the blend
    tr = res.trace
    for t_event in (wall["tau0"], wall["tau0"] + res.controller.config.delta):
        k = np.flatnonzero((tr.t > t_event - 5e-3) & (tr.t < t_event + 5e-3))
        steps = np.abs(np.diff(tr.qs[k], axis=0)).max()
        assert steps <= 5e-5, (t_event, steps)


# ----------------------------------------------------------------------------------------
# the take-off of two walls at once
# ----------------------------------------------------------------------------------------
def test_takeoff_acceleration_uses_the_whole_A1_block():
    """a_i = max(0, -(A1 lambda_d)_i) + margin with A1 the 2x2 block: the off-diagonal term
    changes the answer (diagonal only: a = (0, 0) + margin)."""
    cw = make_ctrl_work(2, 2)
    cw.A0[:] = [[1.0, -0.8], [-0.8, 1.0]]
    cw.lam_d[:] = [1.0, 2.0]
    takeoff_acceleration(cw, 0b11, 2, 1.5, 0.25)
    expected = np.maximum(0.0, -1.5 * cw.A0 @ cw.lam_d) + 0.25
    np.testing.assert_allclose(cw.a_takeoff, expected, rtol=1e-15)
    assert cw.a_takeoff[0] > 0.25  # -(1 - 1.6) * 1.5 = 0.9 > 0
    # one wall released: A1 is its diagonal entry, the other wall is ignored
    cw.a_takeoff[:] = 0.0
    takeoff_acceleration(cw, 0b01, 2, 1.5, 0.25)
    assert cw.a_takeoff[0] == 0.25 and cw.a_takeoff[1] == 0.0


# ----------------------------------------------------------------------------------------
# U_t with s-bar [MB08, (12)]
# ----------------------------------------------------------------------------------------
def test_impacts_phase_torque_is_U_t_with_s_bar():
    """On [t0, t_f]: u = Jq' (M_q ddq_r + C_q dq_r + G_q - gamma1 s-bar), with q_d = (0,
    frozen x) at rest, dq_r = -gamma2 q~, ddq_r = -gamma2 dq and s-bar = dq - dq_d* + gamma2
    (q - q_d*), q_d* = (-depth, frozen x): formula from PaperCoordinates, independent of the
    kernel. gamma1 != gamma2 so that swapping them anywhere is seen."""
    sc = SCENARIOS["floor"]
    cfg = replace(sc.controller, gamma1=8.0, gamma2=3.0)
    ctl = TrackingController(sc.arm, sc.walls, sc.reference, cfg)
    n, m = ctl.n, ctl.m
    depth, x_frozen = 0.04, 0.07
    rec = new_state()
    st = rec[0]
    st["phase"] = int(Phase.IMPACTS)
    st["target"], st["depth"], st["tau0"], st["t0"] = 1, depth, 4.8, 5.5
    st["t_blend"] = -np.inf
    cw = make_ctrl_work(n, m)
    cw.q_frozen[:] = [0.0, x_frozen]
    p = make_params(ctl.arm)
    mw = make_work(n)
    M, L, G, u = np.zeros((n, n)), np.zeros((n, n)), np.zeros(n), np.zeros(n)
    pc = ctl.coords
    theta = pc.inverse(np.array([0.002, 0.05]))
    dtheta = np.array([0.3, -0.7])
    control_law(p, ctl.rp, ctl.coords.rows, ctl.coords.offsets, ctl.cp, 5.6, theta, dtheta,
                st, cw, mw, M, L, G, u)
    q, dq = pc.Q(theta), pc.dq(theta, dtheta)
    q_d = np.array([0.0, x_frozen])
    q_d_star = np.array([-depth, x_frozen])
    g1, g2 = cfg.gamma1, cfg.gamma2
    q_tilde = q - q_d
    dq_r, ddq_r = -g2 * q_tilde, -g2 * dq
    s_bar = dq + g2 * (q - q_d_star)
    f = pc.M_q(theta) @ ddq_r + pc.C_q(theta, dtheta) @ dq_r + pc.G_q(theta) - g1 * s_bar
    expected = pc.jacobian(theta).T @ f
    np.testing.assert_allclose(u, expected, rtol=1e-9, atol=1e-9)


# ----------------------------------------------------------------------------------------
# settle_time
# ----------------------------------------------------------------------------------------
def test_too_small_settle_time_is_refused():
    cfg = replace(SCENARIOS["floor"].controller, settle_time=2e-4)
    with pytest.raises(ConfigError, match=r"settle_time = 0.0002 s is shorter than 3 time "
                                          r"steps \(h = 0.0001 s\)"):
        check_settle_time(cfg, 1e-4)
    check_settle_time(cfg, 5e-5)  # 4 steps: accepted
    check_settle_time(replace(cfg, t_f_rule="two_steps"), 1e-4)  # unused by that rule
    sc = SCENARIOS["floor"]
    ctl = TrackingController(sc.arm, sc.walls, sc.reference, cfg)
    with pytest.raises(ConfigError, match="settle_time"):
        run_closed_loop(ctl, SimConfig(h=1e-4), sc.theta0, duration=0.01)


@pytest.mark.parametrize("h", [1e-3, 1e-4])
def test_t_f_follows_a_persistent_contact_impulse(h):
    """Every step of [t_inf - h, t_f] carries a contact impulse on the approached wall and no
    impact: the accumulation is not declared over at an ordinary impact."""
    sc = SCENARIOS["floor"]
    res = run_scenario(sc, cycles=2 if h >= 1e-3 else 1, h=h, log_every=1)
    tr = res.trace
    for row in (r for c in res.cycle_table() for r in c["transitions"]):
        k = np.flatnonzero((tr.t >= row["t_inf"] - h - 1e-9) & (tr.t < row["t_f"] - 1e-9))
        assert k.size >= round(res.controller.config.settle_time / h)
        assert (tr.lam[k, 0] > 0).all()
        assert not tr.impact[k[1:], 0].any()


def test_authors_t_f_rule_is_two_impulse_steps():
    """t_f_rule="two_steps": t_f is the end of the second of two consecutive impulse steps,
    and n_impulse_steps counts the impulse steps of [t0, t_f] (the authors' counter)."""
    sc = SCENARIOS["floor"]
    sc = replace(sc, controller=replace(sc.controller, t_f_rule="two_steps"))
    h = 1e-4
    res = run_scenario(sc, cycles=1, h=h, log_every=1)
    tr = res.trace
    row = res.cycle_table()[0]
    k_f = int(np.argmin(np.abs(tr.t - row["t_f"])))
    assert tr.lam[k_f - 1, 0] > 0 and tr.lam[k_f - 2, 0] > 0
    k0 = int(np.argmin(np.abs(tr.t - (row["t0"] - h))))
    imp = tr.lam[k0:k_f, 0] > 0
    assert row["n_impulse_steps"] == int(imp.sum())
    assert not (imp[1:-1] & imp[:-2]).any()  # no two consecutive before the last pair
