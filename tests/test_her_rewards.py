"""Relabelled rewards equal the env's true step reward, or compute_reward raises one clear error.

The oracle is the env itself: the dynamics do not depend on the goal, so replaying an episode's
actions from the same start with another goal gives the reward the env really pays for each step
toward that goal. compute_reward on the first episode's infos with that goal must match it, for every
input convention (one info, a list of infos, a dict of arrays, batched and unbatched goals), and
through Stable-Baselines3's HerReplayBuffer.
"""

from __future__ import annotations

import numpy as np
import pytest

from cranecli.world.env import TowerCraneEnv
from cranecli.world.tasks import GeneratedTasks

RESET = dict(seed=5, options={"world_id": 0, "task_id": 0, "phases": np.linspace(0, 1, 18)})


def run_episode(env: TowerCraneEnv, actions: np.ndarray, goal: np.ndarray | None = None):
    """Reset to RESET (optionally with another goal), step the actions; per step (ag, info, reward)."""
    env.reset(**RESET)
    if goal is not None:
        env.goal = np.asarray(goal, dtype=np.float64).copy()
    steps = []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        steps.append((obs["achieved_goal"].copy(), info, r))
        if info["collision"] or trunc:
            break
    return steps


@pytest.fixture(scope="module")
def episode(tiny_set):
    env = TowerCraneEnv(tiny_set / "train", action_mode="continuous")
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (40, 3)).astype(np.float32)
    steps = run_episode(env, actions)
    ags = np.array([s[0] for s in steps])
    # Goals to relabel with: achieved positions of this episode (HER's choice) and far-off ones.
    goals = np.concatenate([ags[[3, len(ags) // 2, -1]], ags[[0, 5]] + np.array([0.4, 7.0, -3.0])])
    oracle = {i: [s[2] for s in run_episode(env, actions[: len(steps)], g)] for i, g in enumerate(goals)}
    yield env, actions[: len(steps)], steps, goals, oracle
    env.close()


def test_relabelled_rewards_equal_the_replayed_env_rewards(episode):
    env, _, steps, goals, oracle = episode
    ags = np.array([s[0] for s in steps])
    infos = [s[1] for s in steps]
    as_arrays = {k: np.array([i[k] for i in infos]) for k in ("prev_achieved_goal", "collision", "shaping_cost")}
    for i, g in enumerate(goals):
        truth = np.array(oracle[i])
        n = len(truth)  # a goal reached early ends its replay there
        gs = np.repeat(g[None], n, axis=0)
        np.testing.assert_allclose(env.compute_reward(ags[:n], gs, infos[:n]), truth, atol=1e-5)
        np.testing.assert_allclose(env.compute_reward(ags[:n], gs, {k: v[:n] for k, v in as_arrays.items()}),
                                   truth, atol=1e-5)
        np.testing.assert_allclose(env.compute_reward(ags[:n], gs, np.array(infos[:n], dtype=object)),
                                   truth, atol=1e-5)  # SB3 passes an object array of dicts
        for t in (0, n - 1):  # one step: a single info, or a one-element list, unbatched goals
            assert float(env.compute_reward(ags[t], g, infos[t])) == pytest.approx(truth[t], abs=1e-5)
            one = env.compute_reward(ags[t], g, [infos[t]])
            assert np.ndim(one) == 0 and float(one) == pytest.approx(truth[t], abs=1e-5)
    # The oracle is not trivial: relabelling changed rewards, and some relabelled goal was reached.
    assert any(not np.allclose(oracle[i][: len(oracle[0])], [s[2] for s in steps][: len(oracle[0])])
               for i in oracle)
    assert any(env.cfg.reward.goal_bonus in oracle[i] for i in oracle)


@pytest.mark.parametrize("bad_info", [
    [{}], {}, [{"collision": False, "shaping_cost": 0.1}], {"prev_achieved_goal": np.zeros(3)},
])
def test_missing_info_fields_raise_naming_the_fix(episode, bad_info):
    env, _, steps, _, _ = episode
    ag = steps[0][0]
    with pytest.raises(ValueError, match="copy_info_dict=True"):
        env.compute_reward(ag, ag, bad_info)


def test_info_count_must_match_the_goals(episode):
    env, _, steps, _, _ = episode
    ags = np.array([s[0] for s in steps[:3]])
    with pytest.raises(ValueError, match="3 goal"):
        env.compute_reward(ags, ags, [s[1] for s in steps[:2]])


# --------------------------------------------------------------------------- Stable-Baselines3

sb3 = pytest.importorskip("stable_baselines3")


def her_buffer(env: TowerCraneEnv, copy_info_dict: bool):
    from stable_baselines3 import HerReplayBuffer
    from stable_baselines3.common.vec_env import DummyVecEnv

    return HerReplayBuffer(1_000, env.observation_space, env.action_space, env=DummyVecEnv([lambda: env]),
                           n_sampled_goal=4, goal_selection_strategy="future",
                           copy_info_dict=copy_info_dict)


def fill(buffer, env: TowerCraneEnv, actions: np.ndarray) -> None:
    """One episode into the buffer, as SB3's off-policy loop stores it (batch of one env)."""
    obs, _ = env.reset(**RESET)
    for t, a in enumerate(actions):
        nxt, r, term, trunc, info = env.step(a)
        done = term or trunc or t == len(actions) - 1
        info = dict(info, **({"TimeLimit.truncated": not term} if done else {}))
        buffer.add({k: v[None] for k, v in obs.items()}, {k: v[None] for k, v in nxt.items()},
                   a[None], np.array([r]), np.array([done]), [info])
        obs = nxt
        if done:
            break


def test_sb3_her_buffer_rewards_are_the_env_rewards(episode):
    env, actions, steps, _, _ = episode
    buffer = her_buffer(env, copy_info_dict=True)
    fill(buffer, env, actions)
    batch = buffer.sample(48)
    ags = np.array([s[0] for s in steps])
    checked = 0
    for j in range(48):
        nxt_ag = batch.next_observations["achieved_goal"][j].numpy()
        t = int(np.flatnonzero(np.all(np.isclose(ags, nxt_ag, atol=1e-6), axis=1))[0])
        goal = batch.observations["desired_goal"][j].numpy().astype(np.float64)
        truth = run_episode(env, actions[: t + 1], goal)
        if len(truth) == t + 1:  # the replay toward this goal reached step t (not ended earlier)
            assert float(batch.rewards[j]) == pytest.approx(truth[t][2], abs=1e-4)
            checked += 1
    assert checked >= 24


def replay_terminated(env: TowerCraneEnv, actions: np.ndarray, goal: np.ndarray) -> list[bool]:
    """The env's own `terminated` flag at each step of the episode replayed toward `goal`."""
    env.reset(**RESET)
    env.goal = np.asarray(goal, dtype=np.float64).copy()
    flags = []
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        flags.append(bool(term))
        if term or trunc:
            break
    return flags


def sampled_dones_and_truth(buffer, env: TowerCraneEnv, actions: np.ndarray, steps) -> list[tuple[bool, bool]]:
    """(the buffer's done, the env's terminated) for each sampled transition the replay reaches."""
    np.random.seed(3)  # SB3 samples with the global numpy generator
    batch = buffer.sample(128)
    ags = np.array([s[0] for s in steps])
    pairs = []
    for j in range(128):
        nxt_ag = batch.next_observations["achieved_goal"][j].numpy()
        t = int(np.flatnonzero(np.all(np.isclose(ags, nxt_ag, atol=1e-6), axis=1))[0])
        flags = replay_terminated(env, actions[: t + 1], batch.observations["desired_goal"][j].numpy())
        if len(flags) == t + 1:  # the replay toward this goal reached step t
            pairs.append((bool(batch.dones[j]), flags[t]))
    return pairs


def test_sb3_her_buffer_bootstraps_past_a_reached_relabelled_goal(episode):
    """SB3 keeps the stored done when it relabels: a transition that reaches its new goal, where the
    env terminates, is not ended (if SB3 changes this, examples' goal-ending buffer can go)."""
    env, actions, steps, _, _ = episode
    buffer = her_buffer(env, copy_info_dict=True)
    fill(buffer, env, actions)
    pairs = sampled_dones_and_truth(buffer, env, actions, steps)
    assert any(truth and not done for done, truth in pairs)


def test_goal_ending_her_buffer_dones_are_the_env_terminations(episode):
    """examples/sb3_td3.py's buffer: every sampled done is the env's own terminated flag."""
    from examples.sb3_td3 import goal_ending_her_buffer
    from stable_baselines3.common.vec_env import DummyVecEnv

    env, actions, steps, _, _ = episode
    buffer = goal_ending_her_buffer()(1_000, env.observation_space, env.action_space,
                                      env=DummyVecEnv([lambda: env]), n_sampled_goal=4,
                                      goal_selection_strategy="future", copy_info_dict=True)
    fill(buffer, env, actions)
    pairs = sampled_dones_and_truth(buffer, env, actions, steps)
    assert len(pairs) >= 64 and sum(truth for _, truth in pairs) >= 3
    assert [done for done, _ in pairs] == [truth for _, truth in pairs]


def test_sb3_her_buffer_without_infos_raises_the_fix(episode):
    env, actions, _, _, _ = episode
    buffer = her_buffer(env, copy_info_dict=False)
    fill(buffer, env, actions)
    with pytest.raises(ValueError, match="copy_info_dict=True"):
        buffer.sample(48)


def test_normalised_goals_keep_the_env_reward(tiny_set):
    from cranecli.world.wrappers import NormalisedGoals

    env = NormalisedGoals(TowerCraneEnv(GeneratedTasks.over(tiny_set / "train"), action_mode="continuous"))
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    rng = np.random.default_rng(1)
    ags, infos, rewards = [], [], []
    for _ in range(20):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        assert 0.0 <= obs["achieved_goal"].min() and obs["achieved_goal"].max() <= 1.0
        ags.append(obs["achieved_goal"])
        infos.append(info)
        rewards.append(r)
        if term or trunc:
            break
    goal = np.repeat(obs["desired_goal"][None], len(ags), axis=0)
    np.testing.assert_allclose(env.compute_reward(np.array(ags), goal, infos), rewards, atol=1e-4)
    raw = env.unwrapped.compute_reward(env.unscale(np.array(ags)), env.unscale(np.array(ags)), infos)
    np.testing.assert_allclose(env.compute_reward(np.array(ags), np.array(ags), infos), raw)
    env.close()
