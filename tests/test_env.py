"""The Gymnasium environment: API conformance, the three action modes, reward, collisions, motion."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cranecli  # noqa: F401  (registers crane/TowerCrane-v0)
from cranecli.world.env import TowerCraneEnv
from cranecli.world.tasks import GeneratedTasks, StoredTasks
from cranecli.world.model import Task

from conftest import make_world


@pytest.mark.parametrize("mode", ["hybrid", "continuous", "discrete"])
def test_check_env_passes(mode):
    env = gym.make("crane/TowerCrane-v0", action_mode=mode)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_env_from_a_world_set(tiny_set):
    env = TowerCraneEnv(tiny_set / "test")
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert info["world_id"] in {w.world_id for w in env.worlds}
    assert any(t.task_id == info["task_id"] and t.world_id == info["world_id"] for t in env.tasks.tasks)
    env.close()


def test_gym_make_takes_one_task_source_and_names_the_old_arguments(tiny_set):
    env = gym.make("crane/TowerCrane-v0", tasks=GeneratedTasks.over(tiny_set / "train"), action_mode="discrete")
    obs, info = env.reset(seed=2)
    assert info["task_id"] == -1 and env.observation_space.contains(obs)  # a new lift, not a stored one
    env.close()
    with pytest.raises(ValueError, match="one task source, not task_mode=, world_set="):
        TowerCraneEnv(world_set=tiny_set / "train", task_mode="set")
    with pytest.raises(ValueError, match="StoredTasks"):
        TowerCraneEnv(tasks=[Task(0, 0, np.zeros(3), np.ones(3))])
    with pytest.raises(ValueError, match="every world"):
        StoredTasks([make_world([[20.0, 0.0, 3.0]], [[1.0, 1.0, 1.0]])], [])


def test_seeded_resets_are_reproducible(tiny_set):
    a, b = (TowerCraneEnv(GeneratedTasks.over(tiny_set / "train")) for _ in range(2))
    oa, _ = a.reset(seed=11)
    ob, _ = b.reset(seed=11)
    for _ in range(20):
        act = (1, np.array([0.3, -0.5, 0.8], dtype=np.float32))
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra[0]["observation"], rb[0]["observation"])
        assert ra[1] == rb[1]
    a.close()
    b.close()


def hybrid(k, x):
    v = np.zeros(3, dtype=np.float32)
    v[k] = x
    return (k, v)


def test_hybrid_moves_only_the_chosen_operation_with_speed_floor(wall_world):
    task = Task(0, 0, np.array([1.0, 10.0, 10.0]), np.array([2.0, 20.0, 12.0]))
    env = TowerCraneEnv(StoredTasks([wall_world], [task]))
    env.reset(seed=0)
    j0 = env.joints.copy()
    env.step(hybrid(1, 0.5))
    np.testing.assert_allclose(env.joints - j0, [0, 1.0, 0])  # 0.5 of the 2 m max step
    j1 = env.joints.copy()
    _, _, _, _, info = env.step(hybrid(2, 0.01))  # below the floor: moves 0.2 of max step
    np.testing.assert_allclose(env.joints - j1, [0, 0, 0.4])
    assert info["switched"]
    _, _, _, _, info = env.step(hybrid(2, -0.5))
    assert info["reversed"] and not info["switched"]
    env.close()


def test_discrete_actions_are_guos_steps(wall_world):
    task = Task(0, 0, np.array([1.0, 10.0, 10.0]), np.array([2.0, 20.0, 12.0]))
    env = TowerCraneEnv(StoredTasks([wall_world], [task]), action_mode="discrete")
    env.reset(seed=0)
    j0 = env.joints.copy()
    env.step(6)  # +slew and +trolley together
    np.testing.assert_allclose(env.joints - j0, [np.radians(1.0), 1.0, 0.0])
    env.close()


def test_load_driven_into_a_box_is_a_collision_at_half_a_metre(wall_world):
    # Load at theta = 0 (on +x), r = 10, h = 0: the wall's face is at x = 19; the load's at r + 1.
    task = Task(0, 0, np.array([0.0, 10.0, 0.0]), np.array([0.0, 10.0, 20.0]))
    world = make_world([[20.0, 0.0, 3.0]], [[1.0, 8.0, 3.0]])
    env = TowerCraneEnv(StoredTasks([world], [task]))
    env.reset(seed=0)
    clearances, outcome, steps = [], None, 0
    for steps in range(1, 20):
        _, r, term, trunc, info = env.step(hybrid(1, 0.25))  # +0.5 m per step toward the wall
        clearances.append(info["clearance"])
        if term:
            outcome = info["outcome"]
            break
    env.close()
    assert outcome == "collision" and r == -env.cfg.reward.collision_penalty
    assert clearances[-1] < 0.5 <= clearances[-2]
    # Analytic: load face at 11 + 0.5 n; wall face at 19 -> clearance 8 - 0.5 n < 0.5 first at n = 16.
    assert steps == 16


def test_lidar_sees_a_passing_truck(wall_world):
    # Load hovering at x = 10, y = 10 region; the truck drives along y through x = 10.
    task = Task(0, 0, np.array([np.pi / 4, 14.0, 6.0]), np.array([np.pi / 2, 20.0, 6.0]))
    env = TowerCraneEnv(StoredTasks([wall_world], [task]))
    obs, _ = env.reset(seed=0, options={"phases": [0.0, 0.0]})
    scans = [obs["observation"][: env.n_lidar].copy()]
    for _ in range(10):
        obs, *_ = env.step(hybrid(2, 0.2))  # hover: hoist up slowly
        scans.append(obs["observation"][: env.n_lidar].copy())
    env.close()
    diffs = [np.abs(a - b).max() for a, b in zip(scans, scans[1:])]
    assert max(diffs) > 0.05  # the truck changed what the lidar sees


def test_compute_reward_is_vectorised_and_equals_step_reward(tiny_set):
    env = TowerCraneEnv(GeneratedTasks.over(tiny_set / "train"))
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    ags, gs, infos, rewards = [], [], [], []
    for _ in range(40):
        k = int(rng.integers(3))
        obs, r, term, trunc, info = env.step((k, rng.uniform(-1, 1, 3).astype(np.float32)))
        ags.append(obs["achieved_goal"])
        gs.append(obs["desired_goal"])
        infos.append(info)
        rewards.append(r)
        if term or trunc:
            break
    batch_list = env.compute_reward(np.array(ags), np.array(gs), infos)
    batch_dict = env.compute_reward(np.array(ags), np.array(gs), {
        k: np.array([i[k] for i in infos]) for k in ("prev_achieved_goal", "collision", "shaping_cost")})
    np.testing.assert_allclose(batch_list, rewards, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(batch_dict, rewards, rtol=1e-6, atol=1e-6)
    # Relabelling with the achieved goal as the goal: a success bonus unless it was a collision.
    relabel = env.compute_reward(np.array(ags), np.array(ags), infos)
    coll = np.array([i["collision"] for i in infos])
    assert np.all(relabel[~coll] == env.cfg.reward.goal_bonus)
    env.close()


def test_timeout_is_truncation_not_termination(wall_world):
    task = Task(0, 0, np.array([2.5, 10.0, 10.0]), np.array([2.5, 30.0, 10.0]))
    env = TowerCraneEnv(StoredTasks([wall_world], [task]))
    env.reset(seed=0)
    for t in range(150):
        _, _, term, trunc, info = env.step(hybrid(2, 1.0 if t % 2 else -1.0))  # up/down, never arrives
        assert not term
    assert trunc and info["outcome"] == "timeout"
    env.close()


def test_bad_action_mode_is_a_clear_error():
    with pytest.raises(ValueError, match="action_mode"):
        TowerCraneEnv(action_mode="teleport")
