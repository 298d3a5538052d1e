"""Throughput figures for `crane bench`: environment steps, lidar scans, clearance checks.

Timings are medians over repeats (the machine is shared and noisy); each repeat runs single-process
on one core. Learning figures (decision and update time) are added by `learn.bench`.
"""

from __future__ import annotations

import os
import statistics
import time
from typing import Callable


from .world.config import EnvConfig
from .world.env import TowerCraneEnv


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
    env = TowerCraneEnv(world_set=world_set, action_mode=action_mode, config=EnvConfig())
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
