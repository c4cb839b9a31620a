"""Parallel, cached parameter sweeps of the closed loop (one independent job per cell).

A :class:`Cell` is a picklable description of one closed-loop run: a scenario name from
:data:`controllers.scenarios.SCENARIOS`, the fields replaced in its frozen configs
(``dataclasses.replace``), the time step ``h``, the duration, when to stop, and which part
of the trace to keep. :func:`run_cell` runs one cell and never raises for a failed
simulation: the failure is recorded in the result (``ok: False`` and the message).
:func:`run_sweep` runs many cells in parallel with joblib and caches every finished cell
on disk, so that an interrupted sweep resumes without losing finished cells::

    from experiments.sweep import Cell, run_sweep
    cells = [Cell("floor", {"controller.gamma2": g2, "reference.period": 5.0}, h=1e-4,
                  duration=30.0) for g2 in (2.0, 30.0, 55.0)]
    sweep = run_sweep(cells, cache_dir="reproduction/cache", backend="loky")
    for c in cells:
        print(sweep[c]["transitions"][0]["lambda_I"])

Cache layout: ``<cache_dir>/<key>.json`` (+ ``<key>.npz`` when the cell keeps a trace),
``key = sha256(canonical JSON of the fully resolved configuration + code-version salt)``.
Files are written atomically (temporary file + ``os.replace``). An unreadable, truncated or
mismatching entry is reported, set aside as ``<name>.corrupt`` and recomputed; it never
stops the sweep. Nothing is deleted unless :func:`clear_cache` is called (the
``--clear-cache`` option of the CLIs).

Backends: ``loky`` (processes, default), ``threading``, ``dask`` (joblib's dask backend on
a :class:`dask.distributed.Client`: the given scheduler address, else a LocalCluster) and
``ray`` (if installed). joblib, tqdm, dask and ray are imported lazily, with an install
hint when missing (``pip install -e ".[sweep]"``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import hashlib
import io
import json
import math
import os
import sys
import tempfile
import time
import traceback
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

#: Bumped when the content of a cached result changes meaning.
RESULT_SCHEMA = 1
BACKENDS = ("loky", "threading", "dask", "ray")
STOP_MODES = ("duration", "first_transitions")
#: Config objects of a Scenario whose fields a Cell may replace ("walls" = every wall).
OVERRIDE_GROUPS = ("arm", "walls", "reference", "controller", "sim")
#: Channels of :data:`controllers.closed_loop.Trace` a cell can keep.
TRACE_FIELDS = ("phase", "V", "theta", "q", "qd", "qs", "gap", "lam", "lam_d", "lam_design",
                "u", "impact")
#: Sources whose change invalidates cached results (with this file and the versions of
#: numpy/numba/python).
SALT_SOURCES = ("sim/*.py", "experiments/impact_law.py", "controllers/closed_loop.py",
                "controllers/loop.py",
                "controllers/config.py",
                "controllers/coordinates.py", "controllers/law.py", "controllers/phases.py",
                "controllers/reference.py", "controllers/scenarios.py",
                "controllers/theorem1.py", "experiments/sweep.py")


class SweepError(RuntimeError):
    """A sweep cannot run (bad backend, missing optional dependency, bad cell)."""


# ----------------------------------------------------------------------------------------
# cells
# ----------------------------------------------------------------------------------------
def _jsonable(v):
    if isinstance(v, (bool, int, str)) or v is None:
        return v
    if isinstance(v, float):
        return v
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, (tuple, list)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    raise SweepError(f"cell values must be numbers, strings or tuples of them, got "
                     f"{type(v).__name__} {v!r}.")


def _freeze(v):
    if isinstance(v, (list, tuple)):
        return tuple(_freeze(x) for x in v)
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


@dataclass(frozen=True)
class TraceSpec:
    """Which part of the trace a cell keeps.

    ``dt``: sampling period [s] (rounded to a whole number of steps, at least one step);
    ``fields``: channels of the trace (``t`` is always kept); ``window``: ``(t_start,
    t_end)`` [s] kept, ``None`` for the whole run.
    """

    dt: float = 1e-3
    fields: tuple[str, ...] = ("q", "qd", "phase", "gap")
    window: tuple[float, float] | None = None

    def __post_init__(self):
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise SweepError(f"TraceSpec.dt must be a finite number > 0 [s], got {self.dt}.")
        fields = tuple(self.fields)
        for f in fields:
            if f not in TRACE_FIELDS:
                close = difflib.get_close_matches(f, TRACE_FIELDS, n=1)
                hint = f" Did you mean {close[0]!r}?" if close else ""
                raise SweepError(f"unknown trace field {f!r}; choose from {TRACE_FIELDS}.{hint}")
        object.__setattr__(self, "fields", tuple(sorted(set(fields))))
        if self.window is not None:
            a, b = (float(x) for x in self.window)
            if not b > a:
                raise SweepError(f"TraceSpec.window must be (start, end) with end > start, got "
                                 f"{self.window!r}.")
            object.__setattr__(self, "window", (a, b))

    def every(self, h: float) -> int:
        return max(1, round(self.dt / h))


@dataclass(frozen=True)
class Cell:
    """One closed-loop run of a sweep (picklable; its key is content-addressed).

    Attributes
    ----------
    scenario: name of a preset in :data:`controllers.scenarios.SCENARIOS`.
    overrides: ``{"group.field": value}`` replaced in the scenario's frozen configs with
        ``dataclasses.replace``; groups are ``arm``, ``walls`` (every wall), ``reference``,
        ``controller`` and ``sim`` (e.g. ``{"controller.gamma2": 30.0, "walls.e": 0.9}``).
        Stored as a sorted tuple of pairs.
    h: time step [s].
    duration: simulated time [s] (the maximum, for ``stop="first_transitions"``).
    stop: ``"duration"`` simulates ``duration`` seconds; ``"first_transitions"`` simulates
        one period of the reference, and doubles the horizon (up to ``duration``) until
        every wall that the reference crosses has finished its first transition (t_f
        finite) — enough for the quantities of I_0 at a fraction of the cost.
    trace: what part of the trace to keep (:class:`TraceSpec`), ``None`` for none.
    impact_law: ``"ours"`` (the scenario's SimConfig) or ``"standard_newton"`` (the standard
        Moreau–Jean Newton law on the whole index set, ``SimConfig.standard_newton``; see
        :mod:`experiments.impact_law`). The ``sim.*`` overrides apply on top of it.
    """

    scenario: str
    overrides: Any = ()
    h: float = 1e-4
    duration: float = 30.0
    stop: str = "duration"
    trace: TraceSpec | None = None
    impact_law: str = "ours"

    def __post_init__(self):
        ov = self.overrides
        items = ov.items() if isinstance(ov, dict) else tuple(ov)
        pairs = []
        for k, v in items:
            k = str(k)
            group, _, name = k.partition(".")
            if group not in OVERRIDE_GROUPS or not name:
                raise SweepError(f"override {k!r} must be 'group.field' with group in "
                                 f"{OVERRIDE_GROUPS}, e.g. 'controller.gamma2'.")
            if k == "sim.h":
                raise SweepError("give the time step as Cell(h=...), not as an override "
                                 "'sim.h'.")
            _jsonable(v)
            pairs.append((k, _freeze(v)))
        pairs.sort()
        if len({k for k, _ in pairs}) != len(pairs):
            raise SweepError(f"duplicate override in {pairs}.")
        object.__setattr__(self, "overrides", tuple(pairs))
        if not (math.isfinite(self.h) and self.h > 0):
            raise SweepError(f"h must be a finite number > 0 [s], got {self.h}.")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise SweepError(f"duration must be a finite number > 0 [s], got {self.duration}.")
        if self.stop not in STOP_MODES:
            raise SweepError(f"stop must be one of {STOP_MODES}, got {self.stop!r}.")
        from experiments.impact_law import IMPACT_LAWS

        if self.impact_law not in IMPACT_LAWS:
            raise SweepError(f"impact_law must be one of {IMPACT_LAWS}, got "
                             f"{self.impact_law!r}.")
        if self.trace is not None and not isinstance(self.trace, TraceSpec):
            raise SweepError(f"trace must be a TraceSpec or None, got {self.trace!r}.")

    # -- configuration -------------------------------------------------------------------
    def override(self, name: str, default=None):
        return dict(self.overrides).get(name, default)

    def build(self):
        """``(scenario, arm, walls, reference, controller config, sim config)`` of the cell,
        built from the preset with ``dataclasses.replace`` (raises on an unknown field)."""
        from controllers.scenarios import get_scenario

        sc = get_scenario(self.scenario)
        groups: dict[str, dict] = {g: {} for g in OVERRIDE_GROUPS}
        for k, v in self.overrides:
            g, _, name = k.partition(".")
            groups[g][name] = v

        def rep(obj, kw, label):
            names = [f.name for f in dataclasses.fields(obj)]
            for k in kw:
                if k not in names:
                    close = difflib.get_close_matches(k, names, n=1)
                    hint = f" Did you mean {label}.{close[0]}?" if close else ""
                    raise SweepError(f"{type(obj).__name__} has no field {k!r} (override "
                                     f"'{label}.{k}').{hint}")
            return dataclasses.replace(obj, **kw) if kw else obj

        arm = rep(sc.arm, groups["arm"], "arm")
        walls = tuple(rep(w, groups["walls"], "walls") for w in sc.walls)
        ref = rep(sc.reference, groups["reference"], "reference")
        ctrl = rep(sc.controller, groups["controller"], "controller")
        from experiments.impact_law import sim_config_for

        base = sim_config_for(self.impact_law, dataclasses.replace(sc.sim, h=float(self.h)))
        simc = rep(base, groups["sim"], "sim")
        return sc, arm, walls, ref, ctrl, simc

    def resolved(self) -> dict:
        """The full configuration of the run as plain JSON data (what the key hashes)."""
        sc, arm, walls, ref, ctrl, simc = self.build()
        return {
            "scenario": self.scenario,
            "arm": _jsonable(dataclasses.asdict(arm)),
            "walls": [_jsonable(dataclasses.asdict(w)) for w in walls],
            "reference": _jsonable(dataclasses.asdict(ref)),
            "controller": _jsonable(dataclasses.asdict(ctrl)),
            "sim": _jsonable(dataclasses.asdict(simc)),
            "theta0": _jsonable(sc.theta0),
            "offset": _jsonable(sc.offset),
            "duration": float(self.duration),
            "stop": self.stop,
            "trace": None if self.trace is None else _jsonable(dataclasses.asdict(self.trace)),
            "impact_law": self.impact_law,
        }

    def describe(self) -> dict:
        """Short JSON description: scenario, overrides, h, duration, stop, trace."""
        return {"scenario": self.scenario, "overrides": dict(self.overrides), "h": self.h,
                "duration": self.duration, "stop": self.stop, "impact_law": self.impact_law,
                "trace": None if self.trace is None else _jsonable(
                    dataclasses.asdict(self.trace))}

    def key(self, salt: str | None = None) -> str:
        """sha256 of the resolved configuration and the code salt. A cell whose configuration
        is invalid is keyed on its description; running it records the error."""
        from sim.errors import ComplementarityGymError

        try:
            data = self.resolved()
        except (ComplementarityGymError, SweepError):
            data = {"invalid": self.describe()}
        text = json.dumps(data, sort_keys=True, separators=(",", ":"))
        salt = code_salt() if salt is None else salt
        return hashlib.sha256((text + "|" + salt).encode()).hexdigest()

    @property
    def cost(self) -> float:
        """A rough cost (simulated steps) used to start the longest cells first."""
        period = float(self.override("reference.period", 10.0))
        t = self.duration if self.stop == "duration" else min(self.duration, period)
        return t / self.h


_SALT: str | None = None


def code_salt() -> str:
    """Hash of the simulator/controller sources, this module, and library versions."""
    global _SALT
    if _SALT is None:
        h = hashlib.sha256(f"schema={RESULT_SCHEMA}".encode())
        for pattern in SALT_SOURCES:
            for f in sorted(ROOT.glob(pattern)):
                h.update(f.relative_to(ROOT).as_posix().encode())
                h.update(f.read_bytes())
        for dist in ("numpy", "numba"):
            with contextlib.suppress(metadata.PackageNotFoundError):
                h.update(f"{dist}={metadata.version(dist)}".encode())
        h.update(f"python={sys.version_info[:2]}".encode())
        _SALT = h.hexdigest()[:16]
    return _SALT


# ----------------------------------------------------------------------------------------
# running one cell
# ----------------------------------------------------------------------------------------
def _transition_rows(res) -> list[dict]:
    rows = []
    for cyc in res.cycle_table():
        for tr in cyc["transitions"]:
            d = dict(tr)
            d["cycle"] = int(cyc["cycle"])
            rows.append(d)
    return rows


def _first_done(rows: list[dict], walls_crossed: Iterable[str]) -> bool:
    for w in walls_crossed:
        first = next((r for r in rows if w in r["walls"]), None)
        if first is None or first["t_f"] is None:
            return False
    return True


def _extract_trace(res, spec: TraceSpec) -> dict[str, np.ndarray]:
    tr = res.trace
    t = np.asarray(tr.t)
    sel = slice(None)
    if spec.window is not None:
        sel = (t >= spec.window[0]) & (t <= spec.window[1])
    out = {"t": t[sel]}
    for f in spec.fields:
        out[f] = np.asarray(getattr(tr, f))[sel]
    if "q" in spec.fields or "qd" in spec.fields or "qs" in spec.fields:
        ctl = res.controller
        for f in ("q", "qd", "qs"):
            if f in spec.fields:
                q = np.asarray(getattr(tr, f))[sel]
                out[f + "_xy"] = np.linalg.solve(ctl.R, (q[:, :2] + ctl.c).T).T
    return out


def run_cell(cell: Cell) -> dict:
    """Run one cell; returns a JSON-able result dict (plus ``_trace`` arrays if asked).

    Never raises for a failed simulation: ``{"ok": False, "error": "...", "deterministic":
    bool}`` instead (deterministic = raised by the simulator/controller's own error types,
    so caching it is safe).
    """
    start_wall = time.perf_counter()
    start_cpu = time.thread_time()
    out: dict[str, Any] = {"schema": RESULT_SCHEMA, "cell": cell.describe(), "ok": False,
                           "error": None}
    try:
        from controllers.closed_loop import TrackingController, run_closed_loop
        from experiments.impact_law import standard_newton_available

        sc, arm, walls, ref, ctrl, simc = cell.build()
        ctl = TrackingController(arm, walls, ref, ctrl)
        theta0 = sc.theta0 if sc.theta0 is not None else ctl.initial_state_on_reference(
            sc.offset)
        crossed = [name for name, (tx, _) in ctl.crossing_times().items()
                   if math.isfinite(tx)]
        horizon = cell.duration
        if cell.stop == "first_transitions":
            horizon = min(cell.duration, ref.period)
        every = cell.trace.every(cell.h) if cell.trace is not None else None
        extensions = 0
        # load (or compile) the kernels outside the timed run: the first call in a fresh
        # worker reads numba's on-disk cache, which is not simulation time
        run_closed_loop(ctl, simc, theta0, duration=10 * cell.h, log_every=0)
        while True:
            n_steps = round(horizon / cell.h)
            log_every = every if every is not None else max(1, n_steps // 2000)
            max_trace = n_steps // log_every + 2
            t_cpu = time.thread_time()
            res = run_closed_loop(ctl, simc, theta0, duration=horizon, log_every=log_every,
                                  max_trace=max_trace)
            cpu = time.thread_time() - t_cpu
            rows = _transition_rows(res)
            if (cell.stop != "first_transitions" or _first_done(rows, crossed)
                    or horizon >= cell.duration):
                break
            horizon = min(2.0 * horizon, cell.duration)
            extensions += 1
        out.update(
            ok=True, t_end=float(res.t_end), steps=int(res.steps), horizon=float(horizon),
            horizon_extensions=extensions, period=float(ref.period),
            cycles_simulated=float(res.t_end / ref.period),
            loop_wall_time=float(res.wall_time), loop_cpu_time=float(cpu),
            walls=list(res.wall_names), walls_crossed=crossed, transitions=rows,
            impact_law_applied=(cell.impact_law == "ours" or standard_newton_available()),
        )
        if cell.trace is not None:
            out["_trace"] = _extract_trace(res, cell.trace)
    except Exception as exc:  # a failed cell is recorded, never raised
        from sim.errors import ComplementarityGymError

        out["ok"] = False
        out["error"] = f"{type(exc).__name__}: {exc}"
        out["deterministic"] = isinstance(exc, (ComplementarityGymError, SweepError))
        out["traceback"] = traceback.format_exc(limit=6)
    out["wall_time"] = time.perf_counter() - start_wall
    out["cpu_time"] = time.thread_time() - start_cpu
    out["worker_pid"] = os.getpid()
    return out


# ----------------------------------------------------------------------------------------
# the cache
# ----------------------------------------------------------------------------------------
def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; outputs are ordinary readable files
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


class CellCache:
    """Content-addressed cache of finished cells in ``directory`` (see module docstring)."""

    def __init__(self, directory: str | os.PathLike):
        self.dir = Path(directory)

    def json_path(self, key: str) -> Path:
        return self.dir / f"{key}.json"

    def npz_path(self, key: str) -> Path:
        return self.dir / f"{key}.npz"

    def _set_aside(self, path: Path, why: str) -> None:
        warnings.warn(f"cache entry {path} is unusable ({why}); it is moved to "
                      f"{path.name}.corrupt and the cell is recomputed.", stacklevel=3)
        with contextlib.suppress(OSError):
            os.replace(path, path.with_name(path.name + ".corrupt"))

    def load(self, key: str) -> dict | None:
        """The cached result of ``key``, or ``None`` (missing or unusable: then recompute)."""
        path = self.json_path(key)
        if not path.exists():
            return None
        try:
            data = json.loads(path.read_text())
            if not (isinstance(data, dict) and data.get("key") == key
                    and data.get("schema") == RESULT_SCHEMA and "result" in data):
                raise ValueError("not a cache entry of this key/schema")
            result = data["result"]
            digest = data.get("trace_sha256")
            if digest is not None:
                raw = self.npz_path(key).read_bytes()
                if hashlib.sha256(raw).hexdigest() != digest:
                    raise ValueError("trace file missing or does not match its checksum")
                with np.load(io.BytesIO(raw), allow_pickle=False) as z:
                    result["_trace"] = {k: z[k] for k in z.files}
            return result
        except (OSError, ValueError, KeyError, TypeError) as exc:
            self._set_aside(path, f"{type(exc).__name__}: {exc}")
            return None

    def store(self, key: str, cell: Cell, result: dict) -> None:
        result = dict(result)
        trace = result.pop("_trace", None)
        entry = {"key": key, "schema": RESULT_SCHEMA, "salt": code_salt(),
                 "cell": cell.describe(), "result": result, "trace_sha256": None}
        if trace is not None:
            buf = io.BytesIO()
            np.savez_compressed(buf, **trace)
            raw = buf.getvalue()
            _atomic_write_bytes(self.npz_path(key), raw)
            entry["trace_sha256"] = hashlib.sha256(raw).hexdigest()
        text = json.dumps(entry, indent=1, sort_keys=True, allow_nan=True)
        _atomic_write_bytes(self.json_path(key), text.encode())

    def entries(self) -> list[Path]:
        if not self.dir.is_dir():
            return []
        return sorted(p for p in self.dir.iterdir()
                      if p.suffix in (".json", ".npz") and len(p.stem) == 64)


def clear_cache(directory: str | os.PathLike) -> int:
    """Delete the cache entries (``<64 hex>.json/.npz`` and ``*.corrupt``) in ``directory``;
    returns how many files were removed. Other files are left alone."""
    d = Path(directory)
    if not d.is_dir():
        return 0
    n = 0
    for p in d.iterdir():
        stem = p.name.split(".", 1)[0]
        if len(stem) == 64 and all(c in "0123456789abcdef" for c in stem):
            p.unlink()
            n += 1
    return n


# ----------------------------------------------------------------------------------------
# backends
# ----------------------------------------------------------------------------------------
def _need(module: str, extra: str = "sweep"):
    try:
        return __import__(module)
    except ImportError as exc:
        raise SweepError(
            f"the sweep needs the optional package {module!r}, which is not installed. "
            f"Install it with: python -m pip install -e \".[{extra}]\"") from exc


@contextlib.contextmanager
def parallel_backend(backend: str, n_jobs: int, scheduler: str | None = None
                     ) -> Iterator[dict]:
    """Context in which ``joblib.Parallel(**kwargs)`` runs on ``backend``; yields kwargs."""
    joblib = _need("joblib")
    if backend not in BACKENDS:
        close = difflib.get_close_matches(str(backend), BACKENDS, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise SweepError(f"unknown backend {backend!r}; choose one of {BACKENDS}.{hint}")
    if scheduler is not None and backend != "dask":
        raise SweepError(f"--scheduler is only for the dask backend, got backend {backend!r}.")
    if backend in ("loky", "threading"):
        yield {"n_jobs": n_jobs, "backend": backend}
        return
    if backend == "dask":
        _need("dask")
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError as exc:
            raise SweepError("the dask backend needs dask.distributed: python -m pip install "
                             "\"dask[distributed]\"") from exc
        cluster = None
        if scheduler:
            client = Client(scheduler)
        else:
            cluster = LocalCluster(n_workers=n_jobs, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        try:
            with joblib.parallel_config(backend="dask", client=client):
                yield {"n_jobs": -1}
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        return
    # ray
    try:
        import ray  # noqa: F401
        from ray.util.joblib import register_ray
    except ImportError as exc:
        raise SweepError("the ray backend needs ray, which is not installed. Install it "
                         "with: python -m pip install \"ray[default]\" (or use --backend "
                         "loky / dask).") from exc
    register_ray()
    with joblib.parallel_config(backend="ray"):
        yield {"n_jobs": n_jobs}


def warm_up() -> float:
    """Compile the closed-loop kernels in this process (or read them back from the on-disk
    cache), so that worker processes find them cached; returns the seconds it took.

    (This module must not contain the words that ``sim._cache`` looks for to decide which
    files can change machine code, or each edit of it would purge that cache.)"""
    t = time.perf_counter()
    run_cell(Cell("floor", h=1e-3, duration=0.01))
    return time.perf_counter() - t


# ----------------------------------------------------------------------------------------
# the sweep
# ----------------------------------------------------------------------------------------
@dataclass
class SweepResult:
    """Results of :func:`run_sweep`, by cell key (index with a Cell or a key).

    ``computed``: keys simulated in this call; ``cached``: keys read from the cache;
    ``failed``: keys whose result has ``ok == False``; ``wall_time`` [s]; ``warmup_time``:
    the part of it spent compiling or loading the numba kernels in the main process [s].
    """

    results: dict[str, dict]
    keys: dict[Cell, str]
    computed: list[str] = field(default_factory=list)
    cached: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    wall_time: float = 0.0
    warmup_time: float = 0.0

    def __getitem__(self, cell_or_key) -> dict:
        key = self.keys[cell_or_key] if isinstance(cell_or_key, Cell) else cell_or_key
        return self.results[key]


def run_sweep(cells: Iterable[Cell], *, cache_dir: str | os.PathLike | None = None,
              backend: str = "loky", n_jobs: int | None = None, scheduler: str | None = None,
              progress: bool = True, desc: str = "cells") -> SweepResult:
    """Run every distinct cell (deduplicated by key), in parallel, reading and filling the
    cache in ``cache_dir`` (``None``: no cache). Finished cells are cached as they arrive."""
    t_start = time.perf_counter()
    cells = list(cells)
    for c in cells:
        if not isinstance(c, Cell):
            raise SweepError(f"cells must be Cell objects, got {type(c).__name__}.")
    n_jobs = int(n_jobs) if n_jobs else (os.cpu_count() or 1)
    if n_jobs < 1:
        raise SweepError(f"n_jobs must be >= 1, got {n_jobs}.")
    salt = code_salt()
    keys = {c: c.key(salt) for c in cells}
    unique = {k: c for c, k in keys.items()}
    cache = CellCache(cache_dir) if cache_dir is not None else None
    out = SweepResult({}, keys)
    todo: list[tuple[str, Cell]] = []
    for k, c in unique.items():
        hit = cache.load(k) if cache is not None else None
        if hit is not None:
            out.results[k] = hit
            out.cached.append(k)
        else:
            todo.append((k, c))
    todo.sort(key=lambda kc: -kc[1].cost)
    if todo:
        joblib = _need("joblib")
        tqdm = _need("tqdm").tqdm
        if backend in ("loky", "dask") and not scheduler:
            out.warmup_time = warm_up()
        bar = tqdm(total=len(todo), desc=desc, disable=not progress, file=sys.stderr,
                   unit="cell", dynamic_ncols=True)
        try:
            with parallel_backend(backend, min(n_jobs, len(todo)), scheduler) as kwargs:
                par = joblib.Parallel(return_as="generator_unordered", **kwargs)
                jobs = (joblib.delayed(_keyed_run)(k, c) for k, c in todo)
                for k, res in par(jobs):
                    c = unique[k]
                    out.results[k] = res
                    out.computed.append(k)
                    if cache is not None and (res["ok"] or res.get("deterministic")):
                        cache.store(k, c, res)
                    bar.update(1)
        finally:
            bar.close()
    out.failed = [k for k, r in out.results.items() if not r.get("ok")]
    out.wall_time = time.perf_counter() - t_start
    return out


def _keyed_run(key: str, cell: Cell) -> tuple[str, dict]:
    return key, run_cell(cell)


# ----------------------------------------------------------------------------------------
# CLI: a grid of cells over one scenario
# ----------------------------------------------------------------------------------------
def _parse_value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def grid_cells(scenario: str, sets: list[str], hs: list[float], duration: float,
               stop: str = "duration") -> list[Cell]:
    """The cartesian product of ``--set group.field=v1,v2`` values and ``hs``."""
    import itertools

    axes = []
    for item in sets:
        name, eq, values = item.partition("=")
        if not eq or not values:
            raise SweepError(f"--set needs group.field=v1[,v2...], got {item!r}.")
        axes.append([(name.strip(), _parse_value(v.strip())) for v in values.split(",")])
    cells = []
    for combo in itertools.product(*axes):
        for h in hs:
            cells.append(Cell(scenario, dict(combo), h=h, duration=duration, stop=stop))
    return cells


def _summary(res: dict) -> str:
    if not res.get("ok"):
        return f"FAILED: {res.get('error')}"
    parts = []
    for w in res["walls"]:
        first = next((r for r in res["transitions"] if w in r["walls"]), None)
        if first is None:
            parts.append(f"{w}: no transition")
            continue
        lam = first["lambda_I"]
        lam_s = "unfinished" if lam is None else f"{lam:.4f} s"
        parts.append(f"{w}: lambda[I0] = {lam_s}, n_i = {first['n_impacts']}, "
                     f"H = {first['H']:.3g} m")
    return "; ".join(parts) + f"  ({res['loop_wall_time']:.2f} s)"


def main(argv=None, prog: str = "python -m experiments.sweep") -> int:
    import argparse

    p = argparse.ArgumentParser(prog=prog,
                                description="Run a cached, parallel grid of closed-loop cells "
                                            "and print the first transition onto each wall.")
    p.add_argument("scenario", help="preset name (floor, corner, corner3)")
    p.add_argument("--set", action="append", default=[], metavar="GROUP.FIELD=V1,V2",
                   help="replaced field and its values (repeatable; the grid is the product)")
    p.add_argument("--h", type=float, nargs="+", default=[1e-4], help="time steps [s]")
    p.add_argument("--duration", type=float, default=10.0, help="simulated time [s]")
    p.add_argument("--stop", choices=STOP_MODES, default="duration",
                   help="duration, or first_transitions (stop once I0 of every wall ended)")
    p.add_argument("--backend", choices=BACKENDS, default="loky", help="joblib backend")
    p.add_argument("--scheduler", default=None, help="dask scheduler address (dask backend)")
    p.add_argument("--jobs", type=int, default=None, help="parallel jobs (default: all cores)")
    p.add_argument("--cache-dir", type=Path, default=None, help="cell cache (default: none)")
    p.add_argument("--clear-cache", action=argparse.BooleanOptionalAction, default=False,
                   help="delete the cached cells in --cache-dir first")
    p.add_argument("--json", type=Path, default=None, help="write the results to this file")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True,
                   help="show a tqdm progress bar")
    from sim.errors import ComplementarityGymError

    args = p.parse_args(argv)
    if args.clear_cache and args.cache_dir is None:
        p.error("--clear-cache needs --cache-dir")
    try:
        return _main(args)
    except (ComplementarityGymError, SweepError) as exc:
        # a refusal: the message alone and status 2, as argparse does (tracebacks: bugs)
        print(f"{p.prog}: error: {exc}", file=sys.stderr)
        return 2


def _main(args) -> int:
    if args.clear_cache:
        if args.cache_dir is None:
            raise SweepError("--clear-cache needs --cache-dir")
        print(f"--clear-cache: removed {clear_cache(args.cache_dir)} files from "
              f"{args.cache_dir}")
    cells = grid_cells(args.scenario, args.set, args.h, args.duration, args.stop)
    sweep = run_sweep(cells, cache_dir=args.cache_dir, backend=args.backend, n_jobs=args.jobs,
                      scheduler=args.scheduler, progress=args.progress)
    for c in cells:
        print(f"{dict(c.overrides)} h={c.h:g}: {_summary(sweep[c])}")
    print(f"{len(sweep.computed)} computed, {len(sweep.cached)} cached, {len(sweep.failed)} "
          f"failed, {sweep.wall_time:.1f} s")
    if args.json is not None:
        rows = [{"cell": c.describe(), "key": sweep.keys[c],
                 "result": {k: v for k, v in sweep[c].items() if k != "_trace"}}
                for c in cells]
        _atomic_write_bytes(args.json, json.dumps(rows, indent=1).encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["BACKENDS", "Cell", "CellCache", "SweepError", "SweepResult", "TraceSpec",
           "clear_cache", "code_salt", "parallel_backend", "run_cell", "run_sweep", "warm_up"]
