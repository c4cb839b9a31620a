"""The committed benchmark results: shaped as documented, and their agents' checkpoints
intact (verified without unpickling anything)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# campaign reports (results/campaign-*.json) have their own checks (tests/test_campaign.py),
# and so has the per-mu friction study (tests/test_friction_experiment.py)
RESULTS = sorted(p for p in (ROOT / "results").glob("*.json")
                 if not p.name.startswith("campaign-") and p.name != "friction-mu.json")


@pytest.mark.parametrize("path", RESULTS, ids=[p.stem for p in RESULTS])
def test_result_files_are_shaped_as_documented(path):
    data = json.loads(path.read_text())
    policies = ["expert", "oracle", "constant_residual", "residual"]
    if "torque_run" in data["meta"] or "-friction" not in path.stem:
        policies.append("torque")        # the friction results have no pure-RL agent
    for policy in policies:
        assert policy in data, policy
        row = data[policy]
        assert row["v_cost"] >= 0 and row["v_cost_std"] >= 0
        assert 0.0 <= row["failure_rate"] <= 1.0 and row["episodes"] >= 5
    meta = data["meta"]
    assert meta["command"].startswith("python -m agents.evaluate")
    assert set(meta["seeds"]).isdisjoint(meta["fit_seeds"])  # held-out seeds


def test_committed_agents_verify():
    pytest.importorskip("stable_baselines3")
    from agents import checkpoint as ck

    runs = sorted((ROOT / "results" / "agents").iterdir())
    assert runs
    for run in runs:
        meta = ck.verify(ck.latest(run))
        assert meta["num_timesteps"] > 1_000_000
