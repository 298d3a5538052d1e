"""The reward, in one place: the paper's three conditions, split into goal-dependent and -independent parts.

    reached goal (load within goal_tolerance metres)  -> +goal_bonus
    collision (clearance below the safety distance)  -> -collision_penalty
    otherwise -> progress toward the goal - shaping_cost

progress = progress_weight * (distance before - distance after), with distance measured in joint
space in units of each operation's max step (|d theta| / 3 deg + |d r| / 2 m + |d h| / 2 m): every
operation counts alike, so the planner gains as much by hoisting as by slewing.
shaping_cost (goal-independent, stored per step so HER relabelling recomputes only the rest) =
energy_weight * metres moved + time_cost + switch_penalty * switched + reverse_penalty * reversed
+ stall_penalty * stalled.

Everything is vectorised over a leading batch dimension: HER relabels a whole minibatch in one call.
"""

from __future__ import annotations

import numpy as np

from .config import CraneConfig, RewardConfig
from .kinematics import joints_to_cartesian


def joint_distance(a: np.ndarray, b: np.ndarray, crane: CraneConfig) -> np.ndarray:
    """(...,) goal distance in max steps (L1 over the three operations)."""
    return np.sum(np.abs(np.asarray(a) - np.asarray(b)) / np.asarray(crane.max_step), axis=-1)


def cartesian_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(...,) load-to-goal distance in metres."""
    return np.linalg.norm(joints_to_cartesian(a) - joints_to_cartesian(b), axis=-1)


def is_success(achieved: np.ndarray, desired: np.ndarray, cfg: RewardConfig) -> np.ndarray:
    return cartesian_distance(achieved, desired) <= cfg.goal_tolerance


def shaping_cost(energy, switched, reversed_, stalled, cfg: RewardConfig) -> np.ndarray:
    """The goal-independent part of the 'otherwise' branch (a cost, subtracted)."""
    return (cfg.energy_weight * np.asarray(energy, dtype=np.float64) + cfg.time_cost
            + cfg.switch_penalty * np.asarray(switched, dtype=np.float64)
            + cfg.reverse_penalty * np.asarray(reversed_, dtype=np.float64)
            + cfg.stall_penalty * np.asarray(stalled, dtype=np.float64))


def reward(achieved: np.ndarray, desired: np.ndarray, prev_achieved: np.ndarray,
           collision: np.ndarray, cost: np.ndarray, cfg: RewardConfig,
           crane: CraneConfig) -> np.ndarray:
    """The three-condition reward for a batch (or one step)."""
    success = is_success(achieved, desired, cfg)
    progress = cfg.progress_weight * (joint_distance(prev_achieved, desired, crane)
                                      - joint_distance(achieved, desired, crane))
    shaped = progress - np.asarray(cost, dtype=np.float64)
    out = np.where(success, cfg.goal_bonus, shaped)
    return np.where(np.asarray(collision, dtype=bool), -cfg.collision_penalty, out)
