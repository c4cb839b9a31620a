"""The core checks its own answers (issue 10): every fault of the issue, as a test.

1. LCP acceptance is scale-invariant and strict: singular, rank-deficient, non-P, tiny- and
   huge-scaled problems; a result the solver reports as failed is never accepted; inside a
   step a problem that cannot be certified raises a SimulationError with its residual.
2. Errors point the right way: failures inside a step are SimulationError subclasses naming
   step, walls and cause; the report is restored; configs are type-checked; CLIs refuse
   with exit status 2 and no traceback.
3. Accepted-then-failing-later inputs are refused (or warned about) at construction.
4. numba cache and compile traps.
5. A property test: for random arms, walls and states every accepted impulse solves the
   step's LCP with a scale-invariant residual <= 1e-10, and every impact with all active
   walls impacting obeys Moreau's rule [MB08, eq. (4)].
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numba
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import controllers.evaluate as evaluate
from controllers import CircleReference, ControllerConfig, TrackingController
from controllers.closed_loop import run_closed_loop
from controllers.coordinates import check_walls
from controllers.scenarios import SCENARIOS, warn_unfinished_transitions
from sim import (
    ArmConfig,
    BatchSimulator,
    ConfigError,
    ImpactLCPError,
    LCPError,
    Model,
    NonFiniteError,
    NonFiniteStepError,
    PDLaw,
    PointMassConfig,
    SimConfig,
    SimulationError,
    Simulator,
    Wall,
    complementarity_residual,
    solve_lcp,
)
from sim._cache import numba_cache_dir
from sim.lcp import (
    METHODS,
    SMALL_MAX,
    STATUS_NO_SOLUTION,
    enumerate_lcp,
    lcp_growth,
    max_growth,
)
from sim.simulator import _run_pd_packed, _step_batch, _step_packed

ROOT = Path(__file__).resolve().parents[1]
EPS = np.finfo(float).eps

#: three unit normals 120 degrees apart: they positively span the plane
TRIAD = np.deg2rad([90.0, 210.0, 330.0])
N3 = np.c_[np.cos(TRIAD), np.sin(TRIAD)]


def methods_for(m):
    return [x for x in METHODS if not (x == "small" and m > SMALL_MAX)]


def residual_np(A, b, z) -> float:
    """An independent (NumPy) evaluation of the scale-invariant residual."""
    A, b, z = (np.asarray(x, float) for x in (A, b, z))
    w = A @ z + b
    s_w = max(np.abs(b).max(), np.abs(A).sum(axis=1).max() * np.abs(z).max())
    s_z = np.abs(z).max()
    terms = [np.maximum(-w, 0) / s_w if s_w > 0 else np.zeros_like(w)]
    if s_z > 0:
        terms += [np.maximum(-z, 0) / s_z, np.abs(z * w) / s_z / s_w]
    return float(np.max(np.concatenate(terms)))


# ========================================================================================
# 1. LCP acceptance
# ========================================================================================
@pytest.mark.parametrize("method", METHODS)
def test_singular_problem_without_solution_is_refused(method):
    """The issue's snippet: A = N N^T (rank 2), b = (-1, 0, 0) has no solution (w_1 = -1
    for every z with w_2, w_3 >= 0); the solvers' near-solution z ~ 1e16 used to pass."""
    A = N3 @ N3.T
    with pytest.raises(LCPError, match=r"size m=3 not solved.*singular A may have no "
                                       r"solution"):
        solve_lcp(A, [-1.0, 0.0, 0.0], method=method)
    with pytest.raises(LCPError, match="no complementary index set"):
        enumerate_lcp(A, [-1.0, 0.0, 0.0])
    # the near-solution of the issue: tiny residual, but a growth far beyond what float64
    # can certify (the rounding of A z + b is larger than ||b||)
    z = np.full(3, 9.007199254740992e15)
    assert lcp_growth(A, np.array([-1.0, 0.0, 0.0]), 3, z) > 1e15 > max_growth(3)


@pytest.mark.parametrize("method", METHODS)
def test_rank_deficient_solvable_problem_is_solved(method):
    """A point mass at a vertex of three walls: the Delassus matrix N N^T / m is singular
    but the impact LCP is solvable (plastic impact: the mass stops, v+ = v + N^T z / m = 0);
    the solution z is not unique, v+ is."""
    v = np.array([0.3, -1.0])
    for mass in (1.0, 1e-12, 1e9):
        A = N3 @ N3.T / mass
        b = N3 @ v
        sol = solve_lcp(A, b, method=method)
        assert sol.residual <= 1e-12
        assert residual_np(A, b, sol.z) <= 1e-12
        np.testing.assert_allclose(v + N3.T @ sol.z / mass, 0.0, atol=1e-12)


@pytest.mark.parametrize("method", methods_for(5))
def test_tiny_problem_is_solved_not_floored(method):
    """The issue's snippet: 1e-14 I with b = -1e-14: z = 1 (z = 0 used to pass, its
    residual 1e-14 measured against a floor of 1)."""
    sol = solve_lcp(1e-14 * np.eye(5), -1e-14 * np.ones(5), method=method)
    np.testing.assert_allclose(sol.z, 1.0, rtol=1e-14)
    assert complementarity_residual(1e-14 * np.eye(5), -1e-14 * np.ones(5), np.zeros(5)) == 1.0


SCALES = [1e-200, 1e-14, 1e-6, 1.0, 1e6, 1e12, 1e200]


@pytest.mark.parametrize("scale", SCALES)
def test_known_answer_at_every_scale(scale):
    """Murty's textbook problem (z = (4/3, 7/3)) scaled by 1e-200 .. 1e200: the same z
    from every solver able to take it and a residual independent of the scale."""
    A = np.array([[2.0, 1.0], [1.0, 2.0]])
    b = np.array([-5.0, -6.0])
    for method in ("auto", "small", "murty"):
        sol = solve_lcp(scale * A, scale * b, method=method)
        np.testing.assert_allclose(sol.z, [4 / 3, 7 / 3], rtol=1e-14)
    # the residual of a fixed candidate does not depend on the units
    for z in ([0.0, 0.0], [1.0, 3.0], [2.0, 0.0]):
        assert complementarity_residual(scale * A, scale * b, z) == pytest.approx(
            complementarity_residual(A, b, z), rel=1e-12)
        assert complementarity_residual(A / scale, b, np.array(z) * scale) == pytest.approx(
            complementarity_residual(A, b, z), rel=1e-12)


def test_random_scaled_problems_agree_with_the_oracle():
    """200 random SPD and non-symmetric P-matrix problems (m = 1..4), each solved at three
    scales of (A, b) and of A alone: z follows the oracle, the residual <= 1e-10."""
    rng = np.random.default_rng(10)
    for k in range(200):
        m = 1 + k % 4
        B = rng.standard_normal((m, m))
        A = B @ B.T + 0.1 * np.eye(m) + (k % 2) * (B - B.T)
        b = rng.standard_normal(m)
        z_ref = enumerate_lcp(A, b)
        for c in (1e-9, 1.0, 1e9):
            for AA, bb, zz in ((c * A, c * b, z_ref), (A / c, b, c * z_ref)):
                sol = solve_lcp(AA, bb)
                assert sol.residual <= 1e-10
                scale = max(np.abs(zz).max(), np.abs(bb).max() / np.abs(AA).max())
                assert np.abs(sol.z - zz).max() <= 1e-9 * scale, (k, c)


@pytest.mark.parametrize("method", ["small", "murty", "lemke"])
def test_a_failed_status_is_never_accepted(method, monkeypatch):
    """A kernel answer whose status says it failed is refused even if its z is exact."""
    import sim.lcp as lcp

    real = lcp._run_kernel

    def failing(name, A, b, max_iter):
        z, w, _status, it = real(name, A, b, max_iter)
        return z, w, STATUS_NO_SOLUTION, it

    monkeypatch.setattr(lcp, "_run_kernel", failing)
    with pytest.raises(LCPError, match=r"no complementary solution found.*residual "
                                       r"0\.000e\+00"):
        solve_lcp([[2.0, 1.0], [1.0, 2.0]], [-5.0, -6.0], method=method)


def test_non_p_problems():
    """Non-P matrices: no solution is refused, a solution (possibly one of several) is
    certified."""
    with pytest.raises(LCPError):
        solve_lcp([[-1.0]], [-1.0])
    sol = solve_lcp([[0.0, 1.0], [1.0, 0.0]], [-1.0, -1.0])     # z = (1, 1), w = 0
    assert residual_np([[0.0, 1.0], [1.0, 0.0]], [-1.0, -1.0], sol.z) <= 1e-15


# ========================================================================================
# 1b. the same inside a step
# ========================================================================================
def test_light_point_mass_motion_does_not_depend_on_its_mass():
    """No forces: the motion cannot depend on the mass. A plastic vertex of three walls
    (the mass stops) and a plastic wedge of two walls, for m = 1 .. 1e-12."""
    cases = [
        ([Wall(normal=tuple(n), offset=0.0, e=0.0) for n in N3], [0.0, 0.0]),
        ([Wall.floor(e=0.0), Wall(normal=(-1.0, 1.0), offset=0.0, e=0.0)], [0.0, 0.0]),
    ]
    for walls, start in cases:
        finals = []
        for mass in (1.0, 1e-6, 1e-11, 1e-12):
            s = Simulator(PointMassConfig(mass=mass, gravity=False), walls, SimConfig(h=1e-4))
            s.reset(start, [0.3, -1.0])
            for _ in range(50):
                s.step([0.0, 0.0])
            finals.append(np.r_[s.theta, s.dtheta])
        for f in finals[1:]:
            np.testing.assert_allclose(f, finals[0], rtol=1e-9, atol=1e-12)


def test_four_link_arm_enclosed_by_three_walls():
    """The issue's case: a 4-link arm whose end effector sits at a vertex of three walls
    (a singular Delassus matrix). Every step either returns a certified impulse of
    physical size that stops the end effector's motion into the walls, or raises
    ImpactLCPError; no 1e16 impulse."""
    arm = ArmConfig(lengths=(0.3, 0.5, 0.2, 0.4), masses=(1.2, 0.4, 2.0, 0.7),
                    inertias=(0.1, 0.03, 0.2, 0.05), gravity=False)
    model = Model(arm)
    rng = np.random.default_rng(4)
    n_three = 0
    for _ in range(40):
        theta = rng.uniform(-2.0, 2.0, 4)
        p = model.fk(theta)
        # the end effector at the vertex (gaps -1e-13 m, within the reset tolerance), at
        # rest: all three walls are active at the first step, pushed by random torques
        walls = [Wall(normal=tuple(n), offset=float(n @ p) + 1e-13, e=0.0) for n in N3]
        s = Simulator(arm, walls, SimConfig(h=1e-4))
        s.reset(theta)
        for _ in range(3):
            theta_k = s.theta.copy()
            try:
                rep = s.step(rng.normal(0.0, 20.0, 4))
            except ImpactLCPError as exc:  # allowed: refused with its residual
                assert not math.isnan(exc.residual)
                break
            active = np.flatnonzero(rep.active)
            p_act = active.size
            if p_act == 0:
                continue
            A, b, z = (s._view(k) for k in ("A", "b", "z"))
            assert residual_np(A[:p_act, :p_act], b[:p_act], z[:p_act]) <= 1e-10
            assert np.abs(rep.P).max() < 1e6
            H = model.jacobian(theta_k).T @ N3[active].T
            y = H.T @ s.dtheta           # the law: w = y (+ e y^-, + gap rate) >= 0
            assert np.all(y >= -1e-6 * max(1.0, np.abs(b[:p_act]).max())), y
            n_three += p_act == 3
    assert n_three >= 5


def test_overflow_inside_a_step_is_a_simulation_error_naming_step_wall_and_cause():
    """The issue's snippet used to raise NonFiniteError("b must be finite"), blaming an
    input the user never passed; and the report kept inf."""
    s = Simulator(PointMassConfig(gravity=False), [Wall.floor(e=1.0), Wall.x_min(0.0, e=1.0)])
    s.reset([0.0, 0.0], [-1e300, -1e308])
    before = [f.copy() for f in s.report]
    with pytest.raises(NonFiniteStepError, match=r"t = 0 s \(step 0\).*impact LCP's data.*"
                                                 r"non-finite.*walls involved: 'floor'") as info:
        s.step([0.0, 0.0])
    err = info.value
    assert isinstance(err, SimulationError) and not isinstance(err, NonFiniteError)
    assert err.step == 0 and err.walls == ("floor",) and "overflow" in err.reason
    for f, g in zip(s.report, before):
        np.testing.assert_array_equal(f, g)
    np.testing.assert_array_equal(s.theta, [0.0, 0.0])


def test_report_is_restored_after_a_failed_step_and_run():
    s = Simulator(ArmConfig.two_link(), [Wall.floor(e=0.7)], SimConfig(h=1e-3))
    s.reset([0.9, -1.6])
    s.step([0.1, 0.2])
    before = [f.copy() for f in s.report]
    with pytest.raises(SimulationError, match=r"step 1\b"):
        s.step([1.7e308, -1.7e308])
    for f, g in zip(s.report, before):
        np.testing.assert_array_equal(f, g)
    # the compiled loop: the report of the last successful step
    s2 = Simulator(ArmConfig.two_link(), [], SimConfig(h=1e-3))
    s2.reset([0.9, -1.6])
    with pytest.raises((SimulationError, NonFiniteError)):   # the state or u overflows
        s2.run(PDLaw(kp=1e150, kd=0.0, theta_ref=(3.0, -3.0),
                     gravity_compensation=False), 1000)
    assert np.all(np.isfinite(s2.report.v_free)) and np.all(np.isfinite(s2.theta))


# ========================================================================================
# 2. errors that point the wrong way
# ========================================================================================
def test_one_link_arm_is_refused_by_the_controller():
    one = ArmConfig(lengths=(1.0,), masses=(1.0,), inertias=(1.0,))
    with pytest.raises(ConfigError, match=r"needs an arm with n >= 2 joints, got n = 1"):
        TrackingController(one, [Wall.floor()], CircleReference())
    with pytest.raises(ConfigError, match=r"n >= 2 joints"):
        TrackingController(one, [], CircleReference())


BAD_CONFIGS = [
    (lambda: ArmConfig(lengths="123", masses=(1, 1, 1), inertias=(1, 1, 1)),
     r"ArmConfig.lengths must be a sequence of real numbers, got str '123'.*lengths="),
    (lambda: ArmConfig(lengths=None, masses=(1,), inertias=(1,)),
     r"ArmConfig.lengths must be a sequence of real numbers, got NoneType None"),
    (lambda: ArmConfig(lengths=(0.5, "0.5"), masses=(1, 1), inertias=(1, 1)),
     r"ArmConfig.lengths\[1\] must be a real number, got str '0.5'"),
    (lambda: ArmConfig.two_link(masses=(1.0, True)),
     r"ArmConfig.masses\[1\] must be a real number, got bool True"),
    (lambda: ArmConfig.two_link(gravity="no"),
     r"ArmConfig.gravity must be True or False, got str 'no'.*gravity=False"),
    (lambda: ArmConfig.two_link(gravity=None), r"ArmConfig.gravity must be True or False"),
    (lambda: ArmConfig.two_link(g="9.81"), r"ArmConfig.g must be a real number, got str"),
    (lambda: ArmConfig.two_link(com="ab"), r"ArmConfig.com must be a sequence of real"),
    (lambda: SimConfig(h=None), r"SimConfig.h must be a real number, got NoneType None.*h="),
    (lambda: SimConfig(h="1e-4"), r"SimConfig.h must be a real number, got str '1e-4'"),
    (lambda: SimConfig(moreau_theta=True), r"SimConfig.moreau_theta must be a real number"),
    (lambda: Wall(normal="01", offset=0.0), r"Wall.normal must be a sequence of real"),
    (lambda: Wall(normal=(0.0, 1.0), offset=None), r"Wall.offset must be a real number"),
    (lambda: Wall.floor(e="0.7"), r"Wall.e must be a real number, got str '0.7'"),
    (lambda: Wall.floor(name=3), r"Wall.name must be a string, got int 3"),
    (lambda: PointMassConfig(mass="1"), r"PointMassConfig.mass must be a real number"),
    (lambda: PointMassConfig(gravity="off"), r"PointMassConfig.gravity must be True or"),
    (lambda: ControllerConfig(gamma1="1"),
     r"ControllerConfig.gamma1 must be a real number, got str '1'.*gamma1="),
    (lambda: ControllerConfig(k_f=None), r"ControllerConfig.k_f must be a real number"),
    (lambda: ControllerConfig(depth_min=False), r"ControllerConfig.depth_min must be a real"),
    (lambda: ControllerConfig(depth_law=1), r"depth_law must be a string"),
    (lambda: CircleReference(radius="0.1"), r"CircleReference.radius must be a real number"),
    (lambda: CircleReference(center="ab"), r"CircleReference.center must be a sequence"),
    (lambda: CircleReference(direction=True), r"direction must be \+1.*got bool True"),
    (lambda: CircleReference(extra=(None,)), r"CircleReference.extra\[0\] must be a real"),
    (lambda: CircleReference(start_angle=None), r"CircleReference.start_angle must be a"),
]


@pytest.mark.parametrize("make, match", BAD_CONFIGS, ids=[m for _, m in BAD_CONFIGS])
def test_configs_type_check_before_converting(make, match):
    with pytest.raises(ConfigError, match=match):
        make()


def test_numpy_numbers_are_still_accepted():
    cfg = ArmConfig(lengths=np.array([0.5, 0.5]), masses=(np.float32(1.0), 1),
                    inertias=(1.0, np.int64(1)), gravity=np.bool_(False))
    assert cfg.gravity is False and cfg.masses == (1.0, 1.0)
    assert SimConfig(h=np.float64(1e-3)).h == 1e-3


def _cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout, check=False)


def _has(module: str) -> bool:
    import importlib.util
    return importlib.util.find_spec(module) is not None


@pytest.mark.skipif(_has("ray"), reason="needs ray to be absent")
@pytest.mark.skipif(not _has("joblib"), reason="the sweep needs the 'sweep' extra (joblib)")
@pytest.mark.parametrize("cli", [
    ("controllers.reproduce", "--quick", "--backend", "ray", "--out", "{tmp}",
     "--no-progress"),
    ("controllers.sweep", "floor", "--backend", "ray", "--duration", "0.01", "--no-progress"),
])
def test_cli_refusal_is_a_message_and_status_2(cli, tmp_path):
    proc = _cli(*(a.format(tmp=tmp_path) for a in cli))
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    assert proc.stderr.startswith(f"python -m {cli[0]}: error: ")
    assert "ray" in proc.stderr


def test_evaluate_refusal_inside_the_run_exits_2(monkeypatch, capsys, tmp_path):
    import controllers.scenarios as scenarios

    def refuse(*a, **k):
        raise ConfigError("the task is refused (test)")

    monkeypatch.setattr(scenarios, "run_scenario", refuse)
    assert evaluate.main(["--scenario", "floor", "--out", str(tmp_path / "o"),
                          "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert "error: the task is refused (test)" in err and "Traceback" not in err


# ========================================================================================
# 3. accepted, then failing later
# ========================================================================================
def _wedge(angle):
    """The floor and a wall through (0.7, 0) whose normal is tilted by ``angle`` from it."""
    n = (-math.sin(angle), math.cos(angle))
    return (Wall.floor(), Wall(normal=n, offset=n[0] * 0.7, name="tilted"))


@pytest.mark.parametrize("angle", [1e-5, 1e-3, 0.05, 0.1])
def test_nearly_parallel_walls_are_refused_with_the_bound(angle):
    sc = SCENARIOS["corner"]
    with pytest.raises(ConfigError, match=r"are dependent or nearly parallel.*sigma_min\(R\) "
                                          r"= .*radial width.*at least 5\.9\d degrees"):
        TrackingController(sc.arm, _wedge(angle), sc.reference, sc.controller)


def test_wedge_bound_follows_the_derivation():
    """sqrt(2) depth_max / sigma_min(R) <= width, sigma_min = sqrt(1 - |cos|): refused just
    below the bound, accepted just above it (check_walls alone)."""
    arm = ArmConfig.two_link()
    width = 0.96                           # (1 - 0.02) - (0 + 0.02)
    need = math.sqrt(2) * 0.05 / width
    angle = math.acos(1 - need ** 2)
    with pytest.raises(ConfigError):
        check_walls(arm, _wedge(angle * 0.99), ControllerConfig())
    check_walls(arm, _wedge(angle * 1.01), ControllerConfig())
    # a smaller designed depth allows a narrower wedge
    check_walls(arm, _wedge(angle * 0.5), ControllerConfig(depth_min=0.01, depth_max=0.02))


def test_elastic_walls_warn_at_construction():
    sc = SCENARIOS["floor"]
    with pytest.warns(RuntimeWarning, match=r"restitution e = 1 on 'floor'.*finite only for "
                                             r"e < 1.*lambda\[I\] is then None"):
        TrackingController(sc.arm, (Wall.floor(e=1.0),), sc.reference, sc.controller)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        TrackingController(sc.arm, (Wall.floor(e=0.99),), sc.reference, sc.controller)


def test_a_run_ending_inside_a_transition_warns():
    """The floor task cut 0.2 s after the first transition started: it has not ended."""
    sc = SCENARIOS["floor"]
    ctl = TrackingController(sc.arm, sc.walls, sc.reference, sc.controller)
    full = run_closed_loop(ctl, SimConfig(h=1e-3), sc.theta0, duration=10.0)
    tau0 = float(full.transitions["tau0"][0])
    cut = run_closed_loop(ctl, SimConfig(h=1e-3), sc.theta0, duration=tau0 + 0.2)
    with pytest.warns(RuntimeWarning, match=r"1 unfinished transition\(s\): transition 0 "
                                             r"onto \['floor'\] started at tau0 = .*None"):
        assert warn_unfinished_transitions(cut) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert warn_unfinished_transitions(full) == 0


@pytest.mark.parametrize("walls, model, match", [
    ((Wall.floor(0.0), Wall(normal=(0.0, -1.0), offset=1.0, name="ceiling")),
     PointMassConfig(), r"no common position.*'floor'.*'ceiling'.*do not intersect"),
    (tuple(Wall(normal=tuple(n), offset=0.1, name=f"w{i}") for i, n in enumerate(N3)),
     PointMassConfig(), r"no common position.*'w0'.*'w1'.*'w2'"),
    ((Wall.floor(1.5),), ArmConfig.two_link(),
     r"out of the arm's reach: its point nearest the base, \[0\.0, 1\.5\], is 1\.5 m away "
     r"and the arm reaches 1 m"),
    ((Wall.floor(0.5), Wall.x_min(0.9)), ArmConfig.two_link(), r"out of the arm's reach"),
])
def test_empty_or_unreachable_wall_sets_are_refused_at_construction(walls, model, match):
    with pytest.raises(ConfigError, match=match):
        Simulator(model, walls)
    if isinstance(model, ArmConfig):
        with pytest.raises(ConfigError, match=match):
            TrackingController(model, walls, CircleReference())


def test_reachable_and_touching_wall_sets_are_accepted():
    Simulator(ArmConfig.two_link(), [Wall.floor(1.0)])            # touched at full stretch
    Simulator(PointMassConfig(), [Wall(normal=tuple(n), offset=0.0) for n in N3])  # a point


@pytest.mark.parametrize("threads", [0, -1, 10_000, True, 1.5, "2"])
def test_batch_threads_are_validated(threads):
    with pytest.raises(ConfigError, match=r"threads must be None or an integer in \[1, "):
        BatchSimulator(ArmConfig.two_link(), n_systems=2, threads=threads)


def test_batch_threads_apply_to_its_calls_only():
    before = numba.get_num_threads()
    batch = BatchSimulator(ArmConfig.two_link(), [Wall.floor()], n_systems=3, threads=1)
    batch.reset([0.9, -1.6])
    batch.step(np.zeros((3, 2)), n_substeps=2)
    batch.run(PDLaw(theta_ref=(0.9, -1.6)), 5)
    assert numba.get_num_threads() == before


def test_batch_names_the_failed_system_and_refuses_zero_substeps():
    batch = BatchSimulator(ArmConfig.two_link(), [], SimConfig(h=1e-3), n_systems=4)
    batch.reset([0.9, -1.6])
    with pytest.raises(ConfigError, match=r"n_substeps must be >= 1, got 0"):
        batch.step(np.zeros((4, 2)), n_substeps=0)
    U = np.zeros((4, 2))
    U[2] = [1.7e308, -1.7e308]
    with pytest.raises(SimulationError, match=r"\(step \d+, system 2 of 4\)") as info:
        for _ in range(50):
            batch.step(U, n_substeps=3)
    assert info.value.system == 2
    assert np.all(np.isfinite(batch.theta)) and np.all(np.isfinite(batch.report.v_free))


# ========================================================================================
# 4. cache and compile traps
# ========================================================================================
CACHE_SCRIPT = """
import os, sys
from pathlib import Path
from sim._cache import numba_cache_dir
import sim.lcp
d = numba_cache_dir(Path(sim.__file__).parent)
print("DIR", d)
print("NUMBA", sim.lcp.lcp_residual._cache._cache_path)
"""


def test_purge_uses_numba_cache_dir_when_set(tmp_path):
    """With NUMBA_CACHE_DIR set, the purge finds the directory numba uses for sim's
    kernels, deletes stale cache files there and writes its stamp there."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    res = subprocess.run([sys.executable, "-c", CACHE_SCRIPT], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    lines = dict(line.split(" ", 1) for line in res.stdout.splitlines())
    assert lines["DIR"] == lines["NUMBA"]
    cache = Path(lines["DIR"])
    assert cache.parent == tmp_path and cache.name.startswith("sim_")
    assert (cache / "sources.sha256").exists()
    # a stale stamp and stale kernels: the next import purges them
    stale = [cache / "model.kinematics-68.py311.nbi", cache / "model.kinematics-68.py311.1.nbc"]
    for f in stale:
        f.write_bytes(b"stale")
    (cache / "sources.sha256").write_text("old")
    res = subprocess.run([sys.executable, "-c", "import sim"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    assert not any(f.exists() for f in stale)
    assert (cache / "sources.sha256").read_text() != "old"
    if not os.environ.get("NUMBA_CACHE_DIR"):     # this process: the in-tree cache
        assert numba_cache_dir(ROOT / "sim") == ROOT / "sim" / "__pycache__"


def test_odd_torque_arrays_do_not_recompile():
    s = Simulator(ArmConfig.two_link(), [Wall.floor()], SimConfig(h=1e-4))
    s.reset([0.9, -1.6])
    s.step(np.zeros(2))
    n_sig = len(_step_packed.signatures)
    ro = np.zeros(2)
    ro.flags.writeable = False
    for u in (np.zeros(4)[::2], ro, np.zeros(2, np.float32), np.zeros(2, np.int64), [0, 0],
              np.zeros((2, 1))[:, 0], np.asfortranarray(np.zeros(2))):
        s.step(u)
    assert len(_step_packed.signatures) == n_sig
    batch = BatchSimulator(ArmConfig.two_link(), [Wall.floor()], n_systems=2)
    batch.reset([0.9, -1.6])
    batch.step(np.zeros((2, 2)))
    n_b = len(_step_batch.signatures)
    U = np.zeros((2, 4))[:, ::2]
    batch.step(U)
    U2 = np.zeros((2, 2))
    U2.flags.writeable = False
    batch.step(U2)
    batch.step(np.zeros((2, 2), np.float32))
    assert len(_step_batch.signatures) == n_b
    s.run(PDLaw(theta_ref=np.array([0.9, -1.6])[::1]), 3)
    assert len(_run_pd_packed.signatures) == 1


# ========================================================================================
# 5. property test: complementarity and Moreau's rule (4) at every accepted step
# ========================================================================================
def _moreau_projection(M, H, v):
    """``argmin 1/2 (x - v)^T M (x - v)`` s.t. ``H^T x >= 0``, by active-set enumeration
    (the QP oracle of tests/test_simulator.py)."""
    import itertools
    p = H.shape[1]
    tol = 1e-12 * np.abs(H).max() * np.abs(v).max()        # relative: any units of v
    for r in range(p + 1):
        for S in map(list, itertools.combinations(range(p), r)):
            x = v.copy()
            if S:
                HS = H[:, S]
                lam, *_ = np.linalg.lstsq(HS.T @ np.linalg.solve(M, HS), -HS.T @ v,
                                          rcond=None)
                if np.any(lam < -tol):
                    continue
                x = v + np.linalg.solve(M, HS @ lam)
            if np.all(H.T @ x >= -tol):
                return x
    return None


@st.composite
def systems(draw):
    n = draw(st.integers(2, 4))
    lengths = tuple(draw(st.floats(0.2, 0.6)) for _ in range(n))
    masses = tuple(draw(st.floats(0.05, 5.0)) for _ in range(n))
    inertias = tuple(draw(st.floats(0.01, 1.0)) for _ in range(n))
    arm = ArmConfig(lengths=lengths, masses=masses, inertias=inertias, gravity=False)
    theta = np.array([draw(st.floats(-3.0, 3.0)) for _ in range(n)])
    m = draw(st.integers(1, 3))
    e = draw(st.sampled_from([0.0, 0.5, 0.9]))
    angles = [draw(st.floats(0.0, 2 * math.pi)) for _ in range(m)]
    p = Model(arm).fk(theta)
    # walls through points just ahead of the end effector (gaps 0 .. 1e-5 m)
    walls = []
    for i, a in enumerate(angles):
        nrm = np.array([math.cos(a), math.sin(a)])
        gap = draw(st.floats(0.0, 1e-5))
        walls.append(Wall(normal=tuple(nrm), offset=float(nrm @ p) - gap, e=e, name=f"w{i}"))
    dtheta = np.array([draw(st.floats(-4.0, 4.0)) for _ in range(n)])
    return arm, walls, theta, dtheta


def check_accepted_step(s, model, walls, theta_k, v_k, rep) -> bool:
    """The step's impulse solves its LCP (scale-invariant residual <= 1e-10); if every
    active wall impacts with restitution (or e = 0) and ``P - mu > 0``, the new velocity is
    Moreau's rule (4) applied to the pre-impact velocity v-. Returns True if (4) was
    checked."""
    active = np.flatnonzero(rep.active)
    if active.size == 0:
        return False
    p = active.size
    A = s._view("A")[:p, :p].copy()
    b = s._view("b")[:p].copy()
    z = s._view("z")[:p].copy()
    assert residual_np(A, b, z) <= 1e-10
    np.testing.assert_array_equal(rep.P[active], z)
    if np.flatnonzero(rep.impact).size != p:
        return False
    M = model.M(theta_k)
    H = model.jacobian(theta_k).T @ np.array([walls[i].normal for i in active]).T
    A_ref = H.T @ np.linalg.solve(M, H)
    v_free = rep.v_free.copy()
    mu = np.linalg.lstsq(A_ref, H.T @ (v_k - v_free), rcond=None)[0]
    v_minus = v_free + np.linalg.solve(M, H @ mu)
    ydot = H.T @ v_k
    e = walls[active[0]].e
    restitutive = -ydot > 2.0 * np.abs(H.T @ v_free - ydot)   # RESTITUTION_THRESHOLD
    if not (np.all(restitutive) or e == 0.0) or np.any(rep.P[active] - mu <= 0):
        return False
    proj = _moreau_projection(M, H, v_minus)
    assert proj is not None
    expected = (1 + e) * proj - e * v_minus
    np.testing.assert_allclose(s.dtheta, expected, rtol=0,
                               atol=1e-8 * max(np.abs(v_minus).max(), 1e-300))
    return True


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(systems())
def test_every_accepted_impulse_is_certified_and_impacts_follow_moreau(system):
    """[MB08, eq. (3)] and (4) at every step of random arms, walls (1-3, one e) and states
    next to the walls (gravity off, zero torque)."""
    arm, walls, theta, dtheta = system
    model = Model(arm)
    try:
        s = Simulator(arm, walls, SimConfig(h=1e-4))
        s.reset(theta, dtheta)
    except ConfigError:
        assume(False)
    for _ in range(5):
        theta_k, v_k = s.theta.copy(), s.dtheta.copy()
        try:
            rep = s.step(np.zeros(arm.n))
        except ImpactLCPError:
            return                   # refused: allowed, never an uncertified impulse
        check_accepted_step(s, model, walls, theta_k, v_k, rep)


def test_property_checks_are_not_vacuous():
    """On a fixed sample of the same kind of systems, two-wall impacts happen and Moreau's
    rule (4) is checked on many of them."""
    rng = np.random.default_rng(1)
    multi = checked = 0
    for _ in range(200):
        n = int(rng.integers(2, 5))
        arm = ArmConfig(lengths=tuple(rng.uniform(0.2, 0.6, n)), masses=(1.0,) * n,
                        inertias=(0.1,) * n, gravity=False)
        model = Model(arm)
        theta = rng.uniform(-3, 3, n)
        p = model.fk(theta)
        e = float(rng.choice([0.0, 0.5, 0.9]))
        walls = []
        for a in rng.uniform(0, 2 * math.pi, 2):
            nrm = np.array([math.cos(a), math.sin(a)])
            walls.append(Wall(normal=tuple(nrm), offset=float(nrm @ p), e=e))
        try:
            s = Simulator(arm, walls, SimConfig(h=1e-4))
        except ConfigError:
            continue
        s.reset(theta, rng.normal(0, 4, n))
        v_k = s.dtheta.copy()
        rep = s.step(np.zeros(n))
        multi += int(rep.impact.sum() == 2)
        checked += check_accepted_step(s, model, walls, theta, v_k, rep)
    assert multi >= 10 and checked >= 10, (multi, checked)


def test_dataclass_fields_unchanged():
    """Validation only: the config fields are those of the paper's API."""
    assert [f.name for f in dataclasses.fields(SimConfig)][:2] == ["h", "moreau_theta"]
    # mu (issue 17, Coulomb friction) and points (issue 32, contact points on any link) are
    # appended, so positional calls keep their meaning
    assert [f.name for f in dataclasses.fields(Wall)] == ["normal", "offset", "e", "name", "mu",
                                                          "points"]
