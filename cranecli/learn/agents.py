"""The agents by name: `crane train --algo` picks one; policy files name theirs."""

from __future__ import annotations

import torch

from .config import ALGOS, TrainConfig


def make_agent(cfg: TrainConfig, device: torch.device | str = "cpu"):
    if cfg.algo == "hybrid-td3":
        from .hybrid_td3 import HybridTD3
        return HybridTD3(cfg, device)
    if cfg.algo == "td3":
        from .td3 import TD3
        return TD3(cfg, device)
    if cfg.algo == "dueling-dqn":
        from .dueling_dqn import DuelingDQN
        return DuelingDQN(cfg, device)
    raise ValueError(f"unknown algorithm {cfg.algo!r}: choose one of {', '.join(ALGOS)}")
