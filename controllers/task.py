"""Task metrics that no controller state can fool: tracking, pushing, detaching, on schedule.

The [MB08] controller scores itself with V (13) against its own designed q_d, and q_d
follows the controller's phase machine: a torque that keeps a transition open keeps q_d at
the wall, so V stays small while the arm does not do the task (issue 29). The metrics here
read only what a real cell measures (the plant's joint angles, hence the tip, and the
contact forces) and the *reference's own schedule*: X^nc(t), the instants t_exit and
t_entry at which it leaves and re-enters the admissible side of each wall, and the design
constants of the task (psi, epsilon, the transition budget, beta, C1, C2). Nothing depends
on the phase, t0, t_f or q_d of the controller that ran.

What the task asks ([MB08, §2.1, §4 (i)-(iii), §5, §6]), per cycle k and per wall i that
the circle crosses, with the window [t_exit, t_entry] of that crossing:

* **track**: the tip follows X^nc(t) projected on the admissible set (the walls met alone
  or at right angles, as :func:`project`), at every instant;
* **contact**: the tip is on wall i (gap <= ``contact_gap``) by the contact deadline
  ``t_c = min(tau0 + transition_budget, t_entry - epsilon)``, with tau0 the schedule's
  start of the transition (the last instant before t_exit at which the reference's gap
  exceeds psi, (17)): the deadline of :func:`controllers.law.transition_deadline`;
* **push**: on [t_c, t_entry - epsilon] the tip stays on the wall (at least
  ``hold_fraction`` of the samples) and the normal contact force follows the force that
  the design prescribes on the schedule (:func:`prescribed_force`);
* **detach**: the tip leaves the wall (gap > ``contact_gap``) within
  [t_entry, t_entry + epsilon + ``detach_slack``].

A cycle is complete when every crossing that starts in it makes contact, holds and
detaches. A crossing whose contact deadline is after the episode's end is not scored; one
whose detachment window runs past the end is scored on contact and hold only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controllers.reference import crossing_times

#: The headline task cost: RMS tracking error [mm] + mean contact-force error [N] on the
#: scheduled constrained phases. A failed episode costs FAILED_TASK_COST (the tracking
#: error of a tip 1 m off the circle), so that it ranks below every completed one.
FAILED_TASK_COST = 1000.0


@dataclass(frozen=True)
class TaskTolerances:
    """How strictly the schedule is judged.

    contact_gap: a tip within this gap of a wall is on it [m].
    hold_fraction: share of the samples of a scheduled constrained phase that must be on
        the wall.
    detach_slack: the tip must have left the wall by t_entry + epsilon + detach_slack [s].
    early_contact: contact up to this long before t_exit counts for that crossing [s].
    tracking_multiple: an episode whose RMS tracking error exceeds this multiple of the
        oracle's on the same seed fails (issue 29 asks for 1.5: a residual policy must
        track within half again the error of the controller given the true model).
    """

    contact_gap: float = 1e-3
    hold_fraction: float = 0.8
    detach_slack: float = 0.5
    early_contact: float = 1.0
    tracking_multiple: float = 1.5

    def __post_init__(self):
        for name in ("contact_gap", "detach_slack", "early_contact", "tracking_multiple"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"TaskTolerances.{name} must be a finite number > 0, "
                                 f"got {v!r}.")
        if not 0.0 < self.hold_fraction <= 1.0:
            raise ValueError(f"TaskTolerances.hold_fraction must be in (0, 1], got "
                             f"{self.hold_fraction!r}.")


def project(point, walls) -> np.ndarray:
    """``point`` (2,) projected on the admissible set of ``walls`` (each wall violated is
    undone along its normal: exact for walls met alone or at right angles) [m]."""
    p = np.array(point, float)
    for w in walls:
        g = w.gap_of_point(p)
        if g < 0:
            p = p - g * np.array(w.normal)
    return p


@dataclass(frozen=True)
class Crossing:
    """One scheduled crossing of wall ``wall`` by the reference: it leaves the admissible
    side at ``t_exit`` and re-enters at ``t_entry``; the transition starts at ``tau0``
    and must have made contact by ``t_contact`` [s]."""

    wall: int
    cycle: int
    tau0: float
    t_exit: float
    t_entry: float
    t_contact: float


class TaskSchedule:
    """The schedule of a task (a :class:`controllers.closed_loop.TrackingController`'s
    reference, walls and design constants), from t = 0 (the episode's start)."""

    def __init__(self, controller):
        self.controller = controller
        self.reference = controller.reference
        self.walls = tuple(controller.walls)
        cfg = controller.config
        self.psi = float(cfg.psi)
        self.epsilon = float(cfg.epsilon)
        self.budget = float(cfg.transition_budget_s)
        self.beta, self.c1, self.c2 = float(cfg.beta), float(cfg.c1), float(cfg.c2)
        self.period = float(self.reference.period)
        n = controller.arm.n
        #: every wall on the end effector (the tasks before issue 32): the reference's gap
        #: and the plant's follow from the tip alone
        self.tip_only = all(w.points[0].is_tip(n) for w in self.walls)
        if self.tip_only:
            self.t_exit, self.t_entry = crossing_times(self.reference, self.walls)
        else:
            self.t_exit = np.array(controller.rp.t_exit, float)
            self.t_entry = np.array(controller.rp.t_entry, float)
        #: the walls on the tip, on which the tip's reference is projected
        self.tip_walls = tuple(w for w in self.walls if w.points[0].is_tip(n))
        self._lead = np.array([self._tau0_lead(i) for i in range(len(self.walls))])

    def gap_nc(self, i: int, t: float) -> float:
        """The reference's gap to wall ``i`` at ``t`` [m]: of the tip's circle X^nc(t), or
        for a wall on another point, of that point's reference (the gap row i of
        q^nc(t), :meth:`controllers.closed_loop.TrackingController.reference_q`)."""
        if self.tip_only:
            return float(self.walls[i].gap_of_point(np.array(self.reference.point(t))))
        return float(self.controller.reference_q(t)[0][i])

    def target(self, t: float) -> np.ndarray:
        """Where the tip is to be at ``t`` [m]: X^nc(t) projected on the tip's walls."""
        return project(self.reference.point(t), self.tip_walls)

    def gaps(self, theta) -> np.ndarray:
        """The gap of each wall's point for joint angles ``theta`` (m,) [m]: ``n_i . p_i -
        offset_i``, the plant's constraint rows when the walls are the plant's."""
        from sim.model import Model

        model = getattr(self, "_model", None)
        if model is None:
            model = self._model = Model(self.controller.arm)
        th = np.asarray(theta, float)
        return np.array([float(np.dot(w.normal, model.point(th, w.points[0].link,
                                                              w.points[0].s))) - w.offset
                         for w in self.walls])

    def _tau0_lead(self, i: int) -> float:
        """t_exit - tau0 for wall i: the reference's gap falls to psi that long before it
        exits (17) (bisection on the decreasing gap) [s]."""
        te = self.t_exit[i]
        if not math.isfinite(te):
            return math.nan
        lo, hi = te - 0.25 * self.period, te  # gap(lo) > psi >= gap(hi) = 0
        if self.gap_nc(i, lo) <= self.psi:
            return te - lo
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if self.gap_nc(i, mid) > self.psi:
                lo = mid
            else:
                hi = mid
        return te - hi

    def crossings(self, t_end: float) -> list[Crossing]:
        """Every crossing whose exit lies in [0, t_end), in time order."""
        out = []
        for i in range(len(self.walls)):
            te = self.t_exit[i]
            if not math.isfinite(te):
                continue
            k = 0
            while te + k * self.period < t_end:
                t_exit = te + k * self.period
                t_entry = t_exit + (self.t_entry[i] - te) % self.period
                tau0 = t_exit - self._lead[i]
                t_contact = min(tau0 + self.budget, t_entry - self.epsilon)
                out.append(Crossing(i, int(t_exit // self.period), tau0, t_exit, t_entry,
                                    t_contact))
                k += 1
        return sorted(out, key=lambda c: c.t_exit)

    def hold_window(self, c: Crossing, t) -> np.ndarray:
        """Which instants of ``t`` (array [s]) lie in crossing ``c``'s scheduled
        constrained phase [t_contact, t_entry - epsilon], where the wall is to be held."""
        t = np.asarray(t, float)
        return (t >= c.t_contact) & (t <= c.t_entry - self.epsilon)

    def contact_table(self, period_s: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """The schedule's contact force per control period: ``(f_task, on)``, both
        (steps, m). Row k is the period that ends at (k + 1) period_s; ``on`` is 1 in the
        scheduled constrained phases (:meth:`hold_window`), ``f_task`` the force that
        :meth:`prescribed_force` gives there [N] (0 elsewhere). The env's contact term
        (``EnvConfig.w_contact``) charges |f - f_task| where ``on``, as the task cost's
        force error does (:func:`task_metrics`)."""
        m = len(self.walls)
        t = (np.arange(steps) + 1.0) * float(period_s)
        f_task, on = np.zeros((steps, m)), np.zeros((steps, m))
        for c in self.crossings(steps * float(period_s)):
            for k in np.flatnonzero(self.hold_window(c, t)):
                on[k, c.wall] = 1.0
                f_task[k, c.wall] = self.prescribed_force(float(t[k]))[c.wall]
        return f_task, on

    def outside(self, t: float) -> np.ndarray:
        """Walls (bool (m,)) whose admissible side the reference has left at ``t``."""
        m = len(self.walls)
        out = np.zeros(m, bool)
        for i in range(m):
            if not math.isfinite(self.t_exit[i]):
                continue
            since = (t - self.t_exit[i]) % self.period
            out[i] = since < (self.t_entry[i] - self.t_exit[i]) % self.period
        return out

    def prescribed_force(self, t: float) -> np.ndarray:
        """The normal force [N] per wall that the design prescribes at ``t`` on the
        schedule: on the walls the reference is outside of, beta of (19)/(22) when the
        next scheduled event is a new exit; when it is a re-entry (a detachment t_d at
        t_entry), C1 (t_d - t) on the walls to release (Prop. 4 (i)) and C2 on the walls
        kept (23). Zero elsewhere. The schedule's version of the controller's
        ``lambda_target`` (Remark 6: lambda_p is the designed level)."""
        m = len(self.walls)
        f = np.zeros(m)
        act = self.outside(t)
        if not act.any():
            return f
        t_next_entry = np.full(m, np.inf)
        t_next_exit = np.inf
        for i in range(m):
            if not math.isfinite(self.t_exit[i]):
                continue
            if act[i]:
                t_next_entry[i] = t + (self.t_entry[i] - t) % self.period
            else:
                t_next_exit = min(t_next_exit, t + (self.t_exit[i] - t) % self.period)
        t_d = float(np.min(t_next_entry))
        if t_d <= t_next_exit:
            release = act & (np.abs(t_next_entry - t_d) < 1e-9)
            f[release] = self.c1 * max(t_d - t, 0.0)
            f[act & ~release] = self.c2
        else:
            f[act] = self.beta
        return f


def task_failure(failure, complete, rms, oracle_rms=None,
                 multiple: float = TaskTolerances().tracking_multiple) -> str | None:
    """Why an episode failed the task (``None``: it did the task): its ``failure`` name,
    ``"incomplete"`` (a cycle not completed), or ``"tracking"`` (RMS error ``rms`` above
    ``multiple`` times ``oracle_rms``, the oracle's on the same seed, when given)."""
    if failure:
        return failure
    if not complete:
        return "incomplete"
    if oracle_rms is not None and rms > multiple * oracle_rms:
        return "tracking"
    return None


def task_metrics(schedule: TaskSchedule, t, tip, force, *, t_end: float,
                 failure: str | None = None,
                 tolerances: TaskTolerances = TaskTolerances(), gaps=None) -> dict:
    """The task metrics of one episode from its samples.

    ``t`` (K,) sample instants [s]; ``tip`` (K, 2) the plant's end-effector position at
    them [m]; ``force`` (K, m) the normal contact force per wall [N] (the mean of the
    period that ends at ``t``); ``t_end``: the episode's scheduled end [s] (crossings
    whose detachment slack runs past it are not scored); ``failure``: the episode's
    failure name, if it terminated (its remaining crossings count as incomplete);
    ``gaps`` (K, m): the gap of each wall's point [m] (:meth:`TaskSchedule.gaps` of the
    plant's joint angles), needed when a wall acts on another point than the tip; with
    every wall on the tip, ``None`` computes them from ``tip``.

    Returns a dict: ``tracking_rms`` [m], ``tracking_max_per_cycle`` [m] (list),
    ``force_error`` (mean |f - f_prescribed| on the scheduled constrained phases [N],
    ``None`` if there are none), ``force_rel_error``, ``crossings`` (per crossing: wall,
    cycle, contact / hold / detach and their instants), ``cycles_complete`` (list of
    bool), ``complete`` (every cycle), ``hold_missed`` (the samples of the scheduled
    constrained phases with the tip off its wall, summed over the crossings: what the
    env's lift price ``EnvConfig.lift_force`` charges), and ``task_cost``
    (:data:`FAILED_TASK_COST` if the episode failed or left a cycle incomplete).
    """
    tol = tolerances
    t = np.asarray(t, float)
    tip = np.asarray(tip, float).reshape(-1, 2)
    force = np.asarray(force, float).reshape(len(t), -1)
    walls = schedule.walls
    if len(t) == 0:
        raise ValueError("task_metrics needs at least one sample, got none.")
    if not (np.all(np.isfinite(tip)) and np.all(np.isfinite(force))):
        raise ValueError("task_metrics got a non-finite tip position or force: the "
                         "episode's samples must be finite.")
    target = np.array([schedule.target(x) for x in t])
    err = np.linalg.norm(tip - target, axis=1)
    if gaps is None:
        if not schedule.tip_only:
            raise ValueError("task_metrics needs gaps (K, m) when a wall acts on another "
                             "point than the tip: pass TaskSchedule.gaps(theta) of the "
                             "plant's joint angles at each sample.")
        gaps = np.array([[w.gap_of_point(p) for w in walls] for p in tip]).reshape(len(t), -1)
    else:
        gaps = np.asarray(gaps, float).reshape(len(t), len(walls))
    on = gaps <= tol.contact_gap
    period = schedule.period
    n_cycles = max(1, int(math.ceil(t_end / period - 1e-9)))
    cyc = np.minimum((t // period).astype(int), n_cycles - 1)
    max_per_cycle = [float(err[cyc == k].max()) if np.any(cyc == k) else None
                     for k in range(n_cycles)]
    t_last = float(t[-1])
    crossings, f_err, f_ref = [], [], []
    cycles_ok = [True] * n_cycles
    for c in schedule.crossings(t_end):
        horizon = c.t_entry + schedule.epsilon + tol.detach_slack
        if c.t_contact > t_end + 1e-9:
            continue  # its contact deadline is after the episode: not scored
        detach_scored = horizon <= t_end + 1e-9
        i = c.wall
        row = {"wall": walls[i].name or f"wall{i}", "cycle": c.cycle, "tau0": c.tau0,
               "t_exit": c.t_exit, "t_entry": c.t_entry, "t_contact_deadline": c.t_contact}
        ran = t_last >= min(horizon, t_end) - 1e-9
        sel = (t >= c.t_exit - tol.early_contact) & (t <= c.t_contact)
        hit = np.flatnonzero(sel & on[:, i])
        row["contact"] = bool(hit.size)
        row["t_first_contact"] = float(t[hit[0]]) if hit.size else None
        hold = schedule.hold_window(c, t)
        frac = float(np.mean(on[hold, i])) if np.any(hold) else 0.0
        row["hold_fraction"] = frac
        row["held"] = bool(np.any(hold)) and frac >= tol.hold_fraction
        row["hold_missed"] = int(np.sum(hold & ~on[:, i]))
        left = (t >= c.t_entry) & (t <= horizon) & ~on[:, i]
        off = np.flatnonzero(left)
        # None: the detachment's window runs past the episode's end (not scored)
        row["detached"] = bool(off.size) if detach_scored else None
        row["t_detach"] = float(t[off[0]]) if off.size else None
        for k in np.flatnonzero(hold):
            fp = schedule.prescribed_force(float(t[k]))[i]
            f_err.append(abs(force[k, i] - fp))
            f_ref.append(abs(fp))
        row["complete"] = (ran and row["contact"] and row["held"]
                           and row["detached"] is not False)
        if not row["complete"]:
            cycles_ok[min(c.cycle, n_cycles - 1)] = False
        crossings.append(row)
    failed = failure is not None
    complete = all(cycles_ok) and not failed
    rms = float(np.sqrt(np.mean(err ** 2)))
    fe = float(np.mean(f_err)) if f_err else None
    cost = 1e3 * rms + (fe or 0.0)
    return {
        "tracking_rms": rms,
        "tracking_max_per_cycle": max_per_cycle,
        "force_error": fe,
        "force_rel_error": float(np.sum(f_err) / np.sum(f_ref)) if f_ref and np.sum(f_ref) > 0
        else None,
        "crossings": crossings,
        "cycles_complete": cycles_ok,
        "complete": complete,
        "hold_missed": int(sum(r["hold_missed"] for r in crossings)),
        "task_cost_measured": cost,
        "task_cost": cost if complete else FAILED_TASK_COST,
    }


__all__ = ["TaskSchedule", "TaskTolerances", "Crossing", "task_metrics", "task_failure",
           "project",
           "FAILED_TASK_COST"]
