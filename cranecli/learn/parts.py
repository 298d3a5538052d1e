"""The parts every agent is built from: turning replay batches and histories into tensors, target
updates, the exploration schedule, the TD3 family's networks. Agents stay small: each file reads top
to bottom."""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch import nn

from ..world.config import EnvConfig
from .networks import Encoder, goal_feature_dim, goal_features, init_orthogonal, mlp


def vec_dim(env: EnvConfig, goal_scales: tuple[float, ...]) -> int:
    """Width of the per-frame vector: the env's state features (EnvConfig.state_dim) plus the goal
    features at these scales (networks.goal_features: 3 + 3 per scale + 3)."""
    return env.state_dim + goal_feature_dim(goal_scales)


class Inputs:
    """Converts numpy histories (replay batches or the acting window) into network inputs."""

    def __init__(self, env: EnvConfig, device: torch.device, goal_scales: tuple[float, ...]):
        c = env.crane
        self.goal_scales = tuple(float(s) for s in goal_scales)
        self.vec_dim = vec_dim(env, self.goal_scales)
        self.rows, self.cols = env.lidar.rows, env.lidar.columns
        self.device = device
        self.max_step = torch.tensor(c.max_step, dtype=torch.float32, device=device)

    def tensors(self, lidar: np.ndarray, state: np.ndarray, achieved: np.ndarray,
                goal: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """lidar (B, H, N) uint8 or float in [0, 1]; state (B, H, EnvConfig.state_dim); achieved (B, H, 3); goal (B, 3)."""
        d = self.device
        lid = torch.as_tensor(lidar, device=d)
        # In place on the new float copy: one tensor fewer to allocate than float() / 255.
        lid = lid.float().div_(255.0) if lid.dtype == torch.uint8 else lid.float()
        ach = torch.as_tensor(achieved, dtype=torch.float32, device=d)
        g = torch.as_tensor(goal, dtype=torch.float32, device=d)
        vec = torch.cat([torch.as_tensor(state, dtype=torch.float32, device=d),
                         goal_features(ach, g, self.max_step, self.goal_scales)], dim=-1)
        return lid, vec

    def batch(self, b: dict[str, np.ndarray], prefix: str) -> tuple[torch.Tensor, torch.Tensor]:
        return self.tensors(b[prefix + "lidar"], b[prefix + "state"], b[prefix + "achieved"], b["goal"])


def soft_update(target: nn.Module, source: nn.Module, polyak: float) -> None:
    """target <- polyak * target + (1 - polyak) * source (the paper's decay coefficient 0.995)."""
    with torch.no_grad():
        ts, ss = list(target.parameters()), list(source.parameters())
        torch._foreach_mul_(ts, polyak)  # the same two steps per tensor, one call for all
        torch._foreach_add_(ts, ss, alpha=1.0 - polyak)


def update_precision(cfg) -> torch.autocast:
    """The context a training update runs in (TrainConfig.update_precision): bfloat16 autocast on the
    config's device, or a disabled one (float32). Parameters, Adam's state and the losses stay float32
    under autocast, so only the activations and the matmul/convolution inputs lose precision."""
    device_type = "cuda" if str(cfg.device).startswith("cuda") else "cpu"
    return torch.autocast(device_type, dtype=torch.bfloat16, enabled=cfg.update_precision == "bfloat16",
                          cache_enabled=False)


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


class TwinCriticNets:
    """The networks and optimisers both TD3 agents own: one encoder shared by twin critics (trained by
    the critic loss), an actor head on the encoder's detached features, and target copies of all four.

    The agents differ only in the critic heads they pass (multi-pass Q_k or one Q value) and in the
    math of their update; construction, optimiser steps, target updates and checkpoint views live here.
    """

    def __init__(self, cfg, device: torch.device, make_q):
        env, n = cfg.env, cfg.net
        self.cfg = cfg
        self.encoder = Encoder(n, env.lidar.rows, env.lidar.columns, vec_dim(env, n.goal_scales))
        h = self.encoder.out_dim
        self.q1, self.q2 = make_q(h, n.hidden), make_q(h, n.hidden)
        self.actor = mlp([h, n.hidden, n.hidden, 3], nn.Tanh(), float32_output=True)
        init_orthogonal(self.encoder)
        for q in (self.q1, self.q2):
            init_orthogonal(q, last_gain=1.0)
        init_orthogonal(self.actor, last_gain=0.01)  # tanh not saturated at the start
        for m in (self.encoder, self.q1, self.q2, self.actor):
            m.to(device)
        self.encoder_t, self.q1_t, self.q2_t, self.actor_t = (
            copy.deepcopy(m).requires_grad_(False) for m in (self.encoder, self.q1, self.q2, self.actor))
        self.critic_params = [*self.encoder.parameters(), *self.q1.parameters(), *self.q2.parameters()]
        self.critic_opt = adam(self.critic_params, cfg.lr)
        self.actor_opt = adam(self.actor.parameters(), cfg.lr)

    def critic_step(self, loss: torch.Tensor) -> None:
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.critic_params, self.cfg.grad_clip, foreach=True)
        self.critic_opt.step()

    def actor_step(self, loss: torch.Tensor) -> None:
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.actor.parameters(), self.cfg.grad_clip, foreach=True)
        self.actor_opt.step()

    def update_targets(self) -> None:
        for t, s in ((self.encoder_t, self.encoder), (self.q1_t, self.q1), (self.q2_t, self.q2),
                     (self.actor_t, self.actor)):
            soft_update(t, s, self.cfg.polyak)

    def critic_heads(self) -> dict[str, nn.Module]:
        return {"q1": self.q1, "q2": self.q2}

    def modules(self) -> dict[str, nn.Module]:
        return {"encoder": self.encoder, "q1": self.q1, "q2": self.q2, "actor": self.actor,
                "encoder_t": self.encoder_t, "q1_t": self.q1_t, "q2_t": self.q2_t, "actor_t": self.actor_t}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"critic": self.critic_opt, "actor": self.actor_opt}
