"""Every number of a training run in one typed object, echoed into `runs/NAME/config.json`.

Profiles: `paper` is the paper's schedule (50 epochs x 25 episodes, batch 256, Adam 1e-3, polyak
0.995, noise 0.1, HER ratio 0.8; meant for a GPU); `default` trains a good policy on the 2-core CPU
machine within the hour; `smoke` runs in seconds for CI.
"""

from __future__ import annotations

import functools
import json
import math
import os
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any, ClassVar

import numpy as np

from ..world.config import EnvConfig, RetiredSetting, from_dict, to_dict

ALGOS = ("hybrid-td3", "td3", "dueling-dqn")
HER_STRATEGIES = ("none", "near", "priority", "future")
PROFILES = ("smoke", "default", "paper")
POLICY_WEIGHTS = ("online", "target")
UPDATE_PRECISIONS = ("float32", "bfloat16")
COMMIT_RULES = ("vote", "finish")  # TrainConfig.commit_rule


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
    # Scales (in max steps) of the relative goal features (networks.goal_features). The 1 (the speed
    # that lands the last step) trained worse alone (suite 70.0%) and better with collision penalty 20
    # (RewardConfig.collision_penalty; docs/experiments.md, commit b300360).
    goal_scales: tuple[float, ...] = (25.0, 5.0, 1.0)
    # The nearest obstacle per azimuth sector as an extra input, a LayerNorm in the critic and actor
    # heads, and the trunk reading each ray as proximity (1 - range) trained worse and are gone
    # (docs/experiments.md).
    RETIRED: ClassVar[dict[str, Any]] = {"lidar_sectors": 0, "layer_norm": False, "lidar_proximity": False}


@dataclass(frozen=True)
class HERConfig:
    # `priority` (the paper's) trained better than `near` over three seeds each with the current trainer:
    # suite 75.8% against 70.2%, worst seed 69.5% against 54.8% (docs/experiments.md, 2026-12-18).
    strategy: str = "priority"
    ratio: float = 0.8
    near_window: int = 15  # steps after the sampled one that count as "near"
    near_prob_early: float = 0.7
    near_prob_late: float = 0.3
    switch_epoch: int = 10  # the paper: after 10 epochs, prefer farther goals
    # Redrawing hindsight goals the load already meets trained far worse and is gone
    # (docs/experiments.md; world/config.py's without_retired reads old configs).
    RETIRED: ClassVar[dict[str, Any]] = {"redraw_reached": False}


@dataclass(frozen=True)
class TrainConfig:
    algo: str = "hybrid-td3"
    profile: str = "default"
    seed: int = 0
    device: str = "cpu"
    # 44 against 32 (bfloat16 updates, eight seeds resumed from their 32-epoch checkpoints): the last
    # epoch's policy alone 88.2% on the suite against 87.8%, every seed at 86.2% or above (32: 84.3%), and
    # the ensemble of the last three epochs (policy_members) 2.5 points above the 32-epoch policies
    # (docs/experiments.md, "44 epochs and the last three as one ensemble", 2026-12-24). 24 -> 32 had
    # raised three float32 seeds by 3.2 points (commit fcce1ad).
    epochs: int = 44
    episodes_per_epoch: int = 25
    max_steps: int = 150
    batch_size: int = 128
    updates_per_episode: int = 20
    warmup_episodes: int = 20  # random actions first: the initial actor barely moves the load
    buffer_steps: int = 200_000
    lr: float = 1e-3
    gamma: float = 0.98
    # 1 reached no goal in 6 epochs on two seeds; 5 against 3: suite 85.6% against 84.9% (six seeds against
    # five, +0.7 [-5.1, +6.0]; the first three had been 86.8-87.5%, the next three 75.7-92.2%) with 5.93
    # switches per solved test trial against 4.97 (docs/experiments.md, 2026-12-22).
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
    grad_clip: float = 10.0
    # Which weights the policy file (and the per-epoch held-out evaluation) holds: "online", the
    # networks the optimiser steps (what every run before commit f8cf6b2 saved, hence the default when an
    # old config is read), or "target", their Polyak averages. The profiles take "target": the same
    # training gave 85.7% instead of 71.2% (default, priority) and 89.3% instead of 71.0% (README).
    policy_weights: str = "online"
    # Validation lifts evaluated (deterministic policy) at each epoch end: 60 is every lift of the
    # default val/ once (6 sites x 10 lifts). For the hybrid reference policy the lift draw leaves a
    # 95% margin of +-0.09 at 60 lifts against +-0.13 at 30; the 60 cost 8.8 s per epoch (README).
    eval_tasks: int = 60
    # The saved policy as one ensemble of the last N epochs' policies (each epoch end's policy_weights,
    # kept in members/): the operation and speeds with the best worst greedy value over the members
    # (cranecli/learn/ensemble.py; hybrid-td3 only). 1: the last epoch's policy alone. The epoch-end
    # validation scores each epoch's own policy. The default profile's hybrid takes 9 (profile_config):
    # on eight fresh seeds the last nine epochs scored 91.5% on the suite against 89.9% for the last
    # three (+1.6 over lifts, [+0.3, +3.0] with the seeds drawn jointly, p 0.00046; every seed higher,
    # worst 90.5%), a quarter fewer collisions, at 3.5 times the decision time and 0.4 more switches
    # (docs/experiments.md, "Nine epochs in the ensemble", 2026-12-25). Three had taken the suite from
    # 88.2% (the last epoch's policy alone) to 90.3% on eight seeds (+2.1, [+1.0, +3.3] jointly).
    policy_members: int = 1
    # Commitment of the ensemble's decision (cranecli/learn/ensemble.py): a switch of operation that
    # not every member gains by (or any switch, where the held move reaches the goal's coordinate of its
    # joint) is not made while the held operation's move brings its joint closer to the goal's
    # coordinate and, kept for the next commit_moves moves, stays commit_margin metres beyond
    # the safety distance clear of what the scan sees. At decision time only (evaluation; the epoch-end
    # validation scores each epoch's own policy); 0: off (where an old config is read), and with one
    # member it changes nothing. The default profile's hybrid takes 3 (profile_config): with the rule
    # "vote", on the eight trainings of the nine-member default, 4.11 switches per solved suite trial
    # against 6.48, success 91.9% against 91.5% (+0.4, [-0.7, +1.5] with the seeds drawn jointly;
    # docs/experiments.md, "Commitment", 2026-12-25).
    commit_moves: int = 0
    commit_margin: float = 1.0
    # Which switches commitment holds back (cranecli/learn/ensemble.py): "vote", the above; "finish" (the
    # default profile's hybrid, profile_config), which holds a slew or trolley toward its goal's coordinate
    # whatever the members say (the scan still releases it), lets the members stop a hoist as above, keeps a
    # hoist rising at or above the goal's height while the move the members turn to is predicted within the
    # clearance over six moves (the load rises until its way is clear; a move toward the goal looked at up
    # to its goal coordinate), and at a position the load held before gives an operation taken there up for
    # the best other way toward the goal that is predicted clear (a loop left). Without commitment
    # (commit_moves 0) the rule changes nothing. On four fresh trainings of the default evaluated both ways:
    # suite 93.2% against 90.7% for "vote" (+2.5, [+1.1, +4.0] with the seeds drawn jointly, every seed
    # higher), 3.31 switches per solved suite trial against 4.04 (docs/experiments.md, "Commitment", "Looking
    # only to the goal, and leaving a loop", 2026-12-25).
    commit_rule: str = "vote"
    # The greedy decision's move toward the goal cut to end at the goal's coordinate of its joint
    # (world/actions.py land): at decision time (validation and evaluation; exploration keeps the
    # actor's speeds unless landing_explore). hybrid-td3 only. False where an old config is read; the profiles take True.
    # Measured on the validation worlds: the default of commit 290894c 76.7% -> 82.8% (p 0.049), switches
    # per solved lift 10.01 -> 6.99; collision penalty 20 + 1-step goal scale 81.7% -> 85.3%; continuous
    # TD3 50.0% -> 51.1% with switches 1.19 -> 2.28, so not for it (docs/experiments.md).
    landing: bool = False
    # Landing also while exploring: the executed (cut) move is what the replay stores, so the critic
    # learns the values of the moves the greedy policy will make near the goal. Needs `landing`. In no
    # profile: five seeds against the default's five, suite 87.2% against 84.9% (+2.3 [-2.1, +6.6] over
    # lifts and seeds, signed-rank p 0.0039), test 92.6% against 89.2%, worst seed 84.3% against 79.7%;
    # the pooled interval spans 0 (docs/experiments.md, 2026-12-21). With n_step=5 and policy_members=3
    # on top, three seeds reached 84.4% (one seed 76.7%): the gains of the two do not add (2026-12-22).
    landing_explore: bool = False
    # The restart rule: a training whose validation success averaged over epochs restart_epochs
    # (inclusive) is below restart_below starts over, at the end of the window's last epoch, as the
    # seed restart_seed(seed, k) (a fresh run of that seed in every respect), at most max_restarts
    # times; the abandoned attempt's tables and policies move to attempts/seed-S/. 0 turns it off
    # (where an old config is read); so does a budget that ends within the window. The default
    # profile's hybrid takes 0.5 (profile_config), chosen on validation: of 42 earlier trainings of the
    # default and its variants (runs/explore: bf16*, default-*, landexp*, n5*) the six below 0.5 at
    # epochs 10-15 ended at 0.04-0.85 validation over their last 5 epochs (median 0.69), the other 36
    # at 0.78 or above. Fifteen trainings with the rule: suite 89.9%, worst seed 85.7%; on twelve seeds
    # trained both ways +0.9 points, worst 87.7% against 79.3% (docs/experiments.md, 2026-12-24).
    restart_below: float = 0.0
    restart_epochs: tuple[int, int] = (10, 15)
    max_restarts: int = 1
    torch_threads: int = 2
    # The arithmetic of the training update: "float32", or "bfloat16" (autocast: matmuls, convolutions
    # and the LSTM's gates in bfloat16; weights, optimiser state, losses, gradient norms and the
    # actor's output layer in float32; parts.update_precision). Acting and validation stay float32
    # either way. The default profile's hybrid takes bfloat16 where the CPU has it in hardware
    # (default_precision): there the update runs about 2x faster (a run alone 18 min 15 s against 34
    # min 21 s) and eight trainings scored 87.8% on the suite against the float32 default's 86.0%
    # over eight (+1.8 points, p 0.0033; worst 84.3% against 79.7%; docs/experiments.md, 2026-12-24).
    update_precision: str = "float32"
    # Uniform speeds on epsilon steps, a penalty on the actor's pre-tanh activation, the shield as a
    # teacher, each decision held for several steps (fixed, and learned by a hold critic), more than two
    # critic heads (Maxmin) and a share of each minibatch drawn from the steps before a collision trained
    # worse and are gone (docs/experiments.md).
    RETIRED: ClassVar[dict[str, Any]] = {"epsilon_random_speed": False, "actor_preact_penalty": 0.0,
                                         "teacher": {"enabled": False, "margin": 0.5}, "hold_steps": 1,
                                         "critics": 2, "collision_share": 0.0, "hold_max": 1}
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

    def lands(self, explore: bool) -> bool:
        """Whether a move toward the goal is cut at the goal's coordinate (world/actions.py land):
        the greedy policy's with `landing`, the exploring one's with `landing_explore` too."""
        return self.landing and (not explore or self.landing_explore)


def profile_config(profile: str, **overrides: Any) -> TrainConfig:
    """The named profile with `overrides` (top-level fields; `her_strategy` sets her.strategy)."""
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}: choose one of {', '.join(PROFILES)}")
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
    # Settings the profile derives from the algorithm (and the CPU), where no override names them.
    hybrid = cfg.algo == "hybrid-td3"
    default_hybrid = profile == "default" and hybrid
    derived = {"landing": hybrid, "policy_members": 9 if default_hybrid else 1,
               "commit_moves": 3 if default_hybrid else 0,
               "commit_rule": "finish" if default_hybrid else "vote",
               "restart_below": 0.5 if default_hybrid else 0.0,
               "update_precision": default_precision(profile, cfg.algo)}
    cfg = replace(cfg, **{k: v for k, v in derived.items() if overrides.get(k) is None})
    if cfg.algo not in ALGOS:
        raise ValueError(f"unknown algorithm {cfg.algo!r}: choose one of {', '.join(ALGOS)}")
    return _sync_max_steps(cfg)


def restart_seed(seed: int, attempt: int) -> int:
    """The seed a run trains with after `attempt` restarts (0: its own): a fixed function of both, so
    a restarted run is reproducible and its attempt can be trained alone with `--seed` of this value."""
    if attempt == 0:
        return seed
    return int(np.random.SeedSequence([seed, attempt]).generate_state(1)[0])


@functools.cache
def native_bfloat16() -> bool:
    """Whether this CPU does bfloat16 arithmetic in hardware (AVX512_BF16 or AMX-BF16; Linux:
    /proc/cpuinfo). There bfloat16 autocast ran the update about twice as fast as float32
    (docs/update-speed.md); without them oneDNN has to convert every operand."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line.split(":", 1)[1].split() for line in f if line.startswith("flags")), [])
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


def default_precision(profile: str, algo: str) -> str:
    """The update precision a profile takes when none is set: bfloat16 for the default profile's
    hybrid where the CPU has bfloat16 in hardware, float32 everywhere else. Measured for the hybrid
    only (docs/experiments.md, "bfloat16 updates"); the baselines keep the arithmetic they were
    compared with. A run records the precision it took in its config.json, and resumes with it."""
    if profile == "default" and algo == "hybrid-td3" and native_bfloat16():
        return "bfloat16"
    return "float32"


def _sync_max_steps(cfg: TrainConfig) -> TrainConfig:
    """The trainer's episode limit is the env's: one number, kept equal in both places."""
    if cfg.env.max_steps != cfg.max_steps:
        cfg = replace(cfg, env=replace(cfg.env, max_steps=cfg.max_steps))
    return cfg


def apply_overrides(cfg: TrainConfig, items: list[str] | tuple[str, ...]) -> TrainConfig:
    """`cfg` with dotted `key=value` settings applied (e.g. `env.reward.stall_penalty=0.2`).

    Every number of a run lives in the config, so every one can be set for an ablation without a new
    flag; the value is parsed as JSON when it can be (numbers, booleans, lists) and coerced to the
    type the field already holds. Raises ValueError naming the bad key or value.
    """
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        if key.strip() == "env.max_steps":  # _sync_max_steps would overwrite it without a word
            raise ValueError("env.max_steps follows max_steps: set max_steps instead")
        cfg = _set_path(cfg, key.strip().split("."), raw.strip(), key.strip())
    return _sync_max_steps(cfg)


def _set_path(obj: Any, path: list[str], raw: str, full: str) -> Any:
    names = [f.name for f in fields(obj)]
    head = path[0]
    if head in getattr(obj, "RETIRED", {}):
        raise ValueError(f"setting {full!r} was removed after it measured worse (docs/experiments.md)")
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


@dataclass(frozen=True)
class Range:
    """Bounds every number of one setting must keep (each element of a tuple setting)."""

    lo: float = 0.0
    hi: float = math.inf
    lo_open: bool = False

    def holds(self, v: float) -> bool:
        return (v > self.lo if self.lo_open else v >= self.lo) and v <= self.hi

    def text(self) -> str:
        def num(x: float) -> str:
            return "inf" if x == math.inf else str(int(x)) if float(x).is_integer() else f"{x:g}"
        return f"{'(' if self.lo_open else '['}{num(self.lo)}, {num(self.hi)}]"


POSITIVE, NON_NEGATIVE, UNIT = Range(lo_open=True), Range(), Range(0.0, 1.0)
ANY = Range(-math.inf)
SIZE = Range(1, 4096)  # layer widths, channels, kernel and stride sizes
MAX_EPISODES = 10_000_000  # epochs x episodes_per_epoch: beyond it a run cannot finish on any machine
# Every setting's bounds (dotted names as for --set); strings are enums. validate() refuses a
# setting missing here, so a new field cannot skip the check.
RULES: dict[str, Range | tuple[str, ...]] = {
    "algo": ALGOS, "profile": PROFILES, "device": ("cpu", "cuda"), "policy_weights": POLICY_WEIGHTS,
    "update_precision": UPDATE_PRECISIONS,
    "seed": Range(0, 2**32 - 1), "epochs": Range(1, MAX_EPISODES),
    "episodes_per_epoch": Range(1, MAX_EPISODES), "max_steps": Range(1, 100_000),
    "batch_size": Range(1, 65_536), "updates_per_episode": Range(0, 100_000),
    "warmup_episodes": Range(0, MAX_EPISODES), "buffer_steps": Range(1, 10**9), "lr": Range(0, 10),
    "gamma": Range(0, 1, lo_open=True), "n_step": Range(1, 1000), "polyak": Range(0, 0.999999),
    "policy_delay": Range(1, 1000), "explore_noise": Range(0, 10), "target_noise": Range(0, 10),
    "target_noise_clip": Range(0, 10), "epsilon_start": UNIT, "epsilon_end": UNIT,
    "epsilon_decay_episodes": Range(0, MAX_EPISODES), "grad_clip": POSITIVE, "eval_tasks": Range(0, 100_000),
    "policy_members": Range(1, 64), "commit_moves": Range(0, 1000), "commit_margin": Range(0, 100),
    "commit_rule": COMMIT_RULES,
    "restart_below": UNIT, "restart_epochs": Range(0, MAX_EPISODES),
    "max_restarts": Range(0, 100), "landing": ANY, "landing_explore": ANY, "torch_threads": Range(1, 1024),
    "net.channels": SIZE, "net.kernels": SIZE, "net.strides": SIZE, "net.lstm_hidden": Range(1, 8192),
    "net.hidden": Range(1, 8192), "net.history": Range(1, 64), "net.vec_skip": ANY,
    "net.goal_scales": Range(0, 1e6, lo_open=True),
    "her.strategy": HER_STRATEGIES, "her.ratio": UNIT, "her.near_window": Range(1, 100_000),
    "her.near_prob_early": UNIT, "her.near_prob_late": UNIT, "her.switch_epoch": NON_NEGATIVE,
    "env.crane.slew_range": Range(-2 * math.pi, 2 * math.pi), "env.crane.trolley_range": Range(0, 1000),
    "env.crane.hoist_range": Range(0, 1000), "env.crane.max_step": Range(0, 100, lo_open=True),
    "env.crane.discrete_step": Range(0, 100, lo_open=True),
    "env.crane.load_half_extents": Range(0, 100, lo_open=True), "env.crane.jib_height": Range(0, 1000, lo_open=True),
    "env.lidar.columns": Range(1, 4096), "env.lidar.rows": Range(1, 1024),
    "env.lidar.vertical_fov": Range(0, math.pi, lo_open=True), "env.lidar.pitch": Range(-math.pi / 2, math.pi / 2),
    "env.lidar.min_range": NON_NEGATIVE, "env.lidar.max_range": Range(0, 1000, lo_open=True),
    "env.lidar.mount_height": Range(0, 100), "env.lidar.noise_std": Range(0, 100),
    "env.lidar.ray_threads": Range(1, 256), "env.lidar.cull": ANY,
    **{f"env.reward.{name}": NON_NEGATIVE for name in (
        "goal_bonus", "collision_penalty", "progress_weight", "energy_weight", "time_cost",
        "switch_penalty", "reverse_penalty", "stall_penalty")},
    "env.reward.goal_tolerance": Range(0, 1000, lo_open=True),
    "env.max_steps": Range(1, 100_000), "env.safety_distance": Range(0, 100), "env.speed_floor": UNIT,
    "env.moving_threshold": UNIT, "env.clearance_horizon": Range(0, 1000, lo_open=True),
    "env.randomize_phase": ANY,
}


def _leaves(obj: Any, default: Any, prefix: str = ""):
    for f in fields(obj):
        value, ref = getattr(obj, f.name), getattr(default, f.name)
        if is_dataclass(ref):
            if not is_dataclass(value):
                raise ValueError(f"setting {prefix + f.name} must be a group of settings")
            yield from _leaves(value, ref, prefix + f.name + ".")
        else:
            yield prefix + f.name, value, ref


VARIABLE_LENGTH = ("net.goal_scales",)  # tuple settings whose length is free (one or more)


def _numbers(value: Any, ref: Any, free_length: bool = False) -> list[float] | None:
    """The numbers of a setting shaped like its default `ref` (bool, int, float or nested tuple)."""
    if isinstance(ref, bool):
        return [] if isinstance(value, bool) else None
    if isinstance(ref, int):
        return [value] if isinstance(value, int) and not isinstance(value, bool) else None
    if isinstance(ref, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        return [float(value)] if ok else None
    if isinstance(ref, tuple):
        if not isinstance(value, tuple) or not value or (len(value) != len(ref) and not free_length):
            return None
        out: list[float] = []
        for v in value:
            got = _numbers(v, ref[0])
            if got is None:
                return None
            out += got
        return out
    return None


def _check_leaf(name: str, value: Any, ref: Any) -> None:
    rule = RULES.get(name)
    if rule is None:
        raise ValueError(f"setting {name} has no validation rule (a crane bug: add it to RULES)")
    if isinstance(rule, tuple):
        if value not in rule:
            raise ValueError(f"{name} must be one of {', '.join(rule)} (got {value!r})")
        return
    nums = _numbers(value, ref, name in VARIABLE_LENGTH)
    if nums is None:
        shape = (f"a list of {'one or more' if name in VARIABLE_LENGTH else len(ref)} finite numbers"
                 if isinstance(ref, tuple) else f"a finite {type(ref).__name__}")
        raise ValueError(f"{name} must be {shape} (got {value!r})")
    if any(not rule.holds(v) for v in nums):
        each = "each number of " if isinstance(ref, tuple) else ""
        raise ValueError(f"{each}{name} must lie in {rule.text()} (got {_show(value)})")


def _show(value: Any) -> str:
    return json.dumps(value) if isinstance(value, (int, float, tuple, list)) else repr(value)


def _conv_fits(cfg: TrainConfig) -> bool:
    """Each convolution's kernel is no larger than the scan it slides over.

    The trunk pads (circularly in azimuth, zeros in rows), so a layer keeps ceil(n / stride) cells;
    a kernel wider than its input would only see padding (and a circular pad cannot wrap twice)."""
    az, rows = cfg.env.lidar.columns, cfg.env.lidar.rows
    for (ka, kr), (sa, sr) in zip(cfg.net.kernels, cfg.net.strides):
        if ka > az or kr > rows:
            return False
        az, rows = (az - 1) // sa + 1, (rows - 1) // sr + 1
    return True


def replay_bytes(cfg: TrainConfig) -> int:
    """About what the replay buffer allocates: a lidar byte per ray and float32 vectors per step."""
    n_lidar = cfg.env.lidar.rows * cfg.env.lidar.columns
    return int(cfg.buffer_steps * (n_lidar + 4 * (cfg.env.state_dim + 3 + 4) + 2))


def machine_memory() -> int:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 1 << 40


def validate(cfg: TrainConfig) -> TrainConfig:
    """Refuse a config that cannot train, before anything is written (ValueError naming the setting).

    One pass over every setting by its type and RULES bounds, then the checks between settings."""
    for name, value, ref in _leaves(cfg, TrainConfig()):
        _check_leaf(name, value, ref)
    crane, lidar = cfg.env.crane, cfg.env.lidar
    checks = [
        (cfg.epochs * cfg.episodes_per_epoch <= MAX_EPISODES,
         f"epochs x episodes_per_epoch is {cfg.epochs * cfg.episodes_per_epoch} episodes, more than the "
         f"{MAX_EPISODES} a run can finish"),
        (cfg.buffer_steps >= cfg.max_steps, "buffer_steps must hold at least one episode (>= max_steps)"),
        (replay_bytes(cfg) <= machine_memory() // 2,
         f"buffer_steps={cfg.buffer_steps} needs about {replay_bytes(cfg) / 2**30:.0f} GiB for the replay "
         f"buffer, more than half of this machine's {machine_memory() / 2**30:.0f} GiB"),
        (cfg.n_step <= cfg.max_steps, "n_step must not exceed max_steps"),
        (all(lo < hi for lo, hi in (crane.slew_range, crane.trolley_range, crane.hoist_range)),
         "env.crane.slew_range, trolley_range and hoist_range must each be [low, high] with low < high"),
        (crane.jib_height > crane.hoist_range[1] + 2 * crane.load_half_extents[2],
         "env.crane.jib_height must lie above the highest hoisted load"),
        (lidar.max_range > lidar.min_range, "env.lidar.max_range must exceed env.lidar.min_range"),
        (lidar.rows * lidar.columns <= 262_144, "env.lidar.rows x env.lidar.columns must be at most 262144 rays"),
        (_conv_fits(cfg), f"net.kernels and net.strides do not fit the {lidar.rows} x {lidar.columns} "
                          "lidar scan: make them smaller or the scan larger"),
        (cfg.max_steps == cfg.env.max_steps, "max_steps and env.max_steps must be equal"),
        (cfg.policy_members == 1 or cfg.algo == "hybrid-td3",
         "policy_members above 1 (the last epochs' policies as one ensemble) is for hybrid-td3: its rule "
         "reads the twin critics"),
        (len(cfg.restart_epochs) == 2 and cfg.restart_epochs[0] <= cfg.restart_epochs[1],
         "restart_epochs must be [first, last] with first <= last: the validation epochs the restart rule "
         "averages"),
        (cfg.commit_moves == 0 or cfg.algo == "hybrid-td3",
         "commit_moves above 0 (commitment of the ensemble's decision) is for hybrid-td3: its rule reads the "
         "members' twin critics"),
        (not cfg.landing or cfg.algo == "hybrid-td3",
         "landing (moves toward the goal cut at its coordinate) is for hybrid-td3: it did not help td3"),
        (not cfg.landing_explore or cfg.landing, "landing_explore (landing while exploring) needs landing"),
        (cfg.update_precision == "float32" or cfg.algo != "dueling-dqn",
         "update_precision=bfloat16 is for hybrid-td3 and td3: the residual trunk's bfloat16 convolution "
         "backward gave NaN weight gradients on torch 2.13 (the smoke profile's networks)"),
    ]
    for ok, message in checks:
        if not ok:
            raise ValueError(message)
    return cfg


def load_config(data: Any, where: str) -> TrainConfig:
    """A saved config (config.json, policy.json, state.json) rebuilt and validated, or ValueError;
    RetiredSetting (a CraneError: one sentence for the user) for an option crane no longer has."""
    if not isinstance(data, dict):
        raise ValueError(f"{where} holds no config object")
    try:
        cfg = TrainConfig.from_dict(data)
    except RetiredSetting as e:
        raise e.at(where) from None
    except (TypeError, ValueError, AttributeError, KeyError) as e:
        raise ValueError(f"{where} holds a config this crane cannot read ({e})") from None
    try:
        return validate(cfg)
    except ValueError as e:
        raise ValueError(f"{where} holds an invalid config ({e})") from None
