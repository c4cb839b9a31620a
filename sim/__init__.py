"""complementarity-gym physics core: complementarity Lagrangian systems [MB08, eq. (1)]
under Moreau–Jean time-stepping with an LCP at each step.

Public API::

    from sim import ArmConfig, PointMassConfig, Wall, SimConfig, Model, Simulator, PDLaw
    sim = Simulator(ArmConfig.two_link(), [Wall.floor(e=0.7)], SimConfig(h=1e-4))
    sim.reset(theta=[0.9, -1.6])
    report = sim.step([0.0, 0.0])          # one step, torques [N m]
    sim.run(PDLaw(kp=50, kd=10, theta_ref=(0.5, -1.6)), n_steps=10_000)  # compiled loop
    Simulator(ArmConfig.two_link(), [Wall.floor()], SimConfig.standard_newton(h=1e-4))
    # impact laws: IMPACT_LAW_PRESETS["ours"] (= SimConfig()), ["standard"] (Siconos's law);
    # smooth scheme: SimConfig(smooth_scheme="theta"); see docs/impact_law.md
    # contact points on any link: Wall.floor(points=("elbow", "tip")), ContactPoint(1, 0.5);
    # one constraint per (wall, point), Simulator(...).constraints; docs/guide/simulator.md

Only numpy, scipy and numba are imported here (no gymnasium, no torch).
"""

# ruff: noqa: E402
from pathlib import Path as _Path

from sim._cache import purge_stale as _purge_stale

_purge_stale(_Path(__file__).parent)

from sim.config import (
    IMPACT_LAW_PRESETS,
    STANDARD_GRAVITY,
    ArmConfig,
    Constraint,
    ContactPoint,
    PointMassConfig,
    SimConfig,
    Wall,
)
from sim.errors import (
    ComplementarityGymError,
    ConfigError,
    ImpactLCPError,
    LCPError,
    NonFiniteError,
    NonFiniteStepError,
    PenetrationError,
    ShapeError,
    SimulationError,
)
from sim.friction import Slip
from sim.integrator import StepReport
from sim.lcp import LCPSolution, complementarity_residual, solve_lcp
from sim.model import Model
from sim.simulator import BatchSimulator, PDLaw, Simulator, Trajectory

__all__ = [
    "STANDARD_GRAVITY", "IMPACT_LAW_PRESETS", "ArmConfig", "PointMassConfig", "SimConfig",
    "Wall", "ContactPoint", "Constraint", "Model",
    "Simulator", "BatchSimulator", "PDLaw", "Trajectory", "StepReport", "solve_lcp",
    "LCPSolution", "complementarity_residual", "ComplementarityGymError", "ConfigError",
    "LCPError", "NonFiniteError", "PenetrationError", "ShapeError", "SimulationError",
    "ImpactLCPError", "NonFiniteStepError", "Slip",
]
