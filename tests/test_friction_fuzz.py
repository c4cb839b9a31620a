"""A fuzz of the frictional step (issue 30): random arms, tilted walls, corners, mu, e, h
and velocity scales, each step checked against the textbook LCP rebuilt here from the model
alone (not through the project's certificate), the report's invariants, and every refusal
against the enumeration of all complementary index sets.

The trials (:func:`random_trial`): a point mass or an arm of 1-3 links with random lengths,
masses and inertias, gravity on or off, a random posture with the tip on one wall (a tilted
line through it) or in a corner of two (one of them frictionless in a tenth of the
corners), mu in [0, 2], e in [0, 1], h in {1e-3, 1e-4, 1e-5}, the default or the standard
impact law, joint velocities of scale 10^U(-8, 1.5) (and a few at 1e-320 without gravity
or torque: an LCP at denormal scale), random torques; three explicit steps each, under
``frictional_impact_law="newton"`` and ``"dissipative"`` from the same state.

For each frictional step (an active wall with mu > 0), with the LCP's matrix rebuilt from
the model and the step's own normal right-hand side (:func:`run_trial`):

* accepted: the report's ``z = (P_n, max(P_t, 0), max(-P_t, 0), |ydot_t^{k+1}|)`` solves
  the unscaled textbook LCP (docs/friction.md) of Newton's law, or of the plastic law
  ``b_n <- max(b_n, H_n^T v_free)`` if the step fell back to it, to 1e-9 with the scales of
  the impulses (:func:`textbook_violation`);
* the report's invariants hold exactly (:func:`invariant_violations`);
* refused: an enumeration of all complementary index sets (:func:`solvable`) finds no
  solution of the Newton LCP nor of the plastic one; a plastic fallback of the Newton law
  is counted as a refusal of the Newton LCP too (it must have no solution);
* the impulse work: ``sum_i rep.work[i]`` equals ``T(v^{k+1}) - T(v_free)``; an impact step
  whose kinetic energy grows by more than 1e-9 of it (plus the round-off of the impulses'
  terms) is energy-creating.

``benchmarks/fuzz_friction.py`` runs more seeds and prints the counts.
"""

from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np
import pytest

from sim import (
    ArmConfig,
    ConfigError,
    ImpactLCPError,
    Model,
    PointMassConfig,
    SimConfig,
    Simulator,
    Slip,
    Wall,
)
from sim.friction import STATE_P, STATE_PLASTIC, STATE_STEPS, tangent
from sim.lcp import max_growth

#: the textbook check's tolerance (10 times the certificate's: the report is cleaned and
#: v^{k+1} evaluated again)
TEXTBOOK_TOL = 1e-9
#: an impact step creates energy if T(v^{k+1}) - T(v_free) exceeds this fraction of T
ENERGY_TOL = 1e-9
TINY = float(np.finfo(float).tiny)
EPS = float(np.finfo(float).eps)
LAWS = ("newton", "dissipative")


@dataclasses.dataclass
class Trial:
    model_config: object
    walls: list
    config: SimConfig
    theta: np.ndarray
    dtheta: np.ndarray
    torque: np.ndarray


def random_trial(rng) -> Trial:
    """One random frictional contact (module docstring), drawn again while the simulator
    refuses it (a tip at full reach: its walls are out of reach by round-off)."""
    while True:
        trial = _draw_trial(rng)
        try:
            Simulator(Model(trial.model_config), trial.walls, trial.config)
        except ConfigError:
            continue
        return trial


def _draw_trial(rng) -> Trial:
    n = int(rng.integers(0, 4))                  # 0: the point mass
    gravity = bool(rng.uniform() < 0.6)
    denormal = rng.uniform() < 0.05
    if denormal:
        gravity = False
    if n == 0:
        mc = PointMassConfig(mass=float(rng.uniform(0.1, 5.0)), gravity=gravity)
        theta = rng.uniform(-1.0, 1.0, 2)
    else:
        lengths = tuple(float(x) for x in rng.uniform(0.2, 0.8, n))
        masses = tuple(float(x) for x in rng.uniform(0.2, 3.0, n))
        inertias = tuple(m * l * l / 12 * float(rng.uniform(0.5, 4.0))
                         for m, l in zip(masses, lengths))
        mc = ArmConfig(lengths=lengths, masses=masses, inertias=inertias, gravity=gravity)
        theta = rng.uniform(-np.pi, np.pi, n)
    model = Model(mc)
    tip = model.fk(theta)

    def wall(angle, name):
        normal = (float(np.cos(angle)), float(np.sin(angle)))
        mu = 0.0 if rng.uniform() < 0.1 else float(rng.uniform(0.0, 2.0))
        return Wall(normal, float(np.dot(normal, tip)) + 1e-13, float(rng.uniform(0.0, 1.0)),
                    name, mu)

    a0 = np.pi / 2 + rng.uniform(-1.2, 1.2) if rng.uniform() < 0.7 else rng.uniform(0, 2 * np.pi)
    walls = [wall(a0, "w0")]
    if rng.uniform() < 0.45:                     # a corner
        walls.append(wall(a0 + rng.choice([-1, 1]) * rng.uniform(0.3, np.pi - 0.3), "w1"))
    if not any(w.mu > 0 for w in walls):
        walls[0] = dataclasses.replace(walls[0], mu=float(rng.uniform(0.05, 2.0)))
    h = float(rng.choice([1e-3, 1e-4, 1e-5]))
    config = SimConfig(h=h) if rng.uniform() < 0.5 else SimConfig.standard_newton(h=h)
    nq = 2 if n == 0 else n
    if denormal:
        dtheta = rng.normal(0.0, 1.0, nq) * 1e-320
        torque = np.zeros(nq)
    else:
        dtheta = rng.normal(0.0, 1.0, nq) * 10.0 ** rng.uniform(-8, 1.5)
        torque = rng.normal(0.0, 5.0, nq) if rng.uniform() < 0.7 else np.zeros(nq)
    return Trial(mc, walls, config, theta, dtheta, torque)


def free_velocity(model, theta, dtheta, u, h):
    """``v_free = v + h M^{-1} (u - C(theta, v) v - G(theta))`` (the explicit scheme)."""
    f = u - model.coriolis_vector(theta, dtheta) - model.G(theta)
    return dtheta + h * np.linalg.solve(model.M(theta), f)


def normal_velocity(J, walls, act, v):
    """``H_n^T v`` of the walls ``act``, summed as the step sums it (``H = J^T n``, then
    ``sum_k H_k v_k``): it cancels at rest, and its rounding decides the plastic law's
    ``max(b_n, H_n^T v_free)``."""
    out = []
    for i in act:
        H = J[0] * walls[i].normal[0] + J[1] * walls[i].normal[1]
        y = 0.0
        for k in range(v.shape[0]):
            y += H[k] * v[k]
        out.append(y)
    return np.array(out)


def textbook_lcp(model, theta, walls, act, v_free, b_n):
    """The unscaled frictional LCP of the active walls ``act`` at ``theta``:
    ``z = (P_n (p), beta_+ (f), beta_- (f), sigma (f))`` over the f frictional ones."""
    J = model.jacobian(theta)
    Minv = np.linalg.inv(model.M(theta))
    fr = [k for k, i in enumerate(act) if walls[i].mu > 0]
    p, f = len(act), len(fr)
    Hn = np.array([J.T @ np.array(walls[i].normal) for i in act]).T
    Ht = np.array([J.T @ tangent(walls[act[k]].normal) for k in fr]).T.reshape(-1, f)
    Ann, Ant = Hn.T @ Minv @ Hn, Hn.T @ Minv @ Ht
    Atn, Att = Ht.T @ Minv @ Hn, Ht.T @ Minv @ Ht
    E = np.zeros((f, p))
    for c, k in enumerate(fr):
        E[c, k] = walls[act[k]].mu
    Zpf, Zff, eye = np.zeros((p, f)), np.zeros((f, f)), np.eye(f)
    A = np.block([[Ann, Ant, -Ant, Zpf], [Atn, Att, -Att, eye], [-Atn, -Att, Att, eye],
                  [E, -eye, -eye, Zff]])
    vt = Ht.T @ v_free
    return A, np.concatenate([b_n, vt, -vt, np.zeros(f)]), fr, Ht


def textbook_violation(A, b, z, n_impulses, w_floor=0.0):
    """The largest violation of ``0 <= z ⟂ A z + b >= 0``, relative to the scales of the
    impulses ``z[:n_impulses]`` (not the multipliers sigma): ``max(-w_i) / s_w`` and
    ``|z_i w_i| / (s_z s_w)``, ``s_z = max |z_imp|``, ``s_w`` the largest of ``|b|`` and
    the velocity rows' terms ``sum_j |A_ij z_j|`` (``i, j < n_impulses``: the cone rows
    ``mu P_n - beta_+ - beta_-`` are impulses, not velocities); ``inf`` for a negative
    ``z``. ``w_floor``: a velocity below which ``w`` is not known (the rounding of
    ``b = H^T v`` and of ``H_t^T v^{k+1}``)."""
    if np.any(z < 0):
        return np.inf
    w = A @ z + b
    s_z = np.abs(z[:n_impulses]).max(initial=0.0)
    s_w = max(np.abs(b).max(initial=0.0), w_floor, (np.abs(A[:n_impulses, :n_impulses])
                                                    @ np.abs(z[:n_impulses])).max(initial=0.0))
    s_w += TINY
    prod = np.abs(z * w)
    comp = 0.0 if not prod.any() else (np.inf if s_z == 0 else prod.max() / (s_z * s_w))
    return max(0.0, float(-w.min() / s_w), comp)


def invariant_violations(rep, walls, vt_new) -> list[str]:
    """The report's invariants that fail (``vt_new[i]``: wall i's ``H_t^T v^{k+1}``)."""
    bad = []
    for i, w in enumerate(walls):
        P, P_t, slip = rep.P[i], rep.P_t[i], rep.slip[i]
        if not P >= 0:
            bad.append(f"wall {i}: P_n = {P} < 0")
        if (P == 0 or w.mu == 0 or not rep.active[i]) and (P_t != 0 or slip != Slip.NONE):
            bad.append(f"wall {i}: P_t = {P_t}, slip {slip} without a frictional load")
        if not abs(P_t) <= w.mu * P:
            bad.append(f"wall {i}: |P_t| = {abs(P_t)} > mu P_n = {w.mu * P}")
        if P > 0 and w.mu > 0 and slip == Slip.NONE:
            bad.append(f"wall {i}: loaded frictional contact reported NONE")
        if slip == Slip.SLIP_POS and not (P_t == -w.mu * P and vt_new[i] > 0):
            bad.append(f"wall {i}: SLIP_POS with P_t = {P_t}, mu P_n = {w.mu * P}, "
                       f"ydot_t = {vt_new[i]}")
        if slip == Slip.SLIP_NEG and not (P_t == w.mu * P and vt_new[i] < 0):
            bad.append(f"wall {i}: SLIP_NEG with P_t = {P_t}, mu P_n = {w.mu * P}, "
                       f"ydot_t = {vt_new[i]}")
    return bad


def solvable(A, b, n_impulses, tol=1e-10) -> bool:
    """Whether some complementary index set ``J`` solves the LCP: ``A_JJ z_J = -b_J``,
    ``z = 0`` off ``J``, with :func:`textbook_violation` at most ``tol`` (the step's
    acceptance, measured here) and a growth ``||A|| ||z|| / ||b||`` that float64 can
    certify (sim.lcp.max_growth). An enumeration of its own, not sim.lcp's."""
    m = b.shape[0]
    a_norm = np.abs(A).sum(axis=1).max()
    b_norm = np.abs(b).max()
    for mask in range(1 << m):
        J = [i for i in range(m) if (mask >> i) & 1]
        z = np.zeros(m)
        if J:
            # the least-norm solution: a rank-deficient A_JJ (a one-link arm's Delassus
            # matrix has rank 1) has solutions only if b_J is in its range, and solve()
            # returns round-off of size ||b|| / eps instead
            z[J] = np.linalg.lstsq(A[np.ix_(J, J)], -b[J], rcond=1e-12)[0]
        if not np.all(np.isfinite(z)) or a_norm * np.abs(z).max() > max_growth(m) * b_norm:
            continue
        if textbook_violation(A, b, np.maximum(z, 0.0) if np.all(z >= -tol * np.abs(z).max())
                              else z, n_impulses) <= tol:
            return True
    return False


def run_trial(trial: Trial, law: str, counts: Counter, failures: list, n_steps: int = 3):
    """Step ``trial`` under ``frictional_impact_law=law`` and add to ``counts``; a failed
    check appends its description to ``failures``.

    The LCP's matrix is rebuilt from the model; its normal right-hand side ``b_n`` is the
    step's own (``b``: the impact law's rules are tested in tests/test_impact_law.py; an
    independent ``b_n`` differs by the round-off of the gap, which the drift term
    ``k g / h`` multiplies by up to 5e4), and the free velocity the step's, checked
    against the model's to 1e-12."""
    model = Model(trial.model_config)
    walls = trial.walls
    config = dataclasses.replace(trial.config, frictional_impact_law=law)
    s = Simulator(model, walls, config)
    s.reset(trial.theta, trial.dtheta)
    counts["trials"] += 1
    state = s._view("fr_state")
    for _ in range(n_steps):
        theta, dtheta = s.theta.copy(), s.dtheta.copy()
        steps0, plastic0 = int(state[STATE_STEPS]), int(state[STATE_PLASTIC])
        J = model.jacobian(theta)
        v_model = free_velocity(model, theta, dtheta, trial.torque, config.h)
        counts["steps"] += 1
        try:
            rep = s.step(trial.torque)
        except ImpactLCPError:
            counts["frictional LCPs"] += 1
            counts["refused"] += 1
            # the failed step's index set (the report's flags were restored)
            act = [int(i) for i in s._view("idx")[:int(state[STATE_P])]]
            b_n = s._view("b")[:len(act)].copy()
            y_free = normal_velocity(J, walls, act, v_model)
            for b_use in (b_n, np.maximum(b_n, y_free)):
                A, b, fr, _Ht = textbook_lcp(model, theta, walls, act, v_model, b_use)
                if solvable(A, b, len(act) + 2 * len(fr)):
                    counts["refused but solvable"] += 1
                    failures.append(f"refused but solvable: {trial}")
                    break
            return
        if int(state[STATE_STEPS]) == steps0:
            continue                             # no frictional wall in the index set
        counts["frictional LCPs"] += 1
        counts["accepted"] += 1
        v_free = rep.v_free.copy()
        if not np.abs(v_free - v_model).max() <= 1e-12 * np.abs(v_model).max() + TINY:
            counts["v_free != the model's"] += 1
            failures.append(f"v_free {v_free} != {v_model}: {trial}")
        act = [int(i) for i in np.flatnonzero(rep.active)]
        b_n = s._view("b")[:len(act)].copy()
        y_free = normal_velocity(J, walls, act, v_free)
        plastic = int(state[STATE_PLASTIC]) > plastic0
        A, b, fr, Ht = textbook_lcp(model, theta, walls, act, v_free, b_n)
        if plastic:
            counts["plastic fallbacks"] += 1
            mus = sorted(walls[i].mu for i in act)
            kind = ("one wall" if len(act) == 1 else
                    "corner, one frictionless wall" if mus[0] == 0 else
                    "corner, mu1 mu2 < 1" if mus[0] * mus[1] < 1 else "corner, mu1 mu2 >= 1")
            counts[f"plastic fallbacks: {kind}"] += 1
            if len(act) == 1 and len(theta) >= 2 and not isinstance(trial.model_config,
                                                                      PointMassConfig):
                counts["plastic fallbacks: one wall, arm of 2-3 links"] += 1
            if law == "newton" and solvable(A, b, len(act) + 2 * len(fr)):
                counts["refused but solvable"] += 1
                failures.append(f"plastic fallback of a solvable Newton LCP: {trial}")
            A, b, fr, Ht = textbook_lcp(model, theta, walls, act, v_free,
                                        np.maximum(b_n, y_free))
        v_new = s.dtheta.copy()
        fr_walls = [act[k] for k in fr]
        z = np.concatenate([rep.P[act], np.maximum(rep.P_t[fr_walls], 0),
                            np.maximum(-rep.P_t[fr_walls], 0), np.abs(Ht.T @ v_new)])
        # b = H^T v_free and sigma = |H_t^T v^{k+1}| are known to the rounding of those
        # products, eps |H| |v|: far above the LCP's scale when v is mostly in the null
        # space of H (a 3-link arm in a corner at rest), so w is only known to that
        H_all = np.column_stack([J.T @ np.array(walls[i].normal) for i in act]
                                + [J.T @ tangent(walls[i].normal) for i in fr_walls])
        w_floor = 16 * EPS * float((np.abs(H_all).T @ (np.abs(v_free) + np.abs(v_new))).max())
        viol = textbook_violation(A, b, z, len(act) + 2 * len(fr), w_floor / TEXTBOOK_TOL)
        if not viol <= TEXTBOOK_TOL:
            counts["accepted but not a textbook solution"] += 1
            failures.append(f"textbook violation {viol:.3g}: {trial}")
        vt_new = np.array([tangent(w.normal) @ (J @ v_new) for w in walls])
        bad = invariant_violations(rep, walls, vt_new)
        if bad:
            counts["invariant violations"] += 1
            failures.append(f"{bad}: {trial}")
        M = model.M(theta)
        ke_free, ke_new = 0.5 * v_free @ M @ v_free, 0.5 * v_new @ M @ v_new
        # the identity's round-off: v^{k+1} = v_free + sum of M^{-1} H P terms, each exact
        # to eps of its size (a jammed 1-dof arm has impulses 1e9 times its velocities)
        Minv_r = sum(np.abs(np.linalg.solve(M, J.T @ np.array(walls[i].normal))) * rep.P[i]
                     + np.abs(np.linalg.solve(M, J.T @ tangent(walls[i].normal)))
                     * abs(rep.P_t[i]) for i in act)
        slack = 64 * EPS * float(np.abs(v_new + v_free) @ np.abs(M) @ Minv_r)
        if not abs(rep.work.sum() - (ke_new - ke_free)) <= 1e-9 * (ke_free + ke_new) + slack:
            counts["work != kinetic energy change"] += 1
            failures.append(f"work {rep.work.sum()} != {ke_new - ke_free}: {trial}")
        if rep.impact.any():
            counts["impact steps"] += 1
            if ke_new - ke_free > ENERGY_TOL * ke_free + slack:
                counts["energy-creating impact steps"] += 1
                loaded = [i for i in act if walls[i].mu > 0 and rep.P[i] > 0]
                vt_pre = np.array([tangent(w.normal) @ (J @ dtheta) for w in walls])
                if all(rep.slip[i] == Slip.STICK for i in loaded):
                    counts["energy-creating: every loaded wall sticks"] += 1
                if not any(vt_pre[i] * vt_new[i] < 0 for i in loaded):
                    counts["energy-creating: no slip reversal"] += 1
                if all(walls[i].mu <= 0.5 for i in act):
                    counts["energy-creating: mu <= 0.5"] += 1


def fuzz(seeds, n_trials: int) -> tuple[dict[str, Counter], list[str]]:
    """Counts per law over ``n_trials`` random trials of each seed, and the failed checks."""
    counts = {law: Counter() for law in LAWS}
    failures: list[str] = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        for _ in range(n_trials):
            trial = random_trial(rng)
            for law in LAWS:
                run_trial(trial, law, counts[law], failures)
    return counts, failures


@pytest.fixture(scope="module")
def fuzzed():
    return fuzz(seeds=(30, 31), n_trials=150)


def test_every_accepted_step_solves_the_textbook_lcp_and_every_refusal_is_unsolvable(fuzzed):
    counts, failures = fuzzed
    assert failures == []
    for law in LAWS:
        c = counts[law]
        assert c["frictional LCPs"] > 400, c
        assert c["accepted but not a textbook solution"] == 0
        assert c["invariant violations"] == 0
        assert c["refused but solvable"] == 0


def test_the_dissipative_law_never_creates_energy_where_newtons_does(fuzzed):
    counts, _ = fuzzed
    assert counts["newton"]["energy-creating impact steps"] > 0, counts["newton"]
    assert counts["dissipative"]["energy-creating impact steps"] == 0, counts["dissipative"]
    assert counts["dissipative"]["impact steps"] > 100


def test_the_checks_can_fail():
    """The textbook check and the invariants reject a wrong answer and a wrong report."""
    A = np.array([[2.0, 1.0], [1.0, 2.0]])
    b = np.array([-1.0, 1.0])
    assert textbook_violation(A, b, np.array([0.5, 0.0]), 2) == 0.0
    assert textbook_violation(A, b, np.array([0.5 + 1e-6, 0.0]), 2) > TEXTBOOK_TOL
    assert textbook_violation(A, b, np.array([0.5, 1e-3]), 2) > TEXTBOOK_TOL
    assert not solvable(np.array([[0.0]]), np.array([-1.0]), 1)
    assert solvable(A, b, 2)
    rep = type("Rep", (), {})()
    rep.P, rep.P_t = np.array([1.0]), np.array([0.0])
    rep.slip, rep.active = np.array([Slip.SLIP_POS]), np.array([1])
    assert invariant_violations(rep, [Wall.floor(mu=0.5)], np.array([1.0]))
    rep.P_t = np.array([-0.5])
    assert invariant_violations(rep, [Wall.floor(mu=0.5)], np.array([1.0])) == []
    assert invariant_violations(rep, [Wall.floor(mu=0.5)], np.array([-1.0]))
