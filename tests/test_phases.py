"""The phase machine of the switching controller [MB08, (8), (10)] on its own.

:func:`controllers.phases.next_phase` is a pure function of (phase, event bits,
walls_remain); here it is driven by synthetic event streams (no plant, no law): the
single-wall cycle Ω_2k → I_k → Ω_2k+1 → take-off → Ω_2k+2, the corner cycle with two
transitions and two take-offs, the events each phase must ignore, and the priority of a
detachment over a new approach. Hypothesis checks the machine's invariants over every
(phase, event mask). :class:`SwitchingState` is checked to read back what a record holds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.phases import (
    EV_APPROACH,
    EV_DETACH,
    EV_IMPACT,
    EV_SETTLED,
    EV_TAKEOFF_DONE,
    STATE_DTYPE,
    Phase,
    SwitchingState,
    new_state,
    next_phase,
)

F, A, I, C, T = (Phase.FREE, Phase.APPROACH, Phase.IMPACTS, Phase.CONSTRAINED,
                 Phase.TAKEOFF)
ALL_EVENTS = EV_APPROACH | EV_IMPACT | EV_SETTLED | EV_DETACH | EV_TAKEOFF_DONE

#: the events that move each phase (everything else must be ignored there)
TRIGGERS = {F: EV_APPROACH, A: EV_IMPACT, I: EV_SETTLED, C: EV_DETACH | EV_APPROACH,
            T: EV_TAKEOFF_DONE}
#: the phases reachable in one step from each phase
SUCCESSORS = {F: {A}, A: {I}, I: {C}, C: {T, A}, T: {C, F}}

# fixed, reproducible hypothesis runs that leave no example database behind
PROPERTY = settings(max_examples=400, derandomize=True, database=None, deadline=None)


def step(phase: Phase, events: int, walls_remain: bool = False) -> Phase:
    out = next_phase(int(phase), int(events), bool(walls_remain))
    return Phase(int(out))  # raises ValueError if not a Phase


def drive(stream, start: Phase = F) -> list[Phase]:
    """Phases visited along ``stream`` of ``(events, walls_remain)``, ``start`` included."""
    phases = [start]
    for events, remain in stream:
        phases.append(step(phases[-1], events, remain))
    return phases


def runs(phases) -> list[Phase]:
    """Run-length compression: consecutive repeats removed."""
    return [p for k, p in enumerate(phases) if k == 0 or p != phases[k - 1]]


# ----------------------------------------------------------------------------------------
# synthetic event streams
# ----------------------------------------------------------------------------------------
def test_single_wall_cycle():
    """Ω_2k → I_k = [tau0, t0) ∪ [t0, t_f] → Ω_2k+1 = [t_f, t_d] → take-off → free. Quiet
    steps and repeated impacts (the accumulation) keep the phase."""
    stream = [(0, False), (EV_APPROACH, False), (0, False), (EV_IMPACT, False),
              (EV_IMPACT, False), (0, False), (EV_IMPACT, False), (EV_SETTLED, False),
              (0, False), (EV_DETACH, False), (0, False), (EV_TAKEOFF_DONE, False),
              (0, False)]
    phases = drive(stream)
    assert phases == [F, F, A, A, I, I, I, I, C, C, T, T, F, F]
    assert runs(phases) == [F, A, I, C, T, F]


def test_corner_cycle():
    """Floor, then the corner (a second transition from a constrained phase), then the
    take-off from the floor with the wall kept (back to CONSTRAINED), then from the wall."""
    stream = [(EV_APPROACH, False), (EV_IMPACT, False), (EV_SETTLED, False), (0, False),
              (EV_APPROACH, False),  # the new wall is approached from Ω on the floor
              (EV_IMPACT, False), (EV_SETTLED, False), (0, False),
              (EV_DETACH, True), (EV_TAKEOFF_DONE, True),  # the wall remains
              (0, False), (EV_DETACH, False), (EV_TAKEOFF_DONE, False)]
    phases = drive(stream)
    assert runs(phases) == [F, A, I, C, A, I, C, T, C, T, F]


@pytest.mark.parametrize("phase, events", [
    (F, EV_IMPACT), (F, EV_SETTLED), (F, EV_DETACH), (F, EV_TAKEOFF_DONE),
    (A, EV_SETTLED), (A, EV_APPROACH), (A, EV_DETACH), (A, EV_TAKEOFF_DONE),
    (I, EV_IMPACT), (I, EV_APPROACH), (I, EV_DETACH), (I, EV_TAKEOFF_DONE),
    (C, EV_IMPACT), (C, EV_SETTLED), (C, EV_TAKEOFF_DONE),
    (T, EV_APPROACH), (T, EV_IMPACT), (T, EV_SETTLED), (T, EV_DETACH),
    (F, ALL_EVENTS & ~EV_APPROACH), (I, EV_IMPACT | EV_DETACH | EV_APPROACH),
])
@pytest.mark.parametrize("walls_remain", [False, True])
def test_events_ignored_in_phase(phase, events, walls_remain):
    assert step(phase, events, walls_remain) == phase


@pytest.mark.parametrize("walls_remain", [False, True])
def test_detach_has_priority_over_approach_in_constrained(walls_remain):
    assert step(C, EV_DETACH | EV_APPROACH, walls_remain) == T
    assert step(C, EV_APPROACH, walls_remain) == A


def test_takeoff_end_depends_on_remaining_walls():
    assert step(T, EV_TAKEOFF_DONE, walls_remain=True) == C
    assert step(T, EV_TAKEOFF_DONE, walls_remain=False) == F


def test_one_transition_per_step():
    """With every event raised at once the machine still moves by one phase only."""
    assert [step(p, ALL_EVENTS) for p in (F, A, I, C)] == [A, I, C, T]


# ----------------------------------------------------------------------------------------
# invariants over all phases and event masks
# ----------------------------------------------------------------------------------------
@PROPERTY
@given(phase=st.sampled_from(list(Phase)), events=st.integers(0, 2 * ALL_EVENTS + 1),
       walls_remain=st.booleans())
def test_result_is_a_valid_successor(phase, events, walls_remain):
    new = step(phase, events, walls_remain)  # a valid Phase, or ValueError
    assert new == phase or new in SUCCESSORS[phase]
    # only the phase's own triggers (bits of EV_*) can move it
    if events & TRIGGERS[phase] == 0:
        assert new == phase
    # walls_remain only matters at the end of a take-off
    if phase != T:
        assert step(phase, events, not walls_remain) == new


@PROPERTY
@given(phase=st.sampled_from(list(Phase)), walls_remain=st.booleans())
def test_no_event_no_change(phase, walls_remain):
    assert step(phase, 0, walls_remain) == phase


# ----------------------------------------------------------------------------------------
# SwitchingState <-> record
# ----------------------------------------------------------------------------------------
def _bits(walls) -> int:
    return sum(1 << i for i in walls)


def _to_record(s: SwitchingState) -> np.ndarray:
    """The inverse of :meth:`SwitchingState.from_record` on the fields it reads."""
    rec = new_state()
    r = rec[0]
    r["phase"], r["cycle"] = int(s.phase), s.cycle
    r["active"], r["target"], r["release"] = _bits(s.active), _bits(s.target), _bits(s.release)
    for f in ("tau0", "tau1", "t0", "t_f", "t_d", "V_tau0", "depth"):
        r[f] = getattr(s, f)
    return rec


def test_fresh_record_reads_as_initial_state():
    s = SwitchingState.from_record(new_state(), m=2)
    assert s.phase is Phase.FREE and s.cycle == -1
    assert s.active == s.target == s.release == ()
    assert all(math.isnan(getattr(s, f)) for f in ("tau0", "tau1", "t0", "t_f", "t_d",
                                                    "V_tau0", "depth"))


def test_from_record_known_values():
    rec = new_state()
    r = rec[0]
    r["phase"], r["cycle"] = int(Phase.CONSTRAINED), 3
    r["active"], r["target"], r["release"] = 0b11, 0b10, 0b01
    r["tau0"], r["tau1"], r["t0"], r["t_f"], r["t_d"] = 35.32, 35.67, 35.45, 36.08, 37.07
    r["V_tau0"], r["depth"] = 9.7e-9, 0.05
    s = SwitchingState.from_record(rec, m=2)
    assert isinstance(s.phase, Phase) and s.phase is Phase.CONSTRAINED
    assert (s.cycle, s.active, s.target, s.release) == (3, (0, 1), (1,), (0,))
    assert (s.tau0, s.tau1, s.t0, s.t_f, s.t_d) == (35.32, 35.67, 35.45, 36.08, 37.07)
    assert (s.V_tau0, s.depth) == (9.7e-9, 0.05)
    assert rec.dtype == STATE_DTYPE


finite = st.floats(-1e6, 1e6, allow_nan=False)


@PROPERTY
@given(data=st.data(), m=st.integers(0, 2), phase=st.sampled_from(list(Phase)),
       cycle=st.integers(-1, 10**6),
       times=st.lists(st.one_of(finite, st.just(math.nan)), min_size=7, max_size=7))
def test_from_record_round_trip(data, m, phase, cycle, times):
    walls = st.sets(st.integers(0, m - 1)) if m > 0 else st.just(set())
    active, target, release = (tuple(sorted(data.draw(walls))) for _ in range(3))
    s = SwitchingState(phase, cycle, active, target, release, *times)
    back = SwitchingState.from_record(_to_record(s), m)
    # NaN != NaN: compare the records' bytes and the non-float fields
    assert (back.phase, back.cycle, back.active, back.target, back.release) == \
        (phase, cycle, active, target, release)
    np.testing.assert_array_equal(
        [getattr(back, f) for f in ("tau0", "tau1", "t0", "t_f", "t_d", "V_tau0", "depth")],
        times)
    assert _to_record(back).tobytes() == _to_record(s).tobytes()
