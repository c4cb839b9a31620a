"""Frozen configuration of the environments: the task, the action modes, the reward, the
model mismatch and the randomisation. Every field is a keyword of ``gym.make``.

Defaults live here only; the environment's docstring table is checked against them by a
test (``tests/test_envs_docs.py``).
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, fields, replace

from controllers.baselines import EXPERTS, expert_config_class
from controllers.scenarios import SCENARIOS
from sim.config import ArmConfig, Wall
from sim.errors import ConfigError

MODES = ("residual", "torque", "expert")
INITS = ("random", "scenario")
RENDER_MODES = (None, "rgb_array", "human")
#: What the reward's V (13) is measured against (the ``V_reference=`` keyword): the task's
#: schedule (q^nc projected on the walls, default) or the controller's own q_d.
V_REFERENCES = ("schedule", "controller")

#: Action scales [N m] per scenario and joint: ``residual`` and ``torque`` modes map the
#: action a in [-1, 1]^n to ``scale * a``. From expert episodes of the default env (three
#: seeds each, ``python benchmarks/expert_torques.py``), largest |u_expert| per joint:
#: floor (14.4, 4.9), corner (18.0, 8.5), corner3 (21.5, 14.1, 3.2) N m; RMS after the
#: first second (5.4, 1.4), (5.1, 2.0), (5.6, 3.5, 0.66) N m; floor_elbow (issue 32,
#: period means, seeds 0-2): largest (19.1, 6.4, 5.9), RMS (4.9, 2.1, 0.84) N m. The
#: residual scale covers the gravity error of a +60 % payload at the tip (about 3.8 and
#: 1.8 N m on the two joints of TwoLinkFloor) with margin; the torque scale is about 1.5x
#: the largest expert torque, so that a pure-RL policy can reproduce the expert without
#: saturating.
ACTION_SCALES = {
    "floor": {"residual": (5.0, 2.5), "torque": (22.0, 8.0)},
    "corner": {"residual": (5.0, 2.5), "torque": (27.0, 13.0)},
    "corner3": {"residual": (5.0, 3.0, 1.0), "torque": (32.0, 21.0, 5.0)},
    "floor_elbow": {"residual": (5.0, 3.0, 1.0), "torque": (29.0, 10.0, 9.0)},
}


def _check_number(name, v, *, lo=None, hi=None, lo_open=False, integer=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{name} must be a number, got {type(v).__name__} {v!r}.")
    v = float(v)
    if not math.isfinite(v):
        raise ConfigError(f"{name} must be finite, got {v}.")
    if integer and v != int(v):
        raise ConfigError(f"{name} must be an integer, got {v}.")
    if lo is not None and (v <= lo if lo_open else v < lo):
        rel = ">" if lo_open else ">="
        raise ConfigError(f"{name} must be {rel} {lo}, got {v}.")
    if hi is not None and v > hi:
        raise ConfigError(f"{name} must be <= {hi}, got {v}.")
    return int(v) if integer else v


#: Largest wall offset |δ| of the geometry mismatch [m] (half the circles' radii).
MAX_WALL_OFFSET = 0.05
#: Largest wall tilt |α| of the geometry mismatch [rad] (15 degrees).
MAX_WALL_TILT = math.radians(15.0)


def _check_per_wall(name, v, limit, unit):
    """A number, or a tuple of numbers (one per wall), each in [-limit, limit]."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        values, scalar = (v,), True
    else:
        try:
            values, scalar = tuple(v), False
        except TypeError:
            raise ConfigError(f"{name} must be a number or a tuple of numbers (one per wall) "
                              f"[{unit}], got {type(v).__name__} {v!r}.") from None
    out = []
    for i, x in enumerate(values):
        label = name if scalar else f"{name}[{i}]"
        x = _check_number(label, x)
        if abs(x) > limit:
            raise ConfigError(f"{label} must be in [-{limit:.4g}, {limit:.4g}] {unit}, got {x:g}. "
                              + ("Give it in metres (0.01 = 1 cm)." if unit == "m" else
                                 "Give it in radians (math.radians(3) = 0.0524)."))
        out.append(x)
    return out[0] if scalar else tuple(out)


def _check_choice(name, v, choices):
    if v not in choices:
        close = difflib.get_close_matches(str(v), [str(c) for c in choices], n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"{name} must be one of {list(choices)}, got {v!r}.{hint}")
    return v


def check_expert_config(expert: str, cfg):
    """``cfg`` (a config object or a dict of its fields) as the config of ``expert``."""
    cls = expert_config_class(expert)
    if cls is None:
        raise ConfigError(
            f"expert_config sets the gains of a baseline law, but expert {expert!r} (the "
            f"[MB08] law) takes its gains from the scenario's ControllerConfig; got "
            f"expert_config={cfg!r}. Drop expert_config, or choose expert "
            f"'mb08_adaptive', 'impedance' or 'hybrid'.")
    if isinstance(cfg, dict):
        names = [f.name for f in fields(cls)]
        for key in cfg:
            if key not in names:
                close = difflib.get_close_matches(str(key), names, n=1)
                hint = f" Did you mean {close[0]!r}?" if close else ""
                raise ConfigError(f"expert_config: {cls.__name__} has no field {key!r}; its "
                                  f"fields are {names}.{hint}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()})
    if not isinstance(cfg, cls):
        raise ConfigError(f"expert_config of expert {expert!r} must be an instance of "
                          f"{cls.__name__} or a dict of its fields, got "
                          f"{type(cfg).__name__} {cfg!r}.")
    return cfg


def _check_bool(name, v):
    if not isinstance(v, bool):
        raise ConfigError(f"{name} must be True or False, got {type(v).__name__} {v!r}.")
    return v


@dataclass(frozen=True)
class MismatchConfig:
    """How the true plant differs from the controller's nominal model.

    Attributes
    ----------
    payload: a point mass at the end effector, as a fraction of the last link's mass
        (0.5: +50 %), modelled exactly in M and G (:meth:`sim.ArmConfig.with_tip_mass`).
    mass_scale: true / nominal factor per link mass (and inertia), ``()`` for none.
    restitution: the true restitution coefficient e of every wall (``None``: nominal).
    payload_range: with ``randomize``, the payload fraction is drawn uniformly here.
    mass_range: with ``randomize``, each mass factor is drawn in [1 - r, 1 + r].
    restitution_range: with ``randomize``, e is drawn uniformly here.
    mu: the true Coulomb friction coefficient of every wall (``None``: frictionless, the
        nominal model; the controller is friction-blind in every case, as [MB08] is).
        With ``randomize``, each wall's μ is drawn independently and uniformly in
        ``mu_range``. The frictional contact is :mod:`sim.friction` (docs/friction.md).
    mu_range: with ``randomize``, the range of each wall's μ.
    wall_offset: the true walls displaced along their nominal normals [m] (> 0: into the
        admissible side, the wall closer: contact comes earlier; < 0: farther), one number
        for every wall or one per wall (``None``: the nominal walls). The controller keeps
        its nominal walls (docs/geometry.md). With ``randomize``, each wall's offset is
        drawn independently and uniformly in [-wall_offset_range, wall_offset_range].
    wall_tilt: the true walls' normals turned by this angle [rad] (> 0: counter-clockwise)
        about the pivot, the nominal wall's point nearest the circle's centre (moved by the
        offset); one number or one per wall (``None``: not tilted). With ``randomize``,
        drawn per wall uniformly in [-wall_tilt_range, wall_tilt_range].
    wall_offset_range: δ, the half-width of the drawn offsets [m], in [0, MAX_WALL_OFFSET].
    wall_tilt_range: α, the half-width of the drawn tilts [rad], in [0, MAX_WALL_TILT].
    """

    payload: float = 0.0
    mass_scale: tuple[float, ...] = ()
    restitution: float | None = None
    payload_range: tuple[float, float] = (0.0, 0.6)
    mass_range: float = 0.2
    restitution_range: tuple[float, float] = (0.5, 0.9)
    mu: float | None = None
    mu_range: tuple[float, float] = (0.0, 0.5)
    wall_offset: float | tuple[float, ...] | None = None
    wall_tilt: float | tuple[float, ...] | None = None
    wall_offset_range: float = 0.01
    wall_tilt_range: float = math.radians(3.0)

    def __post_init__(self):
        _check_number("payload", self.payload, lo=0.0)
        try:
            ms = tuple(_check_number(f"mass_scale[{i}]", v, lo=0.0, lo_open=True)
                       for i, v in enumerate(self.mass_scale))
        except TypeError as exc:
            raise ConfigError(f"mass_scale must be a tuple of numbers, got "
                              f"{self.mass_scale!r}.") from exc
        object.__setattr__(self, "mass_scale", ms)
        if self.restitution is not None:
            _check_number("restitution", self.restitution, lo=0.0, hi=1.0)
        if self.mu is not None:
            object.__setattr__(self, "mu", _check_number("mu", self.mu, lo=0.0))
        for name, rng, lo, hi in (("payload_range", self.payload_range, 0.0, None),
                                  ("restitution_range", self.restitution_range, 0.0, 1.0),
                                  ("mu_range", self.mu_range, 0.0, None)):
            if len(tuple(rng)) != 2:
                raise ConfigError(f"{name} must be a pair (low, high), got {rng!r}.")
            a = _check_number(f"{name}[0]", rng[0], lo=lo, hi=hi)
            b = _check_number(f"{name}[1]", rng[1], lo=lo, hi=hi)
            if b < a:
                raise ConfigError(f"{name} must be (low, high) with low <= high, got {rng!r}.")
            object.__setattr__(self, name, (a, b))
        _check_number("mass_range", self.mass_range, lo=0.0, hi=0.9)
        for name, limit, unit in (("wall_offset", MAX_WALL_OFFSET, "m"),
                                  ("wall_tilt", MAX_WALL_TILT, "rad")):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, _check_per_wall(name, v, limit, unit))
            rng = _check_number(f"{name}_range", getattr(self, f"{name}_range"))
            if not 0.0 <= rng <= limit:
                raise ConfigError(
                    f"{name}_range must be in [0, {limit:.4g}] {unit} (the half-width of the "
                    f"draw per wall in [-r, r]), got {rng:g}. "
                    + ("Give it in metres, e.g. 0.01 for 1 cm." if unit == "m" else
                       "Give it in radians, e.g. math.radians(3) = 0.0524 for 3 degrees."))
            object.__setattr__(self, f"{name}_range", rng)

    @property
    def has_payload(self) -> bool:
        return self.payload > 0.0

    @property
    def has_friction(self) -> bool:
        """Whether the true walls have Coulomb friction (``mu`` is given)."""
        return self.mu is not None

    @property
    def has_geometry(self) -> bool:
        """Whether the true walls are elsewhere than the controller's (``wall_offset`` or
        ``wall_tilt`` is given)."""
        return self.wall_offset is not None or self.wall_tilt is not None

    def plant(self, arm: ArmConfig, walls, *, payload=None, mass_scale=None,
              restitution=None, mu=None, wall_offset=None, wall_tilt=None,
              pivot=None) -> tuple[ArmConfig, tuple[Wall, ...]]:
        """The true arm and walls for these (or the given, randomised) values; ``mu``,
        ``wall_offset`` and ``wall_tilt`` are one value for every wall or a sequence of one
        per wall. ``pivot`` (2,) [m]: the point about which the walls are tilted (each
        wall turns about its point nearest to it; the env passes the circle's centre)."""
        payload = self.payload if payload is None else payload
        mass_scale = self.mass_scale if mass_scale is None else mass_scale
        restitution = self.restitution if restitution is None else restitution
        mu = self.mu if mu is None else mu
        offsets = self.per_wall("wall_offset", wall_offset, len(walls))
        tilts = self.per_wall("wall_tilt", wall_tilt, len(walls))
        if offsets is not None or tilts is not None:
            m = len(walls)
            offsets = (0.0,) * m if offsets is None else offsets
            tilts = (0.0,) * m if tilts is None else tilts
            walls = tuple(w.displaced(d, a, pivot) for w, d, a in zip(walls, offsets, tilts))
        if mass_scale:
            if len(mass_scale) != arm.n:
                raise ConfigError(f"mass_scale needs one factor per link (n = {arm.n}), got "
                                  f"{len(mass_scale)}: {mass_scale}.")
            arm = replace(arm, masses=tuple(m * k for m, k in zip(arm.masses, mass_scale)),
                          inertias=tuple(i * k for i, k in zip(arm.inertias, mass_scale)))
        if payload:
            arm = arm.with_tip_mass(payload * arm.masses[-1])
        if restitution is not None:
            walls = tuple(replace(w, e=float(restitution)) for w in walls)
        if mu is not None:
            walls = tuple(walls)
            mus = (mu,) * len(walls) if isinstance(mu, (int, float)) else tuple(mu)
            if len(mus) != len(walls):
                raise ConfigError(f"mu needs one coefficient per wall ({len(walls)}), got "
                                  f"{len(mus)}: {mus}.")
            walls = tuple(replace(w, mu=float(k)) for w, k in zip(walls, mus))
        return arm, tuple(walls)

    def per_wall(self, name: str, value, m: int) -> tuple[float, ...] | None:
        """``value`` (default: this config's ``name``, ``wall_offset`` or ``wall_tilt``) as
        one float per wall of ``m`` (``None``: not given)."""
        value = getattr(self, name) if value is None else value
        if value is None:
            return None
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return (float(value),) * m
        value = tuple(float(v) for v in value)
        if len(value) != m:
            raise ConfigError(f"{name} needs one value per wall ({m}), got {len(value)}: "
                              f"{value}. Give one number for every wall, or {m}.")
        return value


#: Named mismatch presets (the ``mismatch=`` keyword).
MISMATCH_PRESETS = {
    "payload": MismatchConfig(payload=0.5),
    "masses": MismatchConfig(mass_scale=(1.2, 0.8, 1.2)),
    "restitution": MismatchConfig(restitution=0.9),
    "all": MismatchConfig(payload=0.5, mass_scale=(1.2, 0.8, 1.2), restitution=0.9),
    # issue 17: Coulomb friction at every wall, hidden from the friction-blind controller
    # (mu = 0.25 fixed; with randomize, each wall's mu is drawn in [0, 0.5])
    "friction": MismatchConfig(mu=0.25),
    # issue 31: the walls are not where the controller's model puts them. Fixed: every wall
    # 1 cm closer (into the admissible side) and tilted by +3 degrees; with randomize, each
    # wall's offset in [-1, 1] cm and tilt in [-3, 3] degrees (docs/geometry.md)
    "geometry": MismatchConfig(wall_offset=0.01, wall_tilt=math.radians(3.0)),
}

#: The realistic case of issue 31: the walls mislocated (``geometry``), a payload and
#: wall friction, all hidden (``mismatch=GEOMETRY_ALL``; with randomize: the geometry's
#: ranges, payload in [0, 60 %], each wall's μ in [0, 0.5]). Not a named preset: the
#: presets other than ``friction`` are frictionless (tests/test_envs_friction.py).
GEOMETRY_ALL = MismatchConfig(payload=0.5, mu=0.25, wall_offset=0.01,
                              wall_tilt=math.radians(3.0))


def mismatch_preset(name) -> MismatchConfig | None:
    """The preset ``name`` (``None`` for no mismatch, or a MismatchConfig as it is)."""
    if name is None or isinstance(name, MismatchConfig):
        return name
    if isinstance(name, str) and name in MISMATCH_PRESETS:
        return MISMATCH_PRESETS[name]
    close = difflib.get_close_matches(str(name), list(MISMATCH_PRESETS), n=1)
    hint = f" Did you mean {close[0]!r}?" if close else ""
    raise ConfigError(f"unknown mismatch preset {name!r}; choose one of "
                      f"{sorted(MISMATCH_PRESETS)}, None, or a MismatchConfig.{hint}")


#: Largest ``observe_history`` (control periods kept in the observation).
MAX_HISTORY = 64


@dataclass(frozen=True)
class EnvConfig:
    """Every option of the environments (the keywords of ``gym.make``).

    See :class:`envs.ComplementarityArmEnv` for the meaning of each field; its
    "Arguments" table lists them with these defaults. ``expert`` is the law whose torque
    the modes combine with the action (:data:`controllers.baselines.EXPERTS`); the [MB08]
    controller runs in its shadow in any case, so the phase, q_d and V (13) observed and
    rewarded are the [MB08] controller's for every expert.
    """

    scenario: str = "floor"
    mode: str = "residual"
    expert: str = "mb08"
    expert_config: object = None
    control_period: float = 0.01
    h: float | None = None
    cycles: int = 2
    residual_scale: tuple[float, ...] | None = None
    torque_scale: tuple[float, ...] | None = None
    expert_obs: bool = True
    observe_params: bool = False
    observe_integral: bool = False
    integral_tau: float = 1.0
    observe_history: int = 0
    mismatch: str | MismatchConfig | None = None
    oracle: bool = False
    randomize: bool = False
    init: str = "random"
    init_offset: float = 0.01
    V_ref: float = 1e-3
    V_reference: str = "schedule"
    reward_time: float = 0.1
    w_lyapunov: float = 1.0
    w_effort: float = 0.0
    w_impacts: float = 0.0
    w_penetration: float = 0.0
    w_force: float = 0.0
    w_contact: float = 4.0
    lift_force: float = 10.0
    divergence_V: float = 100.0
    singular_tol: float = 0.02
    render_mode: str | None = None
    render_size: int = 480

    def __post_init__(self):
        _check_choice("scenario", self.scenario, list(SCENARIOS))
        _check_choice("mode", self.mode, MODES)
        _check_choice("expert", self.expert, EXPERTS)
        if self.expert_config is not None:
            object.__setattr__(self, "expert_config",
                               check_expert_config(self.expert, self.expert_config))
        _check_number("control_period", self.control_period, lo=0.0, lo_open=True)
        h = self.sim_h
        _check_number("h", h, lo=0.0, lo_open=True)
        ratio = self.control_period / h
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ConfigError(
                f"control_period must be a whole number of simulator steps h: got "
                f"control_period = {self.control_period} s and h = {h} s (ratio {ratio:.6g}). "
                f"Use e.g. control_period = {max(1, round(ratio)) * h:g} s.")
        _check_number("cycles", self.cycles, lo=1, integer=True)
        object.__setattr__(self, "cycles", int(self.cycles))
        n = SCENARIOS[self.scenario].arm.n
        for name in ("residual_scale", "torque_scale"):
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                v = (v,) * n
            try:
                v = tuple(_check_number(f"{name}[{i}]", x, lo=0.0) for i, x in enumerate(v))
            except TypeError as exc:
                raise ConfigError(f"{name} must be a number or a tuple of {n} numbers [N m], "
                                  f"got {v!r}.") from exc
            if len(v) != n:
                raise ConfigError(f"{name} must have one entry per joint (n = {n}), got "
                                  f"{len(v)}: {v}.")
            object.__setattr__(self, name, v)
        for name in ("expert_obs", "observe_params", "observe_integral", "oracle",
                     "randomize"):
            _check_bool(name, getattr(self, name))
        _check_number("integral_tau", self.integral_tau, lo=0.0, lo_open=True)
        object.__setattr__(self, "observe_history", _check_number(
            "observe_history", self.observe_history, lo=0, hi=MAX_HISTORY, integer=True))
        mm = mismatch_preset(self.mismatch)
        if self.randomize and mm is None:
            raise ConfigError(
                "randomize=True draws the parameters of a mismatch preset at every reset, but "
                "mismatch is None. Give e.g. mismatch='payload' (payload in "
                f"{MISMATCH_PRESETS['payload'].payload_range} of the last link's mass).")
        if mm is not None and mm.mass_scale and len(mm.mass_scale) < n:
            raise ConfigError(f"mismatch mass_scale has {len(mm.mass_scale)} factors for a "
                              f"{n}-link arm.")
        walls = SCENARIOS[self.scenario].walls
        if mm is not None and mm.has_geometry and any(
                not w.points[0].is_tip(n) for w in walls):
            raise ConfigError(
                f"mismatch {self.mismatch!r} moves the walls, but scenario "
                f"{self.scenario!r} has a wall on another point than the tip "
                f"({', '.join(w.name for w in walls if not w.points[0].is_tip(n))}): the "
                f"reward's and the statistics' task frame of the true walls maps the tip's "
                f"position only (issue 31), not yet a wall on the elbow (issue 32). Use "
                f"mismatch='payload', 'masses', 'restitution', 'friction' or 'all' with "
                f"this id.")
        _check_choice("init", self.init, INITS)
        _check_number("init_offset", self.init_offset, lo=0.0, hi=0.05)
        _check_number("V_ref", self.V_ref, lo=0.0, lo_open=True)
        _check_choice("V_reference", self.V_reference, V_REFERENCES)
        _check_number("reward_time", self.reward_time, lo=0.0, lo_open=True)
        for name in ("w_lyapunov", "w_effort", "w_impacts", "w_penetration", "w_force",
                     "w_contact"):
            _check_number(name, getattr(self, name), lo=0.0)
        _check_number("divergence_V", self.divergence_V, lo=0.0, lo_open=True)
        _check_number("lift_force", self.lift_force, lo=0.0)
        _check_number("singular_tol", self.singular_tol, lo=0.0, hi=0.5)
        _check_choice("render_mode", self.render_mode, RENDER_MODES)
        _check_number("render_size", self.render_size, lo=64, hi=4096, integer=True)

    # -- derived -------------------------------------------------------------------------
    @property
    def sim_h(self) -> float:
        """The simulator's time step [s] (the scenario's unless ``h`` is given)."""
        return SCENARIOS[self.scenario].sim.h if self.h is None else self.h

    @property
    def n_sub(self) -> int:
        """Simulator steps per control period."""
        return int(round(self.control_period / self.sim_h))

    @property
    def max_steps(self) -> int:
        """Environment steps per episode (``cycles`` periods of the target)."""
        period = SCENARIOS[self.scenario].reference.period
        return int(round(self.cycles * period / self.control_period))

    @property
    def mismatch_config(self) -> MismatchConfig | None:
        return mismatch_preset(self.mismatch)

    @property
    def action_scale(self) -> tuple[float, ...]:
        """Torque per unit action [N m] of the mode in force (zeros for ``expert``)."""
        n = SCENARIOS[self.scenario].arm.n
        if self.mode == "expert":
            return (0.0,) * n
        given = self.residual_scale if self.mode == "residual" else self.torque_scale
        return given if given is not None else ACTION_SCALES[self.scenario][self.mode][:n]


def make_config(owner: str = "make_config", /, **kwargs) -> EnvConfig:
    """An :class:`EnvConfig` from keywords.

    An unknown keyword raises ``TypeError`` in Python's own wording,
    ``"<owner>() got an unexpected keyword argument 'NAME'"`` (libraries such as TorchRL
    probe optional keywords like ``frameskip`` and recognise an unsupported one by that
    phrase), followed by the closest valid name and the list of valid ones. ``owner`` is
    the callable that received the keywords, e.g. ``"ComplementarityArmEnv.__init__"``."""
    valid = [f.name for f in fields(EnvConfig)]
    for key in kwargs:
        if key not in valid:
            close = difflib.get_close_matches(key, valid, n=1)
            hint = f" Did you mean {close[0]!r}?" if close else ""
            raise TypeError(f"{owner}() got an unexpected keyword argument {key!r}."
                            f"{hint} Valid environment options: {', '.join(valid)}.")
    return EnvConfig(**kwargs)
