"""sim.entries: compiled functions called through a pointer (the step's LCP fallbacks)."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit, types

from sim.entries import PointerEntry, flat_signature, pointer_view


def _write_entry(x_ptr, n, k):
    x = pointer_view(x_ptr, (n,))
    for i in range(n):
        x[i] = k + i
    return n


ENTRY = PointerEntry("complementarity_gym_test_entry_v1",
                     flat_signature((types.float64, 1), "i8"), _write_entry, -5)
_call = ENTRY.caller


@njit
def _use(x, k):
    return _call(x, k)


def test_unloaded_entry_answers_its_unavailable_status_then_runs_once_loaded():
    x = np.zeros(3)
    if not ENTRY.loaded:
        assert _use(x, np.int64(4)) == -5
        assert np.all(x == 0.0)
    ENTRY.load()
    assert ENTRY.loaded and ENTRY.load() == ENTRY.load()
    assert _use(x, np.int64(4)) == 3
    assert x.tolist() == [4.0, 5.0, 6.0]


def test_arguments_must_flatten_to_the_signature():
    @njit
    def wrong(x):
        return _call(x, x)

    with pytest.raises(Exception, match="flatten to"):
        wrong(np.zeros(2))


def test_the_simulator_loads_the_lcp_fallbacks_and_uses_them():
    """A point mass in a three-wall corner needs the general small LCP (m = 3); the
    step is certified through the pointer."""
    from sim import PointMassConfig, SimConfig, Simulator, Wall
    from sim.lcp import LEMKE_ENTRY, SMALL_GENERAL_ENTRY

    walls = [Wall.floor(e=0.0), Wall(normal=(1.0, 1.0), offset=0.0, e=0.0),
             Wall(normal=(-1.0, 1.0), offset=0.0, e=0.0)]
    s = Simulator(PointMassConfig(), walls, SimConfig(h=1e-3))
    s.reset([0.0, 0.0], [0.0, -1.0])
    s.step(np.zeros(2))            # on a cold cache they compiled in the background
    assert SMALL_GENERAL_ENTRY.loaded and LEMKE_ENTRY.loaded
    assert int(np.count_nonzero(s.report.active)) == 3
    assert np.allclose(s.dtheta, 0.0, atol=1e-12)


def test_closed_loop_trace_must_be_c_contiguous_arrays():
    from controllers.entries import trace_addresses
    from controllers.loop import new_trace

    tr = new_trace(4, 2, 1)
    at = trace_addresses(tr)
    assert at.dtype == np.int64 and at.shape == (len(tr),)
    assert at[0] == tr.t.ctypes.data and at[3] == tr.theta.ctypes.data
    bad = tr._replace(theta=np.zeros((2, 8))[:, ::4])
    with pytest.raises(ValueError, match="trace.theta must be C-contiguous"):
        trace_addresses(bad)


def test_closed_loop_batch_advance_in_periods_equals_one_long_call():
    """advance() runs the compiled closed loop: 30 periods of n_sub = 10 steps end at the
    same bits as one call of 300 steps from the same state (the loop keeps no state
    outside the packed buffers), and a bad step count is refused."""
    from controllers.closed_loop import TrackingController
    from controllers.scenarios import get_scenario
    from controllers.stepper import ClosedLoopBatch
    from sim.errors import ConfigError

    sc = get_scenario("floor")
    ctl = TrackingController(sc.arm, sc.walls, sc.reference, sc.controller)
    a = ClosedLoopBatch(ctl, sc.sim, n_sub=10)
    b = ClosedLoopBatch(ctl, sc.sim, n_sub=10)
    theta0 = ctl.initial_state_on_reference()
    for loop in (a, b):
        loop.reset(0, theta0)
    with pytest.raises(ConfigError, match="n_steps must be an integer >= 0"):
        a.advance(0, -1)
    for _ in range(30):
        assert a.advance(0) == 0, a.failure_text(0)
    assert b.advance(0, 300) == 0
    assert int(b.done[0]) == 300
    np.testing.assert_array_equal(a.theta[0], b.theta[0])
    np.testing.assert_array_equal(a.dtheta[0], b.dtheta[0])
    assert a.t[0] == b.t[0] and a.t[0] > 0.0


def test_lcp_fallbacks_compile_in_a_background_process_on_a_cold_cache(cold_python):
    """prepare_lcp_entries() on an empty numba cache returns at once and leaves the
    compile to a child process; load_lcp_entries() waits for it and then loads the cached
    code (no compile in the parent); a later process finds them cached."""
    code = (
        "import json, time\n"
        "from sim.lcp import (LEMKE_ENTRY, SMALL_GENERAL_ENTRY, lcp_entries_loaded,\n"
        "                     lcp_entries_pending, load_lcp_entries, prepare_lcp_entries)\n"
        "t = time.perf_counter(); now = prepare_lcp_entries(); dt = time.perf_counter() - t\n"
        "pending = lcp_entries_pending()\n"
        "load_lcp_entries()\n"
        "print(json.dumps({'now': now, 'dt': dt, 'pending': pending,\n"
        "                  'loaded': lcp_entries_loaded(),\n"
        "                  'compiled_here': [SMALL_GENERAL_ENTRY.compiled_here,\n"
        "                                    LEMKE_ENTRY.compiled_here]}))\n")
    cold = cold_python(code)
    assert cold["now"] is False and cold["pending"] is True and cold["dt"] < 5.0
    assert cold["loaded"] is True and cold["compiled_here"] == [False, False]
    warm = cold_python(code)
    assert warm["now"] is True and warm["pending"] is False
    assert warm["compiled_here"] == [False, False]
