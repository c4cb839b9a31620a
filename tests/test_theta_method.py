"""The θ-method on the smooth forces (``SimConfig(smooth_scheme="theta")``, issue 9 §2).

* One free step equals its formula, ``W (v+ - v) = h f - h^2 θ dF/dtheta v`` with
  ``W = M + hθ dF/dv + h^2 θ^2 dF/dtheta`` (Jacobians by finite differences here, so the
  test is independent of the analytic kernels).
* Order and error against scipy's ``solve_ivp`` (DOP853, rtol 1e-12): first order (the
  mass matrix is taken at theta_k), with a smaller constant than the explicit scheme
  (measured, benchmarks/bench_smooth_error.py: error / h = 0.0135 vs 0.0426 m/s for the
  falling two-link arm).
* At an impact the impulses enter through ``W^{-1}``: Newton's law holds on the normal
  velocity.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sim import ArmConfig, Model, PDLaw, PointMassConfig, SimConfig, Simulator, Wall

FOUR_LINK = ArmConfig(lengths=(0.3, 0.5, 0.2, 0.4), masses=(1.2, 0.4, 2.0, 0.7),
                      inertias=(0.1, 0.03, 0.2, 0.05), com=(0.1, 0.45, 0.05, 0.3))


def smooth_force(model: Model, theta, v):
    """``F = C(theta, v) v + G(theta)`` from the Christoffel matrix (not Newton–Euler)."""
    return model.C(theta, v) @ v + model.G(theta)


def fd_jacobians(model: Model, theta, v, eps=1e-6):
    n = len(theta)
    dq = np.column_stack([(smooth_force(model, theta + eps * d, v)
                           - smooth_force(model, theta - eps * d, v)) / (2 * eps)
                          for d in np.eye(n)])
    dv = np.column_stack([(smooth_force(model, theta, v + eps * d)
                           - smooth_force(model, theta, v - eps * d)) / (2 * eps)
                          for d in np.eye(n)])
    return dq, dv


@pytest.mark.parametrize("cfg", [ArmConfig.two_link(), ArmConfig.three_link(), FOUR_LINK],
                         ids=["two_link", "three_link", "four_link"])
@pytest.mark.parametrize("moreau_theta", [0.5, 1.0])
def test_free_theta_step_matches_formula(cfg, moreau_theta):
    rng = np.random.default_rng(11)
    model = Model(cfg)
    h = 1e-2                 # large, so that the implicit terms matter
    s = Simulator(cfg, [], SimConfig(h=h, moreau_theta=moreau_theta, smooth_scheme="theta"))
    for _ in range(4):
        theta, v, u = (rng.uniform(-2, 2, cfg.n) for _ in range(3))
        s.reset(theta, v)
        s.step(u)
        dq, dv = fd_jacobians(model, theta, v)
        W = model.M(theta) + h * moreau_theta * dv + (h * moreau_theta) ** 2 * dq
        rhs = h * (u - smooth_force(model, theta, v)) - h * h * moreau_theta * dq @ v
        v_plus = v + np.linalg.solve(W, rhs)
        np.testing.assert_allclose(s.dtheta, v_plus, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(s.report.v_free, v_plus, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(
            s.theta, theta + h * ((1 - moreau_theta) * v + moreau_theta * s.dtheta),
            rtol=1e-14, atol=1e-14)


def test_point_mass_theta_equals_explicit():
    """Constant smooth forces (gravity on a point mass): both Jacobians vanish, W = M, and
    the θ-method is the explicit scheme (to round-off), impacts included."""
    runs = []
    for scheme in ("explicit", "theta"):
        s = Simulator(PointMassConfig(), [Wall.floor(e=0.7)], SimConfig(h=1e-3,
                                                                        smooth_scheme=scheme))
        s.reset([0.0, 1.0], [0.3, 0.0])
        zero = PDLaw(kp=0.0, kd=0.0, theta_ref=(0.0, 0.0), gravity_compensation=False)
        runs.append(s.run(zero, 3000, record_every=1))
    np.testing.assert_allclose(runs[0].theta, runs[1].theta, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(runs[0].impact, runs[1].impact)


def fall_error(h: float, scheme: str, T: float = 0.2) -> float:
    """Largest end-effector error [m] of the falling two-link arm (gravity, zero torque,
    no wall) against solve_ivp, sampled every 10 ms."""
    cfg = ArmConfig.two_link()
    model = Model(cfg)
    th0, v0 = np.array([0.9, -1.6]), np.array([1.0, -2.0])

    def rhs(_t, x):
        th, v = x[:2], x[2:]
        return np.concatenate([v, np.linalg.solve(model.M(th), -smooth_force(model, th, v))])

    t = np.linspace(0.0, T, 21)
    ref = solve_ivp(rhs, (0.0, T), np.concatenate([th0, v0]), method="DOP853", t_eval=t,
                    rtol=1e-12, atol=1e-12)
    s = Simulator(cfg, [], SimConfig(h=h, smooth_scheme=scheme))
    s.reset(th0, v0)
    every = round(0.01 / h)
    tr = s.run(PDLaw(kp=0.0, kd=0.0, theta_ref=(0.0, 0.0), gravity_compensation=False),
               round(T / h), record_every=every)
    return max(float(np.linalg.norm(model.fk(a) - model.fk(b)))
               for a, b in zip(tr.theta, ref.y[:2].T))


def test_theta_method_is_first_order_with_a_smaller_constant():
    """Observed order over h = 1e-3 -> 1e-4 in [0.9, 1.1] for both schemes (measured:
    1.00, 1.00); the θ-method's error is < 1/2 of the explicit one (measured over 0.5 s:
    1/3.1)."""
    err = {(sc, h): fall_error(h, sc) for sc in ("explicit", "theta") for h in (1e-3, 1e-4)}
    for sc in ("explicit", "theta"):
        order = np.log10(err[(sc, 1e-3)] / err[(sc, 1e-4)])
        assert 0.9 <= order <= 1.1, (sc, order, err)
    for h in (1e-3, 1e-4):
        assert err[("theta", h)] < 0.5 * err[("explicit", h)], err


def test_theta_impact_obeys_newton_law():
    """The arm falling on the floor with the θ-method: at every impact step, the normal
    velocity after the step is ``-e`` times the one before (the LCP uses ``W^{-1}``)."""
    cfg = ArmConfig.two_link()
    model = Model(cfg)
    theta0 = np.array([0.9, -1.6])
    s = Simulator(cfg, [Wall.floor(e=0.7)], SimConfig(h=1e-4, smooth_scheme="theta"))
    s.reset(theta0, np.linalg.solve(model.jacobian(theta0), [0.3, -1.0]))
    n_hit = 0
    for _ in range(20_000):
        theta_k, v_k = s.theta.copy(), s.dtheta.copy()
        rep = s.step(np.zeros(2))
        if rep.impact[0]:
            n_hit += 1
            y = model.jacobian(theta_k)[1]
            assert y @ s.dtheta == pytest.approx(-0.7 * (y @ v_k), rel=1e-10, abs=1e-13)
    assert n_hit >= 3


def test_theta_method_runs_through_its_entry_loaded_by_a_theta_simulator():
    """The θ-method is called by address (sim.integrator.THETA_ENTRY), so that the explicit
    steps do not compile it: building a θ simulator loads it, and a step whose entry is
    not loaded fails with a message that names the loader, leaving the state as it was."""
    from sim.errors import SimulationError
    from sim.integrator import THETA_ENTRY

    cfg = ArmConfig.two_link()
    s = Simulator(cfg, [], SimConfig(h=1e-3, smooth_scheme="theta"))
    assert THETA_ENTRY.loaded
    s.reset([0.4, -0.9], [0.3, 0.1])
    address = THETA_ENTRY._cell.value
    try:
        THETA_ENTRY._cell.value = 0
        with pytest.raises(SimulationError, match="load_theta_method"):
            s.step([0.0, 0.0])
    finally:
        THETA_ENTRY._cell.value = address
    np.testing.assert_array_equal(s.theta, [0.4, -0.9])
    s.step([0.0, 0.0])
    assert np.all(np.isfinite(s.dtheta)) and not np.array_equal(s.dtheta, [0.3, 0.1])
