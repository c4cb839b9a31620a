"""Hand-written adversarial policies that probe the yardstick (issue 29).

:class:`StallPolicy` does what several trained agents of the payload campaign learned: it
lets the [MB08] expert act until the first impact of a transition (the phase IMPACTS),
then hovers the tip a few millimetres off the wall it just touched, at the point where it
touched it. No contact impulse lasts, so the transition never reaches t_f, the designed
q_d stays at the wall and the controller's V (13) stays near 1e-4 J, while the tip stands
still and the circle moves on. A yardstick that rates this above the expert is fooled by
the controller's internal state; tests/test_yardstick.py checks that the env's reward and
the task metrics are not, and that the episode ends in ``transition_timeout``.
"""

from __future__ import annotations

import numpy as np

from controllers.phases import Phase
from sim import Model


class StallPolicy:
    """Residual-mode policy ``obs -> action`` for a single env made with ``mode="residual"``
    (it reads the env's state: ``env.unwrapped.core``).

    Before the first IMPACTS phase it outputs 0 (the expert acts). From then on it adds
    the torque Jᵀ F of a stiff Cartesian spring-damper that holds the tip ``hover`` [m] off
    every wall within 2 cm, at the tangential position where it engaged.
    """

    def __init__(self, env, *, hover: float = 4e-3, k_n: float = 3000.0, c_n: float = 80.0,
                 k_t: float = 800.0, c_t: float = 40.0):
        core = env.unwrapped.core
        if core.config.mode != "residual":
            raise ValueError(f"StallPolicy drives a residual-mode env, got mode="
                             f"{core.config.mode!r}; make the env with mode='residual'.")
        self.core = core
        self.model = Model(core.scenario.arm)
        self.walls = core.scenario.walls
        self.scale = np.array(core.config.action_scale, float)
        self.hover, self.k_n, self.c_n, self.k_t, self.c_t = hover, k_n, c_n, k_t, c_t
        self.anchor = None

    def __call__(self, obs):
        loop = self.core.loop
        if self.anchor is None and loop.phase(0) != Phase.IMPACTS:
            return np.zeros(self.scale.shape, np.float32)
        theta = np.array(loop.theta[0], float)
        dtheta = np.array(loop.dtheta[0], float)
        p = self.model.fk(theta)
        J = self.model.jacobian(theta)[:2]
        v = J @ dtheta
        if self.anchor is None:
            self.anchor = p.copy()
        F = self.k_t * (self.anchor - p) - self.c_t * v
        for w in self.walls:
            nrm = np.array(w.normal, float)
            g = w.gap_of_point(p)
            if g < 0.02:
                # replace the normal part of the tangential hold by the hover spring
                F -= (F @ nrm) * nrm
                F += (self.k_n * (self.hover - g) - self.c_n * (v @ nrm)) * nrm
        tau = J.T @ F
        return np.clip(tau / self.scale, -1.0, 1.0).astype(np.float32)


__all__ = ["StallPolicy"]
