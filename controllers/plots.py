"""Paper-style figures of a closed-loop run [MB08, §8, Figs. 6-8].

:func:`make_figures` writes, for a :class:`controllers.closed_loop.ClosedLoopResult`:

1. ``xy_path.png`` — the walls (forbidden side hatched), the target circle X^nc, the real
   end-effector path and the desired q_d path (Fig. 6), with one zoom panel per transition
   of the first cycle (the bounces of the accumulation of impacts);
2. ``gap.png`` — the gap of each wall over time, phases shaded, impacts marked, and a zoom
   on I_0 (the accumulation of impacts);
3. ``lyapunov.png`` — V(t) (13) on a log scale and a zoom on I_0 = [tau0, t_f] (Fig. 8);
4. ``contact_force.png`` — lambda = P/h per wall and the designed force (Fig. 7 right),
   the axis limited to the constrained-phase values (the impact impulses are clipped and
   the impacts marked);
5. ``phases.png`` — the phase of the switching controller and the joint torques u(t)
   (Fig. 7 left).

Only this module of :mod:`controllers` imports matplotlib. It draws on
:class:`matplotlib.figure.Figure` objects with the Agg canvas — no pyplot, no display, no
global backend switch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch, Polygon, Rectangle

from controllers.phases import Phase
from controllers.results_io import atomic_write, filled

FIGURE_FILES = ("xy_path.png", "gap.png", "lyapunov.png", "contact_force.png", "phases.png")

#: Background colour of each phase (FREE is left almost white).
PHASE_COLORS = {
    Phase.FREE: "#f4f4f4",
    Phase.APPROACH: "#ffe08a",
    Phase.IMPACTS: "#f7a8a8",
    Phase.CONSTRAINED: "#b3d1f5",
    Phase.TAKEOFF: "#b9e6b9",
}
PHASE_LABELS = {
    Phase.FREE: r"free $\Omega_{2k}$",
    Phase.APPROACH: r"approach $[\tau_0, t_0)$",
    Phase.IMPACTS: r"impacts $[t_0, t_f]$",
    Phase.CONSTRAINED: r"constrained $\Omega_{2k+1}$",
    Phase.TAKEOFF: r"take-off $[t_d, t_d+\varepsilon]$",
}
DPI = 120


# ----------------------------------------------------------------------------------------
# helpers shared by the figures
# ----------------------------------------------------------------------------------------
def _figure(nrows: int = 1, height: float = 4.2, width: float = 9.0, **gridspec):
    fig = Figure(figsize=(width, height), layout="constrained")
    axes = fig.subplots(nrows, 1, squeeze=False, gridspec_kw=gridspec or None)[:, 0]
    return fig, axes


def _save(fig: Figure, path: Path) -> Path:
    return atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=DPI))


def _title(name: str | None, text: str) -> str:
    return f"{name}: {text}" if name else text


def phase_runs(t: np.ndarray, phase: np.ndarray) -> list[tuple[float, float, Phase]]:
    """Maximal intervals ``(start, end, Phase)`` of constant phase in a trace."""
    if t.size == 0:
        return []
    cut = np.flatnonzero(np.diff(phase)) + 1
    starts = np.r_[0, cut]
    ends = np.r_[cut, t.size - 1]
    return [(float(t[a]), float(t[b]), Phase(int(phase[a]))) for a, b in zip(starts, ends)]


def shade_phases(ax, t: np.ndarray, phase: np.ndarray) -> set[Phase]:
    """Colour the background of ``ax`` by the phase of the controller; returns the phases
    drawn (for :func:`phase_legend`)."""
    present = set()
    for a, b, ph in phase_runs(t, phase):
        ax.axvspan(a, b, color=PHASE_COLORS[ph], alpha=0.6, lw=0, zorder=0)
        present.add(ph)
    return present


def phase_legend(fig: Figure, phases) -> None:
    """One legend of the phase colours below the axes of ``fig``."""
    handles = [Patch(facecolor=PHASE_COLORS[p], edgecolor="0.6", label=PHASE_LABELS[p])
               for p in sorted(phases)]
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8,
               title="background: phase of the controller", title_fontsize=8)


def first_transition(result) -> dict | None:
    """The first transition I_0 of the run (tau0, t0, t_f in the cycle table), or None."""
    for cyc in result.cycle_table():
        tr = cyc["transitions"][0]
        if tr["tau0"] is not None:
            return tr
    return None


def zoom_window(result, pad: float = 0.1) -> tuple[float, float] | None:
    """[tau0 - pad, t_f + pad] of I_0 (t_f: the end of the run if never reached) [s]."""
    tr = first_transition(result)
    if tr is None:
        return None
    end = tr["t_f"] if tr["t_f"] is not None else float(result.trace.t[-1])
    return tr["tau0"] - pad, end + pad


def mark_transition(ax, tr: dict) -> None:
    """Vertical lines at tau0, t0 and t_f of a transition, labelled at the top."""
    for key, label, style in (("tau0", r"$\tau_0$", ":"), ("t0", r"$t_0$", "--"),
                              ("t_f", r"$t_f$", "-.")):
        if tr.get(key) is not None:
            ax.axvline(tr[key], color="k", ls=style, lw=0.9)
            ax.annotate(label, (tr[key], 1.0), xycoords=("data", "axes fraction"),
                        xytext=(3, -12), textcoords="offset points", fontsize=9)


def _in_window(t: np.ndarray, window) -> np.ndarray:
    return (t >= window[0]) & (t <= window[1])


def _impact_rows(result, i: int) -> np.ndarray:
    return np.flatnonzero(result.trace.impact[:, i] != 0)


def _wall_color(i: int) -> str:
    return f"C{i}"


def _clip_halfplane(poly: np.ndarray, normal, offset: float) -> np.ndarray:
    """Part of a convex polygon (k, 2) where ``normal . p - offset <= 0`` (the forbidden
    side of a wall), Sutherland–Hodgman."""
    out = []
    d = poly @ np.asarray(normal) - offset
    for k in range(len(poly)):
        p, q, dp, dq = poly[k], poly[(k + 1) % len(poly)], d[k], d[(k + 1) % len(poly)]
        if dp <= 0:
            out.append(p)
        if dp * dq < 0:
            out.append(p + dp / (dp - dq) * (q - p))
    return np.array(out).reshape(-1, 2)


def _view_box(result, margin: float = 0.3) -> tuple[float, float, float, float]:
    """The circle's bounding box plus ``margin`` radii on each side [m]."""
    ref = result.controller.reference
    (cx, cy), r = ref.center, ref.radius
    m = r * (1.0 + margin)
    return cx - m, cx + m, cy - m, cy + m


def draw_walls(ax, walls, box, labels: bool = True) -> None:
    """Each wall as a line with its forbidden side hatched, clipped to ``box``."""
    x0, x1, y0, y1 = box
    rect = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    for i, w in enumerate(walls):
        bad = _clip_halfplane(rect, w.normal, w.offset)
        if len(bad) >= 3:
            ax.add_patch(Polygon(bad, closed=True, facecolor="0.85", edgecolor="0.5",
                                 hatch="///", lw=0, zorder=1))
        line = _clip_halfplane(_clip_halfplane(rect, w.normal, w.offset),
                               -np.asarray(w.normal), -w.offset)
        if len(line):
            label = f"wall '{w.name}'" + (" (forbidden side hatched)" if i == 0 else "")
            ax.plot(line[:, 0], line[:, 1], color="k", lw=2, zorder=2,
                    label=label if labels else None)


def _draw_paths(ax, result, rows=slice(None), labels: bool = True) -> None:
    """The target circle X^nc (dotted), q_d (dashed) and the real path (solid)."""
    ref = result.controller.reference
    circle = np.array([ref.point(v) for v in np.linspace(0.0, ref.period, 400)])
    xy, xyd = result.task_xy("q")[rows], result.task_xy("qd")[rows]
    lab = (lambda text: text) if labels else (lambda text: None)
    ax.plot(circle[:, 0], circle[:, 1], color="0.35", ls=":", lw=1.5, zorder=3,
            label=lab(r"target circle $X^{nc}$"))
    ax.plot(xyd[:, 0], xyd[:, 1], color="C0", ls="--", lw=1.3, zorder=4,
            label=lab(r"desired $q_d$"))
    ax.plot(xy[:, 0], xy[:, 1], color="C3", lw=1.0, zorder=5,
            label=lab("end effector (real)"))


# ----------------------------------------------------------------------------------------
# the figures
# ----------------------------------------------------------------------------------------
def _first_cycle_transitions(result, most: int = 3) -> list[dict]:
    """The transitions I_0 of cycle 0 that started (at most ``most``)."""
    table = result.cycle_table()
    trs = table[0]["transitions"] if table else []
    return [tr for tr in trs if tr["tau0"] is not None][:most]


def _transition_rows(result, tr: dict) -> np.ndarray:
    """Trace rows of [tau0, t_f] of ``tr`` (t_f: the end of the run if never reached)."""
    end = tr["t_f"] if tr["t_f"] is not None else float(result.trace.t[-1])
    return np.flatnonzero(_in_window(result.trace.t, (tr["tau0"], end)))


def _padded_box(xy: np.ndarray, pad: float = 0.15) -> tuple[float, float, float, float]:
    (x0, y0), (x1, y1) = xy.min(axis=0), xy.max(axis=0)
    p = pad * max(x1 - x0, y1 - y0, 1e-3)
    return x0 - p, x1 + p, y0 - p, y1 + p


def _xy_axes(ax, result, box, title: str, rows=slice(None), labels: bool = True) -> None:
    """Walls (drawn over the whole circle's view), paths and limits ``box`` [m]."""
    draw_walls(ax, result.controller.walls, _view_box(result, margin=2.0), labels=labels)
    _draw_paths(ax, result, rows, labels=labels)
    ax.set(xlim=box[:2], ylim=box[2:], xlabel="x [m]", ylabel="y [m]", title=title)
    ax.set_aspect("equal", adjustable="box")


def plot_xy_path(result, path: Path, name: str | None = None) -> Path:
    """Fig. 6: the task-space path, the walls and the target, with one zoom panel per
    transition I_0 of the first cycle (the bounces of the accumulation of impacts)."""
    trs = [tr for tr in _first_cycle_transitions(result)
           if _transition_rows(result, tr).size >= 2]
    fig = Figure(figsize=(12.0 if trs else 7.5, 7.4), layout="constrained")
    mosaic = [["main", f"z{k}"] for k in range(len(trs))] or [["main"]]
    axd = fig.subplot_mosaic(mosaic, width_ratios=[1.7, 1] if trs else None)
    ax = axd["main"]
    _xy_axes(ax, result, _view_box(result),
             _title(name, r"end-effector path in the $xOy$ plane"))
    ax.plot(*result.task_xy("q")[0], "o", color="C3", ms=5, zorder=6, label="start")
    ax.legend(loc="best", fontsize=8, framealpha=0.9)
    for k, tr in enumerate(trs):
        rows = _transition_rows(result, tr)
        box = _padded_box(result.task_xy("q")[rows])
        tag = f"({chr(ord('a') + k)})"
        t_f = tr["t_f"] if tr["t_f"] is not None else float(result.trace.t[rows[-1]])
        _xy_axes(axd[f"z{k}"], result, box,
                 rf"{tag} $I_0$ onto {'+'.join(tr['walls'])}: path on "
                 rf"$[\tau_0, t_f]$ = [{tr['tau0']:.2f}, {t_f:.2f}] s",
                 rows=slice(rows[0], rows[-1] + 1), labels=False)
        axd[f"z{k}"].title.set_fontsize(9)
        ax.add_patch(Rectangle((box[0], box[2]), box[1] - box[0], box[3] - box[2],
                               fill=False, edgecolor="0.2", lw=0.8, zorder=7))
        ax.annotate(tag, (box[0], box[3]), xytext=(-2, 2), textcoords="offset points",
                    ha="right", va="bottom", fontsize=9)
    return _save(fig, path)


def _plot_gaps(ax, result, window=None, walls=None) -> None:
    """gap(t) of the walls named in ``walls`` (default all) with their impacts marked."""
    tr = result.trace
    rows = slice(None) if window is None else _in_window(tr.t, window)
    for i, wname in enumerate(result.wall_names):
        if walls is not None and wname not in walls:
            continue
        ax.plot(tr.t[rows], tr.gap[rows, i], color=_wall_color(i), lw=1.0,
                label=f"gap of '{wname}'")
        hit = _impact_rows(result, i)
        if window is not None:
            hit = hit[_in_window(tr.t[hit], window)]
        ax.plot(tr.t[hit], tr.gap[hit, i], "x", color=_wall_color(i), ms=5,
                label=f"impacts on '{wname}'")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set(xlabel="t [s]", ylabel="gap [m]")
    ax.legend(loc="best" if window else "upper right", fontsize=8, framealpha=0.9)


def _zoom_panel(ax, result, window, plot_one) -> set:
    """A panel on ``window`` with the phases, ``plot_one(ax, sel)`` and the instants of
    I_0 marked; returns the phases drawn."""
    tr = result.trace
    sel = _in_window(tr.t, window)
    present = shade_phases(ax, tr.t[sel], tr.phase[sel])
    plot_one(ax, sel)
    mark_transition(ax, first_transition(result))
    ax.set_xlim(window)
    return present


def plot_gap(result, path: Path, name: str | None = None) -> Path:
    """The gap of each wall over time with the phases, and a zoom on I_0."""
    window = zoom_window(result)
    fig, axes = _figure(nrows=2 if window else 1, height=7.6 if window else 4.6)
    tr = result.trace
    present = shade_phases(axes[0], tr.t, tr.phase)
    _plot_gaps(axes[0], result)
    axes[0].set_title(_title(name, "distance to each wall (gap) and impacts"))
    if window:
        walls = first_transition(result)["walls"]
        present |= _zoom_panel(axes[1], result, window,
                               lambda ax, sel: _plot_gaps(ax, result, window, walls))
        axes[1].set_title(rf"zoom on the first transition $I_0$ (onto {'+'.join(walls)}): "
                          "the accumulation of impacts")
    phase_legend(fig, present)
    return _save(fig, path)


def plot_lyapunov(result, path: Path, name: str | None = None) -> Path:
    """Fig. 8: V(t) on a log scale, and V on I_0 = [tau0, t_f] (linear)."""
    window = zoom_window(result, pad=0.05)
    fig, axes = _figure(nrows=2 if window else 1, height=7.6 if window else 4.6)
    tr = result.trace
    V = np.asarray(tr.V, float)
    pos = V[V > 0]
    floor = pos.min() if pos.size else 1e-300
    present = shade_phases(axes[0], tr.t, tr.phase)
    axes[0].semilogy(tr.t, np.maximum(V, floor), color="k", lw=1.0)
    axes[0].set(xlabel="t [s]", ylabel="V [J]",
                title=_title(name, "Lyapunov function V(t) of (13), log scale"
                                   + (f" (V = 0 drawn at {floor:.0e})" if pos.size < V.size
                                      else "")))
    if window:
        present |= _zoom_panel(axes[1], result, window,
                               lambda ax, sel: ax.plot(tr.t[sel], V[sel], color="k", lw=1.0))
        axes[1].set(xlabel="t [s]", ylabel="V [J]",
                    title=r"zoom on $I_0 = [\tau_0, t_f]$, linear scale: V jumps at the "
                          r"first impact $t_0$, then decreases")
    phase_legend(fig, present)
    return _save(fig, path)


def _force_ylim(result, i: int) -> float:
    """Top of the force axis of wall i: 1.3 x the largest constrained-phase value [N]."""
    tr = result.trace
    on = np.isin(tr.phase, (Phase.CONSTRAINED, Phase.TAKEOFF)) & (tr.impact[:, i] == 0)
    top = float(np.nanmax(np.r_[tr.lam[on, i], tr.lam_design[:, i], 0.0]))
    return 1.3 * top if top > 0 else 1.0


def plot_contact_force(result, path: Path, name: str | None = None) -> Path:
    """Fig. 7 right: lambda = P/h per wall and the designed force, spikes clipped."""
    tr = result.trace
    m = len(result.wall_names)
    fig, axes = _figure(nrows=m, height=3.0 * m + 1.4)
    present = set()
    for i, (ax, wname) in enumerate(zip(axes, result.wall_names)):
        top = _force_ylim(result, i)
        present |= shade_phases(ax, tr.t, tr.phase)
        ax.plot(tr.t, tr.lam[:, i], color=_wall_color(i), lw=2.4, alpha=0.75,
                label=r"$\lambda = P/h$ (simulated)")
        ax.plot(tr.t, tr.lam_design[:, i], color="k", ls="--", lw=1.0,
                label=r"designed $\lambda$: $\beta$ (22), $C_1(t_d - t)$ (23), $C_2$")
        off = np.union1d(_impact_rows(result, i), np.flatnonzero(tr.lam[:, i] > top))
        ax.plot(tr.t[off], np.full(off.size, top), "^", color=_wall_color(i), ms=5,
                clip_on=False, label="impacts (P/h spikes clipped)")
        ax.set(ylim=(-0.05 * top, top), xlabel="t [s]", ylabel=rf"$\lambda$ on '{wname}' [N]")
        ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    axes[0].set_title(_title(name, r"contact force $\lambda$ per wall; y range set by the "
                                   "constrained phases, impacts clipped (▲)"))
    phase_legend(fig, present)
    return _save(fig, path)


def plot_phases(result, path: Path, name: str | None = None) -> Path:
    """Fig. 7 left: the phase of the switching controller and the joint torques."""
    tr = result.trace
    fig, (ax_p, ax_u) = _figure(nrows=2, height=6.6, height_ratios=(1, 2))
    ax_p.sharex(ax_u)
    ax_p.step(tr.t, tr.phase, where="post", color="k", lw=1.0)
    ax_p.set_yticks([p.value for p in Phase], [p.name.lower() for p in Phase])
    ax_p.set_ylim(-0.5, len(Phase) - 0.5)
    ax_p.set(ylabel="phase", title=_title(name, "the switching controller: phase and "
                                                "joint torques u(t)"))
    ax_p.grid(axis="y", lw=0.4)
    ax_p.tick_params(labelbottom=False)
    present = shade_phases(ax_u, tr.t, tr.phase)
    for j in range(tr.u.shape[1]):
        ax_u.plot(tr.t, tr.u[:, j], color=f"C{j}", lw=0.9, label=f"u{j + 1} (joint {j + 1})")
    ax_u.set(xlabel="t [s]", ylabel="u [N m]")
    ax_u.legend(loc="upper right", fontsize=8, framealpha=0.9)
    phase_legend(fig, present)
    return _save(fig, path)


_PLOTTERS = (plot_xy_path, plot_gap, plot_lyapunov, plot_contact_force, plot_phases)


def make_figures(result, out_dir, name: str | None = None) -> list[Path]:
    """Write the five figures of ``result`` into ``out_dir``; returns their paths.

    ``name``: optional scenario name used as a prefix of the titles.
    """
    result = filled(result)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return [plot(result, out_dir / fname, name)
            for plot, fname in zip(_PLOTTERS, FIGURE_FILES)]


__all__ = ["FIGURE_FILES", "PHASE_COLORS", "make_figures", "phase_legend", "phase_runs",
           "shade_phases"]
