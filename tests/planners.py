"""Scripted planners shared by the evaluation and comparison tests."""

from __future__ import annotations

import numpy as np


class GreedyPlanner:
    """Moves the joint farthest from the goal (in max steps) toward it, one operation per step."""

    name = "greedy"
    action_mode = "hybrid"
    config = {"kind": "greedy"}

    def reset(self, env, obs) -> None:
        self.max_step = np.asarray(env.crane.max_step)

    def act(self, obs):
        rem = (obs["desired_goal"].astype(np.float64) - obs["achieved_goal"]) / self.max_step
        k = int(np.argmax(np.abs(rem)))
        x = np.zeros(3, dtype=np.float32)
        x[k] = np.clip(rem[k], -1.0, 1.0)
        return k, x
