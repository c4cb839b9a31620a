"""Linear-in-parameters dynamics of a planar n-link arm: the Slotine–Li regressor.

A building block of the adaptive [MB08] controller (issue 15): the law
``U_nc = M(q) ddq_r + C(q, dq) dq_r + G(q) - gamma1 s`` [MB08, eq. (12)] becomes
``U_nc = Y_q pi_hat - gamma1 s`` with the estimate ``pi_hat`` adapted by
``d pi_hat/dt = -Gamma Y_q^T s`` (Slotine & Li 1987; Slotine & Li, *Applied Nonlinear
Control*, 1991, §9.2). This module provides the regressor ``Y`` and the parameters ``pi``;
it holds no controller state.

Parameterization (the standard one for revolute chains). Link ``i`` (0-based) has mass
``m_i``, centre of mass at distance ``com_i = c_i`` along the link from joint ``i`` and
inertia ``I_i`` about it (:class:`sim.ArmConfig`). Its kinetic and potential energies are

    T_i = 1/2 m_i |v_{o_i}|^2 + (m_i c_i) w_i (v_{o_i} . e_i_perp) + 1/2 (I_i + m_i c_i^2) w_i^2
    P_i = g [m_i o_{i,y} + (m_i c_i) sin(phi_i)]

(``o_i`` the joint origin, ``phi_i = theta_0 + ... + theta_i`` and ``w_i = dphi_i/dt`` the
absolute angle and rate, ``e_i = (cos phi_i, sin phi_i)``, ``e_i_perp = (-sin, cos)``), so
they are linear in

    pi_i = (m_i, m_i c_i, I_i + m_i c_i^2)        (mass, first moment, inertia about joint i)

and ``pi = (pi_0, ..., pi_{n-1})``, shape (3n,), entry ``3 i + k``. The centres of mass of
this model lie on the link axes, so the perpendicular first moment ``m_i c_i_perp`` is zero
and is dropped (an off-axis centre of mass would add a fourth column per link, the one
below with ``e_i`` replaced by ``e_i_perp`` and ``e_i_perp`` by ``-e_i``). In the plane the
rotational part ``1/2 J w^2`` has a constant inertia matrix, hence no Coriolis term.

The 3n parameters are *not* a minimal (base) set. The mass ``m_i`` enters only as a point
mass at ``o_i``, the tip of link ``i - 1``: its column is that of ``(1, l_{i-1}, l_{i-1}^2)``
on link ``i - 1`` (``Y[:, 3i] = Y[:, 3i-3] + l_{i-1} Y[:, 3i-2] + l_{i-1}^2 Y[:, 3i-1]``), and
``Y[:, 0] = 0`` (``o_0`` is fixed). The base set has 2n parameters (2n - 1 without gravity:
``m_0 c_0`` then drops out too). We keep the 3n physical ones because the
physical-consistency projection (:func:`project_parameters`) is stated on them, and the
Slotine–Li law needs linearity, not identifiability: without persistent excitation only
``Y pi_hat``, not ``pi_hat``, is expected to converge.

Regressor in joint coordinates (:func:`joint_regressor`): for any ``v_r``, ``a_r``

    Y(theta, dtheta, v_r, a_r) pi = M(theta) a_r + C(theta, dtheta) v_r + G(theta)

with ``C`` the Christoffel-form matrix of :func:`sim.model.coriolis_matrix` (``dM/dt - 2C``
skew-symmetric, [MB08, §7, proof of Theorem 1 (b)]). Columns, from the energies above
(a point mass at ``p`` has the Christoffel ``C = J_p^T dJ_p``): with
``A_i = a_r[0] + ... + a_r[i]``, ``V_i = v_r[0] + ... + v_r[i]``,
``alpha_i = sum_{k<i} l_k (A_k e_k_perp - w_k V_k e_k)`` (``J_{o_i} a_r + dJ_{o_i} v_r``),
``B_i = alpha_i + g e_y``, ``r = o_i - o_j`` and ``a x b = a_x b_y - a_y b_x``, for ``j <= i``

    Y[j, 3i]     = r x B_i
    Y[j, 3i + 1] = A_i (r . e_i) + w_i V_i (r . e_i_perp) + e_i x B_i
    Y[j, 3i + 2] = A_i

and 0 for ``j > i``. Only lengths, angles and ``g`` enter ``Y``; masses, centres of mass and
inertias only through ``pi``. ``C(theta, dtheta) v_r`` is bilinear and, for the Christoffel
form, symmetric: ``C(theta, dtheta) v_r = C(theta, v_r) dtheta``, but not
``C(theta, v_r) v_r``, which is what a Coriolis term with ``v_r`` in both slots would give.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.config import ArmConfig, PointMassConfig, real_number, real_sequence
from sim.errors import ConfigError, NonFiniteError, ShapeError, as_finite_vector
from sim.model import KIND_ARM, Model, ModelParams, make_params
from sim.jit import kernel

#: Parameters per link: mass, first moment along the link, inertia about the joint.
PARAMS_PER_LINK = 3
#: Offsets of a link's entries in ``pi`` (``pi[3 i + MASS]`` etc.).
MASS, FIRST_MOMENT, JOINT_INERTIA = 0, 1, 2


# ----------------------------------------------------------------------------------------
# parameters
# ----------------------------------------------------------------------------------------
def _arm_params(arm, what: str = "arm") -> ModelParams:
    """``ModelParams`` of an :class:`ArmConfig`, a :class:`Model` or ``ModelParams``."""
    if isinstance(arm, Model):
        p = arm.params
    elif isinstance(arm, ModelParams):
        p = arm
    elif isinstance(arm, (ArmConfig, PointMassConfig)):
        p = make_params(arm)
    else:
        raise ConfigError(f"{what} must be an ArmConfig, a sim.Model or sim.model.ModelParams, "
                          f"got {type(arm).__name__}. Pass e.g. ArmConfig.two_link().")
    if p.kind != KIND_ARM:
        raise ConfigError("the regressor is defined for planar n-link arms (ArmConfig), got a "
                          "point-mass model. Use an ArmConfig.")
    return p


def link_parameters(arm) -> np.ndarray:
    """``pi = (m_i, m_i c_i, I_i + m_i c_i^2)_{i=0..n-1}``, shape (3n,) [kg, kg m, kg m^2].

    ``arm``: an :class:`ArmConfig`, a :class:`sim.Model` or :data:`sim.model.ModelParams`.
    A payload folded in by :meth:`ArmConfig.with_tip_mass` changes only the last link's
    entries, by :func:`payload_parameters`.
    """
    p = _arm_params(arm)
    n = int(p.n)
    pi = np.empty(PARAMS_PER_LINK * n)
    for i in range(n):
        m, c, inertia = float(p.m[i]), float(p.com[i]), float(p.I[i])
        pi[3 * i + MASS] = m
        pi[3 * i + FIRST_MOMENT] = m * c
        pi[3 * i + JOINT_INERTIA] = inertia + m * c * c
    return pi


def payload_parameters(arm, mass: float) -> np.ndarray:
    """The change of ``pi`` when a point mass ``mass`` [kg] is fixed at the end effector:
    zero except the last link's ``(mass, mass l_n, mass l_n^2)``, shape (3n,).

    ``link_parameters(arm.with_tip_mass(mass)) == link_parameters(arm) +
    payload_parameters(arm, mass)`` (parallel-axis theorem), so ``Y`` times it is the
    payload's torque ``mass J^T (J a_r + dJ v_r + g e_y)``, J the end-effector Jacobian.
    """
    p = _arm_params(arm)
    mp = real_number("payload_parameters", "mass", mass, 0.5)
    if not (math.isfinite(mp) and mp >= 0.0):
        raise ConfigError(f"the payload mass must be a finite number >= 0 [kg], got {mass!r}.")
    n = int(p.n)
    l_n = float(p.l[n - 1])
    delta = np.zeros(PARAMS_PER_LINK * n)
    delta[3 * (n - 1) + MASS] = mp
    delta[3 * (n - 1) + FIRST_MOMENT] = mp * l_n
    delta[3 * (n - 1) + JOINT_INERTIA] = mp * l_n * l_n
    return delta


def _as_parameter_vector(pi, n: int | None, name: str) -> np.ndarray:
    arr = np.asarray(pi, dtype=np.float64)
    if n is None:
        if arr.ndim != 1 or arr.size == 0 or arr.size % PARAMS_PER_LINK != 0:
            raise ShapeError(
                f"{name} must have shape (3n,), 3 entries (mass, first moment, inertia "
                f"about the joint) per link, got shape {arr.shape}. Build it with "
                f"link_parameters(arm).")
        n = arr.size // PARAMS_PER_LINK
    return as_finite_vector(arr, PARAMS_PER_LINK * n, name,
                            hint=f"3 entries per link for n = {n} links; build it with "
                                 f"link_parameters(arm).")


def arm_from_parameters(pi, like: ArmConfig) -> ArmConfig:
    """The :class:`ArmConfig` with the lengths and gravity of ``like`` and the rigid-body
    parameters ``pi`` (inverse of :func:`link_parameters`): ``m_i = pi[3i]``,
    ``c_i = pi[3i+1] / m_i``, ``I_i = pi[3i+2] - m_i c_i^2``.

    Raises :class:`ConfigError` if ``pi`` is not the parameters of such an arm (a mass or
    an inertia about the centre of mass <= 0, a centre of mass off the link).
    """
    if not isinstance(like, ArmConfig):
        raise ConfigError(f"like must be an ArmConfig, got {type(like).__name__}.")
    pi = _as_parameter_vector(pi, like.n, "pi")
    m = pi[MASS::3]
    if np.any(m <= 0.0):
        raise ConfigError(f"pi has non-positive masses {m.tolist()}: no arm has them. "
                          f"Project the estimate first (project_parameters).")
    c = pi[FIRST_MOMENT::3] / m
    inertia = pi[JOINT_INERTIA::3] - m * c * c
    return ArmConfig(lengths=like.lengths, masses=tuple(m), inertias=tuple(inertia),
                     com=tuple(c), gravity=like.gravity, g=like.g)


# ----------------------------------------------------------------------------------------
# the regressor
# ----------------------------------------------------------------------------------------
@kernel
def joint_regressor(p, theta, dtheta, v_r, a_r, Y):
    """``Y`` (n, 3n) with ``Y pi = M(theta) a_r + C(theta, dtheta) v_r + G(theta)``.

    ``p``: :data:`sim.model.ModelParams` of an arm (only ``n``, ``l`` and ``g`` are read);
    ``theta``, ``dtheta``: (n,) joint angles [rad] and rates [rad/s]; ``v_r`` (n,) [rad/s],
    ``a_r`` (n,) [rad/s^2]: the reference velocity and acceleration of the Slotine–Li law
    (Slotine & Li 1987; [MB08, eq. (12)] in joint coordinates). Column formulas in the
    module docstring. Writes every entry of ``Y``; allocates nothing; O(n^2).
    """
    n = p.n
    g = p.g
    # alpha: J_{o_i} a_r + dJ_{o_i}(dtheta) v_r, the reference acceleration of joint origin i
    alpha_x = 0.0
    alpha_y = 0.0
    phi_i = 0.0     # absolute angle of link i
    omega_i = 0.0   # its absolute rate (sum of dtheta)
    V_i = 0.0       # sum of v_r up to i
    A_i = 0.0       # sum of a_r up to i
    for i in range(n):
        phi_i += theta[i]
        omega_i += dtheta[i]
        V_i += v_r[i]
        A_i += a_r[i]
        cos_i = np.cos(phi_i)
        sin_i = np.sin(phi_i)
        b_x = alpha_x          # B_i = alpha_i + g e_y
        b_y = alpha_y + g
        e_cross_b = cos_i * b_y - sin_i * b_x
        omega_V = omega_i * V_i
        # rows j = i, i-1, ..., 0 with r = o_i - o_j accumulated link by link
        r_x = 0.0
        r_y = 0.0
        phi_j = phi_i
        for j in range(i, -1, -1):
            if j < i:
                r_x += p.l[j] * np.cos(phi_j)
                r_y += p.l[j] * np.sin(phi_j)
            r_dot_e = r_x * cos_i + r_y * sin_i
            r_dot_e_perp = -r_x * sin_i + r_y * cos_i
            Y[j, 3 * i] = r_x * b_y - r_y * b_x
            Y[j, 3 * i + 1] = A_i * r_dot_e + omega_V * r_dot_e_perp + e_cross_b
            Y[j, 3 * i + 2] = A_i
            phi_j -= theta[j]
        for j in range(i + 1, n):
            Y[j, 3 * i] = 0.0
            Y[j, 3 * i + 1] = 0.0
            Y[j, 3 * i + 2] = 0.0
        alpha_x += p.l[i] * (-A_i * sin_i - omega_V * cos_i)
        alpha_y += p.l[i] * (A_i * cos_i - omega_V * sin_i)


def regressor(arm_or_model, theta, dtheta, v_r, a_r) -> np.ndarray:
    """``Y(theta, dtheta, v_r, a_r)``, shape (n, 3n), with
    ``Y @ link_parameters(arm) == M a_r + C(theta, dtheta) v_r + G`` (:func:`joint_regressor`).

    ``arm_or_model``: an :class:`ArmConfig`, a :class:`sim.Model` or ``ModelParams``; its
    masses and inertias are not used (only lengths and gravity).
    """
    p = _arm_params(arm_or_model, "arm_or_model")
    n = int(p.n)
    args = [as_finite_vector(x, n, name) for x, name in
            ((theta, "theta"), (dtheta, "dtheta"), (v_r, "v_r"), (a_r, "a_r"))]
    Y = np.empty((n, PARAMS_PER_LINK * n))
    joint_regressor(p, *args, Y)
    return Y


def paper_regressor(coords, theta, dtheta, dq_r, ddq_r) -> np.ndarray:
    """``Y_q``, shape (n, 3n), with ``Y_q pi = M_q ddq_r + C_q(q, dq) dq_r + G_q`` in the
    paper coordinates ``q = Q(theta)`` [MB08, §3, eq. (11)], evaluated at ``theta``.

    ``coords``: a :class:`controllers.coordinates.PaperCoordinates`; ``dq_r``, ``ddq_r``:
    (n,) reference velocity and acceleration in q. Derivation: with ``dq = Jq dtheta``,
    ``M_q = Jq^{-T} M Jq^{-1}``, ``C_q = Jq^{-T} (C - M Jq^{-1} dJq) Jq^{-1}`` and
    ``G_q = Jq^{-T} G``; put ``v_r = Jq^{-1} dq_r`` and ``a_r = Jq^{-1} (ddq_r - dJq v_r)``:

        Jq^{-T} (M a_r + C v_r + G)
          = M_q ddq_r - Jq^{-T} M Jq^{-1} dJq Jq^{-1} dq_r + Jq^{-T} C Jq^{-1} dq_r + G_q
          = M_q ddq_r + C_q dq_r + G_q,

    so ``Y_q = Jq^{-T} Y(theta, dtheta, v_r, a_r)``. Note ``Y_q^T s = Y^T (Jq^{-1} s)``: the
    adaptation ``d pi_hat/dt = -Gamma Y_q^T s`` needs only the joint-space ``Y`` and
    ``Jq^{-1} s = dtheta - v_r``.
    """
    from controllers.coordinates import PaperCoordinates

    if not isinstance(coords, PaperCoordinates):
        raise ConfigError(f"coords must be a controllers.PaperCoordinates, got "
                          f"{type(coords).__name__}. Build one with PaperCoordinates(arm, "
                          f"walls).")
    n = coords.n
    th = as_finite_vector(theta, n, "theta")
    dth = as_finite_vector(dtheta, n, "dtheta")
    dqr = as_finite_vector(dq_r, n, "dq_r")
    ddqr = as_finite_vector(ddq_r, n, "ddq_r")
    Jq = coords.jacobian(th)
    dJq = coords.jacobian_dot(th, dth)
    v_r = np.linalg.solve(Jq, dqr)
    a_r = np.linalg.solve(Jq, ddqr - dJq @ v_r)
    return np.linalg.solve(Jq.T, regressor(coords.model, th, dth, v_r, a_r))


# ----------------------------------------------------------------------------------------
# physical consistency
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ParameterBounds:
    """Bounds of :func:`project_parameters`: per link ``m_min <= m_i <= m_max`` [kg], a
    centre of mass ``|c_i| = |h_i| / m_i <= com_max`` [m] from the joint, an inertia about
    the centre of mass ``I_i = J_i - h_i^2 / m_i >= I_min`` and an inertia about the joint
    ``J_i <= J_max`` [kg m^2] (``h_i = m_i c_i`` the first moment).

    Each field is a number (all links) or one number per link. ``m_min > 0``,
    ``m_max >= m_min``, ``com_max >= 0``, ``I_min >= 0``, ``J_max >= 0``; ``math.inf`` for
    no upper bound. Every constraint is convex in ``(m, h, J)``, so the set is convex; with
    ``m_max``, ``com_max``, ``J_max`` finite it is bounded, which is what keeps an adaptive
    law from drifting under a bounded disturbance (parameter projection: Ioannou & Sun
    1996, *Robust Adaptive Control*, §8.5). ``J_max >= m_max com_max^2 + I_min`` makes
    every mass and centre of mass of the box reachable (else the lower bound on ``J``
    wins, see :func:`project_parameters_into`).
    """

    m_min: float | tuple[float, ...] = 1e-3
    m_max: float | tuple[float, ...] = math.inf
    I_min: float | tuple[float, ...] = 0.0
    J_max: float | tuple[float, ...] = math.inf
    com_max: float | tuple[float, ...] = math.inf

    def __post_init__(self):
        for name, example in (("m_min", 1e-3), ("m_max", 10.0), ("I_min", 0.0),
                              ("J_max", 1.0), ("com_max", 0.5)):
            v = getattr(self, name)
            if isinstance(v, (list, tuple, np.ndarray)):
                v = real_sequence("ParameterBounds", name, v, (example, example))
                if not v:
                    raise ConfigError(f"ParameterBounds.{name} must be a number or one "
                                      f"number per link, got an empty sequence.")
            else:
                v = real_number("ParameterBounds", name, v, example)
            object.__setattr__(self, name, v)
            vals = v if isinstance(v, tuple) else (v,)
            if name == "m_min" and not all(math.isfinite(x) and x > 0.0 for x in vals):
                raise ConfigError(f"ParameterBounds.m_min must be finite and > 0 [kg], got "
                                  f"{v!r}: the projection divides by the mass.")
            if name == "m_max" and any(math.isnan(x) for x in vals):
                raise ConfigError(f"ParameterBounds.m_max must be a number, got {v!r}.")
            if name == "I_min" and not all(math.isfinite(x) and x >= 0.0 for x in vals):
                raise ConfigError(f"ParameterBounds.I_min must be finite and >= 0 [kg m^2], "
                                  f"got {v!r}.")
            if name in ("J_max", "com_max") and not all(x >= 0.0 for x in vals):
                raise ConfigError(f"ParameterBounds.{name} must be >= 0 (math.inf for no "
                                  f"bound), got {v!r}.")
        lo = np.atleast_1d(self.m_min)
        hi = np.atleast_1d(self.m_max)
        if (lo.size == hi.size or min(lo.size, hi.size) == 1) and np.any(hi < lo):
            raise ConfigError(f"ParameterBounds.m_max must be >= m_min, got m_min = "
                              f"{self.m_min!r}, m_max = {self.m_max!r}.")

    #: The order of :meth:`arrays` (the bound arguments of :func:`project_parameters_into`).
    ARRAY_FIELDS = ("m_min", "m_max", "I_min", "J_max", "com_max")

    def arrays(self, n: int) -> tuple[np.ndarray, ...]:
        """The bounds of :data:`ARRAY_FIELDS`, in that order, as (n,) arrays for
        :func:`project_parameters_into`."""
        out = []
        for name in self.ARRAY_FIELDS:
            v = getattr(self, name)
            if isinstance(v, tuple):
                if len(v) != n:
                    raise ShapeError(f"ParameterBounds.{name} has {len(v)} entries, expected "
                                     f"one per link (n = {n}) or a single number.")
                out.append(np.array(v, dtype=np.float64))
            else:
                out.append(np.full(n, float(v)))
        if np.any(out[1] < out[0]):
            raise ConfigError(f"ParameterBounds.m_max must be >= m_min, got m_min = "
                              f"{out[0].tolist()}, m_max = {out[1].tolist()}.")
        return tuple(out)


@kernel
def project_parameters_into(pi_hat, m_min, m_max, I_min, J_max, com_max):
    """Project ``pi_hat`` (3n,) in place onto the set of :class:`ParameterBounds`; returns
    the number of entries changed. The bounds are (n,) arrays.

    Per link, in this order: ``m <- clip(m, m_min, m_max)``; ``h <- clip(h, -m com_max,
    m com_max)`` (the centre of mass within ``com_max`` of the joint); ``J <- max(min(J,
    J_max), h^2/m + I_min)`` (the inertia about the centre of mass >= I_min wins over
    ``J_max``: the estimate stays a rigid body). Each bound depends only on the entries
    clipped before it, so the map is idempotent and leaves a point of the set unchanged.
    NaN entries stay NaN (the Python wrapper refuses them). Allocates nothing.
    """
    n = pi_hat.shape[0] // 3
    changed = 0
    for i in range(n):
        m = pi_hat[3 * i]
        if m < m_min[i]:
            m = m_min[i]
            pi_hat[3 * i] = m
            changed += 1
        elif m > m_max[i]:
            m = m_max[i]
            pi_hat[3 * i] = m
            changed += 1
        h = pi_hat[3 * i + 1]
        h_max = m * com_max[i]
        if h > h_max:
            h = h_max
            pi_hat[3 * i + 1] = h
            changed += 1
        elif h < -h_max:
            h = -h_max
            pi_hat[3 * i + 1] = h
            changed += 1
        J_i = pi_hat[3 * i + 2]
        J_floor = h * h / m + I_min[i]
        if J_i > J_max[i]:
            J_i = J_max[i]
        if J_i < J_floor:
            J_i = J_floor
        if J_i != pi_hat[3 * i + 2]:
            pi_hat[3 * i + 2] = J_i
            changed += 1
    return changed


def project_parameters(pi_hat, bounds: ParameterBounds | None = None) -> np.ndarray:
    """A physically consistent copy of the estimate ``pi_hat`` (3n,) in the set of
    ``bounds`` (:func:`project_parameters_into`; ``bounds`` defaults to
    :class:`ParameterBounds`(), which bounds only the mass from below).

    For a planar body, ``m > 0`` and ``J m - h^2 >= 0`` are exactly the conditions for
    ``(m, h, J)`` to be a rigid body's (the planar case of Wensing, Kim & Slotine 2018,
    "Linear matrix inequalities for physically consistent inertial parameter
    identification", IEEE RA-L 3(1)). The set is convex, but this map is not the Euclidean
    (or ``Gamma^{-1}``-weighted) projection onto it: it clips the mass, then raises ``J``
    alone. It is idempotent and onto the set; the usual Lyapunov argument for projected
    adaptation (``pi_tilde^T Gamma^{-1}`` times the correction ``<= 0``) holds for the
    mass clip with a diagonal ``Gamma`` but is not guaranteed for the other steps.
    A rigid body does not need its centre of mass on the link; ``com_max`` and ``J_max``
    are there to bound the set (the adaptive controller derives them from its model,
    :class:`controllers.baselines.AdaptiveConfig`).
    """
    bounds = ParameterBounds() if bounds is None else bounds
    if not isinstance(bounds, ParameterBounds):
        raise ConfigError(f"bounds must be a ParameterBounds, got {type(bounds).__name__}. "
                          f"Pass e.g. ParameterBounds(m_min=0.05, m_max=5.0).")
    try:
        pi = _as_parameter_vector(pi_hat, None, "pi_hat").copy()
    except NonFiniteError as err:
        raise NonFiniteError(f"{err} An adaptation that diverged cannot be projected back; "
                             f"reduce the adaptation gain Gamma.") from None
    project_parameters_into(pi, *bounds.arrays(pi.size // PARAMS_PER_LINK))
    return pi
