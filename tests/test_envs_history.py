"""``observe_history``: the last k control periods of (q − q_d, expert torque) in the
observation, for a policy that must infer a hidden payload from how the arm responds."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from envs import ComplementarityVectorEnv
from envs.config import EnvConfig
from envs.core import observation_layout
from sim.errors import ConfigError

FLOOR = "Complementarity/TwoLinkFloor-v0"
K = 3


def _part(env, name):
    col = 0
    for part, size, _ in observation_layout(env.unwrapped.core.config):
        if part == name:
            return slice(col, col + size)
        col += size
    raise KeyError(name)


def test_history_is_the_last_periods_newest_first():
    env = gym.make(FLOOR, mismatch="payload", randomize=True, observe_history=K,
                   observe_integral=True)
    n = 2
    scale = env.unwrapped.core.scale
    obs, _ = env.reset(seed=3)
    hist = _part(env, "history")
    assert hist.stop == obs.shape[0]  # last: the compiled kernels write the columns before it
    assert np.all(obs[hist] == 0.0)
    rng = np.random.default_rng(0)
    blocks = []
    for _ in range(6):
        obs, _, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        assert not (term or trunc)
        q, q_d = obs[_part(env, "q")], obs[_part(env, "q_d")]
        newest = np.concatenate([q.astype(float) - q_d, info["u_expert"] / scale])
        blocks.insert(0, newest)
        h = obs[hist].reshape(K, 2 * n)
        # newest first: q − q_d of this period (to float32 rounding of q and q_d) and the
        # expert's mean torque over it, scaled
        np.testing.assert_allclose(h[0], newest, rtol=1e-5, atol=1e-6)
        for j in range(1, K):
            expect = blocks[j] if j < len(blocks) else np.zeros(2 * n)
            np.testing.assert_allclose(h[j], expect, rtol=1e-5, atol=1e-6)
    # a reset forgets the history
    obs, _ = env.reset(seed=4)
    assert np.all(obs[hist] == 0.0)


def test_history_leaves_the_rest_of_the_observation_bitwise():
    base = gym.make(FLOOR, mismatch="payload", randomize=True)
    with_h = gym.make(FLOOR, mismatch="payload", randomize=True, observe_history=K)
    d = base.observation_space.shape[0]
    assert with_h.observation_space.shape == (d + 2 * 2 * K,)
    o1, _ = base.reset(seed=1)
    o2, _ = with_h.reset(seed=1)
    assert np.array_equal(o1, o2[:d])
    for k in range(40):
        a = np.full(2, 0.3 * np.sin(k), np.float32)
        o1, r1, *_ = base.step(a)
        o2, r2, *_ = with_h.step(a)
        assert np.array_equal(o1, o2[:d]) and r1 == r2


def test_vector_history_is_bitwise_the_single_envs_and_resets_per_row():
    N, steps = 3, 44
    vec = ComplementarityVectorEnv(N, mismatch="payload", randomize=True, observe_history=K,
                                   cycles=1, control_period=0.25)
    O = [vec.reset(seed=7)[0]]
    rng = np.random.default_rng(2)
    actions = rng.uniform(-1, 1, (steps, N, 2)).astype(np.float32)
    ended = []
    for k in range(steps):
        o, _, term, trunc, _ = vec.step(actions[k])
        O.append(o)
        ended.append(term | trunc)
    for b in range(N):
        env = gym.make(FLOOR, mismatch="payload", randomize=True, observe_history=K,
                       cycles=1, control_period=0.25)
        o, _ = env.reset(seed=7 + b)
        assert np.array_equal(o, O[0][b])
        for k in range(steps):
            if k > 0 and ended[k - 1][b]:
                break  # the vector env autoresets this row at this step
            o, *_ = env.step(actions[k, b])
            assert np.array_equal(o, O[k + 1][b]), (b, k)
    hist = slice(vec.single_observation_space.shape[0] - 2 * 2 * K, None)
    first_end = next(k for k, e in enumerate(ended) if e.any())
    row = int(np.flatnonzero(ended[first_end])[0])
    # NEXT_STEP autoreset: the step after the end returns the reset observation
    assert np.all(O[first_end + 2][row][hist] == 0.0)


@pytest.mark.parametrize("value, message", [
    (-1, "observe_history must be >= 0"),
    (2.5, "observe_history must be an integer"),
    (True, "observe_history must be a number"),
    (1000, "observe_history must be <= 64"),
])
def test_bad_history_is_refused(value, message):
    with pytest.raises(ConfigError, match=message):
        EnvConfig(observe_history=value)


def test_history_given_as_a_whole_float_is_an_int():
    assert EnvConfig(observe_history=4.0).observe_history == 4
    assert isinstance(EnvConfig(observe_history=4.0).observe_history, int)
