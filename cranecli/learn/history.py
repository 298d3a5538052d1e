"""The short history of observations the LSTM sees, kept while acting.

At reset the window is filled with the first observation repeated, exactly as the replay pads the
start of an episode, so acting and learning see the same inputs.
"""

from __future__ import annotations

import numpy as np

from .replay import dequantise, quantise


class History:
    def __init__(self, length: int, n_lidar: int):
        self.length, self.n_lidar = length, n_lidar

    def reset(self, obs: dict) -> None:
        lid, st = self._split(obs)
        self.lidar = np.repeat(lid[None], self.length, axis=0)
        self.state = np.repeat(st[None], self.length, axis=0)
        self.achieved = np.repeat(np.asarray(obs["achieved_goal"], np.float32)[None], self.length, axis=0)
        self.goal = np.asarray(obs["desired_goal"], np.float32)

    def push(self, obs: dict) -> None:
        lid, st = self._split(obs)
        self.lidar = np.concatenate([self.lidar[1:], lid[None]])
        self.state = np.concatenate([self.state[1:], st[None]])
        self.achieved = np.concatenate([self.achieved[1:], np.asarray(obs["achieved_goal"], np.float32)[None]])
        self.goal = np.asarray(obs["desired_goal"], np.float32)

    def _split(self, obs: dict) -> tuple[np.ndarray, np.ndarray]:
        v = np.asarray(obs["observation"], dtype=np.float32)
        return self.scan(obs), v[self.n_lidar:]

    def scan(self, obs: dict) -> np.ndarray:
        """The observation's lidar as the window holds it (normalised ranges)."""
        v = np.asarray(obs["observation"][: self.n_lidar], dtype=np.float32)
        # The replay stores scans as uint8: act on the same quantised values.
        return dequantise(quantise(v))

    def window(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.lidar, self.state, self.achieved, self.goal


class ActionHold:
    """A decision repeated over `steps` env steps (TrainConfig.hold_steps), as the acting loop
    and a saved policy both keep it: `due` says whether this step takes a new decision, `start`
    records one, `repeat` gives the held one for one more step."""

    def __init__(self, steps: int):
        if steps < 1:
            raise ValueError(f"hold steps must be >= 1, got {steps}")
        self.steps = steps
        self.reset()

    def reset(self) -> None:
        self.action, self.left = None, 0

    def due(self) -> bool:
        return self.left == 0

    def start(self, action):
        self.action, self.left = action, self.steps - 1
        return action

    def repeat(self):
        self.left -= 1
        return self.action
