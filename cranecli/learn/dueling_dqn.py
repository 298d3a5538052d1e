"""Guo et al.'s baseline (the paper's first): Dueling double DQN over 10 discrete crane actions.

Actions (env `discrete` mode): +-1 deg slew, +-1 m trolley, +-1 m hoist and the four trolley+slew
combinations. Stored action: [index].

Networks: Guo et al. read the lidar with ResNet blocks. The trunk here is the paper's first conv
(kernel 8x4, stride 4x2, cfg.channels[0]) as a stem, then one residual block per remaining entry of
cfg.channels / cfg.strides (conv 3x3 strided - ReLU - conv 3x3, plus a strided 1x1 projection skip,
ReLU after the sum), circular in azimuth like LidarTrunk. With the default channels it gives the
same 64 x 8 x 2 = 1024 features as LidarTrunk, so only the block structure differs. Then the same
LSTM over the scan history and the same skip of the newest state/goal vector as every other agent
(networks.Encoder), so the comparison isolates the action space and the learner. The dueling head:
one shared layer, then a value stream V(s) and an advantage stream A(s, a);
Q = V + A - mean_a A (Wang et al. 2016).

Learning: Huber loss on the double-DQN target y = r^(n) + gamma^m Q'(s', argmax_a Q(s', a)) (the
online net picks a', the target net values it; n-step returns come summed from the replay, whose
`discount` is gamma^m or 0 at a terminal step). The target networks follow the online ones by polyak
averaging after every update (tau = 1 - cfg.polyak; 0.995 is a time constant of ~200 updates), not
by a hard copy every C steps: the same target rule as the TD3 agents, one knob fewer to tune.

Exploration: epsilon-greedy; the trainer passes its linear schedule (cfg.epsilon_start -> end over
cfg.epsilon_decay_episodes) and warm-up episodes draw uniform actions.

Left out: Guo et al. pre-train the network with an artificial potential field (APF) planner. We
compare methods with the same trainer, replay, observation and budget, and an APF planner needs the
global obstacle map (positions of every obstacle) that none of the learners here gets: they see only
the lidar. Pre-training would give this baseline privileged information and extra budget.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..world.actions import DISCRETE_ACTIONS
from .parts import Inputs, adam, finite_or_raise, soft_update
from .config import NetConfig, TrainConfig
from .networks import Encoder, conv_circular, init_orthogonal, mlp, nhwc_features, scans_nhwc

N_ACTIONS = len(DISCRETE_ACTIONS)


class ResidualBlock(nn.Module):
    """conv 3x3 (strided) - ReLU - conv 3x3, plus a 1x1 strided projection skip; ReLU after the sum."""

    def __init__(self, c_in: int, c_out: int, stride: tuple[int, int]):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride=stride)
        self.conv2 = nn.Conv2d(c_out, c_out, 3)
        self.proj = (nn.Conv2d(c_in, c_out, 1, stride=stride)
                     if c_in != c_out or tuple(stride) != (1, 1) else nn.Identity())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (N, azimuth, rows, C), 'same' padding circular in azimuth (networks.conv_circular)."""
        y = F.relu(conv_circular(self.conv1, x))
        y = conv_circular(self.conv2, y)
        return F.relu(y + self.skip(x))

    def skip(self, x: torch.Tensor) -> torch.Tensor:
        """The strided 1x1 projection as what it is, a subsample and a product over channels.

        The same values as self.proj on the NCHW view. oneDNN's channels_last backward of a strided 1x1
        conv corrupts the heap with 4 input channels on torch 2.13 (the smoke profile's networks at one
        thread aborted with "corrupted size vs. prev_size"); a matmul has no such case.
        """
        if isinstance(self.proj, nn.Identity):
            return x
        sa, sr = self.proj.stride
        w = self.proj.weight.view(self.proj.out_channels, self.proj.in_channels)
        return F.linear(x[:, ::sa, ::sr, :], w, self.proj.bias)


class ResidualTrunk(nn.Module):
    """The paper's first conv as a stem, then residual blocks: (N, rows * cols) -> (N, out_dim)."""

    def __init__(self, cfg: NetConfig, rows: int, cols: int):
        super().__init__()
        self.rows, self.cols = rows, cols
        self.stem = nn.Conv2d(1, cfg.channels[0], kernel_size=cfg.kernels[0], stride=cfg.strides[0])
        blocks, c_in = [], cfg.channels[0]
        for c_out, s in zip(cfg.channels[1:], cfg.strides[1:]):
            blocks.append(ResidualBlock(c_in, c_out, s))
            c_in = c_out
        self.blocks = nn.Sequential(*blocks)
        with torch.no_grad():
            self.out_dim = int(self(torch.zeros(1, rows * cols)).shape[1])

    def forward(self, lidar: torch.Tensor) -> torch.Tensor:
        x = F.relu(conv_circular(self.stem, scans_nhwc(lidar, self.rows, self.cols)))
        return nhwc_features(self.blocks(x))


class ResidualEncoder(Encoder):
    """networks.Encoder (LSTM over the history + skip of the newest vector) on the residual trunk."""

    def __init__(self, cfg: NetConfig, rows: int, cols: int, vec_dim: int):
        nn.Module.__init__(self)  # Encoder's own __init__ would build a LidarTrunk
        self._build(cfg, ResidualTrunk(cfg, rows, cols), rows, cols, vec_dim)


class DuelingHead(nn.Module):
    """Q(s, .) = V(s) + A(s, .) - mean A(s, .), from one shared layer and two streams."""

    def __init__(self, in_dim: int, hidden: int, n_actions: int = N_ACTIONS):
        super().__init__()
        self.fc = nn.Linear(in_dim, hidden)
        self.value = mlp([hidden, hidden, 1])
        self.advantage = mlp([hidden, hidden, n_actions])

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        z = F.relu(self.fc(h))
        a = self.advantage(z)
        return self.value(z) + a - a.mean(dim=1, keepdim=True)


class DuelingDQN:
    name = "dueling-dqn"
    action_mode = "discrete"
    decision = "argmax of the dueling Q over Guo's actions"
    action_dim = 1

    def __init__(self, cfg: TrainConfig, device: torch.device | str = "cpu"):
        self.cfg, self.device = cfg, torch.device(device)
        env = cfg.env
        self.inputs = Inputs(env, self.device, cfg.net.goal_scales)
        n = cfg.net
        self.encoder = ResidualEncoder(n, env.lidar.rows, env.lidar.columns, self.inputs.vec_dim)
        self.q = DuelingHead(self.encoder.out_dim, n.hidden)
        init_orthogonal(self.encoder)
        init_orthogonal(self.q)
        for last in (self.q.value[-1], self.q.advantage[-1]):
            nn.init.orthogonal_(last.weight, 1.0)
        for m in (self.encoder, self.q):
            m.to(self.device)
        self.encoder_t, self.q_t = (copy.deepcopy(m).requires_grad_(False) for m in (self.encoder, self.q))
        self.opt = adam([*self.encoder.parameters(), *self.q.parameters()], cfg.lr)
        self.updates = 0

    # ------------------------------------------------------------------ acting
    @torch.inference_mode()  # cheaper than no_grad: acting tensors never meet autograd
    def act(self, lidar, state, achieved, goal, explore: bool, rng: np.random.Generator,
            epsilon: float = 0.0):
        """Greedy action of the online net; while exploring, a uniform one with probability epsilon."""
        if explore and rng.random() < epsilon:
            return self.random_action(rng)
        lid, vec = self.inputs.tensors(lidar[None], state[None], achieved[None], goal[None])
        k = int(self.q(self.encoder(lid, vec)).argmax(dim=1).item())
        return k, self.stored_action(k)

    @torch.inference_mode()
    def candidates(self, lidar, state, achieved, goal):
        """The actions a shield may choose among: all of Guo's actions, scored by their Q value."""
        lid, vec = self.inputs.tensors(lidar[None], state[None], achieved[None], goal[None])
        q = self.q(self.encoder(lid, vec))[0].cpu().numpy()
        return list(range(N_ACTIONS)), q, np.zeros(N_ACTIONS, dtype=int)

    def random_action(self, rng: np.random.Generator):
        k = int(rng.integers(N_ACTIONS))
        return k, self.stored_action(k)

    @staticmethod
    def stored_action(action) -> np.ndarray:
        """An env action as the replay holds it: [k]."""
        return np.array([action], dtype=np.float32)

    # ------------------------------------------------------------------ learning
    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        cfg = self.cfg
        lid, vec = self.inputs.batch(batch, "obs_")
        nlid, nvec = self.inputs.batch(batch, "next_")
        k = torch.as_tensor(batch["action"], device=self.device)[:, 0].long()
        r = torch.as_tensor(batch["reward"], dtype=torch.float32, device=self.device)
        disc = torch.as_tensor(batch["discount"], dtype=torch.float32, device=self.device)

        with torch.no_grad():
            a_next = self.q(self.encoder(nlid, nvec)).argmax(dim=1, keepdim=True)  # online picks
            qn = self.q_t(self.encoder_t(nlid, nvec)).gather(1, a_next).squeeze(1)  # target values
            y = r + disc * qn

        q = self.q(self.encoder(lid, vec)).gather(1, k[:, None]).squeeze(1)
        loss = F.smooth_l1_loss(q, y)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_([p for g in self.opt.param_groups for p in g["params"]], cfg.grad_clip, foreach=True)
        self.opt.step()
        self.updates += 1
        self.update_targets()
        return finite_or_raise({"critic_loss": float(loss.item()), "q_mean": float(q.mean().item())})

    def update_targets(self) -> None:
        soft_update(self.encoder_t, self.encoder, self.cfg.polyak)
        soft_update(self.q_t, self.q, self.cfg.polyak)

    # ------------------------------------------------------------------ state
    def modules(self) -> dict[str, nn.Module]:
        return {"encoder": self.encoder, "q": self.q, "encoder_t": self.encoder_t, "q_t": self.q_t}

    def policy_modules(self) -> dict[str, nn.Module]:
        """What acting needs: the online encoder and Q head."""
        return {"encoder": self.encoder, "q": self.q}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"q": self.opt}
