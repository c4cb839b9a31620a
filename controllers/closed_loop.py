"""Plant plus the [MB08] controller in one compiled loop, and its Python front end.

:class:`TrackingController` validates a task (arm, walls, circle, gains) and packs it for
the compiled loop; :func:`run_closed_loop` runs it and returns a :class:`ClosedLoopResult`
with the per-cycle table of Prop. 1 / Theorem 1 quantities and a decimated trace.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from controllers.config import DEPTH_LAWS, T_F_RULES, CircleReference, ControllerConfig
from controllers.coordinates import (PaperCoordinates, check_dimensions, check_walls,
                                     coordinate_frame, split_points)
from controllers.law import CtrlParams
from controllers.entries import (load_closed_loop, prepare_closed_loop, run_loop,
                                 trace_addresses)
from controllers.loop import (
    STATUS_BAD_TORQUE,
    STATUS_TRANSITION_TIMEOUT,
    Trace,
    TorqueMode,
    advance_substep,
    control_substep,
    new_trace,
)
from controllers.baselines import check_expert
from controllers.packing import pack_controller
from controllers.phases import Phase, mask_to_walls, new_state, new_stats
from controllers.reference import make_ref_params
from sim.config import ArmConfig, SimConfig, Wall
from sim.errors import ConfigError, NonFiniteError, SimulationError
from sim.integrator import STEP_OK, STEP_STATUS_TEXT
from sim.lcp import prepare_lcp_entries
from sim.model import make_params
from sim.simulator import Simulator
from sim.jit import compile_in_background, compile_notice


class TransitionTimeoutError(SimulationError):
    """A transition I_k was still open (APPROACH or IMPACTS) at its deadline
    (:func:`controllers.law.transition_deadline`): the failure ``transition_timeout``.

    ``result`` is the :class:`ClosedLoopResult` of the run up to the failure (its trace,
    its transition table, whose last row is the open transition), for inspection."""

    failure = "transition_timeout"

    def __init__(self, message: str, *, result=None, **kwargs):
        super().__init__(message, reason="transition_timeout", **kwargs)
        self.result = result


def _ctrl_params(cfg: ControllerConfig) -> CtrlParams:
    return CtrlParams(
        float(cfg.gamma1), float(cfg.gamma2), float(cfg.k_f), float(cfg.phi), float(cfg.psi),
        float(cfg.delta), float(cfg.descent), float(cfg.depth_min), float(cfg.depth_max),
        int(DEPTH_LAWS.index(cfg.depth_law)), float(cfg.alpha), float(cfg.beta),
        float(cfg.c1), float(cfg.c2), float(cfg.epsilon), float(cfg.takeoff_margin),
        float(cfg.settle_time), float(cfg.blend_time), int(T_F_RULES.index(cfg.t_f_rule)),
        cfg.transition_budget_s, float(cfg.grid_slack),
    )


class TrackingController:
    """The [MB08] switching tracking controller for an arm, walls and a circular target.

    Validates the task: m <= n, independent walls, and a circle (with its projections on
    the walls) that stays inside the arm's regular workspace (no kinematic singularity,
    a feasible posture for the extra coordinates). A circle that never crosses a wall is
    allowed: it is tracked in free motion.
    """

    #: relative margin to the singular radii |l1 - l2| and l1 + l2 [m]
    SINGULAR_MARGIN = 0.02

    def __init__(self, arm: ArmConfig, walls, reference: CircleReference,
                 config: ControllerConfig | None = None):
        if not isinstance(arm, ArmConfig):
            raise ConfigError(f"arm must be an ArmConfig, got {type(arm).__name__}.")
        if not isinstance(reference, CircleReference):
            raise ConfigError(f"reference must be a CircleReference, got "
                              f"{type(reference).__name__}.")
        self.arm = arm
        #: one wall per constraint: a wall on several points is split into one wall per
        #: point (:func:`controllers.coordinates.split_points`), so that wall i is the
        #: plant's constraint row i
        self.walls = split_points(tuple(walls), arm.n)
        self.reference = reference
        self.config = ControllerConfig() if config is None else config
        if not isinstance(self.config, ControllerConfig):
            raise ConfigError(f"config must be a ControllerConfig, got "
                              f"{type(self.config).__name__}.")
        n, m = arm.n, len(self.walls)
        check_dimensions(n, m)
        check_walls(arm, self.walls, self.config)
        self.coords = PaperCoordinates(arm, self.walls)
        #: the end effector's frame ``q_pos = R p - c`` (every wall on the tip), else None
        self.R, self.c = (coordinate_frame(self.walls) if self.coords.tip_only
                          else (None, None))
        self.rp = make_ref_params(reference, self.walls, n, arm=arm)
        self.cp = _ctrl_params(self.config)
        if self.coords.tip_only:
            self._check_workspace()
        else:
            self._check_path()

    @property
    def n(self) -> int:
        return self.arm.n

    @property
    def m(self) -> int:
        return len(self.walls)

    def _check_workspace(self):
        """Every point of the circle, and of its projections on the walls, must have a
        regular posture (raises ConfigError naming the first bad point)."""
        ref = self.reference
        ts = np.linspace(0.0, ref.period, 721)
        pts = [np.array(ref.point(t)) for t in ts]
        for w in self.walls:  # projections of the outer part on each wall
            for p in list(pts):
                g = w.gap_of_point(p)
                if g < 0:
                    pts.append(p - g * np.array(w.normal))
        if len(self.walls) == 2:  # the corner itself
            A = np.array([w.normal for w in self.walls])
            b = np.array([w.offset for w in self.walls])
            pts.append(np.linalg.solve(A, b))
        lengths = self.arm.lengths
        for p in pts:
            if self.n == 2:
                r = float(np.hypot(*p))
                lo = abs(lengths[0] - lengths[1]) + self.SINGULAR_MARGIN
                hi = lengths[0] + lengths[1] - self.SINGULAR_MARGIN
                if not lo <= r <= hi:
                    raise ConfigError(
                        f"the target passes through or near a kinematic singularity: the "
                        f"point {np.round(p, 4).tolist()} is at distance {r:.4f} m from the "
                        f"base, outside the regular annulus [{lo:.3f}, {hi:.3f}] m of this "
                        f"arm. Move or shrink the circle (centre {ref.center}, radius "
                        f"{ref.radius})."
                    )
            else:
                orientation = ref.extra[0]
                head = np.array(ref.extra[1:]) if self.n > 3 else np.zeros(0)
                ox = oy = acc = 0.0
                for k, a in enumerate(head):
                    acc += a
                    ox += lengths[k] * math.cos(acc)
                    oy += lengths[k] * math.sin(acc)
                wx = p[0] - lengths[-1] * math.cos(orientation) - ox
                wy = p[1] - lengths[-1] * math.sin(orientation) - oy
                r = math.hypot(wx, wy)
                lo = abs(lengths[-3] - lengths[-2]) + self.SINGULAR_MARGIN
                hi = lengths[-3] + lengths[-2] - self.SINGULAR_MARGIN
                if not lo <= r <= hi:
                    raise ConfigError(
                        f"the target needs an impossible or singular posture: at the point "
                        f"{np.round(p, 4).tolist()} with orientation {orientation:.3f} rad the "
                        f"wrist is {r:.4f} m from the base of the last links, outside "
                        f"[{lo:.3f}, {hi:.3f}] m. Change the orientation (reference.extra) "
                        f"or the circle."
                    )

    def crossing_times(self) -> dict[str, tuple[float, float]]:
        """Exit/entry instants in [0, period) of the circle for each wall (NaN: none)."""
        return {(w.name or f"wall{i}"): (float(self.rp.t_exit[i]), float(self.rp.t_entry[i]))
                for i, w in enumerate(self.walls)}

    def initial_state_on_reference(self, offset=(0.0, 0.0), t: float = 0.0, elbow: int = -1):
        """A joint configuration whose end effector is at X^nc(t) + offset (at rest); with
        a wall on another point of the last link, its orientation is phi^nc(t)."""
        p = np.array(self.reference.point(t)) + np.asarray(offset, float)
        if not self.coords.tip_only:
            return self.posture(p, self.reference.orientation(t), elbow=elbow)
        q = np.zeros(self.n)
        q[:2] = self.R @ p - self.c
        q[2:] = self.reference.extra
        return self.coords.inverse(q, elbow=elbow)

    def posture(self, p, phi: float, elbow: int = -1) -> np.ndarray:
        """The joint angles (n >= 3) that put the end effector at ``p`` with the last
        link at the orientation ``phi`` and the joint angles of the first n - 3 links at
        ``reference.extra[1:]`` (closed form, the ``elbow`` branch)."""
        q = np.zeros(self.n)
        q[2] = phi
        q[3:] = self.reference.extra[1:]
        return self.coords._initial_guess(np.asarray(p, float), q, elbow)

    def reference_q(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q^nc, dq^nc, ddq^nc)(t)`` in paper coordinates, by the compiled loop's own
        function (:func:`controllers.reference.reference_q`)."""
        from controllers.reference import reference_q

        q, dq, ddq = np.zeros(self.n), np.zeros(self.n), np.zeros(self.n)
        reference_q(self.rp, self.coords.rows, self.coords.offsets, self.n, float(t), q, dq,
                    ddq)
        return q, dq, ddq

    #: |det Jq| / (l_a l_b) below this on the path is refused (:meth:`_check_path`)
    PATH_DET_TOL = 0.02

    def _check_path(self, samples: int = 721):
        """A task with a wall on another point than the tip (issue 32): along a period of
        the reference, projected on the admissible set (each gap row clamped at 0, [MB08,
        §4 (i)-(ii)]), the posture must exist and ``Q`` must be regular there. The posture
        is followed by Newton's method from the closed-form posture of X^nc(0) and
        phi^nc(0); ``|det Jq| / (l_{n-2} l_{n-1})`` must stay above
        :data:`PATH_DET_TOL`. Raises :class:`ConfigError` naming the first bad instant:
        dependent gaps (e.g. two walls on the same point with parallel normals) are
        singular everywhere."""
        ref = self.reference
        lengths = self.arm.lengths
        scale = lengths[-2] * lengths[-1]
        try:
            th = self.posture(ref.point(0.0), ref.orientation(0.0))
        except ConfigError as e:
            raise ConfigError(f"the reference's start needs an impossible posture: {e}") \
                from None
        for t in np.linspace(0.0, ref.period, samples):
            q = self.reference_q(t)[0]
            q[:self.m] = np.maximum(q[:self.m], 0.0)
            try:
                th = self.coords.inverse(q, theta_guess=th)
            except ConfigError:
                raise ConfigError(
                    f"the reference projected on the walls has no posture at t = {t:.4g} s "
                    f"(q = {np.round(q, 4).tolist()}): the target is out of reach or the "
                    f"gaps of the walls' points cannot be met together. Change the circle or "
                    f"the orientation (CircleReference.extra, orientation_amplitude)."
                ) from None
            det = abs(float(np.linalg.det(self.coords.jacobian(th)))) / scale
            if det < self.PATH_DET_TOL:
                raise ConfigError(
                    f"the paper coordinates q = Q(theta) are singular on the path at t = "
                    f"{t:.4g} s: |det Jq| / (l_a l_b) = {det:.3g} < {self.PATH_DET_TOL} "
                    f"(the gaps of the walls' points are dependent there, or the posture is "
                    f"singular) [MB08, §3]. Use walls whose gaps are independent along the "
                    f"task, or another circle or orientation."
                )


@dataclass
class ClosedLoopResult:
    """What a closed-loop run returns.

    ``transitions``: structured array, one row per transition I_k (fields of
    :data:`controllers.phases.STATS_DTYPE`); ``cycles``: the per-cycle table (list of
    dicts, see :meth:`cycle_table`); ``trace``: decimated :data:`Trace`.
    """

    controller: TrackingController
    sim_config: SimConfig
    t_end: float
    steps: int
    wall_time: float
    transitions: np.ndarray
    trace: Trace
    final_state: object
    wall_names: tuple[str, ...] = field(default=())
    packed: object = None

    def task_xy(self, which: str = "q") -> np.ndarray:
        """End-effector path (K, 2) [m] of the trace: ``"q"`` real, ``"qd"`` desired q_d,
        ``"qs"`` the input's q_d*, ``"ref"`` the unconstrained circle X^nc(t)."""
        ctl = self.controller
        if which == "ref":
            return np.array([ctl.reference.point(t) for t in self.trace.t]).reshape(-1, 2)
        try:
            q = {"q": self.trace.q, "qd": self.trace.qd, "qs": self.trace.qs}[which]
        except KeyError:
            raise ValueError(f"which must be 'q', 'qd', 'qs' or 'ref', got {which!r}.") from None
        return np.linalg.solve(ctl.R, (q[:, :2] + ctl.c).T).T

    def cycle_table(self) -> list[dict]:
        """One dict per cycle with the quantities of Prop. 1 / Theorem 1 (first transition of
        the cycle), and the list of all its transitions. Each transition carries
        ``theorem1``, the check of Theorem 1's sufficient conditions
        (:func:`controllers.theorem1.certificate`); ``theorem1_held``: they held on every
        transition of the cycle."""
        from controllers.theorem1 import certificates

        rows = self.transitions
        certs = certificates(self)
        out = []
        for k in sorted(set(int(c) for c in rows["cycle"])):
            idx = np.flatnonzero(rows["cycle"] == k)
            trs = [self._row_dict(rows[i]) for i in idx]
            for tr, i in zip(trs, idx, strict=True):
                tr["theorem1"] = certs[i]
            first = dict(trs[0])
            first["cycle"] = k
            # detachment of the cycle: the last take-off, clean if no impact after any t_d
            tds = [tr["t_d"] for tr in trs if tr["t_d"] is not None]
            first["t_d"] = tds[-1] if tds else None
            detached = any(tr["detached"] for tr in trs)
            first["clean_detachment"] = (all(tr["impacts_after_td"] == 0 for tr in trs)
                                         if detached else None)
            first["max_penetration"] = max(tr["max_penetration"] for tr in trs)
            # Theorem 1's sufficient conditions held on every transition of the cycle
            first["theorem1_held"] = all(tr["theorem1"]["held"] for tr in trs)
            first["transitions"] = trs
            out.append(first)
        return out

    def _row_dict(self, r) -> dict:
        return transition_row(r, self.wall_names)


def transition_row(r, wall_names) -> dict:
    """One transition I_k of the statistics table (a record of
    :data:`controllers.phases.STATS_DTYPE`) as a dict of Python values (``None``: not
    reached or not defined)."""
    def f(x):
        x = float(x)
        return None if not math.isfinite(x) else x
    lam = None
    if math.isfinite(r["t_f"]) and math.isfinite(r["tau0"]):
        lam = float(r["t_f"] - r["tau0"])
    fe = float(r["force_err_sum"] / r["force_ref_sum"]) if r["force_ref_sum"] > 0 else None
    names = [wall_names[i] for i in mask_to_walls(r["walls"], len(wall_names))]
    return {
        "walls": names, "tau0": f(r["tau0"]), "tau1": f(r["tau1"]), "t0": f(r["t0"]),
        "t_f": f(r["t_f"]), "t_d": f(r["t_d"]), "lambda_I": lam,
        "n_impacts": int(r["n_impacts"]), "V_tau0": f(r["V_tau0"]),
        "V_t0_minus": f(r["V_t0_minus"]), "sigma_V_first": f(r["sigma_V_first"]),
        "sigma_V_rest": f(r["sigma_V_rest"]),
        "sigma_V_rest_max": f(r["sigma_V_rest_max"]) if r["n_impacts"] > 1 else None,
        "V_t_f": f(r["V_t_f"]), "H": f(r["H"]), "depth": f(r["depth"]),
        "max_penetration": float(r["max_penetration"]),
        "force_rel_error": fe, "detached": bool(r["detached"]),
        "impacts_after_td": int(r["impacts_after_td"]),
        "t0_by_contact": bool(r["t0_by_contact"]),
        "t_inf": f(r["t_inf"]), "V_t_inf": f(r["V_t_inf"]),
        "accumulation": (float(r["t_f"] - r["t0"]) if math.isfinite(r["t_f"])
                         and math.isfinite(r["t0"]) else None),
        "n_impulse_steps": int(r["n_impulse_steps"]),
        "n_jumps_rest": int(r["n_jumps_rest"]),
        "flow_V_sum": float(r["flow_V_sum"]), "eps_t0": f(r["eps_t0"]),
        "q_nc_tau0": f(r["q_nc_tau0"]),
    }


def check_plant(controller: TrackingController, plant_arm, plant_walls):
    """The true model of a mismatch study: ``(arm, walls)``, defaulting to the controller's.

    The plant may differ from the controller's model in its masses, centres of mass,
    inertias, restitution and friction coefficients, and in where its walls are (their
    offsets and normals: a geometric mismatch, docs/geometry.md), not in its link lengths:
    the controller measures the joint angles with encoders and computes the tip from its
    own kinematics, so a wrong length would be a sensor error, not a plant. Checked, with
    the reason:

    * the same number of walls m as the controller (the controller's q, its phase machine
      and the per-wall force measurement have one entry per wall);
    * every wall a :class:`sim.Wall` with a unit normal and a finite offset (a gap is then
      a distance in metres: the penetration and contact statistics are in metres);
    * a non-empty admissible set within the arm's reach (:func:`sim.config.check_wall_set`:
      otherwise every state penetrates).

    The controller keeps its own walls: nothing of the plant's walls reaches it but the
    contact forces (impact, contact state, impulse) that the step reports."""
    from sim.config import check_wall_set

    ctl = controller
    arm = ctl.arm if plant_arm is None else plant_arm
    walls = ctl.walls if plant_walls is None else split_points(tuple(plant_walls), ctl.n)
    if not isinstance(arm, ArmConfig):
        raise ConfigError(f"plant_arm must be an ArmConfig, got {type(arm).__name__}.")
    if arm.n != ctl.n or not np.allclose(arm.lengths, ctl.arm.lengths, rtol=0, atol=1e-12):
        raise ConfigError(
            f"the plant's link lengths {arm.lengths} differ from the controller's "
            f"{ctl.arm.lengths}: a model mismatch may change masses, centres of mass, "
            f"inertias, restitution, friction and the walls, not the link lengths (the "
            f"encoders and the controller's kinematics give the tip). Give the same lengths.")
    if len(walls) != ctl.m:
        raise ConfigError(
            f"the plant has {len(walls)} wall(s), the controller {ctl.m}: expected one plant "
            f"wall per controller wall (the true position of each wall the controller "
            f"models; a wall on several points counts once per point). Pass {ctl.m} walls, "
            f"e.g. Wall.displaced(...) of the controller's.")
    for i, w in enumerate(walls):
        if not isinstance(w, Wall):
            raise ConfigError(f"plant_walls[{i}] must be a sim.Wall, got {type(w).__name__}.")
        norm = math.hypot(*w.normal)
        if not (math.isfinite(norm) and abs(norm - 1.0) <= 1e-9):
            raise ConfigError(
                f"plant_walls[{i}] has the normal {w.normal} of norm {norm}, expected a unit "
                f"normal (norm 1 within 1e-9). Build it with sim.Wall, which normalises it.")
        if not math.isfinite(w.offset):
            raise ConfigError(f"plant_walls[{i}] has the offset {w.offset}, expected a "
                              f"finite number [m].")
    for i, (w, wc) in enumerate(zip(walls, ctl.walls)):
        a, b = w.points[0], wc.points[0]
        if (a.resolve(arm.n), a.s) != (b.resolve(arm.n), b.s):
            raise ConfigError(
                f"plant_walls' constraint {i} acts on the point {a.name!r}, the "
                f"controller's on {b.name!r}: expected the same point of the arm (a "
                f"mismatch moves a wall, not the point it touches). Give the plant's wall "
                f"the controller's points.")
    if plant_walls is not None:
        check_wall_set(walls, float(arm.reach))
    return arm, walls


#: settle_time must span at least this many time steps (t_f_rule "settle").
MIN_SETTLE_STEPS = 3


def check_settle_time(config: ControllerConfig, h: float) -> None:
    """Refuse a settle_time too short to tell a persistent contact from an impact.

    An ordinary impact is one step with an impulse, and at a coarse h the step after it can
    carry an impulse too while the arm is still pressed on the wall (two consecutive impulse
    steps: the authors' own t_f rule, ``t_f_rule="two_steps"``). A persistent contact must
    therefore last at least :data:`MIN_SETTLE_STEPS` steps."""
    if config.t_f_rule != "settle":
        return
    if config.settle_time < MIN_SETTLE_STEPS * h * (1.0 - 1e-9):
        raise ConfigError(
            f"settle_time = {config.settle_time:g} s is shorter than {MIN_SETTLE_STEPS} time "
            f"steps (h = {h:g} s): t_f would be declared at an ordinary impact. Use "
            f"settle_time >= {MIN_SETTLE_STEPS * h:g} s, or t_f_rule='two_steps' for the "
            f"authors' rule.")


def run_closed_loop(controller: TrackingController, sim_config: SimConfig, theta0,
                    dtheta0=None, *, duration: float, log_every: int | None = None,
                    max_trace: int = 200_000, plant_arm: ArmConfig | None = None,
                    plant_walls=None, expert: str = "mb08",
                    expert_config=None) -> ClosedLoopResult:
    """Simulate ``duration`` seconds of plant + controller in one compiled loop.

    ``plant_arm``, ``plant_walls``: the true model, when it differs from the controller's
    (``controller.arm``, ``controller.walls``); see :func:`check_plant`. ``expert``: the
    law applied (:data:`controllers.baselines.EXPERTS`; the [MB08] controller runs in its
    shadow, so the phases, q_d and V of the result are the [MB08] controller's), with
    ``expert_config`` (``None``: its default). The packed controller is ``result.packed``
    (e.g. ``result.packed.view("pi_hat")``, the adaptive law's final estimate)."""
    if not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"duration must be a finite number > 0 [s], got {duration}.")
    ctl = controller
    arm, walls = check_plant(ctl, plant_arm, plant_walls)
    check_settle_time(ctl.config, sim_config.h)
    expert = check_expert(expert)
    prepare_closed_loop(expert, ctl.n)  # cold cache: half of it in a background process,
    prepare_lcp_entries()        # then the LCP fallbacks, beside the closed loop
    sim = Simulator(arm, walls, sim_config)
    sim.reset(theta0, dtheta0)
    n, m = ctl.n, ctl.m
    h = sim_config.h
    n_steps = int(round(duration / h))
    if log_every is None:
        log_every = max(1, int(round(1e-3 / h)))  # one sample per millisecond
    K = min(n_steps // log_every + 1, max_trace) if log_every > 0 else 1
    tr = new_trace(K, n, m)
    n_periods = duration / ctl.reference.period
    stats = new_stats(int(n_periods * (m + 1)) + 8)
    st = new_state()
    pc = pack_controller(ctl, make_params(ctl.arm), expert=expert,
                         expert_config=expert_config)
    if walls != ctl.walls:
        # the result's int_V_task judges the task on the TRUE walls (issue 31)
        from controllers.packing import set_task_frame

        set_task_frame(pc, ctl, TrackingController(ctl.arm, walls, ctl.reference,
                                                   ctl.config))
    t0 = time.perf_counter()
    out = np.zeros(2, np.int64)
    args = (sim._fb, sim._ib, pc.cf, pc.ci, st, stats, int(TorqueMode.EXPERT), n_steps,
            int(log_every), int(K), trace_addresses(tr), out)
    # on a cold cache the driver compiles in a child process while this one compiles the
    # closed loop (docs/compile.md)
    job = compile_in_background([(run_loop, args)])
    load_closed_loop(expert, ctl.n)
    if job is not None:
        job.wait("the closed loop's driver")
    with compile_notice(run_loop, "the closed loop's driver"):
        status = run_loop(*args)
    done = int(out[0])
    wall = time.perf_counter() - t0
    if status != STEP_OK and status != STATUS_TRANSITION_TIMEOUT:
        t_fail = sim.t
        if status == STATUS_BAD_TORQUE:
            raise NonFiniteError(
                f"the controller produced a non-finite torque at t = {t_fail:.6g} s (phase "
                f"{Phase(int(st['phase'][0])).name}); check the gains and the reference.")
        raise SimulationError(
            f"closed loop failed at t = {t_fail:.6g} s (step {done}): "
            f"{STEP_STATUS_TEXT.get(int(status), status)}.", t=t_fail, step=int(done))
    n_rows = int(st["n_rows"][0])
    rows = min(n_rows, stats.shape[0])
    if n_rows > stats.shape[0]:
        warnings.warn(f"{n_rows} transitions exceeded the statistics table ({stats.shape[0]} "
                      f"rows): the last row holds the latest transition only.", stacklevel=2)
    if log_every > 0 and n_steps // log_every + 1 > max_trace:
        warnings.warn(f"the trace keeps the first {max_trace} samples only (one every "
                      f"{log_every} steps over {n_steps} steps); raise log_every or "
                      f"max_trace to record the whole run.", stacklevel=2)
    # samples are taken at the steps k = 0, every, 2 every, ... < done
    n_tr = min((int(done) + log_every - 1) // log_every, K) if log_every > 0 else 0
    trace = Trace(*(a[:n_tr] for a in tr))
    names = tuple(w.name or f"wall{i}" for i, w in enumerate(ctl.walls))
    result = ClosedLoopResult(ctl, sim_config, sim.t, int(done), wall, stats[:rows].copy(),
                              trace, st.copy(), names, pc)
    if status == STATUS_TRANSITION_TIMEOUT:
        raise TransitionTimeoutError(timeout_message(st, names, sim.t), result=result,
                                     t=sim.t, step=int(done),
                                     walls=tuple(names[i] for i in mask_to_walls(
                                         int(st["target"][0]), len(names))))
    return result


def timeout_message(st, wall_names, t: float) -> str:
    """The sentence of a ``transition_timeout`` (``st``: the switching state record)."""
    r = st[0]
    walls = [wall_names[i] for i in mask_to_walls(int(r["target"]), len(wall_names))]
    return (f"transition_timeout at t = {t:.6g} s: the transition onto "
            f"{' and '.join(walls) or 'the walls'} that began at tau0 = {float(r['tau0']):.6g} s "
            f"was still in phase {Phase(int(r['phase'])).name} at its deadline "
            f"{float(r['t_deadline']):.6g} s (min(tau0 + transition_budget, planned "
            f"detachment - epsilon)): the arm did not settle on the wall in time for the "
            f"scheduled constrained phase. Check the torque applied during the transition, "
            f"or raise ControllerConfig.transition_budget.")


__all__ = ["TrackingController", "ClosedLoopResult", "run_closed_loop", "check_plant",
           "TransitionTimeoutError", "timeout_message",
           "check_settle_time", "MIN_SETTLE_STEPS",
           "transition_row", "Trace", "Wall", "control_substep", "advance_substep"]
