"""Every number of a training run in one typed object, echoed into `runs/NAME/config.json`.

Profiles: `paper` is the paper's schedule (50 epochs x 25 episodes, batch 256, Adam 1e-3, polyak
0.995, noise 0.1, HER ratio 0.8; meant for a GPU); `default` trains a good policy on the 2-core CPU
machine within the hour; `smoke` runs in seconds for CI.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any

from ..world.config import EnvConfig, from_dict, to_dict

ALGOS = ("hybrid-td3", "td3", "dueling-dqn")
HER_STRATEGIES = ("none", "near", "priority", "future")
PROFILES = ("smoke", "default", "paper")
POLICY_WEIGHTS = ("online", "target")


@dataclass(frozen=True)
class NetConfig:
    """Conv trunk on the lidar (paper: kernels 8x4, 4x2, 3x1 rising to 64 channels, ReLU), then one
    LSTM over a short history of scans joined with the position features, then fully connected layers."""

    channels: tuple[int, int, int] = (16, 32, 64)
    kernels: tuple[tuple[int, int], ...] = ((8, 4), (4, 2), (3, 1))
    strides: tuple[tuple[int, int], ...] = ((4, 2), (2, 2), (2, 2))  # -> 64 x 8 x 2 = 1024 features
    lstm_hidden: int = 256
    hidden: int = 256
    history: int = 3  # scans the LSTM sees (current and 2 before)
    vec_skip: bool = True  # newest state/goal features also bypass the LSTM to the heads
    # Beyond the paper: the nearest obstacle in each of this many azimuth sectors (1 - min range
    # over the sector's rays), joined to each frame's vector; 0 = off (the paper's inputs).
    lidar_sectors: int = 0
    # Scales (in max steps) of the relative goal features (networks.goal_features). Adding 1 (the
    # speed that lands the last step) is an option: it cured the priority run's near-goal timeouts
    # but the near and none runs trained worse with it (README, departures).
    goal_scales: tuple[float, ...] = (25.0, 5.0)


@dataclass(frozen=True)
class HERConfig:
    # `near` trained the best policy here; `priority` is the paper's (README, HER ablation).
    strategy: str = "near"
    ratio: float = 0.8
    near_window: int = 15  # steps after the sampled one that count as "near"
    near_prob_early: float = 0.7
    near_prob_late: float = 0.3
    switch_epoch: int = 10  # the paper: after 10 epochs, prefer farther goals
    # Beyond the paper: a hindsight goal the load already meets at the sampled step (within the goal
    # tolerance) is redrawn, up to REDRAW_TRIES times, else the original goal is kept. Such a state
    # never occurs (the episode would have ended) and teaching "every action reaches the goal" there
    # blurred the critic near the goal. Off in every profile: it trained far worse (README, departures).
    redraw_reached: bool = False


@dataclass(frozen=True)
class TrainConfig:
    algo: str = "hybrid-td3"
    profile: str = "default"
    seed: int = 0
    device: str = "cpu"
    epochs: int = 24
    episodes_per_epoch: int = 25
    max_steps: int = 150
    batch_size: int = 128
    updates_per_episode: int = 20
    warmup_episodes: int = 20  # random actions first: the initial actor barely moves the load
    buffer_steps: int = 200_000
    lr: float = 1e-3
    gamma: float = 0.98
    n_step: int = 3
    # The paper's 0.995 (profile `paper`); the default's 0.99 moves the targets twice as fast, which
    # learned sooner on the toy task within a CPU budget (README, departures).
    polyak: float = 0.99
    policy_delay: int = 2
    explore_noise: float = 0.1
    target_noise: float = 0.1
    target_noise_clip: float = 0.3
    # Exploration over the operation k (hybrid) or the discrete action (DQN): epsilon decays
    # linearly from start to end over the first `epsilon_decay_episodes` episodes.
    epsilon_start: float = 0.3
    epsilon_end: float = 0.05
    epsilon_decay_episodes: int = 300
    # Options beyond the paper, off in every profile (both trained worse, README, departures): an
    # epsilon step of the hybrid agent also draws its speeds uniformly (P-DQN's random action), and
    # the TD3 actors' loss adds this weight times the squared pre-tanh activation.
    epsilon_random_speed: bool = False
    actor_preact_penalty: float = 0.0
    grad_clip: float = 10.0
    # Which weights the policy file (and the per-epoch held-out evaluation) holds: "online", the
    # networks the optimiser steps (what every run before session 5 saved, hence the default when an
    # old config is read), or "target", their Polyak averages. The profiles take "target": the same
    # training gave 85.7% instead of 71.2% (default, priority) and 89.3% instead of 71.0% (README).
    policy_weights: str = "online"
    # Validation lifts evaluated (deterministic policy) at each epoch end: 60 is every lift of the
    # default val/ once (6 sites x 10 lifts). For the hybrid reference policy the lift draw leaves a
    # 95% margin of +-0.09 at 60 lifts against +-0.13 at 30; the 60 cost 8.8 s per epoch (README).
    eval_tasks: int = 60
    torch_threads: int = 2
    net: NetConfig = field(default_factory=NetConfig)
    her: HERConfig = field(default_factory=HERConfig)
    env: EnvConfig = field(default_factory=EnvConfig)

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @staticmethod
    def from_dict(data: dict[str, Any]) -> "TrainConfig":
        return from_dict(TrainConfig, data)

    @property
    def total_episodes(self) -> int:
        return self.epochs * self.episodes_per_epoch


def profile_config(profile: str, **overrides: Any) -> TrainConfig:
    """The named profile with `overrides` (top-level fields; `her_strategy` sets her.strategy)."""
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}: choose one of {', '.join(PROFILES)}")
    # The jib-frame scan (env.lidar.frame=jib) and the sector features (net.lidar_sectors=16) are
    # options, off in every profile: together they lifted continuous TD3 but the hybrid agent
    # stalled with them (README, departures).
    base = TrainConfig(profile=profile, policy_weights="target")
    if profile == "paper":
        base = replace(base, epochs=50, episodes_per_epoch=25, batch_size=256, updates_per_episode=40,
                       buffer_steps=1_000_000, eval_tasks=60, device="cuda", polyak=0.995,
                       net=replace(base.net, history=4))
    elif profile == "smoke":
        base = replace(base, epochs=2, episodes_per_epoch=3, max_steps=30, batch_size=16,
                       updates_per_episode=2, warmup_episodes=2, buffer_steps=5_000, eval_tasks=2,
                       torch_threads=1,
                       epsilon_decay_episodes=4,
                       net=replace(base.net, channels=(4, 8, 8), lstm_hidden=32, hidden=32, history=2),
                       env=replace(base.env, max_steps=30))
    her = base.her
    if "her_strategy" in overrides:
        her = replace(her, strategy=overrides.pop("her_strategy"))
    if her.strategy not in HER_STRATEGIES:
        raise ValueError(f"unknown HER strategy {her.strategy!r}: choose one of {', '.join(HER_STRATEGIES)}")
    cfg = replace(base, her=her, **{k: v for k, v in overrides.items() if v is not None})
    if cfg.algo not in ALGOS:
        raise ValueError(f"unknown algorithm {cfg.algo!r}: choose one of {', '.join(ALGOS)}")
    return _sync_max_steps(cfg)


def _sync_max_steps(cfg: TrainConfig) -> TrainConfig:
    """The trainer's episode limit is the env's: one number, kept equal in both places."""
    if cfg.env.max_steps != cfg.max_steps:
        cfg = replace(cfg, env=replace(cfg.env, max_steps=cfg.max_steps))
    return cfg


def apply_overrides(cfg: TrainConfig, items: list[str] | tuple[str, ...]) -> TrainConfig:
    """`cfg` with dotted `key=value` settings applied (e.g. `env.reward.proximity_penalty=0.3`).

    Every number of a run lives in the config, so every one can be set for an ablation without a new
    flag; the value is parsed as JSON when it can be (numbers, booleans, lists) and coerced to the
    type the field already holds. Raises ValueError naming the bad key or value.
    """
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        cfg = _set_path(cfg, key.strip().split("."), raw.strip(), key.strip())
    return _sync_max_steps(cfg)


def _set_path(obj: Any, path: list[str], raw: str, full: str) -> Any:
    names = [f.name for f in fields(obj)]
    head = path[0]
    if head not in names:
        raise ValueError(f"unknown setting {full!r}: {type(obj).__name__} has {', '.join(names)}")
    current = getattr(obj, head)
    if len(path) > 1:
        if not is_dataclass(current):
            raise ValueError(f"unknown setting {full!r}: {head} is a value, not a group")
        return replace(obj, **{head: _set_path(current, path[1:], raw, full)})
    if is_dataclass(current):
        raise ValueError(f"setting {full!r} is a group: set one of its fields ({full}.<name>)")
    return replace(obj, **{head: _coerce(current, raw, full)})


def _coerce(current: Any, raw: str, full: str) -> Any:
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    kind = type(current)
    try:
        if kind is bool:
            if not isinstance(value, bool):
                raise TypeError
            return value
        if kind is int:
            if isinstance(value, bool) or not float(value).is_integer():
                raise TypeError
            return int(value)
        if kind is float:
            if isinstance(value, bool):
                raise TypeError
            out = float(value)
            if out != out or out in (float("inf"), float("-inf")):
                raise TypeError
            return out
        if kind is tuple:
            if not isinstance(value, list):
                raise TypeError
            return tuple(tuple(v) if isinstance(v, list) else v for v in value)
        return str(value) if kind is str else value
    except (TypeError, ValueError):
        raise ValueError(f"setting {full}={raw!r}: expected {kind.__name__}") from None


def validate(cfg: TrainConfig) -> TrainConfig:
    """Refuse a config that cannot train, before anything is written (ValueError naming the setting)."""
    checks = [
        (cfg.epochs >= 1, "epochs must be >= 1"),
        (cfg.episodes_per_epoch >= 1, "episodes_per_epoch must be >= 1"),
        (cfg.max_steps >= 1, "max_steps must be >= 1"),
        (cfg.batch_size >= 1, "batch_size must be >= 1"),
        (cfg.updates_per_episode >= 0, "updates_per_episode must be >= 0"),
        (cfg.warmup_episodes >= 0, "warmup_episodes must be >= 0"),
        (cfg.buffer_steps >= cfg.max_steps, "buffer_steps must hold at least one episode (>= max_steps)"),
        (cfg.lr >= 0, "lr must be >= 0"),
        (0 < cfg.gamma <= 1, "gamma must lie in (0, 1]"),
        (cfg.n_step >= 1, "n_step must be >= 1"),
        (0 <= cfg.polyak < 1, "polyak must lie in [0, 1)"),
        (cfg.actor_preact_penalty >= 0, "actor_preact_penalty must be >= 0"),
        (cfg.policy_delay >= 1, "policy_delay must be >= 1"),
        (cfg.eval_tasks >= 0, "eval_tasks must be >= 0"),
        (cfg.torch_threads >= 1, "torch_threads must be >= 1"),
        (cfg.net.history >= 1, "net.history must be >= 1"),
        (len(cfg.net.goal_scales) >= 1 and all(s > 0 for s in cfg.net.goal_scales),
         "net.goal_scales must be one or more positive numbers"),
        (0 <= cfg.her.ratio <= 1, "her.ratio must lie in [0, 1]"),
        (cfg.her.near_window >= 1, "her.near_window must be >= 1"),
        (0 <= cfg.her.near_prob_early <= 1 and 0 <= cfg.her.near_prob_late <= 1,
         "her.near_prob_early and her.near_prob_late must lie in [0, 1]"),
        (cfg.net.lidar_sectors >= 0 and (cfg.net.lidar_sectors == 0
                                         or cfg.env.lidar.columns % cfg.net.lidar_sectors == 0),
         f"net.lidar_sectors must divide the lidar's {cfg.env.lidar.columns} columns"),
        (cfg.device in ("cpu", "cuda"), "device must be cpu or cuda"),
        (cfg.policy_weights in POLICY_WEIGHTS, f"policy_weights must be one of {', '.join(POLICY_WEIGHTS)}"),
    ]
    for ok, message in checks:
        if not ok:
            raise ValueError(message)
    return cfg
