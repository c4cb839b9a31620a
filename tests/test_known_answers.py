"""Known answers for four formulas that mutation testing could change with every other
test still passing (issue 30, part 5): small inputs whose exact outputs are worked out by
hand below, so that a changed index, factor or bound fails here.

* the adaptive gains per parameter type (``AdaptiveConfig.gains``, docs/adaptive.md);
* the inertia bound of the adaptive law's bounded projection (``AdaptiveConfig.bounds``);
* the expert-oracle gap closed, with an oracle whose cost is not 0 (``experiments.rl_stats``);
* the range from which the ``friction`` mismatch preset draws each wall's μ.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from controllers.baselines import AdaptiveConfig
from controllers.regressor import (
    FIRST_MOMENT,
    JOINT_INERTIA,
    MASS,
    ParameterBounds,
    project_parameters,
)
from envs.config import MISMATCH_PRESETS, MismatchConfig

# -- the adaptive law: Gamma's layout and the projection's inertia bound --------------------


def test_per_type_gains_repeat_link_by_link_in_the_order_of_pi():
    """pi = (m_0, h_0, J_0, m_1, h_1, J_1, ...): the 3-tuple (mass, first moment, inertia)
    gains repeat once per link, entry 3 i + k getting the gain of type k."""
    gains = AdaptiveConfig(gain=(1.0, 20.0, 300.0)).gains(3)
    np.testing.assert_array_equal(gains, [1.0, 20.0, 300.0] * 3)
    for i in range(3):
        assert (gains[3 * i + MASS], gains[3 * i + FIRST_MOMENT],
                gains[3 * i + JOINT_INERTIA]) == (1.0, 20.0, 300.0)
    np.testing.assert_array_equal(AdaptiveConfig(gain=10.0).gains(2), [10.0] * 6)
    np.testing.assert_array_equal(AdaptiveConfig(gain=(0.0, 1.0, 2.0)).gains(1),
                                  [0.0, 1.0, 2.0])


def test_the_bounded_projection_from_the_model_by_hand():
    """With k = bound_factor: m in [m/k, k m], |h| <= m l, J <= k (I + m l^2). Two links
    (m, l, I) = (2, 0.5, 0.125) and (1, 0.25, 0.0625), values exact in binary:
    k = 4 gives J_max = 4 (0.125 + 2 * 0.25) = 2.5 and 4 (0.0625 + 1 * 0.0625) = 0.5;
    k = 2 gives 1.25 and 0.25."""
    model = SimpleNamespace(m=[2.0, 1.0], l=[0.5, 0.25], I=[0.125, 0.0625])
    b = AdaptiveConfig().bounds(model)
    assert isinstance(b, ParameterBounds)
    assert b.m_min == (0.5, 0.25) and b.m_max == (8.0, 4.0)
    assert b.com_max == (0.5, 0.25)
    assert b.J_max == (2.5, 0.5)
    assert b.I_min == 0.0
    b2 = AdaptiveConfig(bound_factor=2.0, I_min=0.01).bounds(model)
    assert b2.J_max == (1.25, 0.25) and b2.m_min == (1.0, 0.5) and b2.m_max == (4.0, 2.0)
    assert b2.I_min == 0.01
    # a bound given by hand wins over the derived one
    assert AdaptiveConfig(J_max=3.0).bounds(model).J_max == 3.0
    # J_max >= m_max com_max^2: every mass and centre of mass of the box is reachable
    assert all(m_max * c * c <= j_max
               for j_max, m_max, c in zip(b.J_max, b.m_max, b.com_max, strict=True))


def test_the_projection_clips_the_inertia_about_the_joint_to_the_bound():
    """Link 0 has J = 10 above J_max = 2.5: clipped to 2.5. Link 1 has J = 0.01 below its
    floor h^2/m + I_min = 0.25^2 / 1 + 0 = 0.0625: raised to it. Masses and first
    moments inside the box are kept."""
    model = SimpleNamespace(m=[2.0, 1.0], l=[0.5, 0.25], I=[0.125, 0.0625])
    bounds = AdaptiveConfig().bounds(model)
    out = project_parameters([2.0, 0.5, 10.0, 1.0, 0.25, 0.01], bounds)
    np.testing.assert_array_equal(out, [2.0, 0.5, 2.5, 1.0, 0.25, 0.0625])


# -- the gap closed, with an oracle above 0 ------------------------------------------------------


def test_gap_closed_with_a_nonzero_oracle():
    """(IQM(expert) - IQM(x)) / (IQM(expert) - IQM(oracle)): expert 4, oracle 1, x = 2
    closes (4 - 2) / (4 - 1) = 2/3 of the gap (2/4 = 1/2 if the oracle's cost were taken
    as 0, 2/1 if the expert's). A trimmed outlier (IQM over 4 episodes keeps the middle
    two) must not move it."""
    rl_stats = pytest.importorskip("experiments.rl_stats")
    pytest.importorskip("rliable")
    expert, oracle = [[4.0, 4.0, 4.0, 4.0]], [[1.0, 1.0, 1.0, 1.0]]
    assert rl_stats.gap_closed([[2.0, 2.0, 2.0, 2.0]], expert, oracle) == 2.0 / 3.0
    assert rl_stats.gap_closed([[2.0, 2.0, 2.0, 90.0]], expert, oracle) == 2.0 / 3.0
    assert rl_stats.gap_closed(oracle, expert, oracle) == 1.0
    assert rl_stats.gap_closed(expert, expert, oracle) == 0.0
    # worse than the expert: negative; better than the oracle: above 1
    assert rl_stats.gap_closed([[7.0] * 4], expert, oracle) == -1.0
    assert rl_stats.gap_closed([[0.25] * 4], expert, oracle) == 1.25
    # the interval's statistic is the same formula (three runs of cost 2.5: 1.5 / 3)
    point, low, high = rl_stats.gap_closed_interval(np.full((3, 4), 2.5), expert, oracle,
                                                    reps=200)
    assert point == low == high == 0.5


# -- the friction preset's range ------------------------------------------------------------


CORNER = "Complementarity/TwoLinkCorner-v0"


def _uniform(low: float, high: float, seed: int, size: int) -> list[float]:
    """What a range (low, high) draws from the env's generator for ``seed``: numpy's
    ``uniform`` is ``low + (high - low) * u`` with u = ``random()``, bit for bit; μ is the
    first draw of a friction-only preset (env.reset seeds ``np.random.default_rng``)."""
    u = np.random.default_rng(seed).random(size)
    return [low + (high - low) * float(x) for x in u]


def test_the_friction_preset_draws_each_walls_mu_in_zero_to_one_half():
    """The preset's range is [0, 0.5] (docs/friction.md, envs/config.py): for each seed,
    the two walls' μ are 0 + 0.5 u exactly, u the generator's first two doubles."""
    preset = MISMATCH_PRESETS["friction"]
    assert preset.mu == 0.25 and preset.mu_range == (0.0, 0.5)
    env = gym.make(CORNER, mismatch="friction", randomize=True)
    for seed in (0, 1, 7):
        mu = env.reset(seed=seed)[1]["params"]["mu"]
        assert list(mu) == _uniform(0.0, 0.5, seed, 2), seed
    env.close()


def test_a_friction_range_with_a_nonzero_low_end_is_drawn_from_both_ends():
    """mu_range = (0.125, 0.375): μ = 0.125 + 0.25 u (a draw that ignored the low end, or
    the preset's 0.5, gives other numbers)."""
    env = gym.make(CORNER, mismatch=MismatchConfig(mu=0.2, mu_range=(0.125, 0.375)),
                   randomize=True)
    for seed in (0, 3):
        mu = env.reset(seed=seed)[1]["params"]["mu"]
        expected = _uniform(0.125, 0.375, seed, 2)
        assert list(mu) == expected, seed
        assert all(0.125 <= x <= 0.375 for x in mu)
        assert not math.isclose(mu[0], mu[1])
    env.close()
