"""The figures of the §8 reproduction, one function per figure (Figs. 6-12 of [MB08]).

Each ``figNN(runs, plan, path)`` draws from the finished runs (``runs[name]`` = the result
dict of the plan's cell ``name``) and writes one PNG. A failed run is shown as text; a
quantity that was not measured (e.g. t_f not reached) is said so, never replaced by a
fallback value presented as a measurement.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from experiments.plan import (
    FIGURES,
    GAMMA1_FIG11,
    GAMMA1_GAMMA2_FIG11,
    GAMMA2_T3,
    PSI_FIG6,
    hkey,
)
from experiments.sweep import _atomic_write_bytes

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


def _t_f_or_none(ft: dict):
    return ft["t_f"] if ft and ft.get("t_f") is not None else None


def fig06(runs, plan, path: Path) -> Path:
    """Fig. 6: paths for each ψ (equal aspect; ψ = 0.01 drawn first, wide and pale, so the
    others stay visible on it) and the path on I0 for ψ = 0.01."""
    fig, (a, b) = _fig()
    _floor(a, 0.5, 0.8)
    _circle(a)
    styles = {0.01: dict(lw=4.0, alpha=0.35, zorder=1), 0.02: dict(lw=1.2, ls="--", zorder=3),
              0.05: dict(lw=1.0, zorder=3), 0.1: dict(lw=1.0, ls=":", zorder=3)}
    for psi in sorted(PSI_FIG6):
        r = runs[f"fig6/{psi}"]
        if not r["ok"]:
            _failed(a, r, f"ψ = {psi}")
            continue
        xy = r["_trace"]["q_xy"]
        a.plot(xy[:, 0], xy[:, 1], label=f"ψ = {psi:g}", **styles.get(psi, {}))
    a.set(xlabel="x [m]", ylabel="y [m]", title="Fig. 6 (left): influence of ψ on the path "
          "(γ1 = 8, γ2 = 7)", xlim=(0.53, 0.77), ylim=(-0.03, 0.12))
    a.set_aspect("equal", adjustable="box")
    a.legend(fontsize=8, loc="upper right")
    r = runs["fig6/0.01"]
    if r["ok"] and r["transitions"]:
        tr = r["_trace"]
        ft = r["transitions"][0]
        t_f = _t_f_or_none(ft)
        t_end = t_f if t_f is not None else tr["t"][-1]
        sel = (tr["t"] >= ft["tau0"] - 0.05) & (tr["t"] <= t_end + 0.05)
        b.plot(tr["q_xy"][sel, 0], 1e3 * tr["q_xy"][sel, 1], "C0", lw=1.5, label="real X")
        for tk, mk, lab in ((ft["tau0"], "o", "τ0"), (ft["t0"], "v", "t0"), (t_f, "s", "t_f")):
            if tk is None:
                continue
            i = int(np.argmin(np.abs(tr["t"] - tk)))
            b.plot(tr["q_xy"][i, 0], 1e3 * tr["q_xy"][i, 1], mk, color="k", ms=6,
                   label=f"{lab} = {tk:.3f} s")
        b.plot(tr["qs_xy"][sel, 0], 1e3 * tr["qs_xy"][sel, 1], "C3--", lw=1,
               label="q_d* (input)")
        b.plot(tr["qd_xy"][sel, 0], 1e3 * tr["qd_xy"][sel, 1], "C2:", lw=1.2, label="q_d")
        b.axhline(0, color="k", lw=1)
        span = (f"[{ft['tau0']:.3f}, {t_f:.3f}] s" if t_f is not None
                else f"from τ0 = {ft['tau0']:.3f} s (t_f not reached)")
        b.set(xlabel="x [m]", ylabel="y [mm]", title=f"Fig. 6 (right): path on I0 = {span}, "
              "ψ = 0.01")
        b.legend(fontsize=8)
    else:
        _failed(b, r, "ψ = 0.01")
    return _save(fig, path)


def fig07(runs, plan, path: Path) -> Path:
    """Fig. 7: torques (phases shaded) and the contact force on the first cycle; the legend
    sits below the axes, off the impact markers."""
    fig, (a, b) = _fig(height=5.0)
    r7 = runs["fig7"]
    if r7["ok"]:
        tr = r7["_trace"]
        t = tr["t"]
        _shade(a, t, tr["phase"])
        a.plot(t, tr["u"][:, 0], "C0", lw=1, label="u1")
        a.plot(t, tr["u"][:, 1], "C1", lw=1, label="u2")
        a.set(xlabel="t [s]", ylabel="joint torque u [N·m]",
              title="Fig. 7 (left): the switching controller on the first cycle")
        a.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3)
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
        b.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    else:
        _failed(a, r7, "Fig. 7")
    return _save(fig, path)


def fig08(runs, plan, path: Path) -> Path:
    """Fig. 8: V(t) and a zoom on I0 = [τ0, t_f]."""
    fig, (a, b) = _fig()
    r = runs["fig6/0.01"]
    if r["ok"] and r["transitions"]:
        tr = r["_trace"]
        V = np.maximum(tr["V"], 1e-16)
        _shade(a, tr["t"], tr["phase"])
        a.semilogy(tr["t"], V, "k", lw=1)
        a.set(xlabel="t [s]", ylabel="V [J] (log)", title="Fig. 8: Lyapunov function V(t), "
              "γ1 = 8, γ2 = 7")
        a.legend(fontsize=7, loc="upper right")
        ft = r["transitions"][0]
        t_f = _t_f_or_none(ft)
        t_end = t_f if t_f is not None else tr["t"][-1]
        sel = (tr["t"] >= ft["tau0"]) & (tr["t"] <= t_end)
        _shade(b, tr["t"][sel], tr["phase"][sel], legend=False)
        b.semilogy(tr["t"][sel], V[sel], "k", lw=1)
        span = (f"[{ft['tau0']:.3f}, {t_f:.3f}] s" if t_f is not None
                else f"from {ft['tau0']:.3f} s (t_f not reached in the run)")
        b.set(xlabel="t [s]", ylabel="V [J] (log)", title=f"Fig. 8 (zoom): V on I0 = {span}")
    else:
        _failed(a, r, "Fig. 8")
    return _save(fig, path)


def fig09(runs, plan, path: Path) -> Path:
    """Fig. 9: q1 during I0 for each h, run past t_f, and a zoom at its end (µm)."""
    fig, (a, b) = _fig()
    tfs = []
    for i, h in enumerate(plan.hs):
        r9 = runs[f"fig9/{hkey(h)}"]
        if not r9["ok"] or not r9["transitions"]:
            _failed(a, r9, f"h = {h:g}")
            continue
        tr = r9["_trace"]
        ft = r9["transitions"][0]
        t_f = _t_f_or_none(ft)
        if t_f is None:
            lab = f"h = {h:g} s (t_f not reached by {r9['t_end']:.2f} s)"
            sel = tr["t"] >= ft["tau0"]
        else:
            tfs.append(t_f)
            lab = f"h = {h:g} s (λ[I0] = {t_f - ft['tau0']:.4f} s)"
            sel = (tr["t"] >= ft["tau0"]) & (tr["t"] <= t_f + 0.05)
            a.axvline(t_f, color=f"C{i}", ls=":", lw=0.8)
            b.axvline(t_f, color=f"C{i}", ls=":", lw=0.8)
        a.plot(tr["t"][sel], 1e3 * tr["gap"][sel, 0], lw=1.0, color=f"C{i}", label=lab)
        b.plot(tr["t"], 1e6 * tr["gap"][:, 0], lw=1.0, color=f"C{i}", label=f"h = {h:g} s")
    a.set(xlabel="t [s]", ylabel="q1 = gap y [mm]",
          title="Fig. 9 (left): q1 during I0 for each h (dotted: t_f)")
    a.legend(fontsize=8)
    if tfs:
        lo_t, hi_t = min(tfs) - 0.03, max(tfs) + 0.02
        b.set_xlim(lo_t, hi_t)
        lows, highs = [], []
        for h in plan.hs:
            r9 = runs[f"fig9/{hkey(h)}"]
            if r9["ok"]:
                tr = r9["_trace"]
                w = (tr["t"] >= lo_t) & (tr["t"] <= hi_t)
                if w.any():
                    lows.append(1e6 * float(tr["gap"][w, 0].min()))
                    highs.append(1e6 * float(tr["gap"][w, 0].max()))
        b.set_ylim(min([-1.0, *[1.2 * x for x in lows]]), max([5.0, *[1.1 * x for x in highs]]))
    b.set(xlabel="t [s]", ylabel="q1 = gap y [µm]", title="Fig. 9 (right): zoom at the end "
          "of the transition")
    b.legend(fontsize=8)
    return _save(fig, path)


def fig10(runs, plan, path: Path) -> Path:
    """Fig. 10: q1 over 6 cycles for each γ2, and a zoom on [t0, t_f] of I0 in µm (the first
    jump H and the λ difference visible)."""
    fig, (a, b) = _fig()
    for i, g2 in enumerate(GAMMA2_T3):
        r10 = runs[f"ours/t3/floor/{g2}"]
        if not r10["ok"]:
            _failed(a if i == 0 else b, r10, f"γ2 = {g2:g}")
            continue
        tr = r10["_trace"]
        a.plot(tr["t"], 1e3 * tr["gap"][:, 0], lw=0.8, color=f"C{i}", label=f"γ2 = {g2:g}")
        if g2 != 2.0 and r10["transitions"]:
            ft = r10["transitions"][0]
            t_f = _t_f_or_none(ft)
            if t_f is None:
                continue
            sel = (tr["t"] >= ft["t0"] - 0.002) & (tr["t"] <= t_f + 0.002)
            b.plot(tr["t"][sel] - ft["t0"], 1e6 * tr["gap"][sel, 0], lw=1, color=f"C{i}",
                   label=f"γ2 = {g2:g}: λ[I0] = {t_f - ft['tau0']:.3f} s, H = "
                         f"{1e6 * ft['H']:.0f} µm")
            b.axvline(t_f - ft["t0"], color=f"C{i}", ls=":", lw=0.8)
    a.set(xlabel="t [s]", ylabel="q1 = gap y [mm]", title="Fig. 10 (left): q1(t) over 6 "
          "cycles, γ1 = 25")
    a.legend(fontsize=8)
    b.set(xlabel="t − t0 [s]", ylabel="q1 = gap y [µm]", title="Fig. 10 (right): q1 on "
          "[t0, t_f] of I0 (dotted: t_f)")
    b.legend(fontsize=8)
    return _save(fig, path)


def fig11(runs, plan, path: Path) -> Path:
    """Fig. 11: tracking error for γ1 ∈ {5, …, 80} with γ1γ2 = 800."""
    fig, (a, b) = _fig()
    for i, g1 in enumerate(GAMMA1_FIG11):
        r11 = runs[f"fig11/{g1}"]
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
    return _save(fig, path)


def fig12_lambdas(r: dict) -> list[float | None]:
    """λ[I_k] of every transition of a Fig. 12 run (None: not finished)."""
    return [t["lambda_I"] for t in r.get("transitions", [])]


def fig12(runs, plan, path: Path) -> Path:
    """Fig. 12: bad gains (γ1 = 10, γ2 = 0.5, e = 0.3, φ = 10), ours and the faithful
    configuration: path and q1(t) with the measured λ[I_k]."""
    fig, (a, b) = _fig()
    _floor(a, 0.5, 0.8)
    _circle(a)
    for i, cname in enumerate(("ours", "faithful")):
        r12 = runs[f"fig12/{cname}"]
        if not r12["ok"]:
            _failed(a, r12, f"Fig. 12 ({cname})")
            continue
        tr = r12["_trace"]
        lams = fig12_lambdas(r12)
        txt = ", ".join("—" if x is None else f"{x:.2f}" for x in lams[:6])
        a.plot(tr["q_xy"][:, 0], tr["q_xy"][:, 1], f"C{i}", lw=1, label=f"real X ({cname})")
        b.plot(tr["t"], 1e3 * tr["gap"][:, 0], f"C{i}", lw=0.8,
               label=f"q1 ({cname}); λ[I_k] = {txt} s")
    a.set(xlabel="x [m]", ylabel="y [m]", ylim=(-0.03, 0.13),
          title="Fig. 12 (left): xOy path, γ1 = 10, γ2 = 0.5, e = 0.3, φ = 10")
    a.set_aspect("equal", adjustable="box")
    a.legend(fontsize=8)
    b.set(xlabel="t [s]", ylabel="q1 = gap y [mm]", title="Fig. 12 (right): q1(t), bad gains")
    b.legend(fontsize=7, loc="upper right")
    return _save(fig, path)


FIGURE_FUNCTIONS = (fig06, fig07, fig08, fig09, fig10, fig11, fig12)


def make_figures(sweep, plan, outdir: Path) -> list[Path]:
    """Write Figures 6-12 (PNG) into ``outdir``."""
    outdir.mkdir(parents=True, exist_ok=True)
    runs = {name: sweep[c] for name, c in plan.cells.items()}
    return [f(runs, plan, outdir / name) for f, name in zip(FIGURE_FUNCTIONS, FIGURES,
                                                           strict=True)]
