"""The closed loop compiled once, as a C function that every driver calls by address.

numba links the machine code of each compiled callee into its caller and optimises it
again there (docs/compile.md). The closed loop (the [MB08] law, the Moreau–Jean step, the
events, the accumulators: :func:`controllers.loop.closed_loop_steps`) is by far the largest
compiled body, and when it was expanded into each of its drivers, a process that ran both
``run_scenario`` and an environment compiled it twice, a test run eight times. It is now
one :class:`sim.entries.PointerEntry` per expert law:

* :data:`CLOSED_LOOP`: the [MB08] law, for two-link arms (the default path);
* :data:`CLOSED_LOOP_BASELINE`: the baselines of :mod:`controllers.baselines` (the [MB08]
  controller in their shadow), for two-link arms, compiled only when a baseline is used;
* :data:`CLOSED_LOOP_THREE_LINK`, :data:`CLOSED_LOOP_BASELINE_THREE_LINK`: the same for
  three-link arms; :data:`CLOSED_LOOP_ANY`, :data:`CLOSED_LOOP_BASELINE_ANY`: for any arm.

The two- and three-link entries are the same loop with the number of links a constant,
which LLVM propagates into every inlined kernel and unrolls their loops over the links
(two-link: about twice as fast), bitwise the same (:func:`sim.model.with_n`).

Its drivers are small kernels: :func:`run_loop` (``run_closed_loop``,
:meth:`controllers.stepper.ClosedLoopBatch.advance`) and the environments' step
(:func:`envs.kernels.env_step_row`, which the vector env's kernels call per row). Each
calls :func:`call_loop`, which picks the entry from the expert law in ``ci[3]``. One call
runs ``n_sub`` steps of controller + plant, with the torque ``mode``
(:class:`controllers.loop.TorqueMode`) and a trace every ``every`` steps (``every = 0``:
none). The reset's view of a fresh state is a kernel of its own, :func:`prime_row`, which
the environments compile in a background process (it is not on the closed loop's path).

The trace crosses the C boundary as the addresses of its arrays (``trace_at``, in the
order of :data:`controllers.loop.Trace`, C-contiguous, ``rows`` rows each; only read when
``rows > 0``). ``out`` receives the steps done and the trace rows written.
"""

from __future__ import annotations

import numpy as np
from numba import from_dtype, types

from controllers.baselines import LAW_MB08, baseline_torque
from controllers.coordinates import paper_coordinates
from controllers.law import desired_outside_transitions, forget_reference
from controllers.loop import (Trace, advance_substep, closed_loop_steps, control_substep,
                              no_baseline, plant_lyapunov)
from controllers.packing import unpack_controller
from controllers.phases import STATE_DTYPE, STATS_DTYPE, Phase
from sim.entries import (BackgroundCompile, PointerEntry, flat_signature, pointer_at,
                         pointer_view)
from sim.jit import expanded, inlined, kernel
from sim.layout import unpack
from sim.lcp import load_lcp_entries
from sim.linalg import lu_factor
from sim.model import kinematics, mass_matrix, same_model

__all__ = ["CLOSED_LOOP", "CLOSED_LOOP_THREE_LINK", "CLOSED_LOOP_ANY", "CLOSED_LOOP_BASELINE",
           "CLOSED_LOOP_BASELINE_THREE_LINK", "CLOSED_LOOP_BASELINE_ANY",
           "STATUS_LOOP_UNAVAILABLE", "call_loop", "closed_loop_entry",
           "run_loop", "prime_row", "prepare_closed_loop", "load_closed_loop",
           "trace_addresses"]

#: What a call returns while its entry is not loaded in this process.
STATUS_LOOP_UNAVAILABLE = 103

_STATE = from_dtype(STATE_DTYPE)
_STATS = from_dtype(STATS_DTYPE)
_F1, _I1 = (types.float64, 1), (types.int64, 1)
#: fb, ib, cf, ci, switching, stats, mode, n_sub, every, rows, trace_at, out
_SIGNATURE = flat_signature(_F1, _I1, _F1, _I1, (_STATE, 1), (_STATS, 1), "i8", "i8", "i8",
                            "i8", _I1, _I1)


@expanded
def _trace_address(trace_at, k, rows):
    """Address of the trace's array ``k``; 0 for a call that records none. (Expanded, not
    inlined: a compiled callee would be compiled once per literal ``k``.)"""
    return trace_at[k] if rows > 0 else 0


@expanded
def _trace_views(trace_at, rows, n, m, fb, ib):
    """The :data:`controllers.loop.Trace` at the addresses ``trace_at`` (views, no copy)."""
    F = fb  # dtype markers of pointer_at: float64, int64
    I = ib
    return Trace(
        pointer_view(pointer_at(_trace_address(trace_at, 0, rows), F), (rows,)),
        pointer_view(pointer_at(_trace_address(trace_at, 1, rows), I), (rows,)),
        pointer_view(pointer_at(_trace_address(trace_at, 2, rows), F), (rows,)),
        pointer_view(pointer_at(_trace_address(trace_at, 3, rows), F), (rows, n)),
        pointer_view(pointer_at(_trace_address(trace_at, 4, rows), F), (rows, n)),
        pointer_view(pointer_at(_trace_address(trace_at, 5, rows), F), (rows, n)),
        pointer_view(pointer_at(_trace_address(trace_at, 6, rows), F), (rows, n)),
        pointer_view(pointer_at(_trace_address(trace_at, 7, rows), F), (rows, m)),
        pointer_view(pointer_at(_trace_address(trace_at, 8, rows), F), (rows, m)),
        pointer_view(pointer_at(_trace_address(trace_at, 9, rows), F), (rows, m)),
        pointer_view(pointer_at(_trace_address(trace_at, 10, rows), F), (rows, m)),
        pointer_view(pointer_at(_trace_address(trace_at, 11, rows), F), (rows, n)),
        pointer_view(pointer_at(_trace_address(trace_at, 12, rows), I), (rows, m)))


@kernel
def prime_row(fb, ib, cf, ci, switching_arr):
    """The controller's view of a freshly reset state without stepping: q, q̇, q_d, q̇_d
    and V (13) with the plant's mass matrix into ``acc[3]``, as the first period sees them
    (the first observation of an environment). Returns ``False``, and computes nothing,
    if the switching state is in a transition (a reset's is in free motion).

    Only what V (13) needs, computed as the law computes it (the paper coordinates and the
    LU factors of Jq, q_d, q̃ = q - q_d, s = q̇ - q̇_d + γ2 q̃ [MB08, (12), (13)]), not the
    law: the first period recomputes everything from the state. q_d is the free and
    constrained phases' (:func:`controllers.law.desired_outside_transitions`): the
    transitions' trajectories are not compiled into this kernel."""
    plant, walls, theta, dtheta, scalars, step_work, report = unpack(fb, ib)
    (ctrl_model, ref, R, c, ctrl_params, ctrl_work, ctrl_model_work, ctrl_M, ctrl_L, ctrl_G,
     u_expert, _u_apply, _u_external, _u_expert_mean, _impulse_sum, acc, v_scratch,
     _env_scalars, _impulse_t_sum) = unpack_controller(cf, ci)
    n = ctrl_model.n
    gamma2 = ctrl_params.gamma2
    switching = switching_arr[0]
    if switching.phase != Phase.FREE and switching.phase != Phase.CONSTRAINED:
        return False
    forget_reference(ctrl_work)
    kinematics(ctrl_model, theta, ctrl_model_work)
    paper_coordinates(ctrl_model, ctrl_model_work, theta, dtheta, R, c, ctrl_work.q,
                      ctrl_work.dq, ctrl_work.Jq, ctrl_work.dJq, ctrl_work.Jd)
    lu_factor(ctrl_work.Jq, ctrl_work.LU, ctrl_work.piv, n)
    desired_outside_transitions(ref, R, c, n, scalars[3], switching, ctrl_params, ctrl_work)
    for i in range(n):
        ctrl_work.qt[i] = ctrl_work.q[i] - ctrl_work.qd[i]
        ctrl_work.s[i] = ctrl_work.dq[i] - ctrl_work.dqd[i] + gamma2 * ctrl_work.qt[i]
    kinematics(plant, theta, step_work.mw)
    mass_matrix(plant, step_work.mw, step_work.M)
    acc[3] = plant_lyapunov(ctrl_work, step_work.M, v_scratch, plant.n,
                            ctrl_params.gamma1 * ctrl_params.gamma2)
    return True


@expanded
def _entry_views(fb_ptr, n_fb, ib_ptr, n_ib, cf_ptr, n_cf, ci_ptr, n_ci, st_ptr, n_st,
                 stats_ptr, n_stats, rows, trace_ptr, n_trace, out_ptr, n_out):
    """The views of an entry's flattened arguments: ``(fb, ib, cf, ci, switching_arr,
    stats, trace, out)``."""
    fb = pointer_view(fb_ptr, (n_fb,))
    ib = pointer_view(ib_ptr, (n_ib,))
    return (fb, ib, pointer_view(cf_ptr, (n_cf,)), pointer_view(ci_ptr, (n_ci,)),
            pointer_view(st_ptr, (n_st,)), pointer_view(stats_ptr, (n_stats,)),
            _trace_views(pointer_view(trace_ptr, (n_trace,)), rows, ib[0], ib[1], fb, ib),
            pointer_view(out_ptr, (n_out,)))


# The C functions call closed_loop_steps themselves rather than through a shared
# expanded wrapper: numba's IR inlining of the whole loop into a one-line function cost
# 3.3 s of a cold compile (measured: the loop's own compile 23.6 -> 20.3 s of CPU).
# Each law has three: for two-link and for three-link arms, where the number of links is a
# constant that LLVM propagates into every inlined kernel (their loops over the links
# unrolled: the two-link closed loop about 2x faster, bitwise the same), and one for any
# arm (ib[0]). A process compiles only those it uses; the default path (the paper's
# two-link arm) one.
def _closed_loop_c(fb_ptr, n_fb, ib_ptr, n_ib, cf_ptr, n_cf, ci_ptr, n_ci, st_ptr, n_st,
                   stats_ptr, n_stats, mode, n_sub, every, rows, trace_ptr, n_trace,
                   out_ptr, n_out):
    fb, ib, cf, ci, switching_arr, stats, trace, out = _entry_views(
        fb_ptr, n_fb, ib_ptr, n_ib, cf_ptr, n_cf, ci_ptr, n_ci, st_ptr, n_st, stats_ptr,
        n_stats, rows, trace_ptr, n_trace, out_ptr, n_out)
    status, out[0], out[1] = closed_loop_steps(fb, ib, cf, ci, switching_arr, stats, mode,
                                               n_sub, every, trace, no_baseline, ib[0])
    return status


def _closed_loop_two_link_c(fb_ptr, n_fb, ib_ptr, n_ib, cf_ptr, n_cf, ci_ptr, n_ci, st_ptr,
                            n_st, stats_ptr, n_stats, mode, n_sub, every, rows, trace_ptr,
                            n_trace, out_ptr, n_out):
    fb, ib, cf, ci, switching_arr, stats, trace, out = _entry_views(
        fb_ptr, n_fb, ib_ptr, n_ib, cf_ptr, n_cf, ci_ptr, n_ci, st_ptr, n_st, stats_ptr,
        n_stats, rows, trace_ptr, n_trace, out_ptr, n_out)
    status, out[0], out[1] = closed_loop_steps(fb, ib, cf, ci, switching_arr, stats, mode,
                                               n_sub, every, trace, no_baseline,
                                               np.int64(2))
    return status


def _closed_loop_three_link_c(fb_ptr, n_fb, ib_ptr, n_ib, cf_ptr, n_cf, ci_ptr, n_ci, st_ptr,
                              n_st, stats_ptr, n_stats, mode, n_sub, every, rows, trace_ptr,
                              n_trace, out_ptr, n_out):
    fb, ib, cf, ci, switching_arr, stats, trace, out = _entry_views(
        fb_ptr, n_fb, ib_ptr, n_ib, cf_ptr, n_cf, ci_ptr, n_ci, st_ptr, n_st, stats_ptr,
        n_stats, rows, trace_ptr, n_trace, out_ptr, n_out)
    status, out[0], out[1] = closed_loop_steps(fb, ib, cf, ci, switching_arr, stats, mode,
                                               n_sub, every, trace, no_baseline,
                                               np.int64(3))
    return status


def _closed_loop_baseline_c(fb_ptr, n_fb, ib_ptr, n_ib, cf_ptr, n_cf, ci_ptr, n_ci, st_ptr,
                            n_st, stats_ptr, n_stats, mode, n_sub, every, rows,
                            trace_ptr, n_trace, out_ptr, n_out):
    fb, ib, cf, ci, switching_arr, stats, trace, out = _entry_views(
        fb_ptr, n_fb, ib_ptr, n_ib, cf_ptr, n_cf, ci_ptr, n_ci, st_ptr, n_st, stats_ptr,
        n_stats, rows, trace_ptr, n_trace, out_ptr, n_out)
    status, out[0], out[1] = closed_loop_steps(fb, ib, cf, ci, switching_arr, stats, mode,
                                               n_sub, every, trace, baseline_torque, ib[0])
    return status


def _closed_loop_baseline_two_link_c(fb_ptr, n_fb, ib_ptr, n_ib, cf_ptr, n_cf, ci_ptr, n_ci,
                                     st_ptr, n_st, stats_ptr, n_stats, mode, n_sub, every,
                                     rows, trace_ptr, n_trace, out_ptr, n_out):
    fb, ib, cf, ci, switching_arr, stats, trace, out = _entry_views(
        fb_ptr, n_fb, ib_ptr, n_ib, cf_ptr, n_cf, ci_ptr, n_ci, st_ptr, n_st, stats_ptr,
        n_stats, rows, trace_ptr, n_trace, out_ptr, n_out)
    status, out[0], out[1] = closed_loop_steps(fb, ib, cf, ci, switching_arr, stats, mode,
                                               n_sub, every, trace, baseline_torque,
                                               np.int64(2))
    return status


def _closed_loop_baseline_three_link_c(fb_ptr, n_fb, ib_ptr, n_ib, cf_ptr, n_cf, ci_ptr,
                                       n_ci, st_ptr, n_st, stats_ptr, n_stats, mode, n_sub,
                                       every, rows, trace_ptr, n_trace, out_ptr, n_out):
    fb, ib, cf, ci, switching_arr, stats, trace, out = _entry_views(
        fb_ptr, n_fb, ib_ptr, n_ib, cf_ptr, n_cf, ci_ptr, n_ci, st_ptr, n_st, stats_ptr,
        n_stats, rows, trace_ptr, n_trace, out_ptr, n_out)
    status, out[0], out[1] = closed_loop_steps(fb, ib, cf, ci, switching_arr, stats, mode,
                                               n_sub, every, trace, baseline_torque,
                                               np.int64(3))
    return status


def _entry(name, body):
    return PointerEntry(name, _SIGNATURE, body, STATUS_LOOP_UNAVAILABLE,
                        options={"_nrt": False})


#: The closed loop with the [MB08] law, for two-link arms (the default path).
CLOSED_LOOP = _entry("complementarity_gym_closed_loop_two_link_v3", _closed_loop_two_link_c)
#: The closed loop with the [MB08] law, for three-link arms, and for arms of any size.
CLOSED_LOOP_THREE_LINK = _entry("complementarity_gym_closed_loop_three_link_v3",
                                _closed_loop_three_link_c)
CLOSED_LOOP_ANY = _entry("complementarity_gym_closed_loop_v3", _closed_loop_c)
#: The closed loop with a baseline law (``ci[3]``), the [MB08] controller in its shadow:
#: for two-link arms, three-link arms, and arms of any size.
CLOSED_LOOP_BASELINE = _entry("complementarity_gym_closed_loop_baseline_two_link_v3",
                              _closed_loop_baseline_two_link_c)
CLOSED_LOOP_BASELINE_THREE_LINK = _entry(
    "complementarity_gym_closed_loop_baseline_three_link_v3",
    _closed_loop_baseline_three_link_c)
CLOSED_LOOP_BASELINE_ANY = _entry("complementarity_gym_closed_loop_baseline_v3",
                                  _closed_loop_baseline_c)
_call_mb08 = CLOSED_LOOP.caller
_call_mb08_three = CLOSED_LOOP_THREE_LINK.caller
_call_mb08_any = CLOSED_LOOP_ANY.caller
_call_baseline = CLOSED_LOOP_BASELINE.caller
_call_baseline_three = CLOSED_LOOP_BASELINE_THREE_LINK.caller
_call_baseline_any = CLOSED_LOOP_BASELINE_ANY.caller


@inlined
def call_loop(fb, ib, cf, ci, switching_arr, stats, mode, n_sub, every, rows, trace_at, out):
    """One call of the closed loop (module docstring) through the entry of the expert law
    ``ci[3]`` and the arm's size ``ib[0]``. Returns the status (``STEP_OK``, a ``STEP_*``
    or ``STATUS_*`` failure)."""
    n = ib[0]
    if ci[3] == LAW_MB08:
        if n == 2:
            return _call_mb08(fb, ib, cf, ci, switching_arr, stats, mode, n_sub, every, rows,
                              trace_at, out)
        if n == 3:
            return _call_mb08_three(fb, ib, cf, ci, switching_arr, stats, mode, n_sub, every,
                                    rows, trace_at, out)
        return _call_mb08_any(fb, ib, cf, ci, switching_arr, stats, mode, n_sub, every, rows,
                              trace_at, out)
    if n == 2:
        return _call_baseline(fb, ib, cf, ci, switching_arr, stats, mode, n_sub, every, rows,
                              trace_at, out)
    if n == 3:
        return _call_baseline_three(fb, ib, cf, ci, switching_arr, stats, mode, n_sub, every,
                                    rows, trace_at, out)
    return _call_baseline_any(fb, ib, cf, ci, switching_arr, stats, mode, n_sub, every, rows,
                              trace_at, out)


@kernel
def run_loop(fb, ib, cf, ci, switching_arr, stats, mode, n_sub, every, rows, trace_at, out):
    """:func:`call_loop` from Python."""
    return call_loop(fb, ib, cf, ci, switching_arr, stats, mode, n_sub, every, rows, trace_at,
                     out)


def closed_loop_entry(expert: str = "mb08", n: int = 2) -> PointerEntry:
    """The entry of the closed loop for the expert law ``expert`` and an arm of ``n``
    links (the one :func:`call_loop` calls)."""
    if expert == "mb08":
        return {2: CLOSED_LOOP, 3: CLOSED_LOOP_THREE_LINK}.get(n, CLOSED_LOOP_ANY)
    return {2: CLOSED_LOOP_BASELINE, 3: CLOSED_LOOP_BASELINE_THREE_LINK}.get(
        n, CLOSED_LOOP_BASELINE_ANY)


def prepare_closed_loop(expert: str = "mb08", n: int = 2) -> None:
    """On a cold cache, start the background compile of the law's half of the closed loop
    (:func:`compile_law_half`), first in the background compiler's queue: the closed
    loop's front ends call this before anything else, and :func:`load_closed_loop` then
    compiles the plant's half meanwhile. Nothing when the closed loop is loaded or cached,
    or background compiles are off."""
    entry = closed_loop_entry(expert, n)
    if entry.loaded or _LAW_HALF.started or not BackgroundCompile.enabled():
        return
    if not entry.is_cached():
        _LAW_HALF.start()


def load_closed_loop(expert: str = "mb08", n: int = 2) -> None:
    """Compile (or load from numba's cache) the closed loop of ``expert`` for an arm of
    ``n`` links (:func:`closed_loop_entry`) and publish it to
    the compiled code of this process, saying on stderr when this compiles (a cold cache).
    Idempotent. After :func:`prepare_closed_loop` on a cold cache, this process first
    compiles the callees of the plant's half while the background process compiles those
    of the law's half, waits for it, and then compiles the closed loop itself, which finds
    both halves compiled. Then loads the step's LCP fallbacks
    (:func:`sim.lcp.load_lcp_entries`; on a cold cache they were compiled meanwhile in the
    background process, :func:`sim.lcp.prepare_lcp_entries`)."""
    from sim.jit import compile_notice

    entry = closed_loop_entry(expert, n)
    if not entry.loaded:
        what = "the closed loop (controller + plant)" if expert == "mb08" else \
            "the closed loop with the baseline controllers"
        with compile_notice(entry, what):
            if _LAW_HALF.running:
                compile_plant_half()
            _LAW_HALF.wait("the controller's half of the closed loop")
            entry.load()
    load_lcp_entries()


# -- the closed loop's compile, split between two processes ------------------------------
# On a cold cache about half of the closed loop's compile is that of its compiled callees
# (measured: control_law 9.6 s, mj_step 7.0 s, apply_events 4.3 s of a 46 s compile):
# the law's are compiled by a background process (compile_law_half) while this process
# compiles the plant's (compile_plant_half); the closed loop's own compile then finds
# both compiled. These two functions are only typed (sim.jit.compile_callees), never
# compiled: each calls one half of closed_loop_steps with the loop's argument types.

def _law_half(fb, ib, cf, ci, switching_arr, stats):
    plant, walls, theta, dtheta, scalars, step_work, report = unpack(fb, ib)
    (ctrl_model, ref, R, c, ctrl_params, ctrl_work, ctrl_model_work, ctrl_M, ctrl_L, ctrl_G,
     u_expert, _u_apply, _u_external, _u_expert_mean, _impulse_sum, _acc, _v_scratch,
     _env_scalars, _impulse_t_sum) = unpack_controller(cf, ci)
    control_substep(ctrl_model, ref, R, c, ctrl_params, scalars[1], scalars[3], theta,
                    dtheta, switching_arr[0], stats, ctrl_work, ctrl_model_work, ctrl_M,
                    ctrl_L, ctrl_G, report, u_expert)


def _plant_half(fb, ib, cf, ci, switching_arr, stats):
    plant, walls, theta, dtheta, scalars, step_work, report = unpack(fb, ib)
    (ctrl_model, ref, R, c, ctrl_params, ctrl_work, ctrl_model_work, ctrl_M, ctrl_L, ctrl_G,
     u_expert, u_apply, _u_external, _u_expert_mean, _impulse_sum, _acc, v_scratch,
     _env_scalars, _impulse_t_sum) = unpack_controller(cf, ci)
    advance_substep(plant, walls, scalars, theta, dtheta, u_apply, step_work, report, ref, R,
                    c, ctrl_params, switching_arr[0], stats, ctrl_work, scalars[0],
                    scalars[0], same_model(plant, ctrl_model))
    plant_lyapunov(ctrl_work, step_work.M, v_scratch, plant.n, scalars[0])


#: The background compile of the law's half (:func:`prepare_closed_loop`).
_LAW_HALF = BackgroundCompile("controllers.entries:compile_law_half", priority=0)


def _half_types():
    f1 = types.Array(types.float64, 1, "C")
    i1 = types.Array(types.int64, 1, "C")
    return (f1, i1, f1, i1, types.Array(_STATE, 1, "C"), types.Array(_STATS, 1, "C"))


def compile_law_half() -> None:
    """Compile the callees of the law's half of the closed loop into numba's cache (the
    background process of :func:`load_closed_loop`)."""
    from sim.jit import compile_callees

    compile_callees(_law_half, _half_types())


def compile_plant_half() -> None:
    """Compile the callees of the plant's half of the closed loop (in this process)."""
    from sim.jit import compile_callees

    compile_callees(_plant_half, _half_types())


def trace_addresses(trace: Trace) -> np.ndarray:
    """The addresses of a trace's arrays, in :data:`controllers.loop.Trace` order (each
    must be C-contiguous; the trace must stay alive during the call)."""
    for name, a in zip(Trace._fields, trace):
        if not a.flags.c_contiguous:
            raise ValueError(f"trace.{name} must be C-contiguous.")
    return np.array([a.ctypes.data for a in trace], dtype=np.int64)
