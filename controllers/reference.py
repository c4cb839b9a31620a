"""The unconstrained reference q^nc(t) (a circle in task space) and its wall crossings.

``q^nc = Q-coordinates of X^nc``: ``q_pos = R X^nc(t) - c`` and the constant extra
coordinates; analytic first and second derivatives. The times at which the circle leaves
(exit) and re-enters (entry) the admissible side of each wall are computed in closed form:
they give the exogenous detachment instants t_d of [MB08, §4, item (iii)].
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from controllers.config import CircleReference
from controllers.coordinates import ROW_AX, ROW_AY, ROW_BACK, ROW_GENERAL, ROW_LINK
from sim.jit import inlined

#: Numba-side circle: centre (2,), radius, omega (signed), start angle, extra (n - 2,),
#: period, and per wall the exit/entry times in [0, period) (NaN: never crosses).
#: phi_amp, phi_phase: the orientation's swing, phi^nc(t) = extra[0] + phi_amp sin(a(t) +
#: phi_phase) (:class:`controllers.config.CircleReference`; 0: the constant extra[0]).
RefParams = namedtuple("RefParams", ["center", "radius", "omega", "a0", "extra", "period",
                                     "t_exit", "t_entry", "phi_amp", "phi_phase"])


def crossing_times(ref: CircleReference, walls, arm=None) -> tuple[np.ndarray, np.ndarray]:
    """Exit and entry times in [0, period) of the circle w.r.t. each wall (NaN if none).

    The gap of wall i along the circle is ``g(a) = n.C + r cos(a - b) - c`` with
    ``b = atan2(n_y, n_x)``; it vanishes at ``a = b ± arccos((c - n.C) / r)``.
    """
    if arm is not None and any(not w.points[0].is_tip(arm.n) for w in walls):
        return point_crossing_times(ref, walls, arm)
    m = len(walls)
    t_exit = np.full(m, np.nan)
    t_entry = np.full(m, np.nan)
    cx, cy = ref.center
    w = ref.omega
    T = ref.period
    for i, wall in enumerate(walls):
        nx, ny = wall.normal
        k = (wall.offset - (nx * cx + ny * cy)) / ref.radius
        if not (-1.0 < k < 1.0):
            continue  # tangent or never crosses
        b = math.atan2(ny, nx)
        for a in (b + math.acos(k), b - math.acos(k)):
            # gap rate along time: dg/dt = -r sin(a - b) * omega
            rate = -ref.radius * math.sin(a - b) * w
            t = ((a - ref.start_angle) / w) % T
            if rate < 0:
                t_exit[i] = t
            else:
                t_entry[i] = t
    return t_exit, t_entry


def point_crossing_times(ref: CircleReference, walls, arm) -> tuple[np.ndarray,
                                                                  np.ndarray]:
    """Exit and entry times in [0, period) of the reference of each wall's point (NaN if
    none), for walls on points of the last link (issue 32): a wall on the tip has the closed
    form of :func:`crossing_times`; for another point the gap ``g_i^nc(t)`` of row i of
    :func:`reference_q` is sampled at 4096 instants of a period and each sign change is
    refined by Brent's method to 1e-13 s. A gap with more than one exit (or entry) per
    period is refused: the phase machine plans one transition and one detachment per wall
    and cycle [MB08, §4]."""
    from scipy.optimize import brentq

    from controllers.coordinates import coordinate_rows
    from sim.errors import ConfigError

    walls = tuple(walls)
    m = len(walls)
    n = arm.n
    rows, offs = coordinate_rows(arm, walls)
    tip_exit, tip_entry = crossing_times(ref, walls)  # closed form, right for tip rows
    rp = make_ref_params(ref, walls, n, t_exit=np.full(m, np.nan), t_entry=np.full(m, np.nan))
    q, dq, ddq = np.zeros(n), np.zeros(n), np.zeros(n)

    def gap(t, i):
        reference_q(rp, rows, offs, n, t, q, dq, ddq)
        return q[i]

    T = ref.period
    # half a sample off 0, so that a crossing at t = 0 (a circle centred on a wall) lies
    # inside an interval
    ts = (np.arange(4097) + 0.5) * (T / 4096)
    t_exit = np.full(m, np.nan)
    t_entry = np.full(m, np.nan)
    for i, w in enumerate(walls):
        if w.points[0].is_tip(n):
            t_exit[i], t_entry[i] = tip_exit[i], tip_entry[i]
            continue
        g = np.array([gap(t, i) for t in ts])
        exits, entries = [], []
        for k in range(len(ts) - 1):
            if (g[k] >= 0.0) != (g[k + 1] >= 0.0):
                t = brentq(gap, ts[k], ts[k + 1], args=(i,), xtol=1e-13)
                (exits if g[k] >= 0.0 else entries).append(t % T)
        if len(exits) > 1 or len(entries) > 1:
            raise ConfigError(
                f"the reference of the point {w.points[0].name!r} crosses wall "
                f"{w.name or i!r} {len(exits)} times out and {len(entries)} times in per "
                f"period: expected at most one exit and one entry per cycle (the phase "
                f"machine plans one transition per wall and cycle [MB08, §4]). Change the "
                f"orientation swing (CircleReference.orientation_amplitude) or the circle.")
        if exits:
            t_exit[i] = exits[0]
        if entries:
            t_entry[i] = entries[0]
    return t_exit, t_entry


def make_ref_params(ref: CircleReference, walls, n: int, *, arm=None, t_exit=None,
                    t_entry=None) -> RefParams:
    extra = np.zeros(max(n - 2, 0))
    if n > 2:
        if len(ref.extra) != n - 2:
            from sim.errors import ConfigError
            raise ConfigError(
                f"a {n}-link arm needs {n - 2} extra reference coordinate(s) (orientation phi"
                f"{', then joint angles' if n > 3 else ''}), got extra={ref.extra!r}."
            )
        extra[:] = ref.extra
    amp = float(getattr(ref, "orientation_amplitude", 0.0))
    if amp != 0.0 and n < 3:
        from sim.errors import ConfigError
        raise ConfigError(
            f"orientation_amplitude = {amp:g} swings the orientation phi of the last link, "
            f"a reference coordinate of arms with n >= 3 links; this arm has n = {n}. Use "
            f"orientation_amplitude=0 or a longer arm.")
    if t_exit is None:
        t_exit, t_entry = crossing_times(ref, walls, arm)
    return RefParams(np.array(ref.center, float), float(ref.radius), float(ref.omega),
                     float(ref.start_angle), extra, float(ref.period), t_exit, t_entry,
                     amp, float(getattr(ref, "orientation_phase", 0.0)))


@inlined
def reference_q(ref, R, c, n, t, q, dq, ddq):
    """q^nc(t), dq^nc(t), ddq^nc(t) (n,) in paper coordinates.

    The end effector's circle X^nc(t) and the last link's orientation phi^nc(t) (the
    constant ``extra[0]``, or swinging by ``phi_amp``) place every point of the last link:
    ``p^nc = X^nc - d_back (cos phi^nc, sin phi^nc)`` with ``d_back = R[r, ROW_BACK]``;
    a row on a point is ``a . p^nc - c_r`` (the tip's rows as before issue 32, with the
    same operations), the orientation row is phi^nc, a joint-angle row theta_k is the
    constant ``extra[k + 1]``.
    """
    a = ref.a0 + ref.omega * t
    ca = np.cos(a)
    sa = np.sin(a)
    r = ref.radius
    w = ref.omega
    x = ref.center[0] + r * ca
    y = ref.center[1] + r * sa
    vx = -r * w * sa
    vy = r * w * ca
    ax = -r * w * w * ca
    ay = -r * w * w * sa
    if R[0, ROW_GENERAL] == 0.0:
        # every wall on the tip: the code before issue 32, straight-line
        q[0] = R[0, 0] * x + R[0, 1] * y - c[0]
        q[1] = R[1, 0] * x + R[1, 1] * y - c[1]
        dq[0] = R[0, 0] * vx + R[0, 1] * vy
        dq[1] = R[1, 0] * vx + R[1, 1] * vy
        ddq[0] = R[0, 0] * ax + R[0, 1] * ay
        ddq[1] = R[1, 0] * ax + R[1, 1] * ay
        for k in range(2, n):
            q[k] = ref.extra[k - 2]
            dq[k] = 0.0
            ddq[k] = 0.0
        if ref.phi_amp == 0.0 or n < 3:
            return
    phi = ref.extra[0] if n > 2 else 0.0
    dphi = 0.0
    ddphi = 0.0
    if ref.phi_amp != 0.0:
        b = a + ref.phi_phase
        phi += ref.phi_amp * np.sin(b)
        dphi = ref.phi_amp * np.cos(b) * w
        ddphi = -ref.phi_amp * np.sin(b) * w * w
    for k in range(n):
        kind = R[k, ROW_LINK]
        if kind >= 0.0:
            back = R[k, ROW_BACK]
            px = x
            py = y
            pvx = vx
            pvy = vy
            pax = ax
            pay = ay
            if back != 0.0:
                cph = np.cos(phi)
                sph = np.sin(phi)
                px = x - back * cph
                py = y - back * sph
                pvx = vx + back * sph * dphi
                pvy = vy - back * cph * dphi
                pax = ax + back * (cph * dphi * dphi + sph * ddphi)
                pay = ay + back * (sph * dphi * dphi - cph * ddphi)
            q[k] = R[k, ROW_AX] * px + R[k, ROW_AY] * py - c[k]
            dq[k] = R[k, ROW_AX] * pvx + R[k, ROW_AY] * pvy
            ddq[k] = R[k, ROW_AX] * pax + R[k, ROW_AY] * pay
        elif kind == -1.0:
            q[k] = phi
            dq[k] = dphi
            ddq[k] = ddphi
        else:
            q[k] = ref.extra[np.int64(-1.0 - kind)]
            dq[k] = 0.0
            ddq[k] = 0.0


@inlined
def next_time_after(t_mod, period, t):
    """The first instant >= t congruent to ``t_mod`` modulo ``period`` (NaN stays NaN)."""
    if not np.isfinite(t_mod):
        return np.nan
    k = np.ceil((t - t_mod) / period - 1e-12)
    return t_mod + k * period
