"""Gymnasium wrappers for using the env with other libraries.

`NormalisedGoals`: the goal env's achieved and desired goals are joint positions in radians and
metres (up to 45), beside 2,048 lidar values in [0, 1]. A library's default MLP that takes them as
they are sees inputs 45x larger than the rest, which drove Stable-Baselines3's TD3 actor into tanh
saturation within ~150 updates (examples/README.md). The wrapper maps both goals to [0, 1] over the
joint ranges and maps them back inside `compute_reward`, so HER relabelling with the wrapper's goals
gives exactly the env's reward.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

GOAL_KEYS = ("achieved_goal", "desired_goal")


class NormalisedGoals(gym.Wrapper):
    def __init__(self, env: gym.Env):
        super().__init__(env)
        crane = env.unwrapped.crane
        self._low = np.asarray(crane.low, dtype=np.float64)
        self._span = np.asarray(crane.high, dtype=np.float64) - self._low
        spaces = dict(env.observation_space.spaces)
        for k in GOAL_KEYS:
            spaces[k] = gym.spaces.Box(0.0, 1.0, shape=spaces[k].shape, dtype=np.float32)
        self.observation_space = gym.spaces.Dict(spaces)

    def scale(self, joints: np.ndarray) -> np.ndarray:
        return ((np.asarray(joints, dtype=np.float64) - self._low) / self._span).astype(np.float32)

    def unscale(self, goal: np.ndarray) -> np.ndarray:
        return np.asarray(goal, dtype=np.float64) * self._span + self._low

    def _obs(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {**obs, **{k: self.scale(obs[k]) for k in GOAL_KEYS}}

    def reset(self, **kwargs) -> tuple[dict, dict]:
        obs, info = self.env.reset(**kwargs)
        return self._obs(obs), info

    def step(self, action) -> tuple[dict, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._obs(obs), reward, terminated, truncated, info

    # The goal-env API on the wrapper's goals (infos carry the env's own joint positions).
    def compute_reward(self, achieved_goal, desired_goal, info) -> Any:
        return self.env.unwrapped.compute_reward(self.unscale(achieved_goal), self.unscale(desired_goal), info)

    def compute_terminated(self, achieved_goal, desired_goal, info) -> Any:
        return self.env.unwrapped.compute_terminated(self.unscale(achieved_goal), self.unscale(desired_goal), info)

    def compute_truncated(self, achieved_goal, desired_goal, info) -> Any:
        return self.env.unwrapped.compute_truncated(self.unscale(achieved_goal), self.unscale(desired_goal), info)
