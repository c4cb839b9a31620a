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
    assert SMALL_GENERAL_ENTRY.loaded and LEMKE_ENTRY.loaded
    s.reset([0.0, 0.0], [0.0, -1.0])
    s.step(np.zeros(2))
    assert int(np.count_nonzero(s.report.active)) == 3
    assert np.allclose(s.dtheta, 0.0, atol=1e-12)
