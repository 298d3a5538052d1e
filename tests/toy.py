"""A test fixture, not part of crane: a tiny, fast crane goal task without pybullet.

The same TowerCraneEnv (observation layout, reward, action modes, HER-ready info), on a numpy scene:
the lidar and clearance are the closed-form ray-box and box-box geometry of `geometry.py` (the
oracle the pybullet scene is tested against), a 4 x 32 lidar, two far boxes, short lifts and a
50-step limit. An agent that cannot learn this in a minute or two has a bug.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from cranecli.world.config import EnvConfig, LidarConfig, WorldGenConfig
from cranecli.world.env import TowerCraneEnv
from cranecli.world.generate import generate_tasks
from cranecli.world.geometry import box_box_distance, ray_box_distance
from cranecli.world.kinematics import lidar_origin, load_centre
from cranecli.world.lidar import ray_directions
from cranecli.world.model import World
from cranecli.world.tasks import GeneratedTasks, StoredTasks

TOY_LIDAR = LidarConfig(columns=32, rows=4, pitch=-0.4)
TOY_GEN = replace(WorldGenConfig(), task_theta_range=(math.radians(20), math.radians(70)),
                  task_radius_range=(10.0, 25.0), task_height_range=(0.0, 8.0), task_min_distance=4.0,
                  task_max_discrete_steps=30)


def toy_config(max_steps: int = 50) -> EnvConfig:
    return replace(EnvConfig(), lidar=TOY_LIDAR, max_steps=max_steps)


class AnalyticScene:
    """Scene's interface in numpy: exact for boxes, no physics client."""

    def __init__(self, world: World, cfg: EnvConfig):
        self.world, self.cfg = world, cfg
        self.dirs = ray_directions(cfg.lidar)
        self.step_index = 0
        self.joints = np.zeros(3)

    def set_world_phases(self, phases: np.ndarray) -> None:
        self.world = self.world.with_phases(phases)

    def set_step(self, step: int) -> None:
        self.step_index = step

    def set_load(self, joints: np.ndarray) -> None:
        self.joints = np.asarray(joints, dtype=np.float64)

    def scan(self, joints: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        lid = self.cfg.lidar
        o = lidar_origin(np.asarray(joints), self.cfg.crane, lid.mount_height)
        t = ray_box_distance(o + self.dirs * lid.min_range, self.dirs, self.world.centres_at(self.step_index),
                             self.world.half_extents) + lid.min_range
        return np.minimum(t, lid.max_range).reshape(lid.rows, lid.columns).astype(np.float32)

    def clearance(self) -> float:
        d = box_box_distance(load_centre(self.joints, self.cfg.crane), np.asarray(self.cfg.crane.load_half_extents),
                             self.world.centres_at(self.step_index), self.world.half_extents)
        return float(min(d.min(initial=self.cfg.clearance_horizon), self.cfg.clearance_horizon))

    def close(self) -> None:
        pass


def toy_world() -> World:
    """Two boxes beside the task region (the lidar sees something; tasks keep clear of them)."""
    c = np.array([[-20.0, 20.0, 5.0], [30.0, 5.0, 4.0]])
    h = np.array([[3.0, 3.0, 5.0], [2.0, 2.0, 4.0]])
    z = np.zeros(2)
    return World(0, c, h, np.zeros(2, bool), np.zeros((2, 2)), z, z.copy(), z.copy())


def make_toy_env(action_mode: str = "hybrid", held_out: int = 0, seed: int = 0,
                 max_steps: int = 50) -> TowerCraneEnv:
    """Training env (fresh tasks each reset) or, with held_out > 0, an eval env of fixed tasks."""
    world = toy_world()
    tasks = []
    if held_out:
        tasks = generate_tasks(world, held_out, np.random.default_rng(10_000 + seed), TOY_GEN, toy_config().crane)
    source = StoredTasks([world], tasks) if held_out else GeneratedTasks([world], TOY_GEN)
    return TowerCraneEnv(source, action_mode=action_mode, config=toy_config(max_steps),
                         scene_factory=AnalyticScene)
