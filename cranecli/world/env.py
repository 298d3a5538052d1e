"""`crane/TowerCrane-v0`: the Gymnasium goal environment over the pybullet site.

Observation (a Dict, the GoalEnv convention, HER-ready):
  observation   float32 (2048 + 6,): the 16 x 128 lidar scan normalised to [0, 1] (row-major),
                then the joints normalised to [0, 1], then the previous step's signed motion of each
                operation in units of its max step (it carries the previous operation and its sign,
                which the switch and reversal penalties depend on: without it the state is not Markov).
  achieved_goal float32 (3,): the load's joints (theta rad, r m, h m).
  desired_goal  float32 (3,): the goal's joints.
Goals are in joint space so HER can relabel with any visited position; the networks see the goal
relative to the load (see learn/). Success is judged in metres (RewardConfig.goal_tolerance).

Action modes over one simulator: hybrid, continuous, discrete (world/actions.py).
A collision ends the episode as `terminated`; reaching the goal too; the step limit is `truncated`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import reward as R
from .actions import action_space, check_mode, command
from .config import EnvConfig
from .kinematics import joints_to_cartesian
from .model import Task, World
from .scene import Scene
from .tasks import TaskSource, task_source


# The arguments TowerCraneEnv took before its one task source.
_OLD_ARGUMENTS = ("world_set", "worlds", "task_mode", "gen_config", "world_seed")


class TowerCraneEnv(gym.Env):
    """A tower crane carrying a load from a start to a goal through a site it sees only by lidar.

    `tasks`, where the lifts come from (world/tasks.py): `StoredTasks` (a world set's own lifts;
    a world set's path or WorldSet means these) or `GeneratedTasks` (a new lift at every reset, in
    a set's worlds or in one generated world, which is the default). `reset(options=)` may fix
    `world_id`, `task_id`, a `task` (Task) and the dynamic obstacles' `phases`.
    """

    metadata = {"render_modes": []}

    def __init__(self, tasks: TaskSource | str | Path | Any = None, action_mode: str = "hybrid",
                 config: EnvConfig | None = None, scene_factory: Any = None, **old: Any):
        if old:
            raise ValueError(
                f"TowerCraneEnv takes its lifts from one task source, not {', '.join(k + '=' for k in sorted(old))}: "
                "tasks=GeneratedTasks.over(PATH) for a new lift at each reset, tasks=PATH (or "
                "StoredTasks.of_set(PATH)) for a world set's own lifts (cranecli.world.tasks)"
                if set(old) <= set(_OLD_ARGUMENTS) else
                f"TowerCraneEnv got unexpected arguments {', '.join(sorted(old))}")
        check_mode(action_mode)
        self.cfg = config or EnvConfig()
        self.crane = self.cfg.crane
        self.action_mode = action_mode
        self.tasks = task_source(tasks)
        self.worlds = self.tasks.worlds
        self._scenes: dict[int, Scene] = {}
        self._scene_factory = scene_factory or Scene  # the pybullet site; tests may pass another

        lid = self.cfg.lidar
        self.n_lidar = lid.rows * lid.columns
        low = np.array(self.crane.low, dtype=np.float32)
        high = np.array(self.crane.high, dtype=np.float32)
        self.observation_space = spaces.Dict({
            "observation": spaces.Box(-1.0, 1.0, (self.n_lidar + self.cfg.state_dim,), dtype=np.float32),
            "achieved_goal": spaces.Box(low, high, dtype=np.float32),
            "desired_goal": spaces.Box(low, high, dtype=np.float32),
        })
        self.action_space = action_space(action_mode)
        self._max_step = np.asarray(self.crane.max_step)
        self._low, self._high = np.asarray(self.crane.low), np.asarray(self.crane.high)
        self.scene: Scene | None = None
        self.world: World | None = None
        self.task: Task | None = None

    # ----------------------------------------------------------------- construction
    def _scene_for(self, world: World) -> Scene:
        if world.world_id not in self._scenes:
            self._scenes[world.world_id] = self._scene_factory(world, self.cfg)
        return self._scenes[world.world_id]

    # ----------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        opts = options or {}
        rng = self.np_random
        world, self.task = self.tasks.pick(rng, opts, self.crane)
        self.scene = self._scene_for(world)
        if "phases" in opts:
            self.scene.set_world_phases(np.asarray(opts["phases"], dtype=np.float64))
        elif self.cfg.randomize_phase:
            self.scene.set_world_phases(rng.uniform(0.0, 1.0, world.n_obstacles))
        self.world = self.scene.world
        self.t = 0
        self.joints = np.asarray(self.task.start, dtype=np.float64).copy()
        self.goal = np.asarray(self.task.goal, dtype=np.float64).copy()
        self.prev_motion = np.zeros(3)
        self.prev_ops = np.zeros(3, dtype=bool)
        self.prev_signs = np.zeros(3)
        self.scene.set_step(0)
        self.scene.set_load(self.joints)
        self.clearance = self.scene.clearance()
        obs = self._observation()
        info = {"is_success": False, "outcome": "running", "clearance": self.clearance,
                "world_id": world.world_id, "task_id": self.task.task_id}
        return obs, info

    def step(self, action):
        if self.scene is None:
            raise RuntimeError("call reset() before step()")
        cmd = command(self.action_mode, action, self.cfg)
        ops, signs = cmd.moving, cmd.signs
        new = np.clip(self.joints + cmd.delta, self._low, self._high)
        moved = new - self.joints
        prev_ag = self.joints.copy()
        energy = float(abs(moved[0]) * 0.5 * (self.joints[1] + new[1]) + abs(moved[1]) + abs(moved[2]))
        switched = bool(self.t > 0 and self.prev_ops.any() and not np.array_equal(ops, self.prev_ops))
        reversed_ = bool(np.any(ops & self.prev_ops & (signs * self.prev_signs < 0)))
        stalled = bool(np.all(np.abs(moved) < 1e-9))
        self.joints = new
        self.t += 1
        self.scene.set_step(self.t)
        self.scene.set_load(self.joints)
        self.clearance = self.scene.clearance()
        collision = self.clearance < self.cfg.safety_distance
        cost = float(R.shaping_cost(energy, switched, reversed_, stalled, self.cfg.reward))
        self.prev_motion = moved / self._max_step
        self.prev_ops, self.prev_signs = ops, signs

        ag, g = self.joints.astype(np.float32), self.goal.astype(np.float32)
        success = bool(R.is_success(self.joints, self.goal, self.cfg.reward)) and not collision
        info = {
            "prev_achieved_goal": prev_ag.astype(np.float32),
            "collision": bool(collision),
            "shaping_cost": cost,
            "is_success": success,
            "clearance": float(self.clearance),
            "energy": energy,
            "switched": switched,
            "reversed": reversed_,
            "operation": cmd.operation,
            "steps": self.t,
        }
        rew = float(self.compute_reward(ag, g, info))
        terminated = bool(self.compute_terminated(ag, g, info))
        truncated = bool(self.compute_truncated(ag, g, info))
        info["outcome"] = ("collision" if collision else "reached" if success
                           else "timeout" if truncated else "running")
        return self._observation(), rew, terminated, truncated, info

    def _observation(self) -> dict[str, np.ndarray]:
        scan = self.scene.scan(self.joints, self.np_random if self.cfg.lidar.noise_std > 0 else None)
        norm_joints = (self.joints - self._low) / (self._high - self._low)
        vec = np.concatenate([scan.ravel() / self.cfg.lidar.max_range, norm_joints,
                              np.clip(self.prev_motion, -1.0, 1.0)]).astype(np.float32)
        return {"observation": vec, "achieved_goal": self.joints.astype(np.float32),
                "desired_goal": self.goal.astype(np.float32)}

    # ----------------------------------------------------------------- goal-env API (vectorised)
    def compute_reward(self, achieved_goal, desired_goal, info) -> np.ndarray | float:
        """Reward for one step or a batch; `info` is one dict, a dict of arrays, or a list of dicts."""
        prev, coll, cost = _info_fields(info, ("prev_achieved_goal", "collision", "shaping_cost"),
                                        np.asarray(achieved_goal))
        out = R.reward(np.asarray(achieved_goal, dtype=np.float64), np.asarray(desired_goal, dtype=np.float64),
                       np.asarray(prev, dtype=np.float64), coll, cost, self.cfg.reward, self.crane)
        return out

    def compute_terminated(self, achieved_goal, desired_goal, info) -> np.ndarray | bool:
        (coll,) = _info_fields(info, ("collision",), np.asarray(achieved_goal))
        return np.asarray(coll, dtype=bool) | R.is_success(achieved_goal, desired_goal, self.cfg.reward)

    def compute_truncated(self, achieved_goal, desired_goal, info) -> np.ndarray | bool:
        (steps,) = _info_fields(info, ("steps",), np.asarray(achieved_goal))
        done = self.compute_terminated(achieved_goal, desired_goal, info)
        return (np.asarray(steps) >= self.cfg.max_steps) & ~done

    # ----------------------------------------------------------------- helpers
    def load_position(self) -> np.ndarray:
        return joints_to_cartesian(self.joints)

    def close(self):
        for s in self._scenes.values():
            s.close()
        self._scenes.clear()
        self.scene = None


MISSING_INFO = (
    "compute_reward needs each step's info as the env returned it ({keys} missing): a HER replay "
    "buffer must store the infos (Stable-Baselines3: replay_buffer_kwargs=dict(copy_info_dict=True))")


def _info_fields(info, keys, achieved):
    """Pull fields out of one info dict, a dict of arrays, or a sequence of dicts (SB3's HER).

    The reward of a relabelled goal depends on the step's previous position, collision flag and
    goal-independent cost: an info without them (a library that stores no infos, or a reset's info)
    raises instead of silently scoring the step as one that changed nothing.
    """
    achieved = np.asarray(achieved)
    if isinstance(info, dict):
        missing = [k for k in keys if k not in info]
        if missing:
            raise ValueError(MISSING_INFO.format(keys=", ".join(missing)))
        return tuple(np.asarray(info[k]) for k in keys)
    info = list(info)
    batch = 1 if achieved.ndim == 1 else achieved.shape[0]
    if len(info) != batch:
        raise ValueError(f"compute_reward got {len(info)} infos for {batch} goal(s): pass one info per "
                         "achieved/desired goal pair")
    missing = sorted({k for d in info for k in keys if k not in d})
    if missing:
        raise ValueError(MISSING_INFO.format(keys=", ".join(missing)))
    fields = tuple(np.asarray([d[k] for d in info]) for k in keys)
    return tuple(f[0] for f in fields) if achieved.ndim == 1 else fields
