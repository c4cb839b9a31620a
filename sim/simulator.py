"""The simulator: a model, its walls and the Moreau–Jean scheme, behind one narrow call.

* :class:`Simulator` — one system: ``reset(theta, dtheta)``, ``step(u)`` (Python level,
  ~1 µs), ``run(law, n_steps)`` (whole loop compiled).
* :class:`BatchSimulator` — ``B`` independent copies stepped in one call, on several
  threads (numba ``prange``), for vectorised environments and sweeps.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import dataclass

import numba
import numpy as np
from numba import njit, prange, types

from sim.entries import PointerEntry, flat_signature, pointer_view
from sim.config import (
    ArmConfig,
    Constraint,
    PointMassConfig,
    SimConfig,
    check_wall_set,
    constraints_of,
    wall_label,
    walls_to_arrays,
)
from sim.errors import (
    ConfigError,
    ImpactLCPError,
    NonFiniteError,
    NonFiniteStepError,
    PenetrationError,
    ShapeError,
    SimulationError,
    as_finite_vector,
)
from sim.integrator import (
    SCHEME_CONTACT_GAP_RATE,
    SCHEME_CONTACT_HOLD_ACC,
    SCHEME_PERSISTENT_PLASTIC,
    SCHEME_RESTITUTION_THRESHOLD,
    SCHEME_SMOOTH,
    SMOOTH_EXPLICIT,
    SMOOTH_THETA,
    STEP_BAD_TORQUE,
    STEP_ENTRY_UNAVAILABLE,
    STEP_LCP_FAILED,
    STEP_LCP_NONFINITE,
    STEP_NONFINITE,
    STEP_OK,
    STEP_STATUS_TEXT,
    STEP_W_SINGULAR,
    StepReport,
    load_theta_method,
    mj_step,
    report_backup_size,
    restore_report,
    save_report,
    theta_free_velocity,
)
from sim.friction import (
    FRICTIONAL_LAW_DISSIPATIVE,
    FRICTIONAL_LAW_NEWTON,
    SCHEME_FRICTIONAL_LAW,
    friction_lcp_size,
    friction_offsets,
    load_friction_kernels,
)
from sim.lcp import (CERT_TOL, certificate_violation, lcp_growth, lcp_residual,
                     load_lcp_entries, max_growth, prepare_lcp_entries)
from sim.layout import (SCALAR_G, SCALAR_H, SCALAR_T, SCALAR_THETA, buf_view, build_layout,
                        unpack, view)
from sim.model import Model, gravity_vector, kinematics
from sim.jit import compile_notice, expanded, inlined, kernel

#: Tolerance on the initial gaps accepted by ``reset`` [m].
PENETRATION_TOL = 1e-12


@dataclass(frozen=True)
class PDLaw:
    """Joint PD law ``u = Kp (theta_ref - theta) - Kd dtheta [+ G(theta)]``, compiled in the loop.

    ``kp``, ``kd`` are scalars or (n,) gains [N m/rad], [N m s/rad]; ``theta_ref`` (n,) [rad].
    With ``gravity_compensation`` the gravity torque of the current configuration is added.
    """

    kp: float | tuple = 50.0
    kd: float | tuple = 10.0
    theta_ref: tuple = ()
    gravity_compensation: bool = True

    def arrays(self, n: int):
        kp = np.broadcast_to(np.asarray(self.kp, float), (n,)).copy()
        kd = np.broadcast_to(np.asarray(self.kd, float), (n,)).copy()
        ref = as_finite_vector(self.theta_ref, n, "PDLaw.theta_ref",
                               hint="Give one reference angle per joint.")
        for name, g in (("kp", kp), ("kd", kd)):
            if not np.all(np.isfinite(g)) or np.any(g < 0):
                raise ConfigError(f"PDLaw.{name} must be finite and >= 0, got {g.tolist()}.")
        return kp, kd, ref, bool(self.gravity_compensation)


@dataclass(frozen=True)
class Trajectory:
    """Recorded samples of a run: every ``every``-th step (plus the initial state).

    Arrays: ``t`` (K,), ``theta``/``dtheta`` (K, n), ``P`` (K, m) impulse of the step that
    ended at ``t`` [N s], ``gap`` (K, m) gap at the start of that step [m], ``impact`` (K, m).
    """

    t: np.ndarray
    theta: np.ndarray
    dtheta: np.ndarray
    P: np.ndarray
    gap: np.ndarray
    impact: np.ndarray


# ----------------------------------------------------------------------------------------
# compiled entry points (packed buffers; see sim.layout)
# ----------------------------------------------------------------------------------------
@inlined
def _pd_torque(params, ws, theta, dtheta, kp, kd, ref, gc, u):
    n = params.n
    if gc:
        kinematics(params, theta, ws.mw)
        gravity_vector(params, ws.mw, ws.G)
    for k in range(n):
        u[k] = kp[k] * (ref[k] - theta[k]) - kd[k] * dtheta[k]
        if gc:
            u[k] += ws.G[k]


#: ``law`` of :data:`PLANT_STEPS`: hold the torque ``u``, or the PD law (``kp, kd, ref``)
#: without or with gravity compensation
LAW_HOLD, LAW_PD, LAW_PD_GRAVITY = 0, 1, 2


@expanded
def _run_steps(params, walls, theta, dtheta, scal, ws, rep, law, kp, kd, ref, u, n_steps,
               backup, every, rec_t, rec_th, rec_dth, rec_P, rec_gap, rec_imp):
    """``n_steps`` Moreau–Jean steps under the torque ``u`` (``law = LAW_HOLD``) or the PD
    law (the torque written into ``u`` at each step). Returns (status, steps done).

    ``backup`` receives the report before every step (:func:`save_report`), so that the
    caller can restore it after a failed step. ``every > 0`` records the initial state and
    every ``every``-th step into the ``rec_*`` arrays. Like every hot loop it is compiled
    with ``_nrt=False`` (see :mod:`sim.jit`): it cannot allocate and carries no reference
    counting, which otherwise costs more than the physics of a step.
    """
    h = scal[1]
    mt = scal[2]
    m = walls.offset.shape[0]
    gc = law == LAW_PD_GRAVITY
    r = 0
    if every > 0:
        rec_t[0] = scal[3]
        for i in range(theta.shape[0]):
            rec_th[0, i] = theta[i]
            rec_dth[0, i] = dtheta[i]
        r = 1
    for k in range(n_steps):
        if law != LAW_HOLD:
            _pd_torque(params, ws, theta, dtheta, kp, kd, ref, gc, u)
        save_report(rep, backup)
        status = mj_step(params, walls, h, mt, theta, dtheta, u, ws, rep, np.bool_(False))
        if status != STEP_OK:
            return status, k
        scal[3] += h
        if every > 0 and (k + 1) % every == 0:
            rec_t[r] = scal[3]
            for i in range(theta.shape[0]):
                rec_th[r, i] = theta[i]
                rec_dth[r, i] = dtheta[i]
            for i in range(m):
                rec_P[r, i] = rep.P[i]
                rec_gap[r, i] = rep.gap[i]
                rec_imp[r, i] = rep.impact[i]
            r += 1
    return STEP_OK, n_steps


def _plant_steps_entry(fb_ptr, n_fb, ib_ptr, n_ib, law, kp_ptr, n_kp, kd_ptr, n_kd, ref_ptr,
                       n_ref, u_ptr, n_u, n_steps, backup_ptr, n_backup, done_ptr, n_done,
                       every, t_ptr, n_t, th_ptr, th_r, th_c, dth_ptr, dth_r, dth_c, P_ptr,
                       P_r, P_c, gap_ptr, gap_r, gap_c, imp_ptr, imp_r, imp_c):
    """The C function of :data:`PLANT_STEPS`: :func:`_run_steps` on a packed system."""
    fb = pointer_view(fb_ptr, (n_fb,))
    ib = pointer_view(ib_ptr, (n_ib,))
    done = pointer_view(done_ptr, (n_done,))
    params, walls, theta, dtheta, scal, ws, rep = unpack(fb, ib)
    status, k = _run_steps(params, walls, theta, dtheta, scal, ws, rep, law,
                           pointer_view(kp_ptr, (n_kp,)), pointer_view(kd_ptr, (n_kd,)),
                           pointer_view(ref_ptr, (n_ref,)), pointer_view(u_ptr, (n_u,)),
                           n_steps, pointer_view(backup_ptr, (n_backup,)), every,
                           pointer_view(t_ptr, (n_t,)), pointer_view(th_ptr, (th_r, th_c)),
                           pointer_view(dth_ptr, (dth_r, dth_c)),
                           pointer_view(P_ptr, (P_r, P_c)),
                           pointer_view(gap_ptr, (gap_r, gap_c)),
                           pointer_view(imp_ptr, (imp_r, imp_c)))
    done[0] = k
    return status


def _theta_method_entry(fb_ptr, n_fb, ib_ptr, n_ib, h, moreau_theta):
    """The C function of :data:`sim.integrator.THETA_ENTRY`: the θ-method's free velocity
    (:func:`sim.integrator.theta_free_velocity`) of the packed system."""
    fb = pointer_view(fb_ptr, (n_fb,))
    ib = pointer_view(ib_ptr, (n_ib,))
    params, walls, theta, dtheta, scal, ws, rep = unpack(fb, ib)
    if theta_free_velocity(params, h, moreau_theta, dtheta, ws, ws.piv, rep.v_free):
        return STEP_OK
    return STEP_W_SINGULAR


_F1, _F2, _I1, _I2 = (types.float64, 1), (types.float64, 2), (types.int64, 1), (types.int64, 2)
#: ``status = plant_steps_call(fb, ib, law, kp, kd, ref, u, n_steps, backup, done, every,
#: rec_t, rec_th, rec_dth, rec_P, rec_gap, rec_imp)``: :func:`_run_steps` on a packed
#: system, the steps done in ``done[0]``. The simulator's kernels (:class:`Simulator`
#: ``.step`` and ``.run``, :class:`BatchSimulator` ``.step`` and ``.run``) call this one
#: compiled loop by address, once per call, instead of linking (and compiling) a copy of
#: the step each (docs/compile.md). The closed loop of :mod:`controllers` keeps its own,
#: inlined, copy of the step.
PLANT_STEPS = PointerEntry(
    "complementarity_gym_plant_steps_v1",
    flat_signature(_F1, _I1, "i8", _F1, _F1, _F1, _F1, "i8", _F1, _I1, "i8", _F1, _F2, _F2,
                   _F2, _F2, _I2), _plant_steps_entry,
    STEP_ENTRY_UNAVAILABLE, options={"_nrt": False})
plant_steps_call = PLANT_STEPS.caller


def load_plant_steps() -> None:
    """Compile (or load from numba's cache) the simulator's step (:data:`PLANT_STEPS`) and
    the LCP fallbacks it calls; a cold compile says so on stderr."""
    if not PLANT_STEPS.loaded:
        with compile_notice(PLANT_STEPS, "the Moreau-Jean step"):
            PLANT_STEPS.load()
    load_lcp_entries()


@kernel
def _step_packed(fb, ib, u, n_sub, backup, done):
    """``n_sub`` steps under the constant torque ``u`` (no recording)."""
    none_f1 = fb[:0]
    none_f2 = buf_view(fb, 0, (0, 0))
    return plant_steps_call(fb, ib, LAW_HOLD, none_f1, none_f1, none_f1, u, n_sub, backup,
                            done, 0, none_f1, none_f2, none_f2, none_f2, none_f2,
                            buf_view(ib, 0, (0, 0)))


@kernel
def _run_pd_packed(fb, ib, kp, kd, ref, gc, n_steps, every, rec_t, rec_th, rec_dth, rec_P,
                   rec_gap, rec_imp, u, backup, done):
    """PD law + Moreau–Jean, ``n_steps`` steps in one compiled call. Returns (status, steps
    done)."""
    status = plant_steps_call(fb, ib, LAW_PD_GRAVITY if gc else LAW_PD, kp, kd, ref, u,
                              n_steps, backup, done, every, rec_t, rec_th, rec_dth, rec_P,
                              rec_gap, rec_imp)
    return status, done[0]


# The thread-pool kernels call one compiled function per row: numba's parallel array
# analysis must not see the unpacking of the buffers into views.
@njit(cache=True, parallel=True)
def _run_pd_batch(FB, IB, kp, kd, REF, gc, n_steps, status, done, U, BACKUP):
    rec_1 = np.zeros(1)
    rec_2 = np.zeros((1, 1))
    rec_i = np.zeros((1, 1), np.int64)
    no_record = np.int64(0)      # an int64, not the literal 0: Simulator.run's signature
    for b in prange(FB.shape[0]):
        st, k = _run_pd_packed(FB[b], IB[b], kp, kd, REF[b], gc, n_steps, no_record, rec_1,
                               rec_2, rec_2, rec_2, rec_2, rec_i, U[b], BACKUP[b],
                               done[b:b + 1])
        status[b] = st


@njit(cache=True, parallel=True)
def _step_batch(FB, IB, U, n_sub, status, done, BACKUP):
    for b in prange(FB.shape[0]):
        status[b] = _step_packed(FB[b], IB[b], U[b], n_sub, BACKUP[b], done[b:b + 1])


# ----------------------------------------------------------------------------------------
# Python API
# ----------------------------------------------------------------------------------------
def _as_model(model) -> Model:
    if isinstance(model, Model):
        return model
    if isinstance(model, (ArmConfig, PointMassConfig)):
        return Model(model)
    raise ConfigError(
        f"model must be a sim.Model, an ArmConfig or a PointMassConfig, got "
        f"{type(model).__name__}. Example: Simulator(ArmConfig.two_link(), [Wall.floor()])."
    )


def _fill(fb, ib, shapes, model: Model, walls, config: SimConfig,
          constraints: tuple[Constraint, ...]):
    p = model.params
    view(fb, ib, shapes, "l")[:] = p.l
    view(fb, ib, shapes, "mass")[:] = p.m
    view(fb, ib, shapes, "com")[:] = p.com
    view(fb, ib, shapes, "inertia")[:] = p.I
    sc = view(fb, ib, shapes, "scalars")
    sc[SCALAR_G] = p.g
    sc[SCALAR_H] = config.h
    sc[SCALAR_THETA] = config.moreau_theta
    sc[SCALAR_T] = 0.0
    fill_scheme(view(fb, ib, shapes, "scheme"), config)
    # one entry per constraint (wall, point): the wall's data, repeated for each of its
    # points (the default, every wall on the tip: one entry per wall, as before issue 32)
    normals, offsets, e = walls_to_arrays(walls)
    rows = [c.wall for c in constraints]
    view(fb, ib, shapes, "normal")[:] = normals[rows]
    view(fb, ib, shapes, "offset")[:] = offsets[rows]
    view(fb, ib, shapes, "e")[:] = e[rows]
    view(fb, ib, shapes, "point_link")[:] = [c.link for c in constraints]
    view(fb, ib, shapes, "point_s")[:] = [c.s for c in constraints]
    # the step's LCP fallbacks (sim.entries): loaded now if numba's cache has them, else
    # compiled by a background process and loaded before the first step
    # (load_plant_steps), while this process compiles the step
    prepare_lcp_entries()
    view(fb, ib, shapes, "mu")[:] = [walls[c.wall].mu for c in constraints]
    if any(w.mu > 0.0 for w in walls):
        load_friction_kernels()              # compiled (or loaded) at the first such system
    if config.smooth_scheme == "theta":
        load_theta_method()                  # likewise
    view(fb, ib, shapes, "fr_offsets")[:] = friction_offsets(shapes)


def fill_scheme(scheme: np.ndarray, config: SimConfig) -> None:
    """Write the runtime options of ``config`` (impact law, smooth scheme) into a packed
    system's ``scheme`` field (indices ``SCHEME_*`` of :mod:`sim.integrator`)."""
    scheme[SCHEME_RESTITUTION_THRESHOLD] = config.restitution_threshold
    scheme[SCHEME_PERSISTENT_PLASTIC] = 1.0 if config.persistent_plastic else 0.0
    scheme[SCHEME_CONTACT_HOLD_ACC] = config.contact_hold_acc
    scheme[SCHEME_CONTACT_GAP_RATE] = config.contact_gap_rate
    scheme[SCHEME_SMOOTH] = SMOOTH_THETA if config.smooth_scheme == "theta" else SMOOTH_EXPLICIT
    scheme[SCHEME_FRICTIONAL_LAW] = (FRICTIONAL_LAW_DISSIPATIVE if config.frictional_impact_law
                                     == "dissipative" else FRICTIONAL_LAW_NEWTON)


def constraint_names(walls, constraints, n: int) -> tuple[str, ...]:
    """The name of each constraint (of a model with ``n`` degrees of freedom) in messages
    and :attr:`SimulationError.walls`: its wall's name (:func:`sim.config.wall_label`) if
    that wall constrains the tip only (so that the default, every wall on the tip, names
    the walls as before issue 32), else the constraint's label (``"floor@elbow"``)."""
    out = []
    for c in constraints:
        tip_only = len(walls[c.wall].points) == 1 and c.s == 1.0 and c.link == n - 1
        out.append(wall_label(walls, c.wall) if tip_only else c.label)
    return tuple(out)


def _step_failure(status: int, t: float, step: int, walls, get, *, system: int | None = None,
                  n_systems: int | None = None) -> Exception:
    """The exception for a failed step, diagnosed from the failed step's buffers.

    ``get(name)`` returns the named view of the failed system (its report and workspace
    still hold the failed step's data: call this before restoring the report). ``walls``:
    the name of each constraint (:func:`constraint_names`), indexed as the report's rows.
    """
    status = int(status)
    text = STEP_STATUS_TEXT.get(status, f"unknown status {status}")
    where = f"t = {t:.6g} s (step {step}"
    where += f", system {system} of {n_systems})" if system is not None else ")"
    if status == STEP_BAD_TORQUE:
        return NonFiniteError(f"torque u is not finite at {where}: {text}. Check the "
                              f"controller or policy that produced it.")
    residual = float("nan")
    names: tuple[str, ...] = ()
    cls = SimulationError
    detail = text
    fix = "Check the configuration (masses, inertias) and the torques."
    if status in (STEP_LCP_FAILED, STEP_LCP_NONFINITE, STEP_NONFINITE):
        p = int(np.count_nonzero(get("active")))
        idx = [int(i) for i in get("idx")[:p]]
        names = tuple(walls[i] for i in idx)
        A = np.ascontiguousarray(get("A")[:p, :p])
        b = np.ascontiguousarray(get("b")[:p])
        n_fric = int(np.count_nonzero(get("mu")[idx] > 0.0))
        z_name = "z"
        if status == STEP_LCP_FAILED and n_fric:
            # the frictional LCP of sim.friction (size p + 3 p_f) failed
            p = friction_lcp_size(p, n_fric)
            A = np.ascontiguousarray(get("fr_A")[:p, :p])
            b = np.ascontiguousarray(get("fr_b")[:p])
            z_name = "fr_z"
        if status == STEP_LCP_FAILED:
            cls = ImpactLCPError
            z = np.ascontiguousarray(np.maximum(get(z_name)[:p], 0.0))
            residual = float(lcp_residual(A, b, p, z)) if p else float("nan")
            growth = float(lcp_growth(A, b, p, z)) if p else float("nan")
            detail = (f"{text}: relative complementarity residual of the last iterate "
                      f"{residual:.3g} (accepted: <= {CERT_TOL:g}), growth ||A|| ||z|| / "
                      f"||b|| = {growth:.3g} (certified: <= {max_growth(max(p, 1)):.3g})")
            if z_name == "fr_z":
                # the frictional step certifies row by row: say which row failed and why
                why = certificate_violation(A, b, get(z_name)[:p],
                                            p - n_fric) if p else ""
                detail = (f"{text}: no candidate (the contact-mode guesses, Lemke's last "
                          f"point, then the same for the plastic law) passes the "
                          f"certificate; the last one (Lemke's, of the plastic law if the "
                          f"step fell back to it) fails it: {why or 'no row (?)'}, in the "
                          f"frictional LCP of size {p} ({n_fric} wall(s) with mu > 0; "
                          f"sim.friction; its global residual {residual:.3g})")
            fix = ("The walls active together may admit no admissible velocity (a "
                   "singular Delassus matrix: walls that enclose the end effector, nearly "
                   "parallel or redundant walls, a singular posture of the arm); check the "
                   "wall set, or try a smaller time step h.")
        elif status == STEP_LCP_NONFINITE:
            cls = NonFiniteStepError
            bad = [a for a in range(p)
                   if not (np.isfinite(b[a]) and np.all(np.isfinite(A[a])))]
            names = tuple(names[a] for a in bad) or names
            fix = ("The velocities overflow: reduce the initial velocity or the torques, "
                   "or the time step h.")
        else:
            cls = NonFiniteStepError
            detail += (f" after the impulses on {', '.join(repr(x) for x in names)}"
                       if names else " in free motion (no wall active)")
            fix = "Try a smaller time step h, or check the torques for blow-up."
    involved = (f"walls involved: {', '.join(repr(x) for x in names)}" if names
                else "no wall involved")
    return cls(
        f"simulation failed at {where}: {detail} ({involved}). The state and the step "
        f"report were left at the last successful step. {fix}",
        t=t, step=step, residual=residual, walls=names, system=system, reason=text,
    )


def _raise_status(status: int, t: float, step: int, residual: float = float("nan")):
    """Raise the error of a failed step from its status alone (no buffers to diagnose)."""
    text = STEP_STATUS_TEXT.get(int(status), f"unknown status {status}")
    if status == STEP_LCP_FAILED:
        text += f" (relative complementarity residual of the last iterate: {residual:.3g})"
    if status == STEP_BAD_TORQUE:
        raise NonFiniteError(
            f"torque u is not finite at t = {t:.6g} s (step {step}): {text}. "
            f"Check the controller or policy that produced it."
        )
    cls = ImpactLCPError if status == STEP_LCP_FAILED else (
        NonFiniteStepError if status in (STEP_NONFINITE, STEP_LCP_NONFINITE)
        else SimulationError)
    raise cls(
        f"simulation failed at t = {t:.6g} s (step {step}): {text}. The state was left at the "
        f"last finite value. Try a smaller time step h, or check the torques for blow-up.",
        t=t, step=step, residual=residual, reason=text,
    )


def _check_count(name: str, value, *, minimum: int = 0) -> int:
    """An integer ``>= minimum`` (bools and non-integral values refused)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{name} must be an integer >= {minimum}, got "
                          f"{type(value).__name__} {value!r}. Pass a whole number, e.g. "
                          f"{name}={max(minimum, 1)}.")
    if value < minimum:
        raise ConfigError(f"{name} must be >= {minimum}, got {value}.")
    return int(value)


def _as_torque(u, n: int, name: str = "torque u") -> np.ndarray:
    """``u`` as a C-contiguous, writable float64 (n,) array: the compiled signature (any
    other layout, read-only flag or dtype would make numba compile a new specialisation,
    seconds long, at the first call)."""
    arr = np.asarray(u, dtype=np.float64)
    if arr.shape != (n,):
        raise ShapeError(f"{name} must have shape ({n},), got shape {arr.shape}. "
                         f"Give one torque per joint [N m].")
    if not (arr.flags.c_contiguous and arr.flags.writeable):
        arr = np.array(arr, dtype=np.float64, order="C", copy=True)
    return arr


def _as_compiled(arr, shape, name: str) -> np.ndarray:
    """A C-contiguous writable float64 array of ``shape`` (a copy unless it is already)."""
    out = np.asarray(arr, dtype=np.float64)
    if out.shape != tuple(shape):
        raise ShapeError(f"{name} must have shape {tuple(shape)}, got {out.shape}.")
    if not (out.flags.c_contiguous and out.flags.writeable):
        out = np.array(out, dtype=np.float64, order="C", copy=True)
    return out


def _reach(model: Model) -> float:
    cfg = model.config
    return float(cfg.reach) if isinstance(cfg, ArmConfig) else math.inf


class Simulator:
    """One complementarity Lagrangian system under Moreau–Jean time-stepping.

    Parameters
    ----------
    model: a :class:`sim.Model`, an :class:`ArmConfig` or a :class:`PointMassConfig`.
    walls: sequence of :class:`Wall` (any number, including two meeting at a corner).
    config: :class:`SimConfig` (time step ``h``, ``moreau_theta``, impact law, smooth scheme).

    The constraints. Each wall constrains the points of the arm that it lists
    (``Wall.points``, the tip by default); each (wall, point) pair is one unilateral
    constraint ``F_i(theta) = n·p(theta) - offset >= 0`` ([MB08, §2, eq. (1)]), listed in
    :attr:`constraints` (:class:`sim.config.Constraint`, with a label such as
    ``"floor@elbow"``) wall by wall, then in the order of the wall's points. Row ``i`` of
    every per-constraint array of the report (``P``, ``active``, ``impact``, ``gap``,
    ``gap_dot``, ``contact``, ``ydot_pre``, ``P_t``, ``slip``, ``work``; see
    :data:`sim.integrator.StepReport`) and of :meth:`gaps` is ``constraints[i]``; ``m`` is
    their number. With every wall on the tip (the default) there is one constraint per
    wall, in the walls' order, and the simulator is the one before issue 32, bitwise.

    Example
    -------
    >>> from sim import ArmConfig, Simulator, SimConfig, Wall
    >>> sim = Simulator(ArmConfig.two_link(), [Wall.floor(e=0.7)], SimConfig(h=1e-4))
    >>> sim.reset([0.9, -1.6])
    >>> rep = sim.step([0.0, 0.0])      # torques [N m]; rep.P: impulses [N s]
    >>> arm3 = Simulator(ArmConfig.three_link(), [Wall.floor(-0.5, points=("elbow", "tip"))])
    >>> [c.label for c in arm3.constraints]
    ['floor@elbow', 'floor@tip']
    """

    def __init__(self, model, walls=(), config: SimConfig | None = None):
        self.model = _as_model(model)
        self.walls = tuple(walls)
        self.config = SimConfig() if config is None else config
        if not isinstance(self.config, SimConfig):
            raise ConfigError(f"config must be a SimConfig, got {type(self.config).__name__}.")
        self.n = self.model.n
        walls_to_arrays(self.walls)          # each must be a Wall
        #: The constraints, one per (wall, point) pair, in the order of the report's rows
        #: (:func:`sim.config.constraints_of`).
        self.constraints: tuple[Constraint, ...] = constraints_of(self.walls,
                                                                   self.model.config)
        #: The number of constraints (the report's rows): ``len(walls)`` by default.
        self.m = len(self.constraints)
        self._names = constraint_names(self.walls, self.constraints, self.n)
        check_wall_set(self.walls, _reach(self.model))
        header, nf, ni, self._shapes = build_layout(self.n, self.m, int(self.model.params.kind))
        self._fb = np.zeros(nf)
        self._ib = np.zeros(ni, dtype=np.int64)
        self._ib[: header.size] = header
        _fill(self._fb, self._ib, self._shapes, self.model, self.walls, self.config,
              self.constraints)
        v = self._view
        self.theta = v("theta")
        self.dtheta = v("dtheta")
        self._scal = v("scalars")
        #: The last step's report (views, overwritten at every step); see StepReport.
        self.report = StepReport(v("P"), v("active"), v("impact"), v("gap"), v("gap_dot"),
                                 v("v_free"), v("contact"), v("ydot_pre"), v("P_t"),
                                 v("slip"), v("work"))
        self._u = np.zeros(self.n)
        #: the report before the current step (restored after a failed step)
        self._backup = np.zeros(report_backup_size(self.n, self.m))
        self._done = np.zeros(1, np.int64)      # steps done by the last step call
        self._steps = 0
        self._is_reset = False

    def _view(self, name):
        return view(self._fb, self._ib, self._shapes, name)

    def _fail(self, status):
        """Raise the failed step's error; restore the report first (the state and the
        contact flags were never written)."""
        exc = _step_failure(status, self.t, self._steps, self._names, self._view)
        restore_report(self.report, self._backup)
        raise exc

    # -- state ---------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Current time [s]."""
        return float(self._scal[SCALAR_T])

    @property
    def h(self) -> float:
        return self.config.h

    @property
    def labels(self) -> tuple[str, ...]:
        """The label of each constraint (``"floor@tip"``, ...), in the report's order."""
        return tuple(c.label for c in self.constraints)

    def gaps(self, theta=None) -> np.ndarray:
        """The gaps ``gap_i(theta)`` [m] of the :attr:`constraints` at ``theta`` (default:
        the current state), in the report's order: one per wall by default."""
        th = self.theta if theta is None else theta
        return np.array([self.walls[c.wall].gap_of_point(self.model.point(th, c.link, c.s))
                         for c in self.constraints])

    def points(self, theta=None) -> np.ndarray:
        """The position (m, 2) [m] of each constraint's point at ``theta`` (default: the
        current state), in the report's order."""
        th = self.theta if theta is None else theta
        return np.array([self.model.point(th, c.link, c.s)
                         for c in self.constraints]).reshape(self.m, 2)

    def end_effector(self) -> np.ndarray:
        """End-effector position p(theta) [m] of the current state."""
        return self.model.fk(self.theta)

    def reset(self, theta, dtheta=None, t: float = 0.0) -> None:
        """Set the state to ``(theta, dtheta)`` at time ``t``; refuse a penetrating state."""
        th = as_finite_vector(theta, self.n, "theta", hint="Give one angle per joint [rad].")
        dth = np.zeros(self.n) if dtheta is None else as_finite_vector(
            dtheta, self.n, "dtheta", hint="Give one joint velocity per joint [rad/s].")
        if not math.isfinite(t):
            raise NonFiniteError(f"t must be finite, got {t}.")
        g = self.gaps(th)
        bad = np.flatnonzero(g < -PENETRATION_TOL)
        if bad.size:
            i = int(bad[0])
            c = self.constraints[i]
            name = self._names[i]
            where = ("end-effector position" if c.link == self.n - 1 and c.s == 1.0
                     else f"the position of its point {c.point.name!r}")
            raise PenetrationError(
                f"the initial state penetrates {name}: gap = {g[i]:.6g} m, expected >= 0, at "
                f"{where} {self.model.point(th, c.link, c.s).tolist()}. Choose an "
                f"admissible initial configuration (all gaps >= 0)."
            )
        self.theta[:] = th
        self.dtheta[:] = dth
        self._scal[SCALAR_T] = t
        for f in self.report:
            f[:] = 0
        self._steps = 0
        self._is_reset = True

    def _check_reset(self):
        if not self._is_reset:
            raise RuntimeError("call reset(theta, dtheta) before stepping the simulator.")

    # -- stepping ------------------------------------------------------------------------
    def step(self, u) -> StepReport:
        """One Moreau–Jean step of length ``h`` under joint torques ``u`` (n,) [N m].

        Returns :attr:`report` (views, overwritten at the next step). Raises
        :class:`ShapeError` / :class:`NonFiniteError` on a bad torque and
        :class:`SimulationError` if the step fails; the state is then left unchanged.
        """
        if not (type(u) is np.ndarray and u.dtype == np.float64 and u.shape == (self.n,)
                and u.flags.c_contiguous and u.flags.writeable):
            u = _as_torque(u, self.n)
        self._check_reset()
        if not PLANT_STEPS.loaded:
            load_plant_steps()
        if _step_packed.overloads:
            status = _step_packed(self._fb, self._ib, u, 1, self._backup, self._done)
        else:
            with compile_notice(_step_packed, "the simulator's step call"):
                status = _step_packed(self._fb, self._ib, u, 1, self._backup, self._done)
        if status != STEP_OK:
            self._fail(status)
        self._steps += 1
        return self.report

    def run(self, law: PDLaw, n_steps: int, *, record_every: int = 0) -> Trajectory | None:
        """Run ``n_steps`` steps of ``law`` in one compiled loop; optionally record samples."""
        self._check_reset()
        load_plant_steps()
        if not isinstance(law, PDLaw):
            raise ConfigError(f"law must be a PDLaw, got {type(law).__name__}.")
        n_steps = _check_count("n_steps", n_steps)
        kp, kd, ref, gc = law.arrays(self.n)
        every = _check_count("record_every", record_every)
        k = (n_steps // every + 1) if every > 0 else 1
        rec = (np.zeros(k), np.zeros((k, self.n)), np.zeros((k, self.n)),
               np.zeros((k, self.m)), np.zeros((k, self.m)), np.zeros((k, self.m), np.int64))
        with compile_notice(_run_pd_packed, "the simulator's PD loop"):
            status, done = _run_pd_packed(self._fb, self._ib, kp, kd, ref, gc, n_steps,
                                          every, *rec, self._u, self._backup, self._done)
        self._steps += int(done)
        if status != STEP_OK:
            self._fail(status)
        return Trajectory(*rec) if every > 0 else None


class BatchSimulator:
    """``B`` independent copies of one system, stepped together (optionally multi-threaded).

    ``theta``, ``dtheta`` are (B, n) views; ``report`` fields are (B, m) / (B, n) views.
    ``threads``: number of numba threads for the parallel loops, an integer in
    ``[1, numba.config.NUMBA_NUM_THREADS]`` (default ``None``: numba's current setting).
    It applies to this batch's calls only: numba's thread count is set around each call
    and restored afterwards.
    """

    def __init__(self, model, walls=(), config: SimConfig | None = None, *, n_systems: int = 1,
                 threads: int | None = None):
        n_systems = _check_count("n_systems", n_systems, minimum=1)
        if threads is not None:
            limit = int(numba.config.NUMBA_NUM_THREADS)
            if isinstance(threads, (bool, np.bool_)) or not isinstance(
                    threads, (int, np.integer)) or not 1 <= threads <= limit:
                raise ConfigError(
                    f"threads must be None or an integer in [1, {limit}] (numba's "
                    f"NUMBA_NUM_THREADS on this machine), got {threads!r}. Use None for "
                    f"numba's current setting."
                )
            threads = int(threads)
        proto = Simulator(model, walls, config)
        self.model, self.walls, self.config = proto.model, proto.walls, proto.config
        self.constraints = proto.constraints
        self.n, self.m, self.B = proto.n, proto.m, n_systems
        self._shapes = proto._shapes
        self._FB = np.tile(proto._fb, (self.B, 1))
        self._IB = np.tile(proto._ib, (self.B, 1))
        self.threads = threads

        def bview(name):
            which, off, shape = self._shapes[name]
            buf = self._FB if which == "f" else self._IB
            size = int(np.prod(shape)) if len(shape) else 1
            return buf[:, off:off + size].reshape((self.B,) + tuple(shape))

        self.theta = bview("theta")
        self.dtheta = bview("dtheta")
        self.t = bview("scalars")[:, SCALAR_T]
        self.report = StepReport(*(bview(f) for f in (
            "P", "active", "impact", "gap", "gap_dot", "v_free", "contact", "ydot_pre", "P_t",
            "slip", "work")))
        self._U = np.zeros((self.B, self.n))
        self._backup = np.zeros((self.B, report_backup_size(self.n, self.m)))
        self._status = np.zeros(self.B, np.int64)
        self._done = np.zeros(self.B, np.int64)
        self._steps = np.zeros(self.B, np.int64)
        self._proto = proto
        self._is_reset = False

    @contextmanager
    def _thread_count(self):
        """numba's thread count is ``threads`` inside, and restored on exit."""
        if self.threads is None:
            yield
            return
        before = numba.get_num_threads()
        numba.set_num_threads(self.threads)
        try:
            yield
        finally:
            numba.set_num_threads(before)

    def reset(self, theta, dtheta=None) -> None:
        """Reset all systems: ``theta`` is (n,) (same for all) or (B, n)."""
        th = np.broadcast_to(np.asarray(theta, float), (self.B, self.n)) if np.ndim(theta) == 1 \
            else np.asarray(theta, float)
        if th.shape != (self.B, self.n):
            raise ShapeError(f"theta must have shape ({self.n},) or ({self.B}, {self.n}), "
                             f"got {np.shape(theta)}.")
        dth = np.zeros((self.B, self.n)) if dtheta is None else np.broadcast_to(
            np.asarray(dtheta, float), (self.B, self.n))
        for b in range(self.B):
            self._proto.reset(th[b], dth[b])
            self._FB[b] = self._proto._fb
            self._IB[b] = self._proto._ib
        self._steps[:] = 0
        self._is_reset = True

    def _check_reset(self):
        if not self._is_reset:
            raise RuntimeError("call reset(theta, dtheta) before stepping the batch simulator.")

    def step(self, u, n_substeps: int = 1) -> StepReport:
        """Hold torques ``u`` (B, n) for ``n_substeps`` (>= 1) steps in every system."""
        self._check_reset()
        load_plant_steps()
        n_substeps = _check_count("n_substeps", n_substeps, minimum=1)
        U = _as_compiled(u, (self.B, self.n), "u")
        if not np.all(np.isfinite(U)):
            raise NonFiniteError("u contains NaN or inf; check the controller or policy.")
        with self._thread_count(), compile_notice(_step_batch, "the batched step"):
            _step_batch(self._FB, self._IB, U, n_substeps, self._status, self._done,
                        self._backup)
        self._check()
        return self.report

    def run(self, law: PDLaw, n_steps: int, theta_ref=None) -> None:
        """Run ``law`` for ``n_steps`` in every system; ``theta_ref`` (B, n) overrides the law's."""
        self._check_reset()
        load_plant_steps()
        if not isinstance(law, PDLaw):
            raise ConfigError(f"law must be a PDLaw, got {type(law).__name__}.")
        n_steps = _check_count("n_steps", n_steps)
        kp, kd, ref, gc = law.arrays(self.n)
        REF = np.tile(ref, (self.B, 1)) if theta_ref is None else _as_compiled(
            theta_ref, (self.B, self.n), "theta_ref")
        if not np.all(np.isfinite(REF)):
            raise NonFiniteError("theta_ref contains NaN or inf; give finite joint angles.")
        with self._thread_count(), compile_notice(_run_pd_batch, "the batched PD loop"):
            _run_pd_batch(self._FB, self._IB, kp, kd, REF, gc, n_steps, self._status,
                          self._done, self._U, self._backup)
        self._check()

    def _check(self):
        """Count the steps; raise the error of the first failed system (its report is
        restored; the other systems keep their new state)."""
        self._steps += self._done
        bad = np.flatnonzero(self._status != STEP_OK)
        if bad.size == 0:
            return
        excs = []
        for b in bad:
            b = int(b)

            def get(name, b=b):
                return view(self._FB[b], self._IB[b], self._shapes, name)

            excs.append(_step_failure(int(self._status[b]), float(self.t[b]),
                                      int(self._steps[b]), self._proto._names, get,
                                      system=b,
                                      n_systems=self.B))
            restore_report(StepReport(*(f[b] for f in self.report)), self._backup[b])
        exc = excs[0]
        if len(bad) > 1:
            exc.args = (exc.args[0] + f" ({len(bad)} systems failed: "
                        f"{', '.join(str(int(b)) for b in bad[:20])}"
                        f"{', ...' if len(bad) > 20 else ''})",)
        raise exc
