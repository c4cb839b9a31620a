"""Lagrangian models: planar n-link revolute arms and the planar point mass.

Dynamics in joint coordinates ([MB08, eq. (1)], X = theta):

    M(theta) ddtheta + C(theta, dtheta) dtheta + G(theta) = u + grad F(theta) lambda

All kernels are numba-compiled (``cache=True``), write into caller-provided arrays and
allocate nothing, so that they can sit in the simulator's hot loop. The Python-level
:class:`Model` wraps them for tests, controllers and users.

Kinematics of the arm. Joint ``k`` (0-based) sits at ``o_k``; link ``k`` has absolute angle
``phi_k = theta_0 + ... + theta_k``, centre of mass ``c_k = o_k + com_k (cos phi_k, sin phi_k)``;
the end effector is ``p = o_n``, and the point at fraction ``s`` of link ``k`` is
``p_{k,s} = o_k + s l_k (cos phi_k, sin phi_k)`` (:func:`point_position`, the point of a
wall's constraint, :class:`sim.config.ContactPoint`). With ``r_{k,i} = c_i - o_k`` and
``z x a = (-a_y, a_x)``:

* ``M_jk = sum_{i >= max(j,k)} m_i r_{j,i} . r_{k,i} + I_i``;
* ``dM_jk / dtheta_l = sum_{i >= max(j,k,l)} m_i [r_{max(j,l),i} x r_{k,i}
  + r_{max(k,l),i} x r_{j,i}]``
  (planar cross product ``a x b = a_x b_y - a_y b_x``);
* ``C`` from the Christoffel symbols of the first kind, so that ``dM/dt - 2 C`` is
  skew-symmetric ([MB08, §7, proof of Theorem 1 (b)]);
* ``G_j = g sum_{i >= j} m_i (c_i - o_j)_x``.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

from sim.config import ArmConfig, ContactPoint, PointMassConfig
from sim.errors import ConfigError, as_finite_vector
from sim.jit import expanded, inlined

KIND_ARM = 0
KIND_POINT_MASS = 1

#: Numba-friendly model parameters (all float64 arrays of length n, except kind, n, g).
ModelParams = namedtuple("ModelParams", ["kind", "n", "l", "m", "com", "I", "g"])
#: Scratch arrays used by the kernels: joint origins (n+1, 2), centres of mass (n, 2),
#: absolute link angles (n,), dM/dtheta (n, n, n) with dM[l, j, k] = dM_jk/dtheta_l, and
#: cos and sin of the absolute angles (n,) each (:func:`kinematics` computes them once for
#: every kernel that needs them).
ModelWork = namedtuple("ModelWork", ["o", "c", "phi", "dM", "cphi", "sphi"])


def make_params(cfg: ArmConfig | PointMassConfig) -> ModelParams:
    """Pack a config into :data:`ModelParams` for the compiled kernels."""
    if isinstance(cfg, ArmConfig):
        g = cfg.g if cfg.gravity else 0.0
        return ModelParams(KIND_ARM, cfg.n, np.array(cfg.lengths), np.array(cfg.masses),
                           np.array(cfg.com), np.array(cfg.inertias), float(g))
    if isinstance(cfg, PointMassConfig):
        g = cfg.g if cfg.gravity else 0.0
        z = np.zeros(2)
        return ModelParams(KIND_POINT_MASS, 2, z.copy(), np.array([cfg.mass, cfg.mass]),
                           z.copy(), z.copy(), float(g))
    raise ConfigError(
        f"model config must be an ArmConfig or a PointMassConfig, got {type(cfg).__name__}."
    )


def make_work(n: int) -> ModelWork:
    """Allocate the scratch arrays of the kernels for an ``n``-DOF model."""
    return ModelWork(np.zeros((n + 1, 2)), np.zeros((n, 2)), np.zeros(n), np.zeros((n, n, n)),
                     np.zeros(n), np.zeros(n))


# ----------------------------------------------------------------------------------------
# compiled kernels
# ----------------------------------------------------------------------------------------
@inlined
def kinematics(p, theta, wk):
    """Joint origins ``wk.o``, centres of mass ``wk.c``, absolute angles ``wk.phi`` and
    their cosines and sines ``wk.cphi``, ``wk.sphi``."""
    if p.kind == KIND_POINT_MASS:
        wk.o[0, 0] = 0.0
        wk.o[0, 1] = 0.0
        wk.o[2, 0] = theta[0]
        wk.o[2, 1] = theta[1]
        return
    n = p.n
    ox = 0.0
    oy = 0.0
    ang = 0.0
    for k in range(n):
        ang += theta[k]
        ca = np.cos(ang)
        sa = np.sin(ang)
        wk.phi[k] = ang
        wk.cphi[k] = ca
        wk.sphi[k] = sa
        wk.o[k, 0] = ox
        wk.o[k, 1] = oy
        wk.c[k, 0] = ox + p.com[k] * ca
        wk.c[k, 1] = oy + p.com[k] * sa
        ox += p.l[k] * ca
        oy += p.l[k] * sa
    wk.o[n, 0] = ox
    wk.o[n, 1] = oy


@inlined
def end_effector(p, wk, out):
    """End-effector position ``p(theta)`` [m] (after :func:`kinematics`)."""
    out[0] = wk.o[p.n, 0]
    out[1] = wk.o[p.n, 1]


@inlined
def jacobian(p, wk, J):
    """End-effector Jacobian ``J = dp/dtheta``, shape (2, n) (after :func:`kinematics`)."""
    n = p.n
    if p.kind == KIND_POINT_MASS:
        J[0, 0] = 1.0
        J[0, 1] = 0.0
        J[1, 0] = 0.0
        J[1, 1] = 1.0
        return
    px = wk.o[n, 0]
    py = wk.o[n, 1]
    for k in range(n):
        J[0, k] = -(py - wk.o[k, 1])
        J[1, k] = px - wk.o[k, 0]


@inlined
def jacobian_dot(p, wk, dtheta, Jd):
    """Time derivative of the Jacobian along ``dtheta``, shape (2, n)."""
    n = p.n
    if p.kind == KIND_POINT_MASS:
        for a in range(2):
            for b in range(2):
                Jd[a, b] = 0.0
        return
    # J[:, k] = sum_{i >= k} l_i (-sin phi_i, cos phi_i), so
    # dJ[:, k] = sum_{i >= k} l_i (-cos phi_i, -sin phi_i) dphi_i: accumulate from the tip.
    dph = 0.0
    for i in range(n):
        dph += dtheta[i]
    sx = 0.0
    sy = 0.0
    for i in range(n - 1, -1, -1):
        sx -= p.l[i] * wk.cphi[i] * dph
        sy -= p.l[i] * wk.sphi[i] * dph
        Jd[0, i] = sx
        Jd[1, i] = sy
        dph -= dtheta[i]


@inlined
def point_position(p, wk, link, s, out):
    """Position [m] of the point at fraction ``s`` of link ``link`` (0-based, resolved),
    ``p_{k,s} = o_k + s l_k (cos phi_k, sin phi_k)`` (after :func:`kinematics`); the
    point of a constraint F_i ([MB08, eq. (1)], :class:`sim.config.Constraint`).

    At ``s = 1`` it is the joint ``o_{k+1}`` exactly as :func:`kinematics` computed it
    (bitwise), so the tip (``k = n - 1``, ``s = 1``) is :func:`end_effector`. A point mass
    has the tip only."""
    if p.kind == KIND_POINT_MASS or s == 1.0:
        out[0] = wk.o[link + 1, 0]
        out[1] = wk.o[link + 1, 1]
        return
    d = s * p.l[link]
    out[0] = wk.o[link, 0] + d * wk.cphi[link]
    out[1] = wk.o[link, 1] + d * wk.sphi[link]


@inlined
def point_jacobian(p, wk, link, point, J):
    """Jacobian ``J = dp/dtheta`` (2, n) of the point ``point`` (2,) of link ``link``,
    from :func:`point_position`: column ``j <= link`` is ``z x (p - o_j) = (-(p_y -
    o_{j,y}), p_x - o_{j,x})``, columns ``j > link`` are 0 (the joints beyond the link do
    not move the point). For the tip it is :func:`jacobian`, bitwise."""
    n = p.n
    if p.kind == KIND_POINT_MASS:
        jacobian(p, wk, J)
        return
    px = point[0]
    py = point[1]
    for k in range(link + 1):
        J[0, k] = -(py - wk.o[k, 1])
        J[1, k] = px - wk.o[k, 0]
    for k in range(link + 1, n):
        J[0, k] = 0.0
        J[1, k] = 0.0


@inlined
def point_jacobian_dot(p, wk, dtheta, link, s, Jd):
    """Time derivative (2, n) along ``dtheta`` of :func:`point_jacobian` (after
    :func:`kinematics`). With ``d = s l_k`` (``k = link``) and ``w_i = dtheta_0 + ... +
    dtheta_i`` the absolute angular velocity of link i, ``J[:, j] = sum_{j <= i < k} l_i
    (-sin phi_i, cos phi_i) + d (-sin phi_k, cos phi_k)`` for ``j <= k``, so ``dJ[:, j] =
    -(sum_{j <= i < k} l_i w_i e_i + d w_k e_k)``, ``e_i = (cos phi_i, sin phi_i)``,
    accumulated from link k down as in :func:`jacobian_dot` (bitwise it for the tip); 0
    for ``j > k``."""
    n = p.n
    if p.kind == KIND_POINT_MASS:
        for a in range(2):
            for b in range(2):
                Jd[a, b] = 0.0
        return
    dph = 0.0
    for i in range(link + 1):
        dph += dtheta[i]
    for i in range(link + 1, n):
        Jd[0, i] = 0.0
        Jd[1, i] = 0.0
    d = s * p.l[link]
    sx = 0.0                    # 0.0 - x, not -x: the sign of a zero as in jacobian_dot
    sy = 0.0
    sx -= d * wk.cphi[link] * dph
    sy -= d * wk.sphi[link] * dph
    Jd[0, link] = sx
    Jd[1, link] = sy
    dph -= dtheta[link]
    for i in range(link - 1, -1, -1):
        sx -= p.l[i] * wk.cphi[i] * dph
        sy -= p.l[i] * wk.sphi[i] * dph
        Jd[0, i] = sx
        Jd[1, i] = sy
        dph -= dtheta[i]


@inlined
def mass_matrix(p, wk, M):
    """Inertia matrix ``M(theta)`` (n, n), symmetric positive definite [MB08, eq. (1)]."""
    n = p.n
    if p.kind == KIND_POINT_MASS:
        M[0, 0] = p.m[0]
        M[0, 1] = 0.0
        M[1, 0] = 0.0
        M[1, 1] = p.m[0]
        return
    for j in range(n):
        for k in range(j, n):
            s = 0.0
            for i in range(k, n):  # i >= max(j, k) = k
                rjx = wk.c[i, 0] - wk.o[j, 0]
                rjy = wk.c[i, 1] - wk.o[j, 1]
                rkx = wk.c[i, 0] - wk.o[k, 0]
                rky = wk.c[i, 1] - wk.o[k, 1]
                s += p.m[i] * (rjx * rkx + rjy * rky) + p.I[i]
            M[j, k] = s
            M[k, j] = s


@expanded
def with_n(p, n):
    """``p`` with its number of links ``n`` given by the caller. A closed loop compiled for
    one arm size passes ``np.int64(2)``: the constant then reaches every inlined kernel, and
    LLVM unrolls their loops over the links (measured: a 2x2 ``lu_solve`` 13.9 -> 4.4 ns,
    the two-link closed loop about 2x faster; the same operations in the same order, so the
    results are bitwise the same)."""
    return ModelParams(p.kind, n, p.l, p.m, p.com, p.I, p.g)


@inlined
def same_model(p, q):
    """True if the two :data:`ModelParams` are the same model, value for value (then every
    kernel of this module gives bitwise the same results for both)."""
    if p.kind != q.kind or p.n != q.n or p.g != q.g:
        return False
    for k in range(p.n):
        if p.l[k] != q.l[k] or p.m[k] != q.m[k] or p.com[k] != q.com[k] or p.I[k] != q.I[k]:
            return False
    return True


@inlined
def mass_matrix_derivative(p, wk):
    """``wk.dM[l, j, k] = dM_jk / dtheta_l`` (see the module docstring)."""
    n = p.n
    dM = wk.dM
    if p.kind == KIND_POINT_MASS:
        for a in range(n):
            for b in range(n):
                for c in range(n):
                    dM[a, b, c] = 0.0
        return
    for l in range(n):
        for j in range(n):
            for k in range(j, n):
                s = 0.0
                jl = j if j > l else l
                kl = k if k > l else l
                i0 = k if k > l else l  # i >= max(j, k, l), j <= k
                for i in range(i0, n):
                    rjx = wk.c[i, 0] - wk.o[j, 0]
                    rjy = wk.c[i, 1] - wk.o[j, 1]
                    rkx = wk.c[i, 0] - wk.o[k, 0]
                    rky = wk.c[i, 1] - wk.o[k, 1]
                    ax = wk.c[i, 0] - wk.o[jl, 0]
                    ay = wk.c[i, 1] - wk.o[jl, 1]
                    bx = wk.c[i, 0] - wk.o[kl, 0]
                    by = wk.c[i, 1] - wk.o[kl, 1]
                    s += p.m[i] * ((ax * rky - ay * rkx) + (bx * rjy - by * rjx))
                dM[l, j, k] = s
                dM[l, k, j] = s


@inlined
def coriolis_matrix(p, wk, dtheta, C):
    """Christoffel-consistent ``C(theta, dtheta)`` (n, n); needs :func:`mass_matrix_derivative`.

    ``C_jk = sum_l 1/2 (dM_jk/dth_l + dM_jl/dth_k - dM_kl/dth_j) dtheta_l``, so that
    ``dM/dt - 2C`` is skew-symmetric.
    """
    n = p.n
    dM = wk.dM
    for j in range(n):
        for k in range(n):
            s = 0.0
            for l in range(n):
                s += 0.5 * (dM[l, j, k] + dM[k, j, l] - dM[j, k, l]) * dtheta[l]
            C[j, k] = s


@inlined
def coriolis_times(p, wk, dtheta, x, out):
    """``out = C(theta, dtheta) x`` without forming C (needs :func:`mass_matrix_derivative`)."""
    n = p.n
    dM = wk.dM
    for j in range(n):
        s = 0.0
        for k in range(n):
            xk = x[k]
            for l in range(n):
                s += 0.5 * (dM[l, j, k] + dM[k, j, l] - dM[j, k, l]) * dtheta[l] * xk
        out[j] = s


@inlined
def coriolis_vector(p, wk, dtheta, out):
    """``out = C(theta, dtheta) dtheta`` in O(n^2), by Newton–Euler (after :func:`kinematics`).

    With zero joint accelerations the centre of mass ``c_i`` accelerates by
    ``a_i = -sum_{k<i} l_k w_k^2 e_k - com_i w_i^2 e_i`` (``w_k`` the absolute angular
    velocity of link k, ``e_k = (cos phi_k, sin phi_k)``); the joint torques that produce
    it are ``out_j = sum_{i >= j} m_i (c_i - o_j) x a_i``. Equals the Christoffel form.
    """
    n = p.n
    if p.kind == KIND_POINT_MASS:
        out[0] = 0.0
        out[1] = 0.0
        return
    for j in range(n):
        out[j] = 0.0
    w = 0.0
    bx = 0.0  # acceleration of joint i's origin
    by = 0.0
    for i in range(n):
        w += dtheta[i]
        w2 = w * w
        ca = wk.cphi[i]
        sa = wk.sphi[i]
        ax = bx - p.com[i] * w2 * ca
        ay = by - p.com[i] * w2 * sa
        mi = p.m[i]
        cx = wk.c[i, 0]
        cy = wk.c[i, 1]
        for j in range(i + 1):
            rx = cx - wk.o[j, 0]
            ry = cy - wk.o[j, 1]
            out[j] += mi * (rx * ay - ry * ax)
        bx -= p.l[i] * w2 * ca
        by -= p.l[i] * w2 * sa


@inlined
def gravity_vector(p, wk, G):
    """Gravity torques ``G(theta) = dP/dtheta`` (n,), gravity along -y."""
    n = p.n
    if p.kind == KIND_POINT_MASS:
        G[0] = 0.0
        G[1] = p.m[0] * p.g
        return
    for j in range(n):
        s = 0.0
        for i in range(j, n):
            s += p.m[i] * (wk.c[i, 0] - wk.o[j, 0])
        G[j] = p.g * s


@inlined
def smooth_force_jacobians(p, wk, dtheta, acc_com, acc_joint, dF_dtheta, dF_dv):
    """Analytic Jacobians of the smooth forces ``F(theta, v) = C(theta, v) v + G(theta)``
    (the left-hand side of [MB08, eq. (1)] without M ddtheta; ``u`` is held):
    ``dF_dtheta[j, r] = dF_j / dtheta_r`` and ``dF_dv[j, r] = dF_j / dv_r``, (n, n) each,
    at ``(theta, v = dtheta)`` (after :func:`kinematics`). Scratch: ``acc_com`` (n, 2),
    ``acc_joint`` (n, 2). Allocation-free, O(n^3).

    From the Newton–Euler form of :func:`coriolis_vector`, with gravity written as an
    upward acceleration ``g e_y`` of the base: ``F_j = sum_{i >= j} m_i r_{j,i} x A_i``,
    ``r_{j,i} = c_i - o_j``, ``A_i = g e_y - sum_{k<i} l_k w_k^2 e_k - com_i w_i^2 e_i``
    (``w_k`` the absolute angular velocity of link k, ``e_k = (cos phi_k, sin phi_k)``).
    Joint r rotates everything distal to it: ``dx/dtheta_r = z x (x - o_r)`` for the
    points of links ``>= r``, and ``dA_i/dtheta_r = z x (A_i - B_r)`` (i >= r) with ``B_r``
    the acceleration of joint r's origin (``B_0 = g e_y``). With ``a x (z x b) = a . b``
    and ``(z x a) x b = -a . b``:

    * ``r <= j``: ``dF_j/dtheta_r = -sum_{i >= j} m_i r_{j,i} . B_r``;
    * ``r > j``: ``dF_j/dtheta_r = sum_{i >= r} m_i [r_{j,i} . (A_i - B_r)
      - (c_i - o_r) . A_i]``.

    ``dA_i/dv_m = -2 (sum_{m <= k < i} l_k w_k e_k + [i >= m] com_i w_i e_i)`` gives
    ``dF_dv``, which equals ``2 C(theta, v)`` (Christoffel C: ``C v`` is quadratic in v
    with symmetric coefficients).
    """
    n = p.n
    if p.kind == KIND_POINT_MASS:
        for a in range(n):
            for b in range(n):
                dF_dtheta[a, b] = 0.0
                dF_dv[a, b] = 0.0
        return
    # accelerations A_i of the centres of mass and B_i of the joint origins (zero joint
    # accelerations, gravity as an upward base acceleration)
    w = 0.0
    bx = 0.0
    by = p.g
    for i in range(n):
        acc_joint[i, 0] = bx
        acc_joint[i, 1] = by
        w += dtheta[i]
        w2 = w * w
        ca = wk.cphi[i]
        sa = wk.sphi[i]
        acc_com[i, 0] = bx - p.com[i] * w2 * ca
        acc_com[i, 1] = by - p.com[i] * w2 * sa
        bx -= p.l[i] * w2 * ca
        by -= p.l[i] * w2 * sa
    for j in range(n):
        ojx = wk.o[j, 0]
        ojy = wk.o[j, 1]
        for r in range(n):
            s = 0.0
            if r <= j:
                brx = acc_joint[r, 0]
                bry = acc_joint[r, 1]
                for i in range(j, n):
                    s -= p.m[i] * ((wk.c[i, 0] - ojx) * brx + (wk.c[i, 1] - ojy) * bry)
            else:
                brx = acc_joint[r, 0]
                bry = acc_joint[r, 1]
                orx = wk.o[r, 0]
                ory = wk.o[r, 1]
                for i in range(r, n):
                    cx = wk.c[i, 0]
                    cy = wk.c[i, 1]
                    ax = acc_com[i, 0]
                    ay = acc_com[i, 1]
                    s += p.m[i] * ((cx - ojx) * (ax - brx) + (cy - ojy) * (ay - bry)
                                   - (cx - orx) * ax - (cy - ory) * ay)
            dF_dtheta[j, r] = s
    # dF/dv: dA_i/dv_m, accumulated over m <= i
    for j in range(n):
        for m in range(n):
            dF_dv[j, m] = 0.0
    for m in range(n):
        # w_k for k >= m (absolute angular velocities)
        sx = 0.0   # -2 sum_{m <= k < i} l_k w_k e_k, built as i increases
        sy = 0.0
        w = 0.0
        for k in range(m):
            w += dtheta[k]
        for i in range(m, n):
            w += dtheta[i]
            ca = wk.cphi[i]
            sa = wk.sphi[i]
            dax = sx - 2.0 * p.com[i] * w * ca
            day = sy - 2.0 * p.com[i] * w * sa
            mi = p.m[i]
            cx = wk.c[i, 0]
            cy = wk.c[i, 1]
            for j in range(i + 1):
                dF_dv[j, m] += mi * ((cx - wk.o[j, 0]) * day - (cy - wk.o[j, 1]) * dax)
            sx -= 2.0 * p.l[i] * w * ca
            sy -= 2.0 * p.l[i] * w * sa


@inlined
def potential_energy(p, wk):
    """Gravitational potential ``P(theta) = g sum_i m_i c_i,y`` [J]."""
    if p.kind == KIND_POINT_MASS:
        return p.m[0] * p.g * wk.o[2, 1]
    s = 0.0
    for i in range(p.n):
        s += p.m[i] * wk.c[i, 1]
    return p.g * s


# ----------------------------------------------------------------------------------------
# Python-level wrapper
# ----------------------------------------------------------------------------------------
class Model:
    """A Lagrangian model built from an :class:`ArmConfig` or a :class:`PointMassConfig`.

    Methods return fresh arrays; they are for tests, analysis and Python-level controllers.
    The simulator uses the compiled kernels directly.

    >>> from sim import ArmConfig, Model
    >>> arm = Model(ArmConfig.two_link())
    >>> arm.M([0.9, -1.6]).shape
    (2, 2)
    """

    def __init__(self, config: ArmConfig | PointMassConfig):
        self.config = config
        self.params = make_params(config)
        self.n = int(self.params.n)
        self._wk = make_work(self.n)

    def __repr__(self) -> str:
        return f"Model({self.config!r})"

    def _kin(self, theta):
        th = as_finite_vector(theta, self.n, "theta")
        kinematics(self.params, th, self._wk)
        return th

    def M(self, theta) -> np.ndarray:
        """Inertia matrix M(theta), shape (n, n) [kg m^2]."""
        self._kin(theta)
        out = np.empty((self.n, self.n))
        mass_matrix(self.params, self._wk, out)
        return out

    def dM(self, theta) -> np.ndarray:
        """``dM[l, j, k] = dM_jk / dtheta_l``, shape (n, n, n)."""
        self._kin(theta)
        mass_matrix_derivative(self.params, self._wk)
        return self._wk.dM.copy()

    def C(self, theta, dtheta) -> np.ndarray:
        """Christoffel Coriolis/centrifugal matrix C(theta, dtheta), shape (n, n)."""
        self._kin(theta)
        dth = as_finite_vector(dtheta, self.n, "dtheta")
        mass_matrix_derivative(self.params, self._wk)
        out = np.empty((self.n, self.n))
        coriolis_matrix(self.params, self._wk, dth, out)
        return out

    def G(self, theta) -> np.ndarray:
        """Gravity vector G(theta), shape (n,) [N m]."""
        self._kin(theta)
        out = np.empty(self.n)
        gravity_vector(self.params, self._wk, out)
        return out

    def smooth_force_jacobians(self, theta, dtheta) -> tuple[np.ndarray, np.ndarray]:
        """``(dF/dtheta, dF/dv)`` of ``F = C(theta, v) v + G(theta)`` at ``v = dtheta``,
        shapes (n, n) each [N m/rad], [N m s/rad] (:func:`smooth_force_jacobians`)."""
        self._kin(theta)
        dth = as_finite_vector(dtheta, self.n, "dtheta")
        dF_dtheta = np.empty((self.n, self.n))
        dF_dv = np.empty((self.n, self.n))
        smooth_force_jacobians(self.params, self._wk, dth, np.empty((self.n, 2)),
                               np.empty((self.n, 2)), dF_dtheta, dF_dv)
        return dF_dtheta, dF_dv

    def coriolis_vector(self, theta, dtheta) -> np.ndarray:
        """``C(theta, dtheta) dtheta`` by Newton–Euler, shape (n,) [N m]."""
        self._kin(theta)
        dth = as_finite_vector(dtheta, self.n, "dtheta")
        out = np.empty(self.n)
        coriolis_vector(self.params, self._wk, dth, out)
        return out

    def fk(self, theta) -> np.ndarray:
        """End-effector position p(theta) = (x, y) [m]."""
        self._kin(theta)
        out = np.empty(2)
        end_effector(self.params, self._wk, out)
        return out

    def joint_positions(self, theta) -> np.ndarray:
        """Positions of the joints and the end effector, shape (n + 1, 2) [m]."""
        self._kin(theta)
        return self._wk.o.copy()

    def jacobian(self, theta) -> np.ndarray:
        """End-effector Jacobian J(theta) = dp/dtheta, shape (2, n)."""
        self._kin(theta)
        out = np.empty((2, self.n))
        jacobian(self.params, self._wk, out)
        return out

    def jacobian_dot(self, theta, dtheta) -> np.ndarray:
        """dJ/dt along dtheta, shape (2, n)."""
        self._kin(theta)
        dth = as_finite_vector(dtheta, self.n, "dtheta")
        out = np.empty((2, self.n))
        jacobian_dot(self.params, self._wk, dth, out)
        return out

    def _point_link(self, link, s) -> tuple[int, float]:
        """``(link, s)`` of a point of this model, resolved and checked
        (:meth:`sim.config.ContactPoint.resolve`)."""
        q = ContactPoint(link, s)
        if isinstance(self.config, PointMassConfig):
            if not (q.link in (-1, 1) and q.s == 1.0):    # 1: the tip resolved, o[2]
                raise ConfigError(f"a point mass has a single point, the tip (link=-1, "
                                  f"s=1.0), got link={q.link}, s={q.s:g}. Call it with the "
                                  f"defaults, e.g. Model.point(theta).")
            return 1, 1.0
        return q.resolve(self.n), q.s

    def point(self, theta, link: int = -1, s: float = 1.0) -> np.ndarray:
        """Position (2,) [m] of the point at fraction ``s`` of link ``link`` (0-based;
        negative counts from the end), ``o_k + s l_k (cos phi_k, sin phi_k)``; the tip
        (``link=-1, s=1``) is :meth:`fk`, bitwise."""
        k, s = self._point_link(link, s)
        self._kin(theta)
        out = np.empty(2)
        point_position(self.params, self._wk, k, s, out)
        return out

    def point_jacobian(self, theta, link: int = -1, s: float = 1.0) -> np.ndarray:
        """Jacobian (2, n) of :meth:`point`, ``d p_{k,s} / d theta``; the tip's is
        :meth:`jacobian`, bitwise."""
        k, s = self._point_link(link, s)
        self._kin(theta)
        pt = np.empty(2)
        point_position(self.params, self._wk, k, s, pt)
        out = np.empty((2, self.n))
        point_jacobian(self.params, self._wk, k, pt, out)
        return out

    def point_jacobian_dot(self, theta, dtheta, link: int = -1, s: float = 1.0) -> np.ndarray:
        """Time derivative (2, n) of :meth:`point_jacobian` along ``dtheta``; the tip's is
        :meth:`jacobian_dot`, bitwise."""
        k, s = self._point_link(link, s)
        self._kin(theta)
        dth = as_finite_vector(dtheta, self.n, "dtheta")
        out = np.empty((2, self.n))
        point_jacobian_dot(self.params, self._wk, dth, k, s, out)
        return out

    def kinetic_energy(self, theta, dtheta) -> float:
        """T = 1/2 dtheta' M(theta) dtheta [J]."""
        dth = as_finite_vector(dtheta, self.n, "dtheta")
        return 0.5 * float(dth @ self.M(theta) @ dth)

    def potential_energy(self, theta) -> float:
        """Gravitational potential energy [J] (zero when gravity is off)."""
        self._kin(theta)
        return float(potential_energy(self.params, self._wk))
