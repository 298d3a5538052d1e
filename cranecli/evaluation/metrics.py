"""The two counts of operation complexity, defined once for every planner.

The paper counts the "switching times of fundamental operations", which is ambiguous when an action
can move all three operations at once (continuous TD3). So every trial gets both counts:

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

import numpy as np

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
