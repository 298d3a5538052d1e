"""Hybrid-action TD3 (the paper): pick one fundamental operation k and its speed x_k.

Networks: one encoder (conv trunk on each scan + LSTM over the history, joined with state and goal
features) shared by twin multi-pass critics Q1, Q2 (Q_k sees x_k only) and an actor head giving the
three speeds; k = argmax_k Q1_k(s, x). The encoder learns from the critic loss; the actor reads its
features detached (as in DrQ / SAC-AE): one conv+LSTM pass per sample instead of three, which is what
makes the conv+LSTM trunk affordable on a CPU. A departure from the paper, where the actor and the
critic each have their own trunk.

Operation choice: exploring, k = argmax_k Q1_k(s, x) (Q1 is what the actor climbs); the greedy policy
(evaluation, a saved policy) takes argmax_k min(Q1_k, Q2_k)(s, x), the pessimistic value the critic
target uses. Measured on the default's three seeds (the same networks under both rules): validation
0.728 -> 0.767 pooled, generalisation suite 75.8% -> 78.3% (+1.8, +2.8, +2.7 points per seed), the
paper's 60 test lifts 85.6% -> 83.7% (within their noise; docs/experiments.md). Exploration is left
on Q1, so training is unchanged. A policy file written before 2026-12-18 holds no Q2 and decides by Q1.

Actor objective: -sum_k Q1_k(s, x_k) (P-DQN style). With multi-pass critics each speed is pushed by its
own Q_k, so the speeds of operations not chosen now stay useful for when they are chosen; the
executed-k objective (-max_k Q_k) left those speeds untrained and the policy stalled (simplified task: 0.12 vs
0.91 held-out success).

Speeds: the actor's tanh output u maps to x = sign(u) (floor + (1 - floor)|u|), the env's speed floor
made differentiable, so no deterministic action can stall on a near-zero speed.

Exploration: Gaussian noise (0.1) on u, epsilon-greedy over k (epsilon schedule in TrainConfig).
Critic target: r^(n) + gamma^n max_k min(Q1'_k, Q2'_k)(s', x'), with target policy smoothing on u'.
Stored action: [k, x_0, x_1, x_2] (the executed speeds after the map).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from .parts import Inputs, TwinCriticNets, finite_or_raise
from .config import TrainConfig
from .networks import MultiPassQ


class HybridTD3:
    name = "hybrid-td3"
    action_mode = "hybrid"
    optional_policy_modules = ("q2",)  # policy files written before 2026-12-18 hold no Q2
    action_dim = 4

    def __init__(self, cfg: TrainConfig, device: torch.device | str = "cpu"):
        self.cfg, self.device = cfg, torch.device(device)
        env = cfg.env
        self.inputs = Inputs(env, self.device, cfg.net.goal_scales)
        self.floor = env.speed_floor
        self.nets = TwinCriticNets(cfg, self.device, MultiPassQ)
        nets = self.nets
        self.encoder, self.q1, self.q2, self.actor = nets.encoder, nets.q1, nets.q2, nets.actor
        self.encoder_t, self.q1_t, self.q2_t, self.actor_t = nets.encoder_t, nets.q1_t, nets.q2_t, nets.actor_t
        self.decides_by_twins = True
        self.updates = 0

    # ------------------------------------------------------------------ acting
    def speed_map(self, u: torch.Tensor) -> torch.Tensor:
        sign = torch.where(u >= 0, 1.0, -1.0)
        return sign * (self.floor + (1.0 - self.floor) * u.abs())

    @torch.inference_mode()  # cheaper than no_grad: acting tensors never meet autograd
    def act(self, lidar, state, achieved, goal, explore: bool, rng: np.random.Generator,
            epsilon: float = 0.0):
        """One decision from a history window (H, ...) and the goal: (env action, stored action)."""
        lid, vec = self.inputs.tensors(lidar[None], state[None], achieved[None], goal[None])
        h = self.encoder(lid, vec)
        u = self.actor(h)
        if explore:
            u = (u + torch.as_tensor(rng.normal(0.0, self.cfg.explore_noise, 3), dtype=torch.float32)).clamp(-1, 1)
        x = self.speed_map(u)
        k = int((self.q1(h, x) if explore else self.decision_q(h, x)).argmax(dim=1).item())
        if explore and rng.random() < epsilon:
            k = int(rng.integers(3))
        action = (k, x[0].cpu().numpy().astype(np.float32))
        return action, self.stored_action(action)

    @torch.inference_mode()
    def candidates(self, lidar, state, achieved, goal):
        """The actions a shield may choose among (world/safety.py): (actions, scores, tiers).

        Tier 0: each operation k at the actor's speed x_k, scored by the greedy decision's value
        (decision_q; their argmax is the unshielded action). Tier 1: each operation reversed (-x_k),
        scored the same way, for when no operation can go on the way the actor wants.
        """
        lid, vec = self.inputs.tensors(lidar[None], state[None], achieved[None], goal[None])
        h = self.encoder(lid, vec)
        x = self.speed_map(self.actor(h))
        q = self.decision_q(h.expand(2, -1), torch.cat([x, -x])).cpu().numpy()
        xs = x[0].cpu().numpy().astype(np.float32)
        actions = [(k, xs) for k in range(3)] + [(k, -xs) for k in range(3)]
        return actions, np.concatenate([q[0], q[1]]), np.repeat([0, 1], 3)

    def decision_q(self, h: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """The values the greedy policy picks its operation by: min(Q1_k, Q2_k), or Q1_k for a policy
        file without Q2."""
        if not self.decides_by_twins:
            return self.q1(h, x)
        return torch.min(self.q1(h, x), self.q2(h, x))

    @property
    def decision(self) -> str:
        """The greedy rule in words, recorded with every evaluation (summary.json's policy)."""
        if not self.decides_by_twins:
            return "argmax_k Q1_k at the actor's speeds"
        return "argmax_k min(Q1_k, Q2_k) at the actor's speeds"

    def drop_policy_module(self, name: str) -> None:
        """A policy file without `name` (only Q2 may be missing: files written before 2026-12-18)."""
        if name != "q2":
            raise KeyError(name)
        self.decides_by_twins = False

    def random_action(self, rng: np.random.Generator):
        k = int(rng.integers(3))
        x = self.speed_map(torch.as_tensor(rng.uniform(-1, 1, 3), dtype=torch.float32)).numpy().astype(np.float32)
        return (k, x), self.stored_action((k, x))

    @staticmethod
    def stored_action(action) -> np.ndarray:
        """An env action as the replay holds it: [k, x_1, x_2, x_3]."""
        k, x = action
        return np.array([k, *x], dtype=np.float32)

    # ------------------------------------------------------------------ learning
    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        cfg = self.cfg
        lid, vec = self.inputs.batch(batch, "obs_")
        nlid, nvec = self.inputs.batch(batch, "next_")
        act = torch.as_tensor(batch["action"], device=self.device)
        k = act[:, 0].long()
        x = act[:, 1:]
        r = torch.as_tensor(batch["reward"], device=self.device)
        disc = torch.as_tensor(batch["discount"], device=self.device)

        with torch.no_grad():
            hn = self.encoder_t(nlid, nvec)
            un = self.actor_t(hn)
            noise = (torch.randn_like(un) * cfg.target_noise).clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
            xn = self.speed_map((un + noise).clamp(-1, 1))
            qn = torch.min(self.nets.q1_t(hn, xn), self.nets.q2_t(hn, xn)).max(dim=1).values
            y = r + disc * qn

        h = self.encoder(lid, vec)
        q1 = self.q1(h, x).gather(1, k[:, None]).squeeze(1)
        q2 = self.q2(h, x).gather(1, k[:, None]).squeeze(1)
        critic_loss = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        self.nets.critic_step(critic_loss)
        out = {"critic_loss": float(critic_loss.item()), "q_mean": float(q1.mean().item())}

        self.updates += 1
        if self.updates % cfg.policy_delay == 0:
            hd = h.detach()
            xa = self.speed_map(self.actor(hd))
            actor_loss = -self.q1(hd, xa).sum(dim=1).mean()
            self.nets.actor_step(actor_loss)
            out["actor_loss"] = float(actor_loss.item())
            self.nets.update_targets()
        return finite_or_raise(out)

    # ------------------------------------------------------------------ state
    def modules(self) -> dict[str, nn.Module]:
        return self.nets.modules()

    def policy_modules(self) -> dict[str, nn.Module]:
        """What acting needs: the policy file holds only these."""
        return {"encoder": self.encoder, **self.nets.critic_heads(), "actor": self.actor}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return self.nets.optimizers()
