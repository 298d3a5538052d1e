"""The site in pybullet (DIRECT mode): obstacle boxes, the load body, kinematic motion, queries.

Each Scene owns its own physics client, so environments never share state. Nothing is simulated
dynamically: the crane is kinematic (the rope is a rigid rod, as in the paper) and dynamic obstacles
are placed each step where their motion line puts them. Collision is judged by clearance: the load
closer than the safety distance to any obstacle. The rope is not a collision body: obstacles stand on
the ground with no overhang, so a rope above a clear load is clear too.
"""

from __future__ import annotations

import os
import sys
from contextlib import contextmanager

import numpy as np

from .config import EnvConfig
from .kinematics import lidar_origin, load_centre
from .lidar import RAY_GROUP, Lidar
from .model import World

_IDENTITY = (0.0, 0.0, 0.0, 1.0)


@contextmanager
def quiet_fd(fd: int):
    """Silence a C-level file descriptor (1 stdout, 2 stderr) for the duration of the block."""
    stream = {1: sys.stdout, 2: sys.stderr}.get(fd)
    try:
        if stream is not None:
            stream.flush()
        saved = os.dup(fd)
    except (AttributeError, OSError, ValueError):
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


def quiet_stdout():
    """Silence C-level stdout: pybullet prints a banner on every connect."""
    return quiet_fd(1)


with quiet_fd(2):  # pybullet's import prints its build time on stderr
    import pybullet
    from pybullet_utils import bullet_client

LOAD_GROUP = 2
OBSTACLE_GROUP = 4
_CUBE_VERTICES = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
_CUBE_TRIANGLES = [0, 1, 3, 0, 3, 2, 4, 6, 7, 4, 7, 5,  # x- / x+
                   0, 4, 5, 0, 5, 1, 2, 3, 7, 2, 7, 6,  # y- / y+
                   0, 2, 6, 0, 6, 4, 1, 5, 7, 1, 7, 3]  # z- / z+


class Scene:
    """One world's obstacles and the load in a private pybullet client."""

    def __init__(self, world: World, cfg: EnvConfig):
        self.cfg = cfg
        with quiet_stdout():  # pybullet's C code prints a banner on every connect
            self.client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        self.lidar = Lidar(self.client, cfg.lidar)
        self.world = world
        self.obstacle_ids: list[int] = []
        self._dynamic_idx = np.flatnonzero(world.dynamic)
        self._build()
        self.step_index = 0

    def _body(self, shape: int, position, group: int, mask: int) -> int:
        c = self.client
        body = c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape,
                                 basePosition=list(map(float, position)))
        c.setCollisionFilterGroupMask(body, -1, group, mask)
        return body

    def _build(self) -> None:
        """Two bodies per obstacle: a triangle mesh the rays hit, a box for clearance.

        Bullet's ray test against a convex box runs a GJK cast per ray (about 2.5 us); against a
        12-triangle BVH mesh it is about 3x faster with the same hit distances. Closest points stay
        on exact boxes. Rays are in Bullet's default group (1) and use the mask we pass (1): only
        the ray meshes are in group 1, so rays never see the load or the clearance boxes.
        """
        c, w = self.client, self.world
        centres = w.centres_at(0)
        self.ray_ids, self.obstacle_ids = [], []
        for i in range(w.n_obstacles):
            he = w.half_extents[i]
            mesh = c.createCollisionShape(c.GEOM_MESH, vertices=(_CUBE_VERTICES * he).tolist(),
                                          indices=_CUBE_TRIANGLES)
            self.ray_ids.append(self._body(mesh, centres[i], RAY_GROUP, RAY_GROUP))
            box = c.createCollisionShape(c.GEOM_BOX, halfExtents=he.tolist())
            self.obstacle_ids.append(self._body(box, centres[i], OBSTACLE_GROUP, LOAD_GROUP))
        load = c.createCollisionShape(c.GEOM_BOX, halfExtents=list(self.cfg.crane.load_half_extents))
        self.load_id = self._body(load, (0.0, 0.0, -100.0), LOAD_GROUP, OBSTACLE_GROUP)

    def set_world_phases(self, phases: np.ndarray) -> None:
        """Change the dynamic obstacles' starting phases (a new repeat of the same world)."""
        self.world = self.world.with_phases(phases)

    def set_step(self, step: int) -> None:
        """Move the dynamic obstacles to where they are at `step`."""
        self.step_index = step
        if self._dynamic_idx.size == 0:
            return
        centres = self.world.centres_at(step)
        reset = self.client.resetBasePositionAndOrientation
        for i in self._dynamic_idx:
            pos = centres[i].tolist()
            reset(self.ray_ids[i], pos, _IDENTITY)
            reset(self.obstacle_ids[i], pos, _IDENTITY)

    def obstacle_centres(self) -> np.ndarray:
        return self.world.centres_at(self.step_index)

    def set_load(self, joints: np.ndarray) -> None:
        pos = load_centre(np.asarray(joints), self.cfg.crane)
        self.client.resetBasePositionAndOrientation(self.load_id, pos.tolist(), _IDENTITY)

    def scan(self, joints: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """Lidar distances (rows, cols) in metres from above the load at `joints`."""
        origin = lidar_origin(np.asarray(joints), self.cfg.crane, self.cfg.lidar.mount_height)
        boxes = (self.world.centres_at(self.step_index), self.world.half_extents) if self.cfg.lidar.cull else None
        return self.lidar.scan(origin, rng, boxes)

    def clearance(self) -> float:
        """Smallest distance from the load (placed by set_load) to any obstacle, capped at the horizon."""
        horizon = self.cfg.clearance_horizon
        best = horizon
        c = self.client
        for body in self.obstacle_ids:
            pts = c.getClosestPoints(self.load_id, body, horizon)
            for p in pts:
                if p[8] < best:
                    best = p[8]
        return max(float(best), 0.0)

    def close(self) -> None:
        try:
            self.client.disconnect()
        except Exception:  # already closed
            pass

    def __del__(self):
        self.close()
