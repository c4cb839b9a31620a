"""Issue 29's two studies on the task metrics (controllers.task), one function each.

``python -m experiments.yardstick deadline`` checks that no expert reaches the transition
deadline: every id, every mismatch preset (randomised) but ``geometry`` (walls the
controller mislocates, issue 31), every ``expert=`` and the oracle,
``--cycles`` periods per episode (20 by default), prints one line per case and exits 1 if
any episode failed.

``python -m experiments.yardstick agents`` re-evaluates the committed campaign agents
(``results/superseded-issue29/campaign-agents/``, the payload campaign of
issue 14, trained under the old reward) and the baselines on the campaign's held-out seeds under
the new metrics, and writes ``results/yardstick-<id>.json`` and ``.md``: per run the
failed episodes (a failure, an incomplete cycle, or an RMS tracking error above 1.5x the
oracle's on the same seed), the task cost's IQM and the tracking error per seed. No
training.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

IDS = ("Complementarity/TwoLinkFloor-v0", "Complementarity/TwoLinkCorner-v0",
       "Complementarity/ThreeLinkCorner-v0")
EXPERTS = ("mb08", "mb08_adaptive", "impedance", "hybrid")


def _episode(env_id, kw, seed, run=None):
    import torch

    torch.set_num_threads(1)
    from agents.evaluate import AgentPolicy, run_episode

    if run is None:
        out = run_episode(env_id, kw, seed, None)

    else:
        pol = AgentPolicy(run)
        out = run_episode(env_id, dict(pol.env_kwargs(), **kw), seed, pol)
    out.pop("crossings", None)
    return out


def deadline_sweep(cycles=20, seeds=(3000, 3001), n_jobs=2, ids=IDS, experts=EXPERTS):
    """Every (id, preset, expert or oracle, seed): the failure of the expert's episode."""
    import joblib

    from envs.config import MISMATCH_PRESETS

    # the deadline's promise is for a controller that knows where the walls are: under
    # `geometry` (issue 31) a wall beyond the designed depth times out by design
    # (docs/geometry.md), which experiments.geometry measures
    presets = [p for p, cfg in MISMATCH_PRESETS.items() if not cfg.has_geometry]
    cases = []
    for env_id in ids:
        for preset in (None, *presets):
            kws = [dict(mode="expert", expert=e) for e in experts]
            if preset is not None:
                kws.append(dict(mode="expert", oracle=True))
            for kw in kws:
                kw = dict(kw, cycles=cycles)
                if preset is not None:
                    kw.update(mismatch=preset, randomize=True)
                for seed in seeds:
                    cases.append((env_id, kw, seed))
    res = joblib.Parallel(n_jobs=n_jobs)(joblib.delayed(_episode)(e, kw, s)
                                         for e, kw, s in cases)
    return [(e, kw, s, r["failure"], r["complete"], r["rms_tracking_error"])
            for (e, kw, s), r in zip(cases, res)]


def _iqm(x):
    """rliable's interquartile mean over one run's episodes (:func:`experiments.rl_stats.iqm`)."""
    from experiments.rl_stats import iqm

    return iqm(np.asarray(x, float)[None, :])


def _episodes_by_policy(env_id, kw, agents_dirs: dict, seeds, n_jobs) -> dict:
    """``{policy: {seed: episode}}`` of the baselines (the expert, the oracle, the adaptive
    controller) and of every committed agent of ``env_id`` in the folders of
    ``agents_dirs`` (``{name suffix: folder}``), under the env options ``kw``."""
    import joblib

    short = env_id.split("/")[1].split("-")[0]
    policies = {"expert (mb08)": (dict(kw, mode="expert"), None),
                "oracle": (dict(kw, mode="expert", oracle=True), None),
                "adaptive [MB08]": (dict(kw, mode="expert", expert="mb08_adaptive"), None)}
    for tag, d in agents_dirs.items():
        for r in sorted(p for p in Path(d).glob(f"{short}-*") if p.is_dir()):
            policies[r.name + tag] = (kw, str(r))
    jobs = [(name, s) for name in policies for s in seeds]
    res = joblib.Parallel(n_jobs=n_jobs)(
        joblib.delayed(_episode)(env_id, policies[name][0], s, policies[name][1])
        for name, s in jobs)
    by = {}
    for (name, s), r in zip(jobs, res):
        by.setdefault(name, {})[s] = r
    return by


def reevaluate_agents(agents_dir="results/superseded-issue29/campaign-agents",
                      seeds=range(1000, 1020),
                      n_jobs=2, ids=IDS, multiple=1.5, out_dir="results"):
    """The committed agents and the baselines under the task metrics (see the module)."""

    from controllers.task import FAILED_TASK_COST, task_failure

    kw = {"mismatch": "payload", "randomize": True}
    reports = {}
    for env_id in ids:
        short = env_id.split("/")[1].split("-")[0]
        t = time.perf_counter()
        by = _episodes_by_policy(env_id, kw, {"": agents_dir}, seeds, n_jobs)
        oracle = by["oracle"]
        rows = {}
        for name, eps in by.items():
            per = []
            for s in seeds:
                e = eps[s]
                ratio = e["rms_tracking_error"] / oracle[s]["rms_tracking_error"]
                reason = task_failure(e["failure"], e["complete"], e["rms_tracking_error"],
                                      oracle[s]["rms_tracking_error"], multiple)
                cost = FAILED_TASK_COST if reason else e["task_cost"]
                per.append({"seed": s, "failed": reason, "task_cost": e["task_cost"],
                            "task_cost_measured": e["task_cost_measured"],
                            "rms_tracking_error": e["rms_tracking_error"],
                            "tracking_ratio_to_oracle": ratio, "v_cost": e["v_cost"],
                            "v_task_cost": e["v_task_cost"], "return": e["return"],
                            "force_error": e["force_error"], "cost_ranked": cost})
            rows[name] = per
        reports[env_id] = {"seeds": list(seeds), "tracking_multiple": multiple,
                           "wall_s": round(time.perf_counter() - t, 1), "policies": rows}
        _write_report(out_dir, f"yardstick-{short}", reports[env_id],
                      markdown(env_id, reports[env_id]))
    return reports


#: weights of the contact term tried by :func:`contact_weight_study`
CONTACT_WEIGHTS = (0.0, 0.5, 1.0, 2.0, 4.0, 8.0)


def contact_weight_study(agents_dirs=("results/campaign-agents",
                                      "results/superseded-issue29/campaign-agents"),
                         seeds=range(3000, 3004), n_jobs=2, ids=IDS,
                         weights=CONTACT_WEIGHTS, multiple=1.5, out_dir="results"):
    """Does the reward rank like the task? For every weight of the contact term: the
    policies (the baselines and every committed agent, the current and the superseded) whose
    mean return beats the oracle's while their task cost (failed episodes at
    FAILED_TASK_COST) is worse, and Kendall's tau between the mean return and the mean
    task cost. A policy's trajectory does not depend on the weight (the reward is not
    observed), so each episode runs once and its return is recomposed per weight from its
    terms. Writes ``results/yardstick-contact-<id>.json`` and ``.md``."""
    kw = {"mismatch": "payload", "randomize": True, "w_contact": 1.0, "lift_force": 0.0}
    reports = {}
    for env_id in ids:
        short = env_id.split("/")[1].split("-")[0]
        t = time.perf_counter()

        def returns(e):
            base = e["return"] - e.get("reward_contact", 0.0)
            return {str(w): base + w * e.get("reward_contact", 0.0) for w in weights}

        rows = _recomposed_rows(env_id, kw, agents_dirs, seeds, n_jobs, multiple, returns)
        per_w = {str(w): _ranking(rows, str(w)) for w in weights}
        reports[env_id] = {"seeds": list(seeds), "weights": list(weights),
                           "wall_s": round(time.perf_counter() - t, 1), "policies": rows,
                           "per_weight": per_w}
        _write_report(out_dir, f"yardstick-contact-{short}", reports[env_id],
                      contact_markdown(env_id, reports[env_id]))
    return reports


def _write_report(out_dir, stem: str, rep: dict, md: str) -> None:
    """``<out_dir>/<stem>.json`` (the report) and ``.md`` (its table)."""
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    (Path(out_dir) / f"{stem}.json").write_text(json.dumps(rep, indent=1, allow_nan=False))
    (Path(out_dir) / f"{stem}.md").write_text(md)


def _recomposed_rows(env_id, kw, agents_dirs, seeds, n_jobs, multiple, returns, *,
                     extra=None, extra_key=None) -> dict:
    """Per policy (the baselines and the committed agents of ``agents_dirs``, the first
    folder current, the others superseded) over ``seeds``: the mean task cost (a failed
    episode at FAILED_TASK_COST: a failure, an incomplete cycle or an RMS error above
    ``multiple`` times the oracle's), the failed episodes, and the mean of each return
    that ``returns(episode)`` (a dict) recomposes; ``extra(episode)``'s mean as
    ``extra_key``."""
    from controllers.task import FAILED_TASK_COST, task_failure

    dirs = {"" if i == 0 else " (superseded)": d for i, d in enumerate(agents_dirs)}
    by = _episodes_by_policy(env_id, kw, dirs, seeds, n_jobs)
    oracle = by["oracle"]
    rows = {}
    for name, eps in by.items():
        cost, rets, more = [], {}, []
        for s in seeds:
            e = eps[s]
            reason = task_failure(e["failure"], e["complete"], e["rms_tracking_error"],
                                  oracle[s]["rms_tracking_error"], multiple)
            cost.append(FAILED_TASK_COST if reason else e["task_cost"])
            for key, value in returns(e).items():
                rets.setdefault(key, []).append(value)
            if extra is not None:
                more.append(extra(e))
        rows[name] = {"task_cost": float(np.mean(cost)),
                      "failed": int(sum(c >= FAILED_TASK_COST for c in cost))}
        if extra is not None:
            rows[name][extra_key] = float(np.mean(more))
        rows[name]["return"] = {k: float(np.mean(v)) for k, v in rets.items()}
    return rows


def _ranking(rows: dict, key: str) -> dict:
    """How the mean returns ``rows[policy]["return"][key]`` rank against the task cost:
    the policies above the oracle's return with a worse task cost, and Kendall's tau."""
    from scipy.stats import kendalltau

    o_ret, o_cost = rows["oracle"]["return"][key], rows["oracle"]["task_cost"]
    above = [n for n, r in rows.items() if r["return"][key] > o_ret
             and r["task_cost"] > o_cost]
    names = list(rows)
    tau = kendalltau([rows[n]["return"][key] for n in names],
                     [-rows[n]["task_cost"] for n in names]).statistic
    return {"ranked_above_oracle_but_worse": above, "kendall_tau": float(tau)}


#: lift prices F_lift [N] tried by :func:`lift_force_study`
LIFT_FORCES = (0.0, 2.0, 5.0, 10.0, 20.0, 50.0)


def lift_force_study(agents_dirs=("results/campaign-agents",
                                  "results/superseded-issue29/campaign-agents"),
                     seeds=range(3000, 3004), n_jobs=2, ids=IDS, forces=LIFT_FORCES,
                     multiple=1.5, out_dir="results"):
    """The contact term's lift price (``EnvConfig.lift_force``) against the task cost, at
    the default ``w_contact``, as :func:`contact_weight_study` does for the weight: each
    episode runs once with the price 0, and its return is recomposed per price from the
    samples of the scheduled constrained phases with the tip off its wall
    (``hold_missed``, which the price charges per step). Writes
    ``results/yardstick-lift-<id>.json`` and ``.md``."""
    from envs.config import EnvConfig

    default = EnvConfig()
    per_step = default.w_contact * default.control_period / (default.reward_time * 10.0)
    kw = {"mismatch": "payload", "randomize": True, "lift_force": 0.0}
    reports = {}
    for env_id in ids:
        short = env_id.split("/")[1].split("-")[0]
        t = time.perf_counter()

        def returns(e):
            return {str(f): e["return"] - per_step * f * e["hold_missed"] for f in forces}

        rows = _recomposed_rows(env_id, kw, agents_dirs, seeds, n_jobs, multiple, returns,
                                extra=lambda e: e["hold_missed"], extra_key="hold_missed")
        reports[env_id] = {"seeds": list(seeds), "forces": list(forces),
                           "w_contact": default.w_contact,
                           "wall_s": round(time.perf_counter() - t, 1), "policies": rows,
                           "per_force": {str(f): _ranking(rows, str(f)) for f in forces}}
        _write_report(out_dir, f"yardstick-lift-{short}", reports[env_id],
                      lift_markdown(env_id, reports[env_id]))
    return reports


def _ranking_table(label: str, keys: list[str], per: dict) -> list[str]:
    """The Markdown rows of :func:`_ranking` per setting ``keys`` (a study's header)."""
    return ["| " + label + " | " + " | ".join(keys) + " |", "|---|" + "---|" * len(keys),
            "| Kendall τ (return vs −task cost) | " + " | ".join(
                f"{per[k]['kendall_tau']:.2f}" for k in keys) + " |",
            "| policies above the oracle's return with a worse task cost | " + " | ".join(
                str(len(per[k]["ranked_above_oracle_but_worse"])) for k in keys) + " |"]


def lift_markdown(env_id: str, rep: dict) -> str:
    """The table of :func:`lift_force_study` for one id."""
    fs = [str(f) for f in rep["forces"]]
    lines = [f"# {env_id}: the contact term's lift price against the task cost", "",
             f"Seeds {rep['seeds'][0]}–{rep['seeds'][-1]}, payload in [0, 60 %] hidden, "
             f"w_contact = {rep['w_contact']}. Mean return per lift price F_lift [N]; task "
             "cost = RMS [mm] + force error [N] (a failed or incomplete episode costs "
             "1000); off: the samples of the scheduled constrained phases with the tip "
             "off its wall.", "",
             *_ranking_table("F_lift [N]", fs, rep["per_force"]), "",
             "| policy | task cost | failed | off | " + " | ".join(
                 f"return, F={f}" for f in fs) + " |", "|---|---|---|---|" + "---|" * len(fs)]
    for name, r in rep["policies"].items():
        lines.append(f"| {name} | {r['task_cost']:.1f} | {r['failed']} | "
                     f"{r['hold_missed']:.0f} | " + " | ".join(
                         f"{r['return'][f]:.0f}" for f in fs) + " |")
    lines.append("")
    return "\n".join(lines)


def contact_markdown(env_id: str, rep: dict) -> str:
    """The table of :func:`contact_weight_study` for one id."""
    ws = [str(w) for w in rep["weights"]]
    lines = [f"# {env_id}: the contact term's weight against the task cost", "",
             f"Seeds {rep['seeds'][0]}–{rep['seeds'][-1]}, payload in [0, 60 %] hidden. "
             "Mean return per weight w_contact; task cost = RMS [mm] + force error [N] "
             "(a failed episode costs 1000).", "",
             *_ranking_table("w_contact", ws, rep["per_weight"]), "",
             "| policy | task cost | failed | " + " | ".join(f"return, w={w}" for w in ws)
             + " |", "|---|---|---|" + "---|" * len(ws)]
    for name, r in rep["policies"].items():
        lines.append(f"| {name} | {r['task_cost']:.1f} | {r['failed']} | " + " | ".join(
            f"{r['return'][w]:.0f}" for w in ws) + " |")
    lines.append("")
    return "\n".join(lines)


def _fmt(x, spec=".3g"):
    return "—" if x is None else format(x, spec)


def markdown(env_id: str, rep: dict) -> str:
    from controllers.task import FAILED_TASK_COST

    """The table of one id: per policy, failed episodes by reason, task-cost IQM (failed
    episodes at the failed cost), IQM of ∫V dt, the median tracking error and its ratio
    to the oracle's."""
    lines = [f"# {env_id}: committed agents under the task metrics (issue 29)", "",
             f"Held-out seeds {rep['seeds'][0]}–{rep['seeds'][-1]} (payload in [0, 60 %], "
             f"hidden). An episode fails on a failure (e.g. transition_timeout), an "
             f"incomplete cycle, or an RMS tracking error above "
             f"{rep['tracking_multiple']}× the oracle's on the same seed. Task cost = RMS "
             f"tracking error [mm] + mean force error [N] on the scheduled constrained "
             f"phases; a failed episode costs 1000.", "",
             "| policy | failed / episodes | reasons | IQM task cost | IQM ∫V dt [J s] | "
             "median RMS error [mm] | median error / oracle's | median return |",
             "|---|---|---|---|---|---|---|---|"]
    for name, per in rep["policies"].items():
        reasons = {}
        for e in per:
            if e["failed"]:
                reasons[e["failed"]] = reasons.get(e["failed"], 0) + 1
        rs = ", ".join(f"{k} {v}" for k, v in sorted(reasons.items())) or "—"
        n_f = sum(1 for e in per if e["failed"])
        lines.append(
            f"| {name} | {n_f} / {len(per)} | {rs} | "
            f"{_fmt(_iqm([FAILED_TASK_COST if e['failed'] else e['task_cost'] for e in per]))} | "
            f"{_fmt(_iqm([e['v_cost'] for e in per]))} | "
            f"{_fmt(1e3 * float(np.median([e['rms_tracking_error'] for e in per])), '.1f')} | "
            f"{_fmt(float(np.median([e['tracking_ratio_to_oracle'] for e in per])), '.2f')} | "
            f"{_fmt(float(np.median([e['return'] for e in per])), '.0f')} |")
    lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.yardstick", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("study", choices=("deadline", "agents", "contact", "lift"))
    p.add_argument("--cycles", type=int, default=20, help="periods per episode (deadline)")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="episode seeds")
    p.add_argument("--n-jobs", type=int, default=2, help="parallel episodes")
    p.add_argument("--ids", nargs="+", default=list(IDS), help="env ids")
    a = p.parse_args(argv)
    if a.study == "deadline":
        rows = deadline_sweep(a.cycles, tuple(a.seeds or (3000, 3001)), a.n_jobs, a.ids)
        bad = 0
        for env_id, kw, seed, failure, complete, rms in rows:
            bad += failure is not None
            print(f"{env_id.split('/')[1]:20s} {str(kw.get('mismatch')):12s} "
                  f"{'oracle' if kw.get('oracle') else kw.get('expert'):14s} {seed} "
                  f"failure={failure} complete={complete} rms={1e3 * rms:.1f} mm")
        print(f"{len(rows)} episodes, {bad} failed")
        return 1 if bad else 0
    if a.study == "lift":
        for env_id, rep in lift_force_study(seeds=tuple(a.seeds or range(3000, 3004)),
                                            n_jobs=a.n_jobs, ids=a.ids).items():
            print(lift_markdown(env_id, rep))
        return 0
    if a.study == "contact":
        for env_id, rep in contact_weight_study(seeds=tuple(a.seeds or range(3000, 3004)),
                                                n_jobs=a.n_jobs, ids=a.ids).items():
            print(contact_markdown(env_id, rep))
        return 0
    reevaluate_agents(seeds=tuple(a.seeds or range(1000, 1020)), n_jobs=a.n_jobs,
                      ids=a.ids)
    return 0


def rewrite_markdown(path) -> Path:
    """``results/yardstick-<id>.md`` again from its ``.json`` (no episode rerun)."""
    path = Path(path)
    rep = json.loads(path.read_text())
    env_id = f"Complementarity/{path.stem.split('-', 1)[1]}-v0"
    out = path.with_suffix(".md")
    out.write_text(markdown(env_id, rep))
    return out


if __name__ == "__main__":
    sys.exit(main())
