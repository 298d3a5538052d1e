"""Every number of the world, the crane, the lidar and the reward, in plain dataclasses.

The paper fixes the joint limits, the lidar and the 150-step limit; the sizes of obstacles,
the speeds and the reward weights are choices of this project (DESIGN.md), kept here so a run
can echo them into its artifacts and an ablation can change them without touching code.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from typing import Any, ClassVar

from ..errors import CraneError


@dataclass(frozen=True)
class CraneConfig:
    """Joint limits (paper) and the largest move of each fundamental operation in one step.

    Joints are (slew theta [rad], trolley radius r [m], hoist h [m]); h is the height of the
    bottom of the load above the ground, so h = 0 is a load resting on the ground.
    """

    slew_range: tuple[float, float] = (0.0, math.pi)
    trolley_range: tuple[float, float] = (0.0, 40.0)
    hoist_range: tuple[float, float] = (0.0, 45.0)
    # Largest move per step of the learned planners (speed 1.0): 3 deg, 2 m, 2 m.
    max_step: tuple[float, float, float] = (math.radians(3.0), 2.0, 2.0)
    # Guo et al.'s fixed discrete steps: 1 deg, 1 m, 1 m.
    discrete_step: tuple[float, float, float] = (math.radians(1.0), 1.0, 1.0)
    load_half_extents: tuple[float, float, float] = (1.0, 1.0, 0.5)
    jib_height: float = 50.0

    @property
    def low(self) -> tuple[float, float, float]:
        return (self.slew_range[0], self.trolley_range[0], self.hoist_range[0])

    @property
    def high(self) -> tuple[float, float, float]:
        return (self.slew_range[1], self.trolley_range[1], self.hoist_range[1])


@dataclass(frozen=True)
class LidarConfig:
    """The lidar above the hook (paper): 128 columns over 2 pi, 16 rows over 0.8 rad, 0.1-15 m."""

    columns: int = 128
    rows: int = 16
    vertical_fov: float = 0.8
    # Rows span [-fov/2 + pitch, fov/2 + pitch]. The paper gives the field (0.8 rad), not its tilt.
    # -0.4 points it from the horizon down to -0.8 rad: obstacles stand on the ground with no overhang,
    # so a downward fan loses nothing above and sees what lies beside and under a descending load.
    # The best reference run used it (README); 0 is the symmetric fan.
    pitch: float = -0.4
    min_range: float = 0.1
    max_range: float = 15.0
    # Height of the lidar above the top of the load.
    mount_height: float = 0.2
    noise_std: float = 0.0
    # Bullet threads per scan; 1 keeps one environment on one core (parallelism is across envs).
    ray_threads: int = 1
    # Skip rays that cannot hit any box (exact same scan, see Lidar.candidate_rays).
    cull: bool = True
    # Column 0 looks along +x whatever the jib does. A scan turning with the jib trained worse and
    # is gone (docs/experiments.md).
    RETIRED: ClassVar[dict[str, Any]] = {"frame": "world"}


@dataclass(frozen=True)
class WorldGenConfig:
    """How `crane gen-worlds` draws a site: obstacles, their motion and the tasks."""

    n_static: int = 12
    n_dynamic: int = 6
    # The site: obstacles centred in the half disk in front of the crane (y >= 0).
    site_radius: float = 45.0
    site_min_radius: float = 6.0
    static_half_xy: tuple[float, float] = (1.5, 5.0)
    static_height: tuple[float, float] = (3.0, 30.0)
    dynamic_half_length: float = 4.0
    dynamic_half_width: float = 1.25
    dynamic_height: float = 3.5
    dynamic_line_length: tuple[float, float] = (8.0, 30.0)
    dynamic_speed: tuple[float, float] = (0.3, 1.0)  # metres per step
    # Tasks
    task_theta_range: tuple[float, float] = (math.radians(5.0), math.radians(175.0))
    task_radius_range: tuple[float, float] = (6.0, 38.0)
    task_height_range: tuple[float, float] = (0.0, 12.0)
    task_min_distance: float = 10.0
    task_clearance: float = 1.0
    # Fairness: the empty-world step count with Guo's 1 deg / 1 m actions must not exceed this
    # (the 150-step limit minus headroom for detours around obstacles).
    task_max_discrete_steps: int = 110
    max_draws: int = 20000


@dataclass(frozen=True)
class RewardConfig:
    """The paper's three-condition reward; weights are this project's (the paper gives none).

    reached -> +goal_bonus; collision -> -collision_penalty; otherwise
    progress_weight * (joint-space progress in max steps) - energy_weight * metres moved
    - time_cost - switch_penalty * [operation switched] - reverse_penalty * [same operation reversed]
    - stall_penalty * [nothing moved].
    """

    goal_bonus: float = 10.0
    # 20 (with the 1-step goal scale, NetConfig.goal_scales) against 10: generalisation suite 80.3%
    # against 78.3% over five and three seeds, 6.25 switches per solved test trial against 9.37
    # (docs/experiments.md, commit b300360). Alone, 20 trained worse (72.3%).
    collision_penalty: float = 20.0
    progress_weight: float = 0.25
    energy_weight: float = 0.01
    time_cost: float = 0.05
    switch_penalty: float = 0.2
    reverse_penalty: float = 0.3
    stall_penalty: float = 0.1
    goal_tolerance: float = 1.0  # metres, Cartesian distance of the load to the goal
    # A cost per metre of clearance below a distance trained worse and is gone (docs/experiments.md).
    RETIRED: ClassVar[dict[str, Any]] = {"proximity_penalty": 0.0, "proximity_distance": 2.0}


@dataclass(frozen=True)
class EnvConfig:
    crane: CraneConfig = field(default_factory=CraneConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    max_steps: int = 150
    safety_distance: float = 0.5
    # Hybrid mode: a chosen operation moves at least this fraction of its max step (sign kept),
    # so a deterministic policy cannot stall on a near-zero speed (a simplified-task study, README departures).
    speed_floor: float = 0.2
    # Continuous mode: an axis counts as moving (for switches) above this fraction of max step.
    moving_threshold: float = 0.05
    # Clearance is reported up to this distance (getClosestPoints search radius).
    clearance_horizon: float = 15.0
    randomize_phase: bool = True
    # Look-ahead features in the observation (the scan's predicted clear steps per operation and
    # direction) trained worse and are gone (docs/experiments.md).
    RETIRED: ClassVar[dict[str, Any]] = {"clearance_ahead": 0}

    @property
    def state_dim(self) -> int:
        """Width of the observation's state part after the scan: the joints in [0, 1] and the previous
        signed motion (3 + 3)."""
        return 6


def to_dict(obj: Any) -> Any:
    """A JSON-ready dict of a (nested) config dataclass."""
    if is_dataclass(obj):
        return {k: to_dict(v) for k, v in asdict(obj).items()}
    if isinstance(obj, (tuple, list)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def _tuplify(value: Any) -> Any:
    return tuple(_tuplify(v) for v in value) if isinstance(value, (list, tuple)) else value


class RetiredSetting(CraneError):
    """A saved config sets an option crane no longer has to something other than its 'off' value."""

    def __init__(self, name: str, value: Any, off: Any, where: str = ""):
        self.name, self.value, self.off = name, value, off
        super().__init__(f"{where or 'the config'} sets {name}={json.dumps(value)}, an option crane no longer has (removed "
                         f"after it measured worse, see docs/experiments.md; only its off value "
                         f"{json.dumps(off)} still loads)")

    def at(self, where: str) -> "RetiredSetting":
        return RetiredSetting(self.name, self.value, self.off, where)


# A config dataclass may list, in a class attribute RETIRED, settings it had and lost, each with
# its off value: a saved config holding that value loads as if the key were absent (every old run
# folder that never used the option), any other value raises RetiredSetting, never a silently
# different run.


def without_retired(cls: type, data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """`data` (to_dict form of `cls`) without its retired settings at their off values; RetiredSetting
    (naming the dotted setting) for one at another value."""
    retired: dict[str, Any] = getattr(cls, "RETIRED", {})
    groups = {f.name: f.default_factory for f in fields(cls) if callable(f.default_factory)}
    out: dict[str, Any] = {}
    for key, value in data.items():
        if key in retired:
            if value != retired[key]:
                raise RetiredSetting(prefix + key, value, retired[key])
        elif key in groups and isinstance(value, dict) and is_dataclass(groups[key]):
            out[key] = without_retired(groups[key], value, f"{prefix}{key}.")
        else:
            out[key] = value
    return out


def from_dict(cls: type, data: dict[str, Any]) -> Any:
    """Rebuild a (nested) config dataclass from `to_dict` output; unknown keys are an error,
    retired ones are dropped at their off value (see without_retired)."""
    return _build(cls, without_retired(cls, data))


def _build(cls: type, data: dict[str, Any]) -> Any:
    kwargs: dict[str, Any] = {}
    names = {f.name: f for f in fields(cls)}
    for key, value in data.items():
        if key not in names:
            raise ValueError(f"unknown setting {key!r} for {cls.__name__}")
        default = getattr(cls(), key) if callable(cls) else None
        if is_dataclass(default):
            kwargs[key] = _build(type(default), value)
        elif isinstance(default, tuple):
            kwargs[key] = _tuplify(value)
        else:
            kwargs[key] = value
    return cls(**kwargs)
