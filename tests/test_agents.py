"""Residual agents: train.py end to end, checkpoints (round trip, resume, refusal of corrupt
or incompatible ones), the residual initialisation (exactly the expert), clear errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import gymnasium as gym

from agents import checkpoint as ck
from agents.config import TrainConfig, TrainConfigError
from agents.training import build_model, make_training_env, train

ROOT = Path(__file__).resolve().parent.parent
FLOOR = "Complementarity/TwoLinkFloor-v0"
SMALL = {"ppo": (("n_steps", 32), ("batch_size", 32), ("n_epochs", 2)),
         "sac": (("learning_starts", 64), ("batch_size", 32)),
         "td3": (("learning_starts", 64), ("batch_size", 32))}


def _cfg(tmp_path, algo="ppo", **kw):
    base = dict(algo=algo, timesteps=128, n_envs=2, out_dir=str(tmp_path), progress_bar=False,
                checkpoint_every=64, hyperparams=SMALL[algo])
    base.update(kw)
    return TrainConfig(**base)


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_train_py_smoke(tmp_path, algo):
    hp = [f"{k}={v}" for k, v in SMALL[algo]]
    cmd = [sys.executable, str(ROOT / "train.py"), "--algo", algo, "--timesteps", "200",
           "--n-envs", "2", "--out", str(tmp_path), "--checkpoint-every", "100",
           "--no-progress-bar", "--mismatch", "payload", "--randomize",
           "--hyperparams", *hp]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    run = tmp_path / f"TwoLinkFloor-{algo}-residual-payload-rand-s0"
    assert "files in" in out.stdout
    final = run / "checkpoints" / "final"
    assert (final / "model.zip").exists() and (final / "meta.json").exists()
    assert (final / "vecnormalize.pkl").exists()
    assert (run / "logs" / "progress.csv").exists()
    assert any((run / "logs").glob("events.out.tfevents*"))  # TensorBoard
    meta = json.loads((final / "meta.json").read_text())
    assert meta["num_timesteps"] >= 200 and meta["config"]["algo"] == algo
    assert meta["git_revision"] and meta["package_version"]


def test_fresh_residual_policy_is_exactly_the_expert(tmp_path):
    for algo in ("ppo", "sac", "td3"):
        cfg = _cfg(tmp_path, algo)
        env = make_training_env(cfg)
        model = build_model(cfg, env)
        obs = env.reset()
        for _ in range(5):
            action, _ = model.predict(obs, deterministic=True)
            assert np.all(action == 0.0), (algo, action)
            obs, *_ = env.step(action)
        env.close()
    # an episode under the fresh policy equals the expert's, bitwise
    cfg = _cfg(tmp_path, "sac", normalize_obs=False)
    model = build_model(cfg, make_training_env(cfg))
    a = gym.make(FLOOR, **cfg.env_options())
    b = gym.make(FLOOR, **dict(cfg.env_options(), mode="expert"))
    oa, _ = a.reset(seed=4)
    ob, _ = b.reset(seed=4)
    for _ in range(300):
        act, _ = model.predict(oa, deterministic=True)
        oa, ra, *_ = a.step(act)
        ob, rb, *_ = b.step(act)
        assert np.array_equal(oa, ob) and ra == rb


def test_checkpoint_round_trip_gives_identical_actions(tmp_path):
    cfg = _cfg(tmp_path, "ppo")
    train(cfg, quiet=True)
    run = tmp_path / cfg.run_name
    env = make_training_env(cfg)
    model, meta = ck.load(run / "checkpoints" / "final", env, cfg)
    model2, _ = ck.load(run / "checkpoints" / "final", make_training_env(cfg), cfg)
    obs = np.random.default_rng(0).normal(size=(16, env.observation_space.shape[0]))
    a1, _ = model.predict(obs.astype(np.float32), deterministic=True)
    a2, _ = model2.predict(obs.astype(np.float32), deterministic=True)
    assert np.array_equal(a1, a2) and meta["num_timesteps"] >= 128
    from agents.evaluate import AgentPolicy

    pol = AgentPolicy(run)
    assert pol(obs[0].astype(np.float32)).shape == (2,)


def test_resume_continues_the_step_counter(tmp_path):
    cfg = _cfg(tmp_path, "ppo", timesteps=128)
    train(cfg, quiet=True)
    more = _cfg(tmp_path, "ppo", timesteps=256)
    with pytest.raises(TrainConfigError, match="--resume"):
        train(more, quiet=True)  # never overwrites a run
    summary = train(more, resume=True, quiet=True)
    assert summary["num_timesteps"] >= 256
    meta = ck.verify(tmp_path / cfg.run_name / "checkpoints" / "final")
    assert meta["num_timesteps"] == summary["num_timesteps"]
    progress = (tmp_path / cfg.run_name / "logs" / "progress.csv").read_text().splitlines()
    steps = [float(r.split(",")[_col(progress[0], "time/total_timesteps")])
             for r in progress[1:]]
    assert steps == sorted(steps) and steps[-1] >= 256


def test_validation_keeps_the_best_policy_and_it_replays_its_score(tmp_path):
    from agents.evaluate import AgentPolicy, run_episode

    from agents.training import VALIDATION_HEADER

    from agents.training import validation_task_cost

    for metric in ("return", "task", "task_oracle"):
        cfg = _cfg(tmp_path, "ppo", timesteps=192, validation_seeds=(500,),
                   validate_every=64, env_kwargs=(("cycles", 1),), validation_metric=metric,
                   run_name=f"v-{metric}")
        summary = train(cfg, quiet=True)
        run = tmp_path / cfg.run_name
        rows = (run / "validation.csv").read_text().splitlines()
        assert rows[0] == VALIDATION_HEADER
        cols = rows[0].split(",")
        table = [dict(zip(cols, map(float, r.split(",")))) for r in rows[1:]]
        steps = [int(r["step"]) for r in table]
        assert steps[0] == 0 and steps == sorted(steps)
        assert steps[-1] == summary["num_timesteps"] and len(steps) >= 3
        # before the first update the residual is exactly zero: the expert's own episode
        expert = run_episode(FLOOR, dict(cfg.env_options(), mode="expert"), 500, None)
        assert table[0]["mean_return"] == expert["return"]
        assert table[0]["mean_task_cost"] == expert["task_cost"]
        for r in table:  # the score is the chosen metric
            assert r["score"] == (r["mean_return"] if metric == "return"
                                  else -r["mean_task_cost"])
        best = max(table, key=lambda r: (r["score"], -r["step"]))
        assert summary["selected_checkpoint"] == ck.BEST
        assert summary["selected_step"] == best["step"]
        assert summary["selected_validation_score"] == best["score"]
        # latest.json still names the newest checkpoint (a resume continues from it) ...
        assert ck.latest(run).name == "final" and ck.selected(run).name == ck.BEST
        # ... and the selected policy, loaded as a user would, replays its validation
        pol = AgentPolicy(run)
        assert pol.meta["num_timesteps"] == best["step"]
        ep = run_episode(FLOOR, pol.env_kwargs(), 500, pol)
        oracle = None
        if metric == "task_oracle":  # the oracle's reference, stored with its spec
            stored = json.loads((run / "validation_oracle.json").read_text())
            want = run_episode(FLOOR, dict(cfg.env_options(), mode="expert", oracle=True),
                               500, None)["rms_tracking_error"]
            assert stored["rms"] == {"500": want} and stored["spec"]["seeds"] == [500]
            oracle = want
        else:
            assert not (run / "validation_oracle.json").exists()
        assert (ep["return"], validation_task_cost(ep, oracle)) == (
            best["mean_return"], best["mean_task_cost"])
    with pytest.raises(TrainConfigError, match="validation_seeds"):
        _cfg(tmp_path, "ppo", validation_seeds=(-1,))
    with pytest.raises(TrainConfigError, match="validation_metric"):
        _cfg(tmp_path, "ppo", validation_metric="reward")


def test_validation_task_cost_applies_the_campaigns_tracking_rule():
    """``task_oracle`` judges a validation episode as the campaign judges a held-out one
    (:func:`agents.evaluate.judge_against_oracle`): above 1.5x the oracle's RMS it fails."""
    from agents.training import validation_task_cost
    from controllers.task import FAILED_TASK_COST, TaskTolerances

    k = TaskTolerances().tracking_multiple
    ep = {"failure": None, "complete": True, "rms_tracking_error": 0.02, "task_cost": 21.5}
    assert validation_task_cost(ep) == 21.5
    assert validation_task_cost(ep, 0.02 / k * 1.001) == 21.5  # just within the multiple
    assert validation_task_cost(ep, 0.02 / k * 0.999) == FAILED_TASK_COST
    assert validation_task_cost(dict(ep, complete=False)) == FAILED_TASK_COST
    assert validation_task_cost(dict(ep, failure="transition_timeout"), 1.0) == \
        FAILED_TASK_COST


def test_validation_oracle_is_the_mb08_law_whatever_the_runs_expert(tmp_path):
    from agents.training import validation_oracle_options

    adaptive = _cfg(tmp_path, "ppo", env_kwargs=(("expert", "mb08_adaptive"),
                                                 ("expert_config", {"leakage": 0.1}),
                                                 ("cycles", 1)))
    plain = _cfg(tmp_path, "ppo", env_kwargs=(("cycles", 1),))
    assert validation_oracle_options(adaptive) == validation_oracle_options(plain)
    kw = validation_oracle_options(adaptive)
    assert kw["mode"] == "expert" and kw["oracle"] is True and "expert" not in kw
    assert kw["cycles"] == 1 and kw["observe_integral"] is True  # the run's own options


def test_linear_lr_schedule_decays_to_zero_over_the_run(tmp_path):
    from stable_baselines3 import PPO

    def final_model(cfg):
        train(cfg, quiet=True)
        return PPO.load(tmp_path / cfg.run_name / "checkpoints" / "final" / "model.zip",
                        device="cpu")

    lin = final_model(_cfg(tmp_path, "ppo", timesteps=256, learning_rate=1e-3,
                           lr_schedule="linear", run_name="lin"))
    assert [lin.lr_schedule(p) for p in (1.0, 0.5, 0.0)] == pytest.approx([1e-3, 5e-4, 0.0])
    # the optimiser followed it: the last update ran at the end of the schedule
    assert lin.policy.optimizer.param_groups[0]["lr"] == 0.0
    const = final_model(_cfg(tmp_path, "ppo", timesteps=256, learning_rate=1e-3,
                             run_name="const"))
    assert const.policy.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)
    other = _cfg(tmp_path, "ppo", timesteps=512, learning_rate=1e-3, run_name="lin")
    with pytest.raises(ck.CheckpointError, match="lr_schedule"):
        train(other, resume=True, quiet=True)  # resuming keeps the schedule
    with pytest.raises(TrainConfigError, match="lr_schedule must be one of"):
        _cfg(tmp_path, "ppo", lr_schedule="cosine")


def _col(header: str, name: str) -> int:
    return header.split(",").index(name)


def test_resume_without_checkpoint_and_incompatible_config_are_refused(tmp_path):
    cfg = _cfg(tmp_path, "ppo")
    with pytest.raises(ck.CheckpointError, match="no checkpoint to resume"):
        train(cfg, resume=True, quiet=True)
    train(cfg, quiet=True)
    other = _cfg(tmp_path, "ppo", learning_rate=1e-3, run_name=cfg.run_name)
    with pytest.raises(ck.CheckpointError, match="learning_rate"):
        train(other, resume=True, quiet=True)


def test_corrupt_checkpoint_is_refused_before_unpickling(tmp_path):
    cfg = _cfg(tmp_path, "ppo")
    train(cfg, quiet=True)
    final = tmp_path / cfg.run_name / "checkpoints" / "final"
    data = bytearray((final / "model.zip").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (final / "model.zip").write_bytes(bytes(data))
    with pytest.raises(ck.CheckpointError, match="checksum"):
        ck.verify(final)
    meta = json.loads((final / "meta.json").read_text())
    meta["package_version"] = "0.0.0-other"
    (final / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ck.CheckpointError, match="checksum|written by"):
        ck.verify(final)
    (final / "meta.json").write_text("{not json")
    with pytest.raises(ck.CheckpointError, match="corrupt"):
        ck.verify(final)


@pytest.mark.parametrize("argv, match", [
    (["--algo", "ppx"], "Did you mean 'ppo'"),
    (["--env", "TwoLinkFlor"], "Did you mean 'TwoLinkFloor'"),
    (["--mismatch", "paylod"], "Did you mean 'payload'"),
    (["--mode", "residul"], "Did you mean 'residual'"),
    (["--randomize"], "give --mismatch too"),
])
def test_cli_errors_name_the_closest_choice(argv, match, capsys):
    from agents.training import main

    assert main(argv + ["--timesteps", "10"]) == 2
    err = capsys.readouterr().err
    assert match in err and "Traceback" not in err


def test_help_has_one_line_per_option():
    out = subprocess.run([sys.executable, str(ROOT / "train.py"), "--help"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0
    for opt in ("--env", "--env-kwargs", "--algo", "--mode", "--mismatch", "--timesteps",
                "--seed", "--n-envs", "--out", "--resume", "--max-minutes"):
        assert opt in out.stdout


def test_rl_zoo3_hyperparameter_file(tmp_path):
    pytest.importorskip("rl_zoo3")
    conf = ROOT / "agents" / "hyperparams" / "sac.yml"
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--gym-packages", "envs", "--env", FLOOR,
           "--algo", "sac", "-conf", str(conf), "-n", "300", "-f", str(tmp_path),
           "--eval-freq", "-1", "--seed", "0"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    assert list(tmp_path.rglob("*.zip"))
