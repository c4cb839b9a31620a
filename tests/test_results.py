"""The committed benchmark results: shaped as documented, and their agents' checkpoints
intact (verified without unpickling anything)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# campaign reports (results/campaign-*.json) have their own checks (tests/test_campaign.py),
# and so have the per-mu friction study and the impulse work (tests/test_friction_experiment.py)
# and the re-evaluation under the task metrics (results/yardstick-*, tests/test_yardstick.py)
# and the geometry headroom (results/geometry-*, tests/test_geometry.py)
RESULTS = sorted(p for p in (ROOT / "results").glob("*.json")
                 if not p.name.startswith(("campaign-", "baselines-", "yardstick-",
                                           "geometry-"))
                 and p.name not in ("friction-mu.json", "friction-impulse-work.json"))
#: The controller baselines' tables (experiments/baselines.py) and gain searches.
BASELINE_TABLES = sorted(p for p in (ROOT / "results").glob("baselines-*.json")
                         if not p.stem.endswith("-tune"))
BASELINE_TUNES = sorted((ROOT / "results").glob("baselines-*-tune.json"))


@pytest.mark.parametrize("path", RESULTS, ids=[p.stem for p in RESULTS])
def test_result_files_are_shaped_as_documented(path):
    data = json.loads(path.read_text())
    policies = ["expert", "oracle", "residual"]
    if "-adaptive-residual" in path.stem:
        # a residual agent on the adaptive expert (issue 15): compared with that expert
        # alone, no constant residual and no pure-RL agent
        policies.append("mb08_adaptive")
        env_kwargs = [tuple(kv) for kv in data["meta"]["residual_config"]["env_kwargs"]]
        assert ("expert", "mb08_adaptive") in env_kwargs
    else:
        policies.append("constant_residual")
        if "torque_run" in data["meta"] or "-friction" not in path.stem:
            policies.append("torque")    # the friction results have no pure-RL agent
    for policy in policies:
        assert policy in data, policy
        row = data[policy]
        assert row["v_cost"] >= 0 and row["v_cost_std"] >= 0
        assert 0.0 <= row["failure_rate"] <= 1.0 and row["episodes"] >= 5
    meta = data["meta"]
    assert meta["command"].startswith("python -m agents.evaluate")
    assert set(meta["seeds"]).isdisjoint(meta["fit_seeds"])  # held-out seeds


@pytest.mark.parametrize("path", BASELINE_TABLES, ids=[p.stem for p in BASELINE_TABLES])
def test_baseline_tables_are_shaped_as_documented(path):
    from experiments.baselines import CONDITIONS, CONTROLLERS, KEYS, TRAIN_SEEDS

    data = json.loads(path.read_text())
    meta = data["meta"]
    assert meta["command"].startswith("python -m experiments.baselines")
    assert len(meta["seeds"]) == 20 and set(meta["seeds"]).isdisjoint(TRAIN_SEEDS)
    assert path.with_suffix(".md").exists()
    for cond, _ in CONDITIONS:
        for name, _, _ in CONTROLLERS:
            row = data[cond][name]
            assert row["episodes"] == 20 and 0 <= row["failures"] <= 20
            assert row["v_cost"] >= 0 and row["v_cost_std"] >= 0
            assert set(KEYS) <= set(row)
            assert [e["seed"] for e in row["per_seed"]] == meta["seeds"]


@pytest.mark.parametrize("path", BASELINE_TUNES, ids=[p.stem for p in BASELINE_TUNES])
def test_baseline_gain_searches_chose_the_shipped_defaults(path):
    """The defaults of the impedance and hybrid configs are the best admissible points of
    the committed search (run on training seeds only)."""
    from dataclasses import asdict

    from controllers.baselines import default_config

    data = json.loads(path.read_text())
    assert data["meta"]["train_seeds"] == [0, 1, 2, 3]
    for expert in ("impedance", "hybrid"):
        points = data[expert]["points"]
        best = min((p for p in points if p["admissible"]), key=lambda p: p["geomean_v_cost"])
        assert best["config"] == data[expert]["best"]
        assert asdict(default_config(expert)) == pytest.approx(best["config"])
        assert len(points) == len(data["impedance"]["points"])  # the same budget


def test_committed_agents_verify():
    pytest.importorskip("stable_baselines3")
    from agents import checkpoint as ck

    runs = sorted((ROOT / "results" / "agents").iterdir())
    assert runs
    for run in runs:
        meta = ck.verify(ck.latest(run))
        assert meta["num_timesteps"] > 1_000_000
