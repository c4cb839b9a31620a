"""Paper-style figures of a closed-loop run [MB08, §8, Figs. 6-8].

:func:`make_figures` writes, for a :class:`controllers.closed_loop.ClosedLoopResult`:

1. ``xy_path.png`` — the walls (forbidden side hatched), the target circle X^nc, the real
   end-effector path and the desired q_d path (Fig. 6), with an inset on the first
   transition I_0;
2. ``gap.png`` — the gap of each wall over time, phases shaded, impacts marked, and a zoom
   on I_0 (the accumulation of impacts);
3. ``lyapunov.png`` — V(t) (13) on a log scale and a zoom on I_0 = [tau0, t_f] (Fig. 8);
4. ``contact_force.png`` — lambda = P/h per wall and the designed force (Fig. 7 right),
   the axis limited to the constrained-phase values (the impact impulses are clipped);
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
from matplotlib.patches import Patch, Polygon

from controllers.phases import Phase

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
    Phase.FREE: "free (Ω_2k)",
    Phase.APPROACH: "approach [τ0, t0)",
    Phase.IMPACTS: "impacts [t0, t_f]",
    Phase.CONSTRAINED: "constrained (Ω_2k+1)",
    Phase.TAKEOFF: "take-off [t_d, t_d+ε]",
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
    from controllers.evaluate import atomic_write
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


def shade_phases(ax, t: np.ndarray, phase: np.ndarray, legend: bool = False,
                 loc: str = "upper right"):
    """Colour the background of ``ax`` by the phase of the controller (optional legend of
    the phases present, added as a separate artist so it does not replace a curve legend)."""
    present = []
    for a, b, ph in phase_runs(t, phase):
        ax.axvspan(a, b, color=PHASE_COLORS[ph], alpha=0.6, lw=0, zorder=0)
        if ph not in present:
            present.append(ph)
    if legend:
        handles = [Patch(facecolor=PHASE_COLORS[p], edgecolor="0.6", label=PHASE_LABELS[p])
                   for p in sorted(present)]
        leg = ax.legend(handles=handles, loc=loc, fontsize=7, ncol=len(handles),
                        title="phase", title_fontsize=7, framealpha=0.9)
        ax.add_artist(leg)
    return present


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
    for key, label, style in (("tau0", "τ0", ":"), ("t0", "t0", "--"), ("t_f", "t_f", "-.")):
        if tr.get(key) is not None:
            ax.axvline(tr[key], color="k", ls=style, lw=0.9)
            ax.annotate(label, (tr[key], 1.0), xycoords=("data", "axes fraction"),
                        xytext=(2, -10), textcoords="offset points", fontsize=8)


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


def draw_walls(ax, walls, box) -> None:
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
            ax.plot(line[:, 0], line[:, 1], color="k", lw=2, zorder=2,
                    label=f"wall '{w.name}' (forbidden side hatched)" if i == 0 else
                    f"wall '{w.name}'")


def _draw_paths(ax, result, rows=slice(None), labels: bool = True) -> None:
    ref = result.controller.reference
    s = np.linspace(0.0, ref.period, 400)
    circle = np.array([ref.point(v) for v in s])
    xy, xyd = result.task_xy("q")[rows], result.task_xy("qd")[rows]
    lab = (lambda text: text) if labels else (lambda text: None)
    ax.plot(circle[:, 0], circle[:, 1], color="0.35", ls=":", lw=1.5, zorder=3,
            label=lab("target circle X^nc"))
    ax.plot(xyd[:, 0], xyd[:, 1], color="C0", ls="--", lw=1.3, zorder=4,
            label=lab("desired q_d"))
    ax.plot(xy[:, 0], xy[:, 1], color="C3", lw=1.0, zorder=5,
            label=lab("end effector (real)"))


# ----------------------------------------------------------------------------------------
# the figures
# ----------------------------------------------------------------------------------------
def plot_xy_path(result, path: Path, name: str | None = None) -> Path:
    """Fig. 6: the task-space path, the walls and the target, with an inset on I_0."""
    fig, (ax,) = _figure(height=7.0, width=7.5)
    box = _view_box(result)
    draw_walls(ax, result.controller.walls, box)
    _draw_paths(ax, result)
    xy = result.task_xy("q")
    ax.plot(*xy[0], "o", color="C3", ms=5, zorder=6, label="start")
    ax.set(xlim=box[:2], ylim=box[2:], xlabel="x [m]", ylabel="y [m]",
           title=_title(name, "end-effector path in the xOy plane"))
    ax.set_aspect("equal", adjustable="box")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.9)
    _xy_inset(ax, result)
    return _save(fig, path)


def _xy_inset(ax, result) -> None:
    """Inset zooming on the path during I_0 (the bounces of the accumulation)."""
    window = zoom_window(result, pad=0.0)
    if window is None:
        return
    rows = np.flatnonzero(_in_window(result.trace.t, window))
    if rows.size < 2:
        return
    xy = result.task_xy("q")[rows]
    (x0, y0), (x1, y1) = xy.min(axis=0), xy.max(axis=0)
    pad = 0.15 * max(x1 - x0, y1 - y0, 1e-3)
    box = (x0 - pad, x1 + pad, y0 - pad, y1 + pad)
    ins = ax.inset_axes([0.56, 0.56, 0.42, 0.42])
    draw_walls(ins, result.controller.walls, box)
    _draw_paths(ins, result, slice(rows[0], rows[-1] + 1), labels=False)
    ins.set(xlim=box[:2], ylim=box[2:], title="zoom on I_0 (not to scale)")
    ins.title.set_fontsize(8)
    ins.tick_params(labelsize=7)
    ax.indicate_inset_zoom(ins, edgecolor="0.3")


def _plot_gaps(ax, result, window=None) -> None:
    tr = result.trace
    rows = slice(None) if window is None else _in_window(tr.t, window)
    for i, wname in enumerate(result.wall_names):
        ax.plot(tr.t[rows], tr.gap[rows, i], color=_wall_color(i), lw=1.0,
                label=f"gap of '{wname}'")
        hit = _impact_rows(result, i)
        if window is not None:
            hit = hit[_in_window(tr.t[hit], window)]
        ax.plot(tr.t[hit], tr.gap[hit, i], "x", color=_wall_color(i), ms=4,
                label=f"impacts on '{wname}'")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set(xlabel="t [s]", ylabel="gap [m]")


def plot_gap(result, path: Path, name: str | None = None) -> Path:
    """The gap of each wall over time with the phases, and a zoom on I_0."""
    window = zoom_window(result)
    fig, axes = _figure(nrows=2 if window else 1, height=7.0 if window else 4.0)
    tr = result.trace
    shade_phases(axes[0], tr.t, tr.phase, legend=True, loc="lower center")
    _plot_gaps(axes[0], result)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(_title(name, "distance to each wall, phases in the background"))
    if window:
        sel = _in_window(tr.t, window)
        shade_phases(axes[1], tr.t[sel], tr.phase[sel])
        _plot_gaps(axes[1], result, window)
        mark_transition(axes[1], first_transition(result))
        axes[1].set_xlim(window)
        axes[1].set_title("zoom on the first transition I_0: accumulation of impacts")
    return _save(fig, path)


def plot_lyapunov(result, path: Path, name: str | None = None) -> Path:
    """Fig. 8: V(t) on a log scale, and V on I_0 = [tau0, t_f] (linear)."""
    window = zoom_window(result, pad=0.05)
    fig, axes = _figure(nrows=2 if window else 1, height=7.0 if window else 4.0)
    tr = result.trace
    V = np.asarray(tr.V, float)
    pos = V[V > 0]
    floor = pos.min() if pos.size else 1e-300
    shade_phases(axes[0], tr.t, tr.phase, legend=True, loc="lower left")
    axes[0].semilogy(tr.t, np.maximum(V, floor), color="k", lw=1.0)
    axes[0].set(xlabel="t [s]", ylabel="V [J]",
                title=_title(name, f"Lyapunov function V(t) (13), log scale "
                                   f"(V = 0 drawn at {floor:.1e})"))
    if window:
        sel = _in_window(tr.t, window)
        shade_phases(axes[1], tr.t[sel], tr.phase[sel])
        axes[1].plot(tr.t[sel], V[sel], color="k", lw=1.0)
        mark_transition(axes[1], first_transition(result))
        axes[1].set(xlim=window, xlabel="t [s]", ylabel="V [J]",
                    title="zoom on I_0 = [τ0, t_f] (linear scale): V jumps at t0, "
                          "then decreases")
    return _save(fig, path)


def _force_ylim(result, i: int) -> float:
    """Top of the force axis of wall i: 1.3 x the largest constrained-phase value [N]."""
    tr = result.trace
    on = np.isin(tr.phase, (Phase.CONSTRAINED, Phase.TAKEOFF)) & (tr.impact[:, i] == 0)
    vals = np.r_[tr.lam[on, i], tr.lam_design[:, i], 0.0]
    top = float(np.nanmax(vals))
    return 1.3 * top if top > 0 else 1.0


def plot_contact_force(result, path: Path, name: str | None = None) -> Path:
    """Fig. 7 right: lambda = P/h per wall and the designed force, spikes clipped."""
    tr = result.trace
    m = len(result.wall_names)
    fig, axes = _figure(nrows=m, height=3.2 * m + 0.6)
    for i, (ax, wname) in enumerate(zip(axes, result.wall_names)):
        top = _force_ylim(result, i)
        shade_phases(ax, tr.t, tr.phase, legend=(i == 0), loc="upper left")
        ax.plot(tr.t, tr.lam[:, i], color=_wall_color(i), lw=1.0, label="λ = P/h (measured)")
        ax.plot(tr.t, tr.lam_design[:, i], color="k", ls="--", lw=1.0,
                label="designed λ (β, C1 (t_d − t), C2)")
        clipped = np.flatnonzero(tr.lam[:, i] > top)
        ax.plot(tr.t[clipped], np.full(clipped.size, top), "^", color=_wall_color(i),
                ms=4, clip_on=False, label=f"clipped impact spikes ({clipped.size})")
        ax.set(ylim=(-0.05 * top, top), xlabel="t [s]", ylabel=f"λ on '{wname}' [N]")
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_title(_title(name, "contact force λ = P/h; y axis set by the constrained "
                                   "phases, impact impulses clipped (▲)"))
    return _save(fig, path)


def plot_phases(result, path: Path, name: str | None = None) -> Path:
    """Fig. 7 left: the phase of the switching controller and the joint torques."""
    tr = result.trace
    fig, (ax_p, ax_u) = _figure(nrows=2, height=6.0, height_ratios=(1, 2))
    ax_p.sharex(ax_u)
    ax_p.step(tr.t, tr.phase, where="post", color="k", lw=1.0)
    ax_p.set_yticks([p.value for p in Phase], [p.name.lower() for p in Phase])
    ax_p.set_ylim(-0.5, len(Phase) - 0.5)
    ax_p.set(ylabel="phase", title=_title(name, "the switching controller: phase and "
                                                "joint torques u(t)"))
    ax_p.grid(axis="y", lw=0.4)
    ax_p.tick_params(labelbottom=False)
    shade_phases(ax_u, tr.t, tr.phase)
    for j in range(tr.u.shape[1]):
        ax_u.plot(tr.t, tr.u[:, j], color=f"C{j}", lw=0.9, label=f"u{j + 1} (joint {j + 1})")
    ax_u.set(xlabel="t [s]", ylabel="u [N m]")
    ax_u.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


_PLOTTERS = (plot_xy_path, plot_gap, plot_lyapunov, plot_contact_force, plot_phases)


def make_figures(result, out_dir, name: str | None = None) -> list[Path]:
    """Write the five figures of ``result`` into ``out_dir``; returns their paths.

    ``name``: optional scenario name used as a prefix of the titles.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return [plot(result, out_dir / fname, name)
            for plot, fname in zip(_PLOTTERS, FIGURE_FILES)]


__all__ = ["FIGURE_FILES", "PHASE_COLORS", "make_figures", "phase_runs", "shade_phases"]
