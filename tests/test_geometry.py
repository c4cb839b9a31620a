"""Issue 31: walls that are not where the controller thinks (docs/geometry.md).

The plant's walls may be moved and tilted; the controller keeps its nominal walls and
reads only the joint angles and the contact forces; the reset draws against the true
walls; the oracle is the controller built for the true walls."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest

from controllers.closed_loop import TrackingController, check_plant, run_closed_loop
from controllers.packing import TASK_FIELDS, pack_controller
from controllers.scenarios import get_scenario
from envs.config import MISMATCH_PRESETS, MismatchConfig
from envs.core import INIT_MARGIN
from sim import Model, Wall
from sim.errors import ConfigError

FLOOR = "Complementarity/TwoLinkFloor-v0"
CORNER = "Complementarity/TwoLinkCorner-v0"


def _controller(name="floor"):
    sc = get_scenario(name)
    return sc, TrackingController(sc.arm, sc.walls, sc.reference, sc.controller)


# -- Wall.displaced: closed forms ---------------------------------------------------------
def test_displaced_wall_closed_forms():
    w = Wall((0.3, 0.8), 0.05, e=0.6, name="w", mu=0.2)
    pts = np.random.default_rng(0).uniform(-1, 1, (20, 2))
    moved = w.displaced(0.004)
    assert moved.normal == w.normal and moved.offset == w.offset + 0.004
    for p in pts:  # every gap drops by exactly the offset (up to rounding)
        assert moved.gap_of_point(p) == pytest.approx(w.gap_of_point(p) - 0.004, abs=1e-15)
    assert w.displaced(0.0, 0.0) is w
    pivot = np.array([0.4, 0.7])
    tilted = w.displaced(-0.003, math.radians(5.0), pivot)
    # the normal turned by +5 degrees, still unit; the pivot's projection, moved by the
    # offset, lies on the tilted wall
    ang = math.atan2(tilted.normal[1], tilted.normal[0]) - math.atan2(w.normal[1],
                                                                      w.normal[0])
    assert ang == pytest.approx(math.radians(5.0), abs=1e-12)
    assert math.hypot(*tilted.normal) == pytest.approx(1.0, abs=1e-15)
    on_wall = pivot - (w.gap_of_point(pivot) + 0.003) * np.array(w.normal)
    assert tilted.gap_of_point(on_wall) == pytest.approx(0.0, abs=1e-15)
    assert (tilted.e, tilted.mu, tilted.name) == (w.e, w.mu, w.name)


# -- check_plant --------------------------------------------------------------------------
def test_identical_walls_are_bitwise_the_matched_run():
    sc, ctl = _controller()
    a = run_closed_loop(ctl, sc.sim, sc.theta0, duration=1.0)
    # equal walls built anew, and a zero displacement: the same run, bit for bit
    b = run_closed_loop(ctl, sc.sim, sc.theta0, duration=1.0,
                        plant_walls=(Wall.floor(e=0.7).displaced(0.0, 0.0),))
    assert np.array_equal(a.trace.theta, b.trace.theta)
    assert np.array_equal(a.trace.V, b.trace.V)


def test_check_plant_allows_other_offsets_and_normals():
    sc, ctl = _controller("corner")
    walls = tuple(w.displaced(0.005, math.radians(2.0), sc.reference.center)
                  for w in sc.walls)
    arm, got = check_plant(ctl, None, walls)
    assert got == walls and arm is ctl.arm


def test_check_plant_refuses_bad_walls():
    sc, ctl = _controller()
    with pytest.raises(ConfigError, match=r"the plant has 2 wall\(s\), the controller 1"):
        check_plant(ctl, None, (Wall.floor(), Wall.x_max(0.7)))
    bad = Wall.floor()
    object.__setattr__(bad, "normal", (0.0, 2.0))  # past Wall's own normalisation
    with pytest.raises(ConfigError, match=r"norm 2.0, expected a unit normal"):
        check_plant(ctl, None, (bad,))
    bad = Wall.floor()
    object.__setattr__(bad, "offset", math.nan)
    with pytest.raises(ConfigError, match="offset nan, expected a finite"):
        check_plant(ctl, None, (bad,))
    with pytest.raises(ConfigError, match="non-zero vector"):
        Wall((0.0, 0.0), 0.0)
    with pytest.raises(ConfigError, match="must be a sim.Wall"):
        check_plant(ctl, None, ("floor",))


# -- the controller does not see the true walls; the contact happens on them --------------
@pytest.mark.parametrize("d", [-0.005, 0.004])
def test_first_contact_is_on_the_true_wall(d):
    """A floor moved by d: the tip's first impact lies on the TRUE floor (y = d) within
    the penetration of a step, and the controller's own gap q_1 there is the nominal one,
    y (it computes the gap from its own walls)."""
    sc, ctl = _controller()
    plant = (sc.walls[0].displaced(d),)
    res = run_closed_loop(ctl, sc.sim, sc.theta0, duration=7.0, log_every=1,
                          plant_walls=plant)
    fk = Model(sc.arm).fk
    k = int(np.flatnonzero(res.trace.impact[:, 0])[0])
    # the sample before the impact step, and the state after it
    y_before = fk(res.trace.theta[k])[1]
    y_after = fk(res.trace.theta[k + 1])[1]
    assert y_before >= d - 1e-6 and abs(y_after - d) < 2e-4, (y_before, y_after)
    # the controller's gap is measured from its nominal floor y = 0
    assert res.trace.q[k + 1, 0] == pytest.approx(y_after, abs=1e-9)
    # the true gap recorded as a statistic is the plant's
    assert abs(res.trace.gap[k, 0]) < 2e-4
    # the first impact comes when the tip reaches the true floor: earlier for a raised
    # one (d > 0) than for the nominal floor
    ref = run_closed_loop(ctl, sc.sim, sc.theta0, duration=7.0, log_every=1)
    k0 = int(np.flatnonzero(ref.trace.impact[:, 0])[0])
    assert (k < k0) if d > 0 else (k > k0)


# -- the env ------------------------------------------------------------------------------
def _steps(env, n, seed):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(n):
        obs, *_ = env.step(np.zeros(env.action_space.shape, np.float32))
        out.append(obs)
    return np.array(out)


def test_zero_geometry_mismatch_is_bitwise_no_mismatch():
    mm = MismatchConfig(wall_offset=0.0, wall_tilt=0.0)
    for oracle in (False, True):
        a = _steps(gym.make(CORNER, mode="expert"), 150, 3)
        b = _steps(gym.make(CORNER, mode="expert", mismatch=mm, oracle=oracle), 150, 3)
        assert np.array_equal(a, b)


def test_initial_state_never_penetrates_the_true_walls():
    mm = dataclasses.replace(MISMATCH_PRESETS["geometry"], wall_offset_range=0.03,
                             wall_tilt_range=math.radians(8.0))
    env = gym.make(CORNER, mismatch=mm, randomize=True, init_offset=0.05)
    core = env.unwrapped.core
    sc = core.scenario
    fk = Model(sc.arm).fk
    worst = np.inf
    for seed in range(150):
        _, info = env.reset(seed=seed)
        p = info["params"]
        # the true walls from the drawn values alone (the pivot: the circle's centre)
        walls = tuple(w.displaced(d, a, sc.reference.center)
                      for w, d, a in zip(sc.walls, p["wall_offset"], p["wall_tilt"]))
        assert walls == core.plant_walls[0] == core.loop.plants[0].walls
        assert core.task_controller(0).walls == walls
        tip = fk(core.loop.theta[0])
        worst = min(worst, *(w.gap_of_point(tip) for w in walls))
    assert worst >= INIT_MARGIN - 1e-9, worst


def test_observe_params_carries_the_drawn_geometry():
    env = gym.make(CORNER, mismatch="geometry", randomize=True, observe_params=True)
    core = env.unwrapped.core
    obs, info = env.reset(seed=7)
    p = info["params"]
    lo, hi = -0.01, 0.01
    assert all(lo <= x <= hi for x in p["wall_offset"]) and len(p["wall_offset"]) == 2
    assert all(abs(a) <= math.radians(3.0) for a in p["wall_tilt"])
    assert len(set(p["wall_offset"])) == 2  # drawn per wall
    col = core._layout_offset("params")
    size = dict((name, k) for name, k, _ in core.layout)["params"]
    assert size == 2 + core.n + 2 * core.m
    got = obs[col:col + size]
    want = np.array([p["payload"], p["restitution"][0], *p["mass_scale"],
                     *p["wall_offset"], *p["wall_tilt"]], np.float32)
    assert np.array_equal(got, want)


@pytest.mark.parametrize("oracle", [False, True])
def test_oracle_controller_is_the_one_built_for_the_true_walls(oracle):
    """The oracle row's task (reference, frame R, c, crossing times, gains) is bitwise that
    of a TrackingController built for the true walls; without the oracle it stays the
    nominal controller's: nothing of the truth reaches the controller."""
    env = gym.make(CORNER, mismatch="geometry", randomize=True, oracle=oracle)
    core = env.unwrapped.core
    sc = core.scenario
    env.reset(seed=11)
    walls = core.plant_walls[0]
    assert walls != sc.walls
    built = TrackingController(sc.arm, walls, sc.reference, sc.controller)
    want = pack_controller(built if oracle else core.controller, core.loop._nominal)
    pc = core.loop.pc
    for name in TASK_FIELDS:
        assert np.array_equal(pc.view(name, 0), want.view(name)), name
    if oracle:  # the crossing times do move with the walls
        assert not np.array_equal(want.view("t_exit"),
                                  pack_controller(core.controller,
                                                  core.loop._nominal).view("t_exit"))


def test_oracle_episode_is_the_closed_loop_of_the_true_walls():
    """The oracle env's expert steps are bitwise a ClosedLoopBatch whose controller was
    built for the true walls, on a plant with those walls."""
    from controllers.stepper import ClosedLoopBatch

    mm = dataclasses.replace(MISMATCH_PRESETS["geometry"], wall_offset=(-0.006, 0.004),
                             wall_tilt=(math.radians(2.0), math.radians(-1.0)))
    env = gym.make(CORNER, mode="expert", mismatch=mm, oracle=True)
    core = env.unwrapped.core
    sc = core.scenario
    env.reset(seed=5)
    theta0 = core.loop.theta[0].copy()
    walls = core.plant_walls[0]
    built = TrackingController(sc.arm, walls, sc.reference, sc.controller)
    batch = ClosedLoopBatch(built, core.sim_config, n_sub=core.config.n_sub,
                            singular_tol=core.config.singular_tol,
                            V_bound=core.config.divergence_V)
    batch.set_models(0, sc.arm, walls)
    batch.reset(0, theta0)
    for _ in range(120):
        env.step(np.zeros(core.n, np.float32))
        assert batch.advance(0) == 0
    assert np.array_equal(core.loop.theta[0], batch.theta[0])
    assert np.array_equal(core.loop.q[0], batch.q[0])


def test_geometry_config_refuses_bad_values():
    with pytest.raises(ConfigError, match=r"wall_offset_range must be in \[0, 0.05\] m"):
        MismatchConfig(wall_offset=0.0, wall_offset_range=-0.01)
    with pytest.raises(ConfigError, match=r"wall_tilt_range must be in \[0, 0.2618\] rad.*"
                                          r"radians"):
        MismatchConfig(wall_tilt=0.0, wall_tilt_range=3.0)
    with pytest.raises(ConfigError, match="wall_offset must be finite, got nan"):
        MismatchConfig(wall_offset=math.nan)
    with pytest.raises(ConfigError, match=r"wall_tilt\[1\] must be in"):
        MismatchConfig(wall_tilt=(0.0, 1.0))
    sc = get_scenario("corner")
    with pytest.raises(ConfigError, match=r"wall_offset needs one value per wall \(2\)"):
        MismatchConfig(wall_offset=(0.01,)).plant(sc.arm, sc.walls)


def test_the_geometry_campaign_is_the_one_of_issue_31():
    from pathlib import Path

    from agents.campaign import load_campaign

    c = load_campaign(Path(__file__).parents[1] / "agents" / "campaigns" / "geometry.yml")
    c.check_held_out()
    assert len(c.ids) == 3
    sizes = {g.name: (g.mode, len(g.seeds)) for g in c.groups}
    assert sizes == {"residual": ("residual", 5), "residual_adaptive": ("residual", 5),
                     "torque": ("torque", 3)}
    ada = c.group("residual_adaptive")
    assert dict(c.run_config(c.ids[0], ada, 0).env_kwargs)["expert"] == "mb08_adaptive"
    assert c.eval_env_kwargs() == {"mismatch": "geometry", "randomize": True}
    assert len(c.evaluation.seeds) == 20
    assert all(r[2].max_minutes <= 12 for r in c.runs())


def test_committed_headroom_is_shaped_and_recomputes():
    """results/geometry-headroom.json: every id, condition and controller over the 8 seeds,
    the verdict from its own cells, and one cell's episodes recomputed exactly."""
    import json
    from pathlib import Path

    from experiments import geometry as G

    rep = json.loads((Path(__file__).parents[1] / "results" /
                      "geometry-headroom.json").read_text())
    labels = [c[0] for c in G.conditions()]
    assert set(rep["ids"]) == set(G.IDS)
    for rows in rep["ids"].values():
        assert [r["condition"] for r in rows] == labels
        for r in rows:
            for c in G.CONTROLLERS:
                s = r[c]
                assert s["episodes"] == len(s["per_seed"]) == len(G.SEEDS)
                gm = float(np.exp(np.mean(np.log(s["per_seed"]))))
                assert s["task_cost_gmean"] == pytest.approx(gm, rel=1e-12)
    for env_id, v in G.verdict(rep).items():
        assert v == rep["verdict"][env_id]
    row = rep["ids"][FLOOR][0]
    assert row["condition"] == "defaults"
    for c in ("mb08", "oracle"):
        got = G._episode(FLOOR, G._controller_kwargs(c, "geometry") | {"randomize": True},
                         G.SEEDS[0])
        assert got["task_cost"] == row[c]["per_seed"][0], c


# -- the reward judges the task on the TRUE walls (issue 31, part 1) ------------------------
def _moved_episode(env_id, seed, **kw):
    env = gym.make(env_id, mode="expert", mismatch="geometry", randomize=True, **kw)
    env.reset(seed=seed)
    core = env.unwrapped.core
    walls = core.plant_walls[0]
    assert walls != core.scenario.walls  # the draw moved them
    return env, core, walls


def _V13(pc, cfg, ref, theta, dtheta, t):
    """V (13) against the reference projected on the walls of ``pc`` (their gaps clamped
    at 0), with the mass matrix of the nominal arm (a geometry mismatch keeps it);
    ``clamped``: whether a wall coordinate was clamped."""
    q, dq = pc.Q(theta), pc.dq(theta, dtheta)
    X = np.array(ref.point(t))
    dX = (np.array(ref.point(t + 1e-6)) - np.array(ref.point(t - 1e-6))) / 2e-6
    q_nc, dq_nc = pc.R @ X - pc.c, pc.R @ dX
    clamped = False
    for i in range(pc.m):
        if q_nc[i] < 0:
            q_nc[i], dq_nc[i] = 0.0, 0.0
            clamped = True
    e = q - q_nc
    s = (dq - dq_nc) + cfg.gamma2 * e
    return 0.5 * s @ pc.M_q(theta) @ s + cfg.gamma1 * cfg.gamma2 * e @ e, clamped


@pytest.mark.parametrize("oracle", [False, True])
def test_reward_V_task_is_13_in_the_true_walls_frame_closed_form(oracle):
    """int_V_task = h V_task with V (13) written in the paper coordinates of the TRUE walls
    (their gaps clamped at 0), whatever the controller believes: the oracle's own frame is
    the true one, the nominal controller's is mapped to it (packing.set_task_frame). Checked
    through the first crossing (where the clamp acts: elsewhere an offset or a rotation of
    the frame leaves V unchanged), where V in the nominal frame differs."""
    from controllers.coordinates import PaperCoordinates

    h = 1e-4
    env, core, walls = _moved_episode(FLOOR, 3, control_period=h, oracle=oracle)
    ctl = core.controller
    cfg, ref = ctl.config, ctl.reference
    true_pc, nominal_pc = PaperCoordinates(ctl.arm, walls), ctl.coords
    checked, differs = 0, 0
    step = env.unwrapped.step  # past the TimeLimit of 2000 steps (the episode is 20 s)
    for k in range(90_000):
        sample = k % 250 == 0
        if sample:
            theta = np.array(core.loop.theta[0])
            dtheta = np.array(core.loop.dtheta[0])
            t = float(core.loop.t[0])
            V, clamped = _V13(true_pc, cfg, ref, theta, dtheta, t)
            V_nominal, clamped_n = _V13(nominal_pc, cfg, ref, theta, dtheta, t)
        _, _, term, trunc, info = step(np.zeros(2))
        assert not (term or trunc)
        if sample and (clamped or clamped_n):
            assert info["int_V_task"] == pytest.approx(h * V, rel=1e-6, abs=h * 1e-9), t
            checked += 1
            differs += abs(V_nominal - V) > 1e-3 * V
    assert checked >= 20 and differs >= 5, (checked, differs)


def test_contact_table_is_each_rows_true_schedule():
    """Each row's contact term reads the schedule of ITS true walls; a row without a
    mismatch (or the default env) keeps the nominal table."""
    from envs import kernels as K
    from envs.core import contact_table
    vec = gym.make_vec(CORNER, num_envs=3, vectorization_mode="vector_entry_point",
                       mode="expert", mismatch="geometry", randomize=True)
    vec.reset(seed=5)
    core = vec.unwrapped.core
    nominal = contact_table(core.controller, core.T, core.max_steps)
    tables = core.env_p[:, K.N_ENV_P + core.n:]
    for b in range(3):
        want = contact_table(core.task_controller(b), core.T, core.max_steps)
        np.testing.assert_array_equal(tables[b], want)
        assert not np.array_equal(tables[b], nominal)
    plain = gym.make(CORNER, mode="expert").unwrapped.core
    np.testing.assert_array_equal(plain.env_p[0, K.N_ENV_P + plain.n:], nominal)


def test_render_draws_the_true_walls_and_the_model_dashed():
    from envs.rendering import MODEL_WALL_COLOR

    env, core, walls = _moved_episode(CORNER, 11, render_mode="rgb_array")
    frame = env.render()
    has_model = np.any(np.all(frame == np.array(MODEL_WALL_COLOR, np.uint8), axis=-1))
    assert has_model
    assert env.unwrapped._renderer.walls == walls
    plain = gym.make(CORNER, render_mode="rgb_array")
    plain.reset(seed=11)
    f0 = plain.render()
    assert not np.any(np.all(f0 == np.array(MODEL_WALL_COLOR, np.uint8), axis=-1))


def test_curves_evaluate_the_controllers_and_a_campaigns_agents_on_fixed_walls(tmp_path):
    """experiments.geometry.curves (issue 31, part 4): every condition has the controllers
    and each group of finished runs, a group pools runs × seeds, an agent is evaluated with
    its own env options on the fixed wall (not its training draw), an unfinished run is
    left out, and a controller's cell is the episode of run_episode itself."""
    pytest.importorskip("stable_baselines3")
    import json

    from agents.config import TrainConfig
    from agents.evaluate import AgentPolicy, run_episode
    from agents.training import train_many
    from experiments import geometry as G

    runs = tmp_path / "runs"
    cfgs = [TrainConfig(env_id=FLOOR, mode="residual", mismatch="geometry", randomize=True,
                        timesteps=64, n_envs=1, out_dir=str(runs), progress_bar=False,
                        checkpoint_every=64, run_name=f"TwoLinkFloor-residual-s{k}", seed=k,
                        env_kwargs=(("cycles", 1),),
                        hyperparams=(("n_steps", 32), ("batch_size", 32), ("n_epochs", 1)))
            for k in (0, 1)]
    train_many(cfgs, n_jobs=1)
    (runs / "TwoLinkFloor-residual-s9").mkdir()  # no summary: not a finished run
    found = G.campaign_runs(runs, FLOOR)
    assert [p.name for p in found["residual"]] == ["TwoLinkFloor-residual-s0",
                                                   "TwoLinkFloor-residual-s1"]
    rep = G.curves(runs, ids=(FLOOR,), seeds=(3000,), controllers=("mb08",), n_jobs=1,
                   offsets=(0.0, 0.005), tilts=(0.0, math.radians(3.0)))
    rows = rep["ids"][FLOOR]
    assert [r["condition"] for r in rows] == ["offset +0 mm", "offset +5 mm", "tilt +3 deg"]
    assert rep["meta"]["controllers"] == ["mb08", "residual"]
    for r in rows:
        assert r["mb08"]["episodes"] == 1 and r["residual"]["episodes"] == 2
    moved = dataclasses.replace(MISMATCH_PRESETS["geometry"], wall_offset=0.005,
                                wall_tilt=0.0)
    direct = run_episode(FLOOR, {"mode": "expert", "mismatch": moved}, 3000, None)
    assert rows[1]["mb08"]["per_seed"] == [direct["task_cost"]]
    pol = AgentPolicy(runs / "TwoLinkFloor-residual-s1")
    kw = pol.env_kwargs() | {"mismatch": moved, "randomize": False}
    assert rows[1]["residual"]["per_seed"][1] == run_episode(FLOOR, kw, 3000, pol)["task_cost"]
    text = G.markdown(rep)
    assert "| offset +5 mm |" in text and "trained residual agents" in text
    json.dumps(rep)
    assert G.figure(rep, tmp_path / "c.png").stat().st_size > 0


@pytest.mark.parametrize("path", sorted((__import__("pathlib").Path(__file__).parents[1] /
                                         "results" / "geometry").glob("curves-*.json")),
                         ids=lambda p: p.stem)
def test_committed_curves_are_shaped_and_consistent(path):
    """results/geometry/curves-<id>.json (experiments.geometry curves): every condition of
    the offset and tilt grid, every controller over the seeds and every group over its
    runs × seeds, each summary from its own episodes, and the markdown from the JSON."""
    import json

    from experiments import geometry as G

    rep = json.loads(path.read_text())
    seeds = rep["meta"]["seeds"]
    labels = [c[0] for c in G.conditions() if c[1] in ("offset", "tilt")]
    for env_id, rows in rep["ids"].items():
        assert [r["condition"] for r in rows] == labels
        runs = rep["meta"]["runs"][env_id]
        for r in rows:
            for name in rep["meta"]["controllers"]:
                s = r[name]
                want = len(seeds) * (len(runs[name]) if name in runs else 1)
                assert s["episodes"] == len(s["per_seed"]) == want, (r["condition"], name)
                gm = float(np.exp(np.mean(np.log(s["per_seed"]))))
                assert s["task_cost_gmean"] == pytest.approx(gm, rel=1e-12)
    assert path.with_suffix(".md").read_text() == G.markdown(rep)
    assert path.with_suffix(".png").exists()


def test_adaptive_law_with_held_normals_zeroed_survives_a_mislocated_corner():
    """AdaptiveConfig.zero_held_normals: on the approach of the corner's second wall the
    held wall's gap sits at the true wall's offset, s_p = gamma2 d, and the plain law
    adapts on it. Training seed 2 of TwoLinkCorner under ``geometry`` ends in
    transition_timeout with the default law (measured: 3 of seeds 0-7 fail) and
    completes with the held normals zeroed (0 of 8 fail); the option reaches the packed
    law through the env's ``expert_config``."""
    from agents.evaluate import run_episode

    eid = "Complementarity/TwoLinkCorner-v0"
    kw = {"expert": "mb08_adaptive", "mismatch": "geometry", "randomize": True}
    plain = run_episode(eid, kw, 2, None)
    assert plain["failure"] == "transition_timeout"
    fixed = run_episode(eid, dict(kw, expert_config={"zero_held_normals": True}), 2, None)
    assert not fixed["failed"] and fixed["complete"], fixed["failure"]
    assert fixed["rms_tracking_error"] < 0.5 * plain["rms_tracking_error"]
    env = gym.make(eid, expert="mb08_adaptive",
                   expert_config={"leakage": 0.2, "zero_held_normals": True})
    p = env.unwrapped.core.loop.pc.view("law_params")
    assert p.shape[0] == 1 or p.ndim == 1
    assert list(np.ravel(p)[1:3]) == [0.2, 1.0]
    env.close()
