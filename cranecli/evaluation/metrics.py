"""Every per-trial metric, defined once: its column, label, unit, how a trial computes it, whether
summaries and comparisons average it, and how a table shows it. trials.parquet's columns,
summary.json's means, `crane eval`'s table and `crane compare`'s tables all read METRICS, so a new
metric is one entry here.

Operation complexity has two counts, because the paper's "switching times of fundamental
operations" is ambiguous when an action can move all three operations at once (continuous TD3):

- `switches`: changes of the set of moving operations between consecutive steps (the env's
  `info["switched"]`, the same flag the reward's switch penalty reads). One-operation-at-a-time
  planners pay one per change of operation; moving all three together until each arrives costs
  few switches however many drives start and stop.
- `drive_events`: for each of the three drives (slew, trolley, hoist) every start, stop and
  reversal of its motion, counted from the path itself. The crane starts and ends at rest, so a
  drive that moves once in one direction costs 2 (a start and a stop) whichever planner moved it,
  and a reversal is one event. This is the count of what an operator or a drive controller does,
  and it treats simultaneous and one-at-a-time motion alike: the paper's claim on operation
  complexity is judged on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..world.kinematics import joints_to_cartesian

# A joint whose change in one step is below this fraction of its largest step is at rest: the
# kinematics clips at the joint limits and floats leave residues far below any commanded speed.
REST_FRACTION = 1e-6


def motion_signs(joints: np.ndarray, max_step: np.ndarray) -> np.ndarray:
    """(steps + 1, 3) joint positions -> (steps, 3) signs of each step's motion in {-1, 0, 1}."""
    delta = np.diff(np.asarray(joints, dtype=np.float64), axis=0)
    moving = np.abs(delta) > REST_FRACTION * np.asarray(max_step, dtype=np.float64)
    return np.where(moving, np.sign(delta), 0.0).astype(np.int8)


def drive_events(joints: np.ndarray, max_step: np.ndarray) -> int:
    """Starts, stops and reversals of the three drives over a path that starts and ends at rest."""
    signs = motion_signs(joints, max_step)
    padded = np.concatenate([np.zeros((1, 3), np.int8), signs, np.zeros((1, 3), np.int8)])
    return int((padded[1:] != padded[:-1]).sum())


@dataclass
class Trace:
    """One trial as the metrics see it: the path and what the env and the planner reported."""

    joints: np.ndarray  # (steps + 1, 3) slew rad, trolley m, hoist m, from the start
    clearance: np.ndarray  # (steps + 1,) metres
    switched: np.ndarray  # (steps,) the env's flag per step
    energy: np.ndarray  # (steps,) metres per step (slew arc + trolley + hoist)
    decide_ms: np.ndarray  # (steps,) the planner's time per decision
    reset_ms: float  # the planner's time in reset() (the grid planner plans there)
    goal: np.ndarray  # (3,) joints
    max_step: np.ndarray  # (3,) the crane's largest move per step

    @property
    def steps(self) -> int:
        return len(self.joints) - 1

    @property
    def xyz(self) -> np.ndarray:
        return joints_to_cartesian(self.joints)


def _running_sum(values: np.ndarray) -> float:
    """Summed step by step, as the env reports them (numpy's pairwise sum rounds differently)."""
    return float(np.cumsum(values)[-1]) if len(values) else 0.0


def _decision_mean(tr: Trace) -> float:
    return float(tr.decide_ms.mean()) if tr.steps else math.nan


def _decision_p99(tr: Trace) -> float:
    return float(np.percentile(tr.decide_ms, 99)) if tr.steps else math.nan


@dataclass(frozen=True)
class Metric:
    name: str  # the column of trials.parquet and the key in summary.json
    label: str
    unit: str  # "" for a count
    of: Callable[[Trace], float]
    integer: bool = False
    summarised: bool = True  # summary.json's (and eval's table) mean over solved and over all trials
    heading: str | None = None  # compare's column (mean over commonly solved trials); None: not compared
    explain: str = ""  # what it counts, for compare's note under the table
    optional: bool = False  # evaluations written before it existed lack the column

    @property
    def titled(self) -> str:
        """The label with its unit, e.g. 'path length (m)'."""
        return f"{self.label} ({self.unit})" if self.unit else self.label

    @property
    def column(self) -> str:
        """compare's column heading with its unit, e.g. 'path (m)'."""
        return f"{self.heading} ({self.unit})" if self.unit else str(self.heading)


METRICS: tuple[Metric, ...] = (
    Metric("steps", "steps", "", lambda tr: tr.steps, integer=True, heading="steps",
           explain="transportation time"),
    Metric("path_length", "path length", "m",
           lambda tr: float(np.linalg.norm(np.diff(tr.xyz, axis=0), axis=1).sum()), heading="path"),
    Metric("switches", "operation switches", "", lambda tr: int(tr.switched.sum()), integer=True,
           heading="switches", explain="changes of the set of moving operations"),
    Metric("drive_events", "drive events", "", lambda tr: drive_events(tr.joints, tr.max_step),
           integer=True, heading="drive events", explain="starts, stops and reversals of each drive",
           optional=True),
    Metric("energy", "energy", "m", lambda tr: _running_sum(tr.energy), heading="energy",
           explain="slew arc + trolley + hoist"),
    Metric("min_clearance", "min clearance", "m", lambda tr: float(tr.clearance.min())),
    Metric("goal_error", "goal error", "m",
           lambda tr: float(np.linalg.norm(tr.xyz[-1] - joints_to_cartesian(tr.goal)))),
    Metric("decision_ms_mean", "decision time", "ms", _decision_mean, summarised=False,
           heading="decision"),
    Metric("decision_ms_p99", "p99 decision time", "ms", _decision_p99, summarised=False),
    # All the compute the planner spent on the trial: the grid planner plans in reset(), a learned
    # policy decides in act(); both are counted.
    Metric("planning_ms", "compute per trial", "ms", lambda tr: float(tr.reset_ms + tr.decide_ms.sum()),
           summarised=False, heading="compute/trial", optional=True),
)
BY_NAME = {m.name: m for m in METRICS}
SUMMARISED = tuple(m for m in METRICS if m.summarised)
COMPARED = tuple(m for m in METRICS if m.heading is not None)


def measure(tr: Trace) -> dict[str, float]:
    """Every metric of one trial, by column."""
    return {m.name: m.of(tr) for m in METRICS}


def show(value: float | None) -> str:
    """A metric's value in a table: three significant digits below 1, two decimals above."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.3g}" if abs(value) < 1 else f"{value:.2f}"
