"""The plan of the §8 reproduction: the paper's numbers, the settings it prints, the
configurations compared, and one :class:`experiments.sweep.Cell` per table cell and figure
run.

Configurations (:data:`CONFIGS`), each a set of changes to the scenario preset:

* ``ours``: the preset (our impact law, depth phi V^(1/3)(tau0) clamped to [depth_min,
  depth_max], t_f after settle_time of persistent contact, n_i = impacts flagged by the
  integrator);
* ``faithful``: the paper's scheme as printed and as the authors' code counts — the
  standard Newton impact law (:mod:`experiments.impact_law`), the printed depth law, and
  t_f / n_i as the authors' code (t_f at the second of two consecutive impulse steps, n_i =
  the steps with an impulse in [t0, t_f]);
* ``ours+<option>``: ours with one of the faithful options (one option at a time), so that
  each difference between the two rows is measured, not guessed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from experiments.sweep import Cell, TraceSpec

# ----------------------------------------------------------------------------------------
# the paper's numbers [MB08, §8.3-8.4]
# ----------------------------------------------------------------------------------------
H_ALL = (1e-3, 1e-4, 1e-5, 1e-6)
H_QUICK = (1e-3, 1e-4)
E_ALL = (0.2, 0.5, 0.7, 0.9, 0.95)
GAMMA2_T3 = (2.0, 30.0, 55.0)
PAPER_T1_LAMBDA = {1e-3: 0.945, 1e-4: 0.9536, 1e-5: 0.9525, 1e-6: 0.9523}
PAPER_T1_CPU = {1e-3: 1.5, 1e-4: 11.2, 1e-5: 111.3, 1e-6: 1072.2}
PAPER_T2 = {0.2: (3, 5, 6, 8), 0.5: (6, 9, 12, 16), 0.7: (9, 16, 23, 29),
            0.9: (23, 40, 64, 81), 0.95: (32, 67, 108, 161)}
PAPER_T3 = {2.0: {"n_i": 101, "H": 0.01091, "lambda_I0": 4.088},
            30.0: {"n_i": 65, "H": 0.00124, "lambda_I0": 0.313},
            55.0: {"n_i": 58, "H": 0.00056, "lambda_I0": 0.148}}

#: Settings printed in the paper, per experiment (everything else: the scenario preset).
SEC83 = {"controller.gamma1": 35.0, "controller.gamma2": 20.0, "controller.psi": 0.01,
         "reference.period": 5.0, "walls.e": 0.7}                       # Tables 1, 2
SEC84 = {"controller.gamma1": 25.0, "controller.psi": 0.01, "reference.period": 5.0,
         "walls.e": 0.7}                                                 # Table 3, Fig. 10
SEC82 = {"controller.gamma1": 8.0, "controller.gamma2": 7.0, "controller.psi": 0.01,
         "reference.period": 10.0, "walls.e": 0.7}                       # Figs. 6-8
FIG12 = {"controller.gamma1": 10.0, "controller.gamma2": 0.5, "controller.phi": 10.0,
         "controller.psi": 0.01, "reference.period": 5.0, "walls.e": 0.3}
PSI_FIG6 = (0.1, 0.05, 0.02, 0.01)
GAMMA1_FIG11 = (5.0, 10.0, 20.0, 40.0, 80.0)
GAMMA1_GAMMA2_FIG11 = 800.0
SCENARIOS_T = ("floor", "corner")
WALLS = {"floor": ("floor",), "corner": ("floor", "wall")}
FIGURES = ("fig06_psi.png", "fig07_switching.png", "fig08_lyapunov.png", "fig09_gap_h.png",
           "fig10_gamma2.png", "fig11_gamma1.png", "fig12_bad_gains.png")


# ----------------------------------------------------------------------------------------
# configurations
# ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Config:
    """A configuration of the comparison: overrides on the preset, the impact law, and how
    n_i is read (``"impacts"``: the integrator's impact flags; ``"impulse_steps"``: the steps
    with an impulse, as the authors' counter)."""

    name: str
    label: str
    overrides: dict = field(default_factory=dict)
    impact_law: str = "ours"
    count: str = "impacts"


#: The three options in which the faithful configuration differs from ours.
OPTIONS = {
    "impact_law": ("standard Newton impact law", {}, "standard_newton", "impacts"),
    "depth_law": ("printed depth law (no bounds)", {"controller.depth_law": "printed"},
                  "ours", "impacts"),
    "count": ("authors' t_f rule and impulse-step count",
              {"controller.t_f_rule": "two_steps"}, "ours", "impulse_steps"),
}

CONFIGS = {
    "ours": Config("ours", "ours (default)"),
    "faithful": Config("faithful", "paper-faithful",
                       {k: v for o in OPTIONS.values() for k, v in o[1].items()},
                       "standard_newton", "impulse_steps"),
    **{f"ours+{k}": Config(f"ours+{k}", f"ours + {o[0]}", o[1], o[2], o[3])
       for k, o in OPTIONS.items()},
}
#: The configurations every table cell is run in (ours also runs the corner scenario).
TABLE_CONFIGS = tuple(CONFIGS)


@dataclass
class Plan:
    quick: bool
    hs: tuple[float, ...]
    cells: dict[str, Cell] = field(default_factory=dict)

    def add(self, name: str, cell: Cell) -> Cell:
        self.cells[name] = cell
        return cell


def hkey(h: float) -> str:
    return f"{h:.0e}"


def cell_for(cfg: Config, scenario: str, settings: dict, **kw) -> Cell:
    return Cell(scenario, {**settings, **cfg.overrides}, impact_law=cfg.impact_law, **kw)


#: Constants of ours that the paper does not print, perturbed one at a time on the Table 3
#: run with gamma2 = 30 (h = 1e-4, 30 s): (override, factor).
SENSITIVITY = (
    ("controller.beta", 2.0), ("controller.c1", 2.0), ("controller.c2", 2.0),
    ("controller.k_f", 0.5), ("controller.takeoff_margin", 2.0),
    ("controller.depth_min", 0.5), ("controller.depth_max", 2.0),
    ("controller.settle_time", 2.0), ("controller.blend_time", 2.0),
    ("controller.epsilon", 2.0), ("controller.delta", 0.5), ("controller.descent", 0.5),
    ("sim.restitution_threshold", 0.5), ("sim.contact_hold_acc", 0.5),
    ("sim.contact_gap_rate", 0.5),
)
SENS_BASE = {**SEC84, "controller.gamma2": 30.0}


def build_plan(quick: bool = False) -> Plan:
    """Every cell of the reproduction (``quick``: h >= 1e-4, shorter runs)."""
    import dataclasses

    from controllers.scenarios import get_scenario
    from sim.config import SimConfig

    hs = H_QUICK if quick else H_ALL
    plan = Plan(quick, hs)
    long_ = 10.0 if quick else 30.0
    for cname in TABLE_CONFIGS:
        cfg = CONFIGS[cname]
        for scn in (SCENARIOS_T if cname == "ours" else ("floor",)):
            for h in hs:
                # Table 1 (and Table 2's e = 0.7 row): ours 30 s in all, as the paper (CPU
                # per cycle); the other configurations only what I0 needs
                stop = "duration" if cname == "ours" else "first_transitions"
                plan.add(f"{cname}/t1/{scn}/{hkey(h)}",
                         cell_for(cfg, scn, SEC83, h=h, duration=long_, stop=stop))
                for e in E_ALL:
                    if e == 0.7:
                        continue
                    plan.add(f"{cname}/t2/{scn}/{e}/{hkey(h)}",
                             cell_for(cfg, scn, {**SEC83, "walls.e": e}, h=h, duration=long_,
                                      stop="first_transitions"))
            for g2 in GAMMA2_T3:
                trace = (TraceSpec(dt=2e-4, fields=("gap", "phase", "impact"))
                         if scn == "floor" and cname in ("ours", "faithful") else None)
                plan.add(f"{cname}/t3/{scn}/{g2}",
                         cell_for(cfg, scn, {**SEC84, "controller.gamma2": g2}, h=1e-4,
                                  duration=long_, trace=trace))
    # sensitivity of the reported numbers to our undisclosed constants
    sc = get_scenario("floor")
    sim_fields = {f.name for f in dataclasses.fields(SimConfig)}
    for key, factor in SENSITIVITY:
        group, _, name = key.partition(".")
        if group == "sim":
            if name not in sim_fields:
                continue
            base = getattr(sc.sim, name)
        else:
            base = getattr(sc.controller, name)
        if not isinstance(base, (int, float)) or isinstance(base, bool) or base == 0:
            continue
        plan.add(f"sens/{key}", Cell("floor", {**SENS_BASE, key: float(base) * factor},
                                     h=1e-4, duration=long_))
    plan.add("sens/base", Cell("floor", SENS_BASE, h=1e-4, duration=long_))
    for psi in PSI_FIG6:
        flds = ("q", "qd", "qs", "phase")
        if psi == 0.01:
            flds += ("u", "lam", "lam_design", "V", "gap")
        plan.add(f"fig6/{psi}", Cell("floor", {**SEC82, "controller.psi": psi}, h=1e-4,
                                     duration=long_, trace=TraceSpec(dt=1e-3, fields=flds)))
    # Fig. 7 needs every step (an impact lasts one step) on the first cycle only
    plan.add("fig7", Cell("floor", SEC82, h=1e-4, duration=10.0, trace=TraceSpec(
        dt=1e-4, fields=("u", "lam", "lam_design", "phase", "impact"))))
    for h in hs:  # Fig. 9: past t_f (3.21 s at h <= 1e-4) and a little beyond
        plan.add(f"fig9/{hkey(h)}", Cell("floor", SEC83, h=h, duration=3.6, trace=TraceSpec(
            dt=max(h, 1e-5), fields=("gap", "phase", "impact"), window=(2.3, 3.6))))
    for g1 in GAMMA1_FIG11:
        plan.add(f"fig11/{g1}", Cell("floor", {**SEC84, "controller.gamma1": g1,
                                               "controller.gamma2": GAMMA1_GAMMA2_FIG11 / g1},
                                     h=1e-4, duration=10.0,
                                     trace=TraceSpec(dt=1e-3, fields=("q", "qd", "phase"))))
    for cname in ("ours", "faithful"):
        plan.add(f"fig12/{cname}", cell_for(
            CONFIGS[cname], "floor", FIG12, h=1e-4, duration=long_,
            trace=TraceSpec(dt=1e-3, fields=("q", "qd", "gap", "phase"))))
    return plan
