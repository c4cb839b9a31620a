"""Offline datasets in Minari's format, recorded with Minari's own ``DataCollector``.

``python -m agents.datasets record --ids TwoLinkFloor --presets none payload`` records,
per id and mismatch preset, the episodes of four policies:

* ``expert``: the [MB08] controller with its nominal model (``mode="expert"``);
* ``mb08_adaptive``: the adaptive [MB08] controller (``expert="mb08_adaptive"``);
* ``residual``: a committed residual agent (``results/campaign-agents/<id>-residual-s<k>``,
  loaded and verified by :class:`agents.evaluate.AgentPolicy`), on its own env options;
* ``noisy_expert``: the [MB08] expert with a Gaussian residual action (``mode="residual"``,
  a ~ N(0, noise²) per step, clipped to [-1, 1]).

Datasets are named ``complementarity/<id>/<policy>-v0`` on the nominal plant and
``complementarity/<id>/<policy>-<preset>-v0`` under a mismatch preset (its parameters
drawn per episode, hidden, as in the campaigns). They go to Minari's folder
(``MINARI_DATASETS_PATH``, default ``~/.minari/datasets``).

**The recorded action is the torque the plant received**, the period's mean, in the units
of ``mode="torque"``: ``a = (u_expert + u_residual) / torque_scale``, clipped to [-1, 1],
whatever mode the policy acted in (the expert ignores its action, so the action it is
given says nothing). A policy learnt from the data acts in the dataset's *evaluation*
environment, the same id and options in ``mode="torque"``
(``dataset.recover_environment(eval_env=True)``); ``dataset.recover_environment()``
is the env that produced the data. Both need ``envs`` importable (the spec's entry point
is ``envs.arm_env:ComplementarityArmEnv``); ``gym.make("envs:<id>")`` imports it.

Every dataset's metadata holds, beside Minari's own (env spec, spaces, episode and step
counts), ``policy`` and ``policy_description``, ``env_options``, ``command`` (the command
line that recorded it), ``git_revision`` (:func:`agents.checkpoint.git_revision`) and the
episode seeds.

``python -m agents.datasets bc --dataset complementarity/TwoLinkFloor/expert-payload-v0``
fits a behaviour-cloning MLP on a dataset and compares its task cost
(:mod:`controllers.task`) with the recording policy's, on held-out seeds.

Needs the ``datasets`` extra (``pip install -e ".[datasets]"``: minari, with h5py for its
default format and jax, which its ``DataCollector`` uses).
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
#: the policies that ``record`` can record, and what each is
POLICIES = {
    "expert": "the [MB08] switching tracking controller with its nominal model "
              "(mode='expert', expert='mb08')",
    "mb08_adaptive": "the adaptive [MB08] controller, the model terms replaced by the "
                     "Slotine-Li regressor with a projection (mode='expert', "
                     "expert='mb08_adaptive')",
    "residual": "a residual PPO agent of the payload campaign on top of the [MB08] "
                "expert (results/campaign-agents/<id>-residual-s<k>, deterministic)",
    "noisy_expert": "the [MB08] expert with a Gaussian residual action a ~ N(0, noise^2) "
                    "per step, clipped to [-1, 1] (mode='residual')",
}
PRESETS = ("none", "payload", "masses", "restitution", "all", "friction")
IDS = ("TwoLinkFloor", "TwoLinkCorner", "ThreeLinkCorner")


class DatasetError(ValueError):
    """A dataset request that cannot be recorded (the message says why and what to do)."""


def _require_minari():
    try:
        import minari
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError("agents.datasets needs Minari: pip install -e \".[datasets]\" "
                          "(minari, h5py and jax)") from exc
    return minari


def env_id_of(name: str) -> str:
    """``"TwoLinkFloor"`` or ``"Complementarity/TwoLinkFloor-v0"`` -> the full id."""
    import envs

    full = name if name.startswith("Complementarity/") else f"Complementarity/{name}-v0"
    if full not in envs.ENV_IDS:
        import difflib

        close = difflib.get_close_matches(name, list(IDS), n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise DatasetError(f"unknown environment {name!r}; expected one of {list(IDS)}.{hint}")
    return full


def short_name(env_id: str) -> str:
    return env_id.rpartition("/")[2].rsplit("-v", 1)[0]


def dataset_name(env_id: str, policy: str, preset: str = "none") -> str:
    """``complementarity/<id>/<policy>-v0``, or ``...<policy>-<preset>-v0`` under a
    mismatch preset."""
    suffix = "" if preset == "none" else f"-{preset}"
    return f"complementarity/{short_name(env_id)}/{policy}{suffix}-v0"


def _check(name: str, value: str, valid) -> str:
    if value not in valid:
        import difflib

        close = difflib.get_close_matches(value, list(valid), n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise DatasetError(f"unknown {name} {value!r}; expected one of {list(valid)}.{hint}")
    return value


def policy_and_options(env_id: str, policy: str, preset: str, *, cycles: int | None = None,
                       noise: float = 0.2, agent_seed: int = 0, seed: int = 0,
                       agents_dir: Path = ROOT / "results" / "campaign-agents"):
    """``(policy(obs) -> action, gym.make options)`` of one recording policy."""
    _check("policy", policy, POLICIES)
    _check("mismatch preset", preset, PRESETS)
    mismatch = {} if preset == "none" else {"mismatch": preset, "randomize": True}
    extra = {} if cycles is None else {"cycles": int(cycles)}
    if policy in ("expert", "mb08_adaptive"):
        kw = {"mode": "expert", "expert": "mb08" if policy == "expert" else policy}
        return None, {**kw, **mismatch, **extra}
    if policy == "noisy_expert":
        if not (math.isfinite(noise) and noise >= 0):
            raise DatasetError(f"noise must be a finite standard deviation >= 0, got {noise!r}")
        import gymnasium as gym

        from envs.config import make_config

        n = len(make_config("datasets", **gym.spec(env_id).kwargs).action_scale)
        rng = np.random.default_rng(seed)

        def noisy(obs):
            return np.clip(rng.normal(0.0, noise, size=n), -1.0, 1.0).astype(np.float32)

        return noisy, {"mode": "residual", **mismatch, **extra}
    from agents.evaluate import AgentPolicy

    run = Path(agents_dir) / f"{short_name(env_id)}-residual-s{agent_seed}"
    if not run.is_dir():
        raise DatasetError(f"no committed residual agent at {run}; pass --agent-seed with "
                           f"one of the runs in {agents_dir} or train one (train.py)")
    agent = AgentPolicy(run)
    kw = agent.env_kwargs()
    kw.pop("mismatch", None)
    kw.pop("randomize", None)
    agent.run_dir = str(run.relative_to(ROOT) if run.is_relative_to(ROOT) else run)
    return agent, {**kw, **mismatch, **extra}


def _torque_step_callback():
    """Minari's ``StepDataCallback`` that records the applied torque (the period's mean)
    in ``mode="torque"`` units instead of the action that the policy gave."""
    from minari import StepDataCallback

    class AppliedTorque(StepDataCallback):
        def __call__(self, env, obs, info, action=None, rew=None, terminated=None,
                     truncated=None):
            step = super().__call__(env, obs, info, action, rew, terminated, truncated)
            if action is not None:
                scale = env.unwrapped.torque_scale_for_datasets
                u = np.asarray(info["u_expert"], float) + np.asarray(info["u_residual"], float)
                step["action"] = np.clip(u / scale, -1.0, 1.0).astype(np.float32)
            return step

    return AppliedTorque


def _make(env_id: str, options: dict):
    import gymnasium as gym

    import envs
    from envs.config import make_config

    env = gym.make(env_id, max_episode_steps=envs.episode_steps(env_id, **options), **options)
    env.unwrapped.torque_scale_for_datasets = np.array(
        make_config("datasets", **{**env.spec.kwargs, "mode": "torque"}).action_scale)
    return env


def record(env_id: str, policy: str, preset: str = "none", *, episodes: int = 20,
           seed: int = 0, cycles: int | None = None, noise: float = 0.2, agent_seed: int = 0,
           overwrite: bool = False, command: str | None = None):
    """Record ``episodes`` episodes (seeds ``seed, seed + 1, ...``) of ``policy`` on
    ``env_id`` under ``preset`` with Minari's ``DataCollector``; returns the
    ``MinariDataset``."""
    minari = _require_minari()
    from minari import DataCollector

    from agents.checkpoint import git_revision

    if episodes < 1:
        raise DatasetError(f"episodes must be >= 1, got {episodes}")
    env_id = env_id_of(env_id)
    name = dataset_name(env_id, policy, preset)
    if name in minari.list_local_datasets():
        if not overwrite:
            raise DatasetError(f"dataset {name!r} exists already in Minari's folder; pass "
                               "--overwrite to record it again")
        minari.delete_dataset(name)
    act, options = policy_and_options(env_id, policy, preset, cycles=cycles, noise=noise,
                                      agent_seed=agent_seed, seed=seed)
    env = DataCollector(_make(env_id, options), step_data_callback=_torque_step_callback(),
                        record_infos=False)
    zero = np.zeros(env.action_space.shape, np.float32)
    seeds = list(range(seed, seed + episodes))
    t0 = time.perf_counter()
    for s in seeds:
        obs, _ = env.reset(seed=s)
        done = False
        while not done:
            a = zero if act is None else act(obs)
            obs, _, terminated, truncated, _ = env.step(a)
            done = terminated or truncated
    eval_spec = _make(env_id, {**options, "mode": "torque"}).spec
    description = (f"{POLICIES[policy]}; on {env_id} with {options}. The action is the "
                   "applied torque (period mean) / torque_scale, the units of "
                   "mode='torque', the evaluation env.")
    rev = git_revision()
    with warnings.catch_warnings():  # the project publishes no contact address
        warnings.filterwarnings("ignore", message="`author_email` is set to None")
        dataset = env.create_dataset(dataset_id=name, eval_env=eval_spec,
                                     algorithm_name=policy, author={"complementarity-gym"},
                                     code_permalink=f"agents/datasets.py at {rev}",
                                     description=description)
    env.close()
    dataset.storage.update_metadata({
        "policy": policy, "policy_description": POLICIES[policy],
        "env_options": {k: v for k, v in options.items()},
        "mismatch_preset": preset, "episode_seeds": seeds,
        "agent_run": getattr(act, "run_dir", None), "noise": noise
        if policy == "noisy_expert" else None,
        "command": command or "agents.datasets.record(...)",
        "git_revision": rev,
        "action_semantics": "applied torque (period mean) / torque_scale of mode='torque'",
        "recording_seconds": round(time.perf_counter() - t0, 1),
    })
    return minari.load_dataset(name)


# -- behaviour cloning ----------------------------------------------------------------------
def bc_check(dataset_id: str, seeds, *, epochs: int = 60, hidden: int = 256,
             lr: float = 1e-3, seed: int = 0) -> dict:
    """Fit an MLP ``obs -> action`` on ``dataset_id`` (MSE, Adam, one torch thread) and roll
    it in the dataset's evaluation env (``mode="torque"``) on ``seeds``; the expert that
    recorded the data rolls on the same seeds in its own env, without noise (a zero
    residual, for ``noisy_expert``). Returns both task costs per seed."""
    minari = _require_minari()
    import torch

    from agents.evaluate import run_episode

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    ds = minari.load_dataset(dataset_id)
    meta = ds.storage.metadata
    obs = np.concatenate([ep.observations[:-1] for ep in ds.iterate_episodes()])
    act = np.concatenate([ep.actions for ep in ds.iterate_episodes()])
    mu, sd = obs.mean(0), obs.std(0) + 1e-6
    x = torch.as_tensor((obs - mu) / sd, dtype=torch.float32)
    y = torch.as_tensor(act, dtype=torch.float32)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], hidden), torch.nn.Tanh(),
                              torch.nn.Linear(hidden, hidden), torch.nn.Tanh(),
                              torch.nn.Linear(hidden, y.shape[1]))
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    for _ in range(epochs):
        for idx in torch.randperm(len(x), generator=gen).split(256):
            opt.zero_grad()
            loss = torch.nn.functional.mse_loss(net(x[idx]), y[idx])
            loss.backward()
            opt.step()
    with torch.no_grad():
        train_mse = float(torch.nn.functional.mse_loss(net(x), y))
    fit_s = time.perf_counter() - t0

    def bc_policy(o):
        with torch.no_grad():
            z = torch.as_tensor((np.asarray(o) - mu) / sd, dtype=torch.float32)
            return np.clip(net(z).numpy(), -1.0, 1.0).astype(np.float32)

    env_id = ds.env_spec.id
    options = dict(meta["env_options"])
    policy = meta["policy"]
    if policy not in ("expert", "mb08_adaptive", "noisy_expert"):
        raise DatasetError(f"bc_check compares against the expert that recorded the data "
                           f"(expert, mb08_adaptive, or noisy_expert: the expert without its "
                           f"noise); {dataset_id!r} is {policy!r}")
    rows = []
    for s in seeds:
        ref = run_episode(env_id, options, s, None)
        bc = run_episode(env_id, {**options, "mode": "torque"}, s, bc_policy)
        rows.append({"seed": s, "expert_task_cost": ref["task_cost"],
                     "bc_task_cost": bc["task_cost"], "bc_failure": bc["failure"],
                     "expert_failure": ref["failure"]})
    e = np.array([r["expert_task_cost"] for r in rows])
    b = np.array([r["bc_task_cost"] for r in rows])
    return {"dataset": dataset_id, "samples": len(x), "epochs": epochs, "train_mse": train_mse,
            "fit_seconds": round(fit_s, 1), "episodes": rows,
            "expert_mean_task_cost": float(e.mean()), "bc_mean_task_cost": float(b.mean()),
            "factor": float(b.mean() / e.mean()),
            "geo_mean_factor": float(np.exp(np.mean(np.log(b / e))))}


# -- command line ---------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m agents.datasets",
                                 description="Record Minari datasets of the expert, the "
                                             "adaptive expert, a residual agent and a noisy "
                                             "expert; check them by behaviour cloning.")
    sub = ap.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record", help="record datasets with Minari's DataCollector")
    rec.add_argument("--ids", nargs="+", default=list(IDS), help="env ids or short names")
    rec.add_argument("--presets", nargs="+", default=["none", "payload"],
                     help=f"mismatch presets ({', '.join(PRESETS)})")
    rec.add_argument("--policies", nargs="+", default=list(POLICIES),
                     help=f"recording policies ({', '.join(POLICIES)})")
    rec.add_argument("--episodes", type=int, default=20, help="episodes per dataset")
    rec.add_argument("--seed", type=int, default=0,
                     help="first episode seed (episodes use seed, seed + 1, ...)")
    rec.add_argument("--cycles", type=int, default=None,
                     help="periods of the target per episode (default: the env's, 2)")
    rec.add_argument("--noise", type=float, default=0.2,
                     help="standard deviation of the noisy expert's residual action")
    rec.add_argument("--agent-seed", type=int, default=0,
                     help="which committed residual run: results/campaign-agents/"
                          "<id>-residual-s<k>")
    rec.add_argument("--overwrite", action=argparse.BooleanOptionalAction, default=False,
                     help="replace datasets of the same name")
    bc = sub.add_parser("bc", help="behaviour cloning on an expert dataset, judged on the "
                                   "task cost against the expert on held-out seeds")
    bc.add_argument("--dataset", required=True, help="a dataset name, e.g. "
                    "complementarity/TwoLinkFloor/expert-payload-v0")
    bc.add_argument("--seeds", type=int, nargs="+", default=list(range(1000, 1005)),
                    help="held-out seeds (disjoint from the recorded ones)")
    bc.add_argument("--epochs", type=int, default=60, help="passes over the data")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    command = "python -m agents.datasets " + " ".join(
        shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))
    try:
        if args.command == "record":
            for name in args.ids:
                for preset in args.presets:
                    for policy in args.policies:
                        t0 = time.perf_counter()
                        ds = record(name, policy, preset, episodes=args.episodes,
                                    seed=args.seed, cycles=args.cycles, noise=args.noise,
                                    agent_seed=args.agent_seed, overwrite=args.overwrite,
                                    command=command)
                        size = sum(f.stat().st_size for f in Path(ds.storage.data_path)
                                   .rglob("*") if f.is_file())
                        print(f"{ds.spec.dataset_id}: {ds.total_episodes} episodes, "
                              f"{ds.total_steps} steps, {size / 1e6:.1f} MB, "
                              f"{time.perf_counter() - t0:.1f} s", flush=True)
        else:
            out = bc_check(args.dataset, args.seeds, epochs=args.epochs)
            for r in out["episodes"]:
                print(f"seed {r['seed']}: expert task cost {r['expert_task_cost']:.2f}, "
                      f"BC {r['bc_task_cost']:.2f} (failure {r['bc_failure']})")
            print(f"{out['dataset']}: {out['samples']} samples, train MSE "
                  f"{out['train_mse']:.2e}, fit {out['fit_seconds']} s; mean task cost BC "
                  f"{out['bc_mean_task_cost']:.2f} against the expert's "
                  f"{out['expert_mean_task_cost']:.2f}: factor {out['factor']:.2f} "
                  f"(geometric mean of the per-seed ratios {out['geo_mean_factor']:.2f})")
    except DatasetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
