"""The controller baselines (controllers/baselines.py, issue 15): proof obligations and
closed forms."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controllers.baselines import (
    EXPERTS,
    AdaptiveConfig,
    HybridConfig,
    ImpedanceConfig,
    expert_torque,
    set_expert,
)
from controllers.closed_loop import TrackingController, run_closed_loop
from controllers.phases import Phase
from controllers.regressor import link_parameters
from controllers.scenarios import SCENARIOS
from controllers.stepper import ClosedLoopBatch
from sim import Model
from sim.config import Wall
from sim.errors import ConfigError

FLOOR = SCENARIOS["floor"]


def _floor_controller():
    sc = FLOOR
    return TrackingController(sc.arm, sc.walls, sc.reference, sc.controller)


def _free_controller():
    """The floor scenario's arm and circle, with the wall out of reach of the circle: the
    whole run is free motion."""
    sc = FLOOR
    return TrackingController(sc.arm, (Wall.floor(y=-0.5),), sc.reference, sc.controller)


# -- configuration ---------------------------------------------------------------------
def test_expert_names_are_checked_with_a_suggestion():
    from envs.config import EnvConfig

    with pytest.raises(ConfigError, match=r"expert must be one of .*'mb08_adaptive'.*Did "
                                          r"you mean 'impedance'"):
        EnvConfig(expert="impedence")
    assert EnvConfig().expert == "mb08"
    with pytest.raises(ConfigError, match="must be one of"):
        run_closed_loop(_floor_controller(), FLOOR.sim, FLOOR.theta0, duration=0.01,
                        expert="pid")


def test_configs_refuse_bad_values():
    with pytest.raises(ConfigError, match="adapt_phases: unknown phase 'contact'"):
        AdaptiveConfig(adapt_phases=("free", "contact"))
    with pytest.raises(ConfigError, match="gain must be a finite number >= 0"):
        AdaptiveConfig(gain=-1.0)
    with pytest.raises(ConfigError, match="leakage must be a finite number >= 0, got -0.1"):
        AdaptiveConfig(leakage=-0.1)
    with pytest.raises(ConfigError, match="leakage must be a number, got str"):
        AdaptiveConfig(leakage="0.1")
    with pytest.raises(ConfigError, match="zero_held_normals must be True or False, got int"):
        AdaptiveConfig(zero_held_normals=1)
    with pytest.raises(ConfigError, match="stiffness must be a finite number > 0"):
        ImpedanceConfig(stiffness=0.0)
    with pytest.raises(ConfigError, match="kd must be a finite number > 0"):
        HybridConfig(kd=float("nan"))
    pc = ClosedLoopBatch(_floor_controller(), FLOOR.sim, n_sub=1).pc
    with pytest.raises(ConfigError, match="must be a HybridConfig, got ImpedanceConfig"):
        set_expert(pc, "hybrid", ImpedanceConfig())


# -- mb08_adaptive -----------------------------------------------------------------------
def test_adaptive_with_zero_gain_and_the_true_model_is_the_mb08_law():
    """Y pi = M a_r + C v_r + G: with Gamma = 0 the adaptive law is the [MB08] law up to
    rounding, through free motion, impacts and the constrained phase (estimated-model
    force control included)."""
    ctl = _floor_controller()
    runs = [run_closed_loop(ctl, FLOOR.sim, FLOOR.theta0, duration=8.0, expert=e,
                            expert_config=c)
            for e, c in (("mb08", None), ("mb08_adaptive", AdaptiveConfig(gain=0.0)))]
    a, b = (r.trace for r in runs)
    assert Phase.CONSTRAINED in set(a.phase.tolist())
    np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-6 * np.abs(a.u).max())
    np.testing.assert_array_equal(b.phase, a.phase)


def _free_run(payload, config, periods, theta0=None):
    """The free-motion closed loop under the adaptive law, in periods of 1 ms. Returns
    (V_plant per period, pi_hat per period, the plant's pi, Gamma)."""
    ctl = _free_controller()
    plant = FLOOR.arm.with_tip_mass(payload * FLOOR.arm.masses[-1])
    loop = ClosedLoopBatch(ctl, FLOOR.sim, n_sub=10, singular_tol=0.0, V_bound=1e9,
                           expert="mb08_adaptive", expert_config=config)
    loop.set_models(0, plant)
    loop.reset(0, ctl.initial_state_on_reference() if theta0 is None else theta0)
    V, pis = [], []
    for _ in range(periods):
        status = loop.advance(0, 10)
        assert status == 0, loop.failure_text(0)
        assert loop.phase(0) == Phase.FREE
        V.append(loop.acc[0, 3])
        pis.append(loop.pc.view("pi_hat", 0).copy())
    return (np.array(V), np.array(pis), link_parameters(plant),
            loop.pc.view("adapt_gain", 0).copy())


def test_adaptive_lyapunov_function_is_non_increasing_in_free_motion():
    """[MB08, (13)] + Slotine–Li: W = V + 1/2 pi~' Gamma^{-1} pi~ (V with the plant's mass
    matrix, pi~ = pi_hat - pi of the plant with its payload) does not increase along the
    closed loop, to integration accuracy; it does without adaptation's cancellation."""
    V, pis, pi_true, gain = _free_run(0.5, AdaptiveConfig(), 3000)
    err = pis - pi_true
    W = V + 0.5 * np.sum(err * err / gain, axis=1)
    dW = np.diff(W)
    assert W[-1] < 0.5 * W[0]
    assert dW.max() <= 1e-9 * W[0], dW.max()
    # the same sum with the wrong sign of the adaptation is not a Lyapunov function:
    # the test can fail
    V2, pis2, _, _ = _free_run(0.5, AdaptiveConfig(gain=0.0), 3000)
    W2 = V2 + 0.5 * np.sum((pis2 - pi_true) ** 2 / gain, axis=1)
    assert np.diff(W2).max() > 1e-6


@pytest.mark.parametrize("payload", [0.5, 0.6])
def test_adaptive_payload_estimate_converges_on_the_circle(payload):
    """On the free circle, with Gamma = (3, 3, 100) (mass, first moment, inertia gains;
    docs/adaptive.md), the payload's estimate (the last link's first moment minus the
    nominal, over l_n) is within 5 % of the true payload mass after 2 cycles."""
    config = AdaptiveConfig(gain=(3.0, 3.0, 100.0))
    periods = int(round(2 * FLOOR.reference.period / 1e-3))
    _, pis, _, _ = _free_run(payload, config, periods)
    arm = FLOOR.arm
    l_n = arm.lengths[-1]
    true_mass = payload * arm.masses[-1]
    nominal = link_parameters(arm)[4]
    estimate = (pis[:, 4] - nominal) / l_n
    assert abs(estimate[-1] - true_mass) <= 0.05 * true_mass, estimate[-1]
    assert abs(estimate[0] - true_mass) > 0.5 * true_mass  # it did have to converge


# -- impedance ---------------------------------------------------------------------------
def _static_controller():
    """The floor task with a circle that does not move (period 1e9 s), from its top."""
    sc = FLOOR
    ref = replace(sc.reference, period=1e9, start_angle=np.pi / 2)
    return TrackingController(sc.arm, sc.walls, ref, sc.controller)


def test_expert_torque_is_the_closed_loops_first_torque_and_refuses_a_non_finite_one():
    """expert_torque is the torque that the closed loop applies at its first substep (the
    trace of a run from the same state), and an overflowing torque raises."""
    from sim.config import SimConfig
    from sim.errors import NonFiniteError

    ctl = _floor_controller()
    theta0 = ctl.initial_state_on_reference()
    dtheta0 = np.array([0.2, -0.1])
    for expert in ("mb08", "impedance"):
        res = run_closed_loop(ctl, SimConfig(h=1e-4), theta0, dtheta0, duration=1e-3,
                              log_every=1, expert=expert)
        u = expert_torque(ctl, theta0, dtheta0, expert=expert)
        np.testing.assert_array_equal(u, res.trace.u[0])
        assert np.all(np.isfinite(u)) and np.any(u != 0.0)
    with pytest.raises(NonFiniteError, match="non-finite torque"):
        expert_torque(ctl, theta0, np.array([1e308, 1e308]))


def test_impedance_stiffness_at_rest_is_jq_t_k_jq():
    """At rest on the reference (q = q_ref, dq = 0), Hogan's law u = Jq^T (K (q_ref - q) +
    D (dq_ref - dq)) + G has the joint stiffness -d(u - G)/dtheta = K Jq^T Jq and the
    joint damping -du/d(dtheta) = D Jq^T Jq (closed form; finite differences)."""
    ctl = _static_controller()
    cfg = ImpedanceConfig(stiffness=300.0, damping=25.0)
    theta0 = ctl.initial_state_on_reference()
    model = Model(FLOOR.arm)
    Jq = ctl.coords.jacobian(theta0)
    eps = 1e-6
    K_fd = np.zeros((2, 2))
    D_fd = np.zeros((2, 2))
    for j in range(2):
        d = np.zeros(2)
        d[j] = eps
        up = expert_torque(ctl, theta0 + d, expert="impedance", expert_config=cfg)
        um = expert_torque(ctl, theta0 - d, expert="impedance", expert_config=cfg)
        K_fd[:, j] = -((up - model.G(theta0 + d)) - (um - model.G(theta0 - d))) / (2 * eps)
        vp = expert_torque(ctl, theta0, d, expert="impedance", expert_config=cfg)
        vm = expert_torque(ctl, theta0, -d, expert="impedance", expert_config=cfg)
        D_fd[:, j] = -(vp - vm) / (2 * eps)
    np.testing.assert_allclose(K_fd, 300.0 * Jq.T @ Jq, rtol=1e-5)
    np.testing.assert_allclose(D_fd, 25.0 * Jq.T @ Jq, rtol=1e-5)
    # at the equilibrium itself: gravity compensation only
    np.testing.assert_allclose(expert_torque(ctl, theta0, expert="impedance",
                                             expert_config=cfg), model.G(theta0),
                               atol=1e-6)


# -- hybrid ------------------------------------------------------------------------------
@pytest.mark.parametrize("payload", [0.0, 0.4])
def test_hybrid_force_along_the_normal_in_steady_contact_is_the_commanded_one(payload):
    """Raibert–Craig with computed torque: in persistent contact on the floor the normal
    force is lambda_d: exactly (to rounding) with the true model (M_q (ddq - ddq_cmd) =
    (lambda - lambda_cmd) e_p and ddq_p = 0 give lambda = lambda_cmd), and through the
    force integral under a hidden payload."""
    ctl = _floor_controller()
    cfg = HybridConfig(force=4.0)
    plant = FLOOR.arm.with_tip_mass(payload * FLOOR.arm.masses[-1])
    r = run_closed_loop(ctl, FLOOR.sim, ctl.initial_state_on_reference(), duration=9.0,
                        expert="hybrid", expert_config=cfg, plant_arm=plant)
    tr = r.trace
    steady = (tr.t > 7.0) & (tr.lam[:, 0] > 0) & (tr.impact[:, 0] == 0)
    assert steady.sum() > 1000
    lam = tr.lam[steady, 0]
    tol = 1e-6 if payload == 0.0 else 0.02 * cfg.force
    assert np.abs(lam - cfg.force).max() <= tol, (lam.min(), lam.max())


# -- envs --------------------------------------------------------------------------------
@pytest.mark.parametrize("expert", EXPERTS[1:])
def test_every_expert_runs_in_the_env_and_is_scored_by_the_shadow(expert):
    import gymnasium as gym

    import envs  # noqa: F401

    env = gym.make("Complementarity/TwoLinkFloor-v0", mode="expert", expert=expert,
                   disable_env_checker=True)
    ref = gym.make("Complementarity/TwoLinkFloor-v0", mode="expert",
                   disable_env_checker=True)
    for e in (env, ref):
        e.reset(seed=3)
    zero = np.zeros(2, np.float32)
    for _ in range(150):
        _, _, term, _, info = env.step(zero)
        _, _, _, _, info_ref = ref.step(zero)
        assert not term
    assert info["phase"] in {p.name for p in Phase}
    assert np.isfinite(info["int_V"]) and info["int_V"] >= 0.0
    # a different law, applied: the torques differ from the [MB08] expert's
    assert not np.allclose(info["u_expert"], info_ref["u_expert"])


def test_divergence_is_judged_on_the_acting_expert_not_on_the_shadow():
    # ThreeLinkCorner, the hybrid expert acting: the shadow [MB08] law's V (13) passes 5 J
    # (its phase machine waits in IMPACTS for a transition that the hybrid runs its own
    # way) while the arm tracks the schedule (V_task, info["int_V_task"] per 10 ms, stays
    # below 0.05 J). Judged on the shadow, the episode "diverged" at step 854 (issue 30).
    import gymnasium as gym

    import envs  # noqa: F401

    env = gym.make("Complementarity/ThreeLinkCorner-v0", mode="residual", expert="hybrid",
                   divergence_V=5.0, disable_env_checker=True)
    env.reset(seed=0)
    zero = np.zeros(3, np.float32)
    V_shadow = V_task = 0.0
    for _ in range(1200):
        _, _, term, _, info = env.step(zero)
        assert not term, info["failure_message"]
        V_shadow = max(V_shadow, info["V"])
        V_task = max(V_task, info["int_V_task"] / env.unwrapped.config.control_period)
    assert V_shadow > 5.0 and V_task < 0.05, (V_shadow, V_task)
    # a residual that really drives the arm off the schedule is still caught
    env = gym.make("Complementarity/ThreeLinkCorner-v0", mode="residual", expert="hybrid",
                   divergence_V=1.0, disable_env_checker=True)
    env.reset(seed=0)
    for _ in range(2000):
        _, _, term, _, info = env.step(np.ones(3, np.float32))
        if term:
            break
    assert info["failure"] == "divergence"


def test_baselines_are_policies_of_agents_evaluate():
    # agents.evaluate runs its episodes with joblib and sets torch's threads in each job
    pytest.importorskip("joblib", reason="agents.evaluate needs the 'sweep' extra")
    pytest.importorskip("torch", reason="agents.evaluate needs the 'rl' extra")
    from agents.evaluate import evaluate, markdown

    with pytest.raises(ConfigError, match="unknown expert baseline 'hybird'.*Did you mean "
                                          "'hybrid'"):
        evaluate("Complementarity/TwoLinkFloor-v0", {}, [1000], constant=False,
                 experts=("hybird",))
    res = evaluate("Complementarity/TwoLinkFloor-v0", {"cycles": 1}, [1000], constant=False,
                   backend="threading", n_jobs=1, experts=("mb08_adaptive", "hybrid"))
    for name in ("expert", "oracle", "mb08_adaptive", "hybrid"):
        assert np.isfinite(res[name]["v_cost"]) and res[name]["failure_rate"] == 0.0
    assert res["hybrid"]["v_cost"] != res["expert"]["v_cost"]
    assert "| hybrid |" in markdown(res)


@pytest.mark.parametrize("kwargs, match", [
    (dict(expert_config={"leakage": 0.1}),
     r"expert 'mb08' \(the \[MB08\] law\) takes its gains from the scenario's"),
    (dict(expert="mb08_adaptive", expert_config={"leak": 0.1}),
     r"AdaptiveConfig has no field 'leak'.*Did you mean 'leakage'\?"),
    (dict(expert="impedance", expert_config={"leakage": 0.1}),
     r"ImpedanceConfig has no field 'leakage'"),
    (dict(expert="hybrid", expert_config=AdaptiveConfig()),
     r"must be an instance of HybridConfig or a dict of its fields, got AdaptiveConfig"),
    (dict(expert="mb08_adaptive", expert_config={"gain": -1.0}),
     r"gain must be a finite number >= 0"),
])
def test_env_expert_config_refuses_bad_values(kwargs, match):
    from envs.config import EnvConfig

    with pytest.raises(ConfigError, match=match):
        EnvConfig(**kwargs)


def test_env_expert_config_takes_a_dict_of_fields_or_the_config():
    """A dict (a campaign file's, lists for tuples) becomes the expert's config; the
    config itself is kept."""
    from envs.config import EnvConfig

    c = EnvConfig(expert="mb08_adaptive",
                  expert_config={"gain": [3.0, 3.0, 100.0], "adapt_phases": ["free"]})
    assert c.expert_config == AdaptiveConfig(gain=(3.0, 3.0, 100.0), adapt_phases=("free",))
    h = HybridConfig(kp=500.0)
    assert EnvConfig(expert="hybrid", expert_config=h).expert_config is h
