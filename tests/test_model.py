"""Invariants and known answers of the Lagrangian models in :mod:`sim.model`.

The two-link closed forms are those of [MB08, §8.1] with the printed typos fixed (see
:func:`closed_form_two_link`); every other check is an invariant (symmetry, positivity,
skew-symmetry of ``dM/dt - 2C`` [MB08, §7, proof of Theorem 1 (b)]) or a comparison with
central finite differences, so that an error in one kernel cannot hide behind another.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim import ArmConfig, Model, NonFiniteError, PointMassConfig, ShapeError

RNG_SEED = 20080421
N_CONFIGS = 12
FD_EPS = 1e-5          # central differences: truncation ~ eps^2, round-off ~ 1e-16 / eps


def random_arm(n: int, seed: int) -> ArmConfig:
    rng = np.random.default_rng(seed)
    lengths = rng.uniform(0.2, 1.0, n)
    return ArmConfig(
        lengths=tuple(lengths),
        masses=tuple(rng.uniform(0.3, 3.0, n)),
        inertias=tuple(rng.uniform(0.01, 0.5, n)),
        com=tuple(rng.uniform(0.0, 1.0, n) * lengths),
        g=9.81,
    )


MODELS = {
    "two_link": ArmConfig.two_link(),
    "three_link": ArmConfig.three_link(),
    "random_4_link": random_arm(4, seed=4),
    "point_mass": PointMassConfig(mass=2.5),
}
ARMS = [k for k, cfg in MODELS.items() if isinstance(cfg, ArmConfig)]


@pytest.fixture(params=list(MODELS), scope="module")
def model(request) -> Model:
    return Model(MODELS[request.param])


@pytest.fixture(params=ARMS, scope="module")
def arm(request) -> Model:
    return Model(MODELS[request.param])


def states(n: int, count: int = N_CONFIGS, seed: int = RNG_SEED):
    """Random ``(theta, dtheta)`` pairs: angles in [-pi, pi], rates in [-3, 3] rad/s."""
    rng = np.random.default_rng(seed + n)
    for _ in range(count):
        yield rng.uniform(-np.pi, np.pi, n), rng.uniform(-3.0, 3.0, n)


def fd(f, x, direction, eps=FD_EPS):
    """Central difference of ``f`` at ``x`` along ``direction``."""
    x = np.asarray(x, float)
    return (np.asarray(f(x + eps * direction)) - np.asarray(f(x - eps * direction))) / (2 * eps)


def christoffel_fd(model: Model, theta, dtheta) -> np.ndarray:
    """``C_jk = sum_l 1/2 (dM_jk/dth_l + dM_jl/dth_k - dM_kl/dth_j) dth_l`` with every
    ``dM/dth_l`` from central differences of ``M`` (independent of ``Model.dM``)."""
    n = model.n
    D = np.array([fd(model.M, theta, np.eye(n)[l]) for l in range(n)])  # D[l, j, k]
    return 0.5 * (np.einsum("ljk,l->jk", D, dtheta) + np.einsum("kjl,l->jk", D, dtheta)
                  - np.einsum("jkl,l->jk", D, dtheta))


# ----------------------------------------------------------------------------------------
# closed-form two-link model [MB08, §8.1]
# ----------------------------------------------------------------------------------------
def closed_form_two_link(cfg: ArmConfig, theta, dtheta):
    """``M, C theta_dot, G, T, P, p`` of the two-link arm of [MB08, §8.1], written out by hand.

    Generalised from mid-link centres of mass to ``com = (lc1, lc2)`` (``lc_i = l_i / 2``
    gives the paper's expressions). Two deliberate departures from the printed formulas:

    * ``M11``: the paper prints ``m2 (l1^2 + l2^2/4 l1 l2 cos th2)``; its own kinetic
      energy ``T`` gives ``m2 (l1^2 + l2^2/4 + l1 l2 cos th2)`` (a lost "+").
    * ``G``: derived from the paper's potential
      ``P = m1 g lc1 sin th1 + m2 g (l1 sin th1 + lc2 sin(th1 + th2))``, so
      ``G1 = g [(m1 lc1 + m2 l1) cos th1 + m2 lc2 cos(th1 + th2)]``, i.e.
      ``g/2 [l1 (m1 + 2 m2) cos th1 + m2 l2 cos(th1 + th2)]`` at mid-link. The printed
      ``(2 m1 + m2)`` agrees only when ``m1 = m2``.

    The Coriolis vector uses the paper's printed ``C`` matrix, ``C11 = -2 h dth2``,
    ``C12 = -h dth2``, ``C21 = h dth1``, ``C22 = 0`` with ``h = m2 l1 lc2 sin th2``; only
    the product ``C theta_dot`` is the Lagrangian one (the matrix is not Christoffel).
    """
    (l1, l2), (m1, m2), (I1, I2), (lc1, lc2) = cfg.lengths, cfg.masses, cfg.inertias, cfg.com
    g = cfg.g if cfg.gravity else 0.0
    t1, t2 = theta
    d1, d2 = dtheta
    c2 = np.cos(t2)
    M11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + I1 + I2
    M12 = m2 * lc2**2 + m2 * l1 * lc2 * c2 + I2
    M22 = m2 * lc2**2 + I2
    M = np.array([[M11, M12], [M12, M22]])
    h = m2 * l1 * lc2 * np.sin(t2)
    C_paper = np.array([[-2 * h * d2, -h * d2], [h * d1, 0.0]])
    G = g * np.array([(m1 * lc1 + m2 * l1) * np.cos(t1) + m2 * lc2 * np.cos(t1 + t2),
                      m2 * lc2 * np.cos(t1 + t2)])
    T = (m1 * lc1**2 * d1**2 / 2
         + m2 / 2 * (l1**2 * d1**2 + lc2**2 * (d1 + d2)**2
                     + 2 * l1 * lc2 * (d1**2 + d1 * d2) * c2)
         + (I1 * d1**2 + I2 * (d1 + d2)**2) / 2)
    P = m1 * g * lc1 * np.sin(t1) + m2 * g * (l1 * np.sin(t1) + lc2 * np.sin(t1 + t2))
    p = np.array([l1 * np.cos(t1) + l2 * np.cos(t1 + t2), l1 * np.sin(t1) + l2 * np.sin(t1 + t2)])
    return M, C_paper, G, T, P, p


TWO_LINK_VARIANTS = {
    "paper": ArmConfig.two_link(),
    "non_default": ArmConfig(lengths=(0.7, 0.3), masses=(2.0, 0.45), inertias=(0.3, 0.05),
                             com=(0.2, 0.27), g=9.5),
    "com_at_joints": ArmConfig(lengths=(0.4, 0.9), masses=(0.6, 1.7), inertias=(0.02, 0.4),
                               com=(0.0, 0.9)),
}


@pytest.fixture(params=list(TWO_LINK_VARIANTS))
def two_link_cfg(request) -> ArmConfig:
    return TWO_LINK_VARIANTS[request.param]


def test_closed_form_paper_values_at_default():
    """The generalised closed form reduces to the printed [MB08, §8.1] expressions (with the
    "+" restored) for the paper's arm; guards the reference itself."""
    cfg = ArmConfig.two_link()
    (l1, l2), (m1, m2), (I1, I2) = cfg.lengths, cfg.masses, cfg.inertias
    th = np.array([0.3, -1.1])
    M, _, G, _, _, _ = closed_form_two_link(cfg, th, np.zeros(2))
    c2 = np.cos(th[1])
    assert M[0, 0] == pytest.approx(m1 * l1**2 / 4 + m2 * (l1**2 + l2**2 / 4 + l1 * l2 * c2)
                                    + I1 + I2, rel=1e-15)
    assert M[0, 1] == pytest.approx(m2 * l2**2 / 4 + m2 * l1 * l2 / 2 * c2 + I2, rel=1e-15)
    assert M[1, 1] == pytest.approx(m2 * l2**2 / 4 + I2, rel=1e-15)
    g = cfg.g
    assert G[0] == pytest.approx(g / 2 * (l1 * (m1 + 2 * m2) * np.cos(th[0])
                                          + m2 * l2 * np.cos(th.sum())), rel=1e-15)
    assert G[1] == pytest.approx(m2 * g * l2 / 2 * np.cos(th.sum()), rel=1e-15)


def test_two_link_matches_closed_form(two_link_cfg):
    """M, G, T, P and fk of the n-link kernels equal the hand-written two-link model of
    [MB08, §8.1] to ~1e-14, also with non-default masses, lengths and centres of mass."""
    model = Model(two_link_cfg)
    for theta, dtheta in states(2):
        M, _, G, T, P, p = closed_form_two_link(two_link_cfg, theta, dtheta)
        np.testing.assert_allclose(model.M(theta), M, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(model.G(theta), G, rtol=1e-14, atol=1e-13)
        np.testing.assert_allclose(model.kinetic_energy(theta, dtheta), T, rtol=1e-13)
        np.testing.assert_allclose(model.potential_energy(theta), P, rtol=1e-14, atol=1e-13)
        np.testing.assert_allclose(model.fk(theta), p, rtol=1e-14, atol=1e-15)


def test_two_link_coriolis_vector_matches_closed_form(two_link_cfg):
    """``C(theta, dtheta) dtheta`` equals the Lagrangian Coriolis/centrifugal vector of
    [MB08, §8.1] (the printed C matrix times dtheta)."""
    model = Model(two_link_cfg)
    for theta, dtheta in states(2):
        _, C_paper, *_ = closed_form_two_link(two_link_cfg, theta, dtheta)
        np.testing.assert_allclose(model.C(theta, dtheta) @ dtheta, C_paper @ dtheta,
                                   rtol=1e-13, atol=1e-13)


def test_paper_C_matrix_is_not_christoffel_but_ours_is():
    """Same vector, different matrices: only the Christoffel C makes ``dM/dt - 2C``
    skew-symmetric ([MB08, §7, proof of Theorem 1 (b)] needs it). The printed matrix fails
    the property, ours passes: the skew-symmetry test below can tell them apart."""
    cfg = ArmConfig.two_link()
    model = Model(cfg)
    theta, dtheta = np.array([0.4, 1.2]), np.array([1.5, -2.0])
    _, C_paper, *_ = closed_form_two_link(cfg, theta, dtheta)
    Mdot = fd(model.M, theta, dtheta)
    N_paper = Mdot - 2 * C_paper
    N_ours = Mdot - 2 * model.C(theta, dtheta)
    assert np.linalg.norm(N_paper + N_paper.T) > 0.1 * np.linalg.norm(Mdot)
    assert np.linalg.norm(N_ours + N_ours.T) < 1e-8 * np.linalg.norm(Mdot)


# ----------------------------------------------------------------------------------------
# invariants on every model
# ----------------------------------------------------------------------------------------
def test_mass_matrix_symmetric_positive_definite(model):
    """M = M^T ≻ 0 [MB08, eq. (1)]; for an arm moreover M - S^T diag(I) S ⪰ 0, where S maps
    joint rates to absolute link rates (the rotational part of T is a lower bound)."""
    n = model.n
    S = np.tril(np.ones((n, n)))
    for theta, _ in states(n):
        M = model.M(theta)
        assert M.shape == (n, n)
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0.0
        if isinstance(model.config, ArmConfig):
            rot = S.T @ np.diag(model.config.inertias) @ S
            assert np.linalg.eigvalsh(M - rot).min() > -1e-12 * np.linalg.norm(M)
        else:
            np.testing.assert_array_equal(M, model.config.mass * np.eye(2))


def test_kinetic_energy_is_quadratic_form(model):
    for theta, dtheta in states(model.n, count=4):
        T = model.kinetic_energy(theta, dtheta)
        assert pytest.approx(0.5 * dtheta @ model.M(theta) @ dtheta, rel=1e-14) == T
        assert T > 0.0


def test_mass_matrix_derivative_matches_finite_differences(model):
    """``Model.dM[l] = dM/dtheta_l`` equals central differences of ``M``."""
    n = model.n
    for theta, _ in states(n, count=6):
        dM = model.dM(theta)
        assert dM.shape == (n, n, n)
        for l in range(n):
            ref = fd(model.M, theta, np.eye(n)[l])
            np.testing.assert_allclose(dM[l], ref, rtol=0, atol=1e-8)
        if isinstance(model.config, ArmConfig):   # non-trivial: the arm's M depends on theta
            assert np.abs(dM).max() > 1e-2


def test_mdot_minus_2c_is_skew_symmetric(model):
    """``N = dM/dt - 2C`` is skew-symmetric, with ``dM/dt`` from central differences of M
    along ``dtheta``: ``||N + N^T|| <= 1e-8 ||dM/dt||`` plus the round-off floor of the
    differences, ``1e-10 ||M||`` (~ machine eps ||M|| / FD_EPS)."""
    for theta, dtheta in states(model.n):
        Mdot = fd(model.M, theta, dtheta)
        C = model.C(theta, dtheta)
        N = Mdot - 2 * C
        if isinstance(model.config, PointMassConfig):
            np.testing.assert_array_equal(C, 0.0)
            np.testing.assert_array_equal(Mdot, 0.0)
            continue
        scale = np.linalg.norm(Mdot)
        assert scale > 1e-3
        floor = 1e-10 * np.linalg.norm(model.M(theta))
        assert np.linalg.norm(N + N.T) <= 1e-8 * scale + floor
        assert np.linalg.norm(N - N.T) > 0.1 * scale   # N itself is not zero


def test_coriolis_matrix_is_christoffel(arm):
    """``Model.C`` equals the Christoffel matrix built from finite differences of M, and is
    linear in ``dtheta``."""
    for theta, dtheta in states(arm.n, count=6):
        C = arm.C(theta, dtheta)
        np.testing.assert_allclose(C, christoffel_fd(arm, theta, dtheta), rtol=0, atol=1e-8)
        np.testing.assert_allclose(arm.C(theta, -2.5 * dtheta), -2.5 * C, rtol=1e-14,
                                   atol=1e-14)
        # C(theta, dtheta) dtheta is the quadratic Coriolis/centrifugal vector: zero rates
        # give zero, and it is even in dtheta
        np.testing.assert_array_equal(arm.C(theta, np.zeros(arm.n)), 0.0)
        np.testing.assert_allclose(arm.C(theta, -dtheta) @ -dtheta, C @ dtheta,
                                   rtol=1e-14, atol=1e-14)


# ----------------------------------------------------------------------------------------
# kinematics
# ----------------------------------------------------------------------------------------
def explicit_fk(cfg: ArmConfig, theta) -> np.ndarray:
    phi = np.cumsum(theta)
    L = np.array(cfg.lengths)
    return np.array([L @ np.cos(phi), L @ np.sin(phi)])


def test_fk_two_link_formula():
    """``p = (l1 cos th1 + l2 cos(th1 + th2), l1 sin th1 + l2 sin(th1 + th2))`` [MB08, Fig. 5]."""
    cfg = ArmConfig.two_link(lengths=(0.8, 0.35))
    model = Model(cfg)
    for theta, _ in states(2):
        t1, t2 = theta
        ref = [0.8 * np.cos(t1) + 0.35 * np.cos(t1 + t2), 0.8 * np.sin(t1) + 0.35 * np.sin(t1 + t2)]
        np.testing.assert_allclose(model.fk(theta), ref, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(model.fk([0.0, 0.0]), [1.15, 0.0], rtol=1e-15)
    np.testing.assert_allclose(model.fk([np.pi / 2, -np.pi / 2]), [0.35, 0.8], atol=1e-15)


def test_fk_and_joint_positions(model):
    for theta, _ in states(model.n, count=4):
        p = model.fk(theta)
        joints = model.joint_positions(theta)
        np.testing.assert_array_equal(joints[-1], p)
        if isinstance(model.config, ArmConfig):
            np.testing.assert_allclose(p, explicit_fk(model.config, theta), rtol=1e-13,
                                       atol=1e-14)
            np.testing.assert_array_equal(joints[0], [0.0, 0.0])
            seg = np.linalg.norm(np.diff(joints, axis=0), axis=1)
            np.testing.assert_allclose(seg, model.config.lengths, rtol=1e-13)
        else:
            np.testing.assert_array_equal(p, theta)


def test_jacobian_matches_finite_differences(model):
    n = model.n
    for theta, _ in states(n, count=6):
        J = model.jacobian(theta)
        assert J.shape == (2, n)
        ref = np.column_stack([fd(model.fk, theta, np.eye(n)[k]) for k in range(n)])
        np.testing.assert_allclose(J, ref, rtol=0, atol=1e-9)


def test_jacobian_dot_matches_finite_differences(model):
    """``dJ/dt`` along ``dtheta`` equals ``(J(th + eps dth) - J(th - eps dth)) / (2 eps)``."""
    n = model.n
    for theta, dtheta in states(n, count=6):
        Jd = model.jacobian_dot(theta, dtheta)
        ref = fd(model.jacobian, theta, dtheta)
        np.testing.assert_allclose(Jd, ref, rtol=0, atol=1e-8)
        if isinstance(model.config, ArmConfig):
            assert np.abs(Jd).max() > 1e-2


# ----------------------------------------------------------------------------------------
# gravity
# ----------------------------------------------------------------------------------------
def test_gravity_is_gradient_of_potential(model):
    """``G = dP/dtheta`` (finite differences of ``Model.potential_energy``)."""
    n = model.n
    for theta, _ in states(n, count=6):
        ref = np.array([fd(model.potential_energy, theta, np.eye(n)[k]) for k in range(n)])
        np.testing.assert_allclose(model.G(theta), ref, rtol=0, atol=1e-8)
        assert np.abs(model.G(theta)).max() > 0.1


def test_point_mass_gravity():
    m = Model(PointMassConfig(mass=2.0, g=9.0))
    np.testing.assert_array_equal(m.G([0.3, -4.0]), [0.0, 18.0])
    assert m.potential_energy([0.3, -4.0]) == pytest.approx(-72.0, rel=1e-15)


@pytest.mark.parametrize("cfg", [ArmConfig.two_link(gravity=False),
                                 ArmConfig.three_link(gravity=False),
                                 ArmConfig.two_link(g=0.0),
                                 PointMassConfig(gravity=False)],
                         ids=["two_link", "three_link", "two_link_g0", "point_mass"])
def test_gravity_off(cfg):
    model = Model(cfg)
    for theta, _ in states(model.n, count=4):
        np.testing.assert_array_equal(model.G(theta), 0.0)
        assert model.potential_energy(theta) == 0.0


def test_gravity_scales_with_g_and_masses():
    base = Model(ArmConfig.three_link())
    heavy = Model(ArmConfig.three_link(masses=(2.0, 2.0, 1.0), g=2 * 9.81))
    for theta, _ in states(3, count=3):
        np.testing.assert_allclose(heavy.G(theta), 4 * base.G(theta), rtol=1e-14, atol=1e-14)


# ----------------------------------------------------------------------------------------
# input checking of the Python wrapper
# ----------------------------------------------------------------------------------------
def test_model_rejects_bad_theta():
    model = Model(ArmConfig.two_link())
    with pytest.raises(ShapeError, match=r"theta must have shape \(2,\), got shape \(3,\)"):
        model.M([0.0, 0.0, 0.0])
    with pytest.raises(NonFiniteError, match=r"dtheta must be finite.*indices \[1\]"):
        model.C([0.0, 0.0], [0.0, np.nan])


# ----------------------------------------------------------------------------------------
# Jacobians of the smooth forces (the θ-method's W, issue 9)
# ----------------------------------------------------------------------------------------
def test_smooth_force_jacobians_match_finite_differences(model):
    """``dF/dtheta`` and ``dF/dv`` of ``F = C(theta, v) v + G(theta)`` (analytic, Newton–
    Euler) equal central differences of ``C v + G`` built from the Christoffel matrix and
    the gravity vector (independent code paths); ``dF/dv = 2 C`` exactly in exact
    arithmetic (``C v`` is a quadratic form in v with symmetric coefficients), and
    ``dG/dtheta`` (the v = 0 part) is symmetric, the Hessian of the potential."""
    n = model.n

    def force(theta, v):
        return model.C(theta, v) @ v + model.G(theta)

    eps = 1e-6
    for theta, dtheta in states(n, count=5):
        dq, dv = model.smooth_force_jacobians(theta, dtheta)
        assert dq.shape == dv.shape == (n, n)
        fq = np.column_stack([(force(theta + eps * d, dtheta) - force(theta - eps * d, dtheta))
                              / (2 * eps) for d in np.eye(n)])
        fv = np.column_stack([(force(theta, dtheta + eps * d) - force(theta, dtheta - eps * d))
                              / (2 * eps) for d in np.eye(n)])
        scale = 1.0 + np.abs(fq).max() + np.abs(fv).max()
        np.testing.assert_allclose(dq, fq, rtol=0, atol=1e-8 * scale)
        np.testing.assert_allclose(dv, fv, rtol=0, atol=1e-8 * scale)
        np.testing.assert_allclose(dv, 2 * model.C(theta, dtheta), rtol=0, atol=1e-13 * scale)
        dG, dv0 = model.smooth_force_jacobians(theta, np.zeros(n))
        np.testing.assert_allclose(dG, dG.T, rtol=0, atol=1e-13 * scale)
        np.testing.assert_array_equal(dv0, 0.0)
        if isinstance(model.config, ArmConfig):
            assert np.abs(dq).max() > 1e-2
        else:
            np.testing.assert_array_equal(dq, 0.0)


def test_coriolis_vector_equals_christoffel_form(model):
    for theta, dtheta in states(model.n, count=4):
        np.testing.assert_allclose(model.coriolis_vector(theta, dtheta),
                                   model.C(theta, dtheta) @ dtheta, rtol=1e-12, atol=1e-13)


def test_same_model_compares_every_parameter():
    """The closed loop lets the control law compute the plant's kinematics, M and G only
    when :func:`sim.model.same_model` says the two models are one (controllers.loop); every
    parameter must therefore count, and the kind, and gravity."""
    from dataclasses import replace

    from sim.model import make_params, same_model

    base = ArmConfig(lengths=(0.7, 0.3), masses=(2.0, 0.45), inertias=(0.3, 0.05))
    p = make_params(base)
    assert same_model(p, make_params(replace(base)))
    for other in (replace(base, masses=(base.masses[0], base.masses[1] * 1.000001)),
                  replace(base, lengths=(base.lengths[0] + 1e-12, base.lengths[1])),
                  replace(base, com=(base.com[0], base.com[1] * 0.5)),
                  replace(base, inertias=(base.inertias[0] * 2, base.inertias[1])),
                  replace(base, gravity=False),
                  base.with_tip_mass(0.1),
                  PointMassConfig(mass=2.0)):
        q = make_params(other)
        assert not same_model(p, q) and not same_model(q, p), other


@pytest.mark.parametrize("name", ARMS)
def test_kinematics_keeps_cos_and_sin_of_the_link_angles(name):
    """jacobian_dot, coriolis_vector and the smooth forces' Jacobians read cos/sin of the
    absolute angles from ModelWork instead of computing them again: kinematics must leave
    them there, for the angles it left in ``phi``."""
    import math

    from sim.model import kinematics, make_params, make_work

    cfg = MODELS[name]
    p, wk = make_params(cfg), make_work(cfg.n)
    theta = np.linspace(-2.0, 1.3, cfg.n)
    kinematics(p, theta, wk)
    np.testing.assert_allclose(wk.phi, np.cumsum(theta), rtol=1e-15)
    for k in range(cfg.n):
        assert wk.cphi[k] == pytest.approx(math.cos(wk.phi[k]), rel=1e-15, abs=1e-16)
        assert wk.sphi[k] == pytest.approx(math.sin(wk.phi[k]), rel=1e-15, abs=1e-16)
