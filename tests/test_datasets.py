"""Minari datasets (agents/datasets.py): a tiny dataset is recorded with Minari's own
DataCollector, loaded, and its environment recovered."""

from __future__ import annotations

import numpy as np
import pytest

from agents import datasets


def test_names_follow_minari_namespaces():
    env_id = datasets.env_id_of("TwoLinkFloor")
    assert env_id == "Complementarity/TwoLinkFloor-v0"
    assert datasets.dataset_name(env_id, "expert") == "complementarity/TwoLinkFloor/expert-v0"
    assert (datasets.dataset_name(env_id, "noisy_expert", "payload")
            == "complementarity/TwoLinkFloor/noisy_expert-payload-v0")


def test_unknown_names_are_refused_with_the_closest():
    with pytest.raises(datasets.DatasetError, match="Did you mean 'TwoLinkCorner'"):
        datasets.env_id_of("TwoLinkCorne")
    with pytest.raises(datasets.DatasetError, match="Did you mean 'noisy_expert'"):
        datasets.policy_and_options("Complementarity/TwoLinkFloor-v0", "noisy_exper", "none")
    with pytest.raises(datasets.DatasetError, match="mismatch preset 'paylod'"):
        datasets.policy_and_options("Complementarity/TwoLinkFloor-v0", "expert", "paylod")


def test_the_cli_parses_the_documented_commands():
    ap = datasets.build_parser()
    args = ap.parse_args(["record", "--ids", "TwoLinkFloor", "--presets", "none", "payload"])
    assert args.policies == list(datasets.POLICIES) and args.episodes == 20
    args = ap.parse_args(["bc", "--dataset", "complementarity/TwoLinkFloor/expert-payload-v0"])
    assert args.seeds == [1000, 1001, 1002, 1003, 1004]


def test_a_tiny_dataset_records_loads_and_recovers_its_env(tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    pytest.importorskip("jax", reason="Minari's DataCollector needs jax (the datasets extra)")
    pytest.importorskip("h5py", reason="Minari's default format needs h5py")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    name = "complementarity/TwoLinkFloor/noisy_expert-v0"
    ds = datasets.record("TwoLinkFloor", "noisy_expert", episodes=2, cycles=1, seed=5,
                         command="pytest")
    assert ds.spec.dataset_id == name
    assert name in minari.list_local_datasets()
    loaded = minari.load_dataset(name)
    assert loaded.total_episodes == 2 and loaded.total_steps == 2 * 1000
    meta = loaded.storage.metadata
    assert meta["policy"] == "noisy_expert" and meta["command"] == "pytest"
    assert meta["episode_seeds"] == [5, 6] and meta["git_revision"]
    eps = list(loaded.iterate_episodes())
    assert [int(ep.id) for ep in eps] == [0, 1]
    obs, act = eps[0].observations, eps[0].actions
    assert obs.shape == (1001, 24) and act.shape == (1000, 2)
    assert np.all(np.abs(act) <= 1.0) and np.any(act != 0.0)
    # the env that made the data, and the one in which a learnt policy acts
    env = loaded.recover_environment()
    assert env.spec.kwargs["mode"] == "residual" and env.spec.kwargs["cycles"] == 1
    o, _ = env.reset(seed=5)
    np.testing.assert_array_equal(o, obs[0])  # same seed, same first observation
    env.close()
    ev = loaded.recover_environment(eval_env=True)
    assert ev.spec.kwargs["mode"] == "torque"
    ev.close()
    with pytest.raises(datasets.DatasetError, match="--overwrite"):
        datasets.record("TwoLinkFloor", "noisy_expert", episodes=1, cycles=1)
    # the behaviour-cloning check runs end to end (one pass: its figure is not judged here)
    pytest.importorskip("torch")
    out = datasets.bc_check(name, [7], epochs=1)
    assert out["samples"] == 2000 and [r["seed"] for r in out["episodes"]] == [7]
    assert out["expert_mean_task_cost"] > 0 and np.isfinite(out["factor"])
