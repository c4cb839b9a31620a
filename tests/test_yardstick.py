"""Issue 29: a yardstick that the controller's internal state cannot fool.

* a transition held open ends in ``transition_timeout`` (its deadline is set at tau0 from
  the design and the schedule alone), and the [MB08] expert never reaches it;
* the reward's V (13) is measured against the task's schedule (q^nc projected), checked
  against its closed form;
* the task metrics (controllers.task) score tracking, force and the schedule's contact,
  hold and detachment from the plant's samples, with known answers;
* a hand-written stalling policy, and the committed campaign agents that stalled, score
  below their expert.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401  (registers the ids)
from agents.probes import StallPolicy
from controllers.closed_loop import TrackingController
from controllers.phases import Phase, transition_overdue
from controllers.scenarios import get_scenario, run_scenario
from controllers.task import FAILED_TASK_COST, TaskSchedule, task_metrics

IDS = ("Complementarity/TwoLinkFloor-v0", "Complementarity/TwoLinkCorner-v0",
       "Complementarity/ThreeLinkCorner-v0")
ROOT = Path(__file__).resolve().parents[1]


def _controller(name):
    sc = get_scenario(name)
    return TrackingController(sc.arm, sc.walls, sc.reference, sc.controller)


def _rollout(env, policy, seed):
    obs, info = env.reset(seed=seed)
    ret, done = 0.0, False
    while not done:
        obs, r, term, trunc, info = env.step(policy(obs))
        ret += r
        done = term or trunc
    return ret, info


# -- the deadline ---------------------------------------------------------------------------
def test_transition_overdue_only_in_a_transition_and_from_its_deadline():
    for ph in Phase:
        in_transition = ph in (Phase.APPROACH, Phase.IMPACTS)
        assert transition_overdue(int(ph), 5.0, 5.0) is in_transition
        assert transition_overdue(int(ph), 4.999, 5.0) is False
    assert transition_overdue(int(Phase.IMPACTS), 1.0, math.nan) is False  # no transition yet


@pytest.mark.parametrize("name", ["floor", "corner", "corner3"])
def test_the_expert_never_reaches_the_deadline_in_20_cycles(name):
    """Every transition of the expert's 20 cycles ends before its deadline, with the
    deadline where the design puts it: min(tau0 + 2 (delta + descent), the planned
    detachment - epsilon)."""
    res = run_scenario(name, cycles=20)
    tr = res.transitions
    cfg = res.controller.config
    assert len(tr) >= 20 and np.all(np.isfinite(tr["t_f"]))
    assert np.all(tr["t_f"] < tr["t_deadline"])
    budget = 2 * (cfg.delta + cfg.descent)
    assert np.all(tr["t_deadline"] <= tr["tau0"] + budget + 1e-9)
    # the expert's longest transition uses less than half of its budget (measured 0.46)
    assert np.max((tr["t_f"] - tr["tau0"]) / budget) < 0.5


def test_a_torque_that_holds_the_tip_off_the_wall_ends_in_transition_timeout():
    env = gym.make(IDS[0], mode="residual")
    ret, info = _rollout(env, StallPolicy(env), 3000)
    assert info["failure"] == "transition_timeout"
    assert info["phase"] == "IMPACTS"
    assert "transition_timeout" in info["failure_message"]
    assert "deadline" in info["failure_message"]
    # the deadline is tau0 + 2.8 s: tau0 = 4.84 s on this seed (the floor's exit - 0.16 s)
    assert info["t"] == pytest.approx(4.8406 + 2.8, abs=0.011)


# -- the reward -------------------------------------------------------------------------------
def test_reward_V_is_13_against_the_projected_reference_closed_form():
    """One simulator step per env step: int_V_task = h V_task(x_k, t_k), with V_task =
    ½ s̃ᵀ M_q s̃ + γ1 γ2 ẽᵀẽ, ẽ = q − q_task, q_task = q^nc(t) with the gap clamped at 0."""
    h = 1e-4
    env = gym.make(IDS[0], mode="expert", control_period=h, init="random")
    core = env.unwrapped.core
    ctl = core.controller
    cfg = ctl.config
    env.reset(seed=7)
    pc = ctl.coords
    ref = ctl.reference
    checked = 0
    for _ in range(60):
        theta = np.array(core.loop.theta[0])
        dtheta = np.array(core.loop.dtheta[0])
        t = float(core.loop.t[0])
        q = pc.Q(theta)
        dq = pc.dq(theta, dtheta)
        X = np.array(ref.point(t))
        dX = (np.array(ref.point(t + 1e-6)) - np.array(ref.point(t - 1e-6))) / 2e-6
        q_nc = ctl.R @ X - ctl.c
        dq_nc = ctl.R @ dX
        if q_nc[0] < 0:
            q_nc[0], dq_nc[0] = 0.0, 0.0
        e = q - q_nc
        s = (dq - dq_nc) + cfg.gamma2 * e
        V = 0.5 * s @ pc.M_q(theta) @ s + cfg.gamma1 * cfg.gamma2 * e @ e
        _, r, _, _, info = env.step(np.zeros(2))
        assert info["int_V_task"] == pytest.approx(h * V, rel=1e-6, abs=1e-18)
        assert info["reward_lyapunov"] == pytest.approx(
            -h / env.unwrapped.config.reward_time
            * math.log1p(info["int_V_task"] / h / env.unwrapped.config.V_ref), rel=1e-9)
        checked += 1
    assert checked == 60


@pytest.mark.parametrize("env_id", IDS)
def test_a_stalling_policy_earns_less_than_the_expert(env_id):
    """The exploit of the campaign's parked agents, written by hand: it ends in
    transition_timeout and its return is far below the expert's."""
    env = gym.make(env_id, mode="residual")
    r_expert, info_e = _rollout(env, lambda obs: np.zeros(env.action_space.shape,
                                                          np.float32), 3000)
    r_stall, info_s = _rollout(env, StallPolicy(env), 3000)
    assert info_e["failure"] is None and info_s["failure"] == "transition_timeout"
    assert r_stall < r_expert - 100.0


def test_the_controllers_V_would_be_fooled_by_the_stall():
    """Why the reward moved off the controller's q_d: during the stall, V (13) against q_d
    is tiny while the tip is centimetres off the scheduled path; V_task is not."""
    env = gym.make(IDS[0], mode="residual")
    pol = StallPolicy(env)
    obs, _ = env.reset(seed=3000)
    V_ctrl, V_task, done = [], [], False
    while not done:
        obs, _, term, trunc, info = env.step(pol(obs))
        done = term or trunc
        if pol.anchor is not None and info["t"] > 6.0:
            V_ctrl.append(info["int_V"])
            V_task.append(info["int_V_task"])
    assert V_ctrl and np.median(V_task) > 100 * np.median(V_ctrl)


# -- the task metrics ----------------------------------------------------------------------
def _ideal_samples(schedule, t, hold_force=True):
    """The tip exactly on the projected reference, pushing with the prescribed force."""
    from controllers.task import project

    tip = np.array([project(schedule.reference.point(x), schedule.walls) for x in t])
    force = np.array([schedule.prescribed_force(x) for x in t]) if hold_force else \
        np.zeros((len(t), len(schedule.walls)))
    return tip, force


@pytest.mark.parametrize("name", ["floor", "corner"])
def test_task_metrics_of_the_ideal_trajectory_are_zero_and_complete(name):
    sch = TaskSchedule(_controller(name))
    t = np.arange(1, 2001) * 0.01
    tip, force = _ideal_samples(sch, t)
    out = task_metrics(sch, t, tip, force, t_end=20.0)
    assert out["tracking_rms"] == 0.0 and out["force_error"] == 0.0
    assert out["complete"] and out["task_cost"] == 0.0
    assert len(out["crossings"]) == (2 if name == "floor" else 4)


def test_prescribed_force_on_the_floor_is_the_detachment_ramp():
    """The floor's constrained phase ends with a detachment at t_entry: the design asks
    C1 (t_d - t) (Prop. 4 (i)), and nothing outside the crossing."""
    ctl = _controller("floor")
    sch = TaskSchedule(ctl)
    te = float(sch.t_exit[0])
    tn = te + (float(sch.t_entry[0]) - te) % sch.period  # the re-entry after that exit
    mid = 0.5 * (te + tn)
    assert sch.prescribed_force(mid)[0] == pytest.approx(ctl.config.c1 * (tn - mid))
    assert sch.prescribed_force(te - 0.5)[0] == 0.0
    assert sch.prescribed_force(tn + 0.01)[0] == 0.0
    # the schedule's tau0: the reference's gap is psi that long before the exit (17)
    c = sch.crossings(10.0)[0]
    assert sch.gap_nc(0, c.tau0) == pytest.approx(ctl.config.psi, abs=1e-9)
    assert c.t_contact == pytest.approx(c.tau0 + 2 * (ctl.config.delta + ctl.config.descent))


def test_prescribed_force_in_the_corner_keeps_C2_on_the_wall_while_the_floor_is_released():
    ctl = _controller("corner")
    sch = TaskSchedule(ctl)
    floor, wall = 0, 1
    both = [x for x in np.arange(0, 10, 0.01) if sch.outside(x).all()]
    assert both
    t = both[len(both) // 2]
    f = sch.prescribed_force(t)
    t_entry_floor = t + (sch.t_entry[floor] - t) % sch.period
    assert f[floor] == pytest.approx(ctl.config.c1 * (t_entry_floor - t))
    assert f[wall] == pytest.approx(ctl.config.c2)


def test_a_parked_tip_is_an_incomplete_cycle_with_the_failed_cost():
    """The tip sits on the floor where it first touched it: contact is made and held, but
    it never detaches and the tracking error is that of a tip off the circle."""
    sch = TaskSchedule(_controller("floor"))
    t = np.arange(1, 2001) * 0.01
    tip, force = _ideal_samples(sch, t)
    c = sch.crossings(20.0)[0]
    park = t >= c.t_exit
    tip[park] = np.array(sch.reference.point(c.t_exit))
    force[park, 0] = 5.0
    out = task_metrics(sch, t, tip, force, t_end=20.0)
    assert not out["complete"] and out["task_cost"] == FAILED_TASK_COST
    first = out["crossings"][0]
    assert first["contact"] and first["held"] and not first["detached"]
    assert out["tracking_rms"] > 0.05


def test_task_metrics_refuse_non_finite_samples():
    sch = TaskSchedule(_controller("floor"))
    with pytest.raises(ValueError, match="non-finite"):
        task_metrics(sch, [0.01], [[np.nan, 0.0]], [[0.0]], t_end=10.0)


# -- the committed agents that parked ----------------------------------------------------------
PARKED = [("Complementarity/TwoLinkCorner-v0", "TwoLinkCorner-torque-s1", "mb08"),
          ("Complementarity/TwoLinkCorner-v0", "TwoLinkCorner-residual-s3", "mb08"),
          ("Complementarity/TwoLinkCorner-v0", "TwoLinkCorner-residual_adaptive-s2",
           "mb08_adaptive"),
          ("Complementarity/ThreeLinkCorner-v0", "ThreeLinkCorner-residual_adaptive-s3",
           "mb08_adaptive")]


@pytest.mark.parametrize("env_id, run, expert", PARKED)
def test_committed_parked_agents_score_below_their_expert(env_id, run, expert):
    """The issue's examples on its held-out seed 3000: under the new reward each either
    ends in transition_timeout or returns less than its expert, and fails the task."""
    pytest.importorskip("stable_baselines3")
    from agents.evaluate import AgentPolicy, run_episode

    path = ROOT / "results" / "superseded-issue29" / "campaign-agents" / run
    if not path.exists():
        pytest.skip(f"{path} is not in this checkout")
    kw = {"mismatch": "payload", "randomize": True}
    pol = AgentPolicy(path)
    agent_kw = dict(pol.env_kwargs(), **kw)
    agent = run_episode(env_id, agent_kw, 3000, pol)
    base = run_episode(env_id, dict(kw, mode="expert", expert=expert), 3000, None)
    assert agent["failure"] == "transition_timeout" or agent["return"] < base["return"]
    assert not agent["complete"] and agent["task_cost"] == FAILED_TASK_COST
    assert base["complete"] and base["task_cost"] < FAILED_TASK_COST


def test_evaluate_reports_the_task_metrics_and_judges_against_the_oracle():
    """agents.evaluate on two held-out seeds (expert and oracle only): the oracle does the
    task; the nominal expert under a hidden payload fails only by tracking, if at all; the
    table shows the task columns."""
    pytest.importorskip("joblib")
    from agents.evaluate import evaluate, markdown

    res = evaluate(IDS[0], {"mismatch": "payload", "randomize": True}, [1000, 1001],
                   constant=False, n_jobs=1)
    assert res["oracle"]["task_failed_episodes"] == 0
    assert res["oracle"]["task_cost_median"] < FAILED_TASK_COST
    assert set(res["expert"]["task_failed_by_reason"]) <= {"tracking"}
    md = markdown(res)
    assert "median task cost" in md and "failed the task" in md


YARDSTICK = sorted(p for p in (ROOT / "results").glob("yardstick-*.json")
                   if not p.stem.startswith(("yardstick-contact-", "yardstick-lift-")))
CONTACT = sorted((ROOT / "results").glob("yardstick-contact-*.json"))
LIFT = sorted((ROOT / "results").glob("yardstick-lift-*.json"))


@pytest.mark.parametrize("path", YARDSTICK, ids=[p.stem for p in YARDSTICK])
def test_committed_re_evaluations_are_shaped_and_their_tables_recompute(path):
    """results/yardstick-<id>: every policy on the 20 held-out seeds, each failure reason
    one of the documented ones, the oracle never failing, and the Markdown table the one
    experiments.yardstick.markdown makes from the JSON."""
    from experiments.yardstick import markdown

    rep = json.loads(path.read_text())
    assert rep["seeds"] == list(range(1000, 1020)) and rep["tracking_multiple"] == 1.5
    for name, per in rep["policies"].items():
        assert [e["seed"] for e in per] == rep["seeds"], name
        for e in per:
            assert e["failed"] in (None, "incomplete", "tracking", "transition_timeout",
                                   "divergence", "singularity"), (name, e["failed"])
    assert not any(e["failed"] for e in rep["policies"]["oracle"])
    env_id = f"Complementarity/{path.stem.split('-', 1)[1]}-v0"
    assert path.with_suffix(".md").read_text() == markdown(env_id, rep)


@pytest.mark.parametrize("path", CONTACT, ids=[p.stem for p in CONTACT])
def test_committed_contact_weight_study_recomputes_from_its_episodes(path):
    """results/yardstick-contact-<id> (the Rewards section's justification of w_contact):
    the inversions and Kendall's tau of every weight recompute from the per-policy means,
    and the default weight is at least as good as no contact term on both."""
    from scipy.stats import kendalltau

    from envs.config import EnvConfig
    from experiments.yardstick import contact_markdown

    rep = json.loads(path.read_text())
    pol = rep["policies"]
    names = list(pol)
    for w in map(str, rep["weights"]):
        o = pol["oracle"]
        above = [n for n in names if pol[n]["return"][w] > o["return"][w]
                 and pol[n]["task_cost"] > o["task_cost"]]
        assert above == rep["per_weight"][w]["ranked_above_oracle_but_worse"]
        tau = kendalltau([pol[n]["return"][w] for n in names],
                         [-pol[n]["task_cost"] for n in names]).statistic
        assert tau == pytest.approx(rep["per_weight"][w]["kendall_tau"], abs=1e-12)
    default, off = str(EnvConfig().w_contact), "0.0"
    per = rep["per_weight"]
    assert per[default]["kendall_tau"] > per[off]["kendall_tau"]
    assert len(per[default]["ranked_above_oracle_but_worse"]) < \
        len(per[off]["ranked_above_oracle_but_worse"])
    env_id = f"Complementarity/{path.stem.split('-', 2)[2]}-v0"
    assert path.with_suffix(".md").read_text() == contact_markdown(env_id, rep)


@pytest.mark.parametrize("path", LIFT, ids=[p.stem for p in LIFT])
def test_committed_lift_price_study_recomputes_and_backs_the_default(path):
    """results/yardstick-lift-<id> (the Rewards section's justification of lift_force):
    every price's return recomposes from the price-0 return and the lifted samples, the
    rankings recompute, and the default price ranks at least as well as no price."""
    from envs.config import EnvConfig
    from experiments.yardstick import _ranking, lift_markdown

    rep = json.loads(path.read_text())
    d = EnvConfig()
    assert rep["w_contact"] == d.w_contact
    per_step = d.w_contact * d.control_period / (d.reward_time * 10.0)
    for r in rep["policies"].values():
        for f in rep["forces"]:  # per-policy means: linear in the price
            assert r["return"][str(f)] == pytest.approx(
                r["return"]["0.0"] - per_step * f * r["hold_missed"], rel=1e-9, abs=1e-9)
    for f in map(str, rep["forces"]):
        assert _ranking(rep["policies"], f) == pytest.approx(rep["per_force"][f])
    default, off = rep["per_force"][str(d.lift_force)], rep["per_force"]["0.0"]
    assert default["kendall_tau"] >= off["kendall_tau"]
    assert len(default["ranked_above_oracle_but_worse"]) <= \
        len(off["ranked_above_oracle_but_worse"])
    env_id = f"Complementarity/{path.stem.split('-', 2)[2]}-v0"
    assert path.with_suffix(".md").read_text() == lift_markdown(env_id, rep)


def test_the_reward_studies_recompose_returns_per_weight_and_price(monkeypatch, tmp_path):
    """Known answers for experiments.yardstick's contact and lift studies on synthetic
    episodes: the return recomposed per weight (base + w * contact) and per price
    (return - w_contact * T_c / reward_time * F / 10 N * lifted samples), failures costed
    at FAILED_TASK_COST, and the oracle-relative ranking."""
    from experiments import yardstick as y

    def ep(ret, contact, cost, missed=0, complete=True, rms=0.01):
        return {"return": ret, "reward_contact": contact, "task_cost": cost,
                "hold_missed": missed, "failure": None, "complete": complete,
                "rms_tracking_error": rms}

    eps = {"expert (mb08)": {1: ep(-500.0, -10.0, 30.0)},
           "oracle": {1: ep(-200.0, -5.0, 16.0)},
           "adaptive [MB08]": {1: ep(-190.0, -5.0, 14.0)},
           "agent": {1: ep(-30.0, -190.0, 36.0, missed=50, complete=False)}}
    monkeypatch.setattr(y, "_episodes_by_policy", lambda *a, **k: eps)
    rep = y.contact_weight_study(agents_dirs=("x",), seeds=(1,), ids=IDS[:1],
                                 weights=(0.0, 2.0), out_dir=tmp_path)[IDS[0]]
    agent = rep["policies"]["agent"]
    assert agent["return"] == {"0.0": -30.0 + 190.0, "2.0": -30.0 + 190.0 - 380.0}
    assert agent["task_cost"] == FAILED_TASK_COST and agent["failed"] == 1
    assert rep["per_weight"]["0.0"]["ranked_above_oracle_but_worse"] == ["agent"]
    assert rep["per_weight"]["2.0"]["ranked_above_oracle_but_worse"] == []
    rep = y.lift_force_study(agents_dirs=("x",), seeds=(1,), ids=IDS[:1], forces=(0.0, 10.0),
                             out_dir=tmp_path)[IDS[0]]
    per_step = 4.0 * 0.01 / (0.1 * 10.0)
    assert rep["policies"]["agent"]["return"] == {"0.0": -30.0,
                                                  "10.0": -30.0 - per_step * 10.0 * 50}
    assert rep["policies"]["agent"]["hold_missed"] == 50.0
