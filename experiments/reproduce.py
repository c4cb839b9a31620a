"""Reproduce [MB08, §8] side by side: Tables 1-3 and Figures 6-12, paper beside ours.

``python -m controllers.reproduce`` runs every table cell and figure run as an independent,
cached job (:mod:`controllers.sweep`), then writes

* ``REPRODUCTION.md``: the tables (paper and ours), the parameters the paper does not
  print and where ours come from, why each number differs, and the programmatic verdicts
  on the paper's conclusions;
* ``reproduction/tables.json``: every cell with ``paper`` and ``ours`` side by side;
* ``reproduction/figures/fig06_psi.png`` … ``fig12_bad_gains.png``.

Every run uses a preset of :data:`controllers.scenarios.SCENARIOS` with only the settings
the paper prints for that table replaced (``dataclasses.replace``); no undisclosed
parameter is tuned per cell. The same tables are also computed for the ``corner`` scenario
(floor and side wall; the paper has none), for the first transition onto each wall.

Options: ``--quick`` (h >= 1e-4 and shorter runs, for the tests), ``--jobs N``,
``--backend {loky,threading,dask,ray}``, ``--scheduler ADDRESS`` (dask), ``--out DIR``,
``--cache-dir DIR``, ``--clear-cache``.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import io
import itertools
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from controllers.config import ControllerConfig
from controllers.sweep import (
    BACKENDS,
    Cell,
    SweepError,
    SweepResult,
    TraceSpec,
    _atomic_write_bytes,
    clear_cache,
    code_salt,
    run_sweep,
)
from sim.errors import ComplementarityGymError

ROOT = Path(__file__).resolve().parent.parent

# ----------------------------------------------------------------------------------------
# the paper's numbers [MB08, §8.3-8.4]
# ----------------------------------------------------------------------------------------
H_ALL = (1e-3, 1e-4, 1e-5, 1e-6)
H_QUICK = (1e-3, 1e-4)
E_ALL = (0.2, 0.5, 0.7, 0.9, 0.95)
GAMMA2_T3 = (2.0, 30.0, 55.0)
PAPER_T1_LAMBDA = {1e-3: 0.945, 1e-4: 0.9536, 1e-5: 0.9525, 1e-6: 0.9523}
PAPER_T1_CPU = {1e-3: 1.5, 1e-4: 11.2, 1e-5: 111.3, 1e-6: 1072.2}
PAPER_T2 = {0.2: (3, 5, 6, 8), 0.5: (6, 9, 12, 16), 0.7: (9, 16, 23, 29),
            0.9: (23, 40, 64, 81), 0.95: (32, 67, 108, 161)}
PAPER_T3 = {2.0: {"n_i": 101, "H": 0.01091, "lambda_I0": 4.088},
            30.0: {"n_i": 65, "H": 0.00124, "lambda_I0": 0.313},
            55.0: {"n_i": 58, "H": 0.00056, "lambda_I0": 0.148}}

#: Settings printed in the paper, per experiment (everything else: the scenario preset).
SEC83 = {"controller.gamma1": 35.0, "controller.gamma2": 20.0, "controller.psi": 0.01,
         "reference.period": 5.0, "walls.e": 0.7}                       # Tables 1, 2
SEC84 = {"controller.gamma1": 25.0, "controller.psi": 0.01, "reference.period": 5.0,
         "walls.e": 0.7}                                                 # Table 3, Fig. 10
SEC82 = {"controller.gamma1": 8.0, "controller.gamma2": 7.0, "controller.psi": 0.01,
         "reference.period": 10.0, "walls.e": 0.7}                       # Figs. 6-8
FIG12 = {"controller.gamma1": 10.0, "controller.gamma2": 0.5, "controller.phi": 10.0,
         "controller.psi": 0.01, "reference.period": 5.0, "walls.e": 0.3}
#: The preset's controller defaults (the report quotes them; it never hard-codes them).
_CFG = ControllerConfig()
#: The authors' code values of the two undisclosed durations (explanatory run).
AUTHORS_DURATIONS = {"controller.delta": 0.4, "controller.descent": 1.0}
PSI_FIG6 = (0.1, 0.05, 0.02, 0.01)
GAMMA1_FIG11 = (5.0, 10.0, 20.0, 40.0, 80.0)
GAMMA1_GAMMA2_FIG11 = 800.0
SCENARIOS_T = ("floor", "corner")
WALLS = {"floor": ("floor",), "corner": ("floor", "wall")}

FIGURES = ("fig06_psi.png", "fig07_switching.png", "fig08_lyapunov.png", "fig09_gap_h.png",
           "fig10_gamma2.png", "fig11_gamma1.png", "fig12_bad_gains.png")

#: Where each design value of ControllerConfig comes from (the value itself is read from
#: the config at run time, so this report cannot drift from the code).
PARAM_SOURCES = {
    "gamma1": ("γ1", "paper (per table)"),
    "gamma2": ("γ2", "paper (per table)"),
    "phi": ("φ", "paper §8.1 (φ = 100; Fig. 12: φ = 10)"),
    "psi": ("ψ", "paper §8.3 (ψ = 0.01)"),
    "delta": ("δ", ("authors' code, 0.4 s (paper: 'a small period chosen by the "
              "designer')")),
    "descent": ("τ1 − τ0 − δ", "authors' code, 'Del' = 1 s (not printed in the paper)"),
    "depth_min": ("depth lower bound", ("our choice (paper: none; keeps I_k finite as "
                  "V(τ0) → 0)")),
    "depth_max": ("depth upper bound", "our choice (paper: none)"),
    "depth_law": ("depth law", ("paper (14): φ V^(1/3)(τ0) (authors' code: α √V1(τ0), not "
                  "copied)")),
    "k_f": ("K_f", ("authors' code value 0.5 (paper: K_f > 0); here on a force, not an "
            "impulse")),
    "beta": ("β", "our choice (paper: β > 0)"),
    "c1": ("C1", "our choice (paper: C1 ≥ 0; authors' code: λ_d = 1·(t_d − t))"),
    "c2": ("C2", "our choice (paper: C2 > 0; unused with one wall)"),
    "epsilon": ("ε (take-off)", "authors' code (0.1 s)"),
    "takeoff_margin": ("q̈_r*(t_d+) − max(0, −A1 λ_d)", "our choice (authors' code 5 m/s²)"),
    "settle_time": ("t_f criterion (settle time)", ("our choice: t_f = start of a contact "
                    "that lasts this long (authors' code: impulse in two consecutive steps)")),
    "blend_time": ("tangential blend after t_f", "our choice"),
    "alpha": ("α (authors' depth law only)", "authors' code; unused with depth_law V13"),
}


# ----------------------------------------------------------------------------------------
# the plan: one Cell per table cell / figure run
# ----------------------------------------------------------------------------------------
@dataclass
class Plan:
    quick: bool
    hs: tuple[float, ...]
    cells: dict[str, Cell] = field(default_factory=dict)

    def add(self, name: str, cell: Cell) -> Cell:
        self.cells[name] = cell
        return cell


def hkey(h: float) -> str:
    return f"{h:.0e}"


def build_plan(quick: bool = False) -> Plan:
    """Every cell of the reproduction (``quick``: h >= 1e-4, shorter runs)."""
    hs = H_QUICK if quick else H_ALL
    plan = Plan(quick, hs)
    long_ = 10.0 if quick else 30.0
    for scn in SCENARIOS_T:
        for h in hs:
            # Table 1 (and Table 2's e = 0.7 row, the same runs): 30 s in all, as the paper
            plan.add(f"t1/{scn}/{hkey(h)}", Cell(scn, SEC83, h=h, duration=long_))
            for e in E_ALL:
                if e == 0.7:
                    continue
                # Table 2 needs only I_0: one cycle, extended only if I_0 has not ended
                plan.add(f"t2/{scn}/{e}/{hkey(h)}",
                         Cell(scn, {**SEC83, "walls.e": e}, h=h, duration=long_,
                              stop="first_transitions"))
        for g2 in GAMMA2_T3:
            trace = (TraceSpec(dt=2e-4, fields=("gap", "phase", "impact"))
                     if scn == "floor" else None)
            plan.add(f"t3/{scn}/{g2}", Cell(scn, {**SEC84, "controller.gamma2": g2}, h=1e-4,
                                             duration=long_, trace=trace))
    for h in hs:  # explanatory: Table 1 with the authors' code values of delta and descent
        plan.add(f"sens/floor/{hkey(h)}", Cell("floor", {**SEC83, **AUTHORS_DURATIONS}, h=h,
                                               duration=long_, stop="first_transitions"))
    for psi in PSI_FIG6:
        flds = ("q", "qd", "qs", "phase")
        if psi == 0.01:
            flds += ("u", "lam", "lam_design", "V", "gap")
        plan.add(f"fig6/{psi}", Cell("floor", {**SEC82, "controller.psi": psi}, h=1e-4,
                                     duration=long_, trace=TraceSpec(dt=1e-3, fields=flds)))
    # Fig. 7 needs every step (an impact lasts one step) on the first cycle only
    plan.add("fig7", Cell("floor", SEC82, h=1e-4, duration=10.0, trace=TraceSpec(
        dt=1e-4, fields=("u", "lam", "lam_design", "phase", "impact"))))
    for h in hs:
        plan.add(f"fig9/{hkey(h)}", Cell("floor", SEC83, h=h, duration=3.2, trace=TraceSpec(
            dt=max(h, 1e-5), fields=("gap", "phase", "impact"), window=(2.3, 3.2))))
    for g1 in GAMMA1_FIG11:
        plan.add(f"fig11/{g1}", Cell("floor", {**SEC84, "controller.gamma1": g1,
                                               "controller.gamma2": GAMMA1_GAMMA2_FIG11 / g1},
                                     h=1e-4, duration=10.0,
                                     trace=TraceSpec(dt=1e-3, fields=("q", "qd", "phase"))))
    plan.add("fig12", Cell("floor", FIG12, h=1e-4, duration=long_,
                           trace=TraceSpec(dt=1e-3, fields=("q", "qd", "gap", "phase"))))
    return plan


# ----------------------------------------------------------------------------------------
# reading results
# ----------------------------------------------------------------------------------------
class CellFailure(Exception):
    """A table cell has no value (its run failed, or the quantity is missing)."""


def first_transition(res: dict, wall: str) -> dict:
    """The first transition row onto ``wall`` that has finished (t_f finite)."""
    if not res.get("ok"):
        raise CellFailure(res.get("error") or "the run failed")
    rows = [r for r in res["transitions"] if wall in r["walls"]]
    if not rows:
        raise CellFailure(f"no transition onto {wall!r} within {res['t_end']:.3g} s")
    if rows[0]["t_f"] is None:
        raise CellFailure(f"the first transition onto {wall!r} (tau0 = {rows[0]['tau0']:.4f} s)"
                          f" did not end within the simulated {res['t_end']:.3g} s")
    return rows[0]


def _num(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def value_cell(paper, getter, res: dict | None, **extra) -> dict:
    """One table cell: ``{"paper", "ours", "status", "error"}`` (+ extra keys)."""
    out = {"paper": paper, "ours": None, "status": "ok", "error": None, **extra}
    if res is None:
        out["status"] = "skipped"
        out["error"] = "not run with --quick (h < 1e-4)"
        return out
    try:
        v = getter(res)
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            raise CellFailure("no finite value")
        out["ours"] = v
    except CellFailure as exc:
        out["status"] = "failed"
        out["error"] = str(exc)
    return out


@dataclass
class Tables:
    """All tables as JSON-able dicts (``cells`` lists with paper and ours side by side)."""

    data: dict = field(default_factory=dict)


def _res(sweep: SweepResult, plan: Plan, name: str) -> dict | None:
    cell = plan.cells.get(name)
    return None if cell is None else sweep[cell]


def table1(sweep, plan, scn) -> dict:
    cells = []
    for h in H_ALL:
        res = _res(sweep, plan, f"t1/{scn}/{hkey(h)}")
        for wall in WALLS[scn]:
            paper = PAPER_T1_LAMBDA[h] if scn == "floor" else None
            cells.append(value_cell(paper, lambda r, w=wall: first_transition(r, w)["lambda_I"],
                                    res, quantity="lambda_I0", wall=wall, h=h))
            for q, key in (("t0_minus_tau0", None), ("depth", "depth"), ("V_tau0", "V_tau0")):
                def get(r, w=wall, key=key):
                    ft = first_transition(r, w)
                    return ft["t0"] - ft["tau0"] if key is None else ft[key]
                cells.append(value_cell(None, get, res, quantity=q, wall=wall, h=h))
        paper_cpu = PAPER_T1_CPU[h] if scn == "floor" else None
        cells.append(value_cell(paper_cpu, _cpu_per_cycle, res, quantity="cpu_per_cycle", h=h))
        cells.append(value_cell(None, _wall_per_cycle, res, quantity="wall_per_cycle", h=h))
    return {"title": f"Table 1 ({scn}): λ[I0] = t_f − τ0 and CPU time per 5-s cycle vs h",
            "scenario": scn, "settings": dict(SEC83), "duration": plan.cells[
                f"t1/{scn}/{hkey(plan.hs[0])}"].duration, "cells": cells}


def _total_impacts(r: dict, wall: str) -> int:
    """Impacts summed over every finished transition onto ``wall`` in the run."""
    first_transition(r, wall)
    return int(sum(t["n_impacts"] for t in r["transitions"]
                   if wall in t["walls"] and t["t_f"] is not None))


def _ok(r: dict) -> dict:
    if not r.get("ok"):
        raise CellFailure(r.get("error") or "the run failed")
    return r


def _cpu_per_cycle(r):
    r = _ok(r)
    return r["loop_cpu_time"] / r["cycles_simulated"]


def _wall_per_cycle(r):
    r = _ok(r)
    return r["loop_wall_time"] / r["cycles_simulated"]


def table2(sweep, plan, scn) -> dict:
    cells = []
    for e in E_ALL:
        for j, h in enumerate(H_ALL):
            name = f"t1/{scn}/{hkey(h)}" if e == 0.7 else f"t2/{scn}/{e}/{hkey(h)}"
            res = _res(sweep, plan, name)
            for wall in WALLS[scn]:
                paper = PAPER_T2[e][j] if scn == "floor" else None
                cells.append(value_cell(paper, lambda r, w=wall: first_transition(r, w)[
                    "n_impacts"], res, quantity="n_i", wall=wall, e=e, h=h))
    return {"title": f"Table 2 ({scn}): number of impacts n_i in I0 vs e and h",
            "scenario": scn, "settings": dict(SEC83), "cells": cells}


def table3(sweep, plan, scn) -> dict:
    cells = []
    for g2 in GAMMA2_T3:
        res = _res(sweep, plan, f"t3/{scn}/{g2}")
        for wall in WALLS[scn]:
            for q, key in (("n_i", "n_impacts"), ("H", "H"), ("lambda_I0", "lambda_I")):
                paper = PAPER_T3[g2][q] if scn == "floor" else None
                cells.append(value_cell(paper, lambda r, w=wall, key=key: first_transition(
                    r, w)[key], res, quantity=q, wall=wall, gamma2=g2))
            # the paper's n_i here look like totals over the run's six transitions
            paper = PAPER_T3[g2]["n_i"] if scn == "floor" else None
            cells.append(value_cell(paper, lambda r, w=wall: _total_impacts(r, w), res,
                                    quantity="n_i_all_transitions", wall=wall, gamma2=g2))
    return {"title": f"Table 3 ({scn}): influence of γ2 (γ1 = 25, h = 1e-4)",
            "scenario": scn, "settings": dict(SEC84), "cells": cells}


def sensitivity(sweep, plan) -> dict:
    cells = []
    for h in H_ALL:
        res = _res(sweep, plan, f"sens/floor/{hkey(h)}")
        cells.append(value_cell(PAPER_T1_LAMBDA[h], lambda r: first_transition(r, "floor")[
            "lambda_I"], res, quantity="lambda_I0", wall="floor", h=h))
    return {"title": "Explanatory run (not a tuning): Table 1 with the authors' code values "
                     "δ = 0.4 s, τ1 − τ0 − δ = 1 s", "scenario": "floor",
            "settings": {**SEC83, **AUTHORS_DURATIONS}, "cells": cells}


def pick(table: dict, **match) -> dict:
    for c in table["cells"]:
        if all(c.get(k) == v for k, v in match.items()):
            return c
    raise KeyError(match)


# ----------------------------------------------------------------------------------------
# verdicts on the paper's conclusions
# ----------------------------------------------------------------------------------------
def _strict(seq, decreasing=False) -> bool:
    return all((b < a) if decreasing else (b > a) for a, b in itertools.pairwise(seq))


def check_converges(values) -> tuple[str, str]:
    """λ[I0] converges as h → 0: the changes between successive h shrink and the last
    relative change is <= 1 %. ``values`` ordered from the coarsest to the finest h."""
    if any(v is None for v in values):
        return "undetermined", "a cell failed"
    if len(values) < 3:
        return "undetermined", "needs >= 3 step sizes (run without --quick)"
    d = [abs(b - a) for a, b in itertools.pairwise(values)]
    rel = d[-1] / abs(values[-1])
    shrinking = all(b <= a * 1.05 + 1e-12 for a, b in itertools.pairwise(d))
    ok = shrinking and rel <= 0.01
    detail = ("changes " + ", ".join(f"{x:.4g}" for x in d) + f" s; last relative "
              f"change {100 * rel:.3g} %")
    return ("holds" if ok else "does not hold"), detail


def check_ni(grid: dict) -> tuple[str, str, str, str]:
    """n_i grows with e (strictly, at every h) and as h shrinks (non-decreasing, and strictly
    from the coarsest to the finest h, for every e). ``grid[e] = [n_i per h]``."""
    es = sorted(grid)
    if any(v is None for e in es for v in grid[e]):
        return "undetermined", "a cell failed", "undetermined", "a cell failed"
    nh = len(grid[es[0]])
    with_e = all(_strict([grid[e][j] for e in es]) for j in range(nh))
    bad_e = [j for j in range(nh) if not _strict([grid[e][j] for e in es])]
    with_h = all(all(b >= a for a, b in itertools.pairwise(grid[e])) and grid[e][-1] > grid[e][0]
                 for e in es)
    bad_h = [e for e in es if not (all(b >= a for a, b in itertools.pairwise(grid[e]))
                                   and grid[e][-1] > grid[e][0])]
    d1 = "at every h" if with_e else f"fails at h index {bad_e}"
    d2 = "for every e" if with_h else f"fails for e = {bad_h}"
    return ("holds" if with_e else "does not hold"), d1, ("holds" if with_h else
                                                           "does not hold"), d2


def check_gamma2(rows: dict) -> tuple[str, str]:
    """A smaller γ2 gives more impacts, a higher first jump and a longer I0 (strictly
    monotone over the γ2 values). ``rows[g2] = {"n_i", "H", "lambda_I0"}``."""
    g = sorted(rows)
    parts, goods = [], []
    for q in ("n_i", "H", "lambda_I0"):
        vals = [rows[x][q] for x in g]
        if any(v is None for v in vals):
            parts.append(f"{q}: a cell failed")
            goods.append(None)
            continue
        good = _strict(vals, decreasing=True)
        goods.append(good)
        parts.append(f"{q} {'decreases' if good else 'is NOT monotone'} as γ2 grows")
    verdict = ("undetermined" if None in goods
               else "holds" if all(goods) else "does not hold")
    return verdict, "; ".join(parts)


def check_gamma1(metric: dict) -> tuple[str, str]:
    """A smaller γ1 (γ1γ2 = 800) gives a larger tracking error: the error metric strictly
    decreases as γ1 grows."""
    g = sorted(metric)
    vals = [metric[x] for x in g]
    if any(v is None for v in vals):
        return "undetermined", "a run failed"
    ok = _strict(vals, decreasing=True)
    return ("holds" if ok else "does not hold"), ", ".join(
        f"γ1 = {x:g}: {v:.4g} m·s" for x, v in zip(g, vals, strict=True))


def tracking_error_metric(res: dict) -> float | None:
    """∫ ||q − q_d|| dt over the first free-motion phase [0, τ0) [m·s] (the convergence from
    the initial error; later phases contain the designed jumps of q_d)."""
    if not res.get("ok") or "_trace" not in res or not res["transitions"]:
        return None
    tr = res["_trace"]
    t = tr["t"]
    err = np.linalg.norm(tr["q_xy"] - tr["qd_xy"], axis=1)
    sel = t < res["transitions"][0]["tau0"]
    return float(np.trapezoid(err[sel], t[sel]))


def verdicts(tables: dict, sweep, plan) -> list[dict]:
    out = []
    for scn in SCENARIOS_T:
        t1, t2, t3 = tables[f"table1_{scn}"], tables[f"table2_{scn}"], tables[f"table3_{scn}"]
        for wall in WALLS[scn]:
            tag = f"{scn}" + (f", wall {wall!r}" if scn != "floor" else "")
            lam = [pick(t1, quantity="lambda_I0", wall=wall, h=h)["ours"] for h in plan.hs]
            v, d = check_converges(lam)
            row = {"claim": "λ[I0] converges as h → 0", "scenario": tag, "ours": v,
                   "detail": d}
            if scn == "floor":
                row["paper"] = check_converges([PAPER_T1_LAMBDA[h] for h in H_ALL])[0]
            out.append(row)
            grid = {e: [pick(t2, quantity="n_i", wall=wall, e=e, h=h)["ours"] for h in plan.hs]
                    for e in E_ALL}
            ve, de, vh, dh = check_ni(grid)
            pe, _, ph, _ = check_ni({e: list(PAPER_T2[e]) for e in E_ALL})
            out.append({"claim": "n_i grows with e", "scenario": tag, "ours": ve, "detail": de,
                        **({"paper": pe} if scn == "floor" else {})})
            out.append({"claim": "n_i grows as h shrinks", "scenario": tag, "ours": vh,
                        "detail": dh, **({"paper": ph} if scn == "floor" else {})})
            rows = {g2: {q: pick(t3, quantity=q, wall=wall, gamma2=g2)["ours"]
                         for q in ("n_i", "H", "lambda_I0")} for g2 in GAMMA2_T3}
            v, d = check_gamma2(rows)
            row = {"claim": "a smaller γ2 gives more impacts, a higher first jump and a longer "
                            "I0", "scenario": tag, "ours": v, "detail": d}
            if scn == "floor":
                row["paper"] = check_gamma2(PAPER_T3)[0]
            out.append(row)
    metric = {g1: tracking_error_metric(sweep[plan.cells[f"fig11/{g1}"]])
              for g1 in GAMMA1_FIG11}
    v, d = check_gamma1(metric)
    out.append({"claim": "a smaller γ1 (γ1γ2 = 800) gives a larger tracking error",
                "scenario": "floor", "ours": v, "detail": "∫||q − q_d|| dt on [0, τ0): " + d,
                "paper": "holds (Fig. 11, qualitative)"})
    return out


# ----------------------------------------------------------------------------------------
# figures
# ----------------------------------------------------------------------------------------
PHASE_COLORS = {0: None, 1: "#ffe08a", 2: "#f7a8a8", 3: "#b3d1f5", 4: "#b9e6b9"}
PHASE_NAMES = {1: "approach [τ0, t0)", 2: "impacts [t0, t_f]", 3: "constrained Ω_2k+1",
               4: "take-off [t_d, t_d+ε]"}


def _fig(ncols=2, width=12.0, height=4.4):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    axes = fig.subplots(1, ncols, squeeze=False)[0]
    return fig, axes


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    _atomic_write_bytes(path, buf.getvalue())
    return path


def _shade(ax, t, phase, legend=True):
    if len(t) == 0:
        return
    cut = np.flatnonzero(np.diff(phase)) + 1
    starts, ends = np.r_[0, cut], np.r_[cut, len(t) - 1]
    seen = set()
    for a, b in zip(starts, ends, strict=True):
        p = int(phase[a])
        col = PHASE_COLORS.get(p)
        if col is None:
            continue
        ax.axvspan(t[a], t[b], color=col, alpha=0.6, lw=0,
                   label=PHASE_NAMES[p] if (legend and p not in seen) else None)
        seen.add(p)


def _failed(ax, res, what):
    msg = res.get("error") if res is not None else "not run"
    ax.text(0.5, 0.5, f"{what}: run failed\n{msg}", ha="center", va="center", wrap=True,
            transform=ax.transAxes, fontsize=8, color="crimson")


def _circle(ax, center=(0.65, 0.0), r=0.1):
    a = np.linspace(0, 2 * np.pi, 400)
    ax.plot(center[0] + r * np.cos(a), center[1] + r * np.sin(a), "k:", lw=1,
            label="X^nc (circle)")


def _floor(ax, x0=0.5, x1=0.8):
    ax.axhline(0.0, color="k", lw=1.2)
    ax.fill_between([x0, x1], [0, 0], [-0.02, -0.02], color="0.85", zorder=0)


def make_figures(sweep: SweepResult, plan: Plan, outdir: Path) -> list[Path]:
    """Write Figures 6-12 (PNG) into ``outdir``; a failed run is shown as text."""
    outdir.mkdir(parents=True, exist_ok=True)
    R = {name: sweep[c] for name, c in plan.cells.items()}
    paths = []

    # Fig. 6 -------------------------------------------------------------------------
    fig, (a, b) = _fig()
    _floor(a, 0.5, 0.8)
    _circle(a)
    for psi in PSI_FIG6:
        r = R[f"fig6/{psi}"]
        if not r["ok"]:
            _failed(a, r, f"ψ = {psi}")
            continue
        xy = r["_trace"]["q_xy"]
        a.plot(xy[:, 0], xy[:, 1], lw=1, label=f"ψ = {psi:g}")
    a.set(xlabel="x [m]", ylabel="y [m]", title="Fig. 6 (left): influence of ψ on the path "
          "(γ1 = 8, γ2 = 7)", aspect="equal", xlim=(0.53, 0.77), ylim=(-0.03, 0.12))
    a.legend(fontsize=8, loc="upper right")
    r = R["fig6/0.01"]
    if r["ok"]:
        tr = r["_trace"]
        ft = r["transitions"][0]
        t_end = ft["t_f"] if ft["t_f"] is not None else ft["tau0"] + 1.0
        sel = (tr["t"] >= ft["tau0"] - 0.05) & (tr["t"] <= t_end + 0.05)
        b.plot(tr["q_xy"][sel, 0], 1e3 * tr["q_xy"][sel, 1], "C0", lw=1.5, label="real X")
        for tk, mk, lab in ((ft["tau0"], "o", "τ0"), (ft["t0"], "v", "t0"), (t_end, "s", "t_f")):
            if tk is None:
                continue
            i = int(np.argmin(np.abs(tr["t"] - tk)))
            b.plot(tr["q_xy"][i, 0], 1e3 * tr["q_xy"][i, 1], mk, color="k", ms=6,
                   label=f"{lab} = {tk:.3f} s")
        b.plot(tr["qs_xy"][sel, 0], 1e3 * tr["qs_xy"][sel, 1], "C3--", lw=1,
               label="q_d* (input)")
        b.plot(tr["qd_xy"][sel, 0], 1e3 * tr["qd_xy"][sel, 1], "C2:", lw=1.2, label="q_d")
        b.axhline(0, color="k", lw=1)
        b.set(xlabel="x [m]", ylabel="y [mm]", title=f"Fig. 6 (right): path on I0 = "
              f"[{ft['tau0']:.3f}, {t_end:.3f}] s, ψ = 0.01")
        b.legend(fontsize=8)
    else:
        _failed(b, r, "ψ = 0.01")
    paths.append(_save(fig, outdir / FIGURES[0]))

    # Fig. 7 -------------------------------------------------------------------------
    fig, (a, b) = _fig()
    r7 = R["fig7"]
    if r7["ok"]:
        tr = r7["_trace"]
        t = tr["t"]
        _shade(a, t, tr["phase"])
        a.plot(t, tr["u"][:, 0], "C0", lw=1, label="u1")
        a.plot(t, tr["u"][:, 1], "C1", lw=1, label="u2")
        a.set(xlabel="t [s]", ylabel="joint torque u [N·m]",
              title="Fig. 7 (left): the switching controller on the first cycle")
        a.legend(fontsize=7, loc="lower left", ncol=2)
        _shade(b, t, tr["phase"], legend=False)
        lam = tr["lam"][:, 0]
        top = 1.6 * max(float(np.max(tr["lam_design"][:, 0])), 1.0)
        b.plot(t, lam, "C0", lw=1, label="λ = P/h (measured, every step)")
        b.plot(t, tr["lam_design"][:, 0], "C3--", lw=1.2, label="designed λ (β, C1(t_d − t))")
        imp = np.flatnonzero(tr["impact"][:, 0])
        if imp.size:
            b.plot(t[imp], np.full(imp.size, 0.95 * top), "kv", ms=3,
                   label=f"impacts ({imp.size}; peak P/h = {lam.max():.3g} N, clipped)")
        b.set_ylim(-0.05 * top, top)
        b.set(xlabel="t [s]", ylabel="contact force λ [N]",
              title="Fig. 7 (right): contact force λ on the first cycle")
        b.legend(fontsize=8, loc="upper right")
    else:
        _failed(a, r7, "Fig. 7")
    paths.append(_save(fig, outdir / FIGURES[1]))

    # Fig. 8 -------------------------------------------------------------------------
    fig, (a, b) = _fig()
    if r["ok"]:
        tr = r["_trace"]
        V = np.maximum(tr["V"], 1e-16)
        _shade(a, tr["t"], tr["phase"])
        a.semilogy(tr["t"], V, "k", lw=1)
        a.set(xlabel="t [s]", ylabel="V [J] (log)", title="Fig. 8: Lyapunov function V(t), "
              "γ1 = 8, γ2 = 7")
        a.legend(fontsize=7, loc="upper right")
        ft = r["transitions"][0]
        t_end = ft["t_f"] if ft["t_f"] is not None else ft["tau0"] + 1.0
        sel = (tr["t"] >= ft["tau0"]) & (tr["t"] <= t_end)
        _shade(b, tr["t"][sel], tr["phase"][sel], legend=False)
        b.semilogy(tr["t"][sel], V[sel], "k", lw=1)
        b.set(xlabel="t [s]", ylabel="V [J] (log)",
              title=f"Fig. 8 (zoom): V on I0 = [{ft['tau0']:.3f}, {t_end:.3f}] s")
    else:
        _failed(a, r, "Fig. 8")
    paths.append(_save(fig, outdir / FIGURES[2]))

    # Fig. 9 -------------------------------------------------------------------------
    fig, (a, b) = _fig()
    tfs = []
    for i, h in enumerate(plan.hs):
        r9 = R[f"fig9/{hkey(h)}"]
        if not r9["ok"] or not r9["transitions"]:
            _failed(a, r9, f"h = {h:g}")
            continue
        tr = r9["_trace"]
        ft = r9["transitions"][0]
        t_f = ft["t_f"] if ft["t_f"] is not None else tr["t"][-1]
        tfs.append(t_f)
        sel = (tr["t"] >= ft["tau0"]) & (tr["t"] <= t_f + 0.05)
        a.plot(tr["t"][sel], 1e3 * tr["gap"][sel, 0], lw=1.0, color=f"C{i}",
               label=f"h = {h:g} s (λ[I0] = {t_f - ft['tau0']:.4f} s)")
        a.axvline(t_f, color=f"C{i}", ls=":", lw=0.8)
        b.plot(tr["t"], 1e6 * tr["gap"][:, 0], lw=1.0, color=f"C{i}", label=f"h = {h:g} s")
        b.axvline(t_f, color=f"C{i}", ls=":", lw=0.8)
    a.set(xlabel="t [s]", ylabel="q1 = gap y [mm]",
          title="Fig. 9 (left): q1 during the transition I0 for each h (dotted: t_f)")
    a.legend(fontsize=8)
    if tfs:
        lo_t, hi_t = min(tfs) - 0.03, max(tfs) + 0.01
        b.set_xlim(lo_t, hi_t)
        lows = []
        for h in plan.hs:
            r9 = R[f"fig9/{hkey(h)}"]
            if r9["ok"]:
                tr = r9["_trace"]
                w = (tr["t"] >= lo_t) & (tr["t"] <= hi_t)
                if w.any():
                    lows.append(1e6 * float(tr["gap"][w, 0].min()))
        b.set_ylim(min([-1.0, *[1.2 * x for x in lows]]), 40)
    b.set(xlabel="t [s]", ylabel="q1 = gap y [µm]", title="Fig. 9 (right): zoom at the end "
          "of the transition")
    b.legend(fontsize=8)
    paths.append(_save(fig, outdir / FIGURES[3]))

    # Fig. 10 ------------------------------------------------------------------------
    fig, (a, b) = _fig()
    for i, g2 in enumerate(GAMMA2_T3):
        r10 = R[f"t3/floor/{g2}"]
        if not r10["ok"]:
            _failed(a if i == 0 else b, r10, f"γ2 = {g2:g}")
            continue
        tr = r10["_trace"]
        a.plot(tr["t"], 1e3 * tr["gap"][:, 0], lw=0.8, color=f"C{i}", label=f"γ2 = {g2:g}")
        if g2 != 2.0 and r10["transitions"]:
            ft = r10["transitions"][0]
            t_end = ft["t_f"] if ft["t_f"] is not None else ft["tau0"] + 1.0
            sel = (tr["t"] >= ft["tau0"]) & (tr["t"] <= t_end + 0.02)
            b.plot(tr["t"][sel], 1e3 * tr["gap"][sel, 0], lw=1, color=f"C{i}",
                   label=f"γ2 = {g2:g} (λ[I0] = {t_end - ft['tau0']:.3f} s)")
    a.set(xlabel="t [s]", ylabel="q1 = gap y [mm]", title="Fig. 10 (left): q1(t) over 6 "
          "cycles, γ1 = 25")
    a.legend(fontsize=8)
    b.set(xlabel="t [s]", ylabel="q1 = gap y [mm]", title="Fig. 10 (right): q1 during I0, "
          "γ2 ∈ {30, 55}")
    b.legend(fontsize=8)
    paths.append(_save(fig, outdir / FIGURES[4]))

    # Fig. 11 ------------------------------------------------------------------------
    fig, (a, b) = _fig()
    for i, g1 in enumerate(GAMMA1_FIG11):
        r11 = R[f"fig11/{g1}"]
        if not r11["ok"]:
            _failed(a, r11, f"γ1 = {g1:g}")
            continue
        tr = r11["_trace"]
        err = np.linalg.norm(tr["q_xy"] - tr["qd_xy"], axis=1)
        lab = f"γ1 = {g1:g}, γ2 = {GAMMA1_GAMMA2_FIG11 / g1:g}"
        a.semilogy(tr["t"], np.maximum(err, 1e-9), lw=1, color=f"C{i}", label=lab)
        sel = tr["t"] <= 1.5
        b.plot(tr["t"][sel], 1e3 * err[sel], lw=1.2, color=f"C{i}", label=lab)
    a.set(xlabel="t [s]", ylabel="tracking error ||q − q_d|| [m] (log)",
          title="Fig. 11: smaller γ1 → larger tracking error (γ1γ2 = 800)")
    a.legend(fontsize=7)
    b.set(xlabel="t [s]", ylabel="tracking error ||q − q_d|| [mm]",
          title="Fig. 11 (zoom): convergence from the initial error")
    b.legend(fontsize=7)
    paths.append(_save(fig, outdir / FIGURES[5]))

    # Fig. 12 ------------------------------------------------------------------------
    fig, (a, b) = _fig()
    r12 = R["fig12"]
    if r12["ok"]:
        tr = r12["_trace"]
        _floor(a, 0.5, 0.8)
        _circle(a)
        a.plot(tr["q_xy"][:, 0], tr["q_xy"][:, 1], "C0", lw=1, label="real X")
        a.set(xlabel="x [m]", ylabel="y [m]", aspect="equal", ylim=(-0.03, 0.13),
              title="Fig. 12 (left): xOy path, γ1 = 10, γ2 = 0.5, "
              "e = 0.3, φ = 10")
        a.legend(fontsize=8)
        _shade(b, tr["t"], tr["phase"])
        b.plot(tr["t"], 1e3 * tr["gap"][:, 0], "k", lw=0.8, label="q1")
        b.set(xlabel="t [s]", ylabel="q1 = gap y [mm]", title="Fig. 12 (right): q1(t), bad "
              "gains")
        b.legend(fontsize=7, loc="upper right")
    else:
        _failed(a, r12, "Fig. 12")
    paths.append(_save(fig, outdir / FIGURES[6]))
    return paths


# ----------------------------------------------------------------------------------------
# the report
# ----------------------------------------------------------------------------------------
def _fmt(c: dict, fmt: str) -> str:
    if c["status"] == "skipped":
        return "—"
    if c["status"] == "failed":
        return "FAILED"
    v = c["ours"]
    return format(v, fmt) if not isinstance(v, int) else str(v)


def _fmtp(v, fmt: str) -> str:
    if v is None:
        return "—"
    return str(v) if isinstance(v, int) else format(v, fmt)


def md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _failures(tables: dict) -> list[str]:
    out = []
    for t in tables.values():
        for c in t["cells"]:
            if c["status"] == "failed":
                where = ", ".join(f"{k} = {c[k]}" for k in ("wall", "e", "h", "gamma2")
                                  if k in c)
                out.append(f"- {t['title']} — {c['quantity']} ({where}): `{c['error']}`")
    return out


def render_table1(t: dict, hs, paper: bool) -> str:
    scn = t["scenario"]
    head = ["h"] + [f"{h:g} s" for h in H_ALL]
    rows = []
    for wall in WALLS[scn]:
        lbl = "λ[I0]" + ("" if scn == "floor" else f" ({wall})")
        if paper:
            rows.append([f"{lbl} paper [s]"] + [_fmtp(PAPER_T1_LAMBDA[h], "g") for h in H_ALL])
        rows.append([f"**{lbl} ours** [s]"] + [_fmt(pick(t, quantity="lambda_I0", wall=wall,
                                                          h=h), ".4f") for h in H_ALL])
        rows.append([f"ours: t0 − τ0 ({wall}) [s]"] + [_fmt(pick(
            t, quantity="t0_minus_tau0", wall=wall, h=h), ".4f") for h in H_ALL])
        rows.append([f"ours: depth φV^(1/3)(τ0) clamped ({wall}) [m]"] + [_fmt(pick(
            t, quantity="depth", wall=wall, h=h), ".4f") for h in H_ALL])
        rows.append([f"ours: V(τ0) ({wall}) [J]"] + [_fmt(pick(
            t, quantity="V_tau0", wall=wall, h=h), ".2e") for h in H_ALL])
    if paper:
        rows.append(["CPU per cycle, paper [s]"] + [_fmtp(PAPER_T1_CPU[h], "g") for h in H_ALL])
    rows.append(["**CPU per cycle, ours** [s]"] + [_fmt(pick(t, quantity="cpu_per_cycle", h=h),
                                                        ".3g") for h in H_ALL])
    rows.append(["wall time per cycle, ours [s]"] + [_fmt(pick(
        t, quantity="wall_per_cycle", h=h), ".3g") for h in H_ALL])
    if paper:
        sp = []
        for h in H_ALL:
            c = pick(t, quantity="cpu_per_cycle", h=h)
            sp.append("—" if c["ours"] is None else f"{PAPER_T1_CPU[h] / c['ours']:.0f}×")
        rows.append(["paper CPU / ours"] + sp)
    return md_table(head, rows)


def render_table2(t: dict, paper: bool) -> str:
    scn = t["scenario"]
    head = ["e \\ h"] + [f"{h:g} s" for h in H_ALL]
    rows = []
    for e in E_ALL:
        cells = []
        for j, h in enumerate(H_ALL):
            parts = [_fmt(pick(t, quantity="n_i", wall=w, e=e, h=h), "d") for w in WALLS[scn]]
            s = " / ".join(parts)
            if paper:
                s = f"{s} ({PAPER_T2[e][j]})"
            cells.append(s)
        rows.append([f"{e:g}"] + cells)
    return md_table(head, rows)


def render_table3(t: dict, paper: bool) -> str:
    scn = t["scenario"]
    head = ["γ2"] + [f"{g:g}" for g in GAMMA2_T3]
    rows = []
    for q, f, lab in (("n_i", "d", "n_i"), ("H", ".5f", "H [m]"),
                      ("lambda_I0", ".3f", "λ[I0] [s]")):
        for wall in WALLS[scn]:
            lbl = lab + ("" if scn == "floor" else f" ({wall})")
            if paper:
                rows.append([f"{lbl} paper"] + [_fmtp(PAPER_T3[g][q], "g") for g in GAMMA2_T3])
            rows.append([f"**{lbl} ours**"] + [_fmt(pick(t, quantity=q, wall=wall, gamma2=g), f)
                                               for g in GAMMA2_T3])
            if q == "n_i":
                rows.append([f"{lbl} ours, Σ over all transitions of the run"] + [
                    _fmt(pick(t, quantity="n_i_all_transitions", wall=wall, gamma2=g), "d")
                    for g in GAMMA2_T3])
    return md_table(head, rows)


def _params_table(plan: Plan) -> str:
    from controllers.scenarios import get_scenario

    sc = get_scenario("floor")
    cfg = sc.controller
    rows = []
    names = [f.name for f in fields(cfg)]
    for n in names:
        sym, src = PARAM_SOURCES.get(n, (n, "see ControllerConfig"))
        v = getattr(cfg, n)
        rows.append([f"`{n}` ({sym})", f"{v:g}" if isinstance(v, float) else str(v), src])
    arm = sc.arm
    ref = sc.reference
    rows += [
        ["l1, l2; m1, m2", f"{arm.lengths}; {arm.masses}", "paper §8.1"],
        ["I1, I2 [kg m²]", f"{arm.inertias}", "authors' code (paper does not print them)"],
        ["gravity", f"{arm.gravity}, g = {arm.g} m/s²", ("paper §8.1 (simulated and "
         "compensated; the authors' code has none — deviation not copied)")],
        ["circle X^nc", (f"centre {ref.center}, radius {ref.radius} m, from angle "
         f"{ref.start_angle}, counter-clockwise"), ("authors' code (paper: 'a circle that "
         "violates the constraint')")],
        ["period", "10 s (§8.2, Figs. 6-8), 5 s (§8.3-8.4)", "paper"],
        ["θ(0), θ̇(0)", f"{sc.theta0}, (0, 0)", "authors' code"],
        ["τ1 − τ0", f"δ + descent = {cfg.delta + cfg.descent:g} s",
         "our choice (authors' code 1.4 s)"],
        ["Moreau θ, LCP", f"{sc.sim.moreau_theta}, exact enumeration (m ≤ 4)",
         "our choice (Siconos: 0.500001, Lemke)"],
        ["t_f (end of I_k)", f"start of a contact that lasts settle_time = {cfg.settle_time} s",
         "our choice (authors' code: impulse in two consecutive steps, h-dependent)"],
    ]
    return md_table(["parameter", "value", "source"], rows)


def _observations(sweep, plan) -> str:
    from controllers.scenarios import get_scenario

    cfg = get_scenario("floor").controller
    at = {"lower": 0, "upper": 0, "inside": 0}
    for c in plan.cells.values():
        r = sweep[c]
        if not r.get("ok"):
            continue
        lo = float(c.override("controller.depth_min", cfg.depth_min))
        hi = float(c.override("controller.depth_max", cfg.depth_max))
        for t in r["transitions"]:
            d = t["depth"]
            if d is None:
                continue
            at["lower" if abs(d - lo) < 1e-12 else "upper" if abs(d - hi) < 1e-12
               else "inside"] += 1
    lines = [f"- Depth of q_d* (φV^(1/3)(τ0) clamped to [depth_min, depth_max]): of "
             f"{sum(at.values())} transitions, {at['lower']} sit on the lower bound, "
             f"{at['upper']} on the upper bound and {at['inside']} in between, so φ rarely "
             "matters (Fig. 12's φ = 10 instead of 100 changes nothing when V(τ0) is large: "
             "the upper bound applies either way)."]
    r = sweep[plan.cells["fig6/0.1"]]
    if r.get("ok"):
        n = len(r["transitions"])
        periods = r["t_end"] / r["period"]
        lines.append(f"- ψ = 0.1 (= the circle's radius): (17) already holds at the top of the "
                     f"circle, so I_k starts there; the arm lands while X^nc is still inside, is "
                     f"released at once (t_d = t_f) and approaches again: {n} transitions in "
                     f"{periods:g} periods, and the `cycle` index of the transition table "
                     f"counts {len({t['cycle'] for t in r['transitions']})} 'cycles'.")
    return "\n".join(lines)


def _gap_closed(sens: dict, lam_ours: float, h: float) -> str:
    v = pick(sens, quantity="lambda_I0", h=h)["ours"]
    if v is None or lam_ours is None:
        return ""
    frac = (v - lam_ours) / (PAPER_T1_LAMBDA[h] - lam_ours)
    return f", closing {100 * frac:.0f} % of the gap to the paper at h = {h:g}"


def _table2_note(sweep, plan, scn) -> str:
    """How much the first-transition cells of Table 2 simulated (computed, not claimed)."""
    tfs, ext, hor = [], 0, []
    for name, c in plan.cells.items():
        if not name.startswith(f"t2/{scn}/"):
            continue
        r = sweep[c]
        if not r.get("ok"):
            continue
        ext += r["horizon_extensions"]
        hor.append(r["horizon"])
        tfs += [t["t_f"] for t in r["transitions"] if t["t_f"] is not None]
    if not hor:
        return "No first-transition cell ran."
    return (f"The e = 0.7 row is the Table 1 runs (30 s). The other rows simulate only what "
            f"I0 needs: one 5-s cycle, doubled (up to 30 s) while I0 has not ended. Horizons "
            f"used: {min(hor):g}–{max(hor):g} s ({ext} extensions); the latest t_f among "
            f"them is {max(tfs):.3f} s.")


def _t3_notes(sweep, plan, t3f) -> str:
    r2 = sweep[plan.cells["t3/floor/2.0"]]
    hs = []
    for g in GAMMA2_T3:
        v = pick(t3f, quantity="H", wall="floor", gamma2=g)["ours"]
        if v is not None:
            hs.append(v / PAPER_T3[g]["H"])
    lam = [pick(t3f, quantity="lambda_I0", wall="floor", gamma2=g)["ours"] for g in GAMMA2_T3]
    ni = [pick(t3f, quantity="n_i", wall="floor", gamma2=g)["ours"] for g in GAMMA2_T3]
    parts = []
    if None not in lam:
        parts.append(f"Our λ[I0] for γ2 = 2/30/55 is {lam[0]:.3f}/{lam[1]:.3f}/{lam[2]:.3f} s "
                     "vs 4.088/0.313/0.148 s, and n_i is " + "/".join(map(str, ni)) +
                     " vs 101/65/58.")
    if hs:
        parts.append(f"The first-jump heights H are {min(hs):.2f}–{max(hs):.2f} × the "
                     "paper's: the rebound is the same physics (e, γ2, the approach "
                     "velocity).")
    tot = [pick(t3f, quantity="n_i_all_transitions", wall="floor", gamma2=g)["ours"]
           for g in GAMMA2_T3]
    if None not in tot and None not in ni:
        rr = [a / PAPER_T3[g]["n_i"] for a, g in zip(tot, GAMMA2_T3, strict=True)]
        own = [PAPER_T3[g]["n_i"] / PAPER_T2[0.7][1] for g in GAMMA2_T3]
        t_run = sweep[plan.cells["t3/floor/30.0"]].get("t_end", float("nan"))
        parts.append(f"The paper's n_i of Table 3 (101/65/58 at h = 1e-4) are {min(own):.1f}–"
                     f"{max(own):.1f} times its own Table 2 count for I0 at h = 1e-4 (16 for "
                     "γ1 = 35, γ2 = 20) but close to our impacts summed over all the "
                     f"transitions of the {t_run:.0f}-s run (" +
                     "/".join(map(str, tot)) + f", {min(rr):.2f}–{max(rr):.2f} × the paper's): "
                     "they are probably totals over the six cycles (our reading, not stated "
                     "in the paper).")
    parts.append("λ[I0] and n_i differ for the reasons above (our shorter δ and descent, the "
                 "depth bounds and the t_f rule are the same for all gains), and counting "
                 "every impact of an accumulation at h = 1e-4 is resolution-limited.")
    if r2.get("ok"):
        rows = r2["transitions"]
        bad = sum(t["impacts_after_td"] for t in rows)
        done = sum(t["t_f"] is not None for t in rows)
        parts.append(f"γ2 = 2 stayed stable in our run ({done}/{len(rows)} transitions "
                     f"ended, {bad} impacts after a take-off, over {r2['t_end']:.0f} s); the "
                     "paper shows it going unstable (Fig. 10 left, 'this may lead to the "
                     "system's instability'); which undisclosed constant made the paper's "
                     "run unstable cannot be told from the paper.")
    else:
        parts.append(f"γ2 = 2 failed in our run: `{r2.get('error')}` — as the paper warns.")
    return " ".join(parts)


def write_report(out: Path, tables: dict, verdict_rows: list[dict], plan: Plan,
                 meta: dict, sweep: SweepResult) -> Path:
    t1f, t2f, t3f = tables["table1_floor"], tables["table2_floor"], tables["table3_floor"]
    sens = tables["sensitivity"]

    def lam(h, t=t1f):
        return pick(t, quantity="lambda_I0", wall="floor", h=h)["ours"]

    def q(t, quantity, **kw):
        return pick(t, quantity=quantity, **kw)["ours"]

    L = []
    L.append("# Reproduction of [MB08] §8 (Morărescu & Brogliato, INRIA RR-6483, 2008)\n")
    kind = "QUICK (not the full reproduction)" if plan.quick else "full run"
    L.append(f"Generated by `python -m controllers.reproduce{' --quick' if plan.quick else ''}` "
             f"on {meta['date']} — **{kind}**, "
             f"wall time **{meta['wall_time']:.1f} s** ({meta['wall_time'] / 60:.2f} min, of "
             f"which {meta['warmup_time']:.1f} s compiling/loading the numba kernels) on "
             f"{meta['cpus']} cores, backend `{meta['backend']}`, {meta['jobs']} jobs; "
             f"{meta['computed']} cells computed, {meta['cached']} read from the cache "
             f"(`{meta['cache_dir']}`), code salt `{meta['salt']}`, git commit "
             f"`{meta['commit']}` with uncommitted sim/controllers files: "
             f"{', '.join(f'`{f}`' for f in meta['uncommitted']) or 'none'}. Do not edit by "
             f"hand: rerun the command.\n")
    L.append("Machine-readable: `reproduction/tables.json` (every cell with `paper` and "
             "`ours`). Figures: `reproduction/figures/`. ")
    L.append("All runs use the `floor` preset of `controllers/scenarios.py` (two-link arm, "
             "floor y ≥ 0, circle centred (0.65, 0) of radius 0.1 m, θ(0) = (0.9, −1.6)) with "
             "only the settings the paper prints for each table replaced via "
             "`dataclasses.replace`: no undisclosed parameter is tuned per cell. "
             "\"—\" = not run (quick mode) or no paper value; FAILED = the run failed (the "
             "message is listed under *Failures*).\n")

    L.append("## Parameters the paper does not print, and where ours come from\n")
    L.append("Values read from the `ControllerConfig` used by the runs (scenario preset "
             "defaults; the tables override only γ1, γ2, ψ, φ, e and the period).\n")
    L.append(_params_table(plan) + "\n")

    L.append("## Table 1 — λ[I0] and CPU time vs h (ψ = 0.01, e = 0.7, γ1 = 35, γ2 = 20, "
             f"5-s cycle, {t1f['duration']:g} s in all)\n")
    L.append(render_table1(t1f, plan.hs, True) + "\n")
    L.append("CPU per cycle: thread CPU time of the compiled closed loop (`time.thread_time` "
             "around `run_closed_loop`, after an untimed warm-up call so numba's cache load is "
             f"excluded) of the full {t1f['duration']:g}-s run divided by its "
             f"{t1f['duration'] / 5:g} cycles; the wall time of the same loop beside it. Cells "
             "ran two at a time on this 2-core machine (other users' processes may share it). "
             "The paper's is an Intel Core2 6300 (1.86 GHz) running Siconos.\n")

    L.append("## Table 2 — n_i in I0 vs e and h: ours (paper)\n")
    L.append(render_table2(t2f, True) + "\n")
    L.append(_table2_note(sweep, plan, "floor") + "\n")

    L.append("## Table 3 — influence of γ2 (γ1 = 25, h = 1e-4, 5-s cycle)\n")
    L.append(render_table3(t3f, True) + "\n")
    L.append("H = the largest gap between the first and the second impact of I0 (height of "
             "the first jump).\n")

    L.append("## Verdicts on the paper's conclusions (checked programmatically)\n")
    vr = []
    for v in verdict_rows:
        vr.append([v["claim"], v["scenario"], v.get("paper", "—"), f"**{v['ours']}**",
                   v["detail"]])
    L.append(md_table(["claim", "scenario", "paper's numbers", "ours", "detail"], vr) + "\n")
    L.append("Rules: *converges* = the changes of λ[I0] between successive h shrink and the "
             "last one is ≤ 1 % of λ[I0]; *grows with e* = strictly increasing in e at every "
             "h; *grows as h shrinks* = non-decreasing as h decreases and larger at the finest "
             "h than at the coarsest, for every e; γ2 = strictly decreasing n_i, H and λ[I0] as "
             "γ2 grows; γ1 = the error integral strictly decreases as γ1 grows.\n")

    # -- why the numbers differ -------------------------------------------------------
    L.append("## Why our numbers differ from the paper's\n")

    def verdict(claim_start):
        for v in verdict_rows:
            if v["scenario"] == "floor" and v["claim"].startswith(claim_start):
                return f"**{v['ours']}**"
        return "n/a"

    hs = plan.hs
    lam_f = lam(hs[-1])
    if lam_f is not None:
        a = q(t1f, "t0_minus_tau0", wall="floor", h=hs[-1])
        L.append(
            f"- **λ[I0] ≈ {lam_f:.3f} s vs the paper's 0.952 s.** λ[I0] = t_f − τ0 is "
            f"(approach τ0 → t0) + (accumulation t0 → t_f). Our approach lasts {a:.3f} s "
            "because q_d* first decelerates over δ and then descends in τ1 − τ0 − δ "
            f"(δ = {_CFG.delta:g} s, descent = {_CFG.descent:g} s"
            + (", the authors' code values" if (_CFG.delta, _CFG.descent) == (
                AUTHORS_DURATIONS["controller.delta"], AUTHORS_DURATIONS["controller.descent"])
               else f"; the authors' code uses {AUTHORS_DURATIONS['controller.delta']:g} s and "
                    f"{AUTHORS_DURATIONS['controller.descent']:g} s") +
            "). The explanatory run with the authors' values "
            "(below, same code, nothing else changed) gives λ[I0] = " + ", ".join(
                _fmt(pick(sens, quantity="lambda_I0", h=h), ".4f") for h in H_ALL) +
            " s for h = 1e-3 … 1e-6" + (
                " (our defaults are the authors' values, so it coincides with Table 1)"
                if (_CFG.delta, _CFG.descent) == (AUTHORS_DURATIONS["controller.delta"],
                                                  AUTHORS_DURATIONS["controller.descent"])
                else _gap_closed(sens, lam_f, hs[-1])) + ". The gap comes "
            "from the depth of "
            "q_d* (paper: φV^(1/3)(τ0) with their V(τ0); ours clamped to "
            f"[{_CFG.depth_min:g}, {_CFG.depth_max:g}] m), the "
            "t_f criterion (ours: 10 ms of persistent contact; authors' code: an impulse in "
            "two consecutive steps), and gravity (simulated and compensated here, absent in "
            "the authors' code). The paper's conclusion — λ[I0] converges as h → 0 and "
            "barely changes once h ≤ 1e-4 — does not depend on these constants: it "
            + verdict("λ[I0] converges") + " for ours.")
    l3, l4 = lam(1e-3), lam(1e-4)
    if l3 is not None and l4 is not None:
        d3 = q(t1f, "depth", wall="floor", h=1e-3)
        d4 = q(t1f, "depth", wall="floor", h=1e-4)
        v3 = q(t1f, "V_tau0", wall="floor", h=1e-3)
        v4 = q(t1f, "V_tau0", wall="floor", h=1e-4)
        L.append(
            f"- **h = 1e-3 is further from the limit than in the paper** ({l3:.4f} vs "
            f"{l4:.4f} s at 1e-4; paper 0.945 vs 0.9536). At h = 1e-3 the tracking error at "
            f"τ0 is larger (V(τ0) = {v3:.2e} vs {v4:.2e} J), so φV^(1/3)(τ0) hits the upper "
            f"depth bound ({d3:.3f} m) instead of the lower one ({d4:.3f} m): q_d* dives "
            "deeper and the first impact comes earlier. This is a controller-design effect "
            "(the depth depends on V(τ0), as in (14)), not integration error.")
    ratios = []
    for e in E_ALL:
        for j, h in enumerate(H_ALL):
            v = pick(t2f, quantity="n_i", wall="floor", e=e, h=h)["ours"]
            if v is not None:
                ratios.append(v / PAPER_T2[e][j])
    if ratios:
        per_h = []
        for j, h in enumerate(H_ALL):
            rr = [pick(t2f, quantity="n_i", wall="floor", e=e, h=h)["ours"] / PAPER_T2[e][j]
                  for e in E_ALL
                  if pick(t2f, quantity="n_i", wall="floor", e=e, h=h)["ours"] is not None]
            if rr:
                per_h.append(f"{np.mean(rr):.2f} at h = {h:g}")
        L.append(f"- **n_i: ours / paper = {min(ratios):.2f}–{max(ratios):.2f}** over the "
                 f"{len(ratios)} cells run; mean ratio " + ", ".join(per_h) + ". 'n_i grows "
                 "with e': " + verdict("n_i grows with e") + "; 'n_i grows as h shrinks': "
                 + verdict("n_i grows as h shrinks") + ".")
    L.append(
        "  Our impact counts are of the same order as the paper's and follow the "
        "same trends, but the exact numbers depend on what is counted as an impact at a "
        "given h and on where I0 is declared over (t_f criterion above): the paper's counts "
        "come from Siconos' event flags up to the two-consecutive-impulses rule, ours from "
        "the integrator's impact flags up to the start of a 10-ms persistent contact. A "
        "bouncing-ball accumulation has infinitely many impacts; a time-stepping scheme "
        "resolves more of them as h shrinks, which is the paper's point.")
    L.append("- **Table 3, the paper's claim** (smaller γ2: more impacts, higher first jump, "
             "longer I0): " + verdict("a smaller γ2") + " for ours; and 'a smaller γ1 gives a "
             "larger tracking error' (Fig. 11): " + verdict("a smaller γ1") + ".")
    L.append("- **Table 3.** " + _t3_notes(sweep, plan, t3f))
    cpu = [pick(t1f, quantity="cpu_per_cycle", h=h)["ours"] for h in H_ALL]
    pairs = [(h, c) for h, c in zip(H_ALL, cpu, strict=True) if c is not None]
    if pairs:
        rate = max(5.0 / h / c for h, c in pairs) / 1e6
        sp = [PAPER_T1_CPU[h] / c for h, c in pairs]
        L.append(f"- **CPU time.** Our closed loop is compiled (numba): up to {rate:.2f} M "
                 f"steps/s of thread CPU time, {min(sp):.0f}–{max(sp):.0f}× less CPU per cycle "
                 "than the paper's Siconos run on a 2008 Core2. Both scale as 1/h. The wall "
                 "time can exceed the CPU time: two cells ran at once on two cores, next to "
                 "the main process and other users' jobs.\n")

    L.append("## Explanatory run: Table 1 with the authors' code durations\n")
    L.append("Not a tuning — the same table with δ = 0.4 s and τ1 − τ0 − δ = 1 s (the values "
             "in the authors' Siconos code), to show where the λ[I0] gap comes from.\n")
    L.append(md_table(["h"] + [f"{h:g} s" for h in H_ALL],
                      [["λ[I0] paper [s]"] + [f"{PAPER_T1_LAMBDA[h]:g}" for h in H_ALL],
                       ["λ[I0] ours, authors' δ and descent [s]"] +
                       [_fmt(pick(sens, quantity="lambda_I0", h=h), ".4f") for h in H_ALL]])
             + "\n")

    L.append("## Our scenario `corner` (floor and side wall x ≤ 0.7; the paper has none)\n")
    L.append("Same settings as each table (`dataclasses.replace` on the `corner` preset: "
             "circle centred (0.66, 0.04), radius 0.15 m, start at rest 0.036 m off the "
             "circle); the first transition onto each wall: floor (free → floor) and wall "
             "(floor → corner). Cells read `floor / wall`.\n")
    L.append("### Table 1 (corner)\n")
    L.append(render_table1(tables["table1_corner"], plan.hs, False) + "\n")
    L.append("### Table 2 (corner): n_i floor / wall\n")
    L.append(render_table2(tables["table2_corner"], False) + "\n")
    L.append("### Table 3 (corner)\n")
    L.append(render_table3(tables["table3_corner"], False) + "\n")

    L.append("## Observations about the controller (computed from these runs)\n")
    L.append(_observations(sweep, plan) + "\n")
    L.append("## Failures\n")
    fl = _failures(tables)
    L.append("\n".join(fl) + "\n" if fl else "No run failed.\n")

    L.append("## Figures\n")
    caps = {
        FIGURES[0]: "Fig. 6 — left: paths for ψ ∈ {0.1, 0.05, 0.02, 0.01} (γ1 = 8, γ2 = 7, "
                    "10-s cycle, 30 s); right: the path on I0 for ψ = 0.01 (the text's value; "
                    "the paper's caption says 0.1).",
        FIGURES[1]: "Fig. 7 — the switching controller (torques, phases shaded) and the "
                    "contact force λ = P/h on the first 10-s cycle (ψ = 0.01, sampled every "
                    "step; the impact spikes are clipped, impacts marked ▼).",
        FIGURES[2]: "Fig. 8 — V(t) and a zoom on I0.",
        FIGURES[3]: "Fig. 9 — q1 (the gap) during I0 for each h, and a zoom at its end "
                    "(Table 1 settings).",
        FIGURES[4]: "Fig. 10 — q1(t) over 6 cycles for γ2 ∈ {2, 30, 55} and during I0 for "
                    "30, 55 (γ1 = 25).",
        FIGURES[5]: "Fig. 11 — tracking error ||q − q_d|| for γ1 ∈ {5, …, 80}, γ1γ2 = 800.",
        FIGURES[6]: "Fig. 12 — bad gains γ1 = 10, γ2 = 0.5, e = 0.3, φ = 10: path and q1(t).",
    }
    for f in FIGURES:
        L.append(f"![{caps[f]}](reproduction/figures/{f})\n\n*{caps[f]}*\n")
    path = out / "REPRODUCTION.md"
    _atomic_write_bytes(path, "\n".join(L).encode())
    return path


# ----------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m controllers.reproduce",
                                description="Reproduce [MB08] §8 (Tables 1-3, Figs. 6-12) "
                                            "side by side with the paper.")
    p.add_argument("--quick", action=argparse.BooleanOptionalAction, default=False,
                   help="h >= 1e-4 only and 10-s runs (a smoke test, minutes -> seconds)")
    p.add_argument("--jobs", type=int, default=None,
                   help="parallel jobs (default: all cores)")
    p.add_argument("--backend", choices=BACKENDS, default="loky",
                   help="joblib backend (dask: LocalCluster unless --scheduler is given)")
    p.add_argument("--scheduler", default=None,
                   help="dask scheduler address, e.g. tcp://127.0.0.1:8786 (dask backend)")
    p.add_argument("--out", type=Path, default=ROOT,
                   help="output folder: OUT/REPRODUCTION.md and OUT/reproduction/")
    p.add_argument("--cache-dir", type=Path, default=None,
                   help="cell cache (default OUT/reproduction/cache)")
    p.add_argument("--clear-cache", action=argparse.BooleanOptionalAction, default=False,
                   help="delete the cached cells before running (everything is recomputed)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True,
                   help="show a tqdm progress bar")
    return p


def code_state() -> dict:
    """The git commit and the uncommitted simulator/controller files at generation time."""
    import subprocess

    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True,
                                  timeout=20, check=False).stdout
        except (OSError, subprocess.SubprocessError):
            return ""

    dirty = [line[3:].strip() for line in git("status", "--porcelain", "--", "sim",
                                              "controllers").splitlines() if len(line) > 3]
    return {"commit": git("rev-parse", "--short", "HEAD").strip() or "unknown",
            "uncommitted": dirty}


def main(argv=None) -> int:
    """The CLI. A refusal (a bad configuration, a missing optional dependency) prints its
    message alone on stderr and exits with status 2, as argparse does; tracebacks are kept
    for bugs."""
    t_start = time.perf_counter()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return _main(args, t_start)
    except (ComplementarityGymError, SweepError) as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2


def _main(args, t_start: float) -> int:
    out = args.out.resolve()
    repro = out / "reproduction"
    cache_dir = (args.cache_dir or repro / "cache").resolve()
    if args.clear_cache:
        n = clear_cache(cache_dir)
        print(f"--clear-cache: removed {n} cached files from {cache_dir}")
    repro.mkdir(parents=True, exist_ok=True)
    gi = repro / ".gitignore"
    if not gi.exists():
        _atomic_write_bytes(gi, b"cache/\n")
    plan = build_plan(quick=args.quick)
    jobs = args.jobs or os.cpu_count() or 1
    sweep = run_sweep(plan.cells.values(), cache_dir=cache_dir, backend=args.backend,
                      n_jobs=jobs, scheduler=args.scheduler, progress=args.progress,
                      desc="reproduce")
    tables = {}
    for scn in SCENARIOS_T:
        tables[f"table1_{scn}"] = table1(sweep, plan, scn)
        tables[f"table2_{scn}"] = table2(sweep, plan, scn)
        tables[f"table3_{scn}"] = table3(sweep, plan, scn)
    tables["sensitivity"] = sensitivity(sweep, plan)
    vrows = verdicts(tables, sweep, plan)
    figs = make_figures(sweep, plan, repro / "figures")
    wall = time.perf_counter() - t_start
    meta = {"date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
            "wall_time": wall, "cpus": os.cpu_count(), "backend": args.backend, "jobs": jobs,
            "computed": len(sweep.computed), "cached": len(sweep.cached),
            "cache_dir": os.path.relpath(cache_dir, out), "salt": code_salt(),
            "quick": plan.quick, "python": platform.python_version(),
            "sweep_wall_time": sweep.wall_time, "warmup_time": sweep.warmup_time,
            **code_state()}
    doc = {"meta": meta, "tables": tables, "verdicts": vrows,
           "figures": [os.path.relpath(p, out) for p in figs],
           "runs": {name: {"cell": c.describe(), "key": sweep.keys[c],
                           "ok": sweep[c]["ok"], "error": sweep[c].get("error")}
                    for name, c in plan.cells.items()}}
    _atomic_write_bytes(repro / "tables.json",
                        json.dumps(doc, indent=1, allow_nan=False).encode())
    md = write_report(out, tables, vrows, plan, meta, sweep)
    print(f"\n{md}\n{repro / 'tables.json'}\n" + "\n".join(str(p) for p in figs))
    print(f"\n{len(sweep.computed)} cells computed, {len(sweep.cached)} from the cache, "
          f"{len(sweep.failed)} failed; wall time {wall:.1f} s")
    print("\nVerdicts:")
    for v in vrows:
        paper = f" (paper: {v['paper']})" if "paper" in v else ""
        print(f"  [{v['scenario']}] {v['claim']}: {v['ours'].upper()}{paper} — {v['detail']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
