"""Frozen configuration objects of the simulator: the mechanical model, the walls, the scheme.

Configs are immutable and validated in ``__post_init__``; vary them with
``dataclasses.replace``. Mutable state lives in :class:`sim.simulator.Simulator` only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.errors import ConfigError

#: Gravitational acceleration used by the presets [m/s^2].
STANDARD_GRAVITY = 9.81


def _positive_tuple(name: str, values, n: int | None = None) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in values)
    except TypeError as exc:  # not iterable
        raise ConfigError(f"{name} must be a sequence of floats, got {values!r}.") from exc
    if n is not None and len(vals) != n:
        raise ConfigError(
            f"{name} must have one entry per link (n = {n}), got {len(vals)}: {vals}. "
            f"Give exactly {n} values."
        )
    for i, v in enumerate(vals):
        if not (math.isfinite(v) and v > 0.0):
            raise ConfigError(
                f"{name}[{i}] must be a finite number > 0, got {v}. "
                f"Physical lengths, masses and inertias are strictly positive."
            )
    return vals


@dataclass(frozen=True)
class ArmConfig:
    """Planar serial arm with ``n`` revolute joints (joint 1 at the origin).

    Joint angle ``theta[0]`` is measured from the x axis, ``theta[i]`` (i >= 1) relative to
    link i-1, as in [MB08, §8.1, Fig. 5]. Gravity acts along -y.

    Attributes
    ----------
    lengths: link lengths l_i [m], > 0.
    masses: link masses m_i [kg], > 0.
    inertias: link moments of inertia I_i about the link's centre of mass [kg m^2], > 0.
    com: distance of link i's centre of mass from joint i, along the link [m];
        ``None`` puts it at mid-link (l_i / 2), as in [MB08, §8.1]. Each in [0, l_i].
    gravity: whether gravity acts (g along -y).
    g: gravitational acceleration [m/s^2], >= 0.
    """

    lengths: tuple[float, ...]
    masses: tuple[float, ...]
    inertias: tuple[float, ...]
    com: tuple[float, ...] | None = None
    gravity: bool = True
    g: float = STANDARD_GRAVITY

    def __post_init__(self):
        lengths = _positive_tuple("lengths", self.lengths)
        n = len(lengths)
        if n < 1:
            raise ConfigError("an arm needs at least one link, got lengths=().")
        object.__setattr__(self, "lengths", lengths)
        object.__setattr__(self, "masses", _positive_tuple("masses", self.masses, n))
        object.__setattr__(self, "inertias", _positive_tuple("inertias", self.inertias, n))
        if self.com is None:
            com = tuple(0.5 * li for li in lengths)
        else:
            com = tuple(float(c) for c in self.com)
            if len(com) != n:
                raise ConfigError(
                    f"com must have one entry per link (n = {n}), got {len(com)}: {com}."
                )
            for i, (c, li) in enumerate(zip(com, lengths)):
                if not (math.isfinite(c) and 0.0 <= c <= li):
                    raise ConfigError(
                        f"com[{i}] must lie on the link, in [0, l_{i + 1}] = [0, {li}], got {c}."
                    )
        object.__setattr__(self, "com", com)
        if not (math.isfinite(self.g) and self.g >= 0.0):
            raise ConfigError(f"g must be a finite number >= 0, got {self.g}.")
        object.__setattr__(self, "gravity", bool(self.gravity))

    @property
    def n(self) -> int:
        """Number of degrees of freedom (links)."""
        return len(self.lengths)

    @property
    def reach(self) -> float:
        """Outer radius of the workspace, sum of link lengths [m]."""
        return float(sum(self.lengths))

    @classmethod
    def two_link(cls, **overrides) -> ArmConfig:
        """The two-link arm of [MB08, §8.1]: l1 = l2 = 0.5 m, m1 = m2 = 1 kg, mid-link centres
        of mass, I1 = I2 = 1 kg m^2 (the paper does not print I_i; the authors' reference
        implementation uses 1)."""
        base = dict(lengths=(0.5, 0.5), masses=(1.0, 1.0), inertias=(1.0, 1.0))
        base.update(overrides)
        return cls(**base)

    @classmethod
    def three_link(cls, **overrides) -> ArmConfig:
        """A three-link arm with the same per-link values as :meth:`two_link` but shorter
        links (0.4, 0.35, 0.25 m), reach 1.0 m."""
        base = dict(lengths=(0.4, 0.35, 0.25), masses=(1.0, 1.0, 0.5),
                    inertias=(1.0, 1.0, 0.5))
        base.update(overrides)
        return cls(**base)


@dataclass(frozen=True)
class PointMassConfig:
    """A point mass in the plane, coordinates ``theta = (x, y)`` [m], ``M = m I``.

    The simplest complementarity Lagrangian system: with a floor it is the bouncing ball
    whose impact times have a closed form (used to validate the scheme).
    """

    mass: float = 1.0
    gravity: bool = True
    g: float = STANDARD_GRAVITY

    def __post_init__(self):
        if not (math.isfinite(self.mass) and self.mass > 0.0):
            raise ConfigError(f"mass must be a finite number > 0, got {self.mass}.")
        if not (math.isfinite(self.g) and self.g >= 0.0):
            raise ConfigError(f"g must be a finite number >= 0, got {self.g}.")
        object.__setattr__(self, "gravity", bool(self.gravity))

    @property
    def n(self) -> int:
        return 2


@dataclass(frozen=True)
class Wall:
    """A frictionless unilateral wall on the end effector: the half-plane
    ``gap(theta) = normal . p(theta) - offset >= 0`` ([MB08, eq. (1)], F_i(X) >= 0).

    ``normal`` points into the admissible side and is normalised on construction
    (``offset`` is divided by the same norm, so the half-plane is unchanged and ``gap`` is
    a true distance in metres). ``e`` is Newton's restitution coefficient of this wall.
    """

    normal: tuple[float, float]
    offset: float
    e: float = 0.7
    name: str = ""

    def __post_init__(self):
        try:
            nx, ny = (float(v) for v in self.normal)
        except (TypeError, ValueError) as exc:
            raise ConfigError(
                f"Wall normal must be a pair (nx, ny), got {self.normal!r}."
            ) from exc
        norm = math.hypot(nx, ny)
        if not (math.isfinite(norm) and norm > 1e-12):
            raise ConfigError(
                f"Wall normal must be a finite non-zero vector, got {self.normal!r} "
                f"(norm {norm}). It points into the admissible side, e.g. (0, 1) for a floor."
            )
        off = float(self.offset)
        if not math.isfinite(off):
            raise ConfigError(f"Wall offset must be finite, got {self.offset!r}.")
        if not (math.isfinite(self.e) and 0.0 <= self.e <= 1.0):
            raise ConfigError(
                f"restitution e must be in [0, 1], got {self.e} for wall {self.name or self}. "
                f"e = 0 is plastic, e = 1 elastic."
            )
        object.__setattr__(self, "normal", (nx / norm, ny / norm))
        object.__setattr__(self, "offset", off / norm)
        object.__setattr__(self, "e", float(self.e))

    @classmethod
    def floor(cls, y: float = 0.0, e: float = 0.7, name: str = "floor") -> Wall:
        """The half-plane ``y >= y0``."""
        return cls(normal=(0.0, 1.0), offset=y, e=e, name=name)

    @classmethod
    def x_max(cls, x: float, e: float = 0.7, name: str = "wall") -> Wall:
        """The half-plane ``x <= x0`` (a vertical wall on the right)."""
        return cls(normal=(-1.0, 0.0), offset=-x, e=e, name=name)

    @classmethod
    def x_min(cls, x: float, e: float = 0.7, name: str = "wall") -> Wall:
        """The half-plane ``x >= x0`` (a vertical wall on the left)."""
        return cls(normal=(1.0, 0.0), offset=x, e=e, name=name)

    def gap_of_point(self, p) -> float:
        """Signed distance of a task-space point ``p = (x, y)`` [m] to the wall."""
        return self.normal[0] * float(p[0]) + self.normal[1] * float(p[1]) - self.offset


@dataclass(frozen=True)
class SimConfig:
    """Moreau–Jean time-stepping settings.

    Attributes
    ----------
    h: time step [s], > 0.
    moreau_theta: the θ of the θ-method position update, in (0, 1]; 0.5 is the
        (energy-friendly) midpoint rule, 1 is implicit Euler. Siconos uses 0.500001.
    """

    h: float = 1e-4
    moreau_theta: float = 0.5

    def __post_init__(self):
        if not (math.isfinite(self.h) and self.h > 0.0):
            raise ConfigError(f"time step h must be a finite number > 0, got {self.h}.")
        if not (math.isfinite(self.moreau_theta) and 0.0 < self.moreau_theta <= 1.0):
            raise ConfigError(
                f"moreau_theta must be in (0, 1], got {self.moreau_theta}. "
                f"Use 0.5 (midpoint) or 1.0 (implicit Euler)."
            )


def walls_to_arrays(walls) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pack walls into ``(normals (m, 2), offsets (m,), e (m,))`` float64 arrays."""
    walls = tuple(walls)
    for i, w in enumerate(walls):
        if not isinstance(w, Wall):
            raise ConfigError(f"walls[{i}] must be a sim.Wall, got {type(w).__name__}.")
    m = len(walls)
    normals = np.zeros((max(m, 0), 2))
    offsets = np.zeros(m)
    e = np.zeros(m)
    for i, w in enumerate(walls):
        normals[i] = w.normal
        offsets[i] = w.offset
        e[i] = w.e
    return normals, offsets, e
