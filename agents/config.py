"""Frozen configuration of a training run (the options of ``train.py``)."""

from __future__ import annotations

import ast
import dataclasses
import difflib
import math
from dataclasses import dataclass, field

ALGOS = ("sac", "td3", "ppo")
MODES = ("residual", "torque")
#: The env id of each short name accepted by ``--env``.
ENV_ALIASES = {
    "TwoLinkFloor": "Complementarity/TwoLinkFloor-v0",
    "TwoLinkCorner": "Complementarity/TwoLinkCorner-v0",
    "ThreeLinkCorner": "Complementarity/ThreeLinkCorner-v0",
    "ThreeLinkFloorElbow": "Complementarity/ThreeLinkFloorElbow-v0",
}


class TrainConfigError(ValueError):
    """A training option is invalid (the message says which, expected vs got, and how to
    fix it)."""


def closest(name: str, choices, what: str) -> str:
    """``name`` if it is in ``choices``, else a :class:`TrainConfigError` naming the
    closest choice."""
    choices = list(choices)
    if name in choices:
        return name
    close = difflib.get_close_matches(str(name), [str(c) for c in choices], n=1)
    hint = f" Did you mean {close[0]!r}?" if close else ""
    raise TrainConfigError(f"unknown {what} {name!r}; choose one of {choices}.{hint}")


def resolve_env_id(name: str) -> str:
    """A registered id from an id or a short name (``TwoLinkFloor``)."""
    import envs

    if name in envs.ENV_IDS:
        return name
    if name in ENV_ALIASES:
        return ENV_ALIASES[name]
    return closest(name, list(envs.ENV_IDS) + list(ENV_ALIASES), "env")


def parse_env_kwargs(items) -> dict:
    """``["mismatch=payload", "cycles=2", "randomize=True"]`` -> a dict; values are Python
    literals where they parse as one (numbers, True/False/None, tuples), else strings."""
    out = {}
    for item in items or ():
        if "=" not in item:
            raise TrainConfigError(f"--env-kwargs takes key=value pairs, got {item!r}. "
                                   f"Example: --env-kwargs mismatch=payload randomize=True")
        key, text = item.split("=", 1)
        try:
            value = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            value = text
        out[key.strip()] = value
    return out


@dataclass(frozen=True)
class TrainConfig:
    """One training run.

    Attributes
    ----------
    env_id: registered environment id.
    algo: "sac", "td3" or "ppo".
    mode: "residual" (learn a correction on top of the expert) or "torque" (pure RL).
    mismatch: a mismatch preset of the env (None: the plant is the nominal model).
    randomize: draw the mismatch parameters at every reset.
    env_kwargs: further environment options (key, value) pairs, e.g. (("cycles", 2),).
    timesteps: total environment steps.
    seed: seed of the algorithm and of the environments' resets.
    n_envs: environments stepped together (the native vector env).
    out_dir: folder of the runs.
    run_name: sub-folder of this run (None: derived from the options).
    checkpoint_every: environment steps between checkpoints.
    keep_checkpoints: how many interval checkpoints to keep (the final one is kept too).
    save_replay_buffer: save the replay buffer with the checkpoints (sac, td3).
    torch_threads: torch's intra-op threads (1: fastest for SB3's small networks on 2 cores).
    normalize_obs: normalise observations with running statistics (VecNormalize).
    memory: observe a leaky integral of the tracking error (the env's observe_integral),
        so that a hidden payload shows in the observation.
    learning_rate: the optimiser's step size (its start value under ``lr_schedule``).
    lr_schedule: "constant", or "linear": the step size falls linearly from
        ``learning_rate`` to 0 over ``timesteps`` (rl-zoo3's ``lin_`` schedules), so that
        the last updates are small and the final policy does not sit in a late swing of
        the training return.
    progress_bar: show SB3's progress bar.
    max_minutes: stop (and checkpoint) after this wall time, whatever the step count.
    normalize_reward: scale rewards by a running return std (VecNormalize); None: on for
        ppo (on-policy value targets of order 100 otherwise), off for sac and td3.
    hyperparams: algorithm keywords overriding the defaults ((key, value) pairs).
    validation_seeds: env seeds of deterministic validation episodes (none: no
        validation). The policy is scored on them before the first update (in residual
        mode: exactly the expert) and every ``validate_every`` steps and at the end; the
        best is kept as the checkpoint ``best`` and stands for the run
        (``agents.checkpoint.selected``), a standard model selection on seeds that the
        evaluation's held-out seeds must not share. ``<run>/validation.csv`` logs it.
    validate_every: environment steps between validations.
    validation_metric: what the selection maximises: ``"return"`` (the mean return),
        ``"task"`` (minus the mean task cost of :mod:`controllers.task`, a failed or
        incomplete episode at ``FAILED_TASK_COST``: the task's own yardstick), or
        ``"task_oracle"``: ``"task"`` with the campaign's whole failure rule, so that the
        selection and the held-out evaluation judge an episode alike: an episode whose RMS
        tracking error exceeds ``TaskTolerances.tracking_multiple`` (1.5) times the
        oracle's on the same validation seed also costs ``FAILED_TASK_COST``. The oracle's
        episodes are run once per run (``<run>/validation_oracle.json``).
    """

    env_id: str = "Complementarity/TwoLinkFloor-v0"
    algo: str = "ppo"
    mode: str = "residual"
    mismatch: str | None = None
    randomize: bool = False
    env_kwargs: tuple = ()
    timesteps: int = 200_000
    seed: int = 0
    n_envs: int = 8
    out_dir: str = "runs"
    run_name: str | None = None
    checkpoint_every: int = 50_000
    keep_checkpoints: int = 3
    save_replay_buffer: bool = False
    torch_threads: int = 1
    normalize_obs: bool = True
    memory: bool = True
    learning_rate: float = 3e-4
    lr_schedule: str = "constant"
    progress_bar: bool = True
    max_minutes: float | None = None
    normalize_reward: bool | None = None
    hyperparams: tuple = field(default=())
    validation_seeds: tuple = ()
    validate_every: int = 100_000
    validation_metric: str = "return"

    def __post_init__(self):
        object.__setattr__(self, "env_id", resolve_env_id(self.env_id))
        closest(self.algo, ALGOS, "algo")
        closest(self.mode, MODES, "mode")
        if self.mismatch is not None:
            from envs.config import MISMATCH_PRESETS
            closest(self.mismatch, MISMATCH_PRESETS, "mismatch preset")
        if self.randomize and self.mismatch is None:
            raise TrainConfigError("--randomize draws a mismatch preset's parameters per "
                                   "episode: give --mismatch too (e.g. --mismatch payload).")
        for name in ("timesteps", "n_envs", "checkpoint_every", "keep_checkpoints",
                     "torch_threads", "validate_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise TrainConfigError(f"{name} must be an integer >= 1, got {v!r}.")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise TrainConfigError(f"seed must be an integer >= 0, got {self.seed!r}.")
        if not (isinstance(self.learning_rate, (int, float)) and
                math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise TrainConfigError(f"learning_rate must be a number > 0, got "
                                   f"{self.learning_rate!r}.")
        if self.lr_schedule not in LR_SCHEDULES:
            raise TrainConfigError(f"lr_schedule must be one of {list(LR_SCHEDULES)}, got "
                                   f"{self.lr_schedule!r}.")
        if self.max_minutes is not None and not (
                isinstance(self.max_minutes, (int, float)) and self.max_minutes > 0):
            raise TrainConfigError(f"max_minutes must be a number > 0, got "
                                   f"{self.max_minutes!r}.")
        if self.normalize_reward is None:
            object.__setattr__(self, "normalize_reward", self.algo == "ppo")
        kw = dict(self.env_kwargs)
        for key in ("mode", "mismatch", "randomize"):
            if key in kw:
                raise TrainConfigError(f"give {key} with --{key}, not in --env-kwargs.")
        object.__setattr__(self, "env_kwargs", tuple(sorted(kw.items())))
        object.__setattr__(self, "hyperparams", tuple(sorted(dict(self.hyperparams).items())))
        if self.validation_metric not in VALIDATION_METRICS:
            raise TrainConfigError(f"validation_metric must be one of "
                                   f"{list(VALIDATION_METRICS)}, got "
                                   f"{self.validation_metric!r}.")
        seeds = tuple(self.validation_seeds)
        if not all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in seeds):
            raise TrainConfigError(f"validation_seeds must be integers >= 0, got "
                                   f"{self.validation_seeds!r}.")
        object.__setattr__(self, "validation_seeds", seeds)
        if self.run_name is None:
            short = self.env_id.split("/")[-1].removesuffix("-v0")
            name = (f"{short}-{self.algo}-{self.mode}-{self.mismatch or 'none'}"
                    f"{'-rand' if self.randomize else ''}-s{self.seed}")
            object.__setattr__(self, "run_name", name)

    def env_options(self) -> dict:
        """The keywords of ``gym.make`` for this run."""
        kw = dict(self.env_kwargs)
        kw.update(mode=self.mode, mismatch=self.mismatch, randomize=self.randomize)
        if self.memory:
            kw.setdefault("observe_integral", True)
        return kw

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["env_kwargs"] = [list(p) for p in self.env_kwargs]
        d["hyperparams"] = [list(p) for p in self.hyperparams]
        d["validation_seeds"] = list(self.validation_seeds)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        d = dict(d)
        d["env_kwargs"] = tuple(tuple(p) for p in d.get("env_kwargs", ()))
        d["hyperparams"] = tuple(tuple(p) for p in d.get("hyperparams", ()))
        d["validation_seeds"] = tuple(d.get("validation_seeds", ()))
        valid = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - valid
        if unknown:
            raise TrainConfigError(f"the stored config has unknown fields {sorted(unknown)}: "
                                   f"it was written by another version of the package.")
        return cls(**d)


#: What :attr:`TrainConfig.validation_metric` may select on.
VALIDATION_METRICS = ("return", "task", "task_oracle")

#: Learning-rate schedules of :attr:`TrainConfig.lr_schedule`.
LR_SCHEDULES = ("constant", "linear")

#: Fields that may differ between a checkpoint's config and a resumed run's.
RESUMABLE_FIELDS = ("timesteps", "progress_bar", "checkpoint_every", "keep_checkpoints",
                    "torch_threads", "max_minutes")
