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


# The six single-operation directions of free_steps, in order: +slew, -slew, +trolley, -trolley,
# +hoist, -hoist (hoist + is up).
DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)


def free_steps(points: np.ndarray, joints: np.ndarray, cfg: EnvConfig, steps: int,
               required: float) -> np.ndarray:
    """(6,) for each of DIRECTIONS, how many of the next `steps` max-speed steps of that operation
    alone keep the load at least `required` metres from every point (N, 3), over `steps`.

    A step beyond a joint limit stays at the limit. Points are what the lidar returned (scan_points):
    the look-ahead knows what the planner's own sensor knows, as the shield does."""
    crane = cfg.crane
    joints = np.asarray(joints, dtype=np.float64)
    he = np.asarray(crane.load_half_extents)
    k = np.arange(1, steps + 1, dtype=np.float64)
    moves = DIRECTIONS[:, None, :] * k[None, :, None] * np.asarray(crane.max_step)  # (6, K, 3)
    centres = load_centre(clip_joints(joints + moves, crane), crane).reshape(-1, 3)
    # Only points inside the bounding box of every look-ahead box grown by `required` can matter.
    lo, hi = centres.min(axis=0) - he - required, centres.max(axis=0) + he + required
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    points = points[((points >= lo) & (points <= hi)).all(axis=1)]
    if len(points) == 0:
        return np.ones(6)
    gap = np.abs(points[None, :, :] - centres[:, None, :])
    gap -= he
    np.maximum(gap, 0.0, out=gap)
    # Squared distances against required^2: the same comparison as box_clearance's, without the roots.
    clear = (np.einsum("mnk,mnk->mn", gap, gap) >= required * required).all(axis=1).reshape(6, steps)
    # Leading clear steps: the first blocked one ends the count.
    return np.where(clear.all(axis=1), steps, np.argmin(clear, axis=1)).astype(np.float64) / steps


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
        origin = lidar_origin(joints, crane, self.cfg.lidar.mount_height)
        pts = scan_points(scan, origin, self.cfg.lidar, self._dirs)
        deltas = np.stack([command(action_mode, a, self.cfg).delta for a in actions])
        ends = clip_joints(joints + deltas, crane)
        mids = joints + 0.5 * (ends - joints)
        centres = load_centre(np.concatenate([mids, ends]), crane)
        # Only returns within reach of some move can decide anything: drop the rest first.
        now = load_centre(joints, crane)
        reach = np.linalg.norm(centres - now, axis=1).max() + self.required
        pts = pts[box_box_distance(pts, 0.0, now, self._he) <= reach]
        clear = box_clearance(pts, centres, self._he)
        return np.minimum(clear[: len(actions)], clear[len(actions):])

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
