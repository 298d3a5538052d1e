"""A decided action held for the steps the agent's hold critic chose (TrainConfig.hold_max, TempoRL).

The one place both acting loops (the trainer's episodes and a saved policy's planner) keep a hold:
the action, its stored form for the replay, and the steps it still runs.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class Hold:
    def __init__(self) -> None:
        self.action: Any = None
        self.stored: np.ndarray | None = None
        self.left = 0

    def reset(self) -> None:
        self.action, self.stored, self.left = None, None, 0

    def next(self) -> tuple[Any, np.ndarray | None] | None:
        """The held (action, stored action) for this step, or None when a decision is due."""
        if self.left <= 0:
            return None
        self.left -= 1
        return self.action, self.stored

    def start(self, action: Any, stored: np.ndarray | None, steps: int) -> None:
        """Hold `action` for `steps` steps, this one included."""
        self.action, self.stored, self.left = action, stored, int(steps) - 1

    def stop(self) -> None:
        self.left = 0


def same_action(a: Any, b: Any) -> bool:
    """Whether two env actions are one and the same (hybrid (k, x), continuous x or discrete k)."""
    if isinstance(a, tuple):
        return int(a[0]) == int(b[0]) and np.array_equal(np.asarray(a[1]), np.asarray(b[1]))
    return np.array_equal(np.asarray(a), np.asarray(b))
