"""The fast networks compute the plain torch.nn function: forward values and gradients.

The reference below is the straightforward form (F.pad circular + zero padding, NCHW nn.Conv2d, the
nn.LSTM module itself, the multi-pass critic's three whole passes); each agent is built twice from one seed, one with its encoders' forward
swapped for the reference, and both take the same updates on fixed batches (the default profile's
networks on the full 16 x 128 lidar, and the smoke networks on the toy). Acting (batch 1, cached
lidar gates) is checked against the reference too, also after the weights changed.
"""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from cranecli.learn.agents import make_agent
from cranecli.throughput import synthetic_replay
from cranecli.learn.config import profile_config
from cranecli.learn.dueling_dqn import ResidualTrunk
from cranecli.learn.networks import Encoder, LidarTrunk, MultiPassQ

from test_agents import ALGOS, fixed_batch, small_cfg


# ---------------------------------------------------------------------- the reference
def _pad_same(x: torch.Tensor, ka: int, kr: int) -> torch.Tensor:
    """x (N, C, azimuth, rows): circular in azimuth, zeros in rows, front (k - 1) // 2."""
    pa, pr = (ka - 1) // 2, (kr - 1) // 2
    x = F.pad(x, (0, 0, pa, ka - 1 - pa), mode="circular")
    return F.pad(x, (pr, kr - 1 - pr, 0, 0))


def reference_trunk(trunk, lidar: torch.Tensor) -> torch.Tensor:
    x = lidar.view(-1, trunk.rows, trunk.cols).transpose(1, 2).unsqueeze(1)  # (N, 1, cols, rows)
    if isinstance(trunk, LidarTrunk):
        for conv in trunk.convs:
            x = F.relu(conv(_pad_same(x, *conv.kernel_size)))
        return x.flatten(1)
    assert isinstance(trunk, ResidualTrunk)
    x = F.relu(trunk.stem(_pad_same(x, *trunk.stem.kernel_size)))
    for block in trunk.blocks:
        y = F.relu(block.conv1(_pad_same(x, 3, 3)))
        y = block.conv2(_pad_same(y, 3, 3))
        x = F.relu(y + block.proj(x))
    return x.flatten(1)


def reference_forward(enc: Encoder, lidar: torch.Tensor, vec: torch.Tensor) -> torch.Tensor:
    B, H = lidar.shape[:2]
    f = reference_trunk(enc.trunk, lidar.reshape(B * H, -1)).view(B, H, -1)
    h = F.relu(enc.lstm(torch.cat([f, vec], dim=-1))[0][:, -1])
    return torch.cat([h, vec[:, -1]], dim=-1) if enc.skip else h


def reference_multipass(q: MultiPassQ, h: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """MP-DQN as written: every pass through the whole head on [z, x masked to x_k]."""
    B = h.shape[0]
    z = F.relu(q.state_fc(h))
    xm = x[:, None, :] * q.eye[None]
    zz = z[:, None, :].expand(B, q.n, z.shape[-1])
    return torch.diagonal(q.head(torch.cat([zz, xm], dim=-1)), dim1=1, dim2=2)


def with_reference_encoders(agent):
    for name, m in agent.modules().items():
        if name.startswith("encoder"):
            m.forward = types.MethodType(reference_forward, m)
        if isinstance(m, MultiPassQ):
            m.forward = types.MethodType(reference_multipass, m)
    return agent


# ---------------------------------------------------------------------- helpers
def _close(a: torch.Tensor, b: torch.Tensor, rel: float = 2e-4) -> bool:
    """Equal within float rounding, relative to the tensor's scale."""
    a, b = a.detach(), b.detach()
    return float((a - b).abs().max()) <= rel * float(b.abs().max()) + 1e-7


def _grads(agent) -> dict[str, torch.Tensor]:
    return {f"{k}.{n}": p.grad.clone() for k, m in agent.modules().items()
            for n, p in m.named_parameters() if p.grad is not None}


def _pair(cfg):
    torch.manual_seed(0)
    fast = make_agent(cfg)
    torch.manual_seed(0)
    ref = with_reference_encoders(make_agent(cfg))
    return fast, ref


def _default_batches(algo: str, n: int):
    cfg = profile_config("default", algo=algo)
    fast, ref = _pair(cfg)
    rb = synthetic_replay(cfg, fast, np.random.default_rng(0))
    return fast, ref, [rb.sample(32) for _ in range(n)]


def _toy_batches(algo: str, n: int):
    fast, ref = _pair(small_cfg(algo))
    return fast, ref, [fixed_batch(fast, size=64)] * n


@pytest.fixture(params=["default", "toy"])
def setting(request):
    return request.param


# ---------------------------------------------------------------------- tests
@pytest.mark.parametrize("algo", ALGOS)
def test_updates_equal_the_plain_torch_nn_reference(algo, setting):
    """Losses and every gradient of two updates (the second one also trains the TD3 actors)."""
    fast, ref, batches = (_default_batches if setting == "default" else _toy_batches)(algo, 2)
    for i, batch in enumerate(batches):
        torch.manual_seed(i)
        out_fast = fast.update(batch)
        torch.manual_seed(i)
        out_ref = ref.update(batch)
        assert out_fast.keys() == out_ref.keys()
        for k in out_ref:
            assert out_fast[k] == pytest.approx(out_ref[k], rel=1e-4, abs=1e-6), (i, k)
        g_fast, g_ref = _grads(fast), _grads(ref)
        assert g_fast.keys() == g_ref.keys() and any(k.startswith("encoder.trunk") for k in g_ref)
        bad = [k for k in g_ref if not _close(g_fast[k], g_ref[k])]
        assert not bad, (i, bad)


@pytest.mark.parametrize("algo", ALGOS)
def test_encoder_forward_and_acting_equal_the_reference(algo):
    """Batch forward with and without grad, and acting's cached per-scan gates before and after
    the weights change (an update, then a load of other weights)."""
    fast, ref, batches = _default_batches(algo, 1)
    enc, enc_ref = fast.encoder, ref.encoder
    lid, vec = fast.inputs.batch(batches[0], "obs_")
    want = reference_forward(enc, lid, vec)
    assert _close(enc(lid, vec), want, 1e-5)
    with torch.no_grad():
        assert _close(enc(lid, vec), want, 1e-5)

    def acting_matches() -> None:
        with torch.inference_mode():
            for i in range(4):  # overlapping windows, as acting sees them: cached scans reused
                w = torch.cat([lid[i, 1:], lid[i + 1, -1:]])[None] if i % 2 else lid[i:i + 1]
                assert _close(enc(w, vec[i:i + 1]), reference_forward(enc, w, vec[i:i + 1]), 1e-5)

    acting_matches()
    assert enc._seen
    # An episode's worth of windows, more scans than the cache holds, one scan (a clear sky) in
    # every window: what stays in the window stays usable.
    clear = torch.ones_like(lid[0, 0])
    scans = [clear if j % 3 == 0 else lid[j % lid.shape[0], j % lid.shape[1]] for j in range(3 * enc.SEEN_MAX)]
    with torch.inference_mode():
        for j in range(len(scans) - lid.shape[1]):
            w = torch.stack(scans[j:j + lid.shape[1]])[None]
            assert _close(enc(w, vec[:1]), reference_forward(enc, w, vec[:1]), 1e-5)
    fast.update(batches[0])  # weights move: the cached gates must not be used
    acting_matches()
    enc.load_state_dict(fast.encoder_t.state_dict())  # weights copied in: the same
    acting_matches()
    assert enc_ref is not enc


def test_policy_weights_keep_their_names_and_shapes():
    """Committed policies and checkpoints load: the state_dict keys are the plain modules'."""
    for algo in ALGOS:
        agent = make_agent(profile_config("default", algo=algo))
        enc = agent.encoder.state_dict()
        assert {"lstm.weight_ih_l0", "lstm.weight_hh_l0", "lstm.bias_ih_l0", "lstm.bias_hh_l0"} <= enc.keys()
        assert not any("seen" in k for k in enc)


def test_smoke_residual_trunk_trains_at_one_thread():
    """The smoke profile's Dueling-DQN trunk (4 stem channels), one torch thread, forward and backward.

    A strided 1x1 conv's channels_last backward with 4 input channels corrupted the heap in oneDNN
    (glibc aborted the process), so the projection skip is a matmul; run in a child process so that a
    regression fails this test instead of killing the test run.
    """
    import subprocess
    import sys
    code = (
        "import torch\n"
        "torch.set_num_threads(1)\n"
        "from cranecli.learn.config import profile_config\n"
        "from cranecli.learn.dueling_dqn import ResidualTrunk\n"
        "cfg = profile_config('smoke', algo='dueling-dqn')\n"
        "t = ResidualTrunk(cfg.net, cfg.env.lidar.rows, cfg.env.lidar.columns)\n"
        "assert cfg.net.channels[0] == 4\n"
        "for n in (2, 64, 128):\n"
        "    for _ in range(10):\n"
        "        t(torch.rand(n, cfg.env.lidar.rows * cfg.env.lidar.columns)).sum().backward()\n"
        "print('trained')\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=900)
    assert done.returncode == 0 and "trained" in done.stdout, done.stderr[-2000:]
