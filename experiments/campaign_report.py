"""The report of a training campaign (:mod:`agents.campaign`) on one id: one function per
file.

* :func:`collect`: every run (seed, steps, wall time, its split) and every episode (seed,
  drawn payload, ∫V dt, return, impacts, failure) -> the content of
  ``campaign-<id>.json``;
* :func:`statistics`: the statistics, recomputed from the per-episode numbers alone
  (:mod:`experiments.rl_stats`, which bootstraps with rliable);
* :func:`markdown`: ``campaign-<id>.md``, the table with intervals and the runs;
* :func:`payload_figure`: ∫V dt against the drawn payload, per policy (agents: median and
  band over seeds) -> ``campaign-<id>-payload.png``;
* :func:`learning_figure`: learning curves over seeds -> ``campaign-<id>-learning.png``;
* :func:`profile_figure`: performance profiles -> ``campaign-<id>-profile.png``.

:func:`write_report` writes them all.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np

from experiments import rl_stats

BASELINES = ("expert", "oracle", "constant_residual", "mb08_adaptive")
BASELINE_LABELS = {"expert": "expert", "oracle": "oracle",
                   "constant_residual": "best constant residual",
                   "mb08_adaptive": "adaptive [MB08] (no learning)"}
SCHEMA = 1


# -- content ---------------------------------------------------------------------------------
def collect(campaign, env_id: str, runs, evaluation: dict, *, command: str = "") -> dict:
    """The JSON content of the report of ``env_id`` (no statistics yet)."""
    from agents.checkpoint import git_revision, package_version
    from agents.training import learning_curve, run_dir_of

    rows = []
    for _, group, cfg in runs:
        ev = evaluation["runs"].get(cfg.run_name)
        if ev is None:
            continue
        run_dir = run_dir_of(cfg)
        summary = json.loads((run_dir / "summary.json").read_text())
        steps, ret = learning_curve(run_dir)
        rows.append({
            "run": cfg.run_name, "group": group.name, "mode": cfg.mode, "seed": cfg.seed,
            "status": summary["status"], "num_timesteps": summary["num_timesteps"],
            "wall_s_total": summary.get("wall_s_total", summary["wall_s"]),
            "sessions": summary.get("sessions", 1),
            "rollout_s": summary.get("rollout_s"), "update_s": summary.get("update_s"),
            "steps_last_session": summary.get("steps_this_session"),
            "wall_s_last_session": summary["wall_s"],
            # model selection on validation seeds (TrainConfig.validation_seeds): the step
            # of the checkpoint that was evaluated (None: the final one)
            "selected_step": summary.get("selected_step"),
            "config": cfg.as_dict(),
            "episodes": ev["episodes"], "payload_zero_episodes": ev["payload_zero_episodes"],
            "learning_curve": {"steps": steps, "ep_rew_mean": ret}})
    try:
        from importlib import metadata
        rliable_version = metadata.version("rliable")
    except Exception:
        rliable_version = "unknown"
    return {
        "schema": SCHEMA, "campaign": campaign.name, "env_id": env_id,
        "groups": [{"name": g.name, "mode": g.mode, "label": g.label, "seeds": list(g.seeds)}
                   for g in campaign.groups],
        "eval_seeds": list(campaign.evaluation.seeds),
        "payload_zero_seeds": list(campaign.evaluation.payload_zero_seeds),
        "fit_seeds": list(campaign.evaluation.fit_seeds),
        "report": {"reps": campaign.report.reps, "confidence": campaign.report.confidence,
                   "seed": campaign.report.seed},
        "baselines": {k: evaluation["baselines"][k] for k in BASELINES},
        "payload_zero": {k: v["episodes"] for k, v in evaluation["payload_zero"].items()},
        "runs": rows,
        "meta": {"command": command, "git_revision": git_revision(),
                 "package_version": package_version(), "rliable_version": rliable_version,
                 "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                 "campaign": campaign.as_dict()},
    }


def _costs(episodes, seeds) -> np.ndarray:
    got = [e["seed"] for e in episodes]
    if got != list(seeds):
        raise rl_stats.StatsError(f"episodes of seeds {got}, expected {list(seeds)}: the "
                                  f"evaluation is incomplete or stale; rerun the eval stage.")
    return np.array([e["v_cost"] for e in episodes], float)


def matrices(report: dict) -> dict[str, np.ndarray]:
    """``{policy: (runs, episodes) costs}`` on the held-out seeds (groups by seed order)."""
    seeds = report["eval_seeds"]
    out = {k: _costs(report["baselines"][k]["episodes"], seeds)[None, :] for k in BASELINES}
    for g in report["groups"]:
        rows = sorted((r for r in report["runs"] if r["group"] == g["name"]),
                      key=lambda r: r["seed"])
        if rows:
            out[g["name"]] = np.vstack([_costs(r["episodes"], seeds) for r in rows])
    return out


def payload_zero_matrices(report: dict) -> dict[str, np.ndarray]:
    seeds = report["payload_zero_seeds"]
    out = {k: _costs(eps, seeds)[None, :] for k, eps in report["payload_zero"].items()}
    for g in report["groups"]:
        rows = sorted((r for r in report["runs"] if r["group"] == g["name"]),
                      key=lambda r: r["seed"])
        if rows:
            out[g["name"]] = np.vstack([_costs(r["payload_zero_episodes"], seeds)
                                        for r in rows])
    return out


def _triple(t) -> dict:
    return {"value": t[0], "low": t[1], "high": t[2]}


def statistics(report: dict) -> dict:
    """Every statistic of the report, from its per-episode numbers only."""
    kw = {"reps": report["report"]["reps"], "confidence": report["report"]["confidence"],
          "seed": report["report"]["seed"]}
    m = matrices(report)
    m0 = payload_zero_matrices(report)
    modes = {g["name"]: g["mode"] for g in report["groups"]}
    torque_groups = [g for g in m if modes.get(g) == "torque"]
    out: dict = {"policies": {}}
    for name, x in m.items():
        failed = _failures(report, name)
        row = {"runs": int(x.shape[0]), "episodes": int(x.shape[1]),
               "iqm": _triple(rl_stats.iqm_interval(x, **kw)), "failed_episodes": failed}
        if name != "expert":
            row["poi_vs_expert"] = _triple(rl_stats.probability_of_improvement(
                x, m["expert"], **kw))
        if name != "oracle":
            try:
                row["gap_closed"] = _triple(rl_stats.gap_closed_interval(
                    x, m["expert"], m["oracle"], **kw))
            except rl_stats.StatsError as exc:
                row["gap_closed"] = {"value": None, "note": str(exc)}
            row["geomean_over_oracle"] = _triple(rl_stats.geometric_mean_ratio_interval(
                x, m["oracle"], **kw))
        if modes.get(name) == "residual":
            for tg in torque_groups:
                row[f"poi_vs_{tg}"] = _triple(rl_stats.probability_of_improvement(
                    x, m[tg], **kw))
        if name in m0 and name != "expert":
            row["payload_zero_over_expert"] = _triple(rl_stats.ratio_of_iqms_interval(
                m0[name], m0["expert"], **kw))
        out["policies"][name] = row
    task = task_statistics(report)
    if task is not None:
        out["task"] = task
    return out


#: An episode whose RMS tracking error exceeds this multiple of the oracle's on the same
#: seed fails the task (controllers.task.TaskTolerances.tracking_multiple; issue 29).
TRACKING_MULTIPLE = 1.5


def _task_episodes(report: dict):
    """``{policy: [per run: [per episode: (task cost, failure reason or None, rms)]]}``
    on the held-out seeds, ``None`` if the episodes carry no task metrics (a report
    made before issue 29). A failure, an incomplete cycle or a tracking error above
    :data:`TRACKING_MULTIPLE` x the oracle's on the same seed fails the episode, at
    :data:`controllers.task.FAILED_TASK_COST`."""
    from controllers.task import FAILED_TASK_COST, task_failure

    seeds = report["eval_seeds"]
    oracle = report["baselines"]["oracle"]["episodes"]
    if not oracle or "task_cost" not in oracle[0]:
        return None
    ref = {e["seed"]: e["rms_tracking_error"] for e in oracle}

    def judge(episodes):
        _costs(episodes, seeds)  # refuses stale or incomplete evaluations
        out = []
        for e in episodes:
            reason = task_failure(e["failure"], e["complete"], e["rms_tracking_error"],
                                  ref[e["seed"]], TRACKING_MULTIPLE)
            cost = FAILED_TASK_COST if reason else float(e["task_cost"])
            out.append((cost, reason, float(e["rms_tracking_error"])))
        return out

    res = {k: [judge(report["baselines"][k]["episodes"])] for k in BASELINES}
    for g in report["groups"]:
        rows = sorted((r for r in report["runs"] if r["group"] == g["name"]),
                      key=lambda r: r["seed"])
        if rows:
            res[g["name"]] = [judge(r["episodes"]) for r in rows]
    return res


def task_statistics(report: dict) -> dict | None:
    """The task-metric statistics (issue 29): per policy the IQM of the task cost with
    its interval, the geometric mean of task cost / oracle's, the probability of
    improvement against the expert and the adaptive controller, the failed episodes by
    reason (counted, never averaged away) and the per-seed RMS tracking error."""
    ep = _task_episodes(report)
    if ep is None:
        return None
    kw = {"reps": report["report"]["reps"], "confidence": report["report"]["confidence"],
          "seed": report["report"]["seed"]}
    cost = {k: np.array([[c for c, _, _ in run] for run in v]) for k, v in ep.items()}
    out = {}
    for name, runs in ep.items():
        x = cost[name]
        reasons: dict[str, int] = {}
        for run in runs:
            for _, why, _ in run:
                if why:
                    reasons[why] = reasons.get(why, 0) + 1
        row = {"runs": int(x.shape[0]), "episodes": int(x.shape[1]),
               "iqm_task_cost": _triple(rl_stats.iqm_interval(x, **kw)),
               "geomean_task_cost_over_oracle": _triple(
                   rl_stats.geometric_mean_ratio_interval(x, cost["oracle"], **kw)),
               "failed_episodes": int(sum(reasons.values())), "failed_by_reason": reasons,
               "failed_per_run": [sum(1 for _, why, _ in run if why) for run in runs],
               "rms_tracking_error_per_run": [float(np.median([r for _, _, r in run]))
                                              for run in runs]}
        for ref in ("expert", "mb08_adaptive"):
            if name != ref:
                row[f"poi_task_vs_{ref}"] = _triple(rl_stats.probability_of_improvement(
                    x, cost[ref], **kw))
        out[name] = row
    return out


def _failures(report, name) -> int:
    if name in BASELINES:
        return int(sum(bool(e["failed"]) for e in report["baselines"][name]["episodes"]))
    return int(sum(bool(e["failed"]) for r in report["runs"] if r["group"] == name
                   for e in r["episodes"]))


# -- the table ---------------------------------------------------------------------------------
def fmt(v, digits: int = 4) -> str:
    """``v`` with ``digits`` significant digits (what the tables print)."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return f"{v:.{digits}g}"


def fmt_ci(t: dict | None, digits: int = 4, percent: bool = False) -> str:
    if t is None or t.get("value") is None:
        return "—"
    k = 100.0 if percent else 1.0
    unit = " %" if percent else ""
    if t["low"] == t["high"] == t["value"]:
        return f"{fmt(k * t['value'], digits)}{unit}"
    return (f"{fmt(k * t['value'], digits)}{unit} [{fmt(k * t['low'], digits)}, "
            f"{fmt(k * t['high'], digits)}]")


def table_rows(report: dict) -> list[list[str]]:
    """The cells of the main table (also what the test recomputes)."""
    stats = report["statistics"]["policies"]
    torque = [g["name"] for g in report["groups"] if g["mode"] == "torque" and g["name"] in stats]
    labels = dict(BASELINE_LABELS, **{g["name"]: g["label"] for g in report["groups"]})
    rows = []
    for name, s in stats.items():
        poi_rl = "; ".join(fmt_ci(s.get(f"poi_vs_{tg}"), 3) for tg in torque
                           if f"poi_vs_{tg}" in s) or "—"
        rows.append([labels.get(name, name), f"{s['runs']} × {s['episodes']}",
                     fmt_ci(s["iqm"]), fmt_ci(s.get("gap_closed"), 3, percent=True),
                     fmt_ci(s.get("geomean_over_oracle"), 3), fmt_ci(s.get("poi_vs_expert"), 3),
                     poi_rl, fmt_ci(s.get("payload_zero_over_expert"), 3),
                     str(s["failed_episodes"])])
    return rows


TABLE_HEADER = ["policy", "runs × episodes", "IQM ∫V dt [J s] [95 % CI]",
                "gap closed (IQM)", "geo. mean ∫V/∫V_oracle", "P(better than expert)",
                "P(better than pure RL)", "payload 0: IQM / expert", "failed episodes"]


def markdown(report: dict) -> str:
    s = report["statistics"]
    lines = [f"# Campaign {report['campaign']}: {report['env_id']}", "",
             f"Held-out seeds {_span(report['eval_seeds'])} (payload drawn per episode), "
             f"payload-0 seeds {_span(report['payload_zero_seeds'])}; constant residual "
             f"fitted on seeds {report['fit_seeds']}. 95 % percentile stratified-bootstrap "
             f"intervals ({report['report']['reps']} resamples over runs, rliable "
             f"{report['meta']['rliable_version']}); deterministic policies (one run) have no "
             f"run variance and no interval.", "",
             "| " + " | ".join(TABLE_HEADER) + " |",
             "|" + "---|" * len(TABLE_HEADER)]
    for row in table_rows(report):
        lines.append("| " + " | ".join(row) + " |")
    notes = [f"{n}: {r['gap_closed']['note']}" for n, r in s["policies"].items()
             if r.get("gap_closed", {}).get("note")]
    if any((r.get("gap_closed") or {}).get("value") is not None
           and r["gap_closed"]["value"] > 1.0 for r in s["policies"].values()):
        notes.append("a gap closed above 100 % is an IQM of ∫V dt below the oracle's: the "
                     "oracle is the [MB08] law given the true model, not an optimum (the "
                     "adaptive controller alone is below it too); the task table below "
                     "compares against both.")
    if any(r["failed_episodes"] for r in s["policies"].values()):
        notes.append("a failed episode ends at the failure: its ∫V dt covers only the time "
                     "before it (see the failed-episodes column).")
    if notes:
        lines += [""] + [f"Note: {n}" for n in notes]
    if s.get("task"):
        labels = dict(BASELINE_LABELS, **{g["name"]: g["label"] for g in report["groups"]})
        lines += ["", "## Task metrics (issue 29)", "",
                  "Task cost = RMS tracking error against X^nc projected [mm] + mean "
                  "contact-force error on the scheduled constrained phases [N] "
                  "(controllers.task). An episode fails on a failure (e.g. "
                  "transition_timeout), an incomplete cycle (contact, hold, detachment on "
                  f"schedule) or an RMS tracking error above {TRACKING_MULTIPLE}× the "
                  "oracle's on the same seed; it then costs 1000 and is counted below.", "",
                  "| policy | runs × episodes | IQM task cost [95 % CI] | geo. mean / "
                  "oracle | P(better than expert) | P(better than adaptive) | failed "
                  "episodes (by reason) | failed per run | median RMS error per run [mm] |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for name, t in s["task"].items():
            why = ", ".join(f"{k} {v}" for k, v in sorted(t["failed_by_reason"].items()))
            lines.append(
                f"| {labels.get(name, name)} | {t['runs']} × {t['episodes']} | "
                f"{fmt_ci(t['iqm_task_cost'])} | "
                f"{fmt_ci(t['geomean_task_cost_over_oracle'], 3)} | "
                f"{fmt_ci(t.get('poi_task_vs_expert'), 3)} | "
                f"{fmt_ci(t.get('poi_task_vs_mb08_adaptive'), 3)} | "
                f"{t['failed_episodes']}{f' ({why})' if why else ''} | "
                f"{', '.join(str(k) for k in t['failed_per_run'])} | "
                f"{', '.join(f'{1e3 * r:.1f}' for r in t['rms_tracking_error_per_run'])} |")
    # the selected checkpoint's step, where the runs chose one on validation seeds
    chosen = any(r.get("selected_step") is not None for r in report["runs"])
    lines += ["", "## Runs", "",
              "| run | seed | status | steps | " + ("selected at step | " if chosen else "")
              + "wall [s] | sessions | steps/s | "
              "last session: rollouts / updates [s] | IQM ∫V dt [J s] | failed |",
              "|---|---|---|---|---|---|---|---|---|---|" + ("---|" if chosen else "")]
    for r in report["runs"]:
        x = np.array([e["v_cost"] for e in r["episodes"]])
        sps = r["num_timesteps"] / r["wall_s_total"] if r["wall_s_total"] else float("nan")
        split = (f"{r['rollout_s']} / {r['update_s']}" if r.get("rollout_s") is not None
                 else "—")
        sel = f"{r.get('selected_step')} | " if chosen else ""
        lines.append(f"| {r['run']} | {r['seed']} | {r['status']} | {r['num_timesteps']} | "
                     f"{sel}{r['wall_s_total']} | {r['sessions']} | {sps:.0f} | {split} | "
                     f"{fmt(rl_stats.iqm(x))} | "
                     f"{sum(bool(e['failed']) for e in r['episodes'])} |")
    return "\n".join(lines) + "\n"


def _span(seeds) -> str:
    seeds = list(seeds)
    if seeds == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}–{seeds[-1]}"
    return str(seeds)


# -- figures -----------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


COLORS = {"expert": "k", "oracle": "tab:green", "constant_residual": "tab:gray",
          "mb08_adaptive": "tab:olive"}
GROUP_COLORS = ("tab:blue", "tab:red", "tab:purple", "tab:orange", "tab:brown")


def _group_color(report, name):
    names = [g["name"] for g in report["groups"]]
    return GROUP_COLORS[names.index(name) % len(GROUP_COLORS)]


def payload_figure(report: dict, path: Path) -> Path:
    """∫V dt against the drawn payload: baselines, and per group the median over seeds
    with a band from the lowest to the highest seed."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    labels = dict(BASELINE_LABELS, **{g["name"]: g["label"] for g in report["groups"]})
    for name in BASELINES:
        eps = report["baselines"][name]["episodes"]
        p = np.array([e["payload"] for e in eps])
        o = np.argsort(p)
        ax.plot(100 * p[o], np.array([e["v_cost"] for e in eps])[o], "o--", ms=3, lw=1,
                color=COLORS[name], label=labels[name])
    m = matrices(report)
    for g in report["groups"]:
        if g["name"] not in m:
            continue
        rows = sorted((r for r in report["runs"] if r["group"] == g["name"]),
                      key=lambda r: r["seed"])
        p = np.array([e["payload"] for e in rows[0]["episodes"]])
        o = np.argsort(p)
        x = m[g["name"]][:, o]
        c = _group_color(report, g["name"])
        ax.plot(100 * p[o], np.median(x, axis=0), "o-", ms=3, lw=1.5, color=c,
                label=f"{labels[g['name']]} (median of {x.shape[0]} seeds)")
        if x.shape[0] > 1:
            ax.fill_between(100 * p[o], x.min(axis=0), x.max(axis=0), color=c, alpha=0.2,
                            lw=0)
    ax.set_yscale("log")
    ax.set_xlabel("drawn payload [% of the last link's mass]")
    ax.set_ylabel("∫V dt [J s]")
    ax.set_title(f"{report['env_id'].split('/')[-1]}: held-out episodes")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def learning_figure(report: dict, path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    seen = set()
    for r in report["runs"]:
        c = _group_color(report, r["group"])
        lc = r["learning_curve"]
        label = None if r["group"] in seen else next(
            g["label"] for g in report["groups"] if g["name"] == r["group"])
        seen.add(r["group"])
        ax.plot(lc["steps"], lc["ep_rew_mean"], color=c, lw=1, alpha=0.8, label=label)
    exp = np.array([e["return"] for e in report["baselines"]["expert"]["episodes"]])
    ax.axhline(float(np.mean(exp)), color="k", ls="--", lw=1, label="expert (held-out mean)")
    orc = np.array([e["return"] for e in report["baselines"]["oracle"]["episodes"]])
    ax.axhline(float(np.mean(orc)), color="tab:green", ls="--", lw=1,
               label="oracle (held-out mean)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode return (training)")
    ax.set_title(f"{report['env_id'].split('/')[-1]}: one line per seed")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def profile_figure(report: dict, path: Path) -> Path:
    """Fraction of runs × episodes with ∫V dt ≤ τ (higher and further left is better)."""
    plt = _plt()
    m = matrices(report)
    allc = np.concatenate([x.ravel() for x in m.values()])
    taus = np.logspace(np.log10(max(allc.min(), 1e-9)) - 0.1, np.log10(allc.max()) + 0.1, 200)
    prof = rl_stats.performance_profile(m, taus)
    labels = dict(BASELINE_LABELS, **{g["name"]: g["label"] for g in report["groups"]})
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for name, y in prof.items():
        c = COLORS.get(name) or _group_color(report, name)
        ax.step(taus, y, where="post", color=c, label=f"{labels.get(name, name)} "
                f"({m[name].shape[0]} × {m[name].shape[1]})")
    ax.set_xscale("log")
    ax.set_xlabel("τ: ∫V dt [J s]")
    ax.set_ylabel("fraction of runs × episodes with ∫V dt ≤ τ")
    ax.set_title(f"{report['env_id'].split('/')[-1]}: performance profile")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_report(campaign, env_id: str, runs, evaluation: dict, *, command: str = ""
                 ) -> list[Path]:
    """Write ``campaign-<id>.json``, ``.md`` and the three figures into the results folder."""
    report = collect(campaign, env_id, runs, evaluation, command=command)
    report["statistics"] = statistics(report)
    out = Path(campaign.results)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"campaign-{env_id.split('/')[-1].removesuffix('-v0')}"
    paths = [out / f"{stem}.json", out / f"{stem}.md"]
    _atomic_text(paths[0], json.dumps(report, indent=1, default=float))
    _atomic_text(paths[1], markdown(report))
    paths.append(payload_figure(report, out / f"{stem}-payload.png"))
    paths.append(learning_figure(report, out / f"{stem}-learning.png"))
    paths.append(profile_figure(report, out / f"{stem}-profile.png"))
    return paths
