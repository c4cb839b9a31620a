"""What hidden Coulomb friction does to the friction-blind [MB08] controller (issue 17).

The plant's walls get a friction coefficient μ (``MismatchConfig(mu=...)``, the env's
``friction`` preset with a fixed value), the controller keeps its frictionless model, as in
the paper. For each id and each μ of a grid, expert episodes on held-out seeds measure:

* ∫V dt, V (13) of [MB08] with the plant's mass matrix (the envs' yardstick);
* the RMS tracking error of the end effector in free motion (phase FREE) and along the
  wall (phase CONSTRAINED), against the reference X^nc(t) projected onto the admissible set;
* the RMS error of the period-mean normal force against the controller's design force
  λ_d in the constrained phase (rows with contact), and the period-mean tangential force;
* the fraction of constrained steps that end sliding, the impacts and the failures.

``python -m experiments.friction`` writes ``results/friction-mu.json`` (every episode),
``results/friction-mu.md`` (medians per id and μ) and ``results/friction-mu.png`` (∫V dt
and the tracking error along the wall against μ, median and interquartile band). Episodes
are independent jobs run through :func:`experiments.sweep.parallel_backend`.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

IDS = ("Complementarity/TwoLinkFloor-v0", "Complementarity/TwoLinkCorner-v0",
       "Complementarity/ThreeLinkCorner-v0")
MU_GRID = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5)
ROOT = Path(__file__).resolve().parent.parent
#: held-out evaluation seeds (the agents' training uses seeds 0.. and fit seeds 0-3)
SEEDS = (1000, 1001, 1002, 1003, 1004)


POLICIES = ("expert", "constant_residual", "residual")


@functools.lru_cache(maxsize=4)
def _agent(run_dir: str):
    import torch

    from agents.evaluate import AgentPolicy

    torch.set_num_threads(1)
    return AgentPolicy(run_dir)


def friction_episode(env_id: str, mu: float, seed: int, policy: str = "expert",
                     arg=None) -> dict:
    """One episode with Coulomb coefficient ``mu`` on every wall of the plant, under
    ``policy``: ``"expert"`` (the [MB08] controller alone), ``"constant_residual"`` (the
    constant residual action ``arg``) or ``"residual"`` (the trained agent in the run
    folder ``arg``, with its own observation options)."""
    import gymnasium as gym

    import envs
    from agents.evaluate import _projected_reference
    from controllers.phases import Phase
    from envs.config import MismatchConfig
    from sim import Model

    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}.")
    act = None
    kw = {"mode": "expert"}
    if policy == "constant_residual":
        kw = {"mode": "residual"}
        const = np.asarray(arg, np.float32)
        act = lambda obs: const  # noqa: E731
    elif policy == "residual":
        agent = _agent(str(arg))
        kw = dict(agent.env_kwargs())
        act = agent
    kw.update(mismatch=MismatchConfig(mu=float(mu)), randomize=False)
    env = gym.make(env_id, disable_env_checker=True,
                   max_episode_steps=envs.episode_steps(env_id, **kw), **kw)
    core = env.unwrapped.core
    ctl = core.controller
    fk = Model(core.scenario.arm).fk
    obs, _ = env.reset(seed=seed)
    zero = np.zeros(env.action_space.shape, np.float32)
    int_V, impacts, failure, steps = 0.0, 0, None, 0
    err = {"FREE": [], "CONSTRAINED": []}
    force_err, force_t, slid, constrained = [], [], 0, 0
    done = False
    while not done:
        obs, _r, term, trunc, info = env.step(zero if act is None else act(obs))
        done = term or trunc
        steps += 1
        int_V += info["int_V"]
        impacts += info["impacts"]
        if term:
            failure = info["failure"]
        phase = info["phase"]
        if phase in err:
            e = fk(core.loop.theta[0]) - _projected_reference(ctl, info["t"])
            err[phase].append(float(np.sum(e ** 2)))
        if phase == Phase.CONSTRAINED.name:
            constrained += 1
            loaded = info["force"] > 0.0
            lam_d = core.loop.lambda_target[0, :core.m]
            for i in np.flatnonzero(loaded):
                force_err.append(float(info["force"][i] - lam_d[i]) ** 2)
                force_t.append(abs(float(info["force_t"][i])))
            if np.any(np.isin(info["slip"], (2, 3))):
                slid += 1
    env.close()

    def rms(xs):
        return math.sqrt(sum(xs) / len(xs)) if xs else float("nan")

    return {"env_id": env_id, "policy": policy, "mu": float(mu), "seed": int(seed),
            "v_cost": int_V,
            "rms_error_free_mm": 1e3 * rms(err["FREE"]),
            "rms_error_wall_mm": 1e3 * rms(err["CONSTRAINED"]),
            "rms_force_error_N": rms(force_err),
            "mean_tangential_force_N": float(np.mean(force_t)) if force_t else 0.0,
            "slip_fraction": slid / constrained if constrained else 0.0,
            "impacts": int(impacts), "failed": failure is not None, "failure": failure,
            "steps": steps}


def impulse_work_episode(env_id: str, mu: float, seed: int, cycles: int | None = None) -> dict:
    """The work of the contact impulses at every plant step of one expert episode of
    ``env_id`` with Coulomb ``mu`` on every wall (issue 17, item 5: Kane's paradox).

    The env's episode is run again by :func:`controllers.closed_loop.run_closed_loop` from
    the env's initial state with the torque recorded at every step, then replayed step by
    step on :class:`sim.Simulator`, whose :class:`sim.StepReport` gives the impulses. The
    replay is checked to be bitwise the closed loop's trajectory at every step
    (``replay_bitwise``), and its final state the env's at the end of the episode
    (``env_bitwise``). Per
    step, with ``r = J^T (n P_n + t P_t)`` summed over the walls,

        W = r . (v+ + v_free) / 2 = 1/2 v+^T M v+ - 1/2 v_free^T M v_free,

    the kinetic energy the impulses add. A step counts as creating energy when
    ``W > 1e-9 * (1/2 v_free^T M v_free + 1e-6 J)`` (far above the round-off of the
    identity, 1e-12 relative in the tests). Returns the counts over the steps with a
    non-zero impulse, the impact steps among them, and the largest relative gain.
    ``cycles``: the env's option (``None``: its default, 2 periods of the circle)."""
    import gymnasium as gym

    import envs
    from controllers.closed_loop import run_closed_loop
    from envs.config import MismatchConfig
    from sim import Model, Simulator
    from sim.friction import tangent

    kw = {"mode": "expert", "mismatch": MismatchConfig(mu=float(mu)), "randomize": False}
    if cycles is not None:
        kw["cycles"] = int(cycles)
    n_env = envs.episode_steps(env_id, **kw)
    env = gym.make(env_id, disable_env_checker=True, max_episode_steps=n_env, **kw)
    core = env.unwrapped.core
    env.reset(seed=seed)
    theta0, dtheta0 = core.loop.theta[0].copy(), core.loop.dtheta[0].copy()
    ctl, cfg = core.controller, core.sim_config
    arm, walls = kw["mismatch"].plant(core.scenario.arm, core.scenario.walls)  # the env's
    zero = np.zeros(env.action_space.shape, np.float32)
    done = False
    while not done:
        _obs, _r, term, trunc, _info = env.step(zero)
        done = term or trunc
    env_theta = core.loop.theta[0].copy()
    env.close()
    n_steps = n_env * core.config.n_sub
    res = run_closed_loop(ctl, cfg, theta0, dtheta0, duration=n_steps * cfg.h, log_every=1,
                          max_trace=n_steps + 1, plant_walls=walls)
    tr = res.trace
    model = Model(arm)
    sim = Simulator(model, walls, cfg)
    sim.reset(theta0, dtheta0)
    normals = [np.array(w.normal) for w in walls]
    tangents = [tangent(w.normal) for w in walls]
    bitwise = bool(np.array_equal(tr.theta[0], theta0))
    loaded = impacts = gains = gains_at_impact = 0
    worst, worst_t, work_sum, diss_sum = 0.0, float("nan"), 0.0, 0.0
    rows = tr.u.shape[0]         # row k: the state before step k and its torque
    if rows != n_steps:
        raise RuntimeError(f"the closed loop recorded {rows} of {n_steps} steps.")
    for k in range(rows):
        theta_k = sim.theta.copy()
        rep = sim.step(tr.u[k].copy())
        if k + 1 < rows:
            bitwise = bitwise and bool(np.array_equal(sim.theta, tr.theta[k + 1]))
        if not (np.any(rep.P != 0.0) or np.any(rep.P_t != 0.0)):
            continue
        J = model.jacobian(theta_k)
        M = model.M(theta_k)
        r = np.zeros(model.n)
        for i in range(len(walls)):
            r += J.T @ (normals[i] * rep.P[i] + tangents[i] * rep.P_t[i])
        v_free, v_new = rep.v_free.copy(), sim.dtheta.copy()
        work = float(r @ (v_new + v_free)) / 2.0
        ke = 0.5 * float(v_free @ M @ v_free)
        loaded += 1
        hit = bool(np.any(rep.impact))
        impacts += hit
        if work > 0.0:
            work_sum += work
        else:
            diss_sum -= work
        if work > 1e-9 * (ke + 1e-6):
            gains += 1
            gains_at_impact += hit
            rel = work / max(ke, 1e-12)
            if rel > worst:
                worst, worst_t = rel, float((k + 1) * cfg.h)
    env_bitwise = bool(np.array_equal(sim.theta, env_theta))
    return {"env_id": env_id, "mu": float(mu), "seed": int(seed), "steps": int(n_steps),
            "replay_bitwise": bitwise, "env_bitwise": env_bitwise,
            "impulse_steps": loaded, "impact_steps": impacts,
            "energy_creating_steps": gains, "energy_creating_impacts": gains_at_impact,
            "largest_relative_gain": worst, "largest_gain_t": worst_t,
            "work_created_J": work_sum, "work_dissipated_J": diss_sum}


def policies_of(evaluations) -> dict:
    """``{env_id: {policy: arg}}`` from ``agents.evaluate`` JSON files (one per id, run
    with ``--mismatch friction --randomize``): the residual agent's run folder and the
    constant residual fitted there on the training seeds. The expert is always in."""
    out: dict[str, dict] = {}
    for path in evaluations or ():
        data = json.loads(Path(path).read_text())
        meta = data.get("meta", {})
        env_id = meta.get("env")
        if env_id is None or meta.get("env_kwargs", {}).get("mismatch") != "friction":
            raise ValueError(f"{path} is not an agents.evaluate result under "
                             f"--mismatch friction (its meta: env={env_id!r}, env_kwargs="
                             f"{meta.get('env_kwargs')!r}).")
        pol = out.setdefault(env_id, {})
        if "constant_residual_action" in meta:
            pol["constant_residual"] = tuple(meta["constant_residual_action"])
        if "residual_run" in meta:
            # the committed copy under results/agents/ first (trained elsewhere)
            committed = ROOT / "results" / "agents" / Path(meta["residual_run"]).name
            run = committed if committed.exists() else Path(meta["residual_run"])
            if not run.exists():
                raise ValueError(f"{path}: its residual agent {meta['residual_run']} is "
                                 f"neither there nor in {committed.parent}.")
            pol["residual"] = str(run)
    return out


def run(ids=IDS, mus=MU_GRID, seeds=SEEDS, *, policies=None, n_jobs: int = 2,
        backend: str = "loky"):
    """Every (id, policy, μ, seed) episode, in parallel; returns the episode dicts.
    ``policies``: :func:`policies_of`'s map (the expert alone if absent)."""
    from joblib import Parallel, delayed

    # by reference to this module, also under ``python -m`` (where it is __main__)
    from experiments.friction import friction_episode
    from experiments.sweep import parallel_backend

    policies = policies or {}
    jobs = [(i, m, s, name, arg) for i in ids
            for name, arg in [("expert", None), *policies.get(i, {}).items()]
            for m in mus for s in seeds]
    with parallel_backend(backend, n_jobs=n_jobs) as kw:
        return Parallel(**kw)(delayed(friction_episode)(i, m, s, name, arg)
                              for i, m, s, name, arg in jobs)


def run_impulse_work(ids=IDS, mus=(0.0, 0.1, 0.25, 0.5), seeds=SEEDS, *, n_jobs: int = 2,
                     backend: str = "loky") -> list[dict]:
    """:func:`impulse_work_episode` for every (id, μ, seed), in parallel."""
    from joblib import Parallel, delayed

    from experiments.friction import impulse_work_episode
    from experiments.sweep import parallel_backend

    jobs = [(i, m, s) for i in ids for m in mus for s in seeds]
    with parallel_backend(backend, n_jobs=n_jobs) as kw:
        return Parallel(**kw)(delayed(impulse_work_episode)(i, m, s) for i, m, s in jobs)


def impulse_work_markdown(episodes: list[dict], meta: dict) -> str:
    """Per id and μ: the steps with a contact impulse, those that create kinetic energy
    (Kane's paradox), the largest relative gain, and the work created and dissipated."""
    lines = ["# Work of the contact impulses in the expert's episodes (Kane's paradox)", "",
             f"`{meta['command']}`: {meta['episodes']} expert episodes (seeds "
             f"{meta['seeds']}), μ on every wall. Each episode is replayed step by step on "
             f"`sim.Simulator` from the torques of the closed loop (bitwise the env's "
             f"trajectory: {meta['bitwise']}/{meta['episodes']} episodes). A step creates "
             f"energy when the impulses' work W = ½v⁺ᵀMv⁺ − ½v_freeᵀMv_free exceeds "
             f"1e-9 (½v_freeᵀMv_free + 1 µJ).", "",
             "| id | μ | steps with an impulse | impact steps | energy-creating steps "
             "(at impacts) | largest gain / KE | work created [J] | work dissipated [J] |",
             "|---|---|---|---|---|---|---|---|"]
    groups: dict = {}
    for ep in episodes:
        groups.setdefault((ep["env_id"], ep["mu"]), []).append(ep)
    for (env_id, mu), eps in sorted(groups.items()):
        tot = {k: sum(e[k] for e in eps) for k in
               ("impulse_steps", "impact_steps", "energy_creating_steps",
                "energy_creating_impacts", "work_created_J", "work_dissipated_J")}
        worst = max(e["largest_relative_gain"] for e in eps)
        lines.append(f"| {env_id.split('/')[-1]} | {mu:.2f} | {tot['impulse_steps']} | "
                     f"{tot['impact_steps']} | {tot['energy_creating_steps']} "
                     f"({tot['energy_creating_impacts']}) | {worst:.3g} | "
                     f"{tot['work_created_J']:.3g} | {tot['work_dissipated_J']:.4g} |")
    return "\n".join(lines) + "\n"


METRICS = ("v_cost", "rms_error_free_mm", "rms_error_wall_mm", "rms_force_error_N",
           "mean_tangential_force_N", "slip_fraction", "impacts")


def summary(episodes: list[dict]) -> dict:
    """``{env_id: {policy: {mu: row}}}``: quartiles of each metric over seeds, failures."""
    groups: dict = {}
    for ep in episodes:
        key = (ep["env_id"], ep.get("policy", "expert"), f"{ep['mu']:.2f}")
        groups.setdefault(key, []).append(ep)
    table: dict = {}
    for (env_id, policy, mu), eps in sorted(groups.items(),
                                            key=lambda kv: (kv[0][0], kv[0][1],
                                                            float(kv[0][2]))):
        row = {"episodes": len(eps), "failures": sum(e["failed"] for e in eps)}
        for key in METRICS:
            vals = np.array([e[key] for e in eps], float)
            vals = vals[np.isfinite(vals)]
            q = np.percentile(vals, [25, 50, 75]) if vals.size else [np.nan] * 3
            row[key] = {"q25": float(q[0]), "median": float(q[1]), "q75": float(q[2])}
        table.setdefault(env_id, {}).setdefault(policy, {})[mu] = row
    return table


def markdown(table: dict, meta: dict) -> str:
    lines = ["# Hidden Coulomb friction under the friction-blind [MB08] expert", "",
             f"`{meta['command']}`: {meta['episodes']} episodes (seeds {meta['seeds']}), "
             f"μ on every wall of the plant, the controller frictionless. Medians over "
             f"seeds.", ""]
    for env_id, by_policy in table.items():
        lines += [f"## {env_id}", "", "### The expert", "",
                  "| μ | ∫V dt [J s] | RMS error free [mm] | RMS error along the wall [mm] "
                  "| RMS force error [N] | mean abs. λ_t [N] | sliding steps | impacts "
                  "| failures |", "|---|---|---|---|---|---|---|---|---|"]
        for mu, r in by_policy["expert"].items():
            lines.append(
                f"| {mu} | {r['v_cost']['median']:.4g} | "
                f"{r['rms_error_free_mm']['median']:.3f} | "
                f"{r['rms_error_wall_mm']['median']:.3f} | "
                f"{r['rms_force_error_N']['median']:.3f} | "
                f"{r['mean_tangential_force_N']['median']:.3f} | "
                f"{100 * r['slip_fraction']['median']:.0f} % | "
                f"{r['impacts']['median']:.0f} | {r['failures']}/{r['episodes']} |")
        lines.append("")
        others = [p for p in by_policy if p != "expert"]
        if others:
            names = ["expert", *others]
            lines += ["### Policies: ∫V dt [J s] / RMS error along the wall [mm]", "",
                      "| μ | " + " | ".join(names) + " |",
                      "|---|" + "---|" * len(names)]
            for mu in by_policy["expert"]:
                cells = []
                for p in names:
                    r = by_policy[p].get(mu)
                    cells.append("—" if r is None else
                                 f"{r['v_cost']['median']:.4g} / "
                                 f"{r['rms_error_wall_mm']['median']:.2f}"
                                 + (f" ({r['failures']} failed)" if r["failures"] else ""))
                lines.append(f"| {mu} | " + " | ".join(cells) + " |")
            lines.append("")
    return "\n".join(lines)


def figure(table: dict, path: Path) -> Path:
    """∫V dt and the RMS tracking error along the wall against μ, one column per id, one
    curve (median and interquartile band over seeds) per policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(table), figsize=(4.2 * len(table), 6.4), squeeze=False)
    for j, (env_id, by_policy) in enumerate(table.items()):
        for c, (policy, rows) in enumerate(by_policy.items()):
            mus = [float(m) for m in rows]
            for i, key in enumerate(("v_cost", "rms_error_wall_mm")):
                ax = axes[i, j]
                med = [rows[m][key]["median"] for m in rows]
                lo = [rows[m][key]["q25"] for m in rows]
                hi = [rows[m][key]["q75"] for m in rows]
                ax.fill_between(mus, lo, hi, alpha=0.25, color=f"C{c}")
                ax.plot(mus, med, "o-", ms=3, color=f"C{c}", label=policy)
        for i, label in enumerate(("∫V dt [J s]", "RMS error along the wall [mm]")):
            ax = axes[i, j]
            ax.set_xlabel("Coulomb μ of the walls (hidden)")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[0, j].set_yscale("log")
        axes[0, j].set_title(env_id.split("/")[-1])
        axes[0, j].legend(fontsize=8, title="median, interquartile band", title_fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.friction",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--ids", nargs="+", default=list(IDS), help="env ids")
    ap.add_argument("--mus", type=float, nargs="+", default=list(MU_GRID),
                    help="friction coefficients of the grid")
    ap.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS),
                    help="held-out episode seeds")
    ap.add_argument("--evaluations", nargs="*", default=[], metavar="JSON",
                    help="agents.evaluate results under --mismatch friction: their residual "
                         "agent and constant residual are run on the grid too")
    ap.add_argument("--out", default="results/friction-mu", help="output prefix")
    ap.add_argument("--n-jobs", type=int, default=2, help="parallel episodes")
    ap.add_argument("--backend", default="loky", help="joblib backend")
    ap.add_argument("--impulse-work", action="store_true",
                    help="instead of the per-μ study: count the steps where the contact "
                         "impulses create energy (Kane's paradox) in expert episodes "
                         "(default --mus 0 0.1 0.25 0.5, --out results/friction-impulse-work)")
    args = ap.parse_args(argv)
    if args.impulse_work:
        return _main_impulse_work(args, argv)
    for mu in args.mus:
        if not (math.isfinite(mu) and mu >= 0.0):
            ap.error(f"--mus must be finite and >= 0, got {mu}")
    try:
        policies = policies_of(args.evaluations)
    except (OSError, ValueError) as exc:
        ap.error(str(exc))
    t0 = time.time()
    episodes = run(args.ids, args.mus, args.seeds, policies=policies, n_jobs=args.n_jobs,
                   backend=args.backend)
    table = summary(episodes)
    meta = {"command": "python -m experiments.friction " + " ".join(
                sys.argv[1:] if argv is None else argv),
            "episodes": len(episodes), "seeds": list(args.seeds),
            "policies": {k: {p: (list(a) if isinstance(a, tuple) else a)
                             for p, a in v.items()} for k, v in policies.items()},
            "wall_s": time.time() - t0}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"meta": meta, "summary": table, "episodes": episodes},
                              indent=1))
    tmp.replace(out.with_suffix(".json"))
    out.with_suffix(".md").write_text(markdown(table, meta))
    figure(table, out.with_suffix(".png"))
    print(markdown(table, meta))
    print(f"wrote {out}.json, .md, .png in {meta['wall_s']:.1f} s")
    return 0


def _main_impulse_work(args, argv) -> int:
    mus = args.mus if args.mus != list(MU_GRID) else [0.0, 0.1, 0.25, 0.5]
    out = Path(args.out if args.out != "results/friction-mu" else
               "results/friction-impulse-work")
    t0 = time.time()
    episodes = run_impulse_work(args.ids, mus, args.seeds, n_jobs=args.n_jobs,
                                backend=args.backend)
    bitwise = sum(e["replay_bitwise"] and e["env_bitwise"] for e in episodes)
    meta = {"command": "python -m experiments.friction " + " ".join(
                sys.argv[1:] if argv is None else argv),
            "episodes": len(episodes), "seeds": list(args.seeds), "mus": list(mus),
            "bitwise": bitwise, "wall_s": time.time() - t0}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"meta": meta, "episodes": episodes}, indent=1))
    tmp.replace(out.with_suffix(".json"))
    text = impulse_work_markdown(episodes, meta)
    out.with_suffix(".md").write_text(text)
    print(text)
    print(f"wrote {out}.json, .md in {meta['wall_s']:.1f} s")
    return 0 if bitwise == len(episodes) else 1


if __name__ == "__main__":
    raise SystemExit(main())
