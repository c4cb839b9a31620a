"""Controller baselines with the [MB08] controller's interface (issue 15).

Each baseline is an *expert* law of the compiled closed loop
(:func:`controllers.loop.closed_loop_steps`): at every substep the [MB08] controller runs
first, in the shadow, with its nominal model (as in ``TorqueMode.TORQUE``), so that its
phase, q_d, q_d*, s and V (13) stay defined and every baseline is scored on the same
∫V dt; then, when the law is not ``"mb08"``, :func:`baseline_torque` overwrites the expert
torque ``u_expert`` with the baseline's. The torque mode (expert, residual, torque) then
applies on top, so residual RL can sit on any expert.

Experts (:data:`EXPERTS`):

* ``"mb08"``: the paper's law [MB08, (10)-(26)] (the default; nothing below runs).
* ``"mb08_adaptive"``: the same switching law with the model terms replaced by the
  Slotine–Li regressor, ``U_nc = Y(theta, dtheta, v_r, a_r) pi_hat - gamma1 Jq^T s_bar``
  [MB08, eq. (12)] (Slotine & Li 1987, "On the adaptive control of robot manipulators",
  IJRR 6(3); *Applied Nonlinear Control*, 1991, §9.2), adaptation
  ``d pi_hat/dt = -Gamma Y^T Jq^{-1} s`` with a physical projection, and the force control
  of (19)-(23) computed on the *estimated* model (M^{-1}, C dtheta + G of pi_hat). See
  :class:`AdaptiveConfig` for the phases in which pi_hat adapts, and why.
* ``"impedance"``: Cartesian impedance control with gravity compensation (Hogan 1985,
  "Impedance control: an approach to manipulation", ASME J. Dyn. Syst. Meas. Control 107;
  the stiffness-and-damping form without inertia shaping):
  ``u = Jq^T (K (q_ref - q) + D (dq_ref - dq) - lambda_d sum_{i on wall} e_i) + G(theta)``
  with ``q_ref`` the circle projected onto the admissible set, the push commanded while
  the projected circle lies on the wall. No approach, impact or take-off design.
* ``"hybrid"``: Raibert & Craig 1981 ("Hybrid position/force control of manipulators",
  ASME J. Dyn. Syst. Meas. Control 103) with computed torque: the selection matrix is
  diagonal in the paper coordinates (the wall normals are coordinate axes of q); on a
  wall on which contact is detected (while the circle is outside it) the normal
  direction is force controlled until the circle re-enters (feed-forward lambda_d plus
  an integral of the force error), every other direction position controlled,
  ``ddq_cmd = ddq_ref + k_d (dq_ref - dq) + k_p (q_ref - q)`` on the circle q^nc itself,
  and ``u = M a + C dtheta + G - sum_i H_i lambda_cmd,i`` with
  ``a = Jq^{-1} (ddq_cmd - dJq dtheta)`` on the nominal model. No transition design.

The baselines are compiled only when used: the closed loop that runs them
(``controllers.entries.CLOSED_LOOP_BASELINE``, a C function called by address) is
separate from the [MB08]-only one (``CLOSED_LOOP``), which passes the inlined no-op
:func:`controllers.loop.no_baseline` instead of :func:`baseline_torque`; the drivers pick
one by ``ci[3]``.

The baselines' arrays live in a section of the controller's float buffer after the
[MB08] controller's (:data:`BASE_FLOAT_FIELDS`); ``ci[3]`` holds the law
(:data:`LAW_MB08`, ...) and ``ci[4]`` the offset of that section.
"""

from __future__ import annotations

import difflib
import math
from collections import namedtuple
from dataclasses import dataclass, fields
from types import SimpleNamespace

import numpy as np

from controllers.law import _force_control, reference_at
from controllers.packing import unpack_controller
from controllers.phases import Phase
from controllers.regressor import ParameterBounds, joint_regressor, link_parameters, \
    project_parameters_into
from sim.errors import ConfigError
from sim.jit import callee, expanded, inlined
from sim.layout import buf_view
from sim.linalg import cholesky, lu_solve
from sim.model import KIND_ARM, ModelParams, ModelWork, coriolis_vector, gravity_vector, \
    kinematics, mass_matrix

#: The experts of the environments and of the closed loop (``expert=`` keyword).
EXPERTS = ("mb08", "mb08_adaptive", "impedance", "hybrid")
#: Values of ``ci[3]`` (index in :data:`EXPERTS`).
LAW_MB08 = 0
LAW_ADAPTIVE = 1
LAW_IMPEDANCE = 2
LAW_HYBRID = 3
#: Scalars of a law (``law_params``): their meaning depends on the law (see the configs).
N_LAW_PARAMS = 8
#: Bits of ``AdaptiveConfig.adapt_phases`` (1 << Phase).
_PHASE_NAMES = tuple(p.name.lower() for p in Phase)


def check_expert(expert) -> str:
    """``expert`` if it names a law of :data:`EXPERTS`, else a ConfigError with the valid
    values and the closest one."""
    if isinstance(expert, str) and expert in EXPERTS:
        return expert
    close = difflib.get_close_matches(str(expert), EXPERTS, n=1)
    hint = f" Did you mean {close[0]!r}?" if close else ""
    raise ConfigError(f"expert must be one of {list(EXPERTS)}, got {expert!r}.{hint}")


def _finite_pos(owner, name, v, *, allow_zero=False):
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{owner}.{name} must be a number, got {type(v).__name__} {v!r}.")
    v = float(v)
    if not math.isfinite(v) or (v < 0.0 if allow_zero else v <= 0.0):
        rel = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{owner}.{name} must be a finite number {rel}, got {v}.")
    return v


@dataclass(frozen=True)
class AdaptiveConfig:
    """The adaptive [MB08] law (``expert="mb08_adaptive"``).

    Attributes
    ----------
    gain: Gamma, the adaptation gain, diagonal: one number for every entry of ``pi``, or
        per link ``(mass, first moment, inertia about the joint)`` gains (a 3-tuple, the
        same for every link) [units of pi^2 / (J s)]. Default 10, chosen on the training
        seeds of TwoLinkFloor (docs/adaptive.md, "Gamma"); the payload-convergence test
        on the free circle uses (3, 3, 100) (ibid.).
    adapt_phases: the phases of the shadow [MB08] controller in which pi_hat adapts.
        Default ``("free", "approach", "constrained")``. The argument:

        * free motion and the approach ([tau0, t0)): the law is U_nc on q_d (= q_d*
          on the approach, s_bar = s), the closed loop is M_q ds/dt + C_q s + gamma1 s =
          Y_q pi_tilde, and ``V + 1/2 pi_tilde' Gamma^{-1} pi_tilde`` has the derivative
          ``-gamma1 (|dq_tilde|^2 + gamma2^2 |q_tilde|^2) <= 0`` [MB08, (13)] (Slotine–Li).
        * impacts ([t0, t_f]): frozen. V jumps at every impact [MB08, (34)-(37)] by an
          amount that no parameter explains (the restitution, not M, C, G), and the input
          feeds back s_bar (on q_d*) while s is built on q_d: the cross term that cancels
          Y_q pi_tilde is gone, so the Lyapunov argument does not hold there, and the
          velocity jumps would drive pi_hat by impulses of the contact, not of the model.
        * constrained ([t_f, t_d]): adapts on the tangential part of s only. On the wall
          q_p = 0, so s_p = 0 exactly and the contact force enters only the normal rows:
          with s_p = 0 the same cancellation holds, and the tangential motion along the
          wall is the excitation. The normal components (the integrator's residual
          penetration and rebounds) are zeroed, so that the wall's reaction is not learned
          as a model error. Substeps after an impact (``lam_ok`` false) are frozen.
        * take-off: frozen (short, epsilon; the released wall's force decays by design).
    m_min, m_max, I_min, J_max, com_max: the projection's set (``ParameterBounds``
        of :mod:`controllers.regressor`): per link a mass in [m_min, m_max] [kg], a centre of
        mass within com_max [m] of the joint, an inertia about the centre of mass >= I_min
        and about the joint <= J_max [kg m^2]. ``None`` (the default): from the
        controller's model when the expert is set, with k = ``bound_factor``:
        ``m_min = m/k``, ``m_max = k m``, ``com_max = l`` (the link's length),
        ``J_max = k (I + m l^2)`` (so that ``J_max >= m_max com_max^2``); ``I_min`` is 0.
        Why bounded: the Slotine–Li law alone lets pi_hat drift under any unmodelled,
        bounded input (a residual policy, friction, noise), and the estimate then leaves
        every physical body. Measured: under random residual actions on TwoLinkFloor the
        last link's mass fell to its floor while its first moment grew, J = h^2/m was
        raised without bound, and the torque overflowed within 10 periods. A bounded
        projection is the standard cure (Ioannou & Sun 1996, §8.5); a payload up to
        k - 1 times the last link's mass (at its tip) stays inside the set.
    bound_factor: k above (> 1).
    leakage: sigma of the leakage (sigma-modification, Ioannou & Kokotovic 1983; Ioannou &
        Sun 1996, ch. 8): ``d pi_hat/dt = -Gamma (Y^T Jq^{-1} s + sigma (pi_hat - pi_0))``
        with pi_0 the controller's model at reset [1/s per unit of Gamma, >= 0]. Default
        0, the plain Slotine–Li law (every id but the elbow's was measured with it).
        Why: the projection bounds pi_hat but does not stop it from wandering inside the
        set along the directions that the motion does not excite; a circle in free motion
        excites a few combinations of the 3n entries, and the constrained phases' force
        control reads others (M(pi_hat)^{-1} in the Delassus matrix, G(pi_hat) in
        lambda_d). The leak pulls the unexcited directions back to the nominal model at
        the rate sigma Gamma, at the price of a bias of order ``sigma |pi - pi_0|`` on
        the excited ones. Measured on ThreeLinkFloorElbow (training seeds 0-7, Gamma
        10): sigma = 0 fails 8 of 8 episodes with the nominal model and 7 of 8 with the
        payload (transition_timeout: the elbow hovers a few mm above the floor through
        IMPACTS on a gravity estimate that drifted during its approach); sigma = 0.1 and
        1 fail none, but 1 biases the tracking (nominal: RMS error 32-35 mm against 21-23)
        (docs/multipoint.md). ``controllers.scenarios`` sets it per task
        (``Scenario.adaptive``).
    zero_held_normals: on the approach of a wall while others are already held (the
        second wall of a corner, the elbow while the tip pushes), adapt on s with the held
        walls' normal components zeroed, as the constrained phase does. Default False
        (the law every campaign so far was measured with: the approach adapts on the
        whole s). Why: a held wall that is not where the model says (issue 31's
        ``geometry``) leaves its gap at the true wall's offset d from the model's 0, so
        that s_p = gamma2 d on the whole approach of the next wall; the adaptation then
        integrates a constant error that no parameter explains and drifts
        (docs/geometry.md). With the flag, a step after an impact on a held wall
        (``lam_ok`` false) is frozen too, as in the constrained phase.
    """

    gain: float | tuple[float, float, float] = 10.0
    adapt_phases: tuple[str, ...] = ("free", "approach", "constrained")
    m_min: float | None = None
    m_max: float | None = None
    I_min: float = 0.0
    J_max: float | None = None
    com_max: float | None = None
    bound_factor: float = 4.0
    leakage: float = 0.0
    zero_held_normals: bool = False

    def __post_init__(self):
        _finite_pos("AdaptiveConfig", "leakage", self.leakage, allow_zero=True)
        if not isinstance(self.zero_held_normals, (bool, np.bool_)):
            raise ConfigError(f"AdaptiveConfig.zero_held_normals must be True or False, got "
                              f"{type(self.zero_held_normals).__name__} "
                              f"{self.zero_held_normals!r}.")
        g = self.gain
        gains = tuple(g) if isinstance(g, (tuple, list)) else (g,)
        if len(gains) not in (1, 3):
            raise ConfigError(f"AdaptiveConfig.gain must be a number or a 3-tuple (mass, "
                              f"first moment, inertia gains), got {g!r}.")
        gains = tuple(_finite_pos("AdaptiveConfig", "gain", x, allow_zero=True)
                      for x in gains)
        object.__setattr__(self, "gain", gains[0] if len(gains) == 1 else gains)
        phases = self.adapt_phases
        if isinstance(phases, str) or not all(isinstance(p, str) for p in phases):
            raise ConfigError(f"AdaptiveConfig.adapt_phases must be a tuple of phase names "
                              f"from {_PHASE_NAMES}, got {phases!r}.")
        for p in phases:
            if p not in _PHASE_NAMES:
                close = difflib.get_close_matches(p, _PHASE_NAMES, n=1)
                hint = f" Did you mean {close[0]!r}?" if close else ""
                raise ConfigError(f"AdaptiveConfig.adapt_phases: unknown phase {p!r}; "
                                  f"valid: {_PHASE_NAMES}.{hint}")
        object.__setattr__(self, "adapt_phases", tuple(phases))
        k = self.bound_factor
        if not (isinstance(k, (int, float)) and math.isfinite(k) and k > 1.0):
            raise ConfigError(f"AdaptiveConfig.bound_factor must be a finite number > 1, got "
                              f"{k!r}.")
        example = {"m_min": 1e-3, "m_max": 10.0, "I_min": 0.0, "J_max": 1.0, "com_max": 0.5}
        ParameterBounds(**{f: (example[f] if getattr(self, f) is None else getattr(self, f))
                           for f in example})  # validates the given ones

    def bounds(self, model) -> ParameterBounds:
        """The projection's set for the controller's model ``model`` (anything with the
        (n,) arrays ``l``, ``m``, ``I`` of :data:`sim.model.ModelParams`)."""
        k = self.bound_factor
        m = np.asarray(model.m, float)
        l_ = np.asarray(model.l, float)
        derived = {"m_min": m / k, "m_max": k * m, "com_max": l_,
                   "J_max": k * (np.asarray(model.I, float) + m * l_ * l_)}
        return ParameterBounds(**{f: (tuple(float(x) for x in derived[f])
                                      if getattr(self, f) is None else getattr(self, f))
                                  for f in ("m_min", "m_max", "J_max", "com_max")},
                               I_min=self.I_min)

    @property
    def phase_mask(self) -> int:
        return sum(1 << _PHASE_NAMES.index(p) for p in set(self.adapt_phases))

    def gains(self, n: int) -> np.ndarray:
        g = self.gain if isinstance(self.gain, tuple) else (self.gain,) * 3
        return np.tile(np.array(g, float), n)


@dataclass(frozen=True)
class ImpedanceConfig:
    """Cartesian impedance with gravity compensation (``expert="impedance"``, Hogan 1985).

    stiffness: K [N/m] (and N m/rad on the extra coordinates of n > 2 links); damping: D
    [N s/m]; force: lambda_d pushed along each wall's normal while on it [N] (default:
    [MB08]'s beta, 5 N). Defaults: the result of the gain search of
    ``tune`` in experiments/baselines.py on the training seeds of TwoLinkFloor
    (``results/baselines-TwoLinkFloor-tune.json``; docs/adaptive.md).
    """

    stiffness: float = 3200.0
    damping: float = 2.0 * 1.4 * math.sqrt(3200.0 * 4.0)  # damping ratio 1.4 on ~4 kg
    force: float = 5.0

    def __post_init__(self):
        for f in fields(self):
            _finite_pos("ImpedanceConfig", f.name, getattr(self, f.name))


@dataclass(frozen=True)
class HybridConfig:
    """Raibert–Craig hybrid position/force control with computed torque
    (``expert="hybrid"``, Raibert & Craig 1981).

    kp [1/s^2], kd [1/s]: the position loop ``ddq_cmd = ddq_ref + kd (dq_ref - dq) +
    kp (q_ref - q)``; ki_force [1/s]: integral gain of the force loop, ``lambda_cmd =
    lambda_d + ki_force ∫ (lambda_d - lambda) dt`` (0: feed-forward only); force: lambda_d
    [N] (default [MB08]'s beta). Defaults: the gain search of
    ``tune`` in experiments/baselines.py on the training seeds of TwoLinkFloor
    (``results/baselines-TwoLinkFloor-tune.json``); ki_force is not searched.
    """

    kp: float = 800.0
    kd: float = 2.0 * math.sqrt(800.0)  # damping ratio 1
    ki_force: float = 20.0
    force: float = 5.0

    def __post_init__(self):
        for f in fields(self):
            _finite_pos("HybridConfig", f.name, getattr(self, f.name),
                        allow_zero=f.name == "ki_force")


_CONFIGS = {"mb08_adaptive": AdaptiveConfig, "impedance": ImpedanceConfig,
            "hybrid": HybridConfig}


def expert_config_class(expert: str):
    """The config class of ``expert`` (``None`` for ``"mb08"``, whose gains are the
    scenario's :class:`controllers.config.ControllerConfig`)."""
    return _CONFIGS.get(check_expert(expert))


def default_config(expert: str):
    """The default config of ``expert`` (``None`` for ``"mb08"``)."""
    expert = check_expert(expert)
    cls = _CONFIGS.get(expert)
    return None if cls is None else cls()


def law_params(expert: str, config) -> np.ndarray:
    """The ``law_params`` scalars of ``expert`` with ``config`` (see the configs)."""
    p = np.zeros(N_LAW_PARAMS)
    if expert == "mb08_adaptive":
        p[0] = config.phase_mask
        p[1] = config.leakage
        p[2] = 1.0 if config.zero_held_normals else 0.0
    elif expert == "impedance":
        p[0], p[1], p[2] = config.stiffness, config.damping, config.force
    elif expert == "hybrid":
        p[0], p[1], p[2], p[3] = config.kp, config.kd, config.ki_force, config.force
    return p


# ----------------------------------------------------------------------------------------
# the buffer section
# ----------------------------------------------------------------------------------------
# field name -> shape as a function of (n, m, mm); order = the order of unpack_baseline
BASE_FLOAT_FIELDS = (
    ("law_params", lambda n, m, mm: (N_LAW_PARAMS,)),
    ("pi_hat", lambda n, m, mm: (3 * n,)),         # the estimate (state)
    ("pi_hat0", lambda n, m, mm: (3 * n,)),        # its value at reset (the model's)
    ("adapt_gain", lambda n, m, mm: (3 * n,)),     # diagonal of Gamma
    ("m_min", lambda n, m, mm: (n,)),              # the projection's set
    ("m_max", lambda n, m, mm: (n,)),
    ("I_min", lambda n, m, mm: (n,)),
    ("J_max", lambda n, m, mm: (n,)),
    ("com_max", lambda n, m, mm: (n,)),
    ("Y", lambda n, m, mm: (n, 3 * n)),            # the regressor at the current state
    ("est_mass", lambda n, m, mm: (n,)),           # the estimated model (ModelParams)
    ("est_com", lambda n, m, mm: (n,)),
    ("est_inertia", lambda n, m, mm: (n,)),
    ("est_o", lambda n, m, mm: (n + 1, 2)),        # its ModelWork
    ("est_c", lambda n, m, mm: (n, 2)),
    ("est_phi", lambda n, m, mm: (n,)),
    ("est_dM", lambda n, m, mm: (n, n, n)),
    ("est_M", lambda n, m, mm: (n, n)),
    ("est_L", lambda n, m, mm: (n, n)),
    ("est_G", lambda n, m, mm: (n,)),
    ("saved_force", lambda n, m, mm: (3, mm)),     # the shadow's lam_d, lambda_target, a_takeoff
    ("saved_unc", lambda n, m, mm: (n,)),          # the shadow's U_nc
    ("force_int", lambda n, m, mm: (mm,)),         # ∫ (lambda_d - lambda) dt (hybrid, state)
    ("force_mode", lambda n, m, mm: (mm,)),        # 1: the wall's normal is force controlled
    ("q_ref", lambda n, m, mm: (n,)),              # the projected reference and scratch
    ("dq_ref", lambda n, m, mm: (n,)),
    ("ddq_ref", lambda n, m, mm: (n,)),
    ("v_adapt", lambda n, m, mm: (n,)),
    ("b_tmp", lambda n, m, mm: (n,)),
    ("est_cphi", lambda n, m, mm: (n,)),           # appended in issue 13: its ModelWork's
    ("est_sphi", lambda n, m, mm: (n,)),           # cos and sin of the link angles
)
#: Fields that hold configuration (kept by a reset); the others are state or scratch.
BASE_CONFIG_FIELDS = ("law_params", "pi_hat0", "adapt_gain", "m_min", "m_max", "I_min",
                      "J_max", "com_max")

BaseWork = namedtuple("BaseWork", [name for name, _ in BASE_FLOAT_FIELDS])


def base_layout(n: int, m: int, offset: int):
    """``(size, shapes)`` of the section starting at ``offset``: name -> ("f", off, shape)."""
    mm = max(m, 1)
    shapes, off = {}, offset
    for name, shp in BASE_FLOAT_FIELDS:
        s = shp(n, m, mm)
        shapes[name] = ("f", off, s)
        off += int(np.prod(s))
    return off - offset, shapes


def set_expert(pc, expert: str, config=None, row: int | None = None) -> None:
    """Make the packed controller ``pc`` (row ``row``) run ``expert`` with ``config``
    (``None``: the expert's default config)."""
    expert = check_expert(expert)
    if config is None:
        config = default_config(expert)
    cls = _CONFIGS.get(expert)
    if cls is not None and not isinstance(config, cls):
        raise ConfigError(f"the config of expert {expert!r} must be a {cls.__name__}, got "
                          f"{type(config).__name__}.")
    rows = range(pc.cf.shape[0]) if (pc.cf.ndim == 2 and row is None) else [row]
    n = int(pc.view("l", rows[0]).shape[0])
    kind = int((pc.ci if pc.ci.ndim == 1 else pc.ci[0])[2])
    if expert == "mb08_adaptive" and kind != KIND_ARM:
        raise ConfigError("expert 'mb08_adaptive' needs a planar n-link arm (its regressor "
                          "is the arm's), got a point-mass model. Use an ArmConfig, or "
                          "another expert.")
    for r in rows:
        ci = pc.ci if pc.ci.ndim == 1 else pc.ci[r]
        ci[3] = EXPERTS.index(expert)
        pc.view("law_params", r)[:] = law_params(expert, config)
        if expert == "mb08_adaptive":
            pc.view("adapt_gain", r)[:] = config.gains(n)
            model = SimpleNamespace(l=pc.view("l", r), m=pc.view("mass", r),
                                    I=pc.view("inertia", r))
            arrays = config.bounds(model).arrays(n)
            for name, a in zip(ParameterBounds.ARRAY_FIELDS, arrays, strict=True):
                pc.view(name, r)[:] = a
    reset_base(pc, row)


def set_base_model(pc, model_params: ModelParams, row: int | None = None) -> None:
    """pi_hat0: the parameters of the controller's model (the adaptation's start)."""
    if model_params.kind == KIND_ARM:
        pc.view("pi_hat0", row)[:] = link_parameters(model_params)


def reset_base(pc, row: int | None = None) -> None:
    """A fresh baseline memory: pi_hat = pi_hat0, no force integral, zero scratch."""
    rows = range(pc.cf.shape[0]) if (pc.cf.ndim == 2 and row is None) else [row]
    for r in rows:
        for name, _ in BASE_FLOAT_FIELDS:
            if name not in BASE_CONFIG_FIELDS:
                pc.view(name, r)[...] = 0.0
        pc.view("pi_hat", r)[:] = pc.view("pi_hat0", r)


@expanded
def unpack_baseline(cf, ci):
    """Named views of the baseline section (:data:`BASE_FLOAT_FIELDS`) as a BaseWork."""
    n = ci[0]
    m = ci[1]
    mm = m if m > 1 else 1
    o = ci[4]
    law_params_ = buf_view(cf, o, (N_LAW_PARAMS,))
    o += N_LAW_PARAMS
    pi_hat = buf_view(cf, o, (3 * n,))
    o += 3 * n
    pi_hat0 = buf_view(cf, o, (3 * n,))
    o += 3 * n
    adapt_gain = buf_view(cf, o, (3 * n,))
    o += 3 * n
    m_min = buf_view(cf, o, (n,))
    o += n
    m_max = buf_view(cf, o, (n,))
    o += n
    I_min = buf_view(cf, o, (n,))
    o += n
    J_max = buf_view(cf, o, (n,))
    o += n
    com_max = buf_view(cf, o, (n,))
    o += n
    Y = buf_view(cf, o, (n, 3 * n))
    o += 3 * n * n
    est_mass = buf_view(cf, o, (n,))
    o += n
    est_com = buf_view(cf, o, (n,))
    o += n
    est_inertia = buf_view(cf, o, (n,))
    o += n
    est_o = buf_view(cf, o, (n + 1, 2))
    o += 2 * (n + 1)
    est_c = buf_view(cf, o, (n, 2))
    o += 2 * n
    est_phi = buf_view(cf, o, (n,))
    o += n
    est_dM = buf_view(cf, o, (n, n, n))
    o += n * n * n
    est_M = buf_view(cf, o, (n, n))
    o += n * n
    est_L = buf_view(cf, o, (n, n))
    o += n * n
    est_G = buf_view(cf, o, (n,))
    o += n
    saved_force = buf_view(cf, o, (3, mm))
    o += 3 * mm
    saved_unc = buf_view(cf, o, (n,))
    o += n
    force_int = buf_view(cf, o, (mm,))
    o += mm
    force_mode = buf_view(cf, o, (mm,))
    o += mm
    q_ref = buf_view(cf, o, (n,))
    o += n
    dq_ref = buf_view(cf, o, (n,))
    o += n
    ddq_ref = buf_view(cf, o, (n,))
    o += n
    v_adapt = buf_view(cf, o, (n,))
    o += n
    b_tmp = buf_view(cf, o, (n,))
    o += n
    est_cphi = buf_view(cf, o, (n,))
    o += n
    est_sphi = buf_view(cf, o, (n,))
    return BaseWork(law_params_, pi_hat, pi_hat0, adapt_gain, m_min, m_max, I_min, J_max,
                    com_max, Y,
                    est_mass, est_com, est_inertia, est_o, est_c, est_phi, est_dM, est_M,
                    est_L, est_G, saved_force, saved_unc, force_int, force_mode, q_ref,
                    dq_ref, ddq_ref,
                    v_adapt, b_tmp, est_cphi, est_sphi)


# ----------------------------------------------------------------------------------------
# the laws (compiled)
# ----------------------------------------------------------------------------------------
@callee
def baseline_torque(cf, ci, switching_arr, theta, dtheta, contact, h, t, u):
    """The baseline's torque ``u`` (n,) at (t, theta, dtheta), after the shadow [MB08]
    controller's law filled its work arrays at the same state (``ci[3]``: the law).
    ``contact``: (m,) the previous step's contact flags; ``h``: the time step [s]."""
    (ctrl_model, ref, R, c, ctrl_params, ctrl_work, ctrl_model_work, ctrl_M, ctrl_L, ctrl_G,
     _u_expert, _u_apply, _u_external, _u_expert_mean, _impulse_sum, _acc, _v_scratch,
     _env_scalars, _impulse_t_sum) = unpack_controller(cf, ci)
    bw = unpack_baseline(cf, ci)
    switching = switching_arr[0]
    law = ci[3]
    if law == LAW_ADAPTIVE:
        _adaptive_law(ctrl_model, ref, ctrl_params, switching, ctrl_work, bw, theta, dtheta,
                      h, t, u)
    elif law == LAW_IMPEDANCE:
        _projected_reference(ref, R, c, ctrl_model.n, t, ctrl_work, bw)
        _impedance_law(ctrl_model.n, ref.t_exit.shape[0], ctrl_work, ctrl_G, bw, contact, u)
    elif law == LAW_HYBRID:
        # q^nc(t): the shadow law's, when it read the reference at t
        reference_at(ref, R, c, ctrl_model.n, t, ctrl_work, bw.q_ref, bw.dq_ref, bw.ddq_ref)
        _hybrid_law(ctrl_model, ctrl_model_work, ref.t_exit.shape[0], ctrl_work, ctrl_M,
                    ctrl_G, bw, contact, dtheta, h, u)


@inlined
def _adaptive_law(ctrl_model, ref, ctrl_params, switching, ctrl_work, bw, theta, dtheta, h,
                  t, u):
    """U = Y pi_hat - gamma1 Jq^T s_bar [MB08, eq. (12)] (+ the force control of (19)-(23)
    on the estimated model), then one explicit step of d pi_hat/dt = -Gamma Y^T Jq^{-1} s
    (Slotine & Li 1987) and the projection, in the phases of ``law_params[0]``."""
    n = ctrl_model.n
    m = ref.t_exit.shape[0]
    pi = bw.pi_hat
    for i in range(n):  # the estimated model (pi_hat is kept physical by the projection)
        mi = pi[3 * i]
        bw.est_mass[i] = mi
        bw.est_com[i] = pi[3 * i + 1] / mi
        bw.est_inertia[i] = pi[3 * i + 2] - pi[3 * i + 1] * pi[3 * i + 1] / mi
    est = ModelParams(ctrl_model.kind, n, ctrl_model.l, bw.est_mass, bw.est_com,
                      bw.est_inertia, ctrl_model.g)
    joint_regressor(est, theta, dtheta, ctrl_work.vr, ctrl_work.ar, bw.Y)
    g1 = ctrl_params.gamma1
    for i in range(n):
        s = 0.0
        for k in range(3 * n):
            s += bw.Y[i, k] * pi[k]
        for k in range(n):
            s -= g1 * ctrl_work.Jq[k, i] * ctrl_work.s_bar[k]
        bw.b_tmp[i] = s
        u[i] = s
    ph = switching.phase
    force = switching.active
    if ph == Phase.TAKEOFF:
        force = switching.active & ~switching.release
    if force != 0 or (ph == Phase.CONSTRAINED and switching.release != 0):
        est_work = ModelWork(bw.est_o, bw.est_c, bw.est_phi, bw.est_dM, bw.est_cphi,
                             bw.est_sphi)
        kinematics(est, theta, est_work)
        mass_matrix(est, est_work, bw.est_M)
        cholesky(bw.est_M, bw.est_L, n)
        gravity_vector(est, est_work, bw.est_G)
        # the shadow's outputs that its phase machine reads later are kept
        for i in range(m):
            bw.saved_force[0, i] = ctrl_work.lam_d[i]
            bw.saved_force[1, i] = ctrl_work.lambda_target[i]
            bw.saved_force[2, i] = ctrl_work.a_takeoff[i]
        for i in range(n):
            bw.saved_unc[i] = ctrl_work.unc[i]
            ctrl_work.unc[i] = bw.b_tmp[i]
        _force_control(est, ref, ctrl_params, t, dtheta, switching, ctrl_work, est_work,
                       bw.est_L, bw.est_G, u, force, ph)
        for i in range(m):
            ctrl_work.lam_d[i] = bw.saved_force[0, i]
            ctrl_work.lambda_target[i] = bw.saved_force[1, i]
            ctrl_work.a_takeoff[i] = bw.saved_force[2, i]
        for i in range(n):
            ctrl_work.unc[i] = bw.saved_unc[i]
    # adaptation
    mask = int(bw.law_params[0])
    if not (mask >> ph) & 1:
        return
    # on the wall s_p = 0: only the tangential part adapts (the constrained phase, and
    # with zero_held_normals the approach of another wall while these are held)
    held = ph == Phase.CONSTRAINED or (ph == Phase.APPROACH and bw.law_params[2] > 0.0)
    if held:
        for i in range(m):
            if (switching.active >> i) & 1 and ctrl_work.lam_ok[i] == 0:
                return  # an impact in the previous step: frozen
    for i in range(n):
        bw.b_tmp[i] = ctrl_work.s[i]
        if held and i < m and (switching.active >> i) & 1:
            bw.b_tmp[i] = 0.0
    lu_solve(ctrl_work.LU, ctrl_work.piv, bw.b_tmp, bw.v_adapt, n)  # Jq^{-1} s
    sigma = bw.law_params[1]
    for k in range(3 * n):
        y = 0.0
        for i in range(n):
            y += bw.Y[i, k] * bw.v_adapt[i]
        if sigma > 0.0:
            y += sigma * (pi[k] - bw.pi_hat0[k])
        pi[k] -= h * bw.adapt_gain[k] * y
    project_parameters_into(pi, bw.m_min, bw.m_max, bw.I_min, bw.J_max, bw.com_max)


@inlined
def _projected_reference(ref, R, c, n, t, ctrl_work, bw):
    """q^nc(t) projected onto the admissible set: the gap coordinates of the walls the
    circle is outside of set to 0 (with zero rates), into bw.q_ref, dq_ref, ddq_ref (q^nc
    through :func:`controllers.law.reference_at`: the shadow law's, when it read the
    reference at t)."""
    reference_at(ref, R, c, n, t, ctrl_work, bw.q_ref, bw.dq_ref, bw.ddq_ref)
    m = ref.t_exit.shape[0]
    for i in range(m):
        if bw.q_ref[i] < 0.0:
            bw.q_ref[i] = 0.0
            bw.dq_ref[i] = 0.0
            bw.ddq_ref[i] = 0.0


@inlined
def _on_wall(i, m, bw):
    """Wall i is force controlled (hybrid law, see :func:`_hybrid_law`)."""
    return i < m and bw.force_mode[i] != 0.0


@inlined
def _impedance_law(n, m, ctrl_work, ctrl_G, bw, contact, u):
    """u = Jq^T (K (q_ref - q) + D (dq_ref - dq) - lambda_d e_walls) + G (Hogan 1985).

    The push -lambda_d along a wall's normal is commanded whenever the projected reference
    lies on that wall (the task says "on the wall"), in contact or not: with the
    stiffness alone the end effector would only approach the wall asymptotically."""
    K = bw.law_params[0]
    D = bw.law_params[1]
    push = bw.law_params[2]
    for i in range(n):
        f = K * (bw.q_ref[i] - ctrl_work.q[i]) + D * (bw.dq_ref[i] - ctrl_work.dq[i])
        if i < m and bw.q_ref[i] <= 0.0:
            f -= push
        bw.b_tmp[i] = f
    for j in range(n):
        s = ctrl_G[j]
        for i in range(n):
            s += ctrl_work.Jq[i, j] * bw.b_tmp[i]
        u[j] = s


@inlined
def _hybrid_law(ctrl_model, ctrl_model_work, m, ctrl_work, ctrl_M, ctrl_G, bw, contact,
                dtheta, h, u):
    """Raibert–Craig hybrid control with computed torque on the nominal model. The
    position-controlled directions track the circle q^nc itself (bw.q_ref, not projected:
    the end effector meets the wall at the circle's speed, where the projected circle
    would only be approached asymptotically); a wall's normal is force controlled from
    the first detected contact until the circle re-enters the admissible side."""
    n = ctrl_model.n
    kp = bw.law_params[0]
    kd = bw.law_params[1]
    ki = bw.law_params[2]
    push = bw.law_params[3]
    # the selection: a wall's normal switches to force control when a contact with it is
    # detected while the circle is outside it, and back to position control when the
    # circle re-enters (a latch: a rebound does not switch back)
    for i in range(m):
        if bw.q_ref[i] > 0.0:
            bw.force_mode[i] = 0.0
        elif contact[i] != 0:
            bw.force_mode[i] = 1.0
    for i in range(n):
        if _on_wall(i, m, bw):
            acc = 0.0  # force controlled: no commanded motion along the normal
        else:
            acc = (bw.ddq_ref[i] + kd * (bw.dq_ref[i] - ctrl_work.dq[i])
                   + kp * (bw.q_ref[i] - ctrl_work.q[i]))
        s = acc
        for k in range(n):
            s -= ctrl_work.dJq[i, k] * dtheta[k]
        bw.b_tmp[i] = s
    lu_solve(ctrl_work.LU, ctrl_work.piv, bw.b_tmp, bw.v_adapt, n)  # a = Jq^{-1}(...)
    coriolis_vector(ctrl_model, ctrl_model_work, dtheta, bw.b_tmp)
    for j in range(n):
        s = bw.b_tmp[j] + ctrl_G[j]
        for k in range(n):
            s += ctrl_M[j, k] * bw.v_adapt[k]
        u[j] = s
    for i in range(m):
        if _on_wall(i, m, bw):
            if ctrl_work.lam_ok[i] != 0:
                bw.force_int[i] += h * (push - ctrl_work.lam[i])
            lam_cmd = push + ki * bw.force_int[i]
            for k in range(n):
                u[k] -= ctrl_work.Jq[i, k] * lam_cmd
        else:
            bw.force_int[i] = 0.0


def expert_torque(controller, theta, dtheta=None, *, expert: str = "mb08",
                  expert_config=None, sim_config=None) -> np.ndarray:
    """The torque (n,) [N m] of ``expert`` at rest-or-moving state (theta, dtheta), t = 0,
    a fresh controller memory, no contact: the torque that the closed loop's first substep
    applies (for unit tests against closed forms). It runs that substep, by the closed
    loop's own compiled code, and reads the torque from its trace (recorded before the
    plant's step); the substep's result is dropped. A non-finite torque raises
    :class:`sim.errors.NonFiniteError`."""
    from controllers.entries import STATUS_LOOP_UNAVAILABLE, run_loop, trace_addresses
    from controllers.loop import STATUS_BAD_TORQUE, STATUS_SINGULAR, TorqueMode, new_trace
    from controllers.stepper import STATUS_TEXT, ClosedLoopBatch
    from sim.config import SimConfig
    from sim.errors import NonFiniteError, SimulationError

    loop = ClosedLoopBatch(controller, sim_config or SimConfig(h=1e-4), n_sub=1,
                           singular_tol=0.0, expert=check_expert(expert),
                           expert_config=expert_config)
    loop.reset(0, np.asarray(theta, float), None if dtheta is None else
               np.asarray(dtheta, float))
    trace = new_trace(1, controller.n, controller.m)
    out = np.zeros(2, np.int64)
    status = run_loop(loop.FB[0], loop.IB[0], loop.pc.cf[0], loop.pc.ci[0], loop.ST[0:1],
                      loop.STATS[0], int(TorqueMode.EXPERT), 1, 1, 1,
                      trace_addresses(trace), out)
    if status == STATUS_BAD_TORQUE:
        raise NonFiniteError(
            f"the expert {expert!r} produced a non-finite torque at theta = "
            f"{np.asarray(theta).tolist()}, dtheta = "
            f"{None if dtheta is None else np.asarray(dtheta).tolist()}; check the gains "
            f"and the state.")
    if status in (STATUS_SINGULAR, STATUS_LOOP_UNAVAILABLE):  # returned before the record
        raise SimulationError(f"expert_torque: {STATUS_TEXT[status]}.")
    return trace.u[0].copy()


__all__ = ["EXPERTS", "AdaptiveConfig", "ImpedanceConfig", "HybridConfig", "check_expert",
           "default_config", "expert_config_class", "set_expert", "baseline_torque",
           "expert_torque", "LAW_MB08",
           "LAW_ADAPTIVE",
           "LAW_IMPEDANCE", "LAW_HYBRID"]
