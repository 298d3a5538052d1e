"""The site as data: obstacles (static and moving boxes), worlds and lifting tasks.

Obstacles are axis-aligned boxes standing on the ground. A dynamic obstacle moves back and forth
along a straight horizontal line: `centre` is the middle of that line, and at step t its centre is
`centre + direction * offset(t)` with a triangle wave of amplitude length/2 (see `dynamic_offsets`).
Nothing here knows pybullet or learning.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class World:
    """One site. Arrays have one row per obstacle; motion columns are zero for static ones."""

    world_id: int
    centres: np.ndarray  # (n, 3) line centre for dynamic ones
    half_extents: np.ndarray  # (n, 3)
    dynamic: np.ndarray  # (n,) bool
    directions: np.ndarray  # (n, 2) unit vectors in xy
    lengths: np.ndarray  # (n,) metres travelled end to end
    speeds: np.ndarray  # (n,) metres per step
    phases: np.ndarray  # (n,) in [0, 1): where on its cycle the obstacle starts

    @property
    def n_obstacles(self) -> int:
        return int(self.centres.shape[0])

    def with_phases(self, phases: np.ndarray) -> "World":
        """The same world with other starting phases (eval repeats differ only in these)."""
        p = np.where(self.dynamic, np.asarray(phases, dtype=np.float64) % 1.0, 0.0)
        return World(self.world_id, self.centres, self.half_extents, self.dynamic,
                     self.directions, self.lengths, self.speeds, p)

    def centres_at(self, step: int | float) -> np.ndarray:
        """(n, 3) obstacle centres at a given step."""
        off = dynamic_offsets(self.lengths, self.speeds, self.phases, step)
        out = self.centres.copy()
        out[:, 0] += self.directions[:, 0] * off
        out[:, 1] += self.directions[:, 1] * off
        return out


def dynamic_offsets(lengths: np.ndarray, speeds: np.ndarray, phases: np.ndarray,
                    step: int | float) -> np.ndarray:
    """Signed offset along the line, in [-length/2, length/2], as a triangle wave in time.

    One full cycle (there and back) lasts 2 * length / speed steps; phase 0 starts at -length/2.
    Static obstacles (length 0) stay at offset 0.
    """
    lengths = np.asarray(lengths, dtype=np.float64)
    safe = np.where(lengths > 0, lengths, 1.0)
    cycle = (np.asarray(phases) + step * np.asarray(speeds) / (2.0 * safe)) % 1.0
    tri = 1.0 - np.abs(2.0 * cycle - 1.0)  # 0 -> 1 -> 0 over a cycle
    return np.where(lengths > 0, (tri - 0.5) * lengths, 0.0)


def swept_boxes(world: World, spacing: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Boxes covering every position each obstacle takes: (centres (m, 3), half extents (m, 3)).

    Static obstacles give themselves; a dynamic one gives boxes placed every `spacing` metres along
    its line, so a clearance test against all of them is a test over its whole motion.
    """
    cs, hs = [], []
    for i in range(world.n_obstacles):
        if not world.dynamic[i] or world.lengths[i] <= 0:
            cs.append(world.centres[i][None])
            hs.append(world.half_extents[i][None])
            continue
        n = int(np.ceil(world.lengths[i] / spacing)) + 1
        off = np.linspace(-world.lengths[i] / 2, world.lengths[i] / 2, n)
        c = np.repeat(world.centres[i][None], n, axis=0)
        c[:, 0] += world.directions[i, 0] * off
        c[:, 1] += world.directions[i, 1] * off
        cs.append(c)
        hs.append(np.repeat(world.half_extents[i][None], n, axis=0))
    return np.concatenate(cs), np.concatenate(hs)


@dataclass(frozen=True)
class Task:
    """A lift: start and goal load positions in joint space (theta, r, h)."""

    world_id: int
    task_id: int
    start: np.ndarray  # (3,)
    goal: np.ndarray  # (3,)
