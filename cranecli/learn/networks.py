"""The networks of the paper: a conv trunk on each lidar scan, one LSTM over a short history of scans
joined with the position features, and fully connected heads.

Shapes: lidar (B, H, rows * cols) in [0, 1] (row-major rows x columns, as the env flattens it);
per-frame vector (B, H, V) of state and goal features. The conv sees each scan as a 1 x columns x rows
image (128 x 16, the paper's orientation) and pads the azimuth axis circularly: the scan wraps at 2 pi.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import NetConfig

# Per-frame vector: the env's 6 state features (joints in [0, 1], previous signed motion) and the goal
# features (see goal_features: 3 + 3 per scale + 3).
STATE_DIM = 6


def goal_feature_dim(scales: tuple[float, ...]) -> int:
    return 3 * (2 + len(scales))


def goal_features(achieved: torch.Tensor, goal: torch.Tensor, max_step: torch.Tensor,
                  scales: tuple[float, ...] = (25.0, 5.0)) -> torch.Tensor:
    """The goal relative to the load at several scales, in joint space and in metres.

    achieved (B, H, 3), goal (B, 3) -> (B, H, 3 * (2 + len(scales))): the direction of each operation
    toward the goal (sign), clip((g - a) / (s max steps)) for each scale s, and the Cartesian offset /
    40 m. Scale 25 is coarse, 5 resolves the last steps, 1 (NetConfig.goal_scales) is the speed that
    lands the last step exactly. A relative goal generalises across the site; the absolute one did
    not learn at all (notes/learning-probe.md).
    """
    g = goal[:, None, :].expand_as(achieved)
    d = g - achieved
    sign = torch.sign(d)
    scaled = [torch.clamp(d / (s * max_step), -1.0, 1.0) for s in scales]

    def cart(j: torch.Tensor) -> torch.Tensor:
        return torch.stack([j[..., 1] * torch.cos(j[..., 0]), j[..., 1] * torch.sin(j[..., 0]), j[..., 2]], -1)

    return torch.cat([sign, *scaled, (cart(g) - cart(achieved)) / 40.0], dim=-1)


class LidarTrunk(nn.Module):
    """Three convolutions (paper kernels 8x4, 4x2, 3x1) with ReLU, circular in azimuth."""

    def __init__(self, cfg: NetConfig, rows: int, cols: int):
        super().__init__()
        self.rows, self.cols = rows, cols
        layers, c_in = [], 1
        for c_out, k, s in zip(cfg.channels, cfg.kernels, cfg.strides):
            layers.append(nn.Conv2d(c_in, c_out, kernel_size=k, stride=s))
            c_in = c_out
        self.convs = nn.ModuleList(layers)
        with torch.no_grad():
            self.out_dim = int(self._conv(torch.zeros(1, 1, cols, rows)).shape[1])

    def _conv(self, x: torch.Tensor) -> torch.Tensor:
        for conv in self.convs:
            ka, kr = conv.kernel_size
            pa, pr = (ka - 1) // 2, (kr - 1) // 2
            x = F.pad(x, (0, 0, pa, ka - 1 - pa), mode="circular")  # azimuth wraps
            x = F.pad(x, (pr, kr - 1 - pr, 0, 0))  # rows: zero padding
            x = F.relu(conv(x))
        return x.flatten(1)

    def forward(self, lidar: torch.Tensor) -> torch.Tensor:
        """(N, rows * cols) -> (N, out_dim)."""
        x = lidar.view(-1, self.rows, self.cols).transpose(1, 2).unsqueeze(1)  # (N, 1, cols, rows)
        return self._conv(x)


class Encoder(nn.Module):
    """Conv trunk per scan, joined with the per-frame vector, through one LSTM.

    Returns the LSTM's last output joined with the newest frame's vector (state and goal features):
    the paper feeds the positions only into the LSTM, where 15 numbers meet 1024 lidar features; the
    skip connection hands the heads the goal direction directly (a departure, measured in the README).
    """

    def __init__(self, cfg: NetConfig, rows: int, cols: int, vec_dim: int):
        super().__init__()
        self._build(cfg, LidarTrunk(cfg, rows, cols), rows, cols, vec_dim)

    def _build(self, cfg: NetConfig, trunk: nn.Module, rows: int, cols: int, vec_dim: int) -> None:
        self.trunk, self.rows, self.cols = trunk, rows, cols
        self.sectors = cfg.lidar_sectors
        if self.sectors and cols % self.sectors:
            raise ValueError(f"lidar_sectors ({self.sectors}) must divide the lidar's {cols} columns")
        vec_dim += self.sectors
        self.lstm = nn.LSTM(self.trunk.out_dim + vec_dim, cfg.lstm_hidden, batch_first=True)
        self.skip = cfg.vec_skip
        self.out_dim = cfg.lstm_hidden + (vec_dim if self.skip else 0)

    def sector_closeness(self, lidar: torch.Tensor) -> torch.Tensor:
        """(B, H, rows * cols) -> (B, H, sectors): 1 - the shortest range in each azimuth sector."""
        B, H = lidar.shape[:2]
        per_column = lidar.view(B, H, self.rows, self.cols).amin(dim=2)
        return 1.0 - per_column.view(B, H, self.sectors, self.cols // self.sectors).amin(dim=3)

    def forward(self, lidar: torch.Tensor, vec: torch.Tensor) -> torch.Tensor:
        B, H = lidar.shape[:2]
        if self.sectors:
            vec = torch.cat([vec, self.sector_closeness(lidar)], dim=-1)
        f = self.trunk(lidar.reshape(B * H, -1)).view(B, H, -1)
        x = torch.cat([f, vec], dim=-1)
        if B <= self.UNROLL_MAX_BATCH and not torch.is_grad_enabled():
            last = self._lstm_unrolled(x)
        else:
            last = self.lstm(x)[0][:, -1]
        h = F.relu(last)
        return torch.cat([h, vec[:, -1]], dim=-1) if self.skip else h

    # Acting runs batch 1, where torch's fused LSTM kernel is slow: a decision took 2.11 ms with it
    # and 1.40 ms unrolled (README, benchmarks). Same weights, gate order i, f, g, o: equal to
    # nn.LSTM within float rounding (tests/test_agents.py).
    UNROLL_MAX_BATCH = 4

    def _lstm_unrolled(self, x: torch.Tensor) -> torch.Tensor:
        """The LSTM's last output for x (B, H, D): one input projection for all H frames, then H cells."""
        lstm = self.lstm
        gates_in = F.linear(x, lstm.weight_ih_l0, lstm.bias_ih_l0)
        h = x.new_zeros(x.shape[0], lstm.hidden_size)
        c = torch.zeros_like(h)
        for t in range(x.shape[1]):
            i, f, g, o = (gates_in[:, t] + F.linear(h, lstm.weight_hh_l0, lstm.bias_hh_l0)).chunk(4, dim=1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
        return h


def mlp(sizes: list[int], out_act: nn.Module | None = None) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    if out_act is not None:
        layers.append(out_act)
    return nn.Sequential(*layers)


class MultiPassQ(nn.Module):
    """Q_k(s, x_k) for the 3 operations (MP-DQN): pass k sees only x_k, the other speeds zeroed.

    The state layer runs once; the 3 passes of the small head run as one batch. A P-DQN critic that
    sees all three speeds in every Q_k did not learn in the probe (0.06 vs 0.91 success).
    """

    def __init__(self, in_dim: int, hidden: int, n_ops: int = 3):
        super().__init__()
        self.n = n_ops
        self.state_fc = nn.Linear(in_dim, hidden)
        self.head = mlp([hidden + n_ops, hidden, n_ops])
        self.register_buffer("eye", torch.eye(n_ops))

    def forward(self, h: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """h (B, in), x (B, 3) -> Q (B, 3)."""
        B = h.shape[0]
        z = F.relu(self.state_fc(h))
        xm = x[:, None, :] * self.eye[None]  # (B, 3 passes, 3): pass k keeps x_k
        zz = z[:, None, :].expand(B, self.n, z.shape[-1])
        q = self.head(torch.cat([zz, xm], dim=-1))  # (B, 3 passes, 3)
        return torch.diagonal(q, dim1=1, dim2=2)  # Q_k from pass k


def init_orthogonal(module: nn.Module, gain: float = math.sqrt(2), last_gain: float | None = None) -> None:
    """Orthogonal init (ReLU gain); the last linear layer gets `last_gain` if given.

    A small last gain on the actor keeps its tanh out of saturation at the start: a saturated actor
    gets no gradient and sticks at full speed in one direction.
    """
    layers = [m for m in module.modules() if isinstance(m, (nn.Linear, nn.Conv2d))]
    for m in layers:
        nn.init.orthogonal_(m.weight, gain)
        nn.init.zeros_(m.bias)
    if last_gain is not None and layers:
        nn.init.orthogonal_(layers[-1].weight, last_gain)
