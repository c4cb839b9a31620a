"""Issue 31: how much a mislocated wall costs [MB08], and what is left to learn.

``python -m experiments.geometry headroom`` measures the headroom of the ``geometry``
mismatch (docs/geometry.md) on the task cost (:mod:`controllers.task`): the [MB08]
expert ``mb08``, the adaptive law ``mb08_adaptive`` and the oracle (the [MB08] law given
the true walls and the true model), alone, on held-out seeds (3000-3007), on every id:

* at the preset's defaults (``mismatch="geometry", randomize=True``: each wall's offset
  uniform in ±δ and tilt uniform in ±α, drawn per episode), and at the combined mismatch
  ``geometry_all`` (:data:`envs.config.GEOMETRY_ALL`: geometry + payload + friction,
  randomised; the oracle there is given the true
  walls and masses, not the friction, as :func:`agents.evaluate._without_friction`);
* on a grid of fixed offsets δ (every wall moved by δ, not tilted) and fixed tilts α
  (every wall turned by α about its point nearest the circle's centre, not moved).

It writes ``results/geometry-headroom.json`` and ``.md`` (per id, condition and
controller: the geometric mean, median and mean of the task cost over the seeds, failed
episodes (a failure: divergence, transition_timeout, ...) and incomplete ones (a cycle
whose contact, hold or detachment was missed: task cost 1000)), and
``results/geometry-headroom.png``: the geometric mean of the task cost against the offset
and against the tilt, per controller and id. No training.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

IDS = ("Complementarity/TwoLinkFloor-v0", "Complementarity/TwoLinkCorner-v0",
       "Complementarity/ThreeLinkCorner-v0")
CONTROLLERS = ("mb08", "mb08_adaptive", "oracle")
SEEDS = tuple(range(3000, 3008))
#: the grid of fixed offsets [m] and tilts [rad]
OFFSETS = (-0.020, -0.010, -0.005, -0.003, 0.0, 0.003, 0.005, 0.010, 0.020)
TILTS = tuple(math.radians(a) for a in (-10.0, -6.0, -3.0, 0.0, 3.0, 6.0, 10.0))
#: the randomised ranges (δ [m], α [rad]) measured besides the preset's defaults: the
#: candidates for raised ranges
WIDE_RANGES = ((0.02, math.radians(6.0)), (0.01, math.radians(10.0)),
               (0.02, math.radians(10.0)), (0.03, math.radians(10.0)))
#: the issue's criterion: the preset shows nothing if mb08_adaptive is within this
#: multiple of the oracle's task cost (geometric mean) at the defaults
HEADROOM_MULTIPLE = 1.5


def _controller_kwargs(name: str, mismatch) -> dict:
    """The env options of controller ``name`` alone under ``mismatch``."""
    from agents.evaluate import _without_friction

    kw = dict(mode="expert", mismatch=mismatch)
    if name == "oracle":
        kw.update(oracle=True, **_without_friction(kw))
    elif name != "mb08":
        kw["expert"] = name
    return kw


def conditions(offsets=OFFSETS, tilts=TILTS) -> list[tuple[str, str, float, float, dict]]:
    """``[(label, kind, offset, tilt, env options), ...]``: the defaults, the combined
    preset, then the fixed offsets and tilts (the point 0, 0 once, in the offsets)."""
    from envs.config import GEOMETRY_ALL, MISMATCH_PRESETS

    geo = MISMATCH_PRESETS["geometry"]
    out = [("defaults", "random", geo.wall_offset_range, geo.wall_tilt_range,
            dict(mismatch="geometry", randomize=True)),
           ("geometry_all", "random", geo.wall_offset_range, geo.wall_tilt_range,
            dict(mismatch=GEOMETRY_ALL, randomize=True))]
    for d, a in WIDE_RANGES:
        mm = dataclasses.replace(geo, wall_offset_range=d, wall_tilt_range=a)
        out.append((f"random ±{1e3 * d:.0f} mm, ±{math.degrees(a):.0f} deg", "random", d, a,
                    dict(mismatch=mm, randomize=True)))
    for d in offsets:
        mm = dataclasses.replace(geo, wall_offset=float(d), wall_tilt=0.0)
        out.append((f"offset {1e3 * d:+.0f} mm", "offset", float(d), 0.0, dict(mismatch=mm)))
    for a in tilts:
        if a == 0.0:
            continue
        mm = dataclasses.replace(geo, wall_offset=0.0, wall_tilt=float(a))
        out.append((f"tilt {math.degrees(a):+.0f} deg", "tilt", 0.0, float(a),
                    dict(mismatch=mm)))
    return out


def _episode(env_id, kw, seed):
    from agents.evaluate import run_episode

    try:
        r = run_episode(env_id, kw, seed, None)
    except Exception as exc:  # a case the task refuses (e.g. a wall tilted out of reach)
        return {"task_cost": 1000.0, "task_cost_measured": 1000.0, "complete": False,
                "failure": f"error: {type(exc).__name__}: {exc}"[:300],
                "rms_tracking_error": None, "force_error": None}
    return {k: r[k] for k in ("task_cost", "task_cost_measured", "complete", "failure",
                              "rms_tracking_error", "force_error")}


def _summary(eps: list[dict]) -> dict:
    cost = np.array([e["task_cost"] for e in eps], float)
    failed = sum(e["failure"] is not None for e in eps)
    incomplete = sum(e["failure"] is None and not e["complete"] for e in eps)
    ok = [e["task_cost_measured"] for e in eps if e["complete"]]
    return {"task_cost_gmean": float(np.exp(np.mean(np.log(cost)))),
            "task_cost_median": float(np.median(cost)),
            "task_cost_mean": float(np.mean(cost)),
            "task_cost_measured_mean_complete": float(np.mean(ok)) if ok else None,
            "failed": int(failed), "incomplete": int(incomplete), "episodes": len(eps),
            "per_seed": [float(x) for x in cost],
            "failures": sorted({e["failure"] for e in eps if e["failure"]})}


def headroom(ids=IDS, seeds=SEEDS, controllers=CONTROLLERS, n_jobs=2, offsets=OFFSETS,
             tilts=TILTS) -> dict:
    """Every (id, condition, controller, seed) episode, summarised per (id, condition,
    controller)."""
    import joblib

    conds = conditions(offsets, tilts)
    cases = [(env_id, ci, name, seed) for env_id in ids for ci in range(len(conds))
             for name in controllers for seed in seeds]
    t = time.perf_counter()
    res = joblib.Parallel(n_jobs=n_jobs)(
        joblib.delayed(_episode)(env_id, _controller_kwargs(name, conds[ci][4]["mismatch"])
                                 | {k: v for k, v in conds[ci][4].items()
                                    if k != "mismatch"}, seed)
        for env_id, ci, name, seed in cases)
    out = {"meta": {"seeds": list(seeds), "controllers": list(controllers),
                    "offsets_m": list(offsets), "tilts_rad": list(tilts),
                    "wall_time_s": round(time.perf_counter() - t, 1),
                    "command": "python -m experiments.geometry headroom"},
           "ids": _rows(ids, conds, controllers, [k[:3] for k in cases], res)}
    return out


def _rows(ids, conds, names, keys, res) -> dict:
    """``{id: [row per condition]}``, each row the :func:`_summary` of every name's
    episodes; ``keys[j] = (id, condition index, name)`` of episode ``res[j]``. A name with
    no episode in a row (a group without runs on that id) is left out of it."""
    out = {}
    for env_id in ids:
        rows = []
        for ci, (label, kind, d, a, _) in enumerate(conds):
            row = {"condition": label, "kind": kind, "offset_m": d, "tilt_rad": a}
            for name in names:
                eps = [r for (e, c, nm), r in zip(keys, res, strict=True)
                       if e == env_id and c == ci and nm == name]
                if eps:
                    row[name] = _summary(eps)
            rows.append(row)
        out[env_id] = rows
    return out


#: the residual groups of the geometry campaign whose agents :func:`curves` evaluates
CURVE_GROUPS = ("residual", "residual_adaptive")
CURVE_SEEDS = tuple(range(3000, 3004))


def campaign_runs(runs_dir, env_id: str, groups=CURVE_GROUPS) -> dict[str, list[Path]]:
    """``{group: [run dir, ...]}``: the finished runs of ``env_id`` in a campaign's runs
    folder (``<short id>-<group>-s<seed>``, with a ``summary.json`` that says finished)."""
    from agents.campaign import short_name

    runs_dir = Path(runs_dir)
    out = {}
    for g in groups:
        found = []
        for d in sorted(runs_dir.glob(f"{short_name(env_id)}-{g}-s*")):
            summary = d / "summary.json"
            if summary.exists() and json.loads(summary.read_text()).get("status") == "finished":
                found.append(d)
        if found:
            out[g] = found
    return out


def curves(runs_dir, ids=IDS, seeds=CURVE_SEEDS, controllers=CONTROLLERS,
           groups=CURVE_GROUPS, n_jobs=2, offsets=OFFSETS, tilts=TILTS) -> dict:
    """The task cost against a fixed wall offset and a fixed tilt (issue 31, part 4): the
    controllers alone and the trained agents of ``groups`` (every finished run of the
    campaign folder ``runs_dir``; a group's cell pools its runs × seeds). Same report
    layout as :func:`headroom` (so :func:`markdown` and :func:`figure` draw it)."""
    import joblib

    from agents.evaluate import AgentPolicy, _episode_job

    conds = [c for c in conditions(offsets, tilts) if c[1] in ("offset", "tilt")]
    jobs, keys = [], []
    names = list(controllers)
    runs_of = {}
    for env_id in ids:
        runs_of[env_id] = campaign_runs(runs_dir, env_id, groups)
        # each run's env options, read once (AgentPolicy verifies and loads the checkpoint)
        options = {run: AgentPolicy(run).env_kwargs() for runs in runs_of[env_id].values()
                   for run in runs}
        for ci, cond in enumerate(conds):
            extra = {k: v for k, v in cond[4].items() if k != "mismatch"}
            for name in controllers:
                kw = _controller_kwargs(name, cond[4]["mismatch"]) | extra
                for seed in seeds:
                    jobs.append((env_id, kw, seed, "expert", None))
                    keys.append((env_id, ci, name))
            for g, runs in runs_of[env_id].items():
                for run in runs:
                    kw = dict(options[run], mismatch=cond[4]["mismatch"], randomize=False)
                    for seed in seeds:
                        jobs.append((env_id, kw, seed, "run", str(run)))
                        keys.append((env_id, ci, g))
    for env_id in ids:
        for g in runs_of[env_id]:
            if g not in names:
                names.append(g)
    t = time.perf_counter()
    res = joblib.Parallel(n_jobs=n_jobs)(
        joblib.delayed(_episode_job)(env_id, kw, seed, kind, arg, False)
        for env_id, kw, seed, kind, arg in jobs)
    out = {"meta": {"seeds": list(seeds), "controllers": names,
                    "runs": {e: {g: [str(r) for r in rs] for g, rs in runs_of[e].items()}
                             for e in ids},
                    "offsets_m": list(offsets), "tilts_rad": list(tilts),
                    "wall_time_s": round(time.perf_counter() - t, 1),
                    "command": f"python -m experiments.geometry curves --runs {runs_dir}"},
           "ids": _rows(ids, conds, names, keys, res)}
    return out


def verdict(rep: dict) -> dict:
    """Per id: mb08_adaptive's geometric-mean task cost at the defaults over the oracle's,
    and whether it is within :data:`HEADROOM_MULTIPLE` (then the preset shows nothing)."""
    out = {}
    for env_id, rows in rep["ids"].items():
        row = next((r for r in rows if r["condition"] == "defaults"), None)
        if row is None or "mb08_adaptive" not in row or "oracle" not in row:
            continue
        ratio = row["mb08_adaptive"]["task_cost_gmean"] / row["oracle"]["task_cost_gmean"]
        out[env_id] = {"adaptive_over_oracle": ratio,
                       "within_multiple": bool(ratio <= HEADROOM_MULTIPLE)}
    return out


def markdown(rep: dict) -> str:
    ctrls = rep["meta"]["controllers"]
    seeds = rep["meta"]["seeds"]
    agents = "runs" in rep["meta"]
    title = ("Task cost against the wall's offset and tilt: the controllers and the trained "
             "residual agents" if agents else
             "Geometry headroom: task cost of the controllers alone")
    pooled = (" (a group of trained agents: over its runs × seeds; runs in the JSON's "
              "meta)" if agents else "")
    presets = ("" if agents else
               " `defaults`: the preset `geometry`, randomised (offset ±δ, tilt ±α per "
               "wall); `geometry_all`: `envs.config.GEOMETRY_ALL`, with the payload and "
               "friction too.")
    lines = [f"# {title} (issue 31)", "",
             f"`{rep['meta']['command']}`; seeds {seeds[0]}-{seeds[-1]}; per cell the "
             f"geometric mean of the task cost over the seeds{pooled} (RMS tracking error "
             f"[mm] + mean force error [N]; a failed or incomplete episode costs 1000), then "
             f"(failed / incomplete) episodes when any.{presets} Offsets > 0 "
             f"move every wall into the admissible side (contact earlier), tilts turn every "
             f"wall's normal counter-clockwise.", ""]
    for env_id, rows in rep["ids"].items():
        lines += [f"## {env_id.split('/')[-1].removesuffix('-v0')}", "",
                  "| condition | " + " | ".join(ctrls) + " |",
                  "|---|" + "---|" * len(ctrls)]
        for r in rows:
            cells = []
            for c in ctrls:
                s = r.get(c)
                if s is None:  # no finished run of this group on this id
                    cells.append("—")
                    continue
                bad = (f" ({s['failed']} / {s['incomplete']})"
                       if s["failed"] or s["incomplete"] else "")
                cells.append(f"{s['task_cost_gmean']:.3g}{bad}")
            lines.append(f"| {r['condition']} | " + " | ".join(cells) + " |")
        lines.append("")
    v = verdict(rep)
    if v:
        lines += ["## mb08_adaptive against the oracle at the defaults", "",
                  "| id | adaptive / oracle (geometric mean) | within 1.5x |", "|---|---|---|"]
        for env_id, x in v.items():
            lines.append(f"| {env_id.split('/')[-1].removesuffix('-v0')} | "
                         f"{x['adaptive_over_oracle']:.2f} | {x['within_multiple']} |")
        lines.append("")
    lines.append(f"Wall time {rep['meta']['wall_time_s']} s.")
    return "\n".join(lines) + "\n"


def figure(rep: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ids = list(rep["ids"])
    ctrls = rep["meta"]["controllers"]
    fig, axes = plt.subplots(len(ids), 2, figsize=(10, 3.2 * len(ids)), squeeze=False)
    for row, env_id in zip(axes, ids):
        rows = rep["ids"][env_id]
        for ax, kind, scale, unit in ((row[0], "offset", 1e3, "wall offset δ [mm]"),
                                      (row[1], "tilt", 180 / math.pi, "wall tilt α [deg]")):
            pts = [r for r in rows if r["kind"] == kind
                   or (kind == "tilt" and r["kind"] == "offset" and r["offset_m"] == 0.0)]
            key = "offset_m" if kind == "offset" else "tilt_rad"
            pts.sort(key=lambda r: r[key])
            for c in ctrls:
                x = [scale * r[key] for r in pts if c in r]
                y = [r[c]["task_cost_gmean"] for r in pts if c in r]
                if not x:
                    continue
                ax.plot(x, y, "o-", label=c)
            ax.set_yscale("log")
            ax.set_xlabel(unit)
            ax.set_ylabel("task cost (geometric mean)")
            ax.set_title(env_id.split("/")[-1].removesuffix("-v0"))
            ax.grid(True, which="both", alpha=0.3)
        row[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


#: the offsets of :func:`phase_study` per scenario [m]: for the floor, beyond the designed
#: depth (0.03-0.05 m), within it, none, and a floor raised above the reference's
#: psi-level at tau0 (0.01 m); for the corner, both walls moved
PHASE_OFFSETS = {"floor": (-0.06, -0.04, -0.02, 0.0, 0.005, 0.02, 0.03),
                 "corner": (-0.005, 0.0, 0.005)}


def phase_study(offsets=PHASE_OFFSETS, duration=20.0) -> list[dict]:
    """The [MB08] phase machine on a scenario (from its own initial state) whose true
    walls are all moved by each offset: per transition I_k, tau0, t0, t_f, whether t0 was
    a contact that began without an impact, the impacts, the depth of q_d* and
    lambda[I_k]; or the failure (a transition_timeout names its phase and deadline)."""
    from controllers.closed_loop import (TrackingController, TransitionTimeoutError,
                                         run_closed_loop)
    from controllers.phases import Phase
    from controllers.scenarios import get_scenario

    out = []
    for name, values in offsets.items():
        sc = get_scenario(name)
        ctl = TrackingController(sc.arm, sc.walls, sc.reference, sc.controller)
        theta0 = sc.theta0 if sc.theta0 is not None else ctl.initial_state_on_reference(
            sc.offset)
        for d in values:
            failure = None
            try:
                res = run_closed_loop(ctl, sc.sim, theta0, duration=duration,
                                      plant_walls=tuple(w.displaced(d) for w in sc.walls))
            except TransitionTimeoutError as exc:
                res = exc.result
                st = res.final_state[0]
                failure = (f"transition_timeout: still {Phase(int(st['phase'])).name} at "
                           f"the deadline {float(st['t_deadline']):.3f} s")
            impacts_free = int(np.sum(res.trace.impact[res.trace.phase == Phase.FREE]))
            for c in res.cycle_table():
                for r in c["transitions"]:
                    out.append({"scenario": name, "offset_m": d, "cycle": c["cycle"],
                                "walls": " + ".join(r["walls"]), "tau0": r["tau0"],
                                "t0": r["t0"], "t_f": r["t_f"],
                                "t0_by_contact": r["t0_by_contact"],
                                "n_impacts": r["n_impacts"], "depth": r["depth"],
                                "lambda_I": r["lambda_I"],
                                "impacts_in_free_motion": impacts_free, "failure": failure})
    return out


def phase_markdown(rows) -> str:
    def f(x, spec=".3f"):
        return "—" if x is None else format(x, spec)

    lines = ["# The [MB08] phase machine on moved walls (issue 31)", "",
             "`python -m experiments.geometry phases`: each scenario from its own initial "
             "state, 20 s, every true wall moved by the offset along its normal (> 0: into "
             "the admissible side), the controller's walls nominal. Impacts in FREE: impacts "
             "in free motion over the run (contact earlier than planned).", "",
             "| scenario | offset [mm] | cycle | walls | τ0 [s] | t0 [s] | t_f [s] | t0 by "
             "contact | impacts | depth [m] | λ[I_k] [s] | impacts in FREE | failure |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scenario']} | {1e3 * r['offset_m']:+.0f} | {r['cycle']} | "
                     f"{r['walls']} | {f(r['tau0'])} | {f(r['t0'])} | {f(r['t_f'])} | "
                     f"{r['t0_by_contact']} | {r['n_impacts']} | {f(r['depth'])} | "
                     f"{f(r['lambda_I'])} | {r['impacts_in_free_motion']} | "
                     f"{r['failure'] or ''} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.geometry", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="study", required=True)
    h = sub.add_parser("headroom", help="mb08, mb08_adaptive and the oracle on the task "
                                        "cost across wall offsets and tilts")
    h.add_argument("--ids", nargs="+", default=list(IDS), help="env ids")
    h.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS),
                   help="held-out seeds")
    h.add_argument("--n-jobs", type=int, default=2, help="parallel episodes")
    h.add_argument("--out", default="results/geometry-headroom",
                   help="output prefix (.json, .md, .png)")
    ph = sub.add_parser("phases", help="the [MB08] phase machine on a floor moved by "
                                       "each offset (closed loop, no env)")
    ph.add_argument("--out", default="results/geometry-phases.md", help="output file")
    cv = sub.add_parser("curves", help="the controllers and a campaign's trained residual "
                                       "agents against a fixed wall offset and tilt")
    cv.add_argument("--runs", default="campaigns/geometry/runs",
                    help="the campaign's runs folder (agents/campaigns/geometry.yml's out)")
    cv.add_argument("--ids", nargs="+", default=list(IDS), help="env ids or short names")
    cv.add_argument("--groups", nargs="+", default=list(CURVE_GROUPS),
                    help="campaign groups whose runs are evaluated")
    cv.add_argument("--seeds", type=int, nargs="+", default=list(CURVE_SEEDS),
                    help="held-out seeds")
    cv.add_argument("--n-jobs", type=int, default=2, help="parallel episodes")
    cv.add_argument("--out", default="results/geometry/curves",
                    help="output prefix (.json, .md, .png)")
    a = p.parse_args(argv)
    if a.study == "curves":
        from agents.config import resolve_env_id

        if not Path(a.runs).is_dir():
            raise SystemExit(f"--runs: {a.runs} is not a folder; give the campaign's runs "
                             f"folder (python -m agents.campaign --config "
                             f"agents/campaigns/geometry.yml writes campaigns/geometry/runs)")
        rep = curves(a.runs, ids=tuple(resolve_env_id(i) for i in a.ids),
                     seeds=tuple(a.seeds), groups=tuple(a.groups), n_jobs=a.n_jobs)
        return _write_report(rep, Path(a.out))
    if a.study == "phases":
        text = phase_markdown(phase_study())
        Path(a.out).write_text(text)
        print(text)
        return 0
    rep = headroom(ids=tuple(a.ids), seeds=tuple(a.seeds), n_jobs=a.n_jobs)
    rep["verdict"] = verdict(rep)
    return _write_report(rep, Path(a.out))


def _write_report(rep: dict, out: Path) -> int:
    """``out``.json, .md (printed too) and .png of a headroom or curves report."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(rep, indent=1) + "\n")
    text = markdown(rep)
    out.with_suffix(".md").write_text(text)
    figure(rep, out.with_suffix(".png"))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
