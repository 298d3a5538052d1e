"""The three agents behind the trainer's interface: actions, target updates, learning steps, files.

Each runs on the numpy toy crane (4 x 32 lidar) with the smoke profile's tiny networks.
"""

from __future__ import annotations

import io
from dataclasses import replace

import numpy as np
import pytest
import torch

from cranecli.learn.agents import make_agent
from cranecli.learn.config import apply_overrides, profile_config
from cranecli.learn.history import History
from cranecli.learn.networks import Float32Output, mlp
from cranecli.learn.parts import update_precision
from cranecli.learn.policy import load_agent, save_policy
from cranecli.learn.replay import EpisodeReplay
from cranecli.learn.trainer import Trainer, run_episode
from cranecli.world.reward import is_success, reward as reward_fn
from toy import make_toy_env, toy_config

ALGOS = ("hybrid-td3", "td3", "dueling-dqn")
MAX_STEPS = 30


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def small_cfg(algo: str, **kw):
    kw.setdefault("torch_threads", 1)  # the Trainer sets it: 2 threads on a busy 2-core box crawl
    return profile_config("smoke", algo=algo, env=toy_config(MAX_STEPS), **kw)


def new_agent(algo: str, seed: int = 0, **kw):
    torch.manual_seed(seed)
    return make_agent(small_cfg(algo, **kw))


def history_for(agent) -> History:
    env = agent.cfg.env
    return History(agent.cfg.net.history, env.lidar.rows * env.lidar.columns)


def fixed_batch(agent, size: int = 64, episodes: int = 4) -> dict[str, np.ndarray]:
    """One batch drawn from a replay of a few toy episodes (random actions, then the agent's)."""
    cfg = agent.cfg
    env = make_toy_env(agent.action_mode, max_steps=MAX_STEPS)
    hist = history_for(agent)
    rcfg, crane = cfg.env.reward, cfg.env.crane
    replay = EpisodeReplay(5_000, hist.n_lidar, 6, agent.action_dim, cfg.net.history, cfg.her, cfg.gamma,
                           cfg.n_step, reward_fn=lambda a, g, p, c, cost: reward_fn(a, g, p, c, cost, rcfg, crane),
                           success_fn=lambda a, g: is_success(a, g, rcfg), seed=0)
    rng = np.random.default_rng(0)
    for i in range(episodes):
        res = run_episode(env, agent, hist, rng, seed=i, explore=True, random_actions=i < episodes - 1,
                          epsilon=0.3)
        assert res.episode.action.shape[1] == agent.action_dim
        replay.add(res.episode)
    env.close()
    return replay.sample(size)


@pytest.fixture(scope="module", params=ALGOS)
def algo(request):
    return request.param


# ---------------------------------------------------------------------- acting
def test_actions_lie_in_the_env_action_space(algo):
    agent = new_agent(algo)
    env = make_toy_env(agent.action_mode, max_steps=MAX_STEPS)
    assert env.action_mode == agent.action_mode
    hist = history_for(agent)
    obs, _ = env.reset(seed=1)
    hist.reset(obs)
    rng = np.random.default_rng(0)
    for i in range(12):
        if i % 3 == 0:
            action, stored = agent.random_action(rng)
        else:
            action, stored = agent.act(*hist.window(), explore=i % 3 == 1, rng=rng, epsilon=0.5)
        assert env.action_space.contains(action), (algo, action)
        assert isinstance(stored, np.ndarray) and stored.dtype == np.float32
        assert stored.shape == (agent.action_dim,)
        obs, _, term, trunc, _ = env.step(action)
        hist.push(obs)
        if term or trunc:
            obs, _ = env.reset(seed=i)
            hist.reset(obs)
    env.close()


def test_greedy_acting_is_deterministic_and_exploring_is_not(algo):
    agent = new_agent(algo)
    env = make_toy_env(agent.action_mode, max_steps=MAX_STEPS)
    hist = history_for(agent)
    obs, _ = env.reset(seed=2)
    hist.reset(obs)
    win = hist.window()
    greedy = [agent.act(*win, explore=False, rng=np.random.default_rng(i), epsilon=1.0)[1] for i in range(5)]
    assert all(np.array_equal(greedy[0], g) for g in greedy)
    explored = np.array([agent.act(*win, explore=True, rng=np.random.default_rng(i), epsilon=1.0)[1]
                         for i in range(30)])
    assert len(np.unique(explored, axis=0)) > 1
    env.close()


def test_random_actions_cover_the_space():
    rng = np.random.default_rng(0)
    td3 = new_agent("td3")
    xs = np.array([td3.random_action(rng)[1] for _ in range(500)])
    assert xs.min() < -0.9 and xs.max() > 0.9 and abs(xs.mean()) < 0.1
    dqn = new_agent("dueling-dqn")
    ks = np.array([dqn.random_action(rng)[0] for _ in range(500)])
    assert set(ks.tolist()) == set(range(10))


def test_dqn_epsilon_zero_is_greedy():
    agent = new_agent("dueling-dqn")
    env = make_toy_env("discrete", max_steps=MAX_STEPS)
    hist = history_for(agent)
    obs, _ = env.reset(seed=3)
    hist.reset(obs)
    win = hist.window()
    greedy, _ = agent.act(*win, explore=False, rng=np.random.default_rng(0))
    for i in range(10):
        a, _ = agent.act(*win, explore=True, rng=np.random.default_rng(i), epsilon=0.0)
        assert a == greedy
    env.close()


# ---------------------------------------------------------------------- learning
def _target_pairs(agent):
    mods = agent.modules()
    pairs = [(mods[k], mods[k[:-2]]) for k in mods if k.endswith("_t")]
    assert pairs and len(pairs) * 2 == len(mods)
    return pairs


def test_target_networks_move_toward_online_by_polyak(algo):
    agent = new_agent(algo)
    batch = fixed_batch(agent)
    polyak = agent.cfg.polyak
    moved = 0
    for _ in range(agent.cfg.policy_delay):
        before = [[p.detach().clone() for p in t.parameters()] for t, _ in _target_pairs(agent)]
        agent.update(batch)
        changed = any(not torch.equal(b, p) for bs, (t, _) in zip(before, _target_pairs(agent))
                      for b, p in zip(bs, t.parameters()))
        if not changed:
            continue
        moved += 1
        for bs, (t, s) in zip(before, _target_pairs(agent)):
            gap_before = gap_after = 0.0
            for b, pt, ps in zip(bs, t.parameters(), s.parameters()):
                torch.testing.assert_close(pt, polyak * b + (1 - polyak) * ps, atol=1e-6, rtol=1e-5)
                gap_before += float((b - ps).detach().abs().sum())
                gap_after += float((pt - ps).detach().abs().sum())
            assert gap_after < gap_before  # toward the online net ...
            assert gap_after > 0.5 * gap_before  # ... and not all the way
    assert moved >= 1
    # Targets never take gradients.
    assert all(not p.requires_grad for t, _ in _target_pairs(agent) for p in t.parameters())


def test_updates_lower_the_td_loss_on_a_fixed_batch(algo):
    agent = new_agent(algo, lr=1e-2, target_noise=0.0)
    batch = fixed_batch(agent, size=128)
    losses = [agent.update(batch)["critic_loss"] for _ in range(25)]
    assert agent.updates == 25
    assert all(np.isfinite(losses))
    assert np.mean(losses[-3:]) < 0.6 * losses[0], losses


def test_update_returns_finite_float_losses(algo):
    agent = new_agent(algo)
    batch = fixed_batch(agent)
    for _ in range(2):
        out = agent.update(batch)
    assert "critic_loss" in out
    assert all(isinstance(v, float) and np.isfinite(v) for v in out.values())
    batch["reward"] = batch["reward"] * np.nan
    with pytest.raises(FloatingPointError):
        agent.update(batch)


@pytest.mark.parametrize("algo", ["hybrid-td3", "td3"])
def test_a_bfloat16_update_is_close_to_float32_keeps_float32_weights_and_learns(algo):
    ref, low = new_agent(algo, lr=1e-2, target_noise=0.0), new_agent(algo, lr=1e-2, target_noise=0.0)
    low_cfg = replace(low.cfg, update_precision="bfloat16")
    batch = fixed_batch(ref, size=128)
    l_ref = ref.update(batch)["critic_loss"]
    with update_precision(low_cfg):
        assert torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16
        l_low = low.update(batch)["critic_loss"]
    assert l_low == pytest.approx(l_ref, rel=0.05)  # bfloat16 keeps 8 bits of mantissa: about 0.4%
    for m, m2 in zip(ref.modules().values(), low.modules().values()):
        for a, b in zip(m.parameters(), m2.parameters()):
            assert b.dtype == torch.float32
            # Adam's first step moves each weight by about lr either way, so they differ by 2 lr at most
            assert torch.allclose(a, b, atol=2.1e-2)
    with update_precision(low_cfg):
        losses = [low.update(batch)["critic_loss"] for _ in range(25)]
    assert all(np.isfinite(losses)) and np.mean(losses[-3:]) < 0.6 * l_low, losses


def test_the_actor_output_stays_float32_under_autocast_and_keeps_a_gradient_when_saturated():
    torch.manual_seed(0)
    actor = mlp([8, 16, 3], torch.nn.Tanh(), float32_output=True)
    plain = mlp([8, 16, 3], torch.nn.Tanh())
    plain.load_state_dict(actor.state_dict())  # the same parameter names: policies load either way
    x = torch.randn(64, 8) * 20  # pre-activations far beyond tanh's bend
    assert torch.equal(actor(x), plain(x))
    grads = {}
    for name, net in (("float32 output", actor), ("bfloat16 output", plain)):
        xg = x.clone().requires_grad_(True)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            y = net(xg)
        y.sum().backward()
        grads[name] = (y.dtype, xg.grad)
    assert grads["float32 output"][0] == torch.float32 and grads["bfloat16 output"][0] == torch.bfloat16
    # bfloat16's tanh rounds to +-1 and passes exactly 0 back from saturated units; float32 does not
    assert (grads["bfloat16 output"][1] == 0).sum() > (grads["float32 output"][1] == 0).sum()
    assert (grads["float32 output"][1] != 0).all()
    assert isinstance(make_agent(small_cfg("hybrid-td3")).actor, Float32Output)


def test_the_trainer_updates_at_the_configured_precision(tmp_path):
    seen = []
    for precision in ("float32", "bfloat16"):
        cfg = small_cfg("hybrid-td3", update_precision=precision, epochs=1)
        (tmp_path / precision).mkdir()
        tr = Trainer(cfg, tmp_path / precision, env=make_toy_env("hybrid", max_steps=MAX_STEPS), eval_env=None)
        plain = tr.agent.update

        def spy(batch, plain=plain):
            seen.append((precision, torch.is_autocast_enabled("cpu")))
            return plain(batch)

        tr.agent.update = spy
        tr.run()
        tr.close()
    assert ("float32", True) not in seen and ("bfloat16", False) not in seen
    assert {p for p, _ in seen} == {"float32", "bfloat16"}
    assert not torch.is_autocast_enabled("cpu")


def test_the_default_hybrid_takes_bfloat16_only_on_a_cpu_with_bfloat16_arithmetic(monkeypatch):
    import cranecli.learn.config as config

    for native in (True, False):
        monkeypatch.setattr(config, "native_bfloat16", lambda native=native: native)
        assert profile_config("default").update_precision == ("bfloat16" if native else "float32")
        assert {profile_config("default", algo=a).update_precision for a in ("td3", "dueling-dqn")} == {"float32"}
        assert {profile_config(p).update_precision for p in ("smoke", "paper")} == {"float32"}
        # a setting on the command line wins over the machine's choice, both ways
        assert profile_config("default", update_precision="float32").update_precision == "float32"
        assert apply_overrides(profile_config("default"), ["update_precision=float32"]).update_precision == "float32"
        assert apply_overrides(profile_config("smoke"), ["update_precision=bfloat16"]).update_precision == "bfloat16"


def test_the_bfloat16_check_reads_the_cpu_flags(monkeypatch, tmp_path, request):
    import builtins

    import cranecli.learn.config as config

    request.addfinalizer(config.native_bfloat16.cache_clear)  # the real CPU's answer for the tests after this one

    plain = builtins.open
    for flags, want in (("fpu avx2 avx512f", False), ("fpu avx512f avx512_bf16", True), ("fpu amx_bf16 amx_tile", True)):
        info = tmp_path / "cpuinfo"
        info.write_text(f"processor\t: 0\nflags\t\t: {flags}\n\nprocessor\t: 1\nflags\t\t: {flags}\n")
        monkeypatch.setattr(builtins, "open", lambda f, *a, info=info, **k: plain(info if f == "/proc/cpuinfo" else f, *a, **k))
        config.native_bfloat16.cache_clear()  # read once per process: cleared to read each fake
        assert config.native_bfloat16() is want
    monkeypatch.setattr(builtins, "open", lambda f, *a, **k: plain(tmp_path / "missing", *a, **k))
    config.native_bfloat16.cache_clear()
    assert config.native_bfloat16() is False


def test_the_precision_timing_alternates_and_runs_each_side_in_its_precision():
    from cranecli.throughput import precision_update_ms

    class Recorder:
        def __init__(self):
            self.seen = []

        def update(self, batch):
            self.seen.append((batch, torch.is_autocast_enabled("cpu")))

    agent, cfg, n = Recorder(), small_cfg("hybrid-td3"), iter(range(10**6))
    ms = precision_update_ms(agent, cfg, lambda: next(n), repeats=2, updates=4)
    assert set(ms) == {"float32", "bfloat16"} and all(v > 0 for v in ms.values())
    # 3 warm-up updates per side, then per repeat 4 float32 updates followed by 4 bfloat16 ones
    modes = [on for _, on in agent.seen]
    assert modes == [False] * 3 + [True] * 3 + ([False] * 4 + [True] * 4) * 2
    assert [b for b, _ in agent.seen] == list(range(22))  # a fresh batch for every update
    assert not torch.is_autocast_enabled("cpu")


# ---------------------------------------------------------------------- files
def _windows(agent, n: int = 6):
    env = make_toy_env(agent.action_mode, max_steps=MAX_STEPS)
    hist = history_for(agent)
    obs, _ = env.reset(seed=4)
    hist.reset(obs)
    rng = np.random.default_rng(0)
    out = []
    for _ in range(n):
        out.append(tuple(np.copy(x) for x in hist.window()))
        a, _ = agent.random_action(rng)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break
        hist.push(obs)
    env.close()
    return out


def test_policy_file_round_trip_gives_identical_actions(algo, tmp_path):
    agent = new_agent(algo)
    batch = fixed_batch(agent)
    for _ in range(3):
        agent.update(batch)  # weights that differ from any fresh init
    save_policy(agent, tmp_path)
    reloaded, meta = load_agent(tmp_path)
    assert meta["algo"] == algo and reloaded.name == algo
    rng = np.random.default_rng(0)
    for win in _windows(agent):
        _, s1 = agent.act(*win, explore=False, rng=rng)
        _, s2 = reloaded.act(*win, explore=False, rng=rng)
        np.testing.assert_array_equal(s1, s2)


def test_hybrid_greedy_choice_reads_both_critics_and_exploring_reads_q1():
    """Greedy: argmax_k min(Q1_k, Q2_k) at the actor's speeds; exploring (no noise, epsilon 0): Q1 alone;
    the shield's candidates are scored by the greedy values."""
    agent = new_agent("hybrid-td3", explore_noise=0.0)
    batch = fixed_batch(agent)
    for _ in range(3):
        agent.update(batch)
    seen_both = seen_one = 0
    for win in _windows(agent, 12):
        lid, vec = agent.inputs.tensors(*(w[None] for w in win))
        with torch.inference_mode():
            h = agent.encoder(lid, vec)
            x = agent.speed_map(agent.actor(h))
            q1, q2 = agent.q1(h, x)[0], agent.q2(h, x)[0]
        (k_greedy, _), _ = agent.act(*win, explore=False, rng=np.random.default_rng(0))
        (k_explore, _), _ = agent.act(*win, explore=True, rng=np.random.default_rng(0), epsilon=0.0)
        assert k_greedy == int(torch.min(q1, q2).argmax()) and k_explore == int(q1.argmax())
        _, scores, tiers = agent.candidates(*win)
        np.testing.assert_allclose(scores[tiers == 0], torch.min(q1, q2).numpy(), atol=1e-5)
        seen_both += int(k_greedy != int(q1.argmax()))
        seen_one += 1
    assert seen_one >= 6 and seen_both >= 1  # the two rules do differ on some of these windows


def test_a_hybrid_policy_file_without_q2_decides_by_q1(tmp_path):
    """Policy files written before the greedy choice read Q2 hold encoder, q1 and actor only."""
    from safetensors.torch import load_file, save_file

    agent = new_agent("hybrid-td3")
    batch = fixed_batch(agent)
    for _ in range(3):
        agent.update(batch)
    save_policy(agent, tmp_path)
    tensors = load_file(str(tmp_path / "policy.safetensors"))
    assert any(k.startswith("q2.") for k in tensors)
    save_file({k: v for k, v in tensors.items() if not k.startswith("q2.")}, str(tmp_path / "policy.safetensors"))
    old, _ = load_agent(tmp_path)
    assert not old.decides_by_twins and old.decision == "argmax_k Q1_k at the actor's speeds"
    assert agent.decision == "argmax_k min(Q1_k, Q2_k) at the actor's speeds"
    for win in _windows(agent):
        lid, vec = agent.inputs.tensors(*(w[None] for w in win))
        with torch.inference_mode():
            h = agent.encoder(lid, vec)
            k_q1 = int(agent.q1(h, agent.speed_map(agent.actor(h))).argmax())
        (k, _), _ = old.act(*win, explore=False, rng=np.random.default_rng(0))
        assert k == k_q1


def _critic_loss_by_hand(agent, batch, seed: int) -> float:
    """The critic loss of the next update, written out: both heads regress on r + disc * min(Q1', Q2')
    of the target heads (for the hybrid, of the best operation k)."""
    cfg = agent.cfg
    lid, vec = agent.inputs.batch(batch, "obs_")
    nlid, nvec = agent.inputs.batch(batch, "next_")
    act = torch.as_tensor(batch["action"])
    r, disc = torch.as_tensor(batch["reward"]), torch.as_tensor(batch["discount"])
    torch.manual_seed(seed)  # the target policy's smoothing noise, drawn as the update draws it
    with torch.no_grad():
        hn = agent.encoder_t(nlid, nvec)
        un = agent.actor_t(hn)
        un = un + (torch.randn_like(un) * cfg.target_noise).clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
        h = agent.encoder(lid, vec)
        if agent.name == "hybrid-td3":
            xn = agent.speed_map(un.clamp(-1, 1))
            qn = torch.stack([q(hn, xn) for q in (agent.nets.q1_t, agent.nets.q2_t)]).min(0).values.max(1).values
            k = act[:, 0].long()[:, None]
            qs = [q(h, act[:, 1:]).gather(1, k).squeeze(1) for q in (agent.q1, agent.q2)]
        else:
            qn = torch.stack([q(hn, un.clamp(-1, 1)) for q in (agent.nets.q1_t, agent.nets.q2_t)]).min(0).values
            qs = [q(h, act) for q in (agent.q1, agent.q2)]
        y = r + disc * qn
        return float(sum(((q - y) ** 2).mean() for q in qs))


@pytest.mark.parametrize("name", ["hybrid-td3", "td3"])
def test_both_critics_learn_and_the_target_takes_their_min(name, tmp_path):
    agent = new_agent(name)
    assert {"q1", "q2", "q1_t", "q2_t"} <= set(agent.modules()) and agent.q1 is not agent.q2
    assert sum(p.numel() for p in agent.nets.critic_params) == sum(
        p.numel() for m in (agent.encoder, agent.q1, agent.q2) for p in m.parameters())
    batch = fixed_batch(agent)
    agent.update(batch)  # the targets differ from the online heads after the first actor step
    agent.update(batch)
    before = [p.detach().clone() for p in agent.q2.parameters()]
    expected = _critic_loss_by_hand(agent, batch, seed=7)
    torch.manual_seed(7)
    assert agent.update(batch)["critic_loss"] == pytest.approx(expected, rel=1e-5)
    assert any(not torch.equal(b, p) for b, p in zip(before, agent.q2.parameters()))  # q2 trained


def test_checkpoint_state_round_trips(algo):
    agent = new_agent(algo)
    batch = fixed_batch(agent)
    for _ in range(3):
        agent.update(batch)
    buf = io.BytesIO()
    torch.save({**{f"module.{k}": m.state_dict() for k, m in agent.modules().items()},
                **{f"optim.{k}": o.state_dict() for k, o in agent.optimizers().items()}}, buf)
    buf.seek(0)
    blob = torch.load(buf, weights_only=True)
    other = new_agent(algo, seed=1)
    for k, m in other.modules().items():
        m.load_state_dict(blob[f"module.{k}"])
    for k, o in other.optimizers().items():
        o.load_state_dict(blob[f"optim.{k}"])
    other.updates = agent.updates
    for (k, m), (_, m2) in zip(agent.modules().items(), other.modules().items()):
        for (n, a), (_, b) in zip(m.state_dict().items(), m2.state_dict().items()):
            assert torch.equal(a, b), (k, n)
    # The restored agent continues exactly like the original (optimiser moments included).
    torch.manual_seed(7)
    l1 = agent.update(batch)
    torch.manual_seed(7)
    l2 = other.update(batch)
    assert l1 == l2
    for m, m2 in zip(agent.modules().values(), other.modules().values()):
        for a, b in zip(m.parameters(), m2.parameters()):
            assert torch.equal(a, b)


def test_trainer_runs_each_agent_on_the_toy(algo, tmp_path):
    cfg = small_cfg(algo)
    mode = make_agent(cfg).action_mode
    tr = Trainer(cfg, tmp_path, env=make_toy_env(mode, max_steps=MAX_STEPS),
                 eval_env=make_toy_env(mode, held_out=2, max_steps=MAX_STEPS))
    st = tr.run()
    tr.close()
    assert st.episode == cfg.total_episodes and len(st.evals) == cfg.epochs
    assert (tmp_path / "policy.safetensors").exists() and (tmp_path / "checkpoints" / "last").exists()


def test_unrolled_lstm_used_for_acting_equals_torch_lstm():
    """With and without grad the encoder computes nn.LSTM's function (tests/test_fast_path.py
    checks every path, acting's cached gates included, against the plain torch.nn modules)."""
    from cranecli.learn.networks import Encoder
    from cranecli.learn.config import NetConfig

    torch.manual_seed(0)
    enc = Encoder(NetConfig(channels=(4, 8, 8), lstm_hidden=16, history=3), 16, 128, 18)
    lid, vec = torch.rand(2, 3, 16 * 128), torch.randn(2, 3, 18)
    fused = enc(lid, vec)  # grad enabled: nn.LSTM
    with torch.no_grad():
        unrolled = enc(lid, vec)
    assert torch.allclose(fused, unrolled, atol=1e-6)
    assert not torch.equal(enc(lid[:1], vec[:1]), enc(lid[1:], vec[1:]))


def test_goal_features_at_each_scale_and_the_one_step_speed():
    """Scale 1 is the speed that lands the last step exactly (the env moves x_k max steps)."""
    from cranecli.learn.networks import goal_feature_dim, goal_features

    max_step = torch.tensor([np.radians(3.0), 2.0, 2.0], dtype=torch.float32)
    ach = torch.tensor([[[1.0, 10.0, 4.0]]])
    goal = torch.tensor([[1.0 + np.radians(1.5), 13.0, 3.1]], dtype=torch.float32)
    f = goal_features(ach, goal, max_step, (25.0, 5.0, 1.0))[0, 0]
    assert f.shape == (goal_feature_dim((25.0, 5.0, 1.0)),) == (15,)
    d = goal[0] - ach[0, 0]
    assert torch.allclose(f[:3], torch.sign(d))
    assert torch.allclose(f[3:6], d / (25 * max_step))
    assert torch.allclose(f[6:9], d / (5 * max_step))
    assert torch.allclose(f[9:12], torch.tensor([0.5, 1.0, -0.45]))  # 3 m of trolley clips at 1 step
    old = goal_features(ach, goal, max_step)  # (25, 5): the layout of runs saved before scale 1
    assert torch.equal(old[0, 0], torch.cat([f[:9], f[12:]]))
    # every profile takes the 1-step scale; the agent's input width follows the config
    for profile in ("smoke", "default", "paper"):
        cfg = profile_config(profile)
        assert cfg.net.goal_scales == (25.0, 5.0, 1.0)
        assert make_agent(cfg).inputs.vec_dim == 6 + 15
        cfg = apply_overrides(cfg, ["net.goal_scales=[25,5]"])
        assert make_agent(cfg).inputs.vec_dim == 6 + 12
