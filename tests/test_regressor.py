"""Invariants and closed forms of the Slotine–Li regressor in :mod:`controllers.regressor`.

``Y pi`` is checked against :class:`sim.Model`'s ``M a + C v + G`` (Christoffel C), and,
independently of sim.model, against itself: the inertia matrix and the Coriolis matrix read
off ``Y`` must satisfy ``dM/dt - 2C`` skew-symmetric with ``dM/dt`` from finite differences
[MB08, §7, proof of Theorem 1 (b)]. The paper-coordinate regressor is checked against
:class:`controllers.PaperCoordinates`' ``M_q``, ``C_q``, ``G_q`` [MB08, eq. (11)].
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from controllers import PaperCoordinates
from controllers.regressor import (
    FIRST_MOMENT,
    JOINT_INERTIA,
    MASS,
    ParameterBounds,
    arm_from_parameters,
    joint_regressor,
    link_parameters,
    paper_regressor,
    payload_parameters,
    project_parameters,
    project_parameters_into,
    regressor,
)
from sim import ArmConfig, ConfigError, Model, NonFiniteError, PointMassConfig, ShapeError, Wall
from sim.model import make_params

RNG_SEED = 20080421
N_STATES = 10
REL_TOL = 1e-10
FD_EPS = 1e-5


def random_arm(n: int, seed: int, gravity: bool = True) -> ArmConfig:
    rng = np.random.default_rng(seed)
    lengths = rng.uniform(0.2, 1.0, n)
    return ArmConfig(lengths=tuple(lengths), masses=tuple(rng.uniform(0.3, 3.0, n)),
                     inertias=tuple(rng.uniform(0.01, 0.5, n)),
                     com=tuple(rng.uniform(0.0, 1.0, n) * lengths), gravity=gravity)


def random_inputs(n: int, seed: int, count: int = N_STATES):
    """``(theta, dtheta, v_r, a_r)``: angles in [-pi, pi], rates and references in [-3, 3]."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield (rng.uniform(-np.pi, np.pi, n), rng.uniform(-3, 3, n), rng.uniform(-3, 3, n),
               rng.uniform(-3, 3, n))


def rel_err(a, b) -> float:
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


ARMS = [(n, seed, grav) for n in (2, 3, 4) for seed, grav in ((n, True), (10 + n, False))]


@pytest.mark.parametrize("n, seed, gravity", ARMS)
def test_regressor_times_parameters_is_the_dynamics(n, seed, gravity):
    arm = random_arm(n, seed, gravity)
    model = Model(arm)
    pi = link_parameters(arm)
    for theta, dtheta, v_r, a_r in random_inputs(n, seed):
        expected = model.M(theta) @ a_r + model.C(theta, dtheta) @ v_r + model.G(theta)
        assert rel_err(regressor(arm, theta, dtheta, v_r, a_r) @ pi, expected) < REL_TOL


def test_two_link_closed_form():
    """The textbook 2R regressor (Slotine & Li 1991, §9.2) with gravity, written out."""
    arm = random_arm(2, 7)
    (l1, _), (m1, m2), (c1, c2), (I1, I2) = arm.lengths, arm.masses, arm.com, arm.inertias
    g = arm.g
    theta, dtheta, v, a = next(random_inputs(2, 7, 1))
    t1, t2 = theta
    ca, sa = math.cos(t2), math.sin(t2)
    h = m2 * l1 * c2 * sa
    M = np.array([[I1 + m1 * c1**2 + I2 + m2 * (l1**2 + c2**2 + 2 * l1 * c2 * ca),
                   I2 + m2 * (c2**2 + l1 * c2 * ca)],
                  [I2 + m2 * (c2**2 + l1 * c2 * ca), I2 + m2 * c2**2]])
    C = np.array([[-h * dtheta[1], -h * (dtheta[0] + dtheta[1])], [h * dtheta[0], 0.0]])
    G = g * np.array([(m1 * c1 + m2 * l1) * math.cos(t1) + m2 * c2 * math.cos(t1 + t2),
                      m2 * c2 * math.cos(t1 + t2)])
    Y = regressor(arm, theta, dtheta, v, a)
    assert rel_err(Y @ link_parameters(arm), M @ a + C @ v + G) < REL_TOL


@pytest.mark.parametrize("n", [2, 3, 4])
def test_regressor_does_not_depend_on_the_dynamic_parameters(n):
    base = random_arm(n, n)
    other = random_arm(n, 100 + n)
    other = ArmConfig(lengths=base.lengths, masses=other.masses, inertias=other.inertias,
                      com=tuple(np.array(other.com) / np.array(other.lengths)
                                * np.array(base.lengths)))
    assert other.masses != base.masses and other.com != base.com
    for args in random_inputs(n, n, 3):
        Y1, Y2 = regressor(base, *args), regressor(other, *args)
        np.testing.assert_array_equal(Y1, Y2)
        # hence linearity: Y (pi1 + pi2) = dynamics(pi1) + dynamics(pi2)
        pi1, pi2 = link_parameters(base), link_parameters(other)
        theta, dtheta, v, a = args
        dyn = [mdl.M(theta) @ a + mdl.C(theta, dtheta) @ v + mdl.G(theta)
               for mdl in (Model(base), Model(other))]
        assert rel_err(Y1 @ (pi1 + pi2), dyn[0] + dyn[1]) < REL_TOL


def test_regressor_accepts_config_model_and_params_alike():
    arm = random_arm(3, 3)
    args = next(random_inputs(3, 3, 1))
    Y = regressor(arm, *args)
    np.testing.assert_array_equal(regressor(Model(arm), *args), Y)
    np.testing.assert_array_equal(regressor(make_params(arm), *args), Y)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_mass_columns_are_the_previous_links_tip(n):
    """Non-minimality, exactly: m_0 has a zero column; m_i's is link i-1's (1, l, l^2)."""
    arm = random_arm(n, n)
    for args in random_inputs(n, n, 3):
        Y = regressor(arm, *args)
        np.testing.assert_array_equal(Y[:, 0], 0.0)
        for i in range(1, n):
            l = arm.lengths[i - 1]
            tip = Y[:, 3 * i - 3] + l * Y[:, 3 * i - 2] + l * l * Y[:, 3 * i - 1]
            assert rel_err(Y[:, 3 * i], tip) < REL_TOL


@pytest.mark.parametrize("n", [2, 3, 4])
@pytest.mark.parametrize("gravity", [True, False])
def test_base_parameter_count(n, gravity):
    """Stacked over many states, Y has rank 2n (2n - 1 without gravity): the base set."""
    arm = random_arm(n, n, gravity)
    stacked = np.vstack([regressor(arm, *args) for args in random_inputs(n, n, 40)])
    assert np.linalg.matrix_rank(stacked) == (2 * n if gravity else 2 * n - 1)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_tip_mass_fold(n):
    arm = random_arm(n, n)
    for mass in (0.0, 0.37, 2.5):
        delta = link_parameters(arm.with_tip_mass(mass)) - link_parameters(arm)
        l_n = arm.lengths[-1]
        expected = np.zeros(3 * n)
        expected[-3:] = (mass, mass * l_n, mass * l_n**2)
        np.testing.assert_allclose(delta, expected, rtol=0, atol=1e-13)
        np.testing.assert_allclose(payload_parameters(arm, mass), expected, rtol=1e-15)
    # Y times the payload's parameters is the tip point mass's torque m J^T (J a + dJ v + g e_y)
    model = Model(arm)
    for theta, dtheta, v, a in random_inputs(n, n, 3):
        J, dJ = model.jacobian(theta), model.jacobian_dot(theta, dtheta)
        torque = 0.8 * J.T @ (J @ a + dJ @ v + np.array([0.0, arm.g]))
        Y = regressor(arm, theta, dtheta, v, a)
        assert rel_err(Y @ payload_parameters(arm, 0.8), torque) < REL_TOL


@pytest.mark.parametrize("n", [2, 3, 4])
def test_parameters_round_trip(n):
    for arm in (random_arm(n, n), random_arm(n, n).with_tip_mass(1.3)):
        back = arm_from_parameters(link_parameters(arm), arm)
        for field in ("masses", "com", "inertias"):
            np.testing.assert_allclose(getattr(back, field), getattr(arm, field), rtol=1e-12)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_coriolis_from_the_regressor_and_skew_symmetry(n):
    """Read M, C, G off Y alone; C dtheta = Y(th, dth, dth, 0) pi - G; dM/dt - 2C skew."""
    arm = random_arm(n, n)
    pi = link_parameters(arm)
    zero = np.zeros(n)
    eye = np.eye(n)

    def G_of(theta):
        return regressor(arm, theta, zero, zero, zero) @ pi

    def M_of(theta):
        G = G_of(theta)
        return np.column_stack([regressor(arm, theta, zero, zero, eye[k]) @ pi - G
                                for k in range(n)])

    def C_of(theta, dtheta):
        G = G_of(theta)
        return np.column_stack([regressor(arm, theta, dtheta, eye[k], zero) @ pi - G
                                for k in range(n)])

    for theta, dtheta, _, _ in random_inputs(n, n, 4):
        C = C_of(theta, dtheta)
        Y = regressor(arm, theta, dtheta, dtheta, zero)
        assert rel_err(Y @ pi - G_of(theta), C @ dtheta) < REL_TOL
        M = M_of(theta)
        np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(M) > 0)
        dM = (M_of(theta + FD_EPS * dtheta) - M_of(theta - FD_EPS * dtheta)) / (2 * FD_EPS)
        N = dM - 2 * C
        scale = max(1.0, float(np.max(np.abs(dM))))
        np.testing.assert_allclose(N + N.T, 0.0, atol=1e-8 * scale)
        assert abs(dtheta @ N @ dtheta) < 1e-8 * scale
        # Christoffel symmetry: C(theta, dtheta) v = C(theta, v) dtheta
        v = np.linspace(-1.0, 2.0, n)
        assert rel_err(C @ v, C_of(theta, v) @ dtheta) < REL_TOL


WALL_SETS = {"none": (), "floor": (Wall.floor(y=-0.3),),
             "corner": (Wall.floor(y=-0.3), Wall.x_max(0.4))}


@pytest.mark.parametrize("n", [2, 3, 4])
@pytest.mark.parametrize("walls", list(WALL_SETS))
def test_paper_regressor_matches_paper_coordinate_dynamics(n, walls):
    arm = random_arm(n, n)
    coords = PaperCoordinates(arm, WALL_SETS[walls])
    pi = link_parameters(arm)
    rng = np.random.default_rng(RNG_SEED + n)
    checked = 0
    for _ in range(200):
        if checked == 6:
            break
        theta = rng.uniform(-np.pi, np.pi, n)
        if np.linalg.cond(coords.jacobian(theta)) > 1e3:
            continue  # near a singularity of Q the comparison measures round-off only
        dtheta, dq_r, ddq_r = (rng.uniform(-3, 3, n) for _ in range(3))
        expected = (coords.M_q(theta) @ ddq_r + coords.C_q(theta, dtheta) @ dq_r
                    + coords.G_q(theta))
        Y_q = paper_regressor(coords, theta, dtheta, dq_r, ddq_r)
        assert Y_q.shape == (n, 3 * n)
        assert rel_err(Y_q @ pi, expected) < 1e-9
        checked += 1
    assert checked == 6


def test_paper_regressor_rejects_a_non_coordinate_object():
    with pytest.raises(ConfigError, match="PaperCoordinates"):
        paper_regressor(ArmConfig.two_link(), [0.1, 0.2], [0, 0], [0, 0], [0, 0])


# ----------------------------------------------------------------------------------------
# projection
# ----------------------------------------------------------------------------------------
BOUNDS = ParameterBounds(m_min=0.05, m_max=5.0, I_min=1e-3)


def is_physical(pi, bounds=BOUNDS) -> bool:
    n = pi.size // 3
    m_min, m_max, I_min, J_max, com_max = bounds.arrays(n)
    m, h, J = pi[MASS::3], pi[FIRST_MOMENT::3], pi[JOINT_INERTIA::3]
    # J - h^2/m loses the last bits of J when h^2/m is large: compare relative to J
    return bool(np.all(m >= m_min) and np.all(m <= m_max) and np.all(J_max >= J)
                and np.all(np.abs(h) <= m * com_max)
                and np.all(J - h * h / m >= I_min - 1e-14 * np.abs(J)))


@pytest.mark.parametrize("n", [2, 3, 4])
def test_projection_leaves_a_physical_estimate_unchanged(n):
    pi = link_parameters(random_arm(n, n))
    assert is_physical(pi)
    np.testing.assert_array_equal(project_parameters(pi, BOUNDS), pi)


@pytest.mark.parametrize("seed", range(5))
def test_projection_is_idempotent_and_lands_in_the_physical_set(seed):
    rng = np.random.default_rng(seed)
    n = 3
    pi = rng.normal(0.0, 2.0, 3 * n)          # negative masses, inertias, anything
    pi[3] = 9.0                                # above m_max
    assert not is_physical(pi)
    once = project_parameters(pi, BOUNDS)
    assert is_physical(once)
    np.testing.assert_array_equal(project_parameters(once, BOUNDS), once)
    np.testing.assert_array_equal(once[FIRST_MOMENT::3], pi[FIRST_MOMENT::3])  # h kept
    assert once[3] == 5.0


def test_projection_with_per_link_bounds_and_the_kernel():
    bounds = ParameterBounds(m_min=(0.1, 0.2), m_max=(1.0, 2.0), I_min=(0.0, 0.01))
    pi = np.array([0.01, 0.3, 0.0, 3.0, -0.4, 0.0])
    out = project_parameters(pi, bounds)
    np.testing.assert_allclose(out, [0.1, 0.3, 0.9, 2.0, -0.4, 0.08 + 0.01], rtol=1e-15)
    work = pi.copy()
    changed = project_parameters_into(work, *bounds.arrays(2))
    np.testing.assert_array_equal(work, out)
    assert changed == 4
    assert project_parameters_into(work, *bounds.arrays(2)) == 0
    assert np.all(pi == [0.01, 0.3, 0.0, 3.0, -0.4, 0.0])  # the wrapper copies


@pytest.mark.parametrize("seed", range(5))
def test_bounded_projection_is_idempotent_and_lands_in_the_bounded_set(seed):
    """With com_max and J_max (J_max >= m_max com_max^2 + I_min): every output is a rigid
    body inside the box, points of the set are kept, and a second pass changes nothing."""
    rng = np.random.default_rng(seed)
    bounds = ParameterBounds(m_min=0.2, m_max=2.0, I_min=1e-3, J_max=3.0, com_max=1.0)
    for _ in range(50):
        pi = rng.normal(0.0, 3.0, 9)
        once = project_parameters(pi, bounds)
        assert is_physical(once, bounds)
        np.testing.assert_array_equal(project_parameters(once, bounds), once)
    inside = np.array([1.0, 0.4, 0.5, 2.0, -1.9, 2.9, 0.3, 0.0, 0.01])
    assert is_physical(inside, bounds)
    np.testing.assert_array_equal(project_parameters(inside, bounds), inside)
    # the drift measured in the closed loop: mass at its floor, first moment growing
    out = project_parameters([0.01, 3.0, 1e6, 1.0, 0.1, 0.001, 1.0, 0.1, 0.1], bounds)
    np.testing.assert_allclose(out[:3], [0.2, 0.2, 3.0])
    assert out[5] == pytest.approx(0.1 ** 2 / 1.0 + 1e-3)       # raised to the floor


def test_projection_errors():
    with pytest.raises(ShapeError, match=r"shape \(3n,\).*got shape \(4,\)"):
        project_parameters(np.ones(4))
    with pytest.raises(ShapeError, match=r"got shape \(2, 3\)"):
        project_parameters(np.ones((2, 3)))
    with pytest.raises(NonFiniteError, match="indices \\[1\\].*adaptation gain"):
        project_parameters([1.0, np.nan, 1.0])
    with pytest.raises(ShapeError, match="2 entries, expected one per link \\(n = 3\\)"):
        project_parameters(np.ones(9), ParameterBounds(m_min=(0.1, 0.1)))
    with pytest.raises(ConfigError, match="m_min must be finite and > 0"):
        ParameterBounds(m_min=0.0)
    with pytest.raises(ConfigError, match="m_max must be >= m_min"):
        ParameterBounds(m_min=1.0, m_max=0.5)
    with pytest.raises(ConfigError, match="I_min must be finite and >= 0"):
        ParameterBounds(I_min=-1e-3)
    with pytest.raises(ConfigError, match="must be a real number"):
        ParameterBounds(m_min="0.1")
    with pytest.raises(TypeError):
        ParameterBounds(mass_min=0.1)
    with pytest.raises(ConfigError, match="ParameterBounds"):
        project_parameters(np.ones(3), {"m_min": 0.1})


def test_parameter_and_regressor_errors():
    arm = ArmConfig.two_link()
    with pytest.raises(ShapeError, match=r"theta must have shape \(2,\), got shape \(3,\)"):
        regressor(arm, [0.0, 0.0, 0.0], [0, 0], [0, 0], [0, 0])
    with pytest.raises(NonFiniteError, match="a_r must be finite"):
        regressor(arm, [0.0, 0.0], [0, 0], [0, 0], [0, np.inf])
    with pytest.raises(ConfigError, match="point-mass"):
        link_parameters(PointMassConfig())
    with pytest.raises(ConfigError, match="ArmConfig"):
        regressor("two_link", [0.0, 0.0], [0, 0], [0, 0], [0, 0])
    with pytest.raises(ConfigError, match=">= 0"):
        payload_parameters(arm, -1.0)
    with pytest.raises(ConfigError, match="non-positive masses"):
        arm_from_parameters([-1.0, 0.1, 1.0, 1.0, 0.2, 1.0], arm)
    with pytest.raises(ShapeError, match=r"shape \(6,\), got shape \(3,\)"):
        arm_from_parameters([1.0, 0.1, 1.0], arm)


# ----------------------------------------------------------------------------------------
# the compiled kernels
# ----------------------------------------------------------------------------------------
def test_kernel_equals_wrapper_and_overwrites_its_output():
    arm = random_arm(4, 4)
    p = make_params(arm)
    for args in random_inputs(4, 4, 3):
        Y = np.full((4, 12), np.nan)          # every entry must be written
        joint_regressor(p, *args, Y)
        np.testing.assert_array_equal(Y, regressor(arm, *args))


@pytest.mark.parametrize("kernel", [joint_regressor, project_parameters_into],
                         ids=lambda k: k.__name__)
def test_kernels_do_not_allocate(kernel):
    """No NRT allocation in the compiled code (a fresh, uncached compile of the source,
    since a kernel loaded from numba's cache has no LLVM IR to inspect)."""
    from numba import njit

    arm = make_params(ArmConfig.two_link())
    fresh = njit(cache=False)(kernel.py_func)
    if kernel is joint_regressor:
        fresh(arm, np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros((2, 6)))
    else:
        fresh(np.ones(6), np.full(2, 0.1), np.full(2, 2.0), np.zeros(2), np.full(2, 3.0),
              np.full(2, 1.0))
    ir = "".join(fresh.inspect_llvm().values())
    assert not re.findall(r"NRT_(?:MemInfo_alloc\w*|Allocate\w*)", ir)
