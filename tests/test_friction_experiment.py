"""experiments.friction: the per-μ study of the friction-blind expert (issue 17)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from experiments import friction as F

FLOOR = "Complementarity/TwoLinkFloor-v0"


def test_episode_at_mu_zero_is_the_frictionless_expert():
    import gymnasium as gym

    import envs  # noqa: F401

    ep = F.friction_episode(FLOOR, 0.0, 1000)
    env = gym.make(FLOOR, mode="expert")
    env.reset(seed=1000)
    total, done = 0.0, False
    while not done:
        *_, term, trunc, info = env.step(np.zeros(2, np.float32))
        total += info["int_V"]
        done = term or trunc
    assert ep["v_cost"] == total
    assert ep["mean_tangential_force_N"] == 0.0 and ep["slip_fraction"] == 0.0
    assert not ep["failed"] and ep["steps"] == 2000
    hot = F.friction_episode(FLOOR, 0.3, 1000)
    assert hot["v_cost"] > 10 * ep["v_cost"]
    assert hot["rms_error_wall_mm"] > ep["rms_error_wall_mm"]
    assert hot["slip_fraction"] > 0.5


def test_summary_quartiles_and_markdown_rows():
    eps = [{"env_id": FLOOR, "policy": "expert", "mu": mu, "seed": s, "failed": s == 2,
            **{k: float(s) + mu for k in F.METRICS}}
           for mu in (0.0, 0.5) for s in range(5)]
    table = F.summary(eps)
    row = table[FLOOR]["expert"]["0.50"]
    assert row["episodes"] == 5 and row["failures"] == 1
    assert row["v_cost"] == {"q25": 1.5, "median": 2.5, "q75": 3.5}
    md = F.markdown(table, {"command": "x", "episodes": 10, "seeds": [0]})
    assert md.count("| 0.00 |") == 1 and "| 0.50 | 2.5 |" in md


def test_policies_of_reads_friction_evaluations_and_refuses_others(tmp_path):
    run = tmp_path / "runs" / "x"
    run.mkdir(parents=True)
    good = tmp_path / "good.json"
    good.write_text(json.dumps({"meta": {"env": FLOOR, "env_kwargs": {
        "mismatch": "friction", "randomize": True}, "constant_residual_action": [0.1, -0.2],
        "residual_run": str(run)}}))
    assert F.policies_of([good]) == {FLOOR: {"constant_residual": (0.1, -0.2),
                                             "residual": str(run)}}
    gone = tmp_path / "gone.json"
    gone.write_text(json.dumps({"meta": {"env": FLOOR, "env_kwargs": {
        "mismatch": "friction"}, "residual_run": str(tmp_path / "nowhere")}}))
    with pytest.raises(ValueError, match="neither there nor in"):
        F.policies_of([gone])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"meta": {"env": FLOOR, "env_kwargs": {"mismatch": "payload"}}}))
    with pytest.raises(ValueError, match="not an agents.evaluate result under"):
        F.policies_of([bad])
    with pytest.raises(ValueError, match="policy must be one of"):
        F.friction_episode(FLOOR, 0.1, 0, "oracle")


def test_committed_friction_results_recompute_from_their_episodes():
    """results/friction-mu.json: its summary and Markdown follow from its episodes."""
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent / "results"
    data = json.loads((root / "friction-mu.json").read_text())
    episodes = data["episodes"]
    assert {e["env_id"] for e in episodes} == set(F.IDS)
    assert all(np.isfinite(e["v_cost"]) for e in episodes)
    table = F.summary(episodes)
    assert table == data["summary"]
    md = (root / "friction-mu.md").read_text()
    assert md == F.markdown(table, data["meta"])


def test_impulse_work_replay_is_the_env_episode_and_dissipates():
    """The replay on sim.Simulator is bitwise the closed loop at every step and ends in the
    env's final state; the expert's frictional contacts only dissipate (W < 0), and more
    of it with friction."""
    hot = F.impulse_work_episode(FLOOR, 0.5, 1000, cycles=1)
    cold = F.impulse_work_episode(FLOOR, 0.0, 1000, cycles=1)
    for ep in (hot, cold):
        assert ep["replay_bitwise"] and ep["env_bitwise"]
        assert ep["steps"] == 100_000 and ep["impulse_steps"] > 10_000
        assert ep["impact_steps"] > 0
        assert ep["energy_creating_steps"] == 0 and ep["work_created_J"] == 0.0
    assert hot["work_dissipated_J"] > 10 * cold["work_dissipated_J"]


def test_committed_impulse_work_results_recompute_from_their_episodes():
    """results/friction-impulse-work.json: every episode bitwise, its Markdown from it."""
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent / "results"
    data = json.loads((root / "friction-impulse-work.json").read_text())
    episodes = data["episodes"]
    assert {e["env_id"] for e in episodes} == set(F.IDS)
    assert data["meta"]["bitwise"] == len(episodes) == data["meta"]["episodes"]
    assert all(e["replay_bitwise"] and e["env_bitwise"] for e in episodes)
    md = (root / "friction-impulse-work.md").read_text()
    assert md == F.impulse_work_markdown(episodes, data["meta"])
