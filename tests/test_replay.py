"""Episode replay with HER: relabelling, n-step returns, histories, memory, state round trip."""

from __future__ import annotations


import numpy as np

from cranecli.learn.config import HERConfig
from cranecli.learn.replay import Episode, EpisodeReplay
from cranecli.world.config import CraneConfig, RewardConfig
from cranecli.world.reward import is_success, reward

RCFG, CRANE = RewardConfig(), CraneConfig()


def make_replay(strategy="future", cap=10_000, n_step=1, history=3, ratio=0.8, seed=0):
    return EpisodeReplay(cap, n_lidar=8, state_dim=6, action_dim=4, history=history,
                         her=HERConfig(strategy=strategy, ratio=ratio),
                         gamma=0.9, n_step=n_step,
                         reward_fn=lambda a, g, p, c, cost: reward(a, g, p, c, cost, RCFG, CRANE),
                         success_fn=lambda a, g: is_success(a, g, RCFG), seed=seed)


def straight_episode(T=20, start=(1.0, 10.0, 0.0), step=(0.0, 1.0, 0.0), goal=(1.0, 40.0, 0.0), tag=0):
    """The load moves 1 m per step along the trolley; frame i's lidar encodes (tag, i)."""
    ach = np.asarray(start) + np.arange(T + 1)[:, None] * np.asarray(step)
    lidar = np.zeros((T + 1, 8))
    lidar[:, 0] = np.arange(T + 1) / 255.0
    lidar[:, 1] = tag / 255.0
    return Episode(lidar=lidar, state=np.zeros((T + 1, 6), np.float32), achieved=ach.astype(np.float32),
                   goal=np.asarray(goal, np.float32), action=np.tile([1, 0, 0.5, 0], (T, 1)).astype(np.float32),
                   collision=np.zeros(T, bool), cost=np.full(T, 0.05, np.float32))


def frame_of(lidar_u8):
    return lidar_u8[..., 0].astype(int), lidar_u8[..., 1].astype(int)


def test_no_her_keeps_goals_and_one_step_rewards_match_the_env_formula():
    rb = make_replay("none")
    rb.add(straight_episode())
    b = rb.sample(256)
    assert not b["relabelled"].any()
    np.testing.assert_allclose(b["goal"], np.tile([1.0, 40.0, 0.0], (256, 1)))
    # 1 m of trolley = 0.5 max steps of progress -> 0.25 * 0.5 - 0.05 cost
    np.testing.assert_allclose(b["reward"], 0.25 * 0.5 - 0.05, atol=1e-6)
    np.testing.assert_allclose(b["discount"], 0.9, atol=1e-6)


def test_her_goals_come_from_the_future_of_the_same_episode():
    rb = make_replay("future", ratio=1.0)
    for tag in range(3):
        rb.add(straight_episode(tag=tag, start=(0.5 * tag + 0.5, 10.0, 0.0)))
    b = rb.sample(512)
    t, tag = frame_of(b["obs_lidar"][:, -1])
    theta_of_tag = 0.5 * tag + 0.5
    np.testing.assert_allclose(b["goal"][:, 0], theta_of_tag, atol=1e-6)  # same episode
    goal_frame = np.rint(b["goal"][:, 1] - 10.0).astype(int)
    assert np.all(goal_frame > t) and np.all(goal_frame <= 20)


def test_near_strategy_stays_within_the_window():
    rb = make_replay("near", ratio=1.0)
    rb.add(straight_episode(T=60, goal=(1.0, 80.0, 0.0)))
    b = rb.sample(1000)
    t, _ = frame_of(b["obs_lidar"][:, -1])
    g = np.rint(b["goal"][:, 1] - 10.0).astype(int)
    assert np.all((g > t) & (g <= t + 15))


def test_priority_schedule_prefers_near_goals_early_then_far():
    rb = make_replay("priority", ratio=1.0)
    rb.add(straight_episode(T=100, goal=(1.0, 200.0, 0.0)))

    def near_share(epoch):
        rb.epoch = epoch
        b = rb.sample(4000)
        t, _ = frame_of(b["obs_lidar"][:, -1])
        g = np.rint(b["goal"][:, 1] - 10.0).astype(int)
        has_far = t + 16 <= 100
        return np.mean((g - t)[has_far] <= 15)

    assert abs(near_share(0) - 0.7) < 0.04
    assert abs(near_share(10) - 0.3) < 0.04


def test_relabelled_success_is_terminal_and_earns_the_bonus():
    rb = make_replay("near", ratio=1.0, n_step=3)
    rb.add(straight_episode(T=30, goal=(1.0, 80.0, 0.0)))
    b = rb.sample(2000)
    t, _ = frame_of(b["obs_lidar"][:, -1])
    g = np.rint(b["goal"][:, 1] - 10.0).astype(int)
    first = g - t == 1  # the goal is reached by the sampled step itself
    assert first.any()
    np.testing.assert_allclose(b["reward"][first], RCFG.goal_bonus)
    np.testing.assert_allclose(b["discount"][first], 0.0)


def test_n_step_return_sums_discounted_rewards_and_bootstraps_after_n():
    rb = make_replay("none", n_step=3)
    rb.add(straight_episode(T=20))
    b = rb.sample(500)
    t, _ = frame_of(b["obs_lidar"][:, -1])
    nt, _ = frame_of(b["next_lidar"][:, -1])
    r1 = 0.25 * 0.5 - 0.05
    inner = t <= 17
    np.testing.assert_allclose(b["reward"][inner], r1 * (1 + 0.9 + 0.81), atol=1e-5)
    np.testing.assert_allclose(b["discount"][inner], 0.9 ** 3, atol=1e-6)
    assert np.all(nt[inner] == t[inner] + 3)
    # Near the end: a timeout is not terminal; bootstrap from the last frame with gamma^m.
    end = t == 19
    if end.any():
        np.testing.assert_allclose(b["discount"][end], 0.9, atol=1e-6)
        assert np.all(nt[end] == 20)


def test_collision_ends_the_return_whatever_the_goal():
    ep = straight_episode(T=5)
    ep.collision[2] = True
    rb = make_replay("future", n_step=3, ratio=1.0)
    rb.add(ep)
    b = rb.sample(500)
    t, _ = frame_of(b["obs_lidar"][:, -1])
    at2 = t == 2
    np.testing.assert_allclose(b["reward"][at2], -RCFG.collision_penalty)
    np.testing.assert_allclose(b["discount"][at2], 0.0)


def test_history_windows_pad_with_the_first_frame():
    rb = make_replay("none", history=3)
    rb.add(straight_episode(T=10))
    b = rb.sample(300)
    frames, _ = frame_of(b["obs_lidar"])
    t = frames[:, -1]
    want = np.maximum(t[:, None] + np.array([-2, -1, 0]), 0)
    np.testing.assert_array_equal(frames, want)


def test_ring_evicts_whole_old_episodes():
    rb = make_replay("none", cap=50)
    for tag in range(5):
        rb.add(straight_episode(T=20, tag=tag))
    assert rb.n_episodes == 2  # 21 slots each: only two fit in 50
    _, tags = frame_of(rb.sample(200)["obs_lidar"][:, -1])
    assert set(np.unique(tags)) <= {3, 4}


def test_memory_is_one_uint8_frame_per_step():
    rb = EpisodeReplay(1000, 2048, 6, 4, 3, HERConfig(), 0.98, 3, lambda *a: 0, lambda *a: 0)
    assert 2048 <= rb.bytes_per_step() < 2048 + 100


def assert_round_trip(rb: EpisodeReplay, fresh: EpisodeReplay, tmp_path) -> None:
    """rb saved to an .npz and loaded into `fresh` samples the same minibatches."""
    np.savez(tmp_path / "r.npz", **rb.state_dict())
    with np.load(tmp_path / "r.npz") as z:
        fresh.load_state_dict({k: z[k] for k in z.files})
    fresh.rng.bit_generator.state = rb.rng.bit_generator.state
    a, b = rb.sample(64), fresh.sample(64)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_state_round_trip(tmp_path):
    rb = make_replay("priority", cap=100)
    for tag in range(6):
        rb.add(straight_episode(T=20, tag=tag))
    assert_round_trip(rb, make_replay("priority", cap=100), tmp_path)
