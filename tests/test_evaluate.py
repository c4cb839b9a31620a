"""``python -m controllers.evaluate``: the command line, its files and its figures.

A subprocess smoke test of a one-cycle floor run (exit code, the JSON on stdout, the files
and the PNGs), the never-overwrite rule and ``--overwrite``, and the error contract on bad
input (exit code 2, a message naming what was expected and what was given). The numba
cache makes every run after the first a couple of seconds.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controllers.evaluate import (
    CYCLE_KEYS,
    DATA_FILES,
    atomic_write,
    claim_out_dir,
    jsonable,
    main,
)
from controllers.plots import FIGURE_FILES

ROOT = Path(__file__).resolve().parents[1]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TOP_KEYS = ("scenario", "h", "cycles", "steps", "wall_time_s", "steps_per_s")
#: cycle entries that must be finite numbers for a floor cycle (t_d and the clean
#: detachment are null: the floor's detachment instant is the end of the one-cycle run)
FINITE_CYCLE_KEYS = ("tau0", "t0", "t_f", "lambda_I", "V_tau0", "V_t0_minus",
                     "sigma_V_first", "sigma_V_rest", "V_t_f", "H", "max_penetration")


def evaluate(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "controllers.evaluate", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=900, check=False)


@pytest.fixture(scope="module")
def floor_run(tmp_path_factory):
    """One cycle of the floor scenario with figures: (out dir, process, parsed stdout)."""
    out = tmp_path_factory.mktemp("evaluate") / "floor"
    proc = evaluate("--scenario", "floor", "--cycles", "1", "--json", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out, proc, json.loads(proc.stdout)


# ----------------------------------------------------------------------------------------
# smoke test
# ----------------------------------------------------------------------------------------
def test_json_stdout_has_the_required_keys_and_finite_numbers(floor_run):
    _, _, report = floor_run
    for key in TOP_KEYS:
        assert key in report, f"missing top-level key {key!r}"
    assert report["scenario"] == "floor"
    assert report["h"] == pytest.approx(1e-4)
    # one cycle (10 s) plus the last take-off (epsilon = 0.1 s) and 0.1 s, at h = 1e-4
    assert report["steps"] == round((10.0 + 0.1 + 0.1) / 1e-4)
    for key in ("wall_time_s", "steps_per_s"):
        assert isinstance(report[key], float) and math.isfinite(report[key])
        assert report[key] > 0
    assert len(report["cycles"]) == 1
    cyc = report["cycles"][0]
    for key in (*CYCLE_KEYS, "transitions"):
        assert key in cyc, f"missing cycle key {key!r}"
    for key in FINITE_CYCLE_KEYS:
        assert isinstance(cyc[key], float) and math.isfinite(cyc[key]), (key, cyc[key])
    assert cyc["cycle"] == 0
    assert cyc["tau0"] < cyc["t0"] < cyc["t_f"]
    assert cyc["lambda_I"] == pytest.approx(cyc["t_f"] - cyc["tau0"])
    assert isinstance(cyc["n_impacts"], int) and cyc["n_impacts"] >= 2
    assert cyc["transitions"][0]["walls"] == ["floor"]


def test_cycles_json_is_the_printed_object(floor_run):
    out, _, report = floor_run
    assert json.loads((out / "cycles.json").read_text()) == report


def test_out_dir_holds_the_data_files_and_five_valid_pngs(floor_run):
    import matplotlib.image

    out, _, _ = floor_run
    assert len(FIGURE_FILES) == 5
    for name in (*DATA_FILES, *FIGURE_FILES):
        assert (out / name).is_file(), f"{name} was not written"
    for name in FIGURE_FILES:
        data = (out / name).read_bytes()
        assert data[:8] == PNG_SIGNATURE, f"{name} is not a PNG"
        assert len(data) > 1000, f"{name} is only {len(data)} bytes"
        img = matplotlib.image.imread(out / name)
        assert img.ndim == 3 and min(img.shape[:2]) > 200, (name, img.shape)
        assert float(img.std()) > 0.01, f"{name} is blank"
    assert not list(out.glob(".*.tmp")), "a temporary file was left behind"


def test_trajectory_npz_and_csv_agree(floor_run):
    out, _, _ = floor_run
    with np.load(out / "trajectory.npz") as z:
        t = z["t"]
        assert str(z["scenario"]) == "floor"
        assert float(z["h"]) == pytest.approx(1e-4)
        assert list(z["wall_names"]) == ["floor"]
        for key in ("phase", "V", "theta", "q", "qd", "qs", "gap", "lam", "lam_d",
                    "lam_design", "u", "impact"):
            assert z[key].shape[0] == t.size, key
        for key in ("xy_q", "xy_qd", "xy_qs", "xy_ref"):
            assert z[key].shape == (t.size, 2), key
    assert np.all(np.diff(t) > 0), "the trace must hold only filled rows"
    with open(out / "trajectory.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t", "phase", "V", "x", "y", "x_d", "y_d", "gap_floor",
                       "lambda_floor", "lambda_d_floor"]
    assert len(rows) - 1 == t.size
    assert {r[1] for r in rows[1:]} >= {"FREE", "APPROACH", "IMPACTS", "CONSTRAINED"}
    assert float(rows[-1][0]) == pytest.approx(t[-1], abs=1e-6)


# ----------------------------------------------------------------------------------------
# never overwrite silently
# ----------------------------------------------------------------------------------------
def test_second_run_goes_to_a_sibling_and_overwrite_replaces(tmp_path):
    out = tmp_path / "run"
    args = ("--cycles", "1", "--no-figures", "--json", "--out", str(out))
    first = evaluate(*args)
    assert first.returncode == 0, first.stderr
    assert json.loads(first.stdout)["out_dir"] == str(out)
    (out / "gap.png").write_bytes(b"stale figure of an older run")
    before = (out / "cycles.json").read_bytes()

    second = evaluate(*args)
    assert second.returncode == 0, second.stderr
    sibling = tmp_path / "run-2"
    assert json.loads(second.stdout)["out_dir"] == str(sibling)
    assert "already holds results" in second.stderr and str(sibling) in second.stderr
    assert (sibling / "cycles.json").is_file()
    assert (out / "cycles.json").read_bytes() == before
    assert (out / "gap.png").exists()

    third = evaluate(*args, "--overwrite")
    assert third.returncode == 0, third.stderr
    assert json.loads(third.stdout)["out_dir"] == str(out)
    assert not (tmp_path / "run-3").exists()
    assert (out / "cycles.json").stat().st_mtime_ns > (sibling / "cycles.json").stat().st_mtime_ns
    assert not (out / "gap.png").exists(), "--overwrite must not keep an older run's figure"


def test_claim_out_dir_skips_siblings_with_results(tmp_path):
    out = tmp_path / "floor"
    assert claim_out_dir(out, overwrite=False) == out
    (out / "cycles.json").write_text("{}")
    (tmp_path / "floor-2").mkdir()
    (tmp_path / "floor-2" / "trajectory.npz").write_bytes(b"x")
    assert claim_out_dir(out, overwrite=False) == tmp_path / "floor-3"
    (out / "notes.txt").write_text("mine")
    assert claim_out_dir(out, overwrite=True) == out
    assert not (out / "cycles.json").exists()
    assert (out / "notes.txt").read_text() == "mine", "only result files are removed"


def test_atomic_write_leaves_no_partial_file(tmp_path):
    target = tmp_path / "cycles.json"
    target.write_text("old")

    def fail(f):
        f.write("half")
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError, match="interrupted"):
        atomic_write(target, fail, mode="w")
    assert target.read_text() == "old"
    assert list(tmp_path.iterdir()) == [target]
    atomic_write(target, lambda f: f.write("new"), mode="w")
    assert target.read_text() == "new"
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask, "not the usual file mode"


def test_jsonable_turns_nan_and_numpy_into_json():
    obj = jsonable({"a": np.float64("nan"), "b": np.int64(3), "c": [np.inf, 1.5],
                    "d": np.array([1.0, np.nan]), "e": np.bool_(True), "f": None})
    assert obj == {"a": None, "b": 3, "c": [None, 1.5], "d": [1.0, None], "e": True,
                   "f": None}
    json.dumps(obj, allow_nan=False)


# ----------------------------------------------------------------------------------------
# bad input
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(("argv", "message"), [
    (["--cycles", "0"], r"--cycles: expected a number of cycles >= 1, got 0"),
    (["--cycles", "two"], r"--cycles: expected a whole number of cycles >= 1, got 'two'"),
    (["--h", "-1"], r"--h: expected a finite time step > 0 \[s\].*got -1\.0"),
    (["--h", "nan"], r"--h: expected a finite time step > 0 \[s\].*got nan"),
    (["--scenario", "flor"], r"unknown scenario 'flor'.*Did you mean 'floor'\?"),
])
def test_bad_input_is_a_usage_error(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage:")
    assert re.search(message, err), err


def test_bad_scenario_from_the_shell_exits_2_with_a_suggestion():
    proc = evaluate("--scenario", "flor")
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert "Did you mean 'floor'?" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_no_import_cycle_between_evaluate_and_plots():
    """plots draws, evaluate runs and writes: plots imports neither evaluate nor the CLI;
    both share controllers.results_io."""
    src = (ROOT / "controllers" / "plots.py").read_text()
    assert "controllers.evaluate" not in src and "import evaluate" not in src


def test_the_library_does_not_import_the_experiments():
    """Imports flow one way (experiments -> controllers): only the two CLI aliases mention
    experiments, under ``if __name__ == "__main__"``."""
    for path in sorted((ROOT / "controllers").glob("*.py")):
        text = path.read_text()
        if path.name in ("reproduce.py", "sweep.py"):
            head, _, _ = text.partition('if __name__ == "__main__":')
            assert "from experiments" not in head, path
        else:
            assert "experiments" not in text.replace("experiments/", ""), path
