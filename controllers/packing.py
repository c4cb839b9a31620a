"""Packing of one controller (its model, task, gains, memory and scratch) into flat buffers.

The compiled closed loop needs some sixty arrays: the controller's own model of the arm,
the reference circle, the paper-coordinate frame, the gains, the work arrays of the law
and the per-period accumulators of an environment step. Handing them to numba one by one
(or as namedtuples of arrays) costs about 20 µs a call, half the physics of a 10 ms control
period. As in :mod:`sim.layout`, they therefore live as views into one float64 buffer
``cf`` and one int64 buffer ``ci``; :func:`unpack_controller` re-creates the named views
inside compiled code, in the order of :data:`CTRL_FLOAT_FIELDS` / :data:`CTRL_INT_FIELDS`.
A batch of controllers is a pair of 2-D buffers, one row per system.

``ci[:5]`` holds ``n, m, kind`` (kind of the controller's model, see :mod:`sim.model`),
the expert law (:data:`controllers.baselines.EXPERTS`, 0: [MB08]) and the offset in ``cf``
of the baselines' section (:data:`controllers.baselines.BASE_FLOAT_FIELDS`, after the
[MB08] controller's fields).
The controller's model is separate from the plant's (in the simulator's buffers): model
mismatch is a difference between the two.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.coordinates import N_ROW
from controllers.law import CtrlParams, CtrlWork
from controllers.reference import RefParams
from sim.errors import ConfigError
from sim.layout import buf_view
from sim.model import ModelParams, ModelWork
from sim.jit import expanded

#: Number of scalar gains and design constants (fields of :data:`CtrlParams`).
N_CTRL_PARAMS = len(CtrlParams._fields)

#: Per-period accumulators of :func:`controllers.stepper` (see :data:`ACC_FIELDS`).
ACC_FIELDS = (
    "int_V",            # ∫ V dt over the period, V with the plant's mass matrix [J s]
    "int_V_ctrl",       # ∫ V dt with the controller's (nominal) mass matrix [J s]
    "V_max",            # max of V over the period [J]
    "V_end",            # V at the last substep [J]
    "impacts",          # number of impacts (wall-steps with an impact flag)
    "max_penetration",  # max over walls and substeps of -gap [m]
    "force_excess",     # ∫ sum_i max(0, lambda_i - lambda_design_i) dt on persistent contacts [N s]
    "det_ratio_min",    # min over the period of |det Jq| / singular scale
    "int_V_task",       # ∫ V_task dt: V (13) against the schedule, q^nc projected [J s]
)
N_ACC = len(ACC_FIELDS)
ACC = {name: j for j, name in enumerate(ACC_FIELDS)}

#: Environment scalars: singular scale [m^2], singular tolerance, V divergence bound [J],
#: then the task frame (issue 31, :func:`set_task_frame`): a flag (1: the task's walls are
#: not the controller's), A (2, 2) and d (2,) with q_task,pos = A q_pos + d, and S = A^-1
#: (2, 2), row-major.
N_ENV_SCALARS = 14
#: offsets of the task frame in ``env_scalars``
ES_FRAME_ON, ES_FRAME_A, ES_FRAME_D, ES_FRAME_S = 3, 4, 8, 10

# field name -> shape as a function of (n, m, mm, ne), mm = max(m, 1), ne = max(n - 2, 0).
# The order is the order of the slices taken by :func:`unpack_controller`: keep them equal.
CTRL_FLOAT_FIELDS = (
    # the controller's model of the arm (ModelParams)
    ("l", lambda n, m, mm, ne: (n,)),
    ("mass", lambda n, m, mm, ne: (n,)),
    ("com", lambda n, m, mm, ne: (n,)),
    ("inertia", lambda n, m, mm, ne: (n,)),
    ("g", lambda n, m, mm, ne: (1,)),
    # the reference (RefParams) and the coordinate frame q_pos = R p - c
    ("center", lambda n, m, mm, ne: (2,)),
    # radius, omega, a0, period, phi_amp, phi_phase
    ("ref_scalars", lambda n, m, mm, ne: (6,)),
    ("extra", lambda n, m, mm, ne: (ne,)),
    ("t_exit", lambda n, m, mm, ne: (m,)),
    ("t_entry", lambda n, m, mm, ne: (m,)),
    # the rows of q = Q(theta) (controllers.coordinates.coordinate_rows) and their offsets
    ("R", lambda n, m, mm, ne: (n, N_ROW)),
    ("c", lambda n, m, mm, ne: (n,)),
    ("ctrl_params", lambda n, m, mm, ne: (N_CTRL_PARAMS,)),
    # CtrlWork (float fields, in the namedtuple's order)
    ("q", lambda n, m, mm, ne: (n,)),
    ("dq", lambda n, m, mm, ne: (n,)),
    ("Jq", lambda n, m, mm, ne: (n, n)),
    ("dJq", lambda n, m, mm, ne: (n, n)),
    ("Jd", lambda n, m, mm, ne: (2, n)),
    ("LU", lambda n, m, mm, ne: (n, n)),
    ("qd", lambda n, m, mm, ne: (n,)),
    ("dqd", lambda n, m, mm, ne: (n,)),
    ("ddqd", lambda n, m, mm, ne: (n,)),
    ("q_d_star", lambda n, m, mm, ne: (n,)),
    ("dq_d_star", lambda n, m, mm, ne: (n,)),
    ("ddq_d_star", lambda n, m, mm, ne: (n,)),
    ("qnc", lambda n, m, mm, ne: (n,)),
    ("dqnc", lambda n, m, mm, ne: (n,)),
    ("ddqnc", lambda n, m, mm, ne: (n,)),
    ("qt", lambda n, m, mm, ne: (n,)),
    ("s", lambda n, m, mm, ne: (n,)),
    ("s_bar", lambda n, m, mm, ne: (n,)),
    ("dqr", lambda n, m, mm, ne: (n,)),
    ("ddqr", lambda n, m, mm, ne: (n,)),
    ("vr", lambda n, m, mm, ne: (n,)),
    ("ar", lambda n, m, mm, ne: (n,)),
    ("tmp", lambda n, m, mm, ne: (n,)),
    ("tmp2", lambda n, m, mm, ne: (n,)),
    ("Cvr", lambda n, m, mm, ne: (n,)),
    ("Cv", lambda n, m, mm, ne: (n,)),
    ("unc", lambda n, m, mm, ne: (n,)),
    ("q_frozen", lambda n, m, mm, ne: (n,)),
    ("q_blend0", lambda n, m, mm, ne: (n,)),
    ("coef", lambda n, m, mm, ne: (n, 4)),
    ("lam", lambda n, m, mm, ne: (mm,)),
    ("lam_d", lambda n, m, mm, ne: (mm,)),
    ("lambda_target", lambda n, m, mm, ne: (mm,)),
    ("b", lambda n, m, mm, ne: (mm,)),
    ("A0", lambda n, m, mm, ne: (mm, mm)),
    ("MinvH", lambda n, m, mm, ne: (n, mm)),
    ("a_takeoff", lambda n, m, mm, ne: (mm,)),
    # the controller's model work (ModelWork) and matrices
    ("o", lambda n, m, mm, ne: (n + 1, 2)),
    ("com_xy", lambda n, m, mm, ne: (n, 2)),
    ("phi_abs", lambda n, m, mm, ne: (n,)),
    ("dM", lambda n, m, mm, ne: (n, n, n)),
    ("M", lambda n, m, mm, ne: (n, n)),
    ("L", lambda n, m, mm, ne: (n, n)),
    ("G", lambda n, m, mm, ne: (n,)),
    # torques: the expert's u (n,), the applied one, the external (agent) torque
    ("u_expert", lambda n, m, mm, ne: (n,)),
    ("u_apply", lambda n, m, mm, ne: (n,)),
    ("u_external", lambda n, m, mm, ne: (n,)),
    # per-period outputs of an environment step
    ("u_expert_mean", lambda n, m, mm, ne: (n,)),
    ("impulse_sum", lambda n, m, mm, ne: (mm,)),
    ("acc", lambda n, m, mm, ne: (N_ACC,)),
    ("v_scratch", lambda n, m, mm, ne: (n,)),
    ("env_scalars", lambda n, m, mm, ne: (N_ENV_SCALARS,)),
    # appended in issue 17: the period's sum of the tangential impulses per wall [N s]
    # (StepReport.P_t, along each wall's tangent; 0 on frictionless walls)
    ("impulse_t_sum", lambda n, m, mm, ne: (mm,)),
    # appended in issue 13: cos and sin of the absolute link angles (the ModelWork)
    ("cphi", lambda n, m, mm, ne: (n,)),
    ("sphi", lambda n, m, mm, ne: (n,)),
    # appended in issue 13: the instant whose q^nc the work's qnc, dqnc, ddqnc hold
    # (controllers.law.reference_nc; NaN: none)
    ("t_nc", lambda n, m, mm, ne: (1,)),
)
CTRL_INT_FIELDS = (
    ("piv", lambda n, m, mm, ne: (n,)),
    ("lam_ok", lambda n, m, mm, ne: (mm,)),
    ("wall_row", lambda n, m, mm, ne: (mm,)),
)
CTRL_HEADER = 5


def _size(shape) -> int:
    return int(np.prod(shape)) if len(shape) else 1


def ctrl_layout(n: int, m: int):
    """``(nf, ni, shapes)``: buffer sizes of one controller and ``name -> (buf, off, shape)``
    (the [MB08] controller's fields, then the baselines' section, whose offset is
    ``shapes["base_offset"]``)."""
    from controllers.baselines import base_layout

    mm, ne = max(m, 1), max(n - 2, 0)
    shapes, off = {}, 0
    for name, shp in CTRL_FLOAT_FIELDS:
        s = shp(n, m, mm, ne)
        shapes[name] = ("f", off, s)
        off += _size(s)
    base_size, base_shapes = base_layout(n, m, off)
    shapes.update(base_shapes)
    shapes["base_offset"] = off
    nf, off = off + base_size, CTRL_HEADER
    for name, shp in CTRL_INT_FIELDS:
        s = shp(n, m, mm, ne)
        shapes[name] = ("i", off, s)
        off += _size(s)
    return nf, off, shapes


@dataclass
class PackedController:
    """The buffers of one controller (or a batch: 2-D buffers) and named NumPy views."""

    cf: np.ndarray
    ci: np.ndarray
    shapes: dict

    def view(self, name: str, row: int | None = None) -> np.ndarray:
        which, off, shape = self.shapes[name]
        buf = self.cf if which == "f" else self.ci
        if buf.ndim == 2:
            buf = buf[0 if row is None else row]
        return buf[off:off + _size(shape)].reshape(shape)


def pack_controller(controller, model_params: ModelParams, batch: int | None = None,
                    env_scalars=(1.0, 0.0, np.inf), expert: str = "mb08",
                    expert_config=None) -> PackedController:
    """Buffers for ``controller`` (a :class:`controllers.closed_loop.TrackingController`)
    computing from the model ``model_params`` (its nominal model, or the plant's for an
    oracle). ``batch``: number of rows of a batch (``None``: 1-D buffers). ``expert``: the
    law whose torque is the expert's (:data:`controllers.baselines.EXPERTS`; the [MB08]
    controller runs in any case, in the shadow of a baseline), with ``expert_config``
    (``None``: its default)."""
    from controllers.baselines import set_expert
    n, m = controller.n, controller.m
    nf, ni, shapes = ctrl_layout(n, m)
    base_offset = shapes.pop("base_offset")
    rows = 1 if batch is None else int(batch)
    cf = np.zeros((rows, nf))
    ci = np.zeros((rows, ni), np.int64)
    pc = PackedController(cf, ci, shapes)
    for r in range(rows):
        ci[r, 0], ci[r, 1], ci[r, 2] = n, m, model_params.kind
        ci[r, 3], ci[r, 4] = 0, base_offset
        set_model(pc, model_params, r)
        set_task(pc, controller, r)
        pc.view("env_scalars", r)[:ES_FRAME_ON] = env_scalars
    reset_work(pc)
    if batch is None:
        pc.cf, pc.ci = cf[0], ci[0]
    set_expert(pc, expert, expert_config)
    return pc


#: The fields that :func:`set_task` writes: everything the controller derives from its
#: task (the reference, the walls' frame and crossing times, the gains).
TASK_FIELDS = ("center", "ref_scalars", "extra", "t_exit", "t_entry", "R", "c",
               "ctrl_params")


def set_task(pc: PackedController, controller, row: int | None = None):
    """Write the task of ``controller`` (a :class:`controllers.closed_loop.TrackingController`):
    the reference circle, the paper-coordinate frame q_pos = R p - c of its walls, the
    crossing times t_exit, t_entry of the walls by the circle and the gains
    (:data:`TASK_FIELDS`). Another controller's task, e.g. one built for the true walls
    (the oracle of a geometric mismatch), replaces this row's whole view of the walls."""
    rp = controller.rp
    pc.view("center", row)[:] = rp.center
    pc.view("ref_scalars", row)[:] = (rp.radius, rp.omega, rp.a0, rp.period, rp.phi_amp,
                                      rp.phi_phase)
    pc.view("extra", row)[:] = rp.extra
    pc.view("t_exit", row)[:] = rp.t_exit
    pc.view("t_entry", row)[:] = rp.t_entry
    pc.view("R", row)[:] = controller.coords.rows
    pc.view("c", row)[:] = controller.coords.offsets
    pc.view("ctrl_params", row)[:] = np.array(controller.cp, dtype=float)


def set_task_frame(pc: PackedController, controller, task, row: int | None = None):
    """The frame in which the reward's V_task and the statistics judge the task (issue 31):
    the paper coordinates of ``task``'s walls (a :class:`TrackingController` of the same
    task for the TRUE walls), while the law keeps ``controller``'s (its model of them).

    Both frames are affine in the end-effector position, ``q_pos = R p - c``, so the true
    ones follow from the law's: ``q_task,pos = A q_pos + d`` with ``A = R_t R^-1`` and
    ``d = A c - c_t``, and the other coordinates (orientation, joint angles) agree. With
    ``Jq_task = diag(A, I) Jq``, the velocity error of V (13) maps back through the law's
    LU factors: ``Jq_task^-1 s = Jq^-1 diag(S, I) s`` with ``S = A^-1``. Identical frames
    (no geometric mismatch, or the oracle, given the true walls) clear the flag, and the
    compiled loop then computes V_task as before, bitwise."""
    es = pc.view("env_scalars", row)
    if controller.R is None or task.R is None:  # a wall on another point than the tip
        if not (np.array_equal(controller.coords.rows, task.coords.rows)
                and np.array_equal(controller.coords.offsets, task.coords.offsets)):
            raise ConfigError(
                "a task frame other than the law's needs every wall on the end effector: "
                "the frame maps the tip's position (issue 31), and a wall on another "
                "point (issue 32) has no such map. Use the controller's own walls.")
        es[ES_FRAME_ON:] = 0.0
        return
    R, c = np.asarray(controller.R, float), np.asarray(controller.c, float)
    R_t, c_t = np.asarray(task.R, float), np.asarray(task.c, float)
    if np.array_equal(R, R_t) and np.array_equal(c, c_t):
        es[ES_FRAME_ON:] = 0.0
        return
    A = R_t @ np.linalg.inv(R)
    es[ES_FRAME_ON] = 1.0
    es[ES_FRAME_A:ES_FRAME_A + 4] = A.ravel()
    es[ES_FRAME_D:ES_FRAME_D + 2] = A @ c - c_t
    es[ES_FRAME_S:ES_FRAME_S + 4] = np.linalg.inv(A).ravel()


def set_model(pc: PackedController, model_params: ModelParams, row: int | None = None):
    """Write the controller's model (lengths, masses, centres of mass, inertias, g)."""
    pc.view("l", row)[:] = model_params.l
    pc.view("mass", row)[:] = model_params.m
    pc.view("com", row)[:] = model_params.com
    pc.view("inertia", row)[:] = model_params.I
    pc.view("g", row)[0] = model_params.g
    from controllers.baselines import set_base_model

    set_base_model(pc, model_params, row)


def reset_work(pc: PackedController, row: int | None = None):
    """Zero the work arrays as :func:`controllers.law.make_ctrl_work` makes them."""
    from controllers.baselines import reset_base

    rows = range(pc.cf.shape[0]) if (pc.cf.ndim == 2 and row is None) else [row]
    first_work = [name for name, _ in CTRL_FLOAT_FIELDS].index("q")
    reset_base(pc, row)
    for r in rows:
        for name, _ in CTRL_FLOAT_FIELDS[first_work:]:
            if name != "env_scalars":
                pc.view(name, r)[...] = 0.0
        pc.view("t_nc", r)[0] = np.nan  # no instant (controllers.law.reference_nc)
        pc.view("piv", r)[:] = 0
        pc.view("lam_ok", r)[:] = 0
        pc.view("wall_row", r)[:] = -1


# The views are made with ``numba.carray`` on raw pointers, as in :mod:`sim.layout`: they
# carry no reference count, so unpacking some sixty of them costs no atomic inc/decrements
# (slices would cost about 5 µs a call). They are valid while ``cf``/``ci`` are alive, i.e.
# during the compiled call that unpacked them.
@expanded
def unpack_controller(cf, ci):
    """Named views of a packed controller, in the order of :data:`CTRL_FLOAT_FIELDS`:
    ``(model, rp, R, c, cp, cw, mw, M, L, G, u_expert, u_apply, u_external, u_expert_mean,
    impulse_sum, acc, v_scratch, env_scalars, impulse_t_sum)``. Views only (no copy, no
    allocation)."""
    n = ci[0]
    m = ci[1]
    kind = ci[2]
    mm = m if m > 1 else 1
    ne = n - 2 if n > 2 else 0
    o = 0
    l = buf_view(cf, o, (n,))
    o += n
    mass = buf_view(cf, o, (n,))
    o += n
    com = buf_view(cf, o, (n,))
    o += n
    inertia = buf_view(cf, o, (n,))
    o += n
    g = cf[o]
    o += 1
    model = ModelParams(kind, n, l, mass, com, inertia, g)
    center = buf_view(cf, o, (2,))
    o += 2
    radius, omega, a0, period = cf[o], cf[o + 1], cf[o + 2], cf[o + 3]
    phi_amp, phi_phase = cf[o + 4], cf[o + 5]
    o += 6
    extra = buf_view(cf, o, (ne,))
    o += ne
    t_exit = buf_view(cf, o, (m,))
    o += m
    t_entry = buf_view(cf, o, (m,))
    o += m
    rp = RefParams(center, radius, omega, a0, extra, period, t_exit, t_entry, phi_amp,
                   phi_phase)
    R = buf_view(cf, o, (n, N_ROW))
    o += n * N_ROW
    c = buf_view(cf, o, (n,))
    o += n
    k = buf_view(cf, o, (21,))
    o += 21
    cp = CtrlParams(k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7], k[8], int(k[9]), k[10],
                    k[11], k[12], k[13], k[14], k[15], k[16], k[17], int(k[18]), k[19],
                    k[20])
    q = buf_view(cf, o, (n,))
    o += n
    dq = buf_view(cf, o, (n,))
    o += n
    Jq = buf_view(cf, o, (n, n))
    o += n * n
    dJq = buf_view(cf, o, (n, n))
    o += n * n
    Jd = buf_view(cf, o, (2, n))
    o += 2 * n
    LU = buf_view(cf, o, (n, n))
    o += n * n
    qd = buf_view(cf, o, (n,))
    o += n
    dqd = buf_view(cf, o, (n,))
    o += n
    ddqd = buf_view(cf, o, (n,))
    o += n
    q_d_star = buf_view(cf, o, (n,))
    o += n
    dq_d_star = buf_view(cf, o, (n,))
    o += n
    ddq_d_star = buf_view(cf, o, (n,))
    o += n
    qnc = buf_view(cf, o, (n,))
    o += n
    dqnc = buf_view(cf, o, (n,))
    o += n
    ddqnc = buf_view(cf, o, (n,))
    o += n
    qt = buf_view(cf, o, (n,))
    o += n
    s = buf_view(cf, o, (n,))
    o += n
    s_bar = buf_view(cf, o, (n,))
    o += n
    dqr = buf_view(cf, o, (n,))
    o += n
    ddqr = buf_view(cf, o, (n,))
    o += n
    vr = buf_view(cf, o, (n,))
    o += n
    ar = buf_view(cf, o, (n,))
    o += n
    tmp = buf_view(cf, o, (n,))
    o += n
    tmp2 = buf_view(cf, o, (n,))
    o += n
    Cvr = buf_view(cf, o, (n,))
    o += n
    Cv = buf_view(cf, o, (n,))
    o += n
    unc = buf_view(cf, o, (n,))
    o += n
    q_frozen = buf_view(cf, o, (n,))
    o += n
    q_blend0 = buf_view(cf, o, (n,))
    o += n
    coef = buf_view(cf, o, (n, 4))
    o += 4 * n
    lam = buf_view(cf, o, (mm,))
    o += mm
    lam_d = buf_view(cf, o, (mm,))
    o += mm
    lambda_target = buf_view(cf, o, (mm,))
    o += mm
    b = buf_view(cf, o, (mm,))
    o += mm
    A0 = buf_view(cf, o, (mm, mm))
    o += mm * mm
    MinvH = buf_view(cf, o, (n, mm))
    o += n * mm
    a_takeoff = buf_view(cf, o, (mm,))
    o += mm
    oi = CTRL_HEADER
    piv = buf_view(ci, oi, (n,))
    oi += n
    lam_ok = buf_view(ci, oi, (mm,))
    oi += mm
    wall_row = buf_view(ci, oi, (mm,))
    jo = buf_view(cf, o, (n + 1, 2))
    o += 2 * (n + 1)
    jc = buf_view(cf, o, (n, 2))
    o += 2 * n
    phi_abs = buf_view(cf, o, (n,))
    o += n
    dM = buf_view(cf, o, (n, n, n))
    o += n * n * n
    M = buf_view(cf, o, (n, n))
    o += n * n
    L = buf_view(cf, o, (n, n))
    o += n * n
    G = buf_view(cf, o, (n,))
    o += n
    u_expert = buf_view(cf, o, (n,))
    o += n
    u_apply = buf_view(cf, o, (n,))
    o += n
    u_external = buf_view(cf, o, (n,))
    o += n
    u_expert_mean = buf_view(cf, o, (n,))
    o += n
    impulse_sum = buf_view(cf, o, (mm,))
    o += mm
    acc = buf_view(cf, o, (9,))
    o += 9
    v_scratch = buf_view(cf, o, (n,))
    o += n
    env_scalars = buf_view(cf, o, (14,))
    o += 14
    impulse_t_sum = buf_view(cf, o, (mm,))
    o += mm
    mw = ModelWork(jo, jc, phi_abs, dM, buf_view(cf, o, (n,)), buf_view(cf, o + n, (n,)))
    o += 2 * n
    cw = CtrlWork(q, dq, Jq, dJq, Jd, LU, piv, qd, dqd, ddqd, q_d_star, dq_d_star,
                  ddq_d_star, qnc, dqnc, ddqnc, qt, s, s_bar, dqr, ddqr, vr, ar, tmp, tmp2,
                  Cvr, Cv, unc, q_frozen, q_blend0, coef, lam, lam_d, lambda_target, b, A0,
                  MinvH, a_takeoff, lam_ok, wall_row, buf_view(cf, o, (1,)))
    return (model, rp, R, c, cp, cw, mw, M, L, G, u_expert, u_apply, u_external,
            u_expert_mean, impulse_sum, acc, v_scratch, env_scalars, impulse_t_sum)


assert N_CTRL_PARAMS == 21, "update the slice of ctrl_params in unpack_controller"
assert N_ACC == 9, "update the slice of acc in unpack_controller"
assert N_ENV_SCALARS == 14, "update the slice of env_scalars in unpack_controller"
assert CtrlWork._fields[7:30] == tuple(name for name, _ in CTRL_FLOAT_FIELDS[19:42]), \
    "the (n,) vectors of CtrlWork and CTRL_FLOAT_FIELDS must be in the same order"
