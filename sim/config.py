"""Frozen configuration objects of the simulator: the mechanical model, the walls, the scheme.

Configs are immutable and validated in ``__post_init__``; vary them with
``dataclasses.replace``. Mutable state lives in :class:`sim.simulator.Simulator` only.
"""

from __future__ import annotations

import difflib
import itertools
import math
import numbers
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from sim.errors import ConfigError

#: Gravitational acceleration used by the presets [m/s^2].
STANDARD_GRAVITY = 9.81


def _is_real(v) -> bool:
    """A real number (Python or NumPy int/float), not a bool, a string or None."""
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def _got(v) -> str:
    return f"{type(v).__name__} {v!r}"


def real_number(owner: str, name: str, v, example) -> float:
    """``v`` as a float, or a :class:`ConfigError` (expected vs got, how to fix) if it is not
    a real number: strings, ``None`` and bools are refused before any conversion."""
    if not _is_real(v):
        raise ConfigError(f"{owner}.{name} must be a real number, got {_got(v)}. Pass a "
                          f"number, e.g. {name}={example!r}.")
    return float(v)


def flag(owner: str, name: str, v) -> bool:
    """``v`` as a bool, or a :class:`ConfigError` if it is not ``True``/``False``."""
    if not isinstance(v, (bool, np.bool_)):
        raise ConfigError(f"{owner}.{name} must be True or False, got {_got(v)} (a string "
                          f"such as 'no' would be true). Pass {name}=False or {name}=True.")
    return bool(v)


def real_sequence(owner: str, name: str, values, example) -> tuple[float, ...]:
    """``values`` as a tuple of floats, or a :class:`ConfigError`: a string (iterable, but
    not a sequence of numbers), ``None``, a scalar or an entry that is not a real number is
    refused before any conversion."""
    fix = f"Pass a sequence of numbers, e.g. {name}={example!r}."
    if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
        raise ConfigError(f"{owner}.{name} must be a sequence of real numbers, got "
                          f"{_got(values)}. {fix}")
    vals = tuple(values)
    for i, v in enumerate(vals):
        if not _is_real(v):
            raise ConfigError(f"{owner}.{name}[{i}] must be a real number, got {_got(v)}. "
                              f"{fix}")
    return tuple(float(v) for v in vals)


def _positive_tuple(name: str, values, n: int | None = None,
                    owner: str = "ArmConfig") -> tuple[float, ...]:
    vals = real_sequence(owner, name, values, (0.5, 0.5))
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
            com = real_sequence("ArmConfig", "com", self.com, tuple(0.5 * li for li in lengths))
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
        g = real_number("ArmConfig", "g", self.g, STANDARD_GRAVITY)
        if not (math.isfinite(g) and g >= 0.0):
            raise ConfigError(f"g must be a finite number >= 0, got {self.g}.")
        object.__setattr__(self, "gravity", flag("ArmConfig", "gravity", self.gravity))

    @property
    def n(self) -> int:
        """Number of degrees of freedom (links)."""
        return len(self.lengths)

    @property
    def reach(self) -> float:
        """Outer radius of the workspace, sum of link lengths [m]."""
        return float(sum(self.lengths))

    def with_tip_mass(self, mass: float) -> ArmConfig:
        """This arm carrying a point mass ``mass`` [kg] at the end effector (a payload).

        A point mass rigidly fixed at the tip of link n is exactly a change of that link's
        rigid-body parameters: with ``m' = m_n + mass``, the centre of mass moves to
        ``c' = (m_n c_n + mass l_n) / m'`` and the inertia about it becomes
        ``I' = I_n + m_n (c_n - c')^2 + mass (l_n - c')^2`` (parallel-axis theorem). So M(θ)
        gains ``mass J^T J`` and G(θ) gains ``mass g J^T e_y``, J the end-effector Jacobian,
        with no change to the kernels. ``mass = 0`` returns an equal arm."""
        mp = float(mass)
        if not (math.isfinite(mp) and mp >= 0.0):
            raise ConfigError(f"the tip mass must be a finite number >= 0 [kg], got {mass!r}.")
        m_n, c_n, i_n, l_n = self.masses[-1], self.com[-1], self.inertias[-1], self.lengths[-1]
        m_new = m_n + mp
        c_new = (m_n * c_n + mp * l_n) / m_new
        i_new = i_n + m_n * (c_n - c_new) ** 2 + mp * (l_n - c_new) ** 2
        return ArmConfig(lengths=self.lengths, masses=self.masses[:-1] + (m_new,),
                         inertias=self.inertias[:-1] + (i_new,), com=self.com[:-1] + (c_new,),
                         gravity=self.gravity, g=self.g)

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
        mass = real_number("PointMassConfig", "mass", self.mass, 1.0)
        if not (math.isfinite(mass) and mass > 0.0):
            raise ConfigError(f"mass must be a finite number > 0, got {self.mass}.")
        g = real_number("PointMassConfig", "g", self.g, STANDARD_GRAVITY)
        if not (math.isfinite(g) and g >= 0.0):
            raise ConfigError(f"g must be a finite number >= 0, got {self.g}.")
        object.__setattr__(self, "gravity", flag("PointMassConfig", "gravity", self.gravity))

    @property
    def n(self) -> int:
        return 2


#: The names that :class:`Wall` accepts for a point (``points=("tip", "elbow")``).
POINT_ALIASES = ("tip", "elbow")


@dataclass(frozen=True)
class ContactPoint:
    """A point of the arm that a wall constrains: the point at fraction ``s`` of link
    ``link``.

    ``p_{k,s}(theta) = o_k + s l_k (cos phi_k, sin phi_k)``, with ``o_k`` the joint at the
    start of link ``k`` and ``phi_k = theta_0 + ... + theta_k`` its absolute angle
    (:mod:`sim.model`).

    Attributes
    ----------
    link: the link, 0-based (0 is the link at the base); a negative value counts from the
        end, as in Python: ``-1`` is the last link. Checked against the arm's number of
        links ``n`` where ``n`` is known (:func:`constraints_of`, called when a
        :class:`sim.Simulator` is built): ``-n <= link < n``.
    s: the fraction of the link's length from its start joint, in [0, 1] (0: the joint
        ``o_k``; 1: the end of the link, the next joint ``o_{k+1}``, or the tip for the
        last link).
    name: a name for the reports (e.g. ``"tip"``); ``""`` names it ``"tip"``, ``"elbow"``
        or ``"link{link}:{s}"`` (e.g. ``"link1:0.5"``).

    The aliases: :meth:`tip` (``link=-1, s=1``: the end effector ``p = o_n``, the only
    point constrained before issue 32) and :meth:`elbow` (``link=-2, s=1``: the end of
    link n-2, the joint before the last link). A point mass (:class:`PointMassConfig`)
    has the tip only.
    """

    link: int = -1
    s: float = 1.0
    name: str = ""

    def __post_init__(self):
        if isinstance(self.link, (bool, np.bool_)) or not isinstance(
                self.link, (int, np.integer)):
            raise ConfigError(f"ContactPoint.link must be an integer (0-based; -1 is the last "
                              f"link), got {_got(self.link)}. Pass e.g. link=-1 for the last "
                              f"link or link=0 for the first.")
        s = real_number("ContactPoint", "s", self.s, 1.0)
        if not (math.isfinite(s) and 0.0 <= s <= 1.0):
            raise ConfigError(f"ContactPoint.s must be a fraction of the link's length in "
                              f"[0, 1], got {self.s!r}. Use s=0 for the link's start joint, "
                              f"s=1 for its end (the tip on the last link), e.g. s=0.5.")
        if not isinstance(self.name, str):
            raise ConfigError(f"ContactPoint.name must be a string, got {_got(self.name)}. "
                              f"Pass e.g. name='knuckle'.")
        link = int(self.link)
        name = self.name
        if not name:
            if link == -1 and s == 1.0:
                name = "tip"
            elif link == -2 and s == 1.0:
                name = "elbow"
            else:
                name = f"link{link}:{s:g}"
        object.__setattr__(self, "link", link)
        object.__setattr__(self, "s", s)
        object.__setattr__(self, "name", name)

    @classmethod
    def tip(cls) -> ContactPoint:
        """The end effector: ``link=-1, s=1`` (``p = o_n``)."""
        return cls(-1, 1.0, "tip")

    @classmethod
    def elbow(cls) -> ContactPoint:
        """The elbow: the end of link n-2, the joint ``o_{n-1}`` before the last link
        (``link=-2, s=1``; an arm of one link has none)."""
        return cls(-2, 1.0, "elbow")

    @classmethod
    def of(cls, point) -> ContactPoint:
        """``point`` as a :class:`ContactPoint`: itself, or the alias ``"tip"`` /
        ``"elbow"``; anything else is a :class:`ConfigError`."""
        if isinstance(point, ContactPoint):
            return point
        if isinstance(point, str):
            if point == "tip":
                return cls.tip()
            if point == "elbow":
                return cls.elbow()
            close = difflib.get_close_matches(point, POINT_ALIASES, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"unknown contact point {point!r}: the names are "
                              f"{list(POINT_ALIASES)}.{hint} For another point give a "
                              f"sim.ContactPoint(link, s), e.g. ContactPoint(1, 0.5).")
        raise ConfigError(f"a contact point must be a sim.ContactPoint or one of "
                          f"{list(POINT_ALIASES)}, got {_got(point)}. Pass e.g. "
                          f"points=('tip', ContactPoint(link=1, s=0.5)).")

    def resolve(self, n: int) -> int:
        """The 0-based link of this point on an arm of ``n`` links, or a
        :class:`ConfigError` if it has no such link (``-n <= link < n``)."""
        if not -n <= self.link < n:
            valid = f"0..{n - 1} or -{n}..-1" if n > 1 else "0 or -1"
            extra = (" (the elbow is the end of link n-2: an arm of one link has none)"
                     if self.link == -2 and n == 1 else "")
            raise ConfigError(f"contact point {self.name!r} is on link {self.link}, but the "
                              f"arm has {n} link(s): expected link in {valid}{extra}. Choose "
                              f"a link of this arm, e.g. ContactPoint(link=-1, s=1.0) for "
                              f"the tip.")
        return self.link % n

    def is_tip(self, n: int) -> bool:
        """Whether this is the end effector of an arm of ``n`` links (the end of the last
        link, however written)."""
        return self.s == 1.0 and self.resolve(n) == n - 1


def _as_points(points) -> tuple[ContactPoint, ...]:
    """``Wall.points`` as a non-empty tuple of distinct :class:`ContactPoint`."""
    if isinstance(points, (str, bytes, ContactPoint)) or not isinstance(points, Iterable):
        raise ConfigError(f"Wall.points must be a sequence of contact points, got "
                          f"{_got(points)}. Pass a tuple, e.g. points=('tip',) or "
                          f"points=('elbow', 'tip').")
    out = tuple(ContactPoint.of(q) for q in points)
    if not out:
        raise ConfigError("Wall.points is empty: a wall must constrain at least one point. "
                          "Pass e.g. points=('tip',) (the default), or remove the wall.")
    seen = {}
    for q in out:
        key = (q.link, q.s)
        if key in seen:
            raise ConfigError(f"Wall.points lists the point (link={q.link}, s={q.s:g}) twice "
                              f"({seen[key]!r} and {q.name!r}): two equal constraints make "
                              f"the impact LCP singular. List each point once.")
        seen[key] = q.name
    return out


@dataclass(frozen=True)
class Wall:
    """A unilateral wall: the half-plane ``gap(theta) = normal·p(theta) - offset >= 0`` for
    every point ``p`` of the arm that it lists in ``points`` ([MB08, §2, eq. (1)]: each
    (wall, point) pair is one constraint F_i(X) >= 0; see :class:`Constraint`).

    ``points``: the :class:`ContactPoint` s constrained (or the names ``"tip"``,
    ``"elbow"``); the default is the end effector alone, the only point before issue 32.

    ``normal`` points into the admissible side and is normalised on construction
    (``offset`` is divided by the same norm, so the half-plane is unchanged and ``gap`` is
    a true distance in metres). ``e`` is Newton's restitution coefficient of this wall.
    ``mu`` >= 0 is its Coulomb friction coefficient (0, the default: frictionless, the
    step of [MB08]); the tangent is ``t = (-n_y, n_x)``, the normal turned by +90° (for the
    floor, ``t = (-1, 0)``), and the tangential impulse ``P_t`` is reported along it
    (:mod:`sim.friction`, docs/friction.md).
    """

    normal: tuple[float, float]
    offset: float
    e: float = 0.7
    name: str = ""
    mu: float = 0.0
    points: tuple = ("tip",)

    def __post_init__(self):
        normal = real_sequence("Wall", "normal", self.normal, (0.0, 1.0))
        if len(normal) != 2:
            raise ConfigError(f"Wall normal must be a pair (nx, ny), got {self.normal!r}. "
                              f"Pass e.g. normal=(0.0, 1.0) for a floor.")
        nx, ny = normal
        if not isinstance(self.name, str):
            raise ConfigError(f"Wall.name must be a string, got {_got(self.name)}. Pass e.g. "
                              f"name='floor'.")
        norm = math.hypot(nx, ny)
        if not (math.isfinite(norm) and norm > 1e-12):
            raise ConfigError(
                f"Wall normal must be a finite non-zero vector, got {self.normal!r} "
                f"(norm {norm}). It points into the admissible side, e.g. (0, 1) for a floor."
            )
        off = real_number("Wall", "offset", self.offset, 0.0)
        if not math.isfinite(off):
            raise ConfigError(f"Wall offset must be finite, got {self.offset!r}.")
        e = real_number("Wall", "e", self.e, 0.7)
        if not (math.isfinite(e) and 0.0 <= e <= 1.0):
            raise ConfigError(
                f"restitution e must be in [0, 1], got {self.e} for wall {self.name or self}. "
                f"e = 0 is plastic, e = 1 elastic."
            )
        mu = real_number("Wall", "mu", self.mu, 0.3)
        if not (math.isfinite(mu) and mu >= 0.0):
            raise ConfigError(
                f"friction coefficient mu must be a finite number >= 0, got {self.mu!r} for "
                f"wall {self.name or self}. Use mu=0 for a frictionless wall, or a Coulomb "
                f"coefficient such as mu=0.3."
            )
        object.__setattr__(self, "normal", (nx / norm, ny / norm))
        object.__setattr__(self, "offset", off / norm)
        object.__setattr__(self, "e", e)
        object.__setattr__(self, "mu", mu)
        object.__setattr__(self, "points", _as_points(self.points))

    @classmethod
    def floor(cls, y: float = 0.0, e: float = 0.7, name: str = "floor",
              mu: float = 0.0, points=("tip",)) -> Wall:
        """The half-plane ``y >= y0`` (tangent ``t = (-1, 0)``)."""
        return cls(normal=(0.0, 1.0), offset=y, e=e, name=name, mu=mu, points=points)

    @classmethod
    def x_max(cls, x: float, e: float = 0.7, name: str = "wall", mu: float = 0.0,
              points=("tip",)) -> Wall:
        """The half-plane ``x <= x0`` (a vertical wall on the right; tangent ``t = (0, -1)``)."""
        return cls(normal=(-1.0, 0.0), offset=-x, e=e, name=name, mu=mu, points=points)

    @classmethod
    def x_min(cls, x: float, e: float = 0.7, name: str = "wall", mu: float = 0.0,
              points=("tip",)) -> Wall:
        """The half-plane ``x >= x0`` (a vertical wall on the left; tangent ``t = (0, 1)``)."""
        return cls(normal=(1.0, 0.0), offset=x, e=e, name=name, mu=mu, points=points)

    def gap_of_point(self, p) -> float:
        """Signed distance of a task-space point ``p = (x, y)`` [m] to the wall."""
        return self.normal[0] * float(p[0]) + self.normal[1] * float(p[1]) - self.offset

    def displaced(self, offset: float = 0.0, tilt: float = 0.0, pivot=None) -> Wall:
        """This wall moved by ``offset`` [m] along its normal (> 0: into the admissible
        side, so the wall comes ``offset`` closer to every admissible point) and its normal
        turned by ``tilt`` [rad] (> 0: counter-clockwise) about ``pivot`` (2,) [m], a point
        that is first projected on this wall (default: the wall's point nearest the
        origin). ``e``, ``mu``, ``name`` and ``points`` are kept.

        Closed forms: with ``tilt = 0``, the new offset is ``self.offset + offset`` and
        every gap drops by exactly ``offset``; with both 0 the wall itself is returned."""
        offset, tilt = float(offset), float(tilt)
        for name, v in (("offset", offset), ("tilt", tilt)):
            if not math.isfinite(v):
                raise ConfigError(f"Wall.displaced: {name} must be finite, got {v}.")
        if offset == 0.0 and tilt == 0.0:
            return self
        nx, ny = self.normal
        if tilt == 0.0:
            return Wall((nx, ny), self.offset + offset, self.e, self.name, self.mu,
                        self.points)
        p = np.zeros(2) if pivot is None else np.asarray(pivot, float).reshape(2)
        # the pivot on the displaced wall: its projection on this wall, then moved by offset
        p = p - (self.gap_of_point(p) - offset) * np.array([nx, ny])
        c, s = math.cos(tilt), math.sin(tilt)
        normal = (c * nx - s * ny, s * nx + c * ny)
        return Wall(normal, normal[0] * p[0] + normal[1] * p[1], self.e, self.name, self.mu,
                    self.points)


def wall_label(walls, i: int) -> str:
    """The name of wall ``i`` of ``walls`` in messages: its ``name``, or ``"wall i"``."""
    return walls[i].name or f"wall {i}"


@dataclass(frozen=True)
class Constraint:
    """One unilateral constraint of a simulator, a (wall, point) pair: ``F_i(theta) =
    n·p(theta) - offset >= 0`` for wall ``walls[wall]`` and the point ``point`` of the arm
    ([MB08, §2, eq. (1)]: one row of F(X), one column ``grad F_i = J_p^T n`` of the gap
    Jacobian H, one multiplier lambda_i).

    Attributes
    ----------
    index: its row in the step report (``P[index]``, ``gap[index]``, ...) and its column
        of H.
    wall: the index of its wall in the simulator's ``walls``.
    point: the :class:`ContactPoint` as the wall lists it.
    link: the point's link, resolved to 0-based (``0 <= link < n``).
    s: the point's fraction of the link, in [0, 1].
    label: ``"<wall name>@<point name>"`` (e.g. ``"floor@tip"``, ``"floor@elbow"``; an
        unnamed wall is ``"wall <wall>"``; a wall of one point already named
        ``"<name>@<point name>"``, as the controller splits them, keeps its name).
    """

    index: int
    wall: int
    point: ContactPoint
    link: int
    s: float
    label: str


def constraints_of(walls, model_config) -> tuple[Constraint, ...]:
    """The constraints of ``walls`` on the model of ``model_config`` (an
    :class:`ArmConfig` or a :class:`PointMassConfig`), in the order of the report's rows:
    wall by wall, and within a wall in the order of its ``points``. With every wall on the
    tip only (the default) this is one constraint per wall, in the walls' order.

    Raises :class:`ConfigError` for a point that the model does not have: a link out of
    range (``-n <= link < n``), the base (link 0 at ``s = 0``, which does not move: its
    gap Jacobian is zero, against the assumption ``grad F_i != 0`` of [MB08, §2]), a point
    listed twice by one wall, or a point other than the tip on a point mass.
    """
    walls = tuple(walls)
    point_mass = isinstance(model_config, PointMassConfig)
    n = model_config.n
    out = []
    for w_index, w in enumerate(walls):
        if not isinstance(w, Wall):
            raise ConfigError(f"walls[{w_index}] must be a sim.Wall, got {type(w).__name__}.")
        wname = wall_label(walls, w_index)
        seen = {}
        for q in w.points:
            if point_mass:
                if not (q.link == -1 and q.s == 1.0):
                    raise ConfigError(
                        f"wall {wname!r} lists the point {q.name!r} (link={q.link}, "
                        f"s={q.s:g}), but a point mass has a single point: expected the tip "
                        f"(ContactPoint.tip(), link=-1, s=1.0), got another. Use "
                        f"points=('tip',) (the default) with a PointMassConfig.")
                link = 1
            else:
                try:
                    link = q.resolve(n)
                except ConfigError as exc:
                    raise ConfigError(f"wall {wname!r}: {exc}") from None
                if link == 0 and q.s == 0.0:
                    raise ConfigError(
                        f"wall {wname!r} lists the point {q.name!r} at the base (link 0, "
                        f"s=0), which never moves: its gap is constant and its gap "
                        f"Jacobian zero (grad F_i != 0 is assumed by [MB08, §2]). Choose "
                        f"a point that moves, e.g. s > 0 on link 0.")
            key = (link, q.s)
            if key in seen:
                raise ConfigError(
                    f"wall {wname!r} lists the point (link {link}, s={q.s:g}) twice, as "
                    f"{seen[key]!r} and {q.name!r} on this {n}-link arm: two equal "
                    f"constraints make the impact LCP singular. List each point once.")
            seen[key] = q.name
            # a wall already named after its single point (the controller's split walls,
            # "floor@elbow") keeps its name as the label
            label = (wname if len(w.points) == 1 and wname.endswith(f"@{q.name}")
                     else f"{wname}@{q.name}")
            out.append(Constraint(len(out), w_index, q, link, q.s, label))
    return tuple(out)


#: Names of the smooth schemes of :class:`SimConfig` (``smooth_scheme``).
SMOOTH_SCHEMES = ("explicit", "theta")
#: Valid values of :attr:`SimConfig.frictional_impact_law`.
FRICTIONAL_IMPACT_LAWS = ("newton", "dissipative")


@dataclass(frozen=True)
class SimConfig:
    """Moreau–Jean time-stepping settings: the time step, the θ-method, the impact law.

    All fields are runtime options (packed into the simulator's buffers, read by the
    compiled step at every step): changing one needs no recompilation. Vary a config with
    ``dataclasses.replace``; :meth:`standard_newton` and :data:`IMPACT_LAW_PRESETS` name the
    two impact laws. docs/impact_law.md has the measurements behind the defaults.

    Attributes
    ----------
    h: time step [s], > 0.
    moreau_theta: the θ of the θ-method, in (0, 1]: the position update
        ``theta_{k+1} = theta_k + h ((1 - θ) v_k + θ v_{k+1})`` and, with
        ``smooth_scheme="theta"``, the weight of the smooth forces at the step's end; 0.5
        is the (energy-friendly) midpoint rule, 1 is implicit Euler. Siconos uses 0.500001.
    restitution_threshold: an impact (a wall entering the index set) whose approach speed
        ``-ydot_k`` is at most ``restitution_threshold |ydot_free - ydot_k|`` (that many
        times the normal speed the smooth forces add in one step) is plastic instead of
        Newton's ``e`` [-], >= 0. ``0`` disables the rule: Newton's law
        ``ydot_{k+1} >= -e ydot_k`` on every wall of the index set, whatever the sign of
        ``ydot_k`` (the standard law); the default. The rule (2.0 until issue 9) was
        added against a hovering limit cycle; measured, it fires in none of the floor /
        corner / corner3 runs with e <= 0.9 at h = 1e-3 ... 1e-5 nor in the bouncing ball,
        but under a hard push (50 m/s^2) it makes real impacts plastic. Use 2.0 for e = 1
        at h = 1e-3 (the corner then chatters without it). See docs/impact_law.md.
    persistent_plastic: a wall that was already in contact in the previous step (a
        persistent contact) obeys the plastic law ``ydot_{k+1} >= 0`` instead of Newton's
        law with ``e``; without it a sliding contact reflects its O(h) normal velocity
        and chatters.
    contact_hold_acc: a wall in persistent contact stays in the index set while its
        predicted gap ``g + (h/2) gdot`` is below ``contact_hold_acc h^2`` [m/s^2], >= 0
        (0: the plain index set ``g + (h/2) gdot <= 0``).
    contact_gap_rate: drift correction of a persistent contact: its law becomes
        ``ydot_{k+1} >= -k max(g_k, 0) / h`` with ``k = contact_gap_rate`` [-], in [0, 1]
        (0: none; 1 would close the gap in one step).
    smooth_scheme: ``"explicit"`` — the smooth forces ``u - C(theta, v) v - G(theta)`` at
        the step's start (``v_free = v_k + h M^{-1} f_k``); ``"theta"`` — the θ-method on
        the plant's smooth forces ``F(theta, v) = C(theta, v) v + G(theta)`` with their
        analytic Jacobians, linearised once (one Newton iteration of Siconos's
        ``MoreauJeanOSI``): ``W = M + h θ dF/dv + h^2 θ^2 dF/dtheta`` and ``W (v_free -
        v_k) = h (u - F_k) - h^2 θ dF/dtheta v_k``; the impulses enter through ``W^{-1}``.
        In both, the torque ``u`` is held over the step (sampled control, as from a digital
        controller with a zero-order hold): it is not re-evaluated at the step's end.
    frictional_impact_law: the impact law of a step with a frictional wall (mu > 0) in the
        index set. ``"newton"`` (the default): Newton's restitution on the normal rows and
        Coulomb's law, which can create energy at an oblique impact (Kane's paradox);
        ``"dissipative"``: the same answer when its impulse work is <= 0, else the answer
        of the plastic law (``e = 0`` on the rows that ask for a rebound), whose work is
        <= 0 by construction (Anitescu & Potra 1997; Stewart 2000); see docs/friction.md.
        No effect on frictionless steps.
    """

    h: float = 1e-4
    moreau_theta: float = 0.5
    restitution_threshold: float = 0.0
    persistent_plastic: bool = True
    contact_hold_acc: float = 1.0
    contact_gap_rate: float = 0.5
    smooth_scheme: str = "explicit"
    frictional_impact_law: str = "newton"

    def __post_init__(self):
        h = real_number("SimConfig", "h", self.h, 1e-4)
        if not (math.isfinite(h) and h > 0.0):
            raise ConfigError(f"time step h must be a finite number > 0, got {self.h}.")
        moreau_theta = real_number("SimConfig", "moreau_theta", self.moreau_theta, 0.5)
        if not (math.isfinite(moreau_theta) and 0.0 < moreau_theta <= 1.0):
            raise ConfigError(
                f"moreau_theta must be in (0, 1], got {self.moreau_theta}. "
                f"Use 0.5 (midpoint) or 1.0 (implicit Euler)."
            )
        thr = real_number("SimConfig", "restitution_threshold", self.restitution_threshold,
                          0.0)
        if not (math.isfinite(thr) and thr >= 0.0):
            raise ConfigError(
                f"restitution_threshold must be a finite number >= 0, got "
                f"{self.restitution_threshold}. Use 0 for Newton's law on every impact, "
                f"or e.g. 2.0 (plastic below twice the smooth normal speed increment)."
            )
        flag("SimConfig", "persistent_plastic", self.persistent_plastic)
        hold = real_number("SimConfig", "contact_hold_acc", self.contact_hold_acc, 1.0)
        if not (math.isfinite(hold) and hold >= 0.0):
            raise ConfigError(
                f"contact_hold_acc must be a finite number >= 0 [m/s^2], got "
                f"{self.contact_hold_acc}. Use 0 for the plain index set."
            )
        rate = real_number("SimConfig", "contact_gap_rate", self.contact_gap_rate, 0.5)
        if not (math.isfinite(rate) and 0.0 <= rate <= 1.0):
            raise ConfigError(
                f"contact_gap_rate must be in [0, 1], got {self.contact_gap_rate}. Use 0 "
                f"for no drift correction, 0.5 (the default) to close a drift over ~2 steps."
            )
        if not isinstance(self.smooth_scheme, str) or self.smooth_scheme not in SMOOTH_SCHEMES:
            close = difflib.get_close_matches(str(self.smooth_scheme), SMOOTH_SCHEMES, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise ConfigError(
                f"smooth_scheme must be one of {list(SMOOTH_SCHEMES)}, got "
                f"{_got(self.smooth_scheme)}.{hint}"
            )
        if not isinstance(self.frictional_impact_law, str) or \
                self.frictional_impact_law not in FRICTIONAL_IMPACT_LAWS:
            close = difflib.get_close_matches(str(self.frictional_impact_law),
                                              FRICTIONAL_IMPACT_LAWS, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise ConfigError(
                f"frictional_impact_law must be one of {list(FRICTIONAL_IMPACT_LAWS)}, got "
                f"{_got(self.frictional_impact_law)}.{hint} Use 'newton' (the default) or "
                f"'dissipative' (no energy gain at a frictional impact; docs/friction.md)."
            )
        for name, value in (("h", h), ("moreau_theta", moreau_theta),
                            ("restitution_threshold", thr), ("contact_hold_acc", hold),
                            ("contact_gap_rate", rate)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "persistent_plastic", bool(self.persistent_plastic))

    @classmethod
    def standard_newton(cls, **overrides) -> SimConfig:
        """The standard Moreau–Jean scheme with Newton's impact law on the whole index set
        (what Siconos's ``MoreauJeanOSI`` + ``NewtonImpactNSL`` apply): restitution ``e`` on
        every wall of the index set ``g + (h/2) gdot <= 0``, persistent or not, with no
        restitution threshold, no hold band and no drift correction. Every impact then
        obeys Moreau's rule [MB08, eq. (4)] and the energy law [MB08, eq. (5)] exactly.
        ``overrides`` are other fields (e.g. ``h``, ``smooth_scheme``)."""
        base = dict(restitution_threshold=0.0, persistent_plastic=False,
                    contact_hold_acc=0.0, contact_gap_rate=0.0)
        base.update(overrides)
        return cls(**base)

    @property
    def impact_law(self) -> str:
        """``"ours"`` or ``"standard"`` if the impact-law fields equal one of
        :data:`IMPACT_LAW_PRESETS`, else ``"custom"``."""
        fields = ("restitution_threshold", "persistent_plastic", "contact_hold_acc",
                  "contact_gap_rate")
        for name, preset in IMPACT_LAW_PRESETS.items():
            if all(getattr(self, f) == getattr(preset, f) for f in fields):
                return name
        return "custom"


#: The named impact laws (the other fields at their defaults; vary them with
#: ``dataclasses.replace``):
#:
#: * ``"ours"`` — the default :class:`SimConfig`: no restitution threshold, plastic
#:   persistent contacts, hold band 1 m/s^2 h^2, drift correction 0.5;
#: * ``"standard"`` — :meth:`SimConfig.standard_newton`: Newton's law on the whole index set,
#:   as Siconos's ``MoreauJeanOSI`` + ``NewtonImpactNSL``.
IMPACT_LAW_PRESETS: dict[str, SimConfig] = {}
IMPACT_LAW_PRESETS["ours"] = SimConfig()
IMPACT_LAW_PRESETS["standard"] = SimConfig.standard_newton()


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


def _feasible_points(normals: np.ndarray, offsets: np.ndarray) -> list[np.ndarray]:
    """The candidates for the point nearest the origin of ``{p : N p >= c}`` that are in
    the set: the origin, the projection of the origin on each wall line, and the corner of
    each pair of lines. The nearest point of a non-empty polygon lies in its interior (the
    origin), on an edge (the projection on that edge's line) or at a vertex (a corner), so
    the list is empty iff the set is."""
    m = offsets.shape[0]
    cands = [np.zeros(2)] + [offsets[i] * normals[i] for i in range(m)]
    for i, j in itertools.combinations(range(m), 2):
        R = normals[[i, j]]
        if abs(np.linalg.det(R)) > 1e-12:
            cands.append(np.linalg.solve(R, offsets[[i, j]]))
    tol = 1e-9 * max(1.0, float(np.abs(offsets).max(initial=0.0)))
    return [p for p in cands if np.all(normals @ p - offsets >= -tol)]


def check_wall_set(walls, reach: float = math.inf) -> None:
    """Refuse a wall set whose admissible set ``{p : gap_i(p) >= 0 for all i}`` is empty, or
    lies entirely beyond ``reach`` [m] from the base (no posture of the arm is admissible).

    Raises :class:`ConfigError` naming the walls (for an empty set, a smallest subset whose
    half-planes do not intersect: two, or three by Helly's theorem in the plane).
    """
    walls = tuple(walls)
    if not walls:
        return
    normals, offsets, _ = walls_to_arrays(walls)
    names = [w.name or f"wall {i}" for i, w in enumerate(walls)]
    feasible = _feasible_points(normals, offsets)
    if not feasible:
        culprit = list(range(len(walls)))
        for k in (2, 3):
            for sub in itertools.combinations(range(len(walls)), k):
                sub = list(sub)
                if not _feasible_points(normals[sub], offsets[sub]):
                    culprit = sub
                    break
            else:
                continue
            break
        listed = ", ".join(f"{names[i]!r} (normal {walls[i].normal}, offset "
                           f"{walls[i].offset:g})" for i in culprit)
        raise ConfigError(
            f"the walls admit no common position: the half-planes gap >= 0 of {listed} do "
            f"not intersect, so every state would penetrate one of them. Remove a wall or "
            f"move it (its normal points into the admissible side)."
        )
    nearest = min(feasible, key=lambda p: float(np.hypot(*p)))
    d = float(np.hypot(*nearest))
    if d > reach * (1.0 + 1e-12):
        raise ConfigError(
            f"the admissible set of the walls {', '.join(repr(x) for x in names)} is out of "
            f"the arm's reach: its point nearest the base, {np.round(nearest, 6).tolist()}, "
            f"is {d:.6g} m away and the arm reaches {reach:.6g} m, so every posture "
            f"penetrates a wall. Move the walls within reach or use longer links."
        )
