"""A training campaign in one command: train, evaluate and report several seeds per id.

``python -m agents.campaign --config agents/campaigns/payload.yml`` trains every run of
the campaign (each seed of each group on each id), evaluates each trained agent and the
baselines (expert, oracle, best constant residual) on held-out seeds, and writes the
report of each id (:mod:`experiments.campaign_report`). ``--ids``, ``--seeds`` and
``--groups`` select a part; ``--only train|eval|report`` one stage.

It resumes where it stopped, and never loses a result:

* training runs are jobs of :func:`agents.training.train_many` (the sweep backends of
  :mod:`experiments.sweep`: ``--backend loky|dask``); a finished run (its
  ``summary.json``) is never retrained or overwritten, an interrupted one resumes from its
  latest checkpoint (:mod:`agents.checkpoint`), and the others start;
* evaluations are cached per policy in ``<out>/eval/<id>/<policy>.json``, keyed on what
  they depend on (seeds, env options, the checkpoint's checksum); a stale file is moved
  aside (``.stale-<k>``), not deleted.

Layout: ``<out>/runs/<id>-<group>-s<seed>/`` (train.py's run folders),
``<out>/eval/<id>/``, and the reports in ``<results>/campaign-<id>.{json,md}`` and
``campaign-<id>-{payload,learning,profile}.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from agents.config import MODES, TrainConfig, TrainConfigError, resolve_env_id
from sim.errors import ConfigError

STAGES = ("train", "eval", "report")
#: The fields of TrainConfig that a campaign's ``train:`` section may set.
TRAIN_FIELDS = ("algo", "timesteps", "n_envs", "checkpoint_every", "keep_checkpoints",
                "torch_threads", "normalize_obs", "memory", "learning_rate", "lr_schedule",
                "max_minutes", "normalize_reward", "hyperparams", "env_kwargs",
                "validation_seeds", "validate_every", "validation_metric")


class CampaignError(ValueError):
    """A campaign file or option is invalid (the message says what, expected vs got, and
    how to fix it)."""


def _check_keys(d, allowed, where: str) -> dict:
    if not isinstance(d, dict):
        raise CampaignError(f"{where} must be a mapping (key: value), got "
                            f"{type(d).__name__} {d!r}.")
    for k in d:
        if k not in allowed:
            close = difflib.get_close_matches(str(k), list(allowed), n=1, cutoff=0.5)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise CampaignError(f"unknown key {k!r} in {where}; expected one of "
                                f"{sorted(allowed)}.{hint}")
    return d


def _seed_list(v, where: str) -> tuple[int, ...]:
    """A list of seeds, or ``{start: a, count: n}`` for ``a, ..., a + n - 1``."""
    if isinstance(v, dict):
        _check_keys(v, ("start", "count"), where)
        v = list(range(int(v.get("start", 0)), int(v.get("start", 0)) + int(v["count"])))
    if not isinstance(v, (list, tuple)) or not v or not all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in v):
        raise CampaignError(f"{where} must be a non-empty list of integers >= 0 (or "
                            f"{{start: 1000, count: 20}}), got {v!r}.")
    if len(set(v)) != len(v):
        raise CampaignError(f"{where} repeats a seed: {v!r}.")
    return tuple(v)


@dataclass(frozen=True)
class Group:
    """A kind of run: ``mode`` (residual or torque) and its seeds; ``train`` and ``env``
    override the campaign's sections for this group (e.g. another reward weight)."""

    name: str
    mode: str
    seeds: tuple[int, ...]
    label: str = ""
    train: tuple = ()
    env: tuple = ()

    def __post_init__(self):
        if self.mode not in MODES:
            raise CampaignError(f"group {self.name!r}: mode must be one of {MODES}, got "
                                f"{self.mode!r}.")
        if not self.label:
            object.__setattr__(self, "label", self.name)


@dataclass(frozen=True)
class EvalSpec:
    """Held-out evaluation: ``seeds`` (the payload-drawing episodes), ``payload_zero_seeds``
    (episodes on the nominal plant), ``fit_seeds`` (training seeds on which the constant
    residual is fitted), ``fit_max_evals`` (its Nelder–Mead budget), ``n_jobs``."""

    seeds: tuple[int, ...] = tuple(range(1000, 1020))
    payload_zero_seeds: tuple[int, ...] = tuple(range(2000, 2010))
    fit_seeds: tuple[int, ...] = (0, 1, 2, 3)
    fit_max_evals: int = 80
    n_jobs: int = 2


@dataclass(frozen=True)
class ReportSpec:
    """Bootstrap resamples ``reps``, the ``confidence`` level and the resampling ``seed``."""

    reps: int = 2000
    confidence: float = 0.95
    seed: int = 0

    def __post_init__(self):
        if not (isinstance(self.reps, int) and self.reps >= 100):
            raise CampaignError(f"report.reps must be an integer >= 100, got {self.reps!r}.")
        if not 0.5 < float(self.confidence) < 1.0:
            raise CampaignError(f"report.confidence must be in (0.5, 1), got "
                                f"{self.confidence!r}.")


@dataclass(frozen=True)
class Campaign:
    """One campaign (the YAML file, validated). See ``agents/campaigns/payload.yml``."""

    name: str
    ids: tuple[str, ...]
    groups: tuple[Group, ...]
    env: tuple = ()
    train: tuple = ()
    evaluation: EvalSpec = field(default_factory=EvalSpec)
    report: ReportSpec = field(default_factory=ReportSpec)
    out: str = "campaigns"
    results: str = "results"
    description: str = ""
    #: fields of controllers.baselines.AdaptiveConfig for every ``mb08_adaptive`` env of the
    #: campaign: the adaptive controller's baseline row and the groups on it (``()``: the
    #: defaults)
    adaptive: tuple = ()

    # -- the runs ----------------------------------------------------------------------
    def group(self, name: str) -> Group:
        for g in self.groups:
            if g.name == name:
                return g
        close = difflib.get_close_matches(name, [g.name for g in self.groups], n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise CampaignError(f"unknown group {name!r}; this campaign has "
                            f"{[g.name for g in self.groups]}.{hint}")

    def adaptive_env(self) -> dict:
        """The env options of the adaptive [MB08] controller in this campaign."""
        kw = {"expert": "mb08_adaptive"}
        if self.adaptive:
            kw["expert_config"] = dict(self.adaptive)
        return kw

    def run_config(self, env_id: str, group: Group, seed: int) -> TrainConfig:
        env = dict(self.env)
        env.update(dict(group.env))
        if env.get("expert") == "mb08_adaptive" and "expert_config" not in env:
            env.update(self.adaptive_env())
        train = dict(self.train)
        train.update(dict(group.train))
        env_kwargs = dict(train.pop("env_kwargs", {}) or {})
        mismatch = env.pop("mismatch", None)
        randomize = bool(env.pop("randomize", False))
        env_kwargs.update(env)
        hyper = train.pop("hyperparams", {}) or {}
        return TrainConfig(env_id=env_id, mode=group.mode, mismatch=mismatch,
                           randomize=randomize, env_kwargs=tuple(env_kwargs.items()),
                           hyperparams=tuple(dict(hyper).items()), seed=seed,
                           out_dir=str(Path(self.out) / "runs"),
                           run_name=f"{short_name(env_id)}-{group.name}-s{seed}",
                           progress_bar=False, **train)

    def runs(self, ids=None, groups=None, seeds=None) -> list[tuple[str, Group, TrainConfig]]:
        out = []
        for env_id in ids or self.ids:
            for g in self.groups:
                if groups and g.name not in groups:
                    continue
                for s in g.seeds:
                    if seeds is None or s in seeds:
                        out.append((env_id, g, self.run_config(env_id, g, s)))
        return out

    def eval_env_kwargs(self) -> dict:
        """The mismatch options of the evaluation (as in training)."""
        env = dict(self.env)
        return {"mismatch": env.get("mismatch"), "randomize": bool(env.get("randomize"))}

    def check_held_out(self) -> None:
        """The evaluation seeds are neither the fit seeds nor any training env's seeds
        (run seed s seeds its ``n_envs`` envs with s, s + 1, ...)."""
        used = set(self.evaluation.fit_seeds)
        for env_id in self.ids[:1]:
            for g in self.groups:
                for s in g.seeds:
                    cfg = self.run_config(env_id, g, s)
                    used.update(range(s, s + cfg.n_envs))
        for name in ("seeds", "payload_zero_seeds"):
            clash = sorted(used & set(getattr(self.evaluation, name)))
            if clash:
                raise CampaignError(f"eval.{name} must be held out, but {clash} are also "
                                    f"training or fit seeds (runs seed their envs s, ..., "
                                    f"s + n_envs - 1). Use e.g. {{start: 1000, count: 20}}.")

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["groups"] = [dict(dataclasses.asdict(g), train=dict(g.train), env=dict(g.env))
                       for g in self.groups]
        d["env"], d["train"] = dict(self.env), dict(self.train)
        d["adaptive"] = dict(self.adaptive)
        return _plain(d)


def _plain(v):
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def short_name(env_id: str) -> str:
    return env_id.split("/")[-1].removesuffix("-v0")


def load_campaign(path: str | os.PathLike) -> Campaign:
    """Read and validate a campaign file (YAML)."""
    try:
        import yaml
    except ImportError as exc:
        raise ImportError('campaign files are YAML: python -m pip install -e ".[campaign]"'
                          ) from exc
    path = Path(path)
    if not path.exists():
        shipped = sorted(str(p) for p in Path(__file__).parent.glob("campaigns/*.yml"))
        raise CampaignError(f"campaign file {path} does not exist; the shipped ones are "
                            f"{shipped}.")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise CampaignError(f"{path} is not valid YAML: {exc}") from exc
    return campaign_from_dict(data, where=str(path))


def campaign_from_dict(data: dict, where: str = "the campaign") -> Campaign:
    top = ("name", "description", "ids", "groups", "env", "train", "eval", "report", "out",
           "results", "adaptive")
    _check_keys(data, top, where)
    for k in ("name", "ids", "groups"):
        if k not in data:
            raise CampaignError(f"{where} has no {k!r}: a campaign needs name, ids and groups.")
    try:
        ids = tuple(resolve_env_id(i) for i in data["ids"])
    except TrainConfigError as exc:
        raise CampaignError(f"{where}: ids: {exc}") from exc
    train = dict(_check_keys(data.get("train") or {}, TRAIN_FIELDS, f"{where}: train"))
    env = dict(_check_keys(data.get("env") or {}, _env_fields(), f"{where}: env"))
    from controllers.baselines import AdaptiveConfig

    adaptive = dict(_check_keys(data.get("adaptive") or {},
                                [f.name for f in dataclasses.fields(AdaptiveConfig)],
                                f"{where}: adaptive"))
    if adaptive:
        from envs.config import check_expert_config

        try:
            check_expert_config("mb08_adaptive", adaptive)
        except ConfigError as exc:
            raise CampaignError(f"{where}: adaptive: {exc}") from exc
    groups = []
    for name, g in _check_keys(data["groups"], data["groups"] or {}, f"{where}: groups").items():
        _check_keys(g, ("mode", "seeds", "label", "train", "env"), f"{where}: groups.{name}")
        if "mode" not in g or "seeds" not in g:
            raise CampaignError(f"{where}: groups.{name} needs mode and seeds, got {g!r}.")
        gt = _check_keys(g.get("train") or {}, TRAIN_FIELDS, f"{where}: groups.{name}.train")
        ge = _check_keys(g.get("env") or {}, _env_fields(), f"{where}: groups.{name}.env")
        groups.append(Group(name=str(name), mode=g["mode"],
                            seeds=_seed_list(g["seeds"], f"{where}: groups.{name}.seeds"),
                            label=str(g.get("label", "")), train=tuple(gt.items()),
                            env=tuple(ge.items())))
    if not groups:
        raise CampaignError(f"{where}: groups is empty; give e.g. residual: {{mode: residual, "
                            f"seeds: [0, 1, 2, 3, 4]}}.")
    ev = dict(_check_keys(data.get("eval") or {}, [f.name for f in dataclasses.fields(EvalSpec)],
                          f"{where}: eval"))
    for k in ("seeds", "payload_zero_seeds", "fit_seeds"):
        if k in ev:
            ev[k] = _seed_list(ev[k], f"{where}: eval.{k}")
    rep = _check_keys(data.get("report") or {}, [f.name for f in dataclasses.fields(ReportSpec)],
                      f"{where}: report")
    c = Campaign(name=str(data["name"]), ids=ids, groups=tuple(groups), env=tuple(env.items()),
                 train=tuple(train.items()), evaluation=EvalSpec(**ev), report=ReportSpec(**rep),
                 out=str(data.get("out", "campaigns")), results=str(data.get("results", "results")),
                 description=str(data.get("description", "")),
                 adaptive=tuple(adaptive.items()))
    # build every run's config once, so that a bad option fails now, not mid-campaign
    try:
        c.runs()
    except TrainConfigError as exc:
        raise CampaignError(f"{where}: {exc}") from exc
    c.check_held_out()
    return c


def _env_fields():
    from envs.config import EnvConfig

    return [f.name for f in dataclasses.fields(EnvConfig) if f.name != "mode"]


# -- training -------------------------------------------------------------------------------
def train_stage(c: Campaign, runs, *, backend="loky", n_jobs=1, scheduler=None,
                log=print) -> list[dict]:
    """Train (or resume, or skip) the runs; returns their summaries."""
    from agents.training import run_status, train_many

    from agents import checkpoint as ck
    from agents.training import run_dir_of

    configs = [cfg for _, _, cfg in runs]
    todo = {cfg.run_name: run_status(cfg) for cfg in configs}
    for cfg in configs:  # a run on disk must be the run this campaign file describes
        if todo[cfg.run_name] == "new":
            continue
        try:
            meta = ck.verify(ck.latest(run_dir_of(cfg)), expected=cfg)
        except ck.CheckpointError as exc:
            raise CampaignError(f"{run_dir_of(cfg)} does not match the campaign file: {exc} "
                                f"Nothing was changed; restore the file's settings, or give "
                                f"another --out for the new settings.") from exc
        if todo[cfg.run_name] == "finished" and meta["num_timesteps"] < cfg.timesteps:
            log(f"  note: {cfg.run_name} finished at {meta['num_timesteps']} steps, the file "
                f"asks for {cfg.timesteps}: kept as is (a finished run is never retrained)")
    log(f"train: {len(configs)} runs: "
        + ", ".join(f"{sum(v == s for v in todo.values())} {s}"
                    for s in ("finished", "partial", "new")))

    def report(r):
        if r.get("skipped"):
            log(f"  {r['run']}: finished before ({r['num_timesteps']} steps), kept as is")
        else:
            log(f"  {r['run']}: {r['status']}, {r['num_timesteps']} steps, "
                f"{r['wall_s_total']} s in {r['sessions']} session(s) (this one: "
                f"rollouts {r['rollout_s']} s, updates {r['update_s']} s)")

    return train_many(configs, resume="auto", backend=backend, n_jobs=n_jobs,
                      scheduler=scheduler, on_result=report)


# -- evaluation -----------------------------------------------------------------------------
EPISODE_KEYS = ("seed", "payload", "v_cost", "return", "impacts_per_cycle",
                "rms_tracking_error", "failed", "failure", "steps",
                # issue 29's task metrics (controllers.task), from the plant and the schedule
                "v_task_cost", "task_cost", "task_cost_measured", "tracking_max",
                "force_error", "complete")


def _episode_row(e: dict) -> dict:
    row = {k: e.get(k) for k in EPISODE_KEYS if k != "payload"}
    row["payload"] = float(e["params"]["payload"])
    return row


def _atomic_json(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=1, default=float))
    os.replace(tmp, path)


def _set_aside(path: Path) -> Path:
    k = 0
    while path.with_name(f"{path.name}.stale-{k}").exists():
        k += 1
    dest = path.with_name(f"{path.name}.stale-{k}")
    os.replace(path, dest)
    return dest


class _EvalCache:
    """One JSON file per evaluated policy, valid while its ``spec`` is unchanged."""

    def __init__(self, directory: Path, log=print, compute: bool = True):
        self.dir = Path(directory)
        self.log = log
        self.compute = compute

    def require(self, name: str, spec: dict):
        """The cached entry; without ``compute``, a CampaignError if it is missing."""
        hit = self.get(name, spec)
        if hit is None and not self.compute:
            raise CampaignError(f"no evaluation of {name!r} in {self.dir} for this campaign: "
                                f"run the eval stage first (drop --only report, or --only "
                                f"eval).")
        return hit

    def get(self, name: str, spec: dict):
        path = self.dir / f"{name}.json"
        if not path.exists():
            return None
        try:
            data = json.loads(path.read_text())
        except ValueError:
            self.log(f"  {path} is unreadable: moved to {_set_aside(path).name}, recomputed")
            return None
        if data.get("spec") != _plain(spec):
            self.log(f"  {path} was computed for another setting: moved to "
                     f"{_set_aside(path).name}, recomputed")
            return None
        return data

    def put(self, name: str, spec: dict, payload: dict) -> dict:
        data = {"spec": _plain(spec), **payload}
        _atomic_json(self.dir / f"{name}.json", data)
        return data


def _checkpoint_digest(run_dir: Path) -> str:
    from agents import checkpoint as ck

    meta = json.loads((ck.selected(run_dir) / "meta.json").read_text())
    return hashlib.sha256(json.dumps(meta["files"], sort_keys=True).encode()).hexdigest()[:16]


def _episodes(jobs, *, backend, n_jobs, scheduler) -> list[dict]:
    import joblib

    from agents.evaluate import _episode_job
    from experiments.sweep import parallel_backend

    if not jobs:
        return []
    with parallel_backend(backend, min(n_jobs, len(jobs)), scheduler) as kw:
        res = joblib.Parallel(**kw)(joblib.delayed(_episode_job)(*j, False) for j in jobs)
    return [_episode_row(r) for r in res]


def eval_stage(c: Campaign, env_id: str, runs, *, backend="loky", n_jobs=None,
               scheduler=None, log=print, compute: bool = True) -> dict:
    """Evaluate the baselines and every finished run of ``env_id`` (cached); returns
    ``{"baselines": {...}, "payload_zero": {...}, "runs": {run_name: {...}}}``.
    ``compute=False`` only reads the cache (a missing baseline is an error, a missing run
    is left out)."""
    from agents.evaluate import AgentPolicy, fit_constant_residual
    from agents.training import run_dir_of, run_status

    ev = c.evaluation
    n_jobs = n_jobs or ev.n_jobs
    cache = _EvalCache(Path(c.out) / "eval" / short_name(env_id), log=log,
                       compute=compute)
    base = c.eval_env_kwargs()
    for k, v in dict(c.env).items():  # further env options of the campaign (not mode)
        base.setdefault(k, v)
    nominal = dict(base, mismatch=None, randomize=False)
    par = {"backend": backend, "n_jobs": n_jobs, "scheduler": scheduler}
    out = {"baselines": {}, "payload_zero": {}, "runs": {}}
    t0 = time.perf_counter()
    # the expert, the oracle and the adaptive [MB08] controller (issue 15; no learning)
    experts = (("expert", {}), ("oracle", {"oracle": True}),
               ("mb08_adaptive", c.adaptive_env()))
    for name, extra in experts:
        kw = dict(base, mode="expert", **extra)
        spec = {"policy": name, "env_id": env_id, "env": kw, "seeds": ev.seeds}
        hit = cache.require(name, spec) or cache.put(name, spec, {"episodes": _episodes(
            [(env_id, kw, s, "none", None) for s in ev.seeds], **par)})
        out["baselines"][name] = hit
    for name, extra in (experts[0], experts[2]):
        kw = dict(nominal, mode="expert", **extra)
        spec = {"policy": name, "env_id": env_id, "env": kw, "seeds": ev.payload_zero_seeds}
        key = f"payload_zero-{name}"
        out["payload_zero"][name] = cache.require(key, spec) or cache.put(
            key, spec, {"episodes": _episodes(
                [(env_id, kw, s, "none", None) for s in ev.payload_zero_seeds], **par)})
    kw = dict(base, mode="residual")
    spec = {"policy": "constant_residual", "env_id": env_id, "env": kw, "seeds": ev.seeds,
            "fit_seeds": ev.fit_seeds, "fit_max_evals": ev.fit_max_evals}
    hit = cache.require("constant_residual", spec)
    if hit is None:
        log(f"  {short_name(env_id)}: fitting the constant residual on seeds {ev.fit_seeds}")
        t = time.perf_counter()
        a, fit_cost = fit_constant_residual(env_id, dict(base), ev.fit_seeds,
                                            max_evals=ev.fit_max_evals)
        hit = cache.put("constant_residual", spec, {
            "action": a.tolist(), "fit_cost": fit_cost,
            "fit_s": round(time.perf_counter() - t, 1),
            "episodes": _episodes([(env_id, kw, s, "constant", a) for s in ev.seeds], **par)})
    out["baselines"]["constant_residual"] = hit
    for _, g, cfg in runs:
        run_dir = run_dir_of(cfg)
        if run_status(cfg) != "finished":
            log(f"  {cfg.run_name}: not trained yet, not evaluated")
            continue
        pol = AgentPolicy(run_dir)  # verifies the checkpoint before unpickling it
        kw = dict(pol.env_kwargs())  # the run's own observation options
        kw.update(mismatch=base["mismatch"], randomize=base["randomize"], mode=cfg.mode)
        kw0 = dict(kw, mismatch=None, randomize=False)
        spec = {"policy": cfg.run_name, "env_id": env_id, "env": kw, "env_payload_zero": kw0,
                "seeds": ev.seeds, "payload_zero_seeds": ev.payload_zero_seeds,
                "checkpoint": _checkpoint_digest(run_dir)}
        hit = cache.get(cfg.run_name, spec)
        if hit is None and not compute:
            log(f"  {cfg.run_name}: trained but not evaluated yet: left out of the report")
            continue
        if hit is None:
            t = time.perf_counter()
            eps = _episodes([(env_id, kw, s, "run", str(run_dir)) for s in ev.seeds]
                            + [(env_id, kw0, s, "run", str(run_dir))
                               for s in ev.payload_zero_seeds], **par)
            n = len(ev.seeds)
            hit = cache.put(cfg.run_name, spec, {"episodes": eps[:n],
                                                 "payload_zero_episodes": eps[n:],
                                                 "eval_s": round(time.perf_counter() - t, 1)})
            log(f"  {cfg.run_name}: evaluated on {n} + {len(ev.payload_zero_seeds)} episodes "
                f"in {hit['eval_s']} s")
        out["runs"][cfg.run_name] = dict(hit, group=g.name, seed=cfg.seed)
    out["eval_s"] = round(time.perf_counter() - t0, 1)
    return out


def export_agents(runs, dest: str | os.PathLike, *, log=print) -> list[Path]:
    """Copy every finished run's selected checkpoint (:func:`agents.checkpoint.selected`:
    ``best`` on validation, else ``final``), with its ``config.json``,
    ``summary.json`` and learning curves, to ``dest/<run name>/`` (the layout of a run
    folder: :class:`agents.evaluate.AgentPolicy` and ``agents.checkpoint.verify`` read
    it). Each checkpoint is verified (checksums) before it is copied. A run already in
    ``dest`` with the same checkpoint is skipped; one with another checkpoint is an error
    (a committed agent is never overwritten: move it away first). Returns the folders."""
    import shutil

    from agents import checkpoint as ck
    from agents.training import run_dir_of, run_status

    dest = Path(dest)
    out = []
    for _, _, cfg in runs:
        if run_status(cfg) != "finished":
            log(f"  {cfg.run_name}: not finished, not exported")
            continue
        src = run_dir_of(cfg)
        point = ck.selected(src)
        meta = ck.verify(point)
        target = dest / cfg.run_name
        if target.exists():
            have = ck.verify(ck.latest(target))
            if have["files"] != meta["files"]:
                raise CampaignError(f"{target} holds another checkpoint than {point} "
                                    f"(steps {have.get('num_timesteps')} against "
                                    f"{meta.get('num_timesteps')}); it is never overwritten: "
                                    f"move it away, or export elsewhere.")
            log(f"  {cfg.run_name}: already in {dest}")
            out.append(target)
            continue
        tmp = dest / f".{cfg.run_name}.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        (tmp / "checkpoints").mkdir(parents=True)
        shutil.copytree(point, tmp / "checkpoints" / point.name)
        (tmp / "checkpoints" / ck.LATEST).write_text(json.dumps({"checkpoint": point.name}))
        for name in ("config.json", "summary.json", "validation.csv"):
            if (src / name).exists():
                shutil.copy2(src / name, tmp / name)
        for csv in sorted((src / "logs").glob("progress*.csv")):
            shutil.copy2(csv, tmp / csv.name)
        ck.verify(ck.latest(tmp))
        tmp.rename(target)
        log(f"  {cfg.run_name}: exported to {target}")
        out.append(target)
    return out


# -- the command ----------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m agents.campaign",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True, help="campaign file (YAML), e.g. "
                    "agents/campaigns/payload.yml")
    ap.add_argument("--ids", nargs="+", default=None,
                    help="env ids or short names to run (default: all of the campaign)")
    ap.add_argument("--groups", nargs="+", default=None,
                    help="groups to run (default: all, e.g. residual torque)")
    ap.add_argument("--seeds", type=int, nargs="+", default=None,
                    help="seeds to run (default: each group's seeds)")
    ap.add_argument("--only", default=None, help=f"one stage: {', '.join(STAGES)}")
    ap.add_argument("--out", default=None, help="folder of the runs and evaluations "
                    "(overrides the file's out)")
    ap.add_argument("--results", default=None, help="folder of the reports (overrides the "
                    "file's results)")
    ap.add_argument("--timesteps", type=int, default=None,
                    help="override every run's timesteps (smoke runs)")
    ap.add_argument("--backend", default="loky", help="sweep backend: loky, dask, ...")
    ap.add_argument("--scheduler", default=None, help="dask scheduler address")
    ap.add_argument("--train-jobs", type=int, default=1,
                    help="training runs at a time (each uses torch_threads cores)")
    ap.add_argument("--eval-jobs", type=int, default=None,
                    help="parallel evaluation episodes (default: the file's eval.n_jobs)")
    ap.add_argument("--export-agents", default=None, metavar="DIR",
                    help="after the stages, copy each finished run's final checkpoint to "
                         "DIR/<run> (e.g. results/campaign-agents); never overwrites")
    return ap


def with_timesteps(c: Campaign, timesteps: int) -> dict:
    """The fields of ``c`` that ``--timesteps`` replaces: the campaign's ``train`` and every
    group's own ``train`` (a group's budget, e.g. ``residual_adaptive``'s 1.0 M steps,
    would otherwise win over the override and a smoke run would train the full budget)."""
    groups = tuple(dataclasses.replace(g, train=tuple(dict(dict(g.train),
                                                             timesteps=timesteps).items()))
                   if "timesteps" in dict(g.train) else g for g in c.groups)
    return {"train": tuple(dict(dict(c.train), timesteps=timesteps).items()),
            "groups": groups}


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    from agents.checkpoint import CheckpointError
    from experiments.rl_stats import StatsError
    from experiments.sweep import SweepError
    from sim.errors import ConfigError

    try:
        if args.only is not None and args.only not in STAGES:
            close = difflib.get_close_matches(args.only, STAGES, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise CampaignError(f"--only takes one of {STAGES}, got {args.only!r}.{hint}")
        c = load_campaign(args.config)
        over = {}
        if args.out:
            over["out"] = args.out
        if args.results:
            over["results"] = args.results
        if args.timesteps:
            over.update(with_timesteps(c, args.timesteps))
        if over:
            c = dataclasses.replace(c, **over)
        ids = [resolve_env_id(i) for i in args.ids] if args.ids else list(c.ids)
        for i in ids:
            if i not in c.ids:
                raise CampaignError(f"--ids: {i} is not in this campaign ({list(c.ids)}).")
        groups = args.groups
        for gname in groups or ():
            c.group(gname)
        if args.seeds:
            known = {s for g in c.groups for s in g.seeds}
            unknown = sorted(set(args.seeds) - known)
            if unknown:
                raise CampaignError(f"--seeds {unknown} are in no group of this campaign "
                                    f"(seeds: {sorted(known)}).")
        runs = c.runs(ids, groups, set(args.seeds) if args.seeds else None)
        stages = [args.only] if args.only else list(STAGES)
        t0 = time.perf_counter()
        print(f"campaign {c.name}: {len(runs)} runs on {len(ids)} id(s); stages "
              f"{', '.join(stages)}; runs in {Path(c.out) / 'runs'}, reports in {c.results}",
              flush=True)
        if "train" in stages:
            from agents import _require_sb3

            _require_sb3()
            train_stage(c, runs, backend=args.backend, n_jobs=args.train_jobs,
                        scheduler=args.scheduler, log=lambda m: print(m, flush=True))
        for env_id in ids:
            id_runs = [r for r in runs if r[0] == env_id]
            if "eval" in stages:
                print(f"eval {short_name(env_id)}:", flush=True)
                evaluation = eval_stage(c, env_id, id_runs, backend=args.backend,
                                        n_jobs=args.eval_jobs, scheduler=args.scheduler,
                                        log=lambda m: print(m, flush=True))
            if "report" in stages:
                from experiments.campaign_report import write_report

                if "eval" not in stages:
                    evaluation = eval_stage(c, env_id, id_runs, compute=False,
                                            log=lambda m: print(m, flush=True))
                paths = write_report(c, env_id, id_runs, evaluation,
                                     command="python -m agents.campaign " + " ".join(
                                         argv if argv is not None else sys.argv[1:]))
                print(f"report {short_name(env_id)}: " + ", ".join(str(p) for p in paths),
                      flush=True)
        if args.export_agents:
            print(f"export to {args.export_agents}:", flush=True)
            export_agents(runs, args.export_agents, log=lambda m: print(m, flush=True))
        print(f"campaign {c.name}: done in {time.perf_counter() - t0:.0f} s", flush=True)
        return 0
    except (CampaignError, TrainConfigError, CheckpointError, ConfigError, SweepError,
            StatsError, ImportError) as exc:
        print(f"{ap.prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ninterrupted: finished runs and evaluations are kept; the same command "
              "resumes.", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
