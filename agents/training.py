"""Training of residual (and pure-RL) agents: the logic behind ``train.py``.

``python train.py --env TwoLinkFloor --algo ppo --mode residual --mismatch payload
--randomize --timesteps 500000`` trains on the native vector env (one compiled call per
step for all ``--n-envs``), logs to TensorBoard and CSV in the run folder, checkpoints at
intervals and at the end (and on Ctrl-C), and resumes with ``--resume``. Several
``--seed`` values are independent jobs, run through the sweep machinery of
:mod:`experiments.sweep` (``--backend loky|dask|...``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

from agents import _require_sb3
from agents.config import (ALGOS, LR_SCHEDULES, MODES, VALIDATION_METRICS, TrainConfig,
                           TrainConfigError, parse_env_kwargs)


def run_dir_of(cfg: TrainConfig) -> Path:
    return Path(cfg.out_dir) / cfg.run_name


def make_training_env(cfg: TrainConfig, *, seed: int | None = None):
    """The SB3 vector env of a run (VecMonitor, then VecNormalize on observations)."""
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.sb3_vec_env import make_sb3_vec_env

    vec = make_sb3_vec_env(cfg.env_id, cfg.n_envs, seed=cfg.seed if seed is None else seed,
                           **cfg.env_options())
    if cfg.normalize_obs or cfg.normalize_reward:
        return VecNormalize(vec, norm_obs=cfg.normalize_obs, norm_reward=cfg.normalize_reward,
                            clip_obs=10.0, gamma=dict(cfg.hyperparams).get("gamma", 0.99))
    return vec


def build_model(cfg: TrainConfig, env):
    """A fresh SB3 model for ``cfg``; in residual mode it outputs exactly zero."""
    from agents.residual import ALGORITHMS, algorithm_kwargs, zero_residual

    n_actions = int(env.action_space.shape[0])
    kw = algorithm_kwargs(cfg.algo, cfg.mode, n_actions, dict(cfg.hyperparams))
    cls = ALGORITHMS[cfg.mode][cfg.algo]
    lr = cfg.learning_rate
    if cfg.lr_schedule == "linear":
        from stable_baselines3.common.utils import LinearSchedule

        lr = LinearSchedule(cfg.learning_rate, 0.0, 1.0)  # of SB3's progress_remaining
    model = cls("MlpPolicy", env, learning_rate=lr, seed=cfg.seed,
                device="cpu", verbose=0, **kw)
    if cfg.mode == "residual":
        zero_residual(model)
    return model


def run_status(cfg: TrainConfig) -> str:
    """``"finished"`` (a ``summary.json``: never retrained), ``"partial"`` (a checkpoint and
    no summary: resume it), or ``"new"`` (nothing to lose: start it)."""
    from agents import checkpoint as ck

    run_dir = run_dir_of(cfg)
    if (run_dir / "summary.json").exists():
        return "finished"
    if (run_dir / "checkpoints" / ck.LATEST).exists():
        return "partial"
    return "new"


def _keep_progress_csv(run_dir: Path) -> None:
    """SB3's CSV logger truncates ``logs/progress.csv``: on a resume, move the earlier
    session's file aside as ``logs/progress.<k>.csv`` (k = 0, 1, ...) so that no learning
    curve is lost (:func:`learning_curve` joins them)."""
    logs = run_dir / "logs"
    cur = logs / "progress.csv"
    if cur.exists() and cur.stat().st_size > 0:
        k = len(list(logs.glob("progress.*.csv")))
        cur.rename(logs / f"progress.{k}.csv")


def learning_curve(run_dir: str | Path, key: str = "rollout/ep_rew_mean"
                   ) -> tuple[list[float], list[float]]:
    """``(env steps, key)`` of a run over all its sessions: the rows of an interrupted
    session past the checkpoint its successor resumed from are dropped (they were redone)."""
    import csv

    logs = Path(run_dir) / "logs"
    parts = sorted(logs.glob("progress.*.csv"), key=lambda p: int(p.suffixes[0][1:]))
    if (logs / "progress.csv").exists():
        parts.append(logs / "progress.csv")
    sessions = []
    for path in parts:
        with open(path) as f:
            rows = [(float(r["time/total_timesteps"]), float(r[key]))
                    for r in csv.DictReader(f) if r.get(key) and r.get("time/total_timesteps")]
        sessions.append(rows)
    xs: list[float] = []
    ys: list[float] = []
    for i, rows in enumerate(sessions):
        nxt = next((s[0][0] for s in sessions[i + 1:] if s), None)
        for x, y in rows:
            if nxt is None or x < nxt:
                xs.append(x)
                ys.append(y)
    return xs, ys


def _vecnorm_of(env):
    from stable_baselines3.common.vec_env import VecNormalize

    return env if isinstance(env, VecNormalize) else None


#: the columns of ``<run>/validation.csv``: the mean return and task cost (failed or
#: incomplete episodes at FAILED_TASK_COST; and as measured), the episodes that completed
#: the task, and the selection's score (TrainConfig.validation_metric)
VALIDATION_HEADER = ("step,mean_return,mean_task_cost,mean_task_cost_measured,"
                     "episodes_complete,score")


def validation_oracle_options(cfg: TrainConfig) -> dict:
    """The env options of the oracle that ``validation_metric="task_oracle"`` measures
    against: the run's own options (its mismatch, its observation), ``mode="expert"`` and
    ``oracle=True``, with the [MB08] law as the expert whatever the run's expert (a
    residual on ``mb08_adaptive`` is judged against the same oracle as the campaign's
    report, :func:`agents.campaign.eval_stage`'s baseline row)."""
    kw = dict(cfg.env_options(), mode="expert", oracle=True)
    kw.pop("expert", None)
    kw.pop("expert_config", None)
    return kw


def validation_task_cost(episode: dict, oracle_rms: float | None = None) -> float:
    """One validation episode's task cost (:func:`agents.evaluate.run_episode`'s
    ``task_cost``, ``FAILED_TASK_COST`` on a failure or an incomplete cycle); with the
    oracle's RMS tracking error on the same seed (``validation_metric="task_oracle"``),
    also ``FAILED_TASK_COST`` if the episode's exceeds ``tracking_multiple`` times it,
    :func:`controllers.task.task_failure`'s rule, the campaign's."""
    from controllers.task import FAILED_TASK_COST, task_failure

    if task_failure(episode["failure"], episode["complete"],
                    episode["rms_tracking_error"], oracle_rms) is not None:
        return FAILED_TASK_COST
    return float(episode["task_cost"])


class Validation:
    """Model selection on validation seeds (``TrainConfig.validation_seeds``): the score
    (``TrainConfig.validation_metric``) of deterministic episodes of the live policy,
    with the observation statistics of the moment frozen; the best so far is saved as
    the checkpoint ``best`` (which ``latest.json`` does not name: a resumed run continues
    from its newest). Every score is a row of ``<run>/validation.csv``. A resumed run
    reads the best from its ``best`` checkpoint."""

    def __init__(self, cfg: TrainConfig, run_dir: Path, vecnorm, extra):
        from agents import checkpoint as ck

        self.cfg, self.run_dir, self.vecnorm, self.extra = cfg, run_dir, vecnorm, extra
        self.csv = run_dir / "validation.csv"
        self.best, self.best_step, self.last_step = -float("inf"), None, None
        best = run_dir / "checkpoints" / ck.BEST / "meta.json"
        if best.exists():
            meta = json.loads(best.read_text())
            self.best = float(meta["validation_score"])
            self.best_step = int(meta["num_timesteps"])
        self.next_at = cfg.validate_every
        self.oracle_rms = (self._oracle_rms() if cfg.validation_metric == "task_oracle"
                           else None)

    def _oracle_rms(self) -> dict:
        """The oracle's RMS tracking error on each validation seed (``task_oracle``): the
        campaign's oracle (the expert given the true model, :mod:`agents.campaign`) under
        the run's env options. Computed once; a resumed run reads
        ``<run>/validation_oracle.json`` if it holds the same seeds and options."""
        from agents.evaluate import run_episode

        path = self.run_dir / "validation_oracle.json"
        kw = validation_oracle_options(self.cfg)
        spec = {"env_id": self.cfg.env_id, "env": {k: kw[k] for k in sorted(kw)},
                "seeds": list(self.cfg.validation_seeds)}
        if path.exists():
            stored = json.loads(path.read_text())
            if stored.get("spec") == json.loads(json.dumps(spec)):
                return {int(s): float(v) for s, v in stored["rms"].items()}
        rms = {}
        for s in self.cfg.validation_seeds:
            e = run_episode(self.cfg.env_id, kw, s, None)
            if not math.isfinite(e["rms_tracking_error"]) or e["failure"]:
                raise TrainConfigError(
                    f"validation_metric='task_oracle': the oracle's own episode on "
                    f"validation seed {s} failed ({e['failure']!r}, RMS "
                    f"{e['rms_tracking_error']!r}), so it cannot be the reference. Choose "
                    f"other validation_seeds, or validation_metric='task'.")
            rms[s] = float(e["rms_tracking_error"])
        path.write_text(json.dumps({"spec": spec, "rms": {str(k): v for k, v in
                                                          rms.items()}}, indent=1))
        return rms

    def due(self, step: int) -> bool:
        return step >= self.next_at

    def score(self, model) -> float:
        """Score the policy now; save it as ``best`` if it beats the best so far."""
        import numpy as np

        from agents import checkpoint as ck
        from agents.evaluate import run_episode

        step = int(model.num_timesteps)
        while self.next_at <= step:
            self.next_at += self.cfg.validate_every
        rms = self.vecnorm.obs_rms if self.vecnorm is not None and \
            self.cfg.normalize_obs else None
        if rms is not None:
            mean, std = rms.mean.copy(), np.sqrt(rms.var + self.vecnorm.epsilon)
            clip = self.vecnorm.clip_obs

        def policy(obs):
            x = np.asarray(obs, np.float32)
            if rms is not None:
                x = np.clip((x - mean) / std, -clip, clip).astype(np.float32)
            return model.predict(x, deterministic=True)[0]

        eps = [run_episode(self.cfg.env_id, self.cfg.env_options(), s, policy)
               for s in self.cfg.validation_seeds]
        ret = float(np.mean([e["return"] for e in eps]))
        if self.oracle_rms is None:
            task = float(np.mean([e["task_cost"] for e in eps]))
        else:
            task = float(np.mean([validation_task_cost(e, self.oracle_rms[s])
                                  for s, e in zip(self.cfg.validation_seeds, eps)]))
        value = ret if self.cfg.validation_metric == "return" else -task
        new = not self.csv.exists()
        with open(self.csv, "a") as f:
            if new:
                f.write(f"{VALIDATION_HEADER}\n")
            f.write(f"{step},{ret!r},{task!r},"
                    f"{float(np.mean([e['task_cost_measured'] for e in eps]))!r},"
                    f"{sum(bool(e['complete']) and not e['failure'] for e in eps)},"
                    f"{value!r}\n")
        self.last_step = step
        if value > self.best:
            self.best, self.best_step = value, step
            ck.save(self.run_dir, model, self.vecnorm, self.cfg, tag=ck.BEST,
                    replay_buffer=False, point_latest=False,
                    extra={**self.extra(), "validation_score": value,
                           "validation_metric": self.cfg.validation_metric,
                           "validation_seeds": list(self.cfg.validation_seeds)})
        return value


def train(cfg: TrainConfig, *, resume: bool = False, quiet: bool = False) -> dict:
    """Train (or resume) one run; returns a summary dict. Never overwrites a run."""
    _require_sb3()
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import configure

    from agents import checkpoint as ck

    torch.set_num_threads(cfg.torch_threads)
    run_dir = run_dir_of(cfg)
    has_ck = (run_dir / "checkpoints" / ck.LATEST).exists()
    if resume and not has_ck:
        raise ck.CheckpointError(f"--resume: {run_dir} has no checkpoint to resume from. "
                                 f"Drop --resume to start this run.")
    if not resume and (has_ck or (run_dir / "summary.json").exists()):
        raise TrainConfigError(f"the run folder {run_dir} already holds a trained run: "
                               f"continue it with --resume, or pick another --run-name "
                               f"(nothing was overwritten).")
    run_dir.mkdir(parents=True, exist_ok=True)
    env = make_training_env(cfg)
    if resume:
        path = ck.latest(run_dir)
        model, meta = ck.load(path, env, cfg, replay_buffer=True)
        done = int(meta["num_timesteps"])
        # wall time of the sessions that produced this checkpoint (work lost after the last
        # checkpoint of an interrupted session is not counted); 0 for older checkpoints
        wall_before = float(meta.get("wall_s_total", 0.0))
        sessions = int(meta.get("sessions", 1)) + 1
        _keep_progress_csv(run_dir)
    else:
        model = build_model(cfg, env)
        done = 0
        wall_before, sessions = 0.0, 1
    remaining = cfg.timesteps - done
    (run_dir / "config.json").write_text(json.dumps(
        {"config": cfg.as_dict(), "package_version": ck.package_version(),
         "git_revision": ck.git_revision()}, indent=1))
    model.set_logger(configure(str(run_dir / "logs"), ["csv", "tensorboard"]))
    vecnorm = _vecnorm_of(env)
    # wall time of the rollouts (env steps + policy inference + checkpoints) and of what
    # runs between them (the updates: gradient steps), from the callback's rollout hooks
    phase = {"rollout_s": 0.0, "update_s": 0.0, "mark": None, "in_rollout": False}

    def extra():
        return {"wall_s_total": round(wall_before + time.perf_counter() - t0, 1),
                "sessions": sessions}

    if not quiet:
        print(f"run {cfg.run_name}: {'resuming at step ' + str(done) if resume else 'new'}, "
              f"{remaining} steps to go; files in {run_dir.resolve()} (checkpoints/, "
              f"logs/progress.csv, TensorBoard: tensorboard --logdir {run_dir / 'logs'})",
              flush=True)

    validation = Validation(cfg, run_dir, vecnorm, extra) if cfg.validation_seeds else None

    class Checkpoints(BaseCallback):
        def __init__(self):
            super().__init__()
            self.next_at = (done // cfg.checkpoint_every + 1) * cfg.checkpoint_every

        def _on_training_start(self) -> None:
            if validation is not None and self.model.num_timesteps == 0:
                validation.score(self.model)  # the initial policy (residual: the expert)

        def _split(self, rollout_starts: bool):
            now = time.perf_counter()
            if phase["mark"] is not None:
                phase["rollout_s" if phase["in_rollout"] else "update_s"] += now - phase["mark"]
            phase["mark"], phase["in_rollout"] = now, rollout_starts

        def _on_rollout_start(self) -> None:
            self._split(True)

        def _on_rollout_end(self) -> None:
            self._split(False)

        def _on_training_end(self) -> None:
            self._split(False)

        def _on_step(self) -> bool:
            if cfg.max_minutes is not None and \
                    time.perf_counter() - t0 > 60.0 * cfg.max_minutes:
                nonlocal status
                status = "time_limit"
                return False
            if validation is not None and validation.due(self.model.num_timesteps):
                validation.score(self.model)
            if self.model.num_timesteps >= self.next_at:
                ck.save(run_dir, self.model, vecnorm, cfg, tag="step",
                        replay_buffer=cfg.save_replay_buffer, keep=cfg.keep_checkpoints,
                        extra=extra())
                self.next_at += cfg.checkpoint_every
            return True

    t0 = time.perf_counter()
    status = "finished"
    try:
        if remaining > 0:
            model.learn(total_timesteps=remaining, callback=Checkpoints(),
                        reset_num_timesteps=not resume,
                        progress_bar=cfg.progress_bar and not quiet)
    except KeyboardInterrupt:
        status = "interrupted"
        ck.save(run_dir, model, vecnorm, cfg, tag="interrupted",
                replay_buffer=cfg.save_replay_buffer, extra=extra())
        if not quiet:
            print(f"\ninterrupted at step {model.num_timesteps}: checkpoint saved in "
                  f"{run_dir / 'checkpoints' / 'interrupted'}; continue with --resume.",
                  flush=True)
        raise
    finally:
        env.close()
    final = ck.save(run_dir, model, vecnorm, cfg, tag="final",
                    replay_buffer=cfg.save_replay_buffer, extra=extra())
    selection = {}
    if validation is not None:
        if validation.last_step != model.num_timesteps:
            validation.score(model)
        selection = {"selected_checkpoint": ck.BEST, "selected_step": validation.best_step,
                     "selected_validation_score": validation.best}
    wall = time.perf_counter() - t0
    summary = {"run": cfg.run_name, "run_dir": str(run_dir), "status": status,
               "num_timesteps": int(model.num_timesteps), "wall_s": round(wall, 1),
               "checkpoint": str(final), "wall_s_total": round(wall_before + wall, 1),
               "sessions": sessions, "steps_this_session": int(model.num_timesteps) - done,
               # this session's split: rollouts = env steps + policy inference
               "rollout_s": round(phase["rollout_s"], 1),
               "update_s": round(phase["update_s"], 1), **selection}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    if not quiet:
        print(f"done: {model.num_timesteps} steps in {wall:.0f} s; final checkpoint {final}",
              flush=True)
    return summary


def _train_job(cfg_dict: dict, resume: bool | str) -> dict:
    cfg = TrainConfig.from_dict(cfg_dict)
    if resume == "auto":
        status = run_status(cfg)
        if status == "finished":
            summary = json.loads((run_dir_of(cfg) / "summary.json").read_text())
            return dict(summary, skipped=True)
        resume = status == "partial"
    return train(cfg, resume=resume, quiet=True)


def train_many(configs, *, resume: bool | str = False, backend: str = "loky",
               n_jobs: int = 2, scheduler: str | None = None, on_result=None) -> list[dict]:
    """Train every config as an independent job through :mod:`experiments.sweep`'s
    backends; returns their summaries in order of completion.

    ``resume``: False (new runs), True (continue each from its checkpoint), or ``"auto"``:
    skip finished runs (their stored summary is returned, with ``skipped: True``), resume
    interrupted ones, start the others. ``on_result(summary)`` is called as each run ends.
    """
    import joblib

    from experiments.sweep import parallel_backend

    configs = list(configs)
    names = [c.run_name for c in configs]
    if len(set(zip(names, (c.out_dir for c in configs)))) != len(configs):
        raise TrainConfigError(f"two runs share a run folder: {names}. Give each its own "
                               f"seed or run name.")
    out = []
    with parallel_backend(backend, min(n_jobs, max(len(configs), 1)), scheduler) as kw:
        par = joblib.Parallel(return_as="generator_unordered", **kw)
        for r in par(joblib.delayed(_train_job)(replace(c, progress_bar=False).as_dict(),
                                                resume) for c in configs):
            out.append(r)
            if on_result is not None:
                on_result(r)
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="train.py", description="Train a residual (or pure-RL) SB3 agent on a "
        "complementarity-gym environment.")
    d = TrainConfig()
    ap.add_argument("--env", default="TwoLinkFloor",
                    help="env id or short name (TwoLinkFloor, TwoLinkCorner, ThreeLinkCorner)")
    ap.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY=VALUE",
                    help="further env options, e.g. cycles=2 control_period=0.02")
    ap.add_argument("--algo", default=d.algo, help=f"algorithm: {', '.join(ALGOS)}")
    ap.add_argument("--mode", default=d.mode, help=f"action mode: {', '.join(MODES)}")
    ap.add_argument("--mismatch", default=None,
                    help="mismatch preset of the plant: payload, masses, restitution, all, "
                         "friction")
    ap.add_argument("--randomize", action=argparse.BooleanOptionalAction, default=False,
                    help="draw the mismatch parameters anew at every episode (hidden)")
    ap.add_argument("--timesteps", type=int, default=d.timesteps, help="total env steps")
    ap.add_argument("--seed", type=int, nargs="+", default=[d.seed],
                    help="seed(s); several seeds are independent runs in parallel")
    ap.add_argument("--n-envs", type=int, default=d.n_envs,
                    help="environments stepped together (native vector env)")
    ap.add_argument("--out", default=d.out_dir, help="folder of the runs")
    ap.add_argument("--run-name", default=None,
                    help="sub-folder of the run (default: from env, algo, mode, mismatch, seed)")
    ap.add_argument("--resume", action="store_true",
                    help="continue the run from its latest checkpoint (step count included)")
    ap.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every,
                    help="env steps between checkpoints")
    ap.add_argument("--keep-checkpoints", type=int, default=d.keep_checkpoints,
                    help="interval checkpoints kept (the final one is kept too)")
    ap.add_argument("--save-replay-buffer", action=argparse.BooleanOptionalAction,
                    default=d.save_replay_buffer, help="checkpoint the replay buffer (sac, td3)")
    ap.add_argument("--torch-threads", type=int, default=d.torch_threads,
                    help="torch threads (1 is fastest for SB3 on 2 cores)")
    ap.add_argument("--normalize-obs", action=argparse.BooleanOptionalAction,
                    default=d.normalize_obs, help="running normalisation of observations")
    ap.add_argument("--memory", action=argparse.BooleanOptionalAction, default=d.memory,
                    help="observe a leaky integral of the tracking error (hidden payloads)")
    ap.add_argument("--lr", type=float, default=d.learning_rate, help="learning rate")
    ap.add_argument("--lr-schedule", default=d.lr_schedule, choices=LR_SCHEDULES,
                    help="constant, or linear: decay to 0 over --timesteps")
    ap.add_argument("--hyperparams", nargs="*", default=[], metavar="KEY=VALUE",
                    help="SB3 keywords overriding the defaults, e.g. n_steps=512")
    ap.add_argument("--progress-bar", action=argparse.BooleanOptionalAction, default=True,
                    help="show a progress bar")
    ap.add_argument("--max-minutes", type=float, default=None,
                    help="stop and checkpoint after this wall time [min]")
    ap.add_argument("--normalize-reward", action=argparse.BooleanOptionalAction,
                    default=None, help="running reward scaling (default: on for ppo only)")
    ap.add_argument("--validation-seeds", type=int, nargs="*", default=[],
                    help="env seeds of validation episodes: the best policy on them (the "
                         "initial one included) is kept as the checkpoint 'best' and "
                         "stands for the run; keep them apart from evaluation seeds")
    ap.add_argument("--validate-every", type=int, default=d.validate_every,
                    help="env steps between validations")
    ap.add_argument("--validation-metric", default=d.validation_metric,
                    choices=VALIDATION_METRICS,
                    help="select on the mean return, on the task cost (controllers.task), or "
                         "on the task cost with an RMS tracking error above 1.5x the "
                         "oracle's on the same seed counted as failed (task_oracle)")
    ap.add_argument("--backend", default="loky",
                    help="several seeds: joblib backend (loky, threading, dask, ray)")
    ap.add_argument("--scheduler", default=None, help="dask scheduler address")
    ap.add_argument("--n-jobs", type=int, default=2, help="several seeds: parallel jobs")
    return ap


def configs_from_args(args) -> list[TrainConfig]:
    out = []
    for seed in args.seed:
        out.append(TrainConfig(
            env_id=args.env, algo=args.algo, mode=args.mode, mismatch=args.mismatch,
            randomize=args.randomize, env_kwargs=tuple(parse_env_kwargs(args.env_kwargs)
                                                       .items()),
            timesteps=args.timesteps, seed=seed, n_envs=args.n_envs, out_dir=args.out,
            run_name=(None if args.run_name is None else
                      (args.run_name if len(args.seed) == 1 else f"{args.run_name}-s{seed}")),
            checkpoint_every=args.checkpoint_every, keep_checkpoints=args.keep_checkpoints,
            save_replay_buffer=args.save_replay_buffer, torch_threads=args.torch_threads,
            normalize_obs=args.normalize_obs, memory=args.memory, learning_rate=args.lr,
            lr_schedule=args.lr_schedule,
            progress_bar=args.progress_bar, max_minutes=args.max_minutes,
            normalize_reward=args.normalize_reward,
            hyperparams=tuple(parse_env_kwargs(args.hyperparams).items()),
            validation_seeds=tuple(args.validation_seeds),
            validate_every=args.validate_every,
            validation_metric=args.validation_metric))
    return out


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    from agents import checkpoint as ck
    from sim.errors import ConfigError

    try:
        configs = configs_from_args(args)
        if len(configs) == 1:
            train(configs[0], resume=args.resume)
            return 0
        results = train_many(configs, resume=args.resume, backend=args.backend,
                             n_jobs=args.n_jobs, scheduler=args.scheduler)
        for r in results:
            print(f"{r['run']}: {r['num_timesteps']} steps in {r['wall_s']} s -> {r['run_dir']}")
        return 0
    except (TrainConfigError, ck.CheckpointError, ConfigError, ImportError) as exc:
        print(f"{ap.prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
