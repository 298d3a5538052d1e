"""The one episode loop, for training and for evaluation: reset, then decide and step to the end.

A driver is anything with `reset(env, obs)` and `act(obs)` (every planner `crane eval` takes, and
the trainer's acting agent). What a caller keeps of an episode (replay arrays, a trial's path) it
records through `watch`, called after the reset and after every step. The loop times the driver's
reset and each decision, which evaluation reports.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np


class Driver(Protocol):
    def reset(self, env: Any, obs: dict) -> None: ...

    def act(self, obs: dict) -> Any: ...


# watch(obs, info, action, reward): after the reset with action None, then after each step.
Watch = Callable[[dict, dict, Any, float], None]


@dataclass
class Played:
    """How an episode ended, and the driver's time."""

    outcome: str  # reached, collision or timeout
    ret: float  # the sum of the rewards
    reset_ms: float
    decide_ms: np.ndarray  # (steps,)


def play(env: Any, driver: Driver, seed: int, options: dict | None = None,
         watch: Watch | None = None) -> Played:
    """Drive one episode of `env` from `reset(seed, options)` until it terminates or truncates."""
    watch = watch or (lambda *_: None)
    obs, info = env.reset(seed=seed, options=options)
    t0 = time.perf_counter_ns()
    driver.reset(env, obs)
    reset_ns = time.perf_counter_ns() - t0
    watch(obs, info, None, 0.0)
    decide_ns, ret, done = [], 0.0, False
    while not done:
        t0 = time.perf_counter_ns()
        action = driver.act(obs)
        decide_ns.append(time.perf_counter_ns() - t0)
        obs, reward, terminated, truncated, info = env.step(action)
        ret += reward
        watch(obs, info, action, reward)
        done = terminated or truncated
    outcome = info["outcome"] if info["outcome"] != "running" else "timeout"  # the env always names it
    return Played(outcome, ret, reset_ns / 1e6, np.array(decide_ns, dtype=np.float64) / 1e6)
