"""Model mismatch in the closed loop: the plant simulates the true model, the controller
computes from its nominal one; a payload modelled as a tip mass; the matched case is
bitwise the runs before the split; transitions end under heavy payloads."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from controllers.closed_loop import TrackingController, run_closed_loop
from controllers.scenarios import get_scenario, run_scenario
from sim import ArmConfig, Model, Wall
from sim.errors import ConfigError

GOLDEN = Path(__file__).parent / "data" / "golden_closed_loop.json"


@pytest.mark.parametrize("arm", [ArmConfig.two_link(), ArmConfig.three_link()])
@pytest.mark.parametrize("mass", [0.0, 0.3, 1.7])
def test_tip_mass_adds_point_mass_terms(arm, mass):
    """M gains mass J^T J and G gains mass g J^T e_y (a point mass at the end effector)."""
    heavy = Model(arm.with_tip_mass(mass))
    base = Model(arm)
    rng = np.random.default_rng(1)
    for _ in range(5):
        th = rng.uniform(-2.5, 2.5, arm.n)
        J = base.jacobian(th)
        np.testing.assert_allclose(heavy.M(th), base.M(th) + mass * J.T @ J, atol=1e-12)
        np.testing.assert_allclose(heavy.G(th), base.G(th) + mass * arm.g * J.T @ [0, 1],
                                   atol=1e-12)


def test_tip_mass_refuses_bad_values():
    with pytest.raises(ConfigError, match="tip mass must be a finite number >= 0"):
        ArmConfig.two_link().with_tip_mass(-1.0)
    with pytest.raises(ConfigError, match="tip mass"):
        ArmConfig.two_link().with_tip_mass(math.nan)


def pairwise_sum(values) -> float:
    """The sum of ``values`` in the order of numpy's pairwise summation of a contiguous
    float64 array: runs of 8 or more values of at most 128 go into 8 interleaved partial
    sums, added as ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7)), then the tail one by
    one; longer runs are split in two halves at a multiple of 8 below the middle; shorter
    ones are added one by one.

    The golden file's ``V_sum`` is ``np.sum(V)`` of the numpy that wrote it, and the
    installed numpy's own ``np.sum`` can differ from it in the last bit (numpy 2.2 against
    2.3; numpy 1.24 on the floor scenario: ``...b26p+8`` for ``...b24p+8``) since its
    vectorised loops add in another order. The same order in plain Python makes the test
    compare V bitwise, whatever numpy is installed (it gives ``np.sum`` of numpy 2.4
    exactly, on these arrays and on random ones of every length up to 300)."""
    values = [float(v) for v in values]

    def add(lo: int, hi: int) -> float:
        n = hi - lo
        if n < 8:
            total = -0.0
            for v in values[lo:hi]:
                total += v
            return total
        if n <= 128:
            r = values[lo:lo + 8]
            i = lo + 8
            while i + 8 <= hi:
                for j in range(8):
                    r[j] += values[i + j]
                i += 8
            total = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
            for v in values[i:hi]:
                total += v
            return total
        half = n // 2
        half -= half % 8
        return add(lo, lo + half) + add(lo + half, hi)

    return add(0, len(values))


def test_matched_runs_are_bitwise_the_golden_file():
    """The golden file was written by the closed loop before the plant/controller split
    (commit 31900f9): the matched case must stay bitwise identical. V is compared through
    its sum in a fixed order (:func:`pairwise_sum`), not through the installed numpy's."""
    golden = json.loads(GOLDEN.read_text())
    for name, ref in golden.items():
        res = run_scenario(name, cycles=1)
        assert [float(x).hex() for x in res.trace.theta[-1]] == ref["theta_last"], name
        assert pairwise_sum(res.trace.V).hex() == ref["V_sum"], name
        assert [c["lambda_I"] for c in res.cycle_table()] == ref["lam"]
        assert [c["n_impacts"] for c in res.cycle_table()] == ref["n"]


def _floor():
    sc = get_scenario("floor")
    return sc, TrackingController(sc.arm, sc.walls, sc.reference, sc.controller)


def test_plant_equal_to_model_is_the_matched_run():
    sc, ctl = _floor()
    a = run_closed_loop(ctl, sc.sim, sc.theta0, duration=2.0)
    b = run_closed_loop(ctl, sc.sim, sc.theta0, duration=2.0, plant_arm=ArmConfig.two_link(),
                        plant_walls=sc.walls)
    assert np.array_equal(a.trace.theta, b.trace.theta)


def test_check_plant_refuses_other_geometry():
    sc, ctl = _floor()
    with pytest.raises(ConfigError, match="link lengths"):
        run_closed_loop(ctl, sc.sim, sc.theta0, duration=0.1,
                        plant_arm=ArmConfig.two_link(lengths=(0.5, 0.6)))
    # other offsets and normals are a geometric mismatch (issue 31, tests/test_geometry.py);
    # the number of walls must still be the controller's
    with pytest.raises(ConfigError, match="one plant wall per controller wall"):
        run_closed_loop(ctl, sc.sim, sc.theta0, duration=0.1,
                        plant_walls=(Wall.floor(y=0.01), Wall.x_max(0.7)))


def test_restitution_may_differ():
    sc, ctl = _floor()
    res = run_closed_loop(ctl, sc.sim, sc.theta0, duration=6.5,
                          plant_walls=(Wall.floor(e=0.9),))
    n_true = res.cycle_table()[0]["n_impacts"]
    ref = run_closed_loop(ctl, sc.sim, sc.theta0, duration=6.5)
    # a more elastic floor bounces more: more impacts in the accumulation
    assert n_true > ref.cycle_table()[0]["n_impacts"]


@pytest.mark.parametrize("name", ["floor", "corner"])
@pytest.mark.parametrize("payload", [0.5, 1.0])
def test_every_transition_ends_under_payload(name, payload):
    """A heavy plant sags onto the wall before tau0: the contact that begins without an
    impact is t0 (no deadlock in the approach phase), every transition reaches t_f, and
    the cost exceeds the matched one."""
    sc = get_scenario(name)
    ctl = TrackingController(sc.arm, sc.walls, sc.reference, sc.controller)
    th0 = sc.theta0 if sc.theta0 is not None else ctl.initial_state_on_reference(sc.offset)
    plant = sc.arm.with_tip_mass(payload * sc.arm.masses[-1])
    res = run_closed_loop(ctl, sc.sim, th0, duration=2 * sc.reference.period + 0.2,
                          plant_arm=plant)
    rows = [res._row_dict(r) for r in res.transitions]
    assert len(rows) >= 2
    assert all(r["t_f"] is not None for r in rows), rows
    # one transition per wall and cycle, as in the matched run: no spurious release
    matched = run_closed_loop(ctl, sc.sim, th0, duration=2 * sc.reference.period + 0.2)
    assert len(rows) == len(matched.transitions)
    assert np.sum(res.trace.V) > 2.0 * np.sum(matched.trace.V)
    by_contact = [r for r in rows if r["t0_by_contact"]]
    assert by_contact, "the sagging arm should start some transition in contact"
    for r in by_contact:
        assert r["n_impacts"] == 0 and r["t0"] >= r["tau0"]
