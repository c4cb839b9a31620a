"""The Moreau–Jean scheme of :mod:`sim.integrator` behind :class:`sim.Simulator`.

Known answers (bouncing ball: impact times and accumulation time in closed form, a static
contact force from the equilibrium equations), exact properties of one step (Newton's law,
Moreau's rule [MB08, eq. (4)], the kinetic-energy loss [MB08, eq. (5)]), bounds (penetration,
energy drift in free flight), consistency between the Python, compiled and batched paths,
and the error contract on bad input.

Notation: ``v_k`` is the velocity at the start of a step, ``v_free = rep.v_free``,
``H`` the gap Jacobian columns ``J(theta_k)^T n_i`` of the active walls,
``v^- = v_free + M^{-1} H mu`` with ``mu = A^{-1} H^T (v_k - v_free)``,
``A = H^T M^{-1} H`` (the pre-impact velocity defined in :mod:`sim.integrator`).
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import itertools
import os
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest
from scipy.optimize import minimize

import sim
import sim.integrator
from sim import (
    ArmConfig,
    BatchSimulator,
    ConfigError,
    Model,
    NonFiniteError,
    PDLaw,
    PenetrationError,
    PointMassConfig,
    ShapeError,
    SimConfig,
    SimulationError,
    Simulator,
    Wall,
)

G = sim.STANDARD_GRAVITY


def zero_law(n: int) -> PDLaw:
    """Zero torque through the compiled loop."""
    return PDLaw(kp=0.0, kd=0.0, theta_ref=(0.0,) * n, gravity_compensation=False)


TWO_LINK = ArmConfig.two_link()


def two_link_ik(p, cfg: ArmConfig = TWO_LINK, elbow: float = -1.0) -> np.ndarray:
    """Joint angles putting the two-link end effector at ``p`` (elbow down for -1)."""
    l1, l2 = cfg.lengths
    x, y = p
    c2 = (x * x + y * y - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    t2 = elbow * np.arccos(c2)
    t1 = np.arctan2(y, x) - np.arctan2(l2 * np.sin(t2), l1 + l2 * np.cos(t2))
    return np.array([t1, t2])


def gap_jacobian(model: Model, walls, theta, which) -> np.ndarray:
    """``H = [J(theta)^T n_i for i in which]``, shape (n, len(which))."""
    N = np.array([walls[i].normal for i in which]).reshape(-1, 2)
    return model.jacobian(theta).T @ N.T


def pre_impact_velocity(M, H, v_k, v_free):
    """``(v^-, mu)`` of the module docstring."""
    MinvH = np.linalg.solve(M, H)
    mu = np.linalg.solve(H.T @ MinvH, H.T @ (v_k - v_free))
    return v_free + MinvH @ mu, mu


def moreau_projection(M, H, v):
    """``argmin_z 1/2 (z - v)^T M (z - v)`` s.t. ``H^T z >= 0`` (the tangent cone of
    [MB08, Definition 4]) by enumeration of the active set: the unique KKT point
    ``z = v + M^{-1} H_S lam_S``, ``H_S^T z = 0``, ``lam_S >= 0``, ``H^T z >= 0``."""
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
    raise AssertionError("no KKT point found: the QP is infeasible?")


def moreau_projection_slsqp(M, H, v):
    """The same QP by SLSQP (an independent check of the enumeration)."""
    res = minimize(lambda z: 0.5 * (z - v) @ M @ (z - v), v, jac=lambda z: M @ (z - v),
                   constraints=[{"type": "ineq", "fun": lambda z: H.T @ z,
                                 "jac": lambda z: H.T}],
                   method="SLSQP", options={"ftol": 1e-15, "maxiter": 500})
    assert res.success, res.message
    return res.x


def moreau_rule(M, H, v_minus, e):
    """Post-impact velocity of Moreau's rule [MB08, eq. (4)]."""
    return (1 + e) * moreau_projection(M, H, v_minus) - e * v_minus


def kinetic(M, v) -> float:
    return 0.5 * float(v @ M @ v)


def impact_records(simulator: Simulator, n_steps: int, u=None):
    """Step in Python; for every step with an impact flag return
    ``(t_end, theta_k, v_k, v_free, v_plus, active, impact, P, ydot_pre)``."""
    u = np.zeros(simulator.n) if u is None else np.asarray(u, float)
    out = []
    for _ in range(n_steps):
        theta_k, v_k = simulator.theta.copy(), simulator.dtheta.copy()
        rep = simulator.step(u)
        if rep.impact.any():
            out.append((simulator.t, theta_k, v_k, rep.v_free.copy(), simulator.dtheta.copy(),
                        np.flatnonzero(rep.active), rep.impact.copy(), rep.P.copy(),
                        rep.ydot_pre.copy()))
    return out


# ----------------------------------------------------------------------------------------
# bouncing ball: closed-form impact times and accumulation time
# ----------------------------------------------------------------------------------------
BALL_E = 0.7
BALL_Y0 = 1.0
BALL_T1 = np.sqrt(2 * BALL_Y0 / G)           # first impact [s]
BALL_V1 = G * BALL_T1                        # impact speed [m/s]
BALL_T_INF = BALL_T1 + 2 * BALL_E * BALL_V1 / (G * (1 - BALL_E))   # accumulation time [s]
BALL_T_END = 3.0


def ball_exact_impact_times(k: int) -> np.ndarray:
    """``t_1 = sqrt(2 y0 / g)``, ``t_{j+1} - t_j = 2 e^j v1 / g``."""
    gaps = 2 * BALL_E ** np.arange(1, k) * BALL_V1 / G
    return BALL_T1 + np.concatenate([[0.0], np.cumsum(gaps)])


@functools.cache
def ball_run(h: float):
    """Drop the ball from rest at (0, y0) over a floor (e = 0.7) and record every step.

    Returns ``(impact_times, trajectory, final simulator)``; an impact's time is the end
    of the flagged step (``Trajectory.t``)."""
    s = Simulator(PointMassConfig(), [Wall.floor(e=BALL_E)], SimConfig(h=h))
    s.reset([0.0, BALL_Y0])
    tr = s.run(zero_law(2), round(BALL_T_END / h), record_every=1)
    flagged = np.flatnonzero(tr.impact[:, 0])
    return tr.t[flagged], tr, s


def ball_t_inf_error(h: float) -> float:
    times, _, _ = ball_run(h)
    return float(times[-1] - BALL_T_INF)


def test_ball_accumulation_time_h1e_4():
    """The last impact before the ball rests is the accumulation time
    ``t_inf = t1 + 2 e v1 / (g (1 - e))`` to 2 ms at h = 1e-4 (measured: -0.93 ms); after it
    the ball rests on the floor in a persistent contact carrying its weight (P / h = m g)."""
    times, tr, s = ball_run(1e-4)
    assert abs(ball_t_inf_error(1e-4)) <= 2e-3
    assert len(times) >= 10        # an accumulation, not a single plastic impact
    after = tr.t > times[-1]
    assert np.all(tr.impact[after] == 0)
    assert np.all(tr.P[after & (tr.t > times[-1] + 0.01), 0] > 0)   # contact held
    np.testing.assert_allclose(s.report.P / s.h, [1.0 * G], rtol=1e-12)
    assert abs(s.dtheta[1]) < 1e-12 and abs(s.theta[1]) < 1e-6


def test_ball_impact_times_match_closed_form():
    """The first impacts land at the closed-form times; the error of the j-th impact is
    within (1 + j) h (measured at h = 1e-4, in units of h: 0.76, 1.43, 2.50, 3.05, 2.83,
    3.08, 3.65, 2.96 for j = 1..8), and successive flight times shrink by e."""
    h = 1e-4
    times, _, _ = ball_run(h)
    k = 8
    exact = ball_exact_impact_times(k)
    err = np.abs(times[:k] - exact)
    assert err[0] <= h
    assert np.all(err <= h * (1 + np.arange(1, k + 1)))
    gaps = np.diff(times[:k])
    np.testing.assert_allclose(gaps[1:] / gaps[:-1], BALL_E, rtol=0.01)


def test_ball_accumulation_time_converges_at_order_one():
    """O(h) convergence of t_inf over h = 1e-3, 1e-4, 1e-5. Measured |error|: 12.6 ms,
    0.93 ms, 0.15 ms, i.e. 12.6 h, 9.3 h, 15.4 h (observed order 0.96 over two decades).
    Asserted: |error| <= 20 h at every h, and a gain of >= 30x over the two decades (a
    zeroth-order error, e.g. a missed impact, would give neither)."""
    errs = {h: abs(ball_t_inf_error(h)) for h in (1e-3, 1e-4, 1e-5)}
    for h, err in errs.items():
        assert err <= 20 * h, errs
    assert errs[1e-4] < errs[1e-3] / 4, errs
    assert errs[1e-5] < errs[1e-4], errs
    assert errs[1e-5] < errs[1e-3] / 30, errs


@pytest.mark.parametrize("h", [1e-3, 1e-4])
def test_ball_penetration_is_order_h(h):
    """The index set activates when ``g + h/2 gdot <= 0``, so after the position update the
    gap is ``>= -(1 - e/2) h |v|`` (+ O(h^2)); asserted with c = 0.7 for e = 0.7
    (measured: 0.63 h |v1| at h = 1e-3, 0.24 h |v1| at h = 1e-4)."""
    _, tr, _ = ball_run(h)
    penetration = -tr.gap.min()
    assert penetration > 0.0
    assert penetration <= (1 - BALL_E / 2 + 0.05) * h * BALL_V1


# ----------------------------------------------------------------------------------------
# one impact: Newton's law, Moreau's rule (4) and the energy loss (5)
# ----------------------------------------------------------------------------------------
#: The default config's restitution threshold (0 since issue 9: no threshold); with k > 0,
#: impacts slower than k times the normal velocity the smooth forces add in one step are
#: plastic (SimConfig.restitution_threshold). tests/test_impact_law.py checks the standard
#: law against an oracle with no threshold at all.
RESTITUTION_THRESHOLD = SimConfig().restitution_threshold


def effective_restitution(e, ydot_k, ydot_free, threshold=RESTITUTION_THRESHOLD):
    """The restitution the scheme applies: ``e`` if the threshold is 0 or ``-ydot_k >
    threshold |ydot_free - ydot_k|``, else 0 (an approach below the scheme's resolution)."""
    if threshold <= 0.0:
        return np.broadcast_to(np.asarray(e, float), np.shape(ydot_k)).copy()
    return np.where(-ydot_k > threshold * np.abs(ydot_free - ydot_k), e, 0.0)


def check_impact_laws(model: Model, walls, records, *, expect_min: int) -> int:
    """At every flagged step: ``H^T v+ = -e H^T v_k`` on the impacting walls, and
    ``T(v+) - T(v-) = -(1-e)/(2(1+e)) (v+ - v-)^T M (v+ - v-)`` [MB08, eq. (5)], with
    ``e`` the restitution of the wall, or 0 for an approach slower than the scheme's
    resolution (:func:`effective_restitution`). At least ``expect_min`` impacts must be
    restitutive (e > 0 applied). Returns the number of restitutive impacts."""
    e_all = np.array([w.e for w in walls])
    n_restitutive = 0
    for t, theta_k, v_k, v_free, v_plus, active, impact, P, ydot_pre in records:
        hit = np.flatnonzero(impact)
        assert set(hit) <= set(active)
        assert np.all(P[hit] > 0)
        H = gap_jacobian(model, walls, theta_k, active)
        np.testing.assert_allclose(H.T @ v_k, ydot_pre[active], rtol=1e-14, atol=1e-15)
        yh = gap_jacobian(model, walls, theta_k, hit)
        e_hit = effective_restitution(e_all[hit], ydot_pre[hit], yh.T @ v_free)
        n_restitutive += int(np.all(e_hit > 0) and np.all(e_all[hit] > 0))
        # Newton: the normal velocity of an impacting wall is reversed and scaled by e
        np.testing.assert_allclose(yh.T @ v_plus, -e_hit * ydot_pre[hit],
                                   rtol=1e-12, atol=1e-12 * np.abs(ydot_pre[hit]).max(),
                                   err_msg=f"Newton's law at t = {t}")
        # Energy (5) with the scheme's pre-impact velocity (one e on the walls hit)
        M = model.M(theta_k)
        v_minus, _ = pre_impact_velocity(M, H, v_k, v_free)
        np.testing.assert_allclose(H.T @ v_minus, H.T @ v_k, rtol=1e-12, atol=1e-14)
        if len(active) != len(hit) or np.ptp(e_hit) > 0:
            continue            # (5) is for one e on all walls of the impact
        e = e_hit[0]
        d = v_plus - v_minus
        loss = -(1 - e) / (2 * (1 + e)) * float(d @ M @ d)
        dT = kinetic(M, v_plus) - kinetic(M, v_minus)
        assert dT == pytest.approx(loss, rel=1e-12, abs=1e-14 * kinetic(M, v_minus)), t
        assert dT <= 1e-14 * kinetic(M, v_minus)
    assert n_restitutive >= expect_min
    return n_restitutive


@pytest.mark.parametrize("e", [0.0, 0.7, 1.0])
def test_point_mass_impact_laws(e):
    walls = [Wall.floor(e=e)]
    s = Simulator(PointMassConfig(mass=1.3), walls, SimConfig(h=1e-4))
    s.reset([0.0, 1.0], [0.4, 0.0])
    records = impact_records(s, 27_000)
    n = check_impact_laws(s.model, walls, records, expect_min={0.0: 0, 0.7: 15, 1.0: 3}[e])
    if e == 0.0:       # plastic: one impact, then a persistent contact
        assert len(records) == 1
    else:              # only the last impacts of the accumulation may be below resolution
        assert n >= len(records) - 2
    if e == 1.0:       # elastic: no energy lost at any impact
        for *_, v_plus, _a, _i, _p, ydot_pre in records:
            assert v_plus[1] == pytest.approx(-ydot_pre[0], rel=1e-12)


@pytest.mark.parametrize("h", [1e-3, 1e-4])
def test_plastic_impact_does_not_rebound(h):
    """e = 0 [MB08, Remark 1, 2)]: the normal velocity is zero after the impact and the ball
    then rests on the floor; no later step may give it an upward velocity (the scheme's
    penetration, O(h |v|), must not be turned into a rebound)."""
    s = Simulator(PointMassConfig(), [Wall.floor(e=0.0)], SimConfig(h=h))
    s.reset([0.0, 1.0])
    tr = s.run(zero_law(2), round(1.0 / h), record_every=1)
    first = int(np.flatnonzero(tr.impact[:, 0])[0])
    assert tr.t[first] == pytest.approx(BALL_T1, abs=2 * h)
    assert tr.impact[first + 1:].sum() == 0
    assert np.abs(tr.dtheta[first:, 1]).max() <= 1e-9
    assert np.all(tr.P[first:, 0] > 0)


def test_two_link_floor_impact_laws():
    """The arm falling on the floor under gravity with zero torque, released with a
    downward end-effector velocity: every impact obeys Newton's law and (5)."""
    cfg = ArmConfig.two_link()
    model = Model(cfg)
    walls = [Wall.floor(e=0.7)]
    theta0 = np.array([0.9, -1.6])                       # end effector at y = 0.0696 m
    dtheta0 = np.linalg.solve(model.jacobian(theta0), [0.3, -1.0])
    s = Simulator(cfg, walls, SimConfig(h=1e-4))
    s.reset(theta0, dtheta0)
    records = impact_records(s, 20_000)
    check_impact_laws(model, walls, records, expect_min=4)
    # the smooth forces act during the impact step, so v- != v_free here (mu != 0)
    _, theta_k, v_k, v_free, *_ = records[0]
    H = gap_jacobian(model, walls, theta_k, [0])
    _, mu = pre_impact_velocity(model.M(theta_k), H, v_k, v_free)
    assert abs(mu[0]) > 1e-6


def test_without_smooth_forces_pre_impact_velocity_is_free_velocity():
    """No gravity, zero torque, point mass: ``v_free = v_k`` so ``v^- = v_free`` and the
    step applies Newton's law to ``v_k`` itself."""
    walls = [Wall.floor(e=0.7)]
    s = Simulator(PointMassConfig(gravity=False), walls, SimConfig(h=1e-4))
    s.reset([0.2, 1.03e-3], [0.5, -1.0])
    records = impact_records(s, 30)
    assert len(records) == 1
    _, theta_k, v_k, v_free, v_plus, *_ = records[0]
    np.testing.assert_array_equal(v_free, v_k)
    H = gap_jacobian(s.model, walls, theta_k, [0])
    v_minus, mu = pre_impact_velocity(s.model.M(theta_k), H, v_k, v_free)
    np.testing.assert_array_equal(mu, 0.0)
    np.testing.assert_array_equal(v_minus, v_free)
    np.testing.assert_allclose(v_plus, [0.5, 0.7], rtol=1e-15)


# ----------------------------------------------------------------------------------------
# multiple impacts at a corner: Moreau's rule (4)
# ----------------------------------------------------------------------------------------
OBTUSE = Wall(normal=(-1.0, 1.0), offset=-0.7, e=0.7, name="slope")   # y >= x - 0.7


@pytest.mark.parametrize(
    "walls, v0, n_hit",
    [
        ([Wall.floor(), Wall.x_max(0.7)], (1.3, -0.9), 2),
        ([Wall.floor(), Wall.x_max(0.7)], (0.2, -1.5), 2),
        # 135-degree corner: Moreau's projection lands on the slope's face, the floor
        # multiplier is zero although the floor's normal velocity is negative
        ([Wall.floor(), OBTUSE], (1.0, -0.3), 1),
        ([Wall.floor(), OBTUSE], (0.6, -1.0), 2),
    ],
    ids=["right_angle", "right_angle_steep", "obtuse_one_face", "obtuse_apex"],
)
def test_point_mass_corner_follows_moreau_rule(walls, v0, n_hit):
    """No gravity, the mass moves straight into the corner (0.7, 0), reaching both walls'
    activation ``g + h/2 gdot <= 0`` in the same step; the post-impact velocity is
    Moreau's rule (4) applied to v- = v_free = v_k, with the QP solved independently."""
    h = 1e-4
    v0 = np.array(v0)
    corner = np.array([0.7, 0.0])
    s = Simulator(PointMassConfig(mass=1.7, gravity=False), walls, SimConfig(h=h))
    s.reset(corner - 10.3 * h * v0, v0)
    records = impact_records(s, 20)
    assert len(records) == 1
    _, theta_k, _, v_free, v_plus, active, impact, P, _ = records[0]
    np.testing.assert_array_equal(active, [0, 1])
    assert impact.sum() == n_hit
    assert np.all(P[impact == 1] > 0)
    M = s.model.M(theta_k)
    H = gap_jacobian(s.model, walls, theta_k, active)
    z = moreau_projection(M, H, v_free)
    np.testing.assert_allclose(moreau_projection_slsqp(M, H, v_free), z, atol=1e-8)
    np.testing.assert_allclose(v_plus, (1 + 0.7) * z - 0.7 * v_free, rtol=1e-13, atol=1e-14)
    # afterwards the mass moves away from both walls, without further impacts
    assert np.all(H.T @ v_plus >= -1e-15)
    assert not impact_records(s, 2000)


@pytest.mark.parametrize("v_ee", [(0.8, -1.1), (1.5, -0.4), (0.1, -1.0)])
def test_two_link_corner_follows_moreau_rule(v_ee):
    """Gravity off, the end effector 0.3 h |v| from both walls of the corner (0.7, 0),
    moving into it: both walls are hit in the first step and the post-impact velocity is
    Moreau's rule (4) applied to v- (here v- != v_free: the Coriolis forces act). The
    Delassus matrix is coupled (the walls' normals are not M^{-1}-orthogonal)."""
    h = 1e-4
    cfg = ArmConfig.two_link(gravity=False)
    model = Model(cfg)
    walls = [Wall.floor(e=0.7), Wall.x_max(0.7, e=0.7)]
    v_ee = np.array(v_ee)
    theta0 = two_link_ik(np.array([0.7, 0.0]) - 0.3 * h * v_ee, cfg)
    dtheta0 = np.linalg.solve(model.jacobian(theta0), v_ee)
    s = Simulator(cfg, walls, SimConfig(h=h))
    s.reset(theta0, dtheta0)
    records = impact_records(s, 1)
    assert len(records) == 1
    _, theta_k, v_k, v_free, v_plus, active, impact, P, _ = records[0]
    np.testing.assert_array_equal(impact, [1, 1])
    M = model.M(theta_k)
    H = gap_jacobian(model, walls, theta_k, active)
    A = H.T @ np.linalg.solve(M, H)
    assert abs(A[0, 1]) > 0.05 * np.sqrt(A[0, 0] * A[1, 1])
    v_minus, mu = pre_impact_velocity(M, H, v_k, v_free)
    assert np.all(P - mu > 0)           # every active wall impacts: (4) is then exact
    assert np.abs(v_minus - v_free).max() > 1e-8
    expected = moreau_rule(M, H, v_minus, 0.7)
    np.testing.assert_allclose(v_plus, expected, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(moreau_projection_slsqp(M, H, v_minus),
                               moreau_projection(M, H, v_minus), atol=1e-8)
    check_impact_laws(model, walls, records, expect_min=1)


# ----------------------------------------------------------------------------------------
# penetration of the arm
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("h", [1e-3, 1e-4])
def test_two_link_penetration_is_order_h(h):
    """The falling arm (as in the impact test) never penetrates the floor by more than
    ``0.8 h |ydot|`` at its fastest impact: the linear bound ``(1 - e/2) h |ydot|`` of the
    ball plus a margin for the curvature of the gap in joint space (measured: 0.40 h |ydot|
    at h = 1e-3, 0.59 h |ydot| at h = 1e-4, |ydot| = 1.23 m/s)."""
    cfg = ArmConfig.two_link()
    model = Model(cfg)
    theta0 = np.array([0.9, -1.6])
    dtheta0 = np.linalg.solve(model.jacobian(theta0), [0.3, -1.0])
    s = Simulator(cfg, [Wall.floor(e=0.7)], SimConfig(h=h))
    s.reset(theta0, dtheta0)
    tr = s.run(zero_law(2), round(2.0 / h), record_every=1)
    hits = np.flatnonzero(tr.impact[:, 0])
    assert hits.size >= 4
    # normal velocity before each impact: from the recorded state at the step's start
    speeds = [abs(model.jacobian(tr.theta[k - 1])[1] @ tr.dtheta[k - 1]) for k in hits]
    penetration = -tr.gap.min()
    assert 0.0 < penetration <= 0.8 * h * max(speeds)


# ----------------------------------------------------------------------------------------
# the smooth part of a step
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("cfg", [ArmConfig.two_link(), ArmConfig.three_link(),
                                 ArmConfig(lengths=(0.3, 0.5, 0.2, 0.4),
                                           masses=(1.2, 0.4, 2.0, 0.7),
                                           inertias=(0.1, 0.03, 0.2, 0.05),
                                           com=(0.1, 0.45, 0.05, 0.3))],
                         ids=["two_link", "three_link", "four_link"])
@pytest.mark.parametrize("moreau_theta", [0.5, 1.0, 0.3])
def test_free_step_matches_model(cfg, moreau_theta):
    """Without contact one step is ``v+ = v + h M^{-1} (u - C(theta, v) v - G)`` (Christoffel
    C of :class:`Model`) and ``theta+ = theta + h ((1 - θ) v + θ v+)``."""
    rng = np.random.default_rng(7)
    model = Model(cfg)
    h = 1e-3
    s = Simulator(cfg, [], SimConfig(h=h, moreau_theta=moreau_theta))
    for _ in range(5):
        theta, dtheta, u = (rng.uniform(-3, 3, cfg.n) for _ in range(3))
        s.reset(theta, dtheta)
        s.step(u)
        rhs = u - model.C(theta, dtheta) @ dtheta - model.G(theta)
        v_plus = dtheta + h * np.linalg.solve(model.M(theta), rhs)
        np.testing.assert_allclose(s.report.v_free, v_plus, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s.dtheta, v_plus, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(
            s.theta, theta + h * ((1 - moreau_theta) * dtheta + moreau_theta * v_plus),
            rtol=1e-14, atol=1e-14)
        assert s.t == pytest.approx(h, rel=1e-15)


# ----------------------------------------------------------------------------------------
# free flight: energy
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "cfg, theta0, dtheta0, bound",
    [(ArmConfig.two_link(gravity=False), (0.9, -1.6), (2.0, -3.0), 1e-4),
     (ArmConfig.three_link(gravity=False), (0.3, -1.0, 0.8), (1.5, -2.0, 2.5), 5e-5)],
    ids=["two_link", "three_link"])
def test_free_flight_energy_drift(cfg, theta0, dtheta0, bound):
    """No walls, no gravity, zero torque, θ = 0.5, 10 s at h = 1e-4: the kinetic energy is
    a first integral; the scheme's velocity update is explicit (first order), so T carries
    an O(h) error that grows slowly (linearly) in time. Measured max |T/T0 - 1|:
    3.5e-5 (two-link, T0 = 3.16 J), 1.2e-5 (three-link, T0 = 2.59 J); asserted <= ~3x that.
    At h = 1e-3 the drift is 10x larger (O(h), not a modelling error, which would not
    shrink with h) and the generalised momentum of the unactuated cyclic joint 1,
    ``(M dtheta)_0``, drifts by the same order."""
    model = Model(cfg)

    def drift(h, seconds):
        s = Simulator(cfg, [], SimConfig(h=h, moreau_theta=0.5))
        s.reset(theta0, dtheta0)
        n = round(seconds / h)
        tr = s.run(zero_law(cfg.n), n, record_every=n // 2000)
        T = np.array([model.kinetic_energy(a, b) for a, b in zip(tr.theta, tr.dtheta)])
        p0 = np.array([(model.M(a) @ b)[0] for a, b in zip(tr.theta, tr.dtheta)])
        return np.abs(T / T[0] - 1).max(), np.abs(p0 / p0[0] - 1).max()

    d4, p4 = drift(1e-4, 10.0)
    d3, _ = drift(1e-3, 10.0)
    assert d4 <= bound
    assert p4 <= 2 * bound
    assert 5 < d3 / d4 < 20


# ----------------------------------------------------------------------------------------
# persistent contact
# ----------------------------------------------------------------------------------------
def test_pressed_arm_settles_with_constant_contact_force():
    """A PD law (with gravity compensation) whose target lies 5 cm below the floor presses
    the arm onto it: after an accumulation of impacts the contact persists with no impact
    flags, and ``P/h`` is constant and equals the static force ``lambda`` solving
    ``Kp (theta_ref - theta) + H lambda = 0``, ``gap(theta) = 0`` (measured: 5.405 N,
    relative error < 1e-7, from the ~3e-9 m residual penetration)."""
    cfg = ArmConfig.two_link()
    model = Model(cfg)
    h, kp, kd = 1e-4, 50.0, 10.0
    ref = two_link_ik([0.6, -0.05], cfg)
    s = Simulator(cfg, [Wall.floor(e=0.7)], SimConfig(h=h))
    s.reset(two_link_ik([0.62, 0.08], cfg))
    tr = s.run(PDLaw(kp=kp, kd=kd, theta_ref=tuple(ref)), 40_000, record_every=1)
    hits = tr.t[np.flatnonzero(tr.impact[:, 0])]
    assert hits.size >= 3 and hits[-1] < 2.0
    late = tr.t > 2.0
    assert np.all(tr.impact[late] == 0)
    force = tr.P[late, 0] / h
    assert np.all(force > 0)
    assert force.std() <= 1e-6 * force.mean()

    def equilibrium(x):
        theta, lam = x[:2], x[2]
        H = model.jacobian(theta).T @ np.array([0.0, 1.0])
        return np.concatenate([kp * (ref - theta) + H * lam, [model.fk(theta)[1]]])

    sol = np.concatenate([s.theta, [force[-1]]])
    for _ in range(20):                         # Newton, central-difference Jacobian
        jac = np.column_stack([(equilibrium(sol + d) - equilibrium(sol - d)) / 2e-7
                               for d in 1e-7 * np.eye(3)])
        step = np.linalg.solve(jac, -equilibrium(sol))
        sol = sol + step
        if np.abs(step).max() < 1e-14:
            break
    assert np.abs(equilibrium(sol)).max() < 1e-10
    assert sol[2] > 1.0
    np.testing.assert_allclose(force[-1], sol[2], rtol=1e-6)
    np.testing.assert_allclose(s.theta, sol[:2], atol=1e-6)
    assert np.abs(s.dtheta).max() < 1e-9
    assert abs(s.gaps()[0]) < 1e-8


# ----------------------------------------------------------------------------------------
# consistency of the Python, compiled and batched paths
# ----------------------------------------------------------------------------------------
PRESS_REF = tuple(two_link_ik([0.6, -0.05]))
PRESS_START = tuple(two_link_ik([0.62, 0.08]))
CORNER_WALLS = (Wall.floor(e=0.7), Wall.x_max(0.7, e=0.5))


def test_python_step_equals_compiled_run():
    """``Simulator.step`` with the PD torque computed in Python (gravity compensation with
    ``Model.G`` at the current state) and ``Simulator.run(PDLaw)`` give the same trajectory,
    through impacts and a persistent contact (measured: bit-identical)."""
    cfg = ArmConfig.two_link()
    kp, kd, ref = 50.0, 10.0, np.array(PRESS_REF)
    n = 13_000
    a = Simulator(cfg, [Wall.floor(e=0.7)], SimConfig(h=1e-4))
    a.reset(PRESS_START)
    tr = a.run(PDLaw(kp=kp, kd=kd, theta_ref=PRESS_REF), n, record_every=1)
    assert tr.impact.sum() >= 5
    b = Simulator(cfg, [Wall.floor(e=0.7)], SimConfig(h=1e-4))
    b.reset(PRESS_START)
    theta = np.empty((n + 1, 2))
    P = np.empty(n + 1)
    theta[0] = b.theta
    P[0] = 0.0
    for k in range(n):
        rep = b.step(kp * (ref - b.theta) - kd * b.dtheta + b.model.G(b.theta))
        theta[k + 1] = b.theta
        P[k + 1] = rep.P[0]
    np.testing.assert_allclose(theta, tr.theta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(P, tr.P[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.t, a.t, rtol=1e-15)


@pytest.fixture
def restore_threads():
    n = numba.get_num_threads()
    yield
    numba.set_num_threads(n)


@pytest.mark.parametrize("threads", [1, 2])
def test_batch_run_is_bit_identical_to_independent_simulators(threads, restore_threads):
    B = 5
    cfg = ArmConfig.two_link()
    rng = np.random.default_rng(3)
    theta0 = np.array(PRESS_START) + rng.uniform(-0.05, 0.05, (B, 2))
    refs = np.array(PRESS_REF) + rng.uniform(-0.03, 0.03, (B, 2))
    law = PDLaw(kp=50.0, kd=10.0, theta_ref=PRESS_REF)
    n = 15_000
    before = numba.get_num_threads()
    batch = BatchSimulator(cfg, CORNER_WALLS, SimConfig(h=1e-4), n_systems=B, threads=threads)
    batch.reset(theta0)
    batch.run(law, n, theta_ref=refs)
    assert numba.get_num_threads() == before     # set for the call only, then restored
    for b in range(B):
        s = Simulator(cfg, CORNER_WALLS, SimConfig(h=1e-4))
        s.reset(theta0[b])
        s.run(dataclasses.replace(law, theta_ref=tuple(refs[b])), n)
        np.testing.assert_array_equal(batch.theta[b], s.theta)
        np.testing.assert_array_equal(batch.dtheta[b], s.dtheta)
        np.testing.assert_array_equal(batch.report.P[b], s.report.P)
        np.testing.assert_array_equal(batch.report.contact[b], s.report.contact)
        assert batch.t[b] == s.t
    assert np.sum(batch.report.contact) >= 3     # the runs do end in contact ...
    assert np.ptp(batch.theta[:, 0]) > 1e-3       # ... in different states


@pytest.mark.parametrize("threads", [1, 2])
def test_batch_step_is_bit_identical_to_independent_simulators(threads, restore_threads):
    B = 4
    cfg = ArmConfig.two_link()
    rng = np.random.default_rng(5)
    theta0 = np.array(PRESS_START) + rng.uniform(-0.05, 0.05, (B, 2))
    batch = BatchSimulator(cfg, CORNER_WALLS, SimConfig(h=1e-3), n_systems=B, threads=threads)
    batch.reset(theta0)
    sims = []
    for b in range(B):
        s = Simulator(cfg, CORNER_WALLS, SimConfig(h=1e-3))
        s.reset(theta0[b])
        sims.append(s)
    n_contact = 0
    for _ in range(60):
        U = rng.normal(0.0, 3.0, (B, 2))          # gravity pulls the arm to the floor
        batch.step(U, n_substeps=50)
        for b, s in enumerate(sims):
            for _ in range(50):
                n_contact += int(s.step(U[b]).active.any())
            np.testing.assert_array_equal(batch.theta[b], s.theta)
            np.testing.assert_array_equal(batch.dtheta[b], s.dtheta)
            np.testing.assert_array_equal(batch.report.P[b], s.report.P)
    assert n_contact > 100


# ----------------------------------------------------------------------------------------
# bad input
# ----------------------------------------------------------------------------------------
@pytest.fixture
def arm_sim() -> Simulator:
    s = Simulator(ArmConfig.two_link(), [Wall.floor(e=0.7)], SimConfig(h=1e-4))
    s.reset([0.9, -1.6], [0.3, -0.2])
    s.step([0.5, -0.5])
    return s


def snapshot(s: Simulator):
    return s.theta.copy(), s.dtheta.copy(), s.t


def assert_unchanged(s: Simulator, snap):
    theta, dtheta, t = snap
    assert np.all(np.isfinite(s.theta)) and np.all(np.isfinite(s.dtheta))
    np.testing.assert_array_equal(s.theta, theta)
    np.testing.assert_array_equal(s.dtheta, dtheta)
    assert s.t == t


@pytest.mark.parametrize("u", [[0.0], [0.0, 0.0, 0.0], [[0.0, 0.0]], 1.0, np.zeros((2, 1))])
def test_wrongly_shaped_torque(arm_sim, u):
    snap = snapshot(arm_sim)
    with pytest.raises(ShapeError, match=r"torque u must have shape \(2,\), got shape"):
        arm_sim.step(u)
    assert_unchanged(arm_sim, snap)


@pytest.mark.parametrize("u", [[np.nan, 0.0], [0.0, np.inf], [-np.inf, np.nan]])
def test_non_finite_torque(arm_sim, u):
    snap = snapshot(arm_sim)
    with pytest.raises(NonFiniteError, match=r"torque u is not finite at t = .* Check the"):
        arm_sim.step(np.array(u))
    assert_unchanged(arm_sim, snap)
    arm_sim.step([0.0, 0.0])            # the simulator is still usable
    assert arm_sim.t > snap[2]


def test_nan_torque_never_produces_nan_state():
    """Random torques, a third of them with NaN/inf entries, through impacts: every bad
    step raises and leaves the state as it was; the state is always finite."""
    rng = np.random.default_rng(11)
    s = Simulator(ArmConfig.two_link(), [Wall.floor(e=0.7), Wall.x_max(0.7)],
                  SimConfig(h=1e-3))
    s.reset(PRESS_START)
    bad_steps = 0
    for _ in range(3000):
        u = rng.normal(0.0, 20.0, 2)
        bad = rng.random() < 0.33
        if bad:
            u[rng.integers(2)] = rng.choice([np.nan, np.inf, -np.inf])
            snap = snapshot(s)
            with pytest.raises(NonFiniteError):
                s.step(u)
            assert_unchanged(s, snap)
            bad_steps += 1
        else:
            s.step(u)
        assert np.all(np.isfinite(s.theta)) and np.all(np.isfinite(s.dtheta))
    assert bad_steps > 500


def test_non_finite_torque_from_compiled_law():
    s = Simulator(ArmConfig.two_link(), [Wall.floor(e=0.7)], SimConfig(h=1e-4))
    s.reset([0.9, -1.6])
    snap = snapshot(s)
    with pytest.raises(NonFiniteError, match="torque u is not finite"):
        s.run(PDLaw(kp=1e308, kd=0.0, theta_ref=(-2.0, 2.0)), 10)   # u = inf
    assert_unchanged(s, snap)
    with pytest.raises(NonFiniteError, match=r"PDLaw.theta_ref must be finite"):
        s.run(PDLaw(theta_ref=(0.0, np.nan)), 10)
    with pytest.raises(ConfigError, match=r"PDLaw.kp must be finite and >= 0"):
        s.run(PDLaw(kp=-1.0, theta_ref=(0.0, 0.0)), 10)


def test_overflowing_state_raises_and_keeps_last_finite_state():
    """Huge finite torques blow the velocity up within a few steps: the step that would
    produce inf/NaN raises SimulationError and leaves the last finite state."""
    s = Simulator(ArmConfig.two_link(), [], SimConfig(h=1e-3))
    s.reset([0.9, -1.6])
    for k in range(100):  # noqa: B007 - k is checked after the loop
        snap = snapshot(s)
        try:
            s.step([1e307, -1e307])
        except SimulationError as exc:
            assert "non-finite" in str(exc) or "not positive definite" in str(exc)
            assert_unchanged(s, snap)
            break
    else:
        pytest.fail("the state never overflowed")
    assert k >= 1


def test_failed_step_leaves_contact_state_unchanged():
    """A step that fails (state would overflow) must leave the simulator exactly as before:
    the next valid step equals that of a simulator that never saw the failure."""
    def pressed():
        s = Simulator(ArmConfig.two_link(), [Wall.floor(e=0.7)], SimConfig(h=1e-4))
        s.reset(PRESS_START)
        s.run(PDLaw(kp=50.0, kd=10.0, theta_ref=PRESS_REF), 30_000)   # persistent contact
        return s

    u = np.array([1.0, -2.0])
    control = pressed()
    assert control.report.contact[0] == 1
    s = pressed()
    snap = snapshot(s)
    with pytest.raises(SimulationError, match="non-finite"):
        s.step([1.7e308, -1.7e308])
    assert_unchanged(s, snap)
    rep, rep_control = s.step(u), control.step(u)
    np.testing.assert_array_equal(s.theta, control.theta)
    np.testing.assert_array_equal(rep.P, rep_control.P)
    np.testing.assert_array_equal(rep.impact, rep_control.impact)   # no spurious impact
    np.testing.assert_array_equal(rep.contact, rep_control.contact)


def test_batch_rejects_bad_torques(restore_threads):
    batch = BatchSimulator(ArmConfig.two_link(), [Wall.floor()], n_systems=3)
    batch.reset([0.9, -1.6])
    before = batch.theta.copy()
    with pytest.raises(ShapeError, match=r"u must have shape \(3, 2\), got \(2, 3\)"):
        batch.step(np.zeros((2, 3)))
    U = np.zeros((3, 2))
    U[1, 0] = np.nan
    with pytest.raises(NonFiniteError, match="u contains NaN or inf"):
        batch.step(U)
    np.testing.assert_array_equal(batch.theta, before)


@pytest.mark.parametrize("field", ["lengths", "masses", "inertias"])
@pytest.mark.parametrize("value", [0.0, -0.5, np.nan, np.inf])
def test_arm_config_rejects_non_positive(field, value):
    good = {"lengths": (0.5, 0.5), "masses": (1.0, 1.0), "inertias": (1.0, 1.0)}
    good[field] = (1.0, value)
    with pytest.raises(ConfigError, match=rf"{field}\[1\] must be a finite number > 0, got"):
        ArmConfig(**good)


def test_arm_config_rejects_inconsistent_values():
    with pytest.raises(ConfigError, match=r"masses must have one entry per link \(n = 2\)"):
        ArmConfig(lengths=(0.5, 0.5), masses=(1.0,), inertias=(1.0, 1.0))
    with pytest.raises(ConfigError, match=r"com\[1\] must lie on the link"):
        ArmConfig.two_link(com=(0.25, 0.6))
    with pytest.raises(ConfigError, match=r"g must be a finite number >= 0"):
        ArmConfig.two_link(g=-9.81)
    with pytest.raises(ConfigError, match=r"at least one link"):
        ArmConfig(lengths=(), masses=(), inertias=())


@pytest.mark.parametrize("mass", [0.0, -1.0, np.nan])
def test_point_mass_rejects_bad_mass(mass):
    with pytest.raises(ConfigError, match=r"mass must be a finite number > 0"):
        PointMassConfig(mass=mass)


@pytest.mark.parametrize("e", [-0.1, 1.0 + 1e-12, 2.0, np.nan])
def test_wall_rejects_restitution_outside_unit_interval(e):
    with pytest.raises(ConfigError, match=r"restitution e must be in \[0, 1\], got"):
        Wall.floor(e=e)


def test_wall_accepts_restitution_bounds_and_normalises():
    assert Wall.floor(e=0.0).e == 0.0 and Wall.floor(e=1.0).e == 1.0
    w = Wall(normal=(0.0, 2.0), offset=1.0)
    assert w.normal == (0.0, 1.0) and w.offset == 0.5
    assert w.gap_of_point((3.0, 0.75)) == pytest.approx(0.25)


@pytest.mark.parametrize("normal", [(0.0, 0.0), (1e-15, 0.0), (np.nan, 1.0)])
def test_wall_rejects_zero_normal(normal):
    with pytest.raises(ConfigError, match=r"Wall normal must be a finite non-zero vector"):
        Wall(normal=normal, offset=0.0)


@pytest.mark.parametrize("h", [0.0, -1e-4, np.nan, np.inf])
def test_sim_config_rejects_bad_time_step(h):
    with pytest.raises(ConfigError, match=r"time step h must be a finite number > 0"):
        SimConfig(h=h)


@pytest.mark.parametrize("moreau_theta", [0.0, -0.5, 1.0 + 1e-12, np.nan])
def test_sim_config_rejects_bad_moreau_theta(moreau_theta):
    with pytest.raises(ConfigError, match=r"moreau_theta must be in \(0, 1\], got"):
        SimConfig(moreau_theta=moreau_theta)
    assert SimConfig(moreau_theta=1.0).moreau_theta == 1.0


def test_reset_rejects_penetrating_state():
    s = Simulator(ArmConfig.two_link(), [Wall.floor(y=0.1, e=0.7)], SimConfig())
    s.reset([0.9, -1.0])
    snap = snapshot(s)
    with pytest.raises(PenetrationError, match=r"penetrates floor: gap = -.* expected >= 0"):
        s.reset([0.9, -1.6])              # end effector at y = 0.07 < 0.1
    assert_unchanged(s, snap)
    s2 = Simulator(PointMassConfig(), [Wall.x_max(0.7, name="right")])
    with pytest.raises(PenetrationError, match="penetrates right"):
        s2.reset([0.71, 0.0])
    s2.reset([0.7, 0.0])                  # touching is admissible


def test_stepping_before_reset():
    s = Simulator(ArmConfig.two_link(), [Wall.floor()])
    with pytest.raises(RuntimeError, match=r"call reset\(theta, dtheta\) before stepping"):
        s.step([0.0, 0.0])
    with pytest.raises(RuntimeError, match=r"call reset"):
        s.run(PDLaw(theta_ref=(0.0, 0.0)), 10)


def test_batch_stepping_before_reset():
    batch = BatchSimulator(ArmConfig.two_link(), [Wall.floor(y=0.2)], n_systems=2)
    with pytest.raises(RuntimeError, match=r"call reset"):
        batch.step(np.zeros((2, 2)))


COLD_STEP_SCRIPT = """
import numpy as np
from sim import ArmConfig, SimConfig, Simulator, Wall
s = Simulator(ArmConfig.two_link(), [Wall.floor(e=0.7)], SimConfig(h=1e-4))
s.reset([0.9, -1.6])
s.step(np.zeros(2))
print("stepped", s.t)
"""


@pytest.mark.slow
def test_first_call_step_compiles_with_cold_cache(tmp_path):
    """The documented first use (reset, then step) in a fresh process with an empty numba
    cache (as after a clean install) compiles and runs. Regression test: Simulator.step as
    the first compiled call used to fail to type ``sim.layout.unpack`` under ``_nrt=False``
    (fixed in f42bdc4). Slow: a full cold compile (~30 s)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    res = subprocess.run([sys.executable, "-c", COLD_STEP_SCRIPT],
                         cwd=Path(__file__).resolve().parents[1], env=env,
                         capture_output=True, text=True, timeout=600, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "stepped 0.0001" in res.stdout


def test_simulator_rejects_bad_arguments():
    with pytest.raises(ConfigError, match=r"model must be a sim.Model, an ArmConfig"):
        Simulator("two_link")
    with pytest.raises(ConfigError, match=r"walls\[1\] must be a sim.Wall"):
        Simulator(ArmConfig.two_link(), [Wall.floor(), (0.0, 1.0)])
    with pytest.raises(ConfigError, match=r"config must be a SimConfig"):
        Simulator(ArmConfig.two_link(), [], {"h": 1e-3})
    with pytest.raises(ConfigError, match=r"n_systems must be >= 1"):
        BatchSimulator(ArmConfig.two_link(), n_systems=0)
    s = Simulator(ArmConfig.two_link())
    s.reset([0.0, 0.0])
    with pytest.raises(ConfigError, match=r"law must be a PDLaw"):
        s.run(lambda theta, dtheta: np.zeros(2), 10)
    with pytest.raises(ShapeError, match=r"theta must have shape \(2,\)"):
        s.reset([0.0, 0.0, 0.0])


# ----------------------------------------------------------------------------------------
# meta-test (python-control kwargs_test style)
# ----------------------------------------------------------------------------------------
#: a valid keyword call of every public dataclass of ``sim``
VALID_KWARGS = {
    ArmConfig: {"lengths": (0.5,), "masses": (1.0,), "inertias": (1.0,)},
    PointMassConfig: {"mass": 1.0},
    SimConfig: {"h": 1e-3},
    Wall: {"normal": (0.0, 1.0), "offset": 0.0},
    sim.ContactPoint: {"link": -1, "s": 1.0},
    sim.Constraint: {"index": 0, "wall": 0, "point": sim.ContactPoint.tip(), "link": 1,
                     "s": 1.0, "label": "floor@tip"},
    PDLaw: {"kp": 1.0, "kd": 1.0, "theta_ref": (0.0,)},
    sim.Trajectory: {f.name: np.zeros(1) for f in dataclasses.fields(sim.Trajectory)},
    sim.LCPSolution: {"z": np.zeros(1), "w": np.zeros(1), "residual": 0.0, "method": "small",
                      "iterations": 0},
}
OTHER_CONSTRUCTORS = {
    "ArmConfig.two_link": lambda **kw: ArmConfig.two_link(**kw),
    "ArmConfig.three_link": lambda **kw: ArmConfig.three_link(**kw),
    "Wall.floor": lambda **kw: Wall.floor(**kw),
    "Wall.x_max": lambda **kw: Wall.x_max(0.7, **kw),
    "Wall.x_min": lambda **kw: Wall.x_min(0.0, **kw),
    "Model": lambda **kw: Model(ArmConfig.two_link(), **kw),
    "Simulator": lambda **kw: Simulator(ArmConfig.two_link(), **kw),
    "BatchSimulator": lambda **kw: BatchSimulator(ArmConfig.two_link(), **kw),
}


def public_dataclasses():
    return [getattr(sim, name) for name in sim.__all__
            if inspect.isclass(getattr(sim, name)) and dataclasses.is_dataclass(getattr(sim, name))]


def test_every_public_dataclass_is_covered():
    """A new public config class must be added to :data:`VALID_KWARGS` (and so be tested)."""
    assert set(public_dataclasses()) == set(VALID_KWARGS)


@pytest.mark.parametrize("cls", list(VALID_KWARGS), ids=lambda c: c.__name__)
def test_config_classes_reject_unknown_kwargs(cls):
    cls(**VALID_KWARGS[cls])                      # the table entry is valid ...
    with pytest.raises(TypeError, match="unexpected keyword argument 'bogus'"):
        cls(**VALID_KWARGS[cls], bogus=1)         # ... and a typo is not


@pytest.mark.parametrize("name", list(OTHER_CONSTRUCTORS))
def test_constructors_reject_unknown_kwargs(name):
    make = OTHER_CONSTRUCTORS[name]
    make()
    with pytest.raises(TypeError, match="unexpected keyword argument 'moreau_thetta'"):
        make(moreau_thetta=0.5)


def test_lcp_failure_error_carries_the_residual():
    """A step whose LCP fails raises SimulationError naming the failure, with the residual
    of the last iterate on ``.residual`` (the path is rare: Delassus matrices are SPD)."""
    from sim.integrator import STEP_LCP_FAILED
    from sim.simulator import _raise_status

    with pytest.raises(sim.ImpactLCPError,
                       match=r"impact LCP has no certified solution.*residual.*0\.25") as info:
        _raise_status(STEP_LCP_FAILED, 1.5, 7, 0.25)
    assert isinstance(info.value, SimulationError)
    assert info.value.residual == 0.25 and info.value.step == 7 and info.value.t == 1.5
