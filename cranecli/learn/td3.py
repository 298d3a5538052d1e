"""Continuous TD3 (the paper's second baseline): the three operations move at once, Box(-1, 1, (3,)).

Same observation, encoder, trainer, replay and budget as the hybrid agent, so the comparison isolates
the action space. Networks: one encoder (conv trunk on each scan + LSTM over the history, joined with
the newest state and goal features) shared by twin critics Q1, Q2, each an MLP on [h, x] giving one Q
value; an actor head on h giving the three speeds through tanh. As in hybrid_td3, the encoder learns
from the critic loss only and the actor reads its features detached (DrQ / SAC-AE style: one
conv+LSTM pass per sample; a departure from the paper, where actor and critic have their own trunks).

Acting: x = actor(h), plus Gaussian noise cfg.explore_noise while exploring, clipped to [-1, 1]. The
env moves each operation by x_i of its max step (|x_i| <= moving_threshold counts as not moving).
There is no speed floor here: the original TD3 action space has none. The actor's last layer starts
small (gain 0.01) so its tanh is not saturated at the start; random warm-up episodes (uniform in
[-1, 1]^3) fill the replay before the near-zero initial actor acts.

Learning (Fujimoto et al. 2018): target y = r^(n) + gamma^n min(Q1', Q2')(s', clip(actor'(s') + eps)),
eps ~ clip(N(0, target_noise), +-target_noise_clip) (target policy smoothing); the actor
(loss -Q1(s, actor(s))) and all target networks (polyak cfg.polyak) update every cfg.policy_delay
critic updates. Stored action: the executed x (3 floats).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .parts import Inputs, TwinCriticNets, finite_or_raise
from .config import TrainConfig
from .networks import mlp


class ActionQ(nn.Module):
    """Q(s, x) of the whole action x from the encoder features h: one value (each of the twin
    critics is one)."""

    def __init__(self, in_dim: int, hidden: int, action_dim: int = 3):
        super().__init__()
        self.net = mlp([in_dim + action_dim, hidden, hidden, 1])

    def forward(self, h: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """h (B, in), x (B, 3) -> (B,)."""
        return self.net(torch.cat([h, x], dim=-1)).squeeze(-1)


# Which operations keep moving in the shield's fallbacks: one stopped, or two stopped.
_STOP_MASKS = [np.array(m, dtype=np.float32) for m in
               ([0, 1, 1], [1, 0, 1], [1, 1, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1])]


class TD3:
    name = "td3"
    action_mode = "continuous"
    decision = "the actor's speeds"
    action_dim = 3

    def __init__(self, cfg: TrainConfig, device: torch.device | str = "cpu"):
        self.cfg, self.device = cfg, torch.device(device)
        env = cfg.env
        self.inputs = Inputs(env, self.device, cfg.net.goal_scales)
        self.nets = TwinCriticNets(cfg, self.device, ActionQ)
        nets = self.nets
        self.encoder, self.q1, self.q2, self.actor = nets.encoder, nets.q1, nets.q2, nets.actor
        self.encoder_t, self.q1_t, self.q2_t, self.actor_t = nets.encoder_t, nets.q1_t, nets.q2_t, nets.actor_t
        self.updates = 0

    # ------------------------------------------------------------------ acting
    @torch.inference_mode()  # cheaper than no_grad: acting tensors never meet autograd
    def act(self, lidar, state, achieved, goal, explore: bool, rng: np.random.Generator,
            epsilon: float = 0.0):
        """One decision from a history window (H, ...) and the goal: (env action, stored action).

        `epsilon` is accepted for the trainer's common call and unused: exploration is Gaussian noise.
        """
        lid, vec = self.inputs.tensors(lidar[None], state[None], achieved[None], goal[None])
        x = self.actor(self.encoder(lid, vec))[0]
        if explore:
            x = (x + torch.as_tensor(rng.normal(0.0, self.cfg.explore_noise, 3), dtype=torch.float32,
                                     device=self.device)).clamp(-1, 1)
        xs = x.cpu().numpy().astype(np.float32)
        return xs, self.stored_action(xs)

    @torch.inference_mode()
    def candidates(self, lidar, state, achieved, goal):
        """The actions a shield may choose among: the actor's (tier 0), then the actor's with one or
        two operations stopped (tier 1), scored by closeness to the actor's (the policy file holds
        no critic to score them with: the least change that is safe)."""
        lid, vec = self.inputs.tensors(lidar[None], state[None], achieved[None], goal[None])
        x = self.actor(self.encoder(lid, vec))[0].cpu().numpy().astype(np.float32)
        actions = [x] + [x * m for m in _STOP_MASKS]
        scores = np.array([0.0] + [-float(np.abs(x * (1 - m)).sum()) for m in _STOP_MASKS])
        return actions, scores, np.array([0] + [1] * len(_STOP_MASKS))

    def random_action(self, rng: np.random.Generator):
        x = rng.uniform(-1.0, 1.0, 3).astype(np.float32)
        return x, self.stored_action(x)

    @staticmethod
    def stored_action(action) -> np.ndarray:
        """An env action as the replay holds it: the three speeds, a copy."""
        return np.array(action, dtype=np.float32)

    # ------------------------------------------------------------------ learning
    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        cfg = self.cfg
        lid, vec = self.inputs.batch(batch, "obs_")
        nlid, nvec = self.inputs.batch(batch, "next_")
        x = torch.as_tensor(batch["action"], dtype=torch.float32, device=self.device)
        r = torch.as_tensor(batch["reward"], dtype=torch.float32, device=self.device)
        disc = torch.as_tensor(batch["discount"], dtype=torch.float32, device=self.device)

        with torch.no_grad():
            hn = self.encoder_t(nlid, nvec)
            un = self.actor_t(hn)
            noise = (torch.randn_like(un) * cfg.target_noise).clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
            xn = (un + noise).clamp(-1, 1)
            y = r + disc * torch.min(self.nets.q1_t(hn, xn), self.nets.q2_t(hn, xn))

        h = self.encoder(lid, vec)
        q1, q2 = self.q1(h, x), self.q2(h, x)
        critic_loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        self.nets.critic_step(critic_loss)
        out = {"critic_loss": float(critic_loss.item()), "q_mean": float(q1.mean().item())}

        self.updates += 1
        if self.updates % cfg.policy_delay == 0:
            hd = h.detach()
            actor_loss = -self.q1(hd, self.actor(hd)).mean()
            self.nets.actor_step(actor_loss)
            out["actor_loss"] = float(actor_loss.item())
            self.update_targets()
        return finite_or_raise(out)

    def update_targets(self) -> None:
        self.nets.update_targets()

    # ------------------------------------------------------------------ state
    def modules(self) -> dict[str, nn.Module]:
        return self.nets.modules()

    def policy_modules(self) -> dict[str, nn.Module]:
        """What acting needs: the encoder and the actor (the critics are not used to act)."""
        return {"encoder": self.encoder, "actor": self.actor}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return self.nets.optimizers()
