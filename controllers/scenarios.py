"""Named scenarios: an arm, walls, a circular target, gains and a time step.

* ``floor`` — [MB08, §8]: the two-link arm, the floor y >= 0, the circle centred at
  (0.65, 0) with radius 0.1 m and period 10 s (upper half free, lower half on the floor),
  e = 0.7, gamma1 = 8, gamma2 = 7, phi = 100, psi = 0.01, h = 1e-4, gravity on, from
  theta(0) = (0.9, -1.6) (the authors' initial state).
* ``corner`` — the two-link arm, the floor and a side wall x <= 0.7 (the authors' second
  example's walls), and a circle that leaves the domain across the floor, then across the
  wall: free → floor → floor and wall (the corner) → wall alone → free, every cycle.
* ``corner3`` — the same walls and circle for a three-link arm holding the end-effector
  orientation phi = -pi/4 (the third paper coordinate).
* ``floor_elbow`` — issue 32: the three-link arm and the floor under two points, the tip
  and the elbow (the joint before the last link); a circle at (0.6, -0.03) and a last
  link whose orientation swings with it, so that the index set grows one
  constraint at a time (tip, then tip and elbow: m = 2 constraints on two links, one
  free coordinate) and shrinks the same way.

Design constants not printed in the paper (delta, descent = tau1 - tau0 - delta, beta, C1,
C2, K_f, epsilon, depth bounds, settle time, blend time) are our choices, listed in
:class:`controllers.config.ControllerConfig`; they are the same in all three scenarios.
"""

from __future__ import annotations

import difflib
import math
import warnings
from dataclasses import dataclass, replace

import numpy as np

from controllers.baselines import AdaptiveConfig
from controllers.config import CircleReference, ControllerConfig
from controllers.coordinates import split_points
from sim.config import ArmConfig, SimConfig, Wall
from sim.errors import ConfigError


@dataclass(frozen=True)
class Scenario:
    """A complete closed-loop task.

    ``theta0``: initial joint angles [rad]; ``None`` starts at rest at X^nc(0) + ``offset``.
    ``walls`` are stored one wall per constraint (:func:`controllers.coordinates.
    split_points`: a wall on the tip and the elbow becomes ``floor@tip`` and
    ``floor@elbow``), the rows of the controller and of the plant. ``adaptive``: the
    :class:`controllers.baselines.AdaptiveConfig` of ``expert="mb08_adaptive"`` on this
    task (``None``: that class's defaults), used by the envs (:meth:`expert_config`).
    """

    name: str
    description: str
    arm: ArmConfig
    walls: tuple[Wall, ...]
    reference: CircleReference
    controller: ControllerConfig
    sim: SimConfig
    theta0: tuple[float, ...] | None = None
    offset: tuple[float, float] = (0.0, 0.0)
    cycles: int = 20
    adaptive: AdaptiveConfig | None = None

    def __post_init__(self):
        # one wall per constraint, as the controller and the plant's rows have them
        object.__setattr__(self, "walls", split_points(tuple(self.walls), self.arm.n))

    @property
    def duration(self) -> float:
        """``cycles`` periods, plus the last take-off (epsilon) and 0.1 s, so that the last
        cycle's detachment is observed too [s]."""
        return self.cycles * self.reference.period + self.controller.epsilon + 0.1

    def expert_config(self, expert: str):
        """The config of ``expert`` on this task: ``adaptive`` for ``"mb08_adaptive"``,
        ``None`` (the expert's defaults) otherwise."""
        return self.adaptive if expert == "mb08_adaptive" else None

    def with_h(self, h: float) -> Scenario:
        return replace(self, sim=replace(self.sim, h=h))


_GAINS = ControllerConfig(gamma1=8.0, gamma2=7.0, phi=100.0, psi=0.01)

SCENARIOS: dict[str, Scenario] = {
    "floor": Scenario(
        name="floor",
        description="[MB08 §8] two-link arm, floor y >= 0, circle (0.65, 0) r = 0.1 m, T = 10 s",
        arm=ArmConfig.two_link(),
        walls=(Wall.floor(e=0.7),),
        reference=CircleReference(center=(0.65, 0.0), radius=0.1, period=10.0),
        controller=_GAINS,
        sim=SimConfig(h=1e-4),
        theta0=(0.9, -1.6),
    ),
    "corner": Scenario(
        name="corner",
        description="two-link arm, floor y >= 0 and wall x <= 0.7, circle (0.66, 0.04) "
                    "r = 0.15 m, T = 10 s: floor, corner, wall, free",
        arm=ArmConfig.two_link(),
        walls=(Wall.floor(e=0.7), Wall.x_max(0.7, e=0.7, name="wall")),
        reference=CircleReference(center=(0.66, 0.04), radius=0.15, period=10.0,
                                  start_angle=math.pi / 2),
        controller=_GAINS,
        sim=SimConfig(h=1e-4),
        offset=(-0.02, 0.03),
    ),
}


# corner3: the corner task for a three-link arm holding the orientation phi = -pi/4
SCENARIOS["corner3"] = replace(
    SCENARIOS["corner"],
    name="corner3",
    description="three-link arm, floor y >= 0 and wall x <= 0.7, circle (0.66, 0.04) "
                "r = 0.15 m, orientation phi = -pi/4, T = 10 s",
    arm=ArmConfig.three_link(),
    reference=replace(SCENARIOS["corner"].reference, extra=(-math.pi / 4,)),
)


# floor_elbow (issue 32): two constraints on two links. The three-link arm's tip tracks a
# circle whose centre is 3 cm below the floor (on the floor 60 % of the period) while the
# last link's orientation swings with it, phi^nc = -0.2353 + 0.1537 sin(a(t) + 0.426):
# from the top of the circle, the tip lands (t = 2.01 s), then the elbow (the joint
# before the last link) comes down (3.53 s), the last link slides flat along the floor
# with both points pushing, the elbow lifts (7.18 s) and then the tip (7.99 s).
# q = (gap of the tip, gap of the elbow, x of the tip). The swing was solved for these
# crossings and a reference of the elbow 4 cm below the floor at its deepest: an elbow
# transition lasts about 1.6 s (its impacts make the tip bounce too), so its window must
# be longer than the tip's transition plus that (docs/multipoint.md). grid_slack: a step
# that starts within 1e-9 s of tau0 + delta (on the time grid) is on the cubic of (14),
# not on the deceleration (ControllerConfig.grid_slack; the §8 scenarios keep 0, pinned by
# the golden files). adaptive: the leakage of AdaptiveConfig (0.1, chosen on the training
# seeds 0-7): without it the estimates drift away from the nominal model in directions
# that free motion does not excite, and the elbow's transition stalls (docs/multipoint.md).
SCENARIOS["floor_elbow"] = Scenario(
    name="floor_elbow",
    description="three-link arm, floor y >= 0 under the tip and the elbow, circle (0.6, "
                "-0.03) r = 0.1 m, orientation -0.2353 + 0.1537 sin(a + 0.426), "
                "T = 10 s: tip, tip and elbow, tip, free",
    arm=ArmConfig.three_link(),
    # split into one wall per point (floor@tip, floor@elbow) by Scenario, as the
    # controller does, so that the envs' per-wall tables have a row per constraint
    walls=(Wall.floor(e=0.7, points=("tip", "elbow")),),
    reference=CircleReference(center=(0.6, -0.03), radius=0.1, period=10.0,
                              start_angle=math.pi / 2, extra=(-0.2353,),
                              orientation_amplitude=0.1537, orientation_phase=0.426),
    controller=replace(_GAINS, grid_slack=1e-9),
    sim=SimConfig(h=1e-4),
    offset=(0.0, 0.0),
    adaptive=AdaptiveConfig(leakage=0.1),
)


def get_scenario(name: str) -> Scenario:
    """The preset called ``name`` (suggests the closest name on a typo)."""
    try:
        return SCENARIOS[name]
    except KeyError:
        close = difflib.get_close_matches(str(name), SCENARIOS, n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"unknown scenario {name!r}; choose one of "
                          f"{sorted(SCENARIOS)}.{hint}") from None


def run_scenario(scenario: Scenario | str, *, cycles: int | None = None,
                 h: float | None = None, log_every: int | None = None):
    """Build the controller of ``scenario`` and run it for ``cycles`` periods."""
    from controllers.closed_loop import TrackingController, run_closed_loop

    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    if h is not None:
        sc = sc.with_h(h)
    if cycles is not None:
        if int(cycles) < 1:
            raise ConfigError(f"cycles must be >= 1, got {cycles}.")
        sc = replace(sc, cycles=int(cycles))
    ctl = TrackingController(sc.arm, sc.walls, sc.reference, sc.controller)
    theta0 = sc.theta0 if sc.theta0 is not None else ctl.initial_state_on_reference(sc.offset)
    result = run_closed_loop(ctl, sc.sim, theta0, duration=sc.duration, log_every=log_every)
    warn_unfinished_transitions(result, stacklevel=3)
    return result


def warn_unfinished_transitions(result, *, stacklevel: int = 2) -> int:
    """Warn (``RuntimeWarning``) if the run of ``result`` (a
    :class:`~controllers.closed_loop.ClosedLoopResult`) ended inside a transition: a
    transition that started (tau0) but never reached t_f, so that its lambda[I_k] is
    ``None``. Returns the number of such transitions."""
    rows = result.transitions
    if rows.size == 0:
        return 0
    open_rows = np.flatnonzero(np.isfinite(rows["tau0"]) & ~np.isfinite(rows["t_f"]))
    if open_rows.size:
        k = int(open_rows[0])
        names = [result.wall_names[i] for i in range(len(result.wall_names))
                 if int(rows["walls"][k]) >> i & 1]
        elastic = [w.name or f"wall {i}" for i, w in enumerate(result.controller.walls)
                   if w.e >= 1.0]
        why = (f"with e = 1 on {', '.join(repr(x) for x in elastic)} the accumulation of "
               f"impacts need not end [MB08, Prop. 1]; use e < 1" if elastic else
               "lengthen the run so that it ends outside a transition")
        warnings.warn(
            f"the run ended at t = {result.t_end:.6g} s with {open_rows.size} unfinished "
            f"transition(s): transition {k} onto {names} started at tau0 = "
            f"{float(rows['tau0'][k]):.6g} s and never reached t_f, so lambda[I_{k}] is "
            f"None; {why}.", RuntimeWarning, stacklevel=stacklevel)
    return int(open_rows.size)
