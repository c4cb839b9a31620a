"""The §8 reproduction CLI and the cached parallel sweep it runs on.

* ``python -m controllers.reproduce --quick`` (the alias of ``experiments.reproduce``) end
  to end in a temporary folder: every table
  cell is a finite number or an explicit recorded failure/skip, ``tables.json`` holds the
  paper and ours side by side, every figure is a valid PNG that matplotlib reads back;
* the cache: an interrupted sweep resumes (only missing cells are recomputed), a truncated
  or tampered entry is set aside and recomputed, ``clear_cache`` removes only entries;
* a local dask.distributed cluster through ``--backend dask`` gives the loky results;
* the verdict rules give the paper's conclusions on the paper's own numbers.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments import plan, sweep
from experiments import tables as repro_tables
from experiments.sweep import Cell, SweepError, TraceSpec, clear_cache, run_sweep

ROOT = Path(__file__).resolve().parent.parent
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def warm():
    """Compile (or load) the closed-loop kernels once in this process; skips the sweep's
    tests without its joblib (the ``sweep`` extra)."""
    pytest.importorskip("joblib", reason="the sweep needs the 'sweep' extra")
    sweep.warm_up()


# ----------------------------------------------------------------------------------------
# --quick end to end
# ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def quick_run(tmp_path_factory, warm):
    out = tmp_path_factory.mktemp("repro")
    proc = subprocess.run(
        [sys.executable, "-m", "controllers.reproduce", "--quick", "--out", str(out),
         "--jobs", "2", "--no-progress"],
        cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, proc


def test_quick_writes_report_tables_and_figures(quick_run):
    out, proc = quick_run
    md = (out / "REPRODUCTION.md").read_text()
    assert "--quick" in md and "QUICK" in md
    for title in ("Table 1", "Table 2", "Table 3", "Verdicts", "Why the two rows differ",
                  "Constants the paper does not print", "corner", "Theorem 1, cycle by cycle",
                  "contradicts itself", "faithful", "relies on depth_min"):
        assert title in md, title
    assert "Verdicts:" in proc.stdout


def test_quick_tables_json_paper_beside_ours(quick_run):
    out, _ = quick_run
    doc = json.loads((out / "reproduction" / "tables.json").read_text())
    tables = doc["tables"]
    expected = {f"table{i}_{s}" for i in (1, 2, 3) for s in ("floor", "corner")}
    expected |= {f"table{i}_floor_{c}" for i in (1, 2, 3) for c in plan.CONFIGS if c != "ours"}
    assert expected <= set(tables)
    for name, table in tables.items():
        assert table["cells"], name
        n_ok = 0
        for c in table["cells"]:
            assert {"paper", "ours", "status", "error"} <= set(c), (name, c)
            assert c["status"] in ("ok", "failed", "skipped"), c
            if c["status"] == "ok":
                assert isinstance(c["ours"], (int, float)) and math.isfinite(c["ours"]), c
                n_ok += 1
            else:
                assert c["ours"] is None and c["error"], c
            if c["status"] == "skipped":  # quick mode leaves out only h < 1e-4
                assert c["h"] < 1e-4, c
        assert n_ok > 0, name
    # the paper's numbers sit beside ours in the floor tables
    t1 = tables["table1_floor"]
    lam = repro_tables.pick(t1, quantity="lambda_I0", wall="floor", h=1e-4)
    assert lam["paper"] == 0.9536 and lam["status"] == "ok"
    n = repro_tables.pick(tables["table2_floor"], quantity="n_i", wall="floor", e=0.95, h=1e-3)
    assert n["paper"] == 32 and isinstance(n["ours"], int)
    h3 = repro_tables.pick(tables["table3_floor"], quantity="H", wall="floor", gamma2=55.0)
    assert h3["paper"] == 0.00056
    assert doc["verdicts"] and all(v["ours"] in ("holds", "does not hold", "undetermined")
                                   for v in doc["verdicts"])


def test_quick_figures_are_valid_pngs(quick_run):
    import matplotlib.image as mpimg

    out, _ = quick_run
    fig_dir = out / "reproduction" / "figures"
    for name in plan.FIGURES:
        path = fig_dir / name
        assert path.is_file(), name
        data = path.read_bytes()
        assert len(data) > 10_000 and data[:8] == PNG_SIGNATURE, name
        img = mpimg.imread(path)
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 400, name
        assert float(np.std(img)) > 0.01, f"{name} is blank"


# ----------------------------------------------------------------------------------------
# the cache: resume, corruption, clearing
# ----------------------------------------------------------------------------------------
def _cells():
    base = {"reference.period": 5.0, "controller.gamma1": 25.0}
    cells = [Cell("floor", {**base, "controller.gamma2": g2}, h=1e-3, duration=3.0)
             for g2 in (30.0, 55.0)]
    cells.append(Cell("floor", base, h=1e-3, duration=3.0,
                      trace=TraceSpec(dt=1e-3, fields=("gap", "phase"))))
    return cells


def _first(res):
    r = res["transitions"][0]
    return r["lambda_I"], r["n_impacts"], r["H"]


def test_resume_recomputes_only_the_missing_cell(tmp_path, warm):
    cells = _cells()
    first = run_sweep(cells, cache_dir=tmp_path, backend="loky", n_jobs=2, progress=False)
    assert len(first.computed) == 3 and not first.cached and not first.failed
    again = run_sweep(cells, cache_dir=tmp_path, backend="loky", n_jobs=2, progress=False)
    assert again.computed == [] and len(again.cached) == 3
    for c in cells:
        assert _first(again[c]) == _first(first[c])
    np.testing.assert_array_equal(again[cells[2]]["_trace"]["gap"],
                                  first[cells[2]]["_trace"]["gap"])
    victim = first.keys[cells[1]]
    (tmp_path / f"{victim}.json").unlink()
    third = run_sweep(cells, cache_dir=tmp_path, backend="loky", n_jobs=2, progress=False)
    assert third.computed == [victim] and len(third.cached) == 2
    assert _first(third[cells[1]]) == _first(first[cells[1]])


def test_truncated_or_tampered_cache_entry_is_recomputed(tmp_path, warm):
    cells = _cells()
    first = run_sweep(cells, cache_dir=tmp_path, backend="threading", n_jobs=2,
                      progress=False)
    k0, k2 = first.keys[cells[0]], first.keys[cells[2]]
    p0 = tmp_path / f"{k0}.json"
    p0.write_bytes(p0.read_bytes()[: len(p0.read_bytes()) // 2])  # a write cut short
    npz = tmp_path / f"{k2}.npz"
    npz.write_bytes(npz.read_bytes()[:-20])  # the trace no longer matches its checksum
    with pytest.warns(UserWarning, match="unusable"):
        again = run_sweep(cells, cache_dir=tmp_path, backend="threading", n_jobs=2,
                          progress=False)
    assert sorted(again.computed) == sorted([k0, k2]) and len(again.cached) == 1
    assert (tmp_path / f"{k0}.json.corrupt").exists()  # set aside, not silently deleted
    assert _first(again[cells[0]]) == _first(first[cells[0]])
    np.testing.assert_array_equal(again[cells[2]]["_trace"]["gap"],
                                  first[cells[2]]["_trace"]["gap"])
    # and the rewritten entries are good again
    third = run_sweep(cells, cache_dir=tmp_path, backend="threading", progress=False)
    assert third.computed == []


def test_clear_cache_removes_only_entries(tmp_path, warm):
    cells = _cells()[:1]
    run_sweep(cells, cache_dir=tmp_path, backend="threading", progress=False)
    keep = tmp_path / "notes.txt"
    keep.write_text("mine")
    assert clear_cache(tmp_path) == 1
    assert keep.read_text() == "mine" and sorted(tmp_path.iterdir()) == [keep]
    assert clear_cache(tmp_path / "missing") == 0


def test_failed_cell_is_recorded_not_raised(tmp_path, warm):
    bad = Cell("floor", {"controller.gamma1": -1.0}, h=1e-3, duration=1.0)
    res = run_sweep([bad], cache_dir=tmp_path, backend="threading", progress=False)
    r = res[bad]
    assert r["ok"] is False and "gamma1 must be a finite number > 0" in r["error"]
    assert res.failed == [res.keys[bad]]
    again = run_sweep([bad], cache_dir=tmp_path, backend="threading", progress=False)
    assert again.computed == []  # a deterministic failure is cached like a result


def test_cell_keys_and_validation():
    a = Cell("floor", {"controller.gamma2": 30.0, "walls.e": 0.5}, h=1e-4)
    b = Cell("floor", {"walls.e": 0.5, "controller.gamma2": 30.0}, h=1e-4)
    assert a == b and a.key() == b.key() and len(a.key()) == 64
    assert a.key() != Cell("floor", {"controller.gamma2": 30.0, "walls.e": 0.5},
                           h=1e-5).key()
    with pytest.raises(SweepError, match="group.field"):
        Cell("floor", {"gamma2": 3.0})
    with pytest.raises(SweepError, match="Did you mean controller.gamma2"):
        Cell("floor", {"controller.gama2": 3.0}).build()
    with pytest.raises(SweepError, match="stop must be one of"):
        Cell("floor", stop="never")
    with pytest.raises(SweepError, match="Did you mean 'gap'"):
        TraceSpec(fields=("gapp",))


def test_unknown_or_missing_backend_says_how_to_fix():
    pytest.importorskip("joblib", reason="the sweep needs the 'sweep' extra")
    with pytest.raises(SweepError, match="Did you mean 'dask'"), \
            sweep.parallel_backend("dsk", 1):
        pass
    try:
        import ray  # noqa: F401
    except ImportError:
        with pytest.raises(SweepError, match="pip install"), \
                sweep.parallel_backend("ray", 1):
            pass


# ----------------------------------------------------------------------------------------
# dask
# ----------------------------------------------------------------------------------------
def test_dask_backend_gives_the_loky_results(tmp_path, warm):
    distributed = pytest.importorskip("dask.distributed")
    argv = ["floor", "--set", "controller.gamma2=30.0,55.0", "--set", "reference.period=5.0",
            "--h", "1e-3", "--duration", "4.5", "--no-progress"]
    loky_json, dask_json = tmp_path / "loky.json", tmp_path / "dask.json"
    assert sweep.main([*argv, "--backend", "loky", "--json", str(loky_json)]) == 0
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        assert sweep.main([*argv, "--backend", "dask", "--scheduler",
                           cluster.scheduler_address, "--json", str(dask_json)]) == 0
    lk, dk = json.loads(loky_json.read_text()), json.loads(dask_json.read_text())
    assert len(lk) == len(dk) == 2
    for a, b in zip(lk, dk, strict=True):
        assert a["key"] == b["key"] and a["result"]["ok"] and b["result"]["ok"]
        assert a["result"]["transitions"] == b["result"]["transitions"]
        assert a["result"]["transitions"][0]["t_f"] is not None


# ----------------------------------------------------------------------------------------
# the verdict rules on the paper's own numbers
# ----------------------------------------------------------------------------------------
def test_verdict_rules_agree_with_the_paper_on_its_numbers():
    lam = [plan.PAPER_T1_LAMBDA[h] for h in plan.H_ALL]
    assert repro_tables.check_converges(lam)[0] == "holds"
    assert repro_tables.check_converges([0.9, 0.5, 0.2, 0.1])[0] == "does not hold"
    assert repro_tables.check_converges(lam[:2])[0] == "undetermined"
    ve, _, vh, _ = repro_tables.check_ni({e: list(v) for e, v in plan.PAPER_T2.items()})
    assert (ve, vh) == ("holds", "holds")
    assert repro_tables.check_ni({0.2: [3, 2], 0.5: [4, 5]})[2] == "does not hold"
    assert repro_tables.check_gamma2(plan.PAPER_T3)[0] == "holds"
    assert repro_tables.check_gamma1({5.0: 0.1, 10.0: 0.05, 20.0: 0.01})[0] == "holds"
    assert repro_tables.check_gamma1({5.0: 0.1, 10.0: 0.2})[0] == "does not hold"


def test_quick_provenance_and_fallback_labels(quick_run):
    """The stamp names the code (commit, tree hash, dirty flag); without
    SimConfig.standard_newton every standard-law cell is labelled a fallback."""
    from experiments.impact_law import standard_newton_available

    out, _ = quick_run
    doc = json.loads((out / "reproduction" / "tables.json").read_text())
    meta = doc["meta"]
    assert {"commit", "tree", "dirty", "standard_newton"} <= set(meta)
    md = (out / "REPRODUCTION.md").read_text()
    assert f"tree `{meta['tree']}`" in md
    assert ("**dirty**" in md) == bool(meta["dirty"])
    cells = [c for c in doc["tables"]["table1_floor_faithful"]["cells"] if c["status"] == "ok"]
    assert cells
    if standard_newton_available():
        assert not any("fallback" in c for c in cells)
    else:
        assert all("fallback" in c for c in cells) and "FALLBACK" in md.upper()


def test_slopes_on_the_papers_numbers():
    """Table 2's per-decade slope: the paper's own e = 0.7 row (9, 16, 23, 29) gains 6.7
    impacts per decade, vs 1/log10(1/0.7) = 6.46 for a bouncing ball."""
    empty = {"cells": []}
    res = repro_tables.table2_slopes({"table2_floor": empty, "table2_floor_faithful": empty})
    row = next(r for r in res["rows"] if r["e"] == 0.7)
    assert row["paper"]["slope"] == pytest.approx(6.7, abs=1e-9)
    assert row["bouncing_ball"] == pytest.approx(1 / math.log10(1 / 0.7), rel=1e-12)
    assert row["paper"]["offset"] == pytest.approx(9.2, abs=1e-9)  # the fit at h = 1e-3


def test_attribution_arithmetic():
    """total = faithful - ours, each option = (ours + option) - ours, interaction = the
    rest."""
    def t(v):
        return {"cells": [{"quantity": "lambda_I0", "wall": "floor", "h": 1e-4,
                           "ours": v}]}
    tabs = {}
    for i in (1, 2, 3):
        tabs[f"table{i}_floor"] = t(1.0) if i == 1 else {"cells": []}
        tabs[f"table{i}_floor_faithful"] = t(1.5) if i == 1 else {"cells": []}
        for k, v in zip(plan.OPTIONS, (1.1, 1.0, 1.3), strict=True):
            tabs[f"table{i}_floor_ours+{k}"] = t(v) if i == 1 else {"cells": []}
    row = repro_tables.attribution(tabs)["cells"][0]
    assert row["total"] == pytest.approx(0.5)
    assert row["by_option"] == pytest.approx(dict(zip(plan.OPTIONS, (0.1, 0.0, 0.3),
                                                      strict=True)))
    assert row["interaction"] == pytest.approx(0.1)


def test_tracking_error_metric_on_any_numpy():
    """Fig. 11's metric ∫ ||q - q_d|| dt over [0, τ0), by the trapezoidal rule, on numpy 1.x
    (np.trapz) and 2.x (np.trapezoid): errors 0, 1, 2 m at t = 0, 1, 2 s before τ0 = 2.5 s
    give 0.5 + 1.5 = 2 m·s; the sample at t = 3 s (error 5 m) is after τ0."""
    t = np.array([0.0, 1.0, 2.0, 3.0])
    q_xy = np.array([[0.0, 0.0], [3.0, 4.0], [1.2, 1.6], [3.0, 4.0]])
    qd_xy = np.array([[0.0, 0.0], [3.0, 3.0], [0.0, 0.0], [0.0, 0.0]])
    res = {"ok": True, "_trace": {"t": t, "q_xy": q_xy, "qd_xy": qd_xy},
           "transitions": [{"tau0": 2.5}]}
    assert repro_tables.tracking_error_metric(res) == 2.0
    assert repro_tables.tracking_error_metric({"ok": False}) is None
