"""The networks of the paper: a conv trunk on each lidar scan, one LSTM over a short history of scans
joined with the position features, and fully connected heads.

Shapes: lidar (B, H, rows * cols) in [0, 1] (row-major rows x columns, as the env flattens it);
per-frame vector (B, H, V) of state and goal features. The conv sees each scan as a 1 x columns x rows
image (128 x 16, the paper's orientation) and pads the azimuth axis circularly: the scan wraps at 2 pi.
"""

from __future__ import annotations

import functools
import math

import torch
import torch.nn.functional as F
from torch import nn
from torch.optim.optimizer import register_optimizer_step_post_hook

from .config import NetConfig

def goal_feature_dim(scales: tuple[float, ...]) -> int:
    return 3 * (2 + len(scales))


def goal_features(achieved: torch.Tensor, goal: torch.Tensor, max_step: torch.Tensor,
                  scales: tuple[float, ...] = (25.0, 5.0)) -> torch.Tensor:
    """The goal relative to the load at several scales, in joint space and in metres.

    achieved (B, H, 3), goal (B, 3) -> (B, H, 3 * (2 + len(scales))): the direction of each operation
    toward the goal (sign), clip((g - a) / (s max steps)) for each scale s, and the Cartesian offset /
    40 m. Scale 25 is coarse, 5 resolves the last steps, 1 (NetConfig.goal_scales) is the speed that
    lands the last step exactly. A relative goal generalises across the site; the absolute one did
    not learn at all (a simplified-task study, README departures).
    """
    g = goal[:, None, :].expand_as(achieved)
    d = g - achieved
    sign = torch.sign(d)
    scaled = [torch.clamp(d / (s * max_step), -1.0, 1.0) for s in scales]

    def cart(j: torch.Tensor) -> torch.Tensor:
        return torch.stack([j[..., 1] * torch.cos(j[..., 0]), j[..., 1] * torch.sin(j[..., 0]), j[..., 2]], -1)

    return torch.cat([sign, *scaled, (cart(g) - cart(achieved)) / 40.0], dim=-1)


def _used_pad(length: int, kernel: int, stride: int, front: int) -> int:
    """Padding after `length` that a conv with this front padding reads: the 'same' padding's
    back part (kernel - 1 - front) minus what the stride never reaches."""
    out = (length + kernel - 1 - kernel) // stride + 1
    return max(0, (out - 1) * stride + kernel - front - length)


@functools.lru_cache(maxsize=64)
def _wrap_index(length: int, front: int, back: int, device: torch.device) -> torch.Tensor:
    """Azimuth indices -front .. length + back - 1, wrapped: made once per shape (a decision runs
    three convs, and two small ops each for the index were a visible part of it)."""
    with torch.inference_mode(False):  # a normal tensor: training saves it for the backward
        return torch.arange(-front, length + back, device=device) % length


def conv_circular(conv: nn.Conv2d, x: torch.Tensor) -> torch.Tensor:
    """conv on x (N, azimuth, rows, C) with 'same' padding, circular in azimuth and zero in rows;
    returns (N, azimuth', rows', C') in the same layout.

    The same values as padding F.pad(circular) then F.pad(zeros) with front (k - 1) // 2 and back
    k - 1 - front in each axis and a padding-free conv, in fewer and cheaper steps: the azimuth wrap
    is one index_select with only the pad the strided kernel reads; the rows' zeros go to the conv's
    own padding when that gives the same output; the (N, A, R, C) layout is channels_last to the
    conv, which oneDNN runs (forward and backward) faster than NCHW on these shapes.
    """
    (ka, kr), (sa, sr) = conv.kernel_size, conv.stride
    A, R = x.shape[1], x.shape[2]
    fa, fr = (ka - 1) // 2, (kr - 1) // 2
    ba, br = _used_pad(A, ka, sa, fa), _used_pad(R, kr, sr, fr)
    if fa or ba:
        x = x.index_select(1, _wrap_index(A, fa, ba, x.device))
    out_r = (R + kr - 1 - kr) // sr + 1
    if br <= fr and (R + 2 * fr - kr) // sr + 1 == out_r:
        pad = fr  # symmetric: any zero column beyond the used ones is never read
    else:
        x, pad = F.pad(x, (0, 0, fr, br)), 0
    y = F.conv2d(x.permute(0, 3, 1, 2), conv.weight, conv.bias, conv.stride, (0, pad))
    return y.permute(0, 2, 3, 1)


def scans_nhwc(lidar: torch.Tensor, rows: int, cols: int) -> torch.Tensor:
    """(N, rows * cols) row-major scans -> (N, cols, rows, 1): azimuth first, one channel."""
    return lidar.view(-1, rows, cols).transpose(1, 2).unsqueeze(-1)


def nhwc_features(x: torch.Tensor) -> torch.Tensor:
    """(N, A, R, C) -> (N, C * A * R) in NCHW order, the order the LSTM's input weights expect."""
    return x.permute(0, 3, 1, 2).reshape(x.shape[0], -1)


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
            self.out_dim = int(self(torch.zeros(1, rows * cols)).shape[1])

    def forward(self, lidar: torch.Tensor) -> torch.Tensor:
        """(N, rows * cols) -> (N, out_dim)."""
        x = scans_nhwc(lidar, self.rows, self.cols)
        for conv in self.convs:
            x = F.relu(conv_circular(conv, x))
        return nhwc_features(x)


def lstm_input_gates(lstm: nn.LSTM, x: torch.Tensor) -> torch.Tensor:
    """x (B, H, D) -> the input part of the LSTM's gates (B, H, 4 hidden), both biases included:
    one matmul over all frames of the batch instead of one per time step."""
    B, H, D = x.shape
    bias = lstm.bias_ih_l0 + lstm.bias_hh_l0
    return torch.addmm(bias, x.reshape(B * H, D), lstm.weight_ih_l0.t()).view(B, H, -1)


def lstm_last(lstm: nn.LSTM, gates_in: torch.Tensor) -> torch.Tensor:
    """The last output of a one-layer nn.LSTM (zero initial state) from its input gates (B, H, 4 hidden).

    torch's gate order i, f, g, o. The first step has h = c = 0, so it skips the recurrent matmul
    and the forget gate (both contribute exact zeros). Equal to nn.LSTM within float rounding
    (tests/test_fast_path.py), and faster with autograd than its fused oneDNN kernel here.
    """
    h = c = None
    for t in range(gates_in.shape[1]):
        g = gates_in[:, t] if h is None else torch.addmm(gates_in[:, t], h, lstm.weight_hh_l0.t())
        i, f, gg, o = g.chunk(4, dim=1)
        c_new = torch.sigmoid(i) * torch.tanh(gg)
        c = c_new if c is None else torch.sigmoid(f) * c + c_new
        h = torch.sigmoid(o) * torch.tanh(c)
    return h


# Optimiser steps taken in this process. A fused Adam step writes the weights in place without bumping
# their version counters, so the acting cache (Encoder._acting_gates) reads this count as well.
_optimizer_steps = 0


def _count_step(optimizer, args, kwargs) -> None:
    global _optimizer_steps
    _optimizer_steps += 1


register_optimizer_step_post_hook(_count_step)


class Encoder(nn.Module):
    """Conv trunk per scan, joined with the per-frame vector, through one LSTM.

    Returns the LSTM's last output joined with the newest frame's vector (state and goal features):
    the paper feeds the positions only into the LSTM, where 15 numbers meet 1024 lidar features; the
    skip connection hands the heads the goal direction directly (a departure, measured in the README).
    The LSTM's weights live in an nn.LSTM (checkpoint names unchanged); its math is lstm_last.
    """

    def __init__(self, cfg: NetConfig, rows: int, cols: int, vec_dim: int):
        super().__init__()
        self._build(cfg, LidarTrunk(cfg, rows, cols), rows, cols, vec_dim)

    def _build(self, cfg: NetConfig, trunk: nn.Module, rows: int, cols: int, vec_dim: int) -> None:
        self.trunk, self.rows, self.cols = trunk, rows, cols
        self.lstm = nn.LSTM(self.trunk.out_dim + vec_dim, cfg.lstm_hidden, batch_first=True)
        self.skip = cfg.vec_skip
        self.out_dim = cfg.lstm_hidden + (vec_dim if self.skip else 0)
        self._seen: dict[bytes, torch.Tensor] = {}  # acting: scan bytes -> its lidar gates
        self._seen_weights: tuple = ()

    def forward(self, lidar: torch.Tensor, vec: torch.Tensor) -> torch.Tensor:
        B, H = lidar.shape[:2]
        if B == 1 and not torch.is_grad_enabled() and lidar.device.type == "cpu":
            gates_in = self._acting_gates(lidar[0], vec[0])[None]
        else:
            f = self.trunk(lidar.reshape(B * H, -1)).view(B, H, -1)
            gates_in = lstm_input_gates(self.lstm, torch.cat([f, vec], dim=-1))
        h = F.relu(lstm_last(self.lstm, gates_in))
        return torch.cat([h, vec[:, -1]], dim=-1) if self.skip else h

    # Acting sees each scan in `history` consecutive windows. The lidar part of the LSTM's input
    # gates (trunk, then W_ih[:, :out_dim]) depends on the scan and the weights only, so it is kept
    # per scan and reused while the weights stay the same: a decision runs the trunk and that
    # 1024 x 1024 product on the newest scan alone. The state/goal part is recomputed (the goal
    # changes between tasks).
    SEEN_MAX = 16

    def _weights_id(self) -> tuple:
        """Changes whenever a weight the cached gates depend on is replaced or written in place:
        by an optimiser step, a load_state_dict or a Polyak update (both bump the versions)."""
        ps = [*self.trunk.parameters(), self.lstm.weight_ih_l0]
        return (_optimizer_steps, *((p.data_ptr(), p._version) for p in ps))

    def _acting_gates(self, lidar: torch.Tensor, vec: torch.Tensor) -> torch.Tensor:
        """Input gates (H, 4 hidden) of one window: lidar (H, rows * cols), vec (H, V)."""
        wid = self._weights_id()
        if wid != self._seen_weights:
            w, d = self.lstm.weight_ih_l0, self.trunk.out_dim
            # Contiguous copies of the two column blocks: a product with the strided slice of
            # W_ih was about twice as slow at batch 1.
            self._w_lidar, self._w_vec = w[:, :d].contiguous(), w[:, d:].contiguous()
            self._bias = self.lstm.bias_ih_l0 + self.lstm.bias_hh_l0
            self._seen.clear()
            self._seen_weights = wid
        seen = self._seen
        keys = [lidar[t].numpy().tobytes() for t in range(lidar.shape[0])]
        new = [t for t, k in enumerate(keys) if k not in seen]
        if new:
            gates = F.linear(self.trunk(lidar[new]), self._w_lidar)
            for t, g in zip(new, gates):
                seen[keys[t]] = g
        rows = [seen[k] for k in keys]
        for k in keys:  # least recently used first: a scan that stays in the window stays cached
            seen[k] = seen.pop(k)
        while len(seen) > self.SEEN_MAX:
            del seen[next(iter(seen))]
        return torch.stack(rows) + F.linear(vec, self._w_vec, self._bias)


def mlp(sizes: list[int], out_act: nn.Module | None = None, float32_output: bool = False) -> nn.Sequential:
    """Linear layers with ReLU between them; with `float32_output` the last layer and `out_act` run
    in float32 under autocast (Float32Output)."""
    if float32_output and out_act is None:
        raise ValueError("float32_output needs an out_act: Float32Output runs the last layer and its activation")
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    if out_act is not None:
        layers.append(out_act)
    return (Float32Output if float32_output else nn.Sequential)(*layers)


class Float32Output(nn.Sequential):
    """An mlp whose last linear layer and output activation run in float32 when autocast is on (the
    same values and parameter names as nn.Sequential otherwise). A bfloat16 tanh rounds to +-1 from a
    pre-activation of about 3.5 on and passes exactly no gradient back (float32: 3.6e-3 at 3.5), so a
    saturated actor unit could not return; the actor saturates by design (its speeds are mostly +-1)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        *body, last, act = self
        for m in body:
            x = m(x)
        with torch.autocast(x.device.type, enabled=False):
            return act(last(x.float()))


class MultiPassQ(nn.Module):
    """Q_k(s, x_k) for the 3 operations (MP-DQN): pass k sees only x_k, the other speeds zeroed.

    The state layer runs once; the 3 passes of the small head run as one batch. A P-DQN critic that
    sees all three speeds in every Q_k did not learn on the simplified task (0.06 vs 0.91 success).
    """

    def __init__(self, in_dim: int, hidden: int, n_ops: int = 3):
        super().__init__()
        self.n = n_ops
        self.state_fc = nn.Linear(in_dim, hidden)
        self.head = mlp([hidden + n_ops, hidden, n_ops])
        self.register_buffer("eye", torch.eye(n_ops))

    def forward(self, h: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """h (B, in), x (B, 3) -> Q (B, 3)."""
        z = F.relu(self.state_fc(h))
        # Pass k feeds [z, x_k e_k] to the head's first layer W = [W_z, W_x]: W_z z + b is the same
        # for all passes (computed once), and pass k adds x_k W_x[:, k].
        first = self.head[0]
        w_z, w_x = first.weight[:, : -self.n], first.weight[:, -self.n:]
        shared = F.linear(z, w_z, first.bias)  # (B, hidden)
        pre = shared[:, None, :] + x[:, :, None] * w_x.t()[None]  # (B, 3 passes, hidden)
        q = self.head[1:](pre)  # (B, 3 passes, 3)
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
