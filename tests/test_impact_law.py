"""The impact law as runtime options of :class:`sim.SimConfig` (issue 9, section 1).

* The standard preset (:meth:`SimConfig.standard_newton`, Siconos's MoreauJeanOSI +
  NewtonImpactNSL) against an independent oracle of Moreau's rule [MB08, eq. (4)] with NO
  restitution threshold: at every impact, slow ones included, ``v+`` is (4) applied to the
  scheme's pre-impact velocity ``v^-`` (the QP solved by active-set enumeration and by
  SLSQP) and the kinetic-energy change is (5).
* Each option is read at run time (no recompilation) and changes what it should.
* Validation of the new fields; the presets.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from scipy.optimize import minimize

import sim
from sim import (
    ArmConfig,
    ConfigError,
    Model,
    PDLaw,
    PointMassConfig,
    SimConfig,
    Simulator,
    Wall,
)
from sim.config import IMPACT_LAW_PRESETS
from sim.integrator import CONTACT_GAP_RATE, CONTACT_HOLD_ACC, SCHEME_SIZE

STANDARD = SimConfig.standard_newton()


# ----------------------------------------------------------------------------------------
# the oracle: Moreau's rule (4) by an independent QP, no threshold
# ----------------------------------------------------------------------------------------
def projection_enum(M, H, v):
    """``argmin_z 1/2 (z - v)^T M (z - v)`` s.t. ``H^T z >= 0`` by active-set enumeration."""
    p = H.shape[1]
    tol = 1e-13 * (1.0 + np.abs(H.T @ v).max())
    for r in range(p + 1):
        for S in map(list, itertools.combinations(range(p), r)):
            z = v.copy()
            if S:
                HS = H[:, S]
                lam = -np.linalg.solve(HS.T @ np.linalg.solve(M, HS), HS.T @ v)
                if np.any(lam < -tol):
                    continue
                z = v + np.linalg.solve(M, HS @ lam)
            if np.all(H.T @ z >= -tol):
                return z
    raise AssertionError("no KKT point: infeasible QP?")


def projection_slsqp(M, H, v):
    res = minimize(lambda z: 0.5 * (z - v) @ M @ (z - v), v, jac=lambda z: M @ (z - v),
                   constraints=[{"type": "ineq", "fun": lambda z: H.T @ z,
                                 "jac": lambda z: H.T}],
                   method="SLSQP", options={"ftol": 1e-15, "maxiter": 500})
    # scipy < 1.16 (its Fortran SLSQP) can stop with status 8, "Positive directional
    # derivative for linesearch", at a point it cannot improve in float64 at this ftol: on
    # the sliding ball, x = (0.4, -1.3e-14) for the optimum (0.4, 0), on the wall. Its
    # iterate is then still the oracle's answer if it is feasible to rounding; the caller
    # compares it with the enumeration as for a success (scipy 1.16's SLSQP converges).
    # Any other failure of the oracle fails the test.
    stalled = res.status == 8 and np.all(H.T @ res.x >= -1e-12 * (1.0 + np.abs(v).max()))
    assert res.success or stalled, res.message
    return res.x


def moreau_rule(M, H, v_minus, e):
    """[MB08, eq. (4)]: ``v+ = -e v- + (1 + e) prox_M(T(q); v-)`` (one e for all walls)."""
    return (1 + e) * projection_enum(M, H, v_minus) - e * v_minus


def check_standard_step(model, walls, theta_k, v_k, v_free, v_plus, active, e):
    """Assert (4) and (5) for one step of the standard law; returns the approach speed."""
    H = model.jacobian(theta_k).T @ np.array([walls[i].normal for i in active]).T
    M = model.M(theta_k)
    MinvH = np.linalg.solve(M, H)
    mu = np.linalg.solve(H.T @ MinvH, H.T @ (v_k - v_free))
    v_minus = v_free + MinvH @ mu         # H^T v- = H^T v_k
    expected = moreau_rule(M, H, v_minus, e)
    scale = np.abs(v_minus).max()
    np.testing.assert_allclose(v_plus, expected, rtol=1e-11, atol=1e-12 * scale)
    z_slsqp = projection_slsqp(M, H, v_minus)
    np.testing.assert_allclose(z_slsqp, projection_enum(M, H, v_minus), atol=1e-7 * scale)
    d = v_plus - v_minus
    loss = -(1 - e) / (2 * (1 + e)) * float(d @ M @ d)
    T_minus = 0.5 * float(v_minus @ M @ v_minus)
    dT = 0.5 * float(v_plus @ M @ v_plus) - T_minus
    assert dT == pytest.approx(loss, rel=1e-9, abs=1e-13 * T_minus)
    return float(-(H.T @ v_k).min())


def impact_steps(s: Simulator, n_steps: int, u=None):
    u = np.zeros(s.n) if u is None else np.asarray(u, float)
    out = []
    for _ in range(n_steps):
        theta_k, v_k = s.theta.copy(), s.dtheta.copy()
        rep = s.step(u)
        if rep.impact.any():
            out.append((theta_k, v_k, rep.v_free.copy(), s.dtheta.copy(),
                        np.flatnonzero(rep.active)))
    return out


@pytest.mark.parametrize("h", [1e-3, 1e-4])
@pytest.mark.parametrize("e", [0.5, 0.7])
def test_standard_ball_every_impact_follows_moreau_rule(h, e):
    """The sliding bouncing ball through its whole accumulation: every impact, down to the
    slowest (approach speeds of order g h, where the former threshold made impacts
    plastic), is (4) on v- and obeys (5)."""
    walls = [Wall.floor(e=e)]
    s = Simulator(PointMassConfig(mass=1.3), walls, SimConfig.standard_newton(h=h))
    s.reset([0.0, 0.5], [0.4, 0.0])
    records = impact_steps(s, round(2.5 / h))
    assert len(records) >= 10
    speeds = [check_standard_step(s.model, walls, *r, e) for r in records]
    # slow impacts were checked: below twice the smooth speed increment g h
    assert min(speeds) < 2 * sim.STANDARD_GRAVITY * h


def test_standard_two_link_floor_every_impact_follows_moreau_rule():
    """The two-link arm falling on the floor (gravity, zero torque, coupled dynamics: v- !=
    v_free) at h = 1e-3: every impact of the accumulation is (4) and (5)."""
    cfg = ArmConfig.two_link()
    model = Model(cfg)
    walls = [Wall.floor(e=0.7)]
    theta0 = np.array([0.9, -1.6])
    dtheta0 = np.linalg.solve(model.jacobian(theta0), [0.3, -1.0])
    s = Simulator(cfg, walls, SimConfig.standard_newton(h=1e-3))
    s.reset(theta0, dtheta0)
    records = impact_steps(s, 2000)
    assert len(records) >= 5
    for r in records:
        check_standard_step(model, walls, *r, 0.7)


@pytest.mark.parametrize("v_ee", [(0.8, -1.1), (1.5, -0.4)])
def test_standard_two_link_corner_follows_moreau_rule(v_ee):
    """Gravity on, both walls of the corner (0.7, 0) hit in one step: (4) with the coupled
    Delassus matrix, then every later impact too."""
    h = 1e-4
    cfg = ArmConfig.two_link()
    model = Model(cfg)
    walls = [Wall.floor(e=0.7), Wall.x_max(0.7, e=0.7)]
    l1, l2 = cfg.lengths
    p = np.array([0.7, 0.0]) - 0.3 * h * np.array(v_ee)
    c2 = (p @ p - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    t2 = -np.arccos(c2)
    t1 = np.arctan2(p[1], p[0]) - np.arctan2(l2 * np.sin(t2), l1 + l2 * np.cos(t2))
    theta0 = np.array([t1, t2])
    s = Simulator(cfg, walls, SimConfig.standard_newton(h=h))
    s.reset(theta0, np.linalg.solve(model.jacobian(theta0), v_ee))
    records = impact_steps(s, 3000)
    assert len(records) >= 1 and len(records[0][4]) == 2
    for r in records:
        check_standard_step(model, walls, *r, 0.7)


# ----------------------------------------------------------------------------------------
# each option acts at run time
# ----------------------------------------------------------------------------------------
def ball_impacts(config: SimConfig, g: float = 50.0, t_end: float = 1.5) -> np.ndarray:
    s = Simulator(PointMassConfig(g=g), [Wall.floor(e=0.7)], config)
    s.reset([0.0, 1.0])
    zero = PDLaw(kp=0.0, kd=0.0, theta_ref=(0.0, 0.0), gravity_compensation=False)
    tr = s.run(zero, round(t_end / config.h), record_every=1)
    return tr.t[np.flatnonzero(tr.impact[:, 0])]


def test_restitution_threshold_makes_slow_impacts_plastic_under_a_hard_push():
    """Ball under g = 50 m/s^2 (a hard push), h = 1e-4: the threshold k = 2 makes the
    impacts slower than k g h = 0.01 m/s plastic, ending the accumulation early (measured:
    20 impacts, t_inf error -12.3 h, against 23 impacts and -5.3 h without it); closed form
    ``t_inf = t1 (1 + 2 e / (1 - e))``."""
    h = 1e-4
    t1 = np.sqrt(2.0 / 50.0)
    t_inf = t1 * (1 + 2 * 0.7 / 0.3)
    with_thr = ball_impacts(SimConfig(h=h, restitution_threshold=2.0))
    without = ball_impacts(SimConfig(h=h))
    assert with_thr.size < without.size
    assert abs(without[-1] - t_inf) < abs(with_thr[-1] - t_inf)
    assert abs(without[-1] - t_inf) <= 10 * h


def test_options_are_packed_without_recompiling():
    """The options sit in the packed buffer (``scheme`` field), so two configs share one
    compiled step (no new specialisation)."""
    from sim.simulator import _step_packed

    before = len(_step_packed.signatures)
    for cfg in (SimConfig(), STANDARD, SimConfig(smooth_scheme="theta", contact_hold_acc=3.0)):
        s = Simulator(ArmConfig.two_link(), [Wall.floor()], cfg)
        s.reset([0.9, -1.6])
        s.step(np.zeros(2))
        scheme = s._view("scheme")
        assert scheme.shape == (SCHEME_SIZE,)
        np.testing.assert_array_equal(scheme[:4], [cfg.restitution_threshold,
                                                   float(cfg.persistent_plastic),
                                                   cfg.contact_hold_acc, cfg.contact_gap_rate])
    assert len(_step_packed.signatures) <= max(before, 1)


def pressed_run(config: SimConfig):
    """A PD law pressing the two-link arm 5 cm into the floor (2 s at h = 1e-3)."""
    cfg = ArmConfig.two_link()
    model = Model(cfg)
    from scipy.optimize import least_squares

    ref = least_squares(lambda th: model.fk(th) - [0.6, -0.05], [0.9, -1.8]).x
    start = least_squares(lambda th: model.fk(th) - [0.62, 0.08], [0.9, -1.8]).x
    s = Simulator(cfg, [Wall.floor(e=0.7)], dataclasses.replace(config, h=1e-3))
    s.reset(start)
    tr = s.run(PDLaw(kp=50.0, kd=10.0, theta_ref=tuple(ref)), 3000, record_every=1)
    return tr, s


def test_contact_gap_rate_removes_positive_drift():
    """A pressed, sliding-free contact: with the drift correction the final gap is closed
    to O(h^2) of the hold band; without it (standard law) the contact still holds its
    force (no impacts after the accumulation)."""
    tr_ours, s_ours = pressed_run(SimConfig())
    tr_std, s_std = pressed_run(STANDARD)
    late = tr_ours.t > 2.0
    assert np.all(tr_ours.impact[late] == 0) and np.all(tr_std.impact[late] == 0)
    assert abs(s_ours.gaps()[0]) <= CONTACT_HOLD_ACC * 1e-6
    f_ours = tr_ours.P[late, 0] / 1e-3
    f_std = tr_std.P[late, 0] / 1e-3
    np.testing.assert_allclose(f_ours[-1], f_std[-1], rtol=1e-3)


@pytest.mark.parametrize("name", ["corner"])
def test_corner_constrained_phase_chatters_only_without_hold_and_drift(name):
    """The corner scenario at h = 1e-3, one cycle: with our law the constrained phases
    carry no impact; with the standard law on persistent contacts the sliding contacts
    chatter (measured over 3 cycles: 264 impacts in the constrained phases, force error
    9 %; docs/impact_law.md)."""
    from controllers.phases import Phase
    from controllers.scenarios import get_scenario, run_scenario

    counts = {}
    for label, cfg in (("ours", SimConfig(h=1e-3)), ("standard", SimConfig.standard_newton(
            h=1e-3))):
        sc = dataclasses.replace(get_scenario(name), sim=cfg)
        res = run_scenario(sc, cycles=1)
        con = res.trace.phase == Phase.CONSTRAINED
        counts[label] = int(res.trace.impact[con].sum())
    assert counts["ours"] == 0
    assert counts["standard"] > 10


# ----------------------------------------------------------------------------------------
# configuration
# ----------------------------------------------------------------------------------------
def test_defaults_and_presets():
    cfg = SimConfig()
    assert cfg.restitution_threshold == 0.0
    assert cfg.persistent_plastic is True
    assert cfg.contact_hold_acc == CONTACT_HOLD_ACC
    assert cfg.contact_gap_rate == CONTACT_GAP_RATE
    assert cfg.smooth_scheme == "explicit"
    assert IMPACT_LAW_PRESETS["ours"] == cfg
    std = IMPACT_LAW_PRESETS["standard"]
    assert std == SimConfig.standard_newton()
    assert (std.restitution_threshold, std.persistent_plastic, std.contact_hold_acc,
            std.contact_gap_rate) == (0.0, False, 0.0, 0.0)
    assert SimConfig.standard_newton(h=1e-3, smooth_scheme="theta").h == 1e-3
    assert cfg.impact_law == "ours" and std.impact_law == "standard"
    assert SimConfig(contact_gap_rate=0.1).impact_law == "custom"
    with pytest.raises(TypeError, match="unexpected keyword argument 'bogus'"):
        SimConfig.standard_newton(bogus=1)


@pytest.mark.parametrize("field, value, message", [
    ("restitution_threshold", -1.0, r"restitution_threshold must be a finite number >= 0"),
    ("restitution_threshold", np.inf, r"restitution_threshold must be a finite number >= 0"),
    ("restitution_threshold", "2", r"restitution_threshold must be a real number, got str"),
    ("persistent_plastic", 1, r"persistent_plastic must be True or False, got int"),
    ("persistent_plastic", "no", r"persistent_plastic must be True or False"),
    ("contact_hold_acc", -0.1, r"contact_hold_acc must be a finite number >= 0"),
    ("contact_hold_acc", None, r"contact_hold_acc must be a real number, got NoneType"),
    ("contact_gap_rate", 1.5, r"contact_gap_rate must be in \[0, 1\], got 1.5"),
    ("contact_gap_rate", np.nan, r"contact_gap_rate must be in \[0, 1\]"),
    ("smooth_scheme", "thetta", r"smooth_scheme must be one of \['explicit', 'theta'\], "
                                r"got str 'thetta'. Did you mean 'theta'\?"),
    ("smooth_scheme", 1, r"smooth_scheme must be one of"),
])
def test_sim_config_rejects_bad_impact_law_fields(field, value, message):
    with pytest.raises(ConfigError, match=message):
        SimConfig(**{field: value})


def test_numpy_values_are_accepted_as_floats():
    cfg = SimConfig(restitution_threshold=np.float32(2.0), persistent_plastic=np.bool_(False),
                    contact_hold_acc=np.int64(2))
    assert type(cfg.restitution_threshold) is float and cfg.restitution_threshold == 2.0
    assert cfg.persistent_plastic is False
    assert type(cfg.contact_hold_acc) is float
