"""The training campaign (``python -m agents.campaign``): its statistics on synthetic data
with known answers, its configuration errors, its resume decisions, and the shape of the
committed campaign reports, whose statistics must recompute from their per-episode numbers
to the printed digits."""

from __future__ import annotations

import copy
from dataclasses import replace
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rliable")
pytest.importorskip("yaml")

from agents.campaign import CampaignError, campaign_from_dict, load_campaign
from experiments import campaign_report as cr
from experiments import rl_stats

ROOT = Path(__file__).resolve().parent.parent
#: the final campaign (payload.yml) and the one it replaces id by id (payload-constant-lr.yml),
#: each with its agents in campaign-agents/ beside the reports
COMMITTED = sorted((ROOT / "results").glob("campaign-*.json")) + \
    sorted((ROOT / "results" / "payload-r2").glob("campaign-*.json")) + \
    sorted((ROOT / "results" / "payload-r3").glob("campaign-*.json")) + \
    sorted((ROOT / "results" / "geometry").glob("campaign-*.json")) + \
    sorted((ROOT / "results" / "geometry-r2").glob("campaign-*.json")) + \
    sorted((ROOT / "results" / "floor-elbow").glob("campaign-*.json")) + \
    sorted((ROOT / "results" / "superseded-issue29").glob("campaign-*.json")) + \
    sorted((ROOT / "results" / "constant-lr").glob("campaign-*.json"))
#: campaigns that ran some of their file's groups on purpose: geometry-r2.yml runs
#: residual_adaptive only (``--groups residual_adaptive``), its other groups are
#: geometry.yml's (results/geometry)
PARTIAL = {"geometry-r2"}
#: attempts (payload-attempts.yml): reports only, their agents are not committed
ATTEMPTS = sorted((ROOT / "results" / "attempts").glob("campaign-*.json")) + \
    sorted((ROOT / "results" / "attempts" / "payload-r2").glob("campaign-*.json")) + \
    sorted((ROOT / "results" / "attempts" / "payload-r3").glob("campaign-*.json")) + \
    sorted((ROOT / "results" / "attempts" / "payload-r4").glob("campaign-*.json")) + \
    sorted((ROOT / "results" / "attempts" / "payload-r4-long").glob("campaign-*.json")) + \
    sorted((ROOT / "results" / "attempts" / "geometry-r3-probe").glob("campaign-*.json"))
EPISODE_FIELDS = ("seed", "payload", "v_cost", "return", "impacts_per_cycle", "failed",
                  "failure")


# -- statistics: known answers ---------------------------------------------------------------
def test_iqm_is_the_mean_of_the_middle_half_over_runs_and_episodes():
    assert rl_stats.iqm([[1, 2, 3, 4], [5, 6, 7, 100]]) == pytest.approx(4.5)
    assert rl_stats.iqm(np.arange(1.0, 9.0)) == pytest.approx(4.5)


def test_one_run_has_no_interval_and_identical_runs_a_zero_width_one():
    assert rl_stats.iqm_interval([[1.0, 2.0, 3.0, 4.0]]) == (2.5, 2.5, 2.5)
    v, lo, hi = rl_stats.iqm_interval(np.tile([1.0, 2.0, 3.0, 4.0], (5, 1)), reps=200)
    assert v == pytest.approx(2.5) and lo == pytest.approx(2.5) and hi == pytest.approx(2.5)


def test_bootstrap_interval_brackets_the_point_and_spans_the_run_spread():
    x = np.vstack([np.zeros(10), np.ones(10), 2 * np.ones(10), 3 * np.ones(10)])
    v, lo, hi = rl_stats.iqm_interval(x, reps=500, seed=1)
    assert v == pytest.approx(1.5)
    assert 0.0 <= lo < 1.5 < hi <= 3.0
    # reproducible with the seed, and another seed gives another (close) interval
    assert rl_stats.iqm_interval(x, reps=500, seed=1) == (v, lo, hi)


def test_probability_of_improvement_known_answers():
    better = np.array([[1.0, 1.0], [2.0, 2.0]])
    worse = np.array([[3.0, 3.0]])
    assert rl_stats.probability_of_improvement(better, worse, reps=200) == (1.0, 1.0, 1.0)
    assert rl_stats.probability_of_improvement(worse, better, reps=200)[0] == 0.0
    assert rl_stats.probability_of_improvement(worse, worse)[0] == 0.5
    # per episode: x wins on the first, loses on the second -> 1/2; a tie counts 1/2
    assert rl_stats.probability_of_improvement([[1.0, 5.0]], [[2.0, 4.0]])[0] == 0.5
    assert rl_stats.probability_of_improvement([[1.0], [3.0]], [[2.0]])[0] == 0.5
    assert rl_stats.probability_of_improvement([[1.0], [2.0]], [[2.0]])[0] == 0.75


def test_gap_closed_is_zero_at_the_expert_and_one_at_the_oracle():
    expert, oracle = [[10.0, 10.0, 10.0, 10.0]], [[0.0, 0.0, 0.0, 0.0]]
    assert rl_stats.gap_closed(expert, expert, oracle) == 0.0
    assert rl_stats.gap_closed(oracle, expert, oracle) == 1.0
    assert rl_stats.gap_closed_interval(np.ones((3, 4)), expert, oracle, reps=200) == \
        pytest.approx((0.9, 0.9, 0.9))
    with pytest.raises(rl_stats.StatsError, match="no gap to close"):
        rl_stats.gap_closed(expert, oracle, expert)


def test_geometric_mean_ratio_and_ratio_of_iqms():
    assert rl_stats.geometric_mean_ratio([[2.0, 8.0]], [[1.0, 2.0]]) == pytest.approx(8 ** 0.5)
    assert rl_stats.geometric_mean_ratio([[2.0, 2.0], [8.0, 8.0]], [[1.0, 2.0]]) == \
        pytest.approx((2 * 1 * 8 * 4) ** 0.25)
    assert rl_stats.ratio_of_iqms_interval([[3.0, 3.0]], [[1.5, 1.5]])[0] == 2.0
    with pytest.raises(rl_stats.StatsError, match="one row"):
        rl_stats.geometric_mean_ratio([[1.0, 1.0]], [[1.0, 1.0], [1.0, 1.0]])


def test_performance_profile_counts_the_costs_below_tau():
    prof = rl_stats.performance_profile({"a": [[1.0, 2.0], [3.0, 4.0]]}, [0.5, 2.0, 10.0])
    np.testing.assert_array_equal(prof["a"], [0.0, 0.5, 1.0])


def test_bad_scores_are_refused_with_a_clear_message():
    with pytest.raises(rl_stats.StatsError, match="non-finite"):
        rl_stats.iqm([[1.0, np.nan]])
    with pytest.raises(rl_stats.StatsError, match=r"\(runs, episodes\) matrix"):
        rl_stats.iqm(np.zeros((2, 2, 2)))
    with pytest.raises(rl_stats.StatsError, match="same episodes"):
        rl_stats.probability_of_improvement([[1.0, 2.0]], [[1.0]])


# -- configuration ----------------------------------------------------------------------------
def _minimal(**over):
    d = {"name": "t", "ids": ["TwoLinkFloor"], "env": {"mismatch": "payload", "randomize": True},
         "train": {"timesteps": 1000},
         "groups": {"residual": {"mode": "residual", "seeds": [0, 1]}},
         "eval": {"seeds": {"start": 1000, "count": 4}, "payload_zero_seeds": [2000]}}
    d.update(over)
    return d


def test_the_shipped_campaign_is_the_one_of_issue_14():
    c = load_campaign(ROOT / "agents" / "campaigns" / "payload.yml")
    assert len(c.ids) == 3
    assert c.group("residual").mode == "residual" and len(c.group("residual").seeds) == 5
    assert c.group("torque").mode == "torque" and len(c.group("torque").seeds) == 3
    ada = c.group("residual_adaptive")
    assert ada.mode == "residual" and len(ada.seeds) == 5
    assert dict(c.run_config(c.ids[0], ada, 0).env_kwargs)["expert"] == "mb08_adaptive"
    assert len(c.runs()) == 3 * (5 + 3 + 5)
    assert len(c.evaluation.seeds) == 20
    cfg = c.runs()[0][2]
    assert cfg.mismatch == "payload" and cfg.randomize and cfg.torch_threads == 1
    # the issue's budget: at most 10 min per run; the learning rate decays to 0
    assert all(r[2].max_minutes <= 10 and r[2].lr_schedule == "linear" for r in c.runs())
    for other in ("smoke.yml", "payload-constant-lr.yml", "payload-attempts.yml",
                  "payload-r2.yml", "geometry.yml", "geometry-r2.yml"):
        load_campaign(ROOT / "agents" / "campaigns" / other)
    # the second geometry run differs from the first only in its adaptive law
    g1 = load_campaign(ROOT / "agents" / "campaigns" / "geometry.yml")
    g2 = load_campaign(ROOT / "agents" / "campaigns" / "geometry-r2.yml")
    assert dict(g2.adaptive) == {"zero_held_normals": True, "leakage": 0.1}
    for (_, g, a), (_, _, b) in zip(g1.runs(), g2.runs(), strict=True):
        ea, eb = dict(a.env_kwargs), dict(b.env_kwargs)
        if g.name == "residual_adaptive":
            assert eb.pop("expert_config") == dict(g2.adaptive)
        assert ea == eb and a.timesteps == b.timesteps and a.seed == b.seed


def test_the_multipoint_id_has_the_payload_campaign_protocol():
    """floor-elbow.yml (issue 32) runs payload.yml's groups, seeds, budget and evaluation
    on ThreeLinkFloorElbow, so the task metrics apply to it as to the other ids."""
    c = load_campaign(ROOT / "agents" / "campaigns" / "floor-elbow.yml")
    ref = load_campaign(ROOT / "agents" / "campaigns" / "payload.yml")
    assert c.ids == ("Complementarity/ThreeLinkFloorElbow-v0",)
    assert len(c.runs()) == 5 + 3 + 5
    for (_, _, cfg), (_, _, cfg_ref) in zip(c.runs(), ref.runs()[:13], strict=True):
        for key in ("mode", "algo", "timesteps", "max_minutes", "lr_schedule", "n_envs",
                    "validation_metric", "normalize_reward", "mismatch", "randomize"):
            assert getattr(cfg, key) == getattr(cfg_ref, key), key
    assert c.evaluation.seeds == ref.evaluation.seeds


@pytest.mark.parametrize("over, match", [
    ({"grups": {}}, r"unknown key 'grups'.*Did you mean 'groups'"),
    ({"train": {"timestep": 5}}, r"unknown key 'timestep'.*Did you mean 'timesteps'"),
    ({"groups": {"r": {"mode": "residal", "seeds": [0]}}}, r"mode must be one of"),
    ({"groups": {"r": {"mode": "residual", "seeds": [0, 0]}}}, "repeats a seed"),
    ({"groups": {"r": {"mode": "residual", "seeds": "0"}}}, "non-empty list of integers"),
    ({"eval": {"seeds": [3, 1000]}}, r"must be held out, but \[3\]"),
    ({"ids": ["TwoLinkFlor"]}, "Did you mean 'TwoLinkFloor'"),
    ({"env": {"mismatch": "payload", "randomise": True}}, "Did you mean 'randomize'"),
    ({"adaptive": {"leak": 0.1}}, r"unknown key 'leak'.*Did you mean 'leakage'"),
    ({"adaptive": {"leakage": -1.0}}, r"adaptive: AdaptiveConfig.leakage must be a finite"),
])
def test_bad_campaign_files_are_refused_with_a_clear_message(over, match):
    with pytest.raises(CampaignError, match=match):
        campaign_from_dict(_minimal(**over))


def test_the_adaptive_key_configures_every_adaptive_env_of_the_campaign():
    """``adaptive:`` (AdaptiveConfig fields) reaches the groups on mb08_adaptive and the
    adaptive controller's baseline row, and nothing else; without it they keep the
    defaults."""
    groups = {"residual": {"mode": "residual", "seeds": [0]},
              "residual_adaptive": {"mode": "residual", "seeds": [0],
                                    "env": {"expert": "mb08_adaptive"}}}
    ada = {"zero_held_normals": True, "leakage": 0.1}
    c = campaign_from_dict(_minimal(groups=groups, adaptive=ada))
    envs_of = {g.name: dict(cfg.env_kwargs) for _, g, cfg in c.runs()}
    assert envs_of["residual_adaptive"] == {"expert": "mb08_adaptive", "expert_config": ada}
    assert "expert_config" not in envs_of["residual"]
    assert c.adaptive_env() == {"expert": "mb08_adaptive", "expert_config": ada}
    assert c.as_dict()["adaptive"] == ada
    plain = campaign_from_dict(_minimal(groups=groups))
    assert plain.adaptive_env() == {"expert": "mb08_adaptive"}
    assert dict(plain.runs()[1][2].env_kwargs) == {"expert": "mb08_adaptive"}


def test_cli_error_exit_code_and_message(tmp_path):
    bad = tmp_path / "bad.yml"
    bad.write_text("name: x\nids: [TwoLinkFloor]\ngroups: {r: {mode: residual, seeds: [0]}}\n"
                   "evaluation: {}\n")
    proc = subprocess.run([sys.executable, "-m", "agents.campaign", "--config", str(bad)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "unknown key 'evaluation'" in proc.stderr and "Did you mean 'eval'" in proc.stderr


# -- resuming ---------------------------------------------------------------------------------
def test_finished_runs_are_skipped_partial_ones_resumed(tmp_path):
    from agents.training import _train_job, run_dir_of, run_status

    c = campaign_from_dict(_minimal(out=str(tmp_path)))
    (_, _, a), (_, _, b) = c.runs()
    assert run_status(a) == run_status(b) == "new"
    run_dir_of(a).mkdir(parents=True)
    (run_dir_of(a) / "summary.json").write_text(json.dumps({"run": a.run_name,
                                                             "num_timesteps": 7}))
    (run_dir_of(b) / "checkpoints").mkdir(parents=True)
    (run_dir_of(b) / "checkpoints" / "latest.json").write_text('{"checkpoint": "step_1"}')
    assert (run_status(a), run_status(b)) == ("finished", "partial")
    out = _train_job(a.as_dict(), "auto")  # returns the stored summary, trains nothing
    assert out == {"run": a.run_name, "num_timesteps": 7, "skipped": True}


def test_learning_curve_joins_sessions_and_drops_redone_steps(tmp_path):
    from agents.training import learning_curve

    logs = tmp_path / "logs"
    logs.mkdir()
    head = "time/total_timesteps,rollout/ep_rew_mean\n"
    (logs / "progress.0.csv").write_text(head + "100,-5\n200,-4\n300,-3.5\n")
    (logs / "progress.csv").write_text(head + "300,-3\n400,-2\n")  # resumed from step 200
    assert learning_curve(tmp_path) == ([100.0, 200.0, 300.0, 400.0], [-5.0, -4.0, -3.0, -2.0])


# -- reports ----------------------------------------------------------------------------------
def _synthetic_report(seed=0) -> dict:
    rng = np.random.default_rng(seed)
    eval_seeds, zero_seeds = list(range(1000, 1008)), [2000, 2001, 2002]
    payload = rng.uniform(0, 0.6, len(eval_seeds))

    def eps(cost, seeds=eval_seeds, p=payload):
        return [{"seed": s, "payload": float(pp), "v_cost": float(v), "return": -float(v),
                 "impacts_per_cycle": 15.0, "failed": False, "failure": None}
                for s, pp, v in zip(seeds, p, cost)]

    expert = 0.05 + 2 * payload
    oracle = 0.003 + 0 * payload
    runs = []
    for group, mode, seeds, f in (("residual", "residual", [0, 1, 2], 0.05),
                                  ("torque", "torque", [0, 1], 3.0)):
        for s in seeds:
            cost = oracle + f * expert * rng.uniform(0.5, 1.5, len(eval_seeds))
            runs.append({"run": f"X-{group}-s{s}", "group": group, "mode": mode, "seed": s,
                         "status": "finished", "num_timesteps": 1000, "wall_s_total": 10.0,
                         "sessions": 1, "rollout_s": 6.0, "update_s": 4.0,
                         "episodes": eps(cost),
                         "payload_zero_episodes": eps(rng.uniform(0.01, 0.02, 3), zero_seeds,
                                                      [0.0] * 3),
                         "learning_curve": {"steps": [0, 500, 1000],
                                            "ep_rew_mean": [-9.0, -5.0, -3.0]}})
    report = {
        "schema": cr.SCHEMA, "campaign": "synthetic", "env_id": "Complementarity/X-v0",
        "groups": [{"name": "residual", "mode": "residual", "label": "residual",
                    "seeds": [0, 1, 2]},
                   {"name": "torque", "mode": "torque", "label": "pure RL", "seeds": [0, 1]}],
        "eval_seeds": eval_seeds, "payload_zero_seeds": zero_seeds, "fit_seeds": [0, 1],
        "report": {"reps": 300, "confidence": 0.95, "seed": 0},
        "baselines": {"expert": {"episodes": eps(expert)}, "oracle": {"episodes": eps(oracle)},
                      "constant_residual": {"episodes": eps(0.8 * expert), "action": [0.1]},
                      "mb08_adaptive": {"episodes": eps(1.1 * oracle)}},
        "payload_zero": {"expert": eps([0.012, 0.011, 0.013], zero_seeds, [0.0] * 3),
                         "mb08_adaptive": eps([0.011, 0.012, 0.012], zero_seeds, [0.0] * 3)},
        "runs": runs, "meta": {"rliable_version": "1.2.0", "command": "synthetic"}}
    report["statistics"] = cr.statistics(report)
    return report


def check_report(report: dict, md: str, complete: bool = True) -> None:
    """The shape of a campaign report, and its statistics recomputed from the episodes.
    ``complete=False``: an attempt's report, which may hold some of its file's groups and
    seeds only (each one run at least)."""
    for key in ("campaign", "env_id", "groups", "eval_seeds", "payload_zero_seeds", "baselines",
                "payload_zero", "runs", "statistics", "meta", "report"):
        assert key in report, key
    seeds = report["eval_seeds"]
    assert set(seeds).isdisjoint(report["fit_seeds"])
    assert len(seeds) >= 5
    assert set(report["baselines"]) == set(cr.BASELINES)
    for name in cr.BASELINES:
        assert [e["seed"] for e in report["baselines"][name]["episodes"]] == seeds
    for g in report["groups"]:  # a complete campaign: every seed of every group
        got = sorted(r["seed"] for r in report["runs"] if r["group"] == g["name"])
        if complete:
            assert got == sorted(g["seeds"]), (g["name"], got)
        else:
            assert set(got) <= set(g["seeds"]), (g["name"], got)
    assert report["runs"]
    for r in report["runs"]:
        assert r["num_timesteps"] > 0 and r["wall_s_total"] > 0
        assert [e["seed"] for e in r["episodes"]] == seeds
        assert [e["seed"] for e in r["payload_zero_episodes"]] == report["payload_zero_seeds"]
        for e in r["episodes"] + r["payload_zero_episodes"]:
            for f in EPISODE_FIELDS:
                assert f in e, f
            assert e["v_cost"] >= 0 and 0.0 <= e["payload"] <= 0.6
        for e in r["payload_zero_episodes"]:
            assert e["payload"] == 0.0
    # the statistics recompute from the per-episode numbers ...
    fresh = cr.statistics(report)
    stored = copy.deepcopy(report)
    for name, row in fresh["policies"].items():
        for k, v in row.items():
            if isinstance(v, dict) and v.get("value") is not None:
                for part in ("value", "low", "high"):
                    assert report["statistics"]["policies"][name][k][part] == \
                        pytest.approx(v[part], rel=1e-9, abs=1e-12), (name, k, part)
    # ... to the digits printed in the table
    stored["statistics"] = fresh
    for row in cr.table_rows(stored):
        line = "| " + " | ".join(row) + " |"
        assert line in md, f"table row not reproduced: {line}"


def test_a_synthetic_report_recomputes_and_a_tampered_one_does_not(tmp_path):
    report = _synthetic_report()
    md = cr.markdown(report)
    check_report(report, md)
    s = report["statistics"]["policies"]
    assert s["residual"]["gap_closed"]["value"] > 0.8 > s["torque"]["gap_closed"]["value"]
    assert s["residual"]["poi_vs_torque"]["value"] == 1.0
    assert s["mb08_adaptive"]["gap_closed"]["value"] > 0.9
    assert "payload_zero_over_expert" in s["mb08_adaptive"]
    assert "adaptive [MB08] (no learning)" in md
    assert "gap closed (IQM)" in md and re.search(r"\d+(\.\d+)? % \[", md)
    for fig in (cr.payload_figure, cr.learning_figure, cr.profile_figure):
        p = fig(report, tmp_path / f"{fig.__name__}.png")
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = copy.deepcopy(report)
    bad["runs"][0]["episodes"][3]["v_cost"] *= 50.0  # a number that no longer matches
    with pytest.raises(AssertionError):
        check_report(bad, md)


@pytest.mark.parametrize("path", ATTEMPTS, ids=[f"{p.parent.name}/{p.stem}" for p in ATTEMPTS])
def test_committed_attempt_reports_recompute(path):
    check_report(json.loads(path.read_text()), path.with_suffix(".md").read_text(),
                 complete=False)
    for suffix in ("payload", "learning", "profile"):
        assert path.with_name(f"{path.stem}-{suffix}.png").exists(), suffix


# The earlier (constant-lr) campaign's reports recompute like the final one's, in about 5 s
# each: they are historical, so they run with the slow tests (`pytest -m slow`).
@pytest.mark.parametrize("path", [pytest.param(p, marks=pytest.mark.slow)
                                  if p.parent.name == "constant-lr" else p for p in COMMITTED],
                         ids=[f"{p.parent.name}/{p.stem}" for p in COMMITTED])
def test_committed_campaign_reports(path):
    report = json.loads(path.read_text())
    md = path.with_suffix(".md").read_text()
    check_report(report, md, complete=path.parent.name not in PARTIAL)
    for suffix in ("payload", "learning", "profile"):
        assert path.with_name(f"{path.stem}-{suffix}.png").exists(), suffix
    # the final checkpoint of every run is committed (agents.campaign --export-agents)
    from agents import checkpoint as ck

    agents = path.parent / "campaign-agents"
    for r in report["runs"]:
        meta = ck.verify(ck.latest(agents / r["run"]))
        selected = r.get("selected_step")  # chosen on validation seeds, else the final one
        assert meta["num_timesteps"] == (r["num_timesteps"] if selected is None
                                         else selected), r["run"]


def test_evaluation_cache_hits_sets_stale_entries_aside_and_never_deletes(tmp_path):
    from agents.campaign import _EvalCache

    cache = _EvalCache(tmp_path, log=lambda m: None)
    cache.put("expert", {"seeds": [1, 2]}, {"episodes": [1]})
    assert cache.get("expert", {"seeds": [1, 2]})["episodes"] == [1]
    assert cache.get("expert", {"seeds": [1, 3]}) is None  # another setting: set aside
    assert not (tmp_path / "expert.json").exists()
    assert json.loads((tmp_path / "expert.json.stale-0").read_text())["episodes"] == [1]
    reader = _EvalCache(tmp_path, log=lambda m: None, compute=False)
    with pytest.raises(CampaignError, match="run the eval stage first"):
        reader.require("expert", {"seeds": [1, 2]})


def test_vectorised_probability_of_improvement_equals_rliables():
    from rliable import metrics

    rng = np.random.default_rng(3)
    for shape_x, shape_y in (((5, 20), (1, 20)), ((5, 20), (3, 20)), ((2, 7), (4, 7))):
        x = rng.integers(0, 4, shape_x).astype(float)  # with ties
        y = rng.integers(0, 4, shape_y).astype(float)
        assert rl_stats._poi(x, y) == pytest.approx(
            float(metrics.probability_of_improvement(-x, -y)), abs=1e-12)


def test_resumed_run_counts_its_sessions_wall_time_and_keeps_its_learning_curve(tmp_path):
    pytest.importorskip("stable_baselines3")
    from agents.config import TrainConfig
    from agents.training import learning_curve, train_many

    def cfg(timesteps):
        return TrainConfig(timesteps=timesteps, n_envs=2, out_dir=str(tmp_path),
                           progress_bar=False, checkpoint_every=64, run_name="r",
                           env_kwargs=(("cycles", 1),),
                           hyperparams=(("n_steps", 32), ("batch_size", 32), ("n_epochs", 2)))

    first, = train_many([cfg(128)], resume="auto", n_jobs=1)
    assert first["sessions"] == 1 and first["wall_s_total"] == first["wall_s"]
    assert 0 < first["rollout_s"] + first["update_s"] <= first["wall_s"] + 0.2
    (tmp_path / "r" / "summary.json").unlink()  # as if killed after its last checkpoint
    second, = train_many([cfg(256)], resume="auto", n_jobs=1)
    assert second["sessions"] == 2 and second["num_timesteps"] >= 256
    assert second["wall_s_total"] >= second["wall_s"]
    assert (tmp_path / "r" / "logs" / "progress.0.csv").exists()
    steps, _ = learning_curve(tmp_path / "r", key="time/fps")
    assert steps == sorted(steps) and steps[0] <= 128 < steps[-1]
    again, = train_many([cfg(256)], resume="auto", n_jobs=1)
    assert again.get("skipped") and again["num_timesteps"] == second["num_timesteps"]


def test_export_agents_copies_verified_checkpoints_and_never_overwrites(tmp_path):
    pytest.importorskip("stable_baselines3")
    from agents import checkpoint as ck
    from agents.campaign import export_agents
    from agents.config import TrainConfig
    from agents.evaluate import AgentPolicy
    from agents.training import train_many

    def cfg(out, seed):
        return TrainConfig(timesteps=64, n_envs=2, out_dir=str(tmp_path / out), seed=seed,
                           progress_bar=False, checkpoint_every=64, run_name="r",
                           env_kwargs=(("cycles", 1),),
                           hyperparams=(("n_steps", 32), ("batch_size", 32), ("n_epochs", 1)))

    a, b = cfg("a", 0), cfg("b", 1)
    train_many([a, b], resume="auto", n_jobs=1)
    dest = tmp_path / "agents"
    logs = []
    got, = export_agents([(None, None, a)], dest, log=logs.append)
    assert got == dest / "r" and "exported" in logs[-1]
    meta = ck.verify(ck.latest(got))
    assert meta["files"] == ck.verify(ck.latest(tmp_path / "a" / "r"))["files"]
    assert (got / "summary.json").exists() and (got / "progress.csv").exists()
    obs = np.zeros(AgentPolicy(got).model.observation_space.shape, np.float32)
    assert np.all(np.isfinite(AgentPolicy(got)(obs)))
    export_agents([(None, None, a)], dest, log=logs.append)       # the same: skipped
    assert "already" in logs[-1]
    with pytest.raises(CampaignError, match="never overwritten"):   # another run, same name
        export_agents([(None, None, b)], dest, log=logs.append)
    assert ck.verify(ck.latest(got))["files"] == meta["files"]
    # a run with model selection exports (and is evaluated on) its selected checkpoint
    from agents.campaign import _checkpoint_digest

    v = replace(cfg("v", 2), run_name="v", validation_seeds=(500,), validate_every=32)
    summary, = train_many([v], resume="auto", n_jobs=1)
    got, = export_agents([(None, None, v)], dest, log=logs.append)
    best = tmp_path / "v" / "v" / "checkpoints" / ck.BEST
    assert ck.verify(ck.latest(got))["files"] == ck.verify(best)["files"]
    assert ck.verify(ck.latest(got))["num_timesteps"] == summary["selected_step"]
    assert (got / "validation.csv").exists()
    assert _checkpoint_digest(tmp_path / "v" / "v") == _checkpoint_digest(got)
    assert AgentPolicy(got).meta["num_timesteps"] == summary["selected_step"]


def test_task_statistics_count_failed_episodes_and_cost_them_as_failed():
    """Issue 29: an episode with a failure, an incomplete cycle, or an RMS tracking error
    above 1.5x the oracle's on its seed fails, costs FAILED_TASK_COST in the IQM and is
    counted by reason; a report without task metrics has no task table."""
    from controllers.task import FAILED_TASK_COST

    report = _synthetic_report()
    assert "task" not in report["statistics"]
    for where in ([report["baselines"][k] for k in report["baselines"]] + report["runs"]):
        for e in where["episodes"]:
            e.update(task_cost=10.0, complete=True, rms_tracking_error=0.010)
    run0 = report["runs"][0]["episodes"]
    run0[0].update(failure="transition_timeout", failed=True)
    run0[1].update(complete=False)
    run0[2].update(rms_tracking_error=0.0151)   # 1.51x the oracle's 10 mm: fails
    run0[3].update(rms_tracking_error=0.0149, task_cost=12.0)   # 1.49x: does not
    t = cr.task_statistics(report)
    r = t["residual"]
    assert r["failed_by_reason"] == {"transition_timeout": 1, "incomplete": 1, "tracking": 1}
    assert r["failed_episodes"] == 3 and r["failed_per_run"] == [3, 0, 0]
    x = np.array([[FAILED_TASK_COST] * 3 + [12.0] + [10.0] * 4] + [[10.0] * 8] * 2)
    assert r["iqm_task_cost"]["value"] == pytest.approx(rl_stats.iqm(x))
    assert t["oracle"]["failed_episodes"] == 0
    assert t["oracle"]["iqm_task_cost"]["value"] == 10.0
    assert t["torque"]["geomean_task_cost_over_oracle"]["value"] == pytest.approx(1.0)
    report["statistics"] = cr.statistics(report)
    md = cr.markdown(report)
    assert "## Task metrics (issue 29)" in md
    assert "3 (incomplete 1, tracking 1, transition_timeout 1)" in md


def test_timesteps_override_reaches_groups_with_their_own_budget():
    """--timesteps (smoke runs) replaces every group's budget, including a group's own
    ``train.timesteps`` (geometry.yml's residual_adaptive: 1.0 M steps), which used to win."""
    from agents.campaign import load_campaign, with_timesteps

    c = load_campaign("agents/campaigns/geometry.yml")
    assert dict(c.group("residual_adaptive").train)["timesteps"] == 1_000_000
    smoke = replace(c, **with_timesteps(c, 2048))
    for _env_id, group, cfg in smoke.runs(list(c.ids)[:1]):
        assert cfg.timesteps == 2048, (group.name, cfg.timesteps)
    assert {g.name for g in smoke.groups} == {g.name for g in c.groups}
    assert dict(smoke.group("residual_adaptive").env) == dict(c.group("residual_adaptive").env)
