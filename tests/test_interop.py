"""The envs as RL libraries' users write them: TorchRL, Stable-Baselines3, Gymnasium's
common wrappers stacked as CleanRL stacks them, and skrl, each with its own env wrappers
and trainers. Each test runs when its library is installed (the ``interop`` extra, part
of ``dev``) and is skipped otherwise, with the reason. Training tests use one torch
thread, tiny networks and a few hundred frames: they check that the pieces fit and the
losses stay finite, not that anything learns."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from envs import ENV_IDS

FLOOR = "Complementarity/TwoLinkFloor-v0"
INSTALL = "pip install -e '.[interop]'"


def _need(module: str):
    return pytest.importorskip(module, reason=f"{module} is not installed ({INSTALL})")


@pytest.fixture
def one_torch_thread():
    torch = _need("torch")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield torch
    torch.set_num_threads(before)


# -- TorchRL -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def torchrl_envs():
    _need("torchrl")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")       # torchrl's import-time notices
        from torchrl.envs import GymEnv, GymWrapper, SerialEnv
        from torchrl.envs.utils import check_env_specs
    return GymEnv, GymWrapper, SerialEnv, check_env_specs


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_torchrl_gym_env_builds_every_id(torchrl_envs, env_id):
    """GymEnv(id) passes frameskip=1 first and falls back on Python's standard TypeError."""
    GymEnv, _, _, check_env_specs = torchrl_envs
    env = GymEnv(env_id)
    inner = env._env
    from controllers.scenarios import SCENARIOS

    assert env.action_spec.shape == inner.action_space.shape == (
        SCENARIOS[ENV_IDS[env_id]].arm.n,)
    assert env.observation_spec["observation"].shape == inner.observation_space.shape
    check_env_specs(env)
    td = env.rollout(5)
    assert td["next", "reward"].shape == (5, 1)
    assert bool(np.isfinite(td["next", "observation"].numpy()).all())


def test_torchrl_frame_skip_falls_back_to_torchrls_own(torchrl_envs):
    GymEnv, *_ = torchrl_envs
    env = GymEnv(FLOOR, frame_skip=2, mode="expert")
    env.rollout(5)
    assert env.wrapper_frame_skip == 2
    assert env._env.unwrapped.core.steps[0] == 10      # 5 TorchRL steps of 2 env steps


def test_torchrl_sees_the_truncation(torchrl_envs):
    """One 100-step episode (cycles=1, control_period=0.1): TorchRL stops there with
    truncated=True and terminated=False."""
    GymEnv, *_ = torchrl_envs
    env = GymEnv(FLOOR, mode="expert", cycles=1, control_period=0.1)
    td = env.rollout(500, break_when_any_done=True)
    assert td.shape == (100,)
    assert bool(td["next", "truncated"][-1]) and not bool(td["next", "terminated"].any())
    assert not bool(td["next", "truncated"][:-1].any())


def test_torchrl_gym_wrapper_and_serial_env(torchrl_envs):
    GymEnv, GymWrapper, SerialEnv, check_env_specs = torchrl_envs
    wrapped = GymWrapper(gym.make(FLOOR, mismatch="payload"))
    check_env_specs(wrapped)
    serial = SerialEnv(2, lambda: GymEnv(FLOOR, mode="torque"))
    try:
        check_env_specs(serial)
        td = serial.rollout(4)
        assert td.batch_size == (2, 4)
        assert td["next", "observation"].shape == (2, 4, 24)
    finally:
        serial.close()


def test_torchrl_ppo_with_its_own_collector_gae_and_clip_loss(torchrl_envs, one_torch_thread):
    torch = one_torch_thread
    GymEnv, *_ = torchrl_envs
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torch import nn
    from torchrl.collectors import Collector
    from torchrl.envs import DoubleToFloat, TransformedEnv
    from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE

    torch.manual_seed(0)
    env = TransformedEnv(GymEnv(FLOOR), DoubleToFloat())
    env.set_seed(0)
    obs_dim, n = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    actor_net = nn.Sequential(MLP(in_features=obs_dim, out_features=2 * n, num_cells=[16]),
                              NormalParamExtractor())
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=["observation"], out_keys=["loc", "scale"]),
        spec=env.action_spec, in_keys=["loc", "scale"], distribution_class=TanhNormal,
        distribution_kwargs={"low": env.action_spec.space.low,
                             "high": env.action_spec.space.high},
        return_log_prob=True)
    critic = ValueOperator(MLP(in_features=obs_dim, out_features=1, num_cells=[16]),
                           in_keys=["observation"])
    gae = GAE(gamma=0.99, lmbda=0.95, value_network=critic, average_gae=True)
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=1e-3)
    optim = torch.optim.Adam(loss.parameters(), lr=3e-4)
    before = [p.detach().clone() for p in loss.parameters()]
    collector = Collector(env, actor, frames_per_batch=64, total_frames=192)
    iterations = 0
    try:
        for batch in collector:
            assert batch.numel() == 64
            with torch.no_grad():
                gae(batch)
            for _ in range(2):
                out = loss(batch.reshape(-1))
                total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                for key in ("loss_objective", "loss_critic", "loss_entropy"):
                    assert math.isfinite(out[key].item()), key
                optim.zero_grad()
                total.backward()
                optim.step()
            collector.update_policy_weights_()
            iterations += 1
    finally:
        collector.shutdown()
    assert iterations == 3
    assert any(not torch.equal(a, b.detach()) for a, b in zip(before, loss.parameters()))


# -- Stable-Baselines3 -------------------------------------------------------------------
def test_sb3_make_vec_env_dummy_vec_env_and_vec_check_nan():
    """SB3's own path: make_vec_env with the "module:id" string, DummyVecEnv, Monitor, and
    VecCheckNan over 2000 random torque steps (the arm falls and fails often, so
    autoreset and terminal observations are exercised)."""
    _need("stable_baselines3")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan

    vec = make_vec_env("envs:" + FLOOR, n_envs=2, seed=0, vec_env_cls=DummyVecEnv,
                       env_kwargs={"mode": "torque"})
    vec = VecCheckNan(vec, raise_exception=True, check_inf=True)
    vec.action_space.seed(0)
    obs = vec.reset()
    assert obs.shape == (2, 24)
    episodes, length = [], np.zeros(2, int)
    for _ in range(2000):
        actions = np.stack([vec.action_space.sample() for _ in range(2)])
        obs, rewards, dones, infos = vec.step(actions)
        length += 1
        assert np.isfinite(obs).all() and np.isfinite(rewards).all()
        for b in np.flatnonzero(dones):
            info = infos[b]
            assert np.isfinite(info["terminal_observation"]).all()
            assert info["episode"]["l"] == length[b]
            episodes.append(info["failure"] or "truncated")
            length[b] = 0
    vec.close()
    assert len(episodes) >= 2


# -- Gymnasium's wrappers, stacked as CleanRL stacks them --------------------------------
def test_cleanrl_wrapper_stack_runs_an_episode_to_its_end():
    """cleanrl/ppo_continuous_action.py's make_env: RecordEpisodeStatistics, ClipAction,
    NormalizeObservation, TransformObservation (clip), NormalizeReward, TransformReward
    (clip); out-of-range actions reach ClipAction, never the env."""
    env = gym.make(FLOOR)
    env = gym.wrappers.FlattenObservation(env)
    env = gym.wrappers.RecordEpisodeStatistics(env)
    env = gym.wrappers.ClipAction(env)
    env = gym.wrappers.NormalizeObservation(env)
    env = gym.wrappers.TransformObservation(env, lambda o: np.clip(o, -10, 10),
                                            env.observation_space)
    env = gym.wrappers.NormalizeReward(env, gamma=0.99)
    env = gym.wrappers.TransformReward(env, lambda r: np.clip(r, -10, 10))
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    raw_return, steps, clipped_by_env = 0.0, 0, 0
    while True:
        a = 0.2 * rng.standard_normal(2)
        if steps % 50 == 0:
            a = np.array([3.0, -3.0])                     # ClipAction's job
        obs, reward, term, trunc, info = env.step(a)
        steps += 1
        raw_return += sum(v for k, v in info.items() if k.startswith("reward_"))
        clipped_by_env += info["action_clipped"]
        assert np.all(np.abs(obs) <= 10) and abs(reward) <= 10
        if term or trunc:
            break
    assert trunc and not term and steps == 2000
    stats = info["episode"]
    assert stats["l"] == steps
    assert stats["r"] == pytest.approx(raw_return, rel=1e-9)   # before NormalizeReward
    assert stats["t"] > 0
    assert clipped_by_env == 0


# -- skrl ----------------------------------------------------------------------------------
def test_skrl_ppo_trains_with_its_sequential_trainer(tmp_path, one_torch_thread):
    torch = one_torch_thread
    _need("skrl")
    from skrl.agents.torch.ppo import PPO, PPO_CFG
    from skrl.envs.wrappers.torch import wrap_env
    from skrl.memories.torch import RandomMemory
    from skrl.models.torch import DeterministicMixin, GaussianMixin, Model
    from skrl.trainers.torch import SequentialTrainer
    from torch import nn

    class Policy(GaussianMixin, Model):
        def __init__(self, observation_space, action_space, device):
            Model.__init__(self, observation_space=observation_space,
                           action_space=action_space, device=device)
            GaussianMixin.__init__(self, clip_actions=True)
            self.net = nn.Sequential(nn.Linear(self.num_observations, 16), nn.Tanh(),
                                     nn.Linear(16, self.num_actions))
            self.log_std = nn.Parameter(torch.full((self.num_actions,), -1.0))

        def compute(self, inputs, role=""):
            return self.net(inputs["observations"]), {"log_std": self.log_std}

    class Value(DeterministicMixin, Model):
        def __init__(self, observation_space, action_space, device):
            Model.__init__(self, observation_space=observation_space,
                           action_space=action_space, device=device)
            DeterministicMixin.__init__(self)
            self.net = nn.Sequential(nn.Linear(self.num_observations, 16), nn.Tanh(),
                                     nn.Linear(16, 1))

        def compute(self, inputs, role=""):
            return self.net(inputs["observations"]), {}

    torch.manual_seed(0)
    env = wrap_env(gym.make(FLOOR), wrapper="gymnasium", verbose=False)
    device = env.device
    models = {"policy": Policy(env.observation_space, env.action_space, device),
              "value": Value(env.observation_space, env.action_space, device)}
    cfg = PPO_CFG(rollouts=32, learning_epochs=2, mini_batches=2)
    cfg.experiment.directory = str(tmp_path)
    cfg.experiment.write_interval = 0          # keep the losses in memory, write nothing
    cfg.experiment.checkpoint_interval = 0
    agent = PPO(models=models, memory=RandomMemory(memory_size=32, num_envs=env.num_envs,
                                                   device=device),
                observation_space=env.observation_space, action_space=env.action_space,
                device=device, cfg=cfg)
    trainer = SequentialTrainer(env=env, agents=agent, cfg={
        "timesteps": 128, "headless": True, "disable_progressbar": True,
        "close_environment_at_exit": False})
    trainer.train()
    env.close()
    policy_losses = agent.tracking_data["Loss / Policy loss"]
    value_losses = agent.tracking_data["Loss / Value loss"]
    assert len(policy_losses) == 4                             # 128 steps / 32 per update
    assert all(math.isfinite(x) for x in policy_losses + value_losses)


def test_interop_extra_lists_the_libraries_tested_here():
    """The extra that CI installs (through ``dev``) carries every library of this file."""
    import tomllib
    from pathlib import Path

    meta = tomllib.loads((Path(__file__).parent.parent / "pyproject.toml").read_text())
    extras = meta["project"]["optional-dependencies"]
    names = {r.split(">")[0].split("=")[0].split("<")[0].strip() for r in extras["interop"]}
    assert {"torchrl", "skrl"} <= names
    assert set(extras["interop"]) <= set(extras["dev"])
