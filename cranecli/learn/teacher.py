"""The lidar shield as a teacher while training (TeacherConfig, beyond the paper).

Behind the shield the learned policies solve far more lifts than without it (README, Table 1b):
what the shield predicts from the scan is there for the policy to use, but the policy alone does not
use it. The teacher hands that knowledge to the critic. Each training action is checked against the
current scan; one predicted to bring the load within safety_distance + margin is refused: the
shield's choice among the agent's candidates is executed instead, and the refused action is kept
with the episode, which the replay stores as a collision at that step (learn/replay.py). The episode
goes on, so the lift's later part is still explored, and the critic learns that the refused action
ends the lift as a collision would.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..world.config import EnvConfig
from ..world.safety import LidarShield


class ShieldTeacher:
    def __init__(self, env: EnvConfig, margin: float):
        self.shield = LidarShield(env, margin)
        self.scan_shape = (env.lidar.rows, env.lidar.columns)
        self.max_range = env.lidar.max_range

    def check(self, agent, window: tuple[np.ndarray, ...], action: Any) -> Any | None:
        """The action to execute instead of `action`, or None when `action` is predicted clear."""
        lidar, state, achieved, goal = window
        scan = lidar[-1].reshape(self.scan_shape) * self.max_range
        joints = achieved[-1]
        clear = self.shield.clearances(scan, joints, agent.action_mode, [action])[0]
        if clear >= self.shield.required:
            return None
        actions, scores, tiers = agent.candidates(lidar, state, achieved, goal)
        pick, _ = self.shield.choose(scan, joints, agent.action_mode, actions, scores, tiers)
        return actions[pick]
