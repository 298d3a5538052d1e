"""Where an env's lifts come from: one task source, as panda-gym's task objects.

`StoredTasks` holds the worlds of a set and the lifts stored with them (evaluation: the same lifts
for every method). `GeneratedTasks` draws a new lift in one of its worlds at every reset, by the
fairness rule of `crane gen-worlds` (training). Both answer `pick(rng, options, crane)`: the world
and the lift of one reset, with `options` as `TowerCraneEnv.reset` takes them (`world_id`,
`task_id`, `task`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .config import CraneConfig, WorldGenConfig
from .model import Task, World


def _world_set(source: Any):
    from .storage import WorldSet, load_set  # local: storage pulls in pyarrow

    return source if isinstance(source, WorldSet) else load_set(source)


class TaskSource:
    """The worlds an env runs in, and the choice of world and lift at each reset."""

    def __init__(self, worlds: Sequence[World]):
        self.worlds = list(worlds)
        if not self.worlds:
            raise ValueError("a task source needs at least one world")
        self._index = {w.world_id: i for i, w in enumerate(self.worlds)}

    def world(self, world_id: int) -> World:
        if world_id not in self._index:
            raise ValueError(f"no world {world_id} in this task source")
        return self.worlds[self._index[world_id]]

    def pick(self, rng: np.random.Generator, options: dict, crane: CraneConfig) -> tuple[World, Task]:
        """The world (options' `world_id`, the world of a given `task`, else drawn) and its lift (a
        given `task`, the stored lift `task_id`, else `draw`)."""
        task = options.get("task")
        if "world_id" in options:
            world = self.world(options["world_id"])
        elif isinstance(task, Task):
            world = self.world(task.world_id)
        else:
            world = self.worlds[int(rng.integers(len(self.worlds)))]
        if isinstance(task, Task):
            return world, task
        if "task_id" in options:
            return world, self.stored(world, options["task_id"])
        return world, self.draw(world, rng, crane)

    def stored(self, world: World, task_id: int) -> Task:
        raise ValueError(f"no task {task_id} in world {world.world_id}: this task source stores no lifts")

    def draw(self, world: World, rng: np.random.Generator, crane: CraneConfig) -> Task:
        raise NotImplementedError


class StoredTasks(TaskSource):
    """The lifts stored with the worlds (a world set written by `crane gen-worlds`, or given)."""

    def __init__(self, worlds: Sequence[World], tasks: Sequence[Task]):
        super().__init__(worlds)
        self.tasks = list(tasks)
        self._by_world: dict[int, list[Task]] = {}
        for t in self.tasks:
            self._by_world.setdefault(t.world_id, []).append(t)
        bare = [w.world_id for w in self.worlds if w.world_id not in self._by_world]
        if bare:
            raise ValueError(f"stored tasks need a lift in every world: world {bare[0]} has none")

    @classmethod
    def of_set(cls, world_set: str | Path | Any) -> "StoredTasks":
        """A world set (its path, or a loaded WorldSet) with its lifts."""
        ws = _world_set(world_set)
        return cls(ws.worlds, ws.tasks)

    def stored(self, world: World, task_id: int) -> Task:
        match = [t for t in self._by_world[world.world_id] if t.task_id == task_id]
        if not match:
            raise ValueError(f"no task {task_id} in world {world.world_id}")
        return match[0]

    def draw(self, world: World, rng: np.random.Generator, crane: CraneConfig) -> Task:
        own = self._by_world[world.world_id]
        return own[int(rng.integers(len(own)))]


class GeneratedTasks(TaskSource):
    """A new lift at each reset, uniform over the starts and goals the fairness rule admits."""

    def __init__(self, worlds: Sequence[World], gen_config: WorldGenConfig | None = None):
        super().__init__(worlds)
        self.gen_config = gen_config or WorldGenConfig()
        self._sweeps: dict[int, Any] = {}  # world id -> its swept boxes (they depend on the world only)

    @classmethod
    def over(cls, world_set: str | Path | Any, gen_config: WorldGenConfig | None = None) -> "GeneratedTasks":
        """New lifts in the worlds of a world set (its path, or a loaded WorldSet)."""
        return cls(_world_set(world_set).worlds, gen_config)

    @classmethod
    def generated(cls, seed: int = 0, gen_config: WorldGenConfig | None = None) -> "GeneratedTasks":
        """New lifts in one world drawn from `seed`."""
        from .generate import generate_world

        cfg = gen_config or WorldGenConfig()
        return cls([generate_world(0, np.random.default_rng(seed), cfg)], cfg)

    def draw(self, world: World, rng: np.random.Generator, crane: CraneConfig) -> Task:
        from .generate import sample_task, world_sweep

        if world.world_id not in self._sweeps:
            self._sweeps[world.world_id] = world_sweep(world)
        return sample_task(world, rng, self.gen_config, crane, task_id=-1, sweep=self._sweeps[world.world_id])


def task_source(tasks: Any) -> TaskSource:
    """The env's `tasks` argument as a TaskSource: one as given, a world set (path or WorldSet) as
    its stored lifts, None as new lifts in one world generated from seed 0."""
    from .storage import WorldSet

    if tasks is None:
        return GeneratedTasks.generated(0)
    if isinstance(tasks, TaskSource):
        return tasks
    if isinstance(tasks, (str, Path, WorldSet)):
        return StoredTasks.of_set(tasks)
    raise ValueError(f"tasks must be a task source (cranecli.world.tasks: StoredTasks, GeneratedTasks) "
                     f"or the path of a world set, not {type(tasks).__name__}: a list of Task goes "
                     "in StoredTasks(worlds, tasks)")
