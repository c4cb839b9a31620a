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
)
INT_FIELDS = (
    ("idx", lambda n, m, mm: (mm,)),
    ("basis", lambda n, m, mm: (mm,)),
    ("active", lambda n, m, mm: (m,)),
    ("impact", lambda n, m, mm: (m,)),
    ("contact", lambda n, m, mm: (m,)),
    ("piv", lambda n, m, mm: (n,)),                # pivots of the LU factors of W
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


@intrinsic
def pointer_view(typingctx, ptr, shape):
    """A C-contiguous array over ``ptr`` (a ``CPointer``) with ``shape`` (a tuple of ints),
    with no reference count: ``numba.carray`` without the NRT, so that kernels compiled
    with ``_nrt=False`` can unpack their buffers (see :mod:`sim.jit`). The view is valid
    while the memory behind ``ptr`` is alive."""
    if not isinstance(ptr, types.CPointer) or not isinstance(shape, types.BaseTuple):
        return None
    ndim = len(shape)
    arrty = types.Array(ptr.dtype, ndim, "C")
    sig = arrty(ptr, shape)

    def codegen(context, builder, signature, args):
        from numba.np.arrayobj import populate_array

        data, shp = args
        dims = [context.cast(builder, builder.extract_value(shp, i), signature.args[1][i],
                             types.intp) for i in range(ndim)]
        itemsize = context.get_constant(types.intp, context.get_abi_sizeof(
            context.get_data_type(ptr.dtype)))
        strides = [itemsize] * ndim
        for i in range(ndim - 2, -1, -1):
            strides[i] = builder.mul(strides[i + 1], dims[i + 1])
        out = context.make_array(arrty)(context, builder)
        populate_array(out, data=data, shape=dims, strides=strides, itemsize=itemsize,
                       meminfo=None)
        return out._getvalue()

    return sig, codegen


@intrinsic
def _address(typingctx, arr, offset):
    """Pointer to ``arr[offset]`` (``arr`` 1-D contiguous)."""
    sig = types.CPointer(arr.dtype)(arr, offset)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        return builder.gep(ary.data, [args[1]])

    return sig, codegen


# The views are made with ``numba.carray`` on raw pointers: they carry no reference count
# (meminfo NULL), so passing them around in the hot loop costs no atomic inc/decrements,
# which otherwise dominate the step. They are only valid while ``fb``/``ib`` are alive,
# i.e. during the compiled call that unpacked them.
@expanded
def _f1(fb, ib, j, k):
    return pointer_view(_address(fb, ib[3 + j]), (k,))


@expanded
def _i1(ib, j, k):
    return pointer_view(_address(ib, ib[3 + N_FLOAT_FIELDS + j]), (k,))


@expanded
def unpack(fb, ib):
    """Named views of a packed system: ``(params, walls, theta, dtheta, scalars, ws, rep)``.

    ``scalars = [g, h, moreau_theta, t]``. Views only; nothing is allocated on the heap.
    """
    n = ib[0]
    m = ib[1]
    kind = ib[2]
    mm = m if m > 1 else 1
    scal = _f1(fb, ib, 4, 4)
    params = ModelParams(kind, n, _f1(fb, ib, 0, n), _f1(fb, ib, 1, n), _f1(fb, ib, 2, n),
                         _f1(fb, ib, 3, n), scal[0])
    walls = WallParams(_f1(fb, ib, 5, 2 * m).reshape((m, 2)), _f1(fb, ib, 6, m),
                       _f1(fb, ib, 7, m))
    theta = _f1(fb, ib, 8, n)
    dtheta = _f1(fb, ib, 9, n)
    mw = ModelWork(_f1(fb, ib, 10, 2 * (n + 1)).reshape((n + 1, 2)),
                   _f1(fb, ib, 11, 2 * n).reshape((n, 2)), _f1(fb, ib, 12, n),
                   _f1(fb, ib, 13, n * n * n).reshape((n, n, n)))
    ws = StepWork(
        mw, _f1(fb, ib, 14, n * n).reshape((n, n)), _f1(fb, ib, 15, n * n).reshape((n, n)),
        _f1(fb, ib, 16, n), _f1(fb, ib, 17, n), _f1(fb, ib, 18, n), _f1(fb, ib, 19, n),
        _f1(fb, ib, 20, 2 * n).reshape((2, n)), _f1(fb, ib, 21, 2),
        _f1(fb, ib, 22, n * mm).reshape((n, mm)), _f1(fb, ib, 23, n * mm).reshape((n, mm)),
        _f1(fb, ib, 24, mm * mm).reshape((mm, mm)), _f1(fb, ib, 25, mm), _f1(fb, ib, 26, mm),
        _f1(fb, ib, 27, mm), _i1(ib, 0, mm), _f1(fb, ib, 28, ib[3 + 29] - ib[3 + 28]),
        _f1(fb, ib, 29, mm * (2 * mm + 2)).reshape((mm, 2 * mm + 2)), _i1(ib, 1, mm),
        _f1(fb, ib, 35, SCHEME_SIZE), _f1(fb, ib, 36, n * n).reshape((n, n)),
        _f1(fb, ib, 37, n * n).reshape((n, n)), _f1(fb, ib, 38, n * n).reshape((n, n)),
        _f1(fb, ib, 39, 2 * n).reshape((n, 2)), _f1(fb, ib, 40, 2 * n).reshape((n, 2)),
        _i1(ib, 5, n),
    )
    rep = StepReport(_f1(fb, ib, 30, m), _i1(ib, 2, m), _i1(ib, 3, m), _f1(fb, ib, 31, m),
                     _f1(fb, ib, 32, m), _f1(fb, ib, 33, n), _i1(ib, 4, m), _f1(fb, ib, 34, m))
    return params, walls, theta, dtheta, scal, ws, rep


assert len(FLOAT_FIELDS) == 41 and len(INT_FIELDS) == 6, "update the indices in unpack"
