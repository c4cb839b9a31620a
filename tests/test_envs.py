"""The Gymnasium environments: registration, API checks, determinism, the modes against the
expert and run_scenario, rewards, failures, bad input, mismatch, the vector env."""

from __future__ import annotations

import hashlib
import re
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

import envs
from controllers.scenarios import run_scenario
from envs import ENV_IDS, ComplementarityVectorEnv
from sim.errors import ConfigError

FLOOR = "Complementarity/TwoLinkFloor-v0"
MODES = ("residual", "torque", "expert")


def _rollout(env, n_steps, seed=0, action_seed=1, scale=1.0):
    """Observations, rewards and infos of ``n_steps`` random-action steps."""
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(action_seed)
    out = [obs]
    rewards, infos = [], []
    for _ in range(n_steps):
        a = scale * rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        obs, r, term, trunc, info = env.step(a)
        out.append(obs)
        rewards.append(r)
        infos.append(info)
        if term or trunc:
            break
    return np.array(out), np.array(rewards), infos


def _digest(env_id, **kw) -> str:
    env = gym.make(env_id, **kw)
    obs, rew, _ = _rollout(env, 60)
    return hashlib.sha256(obs.tobytes() + rew.tobytes()).hexdigest()


# -- registration ------------------------------------------------------------------------
def test_ids_registered_on_import():
    for env_id in ENV_IDS:
        assert env_id in gym.registry
        assert gym.spec(env_id).vector_entry_point == "envs.vector:ComplementarityVectorEnv"


@pytest.fixture(scope="module")
def warm_cache():
    """Compile (or load) the kernels in this process first, so that the subprocesses below
    read them from numba's on-disk cache instead of compiling them again."""
    env = gym.make(FLOOR)
    env.reset(seed=0)
    env.step(env.action_space.sample())


def test_module_prefix_from_a_fresh_interpreter(warm_cache):
    code = ("import gymnasium as gym; e = gym.make('envs:Complementarity/TwoLinkFloor-v0'); "
            "o, _ = e.reset(seed=0); print(o.shape)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=1200)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "(24,)"


def test_pprint_registry_shows_ids(capsys):
    gym.pprint_registry()
    text = capsys.readouterr().out
    for env_id in ENV_IDS:
        assert env_id.split("/")[1] in text


def test_unknown_keyword_suggests_closest():
    with pytest.raises(TypeError, match="Did you mean 'residual_scale'"):
        gym.make(FLOOR, residual_scal=1.0)


@pytest.mark.parametrize("make", [
    lambda kw: gym.make(FLOOR, **kw),
    lambda kw: ComplementarityVectorEnv(2, **kw),
])
def test_unknown_keyword_uses_pythons_standard_phrase(make):
    """TorchRL's GymEnv probes ``frameskip`` (and others ``render_mode``) and drops it when
    the TypeError reads like Python's own; the closest-name hint stays."""
    with pytest.raises(TypeError, match=r"__init__\(\) got an unexpected keyword argument "
                                        r"'frameskip'"):
        make({"frameskip": 1})
    with pytest.raises(TypeError, match=r"unexpected keyword argument 'cycle'\. "
                                        r"Did you mean 'cycles'\?"):
        make({"cycle": 3})


# -- episode length: the env's own truncation and Gymnasium's TimeLimit ------------------
def _episode(env, seed=0):
    """(steps, number of truncated=True, terminated) of one zero-action episode."""
    env.reset(seed=seed)
    zero = np.zeros(env.action_space.shape, np.float32)
    steps = n_trunc = 0
    while True:
        *_, term, trunc, _ = env.step(zero)
        steps += 1
        n_trunc += bool(trunc)
        if term or trunc:
            return steps, n_trunc, term


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_registered_max_episode_steps_is_the_envs_own_episode(env_id):
    assert gym.spec(env_id).max_episode_steps == 2000 == envs.episode_steps(env_id)
    assert gym.make(env_id).spec.max_episode_steps == 2000   # the TimeLimit applied


def test_default_episode_truncates_once_at_step_2000():
    env = gym.make(FLOOR, mode="expert")
    assert env.unwrapped.core.max_steps == 2000
    steps, n_trunc, term = _episode(env)
    assert (steps, n_trunc, term) == (2000, 1, False)


def test_shorter_episode_is_ended_by_the_env_before_the_time_limit():
    """cycles=1: 1000 steps, ended by the env, once; the TimeLimit (2000) never fires."""
    env = gym.make(FLOOR, mode="expert", cycles=1)
    assert envs.episode_steps(FLOOR, cycles=1) == 1000
    assert _episode(env) == (1000, 1, False)
    assert _episode(env, seed=1) == (1000, 1, False)   # and again after a reset


def test_longer_episode_needs_max_episode_steps_and_is_then_whole():
    """control_period=5 ms: 4000 steps. With max_episode_steps = envs.episode_steps(...)
    the TimeLimit and the env agree; without it the registered TimeLimit cuts at 2000, as
    for any registered env, and the env says so at the next reset."""
    kw = dict(mode="expert", control_period=0.005)
    n = envs.episode_steps(FLOOR, **kw)
    assert n == 4000
    env = gym.make(FLOOR, max_episode_steps=n, **kw)
    assert env.spec.max_episode_steps == 4000
    assert _episode(env) == (4000, 1, False)
    assert env.unwrapped.core.steps[0] == 4000           # the env's own end
    cut = gym.make(FLOOR, **kw)
    assert _episode(cut) == (2000, 1, False)
    with pytest.warns(UserWarning, match=r"reset at step 2000.*own end at step 4000.*"
                                         r"max_episode_steps=4000"):
        cut.reset(seed=1)


def test_episode_steps_refuses_an_unknown_id_or_option():
    with pytest.raises(ValueError, match="Did you mean 'Complementarity/TwoLinkFloor-v0'"):
        envs.episode_steps("Complementarity/TwoLinkFlor-v0")
    with pytest.raises(TypeError, match="unexpected keyword argument 'cycle'"):
        envs.episode_steps(FLOOR, cycle=2)


@pytest.mark.parametrize("kw, match", [
    ({"mode": "resid"}, "Did you mean 'residual'"),
    ({"mismatch": "payloa"}, "Did you mean 'payload'"),
    ({"control_period": 0.01234}, "whole number of simulator steps"),
    ({"cycles": 0}, "cycles must be >= 1"),
    ({"randomize": True}, "mismatch is None"),
    ({"residual_scale": (1.0, 2.0, 3.0)}, "one entry per joint"),
    ({"oracle": "yes"}, "True or False"),
    ({"init_offset": -1.0}, "init_offset must be >= 0"),
])
def test_invalid_options_raise(kw, match):
    with pytest.raises(ConfigError, match=match):
        gym.make(FLOOR, **kw)


# -- API checks ----------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", list(ENV_IDS))
@pytest.mark.parametrize("mode", MODES)
def test_gymnasium_check_env(env_id, mode):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, mode=mode, disable_env_checker=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", list(ENV_IDS))
@pytest.mark.parametrize("mode", MODES)
def test_sb3_check_env(env_id, mode):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make(env_id, mode=mode, disable_env_checker=True).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sb3_checker.check_env(env, warn=True)


def test_observation_is_float32_and_finite_and_matches_layout():
    env = gym.make(FLOOR)
    obs, rew, infos = _rollout(env, 50)
    assert obs.dtype == np.float32 and np.all(np.isfinite(obs))
    core = env.unwrapped.core
    assert obs.shape[1] == sum(size for _, size, _ in core.layout)
    # sin^2 + cos^2 = 1 and the gap entry equals q[0] (the floor gap)
    n = core.n
    np.testing.assert_allclose(obs[:, :n] ** 2 + obs[:, n:2 * n] ** 2, 1.0, atol=1e-6)
    q0 = obs[:, 3 * n]
    gap = obs[:, 7 * n]
    np.testing.assert_array_equal(q0, gap)


def test_expert_obs_flag_drops_expert_signals():
    full = gym.make(FLOOR).unwrapped.core
    lean = gym.make(FLOOR, expert_obs=False).unwrapped.core
    names_full = [name for name, _, _ in full.layout]
    names_lean = [name for name, _, _ in lean.layout]
    assert {"q_d", "dq_d", "phase", "log_V"} <= set(names_full)
    assert not {"q_d", "dq_d", "phase", "log_V"} & set(names_lean)
    obs, _ = gym.make(FLOOR, expert_obs=False).reset(seed=0)
    assert obs.shape == (lean.obs_dim,) == (24 - 2 - 2 - 5 - 1,)


# -- determinism ---------------------------------------------------------------------------
def test_seeded_rollouts_deterministic_within_process():
    assert _digest(FLOOR) == _digest(FLOOR)
    assert _digest(FLOOR) != _digest(FLOOR, init_offset=0.02)


def test_seeded_rollouts_deterministic_across_processes(warm_cache):
    code = ("import sys; sys.path.insert(0, 'tests'); import test_envs as t; "
            f"print(t._digest({FLOOR!r}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=1200)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == _digest(FLOOR)


# -- the modes against the expert ------------------------------------------------------------
def test_zero_residual_is_the_expert_bitwise():
    a = gym.make(FLOOR, mode="residual")
    b = gym.make(FLOOR, mode="expert")
    oa, ra, _ = _rollout(a, 400, scale=0.0)
    ob, rb, _ = _rollout(b, 400, scale=1.0)  # expert mode ignores the action
    assert np.array_equal(oa, ob) and np.array_equal(ra, rb)


@pytest.mark.parametrize("name", ["floor", "corner"])
def test_expert_mode_reproduces_run_scenario(name):
    env_id = {v: k for k, v in ENV_IDS.items()}[name]
    env = gym.make(env_id, mode="expert", init="scenario", cycles=2)
    env.reset(seed=0)
    rows, done = [], False
    while not done:
        _, _, term, trunc, info = env.step(np.zeros(env.action_space.shape, np.float32))
        done = term or trunc
        if info["transition"] is not None:
            rows.append(info["transition"])
    assert not term
    ref = run_scenario(name, cycles=2)
    ref_rows = [ref._row_dict(r) for r in ref.transitions]
    assert [r["lambda_I"] for r in rows] == [r["lambda_I"] for r in ref_rows]
    assert [r["n_impacts"] for r in rows] == [r["n_impacts"] for r in ref_rows]


def test_torque_mode_keeps_the_expert_in_the_shadow():
    env = gym.make(FLOOR, mode="torque")
    _, _, infos = _rollout(env, 30, scale=0.0)
    info = infos[-1]
    assert np.all(np.isfinite(info["u_expert"])) and np.any(info["u_expert"] != 0)
    # zero action: no torque at all, so the residual is minus the expert's torque
    np.testing.assert_allclose(info["u_residual"], -info["u_expert"])
    assert info["phase"] == "FREE" and info["V"] > 0


# -- rewards and info ----------------------------------------------------------------------
def test_reward_terms_sum_to_reward():
    env = gym.make(FLOOR, mode="residual", w_effort=0.3, w_impacts=0.01, w_penetration=0.2,
                   w_force=0.05, w_contact=0.5)
    _, rewards, infos = _rollout(env, 700, scale=0.5)
    for r, info in zip(rewards, infos):
        terms = [v for k, v in info.items() if k.startswith("reward_")]
        assert len(terms) == 7
        # the compiled step sums the terms in order from 0, as numpy sums a row: exactly
        assert r == sum(terms) == float(np.sum(terms))
    assert any(info["reward_impacts"] < 0 for info in infos)   # the transition's impacts
    assert all(info["reward_effort"] < 0 for info in infos)


def test_contact_term_is_the_schedules_force_error():
    # the closed form from the info's forces and controllers.task's schedule, step by step
    from controllers.task import TaskSchedule

    env = gym.make(FLOOR, mode="residual", w_contact=2.0, lift_force=0.0)
    _, _, infos = _rollout(env, 1000, scale=0.3)
    cfg, core = env.unwrapped.config, env.unwrapped.core
    f_task, on = TaskSchedule(core.controller).contact_table(cfg.control_period, len(infos))
    assert on.any() and (f_task[on > 0] > 0).all()
    for k, info in enumerate(infos):
        err = float(np.sum(on[k] * np.abs(info["force"] - f_task[k])))
        expect = -2.0 * cfg.control_period / cfg.reward_time * err / 10.0
        assert info["reward_contact"] == pytest.approx(expect, rel=1e-12, abs=1e-300)
    # w_contact=0: the term is 0 and nothing else moves (the same trajectory and terms)
    env0 = gym.make(FLOOR, mode="residual", w_contact=0.0)
    obs0, r0, i0 = _rollout(env0, 1000, scale=0.3)
    obs1, r1, i1 = _rollout(gym.make(FLOOR, mode="residual"), 1000, scale=0.3)
    assert all(info["reward_contact"] == 0.0 for info in i0)
    assert np.array_equal(obs0, obs1)
    assert any(info["reward_contact"] < 0.0 for info in i1)
    assert all(a["reward_lyapunov"] == b["reward_lyapunov"] for a, b in zip(i0, i1))


def test_contact_term_prices_a_lifted_tip_at_lift_force():
    # the closed form with the lift price: a tip more than 1 mm off its wall in a scheduled
    # constrained phase adds lift_force to the force error, read from the plant's gap
    from controllers.task import TaskSchedule, TaskTolerances

    env = gym.make(FLOOR, mode="residual", w_contact=2.0, lift_force=5.0)
    obs, _ = env.reset(seed=0)
    cfg, core = env.unwrapped.config, env.unwrapped.core
    f_task, on = TaskSchedule(core.controller).contact_table(cfg.control_period, 1000)
    gap = core.loop._plant_view("gap")
    rng = np.random.default_rng(1)
    lifted = 0
    for k in range(1000):
        _, _, term, trunc, info = env.step(0.6 * rng.uniform(-1, 1, 2).astype(np.float32))
        off = gap[0] > TaskTolerances().contact_gap
        lifted += int(np.sum(on[k] * off))
        err = float(np.sum(on[k] * (np.abs(info["force"] - f_task[k]) + 5.0 * off)))
        expect = -2.0 * cfg.control_period / cfg.reward_time * err / 10.0
        assert info["reward_contact"] == pytest.approx(expect, rel=1e-12, abs=1e-300)
        if term or trunc:
            break
    assert lifted > 0  # the random residual does lift the tip: the price was exercised
    with pytest.raises(Exception, match="lift_force"):
        gym.make(FLOOR, lift_force=-1.0)


def test_lyapunov_term_is_log_of_period_mean_V():
    env = gym.make(FLOOR, mode="expert", V_reference="controller")
    _, _, infos = _rollout(env, 5)
    cfg = env.unwrapped.config
    for info in infos:
        mean_V = info["int_V"] / cfg.control_period
        expect = -cfg.control_period / cfg.reward_time * np.log1p(mean_V / cfg.V_ref)
        assert info["reward_lyapunov"] == pytest.approx(expect, rel=1e-12)


def test_lyapunov_term_uses_the_plants_V_under_mismatch():
    """With a +50 % payload the plant's mass matrix exceeds the controller's by a positive
    semidefinite term, so the plant's ∫V is at least the controller's, step by step; the
    reward is the documented formula of the plant's ∫V (the controller's ∫V is about 6 %
    lower, and a reward taken from it measurably different)."""
    env = gym.make(FLOOR, mode="expert", mismatch="payload", V_reference="controller",
                   w_contact=0.0)
    _, rewards, infos = _rollout(env, 800)
    cfg = env.unwrapped.config
    k = cfg.control_period / cfg.reward_time
    plant = np.array([i["int_V"] for i in infos])
    ctrl = np.array([i["int_V_controller"] for i in infos])
    lyap = np.array([i["reward_lyapunov"] for i in infos])
    assert np.all(plant >= ctrl * (1 - 1e-12)) and plant.sum() > 1.04 * ctrl.sum()
    expect = -k * np.log1p(plant / cfg.control_period / cfg.V_ref)
    np.testing.assert_allclose(lyap, expect, rtol=1e-12)
    from_ctrl = -k * np.log1p(ctrl / cfg.control_period / cfg.V_ref)
    assert abs(from_ctrl.sum() - lyap.sum()) > 0.005 * abs(lyap.sum())
    np.testing.assert_allclose(rewards, lyap, rtol=1e-12)   # the other weights are 0


def test_info_carries_the_cycle_table_row():
    env = gym.make(FLOOR, mode="expert")
    env.reset(seed=3)
    rows = []
    for _ in range(700):
        *_, info = env.step(np.zeros(2, np.float32))
        if info["transition"] is not None:
            rows.append(info["transition"])
    assert len(rows) == 1
    row = rows[0]
    assert row["cycle"] == 0 and 0.5 < row["lambda_I"] < 2.0 and row["n_impacts"] > 5
    assert row["V_tau0"] is not None and row["walls"] == ["floor"]


# -- failures and bad input ----------------------------------------------------------------
def test_bad_actions_raise_value_error():
    env = gym.make(FLOOR)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0], np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.inf, 0.0]))
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        env.step(np.zeros(3))


@pytest.mark.parametrize("action", [np.array([0.3, np.nan], np.float32),
                                    np.array([-np.inf, 0.1]), [0.2, float("nan")]])
def test_a_refused_action_changes_nothing(action):
    """The compiled step refuses a non-finite action before it touches the state: the env
    then steps exactly as a twin that never saw it (the same observation, reward, info)."""
    env, twin = gym.make(FLOOR), gym.make(FLOOR)
    for e in (env, twin):
        e.reset(seed=4)
        e.step(np.array([0.5, -0.5], np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(action)
    a = np.array([0.1, 0.2], np.float32)
    (o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2) = env.step(a), twin.step(a)
    assert np.array_equal(o1, o2) and r1 == r2 and (te1, tr1) == (te2, tr2)
    assert i1["steps"] == i2["steps"] == 2 and i1["t"] == i2["t"]
    for key in ("u_residual", "u_expert", "force"):
        assert np.array_equal(i1[key], i2[key]), key


@pytest.mark.parametrize("shape", [(1, 2), (2, 1), (1, 1, 2)])
def test_batch_shaped_action_to_a_single_env_is_refused(shape):
    """A (1, n) action is a policy that kept its batch axis: refused with the expected and
    the found shape (MuJoCo's do_simulation does the same), never flattened."""
    env = gym.make(FLOOR)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=rf"must have shape \(2,\).*got shape "
                                         rf"{re.escape(str(shape))}.*batch axis"):
        env.step(np.zeros(shape, np.float32))
    env.step(np.zeros(2, np.float32))   # the env is still usable


def test_vector_env_of_one_wants_its_batch_axis():
    vec = ComplementarityVectorEnv(1)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"must have shape \(1, 2\).*got shape \(2,\)"):
        vec.step(np.zeros(2, np.float32))
    obs, *_ = vec.step(np.zeros((1, 2), np.float32))
    assert obs.shape == (1, 24)


def test_out_of_range_action_is_clipped_and_counted():
    a = gym.make(FLOOR)
    b = gym.make(FLOOR)
    a.reset(seed=0)
    b.reset(seed=0)
    oa, *_, ia = a.step(np.array([5.0, -0.5]))
    ob, *_, ib = b.step(np.array([1.0, -0.5]))
    assert np.array_equal(oa, ob)
    assert ia["action_clipped"] == 1 and ib["action_clipped"] == 0
    assert ia["clipped_total"] == 1


@pytest.mark.parametrize("action, clipped_to, count", [
    ((-5.0, 0.5), (-1.0, 0.5), 1),
    ((0.3, -1.5), (0.3, -1.0), 1),
    ((-3.0, 7.0), (-1.0, 1.0), 2),
    ((-1.0, 1.0), (-1.0, 1.0), 0),          # the bounds themselves are not clipped
])
def test_action_below_minus_one_is_clipped_and_counted(action, clipped_to, count):
    a, b = gym.make(FLOOR), gym.make(FLOOR)
    a.reset(seed=0)
    b.reset(seed=0)
    oa, ra, *_, ia = a.step(np.array(action))
    ob, rb, *_, ib = b.step(np.array(clipped_to))
    assert np.array_equal(oa, ob) and ra == rb
    assert ia["action_clipped"] == count and ib["action_clipped"] == 0
    np.testing.assert_allclose(ia["u_residual"], np.array(clipped_to) * (5.0, 2.5))
    *_, ia2 = a.step(np.array(action))
    assert ia2["clipped_total"] == 2 * count


def test_step_after_end_without_reset_raises():
    env = gym.make(FLOOR, mode="expert", cycles=1, control_period=0.1)
    env.reset(seed=0)
    done = False
    while not done:
        *_, term, trunc, _ = env.step(np.zeros(2, np.float32))
        done = term or trunc
    assert trunc and not term
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(2, np.float32))


@pytest.mark.parametrize("vector", [False, True])
def test_a_non_finite_observation_never_gets_out(vector):
    """The compiled step flags a non-finite observation; the env then terminates the row
    with the failure ``non_finite_observation`` and returns a finite observation. (It
    cannot come from a finite state: here a NaN is planted in the observed parameters.)"""
    if vector:
        env = gym.make_vec(FLOOR, num_envs=2, vectorization_mode="vector_entry_point",
                           observe_params=True, autoreset_mode="SameStep")
    else:
        env = gym.make(FLOOR, observe_params=True)
    env.reset(seed=0)
    core = env.unwrapped.core if not vector else env.core
    core.params_obs[-1, 0] = np.nan
    a = np.zeros(env.action_space.shape, np.float32)
    obs, r, term, trunc, info = env.step(a)
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(r))
    if vector:
        assert term.tolist() == [False, True]
        assert info["failure"][1] == "non_finite_observation" and info["_failure"][1]
        assert not info["_failure"][0]
    else:
        assert term and not trunc
        assert info["failure"] == "non_finite_observation"
        assert info["failure_message"] == "the observation was not finite"


def test_agent_caused_failure_terminates_with_finite_observation():
    """Full torque on both joints drives the arm to a singularity (or the walls): the
    episode terminates, names the failure, and nothing escapes step()."""
    env = gym.make(FLOOR, mode="torque")
    env.reset(seed=0)
    for _ in range(2000):
        obs, r, term, trunc, info = env.step(np.array([1.0, 1.0], np.float32))
        assert np.all(np.isfinite(obs))
        if term:
            break
    assert term and info["failure"] in ("singularity", "divergence")
    assert "at t =" in info["failure_message"]
    assert info["reward_failure"] < 0
    assert np.isfinite(r)


def test_failure_costs_more_than_continuing():
    env = gym.make(FLOOR, mode="torque")
    _, rewards, infos = _rollout(env, 2000, scale=0.0)  # no torque: the arm falls
    assert infos[-1]["failure"] is not None or len(rewards) == 2000
    expert = gym.make(FLOOR, mode="expert")
    _, r_exp, _ = _rollout(expert, 2000)
    assert rewards.sum() < r_exp.sum()


# -- mismatch ----------------------------------------------------------------------------
def _expert_cost(**kw):
    env = gym.make(FLOOR, mode="expert", **kw)
    _, _, infos = _rollout(env, 2000)
    return sum(i["int_V"] for i in infos), infos


def test_mismatch_raises_the_expert_cost_and_oracle_restores_it():
    matched, _ = _expert_cost()
    payload, infos = _expert_cost(mismatch="payload")
    oracle, _ = _expert_cost(mismatch="payload", oracle=True)
    assert payload > 5 * matched
    assert oracle < 0.5 * payload
    assert infos[0]["params"]["payload"] == 0.5


def test_no_mismatch_is_bitwise_the_closed_loop():
    """mismatch=None: the env's plant is the nominal model and the loop is the one of
    run_closed_loop, step for step."""
    from controllers.closed_loop import run_closed_loop

    env = gym.make(FLOOR, mode="expert", init="scenario")
    env.reset(seed=0)
    for _ in range(300):
        env.step(np.zeros(2, np.float32))
    core = env.unwrapped.core
    sc = core.scenario
    res = run_closed_loop(core.controller, sc.sim, sc.theta0, duration=3.0, log_every=0)
    assert np.array_equal(res.final_state["phase"], core.loop.ST["phase"][:1])
    th_env = core.loop.theta[0]
    env2 = gym.make(FLOOR, mode="expert", init="scenario")
    env2.reset(seed=0)
    for _ in range(300):
        env2.step(np.zeros(2, np.float32))
    assert np.array_equal(th_env, env2.unwrapped.core.loop.theta[0])


def test_randomized_payload_is_drawn_per_episode_and_hidden():
    env = gym.make(FLOOR, mismatch="payload", randomize=True)
    seen = []
    for seed in range(4):
        obs, info = env.reset(seed=seed)
        seen.append(info["params"]["payload"])
        assert obs.shape == (24,)
    assert len(set(seen)) == 4 and all(0.0 <= p <= 0.6 for p in seen)
    env2 = gym.make(FLOOR, mismatch="payload", randomize=True, observe_params=True)
    obs, info = env2.reset(seed=0)
    assert obs.shape == (24 + 4,) and obs[-4] == pytest.approx(info["params"]["payload"])


# -- vector env ----------------------------------------------------------------------------
def test_make_vec_uses_the_native_vector_env():
    vec = gym.make_vec(FLOOR, num_envs=3)
    assert isinstance(vec.unwrapped, ComplementarityVectorEnv)
    assert vec.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (3, 24) and obs.dtype == np.float32


@pytest.mark.parametrize("mode, kw", [
    ("sync", {}),
    ("async", {}),
    ("vector_entry_point", {}),
])
def test_make_vec_modes_agree_under_mismatch(mode, kw):
    """Each vectorization mode of gym.make_vec builds the env with mismatch options, and all
    three give the same rollout as single envs seeded seed, seed + 1 (the native env is
    bitwise N single envs; sync and async are N single envs)."""
    N, steps, options = 2, 30, dict(mismatch="payload", randomize=True, mode="residual")
    vec = gym.make_vec(FLOOR, num_envs=N, vectorization_mode=mode, **kw, **options)
    try:
        assert vec.spec.kwargs["vectorization_mode"] == mode
        obs, info = vec.reset(seed=7)
        assert obs.shape == (N, 24) and obs.dtype == np.float32
        params = info["params"]   # sync/async merge the dicts key by key; native: per row
        payloads = [float(x) for x in (params["payload"] if isinstance(params, dict)
                                       else [p["payload"] for p in params])]
        assert len(set(payloads)) == N and all(0 <= p <= 0.6 for p in payloads)
        actions = np.random.default_rng(3).uniform(-1, 1, (steps, N, 2)).astype(np.float32)
        O, R = [obs], []
        for a in actions:
            o, r, term, trunc, _ = vec.step(a)
            assert not term.any() and not trunc.any()
            O.append(o)
            R.append(r)
    finally:
        vec.close()
    for b in range(N):
        env = gym.make(FLOOR, **options)
        o, i = env.reset(seed=7 + b)
        assert i["params"]["payload"] == payloads[b]
        np.testing.assert_array_equal(o, O[0][b])
        for k in range(steps):
            o, r, *_ = env.step(actions[k, b])
            np.testing.assert_array_equal(o, O[k + 1][b])
            assert r == R[k][b]


def test_make_vec_native_honours_max_episode_steps():
    """gym.make_vec hands the registered max_episode_steps (2000) to the native env, which
    truncates there as gym.make's TimeLimit does for a single env; a longer own episode
    needs the caller's max_episode_steps, a shorter one ends by itself."""
    zero = np.zeros((1, 2), np.float32)

    def length(vec):
        vec.reset(seed=0)
        for k in range(1, 5000):
            *_, term, trunc, _ = vec.step(zero)
            if term[0] or trunc[0]:
                assert trunc[0] and not term[0]
                return k

    kw = dict(mode="expert", control_period=0.005)
    with pytest.warns(UserWarning, match=r"max_episode_steps=2000.*own end at step 4000"):
        cut = gym.make_vec(FLOOR, num_envs=1, **kw)
    assert length(cut) == 2000
    whole = gym.make_vec(FLOOR, num_envs=1, max_episode_steps=4000, **kw)
    assert length(whole) == 4000
    assert length(gym.make_vec(FLOOR, num_envs=1, mode="expert", cycles=1)) == 1000
    assert length(gym.make_vec(FLOOR, num_envs=1, max_episode_steps=300, **kw)) == 300
    with pytest.raises(ValueError, match="max_episode_steps must be an integer >= 1"):
        ComplementarityVectorEnv(1, max_episode_steps=0)


@pytest.mark.parametrize("threads", [1, 2])
def test_vector_env_is_bitwise_n_single_envs(threads):
    N, steps = 4, 120
    vec = gym.make_vec(FLOOR, num_envs=N, threads=threads, mismatch="payload", randomize=True)
    obs_v, _ = vec.reset(seed=10)
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, (steps, N, 2)).astype(np.float32)
    O, R = [obs_v], []
    for k in range(steps):
        o, r, *_ = vec.step(actions[k])
        O.append(o)
        R.append(r)
    O, R = np.array(O), np.array(R)
    for b in range(N):
        env = gym.make(FLOOR, mismatch="payload", randomize=True)
        o, _ = env.reset(seed=10 + b)
        assert np.array_equal(o, O[0, b])
        for k in range(steps):
            o, r, *_ = env.step(actions[k, b])
            assert np.array_equal(o, O[k + 1, b]) and r == R[k, b], (b, k)


def test_vector_info_row_is_the_single_envs_info():
    """The two forms of EnvCore.info come from one table: row b of the vector env's info is
    the single env's info, key for key (numbers, arrays, the phase, the finished
    transition's row, the parameters), through a transition and its impacts."""
    kw = dict(mode="expert", control_period=0.05, mismatch="payload", randomize=True)
    N, steps = 2, 150
    vec = gym.make_vec(FLOOR, num_envs=N, vectorization_mode="vector_entry_point", **kw)
    vec.reset(seed=3)
    singles = [gym.make(FLOOR, **kw) for _ in range(N)]
    for b, env in enumerate(singles):
        env.reset(seed=3 + b)
    transitions = 0
    for _ in range(steps):
        a = np.zeros((N, 2), np.float32)
        *_, vinfo = vec.step(a)
        for b, env in enumerate(singles):
            *_, info = env.step(a[b])
            assert set(info) == {k for k in vinfo if not k.startswith("_")}
            for key, value in info.items():
                row = vinfo[key][b]
                if isinstance(value, np.ndarray):
                    assert np.array_equal(value, row), key
                else:
                    assert value == row and type(value) is type(row) or \
                        (isinstance(value, (int, float)) and value == row), key
            transitions += info["transition"] is not None
    assert transitions >= N  # every row finished a transition: its info row was compared


def test_vector_autoreset_next_step():
    vec = ComplementarityVectorEnv(2, mode="expert", cycles=1, control_period=0.5)
    vec.reset(seed=0)
    steps = 0
    while True:
        _, r, term, trunc, _ = vec.step(np.zeros((2, 2), np.float32))
        steps += 1
        if trunc.any():
            break
    assert steps == 20 and trunc.all()
    obs, r, term, trunc, _ = vec.step(np.zeros((2, 2), np.float32))
    assert np.all(r == 0.0) and not term.any() and not trunc.any()
    assert np.all(vec.core.steps == 0) and np.all(vec.core.loop.t == 0.0)


def test_vector_autoreset_same_step_keeps_final_obs():
    vec = ComplementarityVectorEnv(2, mode="expert", cycles=1, control_period=0.5,
                                   autoreset_mode="SameStep")
    vec.reset(seed=0)
    for _ in range(19):
        vec.step(np.zeros((2, 2), np.float32))
    obs, r, term, trunc, info = vec.step(np.zeros((2, 2), np.float32))
    assert trunc.all() and info["_final_obs"].all()
    assert info["final_obs"][0].shape == (24,)
    assert np.all(vec.core.loop.t == 0.0)  # already reset
    assert info["final_info"][0]["t"] == pytest.approx(10.0)


def test_vector_bad_input():
    vec = ComplementarityVectorEnv(2)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 2\)"):
        vec.step(np.zeros(2))
    with pytest.raises(ValueError, match="autoreset_mode"):
        ComplementarityVectorEnv(2, autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="num_envs"):
        ComplementarityVectorEnv(0)


# -- rendering ---------------------------------------------------------------------------
def test_rgb_array_render():
    env = gym.make(FLOOR, render_mode="rgb_array", render_size=128)
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    frame = env.render()
    assert frame.shape == (128, 128, 3) and frame.dtype == np.uint8
    vec = ComplementarityVectorEnv(2, render_mode="rgb_array", render_size=96)
    vec.reset(seed=0)
    frames = vec.render()
    assert len(frames) == 2 and frames[1].shape == (96, 96, 3)


def test_record_video(tmp_path):
    pytest.importorskip("moviepy")
    env = gym.make(FLOOR, render_mode="rgb_array", render_size=128, cycles=1,
                   control_period=0.5)
    env = gym.wrappers.RecordVideo(env, str(tmp_path), episode_trigger=lambda k: True,
                                   disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        *_, term, trunc, _ = env.step(np.zeros(2, np.float32))
        done = term or trunc
    env.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


def test_envs_package_exports():
    assert set(envs.__all__) >= {"ComplementarityArmEnv", "ComplementarityVectorEnv",
                                 "EnvConfig", "MismatchConfig"}
