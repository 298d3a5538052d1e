"""Throughput figures for `crane bench`: the simulator's and the learner's.

Timings are medians over repeats (the machine is shared and noisy). Simulator figures (env steps,
lidar scans, clearance checks) run single-process on one core.

Decision time: one deterministic action from a history window, batch 1, one thread (the planner's
per-step cost on one CPU core), each window one new scan after the last, as in an episode; the
shielded decision adds scoring the candidates and the shield's check of every lidar return. Update
time: one optimisation step of the default profile's hybrid agent on a full-size batch (every
network and the replay sampling included), at the profile's precision (`update_ms`) and at each
precision (`update_float32_ms`, `update_bfloat16_ms`), alternating. Dense rate: a fixed float32 matmul on the update's
threads, so `update_ms * dense_gflops` compares update speed across machines (a machine twice as
fast at dense arithmetic halves update_ms).
"""

from __future__ import annotations

import os
import statistics
import time
from dataclasses import replace
from typing import Callable

import numpy as np
import torch

from .learn.agents import make_agent
from .learn.config import UPDATE_PRECISIONS, profile_config
from .learn.parts import update_precision
from .learn.replay import Episode, EpisodeReplay
from .world.config import EnvConfig
from .world.env import TowerCraneEnv
from .world.reward import is_success, reward
from .world.safety import LidarShield
from .world.tasks import GeneratedTasks


def _median_ms(fn: Callable[[], None], n: int, repeats: int) -> float:
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        runs.append((time.perf_counter() - t) / n * 1e3)
    return statistics.median(runs)


def bench_env(world_set: str | None = None, steps: int = 1500, repeats: int = 3, seed: int = 0,
              action_mode: str = "hybrid") -> dict[str, float]:
    """Steps per second of the full env (lidar 128 x 16, all obstacles) under random actions."""
    tasks = GeneratedTasks.over(world_set) if world_set else None
    env = TowerCraneEnv(tasks, action_mode=action_mode, config=EnvConfig())
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    rates = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(steps):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            if term or trunc:
                env.reset()
        rates.append(steps / (time.perf_counter() - t))
    scene = env.scene
    joints = env.joints.copy()
    out = {
        "env_steps_per_s": statistics.median(rates),
        "lidar_scan_ms": _median_ms(lambda: scene.scan(joints), 300, repeats),
        "clearance_ms": _median_ms(scene.clearance, 1000, repeats),
        "lidar_rays": float(env.n_lidar),
        "obstacles": float(env.world.n_obstacles),
    }
    env.close()
    return out


def pin_one_core() -> set[int] | None:
    """Run on one core (Linux), so the figure is per core, not per machine; returns the old set."""
    if hasattr(os, "sched_setaffinity"):
        try:
            old = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {sorted(old)[0]})
            return old
        except OSError:
            pass
    return None


def restore_cores(old: set[int] | None) -> None:
    if old and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, old)


def synthetic_replay(cfg, agent, rng: np.random.Generator) -> EpisodeReplay:
    """A replay of 20 random 100-step episodes shaped for `cfg` and `agent`: what the update benchmarks
    sample from (the update's cost does not depend on what the transitions hold)."""
    env = cfg.env
    n = env.lidar.rows * env.lidar.columns
    rb = EpisodeReplay(20_000, n, env.state_dim, agent.action_dim, cfg.net.history, cfg.her, cfg.gamma, cfg.n_step,
                       lambda a, g, p, c, cost: reward(a, g, p, c, cost, env.reward, env.crane),
                       lambda a, g: is_success(a, g, env.reward), seed=0)
    for _ in range(20):
        T = 100
        ach = np.c_[rng.uniform(0, 3, T + 1), rng.uniform(0, 40, T + 1), rng.uniform(0, 40, T + 1)]
        act = np.c_[rng.integers(0, 3, T), rng.uniform(-1, 1, (T, 3))][:, : agent.action_dim]
        rb.add(Episode(rng.random((T + 1, n)), rng.random((T + 1, env.state_dim)).astype(np.float32), ach.astype(np.float32),
                       ach[-1].astype(np.float32), act.astype(np.float32), np.zeros(T, bool),
                       np.full(T, 0.05, np.float32)))
    return rb


def dense_gflops(threads: int, size: int = 2048, repeats: int = 3) -> float:
    """GFLOP/s of a size^3 float32 matmul on `threads` torch threads (median of `repeats`)."""
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    gen = torch.Generator().manual_seed(0)
    a, b = torch.rand(size, size, generator=gen), torch.rand(size, size, generator=gen)
    a @ b  # warm-up
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        runs.append(2 * size ** 3 / (time.perf_counter() - t) / 1e9)
    torch.set_num_threads(old)
    return statistics.median(runs)


def precision_update_ms(agent, cfg, batch: Callable[[], dict], repeats: int, updates: int = 10) -> dict[str, float]:
    """Median ms per update of `agent` at each of UPDATE_PRECISIONS, each update in its own precision
    context as the trainer runs it. The precisions alternate within every repeat so that the
    machine's load falls on both alike; a few updates at each first, as oneDNN picks its kernels on
    first use. `batch()` gives each update's batch (a fresh replay sample, or a fixed list cycled)."""
    sides = {p: replace(cfg, update_precision=p) for p in UPDATE_PRECISIONS}

    def ms(c, n: int) -> float:
        t = time.perf_counter()
        for _ in range(n):
            b = batch()
            with update_precision(c):
                agent.update(b)
        return (time.perf_counter() - t) / n * 1e3

    for c in sides.values():
        ms(c, 3)
    runs: dict[str, list[float]] = {p: [] for p in sides}
    for _ in range(repeats):
        for p, c in sides.items():
            runs[p].append(ms(c, updates))
    return {p: statistics.median(v) for p, v in runs.items()}


def bench_learn(repeats: int = 3, algo: str = "hybrid-td3", pinned=None) -> dict[str, float]:
    """Decision time (one thread) first; then `pinned()` (if given) releases a one-core pin, and the
    update runs with the profile's torch threads."""
    cfg = profile_config("default", algo=algo)
    rng = np.random.default_rng(0)
    threads = torch.get_num_threads()
    agent = make_agent(cfg, "cpu")
    rb = synthetic_replay(cfg, agent, rng)
    H, n = cfg.net.history, cfg.env.lidar.rows * cfg.env.lidar.columns
    win = (rng.random((H, n)).astype(np.float32), rng.random((H, cfg.env.state_dim)).astype(np.float32),
           np.tile([1.0, 20.0, 5.0], (H, 1)).astype(np.float32), np.array([2.0, 30.0, 3.0], np.float32))

    # Acting slides its window by one new scan a step (and reuses work on the scans it has seen),
    # so each decision here does too: window i holds scans i .. i + H - 1 of 200 + H random scans.
    scans = rng.random((200 + H, n)).astype(np.float32)

    def window(i: int) -> tuple:
        return (scans[i:i + H], *win[1:])

    torch.set_num_threads(1)
    for i in range(20):
        agent.act(*window(i), explore=False, rng=rng)
    decisions = []
    for _ in range(repeats):
        t = time.perf_counter()
        for i in range(200):
            agent.act(*window(i), explore=False, rng=rng)
        decisions.append((time.perf_counter() - t) / 200 * 1e3)
    # The same decision behind the lidar shield: candidates scored, every return of a full scan
    # (a random window hits on all 2048 rays: the worst case) checked against each move.
    shield = LidarShield(cfg.env, 0.5)
    scan = win[0][-1].reshape(cfg.env.lidar.rows, cfg.env.lidar.columns) * cfg.env.lidar.max_range

    def shielded(i: int) -> None:
        actions, scores, tiers = agent.candidates(*window(i))
        shield.choose(scan, win[2][-1], agent.action_mode, actions, scores, tiers)

    shielded_ms = []
    for _ in range(repeats):
        t = time.perf_counter()
        for i in range(200):
            shielded(i)
        shielded_ms.append((time.perf_counter() - t) / 200 * 1e3)

    if pinned is not None:
        pinned()
    torch.set_num_threads(cfg.torch_threads)
    times = precision_update_ms(agent, cfg, lambda: rb.sample(cfg.batch_size), repeats)
    dense = dense_gflops(cfg.torch_threads)
    torch.set_num_threads(threads)
    return {"decision_ms": statistics.median(decisions),
            "shielded_decision_ms": statistics.median(shielded_ms), "update_ms": times[cfg.update_precision],
            "update_float32_ms": times["float32"], "update_bfloat16_ms": times["bfloat16"],
            "update_batch": float(cfg.batch_size), "update_threads": float(cfg.torch_threads),
            "replay_bytes_per_step": rb.bytes_per_step(), "dense_gflops": dense}
