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
        # The replay stores scans as uint8: act on the same quantised values.
        return dequantise(quantise(v[: self.n_lidar])), v[self.n_lidar:]

    def window(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.lidar, self.state, self.achieved, self.goal
