"""The paper's Monte Carlo protocol as data: which trials, in which order, with which seeds.

A trial is (world, task, repeat). The protocol is every test world x every task of that world x
`REPEATS` repeats (6 x 10 x 10 = 600 in the paper), listed repeat-major: the first
worlds x tasks trials are repeat 0 of everything, so `--trials 60` on the paper's set is one full
pass over all 60 lifts rather than ten repeats of the first six.

The repeats differ in the dynamic obstacles' starting phases and the env seed (which drives the
lidar noise). Both come from `np.random.SeedSequence([seed, world_id, task_id, repeat])` and from
nothing else: not the policy, not the worker that runs the trial, not how many trials are run. So
every method meets the same situations (the paired design that McNemar's test in `report` needs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import CraneError
from ..world.storage import WorldSet

REPEATS = 10  # paper: each task is repeated 10 times


@dataclass(frozen=True)
class Trial:
    """One situation of the protocol: everything an env reset needs, and nothing about the planner."""

    index: int  # position in the protocol order
    world_id: int
    task_id: int
    repeat: int
    env_seed: int  # reset(seed=...): the lidar noise stream
    phases: tuple[float, ...]  # the dynamic obstacles' starting phases, one per obstacle

    def reset_options(self) -> dict:
        return {"world_id": self.world_id, "task_id": self.task_id, "phases": np.asarray(self.phases)}


def trial_randomness(seed: int, world_id: int, task_id: int, repeat: int,
                     n_obstacles: int) -> tuple[int, tuple[float, ...]]:
    """(env seed, phases) of one trial, a pure function of the trial's key and the protocol seed."""
    ss = np.random.SeedSequence([seed, world_id, task_id, repeat])
    env_ss, phase_ss = ss.spawn(2)
    env_seed = int(env_ss.generate_state(1, np.uint32)[0])
    phases = np.random.default_rng(phase_ss).uniform(0.0, 1.0, n_obstacles)
    return env_seed, tuple(float(p) for p in phases)


def build_protocol(world_set: WorldSet, seed: int = 0, repeats: int = REPEATS) -> list[Trial]:
    """Every trial of the protocol on a world set, repeat-major, then world id, then task id."""
    if seed < 0:
        raise CraneError(f"--seed must be a non-negative integer (got {seed})")
    if repeats < 1:
        raise CraneError(f"the protocol needs at least one repeat (got {repeats})")
    worlds = sorted(world_set.worlds, key=lambda w: w.world_id)
    pairs = [(w, t.task_id) for w in worlds for t in world_set.tasks_of(w.world_id)]
    if not pairs:
        raise CraneError(f"the world set at {world_set.path} has no tasks: regenerate it with "
                         "`crane gen-worlds --tasks 10`")
    trials = []
    for rep in range(repeats):
        for w, task_id in pairs:
            env_seed, phases = trial_randomness(seed, w.world_id, task_id, rep, w.n_obstacles)
            trials.append(Trial(len(trials), w.world_id, task_id, rep, env_seed, phases))
    return trials


def select_trials(protocol: list[Trial], n: int | None) -> list[Trial]:
    """The first n trials of the protocol (all of them for None), or a CraneError saying why not."""
    if n is None:
        return list(protocol)
    if n < 1:
        raise CraneError(f"--trials must be a positive number of trials (got {n})")
    if n > len(protocol):
        lifts = trials_per_repeat(protocol)
        raise CraneError(f"--trials {n} is more than the {len(protocol)} trials the protocol has on "
                         f"this world set ({lifts} lifts x {len(protocol) // lifts} repeats): "
                         f"pass --trials {len(protocol)} or fewer")
    return protocol[:n]


def trials_per_repeat(protocol: list[Trial]) -> int:
    """How many trials one repeat has (worlds x tasks): a prefix that is a multiple of it is balanced."""
    return sum(1 for t in protocol if t.repeat == 0)
