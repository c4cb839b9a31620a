"""The tables of the §8 reproduction, one function per table, from the finished sweep.

Every table is a JSON-able dict with ``cells``: ``{"paper", "ours", "status", "error", ...}``
(``ours`` is the value of the configuration named in the cell's ``config``).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from experiments.plan import (
    CONFIGS,
    E_ALL,
    GAMMA1_FIG11,
    GAMMA2_T3,
    H_ALL,
    OPTIONS,
    PAPER_T1_CPU,
    PAPER_T1_LAMBDA,
    PAPER_T2,
    PAPER_T3,
    SCENARIOS_T,
    SEC83,
    SEC84,
    SENSITIVITY,
    WALLS,
    hkey,
)

#: The trapezoidal rule ``(y, x) -> float``: ``np.trapezoid`` from numpy 2.0, ``np.trapz``
#: (the same rule under its former name) on numpy 1.x, which the project supports.
_trapezoid = getattr(np, "trapezoid", None) or np.trapz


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


def n_i(row: dict, count: str) -> int:
    """n_i of a transition: impacts flagged by the integrator, or impulse steps (the
    authors' counter)."""
    return int(row["n_impacts"] if count == "impacts" else row["n_impulse_steps"])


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
    if res.get("ok") and res.get("impact_law_applied") is False:
        out["fallback"] = "standard_newton not available: ran our impact law"
    return out


def _res(sweep, plan, name: str) -> dict | None:
    cell = plan.cells.get(name)
    return None if cell is None else sweep[cell]


def pick(table: dict, **match) -> dict:
    for c in table["cells"]:
        if all(c.get(k) == v for k, v in match.items()):
            return c
    raise KeyError(match)


def _value(table: dict, **match):
    """``pick(table, **match)["ours"]``, None if there is no such cell."""
    try:
        return pick(table, **match)["ours"]
    except KeyError:
        return None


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


def table1(sweep, plan, scn: str, cname: str = "ours") -> dict:
    """Table 1: lambda[I0] = t_f - tau0 (and t0 - tau0, t_f - t0, depth, V(tau0)) and the CPU
    time per 5-s cycle vs h."""
    cells = []
    for h in H_ALL:
        res = _res(sweep, plan, f"{cname}/t1/{scn}/{hkey(h)}")
        for wall in WALLS[scn]:
            paper = PAPER_T1_LAMBDA[h] if scn == "floor" else None
            cells.append(value_cell(paper, lambda r, w=wall: first_transition(r, w)["lambda_I"],
                                    res, quantity="lambda_I0", wall=wall, h=h, config=cname))
            for q, key in (("t0_minus_tau0", None), ("accumulation", "accumulation"),
                           ("depth", "depth"), ("V_tau0", "V_tau0"),
                           ("q_nc_tau0", "q_nc_tau0")):
                def get(r, w=wall, key=key):
                    ft = first_transition(r, w)
                    return ft["t0"] - ft["tau0"] if key is None else ft[key]
                cells.append(value_cell(None, get, res, quantity=q, wall=wall, h=h,
                                        config=cname))
        if cname == "ours":
            cells.append(value_cell(PAPER_T1_CPU[h] if scn == "floor" else None,
                                    _cpu_per_cycle, res, quantity="cpu_per_cycle", h=h,
                                    config=cname))
            cells.append(value_cell(None, _wall_per_cycle, res, quantity="wall_per_cycle", h=h,
                                    config=cname))
    return {"title": f"Table 1 ({scn}, {CONFIGS[cname].label}): λ[I0] and CPU time vs h",
            "scenario": scn, "config": cname, "settings": dict(SEC83), "cells": cells}


def _t1_name(cname, scn, e, h):
    return (f"{cname}/t1/{scn}/{hkey(h)}" if e == 0.7 else f"{cname}/t2/{scn}/{e}/{hkey(h)}")


def table2(sweep, plan, scn: str, cname: str = "ours") -> dict:
    """Table 2: n_i in I0 vs e and h (counted as the configuration counts)."""
    count = CONFIGS[cname].count
    cells = []
    for e in E_ALL:
        for j, h in enumerate(H_ALL):
            res = _res(sweep, plan, _t1_name(cname, scn, e, h))
            for wall in WALLS[scn]:
                paper = PAPER_T2[e][j] if scn == "floor" else None
                cells.append(value_cell(paper, lambda r, w=wall: n_i(first_transition(r, w),
                                                                     count),
                                        res, quantity="n_i", wall=wall, e=e, h=h,
                                        config=cname))
    return {"title": f"Table 2 ({scn}, {CONFIGS[cname].label}): n_i in I0 vs e and h",
            "scenario": scn, "config": cname, "settings": dict(SEC83), "cells": cells}


def _total(r: dict, wall: str, count: str) -> int:
    first_transition(r, wall)
    return int(sum(n_i(t, count) for t in r["transitions"]
                   if wall in t["walls"] and t["t_f"] is not None))


def table3(sweep, plan, scn: str, cname: str = "ours") -> dict:
    """Table 3: n_i, H and lambda[I0] vs gamma2 (gamma1 = 25, h = 1e-4)."""
    count = CONFIGS[cname].count
    cells = []
    for g2 in GAMMA2_T3:
        res = _res(sweep, plan, f"{cname}/t3/{scn}/{g2}")
        for wall in WALLS[scn]:
            paper = PAPER_T3[g2] if scn == "floor" else {}
            cells.append(value_cell(paper.get("n_i"), lambda r, w=wall: n_i(
                first_transition(r, w), count), res, quantity="n_i", wall=wall, gamma2=g2,
                config=cname))
            for q, key in (("H", "H"), ("lambda_I0", "lambda_I")):
                cells.append(value_cell(paper.get(q), lambda r, w=wall, key=key:
                                        first_transition(r, w)[key], res, quantity=q,
                                        wall=wall, gamma2=g2, config=cname))
            cells.append(value_cell(paper.get("n_i"), lambda r, w=wall: _total(r, w, count),
                                    res, quantity="n_i_all_transitions", wall=wall,
                                    gamma2=g2, config=cname))
    return {"title": f"Table 3 ({scn}, {CONFIGS[cname].label}): influence of γ2",
            "scenario": scn, "config": cname, "settings": dict(SEC84), "cells": cells}


# ----------------------------------------------------------------------------------------
# attribution of the differences, measured one option at a time
# ----------------------------------------------------------------------------------------
def _key(c: dict) -> tuple:
    return tuple((k, c.get(k)) for k in ("quantity", "wall", "h", "e", "gamma2"))


def attribution(tables: dict) -> dict:
    """For each cell of Tables 1-3 (floor): faithful - ours, and ours+option - ours for each
    option (measured runs); ``interaction`` = the total minus the sum of the single effects."""
    cells = []
    for t in (1, 2, 3):
        base = {_key(c): c for c in tables[f"table{t}_floor"]["cells"]}
        faith = {_key(c): c for c in tables[f"table{t}_floor_faithful"]["cells"]}
        opts = {k: {_key(c): c for c in tables[f"table{t}_floor_ours+{k}"]["cells"]}
                for k in OPTIONS}
        for key, c in base.items():
            if key not in faith or c["quantity"] not in ("lambda_I0", "n_i", "H",
                                                         "n_i_all_transitions"):
                continue
            row = dict(key)
            row["table"] = t
            row["ours"] = c["ours"]
            row["faithful"] = faith[key]["ours"]
            ok = c["ours"] is not None and row["faithful"] is not None
            row["total"] = row["faithful"] - c["ours"] if ok else None
            single = {}
            for k in OPTIONS:
                v = opts[k].get(key, {}).get("ours")
                single[k] = v - c["ours"] if (v is not None and c["ours"] is not None) else None
            row["by_option"] = single
            row["interaction"] = (row["total"] - sum(single.values())
                                  if ok and None not in single.values() else None)
            cells.append(row)
    return {"title": "Differences faithful − ours, attributed by one-option-at-a-time runs",
            "cells": cells}


def table2_slopes(tables: dict) -> dict:
    """Impacts gained per decade of h (least squares of n_i on log10(1/h)) and the offset
    (the fit at h = 1e-3), per e and configuration, beside the bouncing-ball value
    1/log10(1/e) and the paper's."""
    rows = []
    sources = {"paper": None, **{c: f"table2_floor{'' if c == 'ours' else '_' + c}"
                                 for c in ("ours", "faithful")}}
    for e in E_ALL:
        row = {"e": e, "bouncing_ball": 1.0 / math.log10(1.0 / e)}
        for name, tname in sources.items():
            if tname is None:
                xs, ys = [math.log10(1 / h) for h in H_ALL], list(PAPER_T2[e])
            else:
                pts = [(math.log10(1 / h), _value(tables[tname], quantity="n_i",
                                                  wall="floor", e=e, h=h)) for h in H_ALL]
                pts = [(x, y) for x, y in pts if y is not None]
                xs, ys = [p[0] for p in pts], [p[1] for p in pts]
            if len(xs) >= 2:
                slope, icpt = np.polyfit(xs, ys, 1)
                row[name] = {"slope": float(slope), "offset": float(icpt + 3.0 * slope)}
            else:
                row[name] = None
        rows.append(row)
    return {"title": "Table 2: impacts per decade of h and offset at h = 1e-3", "rows": rows}


def lambda_budget(tables: dict) -> dict:
    """lambda[I0] = closed-form approach (t0 - tau0 = delta + D t', 3 t'^2 - 2 t'^3 =
    a0/(a0 + d)) + measured accumulation t_f - t0, per configuration and h (floor)."""
    from controllers.scenarios import get_scenario
    from controllers.theorem1 import approach_time

    cfg = get_scenario("floor").controller
    rows = []
    for cname in CONFIGS:
        tname = "table1_floor" + ("" if cname == "ours" else f"_{cname}")
        for h in H_ALL:
            def q(name, h=h, tname=tname):
                return pick(tables[tname], quantity=name, wall="floor", h=h)["ours"]
            d, a0, lam, acc = q("depth"), q("q_nc_tau0"), q("lambda_I0"), q("accumulation")
            if None in (d, a0, lam, acc) or not d > 0:
                rows.append({"config": cname, "h": h, "ok": False})
                continue
            closed = approach_time(delta=cfg.delta, descent=cfg.descent, depth=d, a0=a0)
            rows.append({"config": cname, "h": h, "ok": True, "depth": d, "a0": a0,
                         "approach_closed_form": closed, "approach_measured": q(
                             "t0_minus_tau0"), "accumulation": acc, "lambda_I0": lam,
                         "budget": closed + acc})
    return {"title": "λ[I0] = closed-form approach + measured accumulation", "rows": rows}


def sensitivity(sweep, plan) -> dict:
    """Each undisclosed constant perturbed alone on the Table 3 run (gamma2 = 30): the
    change of the numbers the report gives for that run."""
    base = _res(sweep, plan, "sens/base")

    def nums(r):
        if r is None or not r.get("ok"):
            return None
        try:
            ft = first_transition(r, "floor")
        except CellFailure:
            return None
        return {"lambda_I0": ft["lambda_I"], "n_i": ft["n_impacts"], "H": ft["H"],
                "n_i_all": _total(r, "floor", "impacts")}

    b = nums(base)
    rows = []
    for key, factor in SENSITIVITY:
        r = _res(sweep, plan, f"sens/{key}")
        if r is None:
            rows.append({"constant": key, "factor": factor, "run": False})
            continue
        v = nums(r)
        row = {"constant": key, "factor": factor, "run": True,
               "value": dict(plan.cells[f"sens/{key}"].overrides)[key]}
        if v is None or b is None:
            row["error"] = r.get("error") or "the perturbed run did not finish I0"
        else:
            row["delta"] = {k: v[k] - b[k] for k in b}
        rows.append(row)
    return {"title": "Sensitivity to the constants the paper does not print", "base": b,
            "rows": rows}


def theorem1_table(sweep, plan) -> dict:
    """Theorem 1's sufficient conditions per cycle (first transition of each cycle) on the
    30-s Table 3 run with gamma2 = 30 and on Table 1's h = 1e-4 run, per configuration."""
    rows = []
    for name in ("ours/t1/floor/1e-04", "ours/t3/floor/30.0", "faithful/t3/floor/30.0"):
        r = _res(sweep, plan, name)
        if r is None or not r.get("ok"):
            continue
        seen = set()
        for t in r["transitions"]:
            if t["cycle"] in seen:
                continue
            seen.add(t["cycle"])
            c = t.get("theorem1", {})
            rows.append({"run": name, "cycle": t["cycle"], "V_tau0": t["V_tau0"],
                         **{k: c.get(k) for k in (
                             "held", "why", "gamma", "eps", "K1", "K2", "xi", "R",
                             "b_approach", "b_next", "flow_between_impacts", "bound_c", "c",
                             "c_with_printed_p1", "d", "sigma_V_sum", "bound_e", "e", "eq35",
                             "lam_min", "lam_max")}})
    return {"title": "Theorem 1, per cycle", "rows": rows}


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
    """∫ ||q − q_d|| dt over the first free-motion phase [0, τ0) [m·s]."""
    if not res.get("ok") or "_trace" not in res or not res["transitions"]:
        return None
    tr = res["_trace"]
    t = tr["t"]
    err = np.linalg.norm(tr["q_xy"] - tr["qd_xy"], axis=1)
    sel = t < res["transitions"][0]["tau0"]
    return float(_trapezoid(err[sel], t[sel]))


def verdicts(tables: dict, sweep, plan) -> list[dict]:
    out = []
    targets = [(scn, "ours") for scn in SCENARIOS_T] + [("floor", "faithful")]
    for scn, cname in targets:
        sfx = "" if cname == "ours" else f"_{cname}"
        t1, t2, t3 = (tables[f"table{i}_{scn}{sfx}"] for i in (1, 2, 3))
        for wall in WALLS[scn]:
            tag = f"{scn}" + (f", wall {wall!r}" if scn != "floor" else "") + f" ({cname})"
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
                "scenario": "floor (ours)", "ours": v,
                "detail": "∫||q − q_d|| dt on [0, τ0): " + d,
                "paper": "holds (Fig. 11, qualitative)"})
    return out


def all_tables(sweep, plan) -> dict:
    """Every table of the report, keyed as in ``tables.json``."""
    tables = {}
    for cname in CONFIGS:
        for scn in (SCENARIOS_T if cname == "ours" else ("floor",)):
            sfx = "" if cname == "ours" else f"_{cname}"
            tables[f"table1_{scn}{sfx}"] = table1(sweep, plan, scn, cname)
            tables[f"table2_{scn}{sfx}"] = table2(sweep, plan, scn, cname)
            tables[f"table3_{scn}{sfx}"] = table3(sweep, plan, scn, cname)
    return tables
