"""Packing of one simulator (parameters, walls, state, scratch, report) into two flat buffers.

Why: calling a numba function from Python costs ~0.25 µs for a few plain arrays but
~3 µs when namedtuples of arrays must be unboxed. The simulator therefore keeps all its
arrays as views into one float64 buffer ``fb`` and one int64 buffer ``ib``; compiled code
re-creates the named views with :func:`unpack` (views only, no allocation). A batch of
simulators is a pair of 2-D buffers, one row per system.

The layout is an internal detail: users see named views (``Simulator.theta``, ``.report``).
``ib[:HEADER]`` holds ``n, m, kind`` and then the offset of every field, in the order of
:data:`FLOAT_FIELDS` and :data:`INT_FIELDS`.
"""

from __future__ import annotations

import numpy as np
from numba import types
from numba.extending import intrinsic

from sim.friction import N_VIEWS as FRICTION_N_VIEWS
from sim.friction import STATE_SIZE as FRICTION_STATE_SIZE
from sim.friction import FrictionWork
from sim.integrator import SCHEME_SIZE, StepReport, StepWork, WallParams
from sim.lcp import SMALL_SCRATCH
from sim.model import ModelParams, ModelWork
from sim.jit import expanded

# field name -> shape as a function of (n, m, mm) with mm = max(m, 1)
FLOAT_FIELDS = (
    ("l", lambda n, m, mm: (n,)),
    ("mass", lambda n, m, mm: (n,)),
    ("com", lambda n, m, mm: (n,)),
    ("inertia", lambda n, m, mm: (n,)),
    ("scalars", lambda n, m, mm: (4,)),  # g, h, moreau_theta, t
    ("normal", lambda n, m, mm: (m, 2)),
    ("offset", lambda n, m, mm: (m,)),
    ("e", lambda n, m, mm: (m,)),
    ("theta", lambda n, m, mm: (n,)),
    ("dtheta", lambda n, m, mm: (n,)),
    ("o", lambda n, m, mm: (n + 1, 2)),
    ("c", lambda n, m, mm: (n, 2)),
    ("phi", lambda n, m, mm: (n,)),
    ("dM", lambda n, m, mm: (n, n, n)),
    ("M", lambda n, m, mm: (n, n)),
    ("L", lambda n, m, mm: (n, n)),
    ("f", lambda n, m, mm: (n,)),
    ("Cv", lambda n, m, mm: (n,)),
    ("G", lambda n, m, mm: (n,)),
    ("tmp", lambda n, m, mm: (n,)),
    ("J", lambda n, m, mm: (2, n)),
    ("pee", lambda n, m, mm: (2,)),
    ("H", lambda n, m, mm: (n, mm)),
    ("MinvH", lambda n, m, mm: (n, mm)),
    ("A", lambda n, m, mm: (mm, mm)),
    ("b", lambda n, m, mm: (mm,)),
    ("z", lambda n, m, mm: (mm,)),
    ("w", lambda n, m, mm: (mm,)),
    ("scratch", lambda n, m, mm: (SMALL_SCRATCH,)),
    ("tableau", lambda n, m, mm: (mm, 2 * mm + 2)),
    ("P", lambda n, m, mm: (m,)),
    ("gap", lambda n, m, mm: (m,)),
    ("gap_dot", lambda n, m, mm: (m,)),
    ("v_free", lambda n, m, mm: (n,)),
    ("ydot_pre", lambda n, m, mm: (m,)),
    # appended in issue 9 (the fields above keep their order and meaning)
    ("scheme", lambda n, m, mm: (SCHEME_SIZE,)),   # runtime options, SCHEME_* indices
    ("W", lambda n, m, mm: (n, n)),                # θ-method iteration matrix (LU factors)
    ("dF_dtheta", lambda n, m, mm: (n, n)),
    ("dF_dv", lambda n, m, mm: (n, n)),
    ("acc_com", lambda n, m, mm: (n, 2)),
    ("acc_joint", lambda n, m, mm: (n, 2)),
    # appended in issue 17, Coulomb friction (sim.friction; K = 4 mm, R = 2 mm)
    ("mu", lambda n, m, mm: (m,)),                 # friction coefficient per wall
    ("P_t", lambda n, m, mm: (m,)),                # report: tangential impulses
    ("fr_Ht", lambda n, m, mm: (n, mm)),
    ("fr_MinvHt", lambda n, m, mm: (n, mm)),
    ("fr_A", lambda n, m, mm: (4 * mm, 4 * mm)),
    ("fr_b", lambda n, m, mm: (4 * mm,)),
    ("fr_z", lambda n, m, mm: (4 * mm,)),
    ("fr_w", lambda n, m, mm: (4 * mm,)),
    ("fr_tableau", lambda n, m, mm: (4 * mm, 8 * mm + 2)),
    ("fr_G", lambda n, m, mm: (2 * mm, 2 * mm + 1)),
    ("fr_x", lambda n, m, mm: (2 * mm,)),
    ("fr_scale", lambda n, m, mm: (mm,)),
    ("fr_vt", lambda n, m, mm: (mm,)),
    ("fr_P_t", lambda n, m, mm: (mm,)),
    # appended in issue 13: cos and sin of the absolute link angles (ModelWork)
    ("cphi", lambda n, m, mm: (n,)),
    ("sphi", lambda n, m, mm: (n,)),
    # appended in issue 30: the report's work of each wall's impulses [J]
    ("work", lambda n, m, mm: (m,)),
    # appended in issue 32, contact points on any link (m counts the constraints, the
    # (wall, point) pairs: sim.config.constraints_of): the point's fraction s of its link,
    # and its Jacobian at t_k (2, n) per constraint (written by mj_step, read by friction)
    ("point_s", lambda n, m, mm: (m,)),
    ("point_J", lambda n, m, mm: (m, 2, n)),
)
INT_FIELDS = (
    ("idx", lambda n, m, mm: (mm,)),
    ("basis", lambda n, m, mm: (mm,)),
    ("active", lambda n, m, mm: (m,)),
    ("impact", lambda n, m, mm: (m,)),
    ("contact", lambda n, m, mm: (m,)),
    ("piv", lambda n, m, mm: (n,)),                # pivots of the LU factors of W
    # appended in issue 17, Coulomb friction
    ("slip", lambda n, m, mm: (m,)),               # report: sim.friction.Slip per wall
    ("fr_basis", lambda n, m, mm: (4 * mm,)),
    ("fr_perm", lambda n, m, mm: (2 * mm,)),
    ("fr_cols", lambda n, m, mm: (2 * mm,)),
    ("fr_contact_of", lambda n, m, mm: (mm,)),
    ("fr_mode", lambda n, m, mm: (mm,)),
    ("fr_state", lambda n, m, mm: (FRICTION_STATE_SIZE,)),
    ("fr_offsets", lambda n, m, mm: (FRICTION_N_VIEWS,)),  # sim.friction.friction_offsets
    # appended in issue 32: the (0-based) link of each constraint's point
    ("point_link", lambda n, m, mm: (m,)),
)
N_FLOAT_FIELDS = len(FLOAT_FIELDS)
HEADER = 3 + N_FLOAT_FIELDS + len(INT_FIELDS)
SCALAR_G, SCALAR_H, SCALAR_THETA, SCALAR_T = 0, 1, 2, 3


def _size(shape) -> int:
    return int(np.prod(shape)) if len(shape) else 1


def build_layout(n: int, m: int, kind: int):
    """Header ``ib0`` and total sizes ``(nf, ni)`` of the buffers of one system."""
    mm = max(m, 1)
    header = np.zeros(HEADER, dtype=np.int64)
    header[0], header[1], header[2] = n, m, kind
    off = 0
    shapes = {}
    for j, (name, shp) in enumerate(FLOAT_FIELDS):
        header[3 + j] = off
        shapes[name] = ("f", off, shp(n, m, mm))
        off += _size(shp(n, m, mm))
    nf = off
    off = HEADER
    for j, (name, shp) in enumerate(INT_FIELDS):
        header[3 + len(FLOAT_FIELDS) + j] = off
        shapes[name] = ("i", off, shp(n, m, mm))
        off += _size(shp(n, m, mm))
    ni = off
    return header, nf, ni, shapes


def view(fb: np.ndarray, ib: np.ndarray, shapes, name: str) -> np.ndarray:
    """Named NumPy view of one field of a packed system (1-D buffers)."""
    which, off, shape = shapes[name]
    buf = fb if which == "f" else ib
    return buf[off:off + _size(shape)].reshape(shape)


def _view_of(context, builder, dtype, ndim, data, shape_value, shape_type):
    """LLVM value of a C-contiguous ``Array(dtype, ndim)`` over ``data``, meminfo NULL."""
    from numba.np.arrayobj import populate_array

    arrty = types.Array(dtype, ndim, "C")
    dims = [context.cast(builder, builder.extract_value(shape_value, i), shape_type[i],
                         types.intp) for i in range(ndim)]
    itemsize = context.get_constant(types.intp, context.get_abi_sizeof(
        context.get_data_type(dtype)))
    strides = [itemsize] * ndim
    for i in range(ndim - 2, -1, -1):
        strides[i] = builder.mul(strides[i + 1], dims[i + 1])
    out = context.make_array(arrty)(context, builder)
    populate_array(out, data=data, shape=dims, strides=strides, itemsize=itemsize,
                   meminfo=None)
    return out._getvalue()


# The views carry no reference count (meminfo NULL): numba.carray without the runtime, so
# that kernels compiled with _nrt=False (sim.jit) can unpack their buffers, and passing
# views around in the hot loop costs no reference counting. A view is valid while the
# memory behind it is alive, i.e. during the compiled call that unpacked it.
@intrinsic
def buf_view(typingctx, buf, offset, shape):
    """A C-contiguous view with ``shape`` (a tuple of ints) of ``buf`` (1-D, contiguous)
    from element ``offset``, with no reference count: ``numba.carray`` without the runtime,
    usable in ``_nrt=False`` kernels."""
    if not isinstance(buf, types.Array) or not isinstance(shape, types.BaseTuple):
        return None
    sig = types.Array(buf.dtype, len(shape), "C")(buf, offset, shape)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        data = builder.gep(ary.data, [args[1]])
        return _view_of(context, builder, buf.dtype, len(shape), data, args[2],
                        signature.args[2])

    return sig, codegen


@expanded
def unpack(fb, ib):
    """Named views of a packed system: ``(params, walls, theta, dtheta, scalars, ws, rep)``.

    ``walls`` holds one entry per constraint, a (wall, point) pair
    (:func:`sim.config.constraints_of`), ``m`` of them: one per wall if every wall
    constrains the tip only (the default).

    ``scalars = [g, h, moreau_theta, t]``. Views only; nothing is allocated on the heap.
    Field ``j`` of :data:`FLOAT_FIELDS` starts at ``fb[ib[F + j]]``, field ``j`` of
    :data:`INT_FIELDS` at ``ib[ib[I + j]]``.
    """
    F = 3
    I = 3 + N_FLOAT_FIELDS
    n = ib[0]
    m = ib[1]
    kind = ib[2]
    mm = m if m > 1 else 1
    scal = buf_view(fb, ib[F + 4], (4,))
    params = ModelParams(kind, n, buf_view(fb, ib[F + 0], (n,)), buf_view(fb, ib[F + 1], (n,)),
                         buf_view(fb, ib[F + 2], (n,)), buf_view(fb, ib[F + 3], (n,)), scal[0])
    walls = WallParams(buf_view(fb, ib[F + 5], (m, 2)), buf_view(fb, ib[F + 6], (m,)),
                       buf_view(fb, ib[F + 7], (m,)), buf_view(fb, ib[F + 41], (m,)),   # mu
                       buf_view(ib, ib[I + 14], (m,)), buf_view(fb, ib[F + 58], (m,)))  # link, s
    # the frictional kernels take the packed system and make their own views
    friction = FrictionWork(buf_view(fb, 0, (fb.shape[0],)), buf_view(ib, 0, (ib.shape[0],)),
                            buf_view(ib, ib[I + 13], (FRICTION_N_VIEWS,)),
                            buf_view(ib, ib[I + 12], (FRICTION_STATE_SIZE,)))
    theta = buf_view(fb, ib[F + 8], (n,))
    dtheta = buf_view(fb, ib[F + 9], (n,))
    mw = ModelWork(buf_view(fb, ib[F + 10], (n + 1, 2)), buf_view(fb, ib[F + 11], (n, 2)),
                   buf_view(fb, ib[F + 12], (n,)), buf_view(fb, ib[F + 13], (n, n, n)),
                   buf_view(fb, ib[F + 55], (n,)), buf_view(fb, ib[F + 56], (n,)))
    ws = StepWork(
        mw,
        buf_view(fb, ib[F + 14], (n, n)),           # M
        buf_view(fb, ib[F + 15], (n, n)),           # L
        buf_view(fb, ib[F + 16], (n,)),             # f
        buf_view(fb, ib[F + 17], (n,)),             # Cv
        buf_view(fb, ib[F + 18], (n,)),             # G
        buf_view(fb, ib[F + 19], (n,)),             # tmp
        buf_view(fb, ib[F + 20], (2, n)),           # J
        buf_view(fb, ib[F + 21], (2,)),             # pee
        buf_view(fb, ib[F + 22], (n, mm)),          # H
        buf_view(fb, ib[F + 23], (n, mm)),          # MinvH
        buf_view(fb, ib[F + 24], (mm, mm)),         # A
        buf_view(fb, ib[F + 25], (mm,)),            # b
        buf_view(fb, ib[F + 26], (mm,)),            # z
        buf_view(fb, ib[F + 27], (mm,)),            # w
        buf_view(ib, ib[I + 0], (mm,)),             # idx
        buf_view(fb, ib[F + 28], (ib[F + 29] - ib[F + 28],)),   # scratch
        buf_view(fb, ib[F + 29], (mm, 2 * mm + 2)),  # tableau
        buf_view(ib, ib[I + 1], (mm,)),             # basis
        buf_view(fb, ib[F + 35], (SCHEME_SIZE,)),   # scheme
        buf_view(fb, ib[F + 36], (n, n)),           # W
        buf_view(fb, ib[F + 37], (n, n)),           # dF_dtheta
        buf_view(fb, ib[F + 38], (n, n)),           # dF_dv
        buf_view(fb, ib[F + 39], (n, 2)),           # acc_com
        buf_view(fb, ib[F + 40], (n, 2)),           # acc_joint
        buf_view(ib, ib[I + 5], (n,)),              # piv
        friction,
        buf_view(fb, ib[F + 59], (m, 2, n)),        # point_J
    )
    rep = StepReport(buf_view(fb, ib[F + 30], (m,)), buf_view(ib, ib[I + 2], (m,)),
                     buf_view(ib, ib[I + 3], (m,)), buf_view(fb, ib[F + 31], (m,)),
                     buf_view(fb, ib[F + 32], (m,)), buf_view(fb, ib[F + 33], (n,)),
                     buf_view(ib, ib[I + 4], (m,)), buf_view(fb, ib[F + 34], (m,)),
                     buf_view(fb, ib[F + 42], (m,)), buf_view(ib, ib[I + 6], (m,)),  # P_t, slip
                     buf_view(fb, ib[F + 57], (m,)))                                  # work
    return params, walls, theta, dtheta, scal, ws, rep


assert len(FLOAT_FIELDS) == 60 and len(INT_FIELDS) == 15, "update the indices in unpack"
