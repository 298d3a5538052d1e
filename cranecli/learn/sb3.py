"""A Stable-Baselines3 features extractor that reads crane's goal-env observation as crane's agents do.

SB3's default for a Dict observation flattens it into one MLP input: 2,048 lidar returns beside 6
state features and two 3-vectors of goals. Its TD3 then learned a constant action on crane (0 of 600
trials, examples/README.md). This extractor gives the SB3 networks what crane's own agents see: the
lidar through crane's conv trunk (networks.LidarTrunk, circular in azimuth), the state features, and
the goal relative to the load (networks.goal_features: direction, offsets at several step scales,
Cartesian offset). The features are computed inside the network from `achieved_goal` and
`desired_goal`, so they stay right when HER replaces the desired goal in the replay.

The goals arrive as `wrappers.NormalisedGoals` gives them (in [0, 1] over the joint ranges); the
extractor maps them back with the env's ranges, which `extractor_kwargs(env)` reads off the env.

Import this module only with Stable-Baselines3 installed (a dev extra of crane).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from .config import NetConfig
from .networks import STATE_DIM, LidarTrunk, goal_feature_dim, goal_features, init_orthogonal


def extractor_kwargs(env: gym.Env, goal_scales: tuple[float, ...] = NetConfig.goal_scales) -> dict:
    """What CraneFeatures needs to know of the env (plain lists: SB3 saves them with the policy)."""
    base = env.unwrapped
    crane, lidar = base.crane, base.cfg.lidar
    return {"low": [float(v) for v in crane.low], "high": [float(v) for v in crane.high],
            "max_step": [float(v) for v in crane.max_step],
            "rows": int(lidar.rows), "cols": int(lidar.columns), "goal_scales": [float(s) for s in goal_scales]}


class CraneFeatures(BaseFeaturesExtractor):
    """obs {"observation": lidar + state, "achieved_goal", "desired_goal"} -> lidar conv features,
    state features and goal features, joined (1024 + 6 + 12 with crane's defaults)."""

    def __init__(self, observation_space: gym.spaces.Dict, low: list[float], high: list[float],
                 max_step: list[float], rows: int, cols: int, goal_scales: list[float]):
        n_lidar = rows * cols
        width = observation_space["observation"].shape[0]
        if width != n_lidar + STATE_DIM:
            raise ValueError(f"observation has {width} values, not the {rows} x {cols} lidar and "
                             f"{STATE_DIM} state features these settings describe")
        trunk = LidarTrunk(NetConfig(), rows, cols)
        scales = tuple(float(s) for s in goal_scales)
        super().__init__(observation_space, trunk.out_dim + STATE_DIM + goal_feature_dim(scales))
        self.trunk, self.n_lidar, self.scales = trunk, n_lidar, scales
        init_orthogonal(self.trunk)
        self.register_buffer("low", torch.tensor(low, dtype=torch.float32))
        self.register_buffer("span", torch.tensor(np.subtract(high, low), dtype=torch.float32))
        self.register_buffer("max_step", torch.tensor(max_step, dtype=torch.float32))

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        o = obs["observation"]
        lidar, state = o[:, : self.n_lidar], o[:, self.n_lidar:]
        achieved = obs["achieved_goal"] * self.span + self.low
        goal = obs["desired_goal"] * self.span + self.low
        g = goal_features(achieved[:, None], goal, self.max_step, self.scales)[:, 0]
        return torch.cat([self.trunk(lidar), state, g], dim=1)  # the trunk ends in a ReLU


def small_last_layer(actor: nn.Module, gain: float = 0.01) -> None:
    """Scale an SB3 TD3 actor's last linear layer down, as crane's agents initialise theirs, so its
    tanh starts unsaturated (a saturated tanh passes no gradient and the action sticks)."""
    last = [m for m in actor.mu.modules() if isinstance(m, nn.Linear)][-1]
    nn.init.orthogonal_(last.weight, gain)
    nn.init.zeros_(last.bias)
