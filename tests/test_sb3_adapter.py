"""The SB3 VecEnv adapter: SB3's own checks of its contract, terminal observations, and a
few learning steps of PPO and SAC on it."""

from __future__ import annotations

import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")

from agents import make_sb3_vec_env  # noqa: E402
from agents.sb3_vec_env import SB3VecEnv  # noqa: E402
from envs import ComplementarityVectorEnv  # noqa: E402

FLOOR = "Complementarity/TwoLinkFloor-v0"


def test_adapter_steps_and_hands_over_terminal_observations():
    vec = make_sb3_vec_env(FLOOR, n_envs=3, seed=0, monitor=False, cycles=1,
                           control_period=0.5)
    obs = vec.reset()
    assert obs.shape == (3, 24)
    for _ in range(20):
        obs, rew, dones, infos = vec.step(np.zeros((3, 2), np.float32))
        assert rew.dtype == np.float32 and len(infos) == 3
    assert dones.all()
    assert infos[0]["terminal_observation"].shape == (24,)
    assert infos[0]["TimeLimit.truncated"] is True
    assert np.all(vec.venv.core.loop.t == 0.0)  # reset in the same step


def test_adapter_seeding_is_reproducible():
    def first_obs():
        vec = make_sb3_vec_env(FLOOR, n_envs=2, seed=7, monitor=False)
        return vec.reset()
    assert np.array_equal(first_obs(), first_obs())


def test_adapter_refuses_next_step_autoreset():
    with pytest.raises(ValueError, match="SameStep"):
        SB3VecEnv(ComplementarityVectorEnv(2))


@pytest.mark.parametrize("algo", ["PPO", "SAC"])
def test_sb3_learns_on_the_adapter(algo, tmp_path):
    import torch
    from stable_baselines3.common.logger import configure

    torch.set_num_threads(1)
    vec = make_sb3_vec_env(FLOOR, n_envs=2, seed=0)
    cls = getattr(sb3, algo)
    kw = {"n_steps": 32, "batch_size": 32} if algo == "PPO" else {"learning_starts": 16,
                                                                  "batch_size": 16}
    model = cls("MlpPolicy", vec, seed=0, device="cpu", **kw)
    # a logger of its own: without one, SB3 makes an SB3-<date> folder in the temp dir
    model.set_logger(configure(str(tmp_path / "logs"), ["csv"]))
    model.learn(total_timesteps=64)
    assert (tmp_path / "logs" / "progress.csv").exists()
    action, _ = model.predict(vec.reset(), deterministic=True)
    assert action.shape == (2, 2)
