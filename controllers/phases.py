"""The phase machine of the switching controller [MB08, (8), (10)].

A cycle k of the task is ``Ω_2k^{J_k} ∪ I_k^{J_k} ∪ Ω_2k+1^{J'_k}`` (8): free motion, a
transition with impacts, constrained motion, and a take-off at the end. With several walls
a cycle may contain several transitions (floor, then floor and wall) and several take-offs
(floor first, then the wall).

:class:`Phase` names the law in force; :func:`next_phase` is the pure transition function
of the machine, driven by the events of one step; :class:`SwitchingState` is the named
memory of the controller (instants, sets of walls, design values), kept in a numpy record so
that the compiled loop and Python read the same fields.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from sim.jit import callee


class Phase(IntEnum):
    """The law in force [MB08, (10)-(12)]."""

    FREE = 0          #: Ω_2k: no wall active; U_nc tracks q^nc.
    APPROACH = 1      #: I_k on [tau0, t0): q_d = q_d* of (14)-(16); U_t = U_nc.
    IMPACTS = 2       #: I_k on [t0, t_f]: (q_d)_p = 0; U_t with s-bar (12).
    CONSTRAINED = 3   #: Ω_2k+1 on [t_f, t_d]: U_c with the desired force (19)/(23).
    TAKEOFF = 4       #: [t_d, t_d + eps]: q_r* of (26), Prop. 4.


# Events of one step (bit flags), computed by the closed loop from the state and the step.
EV_APPROACH = 1        #: (17) holds for walls not yet active: a transition starts (tau0).
EV_IMPACT = 2          #: an approached wall received its first impulse (t0).
EV_SETTLED = 4         #: the accumulation of impacts is over (t_f).
EV_DETACH = 8          #: t reached the planned detachment instant t_d.
EV_TAKEOFF_DONE = 16   #: t reached t_d + eps.

EVENT_NAMES = {EV_APPROACH: "approach", EV_IMPACT: "impact", EV_SETTLED: "settled",
               EV_DETACH: "detach", EV_TAKEOFF_DONE: "takeoff_done"}


@callee
def next_phase(phase, events, walls_remain):
    """The phase after a step with ``events`` (bit flags ``EV_*``).

    ``walls_remain``: after a take-off, whether some walls stay active (then the machine
    returns to CONSTRAINED on them, else to FREE). At most one transition per step;
    detachment takes precedence over a new approach in a constrained phase.
    """
    if phase == Phase.FREE:
        if events & EV_APPROACH:
            return Phase.APPROACH
        return Phase.FREE
    if phase == Phase.APPROACH:
        if events & EV_IMPACT:
            return Phase.IMPACTS
        return Phase.APPROACH
    if phase == Phase.IMPACTS:
        if events & EV_SETTLED:
            return Phase.CONSTRAINED
        return Phase.IMPACTS
    if phase == Phase.CONSTRAINED:
        if events & EV_DETACH:
            return Phase.TAKEOFF
        if events & EV_APPROACH:
            return Phase.APPROACH
        return Phase.CONSTRAINED
    if phase == Phase.TAKEOFF:
        if events & EV_TAKEOFF_DONE:
            return Phase.CONSTRAINED if walls_remain else Phase.FREE
        return Phase.TAKEOFF
    return phase


@callee
def transition_overdue(phase, t, t_deadline):
    """Whether a transition I_k = [tau0, t_f] is still open at ``t`` past its deadline
    (see :func:`controllers.law.transition_deadline`): the phase is APPROACH or IMPACTS and
    ``t >= t_deadline``. The other phases end on the reference's schedule (tau0 from (17),
    t_d, t_d + eps), so only a transition, whose end t0 / t_f depends on the state, can be
    held open by the torque applied."""
    if phase != Phase.APPROACH and phase != Phase.IMPACTS:
        return False
    return t >= t_deadline - 1e-12


#: Record layout of the controller memory (one record) used by the compiled loop.
STATE_DTYPE = np.dtype([
    ("phase", np.int64),        # Phase
    ("cycle", np.int64),        # index k of the current cycle (-1 before the first)
    ("row", np.int64),          # index of the current transition in the statistics table
    ("active", np.int64),       # bit mask J of the walls on which the arm is constrained
    ("target", np.int64),       # bit mask of the walls approached in the current I_k
    ("release", np.int64),      # bit mask r of the walls to release at t_d
    ("tau0", np.float64), ("tau1", np.float64), ("t0", np.float64), ("t_f", np.float64),
    ("t_d", np.float64),
    ("t_contact", np.float64),  # start of the current uninterrupted contact of the targets
    ("V_tau0", np.float64), ("V1_tau0", np.float64), ("depth", np.float64),
    ("t_blend", np.float64),    # start of the tangential blend of the constrained phase
    ("V_prev", np.float64),     # V at the previous step (jumps sigma_V)
    ("jump_pending", np.int64),  # 1: the step just taken was an impact step of I_k
    ("first_jump", np.int64),   # 1: that impact step was t0
    ("rebound_open", np.int64),  # 1: between t0 and the second impact (height H)
    ("n_rows", np.int64),
    ("flow_pending", np.int64),  # 1: the step just taken was a flow step of [t0, t_f]
    ("t_deadline", np.float64),  # the current transition must have reached t_f by then
])

#: Per-transition statistics (Prop. 1 / Theorem 1 quantities), one row per I_k.
STATS_DTYPE = np.dtype([
    ("cycle", np.int64), ("walls", np.int64),
    ("tau0", np.float64), ("tau1", np.float64), ("t0", np.float64), ("t_f", np.float64),
    ("t_d", np.float64),
    ("n_impacts", np.int64), ("V_tau0", np.float64), ("V_t0_minus", np.float64),
    ("sigma_V_first", np.float64), ("sigma_V_rest", np.float64),
    ("sigma_V_rest_max", np.float64), ("V_t_f", np.float64), ("H", np.float64),
    ("max_penetration", np.float64), ("depth", np.float64),
    ("force_err_sum", np.float64), ("force_ref_sum", np.float64), ("force_n", np.int64),
    ("impacts_after_td", np.int64), ("detached", np.int64),
    ("t0_by_contact", np.int64),  # 1: t0 was a contact that began without an impact
    # t_f is the instant U_c takes over (end of I_k, the phase switch); t_inf the end of the
    # first step of the persistent contact that decided it (the numerical accumulation point)
    # V_t_f: V at the end of the step that ended I_k (its accounted value, see account_jump);
    # V_t_inf: V at the start of the first step of that persistent contact
    ("t_inf", np.float64), ("V_t_inf", np.float64),
    ("n_impulse_steps", np.int64),  # steps in [t0, t_f] with an impulse on an approached wall
    ("n_jumps_rest", np.int64),     # jumps sigma_V(t_l), l >= 1, recorded (= n_impacts - 1)
    ("flow_V_sum", np.float64),     # sum of V's changes over the steps of [t0, t_f] without
                                    # an impact (condition (c) of Prop. 1, [t_inf, t_f] incl.)
    ("eps_t0", np.float64),         # ||q_p(t0)||, the epsilon of the p_eps-impact t0
    ("q_nc_tau0", np.float64),      # ||q_p^nc(tau0)|| (<= psi by (17))
    ("t_deadline", np.float64),     # deadline of t_f, set at tau0 (transition_deadline)
])


def new_state() -> np.ndarray:
    """A fresh controller memory (1-element record array)."""
    st = np.zeros(1, dtype=STATE_DTYPE)
    for f in ("tau0", "tau1", "t0", "t_f", "t_d", "t_contact", "V_tau0", "V1_tau0", "depth",
              "V_prev", "t_deadline"):
        st[f] = np.nan
    st["t_blend"] = -np.inf
    st["cycle"] = -1
    st["row"] = -1
    return st


def new_stats(max_rows: int) -> np.ndarray:
    s = np.zeros(max_rows, dtype=STATS_DTYPE)
    for f in STATS_DTYPE.names:
        if STATS_DTYPE[f] == np.float64:
            s[f] = np.nan
    s["force_err_sum"] = 0.0
    s["force_ref_sum"] = 0.0
    s["sigma_V_rest"] = 0.0
    s["sigma_V_rest_max"] = -np.inf
    s["max_penetration"] = 0.0
    s["H"] = 0.0
    s["flow_V_sum"] = 0.0
    return s


def mask_to_walls(mask: int, m: int) -> tuple[int, ...]:
    return tuple(i for i in range(m) if (int(mask) >> i) & 1)


@dataclass(frozen=True)
class SwitchingState:
    """A readable snapshot of the controller memory (see :data:`STATE_DTYPE`)."""

    phase: Phase
    cycle: int
    active: tuple[int, ...]
    target: tuple[int, ...]
    release: tuple[int, ...]
    tau0: float
    tau1: float
    t0: float
    t_f: float
    t_d: float
    V_tau0: float
    depth: float
    t_deadline: float = float("nan")

    @classmethod
    def from_record(cls, rec: np.ndarray, m: int) -> SwitchingState:
        r = rec[0]
        return cls(Phase(int(r["phase"])), int(r["cycle"]), mask_to_walls(r["active"], m),
                   mask_to_walls(r["target"], m), mask_to_walls(r["release"], m),
                   float(r["tau0"]), float(r["tau1"]), float(r["t0"]), float(r["t_f"]),
                   float(r["t_d"]), float(r["V_tau0"]), float(r["depth"]),
                   float(r["t_deadline"]))
