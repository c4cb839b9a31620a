"""Evaluation of policies on held-out seeds under the same model mismatch.

``python -m agents.evaluate --env TwoLinkFloor --mismatch payload --randomize
--residual runs/<residual run> --torque runs/<torque run> --out results/TwoLinkFloor-payload``
compares, on the same held-out seeds:

* ``expert``: the [MB08] controller alone, with its nominal model;
* ``oracle``: the controller given the true model (what a residual can at best restore).
  Under a friction mismatch the [MB08] model has no friction to be given, so the oracle
  is the expert on the plant without the friction (the other mismatch parameters kept):
  what exact friction compensation would restore;
* ``constant_residual``: the best constant residual torque, a bias fitted on the
  training seeds (Nelder–Mead on the mean ∫V dt): the cheap baseline;
* ``residual``: a trained residual agent (``--residual RUN``);
* ``torque``: a pure-RL agent (``--torque RUN``), trained with the same budget;
* ``mb08_adaptive``, ``impedance``, ``hybrid``: the controller baselines of
  :mod:`controllers.baselines` as the expert, alone (``--experts NAME ...``); the [MB08]
  controller runs in their shadow, so they are scored on the same ∫V dt.

Per policy it reports the mean and spread over seeds of ∫V dt (``v_cost``), the return
and its reward terms, the RMS end-effector tracking error, impacts per cycle and λ[I_k],
the maximum contact force, and the failure rate. It writes ``<out>.json`` (with the
command in ``meta``), ``<out>.md`` (a Markdown table) and PNG plots (learning curves; V(t)
and the xy path of each policy on one episode). Episodes are independent jobs, run
through :func:`experiments.sweep.parallel_backend` (``--backend loky|dask|...``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

POLICIES = ("expert", "oracle", "constant_residual", "residual", "torque", "mb08_adaptive",
            "impedance", "hybrid")
#: The baselines that ``--experts`` can add (:data:`controllers.baselines.EXPERTS` but the
#: [MB08] law, which is ``expert``).
BASELINE_POLICIES = ("mb08_adaptive", "impedance", "hybrid")


# -- one episode ---------------------------------------------------------------------------
def _make_env(env_id: str, env_kwargs: dict):
    import gymnasium as gym

    import envs

    # the TimeLimit must end the episode where the env does (cycles, control_period)
    return gym.make(env_id, disable_env_checker=True,
                    max_episode_steps=envs.episode_steps(env_id, **env_kwargs), **env_kwargs)


def _projected_reference(ctl, t: float) -> np.ndarray:
    """X^nc(t) projected onto the admissible set (walls met at right angles or alone)."""
    from controllers.task import project

    return project(ctl.reference.point(t), ctl.walls)


def run_episode(env_id: str, env_kwargs: dict, seed: int, policy, *,
                record: bool = False) -> dict:
    """Roll one episode; ``policy(obs) -> action`` (``None``: zero action). Returns the
    metrics (and the V(t), xy traces with ``record``)."""
    env = _make_env(env_id, env_kwargs)
    core = env.unwrapped.core
    model = core.scenario.arm
    from sim import Model

    fk = Model(model).fk
    obs, info = env.reset(seed=seed)
    # the task as the truth has it: the reference projected on the episode's TRUE walls
    # (the nominal controller itself unless a geometry mismatch moved them); statistics
    # only, the controller keeps its own walls
    ctl = core.task_controller(0)
    from controllers.task import TaskSchedule, task_metrics

    schedule = TaskSchedule(ctl)
    gaps = None if schedule.tip_only else []  # walls on other points than the tip
    zero = np.zeros(env.action_space.shape, np.float32)
    ret, int_V, sq_err, n = 0.0, 0.0, 0.0, 0
    terms: dict[str, float] = {}
    impacts, max_force = 0, 0.0
    lams, failure = [], None
    V_t, xy, t_list = [], [], []
    ts, tips, forces = [], [], []
    int_V_task = 0.0
    done = False
    while not done:
        a = zero if policy is None else policy(obs)
        obs, r, term, trunc, info = env.step(a)
        done = term or trunc
        ret += r
        for k, v in info.items():
            if k.startswith("reward_"):
                terms[k] = terms.get(k, 0.0) + v
        int_V += info["int_V"]
        int_V_task += info["int_V_task"]
        impacts += info["impacts"]
        force = core.loop.impulse_sum[0, :core.m] / core.T
        max_force = max(max_force, float(np.max(force)))
        p = fk(core.loop.theta[0])
        e = p - schedule.target(info["t"])
        sq_err += float(e @ e)
        n += 1
        ts.append(info["t"])
        tips.append(p)
        if gaps is not None:
            gaps.append(schedule.gaps(core.loop.theta[0]))
        forces.append(np.array(info["force"], float))
        if info["transition"] is not None:
            lams.append(info["transition"]["lambda_I"])
        if term:
            failure = info["failure"]
        if record:
            V_t.append(info["V"])
            xy.append(p)
            t_list.append(info["t"])
    cycles = max(info["t"] / core.period, 1e-9)
    task = task_metrics(schedule, ts, tips, forces, t_end=core.max_steps * core.T,
                        failure=failure, gaps=gaps)
    out = {"seed": seed, "return": ret, "v_cost": int_V, "v_task_cost": int_V_task,
           "rms_tracking_error": math.sqrt(sq_err / max(n, 1)),
           "impacts_per_cycle": impacts / cycles,
           "lambda_I": lams, "max_contact_force": max_force, "failed": failure is not None,
           "failure": failure, "steps": n, "params": info["params"], **terms,
           "task_cost": task["task_cost"], "task_cost_measured": task["task_cost_measured"],
           "tracking_max": max((x for x in task["tracking_max_per_cycle"] if x is not None),
                               default=None),
           "force_error": task["force_error"], "cycles_complete": task["cycles_complete"],
           "complete": task["complete"], "hold_missed": task["hold_missed"],
           "crossings": task["crossings"]}
    if record:
        out["trace"] = {"t": t_list, "V": V_t, "xy": np.array(xy).tolist()}
    env.close()
    return out


# -- policies ------------------------------------------------------------------------------
def constant_policy(action):
    a = np.asarray(action, np.float32)
    return lambda obs: a


def fit_constant_residual(env_id: str, env_kwargs: dict, seeds, *, max_evals: int = 80):
    """The constant residual action minimising the mean ∫V dt over ``seeds`` (training
    seeds, not the held-out ones): Nelder–Mead from zero. Returns (action, cost)."""
    from scipy.optimize import minimize

    kw = dict(env_kwargs, mode="residual")

    def cost(a):
        a = np.clip(a, -1.0, 1.0)
        return float(np.mean([run_episode(env_id, kw, s, constant_policy(a))["v_cost"]
                              for s in seeds]))

    n = _make_env(env_id, kw).action_space.shape[0]
    res = minimize(cost, np.zeros(n), method="Nelder-Mead",
                   options={"maxfev": max_evals, "xatol": 1e-3, "fatol": 1e-6,
                            "initial_simplex": np.vstack([np.zeros(n), 0.3 * np.eye(n)])})
    return np.clip(res.x, -1.0, 1.0), float(res.fun)


class AgentPolicy:
    """A trained checkpoint as ``obs -> action`` (deterministic), with its normalisation.
    The checkpoint is verified (checksums, version) before anything is unpickled."""

    def __init__(self, run_dir: str | Path, checkpoint: str = "selected"):
        from stable_baselines3.common.vec_env import VecNormalize

        from agents import checkpoint as ck
        from agents.residual import ALGORITHMS

        run_dir = Path(run_dir)
        if checkpoint == "latest":
            path = ck.latest(run_dir)
        elif checkpoint == "selected":  # best on validation, else final
            path = ck.selected(run_dir)
        else:
            path = run_dir / "checkpoints" / checkpoint
        meta = ck.verify(path)
        self.config = cfg = meta["config_object"]
        cls = ALGORITHMS[cfg.mode][cfg.algo]
        self.model = cls.load(path / "model.zip", device="cpu")
        self.obs_rms = None
        if (path / "vecnormalize.pkl").exists():
            import pickle

            with open(path / "vecnormalize.pkl", "rb") as f:
                vn: VecNormalize = pickle.load(f)
            self.obs_rms, self.clip, self.eps = vn.obs_rms, vn.clip_obs, vn.epsilon
        self.meta = meta

    def env_kwargs(self) -> dict:
        return self.config.env_options()

    def __call__(self, obs):
        x = np.asarray(obs, np.float32)
        if self.obs_rms is not None:
            x = np.clip((x - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.eps),
                        -self.clip, self.clip).astype(np.float32)
        a, _ = self.model.predict(x, deterministic=True)
        return a


# -- jobs ------------------------------------------------------------------------------------
def _episode_job(env_id, env_kwargs, seed, kind, arg, record):
    import torch

    torch.set_num_threads(1)
    if kind == "run":
        policy = AgentPolicy(arg)
    elif kind == "constant":
        policy = constant_policy(arg)
    else:
        policy = None
    return run_episode(env_id, env_kwargs, seed, policy, record=record)


def _summarise(episodes: list[dict]) -> dict:
    def stat(key):
        v = np.array([e[key] for e in episodes], float)
        return float(np.mean(v)), float(np.std(v))

    out = {}
    for key in ("v_cost", "return", "rms_tracking_error", "impacts_per_cycle",
                "max_contact_force", "reward_lyapunov", "reward_failure"):
        m, s = stat(key)
        out[key], out[key + "_std"] = m, s
    lam = [x for e in episodes for x in e["lambda_I"] if x is not None]
    out["lambda_I_mean"] = float(np.mean(lam)) if lam else None
    out["lambda_I_std"] = float(np.std(lam)) if lam else None
    out["failure_rate"] = float(np.mean([e["failed"] for e in episodes]))
    # issue 29's task metrics: failed episodes (a failure, an incomplete cycle, or, once
    # judge_against_oracle has run, a tracking error above the multiple of the oracle's)
    # are counted and cost FAILED_TASK_COST in the median, never averaged away
    from controllers.task import FAILED_TASK_COST, task_failure

    task_failed = [e["task_failed"] if "task_failed" in e else
                   task_failure(e["failure"], e["complete"], e["rms_tracking_error"])
                   for e in episodes]
    costs = [FAILED_TASK_COST if f else e["task_cost"] for e, f in zip(episodes, task_failed)]
    out["task_cost_median"] = float(np.median(costs))
    out["task_failed_episodes"] = int(sum(1 for f in task_failed if f))
    reasons: dict[str, int] = {}
    for f in task_failed:
        if f:
            reasons[f] = reasons.get(f, 0) + 1
    out["task_failed_by_reason"] = reasons
    fe = [e["force_error"] for e in episodes if e.get("force_error") is not None]
    out["force_error"] = float(np.mean(fe)) if fe else None
    out["episodes"] = len(episodes)
    out["per_seed_v_cost"] = [e["v_cost"] for e in episodes]
    return out


def _without_friction(env_kwargs: dict) -> dict:
    """The mismatch option of the oracle under a friction mismatch: the same mismatch with
    μ = 0 on every wall, drawn from [0, 0] with ``randomize`` (the draws, hence the
    episodes' initial states, are those of the expert's episodes; μ = 0 is the
    frictionless step, bitwise); ``{}`` for a mismatch without friction."""
    import dataclasses

    from envs.config import mismatch_preset

    mm = mismatch_preset(env_kwargs.get("mismatch"))
    if mm is None or not mm.has_friction:
        return {}
    return {"mismatch": dataclasses.replace(mm, mu=0.0, mu_range=(0.0, 0.0))}


def evaluate(env_id: str, env_kwargs: dict, seeds, *, residual=None, torque=None,
             fit_seeds=(0, 1, 2, 3), constant=True, backend="loky", n_jobs=2,
             scheduler=None, experts=()) -> dict:
    """Every policy on ``seeds``; returns ``{policy: summary, ..., "meta": {...}}``.
    ``experts``: baselines of :data:`BASELINE_POLICIES` evaluated as the expert alone."""
    from sim.errors import ConfigError

    for name in experts:
        if name not in BASELINE_POLICIES:
            import difflib

            close = difflib.get_close_matches(str(name), BASELINE_POLICIES, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"unknown expert baseline {name!r}; choose from "
                              f"{list(BASELINE_POLICIES)}.{hint}")
    import joblib

    from experiments.sweep import parallel_backend

    base = dict(env_kwargs)
    jobs = {"expert": ("none", None, dict(base, mode="expert")),
            "oracle": ("none", None, dict(base, mode="expert", oracle=True,
                                          **_without_friction(base)))}
    for name in experts:
        jobs[name] = ("none", None, dict(base, mode="expert", expert=name))
    meta = {"env": env_id, "env_kwargs": {k: v for k, v in base.items()},
            "seeds": list(seeds), "fit_seeds": list(fit_seeds)}
    if constant:
        t = time.perf_counter()
        a, c = fit_constant_residual(env_id, dict(base), fit_seeds)
        meta["constant_residual_action"] = a.tolist()
        meta["constant_residual_fit_cost"] = c
        meta["constant_residual_fit_s"] = round(time.perf_counter() - t, 1)
        jobs["constant_residual"] = ("constant", a, dict(base, mode="residual"))
    for name, run in (("residual", residual), ("torque", torque)):
        if run is not None:
            pol = AgentPolicy(run)
            # the agent's observation options, under the evaluation's mismatch
            kw = dict(pol.env_kwargs())
            kw.update({k: base[k] for k in ("mismatch", "randomize") if k in base})
            jobs[name] = ("run", str(run), kw)
            meta[f"{name}_run"] = str(run)
            meta[f"{name}_config"] = pol.config.as_dict()
    tasks = [(name, seed, k, arg, kw) for name, (k, arg, kw) in jobs.items() for seed in seeds]
    with parallel_backend(backend, n_jobs, scheduler) as pkw:
        results = joblib.Parallel(**pkw)(
            joblib.delayed(_episode_job)(env_id, kw, seed, k, arg, seed == seeds[0])
            for name, seed, k, arg, kw in tasks)
    out, traces = {}, {}
    episodes = {name: [r for (nm, *_), r in zip(tasks, results) if nm == name]
                for name in jobs}
    judge_against_oracle(episodes)
    for name in jobs:
        eps = episodes[name]
        traces[name] = eps[0].pop("trace", None)
        for e in eps[1:]:
            e.pop("trace", None)
        out[name] = _summarise(eps)
    if "expert" in out and "oracle" in out and "residual" in out:
        gap = out["expert"]["v_cost"] - out["oracle"]["v_cost"]
        closed = out["expert"]["v_cost"] - out["residual"]["v_cost"]
        meta["gap_closed"] = closed / gap if gap > 0 else None
        if "constant_residual" in out:
            meta["residual_over_constant"] = (out["residual"]["v_cost"] /
                                              out["constant_residual"]["v_cost"])
    out["meta"] = meta
    out["_traces"] = traces
    return out


def judge_against_oracle(episodes: dict, multiple: float | None = None) -> None:
    """Mark each episode's ``task_failed`` (``None``: it did the task): its failure, an
    incomplete cycle, or an RMS tracking error above ``multiple`` (default
    :class:`controllers.task.TaskTolerances`'s, 1.5) times the oracle's on the same seed
    (when the oracle was evaluated)."""
    from controllers.task import TaskTolerances, task_failure

    k = TaskTolerances().tracking_multiple if multiple is None else multiple
    ref = {e["seed"]: e["rms_tracking_error"] for e in episodes.get("oracle", [])}
    for eps in episodes.values():
        for e in eps:
            e["task_failed"] = task_failure(e["failure"], e["complete"],
                                            e["rms_tracking_error"], ref.get(e["seed"]), k)


# -- reporting -------------------------------------------------------------------------------
def markdown(result: dict) -> str:
    cols = [("v_cost", "∫V dt [J s]", ".4g"), ("return", "return", ".2f"),
            ("rms_tracking_error", "RMS error [mm]", ".3f"),
            ("impacts_per_cycle", "impacts/cycle", ".1f"),
            ("lambda_I_mean", "λ[I_k] [s]", ".3f"),
            ("max_contact_force", "max force [N]", ".1f"), ("failure_rate", "failures", ".0%"),
            ("task_cost_median", "median task cost", ".3g"),
            ("force_error", "force error [N]", ".2f"),
            ("task_failed_episodes", "failed the task", ".0f")]
    lines = ["| policy | " + " | ".join(c[1] for c in cols) + " |",
             "|---|" + "---|" * len(cols)]
    for name in POLICIES:
        if name not in result:
            continue
        r = result[name]
        cells = []
        for key, _, fmt in cols:
            v = r.get(key)
            if v is None:
                cells.append("—")
                continue
            scale = 1e3 if key == "rms_tracking_error" else 1.0
            s = format(v * scale, fmt)
            if key + "_std" in r and key != "failure_rate":
                s += " ± " + format(r[key + "_std"] * scale, fmt)
            cells.append(s)
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    meta = result["meta"]
    if meta.get("gap_closed") is not None:
        lines.append("")
        ratio = meta.get("residual_over_constant")
        tail = (f"; residual / constant residual: {ratio:.3f}" if ratio is not None
                else " (no constant residual fitted)")
        lines.append(f"Gap closed by the residual agent (expert → oracle, mean ∫V dt): "
                     f"{100 * meta['gap_closed']:.1f} %{tail}.")
    return "\n".join(lines) + "\n"


def plots(result: dict, out_prefix: Path, runs: dict) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, ax = plt.subplots(figsize=(6, 4))
    drew = False
    for name, run in runs.items():
        csv = Path(run) / "logs" / "progress.csv" if run else None
        if csv is None or not csv.exists():
            continue
        import csv as csvmod

        with open(csv) as f:
            rows = list(csvmod.DictReader(f))
        xs = [float(r["time/total_timesteps"]) for r in rows if r.get("rollout/ep_rew_mean")]
        ys = [float(r["rollout/ep_rew_mean"]) for r in rows if r.get("rollout/ep_rew_mean")]
        if xs:
            ax.plot(xs, ys, label=name)
            drew = True
    for name in ("expert", "oracle"):
        if name in result:
            ax.axhline(result[name]["return"], ls="--", lw=1, label=f"{name} (eval)",
                       color="k" if name == "expert" else "g")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode return")
    ax.set_title("learning curves")
    if drew or "expert" in result:
        ax.legend()
    p = out_prefix.with_name(out_prefix.name + "-learning.png")
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    traces = result.get("_traces", {})
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for name, tr in traces.items():
        if not tr:
            continue
        a1.semilogy(tr["t"], np.maximum(tr["V"], 1e-12), label=name, lw=1)
        xy = np.array(tr["xy"])
        a2.plot(xy[:, 0], xy[:, 1], label=name, lw=1)
    a1.set_xlabel("t [s]")
    a1.set_ylabel("V [J]")
    a1.set_title("V(t), first held-out seed")
    a1.legend(fontsize=8)
    a2.set_aspect("equal")
    a2.axhline(0.0, color="k", lw=0.8)
    a2.set_xlabel("x [m]")
    a2.set_ylabel("y [m]")
    a2.set_title("end-effector path")
    a2.legend(fontsize=8)
    p = out_prefix.with_name(out_prefix.name + "-episode.png")
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def main(argv=None) -> int:
    from agents.config import TrainConfigError, parse_env_kwargs, resolve_env_id

    ap = argparse.ArgumentParser(prog="python -m agents.evaluate",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="TwoLinkFloor", help="env id or short name")
    ap.add_argument("--mismatch", default=None, help="mismatch preset (as in training)")
    ap.add_argument("--randomize", action=argparse.BooleanOptionalAction, default=False,
                    help="draw the mismatch parameters per episode")
    ap.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY=VALUE",
                    help="further env options of the expert/oracle/constant runs")
    ap.add_argument("--residual", default=None, help="run folder of a residual agent")
    ap.add_argument("--torque", default=None, help="run folder of a pure-RL agent")
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(1000, 1010)),
                    help="held-out evaluation seeds")
    ap.add_argument("--fit-seeds", type=int, nargs="+", default=[0, 1, 2, 3],
                    help="training seeds on which the constant residual is fitted")
    ap.add_argument("--experts", nargs="*", default=[], metavar="NAME",
                    help=f"controller baselines to evaluate as the expert alone "
                         f"({', '.join(BASELINE_POLICIES)})")
    ap.add_argument("--constant", action=argparse.BooleanOptionalAction, default=True,
                    help="fit and evaluate the best constant residual")
    ap.add_argument("--out", default="results/evaluation",
                    help="output prefix: writes <out>.json, <out>.md and <out>-*.png")
    ap.add_argument("--json", action="store_true", help="print the JSON result")
    ap.add_argument("--backend", default="loky", help="joblib backend (loky, dask, ...)")
    ap.add_argument("--scheduler", default=None, help="dask scheduler address")
    ap.add_argument("--n-jobs", type=int, default=2, help="parallel episodes")
    args = ap.parse_args(argv)
    from agents.checkpoint import CheckpointError
    from experiments.sweep import SweepError
    from sim.errors import ConfigError

    try:
        env_id = resolve_env_id(args.env)
        kw = parse_env_kwargs(args.env_kwargs)
        kw.update(mismatch=args.mismatch, randomize=args.randomize)
        if args.residual or args.torque:
            from agents import _require_sb3

            _require_sb3()
        t = time.perf_counter()
        result = evaluate(env_id, kw, args.seeds, residual=args.residual, torque=args.torque,
                          fit_seeds=args.fit_seeds, constant=args.constant,
                          backend=args.backend, n_jobs=args.n_jobs, scheduler=args.scheduler,
                          experts=tuple(args.experts))
    except (TrainConfigError, CheckpointError, ConfigError, SweepError, ImportError) as exc:
        print(f"{ap.prog}: error: {exc}", file=sys.stderr)
        return 2
    from agents.checkpoint import git_revision, package_version

    result["meta"].update(command="python -m agents.evaluate " + " ".join(
        argv if argv is not None else sys.argv[1:]), wall_s=round(time.perf_counter() - t, 1),
        git_revision=git_revision(), package_version=package_version())
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    pngs = plots(result, out, {"residual": args.residual, "torque": args.torque})
    result.pop("_traces", None)
    out.with_suffix(".json").write_text(json.dumps(result, indent=1, default=float))
    out.with_suffix(".md").write_text(markdown(result))
    if args.json:
        print(json.dumps(result, default=float))
    else:
        print(markdown(result))
        print(f"wrote {out.with_suffix('.json')}, {out.with_suffix('.md')}, "
              f"{', '.join(str(p) for p in pngs)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
