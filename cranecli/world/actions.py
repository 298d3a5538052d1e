"""The action encoding, one place for the env, the agents and the lidar shield.

Three action modes over one crane:
  hybrid      Tuple(Discrete(3), Box(-1, 1, (3,))): operation k and the three speeds; only x[k] moves,
              at least speed_floor of its max step (sign kept).
  continuous  Box(-1, 1, (3,)): all three operations move at once; an axis below moving_threshold of
              its max step does not count as moving.
  discrete    Discrete(10): Guo et al.'s +-1 deg slew, +-1 m trolley, +-1 m hoist and the four
              trolley+slew combinations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from .config import EnvConfig

ACTION_MODES = ("hybrid", "continuous", "discrete")
OPERATIONS = ("slew", "trolley", "hoist")
# Guo et al.'s 10 actions as multiples of the discrete step (slew, trolley, hoist).
DISCRETE_ACTIONS = np.array([
    [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
    [1, 1, 0], [1, -1, 0], [-1, 1, 0], [-1, -1, 0],
], dtype=np.float64)


def check_mode(action_mode: str) -> str:
    if action_mode not in ACTION_MODES:
        raise ValueError(f"action_mode must be one of {ACTION_MODES}, not {action_mode!r}")
    return action_mode


def action_space(action_mode: str) -> spaces.Space:
    """The Gymnasium space of an action mode."""
    if check_mode(action_mode) == "hybrid":
        return spaces.Tuple((spaces.Discrete(3), spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)))
    if action_mode == "continuous":
        return spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
    return spaces.Discrete(len(DISCRETE_ACTIONS))


@dataclass(frozen=True)
class Command:
    """What an action asks of the crane: joint deltas, which operations move and their signs, and the
    operation index (the hybrid k, the discrete action's index, -1 for continuous)."""

    delta: np.ndarray
    moving: np.ndarray
    signs: np.ndarray
    operation: int


def command(action_mode: str, action: Any, cfg: EnvConfig) -> Command:
    """The command of an action: a pure function of the action, so that what judges a move before
    it is made (the lidar shield, world/safety.py) reads it exactly as the env executes it."""
    max_step = np.asarray(cfg.crane.max_step)
    if action_mode == "hybrid":
        k, x = int(action[0]), np.clip(np.asarray(action[1], dtype=np.float64), -1.0, 1.0)
        sign = 1.0 if x[k] >= 0 else -1.0
        delta, moving, signs = np.zeros(3), np.zeros(3, dtype=bool), np.zeros(3)
        delta[k] = sign * max(abs(x[k]), cfg.speed_floor) * max_step[k]
        moving[k], signs[k] = True, sign
        return Command(delta, moving, signs, k)
    if action_mode == "continuous":
        x = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        moving = np.abs(x) > cfg.moving_threshold
        return Command(x * max_step, moving, np.sign(x) * moving, -1)
    unit = DISCRETE_ACTIONS[int(action)]
    return Command(unit * np.asarray(cfg.crane.discrete_step), unit != 0, unit, int(action))


def land(action_mode: str, action: Any, joints: np.ndarray, goal: np.ndarray, cfg: EnvConfig) -> Any:
    """The action with each move toward the goal cut to end at the goal's coordinate of its joint.

    A speed policy that drives at full speed (the learned ones put most of their speeds at +-1) steps
    past a goal it must meet within RewardConfig.goal_tolerance and back again; cutting the move where
    it would pass the goal's coordinate lands it instead. Only the length of a move toward the goal
    changes: its operation and sign stay, moves away from the goal and discrete actions are returned
    as given. A hybrid move still covers at least speed_floor of its max step (command()), so a cut
    below the floor ends up to that much past the goal's coordinate; its speed is kept at the floor
    (never 0, whose sign command() would read as +).
    """
    if check_mode(action_mode) == "discrete":
        return action
    max_step = np.asarray(cfg.crane.max_step, dtype=np.float64)
    left = np.asarray(goal, dtype=np.float64) - np.asarray(joints, dtype=np.float64)
    if action_mode == "hybrid":
        k, x = int(action[0]), np.array(action[1], dtype=np.float32)
        least = max(cfg.speed_floor, float(np.finfo(np.float32).tiny))
        x[k] = _landed(float(x[k]), float(left[k]), float(max_step[k]), least)
        return (k, x)
    x = np.array(action, dtype=np.float32)
    for i in range(3):
        x[i] = _landed(float(x[i]), float(left[i]), float(max_step[i]), 0.0)
    return x


def _landed(speed: float, left: float, max_step: float, least: float) -> float:
    """One joint's speed (a fraction of its max step) cut so that the move ends at `left` from here,
    but not below `least`."""
    if speed * left > 0 and min(abs(speed), 1.0) * max_step > abs(left):  # command() clips to +-1
        return math.copysign(min(max(abs(left) / max_step, least), abs(speed)), speed)
    return speed
