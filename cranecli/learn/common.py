"""What every agent shares: turning replay batches and histories into tensors, target updates,
the exploration schedule. Agents stay small: each file reads top to bottom."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ..world.config import EnvConfig
from .networks import GOAL_FEATURES, STATE_DIM, goal_features


class Inputs:
    """Converts numpy histories (replay batches or the acting window) into network inputs."""

    vec_dim = STATE_DIM + GOAL_FEATURES

    def __init__(self, env: EnvConfig, device: torch.device):
        c = env.crane
        self.rows, self.cols = env.lidar.rows, env.lidar.columns
        self.device = device
        self.low = torch.tensor(c.low, dtype=torch.float32, device=device)
        self.span = torch.tensor(np.subtract(c.high, c.low), dtype=torch.float32, device=device)
        self.max_step = torch.tensor(c.max_step, dtype=torch.float32, device=device)

    def tensors(self, lidar: np.ndarray, state: np.ndarray, achieved: np.ndarray,
                goal: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """lidar (B, H, N) uint8 or float in [0, 1]; state (B, H, 6); achieved (B, H, 3); goal (B, 3)."""
        d = self.device
        lid = torch.as_tensor(lidar, device=d)
        lid = lid.float() / 255.0 if lid.dtype == torch.uint8 else lid.float()
        ach = torch.as_tensor(achieved, dtype=torch.float32, device=d)
        g = torch.as_tensor(goal, dtype=torch.float32, device=d)
        vec = torch.cat([torch.as_tensor(state, dtype=torch.float32, device=d),
                         goal_features(ach, g, self.low, self.span, self.max_step)], dim=-1)
        return lid, vec

    def batch(self, b: dict[str, np.ndarray], prefix: str) -> tuple[torch.Tensor, torch.Tensor]:
        return self.tensors(b[prefix + "lidar"], b[prefix + "state"], b[prefix + "achieved"], b["goal"])


def soft_update(target: nn.Module, source: nn.Module, polyak: float) -> None:
    """target <- polyak * target + (1 - polyak) * source (the paper's decay coefficient 0.995)."""
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters()):
            t.mul_(polyak).add_(s, alpha=1.0 - polyak)


def linear_schedule(start: float, end: float, duration: int, t: int) -> float:
    if duration <= 0:
        return end
    frac = min(max(t / duration, 0.0), 1.0)
    return start + frac * (end - start)


def finite_or_raise(losses: dict[str, float]) -> dict[str, float]:
    """Stop a run on a NaN or inf loss (the trainer keeps the last good checkpoint)."""
    bad = {k: v for k, v in losses.items() if not np.isfinite(v)}
    if bad:
        raise FloatingPointError(f"non-finite loss: {bad}")
    return losses


def adam(params, lr: float) -> torch.optim.Optimizer:
    """Adam, fused where this torch build offers it (about 2x faster steps on the CPU, same math)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr)
