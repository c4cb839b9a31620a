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
from sim.jit import inlined

#: Numba-side circle: centre (2,), radius, omega (signed), start angle, extra (n - 2,),
#: period, and per wall the exit/entry times in [0, period) (NaN: never crosses).
RefParams = namedtuple("RefParams", ["center", "radius", "omega", "a0", "extra", "period",
                                     "t_exit", "t_entry"])


def crossing_times(ref: CircleReference, walls) -> tuple[np.ndarray, np.ndarray]:
    """Exit and entry times in [0, period) of the circle w.r.t. each wall (NaN if none).

    The gap of wall i along the circle is ``g(a) = n.C + r cos(a - b) - c`` with
    ``b = atan2(n_y, n_x)``; it vanishes at ``a = b ± arccos((c - n.C) / r)``.
    """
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


def make_ref_params(ref: CircleReference, walls, n: int) -> RefParams:
    extra = np.zeros(max(n - 2, 0))
    if n > 2:
        if len(ref.extra) != n - 2:
            from sim.errors import ConfigError
            raise ConfigError(
                f"a {n}-link arm needs {n - 2} extra reference coordinate(s) (orientation phi"
                f"{', then joint angles' if n > 3 else ''}), got extra={ref.extra!r}."
            )
        extra[:] = ref.extra
    t_exit, t_entry = crossing_times(ref, walls)
    return RefParams(np.array(ref.center, float), float(ref.radius), float(ref.omega),
                     float(ref.start_angle), extra, float(ref.period), t_exit, t_entry)


@inlined
def reference_q(ref, R, c, n, t, q, dq, ddq):
    """q^nc(t), dq^nc(t), ddq^nc(t) (n,) in paper coordinates."""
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


@inlined
def next_time_after(t_mod, period, t):
    """The first instant >= t congruent to ``t_mod`` modulo ``period`` (NaN stays NaN)."""
    if not np.isfinite(t_mod):
        return np.nan
    k = np.ceil((t - t_mod) / period - 1e-12)
    return t_mod + k * period
