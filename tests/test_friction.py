"""Coulomb friction at the walls (issue 17): closed forms, an event-driven reference, the
Painlevé jam, the energy of the impulses, Kane's paradox, and the frictionless limit.

Conventions (sim.friction): the tangent of a wall is ``t = (-n_y, n_x)``, so for the floor
``t = (-1, 0)`` and a body moving along +x has ``ydot_t < 0`` (it slides along -t,
``Slip.SLIP_NEG``, with ``P_t = +mu P_n``). docs/friction.md derives every closed form used
here.
"""

from __future__ import annotations

import hashlib
import math
import re

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sim import (
    ArmConfig,
    BatchSimulator,
    ConfigError,
    Model,
    PDLaw,
    PointMassConfig,
    SimConfig,
    Simulator,
    Slip,
    Wall,
    complementarity_residual,
)
from sim.friction import STATE_ENERGY, STATE_LEMKE, STATE_PLASTIC, STATE_STEPS, tangent

G = 9.81
LAWS = {"ours": SimConfig, "standard": SimConfig.standard_newton}
FLOOR_T = np.array([-1.0, 0.0])
FLOOR_N = np.array([0.0, 1.0])


# ----------------------------------------------------------------------------------------
# configuration
# ----------------------------------------------------------------------------------------
def test_wall_mu_defaults_to_frictionless_and_is_kept():
    assert Wall.floor().mu == 0.0 and Wall(normal=(0, 1), offset=0).mu == 0.0
    assert Wall.floor(mu=0.4).mu == 0.4
    assert Wall.x_max(0.7, mu=1).mu == 1.0 and isinstance(Wall.x_min(0.0, mu=1).mu, float)
    assert Wall((0.0, 2.0), 1.0, 0.7, "w", 0.25).mu == 0.25      # appended positionally


@pytest.mark.parametrize("mu, message", [
    (-0.1, r"friction coefficient mu must be a finite number >= 0, got -0.1 .*mu=0 for a "
           r"frictionless wall"),
    (math.nan, r"friction coefficient mu must be a finite number >= 0, got nan"),
    (math.inf, r"friction coefficient mu must be a finite number >= 0, got inf"),
    ("0.3", r"Wall.mu must be a real number, got str '0.3'. Pass a number, e.g. mu=0.3"),
    (None, r"Wall.mu must be a real number, got NoneType"),
    (True, r"Wall.mu must be a real number, got bool"),
])
def test_wall_rejects_bad_mu(mu, message):
    with pytest.raises(ConfigError, match=message):
        Wall.floor(mu=mu)


def test_tangent_convention():
    np.testing.assert_array_equal(tangent(Wall.floor().normal), FLOOR_T)
    np.testing.assert_array_equal(tangent(Wall.x_max(0.7).normal), [0.0, -1.0])
    assert Slip.NONE == 0 and Slip.STICK == 1 and Slip.SLIP_POS == 2 and Slip.SLIP_NEG == 3


# ----------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------
def point_mass(walls, h, law="ours", gravity=True, mass=1.0):
    return Simulator(PointMassConfig(mass=mass, gravity=gravity), walls, LAWS[law](h=h))


def floor_at_tip(model, theta, **kw):
    """The floor through the tip at ``theta``, 0.1 pm above it: the gap is -1e-13 m (the
    tolerance of reset is 1e-12), so that the wall is in the index set of the first step
    (an exact 0 computed in floating point may come out positive)."""
    return Wall.floor(y=float(model.fk(theta)[1]) + 1e-13, **kw)


def contact_lcp(model, walls, theta_k, v_free, b_n):
    """The textbook (unscaled) frictional LCP of the active ``walls`` at ``theta_k``:
    z = (P_n, beta_+, beta_-, sigma), built from the model alone (independent of the
    kernels' assembly and scaling)."""
    J = model.jacobian(theta_k)
    Minv = np.linalg.inv(model.M(theta_k))
    Hn = np.array([J.T @ np.array(w.normal) for w in walls]).T
    Ht = np.array([J.T @ tangent(w.normal) for w in walls]).T
    p = len(walls)
    mu = np.array([w.mu for w in walls])
    Ann, Ant = Hn.T @ Minv @ Hn, Hn.T @ Minv @ Ht
    Atn, Att = Ht.T @ Minv @ Hn, Ht.T @ Minv @ Ht
    Z, eye = np.zeros((p, p)), np.eye(p)
    A = np.block([[Ann, Ant, -Ant, Z], [Atn, Att, -Att, eye], [-Atn, -Att, Att, eye],
                  [np.diag(mu), -eye, -eye, Z]])
    vt_free = Ht.T @ v_free
    b = np.concatenate([b_n, vt_free, -vt_free, np.zeros(p)])
    return A, b, Hn, Ht


def report_z(rep, idx, Ht, v_new):
    """The LCP unknowns of a step from its report: (P_n, beta_+, beta_-, |ydot_t^{k+1}|)."""
    P, P_t = rep.P[idx], rep.P_t[idx]
    return np.concatenate([P, np.maximum(P_t, 0), np.maximum(-P_t, 0), np.abs(Ht.T @ v_new)])


# ----------------------------------------------------------------------------------------
# 1. sliding on the floor
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("law", ["ours", "standard"])
@pytest.mark.parametrize("h", [1e-3, 1e-4])
def test_point_mass_slides_to_a_stop_at_mu_g(law, h):
    """v(t) = v0 - mu g t until t* = v0 / (mu g), then it sticks; the distance v0^2/(2 mu g)
    is exact up to the last step (trapezoidal rule on a linear v: error <= mu g h^2 / 8)."""
    mu, v0 = 0.4, 1.5
    s = point_mass([Wall.floor(e=0.0, mu=mu)], h, law)
    s.reset([0.0, 0.0], [v0, 0.0])
    t_stop = v0 / (mu * G)
    k = 0
    while True:
        rep = s.step(np.zeros(2))
        k += 1
        if rep.slip[0] == Slip.STICK:
            break
        assert rep.slip[0] == Slip.SLIP_NEG        # moving along +x = along -t
        assert rep.P[0] == pytest.approx(G * h, rel=1e-12)
        assert rep.P_t[0] == pytest.approx(mu * rep.P[0], rel=1e-12)   # along t = -x
        assert s.dtheta[0] == pytest.approx(v0 - mu * G * k * h, abs=1e-12)
        assert abs(s.dtheta[1]) < 1e-12 and abs(s.theta[1]) < 1e-12
    assert abs(k * h - t_stop) <= h
    assert s.theta[0] == pytest.approx(v0 ** 2 / (2 * mu * G), abs=mu * G * h * h / 8 + 1e-12)
    for _ in range(100):                       # at rest: sticks with no tangential load
        rep = s.step(np.zeros(2))
        assert rep.slip[0] == Slip.STICK and rep.P_t[0] == 0.0 and s.dtheta[0] == 0.0


# the two-link arm of the Painlevé test below, dragging its tip along the floor in the
# direction in which friction does not press it into the floor
ARM_THETA0 = np.array([-0.85, -0.65])        # tip at (0.365, -0.874), elbow bent


def _sliding_reference(model, theta0, dtheta0, u, mu):
    """Event-driven reference: the DAE of the tip sliding on the floor under Coulomb
    friction (index reduced: the normal acceleration of the tip is zero), solved with
    DOP853 until the tangential velocity vanishes. Returns (stop time, state at stop);
    checks that the contact force stays positive and the problem regular (no Painlevé)
    up to the stop."""

    def contact(x):
        th, dth = x[:2], x[2:]
        M, J = model.M(th), model.jacobian(th)
        f = u - model.coriolis_vector(th, dth) - model.G(th)
        Hn, Ht = J.T @ FLOOR_N, J.T @ FLOOR_T
        s = np.sign(FLOOR_T @ (J @ dth))
        D = Hn - mu * s * Ht                      # contact force direction per unit P_n
        denom = Hn @ np.linalg.solve(M, D)        # A_nn - mu s A_nt
        lam = -(Hn @ np.linalg.solve(M, f) + FLOOR_N @ (model.jacobian_dot(th, dth) @ dth)) \
            / denom
        return np.linalg.solve(M, f + D * lam), denom, lam

    def rhs(_t, x):
        return np.concatenate([x[2:], contact(x)[0]])

    def tangential_velocity(_t, x):
        return FLOOR_T @ (model.jacobian(x[:2]) @ x[2:])

    tangential_velocity.terminal = True
    sol = solve_ivp(rhs, (0.0, 5.0), np.concatenate([theta0, dtheta0]), method="DOP853",
                    rtol=1e-12, atol=1e-12, events=tangential_velocity, dense_output=True)
    t_stop = sol.t_events[0][0]
    for t in np.linspace(0.0, t_stop, 50):
        _, denom, lam = contact(sol.sol(t))
        assert denom > 0.0 and lam > 0.0          # regular, and the contact stays closed
    return t_stop, sol.y_events[0][0]


@pytest.mark.parametrize("smooth_scheme", ["explicit", "theta"])
def test_two_link_tip_slides_to_a_stop_like_the_event_driven_reference(smooth_scheme):
    """The tip pressed on the floor by a constant torque, sliding at 0.4 m/s towards the
    base: stop time within h and tip position at the stop converging with order 1 (with the
    θ-method the impulses enter through W^{-1}, W not symmetric)."""
    model = Model(ArmConfig.two_link())
    mu = 0.3
    J0 = model.jacobian(ARM_THETA0)
    u = J0.T @ np.array([0.0, -10.0])            # presses the tip down with 10 N at t = 0
    dtheta0 = np.linalg.solve(J0, [-0.4, 0.0])
    t_stop, x_stop = _sliding_reference(model, ARM_THETA0, dtheta0, u, mu)
    floor = floor_at_tip(model, ARM_THETA0, e=0.0, mu=mu)
    errors = []
    for h in (1e-3, 1e-4):
        s = Simulator(model, [floor], SimConfig(h=h, smooth_scheme=smooth_scheme))
        s.reset(ARM_THETA0, dtheta0)
        k = 0
        while True:
            rep = s.step(u)
            k += 1
            if rep.slip[0] == Slip.STICK:
                break
            assert rep.slip[0] == Slip.SLIP_POS       # tip along -x = along +t
            assert rep.P_t[0] == pytest.approx(-mu * rep.P[0], rel=1e-12)
        assert abs(k * h - t_stop) <= 2 * h
        assert abs(s.gaps()[0]) < 1e-11
        errors.append(np.abs(model.fk(s.theta) - model.fk(x_stop[:2])).max())
    assert errors[0] < 3e-4 and errors[1] < 3e-5
    assert errors[0] / errors[1] > 7.0                    # first order in h


# ----------------------------------------------------------------------------------------
# 2. incline
# ----------------------------------------------------------------------------------------
def _incline(alpha):
    """The half-plane above the line through the origin at angle alpha (rising along +x);
    its tangent t = (-cos a, -sin a) points down the slope."""
    return Wall(normal=(-math.sin(alpha), math.cos(alpha)), offset=0.0, e=0.0, name="slope")


@pytest.mark.parametrize("law", ["ours", "standard"])
@pytest.mark.parametrize("alpha, mu", [(0.3, 0.5), (0.45, 0.5), (0.5, 0.3), (0.7, 0.5),
                                       (1.0, 0.2)])
def test_incline_sticks_iff_tan_alpha_le_mu_else_slides_at_the_closed_form(alpha, mu, law):
    h, T = 1e-3, 0.5
    wall = _incline(alpha)
    wall = Wall(wall.normal, wall.offset, 0.0, "slope", mu)
    s = point_mass([wall], h, law)
    s.reset([0.0, 0.0])
    down = tangent(wall.normal)
    np.testing.assert_allclose(down, [-math.cos(alpha), -math.sin(alpha)], atol=1e-15)
    n_steps = round(T / h)
    for _ in range(n_steps):
        rep = s.step(np.zeros(2))
    dist = float(down @ s.theta)
    if math.tan(alpha) <= mu:
        assert rep.slip[0] == Slip.STICK
        assert abs(dist) < 1e-12 and np.abs(s.dtheta).max() < 1e-12
        assert rep.P_t[0] == pytest.approx(-G * math.sin(alpha) * h, rel=1e-9)  # up-slope
        assert abs(rep.P_t[0]) <= mu * rep.P[0]
    else:
        # exact with the hold band of "ours"; the standard index set g + (h/2) gdot <= 0
        # drops the contact for a step now and then (g is round-off): a step of free flight,
        # as without friction
        a = G * (math.sin(alpha) - mu * math.cos(alpha))
        rel = 1e-9 if law == "ours" else 1e-4
        assert rep.slip[0] == Slip.SLIP_POS
        assert dist == pytest.approx(0.5 * a * T ** 2, rel=rel)
        assert float(down @ s.dtheta) == pytest.approx(a * T, rel=rel)
        assert rep.P_t[0] == pytest.approx(-mu * rep.P[0], rel=1e-12)
    assert abs(s.gaps()[0]) < (1e-12 if law == "ours" else 2 * G * h * h)  # one dropped step


def test_incline_at_the_threshold_does_not_move():
    """tan alpha = mu: sticking and sliding give the same (zero) acceleration."""
    alpha = 0.55
    w = _incline(alpha)
    s = point_mass([Wall(w.normal, 0.0, 0.0, "slope", math.tan(alpha))], 1e-3)
    s.reset([0.0, 0.0])
    for _ in range(500):
        s.step(np.zeros(2))
    assert np.abs(s.dtheta).max() < 1e-12 and np.abs(s.theta).max() < 1e-12


# ----------------------------------------------------------------------------------------
# 3. oblique impact
# ----------------------------------------------------------------------------------------
def _oblique_impact(vx, vy, e, mu, law="ours"):
    """A point mass (no gravity) at the floor moving with (vx, vy), vy < 0: one step."""
    s = point_mass([Wall.floor(e=e, mu=mu)], 1e-4, law, gravity=False)
    s.reset([0.0, 0.0], [vx, vy])
    rep = s.step(np.zeros(2))
    return s, rep


@pytest.mark.parametrize("law", ["ours", "standard"])
@pytest.mark.parametrize("vx, vy, e, mu", [
    (2.0, -1.0, 0.5, 0.3),       # |vx| > mu (1 + e) |vy| = 0.45: keeps sliding
    (-2.0, -1.0, 0.8, 0.5),      # 0.9: keeps sliding, the other way
    (0.3, -1.0, 0.5, 0.3),       # 0.3 < 0.45: sticks
    (-0.2, -2.0, 0.0, 0.2),      # 0.2 < 0.4: sticks
])
def test_oblique_impact_of_a_point_mass(vx, vy, e, mu, law):
    s, rep = _oblique_impact(vx, vy, e, mu, law)
    assert rep.impact[0] == 1
    assert s.dtheta[1] == pytest.approx(-e * vy, rel=1e-12)               # Newton
    assert rep.P[0] == pytest.approx((1 + e) * abs(vy), rel=1e-12)
    bound = mu * (1 + e) * abs(vy)
    if abs(vx) > bound:
        assert s.dtheta[0] == pytest.approx(vx - math.copysign(bound, vx), rel=1e-12)
        assert rep.slip[0] == (Slip.SLIP_NEG if vx > 0 else Slip.SLIP_POS)
        assert rep.P_t[0] == pytest.approx(math.copysign(mu * rep.P[0], vx), rel=1e-12)
    else:
        assert abs(s.dtheta[0]) < 1e-14
        assert rep.slip[0] == Slip.STICK
        assert rep.P_t[0] == pytest.approx(vx, rel=1e-12)    # stops vx: P_t = m vx on -x
        assert abs(rep.P_t[0]) <= mu * rep.P[0]


def test_oblique_impact_at_the_threshold_stops_exactly():
    e, mu, vy = 0.5, 0.4, -1.0
    bound = mu * (1 + e) * abs(vy)
    for vx, slip in ((bound, None), (bound * (1 + 1e-6), Slip.SLIP_NEG),
                     (bound * (1 - 1e-6), Slip.STICK)):
        s, rep = _oblique_impact(vx, vy, e, mu)
        assert s.dtheta[0] == pytest.approx(max(vx - bound, 0.0), abs=1e-14)
        assert slip is None or rep.slip[0] == slip


# ----------------------------------------------------------------------------------------
# 4. Painlevé: the two-link arm dragging its tip along the floor
# ----------------------------------------------------------------------------------------
def _delassus(model, theta):
    """(A_nn, A_nt, A_tt) of the tip on the floor: H^T M^{-1} H with H = J^T n, J^T t."""
    J = model.jacobian(theta)
    L = J @ np.linalg.solve(model.M(theta), J.T)
    return FLOOR_N @ L @ FLOOR_N, FLOOR_N @ L @ FLOOR_T, FLOOR_T @ L @ FLOOR_T


def test_painleve_critical_mu_of_the_dragged_arm():
    """Sliding with s = sign(ydot_t), the friction force is P_t = -mu s P_n, and the normal
    contact acceleration is a_n = a_n^free + (A_nn - mu s A_nt) lambda_n: its dependence on
    the contact force changes sign at mu_c = A_nn / (s A_nt) when s A_nt > 0. Above mu_c a
    push into the floor (a_n^free < 0) has no sliding solution (lambda_n < 0) and a
    separating one has two (lambda_n = 0 and lambda_n > 0)."""
    model = Model(ArmConfig.two_link())
    A_nn, A_nt, A_tt = _delassus(model, ARM_THETA0)
    assert A_nn > 0 and A_tt > 0 and A_nn * A_tt - A_nt ** 2 > 0
    assert A_nt < 0                   # s A_nt > 0 for s = -1: the tip moving along +x
    mu_c = A_nn / abs(A_nt)
    assert 0.8 < mu_c < 0.9           # 0.0832 / 0.0990 = 0.840
    assert A_nn - 1.2 * mu_c * (-1) * A_nt < 0 < A_nn - 0.8 * mu_c * (-1) * A_nt


@pytest.mark.parametrize("factor, jams", [(0.8, False), (1.2, True), (2.0, True)])
def test_painleve_step_jams_above_the_critical_mu(factor, jams):
    """The tip dragged along +x (away from the base) at 0.5 m/s, gravity pushing it into
    the floor. Below mu_c the step slides with an impulse of O(h); above it no sliding
    answer exists and the impulse-velocity step (Stewart 1998) stops the tip at once
    (a jam, ydot_t = 0) with an impulse of O(1), certified."""
    model = Model(ArmConfig.two_link())
    A_nn, A_nt, A_tt = _delassus(model, ARM_THETA0)
    mu = factor * A_nn / abs(A_nt)
    J0 = model.jacobian(ARM_THETA0)
    dtheta0 = np.linalg.solve(J0, [0.5, 0.0])
    floor = floor_at_tip(model, ARM_THETA0, e=0.0, mu=mu)
    h = 1e-4
    s = Simulator(model, [floor], SimConfig.standard_newton(h=h))
    s.reset(ARM_THETA0, dtheta0)
    rep = s.step(np.zeros(2))
    assert rep.active[0] == 1
    Jk = model.jacobian(ARM_THETA0)
    b_n = FLOOR_N @ (Jk @ rep.v_free)
    assert b_n < 0                                  # the free motion enters the floor
    A, b, Hn, Ht = contact_lcp(model, [floor], ARM_THETA0, rep.v_free, np.array([b_n]))
    z = report_z(rep, [0], Ht, s.dtheta)
    assert complementarity_residual(A, b, z) <= 1e-10
    vt_new = FLOOR_T @ (Jk @ s.dtheta)
    if jams:
        assert rep.slip[0] == Slip.STICK and abs(vt_new) < 1e-12
        # the jam impulse solves [A_nn A_nt; A_tn A_tt] (P_n, P_t) = -(b_n, ydot_t^free)
        P_jam = -np.linalg.solve([[A_nn, A_nt], [A_nt, A_tt]],
                                 [b_n, FLOOR_T @ (Jk @ rep.v_free)])
        np.testing.assert_allclose([rep.P[0], rep.P_t[0]], P_jam, rtol=1e-9)
        assert rep.P[0] > 1000 * h * 9.81 * 2      # impulsive: O(1), not O(h m g)
        assert abs(rep.P_t[0]) <= mu * rep.P[0]
    else:
        assert rep.slip[0] == Slip.SLIP_NEG and vt_new < 0
        assert rep.P[0] < 10 * h * 9.81 * 2       # O(h)
        assert rep.P_t[0] == pytest.approx(mu * rep.P[0], rel=1e-12)


# ----------------------------------------------------------------------------------------
# 5. energy of the impulses; Kane's paradox
# ----------------------------------------------------------------------------------------
def _impulse_work_per_step(s, model, walls, n_steps, torque):
    """For every step (torque ``torque(k)``): (work of the contact impulses computed from
    the report, the kinetic-energy change 1/2 v+^T M v+ - 1/2 v_free^T M v_free, the kinetic
    energy of v_free)."""
    out = []
    for k in range(n_steps):
        theta_k = s.theta.copy()
        rep = s.step(torque(k))
        M, J = model.M(theta_k), model.jacobian(theta_k)
        v_free, v_new = rep.v_free.copy(), s.dtheta.copy()
        r = np.zeros(model.n)
        for i, w in enumerate(walls):
            r += J.T @ (np.array(w.normal) * rep.P[i] + tangent(w.normal) * rep.P_t[i])
        work = r @ (v_new + v_free) / 2
        dke = 0.5 * v_new @ M @ v_new - 0.5 * v_free @ M @ v_free
        out.append((work, dke, 0.5 * v_free @ M @ v_free))
    return np.array(out)


@pytest.mark.parametrize("law", ["ours", "standard"])
def test_impulse_work_is_the_kinetic_energy_change_and_dissipates_for_e_0(law):
    """The arm thrown about by a varying torque between the floor and a wall, both with
    friction (impacts, sliding both ways, sticking, on each wall):
    W = 1/2 v+^T M v+ - 1/2 v_free^T M v_free at every step, and W <= 0 with e = 0
    (P_n ydot_n+ <= 0 and P_t ydot_t+ = -sigma mu P_n <= 0)."""
    model = Model(ArmConfig.two_link())
    walls = [Wall.floor(y=-0.8, e=0.0, mu=0.6), Wall.x_max(0.55, e=0.0, mu=0.3)]
    s = Simulator(model, walls, LAWS[law](h=1e-3))
    s.reset([-0.5, -0.9], [-1.0, 2.5])

    def torque(k):
        t = k * 1e-3
        return np.array([12.0 * math.sin(5 * t), 6.0 * math.cos(7 * t) + 1.0])

    res = _impulse_work_per_step(s, model, walls, 2000, torque)
    work, dke, ke = res.T
    assert np.count_nonzero(work != 0.0) > 300
    np.testing.assert_allclose(work, dke, rtol=1e-9, atol=1e-12 * max(ke.max(), 1.0))
    assert np.all(dke <= 1e-12 * np.maximum(ke, 1e-3))


KANE_THETA = np.array([-1.08, 0.43])           # two-link arm, tip at (0.634, -0.744)


def _kane_step(e, mu):
    model = Model(ArmConfig.two_link(gravity=False))
    J = model.jacobian(KANE_THETA)
    dtheta = np.linalg.solve(J, [-1.5, -1.4])      # the tip strikes the floor obliquely
    floor = floor_at_tip(model, KANE_THETA, e=e, mu=mu)
    s = Simulator(model, [floor], SimConfig.standard_newton(h=1e-4))
    s.reset(KANE_THETA, dtheta)
    (work, dke, ke), = _impulse_work_per_step(s, model, [floor], 1, lambda k: np.zeros(2))
    return s, s.report, J, dke / ke


def test_kanes_paradox_newton_restitution_with_coulomb_friction_creates_energy():
    """Kane & Levinson's double pendulum striking a rough surface: with Newton's kinematic
    restitution and Coulomb friction the impact can increase the kinetic energy. Here the
    tip slides along +t at impact (ydot_t^- = 1.5 m/s) and along -t after it: the slip
    reversed while the friction impulse kept its direction, and the normal impulse that
    Newton's law needs to reach ydot_n^+ = -e ydot_n^- grows with the friction. A property
    of the impact law (docs/friction.md), not of the solver: the same state loses energy
    with mu = 0 or e = 0."""
    s, rep, J, gain = _kane_step(e=0.5, mu=0.5)
    assert gain > 0.05                                   # +5.7 % kinetic energy
    assert rep.slip[0] == Slip.SLIP_NEG
    assert FLOOR_T @ (J @ np.linalg.solve(J, [-1.5, -1.4])) > 0 > FLOOR_T @ (J @ s.dtheta)
    assert FLOOR_N @ (J @ s.dtheta) == pytest.approx(0.7, rel=1e-12)     # -e ydot_n^-
    assert _kane_step(e=0.9, mu=0.5)[3] > gain
    assert _kane_step(e=0.5, mu=0.0)[3] < 0
    assert _kane_step(e=0.0, mu=0.5)[3] < 0


# ----------------------------------------------------------------------------------------
# the step's answers are certified: random contacts, one and two walls
# ----------------------------------------------------------------------------------------
def test_random_frictional_impacts_are_solutions_of_the_textbook_lcp():
    """Random postures with the tip on the floor (and half of the time in a corner with
    the wall x <= x_tip), random velocities, torques, e and mu: every step is a solution of
    the LCP rebuilt from the model, with Newton's law, or with the plastic law for the steps
    that fell back to it (self-locking corners, see the next test)."""
    rng = np.random.default_rng(17)
    model = Model(ArmConfig.two_link())
    checked = {1: 0, 2: 0}
    plastic = []                   # mu_1 mu_2 of the steps that fell back
    lemke = 0                      # steps solved by Lemke's method
    for _ in range(300):
        theta = np.array([rng.uniform(-2.6, -0.4), rng.uniform(-2.6, 2.6)])
        J = model.jacobian(theta)
        if abs(np.linalg.det(J)) < 0.05:
            continue
        p = model.fk(theta)
        walls = [Wall.floor(y=float(p[1]), e=rng.uniform(0, 1), mu=rng.uniform(0, 2))]
        if rng.uniform() < 0.5:
            walls.append(Wall.x_max(float(p[0]), e=rng.uniform(0, 1), mu=rng.uniform(0, 2)))
        s = Simulator(model, walls, SimConfig.standard_newton(h=1e-4))
        s.reset(theta, rng.normal(0, 3, 2))
        rep = s.step(rng.normal(0, 5, 2))
        act = np.flatnonzero(rep.active)
        if act.size == 0:
            continue
        aw = [walls[i] for i in act]
        y_free = np.array([np.array(walls[i].normal) @ (J @ rep.v_free) for i in act])
        b_n = y_free + np.array([walls[i].e * rep.ydot_pre[i] for i in act])
        if s._view("fr_state")[STATE_PLASTIC]:
            b_n = np.maximum(b_n, y_free)
            assert act.size == 2                   # only corners lock
            plastic.append(walls[0].mu * walls[1].mu)
        A, b, Hn, Ht = contact_lcp(model, aw, theta, rep.v_free, b_n)
        z = report_z(rep, act, Ht, s.dtheta)
        assert complementarity_residual(A, b, z) <= 1e-10, (theta, walls)
        for i in act:
            if walls[i].mu > 0 and rep.P[i] > 0:
                assert rep.slip[i] != Slip.NONE
                assert abs(rep.P_t[i]) <= walls[i].mu * rep.P[i] * (1 + 1e-12)
        checked[act.size] += 1
        lemke += int(s._view("fr_state")[STATE_LEMKE] > 0)
    assert checked[1] > 50 and checked[2] > 30 and lemke > 20, (checked, lemke)
    assert 0 < len(plastic) < checked[2] and min(plastic) >= 1.0, plastic


def test_self_locking_corner_with_restitution_falls_back_to_the_plastic_law():
    """The tip struck into the corner of the floor and the wall x <= x_tip, restitution
    on both, mu_1 mu_2 > 1: t_floor = n_wall and t_wall = -n_floor, so each friction
    impulse acts along the other wall's normal, and Newton's law with Coulomb friction has
    no solution (no complementary basis; the LCP is feasible). The step falls back to the
    plastic law (e = 0 always has a solution) and advances, certified; with mu_1 mu_2 < 1,
    or without restitution on one wall, it does not need to."""
    model = Model(ArmConfig.two_link())
    theta = np.array([-2.06120789, -1.47867422])
    dtheta = np.array([0.9190001, -0.79416662])
    p = model.fk(theta)
    J = model.jacobian(theta)
    for (e1, e2, mu1, mu2), falls_back in (((0.68, 0.11, 1.38, 1.06), True),
                                           ((0.68, 0.11, 0.9, 1.0), False),
                                           ((0.68, 0.0, 1.38, 1.06), False)):
        walls = [Wall.floor(y=float(p[1]) + 1e-13, e=e1, mu=mu1),
                 Wall.x_max(float(p[0]) - 1e-13, e=e2, mu=mu2)]
        s = Simulator(model, walls, SimConfig.standard_newton(h=1e-4))
        s.reset(theta, dtheta)
        u = np.array([-3.0, 2.0])
        rep = s.step(u)
        assert rep.active.tolist() == [1, 1]
        assert bool(s._view("fr_state")[STATE_PLASTIC]) == falls_back
        y_free = np.array([np.array(w.normal) @ (J @ rep.v_free) for w in walls])
        b_n = y_free + np.array([w.e for w in walls]) * rep.ydot_pre
        if falls_back:
            A, b, Hn, Ht = contact_lcp(model, walls, theta, rep.v_free, b_n)
            assert complementarity_residual(A, b, report_z(rep, [0, 1], Ht, s.dtheta)) > 1e-3
            b_n = np.maximum(b_n, y_free)
        A, b, Hn, Ht = contact_lcp(model, walls, theta, rep.v_free, b_n)
        assert complementarity_residual(A, b, report_z(rep, [0, 1], Ht, s.dtheta)) <= 1e-10


# ----------------------------------------------------------------------------------------
# report semantics, batch, θ-method
# ----------------------------------------------------------------------------------------
def test_report_clears_after_the_frictional_contact_ends():
    s = point_mass([Wall.floor(e=0.0, mu=0.5)], 1e-3)
    s.reset([0.0, 0.0], [1.0, 0.0])
    rep = s.step(np.zeros(2))
    assert rep.P_t[0] > 0 and rep.slip[0] == Slip.SLIP_NEG
    for _ in range(5):                                  # lift off with a 30 N push up
        rep = s.step(np.array([0.0, 30.0]))
    assert rep.active[0] == 0 and rep.P_t[0] == 0.0 and rep.slip[0] == Slip.NONE


def test_batch_with_friction_is_bitwise_the_single_simulator():
    """BatchSimulator.run (parallel rows) against Simulator.run, PD targets pressed into
    the floor, the wall and the corner, mu on both walls."""
    arm = ArmConfig.two_link()
    walls = [Wall.floor(e=0.5, mu=0.6), Wall.x_max(0.7, e=0.7, mu=0.3)]
    refs = np.array([[0.6, -1.3], [0.75, -1.45], [0.7, -1.2]])
    b = BatchSimulator(arm, walls, SimConfig(h=1e-4), n_systems=3, threads=2)
    b.reset([1.1, -1.9])
    singles = [Simulator(arm, walls, SimConfig(h=1e-4)) for _ in range(3)]
    for sim_ in singles:
        sim_.reset([1.1, -1.9])
    law = PDLaw(kp=50.0, kd=10.0, theta_ref=(1.1, -1.9))
    for _ in range(3):
        b.run(law, 2000, theta_ref=refs)
        for j, sim_ in enumerate(singles):
            sim_.run(PDLaw(kp=50.0, kd=10.0, theta_ref=tuple(refs[j])), 2000)
            np.testing.assert_array_equal(b.theta[j], sim_.theta)
            np.testing.assert_array_equal(b.report.P_t[j], sim_.report.P_t)
            np.testing.assert_array_equal(b.report.slip[j], sim_.report.slip)
    assert min(sim_._view("fr_state")[STATE_STEPS] for sim_ in singles) > 200


def test_theta_method_slides_the_point_mass_at_the_same_closed_form():
    """For a point mass W = M (no C, constant G): the θ-method gives the same answer."""
    mu, v0, h = 0.4, 1.0, 1e-3
    s = Simulator(PointMassConfig(), [Wall.floor(e=0.0, mu=mu)],
                  SimConfig(h=h, smooth_scheme="theta"))
    s.reset([0.0, 0.0], [v0, 0.0])
    for k in range(1, 101):
        s.step(np.zeros(2))
        assert s.dtheta[0] == pytest.approx(v0 - mu * G * k * h, abs=1e-12)


def test_pd_with_friction_on_two_walls_in_the_corner():
    """The tip starts in the corner of the floor and the wall x <= 0.7, mu = 0.5 on both,
    pressed by a PD target beyond the corner, lifted and pressed again: contacts with one
    wall and with both (the general path: the guessed modes, a rank-deficient system in
    the corner), no failure."""
    s = Simulator(ArmConfig.two_link(), [Wall.floor(e=0.7, mu=0.5),
                                         Wall.x_max(0.7, e=0.7, mu=0.5)], SimConfig(h=1e-4))
    s.reset(CORNER_THETA)
    in_contact = np.zeros(3, int)                # steps with 0, 1, 2 walls carrying force
    for ref in (BEYOND_CORNER_THETA, (1.1, -1.9), BEYOND_CORNER_THETA):
        tr = s.run(PDLaw(kp=50.0, kd=10.0, theta_ref=ref), 6000, record_every=1)
        assert np.all(np.isfinite(tr.theta))
        in_contact += np.bincount((tr.P[1:] > 0).sum(axis=1), minlength=3)
    assert in_contact[1] > 1000 and in_contact[2] > 1000, in_contact
    assert s._view("fr_state")[STATE_STEPS] > 5000       # frictional LCPs solved


CORNER_THETA = (0.795398833012995, -1.5907976631688472)  # tip 1 nm inside the corner
BEYOND_CORNER_THETA = (0.65364551, -1.44042735)  # tip at (0.75, -0.05)


_UNLOADED_CHILD = """
import numpy as np
import sim.friction as F
from sim import PointMassConfig, SimConfig, SimulationError, Simulator, Wall
s = Simulator(PointMassConfig(), [Wall.floor(e=0.0)], SimConfig(h=1e-3))
s.reset([0.0, 0.0], [1.0, 0.0])
s.step(np.zeros(2))
assert not F.FRICTION_ENTRY.loaded                # frictionless: nothing loaded
s._view("mu")[:] = 0.5                            # friction behind the simulator's back
try:
    s.step(np.zeros(2))
except SimulationError as exc:
    assert "frictional kernels are not loaded in this process" in str(exc), exc
    print("refused")
"""


def test_frictionless_processes_never_load_the_frictional_kernels():
    """The frictional kernels are loaded only when a simulator with a wall of mu > 0 is
    built (sim.friction.load_friction_kernels); a frictional contact in buffers that did
    not go through that (copied from another process) fails with a clear error instead of
    calling through an unset pointer."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    env = dict(os.environ, PYTHONPATH=str(root))
    out = subprocess.run([sys.executable, "-c", _UNLOADED_CHILD], cwd=root, env=env,
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0 and out.stdout.strip() == "refused", out.stderr[-2000:]


# ----------------------------------------------------------------------------------------
# 6. the frictionless limit
# ----------------------------------------------------------------------------------------
def frictionless_runs(mu=0.0):
    """Recorded runs of the simulator (PD loops with impacts and sliding contacts on one
    and two walls, both impact laws, the θ-method, Python-level steps of a bouncing ball,
    a batch): name -> arrays. ``mu`` on every wall."""
    out = {}
    two, three = ArmConfig.two_link(), ArmConfig.three_link()
    th2 = (1.1, -1.9)
    cases = {
        "floor_ours": (two, [Wall.floor(e=0.7, mu=mu)], SimConfig(h=1e-4), th2,
                       (0.85, -1.9), (1.1, -1.9)),
        "corner_ours": (two, [Wall.floor(e=0.7, mu=mu), Wall.x_max(0.7, e=0.7, mu=mu)],
                        SimConfig(h=1e-4), th2, (0.6, -1.3), (1.1, -1.9)),
        "corner_standard": (two, [Wall.floor(e=0.5, mu=mu), Wall.x_max(0.7, e=0.9, mu=mu)],
                            SimConfig.standard_newton(h=1e-4), th2, (0.6, -1.3),
                            (1.1, -1.9)),
        "corner3_theta": (three, [Wall.floor(e=0.7, mu=mu), Wall.x_max(0.7, e=0.7, mu=mu)],
                          SimConfig(h=1e-4, smooth_scheme="theta"), (1.3, -1.4, -0.6),
                          (0.7, -1.0, -0.6), (1.3, -1.4, -0.6)),
    }
    for name, (arm, walls, cfg, th0, press, lift) in cases.items():
        s = Simulator(arm, walls, cfg)
        s.reset(th0)
        parts = []
        for ref, n in ((press, 6000), (lift, 2000), (press, 6000)):
            tr = s.run(PDLaw(kp=50.0, kd=10.0, theta_ref=ref), n, record_every=1)
            parts.append((tr.theta, tr.dtheta, tr.P, tr.gap, tr.impact))
        out[name] = tuple(np.concatenate([p[k] for p in parts]) for k in range(5))
    s = Simulator(PointMassConfig(), [Wall.floor(e=0.8, mu=mu)], SimConfig(h=1e-3))
    s.reset([0.0, 0.5], [0.3, 0.0])
    rows = []
    for _ in range(1500):
        r = s.step(np.zeros(2))
        rows.append(np.concatenate([s.theta, s.dtheta, r.P, r.gap, r.gap_dot, r.v_free,
                                    r.ydot_pre, r.active, r.impact, r.contact]))
    out["ball_steps"] = (np.array(rows),)
    b = BatchSimulator(two, [Wall.floor(e=0.7, mu=mu), Wall.x_max(0.7, e=0.7, mu=mu)],
                       SimConfig(h=1e-4), n_systems=3, threads=1)
    b.reset(np.array([[1.1, -1.9], [1.0, -1.9], [1.2, -2.0]]))
    U = np.array([[-2.0, 1.0], [-1.0, -1.0], [3.0, 2.0]])
    rows = []
    for _ in range(40):
        rep = b.step(U, n_substeps=50)
        rows.append(np.concatenate([b.theta.ravel(), b.dtheta.ravel(), rep.P.ravel()]))
    out["batch_hold"] = (np.array(rows),)
    return out


def _digest(arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


#: sha256 of frictionless_runs() written by main at 191d4fc, before friction existed
FRICTIONLESS_DIGESTS = {
    "floor_ours": "99a7ebe8a7310864ab82b3bf9ad7f49fd07eb030f018d9a21ebf2fcb36f53f81",
    "corner_ours": "eb4a759105783233f7476400249ae1f125778a79a6c8c13c8f4dc90590dd0b06",
    "corner_standard": "4fe8329410cc9e3da1a5384f5fd10589585d10637412cad9be8633b9d2c63c15",
    "corner3_theta": "f545a1fca3a30c976663069925ae3db4a90991648872e8355c645388171f6db8",
    "ball_steps": "7a1a61e54d7b669c45db9c5f221bde8a62a35a21c2f1c4d4dc9d596e8c799450",
    "batch_hold": "f6979cb160d2a741fd192f523838a84b9559e35e9db37615bdd85a142ea1845b",
}


@pytest.fixture(scope="module")
def mu0_runs():
    return frictionless_runs(0.0)


def test_mu_0_is_bitwise_the_code_before_friction(mu0_runs):
    assert {k: _digest(v) for k, v in mu0_runs.items()} == FRICTIONLESS_DIGESTS


def test_tiny_mu_is_continuous_with_frictionless(mu0_runs):
    """At mu = 1e-9 the recorded runs differ from mu = 0 by O(mu): the deviation is 10x
    smaller at mu = 1e-10. (Over 1.4 s of pressed contacts the friction force mu lambda
    accumulates: 2.6e-9 rad on the floor, 5e-7 in the corner at mu = 1e-9; one step stays
    within 1e-9, next test.)"""
    dev = {}
    for mu in (1e-9, 1e-10):
        runs = frictionless_runs(mu)
        dev[mu] = {k: max(float(np.abs(a - b).max()) for a, b in zip(runs[k], ref))
                   for k, ref in mu0_runs.items()}
    for name in mu0_runs:
        assert 0 < dev[1e-9][name] < 1e-6, (name, dev)
        assert dev[1e-9][name] / dev[1e-10][name] == pytest.approx(10.0, rel=0.05), name


def test_tiny_mu_step_is_within_1e_9_of_frictionless():
    """One step from the same state (random postures of the arm with its tip on the floor
    and in a corner, random velocities, torques, e): mu = 1e-9 vs mu = 0."""
    rng = np.random.default_rng(9)
    model = Model(ArmConfig.two_link())
    n_checked = 0
    for _ in range(100):
        theta = np.array([rng.uniform(-2.6, -0.4), rng.uniform(-2.6, 2.6)])
        if abs(np.linalg.det(model.jacobian(theta))) < 0.05:
            continue
        p = model.fk(theta)
        e = rng.uniform(0, 1, 2)
        dtheta, u = rng.normal(0, 3, 2), rng.normal(0, 5, 2)
        x_wall = float(p[0]) + 0.05 * rng.integers(0, 2)      # a corner, or the floor alone
        out = []
        for mu in (0.0, 1e-9):
            walls = [Wall.floor(y=float(p[1]), e=e[0], mu=mu), Wall.x_max(x_wall, e=e[1], mu=mu)]
            for law in LAWS.values():
                s = Simulator(model, walls, law(h=1e-4))
                s.reset(theta, dtheta)
                rep = s.step(u)
                out.append(np.concatenate([s.theta, s.dtheta, rep.P]))
        n_checked += int(np.any(out[0][4:] > 0))
        # the friction impulse mu P changes the normal impulse by about mu P |A_nt| / A_nn
        # and the velocity by mu P |A|: within 1e-9 for impulses below 1/3 N s, relative
        # 3e-9 above (|A_nt| / A_nn reaches 1.2 here, impacts 20 N s)
        tol = 1e-9 * max(1.0, 3.0 * float(np.abs(out[0][4:]).max()))
        np.testing.assert_allclose(out[2], out[0], rtol=0, atol=tol)
        np.testing.assert_allclose(out[3], out[1], rtol=0, atol=tol)
    assert n_checked > 30


# ----------------------------------------------------------------------------------------
# issue 30: the certificate, the report's invariants, the impulse work, the dissipative law
# ----------------------------------------------------------------------------------------
def _corner_lcp_of_a_point_mass():
    """The textbook frictional LCP (z = (P_n, beta_+, beta_-, sigma), S = 1) of a unit point
    mass in the corner of the floor (approached at 1 m/s, mu = 0.5) and the wall x <= 0
    (left at 1 m/s, mu = 0.5). Its answer: the floor slides, P_n = 1, P_t = -mu P_n; the
    wall is open, and its sigma is free."""
    walls = [Wall.floor(mu=0.5), Wall.x_max(0.0, mu=0.5)]
    Hn = np.array([w.normal for w in walls], float).T
    Ht = np.array([tangent(w.normal) for w in walls]).T
    Z, eye = np.zeros((2, 2)), np.eye(2)
    Ann, Ant, Att = Hn.T @ Hn, Hn.T @ Ht, Ht.T @ Ht
    A = np.block([[Ann, Ant, -Ant, Z], [Ant.T, Att, -Att, eye], [-Ant.T, -Att, Att, eye],
                  [0.5 * eye, -eye, -eye, Z]])
    v_free = np.array([-1.0, -1.0])                 # into the floor, away from the wall
    vt = Ht.T @ v_free
    return A, np.concatenate([Hn.T @ v_free, vt, -vt, np.zeros(2)])


def test_one_huge_multiplier_no_longer_fools_the_certificate():
    """Issue 30: sigma of an unloaded contact may be anything; 4.6e7 of it inflated the
    scale of the global residual so that an answer wrong by 1e-7 passed (lcp_certified).
    The frictional step's certificate scales by the impulses (lcp_certified_loaded)."""
    from sim.lcp import (certificate_violation, enumerate_lcp, lcp_certified,
                         lcp_certified_loaded)

    A, b = _corner_lcp_of_a_point_mass()
    z = enumerate_lcp(A, b)
    assert z[0] == pytest.approx(1.0) and z[1] == 0.0       # the floor loaded, the wall open
    assert z[4] == pytest.approx(0.5)                       # beta_- = mu P_n: it slides
    z[7] = 4.6e7                                            # the open wall's sigma: still exact
    assert lcp_certified_loaded(A, b, 8, z, 1e-10, 6)
    wrong = z.copy()
    wrong[0] *= 1.0 + 1e-7                                  # P_n wrong by 1e-7
    assert lcp_certified(A, b, 8, wrong, 1e-10)             # fooled
    assert not lcp_certified_loaded(A, b, 8, wrong, 1e-10, 6)
    assert certificate_violation(A, b, z, 6) == ""
    assert re.match(r"row complementarity z_0 = 1, w_0 = 1e-07: \|z_0 w_0\| / \(s_z s_w\) = "
                    r"1e-07 > tol = 1e-10", certificate_violation(A, b, wrong, 6))


def test_an_lcp_at_denormal_scale_is_solved():
    """Issue 30: an arm at rest without gravity, velocities of 1e-320 rad/s into a
    frictional floor: b ~ 1e-320 was refused; now the step's answer is the free one (no
    impulse of a size that float64 can represent) or a certified one, and the report
    satisfies its invariants."""
    model = Model(ArmConfig.two_link(gravity=False))
    floor = floor_at_tip(model, ARM_THETA0, e=0.5, mu=0.8)
    s = Simulator(model, [floor], SimConfig.standard_newton(h=1e-4))
    J = model.jacobian(ARM_THETA0)
    s.reset(ARM_THETA0, np.linalg.solve(J, [3e-320, -3e-320]))
    rep = s.step(np.zeros(2))
    assert rep.active[0] == 1 and s._view("fr_state")[STATE_STEPS] == 1
    assert rep.P[0] >= 0 and abs(rep.P_t[0]) <= 0.8 * rep.P[0]
    assert (rep.P[0] == 0) == (rep.slip[0] == Slip.NONE)


def test_the_impulse_work_is_reported_per_wall_with_the_closed_form():
    """StepReport.work of an oblique impact that keeps sliding (test 3's closed form):
    W = 1/2 m (|v^+|^2 - |v^-|^2) with v_n^+ = -e v_n^-, v_t^+ = v_t^- - mu (1 + e) |v_n^-|."""
    m, vx, vy, e, mu = 2.0, 3.0, -1.0, 0.5, 0.4
    s = point_mass([Wall.floor(e=e, mu=mu)], 1e-3, law="standard", gravity=False, mass=m)
    s.reset([0.0, 1e-13], [vx, vy])
    rep = s.step(np.zeros(2))
    v_after = np.array([vx - mu * (1 + e) * abs(vy), -e * vy])
    assert s.dtheta == pytest.approx(v_after, rel=1e-12)
    assert rep.work[0] == pytest.approx(0.5 * m * (v_after @ v_after - vx ** 2 - vy ** 2),
                                        rel=1e-12)
    for _ in range(3):
        rep = s.step(np.zeros(2))                     # flying away: no wall, no work
    assert rep.active[0] == 0 and rep.work[0] == 0.0


def test_the_dissipative_law_never_gains_energy_in_kanes_impact():
    """Kane's impact (+5.7 % with Newton's law) with frictional_impact_law="dissipative":
    the work is <= 0; where Newton's law already dissipates (mu = 0, e = 0), the two laws
    are bitwise the same."""
    def step(e, mu, law):
        model = Model(ArmConfig.two_link(gravity=False))
        J = model.jacobian(KANE_THETA)
        floor = floor_at_tip(model, KANE_THETA, e=e, mu=mu)
        s = Simulator(model, [floor], SimConfig.standard_newton(
            h=1e-4, frictional_impact_law=law))
        s.reset(KANE_THETA, np.linalg.solve(J, [-1.5, -1.4]))
        rep = s.step(np.zeros(2))
        M = model.M(KANE_THETA)
        dke = 0.5 * s.dtheta @ M @ s.dtheta - 0.5 * rep.v_free @ M @ rep.v_free
        assert rep.work[0] == pytest.approx(dke, rel=1e-10, abs=1e-14)
        return s.dtheta.copy(), rep.work[0], int(s._view("fr_state")[STATE_ENERGY])

    _, w_newton, _ = step(0.5, 0.5, "newton")
    v, w_dissipative, replaced = step(0.5, 0.5, "dissipative")
    assert w_newton > 0.3 and w_dissipative < 0 and replaced == 1
    for e, mu in ((0.5, 0.0), (0.0, 0.5), (0.9, 0.1)):
        v_n, w_n, _ = step(e, mu, "newton")
        v_d, w_d, replaced = step(e, mu, "dissipative")
        if w_n <= 0:
            assert replaced == 0 and np.array_equal(v_n, v_d) and w_n == w_d


def test_frictional_impact_law_is_validated():
    with pytest.raises(ConfigError, match=r"frictional_impact_law must be one of \['newton', "
                                          r"'dissipative'\], got .*Did you mean 'dissipative'"):
        SimConfig(frictional_impact_law="disipative")
    assert SimConfig().frictional_impact_law == "newton"


@pytest.mark.parametrize("e", [0.0, 0.5])
@pytest.mark.parametrize("h", [1e-3, 1e-4])
def test_a_penetration_is_bounded_and_never_recovered_at_the_velocity_level(e, h):
    """A point mass dropped at 2 m/s onto a frictional floor: the impact step ends at most
    h |ydot^-| (3/2 - θ (1 + e)) inside the floor (the index set takes the wall when
    g + (h/2) gdot <= 0); with e = 0 the penetration then stays, to the last bit, while the
    mass slides and rests (the velocity-level law has no term that pushes it out)."""
    s = point_mass([Wall.floor(e=e, mu=0.3)], h)
    s.reset([0.0, 0.0015], [1.0, -2.0])
    gaps = []
    impact = None
    for k in range(int(0.3 / h)):
        rep = s.step(np.zeros(2))
        if rep.impact[0] and impact is None:
            impact = (k, rep.ydot_pre[0])
        gaps.append(s.gaps()[0])
    k, ydot = impact
    bound = h * abs(ydot) * (1.5 - 0.5 * (1 + e))
    assert gaps[k] >= -bound and min(gaps) >= -bound
    if e == 0.0:
        assert gaps[k] < 0 and len(set(gaps[k:])) == 1
