"""Checkpoints that are checked before anything in them is unpickled.

A checkpoint is a folder ``<run>/checkpoints/step_<N>/`` with SB3's ``model.zip``, the
observation-normalisation statistics ``vecnormalize.pkl``, optionally the replay buffer
``replay_buffer.pkl``, and ``meta.json``: the full training config, the package version,
the git revision, the step count and the SHA-256 of every other file. ``latest.json`` in
``<run>/checkpoints/`` names the newest complete checkpoint.

SB3's zip and the ``.pkl`` files hold pickled Python objects: loading one runs code. So
:func:`verify` reads only ``meta.json`` (plain JSON) and the files' bytes, and refuses a
checkpoint whose checksums, package version or config do not match, with a clear
:class:`CheckpointError`, before :func:`load` unpickles anything. Load checkpoints only
from sources you trust all the same.

Writes are atomic: a checkpoint is written to a temporary folder and renamed into place,
and ``latest.json`` is replaced atomically, so an interrupted save never leaves a
half-written checkpoint as the latest one.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import time
from importlib import metadata
from pathlib import Path

from agents.config import RESUMABLE_FIELDS, TrainConfig

FORMAT = 1
LATEST = "latest.json"
#: the checkpoint of the best validation return (``TrainConfig.validation_seeds``)
BEST = "best"


class CheckpointError(RuntimeError):
    """A checkpoint is missing, corrupt or incompatible (the message says which)."""


def package_version() -> str:
    try:
        return metadata.version("complementarity-gym")
    except metadata.PackageNotFoundError:
        return "unknown"


def git_revision() -> str:
    """``<commit>[-dirty]`` of the source tree, or ``unknown`` outside a git checkout."""
    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                             text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root, capture_output=True, text=True, timeout=10,
                               check=True).stdout.strip()
        return rev + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save(run_dir: Path, model, vecnorm, config: TrainConfig, *, tag: str,
         replay_buffer: bool, keep: int | None = None, extra: dict | None = None,
         point_latest: bool = True) -> Path:
    """Write a checkpoint ``step_<N>`` (or ``tag`` if given as a name) atomically and
    point ``latest.json`` at it (unless ``point_latest`` is False: the validation's
    :data:`BEST`, which a resumed run must not continue from); keep the ``keep`` newest
    interval checkpoints. ``extra``: further JSON entries of ``meta.json`` (e.g. the
    training's wall time)."""
    ck_root = Path(run_dir) / "checkpoints"
    ck_root.mkdir(parents=True, exist_ok=True)
    name = f"step_{model.num_timesteps:09d}" if tag == "step" else tag
    final = ck_root / name
    tmp = ck_root / f".{name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    model.save(tmp / "model.zip")
    if vecnorm is not None:
        vecnorm.save(str(tmp / "vecnormalize.pkl"))
    if replay_buffer and hasattr(model, "save_replay_buffer"):
        model.save_replay_buffer(tmp / "replay_buffer.pkl")
    files = {p.name: sha256(p) for p in sorted(tmp.iterdir())}
    meta = {"format": FORMAT, "config": config.as_dict(), "package_version": package_version(),
            "git_revision": git_revision(), "num_timesteps": int(model.num_timesteps),
            "algo": config.algo, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "files": files, **(extra or {})}
    (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    if point_latest:
        _write_latest(ck_root, name)
    if keep is not None:
        steps = sorted(p for p in ck_root.glob("step_*") if p.is_dir())
        for old in steps[:-keep]:
            if old.name != name:
                shutil.rmtree(old, ignore_errors=True)
    return final


def _write_latest(ck_root: Path, name: str):
    tmp = ck_root / f".{LATEST}.tmp-{os.getpid()}"
    tmp.write_text(json.dumps({"checkpoint": name}))
    os.replace(tmp, ck_root / LATEST)


def latest(run_dir: Path) -> Path:
    """The newest complete checkpoint of a run (CheckpointError if there is none)."""
    ck_root = Path(run_dir) / "checkpoints"
    pointer = ck_root / LATEST
    if not pointer.exists():
        raise CheckpointError(f"no checkpoint in {ck_root}: {LATEST} is missing. Train first "
                              f"(python train.py ...), or check the run folder.")
    try:
        name = json.loads(pointer.read_text())["checkpoint"]
    except (ValueError, KeyError) as exc:
        raise CheckpointError(f"{pointer} is corrupt ({exc}); the checkpoint folders "
                              f"in {ck_root} are intact: point {LATEST} at one of them "
                              f"({sorted(p.name for p in ck_root.iterdir() if p.is_dir())}).") \
            from exc
    path = ck_root / name
    if not path.is_dir():
        raise CheckpointError(f"{pointer} names {name!r}, which does not exist in {ck_root}.")
    return path


def selected(run_dir: Path) -> Path:
    """The checkpoint that stands for a run: the one its ``summary.json`` names as
    ``selected_checkpoint`` (:data:`BEST`, chosen on validation seeds, see
    ``TrainConfig.validation_seeds``), else ``final``; a run without a summary (still
    training) or without ``final``: its latest checkpoint."""
    run_dir = Path(run_dir)
    summary = run_dir / "summary.json"
    name = "final"
    if summary.exists():
        try:
            name = json.loads(summary.read_text()).get("selected_checkpoint", "final")
        except ValueError as exc:
            raise CheckpointError(f"{summary} is corrupt ({exc}).") from exc
    path = run_dir / "checkpoints" / name
    if path.is_dir():
        return path
    if name != "final":
        raise CheckpointError(f"{summary} selects the checkpoint {name!r}, which is missing "
                              f"from {run_dir / 'checkpoints'}.")
    return latest(run_dir)


def verify(path: Path, expected: TrainConfig | None = None) -> dict:
    """Check a checkpoint without unpickling anything: meta.json parses, every file is
    there with its SHA-256, the package version is this one, and the stored config agrees
    with ``expected`` (but for the fields a resumed run may change). Returns the meta."""
    path = Path(path)
    meta_path = path / "meta.json"
    if not meta_path.exists():
        raise CheckpointError(f"{path} is not a checkpoint: meta.json is missing.")
    try:
        meta = json.loads(meta_path.read_text())
    except ValueError as exc:
        raise CheckpointError(f"{meta_path} is corrupt: {exc}.") from exc
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path} has checkpoint format {meta.get('format')!r}, this "
                              f"version reads format {FORMAT}.")
    for name, digest in meta.get("files", {}).items():
        f = path / name
        if not f.exists():
            raise CheckpointError(f"{path} is incomplete: {name} is missing.")
        if sha256(f) != digest:
            raise CheckpointError(f"{f} does not match its checksum in meta.json: the file "
                                  f"is corrupt or was modified. Refusing to unpickle it.")
    if "model.zip" not in meta.get("files", {}):
        raise CheckpointError(f"{path} has no model.zip.")
    version = package_version()
    if meta.get("package_version") != version:
        raise CheckpointError(f"{path} was written by complementarity-gym "
                              f"{meta.get('package_version')}, this is {version}: the env and "
                              f"its observation may differ. Retrain, or install that version.")
    stored = TrainConfig.from_dict(meta["config"])
    if expected is not None:
        diff = config_diff(stored, expected)
        if diff:
            lines = ", ".join(f"{k}: checkpoint {a!r} vs now {b!r}" for k, a, b in diff)
            raise CheckpointError(f"the checkpoint in {path} was trained with another "
                                  f"configuration ({lines}). Resume with the same options, "
                                  f"or start a new run (--run-name).")
    meta["config_object"] = stored
    return meta


def config_diff(a: TrainConfig, b: TrainConfig) -> list[tuple[str, object, object]]:
    da, db = a.as_dict(), b.as_dict()
    return [(k, da[k], db[k]) for k in da if k not in RESUMABLE_FIELDS and da[k] != db[k]]


def load(path: Path, env, expected: TrainConfig | None = None, *, replay_buffer: bool = True):
    """Verify, then load ``(model, meta)`` from a checkpoint onto ``env`` (a VecEnv, or a
    VecNormalize whose statistics are then replaced by the stored ones)."""
    from agents.residual import ALGORITHMS

    meta = verify(path, expected)
    cfg: TrainConfig = meta["config_object"]
    cls = ALGORITHMS[cfg.mode][cfg.algo]
    path = Path(path)
    model = cls.load(path / "model.zip", env=env, device="cpu")
    if (path / "vecnormalize.pkl").exists() and hasattr(env, "obs_rms"):
        from stable_baselines3.common.vec_env import VecNormalize
        stored = VecNormalize.load(str(path / "vecnormalize.pkl"), env.venv)
        env.obs_rms = stored.obs_rms
        env.ret_rms = stored.ret_rms
    if replay_buffer and (path / "replay_buffer.pkl").exists() and \
            hasattr(model, "load_replay_buffer"):
        model.load_replay_buffer(path / "replay_buffer.pkl")
    return model, meta
