"""The ``friction`` mismatch preset of the environments (issue 17): hidden Coulomb friction
at the walls under the friction-blind [MB08] expert; the tangential forces in ``info``; the
friction cone in ``rgb_array`` frames."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from controllers.scenarios import SCENARIOS
from envs.config import MISMATCH_PRESETS, EnvConfig, MismatchConfig
from envs.rendering import ArmRenderer
from sim.errors import ConfigError, ShapeError

FLOOR = "Complementarity/TwoLinkFloor-v0"
CORNER = "Complementarity/TwoLinkCorner-v0"


def _episode(env, seed, steps):
    env.reset(seed=seed)
    infos = []
    for _ in range(steps):
        *_, term, trunc, info = env.step(np.zeros(env.action_space.shape, np.float32))
        infos.append(info)
        if term or trunc:
            break
    return infos


def test_preset_is_mu_on_every_wall_and_the_other_presets_are_frictionless():
    assert MISMATCH_PRESETS["friction"].mu == 0.25
    for name, preset in MISMATCH_PRESETS.items():
        if name != "friction":
            assert preset.mu is None and not preset.has_friction, name
    arm = SCENARIOS["corner"].arm
    _, walls = MISMATCH_PRESETS["friction"].plant(arm, SCENARIOS["corner"].walls)
    assert [w.mu for w in walls] == [0.25, 0.25]
    _, walls = MISMATCH_PRESETS["friction"].plant(arm, SCENARIOS["corner"].walls,
                                                  mu=(0.1, 0.4))
    assert [w.mu for w in walls] == [0.1, 0.4]
    with pytest.raises(ConfigError, match="one coefficient per wall"):
        MISMATCH_PRESETS["friction"].plant(arm, SCENARIOS["corner"].walls, mu=(0.1,))


@pytest.mark.parametrize("kw, match", [
    ({"mu": -0.1}, "mu must be >= 0"),
    ({"mu": float("nan")}, "mu must be finite"),
    ({"mu": 0.2, "mu_range": (0.5, 0.1)}, "low <= high"),
    ({"mu": 0.2, "mu_range": (-0.1, 0.3)}, r"mu_range\[0\] must be >= 0"),
])
def test_bad_friction_mismatch_is_refused(kw, match):
    with pytest.raises(ConfigError, match=match):
        MismatchConfig(**kw)


def test_randomized_mu_is_drawn_per_wall_and_episode_and_hidden():
    env = gym.make(CORNER, mismatch="friction", randomize=True)
    seen = []
    for seed in range(5):
        obs, info = env.reset(seed=seed)
        mu = info["params"]["mu"]
        assert len(mu) == 2 and all(0.0 <= x <= 0.5 for x in mu)
        assert mu[0] != mu[1]
        seen.append(mu)
        # the plant simulates these walls; the controller keeps its frictionless model
        core = env.unwrapped.core
        assert [w.mu for w in core.loop.plants[0].walls] == list(mu)
        assert all(w.mu == 0.0 for w in core.controller.walls)
        assert obs.shape == env.observation_space.shape
    assert len(set(seen)) == 5
    # the same seed draws the same mu; a frictionless env reports mu = 0
    assert env.reset(seed=3)[1]["params"]["mu"] == seen[3]
    assert gym.make(CORNER).reset(seed=0)[1]["params"]["mu"] == (0.0, 0.0)


def test_friction_draws_leave_the_other_draws_unchanged():
    """mu is drawn after the payload, so a payload-and-friction mismatch draws the payload
    preset's payload for the same seed."""
    both = MismatchConfig(payload=0.5, mu=0.2)
    a = gym.make(FLOOR, mismatch="payload", randomize=True)
    b = gym.make(FLOOR, mismatch=both, randomize=True)
    for seed in range(3):
        pa = a.reset(seed=seed)[1]["params"]
        pb = b.reset(seed=seed)[1]["params"]
        assert pa["payload"] == pb["payload"] and pa["mu"] == (0.0,)
        assert 0.0 <= pb["mu"][0] <= 0.5


def test_observe_params_appends_mu_only_under_friction():
    base = gym.make(FLOOR, observe_params=True, mismatch="payload")
    fric = gym.make(FLOOR, observe_params=True, mismatch="friction", randomize=True)
    assert fric.observation_space.shape[0] == base.observation_space.shape[0] + 1
    obs, info = fric.reset(seed=2)
    assert obs[-1] == pytest.approx(info["params"]["mu"][0])


def test_info_forces_frictionless_have_no_tangential_part():
    env = gym.make(FLOOR, mode="expert")
    infos = _episode(env, 0, 800)
    F = np.array([i["force"] for i in infos])
    Ft = np.array([i["force_t"] for i in infos])
    slip = np.array([i["slip"] for i in infos])
    assert F.shape == Ft.shape == slip.shape == (len(infos), 1)
    assert F.max() > 0.5            # it lands on the floor and pushes within 8 s
    assert np.all(Ft == 0.0) and np.all(slip == 0)


def test_info_tangential_force_stays_in_the_coulomb_cone():
    """|P_t| <= mu P_n at every simulator step, so the period means obey the same cone:
    |force_t| <= mu force. In the constrained phase the tip slides and friction acts."""
    mu = 0.25
    env = gym.make(FLOOR, mode="expert", mismatch="friction")
    infos = _episode(env, 1, 2000)
    F = np.array([i["force"][0] for i in infos])
    Ft = np.array([i["force_t"][0] for i in infos])
    slip = np.array([i["slip"][0] for i in infos])
    assert np.all(np.abs(Ft) <= mu * F * (1.0 + 1e-9) + 1e-12)
    sliding = np.flatnonzero(np.isin(slip, (2, 3)))
    assert sliding.size > 50
    # sliding at the end of a period: the period's force is (nearly) on the cone's edge
    k = sliding[len(sliding) // 2]
    assert abs(Ft[k]) == pytest.approx(mu * F[k], rel=0.05)
    assert infos[-1]["failure"] is None


def test_hidden_friction_raises_the_experts_cost():
    base = sum(i["int_V"] for i in _episode(gym.make(FLOOR, mode="expert"), 4, 2000))
    fric = sum(i["int_V"] for i in _episode(gym.make(FLOOR, mode="expert",
                                                     mismatch="friction"), 4, 2000))
    assert fric > 1.2 * base


def test_vector_env_is_bitwise_single_envs_under_random_friction():
    N, steps = 3, 80
    vec = gym.make_vec(CORNER, num_envs=N, mismatch="friction", randomize=True)
    obs_v, _ = vec.reset(seed=20)
    rng = np.random.default_rng(7)
    actions = rng.uniform(-1, 1, (steps, N, 2)).astype(np.float32)
    O, FT = [obs_v], []
    for k in range(steps):
        o, _r, *_, info = vec.step(actions[k])
        O.append(o)
        FT.append(info["force_t"])
    for b in range(N):
        env = gym.make(CORNER, mismatch="friction", randomize=True)
        o, _ = env.reset(seed=20 + b)
        assert np.array_equal(o, O[0][b])
        for k in range(steps):
            o, _r, *_, info = env.step(actions[k, b])
            assert np.array_equal(o, O[k + 1][b]), (b, k)
            assert np.array_equal(info["force_t"], FT[k][b]), (b, k)


def test_renderer_draws_the_cone_only_with_friction():
    sc = SCENARIOS["floor"]
    r = ArmRenderer(sc.arm, sc.walls, sc.reference)
    theta = [0.9, -1.6]
    plain = r.render(theta, forces=[20.0])
    same = r.render(theta, forces=[20.0], tangential_forces=[0.0], mu=[0.0])
    cone = r.render(theta, forces=[20.0], tangential_forces=[0.0], mu=[0.4])
    tilted = r.render(theta, forces=[20.0], tangential_forces=[8.0], mu=[0.4])
    assert np.array_equal(plain, same)
    assert not np.array_equal(plain, cone)
    assert not np.array_equal(cone, tilted)
    with pytest.raises(ShapeError, match=r"tangential_forces must have shape \(1,\)"):
        r.render(theta, forces=[1.0], tangential_forces=[1.0, 2.0])
    with pytest.raises(ValueError, match="mu must be >= 0"):
        r.render(theta, forces=[1.0], mu=[-0.1])


def test_env_frame_under_friction_is_drawn():
    env = gym.make(FLOOR, mode="expert", mismatch="friction", render_mode="rgb_array")
    _episode(env, 1, 700)
    frame = env.render()
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8


def test_friction_is_a_valid_mismatch_keyword():
    assert EnvConfig(mismatch="friction", randomize=True).mismatch_config.has_friction
    with pytest.raises(ConfigError, match="Did you mean 'friction'"):
        EnvConfig(mismatch="frction")


def test_evaluation_oracle_under_friction_is_the_frictionless_plant_from_the_same_state():
    """agents.evaluate's oracle under a friction mismatch: μ = 0 drawn from [0, 0], so the
    episode starts where the expert's does and is the frictionless expert bitwise."""
    from agents.evaluate import _without_friction

    kw = {"mismatch": "friction", "randomize": True}
    oracle_kw = dict(kw, **_without_friction(kw))
    fric = gym.make(FLOOR, mode="expert", **kw)
    orc = gym.make(FLOOR, mode="expert", **oracle_kw)
    plain = gym.make(FLOOR, mode="expert")
    o1, i1 = fric.reset(seed=5)
    o2, i2 = orc.reset(seed=5)
    assert np.array_equal(o1, o2) and i2["params"]["mu"] == (0.0,) and i1["params"]["mu"][0] > 0
    th = orc.unwrapped.core.loop.theta[0].copy()
    plain.reset(seed=5, options={"theta": th})
    for _ in range(300):
        a = orc.step(np.zeros(2, np.float32))
        b = plain.step(np.zeros(2, np.float32))
        assert np.array_equal(a[0], b[0]) and a[1] == b[1]
    assert _without_friction({"mismatch": "payload"}) == {}
