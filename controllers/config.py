"""Frozen configuration of the [MB08] tracking controller: the reference and the gains.

Defaults are chosen per scenario in :mod:`controllers.scenarios`; every value is documented
where it is defined, with its source (paper, authors' reference code, or our choice).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.config import real_number, real_sequence
from sim.errors import ConfigError

#: Depth laws of q_d* [MB08, eq. (14)]: "V13" phi V^(1/3)(tau0) clamped to [depth_min,
#: depth_max] (our default), "alpha_sqrt_V1" the authors' code (alpha sqrt(V1(tau0)),
#: clamped), "printed" (14) exactly as printed: phi V^(1/3)(tau0), no bounds.
DEPTH_LAWS = ("V13", "alpha_sqrt_V1", "printed")
#: Rules that end the accumulation of impacts (t_f): "settle" (our default: every
#: approached wall carried a contact impulse in every step for settle_time) or "two_steps"
#: (the authors' code: an impulse in two consecutive steps, h-dependent).
T_F_RULES = ("settle", "two_steps")


def _pos(name: str, v: float, *, allow_zero: bool = False,
         owner: str = "ControllerConfig") -> float:
    v = real_number(owner, name, v, 1.0)
    ok = math.isfinite(v) and (v >= 0.0 if allow_zero else v > 0.0)
    if not ok:
        rel = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{name} must be a finite number {rel}, got {v}.")
    return v


@dataclass(frozen=True)
class CircleReference:
    """The unconstrained desired end-effector trajectory X^nc(t): a circle [MB08, §8.1].

    ``X^nc(t) = center + radius (cos a(t), sin a(t))`` with ``a(t) = start_angle +
    direction 2 pi t / period``. For arms with n > 2 links the extra paper coordinates
    (end-effector orientation for n = 3, then joint angles) are held at ``extra``.

    Attributes: center (x, y) [m]; radius [m] > 0; period [s] > 0; start_angle [rad];
    direction +1 (counter-clockwise) or -1; extra: tuple of constant extra coordinates;
    orientation_amplitude [rad] and orientation_phase [rad]: the last link's orientation
    swings with the circle, ``phi^nc(t) = extra[0] + orientation_amplitude sin(a(t) +
    orientation_phase)`` (n >= 3; 0, the default, holds phi at ``extra[0]``). A swing
    is what brings a point of the last link other than the tip (the elbow on a floor,
    issue 32) onto a wall and off it, in time with the circle.
    """

    center: tuple[float, float] = (0.65, 0.0)
    radius: float = 0.1
    period: float = 10.0
    start_angle: float = 0.0
    direction: int = 1
    extra: tuple[float, ...] = ()
    orientation_amplitude: float = 0.0
    orientation_phase: float = 0.0

    def __post_init__(self):
        center = real_sequence("CircleReference", "center", self.center, (0.65, 0.0))
        if len(center) != 2:
            raise ConfigError(f"center must be a pair (x, y), got {self.center!r}.")
        cx, cy = center
        if not (math.isfinite(cx) and math.isfinite(cy)):
            raise ConfigError(f"center must be finite, got {self.center!r}.")
        object.__setattr__(self, "center", (cx, cy))
        _pos("radius", self.radius, owner="CircleReference")
        _pos("period", self.period, owner="CircleReference")
        start = real_number("CircleReference", "start_angle", self.start_angle, 0.0)
        if not math.isfinite(start):
            raise ConfigError(f"start_angle must be finite, got {self.start_angle}.")
        if isinstance(self.direction, (bool, np.bool_)) or not isinstance(
                self.direction, (int, np.integer)) or self.direction not in (1, -1):
            raise ConfigError(f"direction must be +1 (counter-clockwise) or -1, got "
                              f"{type(self.direction).__name__} {self.direction!r}.")
        extra = real_sequence("CircleReference", "extra", self.extra, (-0.785,))
        if not all(math.isfinite(e) for e in extra):
            raise ConfigError(f"extra coordinates must be finite, got {self.extra!r}.")
        object.__setattr__(self, "extra", extra)
        for name in ("orientation_amplitude", "orientation_phase"):
            v = real_number("CircleReference", name, getattr(self, name), 0.0)
            if not math.isfinite(v):
                raise ConfigError(f"{name} must be finite, got {getattr(self, name)!r}.")
            object.__setattr__(self, name, v)
        if self.orientation_amplitude != 0.0 and not extra:
            raise ConfigError(
                f"orientation_amplitude = {self.orientation_amplitude:g} swings the "
                f"orientation about extra[0], but extra is empty: give the mean "
                f"orientation, e.g. extra=(-0.6,), for an arm with n >= 3 links.")

    def orientation(self, t: float) -> float:
        """The last link's orientation phi^nc(t) [rad] (n >= 3)."""
        a = self.start_angle + self.omega * t
        return self.extra[0] + self.orientation_amplitude * math.sin(
            a + self.orientation_phase)

    @property
    def omega(self) -> float:
        """Signed angular rate of the reference [rad/s]."""
        return self.direction * 2.0 * math.pi / self.period

    def point(self, t: float) -> tuple[float, float]:
        a = self.start_angle + self.omega * t
        return (self.center[0] + self.radius * math.cos(a),
                self.center[1] + self.radius * math.sin(a))


@dataclass(frozen=True)
class ControllerConfig:
    """Gains and design constants of the switching controller [MB08, (10)-(26)].

    Attributes
    ----------
    gamma1, gamma2: Slotine–Li gains of (12)-(13): ``s = dq~ + gamma2 q~``, feedback
        ``-gamma1 s`` [> 0].
    k_f: force-feedback gain K_f of U_c in (12), in (0, 1). (The paper asks K_f > 0; the
        measured force P_q is the previous step's impulse / h, and with that one-step delay
        the force loop converges only for K_f < 1: the error is multiplied by -K_f each step.)
    phi: depth factor φ of (14): the normal part of q_d* goes to ``-phi V^(1/3)(tau0)`` [> 0].
    psi: ψ of (17): a transition starts at the first tau0 where the approaching constraints
        satisfy ``||q_p^nc(tau0)|| <= psi`` [m, > 0].
    delta: δ of §4.2, duration of the deceleration of q_d* at the start of I_k [s, > 0]
        (the paper: "a small period chosen by the designer"; default: the authors' code
        value, 0.4 s; a short δ makes the re-timing of (14) ask for large accelerations,
        |q''_d*(tau0)| = 4 |q'^nc| / δ, hence torque spikes at tau0).
    descent: tau1 - tau0 - delta, duration of the cubic descent of (14) [s, > 0] (not
        printed in the paper; default: the authors' code value, 1 s).
    depth_min: lower bound on the depth, ``d = max(phi V^(1/3), depth_min)`` [m, >= 0]: our
        choice (the paper leaves it open), so that a transition cannot stall when
        V(tau0) -> 0 (an almost tangential approach with a vanishing depth).
    depth_max: upper bound on the depth [m, > depth_min]: our choice, keeps the designed
        penetration of q_d* physical when V(tau0) is large (a poorly converged cycle).
    depth_law: "V13" (default: ``phi V^(1/3)(tau0)`` of (14) clamped to [depth_min,
        depth_max]), "printed" ((14) exactly as printed, ``phi V^(1/3)(tau0)`` with no
        bounds: as V(tau0) -> 0 the depth, hence the approach speed, vanishes and
        lambda[I_k] grows; the h-convergence of lambda[I0] under "V13" relies on
        depth_min) or "alpha_sqrt_V1" (the authors' code: ``alpha sqrt(V1(tau0))``,
        V1 = ½ s' M s, clamped).
    alpha: α of the "alpha_sqrt_V1" law.
    beta: β of (19)/(22), the contact force designed on constrained phases that end with a
        new impact rather than a detachment [N, > 0].
    c1: C1 of (23)/Prop. 4: the force on the walls to be released decreases as
        ``C1 (t_d - t)`` [N/s, > 0].
    c2: C2 of (23): force kept on the walls that stay active during a take-off [N, > 0].
    epsilon: ε of Prop. 4, duration of the take-off [s, > 0].
    takeoff_margin: a - max(0, -A1 lambda_d(t_d-)) of Prop. 4, the excess of the take-off
        acceleration [m/s^2, > 0].
    settle_time: t_f criterion (``t_f_rule="settle"``): the accumulation of impacts is
        over once every approached wall has carried a contact impulse (P > 0) in every step
        for ``settle_time`` seconds. The table's t_inf is the start of that persistent
        contact (end of its first step, the numerical accumulation point), t_f = t_inf +
        settle_time the instant U_c takes over [s, > 0; at least 3 time steps, checked by
        :func:`controllers.closed_loop.run_closed_loop`].
    t_f_rule: "settle" (default) or "two_steps" (the authors' code: t_f is the second of two
        consecutive steps with an impulse on the approached walls; settle_time unused).
    transition_budget: the longest a transition I_k = [tau0, t_f] may last [s, > 0, or
        ``None``: ``2 (delta + descent)``]. Its deadline, set at tau0 from the design and the
        reference's schedule alone, is ``min(tau0 + transition_budget, t_d_plan - epsilon)``
        with t_d_plan the planned detachment (the next re-entry of q^nc through an
        approached wall, [MB08, §4 (iii)]). A transition still open then ends the run with
        the failure ``transition_timeout`` (see docs/transition_deadline.md for the
        derivation: Prop. 1 a) asks lambda[I_k] < inf; the design schedules q_d* to reach
        the wall by tau1 = tau0 + delta + descent and allows the same again for the impacts
        to accumulate and settle).
    blend_time: on a constrained phase the tangential part of q_d moves from its frozen
        value to the projection of q^nc with a C² (quintic) blend of this duration [s, > 0]
        (our choice: the paper's q_d would otherwise jump at t_f).
    grid_slack: slack [s, >= 0, < 1e-6] of the comparisons of t with the breakpoints of
        q_d* on [tau0, t0): tau0 + delta (the end of the deceleration of §4.2, where q_d*
        is C¹ and its acceleration jumps) and tau1 = tau0 + delta + descent. A step whose
        start is within ``grid_slack`` before a breakpoint is taken as on the later piece.
        tau0 is a step instant and delta, descent are usually multiples of h, so these
        breakpoints lie on the time grid; but the loop accumulates ``t += h``, and the step
        meant to start at tau0 + delta can start about 1e-12 s before it (measured:
        -9.3e-13 s at t = 12.2 s, h = 1e-4). With no slack that step applies the
        deceleration's acceleration over a whole step instead of the cubic's: an O(h) error
        in s that raises V by 1.9e-8 J at V ~ 1e-8 J and fails Theorem 1's (b) on the
        approach (docs/multipoint.md). Default 0 (the comparisons as they were, which the
        golden files pin); ``floor_elbow`` uses 1e-9 s, and so can any new task.
    """

    gamma1: float = 8.0
    gamma2: float = 7.0
    k_f: float = 0.5
    phi: float = 100.0
    psi: float = 0.01
    delta: float = 0.4
    descent: float = 1.0
    depth_min: float = 0.03
    depth_max: float = 0.05
    depth_law: str = "V13"
    alpha: float = 100.0
    beta: float = 5.0
    c1: float = 1.5
    c2: float = 5.0
    epsilon: float = 0.1
    takeoff_margin: float = 1.0
    settle_time: float = 0.01
    blend_time: float = 0.5
    t_f_rule: str = "settle"
    transition_budget: float | None = None
    grid_slack: float = 0.0

    @property
    def transition_budget_s(self) -> float:
        """The transition budget in force [s]: ``transition_budget``, or by default
        ``2 (delta + descent)``, twice the designed length of the approach (14)."""
        if self.transition_budget is not None:
            return float(self.transition_budget)
        return 2.0 * (float(self.delta) + float(self.descent))

    def __post_init__(self):
        for name in ("gamma1", "gamma2", "phi", "psi", "delta", "descent", "alpha", "beta",
                     "c1", "c2", "epsilon", "takeoff_margin", "settle_time", "blend_time"):
            _pos(name, getattr(self, name))
        if self.transition_budget is not None:
            _pos("transition_budget", self.transition_budget)
        _pos("depth_min", self.depth_min, allow_zero=True)
        _pos("depth_max", self.depth_max)
        _pos("grid_slack", self.grid_slack, allow_zero=True)
        if not self.grid_slack < 1e-6:
            raise ConfigError(f"ControllerConfig.grid_slack is a floating-point slack, far "
                              f"below any time step: expected 0 <= grid_slack < 1e-6 s, got "
                              f"{self.grid_slack!r}. Use 1e-9 (or 0, the default).")
        real_number("ControllerConfig", "k_f", self.k_f, 0.5)
        if not isinstance(self.depth_law, str):
            raise ConfigError(f"ControllerConfig.depth_law must be a string, one of "
                              f"{DEPTH_LAWS}, got {type(self.depth_law).__name__} "
                              f"{self.depth_law!r}.")
        if not self.depth_max > self.depth_min:
            raise ConfigError(f"depth_max must exceed depth_min, got depth_max="
                              f"{self.depth_max}, depth_min={self.depth_min}.")
        k_f = float(self.k_f)
        if not (math.isfinite(k_f) and 0.0 < k_f < 1.0):
            raise ConfigError(
                f"k_f must be in (0, 1), got {self.k_f}. The force loop feeds back the "
                f"previous step's measured force; with that delay it converges only for "
                f"K_f < 1."
            )
        for name, allowed in (("t_f_rule", T_F_RULES),):
            value = getattr(self, name)
            if not isinstance(value, str) or value not in allowed:
                import difflib
                close = difflib.get_close_matches(str(value), allowed, n=1)
                hint = f" Did you mean {close[0]!r}?" if close else ""
                raise ConfigError(f"ControllerConfig.{name} must be one of {allowed}, got "
                                  f"{value!r}.{hint}")
        if self.depth_law not in DEPTH_LAWS:
            import difflib
            close = difflib.get_close_matches(str(self.depth_law), DEPTH_LAWS, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"depth_law must be one of {DEPTH_LAWS}, got "
                              f"{self.depth_law!r}.{hint}")
