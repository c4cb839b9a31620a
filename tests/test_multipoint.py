"""Contact points on any link (issue 32): a wall constrains the points of the arm that it
lists, each (wall, point) pair one unilateral constraint F_i(theta) >= 0 [MB08, §2, eq. (1)].

Closed forms, not snapshots: the statics of two contacts on one arm, a simultaneous impact
of the elbow and the tip against an independent LCP solver (enumeration of the
complementary index sets), the energy of frictionless impacts, the point Jacobians against
finite differences, the report's rows, the errors, and the elbow on the floor.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import math
import re
from pathlib import Path

import numpy as np
import pytest

from controllers.closed_loop import TrackingController, check_plant, run_closed_loop
from controllers.scenarios import SCENARIOS
from sim import (
    ArmConfig,
    BatchSimulator,
    ConfigError,
    ContactPoint,
    Model,
    PDLaw,
    PenetrationError,
    PointMassConfig,
    SimConfig,
    Simulator,
    Slip,
    Wall,
)
from sim.config import constraints_of

ARM3 = ArmConfig.three_link()
#: a posture whose last link lies horizontal (phi_2 = theta_0 + theta_1 + theta_2 = 0
#: exactly in floating point: dyadic angles), so the elbow and the tip are at the same height
THETA_FLAT = np.array([-1.0, 0.75, 0.25])
#: another posture (the elbow on a vertical wall, the tip on the floor)
THETA_BENT = np.array([-0.5, -0.75, -0.5])


def _H(model, theta, walls, constraints):
    """The gap Jacobians (n, m) ``H[:, i] = J_i^T n_i``, from Model.point_jacobian."""
    return np.stack([model.point_jacobian(theta, c.link, c.s).T @ np.array(walls[c.wall].normal)
                     for c in constraints], axis=1)


def _tangents(model, theta, walls, constraints):
    """``H_t[:, i] = J_i^T t_i``, ``t = (-n_y, n_x)``."""
    cols = []
    for c in constraints:
        nx, ny = walls[c.wall].normal
        cols.append(model.point_jacobian(theta, c.link, c.s).T @ np.array([-ny, nx]))
    return np.stack(cols, axis=1)


# ----------------------------------------------------------------------------------------
# kinematics: the point, its Jacobian and the Jacobian's derivative
# ----------------------------------------------------------------------------------------
def _bits(a) -> bytes:
    return np.ascontiguousarray(a, dtype=np.float64).tobytes()


@pytest.mark.parametrize("arm", [ArmConfig.two_link(), ARM3,
                                 ArmConfig(lengths=(0.3, 0.2, 0.25, 0.15),
                                           masses=(1.0,) * 4, inertias=(0.1,) * 4)],
                         ids=["n2", "n3", "n4"])
def test_the_tip_is_fk_and_its_jacobians_bitwise(arm):
    """The tip (link -1 or n-1, s = 1) is Model.fk, .jacobian and .jacobian_dot, bit for bit
    (the simulator's default computes the same numbers as before issue 32); the elbow is
    the joint o_{n-1} and the point at s = 0 the joint o_k."""
    model = Model(arm)
    rng = np.random.default_rng(0)
    for _ in range(50):
        theta = rng.uniform(-math.pi, math.pi, arm.n)
        dtheta = rng.uniform(-5.0, 5.0, arm.n)
        for link in (-1, arm.n - 1):
            assert _bits(model.point(theta, link, 1.0)) == _bits(model.fk(theta))
            assert _bits(model.point_jacobian(theta, link, 1.0)) == _bits(model.jacobian(theta))
            assert _bits(model.point_jacobian_dot(theta, dtheta, link, 1.0)) == _bits(
                model.jacobian_dot(theta, dtheta))
        o = model.joint_positions(theta)
        assert _bits(model.point(theta, -2, 1.0)) == _bits(o[arm.n - 1])
        for k in range(arm.n):
            assert _bits(model.point(theta, k, 0.0)) == _bits(o[k])
            assert _bits(model.point(theta, k, 1.0)) == _bits(o[k + 1])
    pm = Model(PointMassConfig())
    assert _bits(pm.point([0.3, 0.4])) == _bits(pm.fk([0.3, 0.4]))
    assert _bits(pm.point_jacobian([0.3, 0.4])) == _bits(np.eye(2))


def test_point_jacobian_and_its_derivative_equal_finite_differences():
    """``J = dp/dtheta`` and ``dJ/dt`` along dtheta of random points (link, s) of random
    arms, against central differences (step 1e-6: error O(1e-12) + round-off 1e-10)."""
    rng = np.random.default_rng(1)
    eps = 1e-6
    for trial in range(60):
        n = 1 + trial % 4
        arm = ArmConfig(lengths=tuple(rng.uniform(0.1, 0.6, n)), masses=(1.0,) * n,
                        inertias=(1.0,) * n)
        model = Model(arm)
        theta = rng.uniform(-math.pi, math.pi, n)
        dtheta = rng.uniform(-3.0, 3.0, n)
        link = int(rng.integers(-n, n))
        s = float(rng.choice([0.0, 1.0, rng.uniform()]))
        J = model.point_jacobian(theta, link, s)
        J_fd = np.empty((2, n))
        for j in range(n):
            d = np.zeros(n)
            d[j] = eps
            J_fd[:, j] = (model.point(theta + d, link, s) - model.point(theta - d, link, s)) / (
                2 * eps)
        np.testing.assert_allclose(J, J_fd, rtol=0, atol=1e-9)
        # the joints beyond the point's link do not move it
        k = link % n
        assert np.all(J[:, k + 1:] == 0.0)
        Jd = model.point_jacobian_dot(theta, dtheta, link, s)
        Jd_fd = (model.point_jacobian(theta + eps * dtheta, link, s)
                 - model.point_jacobian(theta - eps * dtheta, link, s)) / (2 * eps)
        np.testing.assert_allclose(Jd, Jd_fd, rtol=0, atol=1e-8)


# ----------------------------------------------------------------------------------------
# the constraints: order, labels, report rows
# ----------------------------------------------------------------------------------------
def test_default_walls_give_one_tip_constraint_per_wall():
    walls = [Wall.floor(-0.6), Wall.x_max(0.8)]
    s = Simulator(ArmConfig.two_link(), walls)
    assert s.m == len(walls) == 2
    assert [(c.index, c.wall, c.link, c.s) for c in s.constraints] == [(0, 0, 1, 1.0),
                                                                       (1, 1, 1, 1.0)]
    assert s.labels == ("floor@tip", "wall@tip")
    assert Wall.floor().points == (ContactPoint.tip(),) == (ContactPoint(-1, 1.0),)
    # positional construction is unchanged: points is the last field
    assert Wall((0.0, 1.0), -0.6, 0.7, "floor", 0.0) == Wall.floor(-0.6)


def test_a_wall_on_several_points_has_one_row_per_point():
    """The floor on the elbow and the tip, a wall on a mid-link point and the tip: four
    constraints, wall by wall then point by point; report row i is constraint i: its gap
    n·p_i - offset at t_k, its index flag and its impulse (here the elbow alone hits)."""
    model = Model(ARM3)
    theta = np.array([-0.3, 0.2, 1.0])           # the last link points up
    y_elbow = model.point(theta, -2, 1.0)[1]
    walls = [Wall.floor(y_elbow, points=("elbow", "tip")),
             Wall.x_max(1.0, name="right", points=(ContactPoint(1, 0.5, "mid"), "tip"))]
    s = Simulator(ARM3, walls, SimConfig(h=1e-4))
    assert s.m == 4
    assert s.labels == ("floor@elbow", "floor@tip", "right@mid", "right@tip")
    assert [(c.wall, c.link, c.s) for c in s.constraints] == [(0, 1, 1.0), (0, 2, 1.0),
                                                              (1, 1, 0.5), (1, 2, 1.0)]
    dtheta = np.array([-1.0, 0.5, 0.0])
    assert (model.point_jacobian(theta, -2, 1.0) @ dtheta)[1] < 0.0   # the elbow approaches
    s.reset(theta, dtheta)
    expected = [walls[c.wall].normal[0] * model.point(theta, c.link, c.s)[0]
                + walls[c.wall].normal[1] * model.point(theta, c.link, c.s)[1]
                - walls[c.wall].offset for c in s.constraints]
    np.testing.assert_array_equal(s.gaps(), expected)
    assert s.gaps()[0] == 0.0 and np.all(s.gaps()[1:] > 0.0)
    np.testing.assert_array_equal(s.points()[1], model.fk(theta))
    np.testing.assert_array_equal(s.points()[2], model.point(theta, 1, 0.5))
    rep = s.step(np.zeros(3))
    np.testing.assert_array_equal(rep.gap, expected)
    for f in ("P", "active", "impact", "gap", "gap_dot", "contact", "ydot_pre", "P_t", "slip",
              "work"):
        assert getattr(rep, f).shape == (4,)
    assert rep.active.tolist() == [1, 0, 0, 0] and rep.impact.tolist() == [1, 0, 0, 0]
    assert rep.P[0] > 0.0 and np.all(rep.P[1:] == 0.0)
    # BatchSimulator: the same rows
    b = BatchSimulator(ARM3, walls, SimConfig(h=1e-4), n_systems=2)
    assert b.constraints == s.constraints and b.report.P.shape == (2, 4)


def test_constraint_gap_rate_is_the_point_velocity_along_the_normal():
    """``gap_dot[i] = n_i · J_i dtheta`` (the rate of the gap of the constraint's point)."""
    walls = [Wall.floor(-0.9, points=("elbow", ContactPoint(0, 0.3), "tip"))]
    s = Simulator(ARM3, walls, SimConfig(h=1e-4))
    theta, dtheta = np.array([-0.2, 0.4, 0.3]), np.array([0.7, -1.1, 2.0])
    s.reset(theta, dtheta)
    rep = s.step(np.zeros(3))
    H = _H(Model(ARM3), theta, walls, s.constraints)
    np.testing.assert_allclose(rep.gap_dot, H.T @ dtheta, rtol=1e-14, atol=1e-15)
    assert not rep.active.any()


# ----------------------------------------------------------------------------------------
# statics: two active points on one arm
# ----------------------------------------------------------------------------------------
def _statics_case(case):
    """``(walls, theta, lambda_n*, lambda_t*)``: a posture with two points exactly on walls."""
    model = Model(ARM3)
    if case == "elbow+tip on floor":
        theta = THETA_FLAT
        y = model.point(theta, -2, 1.0)[1]
        assert model.fk(theta)[1] == y              # the last link lies flat
        return [Wall.floor(y, points=("elbow", "tip"))], theta, np.array([3.0, 2.0]), None
    theta = THETA_BENT
    x_elbow = model.point(theta, -2, 1.0)[0]
    y_tip = model.fk(theta)[1]
    if case == "tip on floor + elbow on wall":
        return ([Wall.floor(y_tip), Wall.x_max(x_elbow, points=("elbow",))], theta,
                np.array([2.5, 4.0]), None)
    # friction on the elbow's wall: a tangential load inside the cone (|1| < 0.5 * 4)
    return ([Wall.floor(y_tip), Wall.x_max(x_elbow, mu=0.5, points=("elbow",))], theta,
            np.array([2.5, 4.0]), np.array([0.0, 1.0]))


@pytest.mark.parametrize("case", ["elbow+tip on floor", "tip on floor + elbow on wall",
                                  "tip on floor + elbow on a frictional wall"])
@pytest.mark.parametrize("scheme", ["explicit", "theta"])
def test_statics_of_two_contacts_on_one_arm(case, scheme):
    """At rest with ``u = G(theta) - H lambda* [- H_t lambda_t*]`` the statics
    ``G = u + grad F lambda`` [MB08, eq. (1)] hold with lambda = lambda*: the arm stays put
    and the measured contact forces ``P / h`` (and ``P_t / h``, sticking) are lambda*."""
    walls, theta, lam, lam_t = _statics_case(case)
    model = Model(ARM3)
    h = 1e-3
    s = Simulator(ARM3, walls, SimConfig(h=h, smooth_scheme=scheme))
    assert s.m == 2
    H = _H(model, theta, walls, s.constraints)
    u = model.G(theta) - H @ lam
    if lam_t is not None:
        u -= _tangents(model, theta, walls, s.constraints) @ lam_t
    s.reset(theta)
    forces, forces_t = [], []
    for _ in range(300):
        rep = s.step(u)
        forces.append(rep.P / h)
        forces_t.append(rep.P_t / h)
    forces, forces_t = np.array(forces), np.array(forces_t)
    assert rep.active.all() and rep.contact.all()
    np.testing.assert_allclose(forces[-100:], np.tile(lam, (100, 1)), rtol=1e-9)
    np.testing.assert_allclose(s.theta, theta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.dtheta, 0.0, rtol=0, atol=1e-10)
    if lam_t is None:
        assert np.all(forces_t == 0.0)
    else:
        np.testing.assert_allclose(forces_t[-100:], np.tile(lam_t, (100, 1)), rtol=1e-9,
                                   atol=1e-9)
        assert rep.slip[1] == Slip.STICK and rep.slip[0] == Slip.NONE


# ----------------------------------------------------------------------------------------
# impacts: the LCP of two points, energy
# ----------------------------------------------------------------------------------------
def lcp_by_enumeration(A, b):
    """Every solution of ``0 <= z ⟂ A z + b >= 0`` over the complementary index sets
    (an independent solver: numpy's dense solve on each set)."""
    m = b.size
    out = []
    for r in range(m + 1):
        for S in itertools.combinations(range(m), r):
            S = list(S)
            z = np.zeros(m)
            if S:
                try:
                    z[S] = np.linalg.solve(A[np.ix_(S, S)], -b[S])
                except np.linalg.LinAlgError:
                    continue
            w = A @ z + b
            tol = 1e-12 * max(1.0, np.abs(b).max())
            if np.all(z >= -tol) and np.all(w >= -tol):
                out.append((tuple(S), z))
    return out


@pytest.mark.parametrize("e", [0.0, 0.5, 0.9, 1.0])
def test_simultaneous_impact_of_elbow_and_tip_is_the_exact_lcp(e):
    """The elbow and the tip hit the floor in the same step (both gaps 0, both approaching):
    the step's impulses are the unique solution of Newton's LCP ``0 <= P ⟂ H^T v^{k+1} + e
    H^T v^k >= 0``, ``v^{k+1} = v_free + M^{-1} H P`` [MB08, eq. (4)], found by enumerating
    the complementary index sets, and the new velocity is ``v_free + M^{-1} H P``."""
    arm = ArmConfig(lengths=ARM3.lengths, masses=ARM3.masses, inertias=ARM3.inertias,
                    gravity=False)
    model = Model(arm)
    theta = THETA_FLAT
    y = model.fk(theta)[1]
    walls = [Wall.floor(y, e=e, points=("elbow", "tip"))]
    rng = np.random.default_rng(2)
    seen = set()
    n_checked = 0
    for _ in range(40):
        s = Simulator(arm, walls, SimConfig.standard_newton(h=1e-4))
        H = _H(model, theta, walls, s.constraints)
        v = rng.normal(size=3)
        if not np.all(H.T @ v < -1e-3):
            continue                     # both points must approach the floor
        s.reset(theta, v)
        rep = s.step(np.zeros(3))
        assert rep.active.tolist() == [1, 1]
        M = model.M(theta)
        A = H.T @ np.linalg.solve(M, H)
        b = H.T @ rep.v_free + e * (H.T @ v)
        sols = lcp_by_enumeration(A, b)
        assert len(sols) == 1            # A is positive definite: one solution
        S, z = sols[0]
        seen.add(S)
        np.testing.assert_allclose(rep.P, z, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(s.dtheta, rep.v_free + np.linalg.solve(M, H @ z),
                                   rtol=1e-10, atol=1e-13)
        assert rep.impact.tolist() == [int(zi > 0) for zi in z]
        n_checked += 1
    assert n_checked >= 10 and (0, 1) in seen, (n_checked, seen)


def _random_impact(rng):
    """A random arm (1-4 links, gravity off), posture, velocity, and 1-3 walls, each through
    one random point of the arm that approaches it (its gap 0), listing that point (and
    maybe the tip, on the admissible side), with e in [0, 1]."""
    n = int(rng.integers(1, 5))
    arm = ArmConfig(lengths=tuple(rng.uniform(0.2, 0.6, n)), masses=tuple(rng.uniform(0.5, 2, n)),
                    inertias=tuple(rng.uniform(0.05, 1.0, n)), gravity=False)
    model = Model(arm)
    theta = rng.uniform(-math.pi, math.pi, n)
    v = rng.normal(scale=2.0, size=n)
    walls = []
    for _ in range(int(rng.integers(1, 4))):
        kind = rng.integers(3)
        if kind == 0 or n == 1:
            point = ContactPoint.tip()
        elif kind == 1:
            point = ContactPoint.elbow()
        else:
            point = ContactPoint(int(rng.integers(0, n)), float(rng.uniform(0.05, 1.0)))
        if any(point in w.points for w in walls):
            continue
        link = point.resolve(n)
        p = model.point(theta, link, point.s)
        vp = model.point_jacobian(theta, link, point.s) @ v
        if np.hypot(*vp) < 1e-3:
            continue
        a = math.atan2(-vp[1], -vp[0]) + rng.uniform(-1.2, 1.2)   # the point approaches:
        normal = (math.cos(a), math.sin(a))                          # n . vp < 0
        walls.append(Wall(normal, normal[0] * p[0] + normal[1] * p[1], e=float(rng.uniform()),
                          points=(point,)))
    return arm, model, theta, v, walls


def test_frictionless_impacts_never_create_kinetic_energy():
    """Random arms, postures, velocities, points and e in [0, 1]: with the smooth forces
    cancelled (``u = C(theta, v) v``, gravity off: ``v_free = v_k``) every active constraint
    approaches (gap 0 or closing), so the impulses' work ``1/2 sum P_i (1 - e_i) ydot_i^k``
    is <= 0: ``T(v^{k+1}) <= T(v^k)``, and the report's ``work`` sums to the change."""
    rng = np.random.default_rng(3)
    n_impacts = n_multi = 0
    for _ in range(400):
        arm, model, theta, v, walls = _random_impact(rng)
        if not walls:
            continue
        try:
            s = Simulator(arm, walls, SimConfig.standard_newton(h=1e-4))
            s.reset(theta, v)
        except (ConfigError, PenetrationError):
            continue                     # an empty admissible set, or a point beyond a wall
        u = model.coriolis_vector(theta, v)
        rep = s.step(u)
        if not rep.active.any():
            continue
        M = model.M(theta)
        T_k = 0.5 * v @ M @ v
        T_new = 0.5 * s.dtheta @ M @ s.dtheta
        assert T_new <= T_k * (1.0 + 1e-12) + 1e-300, (T_new, T_k, walls)
        np.testing.assert_allclose(rep.work.sum(), T_new - 0.5 * rep.v_free @ M @ rep.v_free,
                                   rtol=1e-8, atol=1e-12 * T_k)
        assert rep.work.sum() <= 1e-12 * T_k
        n_impacts += 1
        n_multi += int(rep.active.sum() >= 2)
    assert n_impacts >= 100 and n_multi >= 10, (n_impacts, n_multi)


# ----------------------------------------------------------------------------------------
# the elbow on the floor
# ----------------------------------------------------------------------------------------
def _elbow_drop(points, scheme="explicit"):
    """A two-link arm released at rest above a floor, link 1 folded up so that the elbow
    falls onto the floor first; the lowest height of its elbow over 1 s [m]."""
    arm = ArmConfig.two_link()
    model = Model(arm)
    floor_y = -0.3
    s = Simulator(arm, [Wall.floor(floor_y, e=0.5, points=points)],
                  SimConfig(h=1e-4, smooth_scheme=scheme))
    s.reset([-0.2, 2.4])
    tr = s.run(PDLaw(kp=0.0, kd=0.0, theta_ref=(0.0, 0.0), gravity_compensation=False),
               10_000, record_every=1)
    elbow = np.array([model.point(th, 0, 1.0)[1] for th in tr.theta])
    tip = np.array([model.fk(th)[1] for th in tr.theta])
    return elbow.min() - floor_y, tip.min() - floor_y, tr


@pytest.mark.parametrize("scheme", ["explicit", "theta"])
def test_the_elbow_cannot_pass_through_a_floor_that_lists_it(scheme):
    # today's behaviour: a floor on the tip alone lets the elbow through
    elbow_low, _tip_low, _ = _elbow_drop(("tip",), scheme)
    assert elbow_low < -0.05
    # the floor on the elbow and the tip: the elbow stays on it (drift O(h |v|))
    elbow_low, tip_low, tr = _elbow_drop(("elbow", "tip"), scheme)
    assert elbow_low > -1e-4 and tip_low > -1e-4
    assert tr.P[:, 0].max() > 0.0 and tr.impact[:, 0].any()


# ----------------------------------------------------------------------------------------
# the errors
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, match", [
    ({"s": 1.5}, r"ContactPoint.s must be a fraction of the link's length in \[0, 1\], got 1.5"),
    ({"s": -0.1}, r"in \[0, 1\], got -0.1"),
    ({"s": math.nan}, r"in \[0, 1\], got nan"),
    ({"s": "0.5"}, r"ContactPoint.s must be a real number, got str '0.5'"),
    ({"link": 1.0}, r"ContactPoint.link must be an integer .* got float 1.0"),
    ({"link": True}, r"ContactPoint.link must be an integer .* got bool True"),
    ({"link": "tip"}, r"ContactPoint.link must be an integer"),
    ({"name": 3}, r"ContactPoint.name must be a string, got int 3"),
])
def test_contact_point_rejects_bad_values(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        ContactPoint(**kwargs)


def test_wall_points_reject_bad_values():
    with pytest.raises(ConfigError, match=r"Wall.points must be a sequence .* got str 'tip'. "
                                          r"Pass a tuple, e.g. points=\('tip',\)"):
        Wall.floor(points="tip")
    with pytest.raises(ConfigError, match=r"Wall.points is empty"):
        Wall.floor(points=())
    with pytest.raises(ConfigError, match=r"unknown contact point 'elbo'.*Did you mean 'elbow'"):
        Wall.floor(points=("elbo",))
    with pytest.raises(ConfigError, match=r"must be a sim.ContactPoint or one of"):
        Wall.floor(points=((1, 0.5),))
    with pytest.raises(ConfigError, match=r"lists the point \(link=-1, s=1\) twice"):
        Wall.floor(points=("tip", ContactPoint(-1, 1.0, "end")))


def test_points_the_arm_does_not_have_are_refused_where_n_is_known():
    with pytest.raises(ConfigError, match=r"wall 'floor': contact point 'link3:0.5' is on link 3, "
                                          r"but the arm has 3 link\(s\): expected link in "
                                          r"0..2 or -3..-1"):
        Simulator(ARM3, [Wall.floor(-0.5, points=(ContactPoint(3, 0.5),))])
    with pytest.raises(ConfigError, match=r"is on link -4, but the arm has 3 link"):
        Simulator(ARM3, [Wall.floor(-0.5, points=(ContactPoint(-4, 0.5),))])
    one = ArmConfig(lengths=(0.5,), masses=(1.0,), inertias=(1.0,))
    with pytest.raises(ConfigError, match=r"an arm of one link has none"):
        Simulator(one, [Wall.floor(-0.6, points=("elbow",))])
    with pytest.raises(ConfigError, match=r"at the base \(link 0, s=0\), which never moves"):
        Simulator(ARM3, [Wall.floor(-0.5, points=(ContactPoint(0, 0.0),))])
    with pytest.raises(ConfigError, match=r"lists the point \(link 2, s=1\) twice, as 'tip' and "
                                          r"'link2:1'"):
        Simulator(ARM3, [Wall.floor(-0.5, points=("tip", ContactPoint(2, 1.0)))])
    with pytest.raises(ConfigError, match=r"is on link 3"):
        Model(ARM3).point([0.0, 0.0, 0.0], 3, 0.5)


def test_a_point_mass_has_the_tip_only():
    Simulator(PointMassConfig(), [Wall.floor(points=("tip",))])
    with pytest.raises(ConfigError, match=r"wall 'floor' lists the point 'elbow' .* but a point "
                                          r"mass has a single point: expected the tip"):
        Simulator(PointMassConfig(), [Wall.floor(points=("elbow",))])
    with pytest.raises(ConfigError, match=r"a point mass has a single point"):
        Simulator(PointMassConfig(), [Wall.floor(points=(ContactPoint(0, 0.5),))])
    with pytest.raises(ConfigError, match=r"a point mass has a single point"):
        Model(PointMassConfig()).point([0.0, 1.0], 0, 0.5)
    assert constraints_of([Wall.floor()], PointMassConfig())[0].label == "floor@tip"


def test_penetration_of_a_point_is_refused_at_reset():
    """The last link points up: the tip is above the floor, the elbow below it."""
    theta = [-1.0, 0.0, 2.0]
    model = Model(ARM3)
    assert model.point(theta, -2, 1.0)[1] < -0.5 < model.fk(theta)[1]
    Simulator(ARM3, [Wall.floor(-0.5)]).reset(theta)          # the tip alone: admissible
    s = Simulator(ARM3, [Wall.floor(-0.5, points=("tip", "elbow"))])
    with pytest.raises(PenetrationError, match=r"penetrates floor@elbow: gap = -0.131.* m, "
                                               r"expected >= 0, at the position of its point "
                                               r"'elbow'"):
        s.reset(theta)


def test_the_controller_refuses_points_it_cannot_coordinate():
    """The tracking controller takes walls on points of the last link (issue 32, part 2);
    it refuses more coordinates than joints (the tip and the elbow of a two-link arm on
    one floor: two gaps and the tip's position along it), a point on another link, and a
    plant whose walls touch other points than the controller's."""
    sc = SCENARIOS["floor"]
    walls = tuple(Wall.floor(w.offset, e=w.e, name=w.name, points=("elbow", "tip"))
                  for w in sc.walls)
    with pytest.raises(ConfigError, match=r"the walls give 3 paper coordinates .* more than "
                                          r"the arm's n = 2 joints"):
        TrackingController(sc.arm, walls, sc.reference, sc.controller)
    fe = SCENARIOS["floor_elbow"]
    mid0 = (Wall.floor(e=0.7, points=("tip", ContactPoint(0, 0.5))),)
    with pytest.raises(ConfigError, match=r"handles points of the last link only"):
        TrackingController(fe.arm, mid0, fe.reference, fe.controller)
    ctl = TrackingController(sc.arm, sc.walls, sc.reference, sc.controller)
    with pytest.raises(ConfigError, match=r"the plant has 2 wall\(s\), the controller 1"):
        check_plant(ctl, None, walls)
    ctl3 = TrackingController(fe.arm, fe.walls, fe.reference, fe.controller)
    swapped = (Wall.floor(e=0.7, points=("elbow", "tip")),)
    with pytest.raises(ConfigError, match=r"constraint 0 acts on the point 'elbow', the "
                                          r"controller's on 'tip'"):
        check_plant(ctl3, None, swapped)


def test_the_docs_example_runs_and_prints_the_rows():
    """The example of docs/guide/simulator.md's section on contact points runs as printed."""
    page = (Path(__file__).resolve().parent.parent / "docs" / "guide" / "simulator.md")
    section = page.read_text().split("## Contact points on any link", 1)[1]
    code = re.findall(r"```python\n(.*?)```", section, flags=re.S)[0]
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, str(page), "exec"), {})
    first = out.getvalue().splitlines()[0]
    assert first == "('floor@elbow', 'floor@tip', 'right@mid')"


# ----------------------------------------------------------------------------------------
# the controller on points of the last link (issue 32, part 2)
# ----------------------------------------------------------------------------------------
FE = SCENARIOS["floor_elbow"]


@pytest.fixture(scope="module")
def fe_controller():
    return TrackingController(FE.arm, FE.walls, FE.reference, FE.controller)


def test_tip_only_rows_are_the_frame_of_the_end_effector():
    """With every wall on the tip, the coordinate rows are the frame ``q_pos = R p - c`` of
    the end effector, then phi and the joint angles: the coordinates before issue 32."""
    from controllers.coordinates import ROW_LINK, coordinate_frame, coordinate_rows

    for name in ("floor", "corner", "corner3"):
        sc = SCENARIOS[name]
        rows, offs = coordinate_rows(sc.arm, sc.walls)
        R, c = coordinate_frame(sc.walls)
        n = sc.arm.n
        assert rows.shape == (n, 6) and np.all(rows[:, 5] == 0.0)
        np.testing.assert_array_equal(rows[:2, :2], R)
        np.testing.assert_array_equal(offs[:2], c)
        assert np.all(rows[:2, ROW_LINK] == n - 1) and np.all(rows[:2, 3] == 1.0)
        assert list(rows[2:, ROW_LINK]) == [-1.0 - k for k in range(n - 2)]


def test_the_gap_rows_are_the_plant_gaps_and_jq_is_their_derivative(fe_controller):
    """q = Q(theta) of floor_elbow is (gap of the tip, gap of the elbow, x of the tip): the
    first two rows equal the simulator's constraint gaps, Jq and dJq equal central
    differences (step 1e-6) on random postures."""
    ctl = fe_controller
    pc = ctl.coords
    sim = Simulator(FE.arm, FE.walls, SimConfig(h=1e-4))
    assert sim.labels == tuple(w.name for w in ctl.walls) == ("floor@tip", "floor@elbow")
    model = Model(FE.arm)
    rng = np.random.default_rng(3)
    eps = 1e-6
    for _ in range(20):
        theta = np.array([rng.uniform(0.5, 1.2), rng.uniform(-2.0, -1.2),
                          rng.uniform(0.0, 1.0)])
        dtheta = rng.uniform(-2.0, 2.0, 3)
        q = pc.Q(theta)
        gaps = [model.point(theta, c.link, c.s) @ np.array(FE.walls[0].normal)
                for c in sim.constraints]
        np.testing.assert_allclose(q[:2], gaps, rtol=0, atol=1e-15)
        assert q[2] == model.fk(theta)[0]
        Jq = pc.jacobian(theta)
        J_fd = np.stack([(pc.Q(theta + eps * e) - pc.Q(theta - eps * e)) / (2 * eps)
                         for e in np.eye(3)], axis=1)
        np.testing.assert_allclose(Jq, J_fd, rtol=0, atol=1e-9)
        dJ = pc.jacobian_dot(theta, dtheta)
        dJ_fd = (pc.jacobian(theta + eps * dtheta) - pc.jacobian(theta - eps * dtheta)) / (
            2 * eps)
        np.testing.assert_allclose(dJ, dJ_fd, rtol=0, atol=1e-8)
        np.testing.assert_allclose(pc.dq(theta, dtheta), Jq @ dtheta, rtol=0, atol=1e-15)


def test_the_reference_of_the_elbow_is_the_elbow_of_the_reference_posture(fe_controller):
    """q^nc(t) = Q(theta^nc(t)) for the posture with the tip at X^nc(t) and the last link at
    phi^nc(t) (closed-form inverse kinematics), and dq^nc, ddq^nc are the derivatives of
    q^nc (central differences, step 1e-5)."""
    ctl = fe_controller
    ref = FE.reference
    dt = 1e-5
    for t in np.linspace(0.0, ref.period, 37):
        q, dq, ddq = ctl.reference_q(t)
        th = ctl.posture(ref.point(t), ref.orientation(t))
        np.testing.assert_allclose(q, ctl.coords.Q(th), rtol=0, atol=1e-12)
        qp, dqp, _ = ctl.reference_q(t + dt)
        qm, dqm, _ = ctl.reference_q(t - dt)
        np.testing.assert_allclose(dq, (qp - qm) / (2 * dt), rtol=0, atol=1e-9)
        np.testing.assert_allclose(ddq, (dqp - dqm) / (2 * dt), rtol=0, atol=1e-8)


def test_crossing_times_of_the_elbow_are_the_zeros_of_its_reference_gap(fe_controller):
    """t_exit, t_entry of each constraint: its reference gap vanishes there (1e-12 m), is
    positive just before an exit and negative just after it; the elbow's window lies
    inside the tip's (the index set grows and shrinks one constraint at a time)."""
    ctl = fe_controller
    (te_tip, tn_tip), (te_el, tn_el) = ctl.crossing_times().values()
    for i, (te, tn) in enumerate([(te_tip, tn_tip), (te_el, tn_el)]):
        for t, sign in ((te, -1.0), (tn, 1.0)):
            assert abs(ctl.reference_q(t)[0][i]) < 1e-12
            assert np.sign(ctl.reference_q(t + 1e-3)[0][i]) == sign
            assert np.sign(ctl.reference_q(t - 1e-3)[0][i]) == -sign
    assert te_tip < te_el < tn_el < tn_tip


def test_a_singular_or_unreachable_multipoint_task_is_refused():
    """Gaps that are dependent on the path (the last link vertical: the tip and the elbow
    move together along the floor's normal) and a posture out of reach are refused at
    construction, naming the instant."""
    from dataclasses import replace

    vertical = replace(FE.reference, extra=(-math.pi / 2,), orientation_amplitude=0.0)
    with pytest.raises(ConfigError, match=r"singular on the path at t = "):
        TrackingController(FE.arm, FE.walls, vertical, FE.controller)
    far = replace(FE.reference, center=(1.3, 0.0))
    with pytest.raises(ConfigError, match=r"the reference's start needs an impossible "
                                          r"posture"):
        TrackingController(FE.arm, FE.walls, far, FE.controller)


@pytest.fixture(scope="module")
def fe_run():
    from controllers.scenarios import run_scenario

    return run_scenario("floor_elbow", cycles=3)


def test_floor_elbow_grows_and_shrinks_the_index_set_one_constraint_at_a_time(fe_run):
    """Three cycles of floor_elbow: each has the tip's transition, then the elbow's, each
    settles (t_f) before its planned detachment, detaches cleanly, and the elbow's
    transition begins after the tip's has ended; the certificate of Theorem 1 holds on
    every elbow transition (its conditions (a)-(e) [MB08, Th. 1])."""
    table = fe_run.cycle_table()
    assert len(table) == 3
    for c in table:
        tip, elbow = c["transitions"]
        assert tip["walls"] == ["floor@tip"] and elbow["walls"] == ["floor@elbow"]
        assert tip["t_f"] < elbow["tau0"] < elbow["t_f"] < elbow["t_d"] < tip["t_d"]
        assert elbow["theorem1"]["held"], elbow["theorem1"]["why"]
        assert c["clean_detachment"]


def test_floor_elbow_pushes_with_both_points_as_designed(fe_run):
    """On the two-point constrained phase (both gaps below 0.1 mm, 1 s of its middle)
    the measured multipliers match the designed lambda_d for the tip (beta, 1 %) and for
    the elbow (its release ramp C1 (t_d - t) of (23), Prop. 4: measured 0.004-0.012 N
    above a ramp of 2.1-1.4 N; tolerance 0.03 N), and neither point penetrates more than
    0.01 mm."""
    tr = fe_run.trace
    both = (tr.gap[:, 0] < 1e-4) & (tr.gap[:, 1] < 1e-4)
    window = both & (tr.t % 10.0 > 5.6) & (tr.t % 10.0 < 6.6)
    assert window.sum() > 2500
    lam, lam_d = tr.lam[window].mean(0), tr.lam_d[window].mean(0)
    assert np.all(lam_d > 0.5)
    np.testing.assert_allclose(lam[0], lam_d[0], rtol=0.01)
    assert abs(lam[1] - lam_d[1]) < 0.03
    assert tr.gap.min() > -1e-5


def test_the_tip_and_the_elbow_hit_the_floor_together_when_the_last_link_is_flat():
    """With the last link held flat (phi^nc = 0), the elbow's reference gap is the tip's:
    both cross at the same instants, the phase machine plans one transition onto both
    constraints [MB08, §4.2: the first p constraints at once], whose impacts settle (t_f
    before the planned detachment), and both detach together, cleanly, each cycle."""
    from dataclasses import replace

    ref = replace(FE.reference, extra=(0.0,), orientation_amplitude=0.0)
    ctl = TrackingController(FE.arm, FE.walls, ref, FE.controller)
    (te0, tn0), (te1, tn1) = ctl.crossing_times().values()
    assert abs(te0 - te1) < 1e-12 and abs(tn0 - tn1) < 1e-12
    sc = replace(FE, reference=ref, cycles=2)
    res = run_closed_loop(ctl, sc.sim, ctl.initial_state_on_reference(sc.offset),
                          duration=sc.duration)
    for c in res.cycle_table():
        (tr,) = c["transitions"]
        assert tr["walls"] == ["floor@tip", "floor@elbow"]
        assert tr["n_impacts"] >= 2 and tr["t_f"] < tr["t_d"]
        assert c["clean_detachment"]
    assert res.trace.gap.min() > -1e-5


@pytest.mark.parametrize("h", [1e-4, pytest.param(1e-5, marks=pytest.mark.slow)])
def test_floor_elbow_runs_twenty_cycles_clean(h):
    """Issue 32: 20 cycles of floor_elbow, each with the tip's and the elbow's transitions,
    each detaching cleanly, the Theorem 1 certificate holding on every transition.
    Measured on this machine: 40 of 40 at h = 1e-4 (8 s) and at h = 1e-5 (45 s, `-m
    slow`)."""
    from controllers.scenarios import run_scenario

    with pytest.warns(UserWarning, match="trace keeps the first"):
        res = run_scenario("floor_elbow", cycles=20, h=h)
    table = res.cycle_table()
    assert len(table) == 20
    assert all(len(c["transitions"]) == 2 for c in table)
    assert all(c["clean_detachment"] for c in table)
    failed = [(c["cycle"], t["walls"], t["theorem1"]["why"], t["V_tau0"])
              for c in table for t in c["transitions"] if not t["theorem1"]["held"]]
    assert not failed, failed


def test_without_grid_slack_a_step_at_tau0_plus_delta_takes_the_deceleration():
    """Why floor_elbow sets ControllerConfig.grid_slack: the loop accumulates t += h, so
    the step meant to start at tau0 + delta of the tip's second approach starts 9.3e-13 s
    before it. With no slack that step applies the deceleration's acceleration of §4.2
    over the whole step, V rises by 1.9e-8 J from 1.1e-8 J and Theorem 1's (b) fails on
    that approach; with the slack the same 2 cycles hold everywhere."""
    from dataclasses import replace

    from controllers.scenarios import get_scenario, run_scenario
    from controllers.theorem1 import certificates

    sc = get_scenario("floor_elbow")
    assert sc.controller.grid_slack == 1e-9
    held = {}
    for slack in (0.0, 1e-9):
        s = replace(sc, controller=replace(sc.controller, grid_slack=slack))
        res = run_scenario(s, cycles=2, h=1e-4, log_every=1)
        certs = certificates(res)
        held[slack] = [c["why"] for c in certs]
        if slack == 0.0:
            row = res._row_dict(res.transitions[2])   # the tip's second transition
            t = np.asarray(res.trace.t)
            V = np.asarray(res.trace.V)
            delta = sc.controller.delta
            k = int(np.argmin(np.abs(t - (row["tau0"] + delta))))
            assert -1e-11 < t[k] - row["tau0"] - delta < 0.0   # the grid point, just before
            assert V[k + 1] - V[k] > 1e-8                       # one step raises V
    assert held[1e-9] == ["all sufficient conditions held"] * 4
    assert held[0.0][2] == "failed: b (approach)"


@pytest.mark.parametrize("mismatch", [None, "payload"])
def test_the_adaptive_expert_on_the_elbow_id_completes_with_its_leakage(mismatch, monkeypatch):
    """The adaptive [MB08] law on ThreeLinkFloorElbow: with the scenario's leakage
    (AdaptiveConfig.leakage = 0.1) the episodes of training seeds 0 and 1 complete every
    cycle; with the plain Slotine–Li law (leakage 0) the same episodes end in
    transition_timeout (measured: 8 of 8 and 7 of 8 of seeds 0-7)."""
    import controllers.scenarios as S
    from agents.evaluate import run_episode
    from controllers.baselines import AdaptiveConfig

    assert S.SCENARIOS["floor_elbow"].expert_config("mb08_adaptive") == AdaptiveConfig(
        leakage=0.1)
    assert S.SCENARIOS["floor"].expert_config("mb08_adaptive") is None
    kw = {"expert": "mb08_adaptive"}
    if mismatch:
        kw.update(mismatch=mismatch, randomize=True)
    eid = "Complementarity/ThreeLinkFloorElbow-v0"
    for seed in (0, 1):
        ep = run_episode(eid, kw, seed, None)
        assert not ep["failed"] and ep["complete"], (seed, ep["failure"])
    monkeypatch.setattr(S.Scenario, "expert_config",
                        lambda self, e: AdaptiveConfig() if e == "mb08_adaptive" else None)
    ep = run_episode(eid, kw, 0, None)
    assert ep["failure"] == "transition_timeout"


def test_the_elbow_id_refuses_a_geometry_mismatch_and_takes_the_others():
    """ThreeLinkFloorElbow-v0: moving walls needs the true walls' task frame, which maps
    the tip only (issue 31): refused at make with the presets that work named; the
    model-parameter presets are accepted (the envs' mismatch tests run them)."""
    import gymnasium as gym

    import envs  # noqa: F401  (registers the ids)
    from envs.config import GEOMETRY_ALL, make_config

    for mm in ("geometry", GEOMETRY_ALL):
        with pytest.raises(ConfigError, match=r"moves the walls, but scenario 'floor_elbow' "
                                              r"has a wall on another point than the tip"):
            gym.make("Complementarity/ThreeLinkFloorElbow-v0", mismatch=mm)
    for mm in ("payload", "masses", "restitution", "friction", "all"):
        make_config(scenario="floor_elbow", mismatch=mm, randomize=True)


def test_readme_baseline_table_of_the_elbow_id_matches_its_result_files():
    """The README's ThreeLinkFloorElbow table is the committed evaluation's (median task
    cost with 3 significant digits, failed episodes), not numbers typed by hand."""
    import json
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    header = re.search(r"^\| mismatch \| (.+) \|$", readme, re.M)
    assert header, "README: no ThreeLinkFloorElbow baseline table"
    labels = header.group(1).split(" | ")
    assert labels == ["mb08", "oracle", "mb08_adaptive", "impedance", "hybrid"]
    keys = {"mb08": "expert"}
    seen = 0
    for row_label, run in (("none", "nominal"), ("payload", "payload")):
        res = json.loads((root / f"results/floor-elbow/experts-{run}.json").read_text())
        row = re.search(rf"^\| {row_label} \| (.+) \|$", readme, re.M)
        assert row, f"README: no row {row_label!r} in the ThreeLinkFloorElbow table"
        for label, cell in zip(labels, row.group(1).split(" | "), strict=True):
            r = res[keys.get(label, label)]
            cost = float(f"{r['task_cost_median']:.3g}")
            assert cell == f"{cost:g} ({r['task_failed_episodes']})", (label, run, cell)
            seen += 1
    assert seen == 10
