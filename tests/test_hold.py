"""TrainConfig.hold_max: learned holds (TempoRL). The replay's hold transitions, the hold critic's
place in training, acting, the policy file and resume, and the settings it refuses."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cranecli.learn.agents import make_agent
from cranecli.learn.config import HERConfig, profile_config, validate
from cranecli.learn.history import History
from cranecli.learn.hold import Hold, same_action
from cranecli.learn.policy import load_agent, load_policy
from cranecli.learn.replay import Episode, EpisodeReplay
from cranecli.learn.run_folder import prepare_run
from cranecli.learn.trainer import ActingAgent, run_episode
from cranecli.world.config import CraneConfig, RewardConfig
from cranecli.world.env import TowerCraneEnv
from cranecli.world.reward import is_success, reward
from cranecli.world.tasks import StoredTasks

RCFG, CRANE = RewardConfig(), CraneConfig()
GAMMA = 0.9


def make_replay(hold_max: int, seed: int = 0) -> EpisodeReplay:
    return EpisodeReplay(10_000, n_lidar=8, state_dim=6, action_dim=4, history=2, her=HERConfig(strategy="none"),
                         gamma=GAMMA, n_step=3,
                         reward_fn=lambda a, g, p, c, cost: reward(a, g, p, c, cost, RCFG, CRANE),
                         success_fn=lambda a, g: is_success(a, g, RCFG), seed=seed, hold_max=hold_max)


def episode(ops: list[int], collide_at: int | None = None) -> Episode:
    """The load moves 1 m along the trolley per step; step i's stored action is [ops[i], 0, 0.5, 0]
    and frame i's lidar encodes i."""
    T = len(ops)
    ach = np.stack([np.ones(T + 1), 10.0 + np.arange(T + 1), np.zeros(T + 1)], 1).astype(np.float32)
    lidar = np.zeros((T + 1, 8))
    lidar[:, 0] = np.arange(T + 1) / 255.0
    action = np.array([[k, 0.0, 0.5, 0.0] for k in ops], dtype=np.float32)
    collision = np.zeros(T, bool)
    if collide_at is not None:
        collision[collide_at] = True
    return Episode(lidar, np.zeros((T + 1, 6), np.float32), ach, np.array([1.0, 40.0, 0.0], np.float32),
                   action, collision, np.full(T, 0.05, np.float32))


def runs_oracle(ops: list[int], t: int, cap: int) -> int:
    n = 1
    while t + n < len(ops) and ops[t + n] == ops[t] and n < cap:
        n += 1
    return n


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 2), min_size=1, max_size=30), st.integers(1, 8))
def test_hold_runs_count_the_repeats_of_the_stored_action(ops, cap):
    rb = make_replay(cap)
    rb.add(episode(ops))
    t = np.arange(len(ops))
    got = rb.hold_runs(rb.ep_start[[0] * len(ops)], t, rb.ep_len[[0] * len(ops)])
    assert got.tolist() == [runs_oracle(ops, i, cap) for i in t]


def test_hold_transitions_sum_j_steps_and_bootstrap_after_them():
    ops = [1] * 6 + [0] * 4
    rb = make_replay(hold_max=8)
    rb.add(episode(ops))
    b = rb.sample(2048)
    t = b["obs_lidar"][:, -1, 0].astype(int)
    j = b["hold_steps"]
    nxt = b["hold_next_lidar"][:, -1, 0].astype(int)
    runs = np.array([runs_oracle(ops, i, 8) for i in t])
    assert (j >= 1).all() and (j <= runs).all() and (nxt == t + j).all()
    assert set(np.unique(j[t == 0])) == set(range(1, 7))  # every length the run holds is drawn
    r1 = 0.25 * 0.5 - 0.05  # 1 m of trolley per step, as in test_replay
    np.testing.assert_allclose(b["hold_reward"], r1 * (1 - GAMMA ** j) / (1 - GAMMA), rtol=1e-5)
    np.testing.assert_allclose(b["hold_discount"], GAMMA ** j, rtol=1e-6)


def test_a_collision_inside_a_hold_ends_it_as_terminal():
    rb = make_replay(hold_max=8)
    rb.add(episode([2] * 8, collide_at=2))
    b = rb.sample(1024)
    t = b["obs_lidar"][:, -1, 0].astype(int)
    through = (t <= 2) & (t + b["hold_steps"] > 2)
    assert through.any() and (b["hold_discount"][through] == 0).all()
    assert (b["hold_next_lidar"][through][:, -1, 0].astype(int) == 3).all()


def test_without_holds_the_batch_and_the_draws_are_the_plain_ones():
    plain, held = make_replay(1, seed=5), make_replay(4, seed=5)
    for rb in (plain, held):
        rb.add(episode([0, 0, 1, 1, 1, 2]))
    a = plain.sample(64)
    assert not any(k.startswith("hold_") for k in a)
    b = held.sample(64)
    for k in a:  # the hold transitions are drawn after the plain ones
        np.testing.assert_array_equal(a[k], b[k])


def test_the_hold_repeats_an_action_for_its_steps_then_asks_again():
    h = Hold()
    assert h.next() is None
    h.start((1, np.ones(3)), None, 3)
    assert [h.next() is not None for _ in range(3)] == [True, True, False]
    h.start((1, np.ones(3)), None, 3)
    h.stop()
    assert h.next() is None
    assert same_action((1, np.ones(3)), (1, np.ones(3))) and not same_action((1, np.ones(3)), (2, np.ones(3)))
    assert not same_action((1, np.ones(3)), (1, np.array([1, 0.5, 1])))


@pytest.fixture(scope="module")
def hold_run(tiny_set, tmp_path_factory):
    run = tmp_path_factory.mktemp("hold") / "run"
    cfg = replace(profile_config("smoke"), hold_max=4)
    tr = prepare_run(cfg, run, tiny_set / "train", tiny_set / "val", False, False, "test")
    tr.run()
    tr.close()
    return run


def test_the_trained_run_holds_its_critic_and_the_policy_file_reproduces_it(hold_run, tiny_set):
    agent, _ = load_agent(hold_run)
    assert agent.hold_q is not None and "hold_q" in agent.policy_modules()
    env = TowerCraneEnv(StoredTasks.of_set(tiny_set / "val"), action_mode="hybrid", config=agent.cfg.env)
    obs, _ = env.reset(seed=1)
    planner = load_policy(hold_run)
    planner.reset(env, obs)
    win = planner.history.window()
    action, _ = agent.act(*win, explore=False, rng=np.random.default_rng(0))
    j = agent.hold_steps(*win, action, explore=False, rng=np.random.default_rng(0))
    assert 1 <= j <= 4
    assert "held for argmax_j of the hold critic" in planner.decision
    env.close()


def _forced_hold(agent, steps: int):
    agent.hold_steps = lambda *a, **k: steps
    return agent


def test_acting_repeats_each_decision_for_the_chosen_steps(hold_run, tiny_set):
    agent, _ = load_agent(hold_run)
    agent.cfg = replace(agent.cfg, landing=False)  # no cut at the goal: every hold runs its length
    env = TowerCraneEnv(StoredTasks.of_set(tiny_set / "val"), action_mode="hybrid", config=agent.cfg.env)
    history = History(agent.cfg.net.history, agent.cfg.env.lidar.rows * agent.cfg.env.lidar.columns)
    res = run_episode(env, _forced_hold(agent, 3), history, np.random.default_rng(0), seed=4, explore=False)
    acts = res.episode.action
    assert res.decisions == -(-res.steps // 3)
    for start in range(0, len(acts), 3):
        assert (acts[start:start + 3] == acts[start]).all()
    env.close()


def test_the_planner_holds_as_training_does_and_a_shield_breaks_a_hold(hold_run, tiny_set, monkeypatch):
    planner = load_policy(hold_run, landing=False)
    _forced_hold(planner.agent, 3)
    calls = []
    decide = planner.decide
    monkeypatch.setattr(planner, "decide", lambda *w: calls.append(1) or decide(*w))
    env = TowerCraneEnv(StoredTasks.of_set(tiny_set / "val"), action_mode="hybrid", config=planner.agent.cfg.env)
    obs, _ = env.reset(seed=2)
    planner.reset(env, obs)
    for _ in range(6):
        obs, *_ = env.step(planner.act(obs))
    assert len(calls) == 2

    shielded = load_policy(hold_run, landing=False, shield_margin=0.5)
    _forced_hold(shielded.agent, 3)
    monkeypatch.setattr(shielded, "_clear", lambda *a: False)  # the scan predicts every held move unsafe
    calls.clear()
    decide2 = shielded.decide
    monkeypatch.setattr(shielded, "decide", lambda *w: calls.append(1) or decide2(*w))
    obs, _ = env.reset(seed=2)
    shielded.reset(env, obs)
    for _ in range(6):
        obs, *_ = env.step(shielded.act(obs))
    assert len(calls) == 6
    env.close()


def test_the_driver_decides_every_step_without_holds(tiny_set):
    cfg = profile_config("smoke")
    agent = make_agent(cfg)
    env = TowerCraneEnv(StoredTasks.of_set(tiny_set / "val"), action_mode="hybrid", config=cfg.env)
    history = History(cfg.net.history, cfg.env.lidar.rows * cfg.env.lidar.columns)
    res = run_episode(env, agent, history, np.random.default_rng(0), seed=4, explore=True, epsilon=0.3)
    assert res.decisions == res.steps
    assert isinstance(ActingAgent(agent, history, np.random.default_rng(0), True).hold, Hold)
    env.close()


def _weights(agent):
    return {f"{n}.{k}": v.clone() for n, m in agent.modules().items() for k, v in m.state_dict().items()}


def test_a_resumed_hold_run_ends_with_the_same_weights(tiny_set, tmp_path):
    cfg = replace(profile_config("smoke"), hold_max=3)
    full = prepare_run(cfg, tmp_path / "a", tiny_set / "train", tiny_set / "val", False, False, "test")
    full.run()
    want = _weights(full.agent)
    full.close()
    part = prepare_run(cfg, tmp_path / "b", tiny_set / "train", tiny_set / "val", False, False, "test")
    part.run(stop_after_episodes=4)
    part.close()
    resumed = prepare_run(cfg, tmp_path / "b", tiny_set / "train", tiny_set / "val", True, False, "test")
    resumed.run()
    got = _weights(resumed.agent)
    resumed.close()
    assert "hold_q.net.0.weight" in want and want.keys() == got.keys()
    for k in want:
        torch.testing.assert_close(got[k], want[k], rtol=0, atol=0, msg=k)


def test_the_hold_critic_fits_its_targets(tiny_set):
    """Updates on one batch of real episodes bring the hold critic's loss down (the other networks
    step too, so its targets move a little)."""
    cfg = replace(profile_config("smoke"), hold_max=4)
    agent = make_agent(cfg)
    env = TowerCraneEnv(StoredTasks.of_set(tiny_set / "train"), action_mode="hybrid", config=cfg.env)
    history = History(cfg.net.history, cfg.env.lidar.rows * cfg.env.lidar.columns)
    rb = EpisodeReplay(5_000, cfg.env.lidar.rows * cfg.env.lidar.columns, cfg.env.state_dim, 4, cfg.net.history,
                       cfg.her, cfg.gamma, cfg.n_step,
                       reward_fn=lambda a, g, p, c, cost: reward(a, g, p, c, cost, cfg.env.reward, cfg.env.crane),
                       success_fn=lambda a, g: is_success(a, g, cfg.env.reward), seed=0, hold_max=4)
    rng = np.random.default_rng(0)
    for s in range(3):
        rb.add(run_episode(env, agent, history, rng, seed=s, explore=True, epsilon=1.0).episode)
    env.close()
    batch = rb.sample(64)
    assert batch["hold_steps"].max() > 1  # the exploring holds are in the episodes
    losses = [agent.update(batch)["hold_loss"] for _ in range(150)]
    assert np.mean(losses[-10:]) < 0.2 * np.mean(losses[:10])
    assert agent.hold_q_t is not None and "hold" in agent.optimizers()


@pytest.mark.parametrize("changes, words", [
    ({"algo": "td3", "landing": False}, "hold_max above 1 (learned holds) is for hybrid-td3"),
    ({"policy_members": 2}, "do not go together"),
    ({"hold_max": 0}, "hold_max must lie in [1, 64]"),
])
def test_hold_settings_it_cannot_honour_are_refused(changes, words):
    cfg = replace(profile_config("smoke"), hold_max=changes.pop("hold_max", 3), **changes)
    with pytest.raises(ValueError, match=words.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")
                       .replace("]", r"\]")):
        validate(cfg)


def test_a_plain_run_has_no_hold_critic():
    agent = make_agent(profile_config("smoke"))
    assert agent.hold_q is None and "hold_q" not in agent.modules()
    assert agent.hold_steps(None, None, None, None, (0, np.ones(3)), explore=True, rng=np.random.default_rng(0)) == 1
