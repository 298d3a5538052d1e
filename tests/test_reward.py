"""The reward's three conditions and its goal-independent part, against hand-computed values."""

from __future__ import annotations

import math

import numpy as np

from cranecli.world.config import CraneConfig, RewardConfig
from cranecli.world.reward import is_success, reward, shaping_cost

CRANE, CFG = CraneConfig(), RewardConfig()


def test_progress_branch_in_max_steps():
    prev = np.array([1.0, 10.0, 5.0])
    now = np.array([1.0, 12.0, 5.0])  # one max trolley step toward the goal
    goal = np.array([1.0, 30.0, 5.0])
    r = reward(now, goal, prev, False, 0.05, CFG, CRANE)
    assert math.isclose(float(r), 0.25 * 1.0 - 0.05)


def test_goal_and_collision_conditions():
    g = np.array([1.0, 20.0, 3.0])
    near = g + np.array([0.0, 0.9, 0.0])  # 0.9 m away: inside the 1 m tolerance
    assert is_success(near, g, CFG)
    assert float(reward(near, g, g, False, 0.3, CFG, CRANE)) == CFG.goal_bonus
    assert float(reward(near, g, g, True, 0.3, CFG, CRANE)) == -CFG.collision_penalty  # collision wins


def test_shaping_cost_terms():
    c = shaping_cost(energy=2.0, switched=True, reversed_=False, stalled=False, cfg=CFG)
    assert math.isclose(float(c), 0.01 * 2.0 + 0.05 + 0.2)
    other = shaping_cost(2.0, False, True, True, CFG)
    assert math.isclose(float(other), 0.01 * 2.0 + 0.05 + 0.3 + 0.1)


def test_reward_is_vectorised():
    rng = np.random.default_rng(0)
    a, g, p = (rng.uniform([0, 0, 0], [3, 40, 45], (64, 3)) for _ in range(3))
    coll = rng.random(64) < 0.2
    cost = rng.random(64)
    batch = reward(a, g, p, coll, cost, CFG, CRANE)
    one = [float(reward(a[i], g[i], p[i], coll[i], cost[i], CFG, CRANE)) for i in range(64)]
    np.testing.assert_allclose(batch, one)
