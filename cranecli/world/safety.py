"""A lidar safety shield: would a candidate move bring the load too close to what the lidar sees?

Beyond the paper. The learned planners choose among a few candidate actions (their own first); the
shield predicts, from the current scan alone, the load's clearance after each candidate move and
lets a planner keep only those that stay clear of `safety_distance + margin`. It knows only what the
planner observes (its own joints and scan; no world model), so a shielded planner stays a
lidar-only planner. The margin covers what the scan cannot predict: a truck moving up to
`dynamic_speed` metres in the step, and the gaps between rays.
"""

from __future__ import annotations

import numpy as np

from .config import EnvConfig
from .actions import command
from .geometry import box_box_distance
from .kinematics import clip_joints, lidar_origin, load_centre
from .lidar import ray_directions, scan_points


def box_clearance(points: np.ndarray, centres: np.ndarray, half_extents: np.ndarray) -> np.ndarray:
    """(M,) distance from the nearest of `points` (N, 3) to each axis-aligned box (M centres); inf
    with no points. A point is a box of size zero."""
    if len(points) == 0:
        return np.full(len(centres), np.inf)
    return box_box_distance(points[None], 0.0, np.asarray(centres)[:, None], half_extents).min(axis=1)


class LidarShield:
    """Predicted clearance of candidate moves from one scan; `choose` picks among them."""

    def __init__(self, cfg: EnvConfig, margin: float = 0.5):
        if margin < 0:
            raise ValueError(f"shield margin must be >= 0, got {margin}")
        self.cfg, self.margin = cfg, float(margin)
        self.required = cfg.safety_distance + self.margin
        self._he = np.asarray(cfg.crane.load_half_extents)
        self._dirs = ray_directions(cfg.lidar)

    def clearances(self, scan: np.ndarray, joints: np.ndarray, action_mode: str,
                   actions: list) -> np.ndarray:
        """(M,) smallest predicted clearance along each action's move (its midpoint and its end).

        Returns farther than any move could bring the load within the required clearance are
        skipped; with none left an action's clearance is inf.
        """
        joints = np.asarray(joints, dtype=np.float64)
        crane = self.cfg.crane
        deltas = np.stack([command(action_mode, a, self.cfg).delta for a in actions])
        ends = clip_joints(joints + deltas, crane)
        mids = joints + 0.5 * (ends - joints)
        clear = self._clearance_at(scan, joints, load_centre(np.concatenate([mids, ends]), crane))
        return np.minimum(clear[: len(actions)], clear[len(actions):])

    def clearance_ahead(self, scan: np.ndarray, joints: np.ndarray, action_mode: str, action,
                        moves: int) -> float:
        """Smallest predicted clearance over `moves` repeats of one action (each move's midpoint and
        end), with what the scan sees now standing where it is: how long an operation can go on."""
        if moves < 1:
            raise ValueError(f"clearance_ahead needs at least one move, got {moves}")
        joints = np.asarray(joints, dtype=np.float64)
        delta = command(action_mode, action, self.cfg).delta
        path = clip_joints(joints + np.outer(np.arange(1, 2 * moves + 1) / 2.0, delta), self.cfg.crane)
        return float(self._clearance_at(scan, joints, load_centre(path, self.cfg.crane)).min())

    def _clearance_at(self, scan: np.ndarray, joints: np.ndarray, centres: np.ndarray) -> np.ndarray:
        """(M,) distance from the scan's returns (taken at `joints`) to the load at each of `centres`."""
        crane = self.cfg.crane
        pts = scan_points(scan, lidar_origin(joints, crane, self.cfg.lidar.mount_height), self.cfg.lidar,
                          self._dirs)
        # Only returns within reach of some load position can decide anything: drop the rest first.
        now = load_centre(joints, crane)
        reach = np.linalg.norm(centres - now, axis=1).max() + self.required
        pts = pts[box_box_distance(pts, 0.0, now, self._he) <= reach]
        return box_clearance(pts, centres, self._he)

    def choose(self, scan: np.ndarray, joints: np.ndarray, action_mode: str, actions: list,
               scores: np.ndarray, tiers: np.ndarray) -> tuple[int, np.ndarray]:
        """Index of the action to take and the predicted clearances.

        Among the safe candidates, the lowest tier first (tier 0: what the policy itself would
        weigh), then the highest score (the policy's critic value); with none safe, the one that
        keeps the most clearance.
        """
        clear = self.clearances(scan, joints, action_mode, actions)
        ok = clear >= self.required
        if not ok.any():
            return int(np.argmax(clear)), clear
        tiers, scores = np.asarray(tiers), np.asarray(scores, dtype=np.float64)
        best_tier = tiers[ok].min()
        pool = np.flatnonzero(ok & (tiers == best_tier))
        return int(pool[np.argmax(scores[pool])]), clear
