"""Run a scenario of the [MB08] tracking controller and record what it did.

``python -m controllers.evaluate --scenario floor --cycles 3`` runs the closed loop, prints
the per-cycle table of the Prop. 1 / Theorem 1 quantities (one line per transition I_k) and
writes into the output directory (default ``outputs/<scenario>``):

* ``cycles.json``: the same object that ``--json`` prints, ``{"scenario", "h", "cycles",
  "steps", "wall_time_s", "steps_per_s", ...}``, one entry per cycle (see
  :meth:`controllers.closed_loop.ClosedLoopResult.cycle_table`); NaN and None are JSON null;
* ``trajectory.npz``: every array of the trace, the task-space paths ``xy_q``, ``xy_qd``,
  ``xy_qs``, ``xy_ref`` (K, 2) [m] and the metadata (``scenario``, ``h``, ``wall_names``,
  ``phase_names``);
* ``trajectory.csv``: t, phase, V, x, y, x_d, y_d and per wall its gap, lambda, lambda_d;
* the figures of :mod:`controllers.plots` (unless ``--no-figures``).

A previous run's results are never overwritten silently: if the directory already holds
results, the run goes to the first free sibling ``<out>-2``, ``<out>-3``, ... and says so;
``--overwrite`` replaces them instead. Every file is written to a temporary name first and
moved into place with :func:`os.replace`, so an interrupted run leaves no truncated file.

``wall_time_s`` is the time spent in the compiled loop; on a cold numba cache it includes
the compilation (about a minute).

Exit codes: 0 success, 1 the simulation failed, 2 bad command-line input.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

from controllers.phases import Phase
from controllers.results_io import atomic_write, filled
from controllers.scenarios import SCENARIOS, get_scenario
from sim.errors import ComplementarityGymError, ConfigError, SimulationError

#: Names of the data files a run writes (the figures are listed in controllers.plots).
DATA_FILES = ("cycles.json", "trajectory.npz", "trajectory.csv")

#: Per-cycle keys every cycle object of cycles.json carries.
CYCLE_KEYS = ("cycle", "tau0", "t0", "t_f", "t_d", "lambda_I", "n_impacts", "V_tau0",
              "V_t0_minus", "sigma_V_first", "sigma_V_rest", "V_t_f", "H", "max_penetration",
              "clean_detachment")


# ----------------------------------------------------------------------------------------
# command line
# ----------------------------------------------------------------------------------------
def _scenario_name(text: str) -> str:
    try:
        get_scenario(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a whole number of cycles >= 1, got {text!r}.") from None
    if value < 1:
        raise argparse.ArgumentTypeError(
            f"expected a number of cycles >= 1, got {value}. Each cycle is one period of "
            f"the circle (10 s in the presets).")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a time step in seconds (a number > 0, e.g. 1e-4), got {text!r}."
        ) from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(
            f"expected a finite time step > 0 [s] (e.g. 1e-4), got {value}.")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m controllers.evaluate",
        description="Run a [MB08] tracking-control scenario; print the per-cycle table and "
                    "write cycles.json, trajectory.npz/.csv and the figures.")
    p.add_argument("--scenario", type=_scenario_name, default="floor",
                   metavar="{" + ",".join(SCENARIOS) + "}",
                   help="preset task (default: %(default)s)")
    p.add_argument("--cycles", type=_positive_int, default=3, metavar="N",
                   help="number of periods of the circle to simulate, >= 1 "
                        "(default: %(default)s)")
    p.add_argument("--h", type=_positive_float, default=None, metavar="H",
                   help="time step [s] (default: the scenario's, 1e-4 for the presets)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output directory (default: outputs/<scenario>)")
    p.add_argument("--json", action=argparse.BooleanOptionalAction, default=False,
                   help="print only the cycles.json object to stdout")
    p.add_argument("--figures", action=argparse.BooleanOptionalAction, default=True,
                   help="write the PNG figures (--no-figures skips them)")
    p.add_argument("--overwrite", action=argparse.BooleanOptionalAction, default=False,
                   help="replace the results already in --out instead of writing to a new "
                        "numbered sibling directory")
    return p


# ----------------------------------------------------------------------------------------
# output directory and atomic files
# ----------------------------------------------------------------------------------------
def result_files() -> tuple[str, ...]:
    """Names of every file a run may write into its directory."""
    from controllers.plots import FIGURE_FILES
    return DATA_FILES + FIGURE_FILES


def has_results(directory: Path) -> bool:
    return any((directory / name).exists() for name in result_files())


def claim_out_dir(out: Path, overwrite: bool) -> Path:
    """The directory this run writes into (created).

    ``out`` itself if it holds no results or ``overwrite`` (then the old result files are
    removed, so that a run without figures does not leave stale ones); else the first
    sibling ``<out>-2``, ``<out>-3``, ... that holds none.
    """
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out must be a directory, but {str(out)!r} is a file; choose "
                          f"another path.")
    if overwrite or not has_results(out):
        out.mkdir(parents=True, exist_ok=True)
        if overwrite:
            for name in result_files():
                (out / name).unlink(missing_ok=True)
        return out
    k = 2
    while True:
        cand = out.with_name(f"{out.name}-{k}")
        try:
            cand.mkdir(parents=True)  # exclusive: two concurrent runs never share a dir
            return cand
        except FileExistsError:
            if cand.is_dir() and not has_results(cand):
                return cand
        k += 1


# ----------------------------------------------------------------------------------------
# the report
# ----------------------------------------------------------------------------------------
def jit_compiled() -> bool | None:
    """Whether this process compiled the closed loop instead of loading numba's cache
    (then ``wall_time_s`` is mostly compilation); None if numba does not say."""
    try:
        from controllers.entries import CLOSED_LOOP
        return CLOSED_LOOP.compiled_here
    except (ImportError, AttributeError):
        return None


def jsonable(x):
    """``x`` with numpy scalars/arrays made Python and NaN/inf made None (JSON null)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    return x


def summary(result, scenario: str) -> dict:
    """The cycles.json object of a run."""
    steps = int(result.steps)
    wall = float(result.wall_time)
    return jsonable({
        "scenario": scenario,
        "h": result.sim_config.h,
        "walls": list(result.wall_names),
        "t_end": result.t_end,
        "steps": steps,
        "wall_time_s": wall,
        "steps_per_s": steps / wall if wall > 0 else None,
        "jit_compiled": jit_compiled(),
        "cycles": result.cycle_table(),
    })


def _fmt(x, spec: str) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "NO"
    return format(x, spec)


#: (header, key in the transition dict, format) of the plain table.
_COLUMNS = (
    ("walls", "walls", ""), ("tau0 [s]", "tau0", ".4f"), ("t0 [s]", "t0", ".4f"),
    ("t_f [s]", "t_f", ".4f"), ("t_d [s]", "t_d", ".4f"), ("lambda_I [s]", "lambda_I", ".4f"),
    ("n_i", "n_impacts", "d"), ("V(tau0)", "V_tau0", ".3e"),
    ("sigma_V 1st", "sigma_V_first", ".3e"), ("sigma_V rest", "sigma_V_rest", ".3e"),
    ("H [m]", "H", ".3e"), ("max pen [m]", "max_penetration", ".2e"),
)


def format_table(cycles: list[dict]) -> str:
    """One line per transition I_k (several per cycle with several walls); the clean
    detachment of the cycle on its first line ('-': no detachment within the run)."""
    head = ["cycle"] + [c[0] for c in _COLUMNS] + ["clean det."]
    rows = []
    for cyc in cycles:
        for j, tr in enumerate(cyc["transitions"]):
            cells = [str(cyc["cycle"]) if j == 0 else ""]
            for _, key, spec in _COLUMNS:
                v = tr[key]
                cells.append("+".join(v) if key == "walls" else _fmt(v, spec))
            cells.append(_fmt(cyc["clean_detachment"], "") if j == 0 else "")
            rows.append(cells)
    widths = [max(len(r[i]) for r in [head] + rows) for i in range(len(head))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in [head] + rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------
# files
# ----------------------------------------------------------------------------------------
def trajectory_arrays(result, scenario: str) -> dict[str, np.ndarray]:
    """Everything trajectory.npz holds."""
    arrays = {f: np.asarray(getattr(result.trace, f)) for f in result.trace._fields}
    for which in ("q", "qd", "qs", "ref"):
        arrays[f"xy_{which}"] = result.task_xy(which)
    arrays["scenario"] = np.array(scenario)
    arrays["h"] = np.array(result.sim_config.h)
    arrays["wall_names"] = np.array(result.wall_names, dtype=str)
    arrays["phase_names"] = np.array([p.name for p in Phase], dtype=str)
    return arrays


def write_csv(f, result) -> None:
    tr = result.trace
    xy, xyd = result.task_xy("q"), result.task_xy("qd")
    names = result.wall_names
    w = csv.writer(f)
    w.writerow(["t", "phase", "V", "x", "y", "x_d", "y_d"]
               + [f"gap_{n}" for n in names] + [f"lambda_{n}" for n in names]
               + [f"lambda_d_{n}" for n in names])
    phase_names = [p.name for p in Phase]
    g = ".9g"
    for k in range(tr.t.shape[0]):
        nums = [tr.V[k], xy[k, 0], xy[k, 1], xyd[k, 0], xyd[k, 1],
                *tr.gap[k], *tr.lam[k], *tr.lam_d[k]]
        w.writerow([format(tr.t[k], ".6f"), phase_names[tr.phase[k]]]
                   + [format(v, g) for v in nums])


def write_results(result, scenario: str, out_dir: Path, report: dict,
                  figures: bool) -> list[Path]:
    """Write the data files (and the figures) of ``result`` into ``out_dir``."""
    arrays = trajectory_arrays(result, scenario)
    text = json.dumps(report, indent=2, allow_nan=False) + "\n"
    paths = [
        atomic_write(out_dir / "cycles.json", lambda f: f.write(text), mode="w"),
        atomic_write(out_dir / "trajectory.npz", lambda f: np.savez_compressed(f, **arrays)),
        atomic_write(out_dir / "trajectory.csv", lambda f: write_csv(f, result), mode="w"),
    ]
    if figures:
        from controllers.plots import make_figures
        paths += make_figures(result, out_dir, name=scenario)
    return paths


# ----------------------------------------------------------------------------------------
# main
# ----------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from controllers.scenarios import run_scenario

    scenario = get_scenario(args.scenario)
    out = args.out if args.out is not None else Path("outputs") / args.scenario
    try:
        out_dir = claim_out_dir(out, args.overwrite)
    except (ConfigError, OSError) as exc:
        parser.error(f"cannot use --out {str(out)!r}: {exc}")
    log = sys.stderr if args.json else sys.stdout
    if out_dir != out:
        print(f"{out} already holds results; writing to {out_dir} instead "
              f"(--overwrite replaces them).", file=log)
    try:
        result = run_scenario(scenario, cycles=args.cycles, h=args.h)
    except SimulationError as exc:
        print(f"error: the {args.scenario} run failed: {exc}", file=sys.stderr)
        return 1
    except ComplementarityGymError as exc:
        # a refusal (the task or a value): the message alone and status 2, as argparse does
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2
    result = filled(result)
    report = summary(result, args.scenario)
    report["out_dir"] = str(out_dir)
    paths = write_results(result, args.scenario, out_dir, report, args.figures)
    if args.json:
        print(json.dumps(report, allow_nan=False))
        return 0
    print(f"scenario {args.scenario}: {scenario.description}")
    print(f"h = {report['h']:g} s, {args.cycles} cycle(s), t_end = {result.t_end:.3f} s, "
          f"walls: {', '.join(result.wall_names)}\n")
    print(format_table(report["cycles"]))
    print(f"\nwrote {len(paths)} files to {out_dir}/: {', '.join(p.name for p in paths)}")
    sps = report["steps_per_s"]
    print(f"{report['steps']} steps in {report['wall_time_s']:.3f} s"
          + (f" ({sps:.3g} steps/s)" if sps else "")
          + (" -- includes numba compilation (cold cache)" if report["jit_compiled"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
