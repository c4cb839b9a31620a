"""Controller baselines against the [MB08] controller (issue 15): gain searches and tables.

``python -m experiments.baselines --env TwoLinkFloor`` writes
``results/baselines-TwoLinkFloor.md`` and ``.json``: every expert of
:data:`controllers.baselines.EXPERTS` and the oracle (the [MB08] controller given the
true model), without and with a hidden payload in [0, 60 %] of the last link's mass, on
20 held-out seeds (1000-1019). ``--tune`` first runs the gain search of the two
practitioner's baselines (:func:`tune`, on the training seeds 0-3 only) and prints it.

Every expert is scored on the same quantities, all from the shadow [MB08] controller's
V (13) with the plant's mass matrix (the envs' ``int_V``):

* ``v_cost``: ∫V dt over the episode (2 cycles) [J s];
* ``rms_free``, ``rms_wall``: RMS end-effector error to the circle projected onto the
  admissible set, over the control periods where the projected reference is in free
  space, resp. on a wall [m];
* ``impacts_per_transition``: impacts divided by the number of times the circle leaves
  the admissible set in the episode (a controller-independent count of transitions);
* ``lambda_I``: the transition length t_f - tau0 of the shadow's phase machine (tau0 by
  (17), t_f once the contact has persisted for settle_time) [s];
* ``max_force``: the largest period-mean contact force [N];
* ``force_error``: mean |lambda - lambda_cmd| over the control periods in which the
  shadow is in its constrained phase, lambda_cmd each controller's own commanded force
  (the [MB08] design's ``lambda_target``; lambda_d of the impedance and hybrid laws) [N];
* ``failed``: the episode ended early (divergence, singularity, ...).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

#: Held-out evaluation seeds (never used to choose anything).
EVAL_SEEDS = tuple(range(1000, 1020))
#: Training seeds: every gain choice is made on these.
TRAIN_SEEDS = (0, 1, 2, 3)
#: The rows of a table: (name, expert, oracle).
CONTROLLERS = (("mb08", "mb08", False), ("oracle", "mb08", True),
               ("mb08_adaptive", "mb08_adaptive", False), ("impedance", "impedance", False),
               ("hybrid", "hybrid", False))
#: Conditions: (name, env options).
CONDITIONS = (("nominal", {}), ("payload", {"mismatch": "payload", "randomize": True}))
#: The gain grids of the two practitioner's baselines: the same budget (20 points x the 4
#: training seeds x the 2 conditions) for each. (A first 4 x 4 grid, stiffness 100-800 N/m
#: and k_p 25-200 1/s^2, damping ratios 0.5-1.4, had its best point at its stiffest, most
#: damped corner for both laws; this grid extends it by one octave of stiffness each way
#: and one step of damping.)
GRIDS = {
    "impedance": {"stiffness": (200.0, 400.0, 800.0, 1600.0, 3200.0),
                  "damping_ratio": (0.7, 1.0, 1.4, 2.0)},
    "hybrid": {"kp": (50.0, 100.0, 200.0, 400.0, 800.0),
               "damping_ratio": (0.7, 1.0, 1.4, 2.0)},
}


def full_id(env_id: str) -> str:
    """``"TwoLinkFloor"`` -> ``"Complementarity/TwoLinkFloor-v0"`` (full ids pass)."""
    return env_id if "/" in env_id else f"Complementarity/{env_id}-v0"


def short_id(env_id: str) -> str:
    return env_id.split("/")[-1].rsplit("-v", 1)[0]


def _env(env_id: str, expert: str, oracle: bool, options: dict, expert_config=None):
    import gymnasium as gym

    import envs
    from controllers.baselines import set_expert

    kw = dict(options, mode="expert", expert=expert, oracle=oracle)
    env_id = full_id(env_id)
    env = gym.make(env_id, disable_env_checker=True,
                   max_episode_steps=envs.episode_steps(env_id, **kw), **kw)
    if expert_config is not None:  # a gain study: the packed controller's law parameters
        set_expert(env.unwrapped.core.loop.pc, expert, expert_config)
    return env


def _projected(ctl, t: float):
    """The circle at t projected onto the admissible set, and whether it is on a wall."""
    p = np.array(ctl.reference.point(t))
    on = False
    for w in ctl.walls:
        g = w.gap_of_point(p)
        if g < 0:
            p = p - g * np.array(w.normal)
            on = True
    return p, on


def run_episode(env_id: str, expert: str, oracle: bool, options: dict, seed: int,
                expert_config=None) -> dict:
    """One expert episode; the metrics of the module docstring."""
    from controllers.baselines import default_config
    from sim import Model

    env = _env(env_id, expert, oracle, options, expert_config)
    core = env.unwrapped.core
    ctl = core.controller
    fk = Model(core.scenario.arm).fk
    cfg = expert_config if expert_config is not None else default_config(expert)
    own_force = getattr(cfg, "force", None)
    env.reset(seed=seed)
    zero = np.zeros(env.action_space.shape, np.float32)
    v_cost, impacts, max_force = 0.0, 0, 0.0
    sq = {False: [0.0, 0], True: [0.0, 0]}
    f_err, f_n = 0.0, 0
    lams, failure, t = [], None, 0.0
    max_torque = np.zeros(core.n)
    done = False
    while not done:
        _, _, term, trunc, info = env.step(zero)
        done = term or trunc
        t = info["t"]
        max_torque = np.maximum(max_torque, np.abs(info["u_expert"]))
        v_cost += info["int_V"]
        impacts += info["impacts"]
        force = core.loop.impulse_sum[0, :core.m] / core.T
        max_force = max(max_force, float(np.max(force)))
        ref, on = _projected(ctl, t)
        e = fk(core.loop.theta[0]) - ref
        sq[on][0] += float(e @ e)
        sq[on][1] += 1
        if info["phase"] == "CONSTRAINED":
            target = core.loop.lambda_target[0, :core.m]
            active = target > 0 if own_force is None else force > 0
            if np.any(active):
                cmd = target if own_force is None else np.full(core.m, own_force)
                f_err += float(np.mean(np.abs(force - cmd)[active]))
                f_n += 1
        if info["transition"] is not None:
            lams.append(info["transition"]["lambda_I"])
        if term:
            failure = info["failure"]
    exits = 0
    for te in ctl.rp.t_exit:
        if math.isfinite(te):
            exits += int(np.sum(te + ctl.reference.period * np.arange(100) < t))
    env.close()
    rms = {k: math.sqrt(v[0] / v[1]) if v[1] else None for k, v in sq.items()}
    lam = [x for x in lams if x is not None]
    return {"seed": seed, "v_cost": v_cost, "rms_free": rms[False], "rms_wall": rms[True],
            "impacts_per_transition": impacts / max(exits, 1),
            "lambda_I": float(np.mean(lam)) if lam else None,
            "max_force": max_force, "force_error": f_err / f_n if f_n else None,
            "failed": failure is not None, "failure": failure,
            "payload": info["params"]["payload"], "max_torque": max_torque.tolist()}


KEYS = ("v_cost", "rms_free", "rms_wall", "impacts_per_transition", "lambda_I", "max_force",
        "force_error")


def summarise(episodes: list[dict]) -> dict:
    """Mean, standard deviation and geometric mean (∫V) over the episodes."""
    out = {}
    for key in KEYS:
        v = np.array([e[key] for e in episodes if e[key] is not None], float)
        out[key] = float(np.mean(v)) if v.size else None
        out[key + "_std"] = float(np.std(v)) if v.size else None
    v = np.array([e["v_cost"] for e in episodes], float)
    out["v_cost_geomean"] = float(np.exp(np.mean(np.log(np.maximum(v, 1e-300)))))
    out["failures"] = int(sum(e["failed"] for e in episodes))
    out["episodes"] = len(episodes)
    out["per_seed"] = episodes
    return out


# -- the gain search of the practitioner's baselines ----------------------------------------
def _grid_configs(expert: str):
    from controllers.baselines import HybridConfig, ImpedanceConfig

    grid = GRIDS[expert]
    out = []
    if expert == "impedance":
        # damping from the ratio on the end-effector's effective mass (~ M_q of the
        # nominal arm at the circle's centre, about 4 kg: the link inertias dominate)
        m_eff = 4.0
        for k, z in itertools.product(grid["stiffness"], grid["damping_ratio"]):
            out.append(ImpedanceConfig(stiffness=k, damping=2.0 * z * math.sqrt(k * m_eff)))
    else:
        for kp, z in itertools.product(grid["kp"], grid["damping_ratio"]):
            out.append(HybridConfig(kp=kp, kd=2.0 * z * math.sqrt(kp)))
    return out


def torque_budget(env_id: str) -> np.ndarray:
    """The torque bound of the gain search [N m per joint]: the envs' torque-mode action
    scale (:data:`envs.config.ACTION_SCALES`, about 1.5x the [MB08] expert's largest
    torque; the bound a pure-RL agent has)."""
    import envs
    from controllers.scenarios import SCENARIOS
    from envs.config import ACTION_SCALES

    scenario = envs.ENV_IDS[full_id(env_id)]
    n = SCENARIOS[scenario].arm.n
    return np.array(ACTION_SCALES[scenario]["torque"][:n], float)


def tune(env_id: str = "TwoLinkFloor", seeds=TRAIN_SEEDS) -> dict:
    """The gain search of ``impedance`` and ``hybrid``: every point of :data:`GRIDS`, run
    on the training ``seeds`` in both conditions. Without actuator limits or noise the
    stiffest gains always track best, so a point is admissible only if its period-mean
    torque stays within :func:`torque_budget` on every training episode; the best
    admissible point has the smallest geometric mean of ∫V dt (a failed episode counts as
    the divergence bound times the episode length). Returns ``{expert: {"best": config
    dict, "points": [...]}}``."""
    from dataclasses import asdict

    budget = torque_budget(env_id)
    out = {}
    for expert in GRIDS:
        points = []
        for cfg in _grid_configs(expert):
            costs, ratio = [], 0.0
            for _, opts in CONDITIONS:
                for s in seeds:
                    e = run_episode(env_id, expert, False, opts, s, cfg)
                    costs.append(e["v_cost"] if not e["failed"] else 100.0 * 20.0)
                    ratio = max(ratio, float(np.max(np.array(e["max_torque"]) / budget)))
            points.append({"config": asdict(cfg), "torque_over_budget": ratio,
                           "admissible": ratio <= 1.0,
                           "geomean_v_cost": float(np.exp(np.mean(np.log(costs))))})
        admissible = [p for p in points if p["admissible"]] or points
        best = min(admissible, key=lambda p: p["geomean_v_cost"])
        out[expert] = {"best": best["config"], "torque_budget": budget.tolist(),
                       "points": points}
    return out


# -- the table ------------------------------------------------------------------------------
def baseline_table(env_id: str = "TwoLinkFloor", seeds=EVAL_SEEDS) -> dict:
    """The table of every controller (:data:`CONTROLLERS`) in both conditions."""
    out = {"meta": {"env": short_id(env_id), "seeds": list(seeds),
                    "train_seeds": list(TRAIN_SEEDS)}}
    for cond, opts in CONDITIONS:
        rows = {}
        for name, expert, oracle in CONTROLLERS:
            rows[name] = summarise([run_episode(env_id, expert, oracle, opts, s)
                                    for s in seeds])
        gap = rows["mb08"]["v_cost"] - rows["oracle"]["v_cost"]
        rows["gap_closed_by_adaptive"] = ((rows["mb08"]["v_cost"]
                                           - rows["mb08_adaptive"]["v_cost"]) / gap
                                          if gap > 0 else None)
        fails = [e["seed"] for e, f in zip(rows["mb08_adaptive"]["per_seed"],
                                           rows["mb08"]["per_seed"], strict=True)
                 if e["failed"] and not f["failed"]]
        rows["adaptive_fails_where_mb08_succeeds"] = fails
        out[cond] = rows
    return out


def markdown(table: dict) -> str:
    cols = [("v_cost", "∫V dt [J s]", ".4g", 1.0), ("rms_free", "RMS free [mm]", ".2f", 1e3),
            ("rms_wall", "RMS wall [mm]", ".2f", 1e3),
            ("impacts_per_transition", "impacts/transition", ".1f", 1.0),
            ("lambda_I", "λ[I_k] [s]", ".3f", 1.0), ("max_force", "max force [N]", ".1f", 1.0),
            ("force_error", "force error [N]", ".2f", 1.0)]
    meta = table["meta"]
    lines = [f"# Controller baselines on {meta['env']}", "",
             f"{len(meta['seeds'])} held-out seeds ({meta['seeds'][0]}-{meta['seeds'][-1]}), "
             f"2 cycles each, expert mode (no learning). Produced by "
             f"`python -m experiments.baselines --env {meta['env']}`; quantities defined in "
             f"`experiments/baselines.py`. Mean ± standard deviation over seeds.", ""]
    for cond, _ in CONDITIONS:
        rows = table[cond]
        title = ("no mismatch" if cond == "nominal"
                 else "hidden payload, uniform in [0, 60 %] of the last link's mass")
        lines += [f"## {title}", "",
                  "| controller | " + " | ".join(c[1] for c in cols)
                  + " | geo-mean ∫V | failures |", "|---|" + "---|" * (len(cols) + 2)]
        for name, _, _ in CONTROLLERS:
            r = rows[name]
            cells = []
            for key, _, fmt, scale in cols:
                v = r[key]
                if v is None:
                    cells.append("—")
                    continue
                cells.append(format(v * scale, fmt) + " ± " + format(r[key + "_std"] * scale,
                                                                    fmt))
            lines.append(f"| {name} | " + " | ".join(cells)
                         + f" | {r['v_cost_geomean']:.4g} | {r['failures']}/{r['episodes']} |")
        g = rows["gap_closed_by_adaptive"]
        lines += ["", f"Gap closed by mb08_adaptive (mb08 → oracle, mean ∫V dt): "
                      f"{'—' if g is None else format(100 * g, '.1f') + ' %'}; episodes where "
                      f"mb08_adaptive fails and mb08 does not: "
                      f"{rows['adaptive_fails_where_mb08_succeeds'] or 'none'}.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.baselines",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="TwoLinkFloor", help="env id")
    ap.add_argument("--out", default=None, help="output prefix (default "
                    "results/baselines-<env>)")
    ap.add_argument("--tune", action="store_true", help="run the gain search (training "
                    "seeds), write results/baselines-<env>-tune.json, instead of the table")
    args = ap.parse_args(argv)
    t = time.perf_counter()
    if args.tune:
        res = tune(args.env)
        res["meta"] = {"env": short_id(args.env), "train_seeds": list(TRAIN_SEEDS),
                       "command": "python -m experiments.baselines --tune --env "
                                  + short_id(args.env),
                       "wall_s": round(time.perf_counter() - t, 1)}
        out = Path(args.out or f"results/baselines-{short_id(args.env)}-tune")
        out.parent.mkdir(parents=True, exist_ok=True)
        out.with_suffix(".json").write_text(json.dumps(res, indent=1, default=float))
        print(json.dumps(res, indent=1))
        return 0
    table = baseline_table(args.env)
    table["meta"]["command"] = "python -m experiments.baselines " + " ".join(
        argv if argv is not None else sys.argv[1:])
    table["meta"]["wall_s"] = round(time.perf_counter() - t, 1)
    out = Path(args.out or f"results/baselines-{short_id(args.env)}")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(table, indent=1, default=float))
    out.with_suffix(".md").write_text(markdown(table))
    print(markdown(table))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
