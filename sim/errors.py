"""Exception hierarchy of the simulator core.

Every error raised on user input says what is wrong, what was expected, what was
received, and how to fix it. Internal invariants use ``assert``.
"""

from __future__ import annotations

import numpy as np


class ComplementarityGymError(Exception):
    """Base class of every error raised by complementarity-gym."""


class ConfigError(ComplementarityGymError, ValueError):
    """A configuration value is invalid (a length <= 0, e outside [0, 1], ...)."""


class ShapeError(ComplementarityGymError, ValueError):
    """An array argument has the wrong shape."""


class NonFiniteError(ComplementarityGymError, ValueError):
    """An input (torque, state) or a computed state contains NaN or inf."""


class PenetrationError(ComplementarityGymError, ValueError):
    """An initial state violates a unilateral constraint (gap < 0)."""


class LCPError(ComplementarityGymError, RuntimeError):
    """An LCP solver failed.

    Attributes
    ----------
    residual:
        Relative complementarity residual of the best iterate (``inf`` if none).
    method:
        Name of the solver that failed.
    size:
        Size ``m`` of the problem.
    """

    def __init__(self, message: str, *, residual: float = float("inf"), method: str = "",
                 size: int = 0):
        super().__init__(message)
        self.residual = float(residual)
        self.method = method
        self.size = int(size)


class SimulationError(ComplementarityGymError, RuntimeError):
    """The time-stepping failed during a step.

    Every failure inside a step is a ``SimulationError`` (or one of its subclasses below)
    whose message says which step (time and index; for a batch, which system), which walls
    were involved and why; the simulator's state and its report are left as they were
    after the last successful step.

    Attributes
    ----------
    t, step:
        Time [s] and index of the failed step (counted from the last ``reset``).
    residual:
        Relative complementarity residual of the impact LCP's last iterate (``nan`` when
        the LCP is not the cause, ``inf`` when it is not finite).
    walls:
        Names of the walls involved (the active walls of the failed step), may be empty.
    system:
        Index of the failed system in a :class:`~sim.BatchSimulator` (``None`` otherwise).
    reason:
        The cause in a few words (also in the message).
    """

    def __init__(self, message: str, *, t: float = float("nan"), step: int = -1,
                 residual: float = float("nan"), walls=(), system: int | None = None,
                 reason: str = ""):
        super().__init__(message)
        self.t = float(t)
        self.step = int(step)
        self.residual = float(residual)
        self.walls = tuple(walls)
        self.system = None if system is None else int(system)
        self.reason = str(reason)


class ImpactLCPError(SimulationError):
    """The impact LCP of a step has no certified solution: no solution exists (e.g. more
    walls than the end effector can satisfy at once, a singular Delassus matrix), or the
    solvers' answers fail the certification of :func:`sim.lcp.lcp_certified` (residual
    or size of the impulse). ``residual`` holds the last iterate's residual."""


class NonFiniteStepError(SimulationError):
    """A quantity computed inside a step (the free velocity, the impact LCP's data, the
    impulses or the new state) is NaN or inf although the inputs were finite: the motion
    overflows. Inputs that are not finite raise :class:`NonFiniteError` instead."""


def as_finite_vector(x, n: int, name: str, *, hint: str = "") -> np.ndarray:
    """Return ``x`` as a float64 vector of shape ``(n,)`` or raise a clear error.

    Raises ``ShapeError`` (expected vs got shape) or ``NonFiniteError`` (which entries).
    """
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape != (n,):
        fix = f" {hint}" if hint else ""
        raise ShapeError(f"{name} must have shape ({n},), got shape {arr.shape}.{fix}")
    if not np.all(np.isfinite(arr)):
        bad = np.flatnonzero(~np.isfinite(arr)).tolist()
        raise NonFiniteError(
            f"{name} must be finite, got non-finite entries at indices {bad}: {arr.tolist()}. "
            f"Check the upstream computation (controller, policy) for a division by zero "
            f"or an overflow."
        )
    return arr
