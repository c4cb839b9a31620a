"""The switching tracking controller of [MB08, §3-7] against the paper's own statements.

* Paper coordinates (§3): ``dM_q/dt - 2 C_q`` skew-symmetric, the first m coordinates are
  the wall gaps, ``inverse`` inverts ``Q`` on the paper's theta_2 < 0 branch, Jacobians
  equal finite differences.
* The desired trajectories of §4.2 and §6: Remark 5 and (16) for q_d* on [tau0, tau1],
  the smoothness at its break points (the printed formulas are C¹ there, not C²: the jumps
  of the second derivative are checked against their closed forms), the take-off quintic
  of (26).
* Theorem 1 (b): ``dV/dt = -gamma1 |dq~|² - gamma1 gamma2² |q~|² <= -gamma V`` on free
  motion, from a closed-loop trace.
* Prop. 2-4: the realised contact force is the designed one; lambda_d is (19) on the floor.
* (35): the later jumps sigma_V(t_l), l >= 1, are <= 0 up to O(h); no impact after a
  designed detachment; each scenario runs through its phases in order.
* Bad input raises ConfigError with a message that says what to fix; a circle that never
  meets a wall is tracked in free motion.
* The two depth laws of (14) and the role of depth_min.

Two bugs found here are fixed and guarded: the kept wall of a take-off from the corner now
gets exactly its designed force C2 ((23) as printed is exact only at t_d), and at h = 1e-3
the wall alone no longer chatters during its constrained phase (contact hold gap).

Closed-loop runs are shared across modules (``scenario_run`` in conftest.py). Every
tolerance is the measured value times a stated safety factor; the measured numbers are in
the comments.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from controllers.closed_loop import TrackingController, run_closed_loop
from controllers.config import CircleReference, ControllerConfig
from controllers.coordinates import PaperCoordinates
from controllers.law import desired, make_ctrl_work, set_depth, takeoff_coefficients
from controllers.phases import Phase, SwitchingState, new_state, new_stats
from controllers.scenarios import SCENARIOS, run_scenario
from controllers.theorem1 import approach_time
from sim.config import ArmConfig, SimConfig, Wall
from sim.errors import ConfigError

RNG_SEED = 6483
FD_EPS = 1e-6          # central differences: truncation ~eps², round-off ~1e-16/eps
NAMES = ("floor", "corner", "corner3")
#: with the tip and the elbow on one floor (issue 32): q = (gap of the tip, gap of the
#: elbow, x of the tip)
COORD_NAMES = NAMES + ("floor_elbow",)


def controller(name: str, **config) -> TrackingController:
    sc = SCENARIOS[name]
    cfg = replace(sc.controller, **config) if config else sc.controller
    return TrackingController(sc.arm, sc.walls, sc.reference, cfg)


def coords(name: str) -> PaperCoordinates:
    sc = SCENARIOS[name]
    return PaperCoordinates(sc.arm, sc.walls)


def elbow_index(n: int) -> int:
    """Index of the joint whose sign selects the branch of ``PaperCoordinates.inverse``."""
    return 1 if n == 2 else n - 2


def regular_states(pc: PaperCoordinates, count: int = 12, max_cond: float = 50.0):
    """Random (theta, dtheta) on the theta_elbow < 0 branch, away from singularities of Jq
    (cond(Jq) <= max_cond), rates in [-3, 3] rad/s. Fixed seed."""
    rng = np.random.default_rng(RNG_SEED + 10 * pc.n + pc.m)
    out = []
    while len(out) < count:
        th = rng.uniform(-np.pi, np.pi, pc.n)
        th[elbow_index(pc.n)] = -rng.uniform(0.3, np.pi - 0.3)
        if np.linalg.cond(pc.jacobian(th)) <= max_cond:
            out.append((th, rng.uniform(-3.0, 3.0, pc.n)))
    return out


def wrap(a):
    return np.angle(np.exp(1j * np.asarray(a)))


# ========================================================================================
# paper coordinates [MB08, §3]
# ========================================================================================
@pytest.mark.parametrize("name", COORD_NAMES)
def test_dMq_minus_2Cq_is_skew_symmetric(name):
    """[MB08, §7 (b)]: N = dM_q/dt - 2 C_q, dM_q/dt by central differences along dtheta.
    Measured max |N + N'| / max |N|: 4.2e-9 (floor), 8.2e-10 (corner), 2.2e-9 (corner3);
    tolerance 1e-6 (floor_elbow too: the coordinates from two links' gaps). Negative
    control: C_q without its -M Jq^{-1} dJq term gives O(1)."""
    pc = coords(name)
    worst = wrong = 0.0
    for th, dth in regular_states(pc):
        dMq = (pc.M_q(th + FD_EPS * dth) - pc.M_q(th - FD_EPS * dth)) / (2 * FD_EPS)
        N = dMq - 2.0 * pc.C_q(th, dth)
        worst = max(worst, np.abs(N + N.T).max() / np.abs(N).max())
        Ji = np.linalg.inv(pc.jacobian(th))
        Nw = dMq - 2.0 * Ji.T @ pc.model.C(th, dth) @ Ji
        wrong = max(wrong, np.abs(Nw + Nw.T).max() / np.abs(Nw).max())
    assert worst <= 1e-6
    assert wrong > 1e-2


@pytest.mark.parametrize("name", NAMES)
def test_first_m_coordinates_are_wall_gaps(name):
    pc = coords(name)
    walls = SCENARIOS[name].walls
    for th, _ in regular_states(pc):
        p = pc.model.fk(th)
        q = pc.Q(th)
        np.testing.assert_allclose(q[:pc.m], [w.gap_of_point(p) for w in walls],
                                   rtol=0, atol=1e-12)
        if pc.n >= 3:  # then the end-effector orientation
            assert q[2] == pytest.approx(float(np.sum(th)), abs=1e-12)


@pytest.mark.parametrize("name", NAMES)
def test_inverse_on_negative_elbow_branch(name):
    """inverse(Q(theta)) = theta for theta_elbow < 0 (angles mod 2 pi); measured 1.1e-15.
    elbow=+1 returns the other posture with the same q."""
    pc = coords(name)
    for th, _ in regular_states(pc):
        q = pc.Q(th)
        back = pc.inverse(q)
        np.testing.assert_allclose(wrap(back - th), 0.0, atol=1e-9)
        other = pc.inverse(q, elbow=+1)
        assert other[elbow_index(pc.n)] > 0.0
        np.testing.assert_allclose(pc.Q(other), q, atol=1e-10)


@pytest.mark.parametrize("name", COORD_NAMES)
def test_jacobians_match_finite_differences(name):
    """Jq = dQ/dtheta and dJq/dt along dtheta; measured errors <= 1.8e-10, tolerance 1e-8."""
    pc = coords(name)
    I = np.eye(pc.n)
    for th, dth in regular_states(pc):
        fd = np.column_stack([(pc.Q(th + FD_EPS * e) - pc.Q(th - FD_EPS * e)) / (2 * FD_EPS)
                              for e in I])
        np.testing.assert_allclose(pc.jacobian(th), fd, rtol=0, atol=1e-8)
        fd_dot = (pc.jacobian(th + FD_EPS * dth) - pc.jacobian(th - FD_EPS * dth)) / (2 * FD_EPS)
        np.testing.assert_allclose(pc.jacobian_dot(th, dth), fd_dot, rtol=0, atol=1e-8)
        np.testing.assert_allclose(pc.dq(th, dth), pc.jacobian(th) @ dth, atol=1e-12)


@pytest.mark.parametrize("name", COORD_NAMES)
def test_gravity_in_q_is_gradient_of_potential(name):
    """G_q = dP/dq, with P(q) = potential_energy(inverse(q)) (Newton from theta, which
    the coordinates of floor_elbow need: no closed-form first guess); measured <= 2e-9,
    tol 1e-7."""
    pc = coords(name)
    for th, _ in regular_states(pc, count=4):
        q = pc.Q(th)
        grad = [(pc.model.potential_energy(pc.inverse(q + FD_EPS * e, theta_guess=th))
                 - pc.model.potential_energy(pc.inverse(q - FD_EPS * e, theta_guess=th)))
                / (2 * FD_EPS) for e in np.eye(pc.n)]
        np.testing.assert_allclose(pc.G_q(th), grad, rtol=0, atol=1e-7)


def test_inverse_out_of_reach_raises():
    pc = coords("floor")
    with pytest.raises(ConfigError, match="out of reach"):
        pc.inverse([0.1, 1.2])  # (gap, x): the point (1.2, 0.1) beyond l1 + l2 = 1 m


# ========================================================================================
# desired trajectories: q_d* on [tau0, tau1] [MB08, §4.2, (14)-(16), Remark 5]
# ========================================================================================
def reference_q(ctl: TrackingController, t: float, active: int = 0):
    """q^nc(t), dq^nc, ddq^nc (analytic, in numpy), projected on the ``active`` walls."""
    ref = ctl.reference
    a = ref.start_angle + ref.omega * t
    r, w = ref.radius, ref.omega
    u = np.array([math.cos(a), math.sin(a)])
    v = np.array([-math.sin(a), math.cos(a)])
    q, dq, ddq = np.zeros(ctl.n), np.zeros(ctl.n), np.zeros(ctl.n)
    q[:2] = ctl.R @ (np.array(ref.center) + r * u) - ctl.c
    dq[:2] = ctl.R @ (r * w * v)
    ddq[:2] = ctl.R @ (-r * w * w * u)
    q[2:] = ref.extra
    for i in range(ctl.m):
        if (active >> i) & 1:
            q[i] = dq[i] = ddq[i] = 0.0
    return q, dq, ddq


def test_reference_q_gaps_are_circle_gaps():
    """The helper above is not circular with the code: its gaps are those of X^nc(t)."""
    ctl = controller("corner3")
    for t in np.linspace(0.0, 10.0, 7):
        q, _, _ = reference_q(ctl, t)
        p = ctl.reference.point(t)
        np.testing.assert_allclose(q[:2], [w.gap_of_point(p) for w in ctl.walls], atol=1e-14)


#: (scenario, target wall mask, active wall mask, tau0 [s], depth [m]): the floor's
#: transition, and corner3's second transition (the wall, with the floor active and the
#: orientation phi as a frozen coordinate). tau0 as in the runs.
APPROACH_CASES = {
    "floor": ("floor", 0b01, 0b00, 4.8406, 0.04),
    "corner3-wall": ("corner3", 0b10, 0b01, 5.3205, 0.05),
}


class Approach:
    """The controller memory at the start of a transition, as apply_events leaves it."""

    def __init__(self, key):
        name, self.target, self.active, self.tau0, self.depth = APPROACH_CASES[key]
        self.ctl = controller(name)
        cp = self.ctl.cp
        self.delta, self.descent = cp.delta, cp.descent
        self.tau1 = self.tau0 + cp.delta + cp.descent
        self.rec = new_state()
        st = self.rec[0]
        st["phase"] = int(Phase.APPROACH)
        st["tau0"], st["tau1"] = self.tau0, self.tau1
        st["target"], st["active"], st["depth"] = self.target, self.active, self.depth
        st["t_blend"] = -np.inf
        self.cw = make_ctrl_work(self.ctl.n, self.ctl.m)
        self.q0, self.dq0, self.ddq0 = reference_q(self.ctl, self.tau0, self.active)
        self.cw.q_frozen[:] = self.q0
        m, n = self.ctl.m, self.ctl.n
        self.tgt = np.array([i < m and bool((self.target >> i) & 1) for i in range(n)])
        self.act = np.array([i < m and bool((self.active >> i) & 1) for i in range(n)])
        self.other = ~(self.tgt | self.act)

    def __call__(self, t):
        """(q_d*, dq_d*, ddq_d*, q_d) at t."""
        c = self.ctl
        desired(c.rp, c.coords.rows, c.coords.offsets, c.n, float(t), self.rec[0], c.cp,
                self.cw)
        cw = self.cw
        return cw.q_d_star.copy(), cw.dq_d_star.copy(), cw.ddq_d_star.copy(), cw.qd.copy()

    def cubic_accel(self):
        """ddq_d* of the cubic (14)-(15) at t' = 0 (value -6 A / descent², A = a0 + depth)."""
        A = self.q0 + self.depth
        return -6.0 * A / self.descent ** 2


@pytest.fixture(params=list(APPROACH_CASES), scope="module")
def approach(request):
    return Approach(request.param)


def test_approach_starts_on_the_reference(approach):
    """[MB08, §4.2]: q_d*(tau0) = q^nc(tau0), dq_d*(tau0) = dq^nc(tau0)."""
    qs, dqs, _, _ = approach(approach.tau0)
    np.testing.assert_allclose(qs, approach.q0, atol=1e-12)
    np.testing.assert_allclose(dqs, approach.dq0, atol=1e-12)


def test_deceleration_ends_at_rest(approach):
    """q_d*(tau0 + delta) = q^nc(tau0) and dq_d*(tau0 + delta) = 0."""
    qs, dqs, _, _ = approach(approach.tau0 + approach.delta)
    np.testing.assert_allclose(qs, approach.q0, atol=1e-12)
    np.testing.assert_allclose(dqs, 0.0, atol=1e-9)


def test_remark5_at_tau1(approach):
    """Remark 5 (1): q_d*^i(tau1) = -depth, dq_d*^i(tau1) = 0 on the approached walls; the
    walls already active stay at 0 and the other coordinates are frozen (16)."""
    for t in (approach.tau1, approach.tau1 + 0.2):
        qs, dqs, ddqs, _ = approach(t)
        np.testing.assert_allclose(qs[approach.tgt], -approach.depth, atol=1e-12)
        np.testing.assert_allclose(dqs[approach.tgt], 0.0, atol=1e-12)
        np.testing.assert_allclose(qs[approach.act], 0.0, atol=0)
        np.testing.assert_allclose(qs[approach.other], approach.q0[approach.other], atol=0)


def test_frozen_coordinates_and_qd_equals_qs(approach):
    """(16) on (tau0 + delta, tau1]: the non-approached coordinates are frozen at q^nc(tau0)
    (active walls at 0), at rest; and q_d = q_d* in the approach phase."""
    ts = np.linspace(approach.tau0 + approach.delta + 1e-9, approach.tau1 + 0.1, 501)
    for t in ts:
        qs, dqs, ddqs, qd = approach(t)
        np.testing.assert_array_equal(qs[~approach.tgt], approach.q0[~approach.tgt])
        np.testing.assert_array_equal(dqs[~approach.tgt], 0.0)
        np.testing.assert_array_equal(ddqs[~approach.tgt], 0.0)
        np.testing.assert_array_equal(qd, qs)
    for t in np.linspace(approach.tau0, approach.tau0 + approach.delta, 51):
        qs, _, _, qd = approach(t)
        np.testing.assert_array_equal(qd, qs)
        np.testing.assert_array_equal(qs[approach.act], 0.0)


def _jumps(f, b, eta=1e-9):
    L, R = f(b - eta), f(b + eta)
    return [R[k] - L[k] for k in range(3)]


def test_c1_at_end_of_deceleration_with_reported_acceleration_jump(approach):
    """At tau0 + delta value and velocity are continuous (the re-timing ends at rest and the
    cubic starts with zero slope). The printed formulas are C¹, not C², there: the second
    derivative jumps from ``2 dq^nc(tau0) / delta`` (sigma''(delta) = 2/delta) to the cubic's
    ``-6 (a0 + depth) / descent²`` on the approached walls (0 elsewhere). Measured: floor
    jump (-0.833, +0.251) m/s², corner3's wall -0.306 m/s²; the closed form is matched to
    1e-6."""
    b = approach.tau0 + approach.delta
    dv, dd, dacc = _jumps(approach, b)
    np.testing.assert_allclose(dv, 0.0, atol=1e-12)
    np.testing.assert_allclose(dd, 0.0, atol=1e-7)   # |ddq| * 2 eta ~ 1e-8
    left = 2.0 * approach.dq0 / approach.delta
    right = np.where(approach.tgt, approach.cubic_accel(), 0.0)
    np.testing.assert_allclose(dacc, right - left, atol=1e-6)
    assert np.abs(dacc).max() > 1e-3  # the jump is real (>> atol): q_d* is not C² at tau0 + delta


def test_c1_at_tau1_with_reported_acceleration_jump(approach):
    """At tau1 (Remark 5): value -depth and zero velocity on both sides; the cubic arrives
    with ddq = +6 (a0 + depth)/descent² and the constant -depth has 0: a jump of
    -6 (a0 + depth)/descent² (floor: -3.33 m/s², corner3's wall: -4.0 m/s²)."""
    dv, dd, dacc = _jumps(approach, approach.tau1)
    np.testing.assert_allclose(dv, 0.0, atol=1e-12)
    np.testing.assert_allclose(dd, 0.0, atol=1e-7)
    np.testing.assert_allclose(dacc, np.where(approach.tgt, approach.cubic_accel(), 0.0),
                               atol=1e-6)


def test_acceleration_jump_at_tau0(approach):
    """Also at tau0 the re-timing sigma(u) = u (u - delta)²/delta² has sigma''(0) = -4/delta:
    ddq_d*(tau0+) = ddq^nc(tau0) - 4 dq^nc(tau0)/delta (floor: +5.0 m/s² on the gap)."""
    _, _, ddqs, _ = approach(approach.tau0)
    np.testing.assert_allclose(ddqs, approach.ddq0 - 4.0 * approach.dq0 / approach.delta,
                               atol=1e-10)


def test_approach_derivatives_are_consistent(approach):
    """Inside each smooth piece, dq_d* and ddq_d* are the derivatives of q_d* and dq_d*
    (central differences on a 1e-5 s grid: error ~|q'''| dt²/6; measured <= 3.7e-9 for the
    velocity, 1.9e-8 for the acceleration; tolerance 1e-6)."""
    a = approach
    dt = 1e-5
    pieces = [(a.tau0, a.tau0 + a.delta), (a.tau0 + a.delta, a.tau1)]
    for lo, hi in pieces:
        ts = np.arange(lo + 2 * dt, hi - 2 * dt, dt)
        Q, D, A = (np.array(x) for x in zip(*[a(t)[:3] for t in ts]))
        np.testing.assert_allclose((Q[2:] - Q[:-2]) / (2 * dt), D[1:-1], rtol=0, atol=1e-6)
        np.testing.assert_allclose((D[2:] - D[:-2]) / (2 * dt), A[1:-1], rtol=0, atol=1e-6)


def test_impacts_phase_desired_values():
    """After t0 [MB08, §4.2, end]: (q_d)_p = (dq_d)_p = 0 while q_d* stays at -depth (the
    s-bar of U_t); the other coordinates frozen."""
    a = Approach("corner3-wall")
    a.rec[0]["phase"] = int(Phase.IMPACTS)
    qs, dqs, _, qd = a(a.tau1 - 0.1)
    np.testing.assert_array_equal(qd[a.tgt | a.act], 0.0)
    np.testing.assert_array_equal(qs[a.tgt], -a.depth)
    np.testing.assert_array_equal(qs[a.act], 0.0)
    np.testing.assert_array_equal(qd[a.other], a.q0[a.other])
    np.testing.assert_array_equal(a.cw.dqd, 0.0)


# ========================================================================================
# take-off: q_r* of (26) [MB08, Prop. 4 (ii)]
# ========================================================================================
#: (scenario, active mask at t_d, released mask): the floor's take-off; corner3's take-off
#: from the floor with the wall kept.
TAKEOFF_CASES = {"floor": ("floor", 0b01, 0b01), "corner3-floor": ("corner3", 0b11, 0b01)}
A_TAKEOFF = 1.7  # q_r*''(t_d+) [m/s²], any a > 0


@pytest.fixture(params=list(TAKEOFF_CASES), scope="module")
def takeoff(request):
    name, active, release = TAKEOFF_CASES[request.param]
    ctl = controller(name)
    t_d = 2 * ctl.reference.period + ctl.crossing_times()["floor"][1]  # re-entry of q^nc
    rec = new_state()
    st = rec[0]
    st["phase"], st["active"], st["release"], st["t_d"] = int(Phase.TAKEOFF), active, release, t_d
    st["t_blend"] = -np.inf
    cw = make_ctrl_work(ctl.n, ctl.m)
    cw.a_takeoff[:] = A_TAKEOFF
    takeoff_coefficients(ctl.rp, ctl.coords.rows, ctl.coords.offsets, ctl.n, t_d, ctl.cp, cw)
    rel = np.array([i < ctl.m and bool((release >> i) & 1) for i in range(ctl.n)])

    def at(t):
        desired(ctl.rp, ctl.coords.rows, ctl.coords.offsets, ctl.n, float(t), rec[0], ctl.cp, cw)
        return cw.q_d_star.copy(), cw.dq_d_star.copy(), cw.ddq_d_star.copy(), cw.qd.copy()

    return ctl, t_d, rel, active & ~release, at


def test_takeoff_quintic_boundary_conditions(takeoff):
    """(26): q_r*(t_d) = 0, dq_r*(t_d) = 0, ddq_r*(t_d+) = a; at t_d + eps value, velocity
    and acceleration equal q^nc's (C² junction). Kept walls stay at 0, the rest is q^nc."""
    ctl, t_d, rel, kept, at = takeoff
    eps = ctl.cp.epsilon
    assert abs(reference_q(ctl, t_d)[0][rel][0]) < 1e-12  # t_d is the re-entry of q^nc
    qs, dqs, ddqs, qd = at(t_d)
    np.testing.assert_allclose(qs[rel], 0.0, atol=1e-15)
    np.testing.assert_allclose(dqs[rel], 0.0, atol=1e-15)
    np.testing.assert_allclose(ddqs[rel], A_TAKEOFF, rtol=1e-12)
    np.testing.assert_array_equal(qd, qs)
    qe, dqe, ddqe = reference_q(ctl, t_d + eps, kept)
    qs, dqs, ddqs, _ = at(t_d + eps)
    np.testing.assert_allclose(qs, qe, atol=1e-12)
    np.testing.assert_allclose(dqs, dqe, atol=1e-11)
    np.testing.assert_allclose(ddqs, ddqe, atol=1e-9)
    for t in np.linspace(t_d, t_d + eps, 11):
        qs, dqs, ddqs, _ = at(t)
        qe, dqe, ddqe = reference_q(ctl, t, kept)
        np.testing.assert_allclose(qs[~rel], qe[~rel], atol=1e-12)


def test_takeoff_derivatives_are_consistent(takeoff):
    """The quintic's dq, ddq are its derivatives (1e-5 s central differences; measured
    <= 3e-9 for the velocity, 1.9e-7 for the acceleration; tolerance 1e-6)."""
    ctl, t_d, rel, _, at = takeoff
    dt = 1e-5
    ts = np.arange(t_d + 2 * dt, t_d + ctl.cp.epsilon - 2 * dt, dt)
    Q, D, A = (np.array(x) for x in zip(*[at(t)[:3] for t in ts]))
    np.testing.assert_allclose((Q[2:] - Q[:-2]) / (2 * dt), D[1:-1], rtol=0, atol=1e-6)
    np.testing.assert_allclose((D[2:] - D[:-2]) / (2 * dt), A[1:-1], rtol=0, atol=1e-6)


# ========================================================================================
# Theorem 1 (b): V decays on free motion
# ========================================================================================
H_FINE = 1e-4


@pytest.fixture(scope="module")
def floor_fine(scenario_run):
    """One floor cycle at h = 1e-4 with every step in the trace (102 000 samples)."""
    return scenario_run("floor", H_FINE, cycles=1, log_every=1)


def free_segment(res, margin=0.01):
    """Sample indices of the first free phase [0, tau0 - margin], with both neighbours in
    the trace (central differences)."""
    tr = res.trace
    tau0 = float(res.transitions["tau0"][0])
    k = np.flatnonzero((tr.phase == Phase.FREE) & (tr.t < tau0 - margin))
    assert tr.t[k[-1]] > 4.0  # a long segment
    assert not tr.impact[k].any()
    return k[1:-1]


def test_lyapunov_decays_at_rate_gamma_on_free_motion(floor_fine):
    """[MB08, §7 (b)]: dV/dt <= -gamma V with gamma^{-1} = max{lmax(M_q)(1 + 2 g2)/(2 g1),
    (lmax(M_q)(g2 + 2) + 2 g1)/(2 g1 g2)}, lmax over the segment. dV/dt by central
    differences of the h = 1e-4 trace. Measured: lmax = 7.58, gamma = 0.141, and the worst
    (dV/dt + gamma V)/V = -2.02 (actual decay rate >= 2.16 > gamma): the bound holds with a
    wide margin. Slack 1e-2 V (5x the measured 2e-3 relative error of the finite-difference
    dV/dt, see the next test)."""
    res = floor_fine
    tr, cfg = res.trace, res.controller.config
    g1, g2 = cfg.gamma1, cfg.gamma2
    k = free_segment(res)
    dV = (tr.V[k + 1] - tr.V[k - 1]) / (2 * H_FINE)
    lmax = max(np.linalg.eigvalsh(res.controller.coords.M_q(tr.theta[i])).max()
               for i in k[::200])
    gamma = 1.0 / max(lmax * (1 + 2 * g2) / (2 * g1), (lmax * (g2 + 2) + 2 * g1) / (2 * g1 * g2))
    assert 0.1 < gamma < 0.2  # 0.141 for this arm
    assert tr.V[k[0]] > 1e4 * tr.V[k[-1]]  # V decays over orders of magnitude
    margin = (dV + gamma * tr.V[k]) / tr.V[k]
    assert margin.max() <= 1e-2


def test_lyapunov_derivative_identity_on_free_motion(floor_fine):
    """The identity behind (b): dV/dt = -gamma1 |dq~|² - gamma1 gamma2² |q~|², with q~ = q - q_d
    from the trace and all derivatives by central differences. Measured relative error:
    median 5e-5, max 2.1e-3 (where V ~ 1e-6 and the O(h) scheme's error shows); tolerance
    1e-2."""
    res = floor_fine
    tr, cfg = res.trace, res.controller.config
    k = free_segment(res)
    qt = tr.q - tr.qd
    dqt = (qt[k + 1] - qt[k - 1]) / (2 * H_FINE)
    dV = (tr.V[k + 1] - tr.V[k - 1]) / (2 * H_FINE)
    pred = -cfg.gamma1 * (dqt ** 2).sum(1) - cfg.gamma1 * cfg.gamma2 ** 2 * (qt[k] ** 2).sum(1)
    np.testing.assert_allclose(dV, pred, rtol=1e-2)


# ========================================================================================
# Prop. 2-4: the contact force
# ========================================================================================
def phase_runs(phase):
    """(start, stop) index ranges of the runs of equal phase."""
    cut = np.flatnonzero(np.diff(phase)) + 1
    starts = np.r_[0, cut]
    stops = np.r_[cut, phase.size]
    return list(zip(starts, stops))


def constrained_samples(trace, skip: int):
    """Indices of CONSTRAINED samples, without the first ``skip`` of each run (the one-step
    force loop's transient: its error is multiplied by -K_f per step)."""
    idx = [np.arange(a + skip, b) for a, b in phase_runs(trace.phase)
           if trace.phase[a] == Phase.CONSTRAINED]
    return np.concatenate(idx)


def floor_release_ramp(res, t):
    """C1 (t_d - t) of the floor, t_d its next re-entry instant of q^nc (the floor is the
    first wall released in every scenario) [MB08, Prop. 4 (i)]."""
    ctl = res.controller
    T = ctl.reference.period
    t_entry = ctl.crossing_times()["floor"][1]
    t_d = t_entry + T * np.ceil((t - t_entry) / T - 1e-9)
    return np.maximum(ctl.config.c1 * (t_d - t), 0.0)


def split_walls(res, k):
    """For samples k: a boolean (K, m) mask of the walls whose designed force is tracked,
    and the kept wall of a two-wall take-off (floor released, wall kept at C2)."""
    tr = res.trace
    design = tr.lam_design[k]
    tracked = design > 0.0
    two = tracked.all(axis=1) if res.controller.m == 2 else np.zeros(k.size, bool)
    kept = np.zeros_like(tracked)
    if two.any():
        # the released wall is the floor, its design the ramp C1 (t_d - t) of (23)
        np.testing.assert_allclose(design[two, 0], floor_release_ramp(res, tr.t[k][two]),
                                   atol=1e-9)
        np.testing.assert_allclose(design[two, 1], res.controller.config.c2, atol=0)
        kept[two, 1] = True
    return tracked & ~kept, kept, two


#: CONSTRAINED samples skipped at the start of each run of the 2 ms trace (6 ms): the force
#: loop's transient is ~1.7 N * 0.5^k after k steps, < 1e-15 N after 60 steps of 1e-4 s.
FORCE_SKIP = 3


@pytest.mark.parametrize("name", NAMES)
def test_realised_force_equals_design(scenario_run, name):
    """Prop. 2-4: lambda = beta, C1 (t_d - t) or C2 on the walls it is designed for (single
    wall, or the released wall of a take-off from the corner), at h = 1e-4. The one-step
    delay of the measured force makes a ramp of slope C1 lag by
    ``C1 h K_f / (1 + K_f)`` = 5.0e-5 N: measured 99.9 % quantile 5.0e-5 (floor), 5.07e-5
    (corner), 5.17e-5 (corner3); tolerance 2 C1 h = 3e-4 N. The maximum is the same except
    on corner3: 6.5e-4 N in 2 of 54 460 samples, single-step kicks when the simulator's
    gap-drift correction switches on (gap crossing 0 at 1e-12 m); tolerance 2e-3 N. No
    impact within a constrained phase."""
    res = scenario_run(name, H_FINE)
    tr, cfg = res.trace, res.controller.config
    k = constrained_samples(tr, FORCE_SKIP)
    tracked, _, _ = split_walls(res, k)
    err = np.abs(tr.lam[k] - tr.lam_design[k])[tracked]
    assert err.size > 10_000
    assert np.quantile(err, 0.999) <= 2 * cfg.c1 * H_FINE
    assert err.max() <= 2e-3


# At h = 1e-3 the wall alone once chattered here (its O(h^2) gap drift balanced above the
# simulator's fixed 1e-8 m contact hold gap: 41 impacts in corner's cycle 0); the hold gap
# now grows with h^2 (sim.integrator.CONTACT_HOLD_ACC).


@pytest.mark.parametrize("name, h", [
    ("floor", 1e-3), ("corner", 1e-3), ("corner3", 1e-3),
    ("floor", 1e-4), ("corner", 1e-4), ("corner3", 1e-4)])
def test_no_impact_in_constrained_phases(scenario_run, name, h):
    """Prop. 2: on Omega_2k+1 the motion stays constrained (lambda_p > 0): no impact."""
    tr = scenario_run(name, h).trace
    k = constrained_samples(tr, 1)
    assert k.size > 10_000
    assert int(tr.impact[k].any(axis=1).sum()) == 0


@pytest.mark.parametrize("name", ["corner", "corner3"])
def test_kept_wall_force_equals_C2(scenario_run, name):
    res = scenario_run(name, H_FINE)
    tr = res.trace
    k = constrained_samples(tr, FORCE_SKIP)
    _, kept, two = split_walls(res, k)
    assert two.sum() > 100
    err = np.abs(tr.lam[k] - tr.lam_design[k])[kept]
    assert err.max() <= 2 * res.controller.config.c1 * H_FINE


def test_lambda_d_is_eq19_on_the_floor(floor_fine):
    """[MB08, (19)] with s_p = 0 and (ddq_e)_p = 0 (on the floor, p = 1, n - p = 1):
    lambda_d - C1 (t_d - t) = -Mbar/(1 + K_f) ([M^-1]_pp C_p,n-p + [M^-1]_p,n-p C_n-p,n-p
    + gamma1 [M^-1]_p,n-p) s_n-p, M = M_q, C = C_q from PaperCoordinates at the trace's
    theta, dtheta and s from central differences of theta, q, q_d. The code applies (23)
    with the ramp C1 (t_d - t) in place of beta (the phase ends with a take-off), and
    trace.lam_design is that ramp. Measured: (19) term up to 2.2e-3 N, error <= 2.6e-7 N
    (the neglected s_p ~ 5e-8 and the O(h²) differences); tolerance 1e-6 N."""
    res = floor_fine
    tr, cfg, pc = res.trace, res.controller.config, res.controller.coords
    g1, g2, kf = cfg.gamma1, cfg.gamma2, cfg.k_f
    t_d = float(res.transitions["t_d"][0])
    assert t_d == pytest.approx(10.0)
    k = np.flatnonzero((tr.phase == Phase.CONSTRAINED) & (tr.t < t_d - 0.01))
    k = k[100:-1:400]  # 10 ms after t_f, then every 40 ms
    np.testing.assert_allclose(tr.lam_design[k, 0], cfg.c1 * (t_d - tr.t[k]), atol=1e-12)
    h = H_FINE
    got, want = [], []
    for i in k:
        th = tr.theta[i]
        dth = (tr.theta[i + 1] - tr.theta[i - 1]) / (2 * h)
        dq = (tr.q[i + 1] - tr.q[i - 1]) / (2 * h)
        dqd = (tr.qd[i + 1] - tr.qd[i - 1]) / (2 * h)
        s = dq - dqd + g2 * (tr.q[i] - tr.qd[i])
        Mi = np.linalg.inv(pc.M_q(th))
        Cq = pc.C_q(th, dth)
        Mbar = 1.0 / Mi[0, 0]
        want.append(-Mbar / (1 + kf) * (Mi[0, 0] * Cq[0, 1] + Mi[0, 1] * Cq[1, 1]
                                         + g1 * Mi[0, 1]) * s[1])
        got.append(tr.lam_d[i, 0] - cfg.c1 * (t_d - tr.t[i]))
        assert abs(s[0]) < 1e-6  # s_p = 0 on the floor
    want = np.array(want)
    assert np.abs(want).max() > 1e-3  # the (19) term is resolved, not just ~0
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)


# ========================================================================================
# (35), detachment, phase order
# ========================================================================================
#: c of sigma_V(t_l) <= c h for l >= 1: the accounted jump is V over the impact step,
#: which includes O(h) of smooth flow. Measured max sigma_V_rest_max: floor -1.1e-6 (h=1e-3),
#: -6.2e-9 (h=1e-4); corner -1.1e-7, -4.9e-10; corner3 -6.4e-6, -6.2e-7: all < 0.
SIGMA_C = 1e-4


@pytest.mark.parametrize("h", [1e-3, 1e-4])
@pytest.mark.parametrize("name", NAMES)
def test_later_lyapunov_jumps_are_nonpositive(scenario_run, name, h):
    """(35): sigma_V(t_l) <= 0 for l >= 1, within c h."""
    tr = scenario_run(name, h).transitions
    assert (tr["n_impacts"] > 1).all()
    assert tr["sigma_V_rest_max"].max() <= SIGMA_C * h


@pytest.mark.parametrize("h", [1e-3, 1e-4])
@pytest.mark.parametrize("name", NAMES)
def test_no_impact_after_designed_detachment(scenario_run, name, h):
    """Prop. 4: the take-off is smooth, no wall is hit again after its t_d (before the next
    transition)."""
    res = scenario_run(name, h)
    tr = res.transitions
    assert (tr["detached"] != 0).sum() == 20 * res.controller.m  # every wall is released
    assert (tr["impacts_after_td"] == 0).all()
    table = res.cycle_table()
    assert len(table) == 20
    assert all(c["clean_detachment"] is True for c in table)


PATTERNS = {"floor": "FAICT", "corner": "FAICAICTCT", "corner3": "FAICAICTCT"}


@pytest.mark.parametrize("h", [1e-3, 1e-4])
@pytest.mark.parametrize("name", NAMES)
def test_phases_in_order(scenario_run, name, h):
    """Run-length sequence of trace.phase: floor F,A,I,C,T per cycle; corner and corner3
    F,A,I,C (floor), A,I,C (corner), T,C (wall), T per cycle; then free."""
    tr = scenario_run(name, h).trace
    assert np.all(np.diff(tr.t) > 0)  # a filled trace (no spare zero row)
    seq = "".join("FAICT"[int(tr.phase[a])] for a, _ in phase_runs(tr.phase))
    assert seq == PATTERNS[name] * 20 + "F"


def test_final_state_reads_back(scenario_run):
    res = scenario_run("corner", H_FINE)
    s = SwitchingState.from_record(res.final_state, res.controller.m)
    assert s.phase is Phase.FREE and s.cycle == 19 and s.active == ()
    assert s.t_d == pytest.approx(float(res.transitions["t_d"][-1]))


# ========================================================================================
# bad input
# ========================================================================================
@pytest.mark.parametrize("kwargs, match", [
    (dict(gamma1=0.0), r"gamma1 must be a finite number > 0, got 0\.0"),
    (dict(gamma1=-8.0), r"gamma1 must be a finite number > 0"),
    (dict(gamma2=0.0), r"gamma2 must be a finite number > 0"),
    (dict(gamma2=-1.0), r"gamma2 must be a finite number > 0"),
    (dict(psi=0.0), r"psi must be a finite number > 0"),
    (dict(epsilon=0.0), r"epsilon must be a finite number > 0"),
    (dict(epsilon=-0.1), r"epsilon must be a finite number > 0"),
    (dict(k_f=0.0), r"k_f must be in \(0, 1\), got 0\.0.*converges only for K_f < 1"),
    (dict(k_f=1.0), r"k_f must be in \(0, 1\), got 1\.0"),
    (dict(k_f=1.5), r"k_f must be in \(0, 1\)"),
    (dict(depth_law="alpha_sqrt_v1"), r"depth_law must be one of .*Did you mean "
                                      r"'alpha_sqrt_V1'\?"),
    (dict(depth_law="V31"), r"got 'V31'\. Did you mean 'V13'\?"),
    (dict(depth_min=0.05, depth_max=0.05), r"depth_max must exceed depth_min"),
    (dict(grid_slack=-1e-9), r"grid_slack must be a finite number >= 0, got -1e-09"),
    (dict(grid_slack=float("nan")), r"grid_slack must be a finite number >= 0, got nan"),
    (dict(grid_slack=1e-4), r"expected 0 <= grid_slack < 1e-6 s, got 0\.0001\. Use 1e-9"),
])
def test_bad_controller_config(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        ControllerConfig(**kwargs)


TWO_LINK = ArmConfig.two_link()
FLOOR = (Wall.floor(),)


@pytest.mark.parametrize("arm, walls, ref, match", [
    # unreachable: the circle around (1.2, 0) is beyond l1 + l2 = 1 m
    (TWO_LINK, FLOOR, CircleReference(center=(1.2, 0.0), radius=0.1),
     r"outside the regular annulus \[0\.020, 0\.980\] m.*Move or shrink the circle"),
    # through the outer singularity (arm stretched at (1, 0))
    (TWO_LINK, FLOOR, CircleReference(center=(0.9, 0.0), radius=0.1),
     r"kinematic singularity: the point \[1\.0, 0\.0\]"),
    # through the inner singularity (the base, l1 = l2)
    (TWO_LINK, FLOOR, CircleReference(center=(0.05, 0.2), radius=0.2),
     r"kinematic singularity.*outside the regular annulus"),
    # m > n
    (ArmConfig(lengths=(1.0,), masses=(1.0,), inertias=(1.0,)),
     (Wall.floor(), Wall.x_max(0.7)), CircleReference(),
     r"m = 2 walls exceed n = 1 degrees of freedom.*at most 1 walls or a longer arm"),
    # two parallel floors
    (TWO_LINK, (Wall.floor(0.0), Wall.floor(-0.1)), CircleReference(),
     r"wall normals \(0\.0, 1\.0\) and \(0\.0, 1\.0\) are dependent.*meet at a corner"),
    # corner3 with the end effector pointing back (phi = pi): the wrist is out of reach
    (SCENARIOS["corner3"].arm, SCENARIOS["corner3"].walls,
     replace(SCENARIOS["corner3"].reference, extra=(math.pi,)),
     r"needs an impossible or singular posture.*orientation 3\.142 rad.*Change the orientation"),
    # a three-link arm without its orientation coordinate
    (SCENARIOS["corner3"].arm, SCENARIOS["corner3"].walls,
     replace(SCENARIOS["corner3"].reference, extra=()),
     r"3-link arm needs 1 extra reference coordinate"),
], ids=["unreachable", "outer-singularity", "inner-singularity", "m>n", "dependent-walls",
        "corner3-posture", "corner3-no-extra"])
def test_bad_task(arm, walls, ref, match):
    with pytest.raises(ConfigError, match=match):
        TrackingController(arm, walls, ref)


def test_paper_coordinates_refuse_m_greater_than_n():
    one = ArmConfig(lengths=(1.0,), masses=(1.0,), inertias=(1.0,))
    with pytest.raises(ConfigError, match="exceed n = 1"):
        PaperCoordinates(one, [Wall.floor(), Wall.x_max(0.7)])


def test_circle_that_never_meets_the_wall_is_tracked_in_free_motion():
    """Allowed: the circle (0.65, 0.2), r = 0.1 stays 0.1 m above the floor. From a 3 cm
    offset it is tracked in free motion for two periods: no transition, no contact, V
    decays from 9.2e-2 to 1.1e-10 (measured, h = 1e-3); asserted: by 1e6."""
    sc = SCENARIOS["floor"]
    ref = CircleReference(center=(0.65, 0.2), radius=0.1, period=10.0)
    ctl = TrackingController(sc.arm, sc.walls, ref, sc.controller)
    assert all(math.isnan(x) for x in ctl.crossing_times()["floor"])
    theta0 = ctl.initial_state_on_reference(offset=(0.0, 0.03))
    res = run_closed_loop(ctl, SimConfig(h=1e-3), theta0, duration=2 * ref.period)
    assert res.transitions.size == 0 and res.cycle_table() == []
    assert np.all(res.trace.phase == Phase.FREE)
    assert res.trace.gap.min() > 0.09
    assert res.trace.V[-1] < 1e-6 * res.trace.V[0]


# ========================================================================================
# the depth of (14)
# ========================================================================================
def _set_depth(cfg: ControllerConfig, V: float, V1: float) -> float:
    sc = SCENARIOS["floor"]
    cp = TrackingController(sc.arm, sc.walls, sc.reference, cfg).cp
    rec, stats = new_state(), new_stats(1)
    rec[0]["row"] = 0
    set_depth(rec[0], stats, cp, V, V1)
    assert stats[0]["depth"] == rec[0]["depth"] and stats[0]["V_tau0"] == V
    return float(rec[0]["depth"])


@pytest.mark.parametrize("law, V, V1, expected", [
    # V13: phi V^(1/3), phi = 100, clamped to [0.03, 0.05]
    ("V13", 6.4e-11, 1.0, 100 * 4e-4),      # 0.04: inside the bounds (V1 is not used)
    ("V13", 1e-12, 1.0, 0.03),               # 0.01 -> depth_min
    ("V13", 1e-6, 0.0, 0.05),                # 1.0 -> depth_max
    ("V13", 0.0, 0.0, 0.03),                 # V(tau0) = 0: depth_min, not 0
    # alpha_sqrt_V1: alpha sqrt(V1), alpha = 100
    ("alpha_sqrt_V1", 1.0, 1.6e-7, 100 * 4e-4),   # 0.04 (V is not used)
    ("alpha_sqrt_V1", 1.0, 1e-8, 0.03),           # 0.01 -> depth_min
    ("alpha_sqrt_V1", 0.0, 1e-6, 0.05),           # 0.1 -> depth_max
])
def test_depth_laws_known_answers(law, V, V1, expected):
    cfg = replace(SCENARIOS["floor"].controller, depth_law=law)
    assert _set_depth(cfg, V, V1) == pytest.approx(expected, rel=1e-12)


def test_depth_V13_in_runs(scenario_run):
    """The default law in the runs: depth = clip(phi V(tau0)^(1/3), depth_min, depth_max)
    from transitions['V_tau0'] and ['depth'], over transitions that hit both bounds and
    the interior (corner3: 0.0393 m)."""
    seen = set()
    for name in NAMES:
        res = scenario_run(name, H_FINE)
        cfg = res.controller.config
        tr = res.transitions
        raw = cfg.phi * tr["V_tau0"] ** (1.0 / 3.0)
        np.testing.assert_allclose(tr["depth"], np.clip(raw, cfg.depth_min, cfg.depth_max),
                                   rtol=1e-12)
        seen |= {"low" if r < cfg.depth_min else "high" if r > cfg.depth_max else "in"
                 for r in raw}
    assert seen == {"low", "high", "in"}


def test_depth_alpha_sqrt_V1_in_a_run():
    """The authors' law: depth = alpha sqrt(V1(tau0)) (V1 = s' M s / 2 <= V). With alpha = 40
    the first floor transition gets 0.0446 m (inside the bounds), where V13 gives 0.05."""
    sc = SCENARIOS["floor"]
    sc = replace(sc, controller=replace(sc.controller, depth_law="alpha_sqrt_V1", alpha=40.0))
    res = run_scenario(sc, cycles=1, h=1e-3)
    st = res.final_state[0]
    row = res.transitions[0]
    cfg = sc.controller
    assert 0.0 < st["V1_tau0"] <= st["V_tau0"] == row["V_tau0"]
    expected = cfg.alpha * math.sqrt(st["V1_tau0"])
    assert cfg.depth_min < expected < cfg.depth_max
    assert row["depth"] == pytest.approx(expected, rel=1e-12)
    assert cfg.phi * row["V_tau0"] ** (1 / 3) > cfg.depth_max  # V13 would differ
    assert math.isfinite(row["t_f"])


def _on_reference_run(depth_min: float):
    """Floor task from the reference itself (q~ = 0, s = 0 at t = 0) with phi = 1e-3, so
    that phi V(tau0)^(1/3) ~ 1.5e-7 m: only depth_min keeps the transition short."""
    ctl = controller("floor", phi=1e-3, depth_min=depth_min)
    theta0 = ctl.initial_state_on_reference()
    ref = ctl.reference
    a = ref.start_angle
    dq0 = ctl.R @ (ref.radius * ref.omega * np.array([-math.sin(a), math.cos(a)]))
    dtheta0 = np.linalg.solve(ctl.coords.jacobian(theta0), dq0)
    return run_closed_loop(ctl, SimConfig(h=H_FINE), theta0, dtheta0, duration=2 * ref.period)


def test_depth_min_keeps_transitions_finite_as_V_tau0_vanishes():
    """Started exactly on the reference: V(0) ~ 0 and V(tau0) ~ 3.4e-12 (the O(h²) residual
    of the scheme), so phi V^(1/3) ~ 1.5e-7 m and depth = depth_min = 0.03 m: both
    transitions end, with the closed-form approach of depth_min. The control run with
    depth_min = 0 (depth 1.5e-7 m) has not even reached the wall at tau1: depth_min is what
    keeps lambda[I_k] bounded."""
    res = _on_reference_run(0.03)
    tr = res.transitions
    assert res.trace.V[0] < 1e-20
    assert len(tr) == 2 and (tr["V_tau0"] < 1e-10).all()
    assert (res.controller.config.phi * tr["V_tau0"] ** (1 / 3) < 1e-6).all()
    assert (tr["depth"] == 0.03).all()
    lam = tr["t_f"] - tr["tau0"]
    cfg = res.controller.config
    # derived: with d = depth_min the approach is the closed form for a0 <= psi (+ h and the
    # tracking error), the accumulation at least settle_time
    slowest = approach_time(delta=cfg.delta, descent=cfg.descent, depth=0.03, a0=cfg.psi)
    assert np.all(np.isfinite(lam))
    assert np.all(tr["t0"] - tr["tau0"] <= slowest + H_FINE + 1e-3)
    assert np.all(tr["t_f"] - tr["t0"] >= cfg.settle_time - 1e-9)
    # depth_min = 0: q_d* never dives, the arm has not reached the wall when the
    # transition's deadline comes (tau0 + 2 (delta + descent)), and the run ends there
    from controllers.closed_loop import TransitionTimeoutError

    with pytest.raises(TransitionTimeoutError, match="transition_timeout .* still in phase "
                                                     "APPROACH at its deadline") as info:
        _on_reference_run(0.0)
    lam0 = info.value.result.transitions
    assert not np.isfinite(lam0["t0"][-1])  # never reached the wall
    assert lam0["t_deadline"][-1] == pytest.approx(
        lam0["tau0"][-1] + 2 * (cfg.delta + cfg.descent))
    assert info.value.failure == "transition_timeout"
