"""Holding each decision for k steps (TrainConfig.hold_steps): acting, the replay's transitions and
their rewards, the saved policy, a training run, and a held policy behind the shield.

On the numpy toy crane (tests/toy.py) with the smoke profile's tiny networks.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cranecli.cli import app
from cranecli.learn.agents import make_agent
from cranecli.learn.config import profile_config
from cranecli.learn.history import History
from cranecli.learn.policy import load_policy, save_policy
from cranecli.learn.trainer import Trainer, held_episode, run_episode
from cranecli.world.reward import reward as reward_fn
from toy import make_toy_env, toy_config

MAX_STEPS = 30


def small_cfg(algo: str = "hybrid-td3", hold: int = 3):
    cfg = profile_config("smoke", algo=algo, env=toy_config(MAX_STEPS), torch_threads=1)
    return replace(cfg, hold_steps=hold)


def agent_for(cfg, seed: int = 0):
    torch.manual_seed(seed)
    return make_agent(cfg)


def history_for(cfg) -> History:
    return History(cfg.net.history, cfg.env.lidar.rows * cfg.env.lidar.columns)


class StepLog:
    """The env's own per-step record: actions, rewards and infos, as step() returned them."""

    def __init__(self, env):
        self.env, self.actions, self.rewards, self.infos = env, [], [], []
        self._step = env.step
        env.step = self.step

    def step(self, action):
        out = self._step(action)
        self.actions.append(action)
        self.rewards.append(out[1])
        self.infos.append(out[4])
        return out


def test_held_episode_groups_steps_into_decisions():
    T, hold = 7, 3
    lidar = np.arange(T + 1, dtype=np.float32)[:, None] * np.ones((1, 4), np.float32)
    state = np.arange(T + 1, dtype=np.float32)[:, None] * np.ones((1, 6), np.float32)
    ach = np.arange(T + 1, dtype=np.float32)[:, None] * np.ones((1, 3), np.float32)
    coll = np.array([0, 0, 0, 0, 1, 0, 0], bool)
    cost = np.array([1, 2, 3, 4, 5, 6, 7], np.float32)
    ep = held_episode(lidar, state, ach, np.zeros(3, np.float32), np.zeros((3, 2), np.float32), coll, cost, hold)
    assert ep.lidar[:, 0].tolist() == [0, 3, 6, 7]  # frames at decisions 0, 3, 6 and the end
    assert ep.achieved[:, 0].tolist() == [0, 3, 6, 7]
    assert ep.collision.tolist() == [False, True, False]
    assert ep.cost.tolist() == [6, 15, 7]
    with pytest.raises(ValueError, match="decisions for 7 steps"):
        held_episode(lidar, state, ach, np.zeros(3), np.zeros((2, 2)), coll, cost, hold)


def test_hold_one_keeps_every_step():
    T = 5
    a = np.arange(T + 1, dtype=np.float32)[:, None] * np.ones((1, 3), np.float32)
    ep = held_episode(a, a, a, np.zeros(3), np.zeros((T, 2)), np.zeros(T, bool), np.ones(T, np.float32), 1)
    assert ep.achieved[:, 0].tolist() == list(range(T + 1))
    assert ep.cost.tolist() == [1.0] * T


@pytest.mark.parametrize("algo", ["hybrid-td3", "td3", "dueling-dqn"])
def test_acting_holds_each_decision_and_the_replay_rewards_sum_the_steps(algo):
    cfg = small_cfg(algo, hold=3)
    agent = agent_for(cfg)
    env = make_toy_env(agent.action_mode, max_steps=MAX_STEPS)
    log = StepLog(env)
    res = run_episode(env, agent, history_for(cfg), np.random.default_rng(0), seed=4, explore=True,
                      epsilon=0.5, hold=3)
    T = len(log.rewards)
    ep = res.episode
    assert res.steps == T
    assert len(ep.action) == -(-T // 3) and len(ep.achieved) == len(ep.action) + 1
    for d in range(len(ep.action)):  # every step of a decision executes the same action
        steps = log.actions[3 * d: 3 * d + 3]
        assert all(s is steps[0] for s in steps), steps
    # A transition's replay reward (what HER recomputes) is the sum of its steps' env rewards
    # unless it ends the episode.
    rc, crane = cfg.env.reward, cfg.env.crane
    ends = len(ep.action) - 1 if res.outcome in ("reached", "collision") else len(ep.action)
    assert ends >= 3, res.outcome
    for d in range(ends):
        r = reward_fn(ep.achieved[d + 1], ep.goal, ep.achieved[d], ep.collision[d], ep.cost[d], rc, crane)
        assert float(r) == pytest.approx(sum(log.rewards[3 * d: 3 * d + 3]), abs=1e-4)
    env.close()


def test_a_held_policy_decides_every_kth_step(tmp_path):
    cfg = small_cfg(hold=3)
    agent = agent_for(cfg)
    save_policy(agent, tmp_path, {"episodes": 0}, "online")
    planner = load_policy(tmp_path)
    env = make_toy_env("hybrid", max_steps=MAX_STEPS)
    obs, _ = env.reset(seed=2)
    planner.reset(env, obs)
    decided = []
    real = planner.decide
    planner.decide = lambda *w: decided.append(w[1][-1].copy()) or real(*w)
    actions = []
    for _ in range(7):
        a = planner.act(obs)
        actions.append(a)
        obs, _, term, trunc, _ = env.step(a)
        assert not (term or trunc)
    assert len(decided) == 3  # steps 0, 3 and 6
    assert actions[1] is actions[0] and actions[2] is actions[0] and actions[3] is not actions[0]
    assert actions[4] is actions[3] and actions[5] is actions[3] and actions[6] is not actions[3]
    env.close()


def test_training_with_hold_runs_and_its_policy_loads(tmp_path):
    cfg = replace(small_cfg(hold=3), epochs=2, episodes_per_epoch=3, eval_tasks=2)
    tr = Trainer(cfg, tmp_path / "run", env=make_toy_env("hybrid", max_steps=MAX_STEPS),
                 eval_env=make_toy_env("hybrid", max_steps=MAX_STEPS, held_out=2))
    tr.run()
    tr.close()
    steps = [m["steps"] for m in tr.state.metrics]
    assert tr.replay.n_transitions == sum(-(-s // 3) for s in steps)
    assert load_policy(tmp_path / "run").agent.cfg.hold_steps == 3


class FixedShield:
    """A stand-in for LidarShield that predicts a set clearance for every action (`clear`, which a
    test changes between steps) and picks the greedy candidate."""

    required = 1.0

    def __init__(self):
        self.clear, self.checked = 2.0, []

    def clearances(self, scan, joints, action_mode, actions):
        self.checked.append(actions[0])
        return np.full(len(actions), self.clear)

    def choose(self, scan, joints, action_mode, actions, scores, tiers):
        greedy = int(np.flatnonzero(tiers == 0)[np.argmax(scores[tiers == 0])])
        return greedy, self.clearances(scan, joints, action_mode, actions)


def shielded_run(tmp_path, unsafe_at: set[int], steps: int = 7):
    """A held policy (k = 3) behind FixedShield for `steps` steps, the clearance below the required
    one at the steps in `unsafe_at`: the steps where it decided, and the planner."""
    cfg = small_cfg(hold=3)
    save_policy(agent_for(cfg), tmp_path, {"episodes": 0}, "online")
    planner = load_policy(tmp_path)
    planner.shield = shield = FixedShield()
    env = make_toy_env("hybrid", max_steps=MAX_STEPS)
    obs, _ = env.reset(seed=2)
    planner.reset(env, obs)
    decided, real = [], planner.decide
    for t in range(steps):
        shield.clear = 0.5 if t in unsafe_at else 2.0
        planner.decide = lambda *w, t=t: decided.append(t) or real(*w)
        obs, _, term, trunc, _ = env.step(planner.act(obs))
        assert not (term or trunc)
    env.close()
    return decided, planner


def test_behind_the_shield_a_held_action_stands_while_it_is_predicted_clear(tmp_path):
    decided, planner = shielded_run(tmp_path, unsafe_at=set())
    assert decided == [0, 3, 6]
    assert planner.interventions == 0


def test_behind_the_shield_a_held_action_predicted_unsafe_is_decided_anew(tmp_path):
    decided, planner = shielded_run(tmp_path, unsafe_at={1})
    assert decided == [0, 1, 4]  # step 1 decides again and starts a new hold of 3
    assert planner.interventions == 1


def test_a_held_policy_evaluates_behind_the_shield(tmp_path):
    cfg = small_cfg(hold=3)
    save_policy(agent_for(cfg), tmp_path / "pol", {"episodes": 0}, "online")
    res = CliRunner().invoke(app, ["eval", "--policy", str(tmp_path / "pol"), "--trials", "2",
                                   "--shield", "0.5", "--worlds", "data/worlds/test"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "pol" / "eval-shield").is_dir()
